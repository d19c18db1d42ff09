//! Linear least-squares solvers for the image step: LSQR, CGLS, hybrid LSQR, IRN and FISTA.
//!
//! Every solver minimizes a (regularized) linear least-squares functional
//!
//! ```text
//!     min_x ||A x - b||^2 + regularization(x)
//! ```
//!
//! for an operator `A` given as a [`LinearOperator`], and implements the one trait
//! [`LinearSolver`], so the BCD driver can take any of them (or the run-time choice
//! [`LinearMethod`]).
//!
//! | Solver | Regularization | Stopping (default) | IR Tools name |
//! |---|---|---|---|
//! | [`Lsqr`] | none (semi-convergence) | max iterations, `||A^T r||` tolerance | `IRlsqr` / LSQR |
//! | [`Cgls`] | none (semi-convergence) | max iterations, `||A^T r||` tolerance | `IRcgls` |
//! | [`HybridLsqr`] | Tikhonov on the Krylov subspace, λ by weighted GCV with the adaptive weight (or the capped adaptive weight, a fixed weight, modified GCV, plain GCV, discrepancy, fixed λ) | GCV flat / GCV minimum | `IRhybrid_lsqr` |
//! | [`Irn`] | ℓ1 by iteratively reweighted norms | outer stabilisation | `IRirn` |
//! | [`Fista`] | box constraint (default `x >= 0`), optional Tikhonov or ℓ1 | relative change | `IRfista` |
//!
//! A solve takes a [`LinearProblem`] (the operator, `b`, an optional warm start `x0`, an optional
//! true solution `x_true` for error histories, and the [`Par`] to use) and an
//! [`Observer`] of [`LinearRecord`]s. It returns a [`LinearResult`]: the solution and a
//! [`LinearInfo`] with the per-iteration history, the [`LinearStop`] reason, the iterate at the
//! stopping rule, the best iterate against `x_true` and the operator application counts.
//! Not converging is a stop reason inside `Ok`; `Err` is reserved for bad input (and for
//! non-finite values produced by the operator).
//!
//! # Example
//! ```
//! use tomocal::linear::{HybridLsqr, LinearProblem, LinearSolver};
//! use tomocal::observe::NoObserver;
//! let a = faer::Mat::<f64>::from_fn(30, 10, |i, j| 1.0 / (1.0 + i as f64 + j as f64));
//! let x_true: Vec<f64> = (0..10).map(|j| (j as f64 * 0.3).sin()).collect();
//! let mut b = vec![0.0; 30];
//! tomocal::LinearOperator::apply(&a, &x_true, &mut b, tomocal::Par::Seq);
//! let problem = LinearProblem::new(&a, &b).with_x_true(&x_true);
//! let result = HybridLsqr::default().solve(&problem, &mut NoObserver).unwrap();
//! assert_eq!(result.info.history.len(), result.info.iterations);
//! assert!(result.info.history.last().unwrap().rel_residual < 1e-3);
//! ```
//!
//! # References
//! - C. C. Paige and M. A. Saunders, *LSQR: An algorithm for sparse linear equations and sparse
//!   least squares*, ACM TOMS 8 (1982) 43–71.
//! - J. Chung, J. G. Nagy and D. P. O'Leary, *A weighted-GCV method for Lanczos-hybrid
//!   regularization*, ETNA 28 (2008) 149–167.
//! - P. Rodríguez and B. Wohlberg, *An efficient algorithm for sparse representations with ℓp
//!   data fidelity term*, Proc. 4th IEEE Andean Technical Conference (ANDESCON), 2008.
//! - A. Beck and M. Teboulle, *A fast iterative shrinkage-thresholding algorithm for linear
//!   inverse problems*, SIAM J. Imaging Sci. 2 (2009) 183–202.
//! - S. Gazzola, P. C. Hansen and J. G. Nagy, *IR Tools: a MATLAB package of iterative
//!   regularization methods and large-scale test problems*, Numer. Algorithms 81 (2019) 773–811.

use std::fmt;

use crate::error::{ensure_finite, ensure_len, Error, Result};
use crate::linop::{AdjointCheck, LinearOperator};
use crate::observe::{Control, Observer};
use faer::Par;

mod bidiag;
mod cgls;
mod fista;
mod gcv;
mod hybrid;
mod irn;
mod lsqr;

pub use cgls::{Cgls, CglsOptions};
pub use fista::{Fista, FistaOptions, Penalty};
pub use hybrid::{GcvStop, HybridLsqr, HybridLsqrOptions};
pub use irn::{Irn, IrnOptions};
pub use lsqr::{Lsqr, LsqrOptions};

