//! Reading and writing images and arrays: PGM, PNG and NumPy `.npy`.
//!
//! Images are row-major with row 0 at the top, the crate's pixel order. PNG and NPY use the `png`
//! and `npyz` crates; PGM (a few lines of header) is parsed here.
//!
//! # Example
//! ```
//! use tomocal::io::{read_image, write_npy, write_png};
//! let dir = std::env::temp_dir().join(format!("tomocal_doc_io_module_{}", std::process::id()));
//! std::fs::create_dir_all(&dir).unwrap();
//! let img = [0.0, 0.25, 0.5, 1.0]; // 2 x 2
//! // an array round-trips exactly through .npy ...
//! write_npy(dir.join("img.npy"), &[2, 2], &img)?;
//! assert_eq!(read_image(dir.join("img.npy"))?.data, img);
//! // ... a PNG holds 8-bit gray levels (the data's range mapped to 0..255)
//! write_png(dir.join("img.png"), 2, 2, &img, None)?;
//! let png = read_image(dir.join("img.png"))?;
//! assert_eq!((png.rows, png.cols, png.data[3]), (2, 2, 255.0));
//! // the extension picks the format
//! assert!(read_image(dir.join("img.tiff")).is_err());
//! # Ok::<(), tomocal::Error>(())
//! ```

use crate::error::{Error, Result};
use std::fs::File;
use std::io::{BufWriter, Read};
use std::path::Path;

/// A grayscale image or 2D array: `rows x cols`, row-major, row 0 at the top.
///
/// # Example
/// ```
/// use tomocal::io::GrayImage;
/// // 3 columns, 2 rows: the first row of the file is row 0, the top of the image
/// let img = GrayImage::from_pgm(b"P2\n3 2\n255\n0 1 2\n3 4 5\n", "inline")?;
/// assert_eq!((img.rows, img.cols), (2, 3));
/// assert_eq!(img.data[img.cols], 3.0); // row 1, column 0
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct GrayImage {
    /// Number of rows (image height).
    pub rows: usize,
    /// Number of columns (image width).
    pub cols: usize,
    /// Row-major values.
    pub data: Vec<f64>,
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

fn format_err(label: &str, reason: impl Into<String>) -> Error {
    Error::Format {
        path: label.to_string(),
        reason: reason.into(),
    }
}

/// The whole file as bytes, with the path as the label errors name.
fn read_bytes(path: &Path) -> Result<(Vec<u8>, String)> {
    let mut bytes = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|e| io_err(path, e))?;
    Ok((bytes, path.display().to_string()))
}

/// Reads a grayscale image by extension: `.pgm` (P2/P5), `.png` (gray, gray+alpha, RGB(A) turned
/// to luminance; 8 or 16 bit, values as stored) or `.npy` (a 2D array).
///
/// # Errors
/// [`Error::Io`] if the file cannot be read, [`Error::Format`] for an unknown extension or a
/// malformed file, [`Error::NonFinite`] for NaN/Inf values in an `.npy`.
///
/// # Example
/// ```
/// let img = tomocal::io::read_image("tests/data/htc2022/ta/reference_cgls_small_256.npy").unwrap();
/// assert_eq!((img.rows, img.cols), (256, 256));
/// ```
pub fn read_image(path: impl AsRef<Path>) -> Result<GrayImage> {
    let path = path.as_ref();
    let label = path.display().to_string();
    let label = label.as_str();
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase());
    match ext.as_deref() {
        Some("pgm") => read_pgm(path),
        Some("png") => read_png(path),
        Some("npy") => {
            let a = read_npy(path)?;
            if a.shape.len() != 2 {
                return Err(format_err(
                    label,
                    format!("expected a 2D array, found shape {:?}", a.shape),
                ));
            }
            Ok(GrayImage {
                rows: a.shape[0],
                cols: a.shape[1],
                data: a.data,
            })
        }
        _ => Err(format_err(
            label,
            "unknown extension (expected pgm, png or npy)",
        )),
    }
}

