//! Integration tests of the fixed-point accelerators against independent oracles: known fixed
//! points of linear contractions, a dense GMRES (Walker-Ni equivalence), a dense least-squares
//! Anderson reference, hand-written Aitken / Steffensen / secant iterations and published
//! constants.

// Dense reference code reads best with index loops.
#![allow(clippy::needless_range_loop)]

use faer::prelude::*;
use faer::Mat;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use tomocal::accel::{
    AccelMethod, AccelStep, Anderson, AndersonOptions, CrossedSecant, CrossedSecantOptions,
    FixedPointAccelerator, IronsTuck, IronsTuckOptions, NoAcceleration, Safeguard,
};
use tomocal::{Error, Result};

/// Dottie number, the fixed point of cos (OEIS A003957).
const DOTTIE: f64 = 0.739_085_133_215_160_6;
/// Omega constant W(1), the fixed point of exp(-x) (OEIS A030178).
const OMEGA: f64 = 0.567_143_290_409_783_8;

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|a| a * a).sum::<f64>().sqrt()
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

/// g(x) = M x + c with M = Q diag(λ) Qᵀ (Q random orthogonal) and a known fixed point.
struct Linear {
    m: Mat<f64>,
    c: Vec<f64>,
    xstar: Vec<f64>,
}

impl Linear {
    fn new(eigenvalues: &[f64], seed: u64) -> Self {
        let n = eigenvalues.len();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let a = Mat::<f64>::from_fn(n, n, |_, _| StandardNormal.sample(&mut rng));
        let q = a.qr().compute_thin_Q();
        let m = Mat::<f64>::from_fn(n, n, |i, j| {
            (0..n).map(|k| q[(i, k)] * eigenvalues[k] * q[(j, k)]).sum()
        });
        let xstar: Vec<f64> = (0..n)
            .map(|_| StandardNormal.sample(&mut rng))
            .collect::<Vec<f64>>();
        let mut c = xstar.clone();
        for i in 0..n {
            for j in 0..n {
                c[i] -= m[(i, j)] * xstar[j];
            }
        }
        Self { m, c, xstar }
    }

    fn n(&self) -> usize {
        self.c.len()
    }

    fn apply(&self, x: &[f64], out: &mut [f64]) {
        let n = self.n();
        for i in 0..n {
            let mut s = self.c[i];
            for j in 0..n {
                s += self.m[(i, j)] * x[j];
            }
            out[i] = s;
        }
    }

    fn mat_vec(&self, x: &[f64]) -> Vec<f64> {
        let n = self.n();
        (0..n)
            .map(|i| (0..n).map(|j| self.m[(i, j)] * x[j]).sum())
            .collect()
    }
}

/// Eigenvalues in [-0.3 ρ, ρ], spectral radius ρ.
fn spread(n: usize, rho: f64) -> Vec<f64> {
    (0..n)
        .map(|i| rho * (-0.3 + 1.3 * i as f64 / (n - 1) as f64))
        .collect()
}

fn all_accelerators() -> Vec<Box<dyn FixedPointAccelerator>> {
    vec![
        Box::new(NoAcceleration::new()),
        Box::new(Anderson::default()),
        Box::new(CrossedSecant::default()),
        Box::new(IronsTuck::default()),
    ]
}

/// Runs `acc` from 0 until ‖x - x*‖ <= tol ‖x*‖; returns (steps, g evaluations, final error).
fn run_to(
    acc: &mut dyn FixedPointAccelerator,
    map: &Linear,
    tol: f64,
    max_evals: usize,
) -> (usize, usize, f64) {
    let mut x = vec![0.0; map.n()];
    let mut evals = 0;
    let mut steps = 0;
    let target = tol * norm(&map.xstar);
    let mut g = |x: &[f64], out: &mut [f64]| -> Result<()> {
        map.apply(x, out);
        Ok(())
    };
    while dist(&x, &map.xstar) > target && evals < max_evals {
        let s = acc.step(&mut g, &x).unwrap();
        assert!(s.x.iter().all(|v| v.is_finite()));
        evals += s.g_evals;
        steps += 1;
        x = s.x;
    }
    (steps, evals, dist(&x, &map.xstar) / norm(&map.xstar))
}

