//! Command line, problems, accelerator dispatch and output helpers of `paper_experiments`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tomocal::accel::{
    AccelStep, Anderson, CrossedSecant, FixedPointAccelerator, FixedPointMap, IronsTuck,
    NoAcceleration,
};
use tomocal::bcd::{
    Bcd, BcdOptions, BcdProblem, BcdRecord, BcdResult, FixedPointOn, GeometryStep, Progress, Refine,
};
use tomocal::linear::{Fista, HybridLsqr, Irn, LinearMethod, LinearProblem, LinearSolver};
use tomocal::nonlinear::ImplicitFiltering;
use tomocal::observe::{Control, NoObserver, Observer};
use tomocal::problem::{PhantomChoice, TestProblem, TestProblemOptions};
use tomocal::{Error, Par, Result};

/// Which reading of the paper's solver-comparison intervals to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interval {
    /// The MATLAB code's reading: `Rpert = 0.5` and `1`, i.e. widths 0.5 and 1
    /// (`U(-0.25, 0.25)` and `U(-0.5, 0.5)`).
    Code,
    /// The paper's text: `U(-0.5, 0.5)` and `U(-1, 1)`, i.e. widths 1 and 2.
    Text,
}

/// Parsed command line.
#[derive(Debug, Clone)]
pub struct Args {
    pub cmd: String,
    pub small: bool,
    pub out: Option<PathBuf>,
    pub n512: bool,
    pub seed: Option<u64>,
    pub spine: PathBuf,
    pub iters: Option<usize>,
    pub interval: Interval,
    pub warm_start: bool,
    pub no_safeguard: bool,
    pub varpro: bool,
    pub quiet: bool,
    pub methods: Option<Vec<String>>,
    pub n: Option<usize>,
}

pub const USAGE: &str = "\
usage: paper_experiments <speedup|accelerators|fixedpoint|solvers|stopping|all> [options]

options:
  --small            reduced sizes (N = 32/64, fewer iterations), well under a minute each
  --out DIR          output folder (default results/paper/<sub-command>; with `all`, DIR/<sub-command>)
  --n512             speedup: also N = 512
  --seed S           seed of the perturbations and the noise (default: 4 for the spine
                     experiments, 5 for the Shepp-Logan ones, as the paper's scripts)
  --spine PATH       the spine image (default ../shared/data/spine_256.npy)
  --iters K          BCD records per run (overrides the defaults: 20 full size)
  --n N              image size of accelerators, fixedpoint, solvers, stopping (overrides the
                     defaults: 256 full size; the spine needs a divisor of 256)
  --interval code|text
                     solvers: perturbation widths 0.5 and 1 (code, default) or 1 and 2 (text)
  --warm-start       start every image solve from the previous image (default: from zero, as the
                     paper's code and the driver's default; --cold-start says so explicitly)
  --no-safeguard     accept accelerated images that raise the data misfit, as the paper's code
  --varpro           tomocal's default geometry step (variable projection with the
                     common-distance scan) instead of the paper's per-block implicit filtering
  --methods LIST     accelerators, fixedpoint: only these of BCD,CS,AA,IT (comma-separated)
  --quiet            no per-iteration progress lines";

