//! The bus: one process's iceoryx2 node in an instance, and the typed ports it opens. Every service is
//! opened with the names and QoS of `crate::topics` (the catalogue).
//!
//! Instances are isolated twice: service names live under `<instance>/`, and the iceoryx2 file prefix is
//! `gz.<uid>.<instance>.`, so that the resources of one instance can be found (and proven gone) by name,
//! and two users' instances of the same name never share a file in /dev/shm. iceoryx2's root is in the
//! user's runtime directory (`crate::runtime_dir`), private to the user.

use crate::msg::*;
use crate::private_files::PrivateFileError;
use crate::runtime_dir;
use crate::topics::{CAMERA, CONTROL, CONTROL_QOS, EVENTS, MAX_NODES, Topic};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use std::fmt::Debug;
use std::os::unix::ffi::OsStrExt;
use std::time::{Duration, Instant};

/// The iceoryx2 service variant every gaze process uses.
pub type Ipc = ipc::Service;

/// Errors from the bus, with the service they concern.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("instance name {0:?} is invalid: use 1-24 of [A-Za-z0-9_-]")]
    BadInstance(String),
    #[error("runtime directory: {0}")]
    RuntimeDir(#[from] PrivateFileError),
    #[error("iceoryx2: {what} for service {service:?}: {detail}")]
    Iceoryx {
        what: &'static str,
        service: String,
        detail: String,
    },
}

fn iox<'a, E: Debug>(what: &'static str, service: &'a str) -> impl FnOnce(E) -> BusError + 'a {
    move |e| BusError::Iceoryx {
        what,
        service: service.to_string(),
        detail: format!("{e:?}"),
    }
}

/// A service's full name, its iceoryx2 name and its port factory.
type Opened<F> = (String, ServiceName, F);
type PubSubFactory<T, H> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, H>;

/// An instance of the system: isolates services and shared-memory files from another instance's.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Instance(String);

impl Instance {
    pub const DEFAULT: &'static str = "gaze";
    pub const ENV: &'static str = "GAZE_INSTANCE";

    pub fn new(name: &str) -> Result<Self, BusError> {
        let ok = !name.is_empty()
            && name.len() <= 24
            && name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if ok {
            Ok(Self(name.to_string()))
        } else {
            Err(BusError::BadInstance(name.to_string()))
        }
    }

    /// From `GAZE_INSTANCE`, else `gaze`.
    pub fn from_env() -> Result<Self, BusError> {
        match std::env::var(Self::ENV) {
            Ok(v) if !v.is_empty() => Self::new(&v),
            _ => Self::new(Self::DEFAULT),
        }
    }

    pub fn name(&self) -> &str {
        &self.0
    }

    /// The full service name of a topic in this instance.
    pub fn service(&self, topic: &str) -> String {
        format!("{}/{}", self.0, topic)
    }

    /// The iceoryx2 file prefix of this instance (files in /dev/shm and the iceoryx2 root carry it): the
    /// user's id and the instance's name, each ended by a `.`, which no instance name contains, so that no
    /// instance's prefix begins another's.
    pub fn file_prefix(&self) -> String {
        format!("{}{}.", user_prefix(), self.0)
    }

    /// The iceoryx2 configuration for this instance: its prefix, the root in the runtime directory.
    pub fn iceoryx_config(&self) -> Result<Config, BusError> {
        let mut cfg = Config::default();
        let prefix = self.file_prefix();
        cfg.global.prefix =
            FileName::new(prefix.as_bytes()).map_err(iox("file prefix", &prefix))?;
        let root = format!("{}/", runtime_dir::iceoryx2_root().display());
        let root_path = Path::new(root.as_bytes()).map_err(iox("root path", &root))?;
        cfg.global.set_root_path(&root_path);
        Ok(cfg)
    }

    /// How many of the instance's nodes are alive (a process holds them). Reads the iceoryx2 root only:
    /// creates nothing, not even the root.
    pub fn live_nodes(&self) -> Result<usize, BusError> {
        let cfg = self.iceoryx_config()?;
        if !has_node_dir(&cfg) {
            return Ok(0);
        }
        let mut alive = 0;
        Node::<Ipc>::list(&cfg, |state| {
            if matches!(state, NodeState::Alive(_)) {
                alive += 1;
            }
            CallbackProgression::Continue
        })
        .map_err(iox("list nodes", self.name()))?;
        Ok(alive)
    }
}

