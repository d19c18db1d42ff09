//! Tests of the bounded nonlinear least-squares solvers (`tomocal::nonlinear`).
//!
//! Oracles: SciPy `least_squares(method='trf')` results (script `tests/data/nonlinear_scipy_refs.py`),
//! the known minimisers of the Moré–Garbow–Hillstrom (1981) problems, central differences
//! (`check_jacobian`) and a closed-form CT-like projection with a known true offset.

use std::sync::Mutex;

use faer::MatMut;
use proptest::prelude::*;
use tomocal::nonlinear::{
    check_jacobian, finite_difference_jacobian, BoundedLeastSquares, Criterion, FiniteDifference,
    ImplicitFiltering, ImplicitFilteringOptions, NlsStop, Residuals, TrustRegionReflective,
    TrustRegionReflectiveOptions,
};
use tomocal::{Bounds, Error};

#[path = "data/nonlinear_fan_standin.rs"]
mod standin;
use standin::FanStandIn;

// ---------------------------------------------------------------------------------------------
// Test problems (Moré, Garbow and Hillstrom 1981) with analytic Jacobians.

type EvalFn = fn(&[f64], &mut [f64]);
type JacFn = fn(&[f64], &mut MatMut<'_, f64>);

struct Mgh {
    n: usize,
    m: usize,
    f: EvalFn,
    j: JacFn,
}

impl Residuals for Mgh {
    fn dims(&self) -> (usize, usize) {
        (self.n, self.m)
    }
    fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
        (self.f)(p, r);
        Ok(())
    }
    fn jacobian(&self, p: &[f64], mut jac: MatMut<'_, f64>) -> Option<tomocal::Result<()>> {
        (self.j)(p, &mut jac);
        Some(Ok(()))
    }
}

/// Hides the analytic Jacobian (forces finite differences).
struct NoJac<'a>(&'a dyn Residuals);
impl Residuals for NoJac<'_> {
    fn dims(&self) -> (usize, usize) {
        self.0.dims()
    }
    fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
        self.0.eval(p, r)
    }
}

fn rosenbrock() -> Mgh {
    Mgh {
        n: 2,
        m: 2,
        f: |x, r| {
            r[0] = 10.0 * (x[1] - x[0] * x[0]);
            r[1] = 1.0 - x[0];
        },
        j: |x, j| {
            j[(0, 0)] = -20.0 * x[0];
            j[(0, 1)] = 10.0;
            j[(1, 0)] = -1.0;
            j[(1, 1)] = 0.0;
        },
    }
}

fn powell() -> Mgh {
    Mgh {
        n: 4,
        m: 4,
        f: |x, r| {
            r[0] = x[0] + 10.0 * x[1];
            r[1] = 5f64.sqrt() * (x[2] - x[3]);
            r[2] = (x[1] - 2.0 * x[2]).powi(2);
            r[3] = 10f64.sqrt() * (x[0] - x[3]).powi(2);
        },
        j: |x, j| {
            let (s5, s10) = (5f64.sqrt(), 10f64.sqrt());
            let a = 2.0 * (x[1] - 2.0 * x[2]);
            let b = 2.0 * s10 * (x[0] - x[3]);
            let rows = [
                [1.0, 10.0, 0.0, 0.0],
                [0.0, 0.0, s5, -s5],
                [0.0, a, -2.0 * a, 0.0],
                [b, 0.0, 0.0, -b],
            ];
            for (i, row) in rows.iter().enumerate() {
                for (k, v) in row.iter().enumerate() {
                    j[(i, k)] = *v;
                }
            }
        },
    }
}

fn freudenstein_roth() -> Mgh {
    Mgh {
        n: 2,
        m: 2,
        f: |x, r| {
            r[0] = -13.0 + x[0] + ((5.0 - x[1]) * x[1] - 2.0) * x[1];
            r[1] = -29.0 + x[0] + ((x[1] + 1.0) * x[1] - 14.0) * x[1];
        },
        j: |x, j| {
            j[(0, 0)] = 1.0;
            j[(0, 1)] = 10.0 * x[1] - 3.0 * x[1] * x[1] - 2.0;
            j[(1, 0)] = 1.0;
            j[(1, 1)] = 3.0 * x[1] * x[1] + 2.0 * x[1] - 14.0;
        },
    }
}

fn beale() -> Mgh {
    Mgh {
        n: 2,
        m: 3,
        f: |x, r| {
            let y = [1.5, 2.25, 2.625];
            for i in 0..3 {
                r[i] = y[i] - x[0] * (1.0 - x[1].powi(i as i32 + 1));
            }
        },
        j: |x, j| {
            for i in 0..3 {
                let k = i as i32 + 1;
                j[(i, 0)] = -(1.0 - x[1].powi(k));
                j[(i, 1)] = x[0] * k as f64 * x[1].powi(k - 1);
            }
        },
    }
}

fn box3d() -> Mgh {
    Mgh {
        n: 3,
        m: 10,
        f: |x, r| {
            for (i, ri) in r.iter_mut().enumerate() {
                let t = 0.1 * (i + 1) as f64;
                *ri =
                    (-t * x[0]).exp() - (-t * x[1]).exp() - x[2] * ((-t).exp() - (-10.0 * t).exp());
            }
        },
        j: |x, j| {
            for i in 0..10 {
                let t = 0.1 * (i + 1) as f64;
                j[(i, 0)] = -t * (-t * x[0]).exp();
                j[(i, 1)] = t * (-t * x[1]).exp();
                j[(i, 2)] = -((-t).exp() - (-10.0 * t).exp());
            }
        },
    }
}

