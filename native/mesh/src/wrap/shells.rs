//! The closed surface's shells (connected pieces), measured and filtered.
//!
//! Rule for dropping a shell, applied to the iso-surface before any remeshing:
//! * thin: its mean thickness `3V / A` (a ball of radius R gives R, a slab of thickness
//!   t gives about 1.5 t) is below one voxel. Such shells are what a flat or open patch
//!   leaves after the closing: no real inside, only grid-scale slivers;
//! * speck: its area is below [`SPECK_SHARE`] of the largest shell's and below
//!   [`SPECK_SPACINGS`] squared spacings (fewer than about that many points support
//!   it): clumps of stray points.
//! Everything else is an object and keeps its own shell.
use crate::mesh::Mesh;
use crate::Vec3;

pub const SPECK_SHARE: f64 = 0.01;
pub const SPECK_SPACINGS: f64 = 200.0;

/// One shell's measures.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ShellMeasure {
    pub faces: usize,
    pub area: f64,
    pub volume: f64,
    /// 3·volume / area.
    pub thickness: f64,
    /// From the Euler characteristic (closed orientable shells only).
    pub genus: i64,
}

/// Shell id per face (0..count) by union of faces sharing a vertex, and the count.
pub fn label_faces(mesh: &Mesh) -> (Vec<u32>, usize) {
    let mut parent: Vec<u32> = (0..mesh.positions.len() as u32).collect();
    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            parent[x as usize] = parent[parent[x as usize] as usize];
            x = parent[x as usize];
        }
        x
    }
    for t in &mesh.triangles {
        for &v in &t[1..] {
            let (a, b) = (find(&mut parent, t[0]), find(&mut parent, v));
            if a != b {
                parent[a.max(b) as usize] = a.min(b);
            }
        }
    }
    let mut id = vec![u32::MAX; mesh.positions.len()];
    let mut count = 0usize;
    let mut labels = Vec::with_capacity(mesh.triangles.len());
    for t in &mesh.triangles {
        let root = find(&mut parent, t[0]) as usize;
        if id[root] == u32::MAX {
            id[root] = count as u32;
            count += 1;
        }
        labels.push(id[root]);
    }
    (labels, count)
}

/// Measures of every shell of a closed manifold mesh.
pub fn measure(mesh: &Mesh) -> (Vec<u32>, Vec<ShellMeasure>) {
    let (labels, count) = label_faces(mesh);
    let mut m = vec![ShellMeasure { faces: 0, area: 0.0, volume: 0.0, thickness: 0.0, genus: 0 }; count];
    let mut vertices = vec![0i64; count];
    let mut seen = vec![false; mesh.positions.len()];
    for (f, t) in mesh.triangles.iter().enumerate() {
        let s = &mut m[labels[f] as usize];
        let [a, b, c] = t.map(|v| mesh.positions[v as usize].as_dvec3());
        s.faces += 1;
        s.area += 0.5 * (b - a).cross(c - a).length();
        s.volume += a.dot(b.cross(c)) / 6.0;
        for &v in t {
            if !seen[v as usize] {
                seen[v as usize] = true;
                vertices[labels[f] as usize] += 1;
            }
        }
    }
    for (s, &v) in m.iter_mut().zip(&vertices) {
        s.thickness = if s.area > 0.0 { 3.0 * s.volume / s.area } else { 0.0 };
        // Closed manifold: E = 3F/2, χ = V − E + F = 2 − 2g.
        let euler = v - (s.faces as i64) / 2;
        s.genus = (2 - euler) / 2;
    }
    (labels, m)
}

/// Why a shell is dropped, if it is.
pub fn drop_reason(s: &ShellMeasure, largest_area: f64, voxel: f32, spacing: f32) -> Option<String> {
    if s.thickness < voxel as f64 {
        return Some(format!(
            "a shell {:.3} thick on average (below one voxel, {voxel:.3}): no volume inside",
            s.thickness
        ));
    }
    let speck = (SPECK_SPACINGS * (spacing as f64).powi(2)).min(largest_area * SPECK_SHARE);
    if s.area < speck {
        return Some(format!("a speck of area {:.3e} (below {speck:.3e}): stray points", s.area));
    }
    None
}

/// The faces of the shells flagged `keep`, with unused vertices removed.
pub fn keep_shells(mesh: &Mesh, labels: &[u32], keep: &[bool]) -> Mesh {
    let mut remap = vec![u32::MAX; mesh.positions.len()];
    let mut positions: Vec<Vec3> = Vec::new();
    let mut triangles = Vec::new();
    for (t, &l) in mesh.triangles.iter().zip(labels) {
        if !keep[l as usize] {
            continue;
        }
        triangles.push(t.map(|v| {
            if remap[v as usize] == u32::MAX {
                remap[v as usize] = positions.len() as u32;
                positions.push(mesh.positions[v as usize]);
            }
            remap[v as usize]
        }));
    }
    Mesh::new(positions, triangles)
}
