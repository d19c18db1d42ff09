//! Fan-beam geometry: the image grid, per-view source parameters, the two detector models, ASTRA's
//! vector form, and the layout of the geometry unknowns.
//!
//! All conventions (units, signs, orderings) are collected in `docs/conventions.md`. In short:
//! lengths are in the caller's unit (pixels when the pixel size is 1), angles in radians, the source
//! of view `i` sits at `R_i (-sin theta_i, cos theta_i)` (theta = 0 puts it on +y, angles grow
//! counter-clockwise), and the central ray passes through the origin.
//!
//! # Example
//! ```
//! use tomocal::geometry::{Detector, FanBeam, ImageGrid, ParamLayout};
//! let grid = ImageGrid::square(16)?;
//! // four views at 2 image widths, an arc detector of 23 rays
//! let angles = [0.0, 90.0, 180.0, 270.0];
//! let scan = FanBeam::from_degrees(&angles, 32.0, Detector::arc(23, 0.64)?)?;
//! scan.validate_for(&grid)?;
//! assert_eq!(scan.data_len(), 4 * 23);
//! // one angle and one distance offset per view, applied to the nominal views
//! let layout = ParamLayout::per_view(4)?;
//! let p = layout.to_flat(&[0.0, 0.01, 0.0, 0.0], &[0.0, 0.0, 0.0, -1.0])?;
//! let moved = scan.with_views(layout.apply(scan.views(), &p)?)?;
//! assert_eq!(moved.views()[1].angle, scan.views()[1].angle + 0.01);
//! assert_eq!(moved.views()[3].distance, 31.0);
//! // a source inside the image's circle (radius 8 sqrt 2) is refused
//! let near = FanBeam::from_degrees(&[0.0], 11.0, Detector::arc(23, 0.64)?)?;
//! assert!(near.validate_for(&grid).is_err());
//! # Ok::<(), tomocal::Error>(())
//! ```

use crate::error::{Error, Result};
use std::f64::consts::{FRAC_PI_2, PI};

pub mod astra;
mod vec_scan;
pub use astra::{import_vec_views, AstraGeometry, FanFlat, ProjGeom, VecImport};
pub use vec_scan::VecScan;
pub(crate) use vec_scan::{pixel_coordinate, row_ray, row_segment};

/// An `nx x ny` grid of square pixels of side `pixel_size`, centred at the origin.
///
/// Image vectors are row-major: index `row * nx + col`, row 0 at the top (largest y), column 0 at
/// the left (smallest x). Pixel `(row, col)` is centred at
/// `x = (col + 1/2 - nx/2) h`, `y = (ny/2 - row - 1/2) h`.
///
/// # Example
/// ```
/// use tomocal::geometry::ImageGrid;
/// let g = ImageGrid::square(4).unwrap();
/// assert_eq!(g.len(), 16);
/// assert_eq!(g.pixel_centre(0, 0), (-1.5, 1.5));
/// assert!((g.circumradius() - 8f64.sqrt()).abs() < 1e-15);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageGrid {
    nx: usize,
    ny: usize,
    pixel_size: f64,
}

impl ImageGrid {
    /// A grid of `nx` columns and `ny` rows of pixels of side `pixel_size`.
    ///
    /// # Errors
    /// [`Error::InvalidGeometry`] for a zero size, a side above [`crate::limits::MAX_GRID_SIDE`],
    /// a pixel size that is not a positive normal number, or a grid whose width, height or
    /// circumradius overflows.
    pub fn new(nx: usize, ny: usize, pixel_size: f64) -> Result<Self> {
        let bad = |reason: String| Err(Error::InvalidGeometry { view: None, reason });
        if nx == 0 || ny == 0 {
            return bad(format!("image grid {nx} x {ny} has no pixels"));
        }
        let max = crate::limits::MAX_GRID_SIDE;
        if nx > max || ny > max {
            return bad(format!(
                "image grid {nx} x {ny} has a side above the limit of {max} pixels"
            ));
        }
        if !(pixel_size.is_normal() && pixel_size > 0.0) {
            return bad(format!(
                "pixel size {pixel_size} is not a positive normal number"
            ));
        }
        let grid = Self { nx, ny, pixel_size };
        if !grid.circumradius().is_finite() {
            return bad(format!(
                "image grid {nx} x {ny} of pixel size {pixel_size} is too large to measure \
                 (its circumradius overflows)"
            ));
        }
        Ok(grid)
    }

    /// An `n x n` grid of unit pixels.
    ///
    /// # Errors
    /// As [`ImageGrid::new`].
    pub fn square(n: usize) -> Result<Self> {
        Self::new(n, n, 1.0)
    }

    /// Number of columns.
    pub fn nx(&self) -> usize {
        self.nx
    }

    /// Number of rows.
    pub fn ny(&self) -> usize {
        self.ny
    }

    /// Side of a pixel.
    pub fn pixel_size(&self) -> f64 {
        self.pixel_size
    }

    /// Number of pixels (at most `MAX_GRID_SIDE^2 = 2^48`, so it cannot overflow).
    pub fn len(&self) -> usize {
        self.nx * self.ny
    }

