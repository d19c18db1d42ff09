//! The `tomocal` binary on the small HTC 2022 scan (reduced so that each run takes a second or
//! two) and on ASTRA's own fixtures, against the library.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use tomocal::data::{MeasuredScan, Reduction};
use tomocal::fbp::{FbpOptions, Filter};
use tomocal::geometry::astra::import_vec_views;
use tomocal::geometry::FanFlatVec;
use tomocal::io::{read_npy, write_npy};
use tomocal::linear::{
    Cgls, CglsOptions, HybridLsqr, HybridLsqrOptions, LinearProblem, LinearSolver,
};
use tomocal::observe::NoObserver;
use tomocal::projector::MatrixFreeProjector;
use tomocal::{LinearOperator, Par};

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

fn ta() -> String {
    format!("{ROOT}/tests/data/htc2022/ta")
}

/// A fresh folder for one test's outputs.
fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tomocal-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn tomocal(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tomocal"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn ok(args: &[&str]) -> Output {
    let out = tomocal(args);
    assert!(
        out.status.success(),
        "tomocal {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs a command that must fail; returns its stderr.
fn fails(args: &[&str]) -> String {
    let out = tomocal(args);
    assert!(!out.status.success(), "tomocal {args:?} succeeded");
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    // Display, not Debug
    assert!(!err.contains(" { "), "Debug-formatted error: {err}");
    err
}

fn report(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap()
}

fn small_scan() -> MeasuredScan {
    MeasuredScan::load(ta(), "sinogram_small.npy")
        .unwrap()
        .reduced(&Reduction::uniform(4))
        .unwrap()
}

fn rel_gap(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    let d: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt();
    d / b.iter().map(|y| y * y).sum::<f64>().sqrt()
}

#[test]
fn reconstruct_matches_the_library() {
    let scan = small_scan();
    let a = MatrixFreeProjector::new(scan.grid, scan.geometry.clone()).unwrap();
    let problem = LinearProblem::new(&a, &scan.sinogram);
    let dir_s = ta();
    for (method, iterations) in [("hybrid-lsqr", 30), ("cgls", 12)] {
        let out = tmp(&format!("recon-{method}"));
        let o = out.to_str().unwrap();
        let it = iterations.to_string();
        #[rustfmt::skip]
        ok(&["reconstruct", "--scan", &dir_s, "--file", "sinogram_small.npy", "--reduce", "4",
             "--method", method, "--iterations", &it, "--threads", "2", "--out", o, "--quiet"]);
        let x = read_npy(out.join("reconstruction.npy")).unwrap();
        assert_eq!(x.shape, [scan.grid.ny(), scan.grid.nx()]);
        let lib = match method {
            "cgls" => Cgls {
                options: CglsOptions {
                    max_iter: iterations,
                    ..Default::default()
                },
            }
            .solve(&problem, &mut NoObserver),
            _ => HybridLsqr {
                options: HybridLsqrOptions {
                    max_iter: iterations,
                    ..Default::default()
                },
            }
            .solve(&problem, &mut NoObserver),
        }
        .unwrap();
        let gap = rel_gap(&x.data, &lib.x);
        assert!(gap < 1e-9, "{method}: CLI and library differ by {gap}");
        let r = report(&out);
        assert_eq!(r["command"], "reconstruct");
        assert_eq!(r["method"], method);
        assert_eq!(r["iterations"], lib.info.iterations);
        assert_eq!(r["views"], 90);
        assert_eq!(r["geometry_astra"]["proj_geom"]["type"], "fanflat");
        assert!(r["relative_residual"].as_f64().unwrap() < 0.05);
        assert!(r["seconds"].as_f64().unwrap() >= 0.0);
        assert!(out.join("reconstruction.png").exists());
        let figure = tomocal::io::read_png(out.join("reconstruction_figure.png")).unwrap();
        assert!(
            figure.cols > 384 && figure.rows > 384,
            "a titled, scaled figure"
        );
    }
}

#[test]
fn fbp_matches_the_library_and_calibrate_starts_from_it() {
    let scan = small_scan();
    let dir_s = ta();
    let out = tmp("recon-fbp");
    let o = out.to_str().unwrap();
    #[rustfmt::skip]
    ok(&["reconstruct", "--scan", &dir_s, "--file", "sinogram_small.npy", "--reduce", "4",
         "--method", "fbp", "--filter", "hann", "--out", o, "--quiet"]);
    let x = read_npy(out.join("reconstruction.npy")).unwrap();
    let options = FbpOptions {
        filter: Filter::Hann,
        ..Default::default()
    };
    let lib =
        tomocal::fbp::reconstruct(&scan.geometry, &scan.grid, &scan.sinogram, &options).unwrap();
    assert_eq!(x.data, lib);
    let r = report(&out);
    assert_eq!(
        (r["method"].as_str(), r["iterations"].as_u64()),
        (Some("fbp"), Some(0))
    );
    // calibrate refuses FBP as its image solver and takes it as its first image
    let err = fails(&[
        "calibrate",
        "--scan",
        &dir_s,
        "--file",
        "sinogram_small.npy",
        "--method",
        "fbp",
    ]);
    assert!(err.contains("--first-image fbp"), "{err}");
    let cal = tmp("cal-fbp");
    #[rustfmt::skip]
    ok(&["calibrate", "--scan", &dir_s, "--file", "sinogram_small.npy", "--reduce", "4", "--blocks", "6",
         "--max-records", "2", "--first-image", "fbp", "--out", cal.to_str().unwrap(), "--quiet"]);
    let initial = read_npy(cal.join("uncalibrated.npy")).unwrap();
    let default = tomocal::fbp::reconstruct(
        &scan.geometry,
        &scan.grid,
        &scan.sinogram,
        &Default::default(),
    )
    .unwrap();
    assert_eq!(initial.data, default);
}

#[test]
fn project_round_trips_against_the_library_projector() {
    let scan = small_scan();
    let out = tmp("project");
    let n = scan.grid.nx();
    // a disc and a bar
    let image: Vec<f64> = (0..n * n)
        .map(|k| {
            let (r, c) = (
                (k / n) as f64 - n as f64 / 2.0,
                (k % n) as f64 - n as f64 / 2.0,
            );
            f64::from(r * r + c * c < (n as f64 / 3.0).powi(2)) + f64::from(c.abs() < 2.0)
        })
        .collect();
    let img_path = out.join("image.npy");
    write_npy(&img_path, &[n, n], &image).unwrap();
    let o = out.join("out");
    #[rustfmt::skip]
    ok(&["project", "--scan", &ta(), "--file", "sinogram_small.npy", "--reduce", "4",
         "--image", img_path.to_str().unwrap(), "--out", o.to_str().unwrap(), "-q"]);
    let sino = read_npy(o.join("sinogram.npy")).unwrap();
    assert_eq!(sino.shape, [90, 70]);
    let a = MatrixFreeProjector::new(scan.grid, scan.geometry.clone()).unwrap();
    let mut y = vec![0.0; a.nrows()];
    a.apply(&image, &mut y, Par::Seq);
    assert!(rel_gap(&sino.data, &y) < 1e-12);
    assert_eq!(report(&o)["command"], "project");
    // an image of another size is refused, naming both shapes
    let small = out.join("small.npy");
    write_npy(&small, &[8, 8], &[0.0; 64]).unwrap();
    #[rustfmt::skip]
    let err = fails(&["project", "--scan", &ta(), "--file", "sinogram_small.npy", "--reduce", "4",
                      "--image", small.to_str().unwrap(), "--out", o.to_str().unwrap()]);
    assert!(err.contains("[8, 8]") && err.contains("64 x 64"), "{err}");
}

/// ASTRA's fixture with the detector axis flipped, as an ASTRA JSON file, its image and its
/// ASTRA sinogram (in the flipped rows' order).
fn astra_case(dir: &Path) -> (PathBuf, PathBuf, PathBuf, Vec<FanFlatVec>, Vec<f64>) {
    let text =
        std::fs::read_to_string(format!("{ROOT}/tests/data/astra/projections.json")).unwrap();
    let f: Value = serde_json::from_str(&text).unwrap();
    let case = &f["cases"][0];
    let nd = case["fanflat"]["det_count"].as_u64().unwrap() as usize;
    let geometry = serde_json::json!({
        "proj_geom": { "type": "fanflat_vec", "DetectorCount": nd, "Vectors": case["vectors_flipped"] },
        "vol_geom": case["vol_geom"],
    });
    let g = dir.join("geometry.astra.json");
    std::fs::write(&g, geometry.to_string()).unwrap();
    let rows2 = |v: &Value| -> Vec<Vec<f64>> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|r| {
                r.as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap())
                    .collect()
            })
            .collect()
    };
    let image = rows2(&case["image"]);
    let img = dir.join("image.npy");
    write_npy(&img, &[image.len(), image[0].len()], &image.concat()).unwrap();
    let sino = rows2(&case["sinogram_vec_flipped"]);
    let s = dir.join("sino.npy");
    write_npy(&s, &[sino.len(), nd], &sino.concat()).unwrap();
    let vectors = rows2(&case["vectors_flipped"])
        .into_iter()
        .map(|r| FanFlatVec::from_array(r.try_into().unwrap()))
        .collect();
    (g, img, s, vectors, sino.concat())
}

