//! Linear solvers, bounded nonlinear solvers, accelerators, and the small entry points around
//! them (norm estimate, dot test, gauge fit, test problems).

use crate::runner::{check, float, mostly, names, positive, size};
use proptest::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use tomocal::accel::{AccelMethod, AndersonOptions, CrossedSecantOptions, IronsTuckOptions};
use tomocal::geometry::ViewParams;
use tomocal::linear::{
    Cgls, CglsOptions, Fista, FistaOptions, GcvStop, GcvWeight, HybridLsqr, HybridLsqrOptions, Irn,
    IrnOptions, LinearMethod, LinearProblem, LinearSolver, Lsqr, LsqrOptions, Penalty, RegParam,
};
use tomocal::linop::{norm_estimate, AdjointCheck, LinearOperator};
use tomocal::nonlinear::{
    BoundedLeastSquares, FiniteDifference, ImplicitFiltering, ImplicitFilteringOptions, Residuals,
    TrustRegionReflective, TrustRegionReflectiveOptions,
};
use tomocal::observe::NoObserver;
use tomocal::problem::{PhantomChoice, TestProblemOptions};
use tomocal::{Bounds, Error, Par};

// ---------------------------------------------------------------------------------------------
// linear solvers

/// A small dense problem: `A` (`m x n`, entries in [-2, 2] with some exact zeros) and a
/// consistent right-hand side with a little noise.
fn dense_problem() -> impl Strategy<Value = (faer::Mat<f64>, Vec<f64>)> {
    (1usize..7, 1usize..7).prop_flat_map(|(m, n)| {
        let entry = prop_oneof![4 => -2.0f64..2.0, 1 => Just(0.0)];
        (
            prop::collection::vec(entry, m * n),
            prop::collection::vec(-1.0f64..1.0, n),
            prop::collection::vec(-0.01f64..0.01, m),
        )
            .prop_map(move |(a, x, e)| {
                let a = faer::Mat::from_fn(m, n, |i, j| a[i * n + j]);
                let mut b = vec![0.0; m];
                a.apply(&x, &mut b, Par::Seq);
                b.iter_mut().zip(&e).for_each(|(b, e)| *b += e);
                (a, b)
            })
    })
}

/// An option value that breaks one option (its name is what the error must say).
#[derive(Debug, Clone)]
enum Break {
    None,
    MaxIter,
    Tol(f64),
    Noise(f64),
    Eta(f64),
    Lambda(f64),
    Weight(f64),
}

fn breaker() -> impl Strategy<Value = Break> {
    let bad = prop_oneof![
        Just(f64::NAN),
        Just(-1.0),
        Just(f64::INFINITY),
        Just(-f64::MAX)
    ];
    prop_oneof![
        6 => Just(Break::None),
        1 => Just(Break::MaxIter),
        1 => bad.clone().prop_map(Break::Tol),
        1 => prop_oneof![Just(0.0), Just(1.0), Just(f64::NAN), Just(-0.5)].prop_map(Break::Noise),
        1 => prop_oneof![Just(0.5), Just(f64::NAN), Just(f64::INFINITY)].prop_map(Break::Eta),
        1 => bad.clone().prop_map(Break::Lambda),
        1 => prop_oneof![Just(0.0), Just(1.5), Just(f64::NAN)].prop_map(Break::Weight),
    ]
}

fn reg_param() -> impl Strategy<Value = RegParam> {
    prop_oneof![
        (0.0f64..5.0).prop_map(RegParam::Fixed),
        Just(RegParam::Gcv),
        Just(RegParam::ModifiedGcv),
        Just(RegParam::WeightedGcv(GcvWeight::Adaptive)),
        Just(RegParam::WeightedGcv(GcvWeight::AdaptiveConsistent)),
        (0.05f64..=1.0).prop_map(|w| RegParam::WeightedGcv(GcvWeight::Fixed(w))),
        (0.001f64..0.9, 1.0f64..2.0)
            .prop_map(|(noise_level, eta)| RegParam::Discrepancy { noise_level, eta }),
    ]
}

