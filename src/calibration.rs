//! A success-rate protocol for self-calibration: run BCD on many random draws of a problem family
//! and count how often it recovers what the data determine.
//!
//! # What is scored
//! A common magnification of the source distances with a common rotation of the source angles
//! is an exact gauge of fan-beam data (`docs/calibration.md`, "The gauge"): no method can
//! recover it from continuous data, and on the paper's test data only the pixel grid of the
//! inverse crime identifies it. So a draw is scored **gauge-free**: [`gauge_fit`] finds the
//! similarity (scale `s`, rotation `alpha`) that takes the true views closest to the estimated
//! ones; the geometry error is what is left per view, and the image is compared with the true
//! image moved by that similarity ([`TestProblem::moved_truth`]: the image the data determine for
//! that geometry). A seed **succeeds** when both hold:
//! - the gauge-free image error is within 10% of the *floor in the same frame*, the error of the
//!   same linear solver with the true geometry moved by that similarity, against the moved true
//!   image: `image_gauge_free <= 1.1 floor_gauge_free`;
//! - the worst view's gauge-free distance error is below 10% of the perturbation width `w` (image
//!   widths; [`TestProblemOptions::distance_perturbation`]).
//!
//! The strict scores (errors in the fixed frame, as the paper measured them) are kept next to
//! them: [`SeedOutcome::image`], [`SeedOutcome::distance_abs`], [`SeedOutcome::success_strict`].
//! They measure the gauge too, which only the inverse crime identifies.
//!
//! # Data
//! Families default to honest data ([`DataModel::honest_for`]: exact line integrals of analytic
//! phantoms, a 4 times finer grid for images) and the gauge anchored at the nominal geometry
//! ([`Gauge::Nominal`]); [`Family::paper_setting`] gives the paper's (same-grid data, free gauge)
//! for the record. Data made elsewhere run through [`run_problem`] with a [`TestProblem`] built
//! by [`TestProblem::from_parts`].
//!
//! Seeds run in parallel (rayon), each BCD run single-threaded, so the outcome of a seed does not
//! depend on the thread count.
//!
//! # Example
//! ```
//! use tomocal::accel::NoAcceleration;
//! use tomocal::bcd::Bcd;
//! use tomocal::calibration::{run_family, Family, Summary};
//! use tomocal::linear::HybridLsqr;
//! use tomocal::nonlinear::ImplicitFiltering;
//! let family = Family::appendix().with_size(24);
//! let bcd = Bcd::new(HybridLsqr::default(), ImplicitFiltering::default(), NoAcceleration::new());
//! let outcomes = run_family(&bcd, &family, 0..2).unwrap();
//! let summary = Summary::new(&outcomes);
//! assert_eq!(summary.seeds, 2);
//! // the gauge-free image error never exceeds the first image's (the nominal geometry's)
//! assert!(outcomes.iter().all(|o| o.image_gauge_free <= o.initial_image));
//! ```

use crate::accel::FixedPointAccelerator;
use crate::bcd::{Bcd, BcdProblem, Gauge};
use crate::error::{ensure_finite, Error, Result};
use crate::geometry::ViewParams;
use crate::linear::{LinearProblem, LinearSolver};
use crate::nonlinear::BoundedLeastSquares;
use crate::observe::NoObserver;
use crate::problem::{DataModel, PhantomChoice, TestProblem, TestProblemOptions};
use crate::projector::SparseProjector;
use crate::Par;
use rayon::prelude::*;
use std::time::Instant;

/// A problem family: test-problem options whose `seed` the protocol varies, and how the gauge
/// is anchored.
///
/// # Example
/// ```
/// use tomocal::bcd::Gauge;
/// use tomocal::calibration::Family;
/// use tomocal::problem::DataModel;
/// let f = Family::appendix();
/// // honest data and the anchored gauge by default
/// assert_eq!((f.options.n, f.gauge), (64, Gauge::Nominal));
/// assert_eq!(f.options.data, DataModel::ExactLineIntegrals);
/// let paper = f.clone().paper_setting();
/// assert_eq!((paper.options.data, paper.gauge), (DataModel::SameGrid, Gauge::Free));
/// let small = f.with_size(32);
/// assert_eq!((small.options.n, small.name.as_str()), (32, "appendix N=32"));
/// // per view: one block per view, bounds equal to the draw's support
/// let pv = Family::per_view(64, 0.5);
/// assert_eq!(pv.options.n_blocks, pv.options.angles_deg.len());
/// assert_eq!(pv.options.distance_bound * pv.options.distance, 0.25);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct Family {
    /// A short name for tables.
    pub name: String,
    /// The options (the seed is replaced per draw).
    pub options: TestProblemOptions,
    /// The gauge of the BCD problem.
    pub gauge: Gauge,
}

