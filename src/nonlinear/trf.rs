//! Trust-region-reflective least squares (Coleman and Li 1996), the algorithm of SciPy
//! `least_squares(method='trf', tr_solver='exact')`.

use faer::Mat;

use super::finite_diff::{fd_jacobian, FiniteDifference};
use super::imfil::NonExhaustive;
use super::{
    half_sq, thin_svd, BoundedLeastSquares, Criterion, NlsResult, NlsStop, Problem, Residuals,
};
use crate::bounds::Bounds;
use crate::error::{Error, Result};

/// Options of [`TrustRegionReflective`], with SciPy's defaults.
///
/// | Name | Default | Meaning | Range |
/// |---|---|---|---|
/// | `ftol` | 1e-8 | stop when the cost reduction `dF < ftol · F` (and the step was good) | [0, 1) |
/// | `xtol` | 1e-8 | stop when `‖dx‖ < xtol · (xtol + ‖x‖)` | [0, 1) |
/// | `gtol` | 1e-8 | stop when `‖v ∘ g‖∞ < gtol` (Coleman–Li scaled gradient) | [0, 1) |
/// | `max_evaluations` | `None`: `100 n (1 + c)` | hard limit on residual evaluations, difference evaluations included; `c` = evaluations per Jacobian (0 analytic, `n` forward, `2n` central), so the default equals SciPy's `max_nfev = 100 n` | ≥ 1 |
/// | `max_iter` | `None` | limit on trust-region iterations (SciPy has none) | ≥ 1 |
/// | `jacobian` | `Forward` | difference scheme when [`Residuals::jacobian`] returns `None` | |
/// | `rel_step` | `None`: scheme default | relative difference step `s`: `h_j = s · max(1, |p_j|)` | > 0 |
///
/// At least one of the three tolerances must be `≥ f64::EPSILON` (as in SciPy).
///
/// # The difference step on kinked objectives
/// The objective of the geometry fit is continuous but only piecewise smooth. A difference with
/// the default step (`√ε ≈ 1.5e-8` of `max(1, |p|)`) sees only the local linear piece or the
/// high-frequency texture: the model Jacobian is the derivative of the *current piece*, and TRF
/// converges (or stalls, `NoProgress`-like tolerance stops) at the nearest kink. A step comparable
/// to the scale of the features one wants to average over (e.g. `rel_step` of `1e-3 .. 1e-2` of
/// the box width, when the parameters are O(1)) smooths the model like implicit filtering's
/// stencil, at the cost of first-order accuracy near the minimiser. The central scheme halves
/// the bias for the same step at twice the cost.
///
/// # Example
/// ```
/// use tomocal::nonlinear::{FiniteDifference, TrustRegionReflectiveOptions};
/// let o = TrustRegionReflectiveOptions { jacobian: FiniteDifference::Central, ..Default::default() };
/// assert!(o.validate().is_ok());
/// assert!(TrustRegionReflectiveOptions { rel_step: Some(-1.0), ..o }.validate().is_err());
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct TrustRegionReflectiveOptions {
    /// Relative cost-reduction tolerance.
    pub ftol: f64,
    /// Relative step tolerance.
    pub xtol: f64,
    /// Scaled-gradient tolerance.
    pub gtol: f64,
    /// Hard limit on residual evaluations (difference evaluations included).
    pub max_evaluations: Option<usize>,
    /// Limit on trust-region iterations.
    pub max_iter: Option<usize>,
    /// Difference scheme used when the residual has no analytic Jacobian.
    pub jacobian: FiniteDifference,
    /// Relative difference step (default: the scheme's).
    pub rel_step: Option<f64>,
    #[doc(hidden)]
    pub _marker: NonExhaustive,
}

impl Default for TrustRegionReflectiveOptions {
    fn default() -> Self {
        Self {
            ftol: 1e-8,
            xtol: 1e-8,
            gtol: 1e-8,
            max_evaluations: None,
            max_iter: None,
            jacobian: FiniteDifference::Forward,
            rel_step: None,
            _marker: NonExhaustive::default(),
        }
    }
}

fn invalid(option: &'static str, value: impl ToString, expected: &'static str) -> Error {
    Error::InvalidOption {
        option,
        value: value.to_string(),
        expected,
    }
}

