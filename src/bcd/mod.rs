//! Block coordinate descent: the image and the per-view geometry together.
//!
//! One BCD sweep is the map `g: x -> x'`:
//!
//! ```text
//! p' = argmin_{p in bounds} || A(p) x - b ||^2      (per block of views, in parallel)
//! x' = argmin_x || A(p') x - b ||^2 + regularization (the linear solver)
//! ```
//!
//! and BCD looks for its fixed point, accelerated by a [`FixedPointAccelerator`] (Meyer, Chung,
//! Nagy et al.). The driver owns the loop; the three components are generic:
//! `Bcd<L: LinearSolver, N: BoundedLeastSquares, A: FixedPointAccelerator>`.
//!
//! Counting follows the paper's code: `max_iter = 10` means the first reconstruction with the
//! starting geometry plus at most 9 accelerated steps, and the history has one record for each.
//!
//! Safeguards the paper's code lacked: an accelerated image whose data misfit is larger than the
//! plain sweep's is replaced by the plain sweep's image (and the accelerator's memory cleared);
//! every geometry estimate stays inside its bounds; non-finite values stop with an error naming the
//! stage; a run whose result fits the data worse than its start (judged at a fixed effort) returns
//! the start ([`BcdResult::kept_start`]).

mod model;
mod record;
mod refine;
mod residuals;
mod state;
mod varpro;

pub use model::{
    calibrate_model, calibrate_model_observed, ModelOptions, ModelProblem, ModelRecord,
    ModelResult, ModelStop,
};
pub use record::{BcdRecord, BcdResult, BcdStop, BlockOffset, Progress, TruthErrors};
pub use refine::{FinerGrid, Refine, AUTO_REFINE_SIDE};
pub use state::{BcdState, Checkpointing};
pub use varpro::{CommonShiftScan, OutlierSearch, VarProOptions};

use crate::accel::FixedPointAccelerator;
use crate::bounds::Bounds;
use crate::data::MeasuredScan;
use crate::error::{ensure_finite, ensure_len, Error, Result};
use crate::fbp::{Fbp, FbpOptions};
use crate::geometry::{FanBeam, ImageGrid, ParamLayout, ViewParams};
use crate::linear::LinearRecord;
use crate::linear::{LinearProblem, LinearSolver};
use crate::linop::{norm2, AdjointCheck, LinearOperator};
use crate::nonlinear::{BoundedLeastSquares, Residuals};
use crate::observe::{Control, NoObserver, Observer, ProgressEvent, Stage};
use crate::problem::{DataModel, TestProblem};
use crate::projector::{Kernel, MatrixFreeProjector, SparseProjector, ViewProjector};
use crate::Par;
use rayon::prelude::*;
use record::ErrorTracker;
use residuals::BlockResiduals;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Which vector the accelerator works on.
///
/// # Example
/// ```
/// use tomocal::bcd::{Bcd, BcdOptions, BcdProblem, FixedPointOn};
/// use tomocal::linear::HybridLsqr;
/// use tomocal::observe::NoObserver;
/// use tomocal::problem::TestProblemOptions;
/// use tomocal::{Anderson, ImplicitFiltering};
/// assert_eq!(BcdOptions::default().fixed_point, FixedPointOn::Image);
/// let p = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///     ..Default::default()
/// }.build()?;
/// // accelerating (image, geometry) together: the offsets are projected back onto the bounds
/// let options = BcdOptions { max_iter: 4, fixed_point: FixedPointOn::ImageAndGeometry,
///                            ..BcdOptions::paper() };
/// let bcd = Bcd::new(HybridLsqr::default(), ImplicitFiltering::default(), Anderson::default())
///     .with_options(options);
/// let res = bcd.run(&BcdProblem::from_test(&p), &mut NoObserver)?;
/// assert!(p.bounds.contains(&res.offsets));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FixedPointOn {
    /// The image alone (the paper's recommendation, the default): the geometry estimates are carried
    /// forward as warm starts.
    #[default]
    Image,
    /// The stacked vector (image, geometry offsets); accelerated offsets are projected onto the
    /// bounds. The paper's table 3 shows why this is worse.
    ImageAndGeometry,
    /// The stacked vector as the paper's old scripts did it: the accelerated offsets are kept
    /// **unprojected** as the reported estimate (and the next warm start, which the nonlinear
    /// solver projects). Offsets may leave the bounds; this exists only to reproduce the paper's
    /// table 3.
    ImageAndGeometryUnprojected,
}

/// How the geometry step updates the offsets.
///
/// # Example
/// ```
/// use tomocal::bcd::{Bcd, BcdOptions, BcdProblem, GeometryStep, VarProOptions};
/// use tomocal::observe::NoObserver;
/// use tomocal::problem::TestProblemOptions;
/// assert_eq!(GeometryStep::default(), GeometryStep::Auto(VarProOptions::default()));
/// let p = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///     ..Default::default()
/// }.build()?;
/// let run = |geometry_step| {
///     let options = BcdOptions { max_iter: 3, geometry_step, ..Default::default() };
///     Bcd::default().with_options(options).run(&BcdProblem::from_test(&p), &mut NoObserver)
/// };
/// // blocks of 4 views: the default is variable projection
/// let auto = run(GeometryStep::default())?;
/// let varpro = run(GeometryStep::VariableProjection(VarProOptions::default()))?;
/// assert_eq!(auto.offsets, varpro.offsets);
/// // the per-block fits spend residual evaluations of the nonlinear solver on every sweep
/// let per_block = run(GeometryStep::PerBlock)?;
/// assert!(per_block.history[1..].iter().all(|r| r.nls_evals > 0));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GeometryStep {
    /// The paper's step: each block's offsets fitted by the bounded nonlinear solver against the
    /// current image, in parallel. Cheap per sweep, but it cannot see how the image would change
    /// with the geometry, so it stalls or runs to the bounds when the first image is poor.
    PerBlock,
    /// One Gauss-Newton step of variable projection on `min_p min_x ||A(p) x - b||^2` (the image
    /// re-solved inside, see [`VarProOptions`]), with an optional scan of the common distance
    /// offset. It converges on block layouts where the per-block step fails (see
    /// `docs/calibration.md`). The bounded nonlinear solver is not used.
    VariableProjection(VarProOptions),
    /// The default: [`GeometryStep::VariableProjection`] with these options, except when every
    /// view is its own block on an image smaller than [`AUTO_VARPRO_SIDE`] pixels a side: then
    /// [`GeometryStep::PerBlock`]. Measured on honest data with the gauge anchored
    /// (`docs/calibration.md`, 10 seeds on each of four images, Anderson acceleration): per view
    /// at N = 64 the per-view fits succeed more often (35/40 against 31/40), at N = 128 variable
    /// projection does (30/40 against 26/40, and faster).
    Auto(VarProOptions),
}

/// The image side (pixels, the longer side) from which [`GeometryStep::Auto`] takes
/// variable-projection steps per view too: measured at 64 (per-view fits better) and 128
/// (variable projection better); the sizes between are not measured.
///
/// # Example
/// ```
/// use tomocal::bcd::{Bcd, BcdOptions, BcdProblem, GeometryStep, Refine, AUTO_VARPRO_SIDE};
/// use tomocal::observe::NoObserver;
/// use tomocal::problem::TestProblemOptions;
/// // per-view offsets on an 8-pixel image, far below the threshold: Auto fits view by view
/// let p = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 8,
///     ..Default::default()
/// }.build()?;
/// assert!(p.grid.nx() < AUTO_VARPRO_SIDE && p.layout.block_size() == 1);
/// let run = |geometry_step| {
///     let options = BcdOptions { max_iter: 2, geometry_step, refine: Refine::Off, ..Default::default() };
///     Bcd::default().with_options(options).run(&BcdProblem::from_test(&p), &mut NoObserver)
/// };
/// assert_eq!(run(GeometryStep::default())?.offsets, run(GeometryStep::PerBlock)?.offsets);
/// # Ok::<(), tomocal::Error>(())
/// ```
pub const AUTO_VARPRO_SIDE: usize = 128;

impl Default for GeometryStep {
    fn default() -> Self {
        GeometryStep::Auto(VarProOptions::default())
    }
}

/// How the image step applies `A(p)`.
///
/// An image solve applies `A(p)` and its adjoint tens of times for one geometry, so assembling
/// the matrix once pays: on the appendix problem (N = 64, single thread) a whole BCD run takes
/// 2.2-2.5x less time with the sparse matrix (see `docs/benchmarks.md`). The matrix and its
/// transpose cost 24 bytes per nonzero (measured: 25 MB at N = 64 with 180 views, 400 MB at N = 256).
///
/// # Example
/// ```
/// use tomocal::bcd::{BcdOptions, ImageOperator};
/// assert_eq!(BcdOptions::default().operator, ImageOperator::Sparse);
/// let lean = BcdOptions { operator: ImageOperator::MatrixFree, ..Default::default() };
/// assert!(lean.validate().is_ok());
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ImageOperator {
    /// Traced on the fly at every product (no memory beyond the image and the data).
    MatrixFree,
    /// Assembled as a sparse matrix with its transpose ([`SparseProjector::with_transpose`]) for
    /// every new geometry (the default).
    #[default]
    Sparse,
}

