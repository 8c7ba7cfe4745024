//! Holes as narrow as the sampling's gaps, told from those gaps by the points around them.
//!
//! On a noisy cloud the closing fills a plate's holes a few spacings wide together with
//! the sampling's gaps: a distance alone cannot tell them apart. Their geometry can:
//!
//! - a hole has a sampled *wall*: the points around its filling have normals that lie in
//!   the plane across the hole (a ring of normals about the hole's axis), the points lie
//!   around the axis on every side, and a straight line along the axis runs through the
//!   filling from the outside to the outside without meeting a point (its two end faces
//!   carry none);
//! - a sampling gap is a gap in one face: the points around it are coplanar with it and
//!   their normals are the face's; along the face's normal a line from the gap runs into
//!   the solid's interior, where the nearest points lie ahead of it on the other face
//!   (also when two gaps are aligned on both faces: no wall between them).
//!
//! [`reopen_holes`] tests, on the field the template extracts (the chosen closing,
//! thickened), every inside node farther than [`CLEAR_SPACINGS`] `· d` from the points and
//! no farther than the closing radius plus a voxel (a filling the closing made, not a
//! solid's deep interior): the normals of the points around it must form a ring about
//! an axis `a`; then a line along `±a` is marched both ways, and it must reach the
//! outside at both ends with every sample on it in that distance range and its nearest
//! point off to the side (not ahead or behind); the points near the line must surround
//! it (every one of [`SECTORS`] angular sectors about `a`), face it with their normals
//! ([`WALL_ALIGN`]) and have material behind them ([`BACKED_SHARE`]): the inside of a
//! solid rod looks like a hole from its axis, but behind its points lies the outside. The nodes along accepted lines are carved
//! out (set outside) in connected groups; a group is kept only when the carved field
//! has as many pieces and exactly one tunnel more (counted exactly on the grid,
//! [`super::euler`]). Carving is a set operation on the grid before marching
//! tetrahedra, so the surface stays closed, manifold and intersection-free.
use rayon::prelude::*;

use super::euler;
use super::grid::Grid;
use crate::error::Result;
use crate::kdtree::KdTree;
use crate::progress::Progress;
use crate::Vec3;

/// Neighbours of a point whose plane fit gives its normal.
pub const NORMAL_K: usize = 12;
/// The line through a hole stays at least this many spacings from every point.
pub const CLEAR_SPACINGS: f32 = 1.0;
/// Points within the nearest distance plus this many spacings count as the ring around
/// a node or a line sample.
pub const RING_SPACINGS: f32 = 1.5;
/// Largest `|cos|` between the line and the direction to its nearest point (the nearest
/// point must lie to the side).
pub const LATERAL_COS: f32 = 0.6;
/// Angular sectors about the line that the points near it must all occupy.
pub const SECTORS: usize = 8;
/// Ring of normals: the smallest eigenvalue of `Σ n nᵀ / N` at most this share ...
pub const RING_FLAT: f64 = 0.12;
/// ... and the middle one at least this share of the largest (normals spread over the
/// plane across the axis, not one face's normal).
pub const RING_SPREAD: f64 = 0.25;
/// Longest line marched each way, in spacings.
pub const MAX_LINE_SPACINGS: f32 = 60.0;
/// The points around a hole have material behind them (away from the line, one voxel
/// plus this many times the clearance on): at least [`BACKED_SHARE`] of them. Around a
/// rod's axis, which looks like a hole from inside (normals in a ring, points on every
/// side), the outside lies behind the points.
pub const BEHIND_SPACINGS: f32 = 2.0;
pub const BACKED_SHARE: f32 = 0.97;
/// A hole's wall faces the line: the mean `|n · e|` over the points near it (`n` the
/// point's normal, `e` the direction from the line to the point, across the line) at
/// least this. Inside a thin curved wall, whose noisy normals can look like a ring, the
/// points off to the side of the line are seen at a slant.
pub const WALL_ALIGN: f32 = 0.72;
/// Most groups of carved nodes whose topology is checked (each check is one count on
/// the grid).
pub const MAX_GROUPS: usize = 64;

