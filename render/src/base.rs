//! What every layer shares: the chart type, the error, the colours.

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::RGBColor;

/// Smallest frame side `rgb_frame` draws, in pixels.
pub const MIN_SIZE: u32 = 64;
/// Largest frame side `rgb_frame` draws, in pixels.
pub const MAX_SIZE: u32 = 4096;

/// The chart an episode is drawn on: metres on both axes, into an RGB bitmap.
pub type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// What can go wrong while drawing.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// plotters refused to draw (its message).
    #[error("drawing failed: {0}")]
    Draw(String),
    /// A frame side outside [`MIN_SIZE`]..=[`MAX_SIZE`].
    #[error("frame size {0} px is outside {MIN_SIZE}..={MAX_SIZE}")]
    Size(u32),
    /// Nothing to draw.
    #[error("no steps to draw: reset the environment (or roll out an episode) first")]
    NoSteps,
}

impl<E: std::error::Error + Send + Sync> From<DrawingAreaErrorKind<E>> for RenderError {
    fn from(e: DrawingAreaErrorKind<E>) -> Self {
        Self::Draw(e.to_string())
    }
}

/// The figures' colours, one per run (or per UAV, [`uav_color`]).
pub fn palette(k: usize) -> RGBColor {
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

/// UAV `i`'s colour (the palette without its first colour, blue, which reads as an obstacle in
/// the paper's figures).
pub fn uav_color(i: usize) -> RGBColor {
    palette(i + 1)
}

/// The obstacles' and the shared legend entries' colour.
pub const GREY: RGBColor = RGBColor(90, 90, 90);
