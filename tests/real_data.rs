//! Measured data: the `geometry.json` + `.npy` loader, its convention against the files' own
//! formulas, an independent ASTRA reconstruction as oracle, and BCD self-calibration end to end on
//! the HTC 2022 solid disc.
//!
//! The loader's error cases run on small synthetic JSON. The measured files the tests read ship
//! with the repository (`tests/data/htc2022/`, CC BY 4.0, see the README there); one check of
//! the full-size scan is `#[ignore]`d because that file (3.2 MB) does not ship (run it with
//! `cargo test --release --test real_data -- --ignored`, the folder in `TOMOCAL_HTC_FULL`).

use serde_json::{json, Value};
use std::f64::consts::PI;
use std::path::PathBuf;
use tomocal::accel::Anderson;
use tomocal::bcd::{Bcd, BcdOptions, BcdProblem, GeometryStep};
use tomocal::data::{Corruption, MeasuredScan, Reduction, ScanDescription};
use tomocal::geometry::{FanBeam, ImageGrid, ParamLayout};
use tomocal::io::{read_npy, NpyArray};
use tomocal::linear::{Cgls, CglsOptions, HybridLsqr, LinearProblem, LinearSolver};
use tomocal::nonlinear::ImplicitFiltering;
use tomocal::observe::NoObserver;
use tomocal::projector::MatrixFreeProjector;
use tomocal::{Bounds, Error, LinearOperator, Par};

// ---------------------------------------------------------------------------------------------
// helpers

/// The folder of a measured data set shipped in `tests/data/htc2022/`.
fn data_dir(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/htc2022")
        .join(name);
    assert!(
        dir.join("geometry.json").is_file(),
        "measured data missing: {} not found (it ships with the repository)",
        dir.join("geometry.json").display()
    );
    dir
}

fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum();
    let den: f64 = b.iter().map(|y| y * y).sum();
    (num / den).sqrt()
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// `||A(scan) x - b|| / ||b||`.
fn misfit(grid: ImageGrid, scan: &FanBeam, x: &[f64], b: &[f64]) -> f64 {
    let a = MatrixFreeProjector::new(grid, scan.clone()).unwrap();
    let mut y = vec![0.0; a.nrows()];
    a.apply(x, &mut y, Par::rayon(0));
    y.iter_mut().zip(b).for_each(|(y, b)| *y -= b);
    norm(&y) / norm(b)
}

/// A small, valid geometry description in the files' format (3 views, 4 pixels, 4 x 4 grid).
fn base_json() -> Value {
    json!({
        "source_to_origin_mm": 400.0,
        "source_to_detector_mm": 550.0,
        "origin_to_detector_mm": 150.0,
        "magnification": 1.375,
        "files": {
            "s.npy": {
                "shape": [3, 4],
                "views": 3,
                "detector_pixels": 4,
                "detector_pixel_size_mm": 0.5,
                "axis_offset_px": 0.25,
                "angles_deg": {"start": 0.0, "step": 120.0, "count": 3, "values": [0.0, 120.0, 240.0]},
                "suggested_grid": {"size": [4, 4], "pixel_size_mm": 0.3}
            }
        },
        "convention": {
            "source_position": tomocal::data::CONVENTION_SOURCE,
            "detector": tomocal::data::CONVENTION_DETECTOR,
            "detector_pixel_centre": tomocal::data::CONVENTION_PIXEL
        }
    })
}

fn sino(rows: usize, cols: usize) -> NpyArray {
    NpyArray {
        shape: vec![rows, cols],
        data: (0..rows * cols).map(|k| k as f64 * 0.1).collect(),
    }
}

/// Loads `json` with a 3 x 4 sinogram.
fn load(json: &Value) -> tomocal::Result<MeasuredScan> {
    MeasuredScan::from_json_str(&json.to_string(), "s.npy", sino(3, 4))
}

/// Applies `edit` to the base JSON and returns the loader's error.
fn error_of(edit: impl FnOnce(&mut Value)) -> Error {
    let mut j = base_json();
    edit(&mut j);
    load(&j).expect_err("the malformed description was accepted")
}

fn entry(j: &mut Value) -> &mut Value {
    &mut j["files"]["s.npy"]
}

fn remove(v: &mut Value, key: &str) {
    v.as_object_mut().unwrap().remove(key);
}

fn assert_format(e: &Error, needle: &str) {
    match e {
        Error::Format { reason, .. } => assert!(
            reason.contains(needle),
            "reason `{reason}` does not mention `{needle}`"
        ),
        other => panic!("expected a Format error mentioning `{needle}`, got {other:?}"),
    }
}

fn assert_mismatch(e: &Error, expected: usize, found: usize) {
    match e {
        Error::DimensionMismatch {
            expected: x,
            found: f,
            ..
        } => assert_eq!((*x, *f), (expected, found), "{e}"),
        other => panic!("expected DimensionMismatch {expected}/{found}, got {other:?}"),
    }
}

