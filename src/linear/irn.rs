//! IRN: iteratively reweighted norm for an ℓ1 penalty (IR Tools' `IRirn`).

use super::hybrid::{run_core, CoreInput, GcvStop, HybridLsqrOptions};
use super::{
    check_tol, initial_residual, LinearProblem, LinearRecord, LinearResult, LinearSolver,
    LinearStop, OpCounts, RegParam, Tracker,
};
use crate::error::{Error, Result};
use crate::linop::norm2;
use crate::observe::Observer;

/// Options of [`Irn`].
///
/// | Name | Default | Meaning | Range |
/// |---|---|---|---|
/// | `inner` | hybrid LSQR, `max_iter` 30, `Gcv`, `ResidualFlat` (0.05) | the inner solver of each cycle (IR Tools' `MaxIterIn`, `RegParam 'gcv'`, `stopGCV 'resflat'`) | see [`HybridLsqrOptions`] |
/// | `max_cycles` | 20 | outer reweighting cycles (IR Tools' `MaxIterOut`) | ≥ 1 |
/// | `max_total_iter` | 600 | total inner iterations | ≥ 1 |
/// | `stab_tol` | 1e-6 | stop when `||x̄_new − x̄|| / ||x̄|| <= stab_tol` (IR Tools' `stabOut`) | ≥ 0 |
/// | `threshold` | 1e-10 | weights use `max(|x̄_i|, threshold)` (IR Tools' `thr0`) | > 0 |
/// | `nonnegative` | `false` | weights from `max(x̄_i, threshold)` and the cycle's solution clipped at 0 (IR Tools' `'spnn'`) | |
/// | `warm_restart` | `true` | IR Tools' restart: each cycle starts at `x̄` and penalizes `L(x − x̄)`; `false` gives the classical IRN majorize–minimize step that penalizes `L x` | |
///
/// # Example
/// ```
/// use tomocal::linear::{GcvStop, Irn, IrnOptions, RegParam};
/// let o = IrnOptions::default();
/// // IR Tools' inner solver: 30 iterations of hybrid LSQR with plain GCV, stopped on a flat
/// // residual
/// assert_eq!((o.inner.max_iter, o.inner.reg_param, o.inner.gcv_stop),
///            (30, RegParam::Gcv, GcvStop::ResidualFlat));
/// assert_eq!((o.max_cycles, o.max_total_iter), (20, 600));
/// // each cycle must end at its stopping rule, so the inner solves cannot run past it
/// let mut no_stop = o.clone();
/// no_stop.inner.no_stop = true;
/// assert!(Irn::new(no_stop).is_err());
/// assert!(Irn::new(IrnOptions { threshold: 0.0, ..o }).is_err());
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct IrnOptions {
    /// Options of the inner hybrid LSQR solves.
    pub inner: HybridLsqrOptions,
    /// Maximum number of reweighting cycles.
    pub max_cycles: usize,
    /// Maximum number of inner iterations in total.
    pub max_total_iter: usize,
    /// Outer stabilization tolerance.
    pub stab_tol: f64,
    /// Weight threshold.
    pub threshold: f64,
    /// Nonnegativity.
    pub nonnegative: bool,
    /// Warm restart as IR Tools (penalty on the update).
    pub warm_restart: bool,
}

impl Default for IrnOptions {
    fn default() -> Self {
        Self {
            inner: HybridLsqrOptions {
                max_iter: 30,
                reg_param: RegParam::Gcv,
                gcv_stop: GcvStop::ResidualFlat,
                ..HybridLsqrOptions::default()
            },
            max_cycles: 20,
            max_total_iter: 600,
            stab_tol: 1e-6,
            threshold: 1e-10,
            nonnegative: false,
            warm_restart: true,
        }
    }
}