/// What [`reopen_holes`] did.
#[derive(Clone, Debug, Default)]
pub struct HoleReport {
    /// Candidate nodes tested, lines accepted, groups tried, groups kept.
    pub candidates: usize,
    pub lines: usize,
    pub groups: usize,
    pub reopened: usize,
    pub genus_before: i64,
    pub genus_after: i64,
    pub carved_nodes: usize,
}

/// Unit normals of `points` (plane fit of the [`NORMAL_K`] nearest), unoriented.
fn normals(tree: &KdTree, points: &[Vec3]) -> Vec<Vec3> {
    points
        .par_iter()
        .map_init(Vec::new, |found, &p| {
            tree.k_nearest_into(p, NORMAL_K, found);
            let mean = found.iter().fold(Vec3::ZERO, |a, &(i, _)| a + points[i as usize]) / found.len().max(1) as f32;
            let mut c = [[0f64; 3]; 3];
            for &(i, _) in found.iter() {
                let q = points[i as usize] - mean;
                let q = [q.x as f64, q.y as f64, q.z as f64];
                for a in 0..3 {
                    for b in 0..3 {
                        c[a][b] += q[a] * q[b];
                    }
                }
            }
            let (_, v) = eigen(c);
            v[0]
        })
        .collect()
}

/// Eigenvalues (ascending) and unit eigenvectors of a symmetric 3×3 matrix (Jacobi).
fn eigen(mut a: [[f64; 3]; 3]) -> ([f64; 3], [Vec3; 3]) {
    let mut v = [[1.0f64, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _ in 0..32 {
        let off = a[0][1].abs() + a[0][2].abs() + a[1][2].abs();
        if off < 1e-14 * (a[0][0].abs() + a[1][1].abs() + a[2][2].abs()).max(1e-300) {
            break;
        }
        for (p, q) in [(0usize, 1usize), (0, 2), (1, 2)] {
            if a[p][q].abs() < 1e-300 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            for k in 0..3 {
                let (akp, akq) = (a[k][p], a[k][q]);
                a[k][p] = c * akp - s * akq;
                a[k][q] = s * akp + c * akq;
            }
            for k in 0..3 {
                let (apk, aqk) = (a[p][k], a[q][k]);
                a[p][k] = c * apk - s * aqk;
                a[q][k] = s * apk + c * aqk;
            }
            for row in v.iter_mut() {
                let (vp, vq) = (row[p], row[q]);
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| a[i][i].total_cmp(&a[j][j]));
    let values = order.map(|i| a[i][i]);
    let vectors = order.map(|i| Vec3::new(v[0][i] as f32, v[1][i] as f32, v[2][i] as f32).normalize_or_zero());
    (values, vectors)
}

/// The tunnel axis at `x`: the normals of the points within `reach` of `x` must form a
/// ring about it (see [`RING_FLAT`], [`RING_SPREAD`]).
fn ring_axis(tree: &KdTree, normals: &[Vec3], x: Vec3, reach: f32, found: &mut Vec<(u32, f32)>) -> Option<Vec3> {
    tree.within_radius_into(x, reach, found);
    if found.len() < 6 {
        return None;
    }
    let mut c = [[0f64; 3]; 3];
    for &(i, _) in found.iter() {
        let n = normals[i as usize];
        let n = [n.x as f64, n.y as f64, n.z as f64];
        for a in 0..3 {
            for b in 0..3 {
                c[a][b] += n[a] * n[b];
            }
        }
    }
    let (l, v) = eigen(c);
    let total = l[0] + l[1] + l[2];
    (l[0] <= RING_FLAT * total && l[1] >= RING_SPREAD * l[2]).then_some(v[0])
}

/// Nearest node's value of `values` at `y`; `None` off the grid.
fn value_at(grid: &Grid, values: &[f32], y: Vec3) -> Option<(usize, f32)> {
    let g = (y - grid.origin) / grid.h;
    let [i, j, k] = [g.x.round(), g.y.round(), g.z.round()];
    if i < 0.0 || j < 0.0 || k < 0.0 {
        return None;
    }
    let [i, j, k] = [i as usize, j as usize, k as usize];
    if i >= grid.dims[0] || j >= grid.dims[1] || k >= grid.dims[2] {
        return None;
    }
    let n = grid.index(i, j, k);
    Some((n, values[n]))
}

struct Line {
    /// Samples inside, with their clearance from the points.
    samples: Vec<(Vec3, f32)>,
}

/// Marches the line through `x` along `±axis` (see the module documentation); the
/// samples inside when it is a hole's axis. `normals`: the points' unit normals.
#[allow(clippy::too_many_arguments)]
fn hole_line(
    grid: &Grid,
    values: &[f32],
    tree: &KdTree,
    points: &[Vec3],
    normals: &[Vec3],
    x: Vec3,
    axis: Vec3,
    clear: f32,
    widest: f32,
    ring: f32,
    max_len: f32,
    found: &mut Vec<(u32, f32)>,
) -> Option<Line> {
    let step = 0.5 * grid.h;
    let steps = (max_len / step).ceil() as usize;
    let mut samples = Vec::new();
    let mut sectors = 0u32;
    let (mut probes, mut backed) = (0usize, 0usize);
    let mut align_sum = 0f32;
    let behind = grid.h + BEHIND_SPACINGS * clear;
    // A frame across the axis for the sectors.
    let u = axis.any_orthonormal_vector();
    let w = axis.cross(u);
    for sign in [1.0f32, -1.0] {
        let mut exited = false;
        for s in 0..=steps {
            if sign < 0.0 && s == 0 {
                continue;
            }
            let y = x + axis * (sign * s as f32 * step);
            let (_, v) = value_at(grid, values, y)?;
            if v <= 0.0 {
                exited = true;
                break;
            }
            let (p, q2) = tree.nearest(y)?;
            let q = q2.sqrt();
            if q < clear || q > widest {
                return None;
            }
            let off = points[p as usize] - y;
            if (off.dot(axis) / q).abs() > LATERAL_COS {
                return None;
            }
            tree.within_radius_into(y, q + ring, found);
            for &(i, _) in found.iter() {
                let o = points[i as usize] - y;
                // Behind the wall, away from the line: material around a hole, the outside
                // around a rod's axis.
                let radial = (o - axis * o.dot(axis)).normalize_or_zero();
                if let Some((_, v)) = value_at(grid, values, points[i as usize] + radial * behind) {
                    probes += 1;
                    backed += (v > 0.0) as usize;
                }
                align_sum += normals[i as usize].dot(radial).abs();
                let angle = o.dot(w).atan2(o.dot(u));
                let sector = (((angle + std::f32::consts::PI) / (2.0 * std::f32::consts::PI) * SECTORS as f32) as usize)
                    .min(SECTORS - 1);
                sectors |= 1 << sector;
            }
            samples.push((y, q));
        }
        if !exited {
            return None;
        }
    }
    let ok = sectors.count_ones() as usize == SECTORS
        && !samples.is_empty()
        && backed as f32 >= BACKED_SHARE * probes as f32
        && align_sum >= WALL_ALIGN * probes as f32;
    ok.then_some(Line { samples })
}

/// Reopens, in the thickened field `values` of a closing of radius `radius` (inside
/// `> 0`), the holes the closing filled whose walls the points show (see the module
/// documentation). `spacing` is the cloud's `d`. The field keeps its number of pieces;
/// each reopened group adds tunnels.
///
/// Polls `progress`'s cancel on every candidate node and before every group's count:
/// `Err(Cancelled)` with `values` as they were or with whole groups carved (each group
/// leaves the field closed and certified either way).
pub fn reopen_holes(
    grid: &Grid,
    points: &[Vec3],
    spacing: f32,
    radius: f32,
    values: &mut [f32],
    progress: &Progress,
) -> Result<HoleReport> {
    let mut report = HoleReport::default();
    let Ok(tree) = KdTree::new(points) else {
        return Ok(report);
    };
    let normals = normals(&tree, points);
    let clear = CLEAR_SPACINGS * spacing;
    let ring = RING_SPACINGS * spacing;
    let widest = radius + grid.h;
    let max_len = MAX_LINE_SPACINGS * spacing;
    // Every inside node; its distance to the points is tested first.
    let candidates: Vec<usize> = (0..values.len())
        .into_par_iter()
        .filter(|&n| values[n] > 0.0)
        .collect();
    report.candidates = candidates.len();
    let lines: Vec<Line> = candidates
        .par_iter()
        .map_init(Vec::new, |found, &n| {
            if progress.is_cancelled() {
                return None;
            }
            let [i, j, k] = grid.coords(n);
            let x = grid.position(i, j, k);
            let (_, q2) = tree.nearest(x)?;
            let q = q2.sqrt();
            if q < clear || q > widest {
                return None;
            }
            let axis = ring_axis(&tree, &normals, x, q + ring, found)?;
            hole_line(grid, values, &tree, points, &normals, x, axis, clear, widest, ring, max_len, found)
        })
        .flatten()
        .collect();
    progress.checkpoint()?;
    report.lines = lines.len();
    if lines.is_empty() {
        return Ok(report);
    }
    // The nodes to carve: those within the line's clearance of its samples (at least the
    // nearest node), inside.
    let mut carve = vec![false; values.len()];
    for line in &lines {
        for &(y, q) in &line.samples {
            let reach = (q - 0.5 * spacing).max(0.5 * grid.h);
            let g = (y - grid.origin) / grid.h;
            let span = (reach / grid.h).ceil() as isize;
            let c = [g.x.round() as isize, g.y.round() as isize, g.z.round() as isize];
            for di in -span..=span {
                for dj in -span..=span {
                    for dk in -span..=span {
                        let (a, b, e) = (c[0] + di, c[1] + dj, c[2] + dk);
                        if a < 0 || b < 0 || e < 0 {
                            continue;
                        }
                        let (a, b, e) = (a as usize, b as usize, e as usize);
                        if a >= grid.dims[0] || b >= grid.dims[1] || e >= grid.dims[2] {
                            continue;
                        }
                        let node = grid.index(a, b, e);
                        let at = grid.position(a, b, e);
                        let nearest_node = di == 0 && dj == 0 && dk == 0;
                        if values[node] > 0.0 && (nearest_node || (at - y).length() <= reach) {
                            carve[node] = true;
                        }
                    }
                }
            }
        }
    }
    // Groups of carved nodes, 6-connected.
    let mut group = vec![u32::MAX; values.len()];
    let mut groups: Vec<Vec<usize>> = Vec::new();
    for seed in 0..values.len() {
        if !carve[seed] || group[seed] != u32::MAX {
            continue;
        }
        let id = groups.len() as u32;
        group[seed] = id;
        let mut members = vec![seed];
        let mut at = 0;
        while at < members.len() {
            let node = members[at];
            at += 1;
            for m in grid.face_neighbours(node) {
                if carve[m] && group[m] == u32::MAX {
                    group[m] = id;
                    members.push(m);
                }
            }
        }
        groups.push(members);
    }
    groups.sort_by_key(|g| std::cmp::Reverse(g.len()));
    groups.truncate(MAX_GROUPS);
    report.groups = groups.len();
    let before = euler::topology(grid, values);
    report.genus_before = before.genus;
    let mut current = before;
    let outside = -0.5 * grid.h;
    for members in &groups {
        progress.checkpoint()?;
        let saved: Vec<f32> = members.iter().map(|&n| values[n]).collect();
        for &n in members {
            values[n] = outside;
        }
        let t = euler::topology(grid, values);
        if t.components == current.components && t.genus == current.genus + 1 {
            current = t;
            report.reopened += 1;
            report.carved_nodes += members.len();
        } else {
            for (&n, &v) in members.iter().zip(&saved) {
                values[n] = v;
            }
        }
    }
    report.genus_after = current.genus;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::MeshError;
    use crate::sample::sample_surface;
    use crate::wrap::{auto_radius, closing, cloud, distance::band_distance, tetra, thicken};

    /// `n` points sampled by area from the zero set of `sdf` (negative inside) in
    /// `[-1.2, 1.2]³`, meshed by marching tetrahedra on a fine grid.
    fn sampled(sdf: impl Fn(Vec3) -> f32, n: usize, seed: u64) -> Vec<Vec3> {
        let grid = Grid { origin: Vec3::splat(-1.2), h: 0.01, dims: [241; 3] };
        let values: Vec<f32> = (0..grid.len())
            .map(|i| {
                let [a, b, c] = grid.coords(i);
                -sdf(grid.position(a, b, c))
            })
            .collect();
        sample_surface(&tetra::extract(&grid, &values), n, seed).positions
    }

    fn boxed(p: Vec3, half: Vec3) -> f32 {
        let d = p.abs() - half;
        d.max(Vec3::ZERO).length() + d.x.max(d.y).max(d.z).min(0.0)
    }

    /// A 2 x 0.24 x 2 plate with a round hole of radius `hole` along y (none for 0).
    fn plate(hole: f32) -> impl Fn(Vec3) -> f32 {
        move |p| {
            let solid = boxed(p, Vec3::new(1.0, 0.12, 1.0));
            if hole > 0.0 {
                solid.max(hole - (p.x * p.x + p.z * p.z).sqrt())
            } else {
                solid
            }
        }
    }

    /// The closing of `points` at `radius` on the default grid, thickened, before and
    /// after [`reopen_holes`]: (genus, pieces) each.
    fn reopened(points: &[Vec3], radius: f32) -> ((i64, usize), (i64, usize)) {
        let stats = cloud::analyse(points, &Progress::new()).unwrap();
        let (grid, _) =
            Grid::fit_for_range(stats.bounds, auto_radius(stats.spacing, stats.noise), radius, 1 << 22).unwrap();
        let distance = band_distance(&grid, &stats.points, radius);
        let field = closing::close(&grid, &distance, radius);
        let mut thick = thicken::thicken(&grid, &field.values, grid.h);
        let before = euler::topology(&grid, &thick.values);
        reopen_holes(&grid, &stats.points, stats.spacing, radius, &mut thick.values, &Progress::new()).unwrap();
        let after = euler::topology(&grid, &thick.values);
        ((before.genus, before.components), (after.genus, after.components))
    }

    #[test]
    fn a_walled_hole_the_closing_filled_reopens() {
        // 6,000 points: spacing about 0.03, so the hole of radius 0.1 is about 3 spacings
        // wide in radius, as narrow as the sampling's largest gaps at this density; a
        // closing of radius 0.16 fills it.
        let points = sampled(plate(0.1), 6_000, 7);
        let (before, after) = reopened(&points, 0.16);
        assert_eq!(before, (0, 1), "the closing fills the hole");
        assert_eq!(after, (1, 1), "its wall shows it: reopened");
    }

    #[test]
    fn a_plate_without_a_hole_and_a_solid_rod_get_no_tunnel() {
        let points = sampled(plate(0.0), 6_000, 7);
        assert_eq!(reopened(&points, 0.16), ((0, 1), (0, 1)));
        // A capped rod of radius 0.1: from its axis the points look like a hole's wall
        // (normals in a ring, points on every side), but the outside lies behind them.
        let rod = |p: Vec3| ((p.y * p.y + p.z * p.z).sqrt() - 0.1).max(p.x.abs() - 0.8);
        let points = sampled(rod, 4_000, 3);
        assert_eq!(reopened(&points, 0.16), ((0, 1), (0, 1)));
    }

    #[test]
    fn a_cancel_stops_the_hole_test() {
        let points = sampled(plate(0.1), 6_000, 7);
        let stats = cloud::analyse(&points, &Progress::new()).unwrap();
        let radius = 0.16;
        let (grid, _) =
            Grid::fit_for_range(stats.bounds, auto_radius(stats.spacing, stats.noise), radius, 1 << 22).unwrap();
        let field = closing::close(&grid, &band_distance(&grid, &stats.points, radius), radius);
        let mut thick = thicken::thicken(&grid, &field.values, grid.h);
        let before = thick.values.clone();
        let cancelled = Progress::new();
        cancelled.cancel();
        let result = reopen_holes(&grid, &stats.points, stats.spacing, radius, &mut thick.values, &cancelled);
        assert!(matches!(result, Err(MeshError::Cancelled)), "{result:?}");
        assert_eq!(thick.values, before, "nothing carved after the cancel");
    }
}
