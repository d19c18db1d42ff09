//! Analytic phantoms: rasterized images **and** exact line integrals of the continuous object.
//!
//! A phantom lives in normalized coordinates `(u, v)` where the image square is `[-1, 1]^2`
//! (for [`Frame::ImageSquare`]). Because each shape is an ellipse or a Gaussian, the line integral
//! of the continuous phantom along any ray has a closed form: that is the oracle the projector is
//! tested against.
//!
//! # Example
//! ```
//! use tomocal::geometry::{Detector, FanBeam, ImageGrid};
//! use tomocal::phantom::{Frame, Phantom};
//! let grid = ImageGrid::square(16)?;
//! let p = Phantom::smooth();
//! let img = p.rasterize(&grid, Frame::ImageSquare, 2)?;
//! assert_eq!(img.len(), 256);
//! // exact data of the continuous object, ray by ray
//! let scan = FanBeam::from_degrees(&[0.0, 90.0], 40.0, Detector::arc(16, 0.5)?)?;
//! let rays = scan.rays(0)?;
//! let data: Vec<f64> =
//!     rays.iter().map(|r| p.line_integral(r, &grid, Frame::ImageSquare)).collect();
//! assert!(data.iter().all(|&d| d > 0.0)); // Gaussians are positive everywhere
//! # Ok::<(), tomocal::Error>(())
//! ```

use crate::error::{Error, Result};
use crate::geometry::{ImageGrid, Ray};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Largest number of samples per pixel side in [`Phantom::rasterize`].
///
/// # Example
/// ```
/// use tomocal::geometry::ImageGrid;
/// use tomocal::phantom::{Frame, Phantom, MAX_SUPERSAMPLING};
/// let grid = ImageGrid::square(2)?;
/// let p = Phantom::smooth();
/// assert!(p.rasterize(&grid, Frame::ImageSquare, MAX_SUPERSAMPLING).is_ok());
/// assert!(p.rasterize(&grid, Frame::ImageSquare, MAX_SUPERSAMPLING + 1).is_err());
/// # Ok::<(), tomocal::Error>(())
/// ```
pub const MAX_SUPERSAMPLING: usize = 64;

/// Largest number of shapes of [`Phantom::random_ellipses`].
///
/// # Example
/// ```
/// use tomocal::phantom::{Phantom, MAX_SHAPES};
/// assert_eq!(Phantom::random_ellipses(3, 7)?.shapes().len(), 3);
/// assert!(Phantom::random_ellipses(MAX_SHAPES + 1, 7).is_err());
/// # Ok::<(), tomocal::Error>(())
/// ```
pub const MAX_SHAPES: usize = 100_000;

/// How normalized phantom coordinates map onto an image grid (one uniform scale `s`:
/// `x = s u`, `y = s v`).
///
/// # Example
/// ```
/// use tomocal::geometry::ImageGrid;
/// use tomocal::phantom::Frame;
/// let grid = ImageGrid::new(8, 8, 0.5)?; // 4 x 4 length units
/// assert_eq!(Frame::default(), Frame::ImageSquare);
/// // [-1, 1] spans the whole width ...
/// assert_eq!(Frame::ImageSquare.scale(&grid), 2.0);
/// // ... or reaches the outer pixel centres, half a pixel inside
/// assert_eq!(Frame::PixelCentres.scale(&grid), 1.75);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Frame {
    /// `[-1, 1]^2` is the image square (for non-square grids, the smaller side): `s = min(W, H)/2`.
    /// Use this for oracles: the continuous object does not change with the resolution.
    #[default]
    ImageSquare,
    /// AIR Tools' convention: the outermost pixel **centres** sit at `+-1`, `s = (min(nx, ny) - 1) h / 2`.
    /// This reproduces the paper's phantoms pixel for pixel.
    PixelCentres,
}

impl Frame {
    /// The scale `s` (world units per normalized unit) on `grid`.
    pub fn scale(&self, grid: &ImageGrid) -> f64 {
        match self {
            Frame::ImageSquare => grid.width().min(grid.height()) / 2.0,
            Frame::PixelCentres => {
                let n = grid.nx().min(grid.ny()) as f64;
                ((n - 1.0) / 2.0).max(0.5) * grid.pixel_size()
            }
        }
    }
}

