//! The regular grid the closing runs on: node `(i, j, k)` sits at `origin + h·(i, j, k)`
//! and has the linear index `i + nx·(j + ny·k)`.
//!
//! Size rule: the voxel is `h = min(r / NODES_PER_RADIUS, size / MIN_NODES_ACROSS)` (r
//! the closing radius, size the cloud's largest extent), so a gap of width `2r` that
//! must stay open is at least four voxels wide and a wide closing still leaves the
//! shape enough voxels to be seen; the box is the points' bounds
//! grown by `r + 2h` on every side, so the border nodes are outside the dilation and the
//! outside flood fill starts from all of them. When that grid would have more than the
//! node cap, `h` grows until it fits, and the closing radius grows with it to at least
//! `NODES_PER_RADIUS · h` (a closing finer than the grid cannot be represented); the
//! report says so.
use crate::error::{MeshError, Result};
use crate::Vec3;

pub const NODES_PER_RADIUS: f32 = 2.0;
pub const MIN_NODES_ACROSS: f32 = 64.0;

#[derive(Clone, Debug)]
pub struct Grid {
    pub origin: Vec3,
    pub h: f32,
    pub dims: [usize; 3],
}

impl Grid {
    /// The grid for points within `bounds` and closing radius `radius`, with at most
    /// `max_nodes` nodes; returns it with the radius actually usable on it.
    pub fn fit(bounds: (Vec3, Vec3), radius: f32, max_nodes: usize) -> Result<(Grid, f32)> {
        Self::fit_for_range(bounds, radius, radius, max_nodes)
    }

    /// The grid on which closings of every radius from `radius` up to `widest` can run:
    /// the voxel from `radius` (as [`Grid::fit`]), the margin from `widest`, so that the
    /// border nodes are outside every one of those dilations. Returns the grid and the
    /// smallest radius usable on it.
    pub fn fit_for_range(bounds: (Vec3, Vec3), radius: f32, widest: f32, max_nodes: usize) -> Result<(Grid, f32)> {
        if !(radius > 0.0) || !radius.is_finite() || !(widest >= radius) || !widest.is_finite() {
            return Err(MeshError::Invalid(format!("closing radius {radius} must be positive and finite")));
        }
        if max_nodes < 1000 {
            return Err(MeshError::Invalid(format!("a grid of {max_nodes} nodes is too small (at least 1000)")));
        }
        let extent = bounds.1 - bounds.0;
        let mut r = radius;
        let mut h = (r / NODES_PER_RADIUS).min(extent.max_element() / MIN_NODES_ACROSS);
        loop {
            let reach = widest.max(r);
            let dims = Self::dims_for(extent, reach, h);
            let nodes = dims.iter().map(|&d| d as f64).product::<f64>();
            if nodes <= max_nodes as f64 {
                let margin = Vec3::splat(reach + 2.0 * h);
                return Ok((Grid { origin: bounds.0 - margin, h, dims }, r));
            }
            // Shrink by the cube root of the excess (plus a little), then re-check.
            h *= ((nodes / max_nodes as f64).cbrt() * 1.01) as f32;
            r = r.max(NODES_PER_RADIUS * h);
        }
    }

    fn dims_for(extent: Vec3, r: f32, h: f32) -> [usize; 3] {
        let margin = r + 2.0 * h;
        [extent.x, extent.y, extent.z].map(|e| (((e + 2.0 * margin) / h).ceil() as usize + 1).max(2))
    }

    pub fn len(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    #[inline]
    pub fn coords(&self, index: usize) -> [usize; 3] {
        let i = index % self.dims[0];
        let rest = index / self.dims[0];
        [i, rest % self.dims[1], rest / self.dims[1]]
    }

    /// The nodes that share a face of the node's cell (6-connectivity): its neighbours along
    /// ±x, ±y, ±z that lie inside the grid.
    #[inline]
    pub fn face_neighbours(&self, index: usize) -> impl Iterator<Item = usize> {
        let [nx, ny, nz] = self.dims;
        let [i, j, k] = self.coords(index);
        let (row, layer) = (nx, nx * ny);
        [
            (i > 0).then(|| index - 1),
            (i + 1 < nx).then(|| index + 1),
            (j > 0).then(|| index - row),
            (j + 1 < ny).then(|| index + row),
            (k > 0).then(|| index - layer),
            (k + 1 < nz).then(|| index + layer),
        ]
        .into_iter()
        .flatten()
    }

    #[inline]
    pub fn position(&self, i: usize, j: usize, k: usize) -> Vec3 {
        self.origin + self.h * Vec3::new(i as f32, j as f32, k as f32)
    }
}
