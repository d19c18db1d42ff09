//! Implicit filtering (Kelley 2011, imfil v1.02 semantics) for bounded least squares.

use faer::Mat;

use super::{
    half_sq, lstsq_min_norm, BoundedLeastSquares, Criterion, NlsResult, NlsStop, Problem, Residuals,
};
use crate::bounds::Bounds;
use crate::error::{Error, Result};

/// Options of [`ImplicitFiltering`], with imfil v1.02's defaults.
///
/// | Name | Default | Meaning | Range |
/// |---|---|---|---|
/// | `budget` | 800 | hard limit on residual evaluations (cache hits are free) | ≥ 1 |
/// | `scale_start`, `scale_depth` | 1, 7 | stencil scales `h = 2^-scale_start, …, 2^-scale_depth` (fractions of the box width) | 0 ≤ start ≤ depth ≤ 52 |
/// | `max_iter` | 50 | Gauss–Newton steps per scale are at most `max_iter · n` | ≥ 1 |
/// | `armijo_reduction` | 0.5 | line-search step reduction factor | (0, 1) |
/// | `max_backtracks` | 3 | line-search reductions (so 4 trial points: λ = 1, ½, ¼, ⅛) | any |
/// | `max_fail` | 3 | stop after this many consecutive scales end on the small-gradient test | ≥ 1 |
/// | `termtol` | 0.01 | a scale ends when `‖z − P(z − ∇f)‖∞ < termtol · h` | ≥ 0 |
/// | `step_cap` | 10 | a direction longer than `step_cap · min(h, 1)` is scaled to that length | > 0 |
/// | `function_delta` | `None` (off) | stop when an accepted step changes `½‖F‖²` by less than this (absolute) | > 0 |
/// | `target` | `None` (off) | stop when `½‖F‖² ≤ target` | finite |
/// | `reduced_space` | `true` | ε-active-set (reduced-space) Gauss–Newton at the bounds; `false` is v1.02's plain projected step | |
/// | `complete_history` | `true` | reuse evaluations at points already seen (within `1e-12`, ∞-norm, scaled) | |
///
/// `_marker` is there so struct literals must end with `..Default::default()`.
///
/// # Example
/// ```
/// use tomocal::nonlinear::ImplicitFilteringOptions;
/// let o = ImplicitFilteringOptions { scale_depth: 5, ..Default::default() };
/// assert!(o.validate().is_ok());
/// assert!(ImplicitFilteringOptions { budget: 0, ..o }.validate().is_err());
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct ImplicitFilteringOptions {
    /// Hard limit on residual evaluations.
    pub budget: usize,
    /// The coarsest scale is `2^-scale_start`.
    pub scale_start: u32,
    /// The finest scale is `2^-scale_depth`.
    pub scale_depth: u32,
    /// Per-scale Gauss–Newton steps are at most `max_iter · n`.
    pub max_iter: usize,
    /// Line-search step reduction factor.
    pub armijo_reduction: f64,
    /// Number of line-search reductions (trial points = `max_backtracks + 1`).
    pub max_backtracks: usize,
    /// Consecutive small-gradient scale exits that stop the solve.
    pub max_fail: usize,
    /// Relative projected-gradient tolerance (multiplied by the scale).
    pub termtol: f64,
    /// Step cap factor: directions are at most `step_cap · min(h, 1)` long.
    pub step_cap: f64,
    /// Absolute change in `½‖F‖²` below which an accepted step stops the solve.
    pub function_delta: Option<f64>,
    /// Stop when `½‖F‖²` is at or below this value.
    pub target: Option<f64>,
    /// Use the ε-active-set reduced-space direction (fixes imfil v1.02's active-set slip).
    pub reduced_space: bool,
    /// Reuse evaluations at points already evaluated.
    pub complete_history: bool,
    #[doc(hidden)]
    pub _marker: NonExhaustive,
}