/// A linear least-squares problem `min ||A x - b||`: borrowed operator and data.
///
/// Build it with [`LinearProblem::new`] and the `with_*` setters. The default parallelism is
/// `Par::rayon(0)` (all threads of the current rayon pool); use [`LinearProblem::with_par`] to
/// change it.
///
/// # Example
/// ```
/// use tomocal::linear::LinearProblem;
/// let a = faer::mat![[1.0, 0.0], [0.0, 2.0]];
/// let b = [1.0, 2.0];
/// let x0 = [0.5, 0.5];
/// let p = LinearProblem::new(&a, &b).with_x0(&x0).with_par(tomocal::Par::Seq);
/// assert!(p.validate().is_ok());
/// assert!(LinearProblem::new(&a, &[1.0]).validate().is_err());
/// ```
#[derive(Clone, Copy)]
pub struct LinearProblem<'a> {
    /// The operator `A`.
    pub op: &'a dyn LinearOperator,
    /// The right-hand side `b` (length `A.nrows()`).
    pub b: &'a [f64],
    /// Optional starting guess (warm start), length `A.ncols()`; zero when `None`.
    pub x0: Option<&'a [f64]>,
    /// Optional true solution, for the relative error per iteration and the best iterate.
    pub x_true: Option<&'a [f64]>,
    /// Parallelism passed to every operator application.
    pub par: Par,
    /// A dot test of `op` run by [`LinearProblem::validate`] (so before every solve), when set.
    pub adjoint_check: Option<AdjointCheck>,
}

impl fmt::Debug for LinearProblem<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("LinearProblem")
            .field("nrows", &self.op.nrows())
            .field("ncols", &self.op.ncols())
            .field("x0", &self.x0.is_some())
            .field("x_true", &self.x_true.is_some())
            .field("par", &self.par)
            .finish()
    }
}

impl<'a> LinearProblem<'a> {
    /// The problem `min ||A x - b||` from zero, without a true solution, with `Par::rayon(0)`.
    pub fn new(op: &'a dyn LinearOperator, b: &'a [f64]) -> Self {
        Self {
            op,
            b,
            x0: None,
            x_true: None,
            par: Par::rayon(0),
            adjoint_check: None,
        }
    }

    /// Runs `check` (a dot test of the operator) before solving: a user-supplied operator whose
    /// `apply_adjoint` is not the adjoint of `apply` then fails with
    /// [`Error::AdjointMismatch`] instead of converging to a wrong answer.
    ///
    /// # Example
    /// ```
    /// use tomocal::linear::{LinearProblem, LinearSolver, Lsqr};
    /// use tomocal::linop::{AdjointCheck, LinearOperator};
    /// use tomocal::Par;
    /// /// A x = 2 x, with a wrong adjoint (A^T y = y).
    /// struct Wrong;
    /// impl LinearOperator for Wrong {
    ///     fn nrows(&self) -> usize { 3 }
    ///     fn ncols(&self) -> usize { 3 }
    ///     fn apply(&self, x: &[f64], out: &mut [f64], _: Par) {
    ///         out.iter_mut().zip(x).for_each(|(o, v)| *o = 2.0 * v);
    ///     }
    ///     fn apply_adjoint(&self, y: &[f64], out: &mut [f64], _: Par) { out.copy_from_slice(y) }
    /// }
    /// let b = [1.0, 2.0, 3.0];
    /// let p = LinearProblem::new(&Wrong, &b).with_adjoint_check(AdjointCheck::default());
    /// let e = Lsqr::default().solve(&p, &mut tomocal::observe::NoObserver).unwrap_err();
    /// assert!(matches!(e, tomocal::Error::AdjointMismatch { .. }));
    /// ```
    pub fn with_adjoint_check(mut self, check: AdjointCheck) -> Self {
        self.adjoint_check = Some(check);
        self
    }

    /// Sets the starting guess (warm start).
    pub fn with_x0(mut self, x0: &'a [f64]) -> Self {
        self.x0 = Some(x0);
        self
    }

    /// Sets the true solution (enables `rel_error` in the history and [`LinearInfo::best`]).
    pub fn with_x_true(mut self, x_true: &'a [f64]) -> Self {
        self.x_true = Some(x_true);
        self
    }

    /// Sets the parallelism.
    pub fn with_par(mut self, par: Par) -> Self {
        self.par = par;
        self
    }

    /// Number of unknowns (`A.ncols()`).
    pub fn n(&self) -> usize {
        self.op.ncols()
    }

    /// Checks the dimensions and that `b`, `x0` and `x_true` are finite, and runs the dot test
    /// when one is set ([`LinearProblem::with_adjoint_check`]).
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for an operator with no rows or columns,
    /// [`Error::DimensionMismatch`] naming `b`, `x0` or `x_true`, [`Error::NonFinite`] naming the
    /// first NaN or infinity, and the errors of [`AdjointCheck::run`].
    pub fn validate(&self) -> Result<()> {
        let (m, n) = (self.op.nrows(), self.op.ncols());
        if m == 0 || n == 0 {
            return Err(Error::InvalidOption {
                option: "operator",
                value: format!("{m} x {n}"),
                expected: "an operator with at least one row and one column",
            });
        }
        ensure_len("b", m, self.b.len())?;
        ensure_finite("b", self.b)?;
        ensure_finite_norm("b", self.b)?;
        if let Some(x0) = self.x0 {
            ensure_len("x0", n, x0.len())?;
            ensure_finite("x0", x0)?;
            ensure_finite_norm("x0", x0)?;
        }
        if let Some(xt) = self.x_true {
            ensure_len("x_true", n, xt.len())?;
            ensure_finite("x_true", xt)?;
            ensure_finite_norm("x_true", xt)?;
        }
        if let Some(check) = &self.adjoint_check {
            check.run("A", self.op, self.par)?;
        }
        Ok(())
    }
}

