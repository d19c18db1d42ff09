use super::{deterministic_adjoint, ViewProjector};
use crate::error::{Error, Result};
use crate::geometry::{FanBeam, ImageGrid};
use crate::linop::{check_len, LinearOperator};
use faer::Par;
use rayon::prelude::*;
use sprs::CsMatI;

/// The fan-beam system matrix assembled in CSR form (`f64` values, `u32` indices).
///
/// Each view's rows are traced in parallel into their own arrays and then concatenated: the
/// column indices of a row come out of the traversal in ray order and are sorted per row (a ray
/// never visits a pixel twice), so no global triplet sort is needed.
///
/// # Example
/// ```
/// use tomocal::geometry::{Detector, FanBeam, ImageGrid};
/// use tomocal::projector::{MatrixFreeProjector, SparseProjector};
/// use tomocal::{LinearOperator, Par};
/// let grid = ImageGrid::square(8).unwrap();
/// let scan = FanBeam::from_degrees(&[10.0, 100.0], 20.0, Detector::arc(11, 0.8).unwrap()).unwrap();
/// let s = SparseProjector::build(grid, &scan, Par::Seq).unwrap();
/// let m = MatrixFreeProjector::new(grid, scan).unwrap();
/// let x: Vec<f64> = (0..64).map(|i| i as f64).collect();
/// let (mut a, mut b) = (vec![0.0; 22], vec![0.0; 22]);
/// s.apply(&x, &mut a, Par::Seq);
/// m.apply(&x, &mut b, Par::Seq);
/// assert!(a.iter().zip(&b).all(|(u, v)| (u - v).abs() < 1e-12 * v.abs().max(1.0)));
/// ```
#[derive(Debug, Clone)]
pub struct SparseProjector {
    matrix: CsMatI<f64, u32>,
    n_views: usize,
    n_rays: usize,
}

impl SparseProjector {
    /// Assembles `A` for `scan` on `grid`.
    ///
    /// # Errors
    /// [`Error::InvalidGeometry`] if a source is not outside the image's circumscribed circle, and
    /// [`Error::InvalidOption`] if the matrix would have more than `u32::MAX` nonzeros or columns.
    pub fn build(grid: ImageGrid, scan: &FanBeam, par: Par) -> Result<Self> {
        scan.validate_for(&grid)?;
        if grid.len() > u32::MAX as usize {
            return Err(Error::InvalidOption {
                option: "grid",
                value: format!("{} pixels", grid.len()),
                expected: "at most u32::MAX pixels for a sparse matrix",
            });
        }
        let kernel = ViewProjector::new(grid, *scan.detector())?;
        let n_rays = scan.n_rays();
        let build_view = |i: usize| {
            let mut counts = Vec::with_capacity(n_rays);
            let mut indices = Vec::new();
            let mut data = Vec::new();
            for ray in kernel.rays(&scan.views()[i]) {
                let start = indices.len();
                kernel.trace_ray(&ray, |p, l| {
                    indices.push(p as u32);
                    data.push(l);
                });
                // sort this row's entries by column (traversal order may run backwards)
                let row = start..indices.len();
                if indices[row.clone()].windows(2).any(|w| w[0] > w[1]) {
                    let mut pairs: Vec<(u32, f64)> = indices[row.clone()]
                        .iter()
                        .copied()
                        .zip(data[row.clone()].iter().copied())
                        .collect();
                    pairs.sort_unstable_by_key(|p| p.0);
                    for (k, (c, v)) in pairs.into_iter().enumerate() {
                        indices[start + k] = c;
                        data[start + k] = v;
                    }
                }
                counts.push(indices.len() - start);
            }
            (counts, indices, data)
        };
        let per_view: Vec<_> = match par {
            Par::Seq => (0..scan.n_views()).map(build_view).collect(),
            Par::Rayon(_) => (0..scan.n_views())
                .into_par_iter()
                .map(build_view)
                .collect(),
        };
        let nnz: usize = per_view.iter().map(|v| v.1.len()).sum();
        if nnz > u32::MAX as usize {
            return Err(Error::InvalidOption {
                option: "grid",
                value: format!("{nnz} nonzeros"),
                expected: "at most u32::MAX nonzeros for a sparse matrix",
            });
        }
        let mut indptr = Vec::with_capacity(scan.data_len() + 1);
        let mut indices = Vec::with_capacity(nnz);
        let mut data = Vec::with_capacity(nnz);
        indptr.push(0u32);
        for (counts, idx, val) in per_view {
            let mut acc = *indptr.last().unwrap_or(&0);
            for c in counts {
                acc += c as u32;
                indptr.push(acc);
            }
            indices.extend_from_slice(&idx);
            data.extend_from_slice(&val);
        }
        let matrix = CsMatI::try_new((scan.data_len(), grid.len()), indptr, indices, data)
            .map_err(|(_, _, _, e)| Error::InvalidOption {
                option: "sparse structure",
                value: e.to_string(),
                expected: "a valid CSR matrix (internal error, please report)",
            })?;
        Ok(Self {
            matrix,
            n_views: scan.n_views(),
            n_rays,
        })
    }

    /// The CSR matrix (rows view-major, columns row-major pixels).
    pub fn matrix(&self) -> &CsMatI<f64, u32> {
        &self.matrix
    }

    /// Number of stored nonzeros.
    pub fn nnz(&self) -> usize {
        self.matrix.nnz()
    }

    #[inline]
    fn row_dot(&self, row: usize, x: &[f64]) -> f64 {
        let ip = self.matrix.indptr();
        let ip = ip.raw_storage();
        let (a, b) = (ip[row] as usize, ip[row + 1] as usize);
        let idx = &self.matrix.indices()[a..b];
        let val = &self.matrix.data()[a..b];
        idx.iter().zip(val).map(|(&c, &v)| v * x[c as usize]).sum()
    }
}

impl LinearOperator for SparseProjector {
    fn nrows(&self) -> usize {
        self.matrix.rows()
    }

    fn ncols(&self) -> usize {
        self.matrix.cols()
    }

    #[track_caller]
    fn apply(&self, x: &[f64], out: &mut [f64], par: Par) {
        check_len("x", self.ncols(), x.len());
        check_len("out", self.nrows(), out.len());
        super::for_each_view(out, self.n_rays, par, |i, o| {
            for (j, v) in o.iter_mut().enumerate() {
                *v = self.row_dot(i * self.n_rays + j, x);
            }
        });
    }

    #[track_caller]
    fn apply_adjoint(&self, y: &[f64], out: &mut [f64], par: Par) {
        check_len("y", self.nrows(), y.len());
        check_len("out", self.ncols(), out.len());
        let ip = self.matrix.indptr();
        let ip = ip.raw_storage();
        let (indices, data) = (self.matrix.indices(), self.matrix.data());
        let p = self.n_rays;
        deterministic_adjoint(self.n_views, out, par, |i, buf| {
            for row in i * p..(i + 1) * p {
                let w = y[row];
                if w != 0.0 {
                    for k in ip[row] as usize..ip[row + 1] as usize {
                        buf[indices[k] as usize] += w * data[k];
                    }
                }
            }
        });
    }
}
