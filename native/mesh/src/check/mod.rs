//! The manifold and soft-body-readiness checker.
//!
//! [`check`] runs every check on a mesh exactly as it arrived (nothing is welded
//! first) and returns a [`Report`] with counts, the paper's metrics, a soft-body
//! verdict with reasons, per-check timings and (optionally) the offending indices.
//! Each family of checks is its own module with its own public functions:
//! [`topology`] (edges, vertices, shells, genus), [`geometry`] (volume, area,
//! degenerate / duplicate faces, unwelded vertices), [`nm_faces`],
//! [`self_intersection`], [`triangle_quality`], [`readiness`] and [`paper`].
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::time::Instant;

use serde::Serialize;

use crate::error::Result;
use crate::mesh::Mesh;
use crate::progress::{Progress, ProgressSpan};

pub mod geometry;
pub mod nm_faces;
pub mod paper;
pub mod readiness;
pub mod self_intersection;
pub mod topology;
pub mod triangle_quality;
mod union_find;

pub use geometry::EdgeLengthStats;
pub use paper::PaperMetrics;
pub use triangle_quality::TriangleQuality;

#[derive(Clone, Debug)]
pub struct CheckOptions {
    /// Faces with an area below this fraction of the mean face area also count as
    /// degenerate. 0.0 = only exactly zero-area faces.
    pub degenerate_relative_area: f64,
    /// Run the self-intersection check (the most expensive one).
    pub self_intersections: bool,
    /// Keep the offending indices in [`Report::defects`].
    pub collect_indices: bool,
    /// At most this many self-intersecting pairs are listed in [`Defects`] (the
    /// counts stay exact); [`MAX_LISTED_PAIRS`] by default.
    pub max_listed_pairs: usize,
}

/// The default cap on listed self-intersecting pairs: 1,048,576 pairs, 8 MiB. Every
/// other defect list holds at most one entry per vertex, edge or face, so it is
/// bounded by the mesh itself; only pairs can grow with the square of the face count.
pub const MAX_LISTED_PAIRS: usize = 1 << 20;

impl Default for CheckOptions {
    fn default() -> Self {
        CheckOptions {
            degenerate_relative_area: 0.0,
            self_intersections: true,
            collect_indices: true,
            max_listed_pairs: MAX_LISTED_PAIRS,
        }
    }
}

/// Indices of the offending elements, for selecting them in an editor. Edges are
/// `[low, high]` vertex pairs, pairs of faces `[low, high]`; all lists are sorted.
#[derive(Clone, Debug, Default)]
pub struct Defects {
    pub boundary_edges: Vec<[u32; 2]>,
    pub non_manifold_edges: Vec<[u32; 2]>,
    pub non_manifold_vertices: Vec<u32>,
    pub inconsistent_edges: Vec<[u32; 2]>,
    /// Faces in at least one NM-Faces pair.
    pub nm_faces: Vec<u32>,
    pub self_intersecting_faces: Vec<u32>,
    /// At most [`CheckOptions::max_listed_pairs`] of them:
    /// [`Report::self_intersecting_pairs_listed`] says how many.
    pub self_intersecting_pairs: Vec<[u32; 2]>,
    pub duplicate_faces: Vec<u32>,
    pub degenerate_faces: Vec<u32>,
    pub unwelded_vertices: Vec<u32>,
}

