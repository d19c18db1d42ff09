//! The crate's one error type.
//!
//! Every public entry point that takes user data or options returns [`Result`]. Messages name the
//! offending value so a user can fix the input without reading the source. See
//! `docs/error-policy.md` for what panics instead (documented length contracts of hot kernels).
//!
//! # Example
//! ```
//! use tomocal::geometry::ImageGrid;
//! use tomocal::Error;
//! // the message names the value at fault ...
//! let e = ImageGrid::new(0, 4, 1.0).unwrap_err();
//! assert_eq!(e.to_string(), "invalid geometry: image grid 0 x 4 has no pixels");
//! // ... and the variant carries it for code to match on
//! assert!(matches!(e, Error::InvalidGeometry { view: None, .. }));
//! ```

use std::fmt;

/// Errors returned by tomocal's public entry points.
///
/// Non-convergence is never an error: solvers report it as a stop reason inside `Ok`.
///
/// `Debug` prints the variant's name and the message (what `fn main() -> tomocal::Result<()>`
/// shows when it fails); match on the variant for its fields.
///
/// # Example
/// ```
/// let e = tomocal::Bounds::new(vec![1.0], vec![0.0]).unwrap_err();
/// assert_eq!(
///     format!("{e:?}"),
///     "InvalidBounds: invalid bounds at index 0: lower 1, upper 0 (need finite lower <= upper \
///      with a finite width)"
/// );
/// ```
#[non_exhaustive]
#[derive(Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// An option or scalar argument is out of its allowed range.
    #[error("invalid option `{option}` = {value}: expected {expected}")]
    InvalidOption {
        /// The option's name.
        option: &'static str,
        /// The value given, formatted.
        value: String,
        /// What would have been accepted.
        expected: &'static str,
    },
    /// Two lengths that must agree do not.
    #[error("dimension mismatch in {what}: expected {expected}, found {found}")]
    DimensionMismatch {
        /// Which argument or quantity.
        what: &'static str,
        /// The length required.
        expected: usize,
        /// The length given.
        found: usize,
    },
    /// A grid, detector or view is impossible (zero size, source inside the image, ...).
    #[error("invalid geometry{}: {reason}", ViewSuffix(*.view))]
    InvalidGeometry {
        /// The offending view, when one view is at fault.
        view: Option<usize>,
        /// What is wrong, with the values.
        reason: String,
    },
    /// A box constraint is empty, inverted or not finite.
    #[error(
        "invalid bounds at index {index}: lower {lower}, upper {upper} (need finite \
         lower <= upper with a finite width)"
    )]
    InvalidBounds {
        /// Index of the offending component.
        index: usize,
        /// Its lower bound.
        lower: f64,
        /// Its upper bound.
        upper: f64,
    },
    /// A NaN or infinity was found in input data or produced during a computation.
    #[error("non-finite value {value} in {what} at index {index}")]
    NonFinite {
        /// Where it was found (argument name, or stage and iteration).
        what: String,
        /// Index of the first offending entry.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// Reading or writing a file failed.
    #[error("I/O error on `{path}`: {message}")]
    Io {
        /// The file.
        path: String,
        /// The operating system's or decoder's message.
        message: String,
    },
    /// A file was read but its content is malformed.
    #[error("malformed file `{path}`: {reason}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// A size computed from input exceeds a documented limit (see [`crate::limits`]) or does not
    /// fit a `usize`.
    #[error("{what} of {size} exceeds the limit {limit}")]
    SizeLimit {
        /// The quantity (grid side, rays per view, header shape, ...).
        what: String,
        /// The size asked for.
        size: String,
        /// The largest size allowed.
        limit: String,
    },
    /// The allocator refused a buffer whose size comes from input.
    #[error("could not allocate {bytes} bytes for {what}")]
    Allocation {
        /// The buffer.
        what: String,
        /// Its size in bytes.
        bytes: u128,
    },
    /// A user-supplied operator failed the dot test `<A x, y> = <x, A^T y>`.
    #[error(
        "operator `{what}` fails the dot test: relative adjoint defect {defect:e} exceeds \
         the tolerance {tol:e} (is apply_adjoint the exact adjoint of apply?)"
    )]
    AdjointMismatch {
        /// Which operator.
        what: String,
        /// The scale-free defect `|<Ax, y> - <x, A^T y>| / (||Ax|| ||y|| + ||x|| ||A^T y||)`.
        defect: f64,
        /// The tolerance it had to meet.
        tol: f64,
    },
    /// A component failed in the middle of a run (an error it returned, or a panic). The run's
    /// last accepted state is kept, so that it can be inspected or resumed
    /// ([`crate::bcd::Bcd::resume`]).
    #[error("{stage} failed at record {record}: {cause}")]
    Interrupted {
        /// The stage: `"image step"`, `"geometry step"`, `"accelerator"`, `"observer"`, ...
        stage: String,
        /// The record being computed when it failed (1 = the first image).
        record: usize,
        /// What went wrong.
        cause: Box<Error>,
        /// The state after the last accepted record (`None` when the first record failed).
        last_state: Option<Box<crate::bcd::BcdState>>,
    },
    /// A user-supplied component panicked; its message, as far as it is a string.
    #[error("a component panicked: {message}")]
    Panicked {
        /// The panic message.
        message: String,
    },
}