#[test]
fn all_four_converge_on_linear_contractions() {
    for (k, &rho) in [0.9, 0.95, 0.99].iter().enumerate() {
        let map = Linear::new(&spread(40, rho), 100 + k as u64);
        for mut acc in all_accelerators() {
            let (_, evals, err) = run_to(acc.as_mut(), &map, 1e-10, 6000);
            assert!(
                err <= 1e-10,
                "{} at rho {rho}: error {err:e} after {evals} evaluations",
                acc.name()
            );
        }
    }
}

#[test]
fn anderson_beats_plain_iteration_by_a_wide_margin() {
    let map = Linear::new(&spread(60, 0.99), 7);
    let (_, plain, err) = run_to(&mut NoAcceleration::new(), &map, 1e-10, 10_000);
    assert!(err <= 1e-10);
    // Plain iteration needs about log(1e-10)/log(0.99) = 2291 evaluations.
    assert!(plain > 2000, "plain iteration took {plain}");
    // Measured on this problem: 479, 229 and 184 evaluations vs 2052 (a uniformly filled spectrum
    // in [-0.3, 0.99] is a hard case; GMRES itself needs about 130 iterations).
    for (depth, factor) in [(3, 4), (5, 8), (10, 10)] {
        let mut aa = Anderson::new(AndersonOptions::default().with_depth(depth)).unwrap();
        let (_, evals, err) = run_to(&mut aa, &map, 1e-10, 10_000);
        assert!(err <= 1e-10, "Anderson({depth}) error {err:e}");
        assert!(
            evals * factor <= plain,
            "Anderson({depth}) took {evals} evaluations vs {plain} plain"
        );
    }
}

/// Dense GMRES for A x = b from x0 (Arnoldi with modified Gram-Schmidt, applied twice; the small
/// least-squares problems solved by faer's QR). Returns x_1, ..., x_k.
fn gmres_iterates(a: &Mat<f64>, b: &[f64], x0: &[f64], k: usize) -> Vec<Vec<f64>> {
    let n = b.len();
    let mut r0 = b.to_vec();
    for i in 0..n {
        for j in 0..n {
            r0[i] -= a[(i, j)] * x0[j];
        }
    }
    let beta = norm(&r0);
    let mut v: Vec<Vec<f64>> = vec![r0.iter().map(|t| t / beta).collect()];
    let mut h = Mat::<f64>::zeros(k + 1, k);
    let mut out = Vec::new();
    for j in 0..k {
        let mut w: Vec<f64> = (0..n)
            .map(|i| (0..n).map(|l| a[(i, l)] * v[j][l]).sum())
            .collect();
        for _pass in 0..2 {
            for (i, vi) in v.iter().enumerate() {
                let s: f64 = vi.iter().zip(&w).map(|(p, q)| p * q).sum();
                h[(i, j)] += s;
                for (wl, vl) in w.iter_mut().zip(vi) {
                    *wl -= s * vl;
                }
            }
        }
        let hn = norm(&w);
        h[(j + 1, j)] = hn;
        v.push(w.iter().map(|t| t / hn).collect());
        // y = argmin ‖β e1 - H_j y‖ with H_j the leading (j+2) x (j+1) block.
        let hj = h.as_ref().submatrix(0, 0, j + 2, j + 1).to_owned();
        let mut rhs = Mat::<f64>::zeros(j + 2, 1);
        rhs[(0, 0)] = beta;
        let y = hj.qr().solve_lstsq(&rhs);
        let mut x = x0.to_vec();
        for l in 0..=j {
            for i in 0..n {
                x[i] += y[(l, 0)] * v[l][i];
            }
        }
        out.push(x);
    }
    out
}

