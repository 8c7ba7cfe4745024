//! Which parts of a closing the points support: a real hole has no points across its
//! span, a sampling gap has points all around it within a few spacings.
//!
//! A closing of radius `r` fills every gap narrower than about `2r`, the sampling's own
//! gaps and a shape's narrow holes alike (a plate's holes a few spacings wide, the space
//! between knot strands that pass close). Both are filled by nodes far from the points,
//! but not equally far: a sampling gap is an empty disc in the sampled surface, and its
//! filling lies within the disc's radius of the points around it (about
//! `sqrt(ln n / π) · d` at most, 1.6-1.7 d at 2,500-10,000 points, more with noise); a
//! hole's filling reaches half the hole's width from every point. So the nodes of the
//! closed shape farther than `τ` from every point are split into connected pieces, and
//! a piece that touches the closing's outside is a filling, not material:
//!
//! - the interior of a solid is far from the points too, but the points' own surface
//!   (every node within `τ` of a point, watertight when `τ` exceeds the sampling's
//!   gaps) separates it from the outside, so its pieces touch nothing;
//! - a piece that also holds a node farther than `r` from every point is an enclosed
//!   void of the dilation, which only a solid's interior is: it is kept even if it
//!   touches the outside (a gap wider than `τ` somewhere in the surface must not hollow
//!   the solid out).
//!
//! The test is made on the field the template extracts, the closing thickened by
//! `0.75 h` ([`super::thicken`]): judged on the closing alone, the thickening could seal
//! a carved piece's mouth and leave a cavity. The thickened layer over a sampling gap
//! lies up to the gap's radius plus `0.75 h` (about 1.5 d on the default grid) from the
//! points, so `τ` is measured in that frame: 3.5 d + 2 σ ([`SupportRule::default`]).
//!
//! Not part of the default radius rule ([`super::persistence::choose_radius`]): measured
//! on the training and validation splits' 78 closed one-shell shapes of known genus it
//! gained one clean shape and no noisy one, and carving every such piece hollowed a thin
//! tube seen through wide sampling gaps (docs/cloud-template.md). With
//! [`SupportRule::plugs_only`] only the plugs of tunnels are carved: pieces whose outside
//! neighbours form two or more separate patches (a hole's filling is open on both faces)
//! and whose every node lies within `r` of the outside along the piece (a hole's filling
//! spans the material's thickness; a tube's interior runs far from its mouths).
//!
//! The pieces that touch the outside are carved out (the field becomes `τ − u` there,
//! negative, and `min(f, τ − u)` on their inside neighbours for the surface's
//! placement): holes wider than about `2τ` reopen and the shape there hugs the points
//! at `τ`; without `plugs_only`, concave regions the closing webbed over lose their web too. Carving
//! removes only nodes farther than `τ` from every point, never one a point supports.
use super::grid::Grid;

/// The 7 edge directions of the Freudenthal split (each also negated).
const EDGE_STEPS: [[isize; 3]; 7] = [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, 0, 1], [0, 1, 1], [1, 1, 1]];

/// The default rule's `τ` in spacings `d` (see [`SupportRule`]).
pub const SUPPORT_SPACINGS: f32 = 3.5;
/// The default rule's growth of `τ` per unit of noise `σ`.
pub const SUPPORT_NOISES: f32 = 2.0;

/// The distance from the points beyond which a closed node is unsupported:
/// `τ = spacings · d + noises · σ`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SupportRule {
    pub spacings: f32,
    pub noises: f32,
    /// Carve only the pieces that plug a tunnel (see [`carve_unsupported`]).
    pub plugs_only: bool,
}

/// The support test for one cloud: `τ` and whether only tunnel plugs are carved.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Support {
    pub tau: f32,
    pub plugs_only: bool,
}

impl Default for SupportRule {
    fn default() -> Self {
        SupportRule { spacings: SUPPORT_SPACINGS, noises: SUPPORT_NOISES, plugs_only: true }
    }
}

impl SupportRule {
    /// `τ` for a cloud of spacing `d` and noise `σ`.
    pub fn distance(&self, spacing: f32, noise: f32) -> f32 {
        self.spacings * spacing + self.noises * noise
    }

    /// The test for a cloud of spacing `d` and noise `σ`.
    pub fn at(&self, spacing: f32, noise: f32) -> Support {
        Support { tau: self.distance(spacing, noise), plugs_only: self.plugs_only }
    }
}

