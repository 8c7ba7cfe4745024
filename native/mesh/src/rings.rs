//! Vertex rings: each vertex's unique edge neighbours, in compressed rows. The smoothing
//! operators ([`crate::smooth`], the refinement flow's field smoothing and relaxation)
//! all walk the one-ring, and they share this table instead of rebuilding edges.
use rayon::prelude::*;

use crate::mesh::Mesh;

/// For vertex `v`, `of_vertex(v)` lists its edge neighbours once each, sorted.
#[derive(Debug, Clone)]
pub struct VertexRings {
    offsets: Vec<usize>,
    indices: Vec<u32>,
}

impl VertexRings {
    /// Rings of every vertex of `mesh`. Contract: triangles naming a vertex out of range
    /// are skipped, a repeated index in a triangle gives no self-edge, and a vertex no
    /// triangle uses has an empty ring.
    pub fn of(mesh: &Mesh) -> VertexRings {
        let n = mesh.vertex_count();
        let mut pairs: Vec<(u32, u32)> = Vec::with_capacity(mesh.face_count() * 6);
        for t in mesh.triangles.iter().filter(|t| t.iter().all(|&v| (v as usize) < n)) {
            for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                if a != b {
                    pairs.push((a, b));
                    pairs.push((b, a));
                }
            }
        }
        pairs.par_sort_unstable();
        pairs.dedup();
        let mut offsets = vec![0usize; n + 1];
        for &(a, _) in &pairs {
            offsets[a as usize + 1] += 1;
        }
        for v in 0..n {
            offsets[v + 1] += offsets[v];
        }
        VertexRings { offsets, indices: pairs.into_iter().map(|(_, b)| b).collect() }
    }

    pub fn vertex_count(&self) -> usize {
        self.offsets.len() - 1
    }

    pub fn of_vertex(&self, v: usize) -> &[u32] {
        &self.indices[self.offsets[v]..self.offsets[v + 1]]
    }

    /// Every undirected edge once, as `(low, high)`.
    pub fn edges(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        (0..self.vertex_count()).flat_map(move |v| {
            self.of_vertex(v).iter().filter(move |&&u| u as usize > v).map(move |&u| (v as u32, u))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::icosphere::icosphere;

    #[test]
    fn icosphere_rings_have_valence_five_or_six_and_edges_count_once() {
        let m = icosphere(2).unwrap();
        let rings = VertexRings::of(&m);
        assert!((0..m.vertex_count()).all(|v| matches!(rings.of_vertex(v).len(), 5 | 6)));
        assert_eq!(rings.edges().count(), m.face_count() * 3 / 2);
    }
}
