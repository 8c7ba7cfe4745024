//! A coarse closed template from a point cloud: one closed, outward-oriented,
//! self-intersection-free 2-manifold shell per object, with the genus the points
//! support, evenly sized triangles and about `target_faces` faces. It is the start of
//! the certified refinement, which keeps its topology.
//!
//! Stages ([`cloud_template`]):
//! 1. [`cloud`]: merge repeats, drop outliers, measure spacing `d` and noise `σ`, reject
//!    clouds on a point, a line or a plane;
//! 2. closing radius `r`: half the user's `close_gaps`, or by default the smallest radius
//!    of a ladder (3 d to 12 d, quarter steps to 5 d) whose genus the next radii keep
//!    (read through a median of three rungs, so one odd rung does not count) ([`persistence`]: the
//!    sampling's gaps close right after the closing stops leaking, real holes survive), or
//!    the first enclosing radius when the rungs from there to that one only lose tunnels
//!    ([`enclosure`]: narrow holes that close one by one), or gain tunnels from an agreeing
//!    start (parts that touch);
//!    each rung's genus is counted on the grid ([`euler`]) without a surface
//!    ([`support`], a test that carves out the fillings no point supports, is measured
//!    but not part of the default);
//! 3. [`grid`] with voxel from [`auto_radius`] (capped node count), [`distance`] to the
//!    points near them, [`closing`]: dilate by `r`, flood the outside, erode by an exact
//!    distance transform ([`edt`]): a field positive inside the closed shape;
//! 4. [`thicken`]: the erosion stops 3/4 voxel short so that thin parts survive, and pieces with no real volume are removed;
//!    [`tetra`]: the zero surface by marching tetrahedra, closed and manifold and
//!    intersection-free by construction; [`shells`] drops flat slivers and specks;
//! 5. [`remesh`]: isotropic remeshing to the face budget, each pass certified by the
//!    checker; a pass that breaks the promise is undone and redone with the failing
//!    region frozen, or remeshing stops at the last certified mesh (the report says so).
//!    The iso-surface itself is certified only when it is what is returned (checking
//!    its ~100k faces would take most of the time budget, and it is certified by
//!    construction).
//! The result always earns [`Certificate::TEMPLATE`] (closed, oriented, intersection-free,
//! every shell outward); when it cannot, no mesh is returned.
use std::collections::BTreeMap;
use std::time::Instant;

use serde::Serialize;

use crate::certificate::Certificate;
use crate::error::{MeshError, Result};
use crate::mesh::Mesh;
use crate::progress::Progress;
use crate::progress::ProgressSpan;
use crate::Vec3;

pub mod closing;
pub mod cloud;
pub mod distance;
pub mod edt;
pub mod enclosure;
pub mod euler;
pub mod grid;
pub mod holes;
pub mod persistence;
pub mod quality;
pub mod remesh;
pub mod shells;
pub mod support;
pub mod tetra;
pub mod thicken;
pub mod thin;

#[cfg(test)]
mod tests;

pub use quality::TriangleQuality;
pub use shells::ShellMeasure;

/// The voxel rule's closing radius in spacings (see [`auto_radius`]).
pub const CLOSE_SPACINGS: f32 = 4.0;
/// The voxel rule's growth per unit of noise.
pub const CLOSE_NOISES: f32 = 2.0;
/// Least inside volume, as a share of the volume within two voxels `h` of the points,
/// for the closing to count as closed: a ball of radius R has about R / 12h, a slab of
/// thickness t about t / 4h (so 0.25 at one voxel); the grid-scale pockets a leaking
/// closing leaves inside its layer are far below.
pub const LEAK_RATIO: f64 = 0.05;
/// Default grid node cap: 2^22 nodes (about 160 across a cube), about 60 MB of fields
/// at peak. A finer grid gives the iso-surface millions of faces that the remeshing to
/// a few thousand must then undo: 2^24 nodes made a 2,000,000-point cloud's template
/// take 56 s (33 s of it remeshing), at a load of 15 on this 2-core machine.
pub const MAX_GRID_NODES: usize = 1 << 22;
/// Default face budget of the whole template.
pub const TARGET_FACES: usize = 5_000;

#[derive(Clone, Debug)]
pub struct TemplateOptions {
    /// "Close gaps up to" this width, in the cloud's units: gaps and holes narrower are
    /// bridged, wider ones stay open (the closing radius is half of it). `None`: from the
    /// cloud's spacing and noise.
    pub close_gaps: Option<f32>,
    /// Faces of the whole template (all shells together), about.
    pub target_faces: usize,
    /// Most grid nodes; a finer grid is coarsened to fit (and the closing widened).
    pub max_grid_nodes: usize,
}

