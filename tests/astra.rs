//! ASTRA geometry both ways, against ASTRA's own numbers.
//!
//! The fixtures in `tests/data/astra/` come from ASTRA 2.5 (`benches/peers/astra_vectors.py`):
//! `geom_2vec` of parametric `fanflat` geometries, and CPU `line_fanflat` sinograms (float32) of
//! a seeded image on a parametric geometry, on its vector rows, and on the rows with the detector
//! axis flipped (`u -> -u`).

use serde_json::Value;
use tomocal::geometry::astra::{import_vec_views, AstraGeometry, FanFlat, ProjGeom, VecImport};
use tomocal::geometry::{Detector, FanBeam, FanFlatVec, ImageGrid, ViewParams};
use tomocal::projector::MatrixFreeProjector;
use tomocal::{Error, LinearOperator, Par};

fn fixture(name: &str) -> Value {
    let path = format!("{}/tests/data/astra/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap()
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn matrix(v: &Value) -> Vec<Vec<f64>> {
    v.as_array().unwrap().iter().map(numbers).collect()
}

fn rows(v: &Value) -> Vec<FanFlatVec> {
    matrix(v)
        .into_iter()
        .map(|r| FanFlatVec::from_array(r.try_into().unwrap()))
        .collect()
}

fn fanflat(v: &Value) -> FanFlat {
    FanFlat::new(
        v["det_width"].as_f64().unwrap(),
        v["det_count"].as_u64().unwrap() as usize,
        numbers(&v["angles"]),
        v["source_origin"].as_f64().unwrap(),
        v["origin_det"].as_f64().unwrap(),
    )
    .unwrap()
}

/// The largest difference between the rays (origin and direction) of two scans, view by view.
fn ray_gap(a: &FanBeam, b: &FanBeam) -> f64 {
    assert_eq!((a.n_views(), a.n_rays()), (b.n_views(), b.n_rays()));
    let mut gap = 0.0f64;
    for v in 0..a.n_views() {
        for (ra, rb) in a.rays(v).unwrap().iter().zip(b.rays(v).unwrap()) {
            for k in 0..2 {
                gap = gap
                    .max((ra.origin[k] - rb.origin[k]).abs())
                    .max((ra.direction[k] - rb.direction[k]).abs());
            }
        }
    }
    gap
}

fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let r = a.rem_euclid(t);
    if r > t - 1e-12 {
        r - t
    } else {
        r
    }
}

#[test]
fn geom_2vec_matches_astra() {
    let f = fixture("vectors.json");
    let cases = f["cases"].as_array().unwrap();
    assert!(cases.len() >= 4);
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let ff = fanflat(&case["fanflat"]);
        let astra = rows(&case["vectors"]);
        let scale = ff.source_origin;
        // our geom_2vec: ASTRA's formulas
        let ours = ff.to_vec_rows().unwrap();
        // through tomocal's convention (theta = phi + pi, its own sin/cos and axis)
        let via = ff.to_fan_beam().unwrap().to_vec_views().unwrap();
        assert_eq!(ours.len(), astra.len());
        for (i, a) in astra.iter().enumerate() {
            for (k, (x, y)) in a.to_array().iter().zip(ours[i].to_array()).enumerate() {
                assert!(
                    (x - y).abs() <= 1e-14 * scale,
                    "{name} view {i} [{k}]: {x} vs {y}"
                );
            }
            for (k, (x, y)) in a.to_array().iter().zip(via[i].to_array()).enumerate() {
                assert!(
                    (x - y).abs() <= 1e-12 * scale,
                    "{name} view {i} [{k}]: {x} vs {y}"
                );
            }
        }
        // ASTRA's rows import to the same scan as the parametric description
        let import = import_vec_views(&astra, ff.det_count).unwrap();
        assert!(!import.reversed, "{name}");
        let gap = ray_gap(&import.geometry, &ff.to_fan_beam().unwrap());
        assert!(gap <= 1e-12, "{name}: rays differ by {gap}");
        // and back to the parametric form
        let (back, reversed) = FanFlat::from_vec_rows(&astra, ff.det_count).unwrap();
        assert!(!reversed);
        assert_eq!(back.det_count, ff.det_count);
        assert!((back.det_width - ff.det_width).abs() <= 1e-12 * ff.det_width);
        assert!((back.source_origin - ff.source_origin).abs() <= 1e-12 * scale);
        assert!(
            (back.origin_det - ff.origin_det).abs() <= 1e-12 * scale,
            "{name}"
        );
        for (a, b) in back.angles.iter().zip(&ff.angles) {
            assert!(
                (wrap(*a) - wrap(*b)).abs() <= 1e-12,
                "{name}: angle {a} vs {b}"
            );
        }
    }
}