/// One iteration's row of the history (also what an [`Observer`] sees).
///
/// # Example
/// ```
/// use tomocal::linear::{LinearProblem, LinearRecord, LinearSolver, Lsqr};
/// use tomocal::observe::{from_fn, Control};
/// let a = faer::mat![[1.0, 1.0], [1.0, 2.0], [1.0, 3.0]];
/// let b = [1.0, 2.0, 2.0];
/// let mut seen: Vec<LinearRecord> = Vec::new();
/// let mut obs = from_fn(|r: &LinearRecord| { seen.push(*r); Control::Continue });
/// let res = Lsqr::default().solve(&LinearProblem::new(&a, &b), &mut obs)?;
/// // the observer saw exactly the history, numbered from 1
/// assert_eq!(seen, res.info.history);
/// assert_eq!(seen[0].iter, 1);
/// // LSQR's residual never grows; no regularization parameter applies
/// assert!(seen.windows(2).all(|w| w[1].rel_residual <= w[0].rel_residual));
/// assert!(seen.iter().all(|r| r.reg_param.is_none() && r.rel_error.is_none()));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearRecord {
    /// Iteration number, from 1 (for [`Irn`], counted over all inner iterations).
    pub iter: usize,
    /// `||b - A x_k|| / ||b||` (for the Krylov solvers, the value from the recurrences/projected
    /// problem, exact in exact arithmetic).
    pub rel_residual: f64,
    /// `||x_k||`.
    pub sol_norm: f64,
    /// `||x_k - x_true|| / ||x_true||` when a true solution was given (the absolute error when
    /// `x_true` is zero).
    pub rel_error: Option<f64>,
    /// The regularization parameter λ used at this iteration, where one applies.
    pub reg_param: Option<f64>,
    /// The GCV stopping-function value, for the GCV-based parameter choices.
    pub gcv_value: Option<f64>,
}

/// An iterate kept by the solver (the one at the stopping rule, or the best one).
///
/// # Example
/// ```
/// use tomocal::linear::{Cgls, CglsOptions, LinearProblem, LinearSolver};
/// use tomocal::observe::NoObserver;
/// let a = faer::mat![[1.0, 1.0], [1.0, 2.0], [1.0, 3.0]];
/// let b = [1.0, 2.0, 2.0];
/// let x_true = [2.0 / 3.0, 0.5]; // the least-squares solution
/// let p = LinearProblem::new(&a, &b).with_x_true(&x_true);
/// let res = Cgls::new(CglsOptions { max_iter: 1, ..Default::default() })?
///     .solve(&p, &mut NoObserver)?;
/// // the iterate at the stop is the returned one; the best against x_true is at most as far
/// assert_eq!((res.info.at_stop.iter, &res.info.at_stop.x), (1, &res.x));
/// let best = res.info.best.unwrap();
/// assert!(best.rel_error.unwrap() <= res.info.at_stop.rel_error.unwrap());
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    /// Its iteration number (0 for the starting guess).
    pub iter: usize,
    /// The iterate.
    pub x: Vec<f64>,
    /// Its relative error, when `x_true` was given.
    pub rel_error: Option<f64>,
    /// Its regularization parameter, where one applies.
    pub reg_param: Option<f64>,
}

/// Operator applications spent by a solve.
///
/// # Example
/// ```
/// use tomocal::linear::{LinearProblem, LinearSolver, Lsqr, LsqrOptions};
/// use tomocal::observe::NoObserver;
/// let a = faer::mat![[1.0, 1.0], [1.0, 2.0], [1.0, 3.0]];
/// let b = [1.0, 2.0, 2.0];
/// let lsqr = Lsqr::new(LsqrOptions { max_iter: 2, ..Default::default() })?;
/// let info = lsqr.solve(&LinearProblem::new(&a, &b), &mut NoObserver)?.info;
/// // one forward and one adjoint product per iteration, plus the adjoint that starts the
/// // bidiagonalization
/// assert_eq!((info.counts.forward, info.counts.adjoint), (2, 3));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct OpCounts {
    /// Number of `A x` products.
    pub forward: usize,
    /// Number of `A^T y` products.
    pub adjoint: usize,
}

