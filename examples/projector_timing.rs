//! Times tomocal's projectors on the geometry of issue 18, for the side-by-side comparison with
//! ASTRA (`benches/peers/astra_projector.py` runs this program between its ASTRA timings).
//!
//! Geometry (ASTRA's parametric `fanflat`, mapped by `tomocal::geometry::astra::FanFlat`): an
//! N x N image of pixel size 1, 180 views at ASTRA angles 0:2:358 degrees, source at
//! R = 2 image widths (2N), flat detector at 2N beyond the centre (SDD = 4N) with round(sqrt(2) N)
//! pixels whose width makes the detector cover the shadow of the image's circumscribed circle.
//!
//! Prints one JSON line: median seconds (a warm-up, then `--reps` runs) of the matrix-free forward
//! and adjoint (`Par::Seq`; with `--threads 2` also on a two-thread pool), one new-geometry view
//! (`ViewProjector::forward_view`, 20 x reps runs), LSQR per iteration (`Par::Seq`), the sparse
//! assembly (up to reps runs within 5 s), its transpose (once) and the sparse products, the
//! ray-pixel intersections and the peak resident memory (VmHWM), also before the sparse part.
//!
//! ```sh
//! cargo run --release --example projector_timing -- --n 256 --reps 5
//! target/release/examples/projector_timing --n 2048 --skip-sparse --reps 3
//! ```
//!
//! Options: `--n N` (default 256), `--reps R` (default 5), `--threads 1|2` (default 2),
//! `--lsqr-iters K` (default 20, 0 skips LSQR), `--skip-sparse` (N = 1024 needs about 3 GB,
//! N = 2048 about 11 GB), `--dump DIR` (writes `image.npy`, `sinogram.npy` and `view.npy`: the
//! seeded image, its forward projection and its new-geometry view, to compare with ASTRA).

mod common;

use rand::{Rng, SeedableRng};
use std::path::PathBuf;
use std::time::Instant;
use tomocal::geometry::astra::FanFlat;
use tomocal::geometry::{ImageGrid, ViewParams};
use tomocal::io::write_npy;
use tomocal::limits::zeros;
use tomocal::linear::{LinearProblem, LinearSolver, Lsqr, LsqrOptions};
use tomocal::observe::NoObserver;
use tomocal::projector::{ray_weights, MatrixFreeProjector, SparseProjector};
use tomocal::{Error, LinearOperator, Par, Result};

struct Options {
    n: usize,
    reps: usize,
    threads: usize,
    lsqr_iters: usize,
    skip_sparse: bool,
    dump: Option<PathBuf>,
}

fn bad(option: &'static str, value: String, expected: &'static str) -> Error {
    Error::InvalidOption {
        option,
        value,
        expected,
    }
}

fn parse_args() -> Result<Options> {
    let mut o = Options {
        n: 256,
        reps: 5,
        threads: 2,
        lsqr_iters: 20,
        skip_sparse: false,
        dump: None,
    };
    let mut args = std::env::args().skip(1);
    while let Some(flag) = args.next() {
        if flag == "--skip-sparse" {
            o.skip_sparse = true;
            continue;
        }
        if !["--n", "--reps", "--threads", "--lsqr-iters", "--dump"].contains(&flag.as_str()) {
            return Err(bad("flag", flag, "one of those in the doc header"));
        }
        let value = args
            .next()
            .ok_or_else(|| bad("flag", flag.clone(), "a value after it"))?;
        let count = |name: &'static str, min: usize| match value.parse::<usize>() {
            Ok(v) if v >= min => Ok(v),
            _ => Err(bad(name, value.clone(), "a whole number in range")),
        };
        match flag.as_str() {
            "--n" => o.n = count("--n", 1)?,
            "--reps" => o.reps = count("--reps", 1)?,
            "--lsqr-iters" => o.lsqr_iters = count("--lsqr-iters", 0)?,
            "--threads" => match count("--threads", 1)? {
                t @ (1 | 2) => o.threads = t,
                _ => return Err(bad("--threads", value, "1 or 2")),
            },
            "--dump" => o.dump = Some(PathBuf::from(value)),
            _ => unreachable!("checked above"),
        }
    }
    Ok(o)
}

/// ASTRA's `fanflat` of issue 18 for an N x N image (the Python side builds the same numbers).
fn issue_geometry(n: usize) -> Result<FanFlat> {
    let nf = n as f64;
    let (source_origin, origin_det) = (2.0 * nf, 2.0 * nf);
    let det_count = (2f64.sqrt() * nf).round() as usize;
    // the fan's half angle reaches the circumscribed circle (radius N / sqrt 2)
    let half = (nf / 2f64.sqrt() / source_origin).asin();
    let det_width = 2.0 * (source_origin + origin_det) * half.tan() / det_count as f64;
    let angles = (0..180).map(|k| f64::from(2 * k).to_radians()).collect();
    FanFlat::new(det_width, det_count, angles, source_origin, origin_det)
}

fn median(mut samples: Vec<f64>) -> f64 {
    samples.sort_by(f64::total_cmp);
    samples[samples.len() / 2]
}

/// Median seconds of `reps` runs of `f` after one warm-up run.
fn median_secs(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    median((0..reps).map(|_| secs(&mut f)).collect())
}

fn secs(mut f: impl FnMut()) -> f64 {
    let start = Instant::now();
    f();
    start.elapsed().as_secs_f64()
}

/// Peak resident memory of this process in MiB (VmHWM), or -1 where /proc is missing.
fn peak_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(-1.0, |kb| kb / 1024.0)
}