impl TrustRegionReflectiveOptions {
    /// Checks every option's range.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] naming the first offending option and its value.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("ftol", self.ftol),
            ("xtol", self.xtol),
            ("gtol", self.gtol),
        ] {
            if !(0.0..1.0).contains(&v) {
                return Err(invalid(name, v, "in [0, 1)"));
            }
        }
        if self.ftol < f64::EPSILON && self.xtol < f64::EPSILON && self.gtol < f64::EPSILON {
            return Err(invalid(
                "ftol",
                format!("{} (xtol {}, gtol {})", self.ftol, self.xtol, self.gtol),
                "at least one of ftol, xtol, gtol >= f64::EPSILON",
            ));
        }
        if self.max_evaluations == Some(0) {
            return Err(invalid("max_evaluations", 0, "at least 1 (or None)"));
        }
        if self.max_iter == Some(0) {
            return Err(invalid("max_iter", 0, "at least 1 (or None)"));
        }
        if let Some(s) = self.rel_step {
            if !(s > 0.0 && s.is_finite()) {
                return Err(invalid("rel_step", s, "finite and > 0 (or None)"));
            }
        }
        Ok(())
    }

    /// Sets `ftol`, `xtol` and `gtol` at once.
    pub fn with_tolerances(mut self, ftol: f64, xtol: f64, gtol: f64) -> Self {
        self.ftol = ftol;
        self.xtol = xtol;
        self.gtol = gtol;
        self
    }

    /// Sets the difference scheme and relative step.
    pub fn with_differences(mut self, scheme: FiniteDifference, rel_step: Option<f64>) -> Self {
        self.jacobian = scheme;
        self.rel_step = rel_step;
        self
    }

    /// Sets `max_evaluations`.
    pub fn with_max_evaluations(mut self, max: usize) -> Self {
        self.max_evaluations = Some(max);
        self
    }
}

/// Trust-region-reflective bounded least squares (Coleman–Li), a port of SciPy's
/// `least_squares(method='trf', tr_solver='exact', x_scale=1)`; MATLAB `lsqnonlin`'s default
/// algorithm is the same method.
///
/// # Algorithm
/// With `g = JᵀF` and the Coleman–Li scaling `vᵢ` (distance to the bound the negative gradient
/// points to, 1 where no bound is in that direction), each iteration works in the scaled
/// variables `p = D p̂`, `D = diag(√v)`:
/// 1. Stop if `‖v ∘ g‖∞ < gtol`.
/// 2. Solve the trust-region subproblem `min ‖Ĵ p̂ + F‖² + p̂ᵀ C p̂`, `‖p̂‖ ≤ Δ`, with
///    `Ĵ = J D`, `C = diag(g ∘ dv)`, exactly by a thin SVD (faer) of `[Ĵ; C^½]` and a
///    Levenberg–Marquardt parameter found by safeguarded Newton iteration (Moré 1978).
/// 3. If the step leaves the box, choose the best of: the step truncated at the bound (times
///    `θ = max(0.995, 1 − ‖v∘g‖∞)`), the **reflected** step (the hit components mirrored) and the
///    scaled anti-gradient, each minimising the quadratic model along its line.
/// 4. Evaluate at the strictly feasible new point; the ratio of actual to predicted reduction
///    updates `Δ` (×¼ of the step below 0.25, ×2 above 0.75 when the step hit the region's
///    boundary). Stop on `dF < ftol·F` (with ratio > 0.25) or `‖dx‖ < xtol (xtol + ‖x‖)`;
///    otherwise repeat 2–4 until the cost decreases.
/// 5. Recompute `J` at the accepted point: [`Residuals::jacobian`] when it returns `Some`, else
///    the difference scheme of the options (points inside the bounds).
///
/// The start `p0` is projected onto the box and then moved into its interior by a relative
/// `1e-10` (SciPy's `make_strictly_feasible`), so the first evaluation may differ from `p0` by
/// that much.
///
/// # Example
/// ```
/// use tomocal::nonlinear::{BoundedLeastSquares, Residuals, TrustRegionReflective};
/// use tomocal::Bounds;
/// struct Shift;
/// impl Residuals for Shift {
///     fn dims(&self) -> (usize, usize) { (2, 2) }
///     fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
///         r[0] = p[0] - 3.0; // minimiser outside the box: p0 = 1 is active
///         r[1] = 2.0 * (p[1] + 0.2);
///         Ok(())
///     }
/// }
/// let bounds = Bounds::new(vec![-1.0, -1.0], vec![1.0, 1.0]).unwrap();
/// let res = TrustRegionReflective::default().minimize(&Shift, &[0.0, 0.0], &bounds).unwrap();
/// assert!((res.p[0] - 1.0).abs() < 1e-6 && (res.p[1] + 0.2).abs() < 1e-6);
/// assert!(res.stop.is_success());
/// ```
///
/// # References
/// - T. F. Coleman and Y. Li, *SIAM J. Optim.* 6(2), 1996, 418–445.
/// - M. A. Branch, T. F. Coleman and Y. Li, *SIAM J. Sci. Comput.* 21(1), 1999, 1–23.
/// - J. J. Moré, "The Levenberg–Marquardt algorithm: implementation and theory", 1978.
/// - SciPy `scipy/optimize/_lsq/trf.py` and `common.py` (the reference implementation ported).
#[doc(alias = "lsqnonlin")]
#[doc(alias = "least_squares")]
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TrustRegionReflective {
    /// The options.
    pub options: TrustRegionReflectiveOptions,
}