/// Makes `cfg` iceoryx2's global configuration in this process; the first call wins. iceoryx2 uses its global
/// configuration where it cleans up after a dead node whose details it cannot read (another process is
/// removing them): left at its default, that cleanup looks in another root, and the warning that no config
/// file was found goes to stderr, which for gaze-top is the terminal. iceoryx2 takes a global configuration
/// from a file only, so `cfg` goes through one in the runtime directory, removed once read.
fn make_global(cfg: &Config) -> Result<(), BusError> {
    static DONE: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    let done = DONE.get_or_init(|| {
        let text = toml::to_string(cfg).map_err(|e| format!("serialize: {e}"))?;
        let file = runtime_dir::base().join(format!("iceoryx2-config.{}.toml", std::process::id()));
        std::fs::write(&file, text).map_err(|e| format!("write {}: {e}", file.display()))?;
        let path = FilePath::new(file.as_os_str().as_bytes());
        let loaded = path
            .map_err(|e| format!("{e:?}"))
            .and_then(|p| Config::setup_global_config_from_file(&p).map_err(|e| format!("{e:?}")));
        let _ = std::fs::remove_file(&file);
        loaded.map(|_| ())
    });
    done.clone().map_err(|detail| BusError::Iceoryx {
        what: "global config",
        service: String::new(),
        detail,
    })
}

/// Whether the root of `cfg` has its node directory (iceoryx2 logs an error listing nodes without one).
pub(crate) fn has_node_dir(cfg: &Config) -> bool {
    let dir = std::ffi::OsStr::from_bytes(cfg.global.node_dir().as_bytes()).to_owned();
    std::path::Path::new(&dir).is_dir()
}

/// The start of every iceoryx2 file name of this user's instances (`Instance::file_prefix`).
pub fn user_prefix() -> String {
    format!("gz.{}.", runtime_dir::euid())
}

/// Removes the segment iceoryx2 keeps its node counter in, just after a node was created.
///
/// iceoryx2 opens that segment (`<prefix>…_node.<version>.global_mgmt` in /dev/shm, 16 bytes, mode 0666,
/// its `global_management_segment.rs`) only to create a node, and never removes it: every instance ever
/// touched would leave one. The counter only tells apart node ids of one process made in the same
/// nanosecond (an id is creation time, pid and counter), so a fresh segment at 0 for the next node is as
/// good, and a process that has it open keeps its own mapping after the unlink.
fn remove_node_counter(cfg: &Config) {
    // SAFETY: see above: no process relies on the segment outliving its own node creation.
    if let Err(e) = unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Ipc>(cfg) } {
        tracing::warn!("removing the iceoryx2 node counter segment: {e:?}");
    }
}

/// One process's connection to the bus: an iceoryx2 node in the instance.
pub struct Bus {
    node: Node<Ipc>,
    instance: Instance,
}

/// How long to retry opening a service that another process is creating at the same moment.
const OPEN_RETRY: Duration = Duration::from_secs(5);

fn retry<R, E: Debug>(mut f: impl FnMut() -> Result<R, E>) -> Result<R, E> {
    let start = Instant::now();
    loop {
        match f() {
            Ok(r) => return Ok(r),
            Err(e) if start.elapsed() > OPEN_RETRY => return Err(e),
            Err(_) => std::thread::sleep(Duration::from_millis(5)),
        }
    }
}

impl Bus {
    /// A node named `<instance>.<process>` with iceoryx2's own SIGINT/SIGTERM handling: a WaitSet returns
    /// `TerminationRequest` on either, which is how every service stops cleanly.
    pub fn open(instance: &Instance, process: &str) -> Result<Self, BusError> {
        Self::open_with(
            instance,
            process,
            SignalHandlingMode::HandleTerminationRequests,
        )
    }

