//! The two H×H residual layers on Intel AMX (Sapphire Rapids and later), in split-bf16.
//!
//! AMX multiplies bf16 tiles into f32 accumulators (`TDPBF16PS`: 16×16×32 products per
//! instruction, the 32 products of one instruction summed before a single f32 rounding —
//! measured). bf16 alone keeps 8 mantissa bits, too coarse for a solver running at rtol 1e-5,
//! so every f32 is split into bf16 parts, each the rounded remainder of the ones before
//! ([`Split`]): bf16x3 (`hi + lo`, products `hh + hl + lh`, ~2⁻¹⁷ relative per product) or
//! bf16x6 (`hi + mid + lo` exact, the six products of order ≥ 2⁻¹⁶, f32-level). All products
//! accumulate in the same f32 tiles, so a layer is one bf16 matmul with a 3× or 6× longer k.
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
/// How many bf16 parts each f32 is split into, and with it which products are kept.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Split {
    /// `hi + lo` (16 mantissa bits), 3 products: `hh + hl + lh`.
    Bf16x3,
    /// `hi + mid + lo` (24 bits, all of f32), 6 products: every pair of order ≤ 2⁻¹⁶
    /// (`hh + hm + mh + hl + mm + lh`); the dropped terms are ~2⁻²⁴, f32's own rounding.
    Bf16x6,
}

impl Split {
    pub(super) const fn parts(self) -> usize {
        match self {
            Split::Bf16x3 => 2,
            Split::Bf16x6 => 3,
        }
    }
}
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
pub(super) fn pack_weights(w: &[f32], hidden: usize, padded: usize, split: Split) -> Vec<Line> {
    let parts = split.parts();
    let k_steps = padded / K_STEP;
    let col_tiles = padded / TILE;
    let mut tiles = vec![ZERO_LINE; col_tiles * k_steps * parts * TILE_LINES];
    for ct in 0..col_tiles {
        for s in 0..k_steps {
            for r in 0..TILE_LINES {
                for n in 0..TILE {
                    for odd in 0..2 {
                        let (j, k) = (ct * TILE + n, s * K_STEP + 2 * r + odd);
                        let v = if j < hidden && k < hidden { w[j * hidden + k] } else { 0.0 };
                        let line = ((ct * k_steps + s) * parts) * TILE_LINES + r;
                        for (p, bits) in split_parts(v, parts).into_iter().take(parts).enumerate() {
                            tiles[line + p * TILE_LINES].0[n * 2 + odd] = bits;
                        }
                    }
                }
            }
        }
    }
    tiles
}

/// Lines of the split activations of `rows` rows (rounded up to whole row pairs).
pub(super) fn split_len(rows: usize, padded: usize, split: Split) -> usize {
    rows.div_ceil(ROW_PAIR) * ROW_PAIR / TILE * (padded / K_STEP) * split.parts() * TILE_LINES
}

/// Scalar reference of the split: each part is the remainder so far rounded to nearest-even
/// bf16 (the remainders are exact in f32). Same arithmetic as [`store_split_row`].
fn split_parts(x: f32, parts: usize) -> [u16; 3] {
    let round = |x: f32| {
        let b = x.to_bits();
        (b.wrapping_add(0x7fff + ((b >> 16) & 1)) >> 16) as u16
    };
    let mut out = [0u16; 3];
    let mut rest = x;
    for part in out.iter_mut().take(parts) {
        *part = round(rest);
        rest -= f32::from_bits((*part as u32) << 16);
    }
    out
}

/// 16 lanes rounded to nearest-even bf16, as f32 bit patterns with the low half zero.
#[inline(always)]
unsafe fn round_bf16(x: __m512) -> __m512i {
    let b = _mm512_castps_si512(x);
    let odd = _mm512_and_si512(_mm512_srli_epi32::<16>(b), _mm512_set1_epi32(1));
    let r = _mm512_add_epi32(b, _mm512_add_epi32(odd, _mm512_set1_epi32(0x7fff)));
    _mm512_and_si512(r, _mm512_set1_epi32(0xffff_0000u32 as i32))
}

/// Writes row `r` (0..16) of the `parts` consecutive part tiles that start at `tile`,
/// from 32 floats.
#[inline(always)]
unsafe fn store_split_row(tile: *mut Line, r: usize, parts: usize, v0: __m512, v1: __m512) {
    let (mut rest0, mut rest1) = (v0, v1);
    for p in 0..parts {
        let (h0, h1) = (round_bf16(rest0), round_bf16(rest1));
        let dst = tile.add(p * TILE_LINES + r) as *mut __m256i;
        _mm256_storeu_si256(dst, _mm512_cvtepi32_epi16(_mm512_srli_epi32::<16>(h0)));
        _mm256_storeu_si256(dst.add(1), _mm512_cvtepi32_epi16(_mm512_srli_epi32::<16>(h1)));
        rest0 = _mm512_sub_ps(rest0, _mm512_castsi512_ps(h0));
        rest1 = _mm512_sub_ps(rest1, _mm512_castsi512_ps(h1));
    }
}

