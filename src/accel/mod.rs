//! Fixed-point accelerators: Anderson, crossed secant, Irons-Tuck and plain iteration behind one
//! trait.
//!
//! One BCD sweep is a map `g: x -> g(x)` whose fixed point `x* = g(x*)` is sought. Plain iteration
//! `x_{k+1} = g(x_k)` converges linearly, at the rate of the spectral radius of `g'(x*)`; the
//! accelerators here combine the current and earlier evaluations of `g` into a better next iterate.
//! Throughout, `f_k = g(x_k) - x_k` is the residual at `x_k`.
//!
//! | type | evaluations per step | memory | formula |
//! |---|---|---|---|
//! | [`NoAcceleration`] | 1 | none | `x_{k+1} = g(x_k)` |
//! | [`Anderson`] | 1 | `depth` difference pairs | `x_{k+1} = g(x_k) - ΔG_k γ_k`, `γ_k = argmin ‖f_k - ΔF_k γ‖` |
//! | [`CrossedSecant`] | 1 | the previous pair | `x_{k+1} = g(x_k) - [(g(x_k) - g(x_{k-1}))·(f_k - f_{k-1}) / ‖f_k - f_{k-1}‖²] f_k` |
//! | [`IronsTuck`] | 2 | none | `x_{k+1} = g(g(x_k)) - [ΔG·Δ²x / ‖Δ²x‖²] ΔG` |
//!
//! The accelerator calls `g` itself ([`FixedPointAccelerator::step`]), so the number of
//! evaluations in [`AccelStep::g_evals`] is honest (Irons-Tuck pays two per step, which matters
//! when one evaluation of `g` is a full BCD sweep). Nothing here knows about CT: vectors are plain
//! `&[f64]` of any length, so the same accelerator can be applied to the image alone (the paper's
//! recommended choice) or to a stacked (image, geometry) vector.
//!
//! # Example
//! ```
//! use tomocal::accel::{AccelMethod, AndersonOptions};
//! // g(x) = 0.9 x + 1 converges slowly (rate 0.9) to 10
//! fn error_after(method: AccelMethod, steps: usize) -> tomocal::Result<f64> {
//!     let mut g = |x: &[f64], out: &mut [f64]| {
//!         out.iter_mut().zip(x).for_each(|(o, v)| *o = 0.9 * v + 1.0);
//!         Ok(())
//!     };
//!     let mut acc = method.build()?;
//!     let mut x = vec![0.0, 20.0];
//!     for _ in 0..steps {
//!         x = acc.step(&mut g, &x)?.x;
//!     }
//!     Ok(x.iter().map(|v| (v - 10.0).abs()).fold(0.0, f64::max))
//! }
//! // after 6 steps plain iteration is still 0.9^6 * 10 = 5.3 away; Anderson has converged
//! assert!((error_after(AccelMethod::None, 6)? - 10.0 * 0.9f64.powi(6)).abs() < 1e-9);
//! assert!(error_after(AccelMethod::Anderson(AndersonOptions::default()), 6)? < 1e-9);
//! # Ok::<(), tomocal::Error>(())
//! ```
//!
//! # Contract
//! * Call [`step`](FixedPointAccelerator::step) with the iterate the previous step returned;
//!   call [`reset`](FixedPointAccelerator::reset) before restarting from another point or with
//!   vectors of another length.
//! * A non-finite entry in `x` or in the output of `g` is [`Error::NonFinite`] naming the step and
//!   evaluation; an error from `g` is passed through. On any error the accelerator's memory is left
//!   as it was before the call. The returned iterate is always finite: an extrapolation that
//!   overflows falls back to the plain step.
//! * Safeguards (tiny denominators, residual growth, non-finite extrapolation) never produce an
//!   error: they fall back to the plain step and are reported in [`AccelStep::safeguard`].
//! * Deterministic: all reductions run in a fixed order.
//!
//! # References
//! * H. F. Walker and P. Ni, *Anderson acceleration for fixed-point iterations*, SIAM J. Numer.
//!   Anal. 49(4), 1715-1735, 2011.
//! * B. M. Irons and R. C. Tuck, *A version of the Aitken accelerator for computer iteration*,
//!   Int. J. Numer. Meth. Eng. 1, 275-277, 1969.
//! * I. Ramière and T. Helfer, *Iterative residual-based vector methods to accelerate fixed point
//!   iterations*, Comput. Math. Appl. 70, 2210-2226, 2015 (crossed secant).
//! * The paper this crate follows (section 3, "fixed point acceleration"): BCD for CT with
//!   uncertain view geometry, TomoREU 2021.

