//! Exact derivatives of line integrals of a pixel image with respect to the ray's geometry.
//!
//! A pixel image `f` is piecewise constant, so its gradient is a sum of line masses on the pixel
//! edges: across a vertical edge `x = x_k` it jumps by `Δ = f(right) - f(left)`, and
//! `∂f/∂x = Δ δ(x - x_k)`. Move a line `P(t) = o + t u` (unit `u`, `t` the arc length from
//! the origin `o`) sideways by `δ(t) = δ0 + t δ1` along its left normal `n = (-u_y, u_x)`
//! (a shift plus a turn about `o`); then
//!
//! ```text
//! dI = ∫ ∇f(P(t)) · n δ(t) dt = Σ_crossings Δ_k (n · e_k) / |u · e_k| (δ0 + t_k δ1) = m0 δ0 + m1 δ1
//! ```
//!
//! with `e_k` the normal of the edge crossed at `t_k`. The two **moments** `m0 = Σ w_k` and
//! `m1 = Σ w_k t_k` (`w_k = Δ_k (n·e_k)/|u·e_k|`) are the whole first-order sensitivity of the ray;
//! every geometry parameter reaches the data through them and the chain rule. The image's border
//! is an edge like the others (outside is zero). The formula is the derivative of the exact
//! line-intersection projector wherever that is differentiable: everywhere except for lines
//! through a pixel corner or along a grid line (where the projection has a kink).
//!
//! The moments are summed along the projector's own walk ([`Walk`]: band by band along the
//! line's major axis, at most two pixels a band), carrying the last pixel's value: every band
//! reads its two pixels once (as the projection does), and the jumps are the differences of
//! consecutive pixels met. Within a family of grid lines (band boundaries, or the minor lines
//! crossed inside bands) the factor `(n·e)/|u·e|` is one number per line, so each family only
//! sums `Δ` and `Δ t`, and the factors are applied once per ray ([`MomentWalk`]). The image
//! border counts as an edge of the family it belongs to. With AVX2 (and
//! [`super::simd_enabled`]) four rays of a view walk their shared interior bands together in the
//! lanes of [`super::lanes`]: the same terms, grouped differently, so the moments agree with the
//! scalar walk's to rounding (not bit for bit, unlike the projectors).

use super::siddon::{GridFrame, Walk};
use crate::geometry::{FanFlatVec, ImageGrid, Ray};

/// The moments `[m0, m1]` of `ray` in image `x` (see the module docs); `ray.direction` must be a
/// unit vector. Lengths are world units. One ray, the scalar way; a view's rays go through
/// [`super::lanes::moments`].
///
/// # Panics
/// If `x` is shorter than the grid.
pub(crate) fn ray_moments(frame: &GridFrame, ray: &Ray, x: &[f64]) -> [f64; 2] {
    assert!(
        x.len() >= frame.nx * frame.ny,
        "image shorter than the grid"
    );
    match MomentWalk::new(frame, ray) {
        Some(mw) => {
            let mut jumps = Jumps::default();
            let ta = mw.start(x, &mut jumps);
            mw.rest(x, mw.walk.j0 + 1, ta, jumps)
        }
        None => [0.0, 0.0],
    }
}

/// [`ray_moments`] through the view kernel of [`super::lanes`] (four copies of the ray, in the
/// lanes when `simd` and AVX2 is there): what the tests compare the lanes with.
#[cfg(test)]
fn moments(frame: &GridFrame, ray: &Ray, x: &[f64], simd: bool) -> [f64; 2] {
    let mut m = [0.0; 2];
    super::lanes::moments(
        frame,
        |_| *ray,
        x,
        4,
        simd,
        |j, mj| {
            if j == 0 {
                m = mj
            }
        },
    );
    m
}

/// The jumps of one walk so far: the differences of consecutive pixels met (the image outside
/// counts as 0), summed per family of grid lines.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Jumps {
    /// The value of the last pixel met (0 before the line enters the image).
    pub prev: f64,
    /// `[Σ Δ, Σ Δ t]` over the band boundaries crossed (`t` in pixel widths from the origin).
    pub major: [f64; 2],
    /// The same over the minor grid lines crossed inside bands.
    pub minor: [f64; 2],
}

