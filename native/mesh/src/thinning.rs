//! Thinning of very large clouds: one real input point per cell of a voxel grid, so that
//! a 2,000,000-point scan costs the reconstruction about what a few hundred thousand
//! points cost, with the same shape.
//!
//! Why it loses little the reconstruction could use: the template's grid is capped
//! ([`crate::wrap::MAX_GRID_NODES`], about 160 nodes across) and the flow pulls a mesh
//! of a few thousand faces; neither resolves detail much finer than 100,000 evenly
//! spread points hold, while the template's iso-surface (and so its remeshing, the
//! costliest stage) grows with the point count, as the voxel follows the spacing.
//! Measured on 2,000,000-point clouds of the test split's stone lantern and fork
//! (`bench/surface/RESULTS.md`): thinned to 30k / 60k / 100k points, Chamfer to the
//! full cloud 0.083 / 0.068 / 0.065 and 0.011 / 0.007 / 0.005 (×10³, unit sphere),
//! against 0.065 and 0.005 unthinned, at a quarter of the CPU time. Why a grid and not a random subset: a random
//! subset keeps the sampling's clumps and holes (empty discs of a few spacings, which
//! the closing must bridge), a grid keeps at most one point per cell and so spreads the
//! kept points evenly; it is also deterministic and independent of the point order.
//!
//! Which point represents a cell: the input point nearest the mean of the cell's points,
//! not the mean itself. A mean would average the scan's noise away and move points off
//! the sampled surface on curved parts; a real point keeps the noise amplitude (so the
//! template's noise estimate and closing radius stay what the scan's are), and an
//! isolated outlier stays one isolated point (so the outlier rule still sees it, as one
//! point instead of many).
//!
//! The cell size is searched for, not guessed: the count of occupied cells of a surface
//! scales as `1 / cell²`, so a few passes of `cell ← cell · sqrt(count / target)` land
//! within [`ACCEPT`] of the target count.
use rayon::prelude::*;
use serde::Serialize;

use crate::Vec3;

/// Least number of points a thinned cloud keeps (see the module documentation); below
/// the flow's own cap ([`crate::refine::target::MAX_TARGET_POINTS`]), so a thinned cloud
/// is never subsampled again.
pub const THINNED_POINTS: usize = 100_000;
/// Points kept per face of the result's budget, when that is more than [`THINNED_POINTS`].
pub const POINTS_PER_FACE: usize = 20;

/// How many points a reconstruction with a budget of `faces` faces thins its cloud to:
/// `max(THINNED_POINTS, POINTS_PER_FACE · faces)`.
pub fn thinned_points(faces: usize) -> usize {
    THINNED_POINTS.max(POINTS_PER_FACE.saturating_mul(faces))
}
/// A cell size is accepted once it keeps between `ACCEPT · target` and `target` points.
pub const ACCEPT: f64 = 0.8;
/// Passes of the cell-size search at most (each sorts the cells of every point once).
const SEARCH_PASSES: usize = 8;

/// What thinning did, for the report.
#[derive(Debug, Clone, Serialize)]
pub struct ThinningReport {
    pub input_points: usize,
    pub kept_points: usize,
    /// Edge of the grid's cubic cells, in the cloud's units.
    pub cell: f32,
    pub seconds: f64,
}

/// A thinned cloud and its report.
#[derive(Debug, Clone)]
pub struct Thinned {
    pub points: Vec<Vec3>,
    pub report: ThinningReport,
}

