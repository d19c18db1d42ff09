//! End-to-end tests of the BCD driver on small test problems.

use tomocal::accel::{Anderson, IronsTuck, NoAcceleration};
use tomocal::bcd::{
    Bcd, BcdOptions, BcdProblem, BcdRecord, BcdStop, CommonShiftScan, FixedPointOn, Gauge,
    GeometryStep, OutlierSearch, Refine, VarProOptions,
};
use tomocal::calibration::{run_seed, Family};
use tomocal::linear::HybridLsqr;
use tomocal::nonlinear::ImplicitFiltering;
use tomocal::observe::{from_fn, Control, NoObserver, Observer, ProgressEvent, Stage};
use tomocal::problem::{TestProblem, TestProblemOptions};
use tomocal::{Bounds, Error, Par};

fn appendix(n: usize, seed: u64) -> TestProblem {
    TestProblemOptions {
        n,
        ..TestProblemOptions::appendix(seed)
    }
    .build()
    .unwrap()
}

fn driver(opts: BcdOptions) -> Bcd<HybridLsqr, ImplicitFiltering, Anderson> {
    Bcd::new(
        HybridLsqr::default(),
        ImplicitFiltering::default(),
        Anderson::default(),
    )
    .with_options(opts)
}

/// The paper's setting: per-block geometry fits, cold-started image solves.
fn cold(max_iter: usize) -> BcdOptions {
    BcdOptions {
        max_iter,
        warm_start: false,
        geometry_step: GeometryStep::PerBlock,
        ..Default::default()
    }
}

#[test]
fn bcd_recovers_image_and_distances_at_n32() {
    let p = appendix(32, 5);
    let res = driver(cold(10))
        .run(
            &BcdProblem::from_test(&p).with_gauge(Gauge::Free),
            &mut NoObserver,
        )
        .unwrap();
    let first = res.history[0].errors.unwrap();
    let last = res.history.last().unwrap().errors.unwrap();
    println!("{res}");
    assert_eq!(first.angle, 1.0);
    assert_eq!(first.distance, 1.0);
    // measured: image 0.452 -> 0.047 (true geometry: 0.037), distance 0.025, angle 0.16
    assert!(
        last.image < 0.2 * first.image,
        "image error {} -> {}",
        first.image,
        last.image
    );
    assert!(last.distance < 0.1, "distance error {}", last.distance);
    assert!(last.angle < 0.5, "angle error {}", last.angle);
    assert!(p.bounds.contains(&res.offsets));
    // the data misfit drops towards the noise level (0.01)
    assert!(res.history.last().unwrap().rel_residual < 0.5 * res.history[0].rel_residual);
}

#[test]
fn zero_perturbation_keeps_the_true_geometry() {
    let p = TestProblemOptions {
        n: 32,
        distance_perturbation: 0.0,
        angle_perturbation_deg: 0.0,
        ..TestProblemOptions::appendix(2)
    }
    .build()
    .unwrap();
    for opts in [cold(3), varpro(6, true)] {
        let res = driver(opts)
            .run(
                &BcdProblem::from_test(&p).with_gauge(Gauge::Free),
                &mut NoObserver,
            )
            .unwrap();
        let (lo, hi) = (p.bounds.lower(), p.bounds.upper());
        for (i, o) in res.offsets.iter().enumerate() {
            // within 10% of the half-width of the box around the truth (0)
            assert!(o.abs() < 0.1 * (hi[i] - lo[i]) / 2.0, "offset {i} = {o}");
        }
        let e0 = res.history[0].errors.unwrap().image;
        let e1 = res.history.last().unwrap().errors.unwrap().image;
        assert!(e1 < 1.1 * e0, "image error grew from {e0} to {e1}");
    }
}

#[test]
fn sequential_and_parallel_runs_agree() {
    for opts in [cold(3), varpro(3, true)] {
        seq_equals_par(opts);
    }
}

