//! The refinement stage: the last records of a run on a finer pixel grid.
//!
//! Why: per view, the pixel model's own error dominates the data misfit on sharp images (on the
//! modified Shepp-Logan at 64^2 with exact line integrals and 1% noise, the misfit at the true
//! geometry is 7.4% of the data, at a 2x finer grid 1.0%), and 360 per-view unknowns fit part
//! of that error: the estimate's misfit (6.7%) is lower than the truth's, so no optimizer on
//! that grid can find the truth. On a 2x finer grid the same estimate fits worse than the truth
//! (2.0% against 1.0%), and a few records there move the geometry toward it. Finer still (3x,
//! 4x) the image has more unknowns than the data can determine and it fits everything
//! (`docs/calibration.md`, "Refinement on a finer grid").

use super::{BcdOptions, BcdProblem};
use crate::bounds::Bounds;
use crate::geometry::ImageGrid;
use crate::projector::Kernel;
use crate::{Error, Result};

/// The longest side (pixels) of the finer grid up to which [`Refine::Auto`] refines.
///
/// The refinement stage assembles the system matrix of the finer grid (about the factor squared
/// times the nonzeros' memory of the user's grid: about 1.6 GB with its transpose for a 512 x 512
/// finer grid and 180 views); beyond this side it is left to [`Refine::Always`].
///
/// # Example
/// ```
/// use tomocal::bcd::{FinerGrid, Refine, AUTO_REFINE_SIDE};
/// assert_eq!(AUTO_REFINE_SIDE, 512);
/// assert_eq!(Refine::default(), Refine::Auto(FinerGrid::default()));
/// ```
pub const AUTO_REFINE_SIDE: usize = 512;

/// How much finer the refinement stage's grid is, how many records it makes, and whether the
/// angles wait for it.
///
/// # Example
/// ```
/// use tomocal::bcd::{FinerGrid, AUTO_VARPRO_SIDE};
/// use tomocal::geometry::ImageGrid;
/// let f = FinerGrid::default();
/// use tomocal::projector::Kernel;
/// assert_eq!((f.factor, f.records, f.defer_angles, f.kernel), (None, 5, true, None));
/// // automatic factor and kernel: 2 and Joseph's below AUTO_VARPRO_SIDE pixels a side, 1.5 and
/// // the line-intersection kernel from there
/// let (small, large) = (ImageGrid::square(64)?, ImageGrid::square(AUTO_VARPRO_SIDE)?);
/// assert_eq!((f.factor_for(&small), f.kernel_for(&small)), (2.0, Kernel::Joseph));
/// assert_eq!((f.factor_for(&large), f.kernel_for(&large)), (1.5, Kernel::LineIntersection));
/// let line = FinerGrid { kernel: Some(Kernel::LineIntersection), ..f };
/// assert_eq!(line.kernel_for(&small), Kernel::LineIntersection);
/// assert!(FinerGrid { factor: Some(1.0), ..f }.validate().is_err());
/// assert!(FinerGrid { factor: Some(f64::NAN), ..f }.validate().is_err());
/// assert!(FinerGrid { records: 0, ..f }.validate().is_err());
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FinerGrid {
    /// The user's pixel size over the finer grid's (above 1); `None`, the default, picks it from
    /// the user's grid ([`FinerGrid::factor_for`]): 2 below [`super::AUTO_VARPRO_SIDE`] pixels a
    /// side, 1.5 from there. Why: the finer grid should have about as many pixels as there are
    /// data. With more the image can fit every view whatever its geometry: per view at N = 128
    /// (180 views of 181 rays, 32,580 data) the 2x grid has 65,536 pixels, its image fits the
    /// data to 0.4-0.55% against 1% noise, and a view's distance off by 0.01 image widths no
    /// longer changes the misfit; the 1.5x grid (36,864 pixels) cured four of camera's five
    /// failures of 50 and lowered Shepp-Logan's image errors. At N = 64 the 2x grid (16,384
    /// pixels for 16,380 data) was better than 1.5x and 2.5x. The count is a guide, not a law:
    /// on the spine at 256^2 (as many pixels as data already) 2x ended a little lower than 1.5x
    /// (median image/floor 0.993 against 1.011 over 20 seeds; `docs/calibration.md`, "The finer
    /// grid's size").
    pub factor: Option<f64>,
    /// Records of the refinement stage (its first is the image on the finer grid at the
    /// geometry the run reached; at least 1). 5 by default (8 until session 15): per view on
    /// honest data, 5 and 8 end within about 0.01 of the floor of each other (Shepp-Logan
    /// N = 128, seeds 0-9; camera N = 64, 20 seeds: 20/20 with 5, 19/20 with 8), and each record
    /// on the finer grid costs about four of the user's grid's at factor 2 (`docs/calibration.md`).
    pub records: usize,
    /// Hold every angle offset at its start (`p0`, or zero) until the refinement stage, which
    /// estimates the angles with the distances (the default). Why: per view on sharp-edged
    /// objects the user's pixel grid moves the angles' optimum by more than their bounds (the
    /// estimate carries no information about the true angles), and a distance fit beside those
    /// angles inherits their error; the finer grid's pixel model moves them less. Measured per
    /// view on honest data at N = 128: Shepp-Logan 20/20 instead of 13/20, the three images
    /// 10/10 each as before with lower median errors, and 25-40% less time
    /// (`docs/calibration.md`, "Per-view angles").
    pub defer_angles: bool,
    /// How the finer grid's projectors sample the image; `None`, the default, picks it from the
    /// user's grid ([`FinerGrid::kernel_for`]): Joseph's kernel below
    /// [`super::AUTO_VARPRO_SIDE`] pixels a side, the line-intersection kernel from there. Why:
    /// along rays that run with the pixel rows the line kernel's projection is a staircase in the
    /// ray's position, and per view at N = 64 the views near 0 and 180 degrees fitted it with
    /// their distances 0.02-0.06 widths short (Shepp-Logan 42/50); with Joseph's kernel, whose
    /// projection is continuous, 50/50 (camera 50/50 -> 48/50, grass and retina 50/50 both).
    /// From 128 pixels the line kernel already succeeds on every family (`docs/calibration.md`,
    /// "The refinement stage's kernel").
    pub kernel: Option<Kernel>,
}

