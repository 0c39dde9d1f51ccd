//! The simulated camera: what an eye sees from its true pose, in the real camera's pixel format (YUYV).
//!
//! World frame: x forward towards the screen, y left, z up. The screen is the plane x = `screen.distance_m`,
//! centred on the x axis; on it the paper's target, a dark equilateral triangle with a red dot at its
//! centroid. The camera looks along its +x (y left, z up); pixels come from `Intrinsics` (u right, v down).
//!
//! Each pixel is shaded at its centre from signed distances to the shapes (coverage = a one-pixel ramp
//! across every edge), so edges are anti-aliased and sub-pixel positions survive into the image, as they
//! do in a real, slightly blurred camera. Lighting is a gradient over the screen and a soft-edged shadow;
//! the sensor adds vignetting and noise. Motion blur averages poses sampled over the exposure.

use gaze_common::config::{Invalid, Validate, in_range};
use gaze_common::geometry::{Intrinsics, Vec3};
use gaze_common::msg::{FOURCC_YUYV, FrameHeader};
use nalgebra::Isometry3;
use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;

/// The screen the target is shown on.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScreenConfig {
    /// Distance from the world origin along x (the paper: 1 m).
    pub distance_m: f64,
    pub width_m: f64,
    pub height_m: f64,
}

/// A shadow with a soft edge across the screen: full depth on the side its normal points to.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Shadow {
    /// Fraction of the light removed inside the shadow (0 = none, 1 = black).
    pub depth: f64,
    /// Direction of the shadow edge's normal on the screen, radians from +y towards +z.
    pub normal_rad: f64,
    /// Signed distance of the edge from the screen centre along the normal, m.
    pub offset_m: f64,
    /// Width of the penumbra, m.
    pub penumbra_m: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Lighting {
    /// Illumination at the screen centre, as a fraction of full scale on a white surface.
    pub level: f64,
    /// Relative change of illumination per metre along y and z on the screen.
    pub gradient_per_m: [f64; 2],
    pub shadow: Option<Shadow>,
    /// Sensor vignetting: brightness falls by this fraction at the image corners.
    pub vignetting: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderConfig {
    pub intrinsics: Intrinsics,
    pub screen: ScreenConfig,
    pub lighting: Lighting,
    /// Sensor noise, standard deviation in 8-bit levels, for luma and chroma.
    pub noise_luma: f64,
    pub noise_chroma: f64,
    /// Exposure time, s. The renderer averages the poses it is given; the caller samples them over this
    /// time and stamps the frame with its middle.
    pub exposure_s: f64,
    /// Seed of the noise generator (rendering is deterministic from it).
    pub seed: u64,
}

impl Default for RenderConfig {
    /// A QuickCam Pro 4000-like camera at 320×240 (≈ 45° horizontal field of view, an assumption: the paper
    /// does not give it), a 1 m screen as in the paper, uneven light.
    fn default() -> Self {
        Self {
            intrinsics: Intrinsics::from_hfov(320, 240, 45f64.to_radians()),
            screen: ScreenConfig {
                distance_m: 1.0,
                width_m: 1.2,
                height_m: 0.9,
            },
            lighting: Lighting {
                level: 0.9,
                gradient_per_m: [0.4, -0.3],
                shadow: Some(Shadow {
                    depth: 0.4,
                    normal_rad: 0.5,
                    offset_m: 0.03,
                    penumbra_m: 0.15,
                }),
                vignetting: 0.25,
            },
            noise_luma: 2.0,
            noise_chroma: 1.5,
            exposure_s: 0.01,
            seed: 1,
        }
    }
}

impl Validate for RenderConfig {
    fn validate(&self) -> Result<(), Invalid> {
        let k = &self.intrinsics;
        k.validate().map_err(|e| e.within("intrinsics"))?;
        if !k.width.is_multiple_of(2) {
            return Err(Invalid::new("intrinsics.width", "YUYV needs an even width"));
        }
        in_range("screen.distance_m", self.screen.distance_m, 0.05, 100.0)?;
        in_range("screen.width_m", self.screen.width_m, 0.01, 100.0)?;
        in_range("screen.height_m", self.screen.height_m, 0.01, 100.0)?;
        in_range("lighting.level", self.lighting.level, 0.0, 2.0)?;
        for g in self.lighting.gradient_per_m {
            in_range("lighting.gradient_per_m", g, -10.0, 10.0)?;
        }
        if let Some(s) = &self.lighting.shadow {
            in_range("lighting.shadow.depth", s.depth, 0.0, 1.0)?;
            in_range("lighting.shadow.normal_rad", s.normal_rad, -10.0, 10.0)?;
            in_range("lighting.shadow.offset_m", s.offset_m, -100.0, 100.0)?;
            in_range("lighting.shadow.penumbra_m", s.penumbra_m, 1e-4, 100.0)?;
        }
        in_range("lighting.vignetting", self.lighting.vignetting, 0.0, 0.9)?;
        in_range("noise_luma", self.noise_luma, 0.0, 50.0)?;
        in_range("noise_chroma", self.noise_chroma, 0.0, 50.0)?;
        in_range("exposure_s", self.exposure_s, 0.0, 1.0)
    }
}

/// The target on the screen: a triangle with a red dot at its centroid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scene {
    /// Whether the target is shown at all (frames without it test false positives).
    pub visible: bool,
    /// Centroid on the screen (world y, z), m.
    pub centre_m: [f64; 2],
    /// Side of the equilateral triangle, m.
    pub side_m: f64,
    pub dot_radius_m: f64,
    /// Rotation of the triangle about world +x (from y towards z); 0 has a vertex straight up.
    pub roll_rad: f64,
}

