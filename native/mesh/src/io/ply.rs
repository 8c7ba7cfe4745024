//! PLY: ascii, binary little-endian and binary big-endian; vertices with optional
//! normals, faces as lists of any size (fan-triangulated) under `vertex_indices`
//! or `vertex_index`, with any integer count and index types. Other elements and
//! properties are read past and ignored.
use std::io::Write;

use glam::Vec3;

use crate::error::{MeshError, Result};
use crate::io::capped_capacity;
use crate::mesh::{Mesh, PointCloud};

const FORMAT: &str = "PLY";

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn from_name(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }
}

#[derive(Debug, Clone)]
enum PropertyType {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone)]
struct Property {
    name: String,
    kind: PropertyType,
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

impl Element {
    /// The fewest bytes one record can take, to cap allocations by what remains.
    fn min_record_bytes(&self, ascii: bool) -> usize {
        self.properties
            .iter()
            .map(|p| match (ascii, &p.kind) {
                // One digit and one separator per value.
                (true, _) => 2,
                (false, PropertyType::Scalar(s)) => s.size(),
                (false, PropertyType::List { count, .. }) => count.size(),
            })
            .sum()
    }

    fn scalar_index(&self, name: &str) -> Option<usize> {
        self.properties.iter().position(|p| p.name == name && matches!(p.kind, PropertyType::Scalar(_)))
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    /// Byte offset of the body and the number of header lines (for ascii line numbers).
    body_offset: usize,
    header_lines: usize,
}

fn header_error(line: usize, message: impl Into<String>) -> MeshError {
    MeshError::parse_at(FORMAT, format!("header line {line}"), message)
}

fn parse_header(bytes: &[u8]) -> Result<Header> {
    let mut offset = 0usize;
    let mut number = 0usize;
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        let Some(len) = bytes[offset..].iter().position(|&b| b == b'\n') else {
            return Err(MeshError::parse(FORMAT, "the header has no end_header line"));
        };
        number += 1;
        let raw = &bytes[offset..offset + len];
        offset += len + 1;
        let raw = raw.strip_suffix(b"\r").unwrap_or(raw);
        let line = std::str::from_utf8(raw).map_err(|_| header_error(number, "not valid UTF-8 text"))?;
        if number == 1 {
            if line.trim() != "ply" {
                return Err(MeshError::parse(FORMAT, "not a PLY file (the first line is not \"ply\")"));
            }
            continue;
        }
        let mut words = line.split_whitespace();
        match words.next() {
            Some("format") => {
                encoding = Some(match words.next() {
                    Some("ascii") => Encoding::Ascii,
                    Some("binary_little_endian") => Encoding::BinaryLittleEndian,
                    Some("binary_big_endian") => Encoding::BinaryBigEndian,
                    other => return Err(header_error(number, format!("unknown format {:?}", other.unwrap_or("")))),
                });
            }
            Some("element") => {
                let name = words.next().ok_or_else(|| header_error(number, "element without a name"))?;
                let count_word = words.next().ok_or_else(|| header_error(number, format!("element {name} has no count")))?;
                let count = count_word
                    .parse::<usize>()
                    .map_err(|_| header_error(number, format!("element {name} has a bad count {count_word:?}")))?;
                elements.push(Element { name: name.to_owned(), count, properties: Vec::new() });
            }
            Some("property") => {
                let element = elements
                    .last_mut()
                    .ok_or_else(|| header_error(number, "property before any element"))?;
                let type_word = words.next().unwrap_or("");
                let scalar = |word: &str| {
                    Scalar::from_name(word).ok_or_else(|| header_error(number, format!("unknown property type {word:?}")))
                };
                let kind = if type_word == "list" {
                    let count = scalar(words.next().unwrap_or(""))?;
                    let item = scalar(words.next().unwrap_or(""))?;
                    if !count.is_integer() {
                        return Err(header_error(number, "a list count must have an integer type"));
                    }
                    PropertyType::List { count, item }
                } else {
                    PropertyType::Scalar(scalar(type_word)?)
                };
                let name = words.next().ok_or_else(|| header_error(number, "property without a name"))?;
                element.properties.push(Property { name: name.to_owned(), kind });
            }
            Some("end_header") => break,
            Some("comment") | Some("obj_info") | None => {}
            Some(other) => return Err(header_error(number, format!("unknown header keyword {other:?}"))),
        }
    }
    let encoding = encoding.ok_or_else(|| MeshError::parse(FORMAT, "the header has no format line"))?;
    Ok(Header { encoding, elements, body_offset: offset, header_lines: number })
}

/// The body as a stream of numbers, whatever the encoding.
trait Values {
    fn read(&mut self, kind: Scalar) -> Result<f64>;
    /// A cheap marker of the current position; turned into words only for an error.
    fn mark(&self) -> Mark;
    fn describe(&self, mark: Mark) -> String;
    fn remaining_bytes(&self) -> usize;
}

/// Byte offset in the body and, for ascii, the line reached there.
#[derive(Clone, Copy)]
struct Mark {
    pos: usize,
    line: usize,
}

struct BinaryValues<'a> {
    bytes: &'a [u8],
    pos: usize,
    big_endian: bool,
    /// Where the body starts in the file, so that errors give file offsets.
    body_offset: usize,
}