impl Default for FinerGrid {
    fn default() -> Self {
        Self {
            factor: None,
            records: 5,
            defer_angles: true,
            kernel: None,
        }
    }
}

impl FinerGrid {
    /// Checks the options.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for a factor that is not a finite number above 1, or no records.
    pub fn validate(&self) -> Result<()> {
        if let Some(f) = self.factor {
            if !(f.is_finite() && f > 1.0) {
                return Err(Error::InvalidOption {
                    option: "refine factor",
                    value: f.to_string(),
                    expected:
                        "a finite number above 1 (the user's pixel size over the finer grid's)",
                });
            }
        }
        if self.records == 0 {
            return Err(Error::InvalidOption {
                option: "refine records",
                value: "0".into(),
                expected: "at least 1 record",
            });
        }
        Ok(())
    }

    /// The factor used on `grid`: [`FinerGrid::factor`], or the automatic one when it is `None`.
    pub fn factor_for(&self, grid: &ImageGrid) -> f64 {
        self.factor
            .unwrap_or(if grid.nx().max(grid.ny()) < super::AUTO_VARPRO_SIDE {
                2.0
            } else {
                1.5
            })
    }

    /// The kernel used on the finer grid of `grid`: [`FinerGrid::kernel`], or the automatic one
    /// when it is `None`.
    pub fn kernel_for(&self, grid: &ImageGrid) -> Kernel {
        self.kernel
            .unwrap_or(if grid.nx().max(grid.ny()) < super::AUTO_VARPRO_SIDE {
                Kernel::Joseph
            } else {
                Kernel::LineIntersection
            })
    }