#[test]
fn anderson_with_full_depth_matches_gmres() {
    // Walker and Ni 2011, theorem 2.2: for g(x) = M x + c, Anderson with unlimited memory and no
    // damping, and GMRES on (I - M) x = c from the same x0 (no stagnation), satisfy
    //     x^AA_{k+1} = g(x^GMRES_k),
    // hence f^AA_{k+1} = g(x^AA_{k+1}) - x^AA_{k+1} = M r^GMRES_k with r_k = c - (I - M) x_k.
    let n = 30;
    let steps = 14;
    let map = Linear::new(&spread(n, 0.95), 21);
    let a = Mat::<f64>::from_fn(n, n, |i, j| {
        if i == j {
            1.0 - map.m[(i, j)]
        } else {
            -map.m[(i, j)]
        }
    });
    let x0 = vec![0.0; n];
    let gm = gmres_iterates(&a, &map.c, &x0, steps);
    let mut aa =
        Anderson::new(AndersonOptions::default().with_depth(n).with_drop_tol(1e15)).unwrap();
    let mut g = |x: &[f64], out: &mut [f64]| -> Result<()> {
        map.apply(x, out);
        Ok(())
    };
    let r0 = norm(&map.c);
    let mut x = x0.clone();
    let mut iterates = vec![];
    let mut residuals = vec![];
    for _ in 0..=steps {
        let s = aa.step(&mut g, &x).unwrap();
        assert_eq!(s.columns_dropped, 0);
        residuals.push(s.residual_norm);
        x = s.x;
        iterates.push(x.clone());
    }
    // iterates[k] = x^AA_{k+1}; residuals[k] = ‖f^AA_k‖.
    let mut max_dev: f64 = 0.0;
    for k in 1..=steps {
        let xg = &gm[k - 1];
        let mut gxg = vec![0.0; n];
        map.apply(xg, &mut gxg);
        let dev = dist(&iterates[k], &gxg) / norm(&map.xstar);
        max_dev = max_dev.max(dev);
        assert!(dev <= 1e-12, "step {k}: ‖x^AA - g(x^GMRES)‖ rel {dev:e}");
        // Residual history: ‖f^AA_{k+1}‖ = ‖M r^GMRES_k‖.
        let mut rg = map.c.clone();
        for i in 0..n {
            for j in 0..n {
                rg[i] -= a[(i, j)] * xg[j];
            }
        }
        let expected = norm(&map.mat_vec(&rg));
        if k + 1 >= residuals.len() {
            continue;
        }
        let got = residuals[k + 1];
        assert!(
            (got - expected).abs() <= 1e-12 * r0,
            "step {k}: ‖f^AA‖ {got:e} vs ‖M r^GMRES‖ {expected:e}"
        );
    }
    // The comparison is not vacuous: GMRES made real progress over these steps.
    let last = gm.last().unwrap();
    assert!(dist(last, &map.xstar) < 1e-2 * norm(&map.xstar));
    eprintln!("max deviation from GMRES: {max_dev:e}");
}

/// Dense reference Anderson step: γ = argmin ‖f_k - ΔF γ‖ by faer's QR, then
/// x_{k+1} = x_k + β f_k - (ΔX + β ΔF) γ with ΔX = ΔG - ΔF over the last `m` pairs.
fn reference_anderson(xs: &[Vec<f64>], gs: &[Vec<f64>], m: usize, beta: f64) -> Vec<f64> {
    let k = xs.len() - 1;
    let n = xs[k].len();
    let f = |i: usize| -> Vec<f64> { gs[i].iter().zip(&xs[i]).map(|(g, x)| g - x).collect() };
    let fk = f(k);
    if m == 0 {
        return (0..n).map(|i| xs[k][i] + beta * fk[i]).collect();
    }
    let first = k - m;
    let df = Mat::<f64>::from_fn(n, m, |i, j| f(first + j + 1)[i] - f(first + j)[i]);
    let dg = Mat::<f64>::from_fn(n, m, |i, j| gs[first + j + 1][i] - gs[first + j][i]);
    let rhs = Mat::<f64>::from_fn(n, 1, |i, _| fk[i]);
    let gamma = df.qr().solve_lstsq(&rhs);
    (0..n)
        .map(|i| {
            let mut v = xs[k][i] + beta * fk[i];
            for j in 0..m {
                let dx = dg[(i, j)] - df[(i, j)];
                v -= (dx + beta * df[(i, j)]) * gamma[(j, 0)];
            }
            v
        })
        .collect()
}

