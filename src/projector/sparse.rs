use super::siddon::GridFrame;
use super::transpose::{
    column_pointers, group_count, tile_width, transpose_csr, Csr, CsrTranspose,
};
use super::{count_ray, deterministic_adjoint, trace_ray_into, Kernel, ViewProjector};
use crate::error::{Error, Result};
use crate::geometry::{FanBeam, ImageGrid, Ray, VecScan};
use crate::limits::refilled;
use crate::linop::{check_len, LinearOperator};
use faer::Par;
use rayon::prelude::*;
use sprs::CsMatI;

/// The fan-beam system matrix assembled in CSR form (`f64` values, `u32` indices), optionally
/// with its transpose.
///
/// Each view's rows are traced in parallel into their own arrays and then concatenated: the
/// column indices of a row come out of the traversal in ray order and are sorted per row (a ray
/// never visits a pixel twice), so no global triplet sort is needed.
///
/// [`SparseProjector::with_transpose`] also stores `A^T` (a counting sort of the entries by
/// column in `O(nnz + rows)`), so that the adjoint is a gather, one dot product per pixel,
/// instead of a scatter into per-thread partial images. Measured on the test problem (180
/// views, `docs/benchmarks.md`): the gather is 1.2-1.8x faster at N = 64..256 on two threads
/// and 2.2-2.9x at N = 512..1024 on one, for twice the memory (12 bytes per nonzero each), and
/// building the transpose takes 0.6-2.3x the assembly time (one thread, N = 64..1024), so it pays
/// after 15-60 adjoints (N = 1024..256): an iterative solve; BCD's image step uses it.
/// [`CompactProjector`](super::CompactProjector) stores the same matrix in half the bytes
/// (`f32` weights).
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
    transpose: Option<Transpose>,
    n_views: usize,
    n_rays: usize,
}

/// `A^T` in CSR form: for every pixel, the rows that cross it (ascending) and their lengths.
type Transpose = CsrTranspose<f64>;

/// `A^T` of `matrix` in `O(nnz + rows)` (see the `transpose` module), in the memory of `spare`;
/// the same for every `par`.
fn transpose_of(matrix: &CsMatI<f64, u32>, par: Par, spare: Transpose) -> Result<Transpose> {
    let ip = matrix.indptr();
    let src = Csr {
        indptr: ip.raw_storage(),
        indices: matrix.indices(),
        values: matrix.data(),
    };
    let indptr = column_pointers(matrix.cols(), matrix.indices().iter().map(|&c| c as usize))?;
    let tile = tile_width(matrix.rows(), matrix.cols(), matrix.nnz());
    transpose_csr(&src, indptr, tile, group_count(par), par, spare)
}

/// The storage of a matrix and its transpose that are no longer needed, for the next assembly
/// to write into (see [`SparseProjector::rebuilt`]).
#[derive(Default)]
struct Spare {
    indices: Vec<u32>,
    data: Vec<f64>,
    transpose: Transpose,
}

impl CsrTranspose<f64> {
    #[inline]
    fn column_dot(&self, col: usize, y: &[f64]) -> f64 {
        let (a, b) = (self.indptr[col] as usize, self.indptr[col + 1] as usize);
        gather_dot(&self.rows[a..b], &self.values[a..b], y)
    }
}

impl SparseProjector {
    /// Assembles `A` for `scan` on `grid`.
    ///
    /// # Errors
    /// [`Error::InvalidGeometry`] if a source is not outside the image's circumscribed circle, and
    /// [`Error::InvalidOption`] if the matrix would have more than `u32::MAX` nonzeros, rows or
    /// columns.
    pub fn build(grid: ImageGrid, scan: &FanBeam, par: Par) -> Result<Self> {
        Self::build_with_kernel(grid, scan, Kernel::default(), par)
    }