#[test]
fn flipped_detector_axis_imports_reversed_with_the_same_rays() {
    let f = fixture("vectors.json");
    for case in f["cases"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        let ff = fanflat(&case["fanflat"]);
        let n = ff.det_count;
        let astra = rows(&case["vectors"]);
        let flipped: Vec<FanFlatVec> = astra
            .iter()
            .map(|r| FanFlatVec {
                detector_step: [-r.detector_step[0], -r.detector_step[1]],
                ..*r
            })
            .collect();
        // refused as it is, imported reversed
        assert!(FanBeam::from_vec_views(&flipped, n).is_err());
        let import = import_vec_views(&flipped, n).unwrap();
        assert!(import.reversed, "{name}");
        let straight = import_vec_views(&astra, n).unwrap().geometry;
        assert!(ray_gap(&import.geometry, &straight) <= 1e-12, "{name}");
        // pixel j of the flipped rows is the ray of pixel n-1-j of the imported scan
        for (v, r) in flipped.iter().enumerate() {
            let rays = import.geometry.rays(v).unwrap();
            for j in 0..n {
                let t = j as f64 - (n as f64 - 1.0) / 2.0;
                let p = [
                    r.detector_centre[0] + t * r.detector_step[0],
                    r.detector_centre[1] + t * r.detector_step[1],
                ];
                let ray = rays[n - 1 - j];
                let to = [p[0] - ray.origin[0], p[1] - ray.origin[1]];
                let cross = to[0] * ray.direction[1] - to[1] * ray.direction[0];
                assert!(
                    cross.abs() <= 1e-10 * ff.source_origin,
                    "{name} view {v} pixel {j}"
                );
            }
        }
        // the sinogram reorder is per view and its own inverse
        let mut sino: Vec<f64> = (0..import.geometry.data_len()).map(|k| k as f64).collect();
        import.reorder_sinogram(&mut sino).unwrap();
        assert_eq!(sino[0], (n - 1) as f64);
        assert_eq!(sino[n], (2 * n - 1) as f64);
        import.reorder_sinogram(&mut sino).unwrap();
        assert_eq!(sino[1], 1.0);
        // the parametric form of the flipped rows is the original, reversed
        let (back, reversed) = FanFlat::from_vec_rows(&flipped, n).unwrap();
        assert!(reversed && (back.det_width - ff.det_width).abs() <= 1e-12);
    }
}

/// tomocal's projection of the fixture image on `scan`, with `grid`.
fn project(grid: ImageGrid, scan: &FanBeam, image: &[f64]) -> Vec<f64> {
    let a = MatrixFreeProjector::new(grid, scan.clone()).unwrap();
    let mut y = vec![0.0; a.nrows()];
    a.apply(image, &mut y, Par::Seq);
    y
}

fn max_gap(a: &[f64], b: &[f64]) -> (f64, f64) {
    assert_eq!(a.len(), b.len());
    let gap = a
        .iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
    let top = b.iter().fold(0.0f64, |m, y| m.max(y.abs()));
    (gap, top)
}

