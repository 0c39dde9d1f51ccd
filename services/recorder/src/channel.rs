//! What gets recorded: one MCAP channel per bus service, each message as JSON with a `jsonschema` schema.
//!
//! JSON + jsonschema is the MCAP encoding that Foxglove, Lichtblick and PlotJuggler all read without a
//! plugin. Each schema is derived from the JSON of a representative message, so a schema cannot drift
//! from what `Record::to_json` writes. Non-finite floats (a NaN from a faulty IMU) are written as `null`:
//! JSON has no NaN.
//!
//! Camera frames are not JSON: they go, as every Foxglove channel of the file does, through
//! `gaze_present` (`Record::present`), as protobuf `foxglove.RawImage` on the camera's topic, exactly as the
//! live view serves them.

use gaze_common::msg::*;
use gaze_common::topics::{CAMERA, Message};
use gaze_present::{Presenter, Sink};
use serde_json::{Map, Value, json};

/// Generates `Channel` (one per message topic of the catalogue, then the two cameras) and `Record` (one
/// message on its way to the writer) from `gaze_common::for_each_message!`.
macro_rules! channels {
    ($($variant:ident: $ty:ident = $topic:ident, $schema:literal;)*) => {
        /// The recorded channels, in MCAP channel-registration order.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum Channel {
            $($variant,)*
            CameraLeft,
            CameraRight,
        }

        impl Channel {
            pub const ALL: [Channel; [$(stringify!($variant)),*].len() + 2] =
                [$(Channel::$variant,)* Channel::CameraLeft, Channel::CameraRight];

            /// The bus service this channel records (without the instance prefix).
            pub fn service(self) -> &'static str {
                match self {
                    $(Channel::$variant => <$ty as Message>::TOPIC.name,)*
                    Channel::CameraLeft => CAMERA[0].name,
                    Channel::CameraRight => CAMERA[1].name,
                }
            }

            /// The schema name viewers key on (the cameras': `gaze_present::Topic::Image`).
            pub fn schema_name(self) -> &'static str {
                match self {
                    $(Channel::$variant => <$ty as Message>::SCHEMA,)*
                    Channel::CameraLeft | Channel::CameraRight => "foxglove.RawImage",
                }
            }

            /// The JSON of a default message (`None` for the cameras), from which the schema is derived.
            fn example(self) -> Option<Value> {
                match self {
                    $(Channel::$variant => Record::$variant($ty::default()).to_json(),)*
                    Channel::CameraLeft | Channel::CameraRight => None,
                }
            }
        }

        /// One message taken off the bus, on its way to the writer thread.
        // By value on purpose: records travel through a queue allocated up front, and boxing the large
        // variants would allocate per message on the receiving thread.
        #[allow(clippy::large_enum_variant)]
        #[derive(Debug, Clone, PartialEq)]
        pub enum Record {
            $($variant($ty),)*
            Frame {
                eye: Eye,
                header: FrameHeader,
                pixels: Vec<u8>,
            },
        }

        $(impl From<$ty> for Record {
            fn from(m: $ty) -> Self {
                Record::$variant(m)
            }
        })*

        impl Record {
            pub fn channel(&self) -> Channel {
                match self {
                    $(Record::$variant(_) => Channel::$variant,)*
                    Record::Frame { eye, .. } => Channel::camera(*eye),
                }
            }

            /// The message's own time (acquisition time of its data): the MCAP log time.
            pub fn t_ns(&self) -> u64 {
                match self {
                    $(Record::$variant(m) => m.t_ns(),)*
                    Record::Frame { header, .. } => header.t_ns,
                }
            }

            pub fn seq(&self) -> u64 {
                match self {
                    $(Record::$variant(m) => m.seq(),)*
                    Record::Frame { header, .. } => header.seq,
                }
            }

            /// The message's JSON (its serde form; a non-finite float becomes `null`); `None` for a frame.
            pub fn to_json(&self) -> Option<Value> {
                match self {
                    $(Record::$variant(m) => Some(serde_json::to_value(m).expect("messages serialize to JSON")),)*
                    Record::Frame { .. } => None,
                }
            }
        }
    };
}
gaze_common::for_each_message!(channels);

impl Record {
    /// Which publisher's `seq` this message continues (`crate::loss::SeqGaps`): every process heartbeats
    /// with its own, and two trackers publish observations during a swap; other topics have one publisher
    /// at a time.
    pub fn stream(&self) -> u64 {
        match self {
            Record::Health(h) => u64::from(h.pid),
            Record::Target(t) => u64::from(t.tracker_id),
            _ => 0,
        }
    }
}

