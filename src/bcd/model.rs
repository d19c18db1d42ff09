//! Block coordinate descent over any [`GeometryModel`]: the image step of the BCD driver and a
//! geometry step that fits all of the model's parameters at once (per-view, per-block and
//! global ones together) with exact Jacobians.
//!
//! One record is
//!
//! ```text
//! p' = a variable-projection step on min_p min_x ||A(p) x - b||^2, or, when that does not fit
//!      better, Levenberg-Marquardt on ||A(p) x - b||^2 over the box with x fixed
//! x' = argmin_x || A(p') x - b ||^2 + regularization          (the linear solver)
//! ```
//!
//! Geometries are compared by the misfit of a fixed-effort reconstruction (a set number of CGLS
//! iterations from zero, [`ModelRecord::judged`]), not by the image step's own misfit, whose
//! regularization choice moves from one geometry to the next enough to rank a wrong geometry above
//! the right one. The best record is returned (the start is a candidate, so a right start is
//! kept). The Jacobian is block sparse (a view depends on its own, its block's and the global
//! parameters), so the Gauss-Newton matrix is assembled view by view and solved densely (its side
//! is the parameter count). Steps are damped; directions the data cannot see (a model's gauge,
//! `docs/geometry-models.md`) get no gradient and stay near their start.

use super::varpro::{ProjectOut, ProjectedOperator};
use super::ImageOperator;
use crate::bounds::Bounds;
use crate::error::{ensure_finite, ensure_len, Error, Result};
use crate::geometry::ImageGrid;
use crate::linear::{LinearProblem, LinearSolver};
use crate::linop::{norm2, LinearOperator};
use crate::model::{GeometryModel, ViewJacobian};
use crate::observe::{Control, NoObserver, Observer};
use crate::projector::siddon::GridFrame;
use crate::projector::{Kernel, SparseProjector, VecProjector};
use crate::Par;
use faer::linalg::solvers::Solve;
use faer::{Mat, Side};
use rayon::prelude::*;
use std::time::Instant;

/// A calibration problem for a [`GeometryModel`].
///
/// # Example
/// ```
/// use tomocal::bcd::ModelProblem;
/// use tomocal::geometry::{Detector, FanBeam, ImageGrid, VecScan};
/// use tomocal::model::{DetectorShift, GeometryModel, Sharing};
/// use tomocal::projector::VecProjector;
/// use tomocal::{Bounds, LinearOperator, Par};
/// let grid = ImageGrid::square(16)?;
/// let angles: Vec<f64> = (0..12).map(|i| 30.0 * i as f64).collect();
/// let scan = FanBeam::from_degrees(&angles, 45.0, Detector::flat(32, 1.0, 75.0)?)?;
/// let model =
///     GeometryModel::new(VecScan::from_fan_beam(&scan)?).with(DetectorShift, Sharing::Global)?;
/// // data of a disc, with the detector 1.5 pixels off
/// let x_true: Vec<f64> = (0..256).map(|i| {
///     let (r, c) = ((i / 16) as f64 - 6.0, (i % 16) as f64 - 9.0);
///     if r * r + c * c < 12.0 { 1.0 } else { 0.0 }
/// }).collect();
/// let a = VecProjector::new(grid, model.scan(&[1.5])?)?;
/// let mut b = vec![0.0; a.nrows()];
/// a.apply(&x_true, &mut b, Par::Seq);
/// let problem = ModelProblem {
///     grid, model: &model, b: &b, bounds: Bounds::around(&[0.0], &[4.0])?, p0: None,
/// };
/// assert!(problem.validate().is_ok());
/// // one bound per model parameter
/// let two = ModelProblem { bounds: Bounds::around(&[0.0, 0.0], &[4.0, 4.0])?, ..problem.clone() };
/// assert!(two.validate().is_err());
/// // a start is projected onto the box, so it may lie outside it
/// assert!(ModelProblem { p0: Some(vec![10.0]), ..problem }.validate().is_ok());
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct ModelProblem<'a> {
    /// The image grid.
    pub grid: ImageGrid,
    /// The geometry model (nominal scan and transforms).
    pub model: &'a GeometryModel,
    /// The data, view-major (`n_views x n_pixels`).
    pub b: &'a [f64],
    /// Box for the model parameters (length [`GeometryModel::n_params`]).
    pub bounds: Bounds,
    /// Start (projected onto the box); zero when `None`.
    pub p0: Option<Vec<f64>>,
}

