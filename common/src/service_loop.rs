//! The loop the bus-driven services run (fusion, motor, tracker, recorder) and the seams their logic is
//! written against, so that it can be unit-tested without a bus: `Publish` (where messages go), `Pause` (how
//! a device-driven service sleeps and learns it must stop) and `HeartbeatPacer` (when a heartbeat is due).
//!
//! `run` is a WaitSet woken by the service's own attachments and by a tick. On the tick nearest each
//! heartbeat period the service sends its heartbeat, and then the publishers are told to connect to
//! subscribers that appeared since (a restarted recorder or fusion): iceoryx2 #1641, a publisher otherwise
//! only connects them on its next send. Like `crate::bus::run_waitset`, which it runs, it ends on SIGTERM or
//! SIGINT and not on a stop and continue.

use crate::bus::{Bus, BusError, Ipc, Pub, run_waitset};
use crate::clock::now_ns;
use crate::health::HEARTBEAT_PERIOD_NS;
use iceoryx2::prelude::*;
use iceoryx2::waitset::{WaitSetAttachmentId, WaitSetGuard, WaitSetRunResult};
use std::fmt::Debug;
use std::time::Duration;

/// Where a service sends one kind of message: a bus publisher, or in a unit test a `Vec` that keeps them.
pub trait Publish<T> {
    fn publish(&mut self, value: T) -> Result<(), BusError>;
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Publish<T> for &Pub<T> {
    fn publish(&mut self, value: T) -> Result<(), BusError> {
        self.send(value).map(drop)
    }
}

impl<T> Publish<T> for Vec<T> {
    fn publish(&mut self, value: T) -> Result<(), BusError> {
        self.push(value);
        Ok(())
    }
}

/// A publisher that connects late subscribers when told to (see the module comment).
pub trait Connect {
    fn update_connections(&self) -> Result<(), BusError>;
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Connect for Pub<T> {
    fn update_connections(&self) -> Result<(), BusError> {
        Pub::update_connections(self)
    }
}

impl<T: Connect> Connect for &T {
    fn update_connections(&self) -> Result<(), BusError> {
        T::update_connections(self)
    }
}

/// A test's publisher has no subscribers to connect.
impl<T> Connect for Vec<T> {
    fn update_connections(&self) -> Result<(), BusError> {
        Ok(())
    }
}

/// How a service that blocks on a device rather than a WaitSet (IMU, camera) sleeps.
pub trait Pause {
    /// Sleeps up to `d` (`Duration::ZERO`: only looks); false once SIGTERM or SIGINT arrived.
    fn pause(&mut self, d: Duration) -> bool;
}

impl Pause for &Bus {
    fn pause(&mut self, d: Duration) -> bool {
        self.node().wait(d).is_ok()
    }
}

/// When the next heartbeat is due: at the first ask, then one `HEARTBEAT_PERIOD_NS` after the last, or up
/// to `slack_ns` sooner (a loop that asks at its tick beats on the tick nearest the period, not the one
/// after it).
#[derive(Debug, Clone, Copy)]
pub struct HeartbeatPacer {
    slack_ns: u64,
    last_ns: Option<u64>,
}

impl HeartbeatPacer {
    pub fn new(slack_ns: u64) -> Self {
        Self {
            slack_ns,
            last_ns: None,
        }
    }

    /// True if a heartbeat is due at `now_ns`; the period then starts over.
    pub fn due(&mut self, now_ns: u64) -> bool {
        let due = self
            .last_ns
            .is_none_or(|t| now_ns.saturating_sub(t) + self.slack_ns >= HEARTBEAT_PERIOD_NS);
        if due {
            self.last_ns = Some(now_ns);
        }
        due
    }