impl TrustRegionReflective {
    /// A solver with the given options (validated in [`BoundedLeastSquares::minimize`]).
    pub fn new(options: TrustRegionReflectiveOptions) -> Self {
        Self { options }
    }
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn next_up(x: f64) -> f64 {
    if x.is_nan() || x == f64::INFINITY {
        return x;
    }
    if x == 0.0 {
        return f64::from_bits(1);
    }
    let b = x.to_bits();
    if x > 0.0 {
        f64::from_bits(b + 1)
    } else {
        f64::from_bits(b - 1)
    }
}

fn next_down(x: f64) -> f64 {
    -next_up(-x)
}

/// SciPy `find_active_constraints`: -1 at the lower bound, 1 at the upper, 0 inside.
fn active(x: f64, l: f64, u: f64, rtol: f64) -> i8 {
    if rtol == 0.0 {
        return if x <= l {
            -1
        } else if x >= u {
            1
        } else {
            0
        };
    }
    let (ld, ud) = (x - l, u - x);
    let (lt, ut) = (rtol * l.abs().max(1.0), rtol * u.abs().max(1.0));
    if ld <= ud.min(lt) {
        -1
    } else if ud <= ld.min(ut) {
        1
    } else {
        0
    }
}

/// SciPy `make_strictly_feasible`.
fn make_strictly_feasible(x: &mut [f64], lb: &[f64], ub: &[f64], rstep: f64) {
    for i in 0..x.len() {
        let (l, u) = (lb[i], ub[i]);
        match active(x[i], l, u, rstep) {
            -1 => {
                x[i] = if rstep == 0.0 {
                    next_up(l)
                } else {
                    l + rstep * l.abs().max(1.0)
                }
            }
            1 => {
                x[i] = if rstep == 0.0 {
                    next_down(u)
                } else {
                    u - rstep * u.abs().max(1.0)
                }
            }
            _ => {}
        }
        if x[i] < l || x[i] > u {
            x[i] = 0.5 * (l + u);
        }
    }
}

/// SciPy `CL_scaling_vector` (all bounds finite).
fn cl_scaling(x: &[f64], g: &[f64], lb: &[f64], ub: &[f64], v: &mut [f64], dv: &mut [f64]) {
    for i in 0..x.len() {
        v[i] = 1.0;
        dv[i] = 0.0;
        if g[i] < 0.0 {
            v[i] = ub[i] - x[i];
            dv[i] = -1.0;
        }
        if g[i] > 0.0 {
            v[i] = x[i] - lb[i];
            dv[i] = 1.0;
        }
    }
}

/// SciPy `step_size_to_bound`: the largest `t` with `x + t s` feasible, and the hit pattern.
fn step_size_to_bound(x: &[f64], s: &[f64], lb: &[f64], ub: &[f64], hits: &mut [i8]) -> f64 {
    let mut min_step = f64::INFINITY;
    let n = x.len();
    let mut steps = [f64::INFINITY; 8];
    let mut big = Vec::new();
    let steps: &mut [f64] = if n <= 8 {
        &mut steps[..n]
    } else {
        big.resize(n, f64::INFINITY);
        &mut big
    };
    for i in 0..n {
        if s[i] != 0.0 {
            steps[i] = ((lb[i] - x[i]) / s[i]).max((ub[i] - x[i]) / s[i]);
        }
        min_step = min_step.min(steps[i]);
    }
    for i in 0..n {
        #[allow(clippy::float_cmp)]
        let eq = steps[i] == min_step;
        hits[i] = if eq && s[i] != 0.0 {
            s[i].signum() as i8
        } else {
            0
        };
    }
    min_step
}

/// SciPy `intersect_trust_region`: the roots `t1 < t2` of `‖x + t s‖ = Δ`.
fn intersect_trust_region(x: &[f64], s: &[f64], delta: f64) -> (f64, f64) {
    let a = dot(s, s);
    if a == 0.0 {
        return (0.0, 0.0);
    }
    let b = dot(x, s);
    let c = (dot(x, x) - delta * delta).min(0.0);
    let d = (b * b - a * c).sqrt();
    let q = -(b + d.copysign(b));
    if q == 0.0 {
        return (0.0, 0.0);
    }
    let (t1, t2) = (q / a, c / q);
    if t1 < t2 {
        (t1, t2)
    } else {
        (t2, t1)
    }
}

/// The scaled model: `Ĵ` (m×n), `diag_h`, `ĝ`.
struct Model<'a> {
    jh: &'a Mat<f64>,
    diag: &'a [f64],
    g: &'a [f64],
    work: Vec<f64>,
    work2: Vec<f64>,
}