fn exp_t(i: usize) -> f64 {
    4.0 * i as f64 / 19.0
}

fn exp_y(i: usize) -> f64 {
    let t = exp_t(i);
    2.0 * (-1.3 * t).exp() + 0.5 + 0.01 * (7.0 * t).sin()
}

/// `a exp(-b t) + c` fitted to data from (2, 1.3, 0.5) plus `0.01 sin(7 t)`, 20 points on [0, 4].
fn expfit() -> Mgh {
    Mgh {
        n: 3,
        m: 20,
        f: |x, r| {
            for (i, ri) in r.iter_mut().enumerate() {
                *ri = x[0] * (-x[1] * exp_t(i)).exp() + x[2] - exp_y(i);
            }
        },
        j: |x, j| {
            for i in 0..20 {
                let t = exp_t(i);
                let e = (-x[1] * t).exp();
                j[(i, 0)] = e;
                j[(i, 1)] = -x[0] * t * e;
                j[(i, 2)] = 1.0;
            }
        },
    }
}

// SciPy reference values, printed by `tests/data/nonlinear_scipy_refs.py`
// (scipy 1.17.1, numpy 2.4.6; least_squares(method='trf', tr_solver='exact', x_scale=1.0),
// default tolerances 1e-8, analytic Jacobians).
const ROSENBROCK: ([f64; 2], f64) = (
    [0.9999999999999627, 0.9999999999999234],
    8.95455735039001e-28,
);
const ROSENBROCK_BOUNDED: ([f64; 2], f64) =
    ([0.4999999999999756, 0.2499999994923957], 0.1250000000000122);
const POWELL: ([f64; 4], f64) = (
    [
        0.0005331686847601791,
        -5.331686847398497e-05,
        0.00022374147174711786,
        0.00022374147181476189,
    ],
    7.728614999993741e-14,
);
const POWELL_BOUNDED: ([f64; 4], f64) = (
    [
        0.10000000000000002,
        -0.009982234157168085,
        0.0430731085188698,
        0.043783742232146435,
    ],
    9.390981502915185e-05,
);
const FREUDENSTEIN_ROTH: ([f64; 2], f64) = (
    [11.413102662953689, -0.8967768324326278],
    24.492126880324907,
);
const FREUDENSTEIN_ROTH_BOUNDED: ([f64; 2], f64) =
    ([9.999999999965778, -1.0000000000027303], 25.000000000027292);
const BEALE: ([f64; 2], f64) = (
    [2.999999999870687, 0.499999999973853],
    1.7421807911885445e-21,
);
const BEALE_BOUNDED: ([f64; 2], f64) = (
    [2.4999999999999996, 0.3500639282558423],
    0.03635002532786362,
);
const BOX3D: ([f64; 3], f64) = (
    [0.9999999853880972, 10.000000088977007, 1.000000008761532],
    7.758155892276277e-18,
);
const BOX3D_BOUNDED: ([f64; 3], f64) = (
    [1.302944816995139, 7.474022679218468, 0.7999999999999999],
    0.0013599385250622198,
);
const EXPFIT: ([f64; 3], f64) = (
    [2.002556166199973, 1.3043160921690866, 0.5012434559730775],
    0.0004651004706941255,
);
const EXPFIT_BOUNDED: ([f64; 3], f64) = (
    [2.0685630019630126, 0.9074565010939484, 0.29999999999999993],
    0.08782623147363273,
);

struct Case {
    name: &'static str,
    problem: Mgh,
    p0: Vec<f64>,
    lower: Vec<f64>,
    upper: Vec<f64>,
    reference: (Vec<f64>, f64),
}

fn case<const N: usize>(
    name: &'static str,
    problem: Mgh,
    p0: &[f64],
    lower: &[f64],
    upper: &[f64],
    reference: ([f64; N], f64),
) -> Case {
    Case {
        name,
        problem,
        p0: p0.to_vec(),
        lower: lower.to_vec(),
        upper: upper.to_vec(),
        reference: (reference.0.to_vec(), reference.1),
    }
}

