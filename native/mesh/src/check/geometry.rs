//! Geometric checks: signed volume, area, edge lengths, degenerate faces,
//! duplicate faces and unwelded vertices.
use rayon::prelude::*;
use serde::Serialize;

use super::topology::{EdgeTable, Incidence};
use crate::mesh::Mesh;
use crate::predicates::collinear;

/// Faces per parallel work unit for the cheap per-face passes.
const FACE_CHUNK: usize = 8192;

/// Signed volume (divergence theorem, f64 accumulation): positive for a closed mesh
/// wound outward, negative when it is inside out. Meaningless for open meshes.
pub fn signed_volume(mesh: &Mesh) -> f64 {
    mesh.triangles
        .par_iter()
        .with_min_len(FACE_CHUNK)
        .map(|t| {
            let [a, b, c] = t.map(|v| mesh.positions[v as usize].as_dvec3());
            a.dot(b.cross(c))
        })
        .sum::<f64>()
        / 6.0
}

/// Area of every face, f64.
pub fn face_area(mesh: &Mesh, f: usize) -> f64 {
    let [a, b, c] = mesh.triangles[f].map(|v| mesh.positions[v as usize].as_dvec3());
    0.5 * (b - a).cross(c - a).length()
}

/// Total surface area.
pub fn surface_area(mesh: &Mesh) -> f64 {
    (0..mesh.triangles.len()).into_par_iter().with_min_len(FACE_CHUNK).map(|f| face_area(mesh, f)).sum()
}

#[derive(Serialize, Clone, Copy, Debug, Default, PartialEq)]
pub struct EdgeLengthStats {
    pub min: f64,
    pub max: f64,
    pub mean: f64,
}

/// Lengths of the unique edges. All zero for a mesh without edges.
pub fn edge_length_stats(mesh: &Mesh, edges: &EdgeTable) -> EdgeLengthStats {
    if edges.is_empty() {
        return EdgeLengthStats::default();
    }
    let (min, max, sum) = edges
        .vertices
        .par_iter()
        .with_min_len(FACE_CHUNK)
        .map(|&[a, b]| (mesh.positions[a as usize].as_dvec3() - mesh.positions[b as usize].as_dvec3()).length())
        .fold(|| (f64::INFINITY, 0.0f64, 0.0f64), |(lo, hi, s), l| (lo.min(l), hi.max(l), s + l))
        .reduce(|| (f64::INFINITY, 0.0, 0.0), |a, b| (a.0.min(b.0), a.1.max(b.1), a.2 + b.2));
    EdgeLengthStats { min, max, mean: sum / edges.len() as f64 }
}

/// Per face: whether its three corners are exactly collinear (zero area, including
/// repeated vertex indices and coincident corners), by exact predicates, so a sliver
/// far from the origin is caught however small its float area rounds.
pub fn exactly_degenerate_mask(mesh: &Mesh) -> Vec<bool> {
    mesh.triangles
        .par_iter()
        .with_min_len(FACE_CHUNK)
        .map(|t| {
            let [a, b, c] = t.map(|v| mesh.positions[v as usize]);
            collinear(a, b, c)
        })
        .collect()
}

/// Degenerate faces: exactly zero area, or (when `relative_area > 0`) an area below
/// `relative_area` × the mean face area of the mesh.
pub fn degenerate_faces(mesh: &Mesh, exact_mask: &[bool], relative_area: f64) -> Vec<u32> {
    let threshold = if relative_area > 0.0 && !mesh.triangles.is_empty() {
        relative_area * surface_area(mesh) / mesh.triangles.len() as f64
    } else {
        0.0
    };
    (0..mesh.triangles.len())
        .into_par_iter()
        .with_min_len(FACE_CHUNK)
        .filter(|&f| exact_mask[f] || (threshold > 0.0 && face_area(mesh, f) < threshold))
        .map(|f| f as u32)
        .collect()
}

/// Faces whose vertex set equals that of an earlier face (any winding, any
/// rotation). For a group of `k` identical faces the `k − 1` later ones are listed,
/// so deleting them leaves one copy. Found per lowest vertex, without a global sort.
pub fn duplicate_faces(mesh: &Mesh, incidence: &Incidence) -> Vec<u32> {
    const CHUNK: usize = 4096;
    let tri = &mesh.triangles;
    let sorted = |f: usize| {
        let mut t = tri[f];
        t.sort_unstable();
        t
    };
    let mut found: Vec<u32> = (0..incidence.vertex_count().div_ceil(CHUNK))
        .into_par_iter()
        .flat_map_iter(|chunk| {
            let range = chunk * CHUNK..((chunk + 1) * CHUNK).min(incidence.vertex_count());
            let mut found = Vec::new();
            let mut local: Vec<([u32; 3], u32)> = Vec::new();
            for v in range {
                local.clear();
                let mut last_face = u32::MAX;
                for &corner in incidence.corners(v) {
                    let f = corner / 3;
                    // A face with a repeated index has two corners here; take it once.
                    if f == last_face {
                        continue;
                    }
                    last_face = f;
                    let key = sorted(f as usize);
                    if key[0] as usize == v {
                        local.push((key, f));
                    }
                }
                if local.len() < 2 {
                    continue;
                }
                local.sort_unstable();
                for pair in local.windows(2) {
                    if pair[0].0 == pair[1].0 {
                        found.push(pair[1].1);
                    }
                }
            }
            found
        })
        .collect();
    found.par_sort_unstable();
    found
}

/// Result of the unwelded-vertex check.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Unwelded {
    /// Every vertex that shares its exact position with another vertex, sorted.
    pub vertices: Vec<u32>,
    /// Number of distinct positions held by more than one vertex; exact welding
    /// would remove `vertices.len() − positions` vertices.
    pub positions: usize,
}

/// Distinct vertex indices at identical positions (+0.0 and −0.0 are the same
/// position), found by sorting the vertices by their coordinate bits.
pub fn unwelded_vertices(mesh: &Mesh) -> Unwelded {
    unwelded_and_canonical_vertices(mesh).0
}

/// [`unwelded_vertices`], and from the same sort the canonical vertex of every
/// vertex: the lowest index at its exact position (what an exact weld would merge
/// it into). `None` when every position is distinct, i.e. every vertex is its own.
pub fn unwelded_and_canonical_vertices(mesh: &Mesh) -> (Unwelded, Option<Vec<u32>>) {
    let key = |p: glam::Vec3| [(p.x + 0.0).to_bits(), (p.y + 0.0).to_bits(), (p.z + 0.0).to_bits()];
    let mut keyed: Vec<([u32; 3], u32)> =
        mesh.positions.par_iter().enumerate().map(|(i, &p)| (key(p), i as u32)).collect();
    keyed.par_sort_unstable();
    let mut result = Unwelded::default();
    let mut canonical: Option<Vec<u32>> = None;
    let mut i = 0;
    while i < keyed.len() {
        let mut j = i + 1;
        while j < keyed.len() && keyed[j].0 == keyed[i].0 {
            j += 1;
        }
        if j - i > 1 {
            result.positions += 1;
            result.vertices.extend(keyed[i..j].iter().map(|k| k.1));
            // Equal keys are sorted by index, so the group's first is its lowest.
            let map = canonical.get_or_insert_with(|| (0..mesh.positions.len() as u32).collect());
            for k in &keyed[i + 1..j] {
                map[k.1 as usize] = keyed[i].1;
            }
        }
        i = j;
    }
    result.vertices.sort_unstable();
    (result, canonical)
}
