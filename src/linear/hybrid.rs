//! Hybrid LSQR: Golub–Kahan bidiagonalization with Tikhonov regularization of the projected
//! problem and the parameter chosen at each step (IR Tools' `IRhybrid_lsqr`).

use super::bidiag::GolubKahan;
use super::gcv::{minimize_log, Projected};
use super::{
    check_max_iter, check_tol, initial_residual, GcvWeight, LinearProblem, LinearRecord,
    LinearResult, LinearSolver, LinearStop, OpCounts, RegParam, Tracker,
};
use crate::error::{Error, Result};
use crate::limits::zeros;
use crate::linop::LinearOperator;
use crate::observe::{Control, Observer};
use faer::Par;

/// The stopping rule used with the GCV-based parameter choices.
///
/// # Example
/// ```
/// use tomocal::linear::{GcvStop, HybridLsqr, HybridLsqrOptions, LinearProblem, LinearSolver};
/// use tomocal::linear::LinearStop;
/// use tomocal::observe::NoObserver;
/// let a = faer::Mat::<f64>::from_fn(30, 10, |i, j| 1.0 / (1.0 + i as f64 + j as f64));
/// let b: Vec<f64> = (0..30).map(|i| 1.0 + (i as f64 * 0.2).sin()).collect();
/// let run = |gcv_stop| {
///     let o = HybridLsqrOptions { gcv_stop, max_iter: 5, ..Default::default() };
///     HybridLsqr::new(o)?.solve(&LinearProblem::new(&a, &b), &mut NoObserver)
/// };
/// assert_eq!(HybridLsqrOptions::default().gcv_stop, GcvStop::Values);
/// // without the GCV rule the solve runs to its budget
/// let off = run(GcvStop::Off)?;
/// assert_eq!((off.info.stop, off.info.iterations), (LinearStop::MaxIter, 5));
/// // each GCV iteration records the value of the stopping function
/// assert!(off.info.history.iter().all(|r| r.gcv_value.is_some()));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GcvStop {
    /// IR Tools' `'GCVvalues'`: stop when the GCV stopping function
    /// `G_k = ||r_k||² / (m − trace_k)²` is flat (`|G_k − G_{k−1}| / G_2 < gcv_flat_tol`), or
    /// when it has a local minimum that stays below the next `gcv_min_window` values.
    Values,
    /// IR Tools' `'resflat'`: stop when the relative change of the residual norm is below
    /// `res_flat_tol` and the residual is the smallest so far.
    ResidualFlat,
    /// No GCV-based stopping (run to `max_iter`).
    Off,
}

/// Options of [`HybridLsqr`].
///
/// | Name | Default | Meaning | Range |
/// |---|---|---|---|
/// | `max_iter` | 100 | iteration budget | ≥ 1 |
/// | `reg_param` | `WeightedGcv(Adaptive)` (IR Tools; `WeightedGcv(AdaptiveConsistent)` for edge-dominated images on overdetermined systems, see [`HybridLsqr`], *Choosing the λ rule*) | choice of λ at each step | see [`RegParam`] |
/// | `gcv_stop` | `Values` | stopping rule with GCV choices | see [`GcvStop`] |
/// | `gcv_flat_tol` | 1e-6 | flatness tolerance of the GCV stopping function | ≥ 0 |
/// | `gcv_min_window` | 3 | iterations after a GCV minimum that must all be larger | ≥ 1 |
/// | `res_flat_tol` | 0.05 | residual flatness tolerance (`ResidualFlat`) | ≥ 0 |
/// | `reg_param0` | 1 | initial λ of the discrepancy secant update | > 0 |
/// | `reorth` | `false` | full reorthogonalization (memory `(m+n)·max_iter`) | |
/// | `no_stop` | `false` | keep iterating to `max_iter` after the stopping rule fired; the rule's iterate is in [`super::LinearInfo::at_stop`] | |
/// | `irtools_omega_average` | `false` | reproduce IR Tools' adaptive-ω average, which includes a 0 for step 1 | |
/// | `irtools_gcv_minimum` | `false` | reproduce IR Tools' GCV-minimum exit, which returns the iterate one step past the minimum | |
///
/// The two `irtools_*` switches reproduce quirks of IR Tools (see the notes on
/// [`HybridLsqr`]); the defaults fix them.
///
/// # Example
/// ```
/// use tomocal::linear::{GcvWeight, HybridLsqr, HybridLsqrOptions, LinearProblem, LinearSolver};
/// use tomocal::linear::RegParam;
/// use tomocal::observe::NoObserver;
/// let o = HybridLsqrOptions::default();
/// assert_eq!(o.reg_param, RegParam::WeightedGcv(GcvWeight::Adaptive));
/// // a fixed λ: every record carries it
/// let a = faer::Mat::<f64>::from_fn(20, 8, |i, j| 1.0 / (1.0 + i as f64 + j as f64));
/// let b = vec![1.0; 20];
/// let fixed = HybridLsqr::new(HybridLsqrOptions { reg_param: RegParam::Fixed(0.01), ..o })?;
/// let res = fixed.solve(&LinearProblem::new(&a, &b), &mut NoObserver)?;
/// assert!(res.info.history.iter().all(|r| r.reg_param == Some(0.01)));
/// // a negative λ is refused
/// let bad = HybridLsqrOptions { reg_param: RegParam::Fixed(-1.0), ..Default::default() };
/// assert!(HybridLsqr::new(bad).is_err());
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct HybridLsqrOptions {
    /// Maximum number of iterations.
    pub max_iter: usize,
    /// How λ is chosen.
    pub reg_param: RegParam,
    /// Stopping rule with the GCV choices.
    pub gcv_stop: GcvStop,
    /// Flatness tolerance of the GCV stopping function.
    pub gcv_flat_tol: f64,
    /// Window after a GCV minimum.
    pub gcv_min_window: usize,
    /// Residual flatness tolerance.
    pub res_flat_tol: f64,
    /// Initial λ for the discrepancy principle.
    pub reg_param0: f64,
    /// Full reorthogonalization of the Golub–Kahan bases.
    pub reorth: bool,
    /// Keep iterating after the stopping rule fired.
    pub no_stop: bool,
    /// Average the adaptive weights including IR Tools' `Ω(1) = 0`.
    pub irtools_omega_average: bool,
    /// Return IR Tools' iterate one step past the GCV minimum.
    pub irtools_gcv_minimum: bool,
}

