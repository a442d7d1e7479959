//! Drawing a [`Figure`] on plotters' backends: the panels side by side, each with its mesh,
//! series and legend, written as PNG and SVG.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Result};
use plotters::chart::SeriesAnno;
use plotters::coord::ranged1d::ValueFormatter;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;

use super::axes::{extent, finite, padded, tick, AXIS_LIMIT};
use super::chart::{Corner, Figure, Panel, Series, Style};
use super::legend::{draw_side_legend, legend_px, place_legend};
use super::theme::{
    CAPTION_FONT, LEGEND_FONT, LEGEND_INSIDE_MAX, LEGEND_MARGIN, LEGEND_SAMPLE, MARGIN, MARGIN_RIGHT, X_LABEL_AREA,
    Y_LABEL_AREA,
};

/// A plotters error as text (its error types differ by backend).
pub(super) fn err_s<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Write `fig` as OUT/NAME.png and OUT/NAME.svg.
pub(super) fn save(fig: &Figure, out: &Path) -> Result<[PathBuf; 2]> {
    let png = out.join(format!("{}.png", fig.name));
    let size = fig.size();
    {
        let root = BitMapBackend::new(&png, size).into_drawing_area();
        draw_figure(&root, fig).map_err(|e| anyhow!("{}: {e}", png.display()))?;
        root.present().map_err(|e| anyhow!("{}: {e}", png.display()))?;
    }
    let svg = out.join(format!("{}.svg", fig.name));
    {
        let root = SVGBackend::new(&svg, size).into_drawing_area();
        draw_figure(&root, fig).map_err(|e| anyhow!("{}: {e}", svg.display()))?;
        root.present().map_err(|e| anyhow!("{}: {e}", svg.display()))?;
    }
    Ok([png, svg])
}

fn draw_figure<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, fig: &Figure) -> Result<(), String> {
    root.fill(&WHITE).map_err(err_s)?;
    let k = fig.panels.len().max(1);
    let areas = root.split_evenly(if fig.stack { (k, 1) } else { (1, k) });
    for (area, p) in areas.iter().zip(&fig.panels) {
        draw_panel(area, p)?;
    }
    Ok(())
}

/// The panel's axis ranges: as set, else fitted to its data (y over the visible x only).
fn ranges(p: &Panel) -> ((f64, f64), (f64, f64)) {
    let pts = || p.series.iter().flat_map(|s| s.pts.iter().filter(|q| finite(q)));
    let (x0, x1) = match p.x_range {
        Some(r) => r,
        None if p.log_x => {
            let (lo, hi) = extent(pts().map(|q| q.0).filter(|&x| x > 0.0)).unwrap_or((1.0, 10.0));
            (lo / 1.3, (hi * 1.3).min(AXIS_LIMIT))
        }
        None => extent(pts().map(|q| q.0)).unwrap_or((0.0, 1.0)),
    };
    let (x0, x1) = padded((x0, x1), if x1 > x0 { 0.0 } else { 0.05 });
    let (y0, y1) = p.y_range.unwrap_or_else(|| {
        let ys = pts().filter(|q| q.0 >= x0 && q.0 <= x1).map(|q| q.1);
        let (lo, hi) = extent(ys).unwrap_or((0.0, 1.0));
        let (lo, hi) = if p.y_zero { (lo.min(0.0), hi.max(0.0)) } else { (lo, hi) };
        let (plo, phi) = padded((lo, hi), 0.05);
        (if p.y_zero && lo >= 0.0 { 0.0 } else { plo }, phi)
    });
    ((x0, x1), (y0, y1))
}

