//! Test problems with perturbed geometry: the counterpart of the paper's `PRtomo_var`.
//!
//! The builder speaks the paper's units: distances `R` in **image widths** (`R = 2` puts the source
//! `2 N` pixels from the centre) and angles in **degrees**. Everything it returns is in the
//! geometry's units (lengths, radians), with conversions at hand.
//!
//! The random draws follow the paper's order: distance perturbations first, then angle
//! perturbations, then the noise, all from one ChaCha8 stream seeded with `seed`, so the same
//! options give the same problem bit for bit on every platform.
//!
//! # Example
//! ```
//! use tomocal::problem::TestProblemOptions;
//! let opts = TestProblemOptions {
//!     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
//!     ..Default::default()
//! };
//! let p = opts.build()?;
//! // the same options give the same problem
//! assert_eq!(opts.build()?.b, p.b);
//! // in the paper's units: angle offsets within +-0.25 degrees, distance offsets within
//! // +-0.25 image widths (half the perturbation widths of 0.5)
//! let (angles, distances) = p.true_offsets_paper_units();
//! assert!(angles.iter().all(|a| a.abs() <= 0.25));
//! assert!(distances.iter().all(|d| d.abs() <= 0.25));
//! // the true scan is the nominal one moved by those offsets
//! assert_ne!(p.truth.views(), p.nominal.views());
//! assert_eq!(p.nominal.views()[0].distance, 2.0 * p.width());
//! # Ok::<(), tomocal::Error>(())
//! ```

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
///
/// # Example
/// ```
/// use tomocal::geometry::Detector;
/// use tomocal::problem::{DetectorChoice, TestProblemOptions};
/// let small = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///     ..Default::default()
/// };
/// // the default: an arc of round(sqrt(2) 8) = 11 rays
/// assert_eq!(small.build()?.nominal.n_rays(), 11);
/// let detector = DetectorChoice::Flat { n_pixels: Some(12) };
/// let flat = TestProblemOptions { detector, ..small };
/// let p = flat.build()?;
/// // 12 pixels at twice the nominal distance (2 image widths = 16): SDD = 32
/// let Detector::Flat { n_pixels, source_detector_distance, .. } = *p.nominal.detector() else {
///     unreachable!()
/// };
/// assert_eq!((n_pixels, source_detector_distance), (12, 32.0));
/// # Ok::<(), tomocal::Error>(())
/// ```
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
///
/// # Example
/// ```
/// use tomocal::problem::{PhantomChoice, TestProblemOptions};
/// let small = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///     ..Default::default()
/// };
/// // a given 8 x 8 image is used as it is
/// let img: Vec<f64> = (0..64).map(|i| (i % 8) as f64 / 8.0).collect();
/// let p = TestProblemOptions { phantom: PhantomChoice::Image(img.clone()), ..small.clone() }
///     .build()?;
/// assert_eq!(p.x_true, img);
/// // an image that is not square is refused
/// let bad = TestProblemOptions { phantom: PhantomChoice::Image(vec![0.0; 10]), ..small };
/// assert!(bad.build().is_err());
/// # Ok::<(), tomocal::Error>(())
/// ```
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
    /// A given square image, row-major, of any side `m` (for example the spine image from an
    /// `.npy` file): used as it is when `m = n`, else resampled to `n x n` (the mean of 4 x 4
    /// bilinear samples per pixel); with [`DataModel::FineGrid`] it is the fine truth the data
    /// are projected from.
    Image(Vec<f64>),
}