#[test]
fn forward_projections_match_astra_line_fanflat() {
    let f = fixture("projections.json");
    for case in f["cases"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        // the geometry as ASTRA's dicts, through the JSON reader
        let json = serde_json::json!({
            "proj_geom": {
                "type": "fanflat",
                "DetectorWidth": case["fanflat"]["det_width"],
                "DetectorCount": case["fanflat"]["det_count"],
                "ProjectionAngles": case["fanflat"]["angles"],
                "DistanceOriginSource": case["fanflat"]["source_origin"],
                "DistanceOriginDetector": case["fanflat"]["origin_det"],
            },
            "vol_geom": case["vol_geom"],
        });
        let g = AstraGeometry::from_json_str(&json.to_string()).unwrap();
        let grid = g.grid.unwrap();
        let image: Vec<f64> = matrix(&case["image"]).concat();
        assert_eq!(image.len(), grid.len());
        let ff = g.proj.import().unwrap();
        assert!(!ff.reversed);
        let ours = project(grid, &ff.geometry, &image);
        // ASTRA computes in float32 (its line kernel is within 9.4e-6 relative of an exact
        // reference); measured here: 2.2e-6 of the largest value
        let tol = 1e-5;
        for key in ["sinogram_fanflat", "sinogram_vec"] {
            let astra = matrix(&case[key]).concat();
            let (gap, top) = max_gap(&ours, &astra);
            assert!(gap <= tol * top, "{name} {key}: gap {gap} of {top}");
        }
        // the vector rows, as ASTRA's fanflat_vec dict
        let vec = ProjGeom::FanFlat(fanflat(&case["fanflat"]))
            .to_vec()
            .unwrap()
            .import()
            .unwrap();
        let (gap, top) = max_gap(&project(grid, &vec.geometry, &image), &ours);
        assert!(
            gap <= 1e-12 * top,
            "{name}: vec import projects differently ({gap})"
        );
        // flipped rows: import reversed, reorder ASTRA's sinogram, compare
        let flipped =
            import_vec_views(&rows(&case["vectors_flipped"]), ff.geometry.n_rays()).unwrap();
        assert!(flipped.reversed);
        let mut astra = matrix(&case["sinogram_vec_flipped"]).concat();
        flipped.reorder_sinogram(&mut astra).unwrap();
        let mine = project(grid, &flipped.geometry, &image);
        let (gap, top) = max_gap(&mine, &astra);
        assert!(gap <= tol * top, "{name} flipped: gap {gap} of {top}");
    }
}

#[test]
fn export_round_trips_and_names_what_fanflat_cannot_express() {
    let ff = FanFlat::new(0.4, 280, vec![0.0, 0.5, 2.0], 410.66, 143.08).unwrap();
    let scan = ff.to_fan_beam().unwrap();
    let back = FanFlat::from_fan_beam(&scan).unwrap();
    assert_eq!((back.det_count, back.det_width), (280, 0.4));
    assert!((back.origin_det - 143.08).abs() < 1e-9);
    for (a, b) in back.angles.iter().zip(&ff.angles) {
        assert!((a - b).abs() < 1e-15);
    }
    // an HTC scan: parametric, with the angles of its file
    let htc = tomocal::data::MeasuredScan::load(
        concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/htc2022/ta"),
        "sinogram_small.npy",
    )
    .unwrap();
    let p = FanFlat::from_fan_beam(&htc.geometry).unwrap();
    assert!((p.angles[90] - 90f64.to_radians()).abs() < 1e-12);
    assert!((p.source_origin - htc.description.source_origin_mm).abs() < 1e-12);

    let err = |scan: &FanBeam| FanFlat::from_fan_beam(scan).unwrap_err().to_string();
    let det = Detector::flat(4, 1.0, 80.0).unwrap();
    let uneven = FanBeam::new(
        vec![ViewParams::new(0.0, 50.0), ViewParams::new(1.0, 52.0)],
        det,
    )
    .unwrap();
    assert!(err(&uneven).contains("at view 1") && err(&uneven).contains("52"));
    let shifted = FanBeam::from_degrees(
        &[0.0],
        50.0,
        Detector::Flat {
            n_pixels: 4,
            pixel_width: 1.0,
            source_detector_distance: 80.0,
            offset: 0.25,
        },
    )
    .unwrap();
    assert!(err(&shifted).contains("offset 0.25"));
    let close = FanBeam::from_degrees(&[0.0], 50.0, Detector::flat(4, 1.0, 30.0).unwrap()).unwrap();
    assert!(err(&close).contains("between the source and the centre"));
    let arc = FanBeam::from_degrees(&[0.0], 50.0, Detector::arc(5, 0.3).unwrap()).unwrap();
    assert!(err(&arc).contains("arc detector"));
    // what fanflat cannot express goes out as vectors, which import back to the same rays
    for scan in [&uneven, &shifted, &close] {
        let g = ProjGeom::from_fan_beam(scan).unwrap();
        assert!(matches!(g, ProjGeom::FanFlatVec { .. }));
        let text = AstraGeometry {
            proj: g,
            grid: None,
        }
        .to_json_string();
        let again = AstraGeometry::from_json_str(&text).unwrap();
        assert!(ray_gap(&again.proj.import().unwrap().geometry, scan) <= 1e-12);
    }
    assert!(ProjGeom::from_fan_beam(&arc).is_err());
}