/// Reads a binary (P5) or ASCII (P2) PGM file.
///
/// # Errors
/// As [`read_image`].
///
/// # Example
/// ```
/// let p = std::env::temp_dir().join(format!("tomocal_doc_read_pgm_{}.pgm", std::process::id()));
/// // binary P5: a header, then one byte per pixel
/// std::fs::write(&p, b"P5\n2 2\n255\n\x00\x40\x80\xff").unwrap();
/// let img = tomocal::io::read_pgm(&p)?;
/// assert_eq!(img.data, [0.0, 64.0, 128.0, 255.0]);
/// // a missing file is an I/O error naming it
/// let e = tomocal::io::read_pgm("/nonexistent/a.pgm").unwrap_err();
/// assert!(matches!(e, tomocal::Error::Io { .. }) && e.to_string().contains("a.pgm"));
/// # Ok::<(), tomocal::Error>(())
/// ```
pub fn read_pgm(path: impl AsRef<Path>) -> Result<GrayImage> {
    let (bytes, label) = read_bytes(path.as_ref())?;
    GrayImage::from_pgm(&bytes, &label)
}

impl GrayImage {
    /// Parses a binary (P5) or ASCII (P2) PGM image held in memory; `label` names it in errors.
    ///
    /// # Errors
    /// [`Error::Format`] for a malformed header, a size that overflows, a body shorter than the
    /// header's size needs, or a value that is not an integer in `0..=maxval`.
    ///
    /// # Example
    /// ```
    /// use tomocal::io::GrayImage;
    /// let img = GrayImage::from_pgm(b"P2\n2 1\n9\n3 9\n", "inline").unwrap();
    /// assert_eq!((img.rows, img.cols, img.data), (1, 2, vec![3.0, 9.0]));
    /// assert!(GrayImage::from_pgm(b"P2\n2 1\n9\n3 nan\n", "inline").is_err());
    /// ```
    pub fn from_pgm(bytes: &[u8], label: &str) -> Result<Self> {
        parse_pgm(bytes).map_err(|r| format_err(label, r))
    }

    /// Decodes a PNG image held in memory (see [`read_png`]); `label` names it in errors.
    ///
    /// # Errors
    /// [`Error::Format`] for a malformed PNG or a header claiming more pixels than the bytes can
    /// hold, [`Error::Allocation`] when the pixels do not fit in memory.
    pub fn from_png(bytes: &[u8], label: &str) -> Result<Self> {
        decode_png(bytes, label)
    }
}

fn parse_pgm(bytes: &[u8]) -> std::result::Result<GrayImage, String> {
    let mut pos = 0;
    // header tokens: magic, width, height, maxval; '#' starts a comment to end of line
    let mut token = || -> std::result::Result<String, String> {
        loop {
            while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
                pos += 1;
            }
            if pos < bytes.len() && bytes[pos] == b'#' {
                while pos < bytes.len() && bytes[pos] != b'\n' {
                    pos += 1;
                }
                continue;
            }
            break;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        if start == pos {
            return Err("truncated header".into());
        }
        Ok(String::from_utf8_lossy(&bytes[start..pos]).into_owned())
    };
    let magic = token()?;
    let num = |t: String| t.parse::<usize>().map_err(|_| format!("bad number `{t}`"));
    let cols = num(token()?)?;
    let rows = num(token()?)?;
    let maxval = num(token()?)?;
    if cols == 0 || rows == 0 || maxval == 0 || maxval > 65535 {
        return Err(format!("bad size {cols} x {rows} or maxval {maxval}"));
    }
    let n = rows
        .checked_mul(cols)
        .ok_or_else(|| format!("size {cols} x {rows} overflows"))?;
    let data: Vec<f64> = match magic.as_str() {
        "P5" => {
            let start = pos + 1; // exactly one whitespace after maxval
            let width = if maxval < 256 { 1 } else { 2 };
            let body = n
                .checked_mul(width)
                .and_then(|len| bytes.get(start..start.checked_add(len)?))
                .ok_or_else(|| {
                    format!(
                        "{cols} x {rows} pixels need {} data bytes, the file has {}",
                        (n as u128) * width as u128,
                        bytes.len().saturating_sub(start)
                    )
                })?;
            let values: Vec<f64> = if width == 1 {
                body.iter().map(|&b| b as f64).collect()
            } else {
                body.chunks(2)
                    .map(|c| u16::from_be_bytes([c[0], c[1]]) as f64)
                    .collect()
            };
            if let Some(i) = values.iter().position(|&v| v > maxval as f64) {
                return Err(format!(
                    "pixel {i} = {} is above maxval {maxval}",
                    values[i]
                ));
            }
            values
        }
        "P2" => {
            let text = String::from_utf8_lossy(&bytes[pos..]);
            let mut vals = Vec::new();
            for (i, t) in text.split_ascii_whitespace().take(n).enumerate() {
                // plain decimal integers in 0..=maxval (no signs, no `nan`, no `inf`)
                let v = t
                    .parse::<u32>()
                    .ok()
                    .filter(|&v| v as usize <= maxval && t.bytes().all(|b| b.is_ascii_digit()))
                    .ok_or_else(|| {
                        format!("pixel {i} = `{t}` is not an integer in 0..={maxval}")
                    })?;
                vals.push(f64::from(v));
            }
            if vals.len() != n {
                return Err(format!("expected {n} values, found {}", vals.len()));
            }
            vals
        }
        m => return Err(format!("unsupported magic `{m}` (expected P2 or P5)")),
    };
    Ok(GrayImage { rows, cols, data })
}

