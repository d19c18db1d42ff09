//! The success-rate protocol of `tomocal::calibration`: BCD on many random draws of several
//! problem families, tomocal's default method against the paper's.
//!
//! ```text
//! cargo run --release --example calibration_benchmark -- [--seeds S] [--families a,b,...]
//!     [--methods tomocal,no-scan,no-outliers,paper] [--first-seed K] [--records R] [--out DIR]
//! ```
//!
//! Families: `appendix` (the paper's appendix example, N = 64, 4 blocks), `pv64` / `pv128`
//! (per-view U(-0.25, 0.25) at N = 64 / 128), `pv64w` / `pv128w` (per-view U(-0.5, 0.5)),
//! `spine128` (the spine image at N = 128, per-view U(-0.25, 0.25); needs
//! `../shared/data/spine_256.npy`), `small` (the appendix at N = 32), `sl64` / `sl128` / `sl256`
//! (Shepp-Logan, 4 blocks, U(-0.25, 0.25), the paper's default test problem, at N = 64 / 128 /
//! 256). Methods: `tomocal` (the
//! default: variable projection with the common-distance scan and the outlier search, no
//! acceleration, `--records` records, default 16), `no-scan` (without the scan), `no-outliers`
//! (without the outlier search), `paper` (per-block implicit filtering with Anderson, the paper's
//! appendix setting, 10 records). All use hybrid LSQR with its defaults for the image. Writes `table.md`,
//! `outcomes.csv` and `ratio.png` (image error over the floor per draw, as box plots) into
//! `results/calibration/` or `--out DIR`.

#[path = "common/mod.rs"]
mod common;

use common::{box_plot, load_spine};
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;
use tomocal::accel::{Anderson, NoAcceleration};
use tomocal::bcd::{Bcd, BcdOptions, GeometryStep, VarProOptions};
use tomocal::calibration::{run_family, Family, SeedOutcome, Summary};
use tomocal::linear::HybridLsqr;
use tomocal::nonlinear::ImplicitFiltering;
use tomocal::problem::PhantomChoice;
use tomocal::{Error, Result};

/// Shepp-Logan, 4 blocks, the default test problem (offsets U(-0.25, 0.25), bounds +-1 image
/// width and +-1 degree) at size `n`.
fn four_blocks(n: usize) -> Family {
    Family {
        name: format!("Shepp-Logan 4 blocks U(+-0.25) N={n}"),
        options: tomocal::problem::TestProblemOptions {
            n,
            ..Default::default()
        },
    }
}

fn family(name: &str) -> Result<Family> {
    Ok(match name {
        "appendix" => Family::appendix(),
        "small" => Family::appendix().with_size(32),
        "pv64" => Family::per_view(64, 0.5),
        "pv128" => Family::per_view(128, 0.5),
        "pv64w" => Family::per_view(64, 1.0),
        "sl64" => four_blocks(64),
        "sl128" => four_blocks(128),
        "sl256" => four_blocks(256),
        "pv128w" => Family::per_view(128, 1.0),
        "spine128" => {
            let spine = load_spine(Path::new(common::SPINE_DEFAULT), 128)?;
            Family::per_view(128, 0.5).with_phantom("spine", PhantomChoice::Image(spine))
        }
        other => {
            return Err(Error::InvalidOption {
                option: "--families",
                value: other.into(),
                expected:
                    "appendix, small, pv64, pv128, pv64w, pv128w, spine128, sl64, sl128, sl256",
            })
        }
    })
}

