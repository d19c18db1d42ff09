//! Filtered back-projection, ASTRA geometry import and the figures: generated geometries, sizes
//! and data, as a user's first hour produces them.

use crate::runner::{check, float, mostly, size};
use proptest::prelude::*;
use tomocal::fbp::{Fbp, FbpOptions, Filter, ShortScan};
use tomocal::geometry::astra::{import_vec_views, FanFlat};
use tomocal::geometry::{Detector, FanBeam, FanFlatVec, ImageGrid};
use tomocal::plot::{Convergence, ImageFigure, Panels, ScaleBar};
use tomocal::{Error, Par};

#[test]
pub(crate) fn filtered_back_projections() {
    let filter = prop_oneof![
        Just(Filter::RamLak),
        Just(Filter::SheppLogan),
        Just(Filter::Cosine),
        Just(Filter::Hamming),
        Just(Filter::Hann)
    ];
    let short = prop_oneof![
        Just(ShortScan::Auto),
        Just(ShortScan::Always),
        Just(ShortScan::Never)
    ];
    check(
        "Fbp::new + reconstruct",
        3_000,
        (
            prop::collection::vec(mostly(-400.0..400.0), 0..12),
            mostly(5.0..60.0),
            // (valid detectors of millions of pixels are slow to prepare thousands of times)
            prop_oneof![8 => 1usize..24, 1 => Just(1usize << 40), 1 => Just(usize::MAX)],
            (mostly(0.1..3.0), mostly(10.0..120.0), any::<bool>()),
            (filter, mostly(0.05..1.0), short),
            (1usize..12, mostly(0.2..2.0)),
            prop_oneof![6 => Just(None), 1 => float().prop_map(Some)],
        ),
        |(angles, distance, n, (width, sdd, arc), (filter, cutoff, short_scan), (side, h), bad)| {
            let detector = if arc {
                Detector::arc(n, width.min(3.0))
            } else {
                Detector::flat(n, width, sdd)
            };
            let Ok(detector) = detector else {
                return Ok(());
            };
            let Ok(scan) = FanBeam::from_degrees(&angles, distance, detector) else {
                return Ok(());
            };
            let Ok(grid) = ImageGrid::new(side, side + 1, h) else {
                return Ok(());
            };
            let options = FbpOptions {
                filter,
                cutoff,
                short_scan,
            };
            match Fbp::new(&scan, &grid, &options) {
                Ok(fbp) => {
                    prop_assert!(cutoff > 0.0 && cutoff <= 1.0, "cutoff {cutoff} accepted");
                    if scan.data_len() > 4096 {
                        return Ok(()); // valid, and slow to reconstruct many times
                    }
                    let mut b: Vec<f64> = (0..scan.data_len()).map(|i| (i % 7) as f64).collect();
                    if let Some(v) = bad {
                        b[scan.data_len() / 2] = v;
                    }
                    match fbp.reconstruct(&b, Par::Seq) {
                        Ok(x) => {
                            prop_assert!(bad.is_none_or(f64::is_finite));
                            prop_assert_eq!(x.len(), grid.len());
                            prop_assert!(x.iter().all(|v| v.is_finite()));
                        }
                        // a NaN in the data, or an overflow inside (named, never NaN pixels)
                        Err(e) => {
                            prop_assert!(matches!(e, Error::NonFinite { .. }), "{e}")
                        }
                    }
                    let short_input = fbp.reconstruct(&b[1..], Par::Seq);
                    let refused = matches!(short_input, Err(Error::DimensionMismatch { .. }));
                    prop_assert!(refused, "a short sinogram gave {short_input:?}");
                }
                Err(e) => prop_assert!(
                    matches!(
                        e,
                        Error::InvalidOption { .. } | Error::InvalidGeometry { .. }
                    ),
                    "{e}"
                ),
            }
            Ok(())
        },
    );
}

