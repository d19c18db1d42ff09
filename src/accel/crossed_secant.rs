//! The crossed secant method (the paper's section 3; Ramière and Helfer 2015).

use super::{
    check_input, checked_norm, evaluate, validate_denominator_tol, AccelMemory, AccelStep,
    FixedPointAccelerator, FixedPointMap, Safeguard,
};
use crate::error::Result;

/// Options of [`CrossedSecant`].
///
/// | Name | Default | Meaning | Range |
/// |---|---|---|---|
/// | `denominator_tol` | 1e-8 | the plain step is taken when `‖f_k - f_{k-1}‖ <= denominator_tol · max(‖f_k‖, ‖f_{k-1}‖)` | finite, `[0, 1)` |
///
/// # Example
/// ```
/// use tomocal::accel::CrossedSecantOptions;
/// assert!(CrossedSecantOptions::default().validate().is_ok());
/// assert!(CrossedSecantOptions { denominator_tol: -1.0 }.validate().is_err());
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct CrossedSecantOptions {
    /// Relative size below which the denominator counts as zero.
    pub denominator_tol: f64,
}

impl Default for CrossedSecantOptions {
    fn default() -> Self {
        Self {
            denominator_tol: 1e-8,
        }
    }
}

impl CrossedSecantOptions {
    /// Checks the options.
    ///
    /// # Errors
    /// [`Error::InvalidOption`](crate::Error::InvalidOption) when `denominator_tol` is not a finite
    /// number in `[0, 1)`.
    pub fn validate(&self) -> Result<()> {
        validate_denominator_tol("CrossedSecantOptions.denominator_tol", self.denominator_tol)
    }
}

/// The crossed secant method, MATLAB `CSbcd`: one evaluation of `g` per step.
///
/// With `f_k = g(x_k) - x_k`:
///
/// ```text
///     x_{k+1} = g(x_k) - [ (g(x_k) - g(x_{k-1})) · (f_k - f_{k-1}) / ‖f_k - f_{k-1}‖² ] f_k
/// ```
///
/// * **First step** (and after [`reset`](FixedPointAccelerator::reset)): there is no previous
///   pair, so the step is plain, `x_1 = g(x_0)` (the paper's code did this plain step before its
///   loop).
/// * **Guard:** when `‖f_k - f_{k-1}‖ <= denominator_tol · max(‖f_k‖, ‖f_{k-1}‖)` (including a
///   zero denominator) or the extrapolation overflows, the plain step `g(x_k)` is returned and
///   [`AccelStep::safeguard`] says why. The pair is stored in every case.
/// * **Scalar case:** for `n = 1` the step is the secant method on `f(x) = g(x) - x = 0`,
///   `x_{k+1} = x_k - f_k (x_k - x_{k-1}) / (f_k - f_{k-1})`; after a plain step
///   (`x_k = g(x_{k-1})`) it is exactly Aitken's Δ² applied to `x_{k-1}`. Alternating crossed
///   secant steps with plain steps (e.g. resetting after every second step) gives Irons-Tuck.
///
/// # Example
/// ```
/// use tomocal::accel::{CrossedSecant, FixedPointAccelerator};
/// // g(x) = cos(x); the fixed point is the Dottie number 0.739085133215160...
/// let mut g = |x: &[f64], out: &mut [f64]| { out[0] = x[0].cos(); Ok(()) };
/// let mut cs = CrossedSecant::default();
/// let mut x = vec![1.0];
/// for _ in 0..8 {
///     x = cs.step(&mut g, &x)?.x;
/// }
/// assert!((x[0] - 0.7390851332151607).abs() < 1e-14);
/// # Ok::<(), tomocal::Error>(())
/// ```
///
/// # References
/// The paper's section 3; Ramière and Helfer 2015 (see the [module docs](super)).
#[doc(alias = "CSbcd")]
#[derive(Debug, Clone)]
pub struct CrossedSecant {
    options: CrossedSecantOptions,
    g_prev: Vec<f64>,
    f_prev: Vec<f64>,
    have_prev: bool,
    g_cur: Vec<f64>,
    f_cur: Vec<f64>,
    steps: usize,
}

impl Default for CrossedSecant {
    fn default() -> Self {
        Self::new(CrossedSecantOptions::default()).expect("default options are valid")
    }
}

