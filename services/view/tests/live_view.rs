//! gaze-view with the simulated set (issue 18, items 3 and 5): config/sim.toml with its optional view entry
//! switched on, under the real supervisor, and a WebSocket client written here (tungstenite and the
//! Foxglove WebSocket protocol v1 as its spec words it, not the server's own code) that subscribes and
//! decodes a camera image, an observation's annotations, the transforms and the metrics.
//!
//! A second client subscribes to both cameras and then reads nothing: the view goes on serving the first
//! client and the set goes on commanding the eyes while it has handed the stalled client's queue far more
//! frames than a queue and a socket hold. Every step waits for a count the processes report, never for a
//! time; the deadlines are generous bounds.

use foxglove::Decode;
use foxglove::messages::{FrameTransforms, ImageAnnotations, RawImage};
use gaze_common::bus::{Bus, Sub};
use gaze_common::msg::Health;
use gaze_common::topics::HEALTH;
use gaze_common::topics::heartbeat::motor;
use gaze_present::topics;
use gaze_recorder::channel::Channel;
use gaze_test_support::live_set::{LiveSet, SIM_SET_PROCESSES, repo_root};
use gaze_view::live::heartbeat;
use serde_json::{Value, json};
use std::collections::HashMap;
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use tungstenite::client::IntoClientRequest;
use tungstenite::{Message, WebSocket};

/// The subprotocol of the Foxglove WebSocket protocol v1 that the `foxglove` crate's server speaks: the
/// same protocol as `foxglove.websocket.v1` under the SDK's name (the server refuses the old name).
const SUBPROTOCOL: &str = "foxglove.sdk.v1";
/// `MessageData`: opcode, subscription id (u32 LE), log time (u64 LE), payload.
const MESSAGE_DATA: u8 = 0x01;

const LONG: Duration = Duration::from_secs(90);

/// config/view.toml on a free port (0) and the smallest backlog; written into `dir`.
fn view_config(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(repo_root().join("config/view.toml")).unwrap();
    let edited = text
        .replace("\nport = 8765\n", "\nport = 0\n")
        .replace("\nbacklog = 256\n", "\nbacklog = 16\n");
    assert_eq!(
        edited.matches("port = 0").count(),
        1,
        "view.toml changed shape"
    );
    assert_eq!(
        edited.matches("backlog = 16").count(),
        1,
        "view.toml changed shape"
    );
    let path = dir.join("view.toml");
    std::fs::write(&path, edited).unwrap();
    path
}

/// config/sim.toml with its view entry uncommented (the `#[[process]]` block), the view on `view_config`,
/// and `${CONFIG_DIR}` the repository's config; written into `dir`.
fn set_file(dir: &Path, view_config: &Path) -> PathBuf {
    let config = repo_root().join("config").canonicalize().unwrap();
    let sim = std::fs::read_to_string(config.join("sim.toml")).unwrap();
    let mut in_view = false;
    let mut uncommented = 0;
    let lines: Vec<String> = sim
        .lines()
        .map(|l| {
            in_view =
                l == "#[[process]]" || (in_view && l.starts_with('#') && !l.starts_with("# "));
            let l = if in_view {
                uncommented += 1;
                &l[1..]
            } else {
                l
            };
            l.replace("${CONFIG_DIR}/view.toml", view_config.to_str().unwrap())
                .replace("${CONFIG_DIR}", config.to_str().unwrap())
        })
        .collect();
    assert_eq!(uncommented, 5, "sim.toml's view entry changed shape");
    let path = dir.join("set.toml");
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    path
}

/// The view's heartbeat that satisfies `ok`, within `LONG`.
fn view_beat(health: &Sub<Health>, ok: impl Fn(&Health) -> bool) -> Health {
    let deadline = Instant::now() + LONG;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        assert!(!left.is_zero(), "no such heartbeat from the view");
        if let Some(h) = health.receive_timeout(left).unwrap()
            && h.name.as_str() == gaze_view::live::PROCESS
            && ok(&h)
        {
            return h;
        }
    }
}

