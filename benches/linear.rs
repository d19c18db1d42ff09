//! Linear-solver benchmarks: 50 iterations of LSQR and of hybrid LSQR (default λ rule,
//! `no_stop`) with the matrix-free and the sparse projector, next to one forward + one adjoint
//! product (the floor). The scipy yardstick is `benches/peers/scipy_lsqr.py`.
//! Shepp–Logan, 180 views (0:2:358 degrees), true geometry, 1% noise.
//!
//! Cost per iteration = time(50 iterations) / 50, to compare with `fwd_adj`. Sizes default to
//! N = 128 and 256; set `TOMOCAL_BENCH_N=128` (a comma list) to run fewer.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, SamplingMode};
use std::time::Duration;
use tomocal::linear::{
    HybridLsqr, HybridLsqrOptions, LinearProblem, LinearSolver, Lsqr, LsqrOptions,
};
use tomocal::observe::NoObserver;
use tomocal::problem::TestProblemOptions;
use tomocal::projector::SparseProjector;
use tomocal::{LinearOperator, Par};

const ITERS: usize = 50;

fn config() -> Criterion {
    Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_millis(200))
        .measurement_time(Duration::from_secs(2))
}

fn sizes() -> Vec<usize> {
    std::env::var("TOMOCAL_BENCH_N")
        .ok()
        .map(|s| s.split(',').filter_map(|t| t.trim().parse().ok()).collect())
        .unwrap_or_else(|| vec![128, 256])
}

fn linear(c: &mut Criterion) {
    let mut g = c.benchmark_group("linear");
    g.sampling_mode(SamplingMode::Flat);
    let lsqr = Lsqr::new(LsqrOptions {
        max_iter: ITERS,
        ne_tol: 0.0,
        ..Default::default()
    })
    .unwrap();
    let hybrid = HybridLsqr::new(HybridLsqrOptions {
        max_iter: ITERS,
        no_stop: true,
        ..Default::default()
    })
    .unwrap();
    for n in sizes() {
        let p = TestProblemOptions {
            n,
            ..Default::default()
        }
        .build()
        .unwrap();
        let mf = p.true_operator().unwrap();
        let sp = SparseProjector::build(p.grid, &p.truth, Par::rayon(0)).unwrap();
        let ops: [(&str, &dyn LinearOperator); 2] = [("mfree", &mf), ("sparse", &sp)];
        for (name, op) in ops {
            let mut y = vec![0.0; op.nrows()];
            let mut x = vec![0.0; op.ncols()];
            g.bench_with_input(
                BenchmarkId::new(format!("fwd_adj_{name}"), n),
                &n,
                |b, _| {
                    b.iter(|| {
                        op.apply(&p.x_true, &mut y, Par::rayon(0));
                        op.apply_adjoint(&y, &mut x, Par::rayon(0));
                    })
                },
            );
            let problem = LinearProblem::new(op, &p.b);
            g.bench_with_input(BenchmarkId::new(format!("lsqr50_{name}"), n), &n, |b, _| {
                b.iter(|| {
                    let r = lsqr.solve(&problem, &mut NoObserver).unwrap();
                    assert_eq!(r.info.iterations, ITERS);
                })
            });
            g.bench_with_input(
                BenchmarkId::new(format!("hybrid50_{name}"), n),
                &n,
                |b, _| {
                    b.iter(|| {
                        let r = hybrid.solve(&problem, &mut NoObserver).unwrap();
                        assert_eq!(r.info.iterations, ITERS);
                    })
                },
            );
        }
    }
    g.finish();
}

criterion_group! { name = benches; config = config(); targets = linear }
criterion_main!(benches);
