//! AVX2 + FMA kernels for CPUs without AVX-512 (most desktop CPUs, AMD Zen 1–3): a
//! register-blocked matrix product with a fused epilogue, used by the inference kernel's
//! residual layers and by the fit engine's forward and backward (`fit::dynamics_grad`).
//!
//! The micro-tile is 6 rows × 16 columns: 12 ymm accumulators, 2 for the B row and 1 for the
//! broadcast A element (15 of the 16 ymm registers), 12 FMAs per k step against 2 loads of B
//! and 6 broadcasts, so the two FMA pipes of Zen / Haswell stay fed from L1/L2. The driver
//! walks 16-column panels of B in the outer loop (a panel, `k × 16` floats, stays in L1 for
//! every row tile) and row tiles in the inner loop; partial row tiles use the same code with
//! fewer rows (a const generic), so nothing is padded or copied.
//!
//! Operands are strided views, so transposes cost nothing: A's element (i, k) is at
//! `a + i·a_rs + k·a_ks`; B's row k of panel p (16 contiguous floats) is at
//! `b + p·b_ps + k·b_ks`. Packed weight panels (`[panel][k][16]`) and plain row-major
//! matrices are both such views. The epilogue gets each finished 8-lane vector with its row
//! and column, before anything is stored.
use std::arch::x86_64::*;

/// Columns per B panel (two ymm).
pub(crate) const PANEL: usize = 16;
/// Rows of the register tile.
pub(crate) const TILE_ROWS: usize = 6;

/// Whether this CPU runs the AVX2 + FMA kernels.
pub(crate) fn available() -> bool {
    is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")
}

/// A strided view of the left operand: element (i, k) at `ptr + i·row_stride + k·k_stride`.
#[derive(Clone, Copy)]
pub(crate) struct Lhs {
    pub ptr: *const f32,
    pub row_stride: usize,
    pub k_stride: usize,
}

/// A view of the right operand in 16-column panels: row k of panel p at
/// `ptr + p·panel_stride + k·k_stride` (16 contiguous floats).
#[derive(Clone, Copy)]
pub(crate) struct Rhs {
    pub ptr: *const f32,
    pub panel_stride: usize,
    pub k_stride: usize,
}

impl Rhs {
    /// A row-major `k × n` matrix with row stride `ld` (n a multiple of 16).
    pub(crate) fn row_major(ptr: *const f32, ld: usize) -> Rhs {
        Rhs { ptr, panel_stride: PANEL, k_stride: ld }
    }

    /// Panels packed by [`pack_transposed`] for a `k`-long inner dimension.
    pub(crate) fn packed(ptr: *const f32, k: usize) -> Rhs {
        Rhs { ptr, panel_stride: k * PANEL, k_stride: PANEL }
    }
}

/// What happens to a finished 8-lane vector of the product: `row`, `col` (a multiple of 8)
/// say where it belongs.
pub(crate) trait Epilogue {
    /// # Safety
    /// Called by [`gemm`] only with `row < m`, `col + 8 <= n`; the implementor's pointers
    /// must be valid there.
    unsafe fn apply(&self, row: usize, col: usize, acc: __m256);
}

/// `c[row][col..col+8] += acc` (row stride `ld`).
pub(crate) struct AddInto {
    pub c: *mut f32,
    pub ld: usize,
}

impl Epilogue for AddInto {
    #[inline(always)]
    unsafe fn apply(&self, row: usize, col: usize, acc: __m256) {
        let p = self.c.add(row * self.ld + col);
        _mm256_storeu_ps(p, _mm256_add_ps(_mm256_loadu_ps(p), acc));
    }
}

/// The residual layer: `r = ReLU(acc + bias)`, `out = r + input` (all row stride `ld`);
/// `r` is also stored where `keep` is non-null (the fit's backward needs its mask).
pub(crate) struct Residual {
    pub bias: *const f32,
    pub input: *const f32,
    pub out: *mut f32,
    pub keep: *mut f32,
    pub ld: usize,
}

