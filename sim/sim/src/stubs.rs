//! Stub producers: plausible content for any service at any rate, and faults on demand (gaps, bursts,
//! NaN/inf values, frames of the wrong size). Pure: content is a function of the sample index and time;
//! `stub` publishes them (the gaze-stub binary).

use gaze_common::geometry::Intrinsics;
use gaze_common::msg::{
    EyeAngles, EyeCommand, FOURCC_YUYV, FrameHeader, ImuSample, JOINTS, JointState, Mode,
    MotorState, NeckCommand, TargetObs, imu_flags, joint_status,
};
use gaze_common::topics;
use gaze_plant::render::{RenderConfig, Renderer, Scene};
use nalgebra::Isometry3;
use std::f64::consts::TAU;
use std::str::FromStr;

/// A service a stub can publish.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    Imu,
    Target,
    EyeCommand,
    NeckCommand,
    MotorState,
    /// Camera frames of one eye (0 = left, 1 = right).
    Camera(u32),
}

impl Stream {
    /// Every stream a stub can publish.
    pub const ALL: [Stream; 7] = [
        Stream::Imu,
        Stream::Target,
        Stream::EyeCommand,
        Stream::NeckCommand,
        Stream::MotorState,
        Stream::Camera(0),
        Stream::Camera(1),
    ];

    /// The service it publishes, by its name in the catalogue (`gaze_common::topics`).
    pub fn topic(self) -> &'static str {
        match self {
            Stream::Imu => topics::IMU.name,
            Stream::Target => topics::TARGET.name,
            Stream::EyeCommand => topics::EYE_COMMAND.name,
            Stream::NeckCommand => topics::NECK_COMMAND.name,
            Stream::MotorState => topics::MOTOR_STATE.name,
            Stream::Camera(c) => topics::CAMERA[c.min(1) as usize].name,
        }
    }
}

impl FromStr for Stream {
    type Err = String;
    /// A topic's name; a camera's may be written with `_` for its `/` (`camera_left`).
    fn from_str(s: &str) -> Result<Self, String> {
        Stream::ALL
            .into_iter()
            .find(|st| st.topic() == s || st.topic().replace('/', "_") == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Stream::ALL.iter().map(|st| st.topic()).collect();
                format!("unknown stream {s:?}: {}", names.join(", "))
            })
    }
}

/// `STREAM@HZ`, e.g. `imu@60`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamSpec {
    pub stream: Stream,
    pub rate_hz: f64,
}

impl FromStr for StreamSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (name, rate) = s
            .split_once('@')
            .ok_or_else(|| format!("{s:?}: expected STREAM@HZ, e.g. imu@60"))?;
        let rate_hz: f64 = rate
            .parse()
            .map_err(|_| format!("{s:?}: bad rate {rate:?}"))?;
        if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= 10_000.0) {
            return Err(format!("{s:?}: rate must be in (0, 10000] Hz"));
        }
        Ok(Self {
            stream: name.parse()?,
            rate_hz,
        })
    }
}

/// Faults by tick index: every Nth tick (0 = never).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Faults {
    /// Ticks `k` with `k % gap_every < gap_len` (k ≥ 1) send nothing.
    pub gap_every: u64,
    pub gap_len: u64,
    /// Every `burst_every`th tick sends `burst_len` samples at once.
    pub burst_every: u64,
    pub burst_len: u64,
    pub nan_every: u64,
    pub inf_every: u64,
    /// Frames only: a header announcing one size over a payload of another.
    pub wrong_size_every: u64,
}

/// What tick `k` does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    Send,
    Skip,
    Burst(u64),
    Poison(f64),
    WrongSize,
}

fn every(n: u64, k: u64) -> bool {
    n > 0 && k > 0 && k.is_multiple_of(n)
}

impl Faults {
    /// Gaps first, then bursts, NaN, inf, wrong size.
    pub fn action(&self, k: u64) -> Action {
        if self.gap_every > 0 && k >= self.gap_every && k % self.gap_every < self.gap_len {
            Action::Skip
        } else if every(self.burst_every, k) && self.burst_len > 1 {
            Action::Burst(self.burst_len)
        } else if every(self.nan_every, k) {
            Action::Poison(f64::NAN)
        } else if every(self.inf_every, k) {
            Action::Poison(f64::INFINITY)
        } else if every(self.wrong_size_every, k) {
            Action::WrongSize
        } else {
            Action::Send
        }
    }
}

/// A fixed-size message of one of the pub/sub streams.
// By value on purpose: one is made per tick and sent at once; boxing would allocate per sample.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sample {
    Imu(ImuSample),
    Target(TargetObs),
    EyeCommand(EyeCommand),
    NeckCommand(NeckCommand),
    MotorState(MotorState),
}

/// Slow head motion every stream agrees on: a 0.5 Hz sway of 0.05 rad.
fn sway(t_s: f64) -> f64 {
    0.05 * (TAU * 0.5 * t_s).sin()
}