fn check_against_reference(map: &Linear, opts: AndersonOptions, steps: usize) -> (usize, f64) {
    let beta = opts.damping;
    let mut aa = Anderson::new(opts).unwrap();
    let mut xs: Vec<Vec<f64>> = vec![];
    let mut gs: Vec<Vec<f64>> = vec![];
    let mut x = vec![0.0; map.n()];
    let mut drops = 0;
    for k in 0..steps {
        let mut g = |x: &[f64], out: &mut [f64]| -> Result<()> {
            map.apply(x, out);
            Ok(())
        };
        let s: AccelStep = aa.step(&mut g, &x).unwrap();
        let mut gx = vec![0.0; map.n()];
        map.apply(&x, &mut gx);
        xs.push(x.clone());
        gs.push(gx);
        drops += s.columns_dropped;
        let reference = reference_anderson(&xs, &gs, s.history_used, beta);
        let scale = norm(&map.xstar);
        let dev = dist(&s.x, &reference) / scale;
        assert!(
            dev <= 1e-9,
            "step {k} (m = {}, dropped {}): deviation {dev:e} from dense reference",
            s.history_used,
            s.columns_dropped
        );
        x = s.x;
    }
    (drops, dist(&x, &map.xstar) / norm(&map.xstar))
}

#[test]
fn anderson_matches_dense_least_squares_reference_with_damping() {
    let map = Linear::new(&spread(25, 0.95), 3);
    for (beta, target) in [(1.0, 1e-3), (0.5, 1e-2)] {
        let opts = AndersonOptions::default().with_depth(4).with_damping(beta);
        let (_, err) = check_against_reference(&map, opts, 25);
        assert!(err < target, "beta {beta}: error {err:e}");
    }
}

#[test]
fn condition_drop_fires_on_collinear_history_and_result_stays_correct() {
    // M ≈ 0.99 I with eigenvalues spread by 1e-6: the residuals f_k = M^k f_0 are nearly
    // parallel, so consecutive columns of ΔF are nearly collinear and cond(R) exceeds drop_tol.
    // Every step is compared with a dense least-squares Anderson step over the same kept pairs,
    // so a ΔG that loses the wrong entries when a column is dropped (the paper's bug B3) fails.
    let n = 20;
    let eig: Vec<f64> = (0..n).map(|i| 0.99 - 1e-6 * i as f64).collect();
    let map = Linear::new(&eig, 17);
    let opts = AndersonOptions::default().with_depth(3);
    let (drops, err) = check_against_reference(&map, opts, 40);
    assert!(drops > 0, "the condition-number drop never fired");
    // And it still converges to the fixed point.
    let mut aa = Anderson::default();
    let (_, _, err2) = run_to(&mut aa, &map, 1e-10, 500);
    assert!(
        err2 <= 1e-10,
        "error {err2:e} (reference run error {err:e})"
    );
}

#[test]
fn anderson_reproduces_plain_steps_on_first_call_and_after_reset() {
    let map = Linear::new(&spread(10, 0.9), 5);
    let mut aa = Anderson::new(AndersonOptions::default().with_damping(0.5)).unwrap();
    let mut g = |x: &[f64], out: &mut [f64]| -> Result<()> {
        map.apply(x, out);
        Ok(())
    };
    let x0 = vec![1.0; 10];
    let mut gx = vec![0.0; 10];
    map.apply(&x0, &mut gx);
    let plain: Vec<f64> = x0.iter().zip(&gx).map(|(x, g)| x + 0.5 * (g - x)).collect();
    let s = aa.step(&mut g, &x0).unwrap();
    assert_eq!(s.history_used, 0);
    assert!(dist(&s.x, &plain) <= 1e-15);
    aa.step(&mut g, &s.x).unwrap();
    assert_eq!(aa.stored(), 1);
    aa.reset();
    assert_eq!(aa.stored(), 0);
    let s = aa.step(&mut g, &x0).unwrap();
    assert_eq!(s.history_used, 0);
    assert!(dist(&s.x, &plain) <= 1e-15);
}