/// A Foxglove WebSocket client: the channels the server advertised, by topic, and the subscriptions made.
struct Client {
    ws: WebSocket<TcpStream>,
    server_info: Value,
    channels: HashMap<String, Value>,
    subscriptions: HashMap<u32, String>,
}

enum Received {
    Text(Value),
    Data {
        topic: String,
        log_time: u64,
        payload: Vec<u8>,
    },
}

impl Client {
    /// Connects and reads advertisements until every topic of `wanted` is advertised.
    fn connect(port: u16, wanted: &[&str]) -> Self {
        let stream = TcpStream::connect(("127.0.0.1", port)).unwrap();
        stream
            .set_read_timeout(Some(Duration::from_millis(500)))
            .unwrap();
        let mut request = format!("ws://127.0.0.1:{port}")
            .into_client_request()
            .unwrap();
        request
            .headers_mut()
            .insert("Sec-WebSocket-Protocol", SUBPROTOCOL.parse().unwrap());
        let (ws, response) = tungstenite::client(request, stream).unwrap();
        assert_eq!(
            response.headers()["Sec-WebSocket-Protocol"],
            SUBPROTOCOL,
            "the server agreed to the subprotocol"
        );
        let mut client = Self {
            ws,
            server_info: Value::Null,
            channels: HashMap::new(),
            subscriptions: HashMap::new(),
        };
        let deadline = Instant::now() + LONG;
        while client.server_info.is_null()
            || !wanted.iter().all(|t| client.channels.contains_key(*t))
        {
            if let Received::Text(v) = client.next(deadline)
                && v["op"] == "serverInfo"
            {
                client.server_info = v;
            }
        }
        client
    }

    /// The next message within `deadline`.
    fn next(&mut self, deadline: Instant) -> Received {
        loop {
            assert!(Instant::now() < deadline, "nothing from the server in time");
            if let Some(r) = self.poll() {
                return r;
            }
        }
    }

    /// The next message, or `None` if none came within the socket's read timeout; advertisements are taken
    /// into `channels` on the way.
    fn poll(&mut self) -> Option<Received> {
        let msg = match self.ws.read() {
            Ok(m) => m,
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return None;
            }
            Err(e) => panic!("websocket: {e}"),
        };
        match msg {
            Message::Text(t) => {
                let v: Value = serde_json::from_str(t.as_str()).unwrap();
                if v["op"] == "advertise" {
                    for c in v["channels"].as_array().unwrap() {
                        let topic = c["topic"].as_str().unwrap().to_string();
                        self.channels.insert(topic, c.clone());
                    }
                }
                Some(Received::Text(v))
            }
            Message::Binary(b) => {
                assert_eq!(b[0], MESSAGE_DATA, "only message data is binary here");
                let id = u32::from_le_bytes(b[1..5].try_into().unwrap());
                let log_time = u64::from_le_bytes(b[5..13].try_into().unwrap());
                Some(Received::Data {
                    topic: self.subscriptions[&id].clone(),
                    log_time,
                    payload: b[13..].to_vec(),
                })
            }
            _ => None,
        }
    }

    fn subscribe(&mut self, topics: &[&str]) {
        let first = self.subscriptions.len() as u32;
        let subs: Vec<Value> = topics
            .iter()
            .enumerate()
            .map(|(i, t)| {
                let id = first + i as u32;
                self.subscriptions.insert(id, t.to_string());
                json!({"id": id, "channelId": self.channels[*t]["id"]})
            })
            .collect();
        let msg = json!({"op": "subscribe", "subscriptions": subs});
        self.ws.send(Message::text(msg.to_string())).unwrap();
    }

    /// Reads until `accept` has taken a message of each of `topics` (it returns true when the message is the
    /// one wanted), within `LONG`.
    fn take_each(&mut self, topics: &[&str], mut accept: impl FnMut(&str, u64, &[u8]) -> bool) {
        let mut missing: Vec<&str> = topics.to_vec();
        let deadline = Instant::now() + LONG;
        while !missing.is_empty() {
            if let Received::Data {
                topic,
                log_time,
                payload,
            } = self.next(deadline)
                && missing.contains(&topic.as_str())
                && accept(&topic, log_time, &payload)
            {
                missing.retain(|t| *t != topic);
            }
        }
    }
}

