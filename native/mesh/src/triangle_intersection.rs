//! Exact triangle–triangle intersection for the self-intersection check.
//!
//! Triangles are closed point sets. Two faces of a mesh "intersect" when they have a
//! point in common beyond the corners they share, where corners are shared when
//! their positions are equal (so faces of an unwelded seam, which meet along an edge
//! with distinct vertex indices, are treated exactly like welded neighbours; the
//! unwelded check reports the seam itself). Every decision goes through the exact
//! predicates of [`crate::predicates`], so there are no tolerance-dependent false
//! positives on adjacent faces and coplanar overlaps are found.
//!
//! Cases, by the number `k` of shared corner positions:
//! * `k = 0`: closed triangles meet iff an edge of one meets the other (the ends of
//!   the intersection segment of two non-coplanar triangles, or the boundary
//!   crossing / containment of two coplanar ones, always lie on some edge).
//! * `k = 1`, shared corner `s`: any ray from `s` into a triangle leaves it through
//!   the edge opposite `s`, so the triangles overlap beyond `s` iff the opposite edge
//!   of one meets the other.
//! * `k = 2`, shared edge `uv`: non-coplanar triangles meet only on the line `uv`,
//!   i.e. exactly on the shared edge; coplanar ones overlap iff their third corners
//!   lie on the same side of `uv` (a fin folded back onto its neighbour).
//! * `k = 3`: the same triangle twice, which overlaps everywhere.
//!
//! Degenerate (exactly zero-area) triangles have no well-defined "beyond the shared
//! part"; [`triangles_intersect`] reports them as not intersecting and the mesh
//! checker counts them separately as degenerate faces.
use std::cmp::Ordering;

use glam::Vec3;

use crate::predicates::{collinear, orient2d, orient3d, Projection, TrianglePlane};

/// Exact test for two mesh faces, given their corner positions. Returns `false` if
/// either triangle is degenerate. See the module documentation for the semantics.
pub fn triangles_intersect(t1: [Vec3; 3], t2: [Vec3; 3]) -> bool {
    if collinear(t1[0], t1[1], t1[2]) || collinear(t2[0], t2[1], t2[2]) {
        return false;
    }
    nondegenerate_triangles_intersect(t1, t2)
}

/// [`triangles_intersect`] for triangles already known to have non-zero area
/// (the checker computes that once per face rather than once per candidate pair).
pub fn nondegenerate_triangles_intersect(t1: [Vec3; 3], t2: [Vec3; 3]) -> bool {
    prepared_triangles_intersect(&TrianglePlane::new(t1), &TrianglePlane::new(t2))
}

/// [`nondegenerate_triangles_intersect`] on triangles with their planes
/// precomputed once per face. Shared corners are found by position.
pub fn prepared_triangles_intersect(p1: &TrianglePlane, p2: &TrianglePlane) -> bool {
    let (t1, t2) = (p1.corners, p2.corners);
    // Which corner of t2 (if any) coincides with each corner of t1. A non-degenerate
    // triangle has distinct corners, so each match is unique.
    let mut matched = [NO_MATCH; 3];
    for i in 0..3 {
        if let Some(j) = (0..3).find(|&j| t1[i] == t2[j]) {
            matched[i] = j as u8;
        }
    }
    triangles_with_matches_intersect(p1, p2, matched)
}

/// `matched[i]` for a corner of t1 that coincides with no corner of t2.
pub const NO_MATCH: u8 = u8::MAX;