/// A filled ellipse of constant value (normalized coordinates; `angle` in radians, counter-clockwise).
///
/// # Example
/// ```
/// use tomocal::geometry::{ImageGrid, Ray};
/// use tomocal::phantom::{Ellipse, Frame, Phantom, Shape};
/// // a disc of radius 0.5 and value 2, turned (which changes nothing for a disc)
/// let e = Ellipse { value: 2.0, a: 0.5, b: 0.5, x0: 0.0, y0: 0.0, angle: 0.3 };
/// let p = Phantom::new(vec![Shape::Ellipse(e)])?;
/// assert_eq!(p.value(0.4, 0.0), 2.0);
/// assert_eq!(p.value(0.6, 0.0), 0.0);
/// // on a grid 2 wide (scale 1), a line through the centre crosses 1 of disc: integral 2
/// let grid = ImageGrid::new(2, 2, 1.0)?;
/// let ray = Ray { origin: [-5.0, 0.0], direction: [1.0, 0.0] };
/// assert!((p.line_integral(&ray, &grid, Frame::ImageSquare) - 2.0).abs() < 1e-12);
/// // a semi-axis of zero is refused
/// assert!(Phantom::new(vec![Shape::Ellipse(Ellipse { a: 0.0, ..e })]).is_err());
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ellipse {
    /// Added value inside the ellipse.
    pub value: f64,
    /// Semi-axis along the ellipse's own x axis.
    pub a: f64,
    /// Semi-axis along the ellipse's own y axis.
    pub b: f64,
    /// Centre, u.
    pub x0: f64,
    /// Centre, v.
    pub y0: f64,
    /// Rotation in radians, counter-clockwise.
    pub angle: f64,
}

/// An isotropic Gaussian blob `value * exp(-|p - c|^2 / (2 sigma^2))` (normalized coordinates).
///
/// # Example
/// ```
/// use tomocal::geometry::{ImageGrid, Ray};
/// use tomocal::phantom::{Frame, Gaussian, Phantom, Shape};
/// let g = Gaussian { value: 1.0, sigma: 0.1, x0: 0.0, y0: 0.0 };
/// let p = Phantom::new(vec![Shape::Gaussian(g)])?;
/// assert_eq!(p.value(0.0, 0.0), 1.0);
/// assert!((p.value(0.1, 0.0) - (-0.5f64).exp()).abs() < 1e-15); // one sigma out
/// // through the centre the line integral is value * sigma * sqrt(2 pi) (scale 1 here)
/// let grid = ImageGrid::new(2, 2, 1.0)?;
/// let ray = Ray { origin: [0.0, -5.0], direction: [0.0, 1.0] };
/// let exact = 0.1 * (2.0 * std::f64::consts::PI).sqrt();
/// assert!((p.line_integral(&ray, &grid, Frame::ImageSquare) - exact).abs() < 1e-12);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gaussian {
    /// Peak value.
    pub value: f64,
    /// Standard deviation.
    pub sigma: f64,
    /// Centre, u.
    pub x0: f64,
    /// Centre, v.
    pub y0: f64,
}

/// One analytic shape.
///
/// # Example
/// ```
/// use tomocal::phantom::{Phantom, Shape};
/// // the smooth phantom is made of Gaussians, Shepp-Logan of ellipses
/// assert!(Phantom::smooth().shapes().iter().all(|s| matches!(s, Shape::Gaussian(_))));
/// let sl = Phantom::modified_shepp_logan();
/// assert_eq!(sl.shapes().len(), 10);
/// assert!(sl.shapes().iter().all(|s| matches!(s, Shape::Ellipse(_))));
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// A filled ellipse.
    Ellipse(Ellipse),
    /// A Gaussian blob.
    Gaussian(Gaussian),
}

impl Shape {
    fn value(&self, u: f64, v: f64) -> f64 {
        match *self {
            Shape::Ellipse(e) => {
                let (s, c) = e.angle.sin_cos();
                let (du, dv) = (u - e.x0, v - e.y0);
                let p = (du * c + dv * s) / e.a;
                let q = (dv * c - du * s) / e.b;
                if p * p + q * q <= 1.0 {
                    e.value
                } else {
                    0.0
                }
            }
            Shape::Gaussian(g) => {
                let r2 = (u - g.x0).powi(2) + (v - g.y0).powi(2);
                g.value * (-r2 / (2.0 * g.sigma * g.sigma)).exp()
            }
        }
    }

