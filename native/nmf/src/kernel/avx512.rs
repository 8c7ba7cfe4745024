//! The AVX-512 micro-kernels of the fused dynamics: the residual layers against weights packed
//! into 32-column panels, with bias, ReLU and the residual add on the accumulators, and the
//! shared first and last layers compiled with AVX-512 and FMA enabled.
use super::{FusedDynamics, ResidualLinear, PANEL, TILE_ROWS};
use std::arch::x86_64::*;

/// The shared first layer compiled with AVX-512 and FMA enabled.
#[target_feature(enable = "avx512f,fma")]
pub(super) unsafe fn first_layer(net: &FusedDynamics, state: &[f32], h: &mut [f32]) {
    super::first_layer(net, state, h)
}

#[target_feature(enable = "avx512f,fma")]
pub(super) unsafe fn last_layer(net: &FusedDynamics, h: &[f32], out: &mut [f32]) {
    super::last_layer(net, h, out)
}

/// `output = ReLU(input · Wᵀ + b) + input` over `rows` rows of width `hp`.
///
/// Always computes whole 14-row tiles: rows past `rows` are spare capacity of the
/// scratch buffers (`BLOCK_ROWS` is a multiple of 14), zeroed after the first layer; rows
/// are independent, so they only flow into themselves, and they are never read back.
#[target_feature(enable = "avx512f,fma")]
pub(super) unsafe fn residual(
    input: &[f32],
    output: &mut [f32],
    tile_buf: &mut [f32],
    rows: usize,
    hp: usize,
    hidden: usize,
    layer: &ResidualLinear,
) {
    let tiles = rows.div_ceil(TILE_ROWS);
    assert!(input.len() >= tiles * TILE_ROWS * hp && output.len() >= tiles * TILE_ROWS * hp);
    assert!(tile_buf.len() >= TILE_ROWS * hidden && layer.packed.len() >= hidden * hp);
    let panels = hp / PANEL;
    for t in 0..tiles {
        let a = input.as_ptr().add(t * TILE_ROWS * hp);
        // k-major copy of the tile, so the micro-kernel broadcasts from one stream.
        for r in 0..TILE_ROWS {
            let row = std::slice::from_raw_parts(a.add(r * hp), hidden);
            for (kk, &v) in row.iter().enumerate() {
                *tile_buf.get_unchecked_mut(kk * TILE_ROWS + r) = v;
            }
        }
        let o = output.as_mut_ptr().add(t * TILE_ROWS * hp);
        for p in 0..panels {
            tile(
                tile_buf.as_ptr(),
                hidden,
                layer.packed.as_ptr().add(p * hidden * PANEL),
                layer.bias.as_ptr().add(p * PANEL),
                a.add(p * PANEL),
                o.add(p * PANEL),
                hp,
            );
        }
    }
}

/// A 14×32 tile: 28 accumulators in registers over the full k, then the fused epilogue
/// `ReLU(acc + bias) + residual`. `ap` is the k-major tile `[k][14]`, `bp` the packed panel
/// `[k][32]`; `res` and `out` point at the tile's first row and panel column (stride `ld`).
#[target_feature(enable = "avx512f,fma")]
unsafe fn tile(mut ap: *const f32, k: usize, mut bp: *const f32, bias: *const f32, res: *const f32, out: *mut f32, ld: usize) {
    let mut lo = [_mm512_setzero_ps(); TILE_ROWS];
    let mut hi = [_mm512_setzero_ps(); TILE_ROWS];
    macro_rules! rows {
        ($b0:ident, $b1:ident; $($r:literal)*) => {$(
            let av = _mm512_set1_ps(*ap.add($r));
            lo[$r] = _mm512_fmadd_ps(av, $b0, lo[$r]);
            hi[$r] = _mm512_fmadd_ps(av, $b1, hi[$r]);
        )*};
    }
    for _ in 0..k {
        let b0 = _mm512_loadu_ps(bp);
        let b1 = _mm512_loadu_ps(bp.add(16));
        rows!(b0, b1; 0 1 2 3 4 5 6 7 8 9 10 11 12 13);
        ap = ap.add(TILE_ROWS);
        bp = bp.add(PANEL);
    }
    let bias0 = _mm512_loadu_ps(bias);
    let bias1 = _mm512_loadu_ps(bias.add(16));
    let zero = _mm512_setzero_ps();
    macro_rules! store {
        ($($r:literal)*) => {$(
            let rp = res.add($r * ld);
            let dp = out.add($r * ld);
            let v0 = _mm512_add_ps(_mm512_max_ps(_mm512_add_ps(lo[$r], bias0), zero), _mm512_loadu_ps(rp));
            let v1 = _mm512_add_ps(_mm512_max_ps(_mm512_add_ps(hi[$r], bias1), zero), _mm512_loadu_ps(rp.add(16)));
            _mm512_storeu_ps(dp, v0);
            _mm512_storeu_ps(dp.add(16), v1);
        )*};
    }
    store!(0 1 2 3 4 5 6 7 8 9 10 11 12 13);
}
