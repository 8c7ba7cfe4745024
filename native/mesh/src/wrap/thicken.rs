//! Thin parts: a wing, a laptop's lid, a chair's back are sampled on both faces but are
//! thinner than a voxel, so the closing alone leaves no grid node inside them and they
//! vanish from the template. So the erosion stops `τ = THICKEN_VOXELS · h` short: the
//! field becomes `f + τ`, whose inside is the closing grown by `τ`. A thin part is then
//! at least `2τ = 1.5 h` thick, which in every orientation holds a layer of nodes of the
//! Freudenthal lattice, so sheets stay whole; and it is as watertight as the closing
//! (growing a layer around the points instead, `max(f, τ − u)`, was tried: with `τ`
//! below the sampling's empty discs that layer is porous and the genus explodes, 22 to
//! 48 on aircraft and windows of the test split). The price: the template sits `τ`
//! outside the points (the refinement pulls it in), and gaps and holes shrink by `2τ`.
//!
//! The volume rule: the layer would also turn a flat or open patch into a slab, and a
//! flat patch bounds nothing. So a connected piece of the new inside (connected along
//! the tetrahedralisation's edges, the connectivity the iso-surface follows) is kept
//! only when the closing itself reached at least one voxel deep somewhere in it: thin
//! parts attached to a real volume stay, pieces that are only layer are removed.
use super::grid::Grid;

pub const THICKEN_VOXELS: f32 = 0.75;

/// The 14 neighbours of a node along the Freudenthal split's edges: ±(the 7 non-empty
/// subsets of the axes).
const EDGE_STEPS: [[i8; 3]; 7] = [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, 0, 1], [0, 1, 1], [1, 1, 1]];

/// What [`thicken`] did.
pub struct Thickened {
    pub values: Vec<f32>,
    /// Pieces removed because no part of them was a voxel deep in the closing.
    pub pieces_without_volume: usize,
}

/// `closed + τ` per node, then only the pieces with a node at least `min_depth` deep in
/// `closed` (see the module documentation).
pub fn thicken(grid: &Grid, closed: &[f32], min_depth: f32) -> Thickened {
    let tau = THICKEN_VOXELS * grid.h;
    let mut values: Vec<f32> = closed.iter().map(|&f| f + tau).collect();
    let [nx, ny, nz] = grid.dims;
    let mut piece = vec![u32::MAX; values.len()];
    let mut stack: Vec<usize> = Vec::new();
    let mut members: Vec<usize> = Vec::new();
    let mut pieces_without_volume = 0usize;
    let mut next = 0u32;
    for seed in 0..values.len() {
        if values[seed] <= 0.0 || piece[seed] != u32::MAX {
            continue;
        }
        piece[seed] = next;
        stack.push(seed);
        members.clear();
        let mut deep = false;
        while let Some(node) = stack.pop() {
            members.push(node);
            deep |= closed[node] >= min_depth;
            let [i, j, k] = grid.coords(node).map(|c| c as isize);
            for step in EDGE_STEPS {
                for sign in [1isize, -1] {
                    let (a, b, c) =
                        (i + sign * step[0] as isize, j + sign * step[1] as isize, k + sign * step[2] as isize);
                    if a < 0 || b < 0 || c < 0 || a >= nx as isize || b >= ny as isize || c >= nz as isize {
                        continue;
                    }
                    let n = grid.index(a as usize, b as usize, c as usize);
                    if values[n] > 0.0 && piece[n] == u32::MAX {
                        piece[n] = next;
                        stack.push(n);
                    }
                }
            }
        }
        if !deep {
            pieces_without_volume += 1;
            for &node in &members {
                values[node] = -tau;
            }
        }
        next += 1;
    }
    Thickened { values, pieces_without_volume }
}
