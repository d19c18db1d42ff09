//! The success-rate protocol of `tomocal::calibration`: BCD on many random draws of several
//! problem families, scored gauge-free on honest data (see the module docs), with the strict
//! scores beside them.
//!
//! ```text
//! cargo run --release --example calibration_benchmark -- [--seeds S] [--families a,b,...]
//!     [--methods tomocal,paper,...] [--first-seed K] [--records R] [--refine-records F]
//!     [--refine-factor X] [--refine-kernel line|joseph] [--paper-data] [--out DIR]
//! ```
//!
//! Families (honest data: exact line integrals of analytic phantoms, a 4x finer grid for images;
//! the gauge anchored at the nominal geometry):
//! - `appendix` (the paper's appendix example: Shepp-Logan N = 64, 4 blocks, U(+-0.125)),
//!   `small` (the same at N = 32);
//! - per view, U(+-0.25) widths and degrees, bounds equal to the support: `pv32`, `pv64`, `pv128`
//!   (Shepp-Logan), and for the shipped images (`tests/data/images`, CC0) `camera64`,
//!   `camera128`, `grass64`, `grass128`, `retina64`, `retina128`;
//! - `spine256` (the paper's table-3 setting: the spine at N = 256 per view, U(+-0.25); needs
//!   `--spine PATH` or `../shared/data/spine_256.npy`), `spine128`;
//! - `sl256` (Shepp-Logan N = 256, 4 blocks, U(+-0.25): the blocked target of the BCD issue),
//!   `sl64`, `sl128`.
//!
//! `--paper-data` runs the families in the paper's setting instead (data from the same grid, the
//! gauge free), for the record. Methods: `tomocal` (the default BCD: `GeometryStep::Auto`, i.e.
//! variable projection, per-view fits per view below 128 pixels, with Anderson, per view then
//! records on a finer grid (2x, from 128 px 1.5x), the angles held until then; `--records`
//! records, default 16, per view 1.5x, or 0.75x before the refinement from 128 pixels a side;
//! `--refine-records` those of the refinement stage, default 5; `--refine-factor` its grid's
//! factor, default `FinerGrid`'s automatic one; `--refine-kernel` its projectors' kernel, default
//! `FinerGrid`'s automatic one: Joseph's below 128 pixels, the line kernel from there), `varpro` (variable
//! projection, no acceleration), `varpro-aa` (the same with Anderson), `per-block` (per-block
//! fits with Anderson), `no-refine` (the default without its refinement stage), `no-defer` (the
//! default with the angles estimated in the first stage too: `FinerGrid::defer_angles` off),
//! `paper` (`BcdOptions::paper()`: per-block implicit filtering with Anderson, 10 records), and
//! the ablations `tomocal-noaa`, `no-outliers`, `free-gauge` (the gauge free, with the
//! common-distance scan), `consistent` (the capped GCV weight), `fixed-lambda` (lambda from the
//! nominal geometry, held) and `distance-only` (angles frozen). All use hybrid LSQR for the
//! image. Writes `table.md`, `outcomes.csv` and `ratio.png` (gauge-free image error over the
//! floor per draw) into `results/calibration/` or `--out DIR`.

#[path = "common/mod.rs"]
mod common;

use common::load_image;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tomocal::accel::{Anderson, NoAcceleration};
use tomocal::bcd::{
    Bcd, BcdOptions, FinerGrid, FirstImage, Gauge, GeometryStep, Refine, VarProOptions,
    AUTO_VARPRO_SIDE,
};
use tomocal::calibration::{run_family, Family, SeedOutcome, Summary};
use tomocal::linear::{GcvWeight, HybridLsqr, HybridLsqrOptions, RegParam};
use tomocal::nonlinear::ImplicitFiltering;
use tomocal::problem::{PhantomChoice, TestProblemOptions};
use tomocal::projector::Kernel;
use tomocal::{Error, Result};

/// Shepp-Logan, 4 blocks, the default test problem (offsets U(-0.25, 0.25), bounds +-1 image
/// width and +-1 degree) at size `n`, honest data.
fn four_blocks(n: usize) -> Family {
    Family::appendix()
        .with_size(n)
        .with_options(TestProblemOptions {
            n,
            ..Default::default()
        })
        .named(&format!("Shepp-Logan 4 blocks U(+-0.25) N={n}"))
}

