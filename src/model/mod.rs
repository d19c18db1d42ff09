//! Geometry models: a parameter vector mapped to every view's flat-detector geometry, with exact
//! derivatives.
//!
//! A model starts from a nominal [`VecScan`] (ASTRA's `fanflat_vec` rows: source, detector centre,
//! detector step per view) and applies a sequence of [`ViewTransform`]s, each with its parameters
//! shared per view, per block of consecutive views, or by all views ([`Sharing`]). Built in:
//!
//! | transform | parameters (units) | what it models |
//! |---|---|---|
//! | [`SourceAngleDistance`] | `dtheta` (rad), `dR` (length) | the paper's per-view source angle and distance |
//! | [`DetectorShift`] | `shift_px` (detector pixels) | detector offset; global = centre-of-rotation offset |
//! | [`DetectorTilt`] | `tilt` (rad) | in-plane detector rotation about its centre |
//! | [`SourceDetectorDistance`] | `dsdd` (length) | detector moved along the source-to-detector line |
//! | [`RigidMotion`] | `tx`, `ty` (length), `phi` (rad) | object motion between views |
//!
//! A user model implements [`ViewTransform`]: how it moves a row and the derivative of that
//! (with respect to its parameters and to the incoming row). The chain rule through the
//! sequence and the exact derivative of the line-intersection projector
//! ([`crate::projector::VecProjector::row_gradients`]) give [`GeometryModel::view_jacobian`],
//! the Jacobian of a view's projection with respect to every parameter that moves it. See
//! `docs/geometry-models.md` for each model's gauge (what the data cannot see).
//!
//! # Example
//! ```
//! use tomocal::geometry::{Detector, FanBeam, VecScan};
//! use tomocal::model::{DetectorShift, GeometryModel, Sharing, SourceAngleDistance};
//! let scan = FanBeam::from_degrees(&[0.0, 90.0, 180.0], 50.0, Detector::flat(9, 1.0, 80.0).unwrap()).unwrap();
//! let model = GeometryModel::new(VecScan::from_fan_beam(&scan).unwrap())
//!     .with(DetectorShift, Sharing::Global).unwrap()
//!     .with(SourceAngleDistance, Sharing::PerView).unwrap();
//! assert_eq!(model.n_params(), 1 + 3 * 2);
//! let mut p = vec![0.0; 7];
//! p[0] = 2.0; // the detector 2 pixels along its axis, in every view
//! let rows = model.scan(&p).unwrap();
//! let moved = rows.rows()[1].detector_centre;
//! let nominal = model.nominal().rows()[1].detector_centre;
//! let step = model.nominal().rows()[1].detector_step;
//! assert!((moved[0] - nominal[0] - 2.0 * step[0]).abs() < 1e-12);
//! assert!((moved[1] - nominal[1] - 2.0 * step[1]).abs() < 1e-12);
//! ```

mod transforms;

pub use transforms::{
    DetectorShift, DetectorTilt, RigidMotion, SourceAngleDistance, SourceDetectorDistance,
};

use crate::error::{Error, Result};
use crate::geometry::{FanFlatVec, ImageGrid, VecScan};
use crate::projector::siddon::GridFrame;
use crate::projector::{row_gradients, Kernel};
use faer::Mat;
use std::ops::Range;
use std::sync::Arc;

/// A change of one view's geometry, with its derivative.
///
/// Rows are handled as ASTRA's six numbers `[srcX, srcY, dX, dY, uX, uY]`
/// ([`FanFlatVec::to_array`]). Implementations must be deterministic and smooth in `p` and in
/// the row where they are used.
///
/// # Example
/// A user model: the source alone slides along x by `p[0]` (say a loose source mount).
/// ```
/// use tomocal::geometry::FanFlatVec;
/// use tomocal::model::{check_transform, ViewTransform};
/// #[derive(Debug)]
/// struct SourceSlide;
/// impl ViewTransform for SourceSlide {
///     fn name(&self) -> &'static str { "source-slide" }
///     fn param_names(&self) -> &'static [&'static str] { &["dx"] }
///     fn apply(&self, p: &[f64], r: &FanFlatVec) -> FanFlatVec {
///         FanFlatVec { source: [r.source[0] + p[0], r.source[1]], ..*r }
///     }
///     fn derivatives(&self, _p: &[f64], _r: &FanFlatVec, dp: &mut [[f64; 6]], dr: &mut [[f64; 6]; 6]) {
///         dp[0] = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
///         *dr = [[0.0; 6]; 6];
///         for i in 0..6 { dr[i][i] = 1.0; }
///     }
/// }
/// let row = FanFlatVec { source: [0.0, 40.0], detector_centre: [0.0, -30.0], detector_step: [-1.0, 0.0] };
/// assert!(check_transform(&SourceSlide, &[0.3], &row) < 1e-8);
/// ```
pub trait ViewTransform: Send + Sync + std::fmt::Debug {
    /// A short name for reports.
    fn name(&self) -> &'static str;

