//! Where each drive stands with the driver, and what moves it from one state to the next: a fault or a
//! reset the watch found, a drive set up again, a homing sequence that ended.
//!
//! Only a `Ready` drive is sent targets. A drive holding for a fault keeps the target it has; a reset drive
//! is set up and referenced again before it may move; one whose homing never ended is disabled for good.

use super::setup::Reference;
use super::{Driver, DriverError};
use crate::codec::{Cmd, Command, DriveError};
use crate::config::Home;
use crate::watch::{Condition, Finding};
use gaze_common::clock::now_ns;
use gaze_common::msg::joint_status;

/// How long after a failed set-up it is tried again.
const SETUP_RETRY_NS: u64 = 1_000_000_000;

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Link {
    /// Not set up yet (before `init`).
    Unset,
    /// Set up and referenced: it follows targets.
    Ready,
    /// It keeps its last target, and gets no new one, while it reports this condition.
    Held(Condition),
    /// To be set up again from `at_ns` on; referenced again too if `reference` (after a reset).
    Setup { reference: bool, at_ns: u64 },
    /// Its homing sequence runs until its `p` or `until_ns`: the line is kept quiet meanwhile.
    Homing { until_ns: u64 },
    /// Its homing sequence never ended: disabled, and never moved again.
    Failed,
}

impl Link {
    /// Whether its counter and status mean something (it is set up).
    pub(super) fn reads_status(&self) -> bool {
        matches!(self, Link::Ready | Link::Held(_))
    }
}

impl Driver {
    pub(super) fn node(&self, i: usize) -> (u8, usize) {
        let j = &self.plan.joints()[i];
        (j.address, j.joint)
    }

    /// Drive `i` may follow targets again.
    pub(super) fn ready(&mut self, i: usize) {
        self.links[i] = Link::Ready;
        self.plan.set_movable(i, true);
        let s = &mut self.state[i].status;
        *s = (*s | joint_status::ENABLED) & !joint_status::FAULT;
    }

    /// Drive `i` gets no more targets: `FAULT`, and not `ENABLED` unless it still holds under power.
    fn stop(&mut self, i: usize, link: Link, powered: bool) {
        self.links[i] = link;
        self.plan.set_movable(i, false);
        let s = &mut self.state[i].status;
        *s |= joint_status::FAULT;
        if !powered {
            *s &= !joint_status::ENABLED;
        }
    }

    /// Acts on what the watch found about drive `i`. Each fault and each reset is logged once, when it is
    /// found, and counted.
    pub(super) fn found(&mut self, i: usize, f: Finding) {
        let (address, joint) = self.node(i);
        match (self.links[i], f) {
            (Link::Ready | Link::Held(_), Finding::Reset) => {
                self.stats.resets += 1;
                tracing::warn!(
                    address,
                    joint,
                    "drive was reset: it lost its settings and its position; holding it until it is set up \
                     and referenced again"
                );
                let setup = Link::Setup {
                    reference: true,
                    at_ns: 0,
                };
                self.stop(i, setup, false);
            }
            (Link::Ready, Finding::Condition(c)) if c.is_fault() => {
                self.stats.drive_faults += 1;
                tracing::warn!(address, joint, condition = ?c, "drive reports a fault: holding it");
                self.stop(i, Link::Held(c), !c.overtemperature);
            }
            (Link::Held(old), Finding::Condition(c)) if c.is_fault() => {
                let began = (c.overtemperature && !old.overtemperature)
                    || (c.current_limit && !old.current_limit);
                if began {
                    self.stats.drive_faults += 1;
                    tracing::warn!(address, joint, condition = ?c, "drive reports a fault: holding it");
                }
                let powered = !(c.overtemperature || old.overtemperature);
                self.stop(i, Link::Held(c), powered);
            }
            (Link::Held(old), Finding::Condition(_)) if old.overtemperature => {
                // It turned its power stage off and stays so until `EN`; its counter went on counting.
                tracing::info!(address, joint, "drive has cooled down: enabling it again");
                let setup = Link::Setup {
                    reference: false,
                    at_ns: 0,
                };
                self.stop(i, setup, false);
            }
            (Link::Held(_), Finding::Condition(_)) => {
                tracing::info!(address, joint, "drive's fault is over: following again");
                self.ready(i);
            }
            _ => {}
        }
    }