/// LSQR seconds per iteration (`iters` iterations from zero, no early stop), sequential.
fn lsqr_per_iter(op: &dyn LinearOperator, b: &[f64], iters: usize) -> Result<f64> {
    let options = LsqrOptions {
        max_iter: iters,
        ne_tol: 0.0,
        ..Default::default()
    };
    let solver = Lsqr::new(options)?;
    let problem = LinearProblem::new(op, b).with_par(Par::Seq);
    let start = Instant::now();
    let result = solver.solve(&problem, &mut NoObserver)?;
    Ok(start.elapsed().as_secs_f64() / result.info.iterations as f64)
}

fn run(o: &Options) -> Result<()> {
    let ff = issue_geometry(o.n)?;
    let scan = ff.to_fan_beam()?;
    let grid = ImageGrid::square(o.n)?;
    let a = MatrixFreeProjector::new(grid, scan.clone())?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(18);
    let mut x = zeros(grid.len(), "image")?;
    x.iter_mut().for_each(|v| *v = rng.random());
    let (mut y, mut back) = (
        zeros(a.nrows(), "sinogram")?,
        zeros(a.ncols(), "back projection")?,
    );
    let mut json = serde_json::Map::new();
    let mut put = |key: &str, v: serde_json::Value| json.insert(key.to_string(), v);
    put("n", o.n.into());
    put("simd_lanes", tomocal::projector::simd_lanes().into());
    put("reps", o.reps.into());
    let fanflat = serde_json::json!({"det_width": ff.det_width, "det_count": ff.det_count,
        "source_origin": ff.source_origin, "origin_det": ff.origin_det, "n_angles": ff.angles.len()});
    put("fanflat", fanflat);

    let mut intersections = 0usize;
    for view in 0..scan.n_views() {
        for ray in scan.rays(view)? {
            intersections += ray_weights(&grid, &ray)?.len();
        }
    }
    put("intersections", intersections.into());

    put(
        "mf_forward_s",
        median_secs(o.reps, || a.apply(&x, &mut y, Par::Seq)).into(),
    );
    let adjoint = median_secs(o.reps, || a.apply_adjoint(&y, &mut back, Par::Seq));
    put("mf_adjoint_s", adjoint.into());
    // a view not in the scan (tomocal angle 33.3 degrees = ASTRA -146.7), distance 2.1 N, same
    // detector rigid with the source (ASTRA: origin_det = 4N - 2.1N)
    let new_view = ViewParams::from_degrees(33.3, 2.1 * o.n as f64);
    let vp = a.view_projector();
    let mut row = vec![0.0; vp.n_rays()];
    vp.forward_view(&new_view, &x, &mut row)?; // checks the view once
    let one_view = median_secs(20 * o.reps, || {
        vp.forward_view(&new_view, &x, &mut row).expect("checked")
    });
    put("one_view_s", one_view.into());
    if o.threads == 2 {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .map_err(|e| bad("--threads", e.to_string(), "a two-thread pool"))?;
        pool.install(|| {
            let f = median_secs(o.reps, || a.apply(&x, &mut y, Par::rayon(2)));
            let b = median_secs(o.reps, || a.apply_adjoint(&y, &mut back, Par::rayon(2)));
            put("mf_forward_2t_s", f.into());
            put("mf_adjoint_2t_s", b.into());
        });
    }
    if o.lsqr_iters > 0 {
        put("lsqr_iters", o.lsqr_iters.into());
        put(
            "mf_lsqr_per_iter_s",
            lsqr_per_iter(&a, &y, o.lsqr_iters)?.into(),
        );
    }
    put("peak_mib_matrix_free", peak_mib().into());
    if let Some(dir) = &o.dump {
        std::fs::create_dir_all(dir).map_err(|e| bad("--dump", e.to_string(), "a folder"))?;
        let write = |name: &str, shape: &[usize], v: &[f64]| write_npy(dir.join(name), shape, v);
        write("image.npy", &[o.n, o.n], &x)?;
        write("sinogram.npy", &[scan.n_views(), scan.n_rays()], &y)?;
        write("view.npy", &[row.len()], &row)?;
    }

    if !o.skip_sparse {
        let mut assembly = Vec::new();
        let mut sparse = None;
        let started = Instant::now();
        while assembly.len() < o.reps && (assembly.is_empty() || started.elapsed().as_secs() < 5) {
            drop(sparse.take());
            let start = Instant::now();
            sparse = Some(SparseProjector::build(grid, &scan, Par::Seq)?);
            assembly.push(start.elapsed().as_secs_f64());
        }
        put("sparse_assembly_s", median(assembly).into());
        let sparse = sparse.expect("assembled at least once");
        put("nnz", sparse.nnz().into());
        let start = Instant::now();
        let s = sparse.with_transpose(Par::Seq)?;
        put("sparse_transpose_s", start.elapsed().as_secs_f64().into());
        put(
            "sparse_forward_s",
            median_secs(o.reps, || s.apply(&x, &mut y, Par::Seq)).into(),
        );
        let adjoint = median_secs(o.reps, || s.apply_adjoint(&y, &mut back, Par::Seq));
        put("sparse_adjoint_transposed_s", adjoint.into());
        if o.lsqr_iters > 0 {
            put(
                "sparse_lsqr_per_iter_s",
                lsqr_per_iter(&s, &y, o.lsqr_iters)?.into(),
            );
        }
    }
    put("peak_mib", peak_mib().into());
    println!("{}", serde_json::Value::Object(json));
    Ok(())
}

fn main() {
    common::report(parse_args().and_then(|o| run(&o)));
}