impl IrnOptions {
    /// Checks every option (including the inner ones).
    ///
    /// # Errors
    /// [`Error::InvalidOption`] naming the offending option and value.
    pub fn validate(&self) -> Result<()> {
        self.inner.validate()?;
        super::check_max_iter("max_cycles", self.max_cycles)?;
        super::check_max_iter("max_total_iter", self.max_total_iter)?;
        check_tol("stab_tol", self.stab_tol)?;
        if !(self.threshold.is_finite() && self.threshold > 0.0) {
            return Err(Error::InvalidOption {
                option: "threshold",
                value: self.threshold.to_string(),
                expected: "a finite threshold > 0",
            });
        }
        if self.inner.no_stop {
            return Err(Error::InvalidOption {
                option: "inner.no_stop",
                value: "true".into(),
                expected: "false (each IRN cycle must end at its stopping rule)",
            });
        }
        Ok(())
    }
}

/// IRN, the iteratively reweighted norm method for `min ||A x − b||² + λ²·(2||x||₁)` (Rodríguez
/// and Wohlberg 2008), with inner hybrid LSQR solves as IR Tools' `IRirn`.
///
/// The ℓ1 norm is majorized at the current `x̄` by the weighted ℓ2 norm
/// `||x||₁ ≤ ½ Σ (x_i²/|x̄_i| + |x̄_i|)`, so with `L = diag(1/√max(|x̄_i|, thr))` each cycle solves a
/// Tikhonov problem in standard form through the right priorconditioner `L⁻¹`:
///
/// ```text
/// warm_restart = true (IR Tools):  min_z ||A L⁻¹ z − (b − A x̄)||² + λ²||z||²,  x = x̄ + L⁻¹ z
/// warm_restart = false (classical): min_z ||A L⁻¹ z − b||² + λ²||z||²,         x = L⁻¹ z
/// ```
///
/// with λ chosen by the inner solver (GCV by default). The first cycle uses `L = I` (from `x0`,
/// or 0). After each cycle `x̄` is the inner solution at its stopping rule (clipped at 0 with
/// `nonnegative`). The classical form is a majorize–minimize step: with a fixed λ and exact
/// inner solves the objective `||Ax − b||² + 2λ²||x||₁` never increases. IR Tools' restart
/// penalizes the update `L(x − x̄)` instead; it is the default for fidelity to the paper.
/// The outer loop stops when `||x̄_new − x̄|| ≤ stab_tol·||x̄||` ([`LinearStop::RelChange`]),
/// when `x̄ = 0` ([`LinearStop::ZeroSolution`]), or when `max_cycles` or `max_total_iter` is
/// reached ([`LinearStop::MaxIter`]). The history has one record per inner iteration.
///
/// # Example
/// ```
/// use rand::{Rng, SeedableRng};
/// use tomocal::linear::{Irn, IrnOptions, LinearProblem, LinearSolver, Lsqr};
/// use tomocal::observe::NoObserver;
/// // An underdetermined Gaussian system with a 3-sparse solution.
/// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
/// let a = faer::Mat::<f64>::from_fn(30, 40, |_, _| rng.sample::<f64, _>(rand_distr::StandardNormal));
/// let mut x_true = vec![0.0; 40];
/// (x_true[3], x_true[17], x_true[30]) = (1.0, -2.0, 0.5);
/// let mut b = vec![0.0; 30];
/// tomocal::LinearOperator::apply(&a, &x_true, &mut b, tomocal::Par::Seq);
/// let p = LinearProblem::new(&a, &b).with_x_true(&x_true);
/// let irn = Irn::new(IrnOptions { warm_restart: false, ..Default::default() }).unwrap();
/// let res = irn.solve(&p, &mut NoObserver).unwrap();
/// let min_norm = Lsqr::default().solve(&p, &mut NoObserver).unwrap();
/// // The minimum-norm solution is far from the sparse one; IRN finds it.
/// assert!(res.info.at_stop.rel_error.unwrap() < 0.1 * min_norm.info.at_stop.rel_error.unwrap());
/// ```
///
/// # References
/// - P. Rodríguez and B. Wohlberg, *An efficient algorithm for sparse representations with ℓp
///   data fidelity term*, Proc. 4th IEEE ANDESCON, 2008.
/// - S. Gazzola, P. C. Hansen and J. G. Nagy, *IR Tools*, Numer. Algorithms 81 (2019) 773–811.
#[doc(alias = "IRirn")]
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Irn {
    /// The options (validated again by `solve`).
    pub options: IrnOptions,
}