impl Default for TemplateOptions {
    fn default() -> Self {
        TemplateOptions { close_gaps: None, target_faces: TARGET_FACES, max_grid_nodes: MAX_GRID_NODES }
    }
}

/// How the template was made, in numbers and words.
#[derive(Clone, Debug, Default, Serialize)]
pub struct TemplateReport {
    pub input_points: usize,
    pub duplicates_merged: usize,
    pub outliers_dropped: usize,
    /// Median nearest-neighbour distance of the kept points.
    pub spacing: f32,
    /// Median local plane-fit residual.
    pub noise: f32,
    /// Closing radius used; gaps narrower than about twice it are bridged.
    pub closing_radius: f32,
    /// Where the radius came from.
    pub closing_radius_rule: String,
    /// With the default radius: the closing's topology at each radius tried (see
    /// [`persistence`]).
    pub radius_ladder: Vec<persistence::RadiusSample>,
    pub grid: [usize; 3],
    pub voxel: f32,
    /// Shells kept, and the measures of each.
    pub shells: usize,
    pub shell_measures: Vec<ShellMeasure>,
    /// Sum of the shells' genera.
    pub genus: i64,
    /// Why shells of the iso-surface were dropped.
    pub dropped_shells: Vec<String>,
    pub iso_faces: usize,
    pub faces: usize,
    pub vertices: usize,
    /// Which stage the returned mesh comes from ("remeshed", or the last certified one).
    pub stage: String,
    pub quality: TriangleQuality,
    /// Anything the user should know (a widened closing, an undone remeshing pass).
    pub notes: Vec<String>,
    pub timings_ms: BTreeMap<String, f64>,
}

/// The template and its report.
#[derive(Clone, Debug)]
pub struct CloudTemplate {
    pub mesh: Mesh,
    pub report: TemplateReport,
}

/// Builds the template of `points` (see the module documentation). Errors: a non-finite
/// coordinate (`Invalid`), a bad option (`Invalid`), points that bound no volume
/// (`NoClosedSurface`, saying why), a cancel (`Cancelled`). The returned mesh earns
/// [`Certificate::TEMPLATE`]. Progress goes from 0 to 1 of the whole bar.
pub fn cloud_template(points: &[Vec3], options: &TemplateOptions, progress: &Progress) -> Result<CloudTemplate> {
    cloud_template_within(points, options, ProgressSpan::whole(progress))
}