impl Epilogue for Residual {
    #[inline(always)]
    unsafe fn apply(&self, row: usize, col: usize, acc: __m256) {
        let at = row * self.ld + col;
        let r = _mm256_max_ps(_mm256_add_ps(acc, _mm256_loadu_ps(self.bias.add(col))), _mm256_setzero_ps());
        if !self.keep.is_null() {
            _mm256_storeu_ps(self.keep.add(at), r);
        }
        _mm256_storeu_ps(self.out.add(at), _mm256_add_ps(r, _mm256_loadu_ps(self.input.add(at))));
    }
}

/// `epilogue(A · B)` for an `m × n` product over `k` (n a multiple of 16).
///
/// # Safety
/// The CPU must have AVX2 and FMA ([`available`]); every element the views and the epilogue
/// address for `i < m`, `kk < k`, `j < n` must be valid.
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn gemm<E: Epilogue>(m: usize, n: usize, k: usize, a: Lhs, b: Rhs, epilogue: &E) {
    debug_assert!(n % PANEL == 0);
    let full = m / TILE_ROWS;
    let rest = m % TILE_ROWS;
    for p in 0..n / PANEL {
        let bp = b.ptr.add(p * b.panel_stride);
        let col = p * PANEL;
        for t in 0..full {
            tile::<TILE_ROWS, E>(t * TILE_ROWS, col, k, a, bp, b.k_stride, epilogue);
        }
        let row0 = full * TILE_ROWS;
        match rest {
            1 => tile::<1, E>(row0, col, k, a, bp, b.k_stride, epilogue),
            2 => tile::<2, E>(row0, col, k, a, bp, b.k_stride, epilogue),
            3 => tile::<3, E>(row0, col, k, a, bp, b.k_stride, epilogue),
            4 => tile::<4, E>(row0, col, k, a, bp, b.k_stride, epilogue),
            5 => tile::<5, E>(row0, col, k, a, bp, b.k_stride, epilogue),
            _ => {}
        }
    }
}

/// One `R × 16` tile at (`row0`, `col`): accumulators in registers over the whole k.
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn tile<const R: usize, E: Epilogue>(row0: usize, col: usize, k: usize, a: Lhs, mut bp: *const f32, b_ks: usize, epilogue: &E) {
    let mut lo = [_mm256_setzero_ps(); R];
    let mut hi = [_mm256_setzero_ps(); R];
    let mut ap = a.ptr.add(row0 * a.row_stride);
    let (rs, ks) = (a.row_stride, a.k_stride);
    for _ in 0..k {
        let b0 = _mm256_loadu_ps(bp);
        let b1 = _mm256_loadu_ps(bp.add(8));
        for r in 0..R {
            let av = _mm256_broadcast_ss(&*ap.add(r * rs));
            lo[r] = _mm256_fmadd_ps(av, b0, lo[r]);
            hi[r] = _mm256_fmadd_ps(av, b1, hi[r]);
        }
        ap = ap.add(ks);
        bp = bp.add(b_ks);
    }
    for r in 0..R {
        epilogue.apply(row0 + r, col, lo[r]);
        epilogue.apply(row0 + r, col + 8, hi[r]);
    }
}

