use super::siddon::GridFrame;
use super::sparse::{row_counts, sorted_rows};
use super::transpose::{column_groups, for_each_group, group_count, tile_width, RowSource};
use super::Kernel;
use super::{deterministic_adjoint, SparseProjector, ViewProjector};
use crate::error::{Error, Result};
use crate::geometry::{FanBeam, ImageGrid, Ray, VecScan};
use crate::limits::{filled, with_capacity, zeroed};
use crate::linop::{check_len, LinearOperator};
use faer::Par;
use rayon::prelude::*;

/// The fan-beam system matrix stored compactly: `f32` weights and `u16` column steps, about
/// 6 bytes per nonzero instead of the 12 of [`SparseProjector`], optionally with its transpose.
///
/// The products take and return `f64` vectors and accumulate in `f64`; only the weights are
/// rounded, once, to `f32` (relative error at most `2^-24 = 6.0e-8` each). Every entry of `A x`
/// is therefore within `6e-8 * (A |x|)_i` of the `f64` matrix's (plus `f64` rounding), and the
/// same holds for `A^T y`: the stored transpose holds the same `f32` weights, so the operator with
/// and without it is one matrix and its adjoint is exact for that matrix. Results do not depend on
/// the thread count (bit for bit). [`SparseProjector`] stays the default, exact to `f64` rounding;
/// use this one when the `f64` matrix does not fit in memory, or for products 1.2-1.5x faster
/// (measured at N = 256 and 512, one and two threads; not 2x, because they are bound by the work
/// per nonzero more than by its bytes: `docs/benchmarks.md`).
///
/// # Layout, and why
/// Each row is a run of entries with ascending columns. The weights are an `f32` array and the
/// columns a `u16` array of steps, both one element per nonzero: entry `k`'s column is the
/// previous entry's plus `step[k]`. Rows are cut into *segments*, each with a `u32` base column
/// and a first step of 0; a row has one segment unless a step does not fit in 16 bits, and then a
/// new segment starts there. So a row costs 12 bytes (its segment pointer, base and offset) and a
/// nonzero 6.
///
/// Steps, not offsets from the row's first pixel, because a ray's pixels come band by band (see
/// the line kernel): within one pixel row its pixels are consecutive (step 1), and from one pixel
/// row to the next the step is at most `nx + 1` (the line is continuous), while a steep ray's
/// pixel indices span the whole image (`nx * ny`, beyond 16 bits from N = 256). So the steps of
/// `A` always fit when `nx <= 65534`. The rows of `A^T` (the rays crossing one pixel, ascending)
/// come view by view: steps of 1 between neighbouring rays and of about one view's rays between
/// views; a pixel that many consecutive views miss (a short scan, a truncated detector with
/// 65536 rays or more) gives a wider step, and that is what segments are for. Every row decodes
/// on its own, because the products are parallel over rows (rays for `A x`, pixels for the
/// gather `A^T y`); blocks shared by several rows would tie them together.
///
/// # Example
/// ```
/// use tomocal::geometry::{Detector, FanBeam, ImageGrid};
/// use tomocal::projector::{CompactProjector, SparseProjector};
/// use tomocal::{LinearOperator, Par};
/// let grid = ImageGrid::square(16)?;
/// let scan = FanBeam::from_degrees(&[10.0, 70.0, 130.0], 40.0, Detector::arc(23, 0.7)?)?;
/// let exact = SparseProjector::build(grid, &scan, Par::Seq)?;
/// let compact = CompactProjector::build(grid, &scan, Par::Seq)?;
/// let (nnz, rows) = (compact.nnz(), compact.nrows());
/// assert_eq!(nnz, exact.nnz());
/// // 6 bytes per nonzero and at most 12 per row (no step here needs a second segment) ...
/// assert!(compact.storage_bytes() <= 6 * nnz + 12 * rows + 8);
/// assert_eq!(exact.storage_bytes(), 12 * nnz + 4 * (rows + 1));
/// // ... and the products agree to f32's rounding of the weights (x >= 0 here)
/// let x: Vec<f64> = (0..256).map(|i| (i % 5) as f64).collect();
/// let (mut a, mut b) = (vec![0.0; 69], vec![0.0; 69]);
/// exact.apply(&x, &mut a, Par::Seq);
/// compact.apply(&x, &mut b, Par::Seq);
/// assert!(a.iter().zip(&b).all(|(u, v)| (u - v).abs() <= 6e-8 * u + 1e-12));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct CompactProjector {
    matrix: CompactCsr,
    transpose: Option<CompactCsr>,
    n_views: usize,
    n_rays: usize,
}

/// Rows of `f32` weights with `u16` column steps, in segments (see [`CompactProjector`]).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct CompactCsr {
    n_cols: usize,
    /// `n_rows + 1`: row `r`'s segments are `seg_ptr[r]..seg_ptr[r + 1]`.
    seg_ptr: Vec<u32>,
    /// Per segment: the column of its first entry.
    seg_base: Vec<u32>,
    /// `n_segments + 1`: segment `s`'s entries are `seg_off[s]..seg_off[s + 1]`.
    seg_off: Vec<u32>,
    /// Per entry: its column minus the previous entry's in the segment (0 for the first).
    step: Vec<u16>,
    value: Vec<f32>,
}

/// One segment under construction: base column and number of entries.
type Segment = (u32, u32);

