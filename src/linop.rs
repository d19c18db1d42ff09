//! The [`LinearOperator`] trait, a dense implementation for tests, and the operator-norm estimate.
//!
//! Operators work on plain `f64` slices (faer's `ColRef::from_slice` / `ColMut` views convert
//! without copying), overwrite a caller-provided output, and take faer's [`Par`] as the one
//! parallelism knob.
//!
//! # Example
//! ```
//! use tomocal::linop::{dot, norm_estimate, LinearOperator};
//! use tomocal::Par;
//! // a dense matrix is an operator; its adjoint passes the dot test <A x, y> = <x, A^T y>
//! let a = faer::mat![[1.0, 2.0], [0.0, 1.0], [1.0, 0.0]];
//! let (x, y) = ([0.5, -1.0], [1.0, 2.0, 3.0]);
//! let (mut ax, mut aty) = ([0.0; 3], [0.0; 2]);
//! a.apply(&x, &mut ax, Par::Seq);
//! a.apply_adjoint(&y, &mut aty, Par::Seq);
//! assert_eq!(dot(&ax, &y), dot(&x, &aty));
//! // and its largest singular value (A^T A has eigenvalues 6 and 1) by power iteration
//! let est = norm_estimate(&a, 100, 1e-12, Par::Seq)?;
//! assert!((est.norm - 6f64.sqrt()).abs() < 1e-6);
//! # Ok::<(), tomocal::Error>(())
//! ```

use crate::error::{Error, Result};
use faer::{Mat, Par};

/// A real linear map `A: R^ncols -> R^nrows` with its exact adjoint.
///
/// Both calls **overwrite** `out`. Implementations must be deterministic: the same input gives the
/// same output bit for bit, whatever `par` is.
///
/// # Panics
/// Implementations panic (`#[track_caller]`) when `x`, `y` or `out` do not have the lengths
/// `ncols`/`nrows` require: this is a hot-kernel length contract (see `docs/error-policy.md`).
///
/// # Example
/// ```
/// use tomocal::linop::LinearOperator;
/// use tomocal::Par;
/// let a = faer::mat![[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]];
/// let mut y = [0.0; 3];
/// a.apply(&[1.0, 1.0], &mut y, Par::Seq);
/// assert_eq!(y, [3.0, 7.0, 11.0]);
/// let mut z = [0.0; 2];
/// a.apply_adjoint(&[1.0, 0.0, 0.0], &mut z, Par::Seq);
/// assert_eq!(z, [1.0, 2.0]);
/// ```
pub trait LinearOperator: Sync {
    /// Number of rows (length of `A x`).
    fn nrows(&self) -> usize;
    /// Number of columns (length of `x`).
    fn ncols(&self) -> usize;
    /// `out = A x`.
    fn apply(&self, x: &[f64], out: &mut [f64], par: Par);
    /// `out = A^T y`.
    fn apply_adjoint(&self, y: &[f64], out: &mut [f64], par: Par);
}

impl<T: LinearOperator + ?Sized> LinearOperator for &T {
    fn nrows(&self) -> usize {
        (**self).nrows()
    }
    fn ncols(&self) -> usize {
        (**self).ncols()
    }
    fn apply(&self, x: &[f64], out: &mut [f64], par: Par) {
        (**self).apply(x, out, par)
    }
    fn apply_adjoint(&self, y: &[f64], out: &mut [f64], par: Par) {
        (**self).apply_adjoint(y, out, par)
    }
}

/// Panics with a clear message unless `found == expected` (length contract of a kernel).
#[track_caller]
pub(crate) fn check_len(what: &str, expected: usize, found: usize) {
    assert!(
        expected == found,
        "length contract violated: `{what}` has length {found}, expected {expected}"
    );
}

/// Dense matrices are operators (used as oracles in tests and for small problems).
impl LinearOperator for Mat<f64> {
    fn nrows(&self) -> usize {
        Mat::nrows(self)
    }
    fn ncols(&self) -> usize {
        Mat::ncols(self)
    }
    #[track_caller]
    fn apply(&self, x: &[f64], out: &mut [f64], _par: Par) {
        check_len("x", Mat::ncols(self), x.len());
        check_len("out", Mat::nrows(self), out.len());
        for (i, o) in out.iter_mut().enumerate() {
            *o = (0..x.len()).map(|j| self[(i, j)] * x[j]).sum();
        }
    }
    #[track_caller]
    fn apply_adjoint(&self, y: &[f64], out: &mut [f64], _par: Par) {
        check_len("y", Mat::nrows(self), y.len());
        check_len("out", Mat::ncols(self), out.len());
        for (j, o) in out.iter_mut().enumerate() {
            *o = (0..y.len()).map(|i| self[(i, j)] * y[i]).sum();
        }
    }
}