/// Carves out of the closing field `values` (radius `radius`) the pieces of nodes
/// farther than `tau` from every point (`distance`, the band distance) that touch the
/// outside and hold no node farther than `radius` (see the module documentation).
/// Inside and outside are those of the field the template extracts, `values + grow`
/// (the thickening [`super::thicken`] adds next): judged on `values` alone, a carved
/// piece's mouth could be sealed by the thickening and leave a cavity. After the call,
/// carved nodes are outside of `values + grow` (`tau − u − grow`) and no other node
/// changed side. Pieces are 6-connected. Returns the number of nodes carved. `tau` at
/// or above `radius` carves nothing (every inside node of a closing that touches the
/// outside is within `radius` of a point).
pub fn carve_unsupported(
    grid: &Grid,
    distance: &[f32],
    values: &mut [f32],
    radius: f32,
    tau: f32,
    grow: f32,
    plugs_only: bool,
) -> usize {
    if !(tau < radius) {
        return 0;
    }
    let [nx, ny, nz] = grid.dims;
    let far = |n: usize, values: &[f32]| values[n] > -grow && distance[n] > tau;
    let mut piece = vec![false; values.len()];
    let mut stack: Vec<usize> = Vec::new();
    let mut members: Vec<usize> = Vec::new();
    let mut carved = 0usize;
    let mut removed = vec![false; values.len()];
    for seed in 0..values.len() {
        if piece[seed] || !far(seed, values) {
            continue;
        }
        piece[seed] = true;
        stack.push(seed);
        members.clear();
        let (mut touches, mut void) = (false, false);
        while let Some(node) = stack.pop() {
            members.push(node);
            void |= distance[node] > radius;
            for n in grid.face_neighbours(node) {
                if values[n] <= -grow {
                    touches = true;
                } else if !piece[n] && distance[n] > tau {
                    piece[n] = true;
                    stack.push(n);
                }
            }
        }
        if touches && !void && (!plugs_only || plugs_a_tunnel(grid, values, &members, &piece, grow, radius)) {
            carved += members.len();
            for &node in &members {
                values[node] = tau - distance[node] - grow;
                removed[node] = true;
            }
        }
    }
    if carved > 0 {
        // The inside nodes joined to a carved one by an edge of the tetrahedralisation:
        // the surface between them lies where the distance to the points is `tau`.
        for node in 0..values.len() {
            if values[node] <= -grow || distance[node] > tau {
                continue;
            }
            let [i, j, k] = grid.coords(node).map(|c| c as isize);
            let next_to_carved = EDGE_STEPS.iter().any(|s| {
                [1isize, -1].iter().any(|&sign| {
                    let (a, b, c) = (i + sign * s[0], j + sign * s[1], k + sign * s[2]);
                    a >= 0
                        && b >= 0
                        && c >= 0
                        && (a as usize) < nx
                        && (b as usize) < ny
                        && (c as usize) < nz
                        && removed[grid.index(a as usize, b as usize, c as usize)]
                })
            });
            if next_to_carved {
                values[node] = values[node].min((tau - distance[node] - grow).max(-0.999 * grow));
            }
        }
    }
    carved
}