/// A solver with valid options, then one option broken by `brk` where it applies; returns the
/// solver and the name of the broken option.
fn solver(
    kind: usize,
    max_iter: usize,
    flags: (bool, bool),
    tol: f64,
    reg: RegParam,
    brk: &Break,
) -> (LinearMethod, Option<&'static str>) {
    let (reorth, no_stop) = flags;
    let noise = kind.is_multiple_of(2).then_some(0.05);
    match kind {
        0 | 1 => {
            let mut o = LsqrOptions {
                max_iter,
                reorth,
                res_tol: tol,
                noise_level: noise,
                ..Default::default()
            };
            let broken = match *brk {
                Break::MaxIter => {
                    o.max_iter = 0;
                    Some("max_iter")
                }
                Break::Tol(v) => {
                    o.ne_tol = v;
                    Some("ne_tol")
                }
                Break::Noise(v) => {
                    o.noise_level = Some(v);
                    Some("noise_level")
                }
                Break::Eta(v) => {
                    o.noise_level = Some(0.1);
                    o.eta = v;
                    Some("eta")
                }
                _ => None,
            };
            if kind == 0 {
                (LinearMethod::Lsqr(Lsqr { options: o }), broken)
            } else {
                let c = CglsOptions {
                    max_iter: o.max_iter,
                    reorth,
                    res_tol: o.res_tol,
                    ne_tol: o.ne_tol,
                    noise_level: o.noise_level,
                    eta: o.eta,
                };
                (LinearMethod::Cgls(Cgls { options: c }), broken)
            }
        }
        2 | 3 => {
            let mut o = HybridLsqrOptions {
                max_iter,
                reg_param: reg,
                reorth,
                no_stop: no_stop && kind == 2,
                ..Default::default()
            };
            if kind == 3 {
                o.gcv_stop = GcvStop::ResidualFlat;
            }
            let broken = match *brk {
                Break::MaxIter => {
                    o.max_iter = 0;
                    Some("max_iter")
                }
                Break::Tol(v) => {
                    o.gcv_flat_tol = v;
                    Some("gcv_flat_tol")
                }
                Break::Lambda(v) => {
                    o.reg_param = RegParam::Fixed(v);
                    Some("reg_param")
                }
                Break::Weight(v) => {
                    o.reg_param = RegParam::WeightedGcv(GcvWeight::Fixed(v));
                    Some("reg_param")
                }
                Break::Noise(v) => {
                    o.reg_param = RegParam::Discrepancy {
                        noise_level: v,
                        eta: 1.01,
                    };
                    Some("noise_level")
                }
                Break::Eta(v) => {
                    o.reg_param = RegParam::Discrepancy {
                        noise_level: 0.1,
                        eta: v,
                    };
                    Some("eta")
                }
                Break::None => None,
            };
            (LinearMethod::HybridLsqr(HybridLsqr { options: o }), broken)
        }
        4 => {
            let mut o = IrnOptions {
                max_total_iter: max_iter.min(200),
                ..Default::default()
            };
            o.inner.reg_param = reg;
            let broken = match *brk {
                Break::MaxIter => {
                    o.max_cycles = 0;
                    Some("max_cycles")
                }
                Break::Tol(v) => {
                    o.stab_tol = v;
                    Some("stab_tol")
                }
                Break::Lambda(v) => {
                    o.threshold = v;
                    Some("threshold")
                }
                _ => None,
            };
            (LinearMethod::Irn(Irn { options: o }), broken)
        }
        _ => {
            let penalty = match (tol * 1000.0) as usize % 3 {
                0 => Penalty::None,
                1 => Penalty::Tikhonov(tol),
                _ => Penalty::L1(tol),
            };
            let mut o = FistaOptions {
                max_iter,
                penalty,
                x_min: if reorth { f64::NEG_INFINITY } else { -0.5 },
                ..Default::default()
            };
            let broken = match *brk {
                Break::MaxIter => {
                    o.max_iter = 0;
                    Some("max_iter")
                }
                Break::Tol(v) => {
                    o.rel_change_tol = v;
                    Some("rel_change_tol")
                }
                Break::Lambda(v) => {
                    o.penalty = Penalty::L1(v);
                    Some("penalty")
                }
                Break::Weight(v) if v.is_nan() => {
                    o.x_min = v;
                    Some("x_min")
                }
                Break::Eta(v) => {
                    o.step = Some(v * 0.0 - 1.0);
                    Some("step")
                }
                _ => None,
            };
            (LinearMethod::Fista(Fista { options: o }), broken)
        }
    }
}

