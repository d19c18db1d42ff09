//! Real measured data: reconstruct and self-calibrate the HTC 2022 fan-beam scan `htc2022_ta`.
//!
//! The Helsinki Tomography Challenge 2022 scans (CC BY 4.0; the small files ship in
//! `tests/data/htc2022/`, the full-size one is in `../shared/data/real/`) are measured,
//! not simulated: beam hardening, scatter and detector effects are in the data, and the
//! projector that made them is not ours. The example
//! 1. reconstructs with the stated geometry (hybrid LSQR, FISTA with nonnegativity, and CGLS with
//!    30 iterations compared with the ASTRA reconstruction shipped with the data);
//! 2. runs BCD from the stated geometry (it must not make things worse);
//! 3. corrupts the geometry (seeded: source distance off by +-2% in half of the blocks, angles off
//!    by up to half the angular step in every block), reconstructs with it, and runs BCD from the
//!    corrupted geometry;
//! 4. writes PNGs, a side-by-side PNG (stated / corrupted / recovered) and `results.md`.
//!
//! ```text
//! cargo run --release --example real_data                    # the small file (360 x 280, 256^2)
//! cargo run --release --example real_data -- --full          # the full file (720 x 560, 512^2)
//! cargo run --release --example real_data -- --sweep 1,2,3   # steps 3-4 only, several seeds
//! ```
//!
//! Options: `--seed S` (1), `--blocks K` (12), `--iters K` (BCD records at full resolution, 4),
//! `--coarse K` (first K BCD records on the scan reduced to half resolution in views, detector
//! pixels and grid; their offsets start the full-resolution run; 0 = off; 10),
//! `--solver imfil|trf|varpro` (the paper's per-block geometry step with implicit filtering or
//! trust-region reflective, or tomocal's default variable-projection step; trf),
//! `--accel none|aa|aa-stacked` (none, Anderson on the image, or Anderson on (image, geometry);
//! aa-stacked), `--fista-iters K` (100),
//! `--data DIR` (tests/data/htc2022/ta, or ../shared/data/real/htc2022_ta with `--full`),
//! `--out DIR` (out/real_data), `--quiet`.
//! See docs/real-data.md for the measured results.

#[path = "common/mod.rs"]
mod common;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tomocal::accel::{Anderson, FixedPointAccelerator, NoAcceleration};
use tomocal::bcd::{
    Bcd, BcdOptions, BcdProblem, BcdRecord, BcdResult, FixedPointOn, GeometryStep, Progress,
};
use tomocal::calibration::{gauge_fit, GaugeFit};
use tomocal::data::{Corruption, MeasuredScan, Reduction};
use tomocal::geometry::{FanBeam, ImageGrid, ParamLayout};
use tomocal::io::read_npy;
use tomocal::linear::{
    Cgls, CglsOptions, Fista, FistaOptions, HybridLsqr, LinearProblem, LinearSolver,
};
use tomocal::nonlinear::{BoundedLeastSquares, ImplicitFiltering, TrustRegionReflective};
use tomocal::observe::{NoObserver, Observer};
use tomocal::plot::{ImageFigure, Panels, ScaleBar};
use tomocal::projector::MatrixFreeProjector;
use tomocal::{Bounds, Error, LinearOperator, Par, Result};

const USAGE: &str = "usage: real_data [--full] [--seed S] [--sweep S1,S2,..] [--blocks K] \
[--iters K] [--coarse K] [--solver imfil|trf|varpro] [--accel none|aa|aa-stacked] [--fista-iters K] \
[--data DIR] [--out DIR] [--quiet]";

/// Colour range of the figures, attenuation in 1/mm (acrylic is about 0.032 / mm).
const WINDOW: (f64, f64) = (0.0, 0.04);
/// The colour bar's label of the figures.
const UNITS: &str = "attenuation (1/mm)";

/// One reconstruction as a figure: title, the colour bar over [`WINDOW`], a scale bar in mm.
fn figure(path: &Path, title: &str, grid: ImageGrid, x: &[f64]) -> Result<()> {
    ImageFigure::new(x, grid)
        .title(title)
        .units(UNITS)
        .range(WINDOW.0, WINDOW.1)
        .scale_bar(ScaleBar::physical("mm"))
        .write_png(path)
}

