//! Grids, detectors, scans, projections, vector rows, bounds, layouts and phantoms.

use crate::runner::{check, float, mostly, names, positive, size};
use proptest::prelude::*;
use tomocal::geometry::{Detector, FanBeam, FanFlatVec, ImageGrid, ParamLayout, Ray, ViewParams};
use tomocal::limits::{MAX_DISTANCE_RATIO, MAX_GRID_SIDE, MAX_RAYS, MAX_VIEWS};
use tomocal::phantom::{Ellipse, Frame, Gaussian, Phantom, Shape};
use tomocal::projector::{
    ray_weights, CompactProjector, MatrixFreeProjector, SparseProjector, ViewProjector,
};
use tomocal::{Bounds, Error, LinearOperator, Par};

fn side_ok(n: usize) -> bool {
    (1..=MAX_GRID_SIDE).contains(&n)
}

#[test]
pub(crate) fn image_grids() {
    check(
        "ImageGrid::new",
        20_000,
        (size(), size(), float()),
        |(nx, ny, h)| {
            let fits = side_ok(nx)
                && side_ok(ny)
                && h.is_normal()
                && h > 0.0
                && (0.5 * (nx as f64 * h).hypot(ny as f64 * h)).is_finite();
            match ImageGrid::new(nx, ny, h) {
                Ok(g) => {
                    prop_assert!(fits, "accepted {nx} x {ny} of {h}");
                    prop_assert_eq!(g.len() as u128, nx as u128 * ny as u128);
                    prop_assert!(g.circumradius().is_finite() && g.circumradius() > 0.0);
                    let (x, y) = g.pixel_centre(ny - 1, nx - 1);
                    prop_assert!(x.is_finite() && y.is_finite());
                }
                Err(e) => {
                    prop_assert!(!fits, "refused a valid grid: {e}");
                    prop_assert!(matches!(e, Error::InvalidGeometry { .. }), "{e}");
                    names(&e, &[&nx.to_string(), &ny.to_string(), &h.to_string()])?;
                }
            }
            Ok(())
        },
    );
}

/// Every ray of a view at angle 0 (source on +y) is finite, of unit length and points down
/// towards the detector.
fn rays_are_sane(det: &Detector) -> Result<(), TestCaseError> {
    let grid = ImageGrid::square(4).unwrap();
    let vp = ViewProjector::new(grid, *det).map_err(|e| TestCaseError::fail(e.to_string()))?;
    let rays = vp.rays(&ViewParams::new(0.0, 100.0));
    prop_assert_eq!(rays.len(), det.n_rays());
    for r in rays.iter().step_by(rays.len().div_ceil(64)) {
        let [dx, dy] = r.direction;
        prop_assert!(dx.is_finite() && dy.is_finite() && dy < 0.0, "ray {r:?}");
        prop_assert!((dx.hypot(dy) - 1.0).abs() < 1e-12);
    }
    Ok(())
}

fn rays_count() -> impl Strategy<Value = usize> {
    // the ray count decides the memory of a detector's reference rays: keep the accepted ones
    // small enough to build (sizes above the limit are refused before anything is allocated)
    prop_oneof![4 => 0usize..40, 1 => Just(MAX_RAYS + 1), 1 => Just(usize::MAX), 1 => (MAX_RAYS + 1)..usize::MAX]
}

