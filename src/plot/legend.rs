//! Legends: their size as plotters lays them out, the corner that hides the least data, and
//! a legend beside the chart when there are too many entries to go over it.

use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::axes::finite;
use super::chart::{Corner, Panel, Style};
use super::draw::err_s;
use super::theme::{LEGEND_FONT, LEGEND_MARGIN, LEGEND_SAMPLE, MARGIN};

/// A legend beside the chart, top-aligned with the plot: one row per labelled series.
pub(super) fn draw_side_legend<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, p: &Panel) -> Result<(), String> {
    let font = ("sans-serif", LEGEND_FONT).into_font().color(&BLACK);
    let row = (f64::from(LEGEND_FONT) * 1.35) as i32;
    let mut y = MARGIN as i32 + 4;
    for s in p.series.iter().filter(|s| s.label.is_some()) {
        let style = ShapeStyle::from(&s.color).stroke_width(s.width);
        let mid = y + row / 2;
        let line = vec![(2, mid), (28, mid)];
        match s.style {
            Style::Line => area.draw(&PathElement::new(line, style)),
            Style::Dashed => area.draw(&DashedPathElement::new(line, 7, 4, style)),
            Style::Markers => area.draw(&Circle::new((15, mid), 3, style.filled())),
            Style::LineMarkers => area
                .draw(&PathElement::new(line, style.stroke_width(1)))
                .and_then(|_| area.draw(&Circle::new((15, mid), 3, style.filled()))),
            Style::Area => area.draw(&Rectangle::new(
                [(2, mid - 6), (28, mid + 6)],
                s.color.mix(0.75).filled(),
            )),
        }
        .map_err(err_s)?;
        let label = s.label.clone().unwrap_or_default();
        area.draw(&Text::new(
            label,
            (36, mid),
            font.clone().pos(Pos::new(HPos::Left, VPos::Center)),
        ))
        .map_err(err_s)?;
        y += row;
    }
    Ok(())
}

/// The legend's size in pixels (as plotters lays it out).
pub(super) fn legend_px(p: &Panel) -> Option<(f64, f64)> {
    let font = ("sans-serif", LEGEND_FONT).into_font();
    let labels: Vec<&String> = p.series.iter().filter_map(|s| s.label.as_ref()).collect();
    if labels.is_empty() {
        return None;
    }
    let text_w = labels
        .iter()
        .map(|l| font.box_size(l).map_or(l.chars().count() as u32 * 8, |b| b.0))
        .max()
        .unwrap_or(0);
    let w = f64::from(text_w) + f64::from(LEGEND_SAMPLE + 2 * LEGEND_MARGIN);
    let h = labels.len() as f64 * f64::from(LEGEND_FONT) * 1.25 + f64::from(2 * LEGEND_MARGIN);
    Some((w, h))
}

/// Choose the legend's corner (see [`Corner`]); returns it and the (maybe raised) top of y.
pub(super) fn place_legend(
    p: &Panel,
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
    (pw, ph): (f64, f64),
) -> (Corner, f64) {
    let Some((lw, lh)) = legend_px(p) else {
        return (p.legend, y1);
    };
    let fx = |x: f64| if p.log_x { x.max(f64::MIN_POSITIVE).log10() } else { x };
    let (fx0, fx1) = (fx(x0), fx(x1));
    let to_px = |q: &(f64, f64)| ((fx(q.0) - fx0) / (fx1 - fx0) * pw, (y1 - q.1) / (y1 - y0) * ph);
    let rect = |c: Corner| {
        let (l, t) = match c {
            Corner::UpperLeft => (5.0, 5.0),
            Corner::UpperRight => (pw - lw - 5.0, 5.0),
            Corner::LowerLeft => (5.0, ph - lh - 5.0),
            Corner::LowerRight => (pw - lw - 5.0, ph - lh - 5.0),
        };
        (l - 4.0, t - 4.0, l + lw + 4.0, t + lh + 4.0)
    };
    let hits = |c: Corner| {
        let (l, t, r, b) = rect(c);
        let inside = |(u, v): (f64, f64)| u >= l && u <= r && v >= t && v <= b;
        let mut n = 0usize;
        for s in &p.series {
            let px: Vec<(f64, f64)> = s.pts.iter().filter(|q| finite(q)).map(to_px).collect();
            if s.style == Style::Markers || px.len() == 1 {
                n += px.iter().filter(|&&q| inside(q)).count();
                continue;
            }
            for seg in px.windows(2) {
                let (a, b) = (seg[0], seg[1]);
                let steps = ((b.0 - a.0).hypot(b.1 - a.1) / 3.0).ceil().clamp(1.0, 10_000.0) as usize;
                n += (0..=steps)
                    .filter(|&k| {
                        let f = k as f64 / steps as f64;
                        inside((a.0 + (b.0 - a.0) * f, a.1 + (b.1 - a.1) * f))
                    })
                    .count();
            }
        }
        n
    };
    let order = [
        p.legend,
        Corner::UpperRight,
        Corner::UpperLeft,
        Corner::LowerRight,
        Corner::LowerLeft,
    ];
    if let Some(&c) = order.iter().find(|&&c| hits(c) == 0) {
        return (c, y1);
    }
    if p.y_range.is_some() || lh + 20.0 >= ph {
        return (p.legend, y1);
    }
    // No free corner: raise the top of the y axis by the legend's height.
    let upper = if matches!(p.legend, Corner::UpperLeft | Corner::LowerLeft) {
        Corner::UpperLeft
    } else {
        Corner::UpperRight
    };
    let room = lh + 12.0;
    (upper, y1 + (y1 - y0) * room / (ph - room))
}
