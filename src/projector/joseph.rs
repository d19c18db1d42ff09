//! Joseph's kernel: pixel values as samples at the pixel centres, interpolated linearly across
//! the ray (P. M. Joseph, IEEE TMI 1(3), 1982; the model of ASTRA's GPU projectors).
//!
//! A ray closer to the x axis (`|u_x| >= |u_y|`) is sampled once per pixel column, on the
//! column's centre line: the image there is interpolated linearly between the two pixel centres
//! below and above the ray (pixels outside the grid count as zero) and weighted by the ray's
//! length per column, `h / |u_x|`. A steeper ray is sampled once per pixel row likewise.
//!
//! Why a second kernel: along a ray that runs with the pixel rows, the line-intersection model's
//! projection is constant in the ray's offset while the ray stays in one row and jumps when it
//! changes rows; Joseph's is continuous and piecewise linear in the offset. A geometry fitted
//! through the line-intersection model on such views absorbs the staircase (see
//! `docs/calibration.md`, "The refinement stage's kernel").

use super::siddon::GridFrame;
use crate::geometry::Ray;
use faer::Par;
use rayon::prelude::*;

/// One sample of a ray: the pixels below and above it on the sample line (`lo` at the smaller
/// minor coordinate; `None` outside the grid), the interpolation fraction toward `hi`, the
/// sample's weight (world length) and its arc length from the ray's origin (world units).
#[derive(Clone, Copy, Debug)]
struct Sample {
    lo: Option<usize>,
    hi: Option<usize>,
    f: f64,
    w: f64,
    t: f64,
}

/// The ray's samples in order along its major axis. `ray.direction` must be a unit vector.
#[inline]
fn samples(frame: &GridFrame, ray: &Ray, mut emit: impl FnMut(Sample)) {
    let (nx, ny, h) = (frame.nx, frame.ny, frame.h);
    // pixel coordinates: x from the left edge, y from the bottom edge
    let xo = (ray.origin[0] - frame.x_left) * frame.inv_h;
    let yo = (ray.origin[1] - frame.y_bottom) * frame.inv_h;
    let [ux, uy] = ray.direction;
    // pixel (bottom-based row k, column c) is row ny - 1 - k of the row-major image
    let pixel = |k: isize, c: isize| -> Option<usize> {
        ((0..ny as isize).contains(&k) && (0..nx as isize).contains(&c))
            .then(|| (ny - 1 - k as usize) * nx + c as usize)
    };
    if ux.abs() >= uy.abs() {
        let w = h / ux.abs();
        for c in 0..nx as isize {
            let tp = (c as f64 + 0.5 - xo) / ux;
            let s = yo + tp * uy - 0.5;
            let k = s.floor();
            let (lo, hi) = (pixel(k as isize, c), pixel(k as isize + 1, c));
            if lo.is_some() || hi.is_some() {
                let (f, t) = (s - k, tp * h);
                emit(Sample { lo, hi, f, w, t });
            }
        }
    } else {
        let w = h / uy.abs();
        for k in 0..ny as isize {
            let tp = (k as f64 + 0.5 - yo) / uy;
            let s = xo + tp * ux - 0.5;
            let c = s.floor();
            let (lo, hi) = (pixel(k, c as isize), pixel(k, c as isize + 1));
            if lo.is_some() || hi.is_some() {
                let (f, t) = (s - c, tp * h);
                emit(Sample { lo, hi, f, w, t });
            }
        }
    }
}

#[inline(always)]
fn value(x: &[f64], p: Option<usize>) -> f64 {
    p.map_or(0.0, |p| x[p])
}

/// The ray's nonzero weights `(pixel, world length)`, in sampling order (not sorted by pixel).
pub(crate) fn trace(frame: &GridFrame, ray: &Ray, mut emit: impl FnMut(usize, f64)) {
    samples(frame, ray, |s| {
        if let Some(p) = s.lo.filter(|_| s.f < 1.0) {
            emit(p, s.w * (1.0 - s.f));
        }
        if let Some(p) = s.hi.filter(|_| s.f > 0.0) {
            emit(p, s.w * s.f);
        }
    });
}

/// The ray's projection of image `x`.
pub(crate) fn ray_sum(frame: &GridFrame, ray: &Ray, x: &[f64]) -> f64 {
    let mut sum = 0.0;
    samples(frame, ray, |s| {
        sum += s.w * ((1.0 - s.f) * value(x, s.lo) + s.f * value(x, s.hi));
    });
    sum
}

