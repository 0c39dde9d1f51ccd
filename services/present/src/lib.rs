//! gaze-present: the running set as Foxglove shows it, one copy for the live view (gaze-view, on its
//! WebSocket server) and the recordings (gaze-recorder, in the MCAP file), so that a file and a live
//! connection look the same (docs/design.md, "Live view").
//!
//! Pure: `convert` (bus messages in Foxglove's well-known schemas), `metrics` (the derived JSON channels),
//! `frames` (the head's frames of the transforms). [`Presenter`] takes the bus's messages in order and hands
//! each [`Topic`]'s messages, encoded, to a [`Sink`]: the view's channels or the recorder's file.

pub mod convert;
pub mod frames;
pub mod metrics;

use crate::frames::FramesConfig;
use crate::metrics::{GazeError, HealthTable, Latency, ModeState};
use foxglove::messages::{FrameTransforms, ImageAnnotations, RawImage};
use foxglove::{Encode, Schema};
use gaze_common::msg::{
    ActiveTracker, Eye, EyeCommand, FrameHeader, Health, MotorState, TargetObs, Truth,
};
use serde::Serialize;

/// How often the mode, latency and health channels are sent, in the time the caller gives.
pub const SUMMARY_PERIOD_NS: u64 = 500_000_000;
/// The span of the latency percentiles.
pub const LATENCY_WINDOW_NS: u64 = 5_000_000_000;

/// The topic names, beside the recorder's channels (`gaze_recorder::channel`: `/imu`, `/motor_state`, …).
pub mod topics {
    use gaze_common::msg::Eye;
    use gaze_common::topics::CAMERA;

    pub const TRANSFORMS: &str = "/tf";
    pub const GAZE_ERROR: &str = "/gaze/error";
    pub const MODE: &str = "/gaze/mode";
    pub const LATENCY: &str = "/gaze/latency";
    pub const HEALTH: &str = "/gaze/health";

    /// A camera's images: its bus service with a leading slash, as the recorder names its channels.
    pub fn image(eye: Eye) -> String {
        format!("/{}", CAMERA[eye.index()].name)
    }

    /// The annotations of a camera's image, beside its image topic.
    pub fn annotations(eye: Eye) -> String {
        format!("{}/annotations", image(eye))
    }
}

/// A channel in Foxglove's terms that the presenter fills.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    /// `foxglove.RawImage`.
    Image(Eye),
    /// `foxglove.ImageAnnotations` on the image of the same eye.
    Annotations(Eye),
    /// `foxglove.FrameTransforms`: body → head → eye_left, eye_right.
    Transforms,
    /// JSON (`metrics`): per truth sample; the last three every `SUMMARY_PERIOD_NS`.
    GazeError,
    Mode,
    Latency,
    Health,
}

impl Topic {
    /// In `index` order.
    pub const ALL: [Topic; 9] = [
        Topic::Image(Eye::Left),
        Topic::Image(Eye::Right),
        Topic::Annotations(Eye::Left),
        Topic::Annotations(Eye::Right),
        Topic::Transforms,
        Topic::GazeError,
        Topic::Mode,
        Topic::Latency,
        Topic::Health,
    ];

    pub fn index(self) -> usize {
        match self {
            Topic::Image(e) => e.index(),
            Topic::Annotations(e) => 2 + e.index(),
            Topic::Transforms => 4,
            Topic::GazeError => 5,
            Topic::Mode => 6,
            Topic::Latency => 7,
            Topic::Health => 8,
        }
    }

    pub fn name(self) -> String {
        match self {
            Topic::Image(e) => topics::image(e),
            Topic::Annotations(e) => topics::annotations(e),
            Topic::Transforms => topics::TRANSFORMS.into(),
            Topic::GazeError => topics::GAZE_ERROR.into(),
            Topic::Mode => topics::MODE.into(),
            Topic::Latency => topics::LATENCY.into(),
            Topic::Health => topics::HEALTH.into(),
        }
    }

    /// The message encoding and the schema: Foxglove's protobuf ones for its well-known messages, JSON
    /// without a schema for the derived metrics.
    pub fn encoding(self) -> (String, Option<Schema>) {
        fn of<M: Encode>() -> (String, Option<Schema>) {
            (M::get_message_encoding(), M::get_schema())
        }
        match self {
            Topic::Image(_) => of::<RawImage>(),
            Topic::Annotations(_) => of::<ImageAnnotations>(),
            Topic::Transforms => of::<FrameTransforms>(),
            Topic::GazeError | Topic::Mode | Topic::Latency | Topic::Health => {
                ("json".into(), None)
            }
        }
    }
}