/// [`cloud_template`] as one part of a longer job: progress goes from the start to the end
/// of `span` and never past it, so the caller's bar stays one monotone bar.
pub fn cloud_template_within(points: &[Vec3], options: &TemplateOptions, span: ProgressSpan<'_>) -> Result<CloudTemplate> {
    let progress = span.progress;
    if let Some(gap) = options.close_gaps {
        if !(gap > 0.0) || !gap.is_finite() {
            return Err(MeshError::Invalid(format!("close_gaps must be a positive width, not {gap}")));
        }
    }
    if options.target_faces < 4 {
        return Err(MeshError::Invalid(format!("target_faces {} is below 4", options.target_faces)));
    }
    let mut report = TemplateReport { input_points: points.len(), ..Default::default() };
    let mut timer = Timer::new();

    let stats = cloud::analyse(points, progress)?;
    timer.lap(&mut report, "cloud");
    span.set(0.1);
    report.duplicates_merged = stats.duplicates;
    report.outliers_dropped = stats.outliers;
    report.spacing = stats.spacing;
    report.noise = stats.noise;

    let (grid, radius, thick) = match options.close_gaps {
        Some(gap) => {
            let (grid, radius) = grid::Grid::fit(stats.bounds, gap / 2.0, options.max_grid_nodes)?;
            progress.checkpoint()?;
            let distance = distance::band_distance(&grid, &stats.points, radius);
            progress.checkpoint()?;
            let field = closing::close(&grid, &distance, radius);
            drop(distance);
            if !persistence::encloses(&field, &grid, LEAK_RATIO) {
                return Err(MeshError::NoClosedSurface(format!(
                    "the points enclose no volume (closed with radius {radius:.4}, the deepest inside point is {:.4} deep, \
                     under one voxel {:.4}): a flat or open patch, or gaps wider than close_gaps",
                    field.max_depth.max(0.0),
                    grid.h
                )));
            }
            if radius > gap / 2.0 * 1.0001 {
                report.notes.push(format!(
                    "closing radius widened from {:.4} to {radius:.4}: a finer grid than {:?} would exceed {} nodes",
                    gap / 2.0,
                    grid.dims,
                    options.max_grid_nodes
                ));
            }
            report.closing_radius_rule = format!("close_gaps {gap} / 2");
            let thick = thicken::thicken(&grid, &field.values, grid.h);
            (grid, radius, thick)
        }
        None => {
            let mut chosen = persistence::choose_radius(&stats, options.max_grid_nodes, progress)?;
            // Holes the closing filled whose sampled walls the points show ([`holes`]).
            let reopened =
                holes::reopen_holes(&chosen.grid, &stats.points, stats.spacing, chosen.radius, &mut chosen.field.values, progress)?;
            if reopened.reopened > 0 {
                report.notes.push(format!("{} holes reopened (walled passages the closing filled)", reopened.reopened));
            }
            report.notes.extend(chosen.notes);
            report.closing_radius_rule = chosen.rule;
            report.radius_ladder = chosen.ladder;
            (chosen.grid, chosen.radius, chosen.field)
        }
    };
    report.closing_radius = radius;
    report.grid = grid.dims;
    report.voxel = grid.h;
    timer.lap(&mut report, "closing");
    span.set(0.3);

    if thick.pieces_without_volume > 0 {
        report.dropped_shells.push(format!(
            "{} pieces without volume (thinner than a voxel everywhere: flat or open patches)",
            thick.pieces_without_volume
        ));
    }
    let iso = tetra::extract(&grid, &thick.values);
    drop(thick);
    timer.lap(&mut report, "iso_surface");
    let (labels, measures) = shells::measure(&iso);
    let largest = measures.iter().map(|s| s.area).fold(0.0, f64::max);
    let mut keep = vec![true; measures.len()];
    for (s, k) in measures.iter().zip(&mut keep) {
        if let Some(why) = shells::drop_reason(s, largest, grid.h, stats.spacing) {
            report.dropped_shells.push(why);
            *k = false;
        }
    }
    if !keep.iter().any(|&k| k) {
        return Err(MeshError::NoClosedSurface(format!(
            "every closed piece was too thin or too small to be an object ({})",
            report.dropped_shells.first().cloned().unwrap_or_default()
        )));
    }
    let iso = shells::keep_shells(&iso, &labels, &keep);
    report.iso_faces = iso.triangles.len();
    timer.lap(&mut report, "shells");
    span.set(0.5);
    progress.checkpoint()?;

    let target_length = remesh::target_edge_length(&iso, options.target_faces);
    let outcome = remesh::remesh(&iso, target_length, options.target_faces, span)?;
    report.notes.extend(outcome.notes);
    report.stage = outcome.stage;
    let mesh = outcome.mesh;
    timer.lap(&mut report, "remesh");
    if outcome.is_iso {
        // Every remeshing pass failed: the iso-surface (certified by construction) is
        // returned, so it is the one that must pass the checker now.
        if let Err(failure) = Certificate::TEMPLATE.judge(&mesh, progress)? {
            return Err(MeshError::Invalid(format!(
                "the iso-surface failed certification ({}); no template returned",
                failure.reasons.join(", ")
            )));
        }
        timer.lap(&mut report, "certify_iso");
    }

    let (_, measures) = shells::measure(&mesh);
    report.shells = measures.len();
    report.genus = measures.iter().map(|s| s.genus).sum();
    report.shell_measures = measures;
    report.faces = mesh.triangles.len();
    report.vertices = mesh.positions.len();
    report.quality = quality::triangle_quality(&mesh);
    span.set(1.0);
    Ok(CloudTemplate { mesh, report })
}

/// The radius the default grid's voxel is made for: `CLOSE_SPACINGS · spacing +
/// CLOSE_NOISES · noise`, voxel `h = min(r / 2, size / 64)`. It was the default closing
/// radius itself (widened while the inside leaked) before the radius came from the
/// ladder of [`persistence`]; the grid stays the one it sized, so the template costs about
/// what it did per closing. (A uniform random sample of n points leaves empty discs of
/// radius up to about `2·sqrt(ln n / π)·d`: 3.2 d at 2,500 points, 3.4 d at 10,000.)
pub fn auto_radius(spacing: f32, noise: f32) -> f32 {
    CLOSE_SPACINGS * spacing + CLOSE_NOISES * noise
}

/// Wall time per stage, into the report.
struct Timer {
    last: Instant,
}

impl Timer {
    fn new() -> Self {
        Timer { last: Instant::now() }
    }

    fn lap(&mut self, report: &mut TemplateReport, stage: &str) {
        let now = Instant::now();
        report.timings_ms.insert(stage.to_string(), (now - self.last).as_secs_f64() * 1e3);
        self.last = now;
    }
}
