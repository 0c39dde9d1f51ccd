//! The experiments' target changes offline: the target hidden (config/experiments/occlusion.toml), stepping
//! sideways (target-jump.toml) and stepping nearer (a depth step), through the plant, the cameras' model and
//! the law. The figures themselves are measured by `scripts/gaze experiment NAME` (metrics.json's
//! `target_changes`); these tests bound what must hold whatever the tuning.

use gaze_common::config::load;
use gaze_common::geometry::{Vec3, to_wxyz};
use gaze_common::msg::{
    EYE_JOINT_BASE, Eye, ImuSample, Mode, MotorState, TargetObs, Truth, imu_flags, joint_status,
};
use gaze_eval::metrics::{self, TargetEvent};
use gaze_fusion::{Fusion, FusionConfig, Scheme};
use gaze_lab::runner::{RunOptions, metrics_spec, observation_model, run};
use gaze_plant::camera::{ObservationModel, View, Vision};
use gaze_plant::experiment::{Experiment, TargetChange};
use gaze_plant::imu::ImuModel;
use gaze_plant::stimulus::Stimulus;
use gaze_plant::{Plant, PlantConfig, from_ns, rest_midpoint, to_ns};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::Path;

fn configs(name: &str) -> (PlantConfig, FusionConfig, Experiment) {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    (
        load(&d.join("plant.toml")).unwrap(),
        load(&d.join("fusion.toml")).unwrap(),
        load(&d.join("experiments").join(format!("{name}.toml"))).unwrap(),
    )
}

fn options(duration_s: f64) -> RunOptions {
    RunOptions {
        freq_hz: 0.25,
        amplitude_scale: 1.0,
        duration_s,
        seed: 1,
        imu_rate_hz: None,
        truth_period_s: 0.005,
    }
}

/// The worse eye's gaze error, deg.
fn error_deg(t: &Truth) -> f64 {
    t.gaze_error[0].max(t.gaze_error[1]).to_degrees()
}

fn rms_between(truth: &[Truth], from: f64, to: f64) -> f64 {
    let v: Vec<f64> = truth
        .iter()
        .filter(|t| t.sim_time_s >= from && t.sim_time_s < to)
        .map(error_deg)
        .collect();
    (v.iter().map(|e| e * e).sum::<f64>() / v.len() as f64).sqrt()
}