/// Splits `rows` f32 rows of width `hp` into tile order; the rows up to the next row pair
/// are zero, so the spare accumulator rows compute on zeros.
#[target_feature(enable = "avx512f,avx512bw")]
pub(super) unsafe fn split_rows(input: &[f32], rows: usize, hp: usize, split: Split, out: &mut [Line]) {
    let parts = split.parts();
    let k_steps = hp / K_STEP;
    let row_tiles = rows.div_ceil(ROW_PAIR) * ROW_PAIR / TILE;
    assert!(input.len() >= rows * hp && out.len() >= split_len(rows, hp, split));
    for t in 0..row_tiles {
        for r in 0..TILE_LINES {
            let row = t * TILE + r;
            for s in 0..k_steps {
                let tile = out.as_mut_ptr().add((t * k_steps + s) * parts * TILE_LINES);
                if row < rows {
                    let src = input.as_ptr().add(row * hp + s * K_STEP);
                    store_split_row(tile, r, parts, _mm512_loadu_ps(src), _mm512_loadu_ps(src.add(16)));
                } else {
                    for p in 0..parts {
                        *tile.add(p * TILE_LINES + r) = ZERO_LINE;
                    }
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
    split: Split,
    weights: &[Line],
    bias: &[f32],
) {
    let parts = split.parts();
    let k_steps = hp / K_STEP;
    let row_pairs = rows.div_ceil(ROW_PAIR);
    assert!(a.len() >= split_len(rows, hp, split) && weights.len() >= hp / TILE * k_steps * parts * TILE_LINES);
    assert!(input.len() >= rows * hp && output.len() >= rows * hp && bias.len() >= hp);
    if let Some(next) = next.as_deref() {
        assert!(next.len() >= split_len(rows, hp, split));
    }
    let tile_stride_rows = k_steps * parts * TILE_LINES; // lines from row tile t to t + 1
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
                let step = s * parts * TILE_LINES;
                let (a0, a1, b0, b1) = (a0.add(step), a1.add(step), b0.add(step), b1.add(step));
                match split {
                    Split::Bf16x3 => k_step_bf16x3(a0, a1, b0, b1),
                    Split::Bf16x6 => k_step_bf16x6(a0, a1, b0, b1),
                }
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
                    .map(|n| n.as_mut_ptr().add(((2 * ip + rt) * k_steps + jp) * parts * TILE_LINES));
                if row >= rows {
                    if let Some(tile) = next_tile {
                        for p in 0..parts {
                            *tile.add(p * TILE_LINES + rr) = ZERO_LINE;
                        }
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
                    store_split_row(tile, rr, parts, v0, v1);
                }
            }
        }
    }
    asm!("tilerelease", options(nostack, nomem));
}

/// Bytes from one part tile to the next within a k step.
const PART_BYTES: usize = TILE_LINES * 64;

/// One k step of the 2×2 block in bf16x3: `hh + hl + lh` into tmm0–3. `a0`/`a1` are the
/// `hi` tiles of the two row tiles, `b0`/`b1` of the two column tiles; the other parts follow
/// at `PART_BYTES` strides. The `hi` activation tiles are loaded once for two products.
#[inline(always)]
unsafe fn k_step_bf16x3(a0: *const Line, a1: *const Line, b0: *const Line, b1: *const Line) {
    asm!(
        "tileloadd tmm4, [{a0} + {st}*1]",
        "tileloadd tmm5, [{a1} + {st}*1]",
        "tileloadd tmm6, [{b0} + {st}*1]",
        "tileloadd tmm7, [{b1} + {st}*1]",
        "tdpbf16ps tmm0, tmm4, tmm6",
        "tdpbf16ps tmm1, tmm4, tmm7",
        "tdpbf16ps tmm2, tmm5, tmm6",
        "tdpbf16ps tmm3, tmm5, tmm7",
        "tileloadd tmm6, [{b0} + {st}*1 + {p1}]",
        "tileloadd tmm7, [{b1} + {st}*1 + {p1}]",
        "tdpbf16ps tmm0, tmm4, tmm6",
        "tdpbf16ps tmm1, tmm4, tmm7",
        "tdpbf16ps tmm2, tmm5, tmm6",
        "tdpbf16ps tmm3, tmm5, tmm7",
        "tileloadd tmm4, [{a0} + {st}*1 + {p1}]",
        "tileloadd tmm5, [{a1} + {st}*1 + {p1}]",
        "tileloadd tmm6, [{b0} + {st}*1]",
        "tileloadd tmm7, [{b1} + {st}*1]",
        "tdpbf16ps tmm0, tmm4, tmm6",
        "tdpbf16ps tmm1, tmm4, tmm7",
        "tdpbf16ps tmm2, tmm5, tmm6",
        "tdpbf16ps tmm3, tmm5, tmm7",
        a0 = in(reg) a0,
        a1 = in(reg) a1,
        b0 = in(reg) b0,
        b1 = in(reg) b1,
        st = in(reg) 64usize,
        p1 = const PART_BYTES,
        options(nostack, readonly)
    );
}

/// One k step in bf16x6: `hh + hm + hl + mm + mh + lh` (parts h, m, l at 0, 1, 2 ×
/// `PART_BYTES`), ordered so that each product reloads at most two tile pairs.
#[inline(always)]
unsafe fn k_step_bf16x6(a0: *const Line, a1: *const Line, b0: *const Line, b1: *const Line) {
    asm!(
        "tileloadd tmm4, [{a0} + {st}*1]",
        "tileloadd tmm5, [{a1} + {st}*1]",
        "tileloadd tmm6, [{b0} + {st}*1]",
        "tileloadd tmm7, [{b1} + {st}*1]",
        "tdpbf16ps tmm0, tmm4, tmm6",
        "tdpbf16ps tmm1, tmm4, tmm7",
        "tdpbf16ps tmm2, tmm5, tmm6",
        "tdpbf16ps tmm3, tmm5, tmm7",
        "tileloadd tmm6, [{b0} + {st}*1 + {p1}]",
        "tileloadd tmm7, [{b1} + {st}*1 + {p1}]",
        "tdpbf16ps tmm0, tmm4, tmm6",
        "tdpbf16ps tmm1, tmm4, tmm7",
        "tdpbf16ps tmm2, tmm5, tmm6",
        "tdpbf16ps tmm3, tmm5, tmm7",
        "tileloadd tmm6, [{b0} + {st}*1 + {p2}]",
        "tileloadd tmm7, [{b1} + {st}*1 + {p2}]",
        "tdpbf16ps tmm0, tmm4, tmm6",
        "tdpbf16ps tmm1, tmm4, tmm7",
        "tdpbf16ps tmm2, tmm5, tmm6",
        "tdpbf16ps tmm3, tmm5, tmm7",
        "tileloadd tmm4, [{a0} + {st}*1 + {p1}]",
        "tileloadd tmm5, [{a1} + {st}*1 + {p1}]",
        "tileloadd tmm6, [{b0} + {st}*1 + {p1}]",
        "tileloadd tmm7, [{b1} + {st}*1 + {p1}]",
        "tdpbf16ps tmm0, tmm4, tmm6",
        "tdpbf16ps tmm1, tmm4, tmm7",
        "tdpbf16ps tmm2, tmm5, tmm6",
        "tdpbf16ps tmm3, tmm5, tmm7",
        "tileloadd tmm6, [{b0} + {st}*1]",
        "tileloadd tmm7, [{b1} + {st}*1]",
        "tdpbf16ps tmm0, tmm4, tmm6",
        "tdpbf16ps tmm1, tmm4, tmm7",
        "tdpbf16ps tmm2, tmm5, tmm6",
        "tdpbf16ps tmm3, tmm5, tmm7",
        "tileloadd tmm4, [{a0} + {st}*1 + {p2}]",
        "tileloadd tmm5, [{a1} + {st}*1 + {p2}]",
        "tdpbf16ps tmm0, tmm4, tmm6",
        "tdpbf16ps tmm1, tmm4, tmm7",
        "tdpbf16ps tmm2, tmm5, tmm6",
        "tdpbf16ps tmm3, tmm5, tmm7",
        a0 = in(reg) a0,
        a1 = in(reg) a1,
        b0 = in(reg) b0,
        b1 = in(reg) b1,
        st = in(reg) 64usize,
        p1 = const PART_BYTES,
        p2 = const 2 * PART_BYTES,
        options(nostack, readonly)
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_keeps_sixteen_or_all_bits() {
        let value = |bits: u16| f32::from_bits((bits as u32) << 16);
        for &x in &[1.0f32, -0.3333333, 1e-3, 12345.678, 0.0, -2.5e-7, 0.7071068] {
            let [hi, lo, _] = split_parts(x, 2);
            let back = value(hi) + value(lo);
            assert!((back - x).abs() <= x.abs() * 2f32.powi(-16), "{x}: {back}");
            let [hi, mid, lo] = split_parts(x, 3);
            assert_eq!(value(hi) + value(mid) + value(lo), x);
        }
    }

    #[test]
    fn vector_split_matches_scalar_split() {
        if let Err(why) = available() {
            eprintln!("skipping: {why}");
            return;
        }
        let xs: Vec<f32> = (0..32).map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.01234567).collect();
        for parts in [2, 3] {
            let mut tile = [ZERO_LINE; 3 * TILE_LINES];
            // SAFETY: AVX-512F/BW are present (checked by `available`).
            unsafe {
                store_split_row_for_test(&mut tile, parts, &xs);
            }
            for (i, &x) in xs.iter().enumerate() {
                let expected = split_parts(x, parts);
                for (p, &bits) in expected.iter().take(parts).enumerate() {
                    assert_eq!(tile[p * TILE_LINES + 3].0[i], bits, "{x} part {p} of {parts}");
                }
            }
        }
    }

    #[target_feature(enable = "avx512f,avx512bw")]
    unsafe fn store_split_row_for_test(tile: &mut [Line; 3 * TILE_LINES], parts: usize, xs: &[f32]) {
        let (v0, v1) = (_mm512_loadu_ps(xs.as_ptr()), _mm512_loadu_ps(xs.as_ptr().add(16)));
        store_split_row(tile.as_mut_ptr(), 3, parts, v0, v1);
    }
}
