//! The exact ray kernel: lengths of a line inside each pixel, by incremental grid traversal.
//!
//! The line is walked from where it enters the image box to where it leaves it, one band of
//! pixels at a time along its major axis (rows for steep lines, columns for flat ones): within a
//! band it meets at most two pixels, and the split point is one grid-line crossing. This is the
//! exact Siddon (1985) line-intersection model computed incrementally, without building or
//! sorting a list of crossings, and without data-dependent branches in the inner loop. Every
//! crossing parameter is computed from its grid-line index (`(k - x0) / u`), so there is no drift
//! along long rays.
//!
//! Ties and degenerate rays follow one documented rule: pixels are half-open, `[k, k+1)` in both
//! axes (in pixel units from the bottom-left corner). A ray lying exactly on a grid line therefore
//! belongs to the pixels on its right (vertical line) or above it (horizontal line); a ray on the
//! right or top edge of the image misses it. Pieces shorter than [`MIN_SEGMENT`] pixel widths
//! (rounding noise at corner crossings) are merged into the next pixel's piece, so the sum of a
//! ray's weights is always its chord through the image, and no explicit zero is ever stored.
//!
//! # Example
//! The half-open rule, seen through a projector: the vertical central ray of a view at 0
//! degrees runs along the grid line `x = 0` of an 8 x 8 image, between columns 3 and 4.
//! ```
//! use tomocal::geometry::{Detector, ImageGrid, ViewParams};
//! use tomocal::projector::ViewProjector;
//! let grid = ImageGrid::square(8)?;
//! let vp = ViewProjector::new(grid, Detector::arc(1, 0.5)?)?;
//! let column = |c: usize| -> Vec<f64> {
//!     (0..64).map(|i| if i % 8 == c { 1.0 } else { 0.0 }).collect()
//! };
//! let mut out = [0.0];
//! let view = ViewParams::from_degrees(0.0, 40.0);
//! // it belongs to the pixels on its right, column 4, over the whole height ...
//! vp.forward_view(&view, &column(4), &mut out)?;
//! assert_eq!(out[0], 8.0);
//! // ... and not to column 3
//! vp.forward_view(&view, &column(3), &mut out)?;
//! assert_eq!(out[0], 0.0);
//! # Ok::<(), tomocal::Error>(())
//! ```

use crate::geometry::{ImageGrid, Ray};

/// Pieces shorter than this (in pixel widths) are merged into the next piece (AIR Tools drops
/// crossing points closer than `1e-10` for the same reason).
///
/// # Example
/// ```
/// use tomocal::geometry::{Detector, FanBeam, ImageGrid};
/// use tomocal::projector::{siddon::MIN_SEGMENT, SparseProjector};
/// use tomocal::Par;
/// // the central ray of a view at 45 degrees runs through the pixel corners of the diagonal;
/// // rounding leaves slivers in the neighbouring pixels, which are merged away
/// let grid = ImageGrid::square(8)?;
/// let scan = FanBeam::from_degrees(&[45.0], 40.0, Detector::arc(1, 0.5)?)?;
/// let a = SparseProjector::build(grid, &scan, Par::Seq)?;
/// let row = a.matrix().outer_view(0).unwrap();
/// assert_eq!(row.nnz(), 8); // the 8 diagonal pixels, each crossed over sqrt(2)
/// assert!(row.data().iter().all(|&w| w >= MIN_SEGMENT && (w - 2f64.sqrt()).abs() < 1e-9));
/// assert!((row.data().iter().sum::<f64>() - 8.0 * 2f64.sqrt()).abs() < 1e-12);
/// # Ok::<(), tomocal::Error>(())
/// ```
pub const MIN_SEGMENT: f64 = 1e-10;

/// The image grid in the form the kernel needs.
#[derive(Debug, Clone, Copy)]
pub(crate) struct GridFrame {
    pub nx: usize,
    pub ny: usize,
    pub h: f64,
    pub inv_h: f64,
    pub x_left: f64,
    pub y_bottom: f64,
}

impl GridFrame {
    pub fn new(grid: &ImageGrid) -> Self {
        let h = grid.pixel_size();
        Self {
            nx: grid.nx(),
            ny: grid.ny(),
            h,
            inv_h: 1.0 / h,
            x_left: -grid.width() / 2.0,
            y_bottom: -grid.height() / 2.0,
        }
    }
}

// Plain comparisons compile to single min/max instructions; `f64::min`/`max` add NaN handling
// that costs several instructions each in the hot loop (inputs here are never NaN).
#[inline(always)]
fn fmin(a: f64, b: f64) -> f64 {
    if a < b {
        a
    } else {
        b
    }
}

