//! A thin QR factorisation `F = Q R` of a tall matrix whose columns arrive one at a time (newest
//! last) and leave from the front (oldest first), as Anderson acceleration's difference matrix does.
//!
//! * **Update** (append a column `c`): classical Gram-Schmidt, `s1 = Qᵀc`, `v = c - Q s1`, with a
//!   reorthogonalisation pass `s2 = Qᵀv`, `v = v - Q s2` (CGS2) only when the first pass lost more
//!   than `1/√2` of the norm, `‖v‖ < ‖c‖/√2` (Daniel, Gragg, Kaufman and Stewart's "twice is
//!   enough" test; `‖v‖² = ‖c‖² - ‖s1‖²` is known before the pass). The new column of `R` is
//!   `(s1 + s2, ‖v‖)` (`s2 = 0` without the second pass) and the new column of `Q` is `v / ‖v‖`,
//!   normalised in the last pass over `Q` (in place in `c`'s buffer on the one-pass path).
//! * **Downdate** (remove the first column): deleting the first column of `R` leaves an upper
//!   Hessenberg matrix; `m - 1` Givens rotations on neighbouring rows restore triangular form, the
//!   same rotations are applied to the columns of `Q`, and the last (now superfluous) column of `Q`
//!   and row of `R` are dropped.
//!
//! Both cost `O(n m)`; nothing is refactored. The `n`-long passes are blocked over rows so that each
//! block of all `m` columns stays in cache, which keeps one Anderson step to a handful of passes over
//! the stored columns.
//!
//! References: Golub and Van Loan, *Matrix Computations*, 4th ed., sections 5.2.8 (CGS2) and 6.5
//! (updating QR); J. W. Daniel, W. B. Gragg, L. Kaufman and G. W. Stewart, *Reorthogonalization
//! and stable algorithms for updating the Gram-Schmidt QR factorization*, Math. Comp. 30,
//! 772-795, 1976.

// Index loops read like the triangular formulas they implement.
#![allow(clippy::needless_range_loop)]

/// Rows per block in the fused passes (a block of 10 columns is 20 KiB).
pub(crate) const BLOCK: usize = 256;

/// Thin QR factors of an `n x m` matrix with `m <= cap`.
#[derive(Debug, Clone)]
pub(crate) struct UpdatableQr {
    n: usize,
    cap: usize,
    /// Orthonormal columns, oldest first.
    q: Vec<Vec<f64>>,
    /// `R`, column-major with leading dimension `cap`; only the leading `m x m` block is used.
    r: Vec<f64>,
    /// Recycled column buffers.
    spare: Vec<Vec<f64>>,
    /// Scratch: the candidate column.
    v: Vec<f64>,
    s2: Vec<f64>,
    rot: Vec<(f64, f64)>,
}

impl UpdatableQr {
    /// An empty factorisation with room for `cap` columns of length `n`.
    pub(crate) fn new(n: usize, cap: usize) -> Self {
        Self {
            n,
            cap,
            q: Vec::with_capacity(cap),
            r: vec![0.0; cap * cap],
            spare: Vec::new(),
            v: Vec::new(),
            s2: vec![0.0; cap],
            rot: Vec::with_capacity(cap),
        }
    }

    /// Number of columns stored.
    pub(crate) fn len(&self) -> usize {
        self.q.len()
    }

    /// Column length.
    pub(crate) fn nrows(&self) -> usize {
        self.n
    }

    /// Forgets all columns and sets the column length to `n` (buffers are kept when `n` is unchanged).
    pub(crate) fn clear(&mut self, n: usize) {
        if n != self.n {
            self.spare.clear();
            self.v = Vec::new();
            self.n = n;
        }
        while let Some(col) = self.q.pop() {
            self.spare.push(col);
        }
    }

    /// Writes the factors into `m` (`qr_n`, `qr_len`, `qr_r`, `qr_q0`, `qr_q1`, ...).
    pub(crate) fn save(&self, m: &mut super::AccelMemory) {
        m.push("qr_n", vec![self.n as f64]);
        m.push("qr_len", vec![self.q.len() as f64]);
        m.push("qr_r", self.r.clone());
        for (j, col) in self.q.iter().enumerate() {
            m.push(&format!("qr_q{j}"), col.clone());
        }
    }

