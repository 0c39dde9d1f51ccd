//! One resolution's measurement: render the sequence, run every tracker on each frame and score it, then
//! time the renderer without motion blur.

use crate::cost::{Cost, p50_p99};
use crate::scenario::{
    FPS, SHARP_FRAMES, camera_pose, exposure_times, scene, shadow_offset_m, well_inside,
};
use crate::score::{Score, Truth};
use anyhow::{Context, Result};
use gaze_common::geometry::Intrinsics;
use gaze_plant::render::{RenderConfig, Renderer, Shadow};
use gaze_tracker::tangent::roll_of_vertices;
use gaze_tracker::{Algo, Tracker};
use serde_json::json;

/// How many frames of the sequence, per resolution.
#[derive(clap::Args)]
pub struct Sequence {
    /// Frames with the target in view, per resolution.
    #[arg(long, default_value_t = 600)]
    pub frames: usize,
    /// Frames without the target, per resolution.
    #[arg(long, default_value_t = 150)]
    pub empty_frames: usize,
    /// Poses averaged over each exposure (motion blur).
    #[arg(long, default_value_t = 3)]
    pub blur_samples: usize,
}

/// tracker.json's entries for one resolution.
pub struct SizeReport {
    /// One per tracker.
    pub results: Vec<serde_json::Value>,
    pub renderer: serde_json::Value,
}

pub fn size(seq: &Sequence, width: u32, height: u32) -> Result<SizeReport> {
    let k = Intrinsics::from_hfov(width, height, 45f64.to_radians());
    let base = RenderConfig {
        intrinsics: k,
        ..RenderConfig::default()
    };
    let mut renderer = Renderer::new(base);
    let mut frame = vec![0u8; renderer.frame_bytes()];
    let trackers = Algo::ALL.map(|a| Tracker::new(a, k, a.default_id()));
    let mut scores = Algo::ALL.map(Score::new);
    let mut render = Cost::default();
    let total = seq.frames + seq.empty_frames;
    for i in 0..total {
        let visible = i < seq.frames;
        let t = i as f64 / FPS;
        let mut light = base.lighting;
        light.shadow = Some(Shadow {
            offset_m: shadow_offset_m(t),
            ..base
                .lighting
                .shadow
                .context("default lighting has a shadow")?
        });
        renderer.set_lighting(light);
        let poses: Vec<_> = exposure_times(t, base.exposure_s, seq.blur_samples)
            .into_iter()
            .map(camera_pose)
            .collect();
        let sc = scene(t, visible);
        render.time(|| renderer.render_exposure_yuyv(&poses, &sc, &mut frame))?;
        let tc = renderer.target_in_camera(&camera_pose(t), &sc);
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
                    well_inside(p, width, height),
                    "frame {i}: the scenario leaves the image ({p:?})"
                );
            }
        }
        let hdr = renderer.frame_header(0, i as u64, 0);
        for (tr, score) in trackers.iter().zip(scores.iter_mut()) {
            let obs = score.cost.time(|| tr.process(&hdr, &frame))?;
            score.record(&obs, &truth, visible);
        }
    }
    // The renderer without motion blur (one pose per frame), the cheapest a live simulator can ask for.
    let mut sharp = Cost::default();
    for i in 0..SHARP_FRAMES {
        let t = i as f64 / FPS;
        sharp.time(|| renderer.render_yuyv(&camera_pose(t), &scene(t, true), &mut frame))?;
    }
    Ok(SizeReport {
        results: scores.iter().map(|s| s.to_json(width, height)).collect(),
        renderer: json!({
            "width": width,
            "height": height,
            "frames": total,
            "blur_samples": seq.blur_samples,
            "ms_per_frame": p50_p99(&render.ms),
            "cpu_ms_per_frame": p50_p99(&render.cpu_ms),
            "core_fraction_2cams_30fps": render.core_fraction_2cams_30fps(),
            "no_blur": {
                "ms_per_frame": p50_p99(&sharp.ms),
                "cpu_ms_per_frame": p50_p99(&sharp.cpu_ms),
                "core_fraction_2cams_30fps": sharp.core_fraction_2cams_30fps(),
            },
        }),
    })
}