mod anderson;
mod crossed_secant;
mod irons_tuck;
mod qr;

pub use anderson::{Anderson, AndersonOptions, MAX_DEPTH};
pub use crossed_secant::{CrossedSecant, CrossedSecantOptions};
pub use irons_tuck::{IronsTuck, IronsTuckOptions};

use crate::error::{Error, Result};
use std::fmt;

/// The map `g` as the accelerators see it: `g(x, out)` writes `g(x)` into `out`
/// (`out.len() == x.len()`; its previous content is unspecified).
///
/// # Example
/// ```
/// use tomocal::accel::{FixedPointAccelerator, FixedPointMap, NoAcceleration};
/// // a map that fails once x is large: its error comes back from the step unchanged
/// let mut double = |x: &[f64], out: &mut [f64]| {
///     if x[0] > 2.0 {
///         return Err(tomocal::Error::Panicked { message: "too large".into() });
///     }
///     out[0] = 2.0 * x[0];
///     Ok(())
/// };
/// let g: &mut FixedPointMap = &mut double;
/// let mut acc = NoAcceleration::new();
/// assert_eq!(acc.step(g, &[1.5])?.x, [3.0]);
/// let e = acc.step(g, &[3.0]).unwrap_err();
/// assert_eq!(e.to_string(), "a component panicked: too large");
/// # Ok::<(), tomocal::Error>(())
/// ```
pub type FixedPointMap<'a> = dyn FnMut(&[f64], &mut [f64]) -> Result<()> + 'a;

/// A fixed-point accelerator: owns its memory and is stepped with the map itself.
///
/// Object safe; implementors are `Send + Sync` so a driver can hold them generically or as
/// `Box<dyn FixedPointAccelerator>`.
///
/// # Example
/// ```
/// use tomocal::accel::{Anderson, FixedPointAccelerator, NoAcceleration};
/// // g(x) = 0.5 x + 1 (per component) has the fixed point 2.
/// let mut g = |x: &[f64], out: &mut [f64]| {
///     for (o, v) in out.iter_mut().zip(x) {
///         *o = 0.5 * v + 1.0;
///     }
///     Ok(())
/// };
/// let mut accs: Vec<Box<dyn FixedPointAccelerator>> =
///     vec![Box::new(NoAcceleration::new()), Box::new(Anderson::default())];
/// for acc in &mut accs {
///     let mut x = vec![0.0, 10.0];
///     for _ in 0..60 {
///         x = acc.step(&mut g, &x)?.x;
///     }
///     assert!(x.iter().all(|v| (v - 2.0).abs() < 1e-12), "{}", acc.name());
/// }
/// # Ok::<(), tomocal::Error>(())
/// ```
pub trait FixedPointAccelerator: Send + Sync {
    /// Short name for reports (`"none"`, `"anderson"`, `"crossed secant"`, `"irons-tuck"`).
    fn name(&self) -> &'static str;

    /// Forgets all memory (stored differences, the previous iterate, the step counter).
    fn reset(&mut self);

