//! gaze-motor as a real process against the emulated Faulhaber bus on a pseudo-terminal (in this process,
//! so the drives' state can be inspected), driven by a real iceoryx2 publisher in the test.
//! Every wait is bounded and generous: nothing here depends on the machine's speed.

use gaze_common::bus::{Bus, Instance, Pub, Sub};
use gaze_common::clock::now_ns;
use gaze_common::msg::{
    EyeAngles, EyeCommand, Health, MotorState, NeckCommand, ProcState, joint_status, motor_outcome,
};
use gaze_common::topics::heartbeat::motor;
use gaze_common::topics::{EYE_COMMAND, HEALTH, MOTOR_STATE, NECK_COMMAND};
use gaze_emu::faulhaber::{EmuConfig, FaulhaberBus, Fault};
use gaze_test_support::{ChildGuard, ScratchInstance, binary, motor_command, motor_process};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

const CPR: f64 = 85398.72;
const LIMIT_DEG: f64 = 30.0;
/// The 6-drive bus of the eyes (joints 3..9, addresses 1..6: left eye 1-3, right eye 4-6).
const EYES: std::ops::Range<usize> = 3..9;
const WAIT: Duration = Duration::from_secs(20);

fn instance() -> ScratchInstance {
    ScratchInstance::new("mb").unwrap()
}

/// A motor configuration with a drive for each of `joints` (addresses 1, 2, ...) at `baud`, in a fresh file.
fn config_file(tag: &str, joints: std::ops::Range<usize>, baud: u32) -> PathBuf {
    config_file_with(tag, joints, baud, DEADLINE_MS)
}

/// The command deadline of the shipped configuration.
const DEADLINE_MS: u64 = 50;

/// How long a read waits for its reply. The drives here are a thread of this test (the emulator), and a
/// loaded machine holds it off the CPU for tens, at times hundreds, of ms: a reply that comes after its read
/// timed out is taken by the next read, for another drive (replies carry no node number: that is the
/// protocol, not the driver), and a test of what the reads found then fails for the machine's sake. A
/// real drive answers in about a millisecond. A silent drive costs this much per read of it.
const REPLY_TIMEOUT_MS: u64 = 1000;

/// As `config_file`, with a command deadline of `deadline_ms`.
fn config_file_with(
    tag: &str,
    joints: std::ops::Range<usize>,
    baud: u32,
    deadline_ms: u64,
) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gaze-motor-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut s = format!(
        "port = \"/dev/null\"\nbaud = {baud}\ncontrol_hz = 60\nbus_budget = 0.8\n\
         deadline_ms = {deadline_ms}\nreply_timeout_ms = {REPLY_TIMEOUT_MS}\n"
    );
    for (i, j) in joints.enumerate() {
        s += &format!(
            "[[node]]\naddress = {}\njoint = {j}\ncounts_per_rad = {CPR}\nmin_deg = -{LIMIT_DEG}\n\
             max_deg = {LIMIT_DEG}\nspeed_rpm = 7500\naccel_rev_s2 = 4170\n",
            i + 1
        );
    }
    let path = dir.join(format!("{tag}.toml"));
    std::fs::write(&path, s).unwrap();
    path
}

struct Rig {
    emu: FaulhaberBus,
    motor: ChildGuard,
    eye: Pub<EyeCommand>,
    neck: Pub<NeckCommand>,
    state: Sub<MotorState>,
    health: Sub<Health>,
    _bus: Bus,
    /// Last: dropped after the ports and the process.
    _instance: ScratchInstance,
}

impl Rig {
    fn start(tag: &str, joints: std::ops::Range<usize>) -> Rig {
        Self::start_with(tag, joints, DEADLINE_MS)
    }

    /// With a command deadline of `deadline_ms`.
    fn start_with(tag: &str, joints: std::ops::Range<usize>, deadline_ms: u64) -> Rig {
        Self::start_edited(tag, joints, deadline_ms, str::to_string, |_| {})
    }

    /// With the configuration's text edited by `edit_config`, and the emulated drives by `edit_emu`.
    fn start_edited(
        tag: &str,
        joints: std::ops::Range<usize>,
        deadline_ms: u64,
        edit_config: impl Fn(&str) -> String,
        edit_emu: impl FnOnce(&mut EmuConfig),
    ) -> Rig {
        let inst = instance();
        let cfg_path = config_file_with(tag, joints, 115200, deadline_ms);
        let text = std::fs::read_to_string(&cfg_path).unwrap();
        std::fs::write(&cfg_path, edit_config(&text)).unwrap();
        let cfg = gaze_common::config::load(&cfg_path).unwrap();
        let mut emu_cfg = EmuConfig::from_motor_config(&cfg);
        edit_emu(&mut emu_cfg);
        let emu = FaulhaberBus::start(emu_cfg, None).unwrap();
        let bus = Bus::open(&inst, "test").unwrap();
        let (eye, neck) = (
            bus.publisher(&EYE_COMMAND).unwrap(),
            bus.publisher(&NECK_COMMAND).unwrap(),
        );
        let state = bus.subscriber(&MOTOR_STATE).unwrap();
        let health = bus.subscriber(&HEALTH).unwrap();
        let motor = motor_process(&cfg_path, emu.path(), &inst);
        let mut rig = Rig {
            emu,
            motor,
            eye,
            neck,
            state,
            health,
            _bus: bus,
            _instance: inst,
        };
        // Up once it has initialised every drive and sends heartbeats.
        rig.health_until(|_| true);
        rig
    }

    /// The next heartbeat of gaze-motor that satisfies `f`.
    fn health_until(&mut self, f: impl Fn(&Health) -> bool) -> Health {
        let end = Instant::now() + WAIT;
        while Instant::now() < end {
            if let Some(status) = self.motor.try_wait().unwrap() {
                panic!("gaze-motor exited: {status}");
            }
            let h = self
                .health
                .receive_timeout(Duration::from_millis(200))
                .unwrap();
            if let Some(h) = h.filter(|h| h.name.as_str() == gaze_motor::service::PROCESS && f(h)) {
                return h;
            }
        }
        panic!("no matching heartbeat from gaze-motor within {WAIT:?}");
    }

    /// The first heartbeat of gaze-motor sent after now (the ones queued before are dropped).
    fn next_health(&mut self) -> Health {
        while self.health.receive().unwrap().is_some() {}
        // One already on its way when the queue was drained may be next.
        self.health_until(|_| true);
        self.health_until(|_| true)
    }

    /// Publishes `cmd` (fresh `t_ns` unless `age_ns` is given) until a motor state with `outcome` for it
    /// satisfies `f`. One command is in flight at a time: each send waits for its own cycle's state (or,
    /// for a cycle that published none, longer than any cycle takes) before the next, and only the state
    /// of the latest send counts. So a command waiting never cuts a cycle's position reads short (reads
    /// never delay a command: a steady 60 Hz stream to a motor that a loaded machine keeps behind leaves
    /// no time for reads at all), and when this returns no cycle of the call is still to come.
    fn command_until(
        &self,
        cmd: EyeCommand,
        age_ns: Option<u64>,
        outcome: u32,
        f: impl Fn(&MotorState, &FaulhaberBus) -> bool,
    ) -> MotorState {
        self.command_until_with(cmd, age_ns, outcome, f, || {})
    }

