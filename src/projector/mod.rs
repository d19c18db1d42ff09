//! Projectors: the fan-beam system matrix `A(p)` as a matrix-free operator and as a sparse matrix.
//!
//! Both share one exact ray kernel ([`siddon`]): entry `(i * n_rays + j, pixel)` of `A` is the
//! length (world units) of ray `j` of view `i` inside `pixel`, the line-intersection model of AIR
//! Tools and ASTRA's `line_fanflat`; [`Kernel::Joseph`] selects Joseph's interpolating kernel
//! instead (`with_kernel`, `build_with_kernel`). Rows are view-major, columns follow the image's row-major
//! pixel order ([`crate::geometry::ImageGrid`]).
//!
//! - [`MatrixFreeProjector`]: forward and exact adjoint traced on the fly, rayon-parallel over
//!   views, deterministic. The default for reconstruction, since geometry changes cost nothing.
//! - [`SparseProjector`]: the same matrix assembled once in CSR (sprs), for repeated solves with a
//!   fixed geometry or for export.
//! - [`CompactProjector`]: the same matrix with `f32` weights and `u16` column steps, half the
//!   bytes (about 6 per nonzero), for matrices that the `f64` form does not fit in memory; the
//!   products stay `f64` and agree with the `f64` matrix to `6e-8` relative.
//! - [`ViewProjector`]: the projection of one view with any [`ViewParams`], no matrix: the call the
//!   geometry fits make tens of thousands of times per sweep.
//!
//! The matrix-free projectors trace neighbouring rays of a view eight at a time in AVX-512 lanes,
//! or four in AVX2 lanes, where the processor has them (checked at run time; [`simd_enabled`],
//! [`simd_lanes`]), with the scalar kernel's operations in its order: results are bit for bit
//! those of the scalar path, which `TOMOCAL_NO_SIMD=1` selects (`TOMOCAL_NO_AVX512=1` caps the
//! lanes at four; for measurements, or to rule the lanes out).
//!
//! # Example
//! ```
//! use tomocal::geometry::{Detector, FanBeam, ImageGrid};
//! use tomocal::linop::{dot, AdjointCheck};
//! use tomocal::projector::{MatrixFreeProjector, SparseProjector};
//! use tomocal::{LinearOperator, Par};
//! let grid = ImageGrid::square(16)?;
//! let scan = FanBeam::from_degrees(&[0.0, 60.0, 120.0], 40.0, Detector::arc(23, 0.7)?)?;
//! let free = MatrixFreeProjector::new(grid, scan.clone())?;
//! let sparse = SparseProjector::build(grid, &scan, Par::Seq)?;
//! assert_eq!((free.nrows(), free.ncols()), (3 * 23, 256));
//! // the two forms are the same matrix ...
//! let x: Vec<f64> = (0..256).map(|i| (i % 7) as f64).collect();
//! let (mut y1, mut y2) = (vec![0.0; 69], vec![0.0; 69]);
//! free.apply(&x, &mut y1, Par::Seq);
//! sparse.apply(&x, &mut y2, Par::Seq);
//! assert!(y1.iter().zip(&y2).all(|(a, b)| (a - b).abs() < 1e-12));
//! // ... with an exact adjoint: <A x, y> = <x, A^T y>
//! let mut aty = vec![0.0; 256];
//! free.apply_adjoint(&y1, &mut aty, Par::Seq);
//! assert!((dot(&y1, &y1) - dot(&x, &aty)).abs() < 1e-9 * dot(&y1, &y1));
//! assert!(AdjointCheck::default().run("A", &free, Par::Seq)? < 1e-12);
//! # Ok::<(), tomocal::Error>(())
//! ```

mod derivative;
mod joseph;
mod lanes;
pub mod siddon;

mod compact;
mod matrix_free;
mod sparse;
mod strips;
mod transpose;
mod vec_projector;

pub use compact::CompactProjector;
pub use derivative::line_sensitivity;
#[cfg(test)]
pub(crate) use derivative::row_gradients_with;
pub(crate) use derivative::{rigid_fan_gradient, row_gradients};
pub use lanes::{simd_enabled, simd_lanes};
pub use matrix_free::MatrixFreeProjector;
pub use sparse::SparseProjector;
pub use vec_projector::VecProjector;

