//! The variable-projection geometry step and the common-distance scan.
//!
//! The paper's geometry step fits each block's offsets against a *fixed* image. Early in a run the
//! image is blurred by the wrong geometry and that misfit is flat (it sends the angles to their
//! bounds), and the image cannot follow the geometry within one sweep, so the common part of the
//! distance offsets (a magnification, which the image absorbs by rescaling) crawls or runs away.
//!
//! Variable projection treats the image as a function of the geometry,
//! `phi(p) = min_x ||A(p) x - b||^2 + reg`, and takes Gauss-Newton steps on `phi` with
//! Kaufman's Jacobian: with `J` the Jacobian of `A(p) x` in `p` at the current `(x, p)` (block
//! diagonal: two columns per block, by central differences of single-view projections) and
//! `P = I - J J^+`, one step solves
//!
//! ```text
//! z = argmin ||P (A(p) z - b)||^2 + reg      (the configured linear solver on P A)
//! delta = J^+ (b - A(p) z),   p <- proj_bounds(p + delta)
//! ```
//!
//! which is the exact minimizer of the joint linearization `A(p) z + J delta ~ b` over
//! `(z, delta)` with `delta` unregularized. Each step costs one linear solve on `P A` (the
//! projector `P` costs two dot products per block and row block) plus `4 n_views` single-view
//! projections for `J`.
//!
//! Gauss-Newton still converges to a wrong *common* distance offset on some draws (all blocks
//! off by the same amount, the image rescaled to match, angles on their bounds). In the continuum
//! a common magnification is an exact gauge (docs/calibration.md, "The gauge"); the pixel grid of
//! the data's image breaks it with a narrow dip at the truth, a few tenths of a pixel wide, so
//! the [`CommonShiftScan`] looks for it: it samples shifts of all distance offsets on a grid fine
//! enough not to step over the dip, scores each by the misfit of the current image rescaled to
//! the shifted magnification (one projection each), and re-solves the image only for the best few
//! local minima. A shift is kept only when its re-solved misfit is clearly below the current one
//! ([`CommonShiftScan::accept_below`]).
//!
//! With many blocks (per-view offsets) a few blocks can start in the wrong valley of their own
//! misfit and stay there, and their misfit makes the image step's lambda rule regularize the
//! whole image more. The [`OutlierSearch`] moves such blocks, found by their misfit against the
//! current image, to the best point of a lattice over their bounds before the Gauss-Newton step.

use crate::error::{ensure_finite, Result};
use crate::geometry::{ImageGrid, ViewParams};
use crate::linop::{dot, norm2, LinearOperator};
use crate::projector::ViewProjector;
use crate::Par;
use rayon::prelude::*;
use std::ops::Range;

/// Options of the variable-projection geometry step ([`super::GeometryStep::VariableProjection`]).
///
/// | field | default | meaning |
/// |---|---|---|
/// | `fd_pixels` | 0.25 | central-difference step: how far it moves a ray at the image's circumradius, in pixels |
/// | `exact_jacobian` | `false` | the exact Jacobian instead of central differences |
/// | `scan` | `Some(default)` | the common-distance scan; `None` turns it off |
/// | `outliers` | `Some(default)` | the grid search for blocks whose misfit stands out; `None` turns it off |
///
/// # Example
/// ```
/// use tomocal::bcd::{BcdOptions, GeometryStep, VarProOptions};
/// use tomocal::bcd::{Bcd, BcdProblem};
/// use tomocal::observe::NoObserver;
/// use tomocal::problem::TestProblemOptions;
/// let o = VarProOptions::default();
/// assert_eq!((o.fd_pixels, o.exact_jacobian), (0.25, false));
/// assert!(o.scan.is_some() && o.outliers.is_some());
/// assert!(VarProOptions { fd_pixels: 0.0, ..o }.validate().is_err());
/// // the exact Jacobian instead of differences
/// let p = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///     ..Default::default()
/// }.build()?;
/// let exact = VarProOptions { exact_jacobian: true, outliers: None, ..o };
/// let options = BcdOptions {
///     max_iter: 3, geometry_step: GeometryStep::VariableProjection(exact), ..Default::default()
/// };
/// let bcd = Bcd::default().with_options(options);
/// let res = bcd.run(&BcdProblem::from_test(&p), &mut NoObserver)?;
/// assert!(p.bounds.contains(&res.offsets));
/// // the exact Jacobian evaluates no residual
/// assert!(res.history.iter().all(|r| r.nls_evals == 0));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VarProOptions {
    /// Central-difference step of the Jacobian, as the displacement (pixels) of a ray at the
    /// image's circumradius: `h_theta = fd_pixels * pixel / r_c`, `h_R = fd_pixels * pixel * R / r_c`.
    /// The line-intersection projector is piecewise linear in the geometry; a step of a fraction
    /// of a pixel averages over its kinks.
    pub fd_pixels: f64,
    /// Use the exact Jacobian ([`crate::projector::ViewProjector::view_jacobian`]) instead of
    /// central differences (`fd_pixels` is then unused).
    pub exact_jacobian: bool,
    /// The common-distance scan.
    pub scan: Option<CommonShiftScan>,
    /// The grid search for outlying blocks, before each Gauss-Newton step.
    pub outliers: Option<OutlierSearch>,
}