#[test]
pub(crate) fn linear_solvers() {
    let case = (
        dense_problem(),
        0usize..6,
        1usize..40,
        (any::<bool>(), any::<bool>()),
        0.0f64..0.3,
        reg_param(),
        breaker(),
        any::<bool>(),
    );
    check(
        "LinearSolver::solve",
        20_000,
        case,
        |((a, b), kind, max_iter, flags, tol, reg, brk, par)| {
            let (method, broken) = solver(kind, max_iter, flags, tol, reg, &brk);
            let p = LinearProblem::new(&a, &b).with_par(if par { Par::rayon(0) } else { Par::Seq });
            match method.solve(&p, &mut NoObserver) {
                Ok(r) => {
                    prop_assert!(
                        broken.is_none(),
                        "{} accepted a broken `{}`",
                        method.name(),
                        broken.unwrap_or("")
                    );
                    prop_assert_eq!(r.x.len(), a.ncols());
                    prop_assert!(r.x.iter().all(|v| v.is_finite()));
                    prop_assert_eq!(r.info.history.len(), r.info.iterations);
                    let mut ax = vec![0.0; a.nrows()];
                    a.apply(&r.x, &mut ax, Par::Seq);
                    let res: f64 = ax
                        .iter()
                        .zip(&b)
                        .map(|(u, v)| (u - v).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    let bn: f64 = b.iter().map(|v| v * v).sum::<f64>().sqrt();
                    if let LinearMethod::Fista(f) = &method {
                        let o = &f.options;
                        prop_assert!(r.x.iter().all(|&v| v >= o.x_min && v <= o.x_max));
                    } else {
                        // Krylov iterates from zero (Tikhonov-regularized or not) never fit worse
                        // than zero does
                        prop_assert!(
                            res <= bn * (1.0 + 1e-8) + 1e-300,
                            "residual {res} > ||b|| {bn}"
                        );
                    }
                }
                Err(e) => match broken {
                    Some(name) => {
                        prop_assert!(matches!(e, Error::InvalidOption { .. }), "{e}");
                        names(&e, &[name])?;
                    }
                    None => prop_assert!(false, "{} refused valid input: {e}", method.name()),
                },
            }
            Ok(())
        },
    );
}

#[test]
pub(crate) fn linear_problems_with_bad_vectors() {
    let v =
        |n: usize| prop::collection::vec(prop_oneof![6 => -1.0f64..1.0, 1 => float()], n..n + 2);
    let case = (
        dense_problem(),
        0usize..6,
        v(1),
        prop::option::of(v(1)),
        prop::option::of(v(1)),
    );
    check(
        "LinearProblem::validate",
        10_000,
        case,
        |((a, _), kind, mut b, x0, xt)| {
            let (m, n) = (a.nrows(), a.ncols());
            b.resize(b.len().min(m + 1).max(m.saturating_sub(1)), 0.5);
            let x0 = x0.map(|mut x| {
                x.resize(x.len().min(n + 1).max(n.saturating_sub(1)), 0.1);
                x
            });
            let xt = xt.map(|mut x| {
                x.resize(x.len().min(n + 1).max(n.saturating_sub(1)), 0.2);
                x
            });
            let mut p = LinearProblem::new(&a, &b);
            if let Some(x) = &x0 {
                p = p.with_x0(x);
            }
            if let Some(x) = &xt {
                p = p.with_x_true(x);
            }
            let ok_vec = |v: &[f64], len: usize| {
                v.len() == len
                    && v.iter().all(|x| x.is_finite())
                    && tomocal::linop::dot(v, v).is_finite()
            };
            let valid = ok_vec(&b, m)
                && x0.as_ref().is_none_or(|x| ok_vec(x, n))
                && xt.as_ref().is_none_or(|x| ok_vec(x, n));
            let (method, _) = solver(kind, 10, (false, false), 0.0, RegParam::Gcv, &Break::None);
            match method.solve(&p, &mut NoObserver) {
                Ok(r) => {
                    prop_assert!(valid);
                    prop_assert!(r.x.iter().all(|v| v.is_finite()));
                }
                Err(e) => {
                    prop_assert!(!valid, "{e}");
                    names(&e, &["b", "x0", "x_true"])?;
                }
            }
            Ok(())
        },
    );
}

/// An operator that misbehaves: a NaN after `nan_after` products, a wrong adjoint (`2 A^T`), or
/// a column count no memory holds.
struct Faulty {
    a: faer::Mat<f64>,
    nan_after: usize,
    adjoint_scale: f64,
    claimed_cols: Option<usize>,
    calls: AtomicUsize,
}

impl LinearOperator for Faulty {
    fn nrows(&self) -> usize {
        self.a.nrows()
    }
    fn ncols(&self) -> usize {
        self.claimed_cols.unwrap_or(self.a.ncols())
    }
    fn apply(&self, x: &[f64], out: &mut [f64], par: Par) {
        self.a.apply(&x[..self.a.ncols()], out, par);
        if self.calls.fetch_add(1, Ordering::SeqCst) >= self.nan_after {
            out[0] = f64::NAN;
        }
    }
    fn apply_adjoint(&self, y: &[f64], out: &mut [f64], par: Par) {
        self.a.apply_adjoint(y, &mut out[..self.a.ncols()], par);
        out.iter_mut().for_each(|v| *v *= self.adjoint_scale);
    }
}

#[test]
pub(crate) fn misbehaving_operators_are_reported() {
    let fault = prop_oneof![
        (0usize..30).prop_map(|k| (k, 1.0, None)),
        prop_oneof![Just(2.0), Just(-1.0), Just(0.0), Just(1.0 + 1e-6)].prop_map(|s| (
            usize::MAX,
            s,
            None
        )),
        prop_oneof![Just(1usize << 46), Just(1usize << 60), Just(usize::MAX)].prop_map(|c| (
            usize::MAX,
            1.0,
            Some(c)
        )),
    ];
    let case = (dense_problem(), 0usize..6, fault, any::<bool>());
    check(
        "misbehaving operators",
        10_000,
        case,
        |((a, b), kind, (nan_after, scale, cols), dot_test)| {
            let zero = (0..a.nrows()).all(|i| (0..a.ncols()).all(|j| a[(i, j)] == 0.0));
            let op = Faulty {
                a,
                nan_after,
                adjoint_scale: scale,
                claimed_cols: cols,
                calls: AtomicUsize::new(0),
            };
            let mut p = LinearProblem::new(&op, &b);
            if dot_test {
                p = p.with_adjoint_check(AdjointCheck::default());
            }
            let (method, _) = solver(kind, 30, (false, false), 0.0, RegParam::Gcv, &Break::None);
            let r = method.solve(&p, &mut NoObserver);
            if cols.is_some() {
                // the buffers of 2^46 columns cannot exist: an error, not an abort
                prop_assert!(
                    matches!(r, Err(Error::Allocation { .. } | Error::SizeLimit { .. })),
                    "{r:?}"
                );
            } else if dot_test && scale != 1.0 && !zero {
                prop_assert!(matches!(r, Err(Error::AdjointMismatch { .. })), "{r:?}");
            } else if let Ok(res) = &r {
                // a NaN product ends in an error unless the run was over before it
                prop_assert!(res.x.iter().all(|v| v.is_finite()));
                prop_assert!(
                    op.calls.load(Ordering::SeqCst) <= nan_after || nan_after == usize::MAX
                );
            }
            Ok(())
        },
    );
}

#[test]
pub(crate) fn iteration_caps_of_any_size() {
    // caps up to usize::MAX allocate nothing in proportion: a stopping rule ends each run
    let cap = prop_oneof![
        Just(usize::MAX),
        Just(1usize << 40),
        Just(1usize << 62),
        1000usize..100_000
    ];
    let case = (dense_problem(), 0usize..4, cap, any::<bool>());
    check(
        "iteration caps",
        1_500,
        case,
        |((a, b), kind, cap, reorth)| {
            let solver: LinearMethod = match kind {
                0 => LinearMethod::Lsqr(Lsqr {
                    options: LsqrOptions {
                        max_iter: cap,
                        reorth,
                        res_tol: 0.5,
                        ne_tol: 1e-3,
                        ..Default::default()
                    },
                }),
                1 => LinearMethod::Cgls(Cgls {
                    options: CglsOptions {
                        max_iter: cap,
                        reorth,
                        res_tol: 0.5,
                        ne_tol: 1e-3,
                        ..Default::default()
                    },
                }),
                2 => LinearMethod::HybridLsqr(HybridLsqr {
                    options: HybridLsqrOptions {
                        max_iter: cap,
                        reorth,
                        reg_param: RegParam::Discrepancy {
                            noise_level: 0.5,
                            eta: 1.0,
                        },
                        ..Default::default()
                    },
                }),
                _ => LinearMethod::Fista(Fista {
                    options: FistaOptions {
                        max_iter: cap,
                        rel_change_tol: 0.05,
                        x_min: f64::NEG_INFINITY,
                        ..Default::default()
                    },
                }),
            };
            let r = solver.solve(&LinearProblem::new(&a, &b), &mut NoObserver);
            let r = r.map_err(|e| TestCaseError::fail(e.to_string()))?;
            prop_assert!(
                r.info.iterations < 10_000,
                "{} iterations",
                r.info.iterations
            );
            Ok(())
        },
    );
    let est = norm_estimate(
        &faer::Mat::<f64>::identity(3, 3),
        usize::MAX,
        1e-12,
        Par::Seq,
    )
    .unwrap();
    assert!((est.norm - 1.0).abs() < 1e-12);
}

#[test]
pub(crate) fn norm_estimates_and_dot_tests() {
    check(
        "norm_estimate",
        2_000,
        (dense_problem(), size(), float()),
        |((a, _), iters, tol)| {
            let iters = iters.min(200).max(if iters == 0 { 0 } else { 1 });
            match norm_estimate(&a, iters, tol, Par::Seq) {
                Ok(e) => {
                    prop_assert!(iters >= 1 && positive(tol));
                    let s = a.singular_values().unwrap();
                    prop_assert!(e.norm <= s[0] * (1.0 + 1e-9) + 1e-300 && e.norm.is_finite());
                }
                Err(e) => {
                    prop_assert!(iters == 0 || !positive(tol), "{e}");
                    names(&e, &["max_iter", "tol"])?;
                }
            }
            Ok(())
        },
    );
    check(
        "AdjointCheck::run",
        2_000,
        (dense_problem(), float(), 0usize..4, any::<u64>()),
        |((a, _), tol, trials, seed)| {
            let c = AdjointCheck { tol, trials, seed };
            match c.run("A", &a, Par::Seq) {
                Ok(d) => prop_assert!(positive(tol) && trials >= 1 && d <= tol),
                Err(Error::AdjointMismatch { defect, .. }) => prop_assert!(defect > tol),
                Err(e) => {
                    prop_assert!(!positive(tol) || trials == 0, "{e}");
                    names(&e, &["tol", "trials"])?;
                }
            }
            Ok(())
        },
    );
}

// ---------------------------------------------------------------------------------------------
// bounded nonlinear least squares

/// `F(p) = A p - c`, recording every point it is evaluated at that is outside the box.
struct Affine {
    a: Vec<Vec<f64>>,
    c: Vec<f64>,
    bounds: Bounds,
    outside: Mutex<Vec<Vec<f64>>>,
    kink: bool,
}

impl Residuals for Affine {
    fn dims(&self) -> (usize, usize) {
        (self.a[0].len(), self.a.len())
    }
    fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
        if !self.bounds.contains(p) {
            self.outside.lock().unwrap().push(p.to_vec());
        }
        for (ri, (row, ci)) in r.iter_mut().zip(self.a.iter().zip(&self.c)) {
            let lin: f64 = row.iter().zip(p).map(|(a, x)| a * x).sum::<f64>() - ci;
            *ri = if self.kink {
                lin.abs().sqrt() * lin.signum()
            } else {
                lin
            };
        }
        Ok(())
    }
}

