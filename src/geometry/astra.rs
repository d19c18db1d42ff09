//! ASTRA Toolbox fan-beam geometries, both ways: the parametric `fanflat`, `fanflat_vec` rows whose
//! detector axis may run either way, and the JSON form of ASTRA's `proj_geom` / `vol_geom` dicts.
//!
//! ASTRA's `fanflat(w, n, phi, Rs, Rd)` puts the source of the view at angle `phi` at
//! `Rs (sin phi, -cos phi)`, the detector centre at `Rd (-sin phi, cos phi)` and its axis along
//! `w (cos phi, sin phi)` (its `geom_2vec`, checked against ASTRA 2.5 by `tests/astra.rs`). That
//! is tomocal's view with `theta = phi + pi`, `R = Rs`, and a [`Detector::Flat`] of `n` pixels of
//! width `w` at `SDD = Rs + Rd` with offset 0: the same source, the same detector and the same
//! pixel order. Lengths are in the caller's unit (ASTRA's world unit: with ASTRA's default volume
//! window, image pixels).
//!
//! A `fanflat_vec` row whose detector axis `u` points the other way from tomocal's
//! (`(-cos theta, -sin theta)`) describes the same rays with the pixels in reverse order.
//! [`import_vec_views`] accepts such rows: it returns the scan with the axis turned round and
//! [`VecImport::reversed`] set, and [`VecImport::reorder_sinogram`] puts a sinogram measured with
//! the rows into the scan's pixel order.
//!
//! ```
//! use tomocal::geometry::astra::{import_vec_views, FanFlat};
//! // astra.create_proj_geom('fanflat', 1.5, 5, angles, 100, 50)
//! let ff = FanFlat::new(1.5, 5, vec![0.0, 0.3, 1.0], 100.0, 50.0)?;
//! let scan = ff.to_fan_beam()?; // tomocal's convention: theta = phi + pi, SDD = 150
//! assert_eq!(FanFlat::from_fan_beam(&scan)?.det_count, 5);
//! // the same rows with u -> -u: the same rays, pixels in reverse order
//! let flipped: Vec<_> = ff.to_vec_rows()?.into_iter()
//!     .map(|mut r| { r.detector_step = [-r.detector_step[0], -r.detector_step[1]]; r })
//!     .collect();
//! let import = import_vec_views(&flipped, 5)?;
//! assert!(import.reversed);
//! let rays = (import.geometry.rays(1)?, scan.rays(1)?);
//! assert!((rays.0[0].direction[0] - rays.1[0].direction[0]).abs() < 1e-12);
//! # Ok::<(), tomocal::Error>(())
//! ```
//!
//! # The JSON form
//! [`AstraGeometry::from_json_str`] reads ASTRA's Python dicts written as JSON (arrays as lists):
//! a bare `proj_geom`, or an object with `proj_geom` and an optional `vol_geom`:
//!
//! ```json
//! {
//!   "proj_geom": { "type": "fanflat", "DetectorWidth": 1.5, "DetectorCount": 5,
//!                  "ProjectionAngles": [0.0, 0.3, 1.0],
//!                  "DistanceOriginSource": 100.0, "DistanceOriginDetector": 50.0 },
//!   "vol_geom": { "GridRowCount": 8, "GridColCount": 8,
//!                 "option": { "WindowMinX": -4.0, "WindowMaxX": 4.0,
//!                             "WindowMinY": -4.0, "WindowMaxY": 4.0 } }
//! }
//! ```
//!
//! or `"proj_geom": { "type": "fanflat_vec", "DetectorCount": 5, "Vectors": [[srcX, srcY, dX, dY,
//! uX, uY], ...] }`. Without a window the volume is ASTRA's default, `[-cols/2, cols/2] x
//! [-rows/2, rows/2]` (pixel size 1). In Python:
//! `json.dump({"proj_geom": {k: v.tolist() if hasattr(v, "tolist") else v for k, v in
//! proj_geom.items()}, "vol_geom": vol_geom}, f)`.

use super::{Detector, FanBeam, FanFlatVec, ImageGrid, ViewParams};
use crate::error::{Error, Result};
use serde_json::{json, Map, Value};
use std::f64::consts::PI;
use std::path::Path;

/// Relative tolerance (of the source distance) to which views must share one distance and the
/// detector must be centred for a scan to be expressible as a parametric `fanflat`.
const EXPRESSIBLE_TOL: f64 = 1e-9;

fn bad_geometry(view: Option<usize>, reason: String) -> Error {
    Error::InvalidGeometry { view, reason }
}