impl Default for VarProOptions {
    fn default() -> Self {
        Self {
            fd_pixels: 0.25,
            exact_jacobian: false,
            scan: Some(CommonShiftScan::default()),
            outliers: Some(OutlierSearch::default()),
        }
    }
}

impl VarProOptions {
    /// Checks the options.
    ///
    /// # Errors
    /// [`crate::Error::InvalidOption`] for a `fd_pixels` or `step_pixels` that is not positive and
    /// finite, an `accept_below` outside `(0, 1]`, a negative or non-finite `settled_below`, or a
    /// scan with `after_record == 0` or `candidates == 0`, and an outlier search with a `ratio`
    /// that is not above 1, a negative or non-finite `settled_below`, or fewer than 2 `grid`
    /// points.
    ///
    /// # Example
    /// ```
    /// use tomocal::bcd::{CommonShiftScan, VarProOptions};
    /// assert!(VarProOptions::default().validate().is_ok());
    /// let no_scan = VarProOptions { scan: None, ..Default::default() };
    /// assert!(no_scan.validate().is_ok());
    /// let bad = VarProOptions {
    ///     scan: Some(CommonShiftScan { accept_below: 2.0, ..Default::default() }),
    ///     ..Default::default()
    /// };
    /// assert!(bad.validate().is_err());
    /// ```
    pub fn validate(&self) -> Result<()> {
        let positive = |option: &'static str, v: f64| -> Result<()> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(crate::Error::InvalidOption {
                    option,
                    value: v.to_string(),
                    expected: "a positive finite number of pixels",
                })
            }
        };
        let settled = |option: &'static str, v: f64| -> Result<()> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(crate::Error::InvalidOption {
                    option,
                    value: v.to_string(),
                    expected: "a finite number >= 0",
                })
            }
        };
        positive("fd_pixels", self.fd_pixels)?;
        if let Some(s) = &self.scan {
            positive("step_pixels", s.step_pixels)?;
            if s.step_pixels < MIN_SCAN_STEP {
                return Err(crate::Error::InvalidOption {
                    option: "step_pixels",
                    value: s.step_pixels.to_string(),
                    expected: "at least 1e-4 pixels (the scan evaluates one shift per step)",
                });
            }
            if !(s.accept_below > 0.0 && s.accept_below <= 1.0) {
                return Err(crate::Error::InvalidOption {
                    option: "accept_below",
                    value: s.accept_below.to_string(),
                    expected: "a number in (0, 1]",
                });
            }
            settled("settled_below", s.settled_below)?;
            for (option, v) in [
                ("after_record", s.after_record),
                ("candidates", s.candidates),
            ] {
                if v == 0 {
                    return Err(crate::Error::InvalidOption {
                        option,
                        value: "0".into(),
                        expected: "at least 1",
                    });
                }
            }
        }
        if let Some(o) = &self.outliers {
            if !(o.ratio.is_finite() && o.ratio > 1.0) {
                return Err(crate::Error::InvalidOption {
                    option: "ratio",
                    value: o.ratio.to_string(),
                    expected: "a finite number > 1",
                });
            }
            settled("settled_below", o.settled_below)?;
            if !(2..=MAX_LATTICE).contains(&o.grid) {
                return Err(crate::Error::InvalidOption {
                    option: "grid",
                    value: o.grid.to_string(),
                    expected: "2 to 1001 points per axis",
                });
            }
        }
        Ok(())
    }
}