    /// Never true: a grid always has pixels.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Width `nx * pixel_size`.
    pub fn width(&self) -> f64 {
        self.nx as f64 * self.pixel_size
    }

    /// Height `ny * pixel_size`.
    pub fn height(&self) -> f64 {
        self.ny as f64 * self.pixel_size
    }

    /// Radius of the circle through the image's corners.
    pub fn circumradius(&self) -> f64 {
        0.5 * self.width().hypot(self.height())
    }

    /// Centre `(x, y)` of pixel `(row, col)`.
    pub fn pixel_centre(&self, row: usize, col: usize) -> (f64, f64) {
        let h = self.pixel_size;
        (
            (col as f64 + 0.5 - self.nx as f64 / 2.0) * h,
            (self.ny as f64 / 2.0 - row as f64 - 0.5) * h,
        )
    }
}

/// The geometry unknowns of one view: source angle `theta` (radians) and source-to-centre
/// distance `R` (length).
///
/// # Example
/// ```
/// use tomocal::geometry::ViewParams;
/// let v = ViewParams::from_degrees(90.0, 10.0);
/// assert!((v.angle - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
/// // the source sits on -x, 10 from the centre; the central ray points back along +x
/// assert_eq!(v.source(), [-10.0, 0.0]);
/// assert_eq!(v.central_direction(), [1.0, 0.0]);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewParams {
    /// Source angle in radians; theta = 0 puts the source on +y, angles grow counter-clockwise.
    pub angle: f64,
    /// Distance from the source to the rotation centre (the origin), in length units.
    pub distance: f64,
}

impl ViewParams {
    /// A view from an angle in radians and a distance.
    pub fn new(angle: f64, distance: f64) -> Self {
        Self { angle, distance }
    }

    /// A view from an angle in degrees and a distance.
    pub fn from_degrees(angle_deg: f64, distance: f64) -> Self {
        Self::new(angle_deg.to_radians(), distance)
    }

    /// `(sin theta, cos theta)`, with components below `1e-15` in magnitude set to zero, so
    /// that a view at a multiple of 90 degrees (`sin(fl(pi)) = 1.2e-16`) sits exactly on an
    /// axis: its source, its central ray and its axis-parallel rays then follow the half-open
    /// pixel rule exactly, at 180 degrees as at 0.
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::ViewParams;
    /// assert_eq!(ViewParams::from_degrees(180.0, 1.0).sin_cos(), (0.0, -1.0));
    /// assert_eq!(ViewParams::from_degrees(270.0, 1.0).sin_cos(), (-1.0, 0.0));
    /// ```
    pub fn sin_cos(&self) -> (f64, f64) {
        let (s, c) = self.angle.sin_cos();
        (snap(s), snap(c))
    }

    /// The source position `R (-sin theta, cos theta)` (with [`ViewParams::sin_cos`]).
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::ViewParams;
    /// let s = ViewParams::from_degrees(90.0, 2.0).source();
    /// assert_eq!(s, [-2.0, 0.0]);
    /// ```
    pub fn source(&self) -> [f64; 2] {
        let (s, c) = self.sin_cos();
        [-self.distance * s, self.distance * c]
    }

    /// Unit direction of the central ray, from the source towards the origin: `(sin theta, -cos theta)`.
    pub fn central_direction(&self) -> [f64; 2] {
        let (s, c) = self.sin_cos();
        [s, -c]
    }
}

/// Where the fan angle of an [`Detector::Arc`] comes from when a test problem builds it.
///
/// # Example
/// ```
/// use tomocal::geometry::{Detector, FanAngle};
/// use tomocal::problem::{DetectorChoice, TestProblemOptions};
/// let small = |fan_angle| TestProblemOptions {
///     n: 8, angles_deg: vec![0.0, 90.0, 180.0, 270.0], n_blocks: 1,
///     detector: DetectorChoice::Arc { n_rays: None, fan_angle },
///     ..Default::default()
/// };
/// let fan = |f| match *small(f).build().unwrap().nominal.detector() {
///     Detector::Arc { fan_angle, .. } => fan_angle,
///     _ => unreachable!(),
/// };
/// // R = 2 image widths: 2 atan(1/3), about 36.87 degrees
/// assert!((fan(FanAngle::FromNominal) - 2.0 * (1.0f64 / 3.0).atan()).abs() < 1e-15);
/// assert_eq!(fan(FanAngle::Fixed(0.5)), 0.5);
/// // the paper's quirk uses the largest true distance, so it differs a little
/// assert_ne!(fan(FanAngle::FromTrueMax), fan(FanAngle::FromNominal));
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FanAngle {
    /// `2 atan(1 / (2 R - 1))` from the nominal distance `R` in image widths (the default): the
    /// outer rays of a nominal view pass through the near corners of the image.
    FromNominal,
    /// The paper code's quirk: the same formula from the largest **true** distance, which leaks a
    /// little of the truth into the model.
    FromTrueMax,
    /// An explicit fan angle in radians.
    Fixed(f64),
}

