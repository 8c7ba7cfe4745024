//! The fit loss's pieces with their gradients, without autograd: surface sampling of the
//! flowed template (the same draws, in the same order, as [`crate::train::surface_sampling`])
//! and Chamfer-L2 through KD-trees ([`meshflow_mesh::kdtree`]) instead of all pairs.
use meshflow_mesh::kdtree::KdTree;
use meshflow_mesh::Vec3;
use rayon::prelude::*;

use meshflow_mesh::rng::SplitMix64;

/// Points drawn on a triangle mesh, remembered as (corners, barycentric weights) so that the
/// gradient can be scattered back onto the vertices. Buffers are reused between draws.
#[derive(Default)]
pub struct SurfaceSamples {
    cumulative: Vec<f64>,
    pub corners: Vec<[u32; 3]>,
    pub weights: Vec<[f32; 3]>,
    pub points: Vec<Vec3>,
}

impl SurfaceSamples {
    /// Draws `count` area-weighted points on the mesh (`vertices` flat V×3, `faces` valid
    /// indices into it), consuming `rng` exactly as `train::surface_sampling::sample_surface`
    /// does for one mesh, so both give the same points. Returns false (and draws nothing)
    /// when the total area is not a positive finite number.
    pub fn draw(&mut self, vertices: &[f32], faces: &[[u32; 3]], count: usize, rng: &mut SplitMix64) -> bool {
        let p = |i: u32| {
            let i = i as usize * 3;
            [vertices[i] as f64, vertices[i + 1] as f64, vertices[i + 2] as f64]
        };
        self.cumulative.clear();
        let mut total = 0.0f64;
        for f in faces {
            let (a, b, c) = (p(f[0]), p(f[1]), p(f[2]));
            let e1 = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let e2 = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
            let n = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]];
            total += (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            self.cumulative.push(total);
        }
        self.corners.clear();
        self.weights.clear();
        self.points.clear();
        if !(total.is_finite() && total > 0.0) {
            return false;
        }
        let vertex = |i: u32| Vec3::from_slice(&vertices[3 * i as usize..3 * i as usize + 3]);
        for _ in 0..count {
            let target = rng.next_f64() * total;
            let face = self.cumulative.partition_point(|&c| c <= target).min(faces.len() - 1);
            let r = rng.next_f32().sqrt();
            let t = rng.next_f32();
            let w = [1.0 - r, r * (1.0 - t), r * t];
            let f = faces[face];
            self.corners.push(f);
            self.weights.push(w);
            self.points.push(vertex(f[0]) * w[0] + vertex(f[1]) * w[1] + vertex(f[2]) * w[2]);
        }
        true
    }

    /// Adds `∂L/∂vertices` (flat V×3) given `∂L/∂points` (one per drawn point).
    pub fn scatter(&self, point_grad: &[Vec3], vertex_grad: &mut [f32]) {
        for ((f, w), g) in self.corners.iter().zip(&self.weights).zip(point_grad) {
            for k in 0..3 {
                let i = 3 * f[k] as usize;
                vertex_grad[i] += w[k] * g.x;
                vertex_grad[i + 1] += w[k] * g.y;
                vertex_grad[i + 2] += w[k] * g.z;
            }
        }
    }
}

/// Chamfer-L2 as training defines it (`train::chamfer::chamfer_loss`: mean squared distance
/// from each predicted point to its nearest target plus from each target to its nearest
/// predicted point) and its gradient with respect to the predicted points.
#[derive(Default)]
pub struct ChamferGrad {
    nearest_target: Vec<(u32, f32)>,
    nearest_predicted: Vec<(u32, f32)>,
    /// ∂loss/∂predicted, one per predicted point, for the last [`ChamferGrad::evaluate`].
    pub grad: Vec<Vec3>,
}

impl ChamferGrad {
    /// For each predicted point of the last [`ChamferGrad::evaluate`], its nearest target
    /// point's index and squared distance.
    pub fn nearest_target(&self) -> &[(u32, f32)] {
        &self.nearest_target
    }

    /// The loss of `predicted` against the target (given as its tree and its points);
    /// `None` when a predicted point is not finite. The gradient is left in `self.grad`.
    /// Ties between equally near points go to either one (as with all pairs, the loss is the same).
    pub fn evaluate(&mut self, predicted: &[Vec3], target_tree: &KdTree, target: &[Vec3]) -> Option<f64> {
        let predicted_tree = KdTree::new(predicted).ok()?;
        nearest_into(target_tree, predicted, &mut self.nearest_target);
        nearest_into(&predicted_tree, target, &mut self.nearest_predicted);
        let (np, nt) = (predicted.len() as f32, target.len() as f32);
        self.grad.clear();
        let mut forward = 0.0f64;
        for (p, &(j, d)) in predicted.iter().zip(&self.nearest_target) {
            forward += d as f64;
            self.grad.push((*p - target[j as usize]) * (2.0 / np));
        }
        let mut backward = 0.0f64;
        for (t, &(i, d)) in target.iter().zip(&self.nearest_predicted) {
            backward += d as f64;
            self.grad[i as usize] += (predicted[i as usize] - *t) * (2.0 / nt);
        }
        Some(forward / predicted.len() as f64 + backward / target.len() as f64)
    }
}

/// The nearest point of `tree` to each query, in parallel, one reused buffer per worker.
fn nearest_into(tree: &KdTree, queries: &[Vec3], out: &mut Vec<(u32, f32)>) {
    out.clear();
    out.resize(queries.len(), (0, 0.0));
    out.par_iter_mut().zip(queries.par_iter()).with_min_len(256).for_each_init(
        || Vec::with_capacity(1),
        |found, (o, &q)| {
            tree.k_nearest_into(q, 1, found);
            *o = found[0];
        },
    );
}
