//! Welding: the explicit, reported merge of vertices that share a position.
//!
//! Readers never weld (STL and many OBJ exports are triangle soups, and Blender's soft
//! body collapses on an unwelded mesh, so the checker must see that). Welding keeps
//! every triangle, including any that collapse to repeated corners under a
//! tolerance weld: those are counted in the report and left for the checker to flag.
//! Vertices keep the order of their first occurrence, and a merged vertex keeps the
//! position and normal of the first vertex of its group, so the result is deterministic.
use std::collections::HashMap;

use glam::Vec3;

use crate::mesh::Mesh;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WeldReport {
    pub vertices_before: usize,
    pub vertices_after: usize,
    /// Vertices merged into an earlier one: `vertices_before - vertices_after`.
    pub merged: usize,
    /// Triangles that now name one vertex twice (only a tolerance weld makes new ones).
    pub collapsed_faces: usize,
}

/// Bit pattern of a position with -0.0 folded onto 0.0, so that the two zeros weld.
fn position_key(p: Vec3) -> [u32; 3] {
    p.to_array().map(|c| if c == 0.0 { 0 } else { c.to_bits() })
}

/// Merges vertices at bit-identical positions (-0.0 and 0.0 count as equal; NaN
/// coordinates weld only with the same NaN bits).
pub fn weld_exact(mesh: &Mesh) -> (Mesh, WeldReport) {
    let mut first_at: HashMap<[u32; 3], u32> = HashMap::with_capacity(mesh.vertex_count());
    let mut representatives: Vec<u32> = Vec::new();
    let remap: Vec<u32> = mesh
        .positions
        .iter()
        .enumerate()
        .map(|(i, &p)| {
            *first_at.entry(position_key(p)).or_insert_with(|| {
                representatives.push(i as u32);
                (representatives.len() - 1) as u32
            })
        })
        .collect();
    rebuild(mesh, &remap, &representatives)
}

/// Merges each vertex into the first earlier vertex within `tolerance` (Euclidean),
/// found through a hash grid of cell size `tolerance`. Greedy in vertex order: a
/// chain of points each within tolerance of the next may weld into several groups.
/// A tolerance of zero (or negative, or NaN) is an exact weld; non-finite positions
/// weld only exactly.
pub fn weld(mesh: &Mesh, tolerance: f32) -> (Mesh, WeldReport) {
    if !(tolerance > 0.0) || !tolerance.is_finite() {
        return weld_exact(mesh);
    }
    let tolerance_sq = tolerance * tolerance;
    let cell_of = |p: Vec3| -> Option<[i64; 3]> {
        let c = (p / tolerance).floor();
        // Saturating casts keep huge coordinates in the outermost cells; still exact enough
        // because the distance test below decides.
        c.is_finite().then(|| [c.x as i64, c.y as i64, c.z as i64])
    };
    let mut grid: HashMap<[i64; 3], Vec<u32>> = HashMap::with_capacity(mesh.vertex_count());
    let mut exact: HashMap<[u32; 3], u32> = HashMap::new();
    let mut representatives: Vec<u32> = Vec::new();
    let mut remap = Vec::with_capacity(mesh.vertex_count());
    for (i, &p) in mesh.positions.iter().enumerate() {
        let found = match cell_of(p) {
            Some(cell) => {
                let mut best: Option<u32> = None;
                for dx in -1..=1i64 {
                    for dy in -1..=1i64 {
                        for dz in -1..=1i64 {
                            let neighbour = [
                                cell[0].saturating_add(dx),
                                cell[1].saturating_add(dy),
                                cell[2].saturating_add(dz),
                            ];
                            for &group in grid.get(&neighbour).into_iter().flatten() {
                                let q = mesh.positions[representatives[group as usize] as usize];
                                if p.distance_squared(q) <= tolerance_sq && best.map_or(true, |b| group < b) {
                                    best = Some(group);
                                }
                            }
                        }
                    }
                }
                best.unwrap_or_else(|| {
                    representatives.push(i as u32);
                    let group = (representatives.len() - 1) as u32;
                    grid.entry(cell).or_default().push(group);
                    group
                })
            }
            None => *exact.entry(position_key(p)).or_insert_with(|| {
                representatives.push(i as u32);
                (representatives.len() - 1) as u32
            }),
        };
        remap.push(found);
    }
    rebuild(mesh, &remap, &representatives)
}

