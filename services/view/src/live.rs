//! The view process: one more polled subscriber of every service, and a Foxglove WebSocket server.
//!
//! Like the recorder it only polls (a publisher pays a syscall per listener it notifies, and the view must
//! cost the set nothing): every `POLL_PERIOD` it drains each subscriber, which copies the sample out and lets
//! it go, and logs what a client subscribed to. Logging never waits: the server queues each client's
//! messages (`server.backlog`) and drops the oldest when a client falls behind. So a slow or stalled client
//! loses messages and nothing else; and should the view itself stall, the bus overwrites the oldest samples
//! of its subscribers (safe overflow), which no publisher waits for either.
//!
//! Channels: every recorder channel but the cameras under the recorder's topic, schema and JSON
//! (`gaze_recorder::channel`), so that a live connection and a recording look the same; the cameras as
//! `foxglove.RawImage`, each observation as `foxglove.ImageAnnotations` on its camera, the encoder angles as
//! `foxglove.FrameTransforms`, and the derived metrics (`crate::metrics`) as JSON.

use crate::config::ViewConfig;
use crate::convert;
use crate::metrics::{GazeError, HealthTable, Latency, ModeState};
use foxglove::messages::{FrameTransforms, ImageAnnotations, RawImage};
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServerHandle};
use gaze_common::bus::{Bus, BusError, Instance, Ipc, PolledFrameSub, PolledSub};
use gaze_common::health::Heartbeat;
use gaze_common::msg::*;
use gaze_common::service_loop;
use gaze_common::topics::{HEALTH, Message};
use gaze_recorder::channel::{Channel, Record};
use gaze_recorder::recorder::FrameThrottle;
use iceoryx2::prelude::*;
use serde::Serialize;
use std::sync::Arc;
use std::time::Duration;

/// The process name on the bus and in heartbeats.
pub const PROCESS: &str = "view";

/// How often every subscriber is drained: well inside the shortest span a subscriber buffer holds (2 frames
/// at 15 fps, 8 commands at 60 Hz: 133 ms), as the recorder's.
const POLL_PERIOD: Duration = Duration::from_millis(10);
/// How often the mode, latency and health channels are sent.
const SUMMARY_PERIOD_NS: u64 = 500_000_000;
/// The span of the latency percentiles.
const LATENCY_WINDOW_NS: u64 = 5_000_000_000;

/// The view's heartbeat counters.
pub mod heartbeat {
    /// The port the server listens on (the configured one, or the one chosen for port 0).
    pub const PORT: &str = "port";
    /// WebSocket clients connected.
    pub const CLIENTS: &str = "clients";
    /// Camera frames, and all other messages, handed to the server for subscribed clients.
    pub const FRAMES_SERVED: &str = "frames_served";
    pub const MESSAGES_SERVED: &str = "messages_served";
    /// Frames in a format Foxglove has no raw encoding for (not served).
    pub const FRAMES_UNSHOWN: &str = "frames_unshown";
}

/// The Foxglove topics the view adds to the recorder's.
pub mod topics {
    use gaze_common::msg::Eye;
    use gaze_common::topics::CAMERA;

    pub const TRANSFORMS: &str = "/tf";
    pub const GAZE_ERROR: &str = "/gaze/error";
    pub const MODE: &str = "/gaze/mode";
    pub const LATENCY: &str = "/gaze/latency";
    pub const HEALTH: &str = "/gaze/health";

    /// The annotations of a camera's image, beside its image topic (the recorder's `/camera/left`).
    pub fn annotations(eye: Eye) -> String {
        format!("/{}/annotations", CAMERA[eye.index()].name)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("WebSocket server on {host}:{port}: {source}")]
    Server {
        host: String,
        port: u16,
        source: foxglove::FoxgloveError,
    },
    #[error("channel {topic}: {source}")]
    Channel {
        topic: String,
        source: foxglove::FoxgloveError,
    },
}

fn json_channel(
    ctx: &Arc<Context>,
    topic: &str,
    schema: Option<Schema>,
) -> Result<Arc<RawChannel>, ViewError> {
    ctx.channel_builder(topic)
        .message_encoding("json")
        .schema(schema)
        .build_raw()
        .map_err(|source| ViewError::Channel {
            topic: topic.to_string(),
            source,
        })
}

/// Every channel the view serves.
pub struct Channels {
    /// By `Channel::index`; `None` for the cameras, which are `images`.
    recorded: Vec<Option<Arc<RawChannel>>>,
    images: [foxglove::Channel<RawImage>; 2],
    annotations: [foxglove::Channel<ImageAnnotations>; 2],
    transforms: foxglove::Channel<FrameTransforms>,
    gaze_error: Arc<RawChannel>,
    mode: Arc<RawChannel>,
    latency: Arc<RawChannel>,
    health: Arc<RawChannel>,
}