/// Options of [`Bcd`].
///
/// | field | default | meaning |
/// |---|---|---|
/// | `max_iter` | 10 | history records: the first reconstruction plus at most `max_iter - 1` steps |
/// | `stop_tol` | 1e-3 | stop when `||x_k - x_{k-1}|| / ||x_{k-1}|| < stop_tol` and the relative data misfit changed by less than `10 stop_tol` of itself |
/// | `geometry_step` | auto (variable projection; per-view fits per view below 128 pixels a side) | how the geometry is updated (the paper: per block) |
/// | `fixed_point` | image | accelerate the image alone, or (image, geometry) |
/// | `warm_start` | false | start each image solve from the previous image instead of zero (the paper's code: zero) |
/// | `safeguard` | true | reject an accelerated image whose data misfit exceeds the last iterate's |
/// | `operator` | sparse | how the image step applies `A(p)` (assembled once per geometry) |
/// | `adjoint_check` | none | a dot test of every operator an image or geometry step solves with |
/// | `first_image` | image step | the first record's image: the image step, or FBP ([`FirstImage`]) |
/// | `refine` | auto (per view, up to 512 pixels a side after refining) | last records on a 2x (from 128 px a side 1.5x) finer grid, Joseph's kernel below 128 px ([`Refine`]) |
/// | `kernel` | line intersection | how the projectors sample the image ([`Kernel`]; the refinement stage's is [`FinerGrid::kernel_for`]: Joseph's below 128 px a side) |
/// | `par` | all threads | parallelism of the geometry fits and the projections |
///
/// # Example
/// ```
/// use tomocal::bcd::{Bcd, BcdOptions, BcdProblem, BcdStop};
/// use tomocal::observe::NoObserver;
/// use tomocal::problem::TestProblemOptions;
/// let o = BcdOptions::default();
/// assert_eq!((o.max_iter, o.stop_tol, o.warm_start, o.safeguard), (10, 1e-3, false, true));
/// assert!(BcdOptions { max_iter: 0, ..o }.validate().is_err());
/// // max_iter counts records: 1 is the first reconstruction alone, with the starting geometry
/// let p = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///     ..Default::default()
/// }.build()?;
/// let one = Bcd::default().with_options(BcdOptions { max_iter: 1, ..o })
///     .run(&BcdProblem::from_test(&p), &mut NoObserver)?;
/// assert_eq!((one.history.len(), one.stop), (1, BcdStop::MaxIter));
/// assert_eq!(one.offsets, vec![0.0; 4]);
/// assert_eq!(one.x, one.x_initial);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BcdOptions {
    /// Maximum number of history records (see the table).
    pub max_iter: usize,
    /// Relative-change tolerance between two records: of the image, and (ten times looser) of the
    /// data misfit.
    pub stop_tol: f64,
    /// How the geometry step updates the offsets.
    pub geometry_step: GeometryStep,
    /// What the accelerator works on.
    pub fixed_point: FixedPointOn,
    /// Warm-start the linear solver from the previous image. Off by default: with hybrid LSQR the
    /// GCV stopping rule then ends each image solve after 3-4 iterations (the regularization acts
    /// on the update), and BCD stalls (spine N = 64, 8 records: image error 0.183 warm vs 0.051
    /// cold, floor 0.046; see docs/paper-comparison.md). Useful with FISTA or fixed-iteration
    /// solvers.
    pub warm_start: bool,
    /// Fall back to the plain sweep when acceleration raises the data misfit.
    pub safeguard: bool,
    /// How the image step applies `A(p)`.
    pub operator: ImageOperator,
    /// A dot test ([`AdjointCheck`]) of every operator the image step and the
    /// variable-projection step hand to the linear solver, before it solves (two forward and two
    /// adjoint products per trial and solve). A defect beyond its tolerance ends the run with
    /// [`Error::Interrupted`] naming the stage.
    pub adjoint_check: Option<AdjointCheck>,
    /// How the first record's image is made.
    pub first_image: FirstImage,
    /// Whether the run ends with records on a finer pixel grid.
    pub refine: Refine,
    /// How every projector of the run samples the image, the final image step's included (the
    /// refinement stage's is [`FinerGrid::kernel_for`]).
    pub kernel: Kernel,
    /// Parallelism.
    pub par: Par,
}

/// How BCD makes the first record's image, the one the first geometry step fits.
///
/// # Example
/// ```
/// use tomocal::bcd::{Bcd, BcdOptions, BcdProblem, FirstImage};
/// use tomocal::observe::NoObserver;
/// use tomocal::problem::TestProblemOptions;
/// let p = TestProblemOptions { n: 16, ..Default::default() }.build()?;
/// let options = BcdOptions { max_iter: 1, first_image: FirstImage::Fbp(Default::default()), ..Default::default() };
/// let res = Bcd::default().with_options(options).run(&BcdProblem::from_test(&p), &mut NoObserver)?;
/// let fbp = tomocal::fbp::reconstruct(&p.nominal, &p.grid, &p.b, &Default::default())?;
/// assert_eq!(res.x_initial, fbp);
/// assert_eq!(res.history[0].linear_iterations, 0);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum FirstImage {
    /// The image step (the configured linear solver) at the starting geometry. The default.
    #[default]
    ImageStep,
    /// Filtered back-projection at the starting geometry: one back-projection's cost. The
    /// image step takes over from the second record (see `docs/fbp.md` for whether it pays).
    Fbp(FbpOptions),
}

impl Default for BcdOptions {
    fn default() -> Self {
        Self {
            max_iter: 10,
            stop_tol: 1e-3,
            geometry_step: GeometryStep::default(),
            fixed_point: FixedPointOn::Image,
            warm_start: false,
            safeguard: true,
            operator: ImageOperator::Sparse,
            adjoint_check: None,
            first_image: FirstImage::ImageStep,
            refine: Refine::default(),
            kernel: Kernel::LineIntersection,
            par: Par::rayon(0),
        }
    }
}

impl BcdOptions {
    /// The paper's setting: the per-block geometry step and 10 records, everything else the
    /// default. With implicit filtering and Anderson this is the paper's appendix method.
    ///
    /// # Example
    /// ```
    /// use tomocal::bcd::{BcdOptions, GeometryStep};
    /// let o = BcdOptions::paper();
    /// assert_eq!((o.max_iter, o.geometry_step), (10, GeometryStep::PerBlock));
    /// ```
    pub fn paper() -> Self {
        Self {
            max_iter: 10,
            geometry_step: GeometryStep::PerBlock,
            ..Default::default()
        }
    }

    /// Checks the options.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for `max_iter == 0`, a negative or non-finite `stop_tol`, or
    /// invalid variable-projection, FBP or refinement options.
    pub fn validate(&self) -> Result<()> {
        if self.max_iter == 0 {
            return Err(Error::InvalidOption {
                option: "max_iter",
                value: "0".into(),
                expected: "at least 1",
            });
        }
        if !(self.stop_tol.is_finite() && self.stop_tol >= 0.0) {
            return Err(Error::InvalidOption {
                option: "stop_tol",
                value: self.stop_tol.to_string(),
                expected: "a finite number >= 0",
            });
        }
        if let GeometryStep::VariableProjection(v) | GeometryStep::Auto(v) = &self.geometry_step {
            v.validate()?;
        }
        if let FirstImage::Fbp(options) = &self.first_image {
            options.validate()?;
        }
        self.refine.validate()
    }
}

/// How the gauge of the rigid fan is anchored (`docs/calibration.md`, "The gauge").
///
/// A common magnification of every source distance with a common rotation of every source angle
/// (the image magnified and turned to match) leaves continuous data unchanged, so the data cannot
/// fix the common part of the offsets: something else must. A real scanner is anchored the same
/// way, by its nominal geometry or by an object of known size.
///
/// With `p` the offsets, `n_k` the views of block `k` and `w_k` the sum of their nominal source
/// distances, [`Gauge::Nominal`] keeps `sum_k n_k dtheta_k = 0` (no common rotation) and
/// `sum_k w_k dR_k = 0` (the least-squares common scale of the distances over the nominal ones
/// stays 1): after every geometry step the offsets are projected onto those two hyperplanes
/// (alternating with the bounds), so the geometry moves only orthogonally to the two gauge
/// directions, for blocks and per view alike.
///
/// # Example
/// ```
/// use tomocal::bcd::Gauge;
/// use tomocal::geometry::{ParamLayout, ViewParams};
/// use tomocal::Bounds;
/// let layout = ParamLayout::blocks(4, 2).unwrap();
/// let nominal = vec![ViewParams::new(0.0, 10.0); 4];
/// let bounds = Bounds::around(&[0.0; 4], &[1.0; 4]).unwrap();
/// let mut p = vec![0.2, 0.5, 0.4, 0.1]; // [dtheta_0, dR_0, dtheta_1, dR_1]
/// Gauge::Nominal.project(&mut p, &[0.0; 4], &layout, &nominal, &bounds);
/// assert!((p[0] + p[2]).abs() < 1e-12 && (p[1] + p[3]).abs() < 1e-12);
/// assert!((p[0] - p[2] + 0.2).abs() < 1e-12); // what the data see is kept
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Gauge {
    /// No common rotation and the nominal common scale (see the type's docs). The default.
    #[default]
    Nominal,
    /// Nothing anchored: the common offsets move freely (only an inverse-crime pixel signature
    /// or the bounds stop them). The common-distance scan runs only in this gauge.
    Free,
    /// Block `k`'s offsets stay at their start (`p0`, or zero).
    Reference(usize),
}

impl Gauge {
    /// The gauge that data made by `model` call for: [`Gauge::Free`] for
    /// [`DataModel::SameGrid`] (the inverse crime shows the common offsets), else
    /// [`Gauge::Nominal`].
    ///
    /// # Example
    /// ```
    /// use tomocal::bcd::Gauge;
    /// use tomocal::problem::DataModel;
    /// assert_eq!(Gauge::for_data(DataModel::SameGrid), Gauge::Free);
    /// assert_eq!(Gauge::for_data(DataModel::FineGrid { factor: 4 }), Gauge::Nominal);
    /// ```
    pub fn for_data(model: DataModel) -> Self {
        match model {
            DataModel::SameGrid => Gauge::Free,
            _ => Gauge::Nominal,
        }
    }

    /// Projects `p` onto the gauge's constraints and the bounds, alternating and ending with the
    /// bounds so that `p` always respects them. `start` is the run's starting offsets (for
    /// [`Gauge::Reference`]).
    pub fn project(
        &self,
        p: &mut [f64],
        start: &[f64],
        layout: &ParamLayout,
        nominal: &[ViewParams],
        bounds: &Bounds,
    ) {
        match *self {
            Gauge::Free => {}
            Gauge::Reference(k) => {
                p[2 * k] = start[2 * k];
                p[2 * k + 1] = start[2 * k + 1];
            }
            Gauge::Nominal => {
                // blocks have equal sizes, so the view-weighted mean angle is the plain mean
                let nb = layout.n_blocks();
                let w: Vec<f64> = (0..nb)
                    .map(|k| layout.views_of(k).map(|i| nominal[i].distance).sum::<f64>())
                    .collect();
                let ww: f64 = w.iter().map(|v| v * v).sum();
                for _ in 0..50 {
                    let mean = (0..nb).map(|k| p[2 * k]).sum::<f64>() / nb as f64;
                    let c = (0..nb).map(|k| w[k] * p[2 * k + 1]).sum::<f64>() / ww;
                    for k in 0..nb {
                        p[2 * k] -= mean;
                        p[2 * k + 1] -= c * w[k];
                    }
                    bounds.project(p);
                    let mean = (0..nb).map(|k| p[2 * k]).sum::<f64>() / nb as f64;
                    let c = (0..nb).map(|k| w[k] * p[2 * k + 1]).sum::<f64>() / ww;
                    if mean.abs() <= 1e-15 && (c * ww.sqrt()).abs() <= 1e-12 {
                        break;
                    }
                }
            }
        }
        bounds.project(p);
    }
}