/// Options of [`calibrate_model`].
///
/// | field | default | meaning |
/// |---|---|---|
/// | `records` | 12 | the first image plus at most `records - 1` BCD records |
/// | `lm_iterations` | 8 | Levenberg-Marquardt iterations per geometry step |
/// | `min_decrease` | 1e-5 | a record is a new best when it lowers the best judged misfit by this fraction |
/// | `patience` | 2 | records in a row without a new best that end the run |
/// | `operator` | `Sparse` | how the image step applies `A(p)` |
/// | `par` | `Par::rayon(0)` | parallelism (results do not depend on it) |
/// | `variable_projection` | `true` | a variable-projection step first in each record |
/// | `global_scan` | 17 | points of the start scan of each global parameter (0: none) |
/// | `judge_iterations` | 30 | CGLS iterations of the reconstruction that ranks geometries |
///
/// # Example
/// ```
/// use tomocal::bcd::ModelOptions;
/// let o = ModelOptions::default();
/// assert_eq!((o.records, o.patience, o.global_scan, o.judge_iterations), (12, 2, 17, 30));
/// assert!(o.variable_projection);
/// assert!(ModelOptions { patience: 0, ..o }.validate().is_err());
/// assert!(ModelOptions { min_decrease: 1.0, ..o }.validate().is_err());
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelOptions {
    /// Maximum number of records, the first image included.
    pub records: usize,
    /// Levenberg-Marquardt iterations per geometry step.
    pub lm_iterations: usize,
    /// A record is a new best when it lowers the best judged misfit by at least this fraction.
    pub min_decrease: f64,
    /// The run ends after this many records in a row without a new best.
    pub patience: usize,
    /// How the image step applies `A(p)`.
    pub operator: ImageOperator,
    /// Parallelism.
    pub par: Par,
    /// Before the first record, scan each global parameter on this many points evenly spread
    /// over its bounds (the others held), scoring each by its judged misfit, and
    /// start from the best: a global offset far from the start (a centre-of-rotation offset of
    /// several pixels) sits in a wide, flat valley of the fixed-image fit. 0 turns it off.
    pub global_scan: usize,
    /// CGLS iterations of the fixed-effort reconstruction that ranks geometries (the start scan,
    /// the candidates of a record, the best record).
    pub judge_iterations: usize,
    /// Take a variable-projection step first in each record (the image re-solved with the
    /// geometry, see [`super::VarProOptions`] for the idea), falling back to the fixed-image fit.
    pub variable_projection: bool,
    /// How the projectors sample the image (the line-intersection model by default).
    pub kernel: Kernel,
}

impl Default for ModelOptions {
    fn default() -> Self {
        Self {
            records: 12,
            lm_iterations: 8,
            min_decrease: 1e-5,
            patience: 2,
            operator: ImageOperator::Sparse,
            par: Par::rayon(0),
            variable_projection: true,
            global_scan: 17,
            judge_iterations: 30,
            kernel: Kernel::LineIntersection,
        }
    }
}

/// One record of [`calibrate_model`].
///
/// # Example
/// ```
/// use tomocal::bcd::{calibrate_model, ModelOptions, ModelProblem};
/// use tomocal::geometry::{Detector, FanBeam, ImageGrid, VecScan};
/// use tomocal::model::{DetectorShift, GeometryModel, Sharing};
/// use tomocal::projector::VecProjector;
/// use tomocal::linear::HybridLsqr;
/// use tomocal::{Bounds, LinearOperator, Par};
/// let grid = ImageGrid::square(16)?;
/// let angles: Vec<f64> = (0..12).map(|i| 30.0 * i as f64).collect();
/// let scan = FanBeam::from_degrees(&angles, 45.0, Detector::flat(32, 1.0, 75.0)?)?;
/// let model =
///     GeometryModel::new(VecScan::from_fan_beam(&scan)?).with(DetectorShift, Sharing::Global)?;
/// // data of a disc, with the detector 1.5 pixels off
/// let x_true: Vec<f64> = (0..256).map(|i| {
///     let (r, c) = ((i / 16) as f64 - 6.0, (i % 16) as f64 - 9.0);
///     if r * r + c * c < 12.0 { 1.0 } else { 0.0 }
/// }).collect();
/// let a = VecProjector::new(grid, model.scan(&[1.5])?)?;
/// let mut b = vec![0.0; a.nrows()];
/// a.apply(&x_true, &mut b, Par::Seq);
/// let problem = ModelProblem {
///     grid, model: &model, b: &b, bounds: Bounds::around(&[0.0], &[4.0])?, p0: None,
/// };
/// let options = ModelOptions { records: 3, global_scan: 5, ..Default::default() };
/// let res = calibrate_model(&HybridLsqr::default(), &problem, &options)?;
/// let first = &res.history[0];
/// // record 0 is the first image: no geometry step, and the best so far by definition
/// assert_eq!((first.record, first.lm_iterations, first.kept), (0, 0, true));
/// assert!(res.history.iter().all(|r| r.misfit.is_finite() && r.judged > 0.0));
/// assert!(res.history.len() <= 3);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct ModelRecord {
    /// Record number (0 is the first image).
    pub record: usize,
    /// `||A(p) x - b|| / ||b||` after the record's image step.
    pub misfit: f64,
    /// The misfit that ranks geometries: that of the fixed-effort reconstruction
    /// (`judge_iterations` CGLS iterations from zero) at the record's geometry.
    pub judged: f64,
    /// Whether the record was a new best (it lowered the best `judged` misfit by `min_decrease`).
    pub kept: bool,
    /// Levenberg-Marquardt iterations of the geometry step (0 for record 0).
    pub lm_iterations: usize,
    /// Iterations of the image solve.
    pub linear_iterations: usize,
    /// Wall time of the record (s).
    pub seconds: f64,
}

