//! Observers: live access to each iteration's record, with the power to cancel a run.
//!
//! Solvers record their full history whether or not an observer is attached; an observer only does
//! live work (printing, plotting, early cancellation). The record an observer sees is the same value
//! that ends up in the history.
//!
//! # Example
//! ```
//! use tomocal::linear::{LinearProblem, LinearRecord, LinearSolver, Lsqr};
//! use tomocal::observe::{Control, Observer};
//! /// Keeps the residuals and the stop reason.
//! #[derive(Default)]
//! struct Log { residuals: Vec<f64>, stop: String }
//! impl Observer<LinearRecord> for Log {
//!     fn on_iter(&mut self, r: &LinearRecord) -> Control {
//!         self.residuals.push(r.rel_residual);
//!         Control::Continue
//!     }
//!     fn on_finish(&mut self, stop: &dyn std::fmt::Display) { self.stop = stop.to_string() }
//! }
//! let a = faer::mat![[1.0, 1.0], [1.0, 2.0], [1.0, 3.0]];
//! let b = [1.0, 2.0, 2.0];
//! let mut log = Log::default();
//! let res = Lsqr::default().solve(&LinearProblem::new(&a, &b), &mut log)?;
//! // the observer saw the same values the history keeps
//! let history: Vec<f64> = res.info.history.iter().map(|r| r.rel_residual).collect();
//! assert_eq!(log.residuals, history);
//! assert_eq!(log.stop, res.info.stop.to_string());
//! # Ok::<(), tomocal::Error>(())
//! ```

use std::fmt::{Debug, Display};

/// What an observer asks the solver to do after seeing a record.
///
/// # Example
/// ```
/// use tomocal::linear::{LinearProblem, LinearRecord, LinearSolver, LinearStop, Lsqr};
/// use tomocal::observe::{from_fn, Control};
/// let a = faer::Mat::<f64>::from_fn(30, 10, |i, j| 1.0 / (1.0 + i as f64 + j as f64));
/// let b = vec![1.0; 30];
/// // stop after the second iteration
/// let mut obs = from_fn(|r: &LinearRecord| {
///     if r.iter == 2 { Control::Stop } else { Control::Continue }
/// });
/// let res = Lsqr::default().solve(&LinearProblem::new(&a, &b), &mut obs)?;
/// assert_eq!((res.info.stop, res.info.iterations), (LinearStop::Cancelled, 2));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Control {
    /// Keep iterating.
    Continue,
    /// Stop now; the solver ends with its `Cancelled` stop reason and the state so far.
    Stop,
}

/// Receives each iteration's record `R` as it happens.
///
/// All methods have no-op defaults.
///
/// # Example
/// ```
/// use tomocal::observe::{Control, Observer};
/// struct StopAfter(usize);
/// impl Observer<usize> for StopAfter {
///     fn on_iter(&mut self, rec: &usize) -> Control {
///         if *rec >= self.0 { Control::Stop } else { Control::Continue }
///     }
/// }
/// let mut obs = StopAfter(3);
/// assert_eq!(obs.on_iter(&3), Control::Stop);
/// ```
pub trait Observer<R> {
    /// Called once before the first iteration with the solver's name.
    fn on_start(&mut self, _solver: &str) {}
    /// Called after each iteration; return [`Control::Stop`] to cancel.
    fn on_iter(&mut self, _record: &R) -> Control {
        Control::Continue
    }
    /// Called once at the end with the stop reason.
    fn on_finish(&mut self, _stop: &dyn Display) {}

    /// Called inside an iteration, as its parts finish (see [`ProgressEvent`]), so that a long
    /// iteration shows movement. Does nothing by default; cannot cancel (cancel in
    /// [`Observer::on_iter`]).
    fn on_progress(&mut self, _event: &ProgressEvent) {}
}