impl Model<'_> {
    fn jmul(jh: &Mat<f64>, s: &[f64], out: &mut [f64]) {
        out.fill(0.0);
        for (j, &sj) in s.iter().enumerate() {
            if sj != 0.0 {
                for (o, a) in out.iter_mut().zip(jh.col(j).iter()) {
                    *o += a * sj;
                }
            }
        }
    }

    /// SciPy `evaluate_quadratic`: `½ (‖Ĵs‖² + sᵀ C s) + ĝᵀ s`.
    fn evaluate(&mut self, s: &[f64]) -> f64 {
        Self::jmul(self.jh, s, &mut self.work);
        let mut q = dot(&self.work, &self.work);
        q += s.iter().zip(self.diag).map(|(a, d)| a * d * a).sum::<f64>();
        0.5 * q + dot(s, self.g)
    }

    /// SciPy `build_quadratic_1d`: coefficients of `t ↦ model(s0 + t s)`.
    fn quadratic_1d(&mut self, s: &[f64], s0: Option<&[f64]>) -> (f64, f64, f64) {
        Self::jmul(self.jh, s, &mut self.work);
        let mut a = dot(&self.work, &self.work);
        a += s.iter().zip(self.diag).map(|(x, d)| x * d * x).sum::<f64>();
        a *= 0.5;
        let mut b = dot(self.g, s);
        let mut c = 0.0;
        if let Some(s0) = s0 {
            Self::jmul(self.jh, s0, &mut self.work2);
            b += dot(&self.work2, &self.work);
            c = 0.5 * dot(&self.work2, &self.work2) + dot(self.g, s0);
            b += s0
                .iter()
                .zip(self.diag)
                .zip(s)
                .map(|((x, d), y)| x * d * y)
                .sum::<f64>();
            c += 0.5
                * s0.iter()
                    .zip(self.diag)
                    .map(|(x, d)| x * d * x)
                    .sum::<f64>();
        }
        (a, b, c)
    }
}

/// SciPy `minimize_quadratic_1d` on `[lb, ub]`.
fn minimize_quadratic_1d(a: f64, b: f64, lb: f64, ub: f64, c: f64) -> (f64, f64) {
    let mut ts = [lb, ub, f64::NAN];
    let mut k = 2;
    if a != 0.0 {
        let e = -0.5 * b / a;
        if lb < e && e < ub {
            ts[2] = e;
            k = 3;
        }
    }
    let mut best = (ts[0], ts[0] * (a * ts[0] + b) + c);
    for &t in &ts[1..k] {
        let y = t * (a * t + b) + c;
        if y < best.1 {
            best = (t, y);
        }
    }
    best
}

