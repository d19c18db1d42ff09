//! Geometry: hand-computed positions, ASTRA vector-form round trips, and invalid input.

use tomocal::geometry::{Detector, FanBeam, FanFlatVec, ImageGrid, ParamLayout, ViewParams};
use tomocal::Error;

fn close(a: [f64; 2], b: [f64; 2]) -> bool {
    (a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12
}

#[test]
fn source_and_detector_positions_at_0_and_90_degrees() {
    let det = Detector::Flat {
        n_pixels: 5,
        pixel_width: 2.0,
        source_detector_distance: 30.0,
        offset: 0.0,
    };
    // theta = 0: source on +y at (0, 10); detector 30 further along -y, axis u = (-1, 0)
    let v = FanFlatVec::from_params(&ViewParams::from_degrees(0.0, 10.0), &det).unwrap();
    assert!(close(v.source, [0.0, 10.0]));
    assert!(close(v.detector_centre, [0.0, -20.0]));
    assert!(close(v.detector_step, [-2.0, 0.0]));
    // theta = 90: source on -x at (-10, 0); detector at (20, 0), axis u = (0, -1)
    let v = FanFlatVec::from_params(&ViewParams::from_degrees(90.0, 10.0), &det).unwrap();
    assert!(close(v.source, [-10.0, 0.0]));
    assert!(close(v.detector_centre, [20.0, 0.0]));
    assert!(close(v.detector_step, [0.0, -2.0]));
    // the rays of that view: pixel 0 is at (20, 4), so ray 0 points from (-10, 0) to (20, 4)
    let scan = FanBeam::new(vec![ViewParams::from_degrees(90.0, 10.0)], det).unwrap();
    let r = scan.rays(0).unwrap()[0];
    let n = (30f64).hypot(4.0);
    assert!(close(r.direction, [30.0 / n, 4.0 / n]));
    // arc detector: at theta = 0 the last ray is the central ray (0, -1) turned counter-clockwise
    let scan = FanBeam::from_degrees(&[0.0], 10.0, Detector::arc(3, 0.4).unwrap()).unwrap();
    let rays = scan.rays(0).unwrap();
    assert!(close(rays[1].direction, [0.0, -1.0]));
    assert!(close(rays[2].direction, [0.2f64.sin(), -0.2f64.cos()]));
    assert!(close(rays[0].direction, [-(0.2f64.sin()), -0.2f64.cos()]));
}

#[test]
fn astra_fanflat_maps_to_theta_plus_pi() {
    // ASTRA fanflat (w, nd, phi, Rs, Rd): source Rs (sin phi, -cos phi), detector centre
    // Rd (-sin phi, cos phi), u = w (cos phi, sin phi) (../shared/reference/astra-conventions.md).
    let (w, rs, rd) = (0.8, 410.0, 143.0);
    for phi_deg in [0.0, 17.0, 90.0, 233.5] {
        let phi: f64 = f64::to_radians(phi_deg);
        let astra = [
            rs * phi.sin(),
            -rs * phi.cos(),
            -rd * phi.sin(),
            rd * phi.cos(),
            w * phi.cos(),
            w * phi.sin(),
        ];
        let det = Detector::flat(10, w, rs + rd).unwrap();
        let ours = FanFlatVec::from_params(&ViewParams::new(phi + std::f64::consts::PI, rs), &det)
            .unwrap();
        for (a, b) in astra.iter().zip(ours.to_array()) {
            assert!(
                (a - b).abs() < 1e-9,
                "phi {phi_deg}: {astra:?} vs {:?}",
                ours.to_array()
            );
        }
    }
}

#[test]
fn vector_form_round_trips() {
    let det = Detector::Flat {
        n_pixels: 7,
        pixel_width: 0.4,
        source_detector_distance: 553.74,
        offset: -0.13,
    };
    let views: Vec<ViewParams> = (0..9)
        .map(|k| ViewParams::new(-3.0 + 0.77 * k as f64, 400.0 + k as f64))
        .collect();
    let scan = FanBeam::new(views.clone(), det).unwrap();
    let rows = scan.to_vec_views().unwrap();
    let back = FanBeam::from_vec_views(&rows, 7).unwrap();
    for (a, b) in views.iter().zip(back.views()) {
        let dang = (a.angle - b.angle).rem_euclid(std::f64::consts::TAU);
        assert!(dang.min(std::f64::consts::TAU - dang) < 1e-12);
        assert!((a.distance - b.distance).abs() < 1e-9);
    }
    match back.detector() {
        Detector::Flat {
            pixel_width,
            source_detector_distance,
            offset,
            ..
        } => {
            assert!((pixel_width - 0.4).abs() < 1e-12);
            assert!((source_detector_distance - 553.74).abs() < 1e-9);
            assert!((offset + 0.13).abs() < 1e-9);
        }
        d => panic!("expected a flat detector, got {d:?}"),
    }
    // and the array form round-trips exactly
    assert_eq!(FanFlatVec::from_array(rows[3].to_array()), rows[3]);
}

#[test]
fn vector_form_rejects_what_the_model_cannot_express() {
    let det = Detector::flat(4, 1.0, 50.0).unwrap();
    let good = FanFlatVec::from_params(&ViewParams::new(0.3, 20.0), &det).unwrap();
    let mut tilted = good;
    tilted.detector_step = [good.detector_step[0] + 0.01, good.detector_step[1]];
    assert!(matches!(
        tilted.to_params(4),
        Err(Error::InvalidGeometry { .. })
    ));
    let mut reversed = good;
    reversed.detector_step = [-good.detector_step[0], -good.detector_step[1]];
    let e = reversed.to_params(4).unwrap_err();
    assert!(e.to_string().contains("reverse"), "{e}");
    let mut nan = good;
    nan.source[0] = f64::NAN;
    assert!(nan.to_params(4).is_err());
    // different detectors across views are refused, naming the view
    let other = FanFlatVec::from_params(
        &ViewParams::new(0.5, 20.0),
        &Detector::flat(4, 2.0, 50.0).unwrap(),
    )
    .unwrap();
    let e = FanBeam::from_vec_views(&[good, other], 4).unwrap_err();
    assert!(
        matches!(e, Error::InvalidGeometry { view: Some(1), .. }),
        "{e}"
    );
    assert!(FanBeam::new(
        vec![ViewParams::new(0.0, 10.0)],
        Detector::arc(3, 0.5).unwrap()
    )
    .unwrap()
    .to_vec_views()
    .is_err());
}

#[test]
fn invalid_geometry_is_an_error_naming_the_value() {
    assert!(ImageGrid::new(0, 3, 1.0).is_err());
    assert!(ImageGrid::new(3, 3, 0.0).is_err());
    assert!(ImageGrid::new(3, 3, f64::NAN).is_err());
    let e = Detector::arc(5, 3.2).unwrap_err();
    assert!(e.to_string().contains("3.2"), "{e}");
    assert!(Detector::arc(5, 0.0).is_err());
    assert!(Detector::arc(0, 0.5).is_err());
    assert!(Detector::flat(5, -1.0, 10.0).is_err());
    let e = Detector::flat(5, 1.0, -10.0).unwrap_err();
    assert!(e.to_string().contains("wrong side"), "{e}");
    let det = Detector::arc(5, 0.5).unwrap();
    assert!(FanBeam::new(vec![], det).is_err());
    let e = FanBeam::new(
        vec![
            ViewParams::new(0.0, 10.0),
            ViewParams::new(f64::INFINITY, 10.0),
        ],
        det,
    )
    .unwrap_err();
    assert!(
        matches!(e, Error::InvalidGeometry { view: Some(1), .. }),
        "{e}"
    );
    assert!(FanBeam::new(vec![ViewParams::new(0.0, -1.0)], det).is_err());
    // a source on or inside the circumscribed circle of a 10 x 10 image (radius 7.07...)
    let grid = ImageGrid::square(10).unwrap();
    let inside = FanBeam::from_degrees(&[0.0, 30.0], 7.0, det).unwrap();
    let e = inside.validate_for(&grid).unwrap_err();
    assert!(
        matches!(e, Error::InvalidGeometry { view: Some(0), .. }),
        "{e}"
    );
    assert!(tomocal::projector::MatrixFreeProjector::new(grid, inside).is_err());
    let vp = tomocal::projector::ViewProjector::new(grid, det).unwrap();
    let mut out = vec![0.0; 5];
    assert!(vp
        .forward_view(&ViewParams::new(0.0, 5.0), &vec![0.0; 100], &mut out)
        .is_err());
    assert!(vp
        .forward_view(&ViewParams::new(f64::NAN, 50.0), &vec![0.0; 100], &mut out)
        .is_err());
}

#[test]
fn param_layout_maps_blocks() {
    assert!(ParamLayout::blocks(180, 7).is_err());
    assert!(ParamLayout::blocks(180, 0).is_err());
    let l = ParamLayout::blocks(180, 4).unwrap();
    assert_eq!(l.block_size(), 45);
    assert_eq!(l.views_of(1), 45..90);
    assert_eq!(l.block_of(89), 1);
    let p = l
        .to_flat(&[0.1, 0.2, 0.3, 0.4], &[1.0, 2.0, 3.0, 4.0])
        .unwrap();
    assert_eq!(p, [0.1, 1.0, 0.2, 2.0, 0.3, 3.0, 0.4, 4.0]);
    assert_eq!(
        l.split(&p).unwrap(),
        (vec![0.1, 0.2, 0.3, 0.4], vec![1.0, 2.0, 3.0, 4.0])
    );
    let nominal = vec![ViewParams::new(0.0, 100.0); 180];
    let views = l.apply(&nominal, &p).unwrap();
    assert_eq!(views[44], ViewParams::new(0.1, 101.0));
    assert_eq!(views[45], ViewParams::new(0.2, 102.0));
    assert!(l.apply(&nominal, &p[..7]).is_err());
    let mut nan = p.clone();
    nan[2] = f64::NAN;
    assert!(matches!(
        l.apply(&nominal, &nan),
        Err(Error::NonFinite { index: 2, .. })
    ));
    assert_eq!(ParamLayout::per_view(180).unwrap().n_params(), 360);
}

#[test]
fn sizes_that_would_wrap_and_nan_distances_are_refused() {
    // the grids of the hostile-input report: nx * ny wraps to 0 or 2 in 64 bits
    for (nx, ny, h) in [
        (1usize << 32, 1usize << 32, 1e-9),
        ((1usize << 63) + 1, 2, 1.0),
        (usize::MAX, 1, 1.0),
        ((1 << 24) + 1, 1, 1.0),
    ] {
        let e = ImageGrid::new(nx, ny, h).unwrap_err();
        assert!(e.to_string().contains(&nx.to_string()), "{e}");
    }
    assert!(ImageGrid::new(1 << 24, 1 << 24, 1.0).is_ok()); // the limit itself
                                                            // a pixel size whose grid overflows, a subnormal one whose inverse overflows
    assert!(ImageGrid::new(4, 4, f64::MAX).is_err());
    assert!(ImageGrid::new(4, 4, 1e-310).is_err());
    // detectors above the ray limit, and a flat detector so wide its outer rays are parallel
    assert!(Detector::arc(1 << 40, 0.5).is_err());
    assert!(Detector::flat(1 << 40, 1.0, 10.0).is_err());
    let e = Detector::flat(4, f64::MAX, 10.0).unwrap_err();
    assert!(e.to_string().contains("largest float"), "{e}");
    let e = Detector::flat(4, 1e300, 10.0).unwrap_err();
    assert!(e.to_string().contains("pi/2"), "{e}");
    assert!(Detector::flat(3, 1e12, 1.0).is_err());
    assert!(Detector::flat(3, 1.0, 1.0).is_ok());
    // a NaN distance is not outside the circle: forward_view used to return zeros for it
    let grid = ImageGrid::square(8).unwrap();
    let vp = tomocal::projector::ViewProjector::new(grid, Detector::arc(3, 0.5).unwrap()).unwrap();
    let mut out = [0.0; 3];
    for d in [f64::NAN, f64::INFINITY, 1e300] {
        let e = vp
            .forward_view(&ViewParams::new(0.0, d), &[1.0; 64], &mut out)
            .unwrap_err();
        assert!(matches!(e, Error::InvalidGeometry { .. }), "{e}");
    }
    // an out-of-range view index and an arc detector's vector form are errors, not panics
    let scan = FanBeam::from_degrees(&[0.0], 50.0, Detector::arc(3, 0.5).unwrap()).unwrap();
    assert!(matches!(scan.rays(1), Err(Error::InvalidOption { .. })));
    assert!(scan.to_vec_views().is_err());
    assert!(
        FanFlatVec::from_params(&ViewParams::new(0.0, 50.0), &Detector::arc(3, 0.5).unwrap())
            .is_err()
    );
}

/// The half-open rule at views on the axes: a ray along `x = 0` belongs to column `nx / 2`
/// (right of the line) and a ray along `y = 0` to row `ny / 2 - 1` (above it), whichever side
/// the source is on. Oracle: the exact integral of the pixel image along the line, a column or
/// row sum of unit lengths.
#[test]
fn rays_on_the_axes_follow_the_half_open_rule_at_every_quadrant() {
    use tomocal::projector::ViewProjector;
    let n = 64;
    let grid = ImageGrid::square(n).unwrap();
    let x: Vec<f64> = (0..n * n)
        .map(|k| ((k * 7919) % 101) as f64 / 10.0)
        .collect();
    let column = |c: usize| (0..n).map(|r| x[r * n + c]).sum::<f64>();
    let row = |r: usize| (0..n).map(|c| x[r * n + c]).sum::<f64>();
    for n_rays in [91usize, 181] {
        // the default arc at N = 64 (round(sqrt 2 N) = 91 rays) and a flat detector
        for det in [
            Detector::arc(n_rays, 0.6435).unwrap(),
            Detector::flat(n_rays, 0.8, 256.0).unwrap(),
        ] {
            let vp = ViewProjector::new(grid, det).unwrap();
            let mut out = vec![0.0; n_rays];
            for (deg, want) in [
                (0.0, column(n / 2)),
                (90.0, row(n / 2 - 1)),
                (180.0, column(n / 2)),
                (270.0, row(n / 2 - 1)),
                (-90.0, row(n / 2 - 1)),
                (360.0, column(n / 2)),
            ] {
                vp.forward_view(&ViewParams::from_degrees(deg, 128.0), &x, &mut out)
                    .unwrap();
                let got = out[n_rays / 2];
                assert!(
                    (got - want).abs() < 1e-12 * want,
                    "{det:?} at {deg} deg: central ray {got}, the half-open rule gives {want}"
                );
            }
        }
    }
}