fn seq_equals_par(opts: BcdOptions) {
    let p = appendix(24, 3);
    let seq = driver(BcdOptions {
        par: Par::Seq,
        ..opts
    })
    .run(
        &BcdProblem::from_test(&p).with_gauge(Gauge::Free),
        &mut NoObserver,
    )
    .unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(3)
        .build()
        .unwrap();
    let par = pool
        .install(|| {
            driver(opts).run(
                &BcdProblem::from_test(&p).with_gauge(Gauge::Free),
                &mut NoObserver,
            )
        })
        .unwrap();
    assert_eq!(seq.offsets.len(), par.offsets.len());
    for (a, b) in seq.x.iter().zip(&par.x) {
        assert!((a - b).abs() <= 1e-12 * a.abs().max(1.0));
    }
    for (a, b) in seq.offsets.iter().zip(&par.offsets) {
        assert!((a - b).abs() <= 1e-12 * a.abs().max(1.0));
    }
}

#[test]
fn observer_cancels_cleanly() {
    let p = appendix(16, 1);
    let mut seen = 0;
    let mut obs = from_fn(|r: &BcdRecord| {
        seen = r.iter;
        if r.iter >= 2 {
            Control::Stop
        } else {
            Control::Continue
        }
    });
    let res = driver(cold(10))
        .run(&BcdProblem::from_test(&p).with_gauge(Gauge::Free), &mut obs)
        .unwrap();
    assert_eq!(res.stop, BcdStop::Cancelled);
    assert_eq!(res.history.len(), 2);
    assert_eq!(seen, 2);
    assert!(p.bounds.contains(&res.offsets));
}

/// Counts the progress events of a run, per record and stage.
#[derive(Default)]
struct Events {
    image_iterations: Vec<(usize, usize)>,
    geometry_iterations: usize,
    blocks: Vec<(usize, usize, usize)>,
}

impl Observer<BcdRecord> for Events {
    fn on_progress(&mut self, event: &ProgressEvent) {
        match *event {
            ProgressEvent::LinearIteration {
                record,
                stage: Stage::Image,
                iteration,
            } => self.image_iterations.push((record, iteration)),
            ProgressEvent::LinearIteration { .. } => self.geometry_iterations += 1,
            ProgressEvent::BlocksFitted {
                record,
                done,
                total,
            } => self.blocks.push((record, done, total)),
            _ => {}
        }
    }
}

#[test]
fn progress_inside_records_is_reported_and_changes_nothing() {
    let p = appendix(16, 1);
    let problem = BcdProblem::from_test(&p).with_gauge(Gauge::Free);
    for (opts, per_block) in [(cold(3), true), (varpro(3, false), false)] {
        let quiet = driver(opts).run(&problem, &mut NoObserver).unwrap();
        let mut events = Events::default();
        let loud = driver(opts).run(&problem, &mut events).unwrap();
        assert_eq!(quiet.x, loud.x);
        assert_eq!(quiet.offsets, loud.offsets);
        // every image iteration of every record is reported, numbered from 1 within a solve
        let total: usize = quiet.history.iter().map(|r| r.linear_iterations).sum();
        let reported = events.image_iterations.len() + events.geometry_iterations;
        assert!(
            reported >= total,
            "{reported} events for {total} iterations"
        );
        assert_eq!(events.image_iterations[0], (1, 1));
        assert!(events
            .image_iterations
            .iter()
            .all(|&(k, _)| (1..=3).contains(&k)));
        if per_block {
            // each geometry step ends with all blocks fitted, in increasing counts
            let ends: Vec<_> = events.blocks.iter().filter(|b| b.1 == b.2).collect();
            assert_eq!(ends.len(), quiet.history.len() - 1);
            assert!(events
                .blocks
                .windows(2)
                .all(|w| w[0].0 < w[1].0 || w[0].1 < w[1].1));
            assert_eq!(events.geometry_iterations, 0);
        } else {
            assert!(events.blocks.is_empty());
            assert!(events.geometry_iterations > 0);
        }
    }
}

