//! Quickstart: self-calibrating CT on the paper's appendix problem.
//!
//! The problem (Meyer et al., appendix): a 64 x 64 modified Shepp-Logan phantom, 180 fan-beam
//! views over 0:2:358 degrees with the source 2 image widths from the centre, an arc detector
//! with 91 rays, and 4 blocks of 45 views whose source angle and distance are off by unknown
//! amounts drawn from U(-0.125, 0.125) (degrees and image widths), plus 1% Gaussian noise. The
//! data are exact line integrals of the analytic phantom (as a scanner measures), not the
//! projector's product of the pixel image (the paper's inverse crime, `DataModel::SameGrid`).
//!
//! A common magnification and rotation of the whole fan (the gauge) leaves such data unchanged,
//! so BCD holds them at the nominal (`Gauge::Nominal`) and the results are scored gauge-free, as
//! the protocol of `docs/calibration.md` scores them; the fixed-frame errors are printed beside.
//!
//! It reconstructs with the true geometry (the floor), with the nominal geometry (what one gets
//! without calibration), and with BCD (bounds +-0.25): tomocal's default (hybrid LSQR for the
//! image, variable-projection geometry steps with the common-distance scan) and, for comparison,
//! the paper's setting (hybrid LSQR + per-block implicit filtering + Anderson, 10 iterations).
//! It prints the per-iteration error table and writes the paper's five figures as PNG files into
//! `out/quickstart/` (or the folder given as the first argument).

#[path = "common/mod.rs"]
mod common;

use common::out_dir;
use std::time::Instant;
use tomocal::accel::{Anderson, NoAcceleration};
use tomocal::bcd::{Bcd, BcdOptions, BcdProblem, Progress};
use tomocal::calibration::score;
use tomocal::linear::{HybridLsqr, LinearProblem, LinearSolver};
use tomocal::nonlinear::ImplicitFiltering;
use tomocal::observe::NoObserver;
use tomocal::plot::{Convergence, ImageFigure, Panels, ScaleBar};
use tomocal::problem::{DataModel, TestProblemOptions};
use tomocal::{Par, Result};

fn main() {
    common::report(run());
}