    /// As `open`, for processes that handle signals themselves (the supervisor).
    pub fn open_with(
        instance: &Instance,
        process: &str,
        signals: SignalHandlingMode,
    ) -> Result<Self, BusError> {
        let cfg = instance.iceoryx_config()?;
        runtime_dir::ensure()?;
        make_global(&cfg)?;
        let node_name = format!("{}.{}", instance.name(), process);
        let name = NodeName::new(&node_name).map_err(iox("node name", &node_name))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&cfg)
            .signal_handling_mode(signals)
            .create::<Ipc>()
            .map_err(iox("create node", &node_name))?;
        remove_node_counter(&cfg);
        Ok(Self {
            node,
            instance: instance.clone(),
        })
    }

    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }

    pub fn instance(&self) -> &Instance {
        &self.instance
    }

    fn service_name(&self, topic: &str) -> Result<(String, ServiceName), BusError> {
        let full = self.instance.service(topic);
        let name = ServiceName::new(&full).map_err(iox("service name", &full))?;
        Ok((full, name))
    }

    fn event_service(
        &self,
        full: &str,
        name: &ServiceName,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>, BusError> {
        retry(|| {
            self.node
                .service_builder(name)
                .event()
                .max_notifiers(EVENTS.max_notifiers)
                .max_listeners(EVENTS.max_listeners)
                .open_or_create()
        })
        .map_err(iox("open event service", full))
    }

    fn pubsub_service<T: Debug + ZeroCopySend + 'static>(
        &self,
        topic: &Topic<T>,
    ) -> Result<Opened<PubSubFactory<T, ()>>, BusError> {
        let (full, name) = self.service_name(topic.name)?;
        let q = topic.qos;
        let svc = retry(|| {
            self.node
                .service_builder(&name)
                .publish_subscribe::<T>()
                .history_size(q.history)
                .subscriber_max_buffer_size(q.subscriber_buffer)
                .max_publishers(q.max_publishers)
                .max_subscribers(q.max_subscribers)
                .max_nodes(MAX_NODES)
                .enable_safe_overflow(true)
                .open_or_create()
        })
        .map_err(iox("open publish-subscribe service", &full))?;
        Ok((full, name, svc))
    }

    /// A publisher that never blocks: if a subscriber is full its oldest sample is overwritten.
    pub fn publisher<T: Debug + ZeroCopySend + Copy + 'static>(
        &self,
        topic: &Topic<T>,
    ) -> Result<Pub<T>, BusError> {
        let (full, name, svc) = self.pubsub_service(topic)?;
        self.publisher_on(full, &name, &svc)
    }

    /// The only publisher of a topic whose QoS allows one: fails if another process publishes it already,
    /// or created the service to allow more (opening accepts a service with more room than asked for).
    pub fn sole_publisher<T: Debug + ZeroCopySend + Copy + 'static>(
        &self,
        topic: &Topic<T>,
    ) -> Result<Pub<T>, BusError> {
        let (full, name, svc) = self.pubsub_service(topic)?;
        let allowed = svc.static_config().max_publishers();
        let sole = |detail: String| BusError::Iceoryx {
            what: "take the only publisher",
            service: full.clone(),
            detail,
        };
        if topic.qos.max_publishers != 1 || allowed != 1 {
            return Err(sole(format!(
                "the service allows {allowed} publishers, the catalogue {}: another process created \
                 it otherwise",
                topic.qos.max_publishers
            )));
        }
        self.publisher_on(full.clone(), &name, &svc)
            .map_err(|e| sole(format!("another process publishes it already ({e})")))
    }

    fn publisher_on<T: Debug + ZeroCopySend + Copy + 'static>(
        &self,
        full: String,
        name: &ServiceName,
        svc: &PubSubFactory<T, ()>,
    ) -> Result<Pub<T>, BusError> {
        let publisher = svc
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(iox("create publisher", &full))?;
        let notifier = self
            .event_service(&full, name)?
            .notifier_builder()
            .create()
            .map_err(iox("create notifier", &full))?;
        Ok(Pub {
            publisher,
            notifier,
            service: full,
        })
    }

    pub fn subscriber<T: Debug + ZeroCopySend + Copy + 'static>(
        &self,
        topic: &Topic<T>,
    ) -> Result<Sub<T>, BusError> {
        let (full, name, svc) = self.pubsub_service(topic)?;
        let listener = self
            .event_service(&full, &name)?
            .listener_builder()
            .create()
            .map_err(iox("create listener", &full))?;
        Ok(Sub {
            polled: Self::polled(topic, full, svc)?,
            listener,
        })
    }

    /// A subscriber that no publisher notifies: drain it on your own schedule, at least once per
    /// `subscriber_buffer` samples of the topic, or the oldest are overwritten.
    pub fn polled_subscriber<T: Debug + ZeroCopySend + Copy + 'static>(
        &self,
        topic: &Topic<T>,
    ) -> Result<PolledSub<T>, BusError> {
        let (full, _, svc) = self.pubsub_service(topic)?;
        Self::polled(topic, full, svc)
    }

    fn polled<T: Debug + ZeroCopySend + Copy + 'static>(
        topic: &Topic<T>,
        service: String,
        svc: PubSubFactory<T, ()>,
    ) -> Result<PolledSub<T>, BusError> {
        let subscriber = svc
            .subscriber_builder()
            .buffer_size(topic.qos.subscriber_buffer)
            .create()
            .map_err(iox("create subscriber", &service))?;
        Ok(PolledSub {
            subscriber,
            factory: svc,
            service,
        })
    }

    fn frame_service(
        &self,
        eye: Eye,
    ) -> Result<Opened<PubSubFactory<[u8], FrameHeader>>, BusError> {
        let topic = CAMERA[eye.index()];
        let (full, name) = self.service_name(topic.name)?;
        let q = topic.qos;
        let svc = retry(|| {
            self.node
                .service_builder(&name)
                .publish_subscribe::<[u8]>()
                .user_header::<FrameHeader>()
                .history_size(q.history)
                .subscriber_max_buffer_size(q.subscriber_buffer)
                .max_publishers(q.max_publishers)
                .max_subscribers(q.max_subscribers)
                .max_nodes(MAX_NODES)
                .enable_safe_overflow(true)
                .open_or_create()
        })
        .map_err(iox("open frame service", &full))?;
        Ok((full, name, svc))
    }

    /// A frame publisher whose shared-memory segment holds frames of up to `max_frame_bytes`
    /// (size it to the real frame: a segment that has to grow can lose a frame, see iceoryx2's FAQ).
    pub fn frame_publisher(&self, eye: Eye, max_frame_bytes: usize) -> Result<FramePub, BusError> {
        let (full, name, svc) = self.frame_service(eye)?;
        let publisher = svc
            .publisher_builder()
            .initial_max_slice_len(max_frame_bytes)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .max_loaned_samples(CAMERA[eye.index()].max_loaned)
            .create()
            .map_err(iox("create frame publisher", &full))?;
        let notifier = self
            .event_service(&full, &name)?
            .notifier_builder()
            .create()
            .map_err(iox("create notifier", &full))?;
        Ok(FramePub {
            publisher,
            notifier,
            service: full,
        })
    }

    pub fn frame_subscriber(&self, eye: Eye) -> Result<FrameSub, BusError> {
        let (full, name, svc) = self.frame_service(eye)?;
        let listener = self
            .event_service(&full, &name)?
            .listener_builder()
            .create()
            .map_err(iox("create listener", &full))?;
        Ok(FrameSub {
            polled: Self::polled_frames(eye, full, svc)?,
            listener,
        })
    }

    /// A frame subscriber that no publisher notifies: see `polled_subscriber`.
    pub fn polled_frame_subscriber(&self, eye: Eye) -> Result<PolledFrameSub, BusError> {
        let (full, _, svc) = self.frame_service(eye)?;
        Self::polled_frames(eye, full, svc)
    }

    fn polled_frames(
        eye: Eye,
        service: String,
        svc: PubSubFactory<[u8], FrameHeader>,
    ) -> Result<PolledFrameSub, BusError> {
        let subscriber = svc
            .subscriber_builder()
            .buffer_size(CAMERA[eye.index()].qos.subscriber_buffer)
            .create()
            .map_err(iox("create frame subscriber", &service))?;
        Ok(PolledFrameSub {
            subscriber,
            service,
        })
    }

    fn control_service(
        &self,
    ) -> Result<
        iceoryx2::service::port_factory::request_response::PortFactory<
            Ipc,
            ControlRequest,
            (),
            ControlResponse,
            (),
        >,
        BusError,
    > {
        let (full, name) = self.service_name(CONTROL)?;
        retry(|| {
            self.node
                .service_builder(&name)
                .request_response::<ControlRequest, ControlResponse>()
                .max_clients(CONTROL_QOS.max_clients)
                .max_servers(CONTROL_QOS.max_servers)
                .max_active_requests_per_client(CONTROL_QOS.max_active_requests_per_client)
                .max_response_buffer_size(CONTROL_QOS.max_response_buffer)
                .open_or_create()
        })
        .map_err(iox("open control service", &full))
    }

    pub fn control_server(
        &self,
    ) -> Result<
        iceoryx2::port::server::Server<Ipc, ControlRequest, (), ControlResponse, ()>,
        BusError,
    > {
        let full = self.instance.service(CONTROL);
        self.control_service()?
            .server_builder()
            .create()
            .map_err(iox("create control server", &full))
    }

    pub fn control_client(
        &self,
    ) -> Result<
        iceoryx2::port::client::Client<Ipc, ControlRequest, (), ControlResponse, ()>,
        BusError,
    > {
        let full = self.instance.service(CONTROL);
        self.control_service()?
            .client_builder()
            .create()
            .map_err(iox("create control client", &full))
    }
}

