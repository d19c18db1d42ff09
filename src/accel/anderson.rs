//! Anderson acceleration (type II, Walker and Ni 2011) with an updated/downdated thin QR.

use super::qr::{axpy, UpdatableQr, BLOCK};
use super::{
    check_input, check_output, checked_norm, AccelMemory, AccelStep, FixedPointAccelerator,
    FixedPointMap, Safeguard,
};
use crate::error::{Error, Result};
use std::collections::VecDeque;

/// Largest accepted [`AndersonOptions::depth`].
///
/// # Example
/// ```
/// use tomocal::accel::{Anderson, AndersonOptions, MAX_DEPTH};
/// assert!(Anderson::new(AndersonOptions::default().with_depth(MAX_DEPTH)).is_ok());
/// let e = Anderson::new(AndersonOptions::default().with_depth(MAX_DEPTH + 1)).unwrap_err();
/// assert!(e.to_string().contains("depth"));
/// ```
pub const MAX_DEPTH: usize = 1000;

/// Options of [`Anderson`].
///
/// | Name | Default | Meaning | Range |
/// |---|---|---|---|
/// | `depth` | 3 | memory `m`: difference pairs kept (MATLAB `maxRes`) | `1..=`[`MAX_DEPTH`] |
/// | `drop_tol` | 1e6 | oldest columns are dropped while `cond₂(R) > drop_tol` (MATLAB `dropTol`; the docs say 1e6, the code used 1e7) | finite, `> 1` |
/// | `damping` | 1 | mixing parameter `β`; 1 is undamped | `(0, 1]` |
/// | `safeguard` | `None` | residual growth factor `c`: an extrapolated input whose residual exceeds `c` times the previous residual is rejected | `None` or finite `> 0` |
///
/// # Example
/// ```
/// use tomocal::accel::AndersonOptions;
/// let o = AndersonOptions::default().with_depth(5).with_safeguard(Some(10.0));
/// assert!(o.validate().is_ok());
/// let err = AndersonOptions { damping: 1.5, ..Default::default() }.validate().unwrap_err();
/// assert!(err.to_string().contains("damping"));
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct AndersonOptions {
    /// Number of difference pairs kept, `m`.
    pub depth: usize,
    /// Condition-number limit for `R`.
    pub drop_tol: f64,
    /// Mixing (damping) parameter `β` in `(0, 1]`.
    pub damping: f64,
    /// Residual growth factor that triggers the safeguard; `None` turns it off (the paper's code).
    pub safeguard: Option<f64>,
}

impl Default for AndersonOptions {
    fn default() -> Self {
        Self {
            depth: 3,
            drop_tol: 1e6,
            damping: 1.0,
            safeguard: None,
        }
    }
}

impl AndersonOptions {
    /// Sets `depth`.
    pub fn with_depth(mut self, depth: usize) -> Self {
        self.depth = depth;
        self
    }

    /// Sets `drop_tol`.
    pub fn with_drop_tol(mut self, drop_tol: f64) -> Self {
        self.drop_tol = drop_tol;
        self
    }

    /// Sets `damping`.
    pub fn with_damping(mut self, damping: f64) -> Self {
        self.damping = damping;
        self
    }

    /// Sets `safeguard`.
    pub fn with_safeguard(mut self, safeguard: Option<f64>) -> Self {
        self.safeguard = safeguard;
        self
    }

    /// Checks every option against its range.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] naming the first option out of range.
    pub fn validate(&self) -> Result<()> {
        if !(1..=MAX_DEPTH).contains(&self.depth) {
            return Err(Error::InvalidOption {
                option: "AndersonOptions.depth",
                value: self.depth.to_string(),
                expected: "an integer in 1..=1000",
            });
        }
        if !(self.drop_tol.is_finite() && self.drop_tol > 1.0) {
            return Err(Error::InvalidOption {
                option: "AndersonOptions.drop_tol",
                value: format!("{}", self.drop_tol),
                expected: "a finite number > 1",
            });
        }
        if !(self.damping > 0.0 && self.damping <= 1.0) {
            return Err(Error::InvalidOption {
                option: "AndersonOptions.damping",
                value: format!("{}", self.damping),
                expected: "a number in (0, 1]",
            });
        }
        if let Some(c) = self.safeguard {
            if !(c.is_finite() && c > 0.0) {
                return Err(Error::InvalidOption {
                    option: "AndersonOptions.safeguard",
                    value: format!("Some({c})"),
                    expected: "None or a finite growth factor > 0",
                });
            }
        }
        Ok(())
    }
}

