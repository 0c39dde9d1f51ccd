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
/// The supervisor's process table with each of its heartbeats (`SetStatus`), for observers that cannot send
/// it a status request. History 1: an observer that starts late has the table at once.
pub const SET_STATUS: Topic<SetStatus> = Topic::new(
    "set_status",
    Qos {
        history: 1,
        subscriber_buffer: 4,
        max_publishers: 2,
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

/// The tracker fusion follows. One publisher: the supervisor takes it before it starts any process, so no
/// other process can name the active tracker (`crate::bus::Bus::sole_publisher`). History 1: a fusion that
/// starts late is told at once.
pub const ACTIVE_TRACKER: Topic<ActiveTracker> = Topic::new(
    "active_tracker",
    Qos {
        history: 1,
        subscriber_buffer: 4,
        max_publishers: 1,
        max_subscribers: SUBSCRIBERS,
    },
);

// The old and the new tracker publish together during a hot swap.
const _: () = assert!(TARGET.qos.max_publishers >= 2);
// Only the supervisor names the active tracker.
const _: () = assert!(ACTIVE_TRACKER.qos.max_publishers == 1);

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

/// A message of a publish-subscribe topic: the topic it travels on, its publisher's `seq`, the time of the
/// data it derives from, and its JSON form (serde) for recordings and tools. Adding a message means a payload
/// type in `crate::msg`, its topic above, and one line in `for_each_message!`.
pub trait Message:
    std::fmt::Debug + Copy + Default + iceoryx2::prelude::ZeroCopySend + serde::Serialize + 'static
{
    const TOPIC: Topic<Self>;
    /// The schema name viewers key on (the iceoryx2 type name without its version).
    const SCHEMA: &'static str;
    fn seq(&self) -> u64;
    fn t_ns(&self) -> u64;
}

/// Calls `$then!` with every message topic of the catalogue, as `Variant: Type = TOPIC, "schema"`: the one
/// list that the recorder's channels (and anything else that handles every message) are generated from.
#[macro_export]
macro_rules! for_each_message {
    ($then:ident) => {
        $then! {
            Imu: ImuSample = IMU, "gaze.ImuSample";
            Target: TargetObs = TARGET, "gaze.TargetObs";
            EyeCommand: EyeCommand = EYE_COMMAND, "gaze.EyeCommand";
            NeckCommand: NeckCommand = NECK_COMMAND, "gaze.NeckCommand";
            MotorState: MotorState = MOTOR_STATE, "gaze.MotorState";
            Health: Health = HEALTH, "gaze.Health";
            Truth: Truth = TRUTH, "gaze.Truth";
            ActiveTracker: ActiveTracker = ACTIVE_TRACKER, "gaze.ActiveTracker";
            SetStatus: SetStatus = SET_STATUS, "gaze.SetStatus";
        }
    };
}

macro_rules! impl_message {
    ($($variant:ident: $ty:ident = $topic:ident, $schema:literal;)*) => {
        $(impl Message for $ty {
            const TOPIC: Topic<Self> = $topic;
            const SCHEMA: &'static str = $schema;
            fn seq(&self) -> u64 {
                self.seq
            }
            fn t_ns(&self) -> u64 {
                self.t_ns
            }
        })*

        /// Every publish-subscribe service name.
        pub const ALL_TOPICS: &[&str] = &[$($topic.name,)* CAMERA[0].name, CAMERA[1].name];
    };
}
for_each_message!(impl_message);

/// Names in the heartbeats (`Health`) that other processes, the benches and the tests read: the producer
/// publishes them from here and the reader looks them up from here, so a rename cannot silently read nothing.
/// A service's counters are all here, in the order of its heartbeat.
pub mod heartbeat {
    /// The supervisor's heartbeat name.
    pub const SUPERVISOR: &str = "supervisor";
    /// Counter in the supervisor's heartbeat, for observers: the tracker id it publishes on the
    /// `active_tracker` topic (fusion reads the topic, not the heartbeat, which any process can send).
    pub const ACTIVE_TRACKER: &str = "active_tracker";

    /// gaze-motor's counters (read by the benches, the soak and the tests).
    pub mod motor {
        /// Eye and neck commands received.
        pub const COMMANDS: &str = "commands";
        /// Commands held for their age: on arrival, waiting to ride along, or just before the write.
        pub const STALE: &str = "stale";
        /// Commands whose write started fresh but whose last byte went out past their deadline.
        pub const LATE_WRITES: &str = "late_writes";
        /// Commands held for a non-finite value.
        pub const INVALID: &str = "invalid";
        /// Targets clamped to a joint's limits.
        pub const CLAMPED: &str = "clamped";
        /// Eye-command deadlines that passed without a command.
        pub const DEADLINE_MISS: &str = "deadline_miss";
        /// Eye commands of a publisher other than the one followed (the current fusion): ignored.
        pub const FOREIGN: &str = "foreign";
        /// Eye commands of the followed publisher whose `seq` did not increase (old or repeated): ignored.
        pub const OUT_OF_ORDER: &str = "out_of_order";
        /// Commands stamped more than 1 ms ahead of the motor's clock (`gaze_motor::command::MAX_AHEAD_NS`):
        /// held.
        pub const FUTURE: &str = "future";
        pub const NO_REPLY: &str = "no_reply";
        pub const FAULTS: &str = "faults";
        /// Reply lines that did not parse, and replies of the wrong kind.
        pub const GARBAGE: &str = "garbage";
        pub const LATE_BYTES: &str = "late_bytes";
        pub const UNTIMED_READS: &str = "untimed_reads";
        /// Bus cycles run.
        pub const CYCLES: &str = "cycles";
        /// Bytes both ways on the line, over every cycle.
        pub const BUS_BYTES: &str = "bus_bytes";
        /// From each cycle's first byte to its last reply byte, summed, µs.
        pub const BUS_US: &str = "bus_us";
        /// Drives found reset (settings and position lost), each set up and referenced again.
        pub const RESETS: &str = "resets";
        /// Overtemperature or current-limiting episodes the drives reported in `OST`.
        pub const DRIVE_FAULTS: &str = "drive_faults";
        /// Targets a drive's `TPOS` showed it had not taken (lost on the line), each sent again.
        pub const TARGETS_LOST: &str = "targets_lost";
    }

    /// gaze-imu's counters.
    pub mod imu {
        pub const PUBLISHED: &str = "published";
        /// Jumps in the device's sample counter, and the samples they skipped.
        pub const COUNTER_GAPS: &str = "counter_gaps";
        pub const MISSED_SAMPLES: &str = "missed_samples";
        pub const BAD_CHECKSUM: &str = "bad_checksum";
        pub const TRUNCATED: &str = "truncated";
        pub const BAD_LENGTH: &str = "bad_length";
        pub const GARBAGE_BYTES: &str = "garbage_bytes";
        pub const BAD_MTDATA: &str = "bad_mtdata";
        /// Measurements outside the configured limits.
        pub const REJECTED: &str = "rejected";
        /// Messages that were not the one awaited.
        pub const IGNORED: &str = "ignored";
        /// Times the port was opened, and the device configured.
        pub const OPENS: &str = "opens";
        pub const SETUPS: &str = "setups";
    }

    /// gaze-fusion's counters; it also publishes the `ACTIVE_TRACKER` it follows (`u64::MAX`: any).
    pub mod fusion {
        pub const IMU_SAMPLES: &str = "imu_samples";
        /// IMU samples whose `seq` did not follow the last one's.
        pub const IMU_GAPS: &str = "imu_gaps";
        pub const OBSERVATIONS: &str = "observations";
        /// Observations of a tracker other than the active one, ignored.
        pub const FOREIGN_OBS: &str = "foreign_obs";
        pub const COMMANDS: &str = "commands";
        /// Times the IMU, or vision, missed its deadline after being up.
        pub const IMU_LOSSES: &str = "imu_losses";
        pub const VISION_LOSSES: &str = "vision_losses";
        /// 1 once its commands started from the drives' targets in the motor's state (a restart under
        /// motion takes over where the eyes are), 0 while it waits for one or after it started from the
        /// home pose because none came.
        pub const STARTED_FROM_MOTOR: &str = "started_from_motor";
        /// Times the target was lost while the tracker published (`[vision] lost_after_frames` frames
        /// without it found: VOR only until it is found again).
        pub const TARGET_LOSSES: &str = "target_losses";
        /// What `best` measures of the robot (issue 16): the target's distance from the eyes' midpoint, mm;
        /// the delay from a command to the shaft it commands for, µs.
        pub const TARGET_RANGE_MM: &str = "target_range_mm";
        pub const ACTUATION_DELAY_US: &str = "actuation_delay_us";
        /// `best`'s quick phases at the gimbal's stops (re-acquisitions included), and the IMU outages after
        /// which it started again from where vision had moved the eyes (issue 17).
        pub const QUICK_PHASES: &str = "quick_phases";
        pub const IMU_RESUMES: &str = "imu_resumes";
        /// Commands made from `best`'s last IMU step while the next sample was late (the first 0.1 s of an
        /// IMU outage, before OKR alone).
        pub const COASTED: &str = "coasted";
        /// 1 once it took over what the run before it learnt (`--learnt`: a restart after a crash).
        pub const STARTED_FROM_LEARNT: &str = "started_from_learnt";
    }

    /// gaze-tracker's counters.
    pub mod tracker {
        pub const TRACKER_ID: &str = "tracker_id";
        pub const FRAMES: &str = "frames";
        pub const FOUND: &str = "found";
        pub const LOST: &str = "lost";
        /// Frames rejected: the sum of the three kinds that follow.
        pub const REJECTED: &str = "rejected";
        pub const BAD_FORMAT: &str = "bad_format";
        pub const BAD_SIZE: &str = "bad_size";
        /// A stride or length that does not fit the frame's size.
        pub const BAD_LAYOUT: &str = "bad_layout";
        pub const WITH_DEPTH: &str = "with_depth";
    }

    /// gaze-camera's counters.
    pub mod camera {
        pub const FRAMES: &str = "frames";
        /// Frames the driver dropped (gaps in its sequence), and older frames skipped to publish the newest.
        pub const DROPPED: &str = "dropped";
        pub const BAD_FRAMES: &str = "bad_frames";
        pub const DECODE_ERRORS: &str = "decode_errors";
        pub const TIMEOUTS: &str = "timeouts";
        pub const REOPENS: &str = "reopens";
        /// Streams restarted in place (STREAMOFF/STREAMON) after a queue error, without reopening.
        pub const RESTARTS: &str = "restarts";
    }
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