/// ASTRA's parametric fan-beam geometry: `astra.create_proj_geom('fanflat', det_width,
/// det_count, angles, source_origin, origin_det)`.
///
/// # Example
/// ```
/// use tomocal::geometry::astra::FanFlat;
/// let ff = FanFlat::new(1.5, 5, vec![0.0, 0.3], 100.0, 50.0).unwrap();
/// let scan = ff.to_fan_beam().unwrap();
/// // ASTRA's angle 0 puts the source below the object, at (0, -100)
/// let s = scan.views()[0].source();
/// assert!(s[0].abs() < 1e-12 && (s[1] + 100.0).abs() < 1e-12);
/// let back = FanFlat::from_fan_beam(&scan).unwrap();
/// assert!((back.angles[1] - 0.3).abs() < 1e-15 && back.origin_det == 50.0);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct FanFlat {
    /// Width of one detector pixel (ASTRA's `DetectorWidth`), length.
    pub det_width: f64,
    /// Number of detector pixels (`DetectorCount`).
    pub det_count: usize,
    /// View angles `phi` in radians (`ProjectionAngles`), ASTRA's convention (`phi = 0`: source
    /// on `-y`).
    pub angles: Vec<f64>,
    /// Source to rotation centre (`DistanceOriginSource`), length.
    pub source_origin: f64,
    /// Rotation centre to detector (`DistanceOriginDetector`), length.
    pub origin_det: f64,
}

impl FanFlat {
    /// A checked parametric geometry.
    ///
    /// # Errors
    /// As [`FanFlat::validate`].
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::astra::FanFlat;
    /// assert!(FanFlat::new(1.0, 4, vec![0.0], 10.0, 0.0).is_ok());
    /// let err = FanFlat::new(1.0, 0, vec![0.0], 10.0, 5.0).unwrap_err();
    /// assert!(err.to_string().contains("det_count 0"));
    /// ```
    pub fn new(
        det_width: f64,
        det_count: usize,
        angles: Vec<f64>,
        source_origin: f64,
        origin_det: f64,
    ) -> Result<Self> {
        let ff = Self {
            det_width,
            det_count,
            angles,
            source_origin,
            origin_det,
        };
        ff.validate()?;
        Ok(ff)
    }

    /// Checks the geometry.
    ///
    /// # Errors
    /// [`Error::InvalidGeometry`] for a pixel width that is not positive and finite, no pixels or
    /// more than [`crate::limits::MAX_RAYS`], no angles or more than
    /// [`crate::limits::MAX_VIEWS`], a non-finite angle (naming the view), a source distance that
    /// is not positive and finite, or a negative or non-finite detector distance (a detector
    /// between source and centre needs `fanflat_vec`), and the errors of
    /// [`Detector::validate`] for a fan of pi or wider.
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::astra::FanFlat;
    /// let ff = FanFlat { det_width: 1.0, det_count: 3, angles: vec![0.0, f64::NAN],
    ///                    source_origin: 10.0, origin_det: 5.0 };
    /// assert!(ff.validate().unwrap_err().to_string().contains("at view 1"));
    /// ```
    pub fn validate(&self) -> Result<()> {
        let bad = |reason: String| Err(bad_geometry(None, reason));
        if !(self.det_width.is_finite() && self.det_width > 0.0) {
            return bad(format!(
                "fanflat det_width {} is not positive and finite",
                self.det_width
            ));
        }
        if self.det_count == 0 || self.det_count > crate::limits::MAX_RAYS {
            return bad(format!(
                "fanflat det_count {} (need 1 to {})",
                self.det_count,
                crate::limits::MAX_RAYS
            ));
        }
        if self.angles.is_empty() || self.angles.len() > crate::limits::MAX_VIEWS {
            return bad(format!(
                "fanflat has {} angles (need 1 to {})",
                self.angles.len(),
                crate::limits::MAX_VIEWS
            ));
        }
        if let Some(i) = self.angles.iter().position(|a| !a.is_finite()) {
            return Err(bad_geometry(
                Some(i),
                format!("fanflat angle {} is not finite", self.angles[i]),
            ));
        }
        if !(self.source_origin.is_finite() && self.source_origin > 0.0) {
            return bad(format!(
                "fanflat source_origin {} is not positive and finite",
                self.source_origin
            ));
        }
        if !(self.origin_det.is_finite() && self.origin_det >= 0.0) {
            return bad(format!(
                "fanflat origin_det {} is negative or not finite (a detector between the source \
                 and the centre needs fanflat_vec)",
                self.origin_det
            ));
        }
        self.detector().validate()
    }

    fn detector(&self) -> Detector {
        Detector::Flat {
            n_pixels: self.det_count,
            pixel_width: self.det_width,
            source_detector_distance: self.source_origin + self.origin_det,
            offset: 0.0,
        }
    }