    /// As `command_until`, calling `before_each` before every send (to send a fresh neck command along).
    fn command_until_with(
        &self,
        mut cmd: EyeCommand,
        age_ns: Option<u64>,
        outcome: u32,
        f: impl Fn(&MotorState, &FaulhaberBus) -> bool,
        before_each: impl Fn(),
    ) -> MotorState {
        let end = Instant::now() + WAIT;
        // Seqs unique across the test.
        cmd.seq = now_ns();
        let mut last = None;
        while Instant::now() < end {
            before_each();
            cmd.seq += 1;
            cmd.t_ns = age_ns.map_or(now_ns(), |a| now_ns() - a);
            self.eye.send(cmd).unwrap();
            let attempt = Instant::now() + Duration::from_millis(REPLY_TIMEOUT_MS + 1000);
            while let Some(s) = self
                .state
                .receive_timeout(attempt.saturating_duration_since(Instant::now()))
                .unwrap()
            {
                if s.command_seq == cmd.seq {
                    if s.outcome == outcome && f(&s, &self.emu) {
                        return s;
                    }
                    last = Some(s);
                    break;
                }
            }
        }
        panic!(
            "no motor state with outcome {outcome} satisfying the condition within {WAIT:?}; the last \
             one: {last:?}; the drives: {:?}",
            self.emu.drives()
        );
    }

    /// Publishes commands with new targets (`make(k)` for attempt k = 1, 2, ...), each once, until one is
    /// executed, and returns its state: a command held because it aged on a loaded machine is followed by
    /// one with other targets, so the executed one has targets to write.
    fn execute_new(&self, make: impl Fn(u64) -> EyeCommand) -> (EyeCommand, MotorState) {
        let end = Instant::now() + WAIT;
        for k in 1.. {
            assert!(
                Instant::now() < end,
                "no new command executed within {WAIT:?}"
            );
            let mut cmd = make(k);
            // Unique across the test, so no state of an earlier command is taken for this one.
            cmd.seq = now_ns();
            cmd.t_ns = now_ns();
            self.eye.send(cmd).unwrap();
            let attempt = Instant::now() + Duration::from_millis(REPLY_TIMEOUT_MS + 1000);
            while let Some(s) = self
                .state
                .receive_timeout(attempt.saturating_duration_since(Instant::now()))
                .unwrap()
            {
                if s.command_seq == cmd.seq {
                    if s.outcome == motor_outcome::EXECUTED {
                        return (cmd, s);
                    }
                    break;
                }
            }
        }
        unreachable!()
    }

    fn stop(&mut self) -> std::process::ExitStatus {
        self.motor
            .terminate(WAIT)
            .expect("gaze-motor did not stop on SIGTERM")
    }
}

fn eyes(left: [f64; 3], right: [f64; 3]) -> EyeCommand {
    EyeCommand {
        eyes: [
            EyeAngles {
                angles: left,
                rates: [0.0; 3],
            },
            EyeAngles {
                angles: right,
                rates: [0.0; 3],
            },
        ],
        ..Default::default()
    }
}

/// No drive of the state lacks an answer (a read that timed out, as when the emulator's thread is held off
/// the CPU past the reply timeout, marks its joint `NO_REPLY` until the drive answers again).
fn all_answered(s: &MotorState) -> bool {
    s.joints
        .iter()
        .all(|j| j.status & joint_status::NO_REPLY == 0)
}

fn counts(rad: f64) -> i64 {
    (rad * CPR).round() as i64
}

#[test]
fn commanded_positions_reach_the_drives_and_shutdown_leaves_them_holding() {
    let mut rig = Rig::start("reach", 0..9);
    let (left, right) = ([0.1, -0.05, 0.02], [0.08, 0.03, -0.01]);
    let neck = [0.2, -0.1, 0.05];
    let mut all = neck.to_vec();
    all.extend(left);
    all.extend(right);
    // A neck command rides along with the next eye command. Each goes stale 50 ms after it is sent, which a
    // loaded machine can let pass before the motor's next cycle: a fresh one goes with every eye command.
    let neck_seq = std::cell::Cell::new(0);
    let send_neck = || {
        neck_seq.set(neck_seq.get() + 1);
        rig.neck
            .send(NeckCommand {
                seq: neck_seq.get(),
                t_ns: now_ns(),
                angles: neck,
            })
            .unwrap();
    };
    let state = rig.command_until_with(
        eyes(left, right),
        None,
        motor_outcome::EXECUTED,
        |_, emu| {
            emu.drives()
                .iter()
                .all(|d| (d.position - counts(all[d.joint])).abs() <= 20)
        },
        send_neck,
    );
    for d in rig.emu.drives() {
        let want = counts(all[d.joint]);
        assert_eq!(d.loaded, want, "drive {} loaded", d.address);
        assert_eq!(d.moving_to, want, "drive {} started", d.address);
        assert!(d.enabled);
        assert!((state.joints[d.joint].target - all[d.joint]).abs() <= 1.0 / CPR);
    }
    // The drives were read back: some joint's encoder angle is fresh and where it was sent. The state
    // above may carry reads from before the shafts settled (it was only checked against the emulator when
    // it arrived), so read them back in cycles that start now, with every query answered.
    let state = rig.command_until(eyes(left, right), None, motor_outcome::EXECUTED, |s, _| {
        all_answered(s) && s.joints.iter().any(|j| j.status & joint_status::FRESH != 0)
    });
    assert!(
        state.written_ns >= state.t_ns,
        "the last byte goes out after the IMU sample"
    );
    assert!(state.bytes_written > 0, "the queries are counted");
    let fresh: Vec<_> = state
        .joints
        .iter()
        .filter(|j| j.status & joint_status::FRESH != 0)
        .collect();
    assert!(!fresh.is_empty());
    // Targets of different joints differ by ≥ 850 counts, so a reply taken for the wrong drive shows; the
    // shafts had settled to within 20 counts before these reads, and the margin is 200.
    for j in fresh {
        assert!((j.angle - j.target).abs() < 200.0 / CPR, "{j:?}");
    }
    let before: Vec<_> = rig.emu.drives();
    let status = rig.stop();
    assert!(status.success(), "{status:?}");
    std::thread::sleep(Duration::from_millis(200));
    for (d, b) in rig.emu.drives().iter().zip(&before) {
        assert!(
            d.enabled,
            "drive {} still enabled after shutdown",
            d.address
        );
        assert_eq!(d.loaded, b.loaded, "drive {} keeps its target", d.address);
        assert!(
            (d.position - d.loaded).abs() <= 20,
            "drive {} holds",
            d.address
        );
    }
}

