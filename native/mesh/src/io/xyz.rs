//! XYZ text point clouds: one point per line, `x y z` or `x y z nx ny nz`, separated
//! by spaces, tabs or commas. Blank lines and lines starting with `#` or `//` are
//! skipped. Every line must have the same number of columns.
use std::io::Write;

use glam::Vec3;

use crate::error::{MeshError, Result};
use crate::io::capped_capacity;
use crate::mesh::PointCloud;

const FORMAT: &str = "XYZ";

pub fn read(bytes: &[u8]) -> Result<PointCloud> {
    let text = std::str::from_utf8(bytes).map_err(|e| {
        let line = bytes[..e.valid_up_to()].iter().filter(|&&b| b == b'\n').count() + 1;
        MeshError::parse_at(FORMAT, format!("line {line}"), "not valid UTF-8 text")
    })?;
    // At least "0 0 0\n" per point.
    let capacity = capped_capacity(usize::MAX, bytes.len(), 6);
    let mut positions = Vec::with_capacity(capacity);
    let mut normals: Vec<Vec3> = Vec::new();
    let mut columns: Option<usize> = None;
    let mut values = [0f32; 6];
    for (i, line) in text.lines().enumerate() {
        let number = i + 1;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with("//") {
            continue;
        }
        let mut count = 0usize;
        for word in line.split(|c: char| c.is_whitespace() || c == ',').filter(|w| !w.is_empty()) {
            if count == 6 {
                count += 1;
                break;
            }
            values[count] = word.parse().map_err(|_| {
                MeshError::parse_at(FORMAT, format!("line {number}"), format!("{word:?} is not a number"))
            })?;
            count += 1;
        }
        if count != 3 && count != 6 {
            let found = if count > 6 { "more than 6".to_owned() } else { count.to_string() };
            return Err(MeshError::parse_at(
                FORMAT,
                format!("line {number}"),
                format!("expected 3 numbers (x y z) or 6 (x y z nx ny nz), found {found}"),
            ));
        }
        match columns {
            None => columns = Some(count),
            Some(c) if c != count => {
                return Err(MeshError::parse_at(
                    FORMAT,
                    format!("line {number}"),
                    format!("{count} numbers where earlier lines have {c}"),
                ))
            }
            Some(_) => {}
        }
        positions.push(Vec3::new(values[0], values[1], values[2]));
        if count == 6 {
            normals.push(Vec3::new(values[3], values[4], values[5]));
        }
    }
    let normals = (columns == Some(6)).then_some(normals);
    Ok(PointCloud { positions, normals })
}

/// `x y z [nx ny nz]` per line, in shortest round-trip form.
pub fn write(out: &mut dyn Write, points: &PointCloud) -> std::io::Result<()> {
    for (i, p) in points.positions.iter().enumerate() {
        match &points.normals {
            Some(n) => writeln!(out, "{} {} {} {} {} {}", p.x, p.y, p.z, n[i].x, n[i].y, n[i].z)?,
            None => writeln!(out, "{} {} {}", p.x, p.y, p.z)?,
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_points_with_and_without_normals() {
        let p = read(b"# scan\n0 0 0\n1,2,3\n\n\t4 5 6  \r\n").unwrap();
        assert_eq!(p.positions, vec![Vec3::ZERO, Vec3::new(1.0, 2.0, 3.0), Vec3::new(4.0, 5.0, 6.0)]);
        assert_eq!(p.normals, None);
        let p = read(b"0 0 0 0 0 1\n1 1 1 0 1 0\n").unwrap();
        assert_eq!(p.normals, Some(vec![Vec3::Z, Vec3::Y]));
        assert!(read(b"").unwrap().is_empty());
    }

    #[test]
    fn errors_name_the_line() {
        let cases: [(&[u8], &str); 6] = [
            (b"0 0 0\n1 2\n", "line 2: expected 3 numbers"),
            (b"0 0 0\n1 2 3 4 5 6 7\n", "more than 6"),
            (b"0 0 0\n1 2 3 0 0 1\n", "line 2: 6 numbers where earlier lines have 3"),
            (b"0 0 0\n1 two 3\n", "line 2: \"two\" is not a number"),
            (b"0 0 0\n1 2 3\n\xff\n", "line 3: not valid UTF-8"),
            (b"1 2 3 4\n", "found 4"),
        ];
        for (bytes, expected) in cases {
            let e = read(bytes).unwrap_err().to_string();
            assert!(e.starts_with("XYZ parse error") && e.contains(expected), "{expected}: {e}");
        }
    }
}
