//! The matrix-free adjoint in two phases and strips, without partial images.
//!
//! A ray-driven adjoint adds every piece of every ray to its pixel. Threads that share the image
//! would race, and private partial images per thread cost memory, their sum, and a result that
//! depends on how views were split. Here the pixels are split instead: a band of a walk is a row
//! for steep rays and a column for flat ones, so steep rays are scattered into the image and
//! flat rays into a transposed image (where their bands are rows too), each cut into strips of
//! rows that tasks own; a strip takes from every ray only its bands ([`Walk::walk_bands`] cuts a
//! walk at any band and gives the same pieces). The transposed sum is added at the end.
//!
//! So every pixel receives its pieces in one fixed order (steep rays by view and ray, then the
//! flat ones' sum), whatever the strips, the threads and the lanes: sequential, parallel, lanes
//! and scalar results are equal bit for bit. Each task computes its rays' walks itself (a ray's
//! slope alone tells its phase), which costs less than storing them.

use super::lanes;
use super::siddon::{GridFrame, Walk};
use crate::geometry::Ray;
use faer::Par;
use rayon::prelude::*;

/// Pixels up to which an image takes one strip per phase even in parallel.
const SMALL_IMAGE: usize = 128 * 128;

/// One ray to scatter: its walk (indexed in its phase's buffer, shifted to its strip) and its
/// weight times the pixel size.
#[derive(Clone, Copy)]
pub(crate) struct Scatter {
    pub walk: Walk,
    pub wh: f64,
}

/// `out = sum_v A_v^T y_v`, where view `v` has rays `rays_of(v)(j)`, `j < n_rays`, and
/// `y = [y_0, y_1, ..]` is view-major.
///
/// # Panics
/// If `out` is not the grid's length or `y` not `n_views * n_rays` long.
pub(crate) fn adjoint<F, R>(
    frame: &GridFrame,
    n_views: usize,
    n_rays: usize,
    rays_of: F,
    y: &[f64],
    out: &mut [f64],
    par: Par,
) where
    F: Fn(usize) -> R + Sync,
    R: Fn(usize) -> Ray,
{
    let lanes = lanes::Width::best();
    adjoint_in_strips(frame, n_views, n_rays, rays_of, y, out, par, lanes, None);
}

/// [`adjoint`] with the lanes' width given and, if given, `rows` rows per strip (tests).
#[allow(clippy::too_many_arguments)]
fn adjoint_in_strips<F, R>(
    frame: &GridFrame,
    n_views: usize,
    n_rays: usize,
    rays_of: F,
    y: &[f64],
    out: &mut [f64],
    par: Par,
    lanes: lanes::Width,
    rows: Option<usize>,
) where
    F: Fn(usize) -> R + Sync,
    R: Fn(usize) -> Ray,
{
    let (nx, ny) = (frame.nx, frame.ny);
    assert_eq!(out.len(), nx * ny, "image length");
    assert_eq!(y.len(), n_views * n_rays, "data length");
    out.fill(0.0);
    // One strip per phase sequentially; in parallel as many per phase as threads (rayon
    // balances the phases, which differ in size when most rays are steep or most are flat),
    // except on small images, where every strip task's walk set-up would outweigh its scatter.
    let strips = match par {
        Par::Rayon(n) if nx * ny > SMALL_IMAGE => n.get(),
        _ => 1,
    };
    let phase = |steep: bool, buf: &mut [f64], width: usize| {
        let height = buf.len() / width;
        let rows = rows.unwrap_or(height.div_ceil(strips)).max(1);
        let strip = |(s, chunk): (usize, &mut [f64])| {
            let mut sink = Sink::new(width, s * rows, chunk, lanes);
            for v in 0..n_views {
                let ray = rays_of(v);
                for (j, &w) in y[v * n_rays..(v + 1) * n_rays].iter().enumerate() {
                    let r = ray(j);
                    if w == 0.0 || Walk::is_steep(&r) != steep {
                        continue;
                    }
                    if let Some(walk) = Walk::new(frame, &r) {
                        let walk = if steep { walk } else { walk.transposed(nx, ny) };
                        sink.push(walk, w * frame.h);
                    }
                }
            }
            sink.finish();
        };
        match par {
            Par::Seq => buf.chunks_mut(rows * width).enumerate().for_each(strip),
            Par::Rayon(_) => buf.par_chunks_mut(rows * width).enumerate().for_each(strip),
        }
    };
    let mut transposed = vec![0.0; nx * ny];
    match par {
        Par::Seq => {
            phase(true, out, nx);
            phase(false, &mut transposed, ny);
        }
        Par::Rayon(_) => {
            rayon::join(
                || phase(true, out, nx),
                || phase(false, &mut transposed, ny),
            );
        }
    }
    add_transposed(out, &transposed, nx, ny, par);
}