fn bound_pair() -> impl Strategy<Value = (f64, f64)> {
    let centre =
        prop_oneof![6 => -10.0f64..10.0, 1 => Just(1e300), 1 => Just(-1e300), 1 => Just(0.0)];
    let width = prop_oneof![
        Just(0.0),
        Just(1e-300),
        Just(5e-324),
        Just(1e-10),
        0.01f64..20.0,
        Just(1e10),
        Just(1e300)
    ];
    (centre, width).prop_map(|(c, w): (f64, f64)| {
        let lo = c - w / 2.0;
        let hi = (c + w / 2.0).max(lo);
        (lo, hi)
    })
}

#[test]
pub(crate) fn bounded_least_squares() {
    let case = (1usize..4, 1usize..5).prop_flat_map(|(n, m)| {
        (
            prop::collection::vec(prop::collection::vec(-3.0f64..3.0, n), m),
            prop::collection::vec(-5.0f64..5.0, m),
            prop::collection::vec(bound_pair(), n),
            prop::collection::vec(prop_oneof![6 => -20.0f64..20.0, 1 => float()], n),
            0usize..2,
            any::<bool>(),
            0usize..4,
        )
    });
    check(
        "BoundedLeastSquares::minimize",
        20_000,
        case,
        |(a, c, bounds, p0, kind, kink, opt)| {
            let (lo, hi): (Vec<f64>, Vec<f64>) = bounds.into_iter().unzip();
            let Ok(b) = Bounds::new(lo, hi) else {
                return Ok(()); // an overflowing width (covered by the bounds property)
            };
            let f = Affine {
                a,
                c,
                bounds: b.clone(),
                outside: Mutex::new(Vec::new()),
                kink,
            };
            let solver: Box<dyn BoundedLeastSquares> = match (kind, opt) {
                (0, 0) => Box::new(ImplicitFiltering::default()),
                (0, 1) => Box::new(ImplicitFiltering::new(
                    ImplicitFilteringOptions::default().with_budget(40),
                )),
                (0, _) => Box::new(ImplicitFiltering::new(
                    ImplicitFilteringOptions::default().with_scales(0, 52),
                )),
                (_, 0) => Box::new(TrustRegionReflective::default()),
                (_, 1) => Box::new(TrustRegionReflective::new(
                    TrustRegionReflectiveOptions::default()
                        .with_differences(FiniteDifference::Central, None),
                )),
                _ => Box::new(TrustRegionReflective::new(
                    TrustRegionReflectiveOptions::default().with_tolerances(0.0, 0.0, 1e-12),
                )),
            };
            let r = solver.minimize(&f, &p0, &b);
            prop_assert!(
                f.outside.lock().unwrap().is_empty(),
                "{} evaluated outside the box: {:?}",
                solver.name(),
                f.outside.lock().unwrap()
            );
            let finite_p0 = p0.iter().all(|v| v.is_finite());
            match r {
                Ok(res) => {
                    prop_assert!(finite_p0);
                    prop_assert!(b.contains(&res.p), "{:?} outside", res.p);
                    let mut rr = vec![0.0; f.c.len()];
                    f.eval(&res.p, &mut rr).unwrap();
                    let cost = 0.5 * rr.iter().map(|v| v * v).sum::<f64>();
                    prop_assert!(
                        (cost - res.cost).abs() <= 1e-9 * cost.max(1e-300) + 1e-300,
                        "{cost} vs {}",
                        res.cost
                    );
                    let mut start = p0.clone();
                    b.project(&mut start);
                    f.eval(&start, &mut rr).unwrap();
                    let cost0 = 0.5 * rr.iter().map(|v| v * v).sum::<f64>();
                    prop_assert!(
                        res.cost <= cost0 * (1.0 + 1e-12) + 1e-300,
                        "{} ended above its start: {} > {cost0} at {:?} from {start:?} in {b:?}",
                        solver.name(),
                        res.cost,
                        res.p
                    );
                }
                Err(Error::NonFinite { what, .. }) if !finite_p0 => {
                    prop_assert!(what.contains("p0"))
                }
                // residuals near 1e300 overflow the cost: an error saying so
                Err(Error::NonFinite { what, .. }) => {
                    prop_assert!(what.contains("overflow"), "{what}")
                }
                Err(e) => prop_assert!(false, "{e}"),
            }
            Ok(())
        },
    );
    let f = Affine {
        a: vec![vec![1.0]],
        c: vec![0.0],
        bounds: Bounds::new(vec![0.0], vec![1.0]).unwrap(),
        outside: Mutex::new(vec![]),
        kink: false,
    };
    let bad_dims = ImplicitFiltering::default().minimize(
        &f,
        &[0.0, 1.0],
        &Bounds::new(vec![0.0], vec![1.0]).unwrap(),
    );
    assert!(matches!(bad_dims, Err(Error::DimensionMismatch { .. })));
}