#[inline(always)]
fn fmax(a: f64, b: f64) -> f64 {
    if a > b {
        a
    } else {
        b
    }
}

/// `0 < len < MIN_SEGMENT` for a length `len >= +0.0`, in one integer comparison (the bits of
/// non-negative floats are ordered like the floats; `+0.0 - 1` wraps to the largest value).
#[inline(always)]
fn is_sliver(len: f64) -> bool {
    debug_assert!(len >= 0.0 && len.is_sign_positive());
    len.to_bits().wrapping_sub(1) < MIN_SEGMENT.to_bits() - 1
}

/// Merges a sliver of either piece of a band into the other piece.
#[inline(always)]
fn merge_slivers(la: &mut f64, lb: &mut f64) {
    if *lb < MIN_SEGMENT {
        *la += *lb;
        *lb = 0.0;
    }
    if *la < MIN_SEGMENT {
        *lb += *la;
        *la = 0.0;
    }
}

/// Entry and exit parameters of the line through the box `[0, nx) x [0, ny)` (pixel units),
/// or `None` when it misses. Axis-parallel lines use the half-open rule.
#[inline(always)]
fn clip(xo: f64, yo: f64, ux: f64, uy: f64, nx: f64, ny: f64) -> Option<(f64, f64)> {
    let mut t_in = f64::NEG_INFINITY;
    let mut t_out = f64::INFINITY;
    if ux != 0.0 {
        let inv = 1.0 / ux;
        let (a, b) = (-xo * inv, (nx - xo) * inv);
        t_in = a.min(b);
        t_out = a.max(b);
    } else if !(0.0..nx).contains(&xo) {
        return None;
    }
    if uy != 0.0 {
        let inv = 1.0 / uy;
        let (a, b) = (-yo * inv, (ny - yo) * inv);
        t_in = t_in.max(a.min(b));
        t_out = t_out.min(a.max(b));
    } else if !(0.0..ny).contains(&yo) {
        return None;
    }
    (t_out - t_in > MIN_SEGMENT).then_some((t_in, t_out))
}

/// A line in mirrored pixel coordinates, ready to be walked band by band (see [`trace_bands`]).
///
/// Both coordinates grow along the walk (mirrored axes run their cells backwards), so one loop
/// serves all directions. Rays whose walks have the same [`Walk::layout`] map band and cell
/// indices to the same pixels, which is what lets [`super::lanes`] trace four of them at once.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Walk {
    /// Major- and minor-axis coordinates of the ray origin (both grow along the ray).
    pub mo: f64,
    pub inv_um: f64,
    pub no: f64,
    pub un: f64,
    pub inv_un: f64,
    pub t_in: f64,
    pub t_out: f64,
    pub n_minor: isize,
    /// Pixel of (band j, minor cell c) is `base + j * band_stride + c * stride`.
    pub base: isize,
    pub band_stride: isize,
    pub stride: isize,
    /// Bands `j0..j1` meet the line; `j0 + 1..jl` are interior (see [`Walk::has_interior`]).
    pub j0: isize,
    pub j1: isize,
    pub jl: isize,
    /// Whether bands are rows (a steep line) rather than columns.
    pub rows_major: bool,
}

impl Walk {
    /// The walk of `ray` across `frame`, or `None` when the line misses the image.
    #[inline(always)]
    pub fn new(frame: &GridFrame, ray: &Ray) -> Option<Self> {
        let xo = (ray.origin[0] - frame.x_left) * frame.inv_h;
        let yo = (ray.origin[1] - frame.y_bottom) * frame.inv_h;
        // -0.0 would flip the sign tests below; axis-parallel components are +0.0 from here on
        let [ux, uy] = ray.direction.map(|u| if u == 0.0 { 0.0 } else { u });
        let (nx, ny) = (frame.nx as isize, frame.ny as isize);
        let (t_in, t_out) = clip(xo, yo, ux, uy, nx as f64, ny as f64)?;
        // Major axis: rows (y) for steep lines, columns (x) otherwise.
        let rows_major = Self::is_steep(ray);
        let (mut mo, mut um, n_major, mut no, mut un, n_minor) = if rows_major {
            (yo, uy, ny, xo, ux, nx)
        } else {
            (xo, ux, nx, yo, uy, ny)
        };
        let (mut band_stride, mut stride) = if rows_major { (-nx, 1) } else { (1, -nx) };
        let mut base = (ny - 1) * nx;
        // Mirror axes so that both coordinates grow along the ray. A mirrored axis runs its
        // cells backwards (negated stride, base at its far end).
        if um < 0.0 {
            base += (n_major - 1) * band_stride;
            band_stride = -band_stride;
            mo = n_major as f64 - mo;
            um = -um;
        }
        if un < 0.0 {
            base += (n_minor - 1) * stride;
            stride = -stride;
            no = n_minor as f64 - no;
            un = -un;
        }
        let inv_um = 1.0 / um;
        let inv_un = 1.0 / un; // +inf for lines parallel to the major axis: they never cross
        let j0 = ((mo + t_in * um).floor() as isize).clamp(0, n_major - 1);
        let j1 = ((mo + t_out * um).ceil() as isize).clamp(j0, n_major);
        // Interior bands j0 + 1 .. jl end on a band boundary no later than t_out (checked in
        // floating point, so `fmin(tb, t_out) == tb` there exactly) and are about 1/um >= 1 long.
        let mut jl = j1 - 1;
        while jl > j0 + 1 && (jl as f64 - mo) * inv_um > t_out {
            jl -= 1;
        }
        Some(Self {
            mo,
            inv_um,
            no,
            un,
            inv_un,
            t_in,
            t_out,
            n_minor,
            base,
            band_stride,
            stride,
            j0,
            j1,
            jl,
            rows_major,
        })
    }

