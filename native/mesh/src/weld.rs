//! Welding: the explicit, reported merge of vertices that share a position.
//!
//! Readers never weld (STL and many OBJ exports are triangle soups, and Blender's soft
//! body collapses on an unwelded mesh, so the checker must see that). Welding keeps
//! every triangle, including any that collapse to repeated corners under a
//! tolerance weld: those are counted in the report and left for the checker to flag.
//! Vertices keep the order of their first occurrence, and a merged vertex keeps the
//! position and normal of the first vertex of its group, so the result is deterministic.
use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use glam::Vec3;

use crate::mesh::Mesh;
use crate::progress::{Cancelled, Progress};

/// Vertices between two looks at the cancel flag: a few milliseconds of hashing, so a
/// cancel is seen well within the 0.5 s the UI promises, at one relaxed load per block.
const CHECK_EVERY: usize = 1 << 16;

/// A cancel flag and progress sink that a pass polls every [`CHECK_EVERY`] items; the
/// cancel-free entry points pass `None`.
#[derive(Clone, Copy)]
struct Steps<'a> {
    progress: Option<&'a Progress>,
    /// The share of the whole job this pass covers: `[start, start + span]`.
    start: f32,
    span: f32,
}

impl Steps<'_> {
    fn at(&self, done: usize, total: usize) -> Result<(), Cancelled> {
        match self.progress {
            Some(p) if done % CHECK_EVERY == 0 => {
                p.set(self.start + self.span * done as f32 / total.max(1) as f32);
                p.checkpoint()
            }
            _ => Ok(()),
        }
    }
}

/// Multiply-rotate hashing (as in rustc's FxHash) for the small integer keys here:
/// several times faster than the default SipHash, and these keys are not attacker-chosen
/// in a way that matters (a bad file costs time, not correctness).
#[derive(Default)]
struct FastHasher(u64);

impl Hasher for FastHasher {
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(b as u64);
        }
    }
    fn write_u32(&mut self, n: u32) {
        self.write_u64(n as u64);
    }
    fn write_i64(&mut self, n: i64) {
        self.write_u64(n as u64);
    }
    fn write_usize(&mut self, n: usize) {
        self.write_u64(n as u64);
    }
    fn write_u64(&mut self, n: u64) {
        self.0 = (self.0.rotate_left(5) ^ n).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
    /// Multiplication only carries low bits upward; folding the high half down gives
    /// the table's index bits a share of every input bit (integer-valued coordinates
    /// have all-zero low mantissa bits).
    fn finish(&self) -> u64 {
        self.0 ^ (self.0 >> 32)
    }
}

type FastMap<K, V> = HashMap<K, V, BuildHasherDefault<FastHasher>>;

fn fast_map<K, V>(capacity: usize) -> FastMap<K, V> {
    FastMap::with_capacity_and_hasher(capacity, Default::default())
}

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

/// Vertex groups: `remap[v]` is the group of vertex `v`, `representatives[g]` the
/// first vertex of group `g`.
struct Groups {
    remap: Vec<u32>,
    representatives: Vec<u32>,
}

/// Merges vertices at bit-identical positions (-0.0 and 0.0 count as equal; NaN
/// coordinates weld only with the same NaN bits).
pub fn weld_exact(mesh: &Mesh) -> (Mesh, WeldReport) {
    let none = Steps { progress: None, start: 0.0, span: 1.0 };
    match exact_groups(&mesh.positions, none) {
        Ok(groups) => rebuild(mesh, &groups),
        Err(Cancelled) => unreachable!("no progress, no cancel"),
    }
}

/// [`weld_exact`] with progress (0 to 1) and cancel: `Err(Cancelled)` within
/// 65,536 vertices of `progress.cancel()`. Linear time in the vertex count.
pub fn weld_exact_with(mesh: &Mesh, progress: &Progress) -> Result<(Mesh, WeldReport), Cancelled> {
    let groups = exact_groups(&mesh.positions, Steps { progress: Some(progress), start: 0.0, span: 0.9 })?;
    progress.checkpoint()?;
    let welded = rebuild(mesh, &groups);
    progress.set(1.0);
    Ok(welded)
}

