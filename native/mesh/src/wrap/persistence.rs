//! The closing radius chosen from the cloud's own topology: the genus of the closed
//! shape as a function of the radius (a persistence view).
//!
//! A closing of radius `r` bridges every gap narrower than about `2r`. Gaps come in two
//! kinds: the sampling's own (random empty discs, a few spacings `d` wide, widened by
//! noise) and the shape's holes (a mug's handle, a plate's holes). As `r` grows from the
//! sampling scale, the first close soon after the closing stops leaking; the second
//! survive over a range of radii well above it. So the template closes the cloud at a
//! ladder of radii on one grid, counts the genus of each closed shape exactly and
//! cheaply ([`super::euler`]), and takes the smallest radius whose genus then stays the
//! same over a wide enough range: tunnels that die right after the sampling scale are
//! gaps, the ones that outlive the range are holes.
use super::closing;
use super::distance;
use super::euler;
use super::grid::Grid;
use super::thicken;
use crate::error::Result;
use crate::progress::Progress;
use crate::Vec3;

/// One rung of the ladder.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RadiusSample {
    pub radius: f32,
    /// Whether the closing bounds a volume at this radius (no leak; see [`encloses`]).
    pub encloses: bool,
    pub components: usize,
    pub genus: i64,
}

/// Least inside volume, as a share of the volume within two voxels of the points, for a
/// closing to count as closed (see `super::LEAK_RATIO`).
pub fn encloses(field: &closing::ClosedField, grid: &Grid, leak_ratio: f64) -> bool {
    field.inside_nodes > 0 && field.max_depth >= grid.h && field.inside_nodes as f64 >= leak_ratio * field.band_nodes as f64
}

/// The closing's topology at each of `radii` (increasing) on `grid`, whose margin must
/// hold the widest. The topology is that of the field the template would extract at that
/// radius (the closing, thickened, pieces without volume removed).
pub fn genus_curve(
    grid: &Grid,
    points: &[Vec3],
    radii: &[f32],
    leak_ratio: f64,
    progress: &Progress,
) -> Result<Vec<RadiusSample>> {
    let widest = radii.iter().copied().fold(0.0f32, f32::max);
    let distance = distance::band_distance(grid, points, widest);
    let mut samples = Vec::with_capacity(radii.len());
    for &radius in radii {
        progress.checkpoint()?;
        let field = closing::close(grid, &distance, radius);
        let closed = encloses(&field, grid, leak_ratio);
        let topology = if closed {
            let thick = thicken::thicken(grid, &field.values, grid.h);
            euler::topology(grid, &thick.values)
        } else {
            euler::Topology { components: 0, genus: 0 }
        };
        samples.push(RadiusSample { radius, encloses: closed, components: topology.components, genus: topology.genus });
    }
    Ok(samples)
}