#[test]
pub(crate) fn detectors() {
    check(
        "Detector::arc",
        8_000,
        (rays_count(), float()),
        |(n, fan)| {
            let ok = (1..=MAX_RAYS).contains(&n)
                && fan.is_finite()
                && fan > 0.0
                && fan < std::f64::consts::PI;
            match Detector::arc(n, fan) {
                Ok(d) => {
                    prop_assert!(ok);
                    rays_are_sane(&d)?;
                }
                Err(e) => {
                    prop_assert!(!ok, "refused arc({n}, {fan}): {e}");
                    names(&e, &[&n.to_string(), &fan.to_string()])?;
                }
            }
            Ok(())
        },
    );
    let flat = (rays_count(), float(), float(), mostly(-10.0..10.0));
    check("Detector::Flat", 10_000, flat, |(n, w, sdd, offset)| {
        let d = Detector::Flat {
            n_pixels: n,
            pixel_width: w,
            source_detector_distance: sdd,
            offset,
        };
        let basic =
            (1..=MAX_RAYS).contains(&n) && positive(w) && positive(sdd) && offset.is_finite();
        match d.validate() {
            Ok(()) => {
                prop_assert!(basic);
                rays_are_sane(&d)?;
            }
            Err(e) => {
                if basic {
                    // only the fan may be at fault: an outer ray (nearly) parallel to the detector
                    let half = (n as f64 - 1.0) / 2.0 * w;
                    let outer = ((offset - half) / sdd)
                        .abs()
                        .max(((offset + half) / sdd).abs());
                    let reach = (offset - half).abs().max((offset + half).abs()).hypot(sdd);
                    prop_assert!(
                        !(outer.atan() < std::f64::consts::FRAC_PI_2 - 1e-8 && reach.is_finite()),
                        "refused a detector with outer ray at {} rad: {e}",
                        outer.atan()
                    );
                }
                names(
                    &e,
                    &[
                        &n.to_string(),
                        &w.to_string(),
                        &sdd.to_string(),
                        &offset.to_string(),
                    ],
                )?;
            }
        }
        Ok(())
    });
}

fn view() -> impl Strategy<Value = (f64, f64)> {
    (mostly(-7.0..7.0), mostly(5.0..50.0))
}

#[test]
pub(crate) fn scans() {
    let det = Detector::arc(5, 0.5).unwrap();
    let views = prop::collection::vec(view(), 0..6);
    check("FanBeam::new", 8_000, views, |views| {
        let vs: Vec<ViewParams> = views.iter().map(|&(a, d)| ViewParams::new(a, d)).collect();
        let first_bad = views
            .iter()
            .position(|&(a, d)| !(a.is_finite() && positive(d)));
        match FanBeam::new(vs.clone(), det) {
            Ok(scan) => {
                prop_assert!(!views.is_empty() && first_bad.is_none());
                prop_assert_eq!(scan.data_len(), views.len() * 5);
                prop_assert!(scan.rays(views.len()).is_err());
                prop_assert_eq!(scan.rays(0).unwrap().len(), 5);
                // the circle check: a 6 x 6 grid has circumradius 4.24...
                let grid = ImageGrid::square(6).unwrap();
                let r = grid.circumradius();
                let bad_distance = views
                    .iter()
                    .position(|&(_, d)| !(d > r && d <= MAX_DISTANCE_RATIO * r));
                match scan.validate_for(&grid) {
                    Ok(()) => prop_assert!(bad_distance.is_none()),
                    Err(Error::InvalidGeometry { view, .. }) => {
                        prop_assert_eq!(view, bad_distance)
                    }
                    Err(e) => prop_assert!(false, "unexpected error {e}"),
                }
            }
            Err(e) => match first_bad {
                None => prop_assert!(views.is_empty(), "refused valid views: {e}"),
                Some(i) => prop_assert!(
                    matches!(e, Error::InvalidGeometry { view: Some(v), .. } if v == i),
                    "{e} should name view {i}"
                ),
            },
        }
        Ok(())
    });
    // scans with more views than the limit are refused without building anything more
    let too_many = vec![ViewParams::new(0.0, 10.0); MAX_VIEWS + 1];
    assert!(FanBeam::new(too_many, det).is_err());
}

