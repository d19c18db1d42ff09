//! Diagnostics behind docs/calibration.md and docs/benchmarks.md.
//!
//! ```text
//! cargo run --release --example calibration_diagnostics -- truth FAMILY FIRST LAST [RECORDS]
//! cargo run --release --example calibration_diagnostics -- operator SEED[,SEED...]
//! cargo run --release --example calibration_diagnostics -- gauge N SEED
//! cargo run --release --example calibration_diagnostics -- grids N SEED
//! cargo run --release --example calibration_diagnostics -- angles N SEED [IMAGE]
//! cargo run --release --example calibration_diagnostics -- kernels N SEED
//! cargo run --release --example calibration_diagnostics -- gcv-stop SEED[,SEED...]
//! ```
//!
//! `truth`: for seeds FIRST..LAST of FAMILY (`pv64`, `pv128`: per-view U(-0.25, 0.25); `sl256`:
//! Shepp-Logan N = 256, 4 blocks), runs tomocal's default BCD (RECORDS records, default 16) from
//! the nominal geometry and from the true offsets, and prints both final image errors over the
//! floor (the same solver with the true geometry). A start at the truth that drifts away shows a
//! limit of the estimate; one that stays shows a basin problem.
//!
//! `operator`: the appendix problem, one thread, the BCD image operator matrix-free vs sparse:
//! time and final errors per seed (the outcomes agree; the times are the point).
//!
//! `gauge`: Shepp-Logan at size N, 4 blocks, draw SEED. Moves the true geometry along the gauge
//! (every source distance times `s`; every source angle plus `alpha`), re-solves the image at
//! each point and prints the misfit over the truth's, for the test problem's data (made with the
//! same projector and pixel image: the inverse crime) and for exact line integrals of the
//! continuous phantom with the same noise. Only the first has a minimum at the truth.
//!
//! `grids`: Shepp-Logan per view at size N (U(+-0.25), exact line integrals), draw SEED. Runs the
//! default BCD without its refinement stage (Anderson, 24 records), then prints the data misfit
//! (image re-solved by hybrid LSQR) at the true geometry and at the estimate with the pixel model
//! on the user's grid and on grids 2 and 4 times finer (docs/calibration.md, "Refinement on a
//! finer grid").
//!
//! `angles`: per view at size N (U(+-0.25), honest data) on Shepp-Logan or a shipped IMAGE
//! (`camera`, `grass`, `retina`), draw SEED: what the data resolve of the per-view angles
//! (docs/calibration.md, "Per-view angles"). Runs the default BCD without refinement (Anderson,
//! 24 records) and prints the estimate's gauge-free angle errors against the draw's own spread,
//! their correlation with the true offsets, how many views end at a bound, and the median per-view
//! standard error of the angle from the residual (the sandwich `sqrt(sum j_i^2 r_i^2) / sum j_i^2`
//! with `j` the view's angle derivative of the projection of the final image). Then BCD started
//! at the true offsets (12 records) for the honest data and for data made on the same grid (the
//! inverse crime): how far the angles drift from the truth.
//!
//! `kernels`: Shepp-Logan per view at size N (U(+-0.25), exact line integrals), draw SEED. Runs
//! the default BCD with the line-intersection kernel on the finer grid (session 16's default),
//! then prints, for each kernel on the 2x grid, the data misfit (image re-solved by hybrid LSQR
//! with that kernel) at the truth moved by the gauge fit and at the estimate
//! (docs/calibration.md, "The refinement stage's kernel").
//!
//! `gcv-stop`: Shepp-Logan per view at N = 64 (U(+-0.25), exact line integrals), draw SEED, at the
//! true geometry on the refinement's 2x grid with Joseph's kernel: hybrid LSQR's iterations, stop
//! reason and misfit with the matrix-free operator, the CSR matrix and the CSR matrix with its
//! stored transpose, without and with full reorthogonalization (docs/parameter-choice.md, "The
//! stopping decision and the operator's rounding").

#[path = "common/mod.rs"]
mod common;

