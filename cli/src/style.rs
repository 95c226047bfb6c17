//! What every figure shares: the font plotters draws text with, and the colours (the
//! trajectory plot, the learning curves and the Fig. 5 tables all take them from here).

use std::path::PathBuf;

use anyhow::{Result, bail};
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

/// The plots' colours, one per run (or per UAV in `maca plot trajectory`).
pub(crate) fn palette(k: usize) -> RGBColor {
    const C: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
        RGBColor(255, 127, 14),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(23, 190, 207),
    ];
    C[k % C.len()]
}