#[derive(Debug, Clone)]
struct Args {
    full: bool,
    seed: u64,
    sweep: Option<Vec<u64>>,
    blocks: usize,
    iters: usize,
    coarse: usize,
    solver: String,
    accel: String,
    fista_iters: usize,
    data: Option<PathBuf>,
    out: PathBuf,
    quiet: bool,
}

fn bad(option: &'static str, value: String, expected: &'static str) -> Error {
    Error::InvalidOption {
        option,
        value,
        expected,
    }
}

impl Args {
    fn parse() -> Result<Self> {
        let mut a = Args {
            full: false,
            seed: 1,
            sweep: None,
            blocks: 12,
            iters: 4,
            coarse: 10,
            solver: "trf".into(),
            accel: "aa-stacked".into(),
            fista_iters: 100,
            data: None,
            out: PathBuf::from("out/real_data"),
            quiet: false,
        };
        let mut it = std::env::args().skip(1);
        while let Some(flag) = it.next() {
            let mut value = |name: &'static str| {
                it.next()
                    .ok_or_else(|| bad(name, "(missing)".into(), "a value after the flag"))
            };
            let number = |name: &'static str, v: String| {
                v.parse::<usize>()
                    .map_err(|_| bad(name, v, "a non-negative integer"))
            };
            match flag.as_str() {
                "--full" => a.full = true,
                "--quiet" => a.quiet = true,
                "--seed" => {
                    let v = value("--seed")?;
                    a.seed = v.parse().map_err(|_| bad("--seed", v, "an integer"))?;
                }
                "--sweep" => {
                    let v = value("--sweep")?;
                    let seeds: std::result::Result<Vec<u64>, _> =
                        v.split(',').map(|s| s.trim().parse::<u64>()).collect();
                    a.sweep = Some(seeds.map_err(|_| bad("--sweep", v, "a list like 1,2,3"))?);
                }
                "--blocks" => a.blocks = number("--blocks", value("--blocks")?)?,
                "--iters" => a.iters = number("--iters", value("--iters")?)?,
                "--coarse" => a.coarse = number("--coarse", value("--coarse")?)?,
                "--fista-iters" => {
                    a.fista_iters = number("--fista-iters", value("--fista-iters")?)?
                }
                "--solver" => a.solver = value("--solver")?,
                "--accel" => a.accel = value("--accel")?,
                "--data" => a.data = Some(PathBuf::from(value("--data")?)),
                "--out" => a.out = PathBuf::from(value("--out")?),
                "-h" | "--help" => {
                    println!("{USAGE}");
                    std::process::exit(0);
                }
                other => return Err(bad("flag", other.to_string(), "a flag listed by --help")),
            }
        }
        if !["imfil", "trf", "varpro"].contains(&a.solver.as_str()) {
            return Err(bad("--solver", a.solver, "imfil, trf or varpro"));
        }
        if !["none", "aa", "aa-stacked"].contains(&a.accel.as_str()) {
            return Err(bad("--accel", a.accel, "none, aa or aa-stacked"));
        }
        if a.iters < 2 {
            return Err(bad("--iters", a.iters.to_string(), "at least 2"));
        }
        if a.fista_iters == 0 {
            return Err(bad("--fista-iters", "0".into(), "at least 1"));
        }
        Ok(a)
    }

    /// The data folder: `--data`, or the shipped small scan, or (for `--full`) the workspace's
    /// full-size scan.
    fn data_dir(&self) -> PathBuf {
        self.data.clone().unwrap_or_else(|| {
            PathBuf::from(if self.full {
                "../shared/data/real/htc2022_ta"
            } else {
                "tests/data/htc2022/ta"
            })
        })
    }

    fn settings(&self) -> String {
        format!(
            "{} blocks, {} BCD records{}, geometry solver {}, acceleration {}, image solver hybrid \
             LSQR (default options)",
            self.blocks,
            self.iters,
            if self.coarse > 0 {
                format!(" after {} records at half resolution", self.coarse)
            } else {
                String::new()
            },
            match self.solver.as_str() {
                "trf" => "per block, trust-region reflective",
                "varpro" => "variable projection with the common-distance scan",
                _ => "per block, implicit filtering",
            },
            match self.accel.as_str() {
                "none" => "none",
                "aa" => "Anderson on the image",
                _ => "Anderson on (image, geometry)",
            }
        )
    }
}

