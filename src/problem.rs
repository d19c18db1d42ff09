//! Test problems with perturbed geometry: the counterpart of the paper's `PRtomo_var`.
//!
//! The builder speaks the paper's units: distances `R` in **image widths** (`R = 2` puts the source
//! `2 N` pixels from the centre) and angles in **degrees**. Everything it returns is in the
//! geometry's units (lengths, radians), with conversions at hand.
//!
//! The random draws follow the paper's order: distance perturbations first, then angle
//! perturbations, then the noise, all from one ChaCha8 stream seeded with `seed`, so the same
//! options give the same problem bit for bit on every platform.

use crate::bounds::Bounds;
use crate::error::{ensure_finite, Error, Result};
use crate::geometry::{Detector, FanAngle, FanBeam, ImageGrid, ParamLayout, ViewParams};
use crate::linop::{norm2, LinearOperator};
use crate::phantom::{Frame, Phantom};
use crate::projector::MatrixFreeProjector;
use crate::Par;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// Which detector a test problem uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DetectorChoice {
    /// The paper's arc detector; `n_rays = None` means `round(sqrt(2) N)`.
    Arc {
        /// Rays per view.
        n_rays: Option<usize>,
        /// Where the fan angle comes from.
        fan_angle: FanAngle,
    },
    /// A flat detector with the same fan as the arc default: `n_pixels` (default
    /// `round(sqrt(2) N)`) pixels at source-detector distance `2 R` (nominal), pixel width chosen
    /// so the detector spans the fan angle `2 atan(1/(2R - 1))`.
    Flat {
        /// Detector pixels.
        n_pixels: Option<usize>,
    },
}

impl Default for DetectorChoice {
    fn default() -> Self {
        DetectorChoice::Arc {
            n_rays: None,
            fan_angle: FanAngle::FromNominal,
        }
    }
}

/// The image of a test problem.
#[derive(Debug, Clone, PartialEq)]
pub enum PhantomChoice {
    /// Modified Shepp-Logan, rasterized as AIR Tools does (pixel centres, [`Frame::PixelCentres`]).
    SheppLogan,
    /// [`Phantom::smooth`].
    Smooth,
    /// [`Phantom::random_ellipses`] with this many ellipses and its own seed.
    RandomEllipses {
        /// Number of ellipses.
        count: usize,
        /// Seed of the ellipse draw.
        seed: u64,
    },
    /// A given `n x n` image, row-major (for example the spine image from an `.npy` file).
    Image(Vec<f64>),
}

/// Options of [`TestProblem`] (the paper's `PRtomo_var` defaults).
///
/// | field | default | meaning |
/// |---|---|---|
/// | `n` | 64 | image size `n x n`, unit pixels |
/// | `angles_deg` | 0:2:358 | nominal source angles, degrees |
/// | `distance` | 2 | nominal source distance, image widths |
/// | `detector` | arc, `round(sqrt 2 n)` rays | detector model |
/// | `n_blocks` | 4 | parameter blocks (contiguous views); `n_views` for per-view |
/// | `distance_perturbation` | 0.5 | width `w` of `U(-w/2, w/2)` for distance offsets, image widths |
/// | `angle_perturbation_deg` | 0.5 | width of `U(-w/2, w/2)` for angle offsets, degrees |
/// | `noise_level` | 0.01 | `||eta|| / ||b||`, exact |
/// | `phantom` | Shepp-Logan | the true image |
/// | `seed` | 0 | seed of all random draws |
/// | `distance_bound` | 0.5 | bounds `+- distance_bound * R` on distance offsets (`RBounds`) |
/// | `angle_bound` | 0.5 | bounds `+- angle_bound * step` on angle offsets (`angleBounds`) |
#[derive(Debug, Clone, PartialEq)]
pub struct TestProblemOptions {
    /// Image size `n x n`.
    pub n: usize,
    /// Nominal angles in degrees.
    pub angles_deg: Vec<f64>,
    /// Nominal source distance in image widths.
    pub distance: f64,
    /// Detector model.
    pub detector: DetectorChoice,
    /// Number of parameter blocks.
    pub n_blocks: usize,
    /// Width of the uniform distance perturbation, image widths.
    pub distance_perturbation: f64,
    /// Width of the uniform angle perturbation, degrees.
    pub angle_perturbation_deg: f64,
    /// Relative noise level.
    pub noise_level: f64,
    /// The true image.
    pub phantom: PhantomChoice,
    /// Seed.
    pub seed: u64,
    /// Half-width of the distance-offset bounds as a fraction of the nominal distance.
    pub distance_bound: f64,
    /// Half-width of the angle-offset bounds as a fraction of the angular step.
    pub angle_bound: f64,
}

