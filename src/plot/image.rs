//! Image figures and labelled panels.

use super::canvas::{self, Anchor, Canvas, BLACK_RGB};
use super::{check_range, ensure_font, ticks, value_range, ColorMap, RgbImage, ScaleBar};
use crate::geometry::ImageGrid;
use crate::{Error, Result};
use std::path::Path;

/// The largest side, in pixels, of a figure (a guard against a huge upscaling request).
const MAX_SIDE: u32 = 16_384;

/// One image as a figure: the image upscaled (nearest neighbour) to at least
/// [`min_size`](Self::min_size) pixels (384 by default), a title above it, a colour bar with
/// numeric ticks and a units label on its right, and a scale bar under it.
///
/// The colour range is the image's own minimum and maximum unless [`range`](Self::range) fixes
/// it (give several figures the same range, e.g. from [`value_range`](super::value_range), to
/// compare them).
///
/// # Example
/// ```
/// use tomocal::geometry::ImageGrid;
/// use tomocal::plot::{ColorMap, ImageFigure, ScaleBar};
///
/// // 16 x 16 pixels of 0.25 mm, left half 0, right half 1
/// let grid = ImageGrid::new(16, 16, 0.25)?;
/// let x: Vec<f64> = (0..256).map(|i| if i % 16 < 8 { 0.0 } else { 1.0 }).collect();
/// let path = std::env::temp_dir().join("tomocal_plot_image_figure.png");
/// ImageFigure::new(&x, grid)
///     .title("two halves")
///     .units("1/mm")
///     .range(0.0, 1.0)
///     .colormap(ColorMap::Gray)
///     .scale_bar(ScaleBar::physical("mm").with_length(1.0))
///     .min_size(384)
///     .write_png(&path)?;
/// let png = tomocal::io::read_png(&path)?;
/// assert!(png.cols >= 384 && png.rows >= 384);
///
/// // the upscaled image: 16 pixels of 24 x 24, dark on the left, white on the right
/// let fig = ImageFigure::new(&x, grid).title("two halves").render()?;
/// let (x0, y0) = ImageFigure::new(&x, grid).title("two halves").image_origin();
/// assert_eq!(fig.pixel(x0 + 10, y0 + 100), Some([0, 0, 0]));
/// assert_eq!(fig.pixel(x0 + 380, y0 + 100), Some([255, 255, 255]));
///
/// // errors name the bad value
/// let short = ImageFigure::new(&x[..100], grid).render().unwrap_err();
/// assert!(short.to_string().contains("256"), "{short}");
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct ImageFigure<'a> {
    image: &'a [f64],
    grid: ImageGrid,
    title: String,
    style: Style,
    min_size: u32,
}

/// What image figures and panels share.
#[derive(Debug, Clone)]
struct Style {
    units: String,
    range: Option<(f64, f64)>,
    colormap: ColorMap,
    scale_bar: ScaleBar,
}

impl Default for Style {
    fn default() -> Self {
        Self {
            units: String::new(),
            range: None,
            colormap: ColorMap::Gray,
            scale_bar: ScaleBar::pixels(),
        }
    }
}

impl<'a> ImageFigure<'a> {
    /// A figure of `image` (`grid.nx() * grid.ny()` values, row-major, row 0 on top).
    pub fn new(image: &'a [f64], grid: ImageGrid) -> Self {
        Self {
            image,
            grid,
            title: String::new(),
            style: Style::default(),
            min_size: 384,
        }
    }

    /// The title above the image (none by default).
    pub fn title(mut self, title: &str) -> Self {
        self.title = title.to_string();
        self
    }

    /// The colour bar's label: what the values are, with their unit (none by default).
    pub fn units(mut self, units: &str) -> Self {
        self.style.units = units.to_string();
        self
    }

    /// A fixed colour range: `lo` and below black (the low end), `hi` and above white.
    pub fn range(mut self, lo: f64, hi: f64) -> Self {
        self.style.range = Some((lo, hi));
        self
    }

    /// The colour map ([`ColorMap::Gray`] by default).
    pub fn colormap(mut self, colormap: ColorMap) -> Self {
        self.style.colormap = colormap;
        self
    }

