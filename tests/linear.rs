//! Integration tests of the linear solvers against dense oracles from faer.

use faer::prelude::SolveLstsq;
use faer::Mat;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use tomocal::linear::*;
use tomocal::observe::{from_fn, Control, NoObserver};
use tomocal::{Error, LinearOperator, Par};

fn rand_mat(m: usize, n: usize, seed: u64) -> Mat<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Mat::from_fn(m, n, |_, _| rng.sample::<f64, _>(StandardNormal))
}

fn rand_vec(len: usize, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..len)
        .map(|_| rng.sample::<f64, _>(StandardNormal))
        .collect()
}

fn apply(a: &Mat<f64>, x: &[f64]) -> Vec<f64> {
    let mut y = vec![0.0; a.nrows()];
    a.apply(x, &mut y, Par::Seq);
    y
}

fn apply_t(a: &Mat<f64>, y: &[f64]) -> Vec<f64> {
    let mut x = vec![0.0; a.ncols()];
    a.apply_adjoint(y, &mut x, Par::Seq);
    x
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|a| a * a).sum::<f64>().sqrt()
}

fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    norm(&d) / norm(b).max(1e-300)
}

/// Dense least squares by faer's Householder QR.
fn dense_lstsq(a: &Mat<f64>, b: &[f64]) -> Vec<f64> {
    let rhs = Mat::from_fn(b.len(), 1, |i, _| b[i]);
    let x = a.qr().solve_lstsq(&rhs);
    (0..a.ncols()).map(|i| x[(i, 0)]).collect()
}

/// Dense Tikhonov `min ||A x − b||² + λ²||x||²` by QR of the augmented matrix `[A; λI]`.
fn dense_tikhonov(a: &Mat<f64>, b: &[f64], lambda: f64) -> Vec<f64> {
    let (m, n) = (a.nrows(), a.ncols());
    let aug = Mat::from_fn(m + n, n, |i, j| {
        if i < m {
            a[(i, j)]
        } else if i - m == j {
            lambda
        } else {
            0.0
        }
    });
    let mut bb = b.to_vec();
    bb.resize(m + n, 0.0);
    dense_lstsq(&aug, &bb)
}

/// A 1D Gaussian deblurring problem (severely ill-posed) with 1% white noise.
struct Blur {
    a: Mat<f64>,
    x_true: Vec<f64>,
    b: Vec<f64>,
}

fn blur(n: usize, noise: f64, seed: u64) -> Blur {
    let width = 0.03 * n as f64;
    let a = Mat::from_fn(n, n, |i, j| {
        let d = (i as f64 - j as f64) / width;
        (-0.5 * d * d).exp() / (width * (2.0 * std::f64::consts::PI).sqrt())
    });
    let x_true: Vec<f64> = (0..n)
        .map(|i| {
            let t = i as f64 / n as f64;
            let bump = (-((t - 0.3) / 0.08).powi(2)).exp();
            let step = if (0.55..0.8).contains(&t) { 0.7 } else { 0.0 };
            bump + step
        })
        .collect();
    let b_exact = apply(&a, &x_true);
    let e = rand_vec(n, seed);
    let scale = noise * norm(&b_exact) / norm(&e);
    let b = b_exact.iter().zip(&e).map(|(b, e)| b + scale * e).collect();
    Blur { a, x_true, b }
}

fn hybrid(opts: HybridLsqrOptions) -> HybridLsqr {
    HybridLsqr::new(opts).unwrap()
}

// ---------------------------------------------------------------------------------------------
// Dense oracles.

#[test]
fn lsqr_and_cgls_equal_dense_least_squares() {
    let a = rand_mat(40, 15, 1);
    let b = rand_vec(40, 2);
    let x_ls = dense_lstsq(&a, &b);
    let p = LinearProblem::new(&a, &b).with_par(Par::Seq);
    for reorth in [true, false] {
        let lsqr = Lsqr::new(LsqrOptions {
            max_iter: if reorth { 15 } else { 60 },
            reorth,
            ne_tol: 0.0,
            ..Default::default()
        })
        .unwrap();
        let r = lsqr.solve(&p, &mut NoObserver).unwrap();
        assert!(
            rel_diff(&r.x, &x_ls) < 1e-8,
            "LSQR reorth={reorth}: {}",
            rel_diff(&r.x, &x_ls)
        );
        assert_eq!(r.info.history.len(), r.info.iterations);
        // The recurrence residual equals the true residual.
        let res: Vec<f64> = apply(&a, &r.x).iter().zip(&b).map(|(x, y)| x - y).collect();
        let rel = norm(&res) / norm(&b);
        let rec = r.info.history.last().unwrap().rel_residual;
        assert!((rec - rel).abs() < 1e-10, "{rec} vs {rel}");

        let cgls = Cgls::new(CglsOptions {
            max_iter: if reorth { 15 } else { 60 },
            reorth,
            ne_tol: 0.0,
            ..Default::default()
        })
        .unwrap();
        let r = cgls.solve(&p, &mut NoObserver).unwrap();
        assert!(
            rel_diff(&r.x, &x_ls) < 1e-8,
            "CGLS reorth={reorth}: {}",
            rel_diff(&r.x, &x_ls)
        );
        assert_eq!(r.info.history.len(), r.info.iterations);
    }
}

#[test]
fn lsqr_warm_start_reaches_the_same_solution_and_counts_products() {
    let a = rand_mat(30, 12, 3);
    let b = rand_vec(30, 4);
    let x0 = rand_vec(12, 5);
    let x_ls = dense_lstsq(&a, &b);
    let opts = LsqrOptions {
        max_iter: 12,
        reorth: true,
        ne_tol: 0.0,
        ..Default::default()
    };
    let p = LinearProblem::new(&a, &b).with_x0(&x0);
    let r = Lsqr::new(opts).unwrap().solve(&p, &mut NoObserver).unwrap();
    assert!(rel_diff(&r.x, &x_ls) < 1e-8);
    // One forward for b − A x0, then one forward and one adjoint per iteration, plus the first
    // adjoint.
    assert_eq!(r.info.iterations, 12);
    assert_eq!(r.info.counts.forward, 12 + 1);
    assert_eq!(r.info.counts.adjoint, 12 + 1);
}

#[test]
fn hybrid_fixed_lambda_full_dimension_equals_dense_tikhonov() {
    let a = rand_mat(40, 15, 6);
    let b = rand_vec(40, 7);
    for lambda in [0.0, 0.3, 2.5] {
        let x_tik = dense_tikhonov(&a, &b, lambda);
        let opts = HybridLsqrOptions {
            max_iter: 15,
            reg_param: RegParam::Fixed(lambda),
            reorth: true,
            ..Default::default()
        };
        let r = hybrid(opts)
            .solve(&LinearProblem::new(&a, &b), &mut NoObserver)
            .unwrap();
        assert_eq!(r.info.stop, LinearStop::MaxIter);
        assert_eq!(r.info.iterations, 15);
        let d = rel_diff(&r.x, &x_tik);
        assert!(d < 1e-8, "lambda {lambda}: {d}");
        assert_eq!(r.info.history.last().unwrap().reg_param, Some(lambda));
    }
}