impl Family {
    fn honest(name: String, options: TestProblemOptions) -> Self {
        let data = DataModel::honest_for(&options.phantom);
        Self {
            name,
            options: TestProblemOptions { data, ..options },
            gauge: Gauge::Nominal,
        }
    }

    /// The paper's appendix example ([`TestProblemOptions::appendix`]): `N = 64`, 4 blocks,
    /// offsets `U(-0.125, 0.125)` (widths, degrees), bounds `+-0.25`, 1% noise; honest data.
    pub fn appendix() -> Self {
        Self::honest("appendix".into(), TestProblemOptions::appendix(0))
    }

    /// Per-view offsets `U(-w/2, w/2)` (image widths and degrees) at size `n`, Shepp-Logan, bounds
    /// equal to the support of the draw, 1% noise; honest data.
    pub fn per_view(n: usize, width: f64) -> Self {
        let base = TestProblemOptions::default();
        let n_views = base.angles_deg.len();
        let step = base.angles_deg[1] - base.angles_deg[0];
        Self::honest(
            format!("per-view U(+-{}) N={n}", width / 2.0),
            TestProblemOptions {
                n,
                n_blocks: n_views,
                distance_perturbation: width,
                angle_perturbation_deg: width,
                distance_bound: width / 2.0 / base.distance,
                angle_bound: width / 2.0 / step,
                ..base
            },
        )
    }

    /// The paper's setting for the record: data made on the reconstruction's own grid (the
    /// inverse crime) and the gauge free.
    pub fn paper_setting(mut self) -> Self {
        self.options.data = DataModel::SameGrid;
        self.gauge = Gauge::Free;
        self.name = format!("{} (paper's data)", self.name);
        self
    }

    /// The same family at another image size.
    pub fn with_size(mut self, n: usize) -> Self {
        self.options.n = n;
        if !self.name.contains("N=") {
            self.name = format!("{} N={n}", self.name);
        }
        self
    }

    /// The same family with another true image (for example the spine), with the honest data
    /// model for it unless the family uses the paper's data.
    pub fn with_phantom(mut self, name: &str, phantom: PhantomChoice) -> Self {
        if self.options.data != DataModel::SameGrid {
            self.options.data = DataModel::honest_for(&phantom);
        }
        self.options.phantom = phantom;
        self.name = format!("{} {name}", self.name);
        self
    }

    /// The same family with another gauge anchoring.
    pub fn with_gauge(mut self, gauge: Gauge) -> Self {
        self.gauge = gauge;
        self
    }
}

/// What one draw gave.
///
/// # Example
/// ```
/// use tomocal::calibration::{run_seed, Family};
/// use tomocal::bcd::{Bcd, BcdOptions, Gauge};
/// use tomocal::problem::TestProblemOptions;
/// // a tiny family: 8 x 8 images, 8 views in 2 blocks
/// let family = Family {
///     name: "tiny".into(),
///     options: TestProblemOptions {
///         n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///         ..Default::default()
///     },
///     gauge: Gauge::Nominal,
/// };
/// let options = BcdOptions { max_iter: 2, par: tomocal::Par::Seq, ..Default::default() };
/// let bcd = Bcd::default().with_options(options);
/// let o = run_seed(&bcd, &family, 5)?;
/// assert_eq!((o.seed, o.records), (5, 2));
/// // success is the gauge-free criterion of the module docs (perturbation width 0.5)
/// let w = family.options.distance_perturbation;
/// let criterion = o.image_gauge_free <= 1.1 * o.floor_gauge_free && o.gauge_distance_abs < 0.1 * w;
/// assert_eq!(o.success, criterion);
/// assert!(o.floor > 0.0 && o.initial_image > 0.0 && o.gauge_scale > 0.0);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeedOutcome {
    /// The seed of the draw.
    pub seed: u64,
    /// Image error of the linear solver with the true geometry.
    pub floor: f64,
    /// Image error with the nominal geometry (BCD's first record).
    pub initial_image: f64,
    /// Final image error against the true image moved by the gauge similarity (the scored one).
    pub image_gauge_free: f64,
    /// The floor in that frame: the same solver with the true geometry moved by the similarity,
    /// against the moved true image (what `image_gauge_free` is compared with).
    pub floor_gauge_free: f64,
    /// Worst view's distance error once the common magnification is removed
    /// ([`GaugeFit::distance_residual`]), image widths (the scored one).
    pub gauge_distance_abs: f64,
    /// Worst view's angle error once the common rotation is removed, degrees.
    pub gauge_angle_abs_deg: f64,
    /// The common magnification of the estimated distances over the true ones ([`gauge_fit`]).
    pub gauge_scale: f64,
    /// The common rotation of the estimated angles over the true ones, degrees.
    pub gauge_rotation_deg: f64,
    /// Strict: final image error in the fixed frame.
    pub image: f64,
    /// Strict: final relative angle-offset error (the paper's: `||dtheta - dtheta*|| / ||dtheta*||`).
    pub angle_rel: f64,
    /// Strict: final relative distance-offset error.
    pub distance_rel: f64,
    /// Strict: worst block's absolute distance-offset error, image widths.
    pub distance_abs: f64,
    /// Strict: worst block's absolute angle-offset error, degrees.
    pub angle_abs_deg: f64,
    /// The same as a fraction of the angular step.
    pub angle_abs_steps: f64,
    /// History records of the run.
    pub records: usize,
    /// Wall time of the BCD run (single-threaded), seconds.
    pub seconds: f64,
    /// The gauge-free success criterion of the module docs.
    pub success: bool,
    /// The strict criterion (image and distances in the fixed frame), for comparison.
    pub success_strict: bool,
}