/// Why [`calibrate_model`] stopped.
///
/// # Example
/// ```
/// use tomocal::bcd::{calibrate_model, ModelOptions, ModelProblem, ModelStop};
/// use tomocal::geometry::{Detector, FanBeam, ImageGrid, VecScan};
/// use tomocal::model::{DetectorShift, GeometryModel, Sharing};
/// use tomocal::projector::VecProjector;
/// use tomocal::linear::HybridLsqr;
/// use tomocal::{Bounds, LinearOperator, Par};
/// let grid = ImageGrid::square(16)?;
/// let angles: Vec<f64> = (0..12).map(|i| 30.0 * i as f64).collect();
/// let scan = FanBeam::from_degrees(&angles, 45.0, Detector::flat(32, 1.0, 75.0)?)?;
/// let model =
///     GeometryModel::new(VecScan::from_fan_beam(&scan)?).with(DetectorShift, Sharing::Global)?;
/// // data of a disc, with the detector 1.5 pixels off
/// let x_true: Vec<f64> = (0..256).map(|i| {
///     let (r, c) = ((i / 16) as f64 - 6.0, (i % 16) as f64 - 9.0);
///     if r * r + c * c < 12.0 { 1.0 } else { 0.0 }
/// }).collect();
/// let a = VecProjector::new(grid, model.scan(&[1.5])?)?;
/// let mut b = vec![0.0; a.nrows()];
/// a.apply(&x_true, &mut b, Par::Seq);
/// let problem = ModelProblem {
///     grid, model: &model, b: &b, bounds: Bounds::around(&[0.0], &[4.0])?, p0: None,
/// };
/// // one record: the first image, then the budget is spent
/// let options = ModelOptions { records: 1, global_scan: 0, ..Default::default() };
/// let res = calibrate_model(&HybridLsqr::default(), &problem, &options)?;
/// assert_eq!((res.stop, res.history.len()), (ModelStop::MaxRecords, 1));
/// assert_eq!(res.stop.to_string(), "maximum number of records");
/// assert_eq!(res.p, [0.0]); // the start, unmoved
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelStop {
    /// `patience` records in a row brought no new best.
    Converged,
    /// The geometry step found no point with a lower fit to the current image.
    GeometryStalled,
    /// `records` records were run.
    MaxRecords,
    /// The observer asked to stop.
    Cancelled,
}

impl std::fmt::Display for ModelStop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = match self {
            ModelStop::Converged => "no new best misfit for `patience` records",
            ModelStop::GeometryStalled => "the geometry step found no better fit",
            ModelStop::MaxRecords => "maximum number of records",
            ModelStop::Cancelled => "cancelled by the observer",
        };
        f.write_str(s)
    }
}

