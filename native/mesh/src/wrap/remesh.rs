//! Isotropic remeshing of the iso-surface to an even mesh at the face budget (Botsch &
//! Kobbelt, "A Remeshing Approach to Multiresolution Modeling", 2004), with every pass
//! certified.
//!
//! One pass, for target edge length `L`:
//! 1. split every edge longer than `4/3 L` at its midpoint;
//! 2. collapse every edge shorter than `4/5 L` (shortest first) into its midpoint when
//!    the link condition holds (the two ends share exactly the two opposite vertices,
//!    which keeps the surface a manifold of the same genus), both opposite vertices
//!    keep at least three edges, no new edge is longer than `4/3 L`, and no face around
//!    it turns by more than [`MAX_TURN_DEG`] or becomes degenerate;
//! 3. flip edges where that brings the four vertices' valences closer to 6, unless the
//!    new edge exists already or a face would turn or fold;
//! 4. move every vertex towards the mean of its neighbours within its tangent plane,
//!    then onto the closest point of the iso-surface (projection keeps the shape), undone
//!    per vertex if a face around it would turn too far;
//! 5. undo the moves of step 4 that made faces intersect: the turn test only sees the
//!    faces around the moved vertex, while on a thin part (a vase's wall, a rim) a move
//!    can push a face through the other side, which is not around it. The exact
//!    self-intersection search finds the faces; the moved corners of every face it finds
//!    go back to where they were, and the search runs again, until it finds none or
//!    none of its faces moved ([`UNDO_ROUNDS`] at most).
//! After each pass the mesh is certified ([`Certificate::TEMPLATE`]), except passes still more
//! than [`CERTIFY_ABOVE`] times over the budget (checking a 1M-face intermediate costs
//! more than redoing it). A pass that fails all the same is undone back to the last
//! certified mesh and redone with the region around the faces that failed frozen (no
//! edit touches a vertex within `2L` of them), up to [`RETRIES`] times in all; the frozen
//! region keeps its finer iso-surface triangles, so the face budget is overrun there.
//! When retries run out, remeshing stops at the last certified mesh. The report says
//! which.
//!
//! Why step 5 and not only the freezing: measured on a 2,000,000-point scan of a vase
//! (thinned to 100,000 points, 341k iso-surface faces, budget 5,000), the smoothing of
//! pass 2 pushed 8 faces through the thin wall; the pass was redone with their
//! surroundings frozen from the iso-surface on, and the template came out with 8,568
//! faces. Every pass's failures there came from the smoothing; step 5 undoes a handful of
//! vertex moves instead and the frozen fallback is left for what it cannot mend.
//!
//! Every sweep polls the cancel every [`CANCEL_EVERY`] elements, and the search and the
//! certification poll it inside, so a cancel stops remeshing within a few milliseconds
//! of work.
use crate::certificate::{Certificate, Failure};
use crate::check::geometry::{exactly_degenerate_mask, unwelded_and_canonical_vertices};
use crate::check::self_intersection;
use crate::error::{MeshError, Result};
use crate::kdtree::KdTree;
use crate::mesh::Mesh;
use crate::progress::{Progress, ProgressSpan};
use crate::Vec3;

/// Passes of split, collapse, flip, smooth.
pub const PASSES: usize = 8;
/// Passes whose mesh has more than this many times the face budget are not certified
/// on their own (see [`remesh`]).
pub const CERTIFY_ABOVE: usize = 4;
/// Redone passes, over all passes, before remeshing gives up.
pub const RETRIES: usize = 6;
/// Iso-surface vertices whose triangles are searched when projecting.
const PROJECTION_VERTICES: usize = 8;
/// Largest turn of a face's normal a collapse, flip or smoothing step may cause.
pub const MAX_TURN_DEG: f32 = 45.0;
/// From this pass on, each pass's edge length is corrected by the face count the pass
/// before it left ([`retarget`]). Why: with the split and collapse thresholds of 4/3 and
/// 4/5 of `L`, the passes settle on edges somewhat longer than `L`, and so on fewer
/// faces than the budget: about 18% fewer on 2,000,000-point scans of the test split's
/// vase, stone lantern, fork and rock (4,016-4,140 faces for 5,000), a median of 15%
/// fewer on its 10,000-point clouds. The first passes are left alone: they are still
/// collapsing the iso-surface (80k, then 13k faces on those scans), far from where the
/// count settles.
pub const RETARGET_FROM: usize = 4;
/// Largest factor of one correction.
pub const RETARGET_STEP: f32 = 1.15;
/// The corrected length stays within this factor of the budget's `L` either way.
pub const RETARGET_RANGE: f32 = 1.5;
/// Rounds of search and undo after the smoothing, at most (step 5 of the module
/// documentation); each round's undone moves can only uncover faces next to them.
pub const UNDO_ROUNDS: usize = 8;
/// Elements (edges, vertices) a sweep handles between two polls of the cancel.
const CANCEL_EVERY: usize = 1024;