#[test]
fn bad_parametric_input_is_refused_naming_the_value() {
    let msg = |r: tomocal::Result<FanFlat>| r.unwrap_err().to_string();
    assert!(msg(FanFlat::new(f64::NAN, 4, vec![0.0], 10.0, 5.0)).contains("det_width NaN"));
    assert!(msg(FanFlat::new(-1.0, 4, vec![0.0], 10.0, 5.0)).contains("det_width -1"));
    assert!(msg(FanFlat::new(1.0, 0, vec![0.0], 10.0, 5.0)).contains("det_count 0"));
    assert!(msg(FanFlat::new(1.0, 4, vec![], 10.0, 5.0)).contains("0 angles"));
    let e = msg(FanFlat::new(1.0, 4, vec![0.0, 1.0, f64::NAN], 10.0, 5.0));
    assert!(e.contains("at view 2") && e.contains("NaN"), "{e}");
    assert!(msg(FanFlat::new(1.0, 4, vec![0.0], -10.0, 5.0)).contains("source_origin -10"));
    assert!(msg(FanFlat::new(1.0, 4, vec![0.0], f64::INFINITY, 5.0)).contains("source_origin inf"));
    assert!(msg(FanFlat::new(1.0, 4, vec![0.0], 10.0, -5.0)).contains("origin_det -5"));
    assert!(msg(FanFlat::new(1.0, 4, vec![0.0], 10.0, f64::NAN)).contains("origin_det NaN"));
    // a fan of pi or wider
    assert!(FanFlat::new(1e12, 4, vec![0.0], 10.0, 0.0).is_err());
    // fields set by hand are checked before use
    let mut ff = FanFlat::new(1.0, 4, vec![0.0], 10.0, 5.0).unwrap();
    ff.det_count = 0;
    assert!(ff.to_fan_beam().is_err() && ff.to_vec_rows().is_err());
}

#[test]
fn bad_vector_input_is_refused_naming_the_view() {
    let good = FanFlat::new(1.0, 5, vec![0.0, 0.5, 1.0], 20.0, 10.0)
        .unwrap()
        .to_vec_rows()
        .unwrap();
    let e = |rows: &[FanFlatVec], n| import_vec_views(rows, n).unwrap_err().to_string();
    assert!(e(&[], 5).contains("no fanflat_vec rows"));
    assert!(e(&good, 0).contains("0 pixels"));
    let mut nan = good.clone();
    nan[1].source[0] = f64::NAN;
    assert!(e(&nan, 5).contains("at view 1") && e(&nan, 5).contains("NaN"));
    let mut mixed = good.clone();
    mixed[2].detector_step = [-mixed[2].detector_step[0], -mixed[2].detector_step[1]];
    assert!(e(&mixed, 5).contains("at view 2") && e(&mixed, 5).contains("other way"));
    let mut tilted = good.clone();
    tilted[1].detector_step[1] += 0.1;
    assert!(e(&tilted, 5).contains("at view 1") && e(&tilted, 5).contains("tilted"));
    let mut other = good.clone();
    other[2].detector_step = [
        2.0 * other[2].detector_step[0],
        2.0 * other[2].detector_step[1],
    ];
    assert!(e(&other, 5).contains("at view 2"));
    // a sinogram of the wrong length
    let import: VecImport = import_vec_views(&good, 5).unwrap();
    let err = import.reorder_sinogram(&mut [0.0; 14]).unwrap_err();
    assert!(matches!(
        err,
        Error::DimensionMismatch {
            expected: 15,
            found: 14,
            ..
        }
    ));
}

