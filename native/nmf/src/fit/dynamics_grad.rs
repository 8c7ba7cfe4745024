//! The NMF dynamics `v = f(x)` ([`crate::network::ode_func`]) and its vector-Jacobian product,
//! written out by hand for the fit engine: forward into a reusable activation workspace,
//! then the backward through the same activations.
//!
//! Two paths, chosen per [`PackedWeights`] at run time:
//! - **AVX2 + FMA** (CPUs with AVX2 and FMA, hidden a multiple of 16): the H×H products run on
//!   the inference kernel's 6×16 register tile (`kernel::avx2`). The forward's residual layers
//!   apply bias, ReLU and the residual add to the accumulators (and keep `relu(·)` for the
//!   backward's mask); the backward's `ga · W` and `gaᵀ · input` read `ga`, `W` and the
//!   activations in place through strides, accumulating straight into `∂in` and `∂W`. The
//!   width-3 layers (l1, l4) and their gradients are single fused passes over the rows.
//! - **Portable**: every large product a `gemm` call (the `gemm` crate picks its AVX-512 /
//!   AVX2+FMA / scalar kernels at run time), with separate elementwise passes.
//!
//! The field, for one row `x` (3 values) and the shape condition `s = tanh(cond z)`:
//! `p = relu(W1 x + b1)`, `h0 = p ⊙ s`, `h1 = relu(W2 h0 + b2) + h0`,
//! `h2 = relu(W3 h1 + b3) + h1`, `v = tanh(W4 h2 + b4)`. Weights are in torch `Linear`
//! layout (`[out, in]`, row-major). Rows are independent, so a caller may split the points
//! into chunks and run each chunk on its own thread with its own [`Activations`] and
//! [`DynamicsGrad`].

/// One dynamics network's weights (borrowed from the fit engine's flat parameter vector)
/// and the shape condition `s` for the current code.
#[derive(Clone, Copy)]
pub struct DynamicsView<'a> {
    pub hidden: usize,
    pub l1_w: &'a [f32],
    pub l1_b: &'a [f32],
    pub l2_w: &'a [f32],
    pub l2_b: &'a [f32],
    pub l3_w: &'a [f32],
    pub l3_b: &'a [f32],
    pub l4_w: &'a [f32],
    pub l4_b: &'a [f32],
    /// `tanh(cond z)`, length `hidden`.
    pub s: &'a [f32],
}

/// Gradients of one dynamics network's `l1..l4` weights and of `s` (the caller maps the
/// latter through `tanh(cond z)` once per block, not once per row).
pub struct DynamicsGrad {
    pub l1_w: Vec<f32>,
    pub l1_b: Vec<f32>,
    pub l2_w: Vec<f32>,
    pub l2_b: Vec<f32>,
    pub l3_w: Vec<f32>,
    pub l3_b: Vec<f32>,
    pub l4_w: Vec<f32>,
    pub l4_b: Vec<f32>,
    pub s: Vec<f32>,
}

impl DynamicsGrad {
    pub fn zeros(hidden: usize) -> Self {
        let h = hidden;
        DynamicsGrad {
            l1_w: vec![0.0; h * 3],
            l1_b: vec![0.0; h],
            l2_w: vec![0.0; h * h],
            l2_b: vec![0.0; h],
            l3_w: vec![0.0; h * h],
            l3_b: vec![0.0; h],
            l4_w: vec![0.0; 3 * h],
            l4_b: vec![0.0; 3],
            s: vec![0.0; h],
        }
    }

    pub fn clear(&mut self) {
        for part in self.parts_mut() {
            part.fill(0.0);
        }
    }

    /// The parts in the order l1.w, l1.b, l2.w, l2.b, l3.w, l3.b, l4.w, l4.b, s.
    pub fn parts_mut(&mut self) -> [&mut Vec<f32>; 9] {
        [
            &mut self.l1_w,
            &mut self.l1_b,
            &mut self.l2_w,
            &mut self.l2_b,
            &mut self.l3_w,
            &mut self.l3_b,
            &mut self.l4_w,
            &mut self.l4_b,
            &mut self.s,
        ]
    }
}

/// The weights in the layouts the chosen path reads: `W2ᵀ`, `W3ᵀ` in 16-column panels and
/// the columns of `W1`. Refresh with [`PackedWeights::update`] whenever the weights change
/// (once per fit step per NODE block); sized once, so an update allocates nothing.
pub struct PackedWeights {
    hidden: usize,
    fast: bool,
    // The AVX2 panels of l2/l3 (empty on the portable path); read only by the x86_64 path.
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    l2_t: Vec<f32>,
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    l3_t: Vec<f32>,
    /// `l1.weight` columns: `[c][j] = W1[j][c]`.
    l1_cols: Vec<f32>,
}