/// How a test problem's data are made from its true image.
///
/// The paper's data come from the same projector and the same pixel grid as the reconstruction
/// (the *inverse crime*): the pixel image fits them exactly at the true geometry, and only there,
/// which identifies even what continuous data cannot (the gauge, `docs/calibration.md`). The
/// honest models make the data from the continuous object instead.
///
/// # Example
/// ```
/// use tomocal::linop::{norm2, LinearOperator};
/// use tomocal::problem::{DataModel, PhantomChoice, TestProblemOptions};
/// let small = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///     ..Default::default()
/// };
/// // the inverse crime: the true image fits the noise-free data exactly at the true geometry
/// let p = small.build()?;
/// let mut ax = vec![0.0; p.b.len()];
/// p.true_operator()?.apply(&p.x_true, &mut ax, tomocal::Par::Seq);
/// assert!(ax.iter().zip(&p.b_exact).all(|(a, b)| (a - b).abs() <= 1e-12 * b.abs().max(1.0)));
/// // exact line integrals of the continuous phantom do not
/// let honest = DataModel::honest_for(&PhantomChoice::SheppLogan);
/// assert_eq!(honest, DataModel::ExactLineIntegrals);
/// let q = TestProblemOptions { data: honest, ..small }.build()?;
/// q.true_operator()?.apply(&q.x_true, &mut ax, tomocal::Par::Seq);
/// let misfit: Vec<f64> = ax.iter().zip(&q.b_exact).map(|(a, b)| a - b).collect();
/// assert!(norm2(&misfit) > 1e-3 * norm2(&q.b_exact));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DataModel {
    /// The true `n x n` image projected on its own grid (the paper's; kept for reproduction).
    #[default]
    SameGrid,
    /// Exact line integrals of the analytic phantom (Shepp-Logan, smooth, random ellipses) along
    /// every ray; the true image is the phantom's pixel average (4 x 4 samples per pixel).
    ExactLineIntegrals,
    /// The phantom on a grid `factor` times finer (same extent) projected with the true geometry;
    /// the true image is that fine image's box average. For [`PhantomChoice::Image`] the given
    /// image is the fine one when its side is `factor * n`, else it is resampled to that.
    FineGrid {
        /// Fine pixels per coarse pixel along each side (at least 2).
        factor: usize,
    },
}

impl DataModel {
    /// The honest model for a phantom: exact line integrals for the analytic ones, a 4 times
    /// finer grid for images.
    pub fn honest_for(phantom: &PhantomChoice) -> Self {
        match phantom {
            PhantomChoice::Image(_) => DataModel::FineGrid { factor: 4 },
            _ => DataModel::ExactLineIntegrals,
        }
    }
}