/// Small conveniences on top of the library's constructors.
trait FamilyExt {
    fn with_options(self, options: TestProblemOptions) -> Self;
    fn named(self, name: &str) -> Self;
}

impl FamilyExt for Family {
    fn with_options(mut self, options: TestProblemOptions) -> Self {
        let data = self.options.data;
        self.options = TestProblemOptions { data, ..options };
        self
    }
    fn named(mut self, name: &str) -> Self {
        self.name = name.into();
        self
    }
}

fn family(name: &str, spine: &Path) -> Result<Family> {
    let image = |img: &str, n: usize| -> Result<Family> {
        Ok(Family::per_view(n, 0.5).with_phantom(img, PhantomChoice::Image(load_image(img)?)))
    };
    Ok(match name {
        "appendix" => Family::appendix(),
        "small" => Family::appendix().with_size(32),
        "pv32" => Family::per_view(32, 0.5),
        "pv64" => Family::per_view(64, 0.5),
        "pv128" => Family::per_view(128, 0.5),
        "camera64" => image("camera", 64)?,
        "camera128" => image("camera", 128)?,
        "grass64" => image("grass", 64)?,
        "grass128" => image("grass", 128)?,
        "retina64" => image("retina", 64)?,
        "retina128" => image("retina", 128)?,
        "sl64" => four_blocks(64),
        "sl128" => four_blocks(128),
        "sl256" => four_blocks(256),
        "spine128" | "spine256" => {
            let n = if name == "spine128" { 128 } else { 256 };
            common::require_file(
                spine,
                "--spine",
                "the paper's 256 x 256 spine image",
                "a float64 .npy of MATLAB's spine.tif resized to 256 x 256; not redistributable",
            )?;
            let img = tomocal::io::read_npy(spine)?;
            Family::per_view(n, 0.5).with_phantom("spine", PhantomChoice::Image(img.data))
        }
        other => {
            return Err(Error::InvalidOption {
                option: "--families",
                value: other.into(),
                expected:
                    "appendix, small, pv32, pv64, pv128, camera64, camera128, grass64, grass128, \
                           retina64, retina128, sl64, sl128, sl256, spine128, spine256",
            })
        }
    })
}