    /// The same scan in tomocal's convention: view `i` at `theta = angles[i] + pi` with
    /// `R = source_origin`, and a centred [`Detector::Flat`] at `SDD = source_origin +
    /// origin_det`. Lengths stay in the caller's unit.
    ///
    /// # Errors
    /// As [`FanFlat::validate`] and [`FanBeam::new`].
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::{astra::FanFlat, Detector};
    /// let scan = FanFlat::new(2.0, 4, vec![0.0], 30.0, 10.0).unwrap().to_fan_beam().unwrap();
    /// assert_eq!(*scan.detector(), Detector::flat(4, 2.0, 40.0).unwrap());
    /// ```
    pub fn to_fan_beam(&self) -> Result<FanBeam> {
        self.validate()?;
        let views = self
            .angles
            .iter()
            .map(|&phi| ViewParams::new(phi + PI, self.source_origin))
            .collect();
        FanBeam::new(views, self.detector())
    }

    /// The parametric form of a tomocal scan, when it has one: a flat detector, every view at
    /// the same source distance and the detector centred (both to `1e-9` relative to the
    /// distance), and the detector at or beyond the rotation centre. Angles become
    /// `phi = theta - pi`.
    ///
    /// # Errors
    /// [`Error::InvalidGeometry`] saying why the scan has no `fanflat` form: an arc detector, a
    /// view whose distance differs from view 0's (named), a detector offset, or a detector
    /// closer to the source than the centre (all of these need `fanflat_vec`:
    /// [`FanBeam::to_vec_views`]).
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::{astra::FanFlat, Detector, FanBeam, ViewParams};
    /// let det = Detector::flat(4, 1.0, 80.0).unwrap();
    /// let uneven = FanBeam::new(vec![ViewParams::new(0.0, 50.0), ViewParams::new(1.0, 51.0)], det).unwrap();
    /// let err = FanFlat::from_fan_beam(&uneven).unwrap_err();
    /// assert!(err.to_string().contains("at view 1"));
    /// ```
    pub fn from_fan_beam(scan: &FanBeam) -> Result<Self> {
        let Detector::Flat {
            n_pixels,
            pixel_width,
            source_detector_distance,
            offset,
        } = *scan.detector()
        else {
            return Err(bad_geometry(
                None,
                "an arc detector has no ASTRA fanflat form".into(),
            ));
        };
        let r = scan.views()[0].distance;
        let tol = EXPRESSIBLE_TOL * r;
        for (i, v) in scan.views().iter().enumerate() {
            if (v.distance - r).abs() > tol {
                return Err(bad_geometry(
                    Some(i),
                    format!(
                        "source distance {} differs from view 0's {r}: a parametric fanflat has \
                         one distance (use fanflat_vec)",
                        v.distance
                    ),
                ));
            }
        }
        if offset.abs() > tol {
            return Err(bad_geometry(
                None,
                format!(
                    "detector offset {offset}: a parametric fanflat is centred (use fanflat_vec)"
                ),
            ));
        }
        let origin_det = source_detector_distance - r;
        if origin_det < -tol {
            return Err(bad_geometry(
                None,
                format!(
                    "detector at {source_detector_distance} from the source lies between the \
                     source and the centre (at {r}): fanflat needs origin_det >= 0 (use \
                     fanflat_vec)"
                ),
            ));
        }
        Self::new(
            pixel_width,
            n_pixels,
            scan.views().iter().map(|v| v.angle - PI).collect(),
            r,
            origin_det.max(0.0),
        )
    }

    /// ASTRA's `geom_2vec` of this geometry: one `fanflat_vec` row per view, computed with
    /// ASTRA's formulas (source `Rs (sin phi, -cos phi)`, detector centre `Rd (-sin phi,
    /// cos phi)`, step `w (cos phi, sin phi)`).
    ///
    /// # Errors
    /// As [`FanFlat::validate`].
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::astra::FanFlat;
    /// let rows = FanFlat::new(1.5, 5, vec![0.0], 100.0, 50.0).unwrap().to_vec_rows().unwrap();
    /// assert_eq!(rows[0].to_array(), [0.0, -100.0, -0.0, 50.0, 1.5, 0.0]);
    /// ```
    pub fn to_vec_rows(&self) -> Result<Vec<FanFlatVec>> {
        self.validate()?;
        Ok(self
            .angles
            .iter()
            .map(|&phi| {
                let (s, c) = phi.sin_cos();
                FanFlatVec {
                    source: [s * self.source_origin, -c * self.source_origin],
                    detector_centre: [-s * self.origin_det, c * self.origin_det],
                    detector_step: [c * self.det_width, s * self.det_width],
                }
            })
            .collect())
    }