use crate::error::Result;
use crate::geometry::{check_source_outside, rotate_snap, Detector, ImageGrid, Ray, ViewParams};
use crate::linop::check_len;
use faer::Par;
use rayon::prelude::*;
use siddon::GridFrame;

/// How a ray samples the pixel image: the projector's discretization.
///
/// # Example
/// ```
/// use tomocal::geometry::{Detector, ImageGrid, ViewParams};
/// use tomocal::projector::{Kernel, ViewProjector};
/// let grid = ImageGrid::square(8)?;
/// // one detector pixel: the central ray, vertical along x = 0 in a view at 0 degrees
/// let line = ViewProjector::new(grid, Detector::flat(1, 1.0, 40.0)?)?;
/// let joseph = line.clone().with_kernel(Kernel::Joseph);
/// let v = ViewParams::from_degrees(0.0, 20.0);
/// let mut out = [0.0];
/// // a constant image: both give the chord, 8 pixels
/// for vp in [&line, &joseph] {
///     vp.forward_view(&v, &vec![1.0; 64], &mut out)?;
///     assert!((out[0] - 8.0).abs() < 1e-12);
/// }
/// // column 3 alone (x in [-1, 0]): x = 0 is half way between the centres of columns 3 and 4,
/// // so Joseph's kernel takes half of each of its 8 pixels
/// let column: Vec<f64> = (0..64).map(|i| if i % 8 == 3 { 1.0 } else { 0.0 }).collect();
/// joseph.forward_view(&v, &column, &mut out)?;
/// assert!((out[0] - 4.0).abs() < 1e-12);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Kernel {
    /// The exact length of the ray in each pixel (pixels as indicator functions): AIR Tools',
    /// IR Tools' and ASTRA's `line_fanflat` model. The default, and the only kernel of
    /// [`CompactProjector`] and of the SIMD lanes (Joseph's kernel runs scalar).
    #[default]
    LineIntersection,
    /// Joseph's method: pixel values as samples at their centres, interpolated linearly across
    /// the ray, one sample per pixel column (rows for steep rays) weighted by the ray's length
    /// per column (the model of ASTRA's GPU projectors). Its projection is continuous in the
    /// ray's position, where the line-intersection model's is a staircase along pixel rows.
    Joseph,
}

/// Projection of single views with arbitrary parameters on a fixed grid and detector.
///
/// # Example
/// ```
/// use tomocal::geometry::{Detector, ImageGrid, ViewParams};
/// use tomocal::projector::ViewProjector;
/// let grid = ImageGrid::square(8).unwrap();
/// let vp = ViewProjector::new(grid, Detector::arc(11, 0.8).unwrap()).unwrap();
/// let x = vec![1.0; 64];
/// let mut row = vec![0.0; 11];
/// vp.forward_view(&ViewParams::from_degrees(0.0, 20.0), &x, &mut row).unwrap();
/// // the central ray of a view at 0 degrees crosses the 8 x 8 image vertically: chord 8
/// assert!((row[5] - 8.0).abs() < 1e-12);
/// ```
#[derive(Debug, Clone)]
pub struct ViewProjector {
    grid: ImageGrid,
    detector: Detector,
    frame: GridFrame,
    reference: Vec<[f64; 2]>,
    kernel: Kernel,
}

impl ViewProjector {
    /// A projector for `grid` and `detector`.
    ///
    /// # Errors
    /// As [`Detector::validate`].
    pub fn new(grid: ImageGrid, detector: Detector) -> Result<Self> {
        detector.validate()?;
        Ok(Self {
            grid,
            detector,
            frame: GridFrame::new(&grid),
            reference: detector.reference_directions(),
            kernel: Kernel::default(),
        })
    }

    /// The same projector with `kernel`.
    pub fn with_kernel(mut self, kernel: Kernel) -> Self {
        self.kernel = kernel;
        self
    }

    /// The kernel (how rays sample the image).
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    /// The image grid.
    pub fn grid(&self) -> &ImageGrid {
        &self.grid
    }

    /// The detector.
    pub fn detector(&self) -> &Detector {
        &self.detector
    }

    /// Rays per view.
    pub fn n_rays(&self) -> usize {
        self.reference.len()
    }

    /// The rays of a view with parameters `view`.
    pub fn rays(&self, view: &ViewParams) -> Vec<Ray> {
        crate::geometry::view_rays(view, &self.reference)
    }

