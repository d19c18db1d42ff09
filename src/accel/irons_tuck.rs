//! The Irons-Tuck method, a vector form of Aitken's Δ² process (Irons and Tuck 1969).

use super::{
    check_input, checked_norm, evaluate, validate_denominator_tol, AccelMemory, AccelStep,
    FixedPointAccelerator, FixedPointMap, Safeguard,
};
use crate::error::Result;

/// Options of [`IronsTuck`].
///
/// | Name | Default | Meaning | Range |
/// |---|---|---|---|
/// | `denominator_tol` | 1e-8 | the plain double step `g(g(x))` is taken when `‖Δ²x‖ <= denominator_tol · max(‖Δx‖, ‖ΔG‖)` | finite, `[0, 1)` |
///
/// # Example
/// ```
/// use tomocal::accel::IronsTuckOptions;
/// assert!(IronsTuckOptions::default().validate().is_ok());
/// assert!(IronsTuckOptions { denominator_tol: f64::NAN }.validate().is_err());
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct IronsTuckOptions {
    /// Relative size below which the denominator counts as zero.
    pub denominator_tol: f64,
}

impl Default for IronsTuckOptions {
    fn default() -> Self {
        Self {
            denominator_tol: 1e-8,
        }
    }
}

impl IronsTuckOptions {
    /// Checks the options.
    ///
    /// # Errors
    /// [`Error::InvalidOption`](crate::Error::InvalidOption) when `denominator_tol` is not a finite
    /// number in `[0, 1)`.
    pub fn validate(&self) -> Result<()> {
        validate_denominator_tol("IronsTuckOptions.denominator_tol", self.denominator_tol)
    }
}

/// The Irons-Tuck method, MATLAB `ITbcd`: **two** evaluations of `g` per step.
///
/// With `G = g(x_k)`, `GG = g(G)`, `Δx = G - x_k`, `ΔG = GG - G` and `Δ²x = ΔG - Δx`:
///
/// ```text
///     x_{k+1} = GG - [ ΔG · Δ²x / ‖Δ²x‖² ] ΔG
/// ```
///
/// This is Aitken's `x_{k+1} = f(f(x)) - (Δf)² / Δ²x` with the vector inverse
/// `v⁻¹ = v / ‖v‖²`; for `n = 1` it is exactly Steffensen's method (Aitken's Δ² restarted from each
/// result), which converges quadratically to a simple fixed point.
///
/// * **Memory:** none; every step, the first included, is a full accelerated step from `x_k`
///   ([`reset`](FixedPointAccelerator::reset) only restarts the step counter).
/// * **Guard:** when `‖Δ²x‖ <= denominator_tol · max(‖Δx‖, ‖ΔG‖)` (including zero) or the
///   extrapolation overflows, the plain double step `GG` is returned and [`AccelStep::safeguard`]
///   says why. At an exact fixed point (`Δx = 0`) the step returns `x_k` with no safeguard.
/// * [`AccelStep::residual_norm`] is `‖Δx‖ = ‖g(x_k) - x_k‖`.
///
/// # Example
/// ```
/// use tomocal::accel::{FixedPointAccelerator, IronsTuck};
/// // g(x) = exp(-x); the fixed point is the omega constant W(1) = 0.567143290409783...
/// let mut g = |x: &[f64], out: &mut [f64]| { out[0] = (-x[0]).exp(); Ok(()) };
/// let mut it = IronsTuck::default();
/// let mut x = vec![1.0];
/// for _ in 0..4 {
///     let s = it.step(&mut g, &x)?;
///     assert_eq!(s.g_evals, 2);
///     x = s.x;
/// }
/// assert!((x[0] - 0.5671432904097838).abs() < 1e-15);
/// # Ok::<(), tomocal::Error>(())
/// ```
///
/// # References
/// Irons and Tuck 1969; the paper's section 3 (see the [module docs](super)).
#[doc(alias = "ITbcd")]
#[doc(alias = "Aitken")]
#[derive(Debug, Clone)]
pub struct IronsTuck {
    options: IronsTuckOptions,
    gx: Vec<f64>,
    steps: usize,
}

impl Default for IronsTuck {
    fn default() -> Self {
        Self::new(IronsTuckOptions::default()).expect("default options are valid")
    }
}

impl IronsTuck {
    /// Validates `options` and builds the accelerator.
    ///
    /// # Errors
    /// [`Error::InvalidOption`](crate::Error::InvalidOption) from [`IronsTuckOptions::validate`].
    pub fn new(options: IronsTuckOptions) -> Result<Self> {
        options.validate()?;
        Ok(Self {
            options,
            gx: Vec::new(),
            steps: 0,
        })
    }

    /// The options in use.
    pub fn options(&self) -> &IronsTuckOptions {
        &self.options
    }
}

impl FixedPointAccelerator for IronsTuck {
    fn name(&self) -> &'static str {
        "irons-tuck"
    }

    fn reset(&mut self) {
        self.steps = 0;
    }

    fn memory(&self) -> Option<AccelMemory> {
        // g(x) is scratch, rewritten by every step: the counter is the whole memory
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
        let n = x.len();
        check_input(self.name(), step, x, None)?;
        self.gx.resize(n, 0.0);
        evaluate(g, x, &mut self.gx, "irons-tuck", step, 1)?;
        let mut ggx = vec![0.0; n];
        evaluate(g, &self.gx, &mut ggx, "irons-tuck", step, 2)?;
        // One fused pass: ‖Δx‖², ‖ΔG‖², ‖Δ²x‖², ΔG·Δ²x.
        let (mut xx, mut gg, mut dd, mut num) = (0.0, 0.0, 0.0, 0.0);
        for i in 0..n {
            let dx = self.gx[i] - x[i];
            let dg = ggx[i] - self.gx[i];
            let d2 = dg - dx;
            xx += dx * dx;
            gg += dg * dg;
            dd += d2 * d2;
            num += dg * d2;
        }
        let residual_norm = checked_norm(xx, self.name(), step)?;
        self.steps = step;
        let mut xn = ggx;
        let mut safeguard = None;
        let mut history_used = 0;
        if residual_norm > 0.0 {
            let den = dd.sqrt();
            let threshold = self.options.denominator_tol * residual_norm.max(gg.sqrt());
            if den <= threshold || !den.is_finite() {
                safeguard = Some(Safeguard::SmallDenominator {
                    denominator: den,
                    threshold,
                });
            } else {
                let c = num / dd;
                let candidate: Vec<f64> = xn
                    .iter()
                    .zip(&self.gx)
                    .map(|(gg_i, g_i)| gg_i - c * (gg_i - g_i))
                    .collect();
                if c.is_finite() && candidate.iter().all(|v| v.is_finite()) {
                    xn = candidate;
                    history_used = 1;
                } else {
                    safeguard = Some(Safeguard::NonFiniteExtrapolation);
                }
            }
        }
        Ok(AccelStep {
            x: xn,
            g_evals: 2,
            residual_norm,
            safeguard,
            history_used,
            columns_dropped: 0,
        })
    }
}
