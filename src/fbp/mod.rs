//! Fan-beam filtered back-projection (FBP) for flat and arc detectors, with per-view geometry.
//!
//! The reconstruction of data `p` (line integrals) is
//!
//! ```text
//! f(x) = sum_i  dtheta_i  W_i(x)  Q_i(u_i(x)),     Q_i = (c_ij w_ij p_ij) * h
//! ```
//!
//! view by view, with
//! - `dtheta_i` the angular quadrature weight of view `i` (half the gaps to its neighbours, so
//!   irregular angles are integrated correctly),
//! - `w_ij` the redundancy weight of ray `j`: 1/2 on a full turn (every line is measured twice),
//!   generalised Parker weights on a short scan (each line counts once),
//! - `c_ij` the cosine pre-weight: `SDD / sqrt(SDD^2 + t_j^2)` (flat, `t_j` the pixel's position
//!   on the detector) or `R_i cos(gamma_j)` (arc, `gamma_j` the ray's angle),
//! - `h` the band-limited ramp kernel (Kak & Slaney) of the detector sampling, windowed and cut off
//!   in frequency, applied by FFT on rows zero-padded to at least `2 n - 1` (no circular wrap),
//! - `W_i(x)` the fan-beam distance weight: `R_i SDD / ((x - s_i) . d_i)^2` for the flat detector
//!   (`1/U^2` of Kak & Slaney with the detector scaled to the isocentre) and `1 / |x - s_i|^2` for
//!   the arc, `s_i` the source and `d_i` the central direction of view `i`,
//! - `u_i(x)` where the ray from the source through `x` meets the detector, read by linear
//!   interpolation, zero beyond the outer pixels.
//!
//! Every view uses its own angle and source distance (the calibrated geometry of
//! [`crate::bcd`]), and the flat detector's offset. The result is in the data's units per grid
//! unit: line integrals in mm on a grid in mm give attenuation in 1/mm.
//!
//! Back-projection is pixel-driven and parallel over image rows; each pixel sums its views in
//! order, so [`Par::Seq`] and [`Par::Rayon`] give bit-identical images.
//!
//! # References
//! A. C. Kak and M. Slaney, *Principles of Computerized Tomographic Imaging*, IEEE Press 1988,
//! §3.4 (fan beams: equiangular and equispaced rays, the discrete kernels); D. L. Parker,
//! *Optimal short scan convolution reconstruction for fan beam CT*, Med. Phys. 9 (1982) 254–257;
//! S. Wesarg, M. Ebert and T. Bortfeld, *Parker weights revisited*, Med. Phys. 29 (2002) 372–378.

mod fft;
mod weights;

use crate::error::{ensure_finite, ensure_len, Error, Result};
use crate::geometry::{Detector, FanBeam, ImageGrid};
use crate::limits::zeros;
use faer::Par;
use fft::Fft;
use rayon::prelude::*;
use std::f64::consts::PI;

/// The window applied to the ramp filter, as a function of frequency over the cutoff.
///
/// With `x = f / (cutoff * f_Nyquist)` in `[0, 1]` (the filter is zero above `x = 1`), the ramp
/// `|f|` is multiplied by (the conventions of ASTRA and scikit-image):
///
/// | filter | window |
/// |---|---|
/// | `RamLak` | 1 |
/// | `SheppLogan` | `sin(pi x / 2) / (pi x / 2)` |
/// | `Cosine` | `cos(pi x / 2)` |
/// | `Hamming` | `0.54 + 0.46 cos(pi x)` |
/// | `Hann` | `0.5 + 0.5 cos(pi x)` |
///
/// # Example
/// ```
/// use tomocal::fbp::Filter;
/// assert_eq!(Filter::RamLak.window(0.7), 1.0);
/// assert!((Filter::Hann.window(1.0)).abs() < 1e-15);
/// assert!((Filter::Hamming.window(1.0) - 0.08).abs() < 1e-15);
/// assert_eq!(Filter::Cosine.window(1.5), 0.0); // above the cutoff
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Filter {
    /// The bare ramp (sharpest, noisiest).
    #[default]
    RamLak,
    /// Ramp times a sinc.
    SheppLogan,
    /// Ramp times a cosine.
    Cosine,
    /// Ramp times a Hamming window.
    Hamming,
    /// Ramp times a Hann window (smoothest of these).
    Hann,
}

