//! Checkpoint and resume: a run stopped at record k and resumed ends bit for bit as the
//! uninterrupted run (times aside); damaged or mismatched checkpoints are clear errors; a component
//! that fails mid-run ends the run with an error naming the stage and the record, carrying the
//! last accepted state.

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use tomocal::accel::{
    AccelMemory, AccelStep, Anderson, CrossedSecant, FixedPointAccelerator, FixedPointMap,
    IronsTuck, NoAcceleration,
};
use tomocal::bcd::{Bcd, BcdOptions, BcdProblem, BcdRecord, BcdResult, BcdState, FixedPointOn};
use tomocal::linear::{HybridLsqr, LinearProblem, LinearRecord, LinearResult, LinearSolver};
use tomocal::nonlinear::ImplicitFiltering;
use tomocal::observe::{from_fn, Control, NoObserver, Observer};
use tomocal::problem::{TestProblem, TestProblemOptions};
use tomocal::Error;

fn problem(seed: u64) -> TestProblem {
    TestProblemOptions {
        n: 32,
        ..TestProblemOptions::appendix(seed)
    }
    .build()
    .unwrap()
}

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("tomocal_ckpt_{}_{name}", std::process::id()))
}

/// Every field of a record but the three times.
fn same_record(a: &BcdRecord, b: &BcdRecord) -> bool {
    let untimed = |r: &BcdRecord| BcdRecord {
        geometry_time: Default::default(),
        image_time: Default::default(),
        elapsed: Default::default(),
        ..*r
    };
    untimed(a) == untimed(b)
}

fn assert_same_run(a: &BcdResult, b: &BcdResult, what: &str) {
    assert_eq!(a.x, b.x, "{what}: images differ");
    assert_eq!(a.offsets, b.offsets, "{what}: offsets differ");
    assert_eq!(a.x_initial, b.x_initial, "{what}");
    assert_eq!(a.stop, b.stop, "{what}");
    assert_eq!(
        a.history.len(),
        b.history.len(),
        "{what}: record counts differ"
    );
    for (r, s) in a.history.iter().zip(&b.history) {
        assert!(
            same_record(r, s),
            "{what}: record {} differs:\n{r:?}\n{s:?}",
            r.iter
        );
    }
}

fn stop_at(k: usize) -> impl Observer<BcdRecord> {
    from_fn(move |r: &BcdRecord| {
        if r.iter == k {
            Control::Stop
        } else {
            Control::Continue
        }
    })
}

fn resumed_equals_uninterrupted<A: FixedPointAccelerator + Clone>(accel: A, on: FixedPointOn) {
    let p = problem(2);
    let bp = BcdProblem::from_test(&p);
    let bcd = Bcd::new(HybridLsqr::default(), ImplicitFiltering::default(), accel).with_options(
        BcdOptions {
            max_iter: 7,
            stop_tol: 0.0,
            fixed_point: on,
            ..Default::default()
        },
    );
    let whole = bcd.run(&bp, &mut NoObserver).unwrap();
    assert_eq!(whole.history.len(), 7);
    for k in [1, 2, 4, 6] {
        let part = bcd.run(&bp, &mut stop_at(k)).unwrap();
        assert_eq!(part.history.len(), k);
        let rest = bcd.resume(&bp, part.state(), &mut NoObserver).unwrap();
        assert_same_run(
            &rest,
            &whole,
            &format!("{} on {on:?}, stopped at {k}", bcd.accel.name()),
        );
    }
}

#[test]
fn resumed_runs_are_bit_identical_for_every_accelerator() {
    resumed_equals_uninterrupted(Anderson::default(), FixedPointOn::Image);
    resumed_equals_uninterrupted(NoAcceleration::new(), FixedPointOn::Image);
    resumed_equals_uninterrupted(CrossedSecant::default(), FixedPointOn::Image);
    resumed_equals_uninterrupted(IronsTuck::default(), FixedPointOn::Image);
    resumed_equals_uninterrupted(Anderson::default(), FixedPointOn::ImageAndGeometry);
}

