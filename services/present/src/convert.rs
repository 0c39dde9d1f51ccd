//! Bus messages in Foxglove's well-known schemas: camera frames as `foxglove.RawImage`, an observation as
//! `foxglove.ImageAnnotations` on its frame, the neck's and eyes' encoder angles as `foxglove.FrameTransforms`.
//! Pure: values in, messages out.
//!
//! Pixels: the tracker's (u right, v down) put the centre of the top-left pixel at (0, 0) (the image centre
//! of a 320-wide frame is u = 159.5); Foxglove's put the top-left pixel's top-left corner there. So a pixel
//! is drawn at `+ 0.5` ([`to_foxglove_pixel`]).

use crate::frames::FramesConfig;
use foxglove::bytes::Bytes;
use foxglove::messages::{
    CircleAnnotation, Color, FrameTransform, FrameTransforms, ImageAnnotations, Point2,
    PointsAnnotation, Quaternion, RawImage, TextAnnotation, Timestamp, Vector3, points_annotation,
};
use gaze_common::geometry::{JointOrder, to_wxyz};
use gaze_common::msg::{EYE_JOINT_BASE, Eye, FrameHeader, MotorState, TargetObs};
use gaze_common::topics::CAMERA;

/// Frame names of the transforms.
pub const BODY_FRAME: &str = "body";
pub const HEAD_FRAME: &str = "head";
pub const EYE_FRAMES: [&str; 2] = ["eye_left", "eye_right"];

/// Half the arms of the image-centre cross, the estimate's circle, and the roll marker's length, px.
const CROSS_PX: f64 = 8.0;
const ESTIMATE_DIAMETER_PX: f64 = 14.0;
const ROLL_MARKER_PX: f64 = 20.0;

const GREEN: Color = rgba(0.1, 0.9, 0.2);
/// Another tracker than the one fusion follows (a swap's candidate).
const ORANGE: Color = rgba(1.0, 0.6, 0.0);
const CYAN: Color = rgba(0.0, 0.8, 1.0);
const WHITE: Color = rgba(1.0, 1.0, 1.0);

const fn rgba(r: f64, g: f64, b: f64) -> Color {
    Color { r, g, b, a: 1.0 }
}

