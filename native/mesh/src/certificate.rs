//! What "certified" means, once for the whole project: a mesh is certified when the exact
//! checker ([`crate::check`]) finds it a closed, consistently oriented 2-manifold with no
//! self-intersections, no degenerate or duplicate faces and no unwelded vertices, with at
//! least one face and positive (outward) volume, and, where the caller asks for it, a
//! given genus and number of shells, or every shell outward on its own.
//!
//! Every path that calls a result certified decides it here: the cloud template asks for
//! every shell outward ([`Certificate::TEMPLATE`]: a template has no cavities); the
//! certified refinement keeps its template's genus and shells ([`Certificate::keeping`]);
//! the network's reconstruction asks for one shell of any genus
//! ([`Certificate::one_shell`]). [`Certificate::judge`] runs the checker for any of them,
//! with the caller's cancel, and names the faces to blame when the mesh fails.
use serde::Serialize;

use crate::check::{check_within, CheckOptions, Report};
use crate::error::Result;
use crate::mesh::Mesh;
use crate::progress::{Progress, ProgressSpan};

/// A genus and a number of shells.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Topology {
    pub genus: i64,
    pub shells: usize,
}

/// The certificate a mesh must earn: the closed-manifold promise of the module
/// documentation, plus the genus and shell count when they are given.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Certificate {
    /// The genus the mesh must have; `None`: any.
    pub genus: Option<i64>,
    /// The number of shells it must have; `None`: any.
    pub shells: Option<usize>,
    /// Every shell must enclose positive volume on its own (not only the whole mesh): no
    /// shell inside out, and so no cavity either. Needs the mesh, not only the report:
    /// only [`Certificate::judge`] decides it.
    pub every_shell_outward: bool,
}

/// Why a mesh failed [`Certificate::judge`].
#[derive(Debug, Clone, PartialEq)]
pub struct Failure {
    /// One phrase per failed requirement ([`Certificate::failures`]).
    pub reasons: Vec<String>,
    /// The faces to blame, sorted: self-intersecting, degenerate or duplicate faces, and
    /// the faces around a vertex of a boundary, non-manifold or inconsistently oriented
    /// edge, or of a non-manifold vertex. Empty when only a global requirement failed
    /// (volume, genus, shell count).
    pub faces: Vec<u32>,
}

impl Certificate {
    /// Closed, oriented, intersection-free manifold of any genus and shell count.
    pub const CLOSED_MANIFOLD: Certificate = Certificate { genus: None, shells: None, every_shell_outward: false };

    /// ... with every shell outward: what a template built from a cloud promises.
    pub const TEMPLATE: Certificate = Certificate { genus: None, shells: None, every_shell_outward: true };

    /// ... and with exactly `topology`'s genus and shells (what a flow must keep).
    pub fn keeping(topology: Topology) -> Certificate {
        Certificate { genus: Some(topology.genus), shells: Some(topology.shells), every_shell_outward: false }
    }

    /// ... and one shell, of any genus (what a single-object reconstruction must be).
    pub fn one_shell() -> Certificate {
        Certificate { genus: None, shells: Some(1), every_shell_outward: false }
    }

    /// [`Certificate::CLOSED_MANIFOLD`], or [`Certificate::keeping`] the topology when given.
    pub fn expecting(topology: Option<Topology>) -> Certificate {
        topology.map_or(Certificate::CLOSED_MANIFOLD, Certificate::keeping)
    }

    /// Why `report` does not earn this certificate, one phrase per failed requirement;
    /// empty when it does. Contract: `report` comes from [`crate::check::check`] with
    /// self-intersections checked (with them off, none are seen, so none fail).
    /// [`Certificate::every_shell_outward`] is not decided here (see [`Certificate::judge`]).
    pub fn failures(&self, report: &Report) -> Vec<String> {
        let mut why = Vec::new();
        let mut count = |n: usize, what: &str| {
            if n > 0 {
                why.push(format!("{n} {what}"));
            }
        };
        count(report.boundary_edges, "boundary edges");
        count(report.non_manifold_edges, "non-manifold edges");
        count(report.non_manifold_vertices, "non-manifold vertices");
        count(report.inconsistent_edges, "inconsistently oriented edges");
        count(report.self_intersecting_faces, "self-intersecting faces");
        count(report.degenerate_faces, "degenerate (zero-area) faces");
        count(report.duplicate_faces, "duplicate faces");
        count(report.unwelded_vertices, "unwelded vertices");
        if report.faces == 0 {
            why.push("no faces".into());
        }
        if !(report.volume > 0.0) {
            why.push(format!("volume {:.3e} is not positive: the mesh is inside out (faces point inward)", report.volume));
        }
        if let Some(genus) = self.genus {
            if report.genus != Some(genus) {
                why.push(format!("genus {:?} instead of {genus}", report.genus));
            }
        }
        if let Some(shells) = self.shells {
            if report.shells != shells {
                why.push(format!("{} shells instead of {shells}", report.shells));
            }
        }
        why
    }

    /// Whether `report` earns this certificate (see [`Certificate::failures`]).
    pub fn holds(&self, report: &Report) -> bool {
        self.failures(report).is_empty()
    }