fn assert_geometry(e: &Error, needle: &str) {
    match e {
        Error::InvalidGeometry { reason, .. } => assert!(
            reason.contains(needle),
            "reason `{reason}` does not mention `{needle}`"
        ),
        other => panic!("expected InvalidGeometry mentioning `{needle}`, got {other:?}"),
    }
}

// ---------------------------------------------------------------------------------------------
// the loader on synthetic descriptions

#[test]
fn good_description_maps_to_tomocal_geometry() {
    let scan = load(&base_json()).unwrap();
    let d = &scan.description;
    assert_eq!(d.angles_deg, [0.0, 120.0, 240.0]);
    assert_eq!((d.source_origin_mm, d.source_detector_mm), (400.0, 550.0));
    assert_eq!((scan.grid.nx(), scan.grid.ny()), (4, 4));
    assert_eq!(scan.grid.pixel_size(), 0.3);
    assert_eq!((scan.n_views(), scan.n_pixels()), (3, 4));
    assert_eq!(scan.sinogram, sino(3, 4).data);
    for (v, t) in scan.geometry.views().iter().zip([0.0f64, 120.0, 240.0]) {
        assert!((v.angle - (t.to_radians() + PI)).abs() < 1e-15);
        assert_eq!(v.distance, 400.0);
    }
    match *scan.geometry.detector() {
        tomocal::geometry::Detector::Flat {
            n_pixels,
            pixel_width,
            source_detector_distance,
            offset,
        } => {
            assert_eq!(
                (n_pixels, pixel_width, source_detector_distance),
                (4, 0.5, 550.0)
            );
            assert_eq!(offset, -0.25 * 0.5);
        }
        other => panic!("expected a flat detector, got {other:?}"),
    }
}

#[test]
fn angles_from_start_step_count_and_no_convention() {
    let mut j = base_json();
    remove(&mut entry(&mut j)["angles_deg"], "values");
    remove(&mut j, "convention");
    let scan = load(&j).unwrap();
    assert_eq!(scan.description.angles_deg, [0.0, 120.0, 240.0]);
}

#[test]
fn malformed_json_and_missing_fields_are_format_errors() {
    let e = MeasuredScan::from_json_str("{ not json", "s.npy", sino(3, 4)).unwrap_err();
    assert_format(&e, "not valid JSON");
    let e = MeasuredScan::from_json_str("[1, 2]", "s.npy", sino(3, 4)).unwrap_err();
    assert_format(&e, "not a JSON object");
    for key in ["source_to_origin_mm", "source_to_detector_mm", "files"] {
        let e = error_of(|j| remove(j, key));
        assert_format(&e, &format!("missing field `{key}`"));
    }
    for key in [
        "views",
        "detector_pixels",
        "detector_pixel_size_mm",
        "axis_offset_px",
        "angles_deg",
        "suggested_grid",
    ] {
        let e = error_of(|j| remove(entry(j), key));
        assert_format(&e, &format!("missing field `files.s.npy.{key}`"));
    }
    let e = error_of(|j| remove(&mut entry(j)["suggested_grid"], "pixel_size_mm"));
    assert_format(
        &e,
        "missing field `files.s.npy.suggested_grid.pixel_size_mm`",
    );
    let e = error_of(|j| remove(&mut entry(j)["suggested_grid"], "size"));
    assert_format(&e, "`files.s.npy.suggested_grid.size`");
    let e = error_of(|j| {
        let a = &mut entry(j)["angles_deg"];
        remove(a, "values");
        remove(a, "step");
    });
    assert_format(&e, "needs `values`");
    // the file name must have an entry
    let e =
        MeasuredScan::from_json_str(&base_json().to_string(), "other.npy", sino(3, 4)).unwrap_err();
    assert_format(&e, "no entry `files.other.npy`");
}

#[test]
fn wrong_types_are_format_errors() {
    let e = error_of(|j| j["source_to_origin_mm"] = json!("410"));
    assert_format(&e, "`source_to_origin_mm` = \"410\" is not a finite number");
    let e = error_of(|j| entry(j)["views"] = json!(2.5));
    assert_format(
        &e,
        "`files.s.npy.views` = 2.5 is not a non-negative integer",
    );
    let e = error_of(|j| entry(j)["detector_pixels"] = json!(-4));
    assert_format(&e, "`files.s.npy.detector_pixels` = -4");
    let e = error_of(|j| entry(j)["angles_deg"]["values"] = json!([0.0, "x", 240.0]));
    assert_format(&e, "`files.s.npy.angles_deg.values` = \"x\"");
    let e = error_of(|j| entry(j)["angles_deg"]["values"] = json!(3));
    assert_format(&e, "is not a JSON array");
    let e = error_of(|j| entry(j)["suggested_grid"]["size"] = json!([4]));
    assert_format(&e, "has 1 entries, expected 2");
    let e = error_of(|j| entry(j)["angles_deg"] = json!([0, 1, 2]));
    assert_format(&e, "`files.s.npy.angles_deg` is not a JSON object");
    // a number JSON cannot represent as f64 is not valid JSON for the parser
    let text = base_json()
        .to_string()
        .replace("400.0", "1e999")
        .replace(":400,", ":1e999,");
    let e = MeasuredScan::from_json_str(&text, "s.npy", sino(3, 4)).unwrap_err();
    assert!(matches!(e, Error::Format { .. }), "{e:?}");
}