#[test]
fn anderson_residual_growth_safeguard_rejects_and_restarts() {
    // The map changes under the accelerator after a few calls (as a BCD sweep may when the
    // geometry jumps): the residual at the extrapolated iterate explodes, the safeguard rejects it
    // and returns the plain step from the previous iterate, g(x_{k-1}).
    let calls = std::cell::Cell::new(0usize);
    let mut g = |x: &[f64], out: &mut [f64]| -> Result<()> {
        calls.set(calls.get() + 1);
        let shift = if calls.get() >= 4 { 100.0 } else { 0.0 };
        out[0] = 0.5 * x[0] + 0.1 * x[1] + 1.0 + shift;
        out[1] = 0.2 * x[0] + 0.6 * x[1] - 1.0;
        Ok(())
    };
    let plain = |x: &[f64]| [0.5 * x[0] + 0.1 * x[1] + 1.0, 0.2 * x[0] + 0.6 * x[1] - 1.0];
    let mut aa = Anderson::new(AndersonOptions::default().with_safeguard(Some(2.0))).unwrap();
    let mut x = vec![3.0, -2.0];
    let mut prev = x.clone();
    for _ in 0..3 {
        let s = aa.step(&mut g, &x).unwrap();
        assert!(s.safeguard.is_none());
        prev = x;
        x = s.x;
    }
    assert!(aa.stored() > 0);
    let s = aa.step(&mut g, &x).unwrap();
    match s.safeguard {
        Some(Safeguard::ResidualGrowth { previous, current }) => {
            assert!(current > 2.0 * previous)
        }
        other => panic!("expected ResidualGrowth, got {other:?}"),
    }
    let expected = plain(&prev);
    assert!(dist(&s.x, &expected) <= 1e-14, "{:?} vs {expected:?}", s.x);
    assert_eq!(aa.stored(), 0);
    assert_eq!(s.g_evals, 1);
    // The next step starts a new history from the previous iterate's pair.
    let s2 = aa.step(&mut g, &s.x).unwrap();
    assert!(s2.safeguard.is_none());
    assert_eq!(s2.history_used, 1);
    // Without the safeguard the same history is extrapolated as usual.
    calls.set(0);
    let mut plain_aa = Anderson::default();
    let mut y = vec![3.0, -2.0];
    for k in 0..4 {
        let s = plain_aa.step(&mut g, &y).unwrap();
        assert!(s.safeguard.is_none());
        if k == 3 {
            assert!(s.history_used > 0);
        }
        y = s.x;
    }
}

/// Steffensen's method: Aitken's Δ² x - (f(x) - x)² / (f(f(x)) - 2 f(x) + x), restarted.
fn aitken(f: impl Fn(f64) -> f64, x: f64) -> f64 {
    let fx = f(x);
    let ffx = f(fx);
    x - (fx - x) * (fx - x) / (ffx - 2.0 * fx + x)
}

#[test]
fn irons_tuck_is_steffensen_on_scalar_maps_and_converges_quadratically() {
    type Case = (fn(f64) -> f64, f64, f64);
    let maps: [Case; 2] = [(f64::cos, 1.0, DOTTIE), (|x| (-x).exp(), 1.0, OMEGA)];
    for (f, x0, root) in maps {
        let mut it = IronsTuck::default();
        let mut g = |x: &[f64], out: &mut [f64]| -> Result<()> {
            out[0] = f(x[0]);
            Ok(())
        };
        let mut x = x0;
        let mut hand = x0;
        let mut errs = vec![(x0 - root).abs()];
        for _ in 0..5 {
            let s = it.step(&mut g, &[x]).unwrap();
            assert_eq!(s.g_evals, 2);
            hand = aitken(f, hand);
            // Compare while Aitken's denominator is well away from rounding noise.
            if (hand - root).abs() > 1e-12 {
                assert!(
                    (s.x[0] - hand).abs() <= 1e-15 * hand.abs(),
                    "{} vs Aitken {hand}",
                    s.x[0]
                );
            }
            x = s.x[0];
            errs.push((x - root).abs());
        }
        // Quadratic convergence: e_{k+1} <= C e_k^2 with a modest C (about 0.16 for cos, 0.1 for
        // exp(-x)), reaching machine precision in 4 steps from 1.
        for w in errs.windows(2) {
            if w[0] > 1e-7 {
                assert!(w[1] <= 0.5 * w[0] * w[0], "errors {errs:?}");
            }
        }
        assert!(errs[4] <= 2e-16, "errors {errs:?}");
    }
}

