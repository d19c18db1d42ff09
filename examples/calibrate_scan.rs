//! Calibrating a measured scan in a few lines. It loads the HTC 2022 scan that ships with the
//! tests (or the folder and file given as arguments), lets the source distance of 6 of its 12
//! blocks of views drift by 2% (the angles stay: a disc-like object cannot show them, see
//! docs/real-data.md), recovers the drift by BCD and writes the images into `out/calibrate_scan/`.
use tomocal::bcd::{Bcd, BcdProblem, Progress};
use tomocal::data::{Corruption, MeasuredScan, Reduction};
use tomocal::{geometry::ParamLayout, io::write_png, Bounds};

fn main() -> tomocal::Result<()> {
    let arg = |i: usize, default: &str| std::env::args().nth(i).unwrap_or(default.into());
    let file = arg(2, "sinogram_small.npy");
    let scan = MeasuredScan::load(arg(1, "tests/data/htc2022/ta"), &file)?;
    let scan = scan.reduced(&Reduction::uniform(2))?;
    let layout = ParamLayout::blocks(scan.n_views(), 12)?;
    let drift = Corruption {
        distance_fraction: 0.02,
        distance_blocks: 6,
        angle_max: 0.0,
        seed: 1,
    };
    let drift = drift.offsets(&layout, scan.description.source_origin_mm)?;
    let drifted = scan.with_offsets(&layout, &drift)?;

    let bounds = Bounds::per_block(&layout, 0.0, 12.0)?; // angles fixed, distances within 12 mm
    let problem = BcdProblem::measured(&drifted, layout, &bounds)?;
    let res = Bcd::default().run(&problem, &mut Progress)?;
    for (block, k) in res.block_offsets(&layout)?.iter().zip(0..) {
        println!("{block}   (drift to undo: {:+.4} mm)", -drift[2 * k + 1]);
    }

    let out = std::path::Path::new("out/calibrate_scan");
    std::fs::create_dir_all(out).ok(); // a folder that cannot be made fails the writes below
    let n = drifted.grid.nx();
    write_png(
        out.join("1_drifted_geometry.png"),
        n,
        n,
        &res.x_initial,
        None,
    )?;
    write_png(out.join("2_calibrated.png"), n, n, &res.x, None)?;
    Ok(())
}
