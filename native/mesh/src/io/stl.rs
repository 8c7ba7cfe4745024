//! STL, ascii and binary. STL is a triangle soup: every facet gets three new
//! vertices, nothing is welded (see [`crate::weld`]). Facet normals are not kept:
//! exporters often write zeros, and the checker derives orientation from the winding.
//!
//! Binary or ascii? Many binary files begin with "solid" too, so the header word
//! decides nothing alone. A file is binary when its size is exactly 84 + 50·n for the
//! count n in bytes 80..84 (an ascii file cannot match: ascii text there means a count
//! of at least 0x20202020, hundreds of millions of facets), or when it does not start
//! with "solid". Otherwise it is read as ascii.
use std::io::Write;

use glam::Vec3;

use crate::error::{MeshError, Result};
use crate::io::capped_capacity;
use crate::mesh::Mesh;

const FORMAT: &str = "STL";
const HEADER_BYTES: usize = 80;
const FACET_BYTES: usize = 50;

/// Whether `bytes` hold a binary STL (see the module comment).
pub fn is_binary(bytes: &[u8]) -> bool {
    if let Some(count) = binary_count(bytes) {
        if (count as u64) * FACET_BYTES as u64 + (HEADER_BYTES + 4) as u64 == bytes.len() as u64 {
            return true;
        }
    }
    let start = bytes.iter().position(|b| !b.is_ascii_whitespace()).unwrap_or(bytes.len());
    !bytes[start..].get(..5).is_some_and(|w| w.eq_ignore_ascii_case(b"solid"))
}

fn binary_count(bytes: &[u8]) -> Option<u32> {
    let count = bytes.get(HEADER_BYTES..HEADER_BYTES + 4)?;
    Some(u32::from_le_bytes(count.try_into().ok()?))
}

pub fn read(bytes: &[u8]) -> Result<Mesh> {
    if is_binary(bytes) {
        return read_binary(bytes);
    }
    match read_ascii(bytes) {
        // A binary file whose header starts with "solid" but whose size does not match
        // its count (truncated, or padded): its NUL bytes give it away, and the binary
        // reader's error (or its lenient reading of trailing padding) is the useful one.
        Err(_) if bytes.len() >= HEADER_BYTES + 4 && bytes[..HEADER_BYTES + 4].contains(&0) => read_binary(bytes),
        result => result,
    }
}

fn soup(positions: Vec<Vec3>) -> Result<Mesh> {
    if positions.len() > u32::MAX as usize {
        return Err(MeshError::parse(FORMAT, format!("{} vertices exceed the u32 index range", positions.len())));
    }
    let triangles = (0..positions.len() as u32 / 3).map(|f| [3 * f, 3 * f + 1, 3 * f + 2]).collect();
    Ok(Mesh::new(positions, triangles))
}

fn read_binary(bytes: &[u8]) -> Result<Mesh> {
    let count = binary_count(bytes).ok_or_else(|| {
        MeshError::parse(FORMAT, format!("a binary STL needs at least 84 bytes, this file has {}", bytes.len()))
    })? as usize;
    let body = &bytes[HEADER_BYTES + 4..];
    let needed = count as u64 * FACET_BYTES as u64;
    if (body.len() as u64) < needed {
        return Err(MeshError::parse(
            FORMAT,
            format!(
                "binary header announces {count} facets ({} bytes) but the file has {} bytes",
                needed + (HEADER_BYTES + 4) as u64,
                bytes.len()
            ),
        ));
    }
    // Trailing bytes after the announced facets are ignored, as other readers do.
    let mut positions = Vec::with_capacity(3 * count);
    for facet in body.chunks_exact(FACET_BYTES).take(count) {
        // 12 bytes of normal, 3 × 12 bytes of corners, 2 bytes of attributes.
        for corner in facet[12..48].chunks_exact(12) {
            let c = |k: usize| f32::from_le_bytes(corner[4 * k..4 * k + 4].try_into().expect("4 bytes"));
            positions.push(Vec3::new(c(0), c(1), c(2)));
        }
    }
    soup(positions)
}

use super::tokens::Tokens;

impl<'a> Tokens<'a> {
    /// The next token and the line it is on.
    fn next(&mut self) -> Option<(&'a [u8], usize)> {
        self.next_token().map(|token| (token, self.line))
    }

    /// Skips the rest of the line (the free-form name after `solid` / `endsolid`).
    fn skip_line(&mut self) {
        match self.bytes[self.pos..].iter().position(|&b| b == b'\n') {
            Some(n) => {
                self.pos += n + 1;
                self.line += 1;
            }
            None => self.pos = self.bytes.len(),
        }
    }