#[test]
fn every_accelerator_runs_and_irons_tuck_counts_two() {
    let p = appendix(16, 4);
    let prob = BcdProblem::from_test(&p).with_gauge(Gauge::Free);
    let it = Bcd::new(
        HybridLsqr::default(),
        ImplicitFiltering::default(),
        IronsTuck::default(),
    )
    .with_options(cold(3))
    .run(&prob, &mut NoObserver)
    .unwrap();
    assert!(it.history[1..].iter().all(|r| r.g_evals == 2));
    let none = Bcd::new(
        HybridLsqr::default(),
        ImplicitFiltering::default(),
        NoAcceleration::default(),
    )
    .with_options(cold(3))
    .run(&prob, &mut NoObserver)
    .unwrap();
    assert!(none.history[1..].iter().all(|r| r.g_evals == 1));
    let stacked = driver(BcdOptions {
        fixed_point: FixedPointOn::ImageAndGeometry,
        ..cold(3)
    })
    .run(&prob, &mut NoObserver)
    .unwrap();
    assert!(p.bounds.contains(&stacked.offsets));
    // the paper's variant reports the accelerated offsets as they come; it runs to the end
    let raw = driver(BcdOptions {
        fixed_point: FixedPointOn::ImageAndGeometryUnprojected,
        ..cold(3)
    })
    .run(&prob, &mut NoObserver)
    .unwrap();
    assert_eq!(raw.history.len(), 3);
    assert!(raw.offsets.iter().all(|v| v.is_finite()));
}

#[test]
fn stopping_rule_fires_with_a_loose_tolerance() {
    let p = appendix(16, 6);
    let res = driver(BcdOptions {
        stop_tol: 0.5,
        ..cold(10)
    })
    .run(
        &BcdProblem::from_test(&p).with_gauge(Gauge::Free),
        &mut NoObserver,
    )
    .unwrap();
    assert_eq!(res.stop, BcdStop::RelChange);
    assert!(res.history.last().unwrap().rel_change.unwrap() < 0.5);
}

#[test]
fn bad_input_gives_clear_errors() {
    let p = appendix(16, 1);
    let bcd = driver(cold(3));
    let short = &p.b[..10];
    let e = bcd
        .run(
            &BcdProblem {
                b: short,
                ..BcdProblem::from_test(&p).with_gauge(Gauge::Free)
            },
            &mut NoObserver,
        )
        .unwrap_err();
    assert!(matches!(e, Error::DimensionMismatch { .. }), "{e}");
    let mut nan = p.b.clone();
    nan[7] = f64::NAN;
    let e = bcd
        .run(
            &BcdProblem {
                b: &nan,
                ..BcdProblem::from_test(&p).with_gauge(Gauge::Free)
            },
            &mut NoObserver,
        )
        .unwrap_err();
    assert!(matches!(e, Error::NonFinite { index: 7, .. }), "{e}");
    let outside = vec![1.0; p.layout.n_params()];
    let e = bcd
        .run(
            &BcdProblem {
                p0: Some(&outside),
                ..BcdProblem::from_test(&p).with_gauge(Gauge::Free)
            },
            &mut NoObserver,
        )
        .unwrap_err();
    assert!(
        matches!(e, Error::InvalidOption { option: "p0", .. }),
        "{e}"
    );
    assert!(e.to_string().contains("p0[0]"), "{e}");
    let e = driver(cold(0))
        .run(
            &BcdProblem::from_test(&p).with_gauge(Gauge::Free),
            &mut NoObserver,
        )
        .unwrap_err();
    assert!(
        matches!(
            e,
            Error::InvalidOption {
                option: "max_iter",
                ..
            }
        ),
        "{e}"
    );
    // distance bounds that would put a source inside the image
    let wide = Bounds::around(
        &vec![0.0; p.layout.n_params()],
        &(0..p.layout.n_params())
            .map(|i| if i % 2 == 1 { 30.0 } else { 0.01 })
            .collect::<Vec<_>>(),
    )
    .unwrap();
    let e = bcd
        .run(
            &BcdProblem {
                bounds: &wide,
                ..BcdProblem::from_test(&p).with_gauge(Gauge::Free)
            },
            &mut NoObserver,
        )
        .unwrap_err();
    assert!(e.to_string().contains("circumscribed"), "{e}");
}

