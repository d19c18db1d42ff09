//! Data without the inverse crime, the gauge anchored, and the gauge-free truth: the data models
//! against exact line integrals, the moved truth against the gauge's invariance, the gauge's
//! projection, and problems built from outside parts.

use tomocal::bcd::{Bcd, BcdOptions, BcdProblem, Gauge};
use tomocal::geometry::{FanBeam, ParamLayout, ViewParams};
use tomocal::linear::HybridLsqr;
use tomocal::linop::norm2;
use tomocal::nonlinear::ImplicitFiltering;
use tomocal::observe::NoObserver;
use tomocal::phantom::{Frame, Phantom};
use tomocal::problem::{DataModel, PhantomChoice, ProblemParts, TestProblem, TestProblemOptions};
use tomocal::projector::MatrixFreeProjector;
use tomocal::{Bounds, Error, LinearOperator, NoAcceleration, Par};

fn options(n: usize, data: DataModel) -> TestProblemOptions {
    TestProblemOptions {
        n,
        data,
        noise_level: 0.0,
        seed: 3,
        ..TestProblemOptions::appendix(3)
    }
}

fn rel(a: &[f64], b: &[f64]) -> f64 {
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    norm2(&d) / norm2(b)
}

#[test]
fn exact_line_integrals_are_the_phantoms_and_fine_grids_converge_to_them() {
    let exact = options(32, DataModel::ExactLineIntegrals).build().unwrap();
    // the data are the line integrals of the continuous phantom along every true ray
    let sl = Phantom::modified_shepp_logan();
    for view in [0, 47, 133] {
        for (j, ray) in exact
            .truth
            .rays(view)
            .unwrap()
            .iter()
            .enumerate()
            .step_by(7)
        {
            let want = sl.line_integral(ray, &exact.grid, Frame::PixelCentres);
            let got = exact.b_exact[view * exact.truth.n_rays() + j];
            assert!(
                (got - want).abs() <= 1e-12 * want.abs().max(1.0),
                "{got} vs {want}"
            );
        }
    }
    // the same draw (geometry, noise) whatever the data model
    let same = options(32, DataModel::SameGrid).build().unwrap();
    assert_eq!(same.truth, exact.truth);
    // finer grids come closer to the exact data; the paper's same-grid data are the farthest
    let gap = |data| rel(&options(32, data).build().unwrap().b_exact, &exact.b_exact);
    let (g1, g2, g4, g8) = (
        gap(DataModel::SameGrid),
        gap(DataModel::FineGrid { factor: 2 }),
        gap(DataModel::FineGrid { factor: 4 }),
        gap(DataModel::FineGrid { factor: 8 }),
    );
    println!("relative distance to exact line integrals: same grid {g1:.4}, x2 {g2:.4}, x4 {g4:.4}, x8 {g8:.4}");
    assert!(g8 < g4 && g4 < g2 && g2 < g1, "{g1} {g2} {g4} {g8}");
    assert!(g8 < 0.25 * g1);
}

#[test]
fn image_phantoms_on_a_fine_grid() {
    // a 64 x 64 image as the fine truth of an N = 16 problem (factor 4)
    // squares of 5 fine pixels: not representable on the coarse grid
    let img: Vec<f64> = (0..64 * 64)
        .map(|k| (((k % 64) / 5 + (k / 64) / 5) % 2) as f64)
        .collect();
    let p = TestProblemOptions {
        n: 16,
        phantom: PhantomChoice::Image(img.clone()),
        data: DataModel::FineGrid { factor: 4 },
        noise_level: 0.0,
        ..Default::default()
    }
    .build()
    .unwrap();
    // x_true is the box average of the fine image
    let avg = tomocal::resample::box_average(&img, 64, 16).unwrap();
    assert!(rel(&p.x_true, &avg) < 1e-14);
    // the data are the fine image projected on the fine grid
    let fine = tomocal::geometry::ImageGrid::new(64, 64, 0.25).unwrap();
    let a = MatrixFreeProjector::new(fine, p.truth.clone()).unwrap();
    let mut b = vec![0.0; a.nrows()];
    a.apply(&img, &mut b, Par::Seq);
    assert!(rel(&p.b_exact, &b) < 1e-14);
    // and differ from the same-grid data
    let coarse = p.true_operator().unwrap();
    let mut bc = vec![0.0; coarse.nrows()];
    coarse.apply(&p.x_true, &mut bc, Par::Seq);
    assert!(rel(&bc, &b) > 1e-3);
    // exact line integrals need an analytic phantom
    let e = TestProblemOptions {
        n: 16,
        phantom: PhantomChoice::Image(img),
        data: DataModel::ExactLineIntegrals,
        ..Default::default()
    }
    .build()
    .unwrap_err();
    assert!(e.to_string().contains("analytic"), "{e}");
}

