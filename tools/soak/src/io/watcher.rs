//! The watcher of the bus: a thread that takes heartbeats, eye commands and motor states off the bus and
//! hands them to the soak.

use crate::observations::Seen;
use crate::soak::Soak;
use gaze_common::bus::{Bus, Instance};
use gaze_common::clock::now_ns;
use gaze_common::topics::{EYE_COMMAND, HEALTH, MOTOR_STATE};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::thread::JoinHandle;
use std::time::Duration;

pub struct Watcher {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<anyhow::Result<()>>,
    seen: Receiver<Seen>,
}

impl Watcher {
    pub fn start(instance: Instance) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let (tx, seen) = channel();
        let thread = {
            let stop = stop.clone();
            std::thread::spawn(move || watch(&instance, &tx, &stop))
        };
        Self { stop, thread, seen }
    }

    /// Hands the soak what was seen since the last call.
    pub fn deliver(&self, soak: &mut Soak) {
        soak.observe_all(self.seen.try_iter());
    }

    /// Stops watching (the watcher's node is an iceoryx2 resource of the instance too) and hands the soak
    /// the rest; how the watch ended.
    pub fn stop(self, soak: &mut Soak) -> anyhow::Result<()> {
        self.stop.store(true, Ordering::Relaxed);
        let watched = self.thread.join().expect("watcher thread");
        soak.observe_all(self.seen.try_iter());
        watched
    }
}

/// Subscribes to HEALTH, EYE_COMMAND and MOTOR_STATE and sends what arrives until `stop`.
fn watch(instance: &Instance, seen: &Sender<Seen>, stop: &AtomicBool) -> anyhow::Result<()> {
    let bus = Bus::open(instance, &format!("soak{}", std::process::id()))?;
    let health = bus.subscriber(&HEALTH)?;
    // Polled: the watcher must not add a listener to the control path's topics.
    let commands = bus.polled_subscriber(&EYE_COMMAND)?;
    let states = bus.polled_subscriber(&MOTOR_STATE)?;
    // A send fails only once the soak stopped listening; it is then stopping the watcher too.
    while !stop.load(Ordering::Relaxed) {
        health.wait(Duration::from_millis(10));
        let now = now_ns();
        health.drain(|h| {
            let _ = seen.send(Seen::Health(Box::new(h), now));
        })?;
        commands.drain(|c| {
            let _ = seen.send(Seen::Command(c));
        })?;
        states.drain(|s| {
            let _ = seen.send(Seen::State(Box::new(s)));
        })?;
    }
    Ok(())
}