/// [`prepared_triangles_intersect`] with the shared corners already known:
/// `matched[i]` is the corner of `p2` at the same position as corner `i` of `p1`,
/// or [`NO_MATCH`]. The caller must get these exactly right (e.g. from vertex ids
/// made equal exactly where positions are equal); the result is then the same.
pub fn triangles_with_matches_intersect(p1: &TrianglePlane, p2: &TrianglePlane, matched: [u8; 3]) -> bool {
    let (t1, t2) = (p1.corners, p2.corners);
    let shared = matched.iter().filter(|&&m| m != NO_MATCH).count();
    match shared {
        0 => disjoint_corners_intersect(p1, p2),
        1 => {
            let i = (0..3).find(|&i| matched[i] != NO_MATCH).unwrap_or(0);
            let j = matched[i] as usize;
            let (a, b) = (t1[(i + 1) % 3], t1[(i + 2) % 3]);
            let (c, d) = (t2[(j + 1) % 3], t2[(j + 2) % 3]);
            // If c and d lie strictly on one side of t1's plane, all of t2 but the
            // shared corner does too: the common case for neighbours on a surface.
            let (sc, sd) = (p1.side(c), p1.side(d));
            if sc != Ordering::Equal && sc == sd {
                return false;
            }
            let (sa, sb) = (p2.side(a), p2.side(b));
            if sa != Ordering::Equal && sa == sb {
                return false;
            }
            segment_meets_triangle_with_sides(a, b, sa, sb, t2) || segment_meets_triangle_with_sides(c, d, sc, sd, t1)
        }
        2 => {
            let i = (0..3).find(|&i| matched[i] == NO_MATCH).unwrap_or(0);
            let (u, v, a) = (t1[(i + 1) % 3], t1[(i + 2) % 3], t1[i]);
            let b = t2[3 - matched[(i + 1) % 3] as usize - matched[(i + 2) % 3] as usize];
            // t1's plane is the plane through u, v, a.
            if p1.side(b) != Ordering::Equal {
                return false;
            }
            // Coplanar: project onto a plane where u v a keeps its area.
            let Some(p) = Projection::for_triangle(u, v, a) else { return false };
            let (pu, pv) = (p.apply(u), p.apply(v));
            orient2d(pu, pv, p.apply(a)) == orient2d(pu, pv, p.apply(b))
        }
        _ => true,
    }
}

/// Closed triangles without a common corner: some edge of one meets the other.
fn disjoint_corners_intersect(p1: &TrianglePlane, p2: &TrianglePlane) -> bool {
    let (t1, t2) = (p1.corners, p2.corners);
    // Plane-side rejection first: the common case in a broad-phase candidate list.
    let s2 = t2.map(|p| p1.side(p));
    if strictly_one_side(s2) {
        return false;
    }
    let s1 = t1.map(|p| p2.side(p));
    if strictly_one_side(s1) {
        return false;
    }
    (0..3).any(|e| segment_meets_triangle_with_sides(t1[e], t1[(e + 1) % 3], s1[e], s1[(e + 1) % 3], t2))
        || (0..3).any(|e| segment_meets_triangle_with_sides(t2[e], t2[(e + 1) % 3], s2[e], s2[(e + 1) % 3], t1))
}

#[inline]
fn strictly_one_side(s: [Ordering; 3]) -> bool {
    s[0] != Ordering::Equal && s[0] == s[1] && s[1] == s[2]
}

/// Exact closed segment `p q` against closed non-degenerate triangle `t`.
pub fn segment_meets_triangle(p: Vec3, q: Vec3, t: [Vec3; 3]) -> bool {
    let sp = orient3d(t[0], t[1], t[2], p);
    let sq = orient3d(t[0], t[1], t[2], q);
    segment_meets_triangle_with_sides(p, q, sp, sq, t)
}

/// As [`segment_meets_triangle`], with the plane sides of `p` and `q` relative to
/// `t` already known.
fn segment_meets_triangle_with_sides(p: Vec3, q: Vec3, sp: Ordering, sq: Ordering, t: [Vec3; 3]) -> bool {
    use Ordering::Equal;
    if sp != Equal && sp == sq {
        return false;
    }
    if sp == Equal && sq == Equal {
        return coplanar_segment_meets_triangle(p, q, t);
    }
    // The segment crosses (or touches) the plane in exactly one point, which lies in
    // the closed triangle iff the line p q passes on one side of every edge or on it.
    let o = [orient3d(p, q, t[0], t[1]), orient3d(p, q, t[1], t[2]), orient3d(p, q, t[2], t[0])];
    !(o.contains(&Ordering::Less) && o.contains(&Ordering::Greater))
}