/// SciPy `solve_lsq_trust_region`: returns `(p̂, α)`.
fn solve_lsq_trust_region(
    n: usize,
    m: usize,
    uf: &[f64],
    s: &[f64],
    v: &Mat<f64>,
    delta: f64,
    initial_alpha: f64,
) -> (Vec<f64>, f64) {
    let k = s.len();
    let suf: Vec<f64> = (0..k).map(|i| s[i] * uf[i]).collect();
    let vmul = |coef: &dyn Fn(usize) -> f64| -> Vec<f64> {
        let mut p = vec![0.0; n];
        for c in 0..k {
            let w = coef(c);
            for (j, pj) in p.iter_mut().enumerate() {
                *pj += v[(j, c)] * w;
            }
        }
        p
    };
    let full_rank = m >= n && k == n && s[k - 1] > f64::EPSILON * m as f64 * s[0];
    if full_rank {
        let p = vmul(&|c| -uf[c] / s[c]);
        if norm(&p) <= delta {
            return (p, 0.0);
        }
    }
    let phi_and_derivative = |alpha: f64| -> (f64, f64) {
        let mut pn2 = 0.0;
        let mut dsum = 0.0;
        for i in 0..k {
            let den = s[i] * s[i] + alpha;
            pn2 += (suf[i] / den).powi(2);
            dsum += suf[i] * suf[i] / (den * den * den);
        }
        let pn = pn2.sqrt();
        (pn - delta, -dsum / pn)
    };
    let mut alpha_upper = norm(&suf) / delta;
    let mut alpha_lower = if full_rank {
        let (phi, dphi) = phi_and_derivative(0.0);
        -phi / dphi
    } else {
        0.0
    };
    let mut alpha = if !full_rank && initial_alpha == 0.0 {
        (0.001 * alpha_upper).max((alpha_lower * alpha_upper).sqrt())
    } else {
        initial_alpha
    };
    for _ in 0..10 {
        if alpha < alpha_lower || alpha > alpha_upper {
            alpha = (0.001 * alpha_upper).max((alpha_lower * alpha_upper).sqrt());
        }
        let (phi, dphi) = phi_and_derivative(alpha);
        if phi < 0.0 {
            alpha_upper = alpha;
        }
        let ratio = phi / dphi;
        alpha_lower = alpha_lower.max(alpha - ratio);
        alpha -= (phi + delta) * ratio / delta;
        if phi.abs() < 0.01 * delta {
            break;
        }
    }
    let mut p = vmul(&|c| -suf[c] / (s[c] * s[c] + alpha));
    let pn = norm(&p);
    if pn > 0.0 {
        for x in p.iter_mut() {
            *x *= delta / pn;
        }
    }
    (p, alpha)
}

/// SciPy `update_tr_radius`.
fn update_tr_radius(
    delta: f64,
    ared: f64,
    pred: f64,
    step_norm: f64,
    bound_hit: bool,
) -> (f64, f64) {
    let ratio = if pred > 0.0 {
        ared / pred
    } else if pred == 0.0 && ared == 0.0 {
        1.0
    } else {
        0.0
    };
    let delta = if ratio < 0.25 {
        0.25 * step_norm
    } else if ratio > 0.75 && bound_hit {
        2.0 * delta
    } else {
        delta
    };
    (delta, ratio)
}

/// SciPy `check_termination`.
fn check_termination(
    df: f64,
    f: f64,
    dx_norm: f64,
    x_norm: f64,
    ratio: f64,
    ftol: f64,
    xtol: f64,
) -> Option<Criterion> {
    let ftol_ok = df < ftol * f && ratio > 0.25;
    let xtol_ok = dx_norm < xtol * (xtol + x_norm);
    match (ftol_ok, xtol_ok) {
        (true, true) => Some(Criterion::CostChangeAndStep),
        (true, false) => Some(Criterion::CostChange),
        (false, true) => Some(Criterion::Step),
        _ => None,
    }
}

struct Step {
    step: Vec<f64>,
    step_h: Vec<f64>,
    predicted: f64,
}

