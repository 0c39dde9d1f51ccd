//! The offline runner: the plant and the control law in one process, event by event on simulated time,
//! deterministic from the seed and much faster than real time.
//!
//! Timing as on the robot: the IMU averages each period and its frame arrives `imu.latency_s` later; the
//! fusion answers at once; the six eye commands go out one after another on the motor bus and act when their
//! bytes arrive; the encoders are read back after them. Each camera exposes at `fps`, and its observation
//! reaches the fusion half an exposure plus `processing_delay_s` after the exposure's middle. The robot is a
//! unit drawn from the seed (`gaze_plant::unit`), and each of these paths jitters (`gaze_plant::timing`).
//!
//! During an experiment's `[[imu_outage]]` the sensor measures on but its frames are lost; the law is driven
//! as the live service drives it (`gaze_fusion::service`): once no sample has come for the service's IMU
//! deadline it is told the IMU is lost and commands at the service's idle rate without it, and the first
//! sample back restores the IMU before it is stepped.

use gaze_common::geometry::to_wxyz;
use gaze_common::msg::{
    EYE_JOINT_BASE, Eye, ImuSample, MotorState, TargetObs, Truth, imu_flags, joint_status,
};
use gaze_eval::metrics::MetricsSpec;
use gaze_eval::range::RangeSpec;
use gaze_fusion::{Fusion, FusionConfig, Scheme};
use gaze_plant::camera::{ObservationModel, View, Vision};
use gaze_plant::experiment::{Experiment, imu_silent};
use gaze_plant::imu::ImuModel;
use gaze_plant::stimulus::Stimulus;
use gaze_plant::timing::Jitter;
use gaze_plant::unit::Unit;
use gaze_plant::{Plant, PlantConfig, from_ns, to_ns};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// What the metrics of a run of `exp` on `plant` count: from the experiment's steady time, on its axis in the
/// plant's gimbal order, with gain and phase fitted at `freq_hz` (`None`: not fitted), the slip in °/s
/// through the cameras' focal length.
pub fn metrics_spec(exp: &Experiment, plant: &PlantConfig, freq_hz: Option<f64>) -> MetricsSpec {
    MetricsSpec::new(exp.steady_after_s, freq_hz, exp.axis_index().unwrap_or(2))
        .with_order(plant.joint_order)
        .with_focal_px(plant.camera.intrinsics().fx)
}

/// What the metrics beyond the eyes' range of a run of `exp` on `plant` count: from the experiment's steady
/// time, at the plant's gimbal stops, the target lost outside its cameras' image.
pub fn range_spec(exp: &Experiment, plant: &PlantConfig) -> RangeSpec {
    RangeSpec::new(
        exp.steady_after_s,
        plant.joint_order,
        plant.geometry.eye_stops_rad(),
        plant.camera.intrinsics(),
    )
}

/// The cameras' observation model of an offline run (`gaze_plant::camera::ObservationModel`), its noise
/// stream a function of `seed` alone, so every scheme of a comparison sees the same noise.
pub fn observation_model(plant: &PlantConfig, seed: u64) -> ObservationModel {
    ObservationModel::new(
        plant.camera.clone(),
        ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_ca3e),
    )
}

/// One run's settings beyond the experiment file.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOptions {
    pub freq_hz: f64,
    pub amplitude_scale: f64,
    pub duration_s: f64,
    pub seed: u64,
    /// IMU and command rate override (the sweep's "fast" variant), Hz.
    pub imu_rate_hz: Option<f64>,
    /// Truth sampling period, s.
    pub truth_period_s: f64,
}

/// gaze-fusion's IMU deadline (its `--imu-deadline-ms`, 50 ms: three periods at 60 Hz): no sample for this
/// long and the service takes the IMU for lost.
const IMU_DEADLINE_S: f64 = 0.05;
/// Without the IMU the service commands at its idle rate (its `--idle-rate-hz`), Hz.
const IDLE_RATE_HZ: f64 = 60.0;

#[derive(Debug, Clone, Copy)]
enum Event {
    Imu(u64),
    /// The service's IMU deadline after the sample of this seq reached the law.
    ImuDeadline(u64),
    /// The service's idle tick: it commands without the IMU while the IMU is lost.
    IdleTick,
    Exposure(Eye, u64),
    Observation(TargetObs),
    Effect {
        eye: usize,
        joint: usize,
        rad: f64,
    },
    Readback,
    Truth,
}

struct Scheduled {
    t_ns: u64,
    order: u64,
    ev: Event,
}

