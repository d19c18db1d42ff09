//! Measured scans: a sinogram `.npy` with its `geometry.json` (the format of the HTC 2022 files in
//! `tests/data/htc2022/`), turned into a tomocal [`FanBeam`] and [`ImageGrid`].
//!
//! # The file format
//! A folder holds one `geometry.json` and one or more sinogram files. The JSON has the scanner's
//! distances at the top level and one entry per sinogram file under `files`:
//!
//! ```json
//! {
//!   "source_to_origin_mm": 410.66,
//!   "source_to_detector_mm": 553.74,
//!   "files": {
//!     "sinogram_small.npy": {
//!       "shape": [360, 280], "views": 360, "detector_pixels": 280,
//!       "detector_pixel_size_mm": 0.4, "axis_offset_px": 0.0,
//!       "angles_deg": { "start": 0.0, "step": 1.0, "count": 360, "values": [0.0, 1.0, ...] },
//!       "suggested_grid": { "size": [256, 256], "pixel_size_mm": 0.2966446 }
//!     }
//!   },
//!   "convention": { "source_position": "S(theta) = SOD * (sin(theta), -cos(theta))", ... }
//! }
//! ```
//!
//! The sinogram is a 2D `(views, detector pixels)` array, view-major as tomocal's data. Optional
//! fields (`origin_to_detector_mm`, `magnification`, `shape`, `angles_deg.start/step/count`) are
//! checked against the others when present. `angles_deg.values` may be left out when `start`,
//! `step` and `count` are given.
//!
//! # The convention (ASTRA `fanflat`) and its mapping
//! The files use ASTRA's `fanflat` convention: with `x` along the image columns and `y` towards
//! image row 0, the source of the view at angle `t` is at `SOD (sin t, -cos t)`, the detector axis
//! is `(cos t, sin t)`, and pixel `j` is at `(j - (N-1)/2 - axis_offset_px) * pixel_size` along it
//! from the detector centre, which lies at `SDD` from the source on the central ray. tomocal puts
//! the source at `R (-sin theta, cos theta)` with the flat detector's axis `(-cos theta,
//! -sin theta)`, so the loader sets `theta = t + pi` (exactly the same source, detector and pixel
//! order), `R = SOD`, and a [`Detector::Flat`] with `source_detector_distance = SDD`,
//! `pixel_width = pixel_size` and `offset = -axis_offset_px * pixel_size`. Image pixels agree
//! as they are (row 0 on top, grid centred on the rotation axis). Lengths stay in mm, so a
//! reconstruction is the attenuation coefficient in 1/mm.
//!
//! A file whose `convention.source_position`, `convention.detector` or
//! `convention.detector_pixel_centre` string says something else is refused: the loader only
//! knows this one convention. A file without a `convention` object is read as ASTRA `fanflat`.
//!
//! # Example
//! ```
//! use tomocal::data::{MeasuredScan, Reduction};
//! let scan = MeasuredScan::load("tests/data/htc2022/ta", "sinogram_small.npy").unwrap();
//! assert_eq!((scan.geometry.n_views(), scan.geometry.n_rays()), (360, 280));
//! let small = scan.reduced(&Reduction { view_step: 2, pixel_bin: 2, grid_bin: 2 }).unwrap();
//! assert_eq!(small.sinogram.len(), 180 * 140);
//! ```

use crate::error::{ensure_finite, Error, Result};
use crate::geometry::{Detector, FanBeam, ImageGrid, ParamLayout, ViewParams};
use crate::io::{read_npy, NpyArray};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;
use std::f64::consts::PI;
use std::path::Path;

/// The source-position formula of the supported convention, as written in the files.
///
/// # Example
/// ```
/// use tomocal::data::{ScanDescription, CONVENTION_SOURCE};
/// let file = |text: &str| {
///     format!(r#"{{"convention": {{"source_position": "{text}"}},
///       "source_to_origin_mm": 400, "source_to_detector_mm": 550,
///       "files": {{"s.npy": {{"views": 1, "detector_pixels": 3, "detector_pixel_size_mm": 0.5,
///         "axis_offset_px": 0, "angles_deg": {{"values": [0]}},
///         "suggested_grid": {{"size": [4, 4], "pixel_size_mm": 0.3}}}}}}}}"#)
/// };
/// // the formula as written (spacing may differ) is accepted ...
/// assert!(ScanDescription::from_json_str(&file(CONVENTION_SOURCE), "s.npy").is_ok());
/// let spaced = CONVENTION_SOURCE.replace(' ', "  ");
/// assert!(ScanDescription::from_json_str(&file(&spaced), "s.npy").is_ok());
/// // ... any other is refused
/// let other = "S(theta) = SOD * (-sin(theta), cos(theta))";
/// let e = ScanDescription::from_json_str(&file(other), "s.npy").unwrap_err();
/// assert!(e.to_string().contains("unsupported convention"));
/// ```
pub const CONVENTION_SOURCE: &str = "S(theta) = SOD * (sin(theta), -cos(theta))";
/// The detector formula of the supported convention, as written in the files.
///
/// # Example
/// ```
/// use tomocal::data::{ScanDescription, CONVENTION_DETECTOR};
/// let file = |text: &str| {
///     format!(r#"{{"convention": {{"detector": "{text}"}},
///       "source_to_origin_mm": 400, "source_to_detector_mm": 550,
///       "files": {{"s.npy": {{"views": 1, "detector_pixels": 3, "detector_pixel_size_mm": 0.5,
///         "axis_offset_px": 0, "angles_deg": {{"values": [0]}},
///         "suggested_grid": {{"size": [4, 4], "pixel_size_mm": 0.3}}}}}}}}"#)
/// };
/// // the formula as written (spacing may differ) is accepted ...
/// assert!(ScanDescription::from_json_str(&file(CONVENTION_DETECTOR), "s.npy").is_ok());
/// let spaced = CONVENTION_DETECTOR.replace(' ', "  ");
/// assert!(ScanDescription::from_json_str(&file(&spaced), "s.npy").is_ok());
/// // ... any other is refused
/// let other = "an arc of radius SDD centred on the source";
/// let e = ScanDescription::from_json_str(&file(other), "s.npy").unwrap_err();
/// assert!(e.to_string().contains("unsupported convention"));
/// ```
pub const CONVENTION_DETECTOR: &str = "flat line perpendicular to the source-origin line, through \
     D0(theta) = (SDD - SOD) * (-sin(theta), cos(theta)); unit axis e_u(theta) = (cos(theta), sin(theta))";
