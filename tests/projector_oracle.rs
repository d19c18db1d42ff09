//! The projector against independent oracles: chord lengths, hand-computed single-pixel weights,
//! analytic line integrals of the Shepp-Logan phantom, and a rotation symmetry.

mod common;

use common::{random_scan, random_vec, rel_diff};
use tomocal::geometry::{Detector, FanBeam, ImageGrid, Ray, ViewParams};
use tomocal::phantom::{Frame, Phantom};
use tomocal::projector::{ray_weights, Kernel, MatrixFreeProjector, ViewProjector};
use tomocal::{LinearOperator, Par};

/// Chord of an infinite line through the rectangle `[-w/2, w/2] x [-h/2, h/2]`, from the points
/// where it crosses the four edges (an independent construction from the kernel's slab method).
fn chord(w: f64, h: f64, ray: &Ray) -> f64 {
    let (o, d) = (ray.origin, ray.direction);
    let mut pts: Vec<[f64; 2]> = Vec::new();
    for &x in &[-w / 2.0, w / 2.0] {
        if d[0] != 0.0 {
            let t = (x - o[0]) / d[0];
            let y = o[1] + t * d[1];
            if y.abs() <= h / 2.0 {
                pts.push([x, y]);
            }
        }
    }
    for &y in &[-h / 2.0, h / 2.0] {
        if d[1] != 0.0 {
            let t = (y - o[1]) / d[1];
            let x = o[0] + t * d[0];
            if x.abs() <= w / 2.0 {
                pts.push([x, y]);
            }
        }
    }
    let mut best = 0.0f64;
    for a in &pts {
        for b in &pts {
            best = best.max((a[0] - b[0]).hypot(a[1] - b[1]));
        }
    }
    best
}

#[test]
fn uniform_image_gives_chord_lengths() {
    for (k, &(nx, ny, h)) in [(7, 7, 1.0), (16, 9, 0.5), (5, 12, 2.0), (64, 64, 1.0)]
        .iter()
        .enumerate()
    {
        let grid = ImageGrid::new(nx, ny, h).unwrap();
        for flat in [false, true] {
            let scan = random_scan(&grid, 8, 33, flat, 100 + k as u64);
            let a = MatrixFreeProjector::new(grid, scan.clone()).unwrap();
            let mut y = vec![0.0; a.nrows()];
            a.apply(&vec![1.0; grid.len()], &mut y, Par::Seq);
            for v in 0..scan.n_views() {
                for (j, ray) in scan.rays(v).unwrap().iter().enumerate() {
                    let c = chord(grid.width(), grid.height(), ray);
                    let got = y[v * scan.n_rays() + j];
                    assert!(
                        (got - c).abs() <= 1e-10 * grid.width(),
                        "grid {nx}x{ny}, view {v}, ray {j}: {got} vs chord {c}"
                    );
                }
            }
        }
    }
}

/// The weight of the centre pixel of a 3 x 3 unit grid (pixel 4) along a line.
fn centre_weight(origin: [f64; 2], dir: [f64; 2]) -> f64 {
    let grid = ImageGrid::square(3).unwrap();
    ray_weights(
        &grid,
        &Ray {
            origin,
            direction: dir,
        },
    )
    .unwrap()
    .iter()
    .filter(|p| p.0 == 4)
    .map(|p| p.1)
    .sum()
}

#[test]
fn single_pixel_hand_computed_lengths() {
    // The centre pixel covers [-0.5, 0.5]^2.
    // horizontal at y = 0.2: length 1
    assert!((centre_weight([-9.0, 0.2], [1.0, 0.0]) - 1.0).abs() < 1e-15);
    // vertical at x = -0.3, going down: length 1
    assert!((centre_weight([-0.3, 9.0], [0.0, -1.0]) - 1.0).abs() < 1e-15);
    // y = 0.5 x + 0.1 enters at x = -0.5 (y = -0.15), leaves at x = 0.5 (y = 0.35): sqrt(1.25)
    let n = 1.25f64.sqrt();
    assert!((centre_weight([-5.0, -2.4], [1.0 / n, 0.5 / n]) - 1.25f64.sqrt()).abs() < 1e-14);
    // y = 2x clips the top and bottom edges at x = +-0.25: length sqrt(0.25 + 1) = sqrt(1.25)
    let n = 5f64.sqrt();
    assert!((centre_weight([-2.0, -4.0], [1.0 / n, 2.0 / n]) - 1.25f64.sqrt()).abs() < 1e-14);
    // the diagonal through two opposite corners: sqrt(2)
    let s = 0.5f64.sqrt();
    assert!((centre_weight([-3.0, -3.0], [s, s]) - 2f64.sqrt()).abs() < 1e-14);
    // a line that only touches the corner (0.5, 0.5): y = -x + 1 gives 0 for the centre pixel
    assert_eq!(centre_weight([-3.0, 4.0], [s, -s]), 0.0);
    // a corner-cutting line y = -x + 0.8: from (0.3, 0.5) to (0.5, 0.3), length 0.2 sqrt(2)
    assert!((centre_weight([-3.0, 3.8], [s, -s]) - 0.2 * 2f64.sqrt()).abs() < 1e-14);
    // on the grid line x = 0.5 (between the centre and right columns): half-open rule gives the
    // right column, so the centre pixel gets nothing; on x = -0.5 it gets the full length
    assert_eq!(centre_weight([0.5, 9.0], [0.0, -1.0]), 0.0);
    assert!((centre_weight([-0.5, 9.0], [0.0, -1.0]) - 1.0).abs() < 1e-15);
}