/// What remeshing returns: the mesh, the stage it comes from, and notes.
pub struct Remeshed {
    pub mesh: Mesh,
    /// No pass was certified: `mesh` is the input, not yet checked here.
    pub is_iso: bool,
    pub stage: String,
    pub notes: Vec<String>,
}

/// Edge length whose equilateral triangles tile `mesh`'s area in about `faces` faces.
pub fn target_edge_length(mesh: &Mesh, faces: usize) -> f32 {
    let area: f64 = (0..mesh.triangles.len()).map(|f| 0.5 * mesh.face_cross(f).as_dvec3().length()).sum();
    (4.0 * area / (3f64.sqrt() * faces.max(1) as f64)).sqrt() as f32
}

/// Remeshes the certified closed manifold `iso` towards edge length `target` (see the
/// module documentation). The returned mesh is `iso` itself (`is_iso`) or a certified pass.
/// Progress runs over the second half of `span` (the template's first half is the closing).
pub fn remesh(iso: &Mesh, target: f32, target_faces: usize, span: ProgressSpan<'_>) -> Result<Remeshed> {
    let progress = span.progress;
    let reference = Reference::new(iso)?;
    let mut certified = iso.clone();
    let mut stage = "iso-surface".to_string();
    let mut notes = Vec::new();
    let cos_turn = MAX_TURN_DEG.to_radians().cos();
    let mut frozen_at: Vec<Vec3> = Vec::new();
    let mut retries = 0;
    // The mesh the next pass starts from: the last certified one, or a later pass not
    // yet checked (see CERTIFY_ABOVE).
    let mut current = iso.clone();
    // The edge length the passes aim at: `target`, then corrected towards the budget.
    let mut length = target;
    let mut pass = 1;
    while pass <= PASSES {
        progress.checkpoint()?;
        if pass >= RETARGET_FROM {
            length = retarget(length, target, current.triangles.len(), target_faces);
        }
        let mut editable = Editable::new(&current, &frozen_at, 2.0 * length)?;
        progress.checkpoint()?;
        editable.split_long(length * 4.0 / 3.0, progress)?;
        editable.collapse_short(length * 4.0 / 5.0, length * 4.0 / 3.0, cos_turn, progress)?;
        editable.flip_to_valence_6(cos_turn, progress)?;
        let mut moved = editable.smooth_and_project(&reference, cos_turn, progress)?;
        editable.undo_intersecting_moves(&mut moved, progress)?;
        let mesh = editable.to_mesh();
        if pass < PASSES && mesh.triangles.len() > CERTIFY_ABOVE * target_faces {
            // Still far above the budget: certifying this big intermediate would cost more
            // than redoing it from the last certified mesh if a later check fails.
            current = mesh;
            pass += 1;
            continue;
        }
        match Certificate::TEMPLATE.judge(&mesh, progress)? {
            Ok(_) => {
                certified = mesh;
                current = certified.clone();
                stage = format!("remeshed ({pass} passes)");
                pass += 1;
                span.set(0.5 + 0.5 * pass as f32 / PASSES as f32);
            }
            Err(Failure { reasons, faces: failing }) => {
                let why = reasons.join(", ");
                retries += 1;
                if retries > RETRIES || failing.is_empty() {
                    notes.push(format!("remeshing pass {pass} failed certification ({why}); kept {stage}"));
                    break;
                }
                notes.push(format!(
                    "remeshing pass {pass} failed certification ({why}); redone from {stage} with {} faces' surroundings frozen",
                    failing.len()
                ));
                frozen_at.extend(failing.iter().map(|&f| mesh.corners(f as usize).iter().sum::<Vec3>() / 3.0));
                // Back to the last certified mesh; passes since then are redone.
                current = certified.clone();
                pass = stage_pass(&stage) + 1;
            }
        }
    }
    let is_iso = stage == "iso-surface";
    Ok(Remeshed { mesh: certified, is_iso, stage, notes })
}