/// What BCD solves: data, the nominal scan, how offsets map to views, and their bounds.
///
/// `x_true` and `p_true` are optional and only used to record errors per iteration.
///
/// # Example
/// ```
/// use tomocal::bcd::BcdProblem;
/// use tomocal::problem::TestProblemOptions;
/// use tomocal::Bounds;
/// let p = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///     ..Default::default()
/// }.build()?;
/// let problem = BcdProblem::from_test(&p);
/// assert!(problem.validate().is_ok());
/// assert_eq!((problem.x_true, problem.p0), (Some(&p.x_true[..]), None));
/// // distance bounds of +-12 would allow a source at 16 - 12 = 4, inside the image's circle
/// // (radius 4 sqrt 2)
/// let wide = Bounds::per_block(&p.layout, 0.01, 12.0)?;
/// let e = BcdProblem { bounds: &wide, ..problem }.validate().unwrap_err();
/// assert!(matches!(e, tomocal::Error::InvalidGeometry { view: Some(0), .. }));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy)]
pub struct BcdProblem<'a> {
    /// The image grid.
    pub grid: ImageGrid,
    /// The nominal scan (the geometry the offsets are relative to).
    pub nominal: &'a FanBeam,
    /// Blocks of views sharing one offset pair.
    pub layout: ParamLayout,
    /// The measured sinogram (view-major).
    pub b: &'a [f64],
    /// Bounds on the offsets `[dtheta_0, dR_0, ...]`.
    pub bounds: &'a Bounds,
    /// Starting offsets (zero when `None`).
    pub p0: Option<&'a [f64]>,
    /// The true image, for error records.
    pub x_true: Option<&'a [f64]>,
    /// The true offsets, for error records.
    pub p_true: Option<&'a [f64]>,
    /// How the gauge is anchored (default [`Gauge::Nominal`]).
    pub gauge: Gauge,
}

impl<'a> BcdProblem<'a> {
    /// The BCD problem of a test problem, with its truth attached for error records.
    ///
    /// The gauge follows the data model ([`Gauge::for_data`]): [`Gauge::Nominal`] for data a
    /// scanner could measure ([`crate::problem::DataModel::ExactLineIntegrals`], finer grids),
    /// [`Gauge::Free`] for data made by the same projector on the same grid
    /// (`DataModel::SameGrid`, the paper's and the default), which do show the common
    /// magnification and rotation (the inverse crime): holding those at the nominal would fit
    /// a wrong geometry. `.with_gauge(..)` overrides it.
    ///
    /// # Example
    /// ```
    /// use tomocal::bcd::{BcdProblem, Gauge};
    /// use tomocal::problem::{DataModel, TestProblemOptions};
    /// let paper = TestProblemOptions { n: 16, ..Default::default() }.build()?;
    /// assert_eq!(BcdProblem::from_test(&paper).gauge, Gauge::Free);
    /// let honest = TestProblemOptions { n: 16, data: DataModel::ExactLineIntegrals, ..Default::default() }
    ///     .build()?;
    /// assert_eq!(BcdProblem::from_test(&honest).gauge, Gauge::Nominal);
    /// # Ok::<(), tomocal::Error>(())
    /// ```
    pub fn from_test(p: &'a TestProblem) -> Self {
        Self {
            grid: p.grid,
            nominal: &p.nominal,
            layout: p.layout,
            b: &p.b,
            bounds: &p.bounds,
            p0: None,
            x_true: Some(&p.x_true),
            p_true: Some(&p.true_offsets),
            gauge: Gauge::for_data(p.options.data),
        }
    }

    /// The BCD problem of a measured scan: its sinogram, its stated geometry as the nominal,
    /// its suggested grid, `layout` for the unknowns and `bounds` on them (no truth; the default
    /// gauge, so the offsets come out anchored: no common rotation, the stated common scale).
    ///
    /// # Errors
    /// As [`BcdProblem::validate`]: a layout or bounds of the wrong size, non-finite data, bounds
    /// that allow a source inside the image.
    ///
    /// # Example
    /// ```
    /// use tomocal::bcd::{Bcd, BcdOptions, BcdProblem};
    /// use tomocal::data::{MeasuredScan, Reduction};
    /// use tomocal::geometry::ParamLayout;
    /// use tomocal::Bounds;
    /// let scan = MeasuredScan::load("tests/data/htc2022/ta", "sinogram_small.npy")?
    ///     .reduced(&Reduction { view_step: 4, pixel_bin: 4, grid_bin: 8 })?;
    /// let layout = ParamLayout::blocks(scan.n_views(), 6)?;
    /// let bounds = Bounds::per_block(&layout, 0.5f64.to_radians(), 4.0)?; // degrees, mm
    /// let problem = BcdProblem::measured(&scan, layout, &bounds)?;
    /// let res = Bcd::default().with_options(BcdOptions { max_iter: 2, ..Default::default() })
    ///     .run(&problem, &mut tomocal::observe::NoObserver)?;
    /// let blocks = res.block_offsets(&layout)?;
    /// assert_eq!(blocks.len(), 6);
    /// assert!(blocks.iter().all(|b| b.angle_deg.abs() <= 0.5 + 1e-12 && b.distance.abs() <= 4.0 + 1e-12));
    /// assert!(BcdProblem::measured(&scan, ParamLayout::blocks(scan.n_views(), 3)?, &bounds).is_err());
    /// # Ok::<(), tomocal::Error>(())
    /// ```
    pub fn measured(
        scan: &'a MeasuredScan,
        layout: ParamLayout,
        bounds: &'a Bounds,
    ) -> Result<Self> {
        let problem = Self {
            grid: scan.grid,
            nominal: &scan.geometry,
            layout,
            b: &scan.sinogram,
            bounds,
            p0: None,
            x_true: None,
            p_true: None,
            gauge: Gauge::default(),
        };
        problem.validate()?;
        Ok(problem)
    }

    /// The same problem started from offsets `p0` (checked by [`BcdProblem::validate`] when
    /// the run starts).
    ///
    /// # Example
    /// ```
    /// use tomocal::bcd::BcdProblem;
    /// let p = tomocal::problem::TestProblemOptions { n: 8, ..Default::default() }.build().unwrap();
    /// let start = vec![0.0; p.layout.n_params()];
    /// assert_eq!(BcdProblem::from_test(&p).with_start(&start).p0, Some(&start[..]));
    /// ```
    pub fn with_start(mut self, p0: &'a [f64]) -> Self {
        self.p0 = Some(p0);
        self
    }

    /// Checks lengths, finiteness, that the start lies in the bounds and that no point of the
    /// bounds puts a source inside the image's circumscribed circle.
    ///
    /// # Errors
    /// [`Error::DimensionMismatch`], [`Error::NonFinite`], [`Error::InvalidOption`] (a start
    /// outside the bounds, naming the index, the value and its bounds), [`Error::InvalidGeometry`].
    pub fn validate(&self) -> Result<()> {
        ensure_len(
            "views of the layout",
            self.nominal.n_views(),
            self.layout.n_views(),
        )?;
        ensure_len("data b", self.nominal.data_len(), self.b.len())?;
        ensure_finite("data b", self.b)?;
        crate::linear::ensure_finite_norm("data b", self.b)?;
        ensure_len("bounds", self.layout.n_params(), self.bounds.len())?;
        if let Some(p0) = self.p0 {
            ensure_len("p0", self.layout.n_params(), p0.len())?;
            ensure_finite("p0", p0)?;
            if let Some(i) = (0..p0.len())
                .find(|&i| !(self.bounds.lower()[i]..=self.bounds.upper()[i]).contains(&p0[i]))
            {
                return Err(Error::InvalidOption {
                    option: "p0",
                    value: format!(
                        "p0[{i}] = {} outside its bounds [{}, {}]",
                        p0[i],
                        self.bounds.lower()[i],
                        self.bounds.upper()[i]
                    ),
                    expected: "a start inside the bounds",
                });
            }
        }
        if let Some(x) = self.x_true {
            ensure_len("x_true", self.grid.len(), x.len())?;
        }
        if let Gauge::Reference(k) = self.gauge {
            if k >= self.layout.n_blocks() {
                return Err(Error::InvalidOption {
                    option: "gauge",
                    value: format!("Reference({k}) (of {} blocks)", self.layout.n_blocks()),
                    expected: "a reference block that exists",
                });
            }
        }
        if let Some(p) = self.p_true {
            ensure_len("p_true", self.layout.n_params(), p.len())?;
        }
        let rc = self.grid.circumradius();
        for (i, v) in self.nominal.views().iter().enumerate() {
            let k = self.layout.block_of(i);
            let nearest = v.distance + self.bounds.lower()[2 * k + 1];
            if nearest <= rc {
                return Err(Error::InvalidGeometry {
                    view: Some(i),
                    reason: format!(
                        "the distance bounds allow a source at {nearest}, inside the image's \
                         circumscribed circle of radius {rc}"
                    ),
                });
            }
        }
        Ok(())
    }

    /// A fingerprint of everything that determines a run's records (checked on resume).
    fn fingerprint(&self) -> u64 {
        let flat = |v: Option<&[f64]>, h: state::Fnv| match v {
            Some(v) => h.word(1).word(v.len() as u64).floats(v),
            None => h.word(0),
        };
        let views: Vec<f64> = self
            .nominal
            .views()
            .iter()
            .flat_map(|v| [v.angle, v.distance])
            .collect();
        let h = state::Fnv::new()
            .word(self.grid.nx() as u64)
            .word(self.grid.ny() as u64)
            .floats(&[self.grid.pixel_size()])
            .floats(&views)
            .bytes(format!("{:?}", self.nominal.detector()).as_bytes())
            .word(self.layout.n_blocks() as u64)
            .floats(self.b)
            .floats(self.bounds.lower())
            .floats(self.bounds.upper());
        let h = flat(self.p0, h);
        let h = flat(self.x_true, h);
        flat(self.p_true, h).finish()
    }