fn varpro(max_iter: usize, scan: bool) -> BcdOptions {
    BcdOptions {
        max_iter,
        geometry_step: GeometryStep::VariableProjection(VarProOptions {
            scan: scan.then(CommonShiftScan::default),
            ..Default::default()
        }),
        ..Default::default()
    }
}

#[test]
fn variable_projection_succeeds_where_the_per_block_step_falls_short() {
    // Appendix family at N = 32, seed 2, in the paper's setting (same-grid data, the gauge
    // free): the paper's per-block step (implicit filtering with Anderson) ends 16% above the
    // floor; variable projection ends within 2% of it.
    let family = Family::appendix().with_size(32).paper_setting();
    let linear = HybridLsqr::default();
    let paper = Bcd::new(
        linear.clone(),
        ImplicitFiltering::default(),
        Anderson::default(),
    )
    .with_options(BcdOptions::paper());
    let ours = Bcd::new(linear, ImplicitFiltering::default(), NoAcceleration::new())
        .with_options(varpro(12, true));
    let a = run_seed(&paper, &family, 2).unwrap();
    let b = run_seed(&ours, &family, 2).unwrap();
    println!("paper {a:?}\nvarpro {b:?}");
    assert!(
        !a.success_strict,
        "the per-block step was expected to fall short here"
    );
    assert!(b.success_strict);
    assert!(b.image < 1.02 * b.floor, "{} vs floor {}", b.image, b.floor);
    // measured: 0.00070 vs 0.00345 widths (0.20x)
    assert!(b.distance_abs < 0.25 * a.distance_abs.max(1e-3));
}

#[test]
fn the_scan_recovers_a_common_distance_offset() {
    // Appendix example, seed 2: the true distance offsets share a large common part (+0.067
    // widths). The Gauss-Newton steps alone settle on the wrong magnification (the image rescaled
    // to match, all blocks off by about -0.1 widths); the scan finds the shift back.
    let p = appendix(64, 2);
    let run = |scan: bool| {
        Bcd::new(
            HybridLsqr::default(),
            ImplicitFiltering::default(),
            NoAcceleration::new(),
        )
        .with_options(varpro(12, scan))
        .run(
            &BcdProblem::from_test(&p).with_gauge(Gauge::Free),
            &mut NoObserver,
        )
        .unwrap()
    };
    let (with, without) = (run(true), run(false));
    let last = |r: &tomocal::bcd::BcdResult| r.history.last().unwrap().errors.unwrap();
    let shift: Vec<f64> = with.history.iter().filter_map(|r| r.common_shift).collect();
    println!(
        "with scan: {:?}, shift {shift:?}\nwithout: {:?}",
        last(&with),
        last(&without)
    );
    assert_eq!(shift.len(), 1, "one shift expected, got {shift:?}");
    // measured: +0.088 widths (the grid spacing is 0.011 widths)
    assert!(
        (shift[0] / p.width() - 0.09).abs() < 0.02,
        "shift {}",
        shift[0] / p.width()
    );
    assert!(last(&with).distance < 0.05 && last(&with).image < 0.08);
    assert!(
        last(&without).distance > 0.5,
        "without the scan the offsets should stay wrong"
    );
    assert!(last(&without).image > 0.5);
}

