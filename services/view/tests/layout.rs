//! docs/foxglove-layout.json shows what gaze-view serves: every topic a panel names is one of the view's
//! channels, and every message path a plot, state panel or table reads resolves in that channel's messages
//! (in the recorder's JSON schema for its channels, in a message for the view's own), so a renamed field
//! or topic fails here rather than as an empty panel.

use foxglove::Context;
use gaze_common::health::Heartbeat;
use gaze_common::msg::{ActiveTracker, EyeCommand, MotorState, ProcState, TargetObs, Truth};
use gaze_present::metrics::{GazeError, HealthTable, Latency, ModeState};
use gaze_present::topics;
use gaze_recorder::channel::Channel;
use gaze_view::live::Channels;
use serde_json::Value;
use std::path::Path;

fn layout() -> Value {
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/foxglove-layout.json");
    serde_json::from_str(&std::fs::read_to_string(file).unwrap()).unwrap()
}

/// A message of each of the view's own JSON channels, every optional part filled in.
fn own_message(topic: &str) -> Option<Value> {
    Some(match topic {
        topics::GAZE_ERROR => json(&GazeError::of(&Truth::default())),
        topics::LATENCY => {
            let mut l = Latency::new(1_000_000_000);
            l.motor_state(&MotorState {
                t_ns: 1,
                written_ns: 2,
                command_bytes: 1,
                ..Default::default()
            });
            l.eye_command(&EyeCommand {
                t_ns: 1,
                published_ns: 2,
                ..Default::default()
            });
            l.target(&TargetObs::default());
            json(&l.summary(3))
        }
        topics::MODE => {
            let mut m = ModeState::default();
            m.eye_command(&EyeCommand::default());
            m.active_tracker(&ActiveTracker::default());
            json(&m.summary(1))
        }
        topics::HEALTH => {
            let mut h = HealthTable::default();
            h.heartbeat(&Heartbeat::new("fusion").beat(ProcState::Running, 0, &[]));
            json(&h.summary(1))
        }
        _ => return None,
    })
}

fn json(value: &impl serde::Serialize) -> Value {
    serde_json::to_value(value).unwrap()
}

/// `a.b[3].c` → [("a", None), ("b", Some(3)), ("c", None)].
fn segments(path: &str) -> Vec<(&str, Option<usize>)> {
    path.split('.')
        .map(|s| match s.split_once('[') {
            Some((name, index)) => (name, Some(index.trim_end_matches(']').parse().unwrap())),
            None => (s, None),
        })
        .collect()
}

/// Whether `path` names a field of messages of JSON schema `schema`.
fn in_schema(schema: &Value, path: &str) -> bool {
    let mut s = schema;
    for (name, index) in segments(path) {
        s = &s["properties"][name];
        if let Some(i) = index {
            if s["type"] != "array" || s["maxItems"].as_u64().is_some_and(|n| i as u64 >= n) {
                return false;
            }
            s = &s["items"];
        }
    }
    s.is_object() && !s.as_object().unwrap().is_empty()
}

/// Whether `path` names a value in `message`.
fn in_message(message: &Value, path: &str) -> bool {
    let mut m = message;
    for (name, index) in segments(path) {
        m = &m[name];
        if let Some(i) = index {
            m = &m[i];
        }
    }
    !m.is_null()
}

/// Every (topic, field path) a panel of `config` reads; a bare topic has the path "".
fn references(config: &Value) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut split = |p: &str| {
        let (topic, field) = p.split_once('.').unwrap_or((p, ""));
        out.push((topic.to_string(), field.to_string()));
    };
    if let Some(image) = config.get("imageMode") {
        split(image["imageTopic"].as_str().unwrap());
        for topic in image["annotations"].as_object().unwrap().keys() {
            split(topic);
        }
    }
    for p in config["paths"].as_array().into_iter().flatten() {
        split(p["value"].as_str().unwrap());
    }
    if let Some(p) = config.get("topicPath") {
        split(p.as_str().unwrap());
    }
    out
}

#[test]
fn every_panel_reads_a_channel_and_a_field_the_view_serves() {
    let ctx = Context::new();
    let _channels = Channels::new(&ctx).unwrap();
    let layout = layout();
    let panels = layout["configById"].as_object().unwrap();
    assert!(panels.keys().any(|k| k.starts_with("Image!")));
    assert!(panels.keys().any(|k| k.starts_with("Table!")));
    let mut read = 0;
    for (panel, config) in panels {
        let refs = references(config);
        assert!(!refs.is_empty(), "{panel} reads nothing");
        for (topic, field) in refs {
            assert!(
                ctx.get_channel_by_topic(&topic).is_some(),
                "{panel}: the view serves no {topic}"
            );
            if field.is_empty() {
                continue;
            }
            let found = match (Channel::from_topic(&topic), own_message(&topic)) {
                (Some(c), _) => c.schema().is_some_and(|s| in_schema(&s, &field)),
                (None, Some(m)) => in_message(&m, &field),
                (None, None) => panic!("{panel}: {topic} is not a JSON channel"),
            };
            assert!(found, "{panel}: {topic} has no field {field}");
            read += 1;
        }
    }
    assert!(read >= 10, "{read} fields");
    // Every panel of the configuration is placed in the layout tree.
    let tree = layout["layout"].to_string();
    for panel in panels.keys() {
        assert!(
            tree.contains(&format!("\"{panel}\"")),
            "{panel} is not placed"
        );
    }
}

#[test]
fn a_path_that_is_not_in_the_schema_or_message_is_caught() {
    let schema = Channel::MotorState.schema().unwrap();
    assert!(in_schema(&schema, "joints[8].angle"));
    assert!(!in_schema(&schema, "joints[9].angle"), "past maxItems");
    assert!(!in_schema(&schema, "joints[0].angel"));
    let error = own_message(topics::GAZE_ERROR).unwrap();
    assert!(in_message(&error, "gaze_error_deg[1]"));
    assert!(!in_message(&error, "gaze_error_deg[2]"));
    assert!(!in_message(&error, "worst_eye_deg"));
}