    /// The same problem with another gauge anchoring.
    ///
    /// # Example
    /// ```
    /// use tomocal::bcd::{BcdProblem, Gauge};
    /// let p = tomocal::problem::TestProblemOptions { n: 8, ..Default::default() }.build().unwrap();
    /// // same-grid data: from_test leaves the gauge free; anchor it at the nominal
    /// assert_eq!(BcdProblem::from_test(&p).gauge, Gauge::Free);
    /// let anchored = BcdProblem::from_test(&p).with_gauge(Gauge::Nominal);
    /// assert_eq!(anchored.gauge, Gauge::Nominal);
    /// ```
    pub fn with_gauge(mut self, gauge: Gauge) -> Self {
        self.gauge = gauge;
        self
    }

    /// The given start (`p0`, or zero), before the gauge.
    fn p_given(&self) -> Vec<f64> {
        self.p0
            .map(<[f64]>::to_vec)
            .unwrap_or_else(|| vec![0.0; self.layout.n_params()])
    }

    /// The start of a run: the given one projected onto the gauge.
    fn p_start(&self) -> Vec<f64> {
        let mut p = self.p_given();
        self.anchor(&mut p);
        p
    }

    /// Projects offsets onto the gauge and the bounds.
    fn anchor(&self, p: &mut [f64]) {
        self.gauge.project(
            p,
            &self.p_given(),
            &self.layout,
            self.nominal.views(),
            self.bounds,
        );
    }
}

/// The bounds of the first stage when its angles wait for the refinement stage
/// ([`FinerGrid::defer_angles`]); `None` when they do not.
fn first_stage_bounds(
    problem: &BcdProblem,
    stage: Option<(FinerGrid, ImageGrid)>,
) -> Result<Option<Bounds>> {
    match stage {
        Some((f, _)) if f.defer_angles => {
            // checked first: the start and the bounds must have the layout's length
            problem.validate()?;
            refine::angles_held(problem.bounds, &problem.p_given()).map(Some)
        }
        _ => Ok(None),
    }
}

/// The problem of the first stage: `problem` with the `held` bounds, if any.
fn first_stage<'a>(problem: &BcdProblem<'a>, held: Option<&'a Bounds>) -> BcdProblem<'a> {
    match held {
        Some(bounds) => BcdProblem { bounds, ..*problem },
        None => *problem,
    }
}

/// The BCD driver: a linear solver for the image, a bounded nonlinear solver for the geometry, and
/// a fixed-point accelerator for the sweep.
///
/// # Example
/// ```
/// use tomocal::accel::Anderson;
/// use tomocal::bcd::{Bcd, BcdOptions, BcdProblem};
/// use tomocal::linear::HybridLsqr;
/// use tomocal::nonlinear::ImplicitFiltering;
/// use tomocal::observe::NoObserver;
/// use tomocal::problem::TestProblemOptions;
/// let p = TestProblemOptions { n: 16, ..TestProblemOptions::appendix(1) }.build().unwrap();
/// let bcd = Bcd::new(HybridLsqr::default(), ImplicitFiltering::default(), Anderson::default())
///     .with_options(BcdOptions { max_iter: 3, ..Default::default() });
/// let res = bcd.run(&BcdProblem::from_test(&p), &mut NoObserver).unwrap();
/// assert!(res.history.len() <= 3);
/// assert!(p.bounds.contains(&res.offsets));
/// ```
#[derive(Debug, Clone)]
pub struct Bcd<L, N, A> {
    /// The image solver.
    pub linear: L,
    /// The geometry solver of [`GeometryStep::PerBlock`] (unused by the variable-projection step).
    pub nonlinear: N,
    /// The accelerator (cloned and reset at the start of each run).
    pub accel: A,
    /// Options.
    pub options: BcdOptions,
    /// Where to save checkpoints, if anywhere ([`Bcd::with_checkpoints`]).
    pub checkpoints: Option<Checkpointing>,
}

/// tomocal's default method: hybrid LSQR for the image, [`BcdOptions::default`]'s geometry step
/// (variable projection where it pays), no acceleration.
///
/// # Example
/// ```
/// let bcd = tomocal::Bcd::default();
/// assert_eq!(bcd.options, tomocal::BcdOptions::default());
/// ```
impl Default
    for Bcd<
        crate::linear::HybridLsqr,
        crate::nonlinear::ImplicitFiltering,
        crate::accel::NoAcceleration,
    >
{
    fn default() -> Self {
        Self::new(
            crate::linear::HybridLsqr::default(),
            crate::nonlinear::ImplicitFiltering::default(),
            crate::accel::NoAcceleration::new(),
        )
    }
}