    /// One name per parameter; their number is the parameter count of one group.
    fn param_names(&self) -> &'static [&'static str];

    /// The row moved by parameters `p` (length [`Self::param_names`]).
    fn apply(&self, p: &[f64], row: &FanFlatVec) -> FanFlatVec;

    /// The derivatives of [`Self::apply`] at `(p, row)`: `d_params[k][a]` is the derivative of
    /// output entry `a` in parameter `k`, `d_row[a][b]` that of output entry `a` in input entry
    /// `b`.
    fn derivatives(
        &self,
        p: &[f64],
        row: &FanFlatVec,
        d_params: &mut [[f64; 6]],
        d_row: &mut [[f64; 6]; 6],
    );
}

/// The largest difference between a transform's derivatives and central differences of its
/// [`ViewTransform::apply`] at `(p, row)`, relative to the row's size: a check for user models.
///
/// # Panics
/// When `p` is shorter than the transform's [`ViewTransform::param_names`].
///
/// # Example
/// ```
/// use tomocal::geometry::FanFlatVec;
/// use tomocal::model::{check_transform, DetectorShift, ViewTransform};
/// let row = FanFlatVec { source: [0.0, 40.0], detector_centre: [0.0, -30.0],
///                        detector_step: [-1.0, 0.0] };
/// // a built-in transform passes ...
/// assert!(check_transform(&DetectorShift, &[0.5], &row) < 1e-8);
/// // ... one whose derivative is off by a factor 2 does not
/// #[derive(Debug)]
/// struct Doubled;
/// impl ViewTransform for Doubled {
///     fn name(&self) -> &'static str { "doubled" }
///     fn param_names(&self) -> &'static [&'static str] { &["shift_px"] }
///     fn apply(&self, p: &[f64], r: &FanFlatVec) -> FanFlatVec { DetectorShift.apply(p, r) }
///     fn derivatives(&self, p: &[f64], r: &FanFlatVec, dp: &mut [[f64; 6]],
///                    dr: &mut [[f64; 6]; 6]) {
///         DetectorShift.derivatives(p, r, dp, dr);
///         dp[0].iter_mut().for_each(|v| *v *= 2.0);
///     }
/// }
/// assert!(check_transform(&Doubled, &[0.5], &row) > 0.01);
/// ```
pub fn check_transform(t: &dyn ViewTransform, p: &[f64], row: &FanFlatVec) -> f64 {
    let k = t.param_names().len();
    let mut dp = vec![[0.0; 6]; k];
    let mut dr = [[0.0; 6]; 6];
    t.derivatives(p, row, &mut dp, &mut dr);
    let scale = row.to_array().iter().fold(1.0f64, |m, v| m.max(v.abs()));
    let h = 1e-6 * scale;
    let mut worst = 0.0f64;
    for (i, dpi) in dp.iter().enumerate() {
        let (mut a, mut b) = (p.to_vec(), p.to_vec());
        let hp = 1e-6 * p[i].abs().max(1.0);
        a[i] += hp;
        b[i] -= hp;
        let (ya, yb) = (t.apply(&a, row).to_array(), t.apply(&b, row).to_array());
        for e in 0..6 {
            worst = worst.max(((ya[e] - yb[e]) / (2.0 * hp) - dpi[e]).abs() / scale);
        }
    }
    for j in 0..6 {
        let (mut a, mut b) = (row.to_array(), row.to_array());
        a[j] += h;
        b[j] -= h;
        let ya = t.apply(p, &FanFlatVec::from_array(a)).to_array();
        let yb = t.apply(p, &FanFlatVec::from_array(b)).to_array();
        for e in 0..6 {
            worst = worst.max(((ya[e] - yb[e]) / (2.0 * h) - dr[e][j]).abs());
        }
    }
    worst
}