#[test]
fn astra_json_with_a_reversed_detector_projects_and_reconstructs_in_its_own_pixel_order() {
    let dir = tmp("astra");
    let (g, img, s, vectors, astra_sino) = astra_case(&dir);
    let o = dir.join("project");
    #[rustfmt::skip]
    ok(&["project", "--astra", g.to_str().unwrap(), "--image", img.to_str().unwrap(),
         "--out", o.to_str().unwrap(), "-q"]);
    let sino = read_npy(o.join("sinogram.npy")).unwrap();
    // ASTRA's float32 line kernel: within 1e-5 of the largest value (measured 2.2e-6)
    let top = astra_sino.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let gap = sino
        .data
        .iter()
        .zip(&astra_sino)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(gap <= 1e-5 * top, "CLI projection vs ASTRA: {gap} of {top}");
    let r = report(&o);
    assert_eq!(r["input"]["reversed_detector_axis"], true);
    // the geometry written is in the input's pixel order: its rows are the input's
    let row = &r["geometry_astra"]["proj_geom"]["Vectors"][3];
    for (k, x) in vectors[3].to_array().iter().enumerate() {
        let y = row[k].as_f64().unwrap();
        assert!((x - y).abs() < 1e-9, "row 3 [{k}]: {x} vs {y}");
    }

    // reconstruct from ASTRA's sinogram: the library on the imported, reordered data
    let o = dir.join("recon");
    #[rustfmt::skip]
    ok(&["reconstruct", "--astra", g.to_str().unwrap(), "--sinogram", s.to_str().unwrap(),
         "--method", "lsqr", "--iterations", "20", "--out", o.to_str().unwrap(), "-q"]);
    let x = read_npy(o.join("reconstruction.npy")).unwrap();
    let import = import_vec_views(&vectors, 23).unwrap();
    let mut b = astra_sino.clone();
    import.reorder_sinogram(&mut b).unwrap();
    let grid = tomocal::geometry::ImageGrid::square(16).unwrap();
    let a = MatrixFreeProjector::new(grid, import.geometry.clone()).unwrap();
    let lib = tomocal::linear::Lsqr {
        options: tomocal::linear::LsqrOptions {
            max_iter: 20,
            ..Default::default()
        },
    }
    .solve(&LinearProblem::new(&a, &b), &mut NoObserver)
    .unwrap();
    let gap = rel_gap(&x.data, &lib.x);
    assert!(gap < 1e-6, "CLI and library differ by {gap}");

    // without a vol_geom the grid must be given
    let bare = dir.join("bare.json");
    let text = std::fs::read_to_string(&g).unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();
    std::fs::write(&bare, v["proj_geom"].to_string()).unwrap();
    #[rustfmt::skip]
    let err = fails(&["project", "--astra", bare.to_str().unwrap(), "--image", img.to_str().unwrap(),
                      "--out", o.to_str().unwrap()]);
    assert!(
        err.contains("no vol_geom") && err.contains("--grid"),
        "{err}"
    );
    #[rustfmt::skip]
    ok(&["project", "--astra", bare.to_str().unwrap(), "--grid", "16", "--image",
         img.to_str().unwrap(), "--out", o.to_str().unwrap(), "-q"]);
    // reconstruct needs the sinogram
    let err = fails(&[
        "reconstruct",
        "--astra",
        g.to_str().unwrap(),
        "--out",
        o.to_str().unwrap(),
    ]);
    assert!(err.contains("--sinogram"), "{err}");
}