    /// The parametric form of `fanflat_vec` rows with `det_count` pixels, when they have one
    /// (see [`import_vec_views`] and [`FanFlat::from_fan_beam`]; angles in `(-pi, pi]`), and
    /// whether their pixel order
    /// runs the other way ([`VecImport::reversed`]; the sinogram then needs
    /// [`VecImport::reorder_sinogram`] to go with the returned geometry).
    ///
    /// # Errors
    /// As [`import_vec_views`] and [`FanFlat::from_fan_beam`].
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::astra::FanFlat;
    /// let ff = FanFlat::new(1.5, 5, vec![0.0, 0.3], 100.0, 50.0).unwrap();
    /// let (back, reversed) = FanFlat::from_vec_rows(&ff.to_vec_rows().unwrap(), 5).unwrap();
    /// assert!(!reversed && (back.angles[1] - 0.3).abs() < 1e-12);
    /// ```
    pub fn from_vec_rows(rows: &[FanFlatVec], det_count: usize) -> Result<(Self, bool)> {
        let import = import_vec_views(rows, det_count)?;
        let mut ff = Self::from_fan_beam(&import.geometry)?;
        // each row's own angle, in (-pi, pi]: source = Rs (sin phi, -cos phi)
        ff.angles = rows
            .iter()
            .map(|r| r.source[0].atan2(-r.source[1]))
            .collect();
        Ok((ff, import.reversed))
    }
}

/// A scan imported from `fanflat_vec` rows ([`import_vec_views`]).
///
/// # Example
/// ```
/// use tomocal::geometry::astra::{import_vec_views, FanFlat};
/// let rows: Vec<_> = FanFlat::new(1.0, 3, vec![0.0], 10.0, 5.0).unwrap().to_vec_rows().unwrap()
///     .into_iter()
///     .map(|mut r| { r.detector_step = [-r.detector_step[0], -r.detector_step[1]]; r })
///     .collect();
/// let import = import_vec_views(&rows, 3).unwrap();
/// assert!(import.reversed);
/// let mut sino = vec![1.0, 2.0, 3.0];
/// import.reorder_sinogram(&mut sino).unwrap();
/// assert_eq!(sino, [3.0, 2.0, 1.0]);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct VecImport {
    /// The scan in tomocal's convention (pixel order along tomocal's detector axis).
    pub geometry: FanBeam,
    /// Whether the rows' detector axis ran the other way: pixel `j` of the rows is pixel
    /// `n - 1 - j` of [`VecImport::geometry`].
    pub reversed: bool,
}

impl VecImport {
    /// Puts a sinogram measured with the imported rows (view-major, `n_views x n_pixels`) into
    /// [`VecImport::geometry`]'s pixel order, in place: each view's pixels reversed when
    /// [`VecImport::reversed`], unchanged otherwise. The same call turns a sinogram of the
    /// geometry back into the rows' order.
    ///
    /// # Errors
    /// [`Error::DimensionMismatch`] unless the length is the geometry's
    /// [`FanBeam::data_len`].
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::astra::{AstraGeometry, VecImport};
    /// let g = AstraGeometry::from_json_str(r#"{"type": "fanflat", "DetectorWidth": 1,
    ///     "DetectorCount": 2, "ProjectionAngles": [0], "DistanceOriginSource": 10,
    ///     "DistanceOriginDetector": 0}"#).unwrap();
    /// let import = g.proj.import().unwrap();
    /// assert!(import.reorder_sinogram(&mut [0.0; 3]).is_err());
    /// ```
    pub fn reorder_sinogram(&self, sinogram: &mut [f64]) -> Result<()> {
        crate::error::ensure_len(
            "sinogram (views x detector pixels)",
            self.geometry.data_len(),
            sinogram.len(),
        )?;
        if self.reversed {
            sinogram
                .chunks_mut(self.geometry.n_rays())
                .for_each(|row| row.reverse());
        }
        Ok(())
    }
}

/// Whether `row`'s detector axis runs opposite to tomocal's axis `(-cos theta, -sin theta)` at
/// the row's own source angle (`None` when the source is at the origin or a value is not finite:
/// [`FanFlatVec::to_params`] then names the problem).
fn runs_backwards(row: &FanFlatVec) -> Option<bool> {
    let [sx, sy] = row.source;
    let d = sx.hypot(sy);
    if !(d.is_finite() && d > 0.0) || row.detector_step.iter().any(|v| !v.is_finite()) {
        return None;
    }
    // tomocal's axis at the source angle: (-cos theta, -sin theta) = (-sy, sx) / d
    let along = (-sy * row.detector_step[0] + sx * row.detector_step[1]) / d;
    Some(along < 0.0)
}

