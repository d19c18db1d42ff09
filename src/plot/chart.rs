//! Charts on a log axis: convergence plots and box plots.

use super::canvas::{self, Anchor, Area, Canvas, BLACK_RGB};
use super::ticks::{self, Tick};
use super::{ensure_font, RgbImage, OKABE_ITO};
use crate::{Error, Result};
use std::path::Path;

const PAD: i32 = 16;
const TITLE_SIZE: f64 = 20.0;
const LABEL_SIZE: f64 = 15.0;
const TICK_SIZE: f64 = 14.0;
const MAJOR_GRID: [u8; 3] = [208, 208, 208];
const MINOR_GRID: [u8; 3] = [236, 236, 236];
const FLOOR_COLOR: [u8; 3] = [80, 80, 80];

/// Errors (or any positive quantity) against the outer iteration: one line with markers per
/// named series, a log y axis with ticks at the powers of ten, integer x ticks, an optional
/// dashed floor line (e.g. the error with the true geometry), a legend on the right. Series take
/// the Okabe–Ito colours ([`OKABE_ITO`]) and a marker shape each, in the order added.
///
/// # Example
/// ```
/// use tomocal::plot::Convergence;
///
/// let image = [(0, 0.5), (1, 0.21), (2, 0.105), (3, 0.1012)];
/// let angle = [(0, 1.0), (1, 0.1), (2, 0.01), (3, 0.004)];
/// let plot = Convergence::new("BCD")
///     .x_label("outer iteration")
///     .y_label("relative error")
///     .series("image", image)
///     .series("angle", angle)
///     .floor(0.1, "floor (true geometry)")
///     .x_ticks([0, 1, 2, 3])
///     .size(800, 500);
/// let fig = plot.render()?;
/// assert_eq!((fig.width(), fig.height()), (800, 500));
/// // the first series is drawn in Okabe–Ito blue
/// let blue = tomocal::plot::OKABE_ITO[0];
/// assert!(fig.data().chunks(3).any(|p| p == blue));
/// let path = std::env::temp_dir().join("tomocal_plot_convergence.png");
/// plot.write_png(&path)?;
/// assert_eq!(tomocal::io::read_png(&path)?.rows, 500);
///
/// // a log axis cannot show 0: the error names the series and the point
/// let err = Convergence::new("x").series("image", [(0, 1.0), (1, 0.0)]).render().unwrap_err();
/// assert!(err.to_string().contains("point 1 of series `image`"), "{err}");
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct Convergence {
    title: String,
    x_label: String,
    y_label: String,
    series: Vec<(String, Vec<(usize, f64)>)>,
    floor: Option<(f64, String)>,
    size: (u32, u32),
    x_ticks: Option<Vec<usize>>,
}

impl Convergence {
    /// An empty plot with a title, x label "outer iteration", y label "relative error", 900 x 560
    /// pixels.
    pub fn new(title: &str) -> Self {
        Self {
            title: title.to_string(),
            x_label: "outer iteration".into(),
            y_label: "relative error".into(),
            series: Vec::new(),
            floor: None,
            size: (900, 560),
            x_ticks: None,
        }
    }

    /// The x axis label.
    pub fn x_label(mut self, label: &str) -> Self {
        self.x_label = label.to_string();
        self
    }

    /// The y axis label.
    pub fn y_label(mut self, label: &str) -> Self {
        self.y_label = label.to_string();
        self
    }

    /// Adds a series: `(iteration, value)` points, joined in the order given.
    pub fn series(mut self, name: &str, points: impl IntoIterator<Item = (usize, f64)>) -> Self {
        self.series
            .push((name.to_string(), points.into_iter().collect()));
        self
    }

    /// A dashed horizontal line at `value` (e.g. the error with the true geometry), named
    /// `label` in the legend.
    pub fn floor(mut self, value: f64, label: &str) -> Self {
        self.floor = Some((value, label.to_string()));
        self
    }

    /// Ticks at these x values (e.g. the image sizes of a timing plot) instead of the automatic
    /// ones (multiples of 1, 2, 5, 10, ... over the data); values outside the data are dropped.
    pub fn x_ticks(mut self, ticks: impl IntoIterator<Item = usize>) -> Self {
        self.x_ticks = Some(ticks.into_iter().collect());
        self
    }

    /// The figure's size in pixels (900 x 560 by default).
    pub fn size(mut self, width: u32, height: u32) -> Self {
        self.size = (width, height);
        self
    }