/// CPU time of this process (user + system, all threads) in seconds, from `/proc/self/stat`
/// (Linux; NaN elsewhere). Shown next to wall times because the machine may be shared.
fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return f64::NAN;
    };
    // fields after the command name (which is in parentheses): utime and stime are the 12th
    // and 13th, in clock ticks (100 per second on Linux)
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| {
        f.get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    (tick(11) + tick(12)) / 100.0
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    norm(&d) / norm(b)
}

/// `||A(scan) x - b|| / ||b||`.
fn misfit(grid: ImageGrid, scan: &FanBeam, x: &[f64], b: &[f64]) -> Result<f64> {
    let a = MatrixFreeProjector::new(grid, scan.clone())?;
    let mut y = vec![0.0; a.nrows()];
    a.apply(x, &mut y, Par::rayon(0));
    y.iter_mut().zip(b).for_each(|(y, b)| *y -= b);
    Ok(norm(&y) / norm(b))
}

/// A reconstruction with a fixed geometry.
struct Recon {
    x: Vec<f64>,
    iterations: usize,
    seconds: f64,
    misfit: f64,
}

fn reconstruct(
    solver: &dyn LinearSolver,
    grid: ImageGrid,
    scan: &FanBeam,
    b: &[f64],
) -> Result<Recon> {
    let t = Instant::now();
    let a = MatrixFreeProjector::new(grid, scan.clone())?;
    let res = solver.solve(&LinearProblem::new(&a, b), &mut NoObserver)?;
    let seconds = t.elapsed().as_secs_f64();
    let m = misfit(grid, scan, &res.x, b)?;
    Ok(Recon {
        x: res.x,
        iterations: res.info.iterations,
        seconds,
        misfit: m,
    })
}

/// Progress lines unless `--quiet`.
struct Maybe(bool);

impl Observer<BcdRecord> for Maybe {
    fn on_start(&mut self, solver: &str) {
        if self.0 {
            Observer::<BcdRecord>::on_start(&mut Progress, solver);
        }
    }
    fn on_iter(&mut self, r: &BcdRecord) -> tomocal::observe::Control {
        if self.0 {
            Progress.on_iter(r)
        } else {
            tomocal::observe::Control::Continue
        }
    }
    fn on_finish(&mut self, stop: &dyn std::fmt::Display) {
        if self.0 {
            Observer::<BcdRecord>::on_finish(&mut Progress, stop);
        }
    }
}

fn run_with<N, A>(
    args: &Args,
    nonlinear: N,
    accel: A,
    max_iter: usize,
    problem: &BcdProblem,
) -> Result<BcdResult>
where
    N: BoundedLeastSquares,
    A: FixedPointAccelerator + Clone,
{
    let options = BcdOptions {
        max_iter,
        stop_tol: 0.0,
        fixed_point: if args.accel == "aa-stacked" {
            FixedPointOn::ImageAndGeometry
        } else {
            FixedPointOn::Image
        },
        // the results in docs/real-data.md were measured with the per-block step
        geometry_step: if args.solver == "varpro" {
            GeometryStep::default()
        } else {
            GeometryStep::PerBlock
        },
        ..Default::default()
    };
    Bcd::new(HybridLsqr::default(), nonlinear, accel)
        .with_options(options)
        .run(problem, &mut Maybe(!args.quiet))
}

/// BCD with the solver and accelerator of the command line.
fn run_bcd(args: &Args, max_iter: usize, problem: &BcdProblem) -> Result<BcdResult> {
    let trf = args.solver == "trf";
    match (trf, args.accel == "none") {
        (false, false) => run_with(
            args,
            ImplicitFiltering::default(),
            Anderson::default(),
            max_iter,
            problem,
        ),
        (false, true) => run_with(
            args,
            ImplicitFiltering::default(),
            NoAcceleration::new(),
            max_iter,
            problem,
        ),
        (true, false) => run_with(
            args,
            TrustRegionReflective::default(),
            Anderson::default(),
            max_iter,
            problem,
        ),
        (true, true) => run_with(
            args,
            TrustRegionReflective::default(),
            NoAcceleration::new(),
            max_iter,
            problem,
        ),
    }
}

/// The scan, its layout and bounds.
struct Setup {
    scan: MeasuredScan,
    layout: ParamLayout,
    bounds: Bounds,
    /// Angular step between views, radians.
    step: f64,
}