fn exact_groups(positions: &[Vec3], steps: Steps) -> Result<Groups, Cancelled> {
    let mut first_at: FastMap<[u32; 3], u32> = fast_map(positions.len());
    let mut representatives: Vec<u32> = Vec::new();
    let mut remap = Vec::with_capacity(positions.len());
    for (i, &p) in positions.iter().enumerate() {
        steps.at(i, positions.len())?;
        remap.push(*first_at.entry(position_key(p)).or_insert_with(|| {
            representatives.push(i as u32);
            (representatives.len() - 1) as u32
        }));
    }
    Ok(Groups { remap, representatives })
}

/// Merges each vertex into the first earlier vertex within `tolerance` (Euclidean),
/// found through a hash grid. Greedy in vertex order: a chain of points each within
/// tolerance of the next may weld into several groups. A tolerance of zero (or
/// negative, infinite or NaN) is an exact weld; non-finite positions weld only exactly.
pub fn weld(mesh: &Mesh, tolerance: f32) -> (Mesh, WeldReport) {
    match weld_steps(mesh, tolerance, None) {
        Ok(welded) => welded,
        Err(Cancelled) => unreachable!("no progress, no cancel"),
    }
}

/// [`weld`] with progress (0 to 1) and cancel: `Err(Cancelled)` within 65,536 vertices
/// of `progress.cancel()`. Linear time: a grid cell twice the tolerance wide holds a
/// bounded number of groups (their representatives are more than `tolerance` apart).
pub fn weld_with(mesh: &Mesh, tolerance: f32, progress: &Progress) -> Result<(Mesh, WeldReport), Cancelled> {
    let welded = weld_steps(mesh, tolerance, Some(progress))?;
    progress.set(1.0);
    Ok(welded)
}

fn weld_steps(mesh: &Mesh, tolerance: f32, progress: Option<&Progress>) -> Result<(Mesh, WeldReport), Cancelled> {
    let exact_steps = Steps { progress, start: 0.0, span: 0.4 };
    if tolerance.is_nan() || tolerance <= 0.0 || tolerance.is_infinite() {
        let groups = exact_groups(&mesh.positions, Steps { span: 0.9, ..exact_steps })?;
        progress.map_or(Ok(()), Progress::checkpoint)?;
        return Ok(rebuild(mesh, &groups));
    }
    // Exact duplicates first (one hash lookup each; a soup has six copies of most
    // positions), then the grid search over the distinct positions only. The result
    // is the same as searching every vertex: a copy of a position always joins the
    // group its first occurrence joined, as every group created since has a larger number.
    let exact = exact_groups(&mesh.positions, exact_steps)?;
    let distinct: Vec<Vec3> = exact.representatives.iter().map(|&r| mesh.positions[r as usize]).collect();
    let near = tolerance_groups(&distinct, tolerance, Steps { progress, start: 0.4, span: 0.5 })?;
    let groups = Groups {
        remap: exact.remap.iter().map(|&e| near.remap[e as usize]).collect(),
        representatives: near.representatives.iter().map(|&d| exact.representatives[d as usize]).collect(),
    };
    progress.map_or(Ok(()), Progress::checkpoint)?;
    Ok(rebuild(mesh, &groups))
}