impl Default for Scene {
    /// 12 cm triangle with a 1.25 cm-radius dot, upright, centred: ~33 px wide at 1 m in the default camera.
    fn default() -> Self {
        Self {
            visible: true,
            centre_m: [0.0, 0.0],
            side_m: 0.12,
            dot_radius_m: 0.0125,
            roll_rad: 0.0,
        }
    }
}

impl Scene {
    /// Circumradius of the triangle.
    pub fn circumradius(&self) -> f64 {
        self.side_m / 3f64.sqrt()
    }

    /// The triangle's vertices on the screen (y, z), the first one "up" at roll 0.
    pub fn vertices(&self) -> [[f64; 2]; 3] {
        let r = self.circumradius();
        std::array::from_fn(|k| {
            let a = self.roll_rad + k as f64 * 2.0 * std::f64::consts::PI / 3.0;
            // Roll 0 puts the vertex at +z; rotating about +x turns +z towards −y.
            [
                self.centre_m[0] - r * a.sin(),
                self.centre_m[1] + r * a.cos(),
            ]
        })
    }
}

/// Where the target is, seen from a camera: the truth a tracker is scored against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetInCamera {
    /// The centroid (and dot centre) in the camera frame, m.
    pub centre: Vec3,
    pub vertices: [Vec3; 3],
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RenderError {
    #[error("output buffer has {got} bytes, a {width}×{height} YUYV frame needs {need}")]
    BufferSize {
        got: usize,
        need: usize,
        width: u32,
        height: u32,
    },
    #[error("no pose given for the exposure")]
    NoPose,
}

/// Linear reflectances (R, G, B).
const WALL: [f32; 3] = [0.33, 0.31, 0.27];
const SCREEN: [f32; 3] = [0.85, 0.85, 0.85];
const TRIANGLE: [f32; 3] = [0.07, 0.07, 0.07];
const DOT: [f32; 3] = [0.80, 0.10, 0.10];

/// Renders frames for one camera. Keeps an accumulation buffer and the noise generator between frames.
pub struct Renderer {
    cfg: RenderConfig,
    /// Linear RGB radiance per pixel, accumulated over the poses of one exposure.
    acc: Vec<[f32; 3]>,
    /// Sensor vignetting per pixel (a gain ≤ 1).
    vignette: Vec<f32>,
    rng: ChaCha8Rng,
}

