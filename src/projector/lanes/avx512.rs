//! Eight rays at a time in the lanes of an AVX-512 register: the four-lane kernel of
//! `super::avx2` at twice the width, operation for operation (so the same numbers, bit for bit).
//! A group of eight rays that shares too few bands goes as two groups of four.

use super::{
    scalar_sum, scatter_bands, shared_bands, sum_head, sum_tail, GridFrame, Ray, Scatter, Walk,
};
use crate::projector::siddon::MIN_SEGMENT;
use std::arch::x86_64::*;

/// The lanes' copy of eight walks' constants.
struct Lanes {
    mo: __m512d,
    inv_um: __m512d,
    no: __m512d,
    un: __m512d,
    inv_un: __m512d,
    nm2: __m512d,
    stride: isize,
    band_stride: isize,
    base: isize,
}

/// One band in eight lanes: where the lines leave it, each lane's minor cell and lengths.
struct Band {
    tb: __m512d,
    c: __m256i,
    la: __m512d,
    lb: __m512d,
    /// Pixel of cell 0 of the band (the same in all lanes).
    first: isize,
}

impl Lanes {
    #[target_feature(enable = "avx512f,avx512dq")]
    fn of(w: [&Walk; 8]) -> Self {
        let mut a = [[0.0f64; 8]; 5];
        for (k, w) in w.iter().enumerate() {
            [a[0][k], a[1][k], a[2][k], a[3][k], a[4][k]] = [w.mo, w.inv_um, w.no, w.un, w.inv_un];
        }
        // SAFETY: each row holds eight f64, the size of an __m512d
        let v = a.map(|row| unsafe { _mm512_loadu_pd(row.as_ptr()) });
        Self {
            mo: v[0],
            inv_um: v[1],
            no: v[2],
            un: v[3],
            inv_un: v[4],
            nm2: _mm512_set1_pd((w[0].n_minor - 2) as f64),
            stride: w[0].stride,
            band_stride: w[0].band_stride,
            base: w[0].base,
        }
    }

    /// Band `j` in all eight lanes, the lines entering it at `ta`: the operations of
    /// `super::avx2`'s `Lanes::band` (those of the scalar [`Walk::interior`]), in their order.
    #[target_feature(enable = "avx512f,avx512dq")]
    #[inline]
    fn band(&self, j: isize, ta: __m512d) -> Band {
        let zero = _mm512_setzero_pd();
        let jf = _mm512_set1_pd((j + 1) as f64);
        let tb = _mm512_mul_pd(_mm512_sub_pd(jf, self.mo), self.inv_um);
        // vminpd/vmaxpd return their second operand unless the comparison holds, as at AVX2
        let v = _mm512_add_pd(self.no, _mm512_mul_pd(ta, self.un));
        let v = _mm512_min_pd(_mm512_max_pd(v, zero), self.nm2);
        let c = _mm512_cvttpd_epi32(v);
        let c1 = _mm512_cvtepi32_pd(_mm256_add_epi32(c, _mm256_set1_epi32(1)));
        let ts = _mm512_mul_pd(_mm512_sub_pd(c1, self.no), self.inv_un);
        let split = _mm512_min_pd(_mm512_max_pd(ts, ta), tb);
        let (mut la, mut lb) = (_mm512_sub_pd(split, ta), _mm512_sub_pd(tb, split));
        // merge_slivers where some lane has a sliver (rare): a masked add leaves the other
        // lanes as AVX2's add of 0.0 does (no length is -0.0)
        let least = _mm512_min_pd(la, lb);
        let min_seg = _mm512_set1_pd(MIN_SEGMENT);
        let sliver = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(least, zero)
            & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(least, min_seg);
        if sliver != 0 {
            let m = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(lb, min_seg);
            la = _mm512_mask_add_pd(la, m, la, lb);
            lb = _mm512_mask_mov_pd(lb, m, zero);
            let m = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(la, min_seg);
            lb = _mm512_mask_add_pd(lb, m, lb, la);
            la = _mm512_mask_mov_pd(la, m, zero);
        }
        Band {
            tb,
            c,
            la,
            lb,
            first: self.base + j * self.band_stride,
        }
    }

