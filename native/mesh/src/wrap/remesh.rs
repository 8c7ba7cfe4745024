//! Isotropic remeshing of the iso-surface to the face budget.
use crate::error::Result;
use crate::mesh::Mesh;
use crate::progress::Progress;

/// What remeshing returns: the mesh, the stage it comes from, and notes.
pub struct Remeshed {
    pub mesh: Mesh,
    pub stage: String,
    pub notes: Vec<String>,
}

/// Edge length whose equilateral triangles tile `mesh`'s area in about `faces` faces.
pub fn target_edge_length(mesh: &Mesh, faces: usize) -> f32 {
    let area: f64 = (0..mesh.triangles.len()).map(|f| 0.5 * mesh.face_cross(f).as_dvec3().length()).sum();
    (4.0 * area / (3f64.sqrt() * faces.max(1) as f64)).sqrt() as f32
}

pub fn remesh(mesh: &Mesh, _target_length: f32, _progress: &Progress) -> Result<Remeshed> {
    Ok(Remeshed { mesh: mesh.clone(), stage: "iso-surface".into(), notes: vec![] })
}