    /// [`build`](Self::build) with `kernel`'s weights.
    ///
    /// # Errors
    /// As [`SparseProjector::build`].
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::{Detector, FanBeam, ImageGrid};
    /// use tomocal::projector::{Kernel, MatrixFreeProjector, SparseProjector};
    /// use tomocal::{LinearOperator, Par};
    /// let grid = ImageGrid::square(8)?;
    /// let scan = FanBeam::from_degrees(&[10.0, 100.0], 20.0, Detector::arc(11, 0.8)?)?;
    /// let a = SparseProjector::build_with_kernel(grid, &scan, Kernel::Joseph, Par::Seq)?;
    /// let b = MatrixFreeProjector::new(grid, scan)?.with_kernel(Kernel::Joseph);
    /// let x: Vec<f64> = (0..64).map(|i| (i % 5) as f64).collect();
    /// let (mut ya, mut yb) = (vec![0.0; 22], vec![0.0; 22]);
    /// a.apply(&x, &mut ya, Par::Seq);
    /// b.apply(&x, &mut yb, Par::Seq);
    /// assert!(ya.iter().zip(&yb).all(|(u, v)| (u - v).abs() < 1e-12));
    /// # Ok::<(), tomocal::Error>(())
    /// ```
    pub fn build_with_kernel(
        grid: ImageGrid,
        scan: &FanBeam,
        kernel: Kernel,
        par: Par,
    ) -> Result<Self> {
        Self::build_in(grid, scan, kernel, par, Spare::default()).map(|(a, _)| a)
    }

    /// [`build`](Self::build) followed by [`with_transpose`](Self::with_transpose), written into
    /// the memory of `old` (a projector no longer needed, of any size): BCD assembles one matrix
    /// per record, and fresh memory's page faults cost more than the tracing (the same matrix,
    /// bit for bit, as a fresh build).
    pub(crate) fn rebuilt(
        old: Option<Self>,
        grid: ImageGrid,
        scan: &FanBeam,
        kernel: Kernel,
        par: Par,
    ) -> Result<Self> {
        let spare = old.map(Self::into_spare).unwrap_or_default();
        let (mut a, transpose) = Self::build_in(grid, scan, kernel, par, spare)?;
        a.transpose = Some(transpose_of(&a.matrix, par, transpose)?);
        Ok(a)
    }

    fn into_spare(self) -> Spare {
        let (_, indices, data) = self.matrix.into_raw_storage();
        Spare {
            indices,
            data,
            transpose: self.transpose.unwrap_or_default(),
        }
    }

    /// [`build`](Self::build) in the memory of `spare`; returns the transpose's spare storage.
    fn build_in(
        grid: ImageGrid,
        scan: &FanBeam,
        kernel: Kernel,
        par: Par,
        spare: Spare,
    ) -> Result<(Self, Transpose)> {
        scan.validate_for(&grid)?;
        Self::check_sizes(&grid, scan.data_len())?;
        let vp = ViewProjector::new(grid, *scan.detector())?;
        let views = scan.views();
        let a = Self::assemble(
            grid,
            kernel,
            scan.n_views(),
            scan.n_rays(),
            |i| vp.rays(&views[i]),
            par,
            (spare.indices, spare.data),
        )?;
        Ok((a, spare.transpose))
    }

    /// Assembles `A` for a flat-detector scan in vector form (any source and detector per view).
    ///
    /// # Errors
    /// As [`SparseProjector::build`].
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::{Detector, FanBeam, ImageGrid, VecScan};
    /// use tomocal::projector::{MatrixFreeProjector, SparseProjector};
    /// use tomocal::{LinearOperator, Par};
    /// let grid = ImageGrid::square(8).unwrap();
    /// let scan = FanBeam::from_degrees(&[10.0, 100.0], 20.0, Detector::flat(11, 1.0, 30.0).unwrap()).unwrap();
    /// let a = SparseProjector::from_vec_scan(grid, &VecScan::from_fan_beam(&scan).unwrap(), Par::Seq).unwrap();
    /// let b = MatrixFreeProjector::new(grid, scan).unwrap();
    /// let (x, mut ya, mut yb) = (vec![1.0; 64], vec![0.0; 22], vec![0.0; 22]);
    /// a.apply(&x, &mut ya, Par::Seq);
    /// b.apply(&x, &mut yb, Par::Seq);
    /// assert!(ya.iter().zip(&yb).all(|(u, v)| (u - v).abs() < 1e-12));
    /// ```
    pub fn from_vec_scan(grid: ImageGrid, scan: &VecScan, par: Par) -> Result<Self> {
        Self::from_vec_scan_with_kernel(grid, scan, Kernel::default(), par)
    }

