//! Figures as PNG files (the `plot` feature): titled image figures with a colour bar and a
//! physical scale bar, labelled panels sharing one colour range, and convergence plots on a log
//! axis with a floor line. See `docs/figures.md`.
//!
//! Every figure is a small builder: set what it shows, then [`render`](ImageFigure::render) it
//! to an [`RgbImage`] or [`write_png`](ImageFigure::write_png) it. Text uses DejaVu Sans,
//! embedded in the crate (no system font is looked up), so a figure looks the same on every
//! machine.
//!
//! Images are row-major with row 0 on top (the crate's convention, see `docs/conventions.md`),
//! upscaled by an integer factor (nearest neighbour: one image pixel is a block of screen
//! pixels) to a readable size. Values outside the colour range are drawn at its ends.
//!
//! # Example
//! ```
//! use tomocal::geometry::ImageGrid;
//! use tomocal::plot::{Convergence, ImageFigure, Panels, ScaleBar};
//!
//! let grid = ImageGrid::new(32, 32, 0.5)?; // 0.5 mm pixels
//! let x: Vec<f64> = (0..32 * 32).map(|i| (i % 32) as f64 / 31.0).collect();
//! let dir = std::env::temp_dir();
//!
//! ImageFigure::new(&x, grid)
//!     .title("a ramp")
//!     .units("attenuation (1/mm)")
//!     .scale_bar(ScaleBar::physical("mm"))
//!     .write_png(dir.join("tomocal_plot_module_image.png"))?;
//!
//! let panels = Panels::new(grid)
//!     .title("two panels, one colour range")
//!     .panel("1 ramp", &x)
//!     .panel("2 ramp again", &x)
//!     .render()?;
//! assert!(panels.width() > 2 * 256);
//!
//! let plot = Convergence::new("errors")
//!     .series("image", [(0, 0.4), (1, 0.2), (2, 0.1)])
//!     .floor(0.08, "true geometry")
//!     .render()?;
//! assert_eq!((plot.width(), plot.height()), (900, 560));
//! # Ok::<(), tomocal::Error>(())
//! ```

mod canvas;
mod chart;
mod image;
mod ticks;

pub use chart::{BoxPlot, Convergence};
pub use image::{ImageFigure, Panels};

use crate::{Error, Result};
use std::io::BufWriter;
use std::path::Path;
use std::sync::OnceLock;

/// DejaVu Sans 2.37 (Debian's fonts-dejavu-core), unmodified; its licence is
/// `assets/fonts/DejaVuSans-LICENSE.txt`.
static FONT_BYTES: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// The family name the embedded font is registered under with plotters (a name of its own, so
/// that a font a program registers as `"sans-serif"` is left alone).
const FONT_NAME: &str = "tomocal-dejavu-sans";

/// Registers the embedded font with plotters, once per process.
fn ensure_font() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT_NAME, plotters::style::FontStyle::Normal, FONT_BYTES)
            .is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(Error::Io {
            path: "assets/fonts/DejaVuSans.ttf (embedded)".into(),
            message: "plotters could not read the embedded font".into(),
        })
    }
}

fn font_family() -> plotters::style::FontFamily<'static> {
    plotters::style::FontFamily::Name(FONT_NAME)
}

/// The Okabe–Ito palette (colour-blind safe), in the order the series of a plot take it:
/// blue, vermillion, bluish green, reddish purple, orange, sky blue, black, yellow.
///
/// # Example
/// ```
/// use tomocal::plot::OKABE_ITO;
/// assert_eq!(OKABE_ITO[0], [0x00, 0x72, 0xB2]); // the first series is blue
/// // eight distinct colours
/// assert!((0..8).all(|i| (i + 1..8).all(|j| OKABE_ITO[i] != OKABE_ITO[j])));
/// ```
pub const OKABE_ITO: [[u8; 3]; 8] = [
    [0x00, 0x72, 0xB2],
    [0xD5, 0x5E, 0x00],
    [0x00, 0x9E, 0x73],
    [0xCC, 0x79, 0xA7],
    [0xE6, 0x9F, 0x00],
    [0x56, 0xB4, 0xE9],
    [0x00, 0x00, 0x00],
    [0xF0, 0xE4, 0x42],
];

