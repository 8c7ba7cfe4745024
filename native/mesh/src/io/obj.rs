//! Wavefront OBJ through tobj, with the file's own vertex identity kept exactly.
//!
//! tobj alone would change what the checker sees in three ways: it splits the mesh
//! into one model per `o`/`g`/`usemtl` (duplicating every vertex two groups share,
//! which would show up as false boundary edges), it renumbers vertices in first-use
//! order, and it drops vertices no face uses. It also reports errors without a line
//! number and does unchecked index arithmetic on out-of-range indices. So a first
//! pass of our own validates every line (with line numbers) and hands tobj a
//! normalised copy:
//! - grouping and material lines (`o`, `g`, `usemtl`, `mtllib`) and the data we do
//!   not use (`vt`, `l`, vertex colours) become comments, so that tobj builds one
//!   model indexed by the file's `v` numbers;
//! - a leading polygon `f 1 2 ... N` makes tobj's first-use order the file order and
//!   keeps unused vertices; its fan triangles are dropped again afterwards.
//!
//! The result: vertex `i` is the file's `v` line `i`, faces are fan-triangulated in
//! file order, vertices shared across groups stay shared, and nothing is merged.
use std::io::Write;

use glam::Vec3;

use crate::error::{MeshError, Result};
use crate::mesh::{Mesh, PointCloud};

const FORMAT: &str = "OBJ";

fn error_at(line: usize, message: impl Into<String>) -> MeshError {
    MeshError::parse_at(FORMAT, format!("line {line}"), message)
}

/// What the validation pass learned, and the normalised text for tobj.
struct Prepared {
    text: String,
    vertex_count: usize,
    /// Triangles of the leading order-forcing polygon, dropped after loading.
    forcing_triangles: usize,
}

/// Lines as `BufRead::lines` (which tobj uses) yields them: split at `\n`, one
/// trailing `\r` removed. Numbered from 1.
fn lines(bytes: &[u8]) -> impl Iterator<Item = (usize, Result<&str>)> {
    let body = bytes.strip_suffix(b"\n").unwrap_or(bytes);
    let empty = bytes.is_empty();
    body.split(|&b| b == b'\n').filter(move |_| !empty).enumerate().map(|(i, raw)| {
        let raw = raw.strip_suffix(b"\r").unwrap_or(raw);
        let line = std::str::from_utf8(raw).map_err(|_| error_at(i + 1, "not valid UTF-8 text"));
        (i + 1, line)
    })
}

fn parse_numbers<const N: usize>(
    words: &mut std::str::SplitWhitespace<'_>,
    line: usize,
    what: &str,
) -> Result<[f32; N]> {
    let mut values = [0f32; N];
    for (k, value) in values.iter_mut().enumerate() {
        let word = words
            .next()
            .ok_or_else(|| error_at(line, format!("{what} needs {N} numbers, found {k}")))?;
        *value = word
            .parse()
            .map_err(|_| error_at(line, format!("{what} has a coordinate {word:?} that is not a number")))?;
    }
    Ok(values)
}

/// Resolves one OBJ index (1-based, or negative relative to the elements so far)
/// to a 0-based index, checking it against the `count` elements defined so far.
fn resolve_index(word: &str, count: usize, line: usize, (what, plural): (&str, &str)) -> Result<usize> {
    let value: i64 = word
        .parse()
        .map_err(|_| error_at(line, format!("{what} index {word:?} is not an integer")))?;
    let resolved = if value > 0 {
        (value - 1) as u64
    } else if value < 0 {
        (count as i64).checked_add(value).filter(|&r| r >= 0).map(|r| r as u64).unwrap_or(u64::MAX)
    } else {
        return Err(error_at(line, format!("{what} index 0 is invalid (OBJ indices start at 1)")));
    };
    if resolved >= count as u64 {
        return Err(error_at(line, format!("{what} index {value} out of range for {count} {plural}")));
    }
    Ok(resolved as usize)
}

/// Checks one corner `v`, `v/vt`, `v//vn` or `v/vt/vn` against the counts so far.
fn check_corner(word: &str, counts: [usize; 3], line: usize) -> Result<()> {
    let mut parts = word.split('/');
    let names = [("vertex", "vertices"), ("texture coordinate", "texture coordinates"), ("normal", "normals")];
    for (slot, name) in names.iter().enumerate() {
        match parts.next() {
            Some("") if slot > 0 => {}
            Some(part) => {
                resolve_index(part, counts[slot], line, *name)?;
            }
            None => break,
        }
    }
    if parts.next().is_some() {
        return Err(error_at(line, format!("face corner {word:?} has more than three parts")));
    }
    Ok(())
}

