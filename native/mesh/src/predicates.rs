//! Exact geometric predicates on mesh coordinates.
//!
//! Mesh positions are f32; they are widened to f64, which is exact, and handed to
//! Shewchuk's adaptive predicates (the `robust` crate). Those are exact for every f64
//! input that neither overflows nor underflows, and f32-range inputs can do neither
//! (cubes of f32 magnitudes stay far inside the f64 exponent range). The adaptive
//! stage only runs when the floating-point estimate is too close to zero to trust,
//! so the common case costs one determinant.
use std::cmp::Ordering;

use glam::{DVec3, Vec3};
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

/// [`orient3d`] kept out of line: the rare fallback of [`PlaneFilter`].
#[cold]
#[inline(never)]
pub fn orient3d_exact(a: Vec3, b: Vec3, c: Vec3, d: Vec3) -> Ordering {
    orient3d(a, b, c, d)
}

/// A triangle's plane, precomputed once for many exact side tests against it (the
/// self-intersection narrow phase tests each face against a dozen neighbours),
/// without the corners themselves, which the caller keeps (24 bytes per face).
///
/// [`PlaneFilter::side`] evaluates the same determinant as [`orient3d`] with the
/// triangle's normal computed once (in f64, then stored as f32), and trusts the
/// result only beyond a forward error bound that covers both the f64 evaluation
/// (Shewchuk's bound, ~8ε of the permanent) and the f32 rounding of the normal
/// (2⁻²⁴ of it), doubled for margin. Anything closer to zero, and any triangle
/// whose normal is outside the f32 normal range, is decided by the exact adaptive
/// predicate.
#[derive(Clone, Copy, Debug)]
pub struct PlaneFilter {
    normal: Vec3,
    /// Upper bounds of the |minor| sums: the permanent is `weights · |q − corner0|`.
    weights: Vec3,
}

/// 2 × (2⁻²⁴ + 8·2⁻⁵³): the relative error of `side`'s estimate, doubled.
const SIDE_BOUND: f64 = 1.0 / (1u64 << 23) as f64;

impl PlaneFilter {
    pub fn new(corners: [Vec3; 3]) -> Self {
        let [a, b, c] = corners.map(|p| p.as_dvec3());
        let (e1, e2) = (b - a, c - a);
        let normal = e1.cross(e2);
        let weights = DVec3::new(
            (e1.y * e2.z).abs() + (e1.z * e2.y).abs(),
            (e1.z * e2.x).abs() + (e1.x * e2.z).abs(),
            (e1.x * e2.y).abs() + (e1.y * e2.x).abs(),
        );
        // The relative f32 rounding bound needs normal components that are zero or
        // comfortably normal, and weights that stay finite.
        let in_range = |x: f64| x == 0.0 || (1e-30..=1e30).contains(&x.abs());
        let filterable = normal.to_array().iter().all(|&x| in_range(x)) && weights.max_element() <= 1e30;
        let round_up = |x: f64| {
            let y = x as f32;
            if (y as f64) < x { f32::from_bits(y.to_bits() + 1) } else { y }
        };
        let weights = if filterable {
            Vec3::new(round_up(weights.x), round_up(weights.y), round_up(weights.z))
        } else {
            // An infinite permanent sends every query to the exact predicate.
            Vec3::splat(f32::INFINITY)
        };
        PlaneFilter { normal: normal.as_vec3(), weights }
    }

    /// Exactly `orient3d(corners[0], corners[1], corners[2], q)`, where `corners`
    /// are the ones this filter was made from.
    #[inline]
    pub fn side(&self, corners: &[Vec3; 3], q: Vec3) -> Ordering {
        match self.filtered_side(corners[0], q) {
            Some(side) => side,
            None => orient3d_exact(corners[0], corners[1], corners[2], q),
        }
    }

    /// The sign of `orient3d(corner0, corner1, corner2, q)` when the filter can
    /// certify it from `corner0` (the first corner this filter was made from)
    /// alone; `None` when only the exact predicate can decide.
    #[inline(always)]
    pub fn filtered_side(&self, corner0: Vec3, q: Vec3) -> Option<Ordering> {
        let d = q.as_dvec3() - corner0.as_dvec3();
        // orient3d(a, b, c, q) = −((b − a) × (c − a)) · (q − a)
        let det = -self.normal.as_dvec3().dot(d);
        let permanent = self.weights.as_dvec3().dot(d.abs());
        // NaN (infinite weights times a zero offset) fails the test, as it should.
        (det.abs() > SIDE_BOUND * permanent).then(|| sign(det))
    }
}

/// A triangle with its [`PlaneFilter`].
#[derive(Clone, Copy, Debug)]
pub struct TrianglePlane {
    pub corners: [Vec3; 3],
    filter: PlaneFilter,
}

impl TrianglePlane {
    pub fn new(corners: [Vec3; 3]) -> Self {
        TrianglePlane { corners, filter: PlaneFilter::new(corners) }
    }

    /// The triangle `corners` with the filter made from those same corners.
    #[inline]
    pub fn from_parts(corners: [Vec3; 3], filter: PlaneFilter) -> Self {
        TrianglePlane { corners, filter }
    }

    /// Exactly `orient3d(corners[0], corners[1], corners[2], q)`.
    #[inline]
    pub fn side(&self, q: Vec3) -> Ordering {
        self.filter.side(&self.corners, q)
    }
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

    #[test]
    fn triangle_plane_side_equals_orient3d() {
        let mut seed = 42u64;
        let mut rnd = |scale: f32| {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((seed >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * scale
        };
        for round in 0..20000 {
            let scale = [1.0, 1e-3, 1e4, 1e-18, 1e18][round % 5];
            let t = [Vec3::new(rnd(scale), rnd(scale), rnd(scale)), Vec3::new(rnd(scale), rnd(scale), rnd(scale)), Vec3::new(rnd(scale), rnd(scale), rnd(scale))];
            let plane = TrianglePlane::new(t);
            // Random points, and points exactly or nearly on the plane (corners, edge midpoints).
            let mid = (t[0] + t[1]) * 0.5;
            let near = Vec3::new(mid.x, mid.y, f32::from_bits(mid.z.to_bits() ^ 1));
            for q in [Vec3::new(rnd(scale), rnd(scale), rnd(scale)), t[0], t[2], mid, near] {
                assert_eq!(plane.side(q), orient3d(t[0], t[1], t[2], q), "{t:?} {q:?}");
            }
        }
    }
}