#[test]
fn checkpoints_on_disk_resume_bit_identically_and_longer_runs_continue() {
    let p = problem(5);
    let bp = BcdProblem::from_test(&p);
    let options = BcdOptions {
        max_iter: 6,
        stop_tol: 0.0,
        ..Default::default()
    };
    let bcd = Bcd::new(
        HybridLsqr::default(),
        ImplicitFiltering::default(),
        Anderson::default(),
    )
    .with_options(options);
    let whole = bcd.run(&bp, &mut NoObserver).unwrap();
    let dir = tmp("disk");
    // checkpoints every 2 records; the observer "crashes" the run after record 3, so the last
    // checkpoint on disk is that of record 2
    let saving = bcd.clone().with_checkpoints(&dir, 2);
    let mut crash = from_fn(|r: &BcdRecord| {
        if r.iter == 3 {
            panic!("simulated crash after record 3")
        }
        Control::Continue
    });
    let e = saving.run(&bp, &mut crash).unwrap_err();
    match &e {
        Error::Interrupted {
            stage,
            record,
            cause,
            last_state,
        } => {
            assert_eq!((stage.as_str(), *record), ("observer", 3), "{e}");
            assert!(matches!(**cause, Error::Panicked { .. }), "{e}");
            assert!(cause.to_string().contains("simulated crash"), "{e}");
            assert_eq!(last_state.as_ref().unwrap().records(), 2);
        }
        other => panic!("expected Interrupted, got {other}"),
    }
    let saved = BcdState::load(&dir).unwrap();
    assert_eq!(saved.records(), 2);
    let rest = bcd.resume(&bp, saved, &mut NoObserver).unwrap();
    assert_same_run(&rest, &whole, "resumed from disk");
    // a finished run's checkpoint continues with a larger max_iter as a longer run would
    let longer = Bcd {
        options: BcdOptions {
            max_iter: 8,
            ..options
        },
        ..bcd.clone()
    };
    let eight = longer.run(&bp, &mut NoObserver).unwrap();
    saving.run(&bp, &mut NoObserver).unwrap();
    let more = longer
        .resume(&bp, BcdState::load(&dir).unwrap(), &mut NoObserver)
        .unwrap();
    assert_same_run(&more, &eight, "six records resumed to eight");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn damaged_or_mismatched_checkpoints_are_clear_errors() {
    let p = problem(1);
    let bp = BcdProblem::from_test(&p);
    let bcd = Bcd::new(
        HybridLsqr::default(),
        ImplicitFiltering::default(),
        Anderson::default(),
    )
    .with_options(BcdOptions {
        max_iter: 2,
        ..Default::default()
    });
    let res = bcd.run(&bp, &mut NoObserver).unwrap();
    let dir = tmp("damaged");
    res.state().save(&dir).unwrap();
    assert_eq!(BcdState::load(&dir).unwrap(), res.state());

    // another problem (other data), another method (other accelerator or options)
    let other = problem(2);
    let e = bcd
        .resume(&BcdProblem::from_test(&other), res.state(), &mut NoObserver)
        .unwrap_err();
    assert!(e.to_string().contains("another problem"), "{e}");
    let plain = Bcd::new(
        HybridLsqr::default(),
        ImplicitFiltering::default(),
        NoAcceleration::new(),
    );
    let e = plain.resume(&bp, res.state(), &mut NoObserver).unwrap_err();
    assert!(e.to_string().contains("another method"), "{e}");
    let warm = Bcd {
        options: BcdOptions {
            warm_start: true,
            ..bcd.options
        },
        ..bcd.clone()
    };
    assert!(warm.resume(&bp, res.state(), &mut NoObserver).is_err());

    // damaged files: each is an error naming the file, never a panic
    let damage = |file: &str, f: &dyn Fn(&mut Vec<u8>)| {
        let d = tmp(&format!("damaged_{}", file.replace('.', "_")));
        res.state().save(&d).unwrap();
        let path = d.join(file);
        let mut bytes = std::fs::read(&path).unwrap();
        f(&mut bytes);
        std::fs::write(&path, bytes).unwrap();
        let e = BcdState::load(&d).unwrap_err();
        std::fs::remove_dir_all(&d).ok();
        e
    };
    let e = damage("x.npy", &|b| b.truncate(b.len() - 8));
    assert!(e.to_string().contains("x.npy"), "{e}");
    let e = damage("history.npy", &|b| b.truncate(100));
    assert!(e.to_string().contains("history.npy"), "{e}");
    let e = damage("state.json", &|b| {
        *b = b"{\"format\": \"something else\"}".to_vec()
    });
    assert!(
        e.to_string().contains("not a tomocal BCD checkpoint"),
        "{e}"
    );
    let e = damage("state.json", &|b| {
        *b = String::from_utf8(b.clone())
            .unwrap()
            .replace("\"version\": 1", "\"version\": 99")
            .into_bytes()
    });
    assert!(e.to_string().contains("version 99"), "{e}");
    let e = damage("state.json", &|b| {
        *b = String::from_utf8(b.clone())
            .unwrap()
            .replace("\"records\": 2", "\"records\": 3")
            .into_bytes()
    });
    assert!(e.to_string().contains("history.npy"), "{e}");
    let e = damage("state.json", &|b| b.truncate(10));
    assert!(e.to_string().contains("state.json"), "{e}");
    let e = BcdState::load(tmp("nowhere")).unwrap_err();
    assert!(matches!(e, Error::Io { .. }), "{e}");
    // accelerator memory of the wrong shape
    let mut st = res.state();
    st.accel = Some(AccelMemory::new("anderson"));
    let e = bcd.resume(&bp, st, &mut NoObserver).unwrap_err();
    assert!(e.to_string().contains("accelerator memory"), "{e}");
    let mut st = res.state();
    st.x.pop();
    assert!(bcd.resume(&bp, st, &mut NoObserver).is_err());
    std::fs::remove_dir_all(&dir).ok();
}

/// Anderson that returns a NaN image at the step given, once.
#[derive(Clone)]
struct FaultyAccel {
    inner: Anderson,
    nan_at_step: std::sync::Arc<AtomicUsize>,
    steps: usize,
}

impl FixedPointAccelerator for FaultyAccel {
    fn name(&self) -> &'static str {
        self.inner.name()
    }
    fn reset(&mut self) {
        self.inner.reset();
    }
    fn step(&mut self, g: &mut FixedPointMap<'_>, x: &[f64]) -> tomocal::Result<AccelStep> {
        self.steps += 1;
        let mut s = self.inner.step(g, x)?;
        if self.nan_at_step.load(Ordering::SeqCst) == self.steps {
            s.x[3] = f64::NAN;
        }
        Ok(s)
    }
    fn memory(&self) -> Option<AccelMemory> {
        self.inner.memory()
    }
    fn restore(&mut self, m: &AccelMemory) -> tomocal::Result<()> {
        self.inner.restore(m)
    }
}

