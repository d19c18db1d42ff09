//! A small in-place radix-2 complex FFT, enough for filtering detector rows.
//!
//! FBP filters each view once by a product in the frequency domain; with the rows zero-padded to a
//! power of two this costs `O(P log P)` per view, a few per cent of the back-projection's
//! `O(n_views * n_pixels)`, so a textbook iterative transform with precomputed twiddles is fast
//! enough and keeps the crate free of an FFT dependency.

use std::f64::consts::PI;

/// Forward and inverse transforms of one power-of-two length.
#[derive(Debug, Clone)]
pub(crate) struct Fft {
    n: usize,
    /// `exp(-2 pi i k / n)` for `k < n / 2`, as `(cos, sin)`.
    twiddles: Vec<(f64, f64)>,
    /// The bit-reversal permutation's swaps `(i, j)` with `i < j`.
    swaps: Vec<(usize, usize)>,
}

impl Fft {
    /// Transforms of length `n` (a power of two, at least 1).
    pub(crate) fn new(n: usize) -> Self {
        debug_assert!(n.is_power_of_two());
        let twiddles = (0..n / 2)
            .map(|k| {
                let a = -2.0 * PI * k as f64 / n as f64;
                (a.cos(), a.sin())
            })
            .collect();
        let bits = n.trailing_zeros();
        let mut swaps = Vec::new();
        if n > 1 {
            for i in 0..n {
                let j = i.reverse_bits() >> (usize::BITS - bits);
                if i < j {
                    swaps.push((i, j));
                }
            }
        }
        Self { n, twiddles, swaps }
    }

    /// The length.
    pub(crate) fn len(&self) -> usize {
        self.n
    }

    /// In place: `X_k = sum_j x_j exp(-2 pi i j k / n)` (`inverse = false`) or
    /// `x_j = (1/n) sum_k X_k exp(+2 pi i j k / n)` (`inverse = true`).
    ///
    /// `re` and `im` must both have length `n` (checked by the callers in this module).
    pub(crate) fn run(&self, re: &mut [f64], im: &mut [f64], inverse: bool) {
        let n = self.n;
        debug_assert!(re.len() == n && im.len() == n);
        for &(i, j) in &self.swaps {
            re.swap(i, j);
            im.swap(i, j);
        }
        let sign = if inverse { -1.0 } else { 1.0 };
        let mut half = 1;
        while half < n {
            let stride = n / (2 * half);
            for start in (0..n).step_by(2 * half) {
                for k in 0..half {
                    let (c, s) = self.twiddles[k * stride];
                    let s = sign * s;
                    let (a, b) = (start + k, start + k + half);
                    let (xr, xi) = (re[b], im[b]);
                    let tr = c * xr - s * xi;
                    let ti = c * xi + s * xr;
                    re[b] = re[a] - tr;
                    im[b] = im[a] - ti;
                    re[a] += tr;
                    im[a] += ti;
                }
            }
            half *= 2;
        }
        if inverse {
            let scale = 1.0 / n as f64;
            re.iter_mut().for_each(|v| *v *= scale);
            im.iter_mut().for_each(|v| *v *= scale);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(re: &[f64], im: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let n = re.len();
        let mut out = (vec![0.0; n], vec![0.0; n]);
        for k in 0..n {
            for j in 0..n {
                let a = -2.0 * PI * (j * k % n) as f64 / n as f64;
                let (c, s) = (a.cos(), a.sin());
                out.0[k] += re[j] * c - im[j] * s;
                out.1[k] += re[j] * s + im[j] * c;
            }
        }
        out
    }

    #[test]
    fn fft_matches_naive_dft_and_inverts() {
        for n in [1usize, 2, 4, 8, 64, 256] {
            let re0: Vec<f64> = (0..n).map(|j| ((j * 7 + 3) % 11) as f64 - 5.0).collect();
            let im0: Vec<f64> = (0..n).map(|j| ((j * 5 + 1) % 13) as f64 * 0.3).collect();
            let (er, ei) = naive(&re0, &im0);
            let fft = Fft::new(n);
            assert_eq!(fft.len(), n);
            let (mut re, mut im) = (re0.clone(), im0.clone());
            fft.run(&mut re, &mut im, false);
            let scale = er.iter().map(|v| v.abs()).fold(1.0, f64::max);
            for k in 0..n {
                assert!(
                    (re[k] - er[k]).abs() < 1e-12 * scale * n as f64,
                    "n {n} k {k}"
                );
                assert!(
                    (im[k] - ei[k]).abs() < 1e-12 * scale * n as f64,
                    "n {n} k {k}"
                );
            }
            fft.run(&mut re, &mut im, true);
            for j in 0..n {
                assert!((re[j] - re0[j]).abs() < 1e-12 * scale);
                assert!((im[j] - im0[j]).abs() < 1e-12 * scale);
            }
        }
    }
}