    /// The scale bar ([`ScaleBar::pixels`] by default).
    pub fn scale_bar(mut self, scale_bar: ScaleBar) -> Self {
        self.style.scale_bar = scale_bar;
        self
    }

    /// The smallest side, in screen pixels, of the upscaled image (an integer factor is used,
    /// so the side may be larger; an image already this large is not scaled).
    pub fn min_size(mut self, pixels: u32) -> Self {
        self.min_size = pixels;
        self
    }

    /// Where the upscaled image's top left pixel lies in the rendered figure (`(x, y)` from the
    /// figure's top left).
    pub fn image_origin(&self) -> (u32, u32) {
        let l = self.layout();
        (l.cell(0).0 as u32, l.cell(0).1 as u32)
    }

    fn layout(&self) -> Layout {
        Layout::new(self.grid, 1, 1, self.min_size, &self.title, false)
    }

    /// Draws the figure.
    ///
    /// # Errors
    /// [`Error::DimensionMismatch`] when the image does not have `nx * ny` values;
    /// [`Error::NonFinite`] naming the first NaN or infinity; [`Error::InvalidOption`] for a
    /// colour range that is not finite `lo < hi` or a scale bar longer than the image;
    /// [`Error::SizeLimit`] when the figure would exceed 16384 pixels a side.
    pub fn render(&self) -> Result<RgbImage> {
        crate::error::ensure_len(
            "image (nx * ny values)",
            self.grid.nx() * self.grid.ny(),
            self.image.len(),
        )?;
        crate::error::ensure_finite("image", self.image)?;
        render(
            &self.layout(),
            &[(None, self.image)],
            &self.title,
            &self.style,
        )
    }

    /// Draws the figure and writes it as a PNG file.
    ///
    /// # Errors
    /// As [`render`](Self::render), and [`Error::Io`] naming the file.
    pub fn write_png(&self, path: impl AsRef<Path>) -> Result<()> {
        self.render()?.write_png(path)
    }
}

/// Several images of one grid as labelled panels: one shared colour range and colour bar, a
/// label above each panel, an overall title, and one scale bar under the panels.
///
/// Panels are placed **row-major in the order they are added**: left to right, then the next
/// row ([`columns`](Self::columns) per row, by default `ceil(sqrt(n))`).
///
/// # Example
/// ```
/// use tomocal::geometry::ImageGrid;
/// use tomocal::plot::{Panels, ScaleBar};
///
/// let grid = ImageGrid::square(8)?;
/// let (dark, light) = (vec![0.0; 64], vec![1.0; 64]);
/// let panels = Panels::new(grid)
///     .title("dark and light")
///     .units("value")
///     .scale_bar(ScaleBar::pixels().with_length(4.0))
///     .columns(2)
///     .panel_size(64)
///     .panel("1 dark", &dark)
///     .panel("2 light", &light)
///     .panel("3 dark", &dark);
/// // row-major: panel 1 top left, panel 2 top right, panel 3 below panel 1
/// let fig = panels.render()?;
/// let at = |k: usize| {
///     let (x, y) = panels.panel_origin(k);
///     fig.pixel(x + 30, y + 30).unwrap()
/// };
/// assert_eq!([at(0), at(1), at(2)], [[0, 0, 0], [255, 255, 255], [0, 0, 0]]);
/// assert!(panels.panel_origin(1).0 > panels.panel_origin(0).0);
/// assert!(panels.panel_origin(2).1 > panels.panel_origin(0).1);
/// let path = std::env::temp_dir().join("tomocal_plot_panels.png");
/// panels.write_png(&path)?;
/// assert_eq!(tomocal::io::read_png(&path)?.cols, fig.width() as usize);
/// assert!(Panels::new(grid).render().is_err()); // no panels
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct Panels<'a> {
    grid: ImageGrid,
    panels: Vec<(String, &'a [f64])>,
    title: String,
    style: Style,
    columns: Option<usize>,
    panel_size: u32,
}

impl<'a> Panels<'a> {
    /// No panels yet, of images on `grid`.
    pub fn new(grid: ImageGrid) -> Self {
        Self {
            grid,
            panels: Vec::new(),
            title: String::new(),
            style: Style::default(),
            columns: None,
            panel_size: 256,
        }
    }

