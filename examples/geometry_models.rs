//! Geometry models calibrated on data the projector did not make.
//!
//! ```text
//! cargo run --release --example geometry_models -- shift 20    # global detector shift (COR), 20 seeds
//! cargo run --release --example geometry_models -- tilt 20     # global shift + in-plane tilt
//! cargo run --release --example geometry_models -- motion 3    # per-view rigid motion
//! cargo run --release --example geometry_models -- motion-translation 3   # per-view translations only
//! cargo run --release --example geometry_models -- tilt 3 --same-grid   # data from the pixel image (inverse crime)
//! cargo run --release --example geometry_models -- tilt 3 --fine 2      # reconstruct on a 2x finer grid
//! cargo run --release --example geometry_models -- tilt 3 --fista       # image step FISTA, x >= 0
//! cargo run --release --example geometry_models -- tilt 3 --kernel joseph   # Joseph's kernel
//! cargo run --release --example geometry_models -- motion 1 --from-truth    # started at the truth
//! (and `--records R` for longer runs, `--history` for each record on stderr)
//! cargo run --release --example geometry_models -- ranking     # why geometries are ranked at a fixed effort
//! cargo run --release --example geometry_models -- bound motion 64 0   # Cramer-Rao bounds, image known and unknown
//! cargo run --release --example geometry_models -- htc         # HTC 2022 scan, stated offset hidden
//!                                                               # (writes out/geometry_models/htc_side_by_side.png)
//! ```
//!
//! Synthetic families: the modified Shepp-Logan phantom (scaled 0.9, turned 0.3 rad), data = its
//! exact line integrals along the true rays (`Phantom::line_integral`, not the pixel projector),
//! 1% Gaussian noise; 128^2 grid, 180 views over 360 degrees, flat detector of 200 pixels of
//! width 2 at magnification 2 (source 256 pixels from the centre). The floor is the image
//! solve at the true geometry. The HTC row uses the measured scan shipped in tests/data.

use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use std::time::Instant;
use tomocal::bcd::{calibrate_model, ModelOptions, ModelProblem};
use tomocal::data::{MeasuredScan, Reduction};
use tomocal::geometry::{Detector, FanBeam, ImageGrid, VecScan};
use tomocal::linear::{
    Cgls, CglsOptions, Fista, FistaOptions, HybridLsqr, LinearMethod, LinearProblem, LinearSolver,
};
use tomocal::linop::norm2;
use tomocal::model::{DetectorShift, DetectorTilt, GeometryModel, RigidMotion, Sharing};
use tomocal::phantom::{Frame, Phantom};
use tomocal::projector::{Kernel, VecProjector};
use tomocal::Bounds;
use tomocal::{LinearOperator, Par};

mod common;

fn main() {
    common::report(run());
}