    /// Whether bands `j0 + 1..jl` take the interior loop (otherwise every band is general).
    #[inline(always)]
    pub fn has_interior(&self) -> bool {
        self.n_minor >= 2 && self.jl > self.j0 + 1
    }

    /// What decides the pixel of (band, cell): walks with equal layouts share it.
    #[inline(always)]
    pub fn layout(&self) -> [isize; 4] {
        [self.base, self.band_stride, self.stride, self.n_minor]
    }

    /// Walks the whole line: `emit(pixel_a, len_a, pixel_b, len_b)` once per band, in band order.
    #[inline(always)]
    pub fn walk(&self, mut emit: impl FnMut(usize, f64, usize, f64)) {
        if !self.has_interior() {
            let mut ta = self.t_in;
            for j in self.j0..self.j1 {
                ta = self.general(j, ta, &mut emit);
            }
            return;
        }
        let ta = self.general(self.j0, self.t_in, &mut emit);
        let ta = self.interior(self.j0 + 1, self.jl, ta, &mut emit);
        self.tail(self.jl, ta, &mut emit);
    }

    /// Whether the walk of `ray` has rows as bands ([`Walk::rows_major`]), from its slope alone.
    #[inline(always)]
    pub fn is_steep(ray: &Ray) -> bool {
        ray.direction[1].abs() >= ray.direction[0].abs()
    }

    /// A walk of no bands (a placeholder).
    pub const EMPTY: Self = Self {
        mo: 0.0,
        inv_um: 0.0,
        no: 0.0,
        un: 0.0,
        inv_un: 0.0,
        t_in: 0.0,
        t_out: 0.0,
        n_minor: 0,
        base: 0,
        band_stride: 0,
        stride: 0,
        j0: 0,
        j1: 0,
        jl: 0,
        rows_major: true,
    };

    /// Where the line enters band `j` (`j0 <= j < j1`): the value the walk carries into it.
    /// Interior bands start on their boundary (`<= t_out`), later ones at `min(boundary, t_out)`.
    #[inline(always)]
    pub fn start_of(&self, j: isize) -> f64 {
        if j <= self.j0 {
            self.t_in
        } else {
            fmin((j as f64 - self.mo) * self.inv_um, self.t_out)
        }
    }

    /// Bands `b0..b1` of the walk (clipped to `j0..j1`): exactly the calls of [`Walk::walk`]
    /// for those bands, so walks cut at any bands give the same pieces.
    #[inline(always)]
    pub fn walk_bands(&self, b0: isize, b1: isize, mut emit: impl FnMut(usize, f64, usize, f64)) {
        let (lo, hi) = (b0.max(self.j0), b1.min(self.j1));
        if lo >= hi {
            return;
        }
        let mut ta = self.start_of(lo);
        let mut j = lo;
        if self.has_interior() {
            if j == self.j0 {
                ta = self.general(j, ta, &mut emit);
                j += 1;
            }
            let to = hi.min(self.jl);
            if j < to {
                ta = self.interior(j, to, ta, &mut emit);
                j = to;
            }
        }
        for j in j..hi {
            ta = self.general(j, ta, &mut emit);
        }
    }

    /// The bands of this walk that lie in rows `r0..r1` of its buffer (`width` pixels a row;
    /// bands must be rows: steep walks in the image, flat ones after [`Walk::transposed`]),
    /// not clipped to the walk's own bands.
    #[inline(always)]
    pub fn bands_in_rows(&self, width: usize, r0: usize, r1: usize) -> (isize, isize) {
        let row0 = self.base.div_euclid(width as isize);
        let (r0, r1) = (r0 as isize, r1 as isize);
        if self.band_stride > 0 {
            (r0 - row0, r1 - row0)
        } else {
            (row0 - r1 + 1, row0 - r0 + 1)
        }
    }

