//! The cameras through pixels: each view is rendered and the real tracker finds the target in it. The live
//! simulator publishes the same frames (`gaze_plant::camera_render`) to a gaze-tracker process; the offline
//! runner (`gaze-experiment --render`) calls the renderer and the tracker in process instead of the
//! observation model. Each camera renders through its true intrinsics (the view's) and, with the plant's
//! `motion_blur`, averages its poses over the exposure; the tracker uses the believed intrinsics.

use gaze_common::geometry::Vec3;
use gaze_common::msg::TargetObs;
use gaze_plant::PlantConfig;
use gaze_plant::camera::{View, Vision};
use gaze_plant::camera_render::{camera_pose, camera_renderer, exposure_poses, render_view};
use gaze_plant::render::Renderer;
use gaze_tracker::{Algo, Tracker};

/// Renderer + tracker as a `Vision` for the offline runner.
pub struct RenderedVision {
    plant: PlantConfig,
    target: Vec3,
    seed: u64,
    /// Each camera's, made at its first view (which brings its intrinsics).
    renderers: [Option<Renderer>; 2],
    tracker: Tracker,
    frame: Vec<u8>,
    seq: u64,
}

impl RenderedVision {
    pub fn new(plant: &PlantConfig, target: &Vec3, algo: Algo, seed: u64) -> Self {
        Self {
            tracker: Tracker::new(algo, plant.camera.intrinsics(), algo.default_id()),
            plant: plant.clone(),
            target: *target,
            seed,
            renderers: [None, None],
            frame: Vec::new(),
            seq: 0,
        }
    }
}

impl Vision for RenderedVision {
    fn observe(&mut self, view: &View) -> Option<TargetObs> {
        let e = view.eye.index();
        let r = self.renderers[e].get_or_insert_with(|| {
            camera_renderer(
                &self.plant,
                view.intrinsics,
                &self.target,
                self.seed * 2 + e as u64,
            )
        });
        self.frame.resize(r.frame_bytes(), 0);
        let poses = if self.plant.camera.motion_blur {
            exposure_poses(view, self.plant.camera.exposure_s)
        } else {
            vec![camera_pose(view)]
        };
        render_view(r, view, &poses, &mut self.frame).ok()?;
        let header = r.frame_header(view.eye as u32, view.frame_seq, view.t_ns);
        let mut obs = self.tracker.process(&header, &self.frame).ok()?;
        self.seq += 1;
        obs.seq = self.seq;
        Some(obs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::msg::Eye;
    use gaze_plant::{Plant, stimulus::Stimulus};

    fn plant() -> Plant {
        let cfg: PlantConfig = gaze_common::config::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config/plant.toml"
        )))
        .unwrap();
        Plant::new(cfg, Stimulus::new(&[], 0.5, 1.0, 0.0, 0.0, 10.0), 1.0)
    }

    #[test]
    fn an_eye_on_target_sees_it_centred_and_upright() {
        let p = plant();
        let mut v = RenderedVision::new(p.config(), &p.target(), Algo::Triangle, 1);
        for eye in Eye::BOTH {
            let obs = v.observe(&p.view(eye, 5, 0)).expect("an observation");
            assert!(obs.found && obs.has_roll, "{obs:?}");
            for a in obs.direction {
                assert!(a.abs() < 0.2f64.to_radians(), "{obs:?}");
            }
            assert_eq!((obs.t_ns, obs.camera), (5, eye as u32));
        }
    }

    #[test]
    fn a_turned_eye_sees_the_target_off_centre_the_right_way() {
        let mut p = plant();
        let mut q = [p.eye_in_head(0), p.eye_in_head(1)];
        q[0][0] += 3f64.to_radians(); // left eye turns left: the target appears to its right (negative yaw)
        p.drive_eyes(q);
        let mut v = RenderedVision::new(p.config(), &p.target(), Algo::Centroid, 1);
        let obs = v.observe(&p.view(Eye::Left, 0, 0)).unwrap();
        assert!(obs.found);
        assert!(
            (obs.direction[0] + 3f64.to_radians()).abs() < 0.1f64.to_radians(),
            "{obs:?}"
        );
    }
}
