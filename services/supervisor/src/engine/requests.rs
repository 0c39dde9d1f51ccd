//! The control requests: status and shutdown are answered at once (shutdown once the set is down); start,
//! stop and restart once the process is where the request wants it, or after `stop_timeout_ms +
//! ready_timeout_ms`; a swap when the new tracker has taken over or been given up. A request is read
//! strictly (`control::parse`) and may do only what the set file allows: a stop or restart of a process
//! marked `stop_request = "with-force"` needs the force flag, one marked `"refused"` is never done, and a
//! swap starts only an algorithm the file lists.

use super::lifecycle::{State, StopReason};
use super::{Engine, RequestId};
use crate::config::StopRequest;
use crate::control::{self, Request};
use gaze_common::msg::ControlRequest;

/// A control request answered once the process reaches a state.
#[derive(Debug)]
pub(super) struct Pending {
    request: RequestId,
    proc: usize,
    want_running: bool,
    deadline_ns: u64,
}

/// What a start, stop or restart does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Change {
    Start,
    Stop,
    Restart,
}

impl Engine {
    pub(super) fn on_request(&mut self, id: RequestId, r: &ControlRequest, now: u64) {
        let status = self.status(now);
        let request = match control::parse(r) {
            Ok(request) => request,
            Err(why) => {
                tracing::warn!(
                    kind = r.kind,
                    flags = r.flags,
                    "control request refused: {why}"
                );
                return self.reply(id, false, &why, status);
            }
        };
        // `gaze top` asks for the status every second: at info that would drown the other requests.
        if request == Request::Status {
            tracing::debug!(?request, "control request");
        } else {
            tracing::info!(?request, "control request");
        }
        if self.shutting_down && request != Request::Status {
            if request == Request::Shutdown {
                self.shutdown_requests.push(id);
            } else {
                let why = self.stopping_message();
                self.reply(id, false, &why, status);
            }
            return;
        }
        let (name, change, force) = match request {
            Request::Status => {
                let msg = self.status_message();
                return self.reply(id, true, &msg, status);
            }
            Request::Shutdown => {
                tracing::info!("shutdown requested");
                self.shutting_down = true;
                return self.shutdown_requests.push(id);
            }
            Request::Swap(algo) => {
                if let Err(why) = self.begin_swap(id, algo, now) {
                    self.reply(id, false, &why, status);
                }
                return;
            }
            Request::Start(name) => (name, Change::Start, false),
            Request::Stop { name, force } => (name, Change::Stop, force),
            Request::Restart { name, force } => (name, Change::Restart, force),
        };
        if let Err(why) = self.change(id, name, change, force, now) {
            self.reply(id, false, &why, status);
        }
    }

    /// Starts, stops or restarts the process `name` as far as its set allows; the answer waits for it.
    fn change(
        &mut self,
        id: RequestId,
        name: &str,
        change: Change,
        force: bool,
        now: u64,
    ) -> Result<(), String> {
        let i = self
            .find(name)
            .ok_or_else(|| format!("no process named {name:?}"))?;
        // The swapped process changes hands at commit; stopping it meanwhile would race the swap.
        if self.trackers.swapping(Some(i)) {
            return Err("a swap of this process is in progress; try again when it is done".into());
        }
        let stop_request = self.procs[i].cfg.stop_request;
        if change != Change::Start {
            match (stop_request, force) {
                (StopRequest::Allowed, _) | (StopRequest::WithForce, true) => {}
                (StopRequest::WithForce, false) => {
                    return Err(format!(
                        "{name} is on the critical path: its set allows a stop or restart only with --force"
                    ));
                }
                (StopRequest::Refused, _) => {
                    return Err(format!(
                        "{name} may not be stopped by request (its set: stop_request = \"refused\")"
                    ));
                }
            }
        }
        let stop_ns = self.timeouts.stop_ns;
        let p = &mut self.procs[i];
        match change {
            Change::Start => p.start_by_hand(now),
            Change::Stop => p.begin_stop(StopReason::ByHand, now, stop_ns, &mut self.out),
            Change::Restart => p.begin_stop(StopReason::Restart, now, stop_ns, &mut self.out),
        }
        // The answer waits until the process is where the request wants it.
        self.pending.push(Pending {
            request: id,
            proc: i,
            want_running: change != Change::Stop,
            deadline_ns: now + stop_ns + self.timeouts.ready_ns,
        });
        Ok(())
    }

    /// Answers the requests whose process got where they want it, or whose time is up.
    pub(super) fn settle_pending(&mut self, now: u64) {
        let status = self.status(now);
        for pd in std::mem::take(&mut self.pending) {
            let p = &self.procs[pd.proc];
            let done = if pd.want_running {
                matches!(p.state, State::Running | State::Failed | State::Stopped)
            } else {
                matches!(p.state, State::Stopped | State::Failed)
            };
            if !done && now < pd.deadline_ns {
                self.pending.push(pd);
                continue;
            }
            let ok = done && (p.state == State::Running) == pd.want_running;
            let msg = format!(
                "{}: {}{}",
                p.name(),
                p.state.reported().name(),
                if done { "" } else { " (timed out waiting)" }
            );
            self.reply(pd.request, ok, &msg, status.clone());
        }
    }
}
