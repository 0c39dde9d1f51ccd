//! The dashboard's ports on the instance: polled subscribers (an observer adds no listener to the control
//! path) on the topics the live figures come from, drained into a `LiveWindow`.

use crate::figures::LiveWindow;
use gaze_common::bus::{Bus, BusError, Instance, PolledSub};
use gaze_common::msg::{EyeCommand, Health, MotorState, ProcState, Truth};
use gaze_common::topics::{EYE_COMMAND, HEALTH, MOTOR_STATE, TRUTH, heartbeat};

pub struct Link {
    motor_state: PolledSub<MotorState>,
    eye_command: PolledSub<EyeCommand>,
    truth: PolledSub<Truth>,
    health: PolledSub<Health>,
    /// Last: the ports are dropped before their node.
    _bus: Bus,
}

impl Link {
    pub fn open(instance: &Instance) -> Result<Self, BusError> {
        let bus = Bus::open(instance, &format!("top{}", std::process::id()))?;
        Ok(Self {
            motor_state: bus.polled_subscriber(&MOTOR_STATE)?,
            eye_command: bus.polled_subscriber(&EYE_COMMAND)?,
            truth: bus.polled_subscriber(&TRUTH)?,
            health: bus.polled_subscriber(&HEALTH)?,
            _bus: bus,
        })
    }

    /// Drains every port into `window`, at least once per topic's subscriber buffer (8 eye commands at
    /// 60 Hz: every 130 ms). Returns whether the supervisor's heartbeat said it is stopping the set.
    pub fn drain(&self, window: &mut LiveWindow) -> Result<bool, BusError> {
        self.motor_state.drain(|m| window.motor_state(&m))?;
        self.eye_command.drain(|c| window.eye_command(&c))?;
        self.truth.drain(|t| window.truth(t))?;
        let mut stopping = false;
        self.health.drain(|h| {
            // Stopped: a shutdown; failed: the safe state, which stops the set too.
            stopping |= h.name.as_str() == heartbeat::SUPERVISOR
                && [ProcState::Stopped, ProcState::Failed]
                    .into_iter()
                    .any(|s| h.state == s as u32);
            window.health(&h);
        })?;
        Ok(stopping)
    }
}