impl Record {
    /// Hands the record to the presentation of the set in Foxglove's schemas (`gaze_present`): a frame's
    /// image is `pixels`, the others are its own (a frame's size is kept either way).
    pub fn present<S: Sink>(&self, p: &mut Presenter, sink: &mut S) -> Result<(), S::Error> {
        match self {
            Record::Target(o) => p.target(o, sink),
            Record::EyeCommand(c) => p.eye_command(c, sink),
            Record::MotorState(m) => p.motor_state(m, sink),
            Record::Truth(t) => p.truth(t, sink),
            Record::Health(h) => {
                p.health(h);
                Ok(())
            }
            Record::ActiveTracker(a) => {
                p.active_tracker(a);
                Ok(())
            }
            Record::Frame {
                eye,
                header,
                pixels,
            } => {
                if !p.frame(*eye, header, Some(pixels), sink)? {
                    tracing::debug!(
                        fourcc = header.fourcc,
                        "a frame Foxglove cannot show: not recorded"
                    );
                }
                Ok(())
            }
            _ => Ok(()),
        }
    }
}

impl Channel {
    pub fn index(self) -> usize {
        self as usize
    }

    /// The MCAP topic: the service name with a leading slash, as ROS-style viewers expect.
    pub fn topic(self) -> String {
        format!("/{}", self.service())
    }

    pub fn from_topic(topic: &str) -> Option<Channel> {
        Channel::ALL.into_iter().find(|c| c.topic() == topic)
    }

    pub fn camera(eye: Eye) -> Channel {
        match eye {
            Eye::Left => Channel::CameraLeft,
            Eye::Right => Channel::CameraRight,
        }
    }

    pub fn is_camera(self) -> bool {
        matches!(self, Channel::CameraLeft | Channel::CameraRight)
    }

    /// The JSON schema of this channel's messages; `None` for the cameras (protobuf: `Record::present`).
    pub fn schema(self) -> Option<Value> {
        let mut schema = schema_of(&self.example()?);
        if self == Channel::MotorState {
            // Null for a cycle that put no command on the wire (`MotorState::wire_to_wire_ns`).
            schema["properties"]["wire_to_wire_us"] = json!({"type": ["number", "null"]});
        }
        if self == Channel::Health {
            // Counter names vary per process: a map of name → value.
            schema["properties"]["counters"] =
                json!({"type": "object", "additionalProperties": {"type": "integer"}});
        }
        schema["title"] = json!(self.schema_name());
        Some(schema)
    }
}