impl Renderer {
    pub fn new(cfg: RenderConfig) -> Self {
        let k = cfg.intrinsics;
        let n = k.width as usize * k.height as usize;
        // Fall-off approximated by a quadratic in the radius, normalised to the image corner.
        let corner2 = (k.cx * k.cx / (k.fx * k.fx) + k.cy * k.cy / (k.fy * k.fy)).max(1e-12);
        let vignette = (0..n)
            .map(|i| {
                let nu = ((i % k.width as usize) as f64 - k.cx) / k.fx;
                let nv = ((i / k.width as usize) as f64 - k.cy) / k.fy;
                (1.0 - cfg.lighting.vignetting * (nu * nu + nv * nv) / corner2) as f32
            })
            .collect();
        Self {
            acc: vec![[0.0; 3]; n],
            vignette,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            cfg,
        }
    }

    pub fn config(&self) -> &RenderConfig {
        &self.cfg
    }

    /// Moves the screen (and the target on it) to `distance_m` along x between frames.
    pub fn set_screen_distance(&mut self, distance_m: f64) {
        self.cfg.screen.distance_m = distance_m;
    }

    /// Changes the light on the screen between frames (a moving shadow, a dimmer room). The sensor's
    /// vignetting stays as configured.
    pub fn set_lighting(&mut self, lighting: Lighting) {
        self.cfg.lighting = Lighting {
            vignetting: self.cfg.lighting.vignetting,
            ..lighting
        };
    }

    /// Bytes of one YUYV frame.
    pub fn frame_bytes(&self) -> usize {
        self.acc.len() * 2
    }

    /// Bytes per row.
    pub fn stride(&self) -> u32 {
        self.cfg.intrinsics.width * 2
    }

    /// The header a camera would send with a frame of this renderer (YUYV, its size and stride).
    pub fn frame_header(&self, camera: u32, seq: u64, t_ns: u64) -> FrameHeader {
        FrameHeader {
            seq,
            t_ns,
            camera,
            width: self.cfg.intrinsics.width,
            height: self.cfg.intrinsics.height,
            stride: self.stride(),
            fourcc: FOURCC_YUYV,
            bytes_used: self.frame_bytes() as u32,
            ..FrameHeader::default()
        }
    }

    /// The target's centroid and vertices in the camera frame: the truth for this pose.
    pub fn target_in_camera(
        &self,
        world_from_camera: &Isometry3<f64>,
        scene: &Scene,
    ) -> TargetInCamera {
        let d = self.cfg.screen.distance_m;
        let to_cam = |p: [f64; 2]| {
            world_from_camera
                .inverse_transform_point(&nalgebra::Point3::new(d, p[0], p[1]))
                .coords
        };
        TargetInCamera {
            centre: to_cam(scene.centre_m),
            vertices: scene.vertices().map(to_cam),
        }
    }

    /// Renders one frame seen from a single pose (no motion blur) into `out` (YUYV, stride = 2·width).
    pub fn render_yuyv(
        &mut self,
        world_from_camera: &Isometry3<f64>,
        scene: &Scene,
        out: &mut [u8],
    ) -> Result<(), RenderError> {
        self.render_exposure_yuyv(std::slice::from_ref(world_from_camera), scene, out)
    }

    /// Renders one exposure: the average of the images seen from `poses` (sampled evenly over the exposure
    /// by the caller; one pose = no blur).
    pub fn render_exposure_yuyv(
        &mut self,
        poses: &[Isometry3<f64>],
        scene: &Scene,
        out: &mut [u8],
    ) -> Result<(), RenderError> {
        let k = self.cfg.intrinsics;
        let need = self.frame_bytes();
        if out.len() != need {
            return Err(RenderError::BufferSize {
                got: out.len(),
                need,
                width: k.width,
                height: k.height,
            });
        }
        if poses.is_empty() {
            return Err(RenderError::NoPose);
        }
        self.acc.fill([0.0; 3]);
        for pose in poses {
            self.accumulate(pose, scene);
        }
        self.encode(1.0 / poses.len() as f32, out);
        Ok(())
    }

