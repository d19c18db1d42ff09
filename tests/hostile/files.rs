//! File loaders (`.npy`, PGM, PNG, `geometry.json`), writers, measured scans and corruptions,
//! fed valid files and damaged ones.

use crate::runner::{check, float, names, size};
use proptest::prelude::*;
use serde_json::{json, Value};
use tomocal::data::{Corruption, MeasuredScan, Reduction, ScanDescription};
use tomocal::geometry::ParamLayout;
use tomocal::io::{write_npy, write_png, GrayImage, NpyArray};
use tomocal::Error;

// ---------------------------------------------------------------------------------------------
// .npy

const DTYPES: [&str; 12] = [
    "<f8", ">f8", "<f4", "<i8", "<i4", "<i2", "|i1", "<u8", "<u4", ">u2", "|u1", ">i4",
];

/// A version-1 `.npy` file, written here (not by tomocal): header padded to 64 bytes.
fn npy_file(descr: &str, fortran: bool, shape: &str, body: &[u8]) -> Vec<u8> {
    let mut header = format!(
        "{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape}, }}",
        if fortran { "True" } else { "False" }
    );
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(body);
    out
}

fn shape_text(shape: &[u64]) -> String {
    match shape {
        [] => "()".into(),
        [a] => format!("({a},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// `values` encoded as `descr` (clamped into the type's range), and the values tomocal must
/// read back.
fn encode(descr: &str, values: &[f64]) -> (Vec<u8>, Vec<f64>) {
    let big = descr.starts_with('>');
    let mut body = Vec::new();
    let mut read = Vec::new();
    for &v in values {
        macro_rules! int {
            ($t:ty) => {{
                let x = if v.is_finite() {
                    v.clamp(<$t>::MIN as f64, <$t>::MAX as f64) as $t
                } else {
                    0
                };
                body.extend_from_slice(&if big {
                    x.to_be_bytes()
                } else {
                    x.to_le_bytes()
                });
                read.push(x as f64);
            }};
        }
        match &descr[1..] {
            "f8" => {
                body.extend_from_slice(&if big {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                });
                read.push(v);
            }
            "f4" => {
                let x = v as f32;
                body.extend_from_slice(&x.to_le_bytes());
                read.push(f64::from(x));
            }
            "i8" => int!(i64),
            "i4" => int!(i32),
            "i2" => int!(i16),
            "i1" => int!(i8),
            "u8" => int!(u64),
            "u4" => int!(u32),
            "u2" => int!(u16),
            "u1" => int!(u8),
            other => unreachable!("{other}"),
        }
    }
    (body, read)
}

fn npy_case() -> impl Strategy<Value = (usize, bool, Vec<u64>, Vec<f64>)> {
    (
        0..DTYPES.len(),
        any::<bool>(),
        prop::collection::vec(0u64..5, 0..4),
    )
        .prop_flat_map(|(k, fortran, shape)| {
            let n = shape.iter().product::<u64>() as usize;
            let values = prop::collection::vec(prop_oneof![8 => -300.0f64..300.0, 1 => float()], n);
            (Just(k), Just(fortran), Just(shape), values)
        })
}

#[test]
pub(crate) fn npy_files_read_back_exactly() {
    check(
        "NpyArray::from_bytes (valid)",
        8_000,
        npy_case(),
        |(k, fortran, shape, values)| {
            let descr = DTYPES[k];
            let (body, want) = encode(descr, &values);
            let bytes = npy_file(descr, fortran, &shape_text(&shape), &body);
            let r = NpyArray::from_bytes(&bytes, "case.npy");
            let nonfinite = want.iter().position(|v| !v.is_finite());
            match (r, nonfinite) {
                (Err(Error::NonFinite { index, .. }), Some(_)) if !fortran || shape.len() < 2 => {
                    prop_assert_eq!(Some(index), nonfinite)
                }
                (Err(Error::NonFinite { .. }), Some(_)) => {}
                (Err(e), _) if fortran && shape.len() > 2 => names(&e, &["Fortran"])?,
                (Ok(a), None) => {
                    prop_assert_eq!(
                        a.shape.iter().map(|&s| s as u64).collect::<Vec<_>>(),
                        shape.clone()
                    );
                    let want = if fortran && shape.len() == 2 {
                        let (r, c) = (shape[0] as usize, shape[1] as usize);
                        (0..r * c).map(|i| want[(i % c) * r + i / c]).collect()
                    } else {
                        want
                    };
                    prop_assert_eq!(a.data, want);
                }
                (other, _) => prop_assert!(false, "{descr} {shape:?}: unexpected {other:?}"),
            }
            Ok(())
        },
    );
}

#[test]
pub(crate) fn damaged_npy_files_are_errors_never_wrong_arrays() {
    let mutation = prop_oneof![
        (0usize..400).prop_map(Mutation::Truncate),
        (0usize..400, any::<u8>()).prop_map(|(i, b)| Mutation::Byte(i, b)),
        prop::collection::vec(size(), 0..4).prop_map(Mutation::Shape),
        (1usize..40).prop_map(Mutation::Append),
        prop_oneof![
            Just("<c16"),
            Just("|b1"),
            Just("<U3"),
            Just("|O"),
            Just("<f16"),
            Just("xx"),
            Just("")
        ]
        .prop_map(|d: &str| Mutation::Descr(d.to_string())),
    ];
    check(
        "NpyArray::from_bytes (damaged)",
        12_000,
        (npy_case(), mutation),
        |((k, fortran, shape, values), m)| {
            let descr = DTYPES[k];
            let (body, _) = encode(descr, &values);
            let item = body.len() / values.len().max(1);
            let mut claimed = shape.iter().map(|&s| s as usize).collect::<Vec<_>>();
            let mut bytes = match &m {
                Mutation::Shape(s) => {
                    claimed = s.clone();
                    npy_file(
                        descr,
                        fortran,
                        &shape_text(&s.iter().map(|&v| v as u64).collect::<Vec<_>>()),
                        &body,
                    )
                }
                Mutation::Descr(d) => npy_file(d, fortran, &shape_text(&shape), &body),
                _ => npy_file(descr, fortran, &shape_text(&shape), &body),
            };
            match &m {
                Mutation::Truncate(n) => bytes.truncate(*n),
                Mutation::Byte(i, b) => {
                    if let Some(x) = bytes.get_mut(*i) {
                        *x = *b;
                    }
                }
                Mutation::Append(n) => bytes.extend(std::iter::repeat_n(0u8, *n)),
                _ => {}
            }
            match NpyArray::from_bytes(&bytes, "damaged.npy") {
                Ok(a) => {
                    let n = tomocal::limits::checked_product("shape", &a.shape).ok();
                    prop_assert_eq!(
                        n,
                        Some(a.data.len()),
                        "shape {:?} with {} values",
                        a.shape,
                        a.data.len()
                    );
                    prop_assert!(a.data.iter().all(|v| v.is_finite()));
                    match &m {
                        Mutation::Shape(_) => {
                            let need = tomocal::limits::checked_product("shape", &claimed)
                                .ok()
                                .and_then(|n| n.checked_mul(item));
                            prop_assert_eq!(
                                need,
                                Some(body.len()),
                                "a shape the body cannot fill was accepted"
                            );
                        }
                        // a cut that left the file whole is the only truncation that may be read
                        Mutation::Truncate(n) => prop_assert!(*n >= bytes.len()),
                        Mutation::Append(_) => prop_assert!(false, "trailing bytes were accepted"),
                        _ => {}
                    }
                }
                Err(e) => names(&e, &["damaged.npy"])?,
            }
            Ok(())
        },
    );
}

#[derive(Debug, Clone)]
enum Mutation {
    Truncate(usize),
    Byte(usize, u8),
    Shape(Vec<usize>),
    Append(usize),
    Descr(String),
}

#[test]
pub(crate) fn writers_check_their_sizes() {
    let dir = std::env::temp_dir().join(format!("tomocal_hostile_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("w.npy");
    check(
        "write_npy",
        400,
        (prop::collection::vec(size(), 0..4), 0usize..7),
        |(shape, len)| {
            let data: Vec<f64> = (0..len).map(|k| k as f64 - 2.5).collect();
            let fits = tomocal::limits::checked_product("shape", &shape).ok() == Some(len);
            match write_npy(&path, &shape, &data) {
                Ok(()) => {
                    prop_assert!(fits);
                    let back = tomocal::io::read_npy(&path).unwrap();
                    prop_assert_eq!(back.shape, shape);
                    prop_assert_eq!(back.data, data);
                }
                Err(e) => {
                    prop_assert!(!fits, "{e}");
                    prop_assert!(
                        matches!(e, Error::DimensionMismatch { .. } | Error::SizeLimit { .. }),
                        "{e}"
                    );
                }
            }
            Ok(())
        },
    );
    let png = dir.join("w.png");
    check(
        "write_png",
        400,
        (size(), size(), 0usize..7, any::<bool>()),
        |(rows, cols, len, nan)| {
            let mut data: Vec<f64> = (0..len).map(|k| k as f64).collect();
            if nan && len > 0 {
                data[len / 2] = f64::NAN;
            }
            let fits = (1..=i32::MAX as usize).contains(&rows)
                && (1..=i32::MAX as usize).contains(&cols)
                && rows.checked_mul(cols) == Some(len)
                && !(nan && len > 0);
            match write_png(&png, rows, cols, &data, None) {
                Ok(()) => {
                    prop_assert!(fits);
                    let back = tomocal::io::read_png(&png).unwrap();
                    prop_assert_eq!((back.rows, back.cols), (rows, cols));
                }
                Err(e) => prop_assert!(!fits, "{e}"),
            }
            Ok(())
        },
    );
    std::fs::remove_dir_all(&dir).ok();
}

// ---------------------------------------------------------------------------------------------
// PGM

fn pgm_case() -> impl Strategy<Value = (bool, usize, usize, u32, Vec<u32>)> {
    (
        any::<bool>(),
        1usize..6,
        1usize..6,
        prop_oneof![Just(1u32), Just(255), Just(256), Just(65535), 2u32..1000],
    )
        .prop_flat_map(|(p5, cols, rows, maxval)| {
            let values = prop::collection::vec(0..=maxval, rows * cols);
            (Just(p5), Just(cols), Just(rows), Just(maxval), values)
        })
}

fn pgm_bytes(p5: bool, header: &str, values: &[u32], maxval: u32) -> Vec<u8> {
    let mut out = format!(
        "{}\n# made by the hostile suite\n{header}\n",
        if p5 { "P5" } else { "P2" }
    )
    .into_bytes();
    if p5 {
        for &v in values {
            if maxval < 256 {
                out.push(v as u8);
            } else {
                out.extend_from_slice(&(v as u16).to_be_bytes());
            }
        }
    } else {
        out.extend(
            values
                .iter()
                .map(|v| v.to_string())
                .collect::<Vec<_>>()
                .join(" ")
                .bytes(),
        );
        out.push(b'\n');
    }
    out
}

#[test]
pub(crate) fn pgm_images() {
    check(
        "GrayImage::from_pgm (valid)",
        3_000,
        pgm_case(),
        |(p5, cols, rows, maxval, values)| {
            let bytes = pgm_bytes(p5, &format!("{cols} {rows}\n{maxval}"), &values, maxval);
            let img = GrayImage::from_pgm(&bytes, "case.pgm")
                .map_err(|e| TestCaseError::fail(e.to_string()))?;
            prop_assert_eq!((img.rows, img.cols), (rows, cols));
            prop_assert_eq!(
                img.data,
                values.iter().map(|&v| f64::from(v)).collect::<Vec<_>>()
            );
            Ok(())
        },
    );
    let token = prop_oneof![
        Just("nan"),
        Just("inf"),
        Just("-1"),
        Just("1e3"),
        Just("+3"),
        Just("0x10"),
        Just("70000"),
        Just("2.5"),
        Just("")
    ];
    let damage = prop_oneof![
        (size(), size()).prop_map(|(c, r)| PgmDamage::Size(c, r)),
        size().prop_map(PgmDamage::Maxval),
        (0usize..200).prop_map(PgmDamage::Truncate),
        (0usize..30, token).prop_map(|(i, t)| PgmDamage::Token(i, t.to_string())),
    ];
    check(
        "GrayImage::from_pgm (damaged)",
        6_000,
        (pgm_case(), damage),
        |((p5, cols, rows, maxval, values), d)| {
            let header = match &d {
                PgmDamage::Size(c, r) => format!("{c} {r}\n{maxval}"),
                PgmDamage::Maxval(m) => format!("{cols} {rows}\n{m}"),
                _ => format!("{cols} {rows}\n{maxval}"),
            };
            let mut bytes = pgm_bytes(p5, &header, &values, maxval);
            match &d {
                PgmDamage::Truncate(n) => bytes.truncate(*n),
                PgmDamage::Token(i, t) if !p5 => {
                    let mut tokens: Vec<String> = values.iter().map(|v| v.to_string()).collect();
                    let k = i % tokens.len();
                    tokens[k] = t.clone();
                    bytes = format!("P2\n{header}\n{}\n", tokens.join(" ")).into_bytes();
                }
                _ => {}
            }
            match GrayImage::from_pgm(&bytes, "damaged.pgm") {
                Ok(img) => {
                    prop_assert_eq!(img.rows.checked_mul(img.cols), Some(img.data.len()));
                    let max = match &d {
                        PgmDamage::Maxval(m) => *m as f64,
                        _ => f64::from(maxval),
                    };
                    prop_assert!(img
                        .data
                        .iter()
                        .all(|&v| v >= 0.0 && v <= max && v.fract() == 0.0));
                    if let PgmDamage::Token(_, t) = &d {
                        // only a plain decimal integer up to maxval may replace a value
                        prop_assert!(
                            p5 || t.parse::<u32>().is_ok_and(|v| v <= maxval)
                                && !t.starts_with('+')
                        );
                    }
                }
                Err(e) => names(&e, &["damaged.pgm"])?,
            }
            Ok(())
        },
    );
}

#[derive(Debug, Clone)]
enum PgmDamage {
    Size(usize, usize),
    Maxval(usize),
    Truncate(usize),
    Token(usize, String),
}

// ---------------------------------------------------------------------------------------------
// PNG

fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = 0xffff_ffffu32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xedb8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

fn png_file(w: u32, h: u32, color: usize, sixteen: bool) -> Vec<u8> {
    let types = [
        png::ColorType::Grayscale,
        png::ColorType::GrayscaleAlpha,
        png::ColorType::Rgb,
        png::ColorType::Rgba,
    ];
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(types[color]);
        enc.set_depth(if sixteen {
            png::BitDepth::Sixteen
        } else {
            png::BitDepth::Eight
        });
        let mut wr = enc.write_header().unwrap();
        let n = (w * h) as usize * types[color].samples() * if sixteen { 2 } else { 1 };
        let data: Vec<u8> = (0..n).map(|i| (i * 31 % 251) as u8).collect();
        wr.write_image_data(&data).unwrap();
    }
    out
}

#[test]
pub(crate) fn png_images() {
    let claim = prop_oneof![
        Just(0u32),
        Just(1),
        Just(100_000),
        Just(1 << 20),
        Just(u32::MAX),
        Just(i32::MAX as u32),
        any::<u32>()
    ];
    let damage = prop_oneof![
        (claim.clone(), claim).prop_map(|(w, h)| PngDamage::Claim(w, h)),
        (0usize..300).prop_map(PngDamage::Truncate),
        (8usize..300, any::<u8>()).prop_map(|(i, b)| PngDamage::Byte(i, b)),
        Just(PngDamage::None),
    ];
    let case = (1u32..7, 1u32..7, 0usize..4, any::<bool>(), damage);
    check(
        "GrayImage::from_png",
        3_000,
        case,
        |(w, h, color, sixteen, d)| {
            let mut bytes = png_file(w, h, color, sixteen);
            let (mut cw, mut ch) = (w, h);
            match &d {
                PngDamage::Claim(a, b) => {
                    // IHDR data sits at bytes 16..29, its CRC at 29..33
                    bytes[16..20].copy_from_slice(&a.to_be_bytes());
                    bytes[20..24].copy_from_slice(&b.to_be_bytes());
                    let crc = crc32(&bytes[12..29]);
                    bytes[29..33].copy_from_slice(&crc.to_be_bytes());
                    (cw, ch) = (*a, *b);
                }
                PngDamage::Truncate(n) => bytes.truncate(*n),
                PngDamage::Byte(i, b) => {
                    if let Some(x) = bytes.get_mut(*i) {
                        *x = *b;
                    }
                }
                PngDamage::None => {}
            }
            match GrayImage::from_png(&bytes, "case.png") {
                Ok(img) => {
                    prop_assert_eq!(img.rows.checked_mul(img.cols), Some(img.data.len()));
                    prop_assert!(img
                        .data
                        .iter()
                        .all(|&v| v.is_finite() && (0.0..=65535.0).contains(&v)));
                    if let PngDamage::Claim(..) = d {
                        prop_assert_eq!((img.cols, img.rows), (cw as usize, ch as usize));
                    }
                    if let PngDamage::None = d {
                        prop_assert_eq!((img.cols, img.rows), (w as usize, h as usize));
                    }
                }
                Err(e) => {
                    prop_assert!(
                        !matches!(d, PngDamage::None),
                        "a valid PNG was refused: {e}"
                    );
                    names(&e, &["case.png"])?;
                }
            }
            Ok(())
        },
    );
}

#[derive(Debug, Clone)]
enum PngDamage {
    Claim(u32, u32),
    Truncate(usize),
    Byte(usize, u8),
    None,
}

// ---------------------------------------------------------------------------------------------
// geometry.json and measured scans

fn base_json() -> Value {
    json!({
        "source_to_origin_mm": 400.0,
        "source_to_detector_mm": 550.0,
        "origin_to_detector_mm": 150.0,
        "files": {"s.npy": {
            "shape": [4, 6], "views": 4, "detector_pixels": 6, "detector_pixel_size_mm": 0.5,
            "axis_offset_px": 0.25,
            "angles_deg": {"start": 0.0, "step": 90.0, "count": 4, "values": [0.0, 90.0, 180.0, 270.0]},
            "suggested_grid": {"size": [4, 4], "pixel_size_mm": 0.3}
        }},
    })
}

const FIELDS: [&[&str]; 16] = [
    &["source_to_origin_mm"],
    &["source_to_detector_mm"],
    &["origin_to_detector_mm"],
    &["magnification"],
    &["files", "s.npy", "shape"],
    &["files", "s.npy", "views"],
    &["files", "s.npy", "detector_pixels"],
    &["files", "s.npy", "detector_pixel_size_mm"],
    &["files", "s.npy", "axis_offset_px"],
    &["files", "s.npy", "angles_deg", "start"],
    &["files", "s.npy", "angles_deg", "step"],
    &["files", "s.npy", "angles_deg", "count"],
    &["files", "s.npy", "angles_deg", "values"],
    &["files", "s.npy", "suggested_grid", "size"],
    &["files", "s.npy", "suggested_grid", "pixel_size_mm"],
    &["convention"],
];

fn json_value() -> impl Strategy<Value = Value> {
    prop_oneof![
        Just(json!(0)),
        Just(json!(-1)),
        Just(json!(1e12)),
        Just(json!(1_000_000_000_000u64)),
        Just(json!(u64::MAX)),
        Just(json!(1e308)),
        Just(json!(-1e308)),
        Just(json!(0.5)),
        Just(json!(1e-310)),
        Just(json!("400")),
        Just(json!(null)),
        Just(json!(true)),
        Just(json!([])),
        Just(json!([1e12, 2])),
        Just(json!([0, 4])),
        Just(json!({})),
        Just(json!({"source_position": "elsewhere"})),
        (0u64..20).prop_map(|v| json!(v)),
        (-1000.0f64..1000.0).prop_map(|v| json!(v)),
        prop::collection::vec(-400.0f64..400.0, 0..6).prop_map(|v| json!(v)),
    ]
}

fn set(root: &mut Value, path: &[&str], v: Option<Value>) {
    let (last, parents) = path.split_last().unwrap();
    let mut node = root;
    for p in parents {
        node = &mut node[*p];
    }
    match v {
        Some(v) => node[*last] = v,
        None => {
            if let Some(o) = node.as_object_mut() {
                o.remove(*last);
            }
        }
    }
}

#[test]
pub(crate) fn geometry_descriptions() {
    let edit = (0..FIELDS.len(), prop::option::weighted(0.9, json_value()));
    check(
        "ScanDescription::from_json_str",
        8_000,
        prop::collection::vec(edit, 1..3),
        |edits| {
            let mut j = base_json();
            for (k, v) in &edits {
                set(&mut j, FIELDS[*k], v.clone());
            }
            match ScanDescription::from_json_str(&j.to_string(), "s.npy") {
                Ok(d) => {
                    prop_assert_eq!(d.views(), d.angles_deg.len());
                    prop_assert!(d.angles_deg.iter().all(|a| a.is_finite()));
                    prop_assert!(
                        d.source_origin_mm > 0.0
                            && d.source_detector_mm > 0.0
                            && d.pixel_size_mm > 0.0
                    );
                    prop_assert!(d.grid().is_ok() && d.detector().is_ok());
                    let fb = d
                        .fan_beam()
                        .map_err(|e| TestCaseError::fail(e.to_string()))?;
                    prop_assert_eq!(fb.n_views(), d.views());
                }
                Err(e) => {
                    // a removed required field is named
                    if let [(k, None)] = edits.as_slice() {
                        let key = FIELDS[*k].last().unwrap();
                        let optional = [
                            "origin_to_detector_mm",
                            "magnification",
                            "shape",
                            "convention",
                            "start",
                            "step",
                            "count",
                            "values",
                        ];
                        if !optional.contains(key) {
                            names(&e, &[key])?;
                        }
                    }
                }
            }
            Ok(())
        },
    );
    let shape = prop::collection::vec(size(), 0..4);
    check(
        "MeasuredScan::from_json_str",
        4_000,
        (shape, 0usize..40, any::<bool>()),
        |(shape, len, nan)| {
            let mut data: Vec<f64> = (0..len).map(|k| k as f64 * 0.01).collect();
            if nan && len > 0 {
                data[len - 1] = f64::INFINITY;
            }
            let arr = NpyArray {
                shape: shape.clone(),
                data,
            };
            match MeasuredScan::from_json_str(&base_json().to_string(), "s.npy", arr) {
                Ok(s) => {
                    prop_assert_eq!(shape, vec![4, 6]);
                    prop_assert_eq!(s.sinogram.len(), 24);
                    prop_assert!(!nan);
                }
                Err(e) => prop_assert!(shape != vec![4, 6] || len != 24 || nan, "{e}"),
            }
            Ok(())
        },
    );
    let scan = MeasuredScan::from_json_str(
        &base_json().to_string(),
        "s.npy",
        NpyArray {
            shape: vec![4, 6],
            data: vec![0.1; 24],
        },
    )
    .unwrap();
    check(
        "MeasuredScan::reduced",
        3_000,
        (size(), size(), size()),
        |(v, p, g)| {
            let r = scan.reduced(&Reduction {
                view_step: v,
                pixel_bin: p,
                grid_bin: g,
            });
            let ok = v >= 1 && p >= 1 && 6 % p == 0 && g >= 1 && 4 % g == 0;
            match r {
                Ok(s) => {
                    prop_assert!(ok);
                    prop_assert_eq!(s.sinogram.len(), s.n_views() * s.n_pixels());
                }
                Err(e) => {
                    // a valid reduction may still leave a source inside the coarser grid
                    prop_assert!(!ok || matches!(e, Error::InvalidGeometry { .. }), "{e}");
                }
            }
            Ok(())
        },
    );
}

#[test]
pub(crate) fn corruptions() {
    let case = (1usize..13, float(), size(), float(), float(), any::<u64>());
    check(
        "Corruption::offsets",
        4_000,
        case,
        |(nb, fraction, blocks, angle, distance, seed)| {
            let layout = ParamLayout::blocks(12 * nb, nb).unwrap();
            let c = Corruption {
                distance_fraction: fraction,
                distance_blocks: blocks,
                angle_max: angle,
                seed,
            };
            let ok = (0.0..1.0).contains(&fraction)
                && blocks <= nb
                && (0.0..=std::f64::consts::PI).contains(&angle)
                && distance.is_finite()
                && distance > 0.0;
            match c.offsets(&layout, distance) {
                Ok(p) => {
                    prop_assert!(ok);
                    prop_assert_eq!(p.len(), 2 * nb);
                    let (da, dr) = layout.split(&p).unwrap();
                    prop_assert!(da.iter().all(|a| a.abs() <= angle));
                    prop_assert!(dr.iter().all(|d| d.abs() <= fraction * distance));
                    prop_assert_eq!(
                        dr.iter().filter(|d| **d != 0.0).count(),
                        if fraction * distance > 0.0 { blocks } else { 0 }
                    );
                }
                Err(e) => {
                    prop_assert!(!ok, "{e}");
                    names(
                        &e,
                        &[
                            "distance_fraction",
                            "angle_max",
                            "distance_blocks",
                            "distance",
                        ],
                    )?;
                }
            }
            Ok(())
        },
    );
}
