//! The remote tracker across real network namespaces (issue 18): two namespaces joined by a veth pair, the
//! simulated robot of config/remote-tracker.toml in one (its tracker's place taken by gaze-bridge
//! `tracker-link`), the tracker host in the other (gaze-bridge `tracker-host` and a normal gaze-tracker on an
//! instance of its own). Only zenoh over the veth joins the two: the namespaces share this machine's shared
//! memory, but the two sides are different instances, which never meet on the bus. Checked: the remote
//! tracker stabilizes as the local one does; a cut link costs what a stopped tracker costs, the robot's wire
//! to wire stays as it was and the bridge counts its drops; the observations are back within 2 s of the
//! link; the swap works across hosts both ways; a recorder on the tracker host records what crossed, the cut
//! in it.
//!
//! Needs root and `ip` (iproute2); without either the test says so and passes without running. Bounds are
//! wide: the machine is shared, and the test checks behaviour. The binaries must be built (`scripts/test`
//! builds them all).

use gaze_common::bus::{Bus, Instance, leftover_resources};
use gaze_common::clock::now_ns;
use gaze_common::msg::{Health, Mode, ProcState, Truth};
use gaze_common::topics::{EYE_COMMAND, HEALTH, MOTOR_STATE, TARGET};
use gaze_eval::metrics;
use gaze_eval::percentiles::Percentiles;
use gaze_fusion::{FusionConfig, Scheme};
use gaze_lab::live::{self, LiveOptions};
use gaze_lab::runner::{self, RunOptions};
use gaze_plant::PlantConfig;
use gaze_plant::camera::ObservationModel;
use gaze_plant::experiment::Experiment;
use gaze_recorder::channel::Channel;
use gaze_test_support::live_set::{SIM_SET_BINARIES, config_file, repo_root};
use gaze_test_support::netns::{HOST_IP, Namespaces};
use gaze_test_support::{ScratchInstance, bin_dir, binary};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

const PORT: u16 = 7448;

fn load_configs() -> (PlantConfig, FusionConfig, Experiment) {
    let c = repo_root().join("config");
    (
        gaze_common::config::load(&c.join("plant.toml")).unwrap(),
        gaze_common::config::load(&c.join("fusion.toml")).unwrap(),
        gaze_common::config::load(&c.join("experiments/combined.toml")).unwrap(),
    )
}

/// What the test sees of the robot's bus while the set runs.
#[derive(Default)]
struct Watch {
    /// When an observation that found the target was published on the robot.
    observations: Vec<Instant>,
    /// Fusion's commands while vision was away (from 0.5 s after the cut to the return), by mode.
    vor_only_in_cut: u64,
    full_in_cut: u64,
    /// Wire to wire of the robot's executed commands (ms), in the steady part before the cut and in the cut.
    wire_to_wire_before: Vec<f64>,
    wire_to_wire_in_cut: Vec<f64>,
    /// The latest `dropped` of the robot bridge's left camera, and its value at the cut and at the return.
    dropped: Option<u64>,
    dropped_at_cut: Option<u64>,
    dropped_at_return: Option<u64>,
    cut: Option<Instant>,
    back: Option<Instant>,
    /// The swaps to the local tracker and back (remote run only): when they began, their answers, and
    /// fusion's VOR-only commands from then on.
    swap_began: Option<Instant>,
    swaps: Option<std::thread::JoinHandle<Vec<(bool, String)>>>,
    vor_only_in_swap: u64,
}

const FREQ: f64 = 0.25;
const DURATION: f64 = 55.0;
const CUT_AT: f64 = 25.0;
/// Wire to wire before the cut is taken from here on (the set has settled).
const STEADY_FROM: f64 = 10.0;
const CUT_S: f64 = 5.0;
/// The remote run swaps to a local tracker here, and back to the remote one once that swap is done.
const SWAP_AT: f64 = 45.0;

/// `gaze-supervisor ctl ARGS` on `instance`: whether it succeeded, and what it printed.
fn ctl(instance: &Instance, args: &[&str]) -> (bool, String) {
    let out = Command::new(binary("gaze-supervisor"))
        .arg("ctl")
        .args(args)
        .env(Instance::ENV, instance.name())
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    (out.status.success(), text)
}