impl<L, N, A> Bcd<L, N, A>
where
    L: LinearSolver,
    N: BoundedLeastSquares,
    A: FixedPointAccelerator + Clone,
{
    /// A driver with default options.
    pub fn new(linear: L, nonlinear: N, accel: A) -> Self {
        Self {
            linear,
            nonlinear,
            accel,
            options: BcdOptions::default(),
            checkpoints: None,
        }
    }

    /// Replaces the options.
    pub fn with_options(mut self, options: BcdOptions) -> Self {
        self.options = options;
        self
    }

    /// Runs BCD, reporting each record to `observer` (which may cancel: the run then ends with
    /// [`BcdStop::Cancelled`] and the state so far, resumable with [`Bcd::resume`]).
    ///
    /// # Errors
    /// Invalid options or problem (see [`BcdOptions::validate`], [`BcdProblem::validate`]), and
    /// [`Error::Interrupted`] when a stage fails mid-run (an error or a non-finite value from a
    /// component, or a panic in one): it names the stage and the record, and carries the state
    /// after the last accepted record.
    pub fn run(
        &self,
        problem: &BcdProblem,
        observer: &mut dyn Observer<BcdRecord>,
    ) -> Result<BcdResult> {
        let stage = self.refinement_for(problem)?;
        let held = first_stage_bounds(problem, stage)?;
        let first = first_stage(problem, held.as_ref());
        let mut staged = Staged::first(observer, stage.is_some());
        let run = self.drive(
            &first,
            None,
            &mut staged,
            &self.options,
            self.checkpoints.as_ref(),
            stage.is_none(),
        )?;
        self.refined(problem, run, stage, staged.to)
    }

    /// Continues a run from `state` (from [`BcdResult::state`], [`Error::Interrupted`] or
    /// [`BcdState::load`]): the records it makes are bit for bit those the uninterrupted run
    /// would have made (times aside), when the accelerator saved its memory (all built-in ones
    /// do). `max_iter` and `stop_tol` may differ from the first run's (to run longer); every
    /// other option, the components and the problem must be the same.
    ///
    /// # Errors
    /// As [`Bcd::run`], and [`Error::InvalidOption`] when `state` belongs to another problem or
    /// method (its fingerprints differ), has lengths that do not fit the problem, or holds memory
    /// of another accelerator.
    ///
    /// # Example
    /// ```
    /// use tomocal::bcd::{Bcd, BcdOptions, BcdProblem};
    /// use tomocal::observe::{from_fn, Control, NoObserver};
    /// use tomocal::{Anderson, ImplicitFiltering};
    /// use tomocal::linear::HybridLsqr;
    /// use tomocal::problem::TestProblemOptions;
    /// let p = TestProblemOptions { n: 16, ..TestProblemOptions::appendix(1) }.build()?;
    /// let bcd = Bcd::new(HybridLsqr::default(), ImplicitFiltering::default(), Anderson::default())
    ///     .with_options(BcdOptions { max_iter: 4, stop_tol: 0.0, ..Default::default() });
    /// let problem = BcdProblem::from_test(&p);
    /// let whole = bcd.run(&problem, &mut NoObserver)?;
    /// // stop after record 2, then resume
    /// let mut stop_at_2 = from_fn(|r: &tomocal::bcd::BcdRecord| {
    ///     if r.iter == 2 { Control::Stop } else { Control::Continue }
    /// });
    /// let part = bcd.run(&problem, &mut stop_at_2)?;
    /// let rest = bcd.resume(&problem, part.state(), &mut NoObserver)?;
    /// assert_eq!(rest.x, whole.x);
    /// assert_eq!(rest.offsets, whole.offsets);
    /// # Ok::<(), tomocal::Error>(())
    /// ```
    pub fn resume(
        &self,
        problem: &BcdProblem,
        state: BcdState,
        observer: &mut dyn Observer<BcdRecord>,
    ) -> Result<BcdResult> {
        let stage = self.refinement_for(problem)?;
        let held = first_stage_bounds(problem, stage)?;
        let first = first_stage(problem, held.as_ref());
        let mut staged = Staged::first(observer, stage.is_some());
        let run = self.drive(
            &first,
            Some(state),
            &mut staged,
            &self.options,
            self.checkpoints.as_ref(),
            stage.is_none(),
        )?;
        self.refined(problem, run, stage, staged.to)
    }

    /// The same driver, saving its state to `dir` after every `every`-th record and after the
    /// last ([`BcdState::save`]; resume with [`BcdState::load`] and [`Bcd::resume`]).
    pub fn with_checkpoints(mut self, dir: impl Into<std::path::PathBuf>, every: usize) -> Self {
        self.checkpoints = Some(Checkpointing {
            dir: dir.into(),
            every,
        });
        self
    }

    /// The refinement stage `problem` gets and its finer grid, made before the run starts so
    /// that bad options or an impossible grid fail first.
    fn refinement_for(&self, problem: &BcdProblem) -> Result<Option<(FinerGrid, ImageGrid)>> {
        self.options
            .refine
            .stage_for(problem)
            .map(|f| Ok((f, f.grid_for(&problem.grid)?)))
            .transpose()
    }

    /// The refinement stage `stage` after `run` (unless the observer cancelled it):
    /// [`FinerGrid::records`] records on the finer grid from `run`'s offsets, then the image step
    /// on the user's grid at the final offsets. Without a stage, `run` itself.
    fn refined(
        &self,
        problem: &BcdProblem,
        run: BcdResult,
        stage: Option<(FinerGrid, ImageGrid)>,
        observer: &mut dyn Observer<BcdRecord>,
    ) -> Result<BcdResult> {
        let Some((f, grid)) = stage else {
            return Ok(run);
        };
        if run.stop == BcdStop::Cancelled {
            observer.on_finish(&run.stop);
            return Ok(run);
        }
        let x_true = problem
            .x_true
            .map(|x| refine::sampled(&problem.grid, &grid, x));
        let fine_problem = BcdProblem {
            grid,
            p0: Some(&run.offsets),
            x_true: x_true.as_deref(),
            ..*problem
        };
        let options = refine::stage_options(&self.options, f, &problem.grid);
        let first = run.history.len();
        let mut staged = Staged {
            to: observer,
            by: first,
            after: run.elapsed,
            start: false,
            finish: false,
        };
        // an interruption in the refinement stage names its record in the whole run and carries
        // the first stage's final state: resuming from it runs the refinement again
        let fine = self
            .drive(&fine_problem, None, &mut staged, &options, None, false)
            .map_err(|e| match e {
                Error::Interrupted {
                    stage,
                    record,
                    cause,
                    ..
                } => Error::Interrupted {
                    stage: format!("refinement: {stage}"),
                    record: record + first,
                    cause,
                    last_state: Some(Box::new(run.last.clone())),
                },
                other => other,
            })?;
        let k = first + fine.history.len();
        // the first stage returned its last record's image, not the reconstruction (unless it
        // was cancelled, handled above): the image step on the user's grid at the final offsets
        let x = {
            let last = &run.last;
            let mut sweep = Sweep::new(self, self.options, problem, &mut *staged.to);
            sweep.record_no = k;
            within("final image step", k, last, || {
                sweep.solve_image(&fine.offsets, None)
            })?
        };
        staged.to.on_finish(&fine.stop);
        let mut history = run.history;
        history.extend(fine.history.into_iter().map(|mut r| {
            r.iter += first;
            r.elapsed += run.elapsed;
            r
        }));
        let views = problem
            .layout
            .apply(problem.nominal.views(), &fine.offsets)?;
        Ok(BcdResult {
            x,
            offsets: fine.offsets,
            views,
            x_initial: run.x_initial,
            history,
            stop: fine.stop,
            kept_start: run.kept_start && fine.kept_start,
            elapsed: run.elapsed + fine.elapsed,
            last: run.last,
        })
    }

    /// Fingerprint of everything a resumed run must share with the first: the components'
    /// names and the options, except `max_iter`, `stop_tol` and `par`.
    fn method_fingerprint(&self) -> u64 {
        let o = BcdOptions {
            max_iter: 1,
            stop_tol: 0.0,
            par: Par::Seq,
            ..self.options
        };
        state::Fnv::new()
            .bytes(self.linear.name().as_bytes())
            .word(0)
            .bytes(self.nonlinear.name().as_bytes())
            .word(0)
            .bytes(self.accel.name().as_bytes())
            .word(0)
            .bytes(format!("{o:?}").as_bytes())
            .finish()
    }

    /// One stage of a run. `image_needed`: whether the caller uses the returned image; when it
    /// does not (the first stage of a refined run, whose image the refinement stage re-solves,
    /// and the refinement stage, whose finer image is not returned) and the run was not
    /// cancelled, the last record's image is returned instead of the final image step's.
    fn drive(
        &self,
        problem: &BcdProblem,
        resume: Option<BcdState>,
        observer: &mut dyn Observer<BcdRecord>,
        options: &BcdOptions,
        checkpoints: Option<&Checkpointing>,
        image_needed: bool,
    ) -> Result<BcdResult> {
        options.validate()?;
        problem.validate()?;
        if let Some(c) = checkpoints {
            if c.every == 0 {
                return Err(Error::InvalidOption {
                    option: "checkpoint every",
                    value: "0".into(),
                    expected: "at least 1 record",
                });
            }
        }
        let fingerprint = [problem.fingerprint(), self.method_fingerprint()];
        let mut state = Sweep::new(self, *options, problem, observer);
        let tracker = ErrorTracker::new(problem);
        let mut accel = self.accel.clone();
        accel.reset();
        let start = Instant::now();

        let (mut x, mut p, x_initial, mut history, mut scanned, mut stop);
        // Whether `x` is the plain image step at `p` (an accelerated image is an extrapolation
        // that need not be the reconstruction for any geometry).
        let mut x_plain;
        match resume {
            None => {
                state.observer.on_start("bcd");
                // Record 1: the reconstruction with the starting geometry.
                p = problem.p_start();
                x = guarded("first image", 1, || state.first_image(&p))?;
                let first = guarded("record", 1, || {
                    state.record(1, &x, None, &p, &tracker, 0, start, (false, false))
                })?;
                x_initial = x.clone();
                x_plain = true;
                history = vec![first];
                scanned = false;
                let control = guarded("observer", 1, || Ok(state.observer.on_iter(&history[0])))?;
                stop = (control == Control::Stop).then_some(BcdStop::Cancelled);
            }
            Some(saved) => {
                saved.check_against(problem, fingerprint)?;
                match &saved.accel {
                    Some(memory) => accel.restore(memory)?,
                    None => accel.reset(),
                }
                state.observer.on_start("bcd (resumed)");
                state.elapsed_base = saved.history.last().map_or(Duration::ZERO, |r| r.elapsed);
                state.settled_change = saved.history.last().and_then(|r| r.rel_change);
                x = saved.x;
                x_plain = false;
                p = saved.offsets;
                x_initial = saved.x_initial;
                history = saved.history;
                scanned = saved.scanned;
                stop = None;
            }
        }
        // The state after the last accepted record: what a checkpoint saves, what an error
        // carries, and where a resumed run starts.
        let snapshot = |x: &[f64], p: &[f64], history: &[BcdRecord], scanned, accel: &A| BcdState {
            x: x.to_vec(),
            offsets: p.to_vec(),
            x_initial: x_initial.clone(),
            history: history.to_vec(),
            accel: accel.memory(),
            scanned,
            fingerprint,
        };
        let mut last = snapshot(&x, &p, &history, scanned, &accel);
        save_checkpoint(checkpoints, &last, false)?;

        let n = problem.grid.len();
        while stop.is_none() {
            // After a record: the common-distance scan when it is due, then the stopping rule.
            if history.len() >= 2 {
                let k = history.len();
                let mut converged = settled(&history[k - 2], &history[k - 1], options.stop_tol);
                if let Some(scan) = (!scanned)
                    .then(|| scan_due(options, &history, converged, problem.gauge))
                    .flatten()
                {
                    scanned = true;
                    state.p = p.clone();
                    let t = Instant::now();
                    let found = within("common-distance scan", k, &last, || {
                        state.common_shift_scan(&x, &scan)
                    })?;
                    state.geometry_time += t.elapsed();
                    if let Some((shift, q, xq)) = found {
                        x = xq;
                        x_plain = true;
                        p = q;
                        accel.reset();
                        converged = false;
                        state.pending_shift = Some(shift);
                    }
                }
                if converged {
                    stop = Some(BcdStop::RelChange);
                    break;
                }
            }
            if history.len() >= options.max_iter {
                stop = Some(BcdStop::MaxIter);
                break;
            }

            let k = history.len() + 1;
            state.reset_counters();
            state.p = p.clone();
            state.record_no = k;
            let (x_next, g_evals, fired) = within("accelerator", k, &last, || {
                let out = match options.fixed_point {
                    FixedPointOn::Image => {
                        let step = accel.step(&mut |xi, out| state.g_image(xi, out), &x)?;
                        (step.x, step.g_evals, step.safeguard.is_some())
                    }
                    FixedPointOn::ImageAndGeometry | FixedPointOn::ImageAndGeometryUnprojected => {
                        let mut z = x.clone();
                        z.extend_from_slice(&p);
                        let step = accel.step(&mut |zi, out| state.g_stacked(zi, out), &z)?;
                        let mut pz = step.x[n..].to_vec();
                        ensure_finite("accelerated offsets", &pz)?;
                        if options.fixed_point == FixedPointOn::ImageAndGeometry {
                            problem.anchor(&mut pz);
                        }
                        state.p = pz;
                        (step.x[..n].to_vec(), step.g_evals, step.safeguard.is_some())
                    }
                };
                ensure_finite("accelerated image", &out.0)?;
                Ok(out)
            })?;
            // Safeguard: an accelerated image whose data misfit is larger than the last accepted
            // iterate's is replaced by the plain sweep's image, and the accelerator restarts.
            // (Comparing with the plain image at the same geometry would reject almost every
            // step: the plain image is the regularized least-squares fit for that geometry.)
            let mut x_next = x_next;
            let mut rejected = false;
            let previous = history.last().map_or(f64::INFINITY, |r| r.rel_residual);
            let plain = state.last_plain.take();
            if options.safeguard {
                if let Some((plain_x, _)) = &plain {
                    let b_norm = norm2(problem.b).max(f64::MIN_POSITIVE);
                    let worse = *plain_x != x_next
                        && within("safeguard", k, &last, || state.misfit(&state.p, &x_next))?
                            / b_norm
                            > previous;
                    if worse {
                        x_next = plain_x.clone();
                        accel.reset();
                        rejected = true;
                    }
                }
            }
            p = state.p.clone();
            x_plain = plain.is_some_and(|(plain_x, plain_p)| plain_x == x_next && plain_p == p);
            let rec = within("record", k, &last, || {
                state.record(
                    k,
                    &x_next,
                    Some(&x),
                    &p,
                    &tracker,
                    g_evals,
                    start,
                    (fired, rejected),
                )
            })?;
            x = x_next;
            state.settled_change = rec.rel_change;
            history.push(rec);
            let control = within("observer", k, &last, || {
                Ok(state.observer.on_iter(history.last().expect("just pushed")))
            })?;
            last = snapshot(&x, &p, &history, scanned, &accel);
            if control == Control::Stop {
                stop = Some(BcdStop::Cancelled);
            } else {
                save_checkpoint(checkpoints, &last, false)?;
            }
        }
        let stop = stop.expect("the loop ends with a stop reason");
        save_checkpoint(checkpoints, &last, true)?;
        // The image returned is the reconstruction at the returned geometry.
        let image_needed = image_needed || stop == BcdStop::Cancelled;
        if !x_plain && image_needed {
            let k = history.len();
            x = within("final image step", k, &last, || state.solve_image(&p, None))?;
        }
        // A scan whose geometry was already right keeps it: when the start fits the data better
        // than the result (both judged at the same fixed effort), the start is returned.
        let k = history.len();
        let start_p = problem.p_start();
        let mut kept_start = false;
        if start_p != p {
            let par = options.par;
            let mut judge = |q: &[f64]| -> Result<f64> {
                let a = state.operator(q)?;
                judged_misfit(a.as_ref(), problem.b, JUDGE_ITERATIONS, par)
            };
            let at_end = within("final comparison", k, &last, || judge(&p))?;
            let at_start = within("final comparison", k, &last, || judge(&start_p))?;
            if at_start < at_end {
                (p, x, kept_start) = (start_p, x_initial.clone(), true);
                if options.first_image != FirstImage::ImageStep && image_needed {
                    // the start's reconstruction, not its quick first image
                    x = within("final image step", k, &last, || state.solve_image(&p, None))?;
                }
            }
        }
        state.observer.on_finish(&stop);
        let views = problem.layout.apply(problem.nominal.views(), &p)?;
        Ok(BcdResult {
            x,
            offsets: p,
            views,
            x_initial,
            history,
            stop,
            kept_start,
            elapsed: state.elapsed_base + start.elapsed(),
            last,
        })
    }
}