/// The plant of the occlusion experiment, the IMU and camera models and the law, stepped sample by sample
/// (the runner's plant and law without its bus timing, so the law's mode after each sample can be read):
/// the law goes VOR-only once the hidden target has gone unfound for `lost_after_frames` frames, and back
/// to full with the first frame that finds it again.
#[test]
fn the_hidden_target_takes_the_law_to_vor_only_and_its_return_back_to_full() {
    let (p, f, e) = configs("occlusion");
    let [hidden] = &e.target_change[..] else {
        panic!("{:?}", e.target_change)
    };
    let (from, until) = (hidden.at_s, hidden.visible_again_s());
    let stimulus = Stimulus::new(&e.stimulus, e.freq_hz, 1.0, e.settle_s, e.ramp_s, 25.0);
    let mut plant =
        Plant::new(p.clone(), stimulus, e.target_distance_m).with_target_changes(&e.target_change);
    let mut imu = ImuModel::new(p.imu.clone(), ChaCha8Rng::seed_from_u64(1));
    let mut vision = observation_model(&p, 1);
    let mut fusion = Fusion::new(&f, Scheme::Best);
    let dt = imu.period_s();
    let frame = 1.0 / p.camera.fps;
    let per_frame = (frame / dt).round() as u64;
    let (mut modes, mut found) = (Vec::new(), Vec::new());
    for k in 1..=(25.0 / dt) as u64 {
        let t = k as f64 * dt;
        plant.advance_to(t);
        let mut st = MotorState::default();
        for (eye, base) in EYE_JOINT_BASE.iter().enumerate() {
            for (j, angle) in plant.encoder_angles(eye).into_iter().enumerate() {
                let js = &mut st.joints[base + j];
                (js.angle, js.read_ns) = (angle, to_ns(t));
                js.status = joint_status::ENABLED | joint_status::FRESH;
            }
        }
        fusion.motor_state(&st);
        let r = imu.read(&plant.imu_truth(t, dt));
        let cmd = fusion.step_imu(&ImuSample {
            seq: k,
            t_ns: to_ns(t),
            sensor_counter: (k & 0xffff) as u32,
            flags: imu_flags::HAS_ORIENTATION,
            acc: r.acc.into(),
            gyr: r.gyr.into(),
            quat: to_wxyz(&r.orientation),
            ..ImuSample::default()
        });
        for (eye, angles) in cmd.eyes.iter().enumerate() {
            for (j, a) in angles.angles.iter().enumerate() {
                plant.set_joint_target(eye, j, *a);
            }
        }
        modes.push((t, Mode::from_u32(cmd.mode).unwrap()));
        if k % per_frame == 0 {
            for eye in Eye::BOTH {
                let obs = vision
                    .observe(&plant.view(eye, to_ns(t), k / per_frame))
                    .unwrap();
                found.push((t, obs.found));
                fusion.observe(&obs);
            }
        }
    }
    let n = f64::from(f.vision.lost_after_frames);
    for (t, seen) in &found {
        if *t > 3.0 {
            assert_eq!(*seen, !(from..until).contains(t), "frame at {t} s");
        }
    }
    for (t, mode) in &modes {
        let want = if (from + n * frame..until).contains(t) {
            Some(Mode::VorOnly)
        } else if (4.0..from).contains(t) || *t >= until + frame {
            Some(Mode::Full)
        } else {
            None // start-up, and the frame on each side of a change
        };
        if let Some(want) = want {
            assert_eq!(*mode, want, "command at {t} s");
        }
    }
    assert_eq!(fusion.counters().target_losses, 1);
}

/// What the cameras reported in a run, by the frame's stamp.
struct Reported {
    model: ObservationModel,
    found: Vec<(f64, bool)>,
}

impl Vision for Reported {
    fn observe(&mut self, view: &View) -> Option<TargetObs> {
        let obs = self.model.observe(view)?;
        self.found.push((from_ns(view.t_ns), obs.found));
        Some(obs)
    }
}

/// Through the offline runner: no frame finds the target while it is hidden, every other one does, and
/// `best` is back within twice its steady residual soon after (the figure is the experiment's to report).
#[test]
fn the_runner_hides_the_target_for_its_interval_and_best_recovers() {
    let (p, f, e) = configs("occlusion");
    let mut cameras = Reported {
        model: observation_model(&p, 1),
        found: Vec::new(),
    };
    let r = run(&p, &f, &e, &options(26.0), Scheme::Best, &mut cameras);
    let hidden = &e.target_change[0];
    let (from, until) = (hidden.at_s, hidden.visible_again_s());
    // Stamps are 1 ms (σ) off the exposure: judge frames 10 ms clear of the edges.
    let clear = |t: f64| (t - from).abs() > 0.01 && (t - until).abs() > 0.01;
    let frames: Vec<&(f64, bool)> = cameras.found.iter().filter(|(t, _)| clear(*t)).collect();
    assert!(frames.len() > 700, "{} frames", frames.len());
    for (t, seen) in frames {
        assert_eq!(*seen, !(from..until).contains(t), "frame at {t} s");
    }
    let events = [TargetEvent {
        at_s: from,
        hidden_s: until - from,
    }];
    let m = metrics::target_events(&r.truth, &metrics_spec(&e, &p, None), &events);
    let recovery = m[0].recovery_s.expect("recovered");
    assert!(recovery < 2.0, "{:?}", m[0]);
    assert!(m[0].error_growth_deg_s.unwrap() > 0.0, "{:?}", m[0]);
}