use std::time::Instant;
use tomocal::accel::{Anderson, NoAcceleration};
use tomocal::bcd::{Bcd, BcdOptions, BcdProblem, FinerGrid, ImageOperator, Refine};
use tomocal::calibration::{gauge_fit, Family};
use tomocal::geometry::{ImageGrid, ViewParams};
use tomocal::linear::{HybridLsqr, HybridLsqrOptions, LinearProblem, LinearSolver};
use tomocal::linop::norm2;
use tomocal::nonlinear::ImplicitFiltering;
use tomocal::observe::NoObserver;
use tomocal::phantom::{Frame, Phantom};
use tomocal::problem::{PhantomChoice, TestProblem, TestProblemOptions};
use tomocal::projector::{Kernel, MatrixFreeProjector, SparseProjector};
use tomocal::{Error, LinearOperator, Par, Result};

fn bad(option: &'static str, value: &str, expected: &'static str) -> Error {
    Error::InvalidOption {
        option,
        value: value.into(),
        expected,
    }
}

/// Argument `i` as a number, or an error naming `option`.
fn arg_number(args: &[String], i: usize, option: &'static str) -> Result<u64> {
    let v = args.get(i).ok_or(bad(option, "(missing)", "a number"))?;
    v.parse().map_err(|_| bad(option, v, "a number"))
}

fn driver(options: BcdOptions) -> Bcd<HybridLsqr, ImplicitFiltering, NoAcceleration> {
    Bcd::new(
        HybridLsqr::default(),
        ImplicitFiltering::default(),
        NoAcceleration::new(),
    )
    .with_options(options)
}

fn family(name: &str, seed: u64) -> Result<TestProblem> {
    let options = match name {
        "pv64" => Family::per_view(64, 0.5).options,
        "pv128" => Family::per_view(128, 0.5).options,
        "sl256" => TestProblemOptions {
            n: 256,
            ..Default::default()
        },
        other => return Err(bad("FAMILY", other, "pv64, pv128 or sl256")),
    };
    TestProblemOptions { seed, ..options }.build()
}

fn truth(args: &[String]) -> Result<()> {
    let number = |i: usize, option: &'static str| arg_number(args, i, option);
    let name = args
        .first()
        .ok_or(bad("FAMILY", "(missing)", "pv64, pv128 or sl256"))?;
    let (first, last) = (number(1, "FIRST")?, number(2, "LAST")?);
    let records = if args.len() > 3 {
        number(3, "RECORDS")?
    } else {
        16
    } as usize;
    println!("| seed | floor | from nominal | / floor | from truth | / floor |\n|---|---|---|---|---|---|");
    for seed in first..last {
        let p = family(name, seed)?;
        let floor = HybridLsqr::default()
            .solve(
                &LinearProblem::new(&p.true_operator()?, &p.b).with_x_true(&p.x_true),
                &mut NoObserver,
            )?
            .info
            .at_stop
            .rel_error
            .unwrap_or(f64::NAN);
        let bcd = driver(BcdOptions {
            max_iter: records,
            ..Default::default()
        });
        let end = |p0: Option<&[f64]>| -> Result<f64> {
            let problem = BcdProblem {
                p0,
                ..BcdProblem::from_test(&p)
            };
            let res = bcd.run(&problem, &mut NoObserver)?;
            Ok(res
                .history
                .last()
                .and_then(|r| r.errors)
                .map_or(f64::NAN, |e| e.image))
        };
        let (nominal, from_truth) = (end(None)?, end(Some(&p.true_offsets))?);
        println!(
            "| {seed} | {floor:.4} | {nominal:.4} | {:.3} | {from_truth:.4} | {:.3} |",
            nominal / floor,
            from_truth / floor
        );
    }
    Ok(())
}