/// Why a linear solve ended.
///
/// # Example
/// ```
/// use tomocal::linear::{LinearProblem, LinearRecord, LinearSolver, LinearStop, Lsqr};
/// use tomocal::observe::{from_fn, Control};
/// let a = faer::mat![[1.0, 1.0], [1.0, 2.0], [1.0, 3.0]];
/// let b = [1.0, 2.0, 2.0];
/// // an observer that stops the run after its first record
/// let mut stop_at_once = from_fn(|_: &LinearRecord| Control::Stop);
/// let res = Lsqr::default().solve(&LinearProblem::new(&a, &b), &mut stop_at_once)?;
/// assert_eq!((res.info.stop, res.info.iterations), (LinearStop::Cancelled, 1));
/// assert!(!res.info.stop.is_success());
/// assert_eq!(res.info.stop.to_string(), "cancelled by the observer");
/// # Ok::<(), tomocal::Error>(())
/// ```
#[non_exhaustive]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinearStop {
    /// The iteration budget was used up (semi-convergent methods end this way by design).
    MaxIter,
    /// The GCV stopping function became flat (IR Tools' `GCVflatTol`).
    GcvFlat,
    /// The GCV stopping function has a minimum followed by larger values (IR Tools'
    /// "increasing GCV minima").
    GcvMinimum,
    /// The residual norm stabilized (IR Tools' `resflat`).
    ResidualFlat,
    /// The discrepancy principle `||r|| / ||b|| <= eta * noise_level` holds.
    Discrepancy,
    /// The relative residual fell below the tolerance.
    ResidualTol,
    /// The relative normal-equation residual `||A^T r||` fell below the tolerance.
    NormalEqTol,
    /// The relative change of the iterate fell below the tolerance.
    RelChange,
    /// The Golub–Kahan (or CG) recurrence broke down: an invariant Krylov subspace was found and
    /// the iterate solves the (projected) problem exactly.
    Breakdown,
    /// The IRN iterate is exactly zero, so no weights can be formed.
    ZeroSolution,
    /// The observer returned [`Control::Stop`].
    Cancelled,
}

impl LinearStop {
    /// True for the stops of a stopping rule or an exact solution; false for [`LinearStop::MaxIter`]
    /// and [`LinearStop::Cancelled`].
    ///
    /// # Example
    /// ```
    /// use tomocal::linear::LinearStop;
    /// assert!(LinearStop::GcvFlat.is_success());
    /// assert!(!LinearStop::MaxIter.is_success());
    /// ```
    pub fn is_success(&self) -> bool {
        !matches!(self, LinearStop::MaxIter | LinearStop::Cancelled)
    }
}

impl fmt::Display for LinearStop {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = match self {
            LinearStop::MaxIter => "reached maximum number of iterations",
            LinearStop::GcvFlat => "GCV curve too flat",
            LinearStop::GcvMinimum => "increasing GCV minima",
            LinearStop::ResidualFlat => "the residual norm stabilizes",
            LinearStop::Discrepancy => "discrepancy principle satisfied",
            LinearStop::ResidualTol => "relative residual below tolerance",
            LinearStop::NormalEqTol => "normal-equation residual below tolerance",
            LinearStop::RelChange => "relative change of the iterate below tolerance",
            LinearStop::Breakdown => "breakdown of the Krylov recurrence (invariant subspace)",
            LinearStop::ZeroSolution => "the solution is zero",
            LinearStop::Cancelled => "cancelled by the observer",
        };
        f.write_str(s)
    }
}

/// Diagnostics of a linear solve.
///
/// # Example
/// ```
/// use tomocal::linear::{LinearProblem, LinearSolver, Lsqr, LsqrOptions};
/// use tomocal::observe::NoObserver;
/// let a = faer::mat![[1.0, 1.0], [1.0, 2.0], [1.0, 3.0]];
/// let b = [1.0, 2.0, 2.0];
/// let lsqr = Lsqr::new(LsqrOptions { max_iter: 1, ..Default::default() })?;
/// let info = lsqr.solve(&LinearProblem::new(&a, &b), &mut NoObserver)?.info;
/// assert_eq!((info.solver, info.iterations, info.history.len()), ("LSQR", 1, 1));
/// assert!(info.best.is_none()); // no x_true given
/// assert!(info.to_string().starts_with("LSQR: reached maximum number of iterations after 1"));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct LinearInfo {
    /// The solver's name.
    pub solver: &'static str,
    /// Iterations performed (equals `history.len()`).
    pub iterations: usize,
    /// Why it stopped.
    pub stop: LinearStop,
    /// One record per iteration.
    pub history: Vec<LinearRecord>,
    /// The iterate selected by the stopping rule (IR Tools' `StopReg`); it is the returned `x`
    /// unless [`HybridLsqrOptions::no_stop`] asked to keep iterating.
    pub at_stop: Snapshot,
    /// The iterate with the smallest error against `x_true` (IR Tools' `BestReg`), when given.
    pub best: Option<Snapshot>,
    /// Operator applications spent (including norm estimates and residuals of `x0`).
    pub counts: OpCounts,
}

impl fmt::Display for LinearInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: {} after {} iterations ({} forward, {} adjoint)",
            self.solver, self.stop, self.iterations, self.counts.forward, self.counts.adjoint
        )?;
        if let Some(last) = self.history.last() {
            write!(f, "; rel. residual {:.3e}", last.rel_residual)?;
        }
        if self.at_stop.iter != self.iterations {
            write!(f, "; returned iterate {}", self.at_stop.iter)?;
        }
        if let Some(l) = self.at_stop.reg_param {
            write!(f, "; lambda {l:.3e}")?;
        }
        if let Some(e) = self.at_stop.rel_error {
            write!(f, "; rel. error {e:.4}")?;
        }
        if let Some(best) = &self.best {
            if let Some(e) = best.rel_error {
                write!(f, " (best {e:.4} at iteration {})", best.iter)?;
            }
        }
        Ok(())
    }
}