    /// [`from_vec_scan`](Self::from_vec_scan) with `kernel`'s weights.
    ///
    /// # Errors
    /// As [`SparseProjector::build`].
    pub fn from_vec_scan_with_kernel(
        grid: ImageGrid,
        scan: &VecScan,
        kernel: Kernel,
        par: Par,
    ) -> Result<Self> {
        scan.validate_for(&grid)?;
        Self::check_sizes(&grid, scan.data_len())?;
        Self::assemble(
            grid,
            kernel,
            scan.n_views(),
            scan.n_pixels(),
            |i| scan.view_rays(i),
            par,
            Default::default(),
        )
    }

    pub(super) fn check_sizes(grid: &ImageGrid, rows: usize) -> Result<()> {
        if grid.len() > u32::MAX as usize {
            return Err(Error::InvalidOption {
                option: "grid",
                value: format!("{} pixels", grid.len()),
                expected: "at most u32::MAX pixels for a sparse matrix",
            });
        }
        if rows > u32::MAX as usize {
            return Err(Error::InvalidOption {
                option: "scan",
                value: format!("{rows} rays"),
                expected: "at most u32::MAX rays for a sparse matrix",
            });
        }
        Ok(())
    }

    /// Two passes over the rays of every view: counts, then entries written in place (in the
    /// memory of `spare`, column indices and values, see [`refilled`]).
    fn assemble(
        grid: ImageGrid,
        kernel: Kernel,
        n_views: usize,
        n_rays: usize,
        rays_of: impl Fn(usize) -> Vec<Ray> + Sync,
        par: Par,
        spare: (Vec<u32>, Vec<f64>),
    ) -> Result<Self> {
        let frame = GridFrame::new(&grid);
        let (counts, nnz) = row_counts(&frame, kernel, n_views, &rays_of, par)?;
        let mut indptr = Vec::with_capacity(n_views * n_rays + 1);
        indptr.push(0u32);
        let mut acc = 0u32;
        for &c in counts.iter().flatten() {
            acc += c; // no overflow: the total fits in u32 (checked by row_counts)
            indptr.push(acc);
        }
        let mut indices = refilled(spare.0, nnz, "sparse matrix column indices")?;
        let mut data = refilled(spare.1, nnz, "sparse matrix values")?;
        // Pass 2: each view fills its own disjoint slice of the arrays.
        let mut jobs = Vec::with_capacity(n_views);
        let (mut idx_rest, mut val_rest) = (&mut indices[..], &mut data[..]);
        for (i, c) in counts.iter().enumerate() {
            let len: usize = c.iter().map(|&k| k as usize).sum();
            let (idx, r1) = std::mem::take(&mut idx_rest).split_at_mut(len);
            let (val, r2) = std::mem::take(&mut val_rest).split_at_mut(len);
            (idx_rest, val_rest) = (r1, r2);
            jobs.push((i, c, idx, val));
        }
        let fill_view = |(i, c, idx, val): (usize, &Vec<u32>, &mut [u32], &mut [f64])| {
            let mut start = 0;
            sorted_rows(&frame, kernel, &rays_of(i), c, |ri, rv| {
                let k = ri.len();
                idx[start..start + k].copy_from_slice(ri);
                val[start..start + k].copy_from_slice(rv);
                start += k;
            });
        };
        match par {
            Par::Seq => jobs.into_iter().for_each(fill_view),
            Par::Rayon(_) => jobs.into_par_iter().for_each(fill_view),
        }
        let matrix = CsMatI::try_new((n_views * n_rays, grid.len()), indptr, indices, data)
            .map_err(|(_, _, _, e)| Error::InvalidOption {
                option: "sparse structure",
                value: e.to_string(),
                expected: "a valid CSR matrix (internal error, please report)",
            })?;
        Ok(Self {
            matrix,
            transpose: None,
            n_views,
            n_rays,
        })
    }

