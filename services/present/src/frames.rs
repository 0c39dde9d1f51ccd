//! The head's frames for the transforms on `/tf`: the `[frames]` table of config/view.toml, which the live
//! view and the recorder both read, so a recording's transforms are the live view's. Pure: parsing and
//! validation.

use gaze_common::config::{Invalid, Validate, in_range};
use gaze_common::geometry::JointOrder;
use serde::Deserialize;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FramesConfig {
    /// The eyes' gimbal joint order, as the angles in `MotorState` follow it.
    pub eye_joint_order: JointOrder,
    /// Each eye's centre in the head frame (left, right), m.
    pub eye_offset_m: [[f64; 3]; 2],
    /// The head frame's origin in the body frame, m: where the neck's rotation is applied from.
    pub neck_to_head_m: [f64; 3],
}

impl Validate for FramesConfig {
    fn validate(&self) -> Result<(), Invalid> {
        for (eye, offset) in ["left", "right"].iter().zip(&self.eye_offset_m) {
            for &v in offset {
                in_range(&format!("eye_offset_m ({eye})"), v, -1.0, 1.0)?;
            }
        }
        for &v in &self.neck_to_head_m {
            in_range("neck_to_head_m", v, -1.0, 1.0)?;
        }
        Ok(())
    }
}

/// The `[frames]` table of a view config file, the rest of the file left to the view.
#[derive(Debug, Clone, Deserialize)]
pub struct FramesOfView {
    pub frames: FramesConfig,
}

impl Validate for FramesOfView {
    fn validate(&self) -> Result<(), Invalid> {
        self.frames.validate().map_err(|e| e.within("frames"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn the_frames_of_the_shipped_view_config_load_and_a_bad_one_names_its_key() {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/view.toml");
        let f: FramesOfView = gaze_common::config::load(&file).unwrap();
        assert_eq!(f.frames.eye_joint_order, JointOrder::Zyx);
        let text = std::fs::read_to_string(&file).unwrap();
        let bad = text.replace("neck_to_head_m = [-0.02,", "neck_to_head_m = [-2.0,");
        assert_ne!(bad, text, "view.toml changed shape");
        let e = gaze_common::config::parse::<FramesOfView>(&bad, &file).unwrap_err();
        assert_eq!(e.key(), Some("frames.neck_to_head_m"));
        assert!(e.to_string().contains("allowed -1 to 1"), "{e}");
    }
}
