//! Bounded nonlinear least squares: `min ½‖F(p)‖²` subject to `lower ≤ p ≤ upper`.
//!
//! This is the geometry step of block coordinate descent: for each block of views, fit its
//! (angle offset, distance offset) so that the projection of the current image matches that
//! block's data, inside a box. The objective is only piecewise smooth in the geometry (it has kinks
//! where rays cross pixel corners), which is why the paper used Kelley's implicit filtering and
//! compared it with MATLAB's trust-region-reflective `lsqnonlin`. Both are here, behind one trait:
//!
//! | solver | method | derivatives | typical use |
//! |---|---|---|---|
//! | [`ImplicitFiltering`] | projected Gauss–Newton on stencil (coarse-to-fine) difference Jacobians, Kelley's imfil v1.02 | none (stencil) | noisy / kinked objectives, the paper's default |
//! | [`TrustRegionReflective`] | Coleman–Li trust-region reflective, SciPy `least_squares(method='trf')` | analytic ([`Residuals::jacobian`]) or finite differences | smooth objectives, high accuracy |
//!
//! Common rules for every [`BoundedLeastSquares`] solver:
//! - **Every evaluated point lies inside the bounds**, including difference and stencil points.
//! - An infeasible `p0` is **projected** onto the box (not an error). Trust-region-reflective then
//!   also moves it off the bounds by a relative `1e-10` (it needs a strictly interior start).
//! - A component with `lower == upper` is **fixed**: it is removed from the problem and returned at
//!   its bound value.
//! - A non-finite residual is an [`Error::NonFinite`] naming the evaluation number and the
//!   parameter values. Errors returned by [`Residuals::eval`] are passed through unchanged.
//! - Dimension mismatches between `p0`, `bounds` and [`Residuals::dims`] are
//!   [`Error::DimensionMismatch`].
//! - Non-convergence is a [`NlsStop`] inside `Ok`, never an error.
//! - Solvers are sequential, deterministic and cheap to construct (a few scalars); a call
//!   allocates only O(m·n) workspace plus, for implicit filtering, its evaluation history.
//!
//! # Example
//! ```
//! use tomocal::nonlinear::{BoundedLeastSquares, Residuals, TrustRegionReflective};
//! use tomocal::Bounds;
//! /// Residuals of the model y = a exp(b t) against data made with a = 2, b = -1.
//! struct Decay { t: Vec<f64>, y: Vec<f64> }
//! impl Residuals for Decay {
//!     fn dims(&self) -> (usize, usize) { (2, self.t.len()) }
//!     fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
//!         for ((r, t), y) in r.iter_mut().zip(&self.t).zip(&self.y) {
//!             *r = p[0] * (p[1] * t).exp() - y;
//!         }
//!         Ok(())
//!     }
//! }
//! let t: Vec<f64> = (0..8).map(|i| 0.25 * i as f64).collect();
//! let y = t.iter().map(|t| 2.0 * (-t).exp()).collect();
//! let bounds = Bounds::new(vec![0.0, -3.0], vec![5.0, 0.0])?;
//! let fit = TrustRegionReflective::default().minimize(&Decay { t, y }, &[1.0, -0.5], &bounds)?;
//! assert!(fit.stop.is_success());
//! assert!((fit.p[0] - 2.0).abs() < 1e-5 && (fit.p[1] + 1.0).abs() < 1e-5);
//! assert!(bounds.contains(&fit.p));
//! # Ok::<(), tomocal::Error>(())
//! ```
//!
//! # References
//! - C. T. Kelley, *Implicit Filtering*, SIAM, 2011 (imfil v1.02).
//! - T. F. Coleman and Y. Li, "An interior trust region approach for nonlinear minimization subject
//!   to bounds", *SIAM J. Optim.* 6(2), 1996, 418–445.
//! - M. A. Branch, T. F. Coleman and Y. Li, "A subspace, interior, and conjugate gradient method for
//!   large-scale bound-constrained minimization problems", *SIAM J. Sci. Comput.* 21(1), 1999.
//! - J. J. Moré, B. S. Garbow and K. E. Hillstrom, "Testing unconstrained optimization software",
//!   *ACM TOMS* 7(1), 1981 (the test problems).