/// The ray's moments `[m0, m1]` (as [`super::line_sensitivity`]: moving the point at arc length
/// `t` sideways by `d0 + t d1` along the left normal `(-u_y, u_x)` changes the projection by
/// `m0 d0 + m1 d1` to first order), exact wherever the kernel is differentiable (everywhere but
/// where a sample line passes a pixel centre, and at 45 degrees, where the sampling axis flips).
pub(crate) fn ray_moments(frame: &GridFrame, ray: &Ray, x: &[f64]) -> [f64; 2] {
    let [ux, uy] = ray.direction;
    let shallow = ux.abs() >= uy.abs();
    // the sample line is fixed, so a sideways move d shifts the sample along it by d / u_x
    // (shallow: upward) or by -d / u_y (steep: rightward); a turn d1 also changes the weight
    // h / |u_major| by the factor (1 + d1 u_y / u_x) or (1 - d1 u_x / u_y)
    let (shift, stretch) = if shallow {
        (1.0 / ux, uy / ux)
    } else {
        (-1.0 / uy, -ux / uy)
    };
    let (mut m0, mut m1, mut sum) = (0.0, 0.0, 0.0);
    samples(frame, ray, |s| {
        let (a, b) = (value(x, s.lo), value(x, s.hi));
        let slope = s.w * (b - a) * frame.inv_h * shift;
        m0 += slope;
        m1 += slope * s.t;
        sum += s.w * ((1.0 - s.f) * a + s.f * b);
    });
    [m0, m1 + stretch * sum]
}

/// Number of nonzero weights of the ray (those [`trace`] emits).
pub(crate) fn count(frame: &GridFrame, ray: &Ray) -> usize {
    let mut k = 0;
    trace(frame, ray, |_, _| k += 1);
    k
}

