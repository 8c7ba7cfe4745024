//! This CPU's single-thread FMA throughput, for the roofline of the fit step
//! (bench/fit/roofline.py, bench/fit/RESULTS.md "Roofline").
//!
//! Two numbers per run, each the median of `REPEATS` timings of on-CPU time (so a loaded
//! machine's other jobs do not lower them):
//! - **peak**: a loop of independent 256-bit FMAs (AVX2 + FMA, 12 accumulators so that two
//!   FMA pipes with a 4–5 cycle latency never wait), i.e. the most f32 FLOPs a core can do;
//! - **gemm**: the `gemm` crate (what the engine's portable path calls, and as fast as the
//!   engine's AVX2 tile at hidden 128, bench/fit/RESULTS.md) on the step's dominant shape,
//!   a 642 × 128 by 128 × 128 product, i.e. what a matrix product of the fit's size reaches.
//!
//! Prints one JSON line. Usage: fma_peak [HIDDEN] [ROWS]
use std::time::Instant;

const REPEATS: usize = 9;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

/// Seconds this thread has run on a CPU (Linux `/proc/thread-self/schedstat`, in ns), so
/// that other jobs on a shared machine do not count; wall time where it cannot be read.
struct OnCpu {
    wall: Instant,
    cpu_ns: Option<u64>,
}

impl OnCpu {
    fn read() -> Option<u64> {
        std::fs::read_to_string("/proc/thread-self/schedstat").ok()?.split_whitespace().next()?.parse().ok()
    }

    fn now() -> Self {
        OnCpu { wall: Instant::now(), cpu_ns: Self::read() }
    }

    fn elapsed(&self) -> f64 {
        match (self.cpu_ns, Self::read()) {
            (Some(a), Some(b)) if b > a => (b - a) as f64 * 1e-9,
            _ => self.wall.elapsed().as_secs_f64(),
        }
    }
}

/// FLOPs per second (of time on the CPU) of `iterations` rounds of 12 independent 8-wide FMAs.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn fma_loop(iterations: u64) -> (f64, f32) {
    use std::arch::x86_64::*;
    let a = _mm256_set1_ps(0.999_999);
    let b = _mm256_set1_ps(1e-7);
    let one = _mm256_set1_ps(1.0);
    let (mut r0, mut r1, mut r2, mut r3, mut r4, mut r5) = (one, one, one, one, one, one);
    let (mut r6, mut r7, mut r8, mut r9, mut r10, mut r11) = (one, one, one, one, one, one);
    let start = OnCpu::now();
    for _ in 0..iterations {
        // Twelve chains in registers, each one FMA deep per round: throughput-bound, not
        // latency-bound.
        r0 = _mm256_fmadd_ps(r0, a, b);
        r1 = _mm256_fmadd_ps(r1, a, b);
        r2 = _mm256_fmadd_ps(r2, a, b);
        r3 = _mm256_fmadd_ps(r3, a, b);
        r4 = _mm256_fmadd_ps(r4, a, b);
        r5 = _mm256_fmadd_ps(r5, a, b);
        r6 = _mm256_fmadd_ps(r6, a, b);
        r7 = _mm256_fmadd_ps(r7, a, b);
        r8 = _mm256_fmadd_ps(r8, a, b);
        r9 = _mm256_fmadd_ps(r9, a, b);
        r10 = _mm256_fmadd_ps(r10, a, b);
        r11 = _mm256_fmadd_ps(r11, a, b);
    }
    let seconds = start.elapsed();
    let acc = [r0, r1, r2, r3, r4, r5, r6, r7, r8, r9, r10, r11];
    // Keep the result alive so the loop is not removed.
    let mut sum = 0.0f32;
    for r in acc {
        let mut lanes = [0.0f32; 8];
        _mm256_storeu_ps(lanes.as_mut_ptr(), r);
        sum += lanes.iter().sum::<f32>();
    }
    (iterations as f64 * 12.0 * 8.0 * 2.0 / seconds, sum)
}

fn gemm_rate(m: usize, n: usize, k: usize) -> f64 {
    let a: Vec<f32> = (0..m * k).map(|i| ((i % 17) as f32 - 8.0) * 0.01).collect();
    let b: Vec<f32> = (0..k * n).map(|i| ((i % 13) as f32 - 6.0) * 0.01).collect();
    let mut c = vec![0.0f32; m * n];
    let reps = 200;
    let start = OnCpu::now();
    for _ in 0..reps {
        // SAFETY: row-major m×k, k×n and m×n buffers of exactly those sizes.
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                c.as_mut_ptr(),
                1,
                n as isize,
                false,
                a.as_ptr(),
                1,
                k as isize,
                b.as_ptr(),
                1,
                n as isize,
                0.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
        }
    }
    let seconds = start.elapsed();
    std::hint::black_box(&c);
    (reps * 2 * m * n * k) as f64 / seconds
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let hidden: usize = args.get(1).map_or(128, |s| s.parse().expect("hidden"));
    let rows: usize = args.get(2).map_or(642, |s| s.parse().expect("rows"));
    #[cfg(target_arch = "x86_64")]
    let peak = if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has AVX2 and FMA (checked just above).
        let runs: Vec<f64> = (0..REPEATS).map(|_| unsafe { fma_loop(20_000_000) }.0).collect();
        Some(median(runs))
    } else {
        None
    };
    #[cfg(not(target_arch = "x86_64"))]
    let peak: Option<f64> = None;
    let gemm = median((0..REPEATS).map(|_| gemm_rate(rows, hidden, hidden)).collect());
    let mhz = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("cpu MHz")).and_then(|l| l.split(':').nth(1)).map(|v| v.trim().to_string()))
        .unwrap_or_default();
    println!(
        "{{\"fma_peak_gflops\":{},\"gemm_gflops\":{:.2},\"gemm_shape\":[{rows},{hidden},{hidden}],\"cpu_mhz\":\"{mhz}\"}}",
        peak.map_or("null".to_string(), |p| format!("{:.2}", p / 1e9)),
        gemm / 1e9
    );
}