/// The steps of one row's ascending columns `cols`, written to `step`; its segments are pushed
/// to `segs` and their number returned.
fn encode_steps(cols: &[u32], step: &mut [u16], segs: &mut Vec<Segment>) -> u32 {
    let Some(&first) = cols.first() else {
        return 0;
    };
    let (mut start, mut prev, mut n) = (0usize, first, 1u32);
    step[0] = 0;
    for (k, &c) in cols.iter().enumerate().skip(1) {
        let gap = c - prev; // columns ascend strictly
        if gap > u16::MAX as u32 {
            segs.push((cols[start], (k - start) as u32));
            (start, n) = (k, n + 1);
            step[k] = 0;
        } else {
            step[k] = gap as u16;
        }
        prev = c;
    }
    segs.push((cols[start], (cols.len() - start) as u32));
    n
}

/// `v` as an `f32`, or an error naming it when it does not round to a normal `f32` (or zero).
fn to_f32(v: f64, row: usize, col: u32) -> Result<f32> {
    let f = v as f32;
    if f.is_normal() || (v == 0.0) {
        Ok(f)
    } else {
        Err(Error::InvalidOption {
            option: "compact weights",
            value: format!("{v:e} at row {row}, column {col}"),
            expected: "weights in f32's normal range (magnitudes 1.2e-38 to 3.4e38); \
                       the f64 SparseProjector stores any weight",
        })
    }
}

/// The encoded rows of one block of consecutive rows (a view), written into its slices.
struct BlockEncoder<'a> {
    first_row: usize,
    rows_done: usize,
    pos: usize,
    step: &'a mut [u16],
    value: &'a mut [f32],
    seg_counts: Vec<u32>,
    segs: Vec<Segment>,
}

impl<'a> BlockEncoder<'a> {
    fn new(first_row: usize, rows: usize, step: &'a mut [u16], value: &'a mut [f32]) -> Self {
        Self {
            first_row,
            rows_done: 0,
            pos: 0,
            step,
            value,
            seg_counts: Vec::with_capacity(rows),
            segs: Vec::with_capacity(rows),
        }
    }

    /// Appends the next row (ascending columns, `f64` weights).
    fn push_row(&mut self, cols: &[u32], vals: &[f64]) -> Result<()> {
        let (a, b) = (self.pos, self.pos + cols.len());
        let row = self.first_row + self.rows_done;
        for ((o, &v), &c) in self.value[a..b].iter_mut().zip(vals).zip(cols) {
            *o = to_f32(v, row, c)?;
        }
        let n = encode_steps(cols, &mut self.step[a..b], &mut self.segs);
        self.seg_counts.push(n);
        (self.pos, self.rows_done) = (b, self.rows_done + 1);
        Ok(())
    }
}

/// What a [`BlockEncoder`] leaves: segments per row, and the segments.
type BlockSegments = (Vec<u32>, Vec<Segment>);