impl Jumps {
    /// One band of the walk: pixel values `xa`, `xb` met over lengths `la`, `lb` (either may be
    /// zero, not both), the band entered at `ta` and split at `ta + la`.
    #[inline(always)]
    pub fn band(&mut self, xa: f64, la: f64, xb: f64, lb: f64, ta: f64) {
        self.step(xa, la > 0.0, xb, lb > 0.0, ta, ta + la);
    }

    /// One band whose pixels `a` (value `xa`) and `b` (`xb`) the line meets or not (`in_a`,
    /// `in_b`, not both false), entered at `ta` and crossing from `a` to `b` at `ts` (when it
    /// meets both).
    #[inline(always)]
    pub fn step(&mut self, xa: f64, in_a: bool, xb: f64, in_b: bool, ts_a: f64, ts: f64) {
        let ta = ts_a;
        // Whether a band crosses a minor line is a coin flip, which a branch would mispredict
        // (and the compiler turns selects back into branches): the choices are products with
        // 0 or 1, exact for finite values (one term is exactly zero).
        let (fa, fb) = (f64::from(u8::from(in_a)), f64::from(u8::from(in_b)));
        let first = xa * fa + xb * (1.0 - fa);
        let d = first - self.prev;
        self.major[0] += d;
        self.major[1] += d * ta;
        let dm = (xb - xa) * (fa * fb);
        self.minor[0] += dm;
        self.minor[1] += dm * ts;
        self.prev = xb * fb + xa * (1.0 - fb);
    }
}

/// A ray's walk with what turns its [`Jumps`] into moments.
#[derive(Clone, Copy, Debug)]
pub(crate) struct MomentWalk {
    pub walk: Walk,
    /// `(n·e)/|u·e|` of the band boundaries and of the minor lines (0 for a line parallel to
    /// them, which never crosses one).
    factor: [f64; 2],
    /// Whether the line enters and leaves the image through a border of the minor family.
    minor_border: [bool; 2],
    h: f64,
}

impl MomentWalk {
    /// A walk of no bands (a placeholder).
    pub const EMPTY: Self = Self {
        walk: Walk::EMPTY,
        factor: [0.0; 2],
        minor_border: [false; 2],
        h: 0.0,
    };

    /// The moment walk of `ray` (unit direction) across `frame`, or `None` when it misses.
    #[inline(always)]
    pub fn new(frame: &GridFrame, ray: &Ray) -> Option<Self> {
        let walk = Walk::new(frame, ray)?;
        let [ux, uy] = ray.direction;
        // across a vertical edge (normal e_x) the jump in travel order is weighted -u_y / u_x,
        // across a horizontal one u_x / u_y (n = (-u_y, u_x), |u·e| = |u_x| or |u_y|)
        let (vertical, horizontal) = (-uy / ux, ux / uy);
        let parallel = walk.un == 0.0;
        let (major, minor) = if walk.rows_major {
            (horizontal, vertical)
        } else {
            (vertical, horizontal)
        };
        let minor = if parallel { 0.0 } else { minor };
        // where the line meets the borders of each family, in the walk's mirrored coordinates
        // (both grow along the line from 0 to n)
        let n_major = if walk.rows_major { frame.ny } else { frame.nx } as f64;
        let (major_in, major_out) = (-walk.mo * walk.inv_um, (n_major - walk.mo) * walk.inv_um);
        let (minor_in, minor_out) = (
            -walk.no * walk.inv_un,
            (walk.n_minor as f64 - walk.no) * walk.inv_un,
        );
        let minor_border = [
            !parallel && minor_in > major_in,
            !parallel && minor_out < major_out,
        ];
        Some(Self {
            walk,
            factor: [major, minor],
            minor_border,
            h: frame.h,
        })
    }

    /// The walk's first band (with the entry into the image); returns where the next starts.
    #[inline(always)]
    pub fn start(&self, x: &[f64], jumps: &mut Jumps) -> f64 {
        debug_assert!(jumps.major == [0.0; 2] && jumps.prev == 0.0);
        let w = &self.walk;
        let ta = w.general_at(w.j0, w.t_in, &mut |pa, la, pb, lb, ta| {
            // SAFETY: walks emit indices of cells inside the grid, which x covers (the callers
            // assert it)
            let (xa, xb) = unsafe { (*x.get_unchecked(pa), *x.get_unchecked(pb)) };
            jumps.band(xa, la, xb, lb, ta);
        });
        // so far the band boundaries' sums hold the entry jump alone
        if self.minor_border[0] {
            for k in 0..2 {
                jumps.minor[k] += jumps.major[k];
            }
            jumps.major = [0.0; 2];
        }
        ta
    }

