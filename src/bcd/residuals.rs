//! The geometry step's residual for one block of views.

use crate::error::Result;
use crate::geometry::ViewParams;
use crate::nonlinear::Residuals;
use crate::projector::ViewProjector;
use faer::MatMut;

/// `r(dtheta, dR) = A(views + offsets) x - b` for the views of one block, by single-view
/// projections (no matrix is built).
pub(crate) struct BlockResiduals<'a> {
    pub kernel: &'a ViewProjector,
    pub nominal: &'a [ViewParams],
    pub x: &'a [f64],
    pub b: &'a [f64],
}

impl Residuals for BlockResiduals<'_> {
    fn dims(&self) -> (usize, usize) {
        (2, self.b.len())
    }

    fn eval(&self, p: &[f64], r: &mut [f64]) -> Result<()> {
        let n_rays = self.kernel.n_rays();
        for ((v, out), bv) in self
            .nominal
            .iter()
            .zip(r.chunks_mut(n_rays))
            .zip(self.b.chunks(n_rays))
        {
            let view = ViewParams::new(v.angle + p[0], v.distance + p[1]);
            self.kernel.forward_view(&view, self.x, out)?;
            out.iter_mut().zip(bv).for_each(|(o, b)| *o -= b);
        }
        Ok(())
    }

    /// The exact Jacobian (both offsets move every view of the block alike).
    fn jacobian(&self, p: &[f64], mut jac: MatMut<'_, f64>) -> Option<Result<()>> {
        let n_rays = self.kernel.n_rays();
        let (mut dt, mut dr) = (vec![0.0; n_rays], vec![0.0; n_rays]);
        for (i, v) in self.nominal.iter().enumerate() {
            let view = ViewParams::new(v.angle + p[0], v.distance + p[1]);
            if let Err(e) = self.kernel.view_jacobian(&view, self.x, &mut dt, &mut dr) {
                return Some(Err(e));
            }
            for j in 0..n_rays {
                jac[(i * n_rays + j, 0)] = dt[j];
                jac[(i * n_rays + j, 1)] = dr[j];
            }
        }
        Some(Ok(()))
    }
}