use std::fmt;

use faer::reborrow::ReborrowMut;
use faer::{Mat, MatMut, MatRef};

pub use crate::bounds::Bounds;
use crate::error::{Error, Result};

mod finite_diff;
mod imfil;
mod trf;

pub use finite_diff::{
    check_jacobian, finite_difference_jacobian, FiniteDifference, JacobianCheck,
};
pub use imfil::{ImplicitFiltering, ImplicitFilteringOptions};
pub use trf::{TrustRegionReflective, TrustRegionReflectiveOptions};

/// A vector-valued residual `F: R^n -> R^m`; the solvers minimise `½‖F(p)‖²`.
///
/// Implementations must be deterministic and must not assume anything about the order of calls.
/// `eval` is only ever called with points inside the solver's bounds.
///
/// # Example
/// ```
/// use tomocal::nonlinear::Residuals;
/// /// F(p) = (p0 - 1, 2 (p1 + 1)).
/// struct Shift;
/// impl Residuals for Shift {
///     fn dims(&self) -> (usize, usize) { (2, 2) }
///     fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
///         r[0] = p[0] - 1.0;
///         r[1] = 2.0 * (p[1] + 1.0);
///         Ok(())
///     }
/// }
/// let mut r = [0.0; 2];
/// Shift.eval(&[1.0, 0.0], &mut r).unwrap();
/// assert_eq!(r, [0.0, 2.0]);
/// ```
pub trait Residuals: Sync {
    /// `(n_params, n_residuals)`.
    fn dims(&self) -> (usize, usize);

    /// Writes `F(p)` into `r` (length `n_residuals`; `p` has length `n_params`).
    ///
    /// # Errors
    /// Whatever the model needs to report; the solver passes it through.
    fn eval(&self, p: &[f64], r: &mut [f64]) -> Result<()>;

    /// Writes the Jacobian `∂F_i/∂p_j` into `jac` (`n_residuals × n_params`) and returns
    /// `Some(Ok(()))`, or returns `None` (the default) when no analytic Jacobian is available, in
    /// which case solvers that need one use finite differences.
    fn jacobian(&self, _p: &[f64], _jac: MatMut<'_, f64>) -> Option<Result<()>> {
        None
    }
}

impl<T: Residuals + ?Sized> Residuals for &T {
    fn dims(&self) -> (usize, usize) {
        (**self).dims()
    }
    fn eval(&self, p: &[f64], r: &mut [f64]) -> Result<()> {
        (**self).eval(p, r)
    }
    fn jacobian(&self, p: &[f64], jac: MatMut<'_, f64>) -> Option<Result<()>> {
        (**self).jacobian(p, jac)
    }
}

/// A bounded nonlinear least-squares solver: `min ½‖F(p)‖²` over `bounds`.
///
/// Implementors: [`ImplicitFiltering`], [`TrustRegionReflective`]. See the [module
/// docs](self) for the rules every implementor follows (feasibility, projection of `p0`, fixed
/// components, errors).
///
/// # Example
/// ```
/// use tomocal::nonlinear::{BoundedLeastSquares, ImplicitFiltering, Residuals};
/// use tomocal::nonlinear::TrustRegionReflective;
/// use tomocal::Bounds;
/// /// F(p) = (p0 - 0.25, p1 + 0.5): the minimum is at (0.25, -0.5), inside the box.
/// struct Lin;
/// impl Residuals for Lin {
///     fn dims(&self) -> (usize, usize) { (2, 2) }
///     fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
///         r[0] = p[0] - 0.25;
///         r[1] = p[1] + 0.5;
///         Ok(())
///     }
/// }
/// let bounds = Bounds::new(vec![0.0, -1.0], vec![1.0, 1.0])?;
/// let solvers: [&dyn BoundedLeastSquares; 2] =
///     [&ImplicitFiltering::default(), &TrustRegionReflective::default()];
/// for s in solvers {
///     let res = s.minimize(&Lin, &[0.9, 0.9], &bounds)?;
///     assert!((res.p[0] - 0.25).abs() < 1e-6 && (res.p[1] + 0.5).abs() < 1e-6, "{}", s.name());
///     assert!(res.stop.is_success());
/// }
/// # Ok::<(), tomocal::Error>(())
/// ```
pub trait BoundedLeastSquares: Send + Sync {
    /// A short name for reports (`"implicit-filtering"`, `"trust-region-reflective"`).
    fn name(&self) -> &'static str;