/// Parameters a message needs beyond its index and time.
#[derive(Debug, Clone, Copy)]
pub struct Context {
    pub tracker_id: u32,
    pub width: u32,
    pub height: u32,
}

/// The sample of `stream` with sequence number `seq` at `t_ns` (CLOCK_MONOTONIC); `t_s` drives the motion.
/// None for camera streams (see `frame_header`).
pub fn sample(stream: Stream, seq: u64, t_ns: u64, t_s: f64, ctx: &Context) -> Option<Sample> {
    let a = sway(t_s);
    let rate = 0.05 * TAU * 0.5 * (TAU * 0.5 * t_s).cos();
    Some(match stream {
        Stream::Imu => Sample::Imu(ImuSample {
            seq,
            t_ns,
            sensor_counter: (seq & 0xFFFF) as u32,
            flags: imu_flags::HAS_ORIENTATION | imu_flags::HAS_MAG,
            acc: [9.81 * a.sin(), 0.0, 9.81 * a.cos()],
            gyr: [rate, 0.0, 0.0],
            mag: [1.0, 0.0, 0.0],
            quat: [(a / 2.0).cos(), (a / 2.0).sin(), 0.0, 0.0],
        }),
        Stream::Target => {
            let (cx, cy) = (ctx.width as f64 / 2.0, ctx.height as f64 / 2.0);
            let f = ctx.width as f64; // ≈ 53° field of view
            Sample::Target(TargetObs {
                seq,
                t_ns,
                frame_seq: seq,
                processing_ns: 300_000,
                camera: (seq % 2) as u32,
                tracker_id: ctx.tracker_id,
                found: true,
                has_roll: true,
                pixel: [cx + f * a, cy],
                direction: [-a, 0.0, a],
                confidence: 0.9,
                ..TargetObs::default()
            })
        }
        Stream::EyeCommand => {
            let eye = EyeAngles {
                angles: [-a, 0.0, -a],
                rates: [-rate, 0.0, -rate],
            };
            Sample::EyeCommand(EyeCommand {
                seq,
                t_ns,
                origin_imu_seq: seq,
                published_ns: t_ns,
                mode: Mode::Full as u32,
                eyes: [eye; 2],
                ..EyeCommand::default()
            })
        }
        Stream::NeckCommand => Sample::NeckCommand(NeckCommand {
            seq,
            t_ns,
            angles: [a, 0.0, 0.0],
        }),
        Stream::MotorState => {
            let mut joints = [JointState::default(); JOINTS];
            for (j, js) in joints.iter_mut().enumerate() {
                let target = if j < 3 { a * (j == 0) as u8 as f64 } else { -a };
                *js = JointState {
                    angle: target,
                    target,
                    read_ns: t_ns,
                    status: joint_status::ENABLED | joint_status::FRESH,
                    _pad: 0,
                };
            }
            Sample::MotorState(MotorState {
                seq,
                t_ns,
                origin_imu_seq: seq,
                command_seq: seq,
                written_ns: t_ns + 150_000,
                write_start_ns: t_ns + 100_000,
                bytes_written: 90,
                command_bytes: 80,
                outcome: 0,
                _pad: 0,
                joints,
            })
        }
        Stream::Camera(_) => return None,
    })
}

impl Sample {
    /// Puts `v` (NaN or inf) into the values a consumer computes with.
    pub fn poison(&mut self, v: f64) {
        match self {
            Sample::Imu(s) => {
                s.gyr[0] = v;
                s.acc[2] = v;
            }
            Sample::Target(s) => {
                s.direction[0] = v;
                s.pixel[0] = v;
            }
            Sample::EyeCommand(s) => s.eyes[0].angles[0] = v,
            Sample::NeckCommand(s) => s.angles[0] = v,
            Sample::MotorState(s) => s.joints[3].angle = v,
        }
    }
}

/// The header of a YUYV frame of `ctx.width × ctx.height`; `wrong_size` announces that size over a payload
/// of half the bytes (a consumer must reject it).
pub fn frame_header(
    camera: u32,
    seq: u64,
    t_ns: u64,
    ctx: &Context,
    wrong_size: bool,
) -> FrameHeader {
    let stride = ctx.width * 2;
    let full = stride * ctx.height;
    FrameHeader {
        seq,
        t_ns,
        dropped: 0,
        camera,
        width: ctx.width,
        height: ctx.height,
        stride,
        fourcc: FOURCC_YUYV,
        bytes_used: if wrong_size { full / 2 } else { full },
    }
}

/// Paints stub camera frames with the real target (a triangle with its red dot, `gaze_plant::render`), drifting
/// sideways with the sway, as a camera fixed in the head 1 m from the screen sees it: a real tracker finds it.
pub struct FramePainter {
    renderer: Renderer,
}

impl FramePainter {
    pub fn new(ctx: &Context) -> Self {
        Self {
            renderer: Renderer::new(RenderConfig {
                intrinsics: Intrinsics::from_hfov(ctx.width, ctx.height, 45f64.to_radians()),
                ..RenderConfig::default()
            }),
        }
    }