/// The detector-pixel formula of the supported convention, as written in the files.
///
/// # Example
/// ```
/// use tomocal::data::{ScanDescription, CONVENTION_PIXEL};
/// let file = |text: &str| {
///     format!(r#"{{"convention": {{"detector_pixel_centre": "{text}"}},
///       "source_to_origin_mm": 400, "source_to_detector_mm": 550,
///       "files": {{"s.npy": {{"views": 1, "detector_pixels": 3, "detector_pixel_size_mm": 0.5,
///         "axis_offset_px": 0, "angles_deg": {{"values": [0]}},
///         "suggested_grid": {{"size": [4, 4], "pixel_size_mm": 0.3}}}}}}}}"#)
/// };
/// // the formula as written (spacing may differ) is accepted ...
/// assert!(ScanDescription::from_json_str(&file(CONVENTION_PIXEL), "s.npy").is_ok());
/// let spaced = CONVENTION_PIXEL.replace(' ', "  ");
/// assert!(ScanDescription::from_json_str(&file(&spaced), "s.npy").is_ok());
/// // ... any other is refused
/// let other = CONVENTION_PIXEL.replace("- axis_offset_px", "+ axis_offset_px");
/// let e = ScanDescription::from_json_str(&file(&other), "s.npy").unwrap_err();
/// assert!(e.to_string().contains("unsupported convention"));
/// ```
pub const CONVENTION_PIXEL: &str = "P_j(theta) = D0(theta) + (j - (N-1)/2 - axis_offset_px) * \
     pixel_size * e_u(theta), j = 0..N-1 (column j of the sinogram)";

/// Relative tolerance of the consistency checks between redundant fields.
const CONSISTENCY_TOL: f64 = 1e-6;

/// The geometry of one sinogram file, as the file states it (its own convention, degrees, mm).
///
/// # Example
/// ```
/// use tomocal::data::ScanDescription;
/// use tomocal::geometry::Detector;
/// let json = r#"{"source_to_origin_mm": 400, "source_to_detector_mm": 550,
///   "files": {"s.npy": {"views": 2, "detector_pixels": 3, "detector_pixel_size_mm": 0.5,
///     "axis_offset_px": 1.5, "angles_deg": {"values": [0, 90]},
///     "suggested_grid": {"size": [4, 6], "pixel_size_mm": 0.3}}}}"#;
/// let d = ScanDescription::from_json_str(json, "s.npy")?;
/// assert_eq!(d.views(), 2);
/// // size is (rows, cols): the grid is 6 columns wide
/// assert_eq!((d.grid()?.nx(), d.grid()?.ny()), (6, 4));
/// // the axis offset in pixels becomes a detector shift in mm, with the opposite sign
/// let Detector::Flat { offset, .. } = d.detector()? else { unreachable!() };
/// assert_eq!(offset, -0.75);
/// // tomocal's angle is the file's plus 180 degrees
/// assert_eq!(d.fan_beam()?.angles_deg(), [180.0, 270.0]);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct ScanDescription {
    /// Source to rotation axis (SOD), mm.
    pub source_origin_mm: f64,
    /// Source to detector (SDD), mm.
    pub source_detector_mm: f64,
    /// Number of detector pixels `N` (sinogram columns).
    pub detector_pixels: usize,
    /// Detector pixel size, mm.
    pub pixel_size_mm: f64,
    /// Detector index of the ray through the axis minus `(N-1)/2`, in pixels.
    pub axis_offset_px: f64,
    /// The file's view angles `t` in degrees (ASTRA `fanflat` convention), one per sinogram row.
    pub angles_deg: Vec<f64>,
    /// Suggested grid size `(rows, cols)`.
    pub grid_size: (usize, usize),
    /// Suggested grid pixel size, mm.
    pub grid_pixel_size_mm: f64,
}