/// Reads a PNG file as gray values (0..255 or 0..65535 as stored; colour turned to luminance
/// `0.299 R + 0.587 G + 0.114 B`, alpha ignored).
///
/// # Errors
/// As [`read_image`].
///
/// # Example
/// ```
/// let p = std::env::temp_dir().join(format!("tomocal_doc_read_png_{}.png", std::process::id()));
/// // written with a window of 0 to 10: 5 maps to mid-gray
/// tomocal::io::write_png(&p, 1, 3, &[0.0, 5.0, 10.0], Some((0.0, 10.0)))?;
/// let img = tomocal::io::read_png(&p)?;
/// assert_eq!((img.rows, img.cols), (1, 3));
/// assert_eq!(img.data[0], 0.0);
/// assert!((img.data[1] - 127.5).abs() <= 0.5);
/// assert_eq!(img.data[2], 255.0);
/// # Ok::<(), tomocal::Error>(())
/// ```
pub fn read_png(path: impl AsRef<Path>) -> Result<GrayImage> {
    let (bytes, label) = read_bytes(path.as_ref())?;
    decode_png(&bytes, &label)
}

fn decode_png(bytes: &[u8], label: &str) -> Result<GrayImage> {
    let file_len = bytes.len();
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder
        .read_info()
        .map_err(|e| format_err(label, e.to_string()))?;
    // Deflate expands at most 1032:1, so pixels the file cannot hold are refused before
    // anything is allocated for them (a 70-byte header claiming 100000 x 100000 pixels).
    let size = reader.output_buffer_size();
    let holdable = 1032u128 * file_len as u128 + 4096;
    if size as u128 > holdable {
        let info = reader.info();
        return Err(format_err(
            label,
            format!(
                "header claims {} x {} pixels ({size} bytes), more than a {file_len}-byte \
                 file can hold",
                info.width, info.height
            ),
        ));
    }
    let mut buf = Vec::new();
    buf.try_reserve_exact(size).map_err(|_| Error::Allocation {
        what: format!("the pixels of `{label}`"),
        bytes: size as u128,
    })?;
    buf.resize(size, 0u8);
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| format_err(label, e.to_string()))?;
    let (w, h) = (info.width as usize, info.height as usize);
    let channels = info.color_type.samples();
    let sample = |i: usize| -> f64 {
        match info.bit_depth {
            png::BitDepth::Sixteen => u16::from_be_bytes([buf[2 * i], buf[2 * i + 1]]) as f64,
            _ => buf[i] as f64,
        }
    };
    let data = (0..w * h)
        .map(|p| {
            let b = p * channels;
            match channels {
                1 | 2 => sample(b),
                _ => 0.299 * sample(b) + 0.587 * sample(b + 1) + 0.114 * sample(b + 2),
            }
        })
        .collect();
    Ok(GrayImage {
        rows: h,
        cols: w,
        data,
    })
}