impl Args {
    pub fn parse() -> Result<Self> {
        let mut it = std::env::args().skip(1);
        let mut args = Args {
            cmd: String::new(),
            small: false,
            out: None,
            n512: false,
            seed: None,
            spine: PathBuf::from("../shared/data/spine_256.npy"),
            iters: None,
            interval: Interval::Code,
            warm_start: false,
            no_safeguard: false,
            varpro: false,
            quiet: false,
            methods: None,
            n: None,
        };
        let bad =
            |option: &'static str, value: String, expected: &'static str| Error::InvalidOption {
                option,
                value,
                expected,
            };
        while let Some(a) = it.next() {
            let mut value = |name: &'static str| {
                it.next()
                    .ok_or_else(|| bad(name, "(missing)".into(), "a value after the flag"))
            };
            match a.as_str() {
                "--small" => args.small = true,
                "--n512" => args.n512 = true,
                "--warm-start" => args.warm_start = true,
                "--cold-start" => args.warm_start = false,
                "--no-safeguard" => args.no_safeguard = true,
                "--varpro" => args.varpro = true,
                "--quiet" => args.quiet = true,
                "--out" => args.out = Some(PathBuf::from(value("--out")?)),
                "--spine" => args.spine = PathBuf::from(value("--spine")?),
                "--methods" => {
                    let v = value("--methods")?;
                    let list: Vec<String> = v.split(',').map(|m| m.trim().to_string()).collect();
                    if let Some(m) = list
                        .iter()
                        .find(|m| !["BCD", "CS", "AA", "IT"].contains(&m.as_str()))
                    {
                        return Err(bad("--methods", m.clone(), "a list of BCD, CS, AA, IT"));
                    }
                    args.methods = Some(list);
                }
                "--seed" => {
                    let v = value("--seed")?;
                    args.seed = Some(v.parse().map_err(|_| bad("--seed", v, "an integer"))?);
                }
                "--n" => {
                    let v = value("--n")?;
                    let n: usize = v
                        .parse()
                        .map_err(|_| bad("--n", v.clone(), "an image size >= 8"))?;
                    if n < 8 {
                        return Err(bad("--n", v, "an image size >= 8"));
                    }
                    args.n = Some(n);
                }
                "--iters" => {
                    let v = value("--iters")?;
                    let k: usize = v
                        .parse()
                        .map_err(|_| bad("--iters", v.clone(), "an integer >= 2"))?;
                    if k < 2 {
                        return Err(bad("--iters", v, "an integer >= 2"));
                    }
                    args.iters = Some(k);
                }
                "--interval" => {
                    let v = value("--interval")?;
                    args.interval = match v.as_str() {
                        "code" => Interval::Code,
                        "text" => Interval::Text,
                        _ => return Err(bad("--interval", v, "`code` or `text`")),
                    };
                }
                "-h" | "--help" => {
                    println!("{USAGE}");
                    std::process::exit(0);
                }
                s if s.starts_with('-') => {
                    return Err(bad("flag", s.to_string(), "one of the flags in --help"))
                }
                s if args.cmd.is_empty() => args.cmd = s.to_string(),
                s => return Err(bad("argument", s.to_string(), "a single sub-command")),
            }
        }
        if args.cmd.is_empty() {
            return Err(bad(
                "sub-command",
                "(none)".into(),
                "speedup, accelerators, fixedpoint, solvers, stopping or all",
            ));
        }
        Ok(args)
    }

    /// The output folder of sub-command `sub` (created).
    pub fn out_dir(&self, sub: &str) -> Result<PathBuf> {
        let dir = match (&self.out, self.cmd.as_str()) {
            (Some(d), "all") => d.join(sub),
            (Some(d), _) => d.clone(),
            (None, _) => PathBuf::from("results/paper").join(sub),
        };
        std::fs::create_dir_all(&dir).map_err(|e| Error::Io {
            path: dir.display().to_string(),
            message: e.to_string(),
        })?;
        Ok(dir)
    }

    /// The accelerators selected with `--methods` (all four by default).
    pub fn accels(&self) -> Vec<(&'static str, Accel)> {
        Accel::all()
            .into_iter()
            .filter(|(l, _)| {
                self.methods
                    .as_ref()
                    .is_none_or(|m| m.iter().any(|x| x == l))
            })
            .collect()
    }

    /// BCD options from the flags: exactly `max_iter` records (the paper ran a fixed number of
    /// iterations, so the relative-change stop is off; the `stopping` experiment sets its own).
    pub fn bcd_options(&self, max_iter: usize, par: Par) -> BcdOptions {
        BcdOptions {
            max_iter,
            stop_tol: 0.0,
            warm_start: self.warm_start,
            safeguard: !self.no_safeguard,
            // the paper's experiments use the paper's geometry step unless asked otherwise
            geometry_step: if self.varpro {
                GeometryStep::default()
            } else {
                GeometryStep::PerBlock
            },
            // the paper's method has no refinement stage; on the paper's data (made on the
            // reconstruction's own grid) a finer grid only adds model error (the 256^2 per-view
            // sweep: image error 0.181 with it against 0.094 without)
            refine: Refine::Off,
            par,
            ..Default::default()
        }
    }

    /// A line describing the driver settings, for the tables.
    pub fn settings_line(&self) -> String {
        format!(
            "image solves {} start; driver safeguard {}; implicit filtering with default options \
             (budget 800 per block fit)",
            if !self.warm_start {
                "cold (zero, as the paper's code)"
            } else {
                "warm (previous image)"
            },
            if self.no_safeguard {
                "off (as the paper's code)"
            } else {
                "on"
            }
        )
    }
}