/// Hybrid LSQR that panics on its `n`-th solve.
struct PanicOnSolve {
    at: usize,
    count: AtomicUsize,
}

impl LinearSolver for PanicOnSolve {
    fn name(&self) -> &'static str {
        "hybrid LSQR"
    }
    fn solve(
        &self,
        problem: &LinearProblem,
        observer: &mut dyn Observer<LinearRecord>,
    ) -> tomocal::Result<LinearResult> {
        if self.count.fetch_add(1, Ordering::SeqCst) + 1 == self.at {
            panic!("solver bug on solve {}", self.at);
        }
        HybridLsqr::default().solve(problem, observer)
    }
}

#[test]
fn a_component_failing_mid_run_is_an_error_with_the_last_accepted_state() {
    let p = problem(3);
    let bp = BcdProblem::from_test(&p);
    let options = BcdOptions {
        max_iter: 5,
        stop_tol: 0.0,
        ..Default::default()
    };
    // an accelerator producing a NaN image used to end the run in Ok with that image
    let fault = std::sync::Arc::new(AtomicUsize::new(2));
    let accel = FaultyAccel {
        inner: Anderson::default(),
        nan_at_step: fault.clone(),
        steps: 0,
    };
    let bcd =
        Bcd::new(HybridLsqr::default(), ImplicitFiltering::default(), accel).with_options(options);
    let e = bcd.run(&bp, &mut NoObserver).unwrap_err();
    let Error::Interrupted {
        stage,
        record,
        cause,
        last_state,
    } = &e
    else {
        panic!("expected Interrupted, got {e}");
    };
    // step 2 of the accelerator makes record 3
    assert_eq!((stage.as_str(), *record), ("accelerator", 3), "{e}");
    assert!(matches!(**cause, Error::NonFinite { index: 3, .. }), "{e}");
    let state = last_state.as_ref().unwrap();
    assert_eq!(state.records(), 2);
    assert!(state.x.iter().all(|v| v.is_finite()));
    // with the fault gone, resuming from it gives the run that never failed
    fault.store(0, Ordering::SeqCst);
    let whole = bcd.run(&bp, &mut NoObserver).unwrap();
    let rest = bcd.resume(&bp, (**state).clone(), &mut NoObserver).unwrap();
    assert_same_run(&rest, &whole, "resumed after the accelerator's fault");

    // a panicking image solver: the stage is the image step (inside the accelerator's map)
    let broken = Bcd::new(
        PanicOnSolve {
            at: 3,
            count: AtomicUsize::new(0),
        },
        ImplicitFiltering::default(),
        Anderson::default(),
    )
    .with_options(options);
    let e = broken.run(&bp, &mut NoObserver).unwrap_err();
    match &e {
        Error::Interrupted {
            stage,
            record,
            cause,
            last_state,
        } => {
            assert_eq!(stage, "image step", "{e}");
            assert!(cause.to_string().contains("solver bug on solve 3"), "{e}");
            assert_eq!(*record, last_state.as_ref().unwrap().records() + 1, "{e}");
        }
        other => panic!("expected Interrupted, got {other}"),
    }
    // on the very first solve there is no accepted state yet
    let first = Bcd::new(
        PanicOnSolve {
            at: 1,
            count: AtomicUsize::new(0),
        },
        ImplicitFiltering::default(),
        Anderson::default(),
    );
    match first.run(&bp, &mut NoObserver).unwrap_err() {
        Error::Interrupted {
            record, last_state, ..
        } => assert_eq!((record, last_state.is_none()), (1, true)),
        other => panic!("expected Interrupted, got {other}"),
    }
}

#[test]
fn a_run_stopped_just_before_the_common_distance_scan_resumes_through_it() {
    // appendix N = 64, seed 2, the paper's data with the gauge free: the scan shifts every
    // distance offset once (tests/bcd.rs); it runs after the record the observer stops at, so
    // the resumed run must run it
    let p = TestProblemOptions::appendix(2).build().unwrap();
    let bp = BcdProblem::from_test(&p).with_gauge(tomocal::bcd::Gauge::Free);
    let bcd = Bcd::new(
        HybridLsqr::default(),
        ImplicitFiltering::default(),
        NoAcceleration::new(),
    )
    .with_options(BcdOptions {
        max_iter: 12,
        ..Default::default()
    });
    let whole = bcd.run(&bp, &mut NoObserver).unwrap();
    let shifted = whole
        .history
        .iter()
        .find(|r| r.common_shift.is_some())
        .expect("the scan shifts the offsets on this draw")
        .iter;
    for k in [shifted - 1, shifted] {
        let part = bcd.run(&bp, &mut stop_at(k)).unwrap();
        let rest = bcd.resume(&bp, part.state(), &mut NoObserver).unwrap();
        assert_same_run(&rest, &whole, &format!("stopped at record {k}"));
    }
}