#[test]
fn hybrid_warm_start_regularizes_the_update() {
    // With x0, hybrid LSQR solves min ||A x − b||² + λ²||x − x0||², i.e.
    // x = x0 + Tikhonov(A, b − A x0).
    let a = rand_mat(25, 10, 8);
    let b = rand_vec(25, 9);
    let x0 = rand_vec(10, 10);
    let lambda = 0.7;
    let r0: Vec<f64> = b.iter().zip(apply(&a, &x0)).map(|(b, ax)| b - ax).collect();
    let d = dense_tikhonov(&a, &r0, lambda);
    let expect: Vec<f64> = x0.iter().zip(&d).map(|(a, b)| a + b).collect();
    let opts = HybridLsqrOptions {
        max_iter: 10,
        reg_param: RegParam::Fixed(lambda),
        reorth: true,
        ..Default::default()
    };
    let r = hybrid(opts)
        .solve(&LinearProblem::new(&a, &b).with_x0(&x0), &mut NoObserver)
        .unwrap();
    assert!(rel_diff(&r.x, &expect) < 1e-8);
}

fn kkt_violation(a: &Mat<f64>, b: &[f64], x: &[f64], lam2: f64, mu: f64, lo: f64) -> f64 {
    // Gradient of ½||Ax − b||² + ½λ²||x||², plus μ sign for ℓ1; KKT of the box [lo, ∞):
    // free components need g + μ sign(x) = 0, components at the bound need g + μ >= 0 (lo = 0).
    let r: Vec<f64> = apply(a, x).iter().zip(b).map(|(p, q)| p - q).collect();
    let g = apply_t(a, &r);
    let mut worst = 0.0f64;
    for i in 0..x.len() {
        let gi = g[i] + lam2 * x[i];
        let v = if x[i] > lo {
            (gi + mu * x[i].signum()).abs()
        } else {
            (-(gi + mu)).max(0.0)
        };
        worst = worst.max(v);
    }
    worst / norm(&apply_t(a, b))
}

#[test]
fn fista_satisfies_kkt_of_box_constrained_problems() {
    let a = rand_mat(30, 12, 11);
    let b = rand_vec(30, 12);
    for penalty in [Penalty::None, Penalty::Tikhonov(1.5), Penalty::L1(2.0)] {
        let opts = FistaOptions {
            max_iter: 20_000,
            rel_change_tol: 0.0,
            penalty,
            ..Default::default()
        };
        let r = Fista::new(opts)
            .unwrap()
            .solve(&LinearProblem::new(&a, &b), &mut NoObserver)
            .unwrap();
        assert!(r.x.iter().all(|&v| v >= 0.0));
        let active = r.x.iter().filter(|&&v| v == 0.0).count();
        assert!(active > 0 && active < 12, "{penalty:?}: {active} active");
        let (lam2, mu) = match penalty {
            Penalty::None => (0.0, 0.0),
            Penalty::Tikhonov(l) => (l * l, 0.0),
            Penalty::L1(m) => (0.0, m),
        };
        let v = kkt_violation(&a, &b, &r.x, lam2, mu, 0.0);
        assert!(v < 1e-8, "{penalty:?}: KKT violation {v}");
        assert_eq!(r.info.history.len(), r.info.iterations);
    }
}

#[test]
fn fista_unconstrained_equals_dense_least_squares() {
    let a = rand_mat(30, 8, 13);
    let b = rand_vec(30, 14);
    let opts = FistaOptions {
        max_iter: 5000,
        rel_change_tol: 1e-14,
        x_min: f64::NEG_INFINITY,
        ..Default::default()
    };
    let r = Fista::new(opts)
        .unwrap()
        .solve(&LinearProblem::new(&a, &b), &mut NoObserver)
        .unwrap();
    assert!(rel_diff(&r.x, &dense_lstsq(&a, &b)) < 1e-8);
}

fn l1_objective(a: &Mat<f64>, b: &[f64], x: &[f64], lambda: f64) -> f64 {
    let r: Vec<f64> = apply(a, x).iter().zip(b).map(|(p, q)| p - q).collect();
    r.iter().map(|v| v * v).sum::<f64>()
        + 2.0 * lambda * lambda * x.iter().map(|v| v.abs()).sum::<f64>()
}

#[test]
fn irn_l1_objective_decreases_and_approaches_the_l1_minimum() {
    let a = rand_mat(30, 12, 15);
    let b = rand_vec(30, 16);
    let lambda = 1.2;
    let irn_with = |cycles: usize| {
        let opts = IrnOptions {
            inner: HybridLsqrOptions {
                max_iter: 12,
                reg_param: RegParam::Fixed(lambda),
                reorth: true,
                ..Default::default()
            },
            max_cycles: cycles,
            stab_tol: 0.0,
            warm_restart: false,
            ..Default::default()
        };
        Irn::new(opts)
            .unwrap()
            .solve(&LinearProblem::new(&a, &b), &mut NoObserver)
            .unwrap()
    };
    let mut prev = f64::INFINITY;
    for cycles in 1..=12 {
        let r = irn_with(cycles);
        let f = l1_objective(&a, &b, &r.x, lambda);
        assert!(f <= prev * (1.0 + 1e-12), "cycle {cycles}: {f} > {prev}");
        assert_eq!(r.info.history.len(), r.info.iterations);
        prev = f;
    }
    // Oracle for the minimum: FISTA on ½||Ax − b||² + λ²||x||₁ (the same functional / 2).
    let fista = Fista::new(FistaOptions {
        max_iter: 20_000,
        rel_change_tol: 0.0,
        penalty: Penalty::L1(lambda * lambda),
        x_min: f64::NEG_INFINITY,
        ..Default::default()
    })
    .unwrap()
    .solve(&LinearProblem::new(&a, &b), &mut NoObserver)
    .unwrap();
    let f_min = l1_objective(&a, &b, &fista.x, lambda);
    let f_irn = l1_objective(&a, &b, &irn_with(40).x, lambda);
    assert!(f_irn >= f_min * (1.0 - 1e-9));
    assert!((f_irn - f_min) / f_min < 1e-4, "IRN {f_irn} vs min {f_min}");
}