/// Hidden field type that keeps options structs extensible.
///
/// It carries no data: options are written as struct literals ending in `..Default::default()`.
///
/// # Example
/// ```
/// use tomocal::nonlinear::ImplicitFilteringOptions;
/// let o = ImplicitFilteringOptions { budget: 50, ..Default::default() };
/// assert_eq!(std::mem::size_of_val(&o._marker), 0);
/// assert_eq!(o._marker, ImplicitFilteringOptions::default()._marker);
/// ```
#[doc(hidden)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NonExhaustive(());

impl Default for ImplicitFilteringOptions {
    fn default() -> Self {
        Self {
            budget: 800,
            scale_start: 1,
            scale_depth: 7,
            max_iter: 50,
            armijo_reduction: 0.5,
            max_backtracks: 3,
            max_fail: 3,
            termtol: 0.01,
            step_cap: 10.0,
            function_delta: None,
            target: None,
            reduced_space: true,
            complete_history: true,
            _marker: NonExhaustive(()),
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

impl ImplicitFilteringOptions {
    /// Checks every option's range.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] naming the first offending option and its value.
    pub fn validate(&self) -> Result<()> {
        if self.budget == 0 {
            return Err(invalid("budget", self.budget, "at least 1"));
        }
        if self.scale_start > self.scale_depth || self.scale_depth > 52 {
            return Err(invalid(
                "scale_depth",
                format!("{} (scale_start {})", self.scale_depth, self.scale_start),
                "scale_start <= scale_depth <= 52",
            ));
        }
        if self.max_iter == 0 {
            return Err(invalid("max_iter", self.max_iter, "at least 1"));
        }
        if !(self.armijo_reduction > 0.0 && self.armijo_reduction < 1.0) {
            return Err(invalid(
                "armijo_reduction",
                self.armijo_reduction,
                "in (0, 1)",
            ));
        }
        if self.max_fail == 0 {
            return Err(invalid("max_fail", self.max_fail, "at least 1"));
        }
        if !(self.termtol >= 0.0 && self.termtol.is_finite()) {
            return Err(invalid("termtol", self.termtol, "finite and >= 0"));
        }
        if !(self.step_cap > 0.0 && self.step_cap.is_finite()) {
            return Err(invalid("step_cap", self.step_cap, "finite and > 0"));
        }
        if let Some(d) = self.function_delta {
            if !(d > 0.0 && d.is_finite()) {
                return Err(invalid("function_delta", d, "finite and > 0 (or None)"));
            }
        }
        if let Some(t) = self.target {
            if !t.is_finite() {
                return Err(invalid("target", t, "finite (or None)"));
            }
        }
        Ok(())
    }

    /// Sets `budget`.
    pub fn with_budget(mut self, budget: usize) -> Self {
        self.budget = budget;
        self
    }

    /// Sets the scales `2^-start, …, 2^-depth`.
    pub fn with_scales(mut self, start: u32, depth: u32) -> Self {
        self.scale_start = start;
        self.scale_depth = depth;
        self
    }

    /// Sets `function_delta`.
    pub fn with_function_delta(mut self, delta: f64) -> Self {
        self.function_delta = Some(delta);
        self
    }
}

/// Implicit filtering for `min ½‖F(p)‖²` in a box: Kelley's imfil v1.02 (least-squares mode,
/// `simple_function`), with the active-set slip fixed.
///
/// # Algorithm
/// Variables are scaled to `z ∈ [0,1]ⁿ` by the bounds and `f = ½‖F‖² / f_scale` with
/// `f_scale = 1.2 f(p0)` (1 if `f(p0) = 0`). For each scale `h = 2^-scale_start, …, 2^-scale_depth`:
/// 1. **Stencil.** Evaluate `z ± h eᵢ`; points outside `[0,1]ⁿ` are *discarded* (not projected).
///    Points evaluated before (within `1e-12`) come from the history at no cost. If no stencil
///    value is below `f(z) − 1e-14`, this is a **stencil failure**: go to the next scale.
/// 2. **Stencil Jacobian** `J` by least squares on the stencil differences (for the coordinate
///    stencil: the central difference, or the one-sided one where a side was discarded), and
///    gradient `g = JᵀF / f_scale`. If `‖z − P(z − g)‖∞ < termtol · h`, go to the next scale.
/// 3. **Direction.** With the ε-active set `A = {i : zᵢ ≤ ε, gᵢ > 0} ∪ {i : zᵢ ≥ 1 − ε, gᵢ < 0}`,
///    `ε = min(h, ‖z − P(z − g)‖∞)`: `d_I` is the (minimum-norm) Gauss–Newton solution
///    of `J_I d_I ≈ F` on the inactive variables and `d_A = g_A` (Bertsekas' reduced-space
///    projected Newton, Kelley 1999 §5.5). A part (`d_I` or `d_A`) longer than
///    `step_cap · min(h, 1)` is scaled to that length.
/// 4. **Line search.** `z⁺ = P(z − λ d)` for `λ = 1, ½, ¼, ⅛`, accepting the first *simple*
///    decrease. If none decreases, go to the next scale. After an accepted step, stop if
///    `0 < |Δ(½‖F‖²)| < function_delta`; else return to 1.
///
/// At the end of every scale the iterate is reset to the best point seen ("best point wins").
/// The solve ends after the finest scale, when `max_fail` consecutive scales end on the gradient
/// test, on `function_delta`, on `target`, or when the budget is spent; the result is the best
/// point seen.
///
/// # Differences from imfil v1.02
/// - **Active-set slip fixed.** v1.02 builds its ε-active mask with an OR of the two bound tests,
///   so every variable counts as inactive and the step is a plain Gauss–Newton step that is only
///   projected. Near a bound where the minimiser lies, that couples the free variables to a
///   direction the bound forbids. Here the reduced-space direction above is used;
///   `reduced_space: false` restores v1.02's behaviour.
/// - The budget is a **hard** limit, checked before every new evaluation (v1.02 checks between
///   steps and may overshoot by a stencil).
/// - An infeasible `p0` is projected (v1.02 refuses to run); a component with `lower == upper`
///   is fixed and removed (v1.02 would divide by a zero width).
///
/// # Cost
/// A stencil costs at most `2n` evaluations and a line search at most `max_backtracks + 1`; with
/// `n = 2` and the default 7 scales a solve typically takes 30–70 evaluations. Memory: the history
/// keeps every evaluated residual vector (`evaluations · m` floats); set `complete_history: false`
/// for very long residuals and large budgets.
///
/// # Example
/// ```
/// use tomocal::nonlinear::{BoundedLeastSquares, ImplicitFiltering, Residuals};
/// use tomocal::Bounds;
/// struct Shift;
/// impl Residuals for Shift {
///     fn dims(&self) -> (usize, usize) { (2, 2) }
///     fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
///         r[0] = p[0] - 0.3;
///         r[1] = 2.0 * (p[1] + 0.2);
///         Ok(())
///     }
/// }
/// let bounds = Bounds::new(vec![-1.0, -1.0], vec![1.0, 1.0]).unwrap();
/// let res = ImplicitFiltering::default().minimize(&Shift, &[0.0, 0.0], &bounds).unwrap();
/// assert!((res.p[0] - 0.3).abs() < 1e-6 && (res.p[1] + 0.2).abs() < 1e-6);
/// assert!(res.stop.is_success());
/// ```
///
/// # References
/// - C. T. Kelley, *Implicit Filtering*, SIAM, 2011; imfil v1.02 (MATLAB).
/// - C. T. Kelley, *Iterative Methods for Optimization*, SIAM, 1999, §5.5 (projected Newton,
///   ε-active sets).
#[doc(alias = "imfil")]
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ImplicitFiltering {
    /// The options.
    pub options: ImplicitFilteringOptions,
}

impl ImplicitFiltering {
    /// A solver with the given options (validated in [`BoundedLeastSquares::minimize`]).
    pub fn new(options: ImplicitFilteringOptions) -> Self {
        Self { options }
    }
}

/// How a scale ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ScaleEnd {
    StencilFailure,
    SmallGradient,
    LineSearchFailure,
    MaxIter,
}

/// The evaluation history (scaled points, residuals, costs).
struct History {
    n: usize,
    m: usize,
    z: Vec<f64>,
    r: Vec<f64>,
    cost: Vec<f64>,
    reuse: bool,
}

impl History {
    fn z(&self, k: usize) -> &[f64] {
        &self.z[k * self.n..(k + 1) * self.n]
    }
    fn r(&self, k: usize) -> &[f64] {
        &self.r[k * self.m..(k + 1) * self.m]
    }
    fn len(&self) -> usize {
        self.cost.len()
    }
    fn find(&self, z: &[f64]) -> Option<usize> {
        if !self.reuse {
            return None;
        }
        (0..self.len()).find(|&k| self.z(k).iter().zip(z).all(|(a, b)| (a - b).abs() <= 1e-12))
    }
}

struct Run<'p, 'a> {
    prob: &'p mut Problem<'a>,
    hist: History,
    lower: Vec<f64>,
    width: Vec<f64>,
    x: Vec<f64>,
    budget: usize,
    /// When `complete_history` is off, only a few entries are kept: indices of kept entries.
    best: usize,
    /// The scaled start and the (projected) start itself: `lower + z0 * width` may round away
    /// from it in a wide box, and the solver must never end worse than where it started.
    start: (Vec<f64>, Vec<f64>),
}

impl Run<'_, '_> {
    /// Evaluates at scaled point `z` (from the history when possible). `None` when the budget is
    /// spent.
    fn eval(&mut self, z: &[f64]) -> Result<Option<usize>> {
        if let Some(k) = self.hist.find(z) {
            return Ok(Some(k));
        }
        if self.prob.evaluations >= self.budget {
            return Ok(None);
        }
        if z == self.start.0.as_slice() {
            self.x.copy_from_slice(&self.start.1);
        } else {
            for (i, (xi, zi)) in self.x.iter_mut().zip(z).enumerate() {
                *xi = (self.lower[i] + zi * self.width[i])
                    .clamp(self.prob.lower[i], self.prob.upper[i]);
            }
        }
        let k = self.hist.len();
        self.hist.z.extend_from_slice(z);
        self.hist.r.resize((k + 1) * self.hist.m, 0.0);
        let x = std::mem::take(&mut self.x);
        let res = self.prob.eval(&x, &mut self.hist.r[k * self.hist.m..]);
        self.x = x;
        res?;
        let c = half_sq(self.hist.r(k));
        self.hist.cost.push(c);
        if c < self.hist.cost[self.best] {
            self.best = k;
        }
        Ok(Some(k))
    }

    /// Without complete history, drop every entry except `keep` (renumbered in order).
    fn compact(&mut self, keep: &mut [&mut usize]) {
        if self.hist.reuse {
            return;
        }
        let mut ks: Vec<usize> = keep.iter().map(|k| **k).collect();
        ks.push(self.best);
        ks.sort_unstable();
        ks.dedup();
        let (n, m) = (self.hist.n, self.hist.m);
        let mut z = Vec::with_capacity(ks.len() * n);
        let mut r = Vec::with_capacity(ks.len() * m);
        let mut cost = Vec::with_capacity(ks.len());
        for &k in &ks {
            z.extend_from_slice(self.hist.z(k));
            r.extend_from_slice(self.hist.r(k));
            cost.push(self.hist.cost[k]);
        }
        let map = |k: usize| ks.iter().position(|&q| q == k).unwrap_or(0);
        for k in keep.iter_mut() {
            **k = map(**k);
        }
        self.best = map(self.best);
        self.hist.z = z;
        self.hist.r = r;
        self.hist.cost = cost;
    }
}

impl BoundedLeastSquares for ImplicitFiltering {
    fn name(&self) -> &'static str {
        "implicit-filtering"
    }

    fn minimize(&self, f: &dyn Residuals, p0: &[f64], bounds: &Bounds) -> Result<NlsResult> {
        let o = &self.options;
        o.validate()?;
        let (mut prob, x0) = Problem::new(f, p0, bounds)?;
        let (n, m) = (prob.n(), prob.m);
        if n == 0 {
            let mut r = vec![0.0; m];
            prob.eval(&[], &mut r)?;
            let c = half_sq(&r);
            return Ok(prob.finish(&[], c, 0, NlsStop::AllFixed));
        }
        let lower = prob.lower.clone();
        let width: Vec<f64> = prob.upper.iter().zip(&lower).map(|(u, l)| u - l).collect();
        let z0: Vec<f64> = x0
            .iter()
            .zip(&lower)
            .zip(&width)
            .map(|((x, l), w)| ((x - l) / w).clamp(0.0, 1.0))
            .collect();
        let mut run = Run {
            prob: &mut prob,
            hist: History {
                n,
                m,
                z: Vec::with_capacity(64 * n),
                r: Vec::with_capacity(if o.complete_history { 64 * m } else { 8 * m }),
                cost: Vec::with_capacity(64),
                reuse: o.complete_history,
            },
            lower,
            width,
            x: vec![0.0; n],
            budget: o.budget,
            best: 0,
            start: (z0.clone(), x0.clone()),
        };
        let mut centre = run.eval(&z0)?.expect("budget >= 1 is validated");
        let f0 = run.hist.cost[centre];
        let fscale = if f0 > 0.0 { 1.2 * f0 } else { 1.0 };

        let mut stop: Option<NlsStop> = None;
        let mut iterations = 0usize;
        let mut failc = 0usize;
        let mut last = ScaleEnd::StencilFailure;
        let mut jac = Mat::<f64>::zeros(m, n);
        let mut g = vec![0.0; n];
        let mut d = vec![0.0; n];
        let mut zt = vec![0.0; n];
        let mut zc = vec![0.0; n];
        let mut counts = vec![0usize; n];
        let mut stencil: Vec<(usize, usize, f64)> = Vec::with_capacity(2 * n);

        'scales: for level in o.scale_start..=o.scale_depth {
            let h = 0.5f64.powi(level as i32);
            if let Some(t) = o.target {
                if run.hist.cost[run.best] <= t {
                    stop = Some(NlsStop::TargetReached);
                    break;
                }
            }
            let mut it = 0usize;
            let end = loop {
                if it >= o.max_iter * n {
                    break ScaleEnd::MaxIter;
                }
                // 1. Stencil.
                zc.copy_from_slice(run.hist.z(centre));
                let fc = run.hist.cost[centre];
                stencil.clear();
                let mut improved = false;
                for i in 0..n {
                    for sgn in [1.0, -1.0] {
                        let zi = zc[i] + sgn * h;
                        if !(0.0..=1.0).contains(&zi) {
                            continue;
                        }
                        zt.copy_from_slice(&zc);
                        zt[i] = zi;
                        match run.eval(&zt)? {
                            None => {
                                stop = Some(NlsStop::BudgetExhausted);
                                break 'scales;
                            }
                            Some(k) => {
                                if run.hist.cost[k] < fc - 1e-14 * fscale {
                                    improved = true;
                                }
                                stencil.push((k, i, sgn));
                            }
                        }
                    }
                }
                if !improved {
                    break ScaleEnd::StencilFailure;
                }
                // 2. Stencil Jacobian (least squares over the kept points) and gradient.
                jac.fill(0.0);
                counts.fill(0);
                {
                    let rc = run.hist.r(centre);
                    for &(k, i, sgn) in &stencil {
                        counts[i] += 1;
                        let rk = run.hist.r(k);
                        let col = jac.col_mut(i);
                        for (row, (a, b)) in col.iter_mut().zip(rk.iter().zip(rc)) {
                            *row += sgn * (a - b) / h;
                        }
                    }
                    for i in 0..n {
                        let c = counts[i].max(1) as f64;
                        for row in jac.col_mut(i).iter_mut() {
                            *row /= c;
                        }
                        g[i] = jac.col(i).iter().zip(rc).map(|(a, b)| a * b).sum::<f64>() / fscale;
                    }
                }
                let pg = (0..n)
                    .map(|i| (zc[i] - (zc[i] - g[i]).clamp(0.0, 1.0)).abs())
                    .fold(0.0, f64::max);
                if pg < o.termtol * h {
                    break ScaleEnd::SmallGradient;
                }
                // 3. Direction (reduced space at the ε-active bounds).
                let eps = h.min(pg);
                let active: Vec<bool> = (0..n)
                    .map(|i| {
                        o.reduced_space
                            && ((zc[i] <= eps && g[i] > 0.0) || (zc[i] >= 1.0 - eps && g[i] < 0.0))
                    })
                    .collect();
                let free: Vec<usize> = (0..n).filter(|&i| !active[i]).collect();
                d.fill(0.0);
                if !free.is_empty() {
                    let jf = Mat::from_fn(m, free.len(), |r, c| jac[(r, free[c])]);
                    let df = lstsq_min_norm(jf.as_ref(), run.hist.r(centre));
                    for (c, &i) in free.iter().enumerate() {
                        d[i] = df[c];
                    }
                }
                // The cap applies to the free and the active parts separately, so that a large
                // gradient component pressing on a bound does not shrink the free step.
                let cap = o.step_cap * h.min(1.0);
                for part in [false, true] {
                    let dn = (0..n)
                        .filter(|&i| active[i] == part)
                        .map(|i| if part { g[i] * g[i] } else { d[i] * d[i] })
                        .sum::<f64>()
                        .sqrt();
                    let scale = if dn > cap { cap / dn } else { 1.0 };
                    for i in (0..n).filter(|&i| active[i] == part) {
                        d[i] = scale * if part { g[i] } else { d[i] };
                    }
                }
                // 4. Line search with simple decrease.
                let mut lambda = 1.0;
                let mut accepted = None;
                for _ in 0..=o.max_backtracks {
                    for i in 0..n {
                        zt[i] = (zc[i] - lambda * d[i]).clamp(0.0, 1.0);
                    }
                    match run.eval(&zt)? {
                        None => {
                            stop = Some(NlsStop::BudgetExhausted);
                            break 'scales;
                        }
                        Some(k) if run.hist.cost[k] < fc => {
                            accepted = Some(k);
                            break;
                        }
                        Some(_) => lambda *= o.armijo_reduction,
                    }
                }
                let Some(k) = accepted else {
                    break ScaleEnd::LineSearchFailure;
                };
                iterations += 1;
                it += 1;
                let df = (run.hist.cost[k] - fc).abs();
                centre = k;
                if let Some(delta) = o.function_delta {
                    if df > 0.0 && df < delta {
                        stop = Some(NlsStop::Converged(Criterion::CostChange));
                        break 'scales;
                    }
                }
                if let Some(t) = o.target {
                    if run.hist.cost[run.best] <= t {
                        stop = Some(NlsStop::TargetReached);
                        break 'scales;
                    }
                }
                run.compact(&mut [&mut centre]);
            };
            last = end;
            if end == ScaleEnd::SmallGradient {
                failc += 1;
            } else {
                failc = 0;
            }
            centre = run.best;
            run.compact(&mut [&mut centre]);
            if failc >= o.max_fail {
                stop = Some(NlsStop::Converged(Criterion::Gradient));
                break;
            }
        }
        let stop = stop.unwrap_or(match last {
            ScaleEnd::StencilFailure => NlsStop::StencilFailure,
            ScaleEnd::SmallGradient => NlsStop::Converged(Criterion::Gradient),
            ScaleEnd::LineSearchFailure => NlsStop::NoProgress,
            ScaleEnd::MaxIter => NlsStop::MaxIter,
        });
        let best = run.best;
        let zb = run.hist.z(best).to_vec();
        let cost = run.hist.cost[best];
        // the point that was evaluated (the start exactly, when it is the best)
        let xb: Vec<f64> = if zb == run.start.0 {
            run.start.1.clone()
        } else {
            (0..n)
                .map(|i| {
                    (run.lower[i] + zb[i] * run.width[i])
                        .clamp(run.prob.lower[i], run.prob.upper[i])
                })
                .collect()
        };
        Ok(prob.finish(&xb, cost, iterations, stop))
    }
}
