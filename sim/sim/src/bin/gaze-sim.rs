//! gaze-sim: the plant in real time, standing in for the robot's hardware in the live process set.
//!
//! - an Xsens MTx emulator on a pty (`RUN_DIR/imu.tty`) streams the plant's IMU model to the real gaze-imu,
//!   which configures it over the line as it would the device (so gaze-sim reads no Xsens file);
//! - a Faulhaber bus emulator on a pty (`RUN_DIR/motors.tty`) takes the real gaze-motor's commands; its
//!   drives are the eyes (their shafts are the eyes' true angles) and the neck;
//! - the two cameras are rendered from the eyes' true poses and published on `camera/left|right` (V4L2 can't
//!   be emulated here), a readout delay after their exposure;
//! - the experiment's neck stimulus is sent as `neck_command`, so the neck goes over the motor bus as on the
//!   robot; `truth` carries the gaze error for metrics (no controller reads it).
//!
//! The stimulus clock starts when the first `eye_command` shows the pipeline is up; until then the head rests.
//! The head's pose is the stimulus's (the neck drives follow it over the bus; their tracking error is not fed
//! back into the head pose, so that live and offline runs of an experiment see the same head motion).

use anyhow::{Context, Result};
use clap::Parser;
use gaze_common::bus::{Bus, Instance};
use gaze_common::clock::{now_ns, sleep_until_ns};
use gaze_common::config::load;
use gaze_common::geometry::to_wxyz;
use gaze_common::health::{HEARTBEAT_PERIOD_NS, Heartbeat};
use gaze_common::msg::{EYE_JOINT_BASE, Eye, FrameHeader, NeckCommand, ProcState};
use gaze_common::topics::{EYE_COMMAND, HEALTH, NECK_COMMAND, TRUTH};
use gaze_motor::config::MotorConfig;
use gaze_sim::faulhaber_emu::{EmuConfig, FaulhaberBus};
use gaze_sim::plant::imu::ImuModel;
use gaze_sim::plant::stimulus::Stimulus;
use gaze_sim::plant::{Plant, PlantConfig};
use gaze_sim::runner::Experiment;
use gaze_sim::vision;
use gaze_sim::xsens_emu::{self, EmuOptions, Measurement};
use iceoryx2::prelude::SignalHandlingMode;
use nalgebra::Isometry3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

#[derive(Parser, Debug)]
#[command(about = "gaze-sim: the plant in real time with device emulators and simulated cameras")]
struct Args {
    /// Where the ptys' stable links go (imu.tty, motors.tty).
    #[arg(long)]
    run_dir: PathBuf,
    #[arg(long, default_value = "config/plant.toml")]
    plant: PathBuf,
    /// The motor bus configuration (the drives to emulate).
    #[arg(long, default_value = "config/devices/motors.toml")]
    motors: PathBuf,
    /// The experiment whose stimulus to play.
    #[arg(
        long,
        env = "GAZE_EXPERIMENT",
        default_value = "config/experiments/combined.toml"
    )]
    experiment: PathBuf,
    /// Stimulus frequency, Hz (default: the experiment's).
    #[arg(long, env = "GAZE_FREQ")]
    freq: Option<f64>,
    /// Stimulus duration, s (default: the experiment's); the head rests after it.
    #[arg(long, env = "GAZE_DURATION")]
    duration: Option<f64>,
    #[arg(long, env = "GAZE_SEED", default_value_t = 1)]
    seed: u64,
    /// Camera frame rate (default: plant.toml's).
    #[arg(long)]
    fps: Option<f64>,
    /// Exposure to publication: sensor readout and USB transfer, s.
    #[arg(long, default_value_t = 0.03)]
    readout_s: f64,
    /// Truth and neck commands, Hz.
    #[arg(long, default_value_t = 60.0)]
    truth_hz: f64,
}

/// Seconds of stimulus time at `now`, given the epoch (0 = not started yet).
fn sim_time(epoch_ns: &AtomicU64, now: u64) -> f64 {
    match epoch_ns.load(Ordering::Acquire) {
        0 => 0.0,
        e => now.saturating_sub(e) as f64 * 1e-9,
    }
}

