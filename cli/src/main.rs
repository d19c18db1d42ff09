//! `tomocal`: fan-beam CT reconstruction, self-calibration of per-view geometry and forward
//! projection from the command line. See `docs/cli.md`.

use clap::{Args, Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::{json, Value};
use std::fmt;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;
use tomocal::accel::{Anderson, FixedPointAccelerator, NoAcceleration};
use tomocal::bcd::{
    Bcd, BcdOptions, BcdProblem, BcdRecord, FinerGrid, FirstImage, GeometryStep, Refine,
    VarProOptions,
};
use tomocal::data::{MeasuredScan, Reduction, ScanDescription};
use tomocal::fbp::{Fbp, FbpOptions, Filter};
use tomocal::geometry::astra::{AstraGeometry, ProjGeom};
use tomocal::geometry::{Detector, FanBeam, ImageGrid, ParamLayout};
use tomocal::io::{read_npy, write_npy, write_png, NpyArray};
use tomocal::linear::{
    Cgls, CglsOptions, Fista, FistaOptions, HybridLsqr, HybridLsqrOptions, Irn, IrnOptions,
    LinearMethod, LinearProblem, LinearRecord, LinearSolver, Lsqr, LsqrOptions,
};
use tomocal::nonlinear::ImplicitFiltering;
use tomocal::observe::{Control, Observer, ProgressEvent};
use tomocal::plot::{ImageFigure, ScaleBar};
use tomocal::projector::MatrixFreeProjector;
use tomocal::{Bounds, LinearOperator, Par};

/// Fan-beam CT reconstruction and geometry self-calibration (tomocal).
#[derive(Debug, Parser)]
#[command(name = "tomocal", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Reconstruct an image from a sinogram with the stated geometry.
    Reconstruct {
        #[command(flatten)]
        input: InputArgs,
        #[command(flatten)]
        solver: SolverArgs,
        #[command(flatten)]
        run: RunArgs,
    },
    /// Reconstruct and self-calibrate the geometry: per-block source-angle and source-distance
    /// offsets by block coordinate descent.
    Calibrate {
        #[command(flatten)]
        input: InputArgs,
        #[command(flatten)]
        solver: SolverArgs,
        #[command(flatten)]
        calib: CalibrateArgs,
        #[command(flatten)]
        run: RunArgs,
    },
    /// Forward-project an image (.npy, rows x cols of the grid) onto the scan's geometry.
    Project {
        #[command(flatten)]
        input: InputArgs,
        /// The image, a 2D .npy array (rows x cols, row 0 at the top).
        #[arg(long, value_name = "FILE")]
        image: PathBuf,
        #[command(flatten)]
        run: RunArgs,
    },
}

/// Where the scan comes from, and how to shrink it.
#[derive(Debug, Args)]
struct InputArgs {
    /// Folder with geometry.json and the sinogram (the HTC 2022 format, lengths in mm).
    #[arg(
        long,
        value_name = "DIR",
        required_unless_present = "astra",
        conflicts_with = "astra"
    )]
    scan: Option<PathBuf>,
    /// The sinogram file inside --scan DIR (its entry in geometry.json).
    #[arg(long, value_name = "NAME", default_value = "sinogram.npy")]
    file: String,
    /// An ASTRA geometry as JSON (proj_geom of type fanflat or fanflat_vec, optional vol_geom)
    /// instead of --scan; lengths in ASTRA's world unit.
    #[arg(long, value_name = "FILE")]
    astra: Option<PathBuf>,
    /// With --astra: the sinogram, a .npy of shape (views, detector pixels) in the rows' pixel
    /// order (needed by reconstruct and calibrate).
    #[arg(long, value_name = "FILE", requires = "astra")]
    sinogram: Option<PathBuf>,
    /// Grid side in pixels (square grid), instead of the file's suggestion or the vol_geom; alone
    /// it keeps the field of view.
    #[arg(long, value_name = "N")]
    grid: Option<usize>,
    /// Grid pixel size in the scan's length unit; alone it keeps the grid side.
    #[arg(long, value_name = "H")]
    pixel_size: Option<f64>,
    /// Shrink views, detector pixels and grid by the same factor K (see the three options below).
    #[arg(long, value_name = "K", default_value_t = 1)]
    reduce: usize,
    /// Keep every K-th view (overrides --reduce for views).
    #[arg(long, value_name = "K")]
    view_step: Option<usize>,
    /// Average K neighbouring detector pixels (overrides --reduce for the detector).
    #[arg(long, value_name = "K")]
    pixel_bin: Option<usize>,
    /// Grid with K times fewer, K times larger pixels (overrides --reduce for the grid).
    #[arg(long, value_name = "K")]
    grid_bin: Option<usize>,
}

