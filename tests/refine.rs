//! The refinement stage on a finer pixel grid (`BcdOptions::refine`): what it buys per view on
//! honest data, and that a refined run behaves as one run (records, observer, resume,
//! determinism, bad options).

use tomocal::accel::Anderson;
use tomocal::bcd::{Bcd, BcdOptions, BcdProblem, BcdRecord, BcdResult, BcdStop, FinerGrid, Refine};
use tomocal::calibration::{run_seed, Family, SeedOutcome};
use tomocal::linear::{HybridLsqr, LinearProblem, LinearSolver};
use tomocal::nonlinear::ImplicitFiltering;
use tomocal::observe::{from_fn, Control, NoObserver, Observer};
use tomocal::problem::{TestProblem, TestProblemOptions};
use tomocal::projector::{Kernel, SparseProjector};
use tomocal::{Error, Par};

fn driver(options: BcdOptions) -> Bcd<HybridLsqr, ImplicitFiltering, Anderson> {
    Bcd::new(
        HybridLsqr::default(),
        ImplicitFiltering::default(),
        Anderson::default(),
    )
    .with_options(options)
}

/// Per-view offsets U(+-0.25) at size `n` with `views` views over the circle: honest data
/// (exact line integrals of Shepp-Logan), the gauge anchored.
fn per_view(n: usize, views: usize, seed: u64) -> TestProblem {
    let mut options = Family::per_view(n, 0.5).options;
    let step = 360.0 / views as f64;
    options.angles_deg = (0..views).map(|k| step * k as f64).collect();
    options.n_blocks = views;
    options.angle_bound = 0.25 / step;
    TestProblemOptions { seed, ..options }.build().unwrap()
}

/// Three records, then a refinement stage of three on a 2x finer grid, no early stop.
fn short(refine: Refine, par: Par) -> BcdOptions {
    BcdOptions {
        max_iter: 3,
        stop_tol: 0.0,
        refine,
        par,
        ..Default::default()
    }
}

fn always() -> Refine {
    Refine::Always(FinerGrid {
        factor: Some(2.0),
        records: 3,
        ..Default::default()
    })
}

/// The protocol's default method for the pv64 family (24 records, Anderson) with `refine`.
fn pv64_method(refine: Refine) -> Bcd<HybridLsqr, ImplicitFiltering, Anderson> {
    driver(BcdOptions {
        max_iter: 24,
        refine,
        ..Default::default()
    })
}

/// Two draws of the pv64 family (Shepp-Logan per view at 64^2), run side by side.
fn pv64_seeds(
    bcd: &Bcd<HybridLsqr, ImplicitFiltering, Anderson>,
    [s0, s1]: [u64; 2],
) -> Vec<SeedOutcome> {
    let family = Family::per_view(64, 0.5);
    let (a, b) = rayon::join(
        || run_seed(bcd, &family, s0).unwrap(),
        || run_seed(bcd, &family, s1).unwrap(),
    );
    vec![a, b]
}

/// Gauge-free image error over the floor.
fn ratio(o: &SeedOutcome) -> f64 {
    o.image_gauge_free / o.floor_gauge_free
}

#[test]
fn refinement_brings_per_view_calibration_within_the_criterion() {
    // Shepp-Logan at 64^2 per view (the protocol's pv64 family, its default method: 24 records,
    // Anderson), draws 0 and 1: on the user's grid alone both miss the criterion (gauge-free image
    // error 1.13 and 1.15 times the floor, a view 0.06 widths off); the refinement stage (2x grid,
    // Joseph's kernel) brings them to 0.97 and 0.98 (docs/calibration.md, "Refinement on a finer
    // grid" and "The refinement stage's kernel").
    let (refined, plain) = (pv64_method(Refine::default()), pv64_method(Refine::Off));
    for (r, p) in pv64_seeds(&refined, [0, 1])
        .iter()
        .zip(&pv64_seeds(&plain, [0, 1]))
    {
        println!(
            "seed {}: image / floor {:.3} refined, {:.3} not; worst distance error {:.4} vs {:.4} widths",
            r.seed,
            ratio(r),
            ratio(p),
            r.gauge_distance_abs,
            p.gauge_distance_abs
        );
        assert!(!p.success, "seed {} succeeded without refinement", p.seed);
        assert!(r.success, "seed {} failed with refinement", r.seed);
        assert!(ratio(r) < 0.95 * ratio(p));
        assert!(r.gauge_distance_abs < p.gauge_distance_abs);
    }
}