#[test]
fn operator_rows_are_the_listed_rays() {
    let grid = ImageGrid::new(9, 6, 0.7).unwrap();
    let scan = random_scan(&grid, 3, 7, false, 5);
    let a = MatrixFreeProjector::new(grid, scan.clone()).unwrap();
    let x = random_vec(grid.len(), 9);
    let mut y = vec![0.0; a.nrows()];
    a.apply(&x, &mut y, Par::Seq);
    for v in 0..3 {
        for (j, ray) in scan.rays(v).unwrap().iter().enumerate() {
            let s: f64 = ray_weights(&grid, ray)
                .unwrap()
                .iter()
                .map(|&(p, l)| x[p] * l)
                .sum();
            assert!((s - y[v * 7 + j]).abs() < 1e-12);
        }
    }
}

/// Relative RMS error of the projection of the rasterized Shepp-Logan phantom against its exact
/// line integrals, at size `n` (unit pixels, phantom filling the image square, 12 views).
fn shepp_logan_projection_error(n: usize) -> f64 {
    shepp_logan_projection_error_with(n, Kernel::LineIntersection)
}

fn shepp_logan_projection_error_with(n: usize, kernel: Kernel) -> f64 {
    let grid = ImageGrid::square(n).unwrap();
    let angles: Vec<f64> = (0..12).map(|k| 7.0 + 30.0 * k as f64).collect();
    let p = (2f64.sqrt() * n as f64).round() as usize;
    let fan = 2.0 * (1.0f64 / 3.0).atan();
    let scan =
        FanBeam::from_degrees(&angles, 2.0 * n as f64, Detector::arc(p, fan).unwrap()).unwrap();
    let phantom = Phantom::modified_shepp_logan();
    let x = phantom.rasterize(&grid, Frame::ImageSquare, 1).unwrap();
    let a = MatrixFreeProjector::new(grid, scan.clone())
        .unwrap()
        .with_kernel(kernel);
    let mut y = vec![0.0; a.nrows()];
    a.apply(&x, &mut y, Par::rayon(0));
    let exact: Vec<f64> = (0..scan.n_views())
        .flat_map(|v| scan.rays(v).unwrap())
        .map(|r| phantom.line_integral(&r, &grid, Frame::ImageSquare))
        .collect();
    let num: f64 = y.iter().zip(&exact).map(|(a, b)| (a - b).powi(2)).sum();
    let den: f64 = exact.iter().map(|b| b * b).sum();
    (num / den).sqrt()
}

#[test]
fn shepp_logan_projection_converges_to_line_integrals() {
    let e: Vec<f64> = [64, 128, 256]
        .iter()
        .map(|&n| shepp_logan_projection_error(n))
        .collect();
    let rates: Vec<f64> = e.windows(2).map(|w| (w[0] / w[1]).log2()).collect();
    println!("relative RMS errors at N = 64, 128, 256: {e:?}; observed orders {rates:?}");
    // Point-sampled piecewise-constant images converge at about first order in the pixel size.
    assert!(e[0] < 0.1 && e[2] < 0.03, "{e:?}");
    for r in &rates {
        assert!(*r > 0.7, "convergence order {r} too low: {e:?}");
    }
}

#[test]
fn joseph_projection_converges_to_line_integrals() {
    let e: Vec<f64> = [64, 128, 256]
        .iter()
        .map(|&n| shepp_logan_projection_error_with(n, Kernel::Joseph))
        .collect();
    let line: Vec<f64> = [64, 256]
        .iter()
        .map(|&n| shepp_logan_projection_error(n))
        .collect();
    println!(
        "Joseph: relative RMS errors at N = 64, 128, 256: {e:?}; line kernel at 64, 256: {line:?}"
    );
    assert!(e[0] < 0.1 && e[2] < 0.03, "{e:?}");
    assert!(e[0] / e[2] > 2.0, "no convergence: {e:?}");
    // within a factor 2 of the line-intersection model's error at the same size
    assert!(
        e[0] < 2.0 * line[0] && e[2] < 2.0 * line[1],
        "{e:?} vs {line:?}"
    );
}