/// One draw with what it produced: the outcome, the final image and the estimated views.
///
/// # Example
/// ```
/// use tomocal::calibration::run_problem;
/// use tomocal::bcd::{Bcd, BcdOptions, Gauge};
/// use tomocal::problem::TestProblemOptions;
/// let p = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///     ..Default::default()
/// }.build()?;
/// let options = BcdOptions { max_iter: 2, par: tomocal::Par::Seq, ..Default::default() };
/// let bcd = Bcd::default().with_options(options);
/// let run = run_problem(&bcd, &p, Gauge::Nominal, 0.5)?;
/// assert_eq!((run.x.len(), run.views.len()), (64, 8));
/// assert_eq!(run.outcome.seed, p.options.seed);
/// // the views are the nominal ones moved by one offset pair per block of 4 views
/// let same_block = |i: usize, j: usize| run.views[i].distance == run.views[j].distance;
/// assert!(same_block(0, 3) && same_block(4, 7));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct SeedRun {
    /// The scores.
    pub outcome: SeedOutcome,
    /// The final image.
    pub x: Vec<f64>,
    /// The estimated views (nominal plus offsets).
    pub views: Vec<ViewParams>,
}

/// Runs `bcd` on `family` for every seed in `seeds`, in parallel over seeds (each run with
/// `Par::Seq`), and returns the outcomes in seed order.
///
/// # Errors
/// The errors of building a problem or of the BCD run (the first one met).
///
/// # Example
/// ```
/// use tomocal::calibration::{run_family, run_seed, Family};
/// use tomocal::bcd::{Bcd, BcdOptions, Gauge};
/// use tomocal::problem::TestProblemOptions;
/// // a tiny family: 8 x 8 images, 8 views in 2 blocks
/// let family = Family {
///     name: "tiny".into(),
///     options: TestProblemOptions {
///         n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///         ..Default::default()
///     },
///     gauge: Gauge::Nominal,
/// };
/// let options = BcdOptions { max_iter: 2, par: tomocal::Par::Seq, ..Default::default() };
/// let bcd = Bcd::default().with_options(options);
/// let outcomes = run_family(&bcd, &family, 3..5)?;
/// assert_eq!(outcomes.iter().map(|o| o.seed).collect::<Vec<_>>(), [3, 4]);
/// // each seed's outcome is the one run_seed gives alone (times aside)
/// let alone = run_seed(&bcd, &family, 4)?;
/// assert_eq!((outcomes[1].image, outcomes[1].success), (alone.image, alone.success));
/// # Ok::<(), tomocal::Error>(())
/// ```
pub fn run_family<L, N, A>(
    bcd: &Bcd<L, N, A>,
    family: &Family,
    seeds: std::ops::Range<u64>,
) -> Result<Vec<SeedOutcome>>
where
    L: LinearSolver + Clone,
    N: BoundedLeastSquares + Clone + Sync,
    A: FixedPointAccelerator + Clone + Send + Sync,
{
    let mut bcd = bcd.clone();
    bcd.options.par = Par::Seq;
    let seeds: Vec<u64> = seeds.collect();
    seeds
        .par_iter()
        .map(|&seed| run_seed(&bcd, family, seed))
        .collect()
}