impl CompactCsr {
    /// Encodes rows block by block: `fill(b, encoder)` pushes the rows of block `b`, whose row
    /// lengths are `counts[b]` (in parallel over blocks for `Par::Rayon`; the first error in
    /// block order is returned).
    fn encode_blocks(
        n_cols: usize,
        counts: &[Vec<u32>],
        nnz: usize,
        par: Par,
        fill: impl Fn(usize, &mut BlockEncoder<'_>) -> Result<()> + Sync,
    ) -> Result<Self> {
        let mut step = zeroed::<u16>(nnz, "compact column steps")?;
        let mut value = zeroed::<f32>(nnz, "compact weights")?;
        let mut jobs = Vec::with_capacity(counts.len());
        let (mut s_rest, mut v_rest) = (&mut step[..], &mut value[..]);
        let mut first_row = 0;
        for c in counts {
            let len: usize = c.iter().map(|&k| k as usize).sum();
            let (s, r1) = std::mem::take(&mut s_rest).split_at_mut(len);
            let (v, r2) = std::mem::take(&mut v_rest).split_at_mut(len);
            (s_rest, v_rest) = (r1, r2);
            jobs.push(BlockEncoder::new(first_row, c.len(), s, v));
            first_row += c.len();
        }
        let run = |(b, mut enc): (usize, BlockEncoder<'_>)| -> Result<BlockSegments> {
            fill(b, &mut enc)?;
            Ok((enc.seg_counts, enc.segs))
        };
        let blocks: Vec<Result<BlockSegments>> = match par {
            Par::Seq => jobs.into_iter().enumerate().map(run).collect(),
            Par::Rayon(_) => jobs.into_par_iter().enumerate().map(run).collect(),
        };
        let blocks: Vec<BlockSegments> = blocks.into_iter().collect::<Result<_>>()?;
        Self::from_segments(n_cols, first_row, blocks, step, value)
    }

    /// Assembles the segment arrays from per-block segment lists (in row order).
    fn from_segments(
        n_cols: usize,
        n_rows: usize,
        blocks: Vec<BlockSegments>,
        step: Vec<u16>,
        value: Vec<f32>,
    ) -> Result<Self> {
        let n_segs: usize = blocks.iter().map(|b| b.1.len()).sum();
        let mut seg_ptr = with_capacity(n_rows + 1, "compact segment pointers")?;
        let mut seg_base = with_capacity(n_segs, "compact segment bases")?;
        let mut seg_off = with_capacity(n_segs + 1, "compact segment offsets")?;
        seg_ptr.push(0u32);
        seg_off.push(0u32);
        let (mut segs_so_far, mut off) = (0u32, 0u32);
        for (counts, segs) in blocks {
            for n in counts {
                segs_so_far += n; // at most nnz <= u32::MAX segments
                seg_ptr.push(segs_so_far);
            }
            for (base, len) in segs {
                off += len;
                seg_base.push(base);
                seg_off.push(off);
            }
        }
        debug_assert_eq!(off as usize, value.len());
        Ok(Self {
            n_cols,
            seg_ptr,
            seg_base,
            seg_off,
            step,
            value,
        })
    }

    /// The compact form of a CSR matrix with ascending columns per row, `rows_per_block` rows
    /// per parallel block.
    fn from_csr(
        n_cols: usize,
        indptr: &[u32],
        indices: &[u32],
        values: &[f64],
        rows_per_block: usize,
        par: Par,
    ) -> Result<Self> {
        let n_rows = indptr.len() - 1;
        let per = rows_per_block.max(1);
        let counts: Vec<Vec<u32>> = (0..n_rows.div_ceil(per))
            .map(|b| {
                (b * per..((b + 1) * per).min(n_rows))
                    .map(|r| indptr[r + 1] - indptr[r])
                    .collect()
            })
            .collect();
        Self::encode_blocks(n_cols, &counts, indices.len(), par, |b, enc| {
            for r in b * per..((b + 1) * per).min(n_rows) {
                let (a, e) = (indptr[r] as usize, indptr[r + 1] as usize);
                enc.push_row(&indices[a..e], &values[a..e])?;
            }
            Ok(())
        })
    }

    pub(crate) fn n_rows(&self) -> usize {
        self.seg_ptr.len() - 1
    }

    pub(crate) fn nnz(&self) -> usize {
        self.value.len()
    }

    /// Bytes held by the arrays.
    pub(crate) fn bytes(&self) -> usize {
        2 * self.step.len()
            + 4 * (self.value.len() + self.seg_ptr.len() + self.seg_base.len() + self.seg_off.len())
    }

    /// Calls `f(column, weight)` for the entries of `row`, columns ascending.
    #[inline(always)]
    pub(crate) fn for_each_in_row(&self, row: usize, mut f: impl FnMut(usize, f32)) {
        for s in self.seg_ptr[row] as usize..self.seg_ptr[row + 1] as usize {
            let (a, b) = (self.seg_off[s] as usize, self.seg_off[s + 1] as usize);
            let mut c = self.seg_base[s] as usize;
            for (&d, &v) in self.step[a..b].iter().zip(&self.value[a..b]) {
                c += d as usize;
                f(c, v);
            }
        }
    }

    /// `sum_k w_k x[col_k]` over `row`, in `f64`: four partial sums (entry `k` of a segment
    /// goes to sum `k mod 4`), added as `(s0 + s1) + (s2 + s3)`, so that the additions do not
    /// wait on each other. The order is fixed by the row alone (not by the thread count); it
    /// differs from the f64 matrix's (whose groups of four run over the whole row) by rounding.
    #[inline]
    pub(crate) fn row_dot(&self, row: usize, x: &[f64]) -> f64 {
        let x = &x[..self.n_cols];
        let mut acc = [0.0f64; 4];
        for s in self.seg_ptr[row] as usize..self.seg_ptr[row + 1] as usize {
            let (a, b) = (self.seg_off[s] as usize, self.seg_off[s + 1] as usize);
            let (step, value) = (&self.step[a..b], &self.value[a..b]);
            let mut c = self.seg_base[s] as usize;
            let (s4, v4) = (step.chunks_exact(4), value.chunks_exact(4));
            let (s_tail, v_tail) = (s4.remainder(), v4.remainder());
            for (d, v) in s4.zip(v4) {
                let c0 = c + d[0] as usize;
                let c1 = c0 + d[1] as usize;
                let c2 = c1 + d[2] as usize;
                let c3 = c2 + d[3] as usize;
                acc[0] += f64::from(v[0]) * x[c0];
                acc[1] += f64::from(v[1]) * x[c1];
                acc[2] += f64::from(v[2]) * x[c2];
                acc[3] += f64::from(v[3]) * x[c3];
                c = c3;
            }
            for (k, (&d, &v)) in s_tail.iter().zip(v_tail).enumerate() {
                c += d as usize;
                acc[k] += f64::from(v) * x[c];
            }
        }
        (acc[0] + acc[1]) + (acc[2] + acc[3])
    }

    /// The transpose, in the same form, with `f32` weights copied exactly: a counting sort by
    /// column in tiles (the `transpose` module) that writes each entry's step from the row
    /// written before it in its column, and starts a segment where the step is too wide.
    fn transpose(&self, par: Par) -> Result<Self> {
        let tile = tile_width(self.n_rows(), self.n_cols, self.nnz());
        self.transpose_with(tile, group_count(par), par)
    }

    /// [`CompactCsr::transpose`] with `tile` columns per tile and at most `groups` groups.
    fn transpose_with(&self, tile: usize, groups: usize, par: Par) -> Result<Self> {
        let n_rows = self.n_rows();
        let indptr = {
            let mut counts = filled(self.n_cols + 1, 0u32, "transpose pointers")?;
            for r in 0..n_rows {
                self.for_each_in_row(r, |c, _| counts[c + 1] += 1);
            }
            for j in 0..self.n_cols {
                counts[j + 1] += counts[j];
            }
            counts
        };
        let nnz = self.nnz();
        let ranges = column_groups(&indptr, groups);
        let mut step = zeroed::<u16>(nnz, "compact transpose steps")?;
        let mut value = zeroed::<f32>(nnz, "compact transpose weights")?;
        let mut jobs = Vec::with_capacity(ranges.len());
        let (mut s_rest, mut v_rest) = (&mut step[..], &mut value[..]);
        for &(g0, g1) in &ranges {
            let len = (indptr[g1] - indptr[g0]) as usize;
            let (s, r1) = std::mem::take(&mut s_rest).split_at_mut(len);
            let (v, r2) = std::mem::take(&mut v_rest).split_at_mut(len);
            (s_rest, v_rest) = (r1, r2);
            jobs.push((g0, g1, (s, v)));
        }
        let ip = &indptr;
        let blocks = for_each_group(self, jobs, par, |g0, g1, (step, value), scanner| {
            let width = tile.min(g1 - g0);
            let mut seg_counts = with_capacity(g1 - g0, "compact transpose segments")?;
            let mut segs = with_capacity(g1 - g0, "compact transpose segments")?;
            let mut next = with_capacity(width, "transpose write cursors")?;
            // per column of the tile: its first row and the last row written (NONE: no entry
            // yet; rows are below u32::MAX, checked at assembly); and the wide steps, where a
            // new segment starts, as (column in tile, slot, row)
            const NONE: u32 = u32::MAX;
            let mut first = filled(width, NONE, "compact transpose first rows")?;
            let mut last = filled(width, NONE, "compact transpose last rows")?;
            let mut splits: Vec<(usize, usize, u32)> = Vec::new();
            let group_base = ip[g0] as usize;
            for c0 in (g0..g1).step_by(tile) {
                let c1 = (c0 + tile).min(g1);
                let tile_base = ip[c0] as usize;
                next.clear();
                next.extend(ip[c0..c1].iter().map(|&p| p as usize - tile_base));
                first.fill(NONE);
                last.fill(NONE);
                splits.clear();
                let at = tile_base - group_base;
                let (step, value) = (&mut step[at..], &mut value[at..]);
                // the rows of a column come in ascending order: each entry's step is its row
                // minus the column's previous row
                scanner.scan(c1, |row, col, v| {
                    let lc = col - c0;
                    let slot = next[lc];
                    next[lc] += 1;
                    value[slot] = v;
                    let row = row as u32;
                    let prev = last[lc];
                    last[lc] = row;
                    if prev == NONE {
                        first[lc] = row;
                        step[slot] = 0;
                    } else if row - prev > u16::MAX as u32 {
                        splits.push((lc, slot, row));
                        step[slot] = 0;
                    } else {
                        step[slot] = (row - prev) as u16;
                    }
                });
                // the segments of each column, in column order (stable: slots stay ascending)
                splits.sort_by_key(|s| s.0);
                let mut wide = splits.iter().peekable();
                for lc in 0..c1 - c0 {
                    let (a, b) = (
                        ip[c0 + lc] as usize - tile_base,
                        ip[c0 + lc + 1] as usize - tile_base,
                    );
                    if a == b {
                        seg_counts.push(0);
                        continue;
                    }
                    let (mut start, mut base, mut n) = (a, first[lc], 1u32);
                    while let Some(&(_, slot, row)) = wide.next_if(|s| s.0 == lc) {
                        segs.push((base, (slot - start) as u32));
                        (start, base, n) = (slot, row, n + 1);
                    }
                    segs.push((base, (b - start) as u32));
                    seg_counts.push(n);
                }
            }
            Ok((seg_counts, segs))
        })?;
        Self::from_segments(n_rows, self.n_cols, blocks, step, value)
    }
}

/// Where a row's reading stands: segment, next entry, and the column before that entry.
#[derive(Debug, Clone, Copy)]
pub(crate) struct CompactCursor {
    seg: u32,
    k: u32,
    col: u32,
}

impl RowSource for CompactCsr {
    type Value = f32;
    type Cursor = CompactCursor;

