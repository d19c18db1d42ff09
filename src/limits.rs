//! Size limits and fallible allocation.
//!
//! Every size that comes from input (grid sides, detector pixels, views, header shapes, iteration
//! caps) is checked against a limit or multiplied with checked arithmetic, and every buffer whose
//! length comes from input is allocated through [`zeros`], which returns
//! [`Error::Allocation`] instead of aborting the process when the memory is not there. The limits
//! are far above any scanner's (a side of 16.7 million pixels), so they only ever refuse input
//! that is a mistake; they exist so that index arithmetic can never wrap.
//!
//! # Example
//! ```
//! use tomocal::{geometry::ImageGrid, limits};
//! // a grid side above the limit is refused with an error, not a wrapped index
//! let e = ImageGrid::new(limits::MAX_GRID_SIDE * 2, 4, 1.0).unwrap_err();
//! assert!(e.to_string().contains("limit"));
//! // buffers sized by input are allocated fallibly
//! assert!(limits::zeros(usize::MAX / 8, "sinogram").is_err());
//! assert_eq!(limits::checked_product("sinogram", &[3, 5])?, 15);
//! # Ok::<(), tomocal::Error>(())
//! ```

use crate::error::{Error, Result};

/// Largest number of pixels along one side of an [`crate::geometry::ImageGrid`] (2^24).
///
/// # Example
/// ```
/// use tomocal::{geometry::ImageGrid, limits::MAX_GRID_SIDE};
/// assert_eq!(MAX_GRID_SIDE, 1 << 24);
/// // the largest grid's pixel count, MAX_GRID_SIDE^2, still fits a usize
/// assert!(MAX_GRID_SIDE.checked_mul(MAX_GRID_SIDE).is_some());
/// assert!(ImageGrid::new(MAX_GRID_SIDE + 1, 1, 1.0).is_err());
/// ```
pub const MAX_GRID_SIDE: usize = 1 << 24;

/// Largest number of rays (detector pixels) per view (2^24).
///
/// # Example
/// ```
/// use tomocal::{geometry::Detector, limits::{MAX_RAYS, MAX_VIEWS}};
/// // a sinogram of the most views and rays, MAX_VIEWS * MAX_RAYS = 2^48, cannot overflow
/// assert!(MAX_VIEWS.checked_mul(MAX_RAYS).is_some());
/// assert!(Detector::arc(MAX_RAYS, 0.5).is_ok());
/// assert!(Detector::arc(MAX_RAYS + 1, 0.5).is_err());
/// ```
pub const MAX_RAYS: usize = 1 << 24;

/// Largest number of views of a scan (2^24).
///
/// # Example
/// ```
/// use tomocal::geometry::{Detector, FanBeam, ViewParams};
/// use tomocal::limits::MAX_VIEWS;
/// assert_eq!(MAX_VIEWS, 1 << 24);
/// let det = Detector::arc(4, 0.5)?;
/// assert!(FanBeam::new(vec![ViewParams::new(0.0, 10.0)], det).is_ok());
/// // a scan needs 1 to MAX_VIEWS views, and the error says so
/// let e = FanBeam::new(vec![], det).unwrap_err();
/// assert!(e.to_string().contains(&format!("need 1 to {MAX_VIEWS}")));
/// # Ok::<(), tomocal::Error>(())
/// ```
pub const MAX_VIEWS: usize = 1 << 24;

/// Largest source distance, in radii of the circle through the image's corners. Beyond it the
/// source's own rounding (`eps * R`) moves rays by more than `1e-10` of the image.
///
/// # Example
/// ```
/// use tomocal::geometry::{Detector, FanBeam, ImageGrid, ViewParams};
/// use tomocal::limits::MAX_DISTANCE_RATIO;
/// let grid = ImageGrid::square(8)?;
/// let r = grid.circumradius();
/// let det = Detector::arc(8, 0.5)?;
/// let at = |d: f64| FanBeam::new(vec![ViewParams::new(0.0, d)], det).unwrap();
/// assert!(at(MAX_DISTANCE_RATIO * r).validate_for(&grid).is_ok());
/// assert!(at(2.0 * MAX_DISTANCE_RATIO * r).validate_for(&grid).is_err());
/// // the source's rounding there, eps * R, is about 2e-10 of the image's radius
/// assert!(f64::EPSILON * MAX_DISTANCE_RATIO < 3e-10);
/// # Ok::<(), tomocal::Error>(())
/// ```
pub const MAX_DISTANCE_RATIO: f64 = 1e6;

