//! Solver tests on ODEs with closed-form solutions.

use super::*;

/// `dy/dt = rate · y` elementwise.
struct Linear {
    dim: usize,
    rate: f32,
}

impl VectorField for Linear {
    fn dim(&self) -> usize {
        self.dim
    }
    fn eval(&mut self, state: &[f32], out: &mut [f32]) {
        for (o, &y) in out.iter_mut().zip(state) {
            *o = self.rate * y;
        }
    }
}

/// Pairs `(x, v)` with `x' = v, v' = −ω² x`; records the buffers it is handed.
struct Oscillator {
    pairs: usize,
    omega: f32,
    state_ptrs: std::collections::HashSet<usize>,
    out_ptrs: std::collections::HashSet<usize>,
    calls: usize,
}

impl Oscillator {
    fn new(pairs: usize, omega: f32) -> Self {
        Oscillator { pairs, omega, state_ptrs: Default::default(), out_ptrs: Default::default(), calls: 0 }
    }
}

impl VectorField for Oscillator {
    fn dim(&self) -> usize {
        self.pairs * 2
    }
    fn eval(&mut self, state: &[f32], out: &mut [f32]) {
        self.calls += 1;
        self.state_ptrs.insert(state.as_ptr() as usize);
        self.out_ptrs.insert(out.as_ptr() as usize);
        for (o, s) in out.chunks_exact_mut(2).zip(state.chunks_exact(2)) {
            o[0] = s[1];
            o[1] = -self.omega * self.omega * s[0];
        }
    }
}

fn max_abs_diff(a: &[f32], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(&x, &y)| (x as f64 - y).abs()).fold(0.0, f64::max)
}

#[test]
fn dopri5_exponential_decay() {
    let y0 = [1.0f32, -0.5, 2.0, 0.25];
    let mut y = y0;
    let mut f = Linear { dim: 4, rate: -1.0 };
    let stats = solve(&mut f, &mut y, 0.0, 1.0, &Method::dopri5(1e-6, 1e-6)).unwrap();
    let exact: Vec<f64> = y0.iter().map(|&v| v as f64 * (-1.0f64).exp()).collect();
    assert!(max_abs_diff(&y, &exact) < 5e-6, "{y:?} vs {exact:?}");
    assert_eq!(stats.nfe, 2 + 6 * (stats.accepted + stats.rejected));
    assert!(stats.accepted >= 3);
}

#[test]
fn dopri5_harmonic_oscillator_closed_form() {
    let omega = 2.0f32;
    let mut f = Oscillator::new(3, omega);
    let y0 = [1.0f32, 0.0, 0.0, 1.0, 0.5, -0.3];
    let mut y = y0;
    let t = 3.0f64;
    let stats = solve(&mut f, &mut y, 0.0, t, &Method::dopri5(1e-6, 1e-6)).unwrap();
    let w = omega as f64;
    let exact: Vec<f64> = y0
        .chunks_exact(2)
        .flat_map(|p| {
            let (x0, v0) = (p[0] as f64, p[1] as f64);
            [x0 * (w * t).cos() + v0 / w * (w * t).sin(), -x0 * w * (w * t).sin() + v0 * (w * t).cos()]
        })
        .collect();
    assert!(max_abs_diff(&y, &exact) < 2e-5, "{y:?} vs {exact:?}");
    assert_eq!(stats.nfe, f.calls);
}

#[test]
fn dopri5_rejects_when_the_first_step_is_too_large_and_still_converges() {
    // A fast decay with a loose tolerance provokes rejected steps.
    let mut f = Linear { dim: 2, rate: -40.0 };
    let mut y = [1.0f32, 2.0];
    let stats = solve(&mut f, &mut y, 0.0, 0.5, &Method::dopri5(1e-3, 1e-3)).unwrap();
    let exact = [(-20.0f64).exp(), 2.0 * (-20.0f64).exp()];
    assert!(max_abs_diff(&y, &exact) < 2e-3, "{y:?}");
    assert_eq!(stats.nfe, 2 + 6 * (stats.accepted + stats.rejected));
}

#[test]
fn memory_is_bounded_by_a_fixed_set_of_buffers() {
    // Hundreds of steps, yet the field only ever sees the same few buffers.
    let mut f = Oscillator::new(4, 1.0);
    let mut y = [1.0f32, 0.0, 0.0, 1.0, 1.0, 1.0, -1.0, 0.5];
    let stats = solve(&mut f, &mut y, 0.0, 200.0, &Method::dopri5(1e-6, 1e-6)).unwrap();
    assert!(stats.accepted > 300, "{stats:?}");
    assert!(f.state_ptrs.len() <= 3, "state buffers: {}", f.state_ptrs.len());
    assert!(f.out_ptrs.len() <= 7, "stage buffers: {}", f.out_ptrs.len());
}