#[test]
fn bad_json_is_refused_naming_the_field() {
    let e = |t: &str| AstraGeometry::from_json_str(t).unwrap_err().to_string();
    assert!(e("{").contains("not JSON"));
    assert!(e(r#"{"type": "cone", "DetectorCount": 3}"#).contains("\"cone\""));
    let ff = r#""type": "fanflat", "DetectorWidth": 1, "ProjectionAngles": [0, 1],
        "DistanceOriginSource": 20, "DistanceOriginDetector": 10"#;
    assert!(e(&format!("{{{ff}}}")).contains("DetectorCount is missing"));
    assert!(e(&format!(r#"{{{ff}, "DetectorCount": 2.5}}"#)).contains("DetectorCount 2.5"));
    assert!(e(&format!(r#"{{{ff}, "DetectorCount": -3}}"#)).contains("DetectorCount -3"));
    let no_angles = r#"{"type": "fanflat", "DetectorWidth": 1, "DetectorCount": 2,
        "DistanceOriginSource": 20, "DistanceOriginDetector": 10}"#;
    assert!(e(no_angles).contains("ProjectionAngles is missing"));
    let bad_angle = r#"{"type": "fanflat", "DetectorWidth": 1, "DetectorCount": 2,
        "ProjectionAngles": [0, "x"], "DistanceOriginSource": 20, "DistanceOriginDetector": 10}"#;
    assert!(e(bad_angle).contains("ProjectionAngles[1]"));
    let short = r#"{"type": "fanflat_vec", "DetectorCount": 2, "Vectors": [[0, -20, 0, 10, 1, 0], [0, 1, 2, 3, 4]]}"#;
    assert!(e(short).contains("Vectors[1] has 5 numbers, expected 6"));
    let vec = r#""type": "fanflat_vec", "DetectorCount": 2, "Vectors": [[0, -20, 0, 10, 1, 0]]"#;
    let ok = AstraGeometry::from_json_str(&format!("{{{vec}}}")).unwrap();
    assert_eq!(ok.proj.det_count(), 2);
    let vol = |v: &str| e(&format!(r#"{{"proj_geom": {{{vec}}}, "vol_geom": {v}}}"#));
    assert!(vol(r#"{"GridRowCount": 4}"#).contains("GridColCount"));
    assert!(vol(r#"{"GridRowCount": 4, "GridColCount": 4, "option": {"WindowMinX": -1, "WindowMaxX": 3, "WindowMinY": -2, "WindowMaxY": 2}}"#)
        .contains("not centred"));
    assert!(vol(r#"{"GridRowCount": 4, "GridColCount": 4, "option": {"WindowMinX": -2, "WindowMaxX": 2, "WindowMinY": -1, "WindowMaxY": 1}}"#)
        .contains("square pixels"));
    assert!(
        vol(r#"{"GridRowCount": 4, "GridColCount": 4, "option": {"WindowMinX": -2}}"#)
            .contains("all four")
    );
    // a vol_geom with ASTRA's window gives its pixel size
    let g = AstraGeometry::from_json_str(&format!(
        r#"{{"proj_geom": {{{vec}}}, "vol_geom": {{"GridRowCount": 16, "GridColCount": 8,
            "option": {{"WindowMinX": -2, "WindowMaxX": 2, "WindowMinY": -4, "WindowMaxY": 4}}}}}}"#
    ))
    .unwrap();
    let grid = g.grid.unwrap();
    assert_eq!((grid.nx(), grid.ny(), grid.pixel_size()), (8, 16, 0.5));
}