    /// The target's centre on the screen at `t_s` (world y, z), m: a 10 cm, 0.5 Hz sideways drift.
    pub fn target_centre_m(t_s: f64) -> [f64; 2] {
        [2.0 * sway(t_s), 0.0]
    }

    /// Fills `buf` with the frame at `t_s`; a buffer of another size (a wrong-size fault) is filled grey.
    pub fn paint(&mut self, buf: &mut [u8], t_s: f64) {
        let scene = Scene {
            centre_m: Self::target_centre_m(t_s),
            ..Scene::default()
        };
        if self
            .renderer
            .render_yuyv(&Isometry3::identity(), &scene, buf)
            .is_err()
        {
            for px in buf.chunks_exact_mut(2) {
                px.copy_from_slice(&[96, 128]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CTX: Context = Context {
        tracker_id: 7,
        width: 320,
        height: 240,
    };

    #[test]
    fn specs_parse_and_bad_ones_say_why() {
        assert_eq!(
            "imu@60".parse::<StreamSpec>().unwrap(),
            StreamSpec {
                stream: Stream::Imu,
                rate_hz: 60.0
            }
        );
        assert_eq!(
            "camera/right@30".parse::<StreamSpec>().unwrap().stream,
            Stream::Camera(1)
        );
        assert!(
            "imu"
                .parse::<StreamSpec>()
                .unwrap_err()
                .contains("STREAM@HZ")
        );
        assert!("imu@0".parse::<StreamSpec>().is_err());
        let unknown = "gps@5".parse::<StreamSpec>().unwrap_err();
        assert!(
            unknown.contains("gps") && unknown.contains("camera/left"),
            "{unknown}"
        );
    }

    #[test]
    fn every_stream_parses_from_its_catalogue_name() {
        for st in Stream::ALL {
            assert_eq!(st.topic().parse::<Stream>(), Ok(st));
        }
        assert_eq!("camera_left".parse::<Stream>(), Ok(Stream::Camera(0)));
        assert_eq!(Stream::EyeCommand.topic(), topics::EYE_COMMAND.name);
    }

    #[test]
    fn fault_schedule() {
        let f = Faults {
            gap_every: 10,
            gap_len: 3,
            nan_every: 4,
            burst_every: 7,
            burst_len: 5,
            ..Faults::default()
        };
        let acts: Vec<Action> = (1..=12).map(|k| f.action(k)).collect();
        assert!(
            matches!(acts[3], Action::Poison(v) if v.is_nan()),
            "{:?}",
            acts[3]
        );
        assert_eq!(acts[6], Action::Burst(5));
        assert_eq!(&acts[9..12], &[Action::Skip, Action::Skip, Action::Skip]);
        assert_eq!(acts[0], Action::Send);
        assert_eq!(Faults::default().action(5), Action::Send);
    }

    #[test]
    fn content_is_plausible_and_poison_reaches_it() {
        let Some(Sample::Imu(s)) = sample(Stream::Imu, 3, 10, 0.3, &CTX) else {
            panic!()
        };
        let g = (s.acc[0].powi(2) + s.acc[2].powi(2)).sqrt();
        assert!((g - 9.81).abs() < 1e-9 && s.seq == 3 && s.t_ns == 10);
        let mut t = sample(Stream::Target, 1, 5, 0.1, &CTX).unwrap();
        let Sample::Target(o) = t else { panic!() };
        assert_eq!(o.tracker_id, 7);
        assert!(o.found && o.pixel[0] > 0.0 && o.pixel[0] < 320.0);
        t.poison(f64::NAN);
        let Sample::Target(o) = t else { panic!() };
        assert!(o.direction[0].is_nan());
        assert!(sample(Stream::Camera(0), 1, 1, 0.0, &CTX).is_none());
    }

    #[test]
    fn frames_have_consistent_or_deliberately_wrong_sizes() {
        let h = frame_header(1, 2, 3, &CTX, false);
        assert_eq!(h.bytes_used, 320 * 240 * 2);
        assert_eq!(h.stride, 640);
        let bad = frame_header(1, 2, 3, &CTX, true);
        assert_ne!(bad.bytes_used, bad.stride * bad.height);
        // A real tracker finds the painted target, and sees it move.
        let tracker = gaze_tracker::Tracker::new(
            gaze_tracker::Algo::Centroid,
            Intrinsics::from_hfov(320, 240, 45f64.to_radians()),
            7,
        );
        let mut painter = FramePainter::new(&CTX);
        let mut yaw = Vec::new();
        for t_s in [0.0, 0.5] {
            let mut buf = vec![0u8; h.bytes_used as usize];
            painter.paint(&mut buf, t_s);
            let obs = tracker.process(&h, &buf).unwrap();
            assert!(obs.found, "t = {t_s}");
            yaw.push(obs.direction[0]);
        }
        assert!((yaw[0] - yaw[1]).abs() > 0.05, "{yaw:?}");
        let mut short = vec![0u8; bad.bytes_used as usize];
        painter.paint(&mut short, 0.0);
        assert!(short.iter().step_by(2).all(|&y| y == 96));
    }
}