/// `out = sum_v A_v^T y_v` with this kernel (`y` view-major, view `v`'s ray `j` is
/// `rays_of(v)(j)`): views in fixed chunks ([`super::adjoint_chunks`]), each scattered into its
/// own partial image, the partial images added in chunk order, so sequential and parallel results
/// are equal bit for bit.
pub(crate) fn adjoint<F, R>(
    frame: &GridFrame,
    n_views: usize,
    n_rays: usize,
    rays_of: F,
    y: &[f64],
    out: &mut [f64],
    par: Par,
) where
    F: Fn(usize) -> R + Sync,
    R: Fn(usize) -> Ray,
{
    let chunks = super::adjoint_chunks(n_views, out.len());
    let per = n_views.div_ceil(chunks.max(1)).max(1);
    let partial = |c: usize| -> Vec<f64> {
        let mut img = vec![0.0; out.len()];
        for v in c * per..((c + 1) * per).min(n_views) {
            let ray = rays_of(v);
            for j in 0..n_rays {
                let yv = y[v * n_rays + j];
                if yv != 0.0 {
                    trace(frame, &ray(j), |p, w| img[p] += w * yv);
                }
            }
        }
        img
    };
    let n_chunks = n_views.div_ceil(per);
    let parts: Vec<Vec<f64>> = match par {
        Par::Seq => (0..n_chunks).map(partial).collect(),
        Par::Rayon(_) => (0..n_chunks).into_par_iter().map(partial).collect(),
    };
    out.iter_mut().for_each(|o| *o = 0.0);
    for part in &parts {
        out.iter_mut().zip(part).for_each(|(o, v)| *o += v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::ImageGrid;
    use rand::{Rng, SeedableRng};

    fn frame(nx: usize, ny: usize, h: f64) -> GridFrame {
        GridFrame::new(&ImageGrid::new(nx, ny, h).unwrap())
    }

    fn ray(origin: [f64; 2], angle: f64) -> Ray {
        Ray {
            origin,
            direction: [angle.cos(), angle.sin()],
        }
    }

    /// An image linear in world coordinates is reproduced exactly between pixel centres, and the
    /// sum over columns is the midpoint rule of a linear function: the kernel then gives the exact
    /// integral of `a + b x + c y` along the ray between the grid's left and right edges.
    #[test]
    fn a_linear_image_integrates_exactly_between_the_edges() {
        let (nx, ny, h) = (12, 10, 0.7);
        let g = ImageGrid::new(nx, ny, h).unwrap();
        let fr = GridFrame::new(&g);
        let (a, b, c) = (0.3, -0.8, 1.7);
        let mut x = vec![0.0; g.len()];
        for row in 0..ny {
            for col in 0..nx {
                let (px, py) = g.pixel_centre(row, col);
                x[row * nx + col] = a + b * px + c * py;
            }
        }
        // shallow rays whose height stays between the bottom and top rows' centres
        for &(y0, angle) in &[(0.0, 0.0), (0.4, 0.1), (-0.9, -0.15), (1.2, 0.05)] {
            let dir = [f64::cos(angle), f64::sin(angle)];
            let origin = [-30.0, y0 - 30.0 * dir[1] / dir[0]];
            let r = Ray {
                origin,
                direction: dir,
            };
            let (xl, xr) = (-g.width() / 2.0, g.width() / 2.0);
            let at = |x: f64| origin[1] + (x - origin[0]) * dir[1] / dir[0];
            assert!(at(xl).abs() < g.height() / 2.0 - h / 2.0);
            assert!(at(xr).abs() < g.height() / 2.0 - h / 2.0);
            // integral over arc length of f along the segment from xl to xr
            let f = |x: f64| a + b * x + c * at(x);
            let exact = (f(xl) + f(xr)) / 2.0 * (xr - xl) / dir[0];
            let got = ray_sum(&fr, &r, &x);
            assert!(
                (got - exact).abs() < 1e-12 * exact.abs(),
                "{got} vs {exact}"
            );
            // a steep ray is the same statement with the axes swapped: turn the ray and image
            let mut xt = vec![0.0; g.len()];
            let gt = ImageGrid::new(ny, nx, h).unwrap();
            for row in 0..nx {
                for col in 0..ny {
                    let (px, py) = gt.pixel_centre(row, col);
                    // f at the point turned back by -90 degrees: (x, y) -> (y, -x)
                    xt[row * ny + col] = a + b * py + c * -px;
                }
            }
            let turned = Ray {
                origin: [-origin[1], origin[0]],
                direction: [-dir[1], dir[0]],
            };
            let got_t = ray_sum(&GridFrame::new(&gt), &turned, &xt);
            assert!(
                (got_t - exact).abs() < 1e-12 * exact.abs(),
                "{got_t} vs {exact}"
            );
        }
    }

    /// The weights are those of the sum, and a ray far outside the grid has none.
    #[test]
    fn the_weights_are_the_sum_and_miss_outside() {
        let fr = frame(9, 7, 1.3);
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let x: Vec<f64> = (0..63).map(|_| rng.random_range(-1.0..2.0)).collect();
        for _ in 0..200 {
            let r = ray(
                [rng.random_range(-20.0..20.0), rng.random_range(-20.0..20.0)],
                rng.random_range(0.0..std::f64::consts::TAU),
            );
            let mut by_weights = 0.0;
            let mut n = 0;
            trace(&fr, &r, |p, w| {
                assert!(w > 0.0);
                by_weights += w * x[p];
                n += 1;
            });
            assert_eq!(n, count(&fr, &r));
            let s = ray_sum(&fr, &r, &x);
            assert!((by_weights - s).abs() < 1e-12 * (1.0 + s.abs()));
        }
        assert_eq!(count(&fr, &ray([0.0, 30.0], 0.0)), 0);
        assert_eq!(
            count(&fr, &ray([30.0, 0.0], std::f64::consts::FRAC_PI_2)),
            0
        );
    }

    /// The moments against central differences of the sum on generic rays.
    #[test]
    fn the_moments_are_the_derivatives_of_the_sum() {
        let fr = frame(16, 13, 0.9);
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let x: Vec<f64> = (0..16 * 13).map(|_| rng.random_range(0.0..1.0)).collect();
        let mut checked = 0;
        for _ in 0..300 {
            let phi = rng.random_range(0.0..std::f64::consts::TAU);
            let origin = [30.0 * phi.cos(), 30.0 * phi.sin()];
            let angle = phi + std::f64::consts::PI + rng.random_range(-0.2..0.2);
            let r = ray(origin, angle);
            let [ux, uy] = r.direction;
            if (ux.abs() - uy.abs()).abs() < 0.05 {
                continue; // next to 45 degrees the sampling axis flips within the step
            }
            let n = [-uy, ux];
            let moved = |d0: f64, d1: f64| {
                let o = [origin[0] + d0 * n[0], origin[1] + d0 * n[1]];
                ray_sum(&fr, &ray(o, angle + d1), &x)
            };
            let e = 1e-7;
            let fd0 = (moved(e, 0.0) - moved(-e, 0.0)) / (2.0 * e);
            let fd1 = (moved(0.0, e) - moved(0.0, -e)) / (2.0 * e);
            let [m0, m1] = ray_moments(&fr, &r, &x);
            let scale = 1.0 + m0.abs() + m1.abs();
            assert!((m0 - fd0).abs() < 1e-6 * scale, "m0 {m0} vs {fd0}");
            assert!((m1 - fd1).abs() < 1e-6 * scale, "m1 {m1} vs {fd1}");
            checked += 1;
        }
        assert!(checked > 200);
    }

    /// Moving a ray across a row of the grid changes a row-aligned projection linearly (the
    /// line-intersection model's is a step there).
    #[test]
    fn the_projection_is_continuous_in_the_offset() {
        let g = ImageGrid::new(8, 8, 1.0).unwrap();
        let fr = GridFrame::new(&g);
        let mut x = vec![0.0; 64];
        x[3 * 8..4 * 8].iter_mut().for_each(|v| *v = 1.0); // row 3: y in [0, 1]
        let at = |y: f64| ray_sum(&fr, &ray([-20.0, y], 0.0), &x);
        // row 3's centre is y = 0.5: full weight there, half way to the neighbours' centres
        assert!((at(0.5) - 8.0).abs() < 1e-12);
        assert!((at(1.0) - 4.0).abs() < 1e-12);
        assert!((at(0.0) - 4.0).abs() < 1e-12);
        assert!((at(0.75) - 6.0).abs() < 1e-12);
        assert!(at(1.5).abs() < 1e-12 && at(-0.5).abs() < 1e-12);
    }
}
