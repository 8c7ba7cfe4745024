//! The fit's normal term, for inputs that carry normals (PLY `nx ny nz`, N×6 arrays): each
//! point sampled on M_p2 should lie on a face whose normal agrees with the normal of its
//! nearest input point (the pair Chamfer already found).
//!
//! `L_n = mean over samples of 1 − (n_f · m_j)²`, with `n_f` the unit normal of the
//! sample's face and `m_j` the unit input normal. Squaring makes it blind to the normal's
//! sign, so scans with unoriented (or inconsistently oriented) normals do not fight the
//! flow, whose orientation is fixed by the template. Chamfer pulls points onto the surface
//! but is indifferent to how the triangles between them tilt; this term is what says the
//! faces should lie along it. The nearest-point pairing is held fixed in the gradient, as
//! Chamfer's own is.
use meshflow_mesh::Vec3;

/// A reusable buffer for the per-face gradient (faces can be hit by many samples).
#[derive(Default)]
pub struct NormalTerm {
    face_grad: Vec<Vec3>,
}

impl NormalTerm {
    /// `L_n` of samples drawn on the mesh (`vertices` flat V×3, each sample's face given by
    /// its `corners`), paired with the unit normals `paired_normals` (one per sample), and
    /// `weight · ∂L_n/∂vertices` added into `vertex_grad` (flat V×3). Degenerate faces
    /// (zero area) contribute 1 and no gradient. Returns `L_n` unweighted; 0 for no samples.
    pub fn evaluate(
        &mut self,
        vertices: &[f32],
        corners: &[[u32; 3]],
        paired_normals: &[Vec3],
        weight: f32,
        vertex_grad: &mut [f32],
    ) -> f64 {
        debug_assert_eq!(corners.len(), paired_normals.len());
        if corners.is_empty() {
            return 0.0;
        }
        let vertex = |i: u32| Vec3::from_slice(&vertices[3 * i as usize..3 * i as usize + 3]);
        let scale = weight / corners.len() as f32;
        let mut loss = 0.0f64;
        self.face_grad.clear();
        for (f, m) in corners.iter().zip(paired_normals) {
            let (a, b, c) = (vertex(f[0]), vertex(f[1]), vertex(f[2]));
            let (e1, e2) = (b - a, c - a);
            let u = e1.cross(e2);
            let len = u.length();
            if !(len > 0.0 && len.is_finite()) {
                loss += 1.0;
                continue;
            }
            let n = u / len;
            let d = n.dot(*m);
            loss += (1.0 - d * d) as f64;
            // ∂/∂n of −d² is −2 d m; through n = u/|u|: (I − n nᵀ)/|u|; through u = e1 × e2.
            let gn = *m * (-2.0 * d * scale);
            let gu = (gn - n * gn.dot(n)) / len;
            let (ge1, ge2) = (e2.cross(gu), gu.cross(e1));
            for (k, g) in [(f[0], -(ge1 + ge2)), (f[1], ge1), (f[2], ge2)] {
                let i = 3 * k as usize;
                vertex_grad[i] += g.x;
                vertex_grad[i + 1] += g.y;
                vertex_grad[i + 2] += g.z;
            }
        }
        loss / corners.len() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Central differences of L_n against the analytic gradient on a small tilted mesh.
    #[test]
    fn the_gradient_matches_finite_differences() {
        let vertices: Vec<f32> = vec![0.0, 0.0, 0.1, 1.0, 0.2, 0.0, 0.1, 1.0, 0.3, 1.2, 1.1, -0.2];
        let corners = vec![[0, 1, 2], [1, 3, 2], [0, 1, 2]];
        let normals = vec![Vec3::new(0.0, 0.0, 1.0), Vec3::new(0.3, -0.2, 0.93).normalize(), Vec3::new(-1.0, 0.0, 0.0)];
        let mut term = NormalTerm::default();
        let mut grad = vec![0.0f32; vertices.len()];
        let loss = term.evaluate(&vertices, &corners, &normals, 1.0, &mut grad);
        assert!(loss > 0.0 && loss < 1.0, "{loss}");
        let mut scratch = vec![0.0f32; vertices.len()];
        for i in 0..vertices.len() {
            let h = 1e-3f32;
            let mut at = |delta: f32| {
                let mut v = vertices.clone();
                v[i] += delta;
                term.evaluate(&v, &corners, &normals, 1.0, &mut scratch)
            };
            let numeric = (at(h) - at(-h)) / (2.0 * h as f64);
            assert!((numeric - grad[i] as f64).abs() < 2e-3, "coordinate {i}: numeric {numeric} vs {}", grad[i]);
        }
    }

    #[test]
    fn aligned_faces_cost_nothing_either_way_round() {
        let vertices: Vec<f32> = vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        let mut grad = vec![0.0f32; 9];
        let mut term = NormalTerm::default();
        for m in [Vec3::Z, -Vec3::Z] {
            assert!(term.evaluate(&vertices, &[[0, 1, 2]], &[m], 1.0, &mut grad).abs() < 1e-7);
        }
        assert!(grad.iter().all(|g| g.abs() < 1e-6), "{grad:?}");
        // A degenerate face: no gradient, loss 1.
        let flat = vec![0.0f32; 9];
        assert_eq!(term.evaluate(&flat, &[[0, 1, 2]], &[Vec3::Z], 1.0, &mut grad), 1.0);
    }
}