/// The moved truth is what the data see in the moved frame: projected with the true geometry
/// magnified by `s` and turned by `alpha`, it reproduces the exact data far better than the
/// unmoved truth does.
#[test]
fn the_moved_truth_explains_the_data_in_the_moved_frame() {
    for data in [
        DataModel::ExactLineIntegrals,
        DataModel::FineGrid { factor: 4 },
    ] {
        let p = options(48, data).build().unwrap();
        assert!(rel(&p.moved_truth(1.0, 0.0).unwrap(), &p.x_true) < 1e-12);
        let (s, alpha) = (1.05, 0.02);
        let views: Vec<ViewParams> = p
            .truth
            .views()
            .iter()
            .map(|v| ViewParams::new(v.angle + alpha, s * v.distance))
            .collect();
        let a = MatrixFreeProjector::new(p.grid, p.truth.with_views(views).unwrap()).unwrap();
        let fit = |x: &[f64]| {
            let mut b = vec![0.0; a.nrows()];
            a.apply(x, &mut b, Par::Seq);
            rel(&b, &p.b_exact)
        };
        let truth_fit = {
            let a0 = p.true_operator().unwrap();
            let mut b = vec![0.0; a0.nrows()];
            a0.apply(&p.x_true, &mut b, Par::Seq);
            rel(&b, &p.b_exact)
        };
        let (moved, unmoved) = (fit(&p.moved_truth(s, alpha).unwrap()), fit(&p.x_true));
        println!(
            "{data:?}: true frame {truth_fit:.4}, moved truth {moved:.4}, unmoved {unmoved:.4}"
        );
        // as good as the truth in its own frame (both discretized), far better than unmoved
        assert!(moved < 1.2 * truth_fit, "{moved} vs {truth_fit}");
        assert!(unmoved > 1.5 * moved, "{moved} vs {unmoved}");
    }
}

#[test]
fn the_gauge_projection_keeps_what_the_data_see() {
    let layout = ParamLayout::blocks(6, 3).unwrap();
    let nominal: Vec<ViewParams> = (0..6)
        .map(|i| ViewParams::new(i as f64, 100.0 + 10.0 * i as f64))
        .collect();
    let bounds = Bounds::around(&[0.0; 6], &[0.1, 5.0, 0.1, 5.0, 0.1, 5.0]).unwrap();
    let w: Vec<f64> = (0..3)
        .map(|k| layout.views_of(k).map(|i| nominal[i].distance).sum::<f64>())
        .collect();
    let mut p = vec![0.03, 1.0, 0.05, -0.5, 0.07, 2.0];
    let given = p.clone();
    Gauge::Nominal.project(&mut p, &[0.0; 6], &layout, &nominal, &bounds);
    // no common rotation, the nominal common scale
    assert!((p[0] + p[2] + p[4]).abs() < 1e-15);
    assert!((w[0] * p[1] + w[1] * p[3] + w[2] * p[5]).abs() < 1e-10);
    // the differences between blocks' angles are kept, the distances moved along the scale
    assert!((p[2] - p[0] - (given[2] - given[0])).abs() < 1e-15);
    let c = (given[1] - p[1]) / w[0];
    assert!((given[3] - p[3] - c * w[1]).abs() < 1e-10);
    assert!(bounds.contains(&p));
    // against the bounds the projection alternates and ends inside them
    let mut q = vec![0.1, 5.0, 0.1, 5.0, -0.1, 0.0];
    Gauge::Nominal.project(&mut q, &[0.0; 6], &layout, &nominal, &bounds);
    assert!(bounds.contains(&q));
    assert!((q[0] + q[2] + q[4]).abs() < 1e-12);
    // a reference block stays where it started; a free gauge changes nothing
    let mut r = vec![0.03, 1.0, 0.05, -0.5, 0.07, 2.0];
    Gauge::Reference(1).project(
        &mut r,
        &[0.0, 0.0, 0.01, 0.2, 0.0, 0.0],
        &layout,
        &nominal,
        &bounds,
    );
    assert_eq!((r[2], r[3]), (0.01, 0.2));
    let mut f = given.clone();
    Gauge::Free.project(&mut f, &[0.0; 6], &layout, &nominal, &bounds);
    assert_eq!(f, given);
}

