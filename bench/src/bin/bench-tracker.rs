//! bench-tracker: accuracy and cost of each tracker on rendered frames with known truth, and the renderer's
//! own cost. Writes `DIR/tracker.json`.
//!
//! The sequence moves everything at once: the target slides and rotates on the screen, the camera
//! translates, turns and rolls (with a 3 Hz tremor that blurs the exposure), and a soft shadow sweeps across
//! the target. A further set of frames shows the same scenes without the target (false positives).

use anyhow::{Context, Result};
use clap::Parser;
use gaze_common::geometry::{Intrinsics, JointOrder};
use gaze_eval::percentiles::Percentiles;
use gaze_plant::render::{RenderConfig, Renderer, Scene, Shadow};
use gaze_tracker::tangent::roll_of_vertices;
use gaze_tracker::{Algo, Tracker};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use serde_json::json;
use std::f64::consts::TAU;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Parser)]
#[command(about = "Tracker accuracy and cost on rendered frames; writes DIR/tracker.json")]
struct Args {
    #[arg(long, default_value = "runs/bench")]
    out: PathBuf,
    /// Frames with the target in view, per resolution.
    #[arg(long, default_value_t = 600)]
    frames: usize,
    /// Frames without the target, per resolution.
    #[arg(long, default_value_t = 150)]
    empty_frames: usize,
    /// Poses averaged over each exposure (motion blur).
    #[arg(long, default_value_t = 3)]
    blur_samples: usize,
}

const FPS: f64 = 15.0;

/// The camera's pose at time t: sway, slow turns and roll, and a small fast tremor.
fn camera_pose(t: f64) -> Isometry3<f64> {
    let s = |f: f64, ph: f64| (TAU * f * t + ph).sin();
    let yaw = 0.10 * s(0.11, 0.0) + 0.02 * s(3.0, 0.3);
    let pitch = 0.06 * s(0.09, 1.0) + 0.01 * s(2.3, 0.0);
    let roll = 0.25 * s(0.07, 2.0);
    let r = JointOrder::Zyx.compose([yaw, pitch, roll]);
    Isometry3::from_parts(
        Translation3::new(0.0, 0.04 * s(0.17, 0.5), 0.02 * s(0.13, 0.0)),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

fn scene(t: f64, visible: bool) -> Scene {
    let s = |f: f64, ph: f64| (TAU * f * t + ph).sin();
    Scene {
        visible,
        centre_m: [0.08 * s(0.13, 0.0), 0.05 * s(0.21, 1.0)],
        roll_rad: 0.6 * s(0.05, 0.7),
        ..Scene::default()
    }
}

struct Truth {
    pixel: [f64; 2],
    roll: f64,
}

struct Score {
    algo: Algo,
    frames: usize,
    detected: usize,
    false_pos: usize,
    empty: usize,
    px_sq: Vec<f64>,
    roll_sq: Vec<f64>,
    ms: Vec<f64>,
    cpu_ms: Vec<f64>,
}

/// CPU time of this thread, ms: the tracker's cost without the time other processes took the core.
fn thread_cpu_ms() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes a timespec; CLOCK_THREAD_CPUTIME_ID exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 * 1e3 + ts.tv_nsec as f64 / 1e6
}

/// `{"p50": …, "p99": …}` of `v` (nulls without a sample).
fn p50_p99(v: &[f64]) -> serde_json::Value {
    let p = Percentiles::of(v);
    json!({"p50": p.map(|p| p.p50), "p99": p.map(|p| p.p99)})
}

/// The fraction of one core that two cameras at 30 fps need, from the median CPU ms per frame.
fn core_fraction_2cams_30fps(cpu_ms: &[f64]) -> Option<f64> {
    Percentiles::of(cpu_ms).map(|p| 60.0 * p.p50 / 1e3)
}

fn rms(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| (v.iter().sum::<f64>() / v.len() as f64).sqrt())
}