impl Default for HybridLsqrOptions {
    fn default() -> Self {
        Self {
            max_iter: 100,
            reg_param: RegParam::WeightedGcv(GcvWeight::Adaptive),
            gcv_stop: GcvStop::Values,
            gcv_flat_tol: 1e-6,
            gcv_min_window: 3,
            res_flat_tol: 0.05,
            reg_param0: 1.0,
            reorth: false,
            no_stop: false,
            irtools_omega_average: false,
            irtools_gcv_minimum: false,
        }
    }
}

impl HybridLsqrOptions {
    /// Checks every option.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] naming the offending option and value (for example a negative
    /// fixed λ or `max_iter = 0`).
    pub fn validate(&self) -> Result<()> {
        check_max_iter("max_iter", self.max_iter)?;
        self.reg_param.validate()?;
        check_tol("gcv_flat_tol", self.gcv_flat_tol)?;
        check_tol("res_flat_tol", self.res_flat_tol)?;
        if self.gcv_min_window == 0 {
            return Err(Error::InvalidOption {
                option: "gcv_min_window",
                value: "0".into(),
                expected: "at least 1",
            });
        }
        if !(self.reg_param0.is_finite() && self.reg_param0 > 0.0) {
            return Err(Error::InvalidOption {
                option: "reg_param0",
                value: self.reg_param0.to_string(),
                expected: "a finite lambda > 0",
            });
        }
        Ok(())
    }
}