/// Segment and triangle in one plane: work in a coordinate projection that keeps the
/// triangle's area, where an endpoint inside or an edge crossing decides it.
fn coplanar_segment_meets_triangle(p: Vec3, q: Vec3, t: [Vec3; 3]) -> bool {
    let Some(proj) = Projection::for_triangle(t[0], t[1], t[2]) else { return false };
    let [a, b, c] = t.map(|x| proj.apply(x));
    let (p, q) = (proj.apply(p), proj.apply(q));
    point_in_triangle_2d(p, a, b, c)
        || point_in_triangle_2d(q, a, b, c)
        || segments_meet_2d(p, q, a, b)
        || segments_meet_2d(p, q, b, c)
        || segments_meet_2d(p, q, c, a)
}

/// Closed 2D triangle (non-degenerate) containment.
fn point_in_triangle_2d(p: [f32; 2], a: [f32; 2], b: [f32; 2], c: [f32; 2]) -> bool {
    let o = [orient2d(a, b, p), orient2d(b, c, p), orient2d(c, a, p)];
    !(o.contains(&Ordering::Less) && o.contains(&Ordering::Greater))
}

/// Closed 2D segments `p q` and `r s` share a point (collinear overlaps included).
fn segments_meet_2d(p: [f32; 2], q: [f32; 2], r: [f32; 2], s: [f32; 2]) -> bool {
    use Ordering::Equal;
    let o1 = orient2d(p, q, r);
    let o2 = orient2d(p, q, s);
    let o3 = orient2d(r, s, p);
    let o4 = orient2d(r, s, q);
    if o1 != Equal && o2 != Equal && o3 != Equal && o4 != Equal {
        return o1 != o2 && o3 != o4;
    }
    // An endpoint on the other segment's line: the segments can only meet there
    // (or overlap, when all four points are collinear).
    (o1 == Equal && within_box(r, p, q))
        || (o2 == Equal && within_box(s, p, q))
        || (o3 == Equal && within_box(p, r, s))
        || (o4 == Equal && within_box(q, r, s))
}

