//! FISTA with projection on a box (IR Tools' `IRfista`).

use super::{
    check_max_iter, check_tol, ensure_finite_scalar, LinearProblem, LinearRecord, LinearResult,
    LinearSolver, LinearStop, OpCounts, Tracker,
};
use crate::error::{Error, Result};
use crate::limits::zeros;
use crate::linop::{dot, norm2, norm_estimate};
use crate::observe::{Control, Observer};

/// The penalty added to `½||A x − b||²` by [`Fista`].
///
/// # Example
/// ```
/// use tomocal::linear::{Fista, FistaOptions, LinearProblem, LinearSolver, Penalty};
/// use tomocal::observe::NoObserver;
/// // min ½||x − b||² + μ||x||₁ is soft thresholding of b by μ (here with x >= 0)
/// let a = faer::Mat::<f64>::identity(3, 3);
/// let b = [2.0, 0.5, 1.0];
/// let o = FistaOptions { penalty: Penalty::L1(0.75), max_iter: 200, ..Default::default() };
/// let x = Fista::new(o)?.solve(&LinearProblem::new(&a, &b), &mut NoObserver)?.x;
/// assert!((x[0] - 1.25).abs() < 1e-6 && x[1] == 0.0 && (x[2] - 0.25).abs() < 1e-6);
/// // a negative weight is refused
/// let bad = FistaOptions { penalty: Penalty::Tikhonov(-1.0), ..Default::default() };
/// assert!(Fista::new(bad).is_err());
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Penalty {
    /// No penalty (IR Tools' default `RegParam 0`): the box constraint regularizes.
    None,
    /// `½λ²||x||²` with the given λ ≥ 0 (IR Tools' `RegParam`).
    Tikhonov(f64),
    /// `μ||x||₁` with the given μ ≥ 0 (soft thresholding, IR Tools' `shrink`).
    L1(f64),
}

/// Options of [`Fista`].
///
/// | Name | Default | Meaning | Range |
/// |---|---|---|---|
/// | `max_iter` | 100 | iteration budget | ≥ 1 |
/// | `penalty` | `None` | added penalty | see [`Penalty`] |
/// | `x_min`, `x_max` | 0, +∞ | box `x_min <= x_i <= x_max` (IR Tools' `xMin`, `xMax`) | `x_min <= x_max`, not NaN |
/// | `rel_change_tol` | 1e-6 | stop when `||x_k − x_{k−1}|| <= tol·||x_{k−1}||` (IR Tools has no such stop: set 0 to run all iterations) | ≥ 0 |
/// | `step` | `None` | fixed step `t`; `None` computes `t = 1/(margin·||A||² + λ²)` | > 0 |
/// | `norm_max_iter` | 30 | power iterations of [`norm_estimate`] for `||A||` | ≥ 1 |
/// | `norm_tol` | 1e-4 | relative tolerance of the power iteration | > 0 |
/// | `step_margin` | 1.05 | safety factor on the estimate `||A||²` (the power iteration approaches `||A||` from below) | ≥ 1 |
///
/// # Example
/// ```
/// use tomocal::linear::{Fista, FistaOptions, LinearProblem, LinearSolver, Penalty};
/// use tomocal::observe::NoObserver;
/// let o = FistaOptions::default();
/// assert_eq!((o.penalty, o.x_min, o.x_max), (Penalty::None, 0.0, f64::INFINITY)); // x >= 0
/// // a box [0, 1]: the least-squares solution (2, -1) is clipped onto it
/// let a = faer::Mat::<f64>::identity(2, 2);
/// let b = [2.0, -1.0];
/// let boxed = Fista::new(FistaOptions { x_max: 1.0, ..o.clone() })?;
/// let x = boxed.solve(&LinearProblem::new(&a, &b), &mut NoObserver)?.x;
/// assert_eq!(x, [1.0, 0.0]);
/// // an empty box is refused
/// assert!(Fista::new(FistaOptions { x_min: 2.0, x_max: 1.0, ..o }).is_err());
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct FistaOptions {
    /// Maximum number of iterations.
    pub max_iter: usize,
    /// Penalty term.
    pub penalty: Penalty,
    /// Lower bound of every component (may be −∞).
    pub x_min: f64,
    /// Upper bound of every component (may be +∞).
    pub x_max: f64,
    /// Relative-change tolerance (0 disables it).
    pub rel_change_tol: f64,
    /// Fixed step size; `None` estimates `1/L`.
    pub step: Option<f64>,
    /// Power iterations for the norm estimate.
    pub norm_max_iter: usize,
    /// Tolerance of the norm estimate.
    pub norm_tol: f64,
    /// Safety factor on `||A||²`.
    pub step_margin: f64,
}

