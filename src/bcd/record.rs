//! Per-iteration records, results and stop reasons of the BCD driver.

use super::BcdProblem;
use crate::error::{ensure_len, Result};
use crate::geometry::{ParamLayout, ViewParams};
use std::fmt;
use std::io::IsTerminal;
use std::time::Duration;

/// Errors against the truth, defined exactly as the paper's code does (relative errors of the
/// **perturbation** vectors, so the starting guess 0 gives exactly 1).
///
/// # Example
/// ```
/// use tomocal::bcd::{Bcd, BcdOptions, BcdProblem};
/// use tomocal::observe::NoObserver;
/// use tomocal::problem::TestProblemOptions;
/// let p = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///     ..Default::default()
/// }.build()?;
/// let res = Bcd::default().with_options(BcdOptions { max_iter: 2, ..Default::default() })
///     .run(&BcdProblem::from_test(&p), &mut NoObserver)?;
/// // record 1 has the starting offsets, zero: their errors are exactly 1
/// let e = res.history[0].errors.unwrap();
/// assert_eq!((e.angle, e.distance, e.combined), (1.0, 1.0, 1.0));
/// assert!(e.image > 0.0);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthErrors {
    /// `||x - x_true|| / ||x_true||`.
    pub image: f64,
    /// `||dtheta - dtheta_true|| / ||dtheta_true||` (the paper's `angleErrors`).
    pub angle: f64,
    /// `||dR - dR_true|| / ||dR_true||` (the paper's `RErrors`).
    pub distance: f64,
    /// The paper's `pErrors`: the relative error of the stacked vector
    /// `[dR (image widths), dtheta (degrees)]`, which mixes the two units as the paper does.
    pub combined: f64,
}

/// One BCD iteration (also what an observer sees).
///
/// # Example
/// ```
/// use tomocal::bcd::BcdRecord;
/// use tomocal::observe::{from_fn, Control};
/// use tomocal::bcd::{Bcd, BcdOptions, BcdProblem};
/// use tomocal::problem::TestProblemOptions;
/// let p = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///     ..Default::default()
/// }.build()?;
/// let mut seen: Vec<BcdRecord> = Vec::new();
/// let mut obs = from_fn(|r: &BcdRecord| { seen.push(*r); Control::Continue });
/// let options = BcdOptions { max_iter: 3, stop_tol: 0.0, ..Default::default() };
/// let res = Bcd::default().with_options(options).run(&BcdProblem::from_test(&p), &mut obs)?;
/// assert_eq!(seen, res.history);
/// // record 1 is the first image: no change to measure, no sweep of g
/// assert_eq!((seen[0].iter, seen[0].rel_change, seen[0].g_evals), (1, None, 0));
/// // each later record is one sweep (no acceleration)
/// assert!(seen[1..].iter().all(|r| r.rel_change.is_some() && r.g_evals == 1));
/// assert!(seen.iter().all(|r| r.errors.is_some() && r.linear_iterations > 0));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BcdRecord {
    /// Record number, from 1 (record 1 is the reconstruction with the starting geometry).
    pub iter: usize,
    /// `||x_k - x_{k-1}|| / ||x_{k-1}||` (none for record 1).
    pub rel_change: Option<f64>,
    /// `||A(p_k) x_k - b|| / ||b||`.
    pub rel_residual: f64,
    /// Errors against the truth, when the problem has it.
    pub errors: Option<TruthErrors>,
    /// Linear-solver iterations spent in this record's image steps.
    pub linear_iterations: usize,
    /// Regularization parameter of the last image step, where the solver has one.
    pub reg_param: Option<f64>,
    /// Residual evaluations spent by the geometry fits in this record.
    pub nls_evals: usize,
    /// Evaluations of the sweep `g` in this record (2 for Irons-Tuck; 0 for record 1, the
    /// initial solve).
    pub g_evals: usize,
    /// True when the accelerator's own safeguard took the plain step (tiny denominator, ...).
    pub accel_safeguard: bool,
    /// True when the driver rejected the accelerated image (its misfit exceeded the last
    /// iterate's) and kept the plain sweep's image.
    pub rejected: bool,
    /// The shift added to every distance offset by the common-distance scan just before this
    /// record's sweep ([`super::CommonShiftScan`]), when it found one.
    pub common_shift: Option<f64>,
    /// Blocks the outlier search moved in this record's geometry step.
    pub reseeded: usize,
    /// Time in the geometry step.
    pub geometry_time: Duration,
    /// Time in the image step.
    pub image_time: Duration,
    /// Time since the run started.
    pub elapsed: Duration,
}