/// The result of [`calibrate_model`]: the best record's image and parameters (the lowest
/// misfit of all records, the first image's included).
///
/// # Example
/// ```
/// use tomocal::bcd::{calibrate_model, ModelOptions, ModelProblem};
/// use tomocal::geometry::{Detector, FanBeam, ImageGrid, VecScan};
/// use tomocal::model::{DetectorShift, GeometryModel, Sharing};
/// use tomocal::projector::VecProjector;
/// use tomocal::linear::HybridLsqr;
/// use tomocal::{Bounds, LinearOperator, Par};
/// let grid = ImageGrid::square(16)?;
/// let angles: Vec<f64> = (0..12).map(|i| 30.0 * i as f64).collect();
/// let scan = FanBeam::from_degrees(&angles, 45.0, Detector::flat(32, 1.0, 75.0)?)?;
/// let model =
///     GeometryModel::new(VecScan::from_fan_beam(&scan)?).with(DetectorShift, Sharing::Global)?;
/// // data of a disc, with the detector 1.5 pixels off
/// let x_true: Vec<f64> = (0..256).map(|i| {
///     let (r, c) = ((i / 16) as f64 - 6.0, (i % 16) as f64 - 9.0);
///     if r * r + c * c < 12.0 { 1.0 } else { 0.0 }
/// }).collect();
/// let a = VecProjector::new(grid, model.scan(&[1.5])?)?;
/// let mut b = vec![0.0; a.nrows()];
/// a.apply(&x_true, &mut b, Par::Seq);
/// let problem = ModelProblem {
///     grid, model: &model, b: &b, bounds: Bounds::around(&[0.0], &[4.0])?, p0: None,
/// };
/// let options = ModelOptions { records: 4, ..Default::default() };
/// let res = calibrate_model(&HybridLsqr::default(), &problem, &options)?;
/// // the best record is returned: no record was judged better than it by min_decrease
/// let best = res.history.iter().filter(|r| r.kept).last().unwrap();
/// assert_eq!((res.judged, res.misfit), (best.judged, best.misfit));
/// assert_eq!(res.x.len(), grid.len());
/// assert!(problem.bounds.contains(&res.p));
/// // the start scan and the steps bring the shift near the true 1.5
/// assert!((res.p[0] - 1.5).abs() < 0.25, "shift {}", res.p[0]);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct ModelResult {
    /// The image at `p` (the image step's solution for the returned geometry).
    pub x: Vec<f64>,
    /// The model parameters.
    pub p: Vec<f64>,
    /// `||A(p) x - b|| / ||b||` of the returned image.
    pub misfit: f64,
    /// The returned geometry's `judged` misfit (see [`ModelRecord::judged`]).
    pub judged: f64,
    /// Every record, kept or not.
    pub history: Vec<ModelRecord>,
    /// Why it stopped.
    pub stop: ModelStop,
}

impl ModelOptions {
    /// Checks the options.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for `records`, `lm_iterations`, `judge_iterations` or `patience` of 0, or
    /// a `min_decrease`
    /// outside `[0, 1)`.
    pub fn validate(&self) -> Result<()> {
        let bad = |option, value: String, expected| {
            Err(Error::InvalidOption {
                option,
                value,
                expected,
            })
        };
        if self.records == 0 {
            return bad("records", "0".into(), "at least 1");
        }
        if self.lm_iterations == 0 {
            return bad("lm_iterations", "0".into(), "at least 1");
        }
        if self.judge_iterations == 0 {
            return bad("judge_iterations", "0".into(), "at least 1");
        }
        if self.patience == 0 {
            return bad("patience", "0".into(), "at least 1");
        }
        if !(self.min_decrease >= 0.0 && self.min_decrease < 1.0) {
            return bad(
                "min_decrease",
                self.min_decrease.to_string(),
                "a fraction in [0, 1)",
            );
        }
        Ok(())
    }
}

impl ModelProblem<'_> {
    /// Checks lengths and values.
    ///
    /// # Errors
    /// [`Error::DimensionMismatch`] for data, bounds or `p0` of the wrong length,
    /// [`Error::NonFinite`] for non-finite data or `p0`, and the errors of
    /// [`GeometryModel::scan`] and [`crate::geometry::VecScan::validate_for`] at the start.
    pub fn validate(&self) -> Result<()> {
        ensure_len("data", self.model.nominal().data_len(), self.b.len())?;
        ensure_finite("data", self.b)?;
        ensure_len("bounds", self.model.n_params(), self.bounds.len())?;
        if let Some(p0) = &self.p0 {
            ensure_len("p0", self.model.n_params(), p0.len())?;
            ensure_finite("p0", p0)?;
        }
        self.model.scan(&self.start())?.validate_for(&self.grid)
    }

    fn start(&self) -> Vec<f64> {
        let mut p = self
            .p0
            .clone()
            .unwrap_or_else(|| vec![0.0; self.model.n_params()]);
        self.bounds.project(&mut p);
        p
    }
}