#[test]
fn irn_classical_recovers_sparse_solution() {
    let a = rand_mat(30, 40, 17);
    let mut x_true = vec![0.0; 40];
    x_true[3] = 1.0;
    x_true[17] = -2.0;
    x_true[30] = 0.5;
    let b = apply(&a, &x_true);
    let classical = Irn::new(IrnOptions {
        warm_restart: false,
        ..Default::default()
    })
    .unwrap();
    let r = classical
        .solve(
            &LinearProblem::new(&a, &b).with_x_true(&x_true),
            &mut NoObserver,
        )
        .unwrap();
    // With 5% noise the classical IRN still beats hybrid LSQR's ℓ2 solution by far. (IR Tools'
    // warm restart penalizes only the update of an iterate that already fits the data, so on
    // this problem it stays at the first cycle's ℓ2 solution: documented, not asserted.)
    let b_noisy: Vec<f64> = b
        .iter()
        .zip(rand_vec(30, 99))
        .map(|(b, e)| b + 0.05 * e)
        .collect();
    let pn = LinearProblem::new(&a, &b_noisy).with_x_true(&x_true);
    let ri = classical.solve(&pn, &mut NoObserver).unwrap();
    let rh = HybridLsqr::default().solve(&pn, &mut NoObserver).unwrap();
    let (ei, eh) = (
        ri.info.at_stop.rel_error.unwrap(),
        rh.info.at_stop.rel_error.unwrap(),
    );
    assert!(ei < 0.25 * eh, "noisy: IRN {ei} vs hybrid {eh}");
    let lsqr = Lsqr::default()
        .solve(
            &LinearProblem::new(&a, &b).with_x_true(&x_true),
            &mut NoObserver,
        )
        .unwrap();
    let e_irn = r.info.at_stop.rel_error.unwrap();
    let e_lsqr = lsqr.info.at_stop.rel_error.unwrap();
    // The minimum-norm solution of an underdetermined system is far from the sparse one.
    assert!(e_irn < 0.1 * e_lsqr, "IRN {e_irn} vs LSQR {e_lsqr}");
    assert_eq!(r.info.history.len(), r.info.iterations);
}

// ---------------------------------------------------------------------------------------------
// Stop reasons, each triggered on purpose.

#[test]
fn stop_max_iter_normal_eq_residual_tol_and_discrepancy() {
    let a = rand_mat(40, 15, 18);
    let b = rand_vec(40, 19);
    let p = LinearProblem::new(&a, &b);
    let r = Lsqr::new(LsqrOptions {
        max_iter: 3,
        ..Default::default()
    })
    .unwrap()
    .solve(&p, &mut NoObserver)
    .unwrap();
    assert_eq!(r.info.stop, LinearStop::MaxIter);
    assert_eq!(r.info.history.len(), 3);
    assert!(!r.info.stop.is_success());

    let r = Lsqr::new(LsqrOptions {
        ne_tol: 1e-6,
        ..Default::default()
    })
    .unwrap()
    .solve(&p, &mut NoObserver)
    .unwrap();
    assert_eq!(r.info.stop, LinearStop::NormalEqTol);
    let res: Vec<f64> = apply(&a, &r.x).iter().zip(&b).map(|(x, y)| x - y).collect();
    assert!(norm(&apply_t(&a, &res)) <= 1.1e-6 * norm(&apply_t(&a, &b)));

    // Consistent system: residual tolerance.
    let x_true = rand_vec(15, 20);
    let bc = apply(&a, &x_true);
    for solver in [
        LinearMethod::Lsqr(
            Lsqr::new(LsqrOptions {
                res_tol: 1e-8,
                ne_tol: 0.0,
                ..Default::default()
            })
            .unwrap(),
        ),
        LinearMethod::Cgls(
            Cgls::new(CglsOptions {
                res_tol: 1e-8,
                ne_tol: 0.0,
                ..Default::default()
            })
            .unwrap(),
        ),
    ] {
        let r = solver
            .solve(&LinearProblem::new(&a, &bc), &mut NoObserver)
            .unwrap();
        assert_eq!(r.info.stop, LinearStop::ResidualTol, "{}", solver.name());
        assert!(r.info.history.last().unwrap().rel_residual <= 1e-8);
    }

    // Discrepancy: stop at the first iterate with ||r||/||b|| <= eta * nl.
    let blur = blur(64, 0.01, 21);
    let pb = LinearProblem::new(&blur.a, &blur.b);
    for solver in [
        LinearMethod::Lsqr(
            Lsqr::new(LsqrOptions {
                noise_level: Some(0.01),
                ..Default::default()
            })
            .unwrap(),
        ),
        LinearMethod::Cgls(
            Cgls::new(CglsOptions {
                noise_level: Some(0.01),
                ..Default::default()
            })
            .unwrap(),
        ),
        LinearMethod::HybridLsqr(hybrid(HybridLsqrOptions {
            reg_param: RegParam::Discrepancy {
                noise_level: 0.01,
                eta: 1.01,
            },
            ..Default::default()
        })),
    ] {
        let r = solver.solve(&pb, &mut NoObserver).unwrap();
        assert_eq!(r.info.stop, LinearStop::Discrepancy, "{}", solver.name());
        let h = &r.info.history;
        assert!(h.last().unwrap().rel_residual <= 1.01 * 0.01);
        assert!(h[..h.len() - 1]
            .iter()
            .all(|rec| rec.rel_residual > 1.01 * 0.01));
        // The recorded residual is the true one.
        let res: Vec<f64> = apply(&blur.a, &r.x)
            .iter()
            .zip(&blur.b)
            .map(|(x, y)| x - y)
            .collect();
        let true_rel = norm(&res) / norm(&blur.b);
        assert!((true_rel - h.last().unwrap().rel_residual).abs() < 1e-6 * true_rel.max(1e-3));
    }
}

#[test]
fn stop_breakdown_on_invariant_krylov_subspace() {
    // A = diag(1..6), b in the span of e1, e2: the Krylov subspace has dimension 2.
    let a = Mat::from_fn(6, 6, |i, j| if i == j { (i + 1) as f64 } else { 0.0 });
    let b = [1.0, 1.0, 0.0, 0.0, 0.0, 0.0];
    let p = LinearProblem::new(&a, &b);
    let exact = [1.0, 0.5, 0.0, 0.0, 0.0, 0.0];
    let lsqr = Lsqr::new(LsqrOptions {
        ne_tol: 0.0,
        ..Default::default()
    })
    .unwrap();
    let cgls = Cgls::new(CglsOptions {
        ne_tol: 0.0,
        ..Default::default()
    })
    .unwrap();
    let hyb = hybrid(HybridLsqrOptions {
        reg_param: RegParam::Fixed(0.0),
        ..Default::default()
    });
    for s in [
        LinearMethod::Lsqr(lsqr),
        LinearMethod::Cgls(cgls),
        LinearMethod::HybridLsqr(hyb),
    ] {
        let r = s.solve(&p, &mut NoObserver).unwrap();
        assert!(
            matches!(r.info.stop, LinearStop::Breakdown | LinearStop::ResidualTol),
            "{}: {}",
            s.name(),
            r.info.stop
        );
        assert!(
            r.info.iterations <= 3,
            "{}: {}",
            s.name(),
            r.info.iterations
        );
        assert!(rel_diff(&r.x, &exact) < 1e-12, "{}: {:?}", s.name(), r.x);
    }
    // b = 0: nothing to do, x = x0 exactly, zero iterations.
    let zero = [0.0; 6];
    let x0 = [1.0; 6];
    let r = Lsqr::default()
        .solve(
            &LinearProblem::new(&a, &zero).with_x0(&[0.0; 6]),
            &mut NoObserver,
        )
        .unwrap();
    assert_eq!(r.info.stop, LinearStop::Breakdown);
    assert_eq!(r.info.iterations, 0);
    assert_eq!(r.x, vec![0.0; 6]);
    let bx0 = apply(&a, &x0);
    let r = HybridLsqr::default()
        .solve(&LinearProblem::new(&a, &bx0).with_x0(&x0), &mut NoObserver)
        .unwrap();
    assert_eq!((r.info.stop, r.info.iterations), (LinearStop::Breakdown, 0));
    assert_eq!(r.x, x0.to_vec());
}

