//! The rays of a view traced several at a time, in the lanes of an AVX2 (four) or AVX-512
//! (eight) register.
//!
//! Neighbouring rays of a fan usually walk the image the same way (same major axis, same
//! directions: the same [`Walk::layout`]) over almost the same bands. Four or eight such rays are
//! traced together over the bands they share: one band per step, each lane doing exactly the
//! scalar interior arithmetic ([`Walk::interior`]: the same operations in the same order, no fused
//! multiply-add), and the two pixel values of each lane fetched together (one 16-byte load along
//! a row, two scalar loads along a column). The bands before and after the shared
//! range go through the scalar code, lane by lane. So every ray sum equals the scalar kernel's
//! bit for bit, whatever the width, and the adjoint (by image strips, `super::strips`) adds to
//! every pixel the same numbers in the same order (the lanes of a band are scattered in ray
//! order; a pixel lies in one band only).
//!
//! The width is the widest the processor has (checked once at run time): eight lanes with
//! AVX-512 (F and DQ), four with AVX2, else the scalar path. The environment variable
//! `TOMOCAL_NO_SIMD` selects the scalar path, `TOMOCAL_NO_AVX512` at most four lanes (for
//! measurements); [`simd_enabled`] and [`simd_lanes`] tell which runs.

use super::derivative::{Jumps, MomentWalk};
use super::siddon::{GridFrame, Walk};
use super::strips::Scatter;
use crate::geometry::Ray;
use std::sync::OnceLock;

#[cfg(target_arch = "x86_64")]
mod avx512;

/// Whether the projectors trace rays in SIMD lanes on this machine (AVX2 found at run time and
/// `TOMOCAL_NO_SIMD` not set). Both paths give bit-identical projections; only the speed
/// differs. The exact Jacobian's kernel uses lanes under the same switch, with its sums
/// regrouped (equal to the scalar ones to rounding).
///
/// # Example
/// ```
/// let on = tomocal::projector::simd_enabled();
/// if std::env::var_os("TOMOCAL_NO_SIMD").is_some() {
///     assert!(!on);
/// } else {
///     #[cfg(target_arch = "x86_64")]
///     assert_eq!(on, std::arch::is_x86_feature_detected!("avx2"));
///     #[cfg(not(target_arch = "x86_64"))]
///     assert!(!on);
/// }
/// ```
pub fn simd_enabled() -> bool {
    Width::best() > Width::Scalar
}

/// How many rays the line-intersection projectors trace at once here: 8 (AVX-512), 4 (AVX2)
/// or 1 (scalar), under the switches `TOMOCAL_NO_SIMD` and `TOMOCAL_NO_AVX512`. Every width
/// gives the same projections bit for bit.
///
/// # Example
/// ```
/// let lanes = tomocal::projector::simd_lanes();
/// assert!([1, 4, 8].contains(&lanes));
/// assert_eq!(lanes > 1, tomocal::projector::simd_enabled());
/// ```
pub fn simd_lanes() -> usize {
    Width::best().lanes()
}

/// How many rays the lanes take at once.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) enum Width {
    Scalar,
    Four,
    Eight,
}

impl Width {
    /// The widest the processor runs, ignoring the switches.
    fn hardware() -> Self {
        static HW: OnceLock<Width> = OnceLock::new();
        *HW.get_or_init(|| {
            if has_avx512() {
                Width::Eight
            } else if has_avx2() {
                Width::Four
            } else {
                Width::Scalar
            }
        })
    }

    /// The width the projectors use: the hardware's, under the environment switches.
    pub(crate) fn best() -> Self {
        static BEST: OnceLock<Width> = OnceLock::new();
        *BEST.get_or_init(|| {
            let cap = if std::env::var_os("TOMOCAL_NO_SIMD").is_some() {
                Width::Scalar
            } else if std::env::var_os("TOMOCAL_NO_AVX512").is_some() {
                Width::Four
            } else {
                Width::Eight
            };
            Width::hardware().min(cap)
        })
    }

    /// Rays per group.
    pub(crate) fn lanes(self) -> usize {
        match self {
            Width::Scalar => 1,
            Width::Four => 4,
            Width::Eight => 8,
        }
    }

    /// Every width this processor runs, narrowest first (the tests compare them).
    #[cfg(test)]
    pub(crate) fn available() -> Vec<Self> {
        [Width::Scalar, Width::Four, Width::Eight]
            .into_iter()
            .filter(|&w| w <= Width::hardware())
            .collect()
    }
}