/// How the views share a transform's parameters.
///
/// # Example
/// ```
/// use tomocal::geometry::{Detector, FanBeam, VecScan};
/// use tomocal::model::{DetectorShift, GeometryModel, Sharing};
/// let det = Detector::flat(9, 1.0, 70.0)?;
/// let scan = FanBeam::from_degrees(&[0.0, 90.0, 180.0, 270.0], 40.0, det)?;
/// let nominal = VecScan::from_fan_beam(&scan)?;
/// let count =
///     |s| GeometryModel::new(nominal.clone()).with(DetectorShift, s).map(|m| m.n_params());
/// assert_eq!(count(Sharing::PerView)?, 4);
/// assert_eq!(count(Sharing::Blocks(2))?, 2);
/// assert_eq!(count(Sharing::Global)?, 1);
/// // 3 blocks cannot split 4 views
/// assert!(count(Sharing::Blocks(3)).is_err());
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sharing {
    /// Every view has its own parameters.
    PerView,
    /// `n` blocks of consecutive views (the number of views must be a multiple of `n`).
    Blocks(usize),
    /// One set for all views.
    Global,
}

/// One transform of a model with its sharing.
///
/// # Example
/// ```
/// use tomocal::geometry::{Detector, FanBeam, VecScan};
/// use tomocal::model::{DetectorShift, GeometryModel, Sharing, SourceAngleDistance};
/// let det = Detector::flat(9, 1.0, 70.0)?;
/// let scan = FanBeam::from_degrees(&[0.0, 90.0, 180.0, 270.0], 40.0, det)?;
/// let nominal = VecScan::from_fan_beam(&scan)?;
/// let model = GeometryModel::new(nominal)
///     .with(DetectorShift, Sharing::Global)?
///     .with(SourceAngleDistance, Sharing::Blocks(2))?;
/// let t = &model.terms()[1];
/// // two blocks of (dtheta, dR), after the one global shift
/// assert_eq!((t.groups(), t.group_len(), t.params()), (2, 2, 1..5));
/// assert_eq!((t.group_of(1, 4), t.group_of(2, 4)), (0, 1));
/// assert_eq!(t.transform.name(), "source-angle-distance");
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct Term {
    /// The transform.
    pub transform: Arc<dyn ViewTransform>,
    /// How its parameters are shared.
    pub sharing: Sharing,
    groups: usize,
    offset: usize,
}

impl Term {
    /// Number of parameter groups (views, blocks, or 1).
    pub fn groups(&self) -> usize {
        self.groups
    }

    /// Parameters per group.
    pub fn group_len(&self) -> usize {
        self.transform.param_names().len()
    }

    /// The group of view `view`.
    pub fn group_of(&self, view: usize, n_views: usize) -> usize {
        match self.sharing {
            Sharing::PerView => view,
            Sharing::Blocks(n) => view / (n_views / n),
            Sharing::Global => 0,
        }
    }

    /// The range of this term's parameters in the model's vector.
    pub fn params(&self) -> Range<usize> {
        self.offset..self.offset + self.groups * self.group_len()
    }
}