#[test]
fn crossed_secant_is_the_secant_method_and_starts_with_aitken() {
    let f = |x: f64| x.cos();
    let mut cs = CrossedSecant::default();
    let mut g = |x: &[f64], out: &mut [f64]| -> Result<()> {
        out[0] = f(x[0]);
        Ok(())
    };
    let x0 = 1.0;
    // Step 1: plain.
    let s1 = cs.step(&mut g, &[x0]).unwrap();
    assert_eq!(s1.history_used, 0);
    assert_eq!(s1.x[0], f(x0));
    // Step 2: Aitken's Δ² of x0.
    let s2 = cs.step(&mut g, &s1.x).unwrap();
    let a = aitken(f, x0);
    assert!((s2.x[0] - a).abs() <= 1e-15, "{} vs Aitken {a}", s2.x[0]);
    // Later steps: the secant method on h(x) = f(x) - x.
    let h = |x: f64| f(x) - x;
    let (mut xm, mut xk) = (s1.x[0], s2.x[0]);
    let mut x = s2.x.clone();
    let mut errs = vec![];
    for _ in 0..4 {
        let s = cs.step(&mut g, &x).unwrap();
        let secant = xk - h(xk) * (xk - xm) / (h(xk) - h(xm));
        if (secant - DOTTIE).abs() > 1e-12 {
            assert!(
                (s.x[0] - secant).abs() <= 1e-15,
                "{} vs secant {secant}",
                s.x[0]
            );
        }
        xm = xk;
        xk = secant;
        x = s.x;
        errs.push((x[0] - DOTTIE).abs());
    }
    // Superlinear (order 1.618): 5e-4, 1e-6, 2e-10, then machine precision.
    assert!(
        errs[1] <= 1e-2 * errs[0] && errs[2] <= 1e-3 * errs[1],
        "errors {errs:?}"
    );
    assert!(errs[3] <= 2e-16, "errors {errs:?}");
}

#[test]
fn crossed_secant_alternated_with_plain_steps_is_irons_tuck() {
    // The paper: alternating each crossed secant step with a plain step gives Irons-Tuck. Resetting
    // the crossed secant after every second step does exactly that.
    let map = Linear::new(&spread(15, 0.95), 9);
    let mut g = |x: &[f64], out: &mut [f64]| -> Result<()> {
        map.apply(x, out);
        Ok(())
    };
    let mut it = IronsTuck::default();
    let mut cs = CrossedSecant::default();
    let mut y = vec![0.0; 15];
    let mut z = y.clone();
    for _ in 0..6 {
        let si = it.step(&mut g, &y).unwrap();
        cs.reset();
        let p = cs.step(&mut g, &z).unwrap();
        let sc = cs.step(&mut g, &p.x).unwrap();
        assert_eq!(si.history_used, 1);
        assert!(dist(&si.x, &sc.x) <= 1e-14 * norm(&si.x));
        y = si.x;
        z = sc.x;
    }
}

#[test]
fn evaluation_counts_are_honest() {
    let map = Linear::new(&spread(8, 0.9), 1);
    for mut acc in all_accelerators() {
        let count = std::cell::Cell::new(0usize);
        let mut g = |x: &[f64], out: &mut [f64]| -> Result<()> {
            count.set(count.get() + 1);
            map.apply(x, out);
            Ok(())
        };
        let mut x = vec![0.5; 8];
        let per_step = if acc.name() == "irons-tuck" { 2 } else { 1 };
        for k in 1..=10 {
            let s = acc.step(&mut g, &x).unwrap();
            assert_eq!(s.g_evals, per_step, "{}", acc.name());
            assert_eq!(count.get(), k * per_step, "{}", acc.name());
            x = s.x;
        }
    }
}

#[test]
fn residual_norm_is_that_of_the_input() {
    let map = Linear::new(&spread(8, 0.9), 2);
    for mut acc in all_accelerators() {
        let mut g = |x: &[f64], out: &mut [f64]| -> Result<()> {
            map.apply(x, out);
            Ok(())
        };
        let mut x = vec![0.5; 8];
        for _ in 0..5 {
            let mut gx = vec![0.0; 8];
            map.apply(&x, &mut gx);
            let s = acc.step(&mut g, &x).unwrap();
            assert!((s.residual_norm - dist(&gx, &x)).abs() <= 1e-14 * dist(&gx, &x));
            x = s.x;
        }
    }
}