/// SciPy `select_step`.
#[allow(clippy::too_many_arguments)]
fn select_step(
    x: &[f64],
    model: &mut Model<'_>,
    mut p: Vec<f64>,
    mut p_h: Vec<f64>,
    d: &[f64],
    delta: f64,
    lb: &[f64],
    ub: &[f64],
    theta: f64,
) -> Step {
    let n = x.len();
    let inside = (0..n).all(|i| {
        let t = x[i] + p[i];
        lb[i] <= t && t <= ub[i]
    });
    if inside {
        let value = model.evaluate(&p_h);
        return Step {
            step: p,
            step_h: p_h,
            predicted: -value,
        };
    }
    let mut hits = vec![0i8; n];
    let p_stride = step_size_to_bound(x, &p, lb, ub, &mut hits);
    let mut r_h = p_h.clone();
    for i in 0..n {
        if hits[i] != 0 {
            r_h[i] = -r_h[i];
        }
    }
    let mut r: Vec<f64> = (0..n).map(|i| d[i] * r_h[i]).collect();
    for i in 0..n {
        p[i] *= p_stride;
        p_h[i] *= p_stride;
    }
    let x_on_bound: Vec<f64> = (0..n).map(|i| x[i] + p[i]).collect();
    let (_, to_tr) = intersect_trust_region(&p_h, &r_h, delta);
    let mut hits2 = vec![0i8; n];
    let to_bound = step_size_to_bound(&x_on_bound, &r, lb, ub, &mut hits2);
    let r_stride = to_bound.min(to_tr);
    let (r_lo, r_hi) = if r_stride > 0.0 {
        let lo = (1.0 - theta) * p_stride / r_stride;
        #[allow(clippy::float_cmp)]
        let hi = if r_stride == to_bound {
            theta * to_bound
        } else {
            to_tr
        };
        (lo, hi)
    } else {
        (0.0, -1.0)
    };
    let r_value = if r_lo <= r_hi {
        let (a, b, c) = model.quadratic_1d(&r_h, Some(&p_h));
        let (t, val) = minimize_quadratic_1d(a, b, r_lo, r_hi, c);
        for i in 0..n {
            r_h[i] = r_h[i] * t + p_h[i];
            r[i] = r_h[i] * d[i];
        }
        val
    } else {
        f64::INFINITY
    };
    for i in 0..n {
        p[i] *= theta;
        p_h[i] *= theta;
    }
    let p_value = model.evaluate(&p_h);
    let mut ag_h: Vec<f64> = model.g.iter().map(|v| -v).collect();
    let mut ag: Vec<f64> = (0..n).map(|i| d[i] * ag_h[i]).collect();
    let agn = norm(&ag_h);
    let ag_value = if agn > 0.0 {
        let to_tr = delta / agn;
        let to_bound = step_size_to_bound(x, &ag, lb, ub, &mut hits2);
        let ag_stride = if to_bound < to_tr {
            theta * to_bound
        } else {
            to_tr
        };
        let (a, b, _) = model.quadratic_1d(&ag_h, None);
        let (t, val) = minimize_quadratic_1d(a, b, 0.0, ag_stride, 0.0);
        for i in 0..n {
            ag_h[i] *= t;
            ag[i] *= t;
        }
        val
    } else {
        f64::INFINITY
    };
    if p_value < r_value && p_value < ag_value {
        Step {
            step: p,
            step_h: p_h,
            predicted: -p_value,
        }
    } else if r_value < p_value && r_value < ag_value {
        Step {
            step: r,
            step_h: r_h,
            predicted: -r_value,
        }
    } else {
        Step {
            step: ag,
            step_h: ag_h,
            predicted: -ag_value,
        }
    }
}

impl TrustRegionReflective {
    /// Computes the Jacobian at `x` (analytic when available). Returns whether it was analytic,
    /// or `None` when a difference Jacobian would leave no evaluation for a step within `budget`.
    #[allow(clippy::too_many_arguments)]
    fn jacobian(
        &self,
        prob: &mut Problem<'_>,
        x: &mut [f64],
        f: &[f64],
        jac: &mut Mat<f64>,
        w1: &mut [f64],
        w2: &mut [f64],
        budget: usize,
    ) -> Result<Option<bool>> {
        if let Some(res) = prob.jacobian(x, jac.as_mut()) {
            res?;
            return Ok(Some(true));
        }
        let scheme = self.options.jacobian;
        if prob.evaluations + scheme.evaluations(x.len()) >= budget {
            return Ok(None);
        }
        let step = self.options.rel_step.unwrap_or(scheme.default_step());
        let (lower, upper) = (prob.lower.clone(), prob.upper.clone());
        let mut eval = |p: &[f64], r: &mut [f64]| prob.eval(p, r);
        fd_jacobian(
            &mut eval,
            x,
            f,
            &lower,
            &upper,
            scheme,
            step,
            jac.as_mut(),
            w1,
            w2,
        )?;
        Ok(Some(false))
    }
}