/// Calibrates `problem.model` and reconstructs the image by BCD.
///
/// Each record fits all of the model's parameters at once with exact Jacobians (a
/// variable-projection step, else Levenberg-Marquardt with the image fixed), then solves the
/// image with `linear`. Geometries are ranked by the misfit of a fixed-effort reconstruction
/// ([`ModelRecord::judged`]); the best record is returned, so a right start is kept. Global
/// parameters are first scanned over their bounds ([`ModelOptions::global_scan`]). The method,
/// its measurements and each model's gauge: `docs/geometry-models.md`.
///
/// # Errors
/// The errors of [`ModelOptions::validate`], [`ModelProblem::validate`] and of the linear
/// solver; [`Error::NonFinite`] if the image step returns non-finite values.
///
/// # Example
/// A centre-of-rotation offset of 3 detector pixels, recovered from the data alone.
/// ```
/// use tomocal::bcd::{calibrate_model, ModelOptions, ModelProblem};
/// use tomocal::geometry::{Detector, FanBeam, ImageGrid, VecScan};
/// use tomocal::model::{DetectorShift, GeometryModel, Sharing};
/// use tomocal::projector::VecProjector;
/// use tomocal::linear::HybridLsqr;
/// use tomocal::{Bounds, LinearOperator, Par};
/// let grid = ImageGrid::square(32).unwrap();
/// let angles: Vec<f64> = (0..60).map(|i| 6.0 * i as f64).collect();
/// let scan = FanBeam::from_degrees(&angles, 90.0, Detector::flat(64, 1.0, 150.0).unwrap()).unwrap();
/// let model = GeometryModel::new(VecScan::from_fan_beam(&scan).unwrap())
///     .with(DetectorShift, Sharing::Global).unwrap();
/// // data from a disc off the centre, with the detector 3 pixels off
/// let x_true: Vec<f64> = (0..1024).map(|i| {
///     let (r, c) = ((i / 32) as f64 - 12.0, (i % 32) as f64 - 18.0);
///     if r * r + c * c < 40.0 { 1.0 } else if (r - 8.0).abs() < 3.0 && c.abs() < 4.0 { 0.5 } else { 0.0 }
/// }).collect();
/// let a = VecProjector::new(grid, model.scan(&[3.0]).unwrap()).unwrap();
/// let mut b = vec![0.0; a.nrows()];
/// a.apply(&x_true, &mut b, Par::Seq);
/// let problem = ModelProblem {
///     grid, model: &model, b: &b, bounds: Bounds::around(&[0.0], &[8.0]).unwrap(), p0: None,
/// };
/// let res = calibrate_model(&HybridLsqr::default(), &problem, &ModelOptions::default()).unwrap();
/// assert!((res.p[0] - 3.0).abs() < 0.02, "shift {}", res.p[0]);
/// assert!(res.judged <= res.history[0].judged);
/// ```
pub fn calibrate_model<L: LinearSolver>(
    linear: &L,
    problem: &ModelProblem,
    options: &ModelOptions,
) -> Result<ModelResult> {
    calibrate_model_observed(linear, problem, options, &mut NoObserver)
}