    /// A flat walk (bands are columns) indexed in the transposed image, where pixel
    /// `(row, column)` of the `nx x ny` image sits at `column * ny + row`: there its bands are
    /// rows. Only the pixel indices change, not the lengths.
    pub fn transposed(&self, nx: usize, ny: usize) -> Self {
        debug_assert!(!self.rows_major);
        let (nx, ny) = (nx as isize, ny as isize);
        let (row0, col0) = (self.base / nx, self.base % nx);
        Self {
            base: col0 * ny + row0,
            band_stride: self.band_stride * ny,
            stride: self.stride / nx,
            ..*self
        }
    }

    /// Bands `from..j1` (the general ones at the end): the last part of [`Walk::walk`].
    #[inline(always)]
    pub fn tail(&self, from: isize, mut ta: f64, emit: &mut impl FnMut(usize, f64, usize, f64)) {
        for j in from..self.j1 {
            ta = self.general(j, ta, emit);
        }
    }

    /// Band `j`, clipped to `[ta, min(band end, t_out)]`; returns where the next band starts.
    #[inline(always)]
    pub fn general(&self, j: isize, ta: f64, emit: &mut impl FnMut(usize, f64, usize, f64)) -> f64 {
        self.general_at(j, ta, &mut |pa, la, pb, lb, _| emit(pa, la, pb, lb))
    }

    /// [`Walk::general`], telling `emit` also where the band's first piece starts
    /// (`emit(pixel_a, len_a, pixel_b, len_b, t_a)`; the split is at `t_a + len_a`).
    #[inline(always)]
    pub fn general_at(
        &self,
        j: isize,
        ta: f64,
        emit: &mut impl FnMut(usize, f64, usize, f64, f64),
    ) -> f64 {
        let tb = fmin((j as f64 + 1.0 - self.mo) * self.inv_um, self.t_out);
        if tb - ta > MIN_SEGMENT {
            // truncation is floor for the non-negative coordinate; clamp against rounding
            let c = (fmax(self.no + ta * self.un, 0.0) as isize).min(self.n_minor - 1);
            // the line leaves cell c at ts (if inside this band) and continues in c + 1
            let ts = (c as f64 + 1.0 - self.no) * self.inv_un;
            let split = fmin(fmax(ts, ta), tb);
            let (mut la, mut lb) = (split - ta, tb - split);
            merge_slivers(&mut la, &mut lb);
            debug_assert!(j >= 0 && (0..self.n_minor).contains(&c));
            let pa = self.base + j * self.band_stride + c * self.stride;
            let pb = if c + 1 < self.n_minor {
                pa + self.stride
            } else {
                pa
            };
            emit(pa as usize, la, pb as usize, lb, ta);
        }
        tb
    }

    /// Interior bands `from..to` (within `j0 + 1..jl`), the line entering band `from` at `ta`;
    /// returns where band `to` starts. Each band's minor cell comes from the line's minor
    /// coordinate at the band's start (no loop-carried dependency between bands), so a walk can
    /// be split into pieces anywhere and give the same numbers.
    #[inline(always)]
    pub fn interior(
        &self,
        from: isize,
        to: isize,
        mut ta: f64,
        emit: &mut impl FnMut(usize, f64, usize, f64),
    ) -> f64 {
        let Self {
            mo,
            inv_um,
            no,
            un,
            inv_un,
            band_stride,
            stride,
            ..
        } = *self;
        let nm2 = (self.n_minor - 2) as f64;
        let mut jf = from as f64; // j as a float, exact
        let mut band = self.base + from * band_stride;
        for _ in from..to {
            jf += 1.0;
            let tb = (jf - mo) * inv_um;
            // Minor cell at the band start, clamped to 0..=n_minor - 2 so that both c and c + 1
            // are cells. When the line is really in cell n_minor - 1, ts <= ta and the whole band
            // goes to c + 1; the clamp at 0 only absorbs rounding below the image's edge.
            let v = fmin(fmax(no + ta * un, 0.0), nm2);
            // SAFETY: `fmax(.., 0.0)` maps NaN to 0.0 and the value is clamped to
            // [0, n_minor - 2], so it is finite and representable as an isize.
            let c: isize = unsafe { v.to_int_unchecked() };
            let ts = ((c + 1) as f64 - no) * inv_un;
            // NaN (0 * inf, a parallel line on a cell edge) fails both comparisons: split = ta.
            let split = fmin(fmax(ts, ta), tb);
            let (mut la, mut lb) = (split - ta, tb - split);
            // The merges of `general`. Whether a band crosses a minor grid line (one length
            // exactly 0 or not) is a coin flip that a branch on `< MIN_SEGMENT` would
            // mispredict, and a zero length needs no merge (adding 0.0 changes nothing), so only
            // a true sliver, 0 < min(la, lb) < MIN_SEGMENT, takes the (rare, well-predicted)
            // branch.
            if is_sliver(fmin(la, lb)) {
                merge_slivers(&mut la, &mut lb);
            }
            let pa = band + c * stride;
            debug_assert!((0..self.n_minor - 1).contains(&c));
            debug_assert!(pa >= 0 && pa + stride >= 0);
            emit(pa as usize, la, (pa + stride) as usize, lb);
            ta = tb;
            band += band_stride;
        }
        ta
    }
}