/// Validation pass and normalisation for tobj (see the module comment).
fn prepare(bytes: &[u8]) -> Result<Prepared> {
    let mut body = String::with_capacity(bytes.len() + bytes.len() / 8);
    let [mut vertices, mut texcoords, mut normals] = [0usize; 3];
    for (number, line) in lines(bytes) {
        let line = line?;
        let mut words = line.split_whitespace();
        match words.next() {
            Some("v") => {
                let xyz = parse_numbers::<3>(&mut words, number, "vertex")?;
                let rest: Vec<&str> = words.collect();
                match rest.len() {
                    0 => body.push_str(line),
                    // A homogeneous w: tobj divides by it.
                    1 => {
                        let w: f32 = rest[0].parse().map_err(|_| {
                            error_at(number, format!("vertex weight {:?} is not a number", rest[0]))
                        })?;
                        if w == 0.0 {
                            return Err(error_at(number, "vertex weight w is 0"));
                        }
                        body.push_str(line);
                    }
                    // Vertex colours: dropped, so files that colour only some vertices load.
                    3 => {
                        use std::fmt::Write as _;
                        let _ = write!(body, "v {} {} {}", xyz[0], xyz[1], xyz[2]);
                    }
                    n => {
                        return Err(error_at(
                            number,
                            format!("vertex has {} numbers; expected 3, 4 (with w) or 6 (with colour)", n + 3),
                        ))
                    }
                }
                vertices += 1;
            }
            Some("vn") => {
                parse_numbers::<3>(&mut words, number, "normal")?;
                normals += 1;
                body.push_str(line);
            }
            Some("vt") => {
                texcoords += 1;
                body.push('#');
            }
            Some("f") => {
                let mut corners = 0usize;
                for word in words {
                    check_corner(word, [vertices, texcoords, normals], number)?;
                    corners += 1;
                }
                if corners < 3 {
                    return Err(error_at(number, format!("face has {corners} vertices; a face needs at least 3")));
                }
                body.push_str(line);
            }
            Some("l") | Some("p") => {
                for word in words {
                    check_corner(word, [vertices, texcoords, normals], number)?;
                }
                body.push('#');
            }
            Some("o") | Some("g") | Some("usemtl") | Some("mtllib") => body.push('#'),
            _ => body.push_str(line),
        }
        body.push('\n');
    }
    if vertices > u32::MAX as usize {
        return Err(MeshError::parse(FORMAT, format!("{vertices} vertices exceed the u32 index range")));
    }
    let (forcing, forcing_triangles) = match vertices {
        0 => (String::new(), 0),
        1 => ("f 1 1 1\n".to_owned(), 1),
        2 => ("f 1 2 1\n".to_owned(), 1),
        n => {
            let mut line = String::with_capacity(2 + n * 8);
            line.push('f');
            for i in 1..=n {
                use std::fmt::Write as _;
                let _ = write!(line, " {i}");
            }
            line.push('\n');
            (line, n - 2)
        }
    };
    Ok(Prepared { text: forcing + &body, vertex_count: vertices, forcing_triangles })
}

/// Reads an OBJ mesh (see the module comment for what is kept exactly).
pub fn read(bytes: &[u8]) -> Result<Mesh> {
    let prepared = prepare(bytes)?;
    // `..Default::default()` stays for the fields tobj's optional features add.
    #[allow(clippy::needless_update)]
    let options = tobj::LoadOptions {
        single_index: false,
        triangulate: true,
        ignore_points: true,
        ignore_lines: true,
        ..Default::default()
    };
    let mut reader = std::io::Cursor::new(prepared.text.as_bytes());
    // Materials are irrelevant to geometry, and `mtllib` lines were removed anyway.
    let (models, _materials) = tobj::load_obj_buf(&mut reader, &options, |_| Err(tobj::LoadError::OpenFileFailed))
        .map_err(|e| MeshError::parse(FORMAT, e.to_string()))?;
    let n = prepared.vertex_count;
    let Some(model) = models.into_iter().find(|m| !m.mesh.positions.is_empty()) else {
        return Ok(Mesh::default());
    };
    let tmesh = model.mesh;
    if tmesh.positions.len() != 3 * n || tmesh.indices.len() % 3 != 0 {
        return Err(MeshError::parse(
            FORMAT,
            format!("tobj returned {} coordinates for {n} vertices", tmesh.positions.len()),
        ));
    }
    let positions: Vec<Vec3> = tmesh.positions.chunks_exact(3).map(Vec3::from_slice).collect();
    let skip_corners = 3 * prepared.forcing_triangles;
    let triangles: Vec<[u32; 3]> = tmesh.indices[skip_corners.min(tmesh.indices.len())..]
        .chunks_exact(3)
        .map(|t| [t[0], t[1], t[2]])
        .collect();
    let normals = per_vertex_normals(&tmesh, skip_corners, n);
    Ok(Mesh { positions, triangles, normals })
}