#[test]
fn stop_gcv_flat_and_gcv_minimum_and_residual_flat() {
    let mut seen_flat = false;
    let mut seen_min = false;
    for (n, noise, seed) in [
        (64, 0.01, 22),
        (64, 0.05, 23),
        (128, 0.01, 24),
        (96, 0.1, 25),
    ] {
        let bl = blur(n, noise, seed);
        let p = LinearProblem::new(&bl.a, &bl.b).with_x_true(&bl.x_true);
        // IR Tools' λ rule (adaptive WGCV), on which the IR Tools stop-rule quirk below is
        // compared step by step.
        let wgcv = RegParam::WeightedGcv(GcvWeight::Adaptive);
        let r = hybrid(HybridLsqrOptions {
            reg_param: wgcv,
            ..Default::default()
        })
        .solve(&p, &mut NoObserver)
        .unwrap();
        let g: Vec<f64> = r
            .info
            .history
            .iter()
            .map(|h| h.gcv_value.unwrap())
            .collect();
        let k = r.info.iterations;
        match r.info.stop {
            LinearStop::GcvFlat => {
                seen_flat = true;
                assert!((g[k - 1] - g[k - 2]).abs() / g[1] < 1e-6);
                assert_eq!(r.info.at_stop.iter, k);
            }
            LinearStop::GcvMinimum => {
                seen_min = true;
                let j = r.info.at_stop.iter;
                // The returned iterate is the local minimizer of the GCV stopping function,
                // smaller than the next 3 values.
                assert!(g[j - 1] < g[j - 2] || j == 1);
                assert!(g[j..j + 3].iter().all(|&v| v > g[j - 1]), "{g:?} at {j}");
                assert_eq!(k, j + 3);
                // Its error is the one recorded at iteration j.
                let e = r.info.history[j - 1].rel_error.unwrap();
                assert!((r.info.at_stop.rel_error.unwrap() - e).abs() < 1e-15);
                // IR Tools' quirk returns the iterate one past that minimum.
                let q = hybrid(HybridLsqrOptions {
                    irtools_gcv_minimum: true,
                    reg_param: wgcv,
                    ..Default::default()
                })
                .solve(&p, &mut NoObserver)
                .unwrap();
                if q.info.stop == LinearStop::GcvMinimum {
                    assert_eq!(q.info.at_stop.iter, j + 1);
                    assert_eq!(q.info.iterations, j + 1 + 4);
                }
            }
            other => panic!("unexpected stop {other} for blur n={n}"),
        }
        // The discrepancy-free GCV-chosen solution is a sensible regularized solution.
        assert!(r.info.at_stop.rel_error.unwrap() < 0.5);
        assert_eq!(r.info.history.len(), r.info.iterations);
    }
    assert!(seen_flat || seen_min);

    // GCV flat, forced: a huge flatness tolerance stops at iteration 2.
    let bl = blur(64, 0.01, 26);
    let p = LinearProblem::new(&bl.a, &bl.b);
    let r = hybrid(HybridLsqrOptions {
        gcv_flat_tol: 1e3,
        ..Default::default()
    })
    .solve(&p, &mut NoObserver)
    .unwrap();
    assert_eq!((r.info.stop, r.info.iterations), (LinearStop::GcvFlat, 2));
    // GCV minimum, forced: a flatness tolerance of 0 cannot fire, and the semi-convergent GCV
    // stopping function of an ill-posed noisy problem must turn up.
    let r = hybrid(HybridLsqrOptions {
        gcv_flat_tol: 0.0,
        reg_param: RegParam::Gcv,
        ..Default::default()
    })
    .solve(&p, &mut NoObserver)
    .unwrap();
    assert_eq!(r.info.stop, LinearStop::GcvMinimum);
    // Residual flat.
    let r = hybrid(HybridLsqrOptions {
        gcv_stop: GcvStop::ResidualFlat,
        ..Default::default()
    })
    .solve(&p, &mut NoObserver)
    .unwrap();
    assert_eq!(r.info.stop, LinearStop::ResidualFlat);
    let h = &r.info.history;
    let k = h.len();
    assert!((h[k - 1].rel_residual - h[k - 2].rel_residual).abs() / h[k - 2].rel_residual < 0.05);
}

#[test]
fn stop_rel_change_zero_solution_and_cancelled() {
    let a = rand_mat(20, 8, 27);
    let b = rand_vec(20, 28);
    let p = LinearProblem::new(&a, &b);
    let r = Fista::default().solve(&p, &mut NoObserver).unwrap();
    assert!(matches!(
        r.info.stop,
        LinearStop::RelChange | LinearStop::MaxIter
    ));
    let r = Fista::new(FistaOptions {
        max_iter: 5000,
        rel_change_tol: 1e-4,
        ..Default::default()
    })
    .unwrap()
    .solve(&p, &mut NoObserver)
    .unwrap();
    assert_eq!(r.info.stop, LinearStop::RelChange);

    // IRN stabilizes on a small problem.
    let r = Irn::default().solve(&p, &mut NoObserver).unwrap();
    assert!(
        matches!(r.info.stop, LinearStop::RelChange | LinearStop::MaxIter),
        "{}",
        r.info.stop
    );

    // A positive matrix and b = −A·1: the nonnegative IRN cycle is clipped to zero.
    let pos = Mat::from_fn(10, 5, |i, j| 1.0 + ((i + 2 * j) % 3) as f64);
    let bneg: Vec<f64> = apply(&pos, &[1.0; 5]).iter().map(|v| -v).collect();
    let r = Irn::new(IrnOptions {
        nonnegative: true,
        ..Default::default()
    })
    .unwrap()
    .solve(&LinearProblem::new(&pos, &bneg), &mut NoObserver)
    .unwrap();
    assert_eq!(r.info.stop, LinearStop::ZeroSolution);
    assert!(r.x.iter().all(|&v| v == 0.0));

    // Cancelled by the observer after 2 iterations, for every solver.
    let methods = [
        LinearMethod::Lsqr(Lsqr::default()),
        LinearMethod::Cgls(Cgls::default()),
        LinearMethod::HybridLsqr(HybridLsqr::default()),
        LinearMethod::Irn(Irn::default()),
        LinearMethod::Fista(
            Fista::new(FistaOptions {
                rel_change_tol: 0.0,
                ..Default::default()
            })
            .unwrap(),
        ),
    ];
    for m in &methods {
        let mut seen = Vec::new();
        let mut obs = from_fn(|rec: &LinearRecord| {
            seen.push(*rec);
            if rec.iter >= 2 {
                Control::Stop
            } else {
                Control::Continue
            }
        });
        let r = m.solve(&p, &mut obs).unwrap();
        assert_eq!(r.info.stop, LinearStop::Cancelled, "{}", m.name());
        assert_eq!(r.info.iterations, 2, "{}", m.name());
        assert_eq!(seen, r.info.history, "{}", m.name());
    }
}