/// A nominal scan and the transforms applied to it (see the [module docs](self)).
///
/// The parameter vector holds the terms in the order they were added; within a term, group by
/// group, each group's parameters in [`ViewTransform::param_names`] order. Transforms apply in
/// the order added: each sees the row the previous ones produced.
///
/// # Example
/// ```
/// use tomocal::geometry::{Detector, FanBeam, VecScan};
/// use tomocal::model::{DetectorShift, GeometryModel, Sharing, SourceAngleDistance};
/// let det = Detector::flat(9, 1.0, 70.0)?;
/// let scan = FanBeam::from_degrees(&[0.0, 90.0, 180.0, 270.0], 40.0, det)?;
/// let nominal = VecScan::from_fan_beam(&scan)?;
/// let model = GeometryModel::new(nominal.clone())
///     .with(DetectorShift, Sharing::Global)?
///     .with(SourceAngleDistance, Sharing::PerView)?;
/// assert_eq!(model.n_params(), 1 + 4 * 2);
/// assert_eq!(model.label(0), "detector-shift[global].shift_px");
/// assert_eq!(model.label(6), "source-angle-distance[view 2].dR");
/// assert_eq!(model.global_params(), [0]);
/// assert_eq!(model.view_params(2), [0, 5, 6]);
/// // zero parameters give the nominal scan back
/// assert_eq!(model.scan(&vec![0.0; 9])?.rows(), nominal.rows());
/// assert!(model.scan(&[0.0; 3]).is_err()); // wrong length
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct GeometryModel {
    nominal: VecScan,
    terms: Vec<Term>,
    n_params: usize,
}

/// The Jacobian of one view's projection: `values[(j, k)] = ∂(A x)_j / ∂p[params[k]]`.
///
/// # Example
/// ```
/// use tomocal::geometry::{Detector, FanBeam, ImageGrid, VecScan};
/// use tomocal::model::{DetectorShift, GeometryModel, Sharing, SourceAngleDistance};
/// let grid = ImageGrid::square(8)?;
/// let det = Detector::flat(9, 1.0, 70.0)?;
/// let scan = FanBeam::from_degrees(&[0.0, 90.0, 180.0, 270.0], 40.0, det)?;
/// let nominal = VecScan::from_fan_beam(&scan)?;
/// let model = GeometryModel::new(nominal)
///     .with(DetectorShift, Sharing::Global)?
///     .with(SourceAngleDistance, Sharing::PerView)?;
/// let x = vec![1.0; 64];
/// let jac = model.view_jacobian(&grid, 1, &vec![0.0; 9], &x)?;
/// // view 1 moves with the global shift and its own (dtheta, dR)
/// assert_eq!(jac.params, [0, 3, 4]);
/// assert_eq!((jac.values.nrows(), jac.values.ncols()), (9, 3));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct ViewJacobian {
    /// The model parameters that move this view, ascending.
    pub params: Vec<usize>,
    /// `n_pixels x params.len()`.
    pub values: Mat<f64>,
}

impl GeometryModel {
    /// A model with no transforms (no parameters) on `nominal`.
    pub fn new(nominal: VecScan) -> Self {
        Self {
            nominal,
            terms: Vec::new(),
            n_params: 0,
        }
    }

    /// The model with one more transform.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for `Sharing::Blocks(n)` with `n` zero or not dividing the number
    /// of views, and for a transform without parameters.
    pub fn with(
        mut self,
        transform: impl ViewTransform + 'static,
        sharing: Sharing,
    ) -> Result<Self> {
        let n_views = self.nominal.n_views();
        let groups = match sharing {
            Sharing::PerView => n_views,
            Sharing::Global => 1,
            Sharing::Blocks(n) => {
                if n == 0 || !n_views.is_multiple_of(n) {
                    return Err(Error::InvalidOption {
                        option: "sharing",
                        value: format!("Blocks({n}) for {n_views} views"),
                        expected: "a positive divisor of the number of views",
                    });
                }
                n
            }
        };
        let k = transform.param_names().len();
        if k == 0 {
            return Err(Error::InvalidOption {
                option: "transform",
                value: transform.name().to_string(),
                expected: "a transform with at least one parameter",
            });
        }
        let term = Term {
            transform: Arc::new(transform),
            sharing,
            groups,
            offset: self.n_params,
        };
        self.n_params += groups * k;
        self.terms.push(term);
        Ok(self)
    }

    /// The nominal scan.
    pub fn nominal(&self) -> &VecScan {
        &self.nominal
    }

    /// The terms, in order.
    pub fn terms(&self) -> &[Term] {
        &self.terms
    }

    /// Length of the parameter vector.
    pub fn n_params(&self) -> usize {
        self.n_params
    }

