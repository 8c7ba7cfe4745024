//! The NMF dynamics network (official `ODEFunc`, docs/nmf-architecture.md §1.3) as one fused,
//! allocation-free CPU kernel:
//!
//! ```text
//! p = ReLU(l1(x));  s = tanh(cond(z));  h = p ⊙ s
//! h = ReLU(l2(h)) + h;  h = ReLU(l3(h)) + h;  v = tanh(l4(h))
//! ```
//!
//! `z` is constant during a solve, so `s` is one H-vector per shape, computed once in
//! [`FusedDynamics::new`]; the official code recomputes `cond(z)` for every point at every
//! evaluation, which is the same mathematics. Each evaluation is then two N×H×H matmuls.
//!
//! Layout: rows (points) are split into blocks that one thread carries through all four layers
//! while they stay in its L2 cache. The two residual layers use an AVX-512 micro-kernel against
//! weights packed once into 32-column panels, with bias, ReLU and the residual add applied to the
//! accumulators before they are stored (no extra passes over memory). Without AVX-512 the same
//! blocking runs a 6×16 AVX2 + FMA micro-kernel (`avx2.rs`) with the same fused epilogue, and
//! without AVX2 the `gemm` crate with a separate epilogue pass. Hidden activations are
//! padded with zero columns to a multiple of 32; zero weights and biases keep the padding zero.
//!
//! On CPUs with AMX (and an OS that grants its tile state) the residual layers run on AMX tiles
//! in split-bf16 by default (see `amx.rs`): bf16x6, three exact bf16 parts per f32 and six tile
//! products, which is as accurate per evaluation as the f32 kernel (one paper-size evaluation
//! against the f64 reference: 3.5e-7 relative, the f32 kernel 4.4e-7) at ~1.8× less CPU.
//! `MESHFLOW_DYNAMICS_KERNEL=amx-bf16x3` (16-bit split, 3.9e-6, ~2.7× less CPU), `avx512` or
//! `portable` picks a kernel explicitly. With AMX every solver-parity case keeps torchdiffeq's
//! nfe/accepted/rejected counts and the paper-style solves stay within 3e-6 of torch; the long
//! solves of the sharp test field (T = 1 and 4) amplify the different rounding order to 2.3e-4
//! (the f32 kernel: 4.5e-5), which `tests/solver_parity.rs` allows for those runs only.

use std::sync::atomic::{AtomicUsize, Ordering};

use meshflow_mesh::rng::SplitMix64;
use rayon::prelude::*;

use crate::ode::VectorField;

#[cfg(target_arch = "x86_64")]
mod amx;
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx2;

/// Weights of one official `ODEFunc`, in torch `Linear` layout (`weight[out][in]`, row-major).
#[derive(Clone, Debug, PartialEq)]
pub struct OdeFuncWeights {
    pub hidden: usize,
    pub latent: usize,
    /// `l1.weight` [H, 3]
    pub l1_w: Vec<f32>,
    /// `l1.bias` [H]
    pub l1_b: Vec<f32>,
    /// `cond.weight` [H, Z]
    pub cond_w: Vec<f32>,
    /// `cond.bias` [H]
    pub cond_b: Vec<f32>,
    /// `l2.weight` [H, H]
    pub l2_w: Vec<f32>,
    pub l2_b: Vec<f32>,
    /// `l3.weight` [H, H]
    pub l3_w: Vec<f32>,
    pub l3_b: Vec<f32>,
    /// `l4.weight` [3, H]
    pub l4_w: Vec<f32>,
    /// `l4.bias` [3]
    pub l4_b: Vec<f32>,
}

impl OdeFuncWeights {
    /// Checks that every tensor has the length its layer needs and holds finite values.
    pub fn validate(&self) -> Result<(), String> {
        let (h, z) = (self.hidden, self.latent);
        if h == 0 || z == 0 {
            return Err(format!("ODEFunc sizes must be positive, got hidden {h}, latent {z}"));
        }
        let expected = [
            ("l1.weight", &self.l1_w, h * 3),
            ("l1.bias", &self.l1_b, h),
            ("cond.weight", &self.cond_w, h * z),
            ("cond.bias", &self.cond_b, h),
            ("l2.weight", &self.l2_w, h * h),
            ("l2.bias", &self.l2_b, h),
            ("l3.weight", &self.l3_w, h * h),
            ("l3.bias", &self.l3_b, h),
            ("l4.weight", &self.l4_w, 3 * h),
            ("l4.bias", &self.l4_b, 3),
        ];
        for (name, values, len) in expected {
            if values.len() != len {
                return Err(format!(
                    "ODEFunc {name} has {} values, expected {len} (hidden {h}, latent {z})",
                    values.len()
                ));
            }
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(format!("ODEFunc {name} has a non-finite value at index {i}"));
            }
        }
        Ok(())
    }

    /// Seeded weights with torch's default `Linear` init range `U(−1/√fan_in, 1/√fan_in)`,
    /// for tests and benchmarks.
    pub fn random(hidden: usize, latent: usize, seed: u64) -> Self {
        let mut rng = SplitMix64::new(seed);
        let mut uniform = |len: usize, fan_in: usize| -> Vec<f32> {
            let bound = 1.0 / (fan_in as f64).sqrt();
            (0..len).map(|_| ((rng.next_f64() * 2.0 - 1.0) * bound) as f32).collect()
        };
        OdeFuncWeights {
            hidden,
            latent,
            l1_w: uniform(hidden * 3, 3),
            l1_b: uniform(hidden, 3),
            cond_w: uniform(hidden * latent, latent),
            cond_b: uniform(hidden, latent),
            l2_w: uniform(hidden * hidden, hidden),
            l2_b: uniform(hidden, hidden),
            l3_w: uniform(hidden * hidden, hidden),
            l3_b: uniform(hidden, hidden),
            l4_w: uniform(3 * hidden, hidden),
            l4_b: uniform(3, hidden),
        }
    }

    /// Floating-point operations of one evaluation on `n_points` points with `cond(z)`
    /// hoisted out (multiply and add counted separately).
    pub fn flops_per_eval(&self, n_points: usize) -> f64 {
        let (n, h) = (n_points as f64, self.hidden as f64);
        2.0 * n * (3.0 * h + 2.0 * h * h + 3.0 * h)
    }
}