/// The continuous truth behind a test problem's pixel image, for error measures in another
/// frame ([`TestProblem::moved_truth`]).
///
/// # Example
/// ```
/// use tomocal::phantom::Phantom;
/// use tomocal::problem::{PhantomChoice, TestProblemOptions, Truth};
/// let small = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///     ..Default::default()
/// };
/// let p = TestProblemOptions { phantom: PhantomChoice::Smooth, ..small }.build()?;
/// assert_eq!(p.truth_model, Truth::Analytic { phantom: Phantom::smooth(), supersampling: 1 });
/// // unmoved, the truth is the true image; magnified, it changes
/// assert_eq!(p.moved_truth(1.0, 0.0)?, p.x_true);
/// assert_ne!(p.moved_truth(1.05, 0.0)?, p.x_true);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub enum Truth {
    /// An analytic phantom in the grid's [`Frame::PixelCentres`] frame, rasterized with
    /// `supersampling^2` samples per pixel.
    Analytic {
        /// The phantom.
        phantom: Phantom,
        /// Samples per pixel side of the true image.
        supersampling: usize,
    },
    /// A square image of side `side` covering the grid (resampled with `samples^2` bilinear
    /// samples per pixel).
    Image {
        /// Row-major values.
        pixels: Vec<f64>,
        /// Its side.
        side: usize,
        /// Samples per pixel side of the true image.
        samples: usize,
    },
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
/// | `data` | same grid | how the data are made ([`DataModel`]; the paper's is the inverse crime) |
/// | `seed` | 0 | seed of all random draws |
/// | `distance_bound` | 0.5 | bounds `+- distance_bound * R` on distance offsets (`RBounds`) |
/// | `angle_bound` | 0.5 | bounds `+- angle_bound * step` on angle offsets (`angleBounds`) |
///
/// # Example
/// ```
/// use tomocal::problem::TestProblemOptions;
/// let o = TestProblemOptions::default();
/// assert_eq!((o.n, o.angles_deg.len(), o.angles_deg[1], o.n_blocks), (64, 180, 2.0, 4));
/// // the appendix example halves the perturbations and the bounds
/// let a = TestProblemOptions::appendix(3);
/// assert_eq!((a.distance_perturbation, a.distance_bound, a.seed), (0.25, 0.125, 3));
/// // blocks must split the views evenly
/// assert!(TestProblemOptions { n_blocks: 7, ..o.clone() }.validate().is_err());
/// // a small problem: offsets are drawn within the bounds
/// let small = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///     ..o
/// };
/// let p = small.build()?;
/// assert_eq!((p.layout.n_blocks(), p.true_offsets.len()), (2, 4));
/// assert!(p.bounds.contains(&p.true_offsets));
/// # Ok::<(), tomocal::Error>(())
/// ```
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
    /// How the data are made from it.
    pub data: DataModel,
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
            data: DataModel::SameGrid,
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
        if self.n_blocks == 0 || !self.angles_deg.len().is_multiple_of(self.n_blocks) {
            return bad(
                "n_blocks",
                format!("{} (for {} views)", self.n_blocks, self.angles_deg.len()),
                "a positive divisor of the number of views",
            );
        }
        if let PhantomChoice::Image(img) = &self.phantom {
            let side = (img.len() as f64).sqrt().round() as usize;
            if img.is_empty() || side * side != img.len() {
                return bad(
                    "phantom image",
                    format!("{} values", img.len()),
                    "a square image (m x m values)",
                );
            }
            ensure_finite("phantom image", img)?;
            if self.data == DataModel::ExactLineIntegrals {
                return bad(
                    "data",
                    "ExactLineIntegrals".into(),
                    "an analytic phantom for exact line integrals (use FineGrid for images)",
                );
            }
        }
        if let DataModel::FineGrid { factor } = self.data {
            if !(2..=16).contains(&factor) {
                return bad(
                    "data",
                    format!("FineGrid {{ factor: {factor} }}"),
                    "a factor from 2 to 16",
                );
            }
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
    /// The continuous truth `x_true` was made from (for errors in a moved frame).
    pub truth_model: Truth,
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

        let (x_true, truth_model, b_exact) = true_image_and_data(opts, &grid, &truth)?;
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
            truth_model,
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
        let d: Vec<f64> = self
            .b
            .iter()
            .zip(&self.b_exact)
            .map(|(a, e)| a - e)
            .collect();
        norm2(&d)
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

/// The true image, its continuous model and the noise-free data, as `opts.data` says.
fn true_image_and_data(
    opts: &TestProblemOptions,
    grid: &ImageGrid,
    truth: &FanBeam,
) -> Result<(Vec<f64>, Truth, Vec<f64>)> {
    let n = grid.nx();
    let project = |grid: ImageGrid, x: &[f64]| -> Result<Vec<f64>> {
        let a = MatrixFreeProjector::new(grid, truth.clone())?;
        let mut b = crate::limits::zeros(a.nrows(), "test problem data")?;
        a.apply(x, &mut b, Par::rayon(0));
        Ok(b)
    };
    let analytic = match &opts.phantom {
        PhantomChoice::SheppLogan => Some(Phantom::modified_shepp_logan()),
        PhantomChoice::Smooth => Some(Phantom::smooth()),
        PhantomChoice::RandomEllipses { count, seed } => {
            Some(Phantom::random_ellipses(*count, *seed)?)
        }
        PhantomChoice::Image(_) => None,
    };
    match (analytic, &opts.phantom, opts.data) {
        (Some(phantom), _, DataModel::SameGrid) => {
            let x = phantom.rasterize(grid, Frame::PixelCentres, 1)?;
            let b = project(*grid, &x)?;
            let model = Truth::Analytic {
                phantom,
                supersampling: 1,
            };
            Ok((x, model, b))
        }
        (Some(phantom), _, DataModel::ExactLineIntegrals) => {
            let x = phantom.rasterize(grid, Frame::PixelCentres, 4)?;
            let mut b = crate::limits::zeros(truth.data_len(), "test problem data")?;
            let mut k = 0;
            for view in 0..truth.n_views() {
                for ray in truth.rays(view)? {
                    b[k] = phantom.line_integral(&ray, grid, Frame::PixelCentres);
                    k += 1;
                }
            }
            let model = Truth::Analytic {
                phantom,
                supersampling: 4,
            };
            Ok((x, model, b))
        }
        (Some(phantom), _, DataModel::FineGrid { factor }) => {
            let fine = ImageGrid::new(factor * n, factor * n, grid.pixel_size() / factor as f64)?;
            let scale = Frame::PixelCentres.scale(grid);
            let xf = phantom.rasterize_at_scale(&fine, scale, 1)?;
            let b = project(fine, &xf)?;
            let x = crate::resample::box_average(&xf, factor * n, n)?;
            let model = Truth::Image {
                pixels: xf,
                side: factor * n,
                samples: factor,
            };
            Ok((x, model, b))
        }
        (None, PhantomChoice::Image(img), DataModel::FineGrid { factor }) => {
            let m = (img.len() as f64).sqrt().round() as usize;
            let side = factor * n;
            let xf = if m == side {
                img.clone()
            } else {
                crate::resample::resample(img, m, side, 2, None)?
            };
            let fine = ImageGrid::new(side, side, grid.pixel_size() / factor as f64)?;
            let b = project(fine, &xf)?;
            let x = crate::resample::box_average(&xf, side, n)?;
            let model = Truth::Image {
                pixels: xf,
                side,
                samples: factor,
            };
            Ok((x, model, b))
        }
        (None, PhantomChoice::Image(img), _) => {
            let m = (img.len() as f64).sqrt().round() as usize;
            let x = if m == n {
                img.clone()
            } else {
                crate::resample::resample(img, m, n, 4, None)?
            };
            let b = project(*grid, &x)?;
            let model = Truth::Image {
                pixels: img.clone(),
                side: m,
                samples: if m == n { 1 } else { 4 },
            };
            Ok((x, model, b))
        }
        (None, _, _) => unreachable!("only images have no analytic model"),
    }
}

/// A test problem's pieces when its data come from elsewhere (another projector, a finer model,
/// a measurement with a known geometry): see [`TestProblem::from_parts`].
///
/// # Example
/// ```
/// use tomocal::problem::{ProblemParts, TestProblem, TestProblemOptions};
/// let small = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///     ..Default::default()
/// };
/// let p = small.build()?;
/// let parts = ProblemParts {
///     grid: p.grid, nominal: p.nominal.clone(), truth: p.truth.clone(), layout: p.layout,
///     b: p.b.clone(), x_true: p.x_true.clone(), truth_model: p.truth_model.clone(),
///     bounds: p.bounds.clone(),
/// };
/// // data of the wrong length are refused
/// let short = ProblemParts { b: vec![0.0; 3], ..parts.clone() };
/// assert!(TestProblem::from_parts(short).is_err());
/// // the noise is unknown: b_exact is b
/// let q = TestProblem::from_parts(parts)?;
/// assert_eq!(q.b_exact, q.b);
/// assert_eq!(q.noise_norm(), 0.0);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct ProblemParts {
    /// The reconstruction grid.
    pub grid: ImageGrid,
    /// The nominal scan (what BCD starts from).
    pub nominal: FanBeam,
    /// The true scan (the same detector; its views are the nominal ones plus the offsets of
    /// their block).
    pub truth: FanBeam,
    /// How offsets map to views.
    pub layout: ParamLayout,
    /// The data (view-major, noisy or not).
    pub b: Vec<f64>,
    /// The true image on `grid`.
    pub x_true: Vec<f64>,
    /// The continuous truth behind `x_true` (for gauge-free errors).
    pub truth_model: Truth,
    /// Bounds on the offsets.
    pub bounds: Bounds,
}

