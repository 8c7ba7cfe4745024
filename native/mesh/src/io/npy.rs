//! NumPy `.npy` arrays of float32 or float64 (either byte order, C or Fortran order),
//! returned as C-order f32. Used for point clouds (N×3, or N×6 with normals) and for
//! any float tensor meshflow exchanges with Python.
use std::path::Path;

use glam::Vec3;

use crate::error::{MeshError, Result};
use crate::mesh::PointCloud;

const FORMAT: &str = "NPY";
const MAGIC: &[u8] = b"\x93NUMPY";

fn error(message: impl Into<String>) -> MeshError {
    MeshError::parse(FORMAT, message)
}

/// Reads a float32/float64 array as (shape, C-order f32 data).
pub fn read_f32(path: &Path) -> Result<(Vec<usize>, Vec<f32>)> {
    let bytes = std::fs::read(path).map_err(|source| MeshError::Io { path: path.to_owned(), source })?;
    parse_f32(&bytes)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Dtype {
    F16,
    F32,
    F64,
}

impl Dtype {
    fn size(&self) -> usize {
        match self {
            Dtype::F16 => 2,
            Dtype::F32 => 4,
            Dtype::F64 => 8,
        }
    }

    fn name(&self) -> &'static str {
        match self {
            Dtype::F16 => "float16",
            Dtype::F32 => "float32",
            Dtype::F64 => "float64",
        }
    }
}

/// IEEE 754 binary16 to f32, exactly (every half is representable as a single). The data
/// set stores its points as float16 (data/README.md), so its files can be fed as they are.
fn f16_to_f32(bits: u16) -> f32 {
    let sign = ((bits as u32) & 0x8000) << 16;
    let exponent = (bits >> 10) & 0x1f;
    let mantissa = (bits & 0x3ff) as u32;
    let magnitude = match exponent {
        // Zero and subnormals: mantissa × 2^-24.
        0 => {
            let value = mantissa as f32 * (1.0 / 16_777_216.0);
            return if sign != 0 { -value } else { value };
        }
        // Infinity and NaN keep their payload.
        0x1f => 0x7f80_0000 | (mantissa << 13),
        _ => (((exponent as u32) + 127 - 15) << 23) | (mantissa << 13),
    };
    f32::from_bits(sign | magnitude)
}

struct Header {
    dtype: Dtype,
    big_endian: bool,
    fortran_order: bool,
    shape: Vec<usize>,
}

/// Parses the bytes of a `.npy` file as (shape, C-order f32 data); float64 is rounded to f32.
pub fn parse_f32(bytes: &[u8]) -> Result<(Vec<usize>, Vec<f32>)> {
    if !bytes.starts_with(MAGIC) {
        return Err(error("not a .npy file (no \\x93NUMPY magic)"));
    }
    let (major, minor) = match bytes.get(6..8) {
        Some(&[major, minor]) => (major, minor),
        _ => return Err(error("the file ends inside the version")),
    };
    let (length_bytes, header_start) = match major {
        1 => (2usize, 10usize),
        2 | 3 => (4, 12),
        _ => return Err(error(format!("unsupported format version {major}.{minor}"))),
    };
    let length_field = bytes.get(8..8 + length_bytes).ok_or_else(|| error("the file ends inside the header length"))?;
    let header_len = length_field.iter().rev().fold(0usize, |acc, &b| (acc << 8) | b as usize);
    let header_end = header_start
        .checked_add(header_len)
        .filter(|&end| end <= bytes.len())
        .ok_or_else(|| error(format!("header length {header_len} runs past the end of the file")))?;
    let header_text = std::str::from_utf8(&bytes[header_start..header_end])
        .map_err(|_| error("the header is not valid text"))?;
    let header = parse_header(header_text)?;
    let count = header
        .shape
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| error(format!("shape {:?} has too many elements", header.shape)))?;
    let item = header.dtype.size();
    let data = &bytes[header_end..];
    if count.checked_mul(item) != Some(data.len()) {
        return Err(error(format!(
            "shape {:?} of {} needs {} data bytes, the file has {}",
            header.shape,
            header.dtype.name(),
            count.saturating_mul(item),
            data.len()
        )));
    }
    let values: Vec<f32> = match header.dtype {
        Dtype::F16 => data
            .chunks_exact(2)
            .map(|c| {
                let b: [u8; 2] = c.try_into().expect("2 bytes");
                f16_to_f32(if header.big_endian { u16::from_be_bytes(b) } else { u16::from_le_bytes(b) })
            })
            .collect(),
        Dtype::F32 => data
            .chunks_exact(4)
            .map(|c| {
                let b: [u8; 4] = c.try_into().expect("4 bytes");
                if header.big_endian { f32::from_be_bytes(b) } else { f32::from_le_bytes(b) }
            })
            .collect(),
        Dtype::F64 => data
            .chunks_exact(8)
            .map(|c| {
                let b: [u8; 8] = c.try_into().expect("8 bytes");
                (if header.big_endian { f64::from_be_bytes(b) } else { f64::from_le_bytes(b) }) as f32
            })
            .collect(),
    };
    let values = if header.fortran_order && header.shape.len() > 1 {
        fortran_to_c(&header.shape, &values)
    } else {
        values
    };
    Ok((header.shape, values))
}

