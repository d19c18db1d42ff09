//! Finite-difference Jacobians that stay inside the bounds, and a Jacobian checker.
use faer::reborrow::ReborrowMut;

use faer::{Mat, MatMut};

use super::{Bounds, Residuals};
use crate::error::{ensure_finite, ensure_len, Error, Result};

/// A finite-difference scheme for Jacobians.
///
/// With relative step `s`, the step for component `j` is `h_j = s · max(1, |p_j|)` (positive for
/// `p_j ≥ 0`, negative otherwise, as SciPy). A difference point outside the bounds is replaced by
/// one on the other side; near a bound a central difference falls back to SciPy's one-sided
/// second-order formula (and to a first-order one where the box is narrower than `2h`).
///
/// # Example
/// ```
/// use tomocal::nonlinear::{finite_difference_jacobian, FiniteDifference, Residuals};
/// use tomocal::Bounds;
/// /// F(p) = p0², whose derivative at 1 is 2.
/// struct Sq;
/// impl Residuals for Sq {
///     fn dims(&self) -> (usize, usize) { (1, 1) }
///     fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
///         r[0] = p[0] * p[0];
///         Ok(())
///     }
/// }
/// assert_eq!(FiniteDifference::default(), FiniteDifference::Forward);
/// assert_eq!((FiniteDifference::Forward.evaluations(3), FiniteDifference::Central.evaluations(3)),
///            (3, 6));
/// // the central difference is exact for a quadratic, the forward one is off by about h
/// let bounds = Bounds::new(vec![-2.0], vec![2.0])?;
/// let fwd = finite_difference_jacobian(&Sq, &[1.0], &bounds, FiniteDifference::Forward, None)?;
/// let cen = finite_difference_jacobian(&Sq, &[1.0], &bounds, FiniteDifference::Central, None)?;
/// assert!((fwd[(0, 0)] - 2.0).abs() < 1e-7);
/// assert!((cen[(0, 0)] - 2.0).abs() < 1e-9);
/// // at the upper bound the difference point moves to the inside
/// let at_edge = Bounds::new(vec![0.0], vec![1.0])?;
/// let j = finite_difference_jacobian(&Sq, &[1.0], &at_edge, FiniteDifference::Forward, None)?;
/// assert!((j[(0, 0)] - 2.0).abs() < 1e-7);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FiniteDifference {
    /// `(F(p + h e_j) − F(p)) / h`: `n` extra evaluations, error `O(h)`. Default step `√ε ≈ 1.5e-8`.
    #[default]
    Forward,
    /// `(F(p + h e_j) − F(p − h e_j)) / 2h`: `2n` extra evaluations, error `O(h²)`. Default step
    /// `ε^(1/3) ≈ 6.1e-6`.
    Central,
}

impl FiniteDifference {
    /// The default relative step of the scheme (SciPy's).
    pub fn default_step(self) -> f64 {
        match self {
            FiniteDifference::Forward => f64::EPSILON.sqrt(),
            FiniteDifference::Central => f64::EPSILON.cbrt(),
        }
    }

    /// Evaluations one Jacobian costs for `n` parameters (away from the bounds).
    pub fn evaluations(self, n: usize) -> usize {
        match self {
            FiniteDifference::Forward => n,
            FiniteDifference::Central => 2 * n,
        }
    }
}

/// A residual evaluation closure.
pub(crate) type EvalFn<'a> = dyn FnMut(&[f64], &mut [f64]) -> Result<()> + 'a;