fn cases() -> Vec<Case> {
    vec![
        case(
            "rosenbrock",
            rosenbrock(),
            &[-1.2, 1.0],
            &[-5.0, -5.0],
            &[5.0, 5.0],
            ROSENBROCK,
        ),
        case(
            "rosenbrock bounded",
            rosenbrock(),
            &[-1.2, 1.0],
            &[-2.0, -2.0],
            &[0.5, 2.0],
            ROSENBROCK_BOUNDED,
        ),
        case(
            "powell",
            powell(),
            &[3.0, -1.0, 0.0, 1.0],
            &[-10.0; 4],
            &[10.0; 4],
            POWELL,
        ),
        case(
            "powell bounded",
            powell(),
            &[3.0, -1.0, 0.0, 1.0],
            &[0.1, -10.0, -10.0, -10.0],
            &[10.0; 4],
            POWELL_BOUNDED,
        ),
        case(
            "freudenstein-roth",
            freudenstein_roth(),
            &[0.5, -2.0],
            &[-20.0, -20.0],
            &[20.0, 20.0],
            FREUDENSTEIN_ROTH,
        ),
        case(
            "freudenstein-roth bounded",
            freudenstein_roth(),
            &[0.5, -2.0],
            &[-20.0, -20.0],
            &[20.0, -1.0],
            FREUDENSTEIN_ROTH_BOUNDED,
        ),
        case(
            "beale",
            beale(),
            &[1.0, 1.0],
            &[-4.5, -4.5],
            &[4.5, 4.5],
            BEALE,
        ),
        case(
            "beale bounded",
            beale(),
            &[1.0, 1.0],
            &[-4.5, -4.5],
            &[2.5, 4.5],
            BEALE_BOUNDED,
        ),
        case(
            "box3d",
            box3d(),
            &[0.0, 10.0, 20.0],
            &[0.0, 5.0, 0.0],
            &[2.0, 15.0, 30.0],
            BOX3D,
        ),
        case(
            "box3d bounded",
            box3d(),
            &[0.0, 10.0, 0.5],
            &[0.0, 5.0, 0.0],
            &[2.0, 15.0, 0.8],
            BOX3D_BOUNDED,
        ),
        case(
            "expfit",
            expfit(),
            &[1.0, 1.0, 0.0],
            &[0.0; 3],
            &[5.0, 5.0, 1.0],
            EXPFIT,
        ),
        case(
            "expfit bounded",
            expfit(),
            &[1.0, 1.0, 0.0],
            &[0.0; 3],
            &[5.0, 5.0, 0.3],
            EXPFIT_BOUNDED,
        ),
    ]
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn analytic_jacobians_of_the_test_problems_match_differences() {
    for c in cases() {
        let chk = check_jacobian(&c.problem, &c.p0, None).unwrap();
        assert!(
            chk.max_rel_error < 1e-7,
            "{}: {}",
            c.name,
            chk.max_rel_error
        );
    }
    // And a wrong Jacobian is caught.
    let mut bad = rosenbrock();
    bad.j = |x, j| {
        j[(0, 0)] = -19.0 * x[0];
        j[(0, 1)] = 10.0;
        j[(1, 0)] = -1.0;
        j[(1, 1)] = 0.0;
    };
    assert!(
        check_jacobian(&bad, &[-1.2, 1.0], None)
            .unwrap()
            .max_rel_error
            > 1e-3
    );
}

#[test]
fn trf_with_analytic_jacobian_matches_scipy() {
    let solver = TrustRegionReflective::default();
    for c in cases() {
        let b = Bounds::new(c.lower.clone(), c.upper.clone()).unwrap();
        let res = solver.minimize(&c.problem, &c.p0, &b).unwrap();
        assert!(res.stop.is_success(), "{}: {}", c.name, res);
        let dp = max_diff(&res.p, &c.reference.0);
        let dc = (res.cost - c.reference.1).abs();
        assert!(
            dp < 1e-6 && dc < 1e-6,
            "{}: {res} vs scipy {:?} (dp {dp:e}, dc {dc:e})",
            c.name,
            c.reference
        );
        assert!(b.contains(&res.p));
        assert!(res.jacobian_evaluations > 0);
    }
}

#[test]
fn trf_with_difference_jacobians_matches_scipy() {
    for scheme in [FiniteDifference::Forward, FiniteDifference::Central] {
        let solver = TrustRegionReflective::new(TrustRegionReflectiveOptions {
            jacobian: scheme,
            ..Default::default()
        });
        for c in cases() {
            let b = Bounds::new(c.lower.clone(), c.upper.clone()).unwrap();
            let res = solver.minimize(&NoJac(&c.problem), &c.p0, &b).unwrap();
            // Powell's singular function converges only linearly (singular Jacobian at the
            // minimiser): the stopping point depends on the path, so compare the cost there and
            // the point to the solution's scale.
            let tol_p = if c.name == "powell" { 2e-3 } else { 1e-6 };
            let dp = max_diff(&res.p, &c.reference.0);
            let dc = (res.cost - c.reference.1).abs();
            assert!(
                dp < tol_p && dc < 1e-6,
                "{scheme:?} {}: {res} vs {:?}",
                c.name,
                c.reference
            );
            assert_eq!(res.jacobian_evaluations, 0);
        }
    }
}

/// Oracle for implicit filtering's finest-scale stencil failure: no feasible stencil point
/// `p ± h wᵢ eᵢ` (`wᵢ` the box width) is lower than `p`, by direct evaluation.
fn assert_stencil_critical(f: &dyn Residuals, p: &[f64], b: &Bounds, h: f64, name: &str) {
    let (_, m) = f.dims();
    let mut r = vec![0.0; m];
    f.eval(p, &mut r).unwrap();
    let c = 0.5 * r.iter().map(|v| v * v).sum::<f64>();
    for i in 0..p.len() {
        let w = b.upper()[i] - b.lower()[i];
        for s in [1.0, -1.0] {
            let mut q = p.to_vec();
            q[i] += s * h * w;
            if b.contains(&q) && w > 0.0 {
                f.eval(&q, &mut r).unwrap();
                let cq = 0.5 * r.iter().map(|v| v * v).sum::<f64>();
                assert!(
                    cq >= c - 1e-12 * (1.0 + c),
                    "{name}: stencil point {q:?} ({cq}) beats {p:?} ({c})"
                );
            }
        }
    }
}

#[test]
fn implicit_filtering_finds_the_known_minimisers() {
    let h = 0.5f64.powi(7);
    let solver = ImplicitFiltering::default();
    for c in cases() {
        let b = Bounds::new(c.lower.clone(), c.upper.clone()).unwrap();
        let res = solver.minimize(&c.problem, &c.p0, &b).unwrap();
        assert!(b.contains(&res.p));
        if res.stop == NlsStop::StencilFailure {
            assert_stencil_critical(&c.problem, &res.p, &b, h, c.name);
        }
        if c.name == "rosenbrock" || c.name.starts_with("powell") {
            continue; // ill-conditioned / singular: see the deep-scale test below
        }
        // Accuracy the finest scale allows: one finest stencil step, 2^-7 of each width.
        for i in 0..res.p.len() {
            let tol = h * (c.upper[i] - c.lower[i]);
            assert!(
                (res.p[i] - c.reference.0[i]).abs() < tol,
                "{} [{i}]: {res} vs {:?}",
                c.name,
                c.reference
            );
        }
        // Nothing beats the true (SciPy) minimum.
        assert!(res.cost >= c.reference.1 - 1e-9, "{}: {res}", c.name);
    }
}

#[test]
fn implicit_filtering_with_deeper_scales_resolves_rosenbrock_and_powell() {
    // At 2^-7 of a 10-wide box the stencil cannot follow Rosenbrock's curved valley; 2^-20 can.
    let h = 0.5f64.powi(20);
    let solver = ImplicitFiltering::new(ImplicitFilteringOptions::default().with_scales(1, 20));
    for c in cases()
        .into_iter()
        .filter(|c| c.name == "rosenbrock" || c.name.starts_with("powell"))
    {
        let b = Bounds::new(c.lower.clone(), c.upper.clone()).unwrap();
        let res = solver.minimize(&c.problem, &c.p0, &b).unwrap();
        assert_eq!(res.stop, NlsStop::StencilFailure, "{}", c.name);
        assert_stencil_critical(&c.problem, &res.p, &b, h, c.name);
        if c.name == "rosenbrock" {
            assert!(max_diff(&res.p, &[1.0, 1.0]) < 2e-3, "{res}");
        } else if c.name == "powell" {
            // Powell's minimiser 0 is singular (quartic valley): judge by the cost.
            assert!(res.cost < 1e-7, "{res}");
        } else {
            assert!(max_diff(&res.p, &c.reference.0) < 1e-3, "{res}");
            assert!(
                (res.cost - c.reference.1).abs() < 1e-3 * c.reference.1,
                "{res}"
            );
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Noisy and kinked objectives: implicit filtering reaches the basin minimum, tiny-step TRF stalls.

/// `r = (x - c, √(A (1 + cos(K x₀) cos(K x₁))))`: a unit bowl at `c` plus high-frequency ripples
/// of amplitude `A` (≥ 0 so the square root exists).
struct Ripples {
    c: [f64; 2],
    a: f64,
    k: f64,
}

impl Residuals for Ripples {
    fn dims(&self) -> (usize, usize) {
        (2, 3)
    }
    fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
        r[0] = p[0] - self.c[0];
        r[1] = p[1] - self.c[1];
        r[2] = (self.a * (1.0 + (self.k * p[0]).cos() * (self.k * p[1]).cos())).sqrt();
        Ok(())
    }
}

/// `rᵢ = (xᵢ − cᵢ) + A·tri(K xᵢ)`: linear plus a piecewise-linear triangle wave of slope `±A K`.
struct Sawtooth {
    c: [f64; 2],
    a: f64,
    k: f64,
}

fn tri(t: f64) -> f64 {
    // Period 1, values in [-1/4, 1/4], slopes ±1.
    let f = t - t.floor();
    if f < 0.5 {
        f - 0.25
    } else {
        0.75 - f
    }
}

impl Residuals for Sawtooth {
    fn dims(&self) -> (usize, usize) {
        (2, 2)
    }
    fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
        for i in 0..2 {
            r[i] = (p[i] - self.c[i]) + self.a * tri(self.k * p[i]);
        }
        Ok(())
    }
}

#[test]
fn implicit_filtering_beats_tiny_step_trf_on_noisy_and_kinked_objectives() {
    let b = Bounds::new(vec![-1.0, -1.0], vec![1.0, 1.0]).unwrap();
    let imfil = ImplicitFiltering::default();
    let trf_tiny = TrustRegionReflective::default(); // forward differences, step 1.5e-8
    let ripples = Ripples {
        c: [0.43, -0.37],
        a: 0.01,
        k: 100.0,
    };
    // Sawtooth: period 1/K = 0.02, slope A·K = 3 > 1, so r is non-monotone on every period.
    let saw = Sawtooth {
        c: [0.43, -0.37],
        a: 0.06,
        k: 50.0,
    };
    let objectives: [(&str, &dyn Residuals, f64); 2] = [
        // Tolerance: one ripple period 2π/K ≈ 0.063 (the basin minimum is within it).
        ("ripples", &ripples, 2.0 * std::f64::consts::PI / 100.0),
        // Tolerance: the tooth's amplitude A/4 plus a period.
        ("sawtooth", &saw, 0.06 / 4.0 + 0.02),
    ];
    for (name, f, tol) in objectives {
        let ri = imfil.minimize(f, &[0.0, 0.0], &b).unwrap();
        let rt = trf_tiny.minimize(f, &[0.0, 0.0], &b).unwrap();
        let ei = max_diff(&ri.p, &[0.43, -0.37]);
        let et = max_diff(&rt.p, &[0.43, -0.37]);
        eprintln!("{name}: imfil error {ei:.3e} ({ri}); tiny-step TRF error {et:.3e} ({rt})");
        assert!(ei < tol, "{name}: imfil missed the basin minimum: {ri}");
        // The behaviour the docs describe: with a 1.5e-8 step, TRF sees only the local piece and
        // stops at a ripple / tooth minimum far from the basin minimum, with a higher cost.
        assert!(et > tol, "{name}: TRF unexpectedly reached the basin: {rt}");
        assert!(rt.cost > ri.cost, "{name}: {rt} vs {ri}");
    }
}

// ---------------------------------------------------------------------------------------------
// CT-like stand-in: recover a known (angle, R) offset of one fan-beam view.

#[test]
fn ct_standin_recovers_the_true_offset_with_both_solvers() {
    let truth = [0.0123, -0.137];
    let view = FanStandIn::new(0.7, 3.0, 362, truth);
    let b = Bounds::new(vec![-0.02, -0.25], vec![0.02, 0.25]).unwrap();
    let centre = [0.0, 0.0];
    let ri = ImplicitFiltering::default()
        .minimize(&view, &centre, &b)
        .unwrap();
    let rt = TrustRegionReflective::default()
        .minimize(&view, &centre, &b)
        .unwrap();
    eprintln!("CT stand-in: imfil {ri}\n             trf {rt}");
    // imfil: 1e-3 of each box width (the finest stencil is 2^-7 ≈ 8e-3 of it).
    assert!(
        (ri.p[0] - truth[0]).abs() < 1e-3 * 0.04 && (ri.p[1] - truth[1]).abs() < 1e-3 * 0.5,
        "{ri}"
    );
    // TRF on this smooth, zero-residual problem: 1e-6.
    assert!(max_diff(&rt.p, &truth) < 1e-6, "{rt}");
    assert!(rt.stop.is_success() && ri.stop.is_success());
}

// ---------------------------------------------------------------------------------------------
// Feasibility of every evaluated point, budget, fixed components, errors, determinism.

/// Records every point the solver evaluates.
struct Recorder<'a> {
    inner: &'a dyn Residuals,
    points: Mutex<Vec<Vec<f64>>>,
}

impl Residuals for Recorder<'_> {
    fn dims(&self) -> (usize, usize) {
        self.inner.dims()
    }
    fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
        self.points.lock().unwrap().push(p.to_vec());
        self.inner.eval(p, r)
    }
}