// ---------------------------------------------------------------------------------------------
// Bad input.

#[test]
fn bad_input_gives_clear_errors() {
    let a = rand_mat(10, 4, 29);
    let b = rand_vec(10, 30);
    let methods = [
        LinearMethod::Lsqr(Lsqr::default()),
        LinearMethod::Cgls(Cgls::default()),
        LinearMethod::HybridLsqr(HybridLsqr::default()),
        LinearMethod::Irn(Irn::default()),
        LinearMethod::Fista(Fista::default()),
    ];
    let mut nan_b = b.clone();
    nan_b[3] = f64::NAN;
    let short = vec![0.0; 9];
    let x_bad = [0.0, f64::INFINITY, 0.0, 0.0];
    let empty = Mat::<f64>::zeros(0, 0);
    for m in &methods {
        let e = m
            .solve(&LinearProblem::new(&a, &short), &mut NoObserver)
            .unwrap_err();
        assert!(
            matches!(
                e,
                Error::DimensionMismatch {
                    what: "b",
                    expected: 10,
                    found: 9
                }
            ),
            "{e}"
        );
        let e = m
            .solve(&LinearProblem::new(&a, &nan_b), &mut NoObserver)
            .unwrap_err();
        assert!(matches!(e, Error::NonFinite { index: 3, .. }), "{e}");
        assert!(e.to_string().contains("b"), "{e}");
        let e = m
            .solve(
                &LinearProblem::new(&a, &b).with_x0(&[0.0; 3]),
                &mut NoObserver,
            )
            .unwrap_err();
        assert!(
            matches!(e, Error::DimensionMismatch { what: "x0", .. }),
            "{e}"
        );
        let e = m
            .solve(&LinearProblem::new(&a, &b).with_x0(&x_bad), &mut NoObserver)
            .unwrap_err();
        assert!(
            e.to_string().contains("x0") && e.to_string().contains("index 1"),
            "{e}"
        );
        let e = m
            .solve(
                &LinearProblem::new(&a, &b).with_x_true(&[0.0; 5]),
                &mut NoObserver,
            )
            .unwrap_err();
        assert!(
            matches!(e, Error::DimensionMismatch { what: "x_true", .. }),
            "{e}"
        );
        let e = m
            .solve(&LinearProblem::new(&empty, &[]), &mut NoObserver)
            .unwrap_err();
        assert!(
            matches!(
                e,
                Error::InvalidOption {
                    option: "operator",
                    ..
                }
            ),
            "{e}"
        );
    }
    // Zero iterations.
    let e = Lsqr::new(LsqrOptions {
        max_iter: 0,
        ..Default::default()
    })
    .unwrap_err();
    assert!(e.to_string().contains("max_iter"), "{e}");
    assert!(Cgls::new(CglsOptions {
        max_iter: 0,
        ..Default::default()
    })
    .is_err());
    assert!(HybridLsqr::new(HybridLsqrOptions {
        max_iter: 0,
        ..Default::default()
    })
    .is_err());
    assert!(Fista::new(FistaOptions {
        max_iter: 0,
        ..Default::default()
    })
    .is_err());
    let e = Irn::new(IrnOptions {
        max_cycles: 0,
        ..Default::default()
    })
    .unwrap_err();
    assert!(e.to_string().contains("max_cycles"), "{e}");
    // Options changed after construction are validated by solve.
    let mut s = HybridLsqr::default();
    s.options.max_iter = 0;
    assert!(matches!(
        s.solve(&LinearProblem::new(&a, &b), &mut NoObserver),
        Err(Error::InvalidOption {
            option: "max_iter",
            ..
        })
    ));
    // Negative λ.
    let e = HybridLsqr::new(HybridLsqrOptions {
        reg_param: RegParam::Fixed(-0.5),
        ..Default::default()
    })
    .unwrap_err();
    assert!(e.to_string().contains("-0.5"), "{e}");
    assert!(HybridLsqr::new(HybridLsqrOptions {
        reg_param: RegParam::Fixed(f64::NAN),
        ..Default::default()
    })
    .is_err());
    let e = Fista::new(FistaOptions {
        penalty: Penalty::Tikhonov(-1.0),
        ..Default::default()
    })
    .unwrap_err();
    assert!(e.to_string().contains("Tikhonov(-1.0)"), "{e}");
    assert!(Fista::new(FistaOptions {
        penalty: Penalty::L1(-1.0),
        ..Default::default()
    })
    .is_err());
    // Other options.
    assert!(Fista::new(FistaOptions {
        x_min: 1.0,
        x_max: 0.0,
        ..Default::default()
    })
    .is_err());
    assert!(Fista::new(FistaOptions {
        step: Some(0.0),
        ..Default::default()
    })
    .is_err());
    assert!(HybridLsqr::new(HybridLsqrOptions {
        gcv_min_window: 0,
        ..Default::default()
    })
    .is_err());
    assert!(HybridLsqr::new(HybridLsqrOptions {
        reg_param: RegParam::Discrepancy {
            noise_level: 0.0,
            eta: 1.01
        },
        ..Default::default()
    })
    .is_err());
    assert!(Lsqr::new(LsqrOptions {
        ne_tol: -1.0,
        ..Default::default()
    })
    .is_err());
    assert!(Lsqr::new(LsqrOptions {
        noise_level: Some(2.0),
        ..Default::default()
    })
    .is_err());
    assert!(Irn::new(IrnOptions {
        threshold: 0.0,
        ..Default::default()
    })
    .is_err());
}