/// The result of a linear solve: the solution and its diagnostics.
///
/// # Example
/// ```
/// use tomocal::linear::{LinearProblem, LinearSolver, Lsqr};
/// use tomocal::observe::NoObserver;
/// let a = faer::mat![[1.0, 1.0], [1.0, 2.0], [1.0, 3.0]];
/// let b = [1.0, 2.0, 2.0];
/// let res = Lsqr::default().solve(&LinearProblem::new(&a, &b), &mut NoObserver)?;
/// assert_eq!(res.x.len(), 2);
/// assert_eq!(res.x, res.info.at_stop.x);
/// assert!(res.info.stop.is_success()); // converged (LSQR solves a 2-column problem exactly)
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct LinearResult {
    /// The solution (the iterate at the stopping rule, or the last one with `no_stop`).
    pub x: Vec<f64>,
    /// Diagnostics and history.
    pub info: LinearInfo,
}

/// A solver of linear least-squares problems. All implementors are `Send + Sync`.
///
/// `solve` validates the options and the problem first, then iterates; every iteration is
/// recorded in the history and shown to `observer`, which may cancel the run.
///
/// # Errors
/// Invalid options ([`Error::InvalidOption`]), inconsistent lengths
/// ([`Error::DimensionMismatch`]), non-finite input or a non-finite value produced by the
/// operator ([`Error::NonFinite`]). Non-convergence is never an error.
///
/// # Example
/// ```
/// use tomocal::linear::{Cgls, HybridLsqr, LinearMethod, LinearProblem, LinearSolver, Lsqr};
/// use tomocal::observe::NoObserver;
/// // any solver through the one trait: a consistent, well-conditioned system
/// let a = faer::mat![[2.0, 0.0], [0.0, 1.0], [1.0, 1.0]];
/// let b = [2.0, 3.0, 4.0]; // x = (1, 3)
/// let method = LinearMethod::Cgls(Cgls::default());
/// let solvers: [&dyn LinearSolver; 3] = [&Lsqr::default(), &Cgls::default(), &method];
/// for s in solvers {
///     let x = s.solve(&LinearProblem::new(&a, &b), &mut NoObserver)?.x;
///     assert!((x[0] - 1.0).abs() < 1e-10 && (x[1] - 3.0).abs() < 1e-10, "{}", s.name());
/// }
/// assert_eq!(HybridLsqr::default().name(), "hybrid LSQR");
/// # Ok::<(), tomocal::Error>(())
/// ```
pub trait LinearSolver: Send + Sync {
    /// Short name of the method.
    fn name(&self) -> &'static str;
    /// Solves `problem`, reporting each iteration to `observer`.
    fn solve(
        &self,
        problem: &LinearProblem,
        observer: &mut dyn Observer<LinearRecord>,
    ) -> Result<LinearResult>;
}

/// How the Tikhonov parameter λ of [`HybridLsqr`] (and of the inner solves of [`Irn`]) is chosen
/// at each iteration, on the projected problem.
///
/// With the SVD `B_k = U Σ V^T` of the bidiagonal and `b̂ = U^T (β₁ e₁)`, the (weighted) GCV
/// function of the projected problem is
///
/// ```text
///              Σ_{i≤k} (λ² b̂_i / (σ_i² + λ²))² + b̂_{k+1}²
/// G_ω(λ) = ─────────────────────────────────────────────
///              ((k + 1) − ω Σ_{i≤k} σ_i² / (σ_i² + λ²))²
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RegParam {
    /// A fixed λ ≥ 0 (λ = 0 is plain LSQR on the Krylov subspace).
    Fixed(f64),
    /// Plain GCV (ω = 1) on the projected problem.
    Gcv,
    /// Weighted GCV (Chung, Nagy and O'Leary 2008) with the given weight.
    WeightedGcv(GcvWeight),
    /// Modified GCV: denominator `(m − Σ σ_i²/(σ_i² + λ²))²` with `m` the length of `b`. Good
    /// on well-conditioned consistent problems, but it fits model error and diverges on
    /// inconsistent data (relative error 18.5 on the spine's nominal-geometry start); see
    /// [`HybridLsqr`], *Choosing the λ rule*.
    ModifiedGcv,
    /// The discrepancy principle: λ updated by IR Tools' secant rule until
    /// `||r_k|| / ||b|| < eta * noise_level`; `noise_level = ||e|| / ||b||`.
    Discrepancy {
        /// Relative noise level `||e|| / ||b||`, in (0, 1).
        noise_level: f64,
        /// Safety factor η ≥ 1 (IR Tools: 1.01).
        eta: f64,
    },
}