fn tolerance_groups(positions: &[Vec3], tolerance: f32, steps: Steps) -> Result<Groups, Cancelled> {
    let tolerance_sq = tolerance * tolerance;
    // Cells twice the tolerance wide: a ball of radius `tolerance` then touches at
    // most two cells per axis, its own and the neighbour on the side it is nearer to,
    // so 8 cells are searched instead of 27.
    let scale = 1.0 / (2.0 * tolerance);
    // Each grid cell holds a chain of groups: `head[cell]`, then `next[group]`.
    let mut head: FastMap<[i64; 3], u32> = fast_map(positions.len());
    let mut next: Vec<u32> = Vec::with_capacity(positions.len());
    let mut exact: FastMap<[u32; 3], u32> = fast_map(0);
    let mut representatives: Vec<u32> = Vec::new();
    let mut remap = Vec::with_capacity(positions.len());
    const END: u32 = u32::MAX;
    for (i, &p) in positions.iter().enumerate() {
        steps.at(i, positions.len())?;
        let scaled = p * scale;
        let cell = scaled.floor();
        if !cell.is_finite() || cell.abs().max_element() > 1e15 {
            // Non-finite (or absurdly far) positions: exact weld only.
            let group = *exact.entry(position_key(p)).or_insert_with(|| {
                representatives.push(i as u32);
                next.push(END);
                (representatives.len() - 1) as u32
            });
            remap.push(group);
            continue;
        }
        let base = [cell.x as i64, cell.y as i64, cell.z as i64];
        let side = (scaled - cell).to_array().map(|f| if f < 0.5 { -1i64 } else { 1 });
        let mut best: Option<u32> = None;
        for corner in 0..8 {
            let key = [0, 1, 2].map(|axis| base[axis] + if corner >> axis & 1 == 1 { side[axis] } else { 0 });
            let mut group = head.get(&key).copied().unwrap_or(END);
            while group != END {
                let q = positions[representatives[group as usize] as usize];
                if p.distance_squared(q) <= tolerance_sq && best.map_or(true, |b| group < b) {
                    best = Some(group);
                }
                group = next[group as usize];
            }
        }
        let group = best.unwrap_or_else(|| {
            representatives.push(i as u32);
            let group = (representatives.len() - 1) as u32;
            let previous = head.insert(base, group).unwrap_or(END);
            next.push(previous);
            group
        });
        remap.push(group);
    }
    Ok(Groups { remap, representatives })
}

/// The welded mesh: vertex `g` is `representatives[g]` of the input, triangles remapped.
/// Triangles naming vertices out of range are kept as they are (unwelded indices past
/// the end stay past the end), so that `validate` still reports them.
fn rebuild(mesh: &Mesh, groups: &Groups) -> (Mesh, WeldReport) {
    let (remap, representatives) = (&groups.remap, &groups.representatives);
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

    /// The greedy rule the grid implements, by brute force over all earlier groups.
    fn brute_force_groups(positions: &[Vec3], tolerance: f32) -> Vec<u32> {
        let mut representatives: Vec<Vec3> = Vec::new();
        positions
            .iter()
            .map(|&p| match representatives.iter().position(|&q| p.distance_squared(q) <= tolerance * tolerance) {
                Some(g) => g as u32,
                None => {
                    representatives.push(p);
                    (representatives.len() - 1) as u32
                }
            })
            .collect()
    }

    #[test]
    fn grid_weld_equals_brute_force() {
        let mut rng = crate::sample::SplitMix64::new(5);
        for (count, tolerance) in [(500, 0.05f32), (2000, 0.02), (2000, 0.1), (300, 0.3)] {
            let mut positions: Vec<Vec3> =
                (0..count).map(|_| Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) - 0.5).collect();
            // Exact copies too, as in a soup.
            for k in 0..count / 4 {
                positions.push(positions[(k * 7) % count]);
            }
            let triangles = (0..positions.len() as u32 / 3).map(|f| [3 * f, 3 * f + 1, 3 * f + 2]).collect();
            let mesh = Mesh::new(positions.clone(), triangles);
            let (welded, report) = weld(&mesh, tolerance);
            let expected = brute_force_groups(&positions, tolerance);
            let groups = *expected.iter().max().unwrap() as usize + 1;
            assert_eq!(report.vertices_after, groups, "{count} {tolerance}");
            for (f, t) in mesh.triangles.iter().enumerate() {
                assert_eq!(welded.triangles[f], t.map(|v| expected[v as usize]), "{count} {tolerance}");
            }
        }
    }

    #[test]
    fn the_progress_entry_points_weld_the_same_and_stop_on_cancel() {
        let soup = stl_soup(&icosphere(3).unwrap());
        let progress = Progress::new();
        assert_eq!(weld_exact_with(&soup, &progress).unwrap(), weld_exact(&soup));
        assert_eq!(progress.fraction(), 1.0);
        assert_eq!(weld_with(&soup, 1e-3, &Progress::new()).unwrap(), weld(&soup, 1e-3));
        let cancelled = Progress::new();
        cancelled.cancel();
        assert_eq!(weld_exact_with(&soup, &cancelled), Err(Cancelled));
        assert_eq!(weld_with(&soup, 1e-3, &cancelled), Err(Cancelled));
        assert_eq!(weld_with(&soup, 0.0, &cancelled), Err(Cancelled));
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