impl ScanDescription {
    /// Parses the entry of `file_name` in a `geometry.json` text.
    ///
    /// # Errors
    /// [`Error::Format`] for text that is not JSON, a missing field, a field of the wrong type, a
    /// missing `files` entry for `file_name`, or a convention other than ASTRA `fanflat`;
    /// [`Error::DimensionMismatch`] when counts disagree (`angles_deg.values` against `views`
    /// or `angles_deg.count`, `shape` against `views` and `detector_pixels`);
    /// [`Error::InvalidGeometry`] for non-positive distances, sizes or counts, and for redundant
    /// fields that disagree (`origin_to_detector_mm`, `magnification`, angle values against
    /// `start` and `step`).
    ///
    /// # Example
    /// ```
    /// use tomocal::data::ScanDescription;
    /// let json = r#"{"source_to_origin_mm": 400, "source_to_detector_mm": 550,
    ///   "files": {"s.npy": {"views": 2, "detector_pixels": 3, "detector_pixel_size_mm": 0.5,
    ///     "axis_offset_px": 0, "angles_deg": {"values": [0, 90]},
    ///     "suggested_grid": {"size": [4, 4], "pixel_size_mm": 0.3}}}}"#;
    /// let d = ScanDescription::from_json_str(json, "s.npy").unwrap();
    /// assert_eq!(d.angles_deg, [0.0, 90.0]);
    /// assert!(ScanDescription::from_json_str(json, "other.npy").is_err());
    /// ```
    pub fn from_json_str(json: &str, file_name: &str) -> Result<Self> {
        parse_description(json, file_name, "geometry.json")
    }

    /// Number of views (sinogram rows).
    pub fn views(&self) -> usize {
        self.angles_deg.len()
    }

    /// The suggested grid.
    ///
    /// # Errors
    /// As [`ImageGrid::new`].
    pub fn grid(&self) -> Result<ImageGrid> {
        ImageGrid::new(self.grid_size.1, self.grid_size.0, self.grid_pixel_size_mm)
    }

    /// The flat detector in tomocal's convention.
    ///
    /// # Errors
    /// As [`Detector::validate`].
    pub fn detector(&self) -> Result<Detector> {
        let d = Detector::Flat {
            n_pixels: self.detector_pixels,
            pixel_width: self.pixel_size_mm,
            source_detector_distance: self.source_detector_mm,
            offset: -self.axis_offset_px * self.pixel_size_mm,
        };
        d.validate()?;
        Ok(d)
    }

    /// The scan in tomocal's convention: `theta = t + pi` (radians), `R = SOD`, the detector of
    /// [`ScanDescription::detector`].
    ///
    /// # Errors
    /// As [`FanBeam::new`].
    pub fn fan_beam(&self) -> Result<FanBeam> {
        let views = self
            .angles_deg
            .iter()
            .map(|&t| ViewParams::new(t.to_radians() + PI, self.source_origin_mm))
            .collect();
        FanBeam::new(views, self.detector()?)
    }
}

/// A measured scan ready to reconstruct: grid, geometry (tomocal's convention, mm) and data.
///
/// # Example
/// ```
/// use tomocal::data::MeasuredScan;
/// use tomocal::io::NpyArray;
/// let json = r#"{"source_to_origin_mm": 400, "source_to_detector_mm": 550,
///   "files": {"s.npy": {"views": 2, "detector_pixels": 3, "detector_pixel_size_mm": 0.5,
///     "axis_offset_px": 0, "angles_deg": {"values": [0, 90]},
///     "suggested_grid": {"size": [4, 4], "pixel_size_mm": 0.3}}}}"#;
/// let sino = NpyArray { shape: vec![2, 3], data: vec![0.5; 6] };
/// let scan = MeasuredScan::from_json_str(json, "s.npy", sino)?;
/// assert_eq!(scan.file, "s.npy");
/// assert_eq!((scan.n_views(), scan.n_pixels()), (2, 3));
/// assert_eq!(scan.sinogram.len(), scan.geometry.data_len());
/// assert_eq!((scan.grid.nx(), scan.grid.pixel_size()), (4, 0.3));
/// // lengths stay in mm: the source is SOD = 400 mm from the axis
/// assert_eq!(scan.geometry.views()[1].distance, scan.description.source_origin_mm);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct MeasuredScan {
    /// The sinogram file's name (for reports).
    pub file: String,
    /// The geometry as the file states it.
    pub description: ScanDescription,
    /// The reconstruction grid (the file's suggestion), pixel size in mm.
    pub grid: ImageGrid,
    /// The scan in tomocal's convention (angles `t + pi`, lengths in mm).
    pub geometry: FanBeam,
    /// The sinogram, view-major (`views x detector pixels`, row-major), dimensionless.
    pub sinogram: Vec<f64>,
}

/// How to shrink a scan for quick runs: keep every `view_step`-th view, average groups of
/// `pixel_bin` neighbouring detector pixels, and use a grid with `grid_bin` times larger pixels
/// (same field of view). `1` leaves that part as it is.
///
/// # Example
/// ```
/// use tomocal::data::{MeasuredScan, Reduction};
/// use tomocal::io::NpyArray;
/// let json = r#"{"source_to_origin_mm": 400, "source_to_detector_mm": 550,
///   "files": {"s.npy": {"views": 2, "detector_pixels": 3, "detector_pixel_size_mm": 0.5,
///     "axis_offset_px": 0, "angles_deg": {"values": [0, 90]},
///     "suggested_grid": {"size": [4, 4], "pixel_size_mm": 0.3}}}}"#;
/// let sino = NpyArray { shape: vec![2, 3], data: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0] };
/// let scan = MeasuredScan::from_json_str(json, "s.npy", sino)?;
/// // the default changes nothing
/// assert_eq!(Reduction::default(), Reduction { view_step: 1, pixel_bin: 1, grid_bin: 1 });
/// assert_eq!(scan.reduced(&Reduction::default())?, scan);
/// // every second view: view 0 stays
/// let r = scan.reduced(&Reduction { view_step: 2, ..Default::default() })?;
/// assert_eq!(r.sinogram, [1.0, 2.0, 3.0]);
/// // 3 pixels cannot be binned in pairs
/// assert!(scan.reduced(&Reduction { pixel_bin: 2, ..Default::default() }).is_err());
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Reduction {
    /// Keep views `0, k, 2k, ...`.
    pub view_step: usize,
    /// Average this many neighbouring detector pixels into one (pixel size times `k`).
    pub pixel_bin: usize,
    /// Divide the grid size by this factor (pixel size times `k`).
    pub grid_bin: usize,
}