impl BinaryValues<'_> {
    fn take<const N: usize>(&mut self) -> Result<[u8; N]> {
        let Some(chunk) = self.bytes.get(self.pos..self.pos + N) else {
            return Err(MeshError::parse_at(
                FORMAT,
                self.describe(self.mark()),
                "the file ends before the data the header announces",
            ));
        };
        self.pos += N;
        let mut array: [u8; N] = chunk.try_into().expect("slice of length N");
        if self.big_endian {
            array.reverse();
        }
        Ok(array)
    }
}

impl Values for BinaryValues<'_> {
    fn read(&mut self, kind: Scalar) -> Result<f64> {
        // Bytes are in little-endian order here (`take` reverses big-endian data).
        Ok(match kind {
            Scalar::I8 => i8::from_le_bytes(self.take()?) as f64,
            Scalar::U8 => u8::from_le_bytes(self.take()?) as f64,
            Scalar::I16 => i16::from_le_bytes(self.take()?) as f64,
            Scalar::U16 => u16::from_le_bytes(self.take()?) as f64,
            Scalar::I32 => i32::from_le_bytes(self.take()?) as f64,
            Scalar::U32 => u32::from_le_bytes(self.take()?) as f64,
            Scalar::F32 => f32::from_le_bytes(self.take()?) as f64,
            Scalar::F64 => f64::from_le_bytes(self.take()?),
        })
    }

    fn mark(&self) -> Mark {
        Mark { pos: self.pos, line: 0 }
    }

    fn describe(&self, mark: Mark) -> String {
        format!("byte {}", self.body_offset + mark.pos)
    }

    fn remaining_bytes(&self) -> usize {
        self.bytes.len().saturating_sub(self.pos)
    }
}

/// The ASCII body's values: the shared token scanner.
use super::tokens::Tokens as AsciiValues;

