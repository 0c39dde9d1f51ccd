//! The trackers on rendered frames with known truth (generous bounds; the benchmark measures the figures).

use gaze_common::geometry::Intrinsics;
use gaze_common::msg::FrameHeader;
use gaze_plant::render::{RenderConfig, Renderer, Scene};
use gaze_tracker::FrameError;
use gaze_tracker::tangent::roll_of_vertices;
use gaze_tracker::{Algo, Tracker};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

fn pose(y: f64, yaw: f64, pitch: f64, roll: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.0, y, 0.0),
        UnitQuaternion::from_rotation_matrix(
            &gaze_common::geometry::JointOrder::Zyx.compose([yaw, pitch, roll]),
        ),
    )
}

/// (pixel error, roll error rad or NaN, found, has_roll)
fn run(cfg: RenderConfig, algo: Algo, p: &Isometry3<f64>, scene: &Scene) -> (f64, f64, bool, bool) {
    let mut r = Renderer::new(cfg);
    let mut f = vec![0u8; r.frame_bytes()];
    r.render_yuyv(p, scene, &mut f).unwrap();
    let k = cfg.intrinsics;
    let t = Tracker::new(algo, k, 9);
    let obs = t.process(&r.frame_header(0, 0, 0), &f).unwrap();
    let tc = r.target_in_camera(p, scene);
    let px = k.direction_to_pixel(&tc.centre).unwrap();
    let roll = roll_of_vertices(&tc.centre, &tc.vertices);
    let e = ((obs.pixel[0] - px[0]).powi(2) + (obs.pixel[1] - px[1]).powi(2)).sqrt();
    (e, obs.direction[2] - roll, obs.found, obs.has_roll)
}

/// Poses and scenes across the field of view, with the default (uneven, noisy) light.
fn cases() -> Vec<(Isometry3<f64>, Scene)> {
    let mut v = Vec::new();
    for (i, p) in [
        pose(0.0, 0.0, 0.0, 0.0),
        pose(0.03, 0.12, -0.06, 0.1),
        pose(-0.04, -0.15, 0.08, -0.2),
    ]
    .into_iter()
    .enumerate()
    {
        for roll in [-0.4, 0.0, 0.25] {
            let s = Scene {
                centre_m: [0.02 * i as f64, -0.01 * i as f64],
                roll_rad: roll,
                ..Scene::default()
            };
            v.push((p, s));
        }
    }
    v
}

#[test]
fn both_trackers_find_the_target_well_under_a_pixel() {
    for cfg in [
        RenderConfig::default(),
        RenderConfig {
            intrinsics: Intrinsics::from_hfov(640, 480, 45f64.to_radians()),
            ..RenderConfig::default()
        },
    ] {
        for algo in Algo::ALL {
            for (p, s) in cases() {
                let (e, er, found, has_roll) = run(cfg, algo, &p, &s);
                assert!(found, "{algo:?} {p:?} {s:?}");
                assert!(e < 0.5, "{algo:?}: {e} px off");
                assert_eq!(has_roll, algo == Algo::Triangle);
                if has_roll {
                    assert!(
                        er.abs() < 2f64.to_radians(),
                        "roll off by {}°",
                        er.to_degrees()
                    );
                }
            }
        }
    }
}

#[test]
fn no_target_in_view_is_not_found() {
    let hidden = Scene {
        visible: false,
        ..Scene::default()
    };
    // Turned far enough that the whole target is out of the image.
    let away = pose(0.0, 0.6, 0.0, 0.0);
    for algo in Algo::ALL {
        for (p, s) in [(pose(0.0, 0.0, 0.0, 0.0), hidden), (away, Scene::default())] {
            let (_, _, found, has_roll) = run(RenderConfig::default(), algo, &p, &s);
            assert!(!found && !has_roll, "{algo:?} {p:?}");
        }
    }
}