/// Rosenbrock shifted so that its minimiser `(1, 1) + s` can sit anywhere relative to the box.
struct ShiftedRosenbrock {
    s: [f64; 2],
}

impl Residuals for ShiftedRosenbrock {
    fn dims(&self) -> (usize, usize) {
        (2, 3)
    }
    fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
        let (x, y) = (p[0] - self.s[0], p[1] - self.s[1]);
        r[0] = 10.0 * (y - x * x);
        r[1] = 1.0 - x;
        r[2] = 0.1 * (x + y).sin();
        Ok(())
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    #[test]
    fn every_evaluated_point_is_inside_the_bounds(
        lo in prop::array::uniform2(-3.0f64..2.0),
        w in prop::array::uniform2(prop_oneof![Just(0.0), 1e-6f64..4.0]),
        p0 in prop::array::uniform2(-6.0f64..6.0),
        s in prop::array::uniform2(-3.0f64..3.0),
        budget in 1usize..80,
        which in 0usize..3,
    ) {
        let bounds = Bounds::new(lo.to_vec(), vec![lo[0] + w[0], lo[1] + w[1]]).unwrap();
        let f = ShiftedRosenbrock { s };
        let rec = Recorder { inner: &f, points: Mutex::new(Vec::new()) };
        let res = match which {
            0 => ImplicitFiltering::new(ImplicitFilteringOptions { budget, ..Default::default() })
                .minimize(&rec, &p0, &bounds),
            1 => TrustRegionReflective::new(TrustRegionReflectiveOptions {
                max_evaluations: Some(budget),
                ..Default::default()
            })
            .minimize(&rec, &p0, &bounds),
            _ => TrustRegionReflective::new(TrustRegionReflectiveOptions {
                max_evaluations: Some(budget),
                jacobian: FiniteDifference::Central,
                rel_step: Some(0.3),
                ..Default::default()
            })
            .minimize(&rec, &p0, &bounds),
        }
        .unwrap();
        let points = rec.points.into_inner().unwrap();
        prop_assert!(!points.is_empty());
        for q in &points {
            prop_assert!(bounds.contains(q), "evaluated {:?} outside {:?}", q, bounds);
        }
        prop_assert!(bounds.contains(&res.p));
        prop_assert_eq!(res.evaluations, points.len());
        prop_assert!(res.evaluations <= budget.max(1), "{} > {}", res.evaluations, budget);
        // The reported cost is the cost at the reported point.
        let mut r = [0.0; 3];
        f.eval(&res.p, &mut r).unwrap();
        let c = 0.5 * r.iter().map(|v| v * v).sum::<f64>();
        prop_assert!((c - res.cost).abs() <= 1e-12 * (1.0 + c));
        // Never worse than the (projected) start.
        let mut q0 = p0;
        bounds.project(&mut q0);
        f.eval(&q0, &mut r).unwrap();
        let c0 = 0.5 * r.iter().map(|v| v * v).sum::<f64>();
        prop_assert!(res.cost <= c0 * (1.0 + 1e-6) + 1e-9, "{} > start {}", res.cost, c0);
    }
}