/// The scan's options when the common-distance scan is due after the last record of
/// `history`: the image has settled, the run has converged, or the record limit of the scan
/// is reached, and a record is left to use its result.
fn scan_due(
    options: &BcdOptions,
    history: &[BcdRecord],
    converged: bool,
    gauge: Gauge,
) -> Option<CommonShiftScan> {
    let (GeometryStep::VariableProjection(VarProOptions {
        scan: Some(scan), ..
    })
    | GeometryStep::Auto(VarProOptions {
        scan: Some(scan), ..
    })) = options.geometry_step
    else {
        return None;
    };
    // the scan searches along the gauge: with the gauge anchored there is nothing to find
    if gauge != Gauge::Free {
        return None;
    }
    let settled = history
        .last()
        .and_then(|r| r.rel_change)
        .is_some_and(|c| c < scan.settled_below);
    let due = history.len() >= scan.after_record || settled || converged;
    (due && history.len() < options.max_iter).then_some(scan)
}

/// The stopping rule between two successive records: the image's relative change below `tol`,
/// and the data misfit's below `10 tol`. Why the misfit: an image step that barely moves while the
/// geometry still does is not convergence (per view, Shepp-Logan N = 128, seed 49: the image
/// changed by 0.03% at record 4 while the misfit fell 3.5%, at 12 times the noise; stopping there
/// ended the run 2.2 times the floor). Why ten times looser: the misfit of a converged run still
/// moves with each record's regularization choice, and the rule is meant to catch a geometry in
/// motion, not that.
fn settled(before: &BcdRecord, now: &BcdRecord, tol: f64) -> bool {
    let (a, b) = (before.rel_residual, now.rel_residual);
    // `<=`: an exact fit (misfit 0 twice) has settled
    now.rel_change.is_some_and(|c| c < tol) && (a - b).abs() <= 10.0 * tol * a.max(b)
}

/// Saves `state` when a checkpoint is due (every `every` records, and at the end).
fn save_checkpoint(
    checkpoints: Option<&Checkpointing>,
    state: &BcdState,
    at_end: bool,
) -> Result<()> {
    match checkpoints {
        Some(c) if at_end || state.records().is_multiple_of(c.every) => state.save(&c.dir),
        _ => Ok(()),
    }
}

/// One stage's view of the run's observer: with a refinement stage the observer sees one start,
/// one finish, and record numbers that run on across the stages.
struct Staged<'s> {
    to: &'s mut dyn Observer<BcdRecord>,
    /// Added to the stage's record numbers.
    by: usize,
    /// Added to the stage's elapsed times (the earlier stages' time), so that the observer sees
    /// the times the result's history holds.
    after: Duration,
    /// Whether the stage's start and finish are passed on.
    start: bool,
    finish: bool,
}

impl<'s> Staged<'s> {
    /// The first stage: its finish is held back when a refinement stage follows.
    fn first(to: &'s mut dyn Observer<BcdRecord>, refined: bool) -> Self {
        Self {
            to,
            by: 0,
            after: Duration::ZERO,
            start: true,
            finish: !refined,
        }
    }
}

impl Observer<BcdRecord> for Staged<'_> {
    fn on_start(&mut self, solver: &str) {
        if self.start {
            self.to.on_start(solver);
        }
    }
    fn on_iter(&mut self, record: &BcdRecord) -> Control {
        if self.by == 0 {
            return self.to.on_iter(record);
        }
        let mut r = *record;
        r.iter += self.by;
        r.elapsed += self.after;
        self.to.on_iter(&r)
    }
    fn on_finish(&mut self, stop: &dyn std::fmt::Display) {
        if self.finish {
            self.to.on_finish(stop);
        }
    }
    fn on_progress(&mut self, event: &ProgressEvent) {
        let mut moved = *event;
        match &mut moved {
            ProgressEvent::LinearIteration { record, .. }
            | ProgressEvent::BlocksFitted { record, .. } => *record += self.by,
        }
        self.to.on_progress(&moved)
    }
}

/// Forwards a linear solve's iterations to the run's observer as [`ProgressEvent`]s.
struct LinearProgress<'s> {
    to: &'s mut dyn Observer<BcdRecord>,
    record: usize,
    stage: Stage,
}

impl<'s> LinearProgress<'s> {
    fn new(to: &'s mut dyn Observer<BcdRecord>, record: usize, stage: Stage) -> Self {
        Self { to, record, stage }
    }
}

impl Observer<LinearRecord> for LinearProgress<'_> {
    fn on_iter(&mut self, r: &LinearRecord) -> Control {
        self.to.on_progress(&ProgressEvent::LinearIteration {
            record: self.record,
            stage: self.stage,
            iteration: r.iter,
        });
        Control::Continue
    }
}

/// CGLS iterations of the fixed-effort reconstruction that compares geometries at the end of a
/// run ([`BcdResult::kept_start`]).
///
/// # Example
/// ```
/// use tomocal::bcd::{ModelOptions, JUDGE_ITERATIONS};
/// use tomocal::linear::{Cgls, CglsOptions, LinearProblem, LinearSolver, LinearStop};
/// use tomocal::observe::NoObserver;
/// use tomocal::problem::TestProblemOptions;
/// // the same effort ranks geometries in a model calibration by default
/// assert_eq!(ModelOptions::default().judge_iterations, JUDGE_ITERATIONS);
/// // a fixed effort: CGLS with no stopping rule runs exactly that many iterations
/// let p = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///     ..Default::default()
/// }.build()?;
/// let a = p.nominal_operator()?;
/// let fixed = CglsOptions { max_iter: JUDGE_ITERATIONS, ne_tol: 0.0, ..Default::default() };
/// let cgls = Cgls::new(fixed)?;
/// let info = cgls.solve(&LinearProblem::new(&a, &p.b), &mut NoObserver)?.info;
/// assert_eq!((info.iterations, info.stop), (JUDGE_ITERATIONS, LinearStop::MaxIter));
/// # Ok::<(), tomocal::Error>(())
/// ```
pub const JUDGE_ITERATIONS: usize = 30;

/// The misfit `||A z - b|| / ||b||` of a fixed-effort reconstruction: `iterations` CGLS iterations
/// from zero with no stopping rule. Unlike the image step's own misfit (whose regularization
/// choice moves from one geometry to the next), it compares two geometries: the same effort on
/// each (see `docs/geometry-models.md`, "Calibrating a model").
pub(crate) fn judged_misfit(
    a: &dyn LinearOperator,
    b: &[f64],
    iterations: usize,
    par: Par,
) -> Result<f64> {
    use crate::linear::{Cgls, CglsOptions};
    let cgls = Cgls::new(CglsOptions {
        max_iter: iterations,
        ne_tol: 0.0,
        ..Default::default()
    })?;
    let z = cgls
        .solve(&LinearProblem::new(a, b).with_par(par), &mut NoObserver)?
        .x;
    ensure_finite("fixed-effort reconstruction", &z)?;
    let mut r = vec![0.0; a.nrows()];
    a.apply(&z, &mut r, par);
    r.iter_mut().zip(b).for_each(|(u, v)| *u -= v);
    Ok(norm2(&r) / norm2(b).max(f64::MIN_POSITIVE))
}

/// Runs one stage of record `record`, turning its error or panic into [`Error::Interrupted`]
/// (with no state: the caller fills it in, see [`within`]).
fn guarded<T>(stage: &str, record: usize, f: impl FnOnce() -> Result<T>) -> Result<T> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)) {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(interrupted(stage, record, e)),
        Err(panic) => Err(interrupted(stage, record, panicked(panic))),
    }
}

/// [`guarded`], with the last accepted state attached to the error.
fn within<T>(
    stage: &str,
    record: usize,
    last: &BcdState,
    f: impl FnOnce() -> Result<T>,
) -> Result<T> {
    guarded(stage, record, f).map_err(|e| match e {
        Error::Interrupted {
            stage,
            record,
            cause,
            last_state: None,
        } => Error::Interrupted {
            stage,
            record,
            cause,
            last_state: Some(Box::new(last.clone())),
        },
        other => other,
    })
}

/// `e` as [`Error::Interrupted`] at `stage`, unless an inner stage already named itself.
fn interrupted(stage: &str, record: usize, e: Error) -> Error {
    match e {
        e @ Error::Interrupted { .. } => e,
        cause => Error::Interrupted {
            stage: stage.to_string(),
            record,
            cause: Box::new(cause),
            last_state: None,
        },
    }
}

/// The message of a caught panic.
fn panicked(panic: Box<dyn std::any::Any + Send>) -> Error {
    let message = panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "(a panic without a text message)".into());
    Error::Panicked { message }
}

/// The residual of block `k` against image `x`, as a function of the block's two offsets.
fn block_residuals<'s>(
    problem: &'s BcdProblem<'_>,
    kernel: &'s ViewProjector,
    x: &'s [f64],
    k: usize,
) -> BlockResiduals<'s> {
    let views = problem.layout.views_of(k);
    let n_rays = problem.nominal.n_rays();
    BlockResiduals {
        kernel,
        nominal: &problem.nominal.views()[views.clone()],
        x,
        b: &problem.b[views.start * n_rays..views.end * n_rays],
    }
}

/// A common distance shift the scan kept: (shift, offsets, re-solved image).
type ShiftFound = (f64, Vec<f64>, Vec<f64>);