/// Walks the line `ray` band by band along its major axis and calls
/// `emit(pixel_a, len_a, pixel_b, len_b)` once per band.
///
/// Because the major-axis component of the direction is at least `1/sqrt(2)`, the line meets at
/// most two pixels of a band: `a` (minor index `c`) and `b` (index `c + 1`). Either length may be
/// zero (then its pixel index is clamped into the image and must not matter). Lengths are in pixel
/// widths; slivers below [`MIN_SEGMENT`] are merged into the other pixel of the band. This layout
/// has no data-dependent branch in the loop, which is what makes the kernel fast.
///
/// The first band and the last one or two (which may be clipped by the image box) take the
/// general path; the interior bands, whose ends are both band boundaries, take a leaner loop with
/// the same arithmetic.
#[inline(always)]
pub(crate) fn trace_bands(frame: &GridFrame, ray: &Ray, emit: impl FnMut(usize, f64, usize, f64)) {
    if let Some(walk) = Walk::new(frame, ray) {
        walk.walk(emit);
    }
}

/// Calls `emit(pixel, length)` for each pixel the line `ray` crosses with a nonzero length.
///
/// `length` is in **pixel widths** (multiply by the pixel size for world units); `pixel` is the
/// row-major index (row 0 at the top). The direction must be a unit vector. Pixels come band by
/// band along the major axis, not necessarily in the order the ray visits them.
#[inline]
pub(crate) fn trace(frame: &GridFrame, ray: &Ray, mut emit: impl FnMut(usize, f64)) {
    trace_bands(frame, ray, |pa, la, pb, lb| {
        if la > 0.0 {
            emit(pa, la);
        }
        if lb > 0.0 {
            emit(pb, lb);
        }
    });
}

/// `sum_k x[pixel_k] * length_k` along `ray`, in world units: one ray at a time, the oracle of
/// the projectors' lanes (`super::lanes`).
///
/// # Panics
/// If `x` is shorter than the grid.
#[cfg(test)]
pub(crate) fn ray_sum(frame: &GridFrame, ray: &Ray, x: &[f64]) -> f64 {
    assert!(
        x.len() >= frame.nx * frame.ny,
        "image shorter than the grid"
    );
    let mut acc = 0.0;
    trace_bands(frame, ray, |pa, la, pb, lb| {
        // SAFETY: trace_bands only emits indices of cells inside the nx x ny grid (band and
        // cell indices are clamped to the grid), and x covers the grid (asserted above).
        unsafe { acc += x.get_unchecked(pa) * la + x.get_unchecked(pb) * lb }
    });
    acc * frame.h
}

#[cfg(test)]
mod tests {
    use super::*;

    fn segments(grid: &ImageGrid, origin: [f64; 2], dir: [f64; 2]) -> Vec<(usize, f64)> {
        let n = dir[0].hypot(dir[1]);
        let ray = Ray {
            origin,
            direction: [dir[0] / n, dir[1] / n],
        };
        let mut v = Vec::new();
        trace(&GridFrame::new(grid), &ray, |p, l| v.push((p, l)));
        v.sort_by_key(|p| p.0);
        v
    }

    #[test]
    fn horizontal_ray_through_middle_row() {
        let g = ImageGrid::square(4).unwrap();
        // y = 0.5 runs through row 1 (rows 0..3 from the top cover y in [2,1], [1,0], ...)
        let s = segments(&g, [-10.0, 0.5], [1.0, 0.0]);
        assert_eq!(s, vec![(4, 1.0), (5, 1.0), (6, 1.0), (7, 1.0)]);
        // reversed direction visits the same pixels backwards
        let s = segments(&g, [10.0, 0.5], [-1.0, 0.0]);
        assert_eq!(s, vec![(4, 1.0), (5, 1.0), (6, 1.0), (7, 1.0)]);
    }