impl Filter {
    /// The window at `x = f / (cutoff * f_Nyquist)`: see the table above; 0 for `x > 1` and
    /// symmetric in `x`.
    pub fn window(self, x: f64) -> f64 {
        let x = x.abs();
        if x > 1.0 {
            return 0.0;
        }
        match self {
            Filter::RamLak => 1.0,
            Filter::SheppLogan => {
                if x == 0.0 {
                    1.0
                } else {
                    let a = 0.5 * PI * x;
                    a.sin() / a
                }
            }
            Filter::Cosine => (0.5 * PI * x).cos(),
            Filter::Hamming => 0.54 + 0.46 * (PI * x).cos(),
            Filter::Hann => 0.5 + 0.5 * (PI * x).cos(),
        }
    }
}

/// How redundant measurements are weighted.
///
/// # Example
/// ```
/// use tomocal::fbp::{Fbp, FbpOptions, ShortScan};
/// use tomocal::geometry::{Detector, FanBeam, ImageGrid};
/// let grid = ImageGrid::square(16)?;
/// let detector = Detector::flat(32, 1.0, 64.0)?;
/// // 240 degrees of views: a missing wedge, so Auto takes Parker weights
/// let short: Vec<f64> = (0..120).map(|k| 2.0 * k as f64).collect();
/// let scan = FanBeam::from_degrees(&short, 32.0, detector)?;
/// assert!(Fbp::new(&scan, &grid, &FbpOptions::default())?.is_short_scan());
/// let never = FbpOptions { short_scan: ShortScan::Never, ..Default::default() };
/// assert!(!Fbp::new(&scan, &grid, &never)?.is_short_scan());
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ShortScan {
    /// Parker weights when the views leave a missing wedge (a gap between neighbouring angles
    /// more than 3 mean steps, `3 * 2 pi / n_views`, wide), else the full-turn weight 1/2.
    #[default]
    Auto,
    /// Always Parker weights, on the arc from the view after the widest gap to the view before it.
    Always,
    /// Never: weight 1/2 for every measurement (correct only for a full turn). A missing wedge,
    /// if there is one, is still left out of the angular quadrature.
    Never,
}

/// Options of [`Fbp`].
///
/// | Name | Default | Meaning | Range |
/// |---|---|---|---|
/// | `filter` | `RamLak` | window of the ramp filter ([`Filter`]) | |
/// | `cutoff` | 1 | highest frequency kept, as a fraction of the detector's Nyquist frequency | (0, 1] |
/// | `short_scan` | `Auto` | redundancy weighting ([`ShortScan`]) | |
///
/// # Example
/// ```
/// use tomocal::fbp::{FbpOptions, Filter, ShortScan};
/// let o = FbpOptions::default();
/// assert_eq!((o.filter, o.cutoff, o.short_scan), (Filter::RamLak, 1.0, ShortScan::Auto));
/// assert!(FbpOptions { cutoff: 0.0, ..o }.validate().is_err());
/// assert!(FbpOptions { filter: Filter::Hann, cutoff: 0.5, ..o }.validate().is_ok());
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FbpOptions {
    /// The ramp filter's window.
    pub filter: Filter,
    /// Frequency cutoff over the Nyquist frequency, in (0, 1].
    pub cutoff: f64,
    /// Redundancy (Parker) weighting.
    pub short_scan: ShortScan,
}

impl Default for FbpOptions {
    fn default() -> Self {
        Self {
            filter: Filter::RamLak,
            cutoff: 1.0,
            short_scan: ShortScan::Auto,
        }
    }
}

impl FbpOptions {
    /// Checks the options.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for a `cutoff` outside (0, 1] (NaN included).
    ///
    /// # Example
    /// ```
    /// use tomocal::fbp::FbpOptions;
    /// assert!(FbpOptions::default().validate().is_ok());
    /// let bad = FbpOptions { cutoff: 1.5, ..Default::default() };
    /// assert!(bad.validate().unwrap_err().to_string().contains("1.5"));
    /// ```
    pub fn validate(&self) -> Result<()> {
        if !(self.cutoff > 0.0 && self.cutoff <= 1.0) {
            return Err(Error::InvalidOption {
                option: "cutoff",
                value: self.cutoff.to_string(),
                expected: "a fraction of the Nyquist frequency in (0, 1]",
            });
        }
        Ok(())
    }
}