/// The accelerators behind one `Clone` type, so one `Bcd` type runs them all.
#[derive(Debug, Clone)]
pub enum Accel {
    None(NoAcceleration),
    Anderson(Box<Anderson>),
    Secant(CrossedSecant),
    IronsTuck(IronsTuck),
}

impl Accel {
    /// The four methods of the paper's figure, with its labels.
    pub fn all() -> Vec<(&'static str, Accel)> {
        vec![
            ("BCD", Accel::None(NoAcceleration::new())),
            ("CS", Accel::Secant(CrossedSecant::default())),
            ("AA", Accel::Anderson(Box::default())),
            ("IT", Accel::IronsTuck(IronsTuck::default())),
        ]
    }
}

impl FixedPointAccelerator for Accel {
    fn name(&self) -> &'static str {
        match self {
            Accel::None(a) => a.name(),
            Accel::Anderson(a) => a.name(),
            Accel::Secant(a) => a.name(),
            Accel::IronsTuck(a) => a.name(),
        }
    }

    fn reset(&mut self) {
        match self {
            Accel::None(a) => a.reset(),
            Accel::Anderson(a) => a.reset(),
            Accel::Secant(a) => a.reset(),
            Accel::IronsTuck(a) => a.reset(),
        }
    }

    fn step(&mut self, g: &mut FixedPointMap<'_>, x: &[f64]) -> Result<AccelStep> {
        match self {
            Accel::None(a) => a.step(g, x),
            Accel::Anderson(a) => a.step(g, x),
            Accel::Secant(a) => a.step(g, x),
            Accel::IronsTuck(a) => a.step(g, x),
        }
    }
}

/// The three image solvers of the paper's comparison, with IR Tools' defaults.
pub fn solvers() -> Vec<(&'static str, LinearMethod)> {
    vec![
        (
            "hybrid LSQR",
            LinearMethod::HybridLsqr(HybridLsqr::default()),
        ),
        ("IRN", LinearMethod::Irn(Irn::default())),
        ("FISTA", LinearMethod::Fista(Fista::default())),
    ]
}

/// A test problem with the paper's common settings (180 views over 0:2:358, R = 2, 1% noise).
#[allow(clippy::too_many_arguments)]
pub fn problem(
    n: usize,
    phantom: PhantomChoice,
    n_blocks: usize,
    width: f64,
    distance_bound: f64,
    angle_bound: f64,
    seed: u64,
) -> Result<TestProblem> {
    TestProblemOptions {
        n,
        phantom,
        n_blocks,
        distance_perturbation: width,
        angle_perturbation_deg: width,
        distance_bound,
        angle_bound,
        seed,
        ..Default::default()
    }
    .build()
}

/// Relative error `||x - t|| / ||t||`.
pub fn rel_err(x: &[f64], t: &[f64]) -> f64 {
    let num: f64 = x.iter().zip(t).map(|(a, b)| (a - b).powi(2)).sum();
    let den: f64 = t.iter().map(|v| v * v).sum();
    (num / den).sqrt()
}

/// The reconstruction with the true geometry (the floor) and its relative error.
pub fn floor(p: &TestProblem, linear: &LinearMethod) -> Result<(Vec<f64>, f64)> {
    let a = p.true_operator()?;
    let res = linear.solve(&LinearProblem::new(&a, &p.b), &mut NoObserver)?;
    let e = rel_err(&res.x, &p.x_true);
    Ok((res.x, e))
}

/// Prints progress lines (prefixed with the run's label) unless quiet.
struct Labelled<'a> {
    label: &'a str,
    quiet: bool,
}

impl Observer<BcdRecord> for Labelled<'_> {
    fn on_iter(&mut self, r: &BcdRecord) -> Control {
        if !self.quiet {
            eprint!("{:<22}", self.label);
            Observer::<BcdRecord>::on_iter(&mut Progress, r);
        }
        Control::Continue
    }
}

