//! Why the paper's geometry step fails on the appendix problem: the per-block data misfit
//! `||A_k(theta_k + dtheta, R_k + dR) x - b_k||` along the angle and the distance offsets, against
//! the first image (reconstructed with the nominal geometry) and against the true image.
//!
//! ```text
//! cargo run --release --example misfit_landscape -- [SEED]     (default 5)
//! ```
//!
//! Prints, per block, the misfit on 17 points over the bounds (+-0.25 degrees, +-0.25 image
//! widths). The figures quoted in docs/calibration.md ("Why the paper's step fails") come from
//! seed 5.

use tomocal::geometry::ViewParams;
use tomocal::linear::{HybridLsqr, LinearProblem, LinearSolver};
use tomocal::observe::NoObserver;
use tomocal::problem::{TestProblem, TestProblemOptions};
use tomocal::projector::{MatrixFreeProjector, ViewProjector};
use tomocal::{Error, Result};

/// The data misfit of block `k` for image `x` with offsets `(dt, dr)` added to its nominal views.
fn block_misfit(
    kernel: &ViewProjector,
    p: &TestProblem,
    k: usize,
    x: &[f64],
    (dt, dr): (f64, f64),
) -> Result<f64> {
    let n_rays = kernel.n_rays();
    let mut out = vec![0.0; n_rays];
    let mut s = 0.0;
    for v in p.layout.views_of(k) {
        let nominal = p.nominal.views()[v];
        let view = ViewParams::new(nominal.angle + dt, nominal.distance + dr);
        kernel.forward_view(&view, x, &mut out)?;
        s += out
            .iter()
            .zip(&p.b[v * n_rays..(v + 1) * n_rays])
            .map(|(o, b)| (o - b).powi(2))
            .sum::<f64>();
    }
    Ok(s.sqrt())
}

fn main() -> Result<()> {
    let seed: u64 = match std::env::args().nth(1) {
        None => 5,
        Some(s) => s.parse().map_err(|_| Error::InvalidOption {
            option: "SEED",
            value: s.clone(),
            expected: "an integer seed",
        })?,
    };
    let p = TestProblemOptions::appendix(seed).build()?;
    let w = p.width();
    let (ta, td) = p.true_offsets_paper_units();
    let nominal = MatrixFreeProjector::new(p.grid, p.nominal.clone())?;
    let first = HybridLsqr::default().solve(
        &LinearProblem::new(&nominal, &p.b).with_x_true(&p.x_true),
        &mut NoObserver,
    )?;
    println!(
        "appendix seed {seed}: first image (nominal geometry) error {:.4}",
        first.info.at_stop.rel_error.unwrap_or(f64::NAN)
    );
    let kernel = ViewProjector::new(p.grid, *p.nominal.detector())?;
    let grid = |scale: f64| (-8..=8).map(move |i| i as f64 * scale / 8.0);
    let line = |x: &[f64], offsets: &mut dyn Iterator<Item = (f64, f64)>, k: usize| {
        offsets
            .map(|o| block_misfit(&kernel, &p, k, x, o).map(|m| format!("{m:.2}")))
            .collect::<Result<Vec<_>>>()
            .map(|v| v.join(" "))
    };
    for k in 0..p.layout.n_blocks() {
        let dr_true = td[k] * w;
        println!(
            "\nblock {k}: true offsets {:+.4} degrees, {:+.4} widths",
            ta[k], td[k]
        );
        println!("  dR from -0.25 to +0.25 widths (angle nominal):");
        let mut dr = grid(0.25).map(|s| (0.0, s * w));
        println!("    first image: {}", line(&first.x, &mut dr, k)?);
        println!("  dtheta from -0.25 to +0.25 degrees (dR at its true value):");
        let mut dt = grid(0.25).map(|s| (s.to_radians(), dr_true));
        println!("    first image: {}", line(&first.x, &mut dt, k)?);
        let mut dt = grid(0.25).map(|s| (s.to_radians(), dr_true));
        println!("    true image:  {}", line(&p.x_true, &mut dt, k)?);
    }
    Ok(())
}