/// The weight ω of weighted GCV.
///
/// A weight ω < 1 lowers the λ that the weighted GCV function `G_ω` picks (less
/// regularization), ω = 1 is plain projected GCV. For an `m × n` operator the identity
/// `(k+1) − ω·trace = ((k+1)/m)·(m − (ω m/(k+1))·trace)` shows what a weight means on the full
/// problem: each unit of projected trace is charged `ω m/(k+1)` of the `m` residual degrees of
/// freedom, so ω = (k+1)/m is [`RegParam::ModifiedGcv`], and at full Krylov dimension (`k = n`,
/// `m > n`) the weight ω = (n+1)/m gives exactly the standard GCV function of the full
/// Tikhonov problem, `||A x_λ − b||² / (m − trace)²`. See [`HybridLsqr`], *Choosing the λ
/// rule*, for measurements.
///
/// # Example
/// ```
/// use tomocal::linear::{GcvWeight, HybridLsqr, HybridLsqrOptions, LinearProblem, LinearSolver};
/// use tomocal::linear::RegParam;
/// use tomocal::observe::NoObserver;
/// let with = |w| HybridLsqrOptions { reg_param: RegParam::WeightedGcv(w), ..Default::default() };
/// // a fixed weight must lie in (0, 1]
/// assert!(HybridLsqr::new(with(GcvWeight::Fixed(1.5))).is_err());
/// let a = faer::Mat::<f64>::from_fn(20, 8, |i, j| 1.0 / (1.0 + i as f64 + j as f64));
/// let b = vec![1.0; 20];
/// let res = HybridLsqr::new(with(GcvWeight::Fixed(0.5)))?
///     .solve(&LinearProblem::new(&a, &b), &mut NoObserver)?;
/// // weighted GCV uses λ = 0 at the first step (as IR Tools), then a positive λ
/// assert_eq!(res.info.history[0].reg_param, Some(0.0));
/// assert!(res.info.history.iter().skip(1).all(|r| r.reg_param.unwrap() > 0.0));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GcvWeight {
    /// The adaptive weight of Chung, Nagy and O'Leary (2008), as IR Tools and HyBR compute it:
    /// at each step `ω*_k` is the weight for which `G_ω` is stationary at `λ = σ_k(B_k)`,
    /// `ω_k = min(1, ω*_k)`, and the mean of ω_2..ω_k is used (see
    /// [`HybridLsqrOptions::irtools_omega_average`]). The default.
    Adaptive,
    /// The adaptive weight of [`GcvWeight::Adaptive`] with every `ω_k` capped at
    /// `ω_full = min(1, (n+1)/m)` instead of 1: `ω_k = min(ω_full, ω*_k)`, where `n` is the
    /// number of unknowns and `m` the length of `b`. `ω_full` is the weight at which weighted
    /// GCV at full Krylov dimension is the standard GCV of the full Tikhonov problem (see the
    /// identity above), so the cap counters the over-regularization of projected GCV on
    /// overdetermined systems (`m > n`), where the `(k+1)`-dimensional projected problem
    /// counts the whole least-squares residual, `(m − n)` noise dimensions, as one
    /// observation. For `m ≤ n` the cap is 1 and this is [`GcvWeight::Adaptive`] exactly.
    ///
    /// Not the default: it meets the 10% criterion on the Shepp–Logan test problem at N = 64
    /// and stays safe on inconsistent data, but it under-regularizes smooth images on
    /// overdetermined systems (about 1.9× the adaptive rule's error on the smooth phantom at
    /// N = 64 and on the spine at N = 128); see [`HybridLsqr`].
    AdaptiveConsistent,
    /// A fixed weight ω in (0, 1].
    Fixed(f64),
}

impl RegParam {
    pub(crate) fn validate(&self) -> Result<()> {
        match *self {
            RegParam::Fixed(l) => {
                if !(l.is_finite() && l >= 0.0) {
                    return Err(Error::InvalidOption {
                        option: "reg_param",
                        value: format!("Fixed({l})"),
                        expected: "a finite lambda >= 0",
                    });
                }
            }
            RegParam::WeightedGcv(GcvWeight::Fixed(w)) => {
                if !(w.is_finite() && w > 0.0 && w <= 1.0) {
                    return Err(Error::InvalidOption {
                        option: "reg_param",
                        value: format!("WeightedGcv(Fixed({w}))"),
                        expected: "a GCV weight in (0, 1]",
                    });
                }
            }
            RegParam::Discrepancy { noise_level, eta } => {
                if !(noise_level.is_finite() && noise_level > 0.0 && noise_level < 1.0) {
                    return Err(Error::InvalidOption {
                        option: "noise_level",
                        value: noise_level.to_string(),
                        expected: "a relative noise level in (0, 1)",
                    });
                }
                if !(eta.is_finite() && eta >= 1.0) {
                    return Err(Error::InvalidOption {
                        option: "eta",
                        value: eta.to_string(),
                        expected: "a finite safety factor >= 1",
                    });
                }
            }
            RegParam::Gcv
            | RegParam::ModifiedGcv
            | RegParam::WeightedGcv(GcvWeight::Adaptive | GcvWeight::AdaptiveConsistent) => {}
        }
        Ok(())
    }

