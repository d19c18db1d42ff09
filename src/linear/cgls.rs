//! CGLS: conjugate gradients on the normal equations (IR Tools' `IRcgls`).

use super::{
    check_max_iter, check_noise, check_tol, ensure_finite_scalar, initial_residual, LinearProblem,
    LinearRecord, LinearResult, LinearSolver, LinearStop, OpCounts, Tracker,
};
use crate::error::Result;
use crate::limits::zeros;
use crate::linop::{dot, norm2};
use crate::observe::{Control, Observer};

/// Options of [`Cgls`].
///
/// | Name | Default | Meaning | Range |
/// |---|---|---|---|
/// | `max_iter` | 100 | iteration budget | ≥ 1 |
/// | `reorth` | `false` | reorthogonalize the normal-equation residuals (IR Tools: on; off here because it costs `n·max_iter` memory and `4kn` flops per iteration, see below) | |
/// | `res_tol` | 0 (off) | stop when `||r_k|| / ||b|| <= res_tol` | ≥ 0 |
/// | `ne_tol` | 1e-12 | stop when `||A^T r_k|| / ||A^T r_0|| <= ne_tol` (IR Tools' `NE_Rtol`) | ≥ 0 |
/// | `noise_level` | `None` | relative noise level for the discrepancy stop | (0, 1) |
/// | `eta` | 1.01 | discrepancy safety factor | ≥ 1 |
///
/// IR Tools turns reorthogonalization on by default; for the image step of BCD (a few tens of
/// iterations, semi-convergence) the loss of orthogonality is harmless and the extra memory is
/// not, so the default here is off.
///
/// # Example
/// ```
/// use tomocal::linear::{Cgls, CglsOptions, LinearProblem, LinearSolver, LinearStop};
/// use tomocal::observe::NoObserver;
/// let o = CglsOptions::default();
/// assert!(!o.reorth && o.max_iter == 100);
/// // stop as soon as the residual is within 10% of ||b||: a consistent 3 x 3 system
/// let a = faer::mat![[4.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 2.0]];
/// let b = [1.0, 2.0, 3.0];
/// let cgls = Cgls::new(CglsOptions { res_tol: 0.1, ..o.clone() })?;
/// let res = cgls.solve(&LinearProblem::new(&a, &b), &mut NoObserver)?;
/// assert_eq!(res.info.stop, LinearStop::ResidualTol);
/// assert!(res.info.history.last().unwrap().rel_residual <= 0.1);
/// assert!(Cgls::new(CglsOptions { max_iter: 0, ..o }).is_err());
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct CglsOptions {
    /// Maximum number of iterations.
    pub max_iter: usize,
    /// Reorthogonalize the normal-equation residuals `A^T r_k`.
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

impl Default for CglsOptions {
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

impl CglsOptions {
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

/// CGLS (conjugate gradients for least squares, Hestenes–Stiefel form on `AᵀA x = Aᵀb`).
///
/// ```text
/// r₀ = b − A x₀, s₀ = Aᵀr₀, p₁ = s₀, γ₀ = ||s₀||²
/// q_k = A p_k,  a_k = γ_{k−1} / ||q_k||²
/// x_k = x_{k−1} + a_k p_k,  r_k = r_{k−1} − a_k q_k,  s_k = Aᵀ r_k
/// γ_k = ||s_k||²,  p_{k+1} = s_k + (γ_k/γ_{k−1}) p_k
/// ```
///
/// Mathematically equivalent to [`super::Lsqr`] (same Krylov iterates); LSQR is the more stable
/// of the two in floating point. One forward and one adjoint per iteration. `q_k = 0` or
/// `||s_k|| <= 8ε||s₀||` (an invariant Krylov subspace) gives [`LinearStop::Breakdown`].
///
/// # Example
/// ```
/// use tomocal::linear::{Cgls, LinearProblem, LinearSolver};
/// use tomocal::observe::NoObserver;
/// let a = faer::mat![[1.0, 1.0], [1.0, 2.0], [1.0, 3.0]];
/// let b = [1.0, 2.0, 2.0];
/// let res = Cgls::default().solve(&LinearProblem::new(&a, &b), &mut NoObserver).unwrap();
/// assert!((res.x[0] - 2.0 / 3.0).abs() < 1e-10 && (res.x[1] - 0.5).abs() < 1e-10);
/// ```
///
/// # References
/// Å. Björck, *Numerical Methods for Least Squares Problems*, SIAM 1996, §7.4; S. Gazzola,
/// P. C. Hansen and J. G. Nagy, *IR Tools*, Numer. Algorithms 81 (2019) 773–811.
#[doc(alias = "IRcgls")]
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Cgls {
    /// The options (validated again by `solve`).
    pub options: CglsOptions,
}

impl Cgls {
    /// CGLS with the given options.
    ///
    /// # Errors
    /// As [`CglsOptions::validate`].
    pub fn new(options: CglsOptions) -> Result<Self> {
        options.validate()?;
        Ok(Self { options })
    }
}

impl LinearSolver for Cgls {
    fn name(&self) -> &'static str {
        "CGLS"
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
        let par = problem.par;
        let mut counts = OpCounts::default();
        let mut tracker = Tracker::new(self.name(), problem, observer, o.max_iter);
        let mut x = match problem.x0 {
            Some(x0) => x0.to_vec(),
            None => zeros(n, "CGLS iterate")?,
        };
        let mut r = initial_residual(problem, problem.x0, &mut counts)?;
        let b_norm = norm2(problem.b);
        let b_ref = if b_norm > 0.0 { b_norm } else { 1.0 };
        let mut s = zeros(n, "CGLS workspace")?;
        problem.op.apply_adjoint(&r, &mut s, par);
        counts.adjoint += 1;
        let mut gamma = dot(&s, &s);
        ensure_finite_scalar("||A^T r||", 0, gamma)?;
        let ne0 = gamma.sqrt();
        let finish = |tracker: Tracker, stop, x: Vec<f64>, counts| {
            let iters = tracker.len();
            let at_stop = tracker.snapshot(iters, x.clone());
            let info = tracker.finish("CGLS", stop, at_stop, counts);
            Ok(LinearResult { x, info })
        };
        if gamma == 0.0 {
            return finish(tracker, LinearStop::Breakdown, x, counts);
        }
        let mut basis: Vec<f64> = Vec::new();
        let mut coef: Vec<f64> = Vec::new();
        if o.reorth {
            // room for up to 128 vectors up front; the basis grows with the iterations made
            let steps = o
                .max_iter
                .saturating_add(1)
                .min(n.saturating_add(1))
                .min(128);
            basis = crate::limits::with_capacity(
                crate::limits::checked_product("CGLS reorthogonalization basis", &[n, steps])?,
                "CGLS reorthogonalization basis",
            )?;
            basis.extend(s.iter().map(|v| v / ne0));
        }
        let mut p = s.clone();
        let mut q = zeros(m, "CGLS workspace")?;
        let discrepancy = o.noise_level.map(|nl| o.eta * nl);
        let mut stop = LinearStop::MaxIter;
        for k in 1..=o.max_iter {
            problem.op.apply(&p, &mut q, par);
            counts.forward += 1;
            let qq = dot(&q, &q);
            ensure_finite_scalar("||A p||", k, qq)?;
            if qq == 0.0 {
                stop = LinearStop::Breakdown;
                break;
            }
            let a = gamma / qq;
            for (xi, pi) in x.iter_mut().zip(&p) {
                *xi += a * pi;
            }
            let mut rr = 0.0;
            for (ri, qi) in r.iter_mut().zip(&q) {
                *ri -= a * qi;
                rr += *ri * *ri;
            }
            problem.op.apply_adjoint(&r, &mut s, par);
            counts.adjoint += 1;
            let gamma_new = if o.reorth && basis.len() / n < n {
                let cols = basis.len() / n;
                coef.clear();
                for j in 0..cols {
                    coef.push(dot(&basis[j * n..(j + 1) * n], &s));
                }
                for (j, &c) in coef.iter().enumerate() {
                    for (si, bi) in s.iter_mut().zip(&basis[j * n..(j + 1) * n]) {
                        *si -= c * bi;
                    }
                }
                dot(&s, &s)
            } else {
                dot(&s, &s)
            };
            ensure_finite_scalar("||A^T r||", k, gamma_new)?;
            if o.reorth && gamma_new > 0.0 && basis.len() / n < n {
                let inv = 1.0 / gamma_new.sqrt();
                basis.extend(s.iter().map(|v| v * inv));
            }
            let rel_res = rr.sqrt() / b_ref;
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
            if o.ne_tol > 0.0 && gamma_new.sqrt() <= o.ne_tol * ne0 {
                stop = LinearStop::NormalEqTol;
                break;
            }
            if gamma_new.sqrt() <= 8.0 * f64::EPSILON * ne0 {
                stop = LinearStop::Breakdown;
                break;
            }
            let beta = gamma_new / gamma;
            for (pi, si) in p.iter_mut().zip(&s) {
                *pi = si + beta * *pi;
            }
            gamma = gamma_new;
        }
        finish(tracker, stop, x, counts)
    }
}