/// Writes `data` (`rows x cols`, row-major) as an 8-bit grayscale PNG, mapping `window.0` to black
/// and `window.1` to white (values outside are clipped). With `window = None` the data's own
/// minimum and maximum are used.
///
/// # Errors
/// [`Error::InvalidOption`] for a size PNG cannot hold (zero, or more than `2^31 - 1` rows or
/// columns), [`Error::DimensionMismatch`] if `data.len() != rows * cols`, [`Error::NonFinite`]
/// for NaN/Inf, [`Error::Io`] if the file cannot be written.
///
/// # Example
/// ```
/// let dir = std::env::temp_dir().join("tomocal_doc_png");
/// std::fs::create_dir_all(&dir).unwrap();
/// let p = dir.join("ramp.png");
/// tomocal::io::write_png(&p, 2, 3, &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0], None).unwrap();
/// let back = tomocal::io::read_png(&p).unwrap();
/// assert_eq!(back.data, [0.0, 51.0, 102.0, 153.0, 204.0, 255.0]);
/// ```
pub fn write_png(
    path: impl AsRef<Path>,
    rows: usize,
    cols: usize,
    data: &[f64],
    window: Option<(f64, f64)>,
) -> Result<()> {
    let path = path.as_ref();
    let max = i32::MAX as usize; // PNG sizes are 31-bit
    if rows == 0 || cols == 0 || rows > max || cols > max {
        return Err(Error::InvalidOption {
            option: "PNG size",
            value: format!("{rows} x {cols}"),
            expected: "1 to 2^31 - 1 rows and columns",
        });
    }
    crate::error::ensure_len(
        "image data",
        crate::limits::checked_product("PNG pixels", &[rows, cols])?,
        data.len(),
    )?;
    crate::error::ensure_finite("image data", data)?;
    let (lo, hi) = window.unwrap_or_else(|| {
        data.iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            })
    });
    let span = if hi > lo { hi - lo } else { 1.0 };
    let bytes: Vec<u8> = data
        .iter()
        .map(|&v| (((v - lo) / span).clamp(0.0, 1.0) * 255.0).round() as u8)
        .collect();
    let file = File::create(path).map_err(|e| io_err(path, e))?;
    let mut enc = png::Encoder::new(BufWriter::new(file), cols as u32, rows as u32);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header().map_err(|e| io_err(path, e))?;
    w.write_image_data(&bytes).map_err(|e| io_err(path, e))?;
    w.finish().map_err(|e| io_err(path, e))
}

/// An n-dimensional array of `f64` in C (row-major) order.
///
/// # Example
/// ```
/// use tomocal::io::{read_npy, write_npy, NpyArray};
/// let a = NpyArray { shape: vec![2, 3], data: (0..6).map(f64::from).collect() };
/// // element (i, j) is data[i * 3 + j]: C order
/// assert_eq!(a.data[a.shape[1] + 2], 5.0);
/// let p = std::env::temp_dir().join(format!("tomocal_doc_npy_array_{}.npy", std::process::id()));
/// write_npy(&p, &a.shape, &a.data)?;
/// assert_eq!(read_npy(&p)?, a);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray {
    /// Shape, slowest index first.
    pub shape: Vec<usize>,
    /// Values in C order.
    pub data: Vec<f64>,
}

/// Reads a `.npy` file of any real numeric dtype (converted to `f64`), C or Fortran order
/// (Fortran order is transposed to C order).
///
/// # Errors
/// [`Error::Io`], [`Error::Format`] for a malformed header, an unsupported dtype, or data that
/// is not exactly as long as the header's shape needs (checked before anything is allocated
/// for it), [`Error::NonFinite`] for NaN/Inf values.
///
/// # Example
/// ```
/// let p = std::env::temp_dir().join("tomocal_doc_npy.npy");
/// tomocal::io::write_npy(&p, &[2, 2], &[1.0, 2.0, 3.0, 4.0]).unwrap();
/// let a = tomocal::io::read_npy(&p).unwrap();
/// assert_eq!(a.shape, [2, 2]);
/// assert_eq!(a.data, [1.0, 2.0, 3.0, 4.0]);
/// ```
pub fn read_npy(path: impl AsRef<Path>) -> Result<NpyArray> {
    let (bytes, label) = read_bytes(path.as_ref())?;
    NpyArray::from_bytes(&bytes, &label)
}

