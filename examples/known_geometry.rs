//! Reconstructs the Shepp–Logan test problem (true geometry, 1% noise) with every linear solver
//! and prints a table of relative error, iterations, λ, stop reason and time.
//!
//! ```sh
//! cargo run --release --example known_geometry          # N = 64
//! cargo run --release --example known_geometry -- 128   # N = 128
//! ```

use std::time::Instant;
use tomocal::linear::{
    Cgls, Fista, HybridLsqr, Irn, IrnOptions, LinearMethod, LinearProblem, LinearSolver, Lsqr,
    LsqrOptions, RegParam,
};
use tomocal::observe::NoObserver;
use tomocal::problem::TestProblemOptions;
use tomocal::projector::SparseProjector;
use tomocal::{Error, Par};

fn main() -> Result<(), Error> {
    let n: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse().expect("N must be an integer"))
        .unwrap_or(64);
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
        tomocal::LinearOperator::nrows(&sparse),
        tomocal::LinearOperator::ncols(&sparse),
        sparse.nnz(),
        t.elapsed()
    );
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
            "hybrid LSQR (mod. GCV)",
            LinearMethod::HybridLsqr(HybridLsqr::new(tomocal::linear::HybridLsqrOptions {
                reg_param: RegParam::ModifiedGcv,
                ..Default::default()
            })?),
        ),
        (
            "hybrid LSQR (adapt. WGCV)",
            LinearMethod::HybridLsqr(HybridLsqr::default()),
        ),
        (
            "hybrid LSQR (discrep.)",
            LinearMethod::HybridLsqr(HybridLsqr::new(tomocal::linear::HybridLsqrOptions {
                reg_param: RegParam::Discrepancy {
                    noise_level: tp.options.noise_level,
                    eta: 1.01,
                },
                ..Default::default()
            })?),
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
        "{:<26} {:>8} {:>9} {:>6} {:>10} {:>9}  stop",
        "solver", "operator", "rel.err", "iter", "lambda", "time"
    );
    for (label, method) in &methods {
        for (op_name, op) in [
            ("sparse", &sparse as &dyn tomocal::LinearOperator),
            ("m-free", &matrix_free),
        ] {
            let problem = LinearProblem::new(op, &tp.b).with_x_true(&tp.x_true);
            let t = Instant::now();
            let res = method.solve(&problem, &mut NoObserver)?;
            let dt = t.elapsed();
            let info = &res.info;
            println!(
                "{:<26} {:>8} {:>9.4} {:>6} {:>10} {:>9.2?}  {}",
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
