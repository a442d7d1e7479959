//! What every figure shares: its size, colours, layout in pixels and the embedded font.

use std::sync::Once;

use anyhow::{anyhow, Result};
use plotters::prelude::*;

/// Pixel size of every figure (PNG pixels; SVG user units).
pub(super) const SIZE: (u32, u32) = (1000, 620);
/// Height of each panel of a figure whose panels are stacked (at least [`SIZE`]'s height).
pub(super) const STACKED_PANEL_HEIGHT: u32 = 400;

/// Colours: the Tableau 10 palette (distinct, colour-blind friendly enough, print well).
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];
pub(super) const GREY: RGBColor = RGBColor(110, 110, 110);

/// The i-th colour of the palette (it repeats after ten).
pub(super) fn color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// Legend text size and layout (plotters' series-label box: margin, sample line, text).
pub(super) const LEGEND_FONT: u32 = 15;
pub(super) const LEGEND_MARGIN: i32 = 10;
pub(super) const LEGEND_SAMPLE: i32 = 34;
/// Chart layout, in pixels.
pub(super) const MARGIN: u32 = 14;
/// Room on the right for the last x tick label.
pub(super) const MARGIN_RIGHT: u32 = 34;
pub(super) const X_LABEL_AREA: u32 = 54;
pub(super) const Y_LABEL_AREA: u32 = 78;
pub(super) const CAPTION_FONT: u32 = 22;
/// More legend entries than this go beside the chart, not over it.
pub(super) const LEGEND_INSIDE_MAX: usize = 6;

/// Register DejaVu Sans as plotters' "sans-serif" (once per process).
pub(super) fn register_fonts() -> Result<()> {
    static ONCE: Once = Once::new();
    let mut ok = true;
    ONCE.call_once(|| {
        ok = plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular()).is_ok()
            && plotters::style::register_font("sans-serif", FontStyle::Bold, dejavu::sans::bold()).is_ok();
    });
    if ok {
        Ok(())
    } else {
        Err(anyhow!("cannot load the embedded DejaVu Sans font"))
    }
}