impl Default for TestProblemOptions {
    fn default() -> Self {
        Self {
            n: 64,
            angles_deg: (0..180).map(|k| 2.0 * k as f64).collect(),
            distance: 2.0,
            detector: DetectorChoice::default(),
            n_blocks: 4,
            distance_perturbation: 0.5,
            angle_perturbation_deg: 0.5,
            noise_level: 0.01,
            phantom: PhantomChoice::SheppLogan,
            seed: 0,
            distance_bound: 0.5,
            angle_bound: 0.5,
        }
    }
}

impl TestProblemOptions {
    /// The paper's appendix example: `n = 64`, 4 blocks, perturbations 0.25 (`U(-0.125, 0.125)`),
    /// bounds 0.125 (`+-0.25` image widths and `+-0.25` degrees), 1% noise.
    pub fn appendix(seed: u64) -> Self {
        Self {
            distance_perturbation: 0.25,
            angle_perturbation_deg: 0.25,
            distance_bound: 0.125,
            angle_bound: 0.125,
            seed,
            ..Self::default()
        }
    }

    /// Checks every option.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] naming the offending option and value.
    pub fn validate(&self) -> Result<()> {
        let bad = |option: &'static str, value: String, expected: &'static str| {
            Err(Error::InvalidOption {
                option,
                value,
                expected,
            })
        };
        if self.n == 0 || self.n > crate::limits::MAX_GRID_SIDE {
            return bad(
                "n",
                self.n.to_string(),
                "a positive image size up to 2^24 pixels",
            );
        }
        if self.angles_deg.is_empty() {
            return bad("angles_deg", "[]".into(), "at least one angle");
        }
        ensure_finite("angles_deg", &self.angles_deg)?;
        if let Some(a) = self.angles_deg.iter().find(|a| a.abs() > 1e9) {
            return bad(
                "angles_deg",
                a.to_string(),
                "angles within 1e9 degrees (further out a double cannot resolve a degree's \
                 fraction)",
            );
        }
        if !(self.distance.is_finite() && self.distance > std::f64::consts::FRAC_1_SQRT_2) {
            return bad(
                "distance",
                self.distance.to_string(),
                "more than sqrt(2)/2 image widths (source outside the image's circle)",
            );
        }
        for (name, v) in [
            ("distance_perturbation", self.distance_perturbation),
            ("angle_perturbation_deg", self.angle_perturbation_deg),
            ("distance_bound", self.distance_bound),
            ("angle_bound", self.angle_bound),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(name, v.to_string(), "a finite number >= 0");
            }
        }
        if !(0.0..=100.0).contains(&self.noise_level) {
            return bad(
                "noise_level",
                self.noise_level.to_string(),
                "a relative noise level in [0, 100]",
            );
        }
        if self.n_blocks == 0 || self.angles_deg.len() % self.n_blocks != 0 {
            return bad(
                "n_blocks",
                format!("{} (for {} views)", self.n_blocks, self.angles_deg.len()),
                "a positive divisor of the number of views",
            );
        }
        if let PhantomChoice::Image(img) = &self.phantom {
            crate::error::ensure_len("phantom image", self.n * self.n, img.len())?;
            ensure_finite("phantom image", img)?;
        }
        Ok(())
    }

    /// Builds the problem.
    ///
    /// # Errors
    /// The errors of [`TestProblemOptions::validate`], and [`Error::InvalidGeometry`] when a
    /// perturbed source would not lie outside the image's circumscribed circle.
    pub fn build(&self) -> Result<TestProblem> {
        TestProblem::new(self)
    }
}

/// A test problem: true image, exact and noisy data, nominal and true geometry, and default bounds.
///
/// # Example
/// ```
/// use tomocal::problem::TestProblemOptions;
/// let p = TestProblemOptions { n: 16, ..Default::default() }.build().unwrap();
/// assert_eq!(p.b.len(), 180 * 23);
/// let ratio = p.noise_norm() / tomocal::linop::norm2(&p.b_exact);
/// assert!((ratio - 0.01).abs() < 1e-12);
/// assert!(p.bounds.contains(&p.true_offsets));
/// ```
#[derive(Debug, Clone)]
pub struct TestProblem {
    /// The options it was built from.
    pub options: TestProblemOptions,
    /// The image grid (`n x n`, unit pixels).
    pub grid: ImageGrid,
    /// The true image, row-major.
    pub x_true: Vec<f64>,
    /// Noise-free data `A(true geometry) x_true`, view-major.
    pub b_exact: Vec<f64>,
    /// Noisy data.
    pub b: Vec<f64>,
    /// The nominal scan (what the user believes).
    pub nominal: FanBeam,
    /// The true scan (what generated the data).
    pub truth: FanBeam,
    /// How the offset vector maps to views.
    pub layout: ParamLayout,
    /// True offsets `[dtheta_0, dR_0, ...]` (radians, length units).
    pub true_offsets: Vec<f64>,
    /// Default bounds on the offsets (same layout and units).
    pub bounds: Bounds,
}