fn run(
    method: &str,
    fam: &Family,
    seeds: std::ops::Range<u64>,
    records: usize,
) -> Result<Vec<SeedOutcome>> {
    let options = |geometry_step| BcdOptions {
        max_iter: records,
        geometry_step,
        ..Default::default()
    };
    let linear = HybridLsqr::default();
    match method {
        "tomocal" => run_family(
            &Bcd::new(linear, ImplicitFiltering::default(), NoAcceleration::new())
                .with_options(options(GeometryStep::default())),
            fam,
            seeds.clone(),
        ),
        "no-scan" => run_family(
            &Bcd::new(linear, ImplicitFiltering::default(), NoAcceleration::new()).with_options(
                options(GeometryStep::VariableProjection(VarProOptions {
                    scan: None,
                    ..Default::default()
                })),
            ),
            fam,
            seeds.clone(),
        ),
        "no-outliers" => run_family(
            &Bcd::new(linear, ImplicitFiltering::default(), NoAcceleration::new()).with_options(
                options(GeometryStep::VariableProjection(VarProOptions {
                    outliers: None,
                    ..Default::default()
                })),
            ),
            fam,
            seeds.clone(),
        ),
        "paper" => run_family(
            &Bcd::new(linear, ImplicitFiltering::default(), Anderson::default())
                .with_options(BcdOptions::paper()),
            fam,
            seeds.clone(),
        ),
        other => Err(Error::InvalidOption {
            option: "--methods",
            value: other.into(),
            expected: "tomocal, no-scan, no-outliers, paper",
        }),
    }
}

fn main() {
    common::report(benchmark());
}

fn benchmark() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let flag = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1).cloned())
    };
    let first: u64 = flag("--first-seed")
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let records: usize = flag("--records").map_or(Ok(16), |s| match s.parse() {
        Ok(r) if r > 0 => Ok(r),
        _ => Err(Error::InvalidOption {
            option: "--records",
            value: s.clone(),
            expected: "a positive number of records",
        }),
    })?;
    let seeds: u64 = flag("--seeds").map_or(Ok(20), |s| {
        s.parse().map_err(|_| Error::InvalidOption {
            option: "--seeds",
            value: s.clone(),
            expected: "a number of seeds",
        })
    })?;
    let families = flag("--families").unwrap_or_else(|| "appendix,pv64,pv64w".into());
    let methods = flag("--methods").unwrap_or_else(|| "tomocal,paper".into());
    let out = flag("--out").unwrap_or_else(|| "results/calibration".into());
    std::fs::create_dir_all(&out).map_err(|e| Error::Io {
        path: out.clone(),
        message: e.to_string(),
    })?;
    let out = Path::new(&out);

    let mut table = String::from(Summary::markdown_header());
    table.push('\n');
    let mut csv = String::from(
        "family,method,seed,floor,initial_image,image,angle_rel,distance_rel,distance_abs_widths,\
         angle_abs_deg,angle_abs_steps,gauge_scale,gauge_distance_abs_widths,records,seconds,success\n",
    );
    let mut groups: Vec<(String, Vec<f64>)> = Vec::new();
    for fname in families.split(',') {
        let fam = family(fname)?;
        for method in methods.split(',') {
            let t = Instant::now();
            let outcomes = run(method, &fam, first..first + seeds, records)?;
            let wall = t.elapsed().as_secs_f64();
            let s = Summary::new(&outcomes);
            let row = s.markdown_row(&fam.name, method);
            println!("{row}  (wall {wall:.1} s for {seeds} seeds)");
            let _ = writeln!(table, "{row}");
            for o in &outcomes {
                let _ = writeln!(
                    csv,
                    "{},{method},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{},{:.3},{}",
                    fam.name,
                    o.seed,
                    o.floor,
                    o.initial_image,
                    o.image,
                    o.angle_rel,
                    o.distance_rel,
                    o.distance_abs,
                    o.angle_abs_deg,
                    o.angle_abs_steps,
                    o.gauge_scale,
                    o.gauge_distance_abs,
                    o.records,
                    o.seconds,
                    o.success
                );
            }
            groups.push((
                format!("{} / {method}", fam.name),
                outcomes.iter().map(|o| o.image / o.floor).collect(),
            ));
        }
    }
    let write = |name: &str, text: &str| {
        std::fs::write(out.join(name), text).map_err(|e| Error::Io {
            path: out.join(name).display().to_string(),
            message: e.to_string(),
        })
    };
    write("table.md", &table)?;
    write("outcomes.csv", &csv)?;
    box_plot(&out.join("ratio.png"), &groups)?;
    println!(
        "\nwrote table.md, outcomes.csv and ratio.png to {}",
        out.display()
    );
    Ok(())
}
