//! The reduced success-rate protocol: honest data (exact line integrals, a 4x finer grid for
//! images), the gauge anchored at the nominal geometry, scored gauge-free (see
//! `tomocal::calibration`). tomocal's default against the paper's method, on blocks and per view.

use tomocal::accel::Anderson;
use tomocal::bcd::{Bcd, BcdOptions};
use tomocal::calibration::{run_family, Family, Summary};
use tomocal::io::read_pgm;
use tomocal::linear::HybridLsqr;
use tomocal::nonlinear::ImplicitFiltering;
use tomocal::problem::{DataModel, PhantomChoice};

fn tomocal(records: usize) -> Bcd<HybridLsqr, ImplicitFiltering, Anderson> {
    Bcd::new(
        HybridLsqr::default(),
        ImplicitFiltering::default(),
        Anderson::default(),
    )
    .with_options(BcdOptions {
        max_iter: records,
        ..Default::default()
    })
}

fn print(family: &Family, method: &str, s: &Summary) {
    println!(
        "{}\n{}",
        Summary::markdown_header(),
        s.markdown_row(&family.name, method)
    );
}

#[test]
fn default_method_succeeds_on_the_small_appendix_family() {
    let family = Family::appendix().with_size(32);
    assert_eq!(family.options.data, DataModel::ExactLineIntegrals);
    let seeds = 0..6;
    let paper = Bcd::new(
        HybridLsqr::default(),
        ImplicitFiltering::default(),
        Anderson::default(),
    )
    .with_options(BcdOptions::paper());
    let a = run_family(&tomocal(12), &family, seeds.clone()).unwrap();
    let b = run_family(&paper, &family, seeds).unwrap();
    let (sa, sb) = (Summary::new(&a), Summary::new(&b));
    print(&family, "tomocal", &sa);
    print(&family, "paper", &sb);
    // every draw within 10% of the floor in its frame, its distances within 10% of the width
    assert_eq!(sa.successes, sa.seeds, "{a:#?}");
    assert!(
        sa.median_ratio < 1.05,
        "median image/floor {}",
        sa.median_ratio
    );
    // the strict scores measure the gauge too: with honest data no draw recovers it
    assert!(sa.successes_strict < sa.seeds);
}

#[test]
fn default_method_succeeds_per_view_on_a_natural_image() {
    // the shipped CC0 photograph (tests/data/images), per view at N = 48, 4x finer data
    let img = read_pgm(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/images/camera_512.pgm"
    ))
    .unwrap();
    let pixels: Vec<f64> = img.data.iter().map(|v| v / 255.0).collect();
    let family = Family::per_view(48, 0.5).with_phantom("camera", PhantomChoice::Image(pixels));
    assert_eq!(family.options.data, DataModel::FineGrid { factor: 4 });
    let out = run_family(&tomocal(24), &family, 0..4).unwrap();
    let s = Summary::new(&out);
    print(&family, "tomocal", &s);
    assert!(s.successes >= 3, "{out:#?}");
    assert!(
        s.median_ratio < 1.1,
        "median image/floor {}",
        s.median_ratio
    );
}