/// The projection of one view, against an independent path (the sorted ray weights) and the
/// rule that a valid view's source lies outside the image's circle and not absurdly far.
#[test]
pub(crate) fn single_view_projections() {
    let grid = ImageGrid::new(6, 5, 0.7).unwrap();
    let x: Vec<f64> = (0..30).map(|k| ((k * 37) % 11) as f64 - 3.0).collect();
    let dets = [
        Detector::arc(7, 0.9).unwrap(),
        Detector::flat(7, 0.6, 12.0).unwrap(),
    ];
    let cases = (
        view(),
        0usize..2,
        prop_oneof![
            Just(0.0),
            Just(90.0),
            Just(180.0),
            Just(270.0),
            -720.0f64..720.0
        ],
    );
    check(
        "ViewProjector::forward_view",
        10_000,
        cases,
        |((a, d), k, deg)| {
            let det = dets[k];
            let vp = ViewProjector::new(grid, det).unwrap();
            let angle = if a.is_finite() {
                deg.to_radians() + 0.0 * a
            } else {
                a
            };
            let v = ViewParams::new(angle, d);
            let mut out = [0.0; 7];
            let r = grid.circumradius();
            let ok = angle.is_finite() && d > r && d <= MAX_DISTANCE_RATIO * r;
            match vp.forward_view(&v, &x, &mut out) {
                Ok(()) => {
                    prop_assert!(ok, "accepted view {v:?}");
                    for (j, ray) in vp.rays(&v).iter().enumerate() {
                        let want: f64 = ray_weights(&grid, ray)
                            .unwrap()
                            .iter()
                            .map(|&(p, l)| l * x[p])
                            .sum();
                        prop_assert!(
                            (out[j] - want).abs() <= 1e-9 * want.abs().max(1.0),
                            "ray {j}: {} vs {want}",
                            out[j]
                        );
                    }
                }
                Err(e) => {
                    prop_assert!(!ok, "refused view {v:?}: {e}");
                    names(&e, &[&d.to_string(), &angle.to_string()])?;
                }
            }
            Ok(())
        },
    );
    // the length contract: a short image is a documented panic, checked before any access
    let vp = ViewProjector::new(grid, dets[0]).unwrap();
    let short = std::panic::catch_unwind(|| {
        let mut out = [0.0; 7];
        let _ = vp.forward_view(&ViewParams::new(0.0, 20.0), &x[..29], &mut out);
    });
    assert!(short.is_err());
}

/// Arbitrary rays (any origin and direction, axis-parallel ones on grid lines included):
/// `ray_weights` never returns an index outside the grid, and its lengths sum to the chord.
#[test]
pub(crate) fn ray_weights_stay_inside() {
    let coord = prop_oneof![6 => -8.0f64..8.0, 1 => (-8i32..8).prop_map(f64::from), 1 => float()];
    let cases = (
        1usize..7,
        1usize..7,
        coord.clone(),
        coord.clone(),
        coord.clone(),
        coord,
    );
    check("ray_weights", 10_000, cases, |(nx, ny, ox, oy, dx, dy)| {
        let grid = ImageGrid::new(nx, ny, 1.0).unwrap();
        let ray = Ray {
            origin: [ox, oy],
            direction: [dx, dy],
        };
        let n = dx.hypot(dy);
        let finite = [ox, oy, dx, dy].iter().all(|v| v.is_finite()) && n > 0.0 && n.is_finite();
        let w = match ray_weights(&grid, &ray) {
            Ok(w) => {
                prop_assert!(finite, "weights for the non-line {ray:?}");
                w
            }
            Err(e) => {
                prop_assert!(!finite, "refused the line {ray:?}: {e}");
                return Ok(());
            }
        };
        prop_assert!(w
            .iter()
            .all(|&(p, l)| p < nx * ny && l > 0.0 && l.is_finite()));
        let total: f64 = w.iter().map(|p| p.1).sum();
        prop_assert!(total <= (nx as f64).hypot(ny as f64) * (1.0 + 1e-9));
        Ok(())
    });
}