/// What the back-projection of one view needs.
#[derive(Debug, Clone, Copy)]
struct ViewBp {
    sin: f64,
    cos: f64,
    distance: f64,
    /// Everything constant over the view: quadrature weight, kernel scale `1 / spacing`, and
    /// `R SDD` (flat) or `R` (arc).
    scale: f64,
}

/// Filtered back-projection prepared for one scan geometry and image grid.
///
/// [`Fbp::new`] computes everything that does not depend on the data (the filter's spectrum, the
/// cosine, redundancy and quadrature weights); [`Fbp::reconstruct`] then costs one FFT filtering
/// of the sinogram and one back-projection.
///
/// # Example
/// A uniform disc of radius 20 and value 0.5 (its line integrals `2 * 0.5 * sqrt(20^2 - d^2)`)
/// comes back as 0.5 inside:
/// ```
/// use tomocal::fbp::{Fbp, FbpOptions};
/// use tomocal::geometry::{Detector, FanBeam, ImageGrid};
/// use tomocal::Par;
/// let grid = ImageGrid::square(64).unwrap();
/// let angles: Vec<f64> = (0..180).map(|i| 2.0 * i as f64).collect();
/// let scan = FanBeam::from_degrees(&angles, 100.0, Detector::flat(128, 0.75, 150.0).unwrap()).unwrap();
/// let mut b = Vec::new();
/// for v in 0..scan.n_views() {
///     for ray in scan.rays(v).unwrap() {
///         let [ox, oy] = ray.origin;
///         let d = (ox * ray.direction[1] - oy * ray.direction[0]).abs(); // distance to the centre
///         b.push(if d < 20.0 { (20f64 * 20.0 - d * d).sqrt() } else { 0.0 });
///     }
/// }
/// let fbp = Fbp::new(&scan, &grid, &FbpOptions::default()).unwrap();
/// let img = fbp.reconstruct(&b, Par::Seq).unwrap();
/// let centre = img[32 * 64 + 32];
/// assert!((centre - 0.5).abs() < 0.01, "{centre}");
/// ```
#[derive(Debug, Clone)]
pub struct Fbp {
    grid: ImageGrid,
    detector: Detector,
    n_views: usize,
    n_rays: usize,
    options: FbpOptions,
    fft: Fft,
    /// Real spectrum of the windowed kernel (the kernel is even, so its DFT is real).
    spectrum: Vec<f64>,
    /// `c_j w_ij` per measurement (view-major), or `c_j / 2` per ray when every `w_ij` is 1/2
    /// (`c_j` the cosine of the ray's angle; the arc's factor `R_i` is in the view's scale).
    preweight: Vec<f64>,
    parker: bool,
    quadrature: Vec<f64>,
    views: Vec<ViewBp>,
}