/// Joseph's exact view Jacobian against central differences of its projection, on generic views
/// (the kernel is differentiable away from pixel centres and 45-degree rays; a random image and
/// views make those measure-zero).
#[test]
fn joseph_view_jacobian_matches_central_differences() {
    let grid = ImageGrid::new(24, 19, 0.8).unwrap();
    let vp = ViewProjector::new(grid, Detector::flat(31, 0.9, 60.0).unwrap())
        .unwrap()
        .with_kernel(Kernel::Joseph);
    let x = random_vec(grid.len(), 5);
    let n = vp.n_rays();
    let (mut worst, mut checked) = (0.0f64, 0);
    for k in 0..12 {
        let v = ViewParams::new(0.37 + 0.53 * k as f64, 31.0 + 0.7 * k as f64);
        let (mut dt, mut dr) = (vec![0.0; n], vec![0.0; n]);
        vp.view_jacobian(&v, &x, &mut dt, &mut dr).unwrap();
        let h = 1e-7;
        let fd = |dv: ViewParams| {
            let (mut p, mut m) = (vec![0.0; n], vec![0.0; n]);
            vp.forward_view(
                &ViewParams::new(v.angle + dv.angle, v.distance + dv.distance),
                &x,
                &mut p,
            )
            .unwrap();
            vp.forward_view(
                &ViewParams::new(v.angle - dv.angle, v.distance - dv.distance),
                &x,
                &mut m,
            )
            .unwrap();
            p.iter()
                .zip(&m)
                .map(|(a, b)| (a - b) / (2.0 * h))
                .collect::<Vec<f64>>()
        };
        let (ft, fr) = (fd(ViewParams::new(h, 0.0)), fd(ViewParams::new(0.0, h)));
        for ray in vp
            .rays(&v)
            .iter()
            .enumerate()
            .filter(|(_, r)| (r.direction[0].abs() - r.direction[1].abs()).abs() > 0.02)
        {
            let j = ray.0;
            let scale = 1.0 + ft[j].abs() + fr[j].abs();
            worst = worst
                .max((dt[j] - ft[j]).abs() / scale)
                .max((dr[j] - fr[j]).abs() / scale);
            checked += 1;
        }
    }
    assert!(checked > 300, "{checked}");
    assert!(worst < 1e-6, "worst relative difference {worst}");
}

/// The vector projector's six row derivatives with Joseph's kernel against central differences
/// of its projection (the source and the detector centre moved along x and y, the detector axis
/// stretched).
#[test]
fn joseph_row_gradients_match_central_differences() {
    use tomocal::geometry::VecScan;
    use tomocal::projector::VecProjector;
    let grid = ImageGrid::new(20, 17, 0.9).unwrap();
    let x = random_vec(grid.len(), 8);
    let mut worst = 0.0f64;
    for k in 0..8 {
        let scan = FanBeam::from_degrees(
            &[13.0 + 41.0 * k as f64],
            29.0 + k as f64,
            Detector::flat(23, 1.1, 55.0).unwrap(),
        )
        .unwrap();
        let vs = VecScan::from_fan_beam(&scan).unwrap();
        let a = VecProjector::new(grid, vs.clone())
            .unwrap()
            .with_kernel(Kernel::Joseph);
        let row = vs.rows()[0];
        let mut g = vec![[0.0; 6]; 23];
        a.row_gradients(&row, &x, &mut g).unwrap();
        let h = 1e-7;
        for c in 0..6 {
            let project = |d: f64| {
                let mut v = row.to_array();
                v[c] += d;
                let mut y = vec![0.0; 23];
                a.forward_row(&tomocal::geometry::FanFlatVec::from_array(v), &x, &mut y)
                    .unwrap();
                y
            };
            let (p, m) = (project(h), project(-h));
            for (j, ray) in a.scan().view_rays(0).iter().enumerate() {
                if (ray.direction[0].abs() - ray.direction[1].abs()).abs() < 0.02 {
                    continue; // the sampling axis flips at 45 degrees
                }
                let fd = (p[j] - m[j]) / (2.0 * h);
                worst = worst.max((g[j][c] - fd).abs() / (1.0 + fd.abs()));
            }
        }
    }
    assert!(worst < 1e-6, "worst relative difference {worst}");
}

#[test]
fn rotating_the_source_by_90_degrees_equals_rotating_the_image() {
    let n = 20;
    let grid = ImageGrid::square(n).unwrap();
    let x = random_vec(n * n, 3);
    // rotate the image counter-clockwise by 90 degrees: (row, col) -> (n - 1 - col, row)
    let mut xr = vec![0.0; n * n];
    for row in 0..n {
        for col in 0..n {
            xr[(n - 1 - col) * n + row] = x[row * n + col];
        }
    }
    for detector in [
        Detector::arc(29, 0.7).unwrap(),
        Detector::Flat {
            n_pixels: 29,
            pixel_width: 1.3,
            source_detector_distance: 80.0,
            offset: 0.37,
        },
    ] {
        let scan = FanBeam::new(vec![ViewParams::from_degrees(10.0, 45.0)], detector).unwrap();
        let scan90 = FanBeam::new(vec![ViewParams::from_degrees(100.0, 45.0)], detector).unwrap();
        let (mut y, mut y90) = (vec![0.0; 29], vec![0.0; 29]);
        MatrixFreeProjector::new(grid, scan)
            .unwrap()
            .apply(&x, &mut y, Par::Seq);
        MatrixFreeProjector::new(grid, scan90)
            .unwrap()
            .apply(&xr, &mut y90, Par::Seq);
        assert!(rel_diff(&y, &y90) < 1e-12, "{y:?} vs {y90:?}");
    }
}