/// Anderson acceleration, type II (Anderson 1965; Walker and Ni 2011), MATLAB `AAbcd`.
///
/// With `f_k = g(x_k) - x_k`, the differences `Δf_i = f_{i+1} - f_i`, `Δg_i = g(x_{i+1}) - g(x_i)`
/// and the matrices `ΔF_k = [Δf_{k-m_k} … Δf_{k-1}]`, `ΔG_k = [Δg_{k-m_k} … Δg_{k-1}]` of the
/// `m_k <= depth` most recent pairs, each step solves
///
/// ```text
///     γ_k = argmin_γ ‖f_k - ΔF_k γ‖₂                       (via ΔF_k = Q R:  γ_k = R⁻¹ Qᵀ f_k)
///     x_{k+1} = g(x_k) - ΔG_k γ_k - (1 - β) (f_k - ΔF_k γ_k)
/// ```
///
/// which for `β = 1` is Walker and Ni's `x_{k+1} = g(x_k) - ΔG_k γ_k` and in general their damped
/// form `x_{k+1} = (1-β)(x_k - ΔX_k γ_k) + β(g(x_k) - ΔG_k γ_k)`. Only `Q`, `R` and `ΔG_k` are
/// stored (`ΔF_k γ_k = Q Qᵀ f_k`).
///
/// * **QR updating.** A new column `Δf` is appended by classical Gram-Schmidt, with a
///   reorthogonalisation pass only when the first pass lost more than `1/√2` of the norm ("twice
///   is enough"); when the memory is full the oldest column is removed first by Givens rotations.
///   Nothing is refactored: a step costs `O(n · depth)`.
/// * **Cost.** A full-memory step streams over the stored columns about four times (`m = depth`):
///   one read-write pass over `Q` (the downdate rotations fused with `Qᵀ Δf` and `Qᵀ f`), one or
///   two read passes over `Q` (Gram-Schmidt), one read pass over `ΔG`, plus about ten passes over
///   `n`-vectors. For large `n` it is bound by memory bandwidth: `Q` and `ΔG` hold `16 n m` bytes.
/// * **Conditioning.** The oldest columns are dropped while `cond₂(R) > drop_tol` (and more than
///   one column remains). A new column whose component orthogonal to the kept ones is at most
///   `‖Δf‖ / drop_tol` (which would make `cond₂(R) > drop_tol`) is appended only after dropping the
///   oldest columns until it fits. A zero `Δf` is not stored. Unlike the paper's code (which
///   flattened `ΔG` when dropping, bug B3) `ΔG` loses exactly the columns `ΔF` loses.
/// * **Safeguard** (option `safeguard = Some(c)`): if the input `x_k` was an extrapolated iterate
///   and `‖f_k‖ > c ‖f_{k-1}‖`, `x_k` is rejected: the memory is cleared and the plain (damped)
///   step from the previous iterate, `x_{k-1} + β f_{k-1}`, is returned (the evaluation at `x_k`
///   still counts). Off by default, as in the paper.
/// * **First step** (and after [`reset`](FixedPointAccelerator::reset) or a safeguard restart):
///   no pairs are stored, so the step is the plain (damped) one, `x_1 = x_0 + β f_0`.
///
/// On a linear map `g(x) = M x + c` with unlimited memory, no drops and `β = 1`, the iterates
/// satisfy `x_{k+1} = g(x_k^GMRES)` where `x_k^GMRES` is the `k`-th GMRES iterate for
/// `(I - M) x = c` from the same `x_0` (Walker and Ni 2011, theorem 2.2); `tests/accel.rs` checks
/// this.
///
/// # Example
/// ```
/// use tomocal::accel::{Anderson, AndersonOptions, FixedPointAccelerator};
/// // A 2 x 2 linear contraction with fixed point (1, -1).
/// let mut g = |x: &[f64], out: &mut [f64]| {
///     out[0] = 0.9 * x[0] + 0.05 * x[1] + 0.15;
///     out[1] = 0.05 * x[0] + 0.8 * x[1] - 0.25;
///     Ok(())
/// };
/// let mut aa = Anderson::new(AndersonOptions::default())?;
/// let mut x = vec![0.0, 0.0];
/// for _ in 0..5 {
///     x = aa.step(&mut g, &x)?.x;
/// }
/// assert!((x[0] - 1.0).abs() < 1e-12 && (x[1] + 1.0).abs() < 1e-12);
/// # Ok::<(), tomocal::Error>(())
/// ```
///
/// # References
/// Walker and Ni 2011 (algorithm AA and theorem 2.2); D. G. Anderson, *Iterative procedures for
/// nonlinear integral equations*, J. ACM 12, 547-560, 1965; the paper's section 3.
#[doc(alias = "AAbcd")]
#[doc(alias = "anderson mixing")]
#[derive(Debug, Clone)]
pub struct Anderson {
    options: AndersonOptions,
    qr: UpdatableQr,
    /// `ΔG` columns, oldest first (always as many as `qr.len()`).
    dg: VecDeque<Vec<f64>>,
    spare: Vec<Vec<f64>>,
    /// `g(x_{k-1})` and `f_{k-1}` when `have_prev`.
    g_prev: Vec<f64>,
    f_prev: Vec<f64>,
    have_prev: bool,
    r_prev: f64,
    prev_extrapolated: bool,
    /// Scratch.
    g_cur: Vec<f64>,
    f_cur: Vec<f64>,
    df: Vec<f64>,
    h: Vec<f64>,
    s1: Vec<f64>,
    steps: usize,
}