/// A rendered figure: 8-bit RGB pixels, row-major from the top left.
///
/// # Example
/// ```
/// use tomocal::geometry::ImageGrid;
/// use tomocal::plot::ImageFigure;
///
/// let grid = ImageGrid::square(8)?;
/// let fig = ImageFigure::new(&[0.5; 64], grid).range(0.0, 1.0).render()?;
/// assert_eq!(fig.data().len(), 3 * (fig.width() * fig.height()) as usize);
/// assert_eq!(fig.pixel(0, 0), Some([255, 255, 255])); // white margin
/// assert_eq!(fig.pixel(fig.width(), 0), None);
/// let path = std::env::temp_dir().join("tomocal_plot_rgb.png");
/// fig.write_png(&path)?;
/// let back = tomocal::io::read_png(&path)?;
/// assert_eq!((back.cols, back.rows), (fig.width() as usize, fig.height() as usize));
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    width: u32,
    height: u32,
    data: Vec<u8>,
}

impl RgbImage {
    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The pixels, `[r, g, b]` per pixel, row-major from the top left.
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    /// The colour at column `x`, row `y` (from the top left); `None` outside the image.
    pub fn pixel(&self, x: u32, y: u32) -> Option<[u8; 3]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        Some([self.data[i], self.data[i + 1], self.data[i + 2]])
    }

    /// Writes the image as an 8-bit RGB PNG file.
    ///
    /// # Errors
    /// [`Error::Io`] naming the file when it cannot be created or written.
    pub fn write_png(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let err = |e: &dyn std::fmt::Display| Error::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        };
        let file = std::fs::File::create(path).map_err(|e| err(&e))?;
        let mut enc = png::Encoder::new(BufWriter::new(file), self.width, self.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().map_err(|e| err(&e))?;
        w.write_image_data(&self.data).map_err(|e| err(&e))?;
        w.finish().map_err(|e| err(&e))
    }
}

/// How values are turned into colours, from the low end of the colour range to the high end.
///
/// # Example
/// ```
/// use tomocal::plot::ColorMap;
/// assert_eq!(ColorMap::Gray.rgb(0.0), [0, 0, 0]);
/// assert_eq!(ColorMap::Gray.rgb(1.0), [255, 255, 255]);
/// assert_eq!(ColorMap::Viridis.rgb(0.0), [68, 1, 84]);
/// assert_eq!(ColorMap::Viridis.rgb(2.0), ColorMap::Viridis.rgb(1.0)); // clamped
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub enum ColorMap {
    /// Black (low) to white (high), the usual map for CT images.
    #[default]
    Gray,
    /// Matplotlib's viridis (perceptually uniform, colour-blind safe), interpolated linearly
    /// between 8 samples.
    Viridis,
}

impl ColorMap {
    /// The colour at `t` in `[0, 1]` (clamped; NaN gives the low end).
    pub fn rgb(self, t: f64) -> [u8; 3] {
        let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
        match self {
            ColorMap::Gray => {
                let v = (t * 255.0).round() as u8;
                [v, v, v]
            }
            ColorMap::Viridis => {
                const V: [[f64; 3]; 8] = [
                    [68.0, 1.0, 84.0],
                    [70.0, 50.0, 127.0],
                    [54.0, 92.0, 141.0],
                    [39.0, 127.0, 143.0],
                    [31.0, 162.0, 136.0],
                    [74.0, 194.0, 110.0],
                    [160.0, 219.0, 57.0],
                    [254.0, 232.0, 37.0],
                ];
                let s = t * (V.len() - 1) as f64;
                let i = (s.floor() as usize).min(V.len() - 2);
                let f = s - i as f64;
                let c = |k: usize| (V[i][k] + f * (V[i + 1][k] - V[i][k])).round() as u8;
                [c(0), c(1), c(2)]
            }
        }
    }
}

/// The physical scale bar drawn under an image.
///
/// # Example
/// ```
/// use tomocal::plot::ScaleBar;
/// assert_eq!(ScaleBar::physical("mm").with_length(10.0).label(0.5, 64), Some("10 mm".into()));
/// // automatic: a 1-2-5 length of at most a quarter of the width (64 px of 0.5 mm = 32 mm)
/// assert_eq!(ScaleBar::physical("mm").label(0.5, 64), Some("5 mm".into()));
/// assert_eq!(ScaleBar::pixels().label(0.5, 64), Some("10 px".into()));
/// assert_eq!(ScaleBar::None.label(0.5, 64), None);
/// ```
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum ScaleBar {
    /// A bar in the grid's length unit (the unit of [`ImageGrid::pixel_size`](crate::geometry::ImageGrid::pixel_size)),
    /// labelled with `unit`; `length: None` picks a 1-2-5 length of at most a quarter of the
    /// image width.
    Physical {
        /// The name of the grid's length unit (`"mm"`, `"image widths"`, ...).
        unit: String,
        /// The bar's length in that unit.
        length: Option<f64>,
    },
    /// A bar counted in image pixels (`"10 px"`), whatever the pixel size.
    Pixels {
        /// The bar's length in pixels; `None`: a 1-2-5 number of at most a quarter of the width.
        length: Option<usize>,
    },
    /// No scale bar.
    None,
}

