//! Reconstructs the Shepp–Logan test problem (true geometry, 1% noise) with every linear solver
//! and prints a table of relative error, iterations, λ, stop reason and time.
//!
//! ```sh
//! cargo run --release --example known_geometry          # N = 64
//! cargo run --release --example known_geometry -- 128   # N = 128
//! ```
//!
//! With `rules` it compares the λ rules of hybrid LSQR instead (the table of
//! `docs/parameter-choice.md`): adaptive weighted GCV (IR Tools, the default), the adaptive
//! weight capped at the full-dimension weight, modified GCV and plain GCV, on consistent test
//! problems (with the best error of full-dimension Tikhonov over a λ grid, certified by
//! normal-equation residuals) and on inconsistent ones (reconstructed with the nominal
//! geometry). The spine rows need the paper's 256 × 256 spine image (`--spine PATH`, default
//! `../shared/data/spine_256.npy`); they are skipped when it is missing. About 3 minutes.
//!
//! ```sh
//! cargo run --release --example known_geometry -- rules
//! cargo run --release --example known_geometry -- rules --spine ../shared/data/spine_256.npy
//! ```

#[path = "common/mod.rs"]
mod common;

use std::path::PathBuf;
use std::time::Instant;
use tomocal::linear::{
    Cgls, Fista, GcvWeight, HybridLsqr, HybridLsqrOptions, Irn, IrnOptions, LinearMethod,
    LinearProblem, LinearSolver, Lsqr, LsqrOptions, RegParam,
};
use tomocal::observe::NoObserver;
use tomocal::problem::{PhantomChoice, TestProblem, TestProblemOptions};
use tomocal::projector::SparseProjector;
use tomocal::{Error, LinearOperator, Par};

fn main() {
    common::report(run());
}

fn run() -> Result<(), Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("rules") {
        let spine = args
            .iter()
            .position(|a| a == "--spine")
            .and_then(|i| args.get(i + 1))
            .map_or_else(
                || PathBuf::from("../shared/data/spine_256.npy"),
                PathBuf::from,
            );
        return rules(&spine);
    }
    let n: usize = args
        .first()
        .map(|s| s.parse().expect("N must be an integer (or `rules`)"))
        .unwrap_or(64);
    solvers(n)
}

fn solvers(n: usize) -> Result<(), Error> {
    let tp = TestProblemOptions {
        n,
        ..Default::default()
    }
    .build()?;
    let matrix_free = tp.true_operator()?;
    let t = Instant::now();
    let sparse = SparseProjector::build(tp.grid, &tp.truth, Par::rayon(0))?;
    println!(
        "Shepp-Logan N = {n}: {} x {} system, {} nonzeros (sparse build {:.2?}), noise 1%",
        sparse.nrows(),
        sparse.ncols(),
        sparse.nnz(),
        t.elapsed()
    );
    let hybrid = |reg_param| {
        HybridLsqr::new(HybridLsqrOptions {
            reg_param,
            ..Default::default()
        })
        .map(LinearMethod::HybridLsqr)
    };
    let methods: Vec<(&str, LinearMethod)> = vec![
        (
            "LSQR (discrepancy)",
            LinearMethod::Lsqr(Lsqr::new(LsqrOptions {
                noise_level: Some(tp.options.noise_level),
                ..Default::default()
            })?),
        ),
        ("CGLS (100 it.)", LinearMethod::Cgls(Cgls::default())),
        (
            "hybrid LSQR (adapt. WGCV)",
            LinearMethod::HybridLsqr(HybridLsqr::default()),
        ),
        (
            "hybrid LSQR (consist. WGCV)",
            hybrid(RegParam::WeightedGcv(GcvWeight::AdaptiveConsistent))?,
        ),
        ("hybrid LSQR (mod. GCV)", hybrid(RegParam::ModifiedGcv)?),
        (
            "hybrid LSQR (discrep.)",
            hybrid(RegParam::Discrepancy {
                noise_level: tp.options.noise_level,
                eta: 1.01,
            })?,
        ),
        ("IRN (IR Tools)", LinearMethod::Irn(Irn::default())),
        (
            "IRN (classical, 5 cyc.)",
            LinearMethod::Irn(Irn::new(IrnOptions {
                warm_restart: false,
                max_cycles: 5,
                ..Default::default()
            })?),
        ),
        ("FISTA (x >= 0)", LinearMethod::Fista(Fista::default())),
    ];
    println!(
        "{:<28} {:>8} {:>9} {:>6} {:>10} {:>9}  stop",
        "solver", "operator", "rel.err", "iter", "lambda", "time"
    );
    for (label, method) in &methods {
        for (op_name, op) in [
            ("sparse", &sparse as &dyn LinearOperator),
            ("m-free", &matrix_free),
        ] {
            let problem = LinearProblem::new(op, &tp.b).with_x_true(&tp.x_true);
            let t = Instant::now();
            let res = method.solve(&problem, &mut NoObserver)?;
            let dt = t.elapsed();
            let info = &res.info;
            println!(
                "{:<28} {:>8} {:>9.4} {:>6} {:>10} {:>9.2?}  {}",
                label,
                op_name,
                info.at_stop.rel_error.unwrap_or(f64::NAN),
                info.iterations,
                info.at_stop
                    .reg_param
                    .map_or("-".to_string(), |l| format!("{l:.3e}")),
                dt,
                info.stop
            );
        }
    }
    Ok(())
}