    fn error(&self, line: usize, message: impl Into<String>) -> MeshError {
        MeshError::parse_at(FORMAT, format!("line {line}"), message)
    }

    fn expect(&mut self, keyword: &str) -> Result<usize> {
        match self.next() {
            Some((word, line)) if word.eq_ignore_ascii_case(keyword.as_bytes()) => Ok(line),
            Some((word, line)) => {
                Err(self.error(line, format!("expected {keyword:?}, found {:?}", String::from_utf8_lossy(word))))
            }
            None => Err(self.error(self.line, format!("the file ends where {keyword:?} was expected"))),
        }
    }

    fn number(&mut self) -> Result<f32> {
        match self.next() {
            Some((word, line)) => std::str::from_utf8(word)
                .ok()
                .and_then(|w| w.parse().ok())
                .ok_or_else(|| self.error(line, format!("{:?} is not a number", String::from_utf8_lossy(word)))),
            None => Err(self.error(self.line, "the file ends where a number was expected")),
        }
    }
}

fn keyword_is(word: &[u8], keyword: &str) -> bool {
    word.eq_ignore_ascii_case(keyword.as_bytes())
}

/// `solid name` { `facet normal n n n` `outer loop` (`vertex x y z`){3,} `endloop`
/// `endfacet` } `endsolid [name]`, repeated for files with several solids.
/// Loops with more than three vertices are fan-triangulated.
fn read_ascii(bytes: &[u8]) -> Result<Mesh> {
    let mut tokens = Tokens { bytes, pos: 0, line: 1 };
    // About 250 bytes per facet in a typical ascii STL; 100 is a safe lower bound.
    let mut positions = Vec::with_capacity(capped_capacity(usize::MAX, bytes.len(), 100) * 3);
    let mut loop_corners: Vec<Vec3> = Vec::new();
    let mut solids = 0usize;
    while let Some((word, line)) = tokens.next() {
        if !keyword_is(word, "solid") {
            return Err(tokens.error(line, format!("expected \"solid\", found {:?}", String::from_utf8_lossy(word))));
        }
        solids += 1;
        tokens.skip_line();
        loop {
            let Some((word, line)) = tokens.next() else {
                return Err(tokens.error(tokens.line, "the file ends before \"endsolid\""));
            };
            if keyword_is(word, "endsolid") {
                tokens.skip_line();
                break;
            }
            if !keyword_is(word, "facet") {
                return Err(tokens.error(
                    line,
                    format!("expected \"facet\" or \"endsolid\", found {:?}", String::from_utf8_lossy(word)),
                ));
            }
            tokens.expect("normal")?;
            for _ in 0..3 {
                tokens.number()?;
            }
            tokens.expect("outer")?;
            tokens.expect("loop")?;
            loop_corners.clear();
            let facet_line = line;
            loop {
                match tokens.next() {
                    Some((word, _)) if keyword_is(word, "vertex") => {
                        let p = Vec3::new(tokens.number()?, tokens.number()?, tokens.number()?);
                        loop_corners.push(p);
                    }
                    Some((word, line)) if keyword_is(word, "endloop") => {
                        if loop_corners.len() < 3 {
                            return Err(tokens.error(
                                line,
                                format!("the facet from line {facet_line} has {} vertices, needs 3", loop_corners.len()),
                            ));
                        }
                        break;
                    }
                    Some((word, line)) => {
                        return Err(tokens.error(
                            line,
                            format!("expected \"vertex\" or \"endloop\", found {:?}", String::from_utf8_lossy(word)),
                        ))
                    }
                    None => return Err(tokens.error(tokens.line, "the file ends inside a facet")),
                }
            }
            tokens.expect("endfacet")?;
            for w in loop_corners[1..].windows(2) {
                positions.extend_from_slice(&[loop_corners[0], w[0], w[1]]);
            }
        }
    }
    if solids == 0 {
        return Err(MeshError::parse(FORMAT, "the file is empty"));
    }
    soup(positions)
}