impl Default for Reduction {
    fn default() -> Self {
        Self {
            view_step: 1,
            pixel_bin: 1,
            grid_bin: 1,
        }
    }
}

impl Reduction {
    /// The same factor `k` for views, detector pixels and grid (`uniform(2)`: every second view,
    /// pairs of pixels averaged, a grid of half the side with twice the pixel size).
    ///
    /// # Example
    /// ```
    /// use tomocal::data::Reduction;
    /// assert_eq!(Reduction::uniform(2), Reduction { view_step: 2, pixel_bin: 2, grid_bin: 2 });
    /// assert_eq!(Reduction::uniform(1), Reduction::default());
    /// ```
    pub fn uniform(k: usize) -> Self {
        Self {
            view_step: k,
            pixel_bin: k,
            grid_bin: k,
        }
    }
}

impl MeasuredScan {
    /// Loads `dir/file_name` and its entry in `dir/geometry.json`.
    ///
    /// # Errors
    /// [`Error::Io`] when a file cannot be read; everything [`ScanDescription::from_json_str`]
    /// returns (with the JSON file's path); [`Error::Format`] for a sinogram that is not a 2D
    /// array or not a valid `.npy`; [`Error::NonFinite`] for NaN or infinite values;
    /// [`Error::DimensionMismatch`] when its shape disagrees with the description;
    /// [`Error::InvalidGeometry`] when a source lies inside the suggested grid's circumscribed
    /// circle.
    ///
    /// # Example
    /// ```
    /// let err = tomocal::data::MeasuredScan::load("/nonexistent", "s.npy").unwrap_err();
    /// assert!(matches!(err, tomocal::Error::Io { .. }));
    /// ```
    pub fn load(dir: impl AsRef<Path>, file_name: &str) -> Result<Self> {
        let dir = dir.as_ref();
        let json_path = dir.join("geometry.json");
        let label = json_path.display().to_string();
        let json = std::fs::read_to_string(&json_path).map_err(|e| Error::Io {
            path: label.clone(),
            message: e.to_string(),
        })?;
        let description = parse_description(&json, file_name, &label)?;
        let npy_path = dir.join(file_name);
        let sinogram = read_npy(&npy_path)?;
        Self::from_parts(
            description,
            sinogram,
            file_name,
            &npy_path.display().to_string(),
        )
    }

    /// A scan from a `geometry.json` text and the sinogram array of `file_name` (for tests and
    /// for data that does not come from files).
    ///
    /// # Errors
    /// As [`MeasuredScan::load`], without the I/O errors.
    ///
    /// # Example
    /// ```
    /// use tomocal::data::MeasuredScan;
    /// use tomocal::io::NpyArray;
    /// let json = r#"{"source_to_origin_mm": 400, "source_to_detector_mm": 550,
    ///   "files": {"s.npy": {"views": 2, "detector_pixels": 3, "detector_pixel_size_mm": 0.5,
    ///     "axis_offset_px": 0, "angles_deg": {"values": [0, 90]},
    ///     "suggested_grid": {"size": [4, 4], "pixel_size_mm": 0.3}}}}"#;
    /// let sino = NpyArray { shape: vec![2, 3], data: vec![0.0; 6] };
    /// let scan = MeasuredScan::from_json_str(json, "s.npy", sino).unwrap();
    /// // the file's t = 0 is tomocal's theta = pi: the source below the object
    /// assert!((scan.geometry.views()[0].source()[1] + 400.0).abs() < 1e-9);
    /// let bad = NpyArray { shape: vec![3, 2], data: vec![0.0; 6] };
    /// assert!(MeasuredScan::from_json_str(json, "s.npy", bad).is_err());
    /// ```
    pub fn from_json_str(json: &str, file_name: &str, sinogram: NpyArray) -> Result<Self> {
        let description = parse_description(json, file_name, "geometry.json")?;
        Self::from_parts(description, sinogram, file_name, file_name)
    }

    fn from_parts(
        description: ScanDescription,
        sinogram: NpyArray,
        file_name: &str,
        label: &str,
    ) -> Result<Self> {
        if sinogram.shape.len() != 2 {
            return Err(Error::Format {
                path: label.to_string(),
                reason: format!(
                    "expected a 2D sinogram (views, detector pixels), found shape {:?}",
                    sinogram.shape
                ),
            });
        }
        if sinogram.data.len() != sinogram.shape[0] * sinogram.shape[1] {
            return Err(Error::Format {
                path: label.to_string(),
                reason: format!(
                    "shape {:?} needs {} values, found {}",
                    sinogram.shape,
                    sinogram.shape[0] * sinogram.shape[1],
                    sinogram.data.len()
                ),
            });
        }
        if sinogram.shape[0] != description.views() {
            return Err(Error::DimensionMismatch {
                what: "sinogram rows (views) against the angle list",
                expected: description.views(),
                found: sinogram.shape[0],
            });
        }
        if sinogram.shape[1] != description.detector_pixels {
            return Err(Error::DimensionMismatch {
                what: "sinogram columns against detector_pixels",
                expected: description.detector_pixels,
                found: sinogram.shape[1],
            });
        }
        ensure_finite(&format!("sinogram {label}"), &sinogram.data)?;
        let grid = description.grid()?;
        let geometry = description.fan_beam()?;
        geometry.validate_for(&grid)?;
        Ok(Self {
            file: file_name.to_string(),
            description,
            grid,
            geometry,
            sinogram: sinogram.data,
        })
    }