/// A detector model. Both models define a fan of rays that is rigid with the source: perturbing a
/// view's distance moves the source (and the whole fan) along the line through the origin.
///
/// # Example
/// ```
/// use tomocal::geometry::{Detector, FanBeam};
/// let arc = Detector::arc(3, 0.5)?;
/// let flat = Detector::flat(3, 1.0, 20.0)?;
/// assert_eq!((arc.n_rays(), flat.n_rays()), (3, 3));
/// // the arc's outer rays are +-0.25 rad from the central ray
/// let view = FanBeam::from_degrees(&[0.0], 10.0, arc)?;
/// let d = view.rays(0)?[0].direction; // the central ray points along -y
/// assert!((d[0].atan2(-d[1]).abs() - 0.25).abs() < 1e-12);
/// // the flat detector's outer pixels are 1 to the side at 20 from the source
/// let d = FanBeam::from_degrees(&[0.0], 10.0, flat)?.rays(0)?[2].direction;
/// assert!((d[0] / d[1] - 1.0 / 20.0).abs() < 1e-12);
/// // a fan of pi or wider is refused
/// assert!(Detector::arc(3, 3.2).is_err());
/// assert!(Detector::flat(3, 1.0, -20.0).is_err());
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Detector {
    /// The paper's curved detector (AIR Tools `fancurvedtomo`): `n_rays` rays from the source at
    /// equal angular steps over `fan_angle` radians, centred on the central ray. Ray `j` is the
    /// central direction turned counter-clockwise by `omega_j = -fan/2 + j fan/(n_rays - 1)`
    /// (`omega = 0` for a single ray).
    Arc {
        /// Number of rays per view.
        n_rays: usize,
        /// Full fan angle in radians, in (0, pi).
        fan_angle: f64,
    },
    /// A flat detector (ASTRA `fanflat`): `n_pixels` pixels of width `pixel_width` on the line
    /// perpendicular to the central ray at `source_detector_distance` from the source; each ray
    /// runs from the source through a pixel centre. Pixel `j` sits at
    /// `(j - (n - 1)/2) w + offset` along the detector axis `u = (-cos theta, -sin theta)`, which
    /// is ASTRA's: the origin-to-source direction turned +90 degrees.
    Flat {
        /// Number of detector pixels.
        n_pixels: usize,
        /// Width of one detector pixel (length).
        pixel_width: f64,
        /// Distance from the source to the detector line (length), positive.
        source_detector_distance: f64,
        /// Shift of the detector along its axis (length); 0 centres it on the central ray.
        offset: f64,
    },
}

impl Detector {
    /// An arc detector with `n_rays` rays over `fan_angle` radians.
    ///
    /// # Errors
    /// As [`Detector::validate`].
    pub fn arc(n_rays: usize, fan_angle: f64) -> Result<Self> {
        let d = Detector::Arc { n_rays, fan_angle };
        d.validate()?;
        Ok(d)
    }

    /// A centred flat detector.
    ///
    /// # Errors
    /// As [`Detector::validate`].
    pub fn flat(n_pixels: usize, pixel_width: f64, source_detector_distance: f64) -> Result<Self> {
        let d = Detector::Flat {
            n_pixels,
            pixel_width,
            source_detector_distance,
            offset: 0.0,
        };
        d.validate()?;
        Ok(d)
    }

    /// Number of rays (detector pixels) per view.
    pub fn n_rays(&self) -> usize {
        match *self {
            Detector::Arc { n_rays, .. } => n_rays,
            Detector::Flat { n_pixels, .. } => n_pixels,
        }
    }

    /// Checks the detector on its own.
    ///
    /// # Errors
    /// [`Error::InvalidGeometry`] for zero rays or more than [`crate::limits::MAX_RAYS`], a fan
    /// angle outside (0, pi), a non-positive or non-finite pixel width, a source-detector distance
    /// that is not positive (the detector would be on the wrong side of the source), a
    /// non-finite offset, or a flat detector whose fan is pi or wider (its outer pixels so far
    /// along the detector that their rays are parallel to it in floating point).
    pub fn validate(&self) -> Result<()> {
        let bad = |reason: String| Err(Error::InvalidGeometry { view: None, reason });
        let max = crate::limits::MAX_RAYS;
        if self.n_rays() > max {
            return bad(format!(
                "detector has {} rays, above the limit of {max}",
                self.n_rays()
            ));
        }
        match *self {
            Detector::Arc { n_rays, fan_angle } => {
                if n_rays == 0 {
                    return bad("arc detector has 0 rays (need at least 1)".into());
                }
                if !(fan_angle.is_finite() && fan_angle > 0.0 && fan_angle < PI) {
                    return bad(format!("fan angle {fan_angle} rad is not in (0, pi)"));
                }
            }
            Detector::Flat {
                n_pixels,
                pixel_width,
                source_detector_distance,
                offset,
            } => {
                if n_pixels == 0 {
                    return bad("flat detector has 0 pixels (need at least 1)".into());
                }
                if !(pixel_width.is_finite() && pixel_width > 0.0) {
                    return bad(format!(
                        "detector pixel width {pixel_width} is not positive"
                    ));
                }
                if !(source_detector_distance.is_finite() && source_detector_distance > 0.0) {
                    return bad(format!(
                        "source-detector distance {source_detector_distance} puts the detector \
                         on the wrong side of the source (need > 0)"
                    ));
                }
                if !offset.is_finite() {
                    return bad(format!("detector offset {offset} is not finite"));
                }
                // the outer pixel centres, along the detector, relative to the central ray
                let half = (n_pixels as f64 - 1.0) / 2.0 * pixel_width;
                let (lo, hi) = (offset - half, offset + half);
                let fan =
                    (hi / source_detector_distance).atan() - (lo / source_detector_distance).atan();
                let edge = FRAC_PI_2 - 1e-9;
                let outer = (lo / source_detector_distance)
                    .atan()
                    .abs()
                    .max((hi / source_detector_distance).atan().abs());
                // the rays are (pixel - source) normalized: that length must be finite too
                let reach = lo.abs().max(hi.abs()).hypot(source_detector_distance);
                if !reach.is_finite() {
                    return bad(format!(
                        "flat detector of {n_pixels} pixels of width {pixel_width} (offset \
                         {offset}) at {source_detector_distance} from the source reaches beyond \
                         the largest float"
                    ));
                }
                if !(fan.is_finite() && fan < PI && outer < edge) {
                    return bad(format!(
                        "flat detector of {n_pixels} pixels of width {pixel_width} (offset \
                         {offset}) at {source_detector_distance} from the source has rays at \
                         up to {} rad from the central ray: need less than pi/2",
                        outer
                    ));
                }
            }
        }
        Ok(())
    }

