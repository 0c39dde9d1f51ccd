//! What gets recorded: one MCAP channel per bus service, each message as JSON with a `jsonschema` schema.
//!
//! JSON + jsonschema is the MCAP encoding that Foxglove, Lichtblick and PlotJuggler all read without a
//! plugin. Each schema is derived from the JSON of a representative message, so a schema cannot drift
//! from what `Record::to_json` writes. Non-finite floats (a NaN from a faulty IMU) are written as `null`:
//! JSON has no NaN.
//!
//! Camera frames go on `foxglove.RawImage` channels (JSON, pixels base64): Foxglove's Image panel decodes
//! `yuyv` RawImages itself, so the frames show as pictures, not as a byte dump; the alternative,
//! CompressedImage, would mean encoding JPEG on the recorder.

use base64::Engine;
use gaze_common::msg::*;
use gaze_common::topics::{CAMERA, Message};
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

            /// The schema name viewers key on.
            pub fn schema_name(self) -> &'static str {
                match self {
                    $(Channel::$variant => <$ty as Message>::SCHEMA,)*
                    Channel::CameraLeft | Channel::CameraRight => "foxglove.RawImage",
                }
            }

            /// The JSON of a default message (`None` for the cameras), from which the schema is derived.
            fn example(self) -> Option<Value> {
                match self {
                    $(Channel::$variant => Some(Record::$variant($ty::default()).to_json()),)*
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

            /// The message's JSON (its serde form; a non-finite float becomes `null`), or a frame's
            /// `foxglove.RawImage`.
            pub fn to_json(&self) -> Value {
                match self {
                    $(Record::$variant(m) => serde_json::to_value(m).expect("messages serialize to JSON"),)*
                    Record::Frame { eye, header, pixels } => raw_image_json(*eye, header, pixels),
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

    /// The JSON schema of this channel's messages.
    pub fn schema(self) -> Value {
        let Some(example) = self.example() else {
            return raw_image_schema();
        };
        let mut schema = schema_of(&example);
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
        schema
    }
}

/// The `foxglove.RawImage` encoding of a V4L2 fourcc, if the viewer can show it.
pub fn raw_image_encoding(fourcc: u32) -> Option<&'static str> {
    match &fourcc.to_le_bytes() {
        b"YUYV" => Some("yuyv"),
        b"UYVY" => Some("uyvy"),
        b"RGB3" => Some("rgb8"),
        b"BGR3" => Some("bgr8"),
        b"GREY" => Some("mono8"),
        _ => None,
    }
}

fn raw_image_json(eye: Eye, h: &FrameHeader, pixels: &[u8]) -> Value {
    json!({
        "timestamp": {"sec": h.t_ns / 1_000_000_000, "nsec": h.t_ns % 1_000_000_000},
        "frame_id": CAMERA[eye.index()].name,
        "width": h.width,
        "height": h.height,
        "encoding": raw_image_encoding(h.fourcc).unwrap_or("unknown"),
        "step": h.stride,
        "data": base64::engine::general_purpose::STANDARD.encode(pixels),
    })
}

/// Foxglove's published JSON schema for `foxglove.RawImage`.
fn raw_image_schema() -> Value {
    json!({
        "title": "foxglove.RawImage",
        "description": "A raw image",
        "type": "object",
        "properties": {
            "timestamp": {
                "type": "object", "title": "time",
                "properties": {"sec": {"type": "integer", "minimum": 0},
                               "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}
            },
            "frame_id": {"type": "string"},
            "width": {"type": "integer", "minimum": 0},
            "height": {"type": "integer", "minimum": 0},
            "encoding": {"type": "string"},
            "step": {"type": "integer", "minimum": 0},
            "data": {"type": "string", "contentEncoding": "base64"}
        }
    })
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
            let s = c.schema();
            assert_eq!(s["type"], "object", "{c:?}");
            assert!(
                s["properties"]["t_ns"].is_object() || c.is_camera(),
                "{c:?}"
            );
        }
    }

    #[test]
    fn schema_types_follow_the_fields() {
        let s = Channel::MotorState.schema();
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
        let t = Channel::Target.schema();
        assert_eq!(t["properties"]["found"]["type"], "boolean");
        let h = Channel::Health.schema();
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
        assert_eq!(Record::EyeCommand(cmd).to_json()["mode_name"], "vor-only");
        let h = gaze_common::health::Heartbeat::new("motor").beat(
            ProcState::Degraded,
            0,
            &[("stale", 3)],
        );
        let j = Record::Health(h).to_json();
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
        let j = Record::MotorState(m).to_json();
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
        assert!(Record::MotorState(reads_only).to_json()["wire_to_wire_us"].is_null());
        let held = MotorState {
            outcome: motor_outcome::STALE_HELD,
            ..m
        };
        assert!(Record::MotorState(held).to_json()["wire_to_wire_us"].is_null());
    }

    #[test]
    fn frames_are_foxglove_raw_images() {
        let header = FrameHeader {
            seq: 4,
            t_ns: 2_500_000_001,
            width: 2,
            height: 1,
            stride: 4,
            fourcc: FOURCC_YUYV,
            bytes_used: 4,
            ..Default::default()
        };
        let r = Record::Frame {
            eye: Eye::Right,
            header,
            pixels: vec![1, 2, 3, 4],
        };
        let j = r.to_json();
        assert_eq!(j["encoding"], "yuyv");
        assert_eq!(j["timestamp"]["sec"], 2);
        assert_eq!(j["timestamp"]["nsec"], 500_000_001);
        assert_eq!(j["data"], "AQIDBA==");
        assert_eq!(r.channel(), Channel::CameraRight);
        assert_eq!(raw_image_encoding(FOURCC_MJPG), None);
    }
}