/// The mutable state of one run: current offsets, the last plain sweep, counters and timers.
struct Sweep<'a, 'p, 'o, L, N, A> {
    bcd: &'a Bcd<L, N, A>,
    /// The options of this stage (the driver's, or the refinement stage's).
    options: BcdOptions,
    /// The run's observer: records go to it from the driver, progress from the steps.
    observer: &'o mut dyn Observer<BcdRecord>,
    problem: &'a BcdProblem<'p>,
    p: Vec<f64>,
    /// The last plain image step's image and the offsets it was solved at.
    last_plain: Option<(Vec<f64>, Vec<f64>)>,
    pending_shift: Option<f64>,
    nls_evals: usize,
    /// Blocks moved by the outlier search since the last record.
    reseeded: usize,
    /// The last record's relative image change.
    settled_change: Option<f64>,
    linear_iterations: usize,
    reg_param: Option<f64>,
    geometry_time: Duration,
    image_time: Duration,
    /// Time spent before a resumed run started (added to the records' `elapsed`).
    elapsed_base: Duration,
    /// The record being computed (for error messages).
    record_no: usize,
    /// The last operator built and the offsets it was built for: the variable-projection step
    /// at `p_k` needs the operator the image step at `p_k` has just assembled.
    cached: Option<(Vec<f64>, Arc<dyn LinearOperator>)>,
    /// The last sparse operator (also in `cached`), whose memory the next assembly reuses.
    last_sparse: Option<Arc<SparseProjector>>,
}