#[test]
pub(crate) fn nonlinear_options() {
    let case = (
        size(),
        0u32..60,
        0u32..60,
        size(),
        float(),
        float(),
        float(),
    );
    check(
        "ImplicitFilteringOptions::validate",
        3_000,
        case,
        |(budget, start, depth, iters, armijo, termtol, step_cap)| {
            let o = ImplicitFilteringOptions {
                budget,
                scale_start: start,
                scale_depth: depth,
                max_iter: iters,
                armijo_reduction: armijo,
                termtol,
                step_cap,
                ..Default::default()
            };
            let ok = budget >= 1
                && start <= depth
                && depth <= 52
                && iters >= 1
                && armijo > 0.0
                && armijo < 1.0
                && termtol >= 0.0
                && termtol.is_finite()
                && positive(step_cap);
            prop_assert_eq!(o.validate().is_ok(), ok);
            Ok(())
        },
    );
    let case = (
        float(),
        float(),
        float(),
        prop::option::of(size()),
        prop::option::of(float()),
    );
    check(
        "TrustRegionReflectiveOptions::validate",
        3_000,
        case,
        |(ftol, xtol, gtol, evals, step)| {
            let o = TrustRegionReflectiveOptions {
                ftol,
                xtol,
                gtol,
                max_evaluations: evals,
                rel_step: step,
                ..Default::default()
            };
            let unit = |v: f64| (0.0..1.0).contains(&v);
            let ok = unit(ftol)
                && unit(xtol)
                && unit(gtol)
                && [ftol, xtol, gtol].iter().any(|&v| v >= f64::EPSILON)
                && evals != Some(0)
                && step.is_none_or(positive);
            prop_assert_eq!(o.validate().is_ok(), ok);
            Ok(())
        },
    );
}

