//! [`Rig`]: the processes of a soak run and the loop that drives a [`Soak`] with them.

use super::child::{self, alive};
use super::emulator::BusEmulator;
use super::set;
use super::setup::Setup;
use super::watcher::Watcher;
use crate::schedule::{BUS, FREEZE, Fault};
use crate::soak::{Due, Ending, Injection, Poll, Process, Soak};
use gaze_common::bus::{Instance, leftover_resources, remove_domain_segment};
use gaze_common::clock::now_ns;
use gaze_supervisor::proc_stats::rss_kib;
use gaze_test_support::ChildGuard;
use std::path::Path;
use std::time::Duration;

/// How often the set and the bus are polled.
const POLL: Duration = Duration::from_millis(200);

/// What a soak run starts beside gaze-soak: the bus emulator, the bus watcher, the supervisor with the set.
pub struct Rig {
    instance: Instance,
    bus: BusEmulator,
    watcher: Watcher,
    supervisor: ChildGuard,
    /// The instance's iceoryx2 resources before anything started.
    resources_before: usize,
}

impl Rig {
    /// Starts the bus emulator (the motor's line must exist before the set starts), the watcher and the
    /// supervisor running `set`; logs go to `out`.
    pub fn start(
        instance: &Instance,
        setup: &Setup,
        set: &Path,
        out: &Path,
    ) -> anyhow::Result<Self> {
        let resources_before = leftover_resources(instance).len();
        let mut bus = BusEmulator::new(
            setup.bin_dir.join("gaze-emu-faulhaber"),
            setup.motors.clone(),
            setup.run_dir.join("motors.tty"),
            out.join("bus.log"),
        );
        bus.start()?;
        let watcher = Watcher::start(instance.clone());
        let supervisor = set::start_supervisor(
            &setup.bin_dir.join("gaze-supervisor"),
            set,
            instance,
            &out.join("supervisor.log"),
        )?;
        Ok(Self {
            instance: instance.clone(),
            bus,
            watcher,
            supervisor,
            resources_before,
        })
    }

    /// Waits until every process of the set sent its first heartbeat; its status then.
    pub fn wait_up(&self, out: &Path) -> anyhow::Result<Vec<Process>> {
        set::wait_up(&self.instance, out)
    }

    /// Polls the set and the bus, hands the soak what they and the watcher showed, and injects the faults
    /// it says are due, until it is finished.
    pub fn drive(&mut self, soak: &mut Soak) {
        while !soak.finished(now_ns()) {
            std::thread::sleep(POLL);
            let asked_ns = now_ns();
            let status = set::status(&self.instance).ok();
            let now = now_ns();
            soak.poll(Poll {
                asked_ns,
                now_ns: now,
                status,
                bus_ended: self.bus.ended(),
            });
            self.bus.ensure_running();
            self.sample_rss(soak, now);
            self.watcher.deliver(soak);
            soak.resolve(now, self.bus.pid());
            soak.check_freezes(now_ns(), alive);
            if let Some(node) = soak.silence_over(now_ns()) {
                // If this fails the bus is down or deaf: it is found at the next poll, and its next life
                // answers on every node.
                self.bus.send(&format!("answer {node}"));
            }
            if let Some(due) = soak.due_fault(now_ns(), self.bus.pid()) {
                tracing::info!(fault = ?due.fault, pid = due.pid, "fault");
                let injection = self.inject(&due);
                soak.injected(due, injection);
            }
        }
    }

    fn sample_rss(&self, soak: &mut Soak, now: u64) {
        let bus = self.bus.pid().map(|pid| (BUS, pid));
        let running: Vec<(String, u32)> = soak
            .running()
            .chain(bus)
            .map(|(name, pid)| (name.to_string(), pid))
            .collect();
        for (name, pid) in running {
            if let Some(kib) = rss_kib(pid) {
                soak.sample_rss(&name, pid, kib, now);
            }
        }
    }

    /// Injects a due fault.
    fn inject(&mut self, due: &Due) -> Injection {
        let from_ns = now_ns();
        let injected = match &due.fault {
            Fault::Kill(name) if name == BUS => {
                self.bus.kill();
                self.bus.ensure_running();
                true
            }
            Fault::Kill(_) => child::signal(due.pid, libc::SIGKILL),
            Fault::Garbage => self.bus.send("garbage"),
            Fault::Silence(node) => self.bus.send(&format!("silence {node}")),
            Fault::Freeze(_) => {
                let stopped = child::signal(due.pid, libc::SIGSTOP);
                if stopped {
                    std::thread::sleep(FREEZE);
                    child::signal(due.pid, libc::SIGCONT);
                }
                stopped
            }
            Fault::RestartSubscriber(name) => {
                set::restart(&self.instance, name);
                true
            }
        };
        if injected {
            Injection::Done {
                from_ns,
                to_ns: now_ns(),
            }
        } else {
            Injection::Refused
        }
    }

    /// Takes the set's last status, stops the watcher (handing the soak the rest of what it saw), shuts the
    /// set down, stops the bus, and looks for what was left behind. The ending, and how the watch ended.
    pub fn wind_down(mut self, soak: &mut Soak) -> (Ending, anyhow::Result<()>) {
        let end_ns = now_ns();
        let status = set::status(&self.instance).ok();
        // Stop watching first: the watcher's node is an iceoryx2 resource of the instance too.
        let watched = self.watcher.stop(soak);
        set::shut_down(&self.instance, &mut self.supervisor);
        let bus_pids = self.bus.stop();
        let left: Vec<u32> = soak
            .pids_seen()
            .iter()
            .chain(&bus_pids)
            .copied()
            .chain([self.supervisor.id()])
            .filter(|&p| alive(p))
            .collect();
        let resources_left = leftover_resources(&self.instance);
        if resources_left.is_empty() {
            // SAFETY: every process of the instance has exited (checked just above).
            let _ = unsafe { remove_domain_segment(&self.instance) };
        }
        let ending = Ending {
            end_ns,
            status,
            bus_lives: bus_pids.len() as u32,
            processes_left: left,
            resources_before: self.resources_before,
            resources_left,
        };
        (ending, watched)
    }
}
