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
//! gaps, the ones that outlive the range are holes.
use std::collections::{BTreeMap, VecDeque};

use super::closing;
use super::cloud::CloudStats;
use super::distance;
use super::euler;
use super::grid::{Grid, NODES_PER_RADIUS};
use super::thicken::{self, Thickened};
use crate::error::{MeshError, Result};
use crate::progress::Progress;

/// The default ladder of closing radii, in spacings `d`. It starts just below the
/// sampling's largest empty discs (about 3.2 d at 2,500 points, 3.4 d at 10,000), where
/// most clouds still leak, and ends at 12 d (about the widest default closing of the
/// single-radius rule it replaced, `3 · (4 d + 2 σ)`). Measured on the training and
/// validation splits (78 closed one-shell shapes of known genus, 67 of them genus > 0,
/// clean 10,000 points and noisy 2,500): starting at 2.5 d changed nothing, at 4 d one
/// shape; 3 agreeing rungs beat 2 and 4 by one or two shapes (docs/cloud-template.md).
pub const LADDER_SPACINGS: [f32; 10] = [3.0, 3.5, 4.0, 4.5, 5.0, 6.0, 7.0, 8.0, 10.0, 12.0];
/// Rungs in a row that must agree on the genus for it to be the cloud's.
pub const STABLE_RUNGS: usize = 3;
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
    progress: &Progress,
) -> Result<Vec<RadiusSample>> {
    let mut samples = Vec::with_capacity(radii.len());
    for &radius in radii {
        progress.checkpoint()?;
        let field = closing::close(grid, distance, radius);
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

/// The default closing: the radius, the grid it runs on and its thickened field.
pub struct Chosen {
    pub grid: Grid,
    pub radius: f32,
    pub field: Thickened,
    pub rule: String,
    pub ladder: Vec<RadiusSample>,
    pub notes: Vec<String>,
}

/// The default closing radius of a cloud (see the module documentation): the smallest
/// rung of [`LADDER_SPACINGS`] `· d` that encloses a volume and whose genus the next
/// [`STABLE_RUNGS`]` − 1` rungs share; when no such run exists, the enclosing rung of the
/// most frequent genus (the smallest such). The grid is the one the old single-radius
/// rule `4 d + 2 σ` used ([`super::auto_radius`]), so the cost per rung is that of one
/// closing. Errors: no rung encloses (`NoClosedSurface`: a flat or open patch, or gaps
/// wider than the widest closing), or the chosen radius is over [`MAX_RADIUS_SHARE`] of
/// the cloud's size (`NoClosedSurface`: too few points for a surface).
pub fn choose_radius(stats: &CloudStats, max_nodes: usize, progress: &Progress) -> Result<Chosen> {
    let d = stats.spacing;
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
    let mut ladder: Vec<RadiusSample> = Vec::with_capacity(radii.len());
    let mut recent: VecDeque<Thickened> = VecDeque::with_capacity(STABLE_RUNGS);
    let mut deepest = 0.0f32;
    let mut decided: Option<(usize, Thickened)> = None;
    for &radius in &radii {
        progress.checkpoint()?;
        let field = closing::close(&grid, &distance, radius);
        deepest = deepest.max(field.max_depth);
        let closed = encloses(&field, &grid, super::LEAK_RATIO);
        let (topology, thick) = if closed {
            let thick = thicken::thicken(&grid, &field.values, grid.h);
            (euler::topology(&grid, &thick.values), Some(thick))
        } else {
            (euler::Topology { components: 0, genus: 0 }, None)
        };
        drop(field);
        ladder.push(RadiusSample { radius, encloses: closed, components: topology.components, genus: topology.genus });
        match thick {
            Some(thick) => {
                if recent.len() == STABLE_RUNGS {
                    recent.pop_front();
                }
                recent.push_back(thick);
            }
            None => recent.clear(),
        }
        if recent.len() == STABLE_RUNGS {
            let run = &ladder[ladder.len() - STABLE_RUNGS..];
            if run.iter().all(|s| s.genus == run[0].genus) {
                decided = recent.pop_front().map(|t| (ladder.len() - STABLE_RUNGS, t));
                break;
            }
        }
    }
    let (index, field, why) = match decided {
        Some((index, field)) => (index, field, format!("the first genus that {STABLE_RUNGS} radii in a row agree on")),
        None => {
            let mut count: BTreeMap<i64, usize> = BTreeMap::new();
            for s in ladder.iter().filter(|s| s.encloses) {
                *count.entry(s.genus).or_default() += 1;
            }
            let Some(&most) = count.values().max() else {
                return Err(MeshError::NoClosedSurface(format!(
                    "the points enclose no volume (closed with radii up to {:.4}, the deepest inside point is {:.4} deep, \
                     under one voxel {:.4}): a flat or open patch, or gaps wider than the widest default closing",
                    radii[radii.len() - 1],
                    deepest.max(0.0),
                    grid.h
                )));
            };
            let index = ladder.iter().position(|s| s.encloses && count[&s.genus] == most).unwrap_or(0);
            let field = closing::close(&grid, &distance, radii[index]);
            let thick = thicken::thicken(&grid, &field.values, grid.h);
            (index, thick, format!("no {STABLE_RUNGS} radii in a row agreed; the most frequent genus"))
        }
    };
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
        "{:.1} x spacing {d:.4}: {why} (genus by radius: {})",
        radius / d,
        ladder
            .iter()
            .map(|s| if s.encloses { format!("{:.1}d {}", s.radius / d, s.genus) } else { format!("{:.1}d open", s.radius / d) })
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(Chosen { grid, radius, field, rule, ladder, notes })
}