/// Why a BCD run ended.
///
/// # Example
/// ```
/// use tomocal::bcd::BcdStop;
/// use tomocal::bcd::{Bcd, BcdOptions, BcdProblem};
/// use tomocal::observe::NoObserver;
/// use tomocal::problem::TestProblemOptions;
/// let p = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///     ..Default::default()
/// }.build()?;
/// let run = |max_iter, stop_tol| {
///     Bcd::default().with_options(BcdOptions { max_iter, stop_tol, ..Default::default() })
///         .run(&BcdProblem::from_test(&p), &mut NoObserver)
/// };
/// // any change is below a tolerance of 10: the rule fires at record 2, the first it can
/// let loose = run(10, 10.0)?;
/// assert_eq!((loose.stop, loose.history.len()), (BcdStop::RelChange, 2));
/// assert!(loose.stop.is_success());
/// // with no tolerance the record budget ends the run
/// let strict = run(3, 0.0)?;
/// assert_eq!((strict.stop, strict.history.len()), (BcdStop::MaxIter, 3));
/// assert!(!strict.stop.is_success());
/// # Ok::<(), tomocal::Error>(())
/// ```
#[non_exhaustive]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BcdStop {
    /// `max_iter` records were made.
    MaxIter,
    /// The relative change of the image fell below `stop_tol`, and the data misfit's below
    /// `10 stop_tol`.
    RelChange,
    /// The observer asked to stop.
    Cancelled,
}

impl BcdStop {
    /// True when the stopping rule fired.
    pub fn is_success(&self) -> bool {
        matches!(self, BcdStop::RelChange)
    }
}

impl fmt::Display for BcdStop {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            BcdStop::MaxIter => "reached maximum number of iterations",
            BcdStop::RelChange => "relative change of the image below tolerance",
            BcdStop::Cancelled => "cancelled by the observer",
        })
    }
}

/// The result of a BCD run.
///
/// # Example
/// ```
/// use tomocal::bcd::{Bcd, BcdOptions, BcdProblem};
/// use tomocal::observe::NoObserver;
/// use tomocal::problem::TestProblemOptions;
/// let p = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///     ..Default::default()
/// }.build()?;
/// let res = Bcd::default().with_options(BcdOptions { max_iter: 3, ..Default::default() })
///     .run(&BcdProblem::from_test(&p), &mut NoObserver)?;
/// // the estimated views are the nominal ones moved by the offsets, which respect the bounds
/// assert_eq!(res.views, p.layout.apply(p.nominal.views(), &res.offsets)?);
/// assert!(p.bounds.contains(&res.offsets));
/// assert_eq!((res.x.len(), res.x_initial.len()), (64, 64));
/// assert!(res.history.len() <= 3);
/// assert!(res.to_string().starts_with("BCD: "));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct BcdResult {
    /// The final image: the image step at the returned geometry. When the last iterate was an
    /// accelerated image (an extrapolation, which need not be the reconstruction for any
    /// geometry), the image is solved once more at the final offsets; the history's last record
    /// and [`BcdResult::state`] still describe the iterate.
    pub x: Vec<f64>,
    /// The estimated offsets `[dtheta_0, dR_0, ...]` (radians, length), inside the bounds.
    pub offsets: Vec<f64>,
    /// The estimated per-view parameters (nominal plus offsets).
    pub views: Vec<ViewParams>,
    /// The first reconstruction, with the starting geometry.
    pub x_initial: Vec<f64>,
    /// One record per iteration.
    pub history: Vec<BcdRecord>,
    /// Why it stopped.
    pub stop: BcdStop,
    /// True when the start fitted the data better than the run's result, both reconstructed
    /// with the same fixed effort ([`super::JUDGE_ITERATIONS`] CGLS iterations from zero), so
    /// the start is returned: `offsets` are the starting offsets and `x` is `x_initial`. The
    /// history still shows the run.
    pub kept_start: bool,
    /// Total time.
    pub elapsed: Duration,
    /// The state after the last record (see [`BcdResult::state`]).
    pub(crate) last: super::BcdState,
}

