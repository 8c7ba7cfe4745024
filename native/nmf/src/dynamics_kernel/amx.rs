//! The two H×H residual layers on Intel AMX (Sapphire Rapids and later), in split-bf16.
//!
//! AMX multiplies bf16 tiles into f32 accumulators (`TDPBF16PS`: 16×16×32 products per
//! instruction). bf16 alone keeps 8 mantissa bits, too coarse for a solver running at rtol
//! 1e-5, so every f32 value is split into two bf16 parts, `x = hi + lo` (`hi` rounded to
//! nearest, `lo` the rounded remainder: 16 mantissa bits together), and each product is
//! `a_hi·b_hi + a_hi·b_lo + a_lo·b_hi` ("bf16x3"; the dropped `a_lo·b_lo` and the rounding of
//! `lo` are both ~2⁻¹⁷ relative). All three products accumulate in the same f32 tile, so the
//! layer is one bf16 matmul with a three times longer k.
//!
//! Layouts (a tile is 16 rows of 64 bytes = 16×32 bf16):
//! - weights `B[k][n] = W[n][k]`, packed once per shape in VNNI order (tile row `r` holds the
//!   pairs `k = 2r, 2r+1` of 16 columns), as `[column tile][k step][part][16 rows]`;
//! - activations, split per block into `[row tile][k step][part][16 rows]`, so every tile is
//!   1 KB of contiguous memory (stride 64 bytes).
//!
//! The register block is 2×2 accumulator tiles (32 rows × 32 columns, tmm0–3), fed by two
//! activation tiles (tmm4–5) and two weight tiles (tmm6–7). The epilogue `ReLU(acc + b) + h`
//! runs on AVX-512 straight from the stored accumulators, and for the first of the two layers
//! it also writes the split bf16 input of the second one (a 32-column panel of outputs is
//! exactly one k step of the next layer), so activations are split only once per evaluation.

use std::arch::asm;
use std::arch::x86_64::*;
use std::sync::OnceLock;

/// bf16 values per tile row: the k of one `TDPBF16PS`.
pub(super) const K_STEP: usize = 32;
/// Rows (and f32 columns) of one tile.
const TILE: usize = 16;
/// Rows of the register block: two row tiles. Blocks of rows are whole multiples of it.
pub(super) const ROW_PAIR: usize = 32;
/// Each f32 is stored as two bf16 parts: `hi` then `lo`.
const PARTS: usize = 2;
/// 64-byte lines per tile.
const TILE_LINES: usize = 16;

/// One 64-byte tile row (32 bf16), cache-line aligned.
#[repr(C, align(64))]
#[derive(Clone, Copy)]
pub(super) struct Line([u16; 32]);

pub(super) const ZERO_LINE: Line = Line([0; 32]);

/// Whether this process may use AMX: the CPU has AMX-TILE and AMX-BF16 (plus the AVX-512 the
/// conversions and epilogue use) and the OS granted the tile state. Checked once per process;
/// the `Err` says why not.
pub(super) fn available() -> Result<(), String> {
    static GRANTED: OnceLock<Result<(), String>> = OnceLock::new();
    GRANTED.get_or_init(detect).clone()
}

fn detect() -> Result<(), String> {
    // SAFETY: cpuid is available on every x86_64 CPU; leaf 7 is only read when it exists.
    #[allow(unused_unsafe)]
    let (max_leaf, leaf7) = unsafe { (__get_cpuid_max(0).0, __cpuid_count(7, 0)) };
    let amx_tile = max_leaf >= 7 && leaf7.edx & (1 << 24) != 0;
    let amx_bf16 = max_leaf >= 7 && leaf7.edx & (1 << 22) != 0;
    if !(amx_tile && amx_bf16) {
        return Err("the CPU has no AMX-TILE/AMX-BF16".into());
    }
    if !(is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("avx512bw")) {
        return Err("the CPU has AMX but no AVX-512F/BW".into());
    }
    request_tile_permission()
}

/// Linux only hands out the 8 KB tile register state on request (`arch_prctl`,
/// Documentation/arch/x86/xstate.rst); the grant holds for every thread of the process.
/// A raw `syscall` keeps this crate free of a libc dependency for one call with a stable ABI.
#[cfg(target_os = "linux")]
fn request_tile_permission() -> Result<(), String> {
    const SYS_ARCH_PRCTL: i64 = 158;
    const ARCH_REQ_XCOMP_PERM: i64 = 0x1023;
    const XFEATURE_XTILEDATA: i64 = 18;
    let ret: i64;
    // SAFETY: arch_prctl(ARCH_REQ_XCOMP_PERM) only changes this process's permitted xstate;
    // the syscall instruction clobbers rcx and r11 and returns in rax.
    unsafe {
        asm!(
            "syscall",
            inlateout("rax") SYS_ARCH_PRCTL => ret,
            in("rdi") ARCH_REQ_XCOMP_PERM,
            in("rsi") XFEATURE_XTILEDATA,
            lateout("rcx") _,
            lateout("r11") _,
            options(nostack)
        );
    }
    if ret == 0 {
        Ok(())
    } else {
        Err(format!("the kernel refused the AMX tile state (arch_prctl(ARCH_REQ_XCOMP_PERM) errno {})", -ret))
    }
}