/// Hybrid LSQR (IR Tools' `IRhybrid_lsqr`): Tikhonov regularization on the Krylov subspace with
/// the parameter chosen at every iteration.
///
/// After `k` Golub–Kahan steps `A V_k = U_{k+1} B_k` from `β₁u₁ = b − A x₀`, the iterate is
/// `x_k = x₀ + V_k y_k` with
///
/// ```text
/// y_k = argmin_y ||B_k y − β₁e₁||² + λ_k² ||y||² = V diag(σ_i/(σ_i² + λ_k²)) b̂_{1:k},
/// ```
///
/// through the SVD `B_k = U Σ Vᵀ` of the small bidiagonal (faer) and `b̂ = Uᵀβ₁e₁`. At full
/// Krylov dimension this is the Tikhonov solution of `min ||A x − b||² + λ²||x − x₀||²`.
/// λ_k comes from [`RegParam`]: by default IR Tools' weighted GCV with the adaptive weight of
/// Chung, Nagy and O'Leary (2008); alternatives are the same weight capped at the
/// full-dimension weight ([`GcvWeight::AdaptiveConsistent`]) and modified GCV (IR Tools'
/// `'modgcv'`),
///
/// ```text
///            Σ_{i≤k} (λ² b̂_i / (σ_i² + λ²))² + b̂_{k+1}²
/// G_m(λ) = ─────────────────────────────────────────────,   m = length of b,
///              (m − Σ_{i≤k} σ_i² / (σ_i² + λ²))²
/// ```
///
/// the GCV function of the whole estimator `b ↦ A x_λ` on the current Krylov subspace (its
/// influence matrix has trace `Σ σ_i²/(σ_i² + λ²)` and the residual lives in `m` dimensions).
/// It is the same function that the `GcvStop::Values` stopping rule monitors. The default is
/// the weighted GCV function `G_ω` of the projected problem (see [`RegParam`]) with the
/// adaptive weight `ω = mean(ω_2, …, ω_k)`, `ω_j = min(1, ω*)` where `∂G_{ω*}/∂λ = 0` at
/// `λ = σ_j(B_j)` (at the first step weighted GCV uses λ = 0, as IR Tools); the others are plain
/// projected GCV, a fixed weight, the discrepancy principle and a fixed λ.
///
/// **Choosing the λ rule.** No GCV variant is best everywhere; measured in
/// `docs/parameter-choice.md` (`cargo run --release --example known_geometry -- rules`), relative
/// image errors, 180 views, 1% noise unless stated, best = full-dimension Tikhonov over λ = 0
/// and 161 log-spaced λ in [1e-2, 1e2] (certified by normal-equation residuals):
///
/// | problem (m × n) | best | adaptive (default) | `AdaptiveConsistent` | modified GCV |
/// |---|---|---|---|---|
/// | Shepp–Logan 64 (16380 × 4096) | 0.0347 | 0.0656 (1.89×) | **0.0352 (1.01×)** | 0.0353 |
/// | Shepp–Logan 64, zero perturbations | 0.0412 | 0.0792 | 0.0393 | 0.0394 |
/// | Shepp–Logan 64, 0.5% / 2% noise | 0.0164 / 0.0677 | 0.0239 / 0.1172 | 0.0174 / 0.0676 | 0.0174 / 0.0680 |
/// | random ellipses 64 | 0.0328 | 0.0660 | 0.0363 | 0.0362 |
/// | smooth phantom 64 | 0.0317 | **0.0233** | 0.0453 | 0.0477 |
/// | Shepp–Logan 128 (32580 × 16384) | 0.0894 | 0.1091 | 0.0958 | 0.0978 |
/// | random ellipses 128, 2% noise | 0.0910 | **0.0882** | 0.1573 | 0.1782 |
/// | spine 128, true geometry | 0.0679 | **0.0649** | 0.1225 | 0.1369 |
/// | spine 256, true geometry (65160 × 65536) | – | 0.0840 | 0.0840 | 0.3956 |
/// | spine 256, nominal geometry (BCD start) | – | 0.4158 | 0.4158 | **18.47** |
/// | Shepp–Logan 128, nominal geometry | – | 0.7564 | 0.7732 | **1.938** |
///
/// *Why the default over-regularizes Shepp–Logan at N = 64.* The system is overdetermined and
/// well conditioned (σ_max ≈ 111, σ_min ≈ 1.8), the best λ ≈ 0.75 lies below σ_min(A) ≤
/// σ_k(B_k), and every λ ≲ 1.5 is within 10% of the best. The adaptive rule assumes `λ_opt ≈ σ_k`;
/// here the stationarity weight `ω* > 1` at every step up to k ≈ 47, so the clamp
/// `min(1, ω*)` (IR Tools' and HyBR's rule, not a bug here) gives ω = 1, plain projected GCV,
/// λ ≈ 2.4–3.4, and the GCV stopping function has its minimum at k = 24, where even the best λ
/// on that Krylov subspace gives 0.048 (1.39×): the λ costs 0.0656/0.0483 and the stopping
/// iteration 0.0483/0.0347. The projected GCV counts the least-squares residual, `(m − n)`
/// noise dimensions, as one observation; with the weight (n+1)/m it counts them as the
/// standard GCV of the full problem does (exactly so at full Krylov dimension).
///
/// *Why the capped weight is not the default.* For `m ≤ n` (the spine at N = 256, the paper's
/// BCD experiments) it *is* the default rule. For `m > n` it is a predictive-risk criterion
/// like modified GCV and under-regularizes images whose best reconstruction is strongly
/// regularized (smooth phantom, spine and ellipses at N = 128: 1.4–1.8× the best, while the
/// adaptive rule, with its early stop, lands below the best Tikhonov error). It stays safe on
/// inconsistent data (the nominal-geometry rows), where modified GCV fits the model error and
/// diverges. Use `WeightedGcv(AdaptiveConsistent)` for edge-dominated images on
/// overdetermined, well-conditioned systems; the default stays IR Tools' adaptive WGCV, the
/// rule of the paper.
///
/// **λ minimization.** IR Tools calls MATLAB's `fminbnd` on `[0, σ₁(B_k)]`, which finds *a*
/// local minimum of a function that is often flat and multi-modal in λ. Here the GCV function
/// is minimized over `ln λ ∈ [ln max(10⁻³σ_k, 10⁻¹⁴σ₁), ln σ₁]`: a 10-points-per-decade scan picks
/// the best grid point, then a golden-section search refines it (relative precision ~1e-7).
/// Values below `10⁻³σ_k` change no filter factor by more than 1e-6, so the lower end stands in
/// for λ = 0.
///
/// **Stopping** (`gcv_stop = Values`, IR Tools' `'GCVvalues'`): with
/// `G_k = ||B_k y_k − β₁e₁||² / (m − Σσ_i²/(σ_i² + λ_k²))²` (IR Tools scales both numerator and
/// denominator by `n`, a constant factor that changes no decision), stop when
/// `|G_k − G_{k−1}|/G_2 < gcv_flat_tol` ([`LinearStop::GcvFlat`]), or when `G_j < G_{j+1}` is
/// followed by `gcv_min_window` values all above `G_j` ([`LinearStop::GcvMinimum`], returning
/// `x_j`; if the budget ends inside the window with `G_j` still the smallest, `x_j` is returned
/// too). With the discrepancy principle λ follows IR Tools' secant update
/// `λ² ← |(η·nl − r_LSQR)/(r_k − r_LSQR)|·λ²` and the run stops when `||r_k||/||b|| < η·nl`.
/// A fixed λ runs to `max_iter`. An invariant Krylov subspace stops with
/// [`LinearStop::Breakdown`] (the last computable iterate).
///
/// **IR Tools quirks, fixed by default.** (1) IR Tools averages the adaptive weights as
/// `mean(Ω(1:k))` with `Ω(1) = 0` (step 1 is skipped), which biases ω low in the first steps;
/// here the mean runs over the computed weights only (`irtools_omega_average = true` restores
/// the zero). (2) IR Tools' "increasing GCV minima" exit saves and returns the iterate at the
/// first *increase* `G_{k−1} < G_k`, one step past the minimum, and checks the window one
/// iteration late; here the minimizer `x_{k−1}` is returned (`irtools_gcv_minimum = true`
/// restores IR Tools' behaviour exactly). Also, IR Tools stores `G_1 = 0` for weighted GCV,
/// which always flags a spurious minimum candidate at step 2; here `G_1` is computed.
///
/// Cost per iteration: one forward, one adjoint, `O(kn)` flops to form `x_k` (stored `V_k`:
/// memory `n·max_iter`) and an `O(k³)` SVD of the `(k+1) × k` bidiagonal.
///
/// # Example
/// ```
/// use tomocal::linear::{HybridLsqr, HybridLsqrOptions, LinearProblem, LinearSolver, RegParam};
/// use tomocal::observe::NoObserver;
/// // Fixed λ at full Krylov dimension = dense Tikhonov: here A = I, so x = b / (1 + λ²).
/// let a = faer::Mat::<f64>::identity(3, 3);
/// let b = [1.0, 2.0, 3.0];
/// let opts = HybridLsqrOptions { reg_param: RegParam::Fixed(1.0), max_iter: 3, ..Default::default() };
/// let res = HybridLsqr::new(opts).unwrap()
///     .solve(&LinearProblem::new(&a, &b), &mut NoObserver).unwrap();
/// assert!((res.x[2] - 1.5).abs() < 1e-12);
/// ```
///
/// # References
/// - J. Chung, J. G. Nagy and D. P. O'Leary, *A weighted-GCV method for Lanczos-hybrid
///   regularization*, ETNA 28 (2008) 149–167.
/// - C. C. Paige and M. A. Saunders, ACM TOMS 8 (1982) 43–71.
/// - S. Gazzola, P. C. Hansen and J. G. Nagy, *IR Tools*, Numer. Algorithms 81 (2019) 773–811.
#[doc(alias = "IRhybrid_lsqr")]
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HybridLsqr {
    /// The options (validated again by `solve`).
    pub options: HybridLsqrOptions,
}

