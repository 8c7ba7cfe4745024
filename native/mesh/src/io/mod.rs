//! Reading and writing meshes and point clouds.
//!
//! Meshes: OBJ (through tobj), PLY (ascii, binary little- and big-endian) and STL
//! (ascii and binary). Point clouds: PLY vertices, OBJ `v` lines, XYZ text and `.npy`.
//!
//! Policies shared by every reader:
//! - Nothing is welded. STL is a triangle soup (three new vertices per facet) and an
//!   OBJ or PLY keeps exactly the vertices its faces name, because the checker must
//!   see a file as it is (see [`crate::weld`] for the explicit, reported weld).
//! - Polygons are fan-triangulated in file order: `(v0, v1, v2), (v0, v2, v3), ...`.
//! - Non-finite coordinates (`nan`, `inf`) are read as they are; [`Mesh::validate`]
//!   and the checker report them. Readers reject only what they cannot represent.
//! - Every error names the format and the problem, with a line or byte offset where
//!   there is one, e.g. `PLY parse error at line 12: face index 9 out of range for 8 vertices`.
//! - Counts in headers never size an allocation directly: capacities are capped by the
//!   bytes that remain, so a lying header costs nothing before the reader runs out of data.
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use crate::error::{MeshError, Result};
use crate::mesh::{Mesh, PointCloud};

pub mod npy;
pub mod obj;
pub mod ply;
pub mod stl;
mod tokens;
pub mod xyz;

/// Mesh file formats, chosen by extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeshFormat {
    Obj,
    Ply,
    Stl,
}

impl MeshFormat {
    pub fn from_path(path: &Path) -> Result<MeshFormat> {
        match lower_extension(path).as_str() {
            "obj" => Ok(MeshFormat::Obj),
            "ply" => Ok(MeshFormat::Ply),
            "stl" => Ok(MeshFormat::Stl),
            other => Err(MeshError::UnsupportedFormat(other.to_owned())),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            MeshFormat::Obj => "OBJ",
            MeshFormat::Ply => "PLY",
            MeshFormat::Stl => "STL",
        }
    }
}

/// Point cloud file formats, chosen by extension (`.txt` reads as XYZ).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PointFormat {
    Ply,
    Obj,
    Xyz,
    Npy,
}

impl PointFormat {
    pub fn from_path(path: &Path) -> Result<PointFormat> {
        match lower_extension(path).as_str() {
            "ply" => Ok(PointFormat::Ply),
            "obj" => Ok(PointFormat::Obj),
            "xyz" | "txt" => Ok(PointFormat::Xyz),
            "npy" => Ok(PointFormat::Npy),
            other => Err(MeshError::UnsupportedFormat(other.to_owned())),
        }
    }
}

fn lower_extension(path: &Path) -> String {
    path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase()
}

fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|source| MeshError::Io { path: path.to_owned(), source })
}

/// Reads a mesh, choosing the format by extension. Never welds.
pub fn read_mesh(path: &Path) -> Result<Mesh> {
    let format = MeshFormat::from_path(path)?;
    read_mesh_bytes(&read_file(path)?, format)
}

/// Reads a mesh from the bytes of a file. Never welds.
pub fn read_mesh_bytes(bytes: &[u8], format: MeshFormat) -> Result<Mesh> {
    match format {
        MeshFormat::Obj => obj::read(bytes),
        MeshFormat::Ply => ply::read_mesh(bytes),
        MeshFormat::Stl => stl::read(bytes),
    }
}

/// Writes a mesh by extension: `.obj` (text, normals as `vn` when present),
/// `.ply` (binary little-endian) or `.stl` (binary, facet normals from the winding).
pub fn write_mesh(path: &Path, mesh: &Mesh) -> Result<()> {
    let format = MeshFormat::from_path(path)?;
    check_writable(mesh, format.name())?;
    write_file(path, |out| match format {
        MeshFormat::Obj => obj::write(out, mesh, None),
        MeshFormat::Ply => ply::write_mesh(out, mesh),
        MeshFormat::Stl => stl::write(out, mesh),
    })
}