    /// The same operator with `A^T` stored as well (see the type's docs); the adjoint then
    /// gathers instead of scattering. Results agree with the scatter to rounding and do not
    /// depend on the thread count.
    ///
    /// # Errors
    /// [`Error::Allocation`] when the transpose does not fit in memory.
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::{Detector, FanBeam, ImageGrid};
    /// use tomocal::projector::SparseProjector;
    /// use tomocal::{LinearOperator, Par};
    /// let grid = ImageGrid::square(8).unwrap();
    /// let scan = FanBeam::from_degrees(&[10.0, 100.0], 20.0, Detector::arc(11, 0.8).unwrap()).unwrap();
    /// let plain = SparseProjector::build(grid, &scan, Par::Seq).unwrap();
    /// let fast = plain.clone().with_transpose(Par::Seq).unwrap();
    /// let y: Vec<f64> = (0..22).map(|i| i as f64).collect();
    /// let (mut a, mut b) = (vec![0.0; 64], vec![0.0; 64]);
    /// plain.apply_adjoint(&y, &mut a, Par::Seq);
    /// fast.apply_adjoint(&y, &mut b, Par::Seq);
    /// assert!(a.iter().zip(&b).all(|(u, v)| (u - v).abs() < 1e-12 * v.abs().max(1.0)));
    /// ```
    pub fn with_transpose(mut self, par: Par) -> Result<Self> {
        if self.transpose.is_none() {
            self.transpose = Some(transpose_of(&self.matrix, par, Transpose::default())?);
        }
        Ok(self)
    }

    /// The CSR matrix (rows view-major, columns row-major pixels).
    pub fn matrix(&self) -> &CsMatI<f64, u32> {
        &self.matrix
    }

    /// Number of stored nonzeros.
    pub fn nnz(&self) -> usize {
        self.matrix.nnz()
    }

    /// Bytes held by the matrix (and its transpose, when stored): 12 per nonzero (`f64` weight,
    /// `u32` index) and 4 per row, for each of the two.
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::{Detector, FanBeam, ImageGrid};
    /// use tomocal::projector::SparseProjector;
    /// use tomocal::Par;
    /// // the central ray of a view at 0 degrees crosses the 8 x 8 image over one column
    /// let scan = FanBeam::from_degrees(&[0.0], 20.0, Detector::arc(1, 0.5)?)?;
    /// let a = SparseProjector::build(ImageGrid::square(8)?, &scan, Par::Seq)?;
    /// assert_eq!((a.nnz(), a.storage_bytes()), (8, 8 * 12 + 2 * 4));
    /// let t = a.with_transpose(Par::Seq)?; // 64 columns: 65 pointers
    /// assert_eq!(t.storage_bytes(), 2 * 8 * 12 + 2 * 4 + 65 * 4);
    /// # Ok::<(), tomocal::Error>(())
    /// ```
    pub fn storage_bytes(&self) -> usize {
        let a = 12 * self.matrix.nnz() + 4 * (self.matrix.rows() + 1);
        a + self
            .transpose
            .as_ref()
            .map_or(0, |t| 12 * t.rows.len() + 4 * t.indptr.len())
    }

    pub(super) fn stored_transpose(&self) -> Option<&CsrTranspose<f64>> {
        self.transpose.as_ref()
    }

    pub(super) fn n_views(&self) -> usize {
        self.n_views
    }

    pub(super) fn n_rays(&self) -> usize {
        self.n_rays
    }

    #[inline]
    fn row_dot(&self, row: usize, x: &[f64]) -> f64 {
        let ip = self.matrix.indptr();
        let ip = ip.raw_storage();
        let (a, b) = (ip[row] as usize, ip[row + 1] as usize);
        let idx = &self.matrix.indices()[a..b];
        let val = &self.matrix.data()[a..b];
        gather_dot(idx, val, x)
    }
}