#[test]
fn out_of_range_commands_are_clamped_to_the_limits() {
    let mut rig = Rig::start("clamp", EYES);
    let max = (LIMIT_DEG.to_radians() * CPR).floor() as i64;
    let state = rig.command_until(
        eyes([0.0; 3], [0.0; 3]),
        None,
        motor_outcome::EXECUTED,
        |_, _| true,
    );
    assert_eq!(state.joints[3].status & joint_status::CLAMPED, 0);
    assert_eq!(
        state.joints[0].status, 0,
        "joints without a drive stay empty"
    );
    // Until the broadcast start that ends the write has moved drive 1: the emulator takes the bytes at the
    // line's rate, and the targets before it (drives 2 and 3) have then all arrived.
    let state = rig.command_until(
        eyes([1.0, -5.0, 0.1], [0.0; 3]),
        None,
        motor_outcome::EXECUTED,
        |_, emu| emu.drive(1).unwrap().moving_to == max,
    );
    assert_eq!(rig.emu.drive(1).unwrap().loaded, max);
    assert_eq!(rig.emu.drive(2).unwrap().loaded, -max);
    assert_eq!(
        rig.emu.drive(3).unwrap().loaded,
        counts(0.1),
        "in range: untouched"
    );
    assert_ne!(state.joints[3].status & joint_status::CLAMPED, 0);
    assert_ne!(state.joints[4].status & joint_status::CLAMPED, 0);
    assert_eq!(state.joints[5].status & joint_status::CLAMPED, 0);
    assert!((state.joints[3].target - max as f64 / CPR).abs() < 1e-9);
    rig.health_until(|h| h.counter(motor::CLAMPED).unwrap_or(0) >= 2);
}

#[test]
fn nan_and_stale_commands_are_never_executed() {
    let mut rig = Rig::start("hold", EYES);
    let good = [0.05, -0.04, 0.03];
    // Every drive has taken the good targets and started (the emulator takes a cycle's bytes at the line's
    // rate, and a state can be published before the last of them arrived), so nothing of the good command
    // is still on its way to the drives when `before` is taken.
    rig.command_until(eyes(good, good), None, motor_outcome::EXECUTED, |_, emu| {
        emu.drives().iter().all(|d| {
            let want = counts(good[(d.joint - 3) % 3]);
            d.loaded == want && d.moving_to == want
        })
    });
    let before = rig.emu.drives();
    let mut nan = eyes([0.2; 3], [0.2; 3]);
    nan.eyes[1].angles[1] = f64::NAN;
    rig.command_until(nan, None, motor_outcome::INVALID_HELD, |_, _| true);
    let mut inf_rate = eyes([0.2; 3], [0.2; 3]);
    inf_rate.eyes[0].rates[0] = f64::INFINITY;
    rig.command_until(inf_rate, None, motor_outcome::INVALID_HELD, |_, _| true);
    // A second old: far beyond the 50 ms deadline.
    let held = rig.command_until(
        eyes([0.2; 3], [0.2; 3]),
        Some(1_000_000_000),
        motor_outcome::STALE_HELD,
        |_, _| true,
    );
    assert_eq!((held.command_bytes, held.write_start_ns), (0, 0));
    assert_queries(&held, 6, "only position queries went out");
    let h = rig.health_until(|h| {
        h.counter(motor::STALE).unwrap_or(0) >= 1 && h.counter(motor::INVALID).unwrap_or(0) >= 2
    });
    assert_eq!(h.state, ProcState::Degraded as u32, "holding is reported");
    for (d, b) in rig.emu.drives().iter().zip(&before) {
        assert_eq!(
            d.loads, b.loads,
            "drive {}: no target loaded after the good command",
            d.address
        );
        assert_eq!(d.starts, b.starts, "drive {}: no move started", d.address);
        assert_eq!(d.loaded, b.loaded);
    }
    // And a good command afterwards is followed again.
    rig.command_until(
        eyes(good, [0.01; 3]),
        None,
        motor_outcome::EXECUTED,
        |_, emu| emu.drive(6).unwrap().loaded == counts(0.01),
    );
}

/// What a cycle wrote besides its command is its queries: whole `nPOS\r` (nodes 1–9), at most one per
/// drive, at least one per joint it marks fresh, and at most one status query (`nOST\r` or `nCST\r`, as
/// long). A read whose reply came late, or not at all, sent its query too but marks no joint fresh (how
/// many there were depends on the machine), so the fresh joints are a lower bound, not the count.
fn assert_queries(s: &MotorState, drives: usize, what: &str) {
    let query = b"1POS\r".len();
    let fresh = s
        .joints
        .iter()
        .filter(|j| j.status & joint_status::FRESH != 0)
        .count();
    let rest = (s.bytes_written as usize)
        .checked_sub(s.command_bytes as usize)
        .unwrap_or_else(|| panic!("{what}: fewer bytes written than the command's: {s:?}"));
    assert!(
        rest.is_multiple_of(query) && (fresh..=drives + 1).contains(&(rest / query)),
        "{what}: {rest} bytes besides the command for {fresh} fresh reads of {drives} drives: {s:?}"
    );
}

/// `command_bytes` and `write_start_ns` tell a cycle that wrote a command from one that wrote only queries
/// (the soak tells a stale command executed from a late cycle that sent nothing by them).
#[test]
fn a_cycle_reports_its_command_bytes_and_when_its_write_started() {
    use gaze_motor::codec::{Cmd, Command};
    let rig = Rig::start("bytes", EYES);
    let angles = |k: u64| {
        let a = 0.002 * k as f64;
        ([a, -a, 2.0 * a], [-2.0 * a, 3.0 * a, -3.0 * a])
    };
    let (cmd, s) = rig.execute_new(|k| {
        let (l, r) = angles(k);
        eyes(l, r)
    });
    // Every target is new: six `nLA` and the broadcast `M`.
    let all: Vec<f64> = cmd.eyes.iter().flat_map(|e| e.angles).collect();
    let expected: usize = all
        .iter()
        .enumerate()
        .map(|(i, &rad)| {
            Command::to(i as u8 + 1, Cmd::La(counts(rad) as i32))
                .to_bytes()
                .len()
        })
        .sum::<usize>()
        + Command::broadcast(Cmd::M).to_bytes().len();
    assert_eq!(s.command_bytes as usize, expected, "{s:?}");
    assert_queries(&s, 6, "bytes_written counts the command and the queries");
    assert!(
        s.t_ns <= s.write_start_ns && s.write_start_ns <= s.written_ns,
        "the write starts after the IMU sample and before its last byte: {s:?}"
    );
    // The same targets again: nothing to write but the queries.
    let again = rig.command_until(cmd, None, motor_outcome::EXECUTED, |s, _| {
        s.command_bytes == 0
    });
    assert_eq!(again.write_start_ns, 0, "{again:?}");
    assert_queries(&again, 6, "nothing but the queries");
}

