//! Per-view geometry fit: 2 parameters, 362 residuals (N = 256 has round(√2·256) = 362 rays).
//!
//! Until the projector lands on main, the residual is the closed-form CT-like stand-in of
//! `tests/data/nonlinear_fan_standin.rs` (Gaussian blobs, fan of 362 rays); its own cost per
//! evaluation is benched separately (`standin_eval`), so a fit's cost with the real single-view
//! projection is about `evaluations × projection time` plus the solver overhead measured here.
//! Evaluations per fit are printed once per solver.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use std::hint::black_box;
use std::time::Duration;
use tomocal::nonlinear::{
    BoundedLeastSquares, FiniteDifference, ImplicitFiltering, Residuals, TrustRegionReflective,
    TrustRegionReflectiveOptions,
};
use tomocal::Bounds;

#[path = "../tests/data/nonlinear_fan_standin.rs"]
#[allow(dead_code)]
mod standin;

fn bench(c: &mut Criterion) {
    let view = standin::FanStandIn::new(0.7, 3.0, 362, [0.0041, -0.087]);
    let bounds = Bounds::new(vec![-0.0087, -0.25], vec![0.0087, 0.25]).unwrap();
    let mut g = c.benchmark_group("nonlinear_view_fit_362");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(1));
    let mut r = vec![0.0; 362];
    g.bench_function("standin_eval", |b| {
        b.iter(|| view.eval(black_box(&[0.001, 0.01]), &mut r).unwrap())
    });
    let solvers: Vec<(&str, Box<dyn BoundedLeastSquares>)> = vec![
        ("imfil", Box::new(ImplicitFiltering::default())),
        ("trf_forward", Box::new(TrustRegionReflective::default())),
        (
            "trf_central_1e-3",
            Box::new(TrustRegionReflective::new(TrustRegionReflectiveOptions {
                jacobian: FiniteDifference::Central,
                rel_step: Some(1e-3),
                ..Default::default()
            })),
        ),
    ];
    for (name, s) in &solvers {
        let res = s.minimize(&view, &[0.0, 0.0], &bounds).unwrap();
        eprintln!(
            "{name}: {} evaluations, {} iterations, stop: {}, error ({:.2e}, {:.2e})",
            res.evaluations,
            res.iterations,
            res.stop,
            res.p[0] - 0.0041,
            res.p[1] + 0.087
        );
        g.bench_with_input(BenchmarkId::new("fit", name), s, |b, s| {
            b.iter(|| s.minimize(black_box(&view), &[0.0, 0.0], &bounds).unwrap())
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