impl Default for FistaOptions {
    fn default() -> Self {
        Self {
            max_iter: 100,
            penalty: Penalty::None,
            x_min: 0.0,
            x_max: f64::INFINITY,
            rel_change_tol: 1e-6,
            step: None,
            norm_max_iter: 30,
            norm_tol: 1e-4,
            step_margin: 1.05,
        }
    }
}

impl FistaOptions {
    /// Checks every option.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] naming the offending option and value.
    pub fn validate(&self) -> Result<()> {
        check_max_iter("max_iter", self.max_iter)?;
        check_max_iter("norm_max_iter", self.norm_max_iter)?;
        check_tol("rel_change_tol", self.rel_change_tol)?;
        match self.penalty {
            Penalty::None => {}
            Penalty::Tikhonov(l) | Penalty::L1(l) => {
                if !(l.is_finite() && l >= 0.0) {
                    return Err(Error::InvalidOption {
                        option: "penalty",
                        value: format!("{:?}", self.penalty),
                        expected: "a finite weight >= 0",
                    });
                }
            }
        }
        if self.x_min.is_nan() || self.x_max.is_nan() || self.x_min > self.x_max {
            return Err(Error::InvalidOption {
                option: "x_min/x_max",
                value: format!("[{}, {}]", self.x_min, self.x_max),
                expected: "x_min <= x_max, not NaN",
            });
        }
        if self.x_min == f64::INFINITY || self.x_max == f64::NEG_INFINITY {
            return Err(Error::InvalidOption {
                option: "x_min/x_max",
                value: format!("[{}, {}]", self.x_min, self.x_max),
                expected: "a non-empty box",
            });
        }
        if let Some(t) = self.step {
            if !(t.is_finite() && t > 0.0) {
                return Err(Error::InvalidOption {
                    option: "step",
                    value: t.to_string(),
                    expected: "a finite step > 0",
                });
            }
        }
        if !(self.norm_tol.is_finite() && self.norm_tol > 0.0) {
            return Err(Error::InvalidOption {
                option: "norm_tol",
                value: self.norm_tol.to_string(),
                expected: "a finite tolerance > 0",
            });
        }
        if !(self.step_margin.is_finite() && self.step_margin >= 1.0) {
            return Err(Error::InvalidOption {
                option: "step_margin",
                value: self.step_margin.to_string(),
                expected: "a finite factor >= 1",
            });
        }
        Ok(())
    }
}