    /// Reads the factors [`UpdatableQr::save`] wrote, checking every length.
    pub(crate) fn load(&mut self, m: &super::AccelMemory) -> crate::Result<()> {
        let n = m.count("qr_n")?;
        let len = m.count("qr_len")?;
        let r = m.get("qr_r")?;
        let bad = |what: String| crate::Error::InvalidOption {
            option: "accelerator memory",
            value: what,
            expected: "QR factors of the accelerator's depth",
        };
        if len > self.cap || r.len() != self.cap * self.cap {
            return Err(bad(format!(
                "{len} columns and R of length {} for depth {}",
                r.len(),
                self.cap
            )));
        }
        let mut q = Vec::with_capacity(self.cap);
        for j in 0..len {
            let col = m.get(&format!("qr_q{j}"))?;
            if col.len() != n {
                return Err(bad(format!(
                    "column {j} of length {} (rows {n})",
                    col.len()
                )));
            }
            q.push(col.to_vec());
        }
        self.clear(n);
        self.q = q;
        self.r.copy_from_slice(r);
        Ok(())
    }

    /// Entry `(i, j)` of `R`.
    #[inline]
    pub(crate) fn r(&self, i: usize, j: usize) -> f64 {
        self.r[i + j * self.cap]
    }

    #[inline]
    fn r_mut(&mut self, i: usize, j: usize) -> &mut f64 {
        &mut self.r[i + j * self.cap]
    }

    /// Column `j` of `Q`.
    pub(crate) fn q_col(&self, j: usize) -> &[f64] {
        &self.q[j]
    }

    /// Appends column `c` unless its component orthogonal to the stored columns has norm
    /// `<= min_ratio * ||c||` (numerically dependent, which also covers `c = 0`), in which case
    /// nothing changes and `false` is returned. Requires `len() < cap` and `c.len() == nrows()`.
    pub(crate) fn try_append(&mut self, c: &[f64], min_ratio: f64) -> bool {
        let m = self.q.len();
        let mut s1 = vec![0.0; m];
        let mut unused = vec![0.0; m];
        self.downdate_and_dots(false, c, c, &mut s1, &mut unused);
        self.try_append_projected(c, &s1, min_ratio, c).is_some()
    }

    /// Optionally removes the first column (`remove`), then computes `sa = Qᵀa` and `sb = Qᵀb`
    /// for the remaining columns, all in one blocked pass over `Q` (the rotations of the downdate
    /// and the dot products share the pass).
    pub(crate) fn downdate_and_dots(
        &mut self,
        remove: bool,
        a: &[f64],
        b: &[f64],
        sa: &mut [f64],
        sb: &mut [f64],
    ) {
        let n = self.n;
        if remove && !self.q.is_empty() {
            self.downdate_r();
        } else {
            self.rot.clear();
        }
        let keep = if remove {
            self.q.len().saturating_sub(1)
        } else {
            self.q.len()
        };
        let sa = &mut sa[..keep];
        let sb = &mut sb[..keep];
        sa.fill(0.0);
        sb.fill(0.0);
        for start in (0..n).step_by(BLOCK) {
            let end = (start + BLOCK).min(n);
            rotate_block(&mut self.q, &self.rot, start, end);
            let (ab, bb) = (&a[start..end], &b[start..end]);
            for ((x, y), qj) in sa.iter_mut().zip(sb.iter_mut()).zip(&self.q) {
                let (da, db) = dot2(&qj[start..end], ab, bb);
                *x += da;
                *y += db;
            }
        }
        if remove {
            if let Some(col) = self.q.pop() {
                self.spare.push(col);
            }
        }
    }