fn run() -> Result<()> {
    let out = out_dir("out/quickstart")?;
    let start = Instant::now();
    // Data as a scanner would measure them: exact line integrals of the analytic phantom, not the
    // projector's own product of its pixel image (which would hand BCD the gauge, see below).
    let p = TestProblemOptions {
        data: DataModel::ExactLineIntegrals,
        ..TestProblemOptions::appendix(5)
    }
    .build()?;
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
    // Scored as the protocol scores (docs/calibration.md): a common magnification and rotation of
    // the whole fan (the gauge) leaves exact data unchanged, so the errors that count are those
    // left once the similarity that best maps the estimate onto the truth is removed.
    let width = p.options.distance_perturbation;
    let ours_scored = score(
        &bcd.linear,
        &p,
        &res,
        width,
        res.elapsed.as_secs_f64(),
        Par::rayon(0),
    )?;
    let theirs_scored = score(
        &bcd.linear,
        &p,
        &paper,
        width,
        paper.elapsed.as_secs_f64(),
        Par::rayon(0),
    )?;
    println!(
        "| reconstruction | image error (gauge-free) | image error (fixed frame) | worst R error, gauge-free (widths) | worst angle error, gauge-free (deg) | gauge: scale, rotation (deg) | time (s) |"
    );
    println!("|---|---|---|---|---|---|---|");
    println!(
        "| true geometry (floor) | {:.4} | {floor_err:.4} | 0 | 0 | | |",
        ours_scored.floor_gauge_free
    );
    println!("| nominal geometry | | {:.4} | | | | |", first.image);
    for (name, o) in [
        (
            "BCD, the paper's method (per-block imfil + Anderson)",
            &theirs_scored,
        ),
        ("BCD, tomocal (its default)", &ours_scored),
    ] {
        println!(
            "| {name} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4}, {:+.4} | {:.1} |",
            o.image_gauge_free,
            o.image,
            o.gauge_distance_abs,
            o.gauge_angle_abs_deg,
            o.gauge_scale,
            o.gauge_rotation_deg,
            o.seconds
        );
    }
    println!(
        "success by the protocol's criterion (gauge-free image <= 1.1 x its floor, worst R error < 0.1 x the \
         perturbation width): paper {}, tomocal {}",
        theirs_scored.success, ours_scored.success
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

    // The paper's five figures, titled, with a colour bar and a scale bar, on one colour range.
    let (lo, hi) = (0.0, 1.0);
    let units = "attenuation (phantom units)";
    let figure = |file: &str, title: &str, x: &[f64]| -> Result<()> {
        ImageFigure::new(x, p.grid)
            .title(title)
            .units(units)
            .range(lo, hi)
            .scale_bar(ScaleBar::pixels())
            .write_png(out.join(file))
    };
    let images: [(&str, &str, &[f64]); 5] = [
        ("1_true_image.png", "1 true image", &p.x_true),
        ("2_true_geometry.png", "2 true geometry (floor)", &floor.x),
        (
            "3_initial_geometry.png",
            "3 nominal geometry",
            &res.x_initial,
        ),
        ("4_after_bcd.png", "4 BCD, tomocal's default", &res.x),
        ("6_paper_method.png", "6 BCD, the paper's method", &paper.x),
    ];
    let errors = [
        format!("{n} x {n} Shepp-Logan"),
        format!("image error {floor_err:.4}"),
        format!("image error {:.4}", first.image),
        format!(
            "gauge-free error {:.4}, {} records",
            ours_scored.image_gauge_free,
            res.history.len()
        ),
        format!(
            "gauge-free error {:.4}, {} records",
            theirs_scored.image_gauge_free,
            paper.history.len()
        ),
    ];
    for ((file, title, x), err) in images.iter().zip(&errors) {
        figure(file, &format!("{title}: {err}"), x)?;
    }
    let curve = |r: &tomocal::bcd::BcdResult,
                 f: fn(&tomocal::bcd::TruthErrors) -> f64|
     -> Vec<(usize, f64)> {
        r.history
            .iter()
            .filter_map(|h| h.errors.map(|e| (h.iter, f(&e))))
            .collect()
    };
    let final_gauge_free = vec![(res.history.len(), ours_scored.image_gauge_free)];
    Convergence::new("BCD on the appendix problem: relative errors in the fixed frame")
        .x_label("BCD record (1: the reconstruction with the nominal geometry)")
        .y_label("relative error (the gauge included)")
        .series("image", curve(&res, |e| e.image))
        .series("image, gauge-free (final)", final_gauge_free)
        .series("parameters", curve(&res, |e| e.combined))
        .series("distance R", curve(&res, |e| e.distance))
        .series("angle", curve(&res, |e| e.angle))
        .series("image, the paper's method", curve(&paper, |e| e.image))
        .floor(floor_err, &format!("image, true geometry ({floor_err:.4})"))
        .write_png(out.join("5_errors.png"))?;
    // The mosaic: the five images in the order of their file numbers, row-major.
    let mut mosaic = Panels::new(p.grid)
        .title("appendix problem: reconstructions (numbers as in the file names)")
        .units(units)
        .range(lo, hi)
        .columns(3);
    for (_, title, x) in &images {
        mosaic = mosaic.panel(title, x);
    }
    mosaic.write_png(out.join("mosaic.png"))?;
    println!();
    println!(
        "wrote 1_true_image.png, 2_true_geometry.png, 3_initial_geometry.png, 4_after_bcd.png, \
         5_errors.png, 6_paper_method.png and mosaic.png (panels 1, 2, 3 | 4, 6) to {} in {:.1} s",
        out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