/// `s = tanh(cond(z))`, accumulated in f64.
pub fn shape_scale(weights: &OdeFuncWeights, z: &[f32]) -> Vec<f32> {
    (0..weights.hidden)
        .map(|j| {
            let row = &weights.cond_w[j * weights.latent..(j + 1) * weights.latent];
            let dot: f64 = row.iter().zip(z).map(|(&w, &zi)| w as f64 * zi as f64).sum();
            (dot + weights.cond_b[j] as f64).tanh() as f32
        })
        .collect()
}

/// Columns per packed weight panel and the padding unit of the hidden width.
const PANEL: usize = 32;
/// Rows of the AVX-512 micro-tile.
const TILE_ROWS: usize = 14;
/// Most rows a thread carries through all layers at once: 2 activation buffers of
/// 112×512 floats (458 KB) plus one 1 MB weight matrix fit a 2 MB L2.
const BLOCK_ROWS: usize = TILE_ROWS * 8;

/// Most rows per block on the AVX2 path: the block's two activation buffers (2 × 96 KB at
/// hidden 512) stay in a 512 KB L2 (AMD Zen 2/3) next to the weight panel being streamed.
#[cfg(target_arch = "x86_64")]
const AVX2_BLOCK_ROWS: usize = avx2::TILE_ROWS * 8;

/// Most rows per block on the AMX path (whole 32-row register blocks): the block's f32 and
/// split activations (4 × 128 KB at hidden 512) stay in L2 next to the 1 MB split weights.
#[cfg(target_arch = "x86_64")]
const AMX_BLOCK_ROWS: usize = amx::ROW_PAIR * 4;

/// The split `MESHFLOW_DYNAMICS_KERNEL=amx` means.
#[cfg(target_arch = "x86_64")]
const AMX_SPLIT: amx::Split = amx::Split::Bf16x6;