    /// Adds a panel (the next one in row-major order) with its label.
    pub fn panel(mut self, label: &str, image: &'a [f64]) -> Self {
        self.panels.push((label.to_string(), image));
        self
    }

    /// The title above the panels.
    pub fn title(mut self, title: &str) -> Self {
        self.title = title.to_string();
        self
    }

    /// The colour bar's label.
    pub fn units(mut self, units: &str) -> Self {
        self.style.units = units.to_string();
        self
    }

    /// A fixed colour range for all panels (by default the smallest and largest value of all).
    pub fn range(mut self, lo: f64, hi: f64) -> Self {
        self.style.range = Some((lo, hi));
        self
    }

    /// The colour map ([`ColorMap::Gray`] by default).
    pub fn colormap(mut self, colormap: ColorMap) -> Self {
        self.style.colormap = colormap;
        self
    }

    /// The scale bar under the panels ([`ScaleBar::pixels`] by default).
    pub fn scale_bar(mut self, scale_bar: ScaleBar) -> Self {
        self.style.scale_bar = scale_bar;
        self
    }

    /// Panels per row (by default `ceil(sqrt(n))`).
    pub fn columns(mut self, columns: usize) -> Self {
        self.columns = Some(columns);
        self
    }

    /// The smallest side, in screen pixels, of each upscaled panel (256 by default).
    pub fn panel_size(mut self, pixels: u32) -> Self {
        self.panel_size = pixels;
        self
    }

    fn n_columns(&self) -> usize {
        let n = self.panels.len().max(1);
        self.columns
            .unwrap_or_else(|| (n as f64).sqrt().ceil() as usize)
            .clamp(1, n)
    }

    fn layout(&self) -> Layout {
        let cols = self.n_columns();
        let rows = self.panels.len().max(1).div_ceil(cols);
        let labelled = self.panels.iter().any(|p| !p.0.is_empty());
        Layout::new(
            self.grid,
            cols,
            rows,
            self.panel_size,
            &self.title,
            labelled,
        )
    }

    /// Where panel `k`'s (0-based, in the order added) upscaled image has its top left pixel in
    /// the rendered figure.
    pub fn panel_origin(&self, k: usize) -> (u32, u32) {
        let (x, y) = self.layout().cell(k);
        (x as u32, y as u32)
    }

    /// Draws the panels.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for no panels, zero columns, a panel whose image does not have
    /// `nx * ny` values (naming the panel), a bad colour range or scale bar;
    /// [`Error::NonFinite`] naming the panel and index of a NaN or infinity;
    /// [`Error::SizeLimit`] when the figure would exceed 16384 pixels a side.
    pub fn render(&self) -> Result<RgbImage> {
        if self.panels.is_empty() {
            return Err(Error::InvalidOption {
                option: "panels",
                value: "none".into(),
                expected: "at least one panel (Panels::panel)",
            });
        }
        if self.columns == Some(0) {
            return Err(Error::InvalidOption {
                option: "panel columns",
                value: "0".into(),
                expected: "at least 1",
            });
        }
        let n = self.grid.nx() * self.grid.ny();
        for (k, (label, img)) in self.panels.iter().enumerate() {
            if img.len() != n {
                return Err(Error::InvalidOption {
                    option: "panel image",
                    value: format!(
                        "panel {k} `{label}` with {} values for a {} x {} grid ({n} needed)",
                        img.len(),
                        self.grid.nx(),
                        self.grid.ny()
                    ),
                    expected: "nx * ny values, row-major",
                });
            }
            crate::error::ensure_finite(&format!("panel {k} `{label}`"), img)?;
        }
        let images: Vec<(Option<&str>, &[f64])> = self
            .panels
            .iter()
            .map(|(l, img)| (Some(l.as_str()), *img))
            .collect();
        render(&self.layout(), &images, &self.title, &self.style)
    }