impl TestProblem {
    fn new(opts: &TestProblemOptions) -> Result<Self> {
        opts.validate()?;
        let n = opts.n;
        let grid = ImageGrid::square(n)?;
        let width = grid.width();
        let r_nominal = opts.distance * width;
        let n_views = opts.angles_deg.len();
        let layout = ParamLayout::blocks(n_views, opts.n_blocks)?;
        let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);

        // Perturbations in the paper's order: R first, then angles, U(-w/2, w/2) each.
        let uniform = |rng: &mut ChaCha8Rng, w: f64| w * (rng.random::<f64>() - 0.5);
        let dist_off: Vec<f64> = (0..opts.n_blocks)
            .map(|_| uniform(&mut rng, opts.distance_perturbation) * width)
            .collect();
        let angle_off: Vec<f64> = (0..opts.n_blocks)
            .map(|_| uniform(&mut rng, opts.angle_perturbation_deg).to_radians())
            .collect();
        let true_offsets = layout.to_flat(&angle_off, &dist_off)?;

        let nominal_views: Vec<ViewParams> = opts
            .angles_deg
            .iter()
            .map(|&a| ViewParams::from_degrees(a, r_nominal))
            .collect();
        let true_views = layout.apply(&nominal_views, &true_offsets)?;
        let r_true_max = true_views
            .iter()
            .map(|v| v.distance)
            .fold(f64::NEG_INFINITY, f64::max);
        let detector = make_detector(opts, n, r_nominal, r_true_max / width)?;
        let nominal = FanBeam::new(nominal_views, detector)?;
        let truth = FanBeam::new(true_views, detector)?;
        nominal.validate_for(&grid)?;
        truth.validate_for(&grid)?;

        let x_true = match &opts.phantom {
            PhantomChoice::SheppLogan => {
                Phantom::modified_shepp_logan().rasterize(&grid, Frame::PixelCentres, 1)?
            }
            PhantomChoice::Smooth => Phantom::smooth().rasterize(&grid, Frame::PixelCentres, 1)?,
            PhantomChoice::RandomEllipses { count, seed } => {
                Phantom::random_ellipses(*count, *seed)?.rasterize(&grid, Frame::PixelCentres, 1)?
            }
            PhantomChoice::Image(img) => img.clone(),
        };
        let a_true = MatrixFreeProjector::new(grid, truth.clone())?;
        let mut b_exact = vec![0.0; a_true.nrows()];
        a_true.apply(&x_true, &mut b_exact, Par::rayon(0));

        // Noise with ||eta|| = level * ||b|| exactly (PRnoise, 'gauss').
        let mut eta: Vec<f64> = (0..b_exact.len())
            .map(|_| rng.sample::<f64, _>(StandardNormal))
            .collect();
        let scale = opts.noise_level * norm2(&b_exact) / norm2(&eta).max(f64::MIN_POSITIVE);
        eta.iter_mut().for_each(|e| *e *= scale);
        let b: Vec<f64> = b_exact.iter().zip(&eta).map(|(a, e)| a + e).collect();
        // a phantom image with huge values projects to data that overflow
        ensure_finite(
            "the test problem's data (are the phantom's values too large?)",
            &b,
        )?;
        crate::linear::ensure_finite_norm("the test problem's data", &b)?;

        let step = angular_step_deg(&opts.angles_deg).to_radians();
        let half_widths: Vec<f64> = (0..opts.n_blocks)
            .flat_map(|_| [opts.angle_bound * step, opts.distance_bound * r_nominal])
            .collect();
        let bounds =
            Bounds::around(&vec![0.0; layout.n_params()], &half_widths).map_err(|e| match e {
                Error::InvalidBounds { index, upper, .. } => Error::InvalidOption {
                    option: if index % 2 == 0 {
                        "angle_bound"
                    } else {
                        "distance_bound"
                    },
                    value: format!("{} (a half-width of {upper})", {
                        if index % 2 == 0 {
                            opts.angle_bound
                        } else {
                            opts.distance_bound
                        }
                    }),
                    expected: "a bound whose box has a finite width",
                },
                other => other,
            })?;

