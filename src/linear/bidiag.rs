//! Golub–Kahan bidiagonalization engine shared by LSQR and hybrid LSQR.
//!
//! With `β₁ u₁ = r₀`, the recurrences are
//!
//! ```text
//! α_k v_k     = Ã^T u_k − β_k v_{k−1}
//! β_{k+1} u_{k+1} = Ã v_k − α_k u_k
//! ```
//!
//! for `Ã = A D` (`D` an optional right diagonal scaling, the IRN priorconditioner), so that
//! `Ã V_k = U_{k+1} B_k` with `B_k` lower bidiagonal. Optional full reorthogonalization uses
//! classical Gram–Schmidt applied twice ("twice is enough") against all stored vectors.
//! All work vectors are allocated once.

use super::{ensure_finite_scalar, OpCounts};
use crate::error::Result;
use crate::limits::zeros;
use crate::linop::LinearOperator;
use faer::Par;

/// Relative size (w.r.t. the largest α/β seen) below which α or β counts as a breakdown.
const BREAKDOWN_RTOL: f64 = 8.0 * f64::EPSILON;

pub(crate) struct GolubKahan<'a> {
    op: &'a dyn LinearOperator,
    par: Par,
    scale: Option<&'a [f64]>,
    reorth: bool,
    keep_v: bool,
    m: usize,
    n: usize,
    /// Current `u_k` (unit norm).
    pub(crate) u: Vec<f64>,
    /// Current `v_k` (unit norm); zero before the first adjoint half-step.
    pub(crate) v: Vec<f64>,
    tmp_m: Vec<f64>,
    tmp_n: Vec<f64>,
    /// `D v` for the scaled operator.
    dv: Vec<f64>,
    /// Stored `u_1, u_2, ...` (column-major, `m` each) when reorthogonalizing.
    us: Vec<f64>,
    /// Stored `v_1, v_2, ...` (column-major, `n` each) when kept or reorthogonalizing.
    vs: Vec<f64>,
    /// `α_1, α_2, ...`.
    pub(crate) alphas: Vec<f64>,
    /// `β_1, β_2, ...` (`β_1 = ||r₀||`).
    pub(crate) betas: Vec<f64>,
    norm_scale: f64,
    coef: Vec<f64>,
}

impl<'a> GolubKahan<'a> {
    pub(crate) fn new(
        op: &'a dyn LinearOperator,
        par: Par,
        scale: Option<&'a [f64]>,
        reorth: bool,
        keep_v: bool,
        capacity: usize,
    ) -> Result<Self> {
        let (m, n) = (op.nrows(), op.ncols());
        // The iterations made, not the cap, bound what is stored: reserve for at most 128
        // steps (and never more than n + 2: breakdown comes by then in exact arithmetic) and
        // let the bases grow if the run goes on, so that any cap works without a huge
        // allocation up front.
        let cap = capacity.saturating_add(1).min(n.saturating_add(2)).min(128);
        let basis = |rows: usize, what: &str| -> Result<Vec<f64>> {
            let len = crate::limits::checked_product(what, &[rows, cap])?;
            crate::limits::with_capacity(len, what)
        };
        Ok(Self {
            op,
            par,
            scale,
            reorth,
            keep_v,
            m,
            n,
            u: zeros(m, "Golub-Kahan vector u")?,
            v: zeros(n, "Golub-Kahan vector v")?,
            tmp_m: zeros(m, "Golub-Kahan workspace")?,
            tmp_n: zeros(n, "Golub-Kahan workspace")?,
            dv: if scale.is_some() {
                zeros(n, "Golub-Kahan scaled vector")?
            } else {
                Vec::new()
            },
            us: if reorth {
                basis(m, "reorthogonalization basis U")?
            } else {
                Vec::new()
            },
            vs: if reorth || keep_v {
                basis(n, "Krylov basis V")?
            } else {
                Vec::new()
            },
            alphas: Vec::with_capacity(cap.min(1 << 16)),
            betas: Vec::with_capacity(cap.min(1 << 16) + 1),
            norm_scale: 0.0,
            coef: Vec::with_capacity(cap.min(1 << 16) + 1),
        })
    }

    /// Starts from `r0`; returns `β₁ = ||r0||` (0 means `r0 = 0`: nothing to do).
    pub(crate) fn start(&mut self, r0: &[f64]) -> Result<f64> {
        let beta = crate::linop::norm2(r0);
        ensure_finite_scalar("||b - A x0||", 0, beta)?;
        self.betas.push(beta);
        if beta > 0.0 {
            for (u, r) in self.u.iter_mut().zip(r0) {
                *u = r / beta;
            }
            if self.reorth {
                self.us.extend_from_slice(&self.u);
            }
        }
        Ok(beta)
    }