fn draw_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, p: &Panel) -> Result<(), String> {
    let ((x0, x1), (y0, y1)) = ranges(p);
    // A panel under another in a column may go without a title of its own.
    let body = if p.title.is_empty() {
        area.margin(8, 0, 0, 0)
    } else {
        area.margin(8, 0, 0, 0)
            .titled(&p.title, ("sans-serif", f64::from(CAPTION_FONT), FontStyle::Bold))
            .map_err(err_s)?
    };
    let legend = legend_px(p);
    let labels = p.series.iter().filter(|s| s.label.is_some()).count();
    let (chart_area, side) = match legend {
        Some((lw, _)) if labels > LEGEND_INSIDE_MAX => {
            let (w, _) = body.dim_in_pixel();
            let (a, b) = body.split_horizontally(w.saturating_sub(lw as u32 + 8));
            (a, Some(b))
        }
        _ => (body, None),
    };
    let (w, h) = chart_area.dim_in_pixel();
    let plot_px = (
        f64::from(w.saturating_sub(Y_LABEL_AREA + MARGIN + MARGIN_RIGHT).max(1)),
        f64::from(h.saturating_sub(X_LABEL_AREA + 2 * MARGIN).max(1)),
    );
    let (corner, y1) = if side.is_some() {
        (None, y1)
    } else {
        let (c, y1) = place_legend(p, (x0, x1), (y0, y1), plot_px);
        (Some(c), y1)
    };
    let mut b = ChartBuilder::on(&chart_area);
    b.margin(MARGIN)
        .margin_right(MARGIN_RIGHT)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA);
    if p.log_x {
        // Ticks at 1, 2, 5 × 10^k (plotters' own log axis labels the decades only), grid lines
        // at every 1…9 × 10^k.
        let (bold, light) = log_ticks(x0, x1);
        let x = (x0..x1).log_scale().with_key_points(bold).with_light_points(light);
        let chart = b.build_cartesian_2d(x, y0..y1).map_err(err_s)?;
        fill(chart, p, corner)?;
    } else {
        let chart = b.build_cartesian_2d(x0..x1, y0..y1).map_err(err_s)?;
        fill(chart, p, corner)?;
    }
    if let Some(side) = side {
        draw_side_legend(&side, p)?;
    }
    Ok(())
}

/// The chart of one panel: mesh, series, and the legend at `corner` (none: it is beside).
fn fill<'a, DB, X>(
    mut chart: ChartContext<'a, DB, Cartesian2d<X, RangedCoordf64>>,
    p: &Panel,
    corner: Option<Corner>,
) -> Result<(), String>
where
    DB: DrawingBackend + 'a,
    X: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    draw_mesh(&mut chart, p)?;
    let mut labelled = false;
    for s in &p.series {
        let anno = draw_series(&mut chart, s)?;
        if let Some(label) = &s.label {
            if corner.is_none() {
                continue;
            }
            labelled = true;
            legend_entry(anno.label(label.as_str()), s);
        }
    }
    if let (true, Some(corner)) = (labelled, corner) {
        chart
            .configure_series_labels()
            .position(corner.position())
            .margin(LEGEND_MARGIN as u32)
            .legend_area_size(LEGEND_SAMPLE as u32)
            .label_font(("sans-serif", LEGEND_FONT))
            .background_style(WHITE.mix(0.88))
            .border_style(RGBColor(190, 190, 190))
            .draw()
            .map_err(err_s)?;
    }
    Ok(())
}

/// Grid, axes, tick labels and axis descriptions.
fn draw_mesh<'a, DB, X>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<X, RangedCoordf64>>,
    p: &Panel,
) -> Result<(), String>
where
    DB: DrawingBackend + 'a,
    X: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let fmt = |v: &f64| tick(*v);
    let x_fmt = |v: &f64| {
        if p.x_names.is_empty() {
            return tick(*v);
        }
        let k = v.round();
        match p.x_names.get((k as usize).wrapping_sub(1)) {
            Some(name) if (v - k).abs() < 1e-9 && k >= 1.0 => name.clone(),
            _ => String::new(),
        }
    };
    chart
        .configure_mesh()
        .x_desc(p.x_desc.as_str())
        .y_desc(p.y_desc.as_str())
        .x_labels(10)
        .y_labels(8)
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&fmt)
        .label_style(("sans-serif", 16))
        .axis_desc_style(("sans-serif", 18))
        .bold_line_style(RGBColor(215, 215, 215))
        .light_line_style(RGBColor(240, 240, 240))
        .draw()
        .map_err(err_s)
}