#[test]
fn faults_are_reported_and_the_bus_keeps_working() {
    let mut rig = Rig::start("faults", EYES);
    rig.command_until(
        eyes([0.01; 3], [0.01; 3]),
        None,
        motor_outcome::EXECUTED,
        |_, _| true,
    );
    rig.emu.inject(Fault::Silence(2));
    rig.emu.inject(Fault::Overtemperature(3));
    rig.emu
        .inject(Fault::Garbage(b"\x00\xffnoise\r\n12".to_vec()));
    // A state in which the healthy drive after them (joint 6) was read too. Until then it may carry
    // NO_REPLY for a reason of its own: the garbage can land in its read, where it is a wrong reply.
    let state = rig.command_until(
        eyes([0.02; 3], [0.02; 3]),
        None,
        motor_outcome::EXECUTED,
        |s, _| {
            s.joints[4].status & joint_status::NO_REPLY != 0
                && s.joints[5].status & joint_status::FAULT != 0
                && s.joints[6].status & joint_status::FRESH != 0
        },
    );
    assert_eq!(
        state.joints[5].status & joint_status::ENABLED,
        0,
        "an overheated drive is disabled"
    );
    // The silence and the fault are not put on the healthy drive.
    assert_eq!(
        state.joints[6].status & (joint_status::FAULT | joint_status::NO_REPLY),
        0
    );
    assert_ne!(state.joints[6].status & joint_status::ENABLED, 0);
    // The noise is counted whether it came in while a reply was awaited (garbage) or between (late bytes).
    let h = rig.health_until(|h| {
        let c = |n| h.counter(n).unwrap_or(0);
        c(motor::NO_REPLY) > 0
            && c(motor::DRIVE_FAULTS) > 0
            && c(motor::GARBAGE) + c(motor::LATE_BYTES) > 0
    });
    assert_eq!(h.state, ProcState::Degraded as u32);
    // The other drives still follow.
    rig.command_until(
        eyes([0.03; 3], [0.03; 3]),
        None,
        motor_outcome::EXECUTED,
        |_, emu| emu.drive(6).unwrap().loaded == counts(0.03),
    );
    rig.emu.inject(Fault::Answer(2));
    rig.command_until(
        eyes([0.04; 3], [0.04; 3]),
        None,
        motor_outcome::EXECUTED,
        |s, _| {
            s.joints[4].status & joint_status::NO_REPLY == 0
                && s.joints[4].status & joint_status::FRESH != 0
        },
    );
}

#[test]
fn a_bus_that_cannot_fit_the_period_is_refused() {
    let cfg = config_file("slow", 0..9, 9600);
    let out = Command::new(binary("gaze-motor"))
        .arg("--config")
        .arg(&cfg)
        .env(Instance::ENV, instance().name())
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("9 motors cannot fit the bus"), "{err}");
    assert!(err.contains("9600 baud"), "{err}");
    assert!(err.contains("slow.toml"), "names the file: {err}");
    assert!(err.contains("`baud`"), "names the key: {err}");
}