    #[test]
    fn ray_on_grid_line_takes_pixels_above_or_right() {
        let g = ImageGrid::square(4).unwrap();
        // y = 0 is the line between rows 1 and 2: half-open rule gives row 1 (above)
        let s = segments(&g, [-10.0, 0.0], [1.0, 0.0]);
        assert_eq!(s.iter().map(|p| p.0).collect::<Vec<_>>(), [4, 5, 6, 7]);
        // x = -1 is the line between columns 0 and 1: column 1 (right)
        let s = segments(&g, [-1.0, 10.0], [0.0, -1.0]);
        assert_eq!(s.iter().map(|p| p.0).collect::<Vec<_>>(), [1, 5, 9, 13]);
        // the top edge y = 2 is outside (half-open), the bottom edge y = -2 inside
        assert!(segments(&g, [-10.0, 2.0], [1.0, 0.0]).is_empty());
        assert_eq!(segments(&g, [-10.0, -2.0], [1.0, 0.0]).len(), 4);
    }

    #[test]
    fn diagonal_through_corners_has_no_slivers() {
        let g = ImageGrid::square(4).unwrap();
        let s = segments(&g, [-3.0, -3.0], [1.0, 1.0]);
        let r2 = std::f64::consts::SQRT_2;
        assert_eq!(s.len(), 4);
        for (k, &(p, l)) in s.iter().rev().enumerate() {
            // bottom-left to top-right: rows 3,2,1,0 and columns 0,1,2,3
            assert_eq!(p, (3 - k) * 4 + k);
            assert!((l - r2).abs() < 1e-14);
        }
    }

    #[test]
    fn negative_zero_direction_follows_the_same_tie_rule() {
        let g = ImageGrid::square(4).unwrap();
        let s = segments(&g, [-1.0, 10.0], [-0.0, -1.0]);
        assert_eq!(s.iter().map(|p| p.0).collect::<Vec<_>>(), [1, 5, 9, 13]);
    }

    #[test]
    fn miss_gives_nothing() {
        let g = ImageGrid::square(4).unwrap();
        assert!(segments(&g, [-10.0, 5.0], [1.0, 0.0]).is_empty());
        assert!(segments(&g, [-10.0, 5.0], [1.0, 0.1]).is_empty());
    }

    /// Classic Siddon (1985) as an independent oracle: all grid-line crossings of the clipped
    /// line, sorted, and each piece given to the pixel holding its midpoint (the half-open rule
    /// is `floor` of the midpoint). Returns (pixel, length in pixel widths), merged per pixel.
    fn siddon_reference(nx: usize, ny: usize, o: [f64; 2], u: [f64; 2]) -> Vec<(usize, f64)> {
        // the line in pixel units from the bottom-left corner (pixel size 1, grid centred)
        let (xo, yo) = (o[0] + nx as f64 / 2.0, o[1] + ny as f64 / 2.0);
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for (p, d, n) in [(xo, u[0], nx as f64), (yo, u[1], ny as f64)] {
            if d == 0.0 {
                if !(0.0..n).contains(&p) {
                    return Vec::new();
                }
            } else {
                let (a, b) = (-p / d, (n - p) / d);
                lo = lo.max(a.min(b));
                hi = hi.min(a.max(b));
            }
        }
        if hi <= lo {
            return Vec::new();
        }
        let mut ts = vec![lo, hi];
        for (p, d, n) in [(xo, u[0], nx), (yo, u[1], ny)] {
            if d != 0.0 {
                for k in 0..=n {
                    let t = (k as f64 - p) / d;
                    if t > lo && t < hi {
                        ts.push(t);
                    }
                }
            }
        }
        ts.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let mut acc = std::collections::BTreeMap::new();
        for w in ts.windows(2) {
            let tm = 0.5 * (w[0] + w[1]);
            let (col, row_up) = ((xo + tm * u[0]).floor(), (yo + tm * u[1]).floor());
            let col = (col.max(0.0) as usize).min(nx - 1);
            let row = ny - 1 - (row_up.max(0.0) as usize).min(ny - 1);
            *acc.entry(row * nx + col).or_insert(0.0) += w[1] - w[0];
        }
        acc.into_iter().collect()
    }

