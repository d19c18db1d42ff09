//! Vector-form scans, geometry models, their Jacobians and the model calibration driver.

use crate::runner::{check, float, mostly, names, size};
use proptest::prelude::*;
use tomocal::bcd::{calibrate_model, ModelOptions, ModelProblem};
use tomocal::geometry::{Detector, FanBeam, FanFlatVec, ImageGrid, Ray, VecScan};
use tomocal::linear::Cgls;
use tomocal::model::{
    DetectorShift, DetectorTilt, GeometryModel, RigidMotion, Sharing, SourceAngleDistance,
};
use tomocal::projector::{line_sensitivity, VecProjector};
use tomocal::{Bounds, Error, LinearOperator, Par};

fn nominal(n_views: usize) -> VecScan {
    let angles: Vec<f64> = (0..n_views).map(|i| 37.0 * i as f64).collect();
    let scan = FanBeam::from_degrees(&angles, 30.0, Detector::flat(9, 1.5, 50.0).unwrap()).unwrap();
    VecScan::from_fan_beam(&scan).unwrap()
}

#[test]
pub(crate) fn vector_scans() {
    let row = prop::array::uniform6(prop_oneof![4 => -80.0f64..80.0, 1 => float()]);
    let grid = ImageGrid::square(8).unwrap();
    check(
        "VecScan::new + VecProjector",
        6_000,
        (
            prop::collection::vec(row, 0..4),
            prop_oneof![3 => 1usize..12, 1 => size()],
        ),
        |(rows, n)| {
            let rows: Vec<FanFlatVec> = rows.into_iter().map(FanFlatVec::from_array).collect();
            match VecScan::new(rows.clone(), n) {
                Ok(scan) => {
                    prop_assert!(!rows.is_empty() && n >= 1);
                    if n > 64 {
                        // (millions of rays are valid, and slow to project)
                        return Ok(());
                    }
                    // an accepted scan projects to finite values, or is refused for the grid
                    match VecProjector::new(grid, scan) {
                        Ok(a) => {
                            let x = vec![1.0; grid.len()];
                            let mut y = vec![0.0; a.nrows()];
                            a.apply(&x, &mut y, Par::Seq);
                            prop_assert!(y.iter().all(|v| v.is_finite() && *v >= -1e-9));
                            let mut g = vec![[0.0; 6]; a.scan().n_pixels()];
                            a.row_gradients(&a.scan().rows()[0], &x, &mut g).unwrap();
                        }
                        Err(e) => {
                            prop_assert!(matches!(e, Error::InvalidGeometry { .. }), "{e}")
                        }
                    }
                }
                Err(e) => prop_assert!(matches!(e, Error::InvalidGeometry { .. }), "{e}"),
            }
            Ok(())
        },
    );
    check(
        "line_sensitivity",
        6_000,
        prop::array::uniform4(mostly(-40.0..40.0)),
        |[ox, oy, dx, dy]| {
            let ray = Ray {
                origin: [ox, oy],
                direction: [dx, dy],
            };
            let x = vec![1.0; grid.len()];
            match line_sensitivity(&grid, &ray, &x) {
                Ok(_) => prop_assert!([ox, oy, dx, dy].iter().all(|v| v.is_finite())),
                Err(e) => prop_assert!(matches!(e, Error::InvalidGeometry { .. }), "{e}"),
            }
            Ok(())
        },
    );
}

#[test]
pub(crate) fn geometry_models() {
    let grid = ImageGrid::square(8).unwrap();
    check(
        "GeometryModel::with + scan + view_jacobian",
        4_000,
        (
            prop_oneof![3 => 1usize..7, 1 => size()],
            prop::collection::vec(mostly(-0.5..0.5), 0..40),
        ),
        |(blocks, p)| {
            let base = GeometryModel::new(nominal(6));
            let model = match base.with(SourceAngleDistance, Sharing::Blocks(blocks)) {
                Ok(m) => {
                    prop_assert!(blocks > 0 && 6 % blocks == 0);
                    m
                }
                Err(e) => {
                    prop_assert!(blocks == 0 || 6 % blocks != 0);
                    return names(&e, &[&format!("Blocks({blocks})")]);
                }
            };
            let model = model
                .with(DetectorShift, Sharing::Global)
                .unwrap()
                .with(DetectorTilt, Sharing::Global)
                .unwrap()
                .with(RigidMotion, Sharing::PerView)
                .unwrap();
            match model.scan(&p) {
                Ok(scan) => {
                    prop_assert_eq!(p.len(), model.n_params());
                    prop_assert!(p.iter().all(|v| v.is_finite()));
                    if let Ok(a) = VecProjector::new(grid, scan) {
                        let x = vec![1.0; grid.len()];
                        let jac = model.view_jacobian(&grid, 0, &p, &x).unwrap();
                        prop_assert_eq!(jac.values.nrows(), 9);
                        prop_assert_eq!(jac.params, model.view_params(0));
                        let mut y = vec![0.0; a.nrows()];
                        a.apply(&x, &mut y, Par::Seq);
                        prop_assert!(y.iter().all(|v| v.is_finite()));
                    }
                }
                Err(Error::DimensionMismatch { .. }) => prop_assert!(p.len() != model.n_params()),
                Err(Error::NonFinite { .. }) => prop_assert!(p.iter().any(|v| !v.is_finite())),
                Err(e) => prop_assert!(matches!(e, Error::InvalidGeometry { .. }), "{e}"),
            }
            Ok(())
        },
    );
}

#[test]
pub(crate) fn model_calibrations() {
    let grid = ImageGrid::square(8).unwrap();
    let model = GeometryModel::new(nominal(4))
        .with(DetectorShift, Sharing::Global)
        .unwrap();
    let b: Vec<f64> = (0..36).map(|i| (i % 5) as f64).collect();
    check(
        "calibrate_model",
        300,
        (
            (size(), size(), size(), size(), float()),
            (float(), float(), mostly(-1.0..1.0)),
            prop_oneof![4 => Just(None), 1 => Just(Some(f64::NAN))],
        ),
        |((records, lm, judge, patience, min_decrease), (lo, hi, p0), bad_datum)| {
            let options = ModelOptions {
                // a run of any length is valid; keep the runs short
                records: records.min(4),
                lm_iterations: lm.min(3),
                judge_iterations: judge.min(5),
                patience,
                min_decrease,
                par: Par::Seq,
                ..Default::default()
            };
            let mut data = b.clone();
            if let Some(v) = bad_datum {
                data[7] = v;
            }
            let bounds = match Bounds::new(vec![lo], vec![hi]) {
                Ok(b) => b,
                Err(_) => return Ok(()),
            };
            let problem = ModelProblem {
                grid,
                model: &model,
                b: &data,
                bounds: bounds.clone(),
                p0: Some(vec![p0]),
            };
            match calibrate_model(&Cgls::default(), &problem, &options) {
                Ok(res) => {
                    prop_assert!(bounds.contains(&res.p));
                    prop_assert!(res.x.iter().all(|v| v.is_finite()));
                    prop_assert!(res.history.len() <= options.records);
                }
                Err(e) => prop_assert!(
                    matches!(
                        e,
                        Error::InvalidOption { .. }
                            | Error::NonFinite { .. }
                            | Error::InvalidGeometry { .. }
                    ),
                    "{e}"
                ),
            }
            Ok(())
        },
    );
}
