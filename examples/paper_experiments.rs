//! The experiments of the paper's section 5 (Meyer, Chung, Nagy et al., TomoREU 2021), run with
//! the BCD driver, side by side with the paper's numbers.
//!
//! ```text
//! cargo run --release --example paper_experiments -- <sub-command> [--small] [--out DIR] ...
//! ```
//!
//! | sub-command | the paper | what runs |
//! |---|---|---|
//! | `speedup` | table 1 | Shepp-Logan, U(-0.25, 0.25), per-view, N = 32..256 (512 with `--n512`): 1 thread vs all |
//! | `accelerators` | figure "AccelComp", table 2 | spine, per-view, U(-0.5, 0.5), 20 records: none / CS / AA / IT |
//! | `fixedpoint` | table 3 | the same, fixed point on x vs on (x, p) |
//! | `solvers` | figures "IterComp" 1-2 | Shepp-Logan, per-view, hybrid LSQR / IRN / FISTA, two perturbation sizes |
//! | `stopping` | figures "BCDStop", "AAStop" | spine, per-view, U(-0.25, 0.25), tolerance 0.03: none vs AA |
//! | `all` | | everything (`fixedpoint` reuses the x runs of `accelerators`) |
//!
//! Each writes `table.md`, PNG plots and one CSV history per run into `results/paper/<sub-command>/`
//! (or `--out DIR`). `--small` runs reduced sizes (N = 32/64, fewer records) in well under a
//! minute each on 2 cores. `--help` lists the flags. The spine experiments need
//! `../shared/data/spine_256.npy` (or `--spine PATH`) and say so clearly when it is missing.

#[path = "common/mod.rs"]
mod common;
#[path = "paper/setup.rs"]
mod setup;

use setup::{
    floor, opt, problem, run_bcd, solvers, window, write_history, write_text, Accel, Args,
    Interval, Run, USAGE,
};
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;
use tomocal::accel::NoAcceleration;
use tomocal::bcd::{FixedPointOn, TruthErrors};
use tomocal::linear::{HybridLsqr, LinearMethod};
use tomocal::plot::{Convergence, Panels};
use tomocal::problem::{PhantomChoice, TestProblem};
use tomocal::{Error, Par, Result};

/// Table 1 of the paper: N, serial s, parallel s (12 workers).
const PAPER_TABLE1: [(usize, f64, f64); 5] = [
    (32, 257.0, 35.0),
    (64, 714.0, 166.0),
    (128, 1308.0, 289.0),
    (256, 4238.0, 1026.0),
    (512, 13771.0, 3810.0),
];
/// Table 2 of the paper: run times in seconds (12 workers).
const PAPER_TABLE2: [(&str, f64); 4] = [
    ("BCD", 1004.0),
    ("CS", 1042.0),
    ("AA", 1095.0),
    ("IT", 2375.0),
];
/// Table 3 of the paper: (method, x: angle, R, image; omega: angle, R, image).
const PAPER_TABLE3: [(&str, [f64; 3], [f64; 3]); 3] = [
    ("AA", [0.557, 0.111, 0.189], [14.642, 14.020, 0.190]),
    ("CS", [0.614, 0.112, 0.189], [15.251, 14.079, 0.1774]),
    ("IT", [0.359, 0.108, 0.199], [14.009, 14.009, 0.195]),
];