/// The target steps 5° to the left (target-jump.toml): the truth has it there, and `best` brings both eyes
/// onto it with a saccade.
#[test]
fn a_sideways_step_moves_the_target_and_best_follows_it() {
    let (p, f, e) = configs("target-jump");
    let step = &e.target_change[0];
    let r = run(
        &p,
        &f,
        &e,
        &options(24.0),
        Scheme::Best,
        &mut observation_model(&p, 1),
    );
    let mid = rest_midpoint(&p);
    let at = |t: f64| {
        let s = r.truth.iter().find(|s| s.sim_time_s >= t).unwrap();
        Vec3::from(s.target_pos) - mid
    };
    let turned = at(step.at_s - 0.1).angle(&at(step.at_s + 0.1)).to_degrees();
    assert!((turned - 5.0).abs() < 1e-9, "{turned}°");
    assert!(at(step.at_s + 0.1).y > at(step.at_s - 0.1).y, "to the left");
    let before = rms_between(&r.truth, e.steady_after_s, step.at_s);
    let after = rms_between(&r.truth, step.at_s + 1.5, 24.0);
    assert!(after < 3.0 * before, "{after}° after, {before}° before");
    // Re-acquired with one saccade; without saccades (a threshold no innovation reaches) the α-β filter takes
    // more than half a second.
    let events = [TargetEvent {
        at_s: step.at_s,
        hidden_s: 0.0,
    }];
    let recovery = |f: &FusionConfig| {
        let r = run(
            &p,
            f,
            &e,
            &options(24.0),
            Scheme::Best,
            &mut observation_model(&p, 1),
        );
        metrics::target_events(&r.truth, &metrics_spec(&e, &p, None), &events)[0]
            .recovery_s
            .expect("recovered")
    };
    let with = recovery(&f);
    let mut smooth = f.clone();
    smooth.best.saccade_threshold_deg = 90.0;
    let without = recovery(&smooth);
    assert!(
        with < 0.5 && without > 0.6,
        "{with} s with saccades, {without} s without"
    );
}

/// A depth step (1 m → 0.5 m, the kind the range experiments use): the target is half as far from the eyes,
/// eyes held fixed are off by the vergence it asks for, and `best` converges on it under motion.
#[test]
fn a_depth_step_brings_the_target_nearer_and_best_converges_on_it() {
    let (p, f, mut e) = configs("combined");
    e.target_change = vec![TargetChange {
        at_s: 12.0,
        distance_m: Some(0.5),
        yaw_deg: None,
        pitch_deg: None,
        hidden_s: None,
    }];
    let still = Experiment {
        stimulus: Vec::new(),
        ..e.clone()
    };
    let fixed = run(
        &p.as_drawn(),
        &f,
        &still,
        &options(13.0),
        Scheme::Off,
        &mut observation_model(&p, 1),
    );
    let last = fixed.truth.last().unwrap();
    let mid = rest_midpoint(&p);
    assert!(((Vec3::from(last.target_pos) - mid).norm() - 0.5).abs() < 1e-9);
    // Each eye, 3.5 cm off the midline, now has its target atan(0.035/0.5) − atan(0.035/1) further in.
    let vergence = (0.07f64.atan() - 0.035f64.atan()).to_degrees();
    for eye in 0..2 {
        let err = last.gaze_error[eye].to_degrees();
        assert!(
            (err - vergence).abs() < 1e-3,
            "eye {eye}: {err}° for {vergence}°"
        );
    }
    let go = |scheme| {
        run(
            &p,
            &f,
            &e,
            &options(22.0),
            scheme,
            &mut observation_model(&p, 1),
        )
    };
    let (off, best) = (go(Scheme::Off), go(Scheme::Best));
    let (off_after, best_after) = (
        rms_between(&off.truth, 16.0, 22.0),
        rms_between(&best.truth, 16.0, 22.0),
    );
    assert!(
        best_after < 0.1 * off_after,
        "best {best_after}° off {off_after}°"
    );
}
