//! Calibrating a measured scan in a few lines. It loads the HTC 2022 scan that ships with the
//! tests (or the folder and file given as arguments), lets the source distance of 6 of its 12
//! blocks of views drift by 2% (the angles stay: a disc-like object cannot show them, see
//! docs/real-data.md), recovers the drift by BCD and writes a figure to `out/calibrate_scan/`.
use tomocal::bcd::{Bcd, BcdProblem, Progress};
use tomocal::data::{Corruption, MeasuredScan, Reduction};
use tomocal::plot::{Panels, ScaleBar};
use tomocal::{geometry::ParamLayout, Bounds};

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

    std::fs::create_dir_all("out/calibrate_scan").ok(); // if it fails, the write says why
    Panels::new(drifted.grid)
        .title("HTC 2022 ta, 2% distance drift on 6 of 12 blocks")
        .panel("stated geometry, drifted", &res.x_initial)
        .panel("calibrated by BCD", &res.x)
        .units("attenuation (1/mm)")
        .scale_bar(ScaleBar::physical("mm"))
        .write_png("out/calibrate_scan/before_after.png")
}