/// One BCD run with its label.
pub struct Run {
    pub label: String,
    pub res: BcdResult,
}

impl Run {
    pub fn last(&self) -> &BcdRecord {
        self.res.history.last().expect("at least one record")
    }

    /// Sweeps (evaluations of `g`) after the initial reconstruction.
    pub fn g_evals(&self) -> usize {
        self.res.history[1..].iter().map(|r| r.g_evals).sum()
    }

    pub fn safeguards(&self) -> usize {
        self.res
            .history
            .iter()
            .filter(|r| r.rejected || r.accel_safeguard)
            .count()
    }

    pub fn secs(&self) -> f64 {
        self.res.elapsed.as_secs_f64()
    }

    /// Mean time of one sweep (geometry + image step) over records 2.. (NaN with one record).
    pub fn per_sweep(&self) -> f64 {
        let h = &self.res.history[1..];
        let g: usize = h.iter().map(|r| r.g_evals).sum();
        let t: f64 = h
            .iter()
            .map(|r| (r.geometry_time + r.image_time).as_secs_f64())
            .sum();
        t / g as f64
    }

    /// A curve of the history: (record, f(errors)).
    pub fn curve(&self, f: fn(&tomocal::bcd::TruthErrors) -> f64) -> Vec<(f64, f64)> {
        self.res
            .history
            .iter()
            .filter_map(|r| r.errors.map(|e| (r.iter as f64, f(&e))))
            .collect()
    }
}

/// Runs BCD with hybrid LSQR / implicit filtering / `accel` (or another image solver).
#[allow(clippy::too_many_arguments)]
pub fn run_bcd(
    label: &str,
    p: &TestProblem,
    linear: LinearMethod,
    accel: Accel,
    options: BcdOptions,
    fixed_point: FixedPointOn,
    quiet: bool,
) -> Result<Run> {
    let t = Instant::now();
    let bcd = Bcd::new(linear, ImplicitFiltering::default(), accel).with_options(BcdOptions {
        fixed_point,
        ..options
    });
    let res = bcd.run(&BcdProblem::from_test(p), &mut Labelled { label, quiet })?;
    if !quiet {
        eprintln!(
            "{label}: {} records, {} in {:.1} s",
            res.history.len(),
            res.stop,
            t.elapsed().as_secs_f64()
        );
    }
    Ok(Run {
        label: label.to_string(),
        res,
    })
}

fn io(path: &Path, e: std::io::Error) -> Error {
    Error::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Writes `text` to `path`.
pub fn write_text(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).map_err(|e| io(path, e))
}

/// Writes a run's history as CSV.
pub fn write_history(dir: &Path, run: &Run) -> Result<()> {
    let slug: String = run
        .label
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    let mut s = String::from(
        "iter,rel_change,rel_residual,image_err,angle_err,r_err,param_err,linear_iters,nls_evals,\
         g_evals,safeguard,geometry_s,image_s,elapsed_s\n",
    );
    for r in &run.res.history {
        let e = r.errors;
        let f = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.6e}"));
        let _ = writeln!(
            s,
            "{},{},{:.6e},{},{},{},{},{},{},{},{},{:.4},{:.4},{:.4}",
            r.iter,
            f(r.rel_change),
            r.rel_residual,
            f(e.map(|e| e.image)),
            f(e.map(|e| e.angle)),
            f(e.map(|e| e.distance)),
            f(e.map(|e| e.combined)),
            r.linear_iterations,
            r.nls_evals,
            r.g_evals,
            (r.rejected || r.accel_safeguard) as u8,
            r.geometry_time.as_secs_f64(),
            r.image_time.as_secs_f64(),
            r.elapsed.as_secs_f64()
        );
    }
    write_text(&dir.join(format!("history_{slug}.csv")), &s)
}

/// The gray window of an image: its (min, max).
pub fn window(x: &[f64]) -> (f64, f64) {
    let lo = x.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = x.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (lo, if hi > lo { hi } else { lo + 1.0 })
}

/// Formats an optional number.
pub fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |v| format!("{v:.digits$}"))
}
