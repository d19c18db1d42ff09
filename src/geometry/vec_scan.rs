//! Flat-detector scans in ASTRA's vector form: any source point and detector line per view.

use super::{check_source_outside, FanBeam, FanFlatVec, ImageGrid, Ray};
use crate::error::{Error, Result};

/// A flat-detector scan given view by view in ASTRA's `fanflat_vec` form: per view a source
/// point, a detector centre and a detector step, all in world units.
///
/// This is the form every geometry model reduces to ([`crate::model`]): a shifted or tilted
/// detector, a wrong source-detector distance or a moving object all give rows that
/// [`FanBeam`] cannot express. Ray `j` of view `i` is the full line from the source through the
/// centre of detector pixel `j`, `detector_centre + (j - (n - 1)/2) detector_step`, directed from
/// the source; the sinogram is view-major as for [`FanBeam`].
///
/// # Example
/// ```
/// use tomocal::geometry::{Detector, FanBeam, FanFlatVec, VecScan};
/// let scan = FanBeam::from_degrees(&[0.0, 90.0], 50.0, Detector::flat(5, 1.0, 80.0).unwrap()).unwrap();
/// let vec = VecScan::from_fan_beam(&scan).unwrap();
/// assert_eq!((vec.n_views(), vec.n_pixels(), vec.data_len()), (2, 5, 10));
/// // view 0: source on +y, detector 80 below it, pixel 2 (the middle one) straight below
/// let ray = vec.view_rays(0)[2];
/// assert!((ray.origin[1] - 50.0).abs() < 1e-12 && (ray.direction[1] + 1.0).abs() < 1e-15);
/// // a row whose source lies on its own detector line has no rays
/// let bad = FanFlatVec { source: [0.0, 5.0], detector_centre: [1.0, 5.0], detector_step: [1.0, 0.0] };
/// assert!(VecScan::new(vec![bad], 5).is_err());
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct VecScan {
    rows: Vec<FanFlatVec>,
    n_pixels: usize,
}

impl VecScan {
    /// A scan from one row per view and the number of detector pixels.
    ///
    /// # Errors
    /// [`Error::InvalidGeometry`] for no rows or more than [`crate::limits::MAX_VIEWS`], zero or
    /// more than [`crate::limits::MAX_RAYS`] pixels, and, naming the view, a non-finite entry, a
    /// zero detector step, or a source on (or within `1e-9` relative of) its detector line.
    pub fn new(rows: Vec<FanFlatVec>, n_pixels: usize) -> Result<Self> {
        let bad = |view, reason: String| Err(Error::InvalidGeometry { view, reason });
        if rows.is_empty() || rows.len() > crate::limits::MAX_VIEWS {
            return bad(
                None,
                format!(
                    "scan has {} views (need 1 to {})",
                    rows.len(),
                    crate::limits::MAX_VIEWS
                ),
            );
        }
        if n_pixels == 0 || n_pixels > crate::limits::MAX_RAYS {
            return bad(
                None,
                format!(
                    "detector has {n_pixels} pixels (need 1 to {})",
                    crate::limits::MAX_RAYS
                ),
            );
        }
        for (i, row) in rows.iter().enumerate() {
            check_row(row, n_pixels).map_err(|reason| Error::InvalidGeometry {
                view: Some(i),
                reason,
            })?;
        }
        Ok(Self { rows, n_pixels })
    }

    /// The vector form of a flat-detector [`FanBeam`].
    ///
    /// # Errors
    /// [`Error::InvalidGeometry`] for an arc detector.
    pub fn from_fan_beam(scan: &FanBeam) -> Result<Self> {
        Self::new(scan.to_vec_views()?, scan.n_rays())
    }

    /// The same detector size with other rows (one per view).
    ///
    /// # Errors
    /// As [`VecScan::new`].
    pub fn with_rows(&self, rows: Vec<FanFlatVec>) -> Result<Self> {
        Self::new(rows, self.n_pixels)
    }