/// A flat-detector scan from ASTRA `fanflat_vec` rows with `n_pixels` pixels, with either
/// detector orientation.
///
/// Rows whose detector axis runs opposite to tomocal's (`u . (-cos theta, -sin theta) < 0`, as
/// after `u -> -u`) are imported with `u` turned round, which reverses the pixel order and
/// leaves the rays as they are; [`VecImport::reversed`] says so. Otherwise this is
/// [`FanBeam::from_vec_views`]: the detector perpendicular to the central ray, one pixel width,
/// distance and offset for all views.
///
/// # Errors
/// [`Error::InvalidGeometry`] for no rows, and naming the view: a row whose axis runs the other
/// way from view 0's, and everything [`FanBeam::from_vec_views`] refuses (a non-finite entry, a
/// tilted detector, a detector that differs from view 0's, ...).
///
/// # Example
/// ```
/// use tomocal::geometry::{astra::import_vec_views, FanFlatVec};
/// // ASTRA's fanflat view at phi = 0 (source below), then the same with u -> -u
/// let row = FanFlatVec::from_array([0.0, -100.0, 0.0, 50.0, 1.5, 0.0]);
/// let flipped = FanFlatVec::from_array([0.0, -100.0, 0.0, 50.0, -1.5, 0.0]);
/// assert!(!import_vec_views(&[row], 5).unwrap().reversed);
/// assert!(import_vec_views(&[flipped], 5).unwrap().reversed);
/// assert!(import_vec_views(&[row, flipped], 5).unwrap_err().to_string().contains("at view 1"));
/// ```
pub fn import_vec_views(rows: &[FanFlatVec], n_pixels: usize) -> Result<VecImport> {
    let Some(first) = rows.first() else {
        return Err(bad_geometry(None, "no fanflat_vec rows given".into()));
    };
    let reversed = runs_backwards(first).unwrap_or(false);
    let mut turned = rows.to_vec();
    for (i, row) in turned.iter_mut().enumerate() {
        if let Some(back) = runs_backwards(row) {
            if back != reversed {
                return Err(bad_geometry(
                    Some(i),
                    format!(
                        "detector axis {:?} runs the other way from view 0's (pixel order must \
                         be the same in every view)",
                        row.detector_step
                    ),
                ));
            }
        }
        if reversed {
            row.detector_step = [-row.detector_step[0], -row.detector_step[1]];
        }
    }
    Ok(VecImport {
        geometry: FanBeam::from_vec_views(&turned, n_pixels)?,
        reversed,
    })
}

/// An ASTRA projection geometry (`proj_geom`) of one of the two fan-beam types.
///
/// # Example
/// ```
/// use tomocal::geometry::astra::{FanFlat, ProjGeom};
/// let g = ProjGeom::FanFlat(FanFlat::new(1.0, 3, vec![0.0], 10.0, 5.0).unwrap());
/// let (a, b) = (g.to_vec().unwrap().import().unwrap(), g.import().unwrap());
/// let (ra, rb) = (a.geometry.to_vec_views().unwrap(), b.geometry.to_vec_views().unwrap());
/// for (x, y) in ra[0].to_array().iter().zip(rb[0].to_array()) {
///     assert!((x - y).abs() < 1e-12); // the same view (angle -pi there, pi here)
/// }
/// ```
#[derive(Debug, Clone, PartialEq)]
pub enum ProjGeom {
    /// `type: "fanflat"`.
    FanFlat(FanFlat),
    /// `type: "fanflat_vec"`.
    FanFlatVec {
        /// `DetectorCount`.
        det_count: usize,
        /// `Vectors`, one row per view.
        vectors: Vec<FanFlatVec>,
    },
}

impl ProjGeom {
    /// Number of detector pixels.
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::astra::ProjGeom;
    /// assert_eq!(ProjGeom::FanFlatVec { det_count: 7, vectors: vec![] }.det_count(), 7);
    /// ```
    pub fn det_count(&self) -> usize {
        match self {
            ProjGeom::FanFlat(f) => f.det_count,
            ProjGeom::FanFlatVec { det_count, .. } => *det_count,
        }
    }

