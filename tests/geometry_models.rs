//! Geometry models: the vector-form scan and projector, the built-in transforms, the exact
//! Jacobian against central differences, and calibration of a model on exact line integrals.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tomocal::bcd::{calibrate_model, ModelOptions, ModelProblem, ModelStop};
use tomocal::geometry::{Detector, FanBeam, FanFlatVec, ImageGrid, ParamLayout, VecScan};
use tomocal::linear::HybridLsqr;
use tomocal::linop::{adjoint_defect, norm2};
use tomocal::model::{
    check_transform, DetectorShift, DetectorTilt, GeometryModel, RigidMotion, Sharing,
    SourceAngleDistance, SourceDetectorDistance, ViewTransform,
};
use tomocal::phantom::{Frame, Phantom};
use tomocal::projector::{MatrixFreeProjector, SparseProjector, VecProjector};
use tomocal::{Bounds, Error, LinearOperator, Par};

fn flat_scan(n_views: usize, r: f64, n_pixels: usize, width: f64) -> FanBeam {
    let angles: Vec<f64> = (0..n_views)
        .map(|i| 360.0 * i as f64 / n_views as f64 + 0.37)
        .collect();
    FanBeam::from_degrees(
        &angles,
        r,
        Detector::flat(n_pixels, width, 1.8 * r).unwrap(),
    )
    .unwrap()
}

fn random_image(n: usize, rng: &mut ChaCha8Rng) -> Vec<f64> {
    (0..n).map(|_| rng.random_range(0.0..1.0)).collect()
}

#[test]
fn the_vector_projector_is_the_fan_beam_projector_and_adjoint() {
    let grid = ImageGrid::new(24, 17, 0.7).unwrap();
    let scan = flat_scan(30, 40.0, 41, 1.1);
    let vec = VecScan::from_fan_beam(&scan).unwrap();
    // and back
    let back = vec.to_fan_beam().unwrap();
    for (u, v) in back.views().iter().zip(scan.views()) {
        // (angles come back in (-pi, pi])
        let turn = (u.angle - v.angle).sin().abs() + ((u.angle - v.angle).cos() - 1.0).abs();
        assert!(
            (u.distance - v.distance).abs() < 1e-12 && turn < 1e-12,
            "{u:?} {v:?}"
        );
    }
    let a = VecProjector::new(grid, vec.clone()).unwrap();
    let b = MatrixFreeProjector::new(grid, scan).unwrap();
    let s = SparseProjector::from_vec_scan(grid, &vec, Par::Seq).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let x = random_image(grid.len(), &mut rng);
    let (mut ya, mut yb, mut ys) = (
        vec![0.0; a.nrows()],
        vec![0.0; a.nrows()],
        vec![0.0; a.nrows()],
    );
    a.apply(&x, &mut ya, Par::Seq);
    b.apply(&x, &mut yb, Par::Seq);
    s.apply(&x, &mut ys, Par::Seq);
    let scale = norm2(&yb);
    for j in 0..ya.len() {
        assert!(
            (ya[j] - yb[j]).abs() <= 1e-12 * scale,
            "ray {j}: {} {}",
            ya[j],
            yb[j]
        );
        assert!((ys[j] - ya[j]).abs() <= 1e-12 * scale, "ray {j}");
    }
    let y = random_image(a.nrows(), &mut rng);
    assert!(adjoint_defect(&a, &x, &y, Par::Seq) < 1e-13);
    // sequential and parallel agree bit for bit
    let (mut p1, mut p2) = (vec![0.0; grid.len()], vec![0.0; grid.len()]);
    a.apply_adjoint(&y, &mut p1, Par::Seq);
    a.apply_adjoint(&y, &mut p2, Par::rayon(2));
    assert_eq!(p1, p2);
}

#[test]
fn source_angle_distance_is_the_paper_parameterization() {
    // the transform on FanBeam rows equals FanBeam with ParamLayout-perturbed views
    let scan = flat_scan(12, 50.0, 21, 1.3);
    let layout = ParamLayout::blocks(12, 3).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let p: Vec<f64> = (0..6)
        .map(|k| {
            if k % 2 == 0 {
                rng.random_range(-0.05..0.05)
            } else {
                rng.random_range(-3.0..3.0)
            }
        })
        .collect();
    let want = VecScan::from_fan_beam(
        &scan
            .with_views(layout.apply(scan.views(), &p).unwrap())
            .unwrap(),
    )
    .unwrap();
    let model = GeometryModel::new(VecScan::from_fan_beam(&scan).unwrap())
        .with(SourceAngleDistance, Sharing::Blocks(3))
        .unwrap();
    let got = model.scan(&p).unwrap();
    for (g, w) in got.rows().iter().zip(want.rows()) {
        for (a, b) in g.to_array().iter().zip(w.to_array()) {
            assert!((a - b).abs() < 1e-11, "{g:?} against {w:?}");
        }
    }
}

