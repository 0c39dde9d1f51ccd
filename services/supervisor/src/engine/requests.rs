//! The control requests: status and shutdown are answered at once (shutdown once the set is down); start,
//! stop and restart once the process is where the request wants it, or after `stop_timeout_ms +
//! ready_timeout_ms`; a swap when the new tracker has taken over or been given up.

use super::lifecycle::{State, StopReason};
use super::{Engine, RequestId};
use gaze_common::msg::{ControlKind, ControlRequest, read_text};

/// A control request answered once the process reaches a state.
#[derive(Debug)]
pub(super) struct Pending {
    request: RequestId,
    proc: usize,
    want_running: bool,
    deadline_ns: u64,
}

impl Engine {
    pub(super) fn on_request(&mut self, id: RequestId, r: &ControlRequest, now: u64) {
        let name = r.name.as_str();
        let kind = ControlKind::from_u32(r.kind);
        tracing::info!(?kind, name, arg = read_text(&r.arg), "control request");
        let status = self.status(now);
        if self.shutting_down && kind != Some(ControlKind::Status) {
            if kind == Some(ControlKind::Shutdown) {
                self.shutdown_requests.push(id);
            } else {
                self.reply(id, false, "shutting down", status);
            }
            return;
        }
        let Some(kind) = kind else {
            let msg = format!("unknown request kind {}", r.kind);
            return self.reply(id, false, &msg, status);
        };
        let target = self.find(name);
        // The swapped process changes hands at commit; stopping it meanwhile would race the swap.
        if self.trackers.swapping(target)
            && matches!(
                kind,
                ControlKind::Stop | ControlKind::Restart | ControlKind::Start
            )
        {
            let msg = "a swap of this process is in progress; try again when it is done";
            return self.reply(id, false, msg, status);
        }
        match kind {
            ControlKind::Status => self.reply(id, true, "", status),
            ControlKind::Shutdown => {
                tracing::info!("shutdown requested");
                self.shutting_down = true;
                self.shutdown_requests.push(id);
            }
            ControlKind::Start | ControlKind::Stop | ControlKind::Restart => {
                let Some(i) = target else {
                    let msg = format!("no process named {name:?}");
                    return self.reply(id, false, &msg, status);
                };
                let stop_ns = self.timeouts.stop_ns;
                let p = &mut self.procs[i];
                match kind {
                    ControlKind::Start => p.start_by_hand(now),
                    ControlKind::Stop => {
                        p.begin_stop(StopReason::ByHand, now, stop_ns, &mut self.out)
                    }
                    _ => p.begin_stop(StopReason::Restart, now, stop_ns, &mut self.out),
                }
                // The answer waits until the process is where the request wants it.
                self.pending.push(Pending {
                    request: id,
                    proc: i,
                    want_running: kind != ControlKind::Stop,
                    deadline_ns: now + stop_ns + self.timeouts.ready_ns,
                });
            }
            ControlKind::SwapTracker => {
                if let Err(why) = self.begin_swap(id, r, now) {
                    self.reply(id, false, &why, status);
                }
            }
        }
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