/// Per-vertex normals when the faces give every vertex one (the first corner's wins,
/// as `vn` is per corner in OBJ); `None` otherwise.
fn per_vertex_normals(tmesh: &tobj::Mesh, skip_corners: usize, vertex_count: usize) -> Option<Vec<Vec3>> {
    if tmesh.normals.is_empty() || tmesh.normal_indices.len() != tmesh.indices.len() {
        return None;
    }
    let mut normals: Vec<Option<Vec3>> = vec![None; vertex_count];
    for (&v, &vn) in tmesh.indices.iter().zip(&tmesh.normal_indices).skip(skip_corners) {
        let slot = normals.get_mut(v as usize)?;
        if slot.is_none() {
            let k = 3 * vn as usize;
            *slot = Some(Vec3::from_slice(tmesh.normals.get(k..k + 3)?));
        }
    }
    normals.into_iter().collect()
}

/// Reads the `v` lines as points; `vn` lines become their normals when there is
/// exactly one per `v` line (as point cloud exporters write them).
pub fn read_points(bytes: &[u8]) -> Result<PointCloud> {
    let mut positions = Vec::new();
    let mut normals = Vec::new();
    for (number, line) in lines(bytes) {
        let line = line?;
        let mut words = line.split_whitespace();
        match words.next() {
            Some("v") => positions.push(Vec3::from_array(parse_numbers::<3>(&mut words, number, "vertex")?)),
            Some("vn") => normals.push(Vec3::from_array(parse_numbers::<3>(&mut words, number, "normal")?)),
            _ => {}
        }
    }
    let normals = (!normals.is_empty() && normals.len() == positions.len()).then_some(normals);
    Ok(PointCloud { positions, normals })
}