impl Values for AsciiValues<'_> {
    fn read(&mut self, kind: Scalar) -> Result<f64> {
        let line = self.line;
        let token = self.next_token().ok_or_else(|| {
            MeshError::parse_at(FORMAT, format!("line {line}"), "the file ends before the data the header announces")
        })?;
        let line = self.line;
        let text = std::str::from_utf8(token).unwrap_or("");
        let bad = || MeshError::parse_at(FORMAT, format!("line {line}"), format!("{text:?} is not a valid {kind:?} value"));
        if kind.is_integer() {
            let value: i64 = text.parse().map_err(|_| bad())?;
            let (lo, hi) = match kind {
                Scalar::I8 => (i8::MIN as i64, i8::MAX as i64),
                Scalar::U8 => (0, u8::MAX as i64),
                Scalar::I16 => (i16::MIN as i64, i16::MAX as i64),
                Scalar::U16 => (0, u16::MAX as i64),
                Scalar::I32 => (i32::MIN as i64, i32::MAX as i64),
                _ => (0, u32::MAX as i64),
            };
            if !(lo..=hi).contains(&value) {
                return Err(bad());
            }
            Ok(value as f64)
        } else {
            text.parse::<f64>().map_err(|_| bad())
        }
    }

    fn mark(&self) -> Mark {
        Mark { pos: self.pos, line: self.line }
    }

    /// The line of the token after the mark (the whitespace before it may end lines).
    fn describe(&self, mark: Mark) -> String {
        let ahead = &self.bytes[mark.pos.min(self.bytes.len())..];
        let newlines = ahead.iter().take_while(|b| b.is_ascii_whitespace()).filter(|&&b| b == b'\n').count();
        format!("line {}", mark.line + newlines)
    }

    fn remaining_bytes(&self) -> usize {
        self.bytes.len().saturating_sub(self.pos)
    }
}

/// What a reader wants from the file.
struct Wanted {
    faces: bool,
}

struct Parsed {
    positions: Vec<Vec3>,
    normals: Option<Vec<Vec3>>,
    triangles: Vec<[u32; 3]>,
}

fn parse(bytes: &[u8], wanted: Wanted) -> Result<Parsed> {
    let header = parse_header(bytes)?;
    let body = &bytes[header.body_offset..];
    match header.encoding {
        Encoding::Ascii => {
            let mut values = AsciiValues { bytes: body, pos: 0, line: header.header_lines + 1 };
            parse_body(&header, &mut values, true, wanted)
        }
        Encoding::BinaryLittleEndian | Encoding::BinaryBigEndian => {
            let big_endian = header.encoding == Encoding::BinaryBigEndian;
            let mut values = BinaryValues { bytes: body, pos: 0, big_endian, body_offset: header.body_offset };
            parse_body(&header, &mut values, false, wanted)
        }
    }
}

fn parse_body<V: Values>(header: &Header, values: &mut V, ascii: bool, wanted: Wanted) -> Result<Parsed> {
    for name in ["vertex", "face"] {
        if header.elements.iter().filter(|e| e.name == name).count() > 1 {
            return Err(MeshError::parse(FORMAT, format!("the header declares the {name} element twice")));
        }
    }
    let vertex_element = header
        .elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| MeshError::parse(FORMAT, "the header declares no vertex element"))?;
    let face_element = header.elements.iter().position(|e| e.name == "face").filter(|_| wanted.faces);
    let last_needed = face_element.unwrap_or(0).max(vertex_element);
    let vertex_count = header.elements[vertex_element].count;
    if face_element.is_some() && vertex_count > u32::MAX as usize {
        return Err(MeshError::parse(FORMAT, format!("{vertex_count} vertices exceed the u32 index range")));
    }

    let mut parsed = Parsed { positions: Vec::new(), normals: None, triangles: Vec::new() };
    let mut polygon: Vec<u32> = Vec::new();
    for (index, element) in header.elements.iter().enumerate().take(last_needed + 1) {
        let capacity = capped_capacity(element.count, values.remaining_bytes(), element.min_record_bytes(ascii));
        if index == vertex_element {
            read_vertices(element, values, capacity, &mut parsed)?;
        } else if Some(index) == face_element {
            let list = element
                .properties
                .iter()
                .position(|p| {
                    (p.name == "vertex_indices" || p.name == "vertex_index") && matches!(p.kind, PropertyType::List { .. })
                })
                .ok_or_else(|| MeshError::parse(FORMAT, "the face element has no vertex_indices list"))?;
            parsed.triangles.reserve(capacity);
            for face in 0..element.count {
                for (k, property) in element.properties.iter().enumerate() {
                    if k == list {
                        read_polygon(values, property, vertex_count, face, &mut polygon)?;
                        let [first, rest @ ..] = polygon.as_slice() else { unreachable!("polygons have 3 or more corners") };
                        parsed.triangles.extend(rest.windows(2).map(|w| [*first, w[0], w[1]]));
                    } else {
                        skip_property(values, property)?;
                    }
                }
            }
        } else if !element.properties.is_empty() {
            // (An element without properties takes no bytes: nothing to read, however
            // large its count.)
            for _ in 0..element.count {
                for property in &element.properties {
                    skip_property(values, property)?;
                }
            }
        }
    }
    Ok(parsed)
}