    /// Number of views.
    pub fn n_views(&self) -> usize {
        self.geometry.n_views()
    }

    /// Number of detector pixels.
    pub fn n_pixels(&self) -> usize {
        self.geometry.n_rays()
    }

    /// A smaller scan (see [`Reduction`]). Averaging `k` neighbouring pixels keeps the detector
    /// centred where it was (the averaged pixel sits at the mean of the `k` centres).
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for a zero factor, a `pixel_bin` that does not divide the number
    /// of detector pixels, or a `grid_bin` that does not divide both grid sizes; the errors of
    /// [`MeasuredScan::load`] for a reduced geometry that no longer fits (a source inside the grid).
    ///
    /// # Example
    /// ```
    /// use tomocal::data::{MeasuredScan, Reduction};
    /// use tomocal::io::NpyArray;
    /// let json = r#"{"source_to_origin_mm": 400, "source_to_detector_mm": 550,
    ///   "files": {"s.npy": {"views": 2, "detector_pixels": 4, "detector_pixel_size_mm": 0.5,
    ///     "axis_offset_px": 0, "angles_deg": {"values": [0, 90]},
    ///     "suggested_grid": {"size": [4, 4], "pixel_size_mm": 0.3}}}}"#;
    /// let sino = NpyArray { shape: vec![2, 4], data: vec![1.0, 3.0, 5.0, 7.0, 0.0, 2.0, 4.0, 6.0] };
    /// let scan = MeasuredScan::from_json_str(json, "s.npy", sino).unwrap();
    /// let r = scan.reduced(&Reduction { view_step: 2, pixel_bin: 2, grid_bin: 2 }).unwrap();
    /// assert_eq!(r.sinogram, [2.0, 6.0]); // view 0, pixel pairs averaged
    /// assert_eq!((r.grid.nx(), r.grid.pixel_size()), (2, 0.6));
    /// assert!(scan.reduced(&Reduction { pixel_bin: 3, ..Default::default() }).is_err());
    /// ```
    pub fn reduced(&self, r: &Reduction) -> Result<Self> {
        let bad = |option: &'static str, value: usize, expected: &'static str| {
            Err(Error::InvalidOption {
                option,
                value: value.to_string(),
                expected,
            })
        };
        if r.view_step == 0 {
            return bad("view_step", 0, "at least 1");
        }
        let n = self.n_pixels();
        if r.pixel_bin == 0 || !n.is_multiple_of(r.pixel_bin) {
            return bad(
                "pixel_bin",
                r.pixel_bin,
                "a positive divisor of the number of detector pixels",
            );
        }
        let (rows, cols) = self.description.grid_size;
        if r.grid_bin == 0 || rows % r.grid_bin != 0 || cols % r.grid_bin != 0 {
            return bad(
                "grid_bin",
                r.grid_bin,
                "a positive divisor of both grid sizes",
            );
        }
        let keep: Vec<usize> = (0..self.n_views()).step_by(r.view_step).collect();
        let k = r.pixel_bin;
        let n_new = n / k;
        let mut sinogram = Vec::with_capacity(keep.len() * n_new);
        for &v in &keep {
            let row = &self.sinogram[v * n..(v + 1) * n];
            sinogram.extend(row.chunks(k).map(|c| c.iter().sum::<f64>() / k as f64));
        }
        let d = &self.description;
        let description = ScanDescription {
            source_origin_mm: d.source_origin_mm,
            source_detector_mm: d.source_detector_mm,
            detector_pixels: n_new,
            pixel_size_mm: d.pixel_size_mm * k as f64,
            // the offset in mm is unchanged, in (larger) pixels it shrinks
            axis_offset_px: d.axis_offset_px / k as f64,
            angles_deg: keep.iter().map(|&v| d.angles_deg[v]).collect(),
            grid_size: (rows / r.grid_bin, cols / r.grid_bin),
            grid_pixel_size_mm: d.grid_pixel_size_mm * r.grid_bin as f64,
        };
        let shape = vec![keep.len(), n_new];
        let mut reduced = Self::from_parts(
            description,
            NpyArray {
                shape,
                data: sinogram,
            },
            &self.file,
            &self.file,
        )?;
        // the kept views as this scan has them (moved by `with_offsets`, if it was), not as the
        // file states them
        let views = keep.iter().map(|&v| self.geometry.views()[v]).collect();
        reduced.geometry = reduced.geometry.with_views(views)?;
        Ok(reduced)
    }