impl Fbp {
    /// Prepares FBP of `geometry`'s data on `grid`.
    ///
    /// # Errors
    /// - the errors of [`FbpOptions::validate`];
    /// - [`Error::InvalidGeometry`] for fewer than 2 views or 2 rays per view, and the errors of
    ///   [`FanBeam::validate_for`] (a source not outside the image's circumscribed circle);
    /// - [`Error::Allocation`] when the weights do not fit in memory.
    pub fn new(geometry: &FanBeam, grid: &ImageGrid, options: &FbpOptions) -> Result<Self> {
        options.validate()?;
        let (n_views, n_rays) = (geometry.n_views(), geometry.n_rays());
        if n_views < 2 {
            return Err(Error::InvalidGeometry {
                view: None,
                reason: format!("FBP needs at least 2 views, the scan has {n_views}"),
            });
        }
        if n_rays < 2 {
            return Err(Error::InvalidGeometry {
                view: None,
                reason: format!("FBP needs at least 2 rays per view, the detector has {n_rays}"),
            });
        }
        geometry.validate_for(grid)?;
        let detector = *geometry.detector();
        let views = geometry.views();
        let angles: Vec<f64> = views.iter().map(|v| v.angle).collect();
        let cov = weights::coverage(&angles, options.short_scan == ShortScan::Always);
        let parker = match options.short_scan {
            ShortScan::Always => true,
            ShortScan::Never => false,
            ShortScan::Auto => cov.has_wedge,
        };

        // ray angles gamma_j (counter-clockwise from the central ray) and cosine weights
        let (gamma, cosine, spacing): (Vec<f64>, Vec<f64>, f64) = match detector {
            Detector::Arc { n_rays, fan_angle } => {
                let step = fan_angle / (n_rays - 1) as f64;
                let g: Vec<f64> = (0..n_rays)
                    .map(|j| -0.5 * fan_angle + j as f64 * step)
                    .collect();
                let c = g.iter().map(|g| g.cos()).collect();
                (g, c, step)
            }
            Detector::Flat {
                n_pixels,
                pixel_width,
                source_detector_distance: sdd,
                offset,
            } => {
                let t: Vec<f64> = (0..n_pixels)
                    .map(|j| (j as f64 - 0.5 * (n_pixels - 1) as f64) * pixel_width + offset)
                    .collect();
                // pixel t lies along u = -(d rotated +90 degrees): its ray turns clockwise
                let g = t.iter().map(|t| -(t / sdd).atan()).collect();
                let c = t.iter().map(|t| sdd / sdd.hypot(*t)).collect();
                (g, c, pixel_width)
            }
        };
        let fan = (gamma[n_rays - 1] - gamma[0]).abs();

        // c_ij w_ij: per ray only unless the redundancy weights vary
        let preweight = if parker {
            // source distance along the arc, for the conjugate rays of per-view distances
            let mut order: Vec<usize> = (0..n_views).collect();
            order.sort_by(|&a, &b| cov.position[a].total_cmp(&cov.position[b]));
            let pos: Vec<f64> = order.iter().map(|&i| cov.position[i]).collect();
            let dist: Vec<f64> = order.iter().map(|&i| views[i].distance).collect();
            let r_at = |q: f64| weights::interpolate(&pos, &dist, q);
            let mut w = zeros(geometry.data_len(), "FBP redundancy weights")?;
            for (i, row) in w.chunks_mut(n_rays).enumerate() {
                let (p, r) = (cov.position[i], views[i].distance);
                for (j, wij) in row.iter_mut().enumerate() {
                    *wij = cosine[j] * weights::parker(p, gamma[j], r, r_at, cov.span, fan);
                }
            }
            w
        } else {
            cosine.iter().map(|c| 0.5 * c).collect()
        };

        // the kernel on the detector's samples, in units of 1/spacing^2 (scaled per view below)
        let len = (2 * n_rays - 1).next_power_of_two();
        let fft = Fft::new(len);
        let mut re = zeros(len, "FBP filter")?;
        let mut im = zeros(len, "FBP filter")?;
        re[0] = 0.25;
        for k in (1..n_rays).step_by(2) {
            let v = match detector {
                // equiangular rays: Kak & Slaney's g(n alpha) = -1 / (pi sin(n alpha))^2, times alpha^2
                Detector::Arc { .. } => {
                    let s = (k as f64 * spacing).sin();
                    -(spacing * spacing) / (PI * PI * s * s)
                }
                Detector::Flat { .. } => -1.0 / (PI * PI * (k * k) as f64),
            };
            re[k] = v;
            re[len - k] = v;
        }
        fft.run(&mut re, &mut im, false);
        let spectrum = re
            .iter()
            .enumerate()
            .map(|(k, h)| {
                let f = k.min(len - k) as f64 / len as f64; // cycles per sample, Nyquist 1/2
                h * options.filter.window(f / (0.5 * options.cutoff))
            })
            .collect();

        let view_bp = views
            .iter()
            .zip(&cov.quadrature)
            .map(|(v, &dq)| {
                let (sin, cos) = v.sin_cos();
                let scale = match detector {
                    // the arc's cosine weight R_i cos(gamma_j): R_i goes here
                    Detector::Arc { .. } => dq * v.distance / spacing,
                    Detector::Flat {
                        source_detector_distance: sdd,
                        ..
                    } => dq * v.distance * sdd / spacing,
                };
                ViewBp {
                    sin,
                    cos,
                    distance: v.distance,
                    scale,
                }
            })
            .collect();
        Ok(Self {
            grid: *grid,
            detector,
            n_views,
            n_rays,
            options: *options,
            fft,
            spectrum,
            preweight,
            parker,
            quadrature: cov.quadrature,
            views: view_bp,
        })
    }