    /// Ray directions of a view at angle 0 (source on +y), in detector order.
    ///
    /// Rotating these by theta gives the directions of a view at angle theta: the fan is rigid.
    pub(crate) fn reference_directions(&self) -> Vec<[f64; 2]> {
        match *self {
            Detector::Arc { n_rays, fan_angle } => (0..n_rays)
                .map(|j| {
                    let omega = if n_rays == 1 {
                        0.0
                    } else {
                        -fan_angle / 2.0 + j as f64 * fan_angle / (n_rays - 1) as f64
                    };
                    // Central direction at theta = 0 is (0, -1), i.e. at angle -pi/2.
                    let (s, c) = (omega - PI / 2.0).sin_cos();
                    [c, s]
                })
                .collect(),
            Detector::Flat {
                n_pixels,
                pixel_width,
                source_detector_distance,
                offset,
            } => (0..n_pixels)
                .map(|j| {
                    // At theta = 0: central direction (0, -1), detector axis u = (-1, 0).
                    let t = pixel_coordinate(j, n_pixels) * pixel_width + offset;
                    // scaled first, so that subnormal widths and distances normalize exactly
                    let s = t.abs().max(source_detector_distance);
                    let v = [-t / s, -source_detector_distance / s];
                    let n = v[0].hypot(v[1]);
                    [v[0] / n, v[1] / n]
                })
                .collect(),
        }
    }
}

/// A ray: a point on it (the source) and a unit direction. Rays are full lines: the measurement is
/// the line integral across the whole image.
///
/// # Example
/// ```
/// use tomocal::geometry::{Detector, FanBeam};
/// let scan = FanBeam::from_degrees(&[0.0], 10.0, Detector::arc(5, 0.4)?)?;
/// let rays = scan.rays(0)?;
/// // every ray of a view starts at its source and has unit length
/// assert!(rays.iter().all(|r| r.origin == [0.0, 10.0]));
/// assert!(rays.iter().all(|r| (r.direction[0].hypot(r.direction[1]) - 1.0).abs() < 1e-15));
/// // the middle ray is the central one, towards the origin
/// assert_eq!(rays[2].direction, [0.0, -1.0]);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    /// The source point.
    pub origin: [f64; 2],
    /// Unit direction.
    pub direction: [f64; 2],
}

/// `a`, or zero when `|a| < 1e-15` (rounding noise of a value that is zero in exact arithmetic).
#[inline]
fn snap(a: f64) -> f64 {
    if a.abs() < 1e-15 {
        0.0
    } else {
        a
    }
}

/// Rotates `v` counter-clockwise by the angle with the given sine and cosine, and snaps
/// components below `1e-15` to zero so axis-parallel rays are exactly axis-parallel (their tie
/// rule is then the documented one, not rounding noise). The source is snapped the same way
/// ([`ViewParams::sin_cos`]), so an axis-parallel ray through the origin is exactly on the axis.
#[inline]
pub(crate) fn rotate_snap(v: [f64; 2], sin: f64, cos: f64) -> [f64; 2] {
    [snap(cos * v[0] - sin * v[1]), snap(sin * v[0] + cos * v[1])]
}

/// A fan-beam scan: a detector model and one [`ViewParams`] per view, in acquisition order.
///
/// # Example
/// ```
/// use tomocal::geometry::{Detector, FanBeam, ImageGrid};
/// let grid = ImageGrid::square(64).unwrap();
/// let scan = FanBeam::from_degrees(&[0.0, 90.0], 128.0, Detector::arc(91, 0.6435).unwrap()).unwrap();
/// scan.validate_for(&grid).unwrap();
/// let rays = scan.rays(1).unwrap();
/// // view 1 (90 degrees) has its source on -x; its middle ray points along +x
/// assert!((rays[45].origin[0] + 128.0).abs() < 1e-12);
/// assert!((rays[45].direction[0] - 1.0).abs() < 1e-15);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct FanBeam {
    detector: Detector,
    views: Vec<ViewParams>,
}

