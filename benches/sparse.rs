//! Sparse products against the memory-bandwidth bound, in one run.
//!
//! For each N (`TOMOCAL_BENCH_N`, a comma-separated list; default `256,512`) on the test problem
//! (180 views over 0:2:358 degrees, arc detector with round(sqrt(2) N) rays, R = 2 image widths),
//! the f64/u32 CSR (`SparseProjector` with its transpose) and the compact storage
//! (`CompactProjector`, f32 weights and u16 column steps, with its transpose) are timed for the
//! forward product and the transposed adjoint, single-threaded (`Par::Seq`) and on the rayon pool
//! (`par2`: `Par::rayon(0)`, two threads on the project's machine), next to a streaming read (a
//! sum of `u64` words) and a copy (`copy_from_slice`) of a buffer as large as the f64 matrix,
//! split over the pool's threads for `par2`.
//!
//! Bytes moved per product: the matrix's arrays (weights, indices, pointers; for the adjoint the
//! stored transpose's), plus the input vector read once and the output written once, the least
//! any product must move. Criterion reports them as throughput (`--output-format bencher`
//! does not show it; the default format does). After criterion, a summary on stderr times every
//! operation in turn, 11 rounds, and prints medians with the bound `bytes / copy bandwidth`
//! (copy bandwidth = 2 x buffer bytes / copy time: read and write) and the ratio time / bound.
//!
//! ```text
//! cargo bench --bench sparse
//! TOMOCAL_BENCH_N=256 cargo bench --bench sparse -- --noplot
//! ```

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::hint::black_box;
use std::time::{Duration, Instant};
use tomocal::problem::{TestProblem, TestProblemOptions};
use tomocal::projector::{CompactProjector, SparseProjector};
use tomocal::{LinearOperator, Par};

fn config() -> Criterion {
    Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(2))
}

fn sizes() -> Vec<usize> {
    std::env::var("TOMOCAL_BENCH_N")
        .unwrap_or_else(|_| "256,512".into())
        .split(',')
        .map(|s| {
            s.trim()
                .parse()
                .expect("TOMOCAL_BENCH_N: sizes such as 256,512")
        })
        .collect()
}

/// The operators of one size, with the bytes each product moves.
struct Case {
    n: usize,
    p: TestProblem,
    f64: SparseProjector,
    compact: CompactProjector,
    /// f64 matrix bytes (A alone, A^T alone), compact (A alone, A^T alone).
    bytes: [usize; 4],
    /// The streaming buffers, each as large as the f64 matrix `A`.
    src: Vec<u64>,
    dst: Vec<u64>,
}

impl Case {
    fn new(n: usize) -> Self {
        let p = TestProblemOptions {
            n,
            ..Default::default()
        }
        .build()
        .unwrap();
        let plain = SparseProjector::build(p.grid, &p.nominal, Par::rayon(0)).unwrap();
        let a64 = plain.storage_bytes();
        let alone = CompactProjector::from_sparse(&plain, Par::rayon(0)).unwrap();
        let a32 = alone.storage_bytes();
        let f64 = plain.with_transpose(Par::rayon(0)).unwrap();
        let t64 = f64.storage_bytes() - a64;
        let compact = alone.with_transpose(Par::rayon(0)).unwrap();
        let t32 = compact.storage_bytes() - a32;
        let words = a64 / 8;
        let src: Vec<u64> = (0..words as u64).collect();
        let dst = vec![0u64; words];
        Self {
            n,
            p,
            f64,
            compact,
            bytes: [a64, t64, a32, t32],
            src,
            dst,
        }
    }

    /// Bytes a product moves: the matrix's, plus x read once and y written once (8 bytes each).
    fn moved(&self, matrix_bytes: usize) -> usize {
        matrix_bytes + 8 * (self.f64.nrows() + self.f64.ncols())
    }
}

/// `sum` of the words, split over the pool's threads when `par` is `Rayon`.
fn stream_read(src: &[u64], par: Par) -> u64 {
    let sum = |s: &[u64]| s.iter().fold(0u64, |a, &w| a.wrapping_add(w));
    match par {
        Par::Seq => sum(src),
        Par::Rayon(_) => {
            use rayon::prelude::*;
            let k = rayon::current_num_threads().max(1);
            src.par_chunks(src.len().div_ceil(k).max(1))
                .map(sum)
                .reduce(|| 0, u64::wrapping_add)
        }
    }
}