    /// The kernel as it was before the interior loop was split off (incremental minor cell,
    /// every band through the general code): the regression oracle for rounding-level equality.
    fn incremental_reference(frame: &GridFrame, ray: &Ray) -> Vec<(usize, f64)> {
        let xo = (ray.origin[0] - frame.x_left) * frame.inv_h;
        let yo = (ray.origin[1] - frame.y_bottom) * frame.inv_h;
        let [ux, uy] = ray.direction.map(|u| if u == 0.0 { 0.0 } else { u });
        let (nx, ny) = (frame.nx as isize, frame.ny as isize);
        let mut out = std::collections::BTreeMap::new();
        let Some((t_in, t_out)) = clip(xo, yo, ux, uy, nx as f64, ny as f64) else {
            return Vec::new();
        };
        let rows_major = uy.abs() >= ux.abs();
        let (mut mo, mut um, n_major, mut no, mut un, n_minor) = if rows_major {
            (yo, uy, ny, xo, ux, nx)
        } else {
            (xo, ux, nx, yo, uy, ny)
        };
        let (mut band_stride, mut stride) = if rows_major { (-nx, 1) } else { (1, -nx) };
        let mut base = (ny - 1) * nx;
        if um < 0.0 {
            base += (n_major - 1) * band_stride;
            band_stride = -band_stride;
            mo = n_major as f64 - mo;
            um = -um;
        }
        if un < 0.0 {
            base += (n_minor - 1) * stride;
            stride = -stride;
            no = n_minor as f64 - no;
            un = -un;
        }
        let (inv_um, inv_un) = (1.0 / um, 1.0 / un);
        let j0 = ((mo + t_in * um).floor() as isize).clamp(0, n_major - 1);
        let j1 = ((mo + t_out * um).ceil() as isize).clamp(j0, n_major);
        let mut c = (fmax(no + t_in * un, 0.0) as isize).min(n_minor - 1);
        let mut ta = t_in;
        let mut band = base + j0 * band_stride;
        for j in j0..j1 {
            let tb = fmin((j as f64 + 1.0 - mo) * inv_um, t_out);
            if tb - ta > MIN_SEGMENT {
                let ts = (c as f64 + 1.0 - no) * inv_un;
                let split = fmin(fmax(ts, ta), tb);
                let (mut la, mut lb) = (split - ta, tb - split);
                merge_slivers(&mut la, &mut lb);
                let ci = c.min(n_minor - 1);
                let pa = band + ci * stride;
                let pb = if ci + 1 < n_minor { pa + stride } else { pa };
                for (p, l) in [(pa, la), (pb, lb)] {
                    if l > 0.0 {
                        *out.entry(p as usize).or_insert(0.0) += l;
                    }
                }
                c += (ts < tb) as isize;
            }
            ta = tb;
            band += band_stride;
        }
        out.into_iter().collect()
    }

    fn merged(frame: &GridFrame, ray: &Ray) -> Vec<(usize, f64)> {
        let mut acc = std::collections::BTreeMap::new();
        trace(frame, ray, |p, l| *acc.entry(p).or_insert(0.0) += l);
        acc.into_iter().collect()
    }