impl Default for ScaleBar {
    fn default() -> Self {
        ScaleBar::pixels()
    }
}

impl ScaleBar {
    /// A bar in the grid's length unit, called `unit`, of automatic length.
    pub fn physical(unit: &str) -> Self {
        ScaleBar::Physical {
            unit: unit.to_string(),
            length: None,
        }
    }

    /// A bar counted in pixels, of automatic length.
    pub fn pixels() -> Self {
        ScaleBar::Pixels { length: None }
    }

    /// The same bar with a fixed length (in its unit; rounded for [`ScaleBar::Pixels`]).
    pub fn with_length(self, length: f64) -> Self {
        match self {
            ScaleBar::Physical { unit, .. } => ScaleBar::Physical {
                unit,
                length: Some(length),
            },
            ScaleBar::Pixels { .. } => ScaleBar::Pixels {
                length: Some(length.round().max(0.0) as usize),
            },
            ScaleBar::None => ScaleBar::None,
        }
    }

    /// The bar's label for an image `nx` pixels wide of side `pixel_size`.
    pub fn label(&self, pixel_size: f64, nx: usize) -> Option<String> {
        self.length_px(pixel_size, nx).map(|(_, l)| l)
    }

    /// The bar's length in image pixels and its label.
    fn length_px(&self, pixel_size: f64, nx: usize) -> Option<(f64, String)> {
        match self {
            ScaleBar::Physical { unit, length } => {
                let len = length
                    .unwrap_or_else(|| ticks::nice_length_below(nx as f64 * pixel_size / 4.0));
                Some((
                    len / pixel_size,
                    format!("{} {unit}", ticks::format_length(len)),
                ))
            }
            ScaleBar::Pixels { length } => {
                let len = length.unwrap_or_else(|| {
                    ticks::nice_length_below((nx as f64 / 4.0).max(1.0)) as usize
                });
                Some((len as f64, format!("{len} px")))
            }
            ScaleBar::None => None,
        }
    }

    fn validate(&self, pixel_size: f64, nx: usize) -> Result<()> {
        let bad = |value: String| {
            Err(Error::InvalidOption {
                option: "scale bar length",
                value,
                expected: "a positive length of at most the image width",
            })
        };
        match self {
            ScaleBar::Physical {
                length: Some(l), ..
            } if !(l.is_finite() && *l > 0.0 && *l <= nx as f64 * pixel_size * (1.0 + 1e-12)) => {
                bad(l.to_string())
            }
            ScaleBar::Pixels { length: Some(l) } if *l == 0 || *l > nx => bad(format!("{l} px")),
            _ => Ok(()),
        }
    }
}

/// The smallest and largest value of all `images`, as one colour range for several figures.
/// A constant set of values gives `(v - 0.5, v + 0.5)`.
///
/// # Errors
/// [`Error::InvalidOption`] when there are no values; [`Error::NonFinite`] naming the image
/// and index of a NaN or infinity.
///
/// # Example
/// ```
/// use tomocal::plot::value_range;
/// assert_eq!(value_range(&[&[0.0, 0.5], &[2.0]])?, (0.0, 2.0));
/// assert_eq!(value_range(&[&[1.0, 1.0]])?, (0.5, 1.5));
/// assert!(value_range(&[&[1.0, f64::NAN]]).is_err());
/// # Ok::<(), tomocal::Error>(())
/// ```
pub fn value_range(images: &[&[f64]]) -> Result<(f64, f64)> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for (k, img) in images.iter().enumerate() {
        crate::error::ensure_finite(&format!("image {k} of the colour range"), img)?;
        for &v in img.iter() {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if lo > hi {
        return Err(Error::InvalidOption {
            option: "colour range",
            value: "no values".into(),
            expected: "at least one image value",
        });
    }
    if lo == hi {
        return Ok((lo - 0.5, hi + 0.5));
    }
    Ok((lo, hi))
}

fn check_range(lo: f64, hi: f64) -> Result<()> {
    if lo.is_finite() && hi.is_finite() && lo < hi {
        Ok(())
    } else {
        Err(Error::InvalidOption {
            option: "colour range",
            value: format!("({lo}, {hi})"),
            expected: "finite (low, high) with low < high",
        })
    }
}

#[cfg(test)]
mod tests;