#[test]
fn budget_is_respected_and_reported() {
    let f = rosenbrock();
    let b = Bounds::new(vec![-5.0, -5.0], vec![5.0, 5.0]).unwrap();
    let r = ImplicitFiltering::new(ImplicitFilteringOptions::default().with_budget(9))
        .minimize(&f, &[-1.2, 1.0], &b)
        .unwrap();
    assert_eq!(r.stop, NlsStop::BudgetExhausted);
    assert!(r.evaluations <= 9);
    assert!(!r.stop.is_success());
    let r =
        TrustRegionReflective::new(TrustRegionReflectiveOptions::default().with_max_evaluations(4))
            .minimize(&NoJac(&f), &[-1.2, 1.0], &b)
            .unwrap();
    assert_eq!(r.stop, NlsStop::BudgetExhausted);
    assert!(r.evaluations <= 4, "{r}");
    let r = TrustRegionReflective::new(TrustRegionReflectiveOptions {
        max_iter: Some(2),
        ..Default::default()
    })
    .minimize(&f, &[-1.2, 1.0], &b)
    .unwrap();
    assert_eq!(r.stop, NlsStop::MaxIter);
    assert_eq!(r.iterations, 2);
}

#[test]
fn fixed_components_and_projected_start() {
    // Beale with p1 fixed at 0.5: the minimiser in p0 is 3 (Beale's minimiser).
    let f = beale();
    let b = Bounds::new(vec![-4.5, 0.5], vec![4.5, 0.5]).unwrap();
    for solver in [
        &ImplicitFiltering::default() as &dyn BoundedLeastSquares,
        &TrustRegionReflective::default(),
    ] {
        let rec = Recorder {
            inner: &f,
            points: Mutex::new(Vec::new()),
        };
        // Start outside the box: projected.
        let r = solver.minimize(&rec, &[9.0, 3.0], &b).unwrap();
        assert_eq!(r.p[1], 0.5, "{}", solver.name());
        assert!((r.p[0] - 3.0).abs() < 1e-4, "{}: {r}", solver.name());
        assert!(rec.points.lock().unwrap().iter().all(|q| q[1] == 0.5));
    }
    // Everything fixed: one evaluation.
    let b = Bounds::new(vec![1.0, 2.0], vec![1.0, 2.0]).unwrap();
    let r = TrustRegionReflective::default()
        .minimize(&f, &[0.0, 0.0], &b)
        .unwrap();
    assert_eq!(
        (r.p.clone(), r.stop, r.evaluations),
        (vec![1.0, 2.0], NlsStop::AllFixed, 1)
    );
    let r = ImplicitFiltering::default()
        .minimize(&f, &[0.0, 0.0], &b)
        .unwrap();
    assert_eq!((r.p, r.stop), (vec![1.0, 2.0], NlsStop::AllFixed));
}

