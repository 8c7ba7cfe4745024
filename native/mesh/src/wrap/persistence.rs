//! The closing radius chosen from the cloud's own topology: the genus of the closed
//! shape as a function of the radius (a persistence view).
//!
//! A closing of radius `r` bridges every gap narrower than about `2r`. Gaps come in two
//! kinds: the sampling's own (random empty discs, a few spacings `d` wide, widened by
//! noise) and the shape's holes (a mug's handle, a plate's holes). As `r` grows from the
//! sampling scale, the first close soon after the closing stops leaking; the second
//! survive over a range of radii well above it. So the template closes the cloud at a
//! ladder of radii on one grid, counts the genus of each closed shape exactly and
//! cheaply ([`super::euler`]), and takes the smallest radius whose genus then stays the
//! same over a wide enough range: tunnels that die right after the sampling scale are
//! gaps, the ones that outlive the range are holes. [`choose_radius_with`] can first carve
//! out of each rung's closing the fillings no point supports ([`super::support`], not
//! the default).
use std::collections::BTreeMap;

use super::closing;
use super::cloud::CloudStats;
use super::distance;
use super::enclosure;
use super::euler;
use super::grid::{Grid, NODES_PER_RADIUS};
use super::support::{self, SupportRule};
use super::thicken::{self, Thickened};
use super::thin;
use crate::error::{MeshError, Result};
use crate::progress::Progress;

/// The default ladder of closing radii, in spacings `d`: quarter steps from 3 d to 5 d,
/// where the sampling's gaps close and holes a few spacings wide still stand, then
/// coarser to 12 d. It starts just below the sampling's largest empty discs (about
/// 3.2 d at 2,500 points, 3.4 d at 10,000), where most clouds still leak, and ends at
/// 12 d (about the widest default closing of the single-radius rule it replaced,
/// `3 · (4 d + 2 σ)`). Measured on the training and validation splits (78 closed
/// one-shell shapes of known genus, 67 of them genus > 0, clean 10,000 points and noisy
/// 2,500; docs/cloud-template.md): right genus on 68/78 clean and 65/78 noisy with
/// [`MEDIAN_FILTERED`] runs of [`STABLE_RUNGS`] (noisy genus > 0: 59/67, was 56),
/// against 67 and 64 with half steps (3, 3.5, .., 5 d) and raw runs.
pub const LADDER_SPACINGS: [f32; 14] = [3.0, 3.25, 3.5, 3.75, 4.0, 4.25, 4.5, 4.75, 5.0, 6.0, 7.0, 8.0, 10.0, 12.0];
/// Rungs in a row that must agree on the (filtered) genus for it to be the cloud's.
pub const STABLE_RUNGS: usize = 3;
/// Whether the run test reads the genus curve through a median of three neighbouring
/// enclosing rungs, so that one odd rung (knot strands touching, a pore at one radius:
/// the stone lantern's 7, 9, 7) does not break a run.
pub const MEDIAN_FILTERED: bool = true;
/// Largest default closing radius, as a share of the cloud's largest extent, that still
/// describes the points' surface: beyond it the shape would be the closing's balls, not
/// the points (a handful of points closes into a blob).
pub const MAX_RADIUS_SHARE: f32 = 0.25;

/// One rung of the ladder.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RadiusSample {
    pub radius: f32,
    /// Whether the closing bounds a volume at this radius (no leak; see [`encloses`]).
    pub encloses: bool,
    pub components: usize,
    pub genus: i64,
}

/// Least inside volume, as a share of the volume within two voxels of the points, for a
/// closing to count as closed (see `super::LEAK_RATIO`).
pub fn encloses(field: &closing::ClosedField, grid: &Grid, leak_ratio: f64) -> bool {
    field.inside_nodes > 0 && field.max_depth >= grid.h && field.inside_nodes as f64 >= leak_ratio * field.band_nodes as f64
}