#[test]
fn calibrate_writes_offsets_inside_the_bounds() {
    let out = tmp("calibrate");
    let o = out.to_str().unwrap();
    #[rustfmt::skip]
    ok(&["calibrate", "--scan", &ta(), "--file", "sinogram_small.npy", "--reduce", "4",
         "--blocks", "6", "--angle-bound", "0.5", "--distance-bound", "4", "--max-records", "3",
         "--out", o, "--quiet"]);
    let r = report(&out);
    assert_eq!(r["command"], "calibrate");
    assert_eq!(r["length_unit"], "mm");
    let offsets = r["offsets"].as_array().unwrap();
    assert_eq!(offsets.len(), 6);
    for (k, b) in offsets.iter().enumerate() {
        assert_eq!(b["views"], serde_json::json!([15 * k, 15 * (k + 1)]));
        let (a, d) = (
            b["angle_deg"].as_f64().unwrap(),
            b["distance"].as_f64().unwrap(),
        );
        assert!(
            a.abs() <= 0.5 + 1e-9 && d.abs() <= 4.0 + 1e-9,
            "block {k}: {a} deg, {d} mm"
        );
    }
    assert!(r["records"].as_u64().unwrap() <= 3);
    assert_eq!(r["bounds"]["angle_deg"], 0.5);
    let (r0, r1) = (
        r["relative_residual_uncalibrated"].as_f64().unwrap(),
        r["relative_residual"].as_f64().unwrap(),
    );
    assert!(r1.is_finite() && r1 <= r0 * 1.01, "{r0} -> {r1}");
    for f in [
        "calibrated.npy",
        "calibrated.png",
        "uncalibrated.npy",
        "calibrated_geometry.astra.json",
    ] {
        assert!(out.join(f).exists(), "{f}");
    }
    // the calibrated geometry reads back as ASTRA JSON, one row per view
    let g =
        tomocal::geometry::AstraGeometry::load(out.join("calibrated_geometry.astra.json")).unwrap();
    assert_eq!(g.proj.import().unwrap().geometry.n_views(), 90);
    // blocks that do not divide the views
    let err = fails(&[
        "calibrate",
        "--scan",
        &ta(),
        "--file",
        "sinogram_small.npy",
        "--reduce",
        "4",
        "--blocks",
        "7",
        "--out",
        o,
    ]);
    assert!(
        err.contains("n_blocks") && err.contains("90 views"),
        "{err}"
    );
    // --refine always adds records on the finer grid; an unknown value is refused
    #[rustfmt::skip]
    ok(&["calibrate", "--scan", &ta(), "--file", "sinogram_small.npy", "--reduce", "4",
         "--blocks", "6", "--max-records", "2", "--stop-tol", "0", "--refine", "always",
         "--out", o, "--quiet"]);
    let refined = report(&out)["records"].as_u64().unwrap();
    assert!((3..=2 + 8).contains(&refined), "{refined}");
    #[rustfmt::skip]
    let err = fails(&["calibrate", "--scan", &ta(), "--file", "sinogram_small.npy",
                      "--refine", "sometimes", "--out", o]);
    assert!(err.contains("sometimes") && err.contains("always"), "{err}");
}