/// FISTA (Beck and Teboulle 2009) for `min ½||A x − b||² + penalty(x)` subject to
/// `x_min <= x <= x_max` (default `x >= 0`).
///
/// With step `t <= 1/L`, `L = ||A||² + λ²` (Tikhonov) or `||A||²`, and `P` the projection on the
/// box (composed with soft thresholding `S_{tμ}` for the ℓ1 penalty, which is the exact
/// proximal map of `μ||x||₁` plus the box since both are separable):
///
/// ```text
/// x_k = P(y_k − t ∇f(y_k)),   ∇f(y) = Aᵀ(A y − b) + λ² y
/// t_{k+1} = (1 + √(1 + 4 t_k²)) / 2,   t_1 = 1
/// y_{k+1} = x_k + ((t_k − 1)/t_{k+1}) (x_k − x_{k−1})
/// ```
///
/// so the first two steps are plain projected gradient steps, as in IR Tools. `A y_{k+1}` is
/// obtained from `A x_k` and `A x_{k−1}` by linearity, so each iteration costs one forward and
/// one adjoint product, and the residual of `x_k` is exact. The default start is IR Tools'
/// `x₀ = α·1` with `α = (A1)ᵀb / ||A1||²` (projected), or the given `x0` (projected). The step
/// comes from [`norm_estimate`] (power iteration, a lower bound of `||A||`) times the safety
/// margin `step_margin` on `||A||²`; IR Tools uses 5 Lanczos steps instead.
///
/// # Example
/// ```
/// use tomocal::linear::{Fista, FistaOptions, LinearProblem, LinearSolver};
/// use tomocal::observe::NoObserver;
/// // min ||x − b||² with x >= 0 is the positive part of b.
/// let a = faer::Mat::<f64>::identity(3, 3);
/// let b = [1.0, -2.0, 3.0];
/// let res = Fista::new(FistaOptions { max_iter: 500, ..Default::default() }).unwrap()
///     .solve(&LinearProblem::new(&a, &b), &mut NoObserver).unwrap();
/// assert!(res.x[1] == 0.0 && (res.x[2] - 3.0).abs() < 1e-6);
/// ```
///
/// # References
/// A. Beck and M. Teboulle, *A fast iterative shrinkage-thresholding algorithm for linear
/// inverse problems*, SIAM J. Imaging Sci. 2 (2009) 183–202; S. Gazzola, P. C. Hansen and
/// J. G. Nagy, *IR Tools*, Numer. Algorithms 81 (2019) 773–811.
#[doc(alias = "IRfista")]
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Fista {
    /// The options (validated again by `solve`).
    pub options: FistaOptions,
}

impl Fista {
    /// FISTA with the given options.
    ///
    /// # Errors
    /// As [`FistaOptions::validate`].
    pub fn new(options: FistaOptions) -> Result<Self> {
        options.validate()?;
        Ok(Self { options })
    }
}