    /// A readable name of parameter `index`, such as `detector-shift[global].shift_px` or
    /// `source-angle-distance[view 3].dR`.
    pub fn label(&self, index: usize) -> String {
        for t in &self.terms {
            if t.params().contains(&index) {
                let local = index - t.offset;
                let (g, a) = (local / t.group_len(), local % t.group_len());
                let group = match t.sharing {
                    Sharing::PerView => format!("view {g}"),
                    Sharing::Blocks(_) => format!("block {g}"),
                    Sharing::Global => "global".into(),
                };
                return format!(
                    "{}[{group}].{}",
                    t.transform.name(),
                    t.transform.param_names()[a]
                );
            }
        }
        format!("(no parameter {index})")
    }

    /// The indices of the parameters shared by all views ([`Sharing::Global`] terms).
    pub fn global_params(&self) -> Vec<usize> {
        self.terms
            .iter()
            .filter(|t| t.sharing == Sharing::Global)
            .flat_map(|t| t.params())
            .collect()
    }

    /// The indices of the parameters that move view `view`, ascending.
    pub fn view_params(&self, view: usize) -> Vec<usize> {
        self.terms
            .iter()
            .flat_map(|t| self.group_params(t, view))
            .collect()
    }

    /// The indices of term `t`'s parameters that move view `view`.
    fn group_params(&self, t: &Term, view: usize) -> Range<usize> {
        let start = t.offset + t.group_of(view, self.nominal.n_views()) * t.group_len();
        start..start + t.group_len()
    }

    fn check(&self, p: &[f64]) -> Result<()> {
        crate::error::ensure_len("model parameters", self.n_params, p.len())?;
        crate::error::ensure_finite("model parameters", p)
    }

    fn local<'p>(&self, t: &Term, view: usize, p: &'p [f64]) -> &'p [f64] {
        &p[self.group_params(t, view)]
    }

    /// View `view`'s row at parameters `p` (unchecked lengths: internal).
    pub(crate) fn row_unchecked(&self, view: usize, p: &[f64]) -> FanFlatVec {
        self.terms.iter().fold(self.nominal.rows()[view], |r, t| {
            t.transform.apply(self.local(t, view, p), &r)
        })
    }

    /// The scan at parameters `p`.
    ///
    /// # Errors
    /// [`Error::DimensionMismatch`] for a wrong length, [`Error::NonFinite`] for a non-finite
    /// parameter, and [`Error::InvalidGeometry`] for rows that have no rays.
    pub fn scan(&self, p: &[f64]) -> Result<VecScan> {
        self.check(p)?;
        let rows = (0..self.nominal.n_views())
            .map(|i| self.row_unchecked(i, p))
            .collect();
        self.nominal.with_rows(rows)
    }

    /// View `view`'s row at `p` and its derivative in every parameter of
    /// [`GeometryModel::view_params`] (same order), by the chain rule through the transforms.
    pub(crate) fn row_tangents(&self, view: usize, p: &[f64]) -> (FanFlatVec, Vec<[f64; 6]>) {
        let mut row = self.nominal.rows()[view];
        let mut tangents: Vec<[f64; 6]> = Vec::new();
        let mut d_row = [[0.0; 6]; 6];
        for t in &self.terms {
            let local = self.local(t, view, p);
            let mut d_params = vec![[0.0; 6]; t.group_len()];
            t.transform
                .derivatives(local, &row, &mut d_params, &mut d_row);
            for v in tangents.iter_mut() {
                let old = *v;
                for (a, out) in v.iter_mut().enumerate() {
                    *out = (0..6).map(|b| d_row[a][b] * old[b]).sum();
                }
            }
            tangents.extend(d_params);
            row = t.transform.apply(local, &row);
        }
        (row, tangents)
    }

    /// The exact Jacobian of view `view`'s projection of image `x` on `grid` with respect to the
    /// parameters that move the view.
    ///
    /// # Errors
    /// As [`GeometryModel::scan`], [`Error::DimensionMismatch`] for an image of the wrong length,
    /// [`Error::InvalidOption`] for a view index out of range, and [`Error::InvalidGeometry`]
    /// when the view's source is not outside the image's circumscribed circle.
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::{Detector, FanBeam, ImageGrid, VecScan};
    /// use tomocal::model::{DetectorShift, GeometryModel, Sharing};
    /// use tomocal::projector::VecProjector;
    /// use tomocal::LinearOperator;
    /// let grid = ImageGrid::square(16).unwrap();
    /// let scan = FanBeam::from_degrees(&[15.0, 75.0], 40.0, Detector::flat(25, 1.1, 70.0).unwrap()).unwrap();
    /// let model = GeometryModel::new(VecScan::from_fan_beam(&scan).unwrap())
    ///     .with(DetectorShift, Sharing::Global).unwrap();
    /// let x: Vec<f64> = (0..256).map(|i| ((i * 13) % 9) as f64).collect();
    /// let jac = model.view_jacobian(&grid, 1, &[0.3], &x).unwrap();
    /// assert_eq!(jac.params, [0]);
    /// // against central differences of the projection
    /// let project = |s: f64| {
    ///     let a = VecProjector::new(grid, model.scan(&[s]).unwrap()).unwrap();
    ///     let mut y = vec![0.0; 50];
    ///     a.apply(&x, &mut y, tomocal::Par::Seq);
    ///     y[25..].to_vec()
    /// };
    /// let (hi, lo) = (project(0.3 + 1e-6), project(0.3 - 1e-6));
    /// for j in 0..25 {
    ///     let fd = (hi[j] - lo[j]) / 2e-6;
    ///     assert!((jac.values[(j, 0)] - fd).abs() < 1e-4 * fd.abs().max(1.0));
    /// }
    /// ```
    pub fn view_jacobian(
        &self,
        grid: &ImageGrid,
        view: usize,
        p: &[f64],
        x: &[f64],
    ) -> Result<ViewJacobian> {
        self.check(p)?;
        crate::error::ensure_len("image", grid.len(), x.len())?;
        if view >= self.nominal.n_views() {
            return Err(Error::InvalidOption {
                option: "view",
                value: format!("{view} (of {} views)", self.nominal.n_views()),
                expected: "a view index below the number of views",
            });
        }
        let row = self.row_unchecked(view, p);
        VecScan::new(vec![row], self.nominal.n_pixels())?.validate_for(grid)?;
        Ok(self.view_jacobian_unchecked(&GridFrame::new(grid), Kernel::default(), view, p, x))
    }

    pub(crate) fn view_jacobian_unchecked(
        &self,
        frame: &GridFrame,
        kernel: Kernel,
        view: usize,
        p: &[f64],
        x: &[f64],
    ) -> ViewJacobian {
        let n = self.nominal.n_pixels();
        let (row, tangents) = self.row_tangents(view, p);
        let mut g = vec![[0.0; 6]; n];
        row_gradients(frame, kernel, &row, x, &mut g);
        let values = Mat::from_fn(n, tangents.len(), |j, k| {
            (0..6).map(|a| g[j][a] * tangents[k][a]).sum()
        });
        ViewJacobian {
            params: self.view_params(view),
            values,
        }
    }
}

