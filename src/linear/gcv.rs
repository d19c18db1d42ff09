//! The projected Tikhonov problem of hybrid LSQR, solved through the SVD of the bidiagonal, and
//! the (weighted) GCV functions on it.

use faer::Mat;

/// SVD data of the `(k+1) × k` lower bidiagonal `B_k`: `B_k = U Σ Vᵀ`, `b̂ = Uᵀ(β₁e₁)`.
pub(crate) struct Projected {
    pub(crate) k: usize,
    /// Singular values, non-increasing.
    pub(crate) s: Vec<f64>,
    /// `b̂`, length `k + 1`.
    pub(crate) bhat: Vec<f64>,
    v: Mat<f64>,
}

/// `σ/(σ² + λ²)` with the pseudo-inverse convention 0 for `σ = λ = 0`.
#[inline]
fn inv_filter(s: f64, l2: f64) -> f64 {
    let d = s * s + l2;
    if d > 0.0 {
        s / d
    } else {
        0.0
    }
}

/// `σ²/(σ² + λ²)` (0 for `σ = λ = 0`).
#[inline]
fn filter(s: f64, l2: f64) -> f64 {
    let d = s * s + l2;
    if d > 0.0 {
        s * s / d
    } else {
        0.0
    }
}

impl Projected {
    /// SVD of `B_k` from `α_1..α_k` and `β_1..β_{k+1}`; `None` if the SVD fails.
    pub(crate) fn new(alphas: &[f64], betas: &[f64], k: usize) -> Option<Self> {
        let mut b = Mat::<f64>::zeros(k + 1, k);
        for i in 0..k {
            b[(i, i)] = alphas[i];
            b[(i + 1, i)] = betas[i + 1];
        }
        let svd = b.svd().ok()?;
        let s: Vec<f64> = (0..k).map(|i| svd.S()[i]).collect();
        let u = svd.U();
        let beta1 = betas[0];
        let bhat: Vec<f64> = (0..=k).map(|j| beta1 * u[(0, j)]).collect();
        if s.iter().chain(&bhat).any(|v| !v.is_finite()) {
            return None;
        }
        Some(Self {
            k,
            s,
            bhat,
            v: svd.V().to_owned(),
        })
    }

    /// `y = V diag(σ/(σ² + λ²)) b̂_{1:k}`, the projected Tikhonov solution.
    pub(crate) fn solve(&self, lambda: f64, y: &mut Vec<f64>) {
        let l2 = lambda * lambda;
        y.clear();
        y.resize(self.k, 0.0);
        for j in 0..self.k {
            let c = inv_filter(self.s[j], l2) * self.bhat[j];
            if c != 0.0 {
                for (i, yi) in y.iter_mut().enumerate() {
                    *yi += self.v[(i, j)] * c;
                }
            }
        }
    }

    /// Projected residual `||B_k y_λ − β₁e₁||² = Σ (λ² b̂_i/(σ_i² + λ²))² + b̂_{k+1}²`.
    pub(crate) fn resid_sq(&self, lambda: f64) -> f64 {
        let l2 = lambda * lambda;
        let mut r = self.bhat[self.k] * self.bhat[self.k];
        for (s, b) in self.s.iter().zip(&self.bhat) {
            let f = 1.0 - filter(*s, l2);
            r += (f * b) * (f * b);
        }
        r
    }

    /// `Σ σ_i²/(σ_i² + λ²)`, the trace of the projected influence matrix.
    pub(crate) fn trace(&self, lambda: f64) -> f64 {
        let l2 = lambda * lambda;
        self.s.iter().map(|s| filter(*s, l2)).sum()
    }

    /// Weighted GCV of the projected problem: `resid / ((k+1) − ω·trace)²`.
    pub(crate) fn wgcv(&self, lambda: f64, omega: f64) -> f64 {
        let d = (self.k + 1) as f64 - omega * self.trace(lambda);
        self.resid_sq(lambda) / (d * d)
    }

    /// GCV with full-size degrees of freedom: `resid / (m − trace)²` (modified GCV, and the
    /// GCV stopping function).
    pub(crate) fn full_gcv(&self, lambda: f64, m: usize) -> f64 {
        let d = m as f64 - self.trace(lambda);
        self.resid_sq(lambda) / (d * d)
    }

    /// The adaptive weight of Chung, Nagy and O'Leary (2008), `min(1, ω_k)`: the ω for which
    /// `∂G_ω/∂λ = 0` at `λ = σ_k`. Returns 1 when the formula is not finite.
    pub(crate) fn find_omega(&self) -> f64 {
        let omega = self.omega_raw();
        if omega.is_finite() {
            omega.min(1.0)
        } else {
            1.0
        }
    }