    /// The finer grid over `grid`'s rectangle: pixel size `grid`'s over [`FinerGrid::factor_for`],
    /// each side the user's times the factor rounded up (so it covers the user's rectangle,
    /// centred on it; exactly when the product is whole).
    ///
    /// # Errors
    /// As [`FinerGrid::validate`]; [`Error::InvalidGeometry`] when a side passes
    /// [`crate::limits::MAX_GRID_SIDE`] (as [`ImageGrid::new`]).
    ///
    /// # Example
    /// ```
    /// use tomocal::bcd::FinerGrid;
    /// use tomocal::geometry::ImageGrid;
    /// let grid = ImageGrid::new(4, 3, 0.5)?;
    /// let fine = FinerGrid::default().grid_for(&grid)?;
    /// assert_eq!((fine.nx(), fine.ny(), fine.pixel_size()), (8, 6, 0.25));
    /// assert_eq!((fine.width(), fine.height()), (grid.width(), grid.height()));
    /// // 1.5 times finer: 4 x 3 pixels become 6 x 5 (4.5 rounded up), a third of a pixel each
    /// let f = FinerGrid { factor: Some(1.5), ..Default::default() }.grid_for(&grid)?;
    /// assert_eq!((f.nx(), f.ny()), (6, 5));
    /// assert!((f.pixel_size() - 0.5 / 1.5).abs() < 1e-15);
    /// # Ok::<(), tomocal::Error>(())
    /// ```
    pub fn grid_for(&self, grid: &ImageGrid) -> Result<ImageGrid> {
        self.validate()?;
        let f = self.factor_for(grid);
        // `as` saturates: a side past the limit is refused by `ImageGrid::new`
        let side = |n: usize| (n as f64 * f - 1e-9).ceil() as usize;
        ImageGrid::new(side(grid.nx()), side(grid.ny()), grid.pixel_size() / f)
    }
}

/// Whether a BCD run ends with records on a finer pixel grid ([`BcdOptions::refine`]).
///
/// The refinement stage starts from the geometry the run reached (on the user's grid) and makes
/// [`FinerGrid::records`] more records on a grid [`FinerGrid::factor_for`] times finer (2 below
/// 128 pixels a side, 1.5 from there, by default) with the kernel [`FinerGrid::kernel_for`]
/// (Joseph's below 128 pixels, the line-intersection kernel from there, by default), with the
/// same method (the geometry step chosen for the finer grid's size); the returned image is the
/// image step on the user's grid at the final geometry. Its records follow the run's in [`super::BcdResult::history`], their
/// image errors measured against the true image sampled onto the finer grid.
///
/// # Example
/// ```
/// use tomocal::bcd::{Bcd, BcdOptions, BcdProblem, FinerGrid, Refine};
/// use tomocal::observe::NoObserver;
/// use tomocal::problem::{DataModel, TestProblemOptions};
/// // per view (8 views, 8 blocks) on a 16 x 16 image: Auto refines
/// let p = TestProblemOptions {
///     n: 16, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 8,
///     data: DataModel::ExactLineIntegrals, ..Default::default()
/// }.build()?;
/// let run = |refine| {
///     let options = BcdOptions { max_iter: 3, refine, ..Default::default() };
///     Bcd::default().with_options(options).run(&BcdProblem::from_test(&p), &mut NoObserver)
/// };
/// let refined = run(Refine::default())?;
/// let plain = run(Refine::Off)?;
/// // the refinement stage's records follow the run's, numbered on
/// let extra = refined.history.len() - plain.history.len();
/// assert!(extra >= 1 && extra <= FinerGrid::default().records);
/// assert!(refined.history.iter().enumerate().all(|(i, r)| r.iter == i + 1));
/// assert_eq!(refined.x.len(), 256); // the image is on the user's grid
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Refine {
    /// No refinement stage.
    Off,
    /// The default: [`Refine::Always`] when every view is its own block and the finer grid's
    /// longer side is at most [`AUTO_REFINE_SIDE`]; otherwise off. Blocks of views calibrate on
    /// the user's grid already (the appendix protocol: 100/100 seeds).
    Auto(FinerGrid),
    /// A refinement stage whatever the layout and size.
    Always(FinerGrid),
}

impl Default for Refine {
    fn default() -> Self {
        Refine::Auto(FinerGrid::default())
    }
}

impl Refine {
    /// Checks the options.
    ///
    /// # Errors
    /// As [`FinerGrid::validate`].
    pub fn validate(&self) -> Result<()> {
        match self {
            Refine::Off => Ok(()),
            Refine::Auto(f) | Refine::Always(f) => f.validate(),
        }
    }