    /// `out[j] = (A(view) x)_j`: the projection of image `x` by one view (sequential).
    ///
    /// # Errors
    /// [`crate::Error::InvalidGeometry`] when the view's distance or angle is not finite or its
    /// source is not outside the image's circumscribed circle (the check costs a comparison).
    ///
    /// # Panics
    /// If `x.len() != grid.len()` or `out.len() != n_rays()`.
    #[track_caller]
    pub fn forward_view(&self, view: &ViewParams, x: &[f64], out: &mut [f64]) -> Result<()> {
        check_len("x", self.grid.len(), x.len());
        check_len("out", self.n_rays(), out.len());
        self.check_view(0, view)?;
        self.forward_view_unchecked(view, x, out);
        Ok(())
    }

    pub(crate) fn check_view(&self, index: usize, view: &ViewParams) -> Result<()> {
        if !view.angle.is_finite() {
            return Err(crate::Error::InvalidGeometry {
                view: Some(index),
                reason: format!("source angle {} is not finite", view.angle),
            });
        }
        check_source_outside(index, view.distance, self.grid.circumradius())
    }

    #[inline]
    pub(crate) fn forward_view_unchecked(&self, view: &ViewParams, x: &[f64], out: &mut [f64]) {
        let ray = self.ray_of(view);
        match self.kernel {
            Kernel::LineIntersection => {
                lanes::forward(&self.frame, ray, x, out, lanes::Width::best())
            }
            Kernel::Joseph => {
                for (j, o) in out.iter_mut().enumerate() {
                    *o = joseph::ray_sum(&self.frame, &ray(j), x);
                }
            }
        }
    }

    /// Ray `j` of a view with parameters `view` (the rotated reference direction from its source).
    #[inline]
    fn ray_of(&self, view: &ViewParams) -> impl Fn(usize) -> Ray + '_ {
        let (s, c) = view.sin_cos();
        let origin = view.source();
        move |j| Ray {
            origin,
            direction: rotate_snap(self.reference[j], s, c),
        }
    }

    /// The exact derivatives of one view's projection of `x` in its angle and its distance:
    /// `d_theta[j] = ∂(A(view) x)_j / ∂theta`, `d_r[j] = ∂(A(view) x)_j / ∂R` (sequential).
    /// Exact for either [`Kernel`] wherever it is differentiable (the line-intersection model
    /// everywhere but on rays through pixel corners, Joseph's but where a sample line meets a
    /// pixel centre and at 45 degrees); see `docs/geometry-models.md`.
    ///
    /// # Errors
    /// As [`ViewProjector::forward_view`].
    ///
    /// # Panics
    /// If `x.len() != grid.len()` or an output's length is not `n_rays()`.
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::{Detector, ImageGrid, ViewParams};
    /// use tomocal::projector::ViewProjector;
    /// let grid = ImageGrid::square(8).unwrap();
    /// let vp = ViewProjector::new(grid, Detector::arc(11, 0.8).unwrap()).unwrap();
    /// let x: Vec<f64> = (0..64).map(|i| ((i * 29) % 13) as f64).collect();
    /// let v = ViewParams::new(0.4, 20.0);
    /// let (mut dt, mut dr) = (vec![0.0; 11], vec![0.0; 11]);
    /// vp.view_jacobian(&v, &x, &mut dt, &mut dr).unwrap();
    /// let h = 1e-7;
    /// let (mut p, mut m) = (vec![0.0; 11], vec![0.0; 11]);
    /// vp.forward_view(&ViewParams::new(0.4 + h, 20.0), &x, &mut p).unwrap();
    /// vp.forward_view(&ViewParams::new(0.4 - h, 20.0), &x, &mut m).unwrap();
    /// for j in 0..11 {
    ///     let fd = (p[j] - m[j]) / (2.0 * h);
    ///     assert!((dt[j] - fd).abs() < 1e-5 * fd.abs().max(1.0), "ray {j}");
    /// }
    /// ```
    #[track_caller]
    pub fn view_jacobian(
        &self,
        view: &ViewParams,
        x: &[f64],
        d_theta: &mut [f64],
        d_r: &mut [f64],
    ) -> Result<()> {
        check_len("x", self.grid.len(), x.len());
        check_len("d_theta", self.n_rays(), d_theta.len());
        check_len("d_r", self.n_rays(), d_r.len());
        self.check_view(0, view)?;
        self.view_jacobian_unchecked(view, x, d_theta, d_r);
        Ok(())
    }

    pub(crate) fn view_jacobian_unchecked(
        &self,
        view: &ViewParams,
        x: &[f64],
        d_theta: &mut [f64],
        d_r: &mut [f64],
    ) {
        let ray = self.ray_of(view);
        let s = view.source();
        let r = s[0].hypot(s[1]);
        match self.kernel {
            Kernel::LineIntersection => {
                lanes::moments(&self.frame, &ray, x, self.n_rays(), true, |j, m| {
                    [d_theta[j], d_r[j]] = rigid_fan_gradient(m, &ray(j), r);
                })
            }
            Kernel::Joseph => {
                for j in 0..self.n_rays() {
                    let rj = ray(j);
                    let m = joseph::ray_moments(&self.frame, &rj, x);
                    [d_theta[j], d_r[j]] = rigid_fan_gradient(m, &rj, r);
                }
            }
        }
    }

    /// `out = sum_v A(views[v])^T y_v` (`y` view-major), by image strips (see `strips`).
    pub(crate) fn adjoint_views(&self, views: &[ViewParams], y: &[f64], out: &mut [f64], par: Par) {
        let n = self.n_rays();
        let rays_of = |v: usize| self.ray_of(&views[v]);
        match self.kernel {
            Kernel::LineIntersection => {
                strips::adjoint(&self.frame, views.len(), n, rays_of, y, out, par)
            }
            Kernel::Joseph => joseph::adjoint(&self.frame, views.len(), n, rays_of, y, out, par),
        }
    }
}