/// The earth's magnetic field in the world frame (dip ≈ 60°, normalised), for the magnetometer.
const EARTH_FIELD: [f64; 3] = [0.5, 0.0, -0.866];

fn main() -> Result<()> {
    gaze_common::logging::init();
    let args = Args::parse();
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, stop.clone())?;
    }
    std::fs::create_dir_all(&args.run_dir)
        .with_context(|| format!("run dir {}", args.run_dir.display()))?;
    let plant_cfg: PlantConfig = load(&args.plant)?;
    let motor_cfg: MotorConfig = load(&args.motors)?;
    let exp: Experiment = load(&args.experiment)?;
    let freq = args.freq.unwrap_or(exp.freq_hz);
    let duration = args.duration.unwrap_or(exp.duration_s);
    let stimulus = || Stimulus::new(&exp.stimulus, freq, 1.0, exp.settle_s, exp.ramp_s, duration);
    let mut plant = Plant::new(plant_cfg.clone(), stimulus(), exp.target_distance_m);
    let epoch_ns = Arc::new(AtomicU64::new(0));

    // The motor bus: eye drives start where the plant's eyes look at the target.
    let mut emu_cfg = EmuConfig::from_motor_config(&motor_cfg);
    emu_cfg.bandwidth_hz = plant_cfg.servo.bandwidth_hz;
    for node in &mut emu_cfg.nodes {
        for (e, base) in EYE_JOINT_BASE.iter().enumerate() {
            if (base..&(base + 3)).contains(&&node.joint) {
                node.initial_rad = plant.eye_in_head(e)[node.joint - base];
            }
        }
    }
    let motors = FaulhaberBus::start(emu_cfg, Some(&args.run_dir.join("motors.tty")))?;

    // The IMU: its own copy of the plant's head motion and the sensor model, on the emulator's thread.
    let imu_plant = Plant::new(plant_cfg.clone(), stimulus(), exp.target_distance_m);
    let mut imu_model = ImuModel::new(plant_cfg.imu.clone(), ChaCha8Rng::seed_from_u64(args.seed));
    let imu_epoch = epoch_ns.clone();
    // The emulator hands over each sample's nominal slot time (its own start + k periods), so successive
    // samples tile time exactly, as a device's own clock does, whatever the scheduling jitter.
    let emu_start = now_ns();
    let source = move |t_s: f64| {
        let t = sim_time(&imu_epoch, emu_start + (t_s * 1e9) as u64);
        let period = imu_model.period_s();
        let r = imu_model.read(&imu_plant.imu_truth(t.max(period), period));
        let mag = r.orientation.inverse() * gaze_common::geometry::Vec3::from(EARTH_FIELD);
        Measurement {
            acc: r.acc.into(),
            gyr: r.gyr.into(),
            mag: mag.into(),
            quat: to_wxyz(&r.orientation),
            temp_c: 25.0,
        }
    };
    let imu = xsens_emu::spawn(
        EmuOptions {
            link: args.run_dir.join("imu.tty"),
            faults: Default::default(),
            max_slots: None,
            reopen_after: None,
        },
        Box::new(source),
    )?;

    let instance = Instance::from_env()?;
    let bus = Bus::open_with(&instance, "sim", SignalHandlingMode::Disabled)?;
    let truth_pub = bus.publisher(&TRUTH)?;
    let neck_pub = bus.publisher(&NECK_COMMAND)?;
    let health = bus.publisher(&HEALTH)?;
    // Polled: it only waits for the first command, and a listener would cost fusion a notification per cycle.
    let commands = bus.polled_subscriber(&EYE_COMMAND)?;
    let fps = args.fps.unwrap_or(plant_cfg.camera.fps);
    let target = plant.target();
    let mut renderers = [0u64, 1].map(|e| vision::renderer(&plant_cfg, &target, args.seed * 2 + e));
    let frame_bytes = renderers[0].frame_bytes();
    let cameras = [
        bus.frame_publisher(Eye::Left, frame_bytes)?,
        bus.frame_publisher(Eye::Right, frame_bytes)?,
    ];
    let scene = vision::scene(&target);
    let mut heartbeat = Heartbeat::new("sim");
    tracing::info!(
        experiment = %args.experiment.display(), freq, duration,
        imu = %args.run_dir.join("imu.tty").display(), motors = %motors.path().display(),
        "sim running; the stimulus starts with the first eye command"
    );

    let start = now_ns();
    let truth_period = (1e9 / args.truth_hz.clamp(1.0, 1000.0)) as u64;
    let frame_period = (1e9 / fps.clamp(1.0, 120.0)) as u64;
    let readout = (args.readout_s.max(0.0) * 1e9) as u64;
    let first_frame = start + (plant_cfg.camera.first_frame_s * 1e9) as u64;
    let mut next_truth = start;
    let mut next_exposure = [first_frame; 2];
    // Exposures waiting for their readout: (publish at, header, camera pose).
    let mut pending: [Option<(u64, FrameHeader, Isometry3<f64>)>; 2] = [None, None];
    let mut frame_seq = [0u64; 2];
    let mut next_beat = start;
    let mut counts = (0u64, 0u64, 0u64); // truth, frames, neck commands

    while !stop.load(Ordering::Relaxed) {
        let wake = [next_truth, next_exposure[0], next_exposure[1], next_beat]
            .into_iter()
            .chain(pending.iter().flatten().map(|p| p.0))
            .min()
            .unwrap_or(next_truth);
        sleep_until_ns(wake);
        let now = now_ns();
        if epoch_ns.load(Ordering::Acquire) == 0 && commands.drain(|_| {})? > 0 {
            epoch_ns.store(now, Ordering::Release);
            tracing::info!("first eye command: stimulus starts");
        }
        let t = sim_time(&epoch_ns, now);
        plant.advance_to(t);
        let joints = motors.joint_positions();
        let eyes = [0, 1].map(|e| {
            let base = EYE_JOINT_BASE[e];
            let q = plant.eye_in_head(e);
            std::array::from_fn(|j| joints[base + j].unwrap_or(q[j]))
        });
        plant.drive_eyes(eyes);

        if now >= next_truth {
            next_truth += truth_period;
            let mut tr = plant.truth();
            tr.t_ns = now;
            truth_pub.send(tr)?;
            // Neck joints 0, 1, 2 are yaw, pitch, roll (pan, tilt, roll: the plant's Zyx head).
            let [roll, pitch, yaw] = plant.motion(t).neck_rpy;
            neck_pub.send(NeckCommand {
                seq: counts.2,
                t_ns: now,
                angles: [yaw, pitch, roll],
            })?;
            counts.0 += 1;
            counts.2 += 1;
        }
        for eye in Eye::BOTH {
            let e = eye.index();
            if now >= next_exposure[e] {
                // The exposure's middle is now: capture the pose; the frame appears after its readout.
                let pose = vision::camera_pose(&plant.view(eye, now, frame_seq[e]));
                let header = renderers[e].frame_header(eye as u32, frame_seq[e], now);
                pending[e] = Some((now + readout, header, pose));
                frame_seq[e] += 1;
                next_exposure[e] += frame_period;
            }
            if let Some((at, header, pose)) = pending[e]
                && now >= at
            {
                pending[e] = None;
                let renderer = &mut renderers[e];
                let mut result = Ok(());
                cameras[e].send_with(header, |buf| {
                    result = renderer.render_yuyv(&pose, &scene, buf)
                })?;
                result?;
                counts.1 += 1;
            }
        }
        if now >= next_beat {
            next_beat += HEARTBEAT_PERIOD_NS;
            let imu_stats = imu.stats();
            let bus_stats = motors.stats();
            health.send(heartbeat.beat(
                ProcState::Running,
                0,
                &[
                    ("truth", counts.0),
                    ("frames", counts.1),
                    ("neck_commands", counts.2),
                    ("imu_frames", imu_stats.good),
                    ("imu_overruns", imu_stats.overruns),
                    ("bus_lines", bus_stats.lines),
                    ("started", u64::from(epoch_ns.load(Ordering::Relaxed) != 0)),
                ],
            ))?;
            truth_pub.update_connections()?;
        }
    }
    tracing::info!("sim stopping");
    drop(imu);
    drop(motors);
    Ok(())
}