impl FanBeam {
    /// A scan from per-view parameters (angles in radians).
    ///
    /// # Errors
    /// [`Error::InvalidGeometry`] for no views or more than [`crate::limits::MAX_VIEWS`], a
    /// non-finite angle or distance, a non-positive distance, or an invalid detector.
    pub fn new(views: Vec<ViewParams>, detector: Detector) -> Result<Self> {
        detector.validate()?;
        if views.is_empty() || views.len() > crate::limits::MAX_VIEWS {
            return Err(Error::InvalidGeometry {
                view: None,
                reason: format!(
                    "scan has {} views (need 1 to {})",
                    views.len(),
                    crate::limits::MAX_VIEWS
                ),
            });
        }
        for (i, v) in views.iter().enumerate() {
            if !v.angle.is_finite() {
                return Err(Error::InvalidGeometry {
                    view: Some(i),
                    reason: format!("source angle {} is not finite", v.angle),
                });
            }
            if !(v.distance.is_finite() && v.distance > 0.0) {
                return Err(Error::InvalidGeometry {
                    view: Some(i),
                    reason: format!("source distance {} is not positive and finite", v.distance),
                });
            }
        }
        Ok(Self { detector, views })
    }

    /// A circular scan: angles in degrees, one common source distance.
    ///
    /// # Errors
    /// As [`FanBeam::new`].
    pub fn from_degrees(angles_deg: &[f64], distance: f64, detector: Detector) -> Result<Self> {
        let views = angles_deg
            .iter()
            .map(|&a| ViewParams::from_degrees(a, distance))
            .collect();
        Self::new(views, detector)
    }

    /// The detector model.
    pub fn detector(&self) -> &Detector {
        &self.detector
    }

    /// The per-view parameters.
    pub fn views(&self) -> &[ViewParams] {
        &self.views
    }

    /// Number of views.
    pub fn n_views(&self) -> usize {
        self.views.len()
    }

    /// Rays per view.
    pub fn n_rays(&self) -> usize {
        self.detector.n_rays()
    }

    /// Sinogram length `n_views * n_rays` (view-major: view `i`, ray `j` at `i * n_rays + j`).
    /// At most `MAX_VIEWS * MAX_RAYS = 2^48`, so it cannot overflow.
    pub fn data_len(&self) -> usize {
        self.n_views() * self.n_rays()
    }

    /// Source angles in degrees.
    pub fn angles_deg(&self) -> Vec<f64> {
        self.views.iter().map(|v| v.angle.to_degrees()).collect()
    }

    /// The same detector with other views.
    ///
    /// # Errors
    /// As [`FanBeam::new`].
    pub fn with_views(&self, views: Vec<ViewParams>) -> Result<Self> {
        Self::new(views, self.detector)
    }

    /// Checks that every source lies strictly outside the circle through the image's corners
    /// (so every ray's source is outside the image and rays are well defined), and at most
    /// [`crate::limits::MAX_DISTANCE_RATIO`] of its radii away.
    ///
    /// # Errors
    /// [`Error::InvalidGeometry`] naming the first offending view.
    pub fn validate_for(&self, grid: &ImageGrid) -> Result<()> {
        let r = grid.circumradius();
        for (i, v) in self.views.iter().enumerate() {
            check_source_outside(i, v.distance, r)?;
        }
        Ok(())
    }

    /// The rays of view `view`, in detector order.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] when `view >= n_views()`.
    pub fn rays(&self, view: usize) -> Result<Vec<Ray>> {
        let v = self.views.get(view).ok_or_else(|| Error::InvalidOption {
            option: "view",
            value: format!("{view} (of {} views)", self.views.len()),
            expected: "a view index below the number of views",
        })?;
        Ok(view_rays(v, &self.detector.reference_directions()))
    }

    /// The view in ASTRA's `fanflat_vec` form (flat detector only).
    ///
    /// # Errors
    /// [`Error::InvalidGeometry`] for an arc detector, which has no flat vector form (list its rays
    /// with [`FanBeam::rays`] instead).
    pub fn to_vec_views(&self) -> Result<Vec<FanFlatVec>> {
        match self.detector {
            Detector::Flat { .. } => self
                .views
                .iter()
                .map(|v| FanFlatVec::from_params(v, &self.detector))
                .collect(),
            Detector::Arc { .. } => Err(Error::InvalidGeometry {
                view: None,
                reason: "an arc detector has no fanflat_vec form; use rays()".into(),
            }),
        }
    }