#[test]
fn bad_input_exits_non_zero_with_the_message() {
    let out = tmp("bad");
    let o = out.to_str().unwrap();
    let err = fails(&["reconstruct", "--scan", "/nonexistent/scan", "--out", o]);
    assert!(
        err.contains("/nonexistent/scan/geometry.json") && err.contains("I/O error"),
        "{err}"
    );
    let err = fails(&[
        "reconstruct",
        "--scan",
        &ta(),
        "--method",
        "art",
        "--out",
        o,
    ]);
    assert!(
        err.contains("'art'") && err.contains("hybrid-lsqr"),
        "{err}"
    );
    let err = fails(&["reconstruct", "--scan", &ta(), "--out", o]);
    assert!(err.contains("sinogram.npy"), "{err}");
    // a NaN in a sinogram
    let scan_dir = out.join("scan");
    std::fs::create_dir_all(&scan_dir).unwrap();
    std::fs::copy(
        format!("{}/geometry.json", ta()),
        scan_dir.join("geometry.json"),
    )
    .unwrap();
    let mut s = read_npy(format!("{}/sinogram_small.npy", ta())).unwrap();
    s.data[1234] = f64::NAN;
    write_npy(scan_dir.join("sinogram_small.npy"), &s.shape, &s.data).unwrap();
    #[rustfmt::skip]
    let err = fails(&["reconstruct", "--scan", scan_dir.to_str().unwrap(), "--file",
                      "sinogram_small.npy", "--out", o]);
    assert!(err.contains("NaN") && err.contains("1234"), "{err}");
    // a reduction that does not divide the detector
    #[rustfmt::skip]
    let err = fails(&["reconstruct", "--scan", &ta(), "--file", "sinogram_small.npy",
                      "--pixel-bin", "3", "--out", o]);
    assert!(err.contains("pixel_bin"), "{err}");
    // nothing was written for the failed runs
    assert!(!out.join("report.json").exists());
}