impl CrossedSecant {
    /// Validates `options` and builds an accelerator with empty memory.
    ///
    /// # Errors
    /// [`Error::InvalidOption`](crate::Error::InvalidOption) from
    /// [`CrossedSecantOptions::validate`].
    pub fn new(options: CrossedSecantOptions) -> Result<Self> {
        options.validate()?;
        Ok(Self {
            options,
            g_prev: Vec::new(),
            f_prev: Vec::new(),
            have_prev: false,
            g_cur: Vec::new(),
            f_cur: Vec::new(),
            steps: 0,
        })
    }

    /// The options in use.
    pub fn options(&self) -> &CrossedSecantOptions {
        &self.options
    }
}

impl FixedPointAccelerator for CrossedSecant {
    fn name(&self) -> &'static str {
        "crossed secant"
    }

    fn reset(&mut self) {
        self.have_prev = false;
        self.steps = 0;
    }

    fn memory(&self) -> Option<AccelMemory> {
        let mut m = AccelMemory::new(self.name());
        m.push("steps", vec![self.steps as f64]);
        m.push("have_prev", vec![f64::from(u8::from(self.have_prev))]);
        if self.have_prev {
            m.push("g_prev", self.g_prev.clone());
            m.push("f_prev", self.f_prev.clone());
        }
        Some(m)
    }

    fn restore(&mut self, memory: &AccelMemory) -> Result<()> {
        memory.expect_name(self.name())?;
        let steps = memory.count("steps")?;
        let have_prev = memory.flag("have_prev")?;
        if have_prev {
            let (g, f) = (memory.get("g_prev")?, memory.get("f_prev")?);
            super::ensure_same_len("crossed secant f_prev", g.len(), f.len())?;
            self.g_prev = g.to_vec();
            self.f_prev = f.to_vec();
        }
        self.have_prev = have_prev;
        self.steps = steps;
        Ok(())
    }

    fn step(&mut self, g: &mut FixedPointMap<'_>, x: &[f64]) -> Result<AccelStep> {
        let step = self.steps + 1;
        let n = x.len();
        let expected = self.have_prev.then_some(self.g_prev.len());
        check_input(self.name(), step, x, expected)?;
        self.g_cur.resize(n, 0.0);
        evaluate(g, x, &mut self.g_cur, "crossed secant", step, 1)?;
        self.f_cur.resize(n, 0.0);
        // One fused pass: f, ‖f‖², ‖Δf‖², ‖f_prev‖², Δg·Δf.
        let (mut ff, mut dd, mut pp, mut num) = (0.0, 0.0, 0.0, 0.0);
        if self.have_prev {
            let it = self
                .f_cur
                .iter_mut()
                .zip(self.g_cur.iter().zip(x))
                .zip(self.g_prev.iter().zip(&self.f_prev));
            for ((f_out, (&gc, &xi)), (&gp, &fp)) in it {
                let f = gc - xi;
                *f_out = f;
                let d = f - fp;
                ff += f * f;
                dd += d * d;
                pp += fp * fp;
                num += (gc - gp) * d;
            }
        } else {
            for (f_out, (&gc, &xi)) in self.f_cur.iter_mut().zip(self.g_cur.iter().zip(x)) {
                let f = gc - xi;
                *f_out = f;
                ff += f * f;
            }
        }
        let residual_norm = checked_norm(ff, self.name(), step)?;
        self.steps = step;
        let mut safeguard = None;
        let mut coef = None;
        if self.have_prev && residual_norm > 0.0 {
            let den = dd.sqrt();
            let threshold = self.options.denominator_tol * residual_norm.max(pp.sqrt());
            if den <= threshold || !den.is_finite() {
                safeguard = Some(Safeguard::SmallDenominator {
                    denominator: den,
                    threshold,
                });
            } else {
                coef = Some(num / dd);
            }
        }
        let mut xn = self.g_cur.clone();
        let mut history_used = 0;
        if let Some(c) = coef {
            let mut finite = c.is_finite();
            if finite {
                for (xi, fi) in xn.iter_mut().zip(&self.f_cur) {
                    *xi -= c * fi;
                }
                finite = xn.iter().all(|v| v.is_finite());
            }
            if finite {
                history_used = 1;
            } else {
                xn.copy_from_slice(&self.g_cur);
                safeguard = Some(Safeguard::NonFiniteExtrapolation);
            }
        }
        std::mem::swap(&mut self.g_prev, &mut self.g_cur);
        std::mem::swap(&mut self.f_prev, &mut self.f_cur);
        self.have_prev = true;
        Ok(AccelStep {
            x: xn,
            g_evals: 1,
            residual_norm,
            safeguard,
            history_used,
            columns_dropped: 0,
        })
    }
}
