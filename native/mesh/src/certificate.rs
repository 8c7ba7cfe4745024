//! What "certified" means, once for the whole project: a mesh is certified when the exact
//! checker ([`crate::check`]) finds it a closed, consistently oriented 2-manifold with no
//! self-intersections, no degenerate or duplicate faces and no unwelded vertices, with at
//! least one face and positive (outward) volume, and, where the caller asks for it, a
//! given genus and number of shells.
//!
//! Every path that calls a result certified decides it here: the certified refinement
//! keeps its template's genus and shells ([`Certificate::keeping`]); the network's
//! reconstruction asks for one shell of any genus ([`Certificate::one_shell`]).
use serde::Serialize;

use crate::check::Report;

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
}

impl Certificate {
    /// Closed, oriented, intersection-free manifold of any genus and shell count.
    pub const CLOSED_MANIFOLD: Certificate = Certificate { genus: None, shells: None };

    /// ... and with exactly `topology`'s genus and shells (what a flow must keep).
    pub fn keeping(topology: Topology) -> Certificate {
        Certificate { genus: Some(topology.genus), shells: Some(topology.shells) }
    }

    /// ... and one shell, of any genus (what a single-object reconstruction must be).
    pub fn one_shell() -> Certificate {
        Certificate { genus: None, shells: Some(1) }
    }

    /// [`Certificate::CLOSED_MANIFOLD`], or [`Certificate::keeping`] the topology when given.
    pub fn expecting(topology: Option<Topology>) -> Certificate {
        topology.map_or(Certificate::CLOSED_MANIFOLD, Certificate::keeping)
    }

    /// Why `report` does not earn this certificate, one phrase per failed requirement;
    /// empty when it does. Contract: `report` comes from [`crate::check::check`] with
    /// self-intersections checked (with them off, none are seen, so none fail).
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

    /// Whether `report` earns this certificate.
    pub fn holds(&self, report: &Report) -> bool {
        self.failures(report).is_empty()
    }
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
}