        Ok(Self {
            options: opts.clone(),
            grid,
            x_true,
            b_exact,
            b,
            nominal,
            truth,
            layout,
            true_offsets,
            bounds,
        })
    }

    /// Image width in length units (to convert distances to the paper's image widths).
    pub fn width(&self) -> f64 {
        self.grid.width()
    }

    /// `||b - b_exact||`.
    pub fn noise_norm(&self) -> f64 {
        self.b
            .iter()
            .zip(&self.b_exact)
            .map(|(a, e)| (a - e).powi(2))
            .sum::<f64>()
            .sqrt()
    }

    /// The matrix-free operator with the true geometry.
    ///
    /// # Errors
    /// None in practice (the geometry was validated when the problem was built).
    pub fn true_operator(&self) -> Result<MatrixFreeProjector> {
        MatrixFreeProjector::new(self.grid, self.truth.clone())
    }

    /// The matrix-free operator with the nominal geometry.
    ///
    /// # Errors
    /// None in practice (the geometry was validated when the problem was built).
    pub fn nominal_operator(&self) -> Result<MatrixFreeProjector> {
        MatrixFreeProjector::new(self.grid, self.nominal.clone())
    }

    /// The true offsets split into (angle offsets in degrees, distance offsets in image widths),
    /// one per block: the paper's `anglePert` and `Rpert`.
    pub fn true_offsets_paper_units(&self) -> (Vec<f64>, Vec<f64>) {
        let (a, d) = self
            .layout
            .split(&self.true_offsets)
            .expect("layout matches offsets");
        (
            a.iter().map(|v| v.to_degrees()).collect(),
            d.iter().map(|v| v / self.width()).collect(),
        )
    }
}

/// Spacing of the first two nominal angles (the paper's `anglesvar(2) - anglesvar(1)`); 1 degree
/// for a single view.
fn angular_step_deg(angles: &[f64]) -> f64 {
    if angles.len() > 1 {
        (angles[1] - angles[0]).abs()
    } else {
        1.0
    }
}

/// The paper's default fan: `2 atan(1 / (2R - 1))` with R in image widths.
fn default_fan(r_widths: f64) -> f64 {
    2.0 * (1.0 / (2.0 * r_widths - 1.0)).atan()
}

fn make_detector(
    opts: &TestProblemOptions,
    n: usize,
    r_nominal: f64,
    r_true_max_widths: f64,
) -> Result<Detector> {
    let default_rays = ((2f64).sqrt() * n as f64).round() as usize;
    match opts.detector {
        DetectorChoice::Arc { n_rays, fan_angle } => {
            let fan = match fan_angle {
                FanAngle::FromNominal => default_fan(opts.distance),
                FanAngle::FromTrueMax => default_fan(r_true_max_widths),
                FanAngle::Fixed(a) => a,
            };
            Detector::arc(n_rays.unwrap_or(default_rays), fan)
        }
        DetectorChoice::Flat { n_pixels } => {
            let np = n_pixels.unwrap_or(default_rays);
            let sdd = 2.0 * r_nominal;
            let half = default_fan(opts.distance) / 2.0;
            let width = 2.0 * sdd * half.tan() / np as f64;
            Detector::flat(np, width, sdd)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_fan_for_r2() {
        // the notes: d = 36.8699 degrees for R = 2
        assert!((default_fan(2.0).to_degrees() - 36.8699).abs() < 1e-4);
    }

    #[test]
    fn options_errors() {
        let bad = [
            TestProblemOptions {
                n: 0,
                ..Default::default()
            },
            TestProblemOptions {
                n_blocks: 7,
                ..Default::default()
            },
            TestProblemOptions {
                distance: 0.5,
                ..Default::default()
            },
            TestProblemOptions {
                noise_level: -0.1,
                ..Default::default()
            },
            TestProblemOptions {
                angles_deg: vec![0.0, f64::NAN],
                n_blocks: 1,
                ..Default::default()
            },
            TestProblemOptions {
                phantom: PhantomChoice::Image(vec![0.0; 3]),
                ..Default::default()
            },
        ];
        for o in bad {
            assert!(o.build().is_err(), "{o:?} should be rejected");
        }
    }
}