// ---------------------------------------------------------------------------------------------
// fixed-point accelerators

fn accel_method() -> impl Strategy<Value = AccelMethod> {
    prop_oneof![
        Just(AccelMethod::None),
        (
            size(),
            mostly(2.0..1e8),
            mostly(0.1..1.0),
            prop::option::of(mostly(0.5..10.0))
        )
            .prop_map(|(depth, drop_tol, damping, safeguard)| {
                AccelMethod::Anderson(AndersonOptions {
                    depth: depth.min(2000),
                    drop_tol,
                    damping,
                    safeguard,
                })
            }),
        mostly(0.0..0.5)
            .prop_map(|t| AccelMethod::CrossedSecant(CrossedSecantOptions { denominator_tol: t })),
        mostly(0.0..0.5)
            .prop_map(|t| AccelMethod::IronsTuck(IronsTuckOptions { denominator_tol: t })),
    ]
}

#[test]
pub(crate) fn accelerators() {
    let case = (
        accel_method(),
        1usize..6,
        prop::collection::vec(-0.9f64..0.9, 6),
        prop::option::of(1usize..12),
        1usize..10,
    );
    check(
        "FixedPointAccelerator::step",
        10_000,
        case,
        |(method, n, rates, nan_at, save_at)| {
            let mut acc = match method.build() {
                Ok(a) => a,
                Err(e) => {
                    prop_assert!(matches!(e, Error::InvalidOption { .. }), "{e}");
                    return Ok(());
                }
            };
            // g(x)_i = rate_i x_i + 1 (+ a NaN at evaluation `nan_at`): contractive, fixed point
            // 1 / (1 - rate_i)
            let evals = AtomicUsize::new(0);
            let mut g = |x: &[f64], out: &mut [f64]| {
                let k = evals.fetch_add(1, Ordering::SeqCst) + 1;
                for (i, (o, v)) in out.iter_mut().zip(x).enumerate() {
                    *o = rates[i] * v + 1.0;
                }
                if Some(k) == nan_at {
                    out[0] = f64::NAN;
                }
                Ok(())
            };
            let mut x = vec![0.0; n];
            let mut saved = None;
            for step in 1..=12 {
                if step == save_at {
                    saved = Some((
                        acc.memory().expect("built-in accelerators save memory"),
                        x.clone(),
                    ));
                }
                match acc.step(&mut g, &x) {
                    Ok(s) => {
                        prop_assert!(s.x.iter().all(|v| v.is_finite()));
                        x = s.x;
                    }
                    Err(e) => {
                        prop_assert!(nan_at.is_some(), "{e}");
                        prop_assert!(matches!(e, Error::NonFinite { .. }), "{e}");
                        return Ok(());
                    }
                }
            }
            prop_assert!(nan_at.is_none_or(|k| k > evals.load(Ordering::SeqCst)));
            // memory restored into a fresh accelerator continues identically
            if let Some((memory, x_saved)) = saved {
                let mut fresh = method.build().unwrap();
                fresh
                    .restore(&memory)
                    .map_err(|e| TestCaseError::fail(e.to_string()))?;
                let mut twin = method.build().unwrap();
                twin.restore(&memory).unwrap();
                let mut h = |x: &[f64], out: &mut [f64]| {
                    out.iter_mut()
                        .zip(x)
                        .enumerate()
                        .for_each(|(i, (o, v))| *o = rates[i] * v + 1.0);
                    Ok(())
                };
                let a = fresh.step(&mut h, &x_saved).unwrap().x;
                let b = twin.step(&mut h, &x_saved).unwrap().x;
                prop_assert_eq!(a, b);
            }
            Ok(())
        },
    );
}