#[test]
fn a_refined_run_reads_as_one_run() {
    // a whole factor and a fractional one (16 pixels a side refined onto 24), and Joseph's
    // kernel on the finer grid (the image on the user's grid stays the line kernel's)
    for refine in [always(), always_at(1.5), always_with(Kernel::Joseph)] {
        reads_as_one_run(refine);
    }
}

fn always_with(kernel: Kernel) -> Refine {
    Refine::Always(FinerGrid {
        factor: Some(2.0),
        records: 3,
        kernel: Some(kernel),
        ..Default::default()
    })
}

#[test]
fn joseph_refinement_calibrates_the_views_along_pixel_rows() {
    // Shepp-Logan at 64^2 per view (the protocol's pv64 family and default method), draws 5 and
    // 8: refined with the line-intersection kernel both miss the criterion (image / floor 1.08
    // and 1.11, views at 6-14 and 168-190 degrees 0.05-0.06 widths short: rays along pixel rows,
    // where that kernel's projection is a staircase in the ray's position); with Joseph's kernel
    // on the finer grid both succeed (docs/calibration.md, "The refinement stage's kernel")
    let method = |kernel| {
        pv64_method(Refine::Auto(FinerGrid {
            kernel: Some(kernel),
            ..Default::default()
        }))
    };
    let (joseph, line) = (method(Kernel::Joseph), method(Kernel::LineIntersection));
    for (j, l) in pv64_seeds(&joseph, [5, 8])
        .iter()
        .zip(&pv64_seeds(&line, [5, 8]))
    {
        println!(
            "seed {}: image / floor {:.3} Joseph, {:.3} line; worst distance error {:.4} vs {:.4} widths",
            j.seed,
            ratio(j),
            ratio(l),
            j.gauge_distance_abs,
            l.gauge_distance_abs
        );
        assert!(!l.success, "seed {} succeeded with the line kernel", l.seed);
        assert!(j.success, "seed {} failed with Joseph's kernel", j.seed);
        assert!(ratio(j) < 0.97 * ratio(l));
        assert!(j.gauge_distance_abs < 0.6 * l.gauge_distance_abs);
    }
}

fn always_at(factor: f64) -> Refine {
    Refine::Always(FinerGrid {
        factor: Some(factor),
        records: 3,
        ..Default::default()
    })
}

fn reads_as_one_run(refine: Refine) {
    let p = per_view(16, 36, 2);
    #[derive(Default)]
    struct Seen {
        starts: usize,
        finishes: usize,
        records: Vec<usize>,
        elapsed: Vec<std::time::Duration>,
    }
    impl Observer<BcdRecord> for Seen {
        fn on_start(&mut self, _: &str) {
            self.starts += 1;
        }
        fn on_iter(&mut self, r: &BcdRecord) -> Control {
            self.records.push(r.iter);
            self.elapsed.push(r.elapsed);
            Control::Continue
        }
        fn on_finish(&mut self, _: &dyn std::fmt::Display) {
            self.finishes += 1;
        }
    }
    let mut seen = Seen::default();
    let res = driver(short(refine, Par::Seq))
        .run(&BcdProblem::from_test(&p), &mut seen)
        .unwrap();
    // one start, one finish, records 1..=6 in order, each with its errors
    assert_eq!((seen.starts, seen.finishes), (1, 1));
    assert_eq!(seen.records, (1..=6).collect::<Vec<_>>());
    assert!(res.history.iter().enumerate().all(|(i, r)| r.iter == i + 1));
    assert!(res.history.iter().all(|r| r.errors.is_some()));
    assert!(res.history.windows(2).all(|w| w[0].elapsed <= w[1].elapsed));
    // the observer saw the history's records, times included
    let times: Vec<_> = res.history.iter().map(|r| r.elapsed).collect();
    assert_eq!(seen.elapsed, times);
    assert_eq!(res.stop, BcdStop::MaxIter);
    assert!(p.bounds.contains(&res.offsets));
    assert_image_is_the_step_at_its_views(&p, &res);
    // the refinement stage moved the geometry: its records are not the first stage's
    let plain = driver(short(Refine::Off, Par::Seq))
        .run(&BcdProblem::from_test(&p), &mut NoObserver)
        .unwrap();
    assert_eq!(plain.history.len(), 3);
    assert_ne!(plain.offsets, res.offsets, "{refine:?}");
    assert_eq!(plain.x_initial, res.x_initial);
}

