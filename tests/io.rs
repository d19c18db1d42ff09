//! Image and array I/O: round trips, the shared spine image, and malformed files.

use std::path::PathBuf;
use tomocal::io::{read_image, read_npy, read_png, write_npy, write_png};
use tomocal::Error;

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tomocal_io_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn npy_round_trip_is_exact() {
    let p = tmp("a.npy");
    let data: Vec<f64> = (0..12).map(|k| (k as f64).sin() * 1e3).collect();
    write_npy(&p, &[3, 4], &data).unwrap();
    let a = read_npy(&p).unwrap();
    assert_eq!(a.shape, [3, 4]);
    assert_eq!(a.data, data);
    assert!(write_npy(&p, &[3, 5], &data).is_err());
}

#[test]
fn png_round_trip_with_window() {
    let p = tmp("b.png");
    write_png(&p, 1, 4, &[-1.0, 0.0, 0.5, 2.0], Some((0.0, 1.0))).unwrap();
    let img = read_png(&p).unwrap();
    assert_eq!((img.rows, img.cols), (1, 4));
    assert_eq!(img.data, [0.0, 0.0, 128.0, 255.0]);
    assert!(write_png(&p, 2, 2, &[0.0, f64::NAN, 0.0, 0.0], None).is_err());
    assert!(write_png(&p, 2, 2, &[0.0; 3], None).is_err());
}

#[test]
fn shipped_float32_reference_loads() {
    // ASTRA's CGLS image of the HTC scan: a float32 .npy written by numpy (tests/data/htc2022)
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/htc2022/ta/reference_cgls_small_256.npy");
    let a = read_image(&p).unwrap();
    assert_eq!((a.rows, a.cols), (256, 256));
    // attenuation of acrylic, about 0.032 / mm, inside a 70 mm disc; zero-ish outside
    let (lo, hi) = a
        .data
        .iter()
        .fold((f64::MAX, f64::MIN), |(l, h), &v| (l.min(v), h.max(v)));
    assert!(
        lo > -0.02 && lo < 0.0 && hi > 0.025 && hi < 0.06,
        "range {lo}..{hi}"
    );
    // every value is a float32 (converted exactly)
    assert!(a.data.iter().all(|&v| (v as f32) as f64 == v));
}

#[test]
#[ignore = "needs the paper's spine image (MATLAB toolbox image, not redistributable): \
            set TOMOCAL_SPINE_DIR to the folder with spine_256.npy and spine.pgm"]
fn spine_image_loads() {
    let dir = PathBuf::from(
        std::env::var("TOMOCAL_SPINE_DIR").unwrap_or_else(|_| "../shared/data".into()),
    );
    let a = read_image(dir.join("spine_256.npy")).unwrap();
    assert_eq!((a.rows, a.cols), (256, 256));
    let (lo, hi) = a
        .data
        .iter()
        .fold((f64::MAX, f64::MIN), |(l, h), &v| (l.min(v), h.max(v)));
    assert!(
        lo > -2.0 && lo < 0.0 && hi > 60.0 && hi < 64.0,
        "range {lo}..{hi}"
    );
    let b = read_image(dir.join("spine.pgm")).unwrap();
    assert_eq!((b.rows, b.cols), (367, 490));
    assert!(b.data.iter().all(|&v| (0.0..=63.0).contains(&v)));
}

#[test]
fn malformed_files_give_clear_errors() {
    let missing = read_npy("/nonexistent/x.npy").unwrap_err();
    assert!(matches!(missing, Error::Io { .. }), "{missing}");
    let p = tmp("garbage.npy");
    std::fs::write(&p, b"not an npy file at all").unwrap();
    assert!(matches!(read_npy(&p), Err(Error::Format { .. })));
    let p = tmp("nan.npy");
    write_npy(&p, &[2], &[1.0, f64::NAN]).unwrap();
    let e = read_npy(&p).unwrap_err();
    assert!(matches!(e, Error::NonFinite { index: 1, .. }), "{e}");
    assert!(matches!(
        read_image(tmp("x.tiff")),
        Err(Error::Format { .. })
    ));
    let p = tmp("one_d.npy");
    write_npy(&p, &[3], &[1.0, 2.0, 3.0]).unwrap();
    assert!(matches!(read_image(&p), Err(Error::Format { .. })));
    let p = tmp("bad.png");
    std::fs::write(&p, b"\x89PNG\r\n\x1a\nbroken").unwrap();
    assert!(matches!(read_png(&p), Err(Error::Format { .. })));
}