/// Where the presenter's messages go.
pub trait Sink {
    type Error;
    /// Whether messages of `topic` are taken now: a live view with no client subscribed skips the work.
    fn wants(&self, topic: Topic) -> bool;
    /// One message of `topic`, encoded as `Topic::encoding` says, at log time `t_ns` (CLOCK_MONOTONIC).
    fn log(&mut self, topic: Topic, message: &[u8], t_ns: u64) -> Result<(), Self::Error>;
}

/// What the presentation keeps between messages: the frames' sizes (for the annotations), the mode and the
/// tracker fusion follows, the latency windows and the health table.
#[derive(Debug, Clone)]
pub struct Presenter {
    /// `None`: no transforms.
    frames: Option<FramesConfig>,
    /// The size of each camera's latest frame, for its observations' annotations.
    frame_size: [Option<(u32, u32)>; 2],
    mode: ModeState,
    latency: Latency,
    health: HealthTable,
    last_summary_ns: Option<u64>,
    buf: Vec<u8>,
}

impl Presenter {
    pub fn new(frames: Option<FramesConfig>) -> Self {
        Self {
            frames,
            frame_size: [None; 2],
            mode: ModeState::default(),
            latency: Latency::new(LATENCY_WINDOW_NS),
            health: HealthTable::default(),
            last_summary_ns: None,
            buf: Vec::with_capacity(4096),
        }
    }

    fn log<S: Sink>(
        &mut self,
        sink: &mut S,
        topic: Topic,
        message: &impl Encode,
        t_ns: u64,
    ) -> Result<(), S::Error> {
        self.buf.clear();
        message
            .encode(&mut self.buf)
            .unwrap_or_else(|_| unreachable!("a Vec grows: encoding cannot run out of room"));
        sink.log(topic, &self.buf, t_ns)
    }