impl Irn {
    /// IRN with the given options.
    ///
    /// # Errors
    /// As [`IrnOptions::validate`].
    pub fn new(options: IrnOptions) -> Result<Self> {
        options.validate()?;
        Ok(Self { options })
    }
}

impl LinearSolver for Irn {
    fn name(&self) -> &'static str {
        "IRN"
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
        let mut tracker = Tracker::new(self.name(), problem, observer, o.max_total_iter);
        let b_norm = norm2(problem.b);
        let zeros = crate::limits::zeros(n, "IRN workspace")?;
        let mut x_bar = match problem.x0 {
            Some(x0) => x0.to_vec(),
            None => zeros.clone(),
        };
        // Weights: none in the first cycle unless the classical form starts from a given x0.
        let mut scale: Option<Vec<f64>> = None;
        if !o.warm_restart && problem.x0.is_some() {
            scale = Some(weights(&x_bar, o.threshold, o.nonnegative));
        }
        let mut stop = LinearStop::MaxIter;
        let mut at_iter = 0usize;
        for _cycle in 0..o.max_cycles {
            let remaining = o.max_total_iter - tracker.len();
            if remaining == 0 {
                stop = LinearStop::MaxIter;
                break;
            }
            let inner = HybridLsqrOptions {
                max_iter: o.inner.max_iter.min(remaining),
                ..o.inner.clone()
            };
            let (base, r0) = if o.warm_restart {
                (
                    &x_bar[..],
                    initial_residual(problem, Some(&x_bar), &mut counts)?,
                )
            } else {
                (&zeros[..], problem.b.to_vec())
            };
            let input = CoreInput {
                op: problem.op,
                par: problem.par,
                b_norm,
                x_base: base,
                r0: &r0,
                scale: scale.as_deref(),
            };
            let out = run_core(&input, &inner, &mut tracker, &mut counts)?;
            let mut x_new = out.x;
            if o.nonnegative {
                x_new.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            at_iter = out.at_stop_iter;
            if out.stop == LinearStop::Cancelled {
                x_bar = x_new;
                stop = LinearStop::Cancelled;
                break;
            }
            let old_norm = norm2(&x_bar);
            let change = x_new
                .iter()
                .zip(&x_bar)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                .sqrt();
            x_bar = x_new;
            if x_bar.iter().all(|&v| v == 0.0) {
                stop = LinearStop::ZeroSolution;
                break;
            }
            if old_norm > 0.0 && change <= o.stab_tol * old_norm {
                stop = LinearStop::RelChange;
                break;
            }
            if tracker.len() >= o.max_total_iter {
                stop = LinearStop::MaxIter;
                break;
            }
            scale = Some(weights(&x_bar, o.threshold, o.nonnegative));
        }
        let mut at_stop = tracker.snapshot(at_iter, x_bar.clone());
        // The clipped iterate's error differs from the recorded (unclipped) one.
        at_stop.rel_error = tracker.rel_error(&x_bar);
        let info = tracker.finish(self.name(), stop, at_stop, counts);
        Ok(LinearResult { x: x_bar, info })
    }
}

/// `L⁻¹ = diag(√max(|x_i|, thr))` (or `√max(x_i, thr)` with nonnegativity).
fn weights(x: &[f64], thr: f64, nonnegative: bool) -> Vec<f64> {
    x.iter()
        .map(|&v| {
            let a = if nonnegative { v } else { v.abs() };
            a.max(thr).sqrt()
        })
        .collect()
}