    /// Adds the radiance seen from one pose to `acc`.
    fn accumulate(&mut self, pose: &Isometry3<f64>, scene: &Scene) {
        let k = self.cfg.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let screen = self.cfg.screen;
        let light = self.cfg.lighting;
        let rot = pose.rotation.to_rotation_matrix();
        let p = pose.translation.vector;
        // The world ray through pixel (u, v) is affine in u and v: r = r0 + u·du + v·dv.
        let du = rot * Vec3::new(0.0, -1.0 / k.fx, 0.0);
        let dv = rot * Vec3::new(0.0, 0.0, -1.0 / k.fy);
        let r0 = rot * Vec3::new(1.0, k.cx / k.fx, k.cy / k.fy);

        // Screen size of one pixel near the target, for the anti-aliasing ramp.
        let truth = self.target_in_camera(pose, scene);
        let target_px = k.direction_to_pixel(&truth.centre);
        let metres_per_px = truth.centre.norm() / k.fx.min(k.fy);
        let inv_m = 1.0 / metres_per_px.max(1e-9);
        // Image box outside which the target cannot be (its circumcircle plus the ramp).
        let reach_px = scene.circumradius() * inv_m * 1.2 + 3.0;
        let target_box = target_px.filter(|_| scene.visible).map(|c| {
            [
                c[0] - reach_px,
                c[0] + reach_px,
                c[1] - reach_px,
                c[1] + reach_px,
            ]
        });
        let (sin_r, cos_r) = scene.roll_rad.sin_cos();
        let inradius = scene.circumradius() / 2.0;
        let shadow = light.shadow.map(|s| (s, s.normal_rad.sin_cos()));

        for v in 0..h {
            let row = r0 + dv * v as f64;
            let in_box_v = target_box.is_some_and(|b| (v as f64) >= b[2] && (v as f64) <= b[3]);
            for u in 0..w {
                let ray = row + du * u as f64;
                let mut rgb = WALL;
                let mut illum = light.level * 0.8;
                if ray.x > 1e-9 {
                    let t = (screen.distance_m - p.x) / ray.x;
                    let y = p.y + t * ray.y;
                    let z = p.z + t * ray.z;
                    // Screen rectangle: coverage from the signed distance to its border.
                    let out_y = y.abs() - screen.width_m / 2.0;
                    let out_z = z.abs() - screen.height_m / 2.0;
                    let c_screen = coverage(out_y.max(out_z) * inv_m);
                    if c_screen > 0.0 {
                        let mut surf = mix(WALL, SCREEN, c_screen);
                        if in_box_v
                            && target_box.is_some_and(|b| (u as f64) >= b[0] && (u as f64) <= b[1])
                        {
                            let (dy, dz) = (y - scene.centre_m[0], z - scene.centre_m[1]);
                            // Into the triangle's own frame (vertex up).
                            let ly = cos_r * dy + sin_r * dz;
                            let lz = -sin_r * dy + cos_r * dz;
                            let edge = (-lz)
                                .max(0.866_025_403_784_438_6 * ly + 0.5 * lz)
                                .max(-0.866_025_403_784_438_6 * ly + 0.5 * lz);
                            let c_tri = coverage((edge - inradius) * inv_m);
                            if c_tri > 0.0 {
                                surf = mix(surf, TRIANGLE, c_tri);
                                let c_dot = coverage(
                                    ((dy * dy + dz * dz).sqrt() - scene.dot_radius_m) * inv_m,
                                );
                                if c_dot > 0.0 {
                                    surf = mix(surf, DOT, c_dot);
                                }
                            }
                        }
                        rgb = surf;
                        illum = light.level
                            * (1.0 + light.gradient_per_m[0] * y + light.gradient_per_m[1] * z);
                        if let Some((s, (sn, cs))) = shadow {
                            let along = (cs * y + sn * z - s.offset_m) / s.penumbra_m;
                            illum *= 1.0 - s.depth * smoothstep(along + 0.5);
                        }
                    }
                }
                let gain = illum.max(0.0) as f32 * self.vignette[v * w + u];
                let a = &mut self.acc[v * w + u];
                for c in 0..3 {
                    a[c] += rgb[c] * gain;
                }
            }
        }
    }