fn run() -> tomocal::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let which = args.get(1).map(|s| s.as_str()).unwrap_or("shift");
    let seeds: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(3);
    let same_grid = args.iter().any(|a| a == "--same-grid");
    // `--from-truth`: start at the true parameters (does the run stay there?)
    let from_truth = args.iter().any(|a| a == "--from-truth");
    if which == "htc" {
        return htc();
    }
    if which == "ranking" {
        return ranking();
    }
    if which == "bound" {
        return bounds(&args[2..]);
    }
    let n = 128;
    // `--fine K`: reconstruct on a K times finer grid (pixel 1/K; K may be fractional, the side
    // rounded up)
    let fine: f64 = args
        .iter()
        .position(|a| a == "--fine")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(1.0);
    let side = (fine * n as f64 - 1e-9).ceil() as usize;
    let grid = ImageGrid::new(side, side, 1.0 / fine)?;
    // `--records R`: the records of each run (default: ModelOptions' default)
    let records: usize = args
        .iter()
        .position(|a| a == "--records")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(ModelOptions::default().records);
    // `--fista`: the image step is FISTA with x >= 0 (100 iterations) instead of hybrid LSQR
    let image_step = if args.iter().any(|a| a == "--fista") {
        LinearMethod::Fista(Fista::new(FistaOptions::default())?)
    } else {
        LinearMethod::default()
    };
    // `--kernel joseph`: the projectors sample the image with Joseph's kernel
    let kernel = match args
        .iter()
        .position(|a| a == "--kernel")
        .and_then(|i| args.get(i + 1))
    {
        None => Kernel::LineIntersection,
        Some(k) if k == "line" => Kernel::LineIntersection,
        Some(k) if k == "joseph" => Kernel::Joseph,
        Some(k) => {
            return Err(tomocal::Error::InvalidOption {
                option: "--kernel",
                value: k.clone(),
                expected: "line or joseph",
            })
        }
    };
    let angles: Vec<f64> = (0..180).map(|i| 2.0 * i as f64).collect();
    let r = 2.0 * n as f64;
    let scan = FanBeam::from_degrees(&angles, r, Detector::flat(200, 2.0, 2.0 * r)?)?;
    let nominal = VecScan::from_fan_beam(&scan)?;
    let phantom = Phantom::modified_shepp_logan().moved(0.9, 0.3)?;
    let x_true = phantom.rasterize(&grid, Frame::ImageSquare, 4)?;
    println!("| seed | parameter errors | bound (image known) | misfit (truth) | image / floor | records | seconds |");
    println!("|---|---|---|---|---|---|---|");
    for seed in 0..seeds {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let (model, p_true, half) = family(which, &nominal, &mut rng)?;
        let truth = model.scan(&p_true)?;
        let mut b: Vec<f64> = if same_grid {
            // the inverse crime, for comparison: the projector's own data of the pixel image
            let a = VecProjector::new(grid, truth)?;
            let mut y = vec![0.0; a.nrows()];
            a.apply(&x_true, &mut y, Par::Seq);
            y
        } else {
            (0..truth.n_views())
                .flat_map(|i| {
                    truth
                        .view_rays(i)
                        .into_iter()
                        .map(|ray| phantom.line_integral(&ray, &grid, Frame::ImageSquare))
                        .collect::<Vec<_>>()
                })
                .collect()
        };
        let e: Vec<f64> = (0..b.len())
            .map(|_| rng.sample::<f64, _>(StandardNormal))
            .collect();
        let k = 0.01 * norm2(&b) / norm2(&e);
        b.iter_mut().zip(&e).for_each(|(v, w)| *v += k * w);
        let t = Instant::now();
        let problem = ModelProblem {
            grid,
            model: &model,
            b: &b,
            bounds: Bounds::around(&vec![0.0; model.n_params()], &half)?,
            p0: from_truth.then(|| p_true.clone()),
        };
        let options = ModelOptions {
            records,
            kernel,
            ..Default::default()
        };
        let res = calibrate_model(&image_step, &problem, &options)?;
        let secs = t.elapsed().as_secs_f64();
        if args.iter().any(|a| a == "--history") {
            for h in &res.history {
                eprintln!(
                    "record {}: misfit {:.5}, judged {:.5}, best {}, LM iterations {}",
                    h.record, h.misfit, h.judged, h.kept, h.lm_iterations
                );
            }
        }
        let at_truth = ModelProblem {
            bounds: Bounds::around(&p_true, &vec![0.0; model.n_params()])?,
            p0: Some(p_true.clone()),
            ..problem.clone()
        };
        let floor = calibrate_model(
            &image_step,
            &at_truth,
            &ModelOptions {
                records: 1,
                kernel,
                ..Default::default()
            },
        )?;
        let err = |x: &[f64]| {
            let d: Vec<f64> = x.iter().zip(&x_true).map(|(a, b)| a - b).collect();
            norm2(&d) / norm2(&x_true)
        };
        let d: Vec<f64> = res.p.iter().zip(&p_true).map(|(a, b)| a - b).collect();
        let errors = match which {
            "shift" => format!("shift {:+.4} px", d[0]),
            "tilt" => format!("shift {:+.4} px, tilt {:+.4} deg", d[0], d[1].to_degrees()),
            _ => {
                // also with the common motion removed: a common rigid motion of the object is
                // the image's own position (the gauge)
                let mean = |k: usize| (0..180).map(|i| d[3 * i + k]).sum::<f64>() / 180.0;
                let rms = |k: usize, m: f64| {
                    ((0..180).map(|i| (d[3 * i + k] - m).powi(2)).sum::<f64>() / 180.0).sqrt()
                };
                // the translation error along each view's central ray and across it
                let (mut along, mut across) = (0.0, 0.0);
                for (i, row) in nominal.rows().iter().enumerate() {
                    let c = [
                        row.detector_centre[0] - row.source[0],
                        row.detector_centre[1] - row.source[1],
                    ];
                    let l = c[0].hypot(c[1]);
                    let (a, b) = (d[3 * i], d[3 * i + 1]);
                    along += ((a * c[0] + b * c[1]) / l).powi(2);
                    across += ((b * c[0] - a * c[1]) / l).powi(2);
                }
                format!(
                    "rms tx {:.3} px, ty {:.3} px, phi {:.3} deg (common part removed: {:.3}, \
                     {:.3} px, {:.3} deg; along / across the central ray {:.3} / {:.3} px)",
                    rms(0, 0.0),
                    rms(1, 0.0),
                    rms(2, 0.0).to_degrees(),
                    rms(0, mean(0)),
                    rms(1, mean(1)),
                    rms(2, mean(2)).to_degrees(),
                    (along / 180.0).sqrt(),
                    (across / 180.0).sqrt()
                )
            }
        };
        let bound = cramer_rao(&model, &grid, &p_true, &x_true, k)?;
        let bound = match which {
            "shift" => format!("{:.4} px", bound[0]),
            "tilt" => format!("{:.4} px, {:.4} deg", bound[0], bound[1].to_degrees()),
            _ => {
                let rms = |k: usize| {
                    ((0..180).map(|i| bound[3 * i + k].powi(2)).sum::<f64>() / 180.0).sqrt()
                };
                format!(
                    "{:.3}, {:.3} px, {:.3} deg",
                    rms(0),
                    rms(1),
                    rms(2).to_degrees()
                )
            }
        };
        println!(
            "| {seed} | {errors} | {bound} | {:.5} ({:.5}) | {:.4} | {} | {secs:.1} |",
            res.misfit,
            floor.misfit,
            err(&res.x) / err(&floor.x),
            res.history.len()
        );
    }
    Ok(())
}