#[cfg(test)]
mod tests {
    //! The chain rule and the moment formula against an analytic oracle: the exact line
    //! integrals of an ellipse (`Phantom::line_integral`) and their derivative in closed form.
    use super::*;
    use crate::geometry::{Detector, FanBeam, Ray};
    use crate::phantom::{Ellipse, Frame, Phantom, Shape};
    use crate::projector::row_gradients_with;

    /// `[m0, m1]` of a ray through a world-unit ellipse: at each boundary crossing `t_c` the
    /// object jumps by `-value` across the outward normal `nu`, so `w = -value (n·nu)/|u·nu|`.
    fn ellipse_moments(e: &Ellipse, ray: &Ray) -> [f64; 2] {
        let (s, c) = e.angle.sin_cos();
        let local = |v: [f64; 2]| [v[0] * c + v[1] * s, v[1] * c - v[0] * s];
        let o = local([ray.origin[0] - e.x0, ray.origin[1] - e.y0]);
        let d = local(ray.direction);
        let (o, d) = ([o[0] / e.a, o[1] / e.b], [d[0] / e.a, d[1] / e.b]);
        let alpha = d[0] * d[0] + d[1] * d[1];
        let beta = o[0] * d[0] + o[1] * d[1];
        let gamma = o[0] * o[0] + o[1] * o[1] - 1.0;
        let disc = beta * beta - alpha * gamma;
        if disc <= 0.0 {
            return [0.0, 0.0];
        }
        let n = [-ray.direction[1], ray.direction[0]];
        let mut m = [0.0, 0.0];
        for t in [(-beta - disc.sqrt()) / alpha, (-beta + disc.sqrt()) / alpha] {
            // outward normal: the gradient of (X/a)^2 + (Y/b)^2, back in world axes
            let (xl, yl) = (o[0] + t * d[0], o[1] + t * d[1]);
            let g = [xl / e.a, yl / e.b];
            let nu = [g[0] * c - g[1] * s, g[0] * s + g[1] * c];
            let w = -e.value * (n[0] * nu[0] + n[1] * nu[1])
                / (ray.direction[0] * nu[0] + ray.direction[1] * nu[1]).abs();
            m[0] += w;
            m[1] += w * t;
        }
        m
    }

