//! Self-intersecting pairs among faces that share a corner, found around each vertex
//! instead of through the BVH.
//!
//! On a surface mesh almost every pair of faces with overlapping boxes is a pair of
//! neighbours (about 12 per face on a regular triangulation), and almost none of them
//! intersect. Visiting them per vertex keeps everything a pair test needs (the fan's
//! few corner positions and the planes of its faces) in registers and L1, and lets a
//! plane be computed once per fan face rather than once per pair, relative to the
//! shared corner itself. Each pair is decided by one or two certified plane-side
//! tests; anything the floating-point filter cannot certify goes to the exact test.
//!
//! Most fans never get that far: [`fan_projects_one_to_one`] proves for a whole
//! closed fan at once, with about 2k certified 2D orientation tests instead of k²/2
//! pair tests, that it lies one-to-one over a coordinate plane, and then no two of
//! its faces can meet beyond what they share. On the 1.3M-face benchmark sphere it
//! settles all but 1,360 of 665,609 fans, and cuts the pass from 1.17 G to 0.78 G
//! instructions.
//!
//! A pair is visited at every canonical corner it shares and decided at the lowest of
//! them, so it is tested once: a corner neighbour at its one shared corner, an edge
//! neighbour at the lower end of the shared edge, a duplicate at its lowest corner.
use std::sync::atomic::{AtomicUsize, Ordering};

use glam::{DVec3, Vec3};
use rayon::prelude::*;

use super::{exact_test, PairSink, DEGENERATE};
use crate::bvh::{Aabb, Bvh};
use crate::check::topology::corner_and_others;
use crate::progress::{Progress, ProgressSpan};

/// Faces around each canonical vertex, as corners `3f + k` (a counting sort, CSR).
pub(super) struct CornerFans {
    offsets: Vec<u32>,
    corners: Vec<u32>,
}

impl CornerFans {
    /// `ids[f]` = the canonical corners of face `f`, `[DEGENERATE; 3]` for a face that
    /// is left out; `vertex_count` bounds the ids.
    pub(super) fn build(ids: &[[u32; 3]], vertex_count: usize) -> CornerFans {
        let mut offsets = vec![0u32; vertex_count + 1];
        for t in ids.iter().filter(|t| t[0] != DEGENERATE) {
            for &v in t {
                offsets[v as usize + 1] += 1;
            }
        }
        for v in 0..vertex_count {
            offsets[v + 1] += offsets[v];
        }
        let mut corners = vec![0u32; offsets[vertex_count] as usize];
        // offsets[v] serves as v's write cursor, and ends up at v's end, which is
        // v + 1's start: shifting by one afterwards restores the offsets without a
        // separate cursor array.
        for (f, t) in ids.iter().enumerate().filter(|(_, t)| t[0] != DEGENERATE) {
            for (k, &v) in t.iter().enumerate() {
                let slot = &mut offsets[v as usize];
                corners[*slot as usize] = (3 * f + k) as u32;
                *slot += 1;
            }
        }
        offsets.copy_within(0..vertex_count, 1);
        offsets[0] = 0;
        CornerFans { offsets, corners }
    }

    fn vertex_count(&self) -> usize {
        self.offsets.len() - 1
    }

    fn fan(&self, v: usize) -> &[u32] {
        &self.corners[self.offsets[v] as usize..self.offsets[v + 1] as usize]
    }
}

/// Vertices per parallel work unit.
const VERTEX_CHUNK: usize = 2048;

/// Fans with more faces than this are not tested pair by pair: their pairs are first
/// filtered by direction boxes ([`big_fan_pairs`]), which keeps a fan of k faces at
/// O(k log k) unless its faces really do overlap. Below it, the k²/2 plane tests of a
/// fan cost less than building the filter.
const BIG_FAN: usize = 64;

/// Records in `sink` every intersecting pair among faces sharing at least one
/// canonical corner. `ids` and `positions` as for [`CornerFans::build`]; corner
/// positions are read through the canonical ids. Stops early (leaving the sink
/// partial) once `span`'s bar is cancelled, which it polls before every vertex; the
/// fraction moves through `span` as the vertices go.
pub(super) fn intersecting_neighbours(
    fans: &CornerFans,
    ids: &[[u32; 3]],
    positions: &[Vec3],
    sink: &PairSink,
    span: ProgressSpan<'_>,
) {
    intersecting_neighbours_with(fans, ids, positions, sink, span, true, BIG_FAN)
}