/// Movement inside one iteration of a driver, reported by [`Observer::on_progress`].
///
/// The BCD driver reports each iteration of its linear solves and each geometry block fitted;
/// the events change nothing in the run (a run with an observer is bit for bit the run without).
///
/// # Example
/// ```
/// use tomocal::observe::{Observer, ProgressEvent, Stage};
/// struct Count(usize);
/// impl<R> Observer<R> for Count {
///     fn on_progress(&mut self, p: &ProgressEvent) {
///         if let ProgressEvent::LinearIteration { stage: Stage::Image, .. } = p {
///             self.0 += 1;
///         }
///     }
/// }
/// let mut c = Count(0);
/// Observer::<()>::on_progress(&mut c, &ProgressEvent::LinearIteration { record: 1, stage: Stage::Image, iteration: 1 });
/// assert_eq!(c.0, 1);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum ProgressEvent {
    /// Iteration `iteration` (from 1) of a linear solve of record `record`'s `stage`.
    LinearIteration {
        /// The record being computed (from 1).
        record: usize,
        /// Which solve.
        stage: Stage,
        /// The solver's iteration number.
        iteration: usize,
    },
    /// `done` of the `total` blocks of record `record`'s geometry step are fitted (per-block
    /// fits; in parallel runs reported in groups).
    BlocksFitted {
        /// The record being computed (from 1).
        record: usize,
        /// Blocks fitted so far.
        done: usize,
        /// Blocks in the step.
        total: usize,
    },
}

/// The part of an iteration a [`ProgressEvent`] comes from.
///
/// # Example
/// ```
/// use tomocal::observe::Stage;
/// assert_eq!(Stage::Geometry.to_string(), "geometry step");
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Stage {
    /// The image step: the regularized reconstruction for the current geometry.
    Image,
    /// The geometry step (its projected linear solve, for variable projection).
    Geometry,
}

impl Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Stage::Image => "image step",
            Stage::Geometry => "geometry step",
        })
    }
}

/// The observer that does nothing.
///
/// # Example
/// ```
/// use tomocal::linear::{LinearProblem, LinearSolver, Lsqr};
/// use tomocal::observe::{Control, NoObserver, Observer};
/// assert_eq!(Observer::<u32>::on_iter(&mut NoObserver, &7), Control::Continue);
/// // the history is recorded all the same
/// let a = faer::mat![[1.0, 1.0], [1.0, 2.0], [1.0, 3.0]];
/// let b = [1.0, 2.0, 2.0];
/// let res = Lsqr::default().solve(&LinearProblem::new(&a, &b), &mut NoObserver)?;
/// assert_eq!(res.info.history.len(), res.info.iterations);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, Default)]
pub struct NoObserver;

impl<R> Observer<R> for NoObserver {}

/// An observer from a closure over the record.
///
/// # Example
/// ```
/// use tomocal::observe::{from_fn, Control, Observer};
/// let mut seen = Vec::new();
/// {
///     let mut obs = from_fn(|r: &u32| { seen.push(*r); Control::Continue });
///     obs.on_iter(&7);
/// }
/// assert_eq!(seen, [7]);
/// ```
pub fn from_fn<R, F: FnMut(&R) -> Control>(f: F) -> FnObserver<F> {
    FnObserver(f)
}

/// See [`from_fn`].
///
/// # Example
/// ```
/// use tomocal::observe::{from_fn, Control, FnObserver, Observer};
/// let mut count = 0;
/// let mut obs: FnObserver<_> = from_fn(|_: &f64| { count += 1; Control::Continue });
/// obs.on_start("solver"); // the other methods do nothing
/// assert_eq!(obs.on_iter(&1.0), Control::Continue);
/// drop(obs);
/// assert_eq!(count, 1);
/// ```
pub struct FnObserver<F>(F);

impl<R, F: FnMut(&R) -> Control> Observer<R> for FnObserver<F> {
    fn on_iter(&mut self, record: &R) -> Control {
        (self.0)(record)
    }
}

/// Prints one line per iteration (the record's `Debug` form) to standard error.
///
/// # Example
/// ```
/// use tomocal::linear::{LinearProblem, LinearSolver, Lsqr};
/// use tomocal::observe::Printer;
/// let a = faer::mat![[1.0, 1.0], [1.0, 2.0], [1.0, 3.0]];
/// let b = [1.0, 2.0, 2.0];
/// // prints "[LSQR] start", one line per record, and the stop reason; never cancels
/// let res = Lsqr::default().solve(&LinearProblem::new(&a, &b), &mut Printer)?;
/// assert!(res.info.stop.is_success());
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, Default)]
pub struct Printer;

impl<R: Debug> Observer<R> for Printer {
    fn on_start(&mut self, solver: &str) {
        eprintln!("[{solver}] start");
    }
    fn on_iter(&mut self, record: &R) -> Control {
        eprintln!("{record:?}");
        Control::Continue
    }
    fn on_finish(&mut self, stop: &dyn Display) {
        eprintln!("stop: {stop}");
    }
}
