use super::{for_each_view, ViewProjector};
use crate::error::Result;
use crate::geometry::{FanBeam, ImageGrid, ViewParams};
use crate::linop::{check_len, LinearOperator};
use faer::Par;

/// The fan-beam system matrix `A(p)`, applied without storing it.
///
/// Forward projection runs in parallel over views (each output entry is one sequential ray sum);
/// the adjoint runs over strips of the image that threads own, each pixel receiving its pieces
/// in one fixed order (steep rays by view and ray, then the flat ones), so both results are
/// bit-identical for [`Par::Seq`] and any [`Par::Rayon`].
///
/// # Example
/// ```
/// use tomocal::geometry::{Detector, FanBeam, ImageGrid};
/// use tomocal::projector::MatrixFreeProjector;
/// use tomocal::{LinearOperator, Par};
/// let grid = ImageGrid::square(16).unwrap();
/// let scan = FanBeam::from_degrees(&[0.0, 45.0, 90.0], 40.0, Detector::arc(23, 0.5).unwrap()).unwrap();
/// let a = MatrixFreeProjector::new(grid, scan).unwrap();
/// assert_eq!((a.nrows(), a.ncols()), (69, 256));
/// let x = vec![1.0; 256];
/// let mut y = vec![0.0; 69];
/// a.apply(&x, &mut y, Par::rayon(0));
/// assert!((y[11] - 16.0).abs() < 1e-12); // central ray of view 0: chord 16
/// ```
#[derive(Debug, Clone)]
pub struct MatrixFreeProjector {
    kernel: ViewProjector,
    scan: FanBeam,
}

impl MatrixFreeProjector {
    /// A projector for `scan` on `grid`.
    ///
    /// # Errors
    /// [`crate::Error::InvalidGeometry`] if a source is not outside the image's circumscribed circle.
    pub fn new(grid: ImageGrid, scan: FanBeam) -> Result<Self> {
        scan.validate_for(&grid)?;
        Ok(Self {
            kernel: ViewProjector::new(grid, *scan.detector())?,
            scan,
        })
    }

    /// The same projector with `kernel` (see [`super::Kernel`]).
    pub fn with_kernel(mut self, kernel: super::Kernel) -> Self {
        self.kernel = self.kernel.with_kernel(kernel);
        self
    }

    /// The scan (views and detector).
    pub fn scan(&self) -> &FanBeam {
        &self.scan
    }

    /// The image grid.
    pub fn grid(&self) -> &ImageGrid {
        self.kernel.grid()
    }

    /// The single-view projector on the same grid and detector.
    pub fn view_projector(&self) -> &ViewProjector {
        &self.kernel
    }

    /// Replaces the views (new geometry, same detector); costs nothing but validation.
    ///
    /// # Errors
    /// [`crate::Error::DimensionMismatch`] if the number of views changes, and the errors of
    /// [`FanBeam::new`] and [`FanBeam::validate_for`].
    pub fn set_views(&mut self, views: Vec<ViewParams>) -> Result<()> {
        crate::error::ensure_len("views", self.scan.n_views(), views.len())?;
        let scan = self.scan.with_views(views)?;
        scan.validate_for(self.kernel.grid())?;
        self.scan = scan;
        Ok(())
    }

    /// `out = A(view) x` for one view with any parameters (see [`ViewProjector::forward_view`]).
    ///
    /// # Errors
    /// As [`ViewProjector::forward_view`].
    ///
    /// # Panics
    /// On wrong lengths of `x` or `out`.
    #[track_caller]
    pub fn forward_view(&self, view: &ViewParams, x: &[f64], out: &mut [f64]) -> Result<()> {
        self.kernel.forward_view(view, x, out)
    }
}

impl LinearOperator for MatrixFreeProjector {
    fn nrows(&self) -> usize {
        self.scan.data_len()
    }

    fn ncols(&self) -> usize {
        self.kernel.grid().len()
    }

    #[track_caller]
    fn apply(&self, x: &[f64], out: &mut [f64], par: Par) {
        check_len("x", self.ncols(), x.len());
        check_len("out", self.nrows(), out.len());
        let views = self.scan.views();
        for_each_view(out, self.scan.n_rays(), par, |i, o| {
            self.kernel.forward_view_unchecked(&views[i], x, o)
        });
    }

    #[track_caller]
    fn apply_adjoint(&self, y: &[f64], out: &mut [f64], par: Par) {
        check_len("y", self.nrows(), y.len());
        check_len("out", self.ncols(), out.len());
        self.kernel.adjoint_views(self.scan.views(), y, out, par);
    }
}