    /// The scan in tomocal's convention ([`FanFlat::to_fan_beam`], never reversed, or
    /// [`import_vec_views`]).
    ///
    /// # Errors
    /// As those two.
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::astra::ProjGeom;
    /// assert!(ProjGeom::FanFlatVec { det_count: 7, vectors: vec![] }.import().is_err());
    /// ```
    pub fn import(&self) -> Result<VecImport> {
        match self {
            ProjGeom::FanFlat(f) => Ok(VecImport {
                geometry: f.to_fan_beam()?,
                reversed: false,
            }),
            ProjGeom::FanFlatVec { det_count, vectors } => import_vec_views(vectors, *det_count),
        }
    }

    /// The `fanflat_vec` form (ASTRA's `geom_2vec`; a vector geometry as it is).
    ///
    /// # Errors
    /// As [`FanFlat::to_vec_rows`].
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::astra::{FanFlat, ProjGeom};
    /// let g = ProjGeom::FanFlat(FanFlat::new(1.0, 3, vec![0.0, 1.0], 10.0, 5.0).unwrap());
    /// assert!(matches!(g.to_vec().unwrap(), ProjGeom::FanFlatVec { det_count: 3, .. }));
    /// ```
    pub fn to_vec(&self) -> Result<ProjGeom> {
        match self {
            ProjGeom::FanFlat(f) => Ok(ProjGeom::FanFlatVec {
                det_count: f.det_count,
                vectors: f.to_vec_rows()?,
            }),
            v @ ProjGeom::FanFlatVec { .. } => Ok(v.clone()),
        }
    }

    /// The parametric form of a tomocal scan when it has one ([`FanFlat::from_fan_beam`]),
    /// otherwise its `fanflat_vec` rows ([`FanBeam::to_vec_views`]).
    ///
    /// # Errors
    /// [`Error::InvalidGeometry`] for an arc detector.
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::{astra::ProjGeom, Detector, FanBeam};
    /// let det = Detector::Flat { n_pixels: 4, pixel_width: 1.0, source_detector_distance: 80.0, offset: 0.5 };
    /// let scan = FanBeam::from_degrees(&[0.0, 90.0], 50.0, det).unwrap();
    /// assert!(matches!(ProjGeom::from_fan_beam(&scan).unwrap(), ProjGeom::FanFlatVec { .. }));
    /// ```
    pub fn from_fan_beam(scan: &FanBeam) -> Result<Self> {
        match FanFlat::from_fan_beam(scan) {
            Ok(f) => Ok(ProjGeom::FanFlat(f)),
            Err(_) => Ok(ProjGeom::FanFlatVec {
                det_count: scan.n_rays(),
                vectors: scan.to_vec_views()?,
            }),
        }
    }

    /// ASTRA's dict as a JSON value (see the module docs).
    fn to_json(&self) -> Value {
        match self {
            ProjGeom::FanFlat(f) => json!({
                "type": "fanflat",
                "DetectorWidth": f.det_width,
                "DetectorCount": f.det_count,
                "ProjectionAngles": f.angles,
                "DistanceOriginSource": f.source_origin,
                "DistanceOriginDetector": f.origin_det,
            }),
            ProjGeom::FanFlatVec { det_count, vectors } => json!({
                "type": "fanflat_vec",
                "DetectorCount": det_count,
                "Vectors": vectors.iter().map(|r| r.to_array().to_vec()).collect::<Vec<_>>(),
            }),
        }
    }