/// A zeroed `Vec<f64>` of length `len`, or [`Error::Allocation`] naming `what` and the bytes
/// asked for when the allocator refuses.
///
/// # Example
/// ```
/// let v = tomocal::limits::zeros(4, "image").unwrap();
/// assert_eq!(v, [0.0; 4]);
/// let e = tomocal::limits::zeros(usize::MAX / 4, "image").unwrap_err();
/// assert!(e.to_string().contains("image"));
/// ```
pub fn zeros(len: usize, what: &str) -> Result<Vec<f64>> {
    filled(len, 0.0, what)
}

/// A `Vec<T>` of `len` copies of `value`, allocated fallibly (see [`zeros`]).
pub(crate) fn filled<T: Clone>(len: usize, value: T, what: &str) -> Result<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(len).map_err(|_| Error::Allocation {
        what: what.to_string(),
        bytes: (len as u128) * std::mem::size_of::<T>() as u128,
    })?;
    v.resize(len, value);
    Ok(v)
}

/// Element types whose all-zero bit pattern is the value zero.
pub(crate) trait ZeroBits: Copy {
    const ZERO: Self;
}
impl ZeroBits for u16 {
    const ZERO: Self = 0;
}
impl ZeroBits for u32 {
    const ZERO: Self = 0;
}
impl ZeroBits for f32 {
    const ZERO: Self = 0.0;
}
impl ZeroBits for f64 {
    const ZERO: Self = 0.0;
}

/// A `Vec<T>` of `len` zeros, allocated fallibly and zeroed by the allocator: a large buffer comes
/// as fresh pages that the kernel zeroes on first touch, so nothing writes it here, and its
/// page faults are taken later by whoever fills it (in parallel, for the projectors' assembly).
/// Measured: [`filled`]'s explicit write of the 174 MiB of the N = 256 test matrix took 0.15 s,
/// more than the assembly's tracing and filling together (`docs/benchmarks.md`).
pub(crate) fn zeroed<T: ZeroBits>(len: usize, what: &str) -> Result<Vec<T>> {
    let fail = || Error::Allocation {
        what: what.to_string(),
        bytes: (len as u128) * std::mem::size_of::<T>() as u128,
    };
    let layout = std::alloc::Layout::array::<T>(len).map_err(|_| fail())?;
    if layout.size() == 0 {
        return Ok(Vec::new());
    }
    // SAFETY: `layout` has a non-zero size; the pointer is checked for null; the memory is
    // zeroed, which is a valid `T` (ZeroBits), so all `len` elements are initialised; it was
    // allocated by the global allocator with `T`'s alignment and `len * size_of::<T>()` bytes,
    // as `Vec::from_raw_parts` requires for capacity `len`.
    unsafe {
        let ptr = std::alloc::alloc_zeroed(layout).cast::<T>();
        if ptr.is_null() {
            return Err(fail());
        }
        Ok(Vec::from_raw_parts(ptr, len, len))
    }
}

/// `len` zeros in the memory of `spare` (an empty `spare` gives [`zeroed`]): memory already
/// touched takes no page faults, which at N = 256 cost the projector's assembly more than its
/// tracing (`docs/benchmarks.md`). Growing reallocates (for large buffers the allocator moves the
/// pages without copying them).
pub(crate) fn refilled<T: ZeroBits>(mut spare: Vec<T>, len: usize, what: &str) -> Result<Vec<T>> {
    if spare.capacity() == 0 {
        return zeroed(len, what);
    }
    spare.clear();
    spare
        .try_reserve_exact(len)
        .map_err(|_| Error::Allocation {
            what: what.to_string(),
            bytes: (len as u128) * std::mem::size_of::<T>() as u128,
        })?;
    spare.resize(len, T::ZERO);
    Ok(spare)
}