impl HybridLsqr {
    /// Hybrid LSQR with the given options.
    ///
    /// # Errors
    /// As [`HybridLsqrOptions::validate`].
    pub fn new(options: HybridLsqrOptions) -> Result<Self> {
        options.validate()?;
        Ok(Self { options })
    }
}

impl LinearSolver for HybridLsqr {
    fn name(&self) -> &'static str {
        "hybrid LSQR"
    }

    fn solve(
        &self,
        problem: &LinearProblem,
        observer: &mut dyn Observer<LinearRecord>,
    ) -> Result<LinearResult> {
        self.options.validate()?;
        problem.validate()?;
        let n = problem.n();
        let mut counts = OpCounts::default();
        let mut tracker = Tracker::new(self.name(), problem, observer, self.options.max_iter);
        let x_base = match problem.x0 {
            Some(x0) => x0.to_vec(),
            None => zeros(n, "hybrid LSQR iterate")?,
        };
        let r0 = initial_residual(problem, problem.x0, &mut counts)?;
        let input = CoreInput {
            op: problem.op,
            par: problem.par,
            b_norm: crate::linop::norm2(problem.b),
            x_base: &x_base,
            r0: &r0,
            scale: None,
        };
        let out = run_core(&input, &self.options, &mut tracker, &mut counts)?;
        let at_stop = tracker.snapshot(out.at_stop_iter, out.at_stop_x);
        let info = tracker.finish(self.name(), out.stop, at_stop, counts);
        Ok(LinearResult { x: out.x, info })
    }
}