fn read_vertices<V: Values>(element: &Element, values: &mut V, capacity: usize, parsed: &mut Parsed) -> Result<()> {
    let axis = |name: &str| {
        element
            .scalar_index(name)
            .ok_or_else(|| MeshError::parse(FORMAT, format!("the vertex element has no {name} property")))
    };
    let xyz = [axis("x")?, axis("y")?, axis("z")?];
    let normal_slots = [element.scalar_index("nx"), element.scalar_index("ny"), element.scalar_index("nz")];
    let nxyz = match normal_slots {
        [Some(a), Some(b), Some(c)] => Some([a, b, c]),
        _ => None,
    };
    let mut row = vec![0f64; element.properties.len()];
    parsed.positions.reserve(capacity);
    let mut normals = nxyz.map(|_| Vec::with_capacity(capacity));
    for _ in 0..element.count {
        for (k, property) in element.properties.iter().enumerate() {
            match property.kind {
                PropertyType::Scalar(kind) => row[k] = values.read(kind)?,
                PropertyType::List { .. } => skip_property(values, property)?,
            }
        }
        let vec3 = |slots: [usize; 3]| Vec3::new(row[slots[0]] as f32, row[slots[1]] as f32, row[slots[2]] as f32);
        parsed.positions.push(vec3(xyz));
        if let (Some(normals), Some(slots)) = (normals.as_mut(), nxyz) {
            normals.push(vec3(slots));
        }
    }
    parsed.normals = normals;
    Ok(())
}

fn read_list_count<V: Values>(values: &mut V, count: Scalar) -> Result<usize> {
    let at = values.mark();
    let n = values.read(count)?;
    if n < 0.0 {
        return Err(MeshError::parse_at(FORMAT, values.describe(at), format!("negative list length {n}")));
    }
    Ok(n as usize)
}

fn read_polygon<V: Values>(
    values: &mut V,
    property: &Property,
    vertex_count: usize,
    face: usize,
    polygon: &mut Vec<u32>,
) -> Result<()> {
    let PropertyType::List { count, item } = property.kind else { unreachable!("checked to be a list") };
    let at = values.mark();
    let n = read_list_count(values, count)?;
    if n < 3 {
        return Err(MeshError::parse_at(
            FORMAT,
            values.describe(at),
            format!("face {face} has {n} vertices; a face needs at least 3"),
        ));
    }
    polygon.clear();
    polygon.reserve(capped_capacity(n, values.remaining_bytes(), if item.size() > 1 { item.size() } else { 1 }));
    for _ in 0..n {
        let at = values.mark();
        let index = values.read(item)?;
        if !(index >= 0.0 && index < vertex_count as f64 && index.fract() == 0.0) {
            return Err(MeshError::parse_at(
                FORMAT,
                values.describe(at),
                format!("face {face} index {index} out of range for {vertex_count} vertices"),
            ));
        }
        polygon.push(index as u32);
    }
    Ok(())
}

fn skip_property<V: Values>(values: &mut V, property: &Property) -> Result<()> {
    match property.kind {
        PropertyType::Scalar(kind) => {
            values.read(kind)?;
        }
        PropertyType::List { count, item } => {
            let n = read_list_count(values, count)?;
            for _ in 0..n {
                values.read(item)?;
            }
        }
    }
    Ok(())
}