/// [`calibrate_model`] reporting each record to `observer` (which may stop the run; the best
/// record so far is returned).
///
/// # Errors
/// As [`calibrate_model`].
///
/// # Example
/// ```
/// use tomocal::bcd::{calibrate_model_observed, ModelOptions, ModelProblem, ModelRecord};
/// use tomocal::bcd::ModelStop;
/// use tomocal::observe::{from_fn, Control};
/// use tomocal::geometry::{Detector, FanBeam, ImageGrid, VecScan};
/// use tomocal::model::{DetectorShift, GeometryModel, Sharing};
/// use tomocal::projector::VecProjector;
/// use tomocal::linear::HybridLsqr;
/// use tomocal::{Bounds, LinearOperator, Par};
/// let grid = ImageGrid::square(16)?;
/// let angles: Vec<f64> = (0..12).map(|i| 30.0 * i as f64).collect();
/// let scan = FanBeam::from_degrees(&angles, 45.0, Detector::flat(32, 1.0, 75.0)?)?;
/// let model =
///     GeometryModel::new(VecScan::from_fan_beam(&scan)?).with(DetectorShift, Sharing::Global)?;
/// // data of a disc, with the detector 1.5 pixels off
/// let x_true: Vec<f64> = (0..256).map(|i| {
///     let (r, c) = ((i / 16) as f64 - 6.0, (i % 16) as f64 - 9.0);
///     if r * r + c * c < 12.0 { 1.0 } else { 0.0 }
/// }).collect();
/// let a = VecProjector::new(grid, model.scan(&[1.5])?)?;
/// let mut b = vec![0.0; a.nrows()];
/// a.apply(&x_true, &mut b, Par::Seq);
/// let problem = ModelProblem {
///     grid, model: &model, b: &b, bounds: Bounds::around(&[0.0], &[4.0])?, p0: None,
/// };
/// // stop after the first image: that record is returned
/// let mut seen = Vec::new();
/// let mut obs = from_fn(|r: &ModelRecord| { seen.push(r.record); Control::Stop });
/// let options = ModelOptions { global_scan: 0, ..Default::default() };
/// let res = calibrate_model_observed(&HybridLsqr::default(), &problem, &options, &mut obs)?;
/// assert_eq!((res.stop, res.history.len()), (ModelStop::Cancelled, 1));
/// assert_eq!(seen, [0]);
/// assert_eq!(res.p, [0.0]);
/// # Ok::<(), tomocal::Error>(())
/// ```
pub fn calibrate_model_observed<L: LinearSolver>(
    linear: &L,
    problem: &ModelProblem,
    options: &ModelOptions,
    observer: &mut dyn Observer<ModelRecord>,
) -> Result<ModelResult> {
    options.validate()?;
    problem.validate()?;
    observer.on_start("bcd-model");
    let run = Run {
        linear,
        problem,
        options,
    };
    let t = Instant::now();
    let mut p = problem.start();
    let mut judged = run.judge(&p)?;
    for i in problem.model.global_params() {
        let (lo, hi) = (problem.bounds.lower()[i], problem.bounds.upper()[i]);
        // (a parameter fixed by its bounds has nothing to scan)
        let points = if hi > lo { options.global_scan } else { 0 };
        for k in 0..points {
            let mut q = p.clone();
            q[i] = lo + (k as f64 + 0.5) * (hi - lo) / points as f64;
            // (a point whose geometry has no rays, far out in wide bounds, is skipped)
            if let Some(j) = run.judge_valid(&q)? {
                if j < judged {
                    (p, judged) = (q, j);
                }
            }
        }
    }
    let (mut x, iters) = run.image(&p)?;
    let mut history = vec![ModelRecord {
        record: 0,
        misfit: run.misfit(&p, &x)?,
        judged,
        kept: true,
        lm_iterations: 0,
        linear_iterations: iters,
        seconds: t.elapsed().as_secs_f64(),
    }];
    let mut stop = ModelStop::MaxRecords;
    if observer.on_iter(&history[0]) == Control::Stop {
        stop = ModelStop::Cancelled;
    }
    // the best record so far is what the run returns; the iteration goes on from the latest
    // one for up to `patience` records without a new best
    let mut best = (p.clone(), x.clone(), history[0].misfit, judged);
    let mut without_best = 0;
    for record in 1..options.records {
        if stop == ModelStop::Cancelled {
            break;
        }
        let t = Instant::now();
        // variable projection first; the fixed-image fit when it does not fit better
        let mut tried = None;
        if options.variable_projection {
            if let Some(p_vp) = run.varpro_step(&p, &x)? {
                if let Some(j) = run.judge_valid(&p_vp)? {
                    if j < judged {
                        tried = Some((p_vp, j, 1));
                    }
                }
            }
        }
        let (p_new, j, lm) = match tried {
            Some(t) => t,
            None => {
                let (p_new, lm) = run.geometry_step(&p, &x)?;
                if lm == 0 {
                    stop = ModelStop::GeometryStalled;
                    break;
                }
                let j = run.judge(&p_new)?;
                (p_new, j, lm)
            }
        };
        let (x_new, iters) = run.image(&p_new)?;
        let m = run.misfit(&p_new, &x_new)?;
        let kept = j < best.3 * (1.0 - options.min_decrease);
        let rec = ModelRecord {
            record,
            misfit: m,
            judged: j,
            kept,
            lm_iterations: lm,
            linear_iterations: iters,
            seconds: t.elapsed().as_secs_f64(),
        };
        let control = observer.on_iter(&rec);
        history.push(rec);
        if kept {
            best = (p_new.clone(), x_new.clone(), m, j);
            without_best = 0;
        } else {
            without_best += 1;
        }
        (p, x, judged) = (p_new, x_new, j);
        if without_best >= options.patience {
            stop = ModelStop::Converged;
            break;
        }
        if control == Control::Stop {
            stop = ModelStop::Cancelled;
        }
    }
    let (p, x, misfit, judged) = best;
    observer.on_finish(&stop);
    Ok(ModelResult {
        x,
        p,
        misfit,
        judged,
        history,
        stop,
    })
}

struct Run<'r, L> {
    linear: &'r L,
    problem: &'r ModelProblem<'r>,
    options: &'r ModelOptions,
}