/// A JSON schema that the given value (and every message of the same shape) satisfies.
fn schema_of(v: &Value) -> Value {
    match v {
        Value::Null => json!({"type": "null"}),
        Value::Bool(_) => json!({"type": "boolean"}),
        Value::Number(n) if n.is_f64() => json!({"type": "number"}),
        Value::Number(_) => json!({"type": "integer"}),
        Value::String(_) => json!({"type": "string"}),
        Value::Array(items) => {
            let item = items.first().map_or(json!({}), schema_of);
            json!({"type": "array", "items": item, "minItems": items.len(), "maxItems": items.len()})
        }
        Value::Object(fields) => {
            let props: Map<String, Value> = fields
                .iter()
                .map(|(k, v)| (k.clone(), schema_of(v)))
                .collect();
            json!({"type": "object", "properties": props})
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_channel_has_a_distinct_topic_and_an_object_schema() {
        let mut topics: Vec<String> = Channel::ALL.iter().map(|c| c.topic()).collect();
        topics.sort();
        topics.dedup();
        assert_eq!(topics.len(), Channel::ALL.len());
        for c in Channel::ALL {
            assert_eq!(Channel::from_topic(&c.topic()), Some(c));
            let Some(s) = c.schema() else {
                assert!(c.is_camera(), "{c:?}");
                continue;
            };
            assert_eq!(s["type"], "object", "{c:?}");
            assert!(s["properties"]["t_ns"].is_object(), "{c:?}");
        }
    }

    #[test]
    fn schema_types_follow_the_fields() {
        let s = Channel::MotorState.schema().unwrap();
        assert_eq!(s["properties"]["written_ns"]["type"], "integer");
        assert_eq!(s["properties"]["write_start_ns"]["type"], "integer");
        assert_eq!(s["properties"]["command_bytes"]["type"], "integer");
        assert_eq!(
            s["properties"]["wire_to_wire_us"]["type"],
            json!(["number", "null"])
        );
        assert_eq!(s["properties"]["joints"]["maxItems"], JOINTS);
        assert_eq!(
            s["properties"]["joints"]["items"]["properties"]["angle"]["type"],
            "number"
        );
        let t = Channel::Target.schema().unwrap();
        assert_eq!(t["properties"]["found"]["type"], "boolean");
        let h = Channel::Health.schema().unwrap();
        assert_eq!(h["properties"]["name"]["type"], "string");
        assert_eq!(
            h["properties"]["counters"]["additionalProperties"]["type"],
            "integer"
        );
    }

    #[test]
    fn messages_carry_names_for_enums_and_counters() {
        let cmd = EyeCommand {
            mode: Mode::VorOnly as u32,
            ..Default::default()
        };
        assert_eq!(
            Record::EyeCommand(cmd).to_json().unwrap()["mode_name"],
            "vor-only"
        );
        let h = gaze_common::health::Heartbeat::new("motor").beat(
            ProcState::Degraded,
            0,
            &[("stale", 3)],
        );
        let j = Record::Health(h).to_json().unwrap();
        assert_eq!(j["name"], "motor");
        assert_eq!(j["state_name"], "degraded");
        assert_eq!(j["counters"]["stale"], 3);
        let m = MotorState {
            t_ns: 1_000,
            write_start_ns: 2_000,
            written_ns: 151_000,
            bytes_written: 60,
            command_bytes: 50,
            ..Default::default()
        };
        let j = Record::MotorState(m).to_json().unwrap();
        assert_eq!(j["wire_to_wire_us"], 150.0);
        assert_eq!(j["write_start_ns"], 2_000);
        assert_eq!(
            (j["bytes_written"].as_u64(), j["command_bytes"].as_u64()),
            (Some(60), Some(50))
        );
        // Position reads only: no command reached the wire, so there is no latency to report.
        let reads_only = MotorState {
            command_bytes: 0,
            write_start_ns: 0,
            ..m
        };
        assert!(Record::MotorState(reads_only).to_json().unwrap()["wire_to_wire_us"].is_null());
        let held = MotorState {
            outcome: motor_outcome::STALE_HELD,
            ..m
        };
        assert!(Record::MotorState(held).to_json().unwrap()["wire_to_wire_us"].is_null());
    }

    /// What `Record::present` hands on, by topic.
    #[derive(Default)]
    struct Presented(Vec<(gaze_present::Topic, Vec<u8>, u64)>);

    impl Sink for Presented {
        type Error = std::convert::Infallible;
        fn wants(&self, _: gaze_present::Topic) -> bool {
            true
        }
        fn log(&mut self, t: gaze_present::Topic, m: &[u8], t_ns: u64) -> Result<(), Self::Error> {
            self.0.push((t, m.to_vec(), t_ns));
            Ok(())
        }
    }

    #[test]
    fn frames_are_no_json_but_foxglove_raw_images_on_the_cameras_topic() {
        use foxglove::Decode;
        let header = FrameHeader {
            seq: 4,
            t_ns: 2_500_000_001,
            ..FrameHeader::yuyv(2, 1)
        };
        let r = Record::Frame {
            eye: Eye::Right,
            header,
            pixels: vec![1, 2, 3, 4],
        };
        assert_eq!(r.to_json(), None);
        assert_eq!(r.channel(), Channel::CameraRight);
        let mut out = Presented::default();
        r.present(&mut Presenter::new(None), &mut out).unwrap();
        let [(topic, bytes, t_ns)] = &out.0[..] else {
            panic!("{} messages", out.0.len());
        };
        assert_eq!(topic.name(), Channel::CameraRight.topic());
        assert_eq!(*t_ns, header.t_ns);
        let img = foxglove::messages::RawImage::decode(&bytes[..]).unwrap();
        assert_eq!(
            (img.encoding.as_str(), &img.data[..]),
            ("yuyv", &[1, 2, 3, 4][..])
        );
        // A command is JSON and presents nothing beyond its mode.
        let cmd = Record::EyeCommand(EyeCommand::default());
        let mut out = Presented::default();
        cmd.present(&mut Presenter::new(None), &mut out).unwrap();
        assert_eq!(out.0.len(), 1);
        assert_eq!(out.0[0].0, gaze_present::Topic::Mode);
    }
}