#[test]
pub(crate) fn projectors_on_hostile_scans() {
    let grid = ImageGrid::new(5, 4, 1.0).unwrap();
    let views = prop::collection::vec(
        (
            mostly(-7.0..7.0),
            prop_oneof![3.21f64..40.0, Just(3.2016), Just(3.2), float()],
        ),
        1..5,
    );
    check(
        "MatrixFreeProjector/SparseProjector/CompactProjector",
        10_000,
        (views, any::<bool>()),
        |(views, flat)| {
            let det = if flat {
                Detector::flat(6, 0.9, 30.0).unwrap()
            } else {
                Detector::arc(6, 1.1).unwrap()
            };
            let Ok(scan) = FanBeam::new(
                views.iter().map(|&(a, d)| ViewParams::new(a, d)).collect(),
                det,
            ) else {
                return Ok(());
            };
            let valid = scan.validate_for(&grid).is_ok();
            let mf = MatrixFreeProjector::new(grid, scan.clone());
            let sp = SparseProjector::build(grid, &scan, Par::Seq);
            let cp = CompactProjector::build(grid, &scan, Par::Seq);
            prop_assert_eq!(mf.is_ok(), valid);
            prop_assert_eq!(sp.is_ok(), valid);
            prop_assert_eq!(cp.is_ok(), valid);
            if let (Ok(mf), Ok(sp), Ok(cp)) = (mf, sp, cp) {
                let sp = sp.with_transpose(Par::rayon(0)).unwrap();
                let cp = cp.with_transpose(Par::rayon(0)).unwrap();
                let x: Vec<f64> = (0..20).map(|k| (k as f64 * 0.37).sin()).collect();
                let (mut a, mut b) = (vec![0.0; mf.nrows()], vec![0.0; mf.nrows()]);
                let mut c = vec![0.0; mf.nrows()];
                mf.apply(&x, &mut a, Par::Seq);
                sp.apply(&x, &mut b, Par::rayon(0));
                cp.apply(&x, &mut c, Par::Seq);
                // |x| <= 1 and the row sums (chords) stay below 7: f32 weights are within 2^-24
                for ((u, v), w) in a.iter().zip(&b).zip(&c) {
                    prop_assert!(u.is_finite() && (u - v).abs() <= 1e-12 * u.abs().max(1.0));
                    prop_assert!((u - w).abs() <= 7.0 * 6e-8 + 1e-12, "{u} vs {w}");
                }
                let y: Vec<f64> = (0..mf.nrows()).map(|k| (k as f64 * 0.11).cos()).collect();
                prop_assert!(tomocal::linop::adjoint_defect(&sp, &x, &y, Par::Seq) < 1e-13);
                prop_assert!(tomocal::linop::adjoint_defect(&cp, &x, &y, Par::Seq) < 1e-13);
            }
            Ok(())
        },
    );
}

#[test]
pub(crate) fn vector_rows() {
    let row = prop::array::uniform6(prop_oneof![4 => -500.0f64..500.0, 1 => float()]);
    check(
        "FanFlatVec::to_params",
        10_000,
        (row, 0usize..6),
        |(a, n)| {
            let v = FanFlatVec::from_array(a);
            match v.to_params(n.max(1)) {
                Ok((p, det)) => {
                    // what it accepted reproduces the row
                    let back = FanFlatVec::from_params(&p, &det).unwrap().to_array();
                    let scale = a.iter().fold(1.0f64, |m, x| m.max(x.abs()));
                    for (x, y) in a.iter().zip(back) {
                        prop_assert!((x - y).abs() <= 1e-8 * scale, "{a:?} -> {back:?}");
                    }
                }
                Err(e) => prop_assert!(matches!(e, Error::InvalidGeometry { .. }), "{e}"),
            }
            Ok(())
        },
    );
    let arc = Detector::arc(3, 0.5).unwrap();
    let e = FanFlatVec::from_params(&ViewParams::new(0.0, 10.0), &arc).unwrap_err();
    assert!(e.to_string().contains("arc"));
    assert!(FanBeam::from_vec_views(&[], 3).is_err());
}