    /// Minimises `½‖f(p)‖²` over `bounds`, starting from `p0` (projected onto the box first).
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for invalid solver options, [`Error::DimensionMismatch`] when
    /// `p0`, `bounds` and `f.dims()` disagree, [`Error::NonFinite`] for a non-finite `p0` entry or
    /// residual, and any error `f` returns.
    fn minimize(&self, f: &dyn Residuals, p0: &[f64], bounds: &Bounds) -> Result<NlsResult>;
}

/// Why a convergence test fired.
///
/// # Example
/// ```
/// use tomocal::nonlinear::{BoundedLeastSquares, Criterion, NlsStop, Residuals};
/// use tomocal::nonlinear::TrustRegionReflective;
/// use tomocal::Bounds;
/// /// F(p) = (p0 - 0.25, p1 + 0.5): the minimum is at (0.25, -0.5), inside the box.
/// struct Lin;
/// impl Residuals for Lin {
///     fn dims(&self) -> (usize, usize) { (2, 2) }
///     fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
///         r[0] = p[0] - 0.25;
///         r[1] = p[1] + 0.5;
///         Ok(())
///     }
/// }
/// // started at the minimum, the gradient test fires before any step
/// let bounds = Bounds::new(vec![0.0, -1.0], vec![1.0, 1.0])?;
/// let res = TrustRegionReflective::default().minimize(&Lin, &[0.25, -0.5], &bounds)?;
/// assert_eq!(res.stop, NlsStop::Converged(Criterion::Gradient));
/// assert_eq!((res.iterations, res.cost), (0, 0.0));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Criterion {
    /// The (scaled, projected) gradient is below its tolerance: trust-region-reflective's `gtol`,
    /// or implicit filtering's `termtol · h` at `max_fail` consecutive scales.
    Gradient,
    /// The cost change is below its tolerance: `ftol` (relative) or `function_delta` (absolute).
    CostChange,
    /// The step is below `xtol` (relative).
    Step,
    /// Both the cost-change and the step tests fired.
    CostChangeAndStep,
}

/// The reason a bounded least-squares solve ended.
///
/// # Example
/// ```
/// use tomocal::nonlinear::{BoundedLeastSquares, ImplicitFiltering, NlsStop, Residuals};
/// use tomocal::Bounds;
/// /// F(p) = (p0 - 0.25, p1 + 0.5): the minimum is at (0.25, -0.5), inside the box.
/// struct Lin;
/// impl Residuals for Lin {
///     fn dims(&self) -> (usize, usize) { (2, 2) }
///     fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
///         r[0] = p[0] - 0.25;
///         r[1] = p[1] + 0.5;
///         Ok(())
///     }
/// }
/// // a box of one point: nothing to fit
/// let point = Bounds::new(vec![0.5, 0.5], vec![0.5, 0.5])?;
/// let res = ImplicitFiltering::default().minimize(&Lin, &[0.0, 0.0], &point)?;
/// assert_eq!((res.stop, res.p.as_slice()), (NlsStop::AllFixed, &[0.5, 0.5][..]));
/// assert!(res.stop.is_success());
/// assert_eq!(res.stop.to_string(), "every parameter is fixed by its bounds");
/// # Ok::<(), tomocal::Error>(())
/// ```
#[non_exhaustive]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NlsStop {
    /// A convergence test fired.
    Converged(Criterion),
    /// Implicit filtering: the finest scale ended with a stencil failure (no stencil point improves
    /// on the centre). This is implicit filtering's normal end.
    StencilFailure,
    /// The cost reached the solver's target value.
    TargetReached,
    /// Every parameter is fixed by its bounds (`lower == upper`); `p` is the box's one point.
    AllFixed,
    /// The evaluation budget is spent.
    BudgetExhausted,
    /// The iteration limit was reached.
    MaxIter,
    /// No step gave a decrease (implicit filtering: the line search failed at the finest scale).
    NoProgress,
}

