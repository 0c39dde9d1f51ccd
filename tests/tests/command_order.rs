//! Who may command the eyes, and in what order (issue 15, item 2): gaze-motor as a real process against the
//! emulated Faulhaber bus of the eyes (in this process, so the drives can be inspected), with two real
//! iceoryx2 publishers of `eye_command` on two nodes: the one it follows ("fusion") and a second one.
//!
//! Each step waits for the motor's state of a command of the followed publisher sent after the commands
//! under test, so by then the motor has taken those off the topic (it drains the queue when woken): what it
//! did with them is what the drives and its counters show. Nothing depends on the machine's speed; the
//! waits are bounded and generous.

use gaze_common::bus::{Bus, Instance, Pub, Sub};
use gaze_common::clock::now_ns;
use gaze_common::msg::{EyeAngles, EyeCommand, Health, MotorState, motor_outcome};
use gaze_common::topics::heartbeat::motor;
use gaze_common::topics::{EYE_COMMAND, HEALTH, MOTOR_STATE};
use gaze_emu::faulhaber::{EmuConfig, FaulhaberBus};
use gaze_test_support::{ChildGuard, ScratchInstance, motor_process};
use std::path::PathBuf;
use std::time::{Duration, Instant};

const CPR: f64 = 85398.72;
const WAIT: Duration = Duration::from_secs(20);

/// The six drives of the eyes (joints 3..9, nodes 1..6), in a fresh file.
fn config_file() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gaze-command-order-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // A generous reply timeout: the emulated drives are a thread of this test, which a loaded machine can
    // hold off the CPU (see tests/tests/motor_bus.rs).
    let mut s = "port = \"/dev/null\"\nbaud = 115200\ncontrol_hz = 60\nbus_budget = 0.8\n\
                 deadline_ms = 50\nreply_timeout_ms = 1000\n"
        .to_string();
    for (i, j) in (3..9).enumerate() {
        s += &format!(
            "[[node]]\naddress = {}\njoint = {j}\ncounts_per_rad = {CPR}\nmin_deg = -30\nmax_deg = 30\n\
             speed_rpm = 7500\naccel_rev_s2 = 4170\n",
            i + 1
        );
    }
    let path = dir.join("motors.toml");
    std::fs::write(&path, s).unwrap();
    path
}

fn eyes(seq: u64, a: f64) -> EyeCommand {
    EyeCommand {
        seq,
        t_ns: now_ns(),
        eyes: [EyeAngles {
            angles: [a, -a, a / 2.0],
            rates: [0.0; 3],
        }; 2],
        ..Default::default()
    }
}

fn counts(rad: f64) -> i64 {
    (rad * CPR).round() as i64
}

struct Rig {
    emu: FaulhaberBus,
    motor: ChildGuard,
    state: Sub<MotorState>,
    health: Sub<Health>,
    _bus: Bus,
}

impl Rig {
    fn start(instance: &Instance) -> Self {
        let bus = Bus::open(instance, "test").unwrap();
        let cfg_path = config_file();
        let cfg = gaze_common::config::load(&cfg_path).unwrap();
        let emu = FaulhaberBus::start(EmuConfig::from_motor_config(&cfg), None).unwrap();
        let state = bus.subscriber(&MOTOR_STATE).unwrap();
        let health = bus.subscriber(&HEALTH).unwrap();
        let motor = motor_process(&cfg_path, emu.path(), instance);
        let mut rig = Self {
            emu,
            motor,
            state,
            health,
            _bus: bus,
        };
        rig.heartbeat();
        rig
    }

    /// The first heartbeat of gaze-motor sent after now.
    fn heartbeat(&mut self) -> Health {
        while self.health.receive().unwrap().is_some() {}
        let end = Instant::now() + WAIT;
        let mut beats = 0;
        while Instant::now() < end {
            if let Some(status) = self.motor.try_wait().unwrap() {
                panic!("gaze-motor exited: {status}");
            }
            if let Some(h) = self
                .health
                .receive_timeout(Duration::from_millis(200))
                .unwrap()
                .filter(|h| h.name.as_str() == gaze_motor::service::PROCESS)
            {
                // One already on its way when the queue was drained may come first.
                beats += 1;
                if beats == 2 {
                    return h;
                }
            }
        }
        panic!("no heartbeat from gaze-motor within {WAIT:?}");
    }

    fn count(&mut self, name: &str) -> u64 {
        self.heartbeat().counter(name).unwrap()
    }