    /// Draws the plot.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for no series, an empty series, a value or floor that is not
    /// positive and finite (naming the series and point), or a size too small for the axes.
    pub fn render(&self) -> Result<RgbImage> {
        ensure_font()?;
        if self.series.is_empty() {
            return Err(Error::InvalidOption {
                option: "series",
                value: "none".into(),
                expected: "at least one series (Convergence::series)",
            });
        }
        let (mut ymin, mut ymax) = (f64::INFINITY, f64::NEG_INFINITY);
        let (mut xmin, mut xmax) = (usize::MAX, 0usize);
        for (name, pts) in &self.series {
            if pts.is_empty() {
                return Err(Error::InvalidOption {
                    option: "series",
                    value: format!("`{name}` with no points"),
                    expected: "at least one point per series",
                });
            }
            for (i, &(x, y)) in pts.iter().enumerate() {
                positive(y, &format!("point {i} of series `{name}`"))?;
                ymin = ymin.min(y);
                ymax = ymax.max(y);
                xmin = xmin.min(x);
                xmax = xmax.max(x);
            }
        }
        if let Some((f, label)) = &self.floor {
            positive(*f, &format!("the floor `{label}`"))?;
            ymin = ymin.min(*f);
            ymax = ymax.max(*f);
        }
        let (lo, hi) = ticks::log_decades(ymin, ymax);
        let mut legend: Vec<(String, Sample)> = self
            .series
            .iter()
            .enumerate()
            .map(|(k, (name, _))| (name.clone(), Sample::Line(k)))
            .collect();
        if let Some((_, label)) = &self.floor {
            legend.push((label.clone(), Sample::Dashed(FLOOR_COLOR)));
        }
        // x: integer ticks over the data, the axis a little wider so end markers show whole
        let span = (xmax - xmin) as f64;
        let xpad = (0.03 * span).max(0.4);
        let (x0, x1) = (xmin as f64 - xpad, xmax as f64 + xpad);
        let frame = Frame::new(
            self.size,
            &self.title,
            &self.x_label,
            &self.y_label,
            ticks::log_ticks(lo, hi),
            (lo, hi),
            &legend,
        )?;
        let xt: Vec<(f64, String)> = match &self.x_ticks {
            Some(t) => t
                .iter()
                .filter(|&&v| (xmin..=xmax).contains(&v))
                .map(|&v| (v as f64, v.to_string()))
                .collect(),
            None => ticks::integer_ticks(xmin as i64, xmax as i64, 12)
                .into_iter()
                .map(|v| (v as f64, v.to_string()))
                .collect(),
        };
        let xpx = |x: f64| {
            frame.left + ((x - x0) / (x1 - x0) * f64::from(frame.right - frame.left)).round() as i32
        };
        let mut c = Canvas::new(self.size.0, self.size.1);
        c.draw(&self.title, |a| {
            let xticks: Vec<(i32, String)> = xt.iter().map(|(v, s)| (xpx(*v), s.clone())).collect();
            frame.draw_under(a, &xticks)?;
            if let Some((f, _)) = &self.floor {
                let y = frame.y(*f);
                canvas::dashed(a, vec![(frame.left, y), (frame.right, y)], FLOOR_COLOR, 2)?;
            }
            for (k, (_, pts)) in self.series.iter().enumerate() {
                let color = OKABE_ITO[k % OKABE_ITO.len()];
                let px: Vec<(i32, i32)> = pts
                    .iter()
                    .map(|&(x, y)| (xpx(x as f64), frame.y(y)))
                    .collect();
                canvas::polyline(a, px.clone(), color, 2)?;
                for p in px {
                    canvas::marker(a, k, p, color)?;
                }
            }
            frame.draw_over(a, &legend)
        })?;
        Ok(c.finish())
    }

    /// Draws the plot and writes it as a PNG file.
    ///
    /// # Errors
    /// As [`render`](Self::render), and [`Error::Io`] naming the file.
    pub fn write_png(&self, path: impl AsRef<Path>) -> Result<()> {
        self.render()?.write_png(path)
    }
}