/// Number of entries of row `ray` (those [`trace_ray_into`] writes).
pub(crate) fn count_ray(frame: &GridFrame, ray: &Ray) -> usize {
    let mut k = 0usize;
    // branch-free: whether a band has one piece or two is a coin flip
    siddon::trace_bands(frame, ray, |_, la, _, lb| {
        k += (la > 0.0) as usize + (lb > 0.0) as usize
    });
    k
}

/// Row `ray`'s entries (pixel, world length) in traversal order, written to the front of
/// `idx` and `val` (resized as needed); returns their number. The same entries as
/// [`siddon::trace`] emits, stored without a branch per piece: every piece is written and
/// the position advances only past nonzero ones.
pub(crate) fn trace_ray_into(
    frame: &GridFrame,
    ray: &Ray,
    idx: &mut Vec<u32>,
    val: &mut Vec<f64>,
) -> usize {
    // at most two pieces per band and at most max(nx, ny) bands, plus one spare slot for the
    // write behind the last piece
    let cap = 2 * frame.nx.max(frame.ny) + 1;
    if idx.len() < cap {
        idx.resize(cap, 0);
        val.resize(cap, 0.0);
    }
    let h = frame.h;
    let mut pos = 0;
    siddon::trace_bands(frame, ray, |pa, la, pb, lb| {
        idx[pos] = pa as u32;
        val[pos] = la * h;
        pos += (la > 0.0) as usize;
        idx[pos] = pb as u32;
        val[pos] = lb * h;
        pos += (lb > 0.0) as usize;
    });
    pos
}

/// Number of view chunks for the deterministic adjoint: fixed by the problem (never by the thread
/// count), so sequential and parallel runs add the same numbers in the same order.
pub(crate) fn adjoint_chunks(n_views: usize, n_pixels: usize) -> usize {
    // At most 16 partial images and at most ~256 MiB of them.
    let memory_cap = (32 * 1024 * 1024 / n_pixels.max(1)).max(1);
    n_views.clamp(1, 16).min(memory_cap)
}

