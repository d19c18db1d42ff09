//! LSQR (Paige and Saunders 1982).

use super::bidiag::GolubKahan;
use super::{
    check_max_iter, check_noise, check_tol, initial_residual, LinearProblem, LinearRecord,
    LinearResult, LinearSolver, LinearStop, OpCounts, Tracker,
};
use crate::error::Result;
use crate::limits::zeros;
use crate::observe::{Control, Observer};

/// Options of [`Lsqr`].
///
/// | Name | Default | Meaning | Range |
/// |---|---|---|---|
/// | `max_iter` | 100 | iteration budget | ≥ 1 |
/// | `reorth` | `false` | full reorthogonalization of both Golub–Kahan bases (memory `(m+n)·max_iter`) | |
/// | `res_tol` | 0 (off) | stop when `||r_k|| / ||b|| <= res_tol` | ≥ 0 |
/// | `ne_tol` | 1e-12 | stop when `||A^T r_k|| / ||A^T r_0|| <= ne_tol` (IR Tools' `NE_Rtol`) | ≥ 0 |
/// | `noise_level` | `None` | relative noise level for the discrepancy stop `||r_k||/||b|| <= eta·noise_level` | (0, 1) |
/// | `eta` | 1.01 | discrepancy safety factor | ≥ 1 |
///
/// # Example
/// ```
/// use tomocal::linear::{LinearProblem, LinearSolver, LinearStop, Lsqr, LsqrOptions};
/// use tomocal::observe::NoObserver;
/// let o = LsqrOptions::default();
/// assert_eq!((o.max_iter, o.ne_tol, o.res_tol, o.noise_level), (100, 1e-12, 0.0, None));
/// // with a budget of one iteration LSQR is one step of steepest descent: it stops on MaxIter
/// let a = faer::mat![[1.0, 1.0], [1.0, 2.0], [1.0, 3.0]];
/// let b = [1.0, 2.0, 2.0];
/// let one = Lsqr::new(LsqrOptions { max_iter: 1, ..o.clone() })?;
/// let res = one.solve(&LinearProblem::new(&a, &b), &mut NoObserver)?;
/// assert_eq!((res.info.iterations, res.info.stop), (1, LinearStop::MaxIter));
/// // a noise level must be a fraction in (0, 1)
/// assert!(Lsqr::new(LsqrOptions { noise_level: Some(1.5), ..o }).is_err());
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct LsqrOptions {
    /// Maximum number of iterations.
    pub max_iter: usize,
    /// Reorthogonalize both Golub–Kahan bases.
    pub reorth: bool,
    /// Relative residual tolerance (0 disables it).
    pub res_tol: f64,
    /// Relative normal-equation residual tolerance (0 disables it).
    pub ne_tol: f64,
    /// Relative noise level `||e|| / ||b||` for the discrepancy principle.
    pub noise_level: Option<f64>,
    /// Discrepancy safety factor η.
    pub eta: f64,
}

impl Default for LsqrOptions {
    fn default() -> Self {
        Self {
            max_iter: 100,
            reorth: false,
            res_tol: 0.0,
            ne_tol: 1e-12,
            noise_level: None,
            eta: 1.01,
        }
    }
}

impl LsqrOptions {
    /// Checks every option.
    ///
    /// # Errors
    /// [`crate::Error::InvalidOption`] naming the offending option and value.
    pub fn validate(&self) -> Result<()> {
        check_max_iter("max_iter", self.max_iter)?;
        check_tol("res_tol", self.res_tol)?;
        check_tol("ne_tol", self.ne_tol)?;
        check_noise(self.noise_level, self.eta)
    }
}

/// LSQR: Golub–Kahan bidiagonalization with the QR-based update of Paige and Saunders (1982).
///
/// From `β₁u₁ = b − A x₀`, `α₁v₁ = Aᵀu₁`, each iteration extends the bidiagonalization
/// `A V_k = U_{k+1} B_k` by one forward and one adjoint product and updates
/// `x_k = x₀ + V_k y_k`, `y_k = argmin ||B_k y − β₁e₁||`, through one Givens rotation:
///
/// ```text
/// ρ_k = (ρ̄_k² + β_{k+1}²)^{1/2},  c = ρ̄_k/ρ_k,  s = β_{k+1}/ρ_k,
/// θ_{k+1} = s α_{k+1},  ρ̄_{k+1} = −c α_{k+1},  φ_k = c φ̄_k,  φ̄_{k+1} = s φ̄_k,
/// x_k = x_{k−1} + (φ_k/ρ_k) w_k,  w_{k+1} = v_{k+1} − (θ_{k+1}/ρ_k) w_k.
/// ```
///
/// The residual norm is `φ̄_{k+1}` and `||Aᵀr_k|| = φ̄_{k+1} α_{k+1} |c|`. Without a stopping
/// tolerance LSQR is a semi-convergent regularization method: the iteration count regularizes.
/// An invariant Krylov subspace (`α` or `β` numerically zero) gives [`LinearStop::Breakdown`]
/// with the exact least-squares solution. Cost per iteration: one forward, one adjoint and
/// about `5n + 3m` flops (plus `4k(m+n)` with `reorth`).
///
/// # Example
/// ```
/// use tomocal::linear::{LinearProblem, LinearSolver, Lsqr, LsqrOptions};
/// use tomocal::observe::NoObserver;
/// let a = faer::mat![[1.0, 1.0], [1.0, 2.0], [1.0, 3.0]];
/// let b = [1.0, 2.0, 2.0];
/// let res = Lsqr::new(LsqrOptions::default()).unwrap()
///     .solve(&LinearProblem::new(&a, &b), &mut NoObserver).unwrap();
/// // Least-squares line through (1,1), (2,2), (3,2): intercept 2/3, slope 1/2.
/// assert!((res.x[0] - 2.0 / 3.0).abs() < 1e-12 && (res.x[1] - 0.5).abs() < 1e-12);
/// ```
///
/// # References
/// C. C. Paige and M. A. Saunders, *LSQR: An algorithm for sparse linear equations and sparse
/// least squares*, ACM TOMS 8 (1982) 43–71.
#[doc(alias = "IRlsqr")]
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Lsqr {
    /// The options (validated again by `solve`).
    pub options: LsqrOptions,
}