    /// Interior bands `from..to` (within `j0 + 1..jl`), entered at `ta`; returns where band
    /// `to` starts. The cells and crossing parameters are [`Walk::interior`]'s (the same
    /// operations); the derivative needs only whether each piece is there, not its length, so
    /// there is no sliver merge here: a line passing within `MIN_SEGMENT` of a pixel corner
    /// (where the projection has a kink) takes the side of the corner it is on.
    #[inline(always)]
    pub fn interior(&self, x: &[f64], from: isize, to: isize, ta: f64, jumps: &mut Jumps) -> f64 {
        let Walk {
            mo,
            inv_um,
            no,
            un,
            inv_un,
            band_stride,
            stride,
            ..
        } = self.walk;
        let nm2 = (self.walk.n_minor - 2) as f64;
        let mut jf = from as f64;
        let mut band = self.walk.base + from * band_stride;
        // every band starts on its boundary, (j - mo) / u_major, the value the caller passes for
        // the first: computed afresh in each band, not carried from the last one, so that the
        // next band's start does not wait for this band's cell (the compiler pairs the two
        // `(a - b) * c` of tb and ts in one vector operation)
        debug_assert!(from >= to || ta == (jf - mo) * inv_um);
        for _ in from..to {
            let ta = (jf - mo) * inv_um;
            jf += 1.0;
            let tb = (jf - mo) * inv_um;
            // fmin(fmax(v, 0), nm2) as Walk::interior (and the lanes' maxpd / minpd) do it
            let v = no + ta * un;
            let v = if v > 0.0 { v } else { 0.0 };
            let v = if v < nm2 { v } else { nm2 };
            // SAFETY: clamped to [0, n_minor - 2] (NaN becomes 0), as in Walk::interior
            let c: isize = unsafe { v.to_int_unchecked() };
            let ts = ((c + 1) as f64 - no) * inv_un;
            // the line is in cell c after ta when it leaves it after ta, and in c + 1 before tb
            // unless it leaves c at tb or later (NaN: a parallel line on the edge, in c + 1)
            let (in_a, in_b) = (ts > ta, ts < tb || ts.is_nan());
            let pa = band + c * stride;
            debug_assert!(pa >= 0 && pa + stride >= 0);
            // SAFETY: interior cells c and c + 1 of an interior band lie in the grid, which x
            // covers (the callers assert it)
            let (xa, xb) = unsafe {
                (
                    *x.get_unchecked(pa as usize),
                    *x.get_unchecked((pa + stride) as usize),
                )
            };
            jumps.step(xa, in_a, xb, in_b, ta, ts);
            band += band_stride;
        }
        if from < to {
            (jf - mo) * inv_um
        } else {
            ta
        }
    }

    /// Bands `from..j1` (entered at `ta`), the exit, and the moments `[m0, m1]` in world units.
    #[inline(always)]
    pub fn rest(&self, x: &[f64], from: isize, mut ta: f64, mut jumps: Jumps) -> [f64; 2] {
        let w = &self.walk;
        let mut j = from;
        if w.has_interior() && j < w.jl {
            ta = self.interior(x, j, w.jl, ta, &mut jumps);
            j = w.jl;
        }
        for j in j..w.j1 {
            ta = w.general_at(j, ta, &mut |pa, la, pb, lb, ta| {
                // SAFETY: as in `start`
                let (xa, xb) = unsafe { (*x.get_unchecked(pa), *x.get_unchecked(pb)) };
                jumps.band(xa, la, xb, lb, ta);
            });
        }
        // leaving the image: a jump to 0
        let exit = if self.minor_border[1] {
            &mut jumps.minor
        } else {
            &mut jumps.major
        };
        exit[0] -= jumps.prev;
        exit[1] -= jumps.prev * w.t_out;
        let [fm, fn_] = self.factor;
        // a line parallel to the minor lines (factor 0) crosses none: its crossing parameters
        // are not finite there, and 0 * inf in their sums would be NaN, so they are dropped
        let minor = if fn_ == 0.0 { [0.0; 2] } else { jumps.minor };
        [
            fm * jumps.major[0] + fn_ * minor[0],
            self.h * (fm * jumps.major[1] + fn_ * minor[1]),
        ]
    }
}