/// One draw of the protocol (see [`run_family`]).
///
/// # Errors
/// The errors of building the problem or of the BCD run.
///
/// # Example
/// ```
/// use tomocal::calibration::{run_seed, Family};
/// use tomocal::bcd::{Bcd, BcdOptions, Gauge};
/// use tomocal::problem::TestProblemOptions;
/// // a tiny family: 8 x 8 images, 8 views in 2 blocks
/// let family = Family {
///     name: "tiny".into(),
///     options: TestProblemOptions {
///         n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///         ..Default::default()
///     },
///     gauge: Gauge::Nominal,
/// };
/// let options = BcdOptions { max_iter: 2, par: tomocal::Par::Seq, ..Default::default() };
/// let bcd = Bcd::default().with_options(options);
/// // the draw is the family's options with the seed replaced
/// let o = run_seed(&bcd, &family, 7)?;
/// assert_eq!(o.seed, 7);
/// let again = run_seed(&bcd, &family, 7)?;
/// assert_eq!((o.image, o.gauge_scale), (again.image, again.gauge_scale)); // reproducible
/// # Ok::<(), tomocal::Error>(())
/// ```
pub fn run_seed<L, N, A>(bcd: &Bcd<L, N, A>, family: &Family, seed: u64) -> Result<SeedOutcome>
where
    L: LinearSolver,
    N: BoundedLeastSquares,
    A: FixedPointAccelerator + Clone,
{
    let p = TestProblemOptions {
        seed,
        ..family.options.clone()
    }
    .build()?;
    let run = run_problem(bcd, &p, family.gauge, family.options.distance_perturbation)?;
    Ok(SeedOutcome {
        seed,
        ..run.outcome
    })
}

/// `||x - reference|| / ||reference||`.
fn relative_error(x: &[f64], reference: &[f64]) -> f64 {
    let d: Vec<f64> = x.iter().zip(reference).map(|(a, b)| a - b).collect();
    crate::linop::norm2(&d) / crate::linop::norm2(reference).max(f64::MIN_POSITIVE)
}

/// The protocol on one problem, however its data were made (a test problem, or data from
/// another projector through [`TestProblem::from_parts`]): BCD with `gauge`, the floor, the
/// gauge-free and strict scores with the criterion's width `width` (image widths), and the final
/// image and views.
///
/// # Errors
/// The errors of the floor's solve, of the BCD run and of [`gauge_fit`].
///
/// # Example
/// ```
/// use tomocal::accel::NoAcceleration;
/// use tomocal::bcd::{Bcd, BcdOptions, Gauge};
/// use tomocal::calibration::run_problem;
/// use tomocal::linear::HybridLsqr;
/// use tomocal::nonlinear::ImplicitFiltering;
/// use tomocal::problem::{DataModel, TestProblemOptions};
/// let p = TestProblemOptions { n: 16, data: DataModel::ExactLineIntegrals,
///     ..TestProblemOptions::appendix(3) }.build()?;
/// let bcd = Bcd::new(HybridLsqr::default(), ImplicitFiltering::default(), NoAcceleration::new())
///     .with_options(BcdOptions { max_iter: 4, ..Default::default() });
/// let run = run_problem(&bcd, &p, Gauge::Nominal, 0.25)?;
/// assert_eq!(run.x.len(), 256);
/// assert_eq!(run.views.len(), 180);
/// assert!(run.outcome.image_gauge_free < run.outcome.initial_image);
/// # Ok::<(), tomocal::Error>(())
/// ```
pub fn run_problem<L, N, A>(
    bcd: &Bcd<L, N, A>,
    p: &TestProblem,
    gauge: Gauge,
    width: f64,
) -> Result<SeedRun>
where
    L: LinearSolver,
    N: BoundedLeastSquares,
    A: FixedPointAccelerator + Clone,
{
    let start = Instant::now();
    let res = bcd.run(&BcdProblem::from_test(p).with_gauge(gauge), &mut NoObserver)?;
    let seconds = start.elapsed().as_secs_f64();
    let outcome = score(&bcd.linear, p, &res, width, seconds, bcd.options.par)?;
    Ok(SeedRun {
        outcome,
        x: res.x,
        views: res.views,
    })
}