    /// One accelerated step from `x`: evaluates `g` (once, or twice for Irons-Tuck) and returns
    /// the next iterate with its diagnostics.
    ///
    /// # Errors
    /// * [`Error::NonFinite`] when `x` or an output of `g` has a NaN or infinity; the message names
    ///   the accelerator, the step (counted from 1 after [`reset`](Self::reset)) and the evaluation.
    /// * [`Error::DimensionMismatch`] when `x.len()` differs from the length of the vectors in the
    ///   accelerator's memory (call `reset` first to change it).
    /// * Any error returned by `g`, unchanged.
    fn step(&mut self, g: &mut FixedPointMap<'_>, x: &[f64]) -> Result<AccelStep>;

    /// A copy of the memory (stored differences, previous iterate, step counter), for a
    /// checkpoint; `None` (the default) when the accelerator cannot save it, in which case a
    /// resumed run restarts it empty and is not bit-identical to an uninterrupted one. Every
    /// built-in accelerator saves its memory.
    fn memory(&self) -> Option<AccelMemory> {
        None
    }

    /// Restores memory saved by [`memory`](Self::memory) of an accelerator of the same kind
    /// and options.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] when the memory is of another accelerator, misses an array or
    /// has arrays of inconsistent lengths; the default implementation always refuses.
    fn restore(&mut self, memory: &AccelMemory) -> Result<()> {
        Err(Error::InvalidOption {
            option: "accelerator memory",
            value: format!("of `{}`, restored into `{}`", memory.name, self.name()),
            expected: "an accelerator that implements restore()",
        })
    }
}

/// The memory of an accelerator as named `f64` arrays (counters and flags included, exactly
/// representable), so that a checkpoint can store it bit for bit and
/// [`FixedPointAccelerator::restore`] can rebuild the accelerator.
///
/// # Example
/// ```
/// use tomocal::accel::{Anderson, FixedPointAccelerator};
/// let mut a = Anderson::default();
/// let mut g = |x: &[f64], out: &mut [f64]| { out[0] = 0.5 * x[0] + 1.0; Ok(()) };
/// let x1 = a.step(&mut g, &[0.0])?.x;
/// let saved = a.memory().unwrap();
/// let mut b = Anderson::default();
/// b.restore(&saved)?;
/// // both continue identically
/// assert_eq!(a.step(&mut g, &x1)?.x, b.step(&mut g, &x1)?.x);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq, Default)]
pub struct AccelMemory {
    /// The accelerator's [`name`](FixedPointAccelerator::name).
    pub name: String,
    /// Named arrays, in the order the accelerator wrote them.
    pub arrays: Vec<(String, Vec<f64>)>,
}

impl AccelMemory {
    /// Empty memory of the accelerator `name`.
    pub fn new(name: &str) -> Self {
        Self {
            name: name.to_string(),
            arrays: Vec::new(),
        }
    }

    /// Adds an array.
    pub fn push(&mut self, key: &str, values: Vec<f64>) {
        self.arrays.push((key.to_string(), values));
    }

    /// The array `key`.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] when there is none.
    pub fn get(&self, key: &str) -> Result<&[f64]> {
        self.arrays
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_slice())
            .ok_or_else(|| Error::InvalidOption {
                option: "accelerator memory",
                value: format!("`{}` without array `{key}`", self.name),
                expected: "the arrays the accelerator saved",
            })
    }

    /// The one-element array `key` as a count (a non-negative integer below 2^53).
    ///
    /// # Errors
    /// As [`AccelMemory::get`], and for a value that is not a count.
    pub fn count(&self, key: &str) -> Result<usize> {
        let v = self.get(key)?;
        match v {
            [c] if *c >= 0.0 && *c < 9.007_199_254_740_992e15 && c.fract() == 0.0 => {
                Ok(*c as usize)
            }
            _ => Err(Error::InvalidOption {
                option: "accelerator memory",
                value: format!("`{}` array `{key}` = {v:?}", self.name),
                expected: "one non-negative integer",
            }),
        }
    }

    /// The one-element array `key` as a flag (0 or 1).
    ///
    /// # Errors
    /// As [`AccelMemory::get`], and for a value other than 0 or 1.
    pub fn flag(&self, key: &str) -> Result<bool> {
        match self.count(key)? {
            0 => Ok(false),
            1 => Ok(true),
            c => Err(Error::InvalidOption {
                option: "accelerator memory",
                value: format!("`{}` flag `{key}` = {c}", self.name),
                expected: "0 or 1",
            }),
        }
    }

    /// The one-element array `key` as a number.
    ///
    /// # Errors
    /// As [`AccelMemory::get`], and for an array that is not one element long.
    pub fn scalar(&self, key: &str) -> Result<f64> {
        match self.get(key)? {
            [v] => Ok(*v),
            v => Err(Error::InvalidOption {
                option: "accelerator memory",
                value: format!("`{}` array `{key}` of length {}", self.name, v.len()),
                expected: "one number",
            }),
        }
    }

    /// Checks that the memory belongs to the accelerator `name`.
    pub(crate) fn expect_name(&self, name: &str) -> Result<()> {
        if self.name == name {
            Ok(())
        } else {
            Err(Error::InvalidOption {
                option: "accelerator memory",
                value: format!("of `{}`", self.name),
                expected: "memory saved by an accelerator of the same kind",
            })
        }
    }
}