#[derive(Serialize, Clone, Debug)]
pub struct Report {
    pub vertices: usize,
    pub faces: usize,
    /// Unique undirected edges.
    pub edges: usize,
    pub boundary_edges: usize,
    /// Edges with 3 or more faces.
    pub non_manifold_edges: usize,
    /// Open3D's count with `allow_boundary_edges=False` (boundary + non-manifold).
    pub non_manifold_edges_open3d: usize,
    pub non_manifold_vertices: usize,
    pub inconsistent_edges: usize,
    /// NM-Faces: adjacent face pairs with opposing normals.
    pub nm_faces: usize,
    /// The paper's NM-Faces ratio: pairs / 3F.
    pub nm_faces_ratio: f64,
    pub self_intersecting_faces: usize,
    /// Exact, however many there are.
    pub self_intersecting_pairs: usize,
    /// How many of those pairs [`Defects::self_intersecting_pairs`] lists: fewer than
    /// `self_intersecting_pairs` only when the cap was reached.
    pub self_intersecting_pairs_listed: usize,
    /// False when [`CheckOptions::self_intersections`] was off; the two counts are 0 then.
    pub self_intersections_checked: bool,
    pub duplicate_faces: usize,
    pub degenerate_faces: usize,
    /// Vertices sharing their exact position with another vertex.
    pub unwelded_vertices: usize,
    /// Distinct positions held by more than one vertex.
    pub unwelded_positions: usize,
    pub shells: usize,
    /// V − E + F over the vertices that faces use.
    pub euler_characteristic: i64,
    /// Total genus; only for a closed, manifold, orientable mesh.
    pub genus: Option<i64>,
    /// Every edge has exactly two faces.
    pub watertight: bool,
    /// Signed volume: negative means inside out.
    pub volume: f64,
    pub area: f64,
    pub edge_length: EdgeLengthStats,
    /// Minimum-angle distribution, slivers under 10°, edge ratios.
    pub triangle_quality: TriangleQuality,
    pub soft_body_ready: bool,
    pub reasons: Vec<String>,
    /// Estimated Blender soft body cost per frame (scales with the vertex count).
    pub simulation_ms_per_frame: f64,
    pub paper: PaperMetrics,
    pub timings_ms: BTreeMap<String, f64>,
    #[serde(skip)]
    pub defects: Defects,
}

/// Runs every check on `mesh` after validating it (indices in range, finite
/// coordinates). The mesh is not welded: a triangle soup is reported as one.
pub fn check(mesh: &Mesh, options: &CheckOptions) -> Result<Report> {
    check_with(mesh, options, &Progress::new())
}

/// [`check`] with progress and cancel: `progress`'s fraction moves from 0 to 1, and
/// once it is cancelled the check returns [`crate::MeshError::Cancelled`] at the next
/// stage, or within one BVH node pair or one vertex's fan inside the
/// self-intersection search (the only stage whose time can grow faster than the
/// mesh). The mesh is only read, so a cancelled check leaves nothing behind.
pub fn check_with(mesh: &Mesh, options: &CheckOptions, progress: &Progress) -> Result<Report> {
    check_within(mesh, options, ProgressSpan::whole(progress))
}

