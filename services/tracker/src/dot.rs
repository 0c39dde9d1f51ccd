//! The red dot: found by its chroma, located by the chroma-weighted centroid with sub-pixel accuracy.
//!
//! YUYV carries one Cr per pixel pair; the renderer (and a camera's box-filtering sensor) averages the pair,
//! so a pair's chroma sits at u = 2·pair + 0.5. Weights are the excess of Cr over the local background
//! (estimated on the window's border), not clipped: clipping would bias the edges, and zero-mean noise
//! cancels in the centroid.

use crate::frame::Yuyv;

/// Cr above the background that only the red dot reaches (the screen and triangle are neutral, Cr ≈ 128).
const CR_THRESHOLD: i32 = 40;
/// Fewest strong pixel pairs that make a dot.
const MIN_PAIRS: usize = 3;
/// A dot's bounding box covers 4/π of its area; much more means several red things or a smear.
const MAX_BOX_FILL_RATIO: f64 = 3.0;

/// The dot as found in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dot {
    /// Sub-pixel centre (u right, v down).
    pub centre: [f64; 2],
    /// Radius of a disc of the same area, pixels.
    pub radius: f64,
    /// How disc-like the strong region is, 0..1.
    pub compactness: f64,
}

/// Finds the single red dot, or `None` if there is none, it is cut by the image border, or the red
/// region is not one compact blob (never a guess).
pub fn find(f: &Yuyv) -> Option<Dot> {
    let pairs = f.width / 2;
    // Coarse pass: every strong pair.
    let (mut n, mut su, mut sv) = (0usize, 0usize, 0usize);
    let (mut u0, mut u1, mut v0, mut v1) = (usize::MAX, 0, usize::MAX, 0);
    for v in 0..f.height {
        let row = f.row(v);
        for p in 0..pairs {
            if row[4 * p + 3] as i32 - 128 >= CR_THRESHOLD {
                n += 1;
                su += p;
                sv += v;
                u0 = u0.min(p);
                u1 = u1.max(p);
                v0 = v0.min(v);
                v1 = v1.max(v);
            }
        }
    }
    if n < MIN_PAIRS {
        return None;
    }
    let area = 2.0 * n as f64;
    let box_area = (2.0 * (u1 - u0 + 1) as f64) * (v1 - v0 + 1) as f64;
    if box_area > MAX_BOX_FILL_RATIO * area + 8.0 {
        return None;
    }
    let radius = (area / std::f64::consts::PI).sqrt();
    let (cp, cv) = (su as f64 / n as f64, sv as f64 / n as f64);

    // Fine pass: a window around the blob with room for the anti-aliased edge.
    let half = radius + 3.0;
    let pv0 = (cv - half).floor();
    let pv1 = (cv + half).ceil();
    let pp0 = (cp - half / 2.0).floor();
    let pp1 = (cp + half / 2.0).ceil();
    if pv0 < 0.0 || pp0 < 0.0 || pv1 >= f.height as f64 || pp1 >= pairs as f64 {
        return None;
    }
    let (pv0, pv1, pp0, pp1) = (pv0 as usize, pv1 as usize, pp0 as usize, pp1 as usize);
    let (mut border, mut nb) = (0u32, 0u32);
    for v in pv0..=pv1 {
        for p in pp0..=pp1 {
            if v == pv0 || v == pv1 || p == pp0 || p == pp1 {
                border += f.cr(p, v) as u32;
                nb += 1;
            }
        }
    }
    let bg = border as f64 / nb as f64;
    let (mut w, mut wu, mut wv) = (0.0, 0.0, 0.0);
    for v in pv0 + 1..pv1 {
        let row = f.row(v);
        for p in pp0 + 1..pp1 {
            let x = row[4 * p + 3] as f64 - bg;
            w += x;
            wu += x * (2 * p) as f64;
            wv += x * v as f64;
        }
    }
    if w <= 0.0 {
        return None;
    }
    let ellipse = std::f64::consts::FRAC_PI_4 * box_area;
    Some(Dot {
        centre: [wu / w + 0.5, wv / w],
        radius,
        compactness: (area / ellipse).min(ellipse / area).clamp(0.0, 1.0),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::msg::{FOURCC_YUYV, FrameHeader};

    const W: usize = 80;
    const H: usize = 60;

    /// A grey frame with red discs (Cr raised in proportion to each pixel pair's coverage, 4×4 supersampled).
    fn frame(discs: &[(f64, f64, f64)]) -> Vec<u8> {
        let mut f = vec![0u8; W * H * 2];
        for v in 0..H {
            for p in 0..W / 2 {
                let mut cover = 0.0;
                for s in 0..32 {
                    let u = 2.0 * p as f64 + (s % 8) as f64 / 4.0 + 0.125 - 0.5;
                    let y = v as f64 + (s / 8) as f64 / 4.0 + 0.125 - 0.5;
                    if discs.iter().any(|&(cu, cv, r)| (u - cu).hypot(y - cv) < r) {
                        cover += 1.0 / 32.0;
                    }
                }
                let i = (v * W + 2 * p) * 2;
                f[i..i + 4].copy_from_slice(&[150, 128, 150, (128.0 + 90.0 * cover) as u8]);
            }
        }
        f
    }

    fn find_in(data: &[u8]) -> Option<Dot> {
        let hdr = FrameHeader {
            width: W as u32,
            height: H as u32,
            stride: 2 * W as u32,
            fourcc: FOURCC_YUYV,
            bytes_used: data.len() as u32,
            ..FrameHeader::default()
        };
        find(&Yuyv::new(&hdr, data, W as u32, H as u32).unwrap())
    }

    #[test]
    fn one_dot_is_found_at_its_centre() {
        let d = find_in(&frame(&[(30.3, 25.6, 5.0)])).unwrap();
        assert!(
            (d.centre[0] - 30.3).abs() < 0.15 && (d.centre[1] - 25.6).abs() < 0.15,
            "{d:?}"
        );
        assert!((d.radius - 5.0).abs() < 1.0, "{d:?}");
        assert!(d.compactness > 0.8, "{d:?}");
    }

    #[test]
    fn two_red_things_are_not_a_target() {
        assert_eq!(
            find_in(&frame(&[(20.0, 20.0, 4.0), (60.0, 40.0, 4.0)])),
            None
        );
    }

    #[test]
    fn no_red_is_not_a_target() {
        assert_eq!(find_in(&frame(&[])), None);
    }
}
