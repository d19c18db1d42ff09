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
use crate::{Error, Result};

/// The longest side (pixels) of the finer grid up to which [`Refine::Auto`] refines.
///
/// The refinement stage assembles the system matrix of the finer grid (four times the nonzeros'
/// memory of the user's grid at factor 2: about 1.6 GB with its transpose for a 512 x 512 grid
/// and 180 views); beyond this side it is left to [`Refine::Always`].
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
/// use tomocal::bcd::FinerGrid;
/// let f = FinerGrid::default();
/// assert_eq!((f.factor, f.records, f.defer_angles), (2, 5, true));
/// assert!(FinerGrid { factor: 1, ..f }.validate().is_err());
/// assert!(FinerGrid { records: 0, ..f }.validate().is_err());
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FinerGrid {
    /// Pixels of the finer grid per pixel side of the user's grid (at least 2). The grid covers
    /// the same square; its pixel size is the user's divided by `factor`.
    pub factor: usize,
    /// Records of the refinement stage (its first is the image on the finer grid at the
    /// geometry the run reached; at least 1). 5 by default (8 until session 15): per view on
    /// honest data, 5 and 8 end within about 0.01 of the floor of each other (Shepp-Logan
    /// N = 128, seeds 0-9; camera N = 64, 20 seeds: 20/20 with 5, 19/20 with 8), and each record
    /// on the finer grid costs about four of the user's grid's (`docs/calibration.md`).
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
}

impl Default for FinerGrid {
    fn default() -> Self {
        Self {
            factor: 2,
            records: 5,
            defer_angles: true,
        }
    }
}

impl FinerGrid {
    /// Checks the options.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for a factor below 2 or no records.
    pub fn validate(&self) -> Result<()> {
        if self.factor < 2 {
            return Err(Error::InvalidOption {
                option: "refine factor",
                value: self.factor.to_string(),
                expected: "at least 2 (pixels of the finer grid per pixel side)",
            });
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

    /// The finer grid over the same square as `grid`.
    ///
    /// # Errors
    /// As [`FinerGrid::validate`]; [`Error::SizeLimit`] when a side overflows and
    /// [`Error::InvalidGeometry`] when it passes [`crate::limits::MAX_GRID_SIDE`] (as
    /// [`ImageGrid::new`]).
    ///
    /// # Example
    /// ```
    /// use tomocal::bcd::FinerGrid;
    /// use tomocal::geometry::ImageGrid;
    /// let grid = ImageGrid::new(4, 3, 0.5)?;
    /// let fine = FinerGrid::default().grid_for(&grid)?;
    /// assert_eq!((fine.nx(), fine.ny(), fine.pixel_size()), (8, 6, 0.25));
    /// assert_eq!((fine.width(), fine.height()), (grid.width(), grid.height()));
    /// # Ok::<(), tomocal::Error>(())
    /// ```
    pub fn grid_for(&self, grid: &ImageGrid) -> Result<ImageGrid> {
        self.validate()?;
        let side = |n: usize| crate::limits::checked_product("finer grid side", &[n, self.factor]);
        ImageGrid::new(
            side(grid.nx())?,
            side(grid.ny())?,
            grid.pixel_size() / self.factor as f64,
        )
    }
}

/// Whether a BCD run ends with records on a finer pixel grid ([`BcdOptions::refine`]).
///
/// The refinement stage starts from the geometry the run reached (on the user's grid) and makes
/// [`FinerGrid::records`] more records on a grid [`FinerGrid::factor`] times finer, with the
/// same method (the geometry step chosen for the finer grid's size); the returned image is the
/// image step on the user's grid at the final geometry. Its records follow the run's in
/// [`super::BcdResult::history`], their image errors measured against the true image repeated
/// onto the finer grid.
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
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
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
                let side = problem.grid.nx().max(problem.grid.ny());
                let per_view = problem.layout.block_size() == 1;
                (per_view && side.saturating_mul(f.factor) <= AUTO_REFINE_SIDE).then_some(f)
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
pub(crate) fn stage_options(options: &BcdOptions, f: FinerGrid) -> BcdOptions {
    BcdOptions {
        max_iter: f.records,
        refine: Refine::Off,
        ..*options
    }
}

/// `x` on `grid` repeated onto the grid `factor` times finer (each pixel a `factor x factor`
/// square of the same value: the same function of position).
pub(crate) fn repeated(grid: &ImageGrid, x: &[f64], factor: usize) -> Vec<f64> {
    let (nx, ny) = (grid.nx(), grid.ny());
    let mut fine = Vec::with_capacity(x.len() * factor * factor);
    for row in 0..ny {
        let line = &x[row * nx..(row + 1) * nx];
        for _ in 0..factor {
            for &v in line {
                fine.extend(std::iter::repeat_n(v, factor));
            }
        }
    }
    fine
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
        let f = FinerGrid::default();
        let half = AUTO_REFINE_SIDE / 2;
        assert!(on(&views, half, Refine::Auto(f)));
        assert!(!on(&views, half + 1, Refine::Auto(f)));
        assert!(!on(&blocks, 8, Refine::Auto(f)));
        assert!(on(&blocks, 8, Refine::Always(f)));
        assert!(on(&views, half + 1, Refine::Always(f)));
        assert!(!on(&views, 8, Refine::Off));
        // the side limit counts the finer grid
        let triple = FinerGrid { factor: 3, ..f };
        assert!(on(&views, AUTO_REFINE_SIDE / 3, Refine::Auto(triple)));
        assert!(!on(&views, half, Refine::Auto(triple)));
    }

    #[test]
    fn angles_held_pins_each_angle_at_its_clamped_start_and_keeps_the_distances() {
        let bounds = Bounds::new(vec![-0.1, -2.0, -0.1, -3.0], vec![0.1, 2.0, 0.1, 3.0]).unwrap();
        let held = angles_held(&bounds, &[0.05, 1.5, 0.4, -1.0]).unwrap();
        assert_eq!(held.lower(), [0.05, -2.0, 0.1, -3.0]);
        assert_eq!(held.upper(), [0.05, 2.0, 0.1, 3.0]);
    }

    #[test]
    fn repeated_copies_each_pixel_into_its_square() {
        let grid = ImageGrid::new(3, 2, 1.0).unwrap();
        let x = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let fine = repeated(&grid, &x, 2);
        let fine_grid = FinerGrid::default().grid_for(&grid).unwrap();
        assert_eq!(fine.len(), fine_grid.len());
        for row in 0..4 {
            for col in 0..6 {
                // the fine pixel's centre lies in the coarse pixel (row / 2, col / 2)
                let (cx, cy) = fine_grid.pixel_centre(row, col);
                let coarse = (0..2)
                    .flat_map(|r| (0..3).map(move |c| (r, c)))
                    .find(|&(r, c)| {
                        let (px, py) = grid.pixel_centre(r, c);
                        (cx - px).abs() < 0.5 && (cy - py).abs() < 0.5
                    })
                    .unwrap();
                assert_eq!(fine[row * 6 + col], x[coarse.0 * 3 + coarse.1]);
            }
        }
    }
}
