//! [`CertifiedFlow`]: the state of a refinement, which only ever holds a certified mesh.
//! Every step is tried on a copy; an iterate the checker rejects is dropped and the last
//! certified one stays.
use glam::Vec3;

use crate::certificate::{topology_of, Certificate, Failure, Topology};
use crate::check::Report;
use crate::error::{MeshError, Result};
use crate::mesh::Mesh;
use crate::progress::Progress;

#[derive(Debug, Clone)]
pub struct CertifiedFlow {
    mesh: Mesh,
    report: Report,
    topology: Topology,
    /// Positions tried by the last rejected step, reused to avoid an allocation per try.
    trial: Vec<Vec3>,
}

/// What happened to one tried step.
#[derive(Debug, Clone, PartialEq)]
pub enum StepOutcome {
    Accepted,
    /// The iterate failed the certificate; the flow kept its previous mesh. `faces` are the
    /// faces the checker blamed (self-intersecting, degenerate).
    Rejected { reasons: Vec<String>, faces: Vec<u32> },
}

impl CertifiedFlow {
    /// Starts a flow at `template`, which must itself be certified (closed, manifold,
    /// oriented outward, no self-intersections): otherwise an `Invalid` error lists why.
    /// Its genus and shell count are the topology every later iterate must keep. A cancel
    /// of `progress` during the check is `Err(Cancelled)`.
    pub fn new(template: Mesh, progress: &Progress) -> Result<CertifiedFlow> {
        let report = match Certificate::CLOSED_MANIFOLD.judge(&template, progress)? {
            Ok(report) => report,
            Err(failure) => {
                return Err(MeshError::Invalid(format!(
                    "the template is not a closed, outward-oriented, self-intersection-free manifold: {}",
                    failure.reasons.join(", ")
                )))
            }
        };
        let topology = topology_of(&report);
        let trial = template.positions.clone();
        Ok(CertifiedFlow { mesh: template, report, topology, trial })
    }

    pub fn mesh(&self) -> &Mesh {
        &self.mesh
    }

    /// The checker's report on [`Self::mesh`].
    pub fn report(&self) -> &Report {
        &self.report
    }

    pub fn topology(&self) -> Topology {
        self.topology
    }

    pub fn into_parts(self) -> (Mesh, Report) {
        (self.mesh, self.report)
    }

    /// Tries `x <- x + h · displacement` (one vector per vertex). The new iterate replaces
    /// the current mesh only when it is certified with the same genus and shells; otherwise
    /// nothing changes and the reasons come back. A displacement of the wrong length or
    /// with a non-finite entry is an `Invalid` error; a cancel of `progress` during the
    /// check is `Err(Cancelled)`, and the flow keeps its certified mesh then too.
    pub fn try_step(&mut self, displacement: &[Vec3], h: f32, progress: &Progress) -> Result<StepOutcome> {
        if displacement.len() != self.mesh.vertex_count() {
            return Err(MeshError::Invalid(format!(
                "{} displacements for {} vertices",
                displacement.len(),
                self.mesh.vertex_count()
            )));
        }
        self.trial.clear();
        self.trial.extend(self.mesh.positions.iter().zip(displacement).map(|(&p, &d)| p + h * d));
        if let Some(i) = self.trial.iter().position(|p| !p.is_finite()) {
            return Err(MeshError::Invalid(format!("the step moves vertex {i} to a non-finite position")));
        }
        std::mem::swap(&mut self.mesh.positions, &mut self.trial);
        match Certificate::keeping(self.topology).judge(&self.mesh, progress) {
            Ok(Ok(report)) => {
                self.report = report;
                self.mesh.normals = None;
                Ok(StepOutcome::Accepted)
            }
            Ok(Err(Failure { reasons, faces })) => {
                std::mem::swap(&mut self.mesh.positions, &mut self.trial);
                Ok(StepOutcome::Rejected { reasons, faces })
            }
            Err(e) => {
                std::mem::swap(&mut self.mesh.positions, &mut self.trial);
                Err(e)
            }
        }
    }

    /// Returns to `positions` of an earlier certified iterate of this flow (same vertex
    /// count), with its report. Contract: the caller took both from this flow.
    pub(crate) fn restore(&mut self, positions: Vec<Vec3>, report: Report) {
        debug_assert_eq!(positions.len(), self.mesh.vertex_count());
        self.mesh.positions = positions;
        self.report = report;
    }
}
