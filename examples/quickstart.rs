//! Quickstart: build the paper's appendix problem and look at it.
//!
//! The problem (Meyer et al., appendix): a 64 x 64 modified Shepp-Logan phantom, 180 fan-beam
//! views over 0:2:358 degrees with the source 2 image widths from the centre, an arc detector
//! with 91 rays, and 4 blocks of 45 views whose source angle and distance are off by unknown
//! amounts drawn from U(-0.125, 0.125) (degrees and image widths), plus 1% Gaussian noise.
//!
//! It prints a summary and writes the phantom and both sinograms as PNG files into
//! `out/quickstart/` (or the folder given as the first argument).

use std::path::PathBuf;
use std::time::Instant;
use tomocal::io::write_png;
use tomocal::linop::norm2;
use tomocal::problem::TestProblemOptions;
use tomocal::projector::SparseProjector;
use tomocal::{LinearOperator, Par, Result};

fn main() -> Result<()> {
    let out = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "out/quickstart".into()),
    );
    std::fs::create_dir_all(&out).map_err(|e| tomocal::Error::Io {
        path: out.display().to_string(),
        message: e.to_string(),
    })?;

    let t = Instant::now();
    let p = TestProblemOptions::appendix(5).build()?;
    let built = t.elapsed();
    let t = Instant::now();
    let a = SparseProjector::build(p.grid, &p.truth, Par::rayon(0))?;
    let assembled = t.elapsed();

    let n_views = p.nominal.n_views();
    let n_rays = p.nominal.n_rays();
    println!("tomocal quickstart: the paper's appendix problem (seed 5)");
    println!();
    println!("| quantity | value |");
    println!("|---|---|");
    println!("| image | {0} x {0} pixels |", p.grid.nx());
    println!("| views x rays | {n_views} x {n_rays} (arc detector) |");
    println!(
        "| system matrix | {} x {}, {} nonzeros ({:.2}% dense) |",
        a.nrows(),
        a.ncols(),
        a.nnz(),
        100.0 * a.nnz() as f64 / (a.nrows() * a.ncols()) as f64
    );
    println!(
        "| noise level ||eta|| / ||b_exact|| | {:.6} |",
        p.noise_norm() / norm2(&p.b_exact)
    );
    println!(
        "| parameter blocks | {} of {} views |",
        p.layout.n_blocks(),
        p.layout.block_size()
    );
    println!(
        "| time | problem {:.1} ms, sparse assembly {:.1} ms |",
        built.as_secs_f64() * 1e3,
        assembled.as_secs_f64() * 1e3
    );
    println!();
    let (ang, dist) = p.true_offsets_paper_units();
    println!("| block | views | angle offset (deg) | distance offset (image widths) |");
    println!("|---|---|---|---|");
    for k in 0..p.layout.n_blocks() {
        let v = p.layout.views_of(k);
        println!(
            "| {k} | {}..{} | {:+.5} | {:+.5} |",
            v.start,
            v.end - 1,
            ang[k],
            dist[k]
        );
    }

    // What the perturbation does to the data: the misfit of the nominal geometry.
    let nominal = p.nominal_operator()?;
    let mut b_nominal = vec![0.0; p.b.len()];
    nominal.apply(&p.x_true, &mut b_nominal, Par::rayon(0));
    let misfit: f64 = b_nominal
        .iter()
        .zip(&p.b_exact)
        .map(|(u, v)| (u - v).powi(2))
        .sum();
    println!();
    println!(
        "relative data change from the geometry error: ||A(nominal) x - A(true) x|| / ||A(true) x|| = {:.4} \
         (the noise is 0.01)",
        misfit.sqrt() / norm2(&p.b_exact)
    );

    let n = p.grid.nx();
    write_png(out.join("phantom.png"), n, n, &p.x_true, Some((0.0, 1.0)))?;
    write_png(out.join("sinogram.png"), n_views, n_rays, &p.b, None)?;
    write_png(
        out.join("sinogram_nominal.png"),
        n_views,
        n_rays,
        &b_nominal,
        None,
    )?;
    tomocal::io::write_npy(out.join("sinogram.npy"), &[n_views, n_rays], &p.b)?;
    println!();
    println!(
        "wrote phantom.png, sinogram.png (rows = views), sinogram_nominal.png and sinogram.npy to {}",
        out.display()
    );
    Ok(())
}