/// The Cramer-Rao bound of each parameter with the image known (the true image on the grid)
/// and Gaussian noise of standard deviation `sigma` per datum: `sigma sqrt(diag((J^T J)^-1))`.
/// Any estimator that also has to find the image does no better on average.
fn cramer_rao(
    model: &GeometryModel,
    grid: &ImageGrid,
    p: &[f64],
    x: &[f64],
    sigma: f64,
) -> tomocal::Result<Vec<f64>> {
    let n = model.n_params();
    let mut h = faer::Mat::<f64>::zeros(n, n);
    for view in 0..model.nominal().n_views() {
        let jac = model.view_jacobian(grid, view, p, x)?;
        for (a, &i) in jac.params.iter().enumerate() {
            for (b, &j) in jac.params.iter().enumerate() {
                h[(i, j)] += jac
                    .values
                    .col(a)
                    .iter()
                    .zip(jac.values.col(b).iter())
                    .map(|(u, v)| u * v)
                    .sum::<f64>();
            }
        }
    }
    // the gauge of a per-view motion (its mean) has no information: a tiny ridge keeps the
    // factorization defined and leaves the other directions as they are
    let scale = (0..n).map(|i| h[(i, i)]).fold(0.0f64, f64::max);
    (0..n).for_each(|i| h[(i, i)] += 1e-9 * scale);
    let inv = spd_solve(&h, faer::Mat::identity(n, n), "Fisher information")?;
    Ok((0..n).map(|i| sigma * inv[(i, i)].sqrt()).collect())
}

