//! The user-facing reconstruction: any point cloud in, a certified manifold mesh out.
//!
//! Steps: normalise the points into the unit sphere (centre on the mean, divide by the
//! largest distance), resample to the encoder's point count with a fixed seed, run the
//! network, map the vertices back to the input's position and scale, and certify: the
//! continuous flow cannot self-intersect but a discrete solve can, so the checker runs on
//! the result and, if it finds self-intersections or flipped faces, the flows are re-solved
//! with a stricter solver until the mesh is clean or the round limit is reached. A mesh that
//! is still not clean is returned with `certified == false` and the reasons — never silently.
use std::time::Instant;

use serde::{Serialize, Serializer};

use meshflow_mesh::certificate::Certificate;
use meshflow_mesh::check::{check, CheckOptions, Report};
use meshflow_mesh::progress::Progress;
use meshflow_mesh::rng::SplitMix64;
use meshflow_mesh::{Mesh, PointCloud, Vec3};

use crate::error::{NmfError, Result};
use crate::network::model::{NeuralMeshFlow, ProgressSpan, Solver};
use crate::network::node_block::Dynamics;
use crate::template::Template;

/// The encoder's input size at the paper's test settings (2562 points).
pub const DEFAULT_ENCODER_POINTS: usize = 2562;
/// Encoder input sizes above this are refused (memory grows with it, accuracy does not).
pub const MAX_ENCODER_POINTS: usize = 1 << 20;
/// The paper's test template: icosphere level 4 (2562 vertices).
pub const DEFAULT_TEMPLATE_LEVEL: u32 = 4;

#[derive(Debug, Clone)]
pub struct ReconstructOptions {
    /// Points fed to the encoder; the input is subsampled or upsampled to this count.
    pub encoder_points: usize,
    /// Seed of that resampling (the output is deterministic for a given seed).
    pub seed: u64,
    pub template: Template,
    pub solver: Solver,
    pub dynamics: Dynamics,
    /// Re-solves allowed after the first attempt when the mesh is not clean.
    pub max_certification_rounds: usize,
    pub check: CheckOptions,
}

impl Default for ReconstructOptions {
    fn default() -> Self {
        ReconstructOptions {
            encoder_points: DEFAULT_ENCODER_POINTS,
            seed: 0,
            template: Template::icosphere(DEFAULT_TEMPLATE_LEVEL).expect("level 4 is within the icosphere limit"),
            solver: Solver::default(),
            dynamics: Dynamics::Fused,
            max_certification_rounds: 3,
            check: CheckOptions::default(),
        }
    }
}

/// One solve of the whole network and what the checker said about it.
#[derive(Debug, Clone, Serialize)]
pub struct Attempt {
    /// Serialised as its `Debug` form, e.g. `Dopri5 { rtol: 1e-5, atol: 1e-5, official_norm: true }`.
    #[serde(serialize_with = "debug_string")]
    pub solver: Solver,
    /// Function evaluations of the six NODE solves.
    pub nfe: Vec<usize>,
    /// Why this attempt's mesh is not clean (empty when it is).
    pub defects: Vec<String>,
    pub forward_ms: f64,
    pub check_ms: f64,
}

/// Milliseconds per step; serialised without the `_ms` suffix, inside `timings_ms`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Timings {
    #[serde(rename = "prepare")]
    pub prepare_ms: f64,
    #[serde(rename = "forward")]
    pub forward_ms: f64,
    #[serde(rename = "check")]
    pub check_ms: f64,
    #[serde(rename = "total")]
    pub total_ms: f64,
}

fn debug_string<T: std::fmt::Debug, S: Serializer>(value: &T, serializer: S) -> std::result::Result<S::Ok, S::Error> {
    serializer.collect_str(&format_args!("{value:?}"))
}

#[derive(Debug, Clone)]
pub struct Reconstruction {
    /// The template's faces with the reconstructed vertices, in the input's coordinates.
    pub mesh: Mesh,
    /// Sphere UVs of the template vertices (shared by every reconstruction).
    pub uvs: Vec<[f32; 2]>,
    /// The checker's report on `mesh`.
    pub report: Report,
    /// True when `mesh` has no self-intersections, no flipped faces and positive volume.
    pub certified: bool,
    /// Re-solves done after the first attempt.
    pub certification_rounds: usize,
    /// Every attempt, the last one being `mesh`.
    pub attempts: Vec<Attempt>,
    /// The normalisation that was undone: input ≈ unit-sphere output × scale + centre.
    pub centre: Vec3,
    pub scale: f32,
    pub timings: Timings,
}