impl<L: LinearSolver> Run<'_, L> {
    fn operator(&self, p: &[f64]) -> Result<Box<dyn LinearOperator>> {
        let scan = self.problem.model.scan(p)?;
        let grid = self.problem.grid;
        Ok(match self.options.operator {
            ImageOperator::MatrixFree => {
                Box::new(VecProjector::new(grid, scan)?.with_kernel(self.options.kernel))
            }
            ImageOperator::Sparse => Box::new(
                SparseProjector::from_vec_scan_with_kernel(
                    grid,
                    &scan,
                    self.options.kernel,
                    self.options.par,
                )?
                .with_transpose(self.options.par)?,
            ),
        })
    }

    fn image(&self, p: &[f64]) -> Result<(Vec<f64>, usize)> {
        let a = self.operator(p)?;
        let lp = LinearProblem::new(a.as_ref(), self.problem.b).with_par(self.options.par);
        let res = self.linear.solve(&lp, &mut NoObserver)?;
        ensure_finite("image step result", &res.x)?;
        Ok((res.x, res.info.iterations))
    }

    /// The misfit of a fixed-effort reconstruction at `p`: `judge_iterations` CGLS iterations
    /// from zero, with no stopping rule. Geometries are ranked by it: the image step's own
    /// regularization choice differs from one geometry to the next (measured: hybrid LSQR
    /// stopped at 9 iterations at the true geometry and at 76-85 a quarter pixel away, whose
    /// misfit was then lower), so its misfit does not compare geometries; a common effort does.
    fn judge(&self, p: &[f64]) -> Result<f64> {
        let a = self.operator(p)?;
        super::judged_misfit(
            a.as_ref(),
            self.problem.b,
            self.options.judge_iterations,
            self.options.par,
        )
    }

    /// [`Self::judge`], or `None` when `p` gives no valid geometry (a candidate to skip).
    fn judge_valid(&self, p: &[f64]) -> Result<Option<f64>> {
        match self.judge(p) {
            Ok(j) => Ok(Some(j)),
            Err(Error::InvalidGeometry { .. }) => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// `||A(p) x - b||^2`, or `None` when `p` gives no valid geometry.
    fn cost(&self, p: &[f64], x: &[f64]) -> Option<f64> {
        let scan = self.problem.model.scan(p).ok()?;
        let a = VecProjector::new(self.problem.grid, scan)
            .ok()?
            .with_kernel(self.options.kernel);
        let mut y = vec![0.0; a.nrows()];
        a.apply(x, &mut y, self.options.par);
        Some(
            y.iter()
                .zip(self.problem.b)
                .map(|(u, v)| (u - v) * (u - v))
                .sum(),
        )
    }

    fn misfit(&self, p: &[f64], x: &[f64]) -> Result<f64> {
        let c = self.cost(p, x).ok_or_else(|| Error::InvalidGeometry {
            view: None,
            reason: "the model's geometry became invalid (internal error, please report)".into(),
        })?;
        Ok(c.sqrt() / norm2(self.problem.b).max(f64::MIN_POSITIVE))
    }

    /// Every view's Jacobian at `(p, x)`.
    fn jacobians(&self, p: &[f64], x: &[f64]) -> Vec<ViewJacobian> {
        let model = self.problem.model;
        let frame = GridFrame::new(&self.problem.grid);
        let kernel = self.options.kernel;
        let per_view = |i: usize| model.view_jacobian_unchecked(&frame, kernel, i, p, x);
        let n_views = model.nominal().n_views();
        match self.options.par {
            Par::Seq => (0..n_views).map(per_view).collect(),
            Par::Rayon(_) => (0..n_views).into_par_iter().map(per_view).collect(),
        }
    }

    /// The Gauss-Newton matrix `J^T J` and gradient `J^T r` at `(p, x)`, summed view by view in
    /// view order (so the result does not depend on the thread count).
    fn normal_equations(&self, p: &[f64], x: &[f64]) -> Result<(Mat<f64>, Vec<f64>)> {
        let a = VecProjector::new(self.problem.grid, self.problem.model.scan(p)?)?
            .with_kernel(self.options.kernel);
        let mut r = vec![0.0; a.nrows()];
        a.apply(x, &mut r, self.options.par);
        r.iter_mut().zip(self.problem.b).for_each(|(u, v)| *u -= v);
        let jac = self.jacobians(p, x);
        let h = gauss_newton_matrix(&jac, self.problem.model.n_params());
        Ok((h, jt_times(&jac, &r, self.problem.model.n_params())))
    }

    /// One variable-projection step (Kaufman's): the image and the geometry step from the
    /// joint linearization `A(p) z + J delta ~ b`; returns `p + delta` on the box.
    fn varpro_step(&self, p: &[f64], x: &[f64]) -> Result<Option<Vec<f64>>> {
        self.problem
            .model
            .scan(p)?
            .validate_for(&self.problem.grid)?;
        let jac = self.jacobians(p, x);
        let n = p.len();
        let mut h = gauss_newton_matrix(&jac, n);
        let scale = (0..n).map(|i| h[(i, i)]).fold(0.0f64, f64::max);
        if scale.is_nan() || scale <= 0.0 {
            return Ok(None);
        }
        // a little ridge: the gauge directions have no curvature (J is rank-deficient there)
        for i in 0..n {
            h[(i, i)] += 1e-8 * scale + 1e-6 * h[(i, i)];
        }
        let Ok(llt) = h.llt(Side::Lower) else {
            return Ok(None);
        };
        let a = self.operator(p)?;
        let n_pix = self.problem.model.nominal().n_pixels();
        let complement = JacobianComplement {
            jac: &jac,
            llt: &llt,
            n_pix,
        };
        let projected = ProjectedOperator {
            a: a.as_ref(),
            p: &complement,
        };
        let mut pb = self.problem.b.to_vec();
        projected.project_out(&mut pb);
        let lp = LinearProblem::new(&projected, &pb).with_par(self.options.par);
        let z = self.linear.solve(&lp, &mut NoObserver)?.x;
        ensure_finite("variable-projection image", &z)?;
        // delta = J^+ (b - A z)
        let mut r = vec![0.0; a.nrows()];
        a.apply(&z, &mut r, self.options.par);
        r.iter_mut()
            .zip(self.problem.b)
            .for_each(|(u, v)| *u = v - *u);
        let g = jt_times(&jac, &r, n);
        let mut delta = Mat::from_fn(n, 1, |i, _| g[i]);
        llt.solve_in_place(&mut delta);
        let mut trial: Vec<f64> = (0..n).map(|i| p[i] + delta[(i, 0)]).collect();
        self.problem.bounds.project(&mut trial);
        Ok(Some(trial))
    }

    /// Projected Levenberg-Marquardt on the fit to a fixed image; returns the new point and the
    /// number of accepted iterations (0: no better point found).
    fn geometry_step(&self, p0: &[f64], x: &[f64]) -> Result<(Vec<f64>, usize)> {
        let bounds = &self.problem.bounds;
        let mut p = p0.to_vec();
        let Some(mut cost) = self.cost(&p, x) else {
            return Ok((p, 0));
        };
        let n = p.len();
        let mut mu = 1e-3;
        let mut accepted = 0;
        for _ in 0..self.options.lm_iterations {
            let (h, g) = self.normal_equations(&p, x)?;
            let scale = (0..n).map(|i| h[(i, i)]).fold(0.0f64, f64::max);
            if scale.is_nan() || scale <= 0.0 {
                break;
            }
            let mut improved = false;
            for _ in 0..12 {
                let mut m = h.clone();
                for i in 0..n {
                    m[(i, i)] += mu * h[(i, i)].max(1e-9 * scale);
                }
                let Ok(llt) = m.llt(Side::Lower) else {
                    mu *= 4.0;
                    continue;
                };
                let mut step = Mat::from_fn(n, 1, |i, _| -g[i]);
                llt.solve_in_place(&mut step);
                let mut trial: Vec<f64> = (0..n).map(|i| p[i] + step[(i, 0)]).collect();
                bounds.project(&mut trial);
                match self.cost(&trial, x) {
                    Some(c) if c < cost => {
                        let gain = (cost - c) / cost;
                        (p, cost) = (trial, c);
                        mu = (mu / 3.0).max(1e-9);
                        improved = true;
                        accepted += 1;
                        if gain < 1e-9 {
                            return Ok((p, accepted));
                        }
                        break;
                    }
                    _ => mu *= 4.0,
                }
            }
            if !improved {
                break;
            }
        }
        Ok((p, accepted))
    }
}

/// `J^T J` from the views' Jacobians, summed in view order.
fn gauss_newton_matrix(jac: &[ViewJacobian], n: usize) -> Mat<f64> {
    let mut h = Mat::<f64>::zeros(n, n);
    for v in jac {
        let k = v.params.len();
        for a in 0..k {
            for b in 0..=a {
                let c = v.values.col(a);
                let d = v.values.col(b);
                let dot: f64 = c.iter().zip(d.iter()).map(|(u, w)| u * w).sum();
                h[(v.params[a], v.params[b])] += dot;
                if a != b {
                    h[(v.params[b], v.params[a])] += dot;
                }
            }
        }
    }
    h
}

/// `J^T r` (`r` view-major), summed in view order.
fn jt_times(jac: &[ViewJacobian], r: &[f64], n: usize) -> Vec<f64> {
    let mut g = vec![0.0; n];
    let mut start = 0;
    for v in jac {
        let rows = v.values.nrows();
        let rv = &r[start..start + rows];
        for (a, &i) in v.params.iter().enumerate() {
            g[i] += v
                .values
                .col(a)
                .iter()
                .zip(rv)
                .map(|(u, w)| u * w)
                .sum::<f64>();
        }
        start += rows;
    }
    g
}

/// `P = I - J (J^T J)^{-1} J^T`, the projector onto the complement of the geometry's directions
/// (applied as `w - J c`, `c` from the Cholesky factor).
struct JacobianComplement<'a> {
    jac: &'a [ViewJacobian],
    llt: &'a faer::linalg::solvers::Llt<f64>,
    n_pix: usize,
}

impl ProjectOut for JacobianComplement<'_> {
    fn project_out(&self, w: &mut [f64]) {
        let g = jt_times(self.jac, w, self.llt.L().nrows());
        let mut c = Mat::from_fn(g.len(), 1, |i, _| g[i]);
        self.llt.solve_in_place(&mut c);
        for (i, v) in self.jac.iter().enumerate() {
            let out = &mut w[i * self.n_pix..(i + 1) * self.n_pix];
            for (a, &k) in v.params.iter().enumerate() {
                let ck = c[(k, 0)];
                for (o, &jv) in out.iter_mut().zip(v.values.col(a).iter()) {
                    *o -= jv * ck;
                }
            }
        }
    }
}