impl Setup {
    fn new(args: &Args) -> Result<Self> {
        let file = if args.full {
            "sinogram.npy"
        } else {
            "sinogram_small.npy"
        };
        let dir = args.data_dir();
        common::require_file(
            &dir.join(file),
            "--data",
            &format!("the HTC 2022 scan {file}"),
            "a folder with geometry.json and the sinogram; the full-size scan is \
             htc2022_ta_full.mat of the HTC 2022 data set, doi:10.5281/zenodo.6984868, CC BY 4.0, \
             converted as described in tests/data/htc2022/README.md",
        )?;
        let scan = MeasuredScan::load(&dir, file)?;
        let nv = scan.n_views();
        let layout = ParamLayout::blocks(nv, args.blocks)?;
        if args.coarse > 0 && (nv % 2 != 0 || (nv / 2) % args.blocks != 0) {
            return Err(bad(
                "--coarse",
                format!(
                    "{} (with {nv} views and {} blocks)",
                    args.coarse, args.blocks
                ),
                "a block count that divides half the number of views",
            ));
        }
        let step = 2.0 * std::f64::consts::PI / nv as f64;
        // bounds: one angular step (the corruption is at most half of it) and 4% of the source
        // distance (the corruption is 2%)
        let sod = scan.description.source_origin_mm;
        let half: Vec<f64> = (0..args.blocks).flat_map(|_| [step, 0.04 * sod]).collect();
        let bounds = Bounds::around(&vec![0.0; 2 * args.blocks], &half)?;
        Ok(Self {
            scan,
            layout,
            bounds,
            step,
        })
    }

    fn corruption(&self, args: &Args, seed: u64) -> Result<Vec<f64>> {
        Corruption {
            distance_fraction: 0.02,
            distance_blocks: args.blocks / 2,
            angle_max: self.step / 2.0,
            seed,
        }
        .offsets(&self.layout, self.scan.description.source_origin_mm)
    }
}

/// How well BCD's offsets undo the corruption.
#[derive(Debug, Clone, Copy)]
struct Recovery {
    /// `||dR_est - dR_true|| / ||dR_true||`.
    distance: f64,
    /// The same for the differences of opposite blocks' offsets (blocks `k` and `k + K/2`).
    distance_odd: f64,
    /// The same for the sums of opposite blocks' offsets.
    distance_even: f64,
    /// Largest distance error, mm.
    distance_max_mm: f64,
    /// `||dtheta_est - dtheta_true|| / ||dtheta_true||`.
    angle: f64,
    angle_odd: f64,
    angle_even: f64,
    /// Largest angle error, degrees.
    angle_max_deg: f64,
}

fn recovery(layout: &ParamLayout, est: &[f64], truth: &[f64]) -> Result<Recovery> {
    let (ea, ed) = layout.split(est)?;
    let (ta, td) = layout.split(truth)?;
    let nb = layout.n_blocks();
    let h = nb / 2;
    let rel = |e: &[f64], t: &[f64]| {
        let d: Vec<f64> = e.iter().zip(t).map(|(a, b)| a - b).collect();
        norm(&d) / norm(t).max(f64::MIN_POSITIVE)
    };
    let odd = |v: &[f64]| -> Vec<f64> { (0..h).map(|k| v[k] - v[k + h]).collect() };
    let even = |v: &[f64]| -> Vec<f64> { (0..h).map(|k| v[k] + v[k + h]).collect() };
    let (split_ok, nan) = (nb.is_multiple_of(2), f64::NAN);
    let max_abs = |e: &[f64], t: &[f64]| {
        e.iter()
            .zip(t)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()))
    };
    Ok(Recovery {
        distance: rel(&ed, &td),
        distance_odd: if split_ok {
            rel(&odd(&ed), &odd(&td))
        } else {
            nan
        },
        distance_even: if split_ok {
            rel(&even(&ed), &even(&td))
        } else {
            nan
        },
        distance_max_mm: max_abs(&ed, &td),
        angle: rel(&ea, &ta),
        angle_odd: if split_ok {
            rel(&odd(&ea), &odd(&ta))
        } else {
            nan
        },
        angle_even: if split_ok {
            rel(&even(&ea), &even(&ta))
        } else {
            nan
        },
        angle_max_deg: max_abs(&ea, &ta).to_degrees(),
    })
}

/// The outcome of one corruption experiment.
struct Experiment {
    seed: u64,
    corruption: Vec<f64>,
    corrupted: Recon,
    res: BcdResult,
    recovered_misfit: f64,
    recovery: Recovery,
    /// The recovered views against the stated ones after the best common scale and rotation
    /// ([`gauge_fit`]), which no data can fix.
    gauge: GaugeFit,
    seconds: f64,
    cpu: f64,
}