/// Collects the rays of one strip in groups for the lanes (eight or four), in the order they
/// come.
struct Sink<'a> {
    width: usize,
    r0: usize,
    r1: usize,
    chunk: &'a mut [f64],
    group: [(Scatter, isize, isize); 8],
    len: usize,
    lanes: lanes::Width,
}

impl<'a> Sink<'a> {
    /// A sink for rows `r0..` of a buffer `width` pixels wide; `chunk` holds those rows.
    fn new(width: usize, r0: usize, chunk: &'a mut [f64], lanes: lanes::Width) -> Self {
        let empty = Scatter {
            walk: Walk::EMPTY,
            wh: 0.0,
        };
        Self {
            width,
            r0,
            r1: r0 + chunk.len() / width,
            chunk,
            group: [(empty, 0, 0); 8],
            len: 0,
            lanes,
        }
    }

    /// Adds a walk (indexed in the whole buffer) if any of its bands lies in the strip.
    #[inline]
    fn push(&mut self, mut walk: Walk, wh: f64) {
        let (b0, b1) = walk.bands_in_rows(self.width, self.r0, self.r1);
        if b0.max(walk.j0) >= b1.min(walk.j1) {
            return;
        }
        // indices relative to the chunk, which starts at row r0
        walk.base -= (self.r0 * self.width) as isize;
        self.group[self.len] = (Scatter { walk, wh }, b0, b1);
        self.len += 1;
        if self.len == self.lanes.lanes().max(4) {
            // SAFETY: bands b0..b1 are rows r0..r1 of the buffer, which `chunk` holds, and a
            // walk's cells lie inside its row (see `Sink::push`'s window)
            let group = &self.group[..self.len];
            unsafe { lanes::scatter_group(group, self.chunk, self.lanes) };
            self.len = 0;
        }
    }

    /// Scatters what is left (fewer than a group).
    fn finish(&mut self) {
        for (s, b0, b1) in &self.group[..self.len] {
            // SAFETY: as in `push`
            unsafe { lanes::scatter_bands(&s.walk, s.wh, *b0, *b1, self.chunk) };
        }
        self.len = 0;
    }
}

