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
//! A pair is visited at every canonical corner it shares and decided at the lowest of
//! them, so it is tested once: a corner neighbour at its one shared corner, an edge
//! neighbour at the lower end of the shared edge, a duplicate at its lowest corner.
use glam::{DVec3, Vec3};
use rayon::prelude::*;

use super::{exact_test, DEGENERATE};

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

/// Intersecting pairs `[low, high]` among faces sharing at least one canonical corner
/// (unsorted). `ids` and `positions` as for [`CornerFans::build`]; corner positions
/// are read through the canonical ids.
pub(super) fn intersecting_neighbours(fans: &CornerFans, ids: &[[u32; 3]], positions: &[Vec3]) -> Vec<[u32; 2]> {
    (0..fans.vertex_count().div_ceil(VERTEX_CHUNK))
        .into_par_iter()
        .fold(
            || (Vec::<FanFace>::with_capacity(16), Vec::new()),
            |(mut scratch, mut found), chunk| {
                let end = ((chunk + 1) * VERTEX_CHUNK).min(fans.vertex_count());
                for v in chunk * VERTEX_CHUNK..end {
                    let fan = fans.fan(v);
                    if fan.len() > 1 {
                        fan_pairs(v as u32, fan, ids, positions, &mut scratch, &mut found);
                    }
                }
                (scratch, found)
            },
        )
        .map(|(_, found)| found)
        .reduce(Vec::new, |mut a, mut b| {
            if a.len() < b.len() {
                std::mem::swap(&mut a, &mut b);
            }
            a.extend_from_slice(&b);
            a
        })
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
}

fn fan_pairs(v: u32, fan: &[u32], ids: &[[u32; 3]], positions: &[Vec3], scratch: &mut Vec<FanFace>, found: &mut Vec<[u32; 2]>) {
    let origin = positions[v as usize].as_dvec3();
    scratch.clear();
    scratch.extend(fan.iter().map(|&corner| {
        let (face, k) = (corner / 3, (corner % 3) as usize);
        let t = ids[face as usize];
        let others = [t[(k + 1) % 3], t[(k + 2) % 3]];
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
    let mut report = |f: &FanFace, g: &FanFace| {
        if exact_test(ids[f.face as usize], ids[g.face as usize], positions) {
            found.push([f.face.min(g.face), f.face.max(g.face)]);
        }
    };
    fan_face_pairs(v, scratch, &mut report);
}

/// Every pair of faces of one fan, with the corners they share besides `v` found by
/// comparing ids (a closed manifold fan could be ordered instead, but measured on a
/// 1.3M-face sphere that costs more instructions than the comparisons it saves).
fn fan_face_pairs(v: u32, fan: &[FanFace], report: &mut impl FnMut(&FanFace, &FanFace)) {
    for (i, f) in fan.iter().enumerate() {
        for g in &fan[i + 1..] {
            let matches = [
                f.others[0] == g.others[0],
                f.others[0] == g.others[1],
                f.others[1] == g.others[0],
                f.others[1] == g.others[1],
            ];
            let certified_apart = match matches.iter().filter(|&&m| m).count() {
                0 => corners_apart(f, g),
                // The edge `v u`: decided at its lower end. Non-coplanar faces on one
                // edge meet only on it, so g's third corner strictly off f's plane
                // settles it.
                1 => {
                    let (u, third) = if matches[0] || matches[2] { (g.others[0], 1) } else { (g.others[1], 0) };
                    if u < v {
                        continue;
                    }
                    f.side(g.edges[third]) != 0
                }
                // The same three corners: a duplicate face, decided at its lowest corner
                // by the exact test (which reports it).
                _ => {
                    if f.others[0] < v || f.others[1] < v {
                        continue;
                    }
                    false
                }
            };
            if !certified_apart {
                report(f, g);
            }
        }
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