/// Difference Jacobian of `eval` at `x` (with `f0 = F(x)`) inside `[lower, upper]`, written into
/// `jac`. `work` must have length `m`; `x` is restored on return.
#[allow(clippy::too_many_arguments)]
pub(crate) fn fd_jacobian(
    eval: &mut EvalFn<'_>,
    x: &mut [f64],
    f0: &[f64],
    lower: &[f64],
    upper: &[f64],
    scheme: FiniteDifference,
    rel_step: f64,
    mut jac: MatMut<'_, f64>,
    work: &mut [f64],
    work2: &mut [f64],
) -> Result<()> {
    for j in 0..x.len() {
        let xj = x[j];
        let (l, u) = (lower[j], upper[j]);
        let sign = if xj >= 0.0 { 1.0 } else { -1.0 };
        let h0 = rel_step * sign * xj.abs().max(1.0);
        let inside = |t: f64| l <= t && t <= u;
        let central = scheme == FiniteDifference::Central && inside(xj + h0) && inside(xj - h0);
        if central {
            x[j] = xj + h0;
            let hp = x[j] - xj;
            eval(x, work)?;
            x[j] = xj - h0;
            let hm = xj - x[j];
            eval(x, work2)?;
            x[j] = xj;
            let mut col = jac.rb_mut().col_mut(j);
            for i in 0..f0.len() {
                col[i] = (work[i] - work2[i]) / (hp + hm);
            }
        } else if scheme == FiniteDifference::Central
            && (inside(xj + 2.0 * h0) || inside(xj - 2.0 * h0))
        {
            // Near a bound: SciPy's one-sided second-order formula
            // (−3 F(x) + 4 F(x + h) − F(x + 2h)) / 2h on the feasible side.
            let h = if inside(xj + 2.0 * h0) { h0 } else { -h0 };
            x[j] = xj + h;
            eval(x, work)?;
            x[j] = xj + 2.0 * h;
            eval(x, work2)?;
            x[j] = xj;
            let mut col = jac.rb_mut().col_mut(j);
            for i in 0..f0.len() {
                col[i] = (-3.0 * f0[i] + 4.0 * work[i] - work2[i]) / (2.0 * h);
            }
        } else {
            // One-sided: prefer the step's own side, else the other, else the roomier side.
            let h = if inside(xj + h0) {
                h0
            } else if inside(xj - h0) {
                -h0
            } else if u - xj >= xj - l {
                u - xj
            } else {
                l - xj
            };
            x[j] = (xj + h).clamp(l, u);
            let h = x[j] - xj;
            eval(x, work)?;
            x[j] = xj;
            let mut col = jac.rb_mut().col_mut(j);
            for i in 0..f0.len() {
                col[i] = (work[i] - f0[i]) / h;
            }
        }
    }
    Ok(())
}

/// The finite-difference Jacobian of `f` at `p`, using only points inside `bounds`.
///
/// `rel_step` defaults to the scheme's [`FiniteDifference::default_step`]. Costs one evaluation
/// at `p` plus [`FiniteDifference::evaluations`].
///
/// # Errors
/// [`Error::DimensionMismatch`] when `p`, `bounds` and `f.dims()` disagree;
/// [`Error::InvalidOption`] when `p` is outside `bounds`, when a
/// component has `lower == upper` (no difference possible) or when `rel_step` is not positive and
/// finite; [`Error::NonFinite`] for non-finite `p` or residuals; errors of `f`.
///
/// # Example
/// ```
/// use tomocal::nonlinear::{finite_difference_jacobian, FiniteDifference, Residuals};
/// use tomocal::Bounds;
/// struct Sq;
/// impl Residuals for Sq {
///     fn dims(&self) -> (usize, usize) { (1, 1) }
///     fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> { r[0] = p[0] * p[0]; Ok(()) }
/// }
/// let b = Bounds::new(vec![0.0], vec![1.0]).unwrap();
/// // At the upper bound the difference is taken backwards, inside the box.
/// let j = finite_difference_jacobian(&Sq, &[1.0], &b, FiniteDifference::Central, None).unwrap();
/// assert!((j[(0, 0)] - 2.0).abs() < 1e-6);
/// ```
pub fn finite_difference_jacobian(
    f: &dyn Residuals,
    p: &[f64],
    bounds: &Bounds,
    scheme: FiniteDifference,
    rel_step: Option<f64>,
) -> Result<Mat<f64>> {
    let (n, m) = f.dims();
    ensure_len("p", n, p.len())?;
    ensure_len("bounds", n, bounds.len())?;
    ensure_finite("p", p)?;
    if !bounds.contains(p) {
        return Err(Error::InvalidOption {
            option: "p",
            value: format!("{p:?}"),
            expected: "a point inside the bounds",
        });
    }
    if let Some(i) = (0..n).find(|&i| bounds.lower()[i] >= bounds.upper()[i]) {
        return Err(Error::InvalidOption {
            option: "bounds",
            value: format!("lower[{i}] == upper[{i}] == {}", bounds.lower()[i]),
            expected: "lower < upper in every component (a difference needs room)",
        });
    }
    let step = rel_step.unwrap_or(scheme.default_step());
    if !(step.is_finite() && step > 0.0) {
        return Err(Error::InvalidOption {
            option: "rel_step",
            value: step.to_string(),
            expected: "a positive finite number",
        });
    }
    let mut f0 = vec![0.0; m];
    let mut eval = |x: &[f64], r: &mut [f64]| -> Result<()> {
        f.eval(x, r)?;
        ensure_finite("residual", r)
    };
    eval(p, &mut f0)?;
    let mut jac = Mat::zeros(m, n);
    let (mut w1, mut w2) = (vec![0.0; m], vec![0.0; m]);
    let mut x = p.to_vec();
    fd_jacobian(
        &mut eval,
        &mut x,
        &f0,
        bounds.lower(),
        bounds.upper(),
        scheme,
        step,
        jac.as_mut(),
        &mut w1,
        &mut w2,
    )?;
    Ok(jac)
}

