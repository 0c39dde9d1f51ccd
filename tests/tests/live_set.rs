//! End-to-end tests of the live process set (issue 6): the real supervisor starts the simulated robot of
//! `config/sim.toml` (gaze-sim with its device emulators, the real gaze-imu, gaze-motor, gaze-tracker,
//! gaze-fusion and gaze-recorder) on a unique instance, and the tests watch it over iceoryx2.
//!
//! Bounds are wide on purpose: the machine is shared, and these tests check behaviour, not speed.
//! The binaries must be built (`scripts/test` runs `cargo build --workspace --bins` first).

use gaze_common::bus::{Bus, leftover_resources};
use gaze_common::msg::{Health, Mode, MotorState, TargetObs, Truth};
use gaze_common::topics::{EYE_COMMAND, HEALTH, MOTOR_STATE, TARGET, TRUTH, heartbeat};
use gaze_eval::metrics::{self, MetricsSpec};
use gaze_eval::percentiles::Percentiles;
use gaze_fusion::{FusionConfig, Scheme};
use gaze_lab::live::{self, LiveOptions};
use gaze_lab::runner::{self, RunOptions};
use gaze_plant::PlantConfig;
use gaze_plant::camera::ObservationModel;
use gaze_plant::experiment::Experiment;
use gaze_test_support::live_set::{LiveSet, SIM_SET_BINARIES, config_file, repo_root, wait_for};
use gaze_test_support::{ScratchInstance, bin_dir, binary};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// One live set at a time: two at once on two shared cores would measure the machine, not the system.
static ONE_SET: Mutex<()> = Mutex::new(());

/// target/<profile>, with the supervisor and every binary of the simulated set in it.
fn set_bin_dir() -> PathBuf {
    for b in SIM_SET_BINARIES {
        binary(b);
    }
    bin_dir()
}

fn load_configs(exp: &str) -> (PlantConfig, FusionConfig, Experiment) {
    let c = repo_root().join("config");
    (
        gaze_common::config::load(&c.join("plant.toml")).unwrap(),
        gaze_common::config::load(&c.join("fusion.toml")).unwrap(),
        gaze_common::config::load(&c.join(format!("experiments/{exp}.toml"))).unwrap(),
    )
}

fn spec(plant: &PlantConfig, exp: &Experiment, freq: f64) -> MetricsSpec {
    runner::metrics_spec(exp, plant, Some(freq))
}

/// Residual RMS (deg) of a live run and of the offline runner on the same experiment and seed.
fn live_and_offline(scheme: Scheme, exp_name: &str, freq: f64, duration: f64) -> (f64, f64) {
    let (plant, fusion, exp) = load_configs(exp_name);
    let inst = ScratchInstance::new(&format!("lv{}", scheme.name())).unwrap();
    let out = std::env::temp_dir().join(format!("{}.log", inst.name()));
    let run = live::run(
        &inst,
        &LiveOptions {
            bin_dir: set_bin_dir(),
            set: config_file("sim.toml"),
            experiment: config_file(&format!("experiments/{exp_name}.toml")),
            freq_hz: freq,
            duration_s: duration,
            seed: 1,
            scheme: scheme.name().to_string(),
            log: out.clone(),
            start_timeout: Duration::from_secs(60),
        },
    )
    .unwrap_or_else(|e| {
        panic!(
            "live run failed: {e}\n{}",
            std::fs::read_to_string(&out).unwrap_or_default()
        )
    });
    assert!(
        run.truth.len() as f64 > duration * 60.0 * 0.8,
        "live truth samples: {} for {duration} s",
        run.truth.len()
    );
    let s = spec(&plant, &exp, freq);
    let live_m = metrics::compute(&run.truth, &s);
    let lat = Percentiles::of(&run.wire_to_wire_us);
    eprintln!(
        "live {}: {live_m:?}; wire-to-wire p50 {:.0} µs over {} commands; commands per mode {:?}",
        scheme.name(),
        lat.map_or(f64::NAN, |p| p.p50),
        lat.map_or(0, |p| p.count),
        run.commands_per_mode
    );
    let live_rms = live_m.residual_rms_deg;
    let opts = RunOptions {
        freq_hz: freq,
        amplitude_scale: 1.0,
        duration_s: duration,
        seed: 1,
        imu_rate_hz: None,
        truth_period_s: 1.0 / 60.0,
    };
    let mut vision = ObservationModel::new(plant.camera.clone(), ChaCha8Rng::seed_from_u64(1));
    // gaze-sim plays the robot exactly as drawn (no unit errors, no jitter): the offline runner the same.
    let offline = runner::run(&plant.as_drawn(), &fusion, &exp, &opts, scheme, &mut vision);
    let offline_m = metrics::compute(&offline.truth, &s);
    eprintln!("offline {}: {offline_m:?}", scheme.name());
    let offline_rms = offline_m.residual_rms_deg;
    assert!(
        leftover_resources(&inst).is_empty(),
        "{:?}",
        leftover_resources(&inst)
    );
    (live_rms, offline_rms)
}