    /// Converts the accumulated radiance to 8-bit YUYV (BT.601 full range, chroma averaged over each pixel
    /// pair) with sensor noise.
    fn encode(&mut self, scale: f32, out: &mut [u8]) {
        let (nl, nc) = (self.cfg.noise_luma as f32, self.cfg.noise_chroma as f32);
        for (pair, px) in out.chunks_exact_mut(4).zip(self.acc.chunks_exact(2)) {
            let noise = self.rng.next_u64();
            let noise2 = self.rng.next_u64();
            let s = |x: [f32; 3]| x.map(|c| c * scale * 255.0);
            let (a, b) = (s(px[0]), s(px[1]));
            let y = |c: [f32; 3]| 0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2];
            let m = [
                (a[0] + b[0]) / 2.0,
                (a[1] + b[1]) / 2.0,
                (a[2] + b[2]) / 2.0,
            ];
            let cb = 128.0 - 0.168_736 * m[0] - 0.331_264 * m[1] + 0.5 * m[2];
            let cr = 128.0 + 0.5 * m[0] - 0.418_688 * m[1] - 0.081_312 * m[2];
            pair[0] = to_u8(y(a) + nl * gauss(noise as u32));
            pair[1] = to_u8(cb + nc * gauss((noise >> 32) as u32));
            pair[2] = to_u8(y(b) + nl * gauss(noise2 as u32));
            pair[3] = to_u8(cr + nc * gauss((noise2 >> 32) as u32));
        }
    }
}

/// Coverage of a pixel by a shape from the signed distance of its centre to the edge, in pixels
/// (negative inside): a one-pixel linear ramp.
fn coverage(signed_px: f64) -> f32 {
    (0.5 - signed_px).clamp(0.0, 1.0) as f32
}

fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// A cheap approximately normal deviate (unit variance) from 32 random bits: the sum of four bytes.
fn gauss(bits: u32) -> f32 {
    let s = (bits & 0xff) + ((bits >> 8) & 0xff) + ((bits >> 16) & 0xff) + (bits >> 24);
    (s as f32 - 510.0) / 147.8
}