/// The moments of `ray` by its grid-line crossings, one family at a time (the kernel before the
/// walk; the tests' independent oracle). Reads both sides of every crossing.
#[cfg(test)]
fn crossing_moments(frame: &GridFrame, ray: &Ray, x: &[f64]) -> [f64; 2] {
    let (nx, ny) = (frame.nx, frame.ny);
    assert!(x.len() >= nx * ny, "image shorter than the grid");
    let [ux, uy] = ray.direction;
    // origin in pixel units from the bottom-left corner
    let qx = (ray.origin[0] - frame.x_left) * frame.inv_h;
    let qy = (ray.origin[1] - frame.y_bottom) * frame.inv_h;
    let mut m = [0.0, 0.0];
    if ux != 0.0 {
        // vertical edges x = k, met at y = qy + (k - qx) uy/ux; n·e_x = -u_y, |u·e_x| = |u_x|
        edge_family(
            [qx, qy],
            [ux, uy],
            [nx, ny],
            frame.h,
            -uy / ux.abs(),
            |minor, k| {
                // SAFETY: minor < ny and k <= nx (edge_family's contract), so every index
                // read lies in the grid, which `x` covers (asserted above)
                let row = ny - 1 - minor;
                let left = if k > 0 {
                    unsafe { *x.get_unchecked(row * nx + k - 1) }
                } else {
                    0.0
                };
                let right = if k < nx {
                    unsafe { *x.get_unchecked(row * nx + k) }
                } else {
                    0.0
                };
                right - left
            },
            &mut m,
        );
    }
    if uy != 0.0 {
        // horizontal edges y = k, met at x = qx + (k - qy) ux/uy; n·e_y = u_x, |u·e_y| = |u_y|;
        // the pixel above the edge has its bottom at y = k (row ny - 1 - k)
        edge_family(
            [qy, qx],
            [uy, ux],
            [ny, nx],
            frame.h,
            ux / uy.abs(),
            |col, k| {
                // SAFETY: col < nx and k <= ny (edge_family's contract), as above
                let above = if k < ny {
                    unsafe { *x.get_unchecked((ny - 1 - k) * nx + col) }
                } else {
                    0.0
                };
                let below = if k > 0 {
                    unsafe { *x.get_unchecked((ny - k) * nx + col) }
                } else {
                    0.0
                };
                above - below
            },
            &mut m,
        );
    }
    m
}

/// Adds the crossings of one family of grid lines (`major = k`, `k = 0..=n_major`) to the
/// moments: the line meets `major = k` at `minor = q_minor + (k - q_major) u_minor / u_major`,
/// which must lie inside `[0, n_minor)`; `jump(minor cell, k)` is the image's jump across it,
/// called only with `minor cell < n_minor` and `k <= n_major`.
#[cfg(test)]
fn edge_family(
    [q_major, q_minor]: [f64; 2],
    [u_major, u_minor]: [f64; 2],
    [n_major, n_minor]: [usize; 2],
    h: f64,
    scale: f64,
    jump: impl Fn(usize, usize) -> f64,
    m: &mut [f64; 2],
) {
    let slope = u_minor / u_major;
    let t_per_k = h / u_major;
    let at = |k: f64| q_minor + (k - q_major) * slope;
    // the k whose crossing lies inside the minor range (widened by one, checked exactly below)
    let (mut lo, mut hi) = (0.0f64, n_major as f64);
    if slope != 0.0 {
        let (a, b) = ((0.0 - at(0.0)) / slope, (n_minor as f64 - at(0.0)) / slope);
        lo = lo.max(a.min(b).floor() - 1.0);
        hi = hi.min(a.max(b).ceil() + 1.0);
    }
    if lo.is_nan() || hi.is_nan() || lo > hi {
        return;
    }
    let (k_lo, k_hi) = (lo as usize, (hi as usize).min(n_major));
    let crossing = |k: usize| -> [f64; 2] {
        let kf = k as f64;
        let minor = at(kf);
        if !(minor >= 0.0 && minor < n_minor as f64) {
            return [0.0, 0.0];
        }
        // SAFETY: 0 <= minor < n_minor (checked just above), so the conversion is exact and
        // in range for usize
        let cell = unsafe { minor.to_int_unchecked::<usize>() }.min(n_minor - 1);
        let w = jump(cell, k) * scale;
        [w, w * (kf - q_major) * t_per_k]
    };
    // two independent sums halve the chain of dependent additions
    let (mut m0, mut m1) = ([0.0; 2], [0.0; 2]);
    let mut k = k_lo;
    while k < k_hi {
        let (c0, c1) = (crossing(k), crossing(k + 1));
        m0[0] += c0[0];
        m1[0] += c0[1];
        m0[1] += c1[0];
        m1[1] += c1[1];
        k += 2;
    }
    if k == k_hi {
        let c = crossing(k);
        m0[0] += c[0];
        m1[0] += c[1];
    }
    let (m0, m1) = (m0[0] + m0[1], m1[0] + m1[1]);
    m[0] += m0;
    m[1] += m1;
}

