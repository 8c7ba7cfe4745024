//! Certified refinement: a closed template carried onto a point cloud by a flow.
//!
//! Each step moves every vertex by `h · d(x)`, where `d` is the field of [`field`]
//! (attraction to the cloud both ways, smoothed over the surface, plus tangential
//! relaxation). The step length respects `h · Lip(d) ≤ κ < 1` over the mesh edges: then
//! `x ↦ x + h·d` shrinks no edge by more than a factor `1 − κ` and cannot turn a triangle
//! over, which is what makes a flow of space a diffeomorphism. The field lives on the
//! vertices, not on all of space, so two distant parts of the surface could still be moved
//! into each other; that is why every iterate goes through the exact checker
//! ([`CertifiedFlow::try_step`]). A rejected step is retried with the field damped around
//! the faces the checker blamed (so the rest of the surface keeps moving while the parts
//! about to collide wait), and the refinement stops when every retry fails. The answer is the certified iterate with the lowest fit energy, never an
//! uncertified one.
use std::time::Instant;

use glam::Vec3;
use serde::Serialize;

use crate::check::Report;
use crate::error::{MeshError, Result};
use crate::mesh::Mesh;
pub use crate::progress::ProgressSpan;
use crate::progress::Progress;
use crate::rings::VertexRings;

pub mod field;
pub mod flow;
pub mod target;
#[cfg(test)]
pub(crate) mod tests;

pub use crate::certificate::Topology;
pub use field::FieldParams;
pub use flow::{CertifiedFlow, StepOutcome};
pub use target::TargetCloud;

#[derive(Debug, Clone)]
pub struct RefineOptions {
    /// Steps tried at most.
    pub iterations: usize,
    pub field: FieldParams,
    /// κ: each step satisfies `h · Lip(d) ≤ κ`; must be in (0, 1).
    pub contraction: f32,
    /// Longest step `h` (a fraction of the field), for damping.
    pub max_step: f32,
    /// Retries, with the field damped around the blamed faces, after a rejected step
    /// before the refinement stops.
    pub retries: u32,
    /// Stop after this many steps without a 0.5% gain in fit energy.
    pub patience: usize,
    /// Stop after this many seconds (checked between steps).
    pub time_budget: Option<f64>,
}

impl Default for RefineOptions {
    fn default() -> Self {
        RefineOptions {
            iterations: 40,
            field: FieldParams { smoothing_passes: 2, relaxation: 0.3 },
            contraction: 0.5,
            max_step: 0.8,
            retries: 3,
            patience: 6,
            time_budget: None,
        }
    }
}

/// Why a refinement stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    Iterations,
    Converged,
    TimeBudget,
    /// Every retry of a step failed the certificate.
    Rejected,
}

#[derive(Debug, Clone, Serialize)]
pub struct RefineReport {
    pub steps_accepted: usize,
    /// Tried iterates that failed the certificate (each retry counts).
    pub steps_rejected: usize,
    /// Reasons of the last rejection, if any.
    pub last_rejection: Vec<String>,
    /// Fit energy (vertex-based Chamfer-L2, squared world units) of the start and the answer.
    pub energy_start: f64,
    pub energy_end: f64,
    pub stopped_by: StopReason,
    pub seconds: f64,
}