    pub(crate) fn is_gcv(&self) -> bool {
        matches!(
            self,
            RegParam::Gcv | RegParam::WeightedGcv(_) | RegParam::ModifiedGcv
        )
    }
}

/// The linear solver chosen at run time (the MATLAB `BCDlsSolver` string as an enum).
///
/// # Example
/// ```
/// use tomocal::linear::{LinearMethod, LinearProblem, LinearSolver, Lsqr};
/// use tomocal::observe::NoObserver;
/// let a = faer::mat![[2.0, 0.0], [0.0, 1.0], [0.0, 0.0]];
/// let b = [2.0, 3.0, 1.0];
/// let method = LinearMethod::Lsqr(Lsqr::default());
/// assert_eq!(method.name(), "LSQR");
/// let res = method.solve(&LinearProblem::new(&a, &b), &mut NoObserver).unwrap();
/// assert!((res.x[0] - 1.0).abs() < 1e-12 && (res.x[1] - 3.0).abs() < 1e-12);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub enum LinearMethod {
    /// [`Lsqr`].
    Lsqr(Lsqr),
    /// [`Cgls`].
    Cgls(Cgls),
    /// [`HybridLsqr`].
    HybridLsqr(HybridLsqr),
    /// [`Irn`].
    Irn(Irn),
    /// [`Fista`].
    Fista(Fista),
}

impl Default for LinearMethod {
    /// Hybrid LSQR (the paper's default image solver, with its λ rule: adaptive weighted GCV).
    fn default() -> Self {
        LinearMethod::HybridLsqr(HybridLsqr::default())
    }
}

impl LinearSolver for LinearMethod {
    fn name(&self) -> &'static str {
        match self {
            LinearMethod::Lsqr(s) => s.name(),
            LinearMethod::Cgls(s) => s.name(),
            LinearMethod::HybridLsqr(s) => s.name(),
            LinearMethod::Irn(s) => s.name(),
            LinearMethod::Fista(s) => s.name(),
        }
    }

    fn solve(
        &self,
        problem: &LinearProblem,
        observer: &mut dyn Observer<LinearRecord>,
    ) -> Result<LinearResult> {
        match self {
            LinearMethod::Lsqr(s) => s.solve(problem, observer),
            LinearMethod::Cgls(s) => s.solve(problem, observer),
            LinearMethod::HybridLsqr(s) => s.solve(problem, observer),
            LinearMethod::Irn(s) => s.solve(problem, observer),
            LinearMethod::Fista(s) => s.solve(problem, observer),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Shared internals.

pub(crate) fn check_max_iter(option: &'static str, max_iter: usize) -> Result<()> {
    if max_iter == 0 {
        return Err(Error::InvalidOption {
            option,
            value: "0".into(),
            expected: "at least 1 iteration",
        });
    }
    Ok(())
}

pub(crate) fn check_tol(option: &'static str, tol: f64) -> Result<()> {
    if !(tol.is_finite() && tol >= 0.0) {
        return Err(Error::InvalidOption {
            option,
            value: tol.to_string(),
            expected: "a finite tolerance >= 0",
        });
    }
    Ok(())
}

pub(crate) fn check_noise(noise_level: Option<f64>, eta: f64) -> Result<()> {
    if let Some(nl) = noise_level {
        RegParam::Discrepancy {
            noise_level: nl,
            eta,
        }
        .validate()?;
    }
    Ok(())
}

/// [`Error::NonFinite`] when the norm of finite values overflows (entries near `f64::MAX`):
/// no solver can form residuals of such a vector.
pub(crate) fn ensure_finite_norm(what: &str, v: &[f64]) -> Result<()> {
    // the solvers square the data: the sum of squares itself must be finite
    let norm = crate::linop::dot(v, v).sqrt();
    if norm.is_finite() {
        Ok(())
    } else {
        Err(Error::NonFinite {
            what: format!("the norm of {what} (its entries are too large: rescale {what})"),
            index: 0,
            value: norm,
        })
    }
}

/// Returns `Error::NonFinite` when `value` is not finite (a value produced by the operator).
pub(crate) fn ensure_finite_scalar(what: &str, iter: usize, value: f64) -> Result<()> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(Error::NonFinite {
            what: format!(
                "{what} at iteration {iter} (check the operator, and the scale of b and x0)"
            ),
            index: 0,
            value,
        })
    }
}

/// Records the history, tracks the best iterate and talks to the observer.
pub(crate) struct Tracker<'a, 'o> {
    observer: &'o mut dyn Observer<LinearRecord>,
    x_true: Option<&'a [f64]>,
    true_norm: f64,
    pub(crate) history: Vec<LinearRecord>,
    pub(crate) best: Option<Snapshot>,
}

impl<'a, 'o> Tracker<'a, 'o> {
    pub(crate) fn new(
        name: &str,
        problem: &LinearProblem<'a>,
        observer: &'o mut dyn Observer<LinearRecord>,
        capacity: usize,
    ) -> Self {
        observer.on_start(name);
        let true_norm = problem.x_true.map_or(0.0, crate::linop::norm2);
        Self {
            observer,
            x_true: problem.x_true,
            true_norm,
            history: Vec::with_capacity(capacity.min(1 << 16)),
            best: None,
        }
    }