/// The derivative of every ray of `row` (detector pixel `j` at `c_j` steps from the centre) with
/// respect to the row's six numbers `[srcX, srcY, dX, dY, uX, uY]`, written to `out[j]`.
/// The row's rays go through [`super::lanes::moments`] (four at a time in the lanes).
pub(crate) fn row_gradients(
    frame: &GridFrame,
    kernel: super::Kernel,
    row: &FanFlatVec,
    x: &[f64],
    out: &mut [[f64; 6]],
) {
    let n = out.len();
    let ray =
        |j: usize| crate::geometry::row_segment(row, crate::geometry::pixel_coordinate(j, n)).0;
    match kernel {
        super::Kernel::LineIntersection => super::lanes::moments(frame, ray, x, n, true, |j, m| {
            out[j] = ray_gradient(row, j, n, m)
        }),
        super::Kernel::Joseph => {
            for (j, g) in out.iter_mut().enumerate() {
                *g = ray_gradient(row, j, n, super::joseph::ray_moments(frame, &ray(j), x));
            }
        }
    }
}

/// [`row_gradients`] for any object whose rays' moments `moments(ray)` gives (an analytic
/// phantom in the tests), one ray at a time.
#[cfg(test)]
pub(crate) fn row_gradients_with(
    row: &FanFlatVec,
    moments: impl Fn(&Ray) -> [f64; 2],
    out: &mut [[f64; 6]],
) {
    let n = out.len();
    for (j, g) in out.iter_mut().enumerate() {
        let c = crate::geometry::pixel_coordinate(j, n);
        let (ray, _) = crate::geometry::row_segment(row, c);
        *g = ray_gradient(row, j, n, moments(&ray));
    }
}

/// The six derivatives of ray `j` (of `n`) of `row` from its moments.
#[inline(always)]
fn ray_gradient(row: &FanFlatVec, j: usize, n: usize, [m0, m1]: [f64; 2]) -> [f64; 6] {
    let c = crate::geometry::pixel_coordinate(j, n);
    let (ray, len) = crate::geometry::row_segment(row, c);
    let normal = [-ray.direction[1], ray.direction[0]];
    // the line moves by n·dS at the source (t = 0) and by n·dD at the pixel (t = len)
    let (gs, gd) = (m0 - m1 / len, m1 / len);
    [
        gs * normal[0],
        gs * normal[1],
        gd * normal[0],
        gd * normal[1],
        c * gd * normal[0],
        c * gd * normal[1],
    ]
}

/// `[∂I/∂theta, ∂I/∂R]` of a ray of a fan that is rigid with its source `source` (distance
/// `R` from the origin): turning the view by `dtheta` rotates the whole fan about the origin,
/// changing `R` slides it along the line through the origin and the source.
/// The caller passes `r = |ray.origin|` (one number for a whole view).
#[inline(always)]
pub(crate) fn rigid_fan_gradient(moments: [f64; 2], ray: &Ray, r: f64) -> [f64; 2] {
    let [m0, m1] = moments;
    let s = ray.origin;
    let normal = [-ray.direction[1], ray.direction[0]];
    // a turn about the origin moves the point P by J P (J: +90 degrees); along the ray
    // n·J(S + t u) = n·J S + t, since J u = n
    let js = [-s[1], s[0]];
    let d_theta = m0 * (normal[0] * js[0] + normal[1] * js[1]) + m1;
    let d_r = m0 * (normal[0] * s[0] + normal[1] * s[1]) / r;
    [d_theta, d_r]
}