/// One row of the λ-rule comparison.
struct Case {
    label: String,
    problem: TestProblem,
    /// Reconstruct with the true geometry (consistent) or the nominal one.
    true_geometry: bool,
}

fn case(label: &str, options: TestProblemOptions, true_geometry: bool) -> Result<Case, Error> {
    Ok(Case {
        label: label.to_string(),
        problem: options.build()?,
        true_geometry,
    })
}

/// The spine image box-averaged to `n x n`, or `None` when the file is missing.
fn spine(path: &std::path::Path, n: usize) -> Result<Option<Vec<f64>>, Error> {
    if !path.exists() {
        return Ok(None);
    }
    common::load_spine(path, n).map(Some)
}

fn rules(spine_path: &std::path::Path) -> Result<(), Error> {
    let sl = |n: usize, noise: f64, seed: u64, phantom: PhantomChoice| TestProblemOptions {
        n,
        noise_level: noise,
        seed,
        phantom,
        ..Default::default()
    };
    let ellipses = |seed| PhantomChoice::RandomEllipses { count: 10, seed };
    let mut cases = vec![
        case(
            "Shepp-Logan 64",
            sl(64, 0.01, 0, PhantomChoice::SheppLogan),
            true,
        )?,
        case(
            "Shepp-Logan 64, zero pert.",
            TestProblemOptions {
                distance_perturbation: 0.0,
                angle_perturbation_deg: 0.0,
                ..sl(64, 0.01, 0, PhantomChoice::SheppLogan)
            },
            true,
        )?,
        case(
            "Shepp-Logan 64, 0.5%",
            sl(64, 0.005, 1, PhantomChoice::SheppLogan),
            true,
        )?,
        case(
            "Shepp-Logan 64, 2%",
            sl(64, 0.02, 2, PhantomChoice::SheppLogan),
            true,
        )?,
        case("ellipses 64", sl(64, 0.01, 5, ellipses(3)), true)?,
        case("smooth 64", sl(64, 0.01, 3, PhantomChoice::Smooth), true)?,
        case(
            "Shepp-Logan 128",
            sl(128, 0.01, 0, PhantomChoice::SheppLogan),
            true,
        )?,
        case("ellipses 128, 2%", sl(128, 0.02, 6, ellipses(7)), true)?,
        case(
            "Shepp-Logan 64, nominal",
            sl(64, 0.01, 0, PhantomChoice::SheppLogan),
            false,
        )?,
        case(
            "Shepp-Logan 128, nominal",
            sl(128, 0.01, 0, PhantomChoice::SheppLogan),
            false,
        )?,
    ];
    // The spine with per-view U(-0.5, 0.5) perturbations, seed 4: the paper's accelerator
    // experiment (examples/paper/setup.rs); "nominal" is the first image step of BCD.
    for (n, true_geometry) in [(128, true), (256, true), (256, false)] {
        if let Some(x) = spine(spine_path, n)? {
            let options = TestProblemOptions {
                n,
                phantom: PhantomChoice::Image(x),
                n_blocks: 180,
                distance_perturbation: 1.0,
                angle_perturbation_deg: 1.0,
                distance_bound: 0.25,
                angle_bound: 0.25,
                seed: 4,
                ..Default::default()
            };
            let label = format!(
                "spine {n}, {}",
                if true_geometry { "true" } else { "nominal" }
            );
            cases.push(case(&label, options, true_geometry)?);
        } else {
            println!("(spine rows skipped: {} not found)", spine_path.display());
            break;
        }
    }
    let rules: Vec<(&str, RegParam)> = vec![
        ("adaptive WGCV", RegParam::WeightedGcv(GcvWeight::Adaptive)),
        (
            "consistent WGCV",
            RegParam::WeightedGcv(GcvWeight::AdaptiveConsistent),
        ),
        ("modified GCV", RegParam::ModifiedGcv),
        ("plain GCV", RegParam::Gcv),
    ];
    print!("{:<40} {:>14}", "problem (m x n)", "best Tikhonov");
    for (name, _) in &rules {
        print!(" | {name:>19}");
    }
    println!(
        "\n{:<40} {:>14}{}",
        "",
        "(lambda)",
        " |  error  (xbest)   k".repeat(rules.len())
    );
    for c in &cases {
        let p = &c.problem;
        let geometry = if c.true_geometry {
            &p.truth
        } else {
            &p.nominal
        };
        let op = SparseProjector::build(p.grid, geometry, Par::rayon(0))?;
        let best = if c.true_geometry && p.options.n <= 128 {
            let k = if p.options.n <= 64 { 140 } else { 400 };
            let (e, l, cert) = tikhonov_best(&op, &p.b, &p.x_true, k);
            // A large certificate means the basis is too short for the λ grid's small end.
            format!("{e:.4} ({l:.2}){}", if cert > 1e-4 { "*" } else { "" })
        } else {
            "-".to_string()
        };
        print!(
            "{:<40} {:>14}",
            format!("{} ({}x{})", c.label, op.nrows(), op.ncols()),
            best
        );
        for (_, rp) in &rules {
            let r = HybridLsqr::new(HybridLsqrOptions {
                reg_param: *rp,
                ..Default::default()
            })?
            .solve(
                &LinearProblem::new(&op, &p.b).with_x_true(&p.x_true),
                &mut NoObserver,
            )?;
            let e = r.info.at_stop.rel_error.unwrap_or(f64::NAN);
            let xbest = r
                .info
                .best
                .as_ref()
                .and_then(|s| s.rel_error)
                .unwrap_or(f64::NAN);
            print!(" | {e:>7.4} ({xbest:.3}) {:>3}", r.info.at_stop.iter);
        }
        println!();
    }
    println!(
        "\nerror: relative image error of the returned iterate; (xbest): best iterate of the run \
         against x_true; k: its stopping iteration. best Tikhonov: full-dimension Tikhonov, best of \
         lambda = 0 and 161 log-spaced lambda in [1e-2, 1e2] (* = normal-equation residual above \
         1e-4, basis too short)."
    );
    Ok(())
}

