//! Icosphere generation: the NMF template (level 3 for training, level 4 at test
//! time, as the paper's PyMesh spheres: 642 and 2562 vertices).
use std::collections::HashMap;

use glam::Vec3;

use crate::error::{MeshError, Result};
use crate::mesh::Mesh;

pub const MAX_LEVEL: u32 = 6;

/// Unit icosphere with `10·4^level + 2` vertices, faces wound outward.
/// Each subdivision splits a triangle into four and projects midpoints onto the sphere.
pub fn icosphere(level: u32) -> Result<Mesh> {
    if level > MAX_LEVEL {
        return Err(MeshError::Invalid(format!("icosphere level {level} is above the maximum {MAX_LEVEL}")));
    }
    let t = (1.0 + 5f32.sqrt()) / 2.0;
    let mut positions: Vec<Vec3> = [
        [-1.0, t, 0.0], [1.0, t, 0.0], [-1.0, -t, 0.0], [1.0, -t, 0.0],
        [0.0, -1.0, t], [0.0, 1.0, t], [0.0, -1.0, -t], [0.0, 1.0, -t],
        [t, 0.0, -1.0], [t, 0.0, 1.0], [-t, 0.0, -1.0], [-t, 0.0, 1.0],
    ]
    .iter()
    .map(|p| Vec3::from_array(*p).normalize())
    .collect();
    let mut triangles: Vec<[u32; 3]> = vec![
        [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
        [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
        [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
        [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1],
    ];
    for _ in 0..level {
        let mut midpoint: HashMap<(u32, u32), u32> = HashMap::with_capacity(triangles.len() * 3 / 2);
        let mut mid = |a: u32, b: u32, positions: &mut Vec<Vec3>| -> u32 {
            let key = (a.min(b), a.max(b));
            *midpoint.entry(key).or_insert_with(|| {
                let p = ((positions[a as usize] + positions[b as usize]) * 0.5).normalize();
                positions.push(p);
                (positions.len() - 1) as u32
            })
        };
        let mut next = Vec::with_capacity(triangles.len() * 4);
        for &[a, b, c] in &triangles {
            let ab = mid(a, b, &mut positions);
            let bc = mid(b, c, &mut positions);
            let ca = mid(c, a, &mut positions);
            next.extend_from_slice(&[[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        triangles = next;
    }
    Ok(Mesh::new(positions, triangles))
}

/// Sphere UVs (equirectangular) for each vertex of a unit-sphere template, so that
/// every NMF output, which keeps the template's vertex order, shares one parameterisation.
pub fn sphere_uv(p: Vec3) -> [f32; 2] {
    let u = 0.5 + p.z.atan2(p.x) / (2.0 * std::f32::consts::PI);
    let v = 0.5 + p.y.clamp(-1.0, 1.0).asin() / std::f32::consts::PI;
    [u, v]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_match_pymesh_templates() {
        assert_eq!(icosphere(3).unwrap().vertex_count(), 642);
        assert_eq!(icosphere(3).unwrap().face_count(), 1280);
        assert_eq!(icosphere(4).unwrap().vertex_count(), 2562);
        assert_eq!(icosphere(4).unwrap().face_count(), 5120);
        for level in 0..=MAX_LEVEL {
            let m = icosphere(level).unwrap();
            assert_eq!(m.vertex_count(), 10 * 4usize.pow(level) + 2);
        }
        assert!(icosphere(7).is_err());
    }

    #[test]
    fn faces_point_outward_and_vertices_are_unit() {
        let m = icosphere(2).unwrap();
        for f in 0..m.face_count() {
            let [a, b, c] = m.corners(f);
            let centroid = (a + b + c) / 3.0;
            assert!(m.face_cross(f).dot(centroid) > 0.0, "face {f} points inward");
        }
        assert!(m.positions.iter().all(|p| (p.length() - 1.0).abs() < 1e-6));
    }
}