#[cfg(not(target_os = "linux"))]
fn request_tile_permission() -> Result<(), String> {
    Err("the AMX path requests the tile state the Linux way only".into())
}

/// A weight matrix in tile order, split into bf16 `hi`/`lo`; zero-padded to `padded`.
pub(super) fn pack_weights(w: &[f32], hidden: usize, padded: usize) -> Vec<Line> {
    let k_steps = padded / K_STEP;
    let col_tiles = padded / TILE;
    let mut tiles = vec![ZERO_LINE; col_tiles * k_steps * PARTS * TILE_LINES];
    for ct in 0..col_tiles {
        for s in 0..k_steps {
            for r in 0..TILE_LINES {
                for n in 0..TILE {
                    for odd in 0..2 {
                        let (j, k) = (ct * TILE + n, s * K_STEP + 2 * r + odd);
                        let v = if j < hidden && k < hidden { w[j * hidden + k] } else { 0.0 };
                        let (hi, lo) = split(v);
                        let line = ((ct * k_steps + s) * PARTS) * TILE_LINES + r;
                        tiles[line].0[n * 2 + odd] = hi;
                        tiles[line + TILE_LINES].0[n * 2 + odd] = lo;
                    }
                }
            }
        }
    }
    tiles
}

/// Lines of the split activations of `rows` rows (rounded up to whole row pairs).
pub(super) fn split_len(rows: usize, padded: usize) -> usize {
    rows.div_ceil(ROW_PAIR) * ROW_PAIR / TILE * (padded / K_STEP) * PARTS * TILE_LINES
}

/// Scalar reference of the split: `hi` = x rounded to nearest-even bf16, `lo` = the rounded
/// remainder. Same arithmetic as [`split16`].
fn split(x: f32) -> (u16, u16) {
    let round = |x: f32| {
        let b = x.to_bits();
        (b.wrapping_add(0x7fff + ((b >> 16) & 1)) >> 16) as u16
    };
    let hi = round(x);
    (hi, round(x - f32::from_bits((hi as u32) << 16)))
}

/// [`split`] of 16 lanes: returns the `hi` and `lo` bf16 bit patterns.
#[inline(always)]
unsafe fn split16(x: __m512) -> (__m256i, __m256i) {
    #[inline(always)]
    unsafe fn round(x: __m512) -> __m512i {
        let b = _mm512_castps_si512(x);
        let odd = _mm512_and_si512(_mm512_srli_epi32::<16>(b), _mm512_set1_epi32(1));
        let r = _mm512_add_epi32(b, _mm512_add_epi32(odd, _mm512_set1_epi32(0x7fff)));
        _mm512_and_si512(r, _mm512_set1_epi32(0xffff_0000u32 as i32))
    }
    let hi = round(x);
    let lo = round(_mm512_sub_ps(x, _mm512_castsi512_ps(hi)));
    (
        _mm512_cvtepi32_epi16(_mm512_srli_epi32::<16>(hi)),
        _mm512_cvtepi32_epi16(_mm512_srli_epi32::<16>(lo)),
    )
}

/// Writes row `r` (0..16) of the `hi` and `lo` tiles that start at `tile` from 32 floats.
#[inline(always)]
unsafe fn store_split_row(tile: *mut Line, r: usize, v0: __m512, v1: __m512) {
    let (h0, l0) = split16(v0);
    let (h1, l1) = split16(v1);
    let hi = tile.add(r) as *mut __m256i;
    let lo = tile.add(TILE_LINES + r) as *mut __m256i;
    _mm256_storeu_si256(hi, h0);
    _mm256_storeu_si256(hi.add(1), h1);
    _mm256_storeu_si256(lo, l0);
    _mm256_storeu_si256(lo.add(1), l1);
}