    /// The rest of [`try_append`](Self::try_append) when `s1 = Qᵀc` is already known: the second
    /// Gram-Schmidt pass and the normalisation. Returns `Some(q_newᵀ f)` when the column was
    /// appended, `None` (nothing changed) when it is numerically dependent.
    ///
    /// Two passes over `Q`: pass B forms `v = c - Q s1`, `s2 = Qᵀv` and `‖v‖²`; then
    /// `ρ² = ‖v‖² - ‖s2‖²` (Pythagoras, `Q` orthonormal) is known before pass C, which subtracts
    /// `Q s2`, normalises and computes `q_newᵀ f` at once. Pass C also sums `‖v - Q s2‖²`; should it
    /// differ from `ρ²` by more than `1e-14` relative, `v` is rescaled with the explicit norm.
    pub(crate) fn try_append_projected(
        &mut self,
        c: &[f64],
        s1: &[f64],
        min_ratio: f64,
        f: &[f64],
    ) -> Option<f64> {
        debug_assert!(self.q.len() < self.cap);
        debug_assert_eq!(c.len(), self.n);
        let m = self.q.len();
        let n = self.n;
        let mut v = std::mem::take(&mut self.v);
        v.resize(n, 0.0);
        let s2 = &mut self.s2[..m];
        s2.fill(0.0);
        let q = &self.q;
        // Pass B: v = c - Q s1 and s2 = Qᵀv, block by block; also ||c||^2 and ||v||^2.
        let (mut cc, mut vv1) = (0.0, 0.0);
        for start in (0..n).step_by(BLOCK) {
            let end = (start + BLOCK).min(n);
            let vb = &mut v[start..end];
            let cb = &c[start..end];
            cc += dot(cb, cb);
            vb.copy_from_slice(cb);
            for (&s, qj) in s1.iter().zip(q) {
                axpy(-s, &qj[start..end], vb);
            }
            for (s, qj) in s2.iter_mut().zip(q) {
                *s += dot(&qj[start..end], vb);
            }
            vv1 += dot(vb, vb);
        }
        // With Q orthonormal, ‖v - Q s2‖² = ‖v‖² - ‖s2‖², without cancellation here (s2 is a
        // rounding-level correction unless v is itself noise, which the independence test then
        // refuses). Knowing ρ before pass C lets that pass normalise and compute q_newᵀ f too.
        let est = vv1 - s2.iter().map(|t| t * t).sum::<f64>();
        let c_norm = cc.sqrt();
        if est.is_finite() && est > 0.0 {
            let mut rho = est.sqrt();
            let independent = rho > min_ratio * c_norm;
            if !independent {
                self.v = v;
                return None;
            }
            let inv = 1.0 / rho;
            let (mut vv, mut qf) = (0.0, 0.0);
            for start in (0..n).step_by(BLOCK) {
                let end = (start + BLOCK).min(n);
                let vb = &mut v[start..end];
                for (&s, qj) in s2.iter().zip(q) {
                    axpy(-s, &qj[start..end], vb);
                }
                vv += dot(vb, vb);
                vb.iter_mut().for_each(|t| *t *= inv);
                qf += dot(vb, &f[start..end]);
            }
            let ratio = vv * inv * inv;
            let consistent = (ratio - 1.0).abs() <= 1e-14;
            if !consistent {
                // The estimate was off (Q drifted from orthonormality, or v was mostly noise):
                // rescale to unit norm with the explicit norm.
                let scale = ratio.sqrt();
                rho *= scale;
                if !(rho.is_finite() && rho > min_ratio * c_norm) {
                    self.v = v;
                    return None;
                }
                let back = 1.0 / scale;
                v.iter_mut().for_each(|t| *t *= back);
                qf *= back;
            }
            return Some(self.push_column(v, s1, rho, qf));
        }
        // Pass C: v = v - Q s2 and ||v||^2.
        let mut vv = 0.0;
        for start in (0..n).step_by(BLOCK) {
            let end = (start + BLOCK).min(n);
            let vb = &mut v[start..end];
            for (&s, qj) in s2.iter().zip(q) {
                axpy(-s, &qj[start..end], vb);
            }
            vv += dot(vb, vb);
        }
        let rho = vv.sqrt();
        let independent = rho.is_finite() && rho > min_ratio * c_norm;
        if !independent {
            self.v = v;
            return None;
        }
        // Normalise and compute q_newᵀ f in the same pass.
        let inv = 1.0 / rho;
        let mut qf = 0.0;
        for start in (0..n).step_by(BLOCK) {
            let end = (start + BLOCK).min(n);
            let vb = &mut v[start..end];
            vb.iter_mut().for_each(|t| *t *= inv);
            qf += dot(vb, &f[start..end]);
        }
        Some(self.push_column(v, s1, rho, qf))
    }

    /// Stores the new column `q` (unit norm) with the `R` column `(s1 + s2, rho)` (`s2` from the
    /// scratch) and refills the scratch buffer; returns `qf` for convenience.
    fn push_column(&mut self, q: Vec<f64>, s1: &[f64], rho: f64, qf: f64) -> f64 {
        let m = self.q.len();
        for i in 0..m {
            let val = s1[i] + self.s2[i];
            *self.r_mut(i, m) = val;
        }
        *self.r_mut(m, m) = rho;
        for i in m + 1..self.cap {
            *self.r_mut(i, m) = 0.0;
        }
        self.q.push(q);
        self.v = self.spare.pop().unwrap_or_default();
        qf
    }