/// Subdivisions at most before [`remesh_to_faces`] remeshes (each has 4x the faces).
pub const MAX_SUBDIVISIONS: usize = 4;

/// Remeshes any mesh that earns [`Certificate::TEMPLATE`] (closed, oriented,
/// intersection-free, outward) to about `target_faces` even faces, keeping its shells and
/// genus, every pass certified: [`remesh`] with `mesh` as the surface to keep.
///
/// Why: a volumetric remesh (a voxel level set) loses every wall thinner than its voxel and
/// leaves islands and slivers; this one only edits the surface (splits, link-condition
/// collapses, flips, tangential moves projected back onto `mesh`), so a thin wall stays one
/// wall. `mesh` is first split 1-to-4 at its edge midpoints (which leaves its shape as it
/// is) until its mean edge is no longer than the target's, at most [`MAX_SUBDIVISIONS`]
/// times: the projection looks for the closest point among the triangles around the nearest
/// vertices of the surface kept, which must be finer than the remeshed one for that point to
/// be the closest. An input that is not certified is refused with the checker's reasons.
pub fn remesh_to_faces(mesh: &Mesh, target_faces: usize, progress: &Progress) -> Result<Remeshed> {
    mesh.validate()?;
    if mesh.triangles.is_empty() {
        return Err(MeshError::Invalid("the mesh has no faces".to_string()));
    }
    if let Err(failure) = Certificate::TEMPLATE.judge(mesh, progress)? {
        return Err(MeshError::Invalid(format!(
            "the mesh is not a certified closed surface ({}), so it cannot be remeshed keeping its shells",
            failure.reasons.join(", ")
        )));
    }
    let target = target_edge_length(mesh, target_faces);
    let mut reference = mesh.clone();
    let mut subdivisions = 0;
    while subdivisions < MAX_SUBDIVISIONS && mean_edge_length(&reference) > target {
        progress.checkpoint()?;
        reference = subdivide_midpoints(&reference);
        subdivisions += 1;
    }
    let mut outcome = remesh(&reference, target, target_faces, ProgressSpan::whole(progress))?;
    if subdivisions > 0 {
        outcome.notes.insert(0, format!("input split at its edge midpoints {subdivisions} times first"));
    }
    if outcome.is_iso && subdivisions > 0 {
        // No pass was certified, so the split input is what came back: certify it too (its
        // midpoints are rounded to f32), else return the certified input itself.
        if Certificate::TEMPLATE.judge(&outcome.mesh, progress)?.is_err() {
            outcome.mesh = mesh.clone();
            outcome.notes.push("the split input failed certification; the input is returned as it was".to_string());
        }
    }
    ProgressSpan::whole(progress).set(1.0);
    Ok(outcome)
}

/// Mean edge length (each interior edge counted from both of its faces).
fn mean_edge_length(mesh: &Mesh) -> f32 {
    let mut total = 0f64;
    for f in 0..mesh.triangles.len() {
        let [a, b, c] = mesh.corners(f);
        total += ((b - a).length() + (c - b).length() + (a - c).length()) as f64;
    }
    (total / (3 * mesh.triangles.len().max(1)) as f64) as f32
}

/// Every triangle split into four at its edge midpoints (one new vertex per edge, shared by
/// the faces on both sides): the same surface with half the edge length.
pub fn subdivide_midpoints(mesh: &Mesh) -> Mesh {
    let mut positions = mesh.positions.clone();
    let mut midpoint: std::collections::HashMap<(u32, u32), u32> = std::collections::HashMap::new();
    let mut triangles = Vec::with_capacity(mesh.triangles.len() * 4);
    for t in &mesh.triangles {
        let mut m = [0u32; 3];
        for i in 0..3 {
            let (a, b) = (t[i], t[(i + 1) % 3]);
            let key = (a.min(b), a.max(b));
            m[i] = *midpoint.entry(key).or_insert_with(|| {
                positions.push((mesh.positions[a as usize] + mesh.positions[b as usize]) * 0.5);
                (positions.len() - 1) as u32
            });
        }
        triangles.push([t[0], m[0], m[2]]);
        triangles.push([m[0], t[1], m[1]]);
        triangles.push([m[2], m[1], t[2]]);
        triangles.push([m[0], m[1], m[2]]);
    }
    Mesh::new(positions, triangles)
}