/// Groups of positive values (e.g. error ratios over random draws) as box plots on a log axis:
/// the box from the lower to the upper quartile, a line at the median, a whisker from the
/// smallest to the largest value, every value as a dot; an optional dashed reference line.
///
/// # Example
/// ```
/// use tomocal::plot::BoxPlot;
///
/// let plot = BoxPlot::new("error / floor per draw")
///     .y_label("image error / floor")
///     .group("BCD", vec![1.0, 1.02, 1.05, 1.3])
///     .group("no calibration", vec![2.0, 3.5, 4.0])
///     .reference(1.1, "success line 1.1");
/// let fig = plot.render()?;
/// assert!(fig.width() >= 600);
/// let path = std::env::temp_dir().join("tomocal_plot_box.png");
/// plot.write_png(&path)?;
/// assert!(BoxPlot::new("t").group("a", vec![]).render().is_err());
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct BoxPlot {
    title: String,
    y_label: String,
    groups: Vec<(String, Vec<f64>)>,
    reference: Option<(f64, String)>,
}

impl BoxPlot {
    /// An empty box plot with a title.
    pub fn new(title: &str) -> Self {
        Self {
            title: title.to_string(),
            y_label: String::new(),
            groups: Vec::new(),
            reference: None,
        }
    }

    /// The y axis label.
    pub fn y_label(mut self, label: &str) -> Self {
        self.y_label = label.to_string();
        self
    }

    /// Adds a group (the next box, left to right).
    pub fn group(mut self, name: &str, values: Vec<f64>) -> Self {
        self.groups.push((name.to_string(), values));
        self
    }

    /// A dashed horizontal line at `value`, named `label` in the legend.
    pub fn reference(mut self, value: f64, label: &str) -> Self {
        self.reference = Some((value, label.to_string()));
        self
    }

    /// Draws the plot (240 pixels per group, at least 2 groups wide, 600 high).
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for no groups, an empty group, or a value that is not positive
    /// and finite (naming the group and index).
    pub fn render(&self) -> Result<RgbImage> {
        ensure_font()?;
        if self.groups.is_empty() {
            return Err(Error::InvalidOption {
                option: "box plot groups",
                value: "none".into(),
                expected: "at least one group (BoxPlot::group)",
            });
        }
        let (mut ymin, mut ymax) = (f64::INFINITY, f64::NEG_INFINITY);
        for (name, v) in &self.groups {
            if v.is_empty() {
                return Err(Error::InvalidOption {
                    option: "box plot group",
                    value: format!("`{name}` with no values"),
                    expected: "at least one value per group",
                });
            }
            for (i, &y) in v.iter().enumerate() {
                positive(y, &format!("value {i} of group `{name}`"))?;
                ymin = ymin.min(y);
                ymax = ymax.max(y);
            }
        }
        let mut legend = Vec::new();
        if let Some((r, label)) = &self.reference {
            positive(*r, &format!("the reference `{label}`"))?;
            ymin = ymin.min(*r);
            ymax = ymax.max(*r);
            legend.push((label.clone(), Sample::Dashed(OKABE_ITO[1])));
        }
        let (lo, hi) = ticks::log_decades(ymin, ymax);
        let n = self.groups.len();
        let size = (240 * n.max(2) as u32 + 260, 600);
        let frame = Frame::new(
            size,
            &self.title,
            "",
            &self.y_label,
            ticks::log_ticks(lo, hi),
            (lo, hi),
            &legend,
        )?;
        let slot = f64::from(frame.right - frame.left) / n as f64;
        let xc = |i: usize| frame.left + (slot * (i as f64 + 0.5)).round() as i32;
        let half = (slot * 0.25).round() as i32;
        let fill = blend(OKABE_ITO[0], 0.25);
        let mut c = Canvas::new(size.0, size.1);
        c.draw(&self.title, |a| {
            let xticks: Vec<(i32, String)> = self
                .groups
                .iter()
                .enumerate()
                .map(|(i, g)| (xc(i), g.0.clone()))
                .collect();
            frame.draw_under(a, &xticks)?;
            for (i, (_, v)) in self.groups.iter().enumerate() {
                let mut s = v.clone();
                s.sort_by(f64::total_cmp);
                let q = |f: f64| s[((s.len() - 1) as f64 * f).round() as usize];
                let x = xc(i);
                let (q1, q2, q3) = (frame.y(q(0.25)), frame.y(q(0.5)), frame.y(q(0.75)));
                canvas::polyline(
                    a,
                    vec![(x, frame.y(s[0])), (x, frame.y(s[s.len() - 1]))],
                    BLACK_RGB,
                    1,
                )?;
                canvas::rect(a, (x - half, q3), (x + half, q1), fill, true)?;
                canvas::rect(a, (x - half, q3), (x + half, q1), OKABE_ITO[0], false)?;
                canvas::polyline(a, vec![(x - half, q2), (x + half, q2)], OKABE_ITO[0], 3)?;
                for (j, &y) in s.iter().enumerate() {
                    let dx = (f64::from(half) * 1.2 * ((j % 7) as f64 / 6.0 - 0.5)).round() as i32;
                    a.draw(&plotters::element::Circle::new(
                        (x + dx, frame.y(y)),
                        3,
                        plotters::style::ShapeStyle::from(&canvas::rgb(BLACK_RGB)).filled(),
                    ))
                    .map_err(|e| e.to_string())?;
                }
            }
            if let Some((r, _)) = &self.reference {
                let y = frame.y(*r);
                canvas::dashed(a, vec![(frame.left, y), (frame.right, y)], OKABE_ITO[1], 2)?;
            }
            frame.draw_over(a, &legend)
        })?;
        Ok(c.finish())
    }

