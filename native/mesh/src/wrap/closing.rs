//! Morphological closing of the points by a ball of radius `r`, as a scalar field on
//! the grid whose positive region is the closed shape:
//!
//! 1. dilate: the nodes within `r` of a point (from [`super::distance::band_distance`]);
//! 2. outside: the nodes not dilated that connect to the grid's border through nodes
//!    not dilated (6-connected flood fill). Enclosed voids are not outside, so the
//!    closing fills cavities: the template is one shell per object, never a shell
//!    inside a shell;
//! 3. erode: `f = dist(node, outside) − r`, the distance from an exact Euclidean distance
//!    transform ([`super::edt`]) of the outside nodes. `f > 0` is inside.
//!
//! The zero set of `f` hugs the points from outside and bridges gaps narrower than
//! about `2r`; wider holes stay open, and objects more than `2r` apart stay apart.
//!
//! Sub-voxel placement: the transform measures to outside *nodes*, so alone it places
//! the surface to within a voxel. Where a node is within `r` of a point and the surface
//! is locally the points' own surface, `|f|` equals the node's distance to the points;
//! so near the points `|f|` is replaced by `min(|f|, distance to the points)`, keeping
//! the sign of `f` (the sign alone decides inside and outside, hence the topology).
//! In bridged gaps, far from any point, `|f|` is the smaller and stays.
use super::edt::squared_distance_to;
use super::grid::Grid;

/// The closed shape as a field on the grid: `values[node] > 0` inside.
pub struct ClosedField {
    pub values: Vec<f32>,
    /// Largest value: how deep the closed shape's thickest part is (world units).
    pub max_depth: f32,
    pub inside_nodes: usize,
    /// Nodes within two voxels of a point (a layer about four voxels thick around the
    /// points, whatever the closing radius).
    pub band_nodes: usize,
}

/// The closing field for band distances `distance` (see the module documentation).
pub fn close(grid: &Grid, distance: &[f32], radius: f32) -> ClosedField {
    let outside = outside_of(grid, distance, radius);
    let squared = squared_distance_to(&outside, grid.dims);
    let mut max_depth = f32::NEG_INFINITY;
    let mut inside_nodes = 0usize;
    let band_nodes = distance.iter().filter(|&&u| u <= 2.0 * grid.h).count();
    let values: Vec<f32> = squared
        .iter()
        .zip(distance)
        .zip(&outside)
        .map(|((&d2, &u), &out)| {
            let f = if out { -radius } else { d2.sqrt() * grid.h - radius };
            let f = if !out && u.is_finite() { f.signum() * f.abs().min(u) } else { f };
            if f > 0.0 {
                inside_nodes += 1;
            }
            max_depth = max_depth.max(f);
            f
        })
        .collect();
    ClosedField { values, max_depth, inside_nodes, band_nodes }
}

/// Nodes farther than `radius` from every point and connected to the grid's border
/// through such nodes.
fn outside_of(grid: &Grid, distance: &[f32], radius: f32) -> Vec<bool> {
    let [nx, ny, nz] = grid.dims;
    let free: Vec<bool> = distance.iter().map(|&u| u > radius).collect();
    let mut outside = vec![false; grid.len()];
    let mut queue: Vec<u32> = Vec::new();
    let visit = |node: usize, outside: &mut Vec<bool>, queue: &mut Vec<u32>| {
        if free[node] && !outside[node] {
            outside[node] = true;
            queue.push(node as u32);
        }
    };
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                if i == 0 || j == 0 || k == 0 || i == nx - 1 || j == ny - 1 || k == nz - 1 {
                    visit(grid.index(i, j, k), &mut outside, &mut queue);
                }
            }
        }
    }
    while let Some(node) = queue.pop() {
        for n in grid.face_neighbours(node as usize) {
            visit(n, &mut outside, &mut queue);
        }
    }
    outside
}