#[test]
fn backward_solve_returns_to_the_start() {
    let mut f = Oscillator::new(2, 1.5);
    let y0 = [0.3f32, -0.2, 1.0, 0.0];
    let mut y = y0;
    let m = Method::dopri5(1e-7, 1e-7);
    solve(&mut f, &mut y, 0.0, 0.7, &m).unwrap();
    solve(&mut f, &mut y, 0.7, 0.0, &m).unwrap();
    let back: Vec<f64> = y0.iter().map(|&v| v as f64).collect();
    assert!(max_abs_diff(&y, &back) < 1e-5, "{y:?}");
}

#[test]
fn rk4_is_fourth_order_and_counts_evaluations() {
    let err = |steps: usize| {
        let mut f = Linear { dim: 1, rate: -3.0 };
        let mut y = [1.0f32];
        let stats = solve(&mut f, &mut y, 0.0, 1.0, &Method::Rk4 { steps }).unwrap();
        assert_eq!(stats, SolveStats { nfe: 4 * steps, accepted: steps, rejected: 0 });
        (y[0] as f64 - (-3.0f64).exp()).abs()
    };
    let (coarse, fine) = (err(4), err(8));
    let ratio = coarse / fine;
    assert!((12.0..26.0).contains(&ratio), "error ratio {ratio} ({coarse} / {fine})");
}

#[test]
fn diluted_norm_equals_the_augmented_official_state() {
    // Integrate [x | z] per point with dz/dt = 0 and the plain norm, and x alone with the
    // diluted norm: same steps, same result.
    struct Augmented {
        points: usize,
        latent: usize,
    }
    fn velocity(x: &[f32], z: &[f32]) -> [f32; 3] {
        let s: f32 = z.iter().sum();
        [(x[1] + s).sin(), (x[2] * 2.0).cos() * 0.5, (x[0] - x[1]).tanh()]
    }
    impl VectorField for Augmented {
        fn dim(&self) -> usize {
            self.points * (3 + self.latent)
        }
        fn eval(&mut self, state: &[f32], out: &mut [f32]) {
            for (o, s) in out.chunks_exact_mut(3 + self.latent).zip(state.chunks_exact(3 + self.latent)) {
                let v = velocity(&s[..3], &s[3..]);
                o[..3].copy_from_slice(&v);
                o[3..].iter_mut().for_each(|v| *v = 0.0);
            }
        }
    }
    struct Plain {
        points: usize,
        z: Vec<f32>,
    }
    impl VectorField for Plain {
        fn dim(&self) -> usize {
            self.points * 3
        }
        fn eval(&mut self, state: &[f32], out: &mut [f32]) {
            for (o, s) in out.chunks_exact_mut(3).zip(state.chunks_exact(3)) {
                o.copy_from_slice(&velocity(s, &self.z));
            }
        }
    }
    let z = vec![0.3f32, -1.2, 0.05, 2.0, -0.7];
    let points = 17;
    let x: Vec<f32> = (0..points * 3).map(|i| ((i * 37 % 11) as f32 - 5.0) / 5.0).collect();
    let mut augmented: Vec<f32> = x.chunks_exact(3).flat_map(|p| p.iter().chain(&z).copied().collect::<Vec<_>>()).collect();
    let mut plain = x.clone();
    let tol = 1e-5;
    let a = solve(&mut Augmented { points, latent: z.len() }, &mut augmented, 0.0, 0.2f32 as f64, &Method::dopri5(tol, tol)).unwrap();
    let diluted = Method::Dopri5 { rtol: tol, atol: tol, norm: ErrorNorm::official_diluted(&z) };
    let p = solve(&mut Plain { points, z: z.clone() }, &mut plain, 0.0, 0.2f32 as f64, &diluted).unwrap();
    assert_eq!(a, p);
    for (pa, pp) in augmented.chunks_exact(3 + z.len()).zip(plain.chunks_exact(3)) {
        for c in 0..3 {
            assert!((pa[c] - pp[c]).abs() <= 1e-6, "{pa:?} vs {pp:?}");
        }
        assert_eq!(&pa[3..], &z[..]);
    }
    // And the dilution really loosens the tolerance: the plain 3-D norm needs more work.
    let mut again = x.clone();
    let strict = solve(&mut Plain { points, z: z.clone() }, &mut again, 0.0, 0.2f32 as f64, &Method::dopri5(tol, tol)).unwrap();
    assert!(strict.nfe >= p.nfe, "{strict:?} vs {p:?}");
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let mut f = Linear { dim: 3, rate: 1.0 };
    let mut y = [1.0f32; 2];
    assert!(matches!(
        solve(&mut f, &mut y, 0.0, 1.0, &Method::dopri5(1e-5, 1e-5)),
        Err(OdeError::DimensionMismatch { expected: 3, actual: 2 })
    ));
    let mut y = [1.0f32, f32::NAN, 0.0];
    assert!(matches!(solve(&mut f, &mut y, 0.0, 1.0, &Method::Rk4 { steps: 2 }), Err(OdeError::InvalidParameter(_))));
    let mut y = [1.0f32; 3];
    assert!(matches!(solve(&mut f, &mut y, 0.0, 1.0, &Method::Rk4 { steps: 0 }), Err(OdeError::InvalidParameter(_))));
    assert!(matches!(solve(&mut f, &mut y, 0.0, 1.0, &Method::dopri5(1e-5, 0.0)), Err(OdeError::InvalidParameter(_))));
    let diluted = Method::Dopri5 { rtol: 1e-5, atol: 1e-5, norm: ErrorNorm::official_diluted(&[1.0]) };
    let mut f4 = Linear { dim: 4, rate: 1.0 };
    let mut y4 = [1.0f32; 4];
    assert!(matches!(solve(&mut f4, &mut y4, 0.0, 1.0, &diluted), Err(OdeError::InvalidParameter(_))));

    // y' = y² blows up at t = 1: the solver must stop with an error, not loop or panic.
    struct Blowup;
    impl VectorField for Blowup {
        fn dim(&self) -> usize {
            1
        }
        fn eval(&mut self, s: &[f32], o: &mut [f32]) {
            o[0] = s[0] * s[0];
        }
    }
    let mut y = [1.0f32];
    let r = solve(&mut Blowup, &mut y, 0.0, 2.0, &Method::dopri5(1e-6, 1e-6));
    assert!(r.is_err(), "{r:?} {y:?}");

    // A field producing NaN.
    struct Nan;
    impl VectorField for Nan {
        fn dim(&self) -> usize {
            2
        }
        fn eval(&mut self, _: &[f32], o: &mut [f32]) {
            o.iter_mut().for_each(|v| *v = f32::NAN);
        }
    }
    let mut y = [1.0f32, 2.0];
    assert!(matches!(solve(&mut Nan, &mut y, 0.0, 1.0, &Method::dopri5(1e-5, 1e-5)), Err(OdeError::NonFiniteState { .. })));
    let mut y = [1.0f32, 2.0];
    assert!(matches!(solve(&mut Nan, &mut y, 0.0, 1.0, &Method::Rk4 { steps: 3 }), Err(OdeError::NonFiniteState { .. })));
}