/// The edge length of the next pass, from this one's (`length`): scaled by
/// `sqrt(faces / target_faces)` (faces go as 1 / length²), by at most [`RETARGET_STEP`]
/// either way, and kept within [`RETARGET_RANGE`] times `target`.
fn retarget(length: f32, target: f32, faces: usize, target_faces: usize) -> f32 {
    let ratio = (faces as f32 / target_faces.max(1) as f32).sqrt().clamp(1.0 / RETARGET_STEP, RETARGET_STEP);
    (length * ratio).clamp(target / RETARGET_RANGE, target * RETARGET_RANGE)
}

/// The pass number of a stage name ("iso-surface" is pass 0).
fn stage_pass(stage: &str) -> usize {
    stage.strip_prefix("remeshed (").and_then(|s| s.split(' ').next()).and_then(|n| n.parse().ok()).unwrap_or(0)
}

/// The iso-surface, for projecting vertices back onto it: nearest iso vertex by a
/// KD-tree, then the closest point on the triangles around it (the iso-surface is much
/// finer than the remeshed one, so that is the closest point to within its own size).
struct Reference<'a> {
    mesh: &'a Mesh,
    tree: KdTree,
    /// CSR: faces around each vertex.
    offsets: Vec<u32>,
    faces: Vec<u32>,
}

impl<'a> Reference<'a> {
    fn new(mesh: &'a Mesh) -> Result<Self> {
        let tree = KdTree::new(&mesh.positions)?;
        let mut offsets = vec![0u32; mesh.positions.len() + 1];
        for t in &mesh.triangles {
            for &v in t {
                offsets[v as usize + 1] += 1;
            }
        }
        for v in 0..mesh.positions.len() {
            offsets[v + 1] += offsets[v];
        }
        let mut cursor = offsets.clone();
        let mut faces = vec![0u32; mesh.triangles.len() * 3];
        for (f, t) in mesh.triangles.iter().enumerate() {
            for &v in t {
                faces[cursor[v as usize] as usize] = f as u32;
                cursor[v as usize] += 1;
            }
        }
        Ok(Reference { mesh, tree, offsets, faces })
    }

    /// The closest point to `p` on the iso-surface's triangles near it that face the same
    /// way as `normal` (a unit vector): on a thin part the other side is as near as this
    /// one, and landing there would fold the surface through itself. `p` when no
    /// triangle nearby faces that way.
    fn project(&self, p: Vec3, normal: Vec3, scratch: &mut Vec<(u32, f32)>) -> Vec3 {
        self.tree.k_nearest_into(p, PROJECTION_VERTICES, scratch);
        let mut best = (f32::INFINITY, p);
        for &(v, _) in scratch.iter() {
            let (lo, hi) = (self.offsets[v as usize] as usize, self.offsets[v as usize + 1] as usize);
            for &f in &self.faces[lo..hi] {
                let [a, b, c] = self.mesh.corners(f as usize);
                if (b - a).cross(c - a).normalize_or_zero().dot(normal) < 0.5 {
                    continue;
                }
                let q = closest_point_on_triangle(p, a, b, c);
                let d = (q - p).length_squared();
                if d < best.0 {
                    best = (d, q);
                }
            }
        }
        best.1
    }
}