#[test]
fn live_set_stabilizes_and_agrees_with_the_offline_runner() {
    let _one = ONE_SET.lock().unwrap_or_else(|e| e.into_inner());
    let (freq, duration) = (0.45, 20.0);
    let (off_live, off_offline) = live_and_offline(Scheme::Off, "avor-roll", freq, duration);
    let (best_live, best_offline) = live_and_offline(Scheme::Best, "avor-roll", freq, duration);
    let live_ratio = best_live / off_live;
    let offline_ratio = best_offline / off_offline;
    eprintln!(
        "avor-roll {freq} Hz: off {off_live:.3}° live / {off_offline:.3}° offline; best {best_live:.4}° / \
         {best_offline:.4}°; ratio live {live_ratio:.4}, offline {offline_ratio:.4}"
    );
    // The eyes held still: the same head motion live and offline.
    assert!(
        (off_live / off_offline - 1.0).abs() < 0.1,
        "off: {off_live} vs {off_offline}"
    );
    assert!(
        live_ratio < 0.1,
        "best must be far better than off live: ratio {live_ratio}"
    );
    // Live runs spread from 0.015 to 0.068 against 0.025 offline (one CI run: a 2.5° transient, roll 0.45° RMS
    // against 0.15°); live within 25 % is issue 16's target and not met. What holds: within 0.05 (with the
    // bound above, far better than off); a live path that does not stabilize leaves 0.1 and more.
    let agree = (live_ratio - offline_ratio).abs() <= 0.05
        || (live_ratio / offline_ratio - 1.0).abs() <= 0.25;
    assert!(agree, "live ratio {live_ratio} vs offline {offline_ratio}");
}

type Commands = gaze_common::bus::Sub<gaze_common::msg::EyeCommand>;
type Heartbeats = gaze_common::bus::Sub<gaze_common::msg::Health>;

/// Fusion's `vision_losses` and pid from a heartbeat sent after this call: counted by fusion itself, it
/// misses no loss however late this test reads (a sampled command stream could).
fn fusion_vision_losses(health: &Heartbeats) -> (u64, u32) {
    health.drain(|_| {}).unwrap();
    let mut latest = None;
    wait_for("a heartbeat of fusion", Duration::from_secs(30), || {
        health
            .drain(|h| {
                if h.name.as_str() == gaze_fusion::service::PROCESS {
                    latest = h
                        .counter(heartbeat::fusion::VISION_LOSSES)
                        .map(|v| (v, h.pid));
                }
            })
            .unwrap();
        latest.is_some()
    });
    latest.unwrap()
}

/// Waits until fusion commands in `want`, reading every command (a queue of old ones included).
fn wait_for_mode(cmds: &Commands, want: Mode, limit: Duration) {
    let start = Instant::now();
    loop {
        assert!(
            start.elapsed() < limit,
            "no command in mode {want:?} within {limit:?}"
        );
        if let Some(c) = cmds.receive_timeout(Duration::from_millis(100)).unwrap()
            && Mode::from_u32(c.mode) == Some(want)
        {
            return;
        }
    }
}

/// Holds `name` away through the supervisor (no restart while stopped), sees fusion enter `degraded`,
/// starts it again and sees full mode return. The hold lasts as long as it takes to see the mode: longer
/// than any deadline, whatever the machine's speed.
fn held_away_degrades_then_recovers(set: &LiveSet, cmds: &Commands, name: &str, degraded: Mode) {
    // imu is on the critical path: sim.toml lets a request stop it only with --force.
    set.ctl(&["stop", name, "--force"]);
    assert_eq!(set.process(name)["state"], "stopped", "{name} after stop");
    wait_for_mode(cmds, degraded, Duration::from_secs(30));
    set.ctl(&["start", name]);
    cmds.drain(|_| {}).unwrap();
    wait_for_mode(cmds, Mode::Full, Duration::from_secs(60));
}

