//! Across processes: rendered camera frames published on the real frame services → the real gaze-tracker
//! binary → `TargetObs` on `target`; wrong frames counted in its heartbeat; SIGTERM stops it cleanly.

use gaze_common::bus::{Bus, Instance};
use gaze_common::clock::now_ns;
use gaze_common::msg::{Eye, FrameHeader, MotorState, TargetObs};
use gaze_common::topics::heartbeat::tracker;
use gaze_common::topics::{HEALTH, MOTOR_STATE, TARGET};
use gaze_plant::render::{RenderConfig, Renderer, Scene};
use gaze_test_support::{ChildGuard, ScratchInstance, binary};
use nalgebra::Isometry3;
use std::process::Command;
use std::time::{Duration, Instant};

fn instance() -> ScratchInstance {
    ScratchInstance::new("trk").unwrap()
}

fn start_tracker(inst: &Instance, algo: &str) -> ChildGuard {
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/tracker.toml");
    ChildGuard::new(
        Command::new(binary("gaze-tracker"))
            .args(["--algo", algo, "--config", config])
            .env("GAZE_INSTANCE", inst.name())
            .spawn()
            .expect("start gaze-tracker"),
    )
}

#[test]
fn rendered_frames_become_observations_with_roll_and_depth() {
    let inst = instance();
    let mut child = start_tracker(&inst, "triangle");
    let bus = Bus::open(&inst, "test").unwrap();
    let mut renderer = Renderer::new(RenderConfig::default());
    let cams = Eye::BOTH.map(|e| bus.frame_publisher(e, renderer.frame_bytes()).unwrap());
    let motor = bus.publisher(&MOTOR_STATE).unwrap();
    let target = bus.subscriber(&TARGET).unwrap();
    let health = bus.subscriber(&HEALTH).unwrap();

    // Eyes 7 cm apart, looking straight ahead (all joints at 0); the target rolled by 0.2 rad, 1 m ahead.
    let scene = Scene {
        roll_rad: 0.2,
        ..Scene::default()
    };
    let poses = [
        Isometry3::translation(0.0, 0.035, 0.0),
        Isometry3::translation(0.0, -0.035, 0.0),
    ];
    let mut frames = poses.map(|p| {
        let mut f = vec![0u8; renderer.frame_bytes()];
        renderer.render_yuyv(&p, &scene, &mut f).unwrap();
        f
    });
    let expected_px = poses.map(|p| {
        let t = renderer.target_in_camera(&p, &scene);
        renderer
            .config()
            .intrinsics
            .direction_to_pixel(&t.centre)
            .unwrap()
    });

    let deadline = Instant::now() + Duration::from_secs(20);
    let mut seen: [Option<TargetObs>; 2] = [None, None];
    let mut seq = 0;
    // Depth comes on the observation that completes a pair (here the right eye's: left frames go first).
    let mut depth = None;
    while seen.iter().any(|s| s.is_none()) || depth.is_none() {
        assert!(
            Instant::now() < deadline,
            "no observations with depth: {seen:?}"
        );
        motor.send(MotorState::default()).unwrap();
        seq += 1;
        let t = now_ns();
        for (e, eye) in Eye::BOTH.into_iter().enumerate() {
            let f = &mut frames[e];
            cams[e]
                .send_with(renderer.frame_header(eye.index() as u32, seq, t), |buf| {
                    buf.copy_from_slice(f)
                })
                .unwrap();
        }
        let until = Instant::now() + Duration::from_millis(60);
        while let Some(obs) = target
            .receive_timeout(until.saturating_duration_since(Instant::now()))
            .unwrap()
        {
            let eye = obs.camera as usize;
            assert!(eye < 2);
            seen[eye] = Some(obs);
            if obs.depth_m > 0.0 {
                depth = Some(obs.depth_m);
            }
        }
    }
    for (e, obs) in seen.iter().enumerate() {
        let obs = obs.unwrap();
        assert!(obs.found && obs.has_roll, "{obs:?}");
        assert_eq!(obs.tracker_id, 2, "triangle's default id");
        assert!(obs.t_ns > 0 && obs.frame_seq > 0 && obs.seq > 0);
        let err = (obs.pixel[0] - expected_px[e][0]).hypot(obs.pixel[1] - expected_px[e][1]);
        assert!(err < 0.5, "eye {e}: {err} px");
        assert!(
            (obs.direction[2] - 0.2).abs() < 2f64.to_radians(),
            "{obs:?}"
        );
    }
    let depth = depth.unwrap();
    assert!((depth - 1.0).abs() < 0.1, "depth {depth}");

    // A frame of the wrong size and one of the wrong format: both rejected and counted.
    let small = FrameHeader {
        width: 160,
        height: 120,
        stride: 320,
        bytes_used: 160 * 120 * 2,
        ..renderer.frame_header(Eye::Left.index() as u32, seq + 1, now_ns())
    };
    cams[0].send_with(small, |buf| buf.fill(128)).unwrap();
    let mjpg = FrameHeader {
        fourcc: gaze_common::msg::FOURCC_MJPG,
        ..renderer.frame_header(Eye::Left.index() as u32, seq + 2, now_ns())
    };
    cams[0].send_with(mjpg, |buf| buf.fill(0)).unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        assert!(
            Instant::now() < deadline,
            "no heartbeat counting both rejections"
        );
        let Some(h) = health.receive_timeout(Duration::from_millis(200)).unwrap() else {
            continue;
        };
        if h.name.as_str().starts_with("tracker-triangle")
            && h.counter(tracker::BAD_SIZE) == Some(1)
            && h.counter(tracker::BAD_FORMAT) == Some(1)
        {
            assert_eq!(h.counter(tracker::REJECTED), Some(2));
            break;
        }
    }

    // SIGTERM: a clean exit, code 0.
    let status = child
        .terminate(Duration::from_secs(10))
        .expect("tracker did not stop on SIGTERM");
    assert!(status.success(), "{status:?}");
    // Nothing of the instance is left behind once both sides are gone.
    drop((cams, motor, target, health, bus));
    let left = gaze_common::bus::leftover_resources(&inst);
    assert!(left.is_empty(), "{left:?}");
}