fn operator(args: &[String]) -> Result<()> {
    let list = args
        .first()
        .ok_or(bad("SEEDS", "(missing)", "a list like 5,6,7"))?;
    let seeds: std::result::Result<Vec<u64>, _> = list.split(',').map(str::parse).collect();
    let seeds = seeds.map_err(|_| bad("SEEDS", list, "a list like 5,6,7"))?;
    println!(
        "| seed | operator | records | time (s) | image err | R err |\n|---|---|---|---|---|---|"
    );
    for seed in seeds {
        let p = TestProblemOptions::appendix(seed).build()?;
        for op in [ImageOperator::MatrixFree, ImageOperator::Sparse] {
            let bcd = driver(BcdOptions {
                max_iter: 16,
                operator: op,
                par: Par::Seq,
                ..Default::default()
            });
            let t = Instant::now();
            let res = bcd.run(&BcdProblem::from_test(&p), &mut NoObserver)?;
            let e = res.history.last().and_then(|r| r.errors);
            println!(
                "| {seed} | {op:?} | {} | {:.2} | {:.5} | {:.5} |",
                res.history.len(),
                t.elapsed().as_secs_f64(),
                e.map_or(f64::NAN, |e| e.image),
                e.map_or(f64::NAN, |e| e.distance)
            );
        }
    }
    Ok(())
}

/// `||A x - b|| / ||b||` with `x` re-solved by the default hybrid LSQR for the scan `views`.
fn resolved_misfit(p: &TestProblem, views: Vec<ViewParams>, b: &[f64]) -> Result<f64> {
    misfit_on(p.grid, p, views, b)
}

/// [`resolved_misfit`] with the pixel model on `grid`.
fn misfit_on(grid: ImageGrid, p: &TestProblem, views: Vec<ViewParams>, b: &[f64]) -> Result<f64> {
    misfit_with(grid, Kernel::LineIntersection, p, views, b)
}

/// [`misfit_on`] with `kernel`.
fn misfit_with(
    grid: ImageGrid,
    kernel: Kernel,
    p: &TestProblem,
    views: Vec<ViewParams>,
    b: &[f64],
) -> Result<f64> {
    let a = MatrixFreeProjector::new(grid, p.truth.with_views(views)?)?.with_kernel(kernel);
    let x = HybridLsqr::default()
        .solve(&LinearProblem::new(&a, b), &mut NoObserver)?
        .x;
    Ok(relative_misfit(&a, &x, b))
}

/// `||a x - b|| / ||b||`.
fn relative_misfit(a: &dyn LinearOperator, x: &[f64], b: &[f64]) -> f64 {
    let mut r = vec![0.0; a.nrows()];
    a.apply(x, &mut r, Par::rayon(0));
    r.iter_mut().zip(b).for_each(|(ri, bi)| *ri -= bi);
    norm2(&r) / norm2(b)
}

/// Shepp-Logan per view at size `n` (U(+-0.25), exact line integrals), draw `seed`.
fn per_view_problem(n: usize, seed: u64) -> Result<TestProblem> {
    TestProblemOptions {
        seed,
        ..Family::per_view(n, 0.5).options
    }
    .build()
}