impl<'a, 'p, 'o, L, N, A> Sweep<'a, 'p, 'o, L, N, A>
where
    L: LinearSolver,
    N: BoundedLeastSquares,
{
    fn new(
        bcd: &'a Bcd<L, N, A>,
        options: BcdOptions,
        problem: &'a BcdProblem<'p>,
        observer: &'o mut dyn Observer<BcdRecord>,
    ) -> Self {
        Self {
            bcd,
            options,
            observer,
            problem,
            p: problem.p_start(),
            last_plain: None,
            pending_shift: None,
            nls_evals: 0,
            reseeded: 0,
            settled_change: None,
            linear_iterations: 0,
            reg_param: None,
            geometry_time: Duration::ZERO,
            image_time: Duration::ZERO,
            elapsed_base: Duration::ZERO,
            record_no: 1,
            cached: None,
            last_sparse: None,
        }
    }

    fn reset_counters(&mut self) {
        self.nls_evals = 0;
        self.reseeded = 0;
        self.linear_iterations = 0;
        self.geometry_time = Duration::ZERO;
        self.image_time = Duration::ZERO;
    }

    /// The image operator `A(p)`, reused when `p` is bit for bit the last one built (only one
    /// operator is kept, and it is dropped before a new one is assembled, into its memory).
    fn operator(&mut self, p: &[f64]) -> Result<Arc<dyn LinearOperator>> {
        if let Some((q, a)) = &self.cached {
            let same =
                q.len() == p.len() && q.iter().zip(p).all(|(x, y)| x.to_bits() == y.to_bits());
            if same {
                return Ok(Arc::clone(a));
            }
        }
        self.cached = None;
        // the last sparse matrix's memory, when no one holds it any more
        let old = self
            .last_sparse
            .take()
            .and_then(|a| Arc::try_unwrap(a).ok());
        let views = self.problem.layout.apply(self.problem.nominal.views(), p)?;
        let scan = self.problem.nominal.with_views(views)?;
        let a: Arc<dyn LinearOperator> = match self.options.operator {
            ImageOperator::MatrixFree => Arc::new(
                MatrixFreeProjector::new(self.problem.grid, scan)?.with_kernel(self.options.kernel),
            ),
            ImageOperator::Sparse => {
                let par = self.options.par;
                let a = Arc::new(SparseProjector::rebuilt(
                    old,
                    self.problem.grid,
                    &scan,
                    self.options.kernel,
                    par,
                )?);
                self.last_sparse = Some(Arc::clone(&a));
                a
            }
        };
        self.cached = Some((p.to_vec(), Arc::clone(&a)));
        Ok(a)
    }

    /// The image step with offsets `p`, warm-started from `x0` when given.
    fn solve_image(&mut self, p: &[f64], x0: Option<&[f64]>) -> Result<Vec<f64>> {
        let t = Instant::now();
        let a = self.operator(p)?;
        let mut lp = LinearProblem::new(a.as_ref(), self.problem.b).with_par(self.options.par);
        lp.adjoint_check = self.options.adjoint_check;
        if let Some(x0) = x0 {
            lp = lp.with_x0(x0);
        }
        let mut progress = LinearProgress::new(self.observer, self.record_no, Stage::Image);
        let res = self.bcd.linear.solve(&lp, &mut progress)?;
        ensure_finite("image step result", &res.x)?;
        self.linear_iterations += res.info.iterations;
        self.reg_param = res.info.at_stop.reg_param;
        self.image_time += t.elapsed();
        Ok(res.x)
    }

    /// The first record's image at offsets `p` ([`FirstImage`]).
    fn first_image(&mut self, p: &[f64]) -> Result<Vec<f64>> {
        match self.options.first_image {
            FirstImage::ImageStep => self.solve_image(p, None),
            FirstImage::Fbp(options) => {
                let t = Instant::now();
                let views = self.problem.layout.apply(self.problem.nominal.views(), p)?;
                let scan = self.problem.nominal.with_views(views)?;
                let fbp = Fbp::new(&scan, &self.problem.grid, &options)?;
                let x = fbp.reconstruct(self.problem.b, self.options.par)?;
                self.image_time += t.elapsed();
                Ok(x)
            }
        }
    }

    /// The geometry step for image `x`, from `self.p`.
    fn fit_geometry(&mut self, x: &[f64]) -> Result<()> {
        let t = Instant::now();
        match self.options.geometry_step {
            GeometryStep::PerBlock => self.fit_blocks(x)?,
            GeometryStep::VariableProjection(v) => self.varpro_step(x, &v)?,
            GeometryStep::Auto(v) => {
                let side = self.problem.grid.nx().max(self.problem.grid.ny());
                if self.problem.layout.block_size() == 1 && side < AUTO_VARPRO_SIDE {
                    self.fit_blocks(x)?
                } else {
                    self.varpro_step(x, &v)?
                }
            }
        }
        ensure_finite("geometry step offsets", &self.p)?;
        self.problem.anchor(&mut self.p);
        self.geometry_time += t.elapsed();
        Ok(())
    }

    /// One variable-projection Gauss-Newton step (see [`VarProOptions`]).
    fn varpro_step(&mut self, x: &[f64], options: &VarProOptions) -> Result<()> {
        if let Some(search) = &options.outliers {
            if self
                .settled_change
                .is_some_and(|c| c < search.settled_below)
            {
                self.search_outliers(x, search)?;
            }
        }
        let problem = self.problem;
        let par = self.options.par;
        let layout = problem.layout;
        let views = layout.apply(problem.nominal.views(), &self.p)?;
        let kernel = ViewProjector::new(problem.grid, *problem.nominal.detector())?
            .with_kernel(self.options.kernel);
        let r_mean = views.iter().map(|v| v.distance).sum::<f64>() / views.len() as f64;
        let steps = varpro::fd_steps(&problem.grid, r_mean, options.fd_pixels);
        let block_views: Vec<_> = (0..layout.n_blocks()).map(|k| layout.views_of(k)).collect();
        let steps = (!options.exact_jacobian).then_some(steps);
        let blocks = varpro::jacobian_blocks(&kernel, &views, &block_views, x, steps, par)?;
        if steps.is_some() {
            // four single-view projections per block (the exact Jacobian evaluates no residual)
            self.nls_evals += 4 * layout.n_blocks();
        }
        let p_now = self.p.clone();
        let a = self.operator(&p_now)?;
        let op = varpro::ProjectedOperator {
            a: a.as_ref(),
            p: blocks.as_slice(),
        };
        let mut pb = problem.b.to_vec();
        op.project_out(&mut pb);
        let mut lp = LinearProblem::new(&op, &pb).with_par(par);
        lp.adjoint_check = self.options.adjoint_check;
        if self.options.warm_start {
            lp = lp.with_x0(x);
        }
        let mut progress = LinearProgress::new(self.observer, self.record_no, Stage::Geometry);
        let z = self.bcd.linear.solve(&lp, &mut progress)?;
        self.linear_iterations += z.info.iterations;
        let mut r = vec![0.0; a.nrows()];
        a.apply(&z.x, &mut r, par);
        r.iter_mut()
            .zip(problem.b)
            .for_each(|(ri, bi)| *ri = bi - *ri);
        let delta = varpro::increments(&blocks, &r);
        ensure_finite("variable-projection increments", &delta)?;
        self.p.iter_mut().zip(&delta).for_each(|(pi, di)| *pi += di);
        problem.bounds.project(&mut self.p);
        Ok(())
    }

    /// Moves every block whose misfit against `x` stands out to the best point of a lattice
    /// over its bounds, when that point fits better (see [`OutlierSearch`]).
    fn search_outliers(&mut self, x: &[f64], search: &OutlierSearch) -> Result<()> {
        let problem = self.problem;
        let layout = problem.layout;
        let kernel = ViewProjector::new(problem.grid, *problem.nominal.detector())?
            .with_kernel(self.options.kernel);
        let misfit = |k: usize, q: [f64; 2]| -> Result<f64> {
            let res = block_residuals(problem, &kernel, x, k);
            let mut r = vec![0.0; res.b.len()];
            res.eval(&q, &mut r)?;
            Ok(norm2(&r))
        };
        let p = &self.p;
        let current = |k: usize| misfit(k, [p[2 * k], p[2 * k + 1]]);
        let nb = layout.n_blocks();
        let now: Vec<f64> = match self.options.par {
            Par::Seq => (0..nb).map(current).collect::<Result<_>>()?,
            Par::Rayon(_) => (0..nb)
                .into_par_iter()
                .map(current)
                .collect::<Result<_>>()?,
        };
        let mut sorted = now.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[nb / 2];
        let flagged: Vec<usize> = (0..nb)
            .filter(|&k| now[k] > search.ratio * median)
            .collect();
        let (lower, upper) = (problem.bounds.lower(), problem.bounds.upper());
        let search_block = |&k: &usize| -> Result<Option<(usize, [f64; 2])>> {
            let (q, m) = varpro::lattice_minimum(
                [lower[2 * k], lower[2 * k + 1]],
                [upper[2 * k], upper[2 * k + 1]],
                search.grid,
                |q| misfit(k, q),
            )?;
            Ok((m < now[k]).then_some((k, q)))
        };
        let moves: Vec<Option<(usize, [f64; 2])>> = match self.options.par {
            Par::Seq => flagged.iter().map(search_block).collect::<Result<_>>()?,
            Par::Rayon(_) => flagged
                .par_iter()
                .map(search_block)
                .collect::<Result<_>>()?,
        };
        self.nls_evals += nb + flagged.len() * search.grid * search.grid;
        for (k, q) in moves.into_iter().flatten() {
            self.p[2 * k] = q[0];
            self.p[2 * k + 1] = q[1];
            self.reseeded += 1;
        }
        Ok(())
    }

    /// The common-distance scan (see [`CommonShiftScan`]): `Some((shift, offsets, image))` when
    /// a shifted geometry's re-solved image fits the data better than `(self.p, x)`.
    fn common_shift_scan(
        &mut self,
        x: &[f64],
        scan: &CommonShiftScan,
    ) -> Result<Option<ShiftFound>> {
        let problem = self.problem;
        let (lower, upper) = (problem.bounds.lower(), problem.bounds.upper());
        let nb = problem.layout.n_blocks();
        let p = self.p.clone();
        let lo = (0..nb)
            .map(|k| lower[2 * k + 1] - p[2 * k + 1])
            .fold(f64::MIN, f64::max);
        let hi = (0..nb)
            .map(|k| upper[2 * k + 1] - p[2 * k + 1])
            .fold(f64::MAX, f64::min);
        let views = problem.layout.apply(problem.nominal.views(), &p)?;
        let r_mean = views.iter().map(|v| v.distance).sum::<f64>() / views.len() as f64;
        let dc =
            scan.step_pixels * problem.grid.pixel_size() * r_mean / problem.grid.circumradius();
        let (first, last) = ((lo / dc).ceil() as i64, (hi / dc).floor() as i64);
        if last <= first {
            return Ok(None);
        }
        if last.saturating_sub(first) >= varpro::MAX_SCAN_SHIFTS {
            return Err(Error::InvalidOption {
                option: "step_pixels",
                value: format!(
                    "{} ({} shifts across the distance bounds)",
                    scan.step_pixels,
                    last.saturating_sub(first).saturating_add(1)
                ),
                expected: "a step that gives at most 1,000,000 shifts across the bounds",
            });
        }
        let start = problem.p_start();
        let shifted = |c: f64| -> Vec<f64> {
            let mut q = p.clone();
            for k in 0..nb {
                q[2 * k] = start[2 * k];
                q[2 * k + 1] += c;
            }
            problem.bounds.project(&mut q);
            q
        };
        let shifts: Vec<f64> = (first..=last).map(|i| i as f64 * dc).collect();
        let mut scores = Vec::with_capacity(shifts.len());
        for &c in &shifts {
            let xc = varpro::magnify(&problem.grid, x, (r_mean + c) / r_mean);
            scores.push(self.misfit(&shifted(c), &xc)?);
        }
        let mut best: Option<ShiftFound> = None;
        // a shift must explain the data clearly better than the local descent's state
        let mut best_misfit = scan.accept_below * self.misfit(&p, x)?;
        for i in varpro::local_minima(&scores)
            .into_iter()
            .filter(|&i| shifts[i].abs() > 0.5 * dc)
            .take(scan.candidates)
        {
            let q = shifted(shifts[i]);
            let xq = self.solve_image(&q, None)?;
            let m = self.misfit(&q, &xq)?;
            if m < best_misfit {
                best_misfit = m;
                best = Some((shifts[i], q, xq));
            }
        }
        Ok(best)
    }

    /// The paper's geometry step: fits every block's offsets to image `x`, warm-started from
    /// `self.p`.
    fn fit_blocks(&mut self, x: &[f64]) -> Result<()> {
        let problem = self.problem;
        let layout = problem.layout;
        let kernel = ViewProjector::new(problem.grid, *problem.nominal.detector())?
            .with_kernel(self.options.kernel);
        let p_old = &self.p;
        let nonlinear = &self.bcd.nonlinear;
        let fit = |k: usize| -> Result<(Vec<f64>, usize)> {
            let residuals = block_residuals(problem, &kernel, x, k);
            let bounds = problem.bounds.slice(2 * k..2 * k + 2);
            let res = nonlinear.minimize(&residuals, &p_old[2 * k..2 * k + 2], &bounds)?;
            Ok((res.p, res.evaluations))
        };
        // Fitted in groups (one block, or a few per thread) so that progress is reported as the
        // step goes; the blocks are independent, so the grouping changes no result.
        let total = layout.n_blocks();
        let group = match self.options.par {
            Par::Seq => 1,
            Par::Rayon(_) => 4 * rayon::current_num_threads().max(1),
        };
        let mut fits: Vec<Result<(Vec<f64>, usize)>> = Vec::with_capacity(total);
        for first in (0..total).step_by(group) {
            let blocks = first..(first + group).min(total);
            match self.options.par {
                Par::Seq => fits.extend(blocks.map(fit)),
                Par::Rayon(_) => fits.extend(blocks.into_par_iter().map(fit).collect::<Vec<_>>()),
            }
            self.observer.on_progress(&ProgressEvent::BlocksFitted {
                record: self.record_no,
                done: fits.len(),
                total,
            });
        }
        let mut p_new = Vec::with_capacity(layout.n_params());
        for f in fits {
            let (pk, evals) = f?;
            p_new.extend_from_slice(&pk);
            self.nls_evals += evals;
        }
        // the solvers keep their iterates inside the bounds; clamp rounding at the faces
        problem.bounds.project(&mut p_new);
        self.p = p_new;
        Ok(())
    }

    /// g on the image: fit the geometry to `x`, then solve for the image.
    fn g_image(&mut self, x: &[f64], out: &mut [f64]) -> Result<()> {
        let k = self.record_no;
        guarded("geometry step", k, || self.fit_geometry(x))?;
        let warm = self.options.warm_start.then_some(x);
        let p = self.p.clone();
        let x_new = guarded("image step", k, || self.solve_image(&p, warm))?;
        out.copy_from_slice(&x_new);
        self.last_plain = Some((x_new, p));
        Ok(())
    }

    /// g on the stacked vector (image, offsets).
    fn g_stacked(&mut self, z: &[f64], out: &mut [f64]) -> Result<()> {
        let n = self.problem.grid.len();
        let k = self.record_no;
        let mut pz = z[n..].to_vec();
        self.problem.bounds.project(&mut pz);
        self.p = pz;
        guarded("geometry step", k, || self.fit_geometry(&z[..n]))?;
        let warm = self.options.warm_start.then_some(&z[..n]);
        let p = self.p.clone();
        let x_new = guarded("image step", k, || self.solve_image(&p, warm))?;
        out[..n].copy_from_slice(&x_new);
        out[n..].copy_from_slice(&self.p);
        self.last_plain = Some((x_new, p));
        Ok(())
    }

    /// `||A(p) x - b||`, with `p` projected onto the bounds (only the unprojected stacked
    /// variant ever passes offsets outside them).
    fn misfit(&self, p: &[f64], x: &[f64]) -> Result<f64> {
        let mut p = p.to_vec();
        self.problem.bounds.project(&mut p);
        let views = self
            .problem
            .layout
            .apply(self.problem.nominal.views(), &p)?;
        let a =
            MatrixFreeProjector::new(self.problem.grid, self.problem.nominal.with_views(views)?)?
                .with_kernel(self.options.kernel);
        let mut r = vec![0.0; a.nrows()];
        a.apply(x, &mut r, self.options.par);
        r.iter_mut()
            .zip(self.problem.b)
            .for_each(|(ri, bi)| *ri -= bi);
        Ok(norm2(&r))
    }

    #[allow(clippy::too_many_arguments)]
    fn record(
        &mut self,
        iter: usize,
        x: &[f64],
        x_prev: Option<&[f64]>,
        p: &[f64],
        tracker: &ErrorTracker,
        g_evals: usize,
        start: Instant,
        (accel_safeguard, rejected): (bool, bool),
    ) -> Result<BcdRecord> {
        let rel_change = x_prev.map(|xp| {
            let d: f64 = x.iter().zip(xp).map(|(a, b)| (a - b).powi(2)).sum();
            d.sqrt() / norm2(xp).max(f64::MIN_POSITIVE)
        });
        let misfit = self.misfit(p, x)?;
        Ok(BcdRecord {
            iter,
            rel_change,
            rel_residual: misfit / norm2(self.problem.b).max(f64::MIN_POSITIVE),
            errors: tracker.errors(x, p),
            linear_iterations: self.linear_iterations,
            reg_param: self.reg_param,
            nls_evals: self.nls_evals,
            g_evals,
            accel_safeguard,
            rejected,
            common_shift: self.pending_shift.take(),
            reseeded: self.reseeded,
            geometry_time: self.geometry_time,
            image_time: self.image_time,
            elapsed: self.elapsed_base + start.elapsed(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stopping_rule_waits_for_the_misfit() {
        // oracle: the rule written out by hand, on records that differ in the two changes only
        let record = |rel_change, rel_residual| BcdRecord {
            iter: 2,
            rel_change,
            rel_residual,
            errors: None,
            linear_iterations: 0,
            reg_param: None,
            nls_evals: 0,
            g_evals: 0,
            accel_safeguard: false,
            rejected: false,
            common_shift: None,
            reseeded: 0,
            geometry_time: Duration::ZERO,
            image_time: Duration::ZERO,
            elapsed: Duration::ZERO,
        };
        let tol = 1e-3;
        let before = record(Some(0.2), 0.12479);
        // seed 49's record 4: the image still, the misfit 3.5% lower: not settled
        assert!(!settled(&before, &record(Some(3.2e-4), 0.12046), tol));
        // the misfit within 10 tol of itself (0.9%): settled; at 1.1%: not
        assert!(settled(
            &before,
            &record(Some(3.2e-4), 0.12479 * 0.991),
            tol
        ));
        assert!(!settled(
            &before,
            &record(Some(3.2e-4), 0.12479 * 0.989),
            tol
        ));
        // the image's change still decides as before, and record 1 (no change) never settles
        assert!(!settled(&before, &record(Some(2e-3), 0.12479), tol));
        assert!(!settled(&before, &record(None, 0.12479), tol));
        // an exact fit twice has settled; with no tolerance nothing settles
        assert!(settled(
            &record(Some(0.2), 0.0),
            &record(Some(0.0), 0.0),
            tol
        ));
        assert!(!settled(&before, &record(Some(0.0), 0.12479), 0.0));
    }

    #[test]
    fn options_validate() {
        assert!(BcdOptions::default().validate().is_ok());
        assert!(BcdOptions {
            max_iter: 0,
            ..Default::default()
        }
        .validate()
        .is_err());
        assert!(BcdOptions {
            stop_tol: f64::NAN,
            ..Default::default()
        }
        .validate()
        .is_err());
    }
}