/// `sum_k values[k] * x[indices[k]]` as four partial sums (entry `k` goes to sum `k mod 4`),
/// added as `(s0 + s1) + (s2 + s3)`, then the last `len mod 4` entries in order: the additions do
/// not wait on each other (one running sum waits an addition's latency per entry: 1.75x slower
/// products at N = 64, 1.15-1.2x at 256-512, one thread, `docs/benchmarks.md`). The order is
/// fixed by the row alone, not by the thread count.
#[inline]
fn gather_dot(indices: &[u32], values: &[f64], x: &[f64]) -> f64 {
    let (i4, v4) = (indices.chunks_exact(4), values.chunks_exact(4));
    let (i_tail, v_tail) = (i4.remainder(), v4.remainder());
    let mut acc = [0.0f64; 4];
    for (i, v) in i4.zip(v4) {
        acc[0] += v[0] * x[i[0] as usize];
        acc[1] += v[1] * x[i[1] as usize];
        acc[2] += v[2] * x[i[2] as usize];
        acc[3] += v[3] * x[i[3] as usize];
    }
    let mut sum = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (&i, &v) in i_tail.iter().zip(v_tail) {
        sum += v * x[i as usize];
    }
    sum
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
        let Some(t) = &self.transpose else {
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
            return;
        };
        match par {
            Par::Seq => out
                .iter_mut()
                .enumerate()
                .for_each(|(j, o)| *o = t.column_dot(j, y)),
            Par::Rayon(_) => out
                .par_iter_mut()
                .with_min_len(256)
                .enumerate()
                .for_each(|(j, o)| *o = t.column_dot(j, y)),
        }
    }
}

/// Pass 1 of an assembly: the number of nonzeros of every row, view by view (a trace without
/// stores), so that pass 2 can write each view's rows straight into the final arrays; and their
/// total, which must fit in `u32`.
pub(super) fn row_counts(
    frame: &GridFrame,
    kernel: Kernel,
    n_views: usize,
    rays_of: &(impl Fn(usize) -> Vec<Ray> + Sync),
    par: Par,
) -> Result<(Vec<Vec<u32>>, usize)> {
    let count = |ray: &Ray| match kernel {
        Kernel::LineIntersection => count_ray(frame, ray),
        Kernel::Joseph => super::joseph::count(frame, ray),
    };
    let count_view =
        |i: usize| -> Vec<u32> { rays_of(i).iter().map(|r| count(r) as u32).collect() };
    let counts: Vec<Vec<u32>> = match par {
        Par::Seq => (0..n_views).map(count_view).collect(),
        Par::Rayon(_) => (0..n_views).into_par_iter().map(count_view).collect(),
    };
    let nnz: usize = counts.iter().flatten().map(|&c| c as usize).sum();
    if nnz > u32::MAX as usize {
        return Err(Error::InvalidOption {
            option: "grid",
            value: format!("{nnz} nonzeros"),
            expected: "at most u32::MAX nonzeros for a sparse matrix",
        });
    }
    Ok((counts, nnz))
}

/// Pass 2 of an assembly for one view: every ray traced again and its entries put in column
/// order, then handed to `row(columns, lengths)`, rays in order (`counts` from pass 1).
pub(super) fn sorted_rows(
    frame: &GridFrame,
    kernel: Kernel,
    rays: &[Ray],
    counts: &[u32],
    mut row: impl FnMut(&[u32], &[f64]),
) {
    let (mut row_idx, mut row_val) = (Vec::new(), Vec::new());
    for (ray, &k) in rays.iter().zip(counts) {
        let k = k as usize;
        // the same trace as in pass 1, so the same k entries
        let written = match kernel {
            Kernel::LineIntersection => trace_ray_into(frame, ray, &mut row_idx, &mut row_val),
            Kernel::Joseph => {
                row_idx.clear();
                row_val.clear();
                super::joseph::trace(frame, ray, |p, w| {
                    row_idx.push(p as u32);
                    row_val.push(w);
                });
                row_idx.len()
            }
        };
        assert_eq!(written, k, "pass 1 and pass 2 disagree (internal error)");
        let (ri, rv) = (&mut row_idx[..k], &mut row_val[..k]);
        sort_row(ri, rv);
        row(ri, rv);
    }
}

/// Sorts one row's entries by column: [`order_row`], then a full sort if that was not enough.
fn sort_row(idx: &mut [u32], val: &mut [f64]) {
    order_row(idx, val);
    if !is_sorted(idx) {
        let mut pairs: Vec<(u32, f64)> = idx.iter().copied().zip(val.iter().copied()).collect();
        pairs.sort_unstable_by_key(|p| p.0);
        for (k, (c, v)) in pairs.into_iter().enumerate() {
            idx[k] = c;
            val[k] = v;
        }
    }
}

fn is_sorted(idx: &[u32]) -> bool {
    idx.windows(2).all(|w| w[0] <= w[1])
}

