//! The transpose of a sparse matrix in `O(nnz + rows)`: a counting sort of the entries by column,
//! done column tile by column tile with one cursor per row.
//!
//! A counting sort that scatters every entry to its column in one pass writes to a random place
//! in memory per entry: for a projector, every view touches every column, so the write positions
//! of all `n_cols` columns are live at once (about 128 bytes of cache lines per column, 128 MiB at
//! N = 1024) and nearly every write misses. Cutting the columns into tiles keeps only one tile's
//! write positions live (see `MAX_TILE` for the measured widths); the old code then found each row's part inside a tile by a binary search
//! over every row for every tile, `rows * tiles * log` work that grows like `N^3`. Here every row
//! keeps a cursor that moves on from tile to tile (a row's columns are ascending), so a tile costs
//! one visit per row plus its entries, and the number of tiles is capped at half the mean row
//! length: at most `nnz / 2 + rows` row visits in all, whatever the size.
//!
//! Within a column the rows come out ascending because the rows are visited in order. The
//! columns are split into contiguous groups (one per worker with `Par::Rayon`) that fill disjoint
//! parts of the output; the result is the unique transpose, so it does not depend on the split
//! or the thread count.

use crate::error::Result;
use crate::limits::{refilled, with_capacity, ZeroBits};
use faer::Par;
use rayon::prelude::*;

/// Rows with ascending columns, read through one cursor per row.
pub(crate) trait RowSource: Sync {
    /// The stored weight.
    type Value: Copy + Send + Sync;
    /// Where a row's reading stands.
    type Cursor: Copy + Send + Sync;
    fn n_rows(&self) -> usize;
    fn nnz(&self) -> usize;
    /// The cursor of `row` at its first entry with column `>= col`.
    fn seek(&self, row: usize, col: usize) -> Self::Cursor;
    /// Calls `f(column, value)` for the entries of `row` from `cur` on whose column is below
    /// `end`, and leaves `cur` at the first entry not taken.
    fn take_below(
        &self,
        row: usize,
        cur: &mut Self::Cursor,
        end: usize,
        f: impl FnMut(usize, Self::Value),
    );
}

/// The widest tile: its write positions (two cache lines per column, rows and values) take about
/// 16 MiB, half the shared L3 of the project's machine. Measured (one thread, a loaded machine,
/// the test problem with 180 views): at N = 1024, 8 tiles of this width took 8.5-9.9 s against
/// 10.3-12.9 s for 32768 columns, 11.7 s for 8192 and 13.0 s for one pass over all columns, and
/// 2048 columns (256 KiB, in L2) was 1.5-2.2x slower at N = 256 and 512 than 32768 or more:
/// every row is then visited 16-64 times as often, and each visit starts with a cache miss on
/// the row's next entries.
pub(crate) const MAX_TILE: usize = 131_072;

/// The narrowest tile (its write positions fit a core's L2), for small images.
pub(crate) const MIN_TILE: usize = 2048;

/// How many columns a tile has: a quarter of the columns, clamped to
/// [`MIN_TILE`]`..=`[`MAX_TILE`], or more when there would be more tiles than half the mean row
/// length (so that the row visits, `rows * tiles`, stay below `nnz / 2 + rows`). Measured with
/// reused memory on the test problem (`docs/benchmarks.md`): a quarter rather than an eighth took
/// 10% less at N = 256 (234-237 against 260-267 ms on one thread, 135-142 against 156-174 on
/// two), 10% less at N = 128 on one thread, about the same at N = 512; N = 64 and 1024 get the
/// same tiles either way.
pub(crate) fn tile_width(n_rows: usize, n_cols: usize, nnz: usize) -> usize {
    let max_tiles = (nnz / (2 * n_rows.max(1))).max(1);
    let width = (n_cols / 4).clamp(MIN_TILE, MAX_TILE);
    let tiles = n_cols.div_ceil(width).clamp(1, max_tiles);
    n_cols.div_ceil(tiles).max(1)
}

/// Splits the columns `0..n_cols` into at most `groups` contiguous ranges with about equal
/// numbers of entries (`col_ptr` is the transpose's pointer array).
pub(crate) fn column_groups(col_ptr: &[u32], groups: usize) -> Vec<(usize, usize)> {
    let n_cols = col_ptr.len() - 1;
    let nnz = col_ptr[n_cols] as u64;
    let groups = groups.max(1) as u64;
    let mut out = Vec::new();
    let mut start = 0;
    for g in 1..=groups {
        let end = if g == groups {
            n_cols
        } else {
            // the first column boundary at or past g/groups of the entries
            let target = nnz * g / groups;
            col_ptr
                .partition_point(|&p| (p as u64) < target)
                .min(n_cols)
        };
        if end > start {
            out.push((start, end));
            start = end;
        }
    }
    if out.is_empty() {
        out.push((0, n_cols));
    }
    out
}

/// The number of groups to use: one for `Seq`, one per worker of the current rayon pool.
pub(crate) fn group_count(par: Par) -> usize {
    match par {
        Par::Seq => 1,
        Par::Rayon(_) => rayon::current_num_threads(),
    }
}