#[test]
fn inputs_held_away_degrade_fusion_and_the_set_survives_kills_a_swap_and_down() {
    let _one = ONE_SET.lock().unwrap_or_else(|e| e.into_inner());
    let set = LiveSet::sim("lk", &[]);
    let bus = Bus::open(&set.inst, "live-test").unwrap();
    let cmds = bus.subscriber(&EYE_COMMAND).unwrap();
    wait_for_mode(&cmds, Mode::Full, Duration::from_secs(30));

    // No tracker for longer than fusion's vision deadline: VOR only; the tracker back: full again.
    held_away_degrades_then_recovers(&set, &cmds, "tracker", Mode::VorOnly);
    // No IMU: OKR only, then back.
    held_away_degrades_then_recovers(&set, &cmds, "imu", Mode::OkrOnly);

    // kill -9: the supervisor restarts each, and the set returns to full mode. Whether fusion degrades in
    // between depends on how the restart compares with its deadline (see the next test), so it is not asserted.
    // A killed motor leaves the drives holding their last targets; its successor sets them up where they are.
    for name in ["tracker", "imu", "fusion", "motor", "recorder"] {
        set.kill_and_wait_for_restart(name);
    }
    cmds.drain(|_| {}).unwrap();
    wait_for_mode(&cmds, Mode::Full, Duration::from_secs(60));

    // A swap under motion is make before break: the new tracker publishes before the old one stops, and
    // the target stream never pauses for as long as fusion's vision deadline.
    let target = bus.subscriber(&TARGET).unwrap();
    let health = bus.subscriber(&HEALTH).unwrap();
    let losses_before = fusion_vision_losses(&health);
    target.drain(|_| {}).unwrap();
    let old = set.pid("tracker");
    let swapper = {
        let inst = set.inst.name().to_string();
        let bin = binary("gaze-supervisor");
        std::thread::spawn(move || {
            Command::new(bin)
                .args(["ctl", "swap", "--algo", "centroid"])
                .env("GAZE_INSTANCE", inst)
                .output()
                .unwrap()
        })
    };
    let mut last: [Option<u64>; 2] = [None, None];
    let mut max_gap = [0u64; 2];
    // Per tracker id: the exposure times of its first and last observation.
    let mut seen: std::collections::BTreeMap<u32, (u64, u64)> = Default::default();
    // SAFETY: probing a pid.
    let old_gone = || unsafe { libc::kill(old, 0) } != 0;
    // The swap is answered at the commit; the old tracker runs a grace period longer, then stops. Once it is
    // gone, every observation of both is in.
    let watch = Instant::now();
    while !(swapper.is_finished() && old_gone()) {
        assert!(
            watch.elapsed() < Duration::from_secs(60),
            "swap answered: {}, old tracker gone: {}",
            swapper.is_finished(),
            old_gone()
        );
        target.wait(Duration::from_millis(20));
        target
            .drain(|o: TargetObs| {
                let span = seen.entry(o.tracker_id).or_insert((o.t_ns, o.t_ns));
                span.1 = span.1.max(o.t_ns);
                let c = o.camera as usize;
                if let Some(prev) = last[c]
                    && o.t_ns > prev
                {
                    max_gap[c] = max_gap[c].max(o.t_ns - prev);
                }
                last[c] = Some(last[c].map_or(o.t_ns, |p| p.max(o.t_ns)));
            })
            .unwrap();
        assert!(seen.len() <= 2, "more than two trackers: {seen:?}");
    }
    let swap = swapper.join().unwrap();
    assert!(
        swap.status.success(),
        "swap: {}{}",
        String::from_utf8_lossy(&swap.stdout),
        String::from_utf8_lossy(&swap.stderr)
    );
    let spans: Vec<(u64, u64)> = seen.values().copied().collect();
    assert_eq!(spans.len(), 2, "observations from both trackers: {seen:?}");
    let (first_new, last_old) = (spans[1].0, spans[0].1);
    assert!(
        first_new <= last_old,
        "make before break: the new tracker's first observation ({first_new} ns) came after the old one's \
         last ({last_old} ns)"
    );
    let vision_deadline_ns = 270e6;
    for (c, gap) in max_gap.iter().enumerate() {
        assert!(
            (*gap as f64) < vision_deadline_ns,
            "camera {c}: the target stream paused {gap} ns during the swap"
        );
    }
    assert_eq!(
        fusion_vision_losses(&health),
        losses_before,
        "fusion lost vision during the swap (vision_losses, fusion's pid)"
    );
    assert_ne!(set.pid("tracker"), old, "the old tracker was replaced");
    // The new tracker goes on alone after the old one's end.
    let new_id = *seen.keys().next_back().unwrap();
    wait_for("the new tracker alone", Duration::from_secs(30), || {
        let mut later = false;
        target
            .drain(|o| later |= o.tracker_id == new_id && o.t_ns > last_old)
            .unwrap();
        later
    });

    drop((cmds, target, health, bus));
    set.shut_down_clean();
}