    #[test]
    fn model_jacobians_match_the_closed_form_derivative_of_ellipse_line_integrals() {
        let grid = ImageGrid::square(64).unwrap();
        let frame = Frame::ImageSquare;
        let s = frame.scale(&grid);
        // one ellipse, in the phantom's normalized units and in world units
        let unit = Ellipse {
            value: 1.3,
            a: 0.6,
            b: 0.35,
            x0: 0.12,
            y0: -0.2,
            angle: 0.4,
        };
        let world = Ellipse {
            a: unit.a * s,
            b: unit.b * s,
            x0: unit.x0 * s,
            y0: unit.y0 * s,
            ..unit
        };
        let phantom = Phantom::new(vec![Shape::Ellipse(unit)]).unwrap();
        let angles: Vec<f64> = (0..6).map(|i| 60.0 * i as f64 + 7.0).collect();
        let scan =
            FanBeam::from_degrees(&angles, 150.0, Detector::flat(45, 3.1, 260.0).unwrap()).unwrap();
        let model = GeometryModel::new(VecScan::from_fan_beam(&scan).unwrap())
            .with(DetectorShift, Sharing::Global)
            .unwrap()
            .with(DetectorTilt, Sharing::Global)
            .unwrap()
            .with(SourceDetectorDistance, Sharing::Blocks(3))
            .unwrap()
            .with(SourceAngleDistance, Sharing::PerView)
            .unwrap()
            .with(RigidMotion, Sharing::PerView)
            .unwrap();
        let p: Vec<f64> = (0..model.n_params())
            .map(|i| 0.01 * ((i * 7919 % 13) as f64 - 6.0))
            .collect();
        let data = |q: &[f64], view: usize| -> Vec<f64> {
            model
                .scan(q)
                .unwrap()
                .view_rays(view)
                .iter()
                .map(|r| phantom.line_integral(r, &grid, frame))
                .collect()
        };
        let mut worst = 0.0f64;
        let mut seen = 0;
        for view in 0..6 {
            let (row, tangents) = model.row_tangents(view, &p);
            let mut g = vec![[0.0; 6]; 45];
            row_gradients_with(&row, |ray| ellipse_moments(&world, ray), &mut g);
            for (k, &i) in model.view_params(view).iter().enumerate() {
                let h = 1e-6;
                let (mut a, mut b) = (p.clone(), p.clone());
                a[i] += h;
                b[i] -= h;
                let (ya, yb) = (data(&a, view), data(&b, view));
                let fd: Vec<f64> = ya
                    .iter()
                    .zip(&yb)
                    .map(|(u, v)| (u - v) / (2.0 * h))
                    .collect();
                let scale = fd.iter().fold(1e-3f64, |m, v| m.max(v.abs()));
                seen += fd.iter().filter(|v| v.abs() > 1e-3).count();
                for j in 0..45 {
                    let exact: f64 = (0..6).map(|e| g[j][e] * tangents[k][e]).sum();
                    worst = worst.max((exact - fd[j]).abs() / scale);
                }
            }
        }
        // rays tangent to the ellipse are not differentiable; none of these is close to one
        // (measured 5.1e-6, on the rays closest to tangent)
        assert!(worst < 2e-5, "largest relative difference {worst}");
        // the rays see the ellipse: of 6 x 8 x 45 derivatives, the 834 of rays that cross it
        // are far from zero
        assert!(seen > 500, "{seen} nonzero derivatives");
    }
}