/// Writes an OBJ with one texture coordinate per vertex (`f v/vt v/vt v/vt`), as
/// NMF outputs keep the template's vertex order and so its sphere UVs.
pub fn write_mesh_uv_obj(path: &Path, mesh: &Mesh, uvs: &[[f32; 2]]) -> Result<()> {
    if uvs.len() != mesh.vertex_count() {
        return Err(MeshError::Invalid(format!(
            "{} texture coordinates for {} vertices",
            uvs.len(),
            mesh.vertex_count()
        )));
    }
    check_writable(mesh, "OBJ")?;
    write_file(path, |out| obj::write(out, mesh, Some(uvs)))
}

/// Reads a point cloud by extension: `.ply` (vertices with optional `nx ny nz`),
/// `.obj` (`v` lines, `vn` lines as normals when there is one per `v`), `.xyz`/`.txt`
/// (`x y z [nx ny nz]` per line) or `.npy` (N×3 or N×6 float32/float64).
pub fn read_points(path: &Path) -> Result<PointCloud> {
    let format = PointFormat::from_path(path)?;
    read_points_bytes(&read_file(path)?, format)
}

pub fn read_points_bytes(bytes: &[u8], kind: PointFormat) -> Result<PointCloud> {
    match kind {
        PointFormat::Ply => ply::read_points(bytes),
        PointFormat::Obj => obj::read_points(bytes),
        PointFormat::Xyz => xyz::read(bytes),
        PointFormat::Npy => npy::read_points(bytes),
    }
}

/// Writes a point cloud by extension: `.ply` (binary little-endian), `.xyz`/`.txt` or `.npy`
/// (float32, N×3, or N×6 with normals).
pub fn write_points(path: &Path, points: &PointCloud) -> Result<()> {
    points.validate_lengths()?;
    match PointFormat::from_path(path)? {
        PointFormat::Ply => write_file(path, |out| ply::write_points(out, points)),
        PointFormat::Xyz => write_file(path, |out| xyz::write(out, points)),
        PointFormat::Npy => {
            let (columns, data) = npy::point_rows(points);
            npy::write_f32(path, &[points.len(), columns], &data)
        }
        PointFormat::Obj => Err(MeshError::UnsupportedFormat(
            "obj (point clouds are written as .ply, .xyz or .npy)".into(),
        )),
    }
}

impl PointCloud {
    /// The part of `validate` a writer needs: the normals, if any, match the points.
    fn validate_lengths(&self) -> Result<()> {
        match &self.normals {
            Some(n) if n.len() != self.positions.len() => Err(MeshError::Invalid(format!(
                "{} normals for {} points",
                n.len(),
                self.positions.len()
            ))),
            _ => Ok(()),
        }
    }
}

/// Writers refuse what would make an unreadable file (indices out of range, normals
/// of the wrong length) but keep non-finite coordinates, as the readers do.
fn check_writable(mesh: &Mesh, format: &'static str) -> Result<()> {
    let n = mesh.vertex_count();
    if let Some((f, t)) = mesh.triangles.iter().enumerate().find(|(_, t)| t.iter().any(|&v| v as usize >= n)) {
        return Err(MeshError::Invalid(format!(
            "cannot write {format}: face {f} refers to vertex {t:?} but the mesh has {n} vertices"
        )));
    }
    if let Some(normals) = &mesh.normals {
        if normals.len() != n {
            return Err(MeshError::Invalid(format!(
                "cannot write {format}: {} normals for {n} vertices",
                normals.len()
            )));
        }
    }
    Ok(())
}

fn write_file(path: &Path, body: impl FnOnce(&mut dyn Write) -> std::io::Result<()>) -> Result<()> {
    let io_error = |source| MeshError::Io { path: path.to_owned(), source };
    let file = File::create(path).map_err(io_error)?;
    let mut out = BufWriter::new(file);
    body(&mut out).map_err(io_error)?;
    out.flush().map_err(io_error)
}