// ---------------------------------------------------------------------------------------------
// gauge fit and test problems

#[test]
pub(crate) fn gauge_fits() {
    let views = || prop::collection::vec((mostly(-7.0..7.0), mostly(1.0..100.0)), 0..6);
    check("gauge_fit", 3_000, (views(), views()), |(r, e)| {
        let to = |v: &[(f64, f64)]| {
            v.iter()
                .map(|&(a, d)| ViewParams::new(a, d))
                .collect::<Vec<_>>()
        };
        match tomocal::calibration::gauge_fit(&to(&r), &to(&e)) {
            Ok(fit) => {
                prop_assert!(!r.is_empty() && r.len() == e.len());
                prop_assert!(fit.scale.is_finite() && fit.rotation.is_finite());
            }
            Err(err) => {
                let finite = r
                    .iter()
                    .chain(&e)
                    .all(|&(a, d)| a.is_finite() && d.is_finite());
                let zero_ref = r.iter().all(|&(_, d)| d == 0.0);
                // or a scale that overflows (estimates near f64::MAX), which the error says
                let overflow = err.to_string().contains("gauge fit");
                prop_assert!(
                    r.is_empty() || r.len() != e.len() || !finite || zero_ref || overflow,
                    "{err}"
                );
            }
        }
        Ok(())
    });
}