fn run(
    method: &str,
    fam: &Family,
    seeds: std::ops::Range<u64>,
    records: usize,
    refine: Refine,
) -> Result<Vec<SeedOutcome>> {
    let per_view = fam.options.n_blocks == fam.options.angles_deg.len();
    // per view: 1.5 R records; 0.75 R before a refinement stage from AUTO_VARPRO_SIDE pixels a
    // side (variable-projection steps), where the last ones only polish a pixel model the
    // refinement discards: the same outcomes in half the records, measured at N = 128 (with
    // per-view fits, at N = 64, halving them cost a seed; docs/calibration.md, "Time against
    // records")
    let plain = if per_view { 3 * records / 2 } else { records };
    let staged = if per_view && fam.options.n >= AUTO_VARPRO_SIDE {
        (3 * records / 4).max(1)
    } else {
        plain
    };
    let options = |geometry_step| BcdOptions {
        max_iter: staged,
        geometry_step,
        refine,
        ..Default::default()
    };
    let ours = |o: BcdOptions| {
        Bcd::new(
            HybridLsqr::default(),
            ImplicitFiltering::default(),
            NoAcceleration::new(),
        )
        .with_options(o)
    };
    let ours_aa = |o: BcdOptions| {
        Bcd::new(
            HybridLsqr::default(),
            ImplicitFiltering::default(),
            Anderson::default(),
        )
        .with_options(o)
    };
    match method {
        "tomocal" => run_family(&ours_aa(options(GeometryStep::default())), fam, seeds),
        "tomocal-exact" => run_family(
            &ours_aa(options(GeometryStep::Auto(VarProOptions {
                exact_jacobian: true,
                ..Default::default()
            }))),
            fam,
            seeds,
        ),
        "no-defer" => {
            // the angles estimated in both stages (the default of session 13)
            let throughout = match refine {
                Refine::Auto(f) => Refine::Auto(FinerGrid {
                    defer_angles: false,
                    ..f
                }),
                other => other,
            };
            run_family(
                &ours_aa(BcdOptions {
                    refine: throughout,
                    ..options(GeometryStep::default())
                }),
                fam,
                seeds,
            )
        }
        "no-refine" => run_family(
            &ours_aa(BcdOptions {
                max_iter: plain,
                refine: Refine::Off,
                ..options(GeometryStep::default())
            }),
            fam,
            seeds,
        ),
        "tomocal-noaa" => run_family(&ours(options(GeometryStep::default())), fam, seeds),
        "tomocal-fbp" => {
            // the first record's image by filtered back-projection instead of the image step
            let o = BcdOptions {
                first_image: FirstImage::Fbp(Default::default()),
                ..options(GeometryStep::default())
            };
            run_family(&ours_aa(o), fam, seeds)
        }
        "per-block" => run_family(&ours_aa(options(GeometryStep::PerBlock)), fam, seeds),
        "varpro-aa" => run_family(
            &ours_aa(options(GeometryStep::VariableProjection(
                VarProOptions::default(),
            ))),
            fam,
            seeds,
        ),
        "distance-only" => {
            // the ablation "angles held at the nominal": per-view angle offsets frozen by bounds
            // a millionth of the angular step wide
            let mut frozen = fam.clone();
            frozen.options.angle_bound = 1e-6;
            run_family(&ours_aa(options(GeometryStep::default())), &frozen, seeds)
        }
        "fixed-lambda" => fixed_lambda(fam, seeds, options(GeometryStep::default())),
        "consistent" => {
            let linear = HybridLsqr::new(HybridLsqrOptions {
                reg_param: RegParam::WeightedGcv(GcvWeight::AdaptiveConsistent),
                ..Default::default()
            })?;
            let bcd = Bcd::new(linear, ImplicitFiltering::default(), Anderson::default())
                .with_options(options(GeometryStep::default()));
            run_family(&bcd, fam, seeds)
        }
        "varpro" => run_family(
            &ours(options(GeometryStep::VariableProjection(
                VarProOptions::default(),
            ))),
            fam,
            seeds,
        ),
        "no-outliers" => run_family(
            &ours(options(GeometryStep::VariableProjection(VarProOptions {
                outliers: None,
                ..Default::default()
            }))),
            fam,
            seeds,
        ),
        "free-gauge" => run_family(
            &ours(options(GeometryStep::default())),
            &fam.clone().with_gauge(Gauge::Free),
            seeds,
        ),
        "paper" => run_family(
            &Bcd::new(
                HybridLsqr::default(),
                ImplicitFiltering::default(),
                Anderson::default(),
            )
            .with_options(BcdOptions::paper()),
            fam,
            seeds,
        ),
        other => Err(Error::InvalidOption {
            option: "--methods",
            value: other.into(),
            expected: "tomocal, tomocal-exact, tomocal-noaa, tomocal-fbp, per-block, varpro-aa, no-refine, no-defer, consistent, fixed-lambda, distance-only, varpro, no-outliers, free-gauge, paper",
        }),
    }
}