/// For `x` collinear with `a b`: whether it lies on the closed segment.
#[inline]
fn within_box(x: [f32; 2], a: [f32; 2], b: [f32; 2]) -> bool {
    x[0] >= a[0].min(b[0]) && x[0] <= a[0].max(b[0]) && x[1] >= a[1].min(b[1]) && x[1] <= a[1].max(b[1])
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn v(x: f32, y: f32, z: f32) -> Vec3 {
        Vec3::new(x, y, z)
    }

    #[test]
    fn adjacent_faces_of_a_fan_do_not_intersect() {
        let c = v(0.0, 0.0, 1.0);
        let ring: Vec<Vec3> = (0..6)
            .map(|i| {
                let a = i as f32 * std::f32::consts::TAU / 6.0;
                v(a.cos(), a.sin(), 0.3)
            })
            .collect();
        for i in 0..6 {
            for j in 0..6 {
                if i != j {
                    let t1 = [c, ring[i], ring[(i + 1) % 6]];
                    let t2 = [c, ring[j], ring[(j + 1) % 6]];
                    assert!(!triangles_intersect(t1, t2), "{i} {j}");
                }
            }
        }
    }

    #[test]
    fn coplanar_flat_neighbours_do_not_intersect() {
        // Two halves of a unit square, exactly coplanar, opposite sides of the diagonal.
        let (a, b, c, d) = (v(0.0, 0.0, 0.0), v(1.0, 0.0, 0.0), v(1.0, 1.0, 0.0), v(0.0, 1.0, 0.0));
        assert!(!triangles_intersect([a, b, c], [a, c, d]));
        // Flat fan around a vertex: only the corner is shared.
        assert!(!triangles_intersect([a, b, c], [c, d, v(2.0, 2.0, 0.0)]));
    }

    #[test]
    fn folded_fin_overlaps_its_neighbour() {
        let (a, b, c) = (v(0.0, 0.0, 0.0), v(1.0, 0.0, 0.0), v(1.0, 1.0, 0.0));
        // Third corner on the same side of the shared edge a-c.
        assert!(triangles_intersect([a, b, c], [c, a, v(0.9, 0.1, 0.0)]));
        assert!(triangles_intersect([a, b, c], [a, b, c]));
    }

    #[test]
    fn shared_vertex_cases() {
        let s = v(0.0, 0.0, 0.0);
        let t1 = [s, v(1.0, 0.0, 0.0), v(0.0, 1.0, 0.0)];
        // Coplanar, overlapping wedge from the shared corner.
        assert!(triangles_intersect(t1, [s, v(1.0, 1.0, 0.0), v(2.0, 1.0, 0.0)]));
        // Coplanar, touching only at the corner.
        assert!(!triangles_intersect(t1, [s, v(-1.0, 0.0, 0.0), v(0.0, -1.0, 0.0)]));
        // Non-coplanar, cutting through t1's interior.
        assert!(triangles_intersect(t1, [s, v(0.3, 0.3, 1.0), v(0.3, 0.3, -1.0)]));
        // Non-coplanar, only the corner.
        assert!(!triangles_intersect(t1, [s, v(-0.3, -0.3, 1.0), v(-0.3, 0.2, -1.0)]));
    }

    #[test]
    fn disjoint_corner_cases() {
        let t1 = [v(0.0, 0.0, 0.0), v(4.0, 0.0, 0.0), v(0.0, 4.0, 0.0)];
        // Piercing.
        assert!(triangles_intersect(t1, [v(1.0, 1.0, -1.0), v(1.0, 1.0, 1.0), v(5.0, 5.0, 1.0)]));
        // Above.
        assert!(!triangles_intersect(t1, [v(1.0, 1.0, 0.5), v(1.0, 2.0, 1.0), v(2.0, 1.0, 1.0)]));
        // Touching a vertex to the interior counts (closed sets).
        assert!(triangles_intersect(t1, [v(1.0, 1.0, 0.0), v(1.0, 2.0, 1.0), v(2.0, 1.0, 1.0)]));
        // Coplanar containment and coplanar crossing.
        assert!(triangles_intersect(t1, [v(1.0, 1.0, 0.0), v(1.5, 1.0, 0.0), v(1.0, 1.5, 0.0)]));
        assert!(triangles_intersect(t1, [v(-1.0, 1.0, 0.0), v(5.0, 1.0, 0.0), v(2.0, -3.0, 0.0)]));
        // Coplanar, apart.
        assert!(!triangles_intersect(t1, [v(5.0, 5.0, 0.0), v(6.0, 5.0, 0.0), v(5.0, 6.0, 0.0)]));
        // Line of planes crosses both triangles but at different places.
        assert!(!triangles_intersect(t1, [v(10.0, 0.0, -1.0), v(10.0, 0.0, 1.0), v(12.0, 1.0, 0.0)]));
    }

    #[test]
    fn degenerate_triangles_never_intersect() {
        let t1 = [v(0.0, 0.0, 0.0), v(4.0, 0.0, 0.0), v(0.0, 4.0, 0.0)];
        let sliver = [v(1.0, 1.0, -1.0), v(1.0, 1.0, 0.0), v(1.0, 1.0, 1.0)];
        assert!(!triangles_intersect(t1, sliver));
    }

    /// Independent exact oracle on integer coordinates: the separating axis theorem
    /// for closed convex sets (triangles, segments), with the in-plane axes that the
    /// coplanar and parallel cases need, in i64 arithmetic.
    mod oracle {
        pub type P = [i64; 3];
        fn sub(a: P, b: P) -> P {
            [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
        }
        pub fn cross(a: P, b: P) -> P {
            [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
        }
        pub fn dot(a: P, b: P) -> i64 {
            a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
        }
        fn edges(points: &[P]) -> Vec<P> {
            let mut e = Vec::new();
            for i in 0..points.len() {
                for j in i + 1..points.len() {
                    e.push(sub(points[j], points[i]));
                }
            }
            e
        }
        fn normal(points: &[P]) -> Option<P> {
            (points.len() == 3).then(|| cross(sub(points[1], points[0]), sub(points[2], points[0])))
        }
        fn separated(axis: P, a: &[P], b: &[P]) -> bool {
            if axis == [0, 0, 0] {
                return false;
            }
            let range = |s: &[P]| {
                let d: Vec<i64> = s.iter().map(|&p| dot(p, axis)).collect();
                (*d.iter().min().unwrap(), *d.iter().max().unwrap())
            };
            let ((a0, a1), (b0, b1)) = (range(a), range(b));
            a1 < b0 || b1 < a0
        }
        /// Closed convex hulls of `a` and `b` (2 or 3 points each) share a point.
        pub fn meet(a: &[P], b: &[P]) -> bool {
            let (ea, eb) = (edges(a), edges(b));
            let mut axes: Vec<P> = Vec::new();
            let normals: Vec<P> = [normal(a), normal(b)].into_iter().flatten().collect();
            axes.extend(&normals);
            for &x in &ea {
                for &y in &eb {
                    axes.push(cross(x, y));
                }
            }
            for &n in &normals {
                for &e in ea.iter().chain(&eb) {
                    axes.push(cross(n, e));
                }
            }
            !axes.iter().any(|&axis| separated(axis, a, b))
        }
    }

    fn int_triangle() -> impl Strategy<Value = [[i64; 3]; 3]> {
        proptest::array::uniform3(proptest::array::uniform3(-2i64..=2))
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 20000, max_global_rejects: 200_000, ..ProptestConfig::default() })]

        #[test]
        fn exact_test_agrees_with_separating_axis_oracle(
            t1 in int_triangle(),
            mut t2 in int_triangle(),
            share in 0usize..4,
            perm in 0usize..3,
        ) {
            use oracle::*;
            // Force shared corners often: copy `share` corners of t1 into t2 (rotated).
            for k in 0..share.min(3) {
                t2[(k + perm) % 3] = t1[k];
            }
            let n1 = cross([t1[1][0] - t1[0][0], t1[1][1] - t1[0][1], t1[1][2] - t1[0][2]], [t1[2][0] - t1[0][0], t1[2][1] - t1[0][1], t1[2][2] - t1[0][2]]);
            let n2 = cross([t2[1][0] - t2[0][0], t2[1][1] - t2[0][1], t2[1][2] - t2[0][2]], [t2[2][0] - t2[0][0], t2[2][1] - t2[0][1], t2[2][2] - t2[0][2]]);
            prop_assume!(n1 != [0, 0, 0] && n2 != [0, 0, 0]);
            let f = |t: [[i64; 3]; 3]| t.map(|p| Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32));
            let got = triangles_intersect(f(t1), f(t2));
            let shared: Vec<(usize, usize)> = (0..3).flat_map(|i| (0..3).filter(move |&j| t1[i] == t2[j]).map(move |j| (i, j))).collect();
            let expected = match shared.len() {
                0 => meet(&t1, &t2),
                1 => {
                    let (i, j) = shared[0];
                    meet(&[t1[(i + 1) % 3], t1[(i + 2) % 3]], &t2) || meet(&[t2[(j + 1) % 3], t2[(j + 2) % 3]], &t1)
                }
                2 => {
                    let i = (0..3).find(|&i| shared.iter().all(|s| s.0 != i)).unwrap();
                    let j = (0..3).find(|&j| shared.iter().all(|s| s.1 != j)).unwrap();
                    let (u, v, a, b) = (t1[(i + 1) % 3], t1[(i + 2) % 3], t1[i], t2[j]);
                    let d = |p: [i64; 3], q: [i64; 3]| [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
                    let (ca, cb) = (cross(d(v, u), d(a, u)), cross(d(v, u), d(b, u)));
                    // Coplanar and on the same side of the shared edge.
                    dot(cross(d(v, u), d(a, u)), d(b, u)) == 0 && dot(ca, cb) > 0
                }
                _ => true,
            };
            prop_assert_eq!(got, expected, "t1 {:?} t2 {:?}", t1, t2);
        }
    }
}