    /// Draws the panels and writes them as a PNG file.
    ///
    /// # Errors
    /// As [`render`](Self::render), and [`Error::Io`] naming the file.
    pub fn write_png(&self, path: impl AsRef<Path>) -> Result<()> {
        self.render()?.write_png(path)
    }
}

const PAD: i32 = 16;
const GAP: i32 = 14;
const TITLE_SIZE: f64 = 20.0;
const LABEL_SIZE: f64 = 15.0;
const TICK_SIZE: f64 = 14.0;
const BAR_W: i32 = 18;

/// Where everything goes.
struct Layout {
    nx: usize,
    ny: usize,
    pixel_size: f64,
    k: i32,
    cols: usize,
    rows: usize,
    title_h: i32,
    label_h: i32,
}

impl Layout {
    fn new(
        grid: ImageGrid,
        cols: usize,
        rows: usize,
        min_side: u32,
        title: &str,
        labelled: bool,
    ) -> Self {
        let side = grid.nx().max(grid.ny()) as u64;
        let k = (u64::from(min_side).div_ceil(side)).clamp(1, u64::from(MAX_SIDE)) as i32;
        let title_h = if title.is_empty() {
            0
        } else {
            canvas::text_size(title, TITLE_SIZE).1 + 14
        };
        Self {
            nx: grid.nx(),
            ny: grid.ny(),
            pixel_size: grid.pixel_size(),
            k,
            cols,
            rows,
            title_h,
            label_h: if labelled { 26 } else { 0 },
        }
    }

    fn pw(&self) -> i64 {
        self.nx as i64 * self.k as i64
    }

    fn ph(&self) -> i64 {
        self.ny as i64 * self.k as i64
    }

    /// Top left pixel of panel `i`'s image.
    fn cell(&self, i: usize) -> (i64, i64) {
        let (col, row) = ((i % self.cols) as i64, (i / self.cols) as i64);
        let x = PAD as i64 + col * (self.pw() + GAP as i64);
        let y = (PAD + self.title_h) as i64
            + row * (self.label_h as i64 + self.ph() + GAP as i64)
            + self.label_h as i64;
        (x, y)
    }

    /// Right and bottom edge (exclusive) of the panel grid.
    fn grid_end(&self) -> (i64, i64) {
        let (x, y) = self.cell(self.cols * self.rows - 1);
        (x + self.pw(), y + self.ph())
    }
}

