//! Square pixel images resampled onto other square grids covering the same square, optionally
//! moved by a similarity (the gauge of the rigid fan: a magnification and a rotation about the
//! centre, values divided by the magnification).
//!
//! Coordinates are normalized: the image square is `[-1, 1]^2`, `x` to the right, `y` up; pixel
//! `(row, col)` of an `m x m` image has its centre at `((2 col + 1)/m - 1, 1 - (2 row + 1)/m)`.
//! Sampling is bilinear between pixel centres and zero outside the square.
//!
//! # Example
//! ```
//! use tomocal::resample::{box_average, resample};
//! // an 8 x 8 image with a bright 2 x 2 block in the middle
//! let mut img = vec![0.0; 64];
//! for (r, c) in [(3, 3), (3, 4), (4, 3), (4, 4)] {
//!     img[r * 8 + c] = 1.0;
//! }
//! // onto 4 x 4 pixels two ways: the box average keeps the total mass per area ...
//! let coarse = box_average(&img, 8, 4)?;
//! assert_eq!(coarse.iter().sum::<f64>() * 4.0, 4.0);
//! // ... and resampling with 2 x 2 samples per pixel gives the same image here
//! let sampled = resample(&img, 8, 4, 2, None)?;
//! assert!(sampled.iter().zip(&coarse).all(|(a, b)| (a - b).abs() < 1e-12));
//! # Ok::<(), tomocal::Error>(())
//! ```

use crate::error::{Error, Result};

/// The box average of an `m x m` image onto `n x n` pixels (`n` must divide `m`): each new pixel
/// is the mean of the `(m/n)^2` pixels it covers.
///
/// # Errors
/// [`Error::DimensionMismatch`] when `img` is not `m x m`, [`Error::InvalidOption`] when `n` is
/// zero or does not divide `m`.
///
/// # Example
/// ```
/// let img = [1.0, 3.0, 5.0, 7.0]; // 2 x 2
/// assert_eq!(tomocal::resample::box_average(&img, 2, 1).unwrap(), [4.0]);
/// ```
pub fn box_average(img: &[f64], m: usize, n: usize) -> Result<Vec<f64>> {
    crate::error::ensure_len("image", m * m, img.len())?;
    if n == 0 || !m.is_multiple_of(n) {
        return Err(Error::InvalidOption {
            option: "n",
            value: format!("{n} (for an image of side {m})"),
            expected: "a positive divisor of the image's side",
        });
    }
    let k = m / n;
    let mut out = crate::limits::zeros(n * n, "box-averaged image")?;
    for r in 0..m {
        for c in 0..m {
            out[(r / k) * n + c / k] += img[r * m + c];
        }
    }
    let w = 1.0 / (k * k) as f64;
    out.iter_mut().for_each(|v| *v *= w);
    Ok(out)
}

/// The value of an `m x m` image at normalized `(x, y)`: bilinear between pixel centres, the
/// edge pixels' values out to the square's edge, zero outside it.
///
/// # Panics
/// When `m` is zero or `img` is shorter than `m * m` (the length is not checked: this is the
/// inner loop of [`resample`], which checks it).
///
/// # Example
/// ```
/// use tomocal::resample::sample;
/// let img = [1.0, 3.0, 5.0, 7.0]; // 2 x 2: top row 1 3, bottom row 5 7
/// assert_eq!(sample(&img, 2, -0.5, 0.5), 1.0); // the centre of pixel (0, 0)
/// assert_eq!(sample(&img, 2, 0.0, 0.0), 4.0); // between all four centres
/// assert_eq!(sample(&img, 2, 1.0, -1.0), 7.0); // the corner keeps the edge pixel's value
/// assert_eq!(sample(&img, 2, 1.5, 0.0), 0.0); // outside the square
/// ```
pub fn sample(img: &[f64], m: usize, x: f64, y: f64) -> f64 {
    if !(x.abs() <= 1.0 && y.abs() <= 1.0) {
        return 0.0;
    }
    // continuous pixel coordinates: centre of pixel (r, c) at (c + 0.5, r + 0.5)
    let u = ((x + 1.0) * 0.5 * m as f64 - 0.5).clamp(0.0, (m - 1) as f64);
    let v = ((1.0 - y) * 0.5 * m as f64 - 0.5).clamp(0.0, (m - 1) as f64);
    let (c0, r0) = (u.floor() as usize, v.floor() as usize);
    let (c1, r1) = ((c0 + 1).min(m - 1), (r0 + 1).min(m - 1));
    let (fu, fv) = (u - c0 as f64, v - r0 as f64);
    let at = |r: usize, c: usize| img[r * m + c];
    (1.0 - fv) * ((1.0 - fu) * at(r0, c0) + fu * at(r0, c1))
        + fv * ((1.0 - fu) * at(r1, c0) + fu * at(r1, c1))
}