fn main() {
    let args = match Args::parse() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("error: {e}\n\n{USAGE}");
            std::process::exit(2);
        }
    };
    if let Err(e) = dispatch(&args) {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

fn dispatch(args: &Args) -> Result<()> {
    let start = Instant::now();
    match args.cmd.as_str() {
        "speedup" => speedup(args)?,
        "accelerators" => {
            accelerators(args)?;
        }
        "fixedpoint" => fixedpoint(args, None)?,
        "solvers" => solvers_cmp(args)?,
        "stopping" => stopping(args)?,
        "all" => {
            speedup(args)?;
            let runs = accelerators(args)?;
            fixedpoint(args, Some(&runs))?;
            solvers_cmp(args)?;
            stopping(args)?;
        }
        other => {
            return Err(Error::InvalidOption {
                option: "sub-command",
                value: other.to_string(),
                expected: "speedup, accelerators, fixedpoint, solvers, stopping or all",
            })
        }
    }
    eprintln!("done in {:.1} s", start.elapsed().as_secs_f64());
    Ok(())
}

/// Prints the table and writes it as `table.md`.
fn finish_table(dir: &Path, table: &str) -> Result<()> {
    println!("{table}");
    write_text(&dir.join("table.md"), table)?;
    eprintln!("wrote {}", dir.display());
    Ok(())
}

fn size_line(args: &Args, n: usize, records: usize) -> String {
    format!(
        "{} run: N = {n}, {records} BCD records (1 initial reconstruction + {} sweeps)",
        match (args.small, n >= 256) {
            (true, _) => "reduced-size (`--small`)",
            (false, true) => "full-size",
            (false, false) => "reduced-size",
        },
        records - 1
    )
}

fn e(r: &Run) -> TruthErrors {
    r.last().errors.expect("test problems carry the truth")
}

// ---------------------------------------------------------------------------------------------
// Table 1: parallel speed-up.

fn speedup(args: &Args) -> Result<()> {
    let dir = args.out_dir("speedup")?;
    let mut ns: Vec<usize> = if args.small {
        vec![32, 64]
    } else {
        vec![32, 64, 128, 256]
    };
    if args.n512 {
        ns.push(512);
    }
    let records = args.iters.unwrap_or(if args.small { 5 } else { 20 });
    let seed = args.seed.unwrap_or(5);
    let threads = rayon::current_num_threads();
    let pool1 = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| Error::InvalidOption {
            option: "rayon pool",
            value: e.to_string(),
            expected: "a 1-thread pool",
        })?;
    let linear = || LinearMethod::HybridLsqr(HybridLsqr::default());
    let none = || Accel::None(NoAcceleration::new());

    let mut t = String::new();
    let _ = writeln!(t, "# Parallel speed-up (the paper's table 1)\n");
    let _ = writeln!(
        t,
        "{}; Shepp-Logan, 180 views with per-view R and angle (n_blocks = 180), perturbations \
         U(-0.25, 0.25) (width 0.5) in image widths and degrees, bounds +-0.25 (equal to the \
         support), 1% noise, seed {seed}, hybrid LSQR, implicit filtering, no acceleration; {}.\n",
        if args.small {
            "Reduced-size (`--small`) run"
        } else {
            "Full-size run"
        },
        args.settings_line()
    );
    let _ = writeln!(
        t,
        "{records} BCD records per run (the paper: \"20 iterations\"; its surviving `parTest.m` \
         used 4 blocks and 2 iterations, so its exact configuration is uncertain). Times are \
         whole BCD runs in seconds on this machine ({threads} rayon threads); `Seq` is \
         `Par::Seq`, `1-thread pool` is `Par::rayon(0)` inside a 1-thread rayon pool, `all` is \
         `Par::rayon(0)` with {threads} threads. The paper's times are from 12 MATLAB workers on a \
         40-core Xeon E5-4627 machine.\n"
    );
    let _ = writeln!(
        t,
        "| N | records | Seq (s) | 1-thread pool (s) | all threads (s) | speed-up (Seq / all) | \
         per sweep, Seq (s) | per sweep, all (s) | max abs(x_Seq - x_all) | final image err | \
         paper serial (s) | paper parallel (s) | paper speed-up |"
    );
    let _ = writeln!(t, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    let mut curves: [Vec<(f64, f64)>; 5] = Default::default();
    for &n in &ns {
        let p = problem(n, PhantomChoice::SheppLogan, 180, 0.5, 0.125, 0.125, seed)?;
        let opts_seq = args.bcd_options(records, Par::Seq);
        let seq = run_bcd(
            &format!("N={n} Seq"),
            &p,
            linear(),
            none(),
            opts_seq,
            FixedPointOn::Image,
            args.quiet,
        )?;
        let one = pool1.install(|| {
            run_bcd(
                &format!("N={n} 1-thread pool"),
                &p,
                linear(),
                none(),
                args.bcd_options(records, Par::rayon(0)),
                FixedPointOn::Image,
                args.quiet,
            )
        })?;
        let all = run_bcd(
            &format!("N={n} all threads"),
            &p,
            linear(),
            none(),
            args.bcd_options(records, Par::rayon(0)),
            FixedPointOn::Image,
            args.quiet,
        )?;
        let diff = seq
            .res
            .x
            .iter()
            .zip(&all.res.x)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        let paper = PAPER_TABLE1.iter().find(|r| r.0 == n);
        let _ = writeln!(
            t,
            "| {n} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.3} | {:.3} | {:.1e} | {:.4} | {} | {} | {} |",
            seq.res.history.len(),
            seq.secs(),
            one.secs(),
            all.secs(),
            seq.secs() / all.secs(),
            seq.per_sweep(),
            all.per_sweep(),
            diff,
            e(&all).image,
            opt(paper.map(|r| r.1), 0),
            opt(paper.map(|r| r.2), 0),
            opt(paper.map(|r| r.1 / r.2), 2),
        );
        let x = n as f64;
        curves[0].push((x, seq.secs()));
        curves[1].push((x, one.secs()));
        curves[2].push((x, all.secs()));
        if let Some(r) = paper {
            curves[3].push((x, r.1));
            curves[4].push((x, r.2));
        }
        for r in [&seq, &one, &all] {
            write_history(&dir, r)?;
        }
    }
    let labels = [
        "Seq (this machine)",
        "1-thread pool",
        "all threads",
        "paper serial",
        "paper parallel (12 workers)",
    ];
    let sizes: Vec<usize> = curves[0].iter().map(|&(x, _)| x as usize).collect();
    let mut plot = Convergence::new("BCD run time vs image size")
        .x_ticks(sizes)
        .x_label("image size N (N x N pixels)")
        .y_label("seconds");
    for (l, c) in labels.iter().zip(curves) {
        if !c.is_empty() {
            plot = plot.series(l, c.into_iter().map(|(x, y)| (x as usize, y)));
        }
    }
    plot.write_png(dir.join("times.png"))?;
    finish_table(&dir, &t)
}

// ---------------------------------------------------------------------------------------------
// Table 2 and the acceleration figure.

fn spine_setup(args: &Args, width: f64) -> Result<(usize, usize, u64, TestProblem)> {
    let n = args.n.unwrap_or(if args.small { 64 } else { 256 });
    let records = args.iters.unwrap_or(if args.small { 8 } else { 20 });
    let seed = args.seed.unwrap_or(4);
    let x = common::load_spine(&args.spine, n)?;
    // bounds equal to the support: +-width/2 image widths (R = 2) and +-width/2 degrees (step 2)
    let b = width / 4.0;
    let p = problem(n, PhantomChoice::Image(x), 180, width, b, b, seed)?;
    Ok((n, records, seed, p))
}

fn spine_line(args: &Args, n: usize, records: usize, seed: u64, width: f64) -> String {
    format!(
        "{}; spine image{} with per-view R and angle (n_blocks = 180), perturbations \
         U({:.3}, {:.3}) (width {width}) in image widths and degrees, bounds equal to the support \
         (+-{:.3} image widths, +-{:.3} degrees), 1% noise, seed {seed}, hybrid LSQR, implicit \
         filtering; {}.",
        size_line(args, n, records),
        if n == 256 {
            " (256 x 256)".to_string()
        } else {
            format!(" (box-averaged from 256 x 256 to {n} x {n})")
        },
        -width / 2.0,
        width / 2.0,
        width / 2.0,
        width / 2.0,
        args.settings_line()
    )
}

fn accelerators(args: &Args) -> Result<Vec<Run>> {
    let dir = args.out_dir("accelerators")?;
    let (n, records, seed, p) = spine_setup(args, 1.0)?;
    let linear = LinearMethod::HybridLsqr(HybridLsqr::default());
    let (x_floor, floor_err) = floor(&p, &linear)?;
    let mut runs = Vec::new();
    for (label, acc) in args.accels() {
        let r = run_bcd(
            label,
            &p,
            linear.clone(),
            acc,
            args.bcd_options(records, Par::rayon(0)),
            FixedPointOn::Image,
            args.quiet,
        )?;
        write_history(&dir, &r)?;
        runs.push(r);
    }
    let mut t = String::new();
    let _ = writeln!(
        t,
        "# Acceleration test (the paper's acceleration figure and table 2)\n"
    );
    let _ = writeln!(t, "{}\n", spine_line(args, n, records, seed, 1.0));
    let _ = writeln!(
        t,
        "Fixed point on the image. Errors are those of the last record (relative errors of the \
         perturbation vectors, as the paper's code). `g evals` counts the sweeps after the initial \
         reconstruction (Irons-Tuck pays two per step); `safeguards` counts records flagged by a \
         safeguard (the accelerator's own fallback, or the driver replacing an accelerated image \
         whose data misfit is larger than the plain sweep's by the plain one). Reconstruction with the true geometry (the floor): image error {floor_err:.4}; with \
         the nominal geometry (record 1): {:.4}. The paper's times are from 12 MATLAB workers; its \
         errors are its table 3 (fixed point on x) and were read off at 20 iterations.\n",
        e_first(&runs[0]).image
    );
    let _ = writeln!(
        t,
        "| method | image err | angle err | R err | param err | g evals | safeguards | time (s) | \
         time per g (s) | paper time (s) | paper image / angle / R err |"
    );
    let _ = writeln!(t, "|---|---|---|---|---|---|---|---|---|---|---|");
    for r in &runs {
        let er = e(r);
        let paper_t = PAPER_TABLE2.iter().find(|x| x.0 == r.label).map(|x| x.1);
        let paper_e = PAPER_TABLE3
            .iter()
            .find(|x| x.0 == r.label)
            .map_or("-".to_string(), |x| {
                format!("{} / {} / {}", x.1[2], x.1[0], x.1[1])
            });
        let _ = writeln!(
            t,
            "| {} | {:.4} | {:.4} | {:.4} | {:.4} | {} | {} | {:.1} | {:.2} | {} | {paper_e} |",
            r.label,
            er.image,
            er.angle,
            er.distance,
            er.combined,
            r.g_evals(),
            r.safeguards(),
            r.secs(),
            r.per_sweep(),
            opt(paper_t, 0),
        );
    }
    error_plots(&dir, "acceleration", &runs, Some(floor_err))?;
    // Irons-Tuck pays two sweeps per record: the fair axis is the number of sweeps.
    let mut per_sweep = Convergence::new("acceleration: image error per sweep")
        .x_label("evaluations of g (sweeps, the initial reconstruction counted as 1)")
        .y_label("relative image error")
        .floor(floor_err, &format!("true geometry ({floor_err:.4})"));
    for r in &runs {
        let mut g = 0usize;
        let points: Vec<(usize, f64)> = r
            .res
            .history
            .iter()
            .filter_map(|h| {
                g += h.g_evals;
                h.errors.map(|e| (g, e.image))
            })
            .collect();
        per_sweep = per_sweep.series(&r.label, points);
    }
    per_sweep.write_png(dir.join("errors_image_vs_sweeps.png"))?;
    let mut imgs: Vec<(String, &[f64])> = vec![
        ("true".into(), &p.x_true),
        ("true geometry".into(), &x_floor),
        ("nominal geometry".into(), &runs[0].res.x_initial),
    ];
    imgs.extend(runs.iter().map(|r| (r.label.clone(), r.res.x.as_slice())));
    panels(
        &dir.join("images.png"),
        "acceleration: reconstructions",
        p.grid,
        &imgs,
        window(&p.x_true),
    )?;
    let _ = writeln!(
        t,
        "\nPlots: `errors_image.png`, `errors_angle.png`, `errors_R.png`, `errors_param.png` \
         (against records), `errors_image_vs_sweeps.png` (against sweeps); `images.png` shows true | true geometry | nominal geometry | {}.",
        runs.iter().map(|r| r.label.as_str()).collect::<Vec<_>>().join(" | ")
    );
    finish_table(&dir, &t)?;
    Ok(runs)
}

fn e_first(r: &Run) -> TruthErrors {
    r.res.history[0]
        .errors
        .expect("test problems carry the truth")
}

/// Four plots (image, angle, R and combined parameter error against the BCD record), one series
/// per run; `floor` (the image error with the true geometry) as a dashed line on the image plot.
fn error_plots(dir: &Path, what: &str, runs: &[Run], floor: Option<f64>) -> Result<()> {
    type Pick = fn(&TruthErrors) -> f64;
    let kinds: [(&str, &str, Pick); 4] = [
        ("image", "image", |e| e.image),
        ("angle", "angle", |e| e.angle),
        ("R", "R", |e| e.distance),
        ("param", "parameter (combined)", |e| e.combined),
    ];
    for (file, name, f) in kinds {
        let mut plot = Convergence::new(&format!("{what}: {name} error"))
            .x_label("BCD record (1: the nominal geometry)")
            .y_label("relative error");
        for r in runs {
            plot = plot.series(
                &r.label,
                r.curve(f).into_iter().map(|(x, y)| (x as usize, y)),
            );
        }
        if let (Some(fe), "image") = (floor, file) {
            plot = plot.floor(fe, &format!("true geometry ({fe:.4})"));
        }
        plot.write_png(dir.join(format!("errors_{file}.png")))?;
    }
    Ok(())
}

/// Labelled panels (row-major, in the order given) on one colour range, scale bar in pixels.
fn panels(
    path: &Path,
    title: &str,
    grid: tomocal::geometry::ImageGrid,
    images: &[(String, &[f64])],
    (lo, hi): (f64, f64),
) -> Result<()> {
    // one row up to 4 panels, else two rows
    let n = images.len();
    let mut p = Panels::new(grid)
        .title(title)
        .units("attenuation")
        .range(lo, hi)
        .columns(if n <= 4 { n } else { n.div_ceil(2) });
    for (label, x) in images {
        p = p.panel(label, x);
    }
    p.write_png(path)
}

// ---------------------------------------------------------------------------------------------
// Table 3: fixed point on x vs on (x, p).

fn fixedpoint(args: &Args, reuse: Option<&[Run]>) -> Result<()> {
    let dir = args.out_dir("fixedpoint")?;
    let (n, records, seed, p) = spine_setup(args, 1.0)?;
    let linear = LinearMethod::HybridLsqr(HybridLsqr::default());
    let mut t = String::new();
    let _ = writeln!(t, "# Fixed point on x vs on (x, p) (the paper's table 3)\n");
    let _ = writeln!(t, "{}\n", spine_line(args, n, records, seed, 1.0));
    let _ = writeln!(
        t,
        "Errors of the last record. With `FixedPointOn::ImageAndGeometry` the accelerator works \
         on the stacked (image, offsets) vector and the driver projects the accelerated offsets \
         onto the bounds (the paper's old `_var` scripts did not project, which is how its \
         parameter errors reached ~14; with bounds equal to the support of U(-s, s), a projected \
         estimate has relative error at most about 2 sqrt(3) = 3.5).\n"
    );
    let _ = writeln!(
        t,
        "| method | fixed point | angle err | R err | image err | g evals | safeguards | time (s) | \
         paper angle err | paper R err | paper image err |"
    );
    let _ = writeln!(t, "|---|---|---|---|---|---|---|---|---|---|---|");
    let mut all_runs = Vec::new();
    for (label, acc) in args.accels().into_iter().filter(|(l, _)| *l != "BCD") {
        let paper = PAPER_TABLE3
            .iter()
            .find(|x| x.0 == label)
            .expect("paper row");
        let x_run = match reuse.and_then(|rs| rs.iter().find(|r| r.label == label)) {
            Some(r) => Run {
                label: format!("{label} on x"),
                res: r.res.clone(),
            },
            None => run_bcd(
                &format!("{label} on x"),
                &p,
                linear.clone(),
                acc.clone(),
                args.bcd_options(records, Par::rayon(0)),
                FixedPointOn::Image,
                args.quiet,
            )?,
        };
        let w_run = run_bcd(
            &format!("{label} on (x, p)"),
            &p,
            linear.clone(),
            acc,
            args.bcd_options(records, Par::rayon(0)),
            FixedPointOn::ImageAndGeometry,
            args.quiet,
        )?;
        for (r, kind, pv) in [(&x_run, "x", paper.1), (&w_run, "(x, p)", paper.2)] {
            let er = e(r);
            let _ = writeln!(
                t,
                "| {label} | {kind} | {:.4} | {:.4} | {:.4} | {} | {} | {:.1} | {} | {} | {} |",
                er.angle,
                er.distance,
                er.image,
                r.g_evals(),
                r.safeguards(),
                r.secs(),
                pv[0],
                pv[1],
                pv[2]
            );
            write_history(&dir, r)?;
        }
        all_runs.push(x_run);
        all_runs.push(w_run);
    }
    error_plots(&dir, "fixed point on x vs (x, p)", &all_runs, None)?;
    let _ = writeln!(
        t,
        "\nPlots: `errors_image.png`, `errors_angle.png`, `errors_R.png`, `errors_param.png`."
    );
    finish_table(&dir, &t)
}

// ---------------------------------------------------------------------------------------------
// The linear-solver comparison.

fn solvers_cmp(args: &Args) -> Result<()> {
    let dir = args.out_dir("solvers")?;
    // IRN spends up to 600 inner iterations per image solve: the reduced size is N = 32.
    let n = args.n.unwrap_or(if args.small { 32 } else { 256 });
    let records = args.iters.unwrap_or(if args.small { 5 } else { 20 });
    let seed = args.seed.unwrap_or(5);
    let widths = match args.interval {
        Interval::Code => [0.5, 1.0],
        Interval::Text => [1.0, 2.0],
    };
    let mut t = String::new();
    let _ = writeln!(
        t,
        "# Linear-solver comparison (the paper's solver figures)\n"
    );
    let _ = writeln!(
        t,
        "{}; Shepp-Logan with per-view R and angle (n_blocks = 180), 1% noise, seed {seed}, \
         implicit filtering, no acceleration, bounds equal to the support; {}. Solvers with their \
         IR Tools defaults: hybrid LSQR (weighted GCV), IRN (l1, 20 cycles / 600 inner \
         iterations), FISTA (100 iterations, x >= 0, no penalty).\n",
        size_line(args, n, records),
        args.settings_line()
    );
    let _ = writeln!(
        t,
        "Interval: `--interval {}`, perturbation widths {} and {} (U({}, {}) and U({}, {})). The \
         paper's text says U(-0.5, 0.5) and U(-1, 1) (\"up to half the original value of R\", \
         i.e. widths 1 and 2: `--interval text`), but its poster script used `Rpert = 0.5`, which \
         is U(-0.25, 0.25); the default here is the code's reading (widths 0.5 and 1). The paper \
         gives curves only, no numbers: its finding was IRN and FISTA well below hybrid LSQR at \
         the first size, and FISTA the worst, IRN the best at the second.\n",
        if args.interval == Interval::Code {
            "code"
        } else {
            "text"
        },
        widths[0],
        widths[1],
        -widths[0] / 2.0,
        widths[0] / 2.0,
        -widths[1] / 2.0,
        widths[1] / 2.0
    );
    let _ = writeln!(
        t,
        "| width | solver | image err, true geometry | image err, nominal (record 1) | image err, \
         BCD | angle err | R err | param err | time (s) |"
    );
    let _ = writeln!(t, "|---|---|---|---|---|---|---|---|---|");
    for (k, &w) in widths.iter().enumerate() {
        let b = w / 4.0;
        let p = problem(n, PhantomChoice::SheppLogan, 180, w, b, b, seed)?;
        let mut runs = Vec::new();
        let mut images: Vec<Vec<f64>> = vec![p.x_true.clone()];
        for (label, lin) in solvers() {
            let (_, fe) = floor(&p, &lin)?;
            let r = run_bcd(
                &format!("{label} w={w}"),
                &p,
                lin,
                Accel::None(NoAcceleration::new()),
                args.bcd_options(records, Par::rayon(0)),
                FixedPointOn::Image,
                args.quiet,
            )?;
            let er = e(&r);
            let _ = writeln!(
                t,
                "| {w} | {label} | {fe:.4} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} | {:.1} |",
                e_first(&r).image,
                er.image,
                er.angle,
                er.distance,
                er.combined,
                r.secs()
            );
            write_history(&dir, &r)?;
            images.push(r.res.x.clone());
            runs.push(r);
        }
        let sub = dir.join(format!("test{}", k + 1));
        std::fs::create_dir_all(&sub).map_err(|e| Error::Io {
            path: sub.display().to_string(),
            message: e.to_string(),
        })?;
        error_plots(&sub, &format!("solvers, width {w}"), &runs, None)?;
        let mut refs: Vec<(String, &[f64])> = vec![("true".into(), images[0].as_slice())];
        refs.extend(
            runs.iter()
                .zip(&images[1..])
                .map(|(r, x)| (r.label.clone(), x.as_slice())),
        );
        panels(
            &sub.join("images.png"),
            &format!("solvers, width {w}: reconstructions"),
            p.grid,
            &refs,
            (0.0, 1.0),
        )?;
    }
    let _ = writeln!(
        t,
        "\nPlots: `test1/` and `test2/` hold `errors_image.png`, `errors_angle.png`, \
         `errors_R.png`, `errors_param.png` and `images.png` (true | hybrid LSQR | IRN | FISTA)."
    );
    finish_table(&dir, &t)
}

// ---------------------------------------------------------------------------------------------
// The stopping-rule test.

fn stopping(args: &Args) -> Result<()> {
    let dir = args.out_dir("stopping")?;
    let (n, _, seed, p) = spine_setup(args, 0.5)?;
    let records = args.iters.unwrap_or(20);
    let tol = 0.03;
    let linear = LinearMethod::HybridLsqr(HybridLsqr::default());
    let mut runs = Vec::new();
    for (label, acc) in [
        ("BCD", Accel::None(NoAcceleration::new())),
        ("AA", Accel::Anderson(Box::default())),
    ] {
        let opts = tomocal::bcd::BcdOptions {
            stop_tol: tol,
            ..args.bcd_options(records, Par::rayon(0))
        };
        let r = run_bcd(
            label,
            &p,
            linear.clone(),
            acc,
            opts,
            FixedPointOn::Image,
            args.quiet,
        )?;
        write_history(&dir, &r)?;
        runs.push(r);
    }
    let mut t = String::new();
    let _ = writeln!(
        t,
        "# Stopping rule (the paper's figures BCDStop and AAStop)\n"
    );
    let _ = writeln!(
        t,
        "{} Stop when ||x_k - x_(k-1)|| / ||x_(k-1)|| < {tol}, at most {records} records. The \
         paper does not say which image it used (\"other factors ... held the same\" as the \
         acceleration test, so the spine here); no script survives. The paper: Anderson \
         stopped one iteration before plain BCD.\n",
        spine_line(args, n, records, seed, 0.5)
    );
    let _ = writeln!(
        t,
        "| method | records to stop | stop reason | last rel. change | image err | angle err | R \
         err | g evals | time (s) |"
    );
    let _ = writeln!(t, "|---|---|---|---|---|---|---|---|---|");
    for r in &runs {
        let er = e(r);
        let _ = writeln!(
            t,
            "| {} | {} | {} | {} | {:.4} | {:.4} | {:.4} | {} | {:.1} |",
            r.label,
            r.res.history.len(),
            r.res.stop,
            opt(r.last().rel_change, 4),
            er.image,
            er.angle,
            er.distance,
            r.g_evals(),
            r.secs()
        );
    }
    let _ = writeln!(t, "| paper | AA one iteration before BCD | | | | | | | |");
    error_plots(&dir, "stopping rule", &runs, None)?;
    let mut change = Convergence::new(&format!("relative change of the image (tolerance {tol})"))
        .x_label("BCD record")
        .y_label("||x_k - x_(k-1)|| / ||x_(k-1)||")
        .floor(tol, &format!("tolerance {tol}"));
    for r in &runs {
        let points: Vec<(usize, f64)> = r
            .res
            .history
            .iter()
            .filter_map(|h| h.rel_change.map(|c| (h.iter, c)))
            .collect();
        change = change.series(&r.label, points);
    }
    change.write_png(dir.join("rel_change.png"))?;
    let imgs: Vec<(String, &[f64])> = vec![
        ("true".into(), &p.x_true),
        ("BCD".into(), &runs[0].res.x),
        ("AA".into(), &runs[1].res.x),
    ];
    panels(
        &dir.join("images.png"),
        "stopping rule: reconstructions",
        p.grid,
        &imgs,
        window(&p.x_true),
    )?;
    let _ = writeln!(
        t,
        "\nPlots: `errors_*.png`, `rel_change.png`; `images.png` shows true | BCD | AA."
    );
    finish_table(&dir, &t)
}