    fn n_rows(&self) -> usize {
        CompactCsr::n_rows(self)
    }

    fn nnz(&self) -> usize {
        CompactCsr::nnz(self)
    }

    fn seek(&self, row: usize, col: usize) -> CompactCursor {
        let seg = self.seg_ptr[row];
        let mut cur = if seg < self.seg_ptr[row + 1] {
            CompactCursor {
                seg,
                k: self.seg_off[seg as usize],
                col: self.seg_base[seg as usize],
            }
        } else {
            CompactCursor { seg, k: 0, col: 0 }
        };
        self.take_below(row, &mut cur, col, |_, _| {});
        cur
    }

    #[inline(always)]
    fn take_below(
        &self,
        row: usize,
        cur: &mut CompactCursor,
        end: usize,
        mut f: impl FnMut(usize, f32),
    ) {
        let seg_end = self.seg_ptr[row + 1];
        while cur.seg < seg_end {
            let k_end = self.seg_off[cur.seg as usize + 1];
            while cur.k < k_end {
                let c = cur.col + self.step[cur.k as usize] as u32;
                if c as usize >= end {
                    return;
                }
                f(c as usize, self.value[cur.k as usize]);
                (cur.col, cur.k) = (c, cur.k + 1);
            }
            cur.seg += 1;
            if cur.seg < seg_end {
                cur.col = self.seg_base[cur.seg as usize];
            }
        }
    }
}

impl CompactProjector {
    /// Assembles `A` for `scan` on `grid` straight into compact form (no `f64` matrix is made).
    ///
    /// # Errors
    /// As [`SparseProjector::build`]; and [`Error::InvalidOption`] naming the first weight
    /// (value, row, column) that is not in `f32`'s normal range, which happens for pixel sizes
    /// below about `1e-28` or above `1e38`.
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::{Detector, FanBeam, ImageGrid};
    /// use tomocal::projector::CompactProjector;
    /// use tomocal::{Error, LinearOperator, Par};
    /// let scan = |r| FanBeam::from_degrees(&[0.0, 90.0], r, Detector::arc(9, 0.5).unwrap()).unwrap();
    /// let a = CompactProjector::build(ImageGrid::square(8)?, &scan(20.0), Par::Seq)?;
    /// assert_eq!((a.nrows(), a.ncols()), (18, 64));
    /// // pixels of 1e-40: the lengths would be f32 subnormals, and the error names one
    /// let tiny = ImageGrid::new(8, 8, 1e-40)?;
    /// let e = CompactProjector::build(tiny, &scan(1e-38), Par::Seq).unwrap_err();
    /// assert!(matches!(e, Error::InvalidOption { option: "compact weights", .. }), "{e}");
    /// assert!(e.to_string().contains("1e-40 at row 4, column 4"), "{e}");
    /// # Ok::<(), tomocal::Error>(())
    /// ```
    pub fn build(grid: ImageGrid, scan: &FanBeam, par: Par) -> Result<Self> {
        scan.validate_for(&grid)?;
        SparseProjector::check_sizes(&grid, scan.data_len())?;
        let kernel = ViewProjector::new(grid, *scan.detector())?;
        let views = scan.views();
        Self::assemble(
            grid,
            scan.n_views(),
            scan.n_rays(),
            |i| kernel.rays(&views[i]),
            par,
        )
    }