/// A capacity for `count` records of at least `min_record_bytes` each that the
/// remaining `available` bytes could really hold: headers may lie.
pub(crate) fn capped_capacity(count: usize, available: usize, min_record_bytes: usize) -> usize {
    count.min(available / min_record_bytes.max(1))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::icosphere::icosphere;
    use glam::Vec3;

    pub(crate) fn temp_path(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("meshflow-io-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    #[test]
    fn format_from_extension() {
        assert_eq!(MeshFormat::from_path(Path::new("a/b.OBJ")).unwrap(), MeshFormat::Obj);
        assert_eq!(MeshFormat::from_path(Path::new("b.ply")).unwrap(), MeshFormat::Ply);
        assert_eq!(MeshFormat::from_path(Path::new("b.Stl")).unwrap(), MeshFormat::Stl);
        let e = MeshFormat::from_path(Path::new("b.fbx")).unwrap_err().to_string();
        assert!(e.contains("fbx"), "{e}");
        assert_eq!(PointFormat::from_path(Path::new("p.txt")).unwrap(), PointFormat::Xyz);
        assert_eq!(PointFormat::from_path(Path::new("p.npy")).unwrap(), PointFormat::Npy);
        assert!(PointFormat::from_path(Path::new("noext")).is_err());
    }

    #[test]
    fn every_mesh_format_round_trips_through_files() {
        let mut sphere = icosphere(2).unwrap();
        sphere.positions[5].x = -0.0;
        for name in ["s.obj", "s.ply"] {
            let path = temp_path(name);
            write_mesh(&path, &sphere).unwrap();
            let back = read_mesh(&path).unwrap();
            assert_eq!(back.positions, sphere.positions, "{name}");
            assert_eq!(back.triangles, sphere.triangles, "{name}");
        }
        let path = temp_path("s.stl");
        write_mesh(&path, &sphere).unwrap();
        let soup = read_mesh(&path).unwrap();
        assert_eq!(soup.face_count(), sphere.face_count());
        assert_eq!(soup.vertex_count(), 3 * sphere.face_count());
        for f in 0..sphere.face_count() {
            assert_eq!(soup.corners(f), sphere.corners(f));
        }
    }

    #[test]
    fn normals_round_trip_through_obj_and_ply() {
        let mut sphere = icosphere(1).unwrap();
        sphere.normals = Some(sphere.positions.clone());
        for name in ["n.obj", "n.ply"] {
            let path = temp_path(name);
            write_mesh(&path, &sphere).unwrap();
            let back = read_mesh(&path).unwrap();
            assert_eq!(back, sphere, "{name}");
        }
    }

    #[test]
    fn uv_obj_has_one_vt_per_vertex_and_reads_back() {
        let sphere = icosphere(1).unwrap();
        let uvs: Vec<[f32; 2]> = sphere.positions.iter().map(|&p| crate::icosphere::sphere_uv(p)).collect();
        let path = temp_path("uv.obj");
        write_mesh_uv_obj(&path, &sphere, &uvs).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().filter(|l| l.starts_with("vt ")).count(), sphere.vertex_count());
        let back = read_mesh(&path).unwrap();
        assert_eq!(back.positions, sphere.positions);
        assert_eq!(back.triangles, sphere.triangles);
        assert!(write_mesh_uv_obj(&path, &sphere, &uvs[1..]).is_err());
    }

    #[test]
    fn writers_refuse_bad_indices() {
        let mesh = Mesh::new(vec![Vec3::ZERO], vec![[0, 0, 1]]);
        for name in ["bad.obj", "bad.ply", "bad.stl"] {
            let e = write_mesh(&temp_path(name), &mesh).unwrap_err().to_string();
            assert!(e.contains("face 0"), "{e}");
        }
    }

    #[test]
    fn point_clouds_round_trip_through_every_writer() {
        let sphere = icosphere(1).unwrap();
        let mut cloud = sphere.to_point_cloud();
        cloud.normals = Some(cloud.positions.iter().map(|p| -*p).collect());
        for name in ["p.ply", "p.xyz", "p.npy"] {
            let path = temp_path(name);
            write_points(&path, &cloud).unwrap();
            assert_eq!(read_points(&path).unwrap(), cloud, "{name}");
        }
        let bare = sphere.to_point_cloud();
        for name in ["q.ply", "q.xyz", "q.npy"] {
            let path = temp_path(name);
            write_points(&path, &bare).unwrap();
            assert_eq!(read_points(&path).unwrap(), bare, "{name}");
        }
        // OBJ point clouds are read from meshes' v lines.
        let path = temp_path("points.obj");
        write_mesh(&path, &sphere).unwrap();
        assert_eq!(read_points(&path).unwrap().positions, sphere.positions);
    }

    #[test]
    fn missing_file_names_the_path() {
        let e = read_mesh(Path::new("/nonexistent/dir/x.obj")).unwrap_err().to_string();
        assert!(e.contains("/nonexistent/dir/x.obj"), "{e}");
    }
}
