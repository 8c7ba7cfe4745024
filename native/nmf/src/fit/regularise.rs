//! Mesh regularisers of the fit loss, with their gradients: terms on the flowed template's
//! vertices that keep its triangles even while the Chamfer terms pull it onto the points.
//!
//! - **Uniform Laplacian**: the mean over vertices of |v − mean of its neighbours|². It is
//!   zero on a flat, evenly spaced patch and grows where a vertex leaves its ring (spikes,
//!   folds in the making, crowding), so it smooths without preferring any size.
//! - **Edge length**: the mean over edges of |a − b|². On its own it shrinks the mesh; beside
//!   the Chamfer terms it penalises the long, stretched edges a flow makes where it spreads
//!   the template thin.
//!
//! Both are functions of the vertex positions only, so they join the loss through
//! ∂L/∂(vertices of the stage they are applied to), like the Chamfer terms.
use std::collections::HashSet;

/// The template's connectivity (unique edges, each vertex's neighbour ring in compressed
/// rows), computed once for a face list.
pub struct MeshRegulariser {
    edges: Vec<[u32; 2]>,
    ring_start: Vec<u32>,
    ring: Vec<u32>,
    /// Per vertex: its position minus the mean of its ring, from the last Laplacian evaluation.
    delta: Vec<[f32; 3]>,
}

impl MeshRegulariser {
    /// The connectivity of `faces` over `vertex_count` vertices (every index must be below it).
    pub fn new(faces: &[[u32; 3]], vertex_count: usize) -> Self {
        let mut seen = HashSet::with_capacity(faces.len() * 3 / 2);
        let mut edges = Vec::with_capacity(faces.len() * 3 / 2);
        for f in faces {
            for k in 0..3 {
                let (a, b) = (f[k], f[(k + 1) % 3]);
                let key = (a.min(b), a.max(b));
                if seen.insert(key) {
                    edges.push([key.0, key.1]);
                }
            }
        }
        let mut degree = vec![0u32; vertex_count + 1];
        for e in &edges {
            degree[e[0] as usize + 1] += 1;
            degree[e[1] as usize + 1] += 1;
        }
        let mut ring_start = degree;
        for i in 1..ring_start.len() {
            ring_start[i] += ring_start[i - 1];
        }
        let mut fill = ring_start.clone();
        let mut ring = vec![0u32; edges.len() * 2];
        for e in &edges {
            for (from, to) in [(e[0], e[1]), (e[1], e[0])] {
                ring[fill[from as usize] as usize] = to;
                fill[from as usize] += 1;
            }
        }
        MeshRegulariser { edges, ring_start, ring, delta: vec![[0.0; 3]; vertex_count] }
    }

    /// The uniform Laplacian term of `vertices` (flat V×3, the vertex count given to
    /// [`MeshRegulariser::new`]); adds `weight` × its gradient into `grad` (flat V×3) and
    /// returns the term (unweighted). Vertices without neighbours contribute nothing.
    pub fn laplacian(&mut self, vertices: &[f32], weight: f32, grad: &mut [f32]) -> f64 {
        let n = self.delta.len();
        let mut total = 0.0f64;
        for i in 0..n {
            let ring = &self.ring[self.ring_start[i] as usize..self.ring_start[i + 1] as usize];
            if ring.is_empty() {
                self.delta[i] = [0.0; 3];
                continue;
            }
            let mut mean = [0.0f32; 3];
            for &j in ring {
                for c in 0..3 {
                    mean[c] += vertices[3 * j as usize + c];
                }
            }
            let inv = 1.0 / ring.len() as f32;
            let d: [f32; 3] = std::array::from_fn(|c| vertices[3 * i + c] - mean[c] * inv);
            total += (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) as f64;
            self.delta[i] = d;
        }
        // L = (1/n) Σ_i |δ_i|², δ_i = v_i − (1/|R_i|) Σ_{j∈R_i} v_j.
        let scale = 2.0 * weight / n as f32;
        for i in 0..n {
            let ring = &self.ring[self.ring_start[i] as usize..self.ring_start[i + 1] as usize];
            if ring.is_empty() {
                continue;
            }
            let d = self.delta[i];
            let share = scale / ring.len() as f32;
            for c in 0..3 {
                grad[3 * i + c] += scale * d[c];
            }
            for &j in ring {
                for c in 0..3 {
                    grad[3 * j as usize + c] -= share * d[c];
                }
            }
        }
        total / n as f64
    }

