//! Laplacian smoothing with the uniform ("umbrella") operator: each vertex moves a
//! fraction `lambda` of the way to the mean of its edge neighbours, `iterations` times.
//! Topology is untouched (same vertices, same triangles); it shrinks a closed surface
//! slightly, as plain Laplacian smoothing does. Used to post-process NMF outputs.
use glam::Vec3;
use rayon::prelude::*;

use crate::mesh::Mesh;
use crate::progress::{Cancelled, Progress};
use crate::rings::VertexRings;

/// `iterations` steps of `p += lambda · (mean(neighbours) - p)`. Vertices without
/// neighbours stay put. Normals, which smoothing invalidates, are dropped.
pub fn laplacian(mesh: &Mesh, iterations: u32, lambda: f32) -> Mesh {
    match smooth_with(mesh, iterations, lambda, None, &Progress::new()) {
        Ok(smoothed) => smoothed,
        Err(Cancelled) => unreachable!("a fresh Progress is never cancelled"),
    }
}

/// `iterations` smoothing steps with progress and cancel. Each step moves every vertex
/// `lambda` of the way to its neighbours' mean; with `mu` (Taubin's lambda|mu
/// smoothing, `mu < -lambda`) each step is followed by one with factor `mu`, which
/// undoes the shrinkage of the plain step. The vertex rings are built once.
///
/// Contract: time is linear in `iterations × (vertices + corners)`; `progress` moves
/// from 0 to 1 and is polled after building the rings and after every half step (one
/// parallel pass over the vertices, about 30 ms per million vertices on one core), so
/// `Err(Cancelled)` comes within one pass of `progress.cancel()`.
pub fn smooth_with(mesh: &Mesh, iterations: u32, lambda: f32, mu: Option<f32>, progress: &Progress) -> Result<Mesh, Cancelled> {
    let neighbours = VertexRings::of(mesh);
    progress.checkpoint()?;
    let mut current = mesh.positions.clone();
    let mut next = current.clone();
    let factors: &[f32] = match &mu {
        Some(mu) => &[lambda, *mu],
        None => std::slice::from_ref(&lambda),
    };
    for iteration in 0..iterations {
        for &factor in factors {
            step(&neighbours, &current, &mut next, factor);
            std::mem::swap(&mut current, &mut next);
            progress.checkpoint()?;
        }
        progress.set((iteration + 1) as f32 / iterations as f32);
    }
    progress.set(1.0);
    Ok(Mesh { positions: current, triangles: mesh.triangles.clone(), normals: None })
}

/// One umbrella step from `current` into `next`.
fn step(neighbours: &VertexRings, current: &[Vec3], next: &mut [Vec3], factor: f32) {
    next.par_iter_mut().enumerate().for_each(|(v, out)| {
        let ring = neighbours.of_vertex(v);
        let p = current[v];
        *out = if ring.is_empty() {
            p
        } else {
            let mean = ring.iter().map(|&u| current[u as usize]).sum::<Vec3>() / ring.len() as f32;
            p + factor * (mean - p)
        };
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::icosphere::icosphere;
    use crate::sample::SplitMix64;

    /// Standard deviation of the radius over the mean radius: the noise on a sphere.
    fn roughness(mesh: &Mesh) -> f32 {
        let r: Vec<f32> = mesh.positions.iter().map(|p| p.length()).collect();
        let mean = r.iter().sum::<f32>() / r.len() as f32;
        (r.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / r.len() as f32).sqrt() / mean
    }

    #[test]
    fn smooths_a_noisy_sphere_and_keeps_topology() {
        let sphere = icosphere(3).unwrap();
        let mut noisy = sphere.clone();
        let mut rng = SplitMix64::new(11);
        for p in &mut noisy.positions {
            *p *= 1.0 + 0.05 * (rng.next_f32() - 0.5);
        }
        let smooth = laplacian(&noisy, 10, 0.5);
        assert_eq!(smooth.vertex_count(), noisy.vertex_count());
        assert_eq!(smooth.triangles, noisy.triangles);
        let (before, after) = (roughness(&noisy), roughness(&smooth));
        assert!(after < 0.35 * before, "roughness {before} -> {after}");
        // It shrinks the sphere a little, not a lot.
        let radius = smooth.positions.iter().map(|p| p.length()).sum::<f32>() / smooth.vertex_count() as f32;
        assert!(radius > 0.9 && radius < 1.0, "mean radius {radius}");
    }

    #[test]
    fn zero_iterations_or_lambda_change_nothing_and_isolated_vertices_stay() {
        let mut mesh = icosphere(1).unwrap();
        mesh.positions.push(Vec3::splat(5.0));
        mesh.triangles.push([0, 1, 999]);
        assert_eq!(laplacian(&mesh, 0, 0.5).positions, mesh.positions);
        assert_eq!(laplacian(&mesh, 3, 0.0).positions, mesh.positions);
        let smooth = laplacian(&mesh, 3, 0.5);
        assert_eq!(*smooth.positions.last().unwrap(), Vec3::splat(5.0));
        assert_eq!(smooth.triangles, mesh.triangles);
    }

    #[test]
    fn taubin_keeps_the_volume_laplacian_loses_and_cancel_stops_it() {
        let sphere = icosphere(3).unwrap();
        let mean_radius = |m: &Mesh| m.positions.iter().map(|p| p.length()).sum::<f32>() / m.vertex_count() as f32;
        let plain = smooth_with(&sphere, 10, 0.5, None, &Progress::new()).unwrap();
        assert_eq!(plain, laplacian(&sphere, 10, 0.5));
        let progress = Progress::new();
        let taubin = smooth_with(&sphere, 10, 0.5, Some(-0.53), &progress).unwrap();
        assert_eq!(progress.fraction(), 1.0);
        assert!(mean_radius(&taubin) > 0.99 && mean_radius(&plain) < 0.99, "{} {}", mean_radius(&taubin), mean_radius(&plain));
        let cancelled = Progress::new();
        cancelled.cancel();
        assert_eq!(smooth_with(&sphere, 10, 0.5, Some(-0.53), &cancelled), Err(Cancelled));
    }

    #[test]
    fn one_step_moves_to_the_neighbour_mean() {
        // A square fan: the centre goes to the mean of the four corners.
        let positions = vec![Vec3::new(0.2, 0.1, 1.0), Vec3::X, Vec3::Y, -Vec3::X, -Vec3::Y];
        let mesh = Mesh::new(positions, vec![[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]]);
        let once = laplacian(&mesh, 1, 1.0);
        assert!(once.positions[0].length() < 1e-7);
    }
}
