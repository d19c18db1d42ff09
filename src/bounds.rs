//! Box constraints `lower <= p <= upper`, shared by the nonlinear solvers and the BCD driver.
//!
//! # Example
//! ```
//! use tomocal::geometry::ParamLayout;
//! use tomocal::Bounds;
//! // two blocks: |dtheta| <= 0.01 rad and |dR| <= 2 around the nominal geometry
//! let layout = ParamLayout::blocks(8, 2)?;
//! let b = Bounds::per_block(&layout, 0.01, 2.0)?;
//! assert_eq!(b.len(), layout.n_params());
//! assert_eq!(b.lower(), [-0.01, -2.0, -0.01, -2.0]);
//! assert_eq!(b.upper(), [0.01, 2.0, 0.01, 2.0]);
//! // the second block's box, and an offset vector pulled back into the box
//! assert_eq!(b.slice(2..4).upper(), [0.01, 2.0]);
//! let mut p = [0.0, 3.0, -0.02, 1.0];
//! assert!(!b.contains(&p));
//! b.project(&mut p);
//! assert_eq!(p, [0.0, 2.0, -0.01, 1.0]);
//! # Ok::<(), tomocal::Error>(())
//! ```

use crate::error::{Error, Result};
use crate::geometry::ParamLayout;

/// A finite, non-empty box `lower[i] <= p[i] <= upper[i]` whose widths `upper[i] - lower[i]`
/// are finite too (the solvers work in coordinates scaled by the width).
///
/// # Example
/// ```
/// use tomocal::Bounds;
/// let b = Bounds::new(vec![-1.0, 0.0], vec![1.0, 2.0]).unwrap();
/// let mut p = [3.0, -1.0];
/// b.project(&mut p);
/// assert_eq!(p, [1.0, 0.0]);
/// assert!(b.contains(&p));
/// assert!(Bounds::new(vec![1.0], vec![0.0]).is_err());
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct Bounds {
    lower: Vec<f64>,
    upper: Vec<f64>,
}

impl Bounds {
    /// Checks that both vectors have the same length, are finite, `lower <= upper`, and that
    /// every width `upper - lower` is finite (so `[-f64::MAX, f64::MAX]` is refused: use the
    /// widest box the problem can use, which is never that wide).
    ///
    /// # Errors
    /// [`Error::DimensionMismatch`] for different lengths, [`Error::InvalidBounds`] naming the
    /// first index with a non-finite, inverted or overflowing pair.
    pub fn new(lower: Vec<f64>, upper: Vec<f64>) -> Result<Self> {
        if lower.len() != upper.len() {
            return Err(Error::DimensionMismatch {
                what: "upper bounds",
                expected: lower.len(),
                found: upper.len(),
            });
        }
        for (index, (&l, &u)) in lower.iter().zip(&upper).enumerate() {
            if !(l.is_finite() && u.is_finite() && l <= u && (u - l).is_finite()) {
                return Err(Error::InvalidBounds {
                    index,
                    lower: l,
                    upper: u,
                });
            }
        }
        Ok(Self { lower, upper })
    }

    /// The symmetric box `centre[i] - half_width[i] <= p[i] <= centre[i] + half_width[i]`.
    ///
    /// # Errors
    /// As [`Bounds::new`]; a negative half width is an inverted box.
    pub fn around(centre: &[f64], half_width: &[f64]) -> Result<Self> {
        if centre.len() != half_width.len() {
            return Err(Error::DimensionMismatch {
                what: "half widths",
                expected: centre.len(),
                found: half_width.len(),
            });
        }
        let lower = centre.iter().zip(half_width).map(|(c, h)| c - h).collect();
        let upper = centre.iter().zip(half_width).map(|(c, h)| c + h).collect();
        Self::new(lower, upper)
    }