fn gauge(args: &[String]) -> Result<()> {
    let number = |i: usize, option: &'static str| arg_number(args, i, option);
    let (n, seed) = (number(0, "N")? as usize, number(1, "SEED")?);
    let p = TestProblemOptions {
        n,
        seed,
        ..Default::default()
    }
    .build()?;
    // the same noise vector, on exact line integrals of the continuous phantom
    let phantom = Phantom::modified_shepp_logan();
    let exact: Vec<f64> = (0..p.truth.n_views())
        .flat_map(|v| p.truth.rays(v).unwrap())
        .map(|ray| phantom.line_integral(&ray, &p.grid, Frame::PixelCentres))
        .collect();
    let scale = norm2(&exact) / norm2(&p.b_exact);
    let analytic: Vec<f64> = exact
        .iter()
        .zip(p.b.iter().zip(&p.b_exact))
        .map(|(e, (b, be))| e + scale * (b - be))
        .collect();
    let moved = |s: f64, alpha: f64| -> Vec<ViewParams> {
        p.truth
            .views()
            .iter()
            .map(|v| ViewParams::new(v.angle + alpha, s * v.distance))
            .collect()
    };
    let truth_ic = resolved_misfit(&p, moved(1.0, 0.0), &p.b)?;
    let truth_an = resolved_misfit(&p, moved(1.0, 0.0), &analytic)?;
    println!("N = {n}, seed {seed}: relative misfit at the truth {truth_ic:.5} (inverse crime), {truth_an:.5} (line integrals)");
    println!("\n| s | edge shift (pixels) | alpha (deg) | misfit / truth's, inverse crime | line integrals |\n|---|---|---|---|---|");
    let rc = p.grid.circumradius() / p.grid.pixel_size();
    let mut points: Vec<(f64, f64)> = (-8..=8).map(|i| (1.0 + 0.0025 * i as f64, 0.0)).collect();
    points.extend((-6..=6).filter(|&i| i != 0).map(|i| (1.0, 0.05 * i as f64)));
    for (s, alpha_deg) in points {
        let views = moved(s, alpha_deg.to_radians());
        let ic = resolved_misfit(&p, views.clone(), &p.b)? / truth_ic;
        let an = resolved_misfit(&p, views, &analytic)? / truth_an;
        let shift = rc * ((s - 1.0).abs() + alpha_deg.to_radians().abs());
        println!("| {s:.4} | {shift:.2} | {alpha_deg:+.2} | {ic:.3} | {an:.3} |");
    }
    Ok(())
}

/// The protocol's default method per view below 128 pixels (24 records, Anderson) with `refine`.
fn per_view_default(refine: Refine) -> Bcd<HybridLsqr, ImplicitFiltering, Anderson> {
    Bcd::new(
        HybridLsqr::default(),
        ImplicitFiltering::default(),
        Anderson::default(),
    )
    .with_options(BcdOptions {
        max_iter: 24,
        refine,
        ..Default::default()
    })
}

fn grids(args: &[String]) -> Result<()> {
    let number = |i: usize, option: &'static str| arg_number(args, i, option);
    let (n, seed) = (number(0, "N")? as usize, number(1, "SEED")?);
    let p = per_view_problem(n, seed)?;
    let res = per_view_default(Refine::Off).run(&BcdProblem::from_test(&p), &mut NoObserver)?;
    println!("Shepp-Logan per view, N = {n}, seed {seed}: relative misfit, image re-solved at each geometry\n");
    println!("| pixel grid | unknowns | at the true geometry | at the estimate (no refinement) |\n|---|---|---|---|");
    for factor in [1, 2, 4] {
        let grid = if factor == 1 {
            p.grid
        } else {
            FinerGrid {
                factor: Some(factor as f64),
                records: 1,
                ..Default::default()
            }
            .grid_for(&p.grid)?
        };
        let truth = misfit_on(grid, &p, p.truth.views().to_vec(), &p.b)?;
        let estimate = misfit_on(grid, &p, res.views.clone(), &p.b)?;
        println!(
            "| {} x {} | {} | {truth:.4} | {estimate:.4} |",
            grid.nx(),
            grid.ny(),
            grid.len()
        );
    }
    Ok(())
}

fn gcv_stop(args: &[String]) -> Result<()> {
    let seeds = args
        .first()
        .ok_or_else(|| bad("SEEDS", "(missing)", "a list like 5,6,7"))?;
    println!("| seed | reorthogonalization | matrix-free | CSR | CSR + stored transpose |\n|---|---|---|---|---|");
    for seed in seeds.split(',') {
        let seed: u64 = seed
            .parse()
            .map_err(|_| bad("SEED", seed, "a non-negative integer"))?;
        let p = per_view_problem(64, seed)?;
        let grid = FinerGrid::default().grid_for(&p.grid)?;
        let joseph = Kernel::Joseph;
        let csr = SparseProjector::build_with_kernel(grid, &p.truth, joseph, Par::Seq)?;
        let ops: [Box<dyn LinearOperator>; 3] = [
            Box::new(MatrixFreeProjector::new(grid, p.truth.clone())?.with_kernel(joseph)),
            Box::new(csr.clone()),
            Box::new(csr.with_transpose(Par::Seq)?),
        ];
        for reorth in [false, true] {
            let solver = HybridLsqr::new(HybridLsqrOptions {
                reorth,
                ..Default::default()
            })?;
            let mut row = format!("| {seed} | {} |", if reorth { "on" } else { "off" });
            for a in &ops {
                let problem = LinearProblem::new(a.as_ref(), &p.b).with_par(Par::Seq);
                let s = solver.solve(&problem, &mut NoObserver)?;
                let misfit = relative_misfit(a.as_ref(), &s.x, &p.b);
                row += &format!(" {} {:?}, {misfit:.5} |", s.info.iterations, s.info.stop);
            }
            println!("{row}");
        }
    }
    Ok(())
}

