//! Exact geometric predicates on mesh coordinates.
//!
//! Mesh positions are f32; they are widened to f64, which is exact, and handed to
//! Shewchuk's adaptive predicates (the `robust` crate). Those are exact for every f64
//! input that neither overflows nor underflows, and f32-range inputs can do neither
//! (cubes of f32 magnitudes stay far inside the f64 exponent range). The adaptive
//! stage only runs when the floating-point estimate is too close to zero to trust,
//! so the common case costs one determinant.
use std::cmp::Ordering;

use glam::Vec3;
use robust::{Coord, Coord3D};

#[inline]
fn c3(p: Vec3) -> Coord3D<f32> {
    Coord3D { x: p.x, y: p.y, z: p.z }
}

/// Sign of the orientation of `d` relative to the plane through `a`, `b`, `c`:
/// `Equal` exactly when the four points are coplanar. The two strict signs tell the
/// two sides apart; which is which only matters relative to another call.
#[inline]
pub fn orient3d(a: Vec3, b: Vec3, c: Vec3, d: Vec3) -> Ordering {
    sign(robust::orient3d(c3(a), c3(b), c3(c), c3(d)))
}

/// Sign of the 2D orientation of `c` relative to the directed line `a`→`b`:
/// `Greater` for counter-clockwise, `Equal` exactly when collinear.
#[inline]
pub fn orient2d(a: [f32; 2], b: [f32; 2], c: [f32; 2]) -> Ordering {
    let p = |q: [f32; 2]| Coord { x: q[0], y: q[1] };
    sign(robust::orient2d(p(a), p(b), p(c)))
}

#[inline]
fn sign(x: f64) -> Ordering {
    x.partial_cmp(&0.0).unwrap_or(Ordering::Equal)
}

/// A coordinate plane to project onto: the two kept axes of a 3D point.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Projection {
    u: usize,
    v: usize,
}

impl Projection {
    /// Drops the coordinate `dropped` (0 = x, 1 = y, 2 = z).
    pub fn dropping(dropped: usize) -> Self {
        match dropped {
            0 => Projection { u: 1, v: 2 },
            1 => Projection { u: 2, v: 0 },
            _ => Projection { u: 0, v: 1 },
        }
    }

    #[inline]
    pub fn apply(self, p: Vec3) -> [f32; 2] {
        [p[self.u], p[self.v]]
    }

    /// The first coordinate plane on which triangle `a b c` keeps a non-zero area,
    /// or `None` if the triangle is exactly degenerate. Projecting points of the
    /// triangle's plane onto it is a bijection, so 2D predicates on the projections
    /// decide the same questions exactly.
    pub fn for_triangle(a: Vec3, b: Vec3, c: Vec3) -> Option<Self> {
        (0..3).rev().map(Projection::dropping).find(|p| orient2d(p.apply(a), p.apply(b), p.apply(c)) != Ordering::Equal)
    }
}

/// True when `a`, `b`, `c` lie exactly on one line (including coincident points),
/// i.e. the triangle has exactly zero area. The cross product is zero exactly when
/// each of its components, the 2D orientations of the three coordinate-plane
/// projections, is zero, so three exact orient2d calls decide it.
#[inline]
pub fn collinear(a: Vec3, b: Vec3, c: Vec3) -> bool {
    Projection::for_triangle(a, b, c).is_none()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn collinear_far_from_origin_is_exact() {
        // 1e4 + small steps: the f32 grid spacing there is ~1e-3, so pick representable values.
        let o = Vec3::new(10000.0, 10000.0, 10000.0);
        let d = Vec3::new(0.5, 0.25, 0.125);
        assert!(collinear(o, o + d, o + d * 2.0));
        // One ulp off the line is not collinear.
        let mut off = o + d * 2.0;
        off.z = f32::from_bits(off.z.to_bits() + 1);
        assert!(!collinear(o, o + d, off));
        assert!(collinear(o, o, Vec3::ONE));
    }

    #[test]
    fn orient3d_detects_exact_coplanarity() {
        let a = Vec3::new(0.1, 0.2, 0.3);
        let b = Vec3::new(1.7, -0.4, 0.9);
        let c = Vec3::new(-3.3, 2.2, 0.05);
        assert_eq!(orient3d(a, b, c, a), Ordering::Equal);
        let up = orient3d(a, b, c, a + (b - a).cross(c - a));
        let down = orient3d(a, b, c, a - (b - a).cross(c - a));
        assert_ne!(up, Ordering::Equal);
        assert_eq!(up, down.reverse());
    }
}