/// An empty `Vec<T>` with room for `len` elements, allocated fallibly (see [`zeros`]).
pub(crate) fn with_capacity<T>(len: usize, what: &str) -> Result<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(len).map_err(|_| Error::Allocation {
        what: what.to_string(),
        bytes: (len as u128) * std::mem::size_of::<T>() as u128,
    })?;
    Ok(v)
}

/// Checks that `len` values of `f64` can be allocated now (a fallible allocation, released
/// at once), so that a computation whose buffers all come from one size fails with
/// [`Error::Allocation`] up front instead of aborting in the middle.
pub(crate) fn ensure_allocatable(len: usize, what: &str) -> Result<()> {
    with_capacity::<f64>(len, what).map(drop)
}

/// `a * b`, or [`Error::SizeLimit`] naming `what` when the product does not fit a `usize`.
///
/// # Example
/// ```
/// assert_eq!(tomocal::limits::checked_product("pixels", &[3, 4]).unwrap(), 12);
/// assert!(tomocal::limits::checked_product("pixels", &[1 << 40, 1 << 40]).is_err());
/// assert_eq!(tomocal::limits::checked_product("pixels", &[1 << 40, 1 << 40, 0]).unwrap(), 0);
/// ```
pub fn checked_product(what: &str, factors: &[usize]) -> Result<usize> {
    if factors.contains(&0) {
        return Ok(0); // an empty array, however long its other sides
    }
    factors
        .iter()
        .try_fold(1usize, |acc, &f| acc.checked_mul(f))
        .ok_or_else(|| Error::SizeLimit {
            what: what.to_string(),
            size: format!(
                "{} (product of {factors:?})",
                factors
                    .iter()
                    .map(|&f| f as u128)
                    .fold(1u128, u128::saturating_mul)
            ),
            limit: format!("{} (usize::MAX)", usize::MAX),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refused_allocations_are_errors_not_aborts() {
        assert!(matches!(
            zeros(usize::MAX / 8, "x"),
            Err(Error::Allocation { .. })
        ));
        assert!(matches!(
            with_capacity::<u32>(usize::MAX / 2, "y"),
            Err(Error::Allocation { .. })
        ));
        assert_eq!(filled(3, 7u8, "z").unwrap(), [7, 7, 7]);
        assert!(matches!(
            zeroed::<f64>(usize::MAX / 4, "u"),
            Err(Error::Allocation { .. })
        ));
        assert!(zeroed::<u32>(0, "t").unwrap().is_empty());
        // small (heap) and large (fresh pages) buffers, after the heap held other values
        drop(filled(1 << 16, f64::NAN, "s").unwrap());
        for len in [1usize, 7, 1 << 16, 3 << 20] {
            let v = zeroed::<f64>(len, "r").unwrap();
            assert_eq!((v.len(), v.capacity()), (len, len));
            assert!(v.iter().all(|x| x.to_bits() == 0));
            assert!(zeroed::<u16>(len, "q").unwrap().iter().all(|&x| x == 0));
            // a spare buffer of any size and content comes back as `len` zeros
            for spare in [vec![], vec![7.5; 3], vec![f64::NAN; len + 5]] {
                let v = refilled(spare, len, "p").unwrap();
                assert_eq!(v.len(), len);
                assert!(v.iter().all(|x| x.to_bits() == 0));
            }
        }
        assert!(matches!(
            refilled(vec![1u32; 4], usize::MAX / 2, "o"),
            Err(Error::Allocation { .. })
        ));
    }

    #[test]
    fn products_and_limits() {
        assert_eq!(checked_product("p", &[]).unwrap(), 1);
        let e = checked_product("p", &[usize::MAX, 2]).unwrap_err();
        assert!(e.to_string().contains("p"), "{e}");
    }
}
