//! The sparse matrix in its two storages, side by side: assembly and transpose times, bytes per
//! nonzero, the accuracy cost of `f32` weights and the products' speed.
//!
//! ```text
//! cargo run --release --example sparse_storage -- 64 256 1024
//! ```
//!
//! For each image side N (the test problem: 180 views over 0:2:358 degrees, an arc detector with
//! round(sqrt(2) N) rays, R = 2 image widths, the modified Shepp-Logan phantom) it prints, single
//! threaded (`Par::Seq`) unless marked `2t` (`Par::rayon(0)` on the machine's threads):
//! - `assembly` / `transpose`: `SparseProjector::build` and `with_transpose` (f64/u32 CSR), and
//!   the compact `CompactProjector::build` and its `with_transpose`;
//! - bytes per nonzero of `A` alone;
//! - the largest relative error, entry by entry, of `A x` (x the phantom) and of `A^T y`
//!   (y = A x) of the compact matrix against the f64 one, and the same over the 2-norm;
//! - median times of 5 forward and 5 (transposed) adjoint products of each, and of 3 adjoints
//!   without the stored transpose (a scatter into partial images).

use std::time::Instant;
use tomocal::linop::norm2;
use tomocal::problem::TestProblemOptions;
use tomocal::projector::{CompactProjector, SparseProjector};
use tomocal::{LinearOperator, Par};

fn secs<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let t = Instant::now();
    let r = f();
    (r, t.elapsed().as_secs_f64())
}

fn median_of(k: usize, mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..k).map(|_| secs(&mut f).1).collect();
    t.sort_by(f64::total_cmp);
    t[k / 2]
}

/// Largest `|a - b| / |b|` over entries with `b != 0`, and `||a - b|| / ||b||`.
fn rel_errors(a: &[f64], b: &[f64]) -> (f64, f64) {
    let entry = a
        .iter()
        .zip(b)
        .filter(|(_, v)| **v != 0.0)
        .map(|(u, v)| ((u - v) / v).abs())
        .fold(0.0, f64::max);
    let diff: Vec<f64> = a.iter().zip(b).map(|(u, v)| u - v).collect();
    (entry, norm2(&diff) / norm2(b))
}

fn main() -> tomocal::Result<()> {
    let sizes: Vec<usize> = std::env::args()
        .skip(1)
        .map(|a| a.parse().expect("image sides, e.g. 64 256"))
        .collect();
    let sizes = if sizes.is_empty() {
        vec![64, 256]
    } else {
        sizes
    };
    for n in sizes {
        let p = TestProblemOptions {
            n,
            ..Default::default()
        }
        .build()?;
        let seq = Par::Seq;
        let (a, t_build) = secs(|| SparseProjector::build(p.grid, &p.nominal, seq));
        let a = a?;
        let nnz = a.nnz();
        let (rows, cols) = (a.nrows(), a.ncols());
        let bytes_f64 = a.storage_bytes() as f64 / nnz as f64;
        // the adjoint without a stored transpose (a scatter into partial images), y = data
        let mut xb = vec![0.0; cols];
        let scatter64 = median_of(3, || a.apply_adjoint(&p.b, &mut xb, seq));
        // the clones are made outside the timings
        let copy = a.clone();
        let (at, t_tr) = secs(|| copy.with_transpose(seq));
        drop(at?);
        let copy = a.clone();
        let (at, t_tr2) = secs(|| copy.with_transpose(Par::rayon(0)));
        let at = at?;
        drop(a);
        let (c, t_cbuild) = secs(|| CompactProjector::build(p.grid, &p.nominal, seq));
        let c = c?;
        let bytes_c = c.storage_bytes() as f64 / nnz as f64;
        let scatter32 = median_of(3, || c.apply_adjoint(&p.b, &mut xb, seq));
        let (ct, t_ctr) = secs(|| c.with_transpose(seq));
        let ct = ct?;
        println!(
            "N {n}: {nnz} nonzeros, {rows} x {cols}; f64: assembly {t_build:.3} s, transpose \
             {t_tr:.3} s ({:.2}x), 2t {t_tr2:.3} s, {bytes_f64:.2} B/nnz; compact: assembly \
             {t_cbuild:.3} s, transpose {t_ctr:.3} s ({:.2}x), {bytes_c:.2} B/nnz",
            t_tr / t_build,
            t_ctr / t_cbuild
        );
        let x = &p.x_true;
        let (mut y64, mut y32) = (vec![0.0; rows], vec![0.0; rows]);
        at.apply(x, &mut y64, seq);
        ct.apply(x, &mut y32, seq);
        let (fe, fn_) = rel_errors(&y32, &y64);
        let (mut b64, mut b32) = (vec![0.0; cols], vec![0.0; cols]);
        at.apply_adjoint(&y64, &mut b64, seq);
        ct.apply_adjoint(&y64, &mut b32, seq);
        let (ae, an) = rel_errors(&b32, &b64);
        println!(
            "N {n}: f32 weights: A x max entry error {fe:.2e} (norm {fn_:.2e}), A^T y max entry \
             error {ae:.2e} (norm {an:.2e})"
        );
        let fwd64 = median_of(5, || at.apply(x, &mut y64, seq));
        let fwd32 = median_of(5, || ct.apply(x, &mut y32, seq));
        let adj64 = median_of(5, || at.apply_adjoint(&y64, &mut b64, seq));
        let adj32 = median_of(5, || ct.apply_adjoint(&y64, &mut b32, seq));
        println!(
            "N {n}: products (median of 5): forward f64 {:.1} ms, compact {:.1} ms ({:.2}x); \
             adjoint (transposed) f64 {:.1} ms, compact {:.1} ms ({:.2}x); adjoint without the \
             transpose (median of 3) f64 {:.1} ms, compact {:.1} ms",
            fwd64 * 1e3,
            fwd32 * 1e3,
            fwd64 / fwd32,
            adj64 * 1e3,
            adj32 * 1e3,
            adj64 / adj32,
            scatter64 * 1e3,
            scatter32 * 1e3
        );
    }
    Ok(())
}
