//! Thin solids: a knife's blade, a fork's tines, a leaf, a sheet of metal sampled on
//! both faces. At a few thousand noisy points such a part is thinner than the noise and
//! than a voxel, so no rung of the ladder ([`super::persistence`]) encloses a voxel-deep
//! volume and the volume rule ([`super::thicken`]) removes it: the cloud would get no
//! template at all. What a user expects there is a closed thin solid (an offset wrap of
//! the points), not an error.
//!
//! So when no rung encloses but the closing still reaches [`THIN_DEPTH_VOXELS`] of a
//! voxel deep somewhere, the ladder is read again with that depth as the volume rule's
//! and the enclosing test's threshold: the closing grown by the thickening margin (a
//! slab at least 1.5 voxels thick around the thin part) is the template. Its genus is
//! still read off the ladder (the sampling's pores close as the radius grows).
//!
//! The line between a thin solid and a patch that bounds nothing, measured
//! (2026-12-22, docs/cloud-template.md "Thin solids"): the closing's depth does not draw
//! it (the grid's rounding alone makes a clean open hemisphere 0.7 of a voxel deep, and
//! noisy sheets reach 0.6-0.85 of a voxel like the thin solids). What does: a single
//! clean sheet has no spread across its surface (measured noise under
//! [`THIN_NOISE_VOXELS`] of a voxel: 0.03 voxel for a clean hemisphere, 0.05 for a slab
//! 0.004 thick) and keeps its "no volume" error; a cloud that lies within
//! [`FLAT_NOISES`] times its own noise of one plane keeps the flat-patch error, thin or
//! not (a noisy square 1.17, the thin solids of the data set 2 and more, but also the
//! flat thin solids: carpets, hobs at 1.1-1.2); a curved noisy sheet gets a thin closed
//! shell (what an offset wrap gives too).
use super::cloud::{principal_spreads, CloudStats};

/// Least depth of the closing, in voxels, for a cloud that encloses no voxel-deep volume
/// to be read as a thin solid.
pub const THIN_DEPTH_VOXELS: f32 = 0.5;
/// Least local spread of the points across their surface (the cloud's measured noise,
/// which a thin solid's two faces add to), in voxels, for a thin solid: a clean single
/// sheet has none, and its closing's depth is only the grid's rounding.
pub const THIN_NOISE_VOXELS: f32 = 0.1;
/// A cloud whose spread across its best plane (RMS) is under this many times its local
/// noise is a flat patch, thin or not.
pub const FLAT_NOISES: f32 = 1.5;

/// Why a cloud whose closings enclose no voxel-deep volume is not a thin solid (`None`:
/// it is one, read the ladder with [`THIN_DEPTH_VOXELS`]). `deepest`: the deepest inside
/// point of any rung's closing; `voxel`: the grid's.
pub fn not_thin_solid(stats: &CloudStats, deepest: f32, voxel: f32) -> Option<String> {
    if !(stats.noise >= THIN_NOISE_VOXELS * voxel) {
        return Some(format!(
            "the points have no thickness across their surface (noise {:.2e}, under {THIN_NOISE_VOXELS} voxel): one sheet",
            stats.noise
        ));
    }
    if !(deepest >= THIN_DEPTH_VOXELS * voxel) {
        return Some(format!("under {THIN_DEPTH_VOXELS} voxel even for a thin solid"));
    }
    let across = principal_spreads(&stats.points)[2];
    if across < FLAT_NOISES * stats.noise {
        return Some(format!(
            "the points lie within their noise of one plane ({across:.4} RMS across it, noise {:.4}): a flat patch",
            stats.noise
        ));
    }
    None
}