    /// Runs the exact checker on `mesh` ([`certification_options`]) and decides every
    /// requirement: `Ok(Ok(report))` when it is certified (the report without its defect
    /// lists), `Ok(Err(failure))` when not. `progress` is the caller's cancel (its bar is
    /// left alone): a cancel stops the check within one BVH node pair or one vertex's fan
    /// and returns `Err(Cancelled)`. Other errors only for an invalid mesh (index out of
    /// range, non-finite coordinate).
    pub fn judge(&self, mesh: &Mesh, progress: &Progress) -> Result<std::result::Result<Report, Failure>> {
        let mut report = check_within(mesh, &certification_options(), ProgressSpan::cancel_only(progress))?;
        let mut reasons = self.failures(&report);
        if self.every_shell_outward && reasons.is_empty() {
            let inverted = crate::wrap::shells::measure(mesh).1.iter().filter(|s| s.volume <= 0.0).count();
            if inverted > 0 {
                reasons.push(format!("{inverted} shells inside out"));
            }
        }
        if reasons.is_empty() {
            report.defects = Default::default();
            Ok(Ok(report))
        } else {
            Ok(Err(Failure { reasons, faces: blamed_faces(mesh, &report) }))
        }
    }
}

/// The checker's options for certification: every check, with the offending indices (a
/// remeshing pass freezes around them, a flow damps its step there).
pub fn certification_options() -> CheckOptions {
    CheckOptions { degenerate_relative_area: 0.0, self_intersections: true, collect_indices: true, ..CheckOptions::default() }
}

/// [`Failure::faces`] of `report` (whose defect lists are collected) on `mesh`.
fn blamed_faces(mesh: &Mesh, report: &Report) -> Vec<u32> {
    let d = &report.defects;
    let mut faces: Vec<u32> =
        d.self_intersecting_faces.iter().chain(&d.degenerate_faces).chain(&d.duplicate_faces).copied().collect();
    let mut bad_vertex = vec![false; mesh.positions.len()];
    let edge_ends = d.non_manifold_edges.iter().chain(&d.inconsistent_edges).chain(&d.boundary_edges).flat_map(|e| *e);
    let mut any = false;
    for v in edge_ends.chain(d.non_manifold_vertices.iter().copied()) {
        bad_vertex[v as usize] = true;
        any = true;
    }
    if any {
        faces.extend(
            mesh.triangles.iter().enumerate().filter(|(_, t)| t.iter().any(|&v| bad_vertex[v as usize])).map(|(f, _)| f as u32),
        );
    }
    faces.sort_unstable();
    faces.dedup();
    faces
}

/// The topology a report describes (genus 0 when the checker could not compute one).
pub fn topology_of(report: &Report) -> Topology {
    Topology { genus: report.genus.unwrap_or(0), shells: report.shells }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::{check, CheckOptions};
    use crate::icosphere::icosphere;

    #[test]
    fn a_sphere_is_certified_and_its_topology_is_required_when_asked() {
        let sphere = icosphere(2).unwrap();
        let report = check(&sphere, &CheckOptions::default()).unwrap();
        assert!(Certificate::CLOSED_MANIFOLD.holds(&report));
        assert!(Certificate::one_shell().holds(&report));
        assert!(Certificate::keeping(topology_of(&report)).holds(&report));
        let wrong = Certificate::keeping(Topology { genus: 1, shells: 2 }).failures(&report);
        assert_eq!(wrong, vec!["genus Some(0) instead of 1".to_string(), "1 shells instead of 2".to_string()]);
    }

    #[test]
    fn an_inside_out_open_sphere_fails_with_each_reason() {
        let mut sphere = icosphere(2).unwrap();
        sphere.triangles.iter_mut().for_each(|t| t.swap(1, 2));
        sphere.triangles.pop();
        let report = check(&sphere, &CheckOptions::default()).unwrap();
        let why = Certificate::CLOSED_MANIFOLD.failures(&report);
        assert!(why.iter().any(|w| w == "3 boundary edges"), "{why:?}");
        assert!(why.iter().any(|w| w.contains("inside out")), "{why:?}");
    }

    #[test]
    fn judge_blames_the_faces_at_fault_and_stops_on_cancel() {
        let sphere = icosphere(2).unwrap();
        let progress = Progress::new();
        progress.set(0.25);
        assert!(Certificate::TEMPLATE.judge(&sphere, &progress).unwrap().is_ok());
        assert_eq!(progress.fraction(), 0.25, "certification leaves the caller's bar alone");
        // Two spheres, one of them inside out: outward in total, not shell by shell.
        let mut inner = sphere.clone();
        inner.positions.iter_mut().for_each(|p| *p = *p * 0.5 + crate::Vec3::X * 3.0);
        inner.triangles.iter_mut().for_each(|t| t.swap(1, 2));
        let offset = sphere.positions.len() as u32;
        let both = Mesh::new(
            sphere.positions.iter().chain(&inner.positions).copied().collect(),
            sphere.triangles.iter().copied().chain(inner.triangles.iter().map(|t| t.map(|v| v + offset))).collect(),
        );
        assert!(Certificate::CLOSED_MANIFOLD.judge(&both, &progress).unwrap().is_ok());
        let failure = Certificate::TEMPLATE.judge(&both, &progress).unwrap().unwrap_err();
        assert_eq!(failure.reasons, vec!["1 shells inside out".to_string()]);
        assert!(failure.faces.is_empty());
        // An open sphere: the faces around the hole are blamed.
        let mut open = sphere.clone();
        let hole = open.triangles.pop().unwrap();
        let failure = Certificate::CLOSED_MANIFOLD.judge(&open, &progress).unwrap().unwrap_err();
        let around: Vec<u32> =
            (0..open.triangles.len() as u32).filter(|&f| open.triangles[f as usize].iter().any(|v| hole.contains(v))).collect();
        assert_eq!(failure.faces, around);
        progress.cancel();
        assert!(matches!(Certificate::TEMPLATE.judge(&sphere, &progress), Err(crate::MeshError::Cancelled)));
    }
}