fn render(
    l: &Layout,
    images: &[(Option<&str>, &[f64])],
    title: &str,
    style: &Style,
) -> Result<RgbImage> {
    ensure_font()?;
    let (lo, hi) = match style.range {
        Some((lo, hi)) => (lo, hi),
        None => value_range(&images.iter().map(|i| i.1).collect::<Vec<_>>())?,
    };
    check_range(lo, hi)?;
    let grid_px = (l.pw(), l.ph());
    let (gx1, gy1) = l.grid_end();
    let top = l.cell(0).1;
    // colour bar, its ticks and units
    let bar_x = gx1 + 18;
    let bar_h = gy1 - top;
    let max_ticks = ((bar_h / 45) as usize).clamp(3, 9);
    let tick_list = ticks::linear_ticks(lo, hi, max_ticks);
    let tick_x = bar_x + BAR_W as i64 + 7;
    let label_w = tick_list
        .iter()
        .filter_map(|t| t.label.as_deref())
        .map(|s| canvas::text_size(s, TICK_SIZE).0)
        .max()
        .unwrap_or(0) as i64;
    let units_h = if style.units.is_empty() {
        0
    } else {
        canvas::text_size(&style.units, LABEL_SIZE).1 as i64
    };
    let units_x = tick_x + label_w + 10 + units_h / 2;
    let mut w = units_x + units_h / 2 + PAD as i64;
    let title_w = canvas::text_size(title, TITLE_SIZE).0 as i64;
    w = w.max(title_w + 2 * PAD as i64);
    let bar_y = gy1 + 14;
    let scale = style.scale_bar.clone();
    let h = if matches!(scale, ScaleBar::None) {
        gy1 + PAD as i64
    } else {
        bar_y + 22 + PAD as i64
    };
    if w > i64::from(MAX_SIDE) || h > i64::from(MAX_SIDE) {
        return Err(Error::SizeLimit {
            what: "figure size".into(),
            size: format!("{w} x {h} pixels"),
            limit: format!("{MAX_SIDE} pixels a side"),
        });
    }
    let mut c = Canvas::new(w as u32, h as u32);
    let span = hi - lo;
    for (i, (_, img)) in images.iter().enumerate() {
        let (x0, y0) = l.cell(i);
        for y in 0..grid_px.1 {
            let row = (y / l.k as i64) as usize * l.nx;
            for x in 0..grid_px.0 {
                let v = img[row + (x / l.k as i64) as usize];
                c.set(x0 + x, y0 + y, style.colormap.rgb((v - lo) / span));
            }
        }
    }
    for y in top..gy1 {
        let t = (gy1 - 1 - y) as f64 / (bar_h - 1).max(1) as f64;
        for x in bar_x..bar_x + BAR_W as i64 {
            c.set(x, y, style.colormap.rgb(t));
        }
    }
    let what = if title.is_empty() { "image" } else { title };
    let scale_px = match &scale {
        ScaleBar::None => None,
        _ => Some(scale_px(&scale, l)?),
    };
    c.draw(what, |a| {
        let i32_ = |v: i64| v as i32;
        if !title.is_empty() {
            canvas::text(
                a,
                title,
                (i32_(w / 2), PAD + (l.title_h - 14) / 2),
                TITLE_SIZE,
                Anchor::Center,
                BLACK_RGB,
            )?;
        }
        for (i, (label, _)) in images.iter().enumerate() {
            let (x0, y0) = l.cell(i);
            canvas::rect(
                a,
                (i32_(x0 - 1), i32_(y0 - 1)),
                (i32_(x0 + l.pw()), i32_(y0 + l.ph())),
                [96, 96, 96],
                false,
            )?;
            if let Some(label) = label.filter(|s| !s.is_empty()) {
                // shrink a long label to fit its panel
                let mut size = LABEL_SIZE;
                while size > 9.0 && canvas::text_size(label, size).0 as i64 > l.pw() {
                    size -= 1.0;
                }
                canvas::text(
                    a,
                    label,
                    (i32_(x0 + l.pw() / 2), i32_(y0) - l.label_h / 2),
                    size,
                    Anchor::Center,
                    BLACK_RGB,
                )?;
            }
        }
        canvas::rect(
            a,
            (i32_(bar_x - 1), i32_(top - 1)),
            (i32_(bar_x) + BAR_W, i32_(gy1)),
            BLACK_RGB,
            false,
        )?;
        for t in &tick_list {
            let y = i32_(gy1 - 1) - ((t.value - lo) / span * (bar_h - 1) as f64).round() as i32;
            let x = i32_(bar_x) + BAR_W;
            canvas::polyline(a, vec![(x, y), (x + 5, y)], BLACK_RGB, 1)?;
            if let Some(s) = &t.label {
                canvas::text(a, s, (i32_(tick_x), y), TICK_SIZE, Anchor::Left, BLACK_RGB)?;
            }
        }
        if !style.units.is_empty() {
            canvas::text_up(
                a,
                &style.units,
                (i32_(units_x), i32_((top + gy1) / 2)),
                LABEL_SIZE,
            )?;
        }
        if let Some((len, label)) = &scale_px {
            let x0 = PAD;
            let x1 = PAD + *len;
            let y = i32_(bar_y);
            canvas::rect(a, (x0, y), (x1, y + 5), BLACK_RGB, true)?;
            canvas::text(
                a,
                label,
                (x1 + 8, y + 2),
                TICK_SIZE,
                Anchor::Left,
                BLACK_RGB,
            )?;
        }
        Ok(())
    })?;
    Ok(c.finish())
}

/// The scale bar's length in screen pixels and its label, checked.
fn scale_px(scale: &ScaleBar, l: &Layout) -> Result<(i32, String)> {
    scale.validate(l.pixel_size, l.nx)?;
    let (len, label) = scale
        .length_px(l.pixel_size, l.nx)
        .expect("a bar other than ScaleBar::None");
    Ok(((len * f64::from(l.k)).round().max(1.0) as i32, label))
}