/// Input of the hybrid LSQR core: iterates are `x = x_base + D V_k y_k` for the operator `A D`.
pub(crate) struct CoreInput<'a> {
    pub(crate) op: &'a dyn LinearOperator,
    pub(crate) par: Par,
    /// `||b||` of the original problem (relative residuals).
    pub(crate) b_norm: f64,
    pub(crate) x_base: &'a [f64],
    /// `b − A x_base`.
    pub(crate) r0: &'a [f64],
    /// Right diagonal scaling `D` (IRN's priorconditioner `L⁻¹`).
    pub(crate) scale: Option<&'a [f64]>,
}

pub(crate) struct CoreOutput {
    /// The returned iterate.
    pub(crate) x: Vec<f64>,
    pub(crate) stop: LinearStop,
    /// Global iteration number (in the tracker) of the stopping-rule iterate.
    pub(crate) at_stop_iter: usize,
    pub(crate) at_stop_x: Vec<f64>,
}

/// `out = x_base + D (V y)`, using `tmp` for `V y`.
fn form_x(gk: &GolubKahan, input: &CoreInput, y: &[f64], tmp: &mut [f64], out: &mut [f64]) {
    if y.is_empty() {
        out.copy_from_slice(input.x_base);
        return;
    }
    gk.combine_v(y, tmp);
    match gk.scale() {
        Some(d) => {
            for (((o, b), t), di) in out.iter_mut().zip(input.x_base).zip(&*tmp).zip(d) {
                *o = b + di * t;
            }
        }
        None => {
            for ((o, b), t) in out.iter_mut().zip(input.x_base).zip(&*tmp) {
                *o = b + t;
            }
        }
    }
}