    /// Stored `v_j` (1-based), available with `keep_v` or `reorth`.
    pub(crate) fn v_col(&self, j: usize) -> &[f64] {
        &self.vs[(j - 1) * self.n..j * self.n]
    }

    /// Applies the scaling `D` if any.
    pub(crate) fn scale(&self) -> Option<&'a [f64]> {
        self.scale
    }

    /// `α_k v_k = Ã^T u_k − β_k v_{k−1}`. Returns `None` on breakdown (`α_k ≈ 0`), leaving the
    /// state unchanged.
    pub(crate) fn adjoint_half(&mut self, counts: &mut OpCounts) -> Result<Option<f64>> {
        let k = self.alphas.len() + 1;
        self.op.apply_adjoint(&self.u, &mut self.tmp_n, self.par);
        counts.adjoint += 1;
        if let Some(d) = self.scale {
            for (t, di) in self.tmp_n.iter_mut().zip(d) {
                *t *= di;
            }
        }
        let beta = *self.betas.last().expect("started");
        let mut sq = 0.0;
        if k > 1 {
            for (t, v) in self.tmp_n.iter_mut().zip(&self.v) {
                *t -= beta * v;
                sq += *t * *t;
            }
        } else {
            sq = self.tmp_n.iter().map(|t| t * t).sum();
        }
        if self.reorth && k > 1 {
            sq = reorthogonalize(&mut self.tmp_n, &self.vs, self.n, &mut self.coef);
        }
        let alpha = sq.sqrt();
        ensure_finite_scalar("alpha (A^T u)", k, alpha)?;
        if alpha <= BREAKDOWN_RTOL * self.norm_scale || alpha <= f64::MIN_POSITIVE {
            return Ok(None);
        }
        self.norm_scale = self.norm_scale.max(alpha);
        let inv = 1.0 / alpha;
        for (v, t) in self.v.iter_mut().zip(&self.tmp_n) {
            *v = t * inv;
        }
        if self.reorth || self.keep_v {
            self.vs.extend_from_slice(&self.v);
        }
        self.alphas.push(alpha);
        Ok(Some(alpha))
    }

    /// `β_{k+1} u_{k+1} = Ã v_k − α_k u_k`. Returns `β_{k+1}` and whether it is a breakdown
    /// (`β_{k+1} ≈ 0`: the Krylov subspace is invariant; `u` is then left unnormalized).
    pub(crate) fn forward_half(&mut self, counts: &mut OpCounts) -> Result<(f64, bool)> {
        let k = self.alphas.len();
        let alpha = *self.alphas.last().expect("adjoint half first");
        match self.scale {
            Some(d) => {
                for ((o, v), di) in self.dv.iter_mut().zip(&self.v).zip(d) {
                    *o = v * di;
                }
                self.op.apply(&self.dv, &mut self.tmp_m, self.par);
            }
            None => self.op.apply(&self.v, &mut self.tmp_m, self.par),
        }
        counts.forward += 1;
        let mut sq = 0.0;
        for (t, u) in self.tmp_m.iter_mut().zip(&self.u) {
            *t -= alpha * u;
            sq += *t * *t;
        }
        if self.reorth {
            sq = reorthogonalize(&mut self.tmp_m, &self.us, self.m, &mut self.coef);
        }
        let beta = sq.sqrt();
        ensure_finite_scalar("beta (A v)", k, beta)?;
        self.betas.push(beta);
        let breakdown = beta <= BREAKDOWN_RTOL * self.norm_scale.max(alpha);
        self.norm_scale = self.norm_scale.max(beta);
        if !breakdown {
            let inv = 1.0 / beta;
            for (u, t) in self.u.iter_mut().zip(&self.tmp_m) {
                *u = t * inv;
            }
            if self.reorth {
                self.us.extend_from_slice(&self.u);
            }
        }
        Ok((beta, breakdown))
    }

    /// `out = V_k y` (needs `keep_v`), `k = y.len()`.
    pub(crate) fn combine_v(&self, y: &[f64], out: &mut [f64]) {
        out.iter_mut().for_each(|o| *o = 0.0);
        // Two columns per pass halves the traffic on `out`.
        let mut j = 0;
        while j + 1 < y.len() {
            let (c0, c1) = (y[j], y[j + 1]);
            let v0 = self.v_col(j + 1);
            let v1 = self.v_col(j + 2);
            for ((o, a), b) in out.iter_mut().zip(v0).zip(v1) {
                *o += c0 * a + c1 * b;
            }
            j += 2;
        }
        if j < y.len() {
            let c = y[j];
            for (o, a) in out.iter_mut().zip(self.v_col(j + 1)) {
                *o += c * a;
            }
        }
    }
}