/// [`intersecting_neighbours`], with (`certify`) or without the whole-fan
/// certificate [`fan_projects_one_to_one`] in front of the pair tests, and with the
/// direction-box filter for fans of more than `big_fan` faces.
#[allow(clippy::too_many_arguments)]
fn intersecting_neighbours_with(
    fans: &CornerFans,
    ids: &[[u32; 3]],
    positions: &[Vec3],
    sink: &PairSink,
    span: ProgressSpan<'_>,
    certify: bool,
    big_fan: usize,
) {
    let progress = span.progress;
    let chunks = fans.vertex_count().div_ceil(VERTEX_CHUNK);
    let done = AtomicUsize::new(0);
    (0..chunks).into_par_iter().for_each_init(
        || Vec::<FanFace>::with_capacity(16),
        |scratch, chunk| {
            let end = ((chunk + 1) * VERTEX_CHUNK).min(fans.vertex_count());
            for v in chunk * VERTEX_CHUNK..end {
                if progress.is_cancelled() {
                    return;
                }
                let fan = fans.fan(v);
                if fan.len() > 1 && !(certify && fan_projects_one_to_one(v as u32, fan, ids, positions)) {
                    fan_pairs(v as u32, fan, ids, positions, scratch, sink, progress, big_fan);
                }
            }
            let done = done.fetch_add(1, Ordering::Relaxed) + 1;
            span.set(done as f32 / chunks as f32);
        },
    );
}

/// One face of a fan, seen from the fan's vertex `v`.
struct FanFace {
    face: u32,
    /// The face's other two canonical corners, in winding order after `v`.
    others: [u32; 2],
    /// Those corners minus `v`, in f64 (a difference of f32 values, rounded once).
    edges: [DVec3; 2],
    /// `edges[0] × edges[1]`: `normal · (q − v)` is orient3d of the face against `q`.
    normal: DVec3,
    /// Per-axis sums of the cross product's |terms|: `weights · |q − v|` is the
    /// permanent that bounds the rounding error of `normal · (q − v)`.
    weights: DVec3,
}

/// Relative error bound of [`FanFace::side`]: Shewchuk's orient3d stage-A bound,
/// (7 + 56ε)ε with ε = 2⁻⁵³ ≈ 7.8e-16, for the same expression (rounded differences,
/// one 3×3 determinant), raised to 2⁻⁴⁹ ≈ 1.8e-15 for margin.
const FAN_SIDE_BOUND: f64 = 1.0 / (1u64 << 49) as f64;

impl FanFace {
    /// Sign of orient3d(v, corner 1, corner 2, v + e) when the filter certifies it
    /// (1 or −1, exactly zero never is), 0 when only the exact predicate can tell.
    #[inline(always)]
    fn side(&self, e: DVec3) -> i8 {
        let det = self.normal.dot(e);
        let permanent = self.weights.dot(e.abs());
        if det.abs() > FAN_SIDE_BOUND * permanent {
            if det > 0.0 { 1 } else { -1 }
        } else {
            0
        }
    }

    /// A box around the directions from `v` into this face: the unit vectors along
    /// its two edges and the arc of the unit circle between them, which lies within
    /// the arc's sagitta (1 − cos(θ/2)) of the chord. A point of the face other than
    /// `v` has its direction on that arc, so two faces meeting beyond `v` have
    /// overlapping boxes. The margin covers the rounding of the f64 arithmetic and of
    /// the conversion to the f32 box.
    fn direction_box(&self) -> Aabb {
        let [a, b] = self.edges.map(|e| e / e.length());
        let cos = a.dot(b).clamp(-1.0, 1.0);
        let sagitta = 1.0 - ((1.0 + cos) * 0.5).sqrt();
        let margin = DVec3::splat(sagitta + 1e-6);
        let (lo, hi) = (a.min(b) - margin, a.max(b) + margin);
        Aabb { min: lo.as_vec3(), max: hi.as_vec3() }
    }
}