fn kernels(args: &[String]) -> Result<()> {
    let number = |i: usize, option: &'static str| arg_number(args, i, option);
    let (n, seed) = (number(0, "N")? as usize, number(1, "SEED")?);
    let p = per_view_problem(n, seed)?;
    let line = FinerGrid {
        kernel: Some(Kernel::LineIntersection),
        ..Default::default()
    };
    let res =
        per_view_default(Refine::Auto(line)).run(&BcdProblem::from_test(&p), &mut NoObserver)?;
    let g = gauge_fit(p.truth.views(), &res.views)?;
    let moved: Vec<ViewParams> = p
        .truth
        .views()
        .iter()
        .map(|v| ViewParams::new(v.angle + g.rotation, g.scale * v.distance))
        .collect();
    let worst = g
        .distance_residual
        .iter()
        .fold(0.0f64, |m, d| m.max(d.abs()))
        / p.width();
    println!("Shepp-Logan per view, N = {n}, seed {seed}, refined with the line kernel: worst distance error {worst:.4} widths (gauge-free)\n");
    println!("| kernel on the 2x grid | misfit at the truth (gauge-moved) | at the estimate |\n|---|---|---|");
    let grid = line.grid_for(&p.grid)?;
    for (name, kernel) in [
        ("line intersection", Kernel::LineIntersection),
        ("Joseph", Kernel::Joseph),
    ] {
        let truth = misfit_with(grid, kernel, &p, moved.clone(), &p.b)?;
        let estimate = misfit_with(grid, kernel, &p, res.views.clone(), &p.b)?;
        println!("| {name} | {truth:.5} | {estimate:.5} |");
    }
    Ok(())
}

/// Root mean square.
fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|a| a * a).sum::<f64>() / v.len() as f64).sqrt()
}

/// Per view, the sandwich standard error of the angle at `views` with image `x`: `j` the angle
/// derivative of the view's projection (central differences), `r` its residual.
fn angle_standard_errors(p: &TestProblem, views: &[ViewParams], x: &[f64]) -> Result<Vec<f64>> {
    let project = |shift: f64| -> Result<Vec<f64>> {
        let moved = views
            .iter()
            .map(|v| ViewParams::new(v.angle + shift, v.distance))
            .collect();
        let a = MatrixFreeProjector::new(p.grid, p.truth.with_views(moved)?)?;
        let mut y = vec![0.0; a.nrows()];
        a.apply(x, &mut y, Par::rayon(0));
        Ok(y)
    };
    let h = 1e-4;
    let (plus, minus, at) = (project(h)?, project(-h)?, project(0.0)?);
    let rays = at.len() / views.len();
    Ok((0..views.len())
        .map(|v| {
            let (mut jj, mut u2) = (0.0, 0.0);
            for i in v * rays..(v + 1) * rays {
                let j = (plus[i] - minus[i]) / (2.0 * h);
                jj += j * j;
                u2 += (j * (p.b[i] - at[i])).powi(2);
            }
            u2.sqrt() / jj
        })
        .collect())
}