    /// Each lane's pixel `pa = first + c * stride` (its `pb` is `pa + stride`).
    #[target_feature(enable = "avx512f,avx512dq")]
    #[inline]
    fn pixels(&self, b: &Band) -> __m512i {
        let c = _mm512_cvtepi32_epi64(b.c);
        let step = _mm512_mullo_epi64(c, _mm512_set1_epi64(self.stride as i64));
        _mm512_add_epi64(_mm512_set1_epi64(b.first as i64), step)
    }

    /// `(x[pa], x[pb])` of every lane: along a row (stride +-1) one 16-byte load per lane,
    /// along a column two scalar loads.
    ///
    /// # Safety
    /// Every lane's `pa` and `pb` must index `x` (interior cells do).
    #[target_feature(enable = "avx512f,avx512dq")]
    #[inline]
    unsafe fn fetch(&self, x: &[f64], b: &Band) -> (__m512d, __m512d) {
        // (no closures here: they would not inherit the target features, nor be inlined)
        let p = x.as_ptr();
        let mut q = [0i64; 8];
        if self.stride == 1 || self.stride == -1 {
            // the lower of the two pixels: pa when stride = +1, pb = pa - 1 when -1
            let c = _mm512_cvtepi32_epi64(b.c);
            let first = _mm512_set1_epi64(b.first as i64);
            let lo = if self.stride == 1 {
                _mm512_add_epi64(first, c)
            } else {
                _mm512_sub_epi64(_mm512_sub_epi64(first, c), _mm512_set1_epi64(1))
            };
            _mm512_storeu_si512(q.as_mut_ptr().cast(), lo);
            let even = _mm512_castpd128_pd512(_mm_loadu_pd(p.offset(q[0] as isize)));
            let even = _mm512_insertf64x2::<1>(even, _mm_loadu_pd(p.offset(q[2] as isize)));
            let even = _mm512_insertf64x2::<2>(even, _mm_loadu_pd(p.offset(q[4] as isize)));
            let even = _mm512_insertf64x2::<3>(even, _mm_loadu_pd(p.offset(q[6] as isize)));
            let odd = _mm512_castpd128_pd512(_mm_loadu_pd(p.offset(q[1] as isize)));
            let odd = _mm512_insertf64x2::<1>(odd, _mm_loadu_pd(p.offset(q[3] as isize)));
            let odd = _mm512_insertf64x2::<2>(odd, _mm_loadu_pd(p.offset(q[5] as isize)));
            let odd = _mm512_insertf64x2::<3>(odd, _mm_loadu_pd(p.offset(q[7] as isize)));
            // unpacklo/hi interleave within 128-bit parts: lanes come out as 0, 1, .., 7
            let (low, high) = (_mm512_unpacklo_pd(even, odd), _mm512_unpackhi_pd(even, odd));
            if self.stride == 1 {
                (low, high)
            } else {
                (high, low)
            }
        } else {
            // scalar loads: a vgatherqpd pair took a third of the forward's time here
            _mm512_storeu_si512(q.as_mut_ptr().cast(), self.pixels(b));
            let s = self.stride;
            macro_rules! two {
                ($k:expr, $d:expr) => {
                    _mm_loadh_pd(
                        _mm_load_sd(p.offset(q[$k] as isize + $d)),
                        p.offset(q[$k + 1] as isize + $d),
                    )
                };
            }
            macro_rules! eight {
                ($d:expr) => {{
                    let v = _mm512_castpd128_pd512(two!(0, $d));
                    let v = _mm512_insertf64x2::<1>(v, two!(2, $d));
                    let v = _mm512_insertf64x2::<2>(v, two!(4, $d));
                    _mm512_insertf64x2::<3>(v, two!(6, $d))
                }};
            }
            (eight!(0), eight!(s))
        }
    }
}