    /// A flat-detector scan from ASTRA `fanflat_vec` rows, with `n_pixels` detector pixels.
    ///
    /// Every row must describe a view of this crate's model: the detector is perpendicular to the
    /// line from the source through the origin, and all views share one pixel width,
    /// source-detector distance and offset (to `1e-9` relative to the source distance). Rows
    /// whose detector axis runs the other way (ASTRA rows after `u -> -u`) are refused here;
    /// [`astra::import_vec_views`] imports them by reversing the pixel order.
    ///
    /// # Errors
    /// [`Error::InvalidGeometry`] naming the first view that does not fit the model.
    pub fn from_vec_views(rows: &[FanFlatVec], n_pixels: usize) -> Result<Self> {
        let mut views = Vec::with_capacity(rows.len());
        let mut detector: Option<Detector> = None;
        for (i, row) in rows.iter().enumerate() {
            let (params, det) = row.to_params(n_pixels).map_err(|e| match e {
                Error::InvalidGeometry { reason, .. } => Error::InvalidGeometry {
                    view: Some(i),
                    reason,
                },
                other => other,
            })?;
            match detector {
                None => detector = Some(det),
                Some(d0) => {
                    if !detectors_match(&d0, &det, params.distance) {
                        return Err(Error::InvalidGeometry {
                            view: Some(i),
                            reason: format!("detector {det:?} differs from view 0's {d0:?}"),
                        });
                    }
                }
            }
            views.push(params);
        }
        let detector = detector.ok_or_else(|| Error::InvalidGeometry {
            view: None,
            reason: "no vector rows given".into(),
        })?;
        Self::new(views, detector)
    }
}

fn detectors_match(a: &Detector, b: &Detector, scale: f64) -> bool {
    match (a, b) {
        (
            Detector::Flat {
                n_pixels: n1,
                pixel_width: w1,
                source_detector_distance: d1,
                offset: o1,
            },
            Detector::Flat {
                n_pixels: n2,
                pixel_width: w2,
                source_detector_distance: d2,
                offset: o2,
            },
        ) => {
            let tol = 1e-9 * scale;
            n1 == n2 && (w1 - w2).abs() <= tol && (d1 - d2).abs() <= tol && (o1 - o2).abs() <= tol
        }
        _ => false,
    }
}

/// The source must lie strictly outside the image's circumscribed circle and at most
/// [`crate::limits::MAX_DISTANCE_RATIO`] radii away; a NaN distance fails.
pub(crate) fn check_source_outside(view: usize, distance: f64, circumradius: f64) -> Result<()> {
    // (written so that a NaN distance fails)
    if distance.is_nan() || distance <= circumradius {
        return Err(Error::InvalidGeometry {
            view: Some(view),
            reason: format!(
                "source distance {distance} is not outside the image's circumscribed circle \
                 of radius {circumradius}"
            ),
        });
    }
    let far = crate::limits::MAX_DISTANCE_RATIO * circumradius;
    if distance > far {
        return Err(Error::InvalidGeometry {
            view: Some(view),
            reason: format!(
                "source distance {distance} is more than {} circumradii ({far}) from the \
                 centre",
                crate::limits::MAX_DISTANCE_RATIO
            ),
        });
    }
    Ok(())
}

/// Rays of one view from the reference (theta = 0) directions.
pub(crate) fn view_rays(view: &ViewParams, reference: &[[f64; 2]]) -> Vec<Ray> {
    let (s, c) = view.sin_cos();
    let origin = view.source();
    reference
        .iter()
        .map(|&d| Ray {
            origin,
            direction: rotate_snap(d, s, c),
        })
        .collect()
}

/// One view in ASTRA's `fanflat_vec` form: six numbers, all in world (length) units.
///
/// The centre of detector pixel `j` is `detector_centre + (j - (n - 1)/2) * detector_step`.
/// ASTRA's own `fanflat` angle `phi` corresponds to our `theta = phi + pi` (its phi = 0 puts the
/// source on -y, ours on +y); see `docs/conventions.md`.
///
/// # Example
/// ```
/// use tomocal::geometry::{Detector, FanFlatVec, ViewParams};
/// let det = Detector::flat(4, 1.5, 300.0).unwrap();
/// let v = FanFlatVec::from_params(&ViewParams::from_degrees(0.0, 100.0), &det).unwrap();
/// assert!((v.source[1] - 100.0).abs() < 1e-12);           // source on +y
/// assert!((v.detector_centre[1] + 200.0).abs() < 1e-12);  // detector 300 below it
/// assert!((v.detector_step[0] + 1.5).abs() < 1e-12);      // u = (-1, 0) * 1.5
/// let (p, d) = v.to_params(4).unwrap();
/// assert!((p.distance - 100.0).abs() < 1e-12 && p.angle.abs() < 1e-15);
/// assert_eq!(d.n_rays(), 4);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FanFlatVec {
    /// Source position `(srcX, srcY)`.
    pub source: [f64; 2],
    /// Centre of the detector `(dX, dY)`.
    pub detector_centre: [f64; 2],
    /// Vector from detector pixel `j` to pixel `j + 1` `(uX, uY)`.
    pub detector_step: [f64; 2],
}

impl FanFlatVec {
    /// ASTRA's row order `[srcX, srcY, dX, dY, uX, uY]`.
    pub fn to_array(&self) -> [f64; 6] {
        [
            self.source[0],
            self.source[1],
            self.detector_centre[0],
            self.detector_centre[1],
            self.detector_step[0],
            self.detector_step[1],
        ]
    }

