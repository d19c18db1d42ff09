//! Fan-beam FBP against exact analytic line integrals (no inverse crime).
//!
//! Oracles: the disc's value (analytic), the supersampled (8 x 8) pixel average of the phantom, and
//! a floor: the same FBP of the same data on a grid twice as fine, box-averaged back to the test
//! grid (what the pixel-driven back-projection's point sampling costs at most shows as the gap
//! between the two). The geometry variants (short scan, irregular angles, per-view distances,
//! detector offset) are held to the regular full scan's error at the same sampling.

use std::f64::consts::PI;
use tomocal::fbp::{self, Fbp, FbpOptions, Filter, ShortScan};
use tomocal::geometry::{Detector, FanBeam, ImageGrid, ViewParams};
use tomocal::phantom::{Ellipse, Frame, Gaussian, Phantom, Shape};
use tomocal::{Error, Par};

const N: usize = 128;
const R: f64 = 256.0;

fn grid() -> ImageGrid {
    ImageGrid::square(N).unwrap()
}

/// Flat detector: 192 pixels of 2 at SDD = 2 R (spacing 1 at the isocentre, as the grid).
fn flat() -> Detector {
    Detector::flat(192, 2.0, 2.0 * R).unwrap()
}

/// Arc detector: 192 rays at 1/R rad (spacing 1 at the isocentre).
fn arc() -> Detector {
    Detector::arc(192, 191.0 / R).unwrap()
}

fn regular(n_views: usize, span_deg: f64, det: Detector) -> FanBeam {
    let step = span_deg / n_views as f64;
    let angles: Vec<f64> = (0..n_views).map(|i| 17.0 + i as f64 * step).collect();
    FanBeam::from_degrees(&angles, R, det).unwrap()
}

