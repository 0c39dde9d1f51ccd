//! End-to-end tests of the live process set (issue 6): the real supervisor starts the simulated robot of
//! `config/sim.toml` (gaze-sim with its device emulators, the real gaze-imu, gaze-motor, gaze-tracker,
//! gaze-fusion and gaze-recorder) on a unique instance, and the tests watch it over iceoryx2.
//!
//! Bounds are wide on purpose: the machine is shared, and these tests check behaviour, not speed.
//! The binaries must be built (`scripts/test` runs `cargo build --workspace --bins` first).

use gaze_common::msg::{Mode, TargetObs};
use gaze_common::topics::{Bus, EYE_COMMAND, ScratchInstance, TARGET, leftover_resources};
use gaze_fusion::{FusionConfig, Scheme};
use gaze_sim::live::{self, LiveOptions};
use gaze_sim::metrics::{self, MetricsSpec};
use gaze_sim::plant::PlantConfig;
use gaze_sim::plant::camera::ObservationModel;
use gaze_sim::runner::{self, Experiment, RunOptions};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// One live set at a time: two at once on two shared cores would measure the machine, not the system.
static ONE_SET: Mutex<()> = Mutex::new(());

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// target/<profile>, where cargo put this test and every binary of the workspace.
fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().unwrap().parent().unwrap().to_path_buf();
    for b in [
        "gaze-supervisor",
        "gaze-sim",
        "gaze-imu",
        "gaze-motor",
        "gaze-tracker",
        "gaze-fusion",
        "gaze-recorder",
    ] {
        assert!(
            dir.join(b).exists(),
            "{} missing in {}: run `cargo build --workspace --bins` first (scripts/test does)",
            b,
            dir.display()
        );
    }
    dir
}

fn instance(tag: &str) -> ScratchInstance {
    ScratchInstance::new(tag).unwrap()
}

fn load_configs(exp: &str) -> (PlantConfig, FusionConfig, Experiment) {
    let c = root().join("config");
    (
        gaze_common::config::load(&c.join("plant.toml")).unwrap(),
        gaze_common::config::load(&c.join("fusion.toml")).unwrap(),
        gaze_common::config::load(&c.join(format!("experiments/{exp}.toml"))).unwrap(),
    )
}

fn spec(plant: &PlantConfig, exp: &Experiment, freq: f64) -> MetricsSpec {
    MetricsSpec {
        steady_from_s: exp.steady_after_s,
        freq_hz: Some(freq),
        axis: exp.axis_index().unwrap(),
        order: plant.joint_order,
    }
}

