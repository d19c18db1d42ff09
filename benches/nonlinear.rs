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

    // The real per-view fit: one view of an N = 256 test problem (362 rays), exact Siddon
    // projection of the phantom through `ViewProjector::forward_view` for every evaluation.
    let prob = tomocal::problem::TestProblemOptions {
        n: 256,
        angles_deg: vec![40.0],
        n_blocks: 1,
        noise_level: 0.0,
        seed: 3,
        ..Default::default()
    }
    .build()
    .unwrap();
    let vp = tomocal::projector::ViewProjector::new(prob.grid, *prob.nominal.detector()).unwrap();
    let mut b = vec![0.0; vp.n_rays()];
    vp.forward_view(&prob.truth.views()[0], &prob.x_true, &mut b)
        .unwrap();
    let view = OneView {
        vp,
        nominal: prob.nominal.views()[0],
        x: prob.x_true.clone(),
        b,
    };
    let bounds = prob.bounds.clone();
    let mut g = c.benchmark_group("nonlinear_view_fit_n256");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(2));
    let mut r = vec![0.0; view.b.len()];
    g.bench_function("forward_view_eval", |bch| {
        bch.iter(|| view.eval(black_box(&[0.001, 0.5]), &mut r).unwrap())
    });
    for (name, s) in &solvers {
        let res = s.minimize(&view, &[0.0, 0.0], &bounds).unwrap();
        eprintln!(
            "N=256 {name}: {} evaluations, stop: {}, p {:?} vs true {:?}",
            res.evaluations, res.stop, res.p, prob.true_offsets
        );
        g.bench_with_input(BenchmarkId::new("fit", name), s, |bch, s| {
            bch.iter(|| s.minimize(black_box(&view), &[0.0, 0.0], &bounds).unwrap())
        });
    }
    g.finish();
}

struct OneView {
    vp: tomocal::projector::ViewProjector,
    nominal: tomocal::geometry::ViewParams,
    x: Vec<f64>,
    b: Vec<f64>,
}

impl Residuals for OneView {
    fn dims(&self) -> (usize, usize) {
        (2, self.b.len())
    }
    fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
        let v = tomocal::geometry::ViewParams::new(
            self.nominal.angle + p[0],
            self.nominal.distance + p[1],
        );
        self.vp.forward_view(&v, &self.x, r)?;
        for (ri, bi) in r.iter_mut().zip(&self.b) {
            *ri -= bi;
        }
        Ok(())
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
