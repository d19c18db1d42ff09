//! The BCD driver: hostile problems and options, and components that fail mid-run.

use crate::runner::{check, float, names, quiet_intended_panics, size};
use proptest::prelude::*;
use tomocal::accel::{Anderson, NoAcceleration};
use tomocal::bcd::{
    Bcd, BcdOptions, BcdProblem, CommonShiftScan, GeometryStep, OutlierSearch, VarProOptions,
};
use tomocal::linear::HybridLsqr;
use tomocal::nonlinear::ImplicitFiltering;
use tomocal::observe::{from_fn, Control, NoObserver};
use tomocal::problem::{TestProblem, TestProblemOptions};
use tomocal::{Bounds, Error};

fn tiny(seed: u64) -> TestProblem {
    TestProblemOptions {
        n: 8,
        angles_deg: (0..12).map(|k| 30.0 * k as f64).collect(),
        n_blocks: 3,
        seed,
        ..Default::default()
    }
    .build()
    .unwrap()
}

#[derive(Debug, Clone)]
enum Edit {
    None,
    P0(usize, f64),
    P0Len(usize),
    B(usize, f64),
    BLen(usize),
    WideBounds(f64),
    BoundsLen(usize),
    XTrueLen(usize),
}

#[test]
pub(crate) fn bcd_problems() {
    let edit = prop_oneof![
        3 => Just(Edit::None),
        2 => (0usize..6, float()).prop_map(|(i, v)| Edit::P0(i, v)),
        1 => (0usize..12).prop_map(Edit::P0Len),
        1 => (0usize..300, float()).prop_map(|(i, v)| Edit::B(i, v)),
        1 => size().prop_map(|n| Edit::BLen(n.min(1000))),
        1 => prop_oneof![Just(5.0), Just(12.0), 0.0f64..20.0].prop_map(Edit::WideBounds),
        1 => (0usize..12).prop_map(Edit::BoundsLen),
        1 => (0usize..100).prop_map(Edit::XTrueLen),
    ];
    let p = tiny(1);
    let bcd = Bcd::new(
        HybridLsqr::default(),
        ImplicitFiltering::default(),
        Anderson::default(),
    )
    .with_options(BcdOptions {
        max_iter: 2,
        ..Default::default()
    });
    check("BcdProblem::validate", 600, edit, |edit| {
        let mut p0 = vec![0.0; 6];
        let mut b = p.b.clone();
        let mut bounds = p.bounds.clone();
        let mut x_true = p.x_true.clone();
        let mut with_p0 = false;
        match &edit {
            Edit::None => {}
            Edit::P0(i, v) => {
                p0[*i] = *v;
                with_p0 = true;
            }
            Edit::P0Len(n) => {
                p0.resize(*n, 0.0);
                with_p0 = true;
            }
            Edit::B(i, v) => {
                let k = i % b.len();
                b[k] = *v;
            }
            Edit::BLen(n) => b.resize(*n, 0.1),
            Edit::WideBounds(w) => {
                let h: Vec<f64> = (0..6).map(|k| if k % 2 == 1 { *w } else { 0.01 }).collect();
                bounds = Bounds::around(&[0.0; 6], &h).unwrap();
            }
            Edit::BoundsLen(n) => bounds = Bounds::new(vec![-0.1; *n], vec![0.1; *n]).unwrap(),
            Edit::XTrueLen(n) => x_true.resize(*n, 0.0),
        }
        let problem = BcdProblem {
            b: &b,
            bounds: &bounds,
            p0: with_p0.then_some(&p0[..]),
            x_true: Some(&x_true),
            ..BcdProblem::from_test(&p)
        };
        let in_box = |i: usize, v: f64| {
            bounds.len() == 6 && v >= bounds.lower()[i] && v <= bounds.upper()[i]
        };
        let valid = match &edit {
            Edit::None => true,
            Edit::P0(i, v) => v.is_finite() && in_box(*i, *v),
            Edit::P0Len(n) => *n == 6,
            Edit::B(..) => tomocal::linop::dot(&b, &b).is_finite(),
            Edit::BLen(n) => *n == p.b.len(),
            // the sources are 16 from the centre, the circumradius 5.66
            Edit::WideBounds(w) => 16.0 - w > 8f64.hypot(8.0) / 2.0,
            Edit::BoundsLen(n) => *n == 6,
            Edit::XTrueLen(n) => *n == 64,
        };
        match bcd.run(&problem, &mut NoObserver) {
            Ok(r) => {
                prop_assert!(valid, "accepted {edit:?}");
                prop_assert!(bounds.contains(&r.offsets));
                prop_assert!(r.x.iter().all(|v| v.is_finite()));
            }
            Err(e) => {
                prop_assert!(!valid, "refused a valid problem ({edit:?}): {e}");
                let needle = match &edit {
                    Edit::P0(..) | Edit::P0Len(_) => "p0",
                    Edit::B(..) | Edit::BLen(_) => "data b",
                    Edit::WideBounds(_) => "circumscribed",
                    Edit::BoundsLen(_) => "bounds",
                    Edit::XTrueLen(_) => "x_true",
                    Edit::None => "",
                };
                names(&e, &[needle])?;
            }
        }
        Ok(())
    });
}

