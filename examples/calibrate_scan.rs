//! Calibrating a measured scan in a few lines. It loads the HTC 2022 scan that ships with the
//! tests (or the folder and file given as arguments), shifts its stated geometry by a drift of
//! 12 blocks of views (angles up to 0.5 deg, 6 distances by 2%), recovers the drift by BCD and
//! writes the images before and after into `out/calibrate_scan/`.
use tomocal::bcd::{Bcd, BcdProblem, Progress};
use tomocal::data::{Corruption, MeasuredScan, Reduction};
use tomocal::{geometry::ParamLayout, io::write_png, Bounds};

fn main() -> tomocal::Result<()> {
    let arg = |i: usize, default: &str| std::env::args().nth(i).unwrap_or(default.into());
    let reduction = Reduction {
        view_step: 2,
        pixel_bin: 2,
        grid_bin: 2,
    };
    let scan = MeasuredScan::load(
        arg(1, "tests/data/htc2022/ta"),
        &arg(2, "sinogram_small.npy"),
    )?
    .reduced(&reduction)?;
    let layout = ParamLayout::blocks(scan.n_views(), 12)?;
    let drift = Corruption {
        distance_fraction: 0.02,
        distance_blocks: 6,
        angle_max: 0.5f64.to_radians(),
        seed: 1,
    }
    .offsets(&layout, scan.description.source_origin_mm)?;
    let views = layout.apply(scan.geometry.views(), &drift)?;
    let drifted = MeasuredScan {
        geometry: scan.geometry.with_views(views)?,
        ..scan
    };

    let bounds = Bounds::per_block(&layout, 1f64.to_radians(), 12.0)?; // radians, mm
    let problem = BcdProblem::measured(&drifted, layout, &bounds)?;
    let res = Bcd::default().run(&problem, &mut Progress)?;

    println!("estimated offsets (gauge-anchored) and the drift they undo:");
    for (block, k) in res.block_offsets(&layout)?.iter().zip(0..) {
        let (angle, distance) = (-drift[2 * k].to_degrees(), -drift[2 * k + 1]);
        println!("{block}   (-drift: {angle:+.4} deg, {distance:+.4} mm)");
    }
    let out = std::path::Path::new("out/calibrate_scan");
    std::fs::create_dir_all(out).ok(); // a folder that cannot be made fails the write below
    let n = drifted.grid.nx();
    write_png(
        out.join("1_drifted_geometry.png"),
        n,
        n,
        &res.x_initial,
        None,
    )?;
    write_png(out.join("2_calibrated.png"), n, n, &res.x, None)?;
    println!(
        "{} records, {:.1} s; images in {}",
        res.history.len(),
        res.elapsed.as_secs_f64(),
        out.display()
    );
    Ok(())
}