impl TestProblem {
    /// A test problem from data made elsewhere, so that the protocol
    /// ([`crate::calibration::run_problem`]) can score data that tomocal's projector did not make.
    /// The true offsets are read off the two scans (one pair per block); `b_exact` is set to `b`
    /// (the noise is unknown).
    ///
    /// # Errors
    /// [`Error::DimensionMismatch`] for lengths that do not fit together, [`Error::InvalidGeometry`]
    /// for scans with different detectors or a true scan whose views in one block do not share
    /// their offsets, [`Error::NonFinite`] for NaN or infinity in `b` or `x_true`, and the errors
    /// of [`FanBeam::validate_for`].
    ///
    /// # Example
    /// ```
    /// use tomocal::problem::{ProblemParts, TestProblem, TestProblemOptions};
    /// let p = TestProblemOptions { n: 16, ..Default::default() }.build()?;
    /// // the same problem, taken apart and put back together
    /// let q = TestProblem::from_parts(ProblemParts {
    ///     grid: p.grid, nominal: p.nominal.clone(), truth: p.truth.clone(), layout: p.layout,
    ///     b: p.b.clone(), x_true: p.x_true.clone(), truth_model: p.truth_model.clone(),
    ///     bounds: p.bounds.clone(),
    /// })?;
    /// assert!(q.true_offsets.iter().zip(&p.true_offsets).all(|(a, b)| (a - b).abs() < 1e-9));
    /// # Ok::<(), tomocal::Error>(())
    /// ```
    pub fn from_parts(parts: ProblemParts) -> Result<Self> {
        let ProblemParts {
            grid,
            nominal,
            truth,
            layout,
            b,
            x_true,
            truth_model,
            bounds,
        } = parts;
        crate::error::ensure_len("true views", nominal.n_views(), truth.n_views())?;
        crate::error::ensure_len("layout views", nominal.n_views(), layout.n_views())?;
        crate::error::ensure_len("data b", nominal.data_len(), b.len())?;
        crate::error::ensure_len("x_true", grid.len(), x_true.len())?;
        crate::error::ensure_len("bounds", layout.n_params(), bounds.len())?;
        ensure_finite("data b", &b)?;
        ensure_finite("x_true", &x_true)?;
        if nominal.detector() != truth.detector() {
            return Err(Error::InvalidGeometry {
                view: None,
                reason: "the nominal and the true scan have different detectors".into(),
            });
        }
        nominal.validate_for(&grid)?;
        truth.validate_for(&grid)?;
        let mut true_offsets = vec![0.0; layout.n_params()];
        for k in 0..layout.n_blocks() {
            let views = layout.views_of(k);
            let d = |i: usize| {
                let (n, t) = (nominal.views()[i], truth.views()[i]);
                (t.angle - n.angle, t.distance - n.distance)
            };
            let (da, dr) = d(views.start);
            if let Some(i) = views.clone().find(|&i| {
                let (a, r) = d(i);
                (a - da).abs() > 1e-9 || (r - dr).abs() > 1e-9 * nominal.views()[i].distance
            }) {
                return Err(Error::InvalidGeometry {
                    view: Some(i),
                    reason: format!("the true views of block {k} do not share one offset pair"),
                });
            }
            true_offsets[2 * k] = da;
            true_offsets[2 * k + 1] = dr;
        }
        let n = grid.nx();
        let width = grid.width();
        let options = TestProblemOptions {
            n,
            angles_deg: nominal.angles_deg(),
            distance: nominal.views()[0].distance / width,
            n_blocks: layout.n_blocks(),
            noise_level: 0.0,
            ..Default::default()
        };
        Ok(Self {
            options,
            grid,
            x_true,
            truth_model,
            b_exact: b.clone(),
            b,
            nominal,
            truth,
            layout,
            true_offsets,
            bounds,
        })
    }