/// Runs up to `options.iterations` certified steps of the flow toward `cloud`, leaving in
/// `flow` the certified iterate with the lowest fit energy. Progress advances over `span`
/// each step; a cancel request ends it with `MeshError::Cancelled` (the flow then holds a
/// certified iterate still). Errors: options out of range, named.
pub fn refine_flow(
    flow: &mut CertifiedFlow,
    cloud: &TargetCloud,
    options: &RefineOptions,
    span: ProgressSpan<'_>,
) -> Result<RefineReport> {
    if !(options.contraction > 0.0 && options.contraction < 1.0) {
        return Err(MeshError::Invalid(format!("contraction must be in (0, 1), got {}", options.contraction)));
    }
    if !(options.max_step > 0.0 && options.max_step <= 1.0) {
        return Err(MeshError::Invalid(format!("max_step must be in (0, 1], got {}", options.max_step)));
    }
    let start = Instant::now();
    let rings = VertexRings::of(flow.mesh());
    let mut best: Option<(f64, Vec<Vec3>, Report)> = None;
    let mut energy_start = f64::NAN;
    let (mut accepted, mut rejected, mut last_rejection) = (0usize, 0usize, Vec::new());
    let mut since_gain = 0usize;
    let mut stopped_by = StopReason::Iterations;
    // Per-vertex factor on the field: cut around the faces a rejected step blamed (so the
    // rest of the surface keeps moving), regrown by each accepted step.
    let mut damping = vec![1.0f32; flow.mesh().vertex_count()];
    for iteration in 0..=options.iterations {
        span.checkpoint()?;
        span.set(iteration as f32 / (options.iterations + 1) as f32);
        let field = field::evaluate(flow.mesh(), &rings, cloud, options.field);
        if iteration == 0 {
            energy_start = field.energy;
        }
        match &best {
            Some((e, _, _)) if field.energy >= *e * 0.995 => since_gain += 1,
            _ => since_gain = 0,
        }
        if best.as_ref().is_none_or(|(e, _, _)| field.energy < *e) {
            best = Some((field.energy, flow.mesh().positions.clone(), flow.report().clone()));
        }
        if iteration == options.iterations {
            break;
        }
        if since_gain >= options.patience {
            stopped_by = StopReason::Converged;
            break;
        }
        if options.time_budget.is_some_and(|t| start.elapsed().as_secs_f64() >= t) {
            stopped_by = StopReason::TimeBudget;
            break;
        }
        // Damp the field where earlier steps were rejected, then bound the step by its
        // Lipschitz constant.
        let mut displacement: Vec<Vec3> = field.displacement.iter().zip(&damping).map(|(&d, &w)| d * w).collect();
        let mut moved = false;
        for _ in 0..=options.retries {
            let lip = field::lipschitz(&flow.mesh().positions, &displacement, &rings);
            let h = if lip > 0.0 { options.max_step.min(options.contraction / lip) } else { options.max_step };
            match flow.try_step(&displacement, h, span.progress)? {
                StepOutcome::Accepted => {
                    accepted += 1;
                    moved = true;
                    damping.iter_mut().for_each(|w| *w = (*w * 1.5).min(1.0));
                    break;
                }
                StepOutcome::Rejected { reasons, faces } => {
                    rejected += 1;
                    last_rejection = reasons;
                    damp_around(&flow.mesh().triangles, &faces, &rings, &mut damping);
                    displacement = field.displacement.iter().zip(&damping).map(|(&d, &w)| d * w).collect();
                }
            }
        }
        if !moved {
            stopped_by = StopReason::Rejected;
            break;
        }
    }
    span.set(1.0);
    let (energy_end, positions, report) = best.expect("the loop evaluates the start");
    flow.restore(positions, report);
    Ok(RefineReport {
        steps_accepted: accepted,
        steps_rejected: rejected,
        last_rejection,
        energy_start,
        energy_end,
        stopped_by,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// Cuts the damping factor to a fifth on the corners of `faces` and their one-rings.
fn damp_around(triangles: &[[u32; 3]], faces: &[u32], rings: &VertexRings, damping: &mut [f32]) {
    for &f in faces {
        for &v in &triangles[f as usize] {
            damping[v as usize] *= 0.2;
            for &u in rings.of_vertex(v as usize) {
                damping[u as usize] *= 0.5;
            }
        }
    }
}

/// A refined mesh: certified, with the template's vertex order, faces and topology.
#[derive(Debug, Clone)]
pub struct Refined {
    pub mesh: Mesh,
    pub check: Report,
    pub report: RefineReport,
}

/// Carries `template` (certified first: an `Invalid` error says why not) onto `points`
/// with one [`refine_flow`] run. The result always passes the certificate with the
/// template's genus and shell count.
pub fn refine(template: Mesh, points: &[Vec3], options: &RefineOptions, progress: &Progress) -> Result<Refined> {
    let cloud = TargetCloud::new(points, 0)?;
    let mut flow = CertifiedFlow::new(template, progress)?;
    let report = refine_flow(&mut flow, &cloud, options, ProgressSpan::whole(progress))?;
    let (mesh, check) = flow.into_parts();
    Ok(Refined { mesh, check, report })
}