/// A typed publisher with its notifier.
pub struct Pub<T: Debug + ZeroCopySend + 'static> {
    publisher: Publisher<Ipc, T, ()>,
    notifier: Notifier<Ipc>,
    service: String,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Pub<T> {
    /// Sends a copy (the messages are small, fixed-size) and wakes the listeners. Returns the number of
    /// subscribers reached.
    pub fn send(&self, value: T) -> Result<usize, BusError> {
        let n = self
            .publisher
            .send_copy(value)
            .map_err(iox("send", &self.service))?;
        self.notifier
            .notify()
            .map_err(iox("notify", &self.service))?;
        Ok(n)
    }

    /// Connects to subscribers that appeared since the last send (iceoryx2 #1641 workaround).
    pub fn update_connections(&self) -> Result<(), BusError> {
        self.publisher
            .update_connections()
            .map_err(iox("update connections", &self.service))
    }

    pub fn service(&self) -> &str {
        &self.service
    }
}

/// The system-wide unique id of an iceoryx2 publisher port (`UniquePublisherId::value`).
pub type PublisherId = u128;

/// A sample with the publisher it came from. Both come from the sample's header, which iceoryx2 writes in
/// the sending port: a payload cannot claim to be another publisher's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Received<T> {
    pub publisher: PublisherId,
    /// The pid of the process whose node sent it (for logs; `None` if iceoryx2 cannot tell).
    pub pid: Option<u32>,
    pub value: T,
}