fn json_of(payload: &[u8]) -> Value {
    serde_json::from_slice(payload).unwrap()
}

#[test]
fn a_foxglove_client_sees_the_set_live_and_a_stalled_client_stalls_nothing() {
    let dir = std::env::temp_dir().join(format!("gaze-view-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let set_path = set_file(&dir, &view_config(&dir));
    let set = LiveSet::spawn("view", &set_path, &[]);
    set.wait_all_running(SIM_SET_PROCESSES + 1);
    let bus = Bus::open(&set.inst, "test").unwrap();
    let health = bus.subscriber(&HEALTH).unwrap();
    let port = view_beat(&health, |h| h.counter(heartbeat::PORT).unwrap_or(0) > 0)
        .counter(heartbeat::PORT)
        .unwrap() as u16;

    let left_image = Channel::CameraLeft.topic();
    let left_annotations = topics::annotations(gaze_common::msg::Eye::Left);
    let motor_state = Channel::MotorState.topic();
    let wanted = [
        left_image.as_str(),
        left_annotations.as_str(),
        topics::TRANSFORMS,
        topics::GAZE_ERROR,
        topics::HEALTH,
        motor_state.as_str(),
    ];
    let mut client = Client::connect(port, &wanted);

    // A read-only server: no client publishing, services, parameters or assets (docs/security.md).
    assert_eq!(
        client.server_info["capabilities"],
        json!([]),
        "{}",
        client.server_info
    );
    // Well-known schemas where Foxglove has one; the recorder's own channels as the recorder writes them.
    let schema = |t: &str| {
        client.channels[t]["schemaName"]
            .as_str()
            .unwrap()
            .to_string()
    };
    assert_eq!(schema(&left_image), "foxglove.RawImage");
    assert_eq!(schema(&left_annotations), "foxglove.ImageAnnotations");
    assert_eq!(schema(topics::TRANSFORMS), "foxglove.FrameTransforms");
    let recorded = &client.channels[&motor_state];
    assert_eq!(
        (
            &recorded["encoding"],
            &recorded["schemaName"],
            &recorded["schemaEncoding"]
        ),
        (
            &json!("json"),
            &json!("gaze.MotorState"),
            &json!("jsonschema")
        )
    );
    let schema_json: Value = serde_json::from_str(recorded["schema"].as_str().unwrap()).unwrap();
    assert_eq!(
        schema_json,
        Channel::MotorState.schema().unwrap(),
        "the recording's schema"
    );

    client.subscribe(&wanted);
    let mut image_times = Vec::new();
    client.take_each(&wanted, |topic, log_time, payload| match topic {
        t if t == left_image => {
            let img = RawImage::decode(payload).unwrap();
            assert_eq!(
                (img.width, img.height, img.encoding.as_str()),
                (320, 240, "yuyv")
            );
            assert_eq!(img.data.len(), (img.step * img.height) as usize);
            assert_eq!(img.timestamp.unwrap().total_nanos(), log_time);
            image_times.push(log_time);
            // A rendered scene, not a blank frame: the luma (every other byte) varies.
            let luma: Vec<u8> = img.data.iter().step_by(2).copied().collect();
            luma.iter().max() > luma.iter().min()
        }
        t if t == left_annotations => {
            let a = ImageAnnotations::decode(payload).unwrap();
            // The target found: the estimate's circle, inside the 320×240 image.
            let Some(c) = a.circles.first() else {
                return false;
            };
            let p = c.position.unwrap();
            assert!(
                (0.0..=320.0).contains(&p.x) && (0.0..=240.0).contains(&p.y),
                "{p:?}"
            );
            assert_eq!(a.timestamp.unwrap().total_nanos(), log_time);
            true
        }
        topics::TRANSFORMS => {
            let tf = FrameTransforms::decode(payload).unwrap();
            let children: Vec<_> = tf
                .transforms
                .iter()
                .map(|t| t.child_frame_id.as_str())
                .collect();
            assert_eq!(children, ["head", "eye_left", "eye_right"]);
            true
        }
        topics::GAZE_ERROR => {
            let g = json_of(payload);
            let e: Vec<f64> = g["gaze_error_deg"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            assert!(e.iter().all(|v| v.is_finite() && *v >= 0.0), "{g}");
            assert_eq!(g["worse_eye_deg"].as_f64().unwrap(), e[0].max(e[1]));
            assert_eq!(g["t_ns"].as_u64(), Some(log_time));
            true
        }
        topics::HEALTH => {
            let rows = json_of(payload)["processes"].as_array().unwrap().clone();
            let state = |name: &str| {
                rows.iter()
                    .find(|r| r["name"] == name)
                    .map(|r| r["state"].clone())
            };
            // Every heartbeat name of the set, once each has been heard.
            state("view") == Some(json!("running"))
                && ["supervisor", "sim", "imu", "motor", "fusion", "recorder"]
                    .iter()
                    .all(|n| state(n).is_some())
        }
        t if t == motor_state => {
            let m = json_of(payload);
            assert_eq!(m["joints"].as_array().unwrap().len(), 9);
            true
        }
        other => panic!("not subscribed: {other}"),
    });

    // A client that subscribes to both cameras and reads nothing, while the first one reads on.
    let mut stalled = Client::connect(port, &[left_image.as_str()]);
    let right_image = Channel::CameraRight.topic();
    stalled.subscribe(&[left_image.as_str(), right_image.as_str()]);
    let stop = Arc::new(AtomicBool::new(false));
    let reader = {
        let (stop, left_image) = (Arc::clone(&stop), left_image.clone());
        let newest = *image_times.last().unwrap();
        std::thread::spawn(move || {
            let mut fresh_images = 0;
            while !stop.load(Ordering::Relaxed) {
                if let Some(Received::Data {
                    topic, log_time, ..
                }) = client.poll()
                    && topic == left_image
                    && log_time > newest
                {
                    fresh_images += 1;
                }
            }
            (client, fresh_images)
        })
    };
    let served_before = view_beat(&health, |_| true)
        .counter(heartbeat::FRAMES_SERVED)
        .unwrap();
    let commands_before = motor_commands(&health);
    // 300 frames (45 MB at 150 kB) past the stalled client's 16-message queue and any socket buffer (a few
    // MB): the view keeps serving, and fusion keeps commanding the eyes through gaze-motor.
    view_beat(&health, |h| {
        h.counter(heartbeat::FRAMES_SERVED)
            .is_some_and(|n| n >= served_before + 300)
    });
    assert!(motor_commands(&health) > commands_before + 60);
    stop.store(true, Ordering::Relaxed);
    let (client, fresh_images) = reader.join().unwrap();
    assert!(
        fresh_images >= 10,
        "the reading client got {fresh_images} new images meanwhile"
    );
    // The stalled one lost its oldest frames, not its connection: it gets frames when it reads again.
    stalled.take_each(&[left_image.as_str(), right_image.as_str()], |_, _, p| {
        RawImage::decode(p).is_ok()
    });
    drop((client, stalled, health, bus));
    set.shut_down_clean();
    let _ = std::fs::remove_dir_all(&dir);
}

/// gaze-motor's count of commands, from its next heartbeat.
fn motor_commands(health: &Sub<Health>) -> u64 {
    let deadline = Instant::now() + LONG;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        assert!(!left.is_zero(), "no heartbeat from gaze-motor");
        if let Some(h) = health.receive_timeout(left).unwrap()
            && h.name.as_str() == "motor"
            && let Some(n) = h.counter(motor::COMMANDS)
        {
            return n;
        }
    }
}