#[test]
fn zero_length_interval_is_a_no_op() {
    let mut f = Linear { dim: 2, rate: 1.0 };
    let mut y = [1.0f32, 2.0];
    let stats = solve(&mut f, &mut y, 0.5, 0.5, &Method::dopri5(1e-5, 1e-5)).unwrap();
    assert_eq!(stats.nfe, 0);
    assert_eq!(y, [1.0, 2.0]);
}

/// A cancel set during a solve stops it at the next step, for both solvers, instead of
/// after the remaining steps: the field sets the flag at its 20th evaluation.
#[test]
fn solve_until_stops_at_the_next_step() {
    struct Cancelling<'a> {
        evals: usize,
        flag: &'a AtomicBool,
    }
    impl VectorField for Cancelling<'_> {
        fn dim(&self) -> usize {
            2
        }
        fn eval(&mut self, s: &[f32], o: &mut [f32]) {
            self.evals += 1;
            if self.evals == 20 {
                self.flag.store(true, Ordering::Relaxed);
            }
            o[0] = s[1];
            o[1] = -s[0];
        }
    }
    // A tight tolerance over many periods: thousands of steps if it ran to the end.
    for method in [Method::dopri5(1e-9, 1e-9), Method::Rk4 { steps: 10_000 }] {
        let flag = AtomicBool::new(false);
        let mut field = Cancelling { evals: 0, flag: &flag };
        let mut y = [1.0f32, 0.0];
        let r = solve_until(&mut field, &mut y, 0.0, 100.0, &method, &flag);
        assert!(matches!(r, Err(OdeError::Cancelled { .. })), "{method:?}: {r:?}");
        assert!(field.evals < 30, "{method:?}: {} evaluations after the cancel", field.evals - 20);
    }
}