/// What a reconstruction is serialised as (the CLI's `--json`, the Python binding's dict):
/// everything but the mesh and the UVs, which each caller writes in its own form (a file,
/// numpy arrays).
#[derive(Serialize)]
struct Summary<'a> {
    certified: bool,
    certification_rounds: usize,
    defects: &'a [String],
    attempts: &'a [Attempt],
    nfe: Vec<Vec<usize>>,
    centre: [f32; 3],
    scale: f32,
    timings_ms: &'a Timings,
    report: &'a Report,
}

impl Serialize for Reconstruction {
    fn serialize<S: Serializer>(&self, serializer: S) -> std::result::Result<S::Ok, S::Error> {
        Summary {
            certified: self.certified,
            certification_rounds: self.certification_rounds,
            defects: self.defects(),
            attempts: &self.attempts,
            nfe: self.nfe(),
            centre: self.centre.to_array(),
            scale: self.scale,
            timings_ms: &self.timings,
            report: &self.report,
        }
        .serialize(serializer)
    }
}

impl Reconstruction {
    /// The reconstruction as one JSON object: everything but the mesh and the UVs.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).unwrap_or_else(|e| serde_json::json!({ "error": e.to_string() }))
    }

    /// The reasons certification failed, from the last attempt (empty when certified).
    pub fn defects(&self) -> &[String] {
        self.attempts.last().map(|a| a.defects.as_slice()).unwrap_or(&[])
    }

    /// Function evaluations of every solve of every attempt.
    pub fn nfe(&self) -> Vec<Vec<usize>> {
        self.attempts.iter().map(|a| a.nfe.clone()).collect()
    }
}

/// Centre (mean) and scale (largest distance from it) that map `points` into the unit sphere.
pub fn unit_sphere_normalisation(points: &[Vec3]) -> Result<(Vec3, f32)> {
    if points.is_empty() {
        return Err(NmfError::Input("the point cloud is empty".into()));
    }
    let mean = points.iter().fold(Vec3::ZERO.as_dvec3(), |acc, p| acc + p.as_dvec3()) / points.len() as f64;
    let centre = mean.as_vec3();
    let scale = points.iter().map(|p| (*p - centre).length()).fold(0.0f32, f32::max);
    if !(scale.is_finite() && scale > 0.0) {
        return Err(NmfError::Input("all points coincide: there is no shape to reconstruct".into()));
    }
    Ok((centre, scale))
}

/// Exactly `n` of `points`, deterministic in `seed`: distinct points when there are enough,
/// otherwise every point once plus draws with replacement.
pub fn resample(points: &[Vec3], n: usize, seed: u64) -> Vec<Vec3> {
    resample_indices(points.len(), n, seed).into_iter().map(|i| points[i]).collect()
}

/// The indices [`resample`] picks from `len` points (so that per-point data, e.g. normals,
/// can be drawn alongside). `len` must be positive when `n` is.
pub fn resample_indices(len: usize, n: usize, seed: u64) -> Vec<usize> {
    let mut rng = SplitMix64::new(seed ^ 0x6d65_7368_666c_6f77);
    if len >= n {
        // Partial Fisher–Yates over indices.
        let mut index: Vec<usize> = (0..len).collect();
        for i in 0..n {
            let j = i + rng.below_wide(len - i);
            index.swap(i, j);
        }
        index.truncate(n);
        index
    } else {
        let mut out: Vec<usize> = (0..len).collect();
        while out.len() < n {
            out.push(rng.below_wide(len));
        }
        out
    }
}

/// What keeps a reconstruction from being certified, in words: the project's one
/// definition ([`Certificate::one_shell`]: one closed, consistently oriented,
/// intersection-free shell with positive volume, no degenerate or duplicate faces).
///
/// The paper's NM-Faces count (adjacent faces whose normals have a negative dot product)
/// is reported but does not block: it flags every dihedral sharper than 90° (a clean
/// tetrahedron has 3), so on real shapes with creases it measures sharpness, not a
/// defect. A fold that matters, where the discrete solve turns part of the surface over
/// onto itself, overlaps its neighbours, and the exact self-intersection test sees that.
pub fn certification_defects(report: &Report) -> Vec<String> {
    Certificate::one_shell().failures(report)
}

/// A point cloud made ready for the network: normalised into the unit sphere and resampled
/// to the encoder's point count. Fitting ([`crate::fit`]) prepares its input with this too,
/// so its optimisation sees the same code z that the final certified solve encodes.
#[derive(Debug, Clone)]
pub struct PreparedInput {
    /// Every input point in the unit sphere: `(p - centre) / scale`.
    pub unit_points: Vec<Vec3>,
    /// The encoder's input, flat N×3 (`encoder_points` of `unit_points`, drawn with `seed`).
    pub encoder_input: Vec<f32>,
    pub centre: Vec3,
    pub scale: f32,
    /// The input's normals scaled to unit length (a zero normal stays zero), where it has
    /// them: the per-shape fit's normal term reads them.
    pub unit_normals: Option<Vec<Vec3>>,
}