/// Residual RMS (deg) of a live run and of the offline runner on the same experiment and seed.
fn live_and_offline(scheme: Scheme, exp_name: &str, freq: f64, duration: f64) -> (f64, f64) {
    let (plant, fusion, exp) = load_configs(exp_name);
    let inst = instance(&format!("lv{}", scheme.name()));
    let out = std::env::temp_dir().join(format!("{}.log", inst.name()));
    let run = live::run(
        &inst,
        &LiveOptions {
            bin_dir: bin_dir(),
            set: root().join("config/sim.toml"),
            experiment: root().join(format!("config/experiments/{exp_name}.toml")),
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
    let mut lat = run.wire_to_wire_us.clone();
    lat.sort_by(f64::total_cmp);
    eprintln!(
        "live {}: {live_m:?}; wire-to-wire p50 {:.0} µs over {} commands; commands per mode {:?}",
        scheme.name(),
        lat.get(lat.len() / 2).copied().unwrap_or(f64::NAN),
        lat.len(),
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
    let offline = runner::run(&plant, &fusion, &exp, &opts, scheme, &mut vision);
    let offline_m = metrics::compute(&offline, &s);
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
    let agree = (live_ratio - offline_ratio).abs() <= 0.01
        || (live_ratio / offline_ratio - 1.0).abs() <= 0.25;
    assert!(agree, "live ratio {live_ratio} vs offline {offline_ratio}");
}

/// The supervisor of a running set, reaped on drop.
struct Running {
    sup: Child,
    /// Dropped after `drop` reaped the supervisor.
    inst: ScratchInstance,
    log: PathBuf,
}

impl Running {
    fn start(tag: &str) -> Self {
        let inst = instance(tag);
        let log = std::env::temp_dir().join(format!("{}.log", inst.name()));
        let sup = Command::new(bin_dir().join("gaze-supervisor"))
            .args(["run", "--config"])
            .arg(root().join("config/sim.toml"))
            .env("GAZE_INSTANCE", inst.name())
            .env(
                "GAZE_EXPERIMENT",
                root().join("config/experiments/combined.toml"),
            )
            .env("GAZE_DURATION", "600")
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&log).unwrap())
            .stderr(std::fs::File::create(log.with_extension("err")).unwrap())
            .spawn()
            .unwrap();
        Self { sup, inst, log }
    }

    fn ctl(&self, args: &[&str]) -> String {
        let out = Command::new(bin_dir().join("gaze-supervisor"))
            .arg("ctl")
            .args(args)
            .env("GAZE_INSTANCE", self.inst.name())
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "ctl {args:?}: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    fn status(&self) -> Vec<serde_json::Value> {
        serde_json::from_str(&self.ctl(&["status", "--json"])).unwrap()
    }

    fn pid(&self, name: &str) -> i32 {
        let s = self.status();
        let p = s
            .iter()
            .find(|p| p["name"] == name)
            .unwrap_or_else(|| panic!("{name} in {s:?}"));
        p["pid"].as_i64().unwrap() as i32
    }

    /// True once the supervisor answers and every process of the set runs.
    fn all_running(&self) -> bool {
        let out = Command::new(bin_dir().join("gaze-supervisor"))
            .args(["ctl", "status", "--json"])
            .env("GAZE_INSTANCE", self.inst.name())
            .output()
            .unwrap();
        let s: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap_or_default();
        out.status.success() && s.len() == 6 && s.iter().all(|p| p["state"] == "running")
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.sup.kill();
        let _ = self.sup.wait();
    }
}

fn wait_for(what: &str, limit: Duration, mut f: impl FnMut() -> bool) {
    let start = Instant::now();
    while !f() {
        assert!(start.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Watches the modes fusion commands in until `want` shows up, then until full mode is back.
fn degrades_to_and_recovers(
    cmds: &gaze_common::topics::Sub<gaze_common::msg::EyeCommand>,
    want: Mode,
) {
    let mut seen = false;
    let start = Instant::now();
    loop {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "mode {want:?} seen: {seen}, never back to full"
        );
        if let Some(c) = cmds.receive_timeout(Duration::from_millis(100)).unwrap() {
            let m = Mode::from_u32(c.mode).unwrap();
            if m == want {
                seen = true;
            } else if seen && m == Mode::Full {
                return;
            }
        }
    }
}

#[test]
fn set_survives_kills_and_a_hot_swap_and_shuts_down_clean() {
    let _one = ONE_SET.lock().unwrap_or_else(|e| e.into_inner());
    let set = Running::start("lk");
    wait_for("every process running", Duration::from_secs(60), || {
        set.all_running()
    });
    let bus = Bus::open(&set.inst, "live-test").unwrap();
    let cmds = bus.subscriber(&EYE_COMMAND).unwrap();
    wait_for("full mode", Duration::from_secs(30), || {
        cmds.receive_timeout(Duration::from_millis(100))
            .unwrap()
            .is_some_and(|c| c.mode == Mode::Full as u32)
    });

    // kill -9 of the tracker: fusion goes VOR-only, the supervisor restarts it, fusion returns to full.
    let tracker = set.pid("tracker");
    unsafe { libc::kill(tracker, libc::SIGKILL) };
    degrades_to_and_recovers(&cmds, Mode::VorOnly);
    wait_for("tracker restarted", Duration::from_secs(30), || {
        let s = set.status();
        s.iter().any(|p| {
            p["name"] == "tracker" && p["restarts"].as_u64() >= Some(1) && p["state"] == "running"
        })
    });

    // kill -9 of the IMU driver: OKR only, then back.
    let imu = set.pid("imu");
    unsafe { libc::kill(imu, libc::SIGKILL) };
    degrades_to_and_recovers(&cmds, Mode::OkrOnly);

    // A swap under motion: the target stream never pauses for more than two frame periods per camera, and
    // fusion never leaves full mode because of it.
    let target = bus.subscriber(&TARGET).unwrap();
    std::thread::sleep(Duration::from_secs(1));
    cmds.drain(|_| {}).unwrap();
    target.drain(|_| {}).unwrap();
    let old = set.pid("tracker");
    let swapper = {
        let inst = set.inst.name().to_string();
        let bin = bin_dir().join("gaze-supervisor");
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
    let mut modes = [0u64; 4];
    let mut ids = std::collections::BTreeSet::new();
    let watch = Instant::now();
    while watch.elapsed() < Duration::from_secs(6) {
        target.wait(Duration::from_millis(20));
        target
            .drain(|o: TargetObs| {
                ids.insert(o.tracker_id);
                let c = o.camera as usize;
                if let Some(prev) = last[c]
                    && o.t_ns > prev
                {
                    max_gap[c] = max_gap[c].max(o.t_ns - prev);
                }
                last[c] = Some(last[c].map_or(o.t_ns, |p| p.max(o.t_ns)));
            })
            .unwrap();
        cmds.drain(|c| modes[c.mode.min(3) as usize] += 1).unwrap();
    }
    let swap = swapper.join().unwrap();
    assert!(
        swap.status.success(),
        "swap: {}{}",
        String::from_utf8_lossy(&swap.stdout),
        String::from_utf8_lossy(&swap.stderr)
    );
    let frame_period_ns = 1e9 / 15.0;
    for (c, gap) in max_gap.iter().enumerate() {
        assert!(
            (*gap as f64) <= 2.0 * frame_period_ns * 1.05,
            "camera {c}: target stream paused {gap} ns"
        );
    }
    // Vision may not drop out because of the swap (an IMU hiccup on a loaded machine is another matter).
    assert_eq!(
        modes[Mode::VorOnly as usize] + modes[Mode::Hold as usize],
        0,
        "fusion lost vision during the swap: commands per mode {modes:?}"
    );
    assert!(
        modes[Mode::Full as usize] > 200,
        "commands per mode {modes:?}"
    );
    assert!(
        ids.len() >= 2,
        "observations from both trackers during the overlap: {ids:?}"
    );
    assert_ne!(set.pid("tracker"), old, "the old tracker was replaced");
    // SAFETY: probing a pid.
    assert_ne!(unsafe { libc::kill(old, 0) }, 0, "the old tracker is gone");

    // down: every process stopped, nothing left in shared memory.
    let pids: Vec<i32> = set
        .status()
        .iter()
        .map(|p| p["pid"].as_i64().unwrap() as i32)
        .collect();
    drop((cmds, target, bus));
    set.ctl(&["shutdown"]);
    let mut set = set;
    wait_for("supervisor exit", Duration::from_secs(60), || {
        set.sup.try_wait().unwrap().is_some()
    });
    for p in pids {
        // SAFETY: probing a pid.
        assert_ne!(
            unsafe { libc::kill(p, 0) },
            0,
            "process {p} still alive after down"
        );
    }
    let left = leftover_resources(&set.inst);
    assert!(
        left.is_empty(),
        "left behind: {left:?}\n{}",
        std::fs::read_to_string(&set.log).unwrap_or_default()
    );
}