    /// The same box for every block of `layout`: `|dtheta_k| <= angle_half_width` (radians) and
    /// `|dR_k| <= distance_half_width` (the scan's length unit) around the nominal, in the
    /// offsets' order `[dtheta_0, dR_0, dtheta_1, dR_1, ...]`.
    ///
    /// # Errors
    /// [`Error::InvalidBounds`] for a negative or non-finite half width (index 0 for the angle,
    /// 1 for the distance).
    ///
    /// # Example
    /// ```
    /// use tomocal::geometry::ParamLayout;
    /// use tomocal::Bounds;
    /// let layout = ParamLayout::blocks(360, 12).unwrap();
    /// let b = Bounds::per_block(&layout, 1f64.to_radians(), 8.0).unwrap();
    /// assert_eq!(b.len(), 24);
    /// assert_eq!((b.lower()[1], b.upper()[1]), (-8.0, 8.0));
    /// assert!(b.contains(&vec![0.0; 24]));
    /// assert!(Bounds::per_block(&layout, -1.0, 8.0).is_err());
    /// ```
    pub fn per_block(
        layout: &ParamLayout,
        angle_half_width: f64,
        distance_half_width: f64,
    ) -> Result<Self> {
        for (index, h) in [angle_half_width, distance_half_width]
            .into_iter()
            .enumerate()
        {
            if !(h.is_finite() && h >= 0.0) {
                return Err(Error::InvalidBounds {
                    index,
                    lower: -h,
                    upper: h,
                });
            }
        }
        let half: Vec<f64> = (0..layout.n_blocks())
            .flat_map(|_| [angle_half_width, distance_half_width])
            .collect();
        Self::around(&vec![0.0; half.len()], &half)
    }

    /// Number of components.
    pub fn len(&self) -> usize {
        self.lower.len()
    }

    /// True for a zero-dimensional box.
    pub fn is_empty(&self) -> bool {
        self.lower.is_empty()
    }

    /// Lower bounds.
    pub fn lower(&self) -> &[f64] {
        &self.lower
    }

    /// Upper bounds.
    pub fn upper(&self) -> &[f64] {
        &self.upper
    }

    /// The sub-box of components `range` (a block's parameters).
    pub fn slice(&self, range: std::ops::Range<usize>) -> Bounds {
        Bounds {
            lower: self.lower[range.clone()].to_vec(),
            upper: self.upper[range].to_vec(),
        }
    }

    /// Clamps `p` into the box in place.
    ///
    /// # Panics
    /// If `p.len() != self.len()`.
    #[track_caller]
    pub fn project(&self, p: &mut [f64]) {
        crate::linop::check_len("p", self.len(), p.len());
        for ((v, &l), &u) in p.iter_mut().zip(&self.lower).zip(&self.upper) {
            *v = v.clamp(l, u);
        }
    }

    /// True when every component of `p` lies in the closed box (and `p` has the right length).
    pub fn contains(&self, p: &[f64]) -> bool {
        p.len() == self.len()
            && p.iter()
                .zip(&self.lower)
                .zip(&self.upper)
                .all(|((v, l), u)| l <= v && v <= u)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_inverted_nan_and_mismatched() {
        assert!(matches!(
            Bounds::new(vec![0.0, 2.0], vec![1.0, 1.0]),
            Err(Error::InvalidBounds { index: 1, .. })
        ));
        assert!(matches!(
            Bounds::new(vec![f64::NAN], vec![1.0]),
            Err(Error::InvalidBounds { index: 0, .. })
        ));
        assert!(matches!(
            Bounds::new(vec![0.0], vec![f64::INFINITY]),
            Err(Error::InvalidBounds { index: 0, .. })
        ));
        assert!(matches!(
            Bounds::new(vec![0.0], vec![1.0, 2.0]),
            Err(Error::DimensionMismatch { .. })
        ));
        assert!(Bounds::around(&[0.0], &[-1.0]).is_err());
        // the "unbounded" box of the largest floats: its width overflows
        assert!(matches!(
            Bounds::new(vec![-f64::MAX], vec![f64::MAX]),
            Err(Error::InvalidBounds { index: 0, .. })
        ));
    }

    #[test]
    fn degenerate_box_is_allowed() {
        let b = Bounds::new(vec![1.0], vec![1.0]).unwrap();
        let mut p = [5.0];
        b.project(&mut p);
        assert_eq!(p, [1.0]);
    }
}