/// The image of `res` is the image step on the user's grid at `res`'s views (oracle: the solver on
/// an independently assembled matrix).
fn assert_image_is_the_step_at_its_views(p: &TestProblem, res: &BcdResult) {
    let scan = p.nominal.with_views(res.views.clone()).unwrap();
    let a = SparseProjector::build(p.grid, &scan, Par::Seq)
        .unwrap()
        .with_transpose(Par::Seq)
        .unwrap();
    let x = HybridLsqr::default()
        .solve(
            &LinearProblem::new(&a, &p.b).with_par(Par::Seq),
            &mut NoObserver,
        )
        .unwrap()
        .x;
    assert_eq!(res.x.len(), p.grid.len());
    let scale = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let worst = res
        .x
        .iter()
        .zip(&x)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(worst <= 1e-12 * scale, "{worst:e}");
}

#[test]
fn refined_runs_are_deterministic_sequential_or_parallel() {
    let p = per_view(16, 36, 4);
    for refine in [always(), always_with(Kernel::Joseph)] {
        let run = |par| {
            driver(short(refine, par))
                .run(&BcdProblem::from_test(&p), &mut NoObserver)
                .unwrap()
        };
        let (seq, par) = (run(Par::Seq), run(Par::rayon(2)));
        let close = |a: &[f64], b: &[f64]| {
            let scale = a.iter().fold(1e-300f64, |m, v| m.max(v.abs()));
            a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-12 * scale)
        };
        assert_eq!(seq.history.len(), par.history.len());
        assert!(close(&seq.offsets, &par.offsets));
        assert!(close(&seq.x, &par.x));
    }
}

/// Every field of the result that a resumed run must reproduce (times aside).
fn assert_same(a: &BcdResult, b: &BcdResult) {
    assert_eq!(a.x, b.x);
    assert_eq!(a.offsets, b.offsets);
    assert_eq!(a.stop, b.stop);
    assert_eq!(a.history.len(), b.history.len());
    for (r, s) in a.history.iter().zip(&b.history) {
        assert_eq!(
            (r.iter, r.rel_residual, r.errors),
            (s.iter, s.rel_residual, s.errors)
        );
    }
}

#[test]
fn cancelled_refined_runs_resume_to_the_uninterrupted_result() {
    let p = per_view(16, 36, 5);
    let problem = BcdProblem::from_test(&p);
    let bcd = driver(short(always(), Par::Seq));
    let whole = bcd.run(&problem, &mut NoObserver).unwrap();
    assert_eq!(whole.history.len(), 6);
    for cancel_at in [2, 5] {
        assert_resumes(&bcd, &problem, &whole, cancel_at);
    }
    // a run cancelled in either stage returns the reconstruction at its geometry (record 3's
    // image is an accelerated one, not that reconstruction: returning it fails here)
    for cancel_at in [3, 5] {
        let part = bcd.run(&problem, &mut stop_at(cancel_at)).unwrap();
        assert_image_is_the_step_at_its_views(&p, &part);
    }
}

/// An observer that cancels the run at `record`.
fn stop_at(record: usize) -> impl Observer<BcdRecord> {
    from_fn(move |r: &BcdRecord| {
        if r.iter == record {
            Control::Stop
        } else {
            Control::Continue
        }
    })
}

/// `bcd` cancelled at `cancel_at` and resumed gives `whole`, the uninterrupted run.
fn assert_resumes(
    bcd: &Bcd<HybridLsqr, ImplicitFiltering, Anderson>,
    problem: &BcdProblem,
    whole: &BcdResult,
    cancel_at: usize,
) {
    let part = bcd.run(problem, &mut stop_at(cancel_at)).unwrap();
    assert_eq!(part.stop, BcdStop::Cancelled);
    assert_eq!(part.history.len(), cancel_at);
    let rest = bcd.resume(problem, part.state(), &mut NoObserver).unwrap();
    assert_same(&rest, whole);
}

