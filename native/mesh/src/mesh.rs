//! `Mesh` and `PointCloud`: the two shapes of data that flow through meshflow.
use glam::Vec3;

use crate::error::{MeshError, Result};

/// A triangle mesh as it arrived: positions, u32 triangle indices, optional
/// per-vertex normals. Nothing is welded or repaired implicitly, because the
/// checker must see triangle soups as they are (Blender's soft body collapses on them).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    pub positions: Vec<Vec3>,
    pub triangles: Vec<[u32; 3]>,
    pub normals: Option<Vec<Vec3>>,
}

/// Points with optional normals, e.g. a scan or the input to reconstruction.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    pub positions: Vec<Vec3>,
    pub normals: Option<Vec<Vec3>>,
}

impl Mesh {
    pub fn new(positions: Vec<Vec3>, triangles: Vec<[u32; 3]>) -> Self {
        Mesh { positions, triangles, normals: None }
    }

    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    pub fn face_count(&self) -> usize {
        self.triangles.len()
    }

    /// Checks what every algorithm downstream relies on: indices in range and
    /// finite coordinates. Returns an error naming the first offending element.
    pub fn validate(&self) -> Result<()> {
        let n = self.positions.len();
        if n > u32::MAX as usize {
            return Err(MeshError::Invalid(format!("{n} vertices exceed the u32 index range")));
        }
        if let Some((i, p)) = self.positions.iter().enumerate().find(|(_, p)| !p.is_finite()) {
            return Err(MeshError::Invalid(format!("vertex {i} has a non-finite coordinate {p:?}")));
        }
        if let Some((f, t)) = self
            .triangles
            .iter()
            .enumerate()
            .find(|(_, t)| t.iter().any(|&v| v as usize >= n))
        {
            return Err(MeshError::Invalid(format!(
                "face {f} refers to vertex {:?} but the mesh has {n} vertices",
                t
            )));
        }
        if let Some(normals) = &self.normals {
            if normals.len() != n {
                return Err(MeshError::Invalid(format!(
                    "{} normals for {n} vertices",
                    normals.len()
                )));
            }
        }
        Ok(())
    }

    /// Face corner positions.
    #[inline]
    pub fn corners(&self, face: usize) -> [Vec3; 3] {
        let [a, b, c] = self.triangles[face];
        [self.positions[a as usize], self.positions[b as usize], self.positions[c as usize]]
    }

    /// Unnormalised face normal (twice the area vector).
    #[inline]
    pub fn face_cross(&self, face: usize) -> Vec3 {
        let [a, b, c] = self.corners(face);
        (b - a).cross(c - a)
    }

    /// Axis-aligned bounds, or `None` for an empty mesh.
    pub fn bounds(&self) -> Option<(Vec3, Vec3)> {
        bounds_of(&self.positions)
    }

    /// Copy of the vertices as a point cloud (for re-meshing a mesh input).
    pub fn to_point_cloud(&self) -> PointCloud {
        PointCloud { positions: self.positions.clone(), normals: self.normals.clone() }
    }
}

impl PointCloud {
    pub fn new(positions: Vec<Vec3>) -> Self {
        PointCloud { positions, normals: None }
    }

    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    pub fn validate(&self) -> Result<()> {
        if let Some((i, p)) = self.positions.iter().enumerate().find(|(_, p)| !p.is_finite()) {
            return Err(MeshError::Invalid(format!("point {i} has a non-finite coordinate {p:?}")));
        }
        if let Some(normals) = &self.normals {
            if normals.len() != self.positions.len() {
                return Err(MeshError::Invalid(format!(
                    "{} normals for {} points",
                    normals.len(),
                    self.positions.len()
                )));
            }
        }
        Ok(())
    }

    pub fn bounds(&self) -> Option<(Vec3, Vec3)> {
        bounds_of(&self.positions)
    }
}

fn bounds_of(points: &[Vec3]) -> Option<(Vec3, Vec3)> {
    let first = *points.first()?;
    Some(points.iter().fold((first, first), |(lo, hi), &p| (lo.min(p), hi.max(p))))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validate_names_bad_index_and_nan() {
        let mut m = Mesh::new(vec![Vec3::ZERO, Vec3::X, Vec3::Y], vec![[0, 1, 3]]);
        let e = m.validate().unwrap_err().to_string();
        assert!(e.contains("face 0") && e.contains("3 vertices"), "{e}");
        m.triangles[0] = [0, 1, 2];
        m.positions[1].x = f32::NAN;
        let e = m.validate().unwrap_err().to_string();
        assert!(e.contains("vertex 1"), "{e}");
    }
}
