//! Closed axis-aligned boxes and the boxes of a mesh's faces.
use glam::Vec3;
use rayon::prelude::*;

use super::CHUNK;
use crate::mesh::Mesh;

/// Closed axis-aligned box. Overlap tests are exact comparisons of f32 bounds, so
/// touching boxes overlap and no candidate pair is lost to rounding.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: Vec3,
    pub max: Vec3,
}

impl Aabb {
    pub const EMPTY: Aabb = Aabb { min: Vec3::splat(f32::INFINITY), max: Vec3::splat(f32::NEG_INFINITY) };

    pub fn of_points(points: &[Vec3]) -> Aabb {
        points.iter().fold(Aabb::EMPTY, |b, &p| Aabb { min: b.min.min(p), max: b.max.max(p) })
    }

    /// [`Aabb::of_points`] for many points, in parallel.
    pub fn of_points_parallel(points: &[Vec3]) -> Aabb {
        bounds_of(points.len(), |i| points[i])
    }

    #[inline]
    pub fn union(self, other: Aabb) -> Aabb {
        Aabb { min: self.min.min(other.min), max: self.max.max(other.max) }
    }

    #[inline]
    pub fn overlaps(&self, other: &Aabb) -> bool {
        self.min.cmple(other.max).all() && other.min.cmple(self.max).all()
    }

    #[inline]
    pub fn centre(&self) -> Vec3 {
        (self.min + self.max) * 0.5
    }
}

/// Closed bounds of face `f`.
#[inline]
pub fn face_box(mesh: &Mesh, f: usize) -> Aabb {
    let [a, b, c] = mesh.triangles[f].map(|v| mesh.positions[v as usize]);
    Aabb { min: a.min(b).min(c), max: a.max(b).max(c) }
}

/// Closed bounds of every triangle, in face order.
pub fn face_boxes(mesh: &Mesh) -> Vec<Aabb> {
    (0..mesh.triangles.len()).into_par_iter().with_min_len(CHUNK).map(|f| face_box(mesh, f)).collect()
}

/// Bounds of `point(i)` over `0..count`, in parallel.
pub(super) fn bounds_of(count: usize, point: impl Fn(usize) -> Vec3 + Sync) -> Aabb {
    (0..count)
        .into_par_iter()
        .with_min_len(CHUNK)
        .map(|i| {
            let c = point(i);
            Aabb { min: c, max: c }
        })
        .reduce(|| Aabb::EMPTY, Aabb::union)
}