/// The welded mesh: vertex `g` is `representatives[g]` of the input, triangles remapped.
/// Triangles naming vertices out of range are kept as they are (unwelded indices past
/// the end stay past the end), so that `validate` still reports them.
fn rebuild(mesh: &Mesh, remap: &[u32], representatives: &[u32]) -> (Mesh, WeldReport) {
    let after = representatives.len() as u32;
    let map = |v: u32| match remap.get(v as usize) {
        Some(&welded) => welded,
        None => after.saturating_add(v - remap.len() as u32),
    };
    let positions = representatives.iter().map(|&r| mesh.positions[r as usize]).collect();
    let normals = mesh.normals.as_ref().filter(|n| n.len() == mesh.vertex_count()).map(|normals| {
        representatives.iter().map(|&r| normals[r as usize]).collect()
    });
    let was_collapsed = |t: &[u32; 3]| t[0] == t[1] || t[1] == t[2] || t[0] == t[2];
    let mut collapsed_faces = 0;
    let triangles = mesh
        .triangles
        .iter()
        .map(|t| {
            let welded = t.map(map);
            if was_collapsed(&welded) && !was_collapsed(t) {
                collapsed_faces += 1;
            }
            welded
        })
        .collect();
    let report = WeldReport {
        vertices_before: mesh.vertex_count(),
        vertices_after: representatives.len(),
        merged: mesh.vertex_count() - representatives.len(),
        collapsed_faces,
    };
    (Mesh { positions, triangles, normals }, report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::icosphere::icosphere;
    use crate::io::{read_mesh_bytes, MeshFormat};

    fn stl_soup(mesh: &Mesh) -> Mesh {
        let mut bytes = Vec::new();
        crate::io::stl::write(&mut bytes, mesh).unwrap();
        read_mesh_bytes(&bytes, MeshFormat::Stl).unwrap()
    }

    #[test]
    fn exact_weld_restores_an_icosphere_from_its_stl_soup() {
        for level in 0..=3 {
            let sphere = icosphere(level).unwrap();
            let soup = stl_soup(&sphere);
            let (welded, report) = weld_exact(&soup);
            assert_eq!(welded.vertex_count(), sphere.vertex_count(), "level {level}");
            assert_eq!(welded.face_count(), sphere.face_count());
            assert_eq!(report.vertices_before, 3 * sphere.face_count());
            assert_eq!(report.vertices_after, 10 * 4usize.pow(level) + 2);
            assert_eq!(report.merged, report.vertices_before - report.vertices_after);
            assert_eq!(report.collapsed_faces, 0);
            for f in 0..sphere.face_count() {
                assert_eq!(welded.corners(f), sphere.corners(f));
            }
            welded.validate().unwrap();
        }
    }

    #[test]
    fn negative_zero_welds_with_zero_and_identical_nans_weld() {
        let positions = vec![Vec3::new(0.0, 1.0, 0.0), Vec3::new(-0.0, 1.0, 0.0), Vec3::X, Vec3::splat(f32::NAN), Vec3::splat(f32::NAN)];
        let mesh = Mesh::new(positions, vec![[0, 2, 3], [1, 2, 4]]);
        let (welded, report) = weld_exact(&mesh);
        assert_eq!(report.vertices_after, 3, "NaN bits are identical here, so they weld too");
        assert_eq!(welded.triangles, vec![[0, 1, 2], [0, 1, 2]]);
        let (_, report) = weld(&mesh, 0.01);
        assert_eq!(report.vertices_after, 3);
    }

    #[test]
    fn tolerance_weld_merges_near_points_only() {
        let soup = stl_soup(&icosphere(2).unwrap());
        // Jitter every corner by less than 1e-4; the closest distinct vertices are ~0.1 apart.
        let mut state = 7u64;
        let mut jitter = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 1e-4
        };
        let mut noisy = soup.clone();
        for p in &mut noisy.positions {
            *p += Vec3::new(jitter(), jitter(), jitter());
        }
        assert_eq!(weld_exact(&noisy).1.vertices_after, noisy.vertex_count());
        let (welded, report) = weld(&noisy, 1e-3);
        assert_eq!(report.vertices_after, 162);
        assert_eq!(report.collapsed_faces, 0);
        welded.validate().unwrap();
        // A tolerance larger than an edge collapses faces, and the report says so.
        let (_, coarse) = weld(&noisy, 0.5);
        assert!(coarse.vertices_after < 162 && coarse.collapsed_faces > 0, "{coarse:?}");
        // Zero and NaN tolerances fall back to the exact weld.
        assert_eq!(weld(&noisy, 0.0).1.vertices_after, noisy.vertex_count());
        assert_eq!(weld(&noisy, f32::NAN).1.vertices_after, noisy.vertex_count());
    }

    #[test]
    fn normals_follow_and_bad_indices_stay_bad() {
        let mut mesh = Mesh::new(vec![Vec3::ZERO, Vec3::X, Vec3::ZERO], vec![[0, 1, 2], [0, 1, 7]]);
        mesh.normals = Some(vec![Vec3::Z, Vec3::Y, Vec3::X]);
        let (welded, report) = weld_exact(&mesh);
        assert_eq!(report.vertices_after, 2);
        assert_eq!(welded.normals, Some(vec![Vec3::Z, Vec3::Y]));
        assert_eq!(welded.triangles[0], [0, 1, 0]);
        assert_eq!(report.collapsed_faces, 1);
        assert!(welded.validate().is_err(), "index 7 still out of range");
    }
}