/// Classical Gram–Schmidt twice of `w` against the `len`-long columns in `basis`; returns
/// `||w||²` afterwards.
///
/// Four columns are taken per pass over `w`: four dot products as four independent running
/// sums (each one [`dot`](crate::linop::dot) bit for bit), then the four subtractions applied to
/// each element in column order (as one column at a time would). A single running sum waits an
/// addition's latency per element, which made the reorthogonalization about half of a
/// 100-iteration hybrid LSQR at N = 64 (`docs/benchmarks.md`).
fn reorthogonalize(w: &mut [f64], basis: &[f64], len: usize, coef: &mut Vec<f64>) -> f64 {
    let cols = basis.len() / len;
    let col = |j: usize| &basis[j * len..(j + 1) * len];
    // the start of `dot`'s sum (`Sum for f64` starts at -0.0), so that the sums are `dot`'s bits
    let start: f64 = std::iter::empty::<f64>().sum();
    for _pass in 0..2 {
        coef.clear();
        let mut j = 0;
        while j + 4 <= cols {
            let (q0, q1, q2, q3) = (col(j), col(j + 1), col(j + 2), col(j + 3));
            let mut s = [start; 4];
            for i in 0..len {
                let wi = w[i];
                s[0] += q0[i] * wi;
                s[1] += q1[i] * wi;
                s[2] += q2[i] * wi;
                s[3] += q3[i] * wi;
            }
            coef.extend_from_slice(&s);
            j += 4;
        }
        coef.extend((j..cols).map(|j| crate::linop::dot(col(j), w)));
        let mut j = 0;
        while j + 4 <= cols {
            let (q0, q1, q2, q3) = (col(j), col(j + 1), col(j + 2), col(j + 3));
            let c = &coef[j..j + 4];
            for (i, wi) in w.iter_mut().enumerate() {
                *wi -= c[0] * q0[i];
                *wi -= c[1] * q1[i];
                *wi -= c[2] * q2[i];
                *wi -= c[3] * q3[i];
            }
            j += 4;
        }
        for (j, &c) in coef.iter().enumerate().skip(j) {
            for (wi, qi) in w.iter_mut().zip(col(j)) {
                *wi -= c * qi;
            }
        }
    }
    w.iter().map(|t| t * t).sum()
}

#[cfg(test)]
mod tests {
    use super::reorthogonalize;
    use crate::linop::dot;

    /// One column at a time, as written before the fused loops: the oracle, bit for bit.
    fn one_column_at_a_time(w: &mut [f64], basis: &[f64], len: usize) -> f64 {
        for _pass in 0..2 {
            let coef: Vec<f64> = basis.chunks(len).map(|q| dot(q, w)).collect();
            for (q, c) in basis.chunks(len).zip(coef) {
                for (wi, qi) in w.iter_mut().zip(q) {
                    *wi -= c * qi;
                }
            }
        }
        w.iter().map(|t| t * t).sum()
    }

    #[test]
    fn fused_reorthogonalization_is_the_one_column_loop_bit_for_bit() {
        let len = 37;
        let value = |k: usize| {
            ((k * 7919 % 1009) as f64 / 1009.0 - 0.5) * if k.is_multiple_of(5) { 0.0 } else { 1.0 }
        };
        for cols in 0..10 {
            let basis: Vec<f64> = (0..cols * len).map(value).collect();
            let w0: Vec<f64> = (0..len).map(|i| value(3 * i + 11)).collect();
            let (mut a, mut b) = (w0.clone(), w0);
            let sa = reorthogonalize(&mut a, &basis, len, &mut Vec::new());
            let sb = one_column_at_a_time(&mut b, &basis, len);
            assert_eq!(sa.to_bits(), sb.to_bits(), "{cols} columns");
            assert!(
                a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
                "{cols} columns"
            );
        }
        // the result is orthogonal to an orthonormal basis (here the unit vectors e_0, e_1)
        let mut basis = vec![0.0; 2 * len];
        basis[0] = 1.0;
        basis[len + 1] = 1.0;
        let mut w: Vec<f64> = (0..len).map(|i| 1.0 + i as f64).collect();
        let sq = reorthogonalize(&mut w, &basis, len, &mut Vec::new());
        assert_eq!((w[0], w[1]), (0.0, 0.0));
        assert_eq!(
            sq,
            (2..len).map(|i| ((1 + i) * (1 + i)) as f64).sum::<f64>()
        );
    }
}