impl NpyArray {
    /// Parses a `.npy` file held in memory (see [`read_npy`]); `label` names it in errors.
    ///
    /// # Errors
    /// As [`read_npy`], without the I/O errors.
    ///
    /// # Example
    /// ```
    /// use tomocal::io::NpyArray;
    /// let p = std::env::temp_dir().join("tomocal_doc_npy_bytes.npy");
    /// tomocal::io::write_npy(&p, &[3], &[1.0, 2.0, 3.0]).unwrap();
    /// let mut bytes = std::fs::read(&p).unwrap();
    /// assert_eq!(NpyArray::from_bytes(&bytes, "a.npy").unwrap().data, [1.0, 2.0, 3.0]);
    /// bytes.truncate(bytes.len() - 8); // one value short
    /// let e = NpyArray::from_bytes(&bytes, "a.npy").unwrap_err();
    /// assert!(e.to_string().contains("needs 24 data bytes, the file has 16"));
    /// ```
    pub fn from_bytes(bytes: &[u8], label: &str) -> Result<Self> {
        let npy = npyz::NpyFile::new(bytes).map_err(|e| format_err(label, e.to_string()))?;
        let shape = npy
            .shape()
            .iter()
            .map(|&s| usize::try_from(s))
            .collect::<std::result::Result<Vec<usize>, _>>()
            .map_err(|_| {
                format_err(label, format!("shape {:?} does not fit usize", npy.shape()))
            })?;
        check_npy_body(label, bytes, &shape, &npy.dtype())?;
        let fortran = npy.order() == npyz::Order::Fortran;
        let descr = match npy.dtype() {
            npyz::DType::Plain(ts) => ts.to_string(),
            other => return Err(format_err(label, format!("unsupported dtype {other:?}"))),
        };
        let bad = |e: std::io::Error| format_err(label, e.to_string());
        // the first character is the byte order, which npyz handles
        let data: Vec<f64> = match descr.get(1..) {
            Some("f8") => npy.into_vec::<f64>().map_err(bad)?,
            Some("f4") => convert(npy.into_vec::<f32>().map_err(bad)?, f64::from),
            Some("i8") => convert(npy.into_vec::<i64>().map_err(bad)?, |v| v as f64),
            Some("i4") => convert(npy.into_vec::<i32>().map_err(bad)?, f64::from),
            Some("i2") => convert(npy.into_vec::<i16>().map_err(bad)?, f64::from),
            Some("i1") => convert(npy.into_vec::<i8>().map_err(bad)?, f64::from),
            Some("u8") => convert(npy.into_vec::<u64>().map_err(bad)?, |v| v as f64),
            Some("u4") => convert(npy.into_vec::<u32>().map_err(bad)?, f64::from),
            Some("u2") => convert(npy.into_vec::<u16>().map_err(bad)?, f64::from),
            Some("u1") => convert(npy.into_vec::<u8>().map_err(bad)?, f64::from),
            _ => {
                return Err(format_err(
                    label,
                    format!("unsupported dtype `{descr}` (expected a real float or integer type)"),
                ))
            }
        };
        finish(label, shape, fortran, data)
    }
}

/// Checks that the data after the header is exactly what the header's shape and dtype need, so
/// that neither a truncated file nor a header claiming a huge (or overflowing) shape gets
/// further than this.
fn check_npy_body(label: &str, bytes: &[u8], shape: &[usize], dtype: &npyz::DType) -> Result<()> {
    // magic (6), version (2), header length (2 bytes in version 1, 4 in versions 2 and 3)
    let bad = |reason: String| format_err(label, reason);
    let major = *bytes.get(6).ok_or_else(|| bad("truncated header".into()))?;
    let (len_bytes, start) = if major == 1 { (2, 10) } else { (4, 12) };
    let header_len = bytes
        .get(8..8 + len_bytes)
        .map(|b| {
            b.iter()
                .rev()
                .fold(0usize, |acc, &x| (acc << 8) | x as usize)
        })
        .ok_or_else(|| bad("truncated header".into()))?;
    let body = bytes.len().saturating_sub(start + header_len);
    let item = match dtype {
        npyz::DType::Plain(ts) => ts.num_bytes().unwrap_or(0),
        _ => 0,
    };
    let need = crate::limits::checked_product("npy data bytes", shape)
        .ok()
        .and_then(|n| n.checked_mul(item))
        .ok_or_else(|| bad(format!("shape {shape:?} overflows")))?;
    if need != body {
        return Err(bad(format!(
            "shape {shape:?} of {item}-byte values needs {need} data bytes, the file has {body} \
             (truncated or damaged?)"
        )));
    }
    Ok(())
}