/// Steps 3: corrupt, reconstruct with the corrupted geometry, run BCD (optionally from a
/// half-resolution BCD's offsets).
fn corruption_experiment(
    args: &Args,
    setup: &Setup,
    x_stated: &[f64],
    seed: u64,
) -> Result<Experiment> {
    let scan = &setup.scan;
    let stated = &scan.geometry;
    let b = &scan.sinogram;
    let corruption = setup.corruption(args, seed)?;
    let corrupted_scan = stated.with_views(setup.layout.apply(stated.views(), &corruption)?)?;
    let corrupted = reconstruct(&HybridLsqr::default(), scan.grid, &corrupted_scan, b)?;
    // BCD's offsets are relative to the corrupted geometry: the truth undoes the corruption
    let p_true: Vec<f64> = corruption.iter().map(|c| -c).collect();

    let start = Instant::now();
    let cpu0 = cpu_seconds();
    let p0 = if args.coarse > 0 {
        let coarse = scan.reduced(&Reduction {
            view_step: 2,
            pixel_bin: 2,
            grid_bin: 2,
        })?;
        let views = corrupted_scan.views().iter().step_by(2).copied().collect();
        let nominal = coarse.geometry.with_views(views)?;
        let problem = BcdProblem {
            grid: coarse.grid,
            nominal: &nominal,
            layout: ParamLayout::blocks(coarse.n_views(), args.blocks)?,
            b: &coarse.sinogram,
            bounds: &setup.bounds,
            p0: None,
            x_true: None,
            p_true: Some(&p_true),
            gauge: Default::default(),
        };
        Some(run_bcd(args, args.coarse, &problem)?.offsets)
    } else {
        None
    };
    let problem = BcdProblem {
        grid: scan.grid,
        nominal: &corrupted_scan,
        layout: setup.layout,
        b,
        bounds: &setup.bounds,
        p0: p0.as_deref(),
        x_true: Some(x_stated),
        p_true: Some(&p_true),
        gauge: Default::default(),
    };
    let res = run_bcd(args, args.iters, &problem)?;
    let seconds = start.elapsed().as_secs_f64();
    let cpu = cpu_seconds() - cpu0;
    let recovered_scan = stated.with_views(res.views.clone())?;
    let recovered_misfit = misfit(scan.grid, &recovered_scan, &res.x, b)?;
    let recovery = recovery(&setup.layout, &res.offsets, &p_true)?;
    let gauge = gauge_fit(stated.views(), &res.views)?;
    Ok(Experiment {
        seed,
        corruption,
        corrupted,
        res,
        recovered_misfit,
        recovery,
        gauge,
        seconds,
        cpu,
    })
}

fn sweep_row(e: &Experiment, stated_misfit: f64, x_stated: &[f64]) -> String {
    let r = &e.recovery;
    let g = &e.gauge;
    let worst = |v: &[f64]| v.iter().fold(0.0f64, |m, a| m.max(a.abs()));
    format!(
        "| {} | {:.3} | {:.3} | {:.5} / {:.4} | {:.4} | {:.4} | {:.4} | {:.3} | {:.2} | {:.3} | {:.3} | {:.3} | {:.5} / {:.5} / {:.5} | {:.4} / {:.4} | {:.1} | {:.1} |",
        e.seed,
        worst(&g.distance_residual),
        worst(&g.angle_residual).to_degrees(),
        g.scale,
        g.rotation.to_degrees(),
        r.distance,
        r.distance_odd,
        r.distance_even,
        r.distance_max_mm,
        r.angle,
        r.angle_odd,
        r.angle_even,
        r.angle_max_deg,
        stated_misfit,
        e.corrupted.misfit,
        e.recovered_misfit,
        rel_diff(&e.corrupted.x, x_stated),
        rel_diff(&e.res.x, x_stated),
        e.seconds,
        e.cpu
    )
}