    /// The unclamped stationarity weight `ω*` (IR Tools' `findomega`).
    pub(crate) fn omega_raw(&self) -> f64 {
        let k = self.k;
        let m = (k + 1) as f64;
        let t0 = self.bhat[k] * self.bhat[k];
        let alpha = self.s[k - 1];
        let a2 = alpha * alpha;
        let (mut t1, mut t3, mut t4, mut t5, mut v2) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for (s, b) in self.s.iter().zip(&self.bhat) {
            let s2 = s * s;
            let tt = 1.0 / (s2 + a2);
            let tt3 = tt * tt * tt;
            t1 += s2 * tt;
            t3 += (b * alpha * s) * (b * alpha * s) * tt3;
            t4 += (s * tt) * (s * tt);
            t5 += (a2 * b * tt) * (a2 * b * tt);
            v2 += (b * s) * (b * s) * tt3;
        }
        m * a2 * v2 / (t1 * t3 + t4 * (t5 + t0))
    }
}

/// Minimizes `f(λ)` over `[lo, hi]` (`0 < lo < hi`), robustly for the multi-modal, nearly flat
/// GCV functions: a scan of `ln λ` with 10 points per decade picks the best grid point, then a
/// golden-section search on `ln λ` in the bracket of its two neighbours refines it to a relative
/// precision of about `1e-7` in λ. Deterministic; about `10·log10(hi/lo) + 40` evaluations.
pub(crate) fn minimize_log(f: impl Fn(f64) -> f64, lo: f64, hi: f64) -> f64 {
    let (tl, th) = (lo.ln(), hi.ln());
    let decades = (th - tl) / std::f64::consts::LN_10;
    let npts = ((decades * 10.0).ceil() as usize).clamp(8, 400) + 1;
    let h = (th - tl) / (npts - 1) as f64;
    let g = |t: f64| {
        let v = f(t.exp());
        if v.is_nan() {
            f64::INFINITY
        } else {
            v
        }
    };
    let mut best_i = 0;
    let mut best_v = f64::INFINITY;
    for i in 0..npts {
        let v = g(tl + h * i as f64);
        if v < best_v {
            best_v = v;
            best_i = i;
        }
    }
    let mut a = tl + h * best_i.saturating_sub(1) as f64;
    let mut b = tl + h * (best_i + 1).min(npts - 1) as f64;
    let best_t = tl + h * best_i as f64;
    const INV_PHI: f64 = 0.618_033_988_749_894_9;
    let mut c = b - INV_PHI * (b - a);
    let mut d = a + INV_PHI * (b - a);
    let (mut fc, mut fd) = (g(c), g(d));
    while b - a > 1e-7 {
        if fc < fd {
            b = d;
            d = c;
            fd = fc;
            c = b - INV_PHI * (b - a);
            fc = g(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + INV_PHI * (b - a);
            fd = g(d);
        }
    }
    let (t, v) = if fc < fd { (c, fc) } else { (d, fd) };
    if v <= best_v {
        t.exp()
    } else {
        best_t.exp()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::prelude::Solve;

    fn projected_example() -> Projected {
        let alphas = [3.0, 1.5, 0.7, 0.2];
        let betas = [2.0, 1.0, 0.5, 0.3, 0.1];
        Projected::new(&alphas, &betas, 4).unwrap()
    }

    #[test]
    fn projected_solution_matches_dense_tikhonov() {
        // Oracle: normal equations (BᵀB + λ²I) y = Bᵀ β₁e₁ solved by faer's LU.
        let alphas = [3.0, 1.5, 0.7, 0.2];
        let betas = [2.0, 1.0, 0.5, 0.3, 0.1];
        let p = Projected::new(&alphas, &betas, 4).unwrap();
        let mut b = Mat::<f64>::zeros(5, 4);
        for i in 0..4 {
            b[(i, i)] = alphas[i];
            b[(i + 1, i)] = betas[i + 1];
        }
        let lambda = 0.37;
        let mut nmat = b.transpose() * &b;
        for i in 0..4 {
            nmat[(i, i)] += lambda * lambda;
        }
        let mut rhs = Mat::<f64>::zeros(4, 1);
        for i in 0..4 {
            rhs[(i, 0)] = b[(0, i)] * betas[0];
        }
        let y_ref = nmat.partial_piv_lu().solve(&rhs);
        let mut y = Vec::new();
        p.solve(lambda, &mut y);
        for i in 0..4 {
            assert!((y[i] - y_ref[(i, 0)]).abs() < 1e-12, "{i}");
        }
        // Residual formula against the direct residual.
        let mut r = -(&b * &y_ref);
        r[(0, 0)] += betas[0];
        let direct = (0..5).map(|i| r[(i, 0)] * r[(i, 0)]).sum::<f64>();
        assert!((p.resid_sq(lambda) - direct).abs() < 1e-12);
    }

    #[test]
    fn gcv_functions_equal_dense_influence_matrix_evaluations() {
        // Oracle: the influence matrix H = B (BᵀB + λ²I)⁻¹ Bᵀ of the projected problem formed
        // densely (faer LU), G_ω = ||(I − H) β₁e₁||² / ((k+1) − ω tr H)² and the modified
        // G = ||(I − H) β₁e₁||² / (m − tr H)², for several λ, ω and m.
        let alphas = [3.0, 1.5, 0.7, 0.2, 0.05];
        let betas = [2.0, 1.0, 0.5, 0.3, 0.1, 0.02];
        let k = 5;
        let p = Projected::new(&alphas, &betas, k).unwrap();
        let mut b = Mat::<f64>::zeros(k + 1, k);
        for i in 0..k {
            b[(i, i)] = alphas[i];
            b[(i + 1, i)] = betas[i + 1];
        }
        for lambda in [1e-3, 0.04, 0.3, 2.5] {
            let mut nmat = b.transpose() * &b;
            for i in 0..k {
                nmat[(i, i)] += lambda * lambda;
            }
            let h = &b * nmat.partial_piv_lu().solve(b.transpose());
            let tr: f64 = (0..=k).map(|i| h[(i, i)]).sum();
            let resid: f64 = (0..=k)
                .map(|i| {
                    let e = if i == 0 { betas[0] } else { 0.0 };
                    (e - h[(i, 0)] * betas[0]).powi(2)
                })
                .sum();
            assert!((p.trace(lambda) - tr).abs() < 1e-12, "trace at {lambda}");
            assert!(
                (p.resid_sq(lambda) / resid - 1.0).abs() < 1e-10,
                "resid at {lambda}"
            );
            for omega in [1.0, 0.3, 6.0 / 1000.0] {
                let g = resid / ((k + 1) as f64 - omega * tr).powi(2);
                assert!(
                    (p.wgcv(lambda, omega) / g - 1.0).abs() < 1e-10,
                    "{lambda} {omega}"
                );
            }
            for m in [6, 1000] {
                let g = resid / (m as f64 - tr).powi(2);
                assert!(
                    (p.full_gcv(lambda, m) / g - 1.0).abs() < 1e-10,
                    "{lambda} {m}"
                );
            }
            // ω = (k+1)/m is modified GCV up to the constant factor ((k+1)/m)².
            let scale = (6.0f64 / 1000.0).powi(2);
            assert!(
                (p.wgcv(lambda, 6.0 / 1000.0) * scale / p.full_gcv(lambda, 1000) - 1.0).abs()
                    < 1e-10
            );
        }
    }

    #[test]
    fn adaptive_omega_makes_wgcv_stationary_at_smallest_singular_value() {
        // Oracle: central finite difference of G_ω in λ at λ = σ_k, with the unclamped ω.
        let p = projected_example();
        let omega = p.omega_raw();
        assert!(omega.is_finite() && omega > 0.0, "omega {omega}");
        assert_eq!(p.find_omega(), omega.min(1.0));
        let l = p.s[p.k - 1];
        let h = 1e-6 * l;
        let d = (p.wgcv(l + h, omega) - p.wgcv(l - h, omega)) / (2.0 * h);
        let scale = p.wgcv(l, omega) / l;
        assert!(d.abs() < 1e-6 * scale, "derivative {d} vs scale {scale}");
    }

    #[test]
    fn minimize_log_finds_known_minimum() {
        // f(λ) = (ln λ − ln 0.03)² + 1 has its minimum at λ = 0.03.
        let l = minimize_log(|l: f64| (l.ln() - 0.03f64.ln()).powi(2) + 1.0, 1e-6, 10.0);
        assert!((l / 0.03 - 1.0).abs() < 1e-6, "{l}");
        // Minimum at the boundary.
        let l = minimize_log(|l: f64| l, 1e-4, 1.0);
        assert!((l / 1e-4 - 1.0).abs() < 1e-6, "{l}");
    }
}