    fn parse(v: &Value, label: &str) -> Result<Self> {
        let fmt = |reason: String| Error::Format {
            path: label.to_string(),
            reason,
        };
        let obj = v
            .as_object()
            .ok_or_else(|| fmt("proj_geom is not a JSON object".into()))?;
        let num = |key: &str| -> Result<f64> {
            obj.get(key)
                .and_then(Value::as_f64)
                .ok_or_else(|| fmt(format!("proj_geom.{key} is missing or not a number")))
        };
        let det_count = {
            let v = obj
                .get("DetectorCount")
                .ok_or_else(|| fmt("proj_geom.DetectorCount is missing".into()))?;
            let n = v.as_u64().or_else(|| {
                v.as_f64()
                    .filter(|x| *x >= 0.0 && x.fract() == 0.0 && *x < 2f64.powi(53))
                    .map(|x| x as u64)
            });
            let n = n.ok_or_else(|| {
                fmt(format!(
                    "proj_geom.DetectorCount {v} is not a non-negative integer"
                ))
            })?;
            usize::try_from(n).map_err(|_| fmt(format!("proj_geom.DetectorCount {n} too large")))?
        };
        let kind = obj
            .get("type")
            .and_then(Value::as_str)
            .ok_or_else(|| fmt("proj_geom.type is missing or not a string".into()))?;
        let numbers = |key: &str, v: &Value| -> Result<Vec<f64>> {
            v.as_array()
                .ok_or_else(|| fmt(format!("{key} is not a list")))?
                .iter()
                .enumerate()
                .map(|(i, x)| {
                    x.as_f64()
                        .ok_or_else(|| fmt(format!("{key}[{i}] = {x} is not a number")))
                })
                .collect()
        };
        match kind {
            "fanflat" => {
                let angles = numbers(
                    "proj_geom.ProjectionAngles",
                    obj.get("ProjectionAngles")
                        .ok_or_else(|| fmt("proj_geom.ProjectionAngles is missing".into()))?,
                )?;
                Ok(ProjGeom::FanFlat(FanFlat::new(
                    num("DetectorWidth")?,
                    det_count,
                    angles,
                    num("DistanceOriginSource")?,
                    num("DistanceOriginDetector")?,
                )?))
            }
            "fanflat_vec" => {
                let rows = obj
                    .get("Vectors")
                    .and_then(Value::as_array)
                    .ok_or_else(|| fmt("proj_geom.Vectors is missing or not a list".into()))?;
                let vectors = rows
                    .iter()
                    .enumerate()
                    .map(|(i, r)| {
                        let key = format!("proj_geom.Vectors[{i}]");
                        let v = numbers(&key, r)?;
                        let a: [f64; 6] = v.as_slice().try_into().map_err(|_| {
                            fmt(format!("{key} has {} numbers, expected 6", v.len()))
                        })?;
                        Ok(FanFlatVec::from_array(a))
                    })
                    .collect::<Result<Vec<_>>>()?;
                Ok(ProjGeom::FanFlatVec { det_count, vectors })
            }
            other => Err(fmt(format!(
                "proj_geom.type \"{other}\" is not a 2D fan-beam geometry (expected \"fanflat\" \
                 or \"fanflat_vec\")"
            ))),
        }
    }
}

/// An ASTRA fan-beam geometry as JSON: the projection geometry and, when given, the volume (see
/// the module docs for the shape).
///
/// # Example
/// ```
/// use tomocal::geometry::astra::AstraGeometry;
/// let g = AstraGeometry::from_json_str(r#"{
///   "proj_geom": {"type": "fanflat", "DetectorWidth": 1.5, "DetectorCount": 5,
///                 "ProjectionAngles": [0.0, 0.3], "DistanceOriginSource": 100.0,
///                 "DistanceOriginDetector": 50.0},
///   "vol_geom": {"GridRowCount": 8, "GridColCount": 8}}"#).unwrap();
/// assert_eq!(g.grid.unwrap().nx(), 8);
/// let again = AstraGeometry::from_json_str(&g.to_json_string()).unwrap();
/// assert_eq!(again, g);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct AstraGeometry {
    /// The projection geometry.
    pub proj: ProjGeom,
    /// The volume (`vol_geom`), when given.
    pub grid: Option<ImageGrid>,
}

impl AstraGeometry {
    /// Parses a bare `proj_geom`, or an object with `proj_geom` and an optional `vol_geom`.
    ///
    /// # Errors
    /// [`Error::Format`] for text that is not JSON, a missing or mistyped field, a type other
    /// than `fanflat` / `fanflat_vec`, a vector row without 6 numbers, or a volume window that
    /// is not centred on the origin or has non-square pixels (tomocal's grids are centred and
    /// square-pixelled); the errors of [`FanFlat::validate`] and [`ImageGrid::new`].
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::astra::AstraGeometry;
    /// let err = AstraGeometry::from_json_str(r#"{"type": "parallel"}"#).unwrap_err();
    /// assert!(err.to_string().contains("DetectorCount"));
    /// let err = AstraGeometry::from_json_str(r#"{"type": "fanflat", "DetectorCount": 2,
    ///     "DetectorWidth": -1, "ProjectionAngles": [0], "DistanceOriginSource": 10,
    ///     "DistanceOriginDetector": 0}"#).unwrap_err();
    /// assert!(err.to_string().contains("det_width -1"));
    /// ```
    pub fn from_json_str(text: &str) -> Result<Self> {
        Self::parse(text, "ASTRA geometry JSON")
    }