/// `h^-1 rhs` for a symmetric positive definite `h` (Cholesky), or an error naming `what`.
fn spd_solve(
    h: &faer::Mat<f64>,
    mut rhs: faer::Mat<f64>,
    what: &'static str,
) -> tomocal::Result<faer::Mat<f64>> {
    use faer::linalg::solvers::Solve;
    let llt = h
        .llt(faer::Side::Lower)
        .map_err(|e| tomocal::Error::InvalidOption {
            option: what,
            value: format!("{e:?}"),
            expected: "a positive definite matrix",
        })?;
    llt.solve_in_place(&mut rhs);
    Ok(rhs)
}

/// `bound FAMILY N SEED`: the family's draw on an N x N grid (the 128 setup scaled: source at
/// 2N, round(200 N / 128) detector pixels of width 2, magnification 2), and the Cramer-Rao bounds
/// of its parameters with the image known ([`cramer_rao`]) and with the pixel image unknown too:
/// the Fisher information of geometry and pixels together, `[A G]^T [A G] / sigma^2`, whose Schur
/// complement on the geometry is `G^T (I - A (A^T A)^-1 A^T) G / sigma^2` (dense `A^T A`: N <= 64
/// or so). A per-view motion's mean (the image's own position) is projected out. No unbiased
/// estimator of the geometry that must also find an unregularized image does better on average.
fn bounds(args: &[String]) -> tomocal::Result<()> {
    use tomocal::projector::SparseProjector;
    let which = args.first().map_or("motion", |s| s.as_str());
    let n: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(64);
    let seed: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(0);
    let grid = ImageGrid::square(n)?;
    let r = 2.0 * n as f64;
    let angles: Vec<f64> = (0..180).map(|i| 2.0 * i as f64).collect();
    let n_det = (200.0 * n as f64 / 128.0).round() as usize;
    let scan = FanBeam::from_degrees(&angles, r, Detector::flat(n_det, 2.0, 2.0 * r)?)?;
    let nominal = VecScan::from_fan_beam(&scan)?;
    let x =
        Phantom::modified_shepp_logan()
            .moved(0.9, 0.3)?
            .rasterize(&grid, Frame::ImageSquare, 4)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (model, p, _) = family(which, &nominal, &mut rng)?;
    let truth = model.scan(&p)?;
    let a = SparseProjector::from_vec_scan(grid, &truth, Par::rayon(0))?;
    let mut b = vec![0.0; a.nrows()];
    a.apply(&x, &mut b, Par::rayon(0));
    // 1% noise as in the runs: sigma per datum = 0.01 ||b|| / sqrt(m)
    let sigma = 0.01 * norm2(&b) / (b.len() as f64).sqrt();
    let (np, q) = (grid.len(), model.n_params());
    // G (data x parameters), view by view
    let n_rays = truth.n_pixels();
    let mut g = faer::Mat::<f64>::zeros(b.len(), q);
    for view in 0..truth.n_views() {
        let jac = model.view_jacobian(&grid, view, &p, &x)?;
        for (c, &k) in jac.params.iter().enumerate() {
            for (j, &v) in jac.values.col(c).iter().enumerate() {
                g[(view * n_rays + j, k)] = v;
            }
        }
    }
    // A^T A and A^T G from the rows of A
    let (mut ata, mut atg) = (
        faer::Mat::<f64>::zeros(np, np),
        faer::Mat::<f64>::zeros(np, q),
    );
    for (row, vec) in a.matrix().outer_iterator().enumerate() {
        let entries: Vec<(usize, f64)> = vec.iter().map(|(i, &w)| (i, w)).collect();
        for &(i, wi) in &entries {
            for &(j, wj) in &entries {
                ata[(i, j)] += wi * wj;
            }
            for k in 0..q {
                let gk = g[(row, k)];
                if gk != 0.0 {
                    atg[(i, k)] += wi * gk;
                }
            }
        }
    }
    let gtg = g.transpose() * &g;
    let known = cramer_rao(&model, &grid, &p, &x, sigma)?;
    // a ridge far below the data's scale keeps the unseen pixel combinations defined
    let top = (0..np).map(|i| ata[(i, i)]).fold(0.0f64, f64::max);
    (0..np).for_each(|i| ata[(i, i)] += 1e-10 * top);
    let sol = spd_solve(&ata, atg.clone(), "A^T A")?;
    let schur = &gtg - atg.transpose() * &sol;
    // the per-view motion's mean is a gauge: work on the zero-mean subspace of each component
    let per_view = which.starts_with("motion");
    let nv = truth.n_views();
    let z = if per_view {
        let cols = q - 3;
        let mut z = faer::Mat::<f64>::zeros(q, cols);
        // component k, views 1..nv: e_(i, k) - e_(0, k); any basis of the zero-mean subspace
        // will do, as Z (Z^T S Z)^-1 Z^T does not depend on it
        for k in 0..3 {
            for i in 1..nv {
                let c = k * (nv - 1) + i - 1;
                z[(3 * i + k, c)] = 1.0;
                z[(k, c)] = -1.0;
            }
        }
        z
    } else {
        faer::Mat::<f64>::identity(q, q)
    };
    let covariance = |h: &faer::Mat<f64>| -> tomocal::Result<faer::Mat<f64>> {
        let hz = z.transpose() * h * &z;
        let identity = faer::Mat::identity(hz.nrows(), hz.nrows());
        let inv = spd_solve(&hz, identity, "reduced Fisher information")?;
        Ok(&z * inv * z.transpose() * (sigma * sigma))
    };
    let unknown = covariance(&schur)?;
    let known_full = covariance(&gtg)?;
    println!(
        "{which}, N = {n}, seed {seed}: {q} parameters, {} data, {np} pixels, sigma {sigma:.3e}",
        b.len()
    );
    if per_view {
        let split = |c: &faer::Mat<f64>| {
            let (mut along, mut across, mut tx, mut ty, mut phi) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for (i, row) in nominal.rows().iter().enumerate() {
                let d = [
                    row.detector_centre[0] - row.source[0],
                    row.detector_centre[1] - row.source[1],
                ];
                let l = d[0].hypot(d[1]);
                let (u, w) = ([d[0] / l, d[1] / l], [-d[1] / l, d[0] / l]);
                let v = |e: [f64; 2]| {
                    let (a, b) = (3 * i, 3 * i + 1);
                    e[0] * e[0] * c[(a, a)]
                        + 2.0 * e[0] * e[1] * c[(a, b)]
                        + e[1] * e[1] * c[(b, b)]
                };
                along += v(u);
                across += v(w);
                tx += c[(3 * i, 3 * i)];
                ty += c[(3 * i + 1, 3 * i + 1)];
                phi += c[(3 * i + 2, 3 * i + 2)];
            }
            let rms = |s: f64| (s / nv as f64).sqrt();
            format!(
                "rms tx {:.4}, ty {:.4} px, phi {:.4} deg; along / across the central ray {:.4} / {:.4} px",
                rms(tx),
                rms(ty),
                rms(phi).to_degrees(),
                rms(along),
                rms(across)
            )
        };
        println!("| bound | per-view motion |\n|---|---|");
        let rms =
            |k: usize| ((0..nv).map(|i| known[3 * i + k].powi(2)).sum::<f64>() / nv as f64).sqrt();
        println!(
            "| image known (the run's table: no gauge removed) | rms {:.4}, {:.4} px, {:.4} deg |",
            rms(0),
            rms(1),
            rms(2).to_degrees()
        );
        println!("| image known, mean removed | {} |", split(&known_full));
        println!("| image unknown, mean removed | {} |", split(&unknown));
    } else {
        let show = |c: &faer::Mat<f64>| {
            (0..q)
                .map(|k| format!("{:.5}", c[(k, k)].sqrt()))
                .collect::<Vec<_>>()
                .join(", ")
        };
        println!("parameters in the model's units (px, rad)");
        println!("image known: {}", show(&known_full));
        println!("image unknown: {}", show(&unknown));
        if which == "tilt" {
            println!(
                "tilt in degrees: image known {:.5}, unknown {:.5}",
                known_full[(1, 1)].sqrt().to_degrees(),
                unknown[(1, 1)].sqrt().to_degrees()
            );
        }
    }
    Ok(())
}