#[test]
fn other_conventions_are_refused() {
    let e = error_of(|j| {
        j["convention"]["source_position"] = json!("S(theta) = SOD * (-sin(theta), cos(theta))")
    });
    assert_format(&e, "unsupported convention: `convention.source_position`");
    let e = error_of(|j| j["convention"]["detector_pixel_centre"] = json!("P_j = j * pixel_size"));
    assert_format(
        &e,
        "unsupported convention: `convention.detector_pixel_centre`",
    );
    // whitespace does not matter
    let mut j = base_json();
    j["convention"]["source_position"] = json!("S(theta) =  SOD * (sin(theta),\n -cos(theta))");
    assert!(load(&j).is_ok());
}

#[test]
fn inconsistent_counts_are_dimension_mismatches() {
    // angle list against views
    let e = error_of(|j| {
        let a = &mut entry(j)["angles_deg"];
        a["values"] = json!([0.0, 120.0]);
        remove(a, "count");
    });
    assert_mismatch(&e, 3, 2);
    // angle list against its count
    let e = error_of(|j| entry(j)["angles_deg"]["count"] = json!(4));
    assert_mismatch(&e, 4, 3);
    // shape against views / detector pixels
    let e = error_of(|j| entry(j)["shape"] = json!([5, 4]));
    assert_mismatch(&e, 3, 5);
    let e = error_of(|j| entry(j)["shape"] = json!([3, 6]));
    assert_mismatch(&e, 4, 6);
    // the sinogram's rows against the angle list, its columns against detector_pixels
    let j = base_json().to_string();
    let e = MeasuredScan::from_json_str(&j, "s.npy", sino(2, 4)).unwrap_err();
    assert_mismatch(&e, 3, 2);
    let e = MeasuredScan::from_json_str(&j, "s.npy", sino(3, 5)).unwrap_err();
    assert_mismatch(&e, 4, 5);
}

#[test]
fn bad_sinogram_arrays_are_refused() {
    let j = base_json().to_string();
    let flat = NpyArray {
        shape: vec![12],
        data: vec![0.0; 12],
    };
    let e = MeasuredScan::from_json_str(&j, "s.npy", flat).unwrap_err();
    assert_format(&e, "expected a 2D sinogram");
    let short = NpyArray {
        shape: vec![3, 4],
        data: vec![0.0; 11],
    };
    let e = MeasuredScan::from_json_str(&j, "s.npy", short).unwrap_err();
    assert_format(&e, "needs 12 values, found 11");
    let mut nan = sino(3, 4);
    nan.data[7] = f64::NAN;
    match MeasuredScan::from_json_str(&j, "s.npy", nan).unwrap_err() {
        Error::NonFinite { index, .. } => assert_eq!(index, 7),
        other => panic!("expected NonFinite, got {other:?}"),
    }
    let mut inf = sino(3, 4);
    inf.data[0] = f64::INFINITY;
    assert!(matches!(
        MeasuredScan::from_json_str(&j, "s.npy", inf).unwrap_err(),
        Error::NonFinite { index: 0, .. }
    ));
}

#[test]
fn impossible_geometry_is_invalid_geometry() {
    let e = error_of(|j| j["source_to_origin_mm"] = json!(-400.0));
    assert_geometry(&e, "source_to_origin_mm = -400");
    let e = error_of(|j| j["source_to_detector_mm"] = json!(0.0));
    assert_geometry(&e, "source_to_detector_mm = 0");
    let e = error_of(|j| entry(j)["detector_pixel_size_mm"] = json!(0.0));
    assert_geometry(&e, "detector_pixel_size_mm = 0");
    let e = error_of(|j| entry(j)["suggested_grid"]["pixel_size_mm"] = json!(-1.0));
    assert_geometry(&e, "pixel_size_mm = -1");
    let e = error_of(|j| entry(j)["suggested_grid"]["size"] = json!([0, 4]));
    assert_geometry(&e, "has no pixels");
    let e = error_of(|j| {
        entry(j)["views"] = json!(0);
        entry(j)["angles_deg"] = json!({"values": []});
        remove(entry(j), "shape");
    });
    assert_geometry(&e, "0 views");
    // redundant fields that disagree
    let e = error_of(|j| j["origin_to_detector_mm"] = json!(140.0));
    assert_geometry(&e, "origin_to_detector_mm = 140");
    let e = error_of(|j| j["magnification"] = json!(1.3));
    assert_geometry(&e, "magnification = 1.3");
    let e = error_of(|j| entry(j)["angles_deg"]["values"] = json!([0.0, 120.0, 250.0]));
    match e {
        Error::InvalidGeometry { view, reason } => {
            assert_eq!(view, Some(2));
            assert!(reason.contains("250"), "{reason}");
        }
        other => panic!("expected InvalidGeometry, got {other:?}"),
    }
    // a source inside the grid's circumscribed circle (grid 4000 x 4000 pixels of 0.3 mm)
    let e = error_of(|j| entry(j)["suggested_grid"]["size"] = json!([4000, 4000]));
    assert_geometry(&e, "circumscribed circle");
}

