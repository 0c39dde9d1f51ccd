//! kill -9 of gaze-fusion in the middle of the combined stimulus (issue 15, item 3): the simulated set of
//! `config/sim.toml` under the real supervisor, the restarted fusion taking over where the drives hold the
//! eyes. What the drives were commanded is read from gaze-motor's own `MotorState` (every eye joint's
//! target), the gaze error from gaze-sim's `truth`.
//!
//! Driven by what the set reports, not by timings: the kill comes once the stimulus has run well past its
//! steady-state start (its sim time) with fusion in full mode; the restart is the first cycle gaze-motor
//! executes for the new fusion (its `seq` starts again at 1); the residual is judged over stimulus periods
//! measured from there. The bounds (1°, 2× the steady residual, on medians) are the issue's; the margins are in the
//! figures printed. The binaries must be built (`scripts/test` builds them first).

use gaze_common::bus::Bus;
use gaze_common::msg::{EYE_JOINT_BASE, Mode, MotorState, Truth, motor_outcome};
use gaze_common::topics::{HEALTH, MOTOR_STATE, TRUTH, heartbeat};
use gaze_test_support::live_set::{LiveSet, config_file};
use std::time::{Duration, Instant};

/// Where the combined stimulus has been steady (its `steady_after_s` is 8 s) for two periods of its slowest
/// component (the 0.17 Hz fore-aft: 6 s) before the kill.
const KILL_AT_S: f64 = 21.0;
/// Steady residual: over the 12 s before the kill. After the restart: over 12 s starting 2 s after it. (The
/// error of a second varies by 3× with the phase of the stimuli: shorter windows compare phases.)
const WINDOW_S: f64 = 12.0;
const BACK_WITHIN_S: f64 = 2.0;
const WAIT: Duration = Duration::from_secs(120);

/// The worse eye's gaze error, deg.
fn error_deg(t: &Truth) -> f64 {
    t.gaze_error[0].max(t.gaze_error[1]).to_degrees()
}

/// A window of the worse eye's error: its RMS, its median and its sample count.
struct Residual {
    rms: f64,
    median: f64,
    n: usize,
}

fn residual(v: impl Iterator<Item = f64>) -> Residual {
    let mut v: Vec<f64> = v.collect();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Residual {
        rms: (v.iter().map(|x| x * x).sum::<f64>() / n.max(1) as f64).sqrt(),
        median: v.get(n / 2).copied().unwrap_or(f64::NAN),
        n,
    }
}

/// The eye joints' targets of a motor state.
fn eye_targets(s: &MotorState) -> [f64; 6] {
    let mut t = [0.0; 6];
    for (eye, base) in EYE_JOINT_BASE.iter().enumerate() {
        for k in 0..3 {
            t[eye * 3 + k] = s.joints[base + k].target;
        }
    }
    t
}

fn fusion_pid(set: &LiveSet) -> Option<i64> {
    set.status()
        .iter()
        .find(|p| p["name"] == "fusion" && p["state"] == "running")
        .and_then(|p| p["pid"].as_i64())
}

/// What the test reads off the bus while the set runs.
#[derive(Default)]
struct Seen {
    truth: Vec<Truth>,
    states: Vec<MotorState>,
    /// Fusion's latest heartbeat: (pid, mode, started_from_motor, started_from_learnt).
    fusion: Option<(u32, u32, Option<u64>, Option<u64>)>,
}