    /// The image grid.
    pub fn grid(&self) -> &ImageGrid {
        &self.grid
    }

    /// The options.
    pub fn options(&self) -> &FbpOptions {
        &self.options
    }

    /// Whether Parker (short-scan) weights are in use.
    pub fn is_short_scan(&self) -> bool {
        self.parker
    }

    /// The angular quadrature weight of each view (radians), in acquisition order.
    pub fn view_weights(&self) -> &[f64] {
        &self.quadrature
    }

    /// The filter's frequency response at the zero-padded row length, bins `0..len` (DC first):
    /// the windowed spectrum of the discrete ramp kernel, per unit detector spacing.
    pub fn filter_response(&self) -> &[f64] {
        &self.spectrum
    }

    /// The reconstruction of `sinogram` (view-major, `n_views * n_rays`), row-major on the grid.
    ///
    /// # Errors
    /// [`Error::DimensionMismatch`] for a sinogram of the wrong length, [`Error::NonFinite`]
    /// naming its first NaN or infinity (or the first pixel that overflowed), [`Error::Allocation`]
    /// when the buffers do not fit.
    pub fn reconstruct(&self, sinogram: &[f64], par: Par) -> Result<Vec<f64>> {
        let mut out = zeros(self.grid.len(), "FBP image")?;
        self.reconstruct_into(sinogram, &mut out, par)?;
        Ok(out)
    }

    /// [`Fbp::reconstruct`] into `out` (overwritten).
    ///
    /// # Errors
    /// As [`Fbp::reconstruct`], and [`Error::DimensionMismatch`] when `out` is not the grid's
    /// length.
    pub fn reconstruct_into(&self, sinogram: &[f64], out: &mut [f64], par: Par) -> Result<()> {
        ensure_len("sinogram", self.n_views * self.n_rays, sinogram.len())?;
        ensure_len("image", self.grid.len(), out.len())?;
        ensure_finite("sinogram", sinogram)?;
        let filtered = self.filter(sinogram, par)?;
        self.backproject(&filtered, out, par);
        // finite data can still overflow in the filter's weights (a detector pixel a few orders
        // of magnitude above the underflow limit, data near f64::MAX): an error, not NaN pixels
        ensure_finite("FBP image (the filter or back-projection overflowed)", out)?;
        Ok(())
    }

    /// Weighted, filtered and scaled rows for linear interpolation: view `i`'s row holds, for
    /// `k = 0..n + 2`, the pair `(q_k, q_{k+1} - q_k)` of the filtered samples padded with one
    /// zero in front and two behind (`q_0 = q_{n+1} = q_{n+2} = 0`), so that a position clamped
    /// to `[0, n + 1]` reads zero outside the detector without a branch.
    fn filter(&self, sinogram: &[f64], par: Par) -> Result<Vec<[f64; 2]>> {
        let (n, stride, len) = (self.n_rays, self.n_rays + 2, self.fft.len());
        let total =
            crate::limits::checked_product("FBP filtered sinogram", &[self.n_views, stride])?;
        let mut q = crate::limits::filled(total, [0.0; 2], "FBP filtered sinogram")?;
        // two real rows per complex transform (the spectrum is real, so they do not mix)
        let pair = |k: usize, rows: &mut [[f64; 2]]| {
            let mut re = vec![0.0; len];
            let mut im = vec![0.0; len];
            let count = rows.len() / stride;
            for (r, buf) in [&mut re, &mut im].into_iter().enumerate().take(count) {
                let i = 2 * k + r;
                let data = &sinogram[i * n..(i + 1) * n];
                let w = if self.parker {
                    &self.preweight[i * n..(i + 1) * n]
                } else {
                    &self.preweight[..]
                };
                for ((b, p), w) in buf.iter_mut().zip(data).zip(w) {
                    *b = p * w;
                }
            }
            self.fft.run(&mut re, &mut im, false);
            for ((r, i), h) in re.iter_mut().zip(im.iter_mut()).zip(&self.spectrum) {
                *r *= h;
                *i *= h;
            }
            self.fft.run(&mut re, &mut im, true);
            for (r, (row, buf)) in rows.chunks_mut(stride).zip([&re, &im]).enumerate() {
                let s = self.views[2 * k + r].scale;
                let at = |k: usize| {
                    if (1..=n).contains(&k) {
                        buf[k - 1] * s
                    } else {
                        0.0
                    }
                };
                for (k, o) in row.iter_mut().enumerate() {
                    let v = at(k);
                    *o = [v, at(k + 1) - v];
                }
            }
        };
        match par {
            Par::Seq => q
                .chunks_mut(2 * stride)
                .enumerate()
                .for_each(|(k, r)| pair(k, r)),
            Par::Rayon(_) => q
                .par_chunks_mut(2 * stride)
                .enumerate()
                .for_each(|(k, r)| pair(k, r)),
        }
        Ok(q)
    }