/// Validate `points` and the options, normalise and resample (the first step of [`reconstruct`]).
pub fn prepare_input(points: &PointCloud, options: &ReconstructOptions) -> Result<PreparedInput> {
    points.validate()?;
    options.solver.validate()?;
    if !(1..=MAX_ENCODER_POINTS).contains(&options.encoder_points) {
        return Err(NmfError::Input(format!(
            "encoder_points must be in 1..={MAX_ENCODER_POINTS}, got {}",
            options.encoder_points
        )));
    }
    let (centre, scale) = unit_sphere_normalisation(&points.positions)?;
    let unit_points: Vec<Vec3> = points.positions.iter().map(|&p| (p - centre) / scale).collect();
    let encoder_input: Vec<f32> =
        resample(&unit_points, options.encoder_points, options.seed).iter().flat_map(|p| p.to_array()).collect();
    let unit_normals = points.normals.as_ref().map(|normals| normals.iter().map(|n| n.normalize_or_zero()).collect());
    Ok(PreparedInput { unit_points, encoder_input, centre, scale, unit_normals })
}

/// Reconstruct a mesh from `points` with `model`. Honours `progress` (fractions and
/// cancellation between solves).
pub fn reconstruct(
    model: &NeuralMeshFlow,
    points: &PointCloud,
    options: &ReconstructOptions,
    progress: &Progress,
) -> Result<Reconstruction> {
    let start = Instant::now();
    progress.checkpoint()?;
    let input = prepare_input(points, options)?;
    let prepare_ms = ms(start);
    progress.set(0.02);
    let mut result = certified_reconstruction(model, &input, options, ProgressSpan { progress, start: 0.02, end: 1.0 })?;
    result.timings.prepare_ms = prepare_ms;
    result.timings.total_ms = ms(start);
    Ok(result)
}

/// The certified solve of a prepared input: run the network, map back, check, and re-solve
/// with a stricter solver until clean or out of rounds. Progress goes into `span`.
/// `timings.prepare_ms` is 0 here; `total_ms` covers this call only.
pub fn certified_reconstruction(
    model: &NeuralMeshFlow,
    input: &PreparedInput,
    options: &ReconstructOptions,
    span: ProgressSpan<'_>,
) -> Result<Reconstruction> {
    let start = Instant::now();
    let progress = span.progress;
    progress.checkpoint()?;
    options.solver.validate()?;
    let (centre, scale) = (input.centre, input.scale);
    let template_vertices = options.template.flat_vertices();
    let faces = options.template.mesh().triangles.clone();
    let mut timings = Timings::default();
    let at = |fraction: f32| span.start + (span.end - span.start) * fraction;
    progress.set(span.start);

    let mut solver = options.solver.clone();
    let mut attempts: Vec<Attempt> = Vec::new();
    let mut span_start = 0.0f32;
    loop {
        let span_end = span_start + (0.97 - span_start) * 0.8;
        let t = Instant::now();
        let out = model.forward(
            &input.encoder_input,
            &template_vertices,
            &solver,
            options.dynamics,
            ProgressSpan { progress, start: at(span_start), end: at(span_end) },
        )?;
        let forward_ms = ms(t);
        let positions: Vec<Vec3> =
            out.vertices().chunks_exact(3).map(|c| Vec3::new(c[0], c[1], c[2]) * scale + centre).collect();
        let mesh = Mesh::new(positions, faces.clone());
        let t = Instant::now();
        let report = check(&mesh, &options.check)?;
        let check_ms = ms(t);
        let defects = certification_defects(&report);
        timings.forward_ms += forward_ms;
        timings.check_ms += check_ms;
        let certified = defects.is_empty();
        attempts.push(Attempt { solver: solver.clone(), nfe: out.nfe(), defects, forward_ms, check_ms });
        let rounds = attempts.len() - 1;
        if certified || rounds >= options.max_certification_rounds {
            progress.set(span.end);
            timings.total_ms = ms(start);
            return Ok(Reconstruction {
                mesh,
                uvs: options.template.uvs(),
                report,
                certified,
                certification_rounds: rounds,
                attempts,
                centre,
                scale,
                timings,
            });
        }
        progress.checkpoint()?;
        solver = solver.tightened();
        span_start = span_end;
    }
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}