/// Reorders column-major data to row-major.
fn fortran_to_c(shape: &[usize], data: &[f32]) -> Vec<f32> {
    // Fortran strides: the first axis varies fastest.
    let mut strides = vec![1usize; shape.len()];
    for axis in 1..shape.len() {
        strides[axis] = strides[axis - 1] * shape[axis - 1];
    }
    let mut index = vec![0usize; shape.len()];
    let mut out = Vec::with_capacity(data.len());
    for _ in 0..data.len() {
        out.push(data[index.iter().zip(&strides).map(|(i, s)| i * s).sum::<usize>()]);
        // Advance the C-order multi-index: the last axis varies fastest.
        for axis in (0..shape.len()).rev() {
            index[axis] += 1;
            if index[axis] < shape[axis] {
                break;
            }
            index[axis] = 0;
        }
    }
    out
}

/// The header is a Python dict literal, e.g. `{'descr': '<f4', 'fortran_order': False, 'shape': (3, 3), }`.
fn parse_header(text: &str) -> Result<Header> {
    let mut rest = text.trim();
    rest = rest
        .strip_prefix('{')
        .and_then(|r| r.strip_suffix('}'))
        .ok_or_else(|| error(format!("the header {text:?} is not a dict")))?;
    let mut descr = None;
    let mut fortran_order = None;
    let mut shape = None;
    loop {
        rest = rest.trim_start();
        if rest.is_empty() {
            break;
        }
        let (key, after) = quoted(rest).ok_or_else(|| error(format!("bad header key in {text:?}")))?;
        rest = after.trim_start().strip_prefix(':').ok_or_else(|| error(format!("no ':' after {key:?}")))?.trim_start();
        match key {
            "descr" => {
                let (value, after) = quoted(rest).ok_or_else(|| error("descr is not a string"))?;
                descr = Some(value.to_owned());
                rest = after;
            }
            "fortran_order" => {
                let (value, after) = if let Some(a) = rest.strip_prefix("True") {
                    (true, a)
                } else if let Some(a) = rest.strip_prefix("False") {
                    (false, a)
                } else {
                    return Err(error("fortran_order is not True or False"));
                };
                fortran_order = Some(value);
                rest = after;
            }
            "shape" => {
                let inner = rest.strip_prefix('(').ok_or_else(|| error("shape is not a tuple"))?;
                let close = inner.find(')').ok_or_else(|| error("shape tuple is not closed"))?;
                let dims = inner[..close]
                    .split(',')
                    .map(str::trim)
                    .filter(|d| !d.is_empty())
                    .map(|d| d.trim_end_matches('L').parse::<usize>().map_err(|_| error(format!("bad shape dimension {d:?}"))))
                    .collect::<Result<Vec<_>>>()?;
                shape = Some(dims);
                rest = &inner[close + 1..];
            }
            other => return Err(error(format!("unknown header key {other:?}"))),
        }
        rest = rest.trim_start();
        rest = rest.strip_prefix(',').unwrap_or(rest);
    }
    let descr = descr.ok_or_else(|| error("the header has no descr"))?;
    let (big_endian, dtype) = match descr.as_str() {
        "<f2" | "=f2" => (false, Dtype::F16),
        ">f2" => (true, Dtype::F16),
        "<f4" | "=f4" => (false, Dtype::F32),
        ">f4" => (true, Dtype::F32),
        "<f8" | "=f8" => (false, Dtype::F64),
        ">f8" => (true, Dtype::F64),
        other => return Err(error(format!("dtype {other:?} is not supported (expected float16, float32 or float64)"))),
    };
    Ok(Header {
        dtype,
        big_endian,
        fortran_order: fortran_order.ok_or_else(|| error("the header has no fortran_order"))?,
        shape: shape.ok_or_else(|| error("the header has no shape"))?,
    })
}