impl Default for Anderson {
    fn default() -> Self {
        Self::new(AndersonOptions::default()).expect("default options are valid")
    }
}

impl Anderson {
    /// Validates `options` and builds an accelerator with empty memory.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] from [`AndersonOptions::validate`].
    pub fn new(options: AndersonOptions) -> Result<Self> {
        options.validate()?;
        let depth = options.depth;
        Ok(Self {
            options,
            qr: UpdatableQr::new(0, depth),
            dg: VecDeque::with_capacity(depth),
            spare: Vec::new(),
            g_prev: Vec::new(),
            f_prev: Vec::new(),
            have_prev: false,
            r_prev: 0.0,
            prev_extrapolated: false,
            g_cur: Vec::new(),
            f_cur: Vec::new(),
            df: Vec::new(),
            h: Vec::with_capacity(depth + 1),
            s1: Vec::with_capacity(depth),
            steps: 0,
        })
    }

    /// The options in use.
    pub fn options(&self) -> &AndersonOptions {
        &self.options
    }

    /// Number of difference pairs currently stored.
    pub fn stored(&self) -> usize {
        self.qr.len()
    }

    fn clear_columns(&mut self) {
        let n = self.qr.nrows();
        self.qr.clear(n);
        while let Some(col) = self.dg.pop_front() {
            self.spare.push(col);
        }
    }

    fn drop_oldest(&mut self) {
        self.qr.remove_first();
        if let Some(col) = self.dg.pop_front() {
            self.spare.push(col);
        }
    }

    /// Appends the pair (Δf in `self.df`, Δg in `dg_new`), dropping old columns as needed.
    /// Returns the number of columns dropped for conditioning and whether `self.h = Qᵀ f_cur`
    /// was obtained on the way (the fast path: downdate, dot products and Gram-Schmidt share
    /// their passes over `Q`).
    fn push_pair(&mut self, dg_new: Vec<f64>, usable: bool, df_sq: f64) -> (usize, bool) {
        if !usable {
            self.spare.push(dg_new);
            return (0, false);
        }
        let depth = self.options.depth;
        let min_ratio = 1.0 / self.options.drop_tol;
        let remove = self.qr.len() == depth;
        if remove {
            if let Some(col) = self.dg.pop_front() {
                self.spare.push(col);
            }
        }
        let mut s1 = std::mem::take(&mut self.s1);
        s1.resize(depth, 0.0);
        self.h.resize(depth, 0.0);
        self.qr
            .downdate_and_dots(remove, &self.df, &self.f_cur, &mut s1, &mut self.h);
        let kept = self.qr.len();
        let mut dropped = 0;
        let mut h_valid = false;
        let appended = match self.qr.try_append_in_place(
            &mut self.df,
            &s1[..kept],
            df_sq,
            min_ratio,
            &self.f_cur,
        ) {
            Some(qf) => {
                self.h.truncate(kept);
                self.h.push(qf);
                h_valid = true;
                true
            }
            None => {
                // The new column is (numerically) in the span of the kept ones: cond(R) would
                // exceed drop_tol, so drop the oldest and try again. Alone, a nonzero column
                // always fits (ratio 1 > 1/drop_tol).
                let mut ok = false;
                while self.qr.len() > 0 {
                    self.drop_oldest();
                    dropped += 1;
                    if self.qr.try_append(&self.df, min_ratio) {
                        ok = true;
                        break;
                    }
                }
                ok || self.qr.try_append(&self.df, min_ratio)
            }
        };
        self.s1 = s1;
        if appended {
            self.dg.push_back(dg_new);
        } else {
            self.spare.push(dg_new);
        }
        while self.qr.len() > 1 && self.qr.cond() > self.options.drop_tol {
            self.drop_oldest();
            dropped += 1;
            h_valid = false;
        }
        (dropped, h_valid)
    }