#[derive(Debug, Clone)]
enum ProblemEdit {
    None,
    N(usize),
    Distance(f64),
    Blocks(usize),
    Noise(f64),
    Perturbation(f64),
    Bound(f64),
    Angles(Vec<f64>),
    Image(usize, f64),
}

#[test]
pub(crate) fn test_problems() {
    let edit = prop_oneof![
        4 => Just(ProblemEdit::None),
        1 => size().prop_map(ProblemEdit::N),
        1 => float().prop_map(ProblemEdit::Distance),
        1 => size().prop_map(ProblemEdit::Blocks),
        1 => float().prop_map(ProblemEdit::Noise),
        1 => float().prop_map(ProblemEdit::Perturbation),
        1 => float().prop_map(ProblemEdit::Bound),
        1 => prop::collection::vec(float(), 0..4).prop_map(ProblemEdit::Angles),
        1 => (0usize..80, float()).prop_map(|(k, v)| ProblemEdit::Image(k, v)),
    ];
    check(
        "TestProblemOptions::build",
        1_500,
        (edit, any::<u64>()),
        |(edit, seed)| {
            let mut o = TestProblemOptions {
                n: 8,
                angles_deg: (0..12).map(|k| 30.0 * k as f64).collect(),
                n_blocks: 3,
                seed,
                ..Default::default()
            };
            let mut option = "";
            match &edit {
                ProblemEdit::None => {}
                ProblemEdit::N(n) => {
                    o.n = (*n).min(1 << 30);
                    option = "n";
                }
                ProblemEdit::Distance(d) => {
                    o.distance = *d;
                    option = "distance";
                }
                ProblemEdit::Blocks(b) => {
                    o.n_blocks = *b;
                    option = "n_blocks";
                }
                ProblemEdit::Noise(v) => {
                    o.noise_level = *v;
                    option = "noise_level";
                }
                ProblemEdit::Perturbation(v) => {
                    o.angle_perturbation_deg = *v;
                    option = "angle_perturbation_deg";
                }
                ProblemEdit::Bound(v) => {
                    o.distance_bound = *v;
                    option = "distance_bound";
                }
                ProblemEdit::Angles(a) => {
                    o.angles_deg = a.clone();
                    o.n_blocks = a.len().max(1);
                    option = "angles_deg";
                }
                ProblemEdit::Image(k, v) => {
                    let mut img = vec![0.5; *k];
                    if let Some(x) = img.first_mut() {
                        *x = *v;
                    }
                    o.phantom = PhantomChoice::Image(img);
                    option = "phantom image";
                }
            }
            // large images are legitimate but slow: a test problem's size is the caller's choice
            if o.n > 64 && o.n <= tomocal::limits::MAX_GRID_SIDE {
                return Ok(());
            }
            match o.build() {
                Ok(p) => {
                    prop_assert_eq!(p.b.len(), p.nominal.data_len());
                    prop_assert!(p.b.iter().all(|v| v.is_finite()));
                    let ratio = p.noise_norm() / tomocal::linop::norm2(&p.b_exact).max(1e-300);
                    prop_assert!(
                        (ratio - o.noise_level).abs() < 1e-9 || p.b_exact.iter().all(|v| *v == 0.0)
                    );
                }
                Err(e) => {
                    prop_assert!(!matches!(edit, ProblemEdit::None), "{e}");
                    // the option is named, or a geometry that its value made impossible
                    prop_assert!(
                        e.to_string().contains(option)
                            || matches!(
                                e,
                                Error::InvalidGeometry { .. }
                                    | Error::NonFinite { .. }
                                    | Error::DimensionMismatch { .. }
                            ),
                        "{e} does not name `{option}`"
                    );
                }
            }
            Ok(())
        },
    );
}