/// The protocol's scores of a BCD result `res` on test problem `p` (see [`SeedOutcome`]):
/// the floors (`linear` with the true geometry, in the fixed frame and moved by the gauge
/// similarity), the gauge-free and strict errors, and the criterion with width `width` (image
/// widths). `seconds` is recorded as the run's time.
///
/// # Errors
/// The errors of the floors' solves and of [`gauge_fit`]; [`Error::InvalidOption`] for a
/// result without error records (a problem without its truth).
///
/// # Example
/// ```
/// use tomocal::bcd::{Bcd, BcdOptions, BcdProblem};
/// use tomocal::calibration::score;
/// use tomocal::problem::TestProblemOptions;
/// let p = TestProblemOptions { n: 16, ..TestProblemOptions::appendix(3) }.build()?;
/// let bcd = Bcd::default().with_options(BcdOptions { max_iter: 3, ..Default::default() });
/// let res = bcd.run(&BcdProblem::from_test(&p), &mut tomocal::observe::NoObserver)?;
/// let o = score(&bcd.linear, &p, &res, 0.25, 0.0, tomocal::Par::Seq)?;
/// assert_eq!(o.records, res.history.len());
/// // the strict image error is the returned image's, against the true image
/// let d: Vec<f64> = res.x.iter().zip(&p.x_true).map(|(a, b)| a - b).collect();
/// let strict = tomocal::linop::norm2(&d) / tomocal::linop::norm2(&p.x_true);
/// assert!((o.image - strict).abs() <= 1e-12 * strict);
/// // success is the criterion of the module docs
/// let criterion = o.image_gauge_free <= 1.1 * o.floor_gauge_free && o.gauge_distance_abs < 0.1 * 0.25;
/// assert_eq!(o.success, criterion);
/// # Ok::<(), tomocal::Error>(())
/// ```
pub fn score<L: LinearSolver>(
    linear: &L,
    p: &TestProblem,
    res: &crate::bcd::BcdResult,
    width: f64,
    seconds: f64,
    par: Par,
) -> Result<SeedOutcome> {
    if res.history.iter().any(|r| r.errors.is_none()) {
        return Err(Error::InvalidOption {
            option: "res",
            value: "a result without error records".into(),
            expected: "the result of a run on the test problem with its truth attached",
        });
    }
    // The floors' solves run to the solver's own stop (up to 100 iterations at the nominal
    // geometry's misfit); assembled, as BCD's image step is, they cost a fraction of the matrix-free
    // products (see `ImageOperator`).
    let assembled = |scan: &crate::geometry::FanBeam| -> Result<SparseProjector> {
        SparseProjector::build(p.grid, scan, par)?.with_transpose(par)
    };
    let a_true = assembled(&p.truth)?;
    let floor = linear
        .solve(
            &LinearProblem::new(&a_true, &p.b)
                .with_x_true(&p.x_true)
                .with_par(par),
            &mut NoObserver,
        )?
        .info
        .at_stop
        .rel_error
        .unwrap_or(f64::NAN);
    drop(a_true); // one assembled matrix at a time
    let errors = |k: usize| {
        res.history[k]
            .errors
            .expect("the test problem knows its truth")
    };
    let last = errors(res.history.len() - 1);
    let (w, nb) = (p.width(), p.layout.n_blocks());
    let worst = |j: usize| {
        (0..nb)
            .map(|k| (res.offsets[2 * k + j] - p.true_offsets[2 * k + j]).abs())
            .fold(0.0, f64::max)
    };
    let distance_abs = worst(1) / w;
    let angle_abs_deg = worst(0).to_degrees();
    let angles = &p.options.angles_deg;
    let step = if angles.len() > 1 {
        (angles[1] - angles[0]).abs()
    } else {
        f64::NAN
    };
    let gauge_fit = gauge_fit(p.truth.views(), &res.views)?;
    let abs_max = |v: &[f64]| v.iter().fold(0.0f64, |m, d| m.max(d.abs()));
    let gauge_distance_abs = abs_max(&gauge_fit.distance_residual) / w;
    // the image the data determine for the estimated frame, and the floor in that frame: the
    // same solver with the true geometry moved by the similarity
    let (s, alpha) = (gauge_fit.scale, gauge_fit.rotation);
    let moved = p.moved_truth(s, alpha)?;
    let moved_views: Vec<ViewParams> = p
        .truth
        .views()
        .iter()
        .map(|v| ViewParams::new(v.angle + alpha, s * v.distance))
        .collect();
    let a_moved = assembled(&p.truth.with_views(moved_views)?)?;
    let floor_gauge_free = linear
        .solve(
            &LinearProblem::new(&a_moved, &p.b)
                .with_x_true(&moved)
                .with_par(par),
            &mut NoObserver,
        )?
        .info
        .at_stop
        .rel_error
        .unwrap_or(f64::NAN);
    let image_gauge_free = relative_error(&res.x, &moved);
    let success = image_gauge_free <= 1.1 * floor_gauge_free && gauge_distance_abs < 0.1 * width;
    // the strict image error of the returned image (the history's last record describes the
    // iterate, which an accelerator may have extrapolated)
    let image_strict = relative_error(&res.x, &p.x_true);
    let success_strict = image_strict <= 1.1 * floor && distance_abs < 0.1 * width;
    Ok(SeedOutcome {
        seed: p.options.seed,
        floor,
        initial_image: errors(0).image,
        image_gauge_free,
        floor_gauge_free,
        gauge_distance_abs,
        gauge_angle_abs_deg: abs_max(&gauge_fit.angle_residual).to_degrees(),
        gauge_scale: gauge_fit.scale,
        gauge_rotation_deg: gauge_fit.rotation.to_degrees(),
        image: image_strict,
        angle_rel: last.angle,
        distance_rel: last.distance,
        distance_abs,
        angle_abs_deg,
        angle_abs_steps: angle_abs_deg / step,
        records: res.history.len(),
        seconds,
        success,
        success_strict,
    })
}

