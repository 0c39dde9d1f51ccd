//! The tracker hot swap, make before break: the new tracker (the candidate) starts beside the old one; once
//! it has heartbeated and published a `TargetObs` with its id (or only heartbeated, when no tracker has
//! published for `swap.silent_stream_ms`, counted from the old tracker's start), its id becomes the active one at once (an extra heartbeat) and the old
//! one publishes `OLD_TRACKER_GRACE_NS` longer before it is stopped. A candidate that exits, or is not ready
//! by `swap.timeout_ms`, is stopped and the old tracker stays active. A swap names an algorithm of the set's
//! `[swap.algos]`, whose command the file gives: nothing else can be started this way.

use super::child::{Child, Retiring};
use super::lifecycle::State;
use super::{Action, Engine, MS, Purpose, RequestId, SpawnTicket};
use crate::config::SwapConfig;
use gaze_common::health::HEARTBEAT_PERIOD_NS;
use gaze_common::msg::{Name32, ProcState, ProcessStatus};
use std::process::ExitStatus;

/// After a swap the old tracker keeps publishing this long, so that fusion has seen the new active id
/// (in a supervisor heartbeat) before the old stream ends.
const OLD_TRACKER_GRACE_NS: u64 = 2 * HEARTBEAT_PERIOD_NS;

/// A swap whose new tracker is being spawned.
#[derive(Debug)]
pub(super) struct Plan {
    cmd: Vec<String>,
    tracker_id: u32,
    deadline_ns: u64,
    request: RequestId,
}

/// A tracker being swapped in, not yet active.
#[derive(Debug)]
pub(super) struct Candidate {
    child: Child,
    plan: Plan,
    /// It has published a `TargetObs` with its id.
    published: bool,
}

/// Tracker ids and the swap in progress.
#[derive(Debug)]
pub(super) struct Trackers {
    /// The swappable process and the set's `[swap]`; None when the set has none.
    swappable: Option<(usize, SwapConfig)>,
    /// The id whose `TargetObs` fusion uses (the first tracker is 1).
    pub active: u32,
    next_id: u32,
    pub swaps: u64,
    candidate: Option<Candidate>,
    last_target_ns: Option<u64>,
}

impl Trackers {
    pub fn new(swappable: Option<(usize, SwapConfig)>) -> Self {
        Self {
            swappable,
            active: 1,
            next_id: 2,
            swaps: 0,
            candidate: None,
            last_target_ns: None,
        }
    }

    pub fn is_swappable(&self, i: usize) -> bool {
        self.swappable.as_ref().is_some_and(|(s, _)| *s == i)
    }

    /// Process `i` is the swappable one and a swap of it is in progress.
    pub fn swapping(&self, i: Option<usize>) -> bool {
        self.candidate.is_some() && i.is_some_and(|i| self.is_swappable(i))
    }

    pub fn candidate_child(&mut self) -> Option<&mut Child> {
        self.candidate.as_mut().map(|c| &mut c.child)
    }

    /// A heartbeat from the candidate (true) or from someone else (false).
    pub fn candidate_beat(&mut self, pid: u32, now: u64) -> bool {
        match self.candidate.as_mut().filter(|c| c.child.pid == pid) {
            Some(c) => {
                c.child.last_beat_ns = Some(now);
                c.child.ready_ns.get_or_insert(now);
                true
            }
            None => false,
        }
    }
}

impl Engine {
    pub(super) fn on_target(&mut self, tracker_id: u32, now: u64) {
        let t = &mut self.trackers;
        t.last_target_ns = Some(now);
        if let Some(c) = t
            .candidate
            .as_mut()
            .filter(|c| c.plan.tracker_id == tracker_id)
        {
            c.published = true;
        }
    }

    /// Ok: answered already, or a candidate is being spawned and the answer waits for it; Err: refused.
    pub(super) fn begin_swap(&mut self, id: RequestId, algo: &str, now: u64) -> Result<(), String> {
        let Some((i, swap)) = &self.trackers.swappable else {
            return Err("this process set has no [swap] section".into());
        };
        let (i, timeout_ms) = (*i, swap.timeout_ms);
        let Some(cmd) = swap.algos.get(algo).cloned() else {
            return Err(format!(
                "unknown algorithm {algo:?}; the set's [swap.algos] lists: {}",
                swap.algo_names()
            ));
        };
        if self.trackers.candidate.is_some() {
            return Err("a swap is already in progress".into());
        }
        let tracker_id = self.trackers.next_id;
        self.trackers.next_id += 1;
        if self.procs[i].state != State::Running {
            // Nothing to keep alive: take the new command and start it.
            self.procs[i].replace_command(cmd, now);
            self.trackers.active = tracker_id;
            self.trackers.swaps += 1;
            let msg = format!(
                "{} was not running; starting it as {algo} (tracker {tracker_id})",
                self.procs[i].name()
            );
            self.reply(id, true, &msg, self.status(now));
            return Ok(());
        }
        let launch = self.launch(i, &cmd, tracker_id)?;
        self.out.push(Action::Spawn {
            ticket: SpawnTicket(Purpose::Candidate(Plan {
                cmd,
                tracker_id,
                deadline_ns: now + timeout_ms * MS,
                request: id,
            })),
            launch,
        });
        Ok(())
    }