// ---------------------------------------------------------------------------------------------
// History, snapshots, determinism, dispatch.

#[test]
fn best_iterate_no_stop_and_determinism() {
    let bl = blur(64, 0.01, 31);
    let p = LinearProblem::new(&bl.a, &bl.b).with_x_true(&bl.x_true);
    let r1 = HybridLsqr::default().solve(&p, &mut NoObserver).unwrap();
    let r2 = HybridLsqr::default().solve(&p, &mut NoObserver).unwrap();
    assert_eq!(r1, r2, "same input must give the same output");
    // The best snapshot is the minimum of the recorded errors and its x has that error.
    let best = r1.info.best.as_ref().unwrap();
    let min = r1
        .info
        .history
        .iter()
        .map(|h| h.rel_error.unwrap())
        .fold(f64::INFINITY, f64::min);
    assert_eq!(best.rel_error, Some(min));
    let e = rel_diff(&best.x, &bl.x_true);
    assert!((e - min).abs() < 1e-12);
    // x and at_stop agree, and its error is the recorded one.
    assert_eq!(r1.x, r1.info.at_stop.x);
    assert!((rel_diff(&r1.x, &bl.x_true) - r1.info.at_stop.rel_error.unwrap()).abs() < 1e-12);
    // no_stop: iterate to max_iter but remember the stopping-rule iterate.
    let rn = hybrid(HybridLsqrOptions {
        no_stop: true,
        max_iter: 40,
        ..Default::default()
    })
    .solve(&p, &mut NoObserver)
    .unwrap();
    assert_eq!(rn.info.iterations, 40);
    assert_eq!(rn.info.stop, r1.info.stop);
    assert_eq!(rn.info.at_stop.iter, r1.info.at_stop.iter);
    assert!(rel_diff(&rn.info.at_stop.x, &r1.x) < 1e-14);
    assert_ne!(rn.x, r1.x);
    // Parallel and sequential runs agree bit for bit (the dense operator ignores par; the
    // solvers themselves are sequential).
    let rs = HybridLsqr::default()
        .solve(&p.with_par(Par::Seq), &mut NoObserver)
        .unwrap();
    assert_eq!(rs.x, r1.x);
}

#[test]
fn linear_method_dispatches_to_the_same_solver() {
    let a = rand_mat(20, 8, 32);
    let b = rand_vec(20, 33);
    let p = LinearProblem::new(&a, &b);
    let direct = Fista::default().solve(&p, &mut NoObserver).unwrap();
    let via = LinearMethod::Fista(Fista::default())
        .solve(&p, &mut NoObserver)
        .unwrap();
    assert_eq!(direct, via);
    let direct = Irn::default().solve(&p, &mut NoObserver).unwrap();
    let via = LinearMethod::Irn(Irn::default())
        .solve(&p, &mut NoObserver)
        .unwrap();
    assert_eq!(direct, via);
    assert_eq!(LinearMethod::default().name(), "hybrid LSQR");
    // The info's Display reads like a report.
    let s = via.info.to_string();
    assert!(s.starts_with("IRN: "), "{s}");
}

#[test]
fn lsqr_and_cgls_agree_on_semi_convergent_iterates() {
    // Mathematically identical Krylov iterates: LSQR and CGLS agree for a few steps.
    let bl = blur(64, 0.01, 34);
    let p = LinearProblem::new(&bl.a, &bl.b);
    let o = |k| LsqrOptions {
        max_iter: k,
        ..Default::default()
    };
    let oc = |k| CglsOptions {
        max_iter: k,
        ..Default::default()
    };
    for k in [1, 3, 6] {
        let l = Lsqr::new(o(k)).unwrap().solve(&p, &mut NoObserver).unwrap();
        let c = Cgls::new(oc(k))
            .unwrap()
            .solve(&p, &mut NoObserver)
            .unwrap();
        assert!(
            rel_diff(&l.x, &c.x) < 1e-6,
            "k={k}: {}",
            rel_diff(&l.x, &c.x)
        );
        // And hybrid LSQR with λ = 0 gives the same Krylov least-squares iterate.
        let h = hybrid(HybridLsqrOptions {
            max_iter: k,
            reg_param: RegParam::Fixed(0.0),
            ..Default::default()
        })
        .solve(&p, &mut NoObserver)
        .unwrap();
        assert!(
            rel_diff(&l.x, &h.x) < 1e-8,
            "k={k}: {}",
            rel_diff(&l.x, &h.x)
        );
    }
}

// ---------------------------------------------------------------------------------------------
// The fan-beam projector at N = 8..16 against its dense matrix.