/// A typed subscriber without a listener, for observers that poll on their own schedule (the recorder,
/// tools): a publisher notifies each listener with a syscall on its own hot path, so observers must not
/// add listeners to the control path's topics.
pub struct PolledSub<T: Debug + ZeroCopySend + 'static> {
    subscriber: Subscriber<Ipc, T, ()>,
    /// The service, to ask who publishes on it.
    factory: PubSubFactory<T, ()>,
    service: String,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> PolledSub<T> {
    /// The next sample, copied out.
    pub fn receive(&self) -> Result<Option<T>, BusError> {
        Ok(self.receive_from()?.map(|r| r.value))
    }

    /// The next sample, copied out, with its publisher.
    pub fn receive_from(&self) -> Result<Option<Received<T>>, BusError> {
        Ok(self
            .subscriber
            .receive()
            .map_err(iox("receive", &self.service))?
            .map(|s| Received {
                publisher: s.header().publisher_id().value(),
                pid: s
                    .header()
                    .node_id()
                    .pid::<Ipc>()
                    .ok()
                    .and_then(|p| u32::try_from(p.value()).ok()),
                value: *s.payload(),
            }))
    }

    /// Whether `publisher` is still a publisher of this service: false once its port was dropped, or its
    /// process died and iceoryx2 removed the dead node's ports (this call first removes those it finds).
    pub fn has_publisher(&self, publisher: PublisherId) -> bool {
        self.factory.try_cleanup_dead_nodes();
        let mut found = false;
        self.factory.dynamic_config().list_publishers(|p| {
            found = p.publisher_id.value() == publisher;
            if found {
                CallbackProgression::Stop
            } else {
                CallbackProgression::Continue
            }
        });
        found
    }

    /// Hands every queued sample to `f`, oldest first. Returns how many.
    pub fn drain(&self, mut f: impl FnMut(T)) -> Result<usize, BusError> {
        let mut n = 0;
        while let Some(s) = self.receive()? {
            f(s);
            n += 1;
        }
        Ok(n)
    }

    pub fn service(&self) -> &str {
        &self.service
    }
}