/// An `m x m` image on `n x n` pixels: each new pixel the mean of `k x k` bilinear samples, after
/// moving the image by `similarity = (s, alpha)` when given (the moved image at `p` is
/// `img(R(-alpha) p / s) / s`).
///
/// # Errors
/// [`Error::DimensionMismatch`] when `img` is not `m x m`, [`Error::InvalidOption`] for a zero
/// size or `k`, or a similarity whose scale is not positive and finite.
///
/// # Example
/// ```
/// use tomocal::resample::resample;
/// let img = vec![2.0; 16]; // 4 x 4, constant
/// let same = resample(&img, 4, 2, 2, None).unwrap();
/// assert!(same.iter().all(|v| (v - 2.0).abs() < 1e-12));
/// // magnified by 2, the centre keeps the value divided by 2
/// let moved = resample(&img, 4, 4, 1, Some((2.0, 0.3))).unwrap();
/// assert!((moved[5] - 1.0).abs() < 1e-12);
/// ```
pub fn resample(
    img: &[f64],
    m: usize,
    n: usize,
    k: usize,
    similarity: Option<(f64, f64)>,
) -> Result<Vec<f64>> {
    crate::error::ensure_len("image", m * m, img.len())?;
    if m == 0 || n == 0 || k == 0 || k > 64 {
        return Err(Error::InvalidOption {
            option: "resample sizes",
            value: format!("m = {m}, n = {n}, k = {k}"),
            expected: "positive sizes and 1 to 64 samples per pixel side",
        });
    }
    let (s, alpha) = similarity.unwrap_or((1.0, 0.0));
    if !(s.is_finite() && s > 0.0 && alpha.is_finite()) {
        return Err(Error::InvalidOption {
            option: "similarity",
            value: format!("scale {s}, rotation {alpha}"),
            expected: "a positive finite scale and a finite rotation",
        });
    }
    let (sin, cos) = alpha.sin_cos();
    let mut out = crate::limits::zeros(n * n, "resampled image")?;
    let step = 2.0 / n as f64;
    for row in 0..n {
        for col in 0..n {
            let mut acc = 0.0;
            for a in 0..k {
                for b in 0..k {
                    let x = -1.0 + (col as f64 + (b as f64 + 0.5) / k as f64) * step;
                    let y = 1.0 - (row as f64 + (a as f64 + 0.5) / k as f64) * step;
                    // R(-alpha) p / s
                    let (qx, qy) = ((cos * x + sin * y) / s, (-sin * x + cos * y) / s);
                    acc += sample(img, m, qx, qy);
                }
            }
            out[row * n + col] = acc / ((k * k) as f64 * s);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sampling_hits_pixel_centres_and_is_zero_outside() {
        let img: Vec<f64> = (0..9).map(|v| v as f64).collect(); // 3 x 3
                                                                // centre of pixel (1, 2): x = (2*2+1)/3 - 1 = 2/3, y = 1 - 3/3 = 0
        assert!((sample(&img, 3, 2.0 / 3.0, 0.0) - 5.0).abs() < 1e-12);
        assert!((sample(&img, 3, 0.0, 0.0) - 4.0).abs() < 1e-12);
        assert_eq!(sample(&img, 3, 1.01, 0.0), 0.0);
        // halfway between pixel centres (0,0) and (0,1)
        assert!((sample(&img, 3, -1.0 / 3.0, 2.0 / 3.0) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn a_quarter_turn_moves_pixels_as_expected() {
        // a 4 x 4 image with one bright pixel at (row 0, col 3), the top right; turned by +90
        // degrees (counter-clockwise) it lands top left
        let mut img = vec![0.0; 16];
        img[3] = 1.0;
        let moved = resample(&img, 4, 4, 1, Some((1.0, std::f64::consts::FRAC_PI_2))).unwrap();
        let peak = moved
            .iter()
            .enumerate()
            .fold((0, 0.0), |b, (i, &v)| if v > b.1 { (i, v) } else { b });
        assert_eq!(peak.0, 0, "{moved:?}");
        assert!((peak.1 - 1.0).abs() < 1e-9);
    }

    #[test]
    fn box_average_keeps_the_mean() {
        let img: Vec<f64> = (0..64).map(|v| (v as f64).sin()).collect();
        let a = box_average(&img, 8, 2).unwrap();
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        assert!((mean(&a) - mean(&img)).abs() < 1e-12);
        assert!(box_average(&img, 8, 3).is_err());
    }
}