/// The hybrid LSQR iteration, shared with IRN (which calls it once per outer cycle).
pub(crate) fn run_core(
    input: &CoreInput,
    o: &HybridLsqrOptions,
    tracker: &mut Tracker,
    counts: &mut OpCounts,
) -> Result<CoreOutput> {
    let n = input.op.ncols();
    let m = input.op.nrows();
    let offset = tracker.len();
    let b_ref = if input.b_norm > 0.0 {
        input.b_norm
    } else {
        1.0
    };
    let mut gk = GolubKahan::new(input.op, input.par, input.scale, o.reorth, true, o.max_iter)?;
    let mut x = input.x_base.to_vec();
    let beta1 = gk.start(input.r0)?;
    if beta1 == 0.0 {
        return Ok(CoreOutput {
            at_stop_x: x.clone(),
            x,
            stop: LinearStop::Breakdown,
            at_stop_iter: offset,
        });
    }
    let mut tmp = zeros(n, "hybrid LSQR workspace")?;
    let mut y: Vec<f64> = Vec::with_capacity(o.max_iter.min(128));
    let mut y_prev: Vec<f64> = Vec::with_capacity(o.max_iter.min(128));
    let mut y_save: Vec<f64> = Vec::with_capacity(o.max_iter.min(128));
    let mut gcv_vals: Vec<f64> = Vec::with_capacity(o.max_iter.min(128));
    let mut res_vals: Vec<f64> = Vec::with_capacity(o.max_iter.min(128));
    let mut omegas: Vec<f64> = Vec::with_capacity(o.max_iter.min(128));
    let mut disc_lambda = o.reg_param0;
    let is_gcv = o.reg_param.is_gcv();

    // Stopping-rule state.
    let mut fired: Option<(LinearStop, usize)> = None; // (reason, local iteration)
    let mut at_stop_x: Option<Vec<f64>> = None;
    let mut warning = false;
    let mut j_save = 0usize;
    let mut end = LinearStop::MaxIter;
    let mut last_k = 0usize;

    for k in 1..=o.max_iter {
        if gk.adjoint_half(counts)?.is_none() {
            end = LinearStop::Breakdown;
            break;
        }
        let (_beta, beta_breakdown) = gk.forward_half(counts)?;
        let Some(p) = Projected::new(&gk.alphas, &gk.betas, k) else {
            end = LinearStop::Breakdown;
            break;
        };
        // Regularization parameter.
        let lambda = match o.reg_param {
            RegParam::Fixed(l) => l,
            RegParam::Discrepancy { .. } => disc_lambda,
            RegParam::WeightedGcv(_) if k == 1 => 0.0,
            RegParam::WeightedGcv(w) => {
                let omega = match w {
                    GcvWeight::Fixed(w) => w,
                    GcvWeight::Adaptive | GcvWeight::AdaptiveConsistent => {
                        let cap = match w {
                            GcvWeight::AdaptiveConsistent => full_dim_weight(m, n),
                            _ => 1.0,
                        };
                        omegas.push(p.find_omega().min(cap));
                        let sum: f64 = omegas.iter().sum();
                        if o.irtools_omega_average {
                            sum / (omegas.len() + 1) as f64
                        } else {
                            sum / omegas.len() as f64
                        }
                    }
                };
                choose_lambda(&p, |l| p.wgcv(l, omega))
            }
            RegParam::Gcv => choose_lambda(&p, |l| p.wgcv(l, 1.0)),
            RegParam::ModifiedGcv => choose_lambda(&p, |l| p.full_gcv(l, m)),
        };
        std::mem::swap(&mut y, &mut y_prev);
        p.solve(lambda, &mut y);
        let rel_res = p.resid_sq(lambda).sqrt() / b_ref;
        let gcv_value = is_gcv.then(|| p.full_gcv(lambda, m));
        form_x(&gk, input, &y, &mut tmp, &mut x);
        last_k = k;
        res_vals.push(rel_res);
        if let Some(g) = gcv_value {
            gcv_vals.push(g);
        }
        if tracker.record(&x, rel_res, Some(lambda), gcv_value) == Control::Stop {
            end = LinearStop::Cancelled;
            break;
        }

        // Stopping rules (only until the first one fires).
        let mut fire_now: Option<(LinearStop, usize, bool)> = None; // (reason, j, uses y_save)
        match o.reg_param {
            RegParam::Discrepancy { noise_level, eta } => {
                let target = eta * noise_level;
                if fired.is_none() && rel_res < target {
                    fire_now = Some((LinearStop::Discrepancy, k, false));
                }
                let lsqr_res = p.bhat[k].abs() / b_ref;
                let den = rel_res - lsqr_res;
                if den != 0.0 {
                    let f = ((target - lsqr_res) / den).abs();
                    let next = (f * disc_lambda * disc_lambda).sqrt();
                    if next.is_finite() && next > 0.0 {
                        disc_lambda = next;
                    }
                }
            }
            RegParam::Fixed(_) => {}
            _ if fired.is_some() || k == 1 => {}
            _ => match o.gcv_stop {
                GcvStop::Off => {}
                GcvStop::ResidualFlat => {
                    let (rk, rk1) = (res_vals[k - 1], res_vals[k - 2]);
                    let is_min = res_vals.iter().all(|&r| rk <= r);
                    if ((rk - rk1) / rk1).abs() < o.res_flat_tol && is_min {
                        fire_now = Some((LinearStop::ResidualFlat, k, false));
                    }
                }
                GcvStop::Values => {
                    let g = |i: usize| gcv_vals[i - 1];
                    let g2 = g(2);
                    let flat = g2 == 0.0 || ((g(k) - g(k - 1)) / g2).abs() < o.gcv_flat_tol;
                    let w = o.gcv_min_window;
                    if flat {
                        fire_now = Some((LinearStop::GcvFlat, k, false));
                    } else if o.irtools_gcv_minimum {
                        // IR Tools' exact logic: save at the first increase, test one step late.
                        if g(k - 1) < g(k) && !warning {
                            warning = true;
                            j_save = k;
                            y_save.clone_from(&y);
                        } else if warning && k > (j_save + w).min(o.max_iter) {
                            let hi = (j_save + w).min(o.max_iter);
                            if (j_save + 1..=hi).all(|i| g(j_save) < g(i)) {
                                fire_now = Some((LinearStop::GcvMinimum, j_save, true));
                            } else {
                                warning = false;
                            }
                        }
                    } else {
                        if warning && k >= j_save + w {
                            if (j_save + 1..=j_save + w).all(|i| g(j_save) < g(i)) {
                                fire_now = Some((LinearStop::GcvMinimum, j_save, true));
                            } else {
                                warning = false;
                            }
                        }
                        if fire_now.is_none() && !warning && g(k - 1) < g(k) {
                            warning = true;
                            j_save = k - 1;
                            y_save.clone_from(&y_prev);
                        }
                        if fire_now.is_none()
                            && warning
                            && k == o.max_iter
                            && (j_save + 1..=k).all(|i| g(j_save) < g(i))
                        {
                            fire_now = Some((LinearStop::GcvMinimum, j_save, true));
                        }
                    }
                }
            },
        }
        if let Some((reason, j, saved)) = fire_now {
            fired = Some((reason, j));
            if saved && j != k {
                let mut xs = vec![0.0; n];
                form_x(&gk, input, &y_save, &mut tmp, &mut xs);
                at_stop_x = Some(xs);
            } else {
                at_stop_x = Some(x.clone());
            }
            if !o.no_stop {
                break;
            }
        }
        if beta_breakdown {
            end = LinearStop::Breakdown;
            break;
        }
    }

    match fired {
        Some((reason, j)) => {
            let xs = at_stop_x.expect("set when fired");
            let x_out = if o.no_stop { x } else { xs.clone() };
            Ok(CoreOutput {
                x: x_out,
                stop: reason,
                at_stop_iter: offset + j,
                at_stop_x: xs,
            })
        }
        None => Ok(CoreOutput {
            at_stop_x: x.clone(),
            x,
            stop: end,
            at_stop_iter: offset + last_k,
        }),
    }
}