    /// The rows, one per view.
    pub fn rows(&self) -> &[FanFlatVec] {
        &self.rows
    }

    /// Number of views.
    pub fn n_views(&self) -> usize {
        self.rows.len()
    }

    /// Detector pixels (rays) per view.
    pub fn n_pixels(&self) -> usize {
        self.n_pixels
    }

    /// Sinogram length `n_views * n_pixels`.
    pub fn data_len(&self) -> usize {
        self.rows.len() * self.n_pixels
    }

    /// Checks every source against `grid` as [`FanBeam::validate_for`] does: strictly outside the
    /// circle through the image's corners, and not absurdly far.
    ///
    /// # Errors
    /// [`Error::InvalidGeometry`] naming the first offending view.
    pub fn validate_for(&self, grid: &ImageGrid) -> Result<()> {
        let r = grid.circumradius();
        for (i, row) in self.rows.iter().enumerate() {
            check_source_outside(i, row.source[0].hypot(row.source[1]), r)?;
        }
        Ok(())
    }

    /// The rays of view `view`, in detector order.
    ///
    /// # Panics
    /// If `view >= n_views()`.
    pub fn view_rays(&self, view: usize) -> Vec<Ray> {
        let row = &self.rows[view];
        (0..self.n_pixels)
            .map(|j| row_ray(row, pixel_coordinate(j, self.n_pixels)))
            .collect()
    }

    /// The same scan as a [`FanBeam`], when every row is one that [`FanBeam`] can express
    /// (an untilted detector, one detector for all views; see [`FanBeam::from_vec_views`]).
    ///
    /// # Errors
    /// As [`FanBeam::from_vec_views`].
    pub fn to_fan_beam(&self) -> Result<FanBeam> {
        FanBeam::from_vec_views(&self.rows, self.n_pixels)
    }
}

/// Position of detector pixel `j` along the detector, in steps from its centre.
#[inline]
pub(crate) fn pixel_coordinate(j: usize, n_pixels: usize) -> f64 {
    j as f64 - (n_pixels as f64 - 1.0) / 2.0
}

/// The ray from the row's source through the detector point `c` steps from its centre.
#[inline]
pub(crate) fn row_ray(row: &FanFlatVec, c: f64) -> Ray {
    row_segment(row, c).0
}

/// [`row_ray`] and the distance from the source to that detector point.
#[inline]
pub(crate) fn row_segment(row: &FanFlatVec, c: f64) -> (Ray, f64) {
    let d = [
        row.detector_centre[0] + c * row.detector_step[0] - row.source[0],
        row.detector_centre[1] + c * row.detector_step[1] - row.source[1],
    ];
    let n = d[0].hypot(d[1]);
    let ray = Ray {
        origin: row.source,
        direction: [d[0] / n, d[1] / n],
    };
    (ray, n)
}

/// `Err(reason)` for a row without well-defined rays.
fn check_row(row: &FanFlatVec, n_pixels: usize) -> std::result::Result<(), String> {
    let a = row.to_array();
    if a.iter().any(|v| !v.is_finite()) {
        return Err(format!("non-finite entry in fanflat_vec row {a:?}"));
    }
    let w = row.detector_step[0].hypot(row.detector_step[1]);
    if w == 0.0 {
        return Err("detector step is zero".into());
    }
    let rel = [
        row.detector_centre[0] - row.source[0],
        row.detector_centre[1] - row.source[1],
    ];
    // distance of the source from the detector line, against the detector's extent
    let off_line = (rel[0] * row.detector_step[1] - rel[1] * row.detector_step[0]).abs() / w;
    let extent = rel[0].hypot(rel[1]) + w * n_pixels as f64;
    if off_line.is_nan() || off_line <= 1e-9 * extent {
        return Err(format!(
            "source {:?} lies on its detector line (distance {off_line})",
            row.source
        ));
    }
    if !extent.is_finite() {
        return Err(format!(
            "detector of row {a:?} reaches beyond the largest float"
        ));
    }
    Ok(())
}
