//! Projector benchmarks: matrix-free forward and adjoint, one view, sparse assembly and products.
//! 180 views (0:2:358 degrees), arc detector with round(sqrt(2) N) rays, R = 2 image widths.

use criterion::{criterion_group, criterion_main, BatchSize, BenchmarkId, Criterion};
use std::time::Duration;
use tomocal::geometry::ViewParams;
use tomocal::problem::TestProblemOptions;
use tomocal::projector::SparseProjector;
use tomocal::{LinearOperator, Par};

fn config() -> Criterion {
    Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(2))
}

fn projector(c: &mut Criterion) {
    let mut g = c.benchmark_group("projector");
    for n in [64usize, 128, 256] {
        let p = TestProblemOptions {
            n,
            ..Default::default()
        }
        .build()
        .unwrap();
        let a = p.nominal_operator().unwrap();
        let mut y = vec![0.0; a.nrows()];
        let mut x = vec![0.0; a.ncols()];
        g.bench_with_input(BenchmarkId::new("forward", n), &n, |b, _| {
            b.iter(|| a.apply(&p.x_true, &mut y, Par::rayon(0)))
        });
        g.bench_with_input(BenchmarkId::new("adjoint", n), &n, |b, _| {
            b.iter(|| a.apply_adjoint(&p.b, &mut x, Par::rayon(0)))
        });
        let vp = a.view_projector();
        let mut row = vec![0.0; vp.n_rays()];
        let view = ViewParams::from_degrees(33.3, 2.1 * n as f64);
        g.bench_with_input(BenchmarkId::new("one_view", n), &n, |b, _| {
            b.iter(|| vp.forward_view(&view, &p.x_true, &mut row).unwrap())
        });
        g.bench_with_input(BenchmarkId::new("sparse_build", n), &n, |b, _| {
            b.iter(|| SparseProjector::build(p.grid, &p.nominal, Par::rayon(0)).unwrap())
        });
        let s = SparseProjector::build(p.grid, &p.nominal, Par::rayon(0)).unwrap();
        g.bench_with_input(BenchmarkId::new("sparse_forward", n), &n, |b, _| {
            b.iter(|| s.apply(&p.x_true, &mut y, Par::rayon(0)))
        });
        g.bench_with_input(BenchmarkId::new("sparse_adjoint", n), &n, |b, _| {
            b.iter(|| s.apply_adjoint(&p.b, &mut x, Par::rayon(0)))
        });
        // the clone is made outside the timing (it copies and faults in the whole matrix)
        g.bench_with_input(BenchmarkId::new("sparse_transpose", n), &n, |b, _| {
            b.iter_batched(
                || s.clone(),
                |s| s.with_transpose(Par::rayon(0)).unwrap(),
                BatchSize::LargeInput,
            )
        });
        let st = s.clone().with_transpose(Par::rayon(0)).unwrap();
        g.bench_with_input(
            BenchmarkId::new("sparse_adjoint_transposed", n),
            &n,
            |b, _| b.iter(|| st.apply_adjoint(&p.b, &mut x, Par::rayon(0))),
        );
    }
    g.finish();
}

/// One view's Jacobian in (angle, distance): exact (one pass of the boundary-crossing moments per
/// ray) against the central differences it replaces (four single-view projections).
fn jacobian(c: &mut Criterion) {
    let mut g = c.benchmark_group("view_jacobian");
    for n in [64usize, 128, 256] {
        let p = TestProblemOptions {
            n,
            ..Default::default()
        }
        .build()
        .unwrap();
        let a = p.nominal_operator().unwrap();
        let vp = a.view_projector();
        let view = ViewParams::from_degrees(33.3, 2.1 * n as f64);
        let (mut dt, mut dr) = (vec![0.0; vp.n_rays()], vec![0.0; vp.n_rays()]);
        g.bench_with_input(BenchmarkId::new("exact", n), &n, |b, _| {
            b.iter(|| {
                vp.view_jacobian(&view, &p.x_true, &mut dt, &mut dr)
                    .unwrap()
            })
        });
        let (mut plus, mut minus) = (vec![0.0; vp.n_rays()], vec![0.0; vp.n_rays()]);
        let (ht, hr) = (1e-3, 0.1);
        g.bench_with_input(BenchmarkId::new("central_differences", n), &n, |b, _| {
            b.iter(|| {
                for (t, r, h, out) in [(ht, 0.0, ht, &mut dt), (0.0, hr, hr, &mut dr)] {
                    let up = ViewParams::new(view.angle + t, view.distance + r);
                    let down = ViewParams::new(view.angle - t, view.distance - r);
                    vp.forward_view(&up, &p.x_true, &mut plus).unwrap();
                    vp.forward_view(&down, &p.x_true, &mut minus).unwrap();
                    for j in 0..out.len() {
                        out[j] = (plus[j] - minus[j]) / (2.0 * h);
                    }
                }
            })
        });
    }
    g.finish();
}

criterion_group! { name = benches; config = config(); targets = projector, jacobian }
criterion_main!(benches);