impl NlsStop {
    /// True for convergence, a finest-scale stencil failure, a reached target and an all-fixed
    /// box; false for budget, iteration limit and no progress.
    ///
    /// # Example
    /// ```
    /// use tomocal::nonlinear::{Criterion, NlsStop};
    /// assert!(NlsStop::Converged(Criterion::Gradient).is_success());
    /// assert!(NlsStop::StencilFailure.is_success());
    /// assert!(!NlsStop::BudgetExhausted.is_success());
    /// ```
    pub fn is_success(&self) -> bool {
        matches!(
            self,
            NlsStop::Converged(_)
                | NlsStop::StencilFailure
                | NlsStop::TargetReached
                | NlsStop::AllFixed
        )
    }
}

impl fmt::Display for NlsStop {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = match self {
            NlsStop::Converged(Criterion::Gradient) => "converged: gradient below tolerance",
            NlsStop::Converged(Criterion::CostChange) => "converged: cost change below tolerance",
            NlsStop::Converged(Criterion::Step) => "converged: step below tolerance",
            NlsStop::Converged(Criterion::CostChangeAndStep) => {
                "converged: cost change and step below tolerance"
            }
            NlsStop::StencilFailure => "stencil failure at the finest scale",
            NlsStop::TargetReached => "target cost reached",
            NlsStop::AllFixed => "every parameter is fixed by its bounds",
            NlsStop::BudgetExhausted => "evaluation budget exhausted",
            NlsStop::MaxIter => "maximum number of iterations reached",
            NlsStop::NoProgress => "no progress: no step decreased the cost",
        };
        f.write_str(s)
    }
}

/// The outcome of [`BoundedLeastSquares::minimize`].
///
/// # Example
/// ```
/// use tomocal::nonlinear::{BoundedLeastSquares, Residuals, TrustRegionReflective};
/// use tomocal::Bounds;
/// /// F(p) = (p0 - 0.25, p1 + 0.5): the minimum is at (0.25, -0.5), inside the box.
/// struct Lin;
/// impl Residuals for Lin {
///     fn dims(&self) -> (usize, usize) { (2, 2) }
///     fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
///         r[0] = p[0] - 0.25;
///         r[1] = p[1] + 0.5;
///         Ok(())
///     }
/// }
/// let bounds = Bounds::new(vec![0.0, -1.0], vec![1.0, 1.0])?;
/// let res = TrustRegionReflective::default().minimize(&Lin, &[0.9, 0.9], &bounds)?;
/// assert!(res.cost < 1e-12); // ½‖F(p)‖² at the returned point
/// // no analytic Jacobian: every evaluation is a residual call (forward differences included)
/// assert_eq!(res.jacobian_evaluations, 0);
/// assert!(res.evaluations > res.iterations);
/// assert!(res.to_string().contains("iterations"));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct NlsResult {
    /// The best point found (inside the bounds).
    pub p: Vec<f64>,
    /// `½‖F(p)‖²` at `p`.
    pub cost: f64,
    /// Outer iterations (implicit filtering: accepted Gauss–Newton steps over all scales;
    /// trust-region-reflective: trust-region iterations).
    pub iterations: usize,
    /// Calls of [`Residuals::eval`], difference and stencil points included.
    pub evaluations: usize,
    /// Calls of [`Residuals::jacobian`] that returned `Some`.
    pub jacobian_evaluations: usize,
    /// Why the solve ended.
    pub stop: NlsStop,
}