/// Splits `rows` f32 rows of width `hp` into tile order; the rows up to the next row pair
/// are zero, so the spare accumulator rows compute on zeros.
#[target_feature(enable = "avx512f,avx512bw")]
pub(super) unsafe fn split_rows(input: &[f32], rows: usize, hp: usize, out: &mut [Line]) {
    let k_steps = hp / K_STEP;
    let row_tiles = rows.div_ceil(ROW_PAIR) * ROW_PAIR / TILE;
    assert!(input.len() >= rows * hp && out.len() >= split_len(rows, hp));
    for t in 0..row_tiles {
        for r in 0..TILE_LINES {
            let row = t * TILE + r;
            for s in 0..k_steps {
                let tile = out.as_mut_ptr().add((t * k_steps + s) * PARTS * TILE_LINES);
                if row < rows {
                    let src = input.as_ptr().add(row * hp + s * K_STEP);
                    store_split_row(tile, r, _mm512_loadu_ps(src), _mm512_loadu_ps(src.add(16)));
                } else {
                    *tile.add(r) = ZERO_LINE;
                    *tile.add(TILE_LINES + r) = ZERO_LINE;
                }
            }
        }
    }
}

/// Tile configuration: palette 1, all eight tiles 16 rows × 64 bytes.
#[repr(C, align(64))]
struct TileConfig([u8; 64]);

impl TileConfig {
    fn all_full() -> Self {
        let mut c = [0u8; 64];
        c[0] = 1;
        for t in 0..8 {
            c[16 + 2 * t] = 64;
            c[48 + t] = TILE as u8;
        }
        TileConfig(c)
    }
}

/// The four accumulator tiles of one register block, stored for the epilogue:
/// `[row tile 0: col tile 0, col tile 1][row tile 1: col tile 0, col tile 1]`, 16×16 each.
#[repr(C, align(64))]
struct Accumulators([f32; 4 * TILE * TILE]);