    /// Assembles `A` for a flat-detector scan in vector form, straight into compact form.
    ///
    /// # Errors
    /// As [`CompactProjector::build`].
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::{Detector, FanBeam, ImageGrid, VecScan};
    /// use tomocal::projector::{CompactProjector, SparseProjector};
    /// use tomocal::{LinearOperator, Par};
    /// let grid = ImageGrid::square(8)?;
    /// let scan = FanBeam::from_degrees(&[10.0, 100.0], 20.0, Detector::flat(11, 1.0, 30.0)?)?;
    /// let vec = VecScan::from_fan_beam(&scan)?;
    /// let a = CompactProjector::from_vec_scan(grid, &vec, Par::Seq)?;
    /// let b = SparseProjector::from_vec_scan(grid, &vec, Par::Seq)?;
    /// let (x, mut ya, mut yb) = (vec![1.0; 64], vec![0.0; 22], vec![0.0; 22]);
    /// a.apply(&x, &mut ya, Par::Seq);
    /// b.apply(&x, &mut yb, Par::Seq);
    /// assert!(ya.iter().zip(&yb).all(|(u, v)| (u - v).abs() <= 6e-8 * v + 1e-12));
    /// # Ok::<(), tomocal::Error>(())
    /// ```
    pub fn from_vec_scan(grid: ImageGrid, scan: &VecScan, par: Par) -> Result<Self> {
        scan.validate_for(&grid)?;
        SparseProjector::check_sizes(&grid, scan.data_len())?;
        Self::assemble(
            grid,
            scan.n_views(),
            scan.n_pixels(),
            |i| scan.view_rays(i),
            par,
        )
    }

    /// The two passes of [`SparseProjector`]'s assembly, the second writing compact rows.
    fn assemble(
        grid: ImageGrid,
        n_views: usize,
        n_rays: usize,
        rays_of: impl Fn(usize) -> Vec<Ray> + Sync,
        par: Par,
    ) -> Result<Self> {
        let frame = GridFrame::new(&grid);
        let (counts, nnz) = row_counts(&frame, Kernel::LineIntersection, n_views, &rays_of, par)?;
        let matrix = CompactCsr::encode_blocks(grid.len(), &counts, nnz, par, |i, enc| {
            let mut result = Ok(());
            sorted_rows(
                &frame,
                Kernel::LineIntersection,
                &rays_of(i),
                &counts[i],
                |cols, vals| {
                    if result.is_ok() {
                        result = enc.push_row(cols, vals);
                    }
                },
            );
            result
        })?;
        Ok(Self {
            matrix,
            transpose: None,
            n_views,
            n_rays,
        })
    }

    /// The compact form of an assembled `f64` matrix (and of its transpose, when it has one):
    /// the same nonzeros with `f32` weights.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] naming the first weight not in `f32`'s normal range, and
    /// [`Error::Allocation`] when the arrays do not fit in memory.
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::{Detector, FanBeam, ImageGrid};
    /// use tomocal::projector::{CompactProjector, SparseProjector};
    /// use tomocal::{LinearOperator, Par};
    /// let grid = ImageGrid::square(8)?;
    /// let scan = FanBeam::from_degrees(&[10.0, 100.0], 20.0, Detector::arc(11, 0.8)?)?;
    /// let exact = SparseProjector::build(grid, &scan, Par::Seq)?;
    /// let compact = CompactProjector::from_sparse(&exact, Par::Seq)?;
    /// // the same matrix as assembling it compactly
    /// let direct = CompactProjector::build(grid, &scan, Par::Seq)?;
    /// let x: Vec<f64> = (0..64).map(|i| (i % 3) as f64 - 1.0).collect();
    /// let (mut a, mut b) = (vec![0.0; 22], vec![0.0; 22]);
    /// compact.apply(&x, &mut a, Par::Seq);
    /// direct.apply(&x, &mut b, Par::Seq);
    /// assert_eq!(a, b);
    /// # Ok::<(), tomocal::Error>(())
    /// ```
    pub fn from_sparse(sparse: &SparseProjector, par: Par) -> Result<Self> {
        let m = sparse.matrix();
        let ip = m.indptr();
        let n_rays = sparse.n_rays();
        let matrix = CompactCsr::from_csr(
            m.cols(),
            ip.raw_storage(),
            m.indices(),
            m.data(),
            n_rays,
            par,
        )?;
        // the same weights as A's, so only an allocation can fail here
        let transpose = match sparse.stored_transpose() {
            None => None,
            Some(t) => Some(CompactCsr::from_csr(
                m.rows(),
                &t.indptr,
                &t.rows,
                &t.values,
                4096,
                par,
            )?),
        };
        Ok(Self {
            matrix,
            transpose,
            n_views: sparse.n_views(),
            n_rays,
        })
    }