impl fmt::Display for NlsResult {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} after {} iterations, {} evaluations: cost {:.6e} at p = {:?}",
            self.stop, self.iterations, self.evaluations, self.cost, self.p
        )
    }
}

/// The problem as the solvers see it: fixed components removed, evaluations counted and checked.
pub(crate) struct Problem<'a> {
    f: &'a dyn Residuals,
    /// Indices of the free components in the full parameter vector.
    free: Vec<usize>,
    /// Full parameter vector scratch (fixed components hold their value).
    full: Vec<f64>,
    /// Lower and upper bounds of the free components.
    pub lower: Vec<f64>,
    pub upper: Vec<f64>,
    /// Number of residuals.
    pub m: usize,
    pub evaluations: usize,
    pub jacobian_evaluations: usize,
    /// Full Jacobian scratch when components are fixed.
    jac_full: Option<Mat<f64>>,
    /// Whether `f.jacobian` returned `None` once (then we never ask again).
    no_jacobian: bool,
}

impl<'a> Problem<'a> {
    /// Checks dimensions and `p0`, projects `p0`, removes fixed components. Returns the problem and
    /// the free part of the projected `p0`.
    pub fn new(f: &'a dyn Residuals, p0: &[f64], bounds: &Bounds) -> Result<(Self, Vec<f64>)> {
        let (n, m) = f.dims();
        crate::error::ensure_len("p0", n, p0.len())?;
        crate::error::ensure_len("bounds", n, bounds.len())?;
        if m == 0 {
            return Err(Error::InvalidOption {
                option: "Residuals::dims().1",
                value: "0".into(),
                expected: "at least one residual",
            });
        }
        crate::error::ensure_finite("p0", p0)?;
        // the solvers' workspace is a few vectors of m and an m x n Jacobian: refuse a size that
        // does not fit in memory here, with an error, rather than abort in an allocation later
        crate::limits::ensure_allocatable(
            crate::limits::checked_product("residuals x (parameters + 4)", &[m, n + 4])?,
            "the solver's workspace (residuals x parameters)",
        )?;
        let mut full = p0.to_vec();
        bounds.project(&mut full);
        let free: Vec<usize> = (0..n)
            .filter(|&i| bounds.lower()[i] < bounds.upper()[i])
            .collect();
        let lower = free.iter().map(|&i| bounds.lower()[i]).collect();
        let upper = free.iter().map(|&i| bounds.upper()[i]).collect();
        let z0 = free.iter().map(|&i| full[i]).collect();
        let jac_full = (free.len() < n).then(|| Mat::zeros(m, n));
        Ok((
            Self {
                f,
                free,
                full,
                lower,
                upper,
                m,
                evaluations: 0,
                jacobian_evaluations: 0,
                jac_full,
                no_jacobian: false,
            },
            z0,
        ))
    }

    /// Number of free parameters.
    pub fn n(&self) -> usize {
        self.free.len()
    }

    /// The full parameter vector for free values `x`.
    pub fn full_point(&mut self, x: &[f64]) -> Vec<f64> {
        self.scatter(x);
        self.full.clone()
    }

    fn scatter(&mut self, x: &[f64]) {
        for (&i, &v) in self.free.iter().zip(x) {
            self.full[i] = v;
        }
    }