/// The closing's topology at each of `radii` on `grid` (whose margin must hold the
/// widest) from band distances `distance` reaching the widest. The topology is that of
/// the field the template would extract at that radius (the closing, thickened, pieces
/// without volume removed). Every rung is computed: for studying the rule.
pub fn genus_curve(
    grid: &Grid,
    distance: &[f32],
    radii: &[f32],
    leak_ratio: f64,
    support: Option<support::Support>,
    progress: &Progress,
) -> Result<Vec<RadiusSample>> {
    let mut samples = Vec::with_capacity(radii.len());
    for &radius in radii {
        progress.checkpoint()?;
        let field = supported_closing(grid, distance, radius, support);
        let closed = encloses(&field, grid, leak_ratio);
        let topology = if closed {
            let thick = thicken::thicken(grid, &field.values, grid.h);
            euler::topology(grid, &thick.values)
        } else {
            euler::Topology { components: 0, genus: 0 }
        };
        samples.push(RadiusSample { radius, encloses: closed, components: topology.components, genus: topology.genus });
    }
    Ok(samples)
}

/// The closing of radius `radius` with its unsupported fillings carved out when `tau`
/// is given ([`support::carve_unsupported`], judged on the field thickened as the
/// template will be; `inside_nodes` and `max_depth` are those of the carved field).
pub fn supported_closing(
    grid: &Grid,
    distance: &[f32],
    radius: f32,
    support: Option<support::Support>,
) -> closing::ClosedField {
    let mut field = closing::close(grid, distance, radius);
    if let Some(s) = support {
        let grow = thicken::THICKEN_VOXELS * grid.h;
        if support::carve_unsupported(grid, distance, &mut field.values, radius, s.tau, grow, s.plugs_only) > 0 {
            field.inside_nodes = field.values.iter().filter(|&&f| f > 0.0).count();
            field.max_depth = field.values.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        }
    }
    field
}

/// The default closing: the radius, the grid it runs on and its thickened field.
pub struct Chosen {
    pub grid: Grid,
    pub radius: f32,
    pub field: Thickened,
    pub rule: String,
    pub ladder: Vec<RadiusSample>,
    pub notes: Vec<String>,
}

/// The default closing radius of a cloud (see the module documentation): the first run
/// of [`STABLE_RUNGS`] enclosing rungs of [`LADDER_SPACINGS`] `· d` that agree on their
/// number of pieces and genus (median-filtered, [`filtered_genus`]), at its first rung of that genus; when no
/// such run exists, the enclosing rung of the
/// most frequent genus (the smallest such). The grid is the one the old single-radius
/// rule `4 d + 2 σ` used ([`super::auto_radius`]), so the cost per rung is that of one
/// closing. Errors: no rung encloses (`NoClosedSurface`: a flat or open patch, or gaps
/// wider than the widest closing), or the chosen radius is over [`MAX_RADIUS_SHARE`] of
/// the cloud's size (`NoClosedSurface`: too few points for a surface).
/// Then [`enclosure::first_enclosing_rung`] may move the choice down to the rung where the
/// closing first enclosed (holes that close one by one right after the sampling's gaps),
/// and [`enclosure::unbridged_rung`] when the run has more tunnels than an agreeing start
/// (parts that touch as the radius grows).
/// The raw closings' genus curve is read: the support test ([`super::support`]) is not
/// part of the default (measured in docs/cloud-template.md: it gained one clean shape of
/// 78 and no noisy one, and can hollow a thin tube or widen its radius).
pub fn choose_radius(stats: &CloudStats, max_nodes: usize, progress: &Progress) -> Result<Chosen> {
    choose_radius_with(stats, max_nodes, None, progress)
}

