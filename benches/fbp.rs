//! FBP benchmarks at the full HTC 2022 size: 720 views x 560 flat-detector pixels (0.2 mm, SOD
//! 410.66 mm, SDD 553.74 mm, 0.5 degree steps) onto a 512 x 512 grid of 0.148322 mm.
//!
//! - `fbp/synthetic_flat/*`: exact line integrals of the modified Shepp-Logan phantom in that
//!   geometry (`new`: preparing the weights and filter; `reconstruct`: filtering and
//!   back-projection, on all threads and sequentially; `one_call`: both).
//! - `fbp/synthetic_arc/reconstruct`: the same size with an arc detector of the same fan.
//! - `fbp/measured/reconstruct`: the measured HTC scan, when `TOMOCAL_HTC_DIR` names the folder
//!   of its `geometry.json` and `sinogram.npy` (e.g. `/work/shared/data/real/htc2022_ta`).
//!
//! ```text
//! TOMOCAL_HTC_DIR=/work/shared/data/real/htc2022_ta cargo bench --bench fbp
//! ```

use criterion::{criterion_group, criterion_main, Criterion};
use std::time::Duration;
use tomocal::data::MeasuredScan;
use tomocal::fbp::{self, Fbp, FbpOptions};
use tomocal::geometry::{Detector, FanBeam, ImageGrid};
use tomocal::phantom::{Frame, Phantom};
use tomocal::Par;

const SOD: f64 = 410.66;
const SDD: f64 = 553.74;

fn config() -> Criterion {
    Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(5))
}

fn htc_grid() -> ImageGrid {
    ImageGrid::new(512, 512, 0.148322).unwrap()
}

fn htc_scan(detector: Detector) -> FanBeam {
    let angles: Vec<f64> = (0..720).map(|i| 180.0 + 0.5 * i as f64).collect();
    FanBeam::from_degrees(&angles, SOD, detector).unwrap()
}

fn exact(scan: &FanBeam, grid: &ImageGrid) -> Vec<f64> {
    let p = Phantom::modified_shepp_logan();
    (0..scan.n_views())
        .flat_map(|v| scan.rays(v).unwrap())
        .map(|ray| p.line_integral(&ray, grid, Frame::ImageSquare))
        .collect()
}

fn synthetic(c: &mut Criterion) {
    let grid = htc_grid();
    let opts = FbpOptions::default();
    let flat = htc_scan(Detector::flat(560, 0.2, SDD).unwrap());
    let b = exact(&flat, &grid);
    let mut g = c.benchmark_group("fbp/synthetic_flat");
    g.bench_function("new", |bench| {
        bench.iter(|| Fbp::new(&flat, &grid, &opts).unwrap())
    });
    let f = Fbp::new(&flat, &grid, &opts).unwrap();
    let mut out = vec![0.0; grid.len()];
    g.bench_function("reconstruct", |bench| {
        bench.iter(|| f.reconstruct_into(&b, &mut out, Par::rayon(0)).unwrap())
    });
    g.bench_function("reconstruct_seq", |bench| {
        bench.iter(|| f.reconstruct_into(&b, &mut out, Par::Seq).unwrap())
    });
    g.bench_function("one_call", |bench| {
        bench.iter(|| fbp::reconstruct(&flat, &grid, &b, &opts).unwrap())
    });
    g.finish();

    // the arc with the flat detector's fan: 560 rays over 2 atan(280 * 0.2 / SDD)
    let fan = 2.0 * (280.0 * 0.2 / SDD).atan();
    let arc = htc_scan(Detector::arc(560, fan).unwrap());
    let b = exact(&arc, &grid);
    let f = Fbp::new(&arc, &grid, &opts).unwrap();
    let mut g = c.benchmark_group("fbp/synthetic_arc");
    g.bench_function("reconstruct", |bench| {
        bench.iter(|| f.reconstruct_into(&b, &mut out, Par::rayon(0)).unwrap())
    });
    g.finish();
}

fn measured(c: &mut Criterion) {
    let Some(dir) = std::env::var_os("TOMOCAL_HTC_DIR") else {
        eprintln!("fbp/measured: set TOMOCAL_HTC_DIR to the folder of the full HTC scan to run it");
        return;
    };
    let scan = MeasuredScan::load(&dir, "sinogram.npy").unwrap();
    let f = Fbp::new(&scan.geometry, &scan.grid, &FbpOptions::default()).unwrap();
    let mut out = vec![0.0; scan.grid.len()];
    let mut g = c.benchmark_group("fbp/measured");
    g.bench_function("reconstruct", |bench| {
        bench.iter(|| {
            f.reconstruct_into(&scan.sinogram, &mut out, Par::rayon(0))
                .unwrap()
        })
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = config();
    targets = synthetic, measured
}
criterion_main!(benches);