/// The ablation "λ held fixed": weighted GCV picks λ once, at the nominal geometry, and every
/// image step of the run (and the floor) uses that λ.
fn fixed_lambda(
    fam: &Family,
    seeds: std::ops::Range<u64>,
    options: BcdOptions,
) -> Result<Vec<SeedOutcome>> {
    use rayon::prelude::*;
    use tomocal::linear::{LinearProblem, LinearSolver};
    use tomocal::observe::NoObserver;
    let seeds: Vec<u64> = seeds.collect();
    seeds
        .par_iter()
        .map(|&seed| {
            let p = TestProblemOptions {
                seed,
                ..fam.options.clone()
            }
            .build()?;
            let a0 = p.nominal_operator()?;
            let first = HybridLsqr::default().solve(
                &LinearProblem::new(&a0, &p.b).with_par(tomocal::Par::Seq),
                &mut NoObserver,
            )?;
            let lambda = first.info.at_stop.reg_param.unwrap_or(0.0);
            let linear = HybridLsqr::new(HybridLsqrOptions {
                reg_param: RegParam::Fixed(lambda),
                ..Default::default()
            })?;
            let bcd = Bcd::new(linear, ImplicitFiltering::default(), Anderson::default())
                .with_options(BcdOptions {
                    par: tomocal::Par::Seq,
                    ..options
                });
            let run = tomocal::calibration::run_problem(
                &bcd,
                &p,
                fam.gauge,
                fam.options.distance_perturbation,
            )?;
            Ok(SeedOutcome {
                seed,
                ..run.outcome
            })
        })
        .collect()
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
    let count = |name: &str, default: u64| -> Result<u64> {
        flag(name).map_or(Ok(default), |s| {
            s.parse().map_err(|_| Error::InvalidOption {
                option: "count flag",
                value: format!("{name} {s}"),
                expected: "a non-negative integer",
            })
        })
    };
    let first = count("--first-seed", 0)?;
    let seeds = count("--seeds", 20)?;
    let records = count("--records", 16)? as usize;
    if records == 0 {
        return Err(Error::InvalidOption {
            option: "--records",
            value: "0".into(),
            expected: "a positive number of records",
        });
    }
    let refine_records = count("--refine-records", FinerGrid::default().records as u64)? as usize;
    // the finer grid's factor (default: FinerGrid's automatic one, 2 below 128 pixels, 1.5 from)
    let refine_factor = flag("--refine-factor")
        .map(|s| {
            s.parse::<f64>().map_err(|_| Error::InvalidOption {
                option: "--refine-factor",
                value: s.clone(),
                expected: "a number above 1",
            })
        })
        .transpose()?;
    // the finer grid's kernel (default: FinerGrid's automatic one, Joseph's below 128 pixels)
    let refine_kernel = match flag("--refine-kernel").as_deref() {
        None => None,
        Some("line") => Some(Kernel::LineIntersection),
        Some("joseph") => Some(Kernel::Joseph),
        Some(other) => {
            return Err(Error::InvalidOption {
                option: "--refine-kernel",
                value: other.into(),
                expected: "line or joseph",
            })
        }
    };
    let refine = Refine::Auto(FinerGrid {
        records: refine_records,
        factor: refine_factor,
        kernel: refine_kernel,
        ..FinerGrid::default()
    });
    refine.validate()?;
    let paper_data = args.iter().any(|a| a == "--paper-data");
    let spine = flag("--spine").map_or_else(|| PathBuf::from(common::SPINE_DEFAULT), PathBuf::from);
    let families = flag("--families").unwrap_or_else(|| "appendix,pv64,camera64".into());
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
        "family,method,seed,floor,initial_image,image_gauge_free,floor_gauge_free,gauge_distance_abs_widths,\
         gauge_angle_abs_deg,gauge_scale,gauge_rotation_deg,image_strict,distance_abs_widths_strict,\
         angle_abs_deg_strict,records,seconds,success,success_strict\n",
    );
    let mut groups: Vec<(String, Vec<f64>)> = Vec::new();
    for fname in families.split(',') {
        let mut fam = family(fname, &spine)?;
        if paper_data {
            fam = fam.paper_setting();
        }
        for method in methods.split(',') {
            let t = Instant::now();
            let outcomes = run(method, &fam, first..first + seeds, records, refine)?;
            let wall = t.elapsed().as_secs_f64();
            let s = Summary::new(&outcomes);
            let row = s.markdown_row(&fam.name, method);
            println!("{row}  (wall {wall:.1} s for {seeds} seeds)");
            let _ = writeln!(table, "{row}");
            for o in &outcomes {
                let _ = writeln!(
                    csv,
                    "{},{method},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{},{:.3},{},{}",
                    fam.name,
                    o.seed,
                    o.floor,
                    o.initial_image,
                    o.image_gauge_free,
                    o.floor_gauge_free,
                    o.gauge_distance_abs,
                    o.gauge_angle_abs_deg,
                    o.gauge_scale,
                    o.gauge_rotation_deg,
                    o.image,
                    o.distance_abs,
                    o.angle_abs_deg,
                    o.records,
                    o.seconds,
                    o.success,
                    o.success_strict
                );
            }
            groups.push((
                format!("{} / {method}", fam.name),
                outcomes
                    .iter()
                    .map(|o| o.image_gauge_free / o.floor_gauge_free)
                    .collect(),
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
    let mut plot = tomocal::plot::BoxPlot::new("image error / floor per draw (gauge-free)")
        .y_label("image error / floor")
        .reference(1.1, "success line 1.1");
    for (name, ratios) in groups {
        plot = plot.group(&name, ratios);
    }
    plot.write_png(out.join("ratio.png"))?;
    println!(
        "\nwrote table.md, outcomes.csv and ratio.png to {}",
        out.display()
    );
    Ok(())
}
