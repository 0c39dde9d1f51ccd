//! The triangle around the dot: its roll from the third-order moment of its darkness, its corners from
//! that roll and its area.
//!
//! Darkness is measured against the local white of the screen, an affine fit to a ring of pixels just
//! outside the triangle, so a light gradient or a soft shadow across the target does not tilt it. In the
//! tangent plane of the line of sight (see `tangent`), an equilateral triangle whose vertex points at
//! arg w = ρ has Σ d·w³ = |…|·e^{3iρ}; the dot at the centroid is round and adds nothing to that moment.

use crate::dot::Dot;
use crate::frame::Yuyv;
use crate::tangent::{TangentFrame, cube};
use gaze_common::geometry::{Intrinsics, Vec3, look_rotation};

/// |Σ w³| / Σ |w|³ over a filled equilateral triangle about its centroid (a disc gives 0).
const TRIANGLE_C3_RATIO: f64 = 0.6589;
/// Rays cast from the dot to find the triangle's extent.
const RAYS: usize = 24;

/// The triangle as found in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Triangle {
    /// Roll about the line of sight, radians in (−60°, 60°] (see `tangent`).
    pub roll: f64,
    /// Corners in pixels, the first the one nearest "up".
    pub corners: [[f64; 2]; 3],
    /// How much the dark region looks like an equilateral triangle, 0..1.
    pub triangularity: f64,
}

