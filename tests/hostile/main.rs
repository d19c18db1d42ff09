//! Hostile input: every public constructor, solver entry point and file loader, fed generated
//! input as a careless or malicious caller would (sizes that wrap, NaN and infinity, inverted or
//! overflowing bounds, damaged files, options out of range, components that misbehave mid-run).
//!
//! Each property states what must happen: a valid input gives `Ok` with a result that passes an
//! oracle (exact sizes, values inside their bounds, agreement with an independent computation),
//! an invalid one gives an `Err` that names the offending value. Any panic, abort or hang fails
//! the suite (a watchdog aborts a case that runs for more than a minute).
//!
//! `cargo test --release --test hostile` runs about 125,000 generated inputs in well under a
//! minute on 2 cores (the count is printed per property). The long run multiplies every count:
//! `cargo test --release --test hostile -- --ignored --nocapture` (40 times the counts, or
//! `TOMOCAL_FUZZ_SCALE`; `TOMOCAL_FUZZ_SEED=<n>` draws other inputs). See
//! `docs/error-policy.md`.

mod driver;
mod files;
mod first_hour;
mod geometry;
mod models;
mod runner;
mod solvers;

/// Every property with 40 times its count (or `TOMOCAL_FUZZ_SCALE` times), one after the other.
#[test]
#[ignore = "the long run: 40 times every count, about five minutes on 2 cores"]
fn long_run() {
    runner::LONG.store(true, std::sync::atomic::Ordering::SeqCst);
    let properties: [(&str, fn()); 35] = [
        ("image_grids", geometry::image_grids),
        ("detectors", geometry::detectors),
        ("scans", geometry::scans),
        ("single_view_projections", geometry::single_view_projections),
        ("ray_weights_stay_inside", geometry::ray_weights_stay_inside),
        (
            "projectors_on_hostile_scans",
            geometry::projectors_on_hostile_scans,
        ),
        ("vector_rows", geometry::vector_rows),
        ("bounds_and_layouts", geometry::bounds_and_layouts),
        ("phantoms", geometry::phantoms),
        (
            "npy_files_read_back_exactly",
            files::npy_files_read_back_exactly,
        ),
        (
            "damaged_npy_files",
            files::damaged_npy_files_are_errors_never_wrong_arrays,
        ),
        (
            "writers_check_their_sizes",
            files::writers_check_their_sizes,
        ),
        ("pgm_images", files::pgm_images),
        ("png_images", files::png_images),
        ("geometry_descriptions", files::geometry_descriptions),
        ("corruptions", files::corruptions),
        ("linear_solvers", solvers::linear_solvers),
        (
            "linear_problems_with_bad_vectors",
            solvers::linear_problems_with_bad_vectors,
        ),
        (
            "misbehaving_operators",
            solvers::misbehaving_operators_are_reported,
        ),
        (
            "iteration_caps_of_any_size",
            solvers::iteration_caps_of_any_size,
        ),
        (
            "norm_estimates_and_dot_tests",
            solvers::norm_estimates_and_dot_tests,
        ),
        ("bounded_least_squares", solvers::bounded_least_squares),
        ("nonlinear_options", solvers::nonlinear_options),
        ("accelerators", solvers::accelerators),
        ("gauge_fits", solvers::gauge_fits),
        ("test_problems", solvers::test_problems),
        ("bcd_problems", driver::bcd_problems),
        ("bcd_options", driver::bcd_options),
        ("observers", driver::observers_that_cancel_or_panic),
        ("vector_scans", models::vector_scans),
        ("geometry_models", models::geometry_models),
        ("model_calibrations", models::model_calibrations),
        (
            "filtered_back_projections",
            first_hour::filtered_back_projections,
        ),
        ("astra_geometries", first_hour::astra_geometries),
        ("figures", first_hour::figures),
    ];
    let start = std::time::Instant::now();
    for (name, property) in properties {
        let t = std::time::Instant::now();
        property();
        println!("  {name}: {:.1} s", t.elapsed().as_secs_f64());
    }
    println!(
        "long run: {} inputs in {:.0} s",
        runner::TOTAL.load(std::sync::atomic::Ordering::Relaxed),
        start.elapsed().as_secs_f64()
    );
}