/// Runs `fill(g0, g1, state, scanner)` for each column group `g0..g1` with its own state, in
/// parallel for `Par::Rayon`, with a [`TileScanner`] whose cursors stand at column `g0`; returns
/// the groups' results in order, or the first error in group order.
pub(crate) fn for_each_group<S, G, R, F>(
    src: &S,
    jobs: Vec<(usize, usize, G)>,
    par: Par,
    fill: F,
) -> Result<Vec<R>>
where
    S: RowSource,
    G: Send,
    R: Send,
    F: Fn(usize, usize, G, &mut TileScanner<'_, S>) -> Result<R> + Sync,
{
    let run = |(g0, g1, state): (usize, usize, G)| -> Result<R> {
        let mut scanner = TileScanner::at(src, g0)?;
        fill(g0, g1, state, &mut scanner)
    };
    let results: Vec<Result<R>> = match par {
        Par::Seq => jobs.into_iter().map(run).collect(),
        Par::Rayon(_) => jobs.into_par_iter().map(run).collect(),
    };
    results.into_iter().collect()
}

/// One cursor per row of a [`RowSource`], all at or past one column.
pub(crate) struct TileScanner<'a, S: RowSource> {
    src: &'a S,
    cursors: Vec<S::Cursor>,
}

impl<'a, S: RowSource> TileScanner<'a, S> {
    fn at(src: &'a S, col: usize) -> Result<Self> {
        let mut cursors = with_capacity(src.n_rows(), "transpose row cursors")?;
        cursors.extend((0..src.n_rows()).map(|r| src.seek(r, col)));
        Ok(Self { src, cursors })
    }

    /// Calls `f(row, column, value)` for every entry whose column is below `end` and not yet
    /// visited, rows ascending (and within a row, columns ascending).
    #[inline]
    pub(crate) fn scan(&mut self, end: usize, mut f: impl FnMut(usize, usize, S::Value)) {
        for (row, cur) in self.cursors.iter_mut().enumerate() {
            self.src.take_below(row, cur, end, |c, v| f(row, c, v));
        }
    }
}

/// A CSR matrix with `u32` column indices (the f64 projector's storage) as a row source.
pub(crate) struct Csr<'a, V> {
    pub indptr: &'a [u32],
    pub indices: &'a [u32],
    pub values: &'a [V],
}

impl<V: Copy + Send + Sync> RowSource for Csr<'_, V> {
    type Value = V;
    type Cursor = u32;

    fn n_rows(&self) -> usize {
        self.indptr.len() - 1
    }

    fn nnz(&self) -> usize {
        self.indices.len()
    }

    fn seek(&self, row: usize, col: usize) -> u32 {
        let (a, b) = (self.indptr[row] as usize, self.indptr[row + 1] as usize);
        (a + self.indices[a..b].partition_point(|&c| (c as usize) < col)) as u32
    }

    #[inline(always)]
    fn take_below(&self, row: usize, cur: &mut u32, end: usize, mut f: impl FnMut(usize, V)) {
        let stop = self.indptr[row + 1] as usize;
        let mut k = *cur as usize;
        while k < stop {
            let c = self.indices[k] as usize;
            if c >= end {
                break;
            }
            f(c, self.values[k]);
            k += 1;
        }
        *cur = k as u32;
    }
}

/// A transposed CSR matrix: for every column of the original, its rows (ascending) and values.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct CsrTranspose<V> {
    pub indptr: Vec<u32>,
    pub rows: Vec<u32>,
    pub values: Vec<V>,
}

/// The transpose's pointer array: entries per column, accumulated (`cols` yields every entry's
/// column once). The caller guarantees `nnz <= u32::MAX`.
pub(crate) fn column_pointers(
    n_cols: usize,
    cols: impl Iterator<Item = usize>,
) -> Result<Vec<u32>> {
    let mut indptr = crate::limits::filled(n_cols + 1, 0u32, "transpose pointers")?;
    for c in cols {
        indptr[c + 1] += 1;
    }
    for j in 0..n_cols {
        indptr[j + 1] += indptr[j];
    }
    Ok(indptr)
}