#[test]
pub(crate) fn astra_geometries() {
    check(
        "FanFlat + import_vec_views",
        6_000,
        (
            (float(), prop_oneof![3 => 1usize..40, 1 => size()]),
            prop::collection::vec(mostly(-7.0..7.0), 0..6),
            (mostly(10.0..500.0), mostly(0.0..500.0)),
            prop::collection::vec(prop::array::uniform6(mostly(-300.0..300.0)), 0..4),
        ),
        |((width, count), angles, (sod, odd), rows)| {
            match FanFlat::new(width, count, angles.clone(), sod, odd) {
                Ok(ff) => {
                    prop_assert!(width > 0.0 && count >= 1 && !angles.is_empty());
                    // what ASTRA accepts maps to a scan whose rows come back the same
                    if let Ok(scan) = ff.to_fan_beam() {
                        prop_assert_eq!(scan.n_views(), angles.len());
                        let back = ff.to_vec_rows();
                        if let Ok(back) = back {
                            prop_assert_eq!(back.len(), angles.len());
                        }
                    }
                }
                Err(e) => prop_assert!(
                    matches!(e, Error::InvalidGeometry { .. } | Error::SizeLimit { .. }),
                    "{e}"
                ),
            }
            let rows: Vec<FanFlatVec> = rows.into_iter().map(FanFlatVec::from_array).collect();
            match import_vec_views(&rows, count) {
                Ok(import) => {
                    prop_assert_eq!(import.geometry.n_views(), rows.len());
                    let mut sino = vec![0.0; import.geometry.data_len().min(1 << 20)];
                    let reordered = import.reorder_sinogram(&mut sino);
                    prop_assert_eq!(reordered.is_ok(), sino.len() == import.geometry.data_len());
                }
                Err(e) => prop_assert!(
                    matches!(e, Error::InvalidGeometry { .. } | Error::SizeLimit { .. }),
                    "{e}"
                ),
            }
            Ok(())
        },
    );
}

#[test]
pub(crate) fn figures() {
    check(
        "ImageFigure + Panels + Convergence",
        400,
        (
            (1usize..40, 1usize..40, mostly(0.01..10.0)),
            prop_oneof![4 => Just(0usize), 1 => 1usize..5],
            prop_oneof![6 => Just(None), 1 => float().prop_map(Some)],
            (mostly(-2.0..2.0), mostly(-2.0..2.0)),
            prop::collection::vec((0usize..30, float()), 0..6),
        ),
        |((nx, ny, h), off_by, bad, (lo, hi), points)| {
            let Ok(grid) = ImageGrid::new(nx, ny, h) else {
                return Ok(());
            };
            let mut x: Vec<f64> = (0..grid.len() + off_by).map(|i| (i % 5) as f64).collect();
            if let Some(v) = bad {
                x[0] = v;
            }
            let figure = ImageFigure::new(&x, grid)
                .title("hostile")
                .range(lo, hi)
                .scale_bar(ScaleBar::physical("mm"))
                .render();
            match figure {
                Ok(img) => {
                    prop_assert!(off_by == 0 && bad.is_none_or(f64::is_finite));
                    prop_assert!(lo.is_finite() && hi.is_finite() && lo < hi);
                    prop_assert_eq!(img.data().len(), (3 * img.width() * img.height()) as usize);
                }
                Err(e) => prop_assert!(
                    matches!(
                        e,
                        Error::DimensionMismatch { .. }
                            | Error::NonFinite { .. }
                            | Error::InvalidOption { .. }
                    ),
                    "{e}"
                ),
            }
            let panels = Panels::new(grid).panel("a", &x).panel("b", &x).render();
            prop_assert_eq!(
                panels.is_ok(),
                off_by == 0 && bad.is_none_or(f64::is_finite)
            );
            let series: Vec<(usize, f64)> = points;
            let chart = Convergence::new("hostile")
                .series("s", series.clone())
                .render();
            let fine = !series.is_empty() && series.iter().all(|p| p.1.is_finite() && p.1 > 0.0);
            if chart.is_ok() {
                prop_assert!(fine, "a log plot of {series:?} was drawn");
            }
            Ok(())
        },
    );
}