impl PackedWeights {
    /// The fastest path this CPU runs for `hidden`: AVX2 + FMA where available and `hidden`
    /// is a multiple of 16, else the portable path. `MESHFLOW_DYNAMICS_KERNEL=portable` (the
    /// inference kernel's switch) picks the portable path here too, for comparisons.
    pub fn new(hidden: usize) -> Self {
        let forced_portable = std::env::var("MESHFLOW_DYNAMICS_KERNEL").is_ok_and(|k| k == "portable");
        #[cfg(target_arch = "x86_64")]
        let fast = !forced_portable && hidden % crate::kernel::avx2::PANEL == 0 && crate::kernel::avx2::available();
        #[cfg(not(target_arch = "x86_64"))]
        let fast = !forced_portable && false;
        Self::with_path(hidden, fast)
    }

    /// Always the portable (`gemm` crate) path: for parity tests and comparisons.
    pub fn portable(hidden: usize) -> Self {
        Self::with_path(hidden, false)
    }

    fn with_path(hidden: usize, fast: bool) -> Self {
        let big = if fast { hidden * hidden } else { 0 };
        PackedWeights { hidden, fast, l2_t: vec![0.0; big], l3_t: vec![0.0; big], l1_cols: vec![0.0; 3 * hidden] }
    }

    /// "avx2" or "portable".
    pub fn path_name(&self) -> &'static str {
        if self.fast { "avx2" } else { "portable" }
    }

    /// Repacks the weights of `w` (same hidden width as at construction).
    pub fn update(&mut self, w: &DynamicsView) {
        let h = self.hidden;
        assert_eq!(w.hidden, h, "PackedWeights::update: hidden {} != {h}", w.hidden);
        for j in 0..h {
            for c in 0..3 {
                self.l1_cols[c * h + j] = w.l1_w[j * 3 + c];
            }
        }
        #[cfg(target_arch = "x86_64")]
        if self.fast {
            crate::kernel::avx2::pack_transposed(w.l2_w, h, h, h, &mut self.l2_t);
            crate::kernel::avx2::pack_transposed(w.l3_w, h, h, h, &mut self.l3_t);
        }
    }
}

/// Per-row activations of one evaluation, sized once for a chunk of at most `rows` rows and
/// reused for every evaluation (no allocation per step): what [`backward`] reads.
pub struct Activations {
    rows: usize,
    hidden: usize,
    p: Vec<f32>,
    h0: Vec<f32>,
    r2: Vec<f32>,
    h1: Vec<f32>,
    r3: Vec<f32>,
    h2: Vec<f32>,
    v: Vec<f32>,
}

impl Activations {
    pub fn new(rows: usize, hidden: usize) -> Self {
        let big = || vec![0.0f32; rows * hidden];
        Activations { rows, hidden, p: big(), h0: big(), r2: big(), h1: big(), r3: big(), h2: big(), v: vec![0.0; rows * 3] }
    }

    /// Bytes one `Activations` of `rows × hidden` holds.
    pub fn bytes(rows: usize, hidden: usize) -> usize {
        (6 * rows * hidden + 3 * rows) * std::mem::size_of::<f32>()
    }
}

/// The backward's scratch, for at most `rows` rows; one per thread, shared by all the
/// evaluations it back-propagates.
pub struct VjpScratch {
    rows: usize,
    hidden: usize,
    ga: Vec<f32>,
    gh: Vec<f32>,
    /// ∂W1 of one backward in column layout `[c][j]`, added into `DynamicsGrad::l1_w` at its end
    /// (by the x86_64 AVX2 backward; the portable backward accumulates it directly).
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    gw1: Vec<f32>,
}

impl VjpScratch {
    pub fn new(rows: usize, hidden: usize) -> Self {
        VjpScratch { rows, hidden, ga: vec![0.0; rows * hidden], gh: vec![0.0; rows * hidden], gw1: vec![0.0; 3 * hidden] }
    }
}