    /// Accepts the current evaluation as the new "previous" one.
    fn commit(&mut self, residual: f64, extrapolated: bool) {
        std::mem::swap(&mut self.g_prev, &mut self.g_cur);
        std::mem::swap(&mut self.f_prev, &mut self.f_cur);
        self.have_prev = true;
        self.r_prev = residual;
        self.prev_extrapolated = extrapolated;
    }
}

impl FixedPointAccelerator for Anderson {
    fn name(&self) -> &'static str {
        "anderson"
    }

    fn reset(&mut self) {
        self.clear_columns();
        self.have_prev = false;
        self.prev_extrapolated = false;
        self.r_prev = 0.0;
        self.steps = 0;
    }

    fn memory(&self) -> Option<AccelMemory> {
        let mut m = AccelMemory::new(self.name());
        m.push("steps", vec![self.steps as f64]);
        m.push("have_prev", vec![f64::from(u8::from(self.have_prev))]);
        m.push(
            "prev_extrapolated",
            vec![f64::from(u8::from(self.prev_extrapolated))],
        );
        m.push("r_prev", vec![self.r_prev]);
        if self.have_prev {
            m.push("g_prev", self.g_prev.clone());
            m.push("f_prev", self.f_prev.clone());
        }
        for (j, col) in self.dg.iter().enumerate() {
            m.push(&format!("dg{j}"), col.clone());
        }
        self.qr.save(&mut m);
        Some(m)
    }

    fn restore(&mut self, memory: &AccelMemory) -> Result<()> {
        memory.expect_name(self.name())?;
        let steps = memory.count("steps")?;
        let have_prev = memory.flag("have_prev")?;
        let prev_extrapolated = memory.flag("prev_extrapolated")?;
        let r_prev = memory.scalar("r_prev")?;
        let mut qr = self.qr.clone();
        qr.load(memory)?;
        let n = qr.nrows();
        let mut dg = VecDeque::with_capacity(self.options.depth);
        for j in 0..qr.len() {
            let col = memory.get(&format!("dg{j}"))?;
            super::ensure_same_len(&format!("anderson dg{j}"), n, col.len())?;
            dg.push_back(col.to_vec());
        }
        let (g_prev, f_prev) = if have_prev {
            let (g, f) = (memory.get("g_prev")?, memory.get("f_prev")?);
            super::ensure_same_len("anderson g_prev", n, g.len())?;
            super::ensure_same_len("anderson f_prev", n, f.len())?;
            (g.to_vec(), f.to_vec())
        } else {
            (Vec::new(), Vec::new())
        };
        self.qr = qr;
        self.dg = dg;
        self.g_prev = g_prev;
        self.f_prev = f_prev;
        self.have_prev = have_prev;
        self.prev_extrapolated = prev_extrapolated;
        self.r_prev = r_prev;
        self.steps = steps;
        Ok(())
    }

    fn step(&mut self, g: &mut FixedPointMap<'_>, x: &[f64]) -> Result<AccelStep> {
        let step = self.steps + 1;
        let n = x.len();
        let expected = self.have_prev.then_some(self.qr.nrows());
        check_input(self.name(), step, x, expected)?;
        self.g_cur.resize(n, 0.0);
        // The finiteness of g(x) is checked through ‖f‖² below (x is finite, so a non-finite
        // g(x)_i makes f_i and ‖f‖² non-finite); the error is the same as `evaluate`'s.
        g(x, &mut self.g_cur)?;
        self.f_cur.resize(n, 0.0);
        // One fused pass: f = g - x, ‖f‖², and (with a previous pair) Δf, Δg and ‖Δf‖², with
        // four interleaved accumulators per sum (fixed order: deterministic).
        let mut dg_new = Vec::new();
        let mut df_nonzero = false;
        let mut df_finite = true;
        let mut rr4 = [0.0f64; 4];
        let mut dd4 = [0.0f64; 4];
        let n4 = n - n % 4;
        if self.have_prev {
            dg_new = self.spare.pop().unwrap_or_default();
            dg_new.resize(n, 0.0);
            self.df.resize(n, 0.0);
            let (f, df, dg) = (&mut self.f_cur[..n], &mut self.df[..n], &mut dg_new[..n]);
            let (gc, gp, fp) = (&self.g_cur[..n], &self.g_prev[..n], &self.f_prev[..n]);
            let mut lane = |i: usize, l: usize, rr4: &mut [f64; 4], dd4: &mut [f64; 4]| {
                let fv = gc[i] - x[i];
                f[i] = fv;
                rr4[l] += fv * fv;
                let d = fv - fp[i];
                df[i] = d;
                dd4[l] += d * d;
                df_nonzero |= d != 0.0;
                df_finite &= d.is_finite();
                dg[i] = gc[i] - gp[i];
            };
            for i in (0..n4).step_by(4) {
                for l in 0..4 {
                    lane(i + l, l, &mut rr4, &mut dd4);
                }
            }
            for i in n4..n {
                lane(i, 0, &mut rr4, &mut dd4);
            }
        } else {
            let (f, gc) = (&mut self.f_cur[..n], &self.g_cur[..n]);
            let mut lane = |i: usize, l: usize, rr4: &mut [f64; 4]| {
                let fv = gc[i] - x[i];
                f[i] = fv;
                rr4[l] += fv * fv;
            };
            for i in (0..n4).step_by(4) {
                for l in 0..4 {
                    lane(i + l, l, &mut rr4);
                }
            }
            for i in n4..n {
                lane(i, 0, &mut rr4);
            }
        }
        let rr = (rr4[0] + rr4[1]) + (rr4[2] + rr4[3]);
        let df_sq = (dd4[0] + dd4[1]) + (dd4[2] + dd4[3]);
        let residual_norm = match checked_norm(rr, self.name(), step) {
            Ok(r) => r,
            Err(overflow) => {
                if !dg_new.is_empty() {
                    self.spare.push(dg_new);
                }
                check_output(&self.g_cur, "anderson", step, 1)?;
                return Err(overflow);
            }
        };
        // From here on nothing can fail.
        self.steps = step;
        if !self.have_prev {
            self.clear_columns();
            self.qr.clear(n);
        }
        let beta = self.options.damping;

        if self.have_prev && self.prev_extrapolated {
            if let Some(c) = self.options.safeguard {
                if residual_norm > c * self.r_prev {
                    // Reject x: plain step from the previous iterate x_prev = g_prev - f_prev.
                    let xn: Vec<f64> = self
                        .g_prev
                        .iter()
                        .zip(&self.f_prev)
                        .map(|(gp, fp)| gp - fp + beta * fp)
                        .collect();
                    self.spare.push(dg_new);
                    self.clear_columns();
                    self.prev_extrapolated = false;
                    return Ok(AccelStep {
                        x: xn,
                        g_evals: 1,
                        residual_norm,
                        safeguard: Some(Safeguard::ResidualGrowth {
                            previous: self.r_prev,
                            current: residual_norm,
                        }),
                        history_used: 0,
                        columns_dropped: 0,
                    });
                }
            }
        }

        let (columns_dropped, h_valid) = if self.have_prev {
            self.push_pair(dg_new, df_nonzero && df_finite, df_sq)
        } else {
            (0, false)
        };
        let m = self.qr.len();
        if m == 0 {
            let xn = x
                .iter()
                .zip(&self.f_cur)
                .map(|(xi, fi)| xi + beta * fi)
                .collect();
            self.commit(residual_norm, false);
            return Ok(AccelStep {
                x: xn,
                g_evals: 1,
                residual_norm,
                safeguard: None,
                history_used: 0,
                columns_dropped,
            });
        }

        // h = Qᵀ f (already known on the fast path), γ = R⁻¹ h.
        if !h_valid {
            self.h.resize(m, 0.0);
            self.qr.project(&self.f_cur, &mut self.h);
        }
        let mut gamma = self.h.clone();
        self.qr.solve_r(&mut gamma);
        let mut xn: Vec<f64> = Vec::with_capacity(n);
        // x_new = g - ΔG γ - (1 - β)(f - Q h), blocked over rows.
        let mut w = if beta < 1.0 {
            vec![0.0; BLOCK]
        } else {
            Vec::new()
        };
        let mut finite = gamma.iter().all(|v| v.is_finite());
        if finite {
            for start in (0..n).step_by(BLOCK) {
                let end = (start + BLOCK).min(n);
                xn.extend_from_slice(&self.g_cur[start..end]);
                let xb = &mut xn[start..end];
                for (&gj, dgj) in gamma.iter().zip(&self.dg) {
                    axpy(-gj, &dgj[start..end], xb);
                }
                if beta < 1.0 {
                    let wb = &mut w[..end - start];
                    wb.copy_from_slice(&self.f_cur[start..end]);
                    for (j, &hj) in self.h.iter().enumerate() {
                        axpy(-hj, &self.qr.q_col(j)[start..end], wb);
                    }
                    axpy(-(1.0 - beta), wb, xb);
                }
                finite &= xb.iter().fold(true, |ok, v| ok & v.is_finite());
            }
        }
        if !finite {
            xn.clear();
            xn.extend(x.iter().zip(&self.f_cur).map(|(xi, fi)| xi + beta * fi));
            self.clear_columns();
            self.commit(residual_norm, false);
            return Ok(AccelStep {
                x: xn,
                g_evals: 1,
                residual_norm,
                safeguard: Some(Safeguard::NonFiniteExtrapolation),
                history_used: 0,
                columns_dropped,
            });
        }
        self.commit(residual_norm, true);
        Ok(AccelStep {
            x: xn,
            g_evals: 1,
            residual_norm,
            safeguard: None,
            history_used: m,
            columns_dropped,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validate_rejects_each_bad_option() {
        let bad = [
            (AndersonOptions::default().with_depth(0), "depth"),
            (
                AndersonOptions::default().with_depth(MAX_DEPTH + 1),
                "depth",
            ),
            (AndersonOptions::default().with_drop_tol(1.0), "drop_tol"),
            (
                AndersonOptions::default().with_drop_tol(f64::NAN),
                "drop_tol",
            ),
            (
                AndersonOptions::default().with_drop_tol(f64::INFINITY),
                "drop_tol",
            ),
            (AndersonOptions::default().with_damping(0.0), "damping"),
            (AndersonOptions::default().with_damping(1.0001), "damping"),
            (AndersonOptions::default().with_damping(f64::NAN), "damping"),
            (
                AndersonOptions::default().with_safeguard(Some(0.0)),
                "safeguard",
            ),
            (
                AndersonOptions::default().with_safeguard(Some(f64::INFINITY)),
                "safeguard",
            ),
        ];
        for (o, name) in bad {
            let e = Anderson::new(o.clone()).unwrap_err();
            match &e {
                Error::InvalidOption { option, .. } => assert!(option.contains(name), "{e}"),
                other => panic!("unexpected {other:?}"),
            }
        }
        assert!(AndersonOptions::default().validate().is_ok());
    }

    #[test]
    fn stored_columns_never_exceed_depth() {
        let mut aa = Anderson::new(AndersonOptions::default().with_depth(2)).unwrap();
        let mut g = |x: &[f64], out: &mut [f64]| {
            out[0] = 0.9 * x[0] + 0.1 * x[1] * x[1];
            out[1] = 0.5 * x[1] + 0.3 * x[0] + 1.0;
            out[2] = 0.7 * x[2].sin() + 0.2;
            Ok(())
        };
        let mut x = vec![1.0, 2.0, 3.0];
        for _ in 0..10 {
            let s = aa.step(&mut g, &x).unwrap();
            assert!(aa.stored() <= 2);
            assert!(s.history_used <= 2);
            x = s.x;
        }
    }
}