#[test]
fn bcd_keeps_the_anchored_gauge() {
    let p = options(32, DataModel::ExactLineIntegrals).build().unwrap();
    let bcd = Bcd::new(
        HybridLsqr::default(),
        ImplicitFiltering::default(),
        NoAcceleration::new(),
    )
    .with_options(BcdOptions {
        max_iter: 5,
        ..Default::default()
    });
    let res = bcd
        .run(&BcdProblem::from_test(&p), &mut NoObserver)
        .unwrap();
    let nb = p.layout.n_blocks();
    let mean_angle = (0..nb).map(|k| res.offsets[2 * k]).sum::<f64>() / nb as f64;
    let scale: f64 = res
        .views
        .iter()
        .zip(p.nominal.views())
        .map(|(e, n)| e.distance * n.distance)
        .sum::<f64>()
        / p.nominal
            .views()
            .iter()
            .map(|n| n.distance * n.distance)
            .sum::<f64>();
    assert!(mean_angle.abs() < 1e-12, "{mean_angle}");
    assert!((scale - 1.0).abs() < 1e-12, "{scale}");
    // with a reference block, that block never moves
    let prob = BcdProblem::from_test(&p).with_gauge(Gauge::Reference(2));
    let res = bcd.run(&prob, &mut NoObserver).unwrap();
    assert_eq!((res.offsets[4], res.offsets[5]), (0.0, 0.0));
    let e = bcd
        .run(
            &BcdProblem::from_test(&p).with_gauge(Gauge::Reference(9)),
            &mut NoObserver,
        )
        .unwrap_err();
    assert!(e.to_string().contains("Reference(9)"), "{e}");
}

#[test]
fn problems_from_outside_parts() {
    let p = options(16, DataModel::ExactLineIntegrals).build().unwrap();
    let parts = || ProblemParts {
        grid: p.grid,
        nominal: p.nominal.clone(),
        truth: p.truth.clone(),
        layout: p.layout,
        b: p.b.clone(),
        x_true: p.x_true.clone(),
        truth_model: p.truth_model.clone(),
        bounds: p.bounds.clone(),
    };
    let q = TestProblem::from_parts(parts()).unwrap();
    assert_eq!(q.true_offsets.len(), p.true_offsets.len());
    for (a, b) in q.true_offsets.iter().zip(&p.true_offsets) {
        assert!((a - b).abs() < 1e-9);
    }
    assert_eq!(
        q.moved_truth(1.02, 0.0).unwrap(),
        p.moved_truth(1.02, 0.0).unwrap()
    );
    // views of one block that do not share an offset, and short data, are refused
    let mut views = p.truth.views().to_vec();
    views[1].distance += 1.0;
    let bad = TestProblem::from_parts(ProblemParts {
        truth: p.truth.with_views(views).unwrap(),
        ..parts()
    })
    .unwrap_err();
    assert!(
        matches!(bad, Error::InvalidGeometry { view: Some(1), .. }),
        "{bad}"
    );
    let short = TestProblem::from_parts(ProblemParts {
        b: vec![0.0; 3],
        ..parts()
    });
    assert!(matches!(short, Err(Error::DimensionMismatch { .. })));
    let other_detector = FanBeam::new(
        p.truth.views().to_vec(),
        tomocal::geometry::Detector::arc(5, 0.5).unwrap(),
    )
    .unwrap();
    assert!(TestProblem::from_parts(ProblemParts {
        truth: other_detector,
        ..parts()
    })
    .is_err());
}