    /// The next ask is due (a state change to report at once, the last heartbeat before exit).
    pub fn reset(&mut self) {
        self.last_ns = None;
    }
}

/// One wake-up of `run`: which attachments fired, and whether the loop's tick did.
pub struct Wake {
    id: WaitSetAttachmentId<Ipc>,
    tick: Option<Tick>,
}

/// The loop's tick.
#[derive(Debug, Clone, Copy)]
pub struct Tick {
    pub now_ns: u64,
    /// The service sends its heartbeat on this tick.
    pub heartbeat: bool,
}

impl Wake {
    pub fn has_event_from(&self, guard: &WaitSetGuard<Ipc>) -> bool {
        self.id.has_event_from(guard)
    }

    pub fn has_missed_deadline(&self, guard: &WaitSetGuard<Ipc>) -> bool {
        self.id.has_missed_deadline(guard)
    }

    pub fn tick(&self) -> Option<Tick> {
        self.tick
    }
}

/// Runs a service on `ws` (with the service's own attachments) plus a tick every `tick`: `on_wake` handles
/// each wake-up; after one whose tick carries the heartbeat, each of `connect` updates its connections. The
/// first error stops the loop and is returned; a termination request returns normally.
pub fn run<E: From<BusError>>(
    ws: &WaitSet<Ipc>,
    tick: Duration,
    connect: &[&dyn Connect],
    mut on_wake: impl FnMut(&Wake) -> Result<(), E>,
) -> Result<WaitSetRunResult, E> {
    let tick_guard = ws.attach_interval(tick).map_err(|e| BusError::Iceoryx {
        what: "attach the tick",
        service: "waitset".into(),
        detail: format!("{e:?}"),
    })?;
    let tick_ns = u64::try_from(tick.as_nanos()).unwrap_or(u64::MAX);
    let mut pacer = HeartbeatPacer::new(tick_ns / 2);
    run_waitset(ws, |id| {
        let tick = id.has_event_from(&tick_guard).then(|| {
            let now_ns = now_ns();
            Tick {
                now_ns,
                heartbeat: pacer.due(now_ns),
            }
        });
        let wake = Wake { id, tick };
        on_wake(&wake)?;
        if wake.tick.is_some_and(|t| t.heartbeat) {
            for c in connect {
                c.update_connections()?;
            }
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = HEARTBEAT_PERIOD_NS;

    #[test]
    fn a_heartbeat_is_due_at_once_then_once_a_period() {
        let mut p = HeartbeatPacer::new(0);
        assert!(p.due(5), "the first ask");
        assert!(!p.due(5 + P - 1));
        assert!(p.due(5 + P));
        assert!(!p.due(5 + P + 1), "the period starts over at the beat");
        p.reset();
        assert!(p.due(5 + P + 2), "after a reset");
    }

    #[test]
    fn a_tick_at_the_heartbeat_rate_beats_every_time_despite_jitter() {
        // Ticks every period, each a little early or late: every one carries the heartbeat.
        let mut p = HeartbeatPacer::new(P / 2);
        let ticks = [P, 2 * P - 1_000, 3 * P + 2_000, 4 * P - 3_000, 5 * P];
        assert!(ticks.iter().all(|&t| p.due(t)));
    }

    #[test]
    fn a_faster_tick_beats_on_the_tick_nearest_the_period() {
        // 60 Hz ticks, each 10 µs early: every sixth (100 ms) carries it, not every seventh.
        let tick = 16_666_667;
        let mut p = HeartbeatPacer::new(tick / 2);
        let beats: Vec<u64> = (1..=13u64)
            .map(|i| i * tick - 10_000)
            .filter(|&t| p.due(t))
            .collect();
        assert_eq!(
            beats,
            [tick - 10_000, 7 * tick - 10_000, 13 * tick - 10_000]
        );
    }

    #[test]
    fn a_vec_keeps_what_is_published() {
        let mut out = Vec::new();
        out.publish(3u32).unwrap();
        out.publish(4).unwrap();
        assert_eq!(out, [3, 4]);
        assert!(out.update_connections().is_ok());
    }
}