#[cfg(target_arch = "x86_64")]
fn has_avx2() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
}

#[cfg(not(target_arch = "x86_64"))]
fn has_avx2() -> bool {
    false
}

#[cfg(target_arch = "x86_64")]
fn has_avx512() -> bool {
    has_avx2()
        && std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512dq")
}

#[cfg(not(target_arch = "x86_64"))]
fn has_avx512() -> bool {
    false
}

/// Fewest shared bands for which a group of rays is traced together (below it the lanes' set-up
/// costs more than it saves).
const MIN_SHARED: isize = 4;

/// `out[j] = h * sum_k x[pixel_k] * length_k` along `ray(j)`, for every `j < out.len()`,
/// `width` rays at a time (at most the hardware's).
///
/// # Panics
/// If `x` is shorter than the grid.
pub(crate) fn forward(
    frame: &GridFrame,
    ray: impl Fn(usize) -> Ray,
    x: &[f64],
    out: &mut [f64],
    width: Width,
) {
    assert!(
        x.len() >= frame.nx * frame.ny,
        "image shorter than the grid"
    );
    #[cfg(target_arch = "x86_64")]
    match width.min(Width::hardware()) {
        // SAFETY: AVX-512 F and DQ (with AVX2) were detected at run time; x covers the grid
        // (asserted above).
        Width::Eight => return unsafe { avx512::forward(frame, &ray, x, out) },
        // SAFETY: AVX2 was detected at run time; x covers the grid.
        Width::Four => return unsafe { avx2::forward(frame, &ray, x, out) },
        Width::Scalar => {}
    }
    let _ = width;
    for (j, o) in out.iter_mut().enumerate() {
        *o = scalar_sum(frame, Walk::new(frame, &ray(j)).as_ref(), x);
    }
}

/// `sink(j, [m0, m1])` with the moments of `ray(j)` in image `x` (see `super::derivative`), for
/// every `j < n`, in order: four rays at a time in the lanes over the interior bands they share
/// when `simd` (and AVX2 is on), else one by one. The two ways agree to rounding.
///
/// # Panics
/// If `x` is shorter than the grid.
pub(crate) fn moments(
    frame: &GridFrame,
    ray: impl Fn(usize) -> Ray,
    x: &[f64],
    n: usize,
    simd: bool,
    mut sink: impl FnMut(usize, [f64; 2]),
) {
    assert!(
        x.len() >= frame.nx * frame.ny,
        "image shorter than the grid"
    );
    #[cfg(target_arch = "x86_64")]
    if simd && simd_enabled() {
        // SAFETY: AVX2 was detected at run time; x covers the grid (asserted above).
        unsafe { avx2::moments(frame, &ray, x, n, &mut sink) };
        return;
    }
    let _ = simd;
    for j in 0..n {
        sink(j, scalar_moments(frame, &ray(j), x));
    }
}

/// One ray's moments, the scalar way.
#[inline(always)]
fn scalar_moments(frame: &GridFrame, ray: &Ray, x: &[f64]) -> [f64; 2] {
    match MomentWalk::new(frame, ray) {
        Some(mw) => scalar_walk_moments(&mw, x),
        None => [0.0, 0.0],
    }
}

#[inline(always)]
fn scalar_walk_moments(mw: &MomentWalk, x: &[f64]) -> [f64; 2] {
    let mut jumps = Jumps::default();
    let ta = mw.start(x, &mut jumps);
    mw.rest(x, mw.walk.j0 + 1, ta, jumps)
}

/// A walk's sum over its bands before `start` (the scalar way) and where band `start` begins:
/// what a group's lanes take over.
///
/// # Safety
/// `x` must cover the walk's grid.
#[inline(always)]
unsafe fn sum_head(w: &Walk, x: &[f64], start: isize) -> (f64, f64) {
    let mut a = 0.0;
    let mut emit = |pa: usize, la: f64, pb: usize, lb: f64| {
        // SAFETY: walks emit indices inside the grid, which x covers (the caller's contract)
        a += unsafe { x.get_unchecked(pa) * la + x.get_unchecked(pb) * lb };
    };
    let t = w.general(w.j0, w.t_in, &mut emit);
    let ta = w.interior(w.j0 + 1, start, t, &mut emit);
    (a, ta)
}