impl BcdResult {
    /// The state after the last record, to resume the run with [`super::Bcd::resume`] (for
    /// example with a larger `max_iter`, or after the observer cancelled it) or to save with
    /// [`super::BcdState::save`]. After a refinement stage ([`super::Refine`]) it is the first
    /// stage's last state: resuming from it runs the refinement stage again.
    pub fn state(&self) -> super::BcdState {
        self.last.clone()
    }

    /// The estimated offsets per block of `layout` (the problem's), in degrees and the scan's
    /// length unit. In the default gauge ([`super::Gauge::Nominal`]) they are anchored: their
    /// view-weighted mean angle is zero and their common distance scale is the nominal one,
    /// since the data cannot see either (`docs/calibration.md`).
    ///
    /// # Errors
    /// [`crate::Error::DimensionMismatch`] when `layout` has another number of unknowns.
    ///
    /// # Example
    /// ```
    /// use tomocal::bcd::{Bcd, BcdOptions, BcdProblem};
    /// let p = tomocal::problem::TestProblemOptions { n: 16, ..Default::default() }.build()?;
    /// let res = Bcd::default().with_options(BcdOptions { max_iter: 2, ..Default::default() })
    ///     .run(&BcdProblem::from_test(&p), &mut tomocal::observe::NoObserver)?;
    /// let blocks = res.block_offsets(&p.layout)?;
    /// assert_eq!(blocks[1].views, p.layout.views_of(1));
    /// assert_eq!(blocks[1].angle_deg, res.offsets[2].to_degrees());
    /// assert_eq!(blocks[1].distance, res.offsets[3]);
    /// # Ok::<(), tomocal::Error>(())
    /// ```
    pub fn block_offsets(&self, layout: &ParamLayout) -> Result<Vec<BlockOffset>> {
        ensure_len(
            "offsets of the layout",
            layout.n_params(),
            self.offsets.len(),
        )?;
        Ok((0..layout.n_blocks())
            .map(|k| BlockOffset {
                views: layout.views_of(k),
                angle_deg: self.offsets[2 * k].to_degrees(),
                distance: self.offsets[2 * k + 1],
            })
            .collect())
    }
}

/// One block's estimated offsets from the nominal geometry ([`BcdResult::block_offsets`]).
///
/// # Example
/// ```
/// use tomocal::bcd::BlockOffset;
/// let b = BlockOffset { views: 0..30, angle_deg: 0.1, distance: -2.0 };
/// assert_eq!(b.to_string(), "views 0..30: angle +0.1000 deg, distance -2.0000");
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct BlockOffset {
    /// The block's views.
    pub views: std::ops::Range<usize>,
    /// Source-angle offset, degrees.
    pub angle_deg: f64,
    /// Source-distance offset, in the scan's length unit.
    pub distance: f64,
}

impl fmt::Display for BlockOffset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "views {}..{}: angle {:+.4} deg, distance {:+.4}",
            self.views.start, self.views.end, self.angle_deg, self.distance
        )
    }
}

impl fmt::Display for BcdResult {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "BCD: {} after {} records in {:.2} s",
            self.stop,
            self.history.len(),
            self.elapsed.as_secs_f64()
        )?;
        writeln!(
            f,
            "| iter | rel. change | rel. residual | image err | angle err | R err | param err | lin. its | nls evals | g | geometry s | image s |"
        )?;
        writeln!(f, "|---|---|---|---|---|---|---|---|---|---|---|---|")?;
        // g column: `*` the driver rejected the accelerated image, `+` the accelerator fell back
        let opt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4}"));
        for r in &self.history {
            let e = r.errors;
            writeln!(
                f,
                "| {} | {} | {:.5} | {} | {} | {} | {} | {} | {} | {}{} | {:.3} | {:.3} |",
                r.iter,
                opt(r.rel_change),
                r.rel_residual,
                opt(e.map(|e| e.image)),
                opt(e.map(|e| e.angle)),
                opt(e.map(|e| e.distance)),
                opt(e.map(|e| e.combined)),
                r.linear_iterations,
                r.nls_evals,
                r.g_evals,
                if r.rejected {
                    "*"
                } else if r.accel_safeguard {
                    "+"
                } else {
                    ""
                },
                r.geometry_time.as_secs_f64(),
                r.image_time.as_secs_f64(),
            )?;
        }
        for r in &self.history {
            if let Some(shift) = r.common_shift {
                writeln!(
                    f,
                    "common-distance scan: every distance offset shifted by {shift:+.4} before record {}",
                    r.iter
                )?;
            }
        }
        Ok(())
    }
}