#[test]
fn variable_projection_options_are_checked() {
    let p = appendix(16, 1);
    let bad = |v: VarProOptions| {
        let opts = BcdOptions {
            geometry_step: GeometryStep::VariableProjection(v),
            ..Default::default()
        };
        match driver(opts).run(
            &BcdProblem::from_test(&p).with_gauge(Gauge::Free),
            &mut NoObserver,
        ) {
            Err(Error::InvalidOption { option, .. }) => option,
            other => panic!("expected an option error, got {other:?}"),
        }
    };
    let scan = CommonShiftScan::default();
    let with = |s: CommonShiftScan| VarProOptions {
        scan: Some(s),
        ..Default::default()
    };
    assert_eq!(
        bad(VarProOptions {
            fd_pixels: 0.0,
            ..Default::default()
        }),
        "fd_pixels"
    );
    assert_eq!(
        bad(VarProOptions {
            fd_pixels: f64::NAN,
            ..Default::default()
        }),
        "fd_pixels"
    );
    assert_eq!(
        bad(with(CommonShiftScan {
            step_pixels: -1.0,
            ..scan
        })),
        "step_pixels"
    );
    assert_eq!(
        bad(with(CommonShiftScan {
            candidates: 0,
            ..scan
        })),
        "candidates"
    );
    assert_eq!(
        bad(with(CommonShiftScan {
            after_record: 0,
            ..scan
        })),
        "after_record"
    );
    assert_eq!(
        bad(with(CommonShiftScan {
            accept_below: 1.5,
            ..scan
        })),
        "accept_below"
    );
    assert_eq!(
        bad(with(CommonShiftScan {
            settled_below: f64::INFINITY,
            ..scan
        })),
        "settled_below"
    );
    let search = |o: OutlierSearch| VarProOptions {
        outliers: Some(o),
        ..Default::default()
    };
    for ratio in [1.0, f64::NAN] {
        assert_eq!(
            bad(search(OutlierSearch {
                ratio,
                ..Default::default()
            })),
            "ratio"
        );
    }
    assert_eq!(
        bad(search(OutlierSearch {
            grid: 1,
            ..Default::default()
        })),
        "grid"
    );
    assert_eq!(
        bad(search(OutlierSearch {
            settled_below: -0.1,
            ..Default::default()
        })),
        "settled_below"
    );
}

#[test]
fn fixed_point_on_the_image_beats_the_stacked_vector_on_a_fixed_seed() {
    // The paper's table 3 finding, with the paper's setting (per-block implicit filtering,
    // Anderson, no safeguard) on the appendix family at N = 32, seed 2. Measured: parameter error
    // 0.12 accelerating the image, 2.2 accelerating (image, offsets) with the offsets projected
    // onto the bounds, 7.5 unprojected (the paper's old scripts). Over seeds 0-9 the image wins
    // on 5 of 10 (docs/paper-comparison.md): it holds on this seed, it is not a law.
    let p = appendix(32, 2);
    let run = |fixed_point| {
        driver(BcdOptions {
            fixed_point,
            safeguard: false,
            ..cold(10)
        })
        .run(
            &BcdProblem::from_test(&p).with_gauge(Gauge::Free),
            &mut NoObserver,
        )
        .unwrap()
        .history
        .last()
        .unwrap()
        .errors
        .unwrap()
        .combined
    };
    let image = run(FixedPointOn::Image);
    let stacked = run(FixedPointOn::ImageAndGeometry);
    let unprojected = run(FixedPointOn::ImageAndGeometryUnprojected);
    println!("parameter error: image {image}, stacked {stacked}, unprojected {unprojected}");
    assert!(image < 0.5 * stacked, "{image} vs {stacked}");
    assert!(stacked <= unprojected, "{stacked} vs {unprojected}");
}

#[test]
fn variable_projection_steps_from_near_the_truth_close_the_gap() {
    // Gauss-Newton near the solution: start the blocks +-0.02 image widths and +-0.02 degrees off
    // the true offsets (alternating signs: no common part, which is the slow direction). Measured:
    // the worst distance error goes 0.02 -> 0.008 after one step and -> 0.001 after three.
    let p = appendix(32, 4);
    let start: Vec<f64> = p
        .true_offsets
        .iter()
        .enumerate()
        .map(|(i, &v)| {
            let sign = if (i / 2) % 2 == 0 { 1.0 } else { -1.0 };
            if i % 2 == 1 {
                v + sign * 0.02 * p.width()
            } else {
                v + sign * 0.02f64.to_radians()
            }
        })
        .collect();
    let problem = BcdProblem {
        p0: Some(&start),
        ..BcdProblem::from_test(&p).with_gauge(Gauge::Free)
    };
    let res = driver(varpro(4, false))
        .run(&problem, &mut NoObserver)
        .unwrap();
    let gap = |o: &[f64]| -> f64 {
        (0..p.layout.n_blocks())
            .map(|k| (o[2 * k + 1] - p.true_offsets[2 * k + 1]).abs())
            .fold(0.0, f64::max)
            / p.width()
    };
    println!("distance gap {} -> {}", gap(&start), gap(&res.offsets));
    assert!((gap(&start) - 0.02).abs() < 1e-12);
    assert!(
        gap(&res.offsets) < 0.1 * gap(&start),
        "gap {}",
        gap(&res.offsets)
    );
}

