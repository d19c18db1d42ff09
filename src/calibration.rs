//! A success-rate protocol for self-calibration: run BCD on many random draws of a problem family
//! and count how often it recovers the image and the source distances.
//!
//! One draw (a seed) **succeeds** when both hold:
//! - the final image error is within 10% of the *floor*, the error of the same linear solver with
//!   the true geometry: `image <= 1.1 floor`;
//! - the worst block's absolute distance-offset error is below 10% of the perturbation width:
//!   `max_k |dR_k - dR_k^true| < 0.1 w` (image widths; `w` is
//!   [`TestProblemOptions::distance_perturbation`], the width of the uniform draw).
//!
//! Angles are reported (relative, degrees, and fractions of the angular step) but are not part
//! of the criterion: at the paper's sizes an angle offset of a tenth of a degree moves the image
//! edge by a few hundredths of a pixel, and a common angle offset is nearly a rotation of the
//! image (a gauge).
//!
//! The common part of the distance offsets (a magnification) and of the angle offsets (a
//! rotation) is an exact gauge of continuous data; on test problems only the pixel grid of the
//! inverse crime identifies it. [`SeedOutcome::gauge_scale`] and
//! [`SeedOutcome::gauge_distance_abs`] ([`gauge_fit`]) separate it from what the data determine.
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
//! assert!(outcomes.iter().all(|o| o.image <= o.initial_image));
//! ```

use crate::accel::FixedPointAccelerator;
use crate::bcd::{Bcd, BcdProblem};
use crate::error::{ensure_finite, Error, Result};
use crate::geometry::ViewParams;
use crate::linear::{LinearProblem, LinearSolver};
use crate::nonlinear::BoundedLeastSquares;
use crate::observe::NoObserver;
use crate::problem::{PhantomChoice, TestProblemOptions};
use crate::Par;
use rayon::prelude::*;
use std::time::Instant;

/// A problem family: test-problem options whose `seed` the protocol varies.
#[derive(Debug, Clone, PartialEq)]
pub struct Family {
    /// A short name for tables.
    pub name: String,
    /// The options (the seed is replaced per draw).
    pub options: TestProblemOptions,
}

impl Family {
    /// The paper's appendix example ([`TestProblemOptions::appendix`]): `N = 64`, 4 blocks,
    /// offsets `U(-0.125, 0.125)` (widths, degrees), bounds `+-0.25`, 1% noise.
    pub fn appendix() -> Self {
        Self {
            name: "appendix".into(),
            options: TestProblemOptions::appendix(0),
        }
    }

    /// Per-view offsets `U(-w/2, w/2)` (image widths and degrees) at size `n`, Shepp-Logan, bounds
    /// equal to the support of the draw, 1% noise.
    pub fn per_view(n: usize, width: f64) -> Self {
        let base = TestProblemOptions::default();
        let n_views = base.angles_deg.len();
        let step = base.angles_deg[1] - base.angles_deg[0];
        Self {
            name: format!("per-view U(+-{}) N={n}", width / 2.0),
            options: TestProblemOptions {
                n,
                n_blocks: n_views,
                distance_perturbation: width,
                angle_perturbation_deg: width,
                distance_bound: width / 2.0 / base.distance,
                angle_bound: width / 2.0 / step,
                ..base
            },
        }
    }

    /// The same family at another image size.
    pub fn with_size(mut self, n: usize) -> Self {
        self.options.n = n;
        if !self.name.contains("N=") {
            self.name = format!("{} N={n}", self.name);
        }
        self
    }

    /// The same family with another true image (for example the spine).
    pub fn with_phantom(mut self, name: &str, phantom: PhantomChoice) -> Self {
        self.options.phantom = phantom;
        self.name = format!("{} {name}", self.name);
        self
    }
}

/// What one draw gave.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeedOutcome {
    /// The seed of the draw.
    pub seed: u64,
    /// Image error of the linear solver with the true geometry.
    pub floor: f64,
    /// Image error with the nominal geometry (BCD's first record).
    pub initial_image: f64,
    /// Final image error.
    pub image: f64,
    /// Final relative angle-offset error (the paper's: `||dtheta - dtheta*|| / ||dtheta*||`).
    pub angle_rel: f64,
    /// Final relative distance-offset error.
    pub distance_rel: f64,
    /// Worst block's absolute distance-offset error, image widths.
    pub distance_abs: f64,
    /// Worst block's absolute angle-offset error, degrees.
    pub angle_abs_deg: f64,
    /// The same as a fraction of the angular step.
    pub angle_abs_steps: f64,
    /// The common magnification of the estimated distances over the true ones
    /// ([`gauge_fit`]); 1 when the common distance offset is right.
    pub gauge_scale: f64,
    /// Worst view's distance error once the common magnification is removed
    /// ([`GaugeFit::distance_residual`]), image widths: the part of the geometry the data
    /// identify without the inverse crime (docs/calibration.md, "The gauge").
    pub gauge_distance_abs: f64,
    /// History records of the run.
    pub records: usize,
    /// Wall time of the BCD run (single-threaded), seconds.
    pub seconds: f64,
    /// The success criterion of the module docs.
    pub success: bool,
}