struct ViewSuffix(Option<usize>);

impl fmt::Display for ViewSuffix {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some(v) => write!(f, " at view {v}"),
            None => Ok(()),
        }
    }
}

impl fmt::Debug for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let name = match self {
            Error::InvalidOption { .. } => "InvalidOption",
            Error::DimensionMismatch { .. } => "DimensionMismatch",
            Error::InvalidGeometry { .. } => "InvalidGeometry",
            Error::InvalidBounds { .. } => "InvalidBounds",
            Error::NonFinite { .. } => "NonFinite",
            Error::Io { .. } => "Io",
            Error::Format { .. } => "Format",
            Error::SizeLimit { .. } => "SizeLimit",
            Error::Allocation { .. } => "Allocation",
            Error::AdjointMismatch { .. } => "AdjointMismatch",
            Error::Interrupted { .. } => "Interrupted",
            Error::Panicked { .. } => "Panicked",
        };
        write!(f, "{name}: {self}")
    }
}

/// `Result` with tomocal's [`Error`].
///
/// # Example
/// ```
/// use tomocal::geometry::ImageGrid;
/// fn pixels(side: usize) -> tomocal::Result<usize> {
///     Ok(ImageGrid::square(side)?.len())
/// }
/// assert_eq!(pixels(8)?, 64);
/// assert!(matches!(pixels(0), Err(tomocal::Error::InvalidGeometry { .. })));
/// # Ok::<(), tomocal::Error>(())
/// ```
pub type Result<T> = std::result::Result<T, Error>;

/// Returns an error naming the first non-finite entry of `values`.
///
/// # Example
/// ```
/// use tomocal::error::ensure_finite;
/// assert!(ensure_finite("b", &[1.0, 2.0]).is_ok());
/// let err = ensure_finite("b", &[1.0, f64::NAN]).unwrap_err();
/// assert!(err.to_string().contains("index 1"));
/// ```
pub fn ensure_finite(what: &str, values: &[f64]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(index) => Err(Error::NonFinite {
            what: what.to_string(),
            index,
            value: values[index],
        }),
    }
}

/// Returns [`Error::DimensionMismatch`] unless `found == expected`.
///
/// # Example
/// ```
/// use tomocal::error::ensure_len;
/// assert!(ensure_len("x", 4, 4).is_ok());
/// assert!(ensure_len("x", 4, 3).is_err());
/// ```
pub fn ensure_len(what: &'static str, expected: usize, found: usize) -> Result<()> {
    if expected == found {
        Ok(())
    } else {
        Err(Error::DimensionMismatch {
            what,
            expected,
            found,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_is_send_sync_and_names_values() {
        fn assert_send_sync<T: Send + Sync + 'static>() {}
        assert_send_sync::<Error>();
        let e = Error::InvalidGeometry {
            view: Some(3),
            reason: "source distance 1 inside circle of radius 2".into(),
        };
        assert_eq!(
            e.to_string(),
            "invalid geometry at view 3: source distance 1 inside circle of radius 2"
        );
        let e = Error::InvalidBounds {
            index: 1,
            lower: 2.0,
            upper: 1.0,
        };
        assert!(e.to_string().contains("lower 2, upper 1"));
    }
}