/// `acc` plus the walk's sum over its bands from `end` on (entered at `ta`), the scalar way.
///
/// # Safety
/// `x` must cover the walk's grid.
#[inline(always)]
unsafe fn sum_tail(w: &Walk, x: &[f64], end: isize, ta: f64, acc: f64) -> f64 {
    let mut a = acc;
    let mut emit = |pa: usize, la: f64, pb: usize, lb: f64| {
        // SAFETY: as in `sum_head`
        a += unsafe { x.get_unchecked(pa) * la + x.get_unchecked(pb) * lb };
    };
    let t = w.interior(end, w.jl, ta, &mut emit);
    w.tail(w.jl, t, &mut emit);
    a
}

/// One ray's sum, the scalar way (the oracle of the lanes).
#[inline(always)]
fn scalar_sum(frame: &GridFrame, walk: Option<&Walk>, x: &[f64]) -> f64 {
    let mut acc = 0.0;
    if let Some(w) = walk {
        w.walk(|pa, la, pb, lb| {
            // SAFETY: walks only emit indices of cells inside the grid, which x covers (the
            // callers assert it).
            unsafe { acc += x.get_unchecked(pa) * la + x.get_unchecked(pb) * lb }
        });
    }
    acc * frame.h
}

/// Scatters bands `b0..b1` of one walk: `out[pixel] += wh * length`, the scalar way.
///
/// # Safety
/// Every pixel of the walk's bands in `b0..b1` must index `out`.
#[inline(always)]
pub(crate) unsafe fn scatter_bands(walk: &Walk, wh: f64, b0: isize, b1: isize, out: &mut [f64]) {
    walk.walk_bands(b0, b1, |pa, la, pb, lb| {
        debug_assert!(pa < out.len() && pb < out.len());
        // SAFETY: the caller's contract
        unsafe {
            *out.get_unchecked_mut(pa) += wh * la;
            *out.get_unchecked_mut(pb) += wh * lb;
        }
    });
}

/// Scatters consecutive rays of a strip (each with its band window), in their order: eight
/// or four at a time through the lanes over the bands they share (a group of eight that shares
/// too little goes as two fours), else one after another.
///
/// # Safety
/// As [`scatter_bands`] for each ray.
pub(crate) unsafe fn scatter_group(
    group: &[(Scatter, isize, isize)],
    out: &mut [f64],
    width: Width,
) {
    #[cfg(target_arch = "x86_64")]
    match (width.min(Width::hardware()), group.len()) {
        (Width::Eight, 8) => {
            if let Some((start, end)) = shared_window(group) {
                // SAFETY: AVX-512 was detected at run time; the bands lie inside `out` (the
                // caller's contract).
                unsafe { avx512::scatter_group(group, start, end, out) };
            } else {
                for four in group.chunks_exact(4) {
                    // SAFETY: the caller's contract
                    unsafe { scatter_group(four, out, Width::Four) };
                }
            }
            return;
        }
        (Width::Eight | Width::Four, 4) => {
            if let Some((start, end)) = shared_window(group) {
                // SAFETY: AVX2 was detected at run time; the bands lie inside `out` (the caller's
                // contract).
                unsafe { avx2::scatter_group(group, start, end, out) };
                return;
            }
        }
        _ => {}
    }
    let _ = width;
    for (s, b0, b1) in group {
        // SAFETY: the caller's contract
        unsafe { scatter_bands(&s.walk, s.wh, *b0, *b1, out) };
    }
}

/// The interior bands that walks with one layout and one band window share, or `None`.
fn shared_window(group: &[(Scatter, isize, isize)]) -> Option<(isize, isize)> {
    let (first, b0, b1) = (&group[0].0.walk, group[0].1, group[0].2);
    let (mut start, mut end) = (b0, b1);
    for (s, c0, c1) in group {
        let w = &s.walk;
        if !w.has_interior() || w.layout() != first.layout() || (*c0, *c1) != (b0, b1) {
            return None;
        }
        start = start.max(w.j0 + 1);
        end = end.min(w.jl);
    }
    (end - start >= MIN_SHARED).then_some((start, end))
}