/// Dense copy of an operator, column by column (for tests and small problems only).
///
/// # Errors
/// [`Error::SizeLimit`] when `nrows * ncols` does not fit a `usize`, [`Error::Allocation`] when
/// the matrix does not fit in memory.
///
/// # Example
/// ```
/// use tomocal::linop::{to_dense, LinearOperator};
/// use tomocal::Par;
/// let a = faer::mat![[1.0, 2.0], [3.0, 4.0]];
/// let d = to_dense(&a, Par::Seq).unwrap();
/// assert_eq!(d[(1, 0)], 3.0);
/// ```
pub fn to_dense(op: &dyn LinearOperator, par: Par) -> Result<Mat<f64>> {
    let (m, n) = (op.nrows(), op.ncols());
    let mut cols = crate::limits::zeros(
        crate::limits::checked_product("dense matrix entries", &[m, n])?,
        "dense matrix",
    )?;
    let mut e = crate::limits::zeros(n, "unit vector")?;
    for j in 0..n {
        e[j] = 1.0;
        op.apply(&e, &mut cols[j * m..(j + 1) * m], par);
        e[j] = 0.0;
    }
    Ok(Mat::from_fn(m, n, |i, j| cols[i + j * m]))
}

/// Euclidean inner product.
///
/// The slices should have the same length; the sum runs over the shorter one (the extra entries
/// of the longer one are ignored, without a length check).
///
/// # Example
/// ```
/// use tomocal::linop::{dot, norm2};
/// assert_eq!(dot(&[1.0, 2.0, 3.0], &[4.0, -5.0, 6.0]), 12.0);
/// let x = [3.0, 4.0];
/// assert_eq!(dot(&x, &x), norm2(&x).powi(2));
/// assert_eq!(dot(&[1.0, 1.0, 1.0], &[2.0]), 2.0); // only the common length counts
/// ```
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Euclidean norm. The plain sum of squares is used when it neither underflows nor overflows;
/// otherwise the norm is computed scaled by the largest entry (so that `[1e-200]` has norm
/// `1e-200`, not 0, and `[1e200, 1e200]` has `1.41e200`, not infinity).
///
/// # Example
/// ```
/// use tomocal::linop::norm2;
/// assert_eq!(norm2(&[3.0, 4.0]), 5.0);
/// assert!((norm2(&[3e-200, 4e-200]) / 5e-200 - 1.0).abs() < 1e-15);
/// assert!((norm2(&[3e200, 4e200]) / 5e200 - 1.0).abs() < 1e-15);
/// ```
pub fn norm2(a: &[f64]) -> f64 {
    let s = dot(a, a);
    if s.is_finite() && s >= 1e-290 {
        return s.sqrt();
    }
    let big = a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if big == 0.0 || big.is_nan() || s.is_nan() {
        return if s.is_nan() { f64::NAN } else { s.sqrt() };
    }
    if big.is_infinite() {
        return f64::INFINITY;
    }
    big * a.iter().map(|v| (v / big) * (v / big)).sum::<f64>().sqrt()
}

/// Scale-free adjointness defect `|<Ax, y> - <x, A^T y>| / (||Ax|| ||y|| + ||x|| ||A^T y||)`.
///
/// Returns 0 when both sides vanish, NaN when the operator produced a NaN. An exact adjoint in
/// `f64` gives about `1e-16`.
///
/// # Panics
/// If `x.len() != op.ncols()` or `y.len() != op.nrows()` (the caller's vectors; checked before
/// anything is allocated).
///
/// # Example
/// ```
/// use tomocal::linop::adjoint_defect;
/// use tomocal::Par;
/// let a = faer::mat![[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]];
/// assert!(adjoint_defect(&a, &[0.3, -1.0], &[1.0, 2.0, 3.0], Par::Seq) < 1e-15);
/// ```
#[track_caller]
pub fn adjoint_defect(op: &dyn LinearOperator, x: &[f64], y: &[f64], par: Par) -> f64 {
    check_len("x", op.ncols(), x.len());
    check_len("y", op.nrows(), y.len());
    let mut ax = vec![0.0; y.len()];
    let mut aty = vec![0.0; x.len()];
    op.apply(x, &mut ax, par);
    op.apply_adjoint(y, &mut aty, par);
    let lhs = dot(&ax, y);
    let rhs = dot(x, &aty);
    let scale = norm2(&ax) * norm2(y) + norm2(x) * norm2(&aty);
    if scale == 0.0 {
        0.0
    } else {
        (lhs - rhs).abs() / scale
    }
}