    /// From ASTRA's row order `[srcX, srcY, dX, dY, uX, uY]`.
    pub fn from_array(a: [f64; 6]) -> Self {
        Self {
            source: [a[0], a[1]],
            detector_centre: [a[2], a[3]],
            detector_step: [a[4], a[5]],
        }
    }

    /// The vector form of a view with a flat detector.
    ///
    /// # Errors
    /// [`Error::InvalidGeometry`] for an arc detector (it has no flat vector form) or a view
    /// whose angle or distance is not finite.
    pub fn from_params(view: &ViewParams, detector: &Detector) -> Result<Self> {
        let Detector::Flat {
            n_pixels: _,
            pixel_width,
            source_detector_distance,
            offset,
        } = *detector
        else {
            return Err(Error::InvalidGeometry {
                view: None,
                reason: "an arc detector has no fanflat_vec form; use rays()".into(),
            });
        };
        if !(view.angle.is_finite() && view.distance.is_finite()) {
            return Err(Error::InvalidGeometry {
                view: None,
                reason: format!(
                    "view angle {} or distance {} is not finite",
                    view.angle, view.distance
                ),
            });
        }
        let (s, c) = view.sin_cos();
        let source = view.source();
        let central = [s, -c];
        let axis = [-c, -s];
        Ok(Self {
            source,
            detector_centre: [
                source[0] + source_detector_distance * central[0] + offset * axis[0],
                source[1] + source_detector_distance * central[1] + offset * axis[1],
            ],
            detector_step: [pixel_width * axis[0], pixel_width * axis[1]],
        })
    }

    /// The view parameters and flat detector this row describes.
    ///
    /// # Errors
    /// [`Error::InvalidGeometry`] when a value is not finite, the source is at the origin, the
    /// detector step is zero, the detector is tilted (by more than 1e-9 rad), its axis points the
    /// other way round than ours (turn it around by reversing the pixel order), or the detector
    /// lies behind the source. A detector centre off the central ray becomes the `offset`.
    pub fn to_params(&self, n_pixels: usize) -> Result<(ViewParams, Detector)> {
        let bad = |reason: String| Err(Error::InvalidGeometry { view: None, reason });
        if self.to_array().iter().any(|v| !v.is_finite()) {
            return bad(format!(
                "non-finite entry in fanflat_vec row {:?}",
                self.to_array()
            ));
        }
        let [sx, sy] = self.source;
        let distance = sx.hypot(sy);
        let w = self.detector_step[0].hypot(self.detector_step[1]);
        if distance == 0.0 || w == 0.0 {
            return bad(format!(
                "source distance {distance} or detector pixel width {w} is zero"
            ));
        }
        let angle = (-sx).atan2(sy);
        let (s, c) = angle.sin_cos();
        let central = [s, -c];
        let axis = [-c, -s];
        let u = [self.detector_step[0] / w, self.detector_step[1] / w];
        // u must equal our axis: |u x axis| ~ 0 (no tilt) and u . axis > 0 (same orientation).
        let cross = u[0] * axis[1] - u[1] * axis[0];
        let along = u[0] * axis[0] + u[1] * axis[1];
        if cross.abs() > 1e-9 {
            return bad(format!(
                "detector is tilted by {} rad against the central ray's normal",
                cross.asin()
            ));
        }
        if along < 0.0 {
            return bad(
                "detector axis runs opposite to (-cos theta, -sin theta); reverse the pixel order \
                 (geometry::astra::import_vec_views does)"
                    .into(),
            );
        }
        let rel = [self.detector_centre[0] - sx, self.detector_centre[1] - sy];
        let sdd = rel[0] * central[0] + rel[1] * central[1];
        let offset = rel[0] * axis[0] + rel[1] * axis[1];
        let det = Detector::Flat {
            n_pixels,
            pixel_width: w,
            source_detector_distance: sdd,
            offset,
        };
        det.validate()?;
        Ok((ViewParams { angle, distance }, det))
    }
}

/// How the flat geometry-offset vector `p` maps to views.
///
/// The unknowns are an angle offset `delta_theta` (radians) and a distance offset `delta_R`
/// (length) per **block** of consecutive views (the paper's `Rvar`: 4 blocks of 45 views), or per
/// view when the block size is 1. The flat vector is interleaved block by block:
/// `p = [dtheta_0, dR_0, dtheta_1, dR_1, ...]`, so block `k`'s parameters are `p[2k..2k+2]`.
///
/// # Example
/// ```
/// use tomocal::geometry::{ParamLayout, ViewParams};
/// let layout = ParamLayout::blocks(8, 4).unwrap(); // 4 blocks of 2 views
/// assert_eq!(layout.n_params(), 8);
/// assert_eq!(layout.block_of(5), 2);
/// let nominal = vec![ViewParams::new(0.0, 10.0); 8];
/// let mut p = vec![0.0; 8];
/// p[4] = 0.1; // angle offset of block 2
/// p[5] = -1.0; // distance offset of block 2
/// let views = layout.apply(&nominal, &p).unwrap();
/// assert_eq!(views[4], ViewParams::new(0.1, 9.0));
/// assert_eq!(views[3], ViewParams::new(0.0, 10.0));
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ParamLayout {
    n_views: usize,
    n_blocks: usize,
}