#[test]
fn every_built_in_transform_has_its_derivatives() {
    let transforms: Vec<(Box<dyn ViewTransform>, usize)> = vec![
        (Box::new(SourceAngleDistance), 2),
        (Box::new(DetectorShift), 1),
        (Box::new(DetectorTilt), 1),
        (Box::new(SourceDetectorDistance), 1),
        (Box::new(RigidMotion), 3),
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for (t, k) in &transforms {
        assert_eq!(t.param_names().len(), *k);
        for _ in 0..50 {
            let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let r = rng.random_range(20.0..200.0);
            let row = FanFlatVec {
                source: [-r * a.sin(), r * a.cos()],
                detector_centre: [
                    0.8 * r * a.sin() + rng.random_range(-3.0..3.0),
                    -0.8 * r * a.cos() + rng.random_range(-3.0..3.0),
                ],
                detector_step: [-a.cos() * 1.2 + 0.05, -a.sin() * 1.2],
            };
            let p: Vec<f64> = (0..*k).map(|_| rng.random_range(-0.3..0.3)).collect();
            let err = check_transform(t.as_ref(), &p, &row);
            assert!(err < 1e-7, "{}: derivative error {err}", t.name());
        }
    }
}

/// Every parameter of a model that stacks all five transforms, against central differences of
/// the projection: most views agree to 1e-6 relative; where they do not, the differences at two
/// step sizes disagree too (a pixel corner inside the step), and such views are rare.
#[test]
fn the_exact_jacobian_matches_central_differences() {
    let grid = ImageGrid::square(20).unwrap();
    let scan = flat_scan(8, 45.0, 37, 1.2);
    let model = GeometryModel::new(VecScan::from_fan_beam(&scan).unwrap())
        .with(DetectorShift, Sharing::Global)
        .unwrap()
        .with(DetectorTilt, Sharing::Global)
        .unwrap()
        .with(SourceDetectorDistance, Sharing::Blocks(2))
        .unwrap()
        .with(SourceAngleDistance, Sharing::PerView)
        .unwrap()
        .with(RigidMotion, Sharing::PerView)
        .unwrap();
    assert_eq!(model.n_params(), 2 + 2 + 8 * 5);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let x = random_image(grid.len(), &mut rng);
    let p: Vec<f64> = (0..model.n_params())
        .map(|_| rng.random_range(-0.02..0.02))
        .collect();
    let project = |q: &[f64], view: usize| {
        let a = VecProjector::new(grid, model.scan(q).unwrap()).unwrap();
        let mut y = vec![0.0; 37];
        a.forward_row(&a.scan().rows()[view], &x, &mut y).unwrap();
        y
    };
    let (mut compared, mut kinks) = (0, 0);
    for view in 0..8 {
        let jac = model.view_jacobian(&grid, view, &p, &x).unwrap();
        assert_eq!(jac.params, model.view_params(view));
        for (k, &i) in jac.params.iter().enumerate() {
            let fd = |h: f64| {
                let (mut a, mut b) = (p.clone(), p.clone());
                a[i] += h;
                b[i] -= h;
                let (ya, yb) = (project(&a, view), project(&b, view));
                ya.iter()
                    .zip(&yb)
                    .map(|(u, v)| (u - v) / (2.0 * h))
                    .collect::<Vec<f64>>()
            };
            let (d1, d2) = (fd(1e-7), fd(2.5e-8));
            let col: Vec<f64> = (0..37).map(|j| jac.values[(j, k)]).collect();
            let scale = norm2(&d1).max(1e-3);
            let diff = |u: &[f64], v: &[f64]| {
                u.iter()
                    .zip(v)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max)
                    / scale
            };
            if diff(&col, &d1) < 1e-5 {
                compared += 1;
            } else {
                assert!(
                    diff(&d1, &d2) > 1e-5,
                    "{} at view {view}: exact {col:?}, differences {d1:?}",
                    model.label(i)
                );
                kinks += 1;
            }
        }
    }
    assert!(
        kinks * 20 <= compared,
        "{kinks} kinks against {compared} agreeing columns"
    );
}