#[test]
fn missing_files_are_io_errors() {
    let e = MeasuredScan::load("/nonexistent/tomocal", "s.npy").unwrap_err();
    assert!(
        matches!(&e, Error::Io { path, .. } if path.contains("geometry.json")),
        "{e:?}"
    );
    let dir = std::env::temp_dir().join(format!("tomocal_real_data_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("geometry.json"), base_json().to_string()).unwrap();
    // the description is fine, the sinogram file is missing
    let e = MeasuredScan::load(&dir, "s.npy").unwrap_err();
    assert!(
        matches!(&e, Error::Io { path, .. } if path.contains("s.npy")),
        "{e:?}"
    );
    // with the file it loads
    tomocal::io::write_npy(dir.join("s.npy"), &[3, 4], &sino(3, 4).data).unwrap();
    let scan = MeasuredScan::load(&dir, "s.npy").unwrap();
    assert_eq!(scan.sinogram, sino(3, 4).data);
    assert_eq!(scan.file, "s.npy");
}

#[test]
fn description_parses_alone() {
    let d = ScanDescription::from_json_str(&base_json().to_string(), "s.npy").unwrap();
    assert_eq!(d.views(), 3);
    assert_eq!(d.grid_size, (4, 4));
    assert!(ScanDescription::from_json_str("{}", "s.npy").is_err());
}

// ---------------------------------------------------------------------------------------------
// the convention, against the formulas written in the files

/// Source and detector-pixel positions from the `convention` strings of the files, written out
/// independently of the loader: `S = SOD (sin t, -cos t)`, `D0 = (SDD - SOD)(-sin t, cos t)`,
/// `e_u = (cos t, sin t)`, `P_j = D0 + (j - (N-1)/2 - axis_offset_px) * pixel_size * e_u`.
fn file_formulas(d: &ScanDescription, view: usize) -> ([f64; 2], Vec<[f64; 2]>) {
    let t = d.angles_deg[view].to_radians();
    let (s, c) = t.sin_cos();
    let src = [d.source_origin_mm * s, -d.source_origin_mm * c];
    let odd = d.source_detector_mm - d.source_origin_mm;
    let d0 = [-odd * s, odd * c];
    let eu = [c, s];
    let n = d.detector_pixels as f64;
    let pixels = (0..d.detector_pixels)
        .map(|j| {
            let u = (j as f64 - (n - 1.0) / 2.0 - d.axis_offset_px) * d.pixel_size_mm;
            [d0[0] + u * eu[0], d0[1] + u * eu[1]]
        })
        .collect();
    (src, pixels)
}

fn check_rays_against_file(scan: &MeasuredScan) {
    let d = &scan.description;
    for view in 0..scan.n_views() {
        let (src, pixels) = file_formulas(d, view);
        let rays = scan.geometry.rays(view).unwrap();
        assert_eq!(rays.len(), pixels.len());
        for (j, (ray, p)) in rays.iter().zip(&pixels).enumerate() {
            let scale = d.source_origin_mm;
            assert!(
                (ray.origin[0] - src[0]).abs() < 1e-9 * scale
                    && (ray.origin[1] - src[1]).abs() < 1e-9 * scale,
                "view {view}: source {:?} vs the file's {src:?}",
                ray.origin
            );
            let to = [p[0] - src[0], p[1] - src[1]];
            let len = to[0].hypot(to[1]);
            let cross = (to[0] * ray.direction[1] - to[1] * ray.direction[0]) / len;
            let along = (to[0] * ray.direction[0] + to[1] * ray.direction[1]) / len;
            assert!(
                cross.abs() < 1e-12 && along > 0.0,
                "view {view} pixel {j}: ray {:?} misses the file's pixel centre {p:?}",
                ray.direction
            );
        }
    }
}

#[test]
fn rays_follow_the_file_convention_with_an_axis_offset() {
    // the synthetic description has axis_offset_px = 0.25, which fixes the offset's sign
    let scan = load(&base_json()).unwrap();
    check_rays_against_file(&scan);
    // and a detector turned around would not pass: reversing the pixel order moves pixel 0
    let d = &scan.description;
    let (src, pixels) = file_formulas(d, 1);
    let rays = scan.geometry.rays(1).unwrap();
    let last = pixels.last().unwrap();
    let to = [last[0] - src[0], last[1] - src[1]];
    let cross = to[0] * rays[0].direction[1] - to[1] * rays[0].direction[0];
    assert!(cross.abs() > 1e-6);
}

#[test]
fn image_grid_matches_the_file_convention() {
    // the files: pixel (r, c) of an n x n grid at x = (c - (n-1)/2) h, y = ((n-1)/2 - r) h
    let d = ScanDescription::from_json_str(&base_json().to_string(), "s.npy").unwrap();
    let grid = d.grid().unwrap();
    let (n, h) = (d.grid_size.0 as f64, d.grid_pixel_size_mm);
    for r in 0..d.grid_size.0 {
        for c in 0..d.grid_size.1 {
            let (x, y) = grid.pixel_centre(r, c);
            assert!((x - (c as f64 - (n - 1.0) / 2.0) * h).abs() < 1e-12);
            assert!((y - ((n - 1.0) / 2.0 - r as f64) * h).abs() < 1e-12);
        }
    }
}

#[test]
fn measured_scans_load_and_follow_their_convention() {
    let ta = MeasuredScan::load(data_dir("ta"), "sinogram_small.npy").unwrap();
    assert_eq!((ta.n_views(), ta.n_pixels()), (360, 280));
    assert_eq!((ta.grid.nx(), ta.grid.ny()), (256, 256));
    assert!((ta.grid.pixel_size() - 0.2966446).abs() < 1e-12);
    assert_eq!(ta.description.source_origin_mm, 410.66);
    assert_eq!(ta.description.source_detector_mm, 553.74);
    assert_eq!(ta.description.angles_deg[359], 359.0);
    // line integrals of a 70 mm acrylic disc (about 0.032 / mm): at most about 2.3
    let max = ta.sinogram.iter().fold(0.0f64, |m, &v| m.max(v));
    assert!(max > 1.5 && max < 3.0, "largest line integral {max}");
    check_rays_against_file(&ta);
    // the full file's entry parses (its sinogram does not ship)
    let json = std::fs::read_to_string(data_dir("ta").join("geometry.json")).unwrap();
    let full = ScanDescription::from_json_str(&json, "sinogram.npy").unwrap();
    assert_eq!((full.views(), full.detector_pixels), (720, 560));
    assert_eq!(full.grid_size, (512, 512));
    let disc = MeasuredScan::load(data_dir("solid_disc"), "sinogram_small.npy").unwrap();
    assert_eq!((disc.n_views(), disc.n_pixels()), (360, 280));
    check_rays_against_file(&disc);
}

#[test]
#[ignore = "needs the full-size HTC scan (not shipped): set TOMOCAL_HTC_FULL to its htc2022_ta folder"]
fn the_small_file_is_the_full_scan_reduced() {
    let dir = PathBuf::from(
        std::env::var("TOMOCAL_HTC_FULL")
            .unwrap_or_else(|_| "../shared/data/real/htc2022_ta".into()),
    );
    let ta = MeasuredScan::load(data_dir("ta"), "sinogram_small.npy").unwrap();
    let full = MeasuredScan::load(&dir, "sinogram.npy").unwrap();
    assert_eq!((full.n_views(), full.n_pixels()), (720, 560));
    assert_eq!((full.grid.nx(), full.grid.ny()), (512, 512));
    // the small file is the full one reduced by the providers: every second view, pairs of
    // pixels averaged; `reduced` reproduces it
    let ours = full
        .reduced(&Reduction {
            view_step: 2,
            pixel_bin: 2,
            grid_bin: 2,
        })
        .unwrap();
    assert!(rel_diff(&ours.sinogram, &ta.sinogram) < 1e-12);
    assert_eq!(ours.description.angles_deg, ta.description.angles_deg);
    assert!((ours.grid.pixel_size() - ta.grid.pixel_size()).abs() < 1e-6);
}

// ---------------------------------------------------------------------------------------------
// reduction

#[test]
fn reduction_averages_pixels_and_keeps_the_detector_centred() {
    let mut j = base_json();
    let e = entry(&mut j);
    e["views"] = json!(4);
    e["shape"] = json!([4, 4]);
    e["angles_deg"] = json!({"values": [0.0, 90.0, 180.0, 270.0]});
    e["suggested_grid"]["size"] = json!([4, 6]);
    let scan = MeasuredScan::from_json_str(&j.to_string(), "s.npy", sino(4, 4)).unwrap();
    let r = scan
        .reduced(&Reduction {
            view_step: 2,
            pixel_bin: 2,
            grid_bin: 2,
        })
        .unwrap();
    assert_eq!(r.description.angles_deg, [0.0, 180.0]);
    assert_eq!((r.grid.ny(), r.grid.nx()), (2, 3));
    assert!((r.grid.pixel_size() - 0.6).abs() < 1e-15);
    // views 0 and 2, pixel pairs averaged
    let s = &scan.sinogram;
    let expect = [
        (s[0] + s[1]) / 2.0,
        (s[2] + s[3]) / 2.0,
        (s[8] + s[9]) / 2.0,
        (s[10] + s[11]) / 2.0,
    ];
    assert_eq!(r.sinogram, expect);
    // each reduced pixel centre is the midpoint of its two pixels (the file's formulas)
    for (rv, v) in [(0usize, 0usize), (1, 2)] {
        let (_, fine) = file_formulas(&scan.description, v);
        let (_, coarse) = file_formulas(&r.description, rv);
        for (k, p) in coarse.iter().enumerate() {
            let m = [
                (fine[2 * k][0] + fine[2 * k + 1][0]) / 2.0,
                (fine[2 * k][1] + fine[2 * k + 1][1]) / 2.0,
            ];
            assert!((p[0] - m[0]).abs() < 1e-9 && (p[1] - m[1]).abs() < 1e-9);
        }
    }
    check_rays_against_file(&r);
    // bad factors
    for red in [
        Reduction {
            view_step: 0,
            ..Default::default()
        },
        Reduction {
            pixel_bin: 3,
            ..Default::default()
        },
        Reduction {
            grid_bin: 4,
            ..Default::default()
        },
    ] {
        assert!(matches!(
            scan.reduced(&red),
            Err(Error::InvalidOption { .. })
        ));
    }
    assert_eq!(scan.reduced(&Reduction::default()).unwrap(), scan);
}

#[test]
fn corruption_is_seeded_balanced_and_validated() {
    let layout = ParamLayout::blocks(360, 12).unwrap();
    let c = Corruption {
        distance_fraction: 0.02,
        distance_blocks: 5,
        angle_max: 0.01,
        seed: 7,
    };
    let p = c.offsets(&layout, 400.0).unwrap();
    assert_eq!(p, c.offsets(&layout, 400.0).unwrap());
    assert_ne!(
        p,
        Corruption { seed: 8, ..c }.offsets(&layout, 400.0).unwrap()
    );
    let (da, dr) = layout.split(&p).unwrap();
    assert_eq!(dr.iter().filter(|d| **d == 8.0).count(), 3);
    assert_eq!(dr.iter().filter(|d| **d == -8.0).count(), 2);
    assert_eq!(dr.iter().filter(|d| **d == 0.0).count(), 7);
    assert!(da.iter().all(|a| a.abs() <= 0.01) && da.iter().any(|a| a.abs() > 0.005));
    for bad in [
        Corruption {
            distance_blocks: 13,
            ..c
        },
        Corruption {
            distance_fraction: -0.1,
            ..c
        },
        Corruption {
            angle_max: f64::NAN,
            ..c
        },
    ] {
        assert!(matches!(
            bad.offsets(&layout, 400.0),
            Err(Error::InvalidOption { .. })
        ));
    }
}

// ---------------------------------------------------------------------------------------------
// an independent oracle: ASTRA's CGLS reconstruction of the same file

#[test]
fn stated_geometry_agrees_with_the_astra_reconstruction() {
    let dir = data_dir("ta");
    let scan = MeasuredScan::load(&dir, "sinogram_small.npy").unwrap();
    let reference = read_npy(dir.join("reference_cgls_small_256.npy")).unwrap();
    assert_eq!(reference.shape, [256, 256]);
    // ASTRA's image, projected with our geometry, explains the data (ASTRA's own residual: 0.66%)
    let r_ours = misfit(scan.grid, &scan.geometry, &reference.data, &scan.sinogram);
    assert!(r_ours < 0.01, "residual of ASTRA's image {r_ours}");
    // ... and with the rotation direction reversed (theta = pi - t), it does not
    let mirrored: Vec<_> = scan
        .description
        .angles_deg
        .iter()
        .map(|t| tomocal::geometry::ViewParams::new(PI - t.to_radians(), 410.66))
        .collect();
    let wrong = scan.geometry.with_views(mirrored).unwrap();
    let r_wrong = misfit(scan.grid, &wrong, &reference.data, &scan.sinogram);
    assert!(r_wrong > 0.05, "mirrored rotation gives residual {r_wrong}");
    // CGLS, 30 iterations from zero, like the reference: the same image to a few percent
    // (ASTRA iterates in single precision; our f64 iterate 24-25 matches it to 0.16%)
    let a = MatrixFreeProjector::new(scan.grid, scan.geometry.clone()).unwrap();
    let cgls = Cgls::new(CglsOptions {
        max_iter: 30,
        ne_tol: 0.0,
        ..Default::default()
    })
    .unwrap();
    let x = cgls
        .solve(&LinearProblem::new(&a, &scan.sinogram), &mut NoObserver)
        .unwrap()
        .x;
    let diff = rel_diff(&x, &reference.data);
    eprintln!(
        "ASTRA image residual {r_ours:.5}, mirrored {r_wrong:.4}; CGLS 30 vs ASTRA {diff:.4}"
    );
    assert!(diff < 0.03, "CGLS 30 differs from ASTRA's by {diff}");
}

// ---------------------------------------------------------------------------------------------
// BCD self-calibration end to end on the solid disc

#[test]
fn bcd_recovers_corrupted_source_distances_on_the_solid_disc() {
    let full = MeasuredScan::load(data_dir("solid_disc"), "sinogram_small.npy").unwrap();
    // 180 views x 140 pixels, 128 x 128 grid of 0.59 mm
    let scan = full
        .reduced(&Reduction {
            view_step: 2,
            pixel_bin: 2,
            grid_bin: 2,
        })
        .unwrap();
    let stated = &scan.geometry;
    let b = &scan.sinogram;
    let nb = 12;
    let layout = ParamLayout::blocks(scan.n_views(), nb).unwrap();
    let step = 2f64.to_radians();
    let sod = scan.description.source_origin_mm;
    let corruption = Corruption {
        distance_fraction: 0.02,
        distance_blocks: 6,
        angle_max: step / 2.0,
        seed: 1,
    }
    .offsets(&layout, sod)
    .unwrap();
    let corrupted = stated
        .with_views(layout.apply(stated.views(), &corruption).unwrap())
        .unwrap();
    // BCD's offsets are relative to the corrupted geometry: the truth undoes the corruption
    let p_true: Vec<f64> = corruption.iter().map(|c| -c).collect();
    let half: Vec<f64> = (0..nb).flat_map(|_| [step, 0.04 * sod]).collect();
    let bounds = Bounds::around(&vec![0.0; 2 * nb], &half).unwrap();

    let linear = HybridLsqr::default();
    let grid = scan.grid;
    assert_eq!((grid.nx(), grid.ny()), (128, 128));
    let recon = |scan: &FanBeam| {
        let a = MatrixFreeProjector::new(grid, scan.clone()).unwrap();
        linear
            .solve(&LinearProblem::new(&a, b), &mut NoObserver)
            .unwrap()
            .x
    };
    let x_stated = recon(stated);
    let m_stated = misfit(scan.grid, stated, &x_stated, b);
    let x_corrupted = recon(&corrupted);
    let m_corrupted = misfit(scan.grid, &corrupted, &x_corrupted, b);
    // the corruption matters: the data misfit grows several-fold
    assert!(
        m_corrupted > 3.0 * m_stated,
        "misfit stated {m_stated}, corrupted {m_corrupted}"
    );

    let problem = BcdProblem {
        grid: scan.grid,
        nominal: &corrupted,
        layout,
        b,
        bounds: &bounds,
        p0: None,
        x_true: Some(&x_stated),
        p_true: Some(&p_true),
        gauge: Default::default(),
    };
    let bcd = Bcd::new(linear, ImplicitFiltering::default(), Anderson::default()).with_options(
        BcdOptions {
            max_iter: 8,
            stop_tol: 0.0,
            // the paper's per-block step; the variable-projection default gives a larger
            // distance error here (0.174 vs 0.054: the part opposite blocks share is weakly
            // determined, see docs/real-data.md) with the misfit below the stated geometry's
            geometry_step: GeometryStep::PerBlock,
            ..Default::default()
        },
    );
    let res = bcd.run(&problem, &mut NoObserver).unwrap();
    let (_, dr_est) = layout.split(&res.offsets).unwrap();
    let (_, dr_true) = layout.split(&p_true).unwrap();
    let err: Vec<f64> = dr_est.iter().zip(&dr_true).map(|(e, t)| e - t).collect();
    // the corruption's own error is 1 (BCD starts at zero offsets): at least 3 times closer.
    // (Seeds 1..5 give 0.05..0.23 after 10 records; see docs/real-data.md.)
    let rel = norm(&err) / norm(&dr_true);
    assert!(rel < 0.35, "source-distance offsets: relative error {rel}");
    // the part that opposite blocks (180 degrees apart) do not share is well determined by the
    // data; their common part only weakly (docs/real-data.md): check the first to 15%
    let h = nb / 2;
    let odd = |v: &[f64]| -> Vec<f64> { (0..h).map(|k| v[k] - v[k + h]).collect() };
    let odd_err: Vec<f64> = odd(&err);
    let rel_odd = norm(&odd_err) / norm(&odd(&dr_true));
    assert!(
        rel_odd < 0.15,
        "differences of opposite blocks' distance offsets: relative error {rel_odd}"
    );
    let recovered = stated.with_views(res.views.clone()).unwrap();
    let m_rec = misfit(scan.grid, &recovered, &res.x, b);
    assert!(
        m_rec < 1.03 * m_stated,
        "misfit recovered {m_rec} against stated {m_stated}"
    );
    // the image is back near the stated-geometry reconstruction
    let d_corrupted = rel_diff(&x_corrupted, &x_stated);
    let d_rec = rel_diff(&res.x, &x_stated);
    eprintln!(
        "solid disc: distance error {rel:.4} (opposite-block differences {rel_odd:.4}); misfit stated {m_stated:.5} corrupted \
         {m_corrupted:.5} recovered {m_rec:.5}; image difference corrupted {d_corrupted:.4} \
         recovered {d_rec:.4}; BCD {:.1} s",
        res.elapsed.as_secs_f64()
    );
    assert!(
        d_rec < 0.5 * d_corrupted,
        "image difference to the stated reconstruction: corrupted {d_corrupted}, recovered {d_rec}"
    );
    // the angles of a rotationally symmetric disc cannot be recovered (see docs/real-data.md);
    // they only have to stay inside their bounds
    assert!(bounds.contains(&res.offsets));
}

/// The matrix-free and the sparse operator are the same matrix to rounding, so hybrid LSQR must
/// take the same stopping decision with either, also where the geometry has an axis offset (a
/// held-out scan once stopped at 79 and 27 iterations; not reproduced here, kept as a guard).
#[test]
fn matrix_free_and_sparse_operators_stop_hybrid_lsqr_alike() {
    use tomocal::geometry::Detector;
    use tomocal::projector::SparseProjector;
    let scan = MeasuredScan::load(data_dir("ta"), "sinogram_small.npy").unwrap();
    let scan = scan
        .reduced(&Reduction {
            view_step: 3,
            pixel_bin: 1,
            grid_bin: 2,
        })
        .unwrap();
    let Detector::Flat {
        n_pixels,
        pixel_width,
        source_detector_distance,
        ..
    } = *scan.geometry.detector()
    else {
        panic!("the HTC scans have flat detectors")
    };
    for offset_px in [0.0, 1.35, -1.35] {
        let det = Detector::Flat {
            n_pixels,
            pixel_width,
            source_detector_distance,
            offset: offset_px * pixel_width,
        };
        let geometry = FanBeam::new(scan.geometry.views().to_vec(), det).unwrap();
        let mf = MatrixFreeProjector::new(scan.grid, geometry.clone()).unwrap();
        let sp = SparseProjector::build(scan.grid, &geometry, Par::rayon(0))
            .unwrap()
            .with_transpose(Par::rayon(0))
            .unwrap();
        let solve = |a: &dyn LinearOperator| {
            HybridLsqr::default()
                .solve(&LinearProblem::new(a, &scan.sinogram), &mut NoObserver)
                .unwrap()
        };
        let (r1, r2) = (solve(&mf), solve(&sp));
        assert_eq!(r1.info.iterations, r2.info.iterations, "offset {offset_px}");
        assert_eq!(r1.info.stop, r2.info.stop, "offset {offset_px}");
        // the products agree to rounding; Lanczos amplifies it over ~20 iterations (measured
        // 7.5e-6 at offset 0), far below the step between iterates
        let d = rel_diff(&r1.x, &r2.x);
        assert!(d < 1e-4, "offset {offset_px}: images differ by {d}");
    }
}

/// The measured-data path end to end (`BcdProblem::measured`, `Bounds::per_block`,
/// `MeasuredScan::with_offsets`, `BcdResult::block_offsets`): a known distance drift of 2% on
/// 6 of 12 blocks of the real scan is undone to within a sixth of its size, and the calibrated
/// geometry fits the data better than the drifted one.
#[test]
fn a_measured_scan_with_a_known_distance_drift_is_calibrated() {
    let scan = MeasuredScan::load(data_dir("ta"), "sinogram_small.npy")
        .unwrap()
        .reduced(&Reduction::uniform(2))
        .unwrap();
    let layout = ParamLayout::blocks(scan.n_views(), 12).unwrap();
    let drift = Corruption {
        distance_fraction: 0.02,
        distance_blocks: 6,
        angle_max: 0.0,
        seed: 1,
    }
    .offsets(&layout, scan.description.source_origin_mm)
    .unwrap();
    let drifted = scan.with_offsets(&layout, &drift).unwrap();
    let bounds = Bounds::per_block(&layout, 0.0, 12.0).unwrap();
    let problem = BcdProblem::measured(&drifted, layout, &bounds).unwrap();
    let res = Bcd::default().run(&problem, &mut NoObserver).unwrap();
    let blocks = res.block_offsets(&layout).unwrap();
    let size = scan.description.source_origin_mm * 0.02;
    for (k, b) in blocks.iter().enumerate() {
        assert_eq!(b.angle_deg, 0.0);
        let error = (b.distance + drift[2 * k + 1]).abs();
        assert!(
            error < size / 6.0,
            "block {k}: {b}, drift {}",
            drift[2 * k + 1]
        );
    }
    let calibrated = drifted.with_offsets(&layout, &res.offsets).unwrap();
    let (before, after) = (
        misfit(scan.grid, &drifted.geometry, &res.x_initial, &scan.sinogram),
        misfit(scan.grid, &calibrated.geometry, &res.x, &scan.sinogram),
    );
    assert!(after < 0.9 * before, "misfit {before} -> {after}");
}