/// The success-rate protocol's criterion (`tomocal::calibration`) on measured data, where there
/// is no true image: the stated geometry's misfit plays the floor, and the corruption's distance
/// magnitude (2% of the source distance) the perturbation width. Gauge-free (the scored one: the
/// worst view's distance error once the common scale is removed) and strict (the worst block's
/// offset error in the fixed frame).
fn sweep_success(e: &Experiment, setup: &Setup, stated_misfit: f64) -> (bool, bool) {
    let width_mm = 0.02 * setup.scan.description.source_origin_mm;
    let fits = e.recovered_misfit <= 1.1 * stated_misfit;
    let gauge_free = e
        .gauge
        .distance_residual
        .iter()
        .all(|d| d.abs() < 0.1 * width_mm);
    (
        gauge_free && fits,
        e.recovery.distance_max_mm < 0.1 * width_mm && fits,
    )
}

const SWEEP_HEADER: &str = "| seed | max dR error, gauge-free (mm) | max angle error, gauge-free (deg) | gauge: scale / rotation (deg) | strict: dR error | dR error, opposite-block differences | dR error, opposite-block sums | max dR error (mm) | angle error | angle error, differences | angle error, sums | max angle error (deg) | misfit stated / corrupted / recovered | image diff to stated: corrupted / recovered | BCD wall time (s) | BCD CPU time (s) | success (gauge-free) | success (strict) |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|";