    fn log_json<S: Sink>(
        &mut self,
        sink: &mut S,
        topic: Topic,
        value: &impl Serialize,
        t_ns: u64,
    ) -> Result<(), S::Error> {
        if !sink.wants(topic) {
            return Ok(());
        }
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, value).expect("the metrics serialize");
        sink.log(topic, &self.buf, t_ns)
    }

    /// An observation: its annotations on its camera's image (once a frame of that camera has been seen).
    pub fn target<S: Sink>(&mut self, o: &TargetObs, sink: &mut S) -> Result<(), S::Error> {
        self.latency.target(o);
        let Some(eye) = Eye::from_u32(o.camera) else {
            return Ok(());
        };
        let topic = Topic::Annotations(eye);
        match self.frame_size[eye.index()] {
            Some((w, h)) if sink.wants(topic) => {
                let a = convert::annotations(o, w, h, self.mode.follows(o.tracker_id));
                self.log(sink, topic, &a, o.t_ns)
            }
            _ => Ok(()),
        }
    }

    /// A command: the mode, when it changed.
    pub fn eye_command<S: Sink>(&mut self, c: &EyeCommand, sink: &mut S) -> Result<(), S::Error> {
        self.latency.eye_command(c);
        if self.mode.eye_command(c) {
            self.send_mode(c.t_ns, sink)?;
        }
        Ok(())
    }

    /// A motor state: the transforms from its encoder angles, at the time they were read.
    pub fn motor_state<S: Sink>(&mut self, m: &MotorState, sink: &mut S) -> Result<(), S::Error> {
        self.latency.motor_state(m);
        match &self.frames {
            Some(frames) if sink.wants(Topic::Transforms) => {
                let tf = convert::transforms(m, frames);
                self.log(sink, Topic::Transforms, &tf, convert::transforms_time(m))
            }
            _ => Ok(()),
        }
    }

    /// A truth sample: the gaze error in degrees.
    pub fn truth<S: Sink>(&mut self, t: &Truth, sink: &mut S) -> Result<(), S::Error> {
        self.log_json(sink, Topic::GazeError, &GazeError::of(t), t.t_ns)
    }

    pub fn health(&mut self, h: &Health) {
        self.health.heartbeat(h);
    }

    pub fn active_tracker(&mut self, a: &ActiveTracker) {
        self.mode.active_tracker(a);
    }

    /// A camera frame: its size is kept for its observations' annotations; its image is logged when
    /// `pixels` are given and the sink wants it. False for a format Foxglove has no raw encoding for.
    pub fn frame<S: Sink>(
        &mut self,
        eye: Eye,
        header: &FrameHeader,
        pixels: Option<&[u8]>,
        sink: &mut S,
    ) -> Result<bool, S::Error> {
        self.frame_size[eye.index()] = Some((header.width, header.height));
        let topic = Topic::Image(eye);
        let Some(pixels) = pixels.filter(|_| sink.wants(topic)) else {
            return Ok(true);
        };
        match convert::raw_image(eye, header, pixels) {
            Some(img) => self.log(sink, topic, &img, header.t_ns).map(|()| true),
            None => Ok(false),
        }
    }

    fn send_mode<S: Sink>(&mut self, t_ns: u64, sink: &mut S) -> Result<(), S::Error> {
        let summary = self.mode.summary(t_ns);
        self.log_json(sink, Topic::Mode, &summary, t_ns)
    }

    /// The mode (again, for clients that connected since), latency and health, once `SUMMARY_PERIOD_NS`
    /// has passed since the last time, at `now_ns`.
    pub fn summaries<S: Sink>(&mut self, now_ns: u64, sink: &mut S) -> Result<(), S::Error> {
        if self
            .last_summary_ns
            .is_some_and(|t| now_ns.saturating_sub(t) < SUMMARY_PERIOD_NS)
        {
            return Ok(());
        }
        self.last_summary_ns = Some(now_ns);
        self.send_mode(now_ns, sink)?;
        let latency = self.latency.summary(now_ns);
        self.log_json(sink, Topic::Latency, &latency, now_ns)?;
        let health = self.health.summary(now_ns);
        self.log_json(sink, Topic::Health, &health, now_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use foxglove::Decode;
    use gaze_common::geometry::JointOrder;
    use gaze_common::msg::{FOURCC_MJPG, FOURCC_YUYV, Mode};

    /// Everything logged, and the topics wanted.
    #[derive(Default)]
    struct Log {
        unwanted: Vec<Topic>,
        messages: Vec<(Topic, Vec<u8>, u64)>,
    }

    impl Sink for Log {
        type Error = std::convert::Infallible;
        fn wants(&self, topic: Topic) -> bool {
            !self.unwanted.contains(&topic)
        }
        fn log(&mut self, topic: Topic, message: &[u8], t_ns: u64) -> Result<(), Self::Error> {
            self.messages.push((topic, message.to_vec(), t_ns));
            Ok(())
        }
    }

    impl Log {
        fn of(&self, topic: Topic) -> Vec<(&[u8], u64)> {
            self.messages
                .iter()
                .filter(|m| m.0 == topic)
                .map(|m| (m.1.as_slice(), m.2))
                .collect()
        }
    }

    fn frames() -> FramesConfig {
        FramesConfig {
            eye_joint_order: JointOrder::Zyx,
            eye_offset_m: [[0.05, 0.035, -0.04], [0.05, -0.035, -0.04]],
            neck_to_head_m: [-0.02, 0.0, 0.1],
        }
    }

    fn header(t_ns: u64, fourcc: u32) -> FrameHeader {
        FrameHeader {
            t_ns,
            width: 2,
            height: 1,
            stride: 4,
            fourcc,
            bytes_used: 4,
            ..Default::default()
        }
    }

    #[test]
    fn topics_are_in_index_order_with_distinct_names_and_foxglove_schemas() {
        for (i, t) in Topic::ALL.iter().enumerate() {
            assert_eq!(t.index(), i, "{t:?}");
        }
        let mut names: Vec<String> = Topic::ALL.iter().map(|t| t.name()).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), Topic::ALL.len());
        assert_eq!(Topic::Image(Eye::Right).name(), "/camera/right");
        assert_eq!(
            Topic::Annotations(Eye::Left).name(),
            "/camera/left/annotations"
        );
        let (encoding, schema) = Topic::Transforms.encoding();
        let schema = schema.unwrap();
        assert_eq!(
            (
                encoding.as_str(),
                schema.name.as_str(),
                schema.encoding.as_str()
            ),
            ("protobuf", "foxglove.FrameTransforms", "protobuf")
        );
        assert_eq!(Topic::Health.encoding(), ("json".to_string(), None));
    }

    #[test]
    fn an_observation_is_annotated_on_the_size_of_its_cameras_last_frame() {
        let mut p = Presenter::new(None);
        let mut log = Log::default();
        let obs = TargetObs {
            t_ns: 7,
            camera: 1,
            found: true,
            pixel: [0.5, 0.5],
            ..Default::default()
        };
        p.target(&obs, &mut log).unwrap();
        assert!(log.messages.is_empty(), "no frame of that camera yet");
        assert!(
            p.frame(Eye::Right, &header(1, FOURCC_YUYV), None, &mut log)
                .unwrap()
        );
        assert!(
            log.messages.is_empty(),
            "a frame without its pixels: its size only"
        );
        p.target(&obs, &mut log).unwrap();
        let [(bytes, t)] = log.of(Topic::Annotations(Eye::Right))[..] else {
            panic!("{:?}", log.messages.len());
        };
        let a = ImageAnnotations::decode(bytes).unwrap();
        // The 2×1 frame's centre, and the estimate half a pixel on (convert's pixel convention).
        assert_eq!(a.points[0].points[0].y, 0.5);
        assert_eq!(a.circles[0].position.unwrap().x, 1.0);
        assert_eq!(t, 7);
    }

    #[test]
    fn images_and_transforms_are_logged_when_wanted_and_known() {
        let mut p = Presenter::new(None);
        let mut log = Log::default();
        let m = MotorState {
            written_ns: 9,
            ..Default::default()
        };
        p.motor_state(&m, &mut log).unwrap();
        assert!(
            log.messages.is_empty(),
            "no frames configured: no transforms"
        );
        let mut p = Presenter::new(Some(frames()));
        p.motor_state(&m, &mut log).unwrap();
        let [(bytes, 9)] = log.of(Topic::Transforms)[..] else {
            panic!("one transform at the cycle's time");
        };
        assert_eq!(FrameTransforms::decode(bytes).unwrap().transforms.len(), 3);
        let pixels = [1, 2, 3, 4];
        assert!(
            p.frame(Eye::Left, &header(5, FOURCC_YUYV), Some(&pixels), &mut log)
                .unwrap()
        );
        let img = RawImage::decode(log.of(Topic::Image(Eye::Left))[0].0).unwrap();
        assert_eq!(
            (&img.data[..], img.encoding.as_str()),
            (&pixels[..], "yuyv")
        );
        assert!(
            !p.frame(Eye::Left, &header(6, FOURCC_MJPG), Some(&pixels), &mut log)
                .unwrap()
        );
        log.unwanted = vec![Topic::Image(Eye::Left), Topic::Transforms];
        let before = log.messages.len();
        p.frame(Eye::Left, &header(7, FOURCC_YUYV), Some(&pixels), &mut log)
            .unwrap();
        p.motor_state(&m, &mut log).unwrap();
        assert_eq!(log.messages.len(), before, "nothing unwanted is logged");
    }

    #[test]
    fn the_mode_is_sent_at_a_change_and_the_summaries_once_a_period() {
        let mut p = Presenter::new(None);
        let mut log = Log::default();
        let full = EyeCommand {
            t_ns: 10,
            mode: Mode::Full as u32,
            ..Default::default()
        };
        p.eye_command(&full, &mut log).unwrap();
        p.eye_command(&EyeCommand { t_ns: 20, ..full }, &mut log)
            .unwrap();
        assert_eq!(log.of(Topic::Mode).len(), 1, "sent at the change only");
        p.health(&gaze_common::health::Heartbeat::new("imu").beat(
            gaze_common::msg::ProcState::Running,
            0,
            &[],
        ));
        p.summaries(1_000, &mut log).unwrap();
        p.summaries(1_000 + SUMMARY_PERIOD_NS - 1, &mut log)
            .unwrap();
        p.summaries(1_000 + SUMMARY_PERIOD_NS, &mut log).unwrap();
        let times: Vec<u64> = log.of(Topic::Latency).iter().map(|m| m.1).collect();
        assert_eq!(times, [1_000, 1_000 + SUMMARY_PERIOD_NS]);
        let mode: serde_json::Value = serde_json::from_slice(log.of(Topic::Mode)[1].0).unwrap();
        assert_eq!(mode["mode_name"], "full");
        let health: serde_json::Value = serde_json::from_slice(log.of(Topic::Health)[0].0).unwrap();
        assert_eq!(health["processes"][0]["name"], "imu");
    }
}