    /// Random rays: generic ones, axis-parallel ones on and off grid lines, diagonals through
    /// grid corners, and rays from far away (source distances as in the test problems).
    fn random_rays(nx: usize, ny: usize, count: usize, seed: u64) -> Vec<Ray> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let (w, h) = (nx as f64, ny as f64);
        (0..count)
            .map(|i| {
                let (origin, dir) = match i % 5 {
                    0 | 1 => {
                        let r = rng.random_range(0.8..3.0) * w.max(h);
                        let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                        let b: f64 = a + std::f64::consts::PI + rng.random_range(-0.4..0.4);
                        ([r * a.cos(), r * a.sin()], [b.cos(), b.sin()])
                    }
                    2 => {
                        // axis-parallel, often exactly on a grid line or an edge
                        let k = rng.random_range(0..=nx) as f64 - w / 2.0;
                        let off = [0.0, 0.5, 1e-13][rng.random_range(0..3)];
                        let sgn = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                        if rng.random_bool(0.5) {
                            ([k + off, -sgn * 2.0 * h], [0.0, sgn])
                        } else {
                            ([-sgn * 2.0 * w, k.min(h / 2.0) + off], [sgn, 0.0])
                        }
                    }
                    3 => {
                        // diagonal through grid corners (slope +-1 and +-1/2, +-2)
                        let (a, b) = [(1.0, 1.0), (1.0, -1.0), (2.0, 1.0), (1.0, 2.0)]
                            [rng.random_range(0..4)];
                        let k = rng.random_range(0..=nx.min(ny)) as f64 - w / 2.0;
                        let n = f64::hypot(a, b);
                        ([k - 10.0 * a, -h / 2.0 - 10.0 * b], [a / n, b / n])
                    }
                    _ => {
                        let p = [rng.random_range(-w..w), rng.random_range(-h..h)];
                        let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                        (p, [a.cos(), a.sin()])
                    }
                };
                Ray {
                    origin,
                    direction: dir,
                }
            })
            .collect()
    }

    #[test]
    fn agrees_with_classic_siddon_oracle() {
        for (nx, ny) in [(1, 1), (1, 5), (5, 1), (2, 2), (3, 7), (16, 16), (64, 40)] {
            let grid = ImageGrid::new(nx, ny, 1.0).unwrap();
            let frame = GridFrame::new(&grid);
            for ray in random_rays(nx, ny, 400, (nx * 100 + ny) as u64) {
                let ours = merged(&frame, &ray);
                let oracle = siddon_reference(nx, ny, ray.origin, ray.direction);
                // the oracle keeps slivers (< MIN_SEGMENT) that the kernel merges into a
                // neighbour; compare pixel by pixel, allowing for those
                let mut all: std::collections::BTreeMap<usize, (f64, f64)> = Default::default();
                for &(p, l) in &ours {
                    all.entry(p).or_default().0 = l;
                }
                for &(p, l) in &oracle {
                    all.entry(p).or_default().1 = l;
                }
                for (p, (a, b)) in all {
                    assert!(
                        (a - b).abs() < 1e-9,
                        "grid {nx}x{ny} ray {ray:?}: pixel {p}: kernel {a}, oracle {b}"
                    );
                }
                let (sa, sb) = (
                    ours.iter().map(|p| p.1).sum::<f64>(),
                    oracle.iter().map(|p| p.1).sum::<f64>(),
                );
                assert!((sa - sb).abs() < 1e-11 * sb.max(1.0), "chord {sa} vs {sb}");
                assert!(ours.iter().all(|p| p.1 >= MIN_SEGMENT && p.0 < nx * ny));
            }
        }
    }

    #[test]
    fn interior_loop_matches_the_incremental_kernel_to_rounding() {
        for (nx, ny) in [(2, 2), (2, 9), (9, 2), (17, 13), (64, 64), (255, 256)] {
            let grid = ImageGrid::new(nx, ny, 0.7).unwrap();
            let frame = GridFrame::new(&grid);
            let rays = random_rays(nx, ny, 300, 7 + nx as u64);
            let scale = 0.7; // random_rays works in pixel units; the grid's pixels are 0.7 wide
            for mut ray in rays {
                ray.origin = ray.origin.map(|v| v * scale);
                let ours = merged(&frame, &ray);
                let old = incremental_reference(&frame, &ray);
                assert_eq!(
                    ours.iter().map(|p| p.0).collect::<Vec<_>>(),
                    old.iter().map(|p| p.0).collect::<Vec<_>>(),
                    "grid {nx}x{ny} ray {ray:?}"
                );
                for (a, b) in ours.iter().zip(&old) {
                    assert!((a.1 - b.1).abs() <= 1e-12 * b.1.max(1.0), "{a:?} vs {b:?}");
                }
            }
        }
    }

    #[test]
    fn parallel_ray_in_the_last_column_and_row() {
        // exercises the interior loop's clamp to n_minor - 2 (and its 0 * inf = NaN split);
        // the 6 x 6 grid spans [-3, 3]^2
        let g = ImageGrid::square(6).unwrap();
        // x = 3 is the right edge: outside (half-open); x = 2 is the line between columns 4
        // and 5: column 5
        assert!(segments(&g, [3.0, 10.0], [0.0, -1.0]).is_empty());
        for (x, col) in [(3.0 - 1e-9, 5), (2.0, 5), (2.5, 5), (-3.0, 0), (-2.5, 0)] {
            for dy in [-1.0, 1.0] {
                let s = segments(&g, [x, -10.0 * dy], [0.0, dy]);
                let want: Vec<(usize, f64)> = (0..6).map(|r| (r * 6 + col, 1.0)).collect();
                assert_eq!(s, want, "x = {x}, dy = {dy}");
            }
        }
        // y = 3 - 1e-9 runs through row 0 (top), y = 2 (a grid line) too, y = -3 through row 5
        for (y, row) in [(3.0 - 1e-9, 0), (2.0, 0), (-3.0, 5)] {
            let s = segments(&g, [-10.0, y], [1.0, 0.0]);
            let want: Vec<(usize, f64)> = (0..6).map(|c| (row * 6 + c, 1.0)).collect();
            assert_eq!(s, want, "y = {y}");
        }
    }

    #[test]
    fn sliver_test_is_exact() {
        assert!(!is_sliver(0.0));
        assert!(is_sliver(f64::from_bits(1))); // smallest subnormal
        assert!(is_sliver(MIN_SEGMENT * 0.999));
        assert!(!is_sliver(MIN_SEGMENT));
        assert!(!is_sliver(0.5));
        assert!(!is_sliver(f64::INFINITY));
    }
}