#[test]
fn the_outlier_search_moves_a_view_out_of_the_wrong_valley() {
    // Per-view offsets at N = 32: every view starts at its true offsets except view 7, which
    // starts in the far corner of its bounds. Gauss-Newton alone leaves it there; the outlier
    // search finds it by its misfit and moves it near the truth.
    let p = TestProblemOptions {
        seed: 3,
        ..Family::per_view(32, 0.5).paper_setting().options
    }
    .build()
    .unwrap();
    let k = 7;
    let mut start = p.true_offsets.clone();
    let (lo, hi) = (p.bounds.lower(), p.bounds.upper());
    let far = |i: usize| {
        if p.true_offsets[i] > 0.5 * (lo[i] + hi[i]) {
            lo[i]
        } else {
            hi[i]
        }
    };
    start[2 * k] = far(2 * k);
    start[2 * k + 1] = far(2 * k + 1);
    let problem = BcdProblem {
        p0: Some(&start),
        ..BcdProblem::from_test(&p).with_gauge(Gauge::Free)
    };
    let run = |outliers: Option<OutlierSearch>| {
        Bcd::new(
            HybridLsqr::default(),
            ImplicitFiltering::default(),
            NoAcceleration::new(),
        )
        .with_options(BcdOptions {
            max_iter: 5,
            stop_tol: 0.0,
            geometry_step: GeometryStep::VariableProjection(VarProOptions {
                outliers,
                ..Default::default()
            }),
            // the search alone: no refinement stage on a finer grid after it
            refine: Refine::Off,
            ..Default::default()
        })
        .run(&problem, &mut NoObserver)
        .unwrap()
    };
    let (with, without) = (run(Some(OutlierSearch::default())), run(None));
    let err = |r: &tomocal::bcd::BcdResult| {
        (r.offsets[2 * k + 1] - p.true_offsets[2 * k + 1]).abs() / p.width()
    };
    let moved: usize = with.history.iter().map(|r| r.reseeded).sum();
    println!(
        "view {k}: start error {:.4} widths; with the search {:.4} (moved {moved}), without {:.4}",
        (start[2 * k + 1] - p.true_offsets[2 * k + 1]).abs() / p.width(),
        err(&with),
        err(&without)
    );
    assert!(moved >= 1);
    assert!(without.history.iter().all(|r| r.reseeded == 0));
    assert!(err(&with) < 0.02, "{}", err(&with));
    assert!(err(&without) > 2.0 * err(&with).max(0.01));
}

#[test]
fn the_returned_image_is_the_reconstruction_at_the_returned_geometry() {
    use tomocal::linear::{LinearProblem, LinearSolver};
    use tomocal::linop::norm2;
    use tomocal::projector::SparseProjector;
    let bcd = driver(BcdOptions {
        par: Par::Seq,
        stop_tol: 0.0,
        ..cold(5)
    });
    let mut extrapolated = 0;
    for seed in 0..4 {
        let p = appendix(24, seed);
        let res = bcd
            .run(&BcdProblem::from_test(&p), &mut NoObserver)
            .unwrap();
        let scan = p.nominal.with_views(res.views.clone()).unwrap();
        let a = SparseProjector::build(p.grid, &scan, Par::Seq)
            .unwrap()
            .with_transpose(Par::Seq)
            .unwrap();
        let fresh = HybridLsqr::default()
            .solve(
                &LinearProblem::new(&a, &p.b).with_par(Par::Seq),
                &mut NoObserver,
            )
            .unwrap()
            .x;
        let diff: Vec<f64> = res.x.iter().zip(&fresh).map(|(u, v)| u - v).collect();
        assert!(norm2(&diff) <= 1e-12 * norm2(&fresh), "seed {seed}");
        // the state keeps the iterate, which Anderson may have extrapolated
        assert_eq!(res.state().offsets, res.offsets);
        if res.state().x != res.x {
            extrapolated += 1;
        }
    }
    assert!(extrapolated > 0, "no run ended on an accelerated iterate");
}

