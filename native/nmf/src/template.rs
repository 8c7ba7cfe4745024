//! The template the flows deform: an icosphere from the mesh core (level 3 for training,
//! level 4 at test time, as the paper's PyMesh spheres) or any genus-0 mesh from a file.
//! Every output keeps the template's faces and vertex order, so all reconstructions share
//! one topology (UVs, correspondence and shape keys build on that).
use std::collections::HashMap;
use std::path::Path;

use meshflow_mesh::icosphere::{icosphere, sphere_uv};
use meshflow_mesh::Mesh;

use crate::error::{NmfError, Result};

#[derive(Debug, Clone)]
pub struct Template {
    mesh: Mesh,
}

impl Template {
    /// The unit icosphere of `level` (level 4: 2562 vertices, 5120 faces).
    pub fn icosphere(level: u32) -> Result<Self> {
        Ok(Template { mesh: icosphere(level)? })
    }

    /// Any closed, consistently oriented, outward-wound genus-0 mesh.
    pub fn from_mesh(mesh: Mesh) -> Result<Self> {
        mesh.validate()?;
        check_genus0(&mesh)?;
        Ok(Template { mesh })
    }

    pub fn from_file(path: &Path) -> Result<Self> {
        let mesh = meshflow_mesh::io::read_mesh(path)?;
        Self::from_mesh(mesh).map_err(|e| match e {
            NmfError::Template(m) => NmfError::Template(format!("{}: {m}", path.display())),
            other => other,
        })
    }

    pub fn mesh(&self) -> &Mesh {
        &self.mesh
    }

    pub fn vertex_count(&self) -> usize {
        self.mesh.vertex_count()
    }

    /// Vertices as a flat V×3 buffer, the network's input layout.
    pub fn flat_vertices(&self) -> Vec<f32> {
        self.mesh.positions.iter().flat_map(|p| p.to_array()).collect()
    }

    /// Equirectangular sphere UVs of the template vertices, shared by every output. The
    /// direction from the template's centroid is used, so any star-shaped template works.
    pub fn uvs(&self) -> Vec<[f32; 2]> {
        let n = self.mesh.positions.len().max(1) as f32;
        let centre = self.mesh.positions.iter().copied().sum::<meshflow_mesh::Vec3>() / n;
        self.mesh.positions.iter().map(|&p| sphere_uv((p - centre).normalize_or_zero())).collect()
    }
}

/// Closed 2-manifold, consistently oriented, one component, Euler characteristic 2, and
/// positive volume (faces wound outward, as the official spheres are).
fn check_genus0(mesh: &Mesh) -> Result<()> {
    let bad = |m: String| Err(NmfError::Template(m));
    if mesh.triangles.is_empty() {
        return bad("has no faces".into());
    }
    // Directed edge → count; a closed oriented manifold has every directed edge once and its
    // reverse once.
    let mut directed: HashMap<(u32, u32), u32> = HashMap::with_capacity(mesh.triangles.len() * 3);
    for (f, t) in mesh.triangles.iter().enumerate() {
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
            return bad(format!("face {f} repeats a vertex"));
        }
        for k in 0..3 {
            *directed.entry((t[k], t[(k + 1) % 3])).or_default() += 1;
        }
    }
    for (&(a, b), &count) in &directed {
        if count > 1 {
            return bad(format!("edge {a}-{b} is used twice in the same direction (non-manifold or inconsistently wound)"));
        }
        if !directed.contains_key(&(b, a)) {
            return bad(format!("edge {a}-{b} is a boundary edge: the template must be closed"));
        }
    }
    let edges = directed.len() / 2;
    let used: std::collections::HashSet<u32> = mesh.triangles.iter().flatten().copied().collect();
    if used.len() != mesh.positions.len() {
        return bad(format!("{} vertices are not used by any face", mesh.positions.len() - used.len()));
    }
    // One edge-connected component.
    let mut parent: Vec<u32> = (0..mesh.positions.len() as u32).collect();
    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            parent[x as usize] = parent[parent[x as usize] as usize];
            x = parent[x as usize];
        }
        x
    }
    for &(a, b) in directed.keys() {
        let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
        parent[ra as usize] = rb;
    }
    let root = find(&mut parent, mesh.triangles[0][0]);
    if (0..mesh.positions.len() as u32).any(|v| find(&mut parent, v) != root) {
        return bad("has more than one connected component".into());
    }
    let euler = mesh.positions.len() as i64 - edges as i64 + mesh.triangles.len() as i64;
    if euler != 2 {
        return bad(format!("has Euler characteristic {euler}, genus {}; NMF needs a genus-0 (sphere-like) template", (2 - euler) / 2));
    }
    let volume: f64 = (0..mesh.face_count())
        .map(|f| {
            let [a, b, c] = mesh.corners(f);
            a.as_dvec3().dot(b.as_dvec3().cross(c.as_dvec3())) / 6.0
        })
        .sum();
    if volume <= 0.0 {
        return bad(format!("encloses volume {volume:.3e}: its faces must wind outward"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn icospheres_are_valid_templates_and_broken_meshes_are_refused() {
        for level in [0, 2, 4] {
            let t = Template::icosphere(level).unwrap();
            Template::from_mesh(t.mesh().clone()).unwrap();
            assert_eq!(t.uvs().len(), t.vertex_count());
        }
        let sphere = icosphere(1).unwrap();
        let mut open = sphere.clone();
        open.triangles.pop();
        assert!(Template::from_mesh(open).unwrap_err().to_string().contains("boundary"));
        let mut inward = sphere.clone();
        inward.triangles.iter_mut().for_each(|t| t.swap(1, 2));
        assert!(Template::from_mesh(inward).unwrap_err().to_string().contains("outward"));
        let mut flipped_one = sphere.clone();
        flipped_one.triangles[0].swap(1, 2);
        assert!(Template::from_mesh(flipped_one).unwrap_err().to_string().contains("same direction"));
        let mut two = sphere.clone();
        let offset = two.positions.len() as u32;
        two.positions.extend(sphere.positions.iter().map(|p| *p + meshflow_mesh::Vec3::X * 3.0));
        two.triangles.extend(sphere.triangles.iter().map(|t| t.map(|v| v + offset)));
        assert!(Template::from_mesh(two).unwrap_err().to_string().contains("component"));
    }
}
