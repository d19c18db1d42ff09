//! One accelerator step on vectors of length 65536 (a 256 x 256 image).
//!
//! `g` is a cheap diagonal affine map `g(x) = d .* x + c` (one fused pass, benched alone as
//! `g_only` so it can be subtracted: the budget is for the step *excluding* g).
//!
//! What is timed: consecutive steps of a running iteration, `x = acc.step(&mut g, &x)?.x`, as a
//! BCD driver makes them. Each batch starts from the same warmed-up state (cloned *outside* the
//! timing), makes one untimed step so that the allocator and the caches are in their steady state
//! (the returned iterate of the previous step is freed and its memory reused, as in a real run),
//! and then times [`STEPS`] steps. Anderson always has a full memory, so every timed step does a
//! downdate, an update, the condition check and the solve. The time per step includes `g`, the
//! checks for non-finite values, the allocation of the returned iterate and the freeing of the
//! previous one.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use std::hint::black_box;
use std::time::{Duration, Instant};
use tomocal::accel::{
    Anderson, AndersonOptions, CrossedSecant, FixedPointAccelerator, FixedPointMap, IronsTuck,
    NoAcceleration,
};
use tomocal::Result;

const N: usize = 256 * 256;
/// Timed steps per batch (after one untimed step from the cloned state).
const STEPS: u64 = 4;

/// Deterministic pseudo-random numbers in [0, 1) (SplitMix64).
fn uniform(seed: u64, n: usize) -> Vec<f64> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = s;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            (z >> 11) as f64 / (1u64 << 53) as f64
        })
        .collect()
}

fn warmed<A: FixedPointAccelerator + Clone>(
    mut acc: A,
    g: &mut FixedPointMap<'_>,
    steps: usize,
) -> (A, Vec<f64>) {
    let mut x = uniform(3, N);
    for _ in 0..steps {
        x = acc.step(g, &x).expect("warm-up step").x;
    }
    (acc, x)
}

/// Total time of `iters` steps of a running iteration from clones of `(acc, x0)`, see the
/// module docs. `check` sees every timed step's result outside the timing.
fn time_steps<A: FixedPointAccelerator + Clone>(
    acc: &A,
    x0: &[f64],
    g: &mut FixedPointMap<'_>,
    iters: u64,
    check: &dyn Fn(&tomocal::accel::AccelStep),
) -> Duration {
    let mut total = Duration::ZERO;
    let mut done = 0;
    while done < iters {
        let mut a = acc.clone();
        let mut x = a.step(g, x0).expect("untimed step").x;
        let k = STEPS.min(iters - done);
        let start = Instant::now();
        let mut last = None;
        for _ in 0..k {
            let mut s = black_box(a.step(g, &x).expect("timed step"));
            x = std::mem::take(&mut s.x);
            last = Some(s);
        }
        total += start.elapsed();
        if let Some(s) = &last {
            check(s);
        }
        done += k;
    }
    total
}

fn bench(c: &mut Criterion) {
    let d: Vec<f64> = uniform(1, N).iter().map(|u| 0.99 * u).collect();
    let cc = uniform(2, N);
    let mut g = |x: &[f64], out: &mut [f64]| -> Result<()> {
        for i in 0..x.len() {
            out[i] = d[i] * x[i] + cc[i];
        }
        Ok(())
    };
    let mut group = c.benchmark_group("accel_step_n65536");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(1));

    let x0 = uniform(4, N);
    let mut out = vec![0.0; N];
    group.bench_function("g_only", |b| {
        b.iter(|| {
            g(black_box(&x0), &mut out).unwrap();
            black_box(&out);
        })
    });

    let none = |_: &tomocal::accel::AccelStep| {};
    let (plain, x) = warmed(NoAcceleration::new(), &mut g, 2);
    group.bench_function("none", |b| {
        b.iter_custom(|iters| time_steps(&plain, &x, &mut g, iters, &none))
    });

    for depth in [3, 5, 10] {
        let aa = Anderson::new(AndersonOptions::default().with_depth(depth)).unwrap();
        let (aa, x) = warmed(aa, &mut g, depth + 3);
        assert_eq!(aa.stored(), depth, "warm-up must fill the memory");
        let full = move |s: &tomocal::accel::AccelStep| {
            assert_eq!(
                s.history_used, depth,
                "every timed step uses the full memory"
            );
            assert_eq!(s.columns_dropped, 0);
        };
        group.bench_with_input(BenchmarkId::new("anderson", depth), &depth, |b, _| {
            b.iter_custom(|iters| time_steps(&aa, &x, &mut g, iters, &full))
        });
    }

    let (cs, x) = warmed(CrossedSecant::default(), &mut g, 3);
    group.bench_function("crossed_secant", |b| {
        b.iter_custom(|iters| time_steps(&cs, &x, &mut g, iters, &none))
    });

    let (it, x) = warmed(IronsTuck::default(), &mut g, 1);
    group.bench_function("irons_tuck", |b| {
        b.iter_custom(|iters| time_steps(&it, &x, &mut g, iters, &none))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