    /// Integral along the line `o + t d` (normalized coordinates, `d` a unit vector).
    fn line_integral(&self, o: [f64; 2], d: [f64; 2]) -> f64 {
        match *self {
            Shape::Ellipse(e) => {
                let (s, c) = e.angle.sin_cos();
                let (du, dv) = (o[0] - e.x0, o[1] - e.y0);
                // rotate into the ellipse frame and scale to the unit circle
                let ox = (du * c + dv * s) / e.a;
                let oy = (dv * c - du * s) / e.b;
                let dx = (d[0] * c + d[1] * s) / e.a;
                let dy = (d[1] * c - d[0] * s) / e.b;
                let alpha = dx * dx + dy * dy;
                let beta = ox * dx + oy * dy;
                let gamma = ox * ox + oy * oy - 1.0;
                let disc = beta * beta - alpha * gamma;
                if disc > 0.0 {
                    e.value * 2.0 * disc.sqrt() / alpha
                } else {
                    0.0
                }
            }
            Shape::Gaussian(g) => {
                let (du, dv) = (g.x0 - o[0], g.y0 - o[1]);
                let dist = du * d[1] - dv * d[0];
                g.value
                    * g.sigma
                    * (2.0 * std::f64::consts::PI).sqrt()
                    * (-dist * dist / (2.0 * g.sigma * g.sigma)).exp()
            }
        }
    }
}

/// A sum of analytic shapes, optionally clipped to a value range when rasterized.
///
/// # Example
/// ```
/// use tomocal::geometry::{ImageGrid, Ray};
/// use tomocal::phantom::{Frame, Phantom};
/// let p = Phantom::modified_shepp_logan();
/// let grid = ImageGrid::square(64).unwrap();
/// let img = p.rasterize(&grid, Frame::ImageSquare, 1).unwrap();
/// assert_eq!(img.len(), 64 * 64);
/// assert!(img.iter().all(|v| (0.0..=1.0).contains(v)));
/// // the vertical line through the centre crosses the outer skull ellipse (value 1, b = 0.92)
/// let ray = Ray { origin: [0.0, 100.0], direction: [0.0, -1.0] };
/// assert!(p.line_integral(&ray, &grid, Frame::ImageSquare) > 0.0);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct Phantom {
    shapes: Vec<Shape>,
    clip: Option<(f64, f64)>,
}

impl Phantom {
    /// A phantom from shapes, without clipping.
    ///
    /// Every number is bounded so that no value or line integral can overflow: values within
    /// `±1e100`, semi-axes and sigmas in `[1e-6, 1e6]`, centres and angles within `±1e6` (in
    /// normalized coordinates, where the image square is `[-1, 1]^2`), and at most
    /// [`MAX_SHAPES`] shapes.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] naming the first shape outside those ranges (or too many).
    pub fn new(shapes: Vec<Shape>) -> Result<Self> {
        if shapes.len() > MAX_SHAPES {
            return Err(Error::InvalidOption {
                option: "shapes",
                value: shapes.len().to_string(),
                expected: "at most 100000 shapes",
            });
        }
        let value_ok = |v: f64| v.abs() <= 1e100;
        let size_ok = |v: f64| (1e-6..=1e6).contains(&v);
        let place_ok = |v: f64| v.abs() <= 1e6;
        for (i, s) in shapes.iter().enumerate() {
            let ok = match s {
                Shape::Ellipse(e) => {
                    value_ok(e.value)
                        && size_ok(e.a)
                        && size_ok(e.b)
                        && [e.x0, e.y0, e.angle].iter().all(|&v| place_ok(v))
                }
                Shape::Gaussian(g) => {
                    value_ok(g.value) && size_ok(g.sigma) && place_ok(g.x0) && place_ok(g.y0)
                }
            };
            if !ok {
                return Err(Error::InvalidOption {
                    option: "shape",
                    value: format!("#{i}: {s:?}"),
                    expected: "values within 1e100, semi-axes and sigma in [1e-6, 1e6], \
                               centres and angle within 1e6",
                });
            }
        }
        Ok(Self { shapes, clip: None })
    }

