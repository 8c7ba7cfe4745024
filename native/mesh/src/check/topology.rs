//! Connectivity checks: the edge table, boundary / non-manifold / inconsistently
//! oriented edges, non-manifold vertices, shells, Euler characteristic and genus.
//!
//! Everything is derived from two flat tables built without hashing:
//! * [`Incidence`]: for every vertex, the face corners at it (a counting sort, CSR).
//! * [`EdgeTable`]: every unique undirected edge with the faces that use it, found per
//!   vertex by sorting that vertex's few neighbours locally, in parallel.
use rayon::prelude::*;

use super::union_find::{ConcurrentUnionFind, ParityUnionFind};
use crate::error::{MeshError, Result};
use crate::mesh::Mesh;

/// Vertices per parallel work unit: big enough to amortise scheduling, small
/// enough for two cores to balance.
const VERTEX_CHUNK: usize = 4096;

/// The face of corner `3f + k` (corner `k` of face `f`) and that face's other two
/// corners, in winding order after it: the corner's outgoing and incoming neighbours.
#[inline]
pub fn corner_and_others(corner: u32, faces: &[[u32; 3]]) -> (usize, [u32; 2]) {
    let (f, k) = ((corner / 3) as usize, (corner % 3) as usize);
    let t = faces[f];
    (f, [t[(k + 1) % 3], t[(k + 2) % 3]])
}

/// Face corners around each vertex. Corner `3f + k` is corner `k` of face `f`.
pub struct Incidence {
    offsets: Vec<u32>,
    corners: Vec<u32>,
}

impl Incidence {
    pub fn build(mesh: &Mesh) -> Result<Incidence> {
        let corner_count = mesh.triangles.len() * 3;
        if corner_count >= u32::MAX as usize / 2 {
            return Err(MeshError::Invalid(format!(
                "{} faces exceed the checker's limit of {}",
                mesh.triangles.len(),
                u32::MAX / 6
            )));
        }
        let vertex_count = mesh.positions.len();
        let mut offsets = vec![0u32; vertex_count + 1];
        for t in &mesh.triangles {
            for &v in t {
                offsets[v as usize + 1] += 1;
            }
        }
        for v in 0..vertex_count {
            offsets[v + 1] += offsets[v];
        }
        let mut cursor: Vec<u32> = offsets[..vertex_count].to_vec();
        let mut corners = vec![0u32; corner_count];
        for (f, t) in mesh.triangles.iter().enumerate() {
            for (k, &v) in t.iter().enumerate() {
                let slot = &mut cursor[v as usize];
                corners[*slot as usize] = (3 * f + k) as u32;
                *slot += 1;
            }
        }
        Ok(Incidence { offsets, corners })
    }

    pub fn vertex_count(&self) -> usize {
        self.offsets.len() - 1
    }

    /// Corners at vertex `v`, in increasing face order.
    #[inline]
    pub fn corners(&self, v: usize) -> &[u32] {
        &self.corners[self.offsets[v] as usize..self.offsets[v + 1] as usize]
    }

    /// Vertices used by at least one face.
    pub fn referenced_vertices(&self) -> usize {
        self.offsets.windows(2).filter(|w| w[1] > w[0]).count()
    }
}

/// Bit set in an [`EdgeTable`] face entry when the face runs the edge from its
/// lower to its higher vertex index.
pub const FORWARD: u32 = 1 << 31;

/// Every unique undirected edge `[low, high]` (sorted by `(low, high)`) and the
/// faces using it, each tagged with [`FORWARD`] for its direction.
pub struct EdgeTable {
    pub vertices: Vec<[u32; 2]>,
    offsets: Vec<u32>,
    faces: Vec<u32>,
}