    /// The same scan with its stated geometry moved by `offsets` (`[dtheta_0, dR_0, ...]` per
    /// block of `layout`, radians and mm): to apply a calibration's result
    /// ([`crate::bcd::BcdResult::offsets`]), or to simulate a drift.
    ///
    /// # Errors
    /// [`Error::DimensionMismatch`] when `layout` does not fit the scan's views or `offsets`
    /// the layout; [`Error::InvalidGeometry`] for a moved distance that is not positive.
    ///
    /// # Example
    /// ```
    /// use tomocal::data::MeasuredScan;
    /// use tomocal::geometry::ParamLayout;
    /// let scan = MeasuredScan::load("tests/data/htc2022/ta", "sinogram_small.npy")?;
    /// let layout = ParamLayout::blocks(scan.n_views(), 2)?;
    /// let moved = scan.with_offsets(&layout, &[0.0, 5.0, 0.01, 0.0])?;
    /// let (v0, v359) = (moved.geometry.views()[0], moved.geometry.views()[359]);
    /// assert_eq!(v0.distance, scan.geometry.views()[0].distance + 5.0);
    /// assert_eq!(v359.angle, scan.geometry.views()[359].angle + 0.01);
    /// assert!(scan.with_offsets(&layout, &[0.0; 3]).is_err());
    /// // a reduction keeps the moved views (the description stays the file's statement)
    /// let half = moved.reduced(&tomocal::data::Reduction::uniform(2))?;
    /// assert_eq!(half.geometry.views()[0], v0);
    /// assert_eq!(half.description, scan.reduced(&tomocal::data::Reduction::uniform(2))?.description);
    /// # Ok::<(), tomocal::Error>(())
    /// ```
    pub fn with_offsets(&self, layout: &ParamLayout, offsets: &[f64]) -> Result<Self> {
        crate::error::ensure_len("views of the layout", self.n_views(), layout.n_views())?;
        let views = layout.apply(self.geometry.views(), offsets)?;
        Ok(Self {
            geometry: self.geometry.with_views(views)?,
            ..self.clone()
        })
    }
}

/// A deliberate, seeded corruption of a scan's geometry, for testing self-calibration on measured
/// data: per block of views, a source-distance offset of `+-distance_fraction * R` in
/// `distance_blocks` of the blocks and an angle offset drawn from `U(-angle_max, angle_max)` in
/// every block.
///
/// The blocks that get a distance offset are drawn at random; their signs alternate (`+, -, +,
/// ...` in the drawn order), so the offsets average to (nearly) zero. That is deliberate: with a
/// detector rigid with the source, scaling every source distance and the object by one factor
/// gives exactly the same data (all rays keep their directions), so the **mean** distance offset
/// cannot be recovered from the data by any method; a corruption with zero mean measures what can
/// be. The same holds for the mean angle offset of a full-circle scan (a rotation of the object).
///
/// Draw order (one ChaCha8 stream from `seed`): a Fisher-Yates shuffle of the blocks, then one
/// angle offset per block in block order.
///
/// # Example
/// ```
/// use tomocal::data::Corruption;
/// use tomocal::geometry::ParamLayout;
/// let layout = ParamLayout::blocks(360, 12).unwrap();
/// let c = Corruption { distance_fraction: 0.02, distance_blocks: 6, angle_max: 0.5f64.to_radians(), seed: 1 };
/// let p = c.offsets(&layout, 400.0).unwrap();
/// let (da, dr) = layout.split(&p).unwrap();
/// assert_eq!(dr.iter().filter(|d| (d.abs() - 8.0).abs() < 1e-12).count(), 6);
/// assert!(dr.iter().sum::<f64>().abs() < 1e-9);
/// assert!(da.iter().all(|a| a.abs() <= 0.5f64.to_radians()));
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Corruption {
    /// Size of the distance offsets as a fraction of the source distance (0.02 = 2%).
    pub distance_fraction: f64,
    /// How many blocks get a distance offset.
    pub distance_blocks: usize,
    /// Largest angle offset, radians (e.g. half the angular step).
    pub angle_max: f64,
    /// Seed of the draws.
    pub seed: u64,
}

impl Corruption {
    /// The offsets `[dtheta_0, dR_0, dtheta_1, dR_1, ...]` (the layout's flat order) for a scan
    /// whose source distance is `distance`.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for a fraction outside `[0, 1)`, an angle outside `[0, pi]`, a
    /// distance that is not positive and finite, or more distance blocks than the layout has.
    pub fn offsets(&self, layout: &ParamLayout, distance: f64) -> Result<Vec<f64>> {
        let bad = |option: &'static str, value: String, expected: &'static str| {
            Err(Error::InvalidOption {
                option,
                value,
                expected,
            })
        };
        if !(self.distance_fraction >= 0.0 && self.distance_fraction < 1.0) {
            return bad(
                "distance_fraction",
                self.distance_fraction.to_string(),
                "a fraction in [0, 1)",
            );
        }
        if !(self.angle_max >= 0.0 && self.angle_max <= PI) {
            return bad(
                "angle_max",
                self.angle_max.to_string(),
                "an angle in [0, pi] (radians)",
            );
        }
        if !(distance.is_finite() && distance > 0.0) {
            return bad(
                "distance",
                distance.to_string(),
                "a positive finite source distance",
            );
        }
        let nb = layout.n_blocks();
        if self.distance_blocks > nb {
            return bad(
                "distance_blocks",
                format!("{} (of {nb} blocks)", self.distance_blocks),
                "at most the number of blocks",
            );
        }
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let mut order: Vec<usize> = (0..nb).collect();
        for i in (1..nb).rev() {
            let j = rng.random_range(0..=i);
            order.swap(i, j);
        }
        let mut p = vec![0.0; 2 * nb];
        for (c, &k) in order.iter().take(self.distance_blocks).enumerate() {
            let sign = if c % 2 == 0 { 1.0 } else { -1.0 };
            p[2 * k + 1] = sign * self.distance_fraction * distance;
        }
        for k in 0..nb {
            p[2 * k] = if self.angle_max > 0.0 {
                rng.random_range(-self.angle_max..=self.angle_max)
            } else {
                0.0
            };
        }
        Ok(p)
    }
}