/// A dot test of a user-supplied operator, run before a solve (ODL's and PyLops' `dottest`):
/// `trials` pairs of random vectors (uniform in `[-1, 1]`, ChaCha8 from `seed`), each giving
/// [`adjoint_defect`]; the largest must be at most `tol`.
///
/// # Example
/// ```
/// use tomocal::linop::AdjointCheck;
/// use tomocal::Par;
/// let a = faer::mat![[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]];
/// let check = AdjointCheck::default();
/// assert!(check.run("A", &a, Par::Seq).unwrap() < 1e-15);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdjointCheck {
    /// Largest defect accepted (default `1e-9`; tomocal's projectors give about `1e-16`).
    pub tol: f64,
    /// Number of random pairs (default 2).
    pub trials: usize,
    /// Seed of the random vectors (default 0).
    pub seed: u64,
}

impl Default for AdjointCheck {
    fn default() -> Self {
        Self {
            tol: 1e-9,
            trials: 2,
            seed: 0,
        }
    }
}

impl AdjointCheck {
    /// Runs the test on `op` (called `what` in the error); returns the largest defect.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for a tolerance that is not positive and finite or zero trials,
    /// [`Error::Allocation`] when the test vectors do not fit in memory, and
    /// [`Error::AdjointMismatch`] naming the defect when it exceeds the tolerance (a NaN
    /// from the operator counts as exceeding it).
    pub fn run(&self, what: &str, op: &dyn LinearOperator, par: Par) -> Result<f64> {
        use rand::{Rng, SeedableRng};
        if !(self.tol.is_finite() && self.tol > 0.0) {
            return Err(Error::InvalidOption {
                option: "adjoint check tol",
                value: self.tol.to_string(),
                expected: "a positive finite tolerance",
            });
        }
        if self.trials == 0 {
            return Err(Error::InvalidOption {
                option: "adjoint check trials",
                value: "0".into(),
                expected: "at least 1",
            });
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(self.seed);
        let mut x = crate::limits::zeros(op.ncols(), "dot-test vector x")?;
        let mut y = crate::limits::zeros(op.nrows(), "dot-test vector y")?;
        let mut worst = 0.0f64;
        for _ in 0..self.trials {
            x.iter_mut().for_each(|v| *v = rng.random_range(-1.0..=1.0));
            y.iter_mut().for_each(|v| *v = rng.random_range(-1.0..=1.0));
            let d = adjoint_defect(op, &x, &y, par);
            if d.is_nan() || d > self.tol {
                return Err(Error::AdjointMismatch {
                    what: what.to_string(),
                    defect: d,
                    tol: self.tol,
                });
            }
            worst = worst.max(d);
        }
        Ok(worst)
    }
}

/// Result of [`norm_estimate`].
///
/// # Example
/// ```
/// use tomocal::linop::norm_estimate;
/// use tomocal::Par;
/// let a = faer::mat![[3.0, 0.0], [0.0, 1.0]];
/// // one power iteration from (1, 1)/sqrt(2): ||A v|| = sqrt(5), below ||A|| = 3
/// let one = norm_estimate(&a, 1, 1e-12, Par::Seq)?;
/// assert!((one.norm - 5f64.sqrt()).abs() < 1e-15);
/// assert_eq!((one.iterations, one.rel_change), (1, 1.0));
/// // more iterations approach ||A|| from below and stop on the tolerance
/// let many = norm_estimate(&a, 200, 1e-10, Par::Seq)?;
/// assert!(many.norm <= 3.0 && 3.0 - many.norm < 1e-9);
/// assert!(many.iterations < 200 && many.rel_change < 1e-10);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormEstimate {
    /// Estimate of the largest singular value `||A||_2` (a lower bound that converges to it).
    pub norm: f64,
    /// Power iterations used.
    pub iterations: usize,
    /// Relative change of the estimate in the last iteration.
    pub rel_change: f64,
}