fn angles(args: &[String]) -> Result<()> {
    let number = |i: usize, option: &'static str| arg_number(args, i, option);
    let (n, seed) = (number(0, "N")? as usize, number(1, "SEED")?);
    let image = args.get(2).map_or("shepp-logan", String::as_str);
    let family = match image {
        "shepp-logan" => Family::per_view(n, 0.5),
        name => Family::per_view(n, 0.5)
            .with_phantom(name, PhantomChoice::Image(common::load_image(name)?)),
    };
    let p = TestProblemOptions {
        seed,
        ..family.options.clone()
    }
    .build()?;
    // the runs from the truth make all their records (no stop on a small image change)
    let bcd = |records: usize, stop_tol: f64| {
        Bcd::new(
            HybridLsqr::default(),
            ImplicitFiltering::default(),
            Anderson::default(),
        )
        .with_options(BcdOptions {
            max_iter: records,
            stop_tol,
            refine: Refine::Off,
            ..Default::default()
        })
    };
    let res =
        bcd(24, BcdOptions::default().stop_tol).run(&BcdProblem::from_test(&p), &mut NoObserver)?;
    let errors = gauge_fit(p.truth.views(), &res.views)?.angle_residual;
    let truth: Vec<f64> = p.true_offsets.iter().step_by(2).copied().collect();
    let estimate: Vec<f64> = res.offsets.iter().step_by(2).copied().collect();
    let centred = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        v.iter().map(|a| a - m).collect::<Vec<f64>>()
    };
    let (t, e) = (centred(&truth), centred(&estimate));
    let corr =
        t.iter().zip(&e).map(|(a, b)| a * b).sum::<f64>() / (rms(&t) * rms(&e) * t.len() as f64);
    let upper: Vec<f64> = p.bounds.upper().iter().step_by(2).copied().collect();
    let at_bound = estimate
        .iter()
        .zip(&upper)
        .filter(|(a, u)| a.abs() >= 0.999 * *u)
        .count();
    let mut se = angle_standard_errors(&p, &res.views, &res.x)?;
    se.sort_by(f64::total_cmp);
    println!("per view N = {n}, {image}, seed {seed} (honest data), default BCD without refinement, 24 records:");
    println!(
        "  angle error rms {:.4} deg (gauge-free; the draw's own rms {:.4} deg), correlation of the \
         estimated offsets with the true ones {corr:.3}, views at a bound {at_bound} of {}",
        rms(&errors).to_degrees(),
        rms(&t).to_degrees(),
        estimate.len()
    );
    println!(
        "  median per-view standard error of the angle from the residual {:.4} deg",
        se[se.len() / 2].to_degrees()
    );
    for (what, data) in [
        ("honest data", p.b.clone()),
        ("same-grid data", same_grid_data(&p)?),
    ] {
        let problem = BcdProblem {
            b: &data,
            p0: Some(&p.true_offsets),
            ..BcdProblem::from_test(&p)
        };
        let from_truth = bcd(12, 0.0).run(&problem, &mut NoObserver)?;
        let drift = gauge_fit(p.truth.views(), &from_truth.views)?.angle_residual;
        println!(
            "  started at the true offsets, 12 records, {what}: angle error rms {:.4} deg",
            rms(&drift).to_degrees()
        );
    }
    Ok(())
}

/// The draw's data made the paper's way instead: the pixel image projected on the same grid at
/// the true geometry, with noise of the same relative level.
fn same_grid_data(p: &TestProblem) -> Result<Vec<f64>> {
    TestProblemOptions {
        data: tomocal::problem::DataModel::SameGrid,
        ..p.options.clone()
    }
    .build()
    .map(|q| q.b)
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("truth") => truth(&args[1..]),
        Some("operator") => operator(&args[1..]),
        Some("gauge") => gauge(&args[1..]),
        Some("grids") => grids(&args[1..]),
        Some("angles") => angles(&args[1..]),
        Some("kernels") => kernels(&args[1..]),
        Some("gcv-stop") => gcv_stop(&args[1..]),
        other => Err(bad(
            "command",
            other.unwrap_or("(missing)"),
            "truth FAMILY FIRST LAST [RECORDS], operator SEEDS, gauge N SEED, grids N SEED, \
             angles N SEED [IMAGE], kernels N SEED or gcv-stop SEEDS",
        )),
    }
}