/// Largest lattice of the outlier search, per axis (its square is evaluated per block).
const MAX_LATTICE: usize = 1001;

/// Smallest grid spacing of the common-distance scan, in pixels.
const MIN_SCAN_STEP: f64 = 1e-4;

/// Most shifts the common-distance scan evaluates (one projection each).
pub(crate) const MAX_SCAN_SHIFTS: i64 = 1_000_000;

/// A grid search over the bounds of the blocks whose misfit stands out.
///
/// Gauss-Newton is local: a block that starts in the wrong valley of its own misfit (measured
/// per view at N = 128: one view 0.05 image widths and 0.14 degrees off, its misfit 6x the median
/// view's) stays there, and its misfit inflates the image step's GCV choice of lambda for the
/// whole image. Before each step, every block whose misfit against the current image exceeds
/// `ratio` times the median block's is evaluated on a `grid x grid` lattice over its bounds; it
/// moves to the best lattice point when that point fits better than where it is.
///
/// | field | default | meaning |
/// |---|---|---|
/// | `ratio` | 2 | a block is searched when its misfit exceeds this multiple of the median block's |
/// | `grid` | 11 | lattice points per axis over the block's bounds (2 to 1001) |
/// | `settled_below` | 0.05 | search only once the image's relative change is below this |
///
/// # Example
/// ```
/// use tomocal::bcd::{OutlierSearch, VarProOptions};
/// let strict = OutlierSearch { ratio: 3.0, ..Default::default() };
/// let options = VarProOptions { outliers: Some(strict), ..Default::default() };
/// assert!(options.validate().is_ok());
/// let one_point = OutlierSearch { grid: 1, ..Default::default() };
/// let bad = VarProOptions { outliers: Some(one_point), ..Default::default() };
/// assert!(bad.validate().is_err());
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutlierSearch {
    /// Misfit ratio over the median block that triggers the search.
    pub ratio: f64,
    /// Lattice points per axis.
    pub grid: usize,
    /// The search runs only once the relative change of the image is below this: against an
    /// image still blurred by the wrong geometry, every block's misfit is poor and a lattice
    /// point can win for the wrong reason.
    pub settled_below: f64,
}

impl Default for OutlierSearch {
    fn default() -> Self {
        Self {
            ratio: 2.0,
            grid: 11,
            settled_below: 0.05,
        }
    }
}

/// The best point of a `grid x grid` lattice over `[lower, upper]` (two offsets) for `misfit`,
/// with its value; ties keep the first point in row-major order.
pub(crate) fn lattice_minimum(
    lower: [f64; 2],
    upper: [f64; 2],
    grid: usize,
    mut misfit: impl FnMut([f64; 2]) -> Result<f64>,
) -> Result<([f64; 2], f64)> {
    let at = |j: usize, i: usize| lower[j] + (upper[j] - lower[j]) * i as f64 / (grid - 1) as f64;
    let mut best = ([lower[0], lower[1]], f64::INFINITY);
    for i in 0..grid {
        for j in 0..grid {
            let q = [at(0, i), at(1, j)];
            let m = misfit(q)?;
            if m < best.1 {
                best = (q, m);
            }
        }
    }
    Ok(best)
}