/// [`choose_radius`] with the support test `support` (`None`: the default, the raw
/// closings' genus curve), for measuring the test (`examples/genus_sweep.rs`).
pub fn choose_radius_with(
    stats: &CloudStats,
    max_nodes: usize,
    support: Option<SupportRule>,
    progress: &Progress,
) -> Result<Chosen> {
    let d = stats.spacing;
    let tau = support.map(|s| s.at(d, stats.noise));
    let voxel_radius = super::auto_radius(d, stats.noise);
    let mut radii: Vec<f32> = LADDER_SPACINGS.iter().map(|s| s * d).collect();
    let widest = radii[radii.len() - 1];
    let (grid, usable) = Grid::fit_for_range(stats.bounds, voxel_radius, widest, max_nodes)?;
    let mut notes = Vec::new();
    if usable > voxel_radius * 1.0001 {
        // A capped grid: closings finer than two voxels cannot be represented on it.
        let floor = NODES_PER_RADIUS * grid.h;
        radii.retain(|&r| r >= floor);
        if radii.is_empty() {
            radii = LADDER_SPACINGS.iter().map(|s| s / LADDER_SPACINGS[0] * floor).collect();
        }
        notes.push(format!(
            "closing radius widened to at least {floor:.4} (narrower rungs skipped): a finer grid than {:?} would exceed {max_nodes} nodes",
            grid.dims
        ));
    }
    let distance = distance::band_distance(&grid, &stats.points, radii[radii.len() - 1]);
    let (mut ladder, mut decided, deepest) = read_ladder(&grid, &distance, &radii, tau, None, progress)?;
    // Thin solids (`super::thin`): no rung encloses a voxel-deep volume, but the points
    // have a thickness and the closing is deep enough somewhere for a thin part: the
    // ladder again, with the volume rule at that depth.
    let mut thin_depth = None;
    let mut not_thin = None;
    if !ladder.iter().any(|s| s.encloses) {
        not_thin = thin::not_thin_solid(stats, deepest, grid.h);
        if not_thin.is_none() {
            let depth = thin::THIN_DEPTH_VOXELS * grid.h;
            (ladder, decided, _) = read_ladder(&grid, &distance, &radii, tau, Some(depth), progress)?;
            thin_depth = Some(depth);
            notes.push(format!(
                "read as a thin solid (no closing encloses a voxel-deep volume; the deepest is {deepest:.4}, voxel {:.4}): \
                 the template is the closing grown by {:.4}, its parts at least {depth:.4} deep kept",
                grid.h,
                thicken::THICKEN_VOXELS * grid.h
            ));
        }
    }
    let (index, why) = match decided {
        Some(index) => (
            index,
            if MEDIAN_FILTERED {
                format!("the first genus that {STABLE_RUNGS} radii in a row agree on, each read as the median of it and its neighbours")
            } else {
                format!("the first genus that {STABLE_RUNGS} radii in a row agree on")
            },
        ),
        None => {
            let mut count: BTreeMap<i64, usize> = BTreeMap::new();
            for s in ladder.iter().filter(|s| s.encloses) {
                *count.entry(s.genus).or_default() += 1;
            }
            let Some(&most) = count.values().max() else {
                return Err(MeshError::NoClosedSurface(format!(
                    "the points enclose no volume (closed with radii up to {:.4}, the deepest inside point is {:.4} deep, \
                     under one voxel {:.4}; {}): a flat or open patch, or gaps wider than the widest default closing",
                    radii[radii.len() - 1],
                    deepest.max(0.0),
                    grid.h,
                    not_thin.unwrap_or_else(|| "not even as a thin solid".into())
                )));
            };
            let index = ladder.iter().position(|s| s.encloses && count[&s.genus] == most).unwrap_or(0);
            (index, format!("no {STABLE_RUNGS} radii in a row agreed; the most frequent genus"))
        }
    };
    // The first-enclosing-rung rules ([`enclosure`]) were measured on the default ladder
    // only, so a thin solid's ladder keeps the run test's choice.
    let (index, why) = if thin_depth.is_some() {
        (index, why)
    } else {
        // Holes that close one by one right after the closing stops leaking.
        let (index, why) = match enclosure::first_enclosing_rung(&ladder, index) {
            early if early != index => (
                early,
                format!(
                    "the first enclosing radius: it and the next agree, and the radii up to {:.2} x spacing ({why}) only close tunnels",
                    ladder[index].radius / d
                ),
            ),
            _ => (index, why),
        };
        // Tunnels born as the radius grows are parts that touch, not holes.
        match enclosure::unbridged_rung(&ladder, index) {
            early if early != index => (
                early,
                format!(
                    "the first enclosing radius: it and the next agree on genus {}, the {} tunnels at {:.2} x spacing ({why}) are parts that touch",
                    ladder[early].genus,
                    ladder[index].genus,
                    ladder[index].radius / d
                ),
            ),
            _ => (index, why),
        }
    };
    // The chosen rung's field again (one closing; cheaper than keeping a field per rung).
    let field = thicken::thicken(
        &grid,
        &supported_closing(&grid, &distance, radii[index], tau).values,
        thin_depth.unwrap_or(grid.h),
    );
    let radius = radii[index];
    let extent = (stats.bounds.1 - stats.bounds.0).max_element();
    if radius > MAX_RADIUS_SHARE * extent {
        return Err(MeshError::NoClosedSurface(format!(
            "{} points are too sparse for a closed surface: closing them takes a radius of {radius:.4}, over {:.0}% \
             of the cloud's size {extent:.4}, so the shape would be made by the closing, not by the points \
             (give more points, or set close_gaps)",
            stats.points.len(),
            MAX_RADIUS_SHARE * 100.0
        )));
    }
    let rule = format!(
        "{:.1} x spacing {d:.4}: {why}{} (genus by radius: {})",
        radius / d,
        if thin_depth.is_some() { ", as a thin solid" } else { "" },
        ladder
            .iter()
            .map(|s| if s.encloses { format!("{:.1}d {}", s.radius / d, s.genus) } else { format!("{:.1}d open", s.radius / d) })
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(Chosen { grid, radius, field, rule, ladder, notes })
}

/// The ladder's rungs `radii` on `grid`, computed in order until [`stable_run`] decides:
/// the rungs computed, the decided rung, and the deepest inside point of any rung's
/// closing. `thin`: `None` for the default enclosing test ([`encloses`]) and volume rule
/// (a voxel deep); `Some(depth)` for a thin solid ([`super::thin`]): a rung encloses when
/// its closing is `depth` deep somewhere and the thickened pieces that deep are at least
/// [`super::LEAK_RATIO`] of the nodes near the points, and the volume rule keeps pieces
/// `depth` deep.
fn read_ladder(
    grid: &Grid,
    distance: &[f32],
    radii: &[f32],
    tau: Option<support::Support>,
    thin: Option<f32>,
    progress: &Progress,
) -> Result<(Vec<RadiusSample>, Option<usize>, f32)> {
    let mut ladder: Vec<RadiusSample> = Vec::with_capacity(radii.len());
    let mut deepest = 0.0f32;
    let mut decided: Option<usize> = None;
    for (k, &radius) in radii.iter().enumerate() {
        progress.checkpoint()?;
        let field = supported_closing(grid, distance, radius, tau);
        deepest = deepest.max(field.max_depth);
        let (closed, topology) = match thin {
            None if encloses(&field, grid, super::LEAK_RATIO) => {
                let thick = thicken::thicken(grid, &field.values, grid.h);
                (true, euler::topology(grid, &thick.values))
            }
            Some(depth) if field.max_depth >= depth => {
                let thick = thicken::thicken(grid, &field.values, depth);
                let inside = thick.values.iter().filter(|&&f| f > 0.0).count();
                if inside as f64 >= super::LEAK_RATIO * field.band_nodes as f64 {
                    (true, euler::topology(grid, &thick.values))
                } else {
                    (false, euler::Topology { components: 0, genus: 0 })
                }
            }
            _ => (false, euler::Topology { components: 0, genus: 0 }),
        };
        drop(field);
        ladder.push(RadiusSample { radius, encloses: closed, components: topology.components, genus: topology.genus });
        // The filtered value of rung k - 1 is final now that rung k is known (and that of
        // the last rung once it is computed).
        if k >= 1 {
            decided = stable_run(&ladder, k - 1);
        }
        if decided.is_none() && k + 1 == radii.len() {
            decided = stable_run(&ladder, k);
        }
        if decided.is_some() {
            break;
        }
    }
    Ok((ladder, decided, deepest))
}

/// The genus of enclosing rung `i` as the run test reads it: with [`MEDIAN_FILTERED`],
/// the median of rungs `i - 1`, `i`, `i + 1` when all three exist (`i + 1 < len`) and
/// enclose, else rung `i`'s own. `None` when rung `i` does not enclose.
fn filtered_genus(ladder: &[RadiusSample], i: usize) -> Option<i64> {
    let s = &ladder[i];
    if !s.encloses {
        return None;
    }
    if MEDIAN_FILTERED && i >= 1 && i + 1 < ladder.len() && ladder[i - 1].encloses && ladder[i + 1].encloses {
        let mut w = [ladder[i - 1].genus, s.genus, ladder[i + 1].genus];
        w.sort_unstable();
        return Some(w[1]);
    }
    Some(s.genus)
}

/// Whether the [`STABLE_RUNGS`] rungs ending at `last` all enclose and agree on their
/// number of pieces and their filtered genus ([`filtered_genus`]), all but one of them
/// with that genus unfiltered too (read on `ladder` as computed so far: the caller
/// passes `last` only once its neighbour above is known or it is the ladder's top). The
/// answer is the run's first rung whose own genus is the run's (one exists: a median of
/// three is one of them), so the field extracted there has the genus reported.
fn stable_run(ladder: &[RadiusSample], last: usize) -> Option<usize> {
    if last + 1 < STABLE_RUNGS {
        return None;
    }
    let first = last + 1 - STABLE_RUNGS;
    let genus = filtered_genus(ladder, first)?;
    for i in first + 1..=last {
        // The same number of pieces too: a rung where one of several objects still leaks
        // counts one piece fewer and is not the cloud's topology.
        if filtered_genus(ladder, i)? != genus || ladder[i].components != ladder[first].components {
            return None;
        }
    }
    // Most rungs of the run must have that genus themselves: medians of a noisy stretch
    // (the stone lantern's 23, 9, 7, 17, 9 at 3-4 d) can agree on a genus that only
    // one rung has.
    if (first..=last).filter(|&j| ladder[j].genus == genus).count() + 1 < STABLE_RUNGS {
        return None;
    }
    (first..=last).find(|&j| ladder[j].genus == genus)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A ladder at radii 3, 4, 5, ... with one piece per rung; `None` is a rung that leaks.
    pub(crate) fn ladder(genus: &[Option<i64>]) -> Vec<RadiusSample> {
        genus
            .iter()
            .enumerate()
            .map(|(i, g)| RadiusSample { radius: 3.0 + i as f32, encloses: g.is_some(), components: 1, genus: g.unwrap_or(0) })
            .collect()
    }

    fn first_run(l: &[RadiusSample]) -> Option<usize> {
        (0..l.len()).find_map(|k| stable_run(&l[..(k + 2).min(l.len())], k))
    }

    #[test]
    fn one_odd_rung_does_not_break_a_run() {
        // The stone lantern's curve: genus 7 with one rung of 9 between, then its openings close.
        let l = ladder(&[None, Some(7), Some(9), Some(7), Some(0), Some(0), Some(0)]);
        assert_eq!(first_run(&l), Some(1));
        // Its curve on quarter steps: medians of the noisy start agree on 9, which only
        // one rung has; the run of 7 after it is the answer.
        let l = ladder(&[Some(23), Some(9), Some(7), Some(17), Some(9), Some(7), Some(7), Some(7), Some(0)]);
        assert_eq!(first_run(&l), Some(5));
        // Two odd rungs in a row are a genus of their own, not an outlier.
        let l = ladder(&[None, Some(7), Some(9), Some(9), Some(9), Some(0), Some(0)]);
        assert_eq!(l[first_run(&l).unwrap()].genus, 9);
    }

    #[test]
    fn an_open_rung_breaks_a_run_and_pieces_must_agree() {
        let l = ladder(&[Some(1), Some(1), None, Some(1), Some(1), Some(1)]);
        assert_eq!(first_run(&l), Some(3));
        let mut l = ladder(&[Some(0), Some(0), Some(0), Some(0)]);
        l[0].components = 1;
        for s in &mut l[1..] {
            s.components = 2;
        }
        assert_eq!(first_run(&l), Some(1));
    }
}