impl Channels {
    /// Makes every channel in `ctx` (`Context::get_channel_by_topic` finds them).
    pub fn new(ctx: &Arc<Context>) -> Result<Self, ViewError> {
        let recorded = Channel::ALL
            .iter()
            .map(|c| {
                if c.is_camera() {
                    return Ok(None);
                }
                let schema = serde_json::to_vec(&c.schema()).expect("a JSON value serializes");
                let schema = Schema::new(c.schema_name(), "jsonschema", schema);
                json_channel(ctx, &c.topic(), Some(schema)).map(Some)
            })
            .collect::<Result<_, _>>()?;
        let typed = |topic: String| ctx.channel_builder(topic);
        Ok(Self {
            recorded,
            images: Eye::BOTH.map(|e| typed(Channel::camera(e).topic()).build()),
            annotations: Eye::BOTH.map(|e| typed(topics::annotations(e)).build()),
            transforms: typed(topics::TRANSFORMS.into()).build(),
            gaze_error: json_channel(ctx, topics::GAZE_ERROR, None)?,
            mode: json_channel(ctx, topics::MODE, None)?,
            latency: json_channel(ctx, topics::LATENCY, None)?,
            health: json_channel(ctx, topics::HEALTH, None)?,
        })
    }
}

/// What the view keeps between messages, and what it has served.
struct View {
    channels: Channels,
    /// The frames of the transforms.
    tf: crate::config::FramesConfig,
    throttles: [FrameThrottle; 2],
    /// The size of each camera's latest frame, for its observations' annotations.
    frame_size: [Option<(u32, u32)>; 2],
    mode: ModeState,
    latency: Latency,
    health: HealthTable,
    last_summary_ns: Option<u64>,
    frames_served: u64,
    frames_unshown: u64,
    messages_served: u64,
}

/// Logs `value` as JSON on `channel` at `t_ns`, if a client subscribed to it. True if it was.
fn log_json(channel: &RawChannel, value: &impl Serialize, t_ns: u64) -> bool {
    if !channel.has_sinks() {
        return false;
    }
    let bytes = serde_json::to_vec(value).expect("the view's values serialize");
    channel.log_with_meta(&bytes, PartialMetadata::with_log_time(t_ns));
    true
}

impl View {
    fn take(&mut self, record: Record) {
        let t_ns = record.t_ns();
        if let Some(channel) = &self.channels.recorded[record.channel().index()]
            && log_json(channel, &record.to_json(), t_ns)
        {
            self.messages_served += 1;
        }
        match &record {
            Record::Target(o) => {
                self.latency.target(o);
                self.annotate(o);
            }
            Record::EyeCommand(c) => {
                self.latency.eye_command(c);
                if self.mode.eye_command(c) {
                    self.send_mode(c.t_ns);
                }
            }
            Record::MotorState(m) => {
                self.latency.motor_state(m);
                let ch = &self.channels.transforms;
                if ch.has_sinks() {
                    ch.log_with_time(
                        &convert::transforms(m, &self.tf),
                        convert::transforms_time(m),
                    );
                    self.messages_served += 1;
                }
            }
            Record::Truth(t) => {
                let served = log_json(&self.channels.gaze_error, &GazeError::of(t), t_ns);
                self.messages_served += u64::from(served);
            }
            Record::Health(h) => self.health.heartbeat(h),
            Record::ActiveTracker(a) => self.mode.active_tracker(a),
            _ => {}
        }
    }

    fn annotate(&mut self, o: &TargetObs) {
        let Some(eye) = Eye::from_u32(o.camera) else {
            return;
        };
        let ch = &self.channels.annotations[eye.index()];
        if let (true, Some((w, h))) = (ch.has_sinks(), self.frame_size[eye.index()]) {
            let a = convert::annotations(o, w, h, self.mode.follows(o.tracker_id));
            ch.log_with_time(&a, o.t_ns);
            self.messages_served += 1;
        }
    }

    fn frame(&mut self, eye: Eye, header: &FrameHeader, pixels: &[u8]) {
        self.frame_size[eye.index()] = Some((header.width, header.height));
        let ch = &self.channels.images[eye.index()];
        if !ch.has_sinks() || !self.throttles[eye.index()].take(header.t_ns) {
            return;
        }
        match convert::raw_image(eye, header, pixels) {
            Some(img) => {
                ch.log_with_time(&img, header.t_ns);
                self.frames_served += 1;
            }
            None => self.frames_unshown += 1,
        }
    }

    fn send_mode(&mut self, t_ns: u64) {
        let served = log_json(&self.channels.mode, &self.mode.summary(t_ns), t_ns);
        self.messages_served += u64::from(served);
    }