/// Computes [`TruthErrors`] when the problem carries the truth.
pub(crate) struct ErrorTracker {
    x_true: Option<Vec<f64>>,
    p_true: Option<Vec<f64>>,
    width: f64,
}

impl ErrorTracker {
    pub fn new(problem: &BcdProblem) -> Self {
        Self {
            x_true: problem.x_true.map(<[f64]>::to_vec),
            p_true: problem.p_true.map(<[f64]>::to_vec),
            width: problem.grid.width(),
        }
    }

    pub fn errors(&self, x: &[f64], p: &[f64]) -> Option<TruthErrors> {
        let (xt, pt) = (self.x_true.as_ref()?, self.p_true.as_ref()?);
        let rel = |a: &[f64], b: &[f64]| {
            let num: f64 = a.iter().zip(b).map(|(u, v)| (u - v).powi(2)).sum();
            let den: f64 = b.iter().map(|v| v * v).sum();
            if den > 0.0 {
                (num / den).sqrt()
            } else {
                num.sqrt()
            }
        };
        let angles =
            |v: &[f64]| -> Vec<f64> { v.iter().step_by(2).map(|a| a.to_degrees()).collect() };
        let dists = |v: &[f64]| -> Vec<f64> {
            v.iter()
                .skip(1)
                .step_by(2)
                .map(|d| d / self.width)
                .collect()
        };
        let stacked = |v: &[f64]| -> Vec<f64> {
            let mut s = dists(v);
            s.extend(angles(v));
            s
        };
        Some(TruthErrors {
            image: rel(x, xt),
            angle: rel(&angles(p), &angles(pt)),
            distance: rel(&dists(p), &dists(pt)),
            combined: rel(&stacked(p), &stacked(pt)),
        })
    }
}

/// An observer that prints one progress line per BCD record to standard error and, when standard
/// error is a terminal, a status line inside each record (the image solve's iteration, the
/// geometry blocks fitted) that the next line overwrites.
///
/// # Example
/// ```
/// use tomocal::bcd::Progress;
/// use tomocal::observe::Observer;
/// let mut p = Progress;
/// Observer::<tomocal::bcd::BcdRecord>::on_start(&mut p, "bcd");
/// ```
#[derive(Debug, Clone, Copy, Default)]
pub struct Progress;

impl crate::observe::Observer<BcdRecord> for Progress {
    fn on_start(&mut self, solver: &str) {
        eprintln!("[{solver}] started");
    }

    fn on_progress(&mut self, event: &crate::observe::ProgressEvent) {
        use crate::observe::ProgressEvent::*;
        if !std::io::stderr().is_terminal() {
            return;
        }
        let status = match *event {
            LinearIteration {
                record,
                stage,
                iteration,
            } => format!("record {record}: {stage}, iteration {iteration}"),
            BlocksFitted {
                record,
                done,
                total,
            } => {
                let filled = (20 * done).checked_div(total).unwrap_or(20);
                format!(
                    "record {record}: geometry step [{}{}] {done}/{total} blocks",
                    "#".repeat(filled),
                    ".".repeat(20 - filled)
                )
            }
        };
        eprint!("\r\x1b[2K[bcd]      {status}");
    }

    fn on_iter(&mut self, r: &BcdRecord) -> crate::observe::Control {
        if std::io::stderr().is_terminal() {
            eprint!("\r\x1b[2K");
        }
        let change = r.rel_change.map_or("-".into(), |c| format!("{c:.2e}"));
        let errs = r.errors.map_or(String::new(), |e| {
            format!(
                "  errors: image {:.4} angle {:.4} R {:.4}",
                e.image, e.angle, e.distance
            )
        });
        eprintln!(
            "[bcd] {:>3}  change {change:>9}  residual {:.5}{errs}  ({:.2} s)",
            r.iter,
            r.rel_residual,
            r.elapsed.as_secs_f64()
        );
        crate::observe::Control::Continue
    }

    fn on_finish(&mut self, stop: &dyn fmt::Display) {
        eprintln!("[bcd] stop: {stop}");
    }
}
