//! The NMF dynamics `v = f(x)` ([`crate::network::ode_func`]) and its vector-Jacobian product,
//! written out by hand for the fit engine: forward into a reusable activation workspace,
//! then the backward through the same activations, with every large product a `gemm` call
//! (the `gemm` crate picks its AVX-512 / AVX2+FMA / scalar kernels at run time from the CPU).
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

/// Per-row activations of one evaluation, plus the backward's scratch: sized once for a
/// chunk of at most `rows` rows and reused for every evaluation (no allocation per step).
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
    ga: Vec<f32>,
    gh: Vec<f32>,
}

impl Activations {
    pub fn new(rows: usize, hidden: usize) -> Self {
        let big = || vec![0.0f32; rows * hidden];
        Activations {
            rows,
            hidden,
            p: big(),
            h0: big(),
            r2: big(),
            h1: big(),
            r3: big(),
            h2: big(),
            v: vec![0.0; rows * 3],
            ga: big(),
            gh: big(),
        }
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
/// activations in `act` for a following [`backward`].
pub fn forward(w: &DynamicsView, x: &[f32], act: &mut Activations, out: &mut [f32]) {
    let h = w.hidden;
    let rows = x.len() / 3;
    assert!(rows <= act.rows && act.hidden == h && out.len() == rows * 3);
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

/// The vector-Jacobian product of the last [`forward`] (same `w`, same `x`): given
/// `gout = ∂L/∂v` it adds the weight gradients into `grad` and writes `gx = ∂L/∂x`.
pub fn backward(w: &DynamicsView, x: &[f32], gout: &[f32], act: &mut Activations, grad: &mut DynamicsGrad, gx: &mut [f32]) {
    let h = w.hidden;
    let rows = x.len() / 3;
    assert!(rows <= act.rows && gout.len() == rows * 3 && gx.len() == rows * 3);
    let n = rows * h;
    let Activations { p, h0, r2, h1, r3, h2, v, ga, gh, .. } = act;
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