/// One live run of `set` on `robot` (combined, `best`, seed 1): vision taken away by `cut(false)` at
/// `CUT_AT` of the stimulus and given back by `cut(true)` `CUT_S` later; with `swap`, at `SWAP_AT` the
/// tracker swapped to the local triangle tracker and then back to `remote`.
fn live_run(
    robot: &Instance,
    bin_dir: PathBuf,
    set: &str,
    log: &Path,
    swap: bool,
    mut cut: impl FnMut(bool),
) -> (live::LiveRun, Watch) {
    let bus = Bus::open(robot, "remote-test").unwrap();
    let observations = bus.polled_subscriber(&TARGET).unwrap();
    let commands = bus.polled_subscriber(&EYE_COMMAND).unwrap();
    let motor_states = bus.polled_subscriber(&MOTOR_STATE).unwrap();
    let health = bus.polled_subscriber(&HEALTH).unwrap();
    let mut w = Watch::default();
    let bridge_dropped = |h: &Health| {
        (h.name.as_str() == "bridge-tracker-link" && h.state != ProcState::Stopped as u32)
            .then(|| h.counter("out camera/left dropped"))
            .flatten()
    };
    let run = live::run_with(
        robot,
        &LiveOptions {
            bin_dir,
            set: config_file(set),
            experiment: config_file("experiments/combined.toml"),
            freq_hz: FREQ,
            duration_s: DURATION,
            seed: 1,
            scheme: Scheme::Best.name().to_string(),
            log: log.to_path_buf(),
            start_timeout: Duration::from_secs(90),
        },
        |t, _| {
            let now = Instant::now();
            let in_cut =
                w.cut.is_some_and(|c| now > c + Duration::from_millis(500)) && w.back.is_none();
            observations
                .drain(|o| {
                    if o.found {
                        w.observations.push(now);
                    }
                })
                .unwrap();
            commands
                .drain(|c| match Mode::from_u32(c.mode) {
                    Some(Mode::VorOnly) if in_cut => w.vor_only_in_cut += 1,
                    Some(Mode::Full) if in_cut => w.full_in_cut += 1,
                    Some(Mode::VorOnly) if w.swap_began.is_some() => w.vor_only_in_swap += 1,
                    _ => {}
                })
                .unwrap();
            motor_states
                .drain(|m| {
                    let Some(ns) = m.wire_to_wire_ns() else {
                        return;
                    };
                    let ms = ns as f64 * 1e-6;
                    if in_cut {
                        w.wire_to_wire_in_cut.push(ms);
                    } else if w.cut.is_none() && t > STEADY_FROM {
                        w.wire_to_wire_before.push(ms);
                    }
                })
                .unwrap();
            health
                .drain(|h| {
                    if let Some(d) = bridge_dropped(&h) {
                        w.dropped = Some(d);
                    }
                })
                .unwrap();
            if t >= CUT_AT && w.cut.is_none() {
                w.dropped_at_cut = w.dropped;
                cut(false);
                w.cut = Some(Instant::now());
            }
            if t >= CUT_AT + CUT_S && w.back.is_none() {
                cut(true);
                w.back = Some(Instant::now());
                w.dropped_at_return = w.dropped;
            }
            if swap && t >= SWAP_AT && w.swaps.is_none() {
                // In a thread: a swap's answer waits for the new tracker's first observation.
                let inst = robot.clone();
                w.swap_began = Some(Instant::now());
                w.swaps = Some(std::thread::spawn(move || {
                    ["triangle", "remote"]
                        .map(|algo| ctl(&inst, &["swap", "--algo", algo]))
                        .to_vec()
                }));
            }
        },
    )
    .unwrap_or_else(|e| {
        let dir = log.parent().unwrap();
        panic!(
            "live run of {set} failed: {e}\n{}\n{}",
            std::fs::read_to_string(log).unwrap_or_default(),
            std::fs::read_to_string(dir.join("host-bridge.log.err")).unwrap_or_default()
        )
    });
    (run, w)
}

/// The window's residual of `truth` against the eyes held fixed (`off`).
fn ratio(truth: &[Truth], off: &[Truth], spec: &metrics::MetricsSpec, from: f64, to: f64) -> f64 {
    metrics::residual_rms_between(truth, spec, from, to)
        / metrics::residual_rms_between(off, spec, from, to)
}