    /// Appends column `c` (`c.len() == nrows()`) given `s1 = Qᵀc` and `cc = ‖c‖²`, building the
    /// new column of `Q` in place in `c`'s buffer when one Gram-Schmidt pass is enough. Returns
    /// `Some(q_newᵀ f)` when appended (then `c` holds a recycled buffer of unspecified content),
    /// `None` when `c` is numerically dependent (then the factors are unchanged and so is `c`,
    /// up to rounding when the fallback below restored it).
    ///
    /// "Twice is enough" test (Daniel, Gragg, Kaufman and Stewart 1976): with `Q` orthonormal,
    /// `‖c - Q s1‖² = ‖c‖² - ‖s1‖²`. When that is at least `‖c‖²/2` (the first pass kept more than
    /// `1/√2` of the norm), the single pass `q_new = (c - Q s1)/ρ`, `ρ = √(‖c‖² - ‖s1‖²)`, is
    /// orthogonal to working precision and is written directly over `c` (one pass over `Q`). The
    /// same pass computes `‖c - Q s1‖²` explicitly; if it differs from `ρ²` by more than `1e-14`
    /// relative (a `Q` that drifted from orthonormality), `c` is restored and the full path is
    /// taken. Otherwise (more cancellation) it is
    /// [`try_append_projected`](Self::try_append_projected): the second pass, CGS2.
    pub(crate) fn try_append_in_place(
        &mut self,
        c: &mut Vec<f64>,
        s1: &[f64],
        cc: f64,
        min_ratio: f64,
        f: &[f64],
    ) -> Option<f64> {
        debug_assert!(self.q.len() < self.cap);
        debug_assert_eq!(c.len(), self.n);
        let m = self.q.len();
        let ss: f64 = s1.iter().map(|v| v * v).sum();
        let c_norm = cc.sqrt();
        let rr = cc - ss;
        let one_pass = cc.is_finite() && cc > 0.0 && rr >= 0.5 * cc;
        let independent = rr.sqrt() > min_ratio * c_norm;
        if !one_pass || !independent {
            let qf = self.try_append_projected(c, s1, min_ratio, f)?;
            return Some(qf);
        }
        let rho = rr.sqrt();
        let inv = 1.0 / rho;
        let n = self.n;
        let q = &self.q;
        let (mut vv, mut qf) = (0.0, 0.0);
        for start in (0..n).step_by(BLOCK) {
            let end = (start + BLOCK).min(n);
            let cb = &mut c[start..end];
            for (&s, qj) in s1.iter().zip(q) {
                axpy(-s, &qj[start..end], cb);
            }
            vv += dot(cb, cb);
            cb.iter_mut().for_each(|t| *t *= inv);
            qf += dot(cb, &f[start..end]);
        }
        let ratio = vv * inv * inv;
        let consistent = (ratio - 1.0).abs() <= 1e-14;
        if !consistent {
            // The estimate was off (Q drifted from orthonormality): restore c = ρ q + Q s1 (to
            // rounding) and take the full two-pass path.
            for start in (0..n).step_by(BLOCK) {
                let end = (start + BLOCK).min(n);
                let cb = &mut c[start..end];
                cb.iter_mut().for_each(|t| *t *= rho);
                for (&s, qj) in s1.iter().zip(q) {
                    axpy(s, &qj[start..end], cb);
                }
            }
            return self.try_append_projected(c, s1, min_ratio, f);
        }
        self.s2[..m].fill(0.0);
        let fresh = self.spare.pop().unwrap_or_default();
        let q_new = std::mem::replace(c, fresh);
        // push_column refills `v` from the spares: give the one it takes back.
        let v = std::mem::take(&mut self.v);
        let qf = self.push_column(q_new, s1, rho, qf);
        let refill = std::mem::replace(&mut self.v, v);
        if !refill.is_empty() {
            self.spare.push(refill);
        }
        Some(qf)
    }

    /// Removes the first (oldest) column by Givens rotations. No-op when empty.
    pub(crate) fn remove_first(&mut self) {
        if self.q.is_empty() {
            return;
        }
        self.downdate_r();
        let n = self.n;
        for start in (0..n).step_by(BLOCK) {
            let end = (start + BLOCK).min(n);
            rotate_block(&mut self.q, &self.rot, start, end);
        }
        if let Some(col) = self.q.pop() {
            self.spare.push(col);
        }
    }