/// Reads a PLY mesh: vertices (with normals when all of `nx ny nz` are there) and faces.
pub fn read_mesh(bytes: &[u8]) -> Result<Mesh> {
    let parsed = parse(bytes, Wanted { faces: true })?;
    Ok(Mesh { positions: parsed.positions, triangles: parsed.triangles, normals: parsed.normals })
}

/// Reads the vertex element of a PLY as points (faces, if any, are not read).
pub fn read_points(bytes: &[u8]) -> Result<PointCloud> {
    let parsed = parse(bytes, Wanted { faces: false })?;
    Ok(PointCloud { positions: parsed.positions, normals: parsed.normals })
}

fn write_header(out: &mut dyn Write, vertices: usize, normals: bool, faces: Option<usize>) -> std::io::Result<()> {
    writeln!(out, "ply\nformat binary_little_endian 1.0\ncomment written by meshflow")?;
    writeln!(out, "element vertex {vertices}\nproperty float x\nproperty float y\nproperty float z")?;
    if normals {
        writeln!(out, "property float nx\nproperty float ny\nproperty float nz")?;
    }
    if let Some(faces) = faces {
        writeln!(out, "element face {faces}\nproperty list uchar uint vertex_indices")?;
    }
    writeln!(out, "end_header")
}

fn write_vertices(out: &mut dyn Write, positions: &[Vec3], normals: Option<&[Vec3]>) -> std::io::Result<()> {
    let mut record = Vec::with_capacity(24);
    for (i, p) in positions.iter().enumerate() {
        record.clear();
        let normal = normals.map(|n| n[i]);
        for v in [Some(*p), normal].into_iter().flatten() {
            for c in v.to_array() {
                record.extend_from_slice(&c.to_le_bytes());
            }
        }
        out.write_all(&record)?;
    }
    Ok(())
}

/// Binary little-endian PLY: float positions (and normals), uchar/uint triangle lists.
pub fn write_mesh(out: &mut dyn Write, mesh: &Mesh) -> std::io::Result<()> {
    write_header(out, mesh.vertex_count(), mesh.normals.is_some(), Some(mesh.face_count()))?;
    write_vertices(out, &mesh.positions, mesh.normals.as_deref())?;
    let mut record = [0u8; 13];
    record[0] = 3;
    for t in &mesh.triangles {
        for (k, v) in t.iter().enumerate() {
            record[1 + 4 * k..5 + 4 * k].copy_from_slice(&v.to_le_bytes());
        }
        out.write_all(&record)?;
    }
    Ok(())
}

pub fn write_points(out: &mut dyn Write, points: &PointCloud) -> std::io::Result<()> {
    write_header(out, points.len(), points.normals.is_some(), None)?;
    write_vertices(out, &points.positions, points.normals.as_deref())
}

#[cfg(test)]
mod tests {
    use super::*;

    const SQUARE_ASCII: &str = "ply\nformat ascii 1.0\ncomment a square and a pentagon\n\
element vertex 6\nproperty float x\nproperty float y\nproperty float z\n\
element face 2\nproperty list uchar int vertex_indices\nend_header\n\
0 0 0\n1 0 0\n1 1 0\n0 1 0\n2 0 0\n2 1 0\n4 0 1 2 3\n5 1 4 5 2 3\n";