    /// Draws the plot and writes it as a PNG file.
    ///
    /// # Errors
    /// As [`render`](Self::render), and [`Error::Io`] naming the file.
    pub fn write_png(&self, path: impl AsRef<Path>) -> Result<()> {
        self.render()?.write_png(path)
    }
}

fn positive(v: f64, what: &str) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(Error::InvalidOption {
            option: "log-axis value",
            value: format!("{v} at {what}"),
            expected: "a positive finite number (a log axis cannot show it otherwise)",
        })
    }
}

/// `c` mixed with white: `alpha` of `c`.
fn blend(c: [u8; 3], alpha: f64) -> [u8; 3] {
    c.map(|v| (alpha * f64::from(v) + (1.0 - alpha) * 255.0).round() as u8)
}

/// A legend entry's sample.
#[derive(Clone, Copy)]
enum Sample {
    /// Series `k`: its colour, line and marker.
    Line(usize),
    /// A dashed line of this colour.
    Dashed([u8; 3]),
}

/// The plot area, axes and legend of a chart with a log y axis.
struct Frame<'t> {
    w: i32,
    left: i32,
    right: i32,
    top: i32,
    bottom: i32,
    decades: (i32, i32),
    ticks: Vec<Tick>,
    title: &'t str,
    x_label: &'t str,
    y_label: &'t str,
    legend_x: i32,
}

impl<'t> Frame<'t> {
    fn new(
        (w, h): (u32, u32),
        title: &'t str,
        x_label: &'t str,
        y_label: &'t str,
        ticks: Vec<Tick>,
        decades: (i32, i32),
        legend: &[(String, Sample)],
    ) -> Result<Self> {
        let (w, h) = (w as i32, h as i32);
        let title_h = if title.is_empty() {
            0
        } else {
            canvas::text_size(title, TITLE_SIZE).1 + 16
        };
        let tick_w = ticks
            .iter()
            .filter_map(|t| t.label.as_deref())
            .map(|s| canvas::text_size(s, TICK_SIZE).0)
            .max()
            .unwrap_or(0);
        let tick_h = canvas::text_size("0123456789", TICK_SIZE).1;
        let label_h = canvas::text_size("Ag", LABEL_SIZE).1;
        let y_label_w = if y_label.is_empty() { 0 } else { label_h + 12 };
        let legend_w = legend
            .iter()
            .map(|(s, _)| canvas::text_size(s, TICK_SIZE).0 + 56)
            .max()
            .unwrap_or(0);
        let left = PAD + y_label_w + tick_w + 12;
        let right = w - PAD - if legend_w > 0 { legend_w + 14 } else { 0 };
        let top = PAD + title_h;
        let x_label_h = if x_label.is_empty() { 0 } else { label_h + 8 };
        let bottom = h - PAD - x_label_h - tick_h - 12;
        if right - left < 120 || bottom - top < 120 {
            return Err(Error::InvalidOption {
                option: "plot size",
                value: format!("{w} x {h} pixels"),
                expected: "room for axes of at least 120 x 120 pixels besides labels and legend",
            });
        }
        Ok(Self {
            w,
            left,
            right,
            top,
            bottom,
            decades,
            ticks,
            title,
            x_label,
            y_label,
            legend_x: right + 14,
        })
    }

    /// The pixel row of `v` on the log axis.
    fn y(&self, v: f64) -> i32 {
        let (lo, hi) = self.decades;
        let t = (v.log10() - f64::from(lo)) / f64::from(hi - lo);
        self.bottom - (t * f64::from(self.bottom - self.top)).round() as i32
    }