/// Estimates `||A||_2` by power iteration on `A^T A`, from the all-ones start vector.
///
/// Stops when the relative change of the estimate is below `tol` or after `max_iter` iterations.
/// The estimate increases monotonically towards `||A||_2` (a Rayleigh quotient), so FISTA users
/// should add a small safety margin.
///
/// # Errors
/// [`Error::InvalidOption`] for `max_iter == 0`, a `tol` that is not positive and finite, or an
/// operator with no rows or columns.
///
/// # Example
/// ```
/// use tomocal::linop::norm_estimate;
/// use tomocal::Par;
/// let a = faer::mat![[3.0, 0.0], [0.0, 1.0]];
/// let est = norm_estimate(&a, 100, 1e-12, Par::Seq).unwrap();
/// assert!((est.norm - 3.0).abs() < 1e-6);
/// ```
pub fn norm_estimate(
    op: &dyn LinearOperator,
    max_iter: usize,
    tol: f64,
    par: Par,
) -> Result<NormEstimate> {
    if max_iter == 0 {
        return Err(Error::InvalidOption {
            option: "max_iter",
            value: "0".into(),
            expected: "at least 1",
        });
    }
    if !(tol.is_finite() && tol > 0.0) {
        return Err(Error::InvalidOption {
            option: "tol",
            value: tol.to_string(),
            expected: "a positive finite number",
        });
    }
    if op.ncols() == 0 || op.nrows() == 0 {
        return Err(Error::InvalidOption {
            option: "operator",
            value: format!("{} x {}", op.nrows(), op.ncols()),
            expected: "a non-empty operator",
        });
    }
    let mut v = crate::limits::zeros(op.ncols(), "power-iteration vector")?;
    v.fill(1.0 / (op.ncols() as f64).sqrt());
    let mut av = crate::limits::zeros(op.nrows(), "power-iteration vector")?;
    let mut estimate = 0.0;
    let mut rel_change = f64::INFINITY;
    for it in 1..=max_iter {
        op.apply(&v, &mut av, par);
        op.apply_adjoint(&av, &mut v, par);
        // v now holds A^T A v_old with ||v_old|| = 1, so ||A v_old||^2 = <v_old, A^T A v_old>.
        let new = norm2(&av);
        let nv = norm2(&v);
        if nv == 0.0 {
            return Ok(NormEstimate {
                norm: new,
                iterations: it,
                rel_change: 0.0,
            });
        }
        v.iter_mut().for_each(|e| *e /= nv);
        rel_change = (new - estimate).abs() / new.max(f64::MIN_POSITIVE);
        estimate = new;
        if rel_change < tol {
            return Ok(NormEstimate {
                norm: estimate,
                iterations: it,
                rel_change,
            });
        }
    }
    Ok(NormEstimate {
        norm: estimate,
        iterations: max_iter,
        rel_change,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn norm_estimate_matches_dense_svd() {
        let a = Mat::<f64>::from_fn(7, 5, |i, j| ((i * 5 + j) as f64 * 0.37).sin());
        let s = a.singular_values().unwrap();
        let est = norm_estimate(&a, 500, 1e-14, Par::Seq).unwrap();
        assert!(
            (est.norm - s[0]).abs() < 1e-8 * s[0],
            "{} vs {}",
            est.norm,
            s[0]
        );
    }

    #[test]
    fn norm_estimate_rejects_bad_options() {
        let a = Mat::<f64>::identity(2, 2);
        assert!(norm_estimate(&a, 0, 1e-6, Par::Seq).is_err());
        assert!(norm_estimate(&a, 10, f64::NAN, Par::Seq).is_err());
        assert!(norm_estimate(&a, 10, -1.0, Par::Seq).is_err());
    }

    #[test]
    #[should_panic(expected = "length contract violated")]
    fn dense_apply_checks_lengths() {
        let a = Mat::<f64>::identity(2, 2);
        let mut out = [0.0; 2];
        a.apply(&[1.0], &mut out, Par::Seq);
    }
}