#[test]
fn non_finite_output_of_g_is_an_error_naming_the_step_and_leaves_state_intact() {
    let map = Linear::new(&spread(6, 0.9), 4);
    for (bad_value, bad_call) in [(f64::NAN, 5usize), (f64::INFINITY, 4)] {
        for mut acc in all_accelerators() {
            let calls = std::cell::Cell::new(0usize);
            let mut g = |x: &[f64], out: &mut [f64]| -> Result<()> {
                calls.set(calls.get() + 1);
                map.apply(x, out);
                if calls.get() == bad_call {
                    out[2] = bad_value;
                }
                Ok(())
            };
            let mut x = vec![1.0; 6];
            let per_step = if acc.name() == "irons-tuck" { 2 } else { 1 };
            let failing_step = (bad_call - 1) / per_step + 1;
            let evaluation = (bad_call - 1) % per_step + 1;
            let mut err = None;
            for _ in 0..failing_step {
                match acc.step(&mut g, &x) {
                    Ok(s) => x = s.x,
                    Err(e) => err = Some(e),
                }
            }
            let e = err.unwrap_or_else(|| panic!("{}: no error", acc.name()));
            match &e {
                Error::NonFinite { what, index, value } => {
                    assert_eq!(*index, 2);
                    assert!(value.is_nan() == bad_value.is_nan());
                    assert!(what.contains(&format!("step {failing_step}")), "{e}");
                    assert!(what.contains(&format!("evaluation {evaluation}")), "{e}");
                    assert!(what.contains(acc.name()), "{e}");
                }
                other => panic!("{}: unexpected {other:?}", acc.name()),
            }
        }
    }
}

#[test]
fn failed_step_leaves_memory_unchanged() {
    // After an error the accelerator continues exactly as a clone that never saw the failing call.
    let map = Linear::new(&spread(6, 0.95), 8);
    let mut good = |x: &[f64], out: &mut [f64]| -> Result<()> {
        map.apply(x, out);
        Ok(())
    };
    let mut bad = |_: &[f64], out: &mut [f64]| -> Result<()> {
        out.fill(f64::NAN);
        Ok(())
    };
    let mut failing = |_: &[f64], _: &mut [f64]| -> Result<()> {
        Err(Error::InvalidGeometry {
            view: Some(3),
            reason: "test".into(),
        })
    };
    let mut a = Anderson::default();
    let mut c = CrossedSecant::default();
    let mut x = vec![0.0; 6];
    let mut y = vec![0.0; 6];
    for _ in 0..4 {
        x = a.step(&mut good, &x).unwrap().x;
        y = c.step(&mut good, &y).unwrap().x;
    }
    let (mut a2, mut c2) = (a.clone(), c.clone());
    assert!(a.step(&mut bad, &x).is_err());
    assert!(c.step(&mut bad, &y).is_err());
    // g's own error passes through unchanged.
    let e = a.step(&mut failing, &x).unwrap_err();
    assert!(matches!(e, Error::InvalidGeometry { view: Some(3), .. }));
    for _ in 0..3 {
        let (s, s2) = (
            a.step(&mut good, &x).unwrap(),
            a2.step(&mut good, &x).unwrap(),
        );
        assert_eq!(s, s2);
        x = s.x;
        let (s, s2) = (
            c.step(&mut good, &y).unwrap(),
            c2.step(&mut good, &y).unwrap(),
        );
        assert_eq!(s, s2);
        y = s.x;
    }
}

#[test]
fn non_finite_input_and_length_change_are_errors() {
    let mut g = |x: &[f64], out: &mut [f64]| -> Result<()> {
        out.copy_from_slice(x);
        out.iter_mut().for_each(|v| *v = 0.5 * *v + 1.0);
        Ok(())
    };
    for mut acc in all_accelerators() {
        let e = acc.step(&mut g, &[1.0, f64::NAN]).unwrap_err();
        assert!(
            matches!(&e, Error::NonFinite { what, index: 1, .. } if what.contains("input x")),
            "{}: {e}",
            acc.name()
        );
        acc.step(&mut g, &[1.0, 2.0, 3.0]).unwrap();
        let r = acc.step(&mut g, &[1.0, 2.0]);
        if matches!(acc.name(), "anderson" | "crossed secant") {
            let e = r.unwrap_err();
            assert!(
                matches!(
                    e,
                    Error::DimensionMismatch {
                        expected: 3,
                        found: 2,
                        ..
                    }
                ),
                "{}: {e}",
                acc.name()
            );
            acc.reset();
            assert!(acc.step(&mut g, &[1.0, 2.0]).is_ok());
        } else {
            // Memoryless accelerators accept any length at any time.
            assert!(r.is_ok());
        }
    }
}

