//! Figure tests: pixels at known places, and sample figures written to
//! `$TMPDIR/tomocal-plot-tests/` to look at.

use super::*;
use crate::geometry::ImageGrid;

fn out(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join("tomocal-plot-tests");
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn phantom(n: usize) -> Vec<f64> {
    (0..n * n)
        .map(|i| {
            let (r, c) = ((i / n) as f64, (i % n) as f64);
            let (y, x) = (r / n as f64 - 0.5, c / n as f64 - 0.5);
            if x * x + y * y < 0.16 {
                0.2 + 0.8 * (c / n as f64)
            } else {
                0.0
            }
        })
        .collect()
}

#[test]
fn upscaled_pixels_have_the_colour_map_colours() {
    // a 4 x 4 image of known values; factor 96 makes it 384 x 384
    let grid = ImageGrid::square(4).unwrap();
    let vals: Vec<f64> = (0..16).map(|i| i as f64 / 15.0).collect();
    for cmap in [ColorMap::Gray, ColorMap::Viridis] {
        let f = ImageFigure::new(&vals, grid)
            .title("known values")
            .range(0.0, 1.0)
            .colormap(cmap);
        let img = f.render().unwrap();
        let (x0, y0) = f.image_origin();
        for (i, &v) in vals.iter().enumerate() {
            let (r, c) = ((i / 4) as u32, (i % 4) as u32);
            // the centre and the corners of each 96 x 96 block
            for (dx, dy) in [(48, 48), (0, 0), (95, 95)] {
                let p = img.pixel(x0 + c * 96 + dx, y0 + r * 96 + dy).unwrap();
                assert_eq!(p, cmap.rgb(v), "{cmap:?} pixel {i} at +({dx}, {dy})");
            }
        }
    }
}

#[test]
fn a_fixed_range_clamps_and_row_zero_is_on_top() {
    let grid = ImageGrid::new(2, 2, 1.0).unwrap();
    let f = ImageFigure::new(&[-5.0, 0.5, 0.25, 7.0], grid).range(0.0, 1.0);
    let img = f.render().unwrap();
    let (x0, y0) = f.image_origin();
    assert_eq!(img.pixel(x0 + 10, y0 + 10), Some([0, 0, 0])); // row 0, col 0: below range
    assert_eq!(img.pixel(x0 + 200, y0 + 10), Some([128, 128, 128]));
    assert_eq!(img.pixel(x0 + 10, y0 + 200), Some([64, 64, 64])); // row 1 below row 0
    assert_eq!(img.pixel(x0 + 200, y0 + 200), Some([255, 255, 255]));
}

#[test]
fn bad_inputs_name_the_value() {
    let grid = ImageGrid::square(4).unwrap();
    let mut x = vec![0.0; 16];
    x[3] = f64::NAN;
    let e = ImageFigure::new(&x, grid).render().unwrap_err().to_string();
    assert!(e.contains("index 3"), "{e}");
    let e = ImageFigure::new(&[0.0; 16], grid)
        .range(1.0, 0.0)
        .render()
        .unwrap_err()
        .to_string();
    assert!(e.contains("(1, 0)"), "{e}");
    let e = Panels::new(grid)
        .panel("ok", &[0.0; 16])
        .panel("short", &[0.0; 15])
        .render()
        .unwrap_err()
        .to_string();
    assert!(e.contains("panel 1 `short` with 15 values"), "{e}");
    let e = Convergence::new("t")
        .series("a", [(0, 1.0)])
        .series("empty", [])
        .render()
        .unwrap_err()
        .to_string();
    assert!(e.contains("`empty` with no points"), "{e}");
    let e = Convergence::new("t")
        .series("a", [(0, 1.0)])
        .floor(f64::NAN, "floor")
        .render()
        .unwrap_err()
        .to_string();
    assert!(e.contains("NaN at the floor"), "{e}");
    let e = ImageFigure::new(&[0.0; 16], grid)
        .scale_bar(ScaleBar::pixels().with_length(5.0))
        .render()
        .unwrap_err()
        .to_string();
    assert!(e.contains("5 px"), "{e}");
    let e = Convergence::new("t")
        .series("a", [(0, 1.0)])
        .size(100, 100)
        .render()
        .unwrap_err()
        .to_string();
    assert!(e.contains("100 x 100"), "{e}");
}

#[test]
fn text_is_drawn_with_the_embedded_font() {
    // the title's row has dark pixels (text) although the image is below it
    let grid = ImageGrid::square(8).unwrap();
    let f = ImageFigure::new(&[1.0; 64], grid)
        .title("TITLE")
        .scale_bar(ScaleBar::None);
    let img = f.render().unwrap();
    let (_, y0) = f.image_origin();
    let dark_above = (0..y0)
        .flat_map(|y| (0..img.width()).map(move |x| (x, y)))
        .filter(|&(x, y)| img.pixel(x, y).unwrap()[0] < 100)
        .count();
    assert!(dark_above > 50, "{dark_above} dark pixels above the image");
}

#[test]
fn sample_figures() {
    let n = 64;
    let x = phantom(n);
    let grid = ImageGrid::square(n).unwrap();
    ImageFigure::new(&x, grid)
        .title("1 true image (64 x 64)")
        .units("attenuation (1/pixel)")
        .range(0.0, 1.0)
        .write_png(out("image.png"))
        .unwrap();
    let mm = ImageGrid::new(n, n, 0.2).unwrap();
    let scaled: Vec<f64> = x.iter().map(|v| v * 0.04).collect();
    ImageFigure::new(&scaled, mm)
        .title("real data, viridis")
        .units("attenuation (1/mm)")
        .colormap(ColorMap::Viridis)
        .scale_bar(ScaleBar::physical("mm"))
        .write_png(out("image_mm.png"))
        .unwrap();
    let imgs: Vec<Vec<f64>> = (0..5)
        .map(|k| x.iter().map(|v| v * (1.0 - 0.1 * k as f64)).collect())
        .collect();
    let labels = [
        "1 true image",
        "2 true geometry (floor)",
        "3 nominal geometry",
        "4 BCD, tomocal (16 iterations)",
        "6 BCD, the paper's method",
    ];
    let mut p = Panels::new(grid)
        .title("appendix problem")
        .units("attenuation")
        .range(0.0, 1.0);
    for (l, img) in labels.iter().zip(&imgs) {
        p = p.panel(l, img);
    }
    p.write_png(out("panels.png")).unwrap();
    let curve = |a: f64, r: f64, f: f64| {
        (0..=16)
            .map(move |i| (i, f + a * r.powi(i as i32)))
            .collect::<Vec<_>>()
    };
    Convergence::new("BCD on the appendix problem")
        .series("image", curve(0.4, 0.5, 0.0912))
        .series("parameters", curve(1.0, 0.4, 1e-4))
        .series("distance R", curve(1.0, 0.45, 3e-4))
        .series("angle", curve(1.0, 0.35, 2e-5))
        .floor(0.0912, "true geometry (floor) 0.0912")
        .write_png(out("convergence.png"))
        .unwrap();
    Convergence::new("one decade")
        .series("image", curve(0.3, 0.6, 0.1))
        .write_png(out("convergence_decade.png"))
        .unwrap();
    BoxPlot::new("image error / floor per draw")
        .y_label("image error / floor")
        .group("BCD default", vec![1.0, 1.01, 1.02, 1.05, 1.3, 1.04, 1.0])
        .group("paper (imfil + Anderson)", vec![1.1, 1.5, 2.0, 1.2])
        .group("nominal", vec![3.0, 4.0, 5.5])
        .reference(1.1, "success line 1.1")
        .write_png(out("box.png"))
        .unwrap();
}