/// A typed subscriber with the listener to attach to a WaitSet.
pub struct Sub<T: Debug + ZeroCopySend + 'static> {
    polled: PolledSub<T>,
    listener: Listener<Ipc>,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Sub<T> {
    /// Attach this to a `WaitSet` to wake on new samples.
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }

    /// Consumes pending wake-ups; call when woken, or the WaitSet keeps waking.
    pub fn clear_events(&self) {
        // An error here means the event service is broken; receiving still works, so don't fail on it.
        let _ = self.listener.try_wait(|_| {});
    }

    /// The next sample, copied out.
    pub fn receive(&self) -> Result<Option<T>, BusError> {
        self.polled.receive()
    }

    /// The next sample, copied out, with its publisher.
    pub fn receive_from(&self) -> Result<Option<Received<T>>, BusError> {
        self.polled.receive_from()
    }

    /// Clears wake-ups and hands every queued sample to `f`, oldest first. Returns how many.
    pub fn drain(&self, f: impl FnMut(T)) -> Result<usize, BusError> {
        self.clear_events();
        self.polled.drain(f)
    }

    /// As `drain`, with each sample's publisher.
    pub fn drain_from(&self, mut f: impl FnMut(Received<T>)) -> Result<usize, BusError> {
        self.clear_events();
        let mut n = 0;
        while let Some(r) = self.receive_from()? {
            f(r);
            n += 1;
        }
        Ok(n)
    }

    /// See `PolledSub::has_publisher`.
    pub fn has_publisher(&self, publisher: PublisherId) -> bool {
        self.polled.has_publisher(publisher)
    }

    /// Sleeps until a publisher notifies or `timeout` passes, consuming no sample (for tools; services use a
    /// WaitSet).
    pub fn wait(&self, timeout: Duration) {
        let _ = self.listener.timed_wait(|_| {}, timeout);
    }

    /// Waits up to `timeout` for the next sample (for tools and tests; services use a WaitSet).
    pub fn receive_timeout(&self, timeout: Duration) -> Result<Option<T>, BusError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = self.receive()? {
                return Ok(Some(s));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            let _ = self.listener.timed_wait(|_| {}, deadline - now);
        }
    }

    pub fn service(&self) -> &str {
        self.polled.service()
    }
}

/// Camera frame publisher: loan a slice from shared memory, fill it once, send.
pub struct FramePub {
    publisher: Publisher<Ipc, [u8], FrameHeader>,
    notifier: Notifier<Ipc>,
    service: String,
}

impl FramePub {
    /// Loans `header.bytes_used` bytes, lets `fill` write them in place (the one copy), sends, notifies.
    /// `fill` must write every byte: the slot is not cleared first (that would be a second pass over the
    /// frame), so a byte it skips still holds an older frame's.
    pub fn send_with(
        &self,
        header: FrameHeader,
        fill: impl FnOnce(&mut [u8]),
    ) -> Result<usize, BusError> {
        let len = header.bytes_used as usize;
        let mut sample = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(iox("loan frame", &self.service))?;
        *sample.user_header_mut() = header;
        let slot = sample.payload_mut();
        // SAFETY: the slot is mapped shared memory: its bytes hold an earlier frame or the zeros the OS
        // mapped, never undefined values, so viewing them as `u8` is sound; after `fill` they are the frame.
        fill(unsafe { &mut *(slot as *mut [std::mem::MaybeUninit<u8>] as *mut [u8]) });
        // SAFETY: as above, every byte is initialised.
        let sample = unsafe { sample.assume_init() };
        let n = sample.send().map_err(iox("send frame", &self.service))?;
        self.notifier
            .notify()
            .map_err(iox("notify", &self.service))?;
        Ok(n)
    }