/// Runs `bcd` on `family` for every seed in `seeds`, in parallel over seeds (each run with
/// `Par::Seq`), and returns the outcomes in seed order.
///
/// # Errors
/// The errors of building a problem or of the BCD run (the first one met).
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
    let a_true = p.true_operator()?;
    let floor = bcd
        .linear
        .solve(
            &LinearProblem::new(&a_true, &p.b)
                .with_x_true(&p.x_true)
                .with_par(bcd.options.par),
            &mut NoObserver,
        )?
        .info
        .at_stop
        .rel_error
        .unwrap_or(f64::NAN);
    let start = Instant::now();
    let res = bcd.run(&BcdProblem::from_test(&p), &mut NoObserver)?;
    let seconds = start.elapsed().as_secs_f64();
    let errors = |k: usize| {
        res.history[k]
            .errors
            .expect("the test problem knows its truth")
    };
    let last = errors(res.history.len() - 1);
    let (width, nb) = (p.width(), p.layout.n_blocks());
    let worst = |j: usize| {
        (0..nb)
            .map(|k| (res.offsets[2 * k + j] - p.true_offsets[2 * k + j]).abs())
            .fold(0.0, f64::max)
    };
    let distance_abs = worst(1) / width;
    let angle_abs_deg = worst(0).to_degrees();
    let angles = &family.options.angles_deg;
    let step = if angles.len() > 1 {
        (angles[1] - angles[0]).abs()
    } else {
        f64::NAN
    };
    let gauge = gauge_fit(p.truth.views(), &res.views)?;
    let gauge_distance_abs = gauge
        .distance_residual
        .iter()
        .fold(0.0f64, |m, d| m.max(d.abs()))
        / width;
    let success =
        last.image <= 1.1 * floor && distance_abs < 0.1 * family.options.distance_perturbation;
    Ok(SeedOutcome {
        seed,
        floor,
        initial_image: errors(0).image,
        image: last.image,
        angle_rel: last.angle,
        distance_rel: last.distance,
        distance_abs,
        angle_abs_deg,
        angle_abs_steps: angle_abs_deg / step,
        gauge_scale: gauge.scale,
        gauge_distance_abs,
        records: res.history.len(),
        seconds,
        success,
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
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    /// Number of draws.
    pub seeds: usize,
    /// Draws that succeeded.
    pub successes: usize,
    /// Median of `image / floor`.
    pub median_ratio: f64,
    /// Worst `image / floor`.
    pub worst_ratio: f64,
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
            median_ratio: median(col(|o| o.image / o.floor)),
            worst_ratio: max(col(|o| o.image / o.floor)),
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
        "| family | method | success | median image/floor | worst image/floor | median R err (rel) | \
         worst R err (widths) | median angle err (rel) | median angle err (steps) | median time (s) |\n\
         |---|---|---|---|---|---|---|---|---|---|"
    }

    /// One markdown table row.
    pub fn markdown_row(&self, family: &str, method: &str) -> String {
        format!(
            "| {family} | {method} | {}/{} ({:.0}%) | {:.3} | {:.3} | {:.4} | {:.4} | {:.3} | {:.3} | {:.2} |",
            self.successes,
            self.seeds,
            100.0 * self.rate(),
            self.median_ratio,
            self.worst_ratio,
            self.median_distance_rel,
            self.worst_distance_abs,
            self.median_angle_rel,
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
            image,
            angle_rel: 0.5,
            distance_rel: 0.01 * seed as f64,
            distance_abs: 0.001 * seed as f64,
            angle_abs_deg: 0.01,
            angle_abs_steps: 0.005,
            gauge_scale: 1.0,
            gauge_distance_abs: 0.001,
            records: 5,
            seconds: seed as f64,
            success,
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
        assert!((s.worst_distance_abs - 0.003).abs() < 1e-15);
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