/// Within 25 % of each other, or `abs` apart.
fn agree(a: f64, b: f64, abs: f64) -> bool {
    (a - b).abs() <= abs || (a / b - 1.0).abs() <= 0.25
}

#[test]
fn a_tracker_in_another_namespace_stabilizes_the_set_as_a_local_one_and_a_cut_link_costs_what_a_stopped_tracker_does()
 {
    let ns = match Namespaces::create() {
        Ok(ns) => ns,
        Err(why) => {
            eprintln!("SKIPPED: {why}");
            return;
        }
    };
    for b in SIM_SET_BINARIES.iter().chain(&["gaze-bridge"]) {
        binary(b);
    }
    let robot = ScratchInstance::new("rmr").unwrap();
    let host = ScratchInstance::new("rmh").unwrap();
    let local = ScratchInstance::new("rml").unwrap();
    let dir = std::env::temp_dir().join(robot.name());
    std::fs::create_dir_all(&dir).unwrap();

    // The tracker host: its bridge and a triangle tracker, at the local tracker's FIFO priority (its own
    // machine would give it a CPU of its own; here it shares the robot's two).
    let listen = format!("tcp/{HOST_IP}:{PORT}");
    let connect = listen.clone();
    let tracker_config = config_file("tracker.toml");
    let host_bridge = ns.tracker_host_bridge(&host, &listen, &robot, &[], &dir);
    let host_tracker = ns.tracker_on_host(&host, &tracker_config, &dir);
    // And a recorder there, as on a user's laptop: what crossed and what the tracker made of it.
    let recording = dir.join("host.mcap");
    let host_recorder = ns.on_host(
        &host,
        "gaze-recorder",
        &["record", "--out", recording.to_str().unwrap()],
        &dir.join("host-recorder.log"),
    );
    let (remote, rw) = live_run(
        &robot,
        ns.supervisor_dir(
            &dir,
            &[
                ("GAZE_BRIDGE_CONNECT", &connect),
                ("GAZE_BRIDGE_PEER_INSTANCE", host.name()),
            ],
        ),
        "remote-tracker.toml",
        &dir.join("supervisor.log"),
        true,
        |up| ns.set_link(up),
    );
    drop((host_recorder, host_tracker, host_bridge));

    // The same on one machine with the local tracker, stopped for the cut as a request stops it.
    let stop_start = |up: bool| {
        let what = if up { "start" } else { "stop" };
        let (ok, text) = ctl(&local, &[what, "tracker"]);
        assert!(ok, "ctl {what} tracker: {text}");
    };
    let (local_run, lw) = live_run(
        &local,
        bin_dir(),
        "sim.toml",
        &dir.join("local.log"),
        false,
        stop_start,
    );

    // The eyes held fixed, offline on the same robot and stimulus: the baseline of every ratio.
    let (plant, fusion, exp) = load_configs();
    let spec = runner::metrics_spec(&exp, &plant, Some(FREQ));
    let opts = RunOptions {
        freq_hz: FREQ,
        amplitude_scale: 1.0,
        duration_s: DURATION,
        seed: 1,
        imu_rate_hz: None,
        truth_period_s: 1.0 / 60.0,
    };
    let mut vision = ObservationModel::new(plant.camera.clone(), ChaCha8Rng::seed_from_u64(1));
    let off = runner::run(
        &plant.as_drawn(),
        &fusion,
        &exp,
        &opts,
        Scheme::Off,
        &mut vision,
    )
    .truth;
    let windows = [
        ("before the cut", spec.steady_from_s, CUT_AT),
        ("in the cut", CUT_AT + 0.5, CUT_AT + CUT_S),
        ("after it", CUT_AT + CUT_S + 3.0, SWAP_AT),
    ];
    let ratios = windows.map(|(_, a, b)| {
        (
            ratio(&remote.truth, &off, &spec, a, b),
            ratio(&local_run.truth, &off, &spec, a, b),
        )
    });
    let (cut, back) = (rw.cut.unwrap(), rw.back.unwrap());
    let in_link_cut = rw
        .observations
        .iter()
        .filter(|&&t| t > cut + Duration::from_millis(500) && t < back)
        .count();
    let recovery = rw
        .observations
        .iter()
        .find(|&&t| t > back)
        .map(|&t| t - back);
    for ((name, a, b), (r, l)) in windows.iter().zip(ratios) {
        eprintln!("residual ratio {name} ({a}–{b} s): remote tracker {r:.4}, local {l:.4}");
    }
    eprintln!(
        "cut: remote {} VOR-only / {} full commands, {in_link_cut} observations, back {recovery:?} after the \
         link; local {} / {}; the bridge's dropped frames {:?} at the cut, {:?} at the return; commands per \
         mode remote {:?}, local {:?}",
        rw.vor_only_in_cut,
        rw.full_in_cut,
        lw.vor_only_in_cut,
        lw.full_in_cut,
        rw.dropped_at_cut,
        rw.dropped_at_return,
        remote.commands_per_mode,
        local_run.commands_per_mode
    );

    // The remote tracker closes the loop as the local one does.
    let [(before_r, before_l), (cut_r, cut_l), (after_r, after_l)] = ratios;
    // A tracker whose observations do not arrive leaves 0.86 (VOR-only). Two live runs on a shared machine
    // differ by more than the 25 % the issue asks for, which is the benchmark's figure (`scripts/bench
    // remote`): on one 2-vCPU VM the same set's ratio spread from 0.036 to 0.13 (the local tracker) and the
    // two runs of a test differed by up to 0.064. Checked: the remote tracker stabilizes (far from VOR-only)
    // and is not much worse than the local one: within 0.1 or 25 %.
    assert!(before_r < 0.25, "remote ratio {before_r}");
    assert!(
        agree(before_r, before_l, 0.1),
        "before the cut: remote {before_r} vs local {before_l}"
    );
    // The link cut: no observation crosses, fusion goes VOR-only as when the local tracker stops, the robot's
    // residual is what it is then (VOR-only is fusion's, not the bridge's), and the bridge counts its drops.
    assert_eq!(in_link_cut, 0, "observations while the link was down");
    assert!(
        rw.vor_only_in_cut > 0 && rw.full_in_cut == 0,
        "remote in the cut: {} vor-only, {} full",
        rw.vor_only_in_cut,
        rw.full_in_cut
    );
    assert!(
        lw.vor_only_in_cut > 0 && lw.full_in_cut == 0,
        "local in the cut: {} vor-only, {} full",
        lw.vor_only_in_cut,
        lw.full_in_cut
    );
    assert!(
        agree(cut_r, cut_l, 0.1),
        "in the cut: remote {cut_r} vs local {cut_l}"
    );
    // The critical path never waits on the bridge. A path that waited on the link would stop at the cut or
    // put tens of ms on most commands; a shared 2-vCPU machine puts a few ms on a few commands of any window
    // (stop 24's CI: p99 7.0 ms in the cut against 0.22 before, p50 0.06 against 0.10). So checked: fusion's
    // commands kept the IMU's rate through the cut, and the cut's median and p90 are those of before, with
    // margins; the p99 side by side is the benchmark's (`scripts/bench remote`, `robot_wire_to_wire_ms`).
    let w2w = |w: &Watch| {
        (
            Percentiles::of(&w.wire_to_wire_before).expect("wire to wire before the cut"),
            Percentiles::of(&w.wire_to_wire_in_cut).expect("wire to wire in the cut"),
        )
    };
    let (w2w_before, w2w_cut) = w2w(&rw);
    let ms = |p: &Percentiles| {
        format!(
            "p50 {:.2} p90 {:.2} p99 {:.2} max {:.2} ({} commands)",
            p.p50, p.p90, p.p99, p.max, p.count
        )
    };
    for (name, (before, in_cut)) in [("remote", (w2w_before, w2w_cut)), ("local", w2w(&lw))] {
        eprintln!(
            "{name} run, robot's wire to wire, ms: before the cut {}, in the cut {}",
            ms(&before),
            ms(&in_cut)
        );
    }
    // 4.5 s of commands at 60 Hz: 270.
    let nominal = (CUT_S - 0.5) * 60.0;
    assert!(
        w2w_cut.count as f64 > 0.8 * nominal,
        "{} commands executed in the cut, {nominal} at the IMU's rate",
        w2w_cut.count
    );
    assert!(
        w2w_cut.p50 <= 2.0 * w2w_before.p50 + 0.5 && w2w_cut.p90 <= 3.0 * w2w_before.p90 + 5.0,
        "wire to wire in the cut p50 {:.2} p90 {:.2} ms against {:.2} / {:.2} ms before",
        w2w_cut.p50,
        w2w_cut.p90,
        w2w_before.p50,
        w2w_before.p90
    );
    let (d0, d1) = (rw.dropped_at_cut.unwrap(), rw.dropped_at_return.unwrap());
    assert!(
        d1 > d0,
        "the bridge counted no drops while the link was down ({d0} → {d1})"
    );
    // Back within 2 s of the link's return, and stabilizing as before.
    let recovery = recovery.expect("no observation after the link returned");
    assert!(
        recovery < Duration::from_secs(2),
        "observations back {recovery:?} after the link"
    );
    assert!(
        after_r < 0.25 && agree(after_r, after_l, 0.1),
        "after the cut: remote {after_r} vs local {after_l}"
    );

    // The tracker host's recording holds the robot's motor state and both cameras (imported), its
    // tracker's observations, and the cut: before the swaps, the motor state (stamped on the robot, at 60 Hz)
    // is silent longest across the cut, for most of it. (What the link held when it went down is lost with the
    // session, not late.)
    let swap_began = rw.swap_began.expect("the swaps began");
    let rec = gaze_recorder::read::read_file(&recording).unwrap();
    let count = |topic: &str| rec.channels.get(topic).map_or(0, |c| c.count);
    let mono_ns = |t: Instant| now_ns() - t.elapsed().as_nanos() as u64;
    let (cut_ns, back_ns, swap_ns) = (mono_ns(cut), mono_ns(back), mono_ns(swap_began));
    // By stamp: the file holds them in the order they were written, not quite the order of their stamps.
    let mut motor: Vec<u64> = rec
        .messages
        .iter()
        .filter(|m| m.channel == Channel::MotorState && m.log_ns < swap_ns)
        .map(|m| m.log_ns)
        .collect();
    motor.sort_unstable();
    let (from, to) = motor
        .windows(2)
        .map(|w| (w[0], w[1]))
        .max_by_key(|(a, b)| b - a)
        .expect("motor states on the host");
    let s_of = |ns: u64| ns as f64 / 1e9;
    eprintln!(
        "host recording: {} motor states, {} observations, {} + {} frames; the motor state silent from {:+.2} s \
         to {:+.2} s of the cut (back at {:+.2} s)",
        count("/motor_state"),
        count("/target"),
        count("/camera/left"),
        count("/camera/right"),
        s_of(from) - s_of(cut_ns),
        s_of(to) - s_of(cut_ns),
        s_of(back_ns) - s_of(cut_ns),
    );
    assert!(rec.finished, "the host's recording was not finished");
    assert!(
        count("/motor_state") > 1000
            && count("/target") > 200
            && count("/camera/left") > 10
            && count("/camera/right") > 10,
        "host recording channels: {:?}",
        rec.channels
    );
    assert!(
        from + 1_000_000_000 > cut_ns && to < back_ns + 3_000_000_000 && to - from > 2_000_000_000,
        "the motor state's longest silence on the host, {:+.2} to {:+.2} s of the cut, is not the cut (back at \
         {:+.2} s)",
        s_of(from) - s_of(cut_ns),
        s_of(to) - s_of(cut_ns),
        s_of(back_ns) - s_of(cut_ns),
    );

    // The swap across hosts, make before break both ways: remote → a local tracker → remote again, each
    // answered as done, with observations throughout and fusion never without vision.
    let answers = rw.swaps.expect("the swaps ran").join().unwrap();
    eprintln!(
        "swaps: {answers:?}; VOR-only commands from the first: {}",
        rw.vor_only_in_swap
    );
    for (ok, text) in &answers {
        assert!(*ok && text.contains("swapped"), "{text}");
    }
    let during: Vec<Instant> = rw
        .observations
        .iter()
        .copied()
        .filter(|&t| t > swap_began)
        .collect();
    let gap = during
        .windows(2)
        .map(|p| p[1] - p[0])
        .max()
        .unwrap_or(Duration::MAX);
    assert!(
        during.len() > 50 && gap < Duration::from_millis(500),
        "{} observations, longest gap {gap:?}",
        during.len()
    );
    assert_eq!(
        rw.vor_only_in_swap, 0,
        "fusion without vision during the swaps"
    );

    for inst in [&robot, &host, &local] {
        let left = leftover_resources(inst);
        assert!(left.is_empty(), "{}: {left:?}", inst.name());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