/// The common magnification and rotation of an estimated scan against a reference, and the
/// per-view differences left once they are removed.
///
/// The fan is rigid with its source, so scaling every source distance by `s` and turning every
/// source angle by `alpha` (with the image scaled and turned to match) leaves continuous data
/// unchanged: only the pixel grid of test data made with the same projector tells them apart
/// (docs/calibration.md, "The gauge"). The residuals are what the data determine on their own.
#[derive(Debug, Clone, PartialEq)]
///
/// # Example
/// ```
/// use tomocal::calibration::gauge_fit;
/// use tomocal::geometry::ViewParams;
/// let reference = [ViewParams::new(0.0, 10.0), ViewParams::new(3.0, 20.0)];
/// // the second angle wraps past pi: the difference is taken in [-pi, pi)
/// let wrapped = 3.0 + 0.1 - std::f64::consts::TAU;
/// let estimate = [ViewParams::new(0.1, 10.0), ViewParams::new(wrapped, 20.0)];
/// let fit = gauge_fit(&reference, &estimate)?;
/// assert!((fit.rotation - 0.1).abs() < 1e-12);
/// assert_eq!(fit.scale, 1.0);
/// assert!(fit.distance_residual.iter().chain(&fit.angle_residual).all(|r| r.abs() < 1e-12));
/// # Ok::<(), tomocal::Error>(())
/// ```
pub struct GaugeFit {
    /// Least-squares common scale of the distances, `sum R_e R_r / sum R_r^2`.
    pub scale: f64,
    /// Mean angle difference, radians (each difference wrapped to `[-pi, pi)` first).
    pub rotation: f64,
    /// Per view, `R_e - scale R_r` (length).
    pub distance_residual: Vec<f64>,
    /// Per view, `theta_e - theta_r - rotation`, wrapped to `[-pi, pi)`, radians.
    pub angle_residual: Vec<f64>,
}