#[test]
fn neck_commands_alone_get_their_own_cycles_and_stale_ones_are_held() {
    let mut rig = Rig::start("neck", 0..9);
    let eye_loads = rig.emu.drive(4).unwrap().loads;
    let angles = [0.1, -0.2, 0.05];
    let end = Instant::now() + WAIT;
    let mut seq = 0;
    let state = loop {
        assert!(Instant::now() < end, "no neck cycle within {WAIT:?}");
        seq += 1;
        let t_ns = now_ns();
        rig.neck.send(NeckCommand { seq, t_ns, angles }).unwrap();
        let s = rig
            .state
            .receive_timeout(Duration::from_millis(50))
            .unwrap();
        let done = (1..=3).all(|a| {
            let d = rig.emu.drive(a).unwrap();
            d.loaded == counts(angles[d.joint])
        });
        if let Some(s) = s.filter(|s| s.outcome == motor_outcome::NECK && done) {
            break s;
        }
    };
    assert!(state.t_ns > 0);
    assert!((state.joints[1].target + 0.2).abs() <= 1.0 / CPR);
    assert_eq!(
        rig.emu.drive(4).unwrap().loads,
        eye_loads,
        "the eyes were not touched"
    );
    let before: Vec<_> = rig.emu.drives();
    // The fresh ones above can have gone stale on a loaded machine: count from a heartbeat sent after them
    // (the first one received may have been on its way already).
    rig.health_until(|_| true);
    let stale_before = rig
        .health_until(|_| true)
        .counter(motor::STALE)
        .unwrap_or(0);
    for k in 0..10 {
        let old = NeckCommand {
            seq: seq + 1 + k,
            t_ns: now_ns() - 1_000_000_000,
            angles: [0.3; 3],
        };
        rig.neck.send(old).unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    rig.health_until(|h| h.counter(motor::STALE).unwrap_or(0) > stale_before);
    for (d, b) in rig.emu.drives().iter().zip(&before) {
        assert_eq!(
            d.loads, b.loads,
            "drive {}: a stale neck command loaded nothing",
            d.address
        );
    }
}

/// A neck command that arrives fresh while eye commands flow waits for the next eye cycle; if it has gone
/// stale by then, that cycle must not carry it.
///
/// The condition is set up with time to spare rather than raced against the motor's cycle: with a 1 s
/// deadline, the neck command is stamped half a deadline before the eye command that was just executed,
/// so it arrives fresh while eye commands flow (unless the machine holds this test for half a second),
/// and goes stale 0.5 s after that eye command. The next eye command is sent 0.75 s after it: a quarter
/// of a second after the neck command went stale, and a quarter of a second before the motor's deadline
/// on eye commands runs out (its missed-deadline cycle would take and drop the stale neck command too).
#[test]
fn a_neck_command_that_ages_while_waiting_for_an_eye_cycle_is_dropped() {
    const DEADLINE_MS: u64 = 1000;
    const DEADLINE_NS: u64 = DEADLINE_MS * 1_000_000;
    let mut rig = Rig::start_with("neck-wait", 0..9, DEADLINE_MS);
    let eye_angles = |k: u64| {
        let a = 0.003 * k as f64;
        eyes([a, -a, a], [-a, a, -a])
    };
    rig.execute_new(eye_angles);
    let neck_loads: Vec<u64> = (1..=3).map(|a| rig.emu.drive(a).unwrap().loads).collect();
    // A heartbeat sent after that cycle (the first one received may have been on its way already).
    rig.health_until(|_| true);
    let stale_before = rig
        .health_until(|_| true)
        .counter(motor::STALE)
        .unwrap_or(0);
    // Eye commands flow: one was executed just now, at `sent` or later.
    let (cmd, _) = rig.execute_new(|k| eye_angles(k + 100));
    let sent = cmd.t_ns;
    let neck_t = sent - DEADLINE_NS / 2;
    rig.neck
        .send(NeckCommand {
            seq: 1,
            t_ns: neck_t,
            angles: [0.25, -0.25, 0.1],
        })
        .unwrap();
    // Past the neck command's deadline, before the eye commands' own runs out.
    while now_ns() < neck_t + DEADLINE_NS + DEADLINE_NS / 4 {
        std::thread::sleep(Duration::from_millis(10));
    }
    rig.execute_new(|k| eye_angles(k + 200));
    rig.health_until(|h| h.counter(motor::STALE).unwrap_or(0) > stale_before);
    for (a, before) in (1..=3).zip(neck_loads) {
        assert_eq!(
            rig.emu.drive(a).unwrap().loads,
            before,
            "neck drive {a} was sent a stale target"
        );
    }
}

#[test]
fn losing_the_serial_line_stops_the_service_with_a_clear_error() {
    let inst = instance();
    let cfg_path = config_file("lost", EYES, 115200);
    let cfg = gaze_common::config::load(&cfg_path).unwrap();
    let emu = FaulhaberBus::start(EmuConfig::from_motor_config(&cfg), None).unwrap();
    let bus = Bus::open(&inst, "test").unwrap();
    let eye = bus.publisher(&EYE_COMMAND).unwrap();
    let state = bus.subscriber(&MOTOR_STATE).unwrap();
    let mut motor = ChildGuard::new(
        Command::new(binary("gaze-motor"))
            .arg("--config")
            .arg(&cfg_path)
            .arg("--port")
            .arg(emu.path())
            .env(Instance::ENV, inst.name())
            .stdin(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let end = Instant::now() + WAIT;
    let mut seq = 0;
    let send = |seq: &mut u64| {
        *seq += 1;
        let mut c = eyes([0.01; 3], [0.01; 3]);
        c.seq = *seq;
        c.t_ns = now_ns();
        eye.send(c).unwrap();
    };
    while state
        .receive_timeout(Duration::from_millis(20))
        .unwrap()
        .is_none()
    {
        assert!(Instant::now() < end, "gaze-motor never ran a cycle");
        send(&mut seq);
    }
    drop(emu);
    let status = loop {
        if let Some(s) = motor.try_wait().unwrap() {
            break s;
        }
        assert!(
            Instant::now() < end,
            "gaze-motor kept running on a dead line"
        );
        send(&mut seq);
        std::thread::sleep(Duration::from_millis(16));
    };
    assert!(!status.success());
    let mut err = String::new();
    std::io::Read::read_to_string(motor.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(err.contains("serial"), "{err}");
}

#[test]
fn a_drive_missing_at_start_is_named() {
    let cfg_path = config_file("missing", 3..5, 115200);
    let cfg = gaze_common::config::load(&cfg_path).unwrap();
    let mut emu_cfg = EmuConfig::from_motor_config(&cfg);
    emu_cfg.nodes.truncate(1);
    let emu = FaulhaberBus::start(emu_cfg, None).unwrap();
    let out = motor_command(&cfg_path, emu.path(), &instance())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("node 2 (joint 4) does not answer `2VER`"),
        "{err}"
    );
    let d = emu.drive(1).unwrap();
    assert!(
        !d.enabled && d.loads == 0 && d.answer_mode == 2,
        "the bus was refused before any drive was set up: {d:?}"
    );
}

/// Identification comes before any set-up: a node that says it is another drive stops gaze-motor at start,
/// named, and no drive was touched.
#[test]
fn a_node_of_another_type_is_refused_by_name_before_any_drive_is_set_up() {
    let cfg_path = config_file("wrong-type", 3..6, 115200);
    let cfg = gaze_common::config::load(&cfg_path).unwrap();
    let mut emu_cfg = EmuConfig::from_motor_config(&cfg);
    emu_cfg.nodes[1].model = "MCBL3006S".into();
    let emu = FaulhaberBus::start(emu_cfg, None).unwrap();
    let out = motor_command(&cfg_path, emu.path(), &instance())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("node 2 (joint 4) is a \"MCBL3006S\""), "{err}");
    assert!(err.contains("drive_type \"MCDC3003S\""), "{err}");
    for d in emu.drives() {
        assert!(
            !d.enabled && d.loads == 0,
            "drive {} was set up: {d:?}",
            d.address
        );
    }
}

/// Each joint is referenced by the method its configuration names. Every drive was just powered up, so
/// each counter reads 0 wherever its shaft stands: joint 3 (`current`) stands 0.05 rad up, which becomes
/// its zero; joint 4 (`limit`, switch at −35°) 0.2 rad up, homed down to the switch and then held at its
/// −30° limit; joint 5 (`index`, index pulse at 0) 0.4 motor revolutions above the index, homed down to
/// it. A target of 0.1 rad is then 0.15 rad of shaft on joint 3 and 0.1 rad on the other two, and every
/// counter reads its joint's angle.
#[test]
fn each_joint_is_referenced_by_its_method() {
    let rev = gaze_emu::faulhaber::COUNTS_PER_MOTOR_REV / CPR;
    let starts = [0.05, 0.2, 0.4 * rev];
    let rig = Rig::start_edited(
        "home",
        3..6,
        DEADLINE_MS,
        |t| {
            t.replace(
                "address = 2\n",
                "address = 2\nhome = \"limit\"\nhome_deg = -35\n",
            )
            .replace("address = 3\n", "address = 3\nhome = \"index\"\n")
        },
        |e| {
            for (n, a) in e.nodes.iter_mut().zip(starts) {
                (n.initial_rad, n.counter_zero_rad) = (a, a);
            }
        },
    );
    let homings: Vec<u64> = rig.emu.drives().iter().map(|d| d.homings).collect();
    assert_eq!(homings, [0, 1, 1], "only the limit and index joints home");
    let low = -LIMIT_DEG.to_radians();
    rig.command_until(
        eyes([0.0; 3], [0.0; 3]),
        None,
        motor_outcome::EXECUTED,
        |_, emu| {
            let d = emu.drive(2).unwrap();
            (d.angle - low).abs() < 20.0 / CPR
        },
    );
    let d = rig.emu.drive(2).unwrap();
    assert!(
        (d.position - counts(d.angle)).abs() <= 20,
        "joint 4's counter reads its angle after homing: {d:?}"
    );
    let shaft = [0.15, 0.1, 0.1];
    rig.command_until(
        eyes([0.1; 3], [0.0; 3]),
        None,
        motor_outcome::EXECUTED,
        |_, emu| {
            emu.drives()
                .iter()
                .zip(shaft)
                .all(|(d, want)| (d.angle - want).abs() < 20.0 / CPR)
        },
    );
    for d in rig.emu.drives() {
        assert!(
            (d.position - counts(0.1)).abs() <= 20,
            "drive {} reads 0.1 rad in its frame: {d:?}",
            d.address
        );
    }
}

/// A drive whose supply drops out comes back disabled, with its power-on settings and its counter at 0. The
/// watch finds it (its `CST`), health counts it, and gaze-motor sets it up again and references it where
/// it stood (`current`: its last position read before the reset). Until then it does not move, though
/// commands with new targets flow all along; afterwards it follows them in its old frame.
#[test]
fn a_power_cycled_drive_is_set_up_and_referenced_again_and_moves_only_then() {
    let mut rig = Rig::start("power", EYES);
    let at = |a: f64| eyes([a, -a, a], [-a, a, -a]);
    // A `current` joint is referenced again at its last position read before the reset: where it stood only
    // if that read came after it had stopped (reads are round-robin and a loaded host skips some, so the
    // last one may be from mid-move). So the power goes only once the driver has read drive 2 at rest.
    rig.command_until(at(0.1), None, motor_outcome::EXECUTED, |s, emu| {
        let d = emu.drive(2).unwrap();
        let read = &s.joints[4];
        emu.drives()
            .iter()
            .all(|d| (d.angle.abs() - 0.1).abs() < 20.0 / CPR)
            && (d.position - d.loaded).abs() <= 3
            && read.status & joint_status::FRESH != 0
            && (counts(read.angle) - d.position).abs() <= 3
    });
    let before = rig.emu.drive(2).unwrap();
    rig.emu.inject(Fault::PowerCycle(2));
    assert_eq!(rig.emu.drive(2).unwrap().position, 0);
    let end = Instant::now() + WAIT;
    let mut k = 0;
    let mut seq = now_ns();
    while !rig.emu.drive(2).unwrap().enabled {
        assert!(
            Instant::now() < end,
            "drive 2 was not set up again within {WAIT:?}"
        );
        k += 1;
        seq += 1;
        let mut c = at(0.1 + 0.0005 * k.min(100) as f64);
        (c.seq, c.t_ns) = (seq, now_ns());
        rig.eye.send(c).unwrap();
        let d = rig.emu.drive(2).unwrap();
        assert!(
            d.enabled || (d.angle - before.angle).abs() < 1e-9,
            "drive 2 moved before it was referenced again: {d:?}"
        );
        std::thread::sleep(Duration::from_millis(16));
    }
    let h = rig.health_until(|h| h.counter(motor::RESETS).unwrap_or(0) >= 1);
    assert_eq!(h.counter(motor::RESETS), Some(1));
    // Referenced where it stood: its counter reads its shaft's angle again, and it follows.
    let want = -0.13;
    let s = rig.command_until(at(0.13), None, motor_outcome::EXECUTED, |s, emu| {
        let d = emu.drive(2).unwrap();
        all_answered(s) && (d.angle - want).abs() < 20.0 / CPR
    });
    let d = rig.emu.drive(2).unwrap();
    assert!(d.limits_on && d.answer_mode == 0, "set up again: {d:?}");
    assert!(
        (d.position - counts(d.angle)).abs() <= 100,
        "the counter reads the joint's angle again: {d:?}"
    );
    assert_ne!(s.joints[4].status & joint_status::ENABLED, 0);
    assert_eq!(rig.emu.drive(2).unwrap().power_cycles, 1);
}

/// A reset drive's counter reads 0 from where it stood, and that alone has its status read next: with one
/// status register read per 2 s (three per drive, six drives: a drive's `CST` every 36 s at its turn), the
/// reset is found within 8 s, where the rotation alone would find it in 8 s about one time in five.
#[test]
fn a_counter_that_drops_to_zero_has_its_drive_s_status_read_at_once() {
    let rig = Rig::start_edited(
        "suspect",
        EYES,
        DEADLINE_MS,
        |text| format!("watch_period_ms = 2000\n{text}"),
        |_| {},
    );
    let at = |a: f64| eyes([a, -a, a], [-a, a, -a]);
    rig.command_until(at(0.1), None, motor_outcome::EXECUTED, |s, emu| {
        let d = emu.drive(2).unwrap();
        (d.angle + 0.1).abs() < 20.0 / CPR && (counts(s.joints[4].angle) - d.position).abs() <= 3
    });
    rig.emu.inject(Fault::PowerCycle(2));
    let injected = Instant::now();
    let mut seq = now_ns();
    let found = loop {
        let waited = injected.elapsed();
        assert!(
            waited < Duration::from_secs(8),
            "the reset was not found within {waited:?}"
        );
        seq += 1;
        let mut c = at(0.1);
        (c.seq, c.t_ns) = (seq, now_ns());
        rig.eye.send(c).unwrap();
        let h = rig
            .health
            .receive_timeout(Duration::from_millis(16))
            .unwrap();
        if h.is_some_and(|h| {
            h.name.as_str() == gaze_motor::service::PROCESS
                && h.counter(motor::RESETS).unwrap_or(0) >= 1
        }) {
            break waited;
        }
    };
    eprintln!("reset found {found:?} after the power cycle");
}

/// A target lost on the line (in answer mode 0 a drive that never saw its command says nothing) is found
/// at the drive's next `TPOS` read, counted, and sent again: the joint gets there anyway. The command is
/// sent unchanged meanwhile, so only the driver's own resend can move it.
#[test]
fn a_target_lost_on_the_line_is_found_by_its_tpos_read_and_sent_again() {
    let mut rig = Rig::start("lost", EYES);
    let at = |a: f64| eyes([a, -a, a], [-a, a, -a]);
    rig.command_until(at(0.1), None, motor_outcome::EXECUTED, |_, emu| {
        emu.drives()
            .iter()
            .all(|d| (d.angle.abs() - 0.1).abs() < 20.0 / CPR)
    });
    rig.emu.inject(Fault::LoseTarget(2));
    let want = -0.12;
    rig.command_until(at(0.12), None, motor_outcome::EXECUTED, |_, emu| {
        (emu.drive(2).unwrap().angle - want).abs() < 20.0 / CPR
    });
    assert_eq!(
        rig.emu.stats().targets_lost,
        1,
        "the emulator lost one target"
    );
    let h = rig.health_until(|h| h.counter(motor::TARGETS_LOST).unwrap_or(0) >= 1);
    assert_eq!(h.counter(motor::TARGETS_LOST), Some(1));
}

/// A reset `limit` joint is homed again while the bus runs, and the line is kept quiet for its `p`
/// meanwhile: the other drive gets no target until the homing has ended. Then both follow, each counter in
/// its joint's frame.
#[test]
fn a_reset_limit_joint_homes_again_while_the_line_is_kept_quiet() {
    use gaze_emu::faulhaber::DriveMode;
    let mut rig = Rig::start_edited(
        "rehome",
        3..5,
        DEADLINE_MS,
        |t| {
            t.replace(
                "address = 2\n",
                "address = 2\nhome = \"limit\"\nhome_deg = -35\n",
            )
        },
        |_| {},
    );
    let at = |a: f64| eyes([a, -a, 0.0], [0.0; 3]);
    rig.command_until(at(0.1), None, motor_outcome::EXECUTED, |_, emu| {
        emu.drives()
            .iter()
            .all(|d| (d.angle.abs() - 0.1).abs() < 20.0 / CPR)
    });
    assert_eq!(rig.emu.drive(2).unwrap().homings, 1);
    rig.emu.inject(Fault::PowerCycle(2));
    let end = Instant::now() + WAIT;
    let (mut seq, mut k) = (now_ns(), 0);
    let mut quiet = Vec::new();
    loop {
        let d = rig.emu.drive(2).unwrap();
        if d.homings == 2 && d.enabled && d.limits_on {
            break;
        }
        if d.mode == DriveMode::Homing {
            quiet.push(rig.emu.drive(1).unwrap().loads);
        }
        assert!(Instant::now() < end, "drive 2 was not homed again: {d:?}");
        k += 1;
        seq += 1;
        let mut c = at(0.1 + 0.0005 * f64::from(k.min(100)));
        (c.seq, c.t_ns) = (seq, now_ns());
        rig.eye.send(c).unwrap();
        std::thread::sleep(Duration::from_millis(16));
    }
    assert!(quiet.len() > 3, "the homing was seen running: {quiet:?}");
    assert!(
        quiet.windows(2).all(|w| w[0] == w[1]),
        "drive 1 was sent targets while drive 2 homed: {quiet:?}"
    );
    rig.command_until(at(0.12), None, motor_outcome::EXECUTED, |_, emu| {
        emu.drives()
            .iter()
            .all(|d| (d.angle.abs() - 0.12).abs() < 20.0 / CPR)
    });
    for d in rig.emu.drives() {
        assert!(
            (d.position - counts(d.angle)).abs() <= 20,
            "drive {}'s counter reads its joint's angle: {d:?}",
            d.address
        );
    }
    let h = rig.health_until(|h| h.counter(motor::RESETS).unwrap_or(0) >= 1);
    assert_eq!(h.counter(motor::RESETS), Some(1));
}

/// An overheated drive turns its power stage off; the watch finds it in `OST`. gaze-motor holds it (no new
/// target), reports it once however long it lasts, drives the others on, and enables it again once it
/// has cooled.
#[test]
fn an_overheated_drive_is_held_reported_once_and_enabled_again_after_cooling() {
    let mut rig = Rig::start("overheat", EYES);
    let at = |a: f64| eyes([a; 3], [a; 3]);
    rig.command_until(at(0.05), None, motor_outcome::EXECUTED, |_, _| true);
    rig.emu.inject(Fault::Overtemperature(3));
    let mut k = 0u64;
    let mut next = || {
        k += 1;
        at(0.05 + 0.001 * k as f64)
    };
    rig.command_until(next(), None, motor_outcome::EXECUTED, |s, _| {
        s.joints[5].status & joint_status::FAULT != 0
    });
    let h = rig.health_until(|h| h.counter(motor::DRIVE_FAULTS).unwrap_or(0) >= 1);
    assert_eq!(h.state, ProcState::Degraded as u32);
    let held = rig.emu.drive(3).unwrap();
    // A second of new targets: the watch reads drive 3's `OST` again and again meanwhile.
    let end = Instant::now() + Duration::from_secs(1);
    let mut last = None;
    while Instant::now() < end {
        last = Some(rig.command_until(next(), None, motor_outcome::EXECUTED, |_, _| true));
    }
    let last = last.unwrap();
    assert_eq!(last.joints[5].status & joint_status::ENABLED, 0);
    let d = rig.emu.drive(3).unwrap();
    assert_eq!(
        d.loads, held.loads,
        "the overheated drive was sent no target"
    );
    let h = rig.health_until(|_| true);
    assert_eq!(h.counter(motor::DRIVE_FAULTS), Some(1), "reported once");
    assert_eq!(h.counter(motor::RESETS), Some(0), "not taken for a reset");
    let other = rig.emu.drive(4).unwrap();
    assert!(other.loads > held.loads, "the others follow");
    rig.emu.inject(Fault::Cool(3));
    let want = 0.3;
    rig.command_until(at(want), None, motor_outcome::EXECUTED, |s, emu| {
        let d = emu.drive(3).unwrap();
        s.joints[5].status & joint_status::ENABLED != 0 && (d.angle - want).abs() < 20.0 / CPR
    });
    assert_eq!(
        rig.health_until(|_| true).counter(motor::DRIVE_FAULTS),
        Some(1)
    );
}

/// The status reads go on under the heaviest load (every target of 9 drives new each 60 Hz cycle) and
/// while holding, and the bus stays inside its budget: 80 % of 16.7 ms at 115 200 baud, 153 bytes.
#[test]
fn status_reads_go_on_inside_the_bus_budget() {
    let mut rig = Rig::start("watch-budget", 0..9);
    let cfg_bytes = 153.0;
    let (h0, e0) = (rig.next_health(), rig.emu.stats());
    let t0 = Instant::now();
    let mut max_tx = 0;
    for k in 0..120u64 {
        let a = |j: usize| 0.2 * ((k as f64) * 0.05 + j as f64).sin();
        rig.neck
            .send(NeckCommand {
                seq: k + 1,
                t_ns: now_ns(),
                angles: [a(0), a(1), a(2)],
            })
            .unwrap();
        let mut c = eyes([a(3), a(4), a(5)], [a(6), a(7), a(8)]);
        (c.seq, c.t_ns) = (now_ns(), now_ns());
        rig.eye.send(c).unwrap();
        std::thread::sleep(Duration::from_micros(16_667));
        while let Some(s) = rig.state.receive().unwrap() {
            max_tx = max_tx.max(s.bytes_written);
        }
    }
    let (h1, e1) = (rig.next_health(), rig.emu.stats());
    let busy = t0.elapsed();
    let c = |h: &Health, n| h.counter(n).unwrap_or(0) as f64;
    let cycles = c(&h1, motor::CYCLES) - c(&h0, motor::CYCLES);
    let bytes = (e1.rx_bytes + e1.tx_bytes - e0.rx_bytes - e0.tx_bytes) as f64;
    assert!(cycles > 0.0);
    assert!(
        bytes / cycles <= cfg_bytes,
        "{bytes} bytes in {cycles} cycles"
    );
    assert!(
        f64::from(max_tx) <= cfg_bytes,
        "a cycle wrote {max_tx} bytes"
    );
    // At most one status read per 50 ms (`watch_period_ms`), and some even when every cycle carries nine
    // new targets. How many of the due ones found room depends on the machine's speed: a figure for
    // bench-motor-bus (`status reads/cycle`), not a bound here.
    let status = (e1.status_queries - e0.status_queries) as f64;
    let due = busy.as_secs_f64() / 0.05;
    assert!(
        status >= 1.0 && status <= due + 2.0,
        "{status} status reads in {busy:?}"
    );
    // Holding (no commands): still watched. Waited for, not timed: three reads within 20 s.
    let s0 = rig.emu.stats().status_queries;
    let end = Instant::now() + Duration::from_secs(20);
    while rig.emu.stats().status_queries < s0 + 3 {
        assert!(Instant::now() < end, "no status reads while holding");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Replies carry no node number. On a scripted line (the emulated drives answer, except that position
/// queries get: node 1 `OK`, node 2 an error, node 3 its position followed by a stray value line nobody
/// asked for, as a late reply meant for another node would come) no wrong line ever passes for a position.
/// A query answered with anything but a value waits for one until its timeout (a drive answers in order,
/// and what came first may be a confirmation of an earlier command), then counts as unanswered.
#[test]
fn wrong_kind_error_and_stray_replies_never_pass_for_a_position() {
    use gaze_motor::codec::{Cmd, DriveError, Reply};
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, AtomicU64};
    const STRAY: &[u8] = b"999999\r\n";
    let cfg_path = config_file("replies", 3..6, 115200);
    // The line below is a thread of this test, as the emulator is (`REPLY_TIMEOUT_MS`).
    let cfg = gaze_common::config::load(&cfg_path).unwrap();
    let faulty = Arc::new(AtomicBool::new(false));
    let queries: Arc<[AtomicU64; 4]> = Arc::default();
    let (port, stop, line) = scripted_line(&cfg, {
        let (faulty, queries) = (faulty.clone(), queries.clone());
        move |cmd, reply| {
            let Some(c) = cmd.filter(|c| c.cmd == Cmd::Pos && faulty.load(Ordering::Relaxed))
            else {
                return;
            };
            match c.node {
                Some(1) => *reply = Reply::Ok.to_bytes(),
                Some(2) => *reply = Reply::Error(DriveError::UnknownCommand).to_bytes(),
                Some(3) => reply.extend_from_slice(STRAY),
                _ => {}
            }
            if let Some(node) = c.node {
                queries[node as usize].fetch_add(1, Ordering::Relaxed);
            }
        }
    });
    let mut driver = gaze_motor::driver::Driver::new(port, &cfg);
    driver.init().unwrap();
    faulty.store(true, Ordering::Relaxed);
    // Each unanswered read costs its timeout and the wait for a late reply (1 s each here): a few rounds.
    let end = Instant::now() + Duration::from_secs(60);
    while queries[1..].iter().any(|q| q.load(Ordering::Relaxed) < 2) {
        assert!(Instant::now() < end, "not every drive was read twice");
        let r = driver
            .cycle(&[None; gaze_common::msg::JOINTS], u64::MAX, || false)
            .unwrap()
            .unwrap();
        assert_eq!((r.command_bytes, r.write_start_ns), (0, 0), "no targets");
        std::thread::sleep(Duration::from_millis(16));
    }
    stop.store(true, Ordering::Relaxed);
    line.join().unwrap();
    let queries = queries.each_ref().map(|q| q.load(Ordering::Relaxed));
    assert!(
        queries[1..].iter().all(|q| *q > 0),
        "every drive was read: {queries:?}"
    );
    let states = driver.joint_states();
    for (j, s) in states.iter().enumerate().take(6).skip(3) {
        assert!(
            s.angle.abs() < 1e-3,
            "joint {j} took a wrong line for its position: {s:?}"
        );
    }
    for j in [3, 4] {
        assert_ne!(states[j].status & joint_status::NO_REPLY, 0, "joint {j}");
        assert_eq!(states[j].status & joint_status::FRESH, 0, "joint {j}");
    }
    assert_eq!(states[5].status & joint_status::NO_REPLY, 0);
    let s = driver.stats();
    // `OK` and the error are replies of the wrong kind; a stray line is an extra reply or flushed input.
    assert!(s.unexpected >= queries[1] + queries[2], "{s:?} {queries:?}");
    assert!(
        s.unexpected + s.late_bytes > queries[1] + queries[2],
        "{s:?}"
    );
    assert_eq!(s.faults, 0);
}

/// The verdict on a command's age comes before planning; a preemption between it and the write must not let
/// a command that went stale reach the drives. The driver checks again just before writing: nothing is
/// sent, and the plan still knows the drives lack that target, so the next fresh command sends it.
#[test]
fn a_command_that_goes_stale_before_its_write_is_not_sent() {
    use gaze_motor::driver::{Driver, Refused};
    let mut cfg: gaze_motor::config::MotorConfig =
        gaze_common::config::load(&config_file("stale-write", 3..9, 115_200)).unwrap();
    let emu = FaulhaberBus::start(EmuConfig::from_motor_config(&cfg), None).unwrap();
    cfg.port = emu.path().to_path_buf();
    let mut driver = Driver::open(&cfg).unwrap();
    driver.init().unwrap();
    let mut targets = [None; gaze_common::msg::JOINTS];
    targets[3] = Some(0.1);
    std::thread::sleep(Duration::from_millis(200));
    let before = emu.stats().rx_bytes;
    let refused = driver.cycle(&targets, now_ns() - 1, || false).unwrap();
    assert_eq!(refused, Err(Refused::Stale));
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(
        emu.stats().rx_bytes,
        before,
        "a stale command reached the bus"
    );
    let sent = driver.cycle(&targets, u64::MAX, || false).unwrap().unwrap();
    assert_eq!(
        sent.targets_sent, 1,
        "the refused target is sent by the next cycle"
    );
    assert!(sent.command_bytes > 0 && sent.tx_bytes >= sent.command_bytes);
    assert!(sent.start_ns == sent.write_start_ns && sent.write_start_ns <= sent.written_ns);
}

/// A reply names no drive, so one that comes after its read timed out would be taken for the next drive's
/// position. After a timeout the driver queries nobody until the late reply has come (and is flushed) or
/// cannot come any more (here 10 × the 20 ms timeout): drive 1's position, held back on the line for 60 ms,
/// never lands on another joint.
#[test]
fn a_reply_that_comes_after_its_timeout_is_not_taken_for_another_drive() {
    use gaze_motor::codec::Cmd;
    use std::sync::Arc;
    use std::sync::atomic::AtomicBool;
    const HELD: &[u8] = b"999999\r\n";
    let text = std::fs::read_to_string(config_file("late-reply", 3..6, 115200)).unwrap();
    let text = text.replace(
        &format!("reply_timeout_ms = {REPLY_TIMEOUT_MS}"),
        "reply_timeout_ms = 20",
    );
    let cfg_path =
        std::env::temp_dir().join(format!("gaze-motor-late-{}.toml", std::process::id()));
    std::fs::write(&cfg_path, text).unwrap();
    let cfg = gaze_common::config::load(&cfg_path).unwrap();
    let hold = Arc::new(AtomicBool::new(false));
    let (port, stop, line) = scripted_line(&cfg, {
        let hold = hold.clone();
        let mut held_until = None;
        move |cmd, reply| match cmd {
            Some(c) if c.cmd == Cmd::Pos && c.node == Some(1) && hold.load(Ordering::Relaxed) => {
                // Only the first one: its reply goes out 60 ms late, past its timeout.
                hold.store(false, Ordering::Relaxed);
                held_until = Some(Instant::now() + Duration::from_millis(60));
                reply.clear();
            }
            None if held_until.is_some_and(|t| Instant::now() >= t) => {
                held_until = None;
                reply.extend_from_slice(HELD);
            }
            _ => {}
        }
    });
    let mut driver = gaze_motor::driver::Driver::new(port, &cfg);
    driver.init().unwrap();
    hold.store(true, Ordering::Relaxed);
    let start = Instant::now();
    while start.elapsed() < Duration::from_millis(600) {
        driver
            .cycle(&[None; gaze_common::msg::JOINTS], u64::MAX, || false)
            .unwrap()
            .unwrap();
        for (j, s) in driver.joint_states().iter().enumerate().take(6).skip(3) {
            assert!(
                s.angle.abs() < 1e-3,
                "joint {j} took the late reply for its position: {s:?}"
            );
        }
    }
    stop.store(true, Ordering::Relaxed);
    line.join().unwrap();
    assert!(!hold.load(Ordering::Relaxed), "drive 1 was read");
    let s = driver.stats();
    assert!(
        s.no_reply >= 1 && s.late_bytes >= HELD.len() as u64,
        "{s:?}"
    );
}

/// The drives of `cfg` on a pty whose other end is a thread of this test, so that `script` can rewrite what
/// they answer: it is called with each command the line completes and the drives' reply to it, and once
/// after each read with `None` and everything that read will send. Returns the driver's end of the line, the
/// flag that stops the thread, and the thread.
fn scripted_line(
    cfg: &gaze_motor::config::MotorConfig,
    mut script: impl FnMut(Option<&gaze_motor::codec::Command>, &mut Vec<u8>) + Send + 'static,
) -> (
    Box<dyn serialport::SerialPort>,
    std::sync::Arc<std::sync::atomic::AtomicBool>,
    std::thread::JoinHandle<()>,
) {
    use gaze_motor::codec::{Command as DriveCommand, CommandSplitter};
    use serialport::SerialPort;
    use std::io::{Read, Write};
    let mut pty = gaze_emu::pty::open(None).unwrap();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let mut drives = gaze_emu::faulhaber::DriveBus::new(&EmuConfig::from_motor_config(cfg));
    let line = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut splitter = CommandSplitter::new();
            let mut buf = [0u8; 256];
            pty.master.set_timeout(Duration::from_millis(5)).unwrap();
            while !stop.load(Ordering::Relaxed) {
                let n = pty.master.read(&mut buf).unwrap_or(0);
                let mut out = Vec::new();
                for &b in &buf[..n] {
                    let mut reply = Vec::new();
                    drives.push(b, &mut reply);
                    if let Some(c) = splitter.push(b).and_then(|l| DriveCommand::parse(&l).ok()) {
                        script(Some(&c), &mut reply);
                    }
                    out.extend(reply);
                }
                script(None, &mut out);
                pty.master.write_all(&out).unwrap();
            }
        })
    };
    (Box::new(pty.slave), stop, line)
}