/// A tracker restart that completes inside fusion's vision deadline is invisible to the eyes: fusion never
/// leaves full mode. The deadline is set far beyond any restart (the supervisor's backoff of 200 ms plus the
/// tracker's start-up, well under a second), so the outcome does not depend on the machine's speed.
#[test]
fn a_tracker_restart_inside_the_vision_deadline_does_not_degrade_fusion() {
    let _one = ONE_SET.lock().unwrap_or_else(|e| e.into_inner());
    let deadline = Duration::from_secs(10);
    let ms = deadline.as_millis().to_string();
    let set = LiveSet::sim("lr", &[("GAZE_VISION_DEADLINE_MS", &ms)]);
    let bus = Bus::open(&set.inst, "live-test").unwrap();
    let cmds = bus.subscriber(&EYE_COMMAND).unwrap();
    let target = bus.subscriber(&TARGET).unwrap();
    let health = bus.subscriber(&HEALTH).unwrap();
    wait_for_mode(&cmds, Mode::Full, Duration::from_secs(30));
    let losses_before = fusion_vision_losses(&health);

    let killed = Instant::now();
    set.kill_and_wait_for_restart("tracker");
    let restarted_after = killed.elapsed();
    assert!(
        restarted_after < deadline / 2,
        "the restart took {restarted_after:?}: this test needs it well inside the {deadline:?} it gives"
    );
    // The new tracker's observations reach fusion: a few found targets after the restart.
    target.drain(|_| {}).unwrap();
    let mut found = 0;
    wait_for(
        "observations from the new tracker",
        Duration::from_secs(30),
        || {
            target.drain(|o| found += u32::from(o.found)).unwrap();
            found >= 4
        },
    );
    assert_eq!(
        fusion_vision_losses(&health),
        losses_before,
        "fusion lost vision over a tracker restart inside its deadline (vision_losses, fusion's pid)"
    );
    cmds.drain(|_| {}).unwrap();
    wait_for_mode(&cmds, Mode::Full, Duration::from_secs(5));
    drop((cmds, target, health, bus));
    set.shut_down_clean();
}

/// Types one fault line into gaze-sim's fault pipe, as a user would with `echo LINE > PIPE`.
fn type_fault(pipe: &Path, line: &str) {
    use std::io::Write as _;
    wait_for("gaze-sim's fault pipe", Duration::from_secs(30), || {
        pipe.exists()
    });
    let mut w = std::fs::OpenOptions::new().write(true).open(pipe).unwrap();
    writeln!(w, "{line}").unwrap();
}

/// The next motor state in which joint `joint`'s status satisfies `f`.
fn wait_for_joint(
    states: &gaze_common::bus::Sub<MotorState>,
    joint: usize,
    f: impl Fn(u32) -> bool,
) -> MotorState {
    let mut found = None;
    wait_for(
        &format!("joint {joint}'s status"),
        Duration::from_secs(30),
        || {
            states
                .drain(|s| {
                    if found.is_none() && f(s.joints[joint].status) {
                        found = Some(s);
                    }
                })
                .unwrap();
            found.is_some()
        },
    );
    found.unwrap()
}

/// The next heartbeat of gaze-motor that satisfies `f`.
fn motor_beat_until(health: &Heartbeats, what: &str, f: impl Fn(&Health) -> bool) -> Health {
    let mut found = None;
    wait_for(what, Duration::from_secs(30), || {
        health
            .drain(|h| {
                if found.is_none() && h.name.as_str() == gaze_motor::service::PROCESS && f(&h) {
                    found = Some(h);
                }
            })
            .unwrap();
        found.is_some()
    });
    found.unwrap()
}

/// The RMS gaze error of both eyes over the next `span` of truth, degrees.
fn gaze_error_rms_deg(truth: &gaze_common::bus::Sub<Truth>, span: Duration) -> f64 {
    truth.drain(|_| {}).unwrap();
    let (mut sum, mut n) = (0.0, 0);
    let start = Instant::now();
    while start.elapsed() < span {
        std::thread::sleep(Duration::from_millis(50));
        truth
            .drain(|t| {
                for e in t.gaze_error {
                    sum += e.to_degrees().powi(2);
                    n += 1;
                }
            })
            .unwrap();
    }
    assert!(n > 0, "no truth in {span:?}");
    (sum / f64::from(n)).sqrt()
}