    /// The edge-length term of `vertices` (flat V×3): the mean squared edge length; adds
    /// `weight` × its gradient into `grad` and returns the term (unweighted).
    pub fn edge_length(&self, vertices: &[f32], weight: f32, grad: &mut [f32]) -> f64 {
        if self.edges.is_empty() {
            return 0.0;
        }
        let scale = 2.0 * weight / self.edges.len() as f32;
        let mut total = 0.0f64;
        for e in &self.edges {
            let (a, b) = (3 * e[0] as usize, 3 * e[1] as usize);
            for c in 0..3 {
                let d = vertices[a + c] - vertices[b + c];
                total += (d * d) as f64;
                grad[a + c] += scale * d;
                grad[b + c] -= scale * d;
            }
        }
        total / self.edges.len() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::template::Template;
    use meshflow_mesh::rng::SplitMix64;

    /// Each term's gradient against central differences in f64-rounded steps, on a jittered
    /// icosphere (the shape the fit applies them to).
    #[test]
    fn gradients_match_finite_differences() {
        let template = Template::icosphere(1).unwrap();
        let faces = template.mesh().triangles.clone();
        let mut v = template.flat_vertices();
        let mut rng = SplitMix64::new(3);
        v.iter_mut().for_each(|x| *x += rng.symmetric(0.05));
        let mut reg = MeshRegulariser::new(&faces, v.len() / 3);
        for term in 0..2 {
            let eval = |reg: &mut MeshRegulariser, v: &[f32], g: &mut [f32]| {
                if term == 0 {
                    reg.laplacian(v, 1.0, g)
                } else {
                    reg.edge_length(v, 1.0, g)
                }
            };
            let mut grad = vec![0.0f32; v.len()];
            eval(&mut reg, &v, &mut grad);
            let h = 1e-3f32;
            let mut scratch = vec![0.0f32; v.len()];
            for i in (0..v.len()).step_by(7) {
                let mut plus = v.clone();
                plus[i] += h;
                let mut minus = v.clone();
                minus[i] -= h;
                let numeric = (eval(&mut reg, &plus, &mut scratch) - eval(&mut reg, &minus, &mut scratch)) / (2.0 * h as f64);
                let err = (numeric - grad[i] as f64).abs();
                assert!(err <= 1e-3 * numeric.abs().max(1e-2), "term {term}, coordinate {i}: {numeric} vs {}", grad[i]);
            }
        }
    }

    #[test]
    /// On a sphere the uniform Laplacian is the curvature's (about h² / r per vertex); one
    /// vertex pushed out by half the radius adds far more than every other vertex's share.
    fn a_spike_raises_the_laplacian_of_a_sphere() {
        let template = Template::icosphere(2).unwrap();
        let faces = template.mesh().triangles.clone();
        let mut v = template.flat_vertices();
        let mut reg = MeshRegulariser::new(&faces, v.len() / 3);
        let mut g = vec![0.0f32; v.len()];
        let even = reg.laplacian(&v, 1.0, &mut g);
        v[0] *= 1.5;
        v[1] *= 1.5;
        v[2] *= 1.5;
        let spiked = reg.laplacian(&v, 1.0, &mut g);
        assert!(spiked > 1.5 * even, "{even} -> {spiked}");
        assert_eq!(reg.edges.len(), faces.len() * 3 / 2, "a closed triangle mesh has 3F/2 edges");
    }
}