/// A model, its true parameters and the half-widths of the bounds (centred on the nominal).
fn family(
    which: &str,
    nominal: &VecScan,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> tomocal::Result<(GeometryModel, Vec<f64>, Vec<f64>)> {
    let shift = |rng: &mut rand_chacha::ChaCha8Rng| {
        // about 5 pixels off, either side
        let s = if rng.random::<bool>() { 5.0 } else { -5.0 };
        s + rng.random_range(-0.5..0.5)
    };
    let base = GeometryModel::new(nominal.clone());
    Ok(match which {
        "shift" => (
            base.with(DetectorShift, Sharing::Global)?,
            vec![shift(rng)],
            vec![8.0],
        ),
        "tilt" => (
            base.with(DetectorShift, Sharing::Global)?
                .with(DetectorTilt, Sharing::Global)?,
            vec![
                rng.random_range(-2.0..2.0),
                rng.random_range(-1.0f64..1.0).to_radians(),
            ],
            vec![8.0, 2f64.to_radians()],
        ),
        _ => {
            // zero-mean motion: its mean is the image's own position (a gauge)
            let nv = nominal.n_views();
            let mut p: Vec<f64> = (0..nv)
                .flat_map(|_| {
                    [
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-0.5f64..0.5).to_radians(),
                    ]
                })
                .collect();
            for k in 0..3 {
                let mean = (0..nv).map(|i| p[3 * i + k]).sum::<f64>() / nv as f64;
                (0..nv).for_each(|i| p[3 * i + k] -= mean);
            }
            // `motion-translation`: the object only moves (no turn), the turn held at zero
            let turn = which != "motion-translation";
            if !turn {
                (0..nv).for_each(|i| p[3 * i + 2] = 0.0);
            }
            let half_turn = if turn { 1f64.to_radians() } else { 0.0 };
            let half = (0..nv).flat_map(|_| [2.0, 2.0, half_turn]).collect();
            (base.with(RigidMotion, Sharing::PerView)?, p, half)
        }
    })
}

