//! Test problems: exact noise level, perturbations inside their intervals, determinism.

use tomocal::geometry::FanAngle;
use tomocal::linop::norm2;
use tomocal::problem::{DetectorChoice, PhantomChoice, TestProblemOptions};
use tomocal::{LinearOperator, Par};

#[test]
fn appendix_problem_matches_the_paper_setup() {
    let p = TestProblemOptions::appendix(5).build().unwrap();
    assert_eq!(p.x_true.len(), 64 * 64);
    assert_eq!(p.b.len(), 180 * 91);
    assert_eq!(p.layout.n_blocks(), 4);
    assert!((p.noise_norm() / norm2(&p.b_exact) - 0.01).abs() < 1e-14);
    // perturbations in U(-0.125, 0.125) image widths and degrees
    let (ang, dist) = p.true_offsets_paper_units();
    assert!(ang.iter().all(|a| a.abs() <= 0.125) && dist.iter().all(|d| d.abs() <= 0.125));
    // bounds +-0.25 image widths and +-0.25 degrees
    let w = p.width();
    assert!((p.bounds.upper()[1] - 0.25 * w).abs() < 1e-12);
    assert!((p.bounds.upper()[0] - 0.25f64.to_radians()).abs() < 1e-15);
    // the true views are the nominal ones plus the block's offsets
    for (i, (t, n)) in p.truth.views().iter().zip(p.nominal.views()).enumerate() {
        let k = p.layout.block_of(i);
        assert_eq!(t.angle, n.angle + p.true_offsets[2 * k]);
        assert_eq!(t.distance, n.distance + p.true_offsets[2 * k + 1]);
    }
    // the data are the true operator applied to the true image
    let mut b = vec![0.0; p.b.len()];
    p.true_operator()
        .unwrap()
        .apply(&p.x_true, &mut b, Par::Seq);
    assert_eq!(b, p.b_exact);
}

#[test]
fn perturbations_fill_their_intervals_per_view() {
    let p = TestProblemOptions {
        n: 16,
        n_blocks: 180,
        distance_perturbation: 1.0,
        angle_perturbation_deg: 1.0,
        seed: 11,
        ..Default::default()
    }
    .build()
    .unwrap();
    let (ang, dist) = p.true_offsets_paper_units();
    assert!(ang.iter().chain(&dist).all(|v| v.abs() <= 0.5));
    // 180 uniform draws: both signs and values near the ends appear
    let max = dist.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(max > 0.45, "max |dR| = {max}");
    assert!(ang.iter().any(|&a| a > 0.0) && ang.iter().any(|&a| a < 0.0));
    assert!(p.bounds.contains(&p.true_offsets));
}

#[test]
fn same_seed_same_problem_other_seed_other_problem() {
    let opts = TestProblemOptions {
        n: 24,
        seed: 42,
        ..Default::default()
    };
    let a = opts.build().unwrap();
    let b = opts.build().unwrap();
    assert_eq!(a.b, b.b);
    assert_eq!(a.true_offsets, b.true_offsets);
    let c = TestProblemOptions { seed: 43, ..opts }.build().unwrap();
    assert_ne!(a.b, c.b);
    assert_ne!(a.true_offsets, c.true_offsets);
}

#[test]
fn detector_and_phantom_choices() {
    let flat = TestProblemOptions {
        n: 16,
        detector: DetectorChoice::Flat { n_pixels: Some(30) },
        phantom: PhantomChoice::Smooth,
        ..Default::default()
    }
    .build()
    .unwrap();
    assert_eq!(flat.b.len(), 180 * 30);
    let quirk = TestProblemOptions {
        n: 16,
        detector: DetectorChoice::Arc {
            n_rays: None,
            fan_angle: FanAngle::FromTrueMax,
        },
        seed: 3,
        ..Default::default()
    }
    .build()
    .unwrap();
    let nominal = TestProblemOptions {
        n: 16,
        seed: 3,
        ..Default::default()
    }
    .build()
    .unwrap();
    assert_ne!(quirk.nominal.detector(), nominal.nominal.detector());
    let img = TestProblemOptions {
        n: 8,
        phantom: PhantomChoice::Image(vec![1.0; 64]),
        noise_level: 0.0,
        ..Default::default()
    }
    .build()
    .unwrap();
    assert_eq!(img.b, img.b_exact);
    let ell = TestProblemOptions {
        n: 16,
        phantom: PhantomChoice::RandomEllipses { count: 5, seed: 1 },
        ..Default::default()
    }
    .build()
    .unwrap();
    assert!(ell.x_true.iter().any(|&v| v > 0.0));
}

#[test]
fn perturbed_source_inside_the_image_is_refused() {
    // R = 0.8 image widths with perturbations of width 1: some sources land inside the circle
    let e = TestProblemOptions {
        n: 16,
        distance: 0.8,
        distance_perturbation: 1.0,
        n_blocks: 180,
        ..Default::default()
    }
    .build()
    .unwrap_err();
    assert!(e.to_string().contains("circumscribed"), "{e}");
}
