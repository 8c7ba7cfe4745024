//! Uniform surface sampling: the point clouds NMF trains and evaluates on (the paper
//! samples meshes uniformly by area, with face normals) and the metric samples.
use crate::mesh::{Mesh, PointCloud};
use crate::progress::{Cancelled, Progress};
pub use crate::rng::SplitMix64;

/// Walker's alias table (Vose's construction): draws an item with probability
/// proportional to its weight in O(1), with one random memory access, where a binary
/// search over cumulative weights takes ~20 cache misses on a million faces.
struct AliasTable {
    /// Per column: the probability of keeping the column's own item, and the other item.
    columns: Vec<(f64, u32)>,
}

impl AliasTable {
    /// `weights` must be positive and finite, and not empty.
    fn new(weights: &[f64]) -> AliasTable {
        let n = weights.len();
        let total: f64 = weights.iter().sum();
        let mut scaled: Vec<f64> = weights.iter().map(|w| w * n as f64 / total).collect();
        let mut columns = vec![(1.0, 0u32); n];
        let (mut small, mut large): (Vec<u32>, Vec<u32>) = (0..n as u32).partition(|&i| scaled[i as usize] < 1.0);
        while let (Some(&s), Some(&l)) = (small.last(), large.last()) {
            small.pop();
            columns[s as usize] = (scaled[s as usize], l);
            scaled[l as usize] += scaled[s as usize] - 1.0;
            if scaled[l as usize] < 1.0 {
                large.pop();
                small.push(l);
            }
        }
        // Whatever is left is 1 up to rounding: it keeps its own item.
        for i in small.into_iter().chain(large) {
            columns[i as usize] = (1.0, i);
        }
        AliasTable { columns }
    }

    fn draw(&self, rng: &mut SplitMix64) -> usize {
        let u = rng.next_f64() * self.columns.len() as f64;
        let column = (u as usize).min(self.columns.len() - 1);
        let (keep, alias) = self.columns[column];
        // The fractional part of u is a second uniform number, independent of the column.
        if u - (column as f64) < keep { column } else { alias as usize }
    }
}

/// `n` points on the surface, each face chosen with probability proportional to its
/// area and a uniform point inside it, with the face's unit normal. Deterministic for
/// a seed. Faces with zero or non-finite area, or indices out of range, are never
/// chosen; a mesh with no positive area gives an empty cloud.
pub fn sample_surface(mesh: &Mesh, n: usize, seed: u64) -> PointCloud {
    match sample_surface_with(mesh, n, seed, &Progress::new()) {
        Ok(cloud) => cloud,
        Err(Cancelled) => unreachable!("a fresh Progress is never cancelled"),
    }
}

/// Faces or samples between two looks at the cancel flag (about a millisecond of work).
const CHECK_EVERY: usize = 1 << 16;

/// [`sample_surface`] with progress and cancel: the same points for the same seed, and
/// `Err(Cancelled)` within 65,536 faces or samples of `progress.cancel()`. Linear time in
/// faces + `n`.
pub fn sample_surface_with(mesh: &Mesh, n: usize, seed: u64, progress: &Progress) -> Result<PointCloud, Cancelled> {
    // The face pass is a tenth of the fraction, the draws the rest.
    let total = mesh.face_count() + n;
    let poll = |done: usize| {
        if done % CHECK_EVERY == 0 {
            progress.set(done as f32 / total.max(1) as f32);
            progress.checkpoint()
        } else {
            Ok(())
        }
    };
    let vertex_count = mesh.vertex_count();
    let valid = |t: &[u32; 3]| t.iter().all(|&v| (v as usize) < vertex_count);
    let mut faces: Vec<u32> = Vec::with_capacity(mesh.face_count());
    let mut areas: Vec<f64> = Vec::with_capacity(mesh.face_count());
    for (f, t) in mesh.triangles.iter().enumerate() {
        poll(f)?;
        if valid(t) {
            let area = 0.5 * mesh.face_cross(f).length() as f64;
            if area.is_finite() && area > 0.0 {
                faces.push(f as u32);
                areas.push(area);
            }
        }
    }
    let area: f64 = areas.iter().sum();
    if faces.is_empty() || !area.is_finite() || n == 0 {
        progress.set(1.0);
        return Ok(PointCloud { positions: Vec::new(), normals: Some(Vec::new()) });
    }
    let table = AliasTable::new(&areas);
    progress.checkpoint()?;
    let mut rng = SplitMix64::new(seed);
    let mut positions = Vec::with_capacity(n);
    let mut normals = Vec::with_capacity(n);
    for i in 0..n {
        poll(mesh.face_count() + i)?;
        let face = faces[table.draw(&mut rng)] as usize;
        let [a, b, c] = mesh.corners(face);
        // Uniform barycentric coordinates (Osada et al. 2002).
        let r1 = rng.next_f32().sqrt();
        let r2 = rng.next_f32();
        positions.push(a * (1.0 - r1) + b * (r1 * (1.0 - r2)) + c * (r1 * r2));
        normals.push(mesh.face_cross(face).normalize_or_zero());
    }
    progress.set(1.0);
    Ok(PointCloud { positions, normals: Some(normals) })
}