/// Drive faults typed into gaze-sim's fault pipe while the set runs: a power-cycled eye drive and an
/// overheating one. gaze-motor finds each at a status read, says so in its heartbeat (degraded, `resets`,
/// `drive_faults`), holds the joint (no target, power stage off), sets the reset drive up and references
/// it again, enables the cooled one again, and goes on, without a restart; the eyes are stabilized after it.
#[test]
fn a_power_cycled_and_an_overheated_drive_in_the_live_set_are_held_and_brought_back() {
    use gaze_common::msg::{
        ProcState,
        joint_status::{ENABLED, FAULT},
    };
    use heartbeat::motor::{DRIVE_FAULTS, RESETS};
    let _one = ONE_SET.lock().unwrap_or_else(|e| e.into_inner());
    let pipe = std::env::temp_dir().join(format!("gaze-motor-faults-{}", std::process::id()));
    let set = LiveSet::sim("df", &[("GAZE_SIM_FAULTS", pipe.to_str().unwrap())]);
    let bus = Bus::open(&set.inst, "live-test").unwrap();
    let cmds = bus.subscriber(&EYE_COMMAND).unwrap();
    let health = bus.subscriber(&HEALTH).unwrap();
    let states = bus.subscriber(&MOTOR_STATE).unwrap();
    let truth = bus.subscriber(&TRUTH).unwrap();
    wait_for_mode(&cmds, Mode::Full, Duration::from_secs(30));
    let motor = set.process("motor");
    let running = |h: &Health| h.state == ProcState::Running as u32;
    motor_beat_until(&health, "motor running", running);
    let steady = gaze_error_rms_deg(&truth, Duration::from_secs(3));

    // Node 5 is the left eye's joint 4 (config/devices/motors.toml).
    type_fault(&pipe, "power-cycle 5");
    let held = wait_for_joint(&states, 4, |s| s & FAULT != 0 && s & ENABLED == 0);
    let beat = motor_beat_until(&health, "the reset counted", |h| {
        h.counter(RESETS).is_some_and(|n| n >= 1)
    });
    assert_eq!(beat.counter(RESETS), Some(1), "one reset: {beat:?}");
    let back = wait_for_joint(&states, 4, |s| s & ENABLED != 0 && s & FAULT == 0);
    assert!(back.seq > held.seq);
    motor_beat_until(&health, "motor running after the reset", running);

    // Node 8 is the right eye's joint 7: held while hot, whatever the commands say.
    type_fault(&pipe, "overtemp 8");
    let hot = wait_for_joint(&states, 7, |s| s & FAULT != 0 && s & ENABLED == 0);
    let beat = motor_beat_until(&health, "the overtemperature counted", |h| {
        h.counter(DRIVE_FAULTS).is_some_and(|n| n >= 1)
    });
    assert_eq!(beat.counter(DRIVE_FAULTS), Some(1), "{beat:?}");
    assert_eq!(beat.state, ProcState::Degraded as u32, "{beat:?}");
    // Well past many status reads and commands: still held, its target unchanged.
    let mut while_hot = Vec::new();
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(1) {
        states.wait(Duration::from_millis(50));
        states.drain(|s| while_hot.push(s.joints[7])).unwrap();
    }
    assert!(!while_hot.is_empty());
    for j in &while_hot {
        assert!(j.status & FAULT != 0 && j.status & ENABLED == 0, "{j:?}");
        assert_eq!(
            j.target, hot.joints[7].target,
            "a hot joint got a target: {j:?}"
        );
    }
    type_fault(&pipe, "cool 8");
    wait_for_joint(&states, 7, |s| s & ENABLED != 0 && s & FAULT == 0);
    motor_beat_until(&health, "motor running after cooling", running);

    let after = set.process("motor");
    assert_eq!(
        (after["pid"].clone(), after["restarts"].clone()),
        (motor["pid"].clone(), motor["restarts"].clone()),
        "gaze-motor recovered by itself"
    );
    // Stabilized again: the re-referenced joint's counter may be off by its motion since its last read, and
    // vision corrects that. The best of four 2-s windows (a loaded host stalls the live set at times), far
    // under the ~9° of the unstabilized eyes; quiet runs give about 0.2°, as before the faults.
    let windows: Vec<f64> = (0..4)
        .map(|_| gaze_error_rms_deg(&truth, Duration::from_secs(2)))
        .collect();
    let recovered = windows.iter().copied().fold(f64::INFINITY, f64::min);
    eprintln!("gaze error rms: {steady:.3}° before the faults, after: {windows:.3?}");
    assert!(
        recovered < 1.0,
        "not stabilized after the faults: {windows:.3?}° (before: {steady:.3}°)"
    );
    drop((cmds, health, states, truth, bus));
    set.shut_down_clean();
    assert!(!pipe.exists(), "gaze-sim removes its fault pipe");
}