/// `out[r * nx + c] += t[c * ny + r]`, in blocks so that both sides stay in cache.
fn add_transposed(out: &mut [f64], t: &[f64], nx: usize, ny: usize, par: Par) {
    const B: usize = 32;
    let block = |(rb, rows): (usize, &mut [f64])| {
        let r0 = rb * B;
        let n_rows = rows.len() / nx;
        for c0 in (0..nx).step_by(B) {
            for dr in 0..n_rows {
                let r = r0 + dr;
                let row = &mut rows[dr * nx..(dr + 1) * nx];
                for c in c0..(c0 + B).min(nx) {
                    row[c] += t[c * ny + r];
                }
            }
        }
    };
    match par {
        Par::Seq => out.chunks_mut(B * nx).enumerate().for_each(block),
        Par::Rayon(_) => out.par_chunks_mut(B * nx).enumerate().for_each(block),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::ImageGrid;
    use crate::projector::lanes::tests::fans;
    use rand::{Rng, SeedableRng};

    /// The definition, one full walk per ray: steep rays into the image, flat ones into the
    /// transposed image, in ray order; then the transposed sum added.
    fn reference(frame: &GridFrame, rays: &[Ray], y: &[f64]) -> Vec<f64> {
        let (nx, ny) = (frame.nx, frame.ny);
        let (mut out, mut t) = (vec![0.0; nx * ny], vec![0.0; nx * ny]);
        for (ray, &w) in rays.iter().zip(y) {
            let Some(walk) = Walk::new(frame, ray).filter(|_| w != 0.0) else {
                continue;
            };
            let wh = w * frame.h;
            let (walk, buf) = if walk.rows_major {
                (walk, &mut out)
            } else {
                (walk.transposed(nx, ny), &mut t)
            };
            walk.walk(|pa, la, pb, lb| {
                buf[pa] += wh * la;
                buf[pb] += wh * lb;
            });
        }
        for r in 0..ny {
            for c in 0..nx {
                out[r * nx + c] += t[c * ny + r];
            }
        }
        out
    }

    #[test]
    fn strips_lanes_and_threads_give_the_reference_bit_for_bit() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        // fans on small grids, and one on a grid past SMALL_IMAGE, which takes a strip per
        // thread in parallel
        let big = ImageGrid::new(190, 131, 0.5).unwrap();
        // from (60, 80) towards the centre, +-0.5 rad: steep and flat rays
        let src = [60.0f64, 80.0];
        let big_rays: Vec<Ray> = (0..400)
            .map(|j| {
                let a = (-80.0f64).atan2(-60.0) - 0.5 + j as f64 / 400.0;
                Ray {
                    origin: src,
                    direction: [a.cos(), a.sin()],
                }
            })
            .collect();
        assert!(big.len() > SMALL_IMAGE);
        let steep = big_rays.iter().filter(|r| Walk::is_steep(r)).count();
        assert!(steep > 100 && steep < 300, "{steep} steep rays of 400");
        let cases = fans(13)
            .into_iter()
            .chain([(GridFrame::new(&big), big_rays)]);
        for (frame, rays) in cases {
            // zeros among the weights: skipped rays
            let y: Vec<f64> = (0..rays.len())
                .map(|_| {
                    if rng.random_bool(0.2) {
                        0.0
                    } else {
                        rng.random_range(-1.0..1.0)
                    }
                })
                .collect();
            let want = reference(&frame, &rays, &y);
            let n = rays.len();
            for width in lanes::Width::available() {
                for rows in [Some(1), Some(3), Some(17), None] {
                    for par in [Par::Seq, Par::rayon(0)] {
                        let mut got = vec![0.5; frame.nx * frame.ny];
                        pool.install(|| {
                            adjoint_in_strips(
                                &frame,
                                1,
                                n,
                                |_| |j| rays[j],
                                &y,
                                &mut got,
                                par,
                                width,
                                rows,
                            )
                        });
                        for (p, (a, b)) in got.iter().zip(&want).enumerate() {
                            assert_eq!(
                                a.to_bits(),
                                b.to_bits(),
                                "pixel {p} ({}x{}, {width:?}, rows {rows:?}): {a} vs {b}",
                                frame.nx,
                                frame.ny
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn cut_walks_emit_the_full_walks_pieces() {
        for (frame, rays) in fans(17) {
            for ray in &rays {
                let Some(walk) = Walk::new(&frame, ray) else {
                    continue;
                };
                let mut full = Vec::new();
                walk.walk(|pa, la, pb, lb| full.push((pa, la.to_bits(), pb, lb.to_bits())));
                for step in [1, 2, 5] {
                    let mut cut = Vec::new();
                    let mut b = walk.j0 - 3;
                    while b < walk.j1 + 3 {
                        walk.walk_bands(b, b + step, |pa, la, pb, lb| {
                            cut.push((pa, la.to_bits(), pb, lb.to_bits()))
                        });
                        b += step;
                    }
                    assert_eq!(cut, full, "step {step}");
                }
            }
        }
    }
}
