//! The certificate every refinement iterate must earn: the exact checker says the mesh is
//! one closed, consistently oriented 2-manifold per shell, with no self-intersections, no
//! degenerate or duplicate faces, outward orientation, and the template's genus and shell
//! count. A flow of space would keep all of that by itself; a discrete step only keeps it
//! when the step is small enough, so each iterate is checked rather than trusted.
use crate::check::{check, CheckOptions, Report};
use crate::error::Result;
use crate::mesh::Mesh;

/// The topology a flow must keep: total genus and number of shells.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Topology {
    pub genus: i64,
    pub shells: usize,
}

/// The checker's options for certification: every check, with the offending indices (a
/// refinement damps the step around them).
pub fn certification_options() -> CheckOptions {
    CheckOptions { degenerate_relative_area: 0.0, self_intersections: true, collect_indices: true, ..CheckOptions::default() }
}

/// Faces the report blames: self-intersecting or degenerate.
pub fn offending_faces(report: &Report) -> Vec<u32> {
    let d = &report.defects;
    let mut faces: Vec<u32> =
        d.self_intersecting_faces.iter().chain(&d.degenerate_faces).copied().collect();
    faces.sort_unstable();
    faces.dedup();
    faces
}

/// Why `report` does not certify a mesh (empty when it does). With `expected`, the genus
/// and shell count must also match it.
pub fn failures(report: &Report, expected: Option<Topology>) -> Vec<String> {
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
    count(report.degenerate_faces, "degenerate faces");
    count(report.duplicate_faces, "duplicate faces");
    count(report.unwelded_vertices, "unwelded vertices");
    if report.faces == 0 {
        why.push("no faces".into());
    }
    if !(report.volume > 0.0) {
        why.push(format!("volume {:.3e} is not positive (faces point inward)", report.volume));
    }
    if let Some(expected) = expected {
        if report.genus != Some(expected.genus) {
            why.push(format!("genus {:?} instead of {}", report.genus, expected.genus));
        }
        if report.shells != expected.shells {
            why.push(format!("{} shells instead of {}", report.shells, expected.shells));
        }
    }
    why
}

/// Checks `mesh`; `Ok(Ok(report))` when it is certified, `Ok(Err(reasons))` when it is
/// not, `Err` only when the mesh is invalid (index out of range, non-finite coordinate).
pub fn certify(mesh: &Mesh, expected: Option<Topology>) -> Result<std::result::Result<Report, Vec<String>>> {
    Ok(certify_or_blame(mesh, expected)?.map_err(|(why, _)| why))
}

/// [`certify`], and on failure also the faces to blame ([`offending_faces`]).
pub fn certify_or_blame(
    mesh: &Mesh,
    expected: Option<Topology>,
) -> Result<std::result::Result<Report, (Vec<String>, Vec<u32>)>> {
    let mut report = check(mesh, &certification_options())?;
    let why = failures(&report, expected);
    if why.is_empty() {
        report.defects = Default::default();
        Ok(Ok(report))
    } else {
        Ok(Err((why, offending_faces(&report))))
    }
}

/// The topology a certified report describes.
pub fn topology_of(report: &Report) -> Topology {
    Topology { genus: report.genus.unwrap_or(0), shells: report.shells }
}