    pub(super) fn candidate_spawned(&mut self, plan: Plan, result: Result<u32, String>, now: u64) {
        match result {
            Ok(pid) => {
                tracing::info!(
                    tracker_id = plan.tracker_id,
                    pid,
                    "swap: new tracker started; waiting for it to publish"
                );
                self.trackers.candidate = Some(Candidate {
                    child: Child::new(pid, now),
                    plan,
                    published: false,
                });
            }
            Err(why) => self.reply(plan.request, false, &why, self.status(now)),
        }
    }

    /// Commits the swap once the candidate is ready, or abandons it at its deadline.
    pub(super) fn progress_swap(&mut self, now: u64) {
        let t = &mut self.trackers;
        let Some((i, silent_ns)) = t
            .swappable
            .as_ref()
            .map(|(i, s)| (*i, s.silent_stream_ms * MS))
        else {
            return;
        };
        // Silent since the newest observation, or, before the first one, since the old tracker started: a
        // tracker that has not published yet is not silent (a swap right after the start must not take a
        // candidate that never publishes).
        let since = t
            .last_target_ns
            .or(self.procs[i].run.as_ref().map(|r| r.started_ns))
            .unwrap_or(now);
        let silent = now.saturating_sub(since) > silent_ns;
        let ready = |c: &mut Candidate| c.child.ready_ns.is_some() && (c.published || silent);
        if let Some(c) = t.candidate.take_if(ready) {
            self.commit_swap(i, c, now);
        } else if let Some(c) = t.candidate.as_ref().filter(|c| now >= c.plan.deadline_ns) {
            let why = if c.child.ready_ns.is_none() {
                "sent no heartbeat"
            } else {
                "published no target observation with its tracker id (does its command pass --id ${TRACKER_ID}?)"
            };
            self.abandon_swap(
                now,
                &format!("new tracker {why} in time; the old one stays active"),
            );
        }
    }

    /// The candidate becomes process `i` and its id the active one; the old tracker retires after the grace.
    fn commit_swap(&mut self, i: usize, c: Candidate, now: u64) {
        let old_id = self.trackers.active;
        let new_pid = c.child.pid;
        let p = &mut self.procs[i];
        let old = p.adopt(c.child, c.plan.cmd);
        let old_pid = old.as_ref().map_or(0, |o| o.pid);
        let name = p.name().to_string();
        if let Some(o) = old {
            self.retiring.push(Retiring {
                name: format!("{name} (old)"),
                child: o,
                term_at_ns: now + OLD_TRACKER_GRACE_NS,
            });
        }
        self.trackers.active = c.plan.tracker_id;
        self.trackers.swaps += 1;
        self.beat_now = true;
        let msg = format!(
            "swapped {name}: tracker id {old_id} (pid {old_pid}) -> {} (pid {new_pid})",
            c.plan.tracker_id
        );
        tracing::info!("{msg}");
        self.reply(c.plan.request, true, &msg, self.status(now));
    }

    /// The candidate exited before it took over.
    pub(super) fn candidate_exited(&mut self, pid: u32, status: ExitStatus) {
        let Some(c) = self.trackers.candidate.take_if(|c| c.child.pid == pid) else {
            return;
        };
        tracing::error!(pid, %status, "new tracker exited before it took over; swap abandoned");
        let msg = format!("new tracker exited ({status}); the old one stays active");
        self.reply(c.plan.request, false, &msg, Vec::new());
    }

    pub(super) fn abandon_swap_for_shutdown(&mut self, now: u64) {
        if let Some(c) = self.trackers.candidate.take() {
            self.reply(c.plan.request, false, "shutting down", Vec::new());
            self.retire_candidate(c.child, now);
        }
    }

    fn abandon_swap(&mut self, now: u64, message: &str) {
        let Some(c) = self.trackers.candidate.take() else {
            return;
        };
        tracing::error!(
            pid = c.child.pid,
            tracker_id = c.plan.tracker_id,
            "swap abandoned: {message}"
        );
        self.reply(c.plan.request, false, message, self.status(now));
        self.retire_candidate(c.child, now);
    }

    fn retire_candidate(&mut self, child: Child, now: u64) {
        self.retiring.push(Retiring {
            name: "tracker candidate".into(),
            child,
            term_at_ns: now,
        });
    }

    /// The candidate's row in a status reply: `<name>.next`.
    pub(super) fn candidate_status(&self, now: u64) -> Option<ProcessStatus> {
        let t = &self.trackers;
        let ((i, _), c) = (t.swappable.as_ref()?, t.candidate.as_ref()?);
        Some(ProcessStatus {
            name: Name32::new(&format!("{}.next", self.procs[*i].name())),
            pid: c.child.pid,
            state: if c.child.ready_ns.is_some() {
                ProcState::Running
            } else {
                ProcState::Starting
            } as u32,
            cpu_percent: c.child.cpu.percent(),
            rss_kib: c.child.rss_kib,
            cpus_allowed: c.child.cpus_allowed,
            fifo_priority: c.child.fifo_priority,
            heartbeat_age_ms: c.child.heartbeat_age_ms(now),
            ..ProcessStatus::default()
        })
    }
}