/// Binary STL; facet normals from the winding (zero for degenerate facets).
pub fn write(out: &mut dyn Write, mesh: &Mesh) -> std::io::Result<()> {
    let count = u32::try_from(mesh.face_count())
        .map_err(|_| std::io::Error::other("too many triangles for a binary STL"))?;
    let mut header = [b' '; HEADER_BYTES];
    let title = b"binary STL written by meshflow";
    header[..title.len()].copy_from_slice(title);
    out.write_all(&header)?;
    out.write_all(&count.to_le_bytes())?;
    let mut record = [0u8; FACET_BYTES];
    for f in 0..mesh.face_count() {
        let corners = mesh.corners(f);
        let normal = mesh.face_cross(f).normalize_or_zero();
        for (k, v) in std::iter::once(normal).chain(corners).enumerate() {
            for (c, value) in v.to_array().iter().enumerate() {
                let at = 12 * k + 4 * c;
                record[at..at + 4].copy_from_slice(&value.to_le_bytes());
            }
        }
        out.write_all(&record)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const TRIANGLE_ASCII: &str = "solid tri\n  facet normal 0 0 1\n    outer loop\n      vertex 0 0 0\n\
      vertex 1 0 0\n      vertex 0 1 0\n    endloop\n  endfacet\nendsolid tri\n";

    fn binary_of(mesh: &Mesh, header_text: &[u8]) -> Vec<u8> {
        let mut bytes = Vec::new();
        write(&mut bytes, mesh).unwrap();
        bytes[..header_text.len()].copy_from_slice(header_text);
        bytes
    }

    #[test]
    fn ascii_reads_as_a_soup() {
        let m = read(TRIANGLE_ASCII.as_bytes()).unwrap();
        assert_eq!(m.positions, vec![Vec3::ZERO, Vec3::X, Vec3::Y]);
        assert_eq!(m.triangles, vec![[0, 1, 2]]);
        // Upper case, CRLF, two solids, a quad loop, no solid names.
        let text = TRIANGLE_ASCII.to_uppercase().replace('\n', "\r\n")
            + "solid\nfacet normal 0 0 0\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 1 1 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid\n";
        let m = read(text.as_bytes()).unwrap();
        assert_eq!(m.face_count(), 3);
        assert_eq!(m.vertex_count(), 9);
        assert_eq!(m.corners(2), [Vec3::ZERO, Vec3::new(1.0, 1.0, 0.0), Vec3::Y]);
    }

    #[test]
    fn binary_that_starts_with_solid_is_detected() {
        let sphere = crate::icosphere::icosphere(1).unwrap();
        for header in [&b"solid looks like ascii"[..], b"anything", b"   SOLID"] {
            let bytes = binary_of(&sphere, header);
            assert!(is_binary(&bytes));
            let m = read(&bytes).unwrap();
            assert_eq!(m.face_count(), sphere.face_count());
            assert_eq!(m.vertex_count(), 3 * sphere.face_count());
            for f in 0..sphere.face_count() {
                assert_eq!(m.corners(f), sphere.corners(f));
            }
        }
        assert!(!is_binary(TRIANGLE_ASCII.as_bytes()));
        // A binary file with trailing padding still reads, with or without "solid" first.
        for header in [&b"x"[..], b"solid"] {
            let mut padded = binary_of(&sphere, header);
            padded.extend_from_slice(&[0; 7]);
            assert_eq!(read(&padded).unwrap().face_count(), sphere.face_count());
        }
    }

    #[test]
    fn malformed_inputs_are_errors() {
        let sphere = crate::icosphere::icosphere(0).unwrap();
        let bytes = binary_of(&sphere, b"binary");
        for cut in 0..bytes.len() {
            let e = read(&bytes[..cut]).unwrap_err().to_string();
            assert!(e.starts_with("STL parse error"), "{e}");
        }
        let solid = binary_of(&sphere, b"solid x");
        let e = read(&solid[..solid.len() - 1]).unwrap_err().to_string();
        assert!(e.contains("announces 20 facets"), "a truncated binary file named solid: {e}");
        let mut lying = bytes.clone();
        lying[80..84].copy_from_slice(&u32::MAX.to_le_bytes());
        let e = read(&lying).unwrap_err().to_string();
        assert!(e.contains("announces 4294967295 facets"), "{e}");
        let cases = [
            (TRIANGLE_ASCII.replace("vertex 1 0 0", "vertex 1 x 0"), "line 5", "not a number"),
            (TRIANGLE_ASCII.replace("endsolid tri\n", ""), "line 9", "endsolid"),
            (TRIANGLE_ASCII.replace("      vertex 0 1 0\n", ""), "line 6", "has 2 vertices"),
            (TRIANGLE_ASCII.replace("outer loop", "outer lop"), "line 3", "expected \"loop\""),
            (TRIANGLE_ASCII.replace("endfacet", "endfct"), "line 8", "endfacet"),
            (TRIANGLE_ASCII.replace("facet normal", "fact normal"), "line 2", "expected \"facet\""),
            (TRIANGLE_ASCII[..60].to_owned(), "line", "ends"),
            (format!("{TRIANGLE_ASCII}garbage"), "line 10", "expected \"solid\""),
        ];
        for (text, at, what) in cases {
            let e = read(text.as_bytes()).unwrap_err().to_string();
            assert!(e.starts_with("STL parse error") && e.contains(at) && e.contains(what), "{what}: {e}");
        }
        assert!(read(b"solid\xff\xfe\nfacet\xff").is_err());
    }
}