/// See `super::forward`.
///
/// # Safety
/// AVX-512 F and DQ and AVX2 must be available and `x` must cover the grid.
#[target_feature(enable = "avx512f,avx512dq")]
pub(super) unsafe fn forward(
    frame: &GridFrame,
    ray: &impl Fn(usize) -> Ray,
    x: &[f64],
    out: &mut [f64],
) {
    let n = out.len();
    let mut groups = out.chunks_exact_mut(8);
    for (g, o) in groups.by_ref().enumerate() {
        let walks: [Option<Walk>; 8] = std::array::from_fn(|k| Walk::new(frame, &ray(8 * g + k)));
        let Some((start, end)) = shared_bands(&walks) else {
            for (o, w) in o.chunks_exact_mut(4).zip(walks.chunks_exact(4)) {
                // SAFETY: AVX2 comes with AVX-512 (the caller's contract); x covers the grid
                unsafe { super::avx2::forward_four(frame, w, x, o) };
            }
            continue;
        };
        let walks = walks.map(|w| w.expect("shared_bands checked every walk"));
        let (mut acc, mut ta) = ([0.0f64; 8], [0.0f64; 8]);
        for k in 0..8 {
            // SAFETY: x covers the grid (the caller's contract)
            (acc[k], ta[k]) = unsafe { sum_head(&walks[k], x, start) };
        }
        let lanes = Lanes::of(walks.each_ref());
        let mut tav = _mm512_loadu_pd(ta.as_ptr());
        let mut accv = _mm512_loadu_pd(acc.as_ptr());
        for j in start..end {
            let b = lanes.band(j, tav);
            // SAFETY: interior cells c and c + 1 lie inside the grid, which x covers
            let (xa, xb) = lanes.fetch(x, &b);
            let sum = _mm512_add_pd(_mm512_mul_pd(xa, b.la), _mm512_mul_pd(xb, b.lb));
            accv = _mm512_add_pd(accv, sum);
            tav = b.tb;
        }
        _mm512_storeu_pd(ta.as_mut_ptr(), tav);
        _mm512_storeu_pd(acc.as_mut_ptr(), accv);
        for k in 0..8 {
            // SAFETY: as above
            o[k] = unsafe { sum_tail(&walks[k], x, end, ta[k], acc[k]) } * frame.h;
        }
    }
    let rest = groups.into_remainder();
    let done = n - rest.len();
    for (j, o) in rest.iter_mut().enumerate() {
        *o = scalar_sum(frame, Walk::new(frame, &ray(done + j)).as_ref(), x);
    }
}

/// See `super::scatter_group`: bands `start..end` (interior in all eight walks, inside every
/// window) in the lanes, the rest of each window the scalar way.
///
/// # Safety
/// AVX-512 F and DQ must be available, `group` must hold eight rays, and every band of every
/// window must lie inside `out`.
#[target_feature(enable = "avx512f,avx512dq")]
pub(super) unsafe fn scatter_group(
    group: &[(Scatter, isize, isize)],
    start: isize,
    end: isize,
    out: &mut [f64],
) {
    for (s, b0, _) in group {
        scatter_bands(&s.walk, s.wh, *b0, start, out);
    }
    let walks: [Walk; 8] = std::array::from_fn(|k| group[k].0.walk);
    let lanes = Lanes::of(walks.each_ref());
    let wh: [f64; 8] = std::array::from_fn(|k| group[k].0.wh);
    let whv = _mm512_loadu_pd(wh.as_ptr());
    let ta: [f64; 8] = std::array::from_fn(|k| walks[k].start_of(start));
    let mut tav = _mm512_loadu_pd(ta.as_ptr());
    let stride = lanes.stride;
    let (mut wa, mut wb, mut pa) = ([0.0f64; 8], [0.0f64; 8], [0i64; 8]);
    for j in start..end {
        let b = lanes.band(j, tav);
        _mm512_storeu_si512(pa.as_mut_ptr().cast(), lanes.pixels(&b));
        _mm512_storeu_pd(wa.as_mut_ptr(), _mm512_mul_pd(whv, b.la));
        _mm512_storeu_pd(wb.as_mut_ptr(), _mm512_mul_pd(whv, b.lb));
        for k in 0..8 {
            let (a, bb) = (pa[k] as isize, pa[k] as isize + stride);
            debug_assert!(a >= 0 && (a as usize) < out.len() && (bb as usize) < out.len());
            // SAFETY: interior cells of bands inside the window lie inside `out`
            *out.get_unchecked_mut(a as usize) += wa[k];
            *out.get_unchecked_mut(bb as usize) += wb[k];
        }
        tav = b.tb;
    }
    for (s, _, b1) in group {
        scatter_bands(&s.walk, s.wh, end, *b1, out);
    }
}