    /// The modified Shepp-Logan phantom (Toft's higher-contrast table, as AIR Tools and IR Tools),
    /// values clipped to `[0, 1]`.
    ///
    /// No two ellipses with negative values overlap, so clipping never changes a value and the
    /// line integrals of the ellipses are exact for the clipped phantom too (a test checks this).
    pub fn modified_shepp_logan() -> Self {
        // (value, a, b, x0, y0, angle in degrees)
        const TABLE: [[f64; 6]; 10] = [
            [1.0, 0.69, 0.92, 0.0, 0.0, 0.0],
            [-0.8, 0.6624, 0.874, 0.0, -0.0184, 0.0],
            [-0.2, 0.11, 0.31, 0.22, 0.0, -18.0],
            [-0.2, 0.16, 0.41, -0.22, 0.0, 18.0],
            [0.1, 0.21, 0.25, 0.0, 0.35, 0.0],
            [0.1, 0.046, 0.046, 0.0, 0.1, 0.0],
            [0.1, 0.046, 0.046, 0.0, -0.1, 0.0],
            [0.1, 0.046, 0.023, -0.08, -0.605, 0.0],
            [0.1, 0.023, 0.023, 0.0, -0.606, 0.0],
            [0.1, 0.023, 0.046, 0.06, -0.605, 0.0],
        ];
        let shapes = TABLE
            .iter()
            .map(|r| {
                Shape::Ellipse(Ellipse {
                    value: r[0],
                    a: r[1],
                    b: r[2],
                    x0: r[3],
                    y0: r[4],
                    angle: r[5].to_radians(),
                })
            })
            .collect();
        Self {
            shapes,
            clip: Some((0.0, 1.0)),
        }
    }

    /// A smooth phantom: four Gaussian blobs, peak values up to about 1.
    pub fn smooth() -> Self {
        let g = |value, sigma, x0, y0| {
            Shape::Gaussian(Gaussian {
                value,
                sigma,
                x0,
                y0,
            })
        };
        Self {
            shapes: vec![
                g(1.0, 0.25, 0.3, 0.25),
                g(0.8, 0.2, -0.35, 0.3),
                g(0.6, 0.3, 0.0, -0.35),
                g(0.5, 0.12, -0.3, -0.2),
            ],
            clip: None,
        }
    }