/// [`check_with`] as one part of a longer job: the fraction moves from the start to the
/// end of `span` (not at all for [`ProgressSpan::cancel_only`]), the cancel is the same.
/// What certification runs ([`crate::certificate::Certificate::judge`]).
pub fn check_within(mesh: &Mesh, options: &CheckOptions, span: ProgressSpan<'_>) -> Result<Report> {
    let progress = span.progress;
    mesh.validate()?;
    let mut timings = BTreeMap::new();
    let mut timed = |name: &str, start: Instant| {
        timings.insert(name.to_string(), start.elapsed().as_secs_f64() * 1e3);
    };
    // The linear stages take about half of a clean mesh's check, the
    // self-intersection search the rest.
    let stage = |fraction: f32| {
        span.set(fraction);
        progress.checkpoint()
    };
    stage(0.0)?;

    let t = Instant::now();
    let incidence = topology::Incidence::build(mesh)?;
    timed("incidence", t);
    let t = Instant::now();
    let edges = topology::EdgeTable::build(mesh, &incidence);
    timed("edge_table", t);
    stage(0.1)?;

    let t = Instant::now();
    let boundary = topology::boundary_edges(&edges);
    timed("boundary_edges", t);
    let t = Instant::now();
    let non_manifold = topology::non_manifold_edges(&edges);
    let non_manifold_open3d = topology::non_manifold_edges_open3d(&edges);
    timed("non_manifold_edges", t);
    let t = Instant::now();
    let inconsistent = topology::inconsistent_edges(&edges);
    timed("inconsistent_edges", t);
    let t = Instant::now();
    let non_manifold_vertices = topology::non_manifold_vertices(mesh, &incidence);
    timed("non_manifold_vertices", t);
    stage(0.2)?;
    let t = Instant::now();
    let nm_face_pairs = nm_faces::find(mesh, &edges);
    timed("nm_faces", t);
    let t = Instant::now();
    let shells = topology::shells(mesh, &edges);
    timed("shells", t);
    let t = Instant::now();
    let euler = topology::euler_characteristic(mesh, &incidence, &edges);
    let closed_manifold = boundary.is_empty() && non_manifold.is_empty() && non_manifold_vertices.is_empty();
    let genus = topology::genus(
        closed_manifold && !mesh.triangles.is_empty() && topology::orientable(mesh, &edges, inconsistent.len()),
        shells,
        euler,
    );
    timed("euler_genus", t);
    stage(0.3)?;
    let t = Instant::now();
    let edge_length = geometry::edge_length_stats(mesh, &edges);
    timed("edge_lengths", t);
    let t = Instant::now();
    let triangle_quality = triangle_quality::measure(mesh, &edge_length);
    timed("triangle_quality", t);
    let edge_count = edges.len();
    drop(edges);
    let t = Instant::now();
    let duplicates = geometry::duplicate_faces(mesh, &incidence);
    timed("duplicate_faces", t);
    drop(incidence);
    stage(0.4)?;

    let t = Instant::now();
    let volume = geometry::signed_volume(mesh);
    timed("volume", t);
    let t = Instant::now();
    let area = geometry::surface_area(mesh);
    timed("area", t);
    let t = Instant::now();
    let exactly_degenerate = geometry::exactly_degenerate_mask(mesh);
    let degenerate = geometry::degenerate_faces(mesh, &exactly_degenerate, options.degenerate_relative_area);
    timed("degenerate_faces", t);
    let t = Instant::now();
    let (unwelded, canonical_vertices) = geometry::unwelded_and_canonical_vertices(mesh);
    timed("unwelded_vertices", t);
    stage(0.5)?;

    let intersections = if options.self_intersections {
        let t = Instant::now();
        let max_listed = if options.collect_indices { options.max_listed_pairs } else { 0 };
        let found = self_intersection::search(mesh, &exactly_degenerate, canonical_vertices.as_deref(), max_listed, span.part(0.5, 1.0))?;
        timed("self_intersection", t);
        found
    } else {
        self_intersection::Intersections::default()
    };
    span.set(1.0);
    let intersecting_pairs = usize::try_from(intersections.pairs).unwrap_or(usize::MAX);

    let faces = mesh.triangles.len();
    let mut report = Report {
        vertices: mesh.positions.len(),
        faces,
        edges: edge_count,
        boundary_edges: boundary.len(),
        non_manifold_edges: non_manifold.len(),
        non_manifold_edges_open3d: non_manifold_open3d,
        non_manifold_vertices: non_manifold_vertices.len(),
        inconsistent_edges: inconsistent.len(),
        nm_faces: nm_face_pairs.len(),
        nm_faces_ratio: if faces == 0 { 0.0 } else { nm_face_pairs.len() as f64 / (3 * faces) as f64 },
        self_intersecting_faces: intersections.faces.len(),
        self_intersecting_pairs: intersecting_pairs,
        self_intersecting_pairs_listed: intersections.listed.len(),
        self_intersections_checked: options.self_intersections,
        duplicate_faces: duplicates.len(),
        degenerate_faces: degenerate.len(),
        unwelded_vertices: unwelded.vertices.len(),
        unwelded_positions: unwelded.positions,
        shells,
        euler_characteristic: euler,
        genus,
        watertight: faces > 0 && non_manifold_open3d == 0,
        volume,
        area,
        edge_length,
        triangle_quality,
        soft_body_ready: false,
        reasons: Vec::new(),
        simulation_ms_per_frame: readiness::simulation_ms_per_frame(mesh.positions.len()),
        paper: paper::metrics(
            mesh.positions.len(),
            faces,
            non_manifold_vertices.len(),
            non_manifold_open3d,
            nm_face_pairs.len(),
            intersecting_pairs,
        ),
        timings_ms: BTreeMap::new(),
        defects: Defects::default(),
    };
    let (ready, reasons) = readiness::verdict(&report, options.self_intersections);
    report.soft_body_ready = ready;
    report.reasons = reasons;
    if options.collect_indices {
        report.defects = Defects {
            boundary_edges: boundary,
            non_manifold_edges: non_manifold,
            non_manifold_vertices,
            inconsistent_edges: inconsistent,
            nm_faces: nm_faces::faces_of(&nm_face_pairs),
            self_intersecting_faces: intersections.faces,
            self_intersecting_pairs: intersections.listed,
            duplicate_faces: duplicates,
            degenerate_faces: degenerate,
            unwelded_vertices: unwelded.vertices,
        };
    }
    report.timings_ms = timings;
    Ok(report)
}