#[allow(clippy::too_many_arguments)]
fn fan_pairs(
    v: u32,
    fan: &[u32],
    ids: &[[u32; 3]],
    positions: &[Vec3],
    scratch: &mut Vec<FanFace>,
    sink: &PairSink,
    progress: &Progress,
    big_fan: usize,
) {
    let origin = positions[v as usize].as_dvec3();
    scratch.clear();
    scratch.extend(fan.iter().map(|&corner| {
        let (face, others) = corner_and_others(corner, ids);
        let face = face as u32;
        let edges = others.map(|u| positions[u as usize].as_dvec3() - origin);
        let [a, b] = edges;
        FanFace {
            face,
            others,
            edges,
            normal: a.cross(b),
            weights: DVec3::new(
                (a.y * b.z).abs() + (a.z * b.y).abs(),
                (a.z * b.x).abs() + (a.x * b.z).abs(),
                (a.x * b.y).abs() + (a.y * b.x).abs(),
            ),
        }
    }));
    let report = |f: &FanFace, g: &FanFace| {
        if needs_exact_test(v, f, g) && exact_test(ids[f.face as usize], ids[g.face as usize], positions) {
            sink.record(f.face, g.face);
        }
    };
    if scratch.len() > big_fan {
        big_fan_pairs(scratch, progress, &report);
    } else {
        for (i, f) in scratch.iter().enumerate() {
            for g in &scratch[i + 1..] {
                report(f, g);
            }
        }
    }
}

/// Offers `report` the pairs of a big fan whose direction boxes overlap (each once):
/// the others cannot meet beyond `v`. Stops once `progress` is cancelled.
fn big_fan_pairs(fan: &[FanFace], progress: &Progress, report: &(impl Fn(&FanFace, &FanFace) + Sync)) {
    let boxes: Vec<Aabb> = fan.iter().map(FanFace::direction_box).collect();
    let bvh = Bvh::build(&boxes);
    let kept = bvh.self_overlaps_until(
        |p, q| {
            report(&fan[bvh.item(p) as usize], &fan[bvh.item(q) as usize]);
            false
        },
        progress.cancel_flag(),
    );
    debug_assert!(kept.is_empty());
}

/// Whether the pair of faces `f`, `g` of the fan at `v` is decided here and not
/// certified apart by the fan's plane-side tests, so that it needs the exact test.
/// The corners they share besides `v` are found by comparing ids (a closed manifold
/// fan could be ordered instead, but measured on a 1.3M-face sphere that costs more
/// instructions than the comparisons it saves). Symmetric in `f` and `g`.
#[inline(always)]
fn needs_exact_test(v: u32, f: &FanFace, g: &FanFace) -> bool {
    let matches = [
        f.others[0] == g.others[0],
        f.others[0] == g.others[1],
        f.others[1] == g.others[0],
        f.others[1] == g.others[1],
    ];
    match matches.iter().filter(|&&m| m).count() {
        0 => !corners_apart(f, g),
        // The edge `v u`: decided at its lower end. Non-coplanar faces on one
        // edge meet only on it, so g's third corner strictly off f's plane
        // settles it.
        1 => {
            let (u, third) = if matches[0] || matches[2] { (g.others[0], 1) } else { (g.others[1], 0) };
            u > v && f.side(g.edges[third]) == 0
        }
        // The same three corners: a duplicate face, decided at its lowest corner
        // by the exact test (which reports it).
        _ => f.others[0] > v && f.others[1] > v,
    }
}

/// Two faces sharing only `v`: one's far corners strictly on one side of the other's
/// plane means they meet only at `v`.
#[inline(always)]
fn corners_apart(f: &FanFace, g: &FanFace) -> bool {
    let (s0, s1) = (f.side(g.edges[0]), f.side(g.edges[1]));
    (s0 != 0 && s0 == s1) || {
        let (t0, t1) = (g.side(f.edges[0]), g.side(f.edges[1]));
        t0 != 0 && t0 == t1
    }
}

/// Fans up to this many faces are tried for the whole-fan certificate.
const MAX_CERTIFIED_FAN: usize = 16;