/// The result of [`check_jacobian`].
///
/// # Example
/// ```
/// use tomocal::nonlinear::{check_jacobian, Residuals};
/// /// F(p) = p0², with a wrong Jacobian (3 p0 instead of 2 p0).
/// struct Wrong;
/// impl Residuals for Wrong {
///     fn dims(&self) -> (usize, usize) { (1, 1) }
///     fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
///         r[0] = p[0] * p[0];
///         Ok(())
///     }
///     fn jacobian(&self, p: &[f64], mut j: faer::MatMut<f64>) -> Option<tomocal::Result<()>> {
///         j[(0, 0)] = 3.0 * p[0];
///         Some(Ok(()))
///     }
/// }
/// let c = check_jacobian(&Wrong, &[2.0], None)?;
/// assert_eq!(c.analytic[(0, 0)], 6.0);
/// assert!((c.numeric[(0, 0)] - 4.0).abs() < 1e-8);
/// // the error shows: 2 absolute, relative to the largest numeric entry (4)
/// assert!((c.max_abs_error - 2.0).abs() < 1e-8 && (c.max_rel_error - 0.5).abs() < 1e-8);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct JacobianCheck {
    /// The residual's analytic Jacobian at the point.
    pub analytic: Mat<f64>,
    /// The central-difference Jacobian at the point.
    pub numeric: Mat<f64>,
    /// `max |analytic − numeric|`.
    pub max_abs_error: f64,
    /// `max |analytic − numeric| / max(1, max |numeric|)`.
    pub max_rel_error: f64,
}

/// Compares [`Residuals::jacobian`] at `p` with a central difference (unbounded, relative step
/// `rel_step`, default `ε^(1/3)`). Use it to test analytic Jacobians: a correct one gives
/// `max_rel_error` around `1e-9` on smooth problems.
///
/// # Errors
/// [`Error::InvalidOption`] when `f.jacobian` returns `None` or `rel_step` is not positive;
/// [`Error::DimensionMismatch`], [`Error::NonFinite`] and errors of `f` as for
/// [`finite_difference_jacobian`].
///
/// # Example
/// ```
/// use tomocal::nonlinear::{check_jacobian, Residuals};
/// struct Sq;
/// impl Residuals for Sq {
///     fn dims(&self) -> (usize, usize) { (1, 1) }
///     fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> { r[0] = p[0] * p[0]; Ok(()) }
///     fn jacobian(&self, p: &[f64], mut j: faer::MatMut<f64>) -> Option<tomocal::Result<()>> {
///         j[(0, 0)] = 2.0 * p[0];
///         Some(Ok(()))
///     }
/// }
/// let c = check_jacobian(&Sq, &[3.0], None).unwrap();
/// assert!(c.max_rel_error < 1e-8);
/// ```
pub fn check_jacobian(
    f: &dyn Residuals,
    p: &[f64],
    rel_step: Option<f64>,
) -> Result<JacobianCheck> {
    let (n, m) = f.dims();
    ensure_len("p", n, p.len())?;
    ensure_finite("p", p)?;
    let mut analytic = Mat::zeros(m, n);
    match f.jacobian(p, analytic.as_mut()) {
        None => {
            return Err(Error::InvalidOption {
                option: "Residuals::jacobian",
                value: "None".into(),
                expected: "an analytic Jacobian (Some)",
            })
        }
        Some(r) => r?,
    }
    let big = 1e300;
    let bounds = Bounds::new(vec![-big; n], vec![big; n])?;
    let numeric = finite_difference_jacobian(f, p, &bounds, FiniteDifference::Central, rel_step)?;
    let mut max_abs_error: f64 = 0.0;
    let mut scale: f64 = 1.0;
    for j in 0..n {
        for i in 0..m {
            max_abs_error = max_abs_error.max((analytic[(i, j)] - numeric[(i, j)]).abs());
            scale = scale.max(numeric[(i, j)].abs());
        }
    }
    Ok(JacobianCheck {
        analytic,
        numeric,
        max_abs_error,
        max_rel_error: max_abs_error / scale,
    })
}
