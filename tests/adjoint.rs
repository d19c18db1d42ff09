//! Property tests: both projectors are exact adjoints, agree with each other, and give the same
//! numbers sequentially and in parallel.

mod common;

use common::{random_scan, random_vec, rel_diff};
use proptest::prelude::*;
use tomocal::geometry::ImageGrid;
use tomocal::geometry::VecScan;
use tomocal::linop::adjoint_defect;
use tomocal::projector::{
    CompactProjector, Kernel, MatrixFreeProjector, SparseProjector, VecProjector,
};
use tomocal::{LinearOperator, Par};

#[derive(Debug, Clone)]
struct Case {
    nx: usize,
    ny: usize,
    pixel_size: f64,
    n_views: usize,
    n_rays: usize,
    flat: bool,
    seed: u64,
}

fn cases() -> impl Strategy<Value = Case> {
    (
        1usize..=12,
        1usize..=12,
        0.25f64..3.0,
        1usize..=6,
        1usize..=12,
        any::<bool>(),
        any::<u64>(),
    )
        .prop_map(|(nx, ny, pixel_size, n_views, n_rays, flat, seed)| Case {
            nx,
            ny,
            pixel_size,
            n_views,
            n_rays,
            flat,
            seed,
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn projectors_are_adjoint_and_agree(c in cases()) {
        let grid = ImageGrid::new(c.nx, c.ny, c.pixel_size).unwrap();
        let scan = random_scan(&grid, c.n_views, c.n_rays, c.flat, c.seed);
        let mf = MatrixFreeProjector::new(grid, scan.clone()).unwrap();
        let sp = SparseProjector::build(grid, &scan, Par::rayon(0)).unwrap();
        let st = sp.clone().with_transpose(Par::rayon(0)).unwrap();
        let x = random_vec(grid.len(), c.seed ^ 1);
        let y = random_vec(scan.data_len(), c.seed ^ 2);
        for par in [Par::Seq, Par::rayon(0)] {
            prop_assert!(adjoint_defect(&mf, &x, &y, par) <= 1e-12);
            prop_assert!(adjoint_defect(&sp, &x, &y, par) <= 1e-12);
            prop_assert!(adjoint_defect(&st, &x, &y, par) <= 1e-12);
        }
        let (mut f1, mut f2, mut f3) = (vec![0.0; y.len()], vec![0.0; y.len()], vec![0.0; y.len()]);
        mf.apply(&x, &mut f1, Par::Seq);
        mf.apply(&x, &mut f2, Par::rayon(0));
        sp.apply(&x, &mut f3, Par::rayon(0));
        prop_assert_eq!(&f1, &f2);
        prop_assert!(rel_diff(&f1, &f3) <= 1e-12);
        let (mut b1, mut b2) = (vec![0.0; x.len()], vec![0.0; x.len()]);
        let (mut b3, mut b4) = (vec![0.0; x.len()], vec![0.0; x.len()]);
        mf.apply_adjoint(&y, &mut b1, Par::Seq);
        mf.apply_adjoint(&y, &mut b2, Par::rayon(0));
        sp.apply_adjoint(&y, &mut b3, Par::Seq);
        sp.apply_adjoint(&y, &mut b4, Par::rayon(0));
        prop_assert_eq!(&b1, &b2);
        prop_assert_eq!(&b3, &b4);
        prop_assert!(rel_diff(&b1, &b3) <= 1e-12);
        st.apply_adjoint(&y, &mut b3, Par::Seq);
        st.apply_adjoint(&y, &mut b4, Par::rayon(0));
        prop_assert_eq!(&b3, &b4);
        prop_assert!(rel_diff(&b1, &b3) <= 1e-12);
    }

    #[test]
    fn joseph_projectors_are_adjoint_and_agree(c in cases()) {
        let grid = ImageGrid::new(c.nx, c.ny, c.pixel_size).unwrap();
        let scan = random_scan(&grid, c.n_views, c.n_rays, c.flat, c.seed);
        let mf = MatrixFreeProjector::new(grid, scan.clone()).unwrap().with_kernel(Kernel::Joseph);
        let sp = SparseProjector::build_with_kernel(grid, &scan, Kernel::Joseph, Par::rayon(0)).unwrap();
        let st = sp.clone().with_transpose(Par::rayon(0)).unwrap();
        let x = random_vec(grid.len(), c.seed ^ 1);
        let y = random_vec(scan.data_len(), c.seed ^ 2);
        for par in [Par::Seq, Par::rayon(0)] {
            prop_assert!(adjoint_defect(&mf, &x, &y, par) <= 1e-12);
            prop_assert!(adjoint_defect(&st, &x, &y, par) <= 1e-12);
        }
        let (mut f1, mut f2, mut f3) = (vec![0.0; y.len()], vec![0.0; y.len()], vec![0.0; y.len()]);
        mf.apply(&x, &mut f1, Par::Seq);
        mf.apply(&x, &mut f2, Par::rayon(0));
        sp.apply(&x, &mut f3, Par::rayon(0));
        prop_assert_eq!(&f1, &f2);
        prop_assert!(rel_diff(&f1, &f3) <= 1e-12);
        let (mut b1, mut b2, mut b3) = (vec![0.0; x.len()], vec![0.0; x.len()], vec![0.0; x.len()]);
        mf.apply_adjoint(&y, &mut b1, Par::Seq);
        mf.apply_adjoint(&y, &mut b2, Par::rayon(0));
        st.apply_adjoint(&y, &mut b3, Par::rayon(0));
        prop_assert_eq!(&b1, &b2);
        prop_assert!(rel_diff(&b1, &b3) <= 1e-12);
    }

    #[test]
    fn joseph_vector_projectors_are_the_fan_beam_ones(c in cases()) {
        // flat detectors only: the vector form has no arc
        let grid = ImageGrid::new(c.nx, c.ny, c.pixel_size).unwrap();
        let scan = random_scan(&grid, c.n_views, c.n_rays, true, c.seed);
        let vs = VecScan::from_fan_beam(&scan).unwrap();
        let fan = MatrixFreeProjector::new(grid, scan).unwrap().with_kernel(Kernel::Joseph);
        let vp = VecProjector::new(grid, vs.clone()).unwrap().with_kernel(Kernel::Joseph);
        let sp = SparseProjector::from_vec_scan_with_kernel(grid, &vs, Kernel::Joseph, Par::Seq).unwrap();
        let x = random_vec(grid.len(), c.seed ^ 1);
        let y = random_vec(fan.nrows(), c.seed ^ 2);
        for par in [Par::Seq, Par::rayon(0)] {
            prop_assert!(adjoint_defect(&vp, &x, &y, par) <= 1e-12);
        }
        let (mut f1, mut f2, mut f3) = (vec![0.0; y.len()], vec![0.0; y.len()], vec![0.0; y.len()]);
        fan.apply(&x, &mut f1, Par::Seq);
        vp.apply(&x, &mut f2, Par::rayon(0));
        sp.apply(&x, &mut f3, Par::Seq);
        // the two forms build their rays differently (rotation vs detector points): rounding only
        prop_assert!(rel_diff(&f1, &f2) <= 1e-10);
        prop_assert!(rel_diff(&f2, &f3) <= 1e-12);
        let (mut b1, mut b2) = (vec![0.0; x.len()], vec![0.0; x.len()]);
        vp.apply_adjoint(&y, &mut b1, Par::Seq);
        vp.apply_adjoint(&y, &mut b2, Par::rayon(0));
        prop_assert_eq!(&b1, &b2);
    }

    #[test]
    fn compact_storage_is_adjoint_deterministic_and_f32_close(c in cases()) {
        // oracle: the f64 matrix; the compact one differs from it by the f32 rounding of each
        // weight (2^-24 relative), so entry i of A x is within 2^-24 (|A| |x|)_i of it
        let grid = ImageGrid::new(c.nx, c.ny, c.pixel_size).unwrap();
        let scan = random_scan(&grid, c.n_views, c.n_rays, c.flat, c.seed);
        let sp = SparseProjector::build(grid, &scan, Par::Seq).unwrap();
        let cp = CompactProjector::build(grid, &scan, Par::rayon(0)).unwrap();
        let ct = CompactProjector::from_sparse(&sp.clone().with_transpose(Par::Seq).unwrap(), Par::Seq).unwrap();
        prop_assert_eq!(cp.nnz(), sp.nnz());
        let x = random_vec(grid.len(), c.seed ^ 1);
        let y = random_vec(scan.data_len(), c.seed ^ 2);
        let abs = |v: &[f64]| v.iter().map(|e| e.abs()).collect::<Vec<f64>>();
        let close = |got: &[f64], want: &[f64], bound: &[f64]| {
            got.iter().zip(want).zip(bound).all(|((g, w), b)| (g - w).abs() <= 6.0e-8 * b + 1e-14 * b.max(1.0))
        };
        for par in [Par::Seq, Par::rayon(0)] {
            prop_assert!(adjoint_defect(&cp, &x, &y, par) <= 1e-12);
            prop_assert!(adjoint_defect(&ct, &x, &y, par) <= 1e-12);
        }
        let (mut want, mut bound) = (vec![0.0; y.len()], vec![0.0; y.len()]);
        sp.apply(&x, &mut want, Par::Seq);
        sp.apply(&abs(&x), &mut bound, Par::Seq);
        let (mut f1, mut f2) = (vec![0.0; y.len()], vec![0.0; y.len()]);
        cp.apply(&x, &mut f1, Par::Seq);
        ct.apply(&x, &mut f2, Par::rayon(0));
        prop_assert_eq!(&f1, &f2);
        prop_assert!(close(&f1, &want, &bound));
        let (mut want, mut bound) = (vec![0.0; x.len()], vec![0.0; x.len()]);
        sp.apply_adjoint(&y, &mut want, Par::Seq);
        sp.apply_adjoint(&abs(&y), &mut bound, Par::Seq);
        let (mut b1, mut b2) = (vec![0.0; x.len()], vec![0.0; x.len()]);
        let (mut b3, mut b4) = (vec![0.0; x.len()], vec![0.0; x.len()]);
        cp.apply_adjoint(&y, &mut b1, Par::Seq);
        cp.apply_adjoint(&y, &mut b2, Par::rayon(0));
        ct.apply_adjoint(&y, &mut b3, Par::Seq);
        ct.apply_adjoint(&y, &mut b4, Par::rayon(0));
        prop_assert_eq!(&b1, &b2);
        prop_assert_eq!(&b3, &b4);
        prop_assert!(close(&b1, &want, &bound));
        prop_assert!(close(&b3, &want, &bound));
    }
}

#[test]
fn adjoint_is_deterministic_at_realistic_size() {
    // 180 views split into 16 chunks: Seq and Rayon must add in the same order.
    let p = tomocal::problem::TestProblemOptions {
        n: 48,
        ..Default::default()
    }
    .build()
    .unwrap();
    let a = p.nominal_operator().unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(3)
        .build()
        .unwrap();
    let mut seq = vec![0.0; a.ncols()];
    let mut par = vec![0.0; a.ncols()];
    a.apply_adjoint(&p.b, &mut seq, Par::Seq);
    pool.install(|| a.apply_adjoint(&p.b, &mut par, Par::rayon(0)));
    assert_eq!(seq, par);
    assert!(adjoint_defect(&a, &p.x_true, &p.b, Par::rayon(0)) < 1e-13);
}