    /// The mode (again, for clients that connected since), latency and health, every `SUMMARY_PERIOD_NS`.
    fn summaries(&mut self, now: u64) {
        if self
            .last_summary_ns
            .is_some_and(|t| now.saturating_sub(t) < SUMMARY_PERIOD_NS)
        {
            return;
        }
        self.last_summary_ns = Some(now);
        self.send_mode(now);
        let c = &self.channels;
        let served = u64::from(log_json(&c.latency, &self.latency.summary(now), now))
            + u64::from(log_json(&c.health, &self.health.summary(now), now));
        self.messages_served += served;
    }
}

/// A polled subscriber of one message topic.
trait Source {
    fn drain_into(&self, view: &mut View) -> Result<usize, BusError>;
}

impl<T: Message> Source for PolledSub<T>
where
    Record: From<T>,
{
    fn drain_into(&self, view: &mut View) -> Result<usize, BusError> {
        self.drain(|m| view.take(Record::from(m)))
    }
}

/// One subscriber per message topic of the catalogue (`gaze_common::for_each_message!`).
macro_rules! message_sources {
    ($($variant:ident: $ty:ident = $topic:ident, $schema:literal;)*) => {
        fn message_sources(bus: &Bus) -> Result<Vec<Box<dyn Source>>, BusError> {
            Ok(vec![$(Box::new(bus.polled_subscriber(&<$ty as Message>::TOPIC)?),)*])
        }
    };
}
gaze_common::for_each_message!(message_sources);

fn start_server(
    ctx: &Arc<Context>,
    cfg: &ViewConfig,
    instance: &Instance,
) -> Result<WebSocketServerHandle, ViewError> {
    let s = &cfg.server;
    ctx.websocket_server()
        .name(format!("gaze-view {}", instance.name()))
        .bind(s.host.clone(), s.port)
        .message_backlog_size(s.backlog)
        .start_blocking()
        .map_err(|source| ViewError::Server {
            host: s.host.clone(),
            port: s.port,
            source,
        })
}

/// Serves the instance until SIGTERM/SIGINT.
pub fn serve(instance: &Instance, cfg: &ViewConfig) -> Result<(), ViewError> {
    let ctx = Context::new();
    let channels = Channels::new(&ctx)?;
    let server = start_server(&ctx, cfg, instance)?;
    let port = server.port();
    if !cfg.server.ip().is_loopback() {
        tracing::warn!(
            host = cfg.server.host,
            "serving on a non-loopback address: anyone who reaches it sees the set (docs/security.md)"
        );
    }
    tracing::info!(
        "serving {} on ws://{}:{port}",
        instance.name(),
        cfg.server.host
    );

    let bus = Bus::open(instance, PROCESS)?;
    let sources = message_sources(&bus)?;
    let cameras: [PolledFrameSub; 2] = [
        bus.polled_frame_subscriber(Eye::Left)?,
        bus.polled_frame_subscriber(Eye::Right)?,
    ];
    let health = bus.publisher(&HEALTH)?;
    let mut beat = Heartbeat::new(PROCESS);
    let mut view = View {
        channels,
        tf: cfg.frames.clone(),
        throttles: [FrameThrottle::new(cfg.images.rate_hz); 2],
        frame_size: [None; 2],
        mode: ModeState::default(),
        latency: Latency::new(LATENCY_WINDOW_NS),
        health: HealthTable::default(),
        last_summary_ns: None,
        frames_served: 0,
        frames_unshown: 0,
        messages_served: 0,
    };
    let counters = |v: &View| {
        [
            (heartbeat::PORT, u64::from(port)),
            (heartbeat::CLIENTS, server.client_count() as u64),
            (heartbeat::FRAMES_SERVED, v.frames_served),
            (heartbeat::MESSAGES_SERVED, v.messages_served),
            (heartbeat::FRAMES_UNSHOWN, v.frames_unshown),
        ]
    };

    let ws = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(|e| BusError::Iceoryx {
            what: "create waitset",
            service: PROCESS.into(),
            detail: format!("{e:?}"),
        })?;
    let result = service_loop::run(
        &ws,
        POLL_PERIOD,
        &[&health],
        |wake| -> Result<(), BusError> {
            for source in &sources {
                source.drain_into(&mut view)?;
            }
            for (eye, cam) in Eye::BOTH.into_iter().zip(&cameras) {
                cam.drain(|header, pixels| view.frame(eye, header, pixels))?;
            }
            if let Some(tick) = wake.tick() {
                view.summaries(tick.now_ns);
                if tick.heartbeat {
                    health.send(beat.beat(ProcState::Running, 0, &counters(&view)))?;
                }
            }
            Ok(())
        },
    );
    let _ = health.send(beat.beat(ProcState::Stopped, 0, &counters(&view)));
    // Dropping the shutdown handle aborts the clients' tasks: a stalled client cannot hold up the exit.
    drop(server.stop());
    result.map(drop).map_err(ViewError::from)
}
