//! Helpers shared by the examples: output folders, plots and image mosaics.
#![allow(dead_code)]

use plotters::prelude::*;
use std::path::{Path, PathBuf};
use tomocal::{Error, Result};

/// Runs an example's body: an error is printed in its one-line Display form (not the Debug
/// form `fn main() -> Result` prints) and the process exits with status 1.
pub fn report(result: Result<()>) {
    if let Err(e) = result {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

/// The paper's spine image as the examples expect it, or an error saying in one line what to
/// pass and where the file comes from.
pub const SPINE_DEFAULT: &str = "../shared/data/spine_256.npy";

/// `Ok` when `path` exists; otherwise an [`Error::Io`] whose message says which flag takes
/// another path and where the file comes from.
pub fn require_file(path: &Path, flag: &str, what: &str, origin: &str) -> Result<()> {
    if path.is_file() {
        return Ok(());
    }
    Err(Error::Io {
        path: path.display().to_string(),
        message: format!("{what} is not there: pass {flag} PATH ({origin})"),
    })
}

/// Creates (if needed) and returns the output folder: the first command-line argument that is not
/// a flag, or `default`.
pub fn out_dir(default: &str) -> Result<PathBuf> {
    let dir = std::env::args()
        .skip(1)
        .find(|a| !a.starts_with('-'))
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(default));
    std::fs::create_dir_all(&dir).map_err(|e| Error::Io {
        path: dir.display().to_string(),
        message: e.to_string(),
    })?;
    Ok(dir)
}

/// Registers a system font for plot labels (DejaVu Sans where the system has it). Without one,
/// plots are drawn without text.
fn font_available() -> bool {
    static FONT: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *FONT.get_or_init(|| {
        let candidates = [
            "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
            "/usr/share/fonts/TTF/DejaVuSans.ttf",
            "/usr/share/fonts/dejavu/DejaVuSans.ttf",
        ];
        candidates.iter().any(|p| {
            std::fs::read(p).ok().is_some_and(|bytes| {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok()
            })
        })
    })
}

fn plot_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// One curve of a line plot.
pub struct Series<'a> {
    pub label: &'a str,
    pub points: Vec<(f64, f64)>,
}

