//! Shared helpers for the integration tests: seeded vectors and random geometries.
#![allow(dead_code)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tomocal::geometry::{Detector, FanBeam, ImageGrid, ViewParams};

/// A reproducible vector of `n` values in [-1, 1).
pub fn random_vec(n: usize, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
}

/// Relative max-norm difference.
pub fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
    let scale = a
        .iter()
        .chain(b)
        .fold(0.0f64, |m, v| m.max(v.abs()))
        .max(1e-300);
    a.iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
        / scale
}

/// A random scan on `grid` from a seed: `n_views` views with random angles in [0, 2 pi), source
/// distances 1.05..4 times the circumradius, arc or flat detector with `n_rays` rays.
pub fn random_scan(
    grid: &ImageGrid,
    n_views: usize,
    n_rays: usize,
    flat: bool,
    seed: u64,
) -> FanBeam {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let rc = grid.circumradius();
    let views: Vec<ViewParams> = (0..n_views)
        .map(|_| {
            ViewParams::new(
                rng.random_range(0.0..std::f64::consts::TAU),
                rc * rng.random_range(1.05..4.0),
            )
        })
        .collect();
    let detector = if flat {
        let sdd = rc * rng.random_range(2.0..8.0);
        Detector::Flat {
            n_pixels: n_rays,
            pixel_width: grid.pixel_size() * rng.random_range(0.3..2.5),
            source_detector_distance: sdd,
            offset: grid.pixel_size() * rng.random_range(-2.0..2.0),
        }
    } else {
        Detector::arc(n_rays, rng.random_range(0.05..2.5)).unwrap()
    };
    FanBeam::new(views, detector).unwrap()
}