    /// Pixel-driven back-projection of the filtered rows `q` into `out`.
    #[allow(clippy::needless_range_loop)]
    fn backproject(&self, q: &[[f64; 2]], out: &mut [f64], par: Par) {
        let (nx, h) = (self.grid.nx(), self.grid.pixel_size());
        let stride = self.n_rays + 2;
        let hi = (self.n_rays + 1) as f64;
        const BLOCK: usize = 64;
        // 1.5 * 2^52: adding it rounds any |v| < 2^51 to an integer, kept in the low bits
        const MAGIC: f64 = 6_755_399_441_055_744.0;
        // linear interpolation at a padded position, zero outside the detector (see `filter`)
        #[inline(always)]
        fn lerp(qv: &[[f64; 2]], pos: f64, hi: f64) -> f64 {
            let pos = pos.clamp(0.0, hi); // NaN cannot occur: l > 0 (the source is outside)
            let i0 = pos as usize;
            let [a, d] = qv[i0];
            a + (pos - i0 as f64) * d
        }
        let row_fn = |row: usize, img: &mut [f64]| {
            img.fill(0.0);
            let (x0, y) = self.grid.pixel_centre(row, 0);
            for (v, qv) in self.views.iter().zip(q.chunks(stride)) {
                // along the row: l = R + x sin - y cos, (x . n) = x cos + y sin, n = (cos, sin)
                let l0 = v.distance + x0 * v.sin - y * v.cos;
                let dl = h * v.sin;
                let b0 = x0 * v.cos + y * v.sin;
                let db = h * v.cos;
                match self.detector {
                    Detector::Flat {
                        n_pixels,
                        pixel_width,
                        source_detector_distance: sdd,
                        offset,
                    } => {
                        // padded pixel index of t = SDD (x . u) / l, u = -n
                        let k1 = -sdd / pixel_width;
                        let k0 = 0.5 * (n_pixels - 1) as f64 + 1.0 - offset / pixel_width;
                        // two passes per block of columns: the positions and weights (with
                        // their divisions) vectorize, the gather does not
                        let mut idx = [0u64; BLOCK];
                        let mut frac = [0.0; BLOCK];
                        let mut wgt = [0.0; BLOCK];
                        for (k, block) in img.chunks_mut(BLOCK).enumerate() {
                            let c0 = (k * BLOCK) as f64;
                            for j in 0..BLOCK {
                                let cf = c0 + j as f64;
                                let inv = 1.0 / (l0 + cf * dl);
                                // clamped to [0, n + 1], where the padded rows read zero
                                let p = (k1 * (b0 + cf * db) * inv + k0).max(0.0).min(hi);
                                // i = p - 1/2 rounded to an integer by the magic-number trick
                                // (vectorizes, unlike a float-to-int cast): 0 <= p - i <= 1,
                                // 0 <= i <= n + 1, which is all the interpolation needs
                                let t = (p - 0.5) + MAGIC;
                                idx[j] = t.to_bits() - MAGIC.to_bits();
                                frac[j] = p - (t - MAGIC);
                                wgt[j] = inv * inv;
                            }
                            for (j, o) in block.iter_mut().enumerate() {
                                let [a, d] = qv[idx[j] as usize];
                                *o += (a + frac[j] * d) * wgt[j];
                            }
                        }
                    }
                    Detector::Arc { n_rays, fan_angle } => {
                        let step = fan_angle / (n_rays - 1) as f64;
                        let k0 = 0.5 * fan_angle / step + 1.0;
                        for (c, o) in img.iter_mut().enumerate() {
                            let cf = c as f64;
                            let l = l0 + cf * dl;
                            let b = b0 + cf * db;
                            let pos = (b / l).atan() / step + k0;
                            *o += lerp(qv, pos, hi) / (l * l + b * b);
                        }
                    }
                }
            }
        };
        match par {
            Par::Seq => out
                .chunks_mut(nx)
                .enumerate()
                .for_each(|(r, o)| row_fn(r, o)),
            Par::Rayon(_) => out
                .par_chunks_mut(nx)
                .enumerate()
                .for_each(|(r, o)| row_fn(r, o)),
        }
    }
}