/// Fits the gauge (a common scale of the distances and a common rotation) that takes
/// `reference` closest to `estimate`, view by view.
///
/// # Errors
/// [`Error::DimensionMismatch`] when the scans differ in length or are empty,
/// [`Error::NonFinite`] for a non-finite angle or distance (its index in
/// `[angle_0, distance_0, angle_1, ...]`) or a scale or residual that overflows,
/// [`Error::InvalidGeometry`] when every reference distance is zero.
///
/// # Example
/// ```
/// use tomocal::calibration::gauge_fit;
/// use tomocal::geometry::ViewParams;
/// let truth: Vec<ViewParams> = (0..8).map(|k| ViewParams::new(0.8 * k as f64, 100.0 + k as f64)).collect();
/// // the same scan magnified by 3% and turned by 0.01 rad, with one view 0.5 further out
/// let mut moved: Vec<ViewParams> =
///     truth.iter().map(|v| ViewParams::new(v.angle + 0.01, 1.03 * v.distance)).collect();
/// moved[2].distance += 0.5;
/// let fit = gauge_fit(&truth, &moved).unwrap();
/// assert!((fit.scale - 1.03).abs() < 1e-3 && (fit.rotation - 0.01).abs() < 1e-12);
/// assert!(fit.distance_residual[2] > 0.4 && fit.distance_residual[0].abs() < 0.1);
/// assert!(fit.angle_residual.iter().all(|a| a.abs() < 1e-12));
/// ```
pub fn gauge_fit(reference: &[ViewParams], estimate: &[ViewParams]) -> Result<GaugeFit> {
    if reference.is_empty() || reference.len() != estimate.len() {
        return Err(Error::DimensionMismatch {
            what: "estimated views (as many as the reference's, at least one)",
            expected: reference.len().max(1),
            found: estimate.len(),
        });
    }
    for (what, scan) in [
        ("reference views [angle_0, distance_0, ...]", reference),
        ("estimated views [angle_0, distance_0, ...]", estimate),
    ] {
        let flat: Vec<f64> = scan.iter().flat_map(|v| [v.angle, v.distance]).collect();
        ensure_finite(what, &flat)?;
    }
    let wrap = |a: f64| {
        (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
    };
    // the sums in units of the largest distances, so that no product overflows
    let big = |s: &[ViewParams]| s.iter().fold(0.0f64, |m, v| m.max(v.distance.abs()));
    let (a, b) = (big(reference), big(estimate));
    if a == 0.0 {
        return Err(Error::InvalidGeometry {
            view: None,
            reason: "every reference distance is zero: no scale to fit".into(),
        });
    }
    let b = if b > 0.0 { b } else { 1.0 };
    let (cross, square) = reference
        .iter()
        .zip(estimate)
        .fold((0.0, 0.0), |(c, q), (r, e)| {
            let (r, e) = (r.distance / a, e.distance / b);
            (c + e * r, q + r * r)
        });
    let scale = cross / square * (b / a);
    let turns: Vec<f64> = reference
        .iter()
        .zip(estimate)
        .map(|(r, e)| wrap(wrap(e.angle) - wrap(r.angle)))
        .collect();
    let rotation = turns.iter().sum::<f64>() / turns.len() as f64;
    let fit = GaugeFit {
        scale,
        rotation,
        distance_residual: reference
            .iter()
            .zip(estimate)
            .map(|(r, e)| e.distance - scale * r.distance)
            .collect(),
        angle_residual: turns.iter().map(|t| wrap(t - rotation)).collect(),
    };
    ensure_finite("gauge fit (scale, then distance residuals)", &[fit.scale])?;
    ensure_finite("gauge fit distance residuals", &fit.distance_residual)?;
    Ok(fit)
}

/// Success rate, medians and worst cases of a set of outcomes.
///
/// # Example
/// ```
/// use tomocal::calibration::{run_family, Family, Summary};
/// use tomocal::bcd::{Bcd, BcdOptions, Gauge};
/// use tomocal::problem::TestProblemOptions;
/// // a tiny family: 8 x 8 images, 8 views in 2 blocks
/// let family = Family {
///     name: "tiny".into(),
///     options: TestProblemOptions {
///         n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///         ..Default::default()
///     },
///     gauge: Gauge::Nominal,
/// };
/// let options = BcdOptions { max_iter: 2, par: tomocal::Par::Seq, ..Default::default() };
/// let bcd = Bcd::default().with_options(options);
/// let outcomes = run_family(&bcd, &family, 0..3)?;
/// let s = Summary::new(&outcomes);
/// assert_eq!(s.seeds, 3);
/// assert_eq!(s.successes, outcomes.iter().filter(|o| o.success).count());
/// assert_eq!(s.rate(), s.successes as f64 / 3.0);
/// assert!(s.median_ratio <= s.worst_ratio);
/// // no draws: a rate of NaN, not a division panic
/// assert!(Summary::new(&[]).rate().is_nan());
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    /// Number of draws.
    pub seeds: usize,
    /// Draws that succeeded (the gauge-free criterion).
    pub successes: usize,
    /// Draws that succeeded by the strict criterion.
    pub successes_strict: usize,
    /// Median of `image_gauge_free / floor_gauge_free` (the gauge-free error over the floor in
    /// the same frame).
    pub median_ratio: f64,
    /// Worst `image_gauge_free / floor_gauge_free`.
    pub worst_ratio: f64,
    /// Worst gauge-free distance error (image widths).
    pub worst_gauge_distance_abs: f64,
    /// Median of the strict `image / floor`.
    pub median_ratio_strict: f64,
    /// Median relative distance-offset error.
    pub median_distance_rel: f64,
    /// Worst absolute distance-offset error (image widths).
    pub worst_distance_abs: f64,
    /// Median relative angle-offset error.
    pub median_angle_rel: f64,
    /// Median worst-block angle error in angular steps.
    pub median_angle_steps: f64,
    /// Median run time, seconds.
    pub median_seconds: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

impl Summary {
    /// Summarizes `outcomes`.
    pub fn new(outcomes: &[SeedOutcome]) -> Self {
        let col = |f: fn(&SeedOutcome) -> f64| outcomes.iter().map(f).collect::<Vec<_>>();
        let max = |v: Vec<f64>| v.into_iter().fold(f64::NAN, f64::max);
        Self {
            seeds: outcomes.len(),
            successes: outcomes.iter().filter(|o| o.success).count(),
            successes_strict: outcomes.iter().filter(|o| o.success_strict).count(),
            median_ratio: median(col(|o| o.image_gauge_free / o.floor_gauge_free)),
            worst_ratio: max(col(|o| o.image_gauge_free / o.floor_gauge_free)),
            worst_gauge_distance_abs: max(col(|o| o.gauge_distance_abs)),
            median_ratio_strict: median(col(|o| o.image / o.floor)),
            median_distance_rel: median(col(|o| o.distance_rel)),
            worst_distance_abs: max(col(|o| o.distance_abs)),
            median_angle_rel: median(col(|o| o.angle_rel)),
            median_angle_steps: median(col(|o| o.angle_abs_steps)),
            median_seconds: median(col(|o| o.seconds)),
        }
    }

    /// The success rate in `[0, 1]` (NaN for no draws).
    pub fn rate(&self) -> f64 {
        self.successes as f64 / self.seeds as f64
    }

    /// The markdown table header matching [`Summary::markdown_row`].
    pub fn markdown_header() -> &'static str {
        "| family | method | success (gauge-free) | median image/floor | worst image/floor | \
         worst R err, gauge-free (widths) | strict success | strict median image/floor | \
         strict worst R err (widths) | strict median worst angle err (steps) | median time (s) |\n\
         |---|---|---|---|---|---|---|---|---|---|---|"
    }

    /// One markdown table row (the gauge-free columns first; the strict ones, which score the
    /// gauge too, after them).
    pub fn markdown_row(&self, family: &str, method: &str) -> String {
        format!(
            "| {family} | {method} | {}/{} ({:.0}%) | {:.3} | {:.3} | {:.4} | {}/{} | {:.3} | {:.4} | {:.3} | {:.2} |",
            self.successes,
            self.seeds,
            100.0 * self.rate(),
            self.median_ratio,
            self.worst_ratio,
            self.worst_gauge_distance_abs,
            self.successes_strict,
            self.seeds,
            self.median_ratio_strict,
            self.worst_distance_abs,
            self.median_angle_steps,
            self.median_seconds
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outcome(seed: u64, image: f64, success: bool) -> SeedOutcome {
        SeedOutcome {
            seed,
            floor: 0.1,
            initial_image: 0.8,
            image_gauge_free: image,
            floor_gauge_free: 0.1,
            gauge_distance_abs: 0.001 * seed as f64,
            gauge_angle_abs_deg: 0.01,
            gauge_scale: 1.0,
            gauge_rotation_deg: 0.0,
            image: 2.0 * image,
            angle_rel: 0.5,
            distance_rel: 0.01 * seed as f64,
            distance_abs: 0.002 * seed as f64,
            angle_abs_deg: 0.01,
            angle_abs_steps: 0.005,
            records: 5,
            seconds: seed as f64,
            success,
            success_strict: false,
        }
    }

    #[test]
    fn summary_counts_and_medians() {
        let o = [
            outcome(1, 0.10, true),
            outcome(2, 0.30, false),
            outcome(3, 0.105, true),
        ];
        let s = Summary::new(&o);
        assert_eq!((s.seeds, s.successes), (3, 2));
        assert!((s.median_ratio - 1.05).abs() < 1e-12);
        assert!((s.worst_ratio - 3.0).abs() < 1e-12);
        assert!((s.median_seconds - 2.0).abs() < 1e-12);
        assert!((s.worst_distance_abs - 0.006).abs() < 1e-15);
        assert!((s.worst_gauge_distance_abs - 0.003).abs() < 1e-15);
        assert!((s.median_ratio_strict - 2.1).abs() < 1e-12);
        assert_eq!(s.successes_strict, 0);
        assert!(s
            .markdown_row("f", "m")
            .starts_with("| f | m | 2/3 (67%) | 1.050 |"));
        assert_eq!(median(vec![4.0, 1.0, 3.0, 2.0]), 2.5);
    }

    #[test]
    fn per_view_family_bounds_equal_the_support() {
        let f = Family::per_view(64, 0.5);
        assert_eq!(f.options.n_blocks, 180);
        // +-0.25 widths = 0.125 of R = 2 widths; +-0.25 degrees = 0.125 of the 2-degree step
        assert!((f.options.distance_bound - 0.125).abs() < 1e-15);
        assert!((f.options.angle_bound - 0.125).abs() < 1e-15);
    }
}
