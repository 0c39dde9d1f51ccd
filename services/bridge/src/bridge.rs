//! The bridge process: polled subscribers and publishers on the bus, a zenoh session, and one sender thread
//! per export.
//!
//! The set never waits for it. Like the recorder and the view it only polls the bus (every `poll_ms`),
//! so no publisher pays for it; what it polls goes into a bounded queue per export (`queue` samples) that a
//! sender thread empties into zenoh. The samples are droppable: when the link or the peer stalls, zenoh drops
//! what its queue cannot take within a millisecond (uncounted here: the importer's count shows it), and
//! once the lease calls the peer gone no one subscribes and the sender drops and counts each sample; the
//! bridge's own queue drops and counts when the sender falls behind (a slow JPEG encoding). Imports come
//! in on zenoh's threads into a bounded queue per import (dropped and counted when full) that the poll loop
//! publishes on the bus. zenoh reconnects by itself (`crate::session`).
//!
//! The heartbeat carries, per route, the samples handed on (to zenoh, or to the bus), dropped, and payload
//! bytes handed on, and the number of zenoh peers; the state is `degraded` while there is none. With
//! `--stats FILE` the bridge writes the same per route at exit, with the latency of each import (handed to
//! zenoh → published on the bus, which needs both ends on one clock), for the benchmarks.

use crate::config::{BridgeConfig, JpegConfig, socket_addr};
use crate::route::{Direction, Route};
use crate::wire::{self, Wire, WireError};
use crate::{jpeg, session};
use gaze_common::bus::{Bus, BusError, FramePub, Instance, Ipc, PolledFrameSub, PolledSub, Pub};
use gaze_common::clock::now_ns;
use gaze_common::health::Heartbeat;
use gaze_common::msg::*;
use gaze_common::service_loop;
use gaze_common::topics::{HEALTH, Message};
use gaze_recorder::queue::{DropQueue, drop_queue};
use gaze_recorder::recorder::FrameThrottle;
use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::mpsc::{Receiver, TryRecvError, sync_channel};
use std::time::Duration;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;

/// Heartbeat names are `bridge-<name>`.
pub const PROCESS_PREFIX: &str = "bridge";
/// The peers counter in the heartbeat.
pub const PEERS: &str = "peers";

