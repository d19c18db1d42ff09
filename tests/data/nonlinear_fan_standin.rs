//! A CT-like stand-in residual for the per-view geometry fit (shared by `tests/nonlinear.rs` and
//! `benches/nonlinear.rs`).
//!
//! The image is a sum of isotropic Gaussian blobs `a exp(-|x - μ|² / (2σ²))` on `[-1, 1]²`. A
//! fan of `n_rays` rays leaves the source `S = R (cos θ, sin θ)` towards the origin, at fan angles
//! `γ_j` equally spaced in `[-Γ, Γ]`. The line integral of one blob along a line is, in closed
//! form, `a √(2π) σ exp(-d² / (2σ²))` with `d` the distance from `μ` to the line. The residual
//! is `r(δθ, δR) = P(θ₀ + δθ, R₀ + δR) − P(θ₀ + δθ*, R₀ + δR*)`: zero exactly at the true
//! offset `(δθ*, δR*)`. Several off-centre blobs make both parameters identifiable.

use tomocal::nonlinear::Residuals;

/// `(μx, μy, σ, a)` of the blobs.
pub const BLOBS: [(f64, f64, f64, f64); 4] = [
    (0.35, 0.10, 0.18, 1.0),
    (-0.40, 0.30, 0.12, 0.7),
    (0.05, -0.45, 0.22, 0.5),
    (-0.20, -0.15, 0.08, 1.3),
];

/// One view of a fan-beam scan of [`BLOBS`] with unknown (angle, distance) offsets.
pub struct FanStandIn {
    /// Nominal view angle (radians).
    pub theta0: f64,
    /// Nominal source distance.
    pub r0: f64,
    /// Fan angles of the rays.
    pub gammas: Vec<f64>,
    /// Data: the projection at the true offset.
    pub data: Vec<f64>,
}

impl FanStandIn {
    /// A view with `n_rays` rays; the fan just covers the circle of radius `√2` (the image box).
    pub fn new(theta0: f64, r0: f64, n_rays: usize, true_offset: [f64; 2]) -> Self {
        let half = (std::f64::consts::SQRT_2 / r0).asin();
        let gammas = (0..n_rays)
            .map(|j| -half + 2.0 * half * (j as f64 + 0.5) / n_rays as f64)
            .collect();
        let mut s = Self {
            theta0,
            r0,
            gammas,
            data: Vec::new(),
        };
        let mut d = vec![0.0; n_rays];
        s.project(theta0 + true_offset[0], r0 + true_offset[1], &mut d);
        s.data = d;
        s
    }

    /// Closed-form projection at angle `theta`, distance `r`.
    pub fn project(&self, theta: f64, r: f64, out: &mut [f64]) {
        let (c, s) = (theta.cos(), theta.sin());
        let (sx, sy) = (r * c, r * s);
        for (o, &g) in out.iter_mut().zip(&self.gammas) {
            // Central direction -(c, s), rotated by g.
            let (cg, sg) = (g.cos(), g.sin());
            let (ux, uy) = (-c * cg + s * sg, -s * cg - c * sg);
            let mut acc = 0.0;
            for &(mx, my, sig, a) in &BLOBS {
                let d = (mx - sx) * uy - (my - sy) * ux;
                acc += a
                    * (2.0 * std::f64::consts::PI).sqrt()
                    * sig
                    * (-d * d / (2.0 * sig * sig)).exp();
            }
            *o = acc;
        }
    }
}

impl Residuals for FanStandIn {
    fn dims(&self) -> (usize, usize) {
        (2, self.gammas.len())
    }
    fn eval(&self, p: &[f64], r: &mut [f64]) -> tomocal::Result<()> {
        self.project(self.theta0 + p[0], self.r0 + p[1], r);
        for (ri, di) in r.iter_mut().zip(&self.data) {
            *ri -= di;
        }
        Ok(())
    }
}