    #[test]
    fn ascii_polygons_fan_triangulate() {
        let m = read_mesh(SQUARE_ASCII.as_bytes()).unwrap();
        assert_eq!(m.vertex_count(), 6);
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2], [1, 2, 3]]);
        assert_eq!(m.normals, None);
    }

    fn binary_header(format: &str, count_type: &str, index_type: &str, name: &str, extra: &str) -> String {
        format!(
            "ply\nformat {format} 1.0\nelement vertex 4\nproperty double x\nproperty double y\nproperty double z\n\
property float nx\nproperty float ny\nproperty float nz\n{extra}element face 2\nproperty list {count_type} {index_type} {name}\n\
property uchar flags\nend_header\n"
        )
    }

    fn binary_square(big_endian: bool, count_type: Scalar, index_type: Scalar, name: &str, extra: &str) -> Vec<u8> {
        let names = |s: Scalar| match s {
            Scalar::U8 => "uchar",
            Scalar::I32 => "int",
            Scalar::U32 => "uint",
            Scalar::U16 => "ushort",
            _ => unreachable!(),
        };
        let format = if big_endian { "binary_big_endian" } else { "binary_little_endian" };
        let mut bytes = binary_header(format, names(count_type), names(index_type), name, extra).into_bytes();
        let put = |bytes: &mut Vec<u8>, kind: Scalar, v: f64| {
            let mut b = match kind {
                Scalar::U8 => vec![v as u8],
                Scalar::U16 => (v as u16).to_le_bytes().to_vec(),
                Scalar::I32 => (v as i32).to_le_bytes().to_vec(),
                Scalar::U32 => (v as u32).to_le_bytes().to_vec(),
                Scalar::F32 => (v as f32).to_le_bytes().to_vec(),
                Scalar::F64 => v.to_le_bytes().to_vec(),
                _ => unreachable!(),
            };
            if big_endian {
                b.reverse();
            }
            bytes.extend_from_slice(&b);
        };
        for p in [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]] {
            for c in p {
                put(&mut bytes, Scalar::F64, c);
            }
            for c in [0.0, 0.0, 1.0] {
                put(&mut bytes, Scalar::F32, c);
            }
        }
        if !extra.is_empty() {
            // One "edge" record: two ints.
            put(&mut bytes, Scalar::I32, 0.0);
            put(&mut bytes, Scalar::I32, 1.0);
        }
        for face in [[0.0, 1.0, 2.0], [0.0, 2.0, 3.0]] {
            put(&mut bytes, count_type, 3.0);
            for v in face {
                put(&mut bytes, index_type, v);
            }
            put(&mut bytes, Scalar::U8, 7.0);
        }
        bytes
    }

    #[test]
    fn binary_variants_read_alike() {
        let edge = "element edge 1\nproperty int vertex1\nproperty int vertex2\n";
        for big_endian in [false, true] {
            for (count, index) in [(Scalar::U8, Scalar::I32), (Scalar::U8, Scalar::U32), (Scalar::I32, Scalar::U16)] {
                for name in ["vertex_indices", "vertex_index"] {
                    for extra in ["", edge] {
                        let bytes = binary_square(big_endian, count, index, name, extra);
                        let m = read_mesh(&bytes).unwrap_or_else(|e| panic!("{big_endian} {count:?} {index:?} {name}: {e}"));
                        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3]]);
                        assert_eq!(m.positions[2], Vec3::new(1.0, 1.0, 0.0));
                        assert_eq!(m.normals, Some(vec![Vec3::Z; 4]));
                    }
                }
            }
        }
    }

    #[test]
    fn points_ignore_faces() {
        let p = read_points(SQUARE_ASCII.as_bytes()).unwrap();
        assert_eq!(p.len(), 6);
        let bytes = binary_square(false, Scalar::U8, Scalar::I32, "vertex_indices", "");
        let p = read_points(&bytes).unwrap();
        assert_eq!(p.normals, Some(vec![Vec3::Z; 4]));
        // A bad face does not matter to a point reader.
        let text = SQUARE_ASCII.replace("4 0 1 2 3", "4 0 1 2 99");
        assert_eq!(read_points(text.as_bytes()).unwrap().len(), 6);
    }

    #[test]
    fn malformed_inputs_are_errors_that_say_where() {
        let cases: Vec<(String, &str)> = vec![
            (SQUARE_ASCII.replace("4 0 1 2 3", "4 0 1 2 9"), "line 17: face 0 index 9 out of range for 6 vertices"),
            (SQUARE_ASCII.replace("4 0 1 2 3", "4 0 1 2 -1"), "line 17"),
            (SQUARE_ASCII.replace("4 0 1 2 3", "2 0 1"), "line 17: face 0 has 2 vertices"),
            (SQUARE_ASCII.replace("1 1 0\n0 1 0", "1 1 x\n0 1 0"), "line 13"),
            (SQUARE_ASCII.replace("element face 2", "element face 3"), "ends before"),
            (SQUARE_ASCII.replace("element face 2", "element face -2"), "bad count"),
            (SQUARE_ASCII.replace("element face 2", "element face 99999999999999999999999"), "bad count"),
            (SQUARE_ASCII.replace("format ascii", "format nonsense"), "unknown format"),
            (SQUARE_ASCII.replace("property float z", "property quad z"), "unknown property type"),
            (SQUARE_ASCII.replace("property float z", "property float w"), "no z property"),
            (SQUARE_ASCII.replace("vertex_indices", "corners"), "no vertex_indices"),
            (SQUARE_ASCII.replace("end_header", "end_headr"), "unknown header keyword"),
            (SQUARE_ASCII.replace("end_header\n", ""), "unknown header keyword"),
            (SQUARE_ASCII.replace("ply\n", "plx\n"), "not a PLY file"),
            // A fuzzing find: a property-less vertex element before the real one; skipping it
            // would leave faces that name vertices never read.
            (SQUARE_ASCII.replace("comment a square and a pentagon", "element vertex 4"), "vertex element twice"),
            (SQUARE_ASCII.replace("element face 2", "element face 2\nelement face 0"), "face element twice"),
            (SQUARE_ASCII.replace("property float x\nproperty float y\nproperty float z\n", ""), "no x property"),
            (SQUARE_ASCII.replace("property list uchar int", "property list float int"), "integer type"),
            ("ply\nformat ascii 1.0\n".to_owned(), "no end_header"),
            ("ply\nelement vertex 0\nend_header\n".to_owned(), "no format line"),
        ];
        for (text, expected) in cases {
            let e = read_mesh(text.as_bytes()).unwrap_err().to_string();
            assert!(e.starts_with("PLY parse error") && e.contains(expected), "{expected}: {e}");
        }
    }

    #[test]
    fn truncated_binary_and_lying_counts_fail_cleanly() {
        let bytes = binary_square(false, Scalar::U8, Scalar::I32, "vertex_indices", "");
        for cut in 0..bytes.len() {
            assert!(read_mesh(&bytes[..cut]).is_err(), "cut at {cut}");
        }
        // A header announcing 2^60 vertices and faces allocates nothing large and fails at once.
        let text = String::from_utf8_lossy(&bytes).replace("vertex 4", "vertex 1152921504606846976");
        let header_end = text.find("end_header\n").unwrap() + 11;
        let mut lying = text[..header_end].as_bytes().to_vec();
        lying.extend_from_slice(&bytes[bytes.len() - 20..]);
        let e = read_mesh(&lying).unwrap_err().to_string();
        assert!(e.contains("u32 index range"), "{e}");
        let e = read_points(&lying).unwrap_err().to_string();
        assert!(e.contains("ends before"), "{e}");
        // An element with no properties and an absurd count is skipped, not looped over.
        let empty = "ply\nformat ascii 1.0\nelement junk 18446744073709551615\nelement vertex 1\nproperty float x\n\
property float y\nproperty float z\nend_header\n1 2 3\n";
        assert_eq!(read_points(empty.as_bytes()).unwrap().positions, vec![Vec3::new(1.0, 2.0, 3.0)]);
    }

    #[test]
    fn write_then_read_is_exact() {
        let mut m = crate::icosphere::icosphere(1).unwrap();
        m.positions[0].y = f32::NAN;
        let mut bytes = Vec::new();
        write_mesh(&mut bytes, &m).unwrap();
        let back = read_mesh(&bytes).unwrap();
        assert!(back.positions[0].y.is_nan(), "NaN is read as it is");
        assert_eq!(back.triangles, m.triangles);
        assert_eq!(back.positions[1..], m.positions[1..]);
    }
}