/// Splits `n_points` rows into blocks of whole `tile_rows`-row tiles (at most `block_rows`
/// rows), with a block count that is a multiple of `workers` and tile counts differing by at
/// most one, so the workers finish together. Returns the first row of each block and a final
/// `n_points`.
fn block_starts(n_points: usize, workers: usize, tile_rows: usize, block_rows: usize) -> Vec<usize> {
    let tiles = n_points.div_ceil(tile_rows);
    let per_block = block_rows / tile_rows;
    let workers = workers.max(1);
    let blocks = tiles.div_ceil(per_block).div_ceil(workers) * workers;
    let blocks = blocks.clamp(1, tiles.max(1));
    let mut starts: Vec<usize> = (0..blocks).map(|b| (b * tiles / blocks * tile_rows).min(n_points)).collect();
    starts.push(n_points);
    starts
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kernel {
    #[cfg(target_arch = "x86_64")]
    Avx512,
    /// The 6×16 AVX2 + FMA micro-kernel (`avx2.rs`) for CPUs without AVX-512.
    #[cfg(target_arch = "x86_64")]
    Avx2,
    /// AMX tiles in split-bf16 for the residual layers, AVX-512 for the rest.
    #[cfg(target_arch = "x86_64")]
    Amx(amx::Split),
    Portable,
}

impl Kernel {
    /// Rows per tile and most rows per block.
    fn blocking(self) -> (usize, usize) {
        match self {
            #[cfg(target_arch = "x86_64")]
            Kernel::Amx(_) => (amx::ROW_PAIR, AMX_BLOCK_ROWS),
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => (avx2::TILE_ROWS, AVX2_BLOCK_ROWS),
            _ => (TILE_ROWS, BLOCK_ROWS),
        }
    }
}

/// A residual layer `h ↦ ReLU(W h + b) + h` with weights prepared for the active kernel.
struct ResidualLinear {
    /// AVX-512: panels of 32 output columns, each `[k][32]`; AVX2: panels of 16, `[k][16]`;
    /// portable: `Wᵀ` as `[H][Hp]`; AMX: empty.
    packed: Vec<f32>,
    /// AMX: split-bf16 weight tiles (see [`amx::pack_weights`]); other kernels: empty.
    #[cfg(target_arch = "x86_64")]
    tiles: Vec<amx::Line>,
    /// Bias padded to Hp with zeros.
    bias: Vec<f32>,
}

impl ResidualLinear {
    fn new(w: &[f32], b: &[f32], hidden: usize, padded: usize, kernel: Kernel) -> Self {
        let mut bias = vec![0.0f32; padded];
        bias[..hidden].copy_from_slice(b);
        #[cfg(target_arch = "x86_64")]
        if let Kernel::Amx(split) = kernel {
            return ResidualLinear { packed: Vec::new(), tiles: amx::pack_weights(w, hidden, padded, split), bias };
        }
        let mut packed = vec![0.0f32; hidden * padded];
        match kernel {
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => {
                for panel in 0..padded / PANEL {
                    for k in 0..hidden {
                        for c in 0..PANEL {
                            let j = panel * PANEL + c;
                            if j < hidden {
                                packed[(panel * hidden + k) * PANEL + c] = w[j * hidden + k];
                            }
                        }
                    }
                }
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => avx2::pack_transposed(w, hidden, hidden, padded, &mut packed),
            Kernel::Portable => {
                for k in 0..hidden {
                    for j in 0..hidden {
                        packed[k * padded + j] = w[j * hidden + k];
                    }
                }
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Amx(_) => unreachable!("packed above"),
        }
        ResidualLinear {
            packed,
            #[cfg(target_arch = "x86_64")]
            tiles: Vec::new(),
            bias,
        }
    }
}

/// One worker's activation buffers, `BLOCK_ROWS × Hp` each, reused across evaluations.
struct Scratch {
    ping: Vec<f32>,
    pong: Vec<f32>,
    /// One k-major 14-row tile for the AVX-512 micro-kernel (x86_64 only, like that kernel).
    #[cfg(target_arch = "x86_64")]
    tile: Vec<f32>,
    /// AMX: the block's activations split into bf16 tiles, the input of each residual layer.
    #[cfg(target_arch = "x86_64")]
    split_in: Vec<amx::Line>,
    #[cfg(target_arch = "x86_64")]
    split_mid: Vec<amx::Line>,
}

/// The official dynamics for one shape code, evaluated on `n_points` points (state N×3).
pub struct FusedDynamics {
    n_points: usize,
    hidden: usize,
    padded: usize,
    kernel: Kernel,
    /// `l1.weight` columns (one Hp vector per input coordinate), bias and `s`, zero-padded.
    l1_cols: [Vec<f32>; 3],
    l1_b: Vec<f32>,
    shape_scale: Vec<f32>,
    l2: ResidualLinear,
    l3: ResidualLinear,
    /// `l4.weight` rows padded to Hp.
    l4_rows: [Vec<f32>; 3],
    l4_b: [f32; 3],
    workers: Vec<Scratch>,
    /// Row ranges of the blocks: block b is `block_starts[b]..block_starts[b + 1]`.
    block_starts: Vec<usize>,
}

impl FusedDynamics {
    /// Builds the kernel for shape code `z` (length `weights.latent`).
    ///
    /// # Panics
    /// If the weights or `z` are inconsistent; use [`FusedDynamics::try_new`] (or
    /// [`OdeFuncWeights::validate`]) on untrusted input.
    pub fn new(weights: &OdeFuncWeights, z: &[f32], n_points: usize) -> Self {
        Self::try_new(weights, z, n_points).unwrap_or_else(|e| panic!("FusedDynamics::new: {e}"))
    }

    /// Like [`FusedDynamics::new`], but returns an error naming the problem.
    pub fn try_new(weights: &OdeFuncWeights, z: &[f32], n_points: usize) -> Result<Self, String> {
        Self::with_kernel(weights, z, n_points, Kernel::detect()?)
    }

    fn with_kernel(weights: &OdeFuncWeights, z: &[f32], n_points: usize, kernel: Kernel) -> Result<Self, String> {
        weights.validate()?;
        if z.len() != weights.latent {
            return Err(format!("shape code has {} values, the ODEFunc expects {}", z.len(), weights.latent));
        }
        if let Some(i) = z.iter().position(|v| !v.is_finite()) {
            return Err(format!("shape code is non-finite at index {i}"));
        }
        let hidden = weights.hidden;
        let padded = hidden.div_ceil(PANEL) * PANEL;
        let pad = |v: &[f32]| {
            let mut p = vec![0.0f32; padded];
            p[..v.len()].copy_from_slice(v);
            p
        };
        let l1_cols = std::array::from_fn(|c| {
            let col: Vec<f32> = (0..hidden).map(|j| weights.l1_w[j * 3 + c]).collect();
            pad(&col)
        });
        let l4_rows = std::array::from_fn(|c| pad(&weights.l4_w[c * hidden..(c + 1) * hidden]));
        let threads = rayon::current_num_threads().max(1);
        let (tile_rows, block_rows) = kernel.blocking();
        let block_starts = block_starts(n_points, threads, tile_rows, block_rows);
        #[cfg(target_arch = "x86_64")]
        let split_len = if let Kernel::Amx(split) = kernel { amx::split_len(block_rows, padded, split) } else { 0 };
        let workers = (0..threads.min(block_starts.len() - 1).max(1))
            .map(|_| Scratch {
                ping: vec![0.0; block_rows * padded],
                pong: vec![0.0; block_rows * padded],
                #[cfg(target_arch = "x86_64")]
                tile: if matches!(kernel, Kernel::Avx512) { vec![0.0; TILE_ROWS * hidden] } else { Vec::new() },
                #[cfg(target_arch = "x86_64")]
                split_in: vec![amx::ZERO_LINE; split_len],
                #[cfg(target_arch = "x86_64")]
                split_mid: vec![amx::ZERO_LINE; split_len],
            })
            .collect();
        Ok(FusedDynamics {
            n_points,
            hidden,
            padded,
            kernel,
            l1_cols,
            l1_b: pad(&weights.l1_b),
            shape_scale: pad(&shape_scale(weights, z)),
            l2: ResidualLinear::new(&weights.l2_w, &weights.l2_b, hidden, padded, kernel),
            l3: ResidualLinear::new(&weights.l3_w, &weights.l3_b, hidden, padded, kernel),
            l4_rows,
            l4_b: [weights.l4_b[0], weights.l4_b[1], weights.l4_b[2]],
            workers,
            block_starts,
        })
    }

    pub fn n_points(&self) -> usize {
        self.n_points
    }

    /// Which matmul kernel runs: "avx512", "avx2", "amx-bf16x3" / "amx-bf16x6" (split-bf16 tiles) or
    /// "portable" (the `gemm` crate).
    pub fn kernel_name(&self) -> &'static str {
        match self.kernel {
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => "avx512",
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => "avx2",
            #[cfg(target_arch = "x86_64")]
            Kernel::Amx(amx::Split::Bf16x3) => "amx-bf16x3",
            #[cfg(target_arch = "x86_64")]
            Kernel::Amx(amx::Split::Bf16x6) => "amx-bf16x6",
            Kernel::Portable => "portable",
        }
    }

    /// Runs one block of rows `[row0, row0 + rows)` through the network.
    fn block(&self, scratch: &mut Scratch, state: &[f32], out: &mut [f32]) {
        let rows = out.len() / 3;
        let hp = self.padded;
        match self.kernel {
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => unsafe {
                // SAFETY: Kernel::Avx512 is only chosen when avx512f and fma are detected.
                // The residual layers run on whole 14-row tiles of the full scratch buffers.
                let (ping, pong) = (&mut scratch.ping[..], &mut scratch.pong[..]);
                avx512::first_layer(self, state, &mut ping[..rows * hp]);
                // The spare rows of the last tile start from zero every evaluation, so they
                // cannot grow through the residual layers over many evaluations.
                ping[rows * hp..rows.div_ceil(TILE_ROWS) * TILE_ROWS * hp].fill(0.0);
                avx512::residual(ping, pong, &mut scratch.tile, rows, hp, self.hidden, &self.l2);
                avx512::residual(pong, ping, &mut scratch.tile, rows, hp, self.hidden, &self.l3);
                avx512::last_layer(self, &ping[..rows * hp], out);
            },
            #[cfg(target_arch = "x86_64")]
            Kernel::Amx(split) => unsafe {
                // SAFETY: Kernel::Amx is only chosen when `amx::available()` (AMX-BF16,
                // AVX-512F/BW, tile state granted). The residual layers read the split tiles
                // (zero past `rows`) and write only the `rows` real rows.
                let (ping, pong) = (&mut scratch.ping[..rows * hp], &mut scratch.pong[..rows * hp]);
                avx512::first_layer(self, state, ping);
                amx::split_rows(ping, rows, hp, split, &mut scratch.split_in);
                let (l2, l3) = (&self.l2, &self.l3);
                amx::residual(&scratch.split_in, ping, pong, Some(&mut scratch.split_mid), rows, hp, split, &l2.tiles, &l2.bias);
                amx::residual(&scratch.split_mid, pong, ping, None, rows, hp, split, &l3.tiles, &l3.bias);
                avx512::last_layer(self, ping, out);
            },
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => unsafe {
                // SAFETY: Kernel::Avx2 is only chosen when avx2 and fma are detected. The
                // products cover exactly `rows` rows of width hp (k = hidden: the padding
                // columns of the input are zero and skipped) inside the scratch buffers.
                let ping = &mut scratch.ping[..rows * hp];
                let pong = &mut scratch.pong[..rows * hp];
                avx2_first_layer(self, state, ping);
                avx2_residual(ping, pong, rows, hp, self.hidden, &self.l2);
                avx2_residual(pong, ping, rows, hp, self.hidden, &self.l3);
                avx2_last_layer(self, ping, out);
            },
            Kernel::Portable => {
                let ping = &mut scratch.ping[..rows * hp];
                let pong = &mut scratch.pong[..rows * hp];
                first_layer(self, state, ping);
                portable_residual(ping, pong, rows, hp, self.hidden, &self.l2);
                portable_residual(pong, ping, rows, hp, self.hidden, &self.l3);
                last_layer(self, ping, out);
            }
        }
    }
}

impl Kernel {
    /// The default kernel for this CPU, or the one `MESHFLOW_DYNAMICS_KERNEL` names
    /// (`amx`, `avx512`, `avx2` or `portable`; for benchmarks and for ruling a kernel out when
    /// debugging). Naming a kernel this CPU/OS cannot run is an error, not a silent fallback.
    fn detect() -> Result<Kernel, String> {
        match std::env::var("MESHFLOW_DYNAMICS_KERNEL") {
            Err(_) => Ok(Kernel::default_for_cpu()),
            Ok(name) => Kernel::named(&name),
        }
    }

    fn named(name: &str) -> Result<Kernel, String> {
        match name {
            "portable" => Ok(Kernel::Portable),
            #[cfg(target_arch = "x86_64")]
            "avx512" if Kernel::avx512_available() => Ok(Kernel::Avx512),
            #[cfg(target_arch = "x86_64")]
            "avx2" if avx2::available() => Ok(Kernel::Avx2),
            #[cfg(target_arch = "x86_64")]
            "amx" | "amx-bf16x3" | "amx-bf16x6" => {
                let split = match name {
                    "amx-bf16x3" => amx::Split::Bf16x3,
                    "amx-bf16x6" => amx::Split::Bf16x6,
                    _ => AMX_SPLIT,
                };
                amx::available()
                    .map(|()| Kernel::Amx(split))
                    .map_err(|why| format!("MESHFLOW_DYNAMICS_KERNEL={name}, but {why}"))
            }
            "avx512" => Err("MESHFLOW_DYNAMICS_KERNEL=avx512, but this CPU lacks AVX-512F/FMA".into()),
            "avx2" => Err("MESHFLOW_DYNAMICS_KERNEL=avx2, but this CPU lacks AVX2/FMA".into()),
            #[cfg(not(target_arch = "x86_64"))]
            "amx" | "amx-bf16x3" | "amx-bf16x6" => Err(format!("MESHFLOW_DYNAMICS_KERNEL={name}, but AMX exists on x86_64 only")),
            other => Err(format!(
                "MESHFLOW_DYNAMICS_KERNEL={other:?} is not one of amx, amx-bf16x3, amx-bf16x6, avx512, avx2, portable"
            )),
        }
    }

    /// AMX (bf16x6) where the CPU has it and the OS grants its tile state, else the f32
    /// AVX-512 kernel, else the AVX2 + FMA kernel, else the portable path.
    fn default_for_cpu() -> Kernel {
        #[cfg(target_arch = "x86_64")]
        if amx::available().is_ok() {
            return Kernel::Amx(AMX_SPLIT);
        }
        #[cfg(target_arch = "x86_64")]
        if Kernel::avx512_available() {
            return Kernel::Avx512;
        }
        #[cfg(target_arch = "x86_64")]
        if avx2::available() {
            return Kernel::Avx2;
        }
        Kernel::Portable
    }

    #[cfg(target_arch = "x86_64")]
    fn avx512_available() -> bool {
        std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("fma")
    }
}

/// `h = ReLU(l1(x)) ⊙ s` for the block's rows.
#[inline(always)]
fn first_layer(net: &FusedDynamics, state: &[f32], h: &mut [f32]) {
    let hp = net.padded;
    let [c0, c1, c2] = &net.l1_cols;
    for (x, row) in state.chunks_exact(3).zip(h.chunks_exact_mut(hp)) {
        let (x0, x1, x2) = (x[0], x[1], x[2]);
        let weights = c0.iter().zip(c1).zip(c2).zip(&net.l1_b).zip(&net.shape_scale);
        for (h, ((((&w0, &w1), &w2), &b), &s)) in row.iter_mut().zip(weights) {
            *h = (x0 * w0 + x1 * w1 + x2 * w2 + b).max(0.0) * s;
        }
    }
}

/// `v = tanh(l4(h))` for the block's rows.
#[inline(always)]
fn last_layer(net: &FusedDynamics, h: &[f32], out: &mut [f32]) {
    const LANES: usize = 16;
    let hp = net.padded;
    for (row, v) in h.chunks_exact(hp).zip(out.chunks_exact_mut(3)) {
        for ((vc, weights), &bias) in v.iter_mut().zip(&net.l4_rows).zip(&net.l4_b) {
            // Independent lanes so the compiler can vectorise without reassociating.
            let mut acc = [0.0f32; LANES];
            for (hc, wc) in row.chunks_exact(LANES).zip(weights.chunks_exact(LANES)) {
                for ((a, &x), &w) in acc.iter_mut().zip(hc).zip(wc) {
                    *a += x * w;
                }
            }
            *vc = (acc.iter().sum::<f32>() + bias).tanh();
        }
    }
}

fn portable_residual(input: &[f32], output: &mut [f32], rows: usize, hp: usize, hidden: usize, layer: &ResidualLinear) {
    // SAFETY: input/output are rows×hp row-major, packed is hidden×hp row-major.
    unsafe {
        gemm::gemm(
            rows,
            hp,
            hidden,
            output.as_mut_ptr(),
            1,
            hp as isize,
            false,
            input.as_ptr(),
            1,
            hp as isize,
            layer.packed.as_ptr(),
            1,
            hp as isize,
            0.0f32,
            1.0f32,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
    for (out_row, in_row) in output.chunks_exact_mut(hp).zip(input.chunks_exact(hp)) {
        for ((o, &i), &b) in out_row.iter_mut().zip(in_row).zip(&layer.bias) {
            *o = (*o + b).max(0.0) + i;
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512;

/// The shared first layer compiled with AVX2 and FMA enabled.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn avx2_first_layer(net: &FusedDynamics, state: &[f32], h: &mut [f32]) {
    first_layer(net, state, h)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn avx2_last_layer(net: &FusedDynamics, h: &[f32], out: &mut [f32]) {
    last_layer(net, h, out)
}

/// `output = ReLU(input · Wᵀ + b) + input` over `rows` rows of width `hp` on the AVX2 kernel,
/// the epilogue applied to the accumulators.
///
/// # Safety
/// AVX2 and FMA must be available; `input`, `output` hold `rows × hp`, `layer.packed` the
/// AVX2 panels of a `hidden`-long k.
#[cfg(target_arch = "x86_64")]
unsafe fn avx2_residual(input: &[f32], output: &mut [f32], rows: usize, hp: usize, hidden: usize, layer: &ResidualLinear) {
    assert!(input.len() >= rows * hp && output.len() >= rows * hp && layer.packed.len() >= hidden * hp);
    let lhs = avx2::Lhs { ptr: input.as_ptr(), row_stride: hp, k_stride: 1 };
    let epilogue = avx2::Residual {
        bias: layer.bias.as_ptr(),
        input: input.as_ptr(),
        out: output.as_mut_ptr(),
        keep: std::ptr::null_mut(),
        ld: hp,
    };
    avx2::gemm(rows, hp, hidden, lhs, avx2::Rhs::packed(layer.packed.as_ptr(), hidden), &epilogue);
}

/// Lets workers write disjoint row ranges of the output.
struct SharedOut(*mut f32);
unsafe impl Sync for SharedOut {}
unsafe impl Send for SharedOut {}

impl SharedOut {
    // A method (not a field access) so closures capture the whole Sync wrapper.
    fn ptr(&self) -> *mut f32 {
        self.0
    }
}

impl VectorField for FusedDynamics {
    fn dim(&self) -> usize {
        self.n_points * 3
    }

    fn eval(&mut self, state: &[f32], out: &mut [f32]) {
        assert!(
            state.len() == self.dim() && out.len() == self.dim(),
            "FusedDynamics::eval: state/out lengths {}/{} != {}",
            state.len(),
            out.len(),
            self.dim()
        );
        let blocks = self.block_starts.len() - 1;
        let next_block = AtomicUsize::new(0);
        let shared_out = SharedOut(out.as_mut_ptr());
        let mut workers = std::mem::take(&mut self.workers);
        let this = &*self;
        workers.par_iter_mut().for_each(|scratch| loop {
            let b = next_block.fetch_add(1, Ordering::Relaxed);
            if b >= blocks {
                break;
            }
            let row0 = this.block_starts[b];
            let rows = this.block_starts[b + 1] - row0;
            if rows == 0 {
                continue;
            }
            // SAFETY: each block index is claimed once, so the row ranges are disjoint.
            let out_block = unsafe { std::slice::from_raw_parts_mut(shared_out.ptr().add(row0 * 3), rows * 3) };
            this.block(scratch, &state[row0 * 3..(row0 + rows) * 3], out_block);
        });
        self.workers = workers;
    }
}

/// The official per-point formulation in f64 (cond applied to every point): the yardstick for
/// the kernels' precision in tests and in `examples/bench_dynamics.rs --check`.
pub fn reference_eval(w: &OdeFuncWeights, z: &[f32], state: &[f32]) -> Vec<f32> {
    let h = w.hidden;
    let lin = |wt: &[f32], b: &[f32], x: &[f64], n_out: usize| -> Vec<f64> {
        (0..n_out)
            .map(|j| b[j] as f64 + x.iter().enumerate().map(|(i, &xi)| wt[j * x.len() + i] as f64 * xi).sum::<f64>())
            .collect()
    };
    let zf: Vec<f64> = z.iter().map(|&v| v as f64).collect();
    let mut out = Vec::with_capacity(state.len());
    for x in state.chunks_exact(3) {
        let x: Vec<f64> = x.iter().map(|&v| v as f64).collect();
        let p = lin(&w.l1_w, &w.l1_b, &x, h);
        let s = lin(&w.cond_w, &w.cond_b, &zf, h);
        let mut hv: Vec<f64> = p.iter().zip(&s).map(|(a, b)| a.max(0.0) * b.tanh()).collect();
        for (lw, lb) in [(&w.l2_w, &w.l2_b), (&w.l3_w, &w.l3_b)] {
            let y = lin(lw, lb, &hv, h);
            hv = y.iter().zip(&hv).map(|(a, b)| a.max(0.0) + b).collect();
        }
        out.extend(lin(&w.l4_w, &w.l4_b, &hv, 3).iter().map(|v| v.tanh() as f32));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bound on the AMX bf16x3 kernel's max abs error against the f64 reference (bf16x6 is
    /// held to the f32 kernels' 2e-5).
    #[cfg(target_arch = "x86_64")]
    const AMX_BF16X3_MAX_ERROR: f32 = 2e-4;

    fn points(n: usize, seed: u64) -> Vec<f32> {
        let mut rng = SplitMix64::new(seed);
        (0..n * 3).map(|_| (rng.next_f64() * 2.0 - 1.0) as f32).collect()
    }

    /// Max abs error of `kernel` against the f64 reference, after two evaluations.
    fn max_error(hidden: usize, latent: usize, n: usize, kernel: Kernel) -> f32 {
        let w = OdeFuncWeights::random(hidden, latent, 7);
        let z: Vec<f32> = points(latent, 3).into_iter().take(latent).collect();
        let x = points(n, 11);
        let mut f = FusedDynamics::with_kernel(&w, &z, n, kernel).unwrap();
        let mut out = vec![f32::NAN; n * 3];
        f.eval(&x, &mut out);
        // Evaluate twice: reused buffers must not leak state between evaluations.
        f.eval(&x, &mut out);
        let reference = reference_eval(&w, &z, &x);
        out.iter().zip(&reference).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max)
    }

    fn check(hidden: usize, latent: usize, n: usize, kernel: Kernel) {
        let max_err = max_error(hidden, latent, n, kernel);
        assert!(max_err < 2e-5, "hidden {hidden} n {n} {kernel:?}: max error {max_err}");
    }

    #[test]
    fn fused_matches_reference_portable() {
        for (h, n) in [(32, 1), (40, 37), (64, 250), (512, 120)] {
            check(h, 16, n, Kernel::Portable);
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn fused_matches_reference_avx512() {
        if !Kernel::avx512_available() {
            eprintln!("no AVX-512 on this CPU; skipping");
            return;
        }
        for (h, n) in [(32, 1), (40, 37), (64, 250), (512, 120), (96, 113)] {
            check(h, 16, n, Kernel::Avx512);
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn fused_matches_reference_avx2() {
        if !avx2::available() {
            eprintln!("no AVX2/FMA on this CPU; skipping");
            return;
        }
        // Partial tiles and blocks, padded widths, several blocks, paper size.
        for (h, n) in [(32, 1), (40, 37), (64, 250), (512, 120), (96, 113), (512, 300)] {
            check(h, 16, n, Kernel::Avx2);
        }
    }

    /// The AVX2 kernel against the portable path on the same weights and points.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx2_matches_portable() {
        if !avx2::available() {
            return;
        }
        for (h, n) in [(40, 37), (128, 642), (512, 250)] {
            let w = OdeFuncWeights::random(h, 16, 9);
            let z = points(16, 4)[..16].to_vec();
            let x = points(n, 12);
            let run = |kernel| {
                let mut f = FusedDynamics::with_kernel(&w, &z, n, kernel).unwrap();
                let mut out = vec![f32::NAN; n * 3];
                f.eval(&x, &mut out);
                out
            };
            let (fast, portable) = (run(Kernel::Avx2), run(Kernel::Portable));
            let max = fast.iter().zip(&portable).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            assert!(max < 2e-6, "hidden {h} n {n}: max |avx2 - portable| {max}");
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn fused_matches_reference_amx() {
        if let Err(why) = amx::available() {
            eprintln!("skipping the AMX kernel test: {why}");
            return;
        }
        // Partial row pairs and tiles, padded hidden widths, several blocks, paper size.
        for (split, bound) in [(amx::Split::Bf16x3, AMX_BF16X3_MAX_ERROR), (amx::Split::Bf16x6, 2e-5)] {
            for (h, n) in [(32, 1), (40, 37), (64, 250), (96, 113), (512, 120), (512, 300)] {
                let max_err = max_error(h, 16, n, Kernel::Amx(split));
                eprintln!("{split:?} hidden {h} n {n}: max abs error {max_err:.2e}");
                assert!(max_err < bound, "{split:?} hidden {h} n {n}: max error {max_err}");
            }
        }
    }

    /// What runs on aarch64: the portable kernel, whose residual layers are the `gemm`
    /// crate's NEON micro-kernels (gemm takes them when it detects `neon` at run time, which
    /// every aarch64 Linux and macOS CPU has; without it gemm would fall back to scalar code).
    #[cfg(target_arch = "aarch64")]
    #[test]
    fn aarch64_runs_the_portable_kernel_on_neon() {
        assert_eq!(Kernel::default_for_cpu(), Kernel::Portable);
        assert!(std::arch::is_aarch64_feature_detected!("neon"), "no NEON: gemm runs its scalar kernels");
        let w = OdeFuncWeights::random(64, 8, 5);
        let f = FusedDynamics::try_new(&w, &[0.25; 8], 10).unwrap();
        assert_eq!(f.kernel_name(), "portable");
        eprintln!("aarch64: dynamics kernel `portable`, residual layers on gemm's NEON micro-kernels");
    }

    #[test]
    fn kernel_names_are_checked() {
        assert_eq!(Kernel::named("portable"), Ok(Kernel::Portable));
        let err = Kernel::named("fast").unwrap_err();
        assert!(err.contains("\"fast\"") && err.contains("amx-bf16x6, avx512, avx2, portable"), "{err}");
        #[cfg(target_arch = "x86_64")]
        match amx::available() {
            Ok(()) => {
                assert_eq!(Kernel::named("amx"), Ok(Kernel::Amx(AMX_SPLIT)));
                assert_eq!(Kernel::named("amx-bf16x3"), Ok(Kernel::Amx(amx::Split::Bf16x3)));
            }
            Err(why) => assert!(Kernel::named("amx").unwrap_err().contains(&why)),
        }
    }

    #[test]
    fn repeated_evaluations_are_identical() {
        // A partial last tile (15 rows) evaluated many times: nothing carries over.
        let w = OdeFuncWeights::random(64, 8, 5);
        let x = points(15, 2);
        // Only x86_64 has kernels to add to the list.
        #[cfg_attr(not(target_arch = "x86_64"), allow(unused_mut))]
        let mut kernels = vec![Kernel::default_for_cpu(), Kernel::Portable];
        #[cfg(target_arch = "x86_64")]
        if avx2::available() {
            kernels.push(Kernel::Avx2);
        }
        #[cfg(target_arch = "x86_64")]
        if amx::available().is_ok() {
            kernels.extend([Kernel::Amx(amx::Split::Bf16x3), Kernel::Amx(amx::Split::Bf16x6)]);
        }
        for kernel in kernels {
            let mut f = FusedDynamics::with_kernel(&w, &[0.5; 8], 15, kernel).unwrap();
            let mut first = vec![0.0; 45];
            f.eval(&x, &mut first);
            let mut again = vec![0.0; 45];
            for _ in 0..300 {
                f.eval(&x, &mut again);
            }
            assert_eq!(first, again, "{kernel:?}");
            // The spare rows of the partial tile are restarted every evaluation, not iterated.
            for worker in &f.workers {
                assert!(worker.ping.iter().chain(&worker.pong).all(|v| v.is_finite() && v.abs() < 1e6));
            }
        }
    }

    #[test]
    fn blocks_cover_the_rows_in_whole_tiles() {
        for (tile_rows, block_rows) in [(TILE_ROWS, BLOCK_ROWS), (32, 128), (6, 48)] {
            for n in [0, 1, 13, 14, 15, 31, 32, 33, 111, 112, 113, 2520, 2562, 10_000] {
                for workers in [1, 2, 3, 16] {
                    let s = block_starts(n, workers, tile_rows, block_rows);
                    assert_eq!((s[0], *s.last().unwrap()), (0, n));
                    for w in s.windows(2) {
                        assert!(w[0] <= w[1] && w[1] - w[0] <= block_rows, "{n} {workers}: {s:?}");
                        assert!(w[0] % tile_rows == 0, "{n} {workers}: {s:?}");
                    }
                }
            }
        }
        assert_eq!(block_starts(2520, 2, TILE_ROWS, BLOCK_ROWS).len() - 1, 24);
    }

    #[test]
    fn bad_weights_are_named() {
        let mut w = OdeFuncWeights::random(8, 4, 1);
        w.l3_w.pop();
        let err = FusedDynamics::try_new(&w, &[0.0; 4], 10).err().unwrap();
        assert!(err.contains("l3.weight"), "{err}");
        let w = OdeFuncWeights::random(8, 4, 1);
        let err = FusedDynamics::try_new(&w, &[0.0; 3], 10).err().unwrap();
        assert!(err.contains("shape code"), "{err}");
        let mut w = OdeFuncWeights::random(8, 4, 1);
        w.cond_b[2] = f32::NAN;
        assert!(w.validate().unwrap_err().contains("cond.bias"));
    }
}