impl LinearSolver for Fista {
    fn name(&self) -> &'static str {
        "FISTA"
    }

    fn solve(
        &self,
        problem: &LinearProblem,
        observer: &mut dyn Observer<LinearRecord>,
    ) -> Result<LinearResult> {
        let o = &self.options;
        o.validate()?;
        problem.validate()?;
        let (m, n) = (problem.op.nrows(), problem.n());
        let (op, par, b) = (problem.op, problem.par, problem.b);
        let mut counts = OpCounts::default();
        let (lam2, mu) = match o.penalty {
            Penalty::None => (0.0, 0.0),
            Penalty::Tikhonov(l) => (l * l, 0.0),
            Penalty::L1(mu) => (0.0, mu),
        };
        let reg_param = match o.penalty {
            Penalty::None => None,
            Penalty::Tikhonov(l) | Penalty::L1(l) => Some(l),
        };
        // An estimated step is checked every iteration (Beck and Teboulle's sufficient-decrease
        // test, which costs no extra product unless it fails): the power iteration gives a
        // lower bound of ||A||, which can be low enough for the iteration to diverge.
        let estimated = o.step.is_none();
        let mut step = match o.step {
            Some(t) => t,
            None => {
                let est = norm_estimate(op, o.norm_max_iter, o.norm_tol, par)?;
                counts.forward += est.iterations;
                counts.adjoint += est.iterations;
                let l = o.step_margin * est.norm * est.norm + lam2;
                if l > 0.0 {
                    1.0 / l
                } else {
                    1.0
                }
            }
        };
        let (lo, hi) = (o.x_min, o.x_max);
        let prox = move |v: f64, step: f64| -> f64 {
            let s = if mu > 0.0 {
                let a = v.abs() - step * mu;
                if a > 0.0 {
                    a.copysign(v)
                } else {
                    0.0
                }
            } else {
                v
            };
            s.clamp(lo, hi)
        };
        let mut tracker = Tracker::new(self.name(), problem, observer, o.max_iter);
        // Starting guess and A x0.
        let mut x = zeros(n, "FISTA iterate")?;
        let mut ax = zeros(m, "FISTA workspace")?;
        match problem.x0 {
            Some(x0) => {
                x.iter_mut()
                    .zip(x0)
                    .for_each(|(xi, v)| *xi = v.clamp(lo, hi));
                op.apply(&x, &mut ax, par);
                counts.forward += 1;
            }
            None => {
                let ones = vec![1.0; n];
                op.apply(&ones, &mut ax, par);
                counts.forward += 1;
                let a1 = dot(&ax, &ax);
                let alpha = if a1 > 0.0 { dot(&ax, b) / a1 } else { 0.0 };
                let alpha = if alpha > 0.0 {
                    alpha
                } else {
                    f64::EPSILON.sqrt()
                };
                ensure_finite_scalar("FISTA start (A 1)^T b / ||A 1||^2", 0, alpha)?;
                let start = alpha.clamp(lo, hi);
                x.iter_mut().for_each(|v| *v = start);
                // A x0 = (start/1)·A 1 by linearity.
                ax.iter_mut().for_each(|v| *v *= start);
            }
        }
        let b_norm = norm2(b);
        let b_ref = if b_norm > 0.0 { b_norm } else { 1.0 };
        let mut y = x.clone();
        let mut ay = ax.clone();
        let mut x_old = x.clone();
        let mut ax_old = ax.clone();
        let mut res = zeros(m, "FISTA workspace")?;
        let mut grad = zeros(n, "FISTA workspace")?;
        let mut t_k = 1.0f64;
        let mut stop = LinearStop::MaxIter;
        for k in 1..=o.max_iter {
            for ((r, a), bi) in res.iter_mut().zip(&ay).zip(b) {
                *r = a - bi;
            }
            op.apply_adjoint(&res, &mut grad, par);
            counts.adjoint += 1;
            // x_old <- x, x <- prox(y - t grad), with the change and the old norm fused.
            std::mem::swap(&mut x, &mut x_old);
            std::mem::swap(&mut ax, &mut ax_old);
            let f_y = 0.5 * (dot(&res, &res) + lam2 * dot(&y, &y));
            let (dsq, osq, rr) = loop {
                let (mut dsq, mut osq, mut lin, mut ysq) = (0.0, 0.0, 0.0, 0.0);
                for (((xi, xo), yi), gi) in x.iter_mut().zip(&x_old).zip(&y).zip(&grad) {
                    let g = gi + lam2 * yi;
                    *xi = prox(yi - step * g, step);
                    dsq += (*xi - xo) * (*xi - xo);
                    osq += xo * xo;
                    lin += g * (*xi - yi);
                    ysq += (*xi - yi) * (*xi - yi);
                }
                op.apply(&x, &mut ax, par);
                counts.forward += 1;
                let mut rr = 0.0;
                for (a, bi) in ax.iter().zip(b) {
                    rr += (a - bi) * (a - bi);
                }
                ensure_finite_scalar("FISTA residual", k, rr + dsq)?;
                let f_x = 0.5 * (rr + lam2 * dot(&x, &x));
                let bound = f_y + lin + ysq / (2.0 * step);
                if !estimated || f_x <= bound + 1e-12 * f_y.abs().max(f_x.abs()) || step == 0.0 {
                    break (dsq, osq, rr);
                }
                step *= 0.5;
            };
            let rel_res = rr.sqrt() / b_ref;
            if tracker.record(&x, rel_res, reg_param, None) == Control::Stop {
                stop = LinearStop::Cancelled;
                break;
            }
            if o.rel_change_tol > 0.0 && dsq.sqrt() <= o.rel_change_tol * osq.sqrt() {
                stop = LinearStop::RelChange;
                break;
            }
            let t_next = 0.5 * (1.0 + (1.0 + 4.0 * t_k * t_k).sqrt());
            let beta = (t_k - 1.0) / t_next;
            t_k = t_next;
            for ((yi, xi), xo) in y.iter_mut().zip(&x).zip(&x_old) {
                *yi = xi + beta * (xi - xo);
            }
            for ((ai, xi), xo) in ay.iter_mut().zip(&ax).zip(&ax_old) {
                *ai = xi + beta * (xi - xo);
            }
        }
        let iters = tracker.len();
        let at_stop = tracker.snapshot(iters, x.clone());
        let info = tracker.finish(self.name(), stop, at_stop, counts);
        Ok(LinearResult { x, info })
    }
}