impl EdgeTable {
    pub fn build(mesh: &Mesh, incidence: &Incidence) -> EdgeTable {
        let tri = &mesh.triangles;
        // Per chunk of vertices: its edges, the end of each edge's face run, the faces.
        type Chunk = (Vec<[u32; 2]>, Vec<u32>, Vec<u32>);
        let chunks: Vec<Chunk> = (0..incidence.vertex_count().div_ceil(VERTEX_CHUNK))
            .into_par_iter()
            .map(|chunk| {
                let range = chunk * VERTEX_CHUNK..((chunk + 1) * VERTEX_CHUNK).min(incidence.vertex_count());
                let mut vertices = Vec::new();
                let mut ends = Vec::new();
                let mut faces = Vec::new();
                // (other vertex, tagged face) for each half-edge leaving v upwards.
                let mut local: Vec<u64> = Vec::with_capacity(32);
                for v in range {
                    local.clear();
                    for &corner in incidence.corners(v) {
                        let (f, [next, prev]) = corner_and_others(corner, tri);
                        // The half-edge v -> next is this corner's own. The half-edge
                        // prev -> v belongs to the previous corner; list it here too
                        // when v is the lower end, unless it is a self-loop v -> v,
                        // which the outgoing side has already listed.
                        if next as usize >= v {
                            let direction = if next as usize > v { FORWARD } else { 0 };
                            local.push(((next as u64) << 32) | (f as u32 | direction) as u64);
                        }
                        if prev as usize > v {
                            local.push(((prev as u64) << 32) | f as u64);
                        }
                    }
                    local.sort_unstable();
                    let mut i = 0;
                    while i < local.len() {
                        let w = (local[i] >> 32) as u32;
                        vertices.push([v as u32, w]);
                        while i < local.len() && (local[i] >> 32) as u32 == w {
                            faces.push(local[i] as u32);
                            i += 1;
                        }
                        ends.push(faces.len() as u32);
                    }
                }
                (vertices, ends, faces)
            })
            .collect();
        let edge_count: usize = chunks.iter().map(|c| c.0.len()).sum();
        let entry_count: usize = chunks.iter().map(|c| c.2.len()).sum();
        let mut table = EdgeTable {
            vertices: Vec::with_capacity(edge_count),
            offsets: Vec::with_capacity(edge_count + 1),
            faces: Vec::with_capacity(entry_count),
        };
        table.offsets.push(0);
        for (vertices, ends, faces) in chunks {
            let base = table.faces.len() as u32;
            table.vertices.extend_from_slice(&vertices);
            table.offsets.extend(ends.iter().map(|e| e + base));
            table.faces.extend_from_slice(&faces);
        }
        table
    }

    pub fn len(&self) -> usize {
        self.vertices.len()
    }

    pub fn is_empty(&self) -> bool {
        self.vertices.is_empty()
    }

    /// Tagged faces of edge `e` (mask with `!FORWARD` for the face index).
    #[inline]
    pub fn faces(&self, e: usize) -> &[u32] {
        &self.faces[self.offsets[e] as usize..self.offsets[e + 1] as usize]
    }

    /// Number of faces on edge `e`.
    #[inline]
    pub fn valence(&self, e: usize) -> usize {
        (self.offsets[e + 1] - self.offsets[e]) as usize
    }

    /// Edges whose face count satisfies `keep`, in table order.
    pub fn edges_where(&self, keep: impl Fn(usize) -> bool + Sync) -> Vec<[u32; 2]> {
        (0..self.len()).into_par_iter().filter(|&e| keep(e)).map(|e| self.vertices[e]).collect()
    }
}

/// Edges used by exactly one face.
pub fn boundary_edges(edges: &EdgeTable) -> Vec<[u32; 2]> {
    edges.edges_where(|e| edges.valence(e) == 1)
}

/// Edges used by three or more faces.
pub fn non_manifold_edges(edges: &EdgeTable) -> Vec<[u32; 2]> {
    edges.edges_where(|e| edges.valence(e) >= 3)
}

/// Open3D's `get_non_manifold_edges(allow_boundary_edges=False)`: every edge not
/// used by exactly two faces.
pub fn non_manifold_edges_open3d(edges: &EdgeTable) -> usize {
    (0..edges.len()).into_par_iter().filter(|&e| edges.valence(e) != 2).count()
}

