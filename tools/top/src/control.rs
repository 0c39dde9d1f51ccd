//! The control requests, sent from threads of their own so the screen keeps drawing while the supervisor
//! works on an answer (a restart is answered once the process runs again): the status every
//! `STATUS_PERIOD`, and each request a key asks for. Through `gaze_supervisor::control::call`, the CLI's
//! client.

use gaze_common::bus::Instance;
use gaze_common::msg::{ControlKind, ControlRequest};
use gaze_supervisor::control::{self, ControlError, StatusRow};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Each status request is a line in the supervisor's log: once a second, as `top` refreshes.
const STATUS_PERIOD: Duration = Duration::from_secs(1);
/// A status is answered at once.
const STATUS_TIMEOUT: Duration = Duration::from_secs(5);
/// As the CLI's default `--timeout`: a restart waits for the stop and the start.
const REQUEST_TIMEOUT: Duration = Duration::from_secs(60);

pub enum Answer {
    Status(Result<Status, ControlError>),
    /// The request sent as `what`: the supervisor's message, or why it refused or did not answer.
    Request {
        what: String,
        result: Result<String, String>,
    },
}

/// A status answer: the rows, and what the supervisor says besides (the safe state, once entered).
pub struct Status {
    pub rows: Vec<StatusRow>,
    pub message: String,
}

pub struct Control {
    instance: Instance,
    tx: Sender<Answer>,
    rx: Receiver<Answer>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl Control {
    /// Starts asking for the status.
    pub fn start(instance: Instance) -> Self {
        let (tx, rx) = channel();
        let stop = Arc::new(AtomicBool::new(false));
        let status = {
            let (instance, tx, stop) = (instance.clone(), tx.clone(), stop.clone());
            std::thread::spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    let next = Instant::now() + STATUS_PERIOD;
                    let r = control::call(
                        &instance,
                        control::request(ControlKind::Status, ""),
                        STATUS_TIMEOUT,
                    )
                    .map(|resp| Status {
                        rows: control::rows(resp.processes()),
                        message: control::message(&resp).to_string(),
                    });
                    if tx.send(Answer::Status(r)).is_err() {
                        return;
                    }
                    while !stop.load(Ordering::Relaxed) && Instant::now() < next {
                        std::thread::sleep(Duration::from_millis(20));
                    }
                }
            })
        };
        Self {
            instance,
            tx,
            rx,
            stop,
            threads: vec![status],
        }
    }

    pub fn send(&mut self, request: ControlRequest, what: String) {
        let (instance, tx) = (self.instance.clone(), self.tx.clone());
        self.threads.push(std::thread::spawn(move || {
            let result = match control::call(&instance, request, REQUEST_TIMEOUT) {
                Ok(resp) if resp.ok => Ok(control::message(&resp).to_string()),
                Ok(resp) => Err(control::message(&resp).to_string()),
                Err(e) => Err(e.to_string()),
            };
            let _ = tx.send(Answer::Request { what, result });
        }));
    }

    pub fn answers(&self) -> Vec<Answer> {
        self.rx.try_iter().collect()
    }

    /// Stops asking for the status and waits for every thread, so that no node of a call is left
    /// behind half made.
    pub fn stop(self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads {
            let _ = t.join();
        }
    }
}