    /// The finer grid's options when `problem` gets a refinement stage (`None`: it does not).
    ///
    /// # Example
    /// ```
    /// use tomocal::bcd::{BcdProblem, FinerGrid, Refine};
    /// use tomocal::problem::TestProblemOptions;
    /// let angles: Vec<f64> = (0..8).map(|k| 45.0 * k as f64).collect();
    /// let p = |n_blocks| TestProblemOptions { n: 8, angles_deg: angles.clone(), n_blocks, ..Default::default() }.build();
    /// let (per_view, blocks) = (p(8)?, p(2)?);
    /// assert_eq!(Refine::default().stage_for(&BcdProblem::from_test(&per_view)), Some(FinerGrid::default()));
    /// assert_eq!(Refine::default().stage_for(&BcdProblem::from_test(&blocks)), None);
    /// # Ok::<(), tomocal::Error>(())
    /// ```
    pub fn stage_for(&self, problem: &BcdProblem) -> Option<FinerGrid> {
        match *self {
            Refine::Off => None,
            Refine::Always(f) => Some(f),
            Refine::Auto(f) => {
                let per_view = problem.layout.block_size() == 1;
                let small = f
                    .grid_for(&problem.grid)
                    .is_ok_and(|g| g.nx().max(g.ny()) <= AUTO_REFINE_SIDE);
                (per_view && small).then_some(f)
            }
        }
    }
}

/// The first stage's bounds when the angles wait for the finer grid
/// ([`FinerGrid::defer_angles`]): each angle offset held at its value in `start` (clamped into
/// its bounds), the distances' bounds as they are. `start` has the bounds' length.
pub(crate) fn angles_held(bounds: &Bounds, start: &[f64]) -> Result<Bounds> {
    let (mut lower, mut upper) = (bounds.lower().to_vec(), bounds.upper().to_vec());
    for k in (0..lower.len()).step_by(2) {
        let held = start[k].clamp(lower[k], upper[k]);
        lower[k] = held;
        upper[k] = held;
    }
    Bounds::new(lower, upper)
}

/// The options of the refinement stage: the run's, for `f.records` records, without another
/// refinement.
pub(crate) fn stage_options(options: &BcdOptions, f: FinerGrid, grid: &ImageGrid) -> BcdOptions {
    BcdOptions {
        max_iter: f.records,
        refine: Refine::Off,
        kernel: f.kernel_for(grid),
        ..*options
    }
}