/// Whether the piece `members` (flagged in `piece`, nodes of `values + grow > 0`) is the
/// plug of a tunnel rather than the inside of a solid that reaches the outside through a
/// gap: the outside nodes next to it fall into at least two separate patches (a hole's
/// filling has the outside on both of its faces; a tube's interior seen through one
/// sampling gap, or a web over a concavity, one), and the piece is thin, every member
/// within `radius` of the outside along the piece (a hole's filling spans the material's
/// thickness, at most about `2 r`; a tube's interior runs along the tube, far from its
/// mouths).
fn plugs_a_tunnel(grid: &Grid, values: &[f32], members: &[usize], piece: &[bool], grow: f32, radius: f32) -> bool {
    let [nx, ny, nz] = grid.dims;
    // Depth of every member from the outside, in 6-steps through the piece.
    let mut depth: std::collections::HashMap<usize, u32> = std::collections::HashMap::with_capacity(members.len());
    let mut contact: std::collections::HashSet<usize> = std::collections::HashSet::new();
    let mut queue = std::collections::VecDeque::new();
    for &m in members {
        let mut at_mouth = false;
        for n in grid.face_neighbours(m) {
            if values[n] <= -grow {
                contact.insert(n);
                at_mouth = true;
            }
        }
        if at_mouth {
            depth.insert(m, 0);
            queue.push_back(m);
        }
    }
    let limit = (radius / grid.h).ceil() as u32 + 1;
    while let Some(m) = queue.pop_front() {
        let dm = depth[&m];
        if dm > limit {
            return false;
        }
        for n in grid.face_neighbours(m) {
            if piece[n] && !depth.contains_key(&n) {
                depth.insert(n, dm + 1);
                queue.push_back(n);
            }
        }
    }
    // Patches of the outside nodes next to the piece, 26-connected among themselves.
    let mut seen: std::collections::HashSet<usize> = std::collections::HashSet::with_capacity(contact.len());
    let mut patches = 0;
    for &start in &contact {
        if !seen.insert(start) {
            continue;
        }
        patches += 1;
        if patches >= 2 {
            return true;
        }
        let mut stack = vec![start];
        while let Some(c) = stack.pop() {
            let [i, j, k] = grid.coords(c).map(|x| x as isize);
            for di in -1isize..=1 {
                for dj in -1isize..=1 {
                    for dk in -1isize..=1 {
                        let (a, b, e) = (i + di, j + dj, k + dk);
                        if a < 0 || b < 0 || e < 0 || a as usize >= nx || b as usize >= ny || e as usize >= nz {
                            continue;
                        }
                        let n = grid.index(a as usize, b as usize, e as usize);
                        if contact.contains(&n) && seen.insert(n) {
                            stack.push(n);
                        }
                    }
                }
            }
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wrap::{closing, distance::band_distance, euler, thicken};
    use crate::Vec3;

    /// Points on a thin square plate of side 2 with a round hole of radius `hole`,
    /// on a jittered lattice of step `step` (both faces).
    fn holed_plate(hole: f32, step: f32) -> Vec<Vec3> {
        let mut points = Vec::new();
        let n = (2.0 / step) as i32;
        for a in 0..=n {
            for b in 0..=n {
                let (x, z) = (-1.0 + a as f32 * step, -1.0 + b as f32 * step);
                let jitter = ((a * 7 + b * 13) % 5) as f32 * 0.05 * step;
                let (x, z) = (x + jitter, z - jitter);
                if (x * x + z * z).sqrt() < hole || x.abs() > 1.0 || z.abs() > 1.0 {
                    continue;
                }
                for y in [-0.04f32, 0.04] {
                    points.push(Vec3::new(x, y, z));
                }
            }
        }
        points
    }

    /// Points on a capped cylinder along x (radius 0.1, from -0.8 to 0.8) with two round
    /// gaps of radius `gap` in its wall at x = ±0.4, on a lattice of step `step`.
    fn gapped_tube(gap: f32, step: f32) -> Vec<Vec3> {
        let (rho, half) = (0.1f32, 0.8f32);
        let mut points = Vec::new();
        let around = (2.0 * std::f32::consts::PI * rho / step).round() as i32;
        let along = (2.0 * half / step).round() as i32;
        for a in 0..=along {
            let x = -half + a as f32 * step;
            for b in 0..around {
                let t = b as f32 / around as f32 * 2.0 * std::f32::consts::PI;
                let p = Vec3::new(x, rho * t.cos(), rho * t.sin());
                let in_gap = [-0.4f32, 0.4].iter().any(|&c| (p - Vec3::new(c, 0.0, rho)).length() < gap);
                if !in_gap {
                    points.push(p);
                }
            }
        }
        for x in [-half, half] {
            let rings = (rho / step).round() as i32;
            for ring in 0..rings {
                let s = ring as f32 * step;
                let n = ((2.0 * std::f32::consts::PI * s / step).round() as i32).max(1);
                for b in 0..n {
                    let t = b as f32 / n as f32 * 2.0 * std::f32::consts::PI;
                    points.push(Vec3::new(x, s * t.cos(), s * t.sin()));
                }
            }
        }
        points
    }

    fn genus_at(points: &[Vec3], radius: f32, tau: Option<f32>) -> i64 {
        genus_with(points, radius, tau, true)
    }

    fn genus_with(points: &[Vec3], radius: f32, tau: Option<f32>, plugs_only: bool) -> i64 {
        let lo = Vec3::splat(-1.0);
        let hi = Vec3::splat(1.0);
        let (grid, radius) = Grid::fit_for_range((lo, hi), radius, radius, 1 << 21).unwrap();
        let distance = band_distance(&grid, points, radius);
        let mut field = closing::close(&grid, &distance, radius);
        if let Some(tau) = tau {
            carve_unsupported(&grid, &distance, &mut field.values, radius, tau, thicken::THICKEN_VOXELS * grid.h, plugs_only);
        }
        let thick = thicken::thicken(&grid, &field.values, grid.h);
        euler::topology(&grid, &thick.values).genus
    }

    #[test]
    fn a_hole_without_points_across_it_reopens_and_a_sampled_plate_stays_whole() {
        let step = 0.02;
        let holed = holed_plate(0.16, step);
        // A closing wide enough to fill the hole (radius 0.25 > hole 0.16) ...
        assert_eq!(genus_at(&holed, 0.25, None), 0);
        // ... and the support test finds no point across it: the hole is open again (its
        // filling's outside faces are two patches, one on each side of the plate).
        assert_eq!(genus_at(&holed, 0.25, Some(3.0 * step)), 1);
        // A plate without a hole gets none: its sampling gaps are all within tau.
        let whole = holed_plate(0.0, step);
        assert_eq!(genus_at(&whole, 0.25, Some(3.0 * step)), 0);
    }

    #[test]
    fn a_thin_tube_seen_through_two_wide_gaps_is_not_hollowed() {
        let step = 0.02;
        let tube = gapped_tube(0.09, step);
        // Without the test the closing is a solid tube (genus 0).
        assert_eq!(genus_at(&tube, 0.2, None), 0);
        // Carving every unsupported piece that reaches the outside hollows it out through
        // its two gaps: a handle appears.
        assert_eq!(genus_with(&tube, 0.2, Some(3.0 * step), false), 1);
        // The tube's interior runs far from both mouths: it is no tunnel's plug, kept.
        assert_eq!(genus_with(&tube, 0.2, Some(3.0 * step), true), 0);
    }

    #[test]
    fn tau_at_the_radius_carves_nothing() {
        let holed = holed_plate(0.16, 0.02);
        // At tau = r the filling that tau = 3 spacings opens (see above) stays.
        assert_eq!(genus_at(&holed, 0.25, Some(0.25)), 0);
    }
}
