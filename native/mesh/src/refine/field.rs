//! The velocity field of one refinement step, defined at the mesh vertices.
//!
//! It has three parts, each for a reason:
//! - **attraction to the cloud, both ways.** Each vertex is pulled onto the local plane of
//!   its nearest cloud point ([`TargetCloud::target`], mesh → cloud) and, where cloud points have that vertex as their nearest, to the
//!   mean of those points (cloud → mesh). The first alone lets a surface stay bridged over a
//!   hollow it never sees; the second alone leaves vertices that own no points adrift. The
//!   mean over many points also averages scan noise away.
//! - **smoothing of the field** over the one-ring (a few Jacobi passes): a smooth field has
//!   a small Lipschitz constant, so a longer step stays invertible; coarse stages smooth
//!   more than fine ones.
//! - **tangential relaxation**: each vertex moves toward its ring's centroid within its
//!   tangent plane, which keeps triangles even without moving the surface.
use glam::Vec3;
use rayon::prelude::*;

use crate::mesh::Mesh;
use crate::kdtree::KdTree;
use crate::rings::VertexRings;

use super::target::TargetCloud;

/// Weights of one field evaluation.
#[derive(Debug, Clone, Copy)]
pub struct FieldParams {
    /// Jacobi passes of one-ring averaging applied to the attraction.
    pub smoothing_passes: u32,
    /// Fraction of the way to the tangential ring centroid per step.
    pub relaxation: f32,
}

/// The field at the current iterate and what it says about the fit.
pub struct Field {
    pub displacement: Vec<Vec3>,
    /// Mean squared mesh → cloud distance plus mean squared cloud → vertex distance: a
    /// vertex-based Chamfer-L2 of the current iterate (before the step).
    pub energy: f64,
}

/// Area-weighted vertex normals (unit, zero for a vertex no face uses).
pub fn vertex_normals(mesh: &Mesh) -> Vec<Vec3> {
    let mut normals = vec![Vec3::ZERO; mesh.vertex_count()];
    for (f, t) in mesh.triangles.iter().enumerate() {
        let n = mesh.face_cross(f);
        for &v in t {
            normals[v as usize] += n;
        }
    }
    normals.iter_mut().for_each(|n| *n = n.normalize_or_zero());
    normals
}

/// The field at `mesh` (whose rings are `rings`) toward `cloud`. Contract: `mesh` has at
/// least one vertex and valid indices; the result has one displacement per vertex.
pub fn evaluate(mesh: &Mesh, rings: &VertexRings, cloud: &TargetCloud, params: FieldParams) -> Field {
    let x = &mesh.positions;
    let n = x.len();
    // Mesh → cloud.
    let forward: Vec<(Vec3, f32)> = x.par_iter().map(|&p| {
        let (q, d2) = cloud.target(p);
        (q - p, d2)
    }).collect();
    // Cloud → mesh: each point votes for its nearest vertex.
    let vertex_tree = KdTree::new(x).expect("the refinement's positions are finite and fit u32 indices");
    let votes: Vec<(u32, f32)> = cloud
        .points()
        .par_iter()
        .map(|&q| {
            let (i, d2) = vertex_tree.nearest(q).expect("the mesh has vertices");
            (i as u32, d2)
        })
        .collect();
    let mut pull = vec![Vec3::ZERO; n];
    let mut count = vec![0u32; n];
    for (&q, &(i, _)) in cloud.points().iter().zip(&votes) {
        pull[i as usize] += q - x[i as usize];
        count[i as usize] += 1;
    }
    let energy = forward.iter().map(|&(_, d2)| d2 as f64).sum::<f64>() / n as f64
        + votes.iter().map(|&(_, d2)| d2 as f64).sum::<f64>() / votes.len().max(1) as f64;

    let mut attraction: Vec<Vec3> = (0..n)
        .map(|v| {
            let to_nearest = forward[v].0;
            if count[v] > 0 { 0.5 * (to_nearest + pull[v] / count[v] as f32) } else { to_nearest }
        })
        .collect();
    let mut next = attraction.clone();
    for _ in 0..params.smoothing_passes {
        next.par_iter_mut().enumerate().for_each(|(v, out)| {
            let ring = rings.of_vertex(v);
            if !ring.is_empty() {
                let mean = ring.iter().map(|&u| attraction[u as usize]).sum::<Vec3>() / ring.len() as f32;
                *out = 0.5 * (attraction[v] + mean);
            }
        });
        std::mem::swap(&mut attraction, &mut next);
    }

    let normals = vertex_normals(mesh);
    let displacement: Vec<Vec3> = (0..n)
        .into_par_iter()
        .map(|v| {
            let ring = rings.of_vertex(v);
            let mut d = attraction[v];
            if !ring.is_empty() && params.relaxation > 0.0 {
                let centroid = ring.iter().map(|&u| x[u as usize]).sum::<Vec3>() / ring.len() as f32;
                let t = centroid - x[v];
                d += params.relaxation * (t - t.dot(normals[v]) * normals[v]);
            }
            d
        })
        .collect();
    Field { displacement, energy }
}

/// Largest |d_i − d_j| / |x_i − x_j| over the mesh edges (0 for a mesh without edges).
pub fn lipschitz(x: &[Vec3], d: &[Vec3], rings: &VertexRings) -> f32 {
    (0..x.len())
        .into_par_iter()
        .map(|v| {
            rings
                .of_vertex(v)
                .iter()
                .filter(|&&u| u as usize > v)
                .map(|&u| {
                    let length = (x[u as usize] - x[v]).length();
                    if length > 0.0 { (d[u as usize] - d[v]).length() / length } else { f32::INFINITY }
                })
                .fold(0.0f32, f32::max)
        })
        .reduce(|| 0.0, f32::max)
}