/// `ω_full = min(1, (n+1)/m)`: the weight for which weighted GCV at full Krylov dimension is the
/// standard GCV of the full `m × n` Tikhonov problem (see [`GcvWeight::AdaptiveConsistent`]).
pub(crate) fn full_dim_weight(m: usize, n: usize) -> f64 {
    ((n as f64 + 1.0) / m as f64).min(1.0)
}

/// Minimizes a GCV function of λ over `[max(1e-3 σ_k, 1e-14 σ_1), σ_1]` (see [`HybridLsqr`]).
fn choose_lambda(p: &Projected, f: impl Fn(f64) -> f64) -> f64 {
    let s1 = p.s[0];
    if s1 <= 0.0 {
        return 0.0;
    }
    let lo = (p.s[p.k - 1] * 1e-3).max(s1 * 1e-14);
    minimize_log(f, lo, s1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linear::{GcvWeight, LinearSolver};
    use crate::observe::NoObserver;
    use crate::problem::TestProblemOptions;
    use crate::projector::SparseProjector;

    /// The full-dimension Tikhonov oracle: `x_λ = argmin ||A x − b||² + λ²||x||²` for λ = 0 and
    /// `n_grid` log-spaced λ in `[lo, hi]`, computed on a `k`-step fully reorthogonalized
    /// Golub–Kahan basis and *certified*: for each λ the normal-equations residual
    /// `||Aᵀ(b − A x_λ) − λ² x_λ|| / ||Aᵀ b||` is evaluated with the operator itself, and the
    /// largest one is returned, so a basis too short to hold the full-dimension solutions shows
    /// up as a large certificate instead of a wrong "best".
    ///
    /// Returns `(best relative error, its λ, largest certificate, all (λ, error))`.
    fn certified_tikhonov_grid(
        op: &dyn LinearOperator,
        b: &[f64],
        x_true: &[f64],
        k: usize,
        (lo, hi, n_grid): (f64, f64, usize),
    ) -> (f64, f64, f64, Vec<(f64, f64)>) {
        let par = Par::rayon(0);
        let mut counts = OpCounts::default();
        let mut gk = GolubKahan::new(op, par, None, true, true, k).unwrap();
        gk.start(b).unwrap();
        for _ in 0..k {
            gk.adjoint_half(&mut counts).unwrap().unwrap();
            gk.forward_half(&mut counts).unwrap();
        }
        let p = Projected::new(&gk.alphas, &gk.betas, k).unwrap();
        let (m, n) = (op.nrows(), op.ncols());
        let mut atb = vec![0.0; n];
        op.apply_adjoint(b, &mut atb, par);
        let atb_norm = crate::linop::norm2(&atb);
        let t_norm = crate::linop::norm2(x_true);
        let (tl, th) = (lo.ln(), hi.ln());
        let mut lambdas = vec![0.0];
        lambdas
            .extend((0..n_grid).map(|i| (tl + (th - tl) * i as f64 / (n_grid - 1) as f64).exp()));
        let (mut y, mut x) = (Vec::new(), vec![0.0; n]);
        let (mut ax, mut g) = (vec![0.0; m], vec![0.0; n]);
        let mut best = (f64::INFINITY, 0.0);
        let mut cert = 0.0f64;
        let mut curve = Vec::new();
        for &l in &lambdas {
            p.solve(l, &mut y);
            gk.combine_v(&y, &mut x);
            op.apply(&x, &mut ax, par);
            for (r, bi) in ax.iter_mut().zip(b) {
                *r = bi - *r;
            }
            op.apply_adjoint(&ax, &mut g, par);
            let gn = g
                .iter()
                .zip(&x)
                .map(|(gi, xi)| (gi - l * l * xi).powi(2))
                .sum::<f64>()
                .sqrt();
            cert = cert.max(gn / atb_norm);
            let e = x
                .iter()
                .zip(x_true)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                .sqrt()
                / t_norm;
            curve.push((l, e));
            if e < best.0 {
                best = (e, l);
            }
        }
        (best.0, best.1, cert, curve)
    }

    fn shepp_logan_64(perturbation: f64) -> (crate::problem::TestProblem, SparseProjector) {
        // Shepp–Logan, N = 64, 180 views, reconstructed with the true geometry, 1% noise.
        let tp = TestProblemOptions {
            n: 64,
            distance_perturbation: perturbation,
            angle_perturbation_deg: perturbation,
            ..Default::default()
        }
        .build()
        .unwrap();
        let op = SparseProjector::build(tp.grid, &tp.truth, Par::rayon(0)).unwrap();
        (tp, op)
    }

    /// The issue's criterion: on Shepp–Logan, N = 64, 180 views, 1% noise, reconstructed with
    /// the true geometry, hybrid LSQR with the capped adaptive weight
    /// ([`GcvWeight::AdaptiveConsistent`]) and with modified GCV has an image error within 10%
    /// of the best error of full-dimension Tikhonov over a fine λ grid (0 and 161 log-spaced
    /// values in [1e-2, 1e2]). Checked for the default test problem (perturbed true geometry)
    /// and for zero perturbations. Oracle cross-check (not run here: 53 s): a dense
    /// eigendecomposition of `AᵀA` for the first problem gives the same best, 0.0347 at
    /// λ ≈ 0.75. IR Tools' adaptive weight (the default) fails it (0.0656 and 0.0792, see
    /// `adaptive_weight_clamps_to_one_on_shepp_logan`).
    #[test]
    fn capped_weight_and_modified_gcv_on_shepp_logan_are_within_10_percent_of_the_best_lambda() {
        for perturbation in [0.5, 0.0] {
            let (tp, op) = shepp_logan_64(perturbation);
            let (e_best, l_best, cert, _) =
                certified_tikhonov_grid(&op, &tp.b, &tp.x_true, 140, (1e-2, 1e2, 161));
            assert!(
                cert < 1e-6,
                "basis too short: normal-equation residual {cert:.2e}"
            );
            let problem = LinearProblem::new(&op, &tp.b).with_x_true(&tp.x_true);
            for reg_param in [
                RegParam::WeightedGcv(GcvWeight::AdaptiveConsistent),
                RegParam::ModifiedGcv,
            ] {
                let r = HybridLsqr::new(HybridLsqrOptions {
                    reg_param,
                    ..Default::default()
                })
                .unwrap()
                .solve(&problem, &mut NoObserver)
                .unwrap();
                let e = crate::linop::norm2(
                    &r.x.iter()
                        .zip(&tp.x_true)
                        .map(|(a, b)| a - b)
                        .collect::<Vec<_>>(),
                ) / crate::linop::norm2(&tp.x_true);
                assert!((e - r.info.at_stop.rel_error.unwrap()).abs() < 1e-12);
                eprintln!(
                    "perturbation {perturbation}: best Tikhonov {e_best:.4} at lambda \
                     {l_best:.3e} (certificate {cert:.1e}); {reg_param:?} {e:.4} ({}, k = {}, \
                     lambda {:.3e})",
                    r.info.stop,
                    r.info.at_stop.iter,
                    r.info.at_stop.reg_param.unwrap()
                );
                assert!(e <= 1.1 * e_best, "{reg_param:?}: {e} vs best {e_best}");
            }
        }
    }

    /// Why IR Tools' adaptive WGCV fails the criterion above: on this well-conditioned problem
    /// (σ_min(A) ≈ 1.8 above the best λ ≈ 0.75) the stationarity weight ω* exceeds 1 at every
    /// step, so the clamped weight is 1 and the adaptive rule chooses exactly the λ of plain
    /// projected GCV, which over-regularizes.
    #[test]
    fn adaptive_weight_clamps_to_one_on_shepp_logan() {
        let (tp, op) = shepp_logan_64(0.5);
        let problem = LinearProblem::new(&op, &tp.b).with_x_true(&tp.x_true);
        let run = |reg_param| {
            HybridLsqr::new(HybridLsqrOptions {
                reg_param,
                gcv_stop: GcvStop::Off,
                max_iter: 30,
                ..Default::default()
            })
            .unwrap()
            .solve(&problem, &mut NoObserver)
            .unwrap()
        };
        let adaptive = run(RegParam::WeightedGcv(GcvWeight::Adaptive));
        let gcv = run(RegParam::Gcv);
        for (a, g) in adaptive.info.history.iter().zip(&gcv.info.history).skip(1) {
            assert_eq!(a.reg_param, g.reg_param, "iteration {}", a.iter);
        }
        let mut counts = OpCounts::default();
        let mut gk = GolubKahan::new(&op, Par::rayon(0), None, false, true, 30).unwrap();
        gk.start(&tp.b).unwrap();
        for k in 1..=30 {
            gk.adjoint_half(&mut counts).unwrap().unwrap();
            gk.forward_half(&mut counts).unwrap();
            if k > 1 {
                let p = Projected::new(&gk.alphas, &gk.betas, k).unwrap();
                assert!(p.omega_raw() > 1.0, "k = {k}: omega* = {}", p.omega_raw());
                assert!(p.s[k - 1] > 1.5, "k = {k}: sigma_k = {}", p.s[k - 1]);
            }
        }
        // Plain GCV's λ is several times the best Tikhonov λ (≈ 0.75).
        assert!(gcv.info.history[23].reg_param.unwrap() > 1.5);
    }
}
