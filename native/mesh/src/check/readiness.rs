//! The soft-body-ready verdict. Blender's soft body solver needs one welded, closed,
//! manifold, consistently outward-oriented shell without self-intersections or
//! zero-area faces (an unwelded soup collapses, docs/blender.md §1);
//! each failed condition gets its own reason an artist can act on.
use super::Report;

/// Blender 5.0 soft body cost per vertex and frame, measured on the project machine.
pub const SIMULATION_MS_PER_VERTEX_FRAME: f64 = 0.18;

pub fn simulation_ms_per_frame(vertices: usize) -> f64 {
    SIMULATION_MS_PER_VERTEX_FRAME * vertices as f64
}

/// `(ready, reasons)`; `ready` is true exactly when `reasons` is empty.
/// `self_intersections_checked` is false when the caller skipped that check, which
/// then cannot be vouched for.
pub fn verdict(report: &Report, self_intersections_checked: bool) -> (bool, Vec<String>) {
    let mut reasons = Vec::new();
    let mut fail = |bad: bool, reason: String| {
        if bad {
            reasons.push(reason);
        }
    };
    fail(report.faces == 0, "the mesh has no faces".into());
    fail(
        report.unwelded_vertices > 0,
        format!(
            "{} unwelded vertices (distinct vertices at identical positions): the soft body comes apart along the seams; weld them",
            report.unwelded_vertices
        ),
    );
    fail(report.shells > 1, format!("{} separate shells: the soft body must be one connected piece", report.shells));
    fail(report.boundary_edges > 0, format!("{} boundary edges: the mesh is not closed", report.boundary_edges));
    fail(report.non_manifold_edges > 0, format!("{} non-manifold edges (3 or more faces on one edge)", report.non_manifold_edges));
    fail(
        report.non_manifold_vertices > 0,
        format!("{} non-manifold vertices (faces around the vertex are not one fan)", report.non_manifold_vertices),
    );
    fail(
        report.inconsistent_edges > 0,
        format!("{} inconsistently oriented edges: some faces are flipped", report.inconsistent_edges),
    );
    fail(
        report.faces > 0 && report.volume <= 0.0,
        if report.volume < 0.0 {
            format!("negative volume {:.6}: the mesh is inside out (normals point inward)", report.volume)
        } else {
            "zero volume: the mesh encloses nothing".into()
        },
    );
    if self_intersections_checked {
        fail(
            report.self_intersecting_faces > 0,
            format!(
                "{} self-intersecting faces in {} pairs",
                report.self_intersecting_faces, report.self_intersecting_pairs
            ),
        );
    } else {
        fail(true, "self-intersections were not checked".into());
    }
    fail(report.degenerate_faces > 0, format!("{} degenerate (zero-area) faces", report.degenerate_faces));
    (reasons.is_empty(), reasons)
}