    /// Reads a JSON file ([`AstraGeometry::from_json_str`]); errors name the path.
    ///
    /// # Errors
    /// [`Error::Io`] when the file cannot be read; as [`AstraGeometry::from_json_str`].
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::astra::AstraGeometry;
    /// assert!(matches!(AstraGeometry::load("/nonexistent.json"), Err(tomocal::Error::Io { .. })));
    /// ```
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let label = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| Error::Io {
            path: label.clone(),
            message: e.to_string(),
        })?;
        Self::parse(&text, &label)
    }

    fn parse(text: &str, label: &str) -> Result<Self> {
        let fmt = |reason: String| Error::Format {
            path: label.to_string(),
            reason,
        };
        let v: Value = serde_json::from_str(text).map_err(|e| fmt(format!("not JSON: {e}")))?;
        let (proj, vol) = match v.get("proj_geom") {
            Some(p) => (p, v.get("vol_geom")),
            None => (&v, None),
        };
        let proj = ProjGeom::parse(proj, label)?;
        let grid = vol.map(|v| parse_vol_geom(v, label)).transpose()?;
        Ok(Self { proj, grid })
    }

    /// The JSON text (`proj_geom`, and `vol_geom` with its window when there is a grid), which
    /// [`AstraGeometry::from_json_str`] and ASTRA's Python dicts read back.
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::{astra::{AstraGeometry, FanFlat, ProjGeom}, ImageGrid};
    /// let g = AstraGeometry {
    ///     proj: ProjGeom::FanFlat(FanFlat::new(1.0, 3, vec![0.0], 10.0, 5.0).unwrap()),
    ///     grid: Some(ImageGrid::new(4, 2, 0.5).unwrap()),
    /// };
    /// let text = g.to_json_string();
    /// assert!(text.contains("\"WindowMaxX\": 1.0") && text.contains("\"GridRowCount\": 2"));
    /// ```
    pub fn to_json_string(&self) -> String {
        let mut out = Map::new();
        out.insert("proj_geom".into(), self.proj.to_json());
        if let Some(g) = &self.grid {
            let (hx, hy) = (g.width() / 2.0, g.height() / 2.0);
            out.insert(
                "vol_geom".into(),
                json!({
                    "GridRowCount": g.ny(),
                    "GridColCount": g.nx(),
                    "option": {
                        "WindowMinX": -hx, "WindowMaxX": hx,
                        "WindowMinY": -hy, "WindowMaxY": hy,
                    }
                }),
            );
        }
        serde_json::to_string_pretty(&Value::Object(out)).expect("JSON values serialize")
    }
}

/// ASTRA's `vol_geom` dict: `GridRowCount`, `GridColCount`, and an optional window (in `option`,
/// as ASTRA's Python writes it, or at the top level).
fn parse_vol_geom(v: &Value, label: &str) -> Result<ImageGrid> {
    let fmt = |reason: String| Error::Format {
        path: label.to_string(),
        reason,
    };
    let count = |key: &str| -> Result<usize> {
        v.get(key)
            .and_then(Value::as_u64)
            .and_then(|n| usize::try_from(n).ok())
            .ok_or_else(|| fmt(format!("vol_geom.{key} is missing or not a count")))
    };
    let (rows, cols) = (count("GridRowCount")?, count("GridColCount")?);
    let window_key = |key: &str| -> Result<Option<f64>> {
        let x = v
            .get("option")
            .and_then(|o| o.get(key))
            .or_else(|| v.get(key));
        match x {
            None => Ok(None),
            Some(x) => x
                .as_f64()
                .map(Some)
                .ok_or_else(|| fmt(format!("vol_geom {key} = {x} is not a number"))),
        }
    };
    let keys = ["WindowMinX", "WindowMaxX", "WindowMinY", "WindowMaxY"];
    let w: Vec<Option<f64>> = keys.iter().map(|k| window_key(k)).collect::<Result<_>>()?;
    let pixel_size =
        match (w[0], w[1], w[2], w[3]) {
            (None, None, None, None) => 1.0,
            (Some(x0), Some(x1), Some(y0), Some(y1)) => {
                let (hx, hy) = ((x1 - x0) / cols as f64, (y1 - y0) / rows as f64);
                let scale = hx.abs().max(hy.abs());
                if !(hx.is_finite() && hy.is_finite() && hx > 0.0 && hy > 0.0)
                    || (hx - hy).abs() > 1e-9 * scale
                {
                    return Err(fmt(format!(
                        "vol_geom window [{x0}, {x1}] x [{y0}, {y1}] over {cols} x {rows} pixels \
                     does not give square pixels of positive size"
                    )));
                }
                if (x0 + x1).abs() > 1e-9 * scale * cols as f64
                    || (y0 + y1).abs() > 1e-9 * scale * rows as f64
                {
                    return Err(fmt(format!(
                        "vol_geom window [{x0}, {x1}] x [{y0}, {y1}] is not centred on the origin \
                     (tomocal's grids are)"
                    )));
                }
                hx
            }
            _ => return Err(fmt(
                "vol_geom window needs all four of WindowMinX, WindowMaxX, WindowMinY, WindowMaxY"
                    .into(),
            )),
        };
    ImageGrid::new(cols, rows, pixel_size)
}