/// The transpose of `src` (whose columns are `0..n_cols`) in CSR form with `u32` row indices,
/// `tile` columns per tile and at most `groups` column groups (see the module docs), written
/// into the memory of `spare` (see [`refilled`]; the default: fresh memory).
pub(crate) fn transpose_csr<S: RowSource>(
    src: &S,
    indptr: Vec<u32>,
    tile: usize,
    groups: usize,
    par: Par,
    spare: CsrTranspose<S::Value>,
) -> Result<CsrTranspose<S::Value>>
where
    S::Value: ZeroBits,
{
    let nnz = src.nnz();
    // fresh memory comes zeroed by the allocator: the groups' fill takes its page faults
    let mut rows = refilled(spare.rows, nnz, "transpose row indices")?;
    let mut values = refilled(spare.values, nnz, "transpose values")?;
    let ranges = column_groups(&indptr, groups);
    let mut jobs = Vec::with_capacity(ranges.len());
    let (mut rows_rest, mut values_rest) = (&mut rows[..], &mut values[..]);
    for &(g0, g1) in &ranges {
        let len = (indptr[g1] - indptr[g0]) as usize;
        let (r, r_rest) = std::mem::take(&mut rows_rest).split_at_mut(len);
        let (v, v_rest) = std::mem::take(&mut values_rest).split_at_mut(len);
        (rows_rest, values_rest) = (r_rest, v_rest);
        jobs.push((g0, g1, (r, v)));
    }
    let indptr_ref = &indptr;
    for_each_group(src, jobs, par, |g0, g1, (out_rows, out_values), scanner| {
        let base = indptr_ref[g0];
        let mut next: Vec<u32> = with_capacity(tile.min(g1 - g0), "transpose write cursors")?;
        for c0 in (g0..g1).step_by(tile) {
            let c1 = (c0 + tile).min(g1);
            next.clear();
            next.extend(indptr_ref[c0..c1].iter().map(|&p| p - base));
            scanner.scan(c1, |row, col, v| {
                let slot = &mut next[col - c0];
                out_rows[*slot as usize] = row as u32; // rows fit in u32: checked by the caller
                out_values[*slot as usize] = v;
                *slot += 1;
            });
        }
        Ok(())
    })?;
    Ok(CsrTranspose {
        indptr,
        rows,
        values,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use sprs::CsMatI;

    /// A random CSR matrix with empty rows and columns, sorted unique columns per row.
    pub(crate) fn random_csr(
        n_rows: usize,
        n_cols: usize,
        density: f64,
        seed: u64,
    ) -> CsMatI<f64, u32> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut indptr = vec![0u32];
        let (mut indices, mut data) = (Vec::new(), Vec::new());
        for r in 0..n_rows {
            if r % 7 != 3 {
                for c in 0..n_cols {
                    if c % 11 != 5 && rng.random_bool(density) {
                        indices.push(c as u32);
                        data.push(rng.random_range(-2.0..2.0));
                    }
                }
            }
            indptr.push(indices.len() as u32);
        }
        CsMatI::new((n_rows, n_cols), indptr, indices, data)
    }

    fn transpose_of(
        m: &CsMatI<f64, u32>,
        tile: usize,
        groups: usize,
        par: Par,
    ) -> CsrTranspose<f64> {
        let ip = m.indptr();
        let src = Csr {
            indptr: ip.raw_storage(),
            indices: m.indices(),
            values: m.data(),
        };
        let indptr = column_pointers(m.cols(), m.indices().iter().map(|&c| c as usize)).unwrap();
        transpose_csr(&src, indptr, tile, groups, par, CsrTranspose::default()).unwrap()
    }

    #[test]
    fn transpose_equals_sprs_for_any_tiles_and_groups() {
        for (seed, (n_rows, n_cols, density)) in [
            (40, 50, 0.2),
            (1, 9, 0.9),
            (9, 1, 0.9),
            (60, 300, 0.05),
            (3, 3, 0.0),
        ]
        .into_iter()
        .enumerate()
        {
            let m = random_csr(n_rows, n_cols, density, seed as u64);
            let want = m.transpose_view().to_csr();
            let want = CsrTranspose {
                indptr: want.indptr().raw_storage().to_vec(),
                rows: want.indices().to_vec(),
                values: want.data().to_vec(),
            };
            for tile in [1, 2, 7, 64, 10_000] {
                for groups in [1, 2, 3, 8] {
                    for par in [Par::Seq, Par::rayon(0)] {
                        let got = transpose_of(&m, tile, groups, par);
                        assert_eq!(got, want, "{n_rows}x{n_cols} tile {tile} groups {groups}");
                    }
                }
            }
        }
    }

    #[test]
    fn tiles_are_capped_by_the_row_length_and_groups_cover_the_columns() {
        // long rows: a quarter of the columns, within MIN_TILE..=MAX_TILE
        assert_eq!(tile_width(1000, 1 << 22, 1000 * 5000), MAX_TILE);
        assert_eq!(tile_width(1000, 1 << 18, 1000 * 5000), 1 << 16);
        assert_eq!(tile_width(1000, 1 << 12, 1000 * 5000), MIN_TILE);
        // mean row length 6: at most 3 tiles, where 8 would be taken
        let w = tile_width(1000, 1 << 20, 1000 * 6);
        assert_eq!((1usize << 20).div_ceil(w), 3);
        assert_eq!(tile_width(0, 0, 0), 1);
        let ptr: Vec<u32> = (0..=100).map(|c| c * 3).collect();
        for groups in [1, 2, 3, 7, 200] {
            let g = column_groups(&ptr, groups);
            assert_eq!(g.first().unwrap().0, 0);
            assert_eq!(g.last().unwrap().1, 100);
            assert!(g.windows(2).all(|w| w[0].1 == w[1].0));
            // about equal entries: within one column of the ideal share
            let share = 300 / groups.min(100);
            assert!(
                g.iter().all(|&(a, b)| (3 * (b - a)).abs_diff(share) <= 3),
                "{g:?}"
            );
            assert!(g.len() <= groups);
        }
    }
}