/// A run started at the true geometry (honest data: exact line integrals) must not return a
/// geometry that fits the data worse than that start, judged with the same fixed effort; when it
/// would, it returns the start, image and all.
#[test]
fn a_run_started_at_the_truth_never_returns_a_worse_fit() {
    use tomocal::linear::{Cgls, CglsOptions, LinearProblem, LinearSolver};
    use tomocal::linop::norm2;
    use tomocal::problem::DataModel;
    use tomocal::projector::SparseProjector;
    use tomocal::LinearOperator;
    let judged = |p: &TestProblem, views: &[tomocal::geometry::ViewParams]| {
        let a = SparseProjector::build(
            p.grid,
            &p.nominal.with_views(views.to_vec()).unwrap(),
            Par::Seq,
        )
        .unwrap();
        let cgls = Cgls::new(CglsOptions {
            max_iter: tomocal::bcd::JUDGE_ITERATIONS,
            ne_tol: 0.0,
            ..Default::default()
        })
        .unwrap();
        let z = cgls
            .solve(
                &LinearProblem::new(&a, &p.b).with_par(Par::Seq),
                &mut NoObserver,
            )
            .unwrap()
            .x;
        let mut r = vec![0.0; a.nrows()];
        a.apply(&z, &mut r, Par::Seq);
        r.iter_mut().zip(&p.b).for_each(|(u, v)| *u -= v);
        norm2(&r) / norm2(&p.b)
    };
    // the paper's old stacked acceleration without the misfit safeguard: it moves off the truth
    let bcd = driver(BcdOptions {
        par: Par::Seq,
        fixed_point: tomocal::bcd::FixedPointOn::ImageAndGeometryUnprojected,
        safeguard: false,
        ..cold(6)
    });
    let mut kept = 0;
    // honest data, and the projector's own noise-free data (where the truth fits best and any move
    // away from it fits worse)
    let cases = (0..4).map(|s| (s, DataModel::ExactLineIntegrals, 0.01));
    let cases = cases.chain((0..4).map(|s| (s, DataModel::SameGrid, 0.0)));
    let cases = cases.chain((0..4).map(|s| (s, DataModel::SameGrid, 0.05)));
    for (seed, data, noise_level) in cases {
        let p = TestProblemOptions {
            n: 24,
            data,
            noise_level,
            ..TestProblemOptions::appendix(seed)
        }
        .build()
        .unwrap();
        let truth = p.true_offsets.clone();
        // (a free gauge: the start is then the truth itself, not its anchored projection)
        let problem = BcdProblem {
            p0: Some(&truth),
            ..BcdProblem::from_test(&p)
        }
        .with_gauge(Gauge::Free);
        let res = bcd.run(&problem, &mut NoObserver).unwrap();
        let start_views = p.layout.apply(p.nominal.views(), &truth).unwrap();
        let (at_start, at_end) = (judged(&p, &start_views), judged(&p, &res.views));
        assert!(at_end <= at_start, "seed {seed}: {at_end} > {at_start}");
        if res.kept_start {
            kept += 1;
            assert_eq!(res.offsets, truth);
            assert_eq!(res.x, res.x_initial);
        }
    }
    // the 5%-noise runs leave the truth for worse fits: the start comes back
    assert!(kept >= 2, "only {kept} runs returned their start");
}