/// Best relative error of full-dimension Tikhonov `argmin ||Ax − b||² + λ²||x||²` over λ = 0
/// and 161 log-spaced λ in `[1e-2, 1e2]`, from `k` steps of Golub–Kahan bidiagonalization with
/// full reorthogonalization. Returns `(best error, its λ, certificate)`, the certificate being
/// the largest normal-equation residual `||Aᵀ(b − A x_λ) − λ² x_λ|| / ||Aᵀ b||` over the grid,
/// evaluated with the operator itself (independent of the bidiagonalization).
fn tikhonov_best(op: &dyn LinearOperator, b: &[f64], x_true: &[f64], k: usize) -> (f64, f64, f64) {
    let par = Par::rayon(0);
    let (m, n) = (op.nrows(), op.ncols());
    let dot = |a: &[f64], c: &[f64]| a.iter().zip(c).map(|(x, y)| x * y).sum::<f64>();
    let norm = |a: &[f64]| dot(a, a).sqrt();
    let orth = |w: &mut Vec<f64>, basis: &[Vec<f64>]| {
        for _ in 0..2 {
            for q in basis {
                let c = dot(q, w);
                w.iter_mut().zip(q).for_each(|(wi, qi)| *wi -= c * qi);
            }
        }
    };
    let beta1 = norm(b);
    let mut us = vec![b.iter().map(|v| v / beta1).collect::<Vec<f64>>()];
    let mut vs: Vec<Vec<f64>> = Vec::new();
    let (mut alphas, mut betas) = (Vec::new(), Vec::new());
    let (mut w_n, mut w_m) = (vec![0.0; n], vec![0.0; m]);
    for j in 0..k {
        op.apply_adjoint(&us[j], &mut w_n, par);
        orth(&mut w_n, &vs);
        let a = norm(&w_n);
        vs.push(w_n.iter().map(|v| v / a).collect());
        alphas.push(a);
        op.apply(&vs[j], &mut w_m, par);
        orth(&mut w_m, &us);
        let bb = norm(&w_m);
        us.push(w_m.iter().map(|v| v / bb).collect());
        betas.push(bb);
    }
    let mut bk = faer::Mat::<f64>::zeros(k + 1, k);
    for i in 0..k {
        bk[(i, i)] = alphas[i];
        bk[(i + 1, i)] = betas[i];
    }
    let svd = bk.svd().expect("SVD of the bidiagonal");
    let s: Vec<f64> = (0..k).map(|i| svd.S()[i]).collect();
    let bhat: Vec<f64> = (0..k).map(|i| beta1 * svd.U()[(0, i)]).collect();
    let mut atb = vec![0.0; n];
    op.apply_adjoint(b, &mut atb, par);
    let atb_norm = norm(&atb);
    let t_norm = norm(x_true);
    let mut lambdas = vec![0.0];
    lambdas.extend((0..161).map(|i| 10f64.powf(-2.0 + 4.0 * i as f64 / 160.0)));
    let (mut best, mut best_l, mut cert) = (f64::INFINITY, 0.0, 0.0f64);
    let (mut x, mut ax, mut g) = (vec![0.0; n], vec![0.0; m], vec![0.0; n]);
    for &l in &lambdas {
        let c: Vec<f64> = (0..k)
            .map(|i| s[i] / (s[i] * s[i] + l * l) * bhat[i])
            .collect();
        let y: Vec<f64> = (0..k)
            .map(|r| (0..k).map(|j| svd.V()[(r, j)] * c[j]).sum())
            .collect();
        x.iter_mut().for_each(|v| *v = 0.0);
        for (yj, v) in y.iter().zip(&vs) {
            x.iter_mut().zip(v).for_each(|(xi, vi)| *xi += yj * vi);
        }
        op.apply(&x, &mut ax, par);
        ax.iter_mut().zip(b).for_each(|(r, bi)| *r = bi - *r);
        op.apply_adjoint(&ax, &mut g, par);
        let gn = g
            .iter()
            .zip(&x)
            .map(|(gi, xi)| (gi - l * l * xi).powi(2))
            .sum::<f64>()
            .sqrt();
        cert = cert.max(gn / atb_norm);
        let e = x
            .iter()
            .zip(x_true)
            .map(|(a, t)| (a - t) * (a - t))
            .sum::<f64>()
            .sqrt()
            / t_norm;
        if e < best {
            best = e;
            best_l = l;
        }
    }
    (best, best_l, cert)
}
