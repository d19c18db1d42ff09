//! The drawing surface: an RGB buffer that images are painted into pixel by pixel, and that
//! plotters then draws lines, markers and text (with the embedded font) onto.

use super::{font_family, RgbImage};
use crate::{Error, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

pub(crate) type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

pub(crate) const BLACK_RGB: [u8; 3] = [0, 0, 0];

/// A white RGB buffer of `w x h` pixels.
pub(crate) struct Canvas {
    pub w: u32,
    pub h: u32,
    pub buf: Vec<u8>,
}

impl Canvas {
    pub fn new(w: u32, h: u32) -> Self {
        Self {
            w,
            h,
            buf: vec![255; w as usize * h as usize * 3],
        }
    }

    /// Sets one pixel (ignored outside the canvas).
    pub fn set(&mut self, x: i64, y: i64, rgb: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as u32) < self.w && (y as u32) < self.h {
            let i = (y as usize * self.w as usize + x as usize) * 3;
            self.buf[i..i + 3].copy_from_slice(&rgb);
        }
    }

    /// Draws with plotters on the buffer; `what` names the figure in an error.
    pub fn draw(
        &mut self,
        what: &str,
        f: impl FnOnce(&Area) -> std::result::Result<(), String>,
    ) -> Result<()> {
        let area = BitMapBackend::with_buffer(&mut self.buf, (self.w, self.h)).into_drawing_area();
        f(&area)
            .and_then(|()| area.present().map_err(|e| e.to_string()))
            .map_err(|message| Error::Io {
                path: format!("<figure `{what}`>"),
                message: format!("drawing failed: {message}"),
            })
    }

    pub fn finish(self) -> RgbImage {
        RgbImage {
            width: self.w,
            height: self.h,
            data: self.buf,
        }
    }
}

pub(crate) fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

pub(crate) fn font(size: f64) -> FontDesc<'static> {
    FontDesc::new(font_family(), size, FontStyle::Normal)
}

/// Width and height in pixels of `text` at `size`.
pub(crate) fn text_size(text: &str, size: f64) -> (i32, i32) {
    // Layouts are measured before anything is drawn: the font must be there already (without
    // it plotters measures every text as 0 x 0).
    if super::ensure_font().is_err() {
        return (0, 0);
    }
    font(size)
        .box_size(text)
        .map(|(w, h)| (w as i32, h as i32))
        .unwrap_or((0, 0))
}

/// Horizontal and vertical anchors of a text.
#[derive(Clone, Copy)]
pub(crate) enum Anchor {
    Left,
    Center,
    Right,
}

/// Draws `text` with its `h` side and its vertical centre at `(x, y)`.
pub(crate) fn text(
    area: &Area,
    s: &str,
    (x, y): (i32, i32),
    size: f64,
    h: Anchor,
    color: [u8; 3],
) -> std::result::Result<(), String> {
    let hp = match h {
        Anchor::Left => HPos::Left,
        Anchor::Center => HPos::Center,
        Anchor::Right => HPos::Right,
    };
    let color = rgb(color);
    let style = TextStyle::from(font(size))
        .color(&color)
        .pos(Pos::new(hp, VPos::Center));
    area.draw_text(s, &style, (x, y)).map_err(|e| e.to_string())
}

/// Draws `text` rotated to read upwards, centred at `(x, y)`.
pub(crate) fn text_up(
    area: &Area,
    s: &str,
    (x, y): (i32, i32),
    size: f64,
) -> std::result::Result<(), String> {
    let style = TextStyle::from(font(size).transform(FontTransform::Rotate270))
        .color(&BLACK)
        .pos(Pos::new(HPos::Center, VPos::Center));
    area.draw_text(s, &style, (x, y)).map_err(|e| e.to_string())
}

pub(crate) fn polyline(
    area: &Area,
    pts: Vec<(i32, i32)>,
    color: [u8; 3],
    width: u32,
) -> std::result::Result<(), String> {
    area.draw(&PathElement::new(pts, rgb(color).stroke_width(width)))
        .map_err(|e| e.to_string())
}

pub(crate) fn dashed(
    area: &Area,
    pts: Vec<(i32, i32)>,
    color: [u8; 3],
    width: u32,
) -> std::result::Result<(), String> {
    area.draw(&plotters::element::DashedPathElement::new(
        pts,
        9,
        6,
        rgb(color).stroke_width(width),
    ))
    .map_err(|e| e.to_string())
}

pub(crate) fn rect(
    area: &Area,
    (x0, y0): (i32, i32),
    (x1, y1): (i32, i32),
    color: [u8; 3],
    filled: bool,
) -> std::result::Result<(), String> {
    let style = if filled {
        rgb(color).filled()
    } else {
        rgb(color).stroke_width(1)
    };
    area.draw(&Rectangle::new([(x0, y0), (x1, y1)], style))
        .map_err(|e| e.to_string())
}

/// A filled marker of series `k` (circle, square, triangle up, diamond, triangle down, ...).
pub(crate) fn marker(
    area: &Area,
    k: usize,
    (x, y): (i32, i32),
    color: [u8; 3],
) -> std::result::Result<(), String> {
    let style = rgb(color).filled();
    let r = 5;
    let e = |e: DrawingAreaErrorKind<_>| e.to_string();
    match k % 6 {
        0 => area.draw(&Circle::new((x, y), r, style)).map_err(e),
        1 => area
            .draw(&Rectangle::new([(x - 4, y - 4), (x + 4, y + 4)], style))
            .map_err(e),
        2 => area
            .draw(&Polygon::new(
                vec![
                    (x, y - r - 1),
                    (x + r + 1, y + r - 1),
                    (x - r - 1, y + r - 1),
                ],
                style,
            ))
            .map_err(e),
        3 => area
            .draw(&Polygon::new(
                vec![
                    (x, y - r - 1),
                    (x + r + 1, y),
                    (x, y + r + 1),
                    (x - r - 1, y),
                ],
                style,
            ))
            .map_err(e),
        4 => area
            .draw(&Polygon::new(
                vec![
                    (x, y + r + 1),
                    (x + r + 1, y - r + 1),
                    (x - r - 1, y - r + 1),
                ],
                style,
            ))
            .map_err(e),
        _ => {
            let s = rgb(color).stroke_width(3);
            area.draw(&PathElement::new(vec![(x - r, y), (x + r, y)], s))
                .map_err(e)?;
            area.draw(&PathElement::new(vec![(x, y - r), (x, y + r)], s))
                .map_err(e)
        }
    }
}