/// Reproducible jitter in [-1, 1).
fn jitter(i: usize, salt: u64) -> f64 {
    let mut z = (i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ salt;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

/// Angles jittered by up to 0.4 of the step and distances by up to 5 %, in shuffled order.
fn irregular(n_views: usize, span_deg: f64, det: Detector) -> FanBeam {
    let step = span_deg / n_views as f64;
    let mut views: Vec<ViewParams> = (0..n_views)
        .map(|i| {
            ViewParams::from_degrees(
                17.0 + (i as f64 + 0.4 * jitter(i, 1)) * step,
                R * (1.0 + 0.05 * jitter(i, 2)),
            )
        })
        .collect();
    // acquisition order need not be angle order
    views.swap(3, n_views / 2);
    views.swap(7, n_views - 5);
    FanBeam::new(views, det).unwrap()
}

/// A 240-degree scan with angles jittered by up to 0.4 of the step and a smooth source wobble
/// `R (1 + 0.05 sin(2 theta + 0.3))`. (Distances that jump at random from view to view, as
/// [`irregular`]'s, cost a short scan 35 % more error: its weights pair each ray with the other
/// source on its line, and a random trajectory makes those pairs inconsistent between
/// neighbouring views. A full turn needs no pairing.)
fn irregular_short(det: Detector) -> FanBeam {
    let views = irregular(240, 240.0, det)
        .views()
        .iter()
        .map(|v| ViewParams::new(v.angle, R * (1.0 + 0.05 * (2.0 * v.angle + 0.3).sin())))
        .collect();
    FanBeam::new(views, det).unwrap()
}

fn exact(scan: &FanBeam, grid: &ImageGrid, p: &Phantom) -> Vec<f64> {
    (0..scan.n_views())
        .flat_map(|v| scan.rays(v).unwrap())
        .map(|ray| p.line_integral(&ray, grid, Frame::ImageSquare))
        .collect()
}

fn disc(radius: f64, value: f64) -> Phantom {
    Phantom::new(vec![Shape::Ellipse(Ellipse {
        value,
        a: radius,
        b: radius,
        x0: 0.0,
        y0: 0.0,
        angle: 0.0,
    })])
    .unwrap()
}

fn rel_err(x: &[f64], t: &[f64]) -> f64 {
    let num: f64 = x.iter().zip(t).map(|(a, b)| (a - b).powi(2)).sum();
    let den: f64 = t.iter().map(|b| b * b).sum();
    (num / den).sqrt()
}

fn truth(p: &Phantom, grid: &ImageGrid) -> Vec<f64> {
    p.rasterize(grid, Frame::ImageSquare, 8).unwrap()
}

/// FBP of `b` on the grid twice as fine (same extent), box-averaged 2 x 2 back to `grid`.
fn fine_reference(scan: &FanBeam, grid: &ImageGrid, b: &[f64], opts: &FbpOptions) -> Vec<f64> {
    let (nx, ny) = (grid.nx(), grid.ny());
    let fine = ImageGrid::new(2 * nx, 2 * ny, grid.pixel_size() / 2.0).unwrap();
    let x = Fbp::new(scan, &fine, opts)
        .unwrap()
        .reconstruct(b, Par::rayon(0))
        .unwrap();
    let mut out = vec![0.0; nx * ny];
    for r in 0..ny {
        for c in 0..nx {
            let at = |dr: usize, dc: usize| x[(2 * r + dr) * 2 * nx + 2 * c + dc];
            out[r * nx + c] = 0.25 * (at(0, 0) + at(0, 1) + at(1, 0) + at(1, 1));
        }
    }
    out
}

fn recon(scan: &FanBeam, grid: &ImageGrid, b: &[f64], opts: &FbpOptions) -> Vec<f64> {
    Fbp::new(scan, grid, opts)
        .unwrap()
        .reconstruct(b, Par::rayon(0))
        .unwrap()
}

/// Mean and largest deviation from `value` over pixels within `radius` (grid units) of the centre.
fn interior(img: &[f64], grid: &ImageGrid, radius: f64, value: f64) -> (f64, f64) {
    let (mut sum, mut count, mut worst) = (0.0, 0usize, 0.0f64);
    for r in 0..grid.ny() {
        for c in 0..grid.nx() {
            let (x, y) = grid.pixel_centre(r, c);
            if x.hypot(y) < radius {
                let v = img[r * grid.nx() + c];
                sum += v;
                count += 1;
                worst = worst.max((v - value).abs());
            }
        }
    }
    (sum / count as f64, worst)
}

#[test]
fn uniform_disc_value_is_the_attenuation_in_grid_units() {
    // a disc of 0.02 per unit length on a grid in mm-like units (pixel 0.5): the FBP gives 0.02
    // inside, for each detector and scan type
    let g = ImageGrid::new(160, 128, 0.5).unwrap();
    let p = disc(0.8, 0.02); // radius 0.8 * 32 = 25.6
    let s = 64.0 / 128.0; // scale the scanner to the grid: R = 128
    let dets = [
        Detector::flat(192, 2.0 * s, 2.0 * R * s).unwrap(),
        Detector::arc(192, 191.0 / R).unwrap(),
    ];
    for det in dets {
        for (span, n) in [(360.0, 360), (240.0, 240)] {
            let step = span / n as f64;
            let angles: Vec<f64> = (0..n).map(|i| 5.0 + i as f64 * step).collect();
            let scan = FanBeam::from_degrees(&angles, R * s, det).unwrap();
            let b = exact(&scan, &g, &p);
            let img = recon(&scan, &g, &b, &FbpOptions::default());
            let (mean, worst) = interior(&img, &g, 0.6 * 32.0, 0.02);
            eprintln!("disc {det:?} span {span}: mean {mean} worst {worst}");
            assert!(
                (mean / 0.02 - 1.0).abs() < 0.002,
                "{det:?} {span}: mean {mean}"
            );
            assert!(worst < 0.01 * 0.02, "{det:?} {span}: worst {worst}");
        }
    }
}

struct Case {
    name: &'static str,
    scan: FanBeam,
}

fn shepp_logan_cases() -> Vec<Case> {
    vec![
        Case {
            name: "flat full",
            scan: regular(360, 360.0, flat()),
        },
        Case {
            name: "arc full",
            scan: regular(360, 360.0, arc()),
        },
        Case {
            name: "flat short",
            scan: regular(240, 240.0, flat()),
        },
        Case {
            name: "arc short",
            scan: regular(240, 240.0, arc()),
        },
        Case {
            name: "flat irregular",
            scan: irregular(360, 360.0, flat()),
        },
        Case {
            name: "arc irregular",
            scan: irregular(360, 360.0, arc()),
        },
        Case {
            name: "flat irregular short",
            scan: irregular_short(flat()),
        },
        Case {
            name: "arc irregular short",
            scan: irregular_short(arc()),
        },
        Case {
            name: "flat offset",
            scan: regular(
                360,
                360.0,
                Detector::Flat {
                    n_pixels: 200,
                    pixel_width: 2.0,
                    source_detector_distance: 2.0 * R,
                    offset: 6.6,
                },
            ),
        },
    ]
}

#[test]
fn shepp_logan_error_is_at_the_floor_for_every_geometry() {
    let g = grid();
    let p = Phantom::modified_shepp_logan();
    let t = truth(&p, &g);
    let opts = FbpOptions::default();
    let mut full_err = None;
    for case in shepp_logan_cases() {
        let b = exact(&case.scan, &g, &p);
        let x = recon(&case.scan, &g, &b, &opts);
        let err = rel_err(&x, &t);
        let floor = rel_err(&fine_reference(&case.scan, &g, &b, &opts), &t);
        let full = *full_err.get_or_insert(err);
        eprintln!(
            "{}: error {err:.4}, floor {floor:.4}, regular full scan {full:.4}",
            case.name
        );
        assert!(err <= 1.05 * floor, "{}: {err} vs floor {floor}", case.name);
        assert!(
            err <= 1.15 * full,
            "{}: {err} vs full scan {full}",
            case.name
        );
        assert!(err < 0.12, "{}: {err}", case.name);
    }
}

#[test]
fn short_scan_needs_parker_weights() {
    // the same 240-degree data without redundancy weights: the wedge's lines count twice or once
    let g = grid();
    let p = Phantom::modified_shepp_logan();
    let t = truth(&p, &g);
    let scan = regular(240, 240.0, flat());
    let b = exact(&scan, &g, &p);
    let auto = Fbp::new(&scan, &g, &FbpOptions::default()).unwrap();
    assert!(auto.is_short_scan());
    let never = FbpOptions {
        short_scan: ShortScan::Never,
        ..Default::default()
    };
    let with = rel_err(&auto.reconstruct(&b, Par::rayon(0)).unwrap(), &t);
    let without = rel_err(&recon(&scan, &g, &b, &never), &t);
    eprintln!("short scan: Parker {with:.4}, none {without:.4}");
    assert!(without > 3.0 * with, "{without} vs {with}");
    // a full turn is not a short scan, and forcing Parker weights on it changes little
    let full = regular(360, 360.0, flat());
    let fb = Fbp::new(&full, &g, &FbpOptions::default()).unwrap();
    assert!(!fb.is_short_scan());
    assert!((fb.view_weights().iter().sum::<f64>() - 2.0 * PI).abs() < 1e-12);
    let b = exact(&full, &g, &p);
    let always = FbpOptions {
        short_scan: ShortScan::Always,
        ..Default::default()
    };
    let e_full = rel_err(&fb.reconstruct(&b, Par::rayon(0)).unwrap(), &t);
    let e_always = rel_err(&recon(&full, &g, &b, &always), &t);
    eprintln!("full turn: {e_full:.4}, forced Parker {e_always:.4}");
    assert!(e_always < 1.1 * e_full);
}

/// FWHM (grid units) of the profile through the peak of `img` along its row.
fn fwhm_along_row(img: &[f64], grid: &ImageGrid) -> f64 {
    let nx = grid.nx();
    let (k, _) = img
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .unwrap();
    let (row, col) = (k / nx, k % nx);
    let line = &img[row * nx..(row + 1) * nx];
    let half = 0.5 * line[col];
    let cross = |dir: isize| {
        let mut c = col as isize;
        while line[(c + dir) as usize] > half {
            c += dir;
        }
        let (a, b) = (line[c as usize], line[(c + dir) as usize]);
        c as f64 + dir as f64 * (a - half) / (a - b)
    };
    (cross(1) - cross(-1)) * grid.pixel_size()
}

/// Bessel J0 by the trapezoid rule on its integral (exponentially accurate: periodic integrand).
fn j0(x: f64) -> f64 {
    let m = 64;
    (0..m)
        .map(|k| (x * (PI * (k as f64 + 0.5) / m as f64).sin()).cos())
        .sum::<f64>()
        / m as f64
}

/// Predicted FWHM of FBP's point response at detector spacing `d` (isocentre), by the Hankel
/// transform of its radial transfer function: the sampled filter is periodic, so the response
/// at frequency `nu` is `H(nu') / nu` with `nu'` folded into `[-nu_c, nu_c]`, `nu_c = 1 / (2 d)`,
/// and `H(nu) = |nu| W(nu / nu_c)`; times the linear interpolation's `sinc^2(nu d)` (which lets
/// the folded band through above `nu_c`: Ram-Lak is sharper than its band limit alone) and the
/// blob's Gaussian. Integrated up to `4 nu_c`, beyond which nothing changes at 1e-3.
fn predicted_fwhm(filter: Filter, d: f64, sigma: f64) -> f64 {
    let nu_c = 0.5 / d;
    let m = 4000;
    let profile = |r: f64| {
        (0..m)
            .map(|k| {
                let nu = 4.0 * nu_c * (k as f64 + 0.5) / m as f64;
                let folded = ((nu + nu_c).rem_euclid(2.0 * nu_c) - nu_c).abs();
                let h = folded * filter.window(folded / nu_c);
                let sinc = (PI * nu * d).sin() / (PI * nu * d);
                h / nu
                    * sinc
                    * sinc
                    * (-2.0 * PI * PI * sigma * sigma * nu * nu).exp()
                    * j0(2.0 * PI * nu * r)
                    * nu
            })
            .sum::<f64>()
    };
    let p0 = profile(0.0);
    let (mut lo, mut hi) = (0.0, 3.0 * d);
    for _ in 0..50 {
        let mid = 0.5 * (lo + hi);
        if profile(mid) > 0.5 * p0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    2.0 * lo
}

#[test]
fn point_spread_width_matches_the_filter() {
    // a small Gaussian (sigma 0.25 of the isocentre detector spacing 1) on a grid of pixels 1/4
    let g = ImageGrid::new(64, 64, 0.25).unwrap();
    let s = Frame::ImageSquare.scale(&g);
    let sigma = 0.25;
    let blob = Phantom::new(vec![Shape::Gaussian(Gaussian {
        value: 1.0,
        sigma: sigma / s,
        x0: 0.125 / s, // a pixel centre
        y0: 0.125 / s,
    })])
    .unwrap();
    let mut widths = Vec::new();
    for det in [flat(), arc()] {
        let scan = regular(720, 360.0, det);
        let b = exact(&scan, &g, &blob);
        for filter in [Filter::RamLak, Filter::Hann] {
            let opts = FbpOptions {
                filter,
                ..Default::default()
            };
            let w = fwhm_along_row(&recon(&scan, &g, &b, &opts), &g);
            let want = predicted_fwhm(filter, 1.0, sigma);
            eprintln!("{det:?} {filter:?}: FWHM {w:.3}, predicted {want:.3}");
            assert!((w / want - 1.0).abs() < 0.05, "{filter:?}: {w} vs {want}");
            widths.push(w);
        }
    }
    // Ram-Lak is sharper than Hann, on both detectors
    assert!(
        widths[0] < 0.85 * widths[1] && widths[2] < 0.85 * widths[3],
        "{widths:?}"
    );
}

#[test]
fn linear_in_the_data_and_zero_gives_zero() {
    let g = ImageGrid::new(40, 30, 1.5).unwrap();
    for det in [flat(), arc()] {
        for span in [360.0, 250.0] {
            let scan = irregular(90, span, det);
            let fbp = Fbp::new(
                &scan,
                &g,
                &FbpOptions {
                    filter: Filter::Hamming,
                    cutoff: 0.8,
                    ..Default::default()
                },
            )
            .unwrap();
            let n = scan.data_len();
            let a: Vec<f64> = (0..n).map(|k| jitter(k, 5)).collect();
            let b: Vec<f64> = (0..n).map(|k| jitter(k, 6)).collect();
            let ab: Vec<f64> = a.iter().zip(&b).map(|(x, y)| 2.0 * x - 3.0 * y).collect();
            let (xa, xb) = (
                fbp.reconstruct(&a, Par::Seq).unwrap(),
                fbp.reconstruct(&b, Par::Seq).unwrap(),
            );
            let xab = fbp.reconstruct(&ab, Par::Seq).unwrap();
            let scale = xab.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(scale > 0.0);
            for k in 0..g.len() {
                assert!(
                    (xab[k] - (2.0 * xa[k] - 3.0 * xb[k])).abs() < 1e-12 * scale,
                    "pixel {k}"
                );
            }
            let zero = fbp.reconstruct(&vec![0.0; n], Par::rayon(0)).unwrap();
            assert!(zero.iter().all(|&v| v == 0.0));
        }
    }
}

#[test]
fn sequential_and_parallel_are_bit_identical() {
    let g = ImageGrid::new(70, 50, 1.0).unwrap();
    let p = Phantom::modified_shepp_logan();
    for det in [flat(), arc()] {
        for span in [360.0, 230.0] {
            // an odd number of views: the last filter pair has one row
            let scan = irregular(121, span, det);
            let b = exact(&scan, &g, &p);
            let fbp = Fbp::new(&scan, &g, &FbpOptions::default()).unwrap();
            let seq = fbp.reconstruct(&b, Par::Seq).unwrap();
            let par = fbp.reconstruct(&b, Par::rayon(2)).unwrap();
            assert!(seq.iter().any(|&v| v != 0.0));
            assert!(seq
                .iter()
                .zip(&par)
                .all(|(a, b)| a.to_bits() == b.to_bits()));
            // the one-call form is the same computation
            let one = fbp::reconstruct(&scan, &g, &b, &FbpOptions::default()).unwrap();
            assert!(seq
                .iter()
                .zip(&one)
                .all(|(a, b)| a.to_bits() == b.to_bits()));
        }
    }
}

#[test]
fn bad_inputs_are_errors_naming_the_value() {
    let g = grid();
    let scan = regular(36, 360.0, flat());
    let fbp = Fbp::new(&scan, &g, &FbpOptions::default()).unwrap();
    let n = scan.data_len();
    // wrong length
    let e = fbp.reconstruct(&vec![0.0; n - 1], Par::Seq).unwrap_err();
    assert!(
        matches!(e, Error::DimensionMismatch { expected, found, .. } if expected == n && found == n - 1)
    );
    let mut out = vec![0.0; 5];
    assert!(matches!(
        fbp.reconstruct_into(&vec![0.0; n], &mut out, Par::Seq),
        Err(Error::DimensionMismatch { found: 5, .. })
    ));
    // NaN and infinity
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut b = vec![0.0; n];
        b[77] = bad;
        let e = fbp.reconstruct(&b, Par::rayon(0)).unwrap_err();
        assert!(matches!(e, Error::NonFinite { index: 77, .. }), "{e}");
        assert!(e.to_string().contains("sinogram"));
    }
    // cutoff outside (0, 1]
    for c in [0.0, -0.5, 1.0 + 1e-12, f64::NAN, f64::INFINITY] {
        let e = Fbp::new(
            &scan,
            &g,
            &FbpOptions {
                cutoff: c,
                ..Default::default()
            },
        )
        .unwrap_err();
        assert!(
            matches!(
                e,
                Error::InvalidOption {
                    option: "cutoff",
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains(&c.to_string()), "{e}");
    }
    assert!(Fbp::new(
        &scan,
        &g,
        &FbpOptions {
            cutoff: 1e-3,
            ..Default::default()
        }
    )
    .is_ok());
    // a source inside the image's circumscribed circle (radius 90.5)
    let near = FanBeam::new(
        vec![ViewParams::new(0.0, R), ViewParams::new(1.0, 80.0)],
        flat(),
    )
    .unwrap();
    let e = Fbp::new(&near, &g, &FbpOptions::default()).unwrap_err();
    assert!(
        matches!(e, Error::InvalidGeometry { view: Some(1), .. }),
        "{e}"
    );
    assert!(e.to_string().contains("80"));
    // one view, one ray
    let one = FanBeam::from_degrees(&[0.0], R, flat()).unwrap();
    assert!(Fbp::new(&one, &g, &FbpOptions::default())
        .unwrap_err()
        .to_string()
        .contains("1"));
    let one_ray = FanBeam::from_degrees(&[0.0, 90.0], R, Detector::arc(1, 0.5).unwrap()).unwrap();
    let e = Fbp::new(&one_ray, &g, &FbpOptions::default()).unwrap_err();
    assert!(
        matches!(e, Error::InvalidGeometry { .. }) && e.to_string().contains("rays"),
        "{e}"
    );
}

#[test]
fn measured_htc_scan_matches_the_reference_reconstruction() {
    // the real HTC 2022 'ta' scan (360 x 280, flat detector): FBP against ASTRA's CGLS image
    use tomocal::data::MeasuredScan;
    let scan = MeasuredScan::load("tests/data/htc2022/ta", "sinogram_small.npy").unwrap();
    let reference =
        tomocal::io::read_npy("tests/data/htc2022/ta/reference_cgls_small_256.npy").unwrap();
    let g = scan.grid;
    assert_eq!(reference.data.len(), g.len());
    let opts = FbpOptions {
        filter: Filter::Hann,
        ..Default::default()
    };
    let x = fbp::reconstruct(&scan.geometry, &g, &scan.sinogram, &opts).unwrap();
    let err = rel_err(&x, &reference.data);
    // acrylic: about 0.02-0.03 / mm at 45 kV; the disc's centre
    let mid = x[(g.ny() / 2) * g.nx() + g.nx() / 2 - 20];
    eprintln!("HTC: FBP vs CGLS {err:.4}, value near the centre {mid:.5}");
    assert!(err < 0.2, "{err}");
}

/// Writes the data of the ASTRA comparison (`benches/peers/astra_fbp.py`) to the folder named by
/// `TOMOCAL_FBP_PEER_DIR`: the full-HTC-size flat geometry (720 views at 0.5 degrees, 560 pixels
/// of 0.2 mm, SOD 410.66, SDD 553.74; grid 512 x 512 of 0.148322 mm), exact line integrals of the
/// modified Shepp-Logan in it (`fan.npy`), the same phantom's exact parallel-beam line integrals
/// in ASTRA's `parallel` convention (`parallel.npy`: 720 angles over 180 degrees, 560 bins at the
/// fan's isocentre spacing), the 8 x 8-supersampled truth (`truth.npy`), tomocal's FBP with each
/// filter (`tomocal_<filter>.npy`) and the geometry numbers (`meta.npy`).
///
/// `TOMOCAL_FBP_PEER_DIR=/tmp/fbp_peer cargo test --release --test fbp -- --ignored write_peer_data`
#[test]
#[ignore = "writes the ASTRA comparison's data; run by hand"]
fn write_peer_data() {
    use tomocal::geometry::Ray;
    use tomocal::io::write_npy;
    let Some(dir) = std::env::var_os("TOMOCAL_FBP_PEER_DIR") else {
        eprintln!("set TOMOCAL_FBP_PEER_DIR");
        return;
    };
    let dir = std::path::PathBuf::from(dir);
    std::fs::create_dir_all(&dir).unwrap();
    let (sod, sdd, w, n_det, n_views, h, n) = (410.66, 553.74, 0.2, 560, 720, 0.148322, 512);
    let g = ImageGrid::new(n, n, h).unwrap();
    let angles: Vec<f64> = (0..n_views).map(|i| 180.0 + 0.5 * i as f64).collect();
    let scan = FanBeam::from_degrees(&angles, sod, Detector::flat(n_det, w, sdd).unwrap()).unwrap();
    let p = Phantom::modified_shepp_logan();
    let b = exact(&scan, &g, &p);
    write_npy(dir.join("fan.npy"), &[n_views, n_det], &b).unwrap();
    let t = truth(&p, &g);
    write_npy(dir.join("truth.npy"), &[n, n], &t).unwrap();
    // ASTRA parallel: angle a, ray direction (sin a, -cos a), bin j at s_j (cos a, sin a)
    let ds = w * sod / sdd;
    let mut par = Vec::with_capacity(n_views * n_det);
    for k in 0..n_views {
        let a = PI * k as f64 / n_views as f64;
        let (sa, ca) = a.sin_cos();
        for j in 0..n_det {
            let s = (j as f64 - 0.5 * (n_det - 1) as f64) * ds;
            let ray = Ray {
                origin: [s * ca - 1000.0 * sa, s * sa + 1000.0 * ca],
                direction: [sa, -ca],
            };
            par.push(p.line_integral(&ray, &g, Frame::ImageSquare));
        }
    }
    write_npy(dir.join("parallel.npy"), &[n_views, n_det], &par).unwrap();
    for (name, filter) in [("ram-lak", Filter::RamLak), ("hann", Filter::Hann)] {
        let opts = FbpOptions {
            filter,
            ..Default::default()
        };
        let x = recon(&scan, &g, &b, &opts);
        eprintln!("tomocal {name}: relative error {:.5}", rel_err(&x, &t));
        write_npy(dir.join(format!("tomocal_{name}.npy")), &[n, n], &x).unwrap();
    }
    let meta = [
        sod,
        sdd,
        w,
        n_det as f64,
        n_views as f64,
        h,
        n as f64,
        ds,
        180.0,
        0.5,
    ];
    write_npy(dir.join("meta.npy"), &[meta.len()], &meta).unwrap();
}
