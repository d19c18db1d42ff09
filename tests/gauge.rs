//! The gauge of the rigid fan, checked against exact line integrals: scaling every source
//! distance by `s` and turning every source angle by `alpha`, with the object scaled by `s` and
//! turned by `alpha`, multiplies every line integral by `s` exactly. So in the continuum a common
//! distance offset (with the image rescaled) and a common angle offset (with the image rotated)
//! cannot be told from the truth by the data; only the pixel grid tells them apart
//! (docs/calibration.md, "The gauge").

mod common;

use common::random_scan;
use tomocal::geometry::{FanBeam, ImageGrid, ViewParams};
use tomocal::phantom::{Ellipse, Frame, Gaussian, Phantom, Shape};

/// `phantom` scaled by `s` about the origin and turned counter-clockwise by `alpha`.
fn similar(phantom: &Phantom, s: f64, alpha: f64) -> Phantom {
    let (sin, cos) = alpha.sin_cos();
    let turn = |x: f64, y: f64| (s * (cos * x - sin * y), s * (sin * x + cos * y));
    let shapes = phantom
        .shapes()
        .iter()
        .map(|shape| match *shape {
            Shape::Ellipse(e) => {
                let (x0, y0) = turn(e.x0, e.y0);
                Shape::Ellipse(Ellipse {
                    a: s * e.a,
                    b: s * e.b,
                    x0,
                    y0,
                    angle: e.angle + alpha,
                    ..e
                })
            }
            Shape::Gaussian(g) => {
                let (x0, y0) = turn(g.x0, g.y0);
                Shape::Gaussian(Gaussian {
                    sigma: s * g.sigma,
                    x0,
                    y0,
                    ..g
                })
            }
        })
        .collect();
    Phantom::new(shapes).unwrap()
}

fn sinogram(phantom: &Phantom, scan: &FanBeam, grid: &ImageGrid) -> Vec<f64> {
    (0..scan.n_views())
        .flat_map(|v| scan.rays(v).unwrap())
        .map(|ray| phantom.line_integral(&ray, grid, Frame::ImageSquare))
        .collect()
}

#[test]
fn a_common_magnification_and_rotation_leave_the_data_unchanged() {
    let grid = ImageGrid::square(32).unwrap();
    for (seed, flat) in [(1, false), (2, true), (3, false), (4, true)] {
        let scan = random_scan(&grid, 7, 25, flat, seed);
        let phantom = Phantom::random_ellipses(6, seed).unwrap();
        let b = sinogram(&phantom, &scan, &grid);
        assert!(b.iter().any(|&v| v > 0.0), "the rays must hit the phantom");
        for (s, alpha) in [(1.04, 0.0), (0.97, 0.0), (1.0, 0.01), (1.03, -0.004)] {
            let views: Vec<ViewParams> = scan
                .views()
                .iter()
                .map(|v| ViewParams::new(v.angle + alpha, s * v.distance))
                .collect();
            let moved = scan.with_views(views).unwrap();
            let b_moved = sinogram(&similar(&phantom, s, alpha), &moved, &grid);
            let worst = b
                .iter()
                .zip(&b_moved)
                .map(|(x, y)| (s * x - y).abs())
                .fold(0.0f64, f64::max);
            let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(
                worst <= 1e-12 * scale,
                "seed {seed} s {s} alpha {alpha}: {worst}"
            );
            // and the gauge is not the identity: the unmoved phantom sees other data
            let b_other = sinogram(&phantom, &moved, &grid);
            let moved_far = b
                .iter()
                .zip(&b_other)
                .map(|(x, y)| (s * x - y).abs())
                .fold(0.0f64, f64::max);
            assert!(moved_far > 1e-3 * scale, "seed {seed} s {s} alpha {alpha}");
        }
    }
}

#[test]
fn gauge_fit_recovers_a_known_gauge_and_rejects_bad_input() {
    use tomocal::calibration::gauge_fit;
    use tomocal::Error;
    let truth: Vec<ViewParams> = (0..12)
        .map(|k| ViewParams::new(0.5 * k as f64 + 3.0, 90.0 + 2.0 * k as f64))
        .collect();
    // angles near the +-pi seam must not break the mean
    let moved: Vec<ViewParams> = truth
        .iter()
        .map(|v| ViewParams::new(v.angle - 0.02 + std::f64::consts::TAU, 0.96 * v.distance))
        .collect();
    let fit = gauge_fit(&truth, &moved).unwrap();
    assert!((fit.scale - 0.96).abs() < 1e-14, "{}", fit.scale);
    assert!((fit.rotation + 0.02).abs() < 1e-12, "{}", fit.rotation);
    assert!(fit.distance_residual.iter().all(|d| d.abs() < 1e-12));
    assert!(fit.angle_residual.iter().all(|a| a.abs() < 1e-12));
    assert!(matches!(
        gauge_fit(&truth, &moved[..11]),
        Err(Error::DimensionMismatch { found: 11, .. })
    ));
    assert!(matches!(
        gauge_fit(&[], &[]),
        Err(Error::DimensionMismatch { .. })
    ));
    let mut bad = moved.clone();
    bad[4] = ViewParams::new(f64::NAN, 1.0);
    assert!(matches!(
        gauge_fit(&truth, &bad),
        Err(Error::NonFinite { index: 8, .. })
    ));
}

#[test]
fn gauge_fit_refuses_a_reference_without_distances() {
    let zero = vec![ViewParams::new(0.0, 0.0); 3];
    let some = vec![ViewParams::new(0.0, 1.0); 3];
    assert!(matches!(
        tomocal::calibration::gauge_fit(&zero, &some),
        Err(tomocal::Error::InvalidGeometry { .. })
    ));
}