    /// Relative error of `x` (absolute when `x_true` is zero).
    pub(crate) fn rel_error(&self, x: &[f64]) -> Option<f64> {
        self.x_true.map(|xt| {
            let e = x
                .iter()
                .zip(xt)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                .sqrt();
            if self.true_norm > 0.0 {
                e / self.true_norm
            } else {
                e
            }
        })
    }

    /// Appends the record of iterate `x` and returns the observer's decision.
    pub(crate) fn record(
        &mut self,
        x: &[f64],
        rel_residual: f64,
        reg_param: Option<f64>,
        gcv_value: Option<f64>,
    ) -> Control {
        let iter = self.history.len() + 1;
        let (sol_sq, err_sq) = match self.x_true {
            Some(xt) => x.iter().zip(xt).fold((0.0, 0.0), |(s, e), (a, t)| {
                (s + a * a, e + (a - t) * (a - t))
            }),
            None => (x.iter().map(|a| a * a).sum::<f64>(), 0.0),
        };
        let rel_error = self.x_true.map(|_| {
            if self.true_norm > 0.0 {
                err_sq.sqrt() / self.true_norm
            } else {
                err_sq.sqrt()
            }
        });
        if let Some(e) = rel_error {
            let better = self
                .best
                .as_ref()
                .is_none_or(|b| b.rel_error.is_none_or(|be| e < be));
            if better {
                match &mut self.best {
                    Some(b) => {
                        b.iter = iter;
                        b.x.copy_from_slice(x);
                        b.rel_error = Some(e);
                        b.reg_param = reg_param;
                    }
                    None => {
                        self.best = Some(Snapshot {
                            iter,
                            x: x.to_vec(),
                            rel_error: Some(e),
                            reg_param,
                        })
                    }
                }
            }
        }
        let rec = LinearRecord {
            iter,
            rel_residual,
            sol_norm: sol_sq.sqrt(),
            rel_error,
            reg_param,
            gcv_value,
        };
        self.history.push(rec);
        self.observer.on_iter(&rec)
    }

    /// Builds the info, telling the observer the run is over.
    pub(crate) fn finish(
        self,
        solver: &'static str,
        stop: LinearStop,
        at_stop: Snapshot,
        counts: OpCounts,
    ) -> LinearInfo {
        self.observer.on_finish(&stop);
        LinearInfo {
            solver,
            iterations: self.history.len(),
            stop,
            history: self.history,
            at_stop,
            best: self.best,
            counts,
        }
    }

    /// A snapshot of `x` at iteration `iter` with the recorded error and λ of that iteration.
    pub(crate) fn snapshot(&self, iter: usize, x: Vec<f64>) -> Snapshot {
        let (rel_error, reg_param) = if iter == 0 {
            (self.rel_error(&x), None)
        } else {
            let r = &self.history[iter - 1];
            (r.rel_error, r.reg_param)
        };
        Snapshot {
            iter,
            x,
            rel_error,
            reg_param,
        }
    }

    pub(crate) fn len(&self) -> usize {
        self.history.len()
    }
}

/// `r = b - A x0` (or `b` when `x0` is `None`); counts the forward product.
pub(crate) fn initial_residual(
    problem: &LinearProblem,
    x0: Option<&[f64]>,
    counts: &mut OpCounts,
) -> Result<Vec<f64>> {
    let mut r = crate::limits::zeros(problem.b.len(), "residual")?;
    match x0 {
        Some(x0) if x0.iter().any(|&v| v != 0.0) => {
            problem.op.apply(x0, &mut r, problem.par);
            counts.forward += 1;
            for (ri, bi) in r.iter_mut().zip(problem.b) {
                *ri = bi - *ri;
            }
        }
        _ => r.copy_from_slice(problem.b),
    }
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solvers_are_send_sync() {
        fn assert_send_sync<T: Send + Sync>() {}
        assert_send_sync::<Lsqr>();
        assert_send_sync::<Cgls>();
        assert_send_sync::<HybridLsqr>();
        assert_send_sync::<Irn>();
        assert_send_sync::<Fista>();
        assert_send_sync::<LinearMethod>();
        assert_send_sync::<LinearResult>();
    }

    #[test]
    fn stop_display_is_readable_and_success_flags() {
        assert_eq!(LinearStop::GcvFlat.to_string(), "GCV curve too flat");
        assert!(LinearStop::Breakdown.is_success());
        assert!(!LinearStop::Cancelled.is_success());
    }

    #[test]
    fn reg_param_validation_names_the_value() {
        let e = RegParam::Fixed(-1.0).validate().unwrap_err();
        assert!(e.to_string().contains("Fixed(-1)"), "{e}");
        assert!(RegParam::WeightedGcv(GcvWeight::Fixed(0.0))
            .validate()
            .is_err());
        assert!(RegParam::Discrepancy {
            noise_level: 0.01,
            eta: 0.5
        }
        .validate()
        .is_err());
        assert!(RegParam::Fixed(0.0).validate().is_ok());
    }
}
