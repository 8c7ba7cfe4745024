//! The default reconstruction: a point cloud in, a certified closed mesh of its shape out.
//!
//! [`reconstruct_surface`] picks a template by [`TopologyChoice`] — built from the cloud
//! (`Auto`: the genus and shells the points support, [`crate::wrap`]), the icosphere
//! (`Sphere`: genus 0, one vertex order, sphere UVs), or the caller's own closed mesh of
//! any genus (`Template`, checked first) — then refines it coarse to fine: a certified
//! flow ([`crate::refine`]) at each level, midpoint subdivision between levels, until the
//! face budget is met. Every stage's answer is certified; the result is the last stage's.
//! A subdivision that fails the checker ends the ladder there: the result is then the
//! coarser certified mesh, and [`SurfaceReport::subdivision_stopped`] says why.
//! Clouds of more than [`thinned_points`] (at least [`crate::thinning::THINNED_POINTS`]) points are first thinned to one real point per
//! voxel-grid cell ([`crate::thinning`]): the template and the flow then cost what a few
//! hundred thousand points cost, at the detail they can resolve.
use std::time::Instant;

use glam::Vec3;
use serde::Serialize;

use crate::check::Report;
use crate::error::{MeshError, Result};
use crate::icosphere::{icosphere, sphere_uv, MAX_LEVEL};
use crate::mesh::Mesh;
use crate::progress::Progress;
use crate::thinning::{thin, thinned_points, ThinningReport};
use crate::wrap::{cloud_template_within, TemplateOptions};
use crate::certificate::Certificate;
use crate::refine::{refine_flow, CertifiedFlow, FieldParams, ProgressSpan, RefineOptions, RefineReport, TargetCloud};

pub mod placement;
pub mod subdivide;
#[cfg(test)]
mod tests;

pub use crate::wrap::quality::{triangle_quality, TriangleQuality};

/// Default face budget of the result: the face count of the peers a user would otherwise
/// pick at their usual settings (screened Poisson depth 5 gives about 4,300-5,900 faces on the
/// evaluation's shapes), so that the default output is compared at an equal budget.
pub const DEFAULT_FACES: usize = 5_000;
/// Smallest and largest face budgets accepted.
pub const MIN_FACES: usize = 80;
pub const MAX_FACES: usize = 2_000_000;
/// Auto topology: the coarse template has at least this many faces before it is subdivided.
pub const AUTO_COARSEST: usize = 1500;
/// The extents of a cloud (its bounding box's longest side) reconstructed: squared distances
/// in single precision overflow past about 1e19 and underflow below about 1e-19, and then
/// spacing and closing radii come out as infinity or zero; far inside both ends, so that
/// sums of squares over a neighbourhood stay exact enough.
pub const MIN_EXTENT: f32 = 1e-9;
pub const MAX_EXTENT: f32 = 1e12;
/// Default wall-clock budget of all flow stages together, seconds.
pub const DEFAULT_TIME_BUDGET: f64 = 8.0;

/// Which topology the result has.
#[derive(Debug, Clone, Default)]
pub enum TopologyChoice {
    /// The genus and shells the cloud supports (a template built from the points).
    #[default]
    Auto,
    /// Genus 0 from the icosphere: every result shares one vertex order and sphere UVs.
    Sphere,
    /// The caller's closed, outward-oriented mesh, of any genus.
    Template(Mesh),
}

impl TopologyChoice {
    pub fn name(&self) -> &'static str {
        match self {
            TopologyChoice::Auto => "auto",
            TopologyChoice::Sphere => "sphere",
            TopologyChoice::Template(_) => "template",
        }
    }
}

#[derive(Debug, Clone)]
pub struct SurfaceOptions {
    pub topology: TopologyChoice,
    /// Face budget: the result has about this many faces (sphere: the nearest icosphere
    /// level; template: the subdivision nearest it from below).
    pub faces: usize,
    /// Auto only: close gaps up to this width (world units); `None` derives it from the
    /// cloud's spacing.
    pub close_gaps: Option<f32>,
    /// Seconds allowed for all flow stages together.
    pub time_budget: f64,
    pub seed: u64,
}