    /// Loans `pixels.len()` bytes, copies `pixels` in (the one copy), sends, notifies. For a frame already
    /// in the producer's memory (a V4L2 buffer).
    pub fn send_slice(&self, header: FrameHeader, pixels: &[u8]) -> Result<usize, BusError> {
        let mut sample = self
            .publisher
            .loan_slice_uninit(pixels.len())
            .map_err(iox("loan frame", &self.service))?;
        *sample.user_header_mut() = FrameHeader {
            bytes_used: pixels.len() as u32,
            ..header
        };
        let n = sample
            .write_from_slice(pixels)
            .send()
            .map_err(iox("send frame", &self.service))?;
        self.notifier
            .notify()
            .map_err(iox("notify", &self.service))?;
        Ok(n)
    }

    pub fn service(&self) -> &str {
        &self.service
    }
}

/// Camera frame subscriber without a listener (the recorder): see `PolledSub`.
pub struct PolledFrameSub {
    subscriber: Subscriber<Ipc, [u8], FrameHeader>,
    service: String,
}

impl PolledFrameSub {
    /// Hands every queued frame to `f` in place (header, pixels), oldest first.
    pub fn drain(&self, mut f: impl FnMut(&FrameHeader, &[u8])) -> Result<usize, BusError> {
        let mut n = 0;
        while let Some(s) = self
            .subscriber
            .receive()
            .map_err(iox("receive frame", &self.service))?
        {
            f(s.user_header(), s.payload());
            n += 1;
        }
        Ok(n)
    }

    pub fn service(&self) -> &str {
        &self.service
    }
}

/// Camera frame subscriber: frames are read in place from shared memory.
pub struct FrameSub {
    polled: PolledFrameSub,
    listener: Listener<Ipc>,
}

impl FrameSub {
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }

    pub fn clear_events(&self) {
        let _ = self.listener.try_wait(|_| {});
    }

    /// Clears wake-ups and hands every queued frame to `f` in place (header, pixels), oldest first.
    pub fn drain(&self, f: impl FnMut(&FrameHeader, &[u8])) -> Result<usize, BusError> {
        self.clear_events();
        self.polled.drain(f)
    }

    pub fn service(&self) -> &str {
        self.polled.service()
    }
}

/// Runs a service's WaitSet loop: `on_event` handles each wake-up; the first error it returns stops the loop
/// and is returned. Returns normally on a termination request (SIGTERM, SIGINT).
pub fn run_waitset<E: From<BusError>>(
    ws: &WaitSet<Ipc>,
    mut on_event: impl FnMut(WaitSetAttachmentId<Ipc>) -> Result<(), E>,
) -> Result<iceoryx2::waitset::WaitSetRunResult, E> {
    let mut failure = None;
    let result = loop {
        let result = ws.wait_and_process(|id| match on_event(id) {
            Ok(()) => CallbackProgression::Continue,
            Err(e) => {
                failure = Some(e);
                CallbackProgression::Stop
            }
        });
        // iceoryx2 reports every EINTR of its wait as `Interrupt`, also one without a signal: a stop and
        // continue (SIGSTOP/SIGCONT, a debugger attaching). Waiting again returns `TerminationRequest` at
        // once if SIGINT or SIGTERM was what interrupted it.
        if !matches!(result, Ok(iceoryx2::waitset::WaitSetRunResult::Interrupt)) {
            break result;
        }
    };
    if let Some(e) = failure {
        return Err(e);
    }
    result.map_err(|e| {
        E::from(BusError::Iceoryx {
            what: "wait",
            service: "waitset".into(),
            detail: format!("{e:?}"),
        })
    })
}

/// Names of iceoryx2 files of an instance that still exist (shared memory and the iceoryx2 root), the node
/// counter segment included (`remove_node_counter`). Empty after a clean shutdown.
pub fn leftover_resources(instance: &Instance) -> Vec<std::path::PathBuf> {
    leftover_resources_in(&runtime_dir::iceoryx2_root(), instance)
}