/// HTC 2022 `ta` (small file, every third view: 120 views, 280 pixels, 256^2 grid): the stated
/// geometry has its axis on the detector centre; start the global shift and tilt off and let
/// the data find them.
fn htc() -> tomocal::Result<()> {
    let s = MeasuredScan::load("tests/data/htc2022/ta", "sinogram_small.npy")?;
    let s = s.reduced(&Reduction {
        view_step: 3,
        ..Default::default()
    })?;
    let model = GeometryModel::new(VecScan::from_fan_beam(&s.geometry)?)
        .with(DetectorShift, Sharing::Global)?
        .with(DetectorTilt, Sharing::Global)?;
    println!("| start (px, deg) | found shift (px) | found tilt (deg) | misfit (stated) | records | seconds |");
    println!("|---|---|---|---|---|---|");
    let mut pictures = Vec::new();
    for (shift, tilt) in [(0.0, 0.0), (3.0, 0.0), (-3.0, 0.0), (3.0, 0.5)] {
        let t = Instant::now();
        let problem = ModelProblem {
            grid: s.grid,
            model: &model,
            b: &s.sinogram,
            bounds: Bounds::around(&[0.0, 0.0], &[10.0, 3f64.to_radians()])?,
            p0: Some(vec![shift, f64::to_radians(tilt)]),
        };
        let options = ModelOptions {
            records: 20,
            // the start is the point to test: no start scan
            global_scan: 0,
            ..Default::default()
        };
        let res = calibrate_model(&HybridLsqr::default(), &problem, &options)?;
        let stated = calibrate_model(
            &HybridLsqr::default(),
            &ModelProblem {
                p0: Some(vec![0.0, 0.0]),
                ..problem.clone()
            },
            &ModelOptions {
                records: 1,
                ..options
            },
        )?;
        println!(
            "| {shift:+}, {tilt:+} | {:+.4} | {:+.4} | {:.5} ({:.5}) | {} | {:.1} |",
            res.p[0],
            res.p[1].to_degrees(),
            res.misfit,
            stated.misfit,
            res.history.len(),
            t.elapsed().as_secs_f64()
        );
        if (shift, tilt) == (3.0, 0.5) {
            let start = calibrate_model(
                &HybridLsqr::default(),
                &problem,
                &ModelOptions {
                    records: 1,
                    ..options
                },
            )?;
            pictures = vec![start.x, res.x, stated.x];
        }
    }
    let dir = std::path::PathBuf::from("out/geometry_models");
    std::fs::create_dir_all(&dir).map_err(|e| tomocal::Error::Io {
        path: dir.display().to_string(),
        message: e.to_string(),
    })?;
    let path = dir.join("htc_side_by_side.png");
    let labels = [
        "1 start: 3 px and 0.5 deg off",
        "2 recovered by calibrate_model",
        "3 stated geometry",
    ];
    let mut panels = tomocal::plot::Panels::new(s.grid)
        .title("HTC ta: global detector shift and tilt, started 3 px and 0.5 deg off")
        .units("attenuation (1/mm)")
        .range(0.0, 0.04)
        .columns(3)
        .scale_bar(tomocal::plot::ScaleBar::physical("mm"));
    for (label, x) in labels.iter().zip(&pictures) {
        panels = panels.panel(label, x);
    }
    panels.write_png(&path)?;
    println!(
        "\nwrote {} (start 3 px and 0.5 deg off | recovered | stated; 0 .. 0.04 / mm)",
        path.display()
    );
    Ok(())
}