/// A grid search over a shift added to every distance offset (see the module docs).
///
/// | field | default | meaning |
/// |---|---|---|
/// | `settled_below` | 0.02 | scan once the image's relative change falls below this ... |
/// | `after_record` | 8 | ... or after this history record, whichever comes first |
/// | `step_pixels` | 0.25 | grid spacing, as the magnification change at the circumradius, in pixels (at least 1e-4) |
/// | `candidates` | 3 | local minima of the cheap score that get a full image solve |
/// | `accept_below` | 0.75 | keep a shift only if its misfit is below this fraction of the current one |
///
/// # Example
/// ```
/// use tomocal::bcd::{CommonShiftScan, VarProOptions};
/// use tomocal::bcd::{Bcd, BcdOptions, BcdProblem};
/// use tomocal::observe::NoObserver;
/// use tomocal::problem::TestProblemOptions;
/// let s = CommonShiftScan::default();
/// assert_eq!((s.after_record, s.candidates, s.accept_below), (8, 3, 0.75));
/// let none = CommonShiftScan { candidates: 0, ..s };
/// assert!(VarProOptions { scan: Some(none), ..Default::default() }.validate().is_err());
/// // in the default (nominal) gauge there is nothing to scan for: no record shifts
/// let p = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///     ..Default::default()
/// }.build()?;
/// let options = BcdOptions { max_iter: 3, ..Default::default() };
/// let bcd = Bcd::default().with_options(options);
/// let res = bcd.run(&BcdProblem::from_test(&p), &mut NoObserver)?;
/// assert!(res.history.iter().all(|r| r.common_shift.is_none()));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommonShiftScan {
    /// The scan runs once the relative change of the image falls below this: scanning before
    /// the relative offsets have settled would compare against a misfit that is still falling.
    pub settled_below: f64,
    /// The scan runs after this record at the latest.
    pub after_record: usize,
    /// Grid spacing `dc = step_pixels * pixel * R / r_c`.
    pub step_pixels: f64,
    /// How many candidate shifts get a full image solve.
    pub candidates: usize,
    /// A candidate is kept only when its re-solved misfit is below `accept_below` times the
    /// current misfit. At the true shift the misfit drops to near the noise level (measured on
    /// the appendix family: 0.29-0.44 of the current misfit); a marginal gain is more often a
    /// wrong local minimum found while the descent is still under way (one case: 0.88).
    pub accept_below: f64,
}

impl Default for CommonShiftScan {
    fn default() -> Self {
        Self {
            settled_below: 0.02,
            after_record: 8,
            step_pixels: 0.25,
            candidates: 3,
            accept_below: 0.75,
        }
    }
}

/// One block's Jacobian `J_k = Q_k R_k` (two columns, thin QR by Gram-Schmidt), supported on
/// the rows `rows` of the sinogram.
pub(crate) struct BlockQr {
    rows: Range<usize>,
    q: [Vec<f64>; 2],
    r: [f64; 3],
    rank: usize,
}

impl BlockQr {
    fn new(rows: Range<usize>, c0: Vec<f64>, c1: Vec<f64>) -> Self {
        let r11 = norm2(&c0);
        let n1 = norm2(&c1);
        let scale = r11.max(n1);
        // a block whose rays miss the image (or an all-zero image) carries no information
        if scale == 0.0 || !scale.is_finite() {
            return Self {
                rows,
                q: [c0, c1],
                r: [0.0; 3],
                rank: 0,
            };
        }
        // order the columns so the stronger one comes first; remember the swap in `r`
        let tiny = 1e-10 * scale;
        if r11 < tiny {
            // only the distance column: store it first, flag with r[1] = NaN to swap back
            let q1: Vec<f64> = c1.iter().map(|v| v / n1).collect();
            return Self {
                rows,
                q: [q1, c0],
                r: [n1, f64::NAN, 0.0],
                rank: 1,
            };
        }
        let q0: Vec<f64> = c0.iter().map(|v| v / r11).collect();
        let r12 = dot(&q0, &c1);
        let mut v = c1;
        v.iter_mut().zip(&q0).for_each(|(vi, qi)| *vi -= r12 * qi);
        let r22 = norm2(&v);
        if r22 < tiny {
            return Self {
                rows,
                q: [q0, v],
                r: [r11, r12, 0.0],
                rank: 1,
            };
        }
        v.iter_mut().for_each(|vi| *vi /= r22);
        Self {
            rows,
            q: [q0, v],
            r: [r11, r12, r22],
            rank: 2,
        }
    }

    /// `y_k <- (I - Q Q^T) y_k` on this block's rows.
    fn project_out(&self, y: &mut [f64]) {
        let yb = &mut y[self.rows.clone()];
        for q in &self.q[..self.rank] {
            let a = dot(yb, q);
            yb.iter_mut().zip(q).for_each(|(yi, qi)| *yi -= a * qi);
        }
    }