/// What one accelerator step produced.
///
/// # Example
/// ```
/// use tomocal::accel::{FixedPointAccelerator, IronsTuck, NoAcceleration};
/// let mut g = |x: &[f64], out: &mut [f64]| { out[0] = 0.5 * x[0] + 1.0; Ok(()) };
/// // plain iteration: one evaluation, no history
/// let s = NoAcceleration::new().step(&mut g, &[0.0])?;
/// assert_eq!((s.g_evals, s.history_used, s.safeguard), (1, 0, None));
/// // Irons-Tuck evaluates g twice per step; on a linear scalar map it lands on the fixed point
/// let s = IronsTuck::default().step(&mut g, &[0.0])?;
/// assert_eq!((s.g_evals, s.history_used, s.residual_norm), (2, 1, 1.0));
/// assert!((s.x[0] - 2.0).abs() < 1e-15);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[non_exhaustive]
#[derive(Debug, Clone, PartialEq)]
pub struct AccelStep {
    /// The next iterate `x_{k+1}` (always finite).
    pub x: Vec<f64>,
    /// Evaluations of `g` made by this step (2 for Irons-Tuck, 1 otherwise).
    pub g_evals: usize,
    /// `‖g(x_k) - x_k‖₂` at the input `x_k`.
    pub residual_norm: f64,
    /// `Some(reason)` when a safeguard replaced the accelerated iterate by the plain step.
    pub safeguard: Option<Safeguard>,
    /// Number of stored difference pairs the extrapolation used (Anderson: the columns `m_k`;
    /// crossed secant and Irons-Tuck: 1); 0 for a plain step.
    pub history_used: usize,
    /// Anderson only: columns dropped in this step because `cond(R)` exceeded `drop_tol`.
    pub columns_dropped: usize,
}

/// Why a safeguard replaced the accelerated iterate by the plain step.
///
/// # Example
/// ```
/// use tomocal::accel::{CrossedSecant, FixedPointAccelerator, Safeguard};
/// // g(x) = x + 1 has no fixed point: the residual never changes, so the secant has no slope
/// let mut g = |x: &[f64], out: &mut [f64]| { out[0] = x[0] + 1.0; Ok(()) };
/// let mut acc = CrossedSecant::default();
/// let x1 = acc.step(&mut g, &[0.0])?.x; // the first step is plain
/// let s = acc.step(&mut g, &x1)?;
/// let expected = Safeguard::SmallDenominator { denominator: 0.0, threshold: 1e-8 };
/// assert_eq!(s.safeguard, Some(expected));
/// assert_eq!(s.x, [2.0]); // the plain step g(x1)
/// assert_eq!(s.safeguard.unwrap().to_string(), "denominator 0e0 <= 1e-8: plain step taken");
/// # Ok::<(), tomocal::Error>(())
/// ```
#[non_exhaustive]
#[derive(Debug, Clone, PartialEq)]
pub enum Safeguard {
    /// The extrapolation's denominator `‖d‖` was at most `threshold` (zero, or tiny relative to
    /// the differences it is built from): the plain step was taken.
    SmallDenominator {
        /// `‖d‖₂`, the norm of the second difference.
        denominator: f64,
        /// The limit it had to exceed.
        threshold: f64,
    },
    /// Anderson: the residual at the (extrapolated) input grew by more than the safeguard factor
    /// over the previous residual; the input was rejected, the memory cleared and the plain step
    /// taken from the previous iterate.
    ResidualGrowth {
        /// Residual norm at the previous iterate.
        previous: f64,
        /// Residual norm at the rejected input.
        current: f64,
    },
    /// The extrapolated iterate overflowed to a non-finite value; the memory was cleared and the
    /// plain step taken.
    NonFiniteExtrapolation,
}

impl fmt::Display for Safeguard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Safeguard::SmallDenominator {
                denominator,
                threshold,
            } => write!(
                f,
                "denominator {denominator:e} <= {threshold:e}: plain step taken"
            ),
            Safeguard::ResidualGrowth { previous, current } => write!(
                f,
                "residual grew from {previous:e} to {current:e}: iterate rejected, memory cleared"
            ),
            Safeguard::NonFiniteExtrapolation => {
                write!(f, "extrapolated iterate not finite: plain step taken")
            }
        }
    }
}

/// Plain fixed-point iteration `x_{k+1} = g(x_k)`, the reference every accelerator is measured
/// against (MATLAB `accel = 'none'`).
///
/// # Example
/// ```
/// use tomocal::accel::{FixedPointAccelerator, NoAcceleration};
/// let mut acc = NoAcceleration::new();
/// let mut g = |x: &[f64], out: &mut [f64]| { out[0] = 0.5 * x[0] + 1.0; Ok(()) };
/// let s = acc.step(&mut g, &[0.0])?;
/// assert_eq!(s.x, vec![1.0]);
/// assert_eq!((s.g_evals, s.residual_norm), (1, 1.0));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[doc(alias = "NAbcd")]
#[derive(Debug, Clone, Default)]
pub struct NoAcceleration {
    steps: usize,
}