#[test]
fn projector_problems_match_dense_oracles() {
    use tomocal::linop::to_dense;
    use tomocal::problem::TestProblemOptions;
    for n in [8, 12, 16] {
        let tp = TestProblemOptions {
            n,
            ..Default::default()
        }
        .build()
        .unwrap();
        let op = tp.true_operator().unwrap();
        let dense = to_dense(&op, Par::Seq).unwrap();
        let s = dense.singular_values().unwrap();
        let cond = s[0] / s[s.len() - 1];
        assert!(cond < 1e6, "N={n}: condition number {cond}");
        let nn = n * n;
        let p = LinearProblem::new(&op, &tp.b).with_x_true(&tp.x_true);
        // LSQR at full Krylov dimension = dense least squares.
        let r = Lsqr::new(LsqrOptions {
            max_iter: nn,
            reorth: true,
            ne_tol: 0.0,
            ..Default::default()
        })
        .unwrap()
        .solve(&p, &mut NoObserver)
        .unwrap();
        let x_ls = dense_lstsq(&dense, &tp.b);
        let d = rel_diff(&r.x, &x_ls);
        assert!(d < 1e-8, "N={n}: LSQR vs dense LS {d} (cond {cond:.1})");
        // Hybrid LSQR with fixed λ at full dimension = dense Tikhonov (N <= 12: the SVD of the
        // k × k bidiagonal at every step makes k = 256 slow for a unit test).
        if n > 12 {
            continue;
        }
        let lambda = 0.1 * s[0];
        let r = hybrid(HybridLsqrOptions {
            max_iter: nn,
            reg_param: RegParam::Fixed(lambda),
            reorth: true,
            ..Default::default()
        })
        .solve(&p, &mut NoObserver)
        .unwrap();
        let d = rel_diff(&r.x, &dense_tikhonov(&dense, &tp.b, lambda));
        assert!(d < 1e-8, "N={n}: hybrid vs dense Tikhonov {d}");
        assert_eq!(r.info.iterations, nn);
        // FISTA: KKT of the nonnegative least-squares problem.
        if n == 8 {
            let r = Fista::new(FistaOptions {
                max_iter: 5_000,
                rel_change_tol: 0.0,
                ..Default::default()
            })
            .unwrap()
            .solve(&p.with_par(Par::Seq), &mut NoObserver)
            .unwrap();
            let v = kkt_violation(&dense, &tp.b, &r.x, 0.0, 0.0, 0.0);
            assert!(v < 1e-7, "N={n}: FISTA KKT violation {v}");
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The GCV functions of hybrid LSQR against dense oracles, and the weight rules.

/// An overdetermined Gaussian blur (`m = 2n` samples of a width-`0.03 n` kernel): severely
/// ill-conditioned, 1% white noise.
fn blur_overdetermined(n: usize, seed: u64) -> Blur {
    let width = 0.03 * n as f64;
    let a = Mat::from_fn(2 * n, n, |i, j| {
        let d = (0.5 * i as f64 - j as f64) / width;
        (-0.5 * d * d).exp() / (width * (2.0 * std::f64::consts::PI).sqrt())
    });
    let x_true: Vec<f64> = (0..n)
        .map(|i| {
            let t = i as f64 / n as f64;
            (-((t - 0.3) / 0.08).powi(2)).exp() + if (0.55..0.8).contains(&t) { 0.7 } else { 0.0 }
        })
        .collect();
    let b_exact = apply(&a, &x_true);
    let e = rand_vec(2 * n, seed);
    let scale = 0.01 * norm(&b_exact) / norm(&e);
    let b = b_exact.iter().zip(&e).map(|(b, e)| b + scale * e).collect();
    Blur { a, x_true, b }
}

/// The dense GCV functions of the full Tikhonov problem, from faer's SVD of `A` (`m > n`):
/// numerator `||A x_λ − b||² = Σ (λ² c_i/(s_i² + λ²))² + ||b − U_n U_nᵀ b||²`, trace
/// `Σ s_i²/(s_i² + λ²)`; `g(λ, d)` is numerator / (d − trace)².
struct DenseGcv {
    s: Vec<f64>,
    c: Vec<f64>,
    perp: f64,
}

impl DenseGcv {
    fn new(a: &Mat<f64>, b: &[f64]) -> Self {
        let svd = a.svd().unwrap();
        let n = a.ncols();
        let s: Vec<f64> = (0..n).map(|i| svd.S()[i]).collect();
        let u = svd.U();
        let c: Vec<f64> = (0..n)
            .map(|i| (0..a.nrows()).map(|r| u[(r, i)] * b[r]).sum())
            .collect();
        let perp = norm(b).powi(2) - c.iter().map(|v| v * v).sum::<f64>();
        Self { s, c, perp }
    }
    fn numerator(&self, l: f64) -> f64 {
        let l2 = l * l;
        self.s
            .iter()
            .zip(&self.c)
            .map(|(s, c)| (l2 * c / (s * s + l2)).powi(2))
            .sum::<f64>()
            + self.perp
    }
    fn trace(&self, l: f64) -> f64 {
        self.s.iter().map(|s| s * s / (s * s + l * l)).sum()
    }
    fn g(&self, l: f64, d: f64) -> f64 {
        self.numerator(l) / (d - self.trace(l)).powi(2)
    }
    /// The minimizer of `g(·, d)`: a 2000-point scan of `ln λ` over `[1e-8 s_1, s_1]`, refined
    /// by golden sections (independent of the solver's minimizer).
    fn argmin(&self, d: f64) -> f64 {
        let (lo, hi) = ((1e-8 * self.s[0]).ln(), self.s[0].ln());
        let f = |t: f64| self.g(t.exp(), d);
        let h = (hi - lo) / 2000.0;
        let i = (0..=2000)
            .min_by(|&i, &j| f(lo + h * i as f64).total_cmp(&f(lo + h * j as f64)))
            .unwrap();
        let (mut a, mut b) = (lo + h * (i as f64 - 1.0), lo + h * (i as f64 + 1.0));
        let r = 0.5 * (5f64.sqrt() - 1.0);
        while b - a > 1e-10 {
            let (c, d2) = (b - r * (b - a), a + r * (b - a));
            if f(c) < f(d2) {
                b = d2;
            } else {
                a = c;
            }
        }
        (0.5 * (a + b)).exp()
    }
}

/// At full Krylov dimension (`k = n`, reorthogonalized) the projected GCV functions are functions
/// of the full problem: modified GCV is the standard GCV `||r||²/(m − trace)²`, plain projected
/// GCV is `||r||²/(n + 1 − trace)²`, and weighted GCV with ω = (n+1)/m equals modified GCV.
/// Oracle: faer's dense SVD of `A`. Checks the recorded GCV values, the chosen λ (the minimizer
/// of the dense function), and that plain GCV is *not* the standard GCV when `m > n + 1`.
#[test]
fn gcv_functions_at_full_dimension_equal_dense_gcv() {
    let p = blur_overdetermined(60, 21);
    let (m, n) = (p.a.nrows(), p.a.ncols());
    let dense = DenseGcv::new(&p.a, &p.b);
    let run = |reg_param| {
        let r = hybrid(HybridLsqrOptions {
            reg_param,
            gcv_stop: GcvStop::Off,
            reorth: true,
            max_iter: n,
            ..Default::default()
        })
        .solve(&LinearProblem::new(&p.a, &p.b), &mut NoObserver)
        .unwrap();
        assert_eq!(r.info.iterations, n);
        let last = *r.info.history.last().unwrap();
        (last.reg_param.unwrap(), last.gcv_value.unwrap())
    };
    let l_std = dense.argmin(m as f64);
    let (l_mod, g_mod) = run(RegParam::ModifiedGcv);
    // The recorded value is the standard GCV function (IR Tools' `GCVstopfun`, without its
    // constant factor n) at the chosen λ.
    let g_ref = dense.g(l_mod, m as f64);
    assert!((g_mod / g_ref - 1.0).abs() < 1e-8, "{g_mod} vs {g_ref}");
    assert!((l_mod / l_std - 1.0).abs() < 1e-4, "{l_mod} vs {l_std}");
    // ω = (n+1)/m: the same function up to the factor ((n+1)/m)², hence the same λ.
    let (l_w, _) = run(RegParam::WeightedGcv(GcvWeight::Fixed(
        (n + 1) as f64 / m as f64,
    )));
    assert!((l_w / l_mod - 1.0).abs() < 1e-6, "{l_w} vs {l_mod}");
    // Plain projected GCV: its own dense function, and a different (larger) λ.
    let l_one = dense.argmin((n + 1) as f64);
    let (l_gcv, g_gcv) = run(RegParam::Gcv);
    assert!((l_gcv / l_one - 1.0).abs() < 1e-4, "{l_gcv} vs {l_one}");
    assert!((g_gcv / dense.g(l_gcv, m as f64) - 1.0).abs() < 1e-8);
    assert!(l_gcv > 1.5 * l_std, "plain GCV {l_gcv} vs standard {l_std}");
}

/// For `m ≤ n` the cap `min(1, (n+1)/m)` of [`GcvWeight::AdaptiveConsistent`] is 1, so the run is
/// IR Tools' adaptive weighted GCV exactly; for `m > n` the weight is capped, and where every
/// stationarity weight exceeds the cap it is the fixed weight `(n+1)/m` from step 2 on.
#[test]
fn adaptive_consistent_weight_is_ir_tools_for_m_le_n_and_capped_otherwise() {
    let lambdas = |a: &Mat<f64>, b: &[f64], w: GcvWeight| -> Vec<Option<f64>> {
        hybrid(HybridLsqrOptions {
            reg_param: RegParam::WeightedGcv(w),
            gcv_stop: GcvStop::Off,
            max_iter: 25,
            ..Default::default()
        })
        .solve(&LinearProblem::new(a, b), &mut NoObserver)
        .unwrap()
        .info
        .history
        .iter()
        .map(|h| h.reg_param)
        .collect()
    };
    // Square (blur) and underdetermined (random 30 × 50) problems.
    let sq = blur(60, 0.01, 3);
    let wide = rand_mat(30, 50, 4);
    let b_wide = rand_vec(30, 5);
    for (a, b) in [(&sq.a, &sq.b), (&wide, &b_wide)] {
        assert_eq!(
            lambdas(a, b, GcvWeight::AdaptiveConsistent),
            lambdas(a, b, GcvWeight::Adaptive)
        );
    }
    // Overdetermined, well conditioned (random 400 × 20, cap 21/400).
    let a = rand_mat(400, 20, 6);
    let x: Vec<f64> = (0..20).map(|i| (i as f64 * 0.4).cos()).collect();
    let noise = rand_vec(400, 7);
    let b: Vec<f64> = apply(&a, &x)
        .iter()
        .zip(&noise)
        .map(|(v, e)| v + 0.05 * e)
        .collect();
    let capped = lambdas(&a, &b, GcvWeight::AdaptiveConsistent);
    let fixed = lambdas(&a, &b, GcvWeight::Fixed(21.0 / 400.0));
    let adaptive = lambdas(&a, &b, GcvWeight::Adaptive);
    assert_eq!(capped.len(), 25);
    // Equal up to the rounding of the mean of equal weights.
    for (k, (c, f)) in capped.iter().zip(&fixed).enumerate().skip(1) {
        let (c, f) = (c.unwrap(), f.unwrap());
        assert!((c / f - 1.0).abs() < 1e-6, "k = {}: {c} vs {f}", k + 1);
    }
    assert_ne!(capped, adaptive);
}

/// Safety on inconsistent data: Shepp–Logan at N = 128 reconstructed with the *nominal*
/// geometry (the first image step of self-calibration; 4 blocks, perturbations U(-0.25, 0.25)).
/// Modified GCV fits the model error and diverges (relative error about 1.9: a test that it
/// still does, so that this problem keeps showing the failure mode); the adaptive and the
/// capped adaptive weights stay near the best iterate (about 0.70; they give about 0.76 and
/// 0.77).
#[test]
fn weighted_gcv_does_not_diverge_on_inconsistent_data() {
    use tomocal::problem::TestProblemOptions;
    use tomocal::projector::SparseProjector;
    let tp = TestProblemOptions {
        n: 128,
        ..Default::default()
    }
    .build()
    .unwrap();
    let op = SparseProjector::build(tp.grid, &tp.nominal, Par::rayon(0)).unwrap();
    let problem = LinearProblem::new(&op, &tp.b).with_x_true(&tp.x_true);
    let err = |reg_param| {
        let r = hybrid(HybridLsqrOptions {
            reg_param,
            ..Default::default()
        })
        .solve(&problem, &mut NoObserver)
        .unwrap();
        (
            r.info.at_stop.rel_error.unwrap(),
            r.info.best.unwrap().rel_error.unwrap(),
        )
    };
    let (e_mod, best) = err(RegParam::ModifiedGcv);
    assert!(e_mod > 1.5, "modified GCV no longer diverges here: {e_mod}");
    for w in [GcvWeight::Adaptive, GcvWeight::AdaptiveConsistent] {
        let (e, _) = err(RegParam::WeightedGcv(w));
        assert!(e < 1.15 * best, "{w:?}: {e} vs best iterate {best}");
    }
}

/// The GCV stopping decision of a long hybrid LSQR run is a knife edge for the Golub-Kahan
/// recurrences without reorthogonalization: operators equal to rounding (matrix-free, CSR, CSR
/// with a stored transpose) lose orthogonality differently and stopped after 46, 41 and 54
/// iterations on this problem (docs/parameter-choice.md). With full reorthogonalization the basis
/// is what the operator says it is, and all three stop at the same iteration for the same reason.
#[test]
fn reorthogonalized_gcv_stop_does_not_depend_on_the_operator_storage() {
    use tomocal::bcd::FinerGrid;
    use tomocal::calibration::Family;
    use tomocal::problem::TestProblemOptions;
    use tomocal::projector::{Kernel, MatrixFreeProjector, SparseProjector};
    // per view at N = 64, seed 7, on the refinement's 2x grid with Joseph's kernel: more
    // unknowns than data, so GCV runs for dozens of iterations on a flat plateau
    let p = TestProblemOptions {
        seed: 7,
        ..Family::per_view(64, 0.5).options
    }
    .build()
    .unwrap();
    let grid = FinerGrid::default().grid_for(&p.grid).unwrap();
    let joseph = Kernel::Joseph;
    let mf = MatrixFreeProjector::new(grid, p.truth.clone())
        .unwrap()
        .with_kernel(joseph);
    let csr = SparseProjector::build_with_kernel(grid, &p.truth, joseph, Par::Seq).unwrap();
    let csr_t = csr.clone().with_transpose(Par::Seq).unwrap();
    let solver = HybridLsqr::new(HybridLsqrOptions {
        reorth: true,
        ..Default::default()
    })
    .unwrap();
    let solve = |a: &dyn LinearOperator| {
        let problem = LinearProblem::new(a, &p.b).with_par(Par::Seq);
        solver.solve(&problem, &mut NoObserver).unwrap()
    };
    let runs = [solve(&mf), solve(&csr), solve(&csr_t)];
    let first = &runs[0];
    assert!(first.info.iterations > 20, "{}", first.info.iterations);
    for run in &runs[1..] {
        assert_eq!(
            (run.info.iterations, run.info.stop),
            (first.info.iterations, first.info.stop)
        );
        let diff: f64 = run
            .x
            .iter()
            .zip(&first.x)
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<f64>()
            .sqrt();
        let norm = first.x.iter().map(|a| a * a).sum::<f64>().sqrt();
        assert!(diff < 1e-8 * norm, "images differ by {:.2e}", diff / norm);
    }
}