fn run_size(
    args: &Args,
    width: u32,
    height: u32,
) -> Result<(Vec<serde_json::Value>, serde_json::Value)> {
    let k = Intrinsics::from_hfov(width, height, 45f64.to_radians());
    let base = RenderConfig {
        intrinsics: k,
        ..RenderConfig::default()
    };
    let mut renderer = Renderer::new(base);
    let mut frame = vec![0u8; renderer.frame_bytes()];
    let trackers = Algo::ALL.map(|a| Tracker::new(a, k, a.default_id()));
    let mut scores = Algo::ALL.map(|algo| Score {
        algo,
        frames: 0,
        detected: 0,
        false_pos: 0,
        empty: 0,
        px_sq: vec![],
        roll_sq: vec![],
        ms: vec![],
        cpu_ms: vec![],
    });
    let mut render_ms = Vec::new();
    let mut render_cpu_ms = Vec::new();
    let total = args.frames + args.empty_frames;
    for i in 0..total {
        let visible = i < args.frames;
        let t = i as f64 / FPS;
        // A soft shadow edge sweeps back and forth across the target.
        let mut light = base.lighting;
        light.shadow = Some(Shadow {
            offset_m: 0.12 * (TAU * 0.04 * t).sin(),
            ..base
                .lighting
                .shadow
                .context("default lighting has a shadow")?
        });
        renderer.set_lighting(light);
        let n = args.blur_samples.max(1);
        let poses: Vec<_> = (0..n)
            .map(|j| {
                let f = if n == 1 {
                    0.0
                } else {
                    j as f64 / (n - 1) as f64 - 0.5
                };
                camera_pose(t + f * base.exposure_s)
            })
            .collect();
        let sc = scene(t, visible);
        let (t0, c0) = (Instant::now(), thread_cpu_ms());
        renderer.render_exposure_yuyv(&poses, &sc, &mut frame)?;
        render_ms.push(t0.elapsed().as_secs_f64() * 1e3);
        render_cpu_ms.push(thread_cpu_ms() - c0);
        let mid = camera_pose(t);
        let tc = renderer.target_in_camera(&mid, &sc);
        let truth = Truth {
            pixel: k
                .direction_to_pixel(&tc.centre)
                .context("target behind the camera")?,
            roll: roll_of_vertices(&tc.centre, &tc.vertices),
        };
        if visible {
            // Every corner well inside the image: the target is in view.
            for v in &tc.vertices {
                let p = k
                    .direction_to_pixel(v)
                    .context("vertex behind the camera")?;
                anyhow::ensure!(
                    p[0] > 4.0
                        && p[1] > 4.0
                        && p[0] < width as f64 - 5.0
                        && p[1] < height as f64 - 5.0,
                    "frame {i}: the scenario leaves the image ({p:?})"
                );
            }
        }
        let hdr = renderer.frame_header(0, i as u64, 0);
        for (tr, sc) in trackers.iter().zip(scores.iter_mut()) {
            let (t0, c0) = (Instant::now(), thread_cpu_ms());
            let obs = tr.process(&hdr, &frame)?;
            sc.ms.push(t0.elapsed().as_secs_f64() * 1e3);
            sc.cpu_ms.push(thread_cpu_ms() - c0);
            let detected = obs.found && (tr.algo == Algo::Centroid || obs.has_roll);
            sc.frames += 1;
            if !visible {
                sc.empty += 1;
                sc.false_pos += obs.found as usize;
                continue;
            }
            if detected {
                sc.detected += 1;
                let (du, dv) = (obs.pixel[0] - truth.pixel[0], obs.pixel[1] - truth.pixel[1]);
                sc.px_sq.push(du * du + dv * dv);
                if obs.has_roll {
                    sc.roll_sq.push((obs.direction[2] - truth.roll).powi(2));
                }
            }
        }
    }
    // The renderer without motion blur (one pose per frame), the cheapest a live simulator can ask for.
    let (mut sharp_ms, mut sharp_cpu_ms) = (Vec::new(), Vec::new());
    for i in 0..100 {
        let t = i as f64 / FPS;
        let (t0, c0) = (Instant::now(), thread_cpu_ms());
        renderer.render_yuyv(&camera_pose(t), &scene(t, true), &mut frame)?;
        sharp_ms.push(t0.elapsed().as_secs_f64() * 1e3);
        sharp_cpu_ms.push(thread_cpu_ms() - c0);
    }
    let results = scores
        .iter()
        .map(|s| {
            let with_target = s.frames - s.empty;
            json!({
                "algo": s.algo.name(),
                "width": width,
                "height": height,
                "frames": s.frames,
                "detect_rate": s.detected as f64 / with_target as f64,
                "false_positive_rate": s.false_pos as f64 / s.empty.max(1) as f64,
                "px_error_rms": rms(&s.px_sq),
                "roll_error_rms_deg": rms(&s.roll_sq).map(f64::to_degrees),
                "ms_per_frame": p50_p99(&s.ms),
                "cpu_ms_per_frame": p50_p99(&s.cpu_ms),
            })
        })
        .collect();
    let render = json!({
        "width": width,
        "height": height,
        "frames": total,
        "blur_samples": args.blur_samples,
        "ms_per_frame": p50_p99(&render_ms),
        "cpu_ms_per_frame": p50_p99(&render_cpu_ms),
        "core_fraction_2cams_30fps": core_fraction_2cams_30fps(&render_cpu_ms),
        "no_blur": {
            "ms_per_frame": p50_p99(&sharp_ms),
            "cpu_ms_per_frame": p50_p99(&sharp_cpu_ms),
            "core_fraction_2cams_30fps": core_fraction_2cams_30fps(&sharp_cpu_ms),
        },
    });
    Ok((results, render))
}

fn main() -> Result<()> {
    let args = Args::parse();
    let mut results = Vec::new();
    let mut renderer = Vec::new();
    for (w, h) in [(320, 240), (640, 480)] {
        let (r, c) = run_size(&args, w, h)?;
        results.extend(r);
        renderer.push(c);
    }
    let report = json!({ "results": results, "renderer": renderer });
    println!("{}", serde_json::to_string_pretty(&report)?);
    std::fs::create_dir_all(&args.out).with_context(|| format!("create {}", args.out.display()))?;
    let path = args.out.join("tracker.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("write {}", path.display()))?;
    eprintln!("bench-tracker: wrote {}", path.display());
    Ok(())
}