    /// The same operator with `A^T` stored as well (compactly, the same `f32` weights), built in
    /// `O(nnz + rows)`: the adjoint then gathers, one dot product per pixel, instead of
    /// scattering into per-thread partial images. The results do not depend on the thread count.
    ///
    /// # Errors
    /// [`Error::Allocation`] when the transpose does not fit in memory.
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::{Detector, FanBeam, ImageGrid};
    /// use tomocal::projector::CompactProjector;
    /// use tomocal::{LinearOperator, Par};
    /// let grid = ImageGrid::square(8)?;
    /// let scan = FanBeam::from_degrees(&[10.0, 100.0], 20.0, Detector::arc(11, 0.8)?)?;
    /// let plain = CompactProjector::build(grid, &scan, Par::Seq)?;
    /// let fast = plain.clone().with_transpose(Par::Seq)?;
    /// assert!(fast.storage_bytes() > plain.storage_bytes());
    /// let y: Vec<f64> = (0..22).map(|i| i as f64).collect();
    /// let (mut a, mut b) = (vec![0.0; 64], vec![0.0; 64]);
    /// plain.apply_adjoint(&y, &mut a, Par::Seq);
    /// fast.apply_adjoint(&y, &mut b, Par::Seq);
    /// assert!(a.iter().zip(&b).all(|(u, v)| (u - v).abs() < 1e-12 * v.abs().max(1.0)));
    /// # Ok::<(), tomocal::Error>(())
    /// ```
    pub fn with_transpose(mut self, par: Par) -> Result<Self> {
        if self.transpose.is_none() {
            self.transpose = Some(self.matrix.transpose(par)?);
        }
        Ok(self)
    }

    /// Number of stored nonzeros (those of the `f64` matrix: the same entries).
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::{Detector, FanBeam, ImageGrid};
    /// use tomocal::projector::CompactProjector;
    /// use tomocal::Par;
    /// // the central ray of a view at 0 degrees crosses the 8 x 8 image over one column
    /// let scan = FanBeam::from_degrees(&[0.0], 20.0, Detector::arc(1, 0.5)?)?;
    /// let a = CompactProjector::build(ImageGrid::square(8)?, &scan, Par::Seq)?;
    /// assert_eq!(a.nnz(), 8);
    /// # Ok::<(), tomocal::Error>(())
    /// ```
    pub fn nnz(&self) -> usize {
        self.matrix.nnz()
    }

    /// Bytes held by the matrix (and its transpose, when stored): 6 per nonzero, 12 per row with
    /// entries (4 per empty one) and 8 per extra segment, plus 8, for each of the two.
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::{Detector, FanBeam, ImageGrid};
    /// use tomocal::projector::CompactProjector;
    /// use tomocal::Par;
    /// let scan = FanBeam::from_degrees(&[0.0], 20.0, Detector::arc(1, 0.5)?)?;
    /// let a = CompactProjector::build(ImageGrid::square(8)?, &scan, Par::Seq)?;
    /// // 8 nonzeros in one row of one segment: 8 * 6 + (2 + 1 + 2) * 4 bytes
    /// assert_eq!(a.storage_bytes(), 68);
    /// # Ok::<(), tomocal::Error>(())
    /// ```
    pub fn storage_bytes(&self) -> usize {
        self.matrix.bytes() + self.transpose.as_ref().map_or(0, CompactCsr::bytes)
    }
}

impl LinearOperator for CompactProjector {
    fn nrows(&self) -> usize {
        self.matrix.n_rows()
    }

    fn ncols(&self) -> usize {
        self.matrix.n_cols
    }

    #[track_caller]
    fn apply(&self, x: &[f64], out: &mut [f64], par: Par) {
        check_len("x", self.ncols(), x.len());
        check_len("out", self.nrows(), out.len());
        super::for_each_view(out, self.n_rays, par, |i, o| {
            for (j, v) in o.iter_mut().enumerate() {
                *v = self.matrix.row_dot(i * self.n_rays + j, x);
            }
        });
    }