/// At most `target` of `points`, one per occupied cell of a cubic grid (see the module
/// documentation), or `None` when there are `target` points or fewer (the caller then
/// uses the cloud as it is, so small clouds give bit-identical results with and without
/// this stage). Contract: every coordinate is finite (callers validate first). The result
/// depends on the set of points (up to the rounding of a cell's mean, which sums the
/// cell's points in input order), not on the thread count.
pub fn thin(points: &[Vec3], target: usize) -> Option<Thinned> {
    if points.len() <= target || target == 0 {
        return None;
    }
    let start = std::time::Instant::now();
    let (lo, hi) = points.par_iter().fold(
        || (Vec3::INFINITY, Vec3::NEG_INFINITY),
        |(lo, hi), &p| (lo.min(p), hi.max(p)),
    ).reduce(|| (Vec3::INFINITY, Vec3::NEG_INFINITY), |a, b| (a.0.min(b.0), a.1.max(b.1)));
    let extent = (hi - lo).max_element();
    if !(extent > 0.0) {
        return None;
    }
    // First guess: a surface filling the bounding box's faces about evenly holds
    // `area / cell²` cells; the search corrects it.
    let e = hi - lo;
    let area = 2.0 * (e.x * e.y + e.y * e.z + e.z * e.x).max(extent * extent * 1e-6);
    let mut cell = (area / target as f32).sqrt().max(extent / (1 << 20) as f32);
    let mut best: Option<(f32, Vec<(u64, u32)>)> = None;
    for _ in 0..SEARCH_PASSES {
        let keyed = cell_keys(points, lo, cell);
        let count = count_runs(&keyed);
        if count <= target {
            let done = count as f64 >= ACCEPT * target as f64;
            let better = best.as_ref().is_none_or(|(c, _)| cell < *c);
            if better {
                best = Some((cell, keyed));
            }
            if done {
                break;
            }
        }
        // Occupied cells of a surface scale as 1/cell²; aim a little under the target.
        let aim = 0.9 * target as f64;
        let factor = ((count as f64 / aim).sqrt() as f32).clamp(0.5, 2.0);
        cell *= if count > target { factor.max(1.02) } else { factor.min(0.98) };
        // Never search below the finest cell a key can hold, nor a cell that keeps
        // fewer points than a coarser one already found (the search only refines).
        cell = cell.max(extent / (1 << 20) as f32);
        if let Some((c, _)) = &best {
            if cell >= *c {
                break;
            }
        }
    }
    let (cell, keyed) = match best {
        Some(found) => found,
        None => {
            // No pass kept few enough points (a cloud far from a surface, a volume of
            // points): double the cell until it does.
            let mut cell = cell;
            loop {
                let keyed = cell_keys(points, lo, cell);
                if count_runs(&keyed) <= target {
                    break (cell, keyed);
                }
                cell *= 2.0;
            }
        }
    };
    let kept = representatives(points, &keyed);
    Some(Thinned {
        report: ThinningReport {
            input_points: points.len(),
            kept_points: kept.len(),
            cell,
            seconds: start.elapsed().as_secs_f64(),
        },
        points: kept,
    })
}

/// Each point's cell key (21 bits per axis, cells of edge `cell` from `lo`) beside its
/// index, sorted by key then index.
fn cell_keys(points: &[Vec3], lo: Vec3, cell: f32) -> Vec<(u64, u32)> {
    let limit = ((1u64 << 21) - 1) as f32;
    let mut keyed: Vec<(u64, u32)> = points
        .par_iter()
        .enumerate()
        .map(|(i, &p)| {
            let c = ((p - lo) / cell).floor().clamp(Vec3::ZERO, Vec3::splat(limit));
            let key = ((c.x as u64) << 42) | ((c.y as u64) << 21) | c.z as u64;
            (key, i as u32)
        })
        .collect();
    keyed.par_sort_unstable();
    keyed
}

/// Number of distinct keys in a sorted list.
fn count_runs(keyed: &[(u64, u32)]) -> usize {
    if keyed.is_empty() {
        return 0;
    }
    1 + keyed.par_windows(2).filter(|w| w[0].0 != w[1].0).count()
}

