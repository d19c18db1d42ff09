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

use crate::geometry::{ImageGrid, Ray};

/// Pieces shorter than this (in pixel widths) are merged into the next piece (AIR Tools drops
/// crossing points closer than `1e-10` for the same reason).
pub const MIN_SEGMENT: f64 = 1e-10;

/// The image grid in the form the kernel needs.
#[derive(Debug, Clone, Copy)]
pub(crate) struct GridFrame {
    pub nx: usize,
    pub ny: usize,
    pub h: f64,
    inv_h: f64,
    x_left: f64,
    y_bottom: f64,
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

/// Walks the line `ray` band by band along its major axis and calls
/// `emit(pixel_a, len_a, pixel_b, len_b)` once per band.
///
/// Because the major-axis component of the direction is at least `1/sqrt(2)`, the line meets at
/// most two pixels of a band: `a` (minor index `c`) and `b` (index `c + 1`). Either length may be
/// zero (then its pixel index is clamped into the image and must not matter). Lengths are in pixel
/// widths; slivers below [`MIN_SEGMENT`] are merged into the other pixel of the band. This layout
/// has no data-dependent branch in the loop, which is what makes the kernel fast.
#[inline(always)]
pub(crate) fn trace_bands(
    frame: &GridFrame,
    ray: &Ray,
    mut emit: impl FnMut(usize, f64, usize, f64),
) {
    let xo = (ray.origin[0] - frame.x_left) * frame.inv_h;
    let yo = (ray.origin[1] - frame.y_bottom) * frame.inv_h;
    // -0.0 would flip the sign tests below; axis-parallel components are +0.0 from here on
    let [ux, uy] = ray.direction.map(|u| if u == 0.0 { 0.0 } else { u });
    let (nx, ny) = (frame.nx as isize, frame.ny as isize);
    let Some((t_in, t_out)) = clip(xo, yo, ux, uy, nx as f64, ny as f64) else {
        return;
    };
    // Major axis: rows (y) for steep lines, columns (x) otherwise. Pixel of (band j, minor
    // cell c) is base + j * band_stride + c * stride.
    let rows_major = uy.abs() >= ux.abs();
    let (mut mo, mut um, n_major, mut no, mut un, n_minor) = if rows_major {
        (yo, uy, ny, xo, ux, nx)
    } else {
        (xo, ux, nx, yo, uy, ny)
    };
    let (mut band_stride, mut stride) = if rows_major { (-nx, 1) } else { (1, -nx) };
    let mut base = (ny - 1) * nx;
    // Mirror axes so that both coordinates grow along the ray: one loop serves all directions.
    // A mirrored axis runs its cells backwards (negated stride, base at its far end).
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
    // truncation is floor for the non-negative coordinate; clamp against rounding
    let mut c = (fmax(no + t_in * un, 0.0) as isize).min(n_minor - 1);
    let mut ta = t_in;
    let mut band = base + j0 * band_stride;
    for j in j0..j1 {
        let tb = fmin((j as f64 + 1.0 - mo) * inv_um, t_out);
        if tb - ta > MIN_SEGMENT {
            // the line leaves cell c at ts (if inside this band) and continues in c + 1
            let ts = (c as f64 + 1.0 - no) * inv_un;
            let split = fmin(fmax(ts, ta), tb);
            let (mut la, mut lb) = (split - ta, tb - split);
            if lb < MIN_SEGMENT {
                la += lb;
                lb = 0.0;
            }
            if la < MIN_SEGMENT {
                lb += la;
                la = 0.0;
            }
            let ci = c.min(n_minor - 1);
            debug_assert!((0..n_major).contains(&j) && (0..n_minor).contains(&ci));
            let pa = band + ci * stride;
            let pb = if ci + 1 < n_minor { pa + stride } else { pa };
            emit(pa as usize, la, pb as usize, lb);
            c += (ts < tb) as isize;
        }
        ta = tb;
        band += band_stride;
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

/// `sum_k x[pixel_k] * length_k` along `ray`, in world units.
///
/// # Panics
/// If `x` is shorter than the grid.
#[inline]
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

/// `out[pixel_k] += w * length_k` along `ray` (world units).
///
/// # Panics
/// If `out` is shorter than the grid.
#[inline]
pub(crate) fn ray_scatter(frame: &GridFrame, ray: &Ray, w: f64, out: &mut [f64]) {
    assert!(
        out.len() >= frame.nx * frame.ny,
        "image shorter than the grid"
    );
    let wh = w * frame.h;
    trace_bands(frame, ray, |pa, la, pb, lb| {
        // SAFETY: as in `ray_sum`: indices lie inside the grid, which `out` covers.
        unsafe {
            *out.get_unchecked_mut(pa) += wh * la;
            *out.get_unchecked_mut(pb) += wh * lb;
        }
    });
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
}