/// Writes `v` (and `vn`, `vt` when given) lines and 1-based faces. Floats are
/// written in Rust's shortest round-trip form, so reading gives back the same bits.
pub fn write(out: &mut dyn Write, mesh: &Mesh, uvs: Option<&[[f32; 2]]>) -> std::io::Result<()> {
    writeln!(out, "# meshflow: {} vertices, {} triangles", mesh.vertex_count(), mesh.face_count())?;
    for p in &mesh.positions {
        writeln!(out, "v {} {} {}", p.x, p.y, p.z)?;
    }
    if let Some(uvs) = uvs {
        for [u, v] in uvs {
            writeln!(out, "vt {u} {v}")?;
        }
    }
    if let Some(normals) = &mesh.normals {
        for n in normals {
            writeln!(out, "vn {} {} {}", n.x, n.y, n.z)?;
        }
    }
    let has_normals = mesh.normals.is_some();
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| i as u64 + 1);
        match (uvs.is_some(), has_normals) {
            (false, false) => writeln!(out, "f {a} {b} {c}")?,
            (true, false) => writeln!(out, "f {a}/{a} {b}/{b} {c}/{c}")?,
            (false, true) => writeln!(out, "f {a}//{a} {b}//{b} {c}//{c}")?,
            (true, true) => writeln!(out, "f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}")?,
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read_str(text: &str) -> Result<Mesh> {
        read(text.as_bytes())
    }

    #[test]
    fn quads_and_polygons_fan_triangulate_in_file_order() {
        let m = read_str("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0.5 1.5 0\nf 1 2 3 4\nf 4 3 5\nf 1 2 3 5 4\n").unwrap();
        assert_eq!(m.vertex_count(), 5);
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3], [3, 2, 4], [0, 1, 2], [0, 2, 4], [0, 4, 3]]);
    }

    #[test]
    fn groups_share_vertices_and_file_order_is_kept() {
        // Two groups with materials sharing an edge, faces naming vertices out of order,
        // and an unused vertex: nothing is duplicated, renumbered or dropped.
        let text = "mtllib x.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nv 9 9 9\no a\nusemtl red\nf 4 3 2\ng b\nusemtl blue\nf 1 2 3\n";
        let m = read_str(text).unwrap();
        assert_eq!(m.vertex_count(), 5);
        assert_eq!(m.positions[3], Vec3::new(1.0, 1.0, 0.0));
        assert_eq!(m.positions[4], Vec3::splat(9.0));
        assert_eq!(m.triangles, vec![[3, 2, 1], [0, 1, 2]]);
    }

    #[test]
    fn relative_indices_texcoords_normals_and_colours() {
        let text = "v 0 0 0 1 0 0\nv 1 0 0\nv 0 2 0 2\nvt 0 0\nvt 1 0\nvn 0 0 1\nf -3/1/1 -2/2/1 -1/1/1\n";
        let m = read_str(text).unwrap();
        assert_eq!(m.triangles, vec![[0, 1, 2]]);
        assert_eq!(m.positions[2], Vec3::new(0.0, 1.0, 0.0), "w divides");
        assert_eq!(m.normals, Some(vec![Vec3::Z; 3]));
    }

    #[test]
    fn empty_and_vertex_only_files() {
        assert_eq!(read_str("").unwrap(), Mesh::default());
        assert_eq!(read_str("# nothing\n").unwrap(), Mesh::default());
        for n in 1..4 {
            let text = "v 1 2 3\n".repeat(n);
            let m = read_str(&text).unwrap();
            assert_eq!((m.vertex_count(), m.face_count()), (n, 0));
        }
    }

    #[test]
    fn errors_name_the_line_and_problem() {
        let cases = [
            ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "line 4", "out of range for 3 vertices"),
            ("v 0 0 0\nv 1 0 x\n", "line 2", "not a number"),
            ("v 0 0\n", "line 1", "needs 3 numbers"),
            ("v 0 0 0\nf 1 1\n", "line 2", "at least 3"),
            ("v 0 0 0\nf 0 1 1\n", "line 2", "start at 1"),
            ("v 0 0 0\nf 1/2 1 1\n", "line 2", "texture coordinate index 2"),
            ("v 0 0 0\nf 1//1 1 1\n", "line 2", "normal index 1"),
            ("v 0 0 0\nf -2 1 1\n", "line 2", "index -2"),
            ("v 0 0 0\nf 1/// 1 1\n", "line 2", "more than three parts"),
            ("v 0 0 0 0\n", "line 1", "w is 0"),
            ("v 0 0 0 1 1\n", "line 1", "5 numbers"),
            ("v 0 0 0\nf 1 a 1\n", "line 2", "not an integer"),
            ("v 0 0 0\nf 1 1 99999999999999999999999\n", "line 2", "not an integer"),
            ("v 0 0 0\nf 1 1 -9223372036854775808\n", "line 2", "out of range"),
            // tobj 4.0.5 alone panics on these (index arithmetic overflow in debug builds).
            ("vt 0 0\nv 0 0 0\nf 1/-5 1/1 1/1\n", "line 3", "texture coordinate index -5 out of range for 1"),
            ("vn 0 0 1\nv 0 0 0\nf 1//-9 1//1 1//1\n", "line 3", "normal index -9 out of range for 1 normals"),
        ];
        for (text, at, what) in cases {
            let e = read_str(text).unwrap_err().to_string();
            assert!(e.starts_with("OBJ parse error") && e.contains(at) && e.contains(what), "{text:?}: {e}");
        }
        let e = read(b"v 0 0 0\nv \xff 0 0\n").unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("UTF-8"), "{e}");
    }

    #[test]
    fn nan_coordinates_are_read_as_they_are() {
        let m = read_str("v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
        assert!(m.positions[0].x.is_nan());
        assert!(m.validate().is_err());
    }

    #[test]
    fn crlf_line_endings() {
        let m = read_str("v 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\nf 1 2 3\r\n").unwrap();
        assert_eq!(m.triangles, vec![[0, 1, 2]]);
    }

    #[test]
    fn points_from_v_and_vn_lines() {
        let p = read_points(b"v 0 0 0\nv 1 2 3\nvn 0 0 1\nvn 0 1 0\nf 1 2 2\n").unwrap();
        assert_eq!(p.positions, vec![Vec3::ZERO, Vec3::new(1.0, 2.0, 3.0)]);
        assert_eq!(p.normals, Some(vec![Vec3::Z, Vec3::Y]));
        let p = read_points(b"v 0 0 0\nv 1 2 3\nvn 0 0 1\n").unwrap();
        assert_eq!(p.normals, None);
        assert!(read_points(b"v 0 0\n").unwrap_err().to_string().contains("line 1"));
    }

    #[test]
    fn write_then_read_is_exact() {
        let mut m = crate::icosphere::icosphere(1).unwrap();
        m.positions[0] = Vec3::new(1e-30, -123456.79, f32::MIN_POSITIVE);
        let mut bytes = Vec::new();
        write(&mut bytes, &m, None).unwrap();
        assert_eq!(read(&bytes).unwrap(), m);
    }
}