fn stream_copy(src: &[u64], dst: &mut [u64], par: Par) {
    match par {
        Par::Seq => dst.copy_from_slice(src),
        Par::Rayon(_) => {
            use rayon::prelude::*;
            let k = src
                .len()
                .div_ceil(rayon::current_num_threads().max(1))
                .max(1);
            dst.par_chunks_mut(k)
                .zip(src.par_chunks(k))
                .for_each(|(d, s)| d.copy_from_slice(s));
        }
    }
}

/// The operations timed, by name: what each moves, and a closure running it once.
type Op<'a> = (String, usize, Box<dyn FnMut() + 'a>);

fn ops<'a>(c: &'a mut Case, par: Par, tag: &str) -> Vec<Op<'a>> {
    let [a64, t64, a32, t32] = c.bytes;
    let (m64_f, m64_a, m32_f, m32_a) = (c.moved(a64), c.moved(t64), c.moved(a32), c.moved(t32));
    let buf = c.src.len() * 8;
    let (rows, cols) = (c.f64.nrows(), c.f64.ncols());
    let (x, b) = (&c.p.x_true, &c.p.b);
    let (f64op, cop) = (&c.f64, &c.compact);
    let (src, dst) = (&c.src, &mut c.dst);
    let (mut y1, mut y2) = (vec![0.0; rows], vec![0.0; rows]);
    let (mut x1, mut x2) = (vec![0.0; cols], vec![0.0; cols]);
    vec![
        (
            format!("read_{tag}"),
            buf,
            Box::new(move || {
                black_box(stream_read(src, par));
            }),
        ),
        (
            format!("copy_{tag}"),
            2 * buf,
            Box::new(move || stream_copy(src, dst, par)),
        ),
        (
            format!("f64_forward_{tag}"),
            m64_f,
            Box::new(move || f64op.apply(x, &mut y1, par)),
        ),
        (
            format!("f64_adjoint_{tag}"),
            m64_a,
            Box::new(move || f64op.apply_adjoint(b, &mut x1, par)),
        ),
        (
            format!("compact_forward_{tag}"),
            m32_f,
            Box::new(move || cop.apply(x, &mut y2, par)),
        ),
        (
            format!("compact_adjoint_{tag}"),
            m32_a,
            Box::new(move || cop.apply_adjoint(b, &mut x2, par)),
        ),
    ]
}

fn median(mut t: Vec<f64>) -> f64 {
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

/// Every operation in turn, 11 rounds; medians, the bound and the ratio, on stderr.
fn summary(c: &mut Case, par: Par, tag: &str) {
    let n = c.n;
    let (nnz, nrows) = (c.f64.nnz(), c.f64.nrows());
    let mut ops = ops(c, par, tag);
    let mut times = vec![Vec::new(); ops.len()];
    for _ in 0..11 {
        for (k, (_, _, f)) in ops.iter_mut().enumerate() {
            let t = Instant::now();
            f();
            times[k].push(t.elapsed().as_secs_f64());
        }
    }
    let med: Vec<f64> = times.into_iter().map(median).collect();
    let copy_bw = ops[1].1 as f64 / med[1];
    let read_bw = ops[0].1 as f64 / med[0];
    eprintln!(
        "\nN = {n} ({nnz} nonzeros, {nrows} rays), {tag}: read {:.2} GB/s, copy {:.2} GB/s (read + \
         write)",
        read_bw / 1e9,
        copy_bw / 1e9
    );
    eprintln!(
        "| product | bytes moved | median | GB/s | bound (copy) | ratio | ratio to read bound |"
    );
    for (k, (name, bytes, _)) in ops.iter().enumerate().skip(2) {
        let bound = *bytes as f64 / copy_bw;
        eprintln!(
            "| {name} | {:.1} MB ({:.2} B/nnz) | {:.2} ms | {:.2} | {:.2} ms | {:.2} | {:.2} |",
            *bytes as f64 / 1e6,
            *bytes as f64 / nnz as f64,
            med[k] * 1e3,
            *bytes as f64 / med[k] / 1e9,
            bound * 1e3,
            med[k] / bound,
            med[k] / (*bytes as f64 / read_bw),
        );
    }
}

fn sparse(cr: &mut Criterion) {
    for n in sizes() {
        let mut case = Case::new(n);
        for (par, tag) in [(Par::Seq, "seq"), (Par::rayon(0), "par2")] {
            {
                let mut g = cr.benchmark_group(format!("sparse/{n}"));
                for (name, bytes, mut f) in ops(&mut case, par, tag) {
                    g.throughput(Throughput::Bytes(bytes as u64));
                    g.bench_function(BenchmarkId::from_parameter(name), |b| b.iter(&mut f));
                }
                g.finish();
            }
            summary(&mut case, par, tag);
        }
    }
}

criterion_group! { name = benches; config = config(); targets = sparse }
criterion_main!(benches);