/// CLOCK_MONOTONIC ns as a Foxglove time, the time base of every message and of the recordings.
pub fn timestamp(t_ns: u64) -> Timestamp {
    Timestamp::new((t_ns / 1_000_000_000) as u32, (t_ns % 1_000_000_000) as u32)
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

/// A frame as `foxglove.RawImage` (the bus carries YUYV, which Foxglove decodes itself); `None` for a
/// fourcc Foxglove has no raw encoding for.
pub fn raw_image(eye: Eye, header: &FrameHeader, pixels: &[u8]) -> Option<RawImage> {
    Some(RawImage {
        timestamp: Some(timestamp(header.t_ns)),
        frame_id: CAMERA[eye.index()].name.to_string(),
        width: header.width,
        height: header.height,
        encoding: raw_image_encoding(header.fourcc)?.to_string(),
        step: header.stride,
        data: Bytes::copy_from_slice(pixels),
    })
}

/// A tracker pixel in Foxglove's image coordinates (see the module comment).
pub fn to_foxglove_pixel(px: [f64; 2]) -> Point2 {
    Point2 {
        x: px[0] + 0.5,
        y: px[1] + 0.5,
    }
}

fn line_list(points: Vec<Point2>, color: Color, thickness: f64) -> PointsAnnotation {
    PointsAnnotation {
        r#type: points_annotation::Type::LineList as i32,
        points,
        outline_color: Some(color),
        thickness,
        ..Default::default()
    }
}

fn text(at: Point2, text: String, color: Color) -> TextAnnotation {
    TextAnnotation {
        position: Some(at),
        text,
        font_size: 12.0,
        text_color: Some(color),
        background_color: Some(Color {
            a: 0.5,
            ..rgba(0.0, 0.0, 0.0)
        }),
        ..Default::default()
    }
}

/// What to draw on a `width`×`height` frame for one observation, at the frame's time: a cross at the image
/// centre (where the law holds the target), and when the target was found the tracker's estimate (a
/// circle, green when fusion follows this tracker, orange otherwise), the line from the centre to it (the
/// retinal error), the target's measured up direction (triangle tracker), and a label.
pub fn annotations(obs: &TargetObs, width: u32, height: u32, followed: bool) -> ImageAnnotations {
    let (cx, cy) = (f64::from(width) / 2.0, f64::from(height) / 2.0);
    let centre = Point2 { x: cx, y: cy };
    let cross = vec![
        Point2 {
            x: cx - CROSS_PX,
            y: cy,
        },
        Point2 {
            x: cx + CROSS_PX,
            y: cy,
        },
        Point2 {
            x: cx,
            y: cy - CROSS_PX,
        },
        Point2 {
            x: cx,
            y: cy + CROSS_PX,
        },
    ];
    let mut out = ImageAnnotations {
        timestamp: Some(timestamp(obs.t_ns)),
        points: vec![line_list(cross, WHITE, 1.0)],
        ..Default::default()
    };
    if !obs.found {
        out.texts.push(text(
            Point2 { x: 4.0, y: 14.0 },
            format!("tracker {}: no target", obs.tracker_id),
            ORANGE,
        ));
        return out;
    }
    let color = if followed { GREEN } else { ORANGE };
    let at = to_foxglove_pixel(obs.pixel);
    out.circles.push(CircleAnnotation {
        position: Some(at),
        diameter: ESTIMATE_DIAMETER_PX,
        thickness: 2.0,
        outline_color: Some(color),
        ..Default::default()
    });
    out.points.push(line_list(vec![centre, at], CYAN, 1.0));
    if obs.has_roll {
        let up = roll_up(obs.direction[2]);
        let tip = Point2 {
            x: at.x + ROLL_MARKER_PX * up[0],
            y: at.y + ROLL_MARKER_PX * up[1],
        };
        out.points.push(line_list(vec![at, tip], color, 2.0));
    }
    let label = format!(
        "tracker {} · {:.2}{}",
        obs.tracker_id,
        obs.confidence,
        if obs.depth_m > 0.0 {
            format!(" · {:.2} m", obs.depth_m)
        } else {
            String::new()
        }
    );
    out.texts.push(text(
        Point2 {
            x: at.x + ESTIMATE_DIAMETER_PX,
            y: at.y - ESTIMATE_DIAMETER_PX,
        },
        label,
        color,
    ));
    out
}

/// The image direction (u, v) of the target's up for an image roll `roll`: the target's up (+z) turned by
/// `roll` about the line of sight (+x), as the tracker measures it (`gaze_tracker::tangent`), is
/// (0, −sin, cos) in the camera frame, and u = −y, v = −z.
pub fn roll_up(roll: f64) -> [f64; 2] {
    [roll.sin(), -roll.cos()]
}

fn transform(
    t_ns: u64,
    parent: &str,
    child: &str,
    offset: [f64; 3],
    order: JointOrder,
    angles: [f64; 3],
) -> FrameTransform {
    let [w, x, y, z] = to_wxyz(&order.compose(angles));
    FrameTransform {
        timestamp: Some(timestamp(t_ns)),
        parent_frame_id: parent.to_string(),
        child_frame_id: child.to_string(),
        translation: Some(Vector3 {
            x: offset[0],
            y: offset[1],
            z: offset[2],
        }),
        rotation: Some(Quaternion { x, y, z, w }),
    }
}

/// When a state's encoder angles were read: the newest read among its joints, or the cycle's time before any.
pub fn transforms_time(m: &MotorState) -> u64 {
    match m.joints.iter().map(|j| j.read_ns).max() {
        Some(t) if t > 0 => t,
        _ => m.written_ns,
    }
}

/// The head in the body (the neck's yaw, pitch and roll, outermost first) and each eye in the head (its
/// gimbal in the configured order), from the encoder angles, at `transforms_time`.
pub fn transforms(m: &MotorState, frames: &FramesConfig) -> FrameTransforms {
    let angles = |base: usize| std::array::from_fn(|k| m.joints[base + k].angle);
    let t_ns = transforms_time(m);
    let mut transforms = vec![transform(
        t_ns,
        BODY_FRAME,
        HEAD_FRAME,
        frames.neck_to_head_m,
        JointOrder::Zyx,
        angles(0),
    )];
    for eye in Eye::BOTH {
        let e = eye.index();
        transforms.push(transform(
            t_ns,
            HEAD_FRAME,
            EYE_FRAMES[e],
            frames.eye_offset_m[e],
            frames.eye_joint_order,
            angles(EYE_JOINT_BASE[e]),
        ));
    }
    FrameTransforms { transforms }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::geometry::{from_wxyz, geodesic, rotation_angle, rz};
    use gaze_common::msg::{FOURCC_MJPG, JointState};

    fn obs() -> TargetObs {
        TargetObs {
            t_ns: 5_250_000_000,
            camera: 1,
            tracker_id: 2,
            found: true,
            pixel: [159.5, 119.5],
            confidence: 0.9,
            ..Default::default()
        }
    }

    #[test]
    fn a_yuyv_frame_is_a_raw_image_at_its_exposure_time_and_mjpg_is_not_shown() {
        let header = FrameHeader {
            t_ns: 3_000_000_007,
            ..FrameHeader::yuyv(2, 1)
        };
        let img = raw_image(Eye::Right, &header, &[1, 2, 3, 4]).unwrap();
        assert_eq!((img.width, img.height, img.step), (2, 1, 4));
        assert_eq!(img.encoding, "yuyv");
        assert_eq!(img.frame_id, "camera/right");
        assert_eq!(&img.data[..], &[1, 2, 3, 4]);
        assert_eq!(img.timestamp, Some(Timestamp::new(3, 7)));
        let mjpg = FrameHeader {
            fourcc: FOURCC_MJPG,
            ..header
        };
        assert!(raw_image(Eye::Left, &mjpg, &[0; 4]).is_none());
    }

    #[test]
    fn the_estimate_is_drawn_half_a_pixel_on_so_the_image_centre_lands_on_the_cross() {
        // The tracker's image centre of a 320×240 frame (config/tracker.toml cx, cy) is Foxglove's (160, 120).
        let a = annotations(&obs(), 320, 240, true);
        assert_eq!(a.timestamp, Some(Timestamp::new(5, 250_000_000)));
        let circle = &a.circles[0];
        assert_eq!(circle.position, Some(Point2 { x: 160.0, y: 120.0 }));
        assert_eq!(circle.outline_color, Some(GREEN));
        let cross = &a.points[0].points;
        assert_eq!(cross.len(), 4);
        let mid = |p: &Point2, q: &Point2| ((p.x + q.x) / 2.0, (p.y + q.y) / 2.0);
        assert_eq!(mid(&cross[0], &cross[1]), (160.0, 120.0));
        assert_eq!(mid(&cross[2], &cross[3]), (160.0, 120.0));
        assert!(
            a.texts[0].text.starts_with("tracker 2 · 0.90"),
            "{}",
            a.texts[0].text
        );
    }

    #[test]
    fn the_error_line_runs_from_the_centre_to_the_estimate_and_another_tracker_is_orange() {
        let o = TargetObs {
            pixel: [199.5, 99.5],
            depth_m: 1.25,
            ..obs()
        };
        let a = annotations(&o, 320, 240, false);
        let line = &a.points[1].points;
        assert_eq!(
            (line[0], line[1]),
            (Point2 { x: 160.0, y: 120.0 }, Point2 { x: 200.0, y: 100.0 })
        );
        assert_eq!(a.circles[0].outline_color, Some(ORANGE));
        assert!(a.texts[0].text.ends_with("1.25 m"), "{}", a.texts[0].text);
        // No roll measured: no roll marker.
        assert_eq!(a.points.len(), 2);
    }

    #[test]
    fn the_roll_marker_points_to_the_targets_up() {
        // Upright: straight up in the image (v falls).
        let up = roll_up(0.0);
        assert!((up[0] - 0.0).abs() < 1e-12 && (up[1] + 1.0).abs() < 1e-12);
        // Rolled +90° about the line of sight: up (+z) turns to −y, which is +u (right).
        let right = roll_up(std::f64::consts::FRAC_PI_2);
        assert!((right[0] - 1.0).abs() < 1e-12 && right[1].abs() < 1e-12);
        let o = TargetObs {
            has_roll: true,
            direction: [0.0, 0.0, 0.0],
            ..obs()
        };
        let marker = &annotations(&o, 320, 240, true).points[2].points;
        assert_eq!(
            (marker[0], marker[1]),
            (
                Point2 { x: 160.0, y: 120.0 },
                Point2 {
                    x: 160.0,
                    y: 120.0 - ROLL_MARKER_PX
                }
            )
        );
    }

    #[test]
    fn a_lost_target_shows_the_centre_and_says_so() {
        let o = TargetObs {
            found: false,
            ..obs()
        };
        let a = annotations(&o, 320, 240, true);
        assert!(a.circles.is_empty());
        assert_eq!(a.points.len(), 1, "the centre's cross only");
        assert_eq!(a.texts[0].text, "tracker 2: no target");
    }

    #[test]
    fn encoder_angles_become_the_head_in_the_body_and_each_eye_in_the_head() {
        let frames = FramesConfig {
            eye_joint_order: JointOrder::Zyx,
            eye_offset_m: [[0.05, 0.035, -0.04], [0.05, -0.035, -0.04]],
            neck_to_head_m: [-0.02, 0.0, 0.1],
        };
        let mut m = MotorState::default();
        // Neck yawed 0.3 rad, the left eye yawed 0.2 and pitched 0.1, the right eye at rest.
        m.joints[0].angle = 0.3;
        m.joints[3] = JointState {
            angle: 0.2,
            read_ns: 1_000,
            ..Default::default()
        };
        m.joints[4] = JointState {
            angle: 0.1,
            read_ns: 2_000_000_000,
            ..Default::default()
        };
        let tf = transforms(&m, &frames).transforms;
        let names: Vec<_> = tf
            .iter()
            .map(|t| (t.parent_frame_id.as_str(), t.child_frame_id.as_str()))
            .collect();
        assert_eq!(
            names,
            [
                ("body", "head"),
                ("head", "eye_left"),
                ("head", "eye_right")
            ]
        );
        assert!(tf.iter().all(|t| t.timestamp == Some(Timestamp::new(2, 0))));
        let rot = |t: &FrameTransform| {
            let q = t.rotation.unwrap();
            from_wxyz([q.w, q.x, q.y, q.z])
        };
        assert!(geodesic(&rot(&tf[0]), &rz(0.3)) < 1e-12);
        let left = JointOrder::Zyx.compose([0.2, 0.1, 0.0]);
        assert!(geodesic(&rot(&tf[1]), &left) < 1e-12);
        assert!(rotation_angle(&rot(&tf[2])) < 1e-12);
        let v = tf[2].translation.unwrap();
        assert_eq!((v.x, v.y, v.z), (0.05, -0.035, -0.04));
        // No joint read yet: the cycle's time.
        let unread = MotorState {
            written_ns: 9,
            ..Default::default()
        };
        let unread = transforms(&unread, &frames).transforms;
        assert_eq!(unread[0].timestamp, Some(Timestamp::new(0, 9)));
    }
}
