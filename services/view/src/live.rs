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
//! (`gaze_recorder::channel`), and `gaze_present`'s topics (the cameras as `foxglove.RawImage`, each
//! observation as `foxglove.ImageAnnotations` on its camera, the encoder angles as
//! `foxglove.FrameTransforms`, and the derived metrics as JSON), which the recordings have too: a live
//! connection and a recording look the same.

use crate::config::ViewConfig;
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServerHandle};
use gaze_common::bus::{Bus, BusError, Instance, Ipc, PolledFrameSub, PolledSub};
use gaze_common::health::Heartbeat;
use gaze_common::msg::*;
use gaze_common::service_loop;
use gaze_common::topics::{HEALTH, Message};
use gaze_present::{Presenter, Sink, Topic};
use gaze_recorder::channel::{Channel, Record};
use gaze_recorder::recorder::FrameThrottle;
use iceoryx2::prelude::*;
use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

/// The process name on the bus and in heartbeats.
pub const PROCESS: &str = "view";

/// How often every subscriber is drained: well inside the shortest span a subscriber buffer holds (2 frames
/// at 15 fps, 8 commands at 60 Hz: 133 ms), as the recorder's.
const POLL_PERIOD: Duration = Duration::from_millis(10);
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

fn raw_channel(
    ctx: &Arc<Context>,
    topic: &str,
    encoding: &str,
    schema: Option<Schema>,
) -> Result<Arc<RawChannel>, ViewError> {
    ctx.channel_builder(topic)
        .message_encoding(encoding)
        .schema(schema)
        .build_raw()
        .map_err(|source| ViewError::Channel {
            topic: topic.to_string(),
            source,
        })
}

/// Every channel the view serves.
pub struct Channels {
    /// By `Channel::index`; `None` for the cameras, which are `Topic::Image`.
    recorded: Vec<Option<Arc<RawChannel>>>,
    /// By `Topic::index`.
    presented: Vec<Arc<RawChannel>>,
}

impl Channels {
    /// Makes every channel in `ctx` (`Context::get_channel_by_topic` finds them).
    pub fn new(ctx: &Arc<Context>) -> Result<Self, ViewError> {
        let recorded = Channel::ALL
            .iter()
            .map(|c| {
                let Some(schema) = c.schema() else {
                    return Ok(None);
                };
                let schema = serde_json::to_vec(&schema).expect("a JSON value serializes");
                let schema = Schema::new(c.schema_name(), "jsonschema", schema);
                raw_channel(ctx, &c.topic(), "json", Some(schema)).map(Some)
            })
            .collect::<Result<_, _>>()?;
        let presented = Topic::ALL
            .iter()
            .map(|t| {
                let (encoding, schema) = t.encoding();
                raw_channel(ctx, &t.name(), &encoding, schema)
            })
            .collect::<Result<_, _>>()?;
        Ok(Self {
            recorded,
            presented,
        })
    }
}

/// The server's channels, as the presenter's sink, and what they served.
struct Served {
    channels: Channels,
    frames_served: u64,
    messages_served: u64,
}

impl Sink for Served {
    type Error = Infallible;

    fn wants(&self, topic: Topic) -> bool {
        self.channels.presented[topic.index()].has_sinks()
    }

    fn log(&mut self, topic: Topic, message: &[u8], t_ns: u64) -> Result<(), Infallible> {
        self.channels.presented[topic.index()]
            .log_with_meta(message, PartialMetadata::with_log_time(t_ns));
        match topic {
            Topic::Image(_) => self.frames_served += 1,
            _ => self.messages_served += 1,
        }
        Ok(())
    }
}

/// What the view keeps between messages, and what it has served.
struct View {
    served: Served,
    presenter: Presenter,
    throttles: [FrameThrottle; 2],
    frames_unshown: u64,
}

fn infallible(r: Result<(), Infallible>) {
    r.unwrap_or_else(|e| match e {});
}

impl View {
    fn take(&mut self, record: Record) {
        if let Some(channel) = &self.served.channels.recorded[record.channel().index()]
            && channel.has_sinks()
            && let Some(json) = record.to_json()
        {
            let bytes = serde_json::to_vec(&json).expect("messages serialize");
            channel.log_with_meta(&bytes, PartialMetadata::with_log_time(record.t_ns()));
            self.served.messages_served += 1;
        }
        infallible(record.present(&mut self.presenter, &mut self.served));
    }

    fn frame(&mut self, eye: Eye, header: &FrameHeader, pixels: &[u8]) {
        let due =
            self.served.wants(Topic::Image(eye)) && self.throttles[eye.index()].take(header.t_ns);
        let shown = self
            .presenter
            .frame(eye, header, due.then_some(pixels), &mut self.served)
            .unwrap_or_else(|e| match e {});
        self.frames_unshown += u64::from(!shown);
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
        served: Served {
            channels,
            frames_served: 0,
            messages_served: 0,
        },
        presenter: Presenter::new(Some(cfg.frames.clone())),
        throttles: [FrameThrottle::new(cfg.images.rate_hz); 2],
        frames_unshown: 0,
    };
    let counters = |v: &View| {
        [
            (heartbeat::PORT, u64::from(port)),
            (heartbeat::CLIENTS, server.client_count() as u64),
            (heartbeat::FRAMES_SERVED, v.served.frames_served),
            (heartbeat::MESSAGES_SERVED, v.served.messages_served),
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
                infallible(view.presenter.summaries(tick.now_ns, &mut view.served));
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
