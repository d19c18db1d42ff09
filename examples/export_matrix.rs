//! Writes the sparse projection matrix of the Shepp–Logan benchmark problem (180 views, true
//! geometry, 1% noise) as CSR arrays in `.npy` files, for `benches/peers/scipy_lsqr.py`.
//!
//! ```sh
//! cargo run --release --example export_matrix -- 128 /tmp/tomocal_n128
//! ```
//!
//! Files in the output folder: `indptr.npy`, `indices.npy`, `data.npy`, `shape.npy`
//! (`[rows, cols]`), `b.npy` and `x_true.npy`. Integer arrays are stored as `f64` (exact below
//! 2⁵³), since [`tomocal::io::write_npy`] writes `f64` only.

use std::path::PathBuf;
use tomocal::io::write_npy;
use tomocal::problem::TestProblemOptions;
use tomocal::projector::SparseProjector;
use tomocal::{Error, Par};

fn main() -> Result<(), Error> {
    let mut args = std::env::args().skip(1);
    let n: usize = args
        .next()
        .map(|s| s.parse().expect("N must be an integer"))
        .unwrap_or(128);
    let dir = PathBuf::from(
        args.next()
            .unwrap_or_else(|| format!("target/export_matrix_n{n}")),
    );
    std::fs::create_dir_all(&dir).map_err(|e| Error::InvalidOption {
        option: "output folder",
        value: format!("{}: {e}", dir.display()),
        expected: "a writable folder",
    })?;
    let tp = TestProblemOptions {
        n,
        ..Default::default()
    }
    .build()?;
    let sp = SparseProjector::build(tp.grid, &tp.truth, Par::rayon(0))?;
    let a = sp.matrix();
    let to_f64 = |v: &[u32]| v.iter().map(|&i| f64::from(i)).collect::<Vec<_>>();
    let indptr = to_f64(a.indptr().raw_storage());
    write_npy(dir.join("indptr.npy"), &[indptr.len()], &indptr)?;
    let indices = to_f64(a.indices());
    write_npy(dir.join("indices.npy"), &[indices.len()], &indices)?;
    write_npy(dir.join("data.npy"), &[a.nnz()], a.data())?;
    let shape = [a.rows() as f64, a.cols() as f64];
    write_npy(dir.join("shape.npy"), &[2], &shape)?;
    write_npy(dir.join("b.npy"), &[tp.b.len()], &tp.b)?;
    write_npy(dir.join("x_true.npy"), &[tp.x_true.len()], &tp.x_true)?;
    println!(
        "N = {n}: {} x {} CSR matrix, {} nonzeros, written to {}",
        a.rows(),
        a.cols(),
        a.nnz(),
        dir.display()
    );
    Ok(())
}