/// Per run of equal keys, the point nearest the run's mean (the smaller coordinates on
/// ties), in key order.
fn representatives(points: &[Vec3], keyed: &[(u64, u32)]) -> Vec<Vec3> {
    let mut starts: Vec<usize> = Vec::with_capacity(keyed.len() / 4);
    for i in 0..keyed.len() {
        if i == 0 || keyed[i].0 != keyed[i - 1].0 {
            starts.push(i);
        }
    }
    starts.push(keyed.len());
    starts
        .par_windows(2)
        .map(|w| {
            let run = &keyed[w[0]..w[1]];
            let mean = run.iter().map(|&(_, i)| points[i as usize].as_dvec3()).sum::<glam::DVec3>() / run.len() as f64;
            // Ties (a cell of two points has its mean midway) go to the smaller
            // coordinates, so that the choice does not depend on the input order.
            let rank = |p: Vec3| ((p.as_dvec3() - mean).length_squared(), p.to_array().map(|c| (c + 0.0).to_bits()));
            run.iter()
                .map(|&(_, i)| points[i as usize])
                .min_by(|&p, &q| rank(p).partial_cmp(&rank(q)).expect("finite coordinates"))
                .expect("a run is never empty")
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    fn sphere(n: usize, seed: u64) -> Vec<Vec3> {
        let mut rng = SplitMix64::new(seed);
        (0..n)
            .map(|_| loop {
                let p = Vec3::new(rng.symmetric(1.0), rng.symmetric(1.0), rng.symmetric(1.0));
                if p.length() > 0.1 && p.length() <= 1.0 {
                    break p.normalize() * 2.0;
                }
            })
            .collect()
    }

    #[test]
    fn small_clouds_are_left_alone() {
        assert!(thin(&sphere(1000, 1), 1000).is_none());
        assert!(thin(&sphere(10, 1), 1000).is_none());
    }

    #[test]
    fn a_dense_sphere_keeps_near_the_target_of_its_own_points_spread_evenly() {
        let points = sphere(400_000, 2);
        let thinned = thin(&points, 20_000).expect("thinned");
        let kept = thinned.points.len();
        assert!(kept <= 20_000 && kept as f64 >= ACCEPT * 20_000.0, "{kept} kept");
        assert_eq!(thinned.report.kept_points, kept);
        // Every kept point is an input point, and no two share a cell.
        let set: std::collections::HashSet<[u32; 3]> =
            points.iter().map(|p| p.to_array().map(f32::to_bits)).collect();
        assert!(thinned.points.iter().all(|p| set.contains(&p.to_array().map(f32::to_bits))));
        let lo = points.iter().fold(Vec3::INFINITY, |a, &p| a.min(p));
        let cells: std::collections::HashSet<[i64; 3]> = thinned
            .points
            .iter()
            .map(|p| ((*p - lo) / thinned.report.cell).floor().to_array().map(|c| c as i64))
            .collect();
        assert_eq!(cells.len(), kept);
        // Evenly spread: every input point has a kept point within two cell diagonals.
        let tree = crate::kdtree::KdTree::new(&thinned.points).unwrap();
        let reach = 2.0 * 3f32.sqrt() * thinned.report.cell;
        let worst = points.iter().step_by(97).map(|&p| tree.nearest(p).unwrap().1.sqrt()).fold(0.0, f32::max);
        assert!(worst <= reach, "an input point is {worst} from the thinned cloud (cell {})", thinned.report.cell);
    }

    #[test]
    fn the_result_does_not_depend_on_the_input_order_or_threads() {
        let points = sphere(60_000, 3);
        let mut reversed = points.clone();
        reversed.reverse();
        let a = thin(&points, 5_000).unwrap();
        let b = thin(&reversed, 5_000).unwrap();
        let key = |v: &Vec<Vec3>| {
            let mut k: Vec<[u32; 3]> = v.iter().map(|p| p.to_array().map(f32::to_bits)).collect();
            k.sort_unstable();
            k
        };
        assert_eq!(a.report.cell, b.report.cell);
        let (ka, kb) = (key(&a.points), key(&b.points));
        let sa: std::collections::HashSet<_> = ka.iter().collect();
        let diff = kb.iter().filter(|k| !sa.contains(k)).count();
        assert_eq!((ka.len(), kb.len(), diff), (ka.len(), ka.len(), 0));
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let c = pool.install(|| thin(&points, 5_000).unwrap());
        assert_eq!(a.points, c.points);
    }

    #[test]
    fn a_far_outlier_stays_one_isolated_point() {
        let mut points = sphere(100_000, 4);
        points.extend(std::iter::repeat_n(Vec3::new(40.0, 0.0, 0.0), 50));
        let thinned = thin(&points, 10_000).unwrap();
        let far = thinned.points.iter().filter(|p| p.x > 30.0).count();
        assert_eq!(far, 1);
    }
}