/// True when no two faces of the fan at `v` can meet beyond what they share, proved
/// for the whole fan at once: then every pair this vertex decides is apart, and the
/// pair tests are skipped. False means "not proved" (the pair tests decide).
///
/// The proof: project along the coordinate axis closest to the fan's normal. If
/// (a) the fan is closed, its faces forming one cycle of edge neighbours around `v`
/// (each face starts at the corner where the previous one ends), (b) every face
/// projects to a triangle of the same orientation, and (c) the ray from `v` towards
/// the first face's first corner lies strictly outside every other face's wedge but
/// the one that ends on it, then the wedges (each < π) tile the circle around `v`
/// exactly once. Two faces' projections then meet only at `v` or along their shared
/// edge, and as each face is the graph of a function over its projection, so do the
/// faces. Each orientation is a certified floating-point sign; where the filter
/// cannot certify one, or one is zero, the proof gives up. Duplicates, open fans,
/// folds and non-manifold fans fail (a) or (b), so the pair tests still see them.
fn fan_projects_one_to_one(v: u32, fan: &[u32], ids: &[[u32; 3]], positions: &[Vec3]) -> bool {
    let k = fan.len();
    if !(3..=MAX_CERTIFIED_FAN).contains(&k) {
        return false;
    }
    let origin = positions[v as usize];
    // Each face's other corners in winding order (ids), and the fan's normal.
    let mut others = [[0u32; 2]; MAX_CERTIFIED_FAN];
    let mut normal = Vec3::ZERO;
    for (slot, &corner) in others.iter_mut().zip(fan) {
        *slot = corner_and_others(corner, ids).1;
        normal += (positions[slot[0] as usize] - origin).cross(positions[slot[1] as usize] - origin);
    }
    let others = &others[..k];
    // (a): walk "the face that starts where this one ends" from face 0; it must visit
    // every face once and come back. ring[i] = the i-th face's first corner, so the
    // i-th face runs from ring[i] to ring[i + 1] (cyclically).
    let mut ring = [0u32; MAX_CERTIFIED_FAN];
    let mut face = 0;
    for (step, slot) in ring.iter_mut().take(k).enumerate() {
        *slot = others[face][0];
        let end = others[face][1];
        let Some(next) = others.iter().position(|o| o[0] == end) else { return false };
        if (next == 0) != (step + 1 == k) {
            return false;
        }
        face = next;
    }
    // Project: drop the normal's largest axis, keeping the other two right-handed, so
    // that faces whose normal points along +axis turn counter-clockwise.
    let abs = normal.abs();
    let axis = if abs.x >= abs.y && abs.x >= abs.z { 0 } else if abs.y >= abs.z { 1 } else { 2 };
    let turn: i8 = if normal[axis] > 0.0 {
        1
    } else if normal[axis] < 0.0 {
        -1
    } else {
        return false;
    };
    let project = |p: Vec3| match axis {
        0 => [p.y as f64, p.z as f64],
        1 => [p.z as f64, p.x as f64],
        _ => [p.x as f64, p.y as f64],
    };
    let centre = project(origin);
    // The ring corners relative to v (each difference rounded once).
    let mut spokes = [[0f64; 2]; MAX_CERTIFIED_FAN];
    for (spoke, &u) in spokes.iter_mut().zip(&ring[..k]) {
        let q = project(positions[u as usize]);
        *spoke = [q[0] - centre[0], q[1] - centre[1]];
    }
    let spokes = &spokes[..k];
    // (b): every face turns the same way, strictly.
    if (0..k).any(|i| turn_sign(spokes[i], spokes[(i + 1) % k]) != turn) {
        return false;
    }
    // (c): side[j] = the turn from spoke j to the ray (spoke 0). Face i (1 ≤ i ≤ k − 2)
    // holds the ray strictly inside its wedge when it turns from spoke i to the ray
    // and on from the ray to spoke i + 1; faces 0 and k − 1 start and end on it.
    let mut side = [0i8; MAX_CERTIFIED_FAN];
    for j in 1..k {
        side[j] = turn_sign(spokes[j], spokes[0]);
        if side[j] == 0 {
            return false;
        }
    }
    (1..k - 1).all(|i| !(side[i] == turn && side[i + 1] == -turn))
}

/// Relative error bound of [`turn_sign`]: Shewchuk's orient2d stage-A bound,
/// (3 + 16ε)ε with ε = 2⁻⁵³, for the same expression (rounded differences, one 2×2
/// determinant), raised to 2⁻⁵⁰ ≈ 8.9e-16 for margin.
const TURN_BOUND: f64 = 1.0 / (1u64 << 50) as f64;