/// Packs `Wᵀ` of a torch-layout weight `w[out][in]` (`n_out × k`) into 16-column panels
/// `[panel][k][16]` for [`Rhs::packed`], zero past `n_out` (panels cover `padded` columns).
pub(crate) fn pack_transposed(w: &[f32], n_out: usize, k: usize, padded: usize, packed: &mut [f32]) {
    assert!(padded % PANEL == 0 && padded >= n_out && w.len() >= n_out * k && packed.len() >= padded * k);
    for panel in 0..padded / PANEL {
        for kk in 0..k {
            let dst = &mut packed[(panel * k + kk) * PANEL..(panel * k + kk + 1) * PANEL];
            for (c, d) in dst.iter_mut().enumerate() {
                let j = panel * PANEL + c;
                *d = if j < n_out { w[j * k + kk] } else { 0.0 };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use meshflow_mesh::rng::SplitMix64;

    fn random(n: usize, seed: u64) -> Vec<f32> {
        let mut rng = SplitMix64::new(seed);
        (0..n).map(|_| (rng.next_f64() * 2.0 - 1.0) as f32).collect()
    }

    /// Every view the kernels use (row-major A, transposed A, packed and row-major B) and
    /// every partial row tile, against a scalar f64 product.
    #[test]
    fn products_match_a_scalar_reference() {
        if !available() {
            eprintln!("no AVX2/FMA on this CPU; skipping");
            return;
        }
        for (m, n, k) in [(1, 16, 1), (5, 32, 7), (6, 16, 3), (13, 48, 37), (97, 128, 128)] {
            let a = random(m * k, 1);
            let w = random(n * k, 2);
            let c0 = random(m * n, 3);
            // Reference: c0 + A Wᵀ, A row-major m × k, W torch-layout n × k.
            let expect: Vec<f64> = (0..m * n)
                .map(|at| {
                    let (i, j) = (at / n, at % n);
                    c0[at] as f64 + (0..k).map(|kk| a[i * k + kk] as f64 * w[j * k + kk] as f64).sum::<f64>()
                })
                .collect();
            let check = |got: &[f32], what: &str| {
                for (g, e) in got.iter().zip(&expect) {
                    assert!((*g as f64 - e).abs() < 1e-4 * (1.0 + e.abs()), "{what} m {m} n {n} k {k}: {g} vs {e}");
                }
            };
            // A row-major, B = Wᵀ packed.
            let mut packed = vec![f32::NAN; n * k];
            pack_transposed(&w, n, k, n, &mut packed);
            let mut c = c0.clone();
            unsafe {
                let lhs = Lhs { ptr: a.as_ptr(), row_stride: k, k_stride: 1 };
                gemm(m, n, k, lhs, Rhs::packed(packed.as_ptr(), k), &AddInto { c: c.as_mut_ptr(), ld: n });
            }
            check(&c, "packed");
            // A given transposed (k × m storage), B = Wᵀ stored row-major (k × n).
            let at: Vec<f32> = (0..k * m).map(|x| a[(x % m) * k + x / m]).collect();
            let wt: Vec<f32> = (0..k * n).map(|x| w[(x % n) * k + x / n]).collect();
            let mut c = c0.clone();
            unsafe {
                let lhs = Lhs { ptr: at.as_ptr(), row_stride: 1, k_stride: m };
                gemm(m, n, k, lhs, Rhs::row_major(wt.as_ptr(), n), &AddInto { c: c.as_mut_ptr(), ld: n });
            }
            check(&c, "transposed");
        }
    }

    #[test]
    fn the_residual_epilogue_is_relu_plus_input() {
        if !available() {
            return;
        }
        let (m, n, k) = (7, 16, 16);
        let a = random(m * k, 4);
        let w = random(n * k, 5);
        let bias = random(n, 6);
        let mut packed = vec![0.0; n * k];
        pack_transposed(&w, n, k, n, &mut packed);
        let (mut out, mut keep) = (vec![0.0f32; m * n], vec![0.0f32; m * n]);
        unsafe {
            let e = Residual { bias: bias.as_ptr(), input: a.as_ptr(), out: out.as_mut_ptr(), keep: keep.as_mut_ptr(), ld: n };
            gemm(m, n, k, Lhs { ptr: a.as_ptr(), row_stride: k, k_stride: 1 }, Rhs::packed(packed.as_ptr(), k), &e);
        }
        for i in 0..m {
            for j in 0..n {
                let dot: f64 = (0..k).map(|kk| a[i * k + kk] as f64 * w[j * k + kk] as f64).sum::<f64>() + bias[j] as f64;
                let r = dot.max(0.0);
                assert!((keep[i * n + j] as f64 - r).abs() < 1e-5);
                assert!((out[i * n + j] as f64 - (r + a[i * k + j] as f64)).abs() < 1e-5);
            }
        }
    }
}