#[test]
fn reduced_space_fixes_the_active_set_slip() {
    // Minimiser outside the box in p0 with a strong coupling: the constrained minimiser is on
    // p0 = 0.5 with p1 = p0² = 0.25 (Rosenbrock bounded). Both variants must stay feasible; the
    // reduced-space one must reach the constrained minimiser.
    let f = rosenbrock();
    let b = Bounds::new(vec![-2.0, -2.0], vec![0.5, 2.0]).unwrap();
    let fixed = ImplicitFiltering::default()
        .minimize(&f, &[-1.2, 1.0], &b)
        .unwrap();
    assert!(max_diff(&fixed.p, &ROSENBROCK_BOUNDED.0) < 1e-6, "{fixed}");
    let v102 = ImplicitFiltering::new(ImplicitFilteringOptions {
        reduced_space: false,
        ..Default::default()
    })
    .minimize(&f, &[-1.2, 1.0], &b)
    .unwrap();
    eprintln!("reduced space: {fixed}\nv1.02 slip:    {v102}");
    assert!(b.contains(&v102.p));
    assert!(fixed.cost <= v102.cost * (1.0 + 1e-9), "{fixed} vs {v102}");
}

#[test]
fn history_cache_saves_evaluations_without_changing_the_answer() {
    let f = beale();
    let b = Bounds::new(vec![-4.5, -4.5], vec![4.5, 4.5]).unwrap();
    let with = ImplicitFiltering::default()
        .minimize(&f, &[1.0, 1.0], &b)
        .unwrap();
    let without = ImplicitFiltering::new(ImplicitFilteringOptions {
        complete_history: false,
        ..Default::default()
    })
    .minimize(&f, &[1.0, 1.0], &b)
    .unwrap();
    assert_eq!(with.p, without.p);
    assert!(
        with.evaluations <= without.evaluations,
        "{with} vs {without}"
    );
}

#[test]
fn function_delta_stops_early() {
    let f = rosenbrock();
    let b = Bounds::new(vec![-5.0, -5.0], vec![5.0, 5.0]).unwrap();
    let full = ImplicitFiltering::default()
        .minimize(&f, &[-1.2, 1.0], &b)
        .unwrap();
    let early =
        ImplicitFiltering::new(ImplicitFilteringOptions::default().with_function_delta(1e-1))
            .minimize(&f, &[-1.2, 1.0], &b)
            .unwrap();
    assert_eq!(
        early.stop,
        NlsStop::Converged(Criterion::CostChange),
        "{early}"
    );
    assert!(early.evaluations < full.evaluations);
}

#[test]
fn results_are_deterministic() {
    let view = FanStandIn::new(0.3, 3.0, 100, [0.005, 0.1]);
    let b = Bounds::new(vec![-0.02, -0.25], vec![0.02, 0.25]).unwrap();
    for solver in [
        &ImplicitFiltering::default() as &dyn BoundedLeastSquares,
        &TrustRegionReflective::default(),
    ] {
        let a = solver.minimize(&view, &[0.0, 0.0], &b).unwrap();
        let c = solver.minimize(&view, &[0.0, 0.0], &b).unwrap();
        assert_eq!(a, c, "{}", solver.name());
    }
}

