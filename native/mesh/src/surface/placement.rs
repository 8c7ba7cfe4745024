//! Where a template starts: an axis-aligned positive scaling and a translation, so that
//! its bounding box matches the cloud's (an affine map with positive determinant keeps a
//! certified mesh certified, orientation included).
use glam::Vec3;

use crate::mesh::Mesh;

/// Bounding box of `points`. Contract: not empty.
pub fn bounds(points: &[Vec3]) -> (Vec3, Vec3) {
    points.iter().fold((points[0], points[0]), |(lo, hi), &p| (lo.min(p), hi.max(p)))
}

/// `mesh` scaled per axis and moved so that its bounding box becomes `[lo, hi]` grown by
/// `margin` (a factor on the half extents). A flat side of either box (zero extent) takes
/// the largest side's scale instead, so that no axis collapses.
pub fn fit_box(mesh: &Mesh, lo: Vec3, hi: Vec3, margin: f32) -> Mesh {
    let (mlo, mhi) = bounds(&mesh.positions);
    let (centre, half) = ((lo + hi) * 0.5, (hi - lo) * 0.5 * margin);
    let (mcentre, mhalf) = ((mlo + mhi) * 0.5, (mhi - mlo) * 0.5);
    let largest = half.max_element();
    let mut scale = Vec3::ONE;
    for axis in 0..3 {
        let target = if half[axis] > 1e-3 * largest { half[axis] } else { largest };
        scale[axis] = if mhalf[axis] > 0.0 { target / mhalf[axis] } else { 1.0 };
    }
    let positions = mesh.positions.iter().map(|&p| (p - mcentre) * scale + centre).collect();
    Mesh::new(positions, mesh.triangles.clone())
}