/// Total surface area (faces with indices out of range are skipped).
pub fn surface_area(mesh: &Mesh) -> f64 {
    let n = mesh.vertex_count();
    (0..mesh.face_count())
        .filter(|&f| mesh.triangles[f].iter().all(|&v| (v as usize) < n))
        .map(|f| 0.5 * mesh.face_cross(f).length() as f64)
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

/// Whether `p` lies in the plane and within the triangle `abc` (up to `eps`).
fn inside_triangle(p: Vec3, [a, b, c]: [Vec3; 3], eps: f32) -> bool {
    let n = (b - a).cross(c - a);
    let area2 = n.length();
    let w = |u: Vec3, v: Vec3| (v - u).cross(p - u).dot(n) / (area2 * area2);
    (p - a).dot(n / area2).abs() < eps && w(a, b) > -eps && w(b, c) > -eps && w(c, a) > -eps
}

    /// Two separate triangles, the first with 9 times the area of the second.
    fn big_and_small() -> Mesh {
        let positions = vec![
            Vec3::ZERO, Vec3::new(3.0, 0.0, 0.0), Vec3::new(0.0, 3.0, 0.0),
            Vec3::new(10.0, 0.0, 0.0), Vec3::new(11.0, 0.0, 0.0), Vec3::new(10.0, 1.0, 0.0),
        ];
        Mesh::new(positions, vec![[0, 1, 2], [3, 4, 5]])
    }

    #[test]
    fn samples_follow_area_and_lie_on_their_faces() {
        let mesh = big_and_small();
        let n = 100_000;
        let cloud = sample_surface(&mesh, n, 42);
        assert_eq!(cloud.len(), n);
        let on_big = cloud.positions.iter().filter(|p| p.x < 5.0).count();
        // Expected 90 %; the binomial standard deviation is about 0.1 %.
        let fraction = on_big as f64 / n as f64;
        assert!((fraction - 0.9).abs() < 0.005, "{fraction}");
        for p in &cloud.positions {
            let face = if p.x < 5.0 { 0 } else { 1 };
            assert!(inside_triangle(*p, mesh.corners(face), 1e-5), "{p}");
        }
        assert!(cloud.normals.unwrap().iter().all(|&nrm| nrm == Vec3::Z));
    }

    #[test]
    fn samples_are_uniform_inside_a_triangle() {
        // The corner region x + y < 1 of the right triangle with legs 3 holds 1/9 of its area.
        let mesh = Mesh::new(vec![Vec3::ZERO, Vec3::new(3.0, 0.0, 0.0), Vec3::new(0.0, 3.0, 0.0)], vec![[0, 1, 2]]);
        let cloud = sample_surface(&mesh, 90_000, 1);
        let near_corner = cloud.positions.iter().filter(|p| p.x + p.y < 1.0).count() as f64 / 90_000.0;
        assert!((near_corner - 1.0 / 9.0).abs() < 0.005, "{near_corner}");
    }

    #[test]
    fn alias_table_draws_in_proportion_to_weight() {
        let weights = [1.0, 2.0, 3.0, 4.0, 0.5, 9.5];
        let table = AliasTable::new(&weights);
        let mut rng = SplitMix64::new(9);
        let mut counts = [0usize; 6];
        let draws = 200_000;
        for _ in 0..draws {
            counts[table.draw(&mut rng)] += 1;
        }
        for (w, c) in weights.iter().zip(counts) {
            let expected = w / 20.0;
            let got = c as f64 / draws as f64;
            assert!((got - expected).abs() < 0.004, "weight {w}: {got} vs {expected}");
        }
    }

    #[test]
    fn deterministic_by_seed() {
        let mesh = crate::icosphere::icosphere(2).unwrap();
        let a = sample_surface(&mesh, 1000, 7);
        assert_eq!(a, sample_surface(&mesh, 1000, 7));
        assert_ne!(a.positions, sample_surface(&mesh, 1000, 8).positions);
        // Points of a unit icosphere lie inside the sphere, close to it.
        assert!(a.positions.iter().all(|p| p.length() <= 1.0 + 1e-6 && p.length() > 0.95));
    }

    #[test]
    fn the_progress_entry_point_draws_the_same_points_and_stops_on_cancel() {
        let mesh = crate::icosphere::icosphere(2).unwrap();
        let progress = Progress::new();
        assert_eq!(sample_surface_with(&mesh, 200_000, 7, &progress).unwrap(), sample_surface(&mesh, 200_000, 7));
        assert_eq!(progress.fraction(), 1.0);
        let cancelled = Progress::new();
        cancelled.cancel();
        assert_eq!(sample_surface_with(&mesh, 200_000, 7, &cancelled), Err(Cancelled));
    }

    #[test]
    fn degenerate_and_invalid_faces_are_never_chosen() {
        let mut mesh = big_and_small();
        mesh.positions.push(Vec3::new(5.0, 5.0, 5.0));
        mesh.triangles.insert(0, [6, 6, 6]);
        mesh.triangles.push([0, 1, 99]);
        mesh.triangles.push([6, 6, 6]);
        let cloud = sample_surface(&mesh, 10_000, 3);
        assert!(cloud.positions.iter().all(|p| p.z == 0.0));
        let empty = Mesh::new(vec![Vec3::ZERO], vec![[0, 0, 0]]);
        assert!(sample_surface(&empty, 10, 0).is_empty());
        assert!(sample_surface(&Mesh::default(), 10, 0).is_empty());
        assert!((surface_area(&big_and_small()) - 5.0).abs() < 1e-9);
    }
}