impl ParamLayout {
    /// `n_blocks` contiguous blocks of equal size.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] when `n_blocks` is zero or does not divide `n_views`.
    pub fn blocks(n_views: usize, n_blocks: usize) -> Result<Self> {
        if n_blocks == 0 || n_views == 0 || !n_views.is_multiple_of(n_blocks) {
            return Err(Error::InvalidOption {
                option: "n_blocks",
                value: format!("{n_blocks} (for {n_views} views)"),
                expected: "a positive divisor of the number of views",
            });
        }
        Ok(Self { n_views, n_blocks })
    }

    /// One block per view.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] when `n_views` is zero.
    pub fn per_view(n_views: usize) -> Result<Self> {
        Self::blocks(n_views, n_views)
    }

    /// Number of views.
    pub fn n_views(&self) -> usize {
        self.n_views
    }

    /// Number of blocks.
    pub fn n_blocks(&self) -> usize {
        self.n_blocks
    }

    /// Views per block.
    pub fn block_size(&self) -> usize {
        self.n_views / self.n_blocks
    }

    /// Length of the flat parameter vector (2 per block).
    pub fn n_params(&self) -> usize {
        2 * self.n_blocks
    }

    /// The block that view `view` belongs to.
    pub fn block_of(&self, view: usize) -> usize {
        view / self.block_size()
    }

    /// The views of block `block`.
    pub fn views_of(&self, block: usize) -> std::ops::Range<usize> {
        let b = self.block_size();
        block * b..(block + 1) * b
    }

    /// Views with the offsets `p` added to `nominal`.
    ///
    /// # Errors
    /// [`Error::DimensionMismatch`] for wrong lengths, [`Error::NonFinite`] for a non-finite offset.
    pub fn apply(&self, nominal: &[ViewParams], p: &[f64]) -> Result<Vec<ViewParams>> {
        crate::error::ensure_len("nominal views", self.n_views, nominal.len())?;
        crate::error::ensure_len("offsets p", self.n_params(), p.len())?;
        crate::error::ensure_finite("offsets p", p)?;
        Ok(nominal
            .iter()
            .enumerate()
            .map(|(i, v)| {
                let k = self.block_of(i);
                ViewParams {
                    angle: v.angle + p[2 * k],
                    distance: v.distance + p[2 * k + 1],
                }
            })
            .collect())
    }

    /// The flat vector from per-block `(angle offset, distance offset)` pairs.
    pub fn to_flat(&self, angle_offsets: &[f64], distance_offsets: &[f64]) -> Result<Vec<f64>> {
        crate::error::ensure_len("angle offsets", self.n_blocks, angle_offsets.len())?;
        crate::error::ensure_len("distance offsets", self.n_blocks, distance_offsets.len())?;
        Ok(angle_offsets
            .iter()
            .zip(distance_offsets)
            .flat_map(|(&a, &d)| [a, d])
            .collect())
    }

    /// Splits the flat vector into (angle offsets, distance offsets), one per block.
    pub fn split(&self, p: &[f64]) -> Result<(Vec<f64>, Vec<f64>)> {
        crate::error::ensure_len("offsets p", self.n_params(), p.len())?;
        Ok((
            p.iter().step_by(2).copied().collect(),
            p.iter().skip(1).step_by(2).copied().collect(),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arc_reference_directions_span_the_fan() {
        let fan = 0.5;
        let d = Detector::arc(5, fan).unwrap().reference_directions();
        // middle ray points down (-y) at theta = 0
        assert!(d[2][0].abs() < 1e-15 && (d[2][1] + 1.0).abs() < 1e-15);
        // last ray turned counter-clockwise by fan/2: from (0,-1) towards +x
        assert!((d[4][0] - (fan / 2.0).sin()).abs() < 1e-15);
        assert!((d[4][1] + (fan / 2.0).cos()).abs() < 1e-15);
    }

    #[test]
    fn flat_rays_hit_pixel_centres() {
        let det = Detector::Flat {
            n_pixels: 3,
            pixel_width: 2.0,
            source_detector_distance: 10.0,
            offset: 0.5,
        };
        let view = ViewParams::from_degrees(30.0, 6.0);
        let v = FanFlatVec::from_params(&view, &det).unwrap();
        let rays = view_rays(&view, &det.reference_directions());
        for (j, ray) in rays.iter().enumerate() {
            let q = [
                v.detector_centre[0] + (j as f64 - 1.0) * v.detector_step[0],
                v.detector_centre[1] + (j as f64 - 1.0) * v.detector_step[1],
            ];
            let to = [q[0] - ray.origin[0], q[1] - ray.origin[1]];
            let cross = to[0] * ray.direction[1] - to[1] * ray.direction[0];
            assert!(cross.abs() < 1e-12, "ray {j} misses its pixel: {cross}");
        }
    }
}