// ---------------------------------------------------------------------------------------------
// Bad input.

struct NanAfter {
    at: f64,
}

impl Residuals for NanAfter {
    fn dims(&self) -> (usize, usize) {
        (1, 2)
    }
    fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
        r[0] = p[0] - 2.0;
        r[1] = if p[0] > self.at { f64::NAN } else { 1.0 };
        Ok(())
    }
}

struct Failing;

impl Residuals for Failing {
    fn dims(&self) -> (usize, usize) {
        (1, 1)
    }
    fn eval(&self, p: &[f64], _r: &mut [f64]) -> tomocal::Result<()> {
        Err(Error::InvalidGeometry {
            view: Some(7),
            reason: format!("offset {} out of model", p[0]),
        })
    }
}

#[test]
fn bad_input_gives_clear_errors() {
    let solvers: [&dyn BoundedLeastSquares; 2] = [
        &ImplicitFiltering::default(),
        &TrustRegionReflective::default(),
    ];
    let f = rosenbrock();
    let b2 = Bounds::new(vec![-1.0, -1.0], vec![1.0, 1.0]).unwrap();
    let b3 = Bounds::new(vec![-1.0; 3], vec![1.0; 3]).unwrap();
    for s in solvers {
        assert!(matches!(
            s.minimize(&f, &[0.0], &b2),
            Err(Error::DimensionMismatch {
                what: "p0",
                expected: 2,
                found: 1
            })
        ));
        assert!(matches!(
            s.minimize(&f, &[0.0, 0.0, 0.0], &b3),
            Err(Error::DimensionMismatch { what: "p0", .. })
        ));
        assert!(matches!(
            s.minimize(&f, &[0.0, 0.0], &b3),
            Err(Error::DimensionMismatch {
                what: "bounds",
                expected: 2,
                found: 3
            })
        ));
        assert!(matches!(
            s.minimize(&f, &[f64::NAN, 0.0], &b2),
            Err(Error::NonFinite { index: 0, .. })
        ));
        // NaN residual: the message names the evaluation and the point.
        let b1 = Bounds::new(vec![0.0], vec![4.0]).unwrap();
        let err = s.minimize(&NanAfter { at: 1.0 }, &[0.5], &b1).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, Error::NonFinite { index: 1, .. }), "{msg}");
        assert!(msg.contains("evaluation") && msg.contains("p = ["), "{msg}");
        // Errors of the residual are passed through.
        assert_eq!(
            s.minimize(&Failing, &[0.5], &b1).unwrap_err(),
            Error::InvalidGeometry {
                view: Some(7),
                reason: "offset 0.5 out of model".into()
            }
        );
    }
    // Options.
    let bad_imfil = [
        ImplicitFilteringOptions {
            budget: 0,
            ..Default::default()
        },
        ImplicitFilteringOptions {
            scale_start: 5,
            scale_depth: 3,
            ..Default::default()
        },
        ImplicitFilteringOptions {
            max_iter: 0,
            ..Default::default()
        },
        ImplicitFilteringOptions {
            armijo_reduction: 1.0,
            ..Default::default()
        },
        ImplicitFilteringOptions {
            max_fail: 0,
            ..Default::default()
        },
        ImplicitFilteringOptions {
            termtol: f64::NAN,
            ..Default::default()
        },
        ImplicitFilteringOptions {
            step_cap: 0.0,
            ..Default::default()
        },
        ImplicitFilteringOptions {
            function_delta: Some(-1.0),
            ..Default::default()
        },
        ImplicitFilteringOptions {
            target: Some(f64::INFINITY),
            ..Default::default()
        },
    ];
    let names = [
        "budget",
        "scale_depth",
        "max_iter",
        "armijo_reduction",
        "max_fail",
        "termtol",
        "step_cap",
        "function_delta",
        "target",
    ];
    for (o, name) in bad_imfil.into_iter().zip(names) {
        match ImplicitFiltering::new(o).minimize(&f, &[0.0, 0.0], &b2) {
            Err(Error::InvalidOption { option, .. }) => assert_eq!(option, name),
            other => panic!("{name}: {other:?}"),
        }
    }
    let bad_trf = [
        (
            TrustRegionReflectiveOptions {
                ftol: 1.0,
                ..Default::default()
            },
            "ftol",
        ),
        (
            TrustRegionReflectiveOptions {
                xtol: -1.0,
                ..Default::default()
            },
            "xtol",
        ),
        (
            TrustRegionReflectiveOptions {
                gtol: f64::NAN,
                ..Default::default()
            },
            "gtol",
        ),
        (
            TrustRegionReflectiveOptions::default().with_tolerances(0.0, 0.0, 0.0),
            "ftol",
        ),
        (
            TrustRegionReflectiveOptions {
                max_evaluations: Some(0),
                ..Default::default()
            },
            "max_evaluations",
        ),
        (
            TrustRegionReflectiveOptions {
                max_iter: Some(0),
                ..Default::default()
            },
            "max_iter",
        ),
        (
            TrustRegionReflectiveOptions {
                rel_step: Some(0.0),
                ..Default::default()
            },
            "rel_step",
        ),
    ];
    for (o, name) in bad_trf {
        match TrustRegionReflective::new(o).minimize(&f, &[0.0, 0.0], &b2) {
            Err(Error::InvalidOption { option, .. }) => assert_eq!(option, name),
            other => panic!("{name}: {other:?}"),
        }
    }
    // No residuals.
    struct Empty;
    impl Residuals for Empty {
        fn dims(&self) -> (usize, usize) {
            (1, 0)
        }
        fn eval(&self, _p: &[f64], _r: &mut [f64]) -> tomocal::Result<()> {
            Ok(())
        }
    }
    let b1 = Bounds::new(vec![0.0], vec![1.0]).unwrap();
    assert!(matches!(
        ImplicitFiltering::default().minimize(&Empty, &[0.5], &b1),
        Err(Error::InvalidOption { .. })
    ));
    // Jacobian helpers.
    assert!(matches!(
        check_jacobian(&NoJac(&f), &[0.0, 0.0], None),
        Err(Error::InvalidOption {
            option: "Residuals::jacobian",
            ..
        })
    ));
    assert!(matches!(
        finite_difference_jacobian(&f, &[2.0, 0.0], &b2, FiniteDifference::Forward, None),
        Err(Error::InvalidOption { option: "p", .. })
    ));
    assert!(matches!(
        finite_difference_jacobian(&f, &[0.0, 0.0], &b2, FiniteDifference::Forward, Some(-1.0)),
        Err(Error::InvalidOption {
            option: "rel_step",
            ..
        })
    ));
    let fixed = Bounds::new(vec![0.0, 0.0], vec![0.0, 1.0]).unwrap();
    assert!(matches!(
        finite_difference_jacobian(&f, &[0.0, 0.0], &fixed, FiniteDifference::Forward, None),
        Err(Error::InvalidOption {
            option: "bounds",
            ..
        })
    ));
}