fn write_text(path: PathBuf, text: &str) -> Result<()> {
    std::fs::write(&path, text).map_err(|e| Error::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

fn main() {
    common::report(run());
}

fn run() -> Result<()> {
    let args = Args::parse()?;
    std::fs::create_dir_all(&args.out).map_err(|e| Error::Io {
        path: args.out.display().to_string(),
        message: e.to_string(),
    })?;
    let setup = Setup::new(&args)?;
    let scan = &setup.scan;
    let (grid, b, stated) = (scan.grid, &scan.sinogram, &scan.geometry);
    let n = grid.nx();
    println!(
        "{}: {} views x {} pixels ({} mm), SOD {} mm, SDD {} mm, grid {n} x {n} of {} mm; {}",
        scan.file,
        scan.n_views(),
        scan.n_pixels(),
        scan.description.pixel_size_mm,
        scan.description.source_origin_mm,
        scan.description.source_detector_mm,
        grid.pixel_size(),
        args.settings()
    );

    // 1. the stated geometry
    let hybrid = reconstruct(&HybridLsqr::default(), grid, stated, b)?;
    println!(
        "stated geometry, hybrid LSQR: {} iterations, {:.1} s, misfit {:.5}",
        hybrid.iterations, hybrid.seconds, hybrid.misfit
    );
    figure(
        &args.out.join("stated_hybrid_lsqr.png"),
        &format!("{}: stated geometry, hybrid LSQR", scan.file),
        grid,
        &hybrid.x,
    )?;

    if let Some(seeds) = &args.sweep {
        let mut md = format!(
            "# real_data sweep: {} ({} x {}), {}\n\n{SWEEP_HEADER}\n",
            scan.file,
            scan.n_views(),
            scan.n_pixels(),
            args.settings()
        );
        println!("{SWEEP_HEADER}");
        let (mut successes, mut strict) = (0, 0);
        for &seed in seeds {
            let e = corruption_experiment(&args, &setup, &hybrid.x, seed)?;
            let (ok, ok_strict) = sweep_success(&e, &setup, hybrid.misfit);
            successes += usize::from(ok);
            strict += usize::from(ok_strict);
            let row = format!(
                "{} {ok} | {ok_strict} |",
                sweep_row(&e, hybrid.misfit, &hybrid.x)
            );
            println!("{row}");
            md.push_str(&row);
            md.push('\n');
        }
        let summary = format!(
            "\nsuccess (max dR error below 10% of the corruption's 2% of the source distance, \
             misfit within 10% of the stated geometry's): gauge-free {successes}/{n}, strict \
             {strict}/{n}\n",
            n = seeds.len()
        );
        println!("{summary}");
        md.push_str(&summary);
        write_text(args.out.join("sweep.md"), &md)?;
        println!("wrote {}", args.out.join("sweep.md").display());
        return Ok(());
    }

    let mut md = String::new();
    writeln!(
        md,
        "# real_data: {} ({} views x {} pixels, grid {n} x {n} of {:.4} mm)\n\nSettings: {}; seed {}.\n",
        scan.file,
        scan.n_views(),
        scan.n_pixels(),
        grid.pixel_size(),
        args.settings(),
        args.seed
    )
    .expect("write to String");

    let fista_solver = Fista::new(FistaOptions {
        max_iter: args.fista_iters,
        ..Default::default()
    })?;
    let fista = reconstruct(&fista_solver, grid, stated, b)?;
    println!(
        "stated geometry, FISTA (x >= 0): {} iterations, {:.1} s, misfit {:.5}",
        fista.iterations, fista.seconds, fista.misfit
    );
    figure(
        &args.out.join("stated_fista.png"),
        &format!("{}: stated geometry, FISTA (x >= 0)", scan.file),
        grid,
        &fista.x,
    )?;
    let cgls_solver = Cgls::new(CglsOptions {
        max_iter: 30,
        ne_tol: 0.0,
        ..Default::default()
    })?;
    let cgls = reconstruct(&cgls_solver, grid, stated, b)?;
    figure(
        &args.out.join("stated_cgls30.png"),
        &format!("{}: stated geometry, CGLS (30 iterations)", scan.file),
        grid,
        &cgls.x,
    )?;
    let reference = args.data_dir().join("reference_cgls_small_256.npy");
    let astra = if !args.full && reference.is_file() {
        let r = read_npy(&reference)?;
        Some((
            rel_diff(&cgls.x, &r.data),
            rel_diff(&hybrid.x, &r.data),
            rel_diff(&fista.x, &r.data),
            misfit(grid, stated, &r.data, b)?,
        ))
    } else {
        None
    };
    md.push_str("## 1. Stated geometry\n\n| method | iterations | time (s) | data misfit | rel. difference to ASTRA CGLS (30) |\n|---|---|---|---|---|\n");
    let astra_col =
        |k: usize| astra.map_or("-".to_string(), |a| format!("{:.4}", [a.0, a.1, a.2][k]));
    for (k, (name, r)) in [
        ("CGLS, 30 iterations", &cgls),
        ("hybrid LSQR (GCV)", &hybrid),
        ("FISTA, x >= 0", &fista),
    ]
    .iter()
    .enumerate()
    {
        writeln!(
            md,
            "| {name} | {} | {:.1} | {:.5} | {} |",
            r.iterations,
            r.seconds,
            r.misfit,
            astra_col(k)
        )
        .expect("write to String");
    }
    if let Some(a) = astra {
        writeln!(
            md,
            "\nASTRA's image projected with tomocal's geometry: data misfit {:.5}.",
            a.3
        )
        .expect("write to String");
        println!(
            "CGLS 30 vs ASTRA's CGLS 30: relative difference {:.4}; ASTRA's image under our \
             projector: misfit {:.5}",
            a.0, a.3
        );
    }

    // 2. BCD from the stated geometry
    let problem = BcdProblem {
        grid,
        nominal: stated,
        layout: setup.layout,
        b,
        bounds: &setup.bounds,
        p0: None,
        x_true: None,
        p_true: None,
        gauge: Default::default(),
    };
    let from_stated = run_bcd(&args, args.iters, &problem)?;
    let (sa, sd) = setup.layout.split(&from_stated.offsets)?;
    let max_abs = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let stated_bcd_misfit = misfit(
        grid,
        &stated.with_views(from_stated.views.clone())?,
        &from_stated.x,
        b,
    )?;
    let stated_change = rel_diff(&from_stated.x, &hybrid.x);
    println!(
        "BCD from the stated geometry: misfit {:.5} -> {:.5}, largest offsets {:.4} deg and {:.3} \
         mm, image change {:.4}, {:.1} s",
        hybrid.misfit,
        stated_bcd_misfit,
        max_abs(&sa).to_degrees(),
        max_abs(&sd),
        stated_change,
        from_stated.elapsed.as_secs_f64()
    );
    writeln!(
        md,
        "\n## 2. BCD from the stated geometry\n\n| data misfit before | after | largest angle offset (deg) | largest distance offset (mm) | rms distance offset (mm) | image change | time (s) |\n|---|---|---|---|---|---|---|\n| {:.5} | {:.5} | {:.4} | {:.3} | {:.3} | {:.4} | {:.1} |",
        hybrid.misfit,
        stated_bcd_misfit,
        max_abs(&sa).to_degrees(),
        max_abs(&sd),
        norm(&sd) / (sd.len() as f64).sqrt(),
        stated_change,
        from_stated.elapsed.as_secs_f64()
    )
    .expect("write to String");

    // 3. corrupted geometry and BCD from it
    let e = corruption_experiment(&args, &setup, &hybrid.x, args.seed)?;
    println!("\n{}", e.res);
    let r = &e.recovery;
    println!(
        "BCD from the corrupted geometry ({:.1} s wall, {:.1} s CPU): distance offsets error {:.4} (opposite-block \
         differences {:.4}, sums {:.4}), angle offsets error {:.4}; misfit {:.5} -> {:.5} \
         (stated {:.5}); image difference to the stated reconstruction {:.4} -> {:.4}",
        e.seconds,
        e.cpu,
        r.distance,
        r.distance_odd,
        r.distance_even,
        r.angle,
        e.corrupted.misfit,
        e.recovered_misfit,
        hybrid.misfit,
        rel_diff(&e.corrupted.x, &hybrid.x),
        rel_diff(&e.res.x, &hybrid.x)
    );
    figure(
        &args.out.join("corrupted.png"),
        &format!("{}: corrupted geometry (seed {})", scan.file, e.seed),
        grid,
        &e.corrupted.x,
    )?;
    figure(
        &args.out.join("recovered.png"),
        &format!("{}: geometry recovered by BCD", scan.file),
        grid,
        &e.res.x,
    )?;
    Panels::new(grid)
        .title(&format!("{}: hybrid LSQR reconstructions", scan.file))
        .units(UNITS)
        .range(WINDOW.0, WINDOW.1)
        .columns(3)
        .scale_bar(ScaleBar::physical("mm"))
        .panel("1 stated geometry", &hybrid.x)
        .panel(
            &format!("2 corrupted geometry (seed {})", e.seed),
            &e.corrupted.x,
        )
        .panel("3 recovered by BCD", &e.res.x)
        .write_png(args.out.join("side_by_side.png"))?;

    writeln!(
        md,
        "\n## 3. Corrupted geometry (seed {}): source distance +-2% in {} of {} blocks, angles up to half the step\n\n| geometry | data misfit | image rel. difference to the stated reconstruction |\n|---|---|---|\n| stated | {:.5} | 0 |\n| corrupted | {:.5} | {:.4} |\n| recovered by BCD | {:.5} | {:.4} |\n",
        e.seed,
        args.blocks / 2,
        args.blocks,
        hybrid.misfit,
        e.corrupted.misfit,
        rel_diff(&e.corrupted.x, &hybrid.x),
        e.recovered_misfit,
        rel_diff(&e.res.x, &hybrid.x)
    )
    .expect("write to String");
    writeln!(
        md,
        "| offsets | relative error | opposite-block differences | opposite-block sums | largest error |\n|---|---|---|---|---|\n| source distance | {:.4} | {:.4} | {:.4} | {:.3} mm |\n| angle | {:.4} | {:.4} | {:.4} | {:.4} deg |\n\n(The corrupted geometry itself has relative error 1.) BCD time: {:.1} s wall, {:.1} s CPU (summed over threads).\n",
        r.distance,
        r.distance_odd,
        r.distance_even,
        r.distance_max_mm,
        r.angle,
        r.angle_odd,
        r.angle_even,
        r.angle_max_deg,
        e.seconds,
        e.cpu
    )
    .expect("write to String");
    md.push_str("| block | views | corruption dR (mm) | BCD error dR (mm) | corruption dtheta (deg) | BCD error dtheta (deg) |\n|---|---|---|---|---|---|\n");
    for k in 0..setup.layout.n_blocks() {
        let v = setup.layout.views_of(k);
        // BCD estimates the correction (minus the corruption)
        let (ca, cd) = (e.corruption[2 * k], e.corruption[2 * k + 1]);
        let (ea, ed) = (e.res.offsets[2 * k] + ca, e.res.offsets[2 * k + 1] + cd);
        writeln!(
            md,
            "| {k} | {}..{} | {:+.3} | {:+.3} | {:+.4} | {:+.4} |",
            v.start,
            v.end - 1,
            cd,
            ed,
            ca.to_degrees(),
            ea.to_degrees()
        )
        .expect("write to String");
    }
    writeln!(md, "\n### BCD history\n\n{}", e.res).expect("write to String");
    md.push_str(
        "Images (window 0 .. 0.04 / mm): `stated_hybrid_lsqr.png`, `stated_fista.png`, \
         `stated_cgls30.png`, `corrupted.png`, `recovered.png`, `side_by_side.png` (stated | \
         corrupted | recovered).\n",
    );
    write_text(args.out.join("results.md"), &md)?;
    println!("wrote results.md and the PNGs to {}", args.out.display());
    Ok(())
}