#[test]
fn a_dot_cut_by_the_image_border_is_not_a_guess() {
    // Yaw so that the dot's centre lands right on the left image edge (u = 0).
    let k = RenderConfig::default().intrinsics;
    let yaw = -(k.cx / k.fx).atan();
    for algo in Algo::ALL {
        let (_, _, found, _) = run(
            RenderConfig::default(),
            algo,
            &pose(0.0, yaw, 0.0, 0.0),
            &Scene::default(),
        );
        assert!(!found, "{algo:?}");
    }
}

#[test]
fn roll_has_the_right_sign_and_size() {
    let cfg = RenderConfig::default();
    let t = Tracker::new(Algo::Triangle, cfg.intrinsics, 2);
    let mut r = Renderer::new(cfg);
    let mut f = vec![0u8; r.frame_bytes()];
    let mut roll_of = |p: Isometry3<f64>, s: Scene| {
        r.render_yuyv(&p, &s, &mut f).unwrap();
        let obs = t.process(&r.frame_header(0, 0, 0), &f).unwrap();
        assert!(obs.has_roll);
        obs.direction[2]
    };
    // The target rolled by +0.3 rad about the forward axis (vertex turning towards −y, i.e. to the right).
    let got = roll_of(
        pose(0.0, 0.0, 0.0, 0.0),
        Scene {
            roll_rad: 0.3,
            ..Scene::default()
        },
    );
    assert!((got - 0.3).abs() < 1f64.to_radians(), "{got}");
    // The camera rolled by +0.2 sees an upright target rolled the other way.
    let got = roll_of(pose(0.0, 0.0, 0.0, 0.2), Scene::default());
    assert!((got + 0.2).abs() < 1f64.to_radians(), "{got}");
    // Yaw and pitch together do not fake a roll.
    let got = roll_of(pose(0.0, 0.15, 0.1, 0.0), Scene::default());
    assert!(got.abs() < 1f64.to_radians(), "{got}");
}

#[test]
fn direction_matches_the_pixel_through_the_intrinsics() {
    let cfg = RenderConfig::default();
    let t = Tracker::new(Algo::Centroid, cfg.intrinsics, 1);
    let mut r = Renderer::new(cfg);
    let mut f = vec![0u8; r.frame_bytes()];
    // The target 5 cm left of and 3 cm above the camera's axis at 1 m: yaw ≈ +0.05, pitch ≈ −0.03.
    let s = Scene {
        centre_m: [0.05, 0.03],
        ..Scene::default()
    };
    r.render_yuyv(&Isometry3::identity(), &s, &mut f).unwrap();
    let obs = t.process(&r.frame_header(0, 0, 0), &f).unwrap();
    assert!(
        (obs.direction[0] - 0.05f64.atan()).abs() < 2e-3,
        "{:?}",
        obs.direction
    );
    assert!(
        (obs.direction[1] + (0.03f64 / 0.05f64.hypot(1.0)).atan()).abs() < 2e-3,
        "{:?}",
        obs.direction
    );
    assert!(obs.confidence > 0.5 && obs.confidence <= 1.0);
    assert_eq!(obs.tracker_id, 1);
}

#[test]
fn frames_of_the_wrong_size_or_format_are_rejected() {
    let cfg = RenderConfig::default();
    let mut r = Renderer::new(cfg);
    let mut f = vec![0u8; r.frame_bytes()];
    r.render_yuyv(&Isometry3::identity(), &Scene::default(), &mut f)
        .unwrap();
    let t = Tracker::new(Algo::Triangle, cfg.intrinsics.scaled(640, 480), 2);
    assert!(matches!(
        t.process(&r.frame_header(0, 0, 0), &f),
        Err(FrameError::Size { .. })
    ));
    let t = Tracker::new(Algo::Triangle, cfg.intrinsics, 2);
    let mjpg = FrameHeader {
        fourcc: gaze_common::msg::FOURCC_MJPG,
        ..r.frame_header(0, 0, 0)
    };
    assert!(matches!(t.process(&mjpg, &f), Err(FrameError::Format(_))));
    assert!(matches!(
        t.process(&r.frame_header(0, 0, 0), &f[..1000]),
        Err(FrameError::Truncated { .. })
    ));
}