    /// Sends `cmd(k)` (k = 0, 1, ...: fresh seqs and times) on `port` until the motor publishes a state for
    /// one with `outcome`, and returns it; only the state of the latest send counts.
    fn until_state(
        &self,
        port: &Pub<EyeCommand>,
        outcome: u32,
        cmd: impl Fn(u64) -> EyeCommand,
    ) -> MotorState {
        let end = Instant::now() + WAIT;
        for k in 0.. {
            assert!(
                Instant::now() < end,
                "no state with outcome {outcome} within {WAIT:?}"
            );
            let c = cmd(k);
            port.send(c).unwrap();
            let attempt = Instant::now() + Duration::from_millis(1500);
            while let Some(s) = self
                .state
                .receive_timeout(attempt.saturating_duration_since(Instant::now()))
                .unwrap()
            {
                if s.command_seq == c.seq {
                    if s.outcome == outcome {
                        return s;
                    }
                    break;
                }
            }
        }
        unreachable!()
    }

    /// Targets loaded (`LA`) by the drives so far: the followed publisher repeats its targets, so only
    /// another command's would load any.
    fn loads(&self) -> u64 {
        self.emu.drives().iter().map(|d| d.loads).sum()
    }

    /// Every eye drive has loaded the targets of angle `a`.
    fn drives_at(&self, a: f64) -> bool {
        let want = [a, -a, a / 2.0];
        self.emu
            .drives()
            .iter()
            .all(|d| d.loaded == counts(want[(d.joint - 3) % 3]))
    }
}

#[test]
fn only_the_followed_publisher_commands_in_increasing_seq_and_never_from_the_future() {
    // First: dropped after every port and process of the instance.
    let instance = ScratchInstance::new("co").unwrap();
    let (fusion_bus, other_bus) = (
        Bus::open(&instance, "fusion-a").unwrap(),
        Bus::open(&instance, "second").unwrap(),
    );
    let fusion = fusion_bus.publisher(&EYE_COMMAND).unwrap();
    let other = other_bus.publisher(&EYE_COMMAND).unwrap();
    let mut rig = Rig::start(&instance);

    // The first publisher heard from is followed.
    let seq = std::cell::Cell::new(0);
    let next = || {
        seq.set(seq.get() + 1);
        seq.get()
    };
    rig.until_state(&fusion, motor_outcome::EXECUTED, |_| eyes(next(), 0.05));
    let end = Instant::now() + WAIT;
    while !rig.drives_at(0.05) {
        assert!(
            Instant::now() < end,
            "the drives never loaded the first targets"
        );
        rig.until_state(&fusion, motor_outcome::EXECUTED, |_| eyes(next(), 0.05));
    }

    // A second publisher, fresh and in order, interleaved with the followed one: ignored and counted.
    let foreign_before = rig.count(motor::FOREIGN);
    let loads = rig.loads();
    const SENT: u64 = 10;
    for k in 0..SENT {
        other.send(eyes(1_000_000 + k, 0.2)).unwrap();
        let s = rig.until_state(&fusion, motor_outcome::EXECUTED, |_| eyes(next(), 0.05));
        assert_eq!(
            s.command_seq,
            seq.get(),
            "the followed publisher's command ran"
        );
    }
    assert_eq!(
        rig.loads(),
        loads,
        "a second publisher's targets reached the drives"
    );
    assert_eq!(rig.count(motor::FOREIGN) - foreign_before, SENT);

    // The followed publisher's old or repeated seq: ignored and counted.
    let last = seq.get();
    fusion.send(eyes(last, 0.2)).unwrap();
    fusion.send(eyes(last - 5, 0.2)).unwrap();
    rig.until_state(&fusion, motor_outcome::EXECUTED, |_| eyes(next(), 0.05));
    assert_eq!(
        rig.loads(),
        loads,
        "an out-of-order command reached the drives"
    );
    assert_eq!(rig.count(motor::OUT_OF_ORDER), 2);

    // Stamped 5 ms ahead of the clock: held, and counted.
    let ahead = rig.until_state(&fusion, motor_outcome::INVALID_HELD, |_| EyeCommand {
        t_ns: now_ns() + 5_000_000,
        ..eyes(next(), 0.2)
    });
    assert_eq!(ahead.command_bytes, 0, "nothing of it was written");
    assert_eq!(
        rig.loads(),
        loads,
        "a command from the future reached the drives"
    );
    assert!(rig.count(motor::FUTURE) >= 1);

    // The followed publisher goes away: the next one heard from is followed, with its own seq.
    drop(fusion);
    let s = rig.until_state(&other, motor_outcome::EXECUTED, |k| {
        eyes(2_000_000 + k, 0.2)
    });
    assert!(s.command_seq >= 2_000_000);
    let end = Instant::now() + WAIT;
    while !rig.drives_at(0.2) {
        assert!(
            Instant::now() < end,
            "the new publisher's targets never reached the drives"
        );
        rig.until_state(&other, motor_outcome::EXECUTED, |k| {
            eyes(3_000_000 + k, 0.2)
        });
    }
}