    /// Sets up the drives that need it now and follows a homing sequence; `true` while one runs (the line
    /// is then kept quiet for its `p`, so nothing else is set up meanwhile either).
    pub(super) fn settle(&mut self) -> Result<bool, DriverError> {
        if let Some((i, until_ns)) = self.links.iter().enumerate().find_map(|(i, l)| match l {
            Link::Homing { until_ns } => Some((i, *until_ns)),
            _ => None,
        }) {
            if self.homing_ended()? {
                self.recover(i, true, |d| d.finish_setup(i, true))?;
            } else if now_ns() >= until_ns {
                self.homing_failed(i)?;
            } else {
                return Ok(true);
            }
        }
        for i in 0..self.links.len() {
            let Link::Setup { reference, at_ns } = self.links[i] else {
                continue;
            };
            if now_ns() < at_ns {
                continue;
            }
            let how = if !reference {
                Reference::Keep
            } else if self.homing[i].method == Home::Current {
                // Its counter restarted at 0 where the joint stood when the power went.
                let at = self.histories[i].before_reset();
                let (address, joint) = self.node(i);
                tracing::info!(
                    address,
                    joint,
                    counts = at,
                    "referencing the reset drive at its last position read before the reset"
                );
                Reference::Set(at.clamp(i32::MIN.into(), i32::MAX.into()) as i32)
            } else {
                Reference::Home
            };
            self.recover(i, reference, |d| d.begin_setup(i, how).map(|_| ()))?;
            if matches!(self.links[i], Link::Homing { .. }) {
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// Runs a set-up step of drive `i` while the bus runs. An overheated drive is held until it cools;
    /// any other refusal or silence is logged and tried again later. A lost line is the caller's.
    fn recover(
        &mut self,
        i: usize,
        reference: bool,
        step: impl FnOnce(&mut Self) -> Result<(), DriverError>,
    ) -> Result<(), DriverError> {
        let Err(e) = step(self) else {
            return Ok(());
        };
        let (address, joint) = self.node(i);
        match e {
            DriverError::Refused {
                error: DriveError::Overtemperature,
                ..
            } => {
                self.watch.overheated(i);
                self.stats.drive_faults += 1;
                tracing::warn!(
                    address,
                    joint,
                    "drive overheated while being set up: holding it"
                );
                let hot = Condition {
                    overtemperature: true,
                    current_limit: false,
                };
                self.stop(i, Link::Held(hot), false);
            }
            e @ (DriverError::Io(_) | DriverError::Serial(_) | DriverError::Open { .. }) => {
                return Err(e);
            }
            e => {
                if let Some(n) = self.setup_log.hit(now_ns()) {
                    tracing::warn!(
                        address,
                        joint,
                        since_last_log = n,
                        "setting the drive up again: {e}"
                    );
                }
                let setup = Link::Setup {
                    reference,
                    at_ns: now_ns() + SETUP_RETRY_NS,
                };
                self.stop(i, setup, false);
            }
        }
        // The line may carry a confirmation nobody waits for any more.
        self.reply_lost_during_setup();
        Ok(())
    }

    fn reply_lost_during_setup(&mut self) {
        self.reply_outstanding_until = Some(now_ns() + super::LATE_REPLY_WINDOW_NS);
    }

    /// The homing sequence of drive `i` never ended: disabled, and never moved again.
    fn homing_failed(&mut self, i: usize) -> Result<(), DriverError> {
        let (address, joint) = self.node(i);
        tracing::error!(
            address,
            joint,
            "homing sequence did not end: disabling the drive for good"
        );
        self.write(&Command::to(address, Cmd::Di).to_bytes())?;
        self.stop(i, Link::Failed, false);
        self.reply_lost_during_setup();
        Ok(())
    }
}