/// Sign of the 2D cross product `a × b` when the filter certifies it (1 or −1;
/// exactly zero never is), 0 when only an exact predicate could tell.
#[inline(always)]
fn turn_sign(a: [f64; 2], b: [f64; 2]) -> i8 {
    let (left, right) = (a[0] * b[1], a[1] * b[0]);
    let det = left - right;
    let tolerance = TURN_BOUND * (left.abs() + right.abs());
    (det > tolerance) as i8 - (det < -tolerance) as i8
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::icosphere::icosphere;
    use crate::rng::SplitMix64;

    /// The neighbour pass's pairs on `mesh` (every vertex its own canonical vertex),
    /// sorted.
    fn neighbour_pairs(mesh: &crate::mesh::Mesh, certify: bool, big_fan: usize) -> Vec<[u32; 2]> {
        let fans = CornerFans::build(&mesh.triangles, mesh.positions.len());
        let sink = PairSink::new(mesh.triangles.len(), usize::MAX);
        let progress = Progress::new();
        intersecting_neighbours_with(&fans, &mesh.triangles, &mesh.positions, &sink, ProgressSpan::whole(&progress), certify, big_fan);
        let (count, _, mut listed) = sink.finish();
        listed.sort_unstable();
        assert_eq!(count, listed.len() as u64);
        listed
    }

    /// A fan of 100,000 faces around one vertex (a flat cone, closed, and the same
    /// fan open) is settled by the direction-box filter in well under the time the
    /// 5 billion pair tests would take, and with no pair reported; a fan of stacked
    /// copies still reports every pair.
    #[test]
    fn big_fans_are_filtered_not_paired() {
        let k = 100_000u32;
        let mut positions = vec![Vec3::new(0.0, 0.0, 0.1)];
        for i in 0..k {
            let angle = i as f32 / k as f32 * std::f32::consts::TAU;
            positions.push(Vec3::new(angle.cos(), angle.sin(), 0.0));
        }
        let closed: Vec<[u32; 3]> = (0..k).map(|i| [0, 1 + i, 1 + (i + 1) % k]).collect();
        let open = closed[..closed.len() - 1].to_vec();
        for triangles in [closed, open] {
            let mesh = crate::mesh::Mesh::new(positions.clone(), triangles);
            assert_eq!(neighbour_pairs(&mesh, true, BIG_FAN), Vec::<[u32; 2]>::new());
        }
        let copies = crate::mesh::Mesh::new(vec![Vec3::ZERO, Vec3::X, Vec3::Y], vec![[0, 1, 2]; 300]);
        assert_eq!(neighbour_pairs(&copies, true, BIG_FAN).len(), 300 * 299 / 2);
    }

    /// The whole-fan certificate changes no answer: noisy spheres (folds, pierced
    /// fans, duplicates) and a double cone whose tips have more faces than it tries,
    /// with and without it, give the same pairs; and on a clean sphere it settles
    /// nearly every fan.
    #[test]
    fn fan_certificate_changes_no_answer() {
        let mut rng = SplitMix64::new(0x9e37_79b9_7f4a_7c15);
        let mut noise = move || rng.symmetric(0.5);
        let clean = icosphere(4).unwrap();
        let fans = CornerFans::build(&clean.triangles, clean.positions.len());
        let settled = (0..fans.vertex_count()).filter(|&v| fan_projects_one_to_one(v as u32, fans.fan(v), &clean.triangles, &clean.positions)).count();
        // Exact zeros (symmetric vertices whose projections line up) give up a few.
        assert!(settled * 100 >= fans.vertex_count() * 95, "{settled} of {} fans settled", fans.vertex_count());
        let mut meshes = Vec::new();
        for amplitude in [0.02, 0.08, 0.3] {
            let mut sphere = clean.clone();
            for p in &mut sphere.positions {
                *p += Vec3::new(noise(), noise(), noise()) * amplitude;
            }
            // Duplicates, rotated and reversed.
            for f in [0, 100, 200] {
                let [a, b, c] = sphere.triangles[f];
                sphere.triangles.push([b, c, a]);
                sphere.triangles.push([a, c, b]);
            }
            meshes.push(sphere);
        }
        let n = 40;
        let mut positions = vec![Vec3::new(0.0, 0.0, 1.0), Vec3::new(0.0, 0.0, -1.0)];
        let mut triangles = Vec::new();
        for i in 0..n {
            let angle = i as f32 / n as f32 * std::f32::consts::TAU;
            positions.push(Vec3::new(angle.cos(), angle.sin(), noise() * 0.3));
            let (a, b) = (2 + i as u32, 2 + ((i + 1) % n) as u32);
            triangles.push([0, a, b]);
            triangles.push([1, b, a]);
        }
        meshes.push(crate::mesh::Mesh::new(positions, triangles));
        let mut intersecting = 0;
        for mesh in &meshes {
            let certified = neighbour_pairs(mesh, true, usize::MAX);
            let pairwise = neighbour_pairs(mesh, false, usize::MAX);
            assert_eq!(certified, pairwise);
            // The direction-box filter for big fans, made to handle every fan.
            assert_eq!(neighbour_pairs(mesh, false, 1), pairwise);
            assert_eq!(neighbour_pairs(mesh, true, 1), pairwise);
            intersecting += pairwise.len();
        }
        assert!(intersecting > 30, "the noisy meshes should have intersecting neighbours besides their duplicates");
    }
}
