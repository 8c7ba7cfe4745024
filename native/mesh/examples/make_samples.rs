//! Writes the sample meshes in `blend-scenes/samples/` (used by the add-on tests and
//! `make demo`): a level-4 icosphere, a sphere with planted defects, and an STL soup.
//!
//! cargo run --release -p meshflow-mesh --example make_samples -- blend-scenes/samples
//!
//! The planted defects sit far apart on an icosphere(3), so that each can be counted
//! on its own; the counts are computed here from the edges and printed, and they are
//! the ones written down in `blend-scenes/samples/README.md`:
//! - a hole: the face nearest +Z removed (3 boundary edges);
//! - a fin: a new triangle on the edge nearest -Z, standing out of the surface (that
//!   edge gets 3 faces, the fin's two free edges are boundary edges);
//! - a flipped patch: the fan of faces around the vertex nearest +X wound backwards
//!   (every edge on the rim of the fan is run the same way by its two faces).
use std::collections::HashMap;
use std::path::PathBuf;

use meshflow_mesh::icosphere::icosphere;
use meshflow_mesh::io::write_mesh;
use meshflow_mesh::{Mesh, Result, Vec3};

fn nearest_face(mesh: &Mesh, direction: Vec3) -> usize {
    let centroid = |f: usize| mesh.corners(f).iter().sum::<Vec3>() / 3.0;
    (0..mesh.face_count())
        .max_by(|&a, &b| centroid(a).dot(direction).total_cmp(&centroid(b).dot(direction)))
        .expect("faces")
}

fn nearest_vertex(mesh: &Mesh, direction: Vec3) -> u32 {
    (0..mesh.vertex_count())
        .max_by(|&a, &b| mesh.positions[a].dot(direction).total_cmp(&mesh.positions[b].dot(direction)))
        .expect("vertices") as u32
}

fn defects() -> Result<Mesh> {
    let mut mesh = icosphere(3)?;
    // Fin first (it needs the face and its edges before anything is removed).
    let fin_face = nearest_face(&mesh, -Vec3::Z);
    let [a, b, _] = mesh.triangles[fin_face];
    let (pa, pb) = (mesh.positions[a as usize], mesh.positions[b as usize]);
    let midpoint = (pa + pb) / 2.0;
    let apex = midpoint + midpoint.normalize() * 0.3;
    mesh.positions.push(apex);
    let apex_index = (mesh.positions.len() - 1) as u32;
    mesh.triangles.push([a, b, apex_index]);
    // Flipped patch.
    let centre = nearest_vertex(&mesh, Vec3::X);
    for t in mesh.triangles.iter_mut().filter(|t| t.contains(&centre)) {
        t.swap(1, 2);
    }
    // Hole.
    let hole = nearest_face(&mesh, Vec3::Z);
    mesh.triangles.remove(hole);
    Ok(mesh)
}

/// (boundary edges, edges with 3+ faces, manifold edges run the same way twice).
fn edge_defects(mesh: &Mesh) -> (usize, usize, usize) {
    let mut directed: HashMap<(u32, u32), usize> = HashMap::new();
    for t in &mesh.triangles {
        for (u, v) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
            *directed.entry((u, v)).or_default() += 1;
        }
    }
    let mut undirected: HashMap<(u32, u32), usize> = HashMap::new();
    for (&(u, v), &n) in &directed {
        *undirected.entry((u.min(v), u.max(v))).or_default() += n;
    }
    let boundary = undirected.values().filter(|&&n| n == 1).count();
    let non_manifold = undirected.values().filter(|&&n| n >= 3).count();
    let inconsistent = undirected
        .iter()
        .filter(|(&(u, v), &n)| n == 2 && (directed.get(&(u, v)) == Some(&2) || directed.get(&(v, u)) == Some(&2)))
        .count();
    (boundary, non_manifold, inconsistent)
}

fn main() -> Result<()> {
    let dir = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "blend-scenes/samples".into()));
    std::fs::create_dir_all(&dir).map_err(|source| meshflow_mesh::MeshError::Io { path: dir.clone(), source })?;
    let sphere = icosphere(4)?;
    write_mesh(&dir.join("icosphere4.obj"), &sphere)?;
    println!("icosphere4.obj: {} vertices, {} faces", sphere.vertex_count(), sphere.face_count());
    let planted = defects()?;
    write_mesh(&dir.join("defects.obj"), &planted)?;
    let (boundary, non_manifold, inconsistent) = edge_defects(&planted);
    println!(
        "defects.obj: {} vertices, {} faces, {boundary} boundary edges, {non_manifold} non-manifold edges, \
         {inconsistent} inconsistently oriented edges",
        planted.vertex_count(),
        planted.face_count()
    );
    let small = icosphere(2)?;
    write_mesh(&dir.join("soup.stl"), &small)?;
    println!("soup.stl: icosphere(2) as a binary STL, {} facets, {} vertices once welded", small.face_count(), small.vertex_count());
    Ok(())
}