/// `dst = [dst +] A·B` for row-major `dst` (`m × n`, row stride `n`); `A` (`m × k`) and
/// `B` (`k × n`) are given by their row and column strides, so transposes cost nothing.
/// Contract: the strides describe elements inside the slices (checked by the length asserts).
#[allow(clippy::too_many_arguments)]
fn matmul(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    accumulate: bool,
    a: &[f32],
    a_rs: usize,
    a_cs: usize,
    b: &[f32],
    b_rs: usize,
    b_cs: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(dst.len() >= m * n);
    assert!(k == 0 || a.len() > (m - 1) * a_rs + (k - 1) * a_cs);
    assert!(k == 0 || b.len() > (k - 1) * b_rs + (n - 1) * b_cs);
    // SAFETY: the asserts above keep every strided access inside the slices.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.as_ptr(),
            a_cs as isize,
            a_rs as isize,
            b.as_ptr(),
            b_cs as isize,
            b_rs as isize,
            if accumulate { 1.0 } else { 0.0 },
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// Column sums of a row-major `rows × cols` matrix added into `out` (length `cols`).
fn add_column_sums(out: &mut [f32], matrix: &[f32], cols: usize) {
    for row in matrix.chunks_exact(cols) {
        for (o, &x) in out.iter_mut().zip(row) {
            *o += x;
        }
    }
}

/// `out = f(x)` for `x.len() / 3` rows (at most the workspace's), keeping the
/// activations in `act` for a following [`backward`]. `packed` holds `w`'s current weights
/// ([`PackedWeights::update`]) and picks the path.
pub fn forward(w: &DynamicsView, packed: &PackedWeights, x: &[f32], act: &mut Activations, out: &mut [f32]) {
    let h = w.hidden;
    let rows = x.len() / 3;
    assert!(rows <= act.rows && act.hidden == h && packed.hidden == h && out.len() == rows * 3);
    #[cfg(target_arch = "x86_64")]
    if packed.fast {
        // SAFETY: `fast` is only set when AVX2 and FMA are detected and h % 16 == 0; the
        // asserts above size every buffer for `rows` rows.
        unsafe { fast::forward(w, packed, x, act, out) };
        return;
    }
    let n = rows * h;
    // p = relu(x W1ᵀ + b1), h0 = p ⊙ s.
    let (p, h0) = (&mut act.p[..n], &mut act.h0[..n]);
    matmul(rows, h, 3, p, false, x, 3, 1, w.l1_w, 1, 3);
    for (pr, h0r) in p.chunks_exact_mut(h).zip(h0.chunks_exact_mut(h)) {
        for j in 0..h {
            let pj = (pr[j] + w.l1_b[j]).max(0.0);
            pr[j] = pj;
            h0r[j] = pj * w.s[j];
        }
    }
    residual(h, rows, &act.h0[..n], w.l2_w, w.l2_b, &mut act.r2[..n], &mut act.h1[..n]);
    residual(h, rows, &act.h1[..n], w.l3_w, w.l3_b, &mut act.r3[..n], &mut act.h2[..n]);
    // v = tanh(h2 W4ᵀ + b4).
    matmul(rows, 3, h, out, false, &act.h2[..n], h, 1, w.l4_w, 1, h);
    for (o, v) in out.chunks_exact_mut(3).zip(act.v.chunks_exact_mut(3)) {
        for c in 0..3 {
            let value = (o[c] + w.l4_b[c]).tanh();
            o[c] = value;
            v[c] = value;
        }
    }
}

/// `r = relu(W input + b)`, `output = r + input` (one residual layer, `[rows, h]`).
fn residual(h: usize, rows: usize, input: &[f32], weight: &[f32], bias: &[f32], r: &mut [f32], output: &mut [f32]) {
    // r = input · Wᵀ: B(k, n) = W[n, k].
    matmul(rows, h, h, r, false, input, h, 1, weight, 1, h);
    for ((rr, orow), irow) in r.chunks_exact_mut(h).zip(output.chunks_exact_mut(h)).zip(input.chunks_exact(h)) {
        for j in 0..h {
            let value = (rr[j] + bias[j]).max(0.0);
            rr[j] = value;
            orow[j] = value + irow[j];
        }
    }
}

/// The vector-Jacobian product of the last [`forward`] (same `w`, `packed` and `x`): given
/// `gout = ∂L/∂v` it adds the weight gradients into `grad` and writes `gx = ∂L/∂x`.
#[allow(clippy::too_many_arguments)]
pub fn backward(
    w: &DynamicsView,
    packed: &PackedWeights,
    x: &[f32],
    gout: &[f32],
    act: &Activations,
    scratch: &mut VjpScratch,
    grad: &mut DynamicsGrad,
    gx: &mut [f32],
) {
    let h = w.hidden;
    let rows = x.len() / 3;
    assert!(rows <= act.rows && act.hidden == h && packed.hidden == h && gout.len() == rows * 3 && gx.len() == rows * 3);
    assert!(rows <= scratch.rows && scratch.hidden == h && grad.l2_w.len() == h * h && grad.s.len() == h);
    #[cfg(target_arch = "x86_64")]
    if packed.fast {
        // SAFETY: as in `forward`; the activations are those of the last forward on `x`.
        unsafe { fast::backward(w, packed, x, gout, act, scratch, grad, gx) };
        return;
    }
    let n = rows * h;
    let Activations { p, h0, r2, h1, r3, h2, v, .. } = act;
    let VjpScratch { ga, gh, .. } = scratch;
    let (p, h0, r2, h1, r3, h2, ga, gh) =
        (&p[..n], &h0[..n], &r2[..n], &h1[..n], &r3[..n], &h2[..n], &mut ga[..n], &mut gh[..n]);
    // Layer 4: v = tanh(a4). ga4 is rows × 3, kept in the first 3·rows of `gx` (free now).
    let ga4 = &mut *gx;
    for ((g, &o), &vv) in ga4.iter_mut().zip(gout).zip(&v[..rows * 3]) {
        *g = o * (1.0 - vv * vv);
    }
    add_column_sums(&mut grad.l4_b, ga4, 3);
    // ∂W4 += ga4ᵀ h2; gh = ∂L/∂h2 = ga4 · W4.
    matmul(3, h, rows, &mut grad.l4_w, true, ga4, 1, 3, h2, h, 1);
    matmul(rows, h, 3, gh, false, ga4, 3, 1, w.l4_w, h, 1);
    // Layers 3 and 2: out = relu(W in + b) + in. gh goes from ∂L/∂out to ∂L/∂in.
    residual_backward(h, rows, h1, r3, w.l3_w, &mut grad.l3_w, &mut grad.l3_b, ga, gh);
    residual_backward(h, rows, h0, r2, w.l2_w, &mut grad.l2_w, &mut grad.l2_b, ga, gh);
    // h0 = p ⊙ s, p = relu(W1 x + b1).
    for ((ghr, pr), gar) in gh.chunks_exact(h).zip(p.chunks_exact(h)).zip(ga.chunks_exact_mut(h)) {
        for j in 0..h {
            grad.s[j] += ghr[j] * pr[j];
            gar[j] = if pr[j] > 0.0 { ghr[j] * w.s[j] } else { 0.0 };
        }
    }
    add_column_sums(&mut grad.l1_b, ga, h);
    // ∂W1 += ga1ᵀ x; gx = ga1 · W1.
    matmul(h, 3, rows, &mut grad.l1_w, true, ga, 1, h, x, 3, 1);
    matmul(rows, 3, h, gx, false, ga, h, 1, w.l1_w, 3, 1);
}

/// Backward of `out = r + input`, `r = relu(input Wᵀ + b)`: `gh` holds ∂L/∂out on entry and
/// ∂L/∂input on return; `ga` is scratch.
#[allow(clippy::too_many_arguments)]
fn residual_backward(
    h: usize,
    rows: usize,
    input: &[f32],
    r: &[f32],
    weight: &[f32],
    grad_w: &mut [f32],
    grad_b: &mut [f32],
    ga: &mut [f32],
    gh: &mut [f32],
) {
    for ((g, &o), &rv) in ga.iter_mut().zip(gh.iter()).zip(r) {
        *g = if rv > 0.0 { o } else { 0.0 };
    }
    add_column_sums(grad_b, ga, h);
    // ∂W += gaᵀ · input: A(m = out, k = row) = ga[row, out].
    matmul(h, h, rows, grad_w, true, ga, 1, h, input, h, 1);
    // ∂input = ∂out + ga · W.
    matmul(rows, h, h, gh, true, ga, h, 1, weight, h, 1);
}

/// The AVX2 + FMA path (see the module documentation).
#[cfg(target_arch = "x86_64")]
mod fast {
    use super::{Activations, DynamicsGrad, DynamicsView, PackedWeights, VjpScratch};
    use crate::kernel::avx2::{gemm, AddInto, Lhs, Residual, Rhs};

    /// Lanes of the independent partial sums of the width-3 layers' dot products.
    const LANES: usize = 16;

    /// `Σ a[i]·b[i]` over a length that is a multiple of 16, in 16 independent lanes (so it
    /// vectorises without reassociation).
    #[inline(always)]
    fn dot(a: &[f32], b: &[f32]) -> f32 {
        let mut acc = [0.0f32; LANES];
        for (ac, bc) in a.chunks_exact(LANES).zip(b.chunks_exact(LANES)) {
            for ((s, &x), &y) in acc.iter_mut().zip(ac).zip(bc) {
                *s += x * y;
            }
        }
        acc.iter().sum()
    }

    /// Contract: AVX2 + FMA available, `w.hidden % 16 == 0`, buffers sized for the rows of `x`.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn forward(w: &DynamicsView, packed: &PackedWeights, x: &[f32], act: &mut Activations, out: &mut [f32]) {
        let h = w.hidden;
        let rows = x.len() / 3;
        let n = rows * h;
        let (c0, c1, c2) = (&packed.l1_cols[..h], &packed.l1_cols[h..2 * h], &packed.l1_cols[2 * h..]);
        // p = relu(W1 x + b1), h0 = p ⊙ s: one pass.
        for ((xr, pr), h0r) in x.chunks_exact(3).zip(act.p[..n].chunks_exact_mut(h)).zip(act.h0[..n].chunks_exact_mut(h)) {
            let (x0, x1, x2) = (xr[0], xr[1], xr[2]);
            let terms = c0.iter().zip(c1).zip(c2).zip(w.l1_b).zip(w.s);
            for ((pv, hv), ((((&a, &b), &c), &bias), &s)) in pr.iter_mut().zip(h0r.iter_mut()).zip(terms) {
                let value = (x0 * a + x1 * b + x2 * c + bias).max(0.0);
                *pv = value;
                *hv = value * s;
            }
        }
        // h1 = relu(h0 W2ᵀ + b2) + h0 and h2 = relu(h1 W3ᵀ + b3) + h1, relu kept in r2 / r3.
        for (input, weight, bias, keep, output) in [
            (act.h0.as_ptr(), &packed.l2_t, w.l2_b, act.r2.as_mut_ptr(), act.h1.as_mut_ptr()),
            (act.h1.as_ptr(), &packed.l3_t, w.l3_b, act.r3.as_mut_ptr(), act.h2.as_mut_ptr()),
        ] {
            let lhs = Lhs { ptr: input, row_stride: h, k_stride: 1 };
            let epilogue = Residual { bias: bias.as_ptr(), input, out: output, keep, ld: h };
            gemm(rows, h, h, lhs, Rhs::packed(weight.as_ptr(), h), &epilogue);
        }
        // v = tanh(h2 W4ᵀ + b4).
        let (w40, w41, w42) = (&w.l4_w[..h], &w.l4_w[h..2 * h], &w.l4_w[2 * h..]);
        for ((h2r, o), v) in act.h2[..n].chunks_exact(h).zip(out.chunks_exact_mut(3)).zip(act.v.chunks_exact_mut(3)) {
            for (c, weights) in [w40, w41, w42].into_iter().enumerate() {
                let value = (dot(h2r, weights) + w.l4_b[c]).tanh();
                o[c] = value;
                v[c] = value;
            }
        }
    }

    /// Contract: as [`forward`], after a forward on the same `x` into `act`.
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn backward(
        w: &DynamicsView,
        packed: &PackedWeights,
        x: &[f32],
        gout: &[f32],
        act: &Activations,
        scratch: &mut VjpScratch,
        grad: &mut DynamicsGrad,
        gx: &mut [f32],
    ) {
        let h = w.hidden;
        let rows = x.len() / 3;
        let n = rows * h;
        let Activations { p, h0, r2, h1, r3, h2, v, .. } = act;
        let VjpScratch { ga, gh, gw1, .. } = scratch;
        // Layer 4: ga4 = gout ⊙ (1 − v²); ∂b4 += ga4; ∂W4 += ga4ᵀ h2; gh = ga4 · W4, one pass.
        let (w40, w41, w42) = (&w.l4_w[..h], &w.l4_w[h..2 * h], &w.l4_w[2 * h..]);
        {
            let (g40, rest) = grad.l4_w.split_at_mut(h);
            let (g41, g42) = rest.split_at_mut(h);
            for ((h2r, ghr), (go, vv)) in h2[..n].chunks_exact(h).zip(gh[..n].chunks_exact_mut(h)).zip(gout.chunks_exact(3).zip(v.chunks_exact(3))) {
                let a: [f32; 3] = std::array::from_fn(|c| go[c] * (1.0 - vv[c] * vv[c]));
                for c in 0..3 {
                    grad.l4_b[c] += a[c];
                }
                let weights = w40.iter().zip(w41).zip(w42);
                let grads = g40.iter_mut().zip(g41.iter_mut()).zip(g42.iter_mut());
                for (((g, &hv), ((&u0, &u1), &u2)), ((d0, d1), d2)) in ghr.iter_mut().zip(h2r).zip(weights).zip(grads) {
                    *d0 += a[0] * hv;
                    *d1 += a[1] * hv;
                    *d2 += a[2] * hv;
                    *g = a[0] * u0 + a[1] * u1 + a[2] * u2;
                }
            }
        }
        // Layers 3 and 2: out = r + in, r = relu(in Wᵀ + b). gh goes from ∂out to ∂in.
        for (input, r, weight, grad_w, grad_b) in [
            (&h1[..n], &r3[..n], w.l3_w, &mut grad.l3_w, &mut grad.l3_b),
            (&h0[..n], &r2[..n], w.l2_w, &mut grad.l2_w, &mut grad.l2_b),
        ] {
            // ga = gh ⊙ [r > 0]; ∂b += Σ_rows ga.
            for ((gar, ghr), rr) in ga[..n].chunks_exact_mut(h).zip(gh[..n].chunks_exact(h)).zip(r.chunks_exact(h)) {
                for (((g, &o), &rv), b) in gar.iter_mut().zip(ghr).zip(rr).zip(grad_b.iter_mut()) {
                    let value = if rv > 0.0 { o } else { 0.0 };
                    *g = value;
                    *b += value;
                }
            }
            // ∂W[out][in] += Σ_rows ga[row][out] · input[row][in]: A = gaᵀ, B = input.
            let lhs = Lhs { ptr: ga.as_ptr(), row_stride: 1, k_stride: h };
            gemm(h, h, rows, lhs, Rhs::row_major(input.as_ptr(), h), &AddInto { c: grad_w.as_mut_ptr(), ld: h });
            // ∂in = ∂out + ga · W (B(k = out, j = in) = W[out][in], row-major).
            let lhs = Lhs { ptr: ga.as_ptr(), row_stride: h, k_stride: 1 };
            gemm(rows, h, h, lhs, Rhs::row_major(weight.as_ptr(), h), &AddInto { c: gh.as_mut_ptr(), ld: h });
        }
        // h0 = p ⊙ s, p = relu(W1 x + b1): ∂s += gh ⊙ p; ga1 = gh ⊙ s ⊙ [p > 0]; ∂b1 += ga1;
        // ∂W1 += ga1ᵀ x; gx = ga1 · W1, one pass.
        gw1.fill(0.0);
        let (c0, c1, c2) = (&packed.l1_cols[..h], &packed.l1_cols[h..2 * h], &packed.l1_cols[2 * h..]);
        {
            let (g0, rest) = gw1.split_at_mut(h);
            let (g1, g2) = rest.split_at_mut(h);
            for (((ghr, pr), gar), (xr, gxr)) in
                gh[..n].chunks_exact(h).zip(p[..n].chunks_exact(h)).zip(ga[..n].chunks_exact_mut(h)).zip(x.chunks_exact(3).zip(gx.chunks_exact_mut(3)))
            {
                let (x0, x1, x2) = (xr[0], xr[1], xr[2]);
                let terms = grad.s.iter_mut().zip(w.s).zip(grad.l1_b.iter_mut());
                let grads = g0.iter_mut().zip(g1.iter_mut()).zip(g2.iter_mut());
                for ((((g, &o), &pv), ((gs, &s), gb)), ((d0, d1), d2)) in gar.iter_mut().zip(ghr).zip(pr).zip(terms).zip(grads) {
                    *gs += o * pv;
                    let value = if pv > 0.0 { o * s } else { 0.0 };
                    *g = value;
                    *gb += value;
                    *d0 += value * x0;
                    *d1 += value * x1;
                    *d2 += value * x2;
                }
                gxr[0] = dot(gar, c0);
                gxr[1] = dot(gar, c1);
                gxr[2] = dot(gar, c2);
            }
        }
        for j in 0..h {
            for c in 0..3 {
                grad.l1_w[j * 3 + c] += gw1[c * h + j];
            }
        }
    }
}