    /// Grid lines, axes, ticks and labels: what the data are drawn over.
    fn draw_under(&self, a: &Area, xticks: &[(i32, String)]) -> std::result::Result<(), String> {
        if !self.title.is_empty() {
            let x = (self.left + self.right) / 2;
            canvas::text(
                a,
                self.title,
                (x, PAD + 10),
                TITLE_SIZE,
                Anchor::Center,
                BLACK_RGB,
            )?;
        }
        for t in self.ticks.iter().filter(|t| !t.major) {
            let y = self.y(t.value);
            canvas::polyline(a, vec![(self.left, y), (self.right, y)], MINOR_GRID, 1)?;
        }
        for t in self.ticks.iter().filter(|t| t.major) {
            let y = self.y(t.value);
            canvas::polyline(a, vec![(self.left, y), (self.right, y)], MAJOR_GRID, 1)?;
        }
        for (x, _) in xticks {
            canvas::polyline(a, vec![(*x, self.top), (*x, self.bottom)], MINOR_GRID, 1)?;
        }
        for t in &self.ticks {
            let y = self.y(t.value);
            let len = if t.major { 7 } else { 4 };
            canvas::polyline(a, vec![(self.left - len, y), (self.left, y)], BLACK_RGB, 1)?;
            if let Some(s) = &t.label {
                canvas::text(
                    a,
                    s,
                    (self.left - 10, y),
                    TICK_SIZE,
                    Anchor::Right,
                    BLACK_RGB,
                )?;
            }
        }
        let tick_h = canvas::text_size("0123456789", TICK_SIZE).1;
        // shrink x labels (group names) that would run into each other
        let room = if xticks.len() > 1 {
            (xticks[1].0 - xticks[0].0 - 8).max(20)
        } else {
            self.right - self.left
        };
        for (x, s) in xticks {
            canvas::polyline(
                a,
                vec![(*x, self.bottom), (*x, self.bottom + 6)],
                BLACK_RGB,
                1,
            )?;
            let mut size = TICK_SIZE;
            while size > 9.0 && canvas::text_size(s, size).0 > room {
                size -= 1.0;
            }
            canvas::text(
                a,
                s,
                (*x, self.bottom + 10 + tick_h / 2),
                size,
                Anchor::Center,
                BLACK_RGB,
            )?;
        }
        if !self.x_label.is_empty() {
            let label_h = canvas::text_size("Ag", LABEL_SIZE).1;
            let y = self.bottom + 10 + tick_h + 8 + label_h / 2;
            canvas::text(
                a,
                self.x_label,
                ((self.left + self.right) / 2, y),
                LABEL_SIZE,
                Anchor::Center,
                BLACK_RGB,
            )?;
        }
        if !self.y_label.is_empty() {
            let label_h = canvas::text_size("Ag", LABEL_SIZE).1;
            canvas::text_up(
                a,
                self.y_label,
                (PAD + label_h / 2, (self.top + self.bottom) / 2),
                LABEL_SIZE,
            )?;
        }
        Ok(())
    }

    /// The frame and the legend, over the data.
    fn draw_over(&self, a: &Area, legend: &[(String, Sample)]) -> std::result::Result<(), String> {
        canvas::rect(
            a,
            (self.left, self.top),
            (self.right, self.bottom),
            BLACK_RGB,
            false,
        )?;
        if legend.is_empty() {
            return Ok(());
        }
        let row = 24;
        let x0 = self.legend_x;
        let x1 = self.w - PAD;
        let y0 = self.top;
        canvas::rect(
            a,
            (x0, y0),
            (x1, y0 + 8 + row * legend.len() as i32),
            [160, 160, 160],
            false,
        )?;
        for (i, (label, sample)) in legend.iter().enumerate() {
            let y = y0 + 4 + row / 2 + row * i as i32;
            let (sx0, sx1) = (x0 + 8, x0 + 40);
            match *sample {
                Sample::Line(k) => {
                    let c = OKABE_ITO[k % OKABE_ITO.len()];
                    canvas::polyline(a, vec![(sx0, y), (sx1, y)], c, 2)?;
                    canvas::marker(a, k, ((sx0 + sx1) / 2, y), c)?;
                }
                Sample::Dashed(c) => canvas::dashed(a, vec![(sx0, y), (sx1, y)], c, 2)?,
            }
            canvas::text(a, label, (sx1 + 8, y), TICK_SIZE, Anchor::Left, BLACK_RGB)?;
        }
        Ok(())
    }
}