#[test]
fn difference_jacobian_at_the_bounds_matches_the_analytic_one() {
    let f = beale();
    let b = Bounds::new(vec![0.0, 0.0], vec![2.0, 0.75]).unwrap();
    let mut exact = faer::Mat::zeros(3, 2);
    for p in [[2.0, 0.75], [0.0, 0.0], [1.0, 0.3]] {
        f.jacobian(&p, exact.as_mut()).unwrap().unwrap();
        for scheme in [FiniteDifference::Forward, FiniteDifference::Central] {
            let j = finite_difference_jacobian(&f, &p, &b, scheme, None).unwrap();
            for r in 0..3 {
                for c in 0..2 {
                    assert!(
                        (j[(r, c)] - exact[(r, c)]).abs() < 1e-6,
                        "{scheme:?} at {p:?}"
                    );
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The real CT case: one view of a test problem, projected with `tomocal::projector`.

struct OneView {
    vp: tomocal::projector::ViewProjector,
    nominal: tomocal::geometry::ViewParams,
    x: Vec<f64>,
    b: Vec<f64>,
}

impl Residuals for OneView {
    fn dims(&self) -> (usize, usize) {
        (2, self.b.len())
    }
    fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
        let v = tomocal::geometry::ViewParams::new(
            self.nominal.angle + p[0],
            self.nominal.distance + p[1],
        );
        self.vp.forward_view(&v, &self.x, r)?;
        for (ri, bi) in r.iter_mut().zip(&self.b) {
            *ri -= bi;
        }
        Ok(())
    }
}

#[test]
fn ct_view_of_a_test_problem_recovers_the_true_offset() {
    use tomocal::problem::TestProblemOptions;
    let prob = TestProblemOptions {
        n: 32,
        angles_deg: vec![40.0],
        n_blocks: 1,
        noise_level: 0.0,
        seed: 3,
        ..Default::default()
    }
    .build()
    .unwrap();
    let vp = tomocal::projector::ViewProjector::new(prob.grid, *prob.nominal.detector()).unwrap();
    let truth = prob.truth.views()[0];
    let mut b = vec![0.0; vp.n_rays()];
    vp.forward_view(&truth, &prob.x_true, &mut b).unwrap();
    let view = OneView {
        vp,
        nominal: prob.nominal.views()[0],
        x: prob.x_true.clone(),
        b,
    };
    let bounds = prob.bounds.clone();
    let t = prob.true_offsets.clone();
    let centre: Vec<f64> = (0..2)
        .map(|i| 0.5 * (bounds.lower()[i] + bounds.upper()[i]))
        .collect();
    let ri = ImplicitFiltering::default()
        .minimize(&view, &centre, &bounds)
        .unwrap();
    let rt_tiny = TrustRegionReflective::default()
        .minimize(&view, &centre, &bounds)
        .unwrap();
    let rt = TrustRegionReflective::new(TrustRegionReflectiveOptions {
        jacobian: FiniteDifference::Central,
        rel_step: Some(1e-3),
        ..Default::default()
    })
    .minimize(&view, &centre, &bounds)
    .unwrap();
    eprintln!("true offset {t:?}, bounds {bounds:?}\nimfil        {ri}\ntrf default  {rt_tiny}\ntrf step 1e-3 {rt}");
    #[allow(clippy::needless_range_loop)]
    for i in 0..2 {
        let w = bounds.upper()[i] - bounds.lower()[i];
        assert!(
            (ri.p[i] - t[i]).abs() < 0.5f64.powi(7) * w,
            "imfil [{i}]: {ri}"
        );
        assert!(
            (rt.p[i] - t[i]).abs() < 0.5f64.powi(7) * w,
            "trf [{i}]: {rt}"
        );
        // On this noise-free view the default (1.5e-8) step also converges.
        assert!(
            (rt_tiny.p[i] - t[i]).abs() < 0.5f64.powi(7) * w,
            "trf default [{i}]: {rt_tiny}"
        );
    }
}