#[test]
fn bad_models_and_scans_are_refused_with_the_value() {
    let scan = flat_scan(6, 30.0, 11, 1.0);
    let vec = VecScan::from_fan_beam(&scan).unwrap();
    let e = GeometryModel::new(vec.clone())
        .with(DetectorShift, Sharing::Blocks(4))
        .unwrap_err();
    assert!(e.to_string().contains("Blocks(4)"), "{e}");
    assert!(GeometryModel::new(vec.clone())
        .with(DetectorShift, Sharing::Blocks(0))
        .is_err());
    let model = GeometryModel::new(vec.clone())
        .with(DetectorShift, Sharing::Global)
        .unwrap();
    assert!(matches!(
        model.scan(&[0.0, 1.0]),
        Err(Error::DimensionMismatch {
            expected: 1,
            found: 2,
            ..
        })
    ));
    assert!(matches!(
        model.scan(&[f64::NAN]),
        Err(Error::NonFinite { .. })
    ));
    let mut rows = vec.rows().to_vec();
    rows[3].detector_step = [0.0, 0.0];
    let e = VecScan::new(rows.clone(), 11).unwrap_err();
    assert!(
        matches!(e, Error::InvalidGeometry { view: Some(3), .. }),
        "{e}"
    );
    rows[3].detector_step = [f64::INFINITY, 0.0];
    assert!(VecScan::new(rows, 11).is_err());
    assert!(VecScan::new(vec![], 11).is_err());
    assert!(VecScan::new(vec.rows().to_vec(), 0).is_err());
    // a source inside the image's circle
    let grid = ImageGrid::square(64).unwrap();
    let e = VecProjector::new(grid, vec.clone()).unwrap_err();
    assert!(e.to_string().contains("circumscribed"), "{e}");
    let grid = ImageGrid::square(16).unwrap();
    let x = vec![0.0; 10];
    assert!(matches!(
        model.view_jacobian(&grid, 0, &[0.0], &x),
        Err(Error::DimensionMismatch { .. })
    ));
    assert!(model
        .view_jacobian(&grid, 6, &[0.0], &vec![0.0; 256])
        .is_err());
}

/// Exact line integrals of an analytic phantom for every ray of `scan`.
fn line_integrals(phantom: &Phantom, grid: &ImageGrid, scan: &VecScan) -> Vec<f64> {
    (0..scan.n_views())
        .flat_map(|i| {
            scan.view_rays(i)
                .into_iter()
                .map(|ray| phantom.line_integral(&ray, grid, Frame::ImageSquare))
                .collect::<Vec<_>>()
        })
        .collect()
}

#[test]
fn a_centre_of_rotation_offset_is_found_from_exact_line_integrals() {
    // honest data: the analytic phantom's line integrals (not the projector's), 1% noise
    // the setting of docs/geometry-models.md: 128^2, 180 views, magnification 2
    let grid = ImageGrid::square(128).unwrap();
    let angles: Vec<f64> = (0..180).map(|i| 2.0 * i as f64).collect();
    let scan =
        FanBeam::from_degrees(&angles, 256.0, Detector::flat(200, 2.0, 512.0).unwrap()).unwrap();
    let model = GeometryModel::new(VecScan::from_fan_beam(&scan).unwrap())
        .with(DetectorShift, Sharing::Global)
        .unwrap();
    let phantom = Phantom::modified_shepp_logan().moved(0.9, 0.4).unwrap();
    let truth = -4.7;
    let mut b = line_integrals(&phantom, &grid, &model.scan(&[truth]).unwrap());
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let noise: Vec<f64> = (0..b.len()).map(|_| rng.random_range(-1.0..1.0)).collect();
    let k = 0.01 * norm2(&b) / norm2(&noise);
    b.iter_mut().zip(&noise).for_each(|(v, e)| *v += k * e);
    let problem = ModelProblem {
        grid,
        model: &model,
        b: &b,
        bounds: Bounds::around(&[0.0], &[8.0]).unwrap(),
        p0: None,
    };
    let options = ModelOptions::default();
    let res = calibrate_model(&HybridLsqr::default(), &problem, &options).unwrap();
    assert!(
        (res.p[0] - truth).abs() < 0.02,
        "shift {} against {truth} ({:?})",
        res.p[0],
        res.stop
    );
    // the result is the best record by the fixed-effort misfit, and its image's misfit is its
    let best = res
        .history
        .iter()
        .map(|r| r.judged)
        .fold(f64::INFINITY, f64::min);
    assert_eq!(res.judged, best);
    let at_best = res.history.iter().find(|r| r.judged == best).unwrap();
    assert_eq!(res.misfit, at_best.misfit);
    let kept: Vec<f64> = res
        .history
        .iter()
        .filter(|r| r.kept)
        .map(|r| r.judged)
        .collect();
    assert!(kept.windows(2).all(|w| w[1] < w[0]), "{kept:?}");
    // sequential and parallel runs agree
    let seq = calibrate_model(
        &HybridLsqr::default(),
        &problem,
        &ModelOptions {
            par: Par::Seq,
            ..options
        },
    )
    .unwrap();
    assert!((seq.p[0] - res.p[0]).abs() < 1e-12 && (seq.misfit - res.misfit).abs() < 1e-12);
}

