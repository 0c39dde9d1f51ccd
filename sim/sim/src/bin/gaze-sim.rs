//! gaze-sim: the plant in real time, standing in for the robot's hardware in the live process set.
//!
//! - an Xsens MTx emulator on a pty (`RUN_DIR/imu.tty`) streams the plant's IMU model to the real gaze-imu,
//!   which configures it over the line as it would the device (so gaze-sim reads no Xsens file); during the
//!   experiment's `[[imu_outage]]`s it sends no MTData;
//! - a Faulhaber bus emulator on a pty (`RUN_DIR/motors.tty`) takes the real gaze-motor's commands; its
//!   drives are the eyes (their shafts are the eyes' true angles) and the neck; their faults are typed into
//!   `RUN_DIR/motor-faults` (`echo "power-cycle 2" > …`);
//! - the two cameras are rendered from the eyes' true poses and published on `camera/left|right` (V4L2 can't
//!   be emulated here), a readout delay after their exposure, with the target where the experiment's
//!   `[[target_change]]`s put it (hidden ones not drawn);
//! - the experiment's neck stimulus is sent as `neck_command`, so the neck goes over the motor bus as on the
//!   robot; `truth` carries the gaze error for metrics (no controller reads it).
//!
//! The stimulus clock starts when the first `eye_command` shows the pipeline is up; until then the head rests.
//! The cycle itself is `gaze_sim::cycle`; this file parses the arguments, starts the emulators, opens the
//! ports and runs it. The head's pose is the stimulus's (the neck drives follow it over the bus; their tracking error is not fed
//! back into the head pose, so that live and offline runs of an experiment see the same head motion).

use anyhow::{Context, Result};
use clap::Parser;
use gaze_common::bus::{Bus, Instance};
use gaze_common::clock::{now_ns, sleep_until_ns};
use gaze_common::config::load;
use gaze_common::topics::EYE_COMMAND;
use gaze_emu::faulhaber::FaulhaberBus;
use gaze_emu::xsens::{self, EmuOptions};
use gaze_motor::config::MotorConfig;
use gaze_plant::experiment::Experiment;
use gaze_plant::imu::ImuModel;
use gaze_plant::stimulus::Stimulus;
use gaze_plant::{Plant, PlantConfig};
use gaze_sim::cycle::{Cycle, StimulusClock, Timing};
use gaze_sim::devices::{imu_source, motor_bus};
use gaze_sim::fault_pipe::FaultPipe;
use gaze_sim::ports::{BusPorts, PROCESS};
use iceoryx2::prelude::SignalHandlingMode;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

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
    /// The named pipe the drives' faults are typed into (default: RUN_DIR/motor-faults).
    #[arg(long, env = "GAZE_SIM_FAULTS")]
    faults: Option<PathBuf>,
}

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
    let plant = Plant::new(plant_cfg.clone(), stimulus(), exp.target_distance_m)
        .with_target_changes(&exp.target_change);
    let clock = StimulusClock::default();

    // The motor bus: eye drives start where the plant's eyes look at the target.
    let motors = Arc::new(FaulhaberBus::start(
        motor_bus(&motor_cfg, &plant_cfg, &plant),
        Some(&args.run_dir.join("motors.tty")),
    )?);
    let faults = args
        .faults
        .clone()
        .unwrap_or_else(|| args.run_dir.join("motor-faults"));
    let fault_pipe = FaultPipe::open(&faults, &motors)?;
    // The IMU: its own copy of the plant's head motion and the sensor model, on the emulator's thread.
    let imu = xsens::spawn(
        EmuOptions {
            link: args.run_dir.join("imu.tty"),
            faults: Default::default(),
            max_slots: None,
            reopen_after: None,
        },
        Box::new(imu_source(
            Plant::new(plant_cfg.clone(), stimulus(), exp.target_distance_m),
            ImuModel::new(plant_cfg.imu.clone(), ChaCha8Rng::seed_from_u64(args.seed)),
            clock.clone(),
            now_ns(),
            &exp.imu_outage,
        )),
    )?;

    let instance = Instance::from_env()?;
    let bus = Bus::open_with(&instance, PROCESS, SignalHandlingMode::Disabled)?;
    let target = plant.target();
    let mut ports = BusPorts::open(&bus, &plant_cfg, &target, args.seed, &imu, &motors)?;
    // Polled: it only waits for the first command, and a listener would cost fusion a notification per cycle.
    let commands = bus.polled_subscriber(&EYE_COMMAND)?;
    tracing::info!(
        experiment = %args.experiment.display(), freq, duration,
        imu = %args.run_dir.join("imu.tty").display(), motors = %motors.path().display(),
        faults = %faults.display(),
        "sim running; the stimulus starts with the first eye command"
    );
    let timing = Timing::new(
        args.truth_hz,
        args.fps.unwrap_or(plant_cfg.camera.fps),
        args.readout_s,
        plant_cfg.camera.first_frame_s,
    );
    let mut cycle = Cycle::new(plant, clock.clone(), timing, now_ns());
    while !stop.load(Ordering::Relaxed) {
        sleep_until_ns(cycle.next_wake());
        let now = now_ns();
        let seen = !clock.started() && commands.drain(|_| {})? > 0;
        cycle.step(now, seen, &motors.joint_positions(), &mut ports)?;
    }
    tracing::info!("sim stopping");
    drop(ports);
    drop(imu);
    drop(fault_pipe);
    drop(motors);
    Ok(())
}