    /// Evaluates `F` at free values `x` into `r`, counting and checking for non-finite values
    /// and for a cost `½‖F‖²` that overflows. A point outside the bounds is never passed to `F`
    /// (the solvers keep their iterates inside; this is the last line of that promise).
    pub fn eval(&mut self, x: &[f64], r: &mut [f64]) -> Result<()> {
        let inside = x
            .iter()
            .zip(self.lower.iter().zip(&self.upper))
            .all(|(v, (l, u))| l <= v && v <= u);
        self.scatter(x);
        if !inside {
            return Err(Error::NonFinite {
                what: format!(
                    "point proposed for evaluation {} outside the bounds or not finite, \
                     p = {:?} (the cost or its derivatives overflowed?)",
                    self.evaluations + 1,
                    self.full
                ),
                index: x.iter().position(|v| !v.is_finite()).unwrap_or(0),
                value: x.iter().copied().find(|v| !v.is_finite()).unwrap_or(0.0),
            });
        }
        self.evaluations += 1;
        self.f.eval(&self.full, r)?;
        if let Some(index) = r.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite {
                what: format!(
                    "residual (evaluation {} at p = {:?})",
                    self.evaluations, self.full
                ),
                index,
                value: r[index],
            });
        }
        let cost = half_sq(r);
        if !cost.is_finite() {
            return Err(Error::NonFinite {
                what: format!(
                    "cost ½‖F‖² overflows (evaluation {} at p = {:?}; rescale the residuals)",
                    self.evaluations, self.full
                ),
                index: 0,
                value: cost,
            });
        }
        Ok(())
    }

    /// Analytic Jacobian of the free components at `x`, if the residual has one.
    pub fn jacobian(&mut self, x: &[f64], mut jac: MatMut<'_, f64>) -> Option<Result<()>> {
        if self.no_jacobian {
            return None;
        }
        self.scatter(x);
        let res = match self.jac_full.as_mut() {
            None => self.f.jacobian(&self.full, jac.rb_mut()),
            Some(full) => {
                let res = self.f.jacobian(&self.full, full.as_mut());
                if matches!(res, Some(Ok(()))) {
                    for (k, &i) in self.free.iter().enumerate() {
                        jac.rb_mut().col_mut(k).copy_from(full.col(i));
                    }
                }
                res
            }
        };
        match res {
            None => {
                self.no_jacobian = true;
                None
            }
            Some(Err(e)) => Some(Err(e)),
            Some(Ok(())) => {
                self.jacobian_evaluations += 1;
                for j in 0..jac.ncols() {
                    for i in 0..jac.nrows() {
                        let v = jac[(i, j)];
                        if !v.is_finite() {
                            return Some(Err(Error::NonFinite {
                                what: format!("Jacobian column {j} (at p = {:?})", self.full),
                                index: i,
                                value: v,
                            }));
                        }
                    }
                }
                Some(Ok(()))
            }
        }
    }

    /// Builds the result for free values `x` with cost `cost`.
    pub fn finish(&mut self, x: &[f64], cost: f64, iterations: usize, stop: NlsStop) -> NlsResult {
        NlsResult {
            p: self.full_point(x),
            cost,
            iterations,
            evaluations: self.evaluations,
            jacobian_evaluations: self.jacobian_evaluations,
            stop,
        }
    }
}

/// `½‖r‖²`.
pub(crate) fn half_sq(r: &[f64]) -> f64 {
    0.5 * r.iter().map(|v| v * v).sum::<f64>()
}

/// Minimum-norm least-squares solution of `a x ≈ b` by a thin SVD (faer, sequential), singular
/// values below `eps · max(rows, cols) · s_max` dropped. Returns `x` (length `a.ncols()`).
pub(crate) fn lstsq_min_norm(a: MatRef<'_, f64>, b: &[f64]) -> Vec<f64> {
    let n = a.ncols();
    let svd = thin_svd(a);
    let (u, s, v) = (&svd.u, &svd.s, &svd.v);
    let mut x = vec![0.0; n];
    let tol = f64::EPSILON * a.nrows().max(n) as f64 * s.first().copied().unwrap_or(0.0);
    for (k, &sk) in s.iter().enumerate() {
        if sk > tol && sk > 0.0 {
            let ub: f64 = u.col(k).iter().zip(b).map(|(x, y)| x * y).sum();
            let c = ub / sk;
            for (j, xj) in x.iter_mut().enumerate() {
                *xj += c * v[(j, k)];
            }
        }
    }
    x
}