/// `x` on `grid` sampled onto `fine` (a grid centred on the same point): each fine pixel takes
/// the value of the user's pixel that holds its centre, zero outside the user's grid. For a
/// whole factor this repeats each pixel into its square (the same function of position).
pub(crate) fn sampled(grid: &ImageGrid, fine: &ImageGrid, x: &[f64]) -> Vec<f64> {
    let (nx, ny) = (grid.nx(), grid.ny());
    let (p, q) = (grid.pixel_size(), fine.pixel_size());
    // the index of the user's pixel that holds fine pixel `j`'s centre along one axis
    let coarse = |j: usize, n: usize, n_fine: usize| -> Option<usize> {
        let from_edge = (j as f64 + 0.5) * q - (n_fine as f64 * q - n as f64 * p) / 2.0;
        let i = (from_edge / p).floor();
        (i >= 0.0 && i < n as f64).then_some(i as usize)
    };
    let cols: Vec<Option<usize>> = (0..fine.nx()).map(|c| coarse(c, nx, fine.nx())).collect();
    let mut out = Vec::with_capacity(fine.len());
    for row in 0..fine.ny() {
        let r = coarse(row, ny, fine.ny());
        out.extend(cols.iter().map(|c| match (r, c) {
            (Some(r), Some(c)) => x[r * nx + c],
            _ => 0.0,
        }));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problem::TestProblemOptions;

    #[test]
    fn auto_refines_per_view_up_to_the_side_limit() {
        let per_view = |n_blocks| {
            TestProblemOptions {
                n: 8,
                angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(),
                n_blocks,
                ..Default::default()
            }
            .build()
            .unwrap()
        };
        let (views, blocks) = (per_view(8), per_view(2));
        let on = |p: &crate::problem::TestProblem, side: usize, refine: Refine| {
            let problem = BcdProblem {
                grid: ImageGrid::square(side).unwrap(),
                ..BcdProblem::from_test(p)
            };
            refine.stage_for(&problem).is_some()
        };
        let f = FinerGrid {
            factor: Some(2.0),
            ..Default::default()
        };
        let half = AUTO_REFINE_SIDE / 2;
        assert!(on(&views, half, Refine::Auto(f)));
        assert!(!on(&views, half + 1, Refine::Auto(f)));
        assert!(!on(&blocks, 8, Refine::Auto(f)));
        assert!(on(&blocks, 8, Refine::Always(f)));
        assert!(on(&views, half + 1, Refine::Always(f)));
        assert!(!on(&views, 8, Refine::Off));
        // the side limit counts the finer grid
        let triple = FinerGrid {
            factor: Some(3.0),
            ..f
        };
        assert!(on(&views, AUTO_REFINE_SIDE / 3, Refine::Auto(triple)));
        assert!(!on(&views, half, Refine::Auto(triple)));
        // the automatic factor from 128 pixels a side is 1.5: 341 x 1.5 rounds up to 512
        let auto = Refine::default();
        assert!(on(&views, 341, auto));
        assert!(!on(&views, 342, auto));
    }

    #[test]
    fn angles_held_pins_each_angle_at_its_clamped_start_and_keeps_the_distances() {
        let bounds = Bounds::new(vec![-0.1, -2.0, -0.1, -3.0], vec![0.1, 2.0, 0.1, 3.0]).unwrap();
        let held = angles_held(&bounds, &[0.05, 1.5, 0.4, -1.0]).unwrap();
        assert_eq!(held.lower(), [0.05, -2.0, 0.1, -3.0]);
        assert_eq!(held.upper(), [0.05, 2.0, 0.1, 3.0]);
    }

    /// Checks `sampled` against the pixel geometry: each fine pixel holds the value of the
    /// user's pixel whose square holds its centre, zero where none does.
    fn check_sampled(grid: ImageGrid, factor: f64) {
        let x: Vec<f64> = (0..grid.len()).map(|k| 1.0 + k as f64).collect();
        let f = FinerGrid {
            factor: Some(factor),
            ..Default::default()
        };
        let fine_grid = f.grid_for(&grid).unwrap();
        let fine = sampled(&grid, &fine_grid, &x);
        assert_eq!(fine.len(), fine_grid.len());
        let h = grid.pixel_size() / 2.0;
        for row in 0..fine_grid.ny() {
            for col in 0..fine_grid.nx() {
                let (cx, cy) = fine_grid.pixel_centre(row, col);
                let holder = (0..grid.ny())
                    .flat_map(|r| (0..grid.nx()).map(move |c| (r, c)))
                    .find(|&(r, c)| {
                        let (px, py) = grid.pixel_centre(r, c);
                        (cx - px).abs() < h && (cy - py).abs() < h
                    });
                let want = holder.map_or(0.0, |(r, c)| x[r * grid.nx() + c]);
                assert_eq!(
                    fine[row * fine_grid.nx() + col],
                    want,
                    "{factor}: ({row}, {col})"
                );
            }
        }
    }

    #[test]
    fn sampled_repeats_each_pixel_into_its_square_for_a_whole_factor() {
        check_sampled(ImageGrid::new(3, 2, 1.0).unwrap(), 2.0);
        check_sampled(ImageGrid::new(2, 3, 0.5).unwrap(), 3.0);
    }

    #[test]
    fn sampled_takes_the_pixel_under_each_centre_for_a_fractional_factor() {
        // 4 x 3 pixels at 1.45: 6 x 5 fine pixels, the last row's centres outside the user's
        // grid (factors chosen so that no fine centre falls on a pixel boundary)
        check_sampled(ImageGrid::new(4, 3, 1.0).unwrap(), 1.45);
        check_sampled(ImageGrid::new(5, 5, 0.25).unwrap(), 1.3);
    }
}