/// Closest point of triangle `abc` to `p` (Ericson, Real-Time Collision Detection, 5.1.5).
fn closest_point_on_triangle(p: Vec3, a: Vec3, b: Vec3, c: Vec3) -> Vec3 {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

/// A closed manifold triangle mesh under local edits: faces with alive flags and the
/// faces around every vertex. Every edit keeps it closed, manifold and consistently
/// wound (each one replaces corners in place, which keeps the winding).
struct Editable {
    positions: Vec<Vec3>,
    faces: Vec<[u32; 3]>,
    face_alive: Vec<bool>,
    around: Vec<Vec<u32>>,
    vertex_alive: Vec<bool>,
    /// Vertices no edit may touch.
    frozen: Vec<bool>,
}

impl Editable {
    /// The editable copy of `mesh`, with the vertices within `radius` of any of
    /// `frozen_at` frozen.
    fn new(mesh: &Mesh, frozen_at: &[Vec3], radius: f32) -> Result<Self> {
        let frozen = if frozen_at.is_empty() {
            vec![false; mesh.positions.len()]
        } else {
            let tree = KdTree::new(frozen_at)?;
            mesh.positions.iter().map(|&p| tree.any_within(p, radius)).collect()
        };
        let mut around = vec![Vec::new(); mesh.positions.len()];
        for (f, t) in mesh.triangles.iter().enumerate() {
            for &v in t {
                around[v as usize].push(f as u32);
            }
        }
        let vertex_alive = around.iter().map(|a| !a.is_empty()).collect();
        Ok(Editable {
            positions: mesh.positions.clone(),
            faces: mesh.triangles.clone(),
            face_alive: vec![true; mesh.triangles.len()],
            around,
            vertex_alive,
            frozen,
        })
    }

    fn is_frozen(&self, v: u32) -> bool {
        self.frozen[v as usize]
    }

    fn to_mesh(&self) -> Mesh {
        self.to_mesh_with_ids().0
    }

    /// The alive faces as a mesh of the vertices they use, and each of its vertices' id
    /// here.
    fn to_mesh_with_ids(&self) -> (Mesh, Vec<u32>) {
        let mut remap = vec![u32::MAX; self.positions.len()];
        let mut positions = Vec::new();
        let mut ids = Vec::new();
        let mut triangles = Vec::new();
        for (t, _) in self.faces.iter().zip(&self.face_alive).filter(|(_, &a)| a) {
            triangles.push(t.map(|v| {
                if remap[v as usize] == u32::MAX {
                    remap[v as usize] = positions.len() as u32;
                    positions.push(self.positions[v as usize]);
                    ids.push(v);
                }
                remap[v as usize]
            }));
        }
        (Mesh::new(positions, triangles), ids)
    }

    /// Unique undirected edges of the alive faces.
    fn edges(&self) -> Vec<[u32; 2]> {
        let mut edges: Vec<[u32; 2]> = Vec::with_capacity(self.faces.len() * 3 / 2);
        for (t, _) in self.faces.iter().zip(&self.face_alive).filter(|(_, &a)| a) {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                if a < b {
                    edges.push([a, b]);
                }
            }
        }
        edges
    }

    /// The faces with edge `ab`: `[f, g]` with `f` running a -> b, when there are exactly two.
    fn edge_faces(&self, a: u32, b: u32) -> Option<[u32; 2]> {
        let mut forward = None;
        let mut backward = None;
        for &f in &self.around[a as usize] {
            let t = self.faces[f as usize];
            for k in 0..3 {
                if t[k] == a && t[(k + 1) % 3] == b {
                    forward = Some(f);
                } else if t[k] == b && t[(k + 1) % 3] == a {
                    backward = Some(f);
                }
            }
        }
        Some([forward?, backward?])
    }

    fn opposite(&self, f: u32, a: u32, b: u32) -> u32 {
        *self.faces[f as usize].iter().find(|&&v| v != a && v != b).expect("a triangle has a third corner")
    }

    fn neighbours(&self, v: u32) -> Vec<u32> {
        let mut n: Vec<u32> = self.around[v as usize]
            .iter()
            .flat_map(|&f| self.faces[f as usize])
            .filter(|&w| w != v)
            .collect();
        n.sort_unstable();
        n.dedup();
        n
    }

    fn valence(&self, v: u32) -> usize {
        // Closed manifold: as many edges as faces around a vertex.
        self.around[v as usize].len()
    }

    fn cross(&self, t: [u32; 3]) -> Vec3 {
        let [a, b, c] = t.map(|v| self.positions[v as usize]);
        (b - a).cross(c - a)
    }

    fn split_long(&mut self, high: f32, progress: &Progress) -> Result<()> {
        for (i, [a, b]) in self.edges().into_iter().enumerate() {
            if i % CANCEL_EVERY == 0 {
                progress.checkpoint()?;
            }
            if self.is_frozen(a) || self.is_frozen(b) {
                continue;
            }
            if (self.positions[a as usize] - self.positions[b as usize]).length() <= high {
                continue;
            }
            let Some(fs) = self.edge_faces(a, b) else { continue };
            let m = self.positions.len() as u32;
            self.positions.push((self.positions[a as usize] + self.positions[b as usize]) * 0.5);
            self.around.push(Vec::with_capacity(6));
            self.vertex_alive.push(true);
            self.frozen.push(false);
            for f in fs {
                let c = self.opposite(f, a, b);
                let old = self.faces[f as usize];
                let g = self.faces.len() as u32;
                self.faces.push(old.map(|v| if v == a { m } else { v }));
                self.face_alive.push(true);
                self.faces[f as usize] = old.map(|v| if v == b { m } else { v });
                let slot = self.around[b as usize].iter().position(|&x| x == f).expect("b is on f");
                self.around[b as usize][slot] = g;
                self.around[c as usize].push(g);
                self.around[m as usize].extend([f, g]);
            }
        }
        Ok(())
    }

    fn collapse_short(&mut self, low: f32, high: f32, cos_turn: f32, progress: &Progress) -> Result<()> {
        let mut short: Vec<(f32, [u32; 2])> = self
            .edges()
            .into_iter()
            .map(|[a, b]| ((self.positions[a as usize] - self.positions[b as usize]).length(), [a, b]))
            .filter(|&(l, _)| l < low)
            .collect();
        short.sort_by(|x, y| x.0.total_cmp(&y.0));
        for (i, (_, [a, b])) in short.into_iter().enumerate() {
            if i % CANCEL_EVERY == 0 {
                progress.checkpoint()?;
            }
            if !self.vertex_alive[a as usize] || !self.vertex_alive[b as usize] {
                continue;
            }
            if (self.positions[a as usize] - self.positions[b as usize]).length() >= low {
                continue;
            }
            self.try_collapse(a, b, high, cos_turn);
        }
        Ok(())
    }

    /// Collapses edge `ab` into its midpoint (kept as vertex `b`) if every condition of
    /// the module documentation holds; returns whether it did.
    fn try_collapse(&mut self, a: u32, b: u32, high: f32, cos_turn: f32) -> bool {
        if self.is_frozen(a) || self.is_frozen(b) {
            return false;
        }
        let Some(fs) = self.edge_faces(a, b) else { return false };
        let (c, d) = (self.opposite(fs[0], a, b), self.opposite(fs[1], a, b));
        if c == d || self.valence(c) <= 3 || self.valence(d) <= 3 {
            return false;
        }
        let (na, nb) = (self.neighbours(a), self.neighbours(b));
        let shared = na.iter().filter(|v| nb.binary_search(v).is_ok()).count();
        if shared != 2 {
            return false;
        }
        let p = (self.positions[a as usize] + self.positions[b as usize]) * 0.5;
        if na.iter().chain(&nb).any(|&x| x != a && x != b && (self.positions[x as usize] - p).length() > high) {
            return false;
        }
        for &f in self.around[a as usize].iter().chain(&self.around[b as usize]) {
            if fs.contains(&f) {
                continue;
            }
            let t = self.faces[f as usize];
            let before = self.cross(t);
            let moved = t.map(|v| if v == a || v == b { p } else { self.positions[v as usize] });
            let after = (moved[1] - moved[0]).cross(moved[2] - moved[0]);
            if !turn_within(before, after, cos_turn) {
                return false;
            }
        }
        for f in fs {
            self.face_alive[f as usize] = false;
            for v in self.faces[f as usize] {
                self.around[v as usize].retain(|&x| x != f);
            }
        }
        let moved: Vec<u32> = std::mem::take(&mut self.around[a as usize]);
        for &f in &moved {
            for v in self.faces[f as usize].iter_mut() {
                if *v == a {
                    *v = b;
                }
            }
        }
        self.around[b as usize].extend(moved);
        self.vertex_alive[a as usize] = false;
        self.positions[b as usize] = p;
        true
    }

    fn flip_to_valence_6(&mut self, cos_turn: f32, progress: &Progress) -> Result<()> {
        for (i, [a, b]) in self.edges().into_iter().enumerate() {
            if i % CANCEL_EVERY == 0 {
                progress.checkpoint()?;
            }
            let Some([f, g]) = self.edge_faces(a, b) else { continue };
            let (c, d) = (self.opposite(f, a, b), self.opposite(g, a, b));
            if c == d || self.valence(a) <= 3 || self.valence(b) <= 3 {
                continue;
            }
            if [a, b, c, d].iter().any(|&v| self.is_frozen(v)) {
                continue;
            }
            let deviation = |va: usize, vb: usize, vc: usize, vd: usize| {
                [va, vb, vc, vd].iter().map(|&v| (v as i64 - 6).pow(2)).sum::<i64>()
            };
            let (va, vb, vc, vd) = (self.valence(a), self.valence(b), self.valence(c), self.valence(d));
            if deviation(va - 1, vb - 1, vc + 1, vd + 1) >= deviation(va, vb, vc, vd) {
                continue;
            }
            if self.neighbours(c).binary_search(&d).is_ok() {
                continue;
            }
            // f = (a, b, c) and g = (b, a, d) become (c, a, d) and (d, b, c).
            let (new_f, new_g) = ([c, a, d], [d, b, c]);
            let old = self.cross(self.faces[f as usize]) + self.cross(self.faces[g as usize]);
            let (nf, ng) = (self.cross(new_f), self.cross(new_g));
            if !turn_within(old, nf, cos_turn) || !turn_within(old, ng, cos_turn) || !turn_within(nf, ng, cos_turn) {
                continue;
            }
            self.faces[f as usize] = new_f;
            self.faces[g as usize] = new_g;
            self.around[a as usize].retain(|&x| x != g);
            self.around[b as usize].retain(|&x| x != f);
            self.around[c as usize].push(g);
            self.around[d as usize].push(f);
        }
        Ok(())
    }

    /// Step 4 of the module documentation. Returns, per vertex, the position it had
    /// before when it moved (`None`: it did not).
    fn smooth_and_project(&mut self, reference: &Reference, cos_turn: f32, progress: &Progress) -> Result<Vec<Option<Vec3>>> {
        let mut scratch = Vec::with_capacity(PROJECTION_VERTICES);
        let mut moved = vec![None; self.positions.len()];
        for v in 0..self.positions.len() as u32 {
            if v as usize % CANCEL_EVERY == 0 {
                progress.checkpoint()?;
            }
            if !self.vertex_alive[v as usize] || self.is_frozen(v) {
                continue;
            }
            let neighbours = self.neighbours(v);
            let p = self.positions[v as usize];
            let centre = neighbours.iter().map(|&w| self.positions[w as usize]).sum::<Vec3>() / neighbours.len() as f32;
            let normal = self.around[v as usize]
                .iter()
                .map(|&f| self.cross(self.faces[f as usize]))
                .sum::<Vec3>()
                .normalize_or_zero();
            let step = centre - p;
            let tangential = p + step - normal * normal.dot(step);
            let target = reference.project(tangential, normal, &mut scratch);
            let before: Vec<Vec3> = self.around[v as usize].iter().map(|&f| self.cross(self.faces[f as usize])).collect();
            self.positions[v as usize] = target;
            let ok = self.around[v as usize]
                .iter()
                .zip(&before)
                .all(|(&f, &b)| turn_within(b, self.cross(self.faces[f as usize]), cos_turn));
            if ok {
                moved[v as usize] = Some(p);
            } else {
                self.positions[v as usize] = p;
            }
        }
        Ok(moved)
    }

    /// Step 5 of the module documentation: puts back the moved corners (`moved`, from
    /// [`Editable::smooth_and_project`], cleared for each vertex put back) of every face
    /// in an intersecting pair, and searches again, until no face intersects or no face
    /// that does has a moved corner, or [`UNDO_ROUNDS`] rounds. Returns how many vertices
    /// were put back. Intersections it cannot mend are left for the certification.
    fn undo_intersecting_moves(&mut self, moved: &mut [Option<Vec3>], progress: &Progress) -> Result<usize> {
        let mut undone = 0;
        for _ in 0..UNDO_ROUNDS {
            let (mesh, ids) = self.to_mesh_with_ids();
            let degenerate = exactly_degenerate_mask(&mesh);
            let canonical = unwelded_and_canonical_vertices(&mesh).1;
            let found =
                self_intersection::search(&mesh, &degenerate, canonical.as_deref(), 0, ProgressSpan::cancel_only(progress))?;
            let before = undone;
            for &f in &found.faces {
                for v in mesh.triangles[f as usize] {
                    let v = ids[v as usize] as usize;
                    if let Some(p) = moved[v].take() {
                        self.positions[v] = p;
                        undone += 1;
                    }
                }
            }
            if undone == before {
                break;
            }
        }
        Ok(undone)
    }
}