impl NoAcceleration {
    /// A plain iteration.
    pub fn new() -> Self {
        Self::default()
    }
}

impl FixedPointAccelerator for NoAcceleration {
    fn name(&self) -> &'static str {
        "none"
    }

    fn reset(&mut self) {
        self.steps = 0;
    }

    fn memory(&self) -> Option<AccelMemory> {
        let mut m = AccelMemory::new(self.name());
        m.push("steps", vec![self.steps as f64]);
        Some(m)
    }

    fn restore(&mut self, memory: &AccelMemory) -> Result<()> {
        memory.expect_name(self.name())?;
        self.steps = memory.count("steps")?;
        Ok(())
    }

    fn step(&mut self, g: &mut FixedPointMap<'_>, x: &[f64]) -> Result<AccelStep> {
        let step = self.steps + 1;
        check_input(self.name(), step, x, None)?;
        let mut gx = vec![0.0; x.len()];
        g(x, &mut gx)?;
        // x is finite, so a non-finite entry of g(x) makes the sum non-finite: one pass checks
        // both (the error is the same as `evaluate`'s).
        let rr = dist_sq(&gx, x);
        if !rr.is_finite() {
            check_output(&gx, self.name(), step, 1)?;
        }
        let residual_norm = checked_norm(rr, self.name(), step)?;
        self.steps = step;
        Ok(AccelStep {
            x: gx,
            g_evals: 1,
            residual_norm,
            safeguard: None,
            history_used: 0,
            columns_dropped: 0,
        })
    }
}

/// Runtime choice of accelerator (the MATLAB `accel` string as an enum).
///
/// # Example
/// ```
/// use tomocal::accel::{AccelMethod, AndersonOptions};
/// let acc = AccelMethod::Anderson(AndersonOptions { depth: 5, ..Default::default() }).build()?;
/// assert_eq!(acc.name(), "anderson");
/// assert!(AccelMethod::Anderson(AndersonOptions { depth: 0, ..Default::default() })
///     .build()
///     .is_err());
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq, Default)]
pub enum AccelMethod {
    /// [`NoAcceleration`].
    #[default]
    None,
    /// [`Anderson`] with these options.
    Anderson(AndersonOptions),
    /// [`CrossedSecant`] with these options.
    CrossedSecant(CrossedSecantOptions),
    /// [`IronsTuck`] with these options.
    IronsTuck(IronsTuckOptions),
}

impl AccelMethod {
    /// Validates the options and builds the accelerator.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] from the options' `validate()`.
    pub fn build(&self) -> Result<Box<dyn FixedPointAccelerator>> {
        Ok(match self {
            AccelMethod::None => Box::new(NoAcceleration::new()),
            AccelMethod::Anderson(o) => Box::new(Anderson::new(o.clone())?),
            AccelMethod::CrossedSecant(o) => Box::new(CrossedSecant::new(o.clone())?),
            AccelMethod::IronsTuck(o) => Box::new(IronsTuck::new(o.clone())?),
        })
    }
}

/// [`Error::InvalidOption`] unless two arrays of restored memory have the same length.
pub(crate) fn ensure_same_len(what: &str, expected: usize, found: usize) -> Result<()> {
    if expected == found {
        Ok(())
    } else {
        Err(Error::InvalidOption {
            option: "accelerator memory",
            value: format!("{what} of length {found}, expected {expected}"),
            expected: "arrays of one length",
        })
    }
}

/// Checks `x` for finiteness and, when the memory holds vectors, their length.
pub(crate) fn check_input(
    name: &str,
    step: usize,
    x: &[f64],
    expected_len: Option<usize>,
) -> Result<()> {
    if let Some(n) = expected_len {
        if n != x.len() {
            return Err(Error::DimensionMismatch {
                what:
                    "accelerator input x (the memory holds vectors of another length; call reset())",
                expected: n,
                found: x.len(),
            });
        }
    }
    match first_non_finite(x) {
        None => Ok(()),
        Some(index) => Err(Error::NonFinite {
            what: format!("input x of {name} step {step}"),
            index,
            value: x[index],
        }),
    }
}

/// Calls `g(x, out)` and checks the output for finiteness.
pub(crate) fn evaluate(
    g: &mut FixedPointMap<'_>,
    x: &[f64],
    out: &mut [f64],
    name: &str,
    step: usize,
    evaluation: usize,
) -> Result<()> {
    g(x, out)?;
    check_output(out, name, step, evaluation)
}