#[test]
fn small_denominator_guards_fall_back_to_the_plain_step() {
    // g(x) = x + 1: Δ²x = 0, so Irons-Tuck and crossed secant must take the plain step.
    let mut g = |x: &[f64], out: &mut [f64]| -> Result<()> {
        out.iter_mut().zip(x).for_each(|(o, v)| *o = v + 1.0);
        Ok(())
    };
    let mut it = IronsTuck::default();
    let s = it.step(&mut g, &[0.0, 0.0]).unwrap();
    assert_eq!(s.x, vec![2.0, 2.0]);
    assert!(
        matches!(s.safeguard, Some(Safeguard::SmallDenominator { denominator, .. }) if denominator == 0.0)
    );
    let mut cs = CrossedSecant::default();
    let s = cs.step(&mut g, &[0.0, 0.0]).unwrap();
    assert!(
        s.safeguard.is_none(),
        "first step is plain by design, not a safeguard"
    );
    let s = cs.step(&mut g, &s.x).unwrap();
    assert_eq!(s.x, vec![2.0, 2.0]);
    assert!(matches!(
        s.safeguard,
        Some(Safeguard::SmallDenominator { .. })
    ));
    // At an exact fixed point all of them stay put with no safeguard.
    let mut h = |x: &[f64], out: &mut [f64]| -> Result<()> {
        out.iter_mut().zip(x).for_each(|(o, v)| *o = 0.5 * v + 1.0);
        Ok(())
    };
    for mut acc in all_accelerators() {
        for _ in 0..3 {
            let s = acc.step(&mut h, &[2.0, 2.0]).unwrap();
            assert_eq!(s.x, vec![2.0, 2.0], "{}", acc.name());
            assert_eq!(s.residual_norm, 0.0);
            assert!(s.safeguard.is_none(), "{}", acc.name());
        }
    }
}

#[test]
fn bad_options_give_clear_errors() {
    let cases: Vec<(AccelMethod, &str)> = vec![
        (
            AccelMethod::Anderson(AndersonOptions::default().with_depth(0)),
            "AndersonOptions.depth",
        ),
        (
            AccelMethod::Anderson(AndersonOptions::default().with_drop_tol(0.5)),
            "AndersonOptions.drop_tol",
        ),
        (
            AccelMethod::Anderson(AndersonOptions::default().with_damping(-0.1)),
            "AndersonOptions.damping",
        ),
        (
            AccelMethod::Anderson(AndersonOptions::default().with_safeguard(Some(f64::NAN))),
            "AndersonOptions.safeguard",
        ),
        (
            AccelMethod::CrossedSecant(CrossedSecantOptions {
                denominator_tol: 1.0,
            }),
            "CrossedSecantOptions.denominator_tol",
        ),
        (
            AccelMethod::IronsTuck(IronsTuckOptions {
                denominator_tol: f64::INFINITY,
            }),
            "IronsTuckOptions.denominator_tol",
        ),
    ];
    for (method, name) in cases {
        let e = method.build().err().expect("must fail");
        match &e {
            Error::InvalidOption { option, .. } => assert_eq!(*option, name),
            other => panic!("unexpected {other:?}"),
        }
        assert!(e.to_string().contains(name), "{e}");
    }
    assert!(Anderson::new(AndersonOptions::default().with_depth(0))
        .unwrap_err()
        .to_string()
        .contains("= 0"));
    for method in [
        AccelMethod::None,
        AccelMethod::Anderson(AndersonOptions::default()),
        AccelMethod::CrossedSecant(CrossedSecantOptions::default()),
        AccelMethod::IronsTuck(IronsTuckOptions::default()),
    ] {
        assert!(method.build().is_ok());
    }
}

#[test]
fn runs_are_deterministic() {
    let map = Linear::new(&spread(30, 0.99), 12);
    let run = |acc: &mut dyn FixedPointAccelerator| -> Vec<Vec<f64>> {
        let mut g = |x: &[f64], out: &mut [f64]| -> Result<()> {
            map.apply(x, out);
            Ok(())
        };
        let mut x = vec![0.0; 30];
        let mut out = vec![];
        for _ in 0..30 {
            x = acc.step(&mut g, &x).unwrap().x;
            out.push(x.clone());
        }
        out
    };
    for (mut a, mut b) in all_accelerators().into_iter().zip(all_accelerators()) {
        let ra = run(a.as_mut());
        let rb = run(b.as_mut());
        assert_eq!(ra, rb, "{}", a.name());
        a.reset();
        assert_eq!(run(a.as_mut()), ra, "{} after reset", a.name());
    }
}