/// Puts one row's entries in column order without sorting, in the usual case.
///
/// A ray's pixels come band by band: the pixel rows it meets are monotone along the ray, and
/// within one pixel row its columns are contiguous and monotone. So reversing the whole row if it
/// ends below where it starts, and then every maximal descending run, leaves it sorted. The
/// caller checks the result and falls back to a sort, so correctness never depends on this.
fn order_row(idx: &mut [u32], val: &mut [f64]) {
    let n = idx.len();
    if n < 2 || is_sorted(idx) {
        return;
    }
    if idx[0] > idx[n - 1] {
        idx.reverse();
        val.reverse();
    }
    let mut k = 0;
    while k + 1 < n {
        if idx[k + 1] < idx[k] {
            let start = k;
            while k + 1 < n && idx[k + 1] < idx[k] {
                k += 1;
            }
            idx[start..=k].reverse();
            val[start..=k].reverse();
        }
        k += 1;
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn gather_dot_is_the_dot_product_in_its_stated_order() {
        // oracle: the four partial sums written out by hand, for every tail length
        let x: Vec<f64> = (0..40).map(|i| 1.0 / (1.0 + i as f64)).collect();
        for len in 0..12usize {
            let idx: Vec<u32> = (0..len as u32).map(|k| (7 * k + 3) % 40).collect();
            let val: Vec<f64> = (0..len).map(|k| 0.1 + k as f64 * 0.37).collect();
            let term = |k: usize| val[k] * x[idx[k] as usize];
            let mut acc = [0.0; 4];
            for k in 0..len / 4 * 4 {
                acc[k % 4] += term(k);
            }
            let mut want = (acc[0] + acc[1]) + (acc[2] + acc[3]);
            for k in len / 4 * 4..len {
                want += term(k);
            }
            let got = super::gather_dot(&idx, &val, &x);
            assert_eq!(got.to_bits(), want.to_bits(), "len {len}");
            let plain: f64 = (0..len).map(term).sum();
            assert!(
                (got - plain).abs() <= 1e-14 * plain.abs().max(1.0),
                "len {len}"
            );
        }
    }

    use super::*;
    use crate::geometry::{Detector, ViewParams};
    use crate::projector::ray_weights;
    use rand::{Rng, SeedableRng};

    #[test]
    fn rows_come_out_sorted_without_the_fallback_and_match_ray_weights() {
        // oracle: `ray_weights` (the kernel's entries through `trace`, sorted by a full sort)
        for (nx, ny) in [(1, 4), (4, 1), (7, 7), (32, 20)] {
            let grid = ImageGrid::new(nx, ny, 0.5).unwrap();
            let kernel = ViewProjector::new(grid, Detector::arc(33, 0.9).unwrap()).unwrap();
            let (mut idx, mut val) = (Vec::new(), Vec::new());
            for k in 0..72 {
                let view = ViewParams::from_degrees(5.0 * k as f64 + 0.3 * (k % 3) as f64, 30.0);
                for ray in kernel.rays(&view) {
                    let frame = GridFrame::new(&grid);
                    let n = trace_ray_into(&frame, &ray, &mut idx, &mut val);
                    assert_eq!(n, count_ray(&frame, &ray));
                    let (ri, rv) = (&mut idx[..n], &mut val[..n]);
                    order_row(ri, rv);
                    assert!(is_sorted(ri), "order_row left {ri:?} unsorted");
                    let want = ray_weights(&grid, &ray).unwrap();
                    let got: Vec<(usize, f64)> = ri
                        .iter()
                        .zip(rv.iter())
                        .map(|(&p, &l)| (p as usize, l))
                        .collect();
                    // (ray_weights renormalises the direction: equal up to rounding)
                    assert_eq!(got.len(), want.len());
                    for (a, b) in got.iter().zip(&want) {
                        assert!(a.0 == b.0 && (a.1 - b.1).abs() <= 1e-12, "{a:?} {b:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn a_rebuilt_projector_is_a_fresh_build_whatever_memory_it_reuses() {
        // oracle: build + with_transpose in fresh memory; the spare comes from a smaller and a
        // larger problem (fewer and more nonzeros than needed) and from the same one
        let grid = ImageGrid::square(20).unwrap();
        let scan_of = |n_views: usize, distance: f64| {
            let angles: Vec<f64> = (0..n_views)
                .map(|k| 360.0 * k as f64 / n_views as f64)
                .collect();
            FanBeam::from_degrees(&angles, distance, Detector::arc(31, 0.9).unwrap()).unwrap()
        };
        let scan = scan_of(12, 40.0);
        let want = SparseProjector::build(grid, &scan, Par::Seq)
            .unwrap()
            .with_transpose(Par::Seq)
            .unwrap();
        let spares = [
            None,
            Some(
                SparseProjector::build(ImageGrid::square(6).unwrap(), &scan_of(3, 40.0), Par::Seq)
                    .unwrap(),
            ),
            Some(
                SparseProjector::rebuilt(
                    None,
                    grid,
                    &scan_of(40, 33.0),
                    Kernel::LineIntersection,
                    Par::Seq,
                )
                .unwrap(),
            ),
            Some(want.clone()),
        ];
        for (k, old) in spares.into_iter().enumerate() {
            for par in [Par::Seq, Par::rayon(2)] {
                let got = SparseProjector::rebuilt(
                    old.clone(),
                    grid,
                    &scan,
                    Kernel::LineIntersection,
                    par,
                )
                .unwrap();
                assert_eq!(got.matrix(), want.matrix(), "spare {k}");
                assert_eq!(got.transpose, want.transpose, "spare {k}");
                assert_eq!((got.n_views, got.n_rays), (want.n_views, want.n_rays));
            }
        }
        // bad geometry is refused as by build
        let near = FanBeam::from_degrees(&[0.0], 5.0, Detector::arc(31, 0.9).unwrap()).unwrap();
        assert!(SparseProjector::rebuilt(
            Some(want),
            grid,
            &near,
            Kernel::LineIntersection,
            Par::Seq
        )
        .is_err());
    }

    #[test]
    fn stored_transpose_is_sprs_transpose_entry_for_entry_for_any_thread_count() {
        // oracle: sprs' own transpose of the assembled matrix; several tiles and column groups
        // (N = 48: 2304 columns, more than one tile of 2048), arc and flat detectors
        for det in [
            Detector::arc(67, 0.9).unwrap(),
            Detector::flat(70, 1.0, 96.0).unwrap(),
        ] {
            let grid = ImageGrid::square(48).unwrap();
            let angles: Vec<f64> = (0..24).map(|k| 15.0 * k as f64 + 0.7).collect();
            let scan = FanBeam::from_degrees(&angles, 96.0, det).unwrap();
            let a = SparseProjector::build(grid, &scan, Par::Seq).unwrap();
            let want = a.matrix().transpose_view().to_csr();
            let want = CsrTranspose {
                indptr: want.indptr().raw_storage().to_vec(),
                rows: want.indices().to_vec(),
                values: want.data().to_vec(),
            };
            let seq = a.clone().with_transpose(Par::Seq).unwrap();
            assert_eq!(seq.transpose.as_ref(), Some(&want));
            for threads in [1, 2, 3, 5] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let par = pool.install(|| a.clone().with_transpose(Par::rayon(0)).unwrap());
                assert_eq!(par.transpose.as_ref(), Some(&want), "{threads} threads");
            }
        }
    }

    #[test]
    fn sort_row_sorts_anything_and_keeps_pairs() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for len in [0usize, 1, 2, 3, 10, 100] {
            for _ in 0..50 {
                let mut idx: Vec<u32> = (0..len).map(|_| rng.random_range(0..1000)).collect();
                idx.sort_unstable();
                idx.dedup();
                // a structured shuffle (reversed runs) or an arbitrary one
                if rng.random_bool(0.5) {
                    for chunk in idx.chunks_mut(rng.random_range(1..4)) {
                        chunk.reverse();
                    }
                    if rng.random_bool(0.5) {
                        idx.reverse();
                    }
                } else {
                    for i in (1..idx.len()).rev() {
                        idx.swap(i, rng.random_range(0..=i));
                    }
                }
                let mut val: Vec<f64> = idx.iter().map(|&i| i as f64 * 0.5).collect();
                let mut want = idx.clone();
                want.sort_unstable();
                sort_row(&mut idx, &mut val);
                assert_eq!(idx, want);
                assert!(idx.iter().zip(&val).all(|(&i, &v)| v == i as f64 * 0.5));
            }
        }
    }
}