impl BoundedLeastSquares for TrustRegionReflective {
    fn name(&self) -> &'static str {
        "trust-region-reflective"
    }

    fn minimize(&self, f: &dyn Residuals, p0: &[f64], bounds: &Bounds) -> Result<NlsResult> {
        let o = &self.options;
        o.validate()?;
        let (mut prob, mut x) = Problem::new(f, p0, bounds)?;
        let (n, m) = (prob.n(), prob.m);
        let mut fv = vec![0.0; m];
        if n == 0 {
            prob.eval(&[], &mut fv)?;
            let c = half_sq(&fv);
            return Ok(prob.finish(&[], c, 0, NlsStop::AllFixed));
        }
        let (lb, ub) = (prob.lower.clone(), prob.upper.clone());
        let given = x.clone();
        make_strictly_feasible(&mut x, &lb, &ub, 1e-10);
        // A start on a bound is moved inside (the method needs an interior point); the given
        // start is evaluated too, when the budget allows, so that the result is never worse.
        let fallback = if x != given && o.max_evaluations.is_none_or(|b| b >= 2) {
            prob.eval(&given, &mut fv)?;
            Some((given, half_sq(&fv)))
        } else {
            None
        };
        let better =
            |prob: &mut Problem<'_>, x: &[f64], cost: f64, iterations, stop| match &fallback {
                Some((p, c)) if *c < cost => prob.finish(p, *c, iterations, stop),
                _ => prob.finish(x, cost, iterations, stop),
            };
        prob.eval(&x, &mut fv)?;
        let mut cost = half_sq(&fv);
        let mut jac = Mat::<f64>::zeros(m, n);
        let (mut w1, mut w2) = (vec![0.0; m], vec![0.0; m]);
        let fd_budget = o
            .max_evaluations
            .unwrap_or(100 * n * (1 + o.jacobian.evaluations(n)));
        let Some(analytic) = self.jacobian(
            &mut prob, &mut x, &fv, &mut jac, &mut w1, &mut w2, fd_budget,
        )?
        else {
            return Ok(better(&mut prob, &x, cost, 0, NlsStop::BudgetExhausted));
        };
        let jac_cost = if analytic {
            0
        } else {
            o.jacobian.evaluations(n)
        };
        let budget = o.max_evaluations.unwrap_or(100 * n * (1 + jac_cost));
        let grad = |jac: &Mat<f64>, fv: &[f64], g: &mut [f64]| {
            for (j, gj) in g.iter_mut().enumerate() {
                *gj = dot(jac.col_as_slice(j), fv);
            }
        };
        let mut g = vec![0.0; n];
        grad(&jac, &fv, &mut g);
        let (mut v, mut dv) = (vec![0.0; n], vec![0.0; n]);
        cl_scaling(&x, &g, &lb, &ub, &mut v, &mut dv);
        let mut delta = norm(&(0..n).map(|i| x[i] / v[i].sqrt()).collect::<Vec<_>>());
        if delta == 0.0 || !delta.is_finite() {
            delta = 1.0;
        }
        let mut alpha = 0.0;
        let mut status: Option<NlsStop> = None;
        let mut iterations = 0usize;
        let mut jaug = Mat::<f64>::zeros(m + n, n);
        let mut jh = Mat::<f64>::zeros(m, n);
        let mut f_new = vec![0.0; m];
        let mut d = vec![0.0; n];
        let mut diag_h = vec![0.0; n];
        let mut g_h = vec![0.0; n];
        loop {
            cl_scaling(&x, &g, &lb, &ub, &mut v, &mut dv);
            let g_norm = (0..n).map(|i| (g[i] * v[i]).abs()).fold(0.0, f64::max);
            if g_norm < o.gtol {
                status = Some(NlsStop::Converged(Criterion::Gradient));
            }
            if status.is_some() {
                break;
            }
            if prob.evaluations >= budget {
                status = Some(NlsStop::BudgetExhausted);
                break;
            }
            if o.max_iter.is_some_and(|k| iterations >= k) {
                status = Some(NlsStop::MaxIter);
                break;
            }
            for i in 0..n {
                d[i] = v[i].sqrt();
                diag_h[i] = g[i] * dv[i];
                g_h[i] = d[i] * g[i];
            }
            for j in 0..n {
                for i in 0..m {
                    let a = jac[(i, j)] * d[j];
                    jh[(i, j)] = a;
                    jaug[(i, j)] = a;
                }
                for i in 0..n {
                    jaug[(m + i, j)] = if i == j { diag_h[j].sqrt() } else { 0.0 };
                }
            }
            let svd = thin_svd(jaug.as_ref());
            let uf: Vec<f64> = (0..svd.s.len())
                .map(|k| {
                    svd.u
                        .col(k)
                        .iter()
                        .take(m)
                        .zip(&fv)
                        .map(|(a, b)| a * b)
                        .sum()
                })
                .collect();
            let theta = 0.995f64.max(1.0 - g_norm);
            let mut model = Model {
                jh: &jh,
                diag: &diag_h,
                g: &g_h,
                work: vec![0.0; m],
                work2: vec![0.0; m],
            };
            let mut actual_reduction = -1.0;
            let mut cost_new = cost;
            let mut x_new = x.clone();
            while actual_reduction <= 0.0 && prob.evaluations < budget {
                let (p_h, a) = solve_lsq_trust_region(n, m, &uf, &svd.s, &svd.v, delta, alpha);
                alpha = a;
                let p: Vec<f64> = (0..n).map(|i| d[i] * p_h[i]).collect();
                let st = select_step(&x, &mut model, p, p_h, &d, delta, &lb, &ub, theta);
                for i in 0..n {
                    x_new[i] = x[i] + st.step[i];
                }
                make_strictly_feasible(&mut x_new, &lb, &ub, 0.0);
                prob.eval(&x_new, &mut f_new)?;
                let step_h_norm = norm(&st.step_h);
                cost_new = half_sq(&f_new);
                actual_reduction = cost - cost_new;
                let (delta_new, ratio) = update_tr_radius(
                    delta,
                    actual_reduction,
                    st.predicted,
                    step_h_norm,
                    step_h_norm > 0.95 * delta,
                );
                let step_norm = norm(&st.step);
                if let Some(c) = check_termination(
                    actual_reduction,
                    cost,
                    step_norm,
                    norm(&x),
                    ratio,
                    o.ftol,
                    o.xtol,
                ) {
                    status = Some(NlsStop::Converged(c));
                    break;
                }
                alpha *= delta / delta_new;
                delta = delta_new;
            }
            if actual_reduction > 0.0 {
                std::mem::swap(&mut x, &mut x_new);
                std::mem::swap(&mut fv, &mut f_new);
                cost = cost_new;
                if status.is_none() {
                    match self
                        .jacobian(&mut prob, &mut x, &fv, &mut jac, &mut w1, &mut w2, budget)?
                    {
                        None => status = Some(NlsStop::BudgetExhausted),
                        Some(_) => grad(&jac, &fv, &mut g),
                    }
                }
            }
            iterations += 1;
        }
        let stop = status.unwrap_or(NlsStop::BudgetExhausted);
        Ok(better(&mut prob, &x, cost, iterations, stop))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn next_up_down_are_adjacent() {
        for &x in &[0.0, 1.0, -1.0, 1e-300, -3.5e10] {
            let u = next_up(x);
            let dn = next_down(x);
            assert!(u > x && dn < x);
            assert!((u + x) / 2.0 == x || (u + x) / 2.0 == u);
        }
    }

    #[test]
    fn quadratic_1d_minimum_matches_closed_form() {
        // y = 2 t^2 - 4 t + 1 on [0, 3]: minimum at t = 1, value -1.
        let (t, y) = minimize_quadratic_1d(2.0, -4.0, 0.0, 3.0, 1.0);
        assert!((t - 1.0).abs() < 1e-15 && (y + 1.0).abs() < 1e-15);
        // Outside the interval: endpoint.
        let (t, _) = minimize_quadratic_1d(2.0, -4.0, 2.0, 3.0, 1.0);
        assert_eq!(t, 2.0);
    }

    #[test]
    fn trust_region_subproblem_satisfies_its_optimality_conditions() {
        // J = diag(3, 1), f = (3, 1): the Gauss-Newton step is (-1, -1), norm sqrt 2.
        let j = faer::mat![[3.0, 0.0], [0.0, 1.0]];
        let svd = thin_svd(j.as_ref());
        let f = [3.0, 1.0];
        let uf: Vec<f64> = (0..2)
            .map(|k| svd.u.col(k).iter().zip(&f).map(|(a, b)| a * b).sum())
            .collect();
        let (p, alpha) = solve_lsq_trust_region(2, 2, &uf, &svd.s, &svd.v, 10.0, 0.0);
        assert_eq!(alpha, 0.0);
        assert!((p[0] + 1.0).abs() < 1e-12 && (p[1] + 1.0).abs() < 1e-12);
        // Small radius: ‖p‖ = Δ and (JᵀJ + αI) p = -Jᵀf.
        let (p, alpha) = solve_lsq_trust_region(2, 2, &uf, &svd.s, &svd.v, 0.5, 0.0);
        assert!((norm(&p) - 0.5).abs() < 1e-12);
        let r0 = (9.0 + alpha) * p[0] + 9.0;
        let r1 = (1.0 + alpha) * p[1] + 1.0;
        // The Newton iteration stops at |phi| < 0.01 Δ, then rescales: conditions hold to ~1%.
        assert!(
            r0.abs() < 0.05 * 9.0 && r1.abs() < 0.05,
            "{r0} {r1} alpha {alpha}"
        );
    }
}
