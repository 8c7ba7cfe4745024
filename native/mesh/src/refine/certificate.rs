//! The certificate every refinement iterate must earn: the exact checker says the mesh is
//! one closed, consistently oriented 2-manifold per shell, with no self-intersections, no
//! degenerate or duplicate faces, outward orientation, and the template's genus and shell
//! count. A flow of space would keep all of that by itself; a discrete step only keeps it
//! when the step is small enough, so each iterate is checked rather than trusted. What
//! "certified" means is [`crate::certificate::Certificate`]; this module runs the checker
//! for it and names the faces to blame.
pub use crate::certificate::{topology_of, Topology};
use crate::certificate::Certificate;
use crate::check::{check, CheckOptions, Report};
use crate::error::Result;
use crate::mesh::Mesh;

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
    let why = Certificate::expecting(expected).failures(&report);
    if why.is_empty() {
        report.defects = Default::default();
        Ok(Ok(report))
    } else {
        Ok(Err((why, offending_faces(&report))))
    }
}