impl Report {
    /// The report as one JSON object (defect indices are not included).
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).unwrap_or_else(|e| serde_json::json!({ "error": e.to_string() }))
    }

    /// Human-readable multi-line summary.
    pub fn summary(&self) -> String {
        let mut s = String::new();
        let verdict = if self.soft_body_ready { "READY for soft body" } else { "NOT ready for soft body" };
        let _ = writeln!(s, "{verdict}");
        for reason in &self.reasons {
            let _ = writeln!(s, "  - {reason}");
        }
        let _ = writeln!(s, "vertices {}  faces {}  edges {}  shells {}", self.vertices, self.faces, self.edges, self.shells);
        let genus = self.genus.map_or("n/a".to_string(), |g| g.to_string());
        let _ = writeln!(
            s,
            "euler characteristic {}  genus {}  watertight {}",
            self.euler_characteristic,
            genus,
            if self.watertight { "yes" } else { "no" }
        );
        let _ = writeln!(s, "volume {:.6}  area {:.6}", self.volume, self.area);
        let _ = writeln!(
            s,
            "edge length min {:.6}  mean {:.6}  max {:.6}",
            self.edge_length.min, self.edge_length.mean, self.edge_length.max
        );
        let q = &self.triangle_quality;
        let _ = writeln!(
            s,
            "min angle (deg) min {:.2}  p1 {:.2}  p5 {:.2}  p10 {:.2}  median {:.2}  mean {:.2}",
            q.min_angle_deg, q.min_angle_p1_deg, q.min_angle_p5_deg, q.min_angle_p10_deg, q.min_angle_median_deg, q.mean_min_angle_deg
        );
        let histogram: Vec<String> = q.min_angle_histogram.iter().map(|n| n.to_string()).collect();
        let _ = writeln!(
            s,
            "min angle histogram ({:.0} deg bins from 0) {}",
            triangle_quality::HISTOGRAM_BIN_DEG,
            histogram.join(" ")
        );
        let _ = writeln!(
            s,
            "faces under {:.0} deg  {} ({:.2}%)  edge ratio per face median {:.2}  p95 {:.2}  max {:.2}  longest/shortest edge {:.2}",
            triangle_quality::SLIVER_ANGLE_DEG,
            q.under_10_deg,
            q.under_10_deg_percent,
            q.edge_ratio_median,
            q.edge_ratio_p95,
            q.edge_ratio_max,
            q.longest_over_shortest_edge
        );
        let _ = writeln!(s, "boundary edges          {}", self.boundary_edges);
        let _ = writeln!(s, "non-manifold edges      {} (Open3D, boundary included: {})", self.non_manifold_edges, self.non_manifold_edges_open3d);
        let _ = writeln!(s, "non-manifold vertices   {}", self.non_manifold_vertices);
        let _ = writeln!(s, "inconsistent edges      {}", self.inconsistent_edges);
        let _ = writeln!(s, "NM-faces pairs          {}", self.nm_faces);
        if self.self_intersections_checked {
            let _ = writeln!(s, "self-intersecting faces {} ({} pairs)", self.self_intersecting_faces, self.self_intersecting_pairs);
            if self.self_intersecting_pairs_listed < self.self_intersecting_pairs {
                let _ = writeln!(s, "  (only {} of the pairs are listed)", self.self_intersecting_pairs_listed);
            }
        } else {
            let _ = writeln!(s, "self-intersecting faces not checked");
        }
        let _ = writeln!(s, "duplicate faces         {}", self.duplicate_faces);
        let _ = writeln!(s, "degenerate faces        {}", self.degenerate_faces);
        let _ = writeln!(s, "unwelded vertices       {} (at {} positions)", self.unwelded_vertices, self.unwelded_positions);
        let _ = writeln!(
            s,
            "paper: NM-vertices {:.2}e-5  NM-edges {:.2}e-5  NM-faces {:.4}%  self-intersection {:.4}%",
            self.paper.nm_vertices_1e5, self.paper.nm_edges_1e5, self.paper.nm_faces_percent, self.paper.self_intersection_percent
        );
        let _ = writeln!(s, "soft body estimate {:.1} ms per frame", self.simulation_ms_per_frame);
        let total: f64 = self.timings_ms.values().sum();
        let _ = write!(s, "checked in {total:.1} ms");
        s
    }
}

#[cfg(test)]
mod tests;
