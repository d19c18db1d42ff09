//! Quickstart: self-calibrating CT on the paper's appendix problem.
//!
//! The problem (Meyer et al., appendix): a 64 x 64 modified Shepp-Logan phantom, 180 fan-beam
//! views over 0:2:358 degrees with the source 2 image widths from the centre, an arc detector
//! with 91 rays, and 4 blocks of 45 views whose source angle and distance are off by unknown
//! amounts drawn from U(-0.125, 0.125) (degrees and image widths), plus 1% Gaussian noise.
//!
//! It reconstructs with the true geometry (the floor), with the nominal geometry (what one gets
//! without calibration), and with BCD (bounds +-0.25): tomocal's default (hybrid LSQR for the
//! image, variable-projection geometry steps with the common-distance scan) and, for comparison,
//! the paper's setting (hybrid LSQR + per-block implicit filtering + Anderson, 10 iterations).
//! It prints the per-iteration error table and writes the paper's five figures as PNG files into
//! `out/quickstart/` (or the folder given as the first argument).

#[path = "common/mod.rs"]
mod common;

use common::{line_plot, mosaic, out_dir, Series};
use std::time::Instant;
use tomocal::accel::{Anderson, NoAcceleration};
use tomocal::bcd::{Bcd, BcdOptions, BcdProblem, Progress};
use tomocal::io::write_png;
use tomocal::linear::{HybridLsqr, LinearProblem, LinearSolver};
use tomocal::nonlinear::ImplicitFiltering;
use tomocal::observe::NoObserver;
use tomocal::problem::TestProblemOptions;
use tomocal::Result;

fn main() {
    common::report(run());
}

fn run() -> Result<()> {
    let out = out_dir("out/quickstart")?;
    let start = Instant::now();
    let p = TestProblemOptions::appendix(5).build()?;
    let n = p.grid.nx();
    println!(
        "appendix problem: {n} x {n} image, {} views x {} rays, {} blocks, noise {:.3}",
        p.nominal.n_views(),
        p.nominal.n_rays(),
        p.layout.n_blocks(),
        p.noise_norm() / tomocal::linop::norm2(&p.b_exact)
    );

    // The floor: the same solver with the true geometry.
    let linear = HybridLsqr::default();
    let a_true = p.true_operator()?;
    let floor = linear.solve(
        &LinearProblem::new(&a_true, &p.b).with_x_true(&p.x_true),
        &mut NoObserver,
    )?;
    let floor_err = floor.info.at_stop.rel_error.unwrap_or(f64::NAN);

    // The paper's method, for comparison.
    let paper = Bcd::new(
        linear.clone(),
        ImplicitFiltering::default(),
        Anderson::default(),
    )
    .with_options(BcdOptions::paper())
    .run(&BcdProblem::from_test(&p), &mut NoObserver)?;

    // tomocal's default geometry step (variable projection with the common-distance scan).
    let bcd = Bcd::new(linear, ImplicitFiltering::default(), NoAcceleration::new()).with_options(
        BcdOptions {
            max_iter: 16,
            ..Default::default()
        },
    );
    let res = bcd.run(&BcdProblem::from_test(&p), &mut Progress)?;
    println!();
    println!("{res}");

    let first = res.history[0].errors.expect("truth known");
    let last = |r: &tomocal::bcd::BcdResult| {
        r.history
            .last()
            .and_then(|h| h.errors)
            .expect("truth known")
    };
    let (ours, theirs) = (last(&res), last(&paper));
    println!("| reconstruction | image error | R error | angle error | time (s) |");
    println!("|---|---|---|---|---|");
    println!("| true geometry (floor) | {floor_err:.4} | 0 | 0 | |");
    println!("| nominal geometry | {:.4} | 1 | 1 | |", first.image);
    println!(
        "| BCD, the paper's method (per-block imfil + Anderson) | {:.4} | {:.4} | {:.4} | {:.1} |",
        theirs.image,
        theirs.distance,
        theirs.angle,
        paper.elapsed.as_secs_f64()
    );
    println!(
        "| BCD, tomocal (its default) | {:.4} | {:.4} | {:.4} | {:.1} |",
        ours.image,
        ours.distance,
        ours.angle,
        res.elapsed.as_secs_f64()
    );
    println!();
    let (ta, td) = p.true_offsets_paper_units();
    println!("| block | angle offset (deg): true | estimated | distance offset (widths): true | estimated |");
    println!("|---|---|---|---|---|");
    for k in 0..p.layout.n_blocks() {
        println!(
            "| {k} | {:+.4} | {:+.4} | {:+.4} | {:+.4} |",
            ta[k],
            res.offsets[2 * k].to_degrees(),
            td[k],
            res.offsets[2 * k + 1] / p.width()
        );
    }

    // The paper's five figures.
    let window = (0.0, 1.0);
    write_png(out.join("1_true_image.png"), n, n, &p.x_true, Some(window))?;
    write_png(
        out.join("2_true_geometry.png"),
        n,
        n,
        &floor.x,
        Some(window),
    )?;
    write_png(
        out.join("3_initial_geometry.png"),
        n,
        n,
        &res.x_initial,
        Some(window),
    )?;
    write_png(out.join("4_after_bcd.png"), n, n, &res.x, Some(window))?;
    write_png(out.join("6_paper_method.png"), n, n, &paper.x, Some(window))?;
    let curve = |f: fn(&tomocal::bcd::TruthErrors) -> f64| -> Vec<(f64, f64)> {
        res.history
            .iter()
            .filter_map(|r| r.errors.map(|e| (r.iter as f64, f(&e))))
            .collect()
    };
    line_plot(
        &out.join("5_errors.png"),
        "BCD on the appendix problem",
        "iteration",
        "relative error",
        &[
            Series {
                label: "image",
                points: curve(|e| e.image),
            },
            Series {
                label: "parameters",
                points: curve(|e| e.combined),
            },
            Series {
                label: "distance R",
                points: curve(|e| e.distance),
            },
            Series {
                label: "angle",
                points: curve(|e| e.angle),
            },
        ],
        false,
    )?;
    mosaic(
        &out.join("mosaic.png"),
        n,
        &[&p.x_true, &floor.x, &res.x_initial, &paper.x, &res.x],
        window,
    )?;
    println!();
    println!(
        "wrote 1_true_image.png, 2_true_geometry.png, 3_initial_geometry.png, 4_after_bcd.png, \
         5_errors.png, 6_paper_method.png and mosaic.png (true | true geometry | nominal | paper's \
         BCD | tomocal's BCD) to {} in {:.1} s",
        out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
