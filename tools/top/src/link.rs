//! The dashboard's ports on the instance: polled subscribers (an observer adds no listener to the control
//! path) on the topics the live figures come from, drained into a `LiveWindow`; for a set on another host,
//! also the supervisor's process table (`set_status`), which the bridge brings in its status requests' place.

use crate::figures::LiveWindow;
use gaze_common::bus::{Bus, BusError, Instance, PolledSub};
use gaze_common::msg::{EyeCommand, Health, MotorState, ProcState, SetStatus, Truth};
use gaze_common::topics::{EYE_COMMAND, HEALTH, MOTOR_STATE, SET_STATUS, TRUTH, heartbeat};

pub struct Link {
    motor_state: PolledSub<MotorState>,
    eye_command: PolledSub<EyeCommand>,
    truth: PolledSub<Truth>,
    health: PolledSub<Health>,
    set_status: Option<PolledSub<SetStatus>>,
    /// Last: the ports are dropped before their node.
    _bus: Bus,
}

/// What one drain brought besides the samples.
#[derive(Debug, Default)]
pub struct Drained {
    /// The supervisor's heartbeat said it is stopping the set.
    pub stopping: bool,
    /// The newest process table, where the link reads it.
    pub table: Option<SetStatus>,
}

impl Link {
    /// `with_table`: also read `set_status`.
    pub fn open(instance: &Instance, with_table: bool) -> Result<Self, BusError> {
        let bus = Bus::open(instance, &format!("top{}", std::process::id()))?;
        Ok(Self {
            motor_state: bus.polled_subscriber(&MOTOR_STATE)?,
            eye_command: bus.polled_subscriber(&EYE_COMMAND)?,
            truth: bus.polled_subscriber(&TRUTH)?,
            health: bus.polled_subscriber(&HEALTH)?,
            set_status: match with_table {
                true => Some(bus.polled_subscriber(&SET_STATUS)?),
                false => None,
            },
            _bus: bus,
        })
    }

    /// Drains every port into `window`, at least once per topic's subscriber buffer (8 eye commands at
    /// 60 Hz: every 130 ms).
    pub fn drain(&self, window: &mut LiveWindow) -> Result<Drained, BusError> {
        self.motor_state.drain(|m| window.motor_state(&m))?;
        self.eye_command.drain(|c| window.eye_command(&c))?;
        self.truth.drain(|t| window.truth(t))?;
        let mut out = Drained::default();
        self.health.drain(|h| {
            // Stopped: a shutdown; failed: the safe state, which stops the set too.
            out.stopping |= h.name.as_str() == heartbeat::SUPERVISOR
                && [ProcState::Stopped, ProcState::Failed]
                    .into_iter()
                    .any(|s| h.state == s as u32);
            window.health(&h);
        })?;
        if let Some(sub) = &self.set_status {
            sub.drain(|s| out.table = Some(s))?;
        }
        Ok(out)
    }
}