/// Whether the face normal `before` (a cross product) turns into `after` by at most
/// the angle whose cosine is `cos_turn`, and `after` is not degenerate.
fn turn_within(before: Vec3, after: Vec3, cos_turn: f32) -> bool {
    let (lb, la) = (before.length(), after.length());
    if !(la > 1e-12 * lb.max(f32::MIN_POSITIVE)) || la == 0.0 {
        return false;
    }
    before.dot(after) >= cos_turn * lb * la
}

#[cfg(test)]
mod budget_tests {
    use super::*;
    use crate::wrap::shells;

    fn topology(mesh: &Mesh) -> (usize, i64) {
        let (_, measures) = shells::measure(mesh);
        (measures.len(), measures.iter().map(|s| s.genus).sum())
    }

    #[test]
    fn subdividing_keeps_the_surface_closed_and_certified() {
        let sphere = crate::icosphere::icosphere(1).unwrap();
        let split = subdivide_midpoints(&sphere);
        assert_eq!(split.triangles.len(), 4 * sphere.triangles.len());
        assert_eq!(split.positions.len(), sphere.positions.len() + 3 * sphere.triangles.len() / 2);
        let progress = Progress::new();
        assert!(Certificate::TEMPLATE.judge(&split, &progress).unwrap().is_ok());
    }