#[test]
pub(crate) fn bcd_options() {
    let var = (
        float(),
        float(),
        size(),
        float(),
        size(),
        float(),
        size(),
        any::<bool>(),
        any::<bool>(),
    );
    let case = (size(), float(), var, 0usize..2);
    let p = tiny(2);
    check(
        "BcdOptions",
        600,
        case,
        |(
            max_iter,
            stop_tol,
            (fd, step, after, accept, cands, ratio, grid, scan, outliers),
            step_kind,
        )| {
            let v = VarProOptions {
                fd_pixels: fd,
                // both Jacobians, on alternate draws
                exact_jacobian: cands % 2 == 0,
                scan: scan.then_some(CommonShiftScan {
                    step_pixels: step,
                    after_record: after,
                    accept_below: accept,
                    candidates: cands,
                    ..Default::default()
                }),
                outliers: outliers.then_some(OutlierSearch {
                    ratio,
                    grid,
                    ..Default::default()
                }),
            };
            // any record cap: with a loose stopping rule the run ends by itself
            let o = BcdOptions {
                max_iter,
                stop_tol: if stop_tol.is_finite() && stop_tol >= 0.0 {
                    stop_tol.max(0.05)
                } else {
                    stop_tol
                },
                geometry_step: if step_kind == 0 {
                    GeometryStep::VariableProjection(v)
                } else {
                    GeometryStep::PerBlock
                },
                ..Default::default()
            };
            let valid = o.validate().is_ok();
            let capped = BcdOptions {
                max_iter: max_iter.min(6),
                ..o
            };
            let bcd = Bcd::new(
                HybridLsqr::default(),
                ImplicitFiltering::default(),
                NoAcceleration::new(),
            )
            .with_options(capped);
            match bcd.run(&BcdProblem::from_test(&p), &mut NoObserver) {
                Ok(r) => {
                    prop_assert!(valid);
                    prop_assert!(r.history.len() <= capped.max_iter);
                    prop_assert!(p.bounds.contains(&r.offsets));
                }
                Err(e) => {
                    prop_assert!(!valid || matches!(e, Error::Interrupted { .. }), "{e}");
                    if !valid {
                        prop_assert!(matches!(e, Error::InvalidOption { .. }), "{e}");
                    }
                }
            }
            Ok(())
        },
    );
    // a cap of usize::MAX allocates nothing up front
    let bcd = Bcd::new(
        HybridLsqr::default(),
        ImplicitFiltering::default(),
        NoAcceleration::new(),
    )
    .with_options(BcdOptions {
        max_iter: usize::MAX,
        stop_tol: 0.05,
        ..Default::default()
    });
    let r = bcd
        .run(&BcdProblem::from_test(&p), &mut NoObserver)
        .unwrap();
    assert!(r.history.len() < 100);
}

#[test]
pub(crate) fn observers_that_cancel_or_panic() {
    let p = tiny(3);
    let bcd = Bcd::new(
        HybridLsqr::default(),
        ImplicitFiltering::default(),
        Anderson::default(),
    )
    .with_options(BcdOptions {
        max_iter: 5,
        stop_tol: 0.0,
        ..Default::default()
    });
    quiet_intended_panics();
    check(
        "BCD observers",
        200,
        (1usize..7, any::<bool>()),
        |(k, panic)| {
            let mut obs = from_fn(|r: &tomocal::bcd::BcdRecord| {
                if r.iter == k {
                    if panic {
                        panic!("intended: observer fails at {k}");
                    }
                    Control::Stop
                } else {
                    Control::Continue
                }
            });
            match bcd.run(&BcdProblem::from_test(&p), &mut obs) {
                Ok(r) => {
                    prop_assert!(!panic || k > 5);
                    prop_assert_eq!(r.history.len(), k.min(5));
                    prop_assert_eq!(r.state().records(), k.min(5));
                }
                Err(Error::Interrupted {
                    stage,
                    record,
                    last_state,
                    ..
                }) => {
                    prop_assert!(panic && k <= 5);
                    prop_assert_eq!((stage.as_str(), record), ("observer", k));
                    prop_assert_eq!(last_state.map_or(0, |s| s.records()), k - 1);
                }
                Err(e) => prop_assert!(false, "{e}"),
            }
            Ok(())
        },
    );
}