    #[track_caller]
    fn apply_adjoint(&self, y: &[f64], out: &mut [f64], par: Par) {
        check_len("y", self.nrows(), y.len());
        check_len("out", self.ncols(), out.len());
        let Some(t) = &self.transpose else {
            let p = self.n_rays;
            deterministic_adjoint(self.n_views, out, par, |i, buf| {
                for (j, &w) in y[i * p..(i + 1) * p].iter().enumerate() {
                    if w != 0.0 {
                        self.matrix
                            .for_each_in_row(i * p + j, |c, v| buf[c] += w * f64::from(v));
                    }
                }
            });
            return;
        };
        match par {
            Par::Seq => out
                .iter_mut()
                .enumerate()
                .for_each(|(j, o)| *o = t.row_dot(j, y)),
            Par::Rayon(_) => out
                .par_iter_mut()
                .with_min_len(256)
                .enumerate()
                .for_each(|(j, o)| *o = t.row_dot(j, y)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Detector;
    use crate::linop::adjoint_defect;
    use crate::projector::transpose::tests::random_csr;
    use rand::{Rng, SeedableRng};
    use sprs::CsMatI;

    /// The rows of `m` decoded, as a CSR matrix with f32 weights.
    fn decoded(m: &CompactCsr) -> CsMatI<f32, u32> {
        let mut indptr = vec![0u32];
        let (mut idx, mut val) = (Vec::new(), Vec::new());
        for r in 0..m.n_rows() {
            m.for_each_in_row(r, |c, v| {
                idx.push(c as u32);
                val.push(v);
            });
            indptr.push(idx.len() as u32);
        }
        CsMatI::new((m.n_rows(), m.n_cols), indptr, idx, val)
    }

    fn compact_of(m: &CsMatI<f64, u32>, rows_per_block: usize, par: Par) -> CompactCsr {
        let ip = m.indptr();
        CompactCsr::from_csr(
            m.cols(),
            ip.raw_storage(),
            m.indices(),
            m.data(),
            rows_per_block,
            par,
        )
        .unwrap()
    }

    fn as_f32(m: &CsMatI<f64, u32>) -> CsMatI<f32, u32> {
        m.map(|&v| v as f32)
    }

    #[test]
    fn steps_split_exactly_past_u16_max() {
        let m = u16::MAX as u32;
        let cols = [3, 4, 4 + m, 5 + 2 * m, 6 + 2 * m, 7 + 2 * m + m + 1];
        let (mut step, mut segs) = ([9u16; 6], Vec::new());
        assert_eq!(encode_steps(&cols, &mut step, &mut segs), 3);
        assert_eq!(step, [0, 1, u16::MAX, 0, 1, 0]);
        assert_eq!(segs, [(3, 3), (5 + 2 * m, 2), (7 + 3 * m + 1, 1)]);
        assert_eq!(encode_steps(&[], &mut step, &mut segs), 0);
    }

    #[test]
    fn weights_outside_f32_are_errors_naming_the_entry() {
        assert_eq!(to_f32(-1.5, 0, 0), Ok(-1.5));
        assert_eq!(to_f32(0.0, 0, 0), Ok(0.0));
        for v in [1e39, -1e39, 1e-39, 1e-300, f64::NAN, f64::INFINITY] {
            let e = to_f32(v, 7, 11).unwrap_err();
            assert!(e.to_string().contains("at row 7, column 11"), "{e}");
        }
        // a whole matrix: pixels of 1e-40 give weights below f32's normal range
        let grid = ImageGrid::new(6, 6, 1e-40).unwrap();
        let scan =
            FanBeam::from_degrees(&[0.0, 90.0], 1e-38, Detector::arc(5, 0.5).unwrap()).unwrap();
        let exact = SparseProjector::build(grid, &scan, Par::Seq).unwrap();
        let (r, c, v) = exact
            .matrix()
            .iter()
            .next()
            .map(|(v, (r, c))| (r, c, *v))
            .unwrap();
        let e = CompactProjector::from_sparse(&exact, Par::rayon(0)).unwrap_err();
        assert!(matches!(
            e,
            Error::InvalidOption {
                option: "compact weights",
                ..
            }
        ));
        assert!(
            e.to_string()
                .contains(&format!("{v:e} at row {r}, column {c}")),
            "{e}"
        );
    }

    #[test]
    fn encoding_round_trips_with_segments_for_wide_steps() {
        // 200000 columns at density 3e-5: most steps exceed u16::MAX and start a segment
        for (n_rows, n_cols, density) in [(50, 200_000, 3e-5), (30, 40, 0.3), (5, 70_000, 1e-3)] {
            let m = random_csr(n_rows, n_cols, density, n_cols as u64);
            for (per, par) in [(1, Par::Seq), (7, Par::rayon(0)), (1000, Par::Seq)] {
                let c = compact_of(&m, per, par);
                assert_eq!(decoded(&c), as_f32(&m));
                let nonempty = (0..n_rows)
                    .filter(|&r| m.outer_view(r).unwrap().nnz() > 0)
                    .count();
                let wide = m
                    .outer_iterator()
                    .map(|row| {
                        row.indices()
                            .windows(2)
                            .filter(|w| w[1] - w[0] > 65535)
                            .count()
                    })
                    .sum::<usize>();
                assert_eq!(c.seg_base.len(), nonempty + wide);
                assert_eq!(
                    c.bytes(),
                    6 * m.nnz() + 4 * (n_rows + 1 + 2 * (nonempty + wide) + 1)
                );
            }
        }
    }

    #[test]
    fn compact_transpose_is_sprs_transpose_for_any_tiles_and_groups() {
        for (seed, (n_rows, n_cols, density)) in [
            (40, 50, 0.2),
            (90_000, 3, 4e-5),
            (1, 9, 0.9),
            (60, 300, 0.05),
            (3, 3, 0.0),
        ]
        .into_iter()
        .enumerate()
        {
            let m = random_csr(n_rows, n_cols, density, 10 + seed as u64);
            let want = as_f32(&m).transpose_view().to_csr();
            let c = compact_of(&m, 16, Par::Seq);
            for tile in [1, 2, 7, 64, 10_000] {
                for groups in [1, 2, 3, 8] {
                    for par in [Par::Seq, Par::rayon(0)] {
                        let t = c.transpose_with(tile, groups, par).unwrap();
                        assert_eq!(
                            decoded(&t),
                            want,
                            "{n_rows}x{n_cols} tile {tile} groups {groups}"
                        );
                        // the same arrays as encoding sprs' transpose directly
                        let w = want.map(|&v| f64::from(v));
                        assert_eq!(t, compact_of(&w, 5, Par::Seq));
                    }
                }
            }
        }
    }

    fn phantom(n: usize) -> Vec<f64> {
        let p = crate::phantom::Phantom::modified_shepp_logan();
        let grid = ImageGrid::square(n).unwrap();
        p.rasterize(&grid, crate::phantom::Frame::default(), 2)
            .unwrap()
    }

    /// `|got - want| <= 2^-24 * bound + tiny` entry by entry, where `bound = |A| |x|`.
    fn within_f32_rounding(got: &[f64], want: &[f64], bound: &[f64]) {
        for (i, ((g, w), b)) in got.iter().zip(want).zip(bound).enumerate() {
            let tol = (2f64.powi(-24) + 1e-13) * b + 1e-300;
            assert!((g - w).abs() <= tol, "entry {i}: {g} vs {w} (bound {b})");
        }
    }

    #[test]
    fn products_are_the_f64_matrix_to_f32_rounding_and_thread_count_free() {
        let grid = ImageGrid::square(40).unwrap();
        let angles: Vec<f64> = (0..30).map(|k| 12.0 * k as f64 + 0.4).collect();
        for det in [
            Detector::arc(57, 0.8).unwrap(),
            Detector::flat(60, 1.0, 80.0).unwrap(),
        ] {
            let scan = FanBeam::from_degrees(&angles, 80.0, det).unwrap();
            let exact = SparseProjector::build(grid, &scan, Par::Seq)
                .unwrap()
                .with_transpose(Par::Seq)
                .unwrap();
            let plain = CompactProjector::build(grid, &scan, Par::rayon(0)).unwrap();
            let fast = plain.clone().with_transpose(Par::Seq).unwrap();
            // from_sparse gives the same arrays, the transpose included
            let conv = CompactProjector::from_sparse(&exact, Par::rayon(0)).unwrap();
            assert_eq!(conv.matrix, plain.matrix);
            assert_eq!(conv.transpose, fast.transpose);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
            let x_signed: Vec<f64> = (0..grid.len())
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let y_signed: Vec<f64> = (0..exact.nrows())
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let abs = |v: &[f64]| v.iter().map(|e| e.abs()).collect::<Vec<_>>();
            for x in [phantom(40), x_signed] {
                let (mut want, mut bound, mut got) = (
                    vec![0.0; exact.nrows()],
                    vec![0.0; exact.nrows()],
                    vec![0.0; exact.nrows()],
                );
                exact.apply(&x, &mut want, Par::Seq);
                exact.apply(&abs(&x), &mut bound, Par::Seq);
                plain.apply(&x, &mut got, Par::Seq);
                within_f32_rounding(&got, &want, &bound);
                let mut par = vec![0.0; got.len()];
                for threads in [1, 2, 3] {
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()
                        .unwrap();
                    pool.install(|| fast.apply(&x, &mut par, Par::rayon(0)));
                    assert_eq!(par, got);
                }
            }
            let mut y_exact = vec![0.0; exact.nrows()];
            exact.apply(&phantom(40), &mut y_exact, Par::Seq);
            for y in [y_exact, y_signed] {
                let n = grid.len();
                let (mut want, mut bound) = (vec![0.0; n], vec![0.0; n]);
                exact.apply_adjoint(&y, &mut want, Par::Seq);
                exact.apply_adjoint(&abs(&y), &mut bound, Par::Seq);
                let (mut scatter, mut gather) = (vec![0.0; n], vec![0.0; n]);
                plain.apply_adjoint(&y, &mut scatter, Par::Seq);
                fast.apply_adjoint(&y, &mut gather, Par::Seq);
                within_f32_rounding(&scatter, &want, &bound);
                within_f32_rounding(&gather, &want, &bound);
                let mut par = vec![0.0; n];
                for threads in [1, 2, 3] {
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()
                        .unwrap();
                    pool.install(|| plain.apply_adjoint(&y, &mut par, Par::rayon(0)));
                    assert_eq!(par, scatter);
                    pool.install(|| fast.apply_adjoint(&y, &mut par, Par::rayon(0)));
                    assert_eq!(par, gather);
                }
            }
            let x = phantom(40);
            let y: Vec<f64> = (0..exact.nrows()).map(|i| (i % 13) as f64 - 6.0).collect();
            for op in [&plain, &fast] {
                assert!(adjoint_defect(op, &x, &y, Par::Seq) < 1e-13);
            }
        }
    }

    #[test]
    fn wide_images_and_many_rays_need_segments_and_still_agree() {
        // A: an image 70000 pixels wide, 2 high: a steep ray's step between the two pixel rows
        // is about 70000 > u16::MAX. A^T: 70000 rays per view over a 3-radian fan, of which a
        // 4 x 4 image 40 away takes 5%: a pixel's rays in consecutive views are over 65535 apart.
        let cases = [
            (
                ImageGrid::new(70_000, 2, 1.0).unwrap(),
                Detector::arc(5, 1e-5).unwrap(),
                1e5,
            ),
            (
                ImageGrid::square(4).unwrap(),
                Detector::arc(70_000, 3.0).unwrap(),
                40.0,
            ),
        ];
        for (case, (grid, det, r)) in cases.into_iter().enumerate() {
            let scan = FanBeam::from_degrees(&[80.0, 95.0, 100.0], r, det).unwrap();
            let exact = SparseProjector::build(grid, &scan, Par::Seq).unwrap();
            let c = CompactProjector::build(grid, &scan, Par::Seq)
                .unwrap()
                .with_transpose(Par::Seq)
                .unwrap();
            let t = c.transpose.as_ref().unwrap();
            // segments beyond one per non-empty row: the wide steps
            let extra = |m: &CompactCsr| {
                let nonempty = (0..m.n_rows())
                    .filter(|&r| m.seg_ptr[r + 1] > m.seg_ptr[r])
                    .count();
                m.seg_base.len() - nonempty
            };
            let (extra_a, extra_t) = (extra(&c.matrix), extra(t));
            assert!(
                if case == 0 { extra_a > 0 } else { extra_t > 0 },
                "case {case}: {extra_a} {extra_t}"
            );
            assert_eq!(decoded(&c.matrix), as_f32(exact.matrix()));
            assert_eq!(decoded(t), as_f32(exact.matrix()).transpose_view().to_csr());
            assert_eq!(t.n_rows(), grid.len());
        }
    }
}