/// What one bridge process is asked to do.
#[derive(Debug, Clone)]
pub struct Options {
    /// The bridge's name in its file (`[bridge.NAME]`).
    pub name: String,
    pub cfg: BridgeConfig,
    /// Imported observations are published as this tracker's (the bridge stands in for the set's tracker).
    pub tracker_id: Option<u32>,
    /// Per-route figures written here at exit (JSON).
    pub stats: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Config(#[from] session::SessionConfigError),
    #[error("zenoh: {what}: {detail}")]
    Zenoh { what: String, detail: String },
    #[error("stats file {path}: {source}")]
    Stats {
        path: PathBuf,
        source: std::io::Error,
    },
}

fn zenoh_err(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> BridgeError {
    let what = what.into();
    move |e| BridgeError::Zenoh {
        what,
        detail: e.to_string(),
    }
}

/// One route's figures, shared with its thread.
#[derive(Debug, Default)]
struct Counts {
    sent: AtomicU64,
    dropped: AtomicU64,
    bytes: AtomicU64,
}

impl Counts {
    fn sent(&self, bytes: usize) {
        self.sent.fetch_add(1, Relaxed);
        self.bytes.fetch_add(bytes as u64, Relaxed);
    }

    fn drop_one(&self) {
        self.dropped.fetch_add(1, Relaxed);
    }
}

/// At most `rate_hz` samples per second by their time, or all of them.
struct Rate(Option<FrameThrottle>);

impl Rate {
    fn new(rate_hz: Option<f64>) -> Self {
        Self(rate_hz.map(FrameThrottle::new))
    }

    fn take(&mut self, t_ns: u64) -> bool {
        self.0.as_mut().is_none_or(|t| t.take(t_ns))
    }
}

/// What the poll loop hands an export's sender thread.
enum Outgoing {
    Message(Vec<u8>),
    Frame(FrameHeader, Vec<u8>),
}

/// The poll loop's end of an export.
struct Export {
    queue: DropQueue<Outgoing>,
    rate: Rate,
    counts: Arc<Counts>,
}

impl Export {
    fn offer(&mut self, t_ns: u64, make: impl FnOnce() -> Outgoing) {
        if self.rate.take(t_ns) && !self.queue.push(make()) {
            self.counts.drop_one();
        }
    }
}

/// A polled subscriber of an exported topic.
trait Source {
    fn poll(&mut self, out: &mut Export) -> Result<(), BusError>;
}

struct MessageSource<T: Wire>(PolledSub<T>);

impl<T: Wire> Source for MessageSource<T> {
    fn poll(&mut self, out: &mut Export) -> Result<(), BusError> {
        self.0
            .drain(|m| out.offer(m.t_ns(), || Outgoing::Message(wire::encode(&m).to_vec())))
            .map(drop)
    }
}

struct FrameSource(PolledFrameSub);

impl Source for FrameSource {
    fn poll(&mut self, out: &mut Export) -> Result<(), BusError> {
        self.0
            .drain(|h, px| out.offer(h.t_ns, || Outgoing::Frame(*h, px.to_vec())))
            .map(drop)
    }
}

/// Empties an export's queue into zenoh until the poll loop is gone.
fn send_loop(
    publisher: zenoh::pubsub::Publisher<'static>,
    rx: Receiver<Outgoing>,
    counts: Arc<Counts>,
    jpeg: Option<JpegConfig>,
) {
    for item in rx {
        // No subscriber anywhere (no peer, or a peer that does not import this key): nothing to hand on.
        let matching = publisher
            .matching_status()
            .wait()
            .is_ok_and(|m| m.matching());
        if !matching {
            counts.drop_one();
            continue;
        }
        let (payload, header) = match item {
            Outgoing::Message(bytes) => (bytes, None),
            Outgoing::Frame(h, px) => match jpeg {
                None => (px, Some(h)),
                Some(cfg) => match jpeg::preview(&h, &px, cfg) {
                    Some((ph, bytes)) => (bytes, Some(ph)),
                    None => {
                        counts.drop_one();
                        continue;
                    }
                },
            },
        };
        let t = now_ns();
        let attachment = match header {
            Some(h) => wire::frame_attachment(t, &h),
            None => wire::stamp(t).to_vec(),
        };
        let n = payload.len();
        match publisher.put(payload).attachment(attachment).wait() {
            Ok(()) => counts.sent(n),
            Err(e) => {
                counts.drop_one();
                tracing::warn!(key = %publisher.key_expr(), "put: {e}");
            }
        }
    }
}

/// A sample as zenoh delivered it.
struct Incoming {
    encoding: String,
    payload: Vec<u8>,
    attachment: Option<Vec<u8>>,
}

impl Incoming {
    fn of(s: &zenoh::sample::Sample) -> Self {
        Self {
            encoding: s.encoding().to_string(),
            payload: s.payload().to_bytes().into_owned(),
            attachment: s.attachment().map(|a| a.to_bytes().into_owned()),
        }
    }
}

#[derive(Debug, thiserror::Error)]
enum ImportError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Wire(#[from] WireError),
}

/// The bus end of an import.
trait Sink {
    /// Publishes `inc` on the bus; false if it was a frame already published (a second exporter of it).
    fn publish(&mut self, bus: &Bus, inc: &Incoming) -> Result<bool, ImportError>;
    fn update_connections(&self) -> Result<(), BusError>;
}

struct MessageSink<T: Wire> {
    publisher: Pub<T>,
    tracker_id: Option<u32>,
}

impl<T: Wire> Sink for MessageSink<T> {
    fn publish(&mut self, _: &Bus, inc: &Incoming) -> Result<bool, ImportError> {
        let mut m: T = wire::decode(&inc.encoding, &inc.payload)?;
        if let Some(id) = self.tracker_id {
            m.claim(id);
        }
        self.publisher.send(m)?;
        Ok(true)
    }

    fn update_connections(&self) -> Result<(), BusError> {
        self.publisher.update_connections()
    }
}

struct FrameSink {
    eye: Eye,
    /// Made at the first frame, sized to it.
    publisher: Option<FramePub>,
    /// The exposure time of the newest frame published.
    last_ns: Option<u64>,
}

/// A frame this much older than the newest is a camera's new stream (a replay started again), not a copy.
const FRAME_RESTART_NS: u64 = 1_000_000_000;

impl Sink for FrameSink {
    fn publish(&mut self, bus: &Bus, inc: &Incoming) -> Result<bool, ImportError> {
        let h = wire::decode_raw_frame(&inc.encoding, inc.attachment.as_deref(), &inc.payload)?;
        // During a swap of the bridge that exports them, two exporters send each frame for a moment, the
        // one behind the other by a frame or more: only frames newer than the newest go on.
        if self
            .last_ns
            .is_some_and(|last| h.t_ns <= last && last - h.t_ns < FRAME_RESTART_NS)
        {
            return Ok(false);
        }
        self.last_ns = Some(h.t_ns);
        let publisher = match &mut self.publisher {
            Some(p) => p,
            None => self
                .publisher
                .insert(bus.frame_publisher(self.eye, inc.payload.len())?),
        };
        publisher.send_slice(h, &inc.payload)?;
        Ok(true)
    }

    fn update_connections(&self) -> Result<(), BusError> {
        Ok(())
    }
}

/// The poll loop's end of an import.
struct Import {
    rx: Receiver<Incoming>,
    sink: Box<dyn Sink>,
    counts: Arc<Counts>,
    rejected: u64,
    /// Handed to zenoh → published on the bus, µs.
    latency_us: Histogram<u64>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl Import {
    fn drain(&mut self, bus: &Bus, key: &str) -> Result<(), BusError> {
        loop {
            let inc = match self.rx.try_recv() {
                Ok(inc) => inc,
                Err(TryRecvError::Empty | TryRecvError::Disconnected) => return Ok(()),
            };
            match self.sink.publish(bus, &inc) {
                Ok(true) => {
                    self.counts.sent(inc.payload.len());
                    if let Ok(sent) = wire::sent_ns(inc.attachment.as_deref()) {
                        self.latency_us
                            .saturating_record(now_ns().saturating_sub(sent) / 1000);
                    }
                }
                Ok(false) => {}
                Err(ImportError::Bus(e)) => return Err(e),
                Err(ImportError::Wire(e)) => {
                    self.counts.drop_one();
                    self.rejected += 1;
                    if self.rejected.is_power_of_two() {
                        tracing::warn!(key, rejected = self.rejected, "sample refused: {e}");
                    }
                }
            }
        }
    }
}

/// Latencies are clamped here (a stalled link, not a latency).
const MAX_LATENCY_US: u64 = 60_000_000;

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, MAX_LATENCY_US, 3).expect("valid bounds")
}

fn encoding_of(route: &Route, type_name: &str) -> Encoding {
    match route.jpeg {
        Some(_) => Encoding::IMAGE_JPEG,
        None => Encoding::from(wire::encoding(type_name)),
    }
}

/// The bus end of every route, by topic: one arm per message of the catalogue and one for the cameras.
macro_rules! ports {
    ($($variant:ident: $ty:ident = $topic:ident, $schema:literal;)*) => {
        fn source(bus: &Bus, route: &Route) -> Result<(Box<dyn Source>, &'static str), BusError> {
            if let Some(eye) = route.camera {
                return Ok((Box::new(FrameSource(bus.polled_frame_subscriber(eye)?)), wire::frame_schema()));
            }
            $(if route.topic == <$ty as Message>::TOPIC.name {
                let sub = bus.polled_subscriber(&<$ty as Message>::TOPIC)?;
                return Ok((Box::new(MessageSource(sub)), <$ty as Wire>::type_name()));
            })*
            unreachable!("routes name topics of the catalogue (validated on load)")
        }

        fn sink(bus: &Bus, route: &Route, tracker_id: Option<u32>) -> Result<Box<dyn Sink>, BusError> {
            if let Some(eye) = route.camera {
                return Ok(Box::new(FrameSink { eye, publisher: None, last_ns: None }));
            }
            $(if route.topic == <$ty as Message>::TOPIC.name {
                let publisher = bus.publisher(&<$ty as Message>::TOPIC)?;
                return Ok(Box::new(MessageSink::<$ty> { publisher, tracker_id }));
            })*
            unreachable!("routes name topics of the catalogue (validated on load)")
        }
    };
}
gaze_common::for_each_message!(ports);

/// One route as the loop holds it.
enum Running {
    Export(Box<dyn Source>, Export),
    Import(Import),
}

struct RouteState {
    route: Route,
    key: String,
    counters: [String; 3],
    running: Running,
}

impl RouteState {
    fn counts(&self) -> &Counts {
        match &self.running {
            Running::Export(_, e) => &e.counts,
            Running::Import(i) => &i.counts,
        }
    }
}

fn open_routes(
    bus: &Bus,
    session: &zenoh::Session,
    opts: &Options,
) -> Result<Vec<RouteState>, BridgeError> {
    let local = bus.instance().name().to_string();
    let peer = opts
        .cfg
        .peer_instance
        .clone()
        .unwrap_or_else(|| local.clone());
    let mut out = Vec::new();
    for route in opts.cfg.routes() {
        let counts = Arc::new(Counts::default());
        let (key, running) = match route.direction {
            Direction::Export => {
                let key = route.key(&local);
                let (src, schema) = source(bus, &route)?;
                let publisher = session
                    .declare_publisher(key.clone())
                    .encoding(encoding_of(&route, schema))
                    // Droppable: a send that blocked on a stalled link for zenoh's `wait_before_close`
                    // closed the session under it, and the viewer of a cut link longer than that was
                    // then not heard from again (1 run in 3 of top_remote.rs with a 10 s cut; 0 in 5 so).
                    .congestion_control(CongestionControl::Drop)
                    .express(true)
                    .wait()
                    .map_err(zenoh_err(format!("declare publisher {key}")))?;
                let (queue, rx) = drop_queue(opts.cfg.queue);
                let (c, jpeg) = (counts.clone(), route.jpeg);
                std::thread::Builder::new()
                    .name(format!("send {}", route.topic))
                    .spawn(move || send_loop(publisher, rx, c, jpeg))
                    .expect("spawn a sender thread");
                let export = Export {
                    queue,
                    rate: Rate::new(route.rate_hz),
                    counts,
                };
                (key, Running::Export(src, export))
            }
            Direction::Import => {
                let key = route.key(&peer);
                let (tx, rx) = sync_channel(opts.cfg.queue);
                let c = counts.clone();
                let subscriber = session
                    .declare_subscriber(key.clone())
                    .callback(move |s| {
                        if tx.try_send(Incoming::of(&s)).is_err() {
                            c.drop_one();
                        }
                    })
                    .wait()
                    .map_err(zenoh_err(format!("declare subscriber {key}")))?;
                let import = Import {
                    rx,
                    sink: sink(bus, &route, opts.tracker_id)?,
                    counts,
                    rejected: 0,
                    latency_us: histogram(),
                    _subscriber: subscriber,
                };
                (key, Running::Import(import))
            }
        };
        tracing::info!(direction = ?route.direction, key, "route");
        out.push(RouteState {
            counters: route.counter_names(),
            route,
            key,
            running,
        });
    }
    Ok(out)
}

fn heartbeat_counters(routes: &[RouteState], peers: usize) -> Vec<(String, u64)> {
    let mut out = vec![(PEERS.to_string(), peers as u64)];
    for r in routes {
        let c = r.counts();
        let values = [&c.sent, &c.dropped, &c.bytes].map(|a| a.load(Relaxed));
        out.extend(r.counters.iter().cloned().zip(values));
    }
    out
}

fn stats_json(name: &str, routes: &[RouteState]) -> serde_json::Value {
    let routes: Vec<_> = routes
        .iter()
        .map(|r| {
            let c = r.counts();
            let latency = match &r.running {
                Running::Import(i) if !i.latency_us.is_empty() => serde_json::json!({
                    "count": i.latency_us.len(),
                    "p50": i.latency_us.value_at_quantile(0.5),
                    "p99": i.latency_us.value_at_quantile(0.99),
                    "max": i.latency_us.max(),
                }),
                _ => serde_json::Value::Null,
            };
            serde_json::json!({
                "direction": match r.route.direction { Direction::Export => "export", Direction::Import => "import" },
                "topic": r.route.topic,
                "key": r.key,
                "sent": c.sent.load(Relaxed),
                "dropped": c.dropped.load(Relaxed),
                "bytes": c.bytes.load(Relaxed),
                "latency_us": latency,
            })
        })
        .collect();
    serde_json::json!({ "bridge": name, "routes": routes })
}

/// Runs the bridge on `instance` until SIGTERM/SIGINT.
pub fn run(instance: &Instance, opts: &Options) -> Result<(), BridgeError> {
    let process = format!("{PROCESS_PREFIX}-{}", opts.name);
    let zcfg = session::zenoh_config(&opts.cfg)?;
    let session = zenoh::open(zcfg)
        .wait()
        .map_err(zenoh_err("open the session"))?;
    for e in &opts.cfg.listen {
        let loopback = socket_addr(e).is_some_and(|a| a.ip().is_loopback());
        if !loopback {
            tracing::warn!(
                endpoint = e,
                "listening on a non-loopback address: anyone who reaches it can subscribe and publish (docs/security.md)"
            );
        }
    }
    let bus = Bus::open(instance, &process)?;
    let mut routes = open_routes(&bus, &session, opts)?;
    let health = bus.publisher(&HEALTH)?;
    let mut beat = Heartbeat::new(&process);
    tracing::info!(
        instance = instance.name(),
        listen = ?opts.cfg.listen,
        connect = ?opts.cfg.connect,
        "bridge {} running",
        opts.name
    );
    let peers = || session.info().peers_zid().wait().count();
    let send_beat = |beat: &mut Heartbeat, routes: &[RouteState], state: Option<ProcState>| {
        let n = peers();
        let state = state.unwrap_or(if n == 0 {
            ProcState::Degraded
        } else {
            ProcState::Running
        });
        let counters = heartbeat_counters(routes, n);
        let refs: Vec<(&str, u64)> = counters.iter().map(|(k, v)| (k.as_str(), *v)).collect();
        health.send(beat.beat(state, 0, &refs))
    };

    let ws = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(|e| BusError::Iceoryx {
            what: "create waitset",
            service: process.clone(),
            detail: format!("{e:?}"),
        })?;
    let poll = Duration::from_millis(opts.cfg.poll_ms);
    let result = service_loop::run(&ws, poll, &[&health], |wake| -> Result<(), BusError> {
        for r in &mut routes {
            match &mut r.running {
                Running::Export(src, export) => src.poll(export)?,
                Running::Import(import) => import.drain(&bus, &r.key)?,
            }
        }
        if wake.tick().is_some_and(|t| t.heartbeat) {
            send_beat(&mut beat, &routes, None)?;
            for r in &routes {
                if let Running::Import(i) = &r.running {
                    i.sink.update_connections()?;
                }
            }
        }
        Ok(())
    });
    let _ = send_beat(&mut beat, &routes, Some(ProcState::Stopped));
    if let Some(path) = &opts.stats {
        let text = serde_json::to_string_pretty(&stats_json(&opts.name, &routes)).expect("JSON");
        std::fs::write(path, text).map_err(|source| BridgeError::Stats {
            path: path.clone(),
            source,
        })?;
    }
    // The ports go before the node; the sender threads end with their queues.
    drop(routes);
    result.map(drop).map_err(BridgeError::from)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zenoh_carries_the_encoding_as_the_importer_checks_it() {
        let route = Route::export("target", None, None).unwrap();
        let e = encoding_of(&route, <TargetObs as Wire>::type_name());
        assert_eq!(e.to_string(), wire::encoding("gaze.TargetObs.v1"));
        assert_eq!(
            e,
            Encoding::APPLICATION_OCTET_STREAM.with_schema("gaze.TargetObs.v1")
        );
        let jpeg = Route::export(
            "camera/left",
            None,
            Some(JpegConfig {
                scale: 2,
                quality: 70,
            }),
        )
        .unwrap();
        assert_eq!(
            encoding_of(&jpeg, wire::frame_schema()),
            Encoding::IMAGE_JPEG
        );
    }

    #[test]
    fn a_rate_takes_every_sample_unless_one_is_set() {
        let mut all = Rate::new(None);
        assert!((0..5).all(|i| all.take(i)));
        // 10 Hz by the samples' own time: the first sample of each 100 ms, whatever the arrival.
        let mut ten = Rate::new(Some(10.0));
        let taken: Vec<u64> = (0..10u64)
            .map(|i| i * 40_000_000)
            .filter(|&t| ten.take(t))
            .collect();
        assert_eq!(taken, [0, 120_000_000, 200_000_000, 320_000_000]);
    }

    #[test]
    fn an_export_drops_and_counts_when_its_queue_is_full_and_never_waits() {
        let (queue, rx) = drop_queue(2);
        let mut e = Export {
            queue,
            rate: Rate::new(None),
            counts: Arc::new(Counts::default()),
        };
        for t in 0..5 {
            e.offer(t, || Outgoing::Message(vec![t as u8]));
        }
        assert_eq!(e.counts.dropped.load(Relaxed), 3);
        let got: Vec<u8> = rx
            .try_iter()
            .map(|o| match o {
                Outgoing::Message(b) => b[0],
                Outgoing::Frame(..) => unreachable!(),
            })
            .collect();
        assert_eq!(got, [0, 1], "the oldest are kept, the newest dropped");
    }
}