    /// `J_k^+ r` as `[dtheta, dR]`.
    fn solve(&self, r: &[f64]) -> [f64; 2] {
        let rb = &r[self.rows.clone()];
        match self.rank {
            0 => [0.0, 0.0],
            1 if self.r[1].is_nan() => [0.0, dot(rb, &self.q[0]) / self.r[0]],
            1 => [dot(rb, &self.q[0]) / self.r[0], 0.0],
            _ => {
                let d1 = dot(rb, &self.q[1]) / self.r[2];
                [(dot(rb, &self.q[0]) - self.r[1] * d1) / self.r[0], d1]
            }
        }
    }
}

/// A projector `P` applied in place (`y <- P y`): the complement of the geometry's directions.
pub(crate) trait ProjectOut: Sync {
    fn project_out(&self, y: &mut [f64]);
}

/// The block-diagonal `P = I - J J^+` of the (angle, distance) blocks.
impl ProjectOut for [BlockQr] {
    fn project_out(&self, y: &mut [f64]) {
        self.iter().for_each(|b| b.project_out(y));
    }
}

/// `P A` for a projector `P` ([`ProjectOut`]); its adjoint is `A^T P` (`P` is symmetric).
pub(crate) struct ProjectedOperator<'a, P: ProjectOut + ?Sized> {
    pub a: &'a dyn LinearOperator,
    pub p: &'a P,
}

impl<P: ProjectOut + ?Sized> ProjectedOperator<'_, P> {
    pub fn project_out(&self, y: &mut [f64]) {
        self.p.project_out(y);
    }
}

impl<P: ProjectOut + ?Sized> LinearOperator for ProjectedOperator<'_, P> {
    fn nrows(&self) -> usize {
        self.a.nrows()
    }
    fn ncols(&self) -> usize {
        self.a.ncols()
    }
    fn apply(&self, x: &[f64], out: &mut [f64], par: Par) {
        self.a.apply(x, out, par);
        self.project_out(out);
    }
    fn apply_adjoint(&self, y: &[f64], out: &mut [f64], par: Par) {
        let mut py = y.to_vec();
        self.project_out(&mut py);
        self.a.apply_adjoint(&py, out, par);
    }
}

/// The finite-difference steps `(h_theta, h_R)` for views at mean distance `r_mean`.
pub(crate) fn fd_steps(grid: &ImageGrid, r_mean: f64, fd_pixels: f64) -> (f64, f64) {
    let rc = grid.circumradius();
    let h = fd_pixels * grid.pixel_size();
    (h / rc, h * r_mean / rc)
}

/// The Jacobian blocks of `A(p) x` at `views` (the current geometry), one per parameter block:
/// by central differences with `steps = Some((h_theta, h_R))`, exact with `None`.
pub(crate) fn jacobian_blocks(
    kernel: &ViewProjector,
    views: &[ViewParams],
    block_views: &[Range<usize>],
    x: &[f64],
    steps: Option<(f64, f64)>,
    par: Par,
) -> Result<Vec<BlockQr>> {
    let n_rays = kernel.n_rays();
    let one = |range: &Range<usize>| -> Result<BlockQr> {
        let rows = range.start * n_rays..range.end * n_rays;
        let mut cols = [vec![0.0; rows.len()], vec![0.0; rows.len()]];
        let (mut plus, mut minus) = (vec![0.0; n_rays], vec![0.0; n_rays]);
        for (i, v) in views[range.clone()].iter().enumerate() {
            let out = i * n_rays..(i + 1) * n_rays;
            let Some((h_theta, h_r)) = steps else {
                let [c0, c1] = &mut cols;
                kernel.view_jacobian(v, x, &mut c0[out.clone()], &mut c1[out])?;
                continue;
            };
            // column 0: the angle, column 1: the distance
            for (col, (dt, dr), h) in [(0, (h_theta, 0.0), h_theta), (1, (0.0, h_r), h_r)] {
                kernel.forward_view(
                    &ViewParams::new(v.angle + dt, v.distance + dr),
                    x,
                    &mut plus,
                )?;
                kernel.forward_view(
                    &ViewParams::new(v.angle - dt, v.distance - dr),
                    x,
                    &mut minus,
                )?;
                cols[col][out.clone()]
                    .iter_mut()
                    .zip(plus.iter().zip(&minus))
                    .for_each(|(c, (p, m))| *c = (p - m) / (2.0 * h));
            }
        }
        let [c0, c1] = cols;
        ensure_finite("geometry Jacobian", &c0)?;
        ensure_finite("geometry Jacobian", &c1)?;
        Ok(BlockQr::new(rows, c0, c1))
    };
    let blocks: Vec<Result<BlockQr>> = match par {
        Par::Seq => block_views.iter().map(one).collect(),
        Par::Rayon(_) => block_views.par_iter().map(one).collect(),
    };
    blocks.into_iter().collect()
}

