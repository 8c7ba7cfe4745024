//! Marching tetrahedra on the Freudenthal (Kuhn) split of every grid cube into six
//! tetrahedra, all sharing the cube's main diagonal from its lowest to its highest
//! corner. The split is the same in every cube, so each cube face is cut by the same
//! diagonal from both sides and the tetrahedra form one conforming tetrahedralisation
//! of the grid.
//!
//! Why the result is a closed 2-manifold without self-intersections:
//! * a node is inside when its value is `> 0` and outside otherwise, so no node is ever
//!   on the surface; a surface vertex is made for every tetrahedralisation edge whose
//!   ends differ in sign, once, shared by every tetrahedron around that edge;
//! * inside one tetrahedron the surface is one triangle (one or three corners inside)
//!   or one quad split in two (two inside), lying in the tetrahedron and meeting its
//!   faces exactly in the segments shared with the neighbouring tetrahedra, so every
//!   surface edge has exactly two triangles and pieces of different tetrahedra meet
//!   only in shared vertices and edges;
//! * the vertex's position along its edge is clamped to `[CLAMP, 1 − CLAMP]` of the
//!   edge, so no surface vertex sits on a grid node and no triangle is degenerate.
//! Each triangle is wound so that its normal points from the inside corners to the
//! outside ones: the surface is oriented outward.
use std::collections::HashMap;

use super::grid::Grid;
use crate::mesh::Mesh;
use crate::Vec3;

/// Closest a surface vertex comes to a grid node, as a fraction of its edge.
const CLAMP: f32 = 1.0 / 64.0;

/// The six tetrahedra of a cube as corner bit masks (bit 0 = +x, 1 = +y, 2 = +z): each is
/// a monotone path 000 -> 111, one axis at a time.
const TETRAHEDRA: [[u8; 4]; 6] = [
    [0b000, 0b001, 0b011, 0b111],
    [0b000, 0b001, 0b101, 0b111],
    [0b000, 0b010, 0b011, 0b111],
    [0b000, 0b010, 0b110, 0b111],
    [0b000, 0b100, 0b101, 0b111],
    [0b000, 0b100, 0b110, 0b111],
];

/// The zero surface of `values` (one per grid node, `> 0` inside) as an outward-wound
/// closed manifold mesh; empty when no node is inside.
pub fn extract(grid: &Grid, values: &[f32]) -> Mesh {
    let [nx, ny, nz] = grid.dims;
    let mut positions: Vec<Vec3> = Vec::new();
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    // Surface vertex of the edge from the lower node `a` in direction `mask`: key a·8 + mask.
    let mut vertex_of: HashMap<u64, u32> = HashMap::new();
    let corner_offset = |mask: u8| -> usize {
        (mask & 1) as usize + nx * (((mask >> 1) & 1) as usize + ny * ((mask >> 2) & 1) as usize)
    };
    for k in 0..nz - 1 {
        for j in 0..ny - 1 {
            for i in 0..nx - 1 {
                let base = grid.index(i, j, k);
                let mut inside = [false; 8];
                for (m, flag) in inside.iter_mut().enumerate() {
                    *flag = values[base + corner_offset(m as u8)] > 0.0;
                }
                if inside.iter().all(|&b| b) || inside.iter().all(|&b| !b) {
                    continue;
                }
                for tet in &TETRAHEDRA {
                    let ins: Vec<u8> = tet.iter().copied().filter(|&m| inside[m as usize]).collect();
                    let outs: Vec<u8> = tet.iter().copied().filter(|&m| !inside[m as usize]).collect();
                    if ins.is_empty() || outs.is_empty() {
                        continue;
                    }
                    let mut vertex = |a: u8, b: u8| -> u32 {
                        // Tetrahedron edges join corners whose masks are ordered by inclusion,
                        // so the lower corner is the one with fewer bits.
                        let (lo, hi) = if a.count_ones() < b.count_ones() { (a, b) } else { (b, a) };
                        let key = ((base + corner_offset(lo)) as u64) * 8 + (hi ^ lo) as u64;
                        *vertex_of.entry(key).or_insert_with(|| {
                            let pa = corner_position(grid, i, j, k, a);
                            let pb = corner_position(grid, i, j, k, b);
                            let fa = values[base + corner_offset(a)];
                            let fb = values[base + corner_offset(b)];
                            let t = (fa / (fa - fb)).clamp(CLAMP, 1.0 - CLAMP);
                            positions.push(pa + (pb - pa) * t);
                            (positions.len() - 1) as u32
                        })
                    };
                    let in_centre = centroid(grid, i, j, k, &ins);
                    let out_centre = centroid(grid, i, j, k, &outs);
                    let outward = out_centre - in_centre;
                    let mut polygon: Vec<u32> = Vec::with_capacity(4);
                    match (ins.len(), outs.len()) {
                        (1, 3) => polygon.extend(outs.iter().map(|&o| vertex(ins[0], o))),
                        (3, 1) => polygon.extend(ins.iter().map(|&n| vertex(n, outs[0]))),
                        _ => {
                            // Two in (a, b), two out (c, d): the cycle ac, ad, bd, bc.
                            let (a, b, c, d) = (ins[0], ins[1], outs[0], outs[1]);
                            polygon.extend([vertex(a, c), vertex(a, d), vertex(b, d), vertex(b, c)]);
                        }
                    }
                    let p: Vec<Vec3> = polygon.iter().map(|&v| positions[v as usize]).collect();
                    // Orient the whole polygon once (the quad's two triangles must agree).
                    let normal = (p[1] - p[0]).cross(p[2] - p[0])
                        + if p.len() == 4 { (p[2] - p[0]).cross(p[3] - p[0]) } else { Vec3::ZERO };
                    if normal.dot(outward) < 0.0 {
                        polygon.reverse();
                    }
                    triangles.push([polygon[0], polygon[1], polygon[2]]);
                    if polygon.len() == 4 {
                        triangles.push([polygon[0], polygon[2], polygon[3]]);
                    }
                }
            }
        }
    }
    Mesh::new(positions, triangles)
}

fn corner_position(grid: &Grid, i: usize, j: usize, k: usize, mask: u8) -> Vec3 {
    grid.position(i + (mask & 1) as usize, j + ((mask >> 1) & 1) as usize, k + ((mask >> 2) & 1) as usize)
}

fn centroid(grid: &Grid, i: usize, j: usize, k: usize, masks: &[u8]) -> Vec3 {
    masks.iter().map(|&m| corner_position(grid, i, j, k, m)).sum::<Vec3>() / masks.len() as f32
}
