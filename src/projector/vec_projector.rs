use super::lanes;
use super::siddon::GridFrame;
use super::{for_each_view, joseph, strips, Kernel};
use crate::error::Result;
use crate::geometry::{pixel_coordinate, row_ray, FanFlatVec, ImageGrid, VecScan};
use crate::linop::{check_len, LinearOperator};
use faer::Par;

/// The system matrix of a [`VecScan`] (any source and flat detector per view), applied without
/// storing it. Bit-identical for [`Par::Seq`] and any [`Par::Rayon`], like
/// [`super::MatrixFreeProjector`].
///
/// # Example
/// ```
/// use tomocal::geometry::{Detector, FanBeam, ImageGrid, VecScan};
/// use tomocal::projector::{MatrixFreeProjector, VecProjector};
/// use tomocal::{LinearOperator, Par};
/// let grid = ImageGrid::square(16).unwrap();
/// let scan = FanBeam::from_degrees(&[0.0, 33.0], 40.0, Detector::flat(21, 1.2, 60.0).unwrap()).unwrap();
/// let a = VecProjector::new(grid, VecScan::from_fan_beam(&scan).unwrap()).unwrap();
/// let b = MatrixFreeProjector::new(grid, scan).unwrap();
/// let x: Vec<f64> = (0..256).map(|i| (i % 7) as f64).collect();
/// let (mut ya, mut yb) = (vec![0.0; 42], vec![0.0; 42]);
/// a.apply(&x, &mut ya, Par::Seq);
/// b.apply(&x, &mut yb, Par::Seq);
/// assert!(ya.iter().zip(&yb).all(|(u, v)| (u - v).abs() < 1e-10));
/// ```
#[derive(Debug, Clone)]
pub struct VecProjector {
    grid: ImageGrid,
    frame: GridFrame,
    scan: VecScan,
    kernel: Kernel,
}

impl VecProjector {
    /// A projector for `scan` on `grid`.
    ///
    /// # Errors
    /// As [`VecScan::validate_for`].
    pub fn new(grid: ImageGrid, scan: VecScan) -> Result<Self> {
        scan.validate_for(&grid)?;
        Ok(Self {
            grid,
            frame: GridFrame::new(&grid),
            scan,
            kernel: Kernel::default(),
        })
    }

    /// The same projector with `kernel` (see [`Kernel`]).
    pub fn with_kernel(mut self, kernel: Kernel) -> Self {
        self.kernel = kernel;
        self
    }

    /// The scan.
    pub fn scan(&self) -> &VecScan {
        &self.scan
    }

    /// The image grid.
    pub fn grid(&self) -> &ImageGrid {
        &self.grid
    }

    /// `out = A(row) x`: one view with any row (sequential).
    ///
    /// # Errors
    /// [`crate::Error::InvalidGeometry`] for a row [`VecScan::new`] refuses or whose source is
    /// not outside the image's circumscribed circle.
    ///
    /// # Panics
    /// If `x.len() != grid.len()` or `out.len() != scan().n_pixels()`.
    #[track_caller]
    pub fn forward_row(&self, row: &FanFlatVec, x: &[f64], out: &mut [f64]) -> Result<()> {
        check_len("x", self.grid.len(), x.len());
        check_len("out", self.scan.n_pixels(), out.len());
        VecScan::new(vec![*row], out.len())?.validate_for(&self.grid)?;
        self.forward_row_unchecked(row, x, out);
        Ok(())
    }

    pub(crate) fn forward_row_unchecked(&self, row: &FanFlatVec, x: &[f64], out: &mut [f64]) {
        let n = out.len();
        let ray = |j| row_ray(row, pixel_coordinate(j, n));
        match self.kernel {
            Kernel::LineIntersection => {
                lanes::forward(&self.frame, ray, x, out, lanes::Width::best())
            }
            Kernel::Joseph => {
                for (j, o) in out.iter_mut().enumerate() {
                    *o = joseph::ray_sum(&self.frame, &ray(j), x);
                }
            }
        }
    }

    /// The derivative of every ray of `row` in image `x` with respect to the row's six numbers
    /// (`[srcX, srcY, dX, dY, uX, uY]`, see [`FanFlatVec::to_array`]): exact for either
    /// [`Kernel`] wherever it is differentiable (`docs/geometry-models.md`).
    ///
    /// # Errors
    /// As [`VecProjector::forward_row`].
    ///
    /// # Panics
    /// If `x.len() != grid.len()` or `out.len() != scan().n_pixels()`.
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::{Detector, FanBeam, ImageGrid, VecScan};
    /// use tomocal::projector::VecProjector;
    /// let grid = ImageGrid::square(8).unwrap();
    /// let scan = FanBeam::from_degrees(&[20.0], 30.0, Detector::flat(9, 1.3, 50.0).unwrap()).unwrap();
    /// let a = VecProjector::new(grid, VecScan::from_fan_beam(&scan).unwrap()).unwrap();
    /// let x: Vec<f64> = (0..64).map(|i| ((i * 37) % 11) as f64).collect();
    /// let row = a.scan().rows()[0];
    /// let mut g = vec![[0.0; 6]; 9];
    /// a.row_gradients(&row, &x, &mut g).unwrap();
    /// // moving the detector centre by h along x, against central differences
    /// let h = 1e-7;
    /// let project = |dx: f64| {
    ///     let mut r = row;
    ///     r.detector_centre[0] += dx;
    ///     let mut y = vec![0.0; 9];
    ///     a.forward_row(&r, &x, &mut y).unwrap();
    ///     y
    /// };
    /// let (p, m) = (project(h), project(-h));
    /// for j in 0..9 {
    ///     let fd = (p[j] - m[j]) / (2.0 * h);
    ///     assert!((g[j][2] - fd).abs() < 1e-5 * fd.abs().max(1.0), "ray {j}");
    /// }
    /// ```
    #[track_caller]
    pub fn row_gradients(&self, row: &FanFlatVec, x: &[f64], out: &mut [[f64; 6]]) -> Result<()> {
        check_len("x", self.grid.len(), x.len());
        check_len("out", self.scan.n_pixels(), out.len());
        VecScan::new(vec![*row], out.len())?.validate_for(&self.grid)?;
        super::row_gradients(&self.frame, self.kernel, row, x, out);
        Ok(())
    }
}

impl LinearOperator for VecProjector {
    fn nrows(&self) -> usize {
        self.scan.data_len()
    }

    fn ncols(&self) -> usize {
        self.grid.len()
    }

    #[track_caller]
    fn apply(&self, x: &[f64], out: &mut [f64], par: Par) {
        check_len("x", self.ncols(), x.len());
        check_len("out", self.nrows(), out.len());
        let rows = self.scan.rows();
        for_each_view(out, self.scan.n_pixels(), par, |i, o| {
            self.forward_row_unchecked(&rows[i], x, o)
        });
    }

    #[track_caller]
    fn apply_adjoint(&self, y: &[f64], out: &mut [f64], par: Par) {
        check_len("y", self.nrows(), y.len());
        check_len("out", self.ncols(), out.len());
        let rows = self.scan.rows();
        let n = self.scan.n_pixels();
        let rays_of = |i: usize| move |j| row_ray(&rows[i], pixel_coordinate(j, n));
        match self.kernel {
            Kernel::LineIntersection => {
                strips::adjoint(&self.frame, rows.len(), n, rays_of, y, out, par)
            }
            Kernel::Joseph => joseph::adjoint(&self.frame, rows.len(), n, rays_of, y, out, par),
        }
    }
}
