//! Diagnostics behind docs/calibration.md and docs/benchmarks.md.
//!
//! ```text
//! cargo run --release --example calibration_diagnostics -- truth FAMILY FIRST LAST [RECORDS]
//! cargo run --release --example calibration_diagnostics -- operator SEED[,SEED...]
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

use std::time::Instant;
use tomocal::accel::NoAcceleration;
use tomocal::bcd::{Bcd, BcdOptions, BcdProblem, ImageOperator};
use tomocal::calibration::Family;
use tomocal::linear::{HybridLsqr, LinearProblem, LinearSolver};
use tomocal::nonlinear::ImplicitFiltering;
use tomocal::observe::NoObserver;
use tomocal::problem::{TestProblem, TestProblemOptions};
use tomocal::{Error, Par, Result};

fn bad(option: &'static str, value: &str, expected: &'static str) -> Error {
    Error::InvalidOption {
        option,
        value: value.into(),
        expected,
    }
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
    let number = |i: usize, option: &'static str| -> Result<u64> {
        let v = args.get(i).ok_or(bad(option, "(missing)", "a number"))?;
        v.parse().map_err(|_| bad(option, v, "a number"))
    };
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

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("truth") => truth(&args[1..]),
        Some("operator") => operator(&args[1..]),
        other => Err(bad(
            "command",
            other.unwrap_or("(missing)"),
            "truth FAMILY FIRST LAST [RECORDS] or operator SEEDS",
        )),
    }
}