/// A thin SVD `a = u diag(s) vᵀ`, singular values non-increasing.
pub(crate) struct ThinSvd {
    pub u: Mat<f64>,
    pub s: Vec<f64>,
    pub v: Mat<f64>,
}

/// Thin SVD through faer's low-level routine with `Par::Seq` (these matrices are tiny and the
/// solvers run inside a parallel loop over blocks).
pub(crate) fn thin_svd(a: MatRef<'_, f64>) -> ThinSvd {
    use faer::dyn_stack::{MemBuffer, MemStack};
    use faer::linalg::svd::{svd, svd_scratch, ComputeSvdVectors};
    let (m, n) = a.shape();
    let k = m.min(n);
    let mut u = Mat::zeros(m, k);
    let mut v = Mat::zeros(n, k);
    let mut s = faer::diag::Diag::<f64>::zeros(k);
    let par = faer::Par::Seq;
    let mut buf = MemBuffer::new(svd_scratch::<f64>(
        m,
        n,
        ComputeSvdVectors::Thin,
        ComputeSvdVectors::Thin,
        par,
        Default::default(),
    ));
    let ok = svd(
        a,
        s.as_mut(),
        Some(u.as_mut()),
        Some(v.as_mut()),
        par,
        MemStack::new(&mut buf),
        Default::default(),
    );
    if ok.is_err() {
        // No convergence of the SVD iteration (not expected for finite input): treat the
        // matrix as zero, which makes callers take no step.
        return ThinSvd {
            u: Mat::zeros(m, k),
            s: vec![0.0; k],
            v: Mat::zeros(n, k),
        };
    }
    let s = (0..k).map(|i| s.column_vector()[i]).collect();
    ThinSvd { u, s, v }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lstsq_matches_normal_equations_and_handles_rank_deficiency() {
        let a = faer::mat![[1.0, 2.0], [3.0, 4.0], [5.0, 7.0]];
        let b = [1.0, -1.0, 2.0];
        let x = lstsq_min_norm(a.as_ref(), &b);
        // Oracle: normal equations solved by faer's dense LU.
        let ata = a.transpose() * &a;
        let atb = a.transpose() * faer::col![1.0, -1.0, 2.0];
        use faer::linalg::solvers::Solve;
        let xe = ata.partial_piv_lu().solve(&atb);
        for j in 0..2 {
            assert!((x[j] - xe[j]).abs() < 1e-12, "{x:?} vs {xe:?}");
        }
        // Rank one: minimum-norm solution of [1 1] x = 2 is (1, 1).
        let a = faer::mat![[1.0, 1.0], [2.0, 2.0]];
        let x = lstsq_min_norm(a.as_ref(), &[2.0, 4.0]);
        assert!(
            (x[0] - 1.0).abs() < 1e-12 && (x[1] - 1.0).abs() < 1e-12,
            "{x:?}"
        );
    }

    #[test]
    fn stop_display_and_success() {
        assert_eq!(
            NlsStop::StencilFailure.to_string(),
            "stencil failure at the finest scale"
        );
        assert!(!NlsStop::NoProgress.is_success());
        assert!(!NlsStop::MaxIter.is_success());
        assert!(NlsStop::AllFixed.is_success());
    }

    #[test]
    fn solvers_are_send_sync() {
        fn assert_send_sync<T: Send + Sync>() {}
        assert_send_sync::<ImplicitFiltering>();
        assert_send_sync::<TrustRegionReflective>();
        assert_send_sync::<NlsResult>();
    }
}