/// Walks (four or eight) that can share lanes over bands `start..end`, or `None`.
pub(crate) fn shared_bands(walks: &[Option<Walk>]) -> Option<(isize, isize)> {
    let first = walks.first()?.as_ref()?;
    let (mut start, mut end) = (isize::MIN, isize::MAX);
    for w in walks {
        let w = w.as_ref()?;
        if !w.has_interior() || w.layout() != first.layout() {
            return None;
        }
        start = start.max(w.j0 + 1);
        end = end.min(w.jl);
    }
    (end - start >= MIN_SHARED).then_some((start, end))
}

/// [`shared_bands`] of four walks there are.
#[inline(always)]
fn shared_of(walks: [&Walk; 4]) -> Option<(isize, isize)> {
    let first = walks[0];
    let (mut start, mut end) = (isize::MIN, isize::MAX);
    for w in walks {
        if !w.has_interior() || w.layout() != first.layout() {
            return None;
        }
        start = start.max(w.j0 + 1);
        end = end.min(w.jl);
    }
    (end - start >= MIN_SHARED).then_some((start, end))
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{
        scalar_sum, scalar_walk_moments, scatter_bands, shared_bands, shared_of, GridFrame, Jumps,
        MomentWalk, Ray, Scatter, Walk,
    };
    use crate::projector::siddon::MIN_SEGMENT;
    use std::arch::x86_64::*;

    /// The lanes' copy of four walks' constants.
    struct Lanes {
        mo: __m256d,
        inv_um: __m256d,
        no: __m256d,
        un: __m256d,
        inv_un: __m256d,
        nm2: __m256d,
        stride: isize,
        band_stride: isize,
        base: isize,
    }

    /// One band in four lanes: where the lines leave it, each lane's minor cell and lengths.
    struct Band {
        tb: __m256d,
        c: __m128i,
        la: __m256d,
        lb: __m256d,
        /// Pixel of cell 0 of the band (the same in all lanes).
        first: isize,
    }

    impl Lanes {
        #[target_feature(enable = "avx2")]
        fn of(w: [&Walk; 4]) -> Self {
            let v = |f: fn(&Walk) -> f64| _mm256_setr_pd(f(w[0]), f(w[1]), f(w[2]), f(w[3]));
            Self {
                mo: v(|w| w.mo),
                inv_um: v(|w| w.inv_um),
                no: v(|w| w.no),
                un: v(|w| w.un),
                inv_un: v(|w| w.inv_un),
                nm2: _mm256_set1_pd((w[0].n_minor - 2) as f64),
                stride: w[0].stride,
                band_stride: w[0].band_stride,
                base: w[0].base,
            }
        }

        /// Band `j` in all four lanes, the lines entering it at `ta`. Each operation is the
        /// scalar one of [`Walk::interior`], in its order.
        #[target_feature(enable = "avx2")]
        #[inline]
        fn band(&self, j: isize, ta: __m256d) -> Band {
            let zero = _mm256_setzero_pd();
            let jf = _mm256_set1_pd((j + 1) as f64);
            let tb = _mm256_mul_pd(_mm256_sub_pd(jf, self.mo), self.inv_um);
            // minpd/maxpd return their second operand unless the comparison holds: the same
            // as `fmin(a, b)` / `fmax(a, b)`, NaN included
            let v = _mm256_add_pd(self.no, _mm256_mul_pd(ta, self.un));
            let v = _mm256_min_pd(_mm256_max_pd(v, zero), self.nm2);
            let c = _mm256_cvttpd_epi32(v);
            let c1 = _mm256_cvtepi32_pd(_mm_add_epi32(c, _mm_set1_epi32(1)));
            let ts = _mm256_mul_pd(_mm256_sub_pd(c1, self.no), self.inv_un);
            let split = _mm256_min_pd(_mm256_max_pd(ts, ta), tb);
            let (mut la, mut lb) = (_mm256_sub_pd(split, ta), _mm256_sub_pd(tb, split));
            // merge_slivers where some lane has a sliver, 0 < min(la, lb) < MIN_SEGMENT (rare);
            // a merge of a zero length changes nothing, so the other lanes may take it too
            let least = _mm256_min_pd(la, lb);
            let min_seg = _mm256_set1_pd(MIN_SEGMENT);
            let sliver = _mm256_and_pd(
                _mm256_cmp_pd::<_CMP_GT_OQ>(least, zero),
                _mm256_cmp_pd::<_CMP_LT_OQ>(least, min_seg),
            );
            if _mm256_movemask_pd(sliver) != 0 {
                let m = _mm256_cmp_pd::<_CMP_LT_OQ>(lb, min_seg);
                la = _mm256_add_pd(la, _mm256_and_pd(m, lb));
                lb = _mm256_andnot_pd(m, lb);
                let m = _mm256_cmp_pd::<_CMP_LT_OQ>(la, min_seg);
                lb = _mm256_add_pd(lb, _mm256_and_pd(m, la));
                la = _mm256_andnot_pd(m, la);
            }
            Band {
                tb,
                c,
                la,
                lb,
                first: self.base + j * self.band_stride,
            }
        }

        /// Each lane's pixels `pa = first + c * stride` and `pb = pa + stride`.
        #[target_feature(enable = "avx2")]
        #[inline]
        fn pixels(&self, b: &Band) -> ([i64; 4], [i64; 4]) {
            let mut c = [0i32; 4];
            // SAFETY: c holds four i32, the size of an __m128i
            unsafe { _mm_storeu_si128(c.as_mut_ptr().cast(), b.c) };
            let pa = c.map(|c| (b.first + c as isize * self.stride) as i64);
            (pa, pa.map(|p| p + self.stride as i64))
        }

        /// `(x[pa], x[pb])` of every lane. Along a row (stride +-1) the two pixels are
        /// neighbours in memory: one 16-byte load per lane. Along a column, eight scalar loads.
        ///
        /// # Safety
        /// Every lane's `pa` and `pb` must index `x` (interior cells do).
        #[target_feature(enable = "avx2")]
        #[inline]
        unsafe fn fetch(&self, x: &[f64], b: &Band) -> (__m256d, __m256d) {
            let p = x.as_ptr();
            if self.stride == 1 || self.stride == -1 {
                let mut c = [0i32; 4];
                _mm_storeu_si128(c.as_mut_ptr().cast(), b.c);
                // the lower of the two pixels: pa when stride = +1, pb = pa - 1 when -1
                let lo = if self.stride == 1 {
                    c.map(|c| b.first + c as isize)
                } else {
                    c.map(|c| b.first - c as isize - 1)
                };
                let pair = |k: usize| _mm_loadu_pd(p.offset(lo[k]));
                let v02 = _mm256_insertf128_pd::<1>(_mm256_castpd128_pd256(pair(0)), pair(2));
                let v13 = _mm256_insertf128_pd::<1>(_mm256_castpd128_pd256(pair(1)), pair(3));
                // unpacklo/hi interleave within 128-bit halves: lanes come out as 0, 1, 2, 3
                let (low, high) = (_mm256_unpacklo_pd(v02, v13), _mm256_unpackhi_pd(v02, v13));
                if self.stride == 1 {
                    (low, high)
                } else {
                    (high, low)
                }
            } else {
                // scalar loads beat two vgatherqpd here (the forward about 10% faster at
                // N = 128..512 on the project's AMD EPYC, docs/benchmarks.md)
                let (pa, pb) = self.pixels(b);
                let four = |q: [i64; 4]| {
                    let lo = _mm_loadh_pd(
                        _mm_load_sd(p.offset(q[0] as isize)),
                        p.offset(q[1] as isize),
                    );
                    let hi = _mm_loadh_pd(
                        _mm_load_sd(p.offset(q[2] as isize)),
                        p.offset(q[3] as isize),
                    );
                    _mm256_insertf128_pd::<1>(_mm256_castpd128_pd256(lo), hi)
                };
                (four(pa), four(pb))
            }
        }
    }

    /// See [`super::forward`].
    ///
    /// # Safety
    /// AVX2 must be available and `x` must cover the grid.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn forward(
        frame: &GridFrame,
        ray: &impl Fn(usize) -> Ray,
        x: &[f64],
        out: &mut [f64],
    ) {
        let n = out.len();
        let mut groups = out.chunks_exact_mut(4);
        for (g, o) in groups.by_ref().enumerate() {
            let walks: [Option<Walk>; 4] =
                std::array::from_fn(|k| Walk::new(frame, &ray(4 * g + k)));
            forward_four(frame, &walks, x, o);
        }
        let rest = groups.into_remainder();
        let done = n - rest.len();
        for (j, o) in rest.iter_mut().enumerate() {
            *o = scalar_sum(frame, Walk::new(frame, &ray(done + j)).as_ref(), x);
        }
    }

    /// The sums of four rays' walks into `o`: in the lanes over the bands they share, the
    /// rest the scalar way.
    ///
    /// # Safety
    /// AVX2 must be available and `x` must cover the grid.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn forward_four(
        frame: &GridFrame,
        walks: &[Option<Walk>],
        x: &[f64],
        o: &mut [f64],
    ) {
        let Some((start, end)) = shared_bands(walks) else {
            for (o, w) in o.iter_mut().zip(walks) {
                *o = scalar_sum(frame, w.as_ref(), x);
            }
            return;
        };
        let walks: [Walk; 4] =
            std::array::from_fn(|k| walks[k].expect("shared_bands checked every walk"));
        let (mut acc, mut ta) = ([0.0f64; 4], [0.0f64; 4]);
        for k in 0..4 {
            (acc[k], ta[k]) = super::sum_head(&walks[k], x, start);
        }
        let lanes = Lanes::of(walks.each_ref());
        let mut tav = _mm256_loadu_pd(ta.as_ptr());
        let mut accv = _mm256_loadu_pd(acc.as_ptr());
        for j in start..end {
            let b = lanes.band(j, tav);
            // SAFETY: interior cells c and c + 1 lie inside the grid, which x covers
            let (xa, xb) = lanes.fetch(x, &b);
            let sum = _mm256_add_pd(_mm256_mul_pd(xa, b.la), _mm256_mul_pd(xb, b.lb));
            accv = _mm256_add_pd(accv, sum);
            tav = b.tb;
        }
        _mm256_storeu_pd(ta.as_mut_ptr(), tav);
        _mm256_storeu_pd(acc.as_mut_ptr(), accv);
        for k in 0..4 {
            o[k] = super::sum_tail(&walks[k], x, end, ta[k], acc[k]) * frame.h;
        }
    }

    /// See [`super::moments`]: each group of four rays walks its first bands the scalar way,
    /// the interior bands all four share in the lanes (the scalar [`Jumps::band`] in each lane,
    /// into lane sums added to the scalar ones afterwards), and the rest the scalar way again.
    ///
    /// # Safety
    /// AVX2 must be available and `x` must cover the grid.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn moments(
        frame: &GridFrame,
        ray: &impl Fn(usize) -> Ray,
        x: &[f64],
        n: usize,
        sink: &mut impl FnMut(usize, [f64; 2]),
    ) {
        let zero = _mm256_setzero_pd();
        let mut g0 = 0;
        while g0 + 4 <= n {
            // the four walks in place (no array of options to copy around)
            let mut mws = [MomentWalk::EMPTY; 4];
            let mut hit = [false; 4];
            for k in 0..4 {
                if let Some(m) = MomentWalk::new(frame, &ray(g0 + k)) {
                    (mws[k], hit[k]) = (m, true);
                }
            }
            let shared = if hit == [true; 4] {
                shared_of(mws.each_ref().map(|m| &m.walk))
            } else {
                None
            };
            let Some((start, end)) = shared else {
                for k in 0..4 {
                    let m = if hit[k] {
                        scalar_walk_moments(&mws[k], x)
                    } else {
                        [0.0; 2]
                    };
                    sink(g0 + k, m);
                }
                g0 += 4;
                continue;
            };
            let mut jumps = [Jumps::default(); 4];
            let mut ta = [0.0f64; 4];
            for k in 0..4 {
                let t = mws[k].start(x, &mut jumps[k]);
                ta[k] = mws[k].interior(x, mws[k].walk.j0 + 1, start, t, &mut jumps[k]);
            }
            let lanes = Lanes::of(mws.each_ref().map(|m| &m.walk));
            let mut tav = _mm256_loadu_pd(ta.as_ptr());
            let mut prev =
                _mm256_setr_pd(jumps[0].prev, jumps[1].prev, jumps[2].prev, jumps[3].prev);
            // [Σ Δ, Σ Δ t] of the band boundaries and of the minor lines, per lane
            let (mut a0, mut a1, mut b0, mut b1) = (zero, zero, zero, zero);
            let one = _mm_set1_epi32(1);
            for j in start..end {
                // MomentWalk::interior lane by lane (its operations, in its order)
                let jf = _mm256_set1_pd((j + 1) as f64);
                let tb = _mm256_mul_pd(_mm256_sub_pd(jf, lanes.mo), lanes.inv_um);
                let v = _mm256_add_pd(lanes.no, _mm256_mul_pd(tav, lanes.un));
                let v = _mm256_min_pd(_mm256_max_pd(v, zero), lanes.nm2);
                let c = _mm256_cvttpd_epi32(v);
                let c1 = _mm256_cvtepi32_pd(_mm_add_epi32(c, one));
                let ts = _mm256_mul_pd(_mm256_sub_pd(c1, lanes.no), lanes.inv_un);
                let in_a = _mm256_cmp_pd::<_CMP_GT_OQ>(ts, tav);
                let in_b = _mm256_cmp_pd::<_CMP_NGE_UQ>(ts, tb);
                let b = Band {
                    tb,
                    c,
                    la: zero,
                    lb: zero,
                    first: lanes.base + j * lanes.band_stride,
                };
                // SAFETY: interior cells c and c + 1 lie inside the grid, which x covers
                let (xa, xb) = lanes.fetch(x, &b);
                // Jumps::step, lane by lane
                let first = _mm256_blendv_pd(xb, xa, in_a);
                let d = _mm256_sub_pd(first, prev);
                a0 = _mm256_add_pd(a0, d);
                a1 = _mm256_add_pd(a1, _mm256_mul_pd(d, tav));
                let dm = _mm256_and_pd(_mm256_and_pd(in_a, in_b), _mm256_sub_pd(xb, xa));
                b0 = _mm256_add_pd(b0, dm);
                b1 = _mm256_add_pd(b1, _mm256_mul_pd(dm, ts));
                prev = _mm256_blendv_pd(xa, xb, in_b);
                tav = tb;
            }
            let lane = |v: __m256d| {
                let mut a = [0.0f64; 4];
                _mm256_storeu_pd(a.as_mut_ptr(), v);
                a
            };
            let (a0, a1, b0, b1, prev) = (lane(a0), lane(a1), lane(b0), lane(b1), lane(prev));
            _mm256_storeu_pd(ta.as_mut_ptr(), tav);
            for k in 0..4 {
                let mut jk = jumps[k];
                jk.major[0] += a0[k];
                jk.major[1] += a1[k];
                jk.minor[0] += b0[k];
                jk.minor[1] += b1[k];
                jk.prev = prev[k];
                sink(g0 + k, mws[k].rest(x, end, ta[k], jk));
            }
            g0 += 4;
        }
        for j in g0..n {
            sink(j, super::scalar_moments(frame, &ray(j), x));
        }
    }

    /// See [`super::scatter_group`]: bands `start..end` (interior in every walk, inside every
    /// window) in the lanes, the rest of each window the scalar way.
    ///
    /// # Safety
    /// AVX2 must be available and every band of every window must lie inside `out`.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn scatter_group(
        group: &[(Scatter, isize, isize)],
        start: isize,
        end: isize,
        out: &mut [f64],
    ) {
        for (s, b0, _) in group {
            scatter_bands(&s.walk, s.wh, *b0, start, out);
        }
        let walks: [Walk; 4] = std::array::from_fn(|k| group[k].0.walk);
        let lanes = Lanes::of(walks.each_ref());
        let whv = _mm256_setr_pd(group[0].0.wh, group[1].0.wh, group[2].0.wh, group[3].0.wh);
        let ta: [f64; 4] = std::array::from_fn(|k| walks[k].start_of(start));
        let mut tav = _mm256_loadu_pd(ta.as_ptr());
        let (mut wa, mut wb) = ([0.0f64; 4], [0.0f64; 4]);
        for j in start..end {
            let b = lanes.band(j, tav);
            let (pa, pb) = lanes.pixels(&b);
            _mm256_storeu_pd(wa.as_mut_ptr(), _mm256_mul_pd(whv, b.la));
            _mm256_storeu_pd(wb.as_mut_ptr(), _mm256_mul_pd(whv, b.lb));
            for k in 0..4 {
                debug_assert!(pa[k] >= 0 && (pb[k] as usize) < out.len());
                // SAFETY: interior cells of bands inside the window lie inside `out`
                *out.get_unchecked_mut(pa[k] as usize) += wa[k];
                *out.get_unchecked_mut(pb[k] as usize) += wb[k];
            }
            tav = b.tb;
        }
        for (s, _, b1) in group {
            scatter_bands(&s.walk, s.wh, end, *b1, out);
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::geometry::ImageGrid;
    use rand::{Rng, SeedableRng};

    /// Fans of `n_rays` rays from random sources (near and far, any angle, some views exactly
    /// on the axes), on grids of odd and even, square and oblong shapes.
    pub(crate) fn fans(seed: u64) -> Vec<(GridFrame, Vec<Ray>)> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut out = Vec::new();
        for (nx, ny) in [(2, 2), (3, 7), (16, 16), (33, 20), (64, 64), (128, 97)] {
            let grid = ImageGrid::new(nx, ny, 0.7).unwrap();
            let r_image = 0.5 * 0.7 * ((nx * nx + ny * ny) as f64).sqrt();
            for v in 0..12 {
                let angle = if v % 4 == 0 {
                    std::f64::consts::FRAC_PI_2 * (v / 4) as f64
                } else {
                    rng.random_range(0.0..std::f64::consts::TAU)
                };
                let dist = r_image * rng.random_range(1.05..4.0);
                let src = [dist * angle.cos(), dist * angle.sin()];
                let half = (r_image / dist).asin() * rng.random_range(0.8..1.3);
                let n_rays = rng.random_range(1..3 * nx.max(ny));
                let rays = (0..n_rays)
                    .map(|j| {
                        let a = angle + std::f64::consts::PI - half
                            + 2.0 * half * (j as f64 + 0.5) / n_rays as f64;
                        Ray {
                            origin: src,
                            direction: [a.cos(), a.sin()],
                        }
                    })
                    .collect();
                out.push((GridFrame::new(&grid), rays));
            }
        }
        out
    }

    #[test]
    fn lanes_equal_the_scalar_kernel_bit_for_bit() {
        if !simd_enabled() {
            eprintln!("no AVX2 here (or TOMOCAL_NO_SIMD set): both paths are scalar");
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (mut grouped, mut grouped8) = (0, 0);
        for (frame, rays) in fans(11) {
            let n_pix = frame.nx * frame.ny;
            let x: Vec<f64> = (0..n_pix).map(|_| rng.random_range(-1.0..2.0)).collect();
            let ray = |j: usize| rays[j];
            let mut slow = vec![0.0; rays.len()];
            forward(&frame, ray, &x, &mut slow, Width::Scalar);
            for width in Width::available() {
                let mut fast = vec![0.0; rays.len()];
                forward(&frame, ray, &x, &mut fast, width);
                for (j, (a, b)) in fast.iter().zip(&slow).enumerate() {
                    assert_eq!(a.to_bits(), b.to_bits(), "ray {j}, {width:?}: {a} vs {b}");
                }
            }
            let walks: Vec<_> = rays.iter().map(|r| Walk::new(&frame, r)).collect();
            for (lanes, count) in [(4, &mut grouped), (8, &mut grouped8)] {
                *count += walks
                    .chunks_exact(lanes)
                    .filter(|w| shared_bands(w).is_some())
                    .count();
            }
        }
        // the test means something only if many groups took the lanes
        assert!(grouped > 500, "only {grouped} groups of four shared bands");
        assert!(
            grouped8 > 200,
            "only {grouped8} groups of eight shared bands"
        );
    }

    #[test]
    fn lanes_agree_with_the_exact_oracle_on_a_constant_image() {
        // a constant image's ray sum is the chord through the image box, computed directly
        for (frame, rays) in fans(5) {
            let x = vec![1.0; frame.nx * frame.ny];
            let mut out = vec![0.0; rays.len()];
            forward(&frame, |j| rays[j], &x, &mut out, Width::best());
            let (w, h) = (frame.nx as f64 * frame.h, frame.ny as f64 * frame.h);
            for (r, &got) in rays.iter().zip(&out) {
                let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
                for (o, d, half) in [
                    (r.origin[0], r.direction[0], w / 2.0),
                    (r.origin[1], r.direction[1], h / 2.0),
                ] {
                    if d != 0.0 {
                        let (a, b) = ((-half - o) / d, (half - o) / d);
                        lo = lo.max(a.min(b));
                        hi = hi.min(a.max(b));
                    }
                }
                let chord = (hi - lo).max(0.0);
                assert!(
                    (got - chord).abs() < 1e-9 * chord.max(1.0),
                    "{got} vs {chord}"
                );
            }
        }
    }
}