    /// The `R` part of removing the first column: shift, retriangularise with Givens rotations
    /// (stored in `rot` for the `Q` part) and clear the stale last row and column.
    fn downdate_r(&mut self) {
        let m = self.q.len();
        // Shift the columns of R left: H = R[:, 1..m] is upper Hessenberg (m x (m-1)).
        for j in 0..m - 1 {
            for i in 0..=j + 1 {
                let val = self.r(i, j + 1);
                *self.r_mut(i, j) = val;
            }
        }
        // Rotations zeroing H[i+1, i].
        self.rot.clear();
        for i in 0..m - 1 {
            let a = self.r(i, i);
            let b = self.r(i + 1, i);
            let h = a.hypot(b);
            let (c, s) = if h == 0.0 { (1.0, 0.0) } else { (a / h, b / h) };
            self.rot.push((c, s));
            *self.r_mut(i, i) = h;
            *self.r_mut(i + 1, i) = 0.0;
            for j in i + 1..m - 1 {
                let (ri, rk) = (self.r(i, j), self.r(i + 1, j));
                *self.r_mut(i, j) = c * ri + s * rk;
                *self.r_mut(i + 1, j) = -s * ri + c * rk;
            }
        }
        // Clear the stale last column and row of the old R.
        for i in 0..self.cap {
            *self.r_mut(i, m - 1) = 0.0;
        }
        for j in 0..m {
            *self.r_mut(m - 1, j) = 0.0;
        }
    }

    /// 2-norm condition number of `R` (1 for at most one column, infinity if the SVD fails).
    pub(crate) fn cond(&self) -> f64 {
        let m = self.q.len();
        if m <= 1 {
            return 1.0;
        }
        let r = faer::Mat::<f64>::from_fn(m, m, |i, j| self.r(i, j));
        match r.singular_values() {
            Ok(s) => {
                let (max, min) = (s[0], s[m - 1]);
                if min > 0.0 {
                    max / min
                } else {
                    f64::INFINITY
                }
            }
            Err(_) => f64::INFINITY,
        }
    }

    /// `h = Qᵀ f` (`h.len() == len()`), one blocked pass.
    pub(crate) fn project(&self, f: &[f64], h: &mut [f64]) {
        h.fill(0.0);
        let n = self.n;
        for start in (0..n).step_by(BLOCK) {
            let end = (start + BLOCK).min(n);
            let fb = &f[start..end];
            for (s, qj) in h.iter_mut().zip(&self.q) {
                *s += dot(&qj[start..end], fb);
            }
        }
    }

    /// Solves `R y = h` in place by back substitution.
    pub(crate) fn solve_r(&self, h: &mut [f64]) {
        let m = self.q.len();
        for i in (0..m).rev() {
            let mut t = h[i];
            for j in i + 1..m {
                t -= self.r(i, j) * h[j];
            }
            h[i] = t / self.r(i, i);
        }
    }
}

/// Applies the rotations `rot[i]` to columns `(i, i+1)` of `q` (`Q <- Q Gᵀ`), rows `start..end`.
///
/// The rotations act on neighbouring columns in sequence, so each row is swept once with the
/// running value of column `i` kept in registers (four rows at a time): every entry is loaded and
/// stored once, instead of twice per rotation. The arithmetic (and so the result) is that of
/// applying the rotations one after the other.
fn rotate_block(q: &mut [Vec<f64>], rot: &[(f64, f64)], start: usize, end: usize) {
    let k = rot.len();
    if k == 0 {
        return;
    }
    let mut cols: Vec<&mut [f64]> = q[..=k].iter_mut().map(|c| &mut c[start..end]).collect();
    let len = end - start;
    let len4 = len - len % 4;
    for r in (0..len4).step_by(4) {
        let mut carry: [f64; 4] = cols[0][r..r + 4].try_into().expect("4 rows");
        for (j, &(c, s)) in rot.iter().enumerate() {
            let next: [f64; 4] = cols[j + 1][r..r + 4].try_into().expect("4 rows");
            let out = &mut cols[j][r..r + 4];
            for l in 0..4 {
                out[l] = c * carry[l] + s * next[l];
                carry[l] = -s * carry[l] + c * next[l];
            }
        }
        cols[k][r..r + 4].copy_from_slice(&carry);
    }
    for r in len4..len {
        let mut carry = cols[0][r];
        for (j, &(c, s)) in rot.iter().enumerate() {
            let next = cols[j + 1][r];
            cols[j][r] = c * carry + s * next;
            carry = -s * carry + c * next;
        }
        cols[k][r] = carry;
    }
}

