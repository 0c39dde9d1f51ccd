//! The catalogue: every service of a gaze instance, its payload type and every QoS number, and the names one
//! process reads in another's heartbeat. docs/design.md ("Topics") lists them in a table: change both together.
//!
//! The first process to create an iceoryx2 service fixes its QoS; every other process must ask for the same,
//! so no service may open a topic except through `crate::bus`, which takes every number from here. Every
//! publish-subscribe service is paired with an event service of the same name: a publisher notifies after
//! each send, and a consumer attaches the `Listener` to a `WaitSet` (a subscriber cannot be attached) and
//! drains samples when woken.

use crate::msg::*;
use std::marker::PhantomData;

/// Quality of service of one publish-subscribe topic.
#[derive(Debug, Clone, Copy)]
pub struct Qos {
    /// Samples a late subscriber receives on connect.
    pub history: usize,
    /// Samples each subscriber queues before the oldest is overwritten (safe overflow).
    pub subscriber_buffer: usize,
    pub max_publishers: usize,
    pub max_subscribers: usize,
}

/// A typed publish-subscribe topic with its paired event service.
#[derive(Debug)]
pub struct Topic<T> {
    pub name: &'static str,
    pub qos: Qos,
    _payload: PhantomData<fn() -> T>,
}

impl<T> Topic<T> {
    /// A topic; public so that tools (the benchmarks' probes) can define their own beside the catalogue.
    pub const fn new(name: &'static str, qos: Qos) -> Self {
        Self {
            name,
            qos,
            _payload: PhantomData,
        }
    }
}

/// Enough subscribers for the consumer, the recorder, a benchmark probe and a second consumer during a swap.
pub const SUBSCRIBERS: usize = 8;
/// Processes that may hold one service open at once (iceoryx2 `max_nodes`).
pub const MAX_NODES: usize = 32;

/// The event service paired with every publish-subscribe topic.
#[derive(Debug, Clone, Copy)]
pub struct EventQos {
    pub max_notifiers: usize,
    pub max_listeners: usize,
}

pub const EVENTS: EventQos = EventQos {
    max_notifiers: 32,
    max_listeners: 16,
};

/// 60 Hz (configurable up to the sensor's limit); a stub may publish beside the driver in tests.
pub const IMU: Topic<ImuSample> = Topic::new(
    "imu",
    Qos {
        history: 1,
        subscriber_buffer: 32,
        max_publishers: 2,
        max_subscribers: SUBSCRIBERS,
    },
);
/// Tracker observations. Two publishers at least: the old and new tracker overlap during a hot swap.
pub const TARGET: Topic<TargetObs> = Topic::new(
    "target",
    Qos {
        history: 1,
        subscriber_buffer: 16,
        max_publishers: 4,
        max_subscribers: SUBSCRIBERS,
    },
);
pub const EYE_COMMAND: Topic<EyeCommand> = Topic::new(
    "eye_command",
    Qos {
        history: 1,
        subscriber_buffer: 8,
        max_publishers: 2,
        max_subscribers: SUBSCRIBERS,
    },
);
pub const NECK_COMMAND: Topic<NeckCommand> = Topic::new(
    "neck_command",
    Qos {
        history: 1,
        subscriber_buffer: 8,
        max_publishers: 2,
        max_subscribers: SUBSCRIBERS,
    },
);
pub const MOTOR_STATE: Topic<MotorState> = Topic::new(
    "motor_state",
    Qos {
        history: 1,
        subscriber_buffer: 16,
        max_publishers: 2,
        max_subscribers: SUBSCRIBERS,
    },
);
/// Heartbeats of every process: many publishers, few subscribers.
pub const HEALTH: Topic<Health> = Topic::new(
    "health",
    Qos {
        history: 0,
        subscriber_buffer: 64,
        max_publishers: 24,
        max_subscribers: SUBSCRIBERS,
    },
);
/// Simulator ground truth; metrics only.
pub const TRUTH: Topic<Truth> = Topic::new(
    "truth",
    Qos {
        history: 1,
        subscriber_buffer: 64,
        max_publishers: 2,
        max_subscribers: SUBSCRIBERS,
    },
);

// The old and the new tracker publish together during a hot swap.
const _: () = assert!(TARGET.qos.max_publishers >= 2);

/// Camera frame topics: `[u8]` payload with a `FrameHeader` user header.
#[derive(Debug, Clone, Copy)]
pub struct FrameTopic {
    pub name: &'static str,
    pub qos: Qos,
    /// Frames a publisher may hold on loan at once (one being filled, one spare).
    pub max_loaned: usize,
}

const FRAME_QOS: Qos = Qos {
    history: 0,
    subscriber_buffer: 2,
    max_publishers: 2,
    max_subscribers: SUBSCRIBERS,
};
pub const CAMERA: [FrameTopic; 2] = [
    FrameTopic {
        name: "camera/left",
        qos: FRAME_QOS,
        max_loaned: 2,
    },
    FrameTopic {
        name: "camera/right",
        qos: FRAME_QOS,
        max_loaned: 2,
    },
];

/// Supervisor control: request-response (`ControlRequest` in, `ControlResponse` out).
pub const CONTROL: &str = "control";

/// QoS of the control service.
#[derive(Debug, Clone, Copy)]
pub struct ControlQos {
    pub max_clients: usize,
    /// One supervisor per instance.
    pub max_servers: usize,
    pub max_active_requests_per_client: usize,
    pub max_response_buffer: usize,
}

pub const CONTROL_QOS: ControlQos = ControlQos {
    max_clients: 8,
    max_servers: 1,
    max_active_requests_per_client: 2,
    max_response_buffer: 2,
};

/// Every pub/sub topic name, for listings and leak checks.
pub const ALL_TOPICS: [&str; 9] = [
    IMU.name,
    TARGET.name,
    EYE_COMMAND.name,
    NECK_COMMAND.name,
    MOTOR_STATE.name,
    HEALTH.name,
    TRUTH.name,
    CAMERA[0].name,
    CAMERA[1].name,
];

/// Names that one process reads in another's heartbeat (`Health`): the producer publishes them from here and
/// the consumer looks them up from here, so a rename cannot silently read nothing.
pub mod heartbeat {
    /// The supervisor's heartbeat name. Fusion takes the active tracker from it.
    pub const SUPERVISOR: &str = "supervisor";
    /// Counter in the supervisor's heartbeat: the tracker id whose `TargetObs` fusion must use.
    pub const ACTIVE_TRACKER: &str = "active_tracker";
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topic_names_are_unique() {
        let mut names = ALL_TOPICS.to_vec();
        names.push(CONTROL);
        let n = names.len();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), n);
    }
}