/// The image solver.
#[derive(Debug, Args)]
struct SolverArgs {
    /// Image solver.
    #[arg(long, value_enum, default_value_t = Method::HybridLsqr)]
    method: Method,
    /// Iterations of the image solver (its upper limit; the default is the solver's own: 100,
    /// FISTA 100, IRN 200 in total).
    #[arg(long, value_name = "N")]
    iterations: Option<usize>,
    /// The ramp filter's window for `--method fbp` and `--first-image fbp`.
    #[arg(long, value_enum, default_value_t = FilterArg::RamLak)]
    filter: FilterArg,
}

/// How calibrate makes its first image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum FirstImageArg {
    ImageStep,
    Fbp,
}

/// FBP's ramp filter window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum FilterArg {
    RamLak,
    SheppLogan,
    Cosine,
    Hamming,
    Hann,
}

impl SolverArgs {
    fn fbp_options(&self) -> FbpOptions {
        let filter = match self.filter {
            FilterArg::RamLak => Filter::RamLak,
            FilterArg::SheppLogan => Filter::SheppLogan,
            FilterArg::Cosine => Filter::Cosine,
            FilterArg::Hamming => Filter::Hamming,
            FilterArg::Hann => Filter::Hann,
        };
        FbpOptions {
            filter,
            ..Default::default()
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Method {
    /// Hybrid LSQR, Tikhonov with the parameter by weighted GCV (stops by itself).
    HybridLsqr,
    /// LSQR, regularized by stopping (semi-convergence).
    Lsqr,
    /// CGLS, regularized by stopping.
    Cgls,
    /// FISTA with nonnegativity.
    Fista,
    /// Iteratively reweighted norms (l1 penalty).
    Irn,
    /// Filtered back-projection (`reconstruct` only; `calibrate --first-image fbp` starts BCD
    /// with it).
    Fbp,
}

impl Method {
    fn name(self) -> &'static str {
        match self {
            Method::HybridLsqr => "hybrid-lsqr",
            Method::Lsqr => "lsqr",
            Method::Cgls => "cgls",
            Method::Fista => "fista",
            Method::Irn => "irn",
            Method::Fbp => "fbp",
        }
    }

    /// The solver and its iteration limit (`None` for FBP, which is not an iterative solver).
    fn build(self, iterations: Option<usize>) -> Option<(LinearMethod, usize)> {
        Some(match self {
            Method::Fbp => return None,
            Method::HybridLsqr => {
                let mut o = HybridLsqrOptions::default();
                o.max_iter = iterations.unwrap_or(o.max_iter);
                let n = o.max_iter;
                (LinearMethod::HybridLsqr(HybridLsqr { options: o }), n)
            }
            Method::Lsqr => {
                let mut o = LsqrOptions::default();
                o.max_iter = iterations.unwrap_or(o.max_iter);
                let n = o.max_iter;
                (LinearMethod::Lsqr(Lsqr { options: o }), n)
            }
            Method::Cgls => {
                let mut o = CglsOptions::default();
                o.max_iter = iterations.unwrap_or(o.max_iter);
                let n = o.max_iter;
                (LinearMethod::Cgls(Cgls { options: o }), n)
            }
            Method::Fista => {
                let mut o = FistaOptions::default();
                o.max_iter = iterations.unwrap_or(o.max_iter);
                let n = o.max_iter;
                (LinearMethod::Fista(Fista { options: o }), n)
            }
            Method::Irn => {
                let mut o = IrnOptions::default();
                o.max_total_iter = iterations.unwrap_or(o.max_total_iter);
                let n = o.max_total_iter;
                (LinearMethod::Irn(Irn { options: o }), n)
            }
        })
    }
}

/// Calibration options.
#[derive(Debug, Args)]
struct CalibrateArgs {
    /// Number of blocks of consecutive views sharing one offset pair (must divide the views).
    #[arg(long, value_name = "K", default_value_t = 12)]
    blocks: usize,
    /// The first record's image: the image solver, or filtered back-projection (faster).
    #[arg(long, value_enum, default_value_t = FirstImageArg::ImageStep)]
    first_image: FirstImageArg,
    /// Bound on each block's source-angle offset, degrees (default: half the mean angular step).
    #[arg(long, value_name = "DEG")]
    angle_bound: Option<f64>,
    /// Bound on each block's source-distance offset, in the scan's length unit (default: 2% of
    /// the mean source distance).
    #[arg(long, value_name = "LENGTH")]
    distance_bound: Option<f64>,
    /// Maximum BCD records (the first reconstruction plus at most N-1 calibration steps).
    #[arg(long, value_name = "N", default_value_t = 10)]
    max_records: usize,
    /// Stop when the image changes by less than this (relative) between records.
    #[arg(long, value_name = "TOL", default_value_t = 1e-3)]
    stop_tol: f64,
    /// Geometry step: tomocal's default (auto), the paper's per-block fits, or variable projection.
    #[arg(long, value_enum, default_value_t = GeometryStepArg::Auto)]
    geometry_step: GeometryStepArg,
    /// Acceleration of the fixed-point iteration.
    #[arg(long, value_enum, default_value_t = AccelArg::None)]
    accel: AccelArg,
    /// Last records on a finer pixel grid (2x, from 128 pixels a side 1.5x): auto (per view,
    /// while the finer grid is at most 512 pixels a side), off, or always.
    #[arg(long, value_enum, default_value_t = RefineArg::Auto)]
    refine: RefineArg,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum GeometryStepArg {
    /// Variable projection, per-view fits for small per-view layouts.
    Auto,
    /// Each block fitted against the current image (implicit filtering).
    PerBlock,
    /// One Gauss-Newton step of variable projection per record.
    Varpro,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum RefineArg {
    /// Per view (one offset pair per view), when the finer grid is at most 512 pixels a side.
    Auto,
    /// No refinement stage.
    Off,
    /// Whatever the blocks and the size.
    Always,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum AccelArg {
    /// None.
    None,
    /// Anderson acceleration of the image.
    Anderson,
}

/// Output and run options.
#[derive(Debug, Args)]
struct RunArgs {
    /// Output folder (created).
    #[arg(long, value_name = "DIR", default_value = "tomocal-out")]
    out: PathBuf,
    /// Worker threads (0: all cores).
    #[arg(long, value_name = "N", default_value_t = 0)]
    threads: usize,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

/// An error of the command line: tomocal's own, or a usage problem the parser cannot see.
#[derive(Debug)]
enum CliError {
    Tomocal(tomocal::Error),
    Usage(String),
}

impl fmt::Display for CliError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CliError::Tomocal(e) => write!(f, "{e}"),
            CliError::Usage(m) => f.write_str(m),
        }
    }
}

impl From<tomocal::Error> for CliError {
    fn from(e: tomocal::Error) -> Self {
        CliError::Tomocal(e)
    }
}

type Result<T> = std::result::Result<T, CliError>;

fn usage<T>(msg: String) -> Result<T> {
    Err(CliError::Usage(msg))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    let run_args = match &cli.command {
        Command::Reconstruct { run, .. }
        | Command::Calibrate { run, .. }
        | Command::Project { run, .. } => run,
    };
    if run_args.threads > 0 {
        // read by rayon when its global pool starts, which has not happened yet
        std::env::set_var("RAYON_NUM_THREADS", run_args.threads.to_string());
    }
    match &cli.command {
        Command::Reconstruct { input, solver, run } => reconstruct(input, solver, run),
        Command::Calibrate {
            input,
            solver,
            calib,
            run,
        } => calibrate(input, solver, calib, run),
        Command::Project { input, image, run } => project(input, image, run),
    }
}

// ---------------------------------------------------------------------------------------------
// Input

/// A scan ready to use, with what the report says about where it came from.
struct Input {
    scan: MeasuredScan,
    /// The input's detector axis ran opposite to tomocal's (ASTRA rows with `u -> -u`): its
    /// sinograms are stored with the pixels in reverse order.
    reversed: bool,
    source: Value,
    unit: &'static str,
    reduction: Reduction,
}

fn io_error(path: &Path, e: std::io::Error) -> CliError {
    CliError::Tomocal(tomocal::Error::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// The HTC `geometry.json` text of one file's description (read back by the library's loader).
fn description_json(d: &ScanDescription, file: &str) -> String {
    json!({
        "source_to_origin_mm": d.source_origin_mm,
        "source_to_detector_mm": d.source_detector_mm,
        "files": { file: {
            "views": d.views(),
            "detector_pixels": d.detector_pixels,
            "detector_pixel_size_mm": d.pixel_size_mm,
            "axis_offset_px": d.axis_offset_px,
            "angles_deg": { "values": d.angles_deg },
            "suggested_grid": { "size": [d.grid_size.0, d.grid_size.1],
                                "pixel_size_mm": d.grid_pixel_size_mm },
        }},
    })
    .to_string()
}

/// The HTC description of an imported ASTRA scan: a flat detector and one source distance.
fn describe_astra(scan: &FanBeam, grid: ImageGrid) -> Result<ScanDescription> {
    let Detector::Flat {
        n_pixels,
        pixel_width,
        source_detector_distance,
        offset,
    } = *scan.detector()
    else {
        return usage("an ASTRA geometry has a flat detector".into());
    };
    let r = scan.views()[0].distance;
    if let Some(i) = scan
        .views()
        .iter()
        .position(|v| (v.distance - r).abs() > 1e-9 * r)
    {
        return usage(format!(
            "view {i} of the ASTRA geometry has source distance {} and view 0 has {r}: the \
             command line reads geometries whose views share one source distance",
            scan.views()[i].distance
        ));
    }
    Ok(ScanDescription {
        source_origin_mm: r,
        source_detector_mm: source_detector_distance,
        detector_pixels: n_pixels,
        pixel_size_mm: pixel_width,
        axis_offset_px: -offset / pixel_width,
        angles_deg: scan
            .views()
            .iter()
            .map(|v| (v.angle - std::f64::consts::PI).to_degrees())
            .collect(),
        grid_size: (grid.ny(), grid.nx()),
        grid_pixel_size_mm: grid.pixel_size(),
    })
}

/// The grid after `--grid` / `--pixel-size`.
fn override_grid(a: &InputArgs, rows: usize, cols: usize, h: f64) -> Result<(usize, usize, f64)> {
    if let Some(h) = a.pixel_size {
        if !(h.is_finite() && h > 0.0) {
            return usage(format!("--pixel-size {h}: expected a positive length"));
        }
    }
    Ok(match (a.grid, a.pixel_size) {
        (None, None) => (rows, cols, h),
        (Some(n), None) => (n, n, h * rows.max(cols) as f64 / n.max(1) as f64),
        (None, Some(p)) => (rows, cols, p),
        (Some(n), Some(p)) => (n, n, p),
    })
}

fn load_input(a: &InputArgs, need_sinogram: bool) -> Result<Input> {
    let reduction = Reduction {
        view_step: a.view_step.unwrap_or(a.reduce),
        pixel_bin: a.pixel_bin.unwrap_or(a.reduce),
        grid_bin: a.grid_bin.unwrap_or(a.reduce),
    };
    let (mut desc, sino_path, file, reversed, source, unit) = if let Some(dir) = &a.scan {
        let json_path = dir.join("geometry.json");
        let text = std::fs::read_to_string(&json_path).map_err(|e| io_error(&json_path, e))?;
        let desc = ScanDescription::from_json_str(&text, &a.file).map_err(|e| match e {
            tomocal::Error::Format { reason, .. } => tomocal::Error::Format {
                path: json_path.display().to_string(),
                reason,
            },
            other => other,
        })?;
        let source = json!({ "scan": dir.display().to_string(), "file": a.file });
        (desc, dir.join(&a.file), a.file.clone(), false, source, "mm")
    } else {
        let path = a.astra.as_ref().expect("clap requires --scan or --astra");
        let g = AstraGeometry::load(path)?;
        let import = g.proj.import()?;
        let grid = match (g.grid, a.grid) {
            (Some(grid), _) => grid,
            (None, Some(n)) => ImageGrid::new(n, n, 1.0)?,
            (None, None) => {
                return usage(format!(
                    "{} has no vol_geom: give the grid with --grid N (and --pixel-size H)",
                    path.display()
                ))
            }
        };
        let desc = describe_astra(&import.geometry, grid)?;
        let sino = match (&a.sinogram, need_sinogram) {
            (Some(s), _) => s.clone(),
            (None, true) => {
                return usage("--astra needs the sinogram: --sinogram FILE.npy".into());
            }
            (None, false) => PathBuf::new(),
        };
        let file = sino
            .file_name()
            .map_or("sinogram.npy".into(), |f| f.to_string_lossy().into_owned());
        let source = json!({
            "astra": path.display().to_string(),
            "sinogram": a.sinogram.as_ref().map(|s| s.display().to_string()),
            "reversed_detector_axis": import.reversed,
        });
        (
            desc,
            sino,
            file,
            import.reversed,
            source,
            "ASTRA world unit",
        )
    };
    let (rows, cols, h) = override_grid(
        a,
        desc.grid_size.0,
        desc.grid_size.1,
        desc.grid_pixel_size_mm,
    )?;
    desc.grid_size = (rows, cols);
    desc.grid_pixel_size_mm = h;
    let sinogram = if need_sinogram {
        read_npy(&sino_path)?
    } else {
        NpyArray {
            shape: vec![desc.views(), desc.detector_pixels],
            data: vec![0.0; desc.views() * desc.detector_pixels],
        }
    };
    let label = if need_sinogram {
        sino_path.display().to_string()
    } else {
        file.clone()
    };
    let mut scan = MeasuredScan::from_json_str(&description_json(&desc, &file), &file, sinogram)
        .map_err(|e| match e {
            tomocal::Error::Format { reason, .. } => CliError::Tomocal(tomocal::Error::Format {
                path: label,
                reason,
            }),
            other => CliError::Tomocal(other),
        })?;
    if reversed {
        // into tomocal's pixel order (the rays are the same)
        scan.sinogram
            .chunks_mut(desc.detector_pixels)
            .for_each(|r| r.reverse());
    }
    let scan = scan.reduced(&reduction)?;
    Ok(Input {
        scan,
        reversed,
        source,
        unit,
        reduction,
    })
}

impl Input {
    /// `geometry` (of this input's grid) as ASTRA JSON in the input's pixel order: parametric
    /// when it can be, and vector rows with `u -> -u` when the input's axis was reversed.
    fn astra(&self, geometry: &FanBeam) -> Result<AstraGeometry> {
        let mut proj = ProjGeom::from_fan_beam(geometry)?;
        if self.reversed {
            proj = proj.to_vec()?;
            if let ProjGeom::FanFlatVec { vectors, .. } = &mut proj {
                for r in vectors {
                    r.detector_step = [-r.detector_step[0], -r.detector_step[1]];
                }
            }
        }
        Ok(AstraGeometry {
            proj,
            grid: Some(self.scan.grid),
        })
    }

    fn report(&self) -> Value {
        let g = &self.scan.grid;
        let geometry = self
            .astra(&self.scan.geometry)
            .ok()
            .and_then(|a| serde_json::from_str::<Value>(&a.to_json_string()).ok())
            .unwrap_or(Value::Null);
        json!({
            "input": self.source,
            "length_unit": self.unit,
            "reduction": {
                "view_step": self.reduction.view_step,
                "pixel_bin": self.reduction.pixel_bin,
                "grid_bin": self.reduction.grid_bin,
            },
            "views": self.scan.n_views(),
            "detector_pixels": self.scan.n_pixels(),
            "grid": { "rows": g.ny(), "cols": g.nx(), "pixel_size": g.pixel_size() },
            "geometry_astra": geometry,
        })
    }

    /// A sinogram of the scan in the input's pixel order.
    fn to_input_order(&self, mut sino: Vec<f64>) -> Vec<f64> {
        if self.reversed {
            sino.chunks_mut(self.scan.n_pixels())
                .for_each(|r| r.reverse());
        }
        sino
    }
}

// ---------------------------------------------------------------------------------------------
// Output

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// `||A x - b|| / ||b||`.
fn rel_residual(grid: ImageGrid, scan: &FanBeam, x: &[f64], b: &[f64], par: Par) -> Result<f64> {
    let a = MatrixFreeProjector::new(grid, scan.clone())?;
    let mut y = vec![0.0; a.nrows()];
    a.apply(x, &mut y, par);
    y.iter_mut().zip(b).for_each(|(y, b)| *y -= b);
    Ok(norm(&y) / norm(b))
}

/// Writes `name.npy` and `name.png` of a `rows x cols` array; returns the file names.
fn write_array(out: &Path, name: &str, rows: usize, cols: usize, data: &[f64]) -> Result<Value> {
    std::fs::create_dir_all(out).map_err(|e| io_error(out, e))?;
    let npy = format!("{name}.npy");
    let png = format!("{name}.png");
    write_npy(out.join(&npy), &[rows, cols], data)?;
    write_png(out.join(&png), rows, cols, data, None)?;
    Ok(json!([npy, png]))
}

/// An image as `.npy` and plain `.png` (`write_array`), and a figure `{name}_figure.png` with a
/// title, a colour bar in 1/`unit` and a scale bar in `unit`.
fn write_image(out: &Path, name: &str, title: &str, inp: &Input, data: &[f64]) -> Result<Value> {
    let grid = inp.scan.grid;
    let mut files = write_array(out, name, grid.ny(), grid.nx(), data)?;
    let figure = format!("{name}_figure.png");
    let unit = if inp.unit == "mm" { "mm" } else { "units" };
    ImageFigure::new(data, grid)
        .title(title)
        .units(&format!("attenuation (1/{unit})"))
        .scale_bar(ScaleBar::physical(unit))
        .write_png(out.join(&figure))?;
    if let Value::Array(list) = &mut files {
        list.push(Value::from(figure));
    }
    Ok(files)
}

fn write_report(out: &Path, report: &Value) -> Result<()> {
    let path = out.join("report.json");
    let text = serde_json::to_string_pretty(report).expect("JSON values serialize");
    std::fs::write(&path, text + "\n").map_err(|e| io_error(&path, e))
}

// ---------------------------------------------------------------------------------------------
// Progress

/// An indicatif bar on stderr (drawn only on a terminal) driven by the observers.
struct Bar(ProgressBar);

impl Bar {
    fn new(len: usize, what: &str, quiet: bool) -> Self {
        if quiet {
            return Bar(ProgressBar::hidden());
        }
        let pb = ProgressBar::new(len as u64);
        pb.set_style(
            ProgressStyle::with_template("{prefix} [{bar:20}] {pos}/{len} {elapsed} {wide_msg}")
                .expect("the template is valid")
                .progress_chars("=> "),
        );
        pb.set_prefix(what.to_string());
        Bar(pb)
    }
}

impl Observer<LinearRecord> for Bar {
    fn on_iter(&mut self, r: &LinearRecord) -> Control {
        self.0.set_position(r.iter as u64);
        self.0
            .set_message(format!("residual {:.3e}", r.rel_residual));
        Control::Continue
    }
}

impl Observer<BcdRecord> for Bar {
    fn on_iter(&mut self, r: &BcdRecord) -> Control {
        self.0.set_position(r.iter as u64);
        self.0.set_message(format!(
            "record {}: residual {:.4e}",
            r.iter, r.rel_residual
        ));
        Control::Continue
    }

    fn on_progress(&mut self, event: &ProgressEvent) {
        match *event {
            ProgressEvent::LinearIteration {
                record,
                stage,
                iteration,
            } => self
                .0
                .set_message(format!("record {record}: {stage}, iteration {iteration}")),
            ProgressEvent::BlocksFitted {
                record,
                done,
                total,
            } => self
                .0
                .set_message(format!("record {record}: geometry blocks {done}/{total}")),
            _ => {}
        }
    }
}

impl Drop for Bar {
    fn drop(&mut self) {
        self.0.finish_and_clear();
    }
}

// ---------------------------------------------------------------------------------------------
// Commands

fn par(run: &RunArgs) -> Par {
    Par::rayon(run.threads)
}

fn reconstruct(input: &InputArgs, solver: &SolverArgs, run: &RunArgs) -> Result<()> {
    let inp = load_input(input, true)?;
    let scan = &inp.scan;
    let start = Instant::now();
    let (x, solver_name, max_iter, iterations, stop) = match solver.method.build(solver.iterations)
    {
        None => {
            let fbp = Fbp::new(&scan.geometry, &scan.grid, &solver.fbp_options())?;
            let x = fbp.reconstruct(&scan.sinogram, par(run))?;
            (
                x,
                "fbp".to_string(),
                0,
                0,
                "filtered back-projection".to_string(),
            )
        }
        Some((method, max_iter)) => {
            let a = MatrixFreeProjector::new(scan.grid, scan.geometry.clone())?;
            let problem = LinearProblem::new(&a, &scan.sinogram).with_par(par(run));
            let mut bar = Bar::new(max_iter, "reconstruct", run.quiet);
            let res = method.solve(&problem, &mut bar)?;
            let (iterations, stop) = (res.info.iterations, res.info.stop.to_string());
            (res.x, method.name().to_string(), max_iter, iterations, stop)
        }
    };
    let seconds = start.elapsed().as_secs_f64();
    let residual = rel_residual(scan.grid, &scan.geometry, &x, &scan.sinogram, par(run))?;
    let (rows, cols) = (scan.grid.ny(), scan.grid.nx());
    let title = format!("{}: {solver_name}", inp.scan.file);
    let files = write_image(&run.out, "reconstruction", &title, &inp, &x)?;
    let mut report = inp.report();
    let extra = json!({
        "command": "reconstruct",
        "tomocal_version": env!("CARGO_PKG_VERSION"),
        "method": solver.method.name(),
        "solver": solver_name,
        "max_iterations": max_iter,
        "iterations": iterations,
        "stop": stop,
        "relative_residual": residual,
        "seconds": seconds,
        "outputs": { "image": files },
    });
    merge(&mut report, extra);
    write_report(&run.out, &report)?;
    if !run.quiet {
        eprintln!(
            "reconstructed {rows} x {cols} with {solver_name} in {iterations} iterations \
             ({seconds:.2} s), relative residual {residual:.4e}; wrote {}",
            run.out.display()
        );
    }
    Ok(())
}

fn merge(into: &mut Value, from: Value) {
    if let (Value::Object(a), Value::Object(b)) = (into, from) {
        a.extend(b);
    }
}

fn run_bcd<A: FixedPointAccelerator + Clone>(
    method: LinearMethod,
    accel: A,
    options: BcdOptions,
    problem: &BcdProblem,
    bar: &mut Bar,
) -> tomocal::Result<tomocal::BcdResult> {
    Bcd::new(method, ImplicitFiltering::default(), accel)
        .with_options(options)
        .run(problem, bar)
}

fn calibrate(
    input: &InputArgs,
    solver: &SolverArgs,
    c: &CalibrateArgs,
    run: &RunArgs,
) -> Result<()> {
    let inp = load_input(input, true)?;
    let scan = &inp.scan;
    let nv = scan.n_views();
    let layout = ParamLayout::blocks(nv, c.blocks)?;
    let angles = scan.geometry.angles_deg();
    let step = if nv > 1 {
        angles.windows(2).map(|w| (w[1] - w[0]).abs()).sum::<f64>() / (nv - 1) as f64
    } else {
        1.0
    };
    let angle_bound = c.angle_bound.unwrap_or(step / 2.0);
    let mean_r = scan
        .geometry
        .views()
        .iter()
        .map(|v| v.distance)
        .sum::<f64>()
        / nv as f64;
    let distance_bound = c.distance_bound.unwrap_or(0.02 * mean_r);
    for (name, v) in [
        ("--angle-bound", angle_bound),
        ("--distance-bound", distance_bound),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return usage(format!("{name} {v}: expected a finite number >= 0"));
        }
    }
    let bounds = Bounds::per_block(&layout, angle_bound.to_radians(), distance_bound)?;
    let problem = BcdProblem::measured(scan, layout, &bounds)?;
    let Some((method, max_iter)) = solver.method.build(solver.iterations) else {
        return usage(
            "--method fbp: calibrate needs an iterative image solver; start it with FBP by \
             --first-image fbp"
                .into(),
        );
    };
    let options = BcdOptions {
        max_iter: c.max_records,
        stop_tol: c.stop_tol,
        geometry_step: match c.geometry_step {
            GeometryStepArg::Auto => GeometryStep::default(),
            GeometryStepArg::PerBlock => GeometryStep::PerBlock,
            GeometryStepArg::Varpro => GeometryStep::VariableProjection(VarProOptions::default()),
        },
        first_image: match c.first_image {
            FirstImageArg::ImageStep => FirstImage::ImageStep,
            FirstImageArg::Fbp => FirstImage::Fbp(solver.fbp_options()),
        },
        refine: match c.refine {
            RefineArg::Auto => Refine::default(),
            RefineArg::Off => Refine::Off,
            RefineArg::Always => Refine::Always(FinerGrid::default()),
        },
        par: par(run),
        ..Default::default()
    };
    options.validate()?;
    let start = Instant::now();
    let res = {
        let refined = options.refine.stage_for(&problem).map_or(0, |f| f.records);
        let mut bar = Bar::new(c.max_records + refined, "calibrate", run.quiet);
        match c.accel {
            AccelArg::None => run_bcd(
                method.clone(),
                NoAcceleration::new(),
                options,
                &problem,
                &mut bar,
            ),
            AccelArg::Anderson => run_bcd(
                method.clone(),
                Anderson::default(),
                options,
                &problem,
                &mut bar,
            ),
        }?
    };
    let seconds = start.elapsed().as_secs_f64();
    let calibrated = scan.geometry.with_views(res.views.clone())?;
    let b = &scan.sinogram;
    let residual0 = rel_residual(scan.grid, &scan.geometry, &res.x_initial, b, par(run))?;
    let residual = rel_residual(scan.grid, &calibrated, &res.x, b, par(run))?;
    let out = &run.out;
    let file = &inp.scan.file;
    let image = write_image(
        out,
        "calibrated",
        &format!("{file}: calibrated"),
        &inp,
        &res.x,
    )?;
    let title = format!("{file}: stated geometry (first image)");
    let initial = write_image(out, "uncalibrated", &title, &inp, &res.x_initial)?;
    let geometry_path = out.join("calibrated_geometry.astra.json");
    let calibrated_astra = inp.astra(&calibrated)?;
    std::fs::write(&geometry_path, calibrated_astra.to_json_string() + "\n")
        .map_err(|e| io_error(&geometry_path, e))?;
    let offsets: Vec<Value> = res
        .block_offsets(&layout)?
        .iter()
        .enumerate()
        .map(|(k, b)| {
            json!({
                "block": k,
                "views": [b.views.start, b.views.end],
                "angle_deg": b.angle_deg,
                "distance": b.distance,
            })
        })
        .collect();
    let history: Vec<Value> = res
        .history
        .iter()
        .map(|r| {
            json!({
                "record": r.iter,
                "relative_residual": r.rel_residual,
                "relative_change": r.rel_change,
                "linear_iterations": r.linear_iterations,
                "seconds": r.elapsed.as_secs_f64(),
            })
        })
        .collect();
    let mut report = inp.report();
    merge(
        &mut report,
        json!({
            "command": "calibrate",
            "tomocal_version": env!("CARGO_PKG_VERSION"),
            "method": solver.method.name(),
            "solver": method.name(),
            "max_iterations": max_iter,
            "blocks": c.blocks,
            "bounds": { "angle_deg": angle_bound, "distance": distance_bound },
            "geometry_step": format!("{:?}", c.geometry_step).to_lowercase(),
            "accel": format!("{:?}", c.accel).to_lowercase(),
            "max_records": c.max_records,
            "records": res.history.len(),
            "iterations": res.history.iter().map(|r| r.linear_iterations).sum::<usize>(),
            "stop": res.stop.to_string(),
            "kept_start": res.kept_start,
            "relative_residual_uncalibrated": residual0,
            "relative_residual": residual,
            "seconds": seconds,
            "offsets": offsets,
            "history": history,
            "outputs": {
                "image": image,
                "uncalibrated_image": initial,
                "geometry": "calibrated_geometry.astra.json",
            },
        }),
    );
    write_report(out, &report)?;
    if !run.quiet {
        eprintln!(
            "calibrated {} blocks in {} records ({seconds:.2} s): relative residual \
             {residual0:.4e} -> {residual:.4e}; wrote {}",
            c.blocks,
            res.history.len(),
            out.display()
        );
        for b in res.block_offsets(&layout)? {
            eprintln!("  {b}");
        }
    }
    Ok(())
}

fn project(input: &InputArgs, image: &Path, run: &RunArgs) -> Result<()> {
    let inp = load_input(input, false)?;
    let scan = &inp.scan;
    let img = read_npy(image)?;
    let (rows, cols) = (scan.grid.ny(), scan.grid.nx());
    if img.shape != [rows, cols] {
        return usage(format!(
            "{}: image of shape {:?}, the grid is {rows} x {cols} (rows x cols); set the grid \
             with --grid / --pixel-size or the reduction",
            image.display(),
            img.shape
        ));
    }
    let start = Instant::now();
    let a = MatrixFreeProjector::new(scan.grid, scan.geometry.clone())?;
    let mut y = vec![0.0; a.nrows()];
    a.apply(&img.data, &mut y, par(run));
    let seconds = start.elapsed().as_secs_f64();
    let y = inp.to_input_order(y);
    let files = write_array(&run.out, "sinogram", scan.n_views(), scan.n_pixels(), &y)?;
    let mut report = inp.report();
    merge(
        &mut report,
        json!({
            "command": "project",
            "tomocal_version": env!("CARGO_PKG_VERSION"),
            "image": image.display().to_string(),
            "seconds": seconds,
            "outputs": { "sinogram": files },
        }),
    );
    write_report(&run.out, &report)?;
    if !run.quiet {
        eprintln!(
            "projected {rows} x {cols} onto {} views x {} pixels ({seconds:.3} s); wrote {}",
            scan.n_views(),
            scan.n_pixels(),
            run.out.display()
        );
    }
    Ok(())
}