/// The Gauss-Newton increments `J^+ r` per block, flattened `[dtheta_0, dR_0, ...]`.
pub(crate) fn increments(blocks: &[BlockQr], r: &[f64]) -> Vec<f64> {
    blocks.iter().flat_map(|b| b.solve(r)).collect()
}

/// The image magnified by `factor` about the grid centre (bilinear; zero outside):
/// `out(s) = x(s / factor)`.
pub(crate) fn magnify(grid: &ImageGrid, x: &[f64], factor: f64) -> Vec<f64> {
    let (nx, ny) = (grid.nx(), grid.ny());
    let (cx, cy) = ((nx as f64 - 1.0) / 2.0, (ny as f64 - 1.0) / 2.0);
    let at = |r: isize, c: isize| -> f64 {
        if r < 0 || c < 0 || r as usize >= ny || c as usize >= nx {
            0.0
        } else {
            x[r as usize * nx + c as usize]
        }
    };
    let mut out = vec![0.0; x.len()];
    for row in 0..ny {
        let yr = (row as f64 - cy) / factor + cy;
        let (r0, ty) = (yr.floor(), yr - yr.floor());
        for col in 0..nx {
            let xc = (col as f64 - cx) / factor + cx;
            let (c0, tx) = (xc.floor(), xc - xc.floor());
            let (r0, c0) = (r0 as isize, c0 as isize);
            out[row * nx + col] = (1.0 - ty) * ((1.0 - tx) * at(r0, c0) + tx * at(r0, c0 + 1))
                + ty * ((1.0 - tx) * at(r0 + 1, c0) + tx * at(r0 + 1, c0 + 1));
        }
    }
    out
}