    /// `count` random ellipses inside the unit disc with positive values in `[0.1, 0.5]`,
    /// reproducible from `seed` (ChaCha8).
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for more than [`MAX_SHAPES`] ellipses.
    pub fn random_ellipses(count: usize, seed: u64) -> Result<Self> {
        if count > MAX_SHAPES {
            return Err(Error::InvalidOption {
                option: "count",
                value: count.to_string(),
                expected: "at most 100000 ellipses",
            });
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let shapes = (0..count)
            .map(|_| {
                let r: f64 = rng.random_range(0.0..0.6);
                let phi: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                let a = rng.random_range(0.05..0.3);
                let b = rng.random_range(0.05..0.3);
                Shape::Ellipse(Ellipse {
                    value: rng.random_range(0.1..0.5),
                    a,
                    b,
                    x0: r * phi.cos(),
                    y0: r * phi.sin(),
                    angle: rng.random_range(0.0..std::f64::consts::PI),
                })
            })
            .collect();
        Ok(Self { shapes, clip: None })
    }

    /// The shapes.
    pub fn shapes(&self) -> &[Shape] {
        &self.shapes
    }

    /// Value of the continuous phantom at normalized `(u, v)`, clipped if the phantom clips.
    pub fn value(&self, u: f64, v: f64) -> f64 {
        let s: f64 = self.shapes.iter().map(|sh| sh.value(u, v)).sum();
        match self.clip {
            Some((lo, hi)) => s.clamp(lo, hi),
            None => s,
        }
    }

    /// The phantom moved by the gauge similarity: magnified by `scale` and turned by `rotation`
    /// (radians, counter-clockwise) about the centre, its values divided by `scale`. Projected
    /// with every source distance times `scale` and every source angle plus `rotation`, it gives
    /// the data this phantom gives with the unmoved geometry (the rigid fan's gauge,
    /// `docs/calibration.md`).
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for a scale that is not positive and finite or a rotation that is
    /// not finite, and the errors of [`Phantom::new`] for a move that takes shapes out of range.
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::{ImageGrid, Ray};
    /// use tomocal::phantom::{Frame, Phantom};
    /// let p = Phantom::modified_shepp_logan();
    /// let grid = ImageGrid::square(64).unwrap();
    /// let moved = p.moved(1.1, 0.2).unwrap();
    /// // a ray through the origin, turned by 0.2 rad: the same line integral as before
    /// let ray = Ray { origin: [0.0, 100.0], direction: [0.0, -1.0] };
    /// let (s, c) = 0.2f64.sin_cos();
    /// let turned = Ray { origin: [-100.0 * s, 100.0 * c], direction: [s, -c] };
    /// let (a, b) = (p.line_integral(&ray, &grid, Frame::ImageSquare),
    ///               moved.line_integral(&turned, &grid, Frame::ImageSquare));
    /// assert!((a - b).abs() < 1e-9 * a);
    /// ```
    pub fn moved(&self, scale: f64, rotation: f64) -> Result<Self> {
        if !(scale.is_finite() && scale > 0.0 && rotation.is_finite()) {
            return Err(Error::InvalidOption {
                option: "similarity",
                value: format!("scale {scale}, rotation {rotation}"),
                expected: "a positive finite scale and a finite rotation",
            });
        }
        let (sn, cs) = rotation.sin_cos();
        let turn = |x: f64, y: f64| (scale * (cs * x - sn * y), scale * (sn * x + cs * y));
        let shapes = self
            .shapes
            .iter()
            .map(|sh| match *sh {
                Shape::Ellipse(e) => {
                    let (x0, y0) = turn(e.x0, e.y0);
                    Shape::Ellipse(Ellipse {
                        value: e.value / scale,
                        a: e.a * scale,
                        b: e.b * scale,
                        x0,
                        y0,
                        angle: e.angle + rotation,
                    })
                }
                Shape::Gaussian(g) => {
                    let (x0, y0) = turn(g.x0, g.y0);
                    Shape::Gaussian(Gaussian {
                        value: g.value / scale,
                        sigma: g.sigma * scale,
                        x0,
                        y0,
                    })
                }
            })
            .collect();
        let mut moved = Phantom::new(shapes)?;
        moved.clip = self.clip.map(|(lo, hi)| (lo / scale, hi / scale));
        Ok(moved)
    }

    /// The image on `grid`: the mean of `supersampling^2` point samples per pixel
    /// (`supersampling = 1` samples the pixel centre, as AIR Tools does). Row-major, row 0 on top.
    ///
    /// A `supersampling` of 0 is treated as 1.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for a `supersampling` above [`MAX_SUPERSAMPLING`],
    /// [`Error::Allocation`] when the image does not fit in memory.
    pub fn rasterize(
        &self,
        grid: &ImageGrid,
        frame: Frame,
        supersampling: usize,
    ) -> Result<Vec<f64>> {
        if supersampling > MAX_SUPERSAMPLING {
            return Err(Error::InvalidOption {
                option: "supersampling",
                value: supersampling.to_string(),
                expected: "at most 64 samples per pixel side",
            });
        }
        self.rasterize_at_scale(grid, frame.scale(grid), supersampling)
    }

    /// [`Phantom::rasterize`] with the world units per normalized unit given (to rasterize the
    /// phantom of one grid's frame on a finer grid of the same extent).
    pub(crate) fn rasterize_at_scale(
        &self,
        grid: &ImageGrid,
        s: f64,
        supersampling: usize,
    ) -> Result<Vec<f64>> {
        if supersampling > MAX_SUPERSAMPLING {
            return Err(Error::InvalidOption {
                option: "supersampling",
                value: supersampling.to_string(),
                expected: "at most 64 samples per pixel side",
            });
        }
        let k = supersampling.max(1);
        let h = grid.pixel_size();
        let mut img = crate::limits::with_capacity(grid.len(), "rasterized phantom")?;
        for row in 0..grid.ny() {
            for col in 0..grid.nx() {
                let (xc, yc) = grid.pixel_centre(row, col);
                let mut acc = 0.0;
                for a in 0..k {
                    for b in 0..k {
                        let dx = ((a as f64 + 0.5) / k as f64 - 0.5) * h;
                        let dy = ((b as f64 + 0.5) / k as f64 - 0.5) * h;
                        acc += self.value((xc + dx) / s, (yc + dy) / s);
                    }
                }
                img.push(acc / (k * k) as f64);
            }
        }
        Ok(img)
    }

    /// Exact line integral (world units) of the continuous, unclipped phantom along `ray`, with the
    /// phantom placed on `grid` by `frame`. The line is infinite, like the projector's rays.
    pub fn line_integral(&self, ray: &Ray, grid: &ImageGrid, frame: Frame) -> f64 {
        let s = frame.scale(grid);
        let o = [ray.origin[0] / s, ray.origin[1] / s];
        let n = ray.direction[0].hypot(ray.direction[1]);
        let d = [ray.direction[0] / n, ray.direction[1] / n];
        s * self
            .shapes
            .iter()
            .map(|sh| sh.line_integral(o, d))
            .sum::<f64>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ellipse_chord_matches_closed_form() {
        // unit circle: the line y = 0.6 has chord 2 * 0.8
        let c = Shape::Ellipse(Ellipse {
            value: 2.0,
            a: 1.0,
            b: 1.0,
            x0: 0.0,
            y0: 0.0,
            angle: 0.3,
        });
        assert!((c.line_integral([-5.0, 0.6], [1.0, 0.0]) - 2.0 * 1.6).abs() < 1e-14);
        // axis-aligned ellipse a = 2, b = 1 along its major axis: chord 4
        let e = Shape::Ellipse(Ellipse {
            value: 1.0,
            a: 2.0,
            b: 1.0,
            x0: 0.5,
            y0: 0.0,
            angle: 0.0,
        });
        assert!((e.line_integral([-9.0, 0.0], [1.0, 0.0]) - 4.0).abs() < 1e-14);
        // the same ellipse rotated by 90 degrees, probed along y
        let r = Shape::Ellipse(Ellipse {
            angle: std::f64::consts::FRAC_PI_2,
            x0: 0.0,
            ..match e {
                Shape::Ellipse(e) => e,
                _ => unreachable!(),
            }
        });
        assert!((r.line_integral([0.0, 9.0], [0.0, -1.0]) - 4.0).abs() < 1e-13);
        assert_eq!(r.line_integral([3.0, 9.0], [0.0, -1.0]), 0.0);
    }

    #[test]
    fn gaussian_line_integral_matches_quadrature() {
        let g = Shape::Gaussian(Gaussian {
            value: 1.5,
            sigma: 0.2,
            x0: 0.1,
            y0: -0.2,
        });
        let (o, d) = ([-3.0, 0.05], [0.8f64, 0.6f64]);
        // trapezoid rule along the line, fine enough for 1e-10
        let n = 200_000;
        let (t0, t1) = (0.0, 8.0);
        let dt = (t1 - t0) / n as f64;
        let mut q = 0.0;
        for i in 0..=n {
            let t = t0 + i as f64 * dt;
            let w = if i == 0 || i == n { 0.5 } else { 1.0 };
            q += w * g.value(o[0] + t * d[0], o[1] + t * d[1]);
        }
        q *= dt;
        assert!(
            (g.line_integral(o, d) - q).abs() < 1e-10,
            "{} vs {q}",
            g.line_integral(o, d)
        );
    }

    #[test]
    fn shepp_logan_clipping_is_inactive() {
        // Dense sampling of the normalized square: the unclipped sum never leaves [0, 1].
        let p = Phantom::modified_shepp_logan();
        let n = 801;
        for i in 0..n {
            for j in 0..n {
                let u = -1.0 + 2.0 * i as f64 / (n - 1) as f64;
                let v = -1.0 + 2.0 * j as f64 / (n - 1) as f64;
                let s: f64 = p.shapes.iter().map(|sh| sh.value(u, v)).sum();
                assert!(
                    (-1e-12..=1.0 + 1e-12).contains(&s),
                    "unclipped value {s} at ({u}, {v})"
                );
            }
        }
    }

    #[test]
    fn random_ellipses_are_reproducible_and_inside() {
        let a = Phantom::random_ellipses(12, 7).unwrap();
        assert_eq!(a, Phantom::random_ellipses(12, 7).unwrap());
        assert_ne!(a, Phantom::random_ellipses(12, 8).unwrap());
        assert!(Phantom::random_ellipses(MAX_SHAPES + 1, 0).is_err());
        let grid = ImageGrid::square(32).unwrap();
        let img = a.rasterize(&grid, Frame::ImageSquare, 1).unwrap();
        assert!(a.rasterize(&grid, Frame::ImageSquare, usize::MAX).is_err());
        assert!(img.iter().any(|&v| v > 0.0));
        assert!(Phantom::new(vec![Shape::Gaussian(Gaussian {
            value: 1.0,
            sigma: 0.0,
            x0: 0.0,
            y0: 0.0
        })])
        .is_err());
    }

    #[test]
    fn pixel_centres_frame_puts_end_pixels_at_one() {
        let grid = ImageGrid::square(5).unwrap();
        let s = Frame::PixelCentres.scale(&grid);
        let (x, _) = grid.pixel_centre(0, 4);
        assert!((x / s - 1.0).abs() < 1e-15);
    }
}