/// The exact first-order sensitivity of a line integral through a pixel image to moving the line.
///
/// Returns `[m0, m1]`: moving the point at arc length `t` from `ray.origin` sideways by
/// `δ0 + t δ1` along the line's left normal `(-u_y, u_x)` changes the line integral by
/// `m0 δ0 + m1 δ1` to first order (see `docs/geometry-models.md`). The direction need not be a
/// unit vector (it is normalized here; `t` is then arc length).
///
/// # Errors
/// As [`super::ray_weights`] for a ray that is not a line, and
/// [`crate::Error::DimensionMismatch`] when `x` does not cover the grid.
///
/// # Example
/// ```
/// use tomocal::geometry::{ImageGrid, Ray};
/// use tomocal::projector::line_sensitivity;
/// // a 2 x 2 image whose right column is 1: a steep ray crossing the middle edge
/// let grid = ImageGrid::square(2).unwrap();
/// let x = [0.0, 1.0, 0.0, 1.0];
/// let d = [0.1f64, -1.0];
/// let n = d[0].hypot(d[1]);
/// let ray = Ray { origin: [0.0, 5.0], direction: [d[0] / n, d[1] / n] };
/// let [m0, _] = line_sensitivity(&grid, &ray, &x).unwrap();
/// // against central differences of the exact projector under a sideways shift of the line
/// let h = 1e-6;
/// let shifted = |s: f64| {
///     let r = Ray { origin: [ray.origin[0] - s * ray.direction[1], ray.origin[1] + s * ray.direction[0]], ..ray };
///     tomocal::projector::ray_weights(&grid, &r).unwrap().iter().map(|&(p, l)| x[p] * l).sum::<f64>()
/// };
/// let fd = (shifted(h) - shifted(-h)) / (2.0 * h);
/// assert!((m0 - fd).abs() < 1e-6 * fd.abs().max(1.0));
/// ```
pub fn line_sensitivity(grid: &ImageGrid, ray: &Ray, x: &[f64]) -> crate::Result<[f64; 2]> {
    crate::error::ensure_len("x", grid.len(), x.len())?;
    let unit = super::unit_ray(ray)?;
    Ok(ray_moments(&GridFrame::new(grid), &unit, x))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::projector::siddon::ray_sum;
    use rand::{Rng, SeedableRng};

    fn unit(a: f64) -> [f64; 2] {
        [a.cos(), a.sin()]
    }

    /// Central differences of the exact projector in the shift and the turn of the line.
    fn fd_moments(frame: &GridFrame, ray: &Ray, x: &[f64], h: f64) -> [f64; 2] {
        let n = [-ray.direction[1], ray.direction[0]];
        let moved = |d0: f64, d1: f64| {
            // shift by d0 along n, then turn by d1 about the (shifted) origin
            let o = [ray.origin[0] + d0 * n[0], ray.origin[1] + d0 * n[1]];
            let (s, c) = d1.sin_cos();
            let u = ray.direction;
            ray_sum(
                frame,
                &Ray {
                    origin: o,
                    direction: [c * u[0] - s * u[1], s * u[0] + c * u[1]],
                },
                x,
            )
        };
        [
            (moved(h, 0.0) - moved(-h, 0.0)) / (2.0 * h),
            (moved(0.0, h) - moved(0.0, -h)) / (2.0 * h),
        ]
    }

    #[test]
    fn moments_match_central_differences_on_generic_rays() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for (nx, ny, px) in [(1, 1, 1.0), (7, 5, 0.3), (32, 32, 1.0), (16, 40, 2.5)] {
            let grid = ImageGrid::new(nx, ny, px).unwrap();
            let frame = GridFrame::new(&grid);
            let x: Vec<f64> = (0..grid.len())
                .map(|_| rng.random_range(-1.0..2.0))
                .collect();
            let r = grid.circumradius();
            let (mut checked, mut kinks) = (0, 0);
            for _ in 0..400 {
                let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                let dist = r * rng.random_range(1.1..3.0);
                let origin = [dist * a.cos(), dist * a.sin()];
                // aim at a random point of the image
                let target = [
                    rng.random_range(-0.5..0.5) * grid.width(),
                    rng.random_range(-0.5..0.5) * grid.height(),
                ];
                let d = [target[0] - origin[0], target[1] - origin[1]];
                let ray = Ray {
                    origin,
                    direction: unit(d[1].atan2(d[0])),
                };
                let exact = ray_moments(&frame, &ray, &x);
                // a step far below a pixel; where the rays' difference quotients at two steps
                // disagree, a pixel corner lies within the step (a kink): counted, not compared
                let step = 1e-7 * px;
                let (fd, fd_half) = (
                    fd_moments(&frame, &ray, &x, step),
                    fd_moments(&frame, &ray, &x, step / 4.0),
                );
                let tol = |k: usize| 1e-6 * exact[k].abs().max(if k == 0 { 1.0 } else { r });
                let close =
                    |a: [f64; 2], b: [f64; 2]| (0..2).all(|k| (a[k] - b[k]).abs() <= tol(k));
                if close(exact, fd) {
                    checked += 1;
                } else {
                    assert!(
                        !close(fd, fd_half),
                        "grid {nx}x{ny}: exact {exact:?} against differences {fd:?} and \
                         {fd_half:?} (ray {ray:?})"
                    );
                    kinks += 1;
                }
            }
            assert!(kinks <= 4 && checked + kinks == 400, "{kinks} kinks");
        }
    }

    #[test]
    fn lanes_give_the_scalar_moments() {
        // the lanes regroup the sums only: agreement to rounding on every kind of ray (steep,
        // shallow, along the axes, grazing the border) and grid
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for (nx, ny) in [(64, 64), (37, 90), (200, 3), (1, 50)] {
            let grid = ImageGrid::new(nx, ny, 0.7).unwrap();
            let frame = GridFrame::new(&grid);
            let x: Vec<f64> = (0..grid.len())
                .map(|_| rng.random_range(-1.0..2.0))
                .collect();
            let r = grid.circumradius();
            for i in 0..500 {
                let a = if i < 8 {
                    std::f64::consts::FRAC_PI_4 * i as f64
                } else {
                    rng.random_range(0.0..std::f64::consts::TAU)
                };
                let origin = [1.5 * r * a.cos(), 1.5 * r * a.sin()];
                let target = [
                    rng.random_range(-0.6..0.6) * grid.width(),
                    rng.random_range(-0.6..0.6) * grid.height(),
                ];
                let d = [target[0] - origin[0], target[1] - origin[1]];
                let ray = Ray {
                    origin,
                    direction: unit(d[1].atan2(d[0])),
                };
                let (lanes, scalar) = (
                    moments(&frame, &ray, &x, true),
                    moments(&frame, &ray, &x, false),
                );
                // rounding of sums of at most 2 (nx + ny) terms of size <= 6 / |u| (world
                // units up to r): far below the tolerance; one wrong pixel is far above it
                for k in 0..2 {
                    let tol = 1e-12 * (1.0 + r) * (1.0 + scalar[k].abs());
                    assert!(
                        (lanes[k] - scalar[k]).abs() <= tol,
                        "grid {nx}x{ny}, ray {ray:?}: lanes {lanes:?}, scalar {scalar:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn axis_parallel_and_diagonal_rays_have_the_crossing_moments() {
        // rays along the axes and the diagonals (their crossing parameters with the lines they
        // run beside are infinite or NaN), through pixel centres and generic offsets, scalar
        // and in lanes (eight parallel rays share their bands), against the old kernel
        let grid = ImageGrid::new(8, 7, 1.0).unwrap();
        let frame = GridFrame::new(&grid);
        let x: Vec<f64> = (0..grid.len())
            .map(|k| 1.0 + (k * 37 % 11) as f64)
            .collect();
        let s = std::f64::consts::FRAC_1_SQRT_2;
        for direction in [
            [1.0, 0.0],
            [0.0, 1.0],
            [-1.0, 0.0],
            [0.0, -1.0],
            [s, s],
            [-s, s],
        ] {
            for offset in [0.5, 0.3] {
                let normal = [-direction[1], direction[0]];
                let rays: Vec<Ray> = (0..8)
                    .map(|j| {
                        let c = j as f64 - 3.5 + offset - 0.5;
                        Ray {
                            origin: [
                                -20.0 * direction[0] + c * normal[0],
                                -20.0 * direction[1] + c * normal[1],
                            ],
                            direction,
                        }
                    })
                    .collect();
                check_walk(&frame, &rays, &x, 1.0, "axis or diagonal");
            }
        }
    }

    /// The walk's moments of `rays`, scalar and through the lanes (with and without AVX2, each
    /// ray once and in order), against the old crossing kernel: relative 1e-11, times `scale`.
    fn check_walk(frame: &GridFrame, rays: &[Ray], x: &[f64], scale: f64, what: &str) {
        let oracle: Vec<_> = rays.iter().map(|r| crossing_moments(frame, r, x)).collect();
        let check = |j: usize, got: [f64; 2], how: &str| {
            for k in 0..2 {
                let tol = 1e-11 * scale * (1.0 + oracle[j][k].abs());
                assert!(
                    (got[k] - oracle[j][k]).abs() <= tol,
                    "{what}, {how}, ray {:?}: {got:?} against {:?}",
                    rays[j],
                    oracle[j]
                );
            }
        };
        for (j, ray) in rays.iter().enumerate() {
            check(j, ray_moments(frame, ray, x), "scalar");
        }
        for simd in [true, false] {
            let mut seen = 0;
            super::super::lanes::moments(
                frame,
                |j| rays[j],
                x,
                rays.len(),
                simd,
                |j, m| {
                    assert_eq!(j, seen);
                    seen += 1;
                    check(j, m, if simd { "lanes" } else { "no lanes" });
                },
            );
            assert_eq!(seen, rays.len());
        }
    }

    #[test]
    fn the_walk_gives_the_crossing_moments() {
        // the walk (scalar, and four rays of a fan in lanes) against the old kernel, which reads
        // both sides of every grid-line crossing family by family: the same terms, summed in
        // another order, on generic fans over odd, even, oblong and degenerate grids
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(23);
        let mut in_lanes = 0;
        for (nx, ny) in [
            (1, 1),
            (2, 2),
            (7, 5),
            (1, 50),
            (200, 3),
            (37, 90),
            (64, 64),
        ] {
            let grid = ImageGrid::new(nx, ny, 0.7).unwrap();
            let frame = GridFrame::new(&grid);
            let x: Vec<f64> = (0..grid.len())
                .map(|_| rng.random_range(-1.0..2.0))
                .collect();
            let r = grid.circumradius();
            for _ in 0..20 {
                let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                let dist = r * rng.random_range(1.05..4.0);
                let src = [dist * a.cos(), dist * a.sin()];
                let half = (r / dist).asin() * rng.random_range(0.8..1.3);
                let n = rng.random_range(1..3 * nx.max(ny) + 8);
                let offset: f64 = rng.random_range(0.0..1.0);
                let rays: Vec<Ray> = (0..n)
                    .map(|j| Ray {
                        origin: src,
                        direction: unit(
                            a + std::f64::consts::PI - half
                                + 2.0 * half * (j as f64 + offset) / n as f64,
                        ),
                    })
                    .collect();
                check_walk(&frame, &rays, &x, 1.0 + r, &format!("grid {nx}x{ny}"));
                let walks: Vec<_> = rays.iter().map(|r| Walk::new(&frame, r)).collect();
                in_lanes += walks
                    .chunks_exact(4)
                    .filter(|w| {
                        super::super::lanes::shared_bands(&[w[0], w[1], w[2], w[3]]).is_some()
                    })
                    .count();
            }
        }
        // the lanes are tested only if many groups took them
        assert!(in_lanes > 200, "only {in_lanes} groups in lanes");
    }

    #[test]
    fn a_constant_image_has_the_chord_derivative_of_its_box() {
        // f = 1 on a square of side 2 (one pixel of size 2): a vertical-ish ray at x = a has
        // chord 2 / |u_y|, independent of a while inside; turning it about the origin far above
        // changes the chord and the crossing point: compare with differences of the exact chord
        let grid = ImageGrid::new(1, 1, 2.0).unwrap();
        let frame = GridFrame::new(&grid);
        let x = [1.0];
        let ray = Ray {
            origin: [0.2, 10.0],
            direction: unit(-std::f64::consts::FRAC_PI_2 + 0.01),
        };
        let m = ray_moments(&frame, &ray, &x);
        let fd = fd_moments(&frame, &ray, &x, 1e-7);
        assert!(
            (m[0] - fd[0]).abs() < 1e-7 && (m[1] - fd[1]).abs() < 1e-6,
            "{m:?} {fd:?}"
        );
        // a small tilt of a steep line through a box: pure shifts keep the chord (m0 = 0)
        assert!(m[0].abs() < 1e-12, "{m:?}");
    }
}