    #[test]
    fn a_coarse_and_a_fine_sphere_reach_the_face_budget_as_one_certified_shell() {
        let progress = Progress::new();
        for (level, budget) in [(1u32, 2000usize), (4, 800)] {
            let sphere = crate::icosphere::icosphere(level).unwrap();
            let out = remesh_to_faces(&sphere, budget, &progress).unwrap();
            assert!(!out.is_iso, "level {level}: {:?}", out.notes);
            let faces = out.mesh.triangles.len() as f32;
            assert!((faces / budget as f32 - 1.0).abs() < 0.25, "level {level}: {faces} faces for {budget}");
            assert!(Certificate::TEMPLATE.judge(&out.mesh, &progress).unwrap().is_ok());
            assert_eq!(topology(&out.mesh), (1, 0));
        }
    }

    /// A closed cup-like shell whose wall (0.02 thick) is far thinner than the remesh's
    /// edge (about 0.1 at 2,000 faces): a voxel remesh at that size loses the wall, this one
    /// keeps one shell, certified.
    #[test]
    fn a_wall_thinner_than_the_edge_stays_one_certified_shell() {
        // Two nested open hemispheres joined at the rim: a closed thin shell.
        let (rings, segments, outer, inner) = (8usize, 24usize, 1.0f32, 0.98f32);
        let mut positions = Vec::new();
        let mut triangles = Vec::new();
        for &(radius, flip) in &[(outer, false), (inner, true)] {
            let base = positions.len() as u32;
            positions.push(Vec3::new(0.0, 0.0, -radius));
            for r in 1..=rings {
                let theta = std::f32::consts::FRAC_PI_2 * r as f32 / rings as f32;
                for s in 0..segments {
                    let phi = std::f32::consts::TAU * s as f32 / segments as f32;
                    positions.push(Vec3::new(radius * theta.sin() * phi.cos(), radius * theta.sin() * phi.sin(), -radius * theta.cos()));
                }
            }
            let ring = |r: usize, s: usize| base + 1 + ((r - 1) * segments + s % segments) as u32;
            let mut push = |t: [u32; 3]| triangles.push(if flip { [t[0], t[2], t[1]] } else { t });
            for s in 0..segments {
                push([base, ring(1, s + 1), ring(1, s)]);
            }
            for r in 1..rings {
                for s in 0..segments {
                    push([ring(r, s), ring(r, s + 1), ring(r + 1, s + 1)]);
                    push([ring(r, s), ring(r + 1, s + 1), ring(r + 1, s)]);
                }
            }
        }
        // The last ring of layer k (outer 0, inner 1), joined outer to inner by a strip.
        let rim = |k: u32, s: usize| k * (1 + (rings * segments) as u32) + 1 + ((rings - 1) * segments + s % segments) as u32;
        for s in 0..segments {
            let (o0, o1, i0, i1) = (rim(0, s), rim(0, s + 1), rim(1, s), rim(1, s + 1));
            triangles.push([o0, o1, i1]);
            triangles.push([o0, i1, i0]);
        }
        let cup = Mesh::new(positions, triangles);
        let progress = Progress::new();
        let verdict = Certificate::TEMPLATE.judge(&cup, &progress).unwrap();
        assert!(verdict.is_ok(), "the test shape itself: {:?}", verdict.err().map(|f| f.reasons));
        let out = remesh_to_faces(&cup, 2000, &progress).unwrap();
        assert!(Certificate::TEMPLATE.judge(&out.mesh, &progress).unwrap().is_ok());
        assert_eq!(topology(&out.mesh), (1, 0));
        assert!(out.mesh.triangles.len() > 1000, "{} faces, {:?}", out.mesh.triangles.len(), out.notes);
    }

    #[test]
    fn an_uncertified_mesh_is_refused_with_the_reasons() {
        let mut sphere = crate::icosphere::icosphere(2).unwrap();
        sphere.triangles.pop();
        let progress = Progress::new();
        let error = remesh_to_faces(&sphere, 1000, &progress).err().expect("an open mesh must be refused").to_string();
        assert!(error.contains("not a certified closed surface") && error.contains("boundary"), "{error}");
    }
}