/// Two-face edges whose faces run them in the same direction.
pub fn inconsistent_edges(edges: &EdgeTable) -> Vec<[u32; 2]> {
    edges.edges_where(|e| match edges.faces(e) {
        [a, b] => (a & FORWARD) == (b & FORWARD),
        _ => false,
    })
}

/// Vertices whose faces do not form a single fan connected through edges at the
/// vertex (bowties, two cones touching at a tip). Unreferenced vertices are not
/// non-manifold.
pub fn non_manifold_vertices(mesh: &Mesh, incidence: &Incidence) -> Vec<u32> {
    let tri = &mesh.triangles;
    let chunks: Vec<Vec<u32>> = (0..incidence.vertex_count().div_ceil(VERTEX_CHUNK))
        .into_par_iter()
        .map(|chunk| {
            let range = chunk * VERTEX_CHUNK..((chunk + 1) * VERTEX_CHUNK).min(incidence.vertex_count());
            let mut found = Vec::new();
            // (neighbour vertex, local face slot) and a tiny union–find over slots.
            let mut local: Vec<u64> = Vec::with_capacity(32);
            let mut parent: Vec<u32> = Vec::with_capacity(16);
            for v in range {
                let corners = incidence.corners(v);
                if corners.len() <= 1 {
                    continue;
                }
                local.clear();
                parent.clear();
                for (slot, &corner) in corners.iter().enumerate() {
                    for u in corner_and_others(corner, tri).1 {
                        local.push((u as u64) << 32 | slot as u64);
                    }
                    parent.push(slot as u32);
                }
                local.sort_unstable();
                let mut components = corners.len();
                for pair in local.windows(2) {
                    if pair[0] >> 32 == pair[1] >> 32 {
                        let (a, b) = (root(&mut parent, pair[0] as u32), root(&mut parent, pair[1] as u32));
                        if a != b {
                            parent[a.max(b) as usize] = a.min(b);
                            components -= 1;
                        }
                    }
                }
                if components > 1 {
                    found.push(v as u32);
                }
            }
            found
        })
        .collect();
    chunks.concat()
}

fn root(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        parent[x as usize] = parent[parent[x as usize] as usize];
        x = parent[x as usize];
    }
    x
}

/// Number of edge-connected components of faces.
pub fn shells(mesh: &Mesh, edges: &EdgeTable) -> usize {
    let sets = ConcurrentUnionFind::new(mesh.triangles.len());
    (0..edges.len()).into_par_iter().with_min_len(4096).for_each(|e| {
        let faces = edges.faces(e);
        let first = faces[0] & !FORWARD;
        for &f in &faces[1..] {
            sets.union(first, f & !FORWARD);
        }
    });
    sets.count_roots()
}

/// V − E + F, counting only vertices that some face uses.
pub fn euler_characteristic(mesh: &Mesh, incidence: &Incidence, edges: &EdgeTable) -> i64 {
    incidence.referenced_vertices() as i64 - edges.len() as i64 + mesh.triangles.len() as i64
}

/// Whether every edge-connected shell can be oriented consistently (no Möbius-like
/// twist), judged on the two-face edges. Cheap when the mesh is already consistent.
pub fn orientable(mesh: &Mesh, edges: &EdgeTable, inconsistent_edge_count: usize) -> bool {
    if inconsistent_edge_count == 0 {
        return true;
    }
    let mut flips = ParityUnionFind::new(mesh.triangles.len());
    (0..edges.len()).all(|e| match edges.faces(e) {
        // Same direction on the edge: exactly one of the two faces must flip.
        [a, b] => flips.relate(a & !FORWARD, b & !FORWARD, (a & FORWARD) == (b & FORWARD)),
        _ => true,
    })
}

/// Total genus of a closed, edge- and vertex-manifold, orientable mesh:
/// Σ (2 − χᵢ)/2 over shells = shells − χ/2. `None` when the formula does not apply.
pub fn genus(closed_orientable_manifold: bool, shells: usize, euler: i64) -> Option<i64> {
    let twice = 2 * shells as i64 - euler;
    (closed_orientable_manifold && twice >= 0 && twice % 2 == 0).then_some(twice / 2)
}