#[test]
pub(crate) fn bounds_and_layouts() {
    let pair = (float(), float());
    check(
        "Bounds::new",
        8_000,
        prop::collection::vec(pair, 0..5),
        |pairs| {
            let (lo, hi): (Vec<f64>, Vec<f64>) = pairs.iter().copied().unzip();
            let bad = pairs.iter().position(|&(l, u)| {
                !(l.is_finite() && u.is_finite() && l <= u && (u - l).is_finite())
            });
            match Bounds::new(lo.clone(), hi.clone()) {
                Ok(b) => {
                    prop_assert!(bad.is_none());
                    let mut mid: Vec<f64> =
                        lo.iter().zip(&hi).map(|(l, u)| l + 0.5 * (u - l)).collect();
                    prop_assert!(b.contains(&mid));
                    mid.iter_mut().for_each(|v| *v = f64::MAX);
                    b.project(&mut mid);
                    prop_assert!(b.contains(&mid));
                }
                Err(e) => {
                    prop_assert!(
                        matches!(e, Error::InvalidBounds { index, .. } if Some(index) == bad),
                        "{e}, first bad {bad:?}"
                    );
                }
            }
            Ok(())
        },
    );
    check(
        "Bounds::new lengths",
        1_000,
        (0usize..4, 0usize..4),
        |(a, b)| {
            let r = Bounds::new(vec![0.0; a], vec![1.0; b]);
            prop_assert_eq!(r.is_ok(), a == b);
            Ok(())
        },
    );
    check(
        "ParamLayout",
        6_000,
        (size(), size(), prop::collection::vec(float(), 0..10)),
        |(nv, nb, p)| {
            match ParamLayout::blocks(nv, nb) {
                Ok(l) => {
                    prop_assert!(nb > 0 && nv > 0 && nv % nb == 0);
                    prop_assert_eq!(l.n_params(), 2 * nb);
                    if nv <= 16 {
                        let nominal = vec![ViewParams::new(0.0, 10.0); nv];
                        let r = l.apply(&nominal, &p);
                        let ok = p.len() == 2 * nb && p.iter().all(|v| v.is_finite());
                        prop_assert_eq!(r.is_ok(), ok);
                        prop_assert_eq!(l.split(&p).is_ok(), p.len() == 2 * nb);
                    }
                }
                Err(e) => {
                    prop_assert!(!(nb > 0 && nv > 0 && nv % nb == 0));
                    names(&e, &[&nb.to_string()])?;
                }
            }
            Ok(())
        },
    );
}

#[test]
pub(crate) fn phantoms() {
    let ellipse = (
        float(),
        mostly(0.01..1.0),
        mostly(0.01..1.0),
        mostly(-1.0..1.0),
        mostly(-1.0..1.0),
        mostly(-3.0..3.0),
    );
    let gaussian = (
        float(),
        mostly(0.01..1.0),
        mostly(-1.0..1.0),
        mostly(-1.0..1.0),
    );
    let shape = prop_oneof![
        ellipse.prop_map(|(value, a, b, x0, y0, angle)| Shape::Ellipse(Ellipse {
            value,
            a,
            b,
            x0,
            y0,
            angle
        })),
        gaussian.prop_map(|(value, sigma, x0, y0)| Shape::Gaussian(Gaussian {
            value,
            sigma,
            x0,
            y0
        })),
    ];
    let grid = ImageGrid::square(4).unwrap();
    let ray = Ray {
        origin: [0.3, 10.0],
        direction: [0.0, -1.0],
    };
    check(
        "Phantom::new",
        6_000,
        (prop::collection::vec(shape, 0..4), 0usize..3),
        |(shapes, k)| {
            let valid = shapes.iter().all(|s| match s {
                Shape::Ellipse(e) => {
                    e.value.abs() <= 1e100
                        && [e.a, e.b].iter().all(|v| (1e-6..=1e6).contains(v))
                        && [e.x0, e.y0, e.angle].iter().all(|v| v.abs() <= 1e6)
                }
                Shape::Gaussian(g) => {
                    g.value.abs() <= 1e100
                        && (1e-6..=1e6).contains(&g.sigma)
                        && g.x0.abs() <= 1e6
                        && g.y0.abs() <= 1e6
                }
            });
            match Phantom::new(shapes) {
                Ok(p) => {
                    prop_assert!(valid);
                    let img = p.rasterize(&grid, Frame::ImageSquare, k).unwrap();
                    prop_assert_eq!(img.len(), 16);
                    prop_assert!(img.iter().all(|v| v.is_finite()));
                    let li = p.line_integral(&ray, &grid, Frame::PixelCentres);
                    prop_assert!(li.is_finite(), "line integral {li}");
                }
                Err(e) => {
                    prop_assert!(!valid, "{e}");
                    names(&e, &["shape"])?;
                }
            }
            Ok(())
        },
    );
    let pixel = ImageGrid::square(1).unwrap();
    check("Phantom sizes", 2_000, (size(), size()), |(count, k)| {
        let r = Phantom::random_ellipses(count.min(1 << 20), 1);
        prop_assert_eq!(r.is_ok(), count <= tomocal::phantom::MAX_SHAPES);
        let p = Phantom::modified_shepp_logan();
        let r = p.rasterize(&pixel, Frame::ImageSquare, k);
        prop_assert_eq!(r.is_ok(), k <= tomocal::phantom::MAX_SUPERSAMPLING);
        Ok(())
    });
}