/// Reads fields of one JSON object, with errors that name the field's full path.
struct Fields<'a> {
    path: &'a str,
    obj: &'a serde_json::Map<String, Value>,
    prefix: String,
}

fn format_error(path: &str, reason: String) -> Error {
    Error::Format {
        path: path.to_string(),
        reason,
    }
}

impl<'a> Fields<'a> {
    fn new(path: &'a str, value: &'a Value, prefix: &str) -> Result<Self> {
        let obj = value.as_object().ok_or_else(|| {
            format_error(
                path,
                format!(
                    "`{}` is not a JSON object",
                    if prefix.is_empty() {
                        "(top level)"
                    } else {
                        prefix
                    }
                ),
            )
        })?;
        Ok(Self {
            path,
            obj,
            prefix: prefix.to_string(),
        })
    }

    fn name(&self, key: &str) -> String {
        if self.prefix.is_empty() {
            key.to_string()
        } else {
            format!("{}.{key}", self.prefix)
        }
    }

    fn get(&self, key: &str) -> Option<&'a Value> {
        self.obj.get(key).filter(|v| !v.is_null())
    }

    fn require(&self, key: &str) -> Result<&'a Value> {
        self.get(key)
            .ok_or_else(|| format_error(self.path, format!("missing field `{}`", self.name(key))))
    }

    fn object(&self, key: &str) -> Result<Fields<'a>> {
        let name = self.name(key);
        Fields::new(self.path, self.require(key)?, &name)
    }

    fn number_of(&self, key: &str, v: &Value) -> Result<f64> {
        v.as_f64().filter(|x| x.is_finite()).ok_or_else(|| {
            format_error(
                self.path,
                format!("field `{}` = {v} is not a finite number", self.name(key)),
            )
        })
    }

    fn number(&self, key: &str) -> Result<f64> {
        self.number_of(key, self.require(key)?)
    }

    fn opt_number(&self, key: &str) -> Result<Option<f64>> {
        self.get(key).map(|v| self.number_of(key, v)).transpose()
    }

    fn count_of(&self, key: &str, v: &Value) -> Result<usize> {
        v.as_u64()
            .and_then(|u| usize::try_from(u).ok())
            .ok_or_else(|| {
                format_error(
                    self.path,
                    format!(
                        "field `{}` = {v} is not a non-negative integer",
                        self.name(key)
                    ),
                )
            })
    }

    fn count(&self, key: &str) -> Result<usize> {
        self.count_of(key, self.require(key)?)
    }

    fn opt_count(&self, key: &str) -> Result<Option<usize>> {
        self.get(key).map(|v| self.count_of(key, v)).transpose()
    }

    fn array(&self, key: &str, v: &'a Value) -> Result<&'a Vec<Value>> {
        v.as_array().ok_or_else(|| {
            format_error(
                self.path,
                format!("field `{}` is not a JSON array", self.name(key)),
            )
        })
    }

    fn pair(&self, key: &str, v: &'a Value) -> Result<(usize, usize)> {
        let a = self.array(key, v)?;
        if a.len() != 2 {
            return Err(format_error(
                self.path,
                format!(
                    "field `{}` has {} entries, expected 2",
                    self.name(key),
                    a.len()
                ),
            ));
        }
        Ok((self.count_of(key, &a[0])?, self.count_of(key, &a[1])?))
    }

    fn text(&self, key: &str) -> Result<Option<&'a str>> {
        match self.get(key) {
            None => Ok(None),
            Some(v) => v.as_str().map(Some).ok_or_else(|| {
                format_error(
                    self.path,
                    format!("field `{}` is not a string", self.name(key)),
                )
            }),
        }
    }
}

fn positive(path: &str, what: &str, v: f64) -> Result<f64> {
    if v > 0.0 {
        Ok(v)
    } else {
        Err(Error::InvalidGeometry {
            view: None,
            reason: format!("{what} = {v} in `{path}` is not positive"),
        })
    }
}

fn agrees(a: f64, b: f64) -> bool {
    (a - b).abs() <= CONSISTENCY_TOL * a.abs().max(b.abs()).max(1.0)
}