/// [`Error::NonFinite`] for the first non-finite entry of an output of `g`, if any.
pub(crate) fn check_output(out: &[f64], name: &str, step: usize, evaluation: usize) -> Result<()> {
    match first_non_finite(out) {
        None => Ok(()),
        Some(index) => Err(Error::NonFinite {
            what: format!("output of g (evaluation {evaluation}) in {name} step {step}"),
            index,
            value: out[index],
        }),
    }
}

/// Index of the first NaN or infinity in `v`.
///
/// Scans blocks of 256 without early exit (`v_i * 0` is `±0` for finite `v_i` and NaN
/// otherwise, summed in four lanes: vectorises), and searches only a block that failed.
pub(crate) fn first_non_finite(v: &[f64]) -> Option<usize> {
    const CHUNK: usize = 256;
    for (k, chunk) in v.chunks(CHUNK).enumerate() {
        let mut acc = [0.0f64; 4];
        let body = chunk.len() - chunk.len() % 4;
        for c in chunk[..body].chunks_exact(4) {
            for l in 0..4 {
                acc[l] += c[l] * 0.0;
            }
        }
        for &t in &chunk[body..] {
            acc[0] += t * 0.0;
        }
        if !((acc[0] + acc[1]) + (acc[2] + acc[3])).is_finite() {
            return chunk
                .iter()
                .position(|t| !t.is_finite())
                .map(|i| k * CHUNK + i);
        }
    }
    None
}

/// `Σ (a_i - b_i)²` with four interleaved accumulators (vectorises; fixed order).
pub(crate) fn dist_sq(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len();
    let b = &b[..n];
    let n4 = n - n % 4;
    let mut acc = [0.0f64; 4];
    for i in (0..n4).step_by(4) {
        for l in 0..4 {
            let d = a[i + l] - b[i + l];
            acc[l] += d * d;
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for i in n4..n {
        let d = a[i] - b[i];
        s += d * d;
    }
    s
}

/// `sqrt(sum_sq)`, or [`Error::NonFinite`] when the residual `g(x) - x` overflowed.
pub(crate) fn checked_norm(sum_sq: f64, name: &str, step: usize) -> Result<f64> {
    if sum_sq.is_finite() {
        Ok(sum_sq.sqrt())
    } else {
        Err(Error::NonFinite {
            what: format!("residual norm ‖g(x) - x‖ in {name} step {step} (overflow)"),
            index: 0,
            value: sum_sq,
        })
    }
}

/// Shared validation of a denominator tolerance.
pub(crate) fn validate_denominator_tol(option: &'static str, tol: f64) -> Result<()> {
    if tol.is_finite() && (0.0..1.0).contains(&tol) {
        Ok(())
    } else {
        Err(Error::InvalidOption {
            option,
            value: format!("{tol}"),
            expected: "a finite number in [0, 1)",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accelerators_are_send_sync_and_object_safe() {
        fn assert_send_sync<T: Send + Sync>() {}
        assert_send_sync::<NoAcceleration>();
        assert_send_sync::<Anderson>();
        assert_send_sync::<CrossedSecant>();
        assert_send_sync::<IronsTuck>();
        assert_send_sync::<Box<dyn FixedPointAccelerator>>();
        assert_send_sync::<AccelStep>();
        assert_send_sync::<AccelMethod>();
    }

    #[test]
    fn first_non_finite_matches_a_plain_scan() {
        let n = 3 * 256 + 7;
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for at in [0, 5, 255, 256, 600, n - 1] {
                let mut v: Vec<f64> = (0..n).map(|i| (i as f64 - 300.0) * 1e300).collect();
                v[at] = bad;
                if at + 3 < n {
                    v[at + 3] = f64::NAN;
                }
                assert_eq!(first_non_finite(&v), v.iter().position(|t| !t.is_finite()));
                assert_eq!(first_non_finite(&v), Some(at));
            }
        }
        let huge = vec![f64::MAX; n];
        assert_eq!(first_non_finite(&huge), None);
        assert_eq!(first_non_finite(&[]), None);
    }

    #[test]
    fn safeguard_display_names_values() {
        let s = Safeguard::ResidualGrowth {
            previous: 1.0,
            current: 5.0,
        };
        assert!(s.to_string().contains("1e0 to 5e0"));
        let s = Safeguard::SmallDenominator {
            denominator: 0.0,
            threshold: 1e-8,
        };
        assert!(s.to_string().contains("1e-8"));
    }
}
