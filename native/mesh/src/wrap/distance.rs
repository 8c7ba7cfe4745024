//! Unsigned distance from grid nodes to the nearest point, up to `radius`, and "far"
//! (infinity) beyond it.
//!
//! Within `b = min(radius, EXACT_REACH · h)` of the points it is exact: each point
//! writes its distance into every node of the cube of nodes around it that lies within
//! `b` (an atomic minimum, so points are processed in parallel in any order with the
//! same result); the work is points × (2b/h + 1)³, which beats a nearest-point query per
//! node because only nodes near points are touched.
//!
//! Beyond `b` (wide closings only) it is `b + dist(node, band nodes) − (√3/2)·h`, from an
//! exact transform of the nodes within `b`: in the continuum `dist(x, P) = b + dist(x, P ⊕
//! B_b)` for any `x` farther than `b`, and the band's nodes stand for `P ⊕ B_b` only to
//! within a voxel or so, always from inside: `dist(x, band nodes)` overestimates by up to
//! about a voxel diagonal, most often by about half of one. Subtracting half a diagonal
//! removes that bias. Without the correction the dilation came out up to a voxel thin
//! just beyond `b`, and closings with a radius a little above `b` left pores through the
//! layer (genus spikes of 3-9 on smooth noisy blobs at exactly that radius).
//!
//! The exact reach is [`EXACT_REACH`] voxels, or more when the cloud is small enough
//! that the work stays under [`EXACT_WORK`] node visits (up to the radius itself).
use std::sync::atomic::{AtomicU32, Ordering};

use rayon::prelude::*;

use super::edt::squared_distance_to;
use super::grid::Grid;
use crate::Vec3;

/// Least reach of the exact part, in voxels.
pub const EXACT_REACH: f32 = 4.0;
/// Node visits the exact part may take (points × (2·reach + 1)³) before its reach stops
/// growing past [`EXACT_REACH`]: about 0.1-0.2 s of one core.
pub const EXACT_WORK: f64 = 6e7;

/// Half a voxel's diagonal, in voxels: how far a point of the band's continuum can be
/// from the nearest band node.
const DIAGONAL_SLACK: f32 = 0.8660254;

/// Distance of each node to its nearest point when that is at most `radius`,
/// `f32::INFINITY` otherwise (see the module documentation for its accuracy).
pub fn band_distance(grid: &Grid, points: &[Vec3], radius: f32) -> Vec<f32> {
    let affordable = ((EXACT_WORK / points.len().max(1) as f64).cbrt() - 1.0) / 2.0;
    let exact = radius.min((affordable as f32).max(EXACT_REACH) * grid.h);
    let mut distance = exact_distance(grid, points, exact);
    if radius > exact {
        let band: Vec<bool> = distance.par_iter().map(|u| u.is_finite()).collect();
        let squared = squared_distance_to(&band, grid.dims);
        distance.par_iter_mut().zip(&squared).for_each(|(u, &d2)| {
            if !u.is_finite() {
                let far = exact + (d2.sqrt() - DIAGONAL_SLACK).max(0.0) * grid.h;
                if far <= radius {
                    *u = far;
                }
            }
        });
    }
    distance
}

/// Exact distances within `radius` of a point, infinity elsewhere.
fn exact_distance(grid: &Grid, points: &[Vec3], radius: f32) -> Vec<f32> {
    // Non-negative floats order like their bit patterns, so `fetch_min` on the bits is a
    // minimum on the distances.
    let cells: Vec<AtomicU32> = (0..grid.len()).map(|_| AtomicU32::new(f32::INFINITY.to_bits())).collect();
    let reach = (radius / grid.h).ceil() as isize;
    let r2 = radius * radius;
    let [nx, ny, nz] = grid.dims.map(|d| d as isize);
    points.par_iter().with_min_len(256).for_each(|&p| {
        let local = (p - grid.origin) / grid.h;
        let centre = [local.x, local.y, local.z].map(|c| c.round() as isize);
        for k in (centre[2] - reach).max(0)..=(centre[2] + reach).min(nz - 1) {
            for j in (centre[1] - reach).max(0)..=(centre[1] + reach).min(ny - 1) {
                for i in (centre[0] - reach).max(0)..=(centre[0] + reach).min(nx - 1) {
                    let node = grid.position(i as usize, j as usize, k as usize);
                    let d2 = (node - p).length_squared();
                    if d2 <= r2 {
                        let cell = &cells[grid.index(i as usize, j as usize, k as usize)];
                        cell.fetch_min(d2.sqrt().to_bits(), Ordering::Relaxed);
                    }
                }
            }
        }
    });
    cells.into_iter().map(|c| f32::from_bits(c.into_inner())).collect()
}