impl Lsqr {
    /// LSQR with the given options.
    ///
    /// # Errors
    /// As [`LsqrOptions::validate`].
    pub fn new(options: LsqrOptions) -> Result<Self> {
        options.validate()?;
        Ok(Self { options })
    }
}

impl LinearSolver for Lsqr {
    fn name(&self) -> &'static str {
        "LSQR"
    }

    fn solve(
        &self,
        problem: &LinearProblem,
        observer: &mut dyn Observer<LinearRecord>,
    ) -> Result<LinearResult> {
        let o = &self.options;
        o.validate()?;
        problem.validate()?;
        let n = problem.n();
        let mut counts = OpCounts::default();
        let mut tracker = Tracker::new(self.name(), problem, observer, o.max_iter);
        let mut x = match problem.x0 {
            Some(x0) => x0.to_vec(),
            None => zeros(n, "LSQR iterate")?,
        };
        let r0 = initial_residual(problem, problem.x0, &mut counts)?;
        let b_norm = crate::linop::norm2(problem.b);
        let b_ref = if b_norm > 0.0 { b_norm } else { 1.0 };

        let mut gk = GolubKahan::new(problem.op, problem.par, None, o.reorth, false, o.max_iter)?;
        let beta1 = gk.start(&r0)?;
        drop(r0);
        let finish = |tracker: Tracker, stop, x: Vec<f64>, counts| {
            let iters = tracker.len();
            let at_stop = tracker.snapshot(iters, x.clone());
            let info = tracker.finish("LSQR", stop, at_stop, counts);
            Ok(LinearResult { x, info })
        };
        if beta1 == 0.0 {
            return finish(tracker, LinearStop::Breakdown, x, counts);
        }
        let Some(alpha1) = gk.adjoint_half(&mut counts)? else {
            // A^T r0 = 0: x0 already solves the normal equations.
            return finish(tracker, LinearStop::Breakdown, x, counts);
        };
        let ne0 = alpha1 * beta1;
        let mut w = gk.v.clone();
        let mut phi_bar = beta1;
        let mut rho_bar = alpha1;
        let discrepancy = o.noise_level.map(|nl| o.eta * nl);

        let mut stop = LinearStop::MaxIter;
        for _k in 1..=o.max_iter {
            let (beta, beta_breakdown) = gk.forward_half(&mut counts)?;
            let alpha_next = if beta_breakdown {
                None
            } else {
                gk.adjoint_half(&mut counts)?
            };
            let alpha = alpha_next.unwrap_or(0.0);
            let rho = rho_bar.hypot(beta);
            let c = rho_bar / rho;
            let s = beta / rho;
            let theta = s * alpha;
            rho_bar = -c * alpha;
            let phi = c * phi_bar;
            phi_bar *= s;
            let t1 = phi / rho;
            let t2 = -theta / rho;
            if alpha_next.is_some() {
                for ((xi, wi), vi) in x.iter_mut().zip(w.iter_mut()).zip(&gk.v) {
                    *xi += t1 * *wi;
                    *wi = vi + t2 * *wi;
                }
            } else {
                for (xi, wi) in x.iter_mut().zip(&w) {
                    *xi += t1 * wi;
                }
            }
            let rel_res = phi_bar.abs() / b_ref;
            let ne = phi_bar.abs() * alpha * c.abs();
            if tracker.record(&x, rel_res, None, None) == Control::Stop {
                stop = LinearStop::Cancelled;
                break;
            }
            if discrepancy.is_some_and(|d| rel_res <= d) {
                stop = LinearStop::Discrepancy;
                break;
            }
            if rel_res <= o.res_tol {
                stop = LinearStop::ResidualTol;
                break;
            }
            if ne <= o.ne_tol * ne0 && o.ne_tol > 0.0 {
                stop = LinearStop::NormalEqTol;
                break;
            }
            if alpha_next.is_none() {
                stop = LinearStop::Breakdown;
                break;
            }
        }
        finish(tracker, stop, x, counts)
    }
}