impl Default for SurfaceOptions {
    fn default() -> Self {
        SurfaceOptions {
            topology: TopologyChoice::Auto,
            faces: DEFAULT_FACES,
            close_gaps: None,
            time_budget: DEFAULT_TIME_BUDGET,
            seed: 0,
        }
    }
}

/// One coarse-to-fine level: its face count and what the flow did there.
#[derive(Debug, Clone, Serialize)]
pub struct Stage {
    pub faces: usize,
    pub flow: RefineReport,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct SurfaceTimings {
    /// Thinning of a large cloud (0 when the cloud was used as it is).
    pub thinning_ms: f64,
    pub template_ms: f64,
    pub refine_ms: f64,
    pub total_ms: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct SurfaceReport {
    /// "auto", "sphere" or "template".
    pub topology: &'static str,
    pub genus: i64,
    pub shells: usize,
    /// Why that genus came out, in words.
    pub genus_reason: String,
    pub vertices: usize,
    pub faces: usize,
    /// Always true: an uncertified result is never returned.
    pub certified: bool,
    /// Median spacing of the input points.
    pub spacing: f32,
    pub stages: Vec<Stage>,
    pub quality: TriangleQuality,
    pub timings: SurfaceTimings,
    /// The cloud template's own report (Auto only); its point counts, spacing and noise
    /// are those of the thinned cloud when the input was thinned.
    pub template: Option<serde_json::Value>,
    /// Points given, and how a cloud of more than [`thinned_points`] was thinned (`None`:
    /// every point was used).
    pub input_points: usize,
    pub thinning: Option<ThinningReport>,
    /// Why the result has fewer faces than its last stage asked for, when the subdivision
    /// into that stage could not be certified (`None`: every stage ran).
    pub subdivision_stopped: Option<String>,
}

/// A certified reconstruction.
#[derive(Debug, Clone)]
pub struct Surface {
    pub mesh: Mesh,
    /// Sphere topology only: the equirectangular UV of each vertex on the unit icosphere.
    pub uvs: Option<Vec<[f32; 2]>>,
    /// The checker's report on `mesh`.
    pub check: Report,
    pub report: SurfaceReport,
}

/// The next level of a certified flow: its mesh split 1-to-4 ([`subdivide::midpoint`]) as a
/// new flow, or, when the split fails the checker, `Ok(Err(why))` and the caller keeps the
/// flow it has. The split moves no surface, but its midpoints are rounded to f32: where two
/// sheets of the flowed mesh nearly touch (a thin wall flowed from a sphere), the split can
/// fail the exact checker. A cancel is `Err(Cancelled)`.
fn subdivide_certified(flow: &CertifiedFlow, progress: &Progress) -> Result<std::result::Result<CertifiedFlow, String>> {
    let faces = flow.mesh().face_count();
    match CertifiedFlow::new(subdivide::midpoint(flow.mesh()), progress) {
        Ok(finer) => Ok(Ok(finer)),
        Err(MeshError::Invalid(why)) => Ok(Err(format!(
            "kept the certified {faces}-face mesh: its subdivision to {} faces failed the checker ({why})",
            4 * faces
        ))),
        Err(other) => Err(other),
    }
}

/// The icosphere level whose face count (20·4^L) is nearest `faces` in ratio, within 1..=MAX_LEVEL.
pub fn sphere_level(faces: usize) -> u32 {
    (1..=MAX_LEVEL)
        .min_by(|&a, &b| {
            let ratio = |l: u32| ((20 * 4usize.pow(l)) as f64 / faces as f64).ln().abs();
            ratio(a).total_cmp(&ratio(b))
        })
        .expect("levels exist")
}

/// How many 1-to-4 subdivisions of `faces` stay nearest `budget` in ratio (at most 4).
fn subdivisions(faces: usize, budget: usize) -> u32 {
    (0..=4u32)
        .min_by(|&a, &b| {
            let ratio = |s: u32| ((faces * 4usize.pow(s)) as f64 / budget as f64).ln().abs();
            ratio(a).total_cmp(&ratio(b))
        })
        .expect("counts exist")
}

/// The flow options of stage `stage` of `stages`: the first stage moves farthest, so it
/// runs longest with the smoothest field; later ones only add detail.
fn stage_options(stage: usize, stages: usize, time_budget: f64) -> RefineOptions {
    let first = stage == 0;
    let share = if stages == 1 { 1.0 } else if first { 0.5 } else { 0.5 / (stages - 1) as f64 };
    RefineOptions {
        iterations: if first { 80 } else { 30 },
        field: FieldParams { smoothing_passes: if first { 4 } else { 1 }, relaxation: 0.3 },
        time_budget: Some(time_budget * share),
        ..RefineOptions::default()
    }
}

/// Reconstructs a certified closed mesh of `points` (world units, any extent in
/// [`MIN_EXTENT`, `MAX_EXTENT`]) as `options`
/// say. Progress goes from 0 to 1; a cancel request ends it with `MeshError::Cancelled`.
/// Errors, each naming the problem: no points or a non-finite one, a cloud whose extent is
/// outside [`MIN_EXTENT`, `MAX_EXTENT`], a face budget out of
/// [`MIN_FACES`, `MAX_FACES`], a template that is not a certified closed mesh, a cloud
/// that supports no closed surface (Auto), a non-positive time budget.
pub fn reconstruct_surface(points: &[Vec3], options: &SurfaceOptions, progress: &Progress) -> Result<Surface> {
    let start = Instant::now();
    if !(MIN_FACES..=MAX_FACES).contains(&options.faces) {
        return Err(MeshError::Invalid(format!(
            "a face budget of {} is outside {MIN_FACES}..={MAX_FACES}",
            options.faces
        )));
    }
    if !(options.time_budget > 0.0 && options.time_budget.is_finite()) {
        return Err(MeshError::Invalid(format!("the time budget must be positive, got {}", options.time_budget)));
    }
    if let Some(gap) = options.close_gaps {
        if !(gap >= 0.0 && gap.is_finite()) {
            return Err(MeshError::Invalid(format!("close_gaps must be 0 or more, got {gap}")));
        }
    }
    let span = ProgressSpan::whole(progress);
    if let Some(i) = points.iter().position(|p| !p.is_finite()) {
        return Err(MeshError::Invalid(format!("point {i} has a non-finite coordinate {:?}", points[i])));
    }
    let input_points = points.len();
    if !points.is_empty() {
        // Before thinning: its cell size is computed from the extent.
        let (lo, hi) = placement::bounds(points);
        let extent = (hi - lo).max_element();
        if extent <= 0.0 {
            return Err(MeshError::Invalid("all points coincide: there is no shape to reconstruct".into()));
        }
        if !(MIN_EXTENT..=MAX_EXTENT).contains(&extent) {
            return Err(MeshError::Invalid(format!(
                "the points span {extent:e} units, outside the {MIN_EXTENT:e} to {MAX_EXTENT:e} this reconstruction \
                 computes in single precision: scale the cloud first"
            )));
        }
    }
    let t = Instant::now();
    let thinned = thin(points, thinned_points(options.faces));
    let thinning_ms = if thinned.is_some() { t.elapsed().as_secs_f64() * 1e3 } else { 0.0 };
    let (points, thinning) = match &thinned {
        Some(t) => (t.points.as_slice(), Some(t.report.clone())),
        None => (points, None),
    };
    span.checkpoint()?;
    let cloud = TargetCloud::new(points, options.seed)?;
    let (lo, hi) = placement::bounds(cloud.points());
    span.checkpoint()?;

    // The template and how many subdivisions reach the budget.
    let t = Instant::now();
    let template_span = span.part(0.0, 0.15);
    let (template, levels, genus_reason, template_report, sphere_final_level) = match &options.topology {
        TopologyChoice::Sphere => {
            let level = sphere_level(options.faces);
            let first = level.saturating_sub(2).max(1);
            let mesh = placement::fit_box(&icosphere(first)?, lo, hi, 1.2);
            (mesh, level - first, "sphere topology was asked for: genus 0 from the icosphere".to_string(), None, Some(level))
        }
        TopologyChoice::Template(user) => {
            user.validate()?;
            if let Err(failure) = Certificate::CLOSED_MANIFOLD.judge(user, progress)? {
                return Err(MeshError::Invalid(format!(
                    "the template mesh is not closed, outward-oriented and free of self-intersections: {}",
                    failure.reasons.join(", ")
                )));
            }
            let mesh = placement::fit_box(user, lo, hi, 1.0);
            let levels = subdivisions(user.face_count(), options.faces);
            (mesh, levels, String::new(), None, None)
        }
        TopologyChoice::Auto => {
            // A coarse template and one subdivision when the budget allows a template of
            // at least AUTO_COARSEST faces: the coarse flow moves far at little cost.
            let (target_faces, levels) =
                if options.faces >= 4 * AUTO_COARSEST { (options.faces / 4, 1) } else { (options.faces, 0) };
            let template_options = TemplateOptions { close_gaps: options.close_gaps, target_faces, ..TemplateOptions::default() };
            let built = cloud_template_within(points, &template_options, template_span)?;
            let r = &built.report;
            let mut reason = format!(
                "the cloud's own topology: {} shell(s) of total genus {} after closing gaps narrower than about {:.4} ({})",
                r.shells,
                r.genus,
                2.0 * r.closing_radius,
                r.closing_radius_rule
            );
            if !r.dropped_shells.is_empty() {
                reason.push_str(&format!("; dropped: {}", r.dropped_shells.join("; ")));
            }
            let report = serde_json::to_value(r).ok();
            (built.mesh, levels, reason, report, None)
        }
    };
    let template_ms = t.elapsed().as_secs_f64() * 1e3;
    span.checkpoint()?;

    let t = Instant::now();
    let mut flow = CertifiedFlow::new(template, progress)?;
    let topology = flow.topology();
    let genus_reason = if genus_reason.is_empty() {
        format!("the given template has genus {} and {} shell(s); the flow keeps them", topology.genus, topology.shells)
    } else {
        genus_reason
    };
    let stages = levels as usize + 1;
    let mut reports = Vec::with_capacity(stages);
    let flow_span = span.part(0.15, 1.0);
    let mut subdivisions_done = 0u32;
    let mut subdivision_stopped = None;
    for stage in 0..stages {
        if stage > 0 {
            match subdivide_certified(&flow, progress)? {
                Ok(finer) => {
                    flow = finer;
                    subdivisions_done += 1;
                }
                Err(why) => {
                    subdivision_stopped = Some(why);
                    break;
                }
            }
        }
        let part = flow_span.part(stage as f32 / stages as f32, (stage + 1) as f32 / stages as f32);
        let mut stage_opts = stage_options(stage, stages, options.time_budget);
        let left = (options.time_budget - t.elapsed().as_secs_f64()).max(0.05);
        stage_opts.time_budget = stage_opts.time_budget.map(|share| share.min(left));
        let report = refine_flow(&mut flow, &cloud, &stage_opts, part)?;
        reports.push(Stage { faces: flow.mesh().face_count(), flow: report });
    }
    let refine_ms = t.elapsed().as_secs_f64() * 1e3;
    let (mesh, check) = flow.into_parts();
    // The icosphere level the result reached: the asked one less the subdivisions not made.
    let uvs = sphere_final_level
        .map(|level| level - (levels - subdivisions_done))
        .map(|level| icosphere(level).map(|s| s.positions.iter().map(|&p| sphere_uv(p)).collect()))
        .transpose()?;
    span.set(1.0);
    let report = SurfaceReport {
        topology: options.topology.name(),
        genus: topology.genus,
        shells: topology.shells,
        genus_reason,
        vertices: mesh.vertex_count(),
        faces: mesh.face_count(),
        certified: true,
        spacing: cloud.spacing(),
        stages: reports,
        quality: triangle_quality(&mesh),
        timings: SurfaceTimings { thinning_ms, template_ms, refine_ms, total_ms: start.elapsed().as_secs_f64() * 1e3 },
        template: template_report,
        input_points,
        thinning,
        subdivision_stopped,
    };
    Ok(Surface { mesh, uvs, check, report })
}
