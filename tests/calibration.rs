//! The reduced success-rate protocol (issue 8): the appendix family at N = 32 over several
//! seeds, tomocal's default geometry step against the paper's per-block step.

use tomocal::accel::{Anderson, NoAcceleration};
use tomocal::bcd::{Bcd, BcdOptions};
use tomocal::calibration::{run_family, Family, Summary};
use tomocal::linear::HybridLsqr;
use tomocal::nonlinear::ImplicitFiltering;

#[test]
fn default_method_succeeds_on_the_small_appendix_family() {
    let family = Family::appendix().with_size(32);
    let seeds = 0..6;
    let ours = Bcd::new(
        HybridLsqr::default(),
        ImplicitFiltering::default(),
        NoAcceleration::new(),
    )
    .with_options(BcdOptions {
        max_iter: 12,
        ..Default::default()
    });
    let paper = Bcd::new(
        HybridLsqr::default(),
        ImplicitFiltering::default(),
        Anderson::default(),
    )
    .with_options(BcdOptions::paper());
    let a = run_family(&ours, &family, seeds.clone()).unwrap();
    let b = run_family(&paper, &family, seeds).unwrap();
    let (sa, sb) = (Summary::new(&a), Summary::new(&b));
    println!(
        "{}\n{}\n{}",
        Summary::markdown_header(),
        sa.markdown_row(&family.name, "tomocal"),
        sb.markdown_row(&family.name, "paper")
    );
    // every draw within 10% of the floor and its distances within 10% of the perturbation width
    assert_eq!(sa.successes, sa.seeds, "{a:#?}");
    assert!(
        sa.median_ratio < 1.05,
        "median image/floor {}",
        sa.median_ratio
    );
    // and not clearly worse than the paper's method on any draw (seed 5: 1.048x the paper's
    // image error once the views at multiples of 90 degrees follow the half-open pixel rule;
    // the paper's method fails seeds 3 and 4 by the criterion above)
    for (x, y) in a.iter().zip(&b) {
        assert!(
            x.image <= y.image * 1.06,
            "seed {}: {} vs paper {}",
            x.seed,
            x.image,
            y.image
        );
    }
}