/// As `leftover_resources`, with the iceoryx2 root `root` (another process's, whose runtime directory
/// differs from this one's).
pub fn leftover_resources_in(
    root: &std::path::Path,
    instance: &Instance,
) -> Vec<std::path::PathBuf> {
    let prefix = instance.file_prefix();
    let mut found = Vec::new();
    let mut stack = vec![std::path::PathBuf::from(SHM_DIR), root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            let path = e.path();
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                stack.push(path);
            } else if e.file_name().to_string_lossy().starts_with(&prefix) {
                found.push(path);
            }
        }
    }
    found.sort();
    found
}

/// Where POSIX shared memory lives (iceoryx2's segments; no path hint moves them).
pub const SHM_DIR: &str = "/dev/shm";

/// Removes the instance's node counter segment, should one be left (a process killed while it created its
/// node; `Bus::open` removes it otherwise, see `remove_node_counter`).
///
/// # Safety
/// iceoryx2's contract: no process of this instance may be running (the supervisor calls it after its last
/// child exited).
pub unsafe fn remove_domain_segment(instance: &Instance) -> Result<bool, BusError> {
    let cfg = instance.iceoryx_config()?;
    // SAFETY: the caller guarantees no process uses the domain.
    unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Ipc>(&cfg) }
        .map_err(iox("remove domain segment", instance.name()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn instance_names_are_validated() {
        assert!(Instance::new("gaze").is_ok());
        assert!(Instance::new("t-12_a").is_ok());
        assert!(Instance::new("").is_err());
        assert!(Instance::new("a/b").is_err());
        assert!(Instance::new(&"x".repeat(25)).is_err());
        let i = Instance::new("abc").unwrap();
        assert_eq!(i.service(crate::topics::IMU.name), "abc/imu");
        let uid = runtime_dir::euid();
        assert_eq!(i.file_prefix(), format!("gz.{uid}.abc."));
        let longer = Instance::new("abc_d").unwrap();
        assert!(!longer.file_prefix().starts_with(&i.file_prefix()));
        assert!(i.file_prefix().starts_with(&user_prefix()));
    }

    #[test]
    fn a_node_leaves_no_counter_segment_its_files_are_private_and_it_ends_without_a_trace() {
        let inst = Instance::new(&format!("bu{}", std::process::id())).unwrap();
        let bus = Bus::open(&inst, "unit").unwrap();
        let publisher = bus.publisher(&crate::topics::IMU).unwrap();
        let files = leftover_resources(&inst);
        let shm: Vec<_> = files.iter().filter(|f| f.starts_with(SHM_DIR)).collect();
        assert!(!shm.is_empty(), "{files:?}");
        assert!(
            !files
                .iter()
                .any(|f| f.to_string_lossy().ends_with(".global_mgmt")),
            "{files:?}"
        );
        for f in shm {
            let mode = std::fs::metadata(f).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode, 0o600, "{}", f.display());
        }
        let root = runtime_dir::iceoryx2_root();
        for dir in [runtime_dir::base(), root.as_path()] {
            let mode = std::fs::metadata(dir).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode, 0o700, "{}", dir.display());
        }
        assert!(files.iter().any(|f| f.starts_with(&root)), "{files:?}");
        assert_eq!(inst.live_nodes().unwrap(), 1);
        // iceoryx2's global configuration (its fallback in a dead node's cleanup) is a gaze instance's,
        // not the default's, and the file it came from is gone.
        let global = Config::global_config();
        assert_eq!(
            global.global.root_path(),
            inst.iceoryx_config().unwrap().global.root_path()
        );
        assert!(
            global.global.prefix.to_string().starts_with(&user_prefix()),
            "{}",
            global.global.prefix
        );
        let config_files: Vec<_> = std::fs::read_dir(runtime_dir::base())
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| {
                e.file_name()
                    .to_string_lossy()
                    .starts_with("iceoryx2-config.")
            })
            .collect();
        assert!(config_files.is_empty(), "{config_files:?}");
        drop((publisher, bus));
        assert_eq!(leftover_resources(&inst), Vec::<std::path::PathBuf>::new());
        assert_eq!(inst.live_nodes().unwrap(), 0);
    }
}
