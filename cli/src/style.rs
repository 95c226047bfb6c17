//! What every figure shares: the font plotters draws text with, and the colours (the
//! trajectory plot, the learning curves and the Fig. 5 tables all take them from here; the
//! colours themselves are maca-render's).

use std::path::PathBuf;

use anyhow::{Result, bail};
use maca_render::{Chart, View};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

/// Font family name registered with plotters.
pub(crate) const FONT: &str = "sans-serif";

/// Registers a TrueType font with plotters (which draws text with ab_glyph and no system
/// font lookup): `MACA_FONT` if set, else the usual DejaVu / Liberation locations.
pub(crate) fn register_font() -> Result<()> {
    let mut candidates: Vec<PathBuf> = Vec::new();
    if let Some(p) = std::env::var_os("MACA_FONT") {
        candidates.push(p.into());
    }
    for p in [
        "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
        "/usr/share/fonts/TTF/DejaVuSans.ttf",
        "/usr/share/fonts/dejavu/DejaVuSans.ttf",
        "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
        "/Library/Fonts/Arial.ttf",
    ] {
        candidates.push(p.into());
    }
    for path in &candidates {
        if let Ok(bytes) = std::fs::read(path) {
            // plotters keeps fonts for the life of the process.
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            if plotters::style::register_font(FONT, FontStyle::Normal, bytes).is_ok() {
                return Ok(());
            }
        }
    }
    bail!(
        "no usable TrueType font found (tried {}): install fonts-dejavu-core or set \
         MACA_FONT=/path/to/font.ttf",
        candidates
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    )
}

/// The plots' colours, one per run (or per UAV in `maca plot trajectory`): maca-render's, so
/// the trajectory pictures and the curves agree.
pub(crate) use maca_render::palette;

/// A chart over `view` on `area` with a title and metre axes (fonts scaled to the picture's
/// `size`; needs [`register_font`]): the trajectory PNG's and the GIF frames' chart.
pub(crate) fn titled_chart<'a, 'b>(
    area: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    title: String,
    view: View,
    size: u32,
) -> Result<Chart<'a, 'b>> {
    // The default 900 px gets the sizes written here; smaller pictures shrink them less
    // than the picture, so a 480 px GIF frame stays legible.
    let k = (f64::from(size) / 900.0).sqrt();
    // Font and label sizes of a few dozen pixels.
    #[allow(clippy::cast_possible_truncation)]
    let px = |p: f64| (p * k).round().max(8.0) as u32;
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, px(22.0)))
        .margin(px(15.0))
        .x_label_area_size(px(40.0))
        .y_label_area_size(px(50.0))
        .build_cartesian_2d(view.x.0..view.x.1, view.y.0..view.y.1)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style((FONT, px(14.0)))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    Ok(chart)
}