/// The misfit after the image step against the detector shift, with hybrid LSQR's own stopping
/// rule and with a fixed effort (CGLS, 200 iterations): 32^2, 60 views, exact line integrals of
/// the Shepp-Logan phantom, no noise (the setting of the test
/// `calibration_keeps_a_geometry_that_is_already_right`).
fn ranking() -> tomocal::Result<()> {
    let grid = ImageGrid::square(32)?;
    let angles: Vec<f64> = (0..60).map(|i| 6.0 * i as f64 + 0.37).collect();
    let scan = FanBeam::from_degrees(&angles, 80.0, Detector::flat(60, 1.7, 144.0)?)?;
    let model =
        GeometryModel::new(VecScan::from_fan_beam(&scan)?).with(DetectorShift, Sharing::Global)?;
    let phantom = Phantom::modified_shepp_logan();
    let b: Vec<f64> = (0..60)
        .flat_map(|i| {
            model
                .nominal()
                .view_rays(i)
                .into_iter()
                .map(|ray| phantom.line_integral(&ray, &grid, Frame::ImageSquare))
                .collect::<Vec<_>>()
        })
        .collect();
    println!("| shift (px) | hybrid LSQR misfit | its iterations | CGLS (200) misfit |");
    println!("|---|---|---|---|");
    for k in -3..=3 {
        let shift = k as f64 * 4.0 / 34.0;
        let a = VecProjector::new(grid, model.scan(&[shift])?)?;
        let misfit = |x: &[f64]| {
            let mut y = vec![0.0; b.len()];
            a.apply(x, &mut y, Par::Seq);
            let r: Vec<f64> = y.iter().zip(&b).map(|(u, v)| u - v).collect();
            norm2(&r) / norm2(&b)
        };
        let lp = LinearProblem::new(&a, &b);
        let hybrid = HybridLsqr::default().solve(&lp, &mut tomocal::observe::NoObserver)?;
        let cgls = Cgls::new(CglsOptions {
            max_iter: 200,
            ..Default::default()
        })?
        .solve(&lp, &mut tomocal::observe::NoObserver)?;
        println!(
            "| {shift:+.3} | {:.4} | {} | {:.4} |",
            misfit(&hybrid.x),
            hybrid.info.iterations,
            misfit(&cgls.x)
        );
    }
    Ok(())
}