/// Measures the triangle around a found dot; `None` if there is no triangle-shaped dark region around it,
/// or it is cut by the image border.
pub fn measure(f: &Yuyv, k: &Intrinsics, dot: &Dot) -> Option<Triangle> {
    let [cu, cv] = dot.centre;
    let inside = |u: f64, v: f64| {
        u >= 0.0 && v >= 0.0 && u <= (f.width - 1) as f64 && v <= (f.height - 1) as f64
    };
    let luma = |u: f64, v: f64| f.y(u.round() as usize, v.round() as usize) as f64;
    let dir = |i: usize| {
        let a = i as f64 * std::f64::consts::TAU / RAYS as f64;
        (a.cos(), a.sin())
    };

    // Dark level just outside the dot.
    let r_dark = dot.radius * 1.7 + 1.0;
    let mut dark = 0.0;
    for i in 0..RAYS {
        let (c, s) = dir(i);
        let (u, v) = (cu + r_dark * c, cv + r_dark * s);
        if !inside(u, v) {
            return None;
        }
        dark += luma(u, v);
    }
    dark /= RAYS as f64;

    // Extent: march out along each ray until the screen's brightness.
    let bright = 2.0 * dark + 25.0;
    let mut reach: f64 = 0.0;
    for i in 0..RAYS {
        let (c, s) = dir(i);
        let mut r = r_dark;
        loop {
            let (u, v) = (cu + r * c, cv + r * s);
            if !inside(u, v) {
                return None;
            }
            if luma(u, v) > bright {
                break;
            }
            r += 1.0;
            if r > 60.0 * dot.radius + 20.0 {
                return None;
            }
        }
        reach = reach.max(r);
    }
    if reach < 2.0 * dot.radius {
        return None;
    }

    // White of the screen around the triangle: affine fit W = a + b·du + c·dv on a ring.
    let r_win = 1.3 * reach + 2.0;
    let r_ring = r_win + 3.0;
    let (u0, u1) = ((cu - r_ring).floor(), (cu + r_ring).ceil());
    let (v0, v1) = ((cv - r_ring).floor(), (cv + r_ring).ceil());
    if !inside(u0, v0) || !inside(u1, v1) {
        return None;
    }
    let (u0, u1, v0, v1) = (u0 as usize, u1 as usize, v0 as usize, v1 as usize);
    let mut ata = [[0.0f64; 3]; 3];
    let mut atb = [0.0f64; 3];
    for v in v0..=v1 {
        for u in u0..=u1 {
            let (du, dv) = (u as f64 - cu, v as f64 - cv);
            let r2 = du * du + dv * dv;
            if r2 >= r_win * r_win && r2 <= r_ring * r_ring {
                let x = [1.0, du, dv];
                let y = f.y(u, v) as f64;
                for i in 0..3 {
                    atb[i] += x[i] * y;
                    for j in 0..3 {
                        ata[i][j] += x[i] * x[j];
                    }
                }
            }
        }
    }
    let [wa, wb, wc] = solve3(ata, atb)?;
    if wa <= dark + 10.0 {
        return None;
    }
    let black_ratio = (dark / wa).clamp(0.0, 0.9);

    // Darkness over the window. Only the triangle and the pixels touching it count: the screen around it
    // is 0 only as far as the white fit is right, and there its errors would weigh with |w|³.
    let (nu, nv) = (u1 - u0 + 1, v1 - v0 + 1);
    let mut dark_map = vec![f64::NAN; nu * nv];
    for v in v0..=v1 {
        for u in u0..=u1 {
            let (du, dv) = (u as f64 - cu, v as f64 - cv);
            if du * du + dv * dv < r_win * r_win {
                let white = wa + wb * du + wc * dv;
                dark_map[(v - v0) * nu + (u - u0)] =
                    (white - f.y(u, v) as f64) / (white * (1.0 - black_ratio));
            }
        }
    }
    let solid = |i: usize, j: usize| dark_map[j * nu + i] > 0.5;
    // Moments in the tangent plane (scaled by fx to pixel-like units).
    let t = TangentFrame::new(&k.pixel_to_direction(dot.centre));
    let (mut m0, mut c3r, mut c3i, mut m3) = (0.0, 0.0, 0.0, 0.0);
    for j in 1..nv - 1 {
        for i in 1..nu - 1 {
            let d = dark_map[j * nu + i];
            if d.is_nan()
                || !(solid(i, j)
                    || solid(i - 1, j)
                    || solid(i + 1, j)
                    || solid(i, j - 1)
                    || solid(i, j + 1))
            {
                continue;
            }
            let (a, b) = t.w_pixel(k, (u0 + i) as f64, (v0 + j) as f64);
            let (a, b) = (a * k.fx, b * k.fx);
            let (p, q) = cube(a, b);
            m0 += d;
            c3r += d * p;
            c3i += d * q;
            m3 += d * (a * a + b * b).powf(1.5);
        }
    }
    if m0 <= 0.0 || m3 <= 0.0 {
        return None;
    }
    let triangularity = ((c3r * c3r + c3i * c3i).sqrt() / m3 / TRIANGLE_C3_RATIO).clamp(0.0, 1.0);
    // Circumradius from the area (3√3/4·R²), checked against the extent found by the rays.
    let radius = (4.0 * m0 / (3.0 * 3f64.sqrt())).sqrt();
    if triangularity < 0.6 || !(0.7..=1.3).contains(&(reach / radius)) {
        return None;
    }
    let roll = c3i.atan2(c3r) / 3.0;
    let look = look_rotation(&k.pixel_to_direction(dot.centre));
    let mut corners = [[0.0; 2]; 3];
    for (i, c) in corners.iter_mut().enumerate() {
        let a = roll + i as f64 * std::f64::consts::TAU / 3.0;
        // w = z − i·y in the tangent plane.
        let (z, y) = (radius * a.cos() / k.fx, -radius * a.sin() / k.fx);
        *c = k.direction_to_pixel(&(look * Vec3::new(1.0, y, z)))?;
    }
    Some(Triangle {
        roll,
        corners,
        triangularity,
    })
}

/// Solves a 3×3 system by Cramer's rule; `None` if it is singular.
fn solve3(a: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(a);
    if d.abs() < 1e-12 {
        return None;
    }
    Some(std::array::from_fn(|c| {
        let mut m = a;
        for r in 0..3 {
            m[r][c] = b[r];
        }
        det(m) / d
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solve3_solves() {
        let a = [[2.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 4.0]];
        let x = [1.0, -2.0, 0.5];
        let b = std::array::from_fn(|r| (0..3).map(|c| a[r][c] * x[c]).sum());
        let got = solve3(a, b).unwrap();
        for i in 0..3 {
            assert!((got[i] - x[i]).abs() < 1e-12);
        }
        assert!(solve3([[1.0; 3]; 3], b).is_none());
    }
}