/// `(aᵀc, bᵀc)` in one pass over `c`, four accumulators each (the same order as [`dot`]).
#[inline]
pub(crate) fn dot2(c: &[f64], a: &[f64], b: &[f64]) -> (f64, f64) {
    let n = c.len();
    let (a, b) = (&a[..n], &b[..n]);
    let n4 = n - n % 4;
    let mut sa = [0.0f64; 4];
    let mut sb = [0.0f64; 4];
    for i in (0..n4).step_by(4) {
        for l in 0..4 {
            sa[l] += c[i + l] * a[i + l];
            sb[l] += c[i + l] * b[i + l];
        }
    }
    let mut ra = (sa[0] + sa[1]) + (sa[2] + sa[3]);
    let mut rb = (sb[0] + sb[1]) + (sb[2] + sb[3]);
    for i in n4..n {
        ra += c[i] * a[i];
        rb += c[i] * b[i];
    }
    (ra, rb)
}

#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    // Four accumulators: vectorises and is deterministic (fixed order).
    let mut acc = [0.0f64; 4];
    let (ca, ra) = a.split_at(a.len() - a.len() % 4);
    let (cb, rb) = b.split_at(ca.len());
    for (x, y) in ca.chunks_exact(4).zip(cb.chunks_exact(4)) {
        acc[0] += x[0] * y[0];
        acc[1] += x[1] * y[1];
        acc[2] += x[2] * y[2];
        acc[3] += x[3] * y[3];
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// `y += a x`.
#[inline]
pub(crate) fn axpy(a: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_col(rng: &mut ChaCha8Rng, n: usize) -> Vec<f64> {
        (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
    }

    /// Compares the stored factors with faer's fresh QR of the stored columns: Q R reproduces the
    /// matrix, Qᵀ Q = I, and R equals faer's R after fixing the signs of the rows.
    fn check_against_fresh(qr: &UpdatableQr, cols: &[Vec<f64>], tol: f64) {
        let n = qr.nrows();
        let m = cols.len();
        assert_eq!(qr.len(), m);
        let a = Mat::<f64>::from_fn(n, m, |i, j| cols[j][i]);
        let fresh = a.qr();
        let rf = fresh.thin_R();
        let scale = a.norm_l2().max(1.0);
        for i in 0..m {
            let sign_f = rf[(i, i)].signum();
            let sign_o = qr.r(i, i).signum();
            assert!(qr.r(i, i) > 0.0, "diagonal of R must be positive");
            for j in 0..m {
                let ours = qr.r(i, j) * sign_o;
                let theirs = if j >= i { rf[(i, j)] * sign_f } else { 0.0 };
                assert!(
                    (ours - theirs).abs() <= tol * scale,
                    "R[{i},{j}]: {ours} vs fresh {theirs}"
                );
            }
        }
        for i in 0..n {
            for j in 0..m {
                let mut s = 0.0;
                for k in 0..m {
                    s += qr.q_col(k)[i] * qr.r(k, j);
                }
                assert!((s - a[(i, j)]).abs() <= tol * scale, "QR[{i},{j}]");
            }
        }
        for j in 0..m {
            for k in 0..m {
                let d = dot(qr.q_col(j), qr.q_col(k));
                let e = if j == k { 1.0 } else { 0.0 };
                assert!((d - e).abs() <= tol, "QᵀQ[{j},{k}] = {d}");
            }
        }
    }

    #[test]
    fn update_and_downdate_match_fresh_qr() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        // n not a multiple of the block size, to exercise the tails.
        let n = 2 * BLOCK + 37;
        let cap = 6;
        let mut qr = UpdatableQr::new(n, cap);
        let mut cols: Vec<Vec<f64>> = Vec::new();
        for step in 0..40 {
            if cols.len() == cap || (step % 5 == 4 && !cols.is_empty()) {
                qr.remove_first();
                cols.remove(0);
                check_against_fresh(&qr, &cols, 1e-12);
            }
            let c = random_col(&mut rng, n);
            assert!(qr.try_append(&c, 1e-12));
            cols.push(c);
            check_against_fresh(&qr, &cols, 1e-12);
        }
        // Remove everything.
        while !cols.is_empty() {
            qr.remove_first();
            cols.remove(0);
            check_against_fresh(&qr, &cols, 1e-12);
        }
    }

    #[test]
    fn fused_downdate_and_dots_match_fresh_qr_and_explicit_products() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let n = BLOCK + 5;
        let mut qr = UpdatableQr::new(n, 4);
        let mut cols: Vec<Vec<f64>> = (0..4).map(|_| random_col(&mut rng, n)).collect();
        for c in &cols {
            assert!(qr.try_append(c, 1e-12));
        }
        let (a, b) = (random_col(&mut rng, n), random_col(&mut rng, n));
        let (mut sa, mut sb) = (vec![0.0; 4], vec![0.0; 4]);
        qr.downdate_and_dots(true, &a, &b, &mut sa, &mut sb);
        cols.remove(0);
        check_against_fresh(&qr, &cols, 1e-12);
        for j in 0..3 {
            assert!((sa[j] - dot(qr.q_col(j), &a)).abs() < 1e-12);
            assert!((sb[j] - dot(qr.q_col(j), &b)).abs() < 1e-12);
        }
        // Appending with the precomputed projection gives the same factors as a fresh QR.
        let c = random_col(&mut rng, n);
        let mut s1 = vec![0.0; 3];
        let mut unused = vec![0.0; 3];
        qr.downdate_and_dots(false, &c, &c, &mut s1, &mut unused);
        let qf = qr.try_append_projected(&c, &s1, 1e-12, &b).unwrap();
        cols.push(c);
        check_against_fresh(&qr, &cols, 1e-12);
        assert!((qf - dot(qr.q_col(3), &b)).abs() < 1e-12);
    }

    #[test]
    fn update_of_nearly_dependent_column_stays_orthogonal() {
        // Columns that differ by 1e-7: one Gram-Schmidt pass would lose about 7 digits of
        // orthogonality; the reorthogonalisation pass keeps it at machine precision.
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let n = 300;
        let base = random_col(&mut rng, n);
        let mut cols = Vec::new();
        let mut qr = UpdatableQr::new(n, 4);
        for _ in 0..4 {
            let c: Vec<f64> = base
                .iter()
                .map(|b| b + 1e-7 * rng.random_range(-1.0..1.0))
                .collect();
            assert!(qr.try_append(&c, 1e-14));
            cols.push(c);
        }
        for j in 0..4 {
            for k in 0..4 {
                let d = dot(qr.q_col(j), qr.q_col(k));
                let e = if j == k { 1.0 } else { 0.0 };
                assert!((d - e).abs() <= 1e-13, "QᵀQ[{j},{k}] = {d}");
            }
        }
        // Reconstruction to 1e-12 relative.
        check_against_fresh(&qr, &cols, 1e-9);
    }

    /// Appends `c` the way Anderson does: fused dots, then the conditional one/two-pass update
    /// in place. Returns whether the one-pass ("twice is enough" not needed) path was predicted.
    fn append_in_place(qr: &mut UpdatableQr, c: &[f64], f: &[f64], min_ratio: f64) -> (bool, f64) {
        let m = qr.len();
        let (mut s1, mut h) = (vec![0.0; m], vec![0.0; m]);
        qr.downdate_and_dots(false, c, f, &mut s1, &mut h);
        let cc = dot(c, c);
        let one_pass = s1.iter().map(|v| v * v).sum::<f64>() <= 0.5 * cc;
        let mut buf = c.to_vec();
        let qf = qr
            .try_append_in_place(&mut buf, &s1, cc, min_ratio, f)
            .expect("independent column");
        (one_pass, qf)
    }

    #[test]
    fn conditional_reorthogonalisation_matches_fresh_qr_on_both_paths() {
        // Random columns take the one-pass path; nearly collinear ones (differences of 1e-7)
        // need the second pass. Both must keep Q orthonormal to 1e-12 and match faer's QR.
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let n = 2 * BLOCK + 19;
        let cap = 5;
        let base = random_col(&mut rng, n);
        let mut qr = UpdatableQr::new(n, cap);
        let mut cols: Vec<Vec<f64>> = Vec::new();
        let (mut one, mut two) = (0, 0);
        for step in 0..30 {
            if cols.len() == cap {
                qr.remove_first();
                cols.remove(0);
            }
            let c: Vec<f64> = if step % 3 == 0 {
                random_col(&mut rng, n)
            } else {
                base.iter()
                    .map(|b| b + 1e-7 * rng.random_range(-1.0..1.0))
                    .collect()
            };
            let f = random_col(&mut rng, n);
            let (one_pass, qf) = append_in_place(&mut qr, &c, &f, 1e-14);
            if one_pass {
                one += 1;
            } else {
                two += 1;
            }
            cols.push(c);
            assert!((qf - dot(qr.q_col(qr.len() - 1), &f)).abs() <= 1e-12);
            for j in 0..qr.len() {
                for k in 0..qr.len() {
                    let d = dot(qr.q_col(j), qr.q_col(k));
                    let e = if j == k { 1.0 } else { 0.0 };
                    assert!((d - e).abs() <= 1e-12, "step {step}: QᵀQ[{j},{k}] = {d}");
                }
            }
            // Q R = F to 1e-12 (backward stable); R against faer's R to the accuracy the
            // conditioning allows (cond ~ 1e7 here, as in the test above).
            let scale = cols.iter().map(|c| dot(c, c)).sum::<f64>().sqrt();
            for (j, c) in cols.iter().enumerate() {
                for i in 0..n {
                    let rec: f64 = (0..=j).map(|k| qr.q_col(k)[i] * qr.r(k, j)).sum();
                    assert!(
                        (rec - c[i]).abs() <= 1e-12 * scale,
                        "step {step}: QR[{i},{j}]"
                    );
                }
            }
            check_against_fresh(&qr, &cols, 1e-9);
        }
        assert!(
            one >= 5 && two >= 5,
            "both paths exercised: {one} one-pass, {two} two-pass"
        );
    }

    #[test]
    fn drifted_q_falls_back_to_the_full_update_and_normalises() {
        // A Q that is not orthonormal to 1e-9 makes the Pythagorean norm estimates wrong; the
        // explicit checks must catch it: the one-pass path restores c and takes the two-pass
        // path, which rescales. The new column must still have unit norm, and Q R = c.
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let n = BLOCK + 40;
        for collinear in [false, true] {
            let mut qr = UpdatableQr::new(n, 3);
            let a = random_col(&mut rng, n);
            assert!(qr.try_append(&a, 1e-14));
            qr.q[0].iter_mut().for_each(|t| *t *= 1.0 + 1e-9);
            let noise = if collinear { 1e-4 } else { 2.0 };
            let c: Vec<f64> = a
                .iter()
                .map(|x| x + noise * rng.random_range(-1.0..1.0))
                .collect();
            let f = random_col(&mut rng, n);
            let (one_pass, qf) = append_in_place(&mut qr, &c, &f, 1e-14);
            assert_eq!(one_pass, !collinear);
            let q1 = qr.q_col(1);
            assert!((dot(q1, q1) - 1.0).abs() <= 1e-14, "‖q‖² = {}", dot(q1, q1));
            assert!((qf - dot(q1, &f)).abs() <= 1e-12);
            let scale = dot(&c, &c).sqrt();
            for i in 0..n {
                let rec = qr.q_col(0)[i] * qr.r(0, 1) + q1[i] * qr.r(1, 1);
                assert!((rec - c[i]).abs() <= 1e-13 * scale, "row {i}");
            }
        }
    }

    #[test]
    fn dependent_or_zero_columns_are_refused_without_change() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let n = 50;
        let a = random_col(&mut rng, n);
        let b = random_col(&mut rng, n);
        let mut qr = UpdatableQr::new(n, 3);
        assert!(qr.try_append(&a, 1e-6));
        assert!(qr.try_append(&b, 1e-6));
        let comb: Vec<f64> = a.iter().zip(&b).map(|(x, y)| 2.0 * x - 3.0 * y).collect();
        assert!(!qr.try_append(&comb, 1e-6));
        assert!(!qr.try_append(&vec![0.0; n], 1e-6));
        check_against_fresh(&qr, &[a, b], 1e-12);
    }

    #[test]
    fn condition_number_matches_dense_svd() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let n = 40;
        let mut qr = UpdatableQr::new(n, 3);
        let mut cols = Vec::new();
        let a = random_col(&mut rng, n);
        for k in 0..3i32 {
            let c: Vec<f64> = a
                .iter()
                .map(|x| x + 10f64.powi(-k - 1) * rng.random_range(-1.0..1.0))
                .collect();
            qr.try_append(&c, 1e-14);
            cols.push(c);
        }
        let dense = Mat::<f64>::from_fn(n, 3, |i, j| cols[j][i]);
        let s = dense.singular_values().unwrap();
        let expected = s[0] / s[2];
        assert!((qr.cond() - expected).abs() <= 1e-6 * expected);
    }

    #[test]
    fn solve_r_is_back_substitution() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let n = 20;
        let mut qr = UpdatableQr::new(n, 3);
        for _ in 0..3 {
            qr.try_append(&random_col(&mut rng, n), 1e-12);
        }
        let y = [0.3, -1.2, 2.5];
        let mut h = [0.0; 3];
        for i in 0..3 {
            for j in 0..3 {
                h[i] += qr.r(i, j) * y[j];
            }
        }
        qr.solve_r(&mut h);
        for i in 0..3 {
            assert!((h[i] - y[i]).abs() < 1e-12);
        }
    }
}