#[test]
fn a_fusion_killed_under_motion_takes_over_where_the_eyes_are_and_converges() {
    let mut set = LiveSet::spawn("fr", &config_file("sim.toml"), &[("GAZE_SEED", "1")]);
    let bus = Bus::open(&set.inst, "restart-test").unwrap();
    // Motor states are drained at every truth sample (16 fit in the queue: a quarter second of cycles).
    let truth = bus.subscriber(&TRUTH).unwrap();
    let motor = bus.polled_subscriber(&MOTOR_STATE).unwrap();
    let health = bus.polled_subscriber(&HEALTH).unwrap();
    let mut seen = Seen::default();
    let mut read = |seen: &mut Seen| {
        truth.wait(Duration::from_millis(20));
        truth.drain(|t| seen.truth.push(t)).unwrap();
        motor.drain(|s| seen.states.push(s)).unwrap();
        health
            .drain(|h| {
                if h.name.as_str() == gaze_fusion::service::PROCESS {
                    let from_motor = h.counter(heartbeat::fusion::STARTED_FROM_MOTOR);
                    let from_learnt = h.counter(heartbeat::fusion::STARTED_FROM_LEARNT);
                    seen.fusion = Some((h.pid, h.mode, from_motor, from_learnt));
                }
            })
            .unwrap();
    };
    let until = |seen: &mut Seen,
                 what: &str,
                 read: &mut dyn FnMut(&mut Seen),
                 f: &dyn Fn(&Seen) -> bool| {
        let start = Instant::now();
        while !f(seen) {
            assert!(
                start.elapsed() < WAIT,
                "timed out waiting for {what}\n{}",
                set.log()
            );
            read(seen);
        }
    };
    let sim_time = |seen: &Seen| seen.truth.last().map_or(0.0, |t| t.sim_time_s);

    // Steady state: the stimulus well into its steady part, fusion in full mode.
    until(
        &mut seen,
        "the stimulus's steady state in full mode",
        &mut read,
        &|s| sim_time(s) >= KILL_AT_S && s.fusion.is_some_and(|f| f.1 == Mode::Full as u32),
    );
    let old_pid = fusion_pid(&set).expect("fusion running");
    let killed_at = seen.truth.last().unwrap().t_ns;
    let old_states = seen.states.len();
    // SAFETY: a pid of the set this test started.
    assert_eq!(unsafe { libc::kill(old_pid as i32, libc::SIGKILL) }, 0);

    // The new fusion's first executed command: its seq starts again (the old one's rose to hundreds), and
    // every state read after the kill that carries an old command has a higher one.
    let last_old_seq = seen.states[..old_states]
        .iter()
        .rev()
        .find(|s| s.outcome == motor_outcome::EXECUTED)
        .map(|s| s.command_seq)
        .expect("commands executed before the kill");
    let is_new =
        move |s: &MotorState| s.outcome == motor_outcome::EXECUTED && s.command_seq < last_old_seq;
    until(
        &mut seen,
        "the new fusion's first executed command",
        &mut read,
        &|s| s.states[old_states..].iter().any(is_new),
    );
    let first = old_states + seen.states[old_states..].iter().position(is_new).unwrap();
    let restart_ns = seen.states[first].written_ns;
    // Its window, and a cycle's worth of truth beyond.
    until(
        &mut seen,
        "the residual windows after the restart",
        &mut read,
        &|s| {
            s.truth.last().is_some_and(|t| {
                t.t_ns > restart_ns + ((BACK_WITHIN_S + WINDOW_S + 0.1) * 1e9) as u64
            })
        },
    );
    let new_fusion = seen.fusion.expect("a heartbeat of the new fusion");

    // Every state from just before the kill to the end of the convergence was read: none was lost between
    // the held targets and the new fusion's first.
    let states = &seen.states[old_states.saturating_sub(1)..];
    for w in states.windows(2) {
        assert_eq!(
            w[1].seq,
            w[0].seq + 1,
            "motor states lost while reading (the test was held off the CPU for a quarter second)"
        );
    }
    let held = eye_targets(&seen.states[first - 1]);
    let step = |a: &[f64; 6], b: &[f64; 6]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
            .to_degrees()
    };
    let first_step = step(&eye_targets(&seen.states[first]), &held);
    // Each later command of the convergence, cycle to cycle.
    let converging: Vec<&MotorState> = seen.states[first..]
        .iter()
        .filter(|s| s.outcome == motor_outcome::EXECUTED)
        .take_while(|s| s.written_ns < restart_ns + (BACK_WITHIN_S * 1e9) as u64)
        .collect();
    let max_step = converging
        .windows(2)
        .map(|w| step(&eye_targets(w[1]), &eye_targets(w[0])))
        .fold(0.0, f64::max);

    let steady = residual(
        seen.truth
            .iter()
            .filter(|t| t.t_ns <= killed_at && t.t_ns + (WINDOW_S * 1e9) as u64 > killed_at)
            .map(error_deg),
    );
    let from = restart_ns + (BACK_WITHIN_S * 1e9) as u64;
    let after = residual(
        seen.truth
            .iter()
            .filter(|t| t.t_ns >= from && t.t_ns < from + (WINDOW_S * 1e9) as u64)
            .map(error_deg),
    );
    let worst_converging = seen
        .truth
        .iter()
        .filter(|t| t.t_ns >= restart_ns && t.t_ns < from)
        .map(error_deg)
        .fold(0.0, f64::max);
    let outage_ms = (restart_ns - killed_at) as f64 / 1e6;
    eprintln!(
        "kill at sim {:.2} s; new fusion commanding {outage_ms:.0} ms later (started from the motor: {:?}); \
         first step {first_step:.3}°, largest step in the next {BACK_WITHIN_S} s {max_step:.3}° over {} cycles; \
         residual steady RMS {:.3}° median {:.3}° ({} samples), from {BACK_WITHIN_S} s after the restart \
         RMS {:.3}° median {:.3}° ({} samples), ratio RMS {:.2} median {:.2}; worst error while converging \
         {worst_converging:.2}°",
        KILL_AT_S,
        new_fusion.2,
        converging.len(),
        steady.rms,
        steady.median,
        steady.n,
        after.rms,
        after.median,
        after.n,
        after.rms / steady.rms,
        after.median / steady.median,
    );
    assert_ne!(
        i64::from(new_fusion.0),
        old_pid,
        "a heartbeat of the new fusion"
    );
    assert_eq!(
        new_fusion.2,
        Some(1),
        "the new fusion started from the drives' targets"
    );
    assert_eq!(
        new_fusion.3,
        Some(1),
        "the new fusion took over what the killed one had learnt (config/sim.toml's --learnt)"
    );
    assert!(
        first_step <= 1.0,
        "the restart commanded a step of {first_step:.3}° (held {held:?})"
    );
    assert!(
        steady.n as f64 > WINDOW_S * 30.0 && after.n as f64 > WINDOW_S * 30.0,
        "truth samples: {} steady, {} after",
        steady.n,
        after.n
    );
    // Back within 2× the steady residual, judged on the medians: this VM's vCPU stops for ~100 ms at times
    // (steal time), and a 2° transient of a tenth of a second moves a 12 s RMS of 0.2° by half, in either
    // window, while a law that has not converged keeps its median up as much as its RMS. The RMS is bounded
    // too, far above a stall's share and far below a law that lost the eyes.
    assert!(
        after.median <= 2.0 * steady.median,
        "median residual {:.3}° from {BACK_WITHIN_S} s after the restart, steady {:.3}°",
        after.median,
        steady.median
    );
    assert!(
        after.rms <= 1.0,
        "RMS residual {:.3}° from {BACK_WITHIN_S} s after the restart (steady {:.3}°)",
        after.rms,
        steady.rms
    );

    drop((truth, motor, health, bus));
    set.ctl(&["shutdown"]);
    assert!(
        set.sup.wait_timeout(Duration::from_secs(60)).is_some(),
        "the supervisor did not stop"
    );
}