impl PartialEq for Scheduled {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == Ordering::Equal
    }
}
impl Eq for Scheduled {}
impl PartialOrd for Scheduled {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Scheduled {
    /// Earliest first (BinaryHeap is a max-heap), ties in scheduling order.
    fn cmp(&self, o: &Self) -> Ordering {
        (o.t_ns, o.order).cmp(&(self.t_ns, self.order))
    }
}

#[derive(Default)]
struct Queue {
    heap: BinaryHeap<Scheduled>,
    n: u64,
}

impl Queue {
    fn push(&mut self, t_ns: u64, ev: Event) {
        self.n += 1;
        self.heap.push(Scheduled {
            t_ns,
            order: self.n,
            ev,
        });
    }
}

/// The configurations as a run uses them: the rate override applied. The law keeps its own target depth (a
/// prior: it measures the distance with its eyes).
pub fn effective_configs(
    plant: &PlantConfig,
    fusion: &FusionConfig,
    opts: &RunOptions,
) -> (PlantConfig, FusionConfig) {
    let mut p = plant.clone();
    let mut f = fusion.clone();
    if let Some(rate) = opts.imu_rate_hz {
        p.imu.rate_hz = rate;
        f.imu_period_s = 1.0 / rate;
    }
    (p, f)
}

/// What an offline run returns: the truth sampled every `truth_period_s`, and beside each sample what the law
/// estimated then.
#[derive(Debug, Clone, Default)]
pub struct OfflineRun {
    pub truth: Vec<Truth>,
    /// `best`'s estimate of the target's distance from the eyes' midpoint, m.
    pub law_range_m: Vec<f64>,
    /// The actuation delay the law predicted over at the end (`Fusion::actuation_delay_s`), s.
    pub law_actuation_delay_s: f64,
    /// `best`'s gyro bias estimate at each truth sample (`Fusion::gyro_bias`, head frame), rad/s.
    pub law_gyro_bias: Vec<[f64; 3]>,
}

/// Runs one scheme on the unit the seed draws within the plant's tolerances.
pub fn run(
    plant_cfg: &PlantConfig,
    fusion_cfg: &FusionConfig,
    exp: &Experiment,
    opts: &RunOptions,
    scheme: Scheme,
    vision: &mut dyn Vision,
) -> OfflineRun {
    let unit = Unit::draw(&plant_cfg.tolerances, opts.seed);
    run_unit(plant_cfg, &unit, fusion_cfg, exp, opts, scheme, vision)
}

/// Runs one scheme on the robot `unit`.
pub fn run_unit(
    plant_cfg: &PlantConfig,
    unit: &Unit,
    fusion_cfg: &FusionConfig,
    exp: &Experiment,
    opts: &RunOptions,
    scheme: Scheme,
    vision: &mut dyn Vision,
) -> OfflineRun {
    let (pc, fc) = effective_configs(plant_cfg, fusion_cfg, opts);
    let stimulus = Stimulus::new(
        &exp.stimulus,
        opts.freq_hz,
        opts.amplitude_scale,
        exp.settle_s,
        exp.ramp_s,
        opts.duration_s,
    );
    let mut plant = Plant::with_unit(pc.clone(), *unit, stimulus, exp.target_distance_m)
        .with_target_changes(&exp.target_change);
    let mut imu = ImuModel::new(pc.imu.clone(), ChaCha8Rng::seed_from_u64(opts.seed))
        .with_axes(unit.gyro, unit.acc);
    let mut jitter = Jitter::new(&pc, opts.seed);
    let mut fusion = Fusion::new(&fc, scheme);
    let period = imu.period_s();
    let frame_period = 1.0 / pc.camera.fps;
    let end_ns = to_ns(opts.duration_s);
    let mut q = Queue::default();
    q.push(
        to_ns(period + pc.imu.latency_s + jitter.imu_frame_s()),
        Event::Imu(1),
    );
    for eye in Eye::BOTH {
        q.push(to_ns(pc.camera.first_frame_s), Event::Exposure(eye, 0));
    }
    q.push(to_ns(0.0), Event::Truth);
    let samples = (opts.duration_s / opts.truth_period_s) as usize + 2;
    let mut run = OfflineRun {
        truth: Vec::with_capacity(samples),
        law_range_m: Vec::with_capacity(samples),
        law_actuation_delay_s: f64::NAN,
        law_gyro_bias: Vec::with_capacity(samples),
    };
    let mut command_seq = 0u64;
    // The newest sample that reached the law, and whether the service's deadline has passed since.
    let mut delivered = 0u64;
    let mut imu_lost = false;
    // A command's six joints go out one after another on the bus, the encoders are read back after them.
    let send =
        |q: &mut Queue, jitter: &mut Jitter, t_ns: u64, cmd: &gaze_common::msg::EyeCommand| {
            let late = jitter.bus_write_s();
            for e in 0..2 {
                for j in 0..3 {
                    let delay = pc.bus.command_delay_s(e * 3 + j) + late;
                    let rad = cmd.eyes[e].angles[j];
                    q.push(
                        t_ns + (delay * 1e9) as u64,
                        Event::Effect {
                            eye: e,
                            joint: j,
                            rad,
                        },
                    );
                }
            }
            q.push(
                t_ns + ((pc.bus.readback_delay_s() + late) * 1e9) as u64,
                Event::Readback,
            );
        };
    while let Some(Scheduled { t_ns, ev, .. }) = q.heap.pop() {
        if t_ns > end_ns {
            break;
        }
        plant.advance_to(from_ns(t_ns));
        match ev {
            Event::Imu(k) => {
                let t_data = k as f64 * period;
                let r = imu.read(&plant.imu_truth(t_data, period));
                let sample = ImuSample {
                    seq: k,
                    t_ns,
                    sensor_counter: (k & 0xffff) as u32,
                    flags: imu_flags::HAS_ORIENTATION,
                    acc: r.acc.into(),
                    gyr: r.gyr.into(),
                    mag: [0.0; 3],
                    quat: to_wxyz(&r.orientation),
                };
                if !imu_silent(&exp.imu_outage, t_data) {
                    if imu_lost {
                        fusion.set_inputs(true, true);
                        imu_lost = false;
                    }
                    let cmd = fusion.step_imu(&sample);
                    command_seq = cmd.seq;
                    send(&mut q, &mut jitter, t_ns, &cmd);
                    delivered = k;
                    q.push(t_ns + (IMU_DEADLINE_S * 1e9) as u64, Event::ImuDeadline(k));
                }
                q.push(
                    to_ns((k + 1) as f64 * period + pc.imu.latency_s + jitter.imu_frame_s()),
                    Event::Imu(k + 1),
                );
            }
            Event::ImuDeadline(k) => {
                if k == delivered && !imu_lost {
                    fusion.set_inputs(false, true);
                    imu_lost = true;
                    q.push(t_ns, Event::IdleTick);
                }
            }
            Event::IdleTick => {
                if imu_lost {
                    let cmd = fusion.step_without_imu(t_ns);
                    command_seq = cmd.seq;
                    send(&mut q, &mut jitter, t_ns, &cmd);
                    q.push(t_ns + (1e9 / IDLE_RATE_HZ) as u64, Event::IdleTick);
                }
            }
            Event::Exposure(eye, n) => {
                let stamp =
                    t_ns.saturating_add_signed((jitter.camera_stamp_s() * 1e9).round() as i64);
                let view: View = plant.view(eye, stamp, n);
                if let Some(obs) = vision.observe(&view) {
                    let arrive = pc.camera.exposure_s / 2.0 + pc.camera.processing_delay_s;
                    q.push(t_ns + (arrive * 1e9) as u64, Event::Observation(obs));
                }
                q.push(
                    to_ns(pc.camera.first_frame_s + (n + 1) as f64 * frame_period),
                    Event::Exposure(eye, n + 1),
                );
            }
            Event::Observation(obs) => fusion.observe(&obs),
            Event::Effect { eye, joint, rad } => plant.set_joint_target(eye, joint, rad),
            Event::Readback => {
                let mut st = MotorState {
                    command_seq,
                    ..MotorState::default()
                };
                for (e, base) in EYE_JOINT_BASE.iter().enumerate() {
                    let enc = plant.encoder_angles(e);
                    let tgt = plant.servo_targets(e);
                    for j in 0..3 {
                        let js = &mut st.joints[base + j];
                        js.angle = enc[j];
                        js.target = tgt[j];
                        js.read_ns = t_ns;
                        js.status = joint_status::ENABLED | joint_status::FRESH;
                    }
                }
                fusion.motor_state(&st);
            }
            Event::Truth => {
                run.truth.push(plant.truth());
                run.law_range_m.push(fusion.target_range());
                run.law_gyro_bias.push(fusion.gyro_bias());
                q.push(t_ns + (opts.truth_period_s * 1e9) as u64, Event::Truth);
            }
        }
    }
    run.law_actuation_delay_s = fusion.actuation_delay_s();
    run
}