/// Rounds to the nearest level (`f32::round` is a libm call on baseline x86-64; this is two instructions).
fn to_u8(x: f32) -> u8 {
    (x.clamp(0.0, 255.0) + 0.5) as u8
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn quiet() -> RenderConfig {
        RenderConfig {
            noise_luma: 0.0,
            noise_chroma: 0.0,
            ..RenderConfig::default()
        }
    }

    fn luma(frame: &[u8], w: usize, u: usize, v: usize) -> u8 {
        frame[(v * w + u) * 2]
    }

    fn cr(frame: &[u8], w: usize, u: usize, v: usize) -> u8 {
        frame[(v * w + (u & !1)) * 2 + 3]
    }

    #[test]
    fn centred_target_draws_red_dot_in_dark_triangle_on_bright_screen() {
        let mut r = Renderer::new(quiet());
        let mut f = vec![0u8; r.frame_bytes()];
        r.render_yuyv(&Isometry3::identity(), &Scene::default(), &mut f)
            .unwrap();
        let k = r.config().intrinsics;
        let (cu, cv) = (k.cx.round() as usize, k.cy.round() as usize);
        assert!(
            cr(&f, 320, cu, cv) > 180,
            "dot is red: Cr {}",
            cr(&f, 320, cu, cv)
        );
        // Half-way between the dot and the bottom edge: dark triangle, neutral chroma.
        let below = cv + 7;
        assert!(luma(&f, 320, cu, below) < 40);
        assert!((cr(&f, 320, cu, below) as i32 - 128).abs() < 4);
        // Well outside the triangle: bright screen.
        assert!(luma(&f, 320, cu + 40, cv) > 150);
        // Beyond the screen's edge (a 45° camera at 1 m sees ±0.41 m; the screen is ±0.6 m wide): wall
        // is only reached when the camera turns.
        let turned = Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.7),
        );
        r.render_yuyv(&turned, &Scene::default(), &mut f).unwrap();
        assert!(
            luma(&f, 320, 10, cv) < 100,
            "left part of the image sees the wall"
        );
    }

    #[test]
    fn target_moves_the_right_way_in_the_image() {
        let r = Renderer::new(quiet());
        let k = r.config().intrinsics;
        let scene = Scene {
            centre_m: [0.05, 0.02],
            ..Scene::default()
        };
        let t = r.target_in_camera(&Isometry3::identity(), &scene);
        let px = k.direction_to_pixel(&t.centre).unwrap();
        // Left (+y) → smaller u; up (+z) → smaller v.
        assert!(px[0] < k.cx - 10.0 && px[1] < k.cy - 3.0, "{px:?}");
        // Camera translated left by the same amount: the target is back at the centre.
        let pose = Isometry3::translation(0.0, 0.05, 0.02);
        let t = r.target_in_camera(&pose, &scene);
        let px = k.direction_to_pixel(&t.centre).unwrap();
        assert!((px[0] - k.cx).abs() < 1e-9 && (px[1] - k.cy).abs() < 1e-9);
    }

    #[test]
    fn invisible_target_leaves_no_red() {
        let mut r = Renderer::new(RenderConfig::default());
        let mut f = vec![0u8; r.frame_bytes()];
        let scene = Scene {
            visible: false,
            ..Scene::default()
        };
        r.render_yuyv(&Isometry3::identity(), &scene, &mut f)
            .unwrap();
        let max_cr = f.chunks_exact(4).map(|p| p[3]).max().unwrap();
        assert!(max_cr < 150, "max Cr {max_cr}");
    }

    #[test]
    fn noise_is_deterministic_from_the_seed_and_has_the_configured_size() {
        let cfg = RenderConfig {
            lighting: Lighting {
                shadow: None,
                gradient_per_m: [0.0, 0.0],
                vignetting: 0.0,
                ..RenderConfig::default().lighting
            },
            ..RenderConfig::default()
        };
        let scene = Scene {
            visible: false,
            ..Scene::default()
        };
        let mut a = Renderer::new(cfg);
        let mut b = Renderer::new(cfg);
        let (mut fa, mut fb) = (vec![0u8; a.frame_bytes()], vec![0u8; b.frame_bytes()]);
        a.render_yuyv(&Isometry3::identity(), &scene, &mut fa)
            .unwrap();
        b.render_yuyv(&Isometry3::identity(), &scene, &mut fb)
            .unwrap();
        assert_eq!(fa, fb);
        let ys: Vec<f64> = fa.iter().step_by(2).map(|&y| y as f64).collect();
        let mean = ys.iter().sum::<f64>() / ys.len() as f64;
        let sd = (ys.iter().map(|y| (y - mean).powi(2)).sum::<f64>() / ys.len() as f64).sqrt();
        assert!((1.5..2.6).contains(&sd), "luma noise sd {sd}");
    }

    #[test]
    fn motion_blur_smears_the_dot() {
        let mut r = Renderer::new(quiet());
        let k = r.config().intrinsics;
        let mut sharp = vec![0u8; r.frame_bytes()];
        let mut blurred = vec![0u8; r.frame_bytes()];
        let scene = Scene::default();
        r.render_yuyv(&Isometry3::identity(), &scene, &mut sharp)
            .unwrap();
        // The camera slides 2 cm to the left during the exposure: ~7 px of smear.
        let poses: Vec<_> = (0..8)
            .map(|i| Isometry3::translation(0.0, 0.02 * i as f64 / 7.0, 0.0))
            .collect();
        r.render_exposure_yuyv(&poses, &scene, &mut blurred)
            .unwrap();
        let w = k.width as usize;
        let v = k.cy.round() as usize;
        let red_width = |f: &[u8]| (0..w).filter(|&u| cr(f, w, u, v) > 140).count();
        assert!(red_width(&blurred) > red_width(&sharp) + 2);
    }

    #[test]
    fn wrong_buffer_is_an_error() {
        let mut r = Renderer::new(quiet());
        let mut f = vec![0u8; 10];
        let e = r.render_yuyv(&Isometry3::identity(), &Scene::default(), &mut f);
        assert!(matches!(
            e,
            Err(RenderError::BufferSize { need: 153600, .. })
        ));
    }

    #[test]
    fn default_config_is_valid() {
        assert!(RenderConfig::default().validate().is_ok());
        let odd = RenderConfig {
            intrinsics: Intrinsics::from_hfov(321, 240, 0.8),
            ..RenderConfig::default()
        };
        assert_eq!(odd.validate().unwrap_err().key, "intrinsics.width");
    }
}