fn squash(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

fn parse_description(json: &str, file_name: &str, path: &str) -> Result<ScanDescription> {
    let root: Value = serde_json::from_str(json)
        .map_err(|e| format_error(path, format!("not valid JSON: {e}")))?;
    let top = Fields::new(path, &root, "")?;

    if top.get("convention").is_some() {
        let conv = top.object("convention")?;
        for (key, expected) in [
            ("source_position", CONVENTION_SOURCE),
            ("detector", CONVENTION_DETECTOR),
            ("detector_pixel_centre", CONVENTION_PIXEL),
        ] {
            if let Some(found) = conv.text(key)? {
                if squash(found) != squash(expected) {
                    return Err(format_error(
                        path,
                        format!(
                            "unsupported convention: `convention.{key}` is \"{found}\", the \
                             loader knows only ASTRA fanflat's \"{expected}\""
                        ),
                    ));
                }
            }
        }
    }

    let sod = positive(
        path,
        "source_to_origin_mm",
        top.number("source_to_origin_mm")?,
    )?;
    let sdd = positive(
        path,
        "source_to_detector_mm",
        top.number("source_to_detector_mm")?,
    )?;
    if let Some(odd) = top.opt_number("origin_to_detector_mm")? {
        if !agrees(odd, sdd - sod) {
            return Err(Error::InvalidGeometry {
                view: None,
                reason: format!(
                    "origin_to_detector_mm = {odd} in `{path}` disagrees with \
                     source_to_detector_mm - source_to_origin_mm = {}",
                    sdd - sod
                ),
            });
        }
    }
    if let Some(m) = top.opt_number("magnification")? {
        if !agrees(m, sdd / sod) {
            return Err(Error::InvalidGeometry {
                view: None,
                reason: format!(
                    "magnification = {m} in `{path}` disagrees with \
                     source_to_detector_mm / source_to_origin_mm = {}",
                    sdd / sod
                ),
            });
        }
    }

    let files = top.object("files")?;
    if files.get(file_name).is_none() {
        let known: Vec<&String> = files.obj.keys().collect();
        return Err(format_error(
            path,
            format!("no entry `files.{file_name}` (the file lists {known:?})"),
        ));
    }
    let entry = files.object(file_name)?;
    let views = entry.count("views")?;
    let n_pixels = entry.count("detector_pixels")?;
    if views == 0 || n_pixels == 0 {
        return Err(Error::InvalidGeometry {
            view: None,
            reason: format!(
                "`files.{file_name}` has {views} views and {n_pixels} detector pixels \
                 (need at least one of each)"
            ),
        });
    }
    if let Some(shape) = entry.get("shape") {
        let (r, c) = entry.pair("shape", shape)?;
        if r != views {
            return Err(Error::DimensionMismatch {
                what: "`shape[0]` against `views`",
                expected: views,
                found: r,
            });
        }
        if c != n_pixels {
            return Err(Error::DimensionMismatch {
                what: "`shape[1]` against `detector_pixels`",
                expected: n_pixels,
                found: c,
            });
        }
    }
    let pixel_size = positive(
        path,
        "detector_pixel_size_mm",
        entry.number("detector_pixel_size_mm")?,
    )?;
    let axis_offset_px = entry.number("axis_offset_px")?;

    let angles = entry.object("angles_deg")?;
    let start = angles.opt_number("start")?;
    let step = angles.opt_number("step")?;
    let count = angles.opt_count("count")?;
    // refuse counts no scan has before building an angle list from them
    for (what, c) in [("views", Some(views)), ("angles_deg.count", count)] {
        if let Some(c) = c.filter(|&c| c > crate::limits::MAX_VIEWS) {
            return Err(Error::InvalidGeometry {
                view: None,
                reason: format!(
                    "`files.{file_name}.{what}` = {c} in `{path}` is above the limit of {} views",
                    crate::limits::MAX_VIEWS
                ),
            });
        }
    }
    let angles_deg: Vec<f64> = match angles.get("values") {
        Some(v) => angles
            .array("values", v)?
            .iter()
            .map(|a| angles.number_of("values", a))
            .collect::<Result<_>>()?,
        None => match (start, step, count) {
            (Some(s), Some(d), Some(c)) => (0..c).map(|i| s + i as f64 * d).collect(),
            _ => {
                return Err(format_error(
                    path,
                    format!(
                        "`files.{file_name}.angles_deg` needs `values`, or all of `start`, \
                         `step` and `count`"
                    ),
                ))
            }
        },
    };
    if let Some(i) = angles_deg.iter().position(|a| !a.is_finite()) {
        return Err(Error::InvalidGeometry {
            view: Some(i),
            reason: format!(
                "angle {} deg of `files.{file_name}.angles_deg` in `{path}` is not finite \
                 (start + i * step overflows)",
                angles_deg[i]
            ),
        });
    }
    if let Some(c) = count {
        if c != angles_deg.len() {
            return Err(Error::DimensionMismatch {
                what: "`angles_deg.values` against `angles_deg.count`",
                expected: c,
                found: angles_deg.len(),
            });
        }
    }
    if angles_deg.len() != views {
        return Err(Error::DimensionMismatch {
            what: "`angles_deg` against `views`",
            expected: views,
            found: angles_deg.len(),
        });
    }
    if let (Some(s), Some(d)) = (start, step) {
        if let Some(i) = angles_deg
            .iter()
            .enumerate()
            .position(|(i, &a)| (a - (s + i as f64 * d)).abs() > 1e-9 * (1.0 + a.abs()))
        {
            return Err(Error::InvalidGeometry {
                view: Some(i),
                reason: format!(
                    "angle {} deg in `files.{file_name}.angles_deg.values` disagrees with \
                     start {s} + {i} * step {d}",
                    angles_deg[i]
                ),
            });
        }
    }

    let grid = entry.object("suggested_grid")?;
    let grid_size = grid.pair("size", grid.require("size")?)?;
    let grid_pixel = positive(
        path,
        "suggested_grid.pixel_size_mm",
        grid.number("pixel_size_mm")?,
    )?;

    let d = ScanDescription {
        source_origin_mm: sod,
        source_detector_mm: sdd,
        detector_pixels: n_pixels,
        pixel_size_mm: pixel_size,
        axis_offset_px,
        angles_deg,
        grid_size,
        grid_pixel_size_mm: grid_pixel,
    };
    // fail here, with the file named, rather than later in the geometry
    d.grid()?;
    d.detector()?;
    Ok(d)
}