/// A line plot with markers, written as PNG.
pub fn line_plot(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    log_y: bool,
) -> Result<()> {
    let text = font_available();
    let root = BitMapBackend::new(path, (900, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    let pts = series.iter().flat_map(|s| s.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if log_y {
        y0 = y0.max(1e-6) * 0.8;
        y1 = y1.max(y0 * 2.0) * 1.25;
    } else {
        let pad = 0.05 * (y1 - y0).max(1e-12);
        y0 -= pad;
        y1 += pad;
    }
    let colors = [BLUE, RED, GREEN, MAGENTA, BLACK, CYAN];
    let mut builder = ChartBuilder::on(&root);
    builder
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(65);
    if text {
        builder.caption(title, ("sans-serif", 22));
    }
    macro_rules! draw {
        ($chart:expr) => {{
            let mut chart = $chart;
            let mut mesh = chart.configure_mesh();
            if text {
                mesh.x_desc(x_label).y_desc(y_label);
            } else {
                mesh.disable_x_mesh()
                    .disable_y_mesh()
                    .x_labels(0)
                    .y_labels(0);
            }
            mesh.draw().map_err(|e| plot_err(path, e))?;
            for (i, s) in series.iter().enumerate() {
                let c = colors[i % colors.len()];
                let drawn = chart
                    .draw_series(LineSeries::new(s.points.iter().copied(), c.stroke_width(2)))
                    .map_err(|e| plot_err(path, e))?;
                if text {
                    drawn
                        .label(s.label)
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
                }
                chart
                    .draw_series(s.points.iter().map(|&p| Circle::new(p, 3, c.filled())))
                    .map_err(|e| plot_err(path, e))?;
            }
            if text {
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK)
                    .draw()
                    .map_err(|e| plot_err(path, e))?;
            }
        }};
    }
    if log_y {
        draw!(builder
            .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
            .map_err(|e| plot_err(path, e))?);
    } else {
        draw!(builder
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| plot_err(path, e))?);
    }
    root.present().map_err(|e| plot_err(path, e))
}

/// Images of one size side by side (with a 2-pixel white gap), one gray window for all, as PNG.
pub fn mosaic(path: &Path, n: usize, images: &[&[f64]], window: (f64, f64)) -> Result<()> {
    let gap = 2;
    let cols = images.len() * n + (images.len() - 1) * gap;
    let mut data = vec![window.1; n * cols];
    for (k, img) in images.iter().enumerate() {
        for r in 0..n {
            for c in 0..n {
                data[r * cols + k * (n + gap) + c] = img[r * n + c];
            }
        }
    }
    tomocal::io::write_png(path, n, cols, &data, Some(window))
}

/// Box plots (quartiles, min-max whiskers, every draw as a dot) of image error / floor, log scale.
pub fn box_plot(path: &Path, groups: &[(String, Vec<f64>)]) -> Result<()> {
    let text = font_available();
    let err = |e: &dyn std::fmt::Display| plot_err(path, e);
    let root =
        BitMapBackend::new(path, (260 * groups.len().max(2) as u32, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let hi = groups
        .iter()
        .flat_map(|g| g.1.iter().copied())
        .fold(2.0, f64::max)
        * 1.2;
    let mut builder = ChartBuilder::on(&root);
    builder
        .margin(20)
        .x_label_area_size(60)
        .y_label_area_size(70);
    if text {
        builder.caption(
            "image error / floor per draw (red: the 1.1 success line)",
            ("sans-serif", 20),
        );
    }
    let mut chart = builder
        .build_cartesian_2d(-0.5f64..groups.len() as f64 - 0.5, (0.9f64..hi).log_scale())
        .map_err(|e| err(&e))?;
    let names: Vec<String> = groups.iter().map(|g| g.0.clone()).collect();
    let mut mesh = chart.configure_mesh();
    if !text {
        mesh.x_labels(0).y_labels(0);
    }
    mesh.x_labels(if text { groups.len() } else { 0 })
        .x_label_formatter(&|x| {
            let i = x.round() as usize;
            if (x - x.round()).abs() < 1e-9 && i < names.len() {
                names[i].clone()
            } else {
                String::new()
            }
        })
        .y_desc("image error / floor")
        .draw()
        .map_err(|e| err(&e))?;
    chart
        .draw_series(LineSeries::new(
            [(-0.5, 1.1), (groups.len() as f64 - 0.5, 1.1)],
            RED.stroke_width(1),
        ))
        .map_err(|e| err(&e))?;
    for (i, (_, v)) in groups.iter().enumerate() {
        let mut s = v.clone();
        s.sort_by(f64::total_cmp);
        if s.is_empty() {
            continue;
        }
        let q = |f: f64| s[((s.len() - 1) as f64 * f).round() as usize];
        let x = i as f64;
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(x - 0.25, q(0.25)), (x + 0.25, q(0.75))],
                BLUE.mix(0.25).filled(),
            )))
            .map_err(|e| err(&e))?;
        chart
            .draw_series([
                PathElement::new(
                    vec![(x - 0.25, q(0.5)), (x + 0.25, q(0.5))],
                    BLUE.stroke_width(2),
                ),
                PathElement::new(vec![(x, s[0]), (x, s[s.len() - 1])], BLACK.stroke_width(1)),
            ])
            .map_err(|e| err(&e))?;
        chart
            .draw_series(s.iter().enumerate().map(|(j, &y)| {
                Circle::new(
                    (x + 0.3 * ((j % 7) as f64 / 6.0 - 0.5), y),
                    3,
                    BLACK.filled(),
                )
            }))
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// One of the shipped natural images (`tests/data/images/<name>_512.pgm`, CC0), values in [0, 1].
pub fn load_image(name: &str) -> Result<Vec<f64>> {
    let path = PathBuf::from("tests/data/images").join(format!("{name}_512.pgm"));
    require_file(
        &path,
        "(run from the repository root)",
        &format!("the image `{name}`"),
        "camera, grass and retina ship in tests/data/images",
    )?;
    let img = tomocal::io::read_pgm(&path)?;
    Ok(img.data.iter().map(|v| v / 255.0).collect())
}

/// Reads the spine image and box-averages it to `n x n` (`n` must divide its size).
pub fn load_spine(path: &Path, n: usize) -> Result<Vec<f64>> {
    require_file(
        path,
        "--spine",
        "the paper's 256 x 256 spine image",
        "a float64 .npy of MATLAB's spine.tif resized to 256 x 256, as the paper did; it is \
         not redistributable, so it does not ship with tomocal",
    )?;
    let a = tomocal::io::read_npy(path)?;
    if a.shape.len() != 2 || a.shape[0] != a.shape[1] {
        return Err(Error::Format {
            path: path.display().to_string(),
            reason: format!("expected a square 2-D image, found shape {:?}", a.shape),
        });
    }
    let m = a.shape[0];
    if n == 0 || m % n != 0 {
        return Err(Error::InvalidOption {
            option: "spine size",
            value: n.to_string(),
            expected: "a divisor of the stored image size (256)",
        });
    }
    let f = m / n;
    let mut out = vec![0.0; n * n];
    for r in 0..n {
        for c in 0..n {
            let mut s = 0.0;
            for i in 0..f {
                for j in 0..f {
                    s += a.data[(r * f + i) * m + c * f + j];
                }
            }
            out[r * n + c] = s / (f * f) as f64;
        }
    }
    Ok(out)
}