/// Draw one series in its style (markers only where they fall inside the axes).
fn draw_series<'c, 'a, DB, X>(
    chart: &'c mut ChartContext<'a, DB, Cartesian2d<X, RangedCoordf64>>,
    s: &Series,
) -> Result<&'c mut SeriesAnno<'a, DB>, String>
where
    DB: DrawingBackend + 'a,
    X: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let (xr, yr) = (chart.x_range(), chart.y_range());
    let inside = |q: &(f64, f64)| finite(q) && xr.contains(&q.0) && q.1 >= yr.start && q.1 <= yr.end;
    let style = ShapeStyle::from(&s.color).stroke_width(s.width);
    let pts: Vec<(f64, f64)> = s.pts.iter().copied().filter(finite).collect();
    let marks: Vec<(f64, f64)> = pts.iter().copied().filter(inside).collect();
    let r = if marks.len() > 300 { 2 } else { 3 };
    match s.style {
        Style::Line => chart.draw_series(LineSeries::new(pts, style)),
        Style::Dashed => chart.draw_series(DashedLineSeries::new(pts, 9, 6, style)),
        Style::Markers => chart.draw_series(marks.into_iter().map(|q| Circle::new(q, r, style.filled()))),
        Style::LineMarkers => {
            chart
                .draw_series(LineSeries::new(pts, style.stroke_width(1)))
                .map_err(err_s)?;
            chart.draw_series(marks.into_iter().map(|q| Circle::new(q, r, style.filled())))
        }
        Style::Area => {
            chart.draw_series(AreaSeries::new(pts, 0.0, s.color.mix(0.75).filled()).border_style(style.stroke_width(1)))
        }
    }
    .map_err(err_s)
}

/// The legend's sample of a series: a short line, dashed line, marker or both.
fn legend_entry<'a, DB: DrawingBackend + 'a>(anno: &mut SeriesAnno<'a, DB>, s: &Series) {
    let style = ShapeStyle::from(&s.color).stroke_width(s.width);
    match s.style {
        Style::Line => {
            anno.legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 26, y)], style));
        }
        Style::Dashed => {
            anno.legend(move |(x, y)| DashedPathElement::new(vec![(x, y), (x + 26, y)], 7, 4, style));
        }
        Style::Markers => {
            anno.legend(move |(x, y)| Circle::new((x + 13, y), 3, style.filled()));
        }
        Style::LineMarkers => {
            anno.legend(move |(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (26, 0)], style.stroke_width(1))
                    + Circle::new((13, 0), 3, style.filled())
            });
        }
        Style::Area => {
            let fill = s.color.mix(0.75).filled();
            anno.legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 26, y + 6)], fill));
        }
    }
}

/// The tick values of a log axis over [x0, x1]: labelled ones at 1, 2 and 5 × 10^k, grid lines
/// at 1…9 × 10^k.
pub(super) fn log_ticks(x0: f64, x1: f64) -> (Vec<f64>, Vec<f64>) {
    let (mut bold, mut light) = (Vec::new(), Vec::new());
    if !(x0 > 0.0 && x1 > x0 && x1.is_finite()) {
        return (bold, light);
    }
    let (lo, hi) = (x0.log10().floor() as i32, x1.log10().ceil() as i32);
    for e in lo..=hi {
        let decade = 10f64.powi(e);
        for m in 1..=9 {
            let v = f64::from(m) * decade;
            if v < x0 || v > x1 {
                continue;
            }
            light.push(v);
            if matches!(m, 1 | 2 | 5) {
                bold.push(v);
            }
        }
    }
    (bold, light)
}

#[cfg(test)]
mod tests {
    use super::log_ticks;

    #[test]
    fn a_log_axis_is_labelled_at_1_2_5_per_decade() {
        let (bold, light) = log_ticks(30.0, 2500.0);
        assert_eq!(bold, [50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0]);
        assert_eq!(light.len(), 18, "{light:?}");
        assert_eq!(light.first(), Some(&30.0));
        assert_eq!(light.last(), Some(&2000.0));
    }
}
