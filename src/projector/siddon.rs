//! The exact ray kernel: lengths of a line inside each pixel, by incremental grid traversal.
//!
//! The line is walked from where it enters the image box to where it leaves it, one grid crossing
//! at a time (Siddon 1985, in the incremental form of Jacobs et al. 1998 / Amanatides and Woo 1987):
//! no list of crossings is built or sorted. Crossing parameters are recomputed from the grid-line
//! index at each step (`(k - x0) / u`), so there is no drift along long rays.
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

/// Index of the cell a ray is in just after entering at coordinate `pos` (pixel units) while
/// moving with direction component `u`.
#[inline(always)]
fn entry_cell(pos: f64, u: f64, n: usize) -> isize {
    let c = if u < 0.0 {
        pos.ceil() - 1.0
    } else {
        pos.floor()
    };
    (c as isize).clamp(0, n as isize - 1)
}

/// Calls `emit(pixel, length)` for each pixel the line `ray` crosses, in order along the ray.
///
/// `length` is in **pixel widths** (multiply by the pixel size for world units); `pixel` is the
/// row-major index (row 0 at the top). The direction must be a unit vector.
#[inline(always)]
pub(crate) fn trace(frame: &GridFrame, ray: &Ray, mut emit: impl FnMut(usize, f64)) {
    let nx = frame.nx as f64;
    let ny = frame.ny as f64;
    let xo = (ray.origin[0] - frame.x_left) * frame.inv_h;
    let yo = (ray.origin[1] - frame.y_bottom) * frame.inv_h;
    let [ux, uy] = ray.direction;

    // Entry and exit parameters (slab method); axis-parallel rays use the half-open rule.
    let mut t_in = f64::NEG_INFINITY;
    let mut t_out = f64::INFINITY;
    let inv_ux = 1.0 / ux;
    let inv_uy = 1.0 / uy;
    if ux != 0.0 {
        let (a, b) = (-xo * inv_ux, (nx - xo) * inv_ux);
        t_in = a.min(b);
        t_out = a.max(b);
    } else if !(0.0..nx).contains(&xo) {
        return;
    }
    if uy != 0.0 {
        let (a, b) = (-yo * inv_uy, (ny - yo) * inv_uy);
        t_in = t_in.max(a.min(b));
        t_out = t_out.min(a.max(b));
    } else if !(0.0..ny).contains(&yo) {
        return;
    }
    if !(t_out - t_in > MIN_SEGMENT) {
        return;
    }

    let mut ix = entry_cell(xo + t_in * ux, ux, frame.nx);
    let mut iy = entry_cell(yo + t_in * uy, uy, frame.ny);
    let nxi = frame.nx as isize;
    let nyi = frame.ny as isize;
    let (sx, mut kx) = if ux > 0.0 { (1, ix + 1) } else { (-1, ix) };
    let (sy, mut ky) = if uy > 0.0 { (1, iy + 1) } else { (-1, iy) };
    let mut tx = if ux != 0.0 {
        (kx as f64 - xo) * inv_ux
    } else {
        f64::INFINITY
    };
    let mut ty = if uy != 0.0 {
        (ky as f64 - yo) * inv_uy
    } else {
        f64::INFINITY
    };
    let mut pixel = (nyi - 1 - iy) * nxi + ix;
    let mut t = t_in;
    loop {
        let tn = tx.min(ty).min(t_out);
        let len = tn - t;
        if len > MIN_SEGMENT {
            emit(pixel as usize, len);
            t = tn;
        }
        if tn >= t_out {
            break;
        }
        if tx <= tn {
            ix += sx;
            if ix < 0 || ix >= nxi {
                break;
            }
            pixel += sx;
            kx += sx;
            tx = (kx as f64 - xo) * inv_ux;
        }
        if ty <= tn {
            iy += sy;
            if iy < 0 || iy >= nyi {
                break;
            }
            pixel -= sy * nxi;
            ky += sy;
            ty = (ky as f64 - yo) * inv_uy;
        }
    }
}

/// `sum_k x[pixel_k] * length_k` along `ray`, in world units.
#[inline]
pub(crate) fn ray_sum(frame: &GridFrame, ray: &Ray, x: &[f64]) -> f64 {
    let mut acc = 0.0;
    trace(frame, ray, |p, len| acc += x[p] * len);
    acc * frame.h
}

/// `out[pixel_k] += w * length_k` along `ray` (world units).
#[inline]
pub(crate) fn ray_scatter(frame: &GridFrame, ray: &Ray, w: f64, out: &mut [f64]) {
    let wh = w * frame.h;
    trace(frame, ray, |p, len| out[p] += wh * len);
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
        assert_eq!(s, vec![(7, 1.0), (6, 1.0), (5, 1.0), (4, 1.0)]);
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
        for (k, &(p, l)) in s.iter().enumerate() {
            // bottom-left to top-right: rows 3,2,1,0 and columns 0,1,2,3
            assert_eq!(p, (3 - k) * 4 + k);
            assert!((l - r2).abs() < 1e-14);
        }
    }

    #[test]
    fn miss_gives_nothing() {
        let g = ImageGrid::square(4).unwrap();
        assert!(segments(&g, [-10.0, 5.0], [1.0, 0.0]).is_empty());
        assert!(segments(&g, [-10.0, 5.0], [1.0, 0.1]).is_empty());
    }
}