/// `output = ReLU(input · Wᵀ + b) + input` for `rows` rows of width `hp`, reading the input
/// as split tiles (`a`, from [`split_rows`] or the previous layer) for the matmul and as f32
/// (`input`) for the residual. With `next`, also writes the output split for the next layer.
/// Only the `rows` real rows of `output` are written.
#[target_feature(enable = "avx512f,avx512bw")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn residual(
    a: &[Line],
    input: &[f32],
    output: &mut [f32],
    mut next: Option<&mut [Line]>,
    rows: usize,
    hp: usize,
    weights: &[Line],
    bias: &[f32],
) {
    let k_steps = hp / K_STEP;
    let row_pairs = rows.div_ceil(ROW_PAIR);
    assert!(a.len() >= split_len(rows, hp) && weights.len() >= hp / TILE * k_steps * PARTS * TILE_LINES);
    assert!(input.len() >= rows * hp && output.len() >= rows * hp && bias.len() >= hp);
    if let Some(next) = next.as_deref() {
        assert!(next.len() >= split_len(rows, hp));
    }
    // Bytes between consecutive tiles of one row/column tile: one k step holds both parts.
    const TILE_BYTES: usize = TILE_LINES * 64;
    let tile_stride_rows = k_steps * PARTS * TILE_LINES; // lines from row tile t to t + 1
    let config = TileConfig::all_full();
    let mut acc = Accumulators([0.0; 4 * TILE * TILE]);
    asm!("ldtilecfg [{}]", in(reg) config.0.as_ptr(), options(nostack, readonly));
    for jp in 0..hp / ROW_PAIR {
        let b0 = weights.as_ptr().add(2 * jp * tile_stride_rows);
        let b1 = b0.add(tile_stride_rows);
        for ip in 0..row_pairs {
            let a0 = a.as_ptr().add(2 * ip * tile_stride_rows);
            let a1 = a0.add(tile_stride_rows);
            asm!("tilezero tmm0", "tilezero tmm1", "tilezero tmm2", "tilezero tmm3", options(nostack, nomem));
            for s in 0..k_steps {
                let step = s * PARTS * TILE_LINES;
                // hi·hi, hi·lo, lo·hi; the `hi` activation tiles are loaded once for two.
                asm!(
                    "tileloadd tmm4, [{a0} + {st}*1]",
                    "tileloadd tmm5, [{a1} + {st}*1]",
                    "tileloadd tmm6, [{b0} + {st}*1]",
                    "tileloadd tmm7, [{b1} + {st}*1]",
                    "tdpbf16ps tmm0, tmm4, tmm6",
                    "tdpbf16ps tmm1, tmm4, tmm7",
                    "tdpbf16ps tmm2, tmm5, tmm6",
                    "tdpbf16ps tmm3, tmm5, tmm7",
                    "tileloadd tmm6, [{b0} + {st}*1 + {lo}]",
                    "tileloadd tmm7, [{b1} + {st}*1 + {lo}]",
                    "tdpbf16ps tmm0, tmm4, tmm6",
                    "tdpbf16ps tmm1, tmm4, tmm7",
                    "tdpbf16ps tmm2, tmm5, tmm6",
                    "tdpbf16ps tmm3, tmm5, tmm7",
                    "tileloadd tmm4, [{a0} + {st}*1 + {lo}]",
                    "tileloadd tmm5, [{a1} + {st}*1 + {lo}]",
                    "tileloadd tmm6, [{b0} + {st}*1]",
                    "tileloadd tmm7, [{b1} + {st}*1]",
                    "tdpbf16ps tmm0, tmm4, tmm6",
                    "tdpbf16ps tmm1, tmm4, tmm7",
                    "tdpbf16ps tmm2, tmm5, tmm6",
                    "tdpbf16ps tmm3, tmm5, tmm7",
                    a0 = in(reg) a0.add(step),
                    a1 = in(reg) a1.add(step),
                    b0 = in(reg) b0.add(step),
                    b1 = in(reg) b1.add(step),
                    st = in(reg) 64usize,
                    lo = const TILE_BYTES,
                    options(nostack, readonly)
                );
            }
            asm!(
                "tilestored [{p} + {st}*1], tmm0",
                "tilestored [{p} + {st}*1 + 1024], tmm1",
                "tilestored [{p} + {st}*1 + 2048], tmm2",
                "tilestored [{p} + {st}*1 + 3072], tmm3",
                p = in(reg) acc.0.as_mut_ptr(),
                st = in(reg) 64usize,
                options(nostack)
            );
            let bias0 = _mm512_loadu_ps(bias.as_ptr().add(jp * ROW_PAIR));
            let bias1 = _mm512_loadu_ps(bias.as_ptr().add(jp * ROW_PAIR + TILE));
            let zero = _mm512_setzero_ps();
            for r in 0..ROW_PAIR {
                let row = ip * ROW_PAIR + r;
                let (rt, rr) = (r / TILE, r % TILE);
                let next_tile = next
                    .as_deref_mut()
                    .map(|n| n.as_mut_ptr().add(((2 * ip + rt) * k_steps + jp) * PARTS * TILE_LINES));
                if row >= rows {
                    if let Some(tile) = next_tile {
                        *tile.add(rr) = ZERO_LINE;
                        *tile.add(TILE_LINES + rr) = ZERO_LINE;
                    }
                    continue;
                }
                let c = acc.0.as_ptr().add(rt * 2 * TILE * TILE + rr * TILE);
                let offset = row * hp + jp * ROW_PAIR;
                let res = input.as_ptr().add(offset);
                let v0 = _mm512_add_ps(_mm512_max_ps(_mm512_add_ps(_mm512_loadu_ps(c), bias0), zero), _mm512_loadu_ps(res));
                let v1 = _mm512_add_ps(
                    _mm512_max_ps(_mm512_add_ps(_mm512_loadu_ps(c.add(TILE * TILE)), bias1), zero),
                    _mm512_loadu_ps(res.add(TILE)),
                );
                let dst = output.as_mut_ptr().add(offset);
                _mm512_storeu_ps(dst, v0);
                _mm512_storeu_ps(dst.add(TILE), v1);
                if let Some(tile) = next_tile {
                    store_split_row(tile, rr, v0, v1);
                }
            }
        }
    }
    asm!("tilerelease", options(nostack, nomem));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_keeps_sixteen_bits() {
        for &x in &[1.0f32, -0.3333333, 1e-3, 12345.678, 0.0, -2.5e-7, 0.7071068] {
            let (hi, lo) = split(x);
            let back = f32::from_bits((hi as u32) << 16) + f32::from_bits((lo as u32) << 16);
            assert!((back - x).abs() <= x.abs() * 2f32.powi(-16), "{x}: {back}");
        }
    }

    #[test]
    fn vector_split_matches_scalar_split() {
        if let Err(why) = available() {
            eprintln!("skipping: {why}");
            return;
        }
        let xs: Vec<f32> = (0..32).map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.01234567).collect();
        let mut tile = [ZERO_LINE; 2 * TILE_LINES];
        // SAFETY: AVX-512F/BW are present (checked by `available`).
        unsafe {
            store_split_row_for_test(&mut tile, &xs);
        }
        for (i, &x) in xs.iter().enumerate() {
            let (hi, lo) = split(x);
            assert_eq!((tile[3].0[i], tile[TILE_LINES + 3].0[i]), (hi, lo), "{x}");
        }
    }

    #[target_feature(enable = "avx512f,avx512bw")]
    unsafe fn store_split_row_for_test(tile: &mut [Line; 2 * TILE_LINES], xs: &[f32]) {
        store_split_row(tile.as_mut_ptr(), 3, _mm512_loadu_ps(xs.as_ptr()), _mm512_loadu_ps(xs.as_ptr().add(16)));
    }
}