#[test]
fn calibration_keeps_a_geometry_that_is_already_right() {
    let grid = ImageGrid::square(32).unwrap();
    let scan = flat_scan(60, 80.0, 60, 1.7);
    let model = GeometryModel::new(VecScan::from_fan_beam(&scan).unwrap())
        .with(DetectorShift, Sharing::Global)
        .unwrap()
        .with(SourceAngleDistance, Sharing::Blocks(6))
        .unwrap();
    let phantom = Phantom::modified_shepp_logan();
    let b = line_integrals(&phantom, &grid, model.nominal());
    let problem = ModelProblem {
        grid,
        model: &model,
        b: &b,
        bounds: Bounds::around(
            &[0.0; 13],
            &[[2.0].as_slice(), &[0.02, 2.0].repeat(6)].concat(),
        )
        .unwrap(),
        p0: None,
    };
    let res = calibrate_model(&HybridLsqr::default(), &problem, &ModelOptions::default()).unwrap();
    assert!(res.judged <= res.history[0].judged);
    assert!(res.p[0].abs() < 0.05, "shift {}", res.p[0]);
    assert!(matches!(
        res.stop,
        ModelStop::Converged | ModelStop::GeometryStalled | ModelStop::MaxRecords
    ));
}

#[test]
fn calibration_refuses_bad_problems() {
    let grid = ImageGrid::square(16).unwrap();
    let scan = flat_scan(6, 40.0, 20, 1.0);
    let model = GeometryModel::new(VecScan::from_fan_beam(&scan).unwrap())
        .with(DetectorShift, Sharing::Global)
        .unwrap();
    let b = vec![1.0; 120];
    let ok = ModelProblem {
        grid,
        model: &model,
        b: &b,
        bounds: Bounds::around(&[0.0], &[1.0]).unwrap(),
        p0: None,
    };
    let run = |p: &ModelProblem, o: &ModelOptions| calibrate_model(&HybridLsqr::default(), p, o);
    let short = vec![1.0; 119];
    assert!(matches!(
        run(
            &ModelProblem {
                b: &short,
                ..ok.clone()
            },
            &ModelOptions::default()
        ),
        Err(Error::DimensionMismatch { what: "data", .. })
    ));
    let mut nan = b.clone();
    nan[7] = f64::NAN;
    assert!(matches!(
        run(
            &ModelProblem {
                b: &nan,
                ..ok.clone()
            },
            &ModelOptions::default()
        ),
        Err(Error::NonFinite { .. })
    ));
    assert!(matches!(
        run(
            &ModelProblem {
                bounds: Bounds::around(&[0.0, 0.0], &[1.0, 1.0]).unwrap(),
                ..ok.clone()
            },
            &ModelOptions::default()
        ),
        Err(Error::DimensionMismatch { what: "bounds", .. })
    ));
    for bad in [
        ModelOptions {
            records: 0,
            ..Default::default()
        },
        ModelOptions {
            lm_iterations: 0,
            ..Default::default()
        },
        ModelOptions {
            min_decrease: f64::NAN,
            ..Default::default()
        },
        ModelOptions {
            patience: 0,
            ..Default::default()
        },
        ModelOptions {
            judge_iterations: 0,
            ..Default::default()
        },
    ] {
        assert!(matches!(run(&ok, &bad), Err(Error::InvalidOption { .. })));
    }
}