/// Indices of the strict local minima of `f` (ends count when below their one neighbour),
/// sorted by value.
pub(crate) fn local_minima(f: &[f64]) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..f.len())
        .filter(|&i| {
            let left = i == 0 || f[i] < f[i - 1];
            let right = i + 1 == f.len() || f[i] < f[i + 1];
            left && right
        })
        .collect();
    idx.sort_by(|&a, &b| f[a].total_cmp(&f[b]));
    idx
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;

    #[test]
    fn lattice_minimum_finds_the_best_lattice_point() {
        // a quadratic with its minimum at the lattice point (0.5, -1) of a 5 x 5 lattice over
        // [-1, 1] x [-2, 0]; the first of two equal values wins
        let f = |q: [f64; 2]| Ok((q[0] - 0.5).powi(2) + 3.0 * (q[1] + 1.0).powi(2));
        let (q, m) = lattice_minimum([-1.0, -2.0], [1.0, 0.0], 5, f).unwrap();
        assert_eq!((q, m), ([0.5, -1.0], 0.0));
        let flat = |_: [f64; 2]| Ok(1.0);
        assert_eq!(
            lattice_minimum([0.0, 0.0], [1.0, 1.0], 3, flat).unwrap(),
            ([0.0, 0.0], 1.0)
        );
        let failing = |_: [f64; 2]| {
            Err(crate::Error::InvalidOption {
                option: "x",
                value: String::new(),
                expected: "",
            })
        };
        assert!(lattice_minimum([0.0, 0.0], [1.0, 1.0], 2, failing).is_err());
    }

    #[test]
    fn block_qr_solves_the_least_squares_problem() {
        // J = [c0 c1] on rows 2..6 of an 8-row vector: J^+ r against the normal equations
        let c0 = vec![1.0, 2.0, -1.0, 0.5];
        let c1 = vec![0.3, -1.0, 2.0, 1.0];
        let r: Vec<f64> = (0..8).map(|i| (i as f64 * 0.7).sin()).collect();
        let b = BlockQr::new(2..6, c0.clone(), c1.clone());
        let d = b.solve(&r);
        let g = [
            [dot(&c0, &c0), dot(&c0, &c1)],
            [dot(&c0, &c1), dot(&c1, &c1)],
        ];
        let rhs = [dot(&c0, &r[2..6]), dot(&c1, &r[2..6])];
        let det = g[0][0] * g[1][1] - g[0][1] * g[1][0];
        let want = [
            (rhs[0] * g[1][1] - rhs[1] * g[0][1]) / det,
            (rhs[1] * g[0][0] - rhs[0] * g[1][0]) / det,
        ];
        assert!((d[0] - want[0]).abs() < 1e-12 && (d[1] - want[1]).abs() < 1e-12);
        // P r is orthogonal to both columns and leaves other rows alone
        let mut pr = r.clone();
        b.project_out(&mut pr);
        assert!(dot(&pr[2..6], &c0).abs() < 1e-12 && dot(&pr[2..6], &c1).abs() < 1e-12);
        assert_eq!(&pr[..2], &r[..2]);
        assert_eq!(&pr[6..], &r[6..]);
    }

    #[test]
    fn block_qr_handles_rank_deficiency() {
        let zero = BlockQr::new(0..3, vec![0.0; 3], vec![0.0; 3]);
        assert_eq!(zero.solve(&[1.0, 2.0, 3.0]), [0.0, 0.0]);
        // only the distance column is informative
        let only_r = BlockQr::new(0..3, vec![0.0; 3], vec![1.0, 0.0, 0.0]);
        assert_eq!(only_r.solve(&[2.0, 5.0, 5.0]), [0.0, 2.0]);
        // parallel columns: the first one takes it all
        let par = BlockQr::new(0..2, vec![1.0, 1.0], vec![2.0, 2.0]);
        let d = par.solve(&[1.0, 1.0]);
        assert!((d[0] - 1.0).abs() < 1e-12 && d[1] == 0.0);
    }

    #[test]
    fn projected_operator_is_p_times_a() {
        let a = Mat::<f64>::from_fn(6, 3, |i, j| ((i * 3 + j) as f64).cos());
        let blocks = vec![
            BlockQr::new(0..3, vec![1.0, 0.0, 1.0], vec![0.0, 1.0, 1.0]),
            BlockQr::new(3..6, vec![1.0, 2.0, 3.0], vec![1.0, 0.0, 0.0]),
        ];
        let op = ProjectedOperator {
            a: &a,
            p: blocks.as_slice(),
        };
        let x = [0.3, -1.2, 0.7];
        let mut want = vec![0.0; 6];
        a.apply(&x, &mut want, Par::Seq);
        op.project_out(&mut want);
        let mut got = vec![0.0; 6];
        op.apply(&x, &mut got, Par::Seq);
        assert_eq!(got, want);
        // adjointness of the composed operator
        let y: Vec<f64> = (0..6).map(|i| (i as f64).sin()).collect();
        let mut aty = vec![0.0; 3];
        op.apply_adjoint(&y, &mut aty, Par::Seq);
        assert!((dot(&got, &y) - dot(&x, &aty)).abs() < 1e-12);
    }

    #[test]
    fn magnify_by_one_is_the_identity_and_by_two_doubles_distances() {
        let grid = ImageGrid::square(9).unwrap();
        let x: Vec<f64> = (0..81).map(|i| i as f64).collect();
        assert_eq!(magnify(&grid, &x, 1.0), x);
        // a single bright pixel one step right of the centre moves two steps right
        let mut e = vec![0.0; 81];
        e[4 * 9 + 5] = 1.0;
        let m = magnify(&grid, &e, 2.0);
        assert!((m[4 * 9 + 6] - 1.0).abs() < 1e-12);
        assert!((m[4 * 9 + 5] - 0.5).abs() < 1e-12 && (m[4 * 9 + 7] - 0.5).abs() < 1e-12);
    }

    #[test]
    fn local_minima_are_sorted_by_value() {
        let f = [3.0, 1.0, 2.0, 0.5, 4.0, 4.5, 0.2];
        assert_eq!(local_minima(&f), vec![6, 3, 1]);
    }
}