/// One-call FBP: [`Fbp::new`] then [`Fbp::reconstruct`] on all threads of rayon's pool.
///
/// # Errors
/// As [`Fbp::new`] and [`Fbp::reconstruct`].
///
/// # Example
/// ```
/// use tomocal::fbp::{self, FbpOptions, Filter};
/// use tomocal::geometry::{Detector, FanBeam, ImageGrid};
/// let grid = ImageGrid::square(32).unwrap();
/// let angles: Vec<f64> = (0..90).map(|i| 4.0 * i as f64).collect();
/// let scan = FanBeam::from_degrees(&angles, 80.0, Detector::arc(64, 0.6).unwrap()).unwrap();
/// let zero = vec![0.0; scan.data_len()];
/// let opts = FbpOptions { filter: Filter::Hann, ..Default::default() };
/// let img = fbp::reconstruct(&scan, &grid, &zero, &opts).unwrap();
/// assert!(img.iter().all(|&v| v == 0.0));
/// ```
pub fn reconstruct(
    geometry: &FanBeam,
    grid: &ImageGrid,
    sinogram: &[f64],
    options: &FbpOptions,
) -> Result<Vec<f64>> {
    Fbp::new(geometry, grid, options)?.reconstruct(sinogram, Par::rayon(0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramp_spectrum_is_close_to_abs_frequency() {
        let grid = ImageGrid::square(16).unwrap();
        let angles: Vec<f64> = (0..8).map(|i| 45.0 * i as f64).collect();
        let scan =
            FanBeam::from_degrees(&angles, 40.0, Detector::flat(100, 1.0, 60.0).unwrap()).unwrap();
        let f = Fbp::new(&scan, &grid, &FbpOptions::default()).unwrap();
        let h = f.filter_response();
        let len = h.len();
        assert_eq!(len, 256);
        for (k, &v) in h.iter().enumerate() {
            let freq = k.min(len - k) as f64 / len as f64;
            // the band-limited kernel's DFT is |f| up to the truncation of its 1/n^2 tail
            assert!((v - freq).abs() < 3e-3, "bin {k}: {v} vs {freq}");
        }
        // and at DC it is small and positive (no negative offset, unlike a sampled |f|)
        assert!(h[0] > 0.0 && h[0] < 3e-3);
    }

    #[test]
    fn cutoff_and_window_shape_the_spectrum() {
        let grid = ImageGrid::square(16).unwrap();
        let angles: Vec<f64> = (0..8).map(|i| 45.0 * i as f64).collect();
        let scan = FanBeam::from_degrees(&angles, 40.0, Detector::arc(64, 0.6).unwrap()).unwrap();
        let opts = FbpOptions {
            filter: Filter::Hann,
            cutoff: 0.5,
            ..Default::default()
        };
        let f = Fbp::new(&scan, &grid, &opts).unwrap();
        let h = f.filter_response();
        let len = h.len();
        // above half the Nyquist frequency (bin len/4) nothing passes
        assert!(h[len / 4 + 1..len - len / 4].iter().all(|&v| v == 0.0));
        assert!(h[len / 8] > 0.0);
    }
}