fn convert<T>(v: Vec<T>, f: impl Fn(T) -> f64) -> Vec<f64> {
    v.into_iter().map(f).collect()
}

fn finish(label: &str, shape: Vec<usize>, fortran: bool, data: Vec<f64>) -> Result<NpyArray> {
    let expected = crate::limits::checked_product("npy shape", &shape)?;
    if data.len() != expected {
        return Err(format_err(
            label,
            format!(
                "shape {shape:?} needs {expected} values, found {}",
                data.len()
            ),
        ));
    }
    crate::error::ensure_finite(label, &data)?;
    let data = if fortran && shape.len() == 2 {
        let (r, c) = (shape[0], shape[1]);
        (0..r * c).map(|k| data[(k % c) * r + k / c]).collect()
    } else if fortran && shape.len() > 2 {
        return Err(format_err(
            label,
            "Fortran order with more than 2 dimensions",
        ));
    } else {
        data
    };
    Ok(NpyArray { shape, data })
}

/// Writes `data` with `shape` (C order) as a little-endian `f64` `.npy` file.
///
/// # Errors
/// [`Error::SizeLimit`] for a shape whose product overflows, [`Error::DimensionMismatch`] if the
/// shape does not match the data length, [`Error::Io`].
///
/// # Example
/// ```
/// let p = std::env::temp_dir().join(format!("tomocal_doc_write_npy_{}.npy", std::process::id()));
/// tomocal::io::write_npy(&p, &[3], &[0.5, -1.0, 2.0])?;
/// let bytes = std::fs::read(&p).unwrap();
/// assert_eq!(&bytes[..6], b"\x93NUMPY"); // the .npy magic
/// assert_eq!(tomocal::io::read_npy(&p)?.data, [0.5, -1.0, 2.0]);
/// // the shape must match the data
/// assert!(tomocal::io::write_npy(&p, &[2, 2], &[1.0]).is_err());
/// # Ok::<(), tomocal::Error>(())
/// ```
pub fn write_npy(path: impl AsRef<Path>, shape: &[usize], data: &[f64]) -> Result<()> {
    use npyz::WriterBuilder;
    let path = path.as_ref();
    crate::error::ensure_len(
        "npy data",
        crate::limits::checked_product("npy shape", shape)?,
        data.len(),
    )?;
    let file = File::create(path).map_err(|e| io_err(path, e))?;
    let shape64: Vec<u64> = shape.iter().map(|&s| s as u64).collect();
    let mut w = npyz::WriteOptions::new()
        .default_dtype()
        .shape(&shape64)
        .writer(BufWriter::new(file))
        .begin_nd()
        .map_err(|e| io_err(path, e))?;
    w.extend(data.iter().copied())
        .map_err(|e| io_err(path, e))?;
    w.finish().map_err(|e| io_err(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pgm_p2_and_p5_parse() {
        let p2 = b"P2\n# comment\n3 2\n255\n0 1 2\n3 4 5\n";
        let img = parse_pgm(p2).unwrap();
        assert_eq!((img.rows, img.cols), (2, 3));
        assert_eq!(img.data, [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
        let mut p5 = b"P5 2 2 255\n".to_vec();
        p5.extend([9u8, 8, 7, 6]);
        assert_eq!(parse_pgm(&p5).unwrap().data, [9.0, 8.0, 7.0, 6.0]);
        assert!(parse_pgm(b"P5 2 2 255\n\x01").is_err());
        assert!(parse_pgm(b"P7 2 2 255\n").is_err());
        assert!(parse_pgm(b"P2 0 2 255\n").is_err());
    }
}
