//! Midpoint subdivision: each triangle split into four at its edge midpoints, new vertices
//! appended in the order [`crate::icosphere::icosphere`] creates them. So subdividing a
//! flowed level-`L` icosphere gives the level-`L+1` icosphere's vertex order and faces:
//! a sphere-topology result keeps one vertex order, its sphere UVs and morph targets at
//! every level. The new triangles lie in their parent's plane, so a certified mesh stays
//! closed, manifold and free of self-intersections.
use std::collections::HashMap;

use glam::Vec3;

use crate::mesh::Mesh;

/// The 1-to-4 split of every face of `mesh` (positions of midpoints not projected).
pub fn midpoint(mesh: &Mesh) -> Mesh {
    let mut positions = mesh.positions.clone();
    let mut midpoints: HashMap<(u32, u32), u32> = HashMap::with_capacity(mesh.face_count() * 3 / 2);
    let mut mid = |a: u32, b: u32, positions: &mut Vec<Vec3>| -> u32 {
        *midpoints.entry((a.min(b), a.max(b))).or_insert_with(|| {
            positions.push((positions[a as usize] + positions[b as usize]) * 0.5);
            (positions.len() - 1) as u32
        })
    };
    let mut triangles = Vec::with_capacity(mesh.face_count() * 4);
    for &[a, b, c] in &mesh.triangles {
        let ab = mid(a, b, &mut positions);
        let bc = mid(b, c, &mut positions);
        let ca = mid(c, a, &mut positions);
        triangles.extend_from_slice(&[[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
    }
    Mesh::new(positions, triangles)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::icosphere::icosphere;

    #[test]
    fn subdividing_an_icosphere_gives_the_next_level_in_its_order() {
        let mut coarse = midpoint(&icosphere(2).unwrap());
        coarse.positions.iter_mut().for_each(|p| *p = p.normalize());
        let fine = icosphere(3).unwrap();
        assert_eq!(coarse.triangles, fine.triangles);
        assert_eq!(coarse.vertex_count(), fine.vertex_count());
        let worst = coarse.positions.iter().zip(&fine.positions).map(|(a, b)| (*a - *b).length()).fold(0.0f32, f32::max);
        assert!(worst < 1e-6, "vertex order differs: worst gap {worst}");
    }
}