    /// The true image moved by the gauge similarity: magnified by `scale` and turned by
    /// `rotation` about the centre, values divided by `scale` ([`Phantom::moved`]), made the
    /// same way as `x_true` (so `moved_truth(1, 0) == x_true` up to rounding). It is the image
    /// the data determine when the geometry is off by that similarity: the reference for
    /// gauge-free image errors.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for a scale that is not positive and finite or a rotation that is
    /// not finite.
    ///
    /// # Example
    /// ```
    /// use tomocal::problem::{DataModel, TestProblemOptions};
    /// let p = TestProblemOptions { n: 16, data: DataModel::ExactLineIntegrals, ..Default::default() }
    ///     .build()?;
    /// let same = p.moved_truth(1.0, 0.0)?;
    /// assert!(same.iter().zip(&p.x_true).all(|(a, b)| (a - b).abs() < 1e-12));
    /// assert_ne!(p.moved_truth(1.05, 0.0)?, p.x_true);
    /// # Ok::<(), tomocal::Error>(())
    /// ```
    pub fn moved_truth(&self, scale: f64, rotation: f64) -> Result<Vec<f64>> {
        let n = self.grid.nx();
        match &self.truth_model {
            Truth::Analytic {
                phantom,
                supersampling,
            } => phantom.moved(scale, rotation)?.rasterize(
                &self.grid,
                Frame::PixelCentres,
                *supersampling,
            ),
            Truth::Image {
                pixels,
                side,
                samples,
            } => {
                if *side == n && scale == 1.0 && rotation == 0.0 {
                    return Ok(pixels.clone());
                }
                crate::resample::resample(pixels, *side, n, *samples, Some((scale, rotation)))
            }
        }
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