/// `out = sum_views A_view^T y_view`, where `scatter(view, out)` adds one view's contribution.
///
/// Views are split into [`adjoint_chunks`] contiguous chunks; each chunk accumulates into its own
/// partial image and the partials are summed in chunk order, for `Seq` and `Rayon` alike.
pub(crate) fn deterministic_adjoint(
    n_views: usize,
    out: &mut [f64],
    par: Par,
    scatter: impl Fn(usize, &mut [f64]) + Sync,
) {
    let n_pixels = out.len();
    let chunks = adjoint_chunks(n_views, n_pixels);
    let per = n_views.div_ceil(chunks);
    let range = |k: usize| k * per..((k + 1) * per).min(n_views);
    out.fill(0.0);
    if chunks == 1 {
        for v in 0..n_views {
            scatter(v, out);
        }
        return;
    }
    match par {
        Par::Seq => {
            let mut partial = vec![0.0; n_pixels];
            for v in range(0) {
                scatter(v, out);
            }
            for k in 1..chunks {
                partial.fill(0.0);
                for v in range(k) {
                    scatter(v, &mut partial);
                }
                out.iter_mut().zip(&partial).for_each(|(o, p)| *o += p);
            }
        }
        Par::Rayon(_) => {
            // chunk 0 goes straight into `out` (as in `Seq`), the others into fresh partials;
            // the sum below adds them in chunk order, so the result is that of `Seq`
            let (_, partials) = rayon::join(
                || {
                    for v in range(0) {
                        scatter(v, out);
                    }
                },
                || {
                    (1..chunks)
                        .into_par_iter()
                        .map(|k| {
                            let mut buf = vec![0.0; n_pixels];
                            for v in range(k) {
                                scatter(v, &mut buf);
                            }
                            buf
                        })
                        .collect::<Vec<Vec<f64>>>()
                },
            );
            out.par_chunks_mut(4096).enumerate().for_each(|(c, block)| {
                let start = c * 4096;
                for (i, o) in block.iter_mut().enumerate() {
                    let mut acc = *o;
                    for p in &partials {
                        acc += p[start + i];
                    }
                    *o = acc;
                }
            });
        }
    }
}

/// Runs `f(view, out_view)` for each view's slice of a view-major output.
pub(crate) fn for_each_view(
    out: &mut [f64],
    n_rays: usize,
    par: Par,
    f: impl Fn(usize, &mut [f64]) + Sync,
) {
    match par {
        Par::Seq => out
            .chunks_mut(n_rays)
            .enumerate()
            .for_each(|(i, o)| f(i, o)),
        Par::Rayon(_) => out
            .par_chunks_mut(n_rays)
            .enumerate()
            .for_each(|(i, o)| f(i, o)),
    }
}

/// The nonzeros of one row of `A`: `(pixel, length)` pairs (world units) of `ray` on `grid`,
/// sorted by pixel index.
///
/// # Errors
/// [`crate::Error::InvalidGeometry`] for a ray whose origin or direction is not finite, or
/// whose direction is zero (it has no line).
///
/// # Example
/// ```
/// use tomocal::geometry::{ImageGrid, Ray};
/// use tomocal::projector::ray_weights;
/// let grid = ImageGrid::square(2).unwrap();
/// // the diagonal from bottom-left to top-right crosses pixels 1 and 2, sqrt(2) each
/// let ray = Ray { origin: [-5.0, -5.0], direction: [0.5f64.sqrt(), 0.5f64.sqrt()] };
/// let w = ray_weights(&grid, &ray).unwrap();
/// assert_eq!(w.iter().map(|p| p.0).collect::<Vec<_>>(), [1, 2]);
/// assert!((w[0].1 - 2f64.sqrt()).abs() < 1e-14);
/// assert!(ray_weights(&grid, &Ray { origin: [0.0, 5.0], direction: [0.0, 0.0] }).is_err());
/// ```
pub fn ray_weights(grid: &ImageGrid, ray: &Ray) -> Result<Vec<(usize, f64)>> {
    let unit = unit_ray(ray)?;
    let frame = GridFrame::new(grid);
    let mut out = Vec::new();
    siddon::trace(&frame, &unit, |p, l| out.push((p, l * frame.h)));
    out.sort_by_key(|p| p.0);
    Ok(out)
}

/// `ray` with a unit direction.
///
/// # Errors
/// [`crate::Error::InvalidGeometry`] for a ray whose origin or direction is not finite, or whose
/// direction is zero (it has no line).
pub(crate) fn unit_ray(ray: &Ray) -> Result<Ray> {
    let n = ray.direction[0].hypot(ray.direction[1]);
    let finite = ray
        .origin
        .iter()
        .chain(&ray.direction)
        .all(|v| v.is_finite());
    if !(finite && n > 0.0 && n.is_finite()) {
        return Err(crate::Error::InvalidGeometry {
            view: None,
            reason: format!(
                "ray with origin {:?} and direction {:?} is not a line",
                ray.origin, ray.direction
            ),
        });
    }
    Ok(Ray {
        origin: ray.origin,
        direction: [ray.direction[0] / n, ray.direction[1] / n],
    })
}