#[test]
fn deferred_angles_wait_for_the_finer_grid() {
    let p = per_view(16, 36, 5);
    let problem = BcdProblem::from_test(&p);
    let deferred = Refine::Always(FinerGrid {
        factor: Some(2.0),
        records: 3,
        defer_angles: true,
        ..Default::default()
    });
    let bcd = driver(short(deferred, Par::Seq));
    let whole = bcd.run(&problem, &mut NoObserver).unwrap();
    assert_eq!(whole.history.len(), 6);
    // stopped at the first stage's last record: the angles are still at the start (zero), the
    // distances have moved, and the run is the plain one with each angle's bounds closed by hand
    let first = bcd.run(&problem, &mut stop_at(3)).unwrap();
    let angles = |o: &[f64]| o.iter().step_by(2).copied().collect::<Vec<f64>>();
    assert!(angles(&first.offsets).iter().all(|&a| a == 0.0));
    assert!(first.offsets.iter().skip(1).step_by(2).any(|&d| d != 0.0));
    let (mut lower, mut upper) = (p.bounds.lower().to_vec(), p.bounds.upper().to_vec());
    for k in (0..lower.len()).step_by(2) {
        (lower[k], upper[k]) = (0.0, 0.0);
    }
    let closed = tomocal::Bounds::new(lower, upper).unwrap();
    let by_hand = driver(short(Refine::Off, Par::Seq))
        .run(
            &BcdProblem {
                bounds: &closed,
                ..problem
            },
            &mut NoObserver,
        )
        .unwrap();
    assert_eq!(first.offsets, by_hand.offsets);
    assert_eq!(first.x, by_hand.x);
    // without deferring, the first stage moves the angles
    let throughout = Refine::Always(FinerGrid {
        defer_angles: false,
        ..FinerGrid::default()
    });
    let estimated = driver(short(throughout, Par::Seq))
        .run(&problem, &mut stop_at(3))
        .unwrap();
    assert!(angles(&estimated.offsets).iter().any(|&a| a != 0.0));
    // the refinement stage estimates the angles within their bounds
    assert!(angles(&whole.offsets).iter().any(|&a| a != 0.0));
    assert!(p.bounds.contains(&whole.offsets));
    // and a run cancelled in either stage resumes to the same result
    for cancel_at in [2, 5] {
        assert_resumes(&bcd, &problem, &whole, cancel_at);
    }
}

#[test]
fn blocks_are_not_refined_by_default() {
    let p = TestProblemOptions {
        n: 16,
        ..TestProblemOptions::appendix(3)
    }
    .build()
    .unwrap();
    let run = |refine| {
        driver(short(refine, Par::Seq))
            .run(&BcdProblem::from_test(&p), &mut NoObserver)
            .unwrap()
    };
    let (auto, off) = (run(Refine::default()), run(Refine::Off));
    assert_same(&auto, &off);
    assert_eq!(run(always()).history.len(), 6);
}

#[test]
fn bad_refinement_options_are_refused() {
    let p = per_view(8, 8, 1);
    let run =
        |refine| driver(short(refine, Par::Seq)).run(&BcdProblem::from_test(&p), &mut NoObserver);
    let fine = |factor: f64, records| {
        Refine::Always(FinerGrid {
            factor: Some(factor),
            records,
            ..Default::default()
        })
    };
    for (refine, option) in [
        (fine(1.0, 3), "refine factor"),
        (fine(0.0, 3), "refine factor"),
        (fine(2.0, 0), "refine records"),
        (fine(f64::INFINITY, 3), "refine factor"),
        (
            Refine::Auto(FinerGrid {
                factor: Some(1.0),
                records: 3,
                ..Default::default()
            }),
            "refine factor",
        ),
    ] {
        match run(refine) {
            Err(Error::InvalidOption { option: o, .. }) => assert_eq!(o, option),
            other => panic!("{refine:?}: {other:?}"),
        }
    }
    // a finer grid past the size limits is an error naming it, not an abort (a side that does
    // not fit a usize saturates, then the grid's side limit refuses it)
    let huge = format!("{0} x {0}", usize::MAX);
    let e = run(fine(f64::MAX, 3)).unwrap_err();
    assert!(
        matches!(e, Error::InvalidGeometry { ref reason, .. } if reason.contains(&huge)),
        "{e:?}"
    );
    let e = run(fine((1u64 << 23) as f64, 3)).unwrap_err();
    assert!(e.to_string().contains("67108864 x 67108864"), "{e}");
}