/// A '...' or "..." string at the start of `s`, and what follows it.
fn quoted(s: &str) -> Option<(&str, &str)> {
    let quote = s.chars().next().filter(|&c| c == '\'' || c == '"')?;
    let body = &s[1..];
    let end = body.find(quote)?;
    Some((&body[..end], &body[end + 1..]))
}

/// Writes a little-endian float32 C-order `.npy` (format 1.0).
pub fn write_f32(path: &Path, shape: &[usize], data: &[f32]) -> Result<()> {
    let count = shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d));
    if count != Some(data.len()) {
        return Err(MeshError::Invalid(format!("shape {shape:?} does not hold {} values", data.len())));
    }
    let bytes = encode_f32(shape, data);
    std::fs::write(path, bytes).map_err(|source| MeshError::Io { path: path.to_owned(), source })
}

/// The bytes of a format 1.0 `.npy` file for a float32 array (`shape` must match `data`).
pub fn encode_f32(shape: &[usize], data: &[f32]) -> Vec<u8> {
    let dims = match shape {
        [d] => format!("({d},)"),
        dims => format!("({})", dims.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")),
    };
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {dims}, }}");
    // Pad so that the data starts at a multiple of 64 bytes; the header ends in '\n'.
    while (MAGIC.len() + 4 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = Vec::with_capacity(MAGIC.len() + 4 + header.len() + 4 * data.len());
    bytes.extend_from_slice(MAGIC);
    bytes.extend_from_slice(&[1, 0]);
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    for v in data {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    bytes
}

/// Points from an N×3 array, or N×6 with normals in the last three columns.
pub fn read_points(bytes: &[u8]) -> Result<PointCloud> {
    let (shape, data) = parse_f32(bytes)?;
    let columns = match shape.as_slice() {
        [_, c @ (3 | 6)] => *c,
        other => return Err(error(format!("a point array must be N×3 or N×6, this one has shape {other:?}"))),
    };
    let rows = data.chunks_exact(columns);
    let positions = rows.clone().map(|r| Vec3::from_slice(&r[..3])).collect();
    let normals = (columns == 6).then(|| rows.map(|r| Vec3::from_slice(&r[3..])).collect());
    Ok(PointCloud { positions, normals })
}

/// A point cloud as row-major data: (columns, values), 6 columns when it has normals.
pub fn point_rows(points: &PointCloud) -> (usize, Vec<f32>) {
    match &points.normals {
        Some(normals) => (
            6,
            points.positions.iter().zip(normals).flat_map(|(p, n)| [p.x, p.y, p.z, n.x, n.y, n.z]).collect(),
        ),
        None => (3, points.positions.iter().flat_map(|p| p.to_array()).collect()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A file as numpy writes one, for any descr and order.
    fn npy(descr: &str, fortran: bool, shape: &str, data: &[u8]) -> Vec<u8> {
        let mut header = format!("{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape}, }}", if fortran { "True" } else { "False" });
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
        bytes.extend_from_slice(header.as_bytes());
        bytes.extend_from_slice(data);
        bytes
    }

    #[test]
    fn float32_and_float64_in_both_byte_orders() {
        let values: Vec<f64> = (0..6).map(|i| i as f64 * 0.5).collect();
        let expected: Vec<f32> = values.iter().map(|&v| v as f32).collect();
        let le32: Vec<u8> = values.iter().flat_map(|&v| (v as f32).to_le_bytes()).collect();
        let be32: Vec<u8> = values.iter().flat_map(|&v| (v as f32).to_be_bytes()).collect();
        let le64: Vec<u8> = values.iter().flat_map(|&v| v.to_le_bytes()).collect();
        let be64: Vec<u8> = values.iter().flat_map(|&v| v.to_be_bytes()).collect();
        for (descr, data) in [("<f4", &le32), (">f4", &be32), ("<f8", &le64), (">f8", &be64)] {
            let (shape, got) = parse_f32(&npy(descr, false, "(2, 3)", data)).unwrap();
            assert_eq!(shape, vec![2, 3], "{descr}");
            assert_eq!(got, expected, "{descr}");
        }
    }

    #[test]
    fn float16_is_read_exactly() {
        // 1.0, -2.5, 65504 (max), 2^-24 (smallest subnormal), -0.0, inf
        let halves: [u16; 6] = [0x3c00, 0xc100, 0x7bff, 0x0001, 0x8000, 0x7c00];
        let le: Vec<u8> = halves.iter().flat_map(|h| h.to_le_bytes()).collect();
        let be: Vec<u8> = halves.iter().flat_map(|h| h.to_be_bytes()).collect();
        for (descr, data) in [("<f2", &le), (">f2", &be)] {
            let (shape, got) = parse_f32(&npy(descr, false, "(2, 3)", data)).unwrap();
            assert_eq!(shape, vec![2, 3]);
            assert_eq!(&got[..4], &[1.0, -2.5, 65504.0, 2f32.powi(-24)]);
            assert!(got[4] == 0.0 && got[4].is_sign_negative());
            assert_eq!(got[5], f32::INFINITY);
        }
        assert!(f16_to_f32(0x7e00).is_nan());
    }

    #[test]
    fn fortran_order_is_reordered() {
        // The 2×3 array [[0,1,2],[3,4,5]] stored column by column.
        let data: Vec<u8> = [0f32, 3.0, 1.0, 4.0, 2.0, 5.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        let (shape, got) = parse_f32(&npy("<f4", true, "(2, 3)", &data)).unwrap();
        assert_eq!(shape, vec![2, 3]);
        assert_eq!(got, vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
        // 3-D: element (i, j, k) at i + 2j + 4k in Fortran order.
        let f: Vec<f32> = (0..8).map(|l| l as f32).collect();
        let bytes: Vec<u8> = f.iter().flat_map(|v| v.to_le_bytes()).collect();
        let (_, got) = parse_f32(&npy("<f4", true, "(2, 2, 2)", &bytes)).unwrap();
        assert_eq!(got, vec![0.0, 4.0, 2.0, 6.0, 1.0, 5.0, 3.0, 7.0]);
    }

    #[test]
    fn write_then_read_and_point_shapes() {
        let path = std::env::temp_dir().join(format!("meshflow-npy-{}.npy", std::process::id()));
        let data: Vec<f32> = (0..12).map(|i| i as f32).collect();
        write_f32(&path, &[4, 3], &data).unwrap();
        assert_eq!(read_f32(&path).unwrap(), (vec![4, 3], data.clone()));
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!((bytes.len() - data.len() * 4) % 64, 0, "data aligned to 64 bytes");
        let points = read_points(&bytes).unwrap();
        assert_eq!(points.len(), 4);
        assert_eq!(points.positions[1], Vec3::new(3.0, 4.0, 5.0));
        write_f32(&path, &[12], &data).unwrap();
        assert_eq!(read_f32(&path).unwrap().0, vec![12]);
        let e = read_points(&std::fs::read(&path).unwrap()).unwrap_err().to_string();
        assert!(e.contains("N×3") && e.contains("[12]"), "{e}");
        write_f32(&path, &[2, 6], &data).unwrap();
        let points = read_points(&std::fs::read(&path).unwrap()).unwrap();
        assert_eq!(points.normals.unwrap()[1], Vec3::new(9.0, 10.0, 11.0));
        assert!(write_f32(&path, &[5, 3], &data).is_err());
        std::fs::remove_file(&path).ok();
    }

    #[test]
    fn malformed_files_are_errors() {
        let data = [0u8; 24];
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (b"garbage".to_vec(), "magic"),
            (b"\x93NUMPY".to_vec(), "version"),
            (b"\x93NUMPY\x09\x00\x00\x00".to_vec(), "version 9.0"),
            (b"\x93NUMPY\x01\x00\xff\xff{}".to_vec(), "runs past"),
            (npy("<i8", false, "(3,)", &data), "\"<i8\" is not supported"),
            (npy("<f4", false, "(2, 3)", &data[..20]), "needs 24 data bytes, the file has 20"),
            (npy("<f4", false, "(2, 3)", &[0u8; 28]), "needs 24"),
            (npy("<f4", false, "(99999999999, 99999999999, 99999999999)", &data), "too many elements"),
            (npy("<f4", false, "(2, x)", &data), "bad shape dimension"),
            (npy("<f4", false, "[2, 3]", &data), "not a tuple"),
        ];
        for (bytes, expected) in cases {
            let e = parse_f32(&bytes).unwrap_err().to_string();
            assert!(e.starts_with("NPY parse error") && e.contains(expected), "{expected}: {e}");
        }
        let mut no_shape = npy("<f4", false, "(6,)", &data);
        let text = String::from_utf8_lossy(&no_shape).replace("'shape'", "'shap'");
        no_shape = text.into_bytes();
        assert!(parse_f32(&no_shape).is_err());
    }
}
