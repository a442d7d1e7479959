//! `kairos plot DIR`: figures from the traces that `sim`, `sweep` and `demo` write with `--out`.
//!
//! Every figure is written twice, as `NAME.png` (plotters' bitmap backend) and `NAME.svg` (its
//! SVG backend). Text is drawn with DejaVu Sans embedded in the binary (the `dejavu` crate,
//! through plotters' `ab_glyph` feature): no system fonts or fontconfig are needed.
//!
//! What is plotted depends on what DIR holds (docs/traces.md lists the files):
//! - `samples.csv`, `trace.csv`, `report.json` (`sim --out`), with `periodic_*` beside them:
//!   `weights`, `states`, `control`, `samples`, `intervals` (the paper's Figs. 1–5 / 6–10);
//! - `delta_<δ>_*` (`sweep --out`): `sweep_tradeoff`, `sweep_samples`, `sweep_intervals`;
//! - `demo.json`, `latency_st.csv`, `latency_pe.csv` (`demo --out`): `latency`.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Once;

use anyhow::{anyhow, Context, Result};
use kairos_core::basis::Basis;
use plotters::coord::ranged1d::ValueFormatter;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use serde_json::Value;

use crate::user_msg;

/// Pixel size of every figure (PNG pixels; SVG user units).
const SIZE: (u32, u32) = (1000, 620);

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
const GREY: RGBColor = RGBColor(110, 110, 110);

fn color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// Register DejaVu Sans as plotters' "sans-serif" (once per process).
fn register_fonts() -> Result<()> {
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

// ---------------------------------------------------------------------------------------------
// Inputs

/// A CSV file of numbers with a header row.
struct Table {
    header: Vec<String>,
    rows: Vec<Vec<f64>>,
}

impl Table {
    fn read(path: &Path) -> Result<Table> {
        let text = fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let mut lines = text.lines();
        let header: Vec<String> = lines
            .next()
            .filter(|l| !l.trim().is_empty())
            .ok_or_else(|| user_msg(format!("plot: {}: empty file (no header)", path.display())))?
            .split(',')
            .map(|s| s.trim().to_string())
            .collect();
        let mut rows = Vec::new();
        for (i, line) in lines.enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let row: Vec<f64> = line
                .split(',')
                .map(|s| s.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|_| user_msg(format!("plot: {}: line {}: not a number", path.display(), i + 2)))?;
            if row.len() != header.len() {
                return Err(user_msg(format!(
                    "plot: {}: line {}: {} fields, the header has {}",
                    path.display(),
                    i + 2,
                    row.len(),
                    header.len()
                )));
            }
            rows.push(row);
        }
        Ok(Table { header, rows })
    }

    fn col(&self, name: &str) -> Option<Vec<f64>> {
        let j = self.header.iter().position(|h| h == name)?;
        Some(self.rows.iter().map(|r| r[j]).collect())
    }

    /// Columns `{prefix}1`, `{prefix}2`, … in order, as long as they exist.
    fn indexed(&self, prefix: &str) -> Vec<Vec<f64>> {
        (1..).map_while(|i| self.col(&format!("{prefix}{i}"))).collect()
    }

    fn need(&self, name: &str, file: &Path) -> Result<Vec<f64>> {
        self.col(name)
            .ok_or_else(|| user_msg(format!("plot: {}: no column {name}", file.display())))
    }
}

/// One single-process run: `[TAG_]trace.csv`, `[TAG_]samples.csv`, `[TAG_]report.json`.
struct Run {
    /// t_s of trace.csv (every 10 ms).
    trace_t: Vec<f64>,
    /// x1..xn of trace.csv.
    trace_x: Vec<Vec<f64>>,
    /// t_k of samples.csv.
    t: Vec<f64>,
    /// u1..um at t_k.
    u: Vec<Vec<f64>>,
    /// Δ_k planned at t_k.
    interval: Vec<f64>,
    /// w1..wl after the update at t_k.
    w: Vec<Vec<f64>>,
    report: Value,
}

impl Run {
    /// The run tagged `tag` in `dir` ("" for the plain file names), if its samples.csv exists.
    fn load(dir: &Path, tag: &str) -> Result<Option<Run>> {
        let name = |f: &str| {
            dir.join(if tag.is_empty() {
                f.to_string()
            } else {
                format!("{tag}_{f}")
            })
        };
        let samples_path = name("samples.csv");
        if !samples_path.is_file() {
            return Ok(None);
        }
        let samples = Table::read(&samples_path)?;
        let trace_path = name("trace.csv");
        let trace = if trace_path.is_file() {
            Table::read(&trace_path)?
        } else {
            Table {
                header: Vec::new(),
                rows: Vec::new(),
            }
        };
        let report_path = name("report.json");
        let report = match fs::read_to_string(&report_path) {
            Ok(s) => serde_json::from_str(&s)
                .map_err(|e| user_msg(format!("plot: {}: not JSON: {e}", report_path.display())))?,
            Err(_) => Value::Null,
        };
        Ok(Some(Run {
            trace_t: trace.col("t_s").unwrap_or_default(),
            trace_x: trace.indexed("x"),
            t: samples.need("t_s", &samples_path)?,
            u: samples.indexed("u"),
            interval: samples.need("interval_s", &samples_path)?,
            w: samples.indexed("w"),
            report,
        }))
    }

    fn t_end(&self) -> f64 {
        self.report["t_end_s"]
            .as_f64()
            .or_else(|| self.trace_t.last().copied())
            .or_else(|| self.t.last().copied())
            .unwrap_or(1.0)
    }

    fn label(&self) -> String {
        trigger_label(&self.report)
    }

    fn settling(&self) -> Option<f64> {
        self.report["settling_time_s"].as_f64()
    }
}

/// "self-triggered, δ = 0.7", "periodic, h = 0.05 s", … from a report's trigger keys.
fn trigger_label(r: &Value) -> String {
    let p = &r["trigger_params"];
    match r["trigger"].as_str() {
        Some("periodic") => p["period_s"]
            .as_f64()
            .map_or("periodic".into(), |h| format!("periodic, h = {h} s")),
        Some("paper") => p["delta"]
            .as_f64()
            .map_or("self-triggered (paper)".into(), |d| format!("self-triggered, δ = {d}")),
        Some("event") => "event-triggered".into(),
        Some("predictive") => "self-triggered (predictive)".into(),
        Some(other) => other.to_string(),
        None => "run".into(),
    }
}

/// Basis term names as printed: `x1^2` → `x1²`, `x1*x2` → `x1·x2`.
fn pretty_term(s: &str) -> String {
    s.replace("^2", "²").replace('*', "·")
}

/// The optimal weights of the linearisation at the origin (CARE: V*(x) ≈ xᵀPx in the run's
/// basis), when the report's plant is a preset kairos can load and its basis is known.
fn riccati_weights(report: &Value, l: usize) -> Option<Vec<f64>> {
    let plant = kairos_core::Plant::load(report["plant"].as_str()?).ok()?;
    let names: Vec<String> = serde_json::from_value(report["basis"].clone()).ok()?;
    let basis = [Basis::quadratic(plant.n), Basis::paper_crane()]
        .into_iter()
        .find(|b| b.n() == plant.n && b.names() == names)?;
    let (_, p) = kairos_core::train::lqr_gain(&plant)?;
    let w = basis.weights_of(&p);
    (w.len() == l).then_some(w)
}

// ---------------------------------------------------------------------------------------------
// A small chart model, drawn the same way on both backends

#[derive(Clone, Copy, PartialEq)]
enum Style {
    Line,
    Dashed,
    Markers,
    LineMarkers,
}

struct Series {
    label: Option<String>,
    pts: Vec<(f64, f64)>,
    color: RGBColor,
    style: Style,
    width: u32,
}

impl Series {
    fn new(label: impl Into<String>, pts: Vec<(f64, f64)>, color: RGBColor, style: Style) -> Series {
        let label = label.into();
        Series {
            label: (!label.is_empty()).then_some(label),
            pts,
            color,
            style,
            width: 2,
        }
    }
    fn width(mut self, w: u32) -> Series {
        self.width = w;
        self
    }
}

/// Where a panel's legend sits: the preferred corner if no data is under it, else the first
/// free corner, else the preferred upper corner with head room added above the data.
#[derive(Clone, Copy, PartialEq)]
enum Corner {
    UpperLeft,
    UpperRight,
    LowerLeft,
    LowerRight,
}

impl Corner {
    fn position(self) -> SeriesLabelPosition {
        match self {
            Corner::UpperLeft => SeriesLabelPosition::UpperLeft,
            Corner::UpperRight => SeriesLabelPosition::UpperRight,
            Corner::LowerLeft => SeriesLabelPosition::LowerLeft,
            Corner::LowerRight => SeriesLabelPosition::LowerRight,
        }
    }
}

/// Legend text size and layout (plotters' series-label box: margin, sample line, text).
const LEGEND_FONT: u32 = 15;
const LEGEND_MARGIN: i32 = 10;
const LEGEND_SAMPLE: i32 = 34;
/// Chart layout, in pixels.
const MARGIN: u32 = 14;
/// Room on the right for the last x tick label.
const MARGIN_RIGHT: u32 = 34;
const X_LABEL_AREA: u32 = 54;
const Y_LABEL_AREA: u32 = 78;
const CAPTION_FONT: u32 = 22;
/// More legend entries than this go beside the chart, not over it.
const LEGEND_INSIDE_MAX: usize = 6;

struct Panel {
    title: String,
    x_desc: String,
    y_desc: String,
    log_x: bool,
    x_range: Option<(f64, f64)>,
    y_range: Option<(f64, f64)>,
    /// Force 0 into the y range.
    y_zero: bool,
    legend: Corner,
    series: Vec<Series>,
}

impl Panel {
    fn new(title: impl Into<String>, x_desc: &str, y_desc: &str) -> Panel {
        Panel {
            title: title.into(),
            x_desc: x_desc.into(),
            y_desc: y_desc.into(),
            log_x: false,
            x_range: None,
            y_range: None,
            y_zero: false,
            legend: Corner::UpperRight,
            series: Vec::new(),
        }
    }
}

struct Figure {
    name: String,
    panels: Vec<Panel>,
}

/// Tick labels: short, no float noise (0.30000000000000004 → 0.3).
fn tick(v: f64) -> String {
    let a = v.abs();
    if a < 1e-12 {
        return "0".into();
    }
    if !(1e-3..1e5).contains(&a) {
        return format!("{v:.1e}");
    }
    let s = format!("{v:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.to_string()
    }
}

/// The smallest of 1, 2, 5 × 10^k that is ≥ v.
fn nice_ceil(v: f64) -> f64 {
    if v <= 0.0 || !v.is_finite() {
        return 1.0;
    }
    let e = 10f64.powf(v.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * e)
        .find(|&c| c >= v * (1.0 - 1e-12))
        .unwrap_or(10.0 * e)
}

fn finite(p: &(f64, f64)) -> bool {
    p.0.is_finite() && p.1.is_finite()
}

fn extent(vals: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    vals.filter(|v| v.is_finite()).fold(None, |acc, v| match acc {
        None => Some((v, v)),
        Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
    })
}

fn padded((lo, hi): (f64, f64), frac: f64) -> (f64, f64) {
    if hi - lo < 1e-12 * (1.0 + lo.abs().max(hi.abs())) {
        let d = (lo.abs() * 0.1).max(1e-3);
        return (lo - d, hi + d);
    }
    let d = (hi - lo) * frac;
    (lo - d, hi + d)
}

fn err_s<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

fn draw_figure<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, fig: &Figure) -> Result<(), String> {
    root.fill(&WHITE).map_err(err_s)?;
    let areas = root.split_evenly((1, fig.panels.len().max(1)));
    for (area, p) in areas.iter().zip(&fig.panels) {
        draw_panel(area, p)?;
    }
    Ok(())
}

fn draw_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, p: &Panel) -> Result<(), String> {
    let pts = || p.series.iter().flat_map(|s| s.pts.iter().filter(|q| finite(q)));
    let (x0, x1) = match p.x_range {
        Some(r) => r,
        None if p.log_x => {
            let (lo, hi) = extent(pts().map(|q| q.0).filter(|&x| x > 0.0)).unwrap_or((1.0, 10.0));
            (lo / 1.3, hi * 1.3)
        }
        None => extent(pts().map(|q| q.0)).unwrap_or((0.0, 1.0)),
    };
    let (x0, x1) = if x1 > x0 { (x0, x1) } else { padded((x0, x1), 0.05) };
    let (y0, y1) = p.y_range.unwrap_or_else(|| {
        let ys = pts().filter(|q| q.0 >= x0 && q.0 <= x1).map(|q| q.1);
        let (lo, hi) = extent(ys).unwrap_or((0.0, 1.0));
        let (lo, hi) = if p.y_zero { (lo.min(0.0), hi.max(0.0)) } else { (lo, hi) };
        let (plo, phi) = padded((lo, hi), 0.05);
        (if p.y_zero && lo >= 0.0 { 0.0 } else { plo }, phi)
    });
    let body = area
        .margin(8, 0, 0, 0)
        .titled(&p.title, ("sans-serif", f64::from(CAPTION_FONT), FontStyle::Bold))
        .map_err(err_s)?;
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
        let chart = b.build_cartesian_2d((x0..x1).log_scale(), y0..y1).map_err(err_s)?;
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

/// A legend beside the chart, top-aligned with the plot: one row per labelled series.
fn draw_side_legend<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, p: &Panel) -> Result<(), String> {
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
fn legend_px(p: &Panel) -> Option<(f64, f64)> {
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
fn place_legend(p: &Panel, (x0, x1): (f64, f64), (y0, y1): (f64, f64), (pw, ph): (f64, f64)) -> (Corner, f64) {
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

fn fill<'a, DB, X>(
    mut chart: ChartContext<'a, DB, Cartesian2d<X, RangedCoordf64>>,
    p: &Panel,
    corner: Option<Corner>,
) -> Result<(), String>
where
    DB: DrawingBackend + 'a,
    X: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let fmt = |v: &f64| tick(*v);
    chart
        .configure_mesh()
        .x_desc(p.x_desc.as_str())
        .y_desc(p.y_desc.as_str())
        .x_labels(10)
        .y_labels(8)
        .x_label_formatter(&fmt)
        .y_label_formatter(&fmt)
        .label_style(("sans-serif", 16))
        .axis_desc_style(("sans-serif", 18))
        .bold_line_style(RGBColor(215, 215, 215))
        .light_line_style(RGBColor(240, 240, 240))
        .draw()
        .map_err(err_s)?;
    let (xr, yr) = (chart.x_range(), chart.y_range());
    let inside = |q: &(f64, f64)| finite(q) && xr.contains(&q.0) && q.1 >= yr.start && q.1 <= yr.end;
    let mut labelled = false;
    for s in &p.series {
        let style = ShapeStyle::from(&s.color).stroke_width(s.width);
        let pts: Vec<(f64, f64)> = s.pts.iter().copied().filter(finite).collect();
        let marks: Vec<(f64, f64)> = pts.iter().copied().filter(inside).collect();
        let r = if marks.len() > 300 { 2 } else { 3 };
        let anno = match s.style {
            Style::Line => chart.draw_series(LineSeries::new(pts, style)),
            Style::Dashed => chart.draw_series(DashedLineSeries::new(pts, 9, 6, style)),
            Style::Markers => chart.draw_series(marks.into_iter().map(|q| Circle::new(q, r, style.filled()))),
            Style::LineMarkers => {
                chart
                    .draw_series(LineSeries::new(pts, style.stroke_width(1)))
                    .map_err(err_s)?;
                chart.draw_series(marks.into_iter().map(|q| Circle::new(q, r, style.filled())))
            }
        }
        .map_err(err_s)?;
        if let Some(label) = &s.label {
            if corner.is_none() {
                continue;
            }
            labelled = true;
            let anno = anno.label(label.as_str());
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
            }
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

/// Write `fig` as OUT/NAME.png and OUT/NAME.svg.
fn save(fig: &Figure, out: &Path) -> Result<[PathBuf; 2]> {
    let png = out.join(format!("{}.png", fig.name));
    {
        let root = BitMapBackend::new(&png, SIZE).into_drawing_area();
        draw_figure(&root, fig).map_err(|e| anyhow!("{}: {e}", png.display()))?;
        root.present().map_err(|e| anyhow!("{}: {e}", png.display()))?;
    }
    let svg = out.join(format!("{}.svg", fig.name));
    {
        let root = SVGBackend::new(&svg, SIZE).into_drawing_area();
        draw_figure(&root, fig).map_err(|e| anyhow!("{}: {e}", svg.display()))?;
        root.present().map_err(|e| anyhow!("{}: {e}", svg.display()))?;
    }
    Ok([png, svg])
}

// ---------------------------------------------------------------------------------------------
// Series helpers

/// A zero-order hold: value v_k from t_k to t_{k+1}, the last one to `t_end`.
fn step(t: &[f64], v: &[f64], t_end: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(2 * t.len() + 1);
    for k in 0..t.len().min(v.len()) {
        let t_next = t.get(k + 1).copied().unwrap_or(t_end.max(t[k]));
        out.push((t[k], v[k]));
        out.push((t_next, v[k]));
    }
    out
}

/// Points with x ≤ `x_max`, the last segment cut at `x_max`.
fn clip_x(pts: Vec<(f64, f64)>, x_max: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(pts.len());
    for (i, &(x, y)) in pts.iter().enumerate() {
        if x <= x_max {
            out.push((x, y));
            continue;
        }
        if i > 0 {
            let (xa, ya) = pts[i - 1];
            if xa < x_max {
                out.push((x_max, ya + (y - ya) * (x_max - xa) / (x - xa)));
            }
        }
        break;
    }
    out
}

fn zip(t: &[f64], v: &[f64]) -> Vec<(f64, f64)> {
    t.iter().copied().zip(v.iter().copied()).collect()
}

/// The cumulative sample count, a step from 1 at t_0 to N at the run's end.
fn cumulative(t: &[f64], t_end: f64) -> Vec<(f64, f64)> {
    let n: Vec<f64> = (1..=t.len()).map(|k| k as f64).collect();
    let mut pts = vec![(0.0, 0.0)];
    pts.extend(step(t, &n, t_end));
    pts
}

// ---------------------------------------------------------------------------------------------
// The figures

/// Figures of one `sim --out` run, with its periodic baseline where there is one.
fn sim_figures(run: &Run, base: Option<&Run>, t_max: Option<f64>) -> Vec<Figure> {
    let t_end = run.t_end();
    let name = run.label();
    let mut figs = Vec::new();
    let plant = run.report["plant"].as_str().unwrap_or("plant").to_string();
    let runs: Vec<(&Run, bool)> = std::iter::once((run, false)).chain(base.map(|b| (b, true))).collect();
    // Transient window of the weight, state and control figures: about 1.5 × the slower
    // settling time (learning stops once x ≈ 0: the weights hold their last value).
    let t_view = t_max.unwrap_or_else(|| {
        let settle = runs.iter().map(|(r, _)| r.settling()).collect::<Option<Vec<f64>>>();
        match settle.and_then(|s| extent(s.into_iter())) {
            Some((_, hi)) if hi > 0.0 => nice_ceil(1.5 * hi).min(t_end),
            _ => t_end,
        }
    });
    let window = if t_view < t_end {
        format!(", first {} s of {} s", tick(t_view), tick(t_end))
    } else {
        String::new()
    };

    // Fig. 1 / 6: critic weights, with the CARE weights dashed.
    let mut p = Panel::new(
        format!("Critic weights Ŵ(t) — {plant}, {name}{window}"),
        "time t (s)",
        "weight Ŵᵢ (dimensionless)",
    );
    let names: Vec<String> = serde_json::from_value(run.report["basis"].clone()).unwrap_or_default();
    let riccati = riccati_weights(&run.report, run.w.len());
    for (j, w) in run.w.iter().enumerate() {
        let term = names.get(j).map_or(String::new(), |s| format!(" ({})", pretty_term(s)));
        let last = w.last().map_or(String::new(), |v| format!(": {v:.3}"));
        let care = riccati
            .as_ref()
            .map_or(String::new(), |r| format!(", CARE {:.3}", r[j]));
        let pts = clip_x(step(&run.t, w, t_end), t_view);
        p.series.push(Series::new(
            format!("Ŵ{}{term}{last}{care}", j + 1),
            pts,
            color(j),
            Style::Line,
        ));
    }
    // The y axis spans the learned weights, and the CARE weights that lie near them (the others
    // are only in the legend, which gives every value).
    let learned = extent(p.series.iter().flat_map(|s| s.pts.iter().map(|q| q.1))).unwrap_or((-1.0, 1.0));
    let span = (learned.1 - learned.0).max(0.1);
    let near = |v: f64| v >= learned.0 - 1.5 * span && v <= learned.1 + 1.5 * span;
    if let Some(wr) = &riccati {
        for (j, &v) in wr.iter().enumerate() {
            if near(v) {
                p.series
                    .push(Series::new("", vec![(0.0, v), (t_view, v)], color(j), Style::Dashed).width(1));
            }
        }
        let off = wr.iter().filter(|&&v| !near(v)).count();
        let note = if off > 0 {
            format!(" ({off} off the axis)")
        } else {
            String::new()
        };
        p.series.push(
            Series::new(
                format!("dashed: CARE of the linearisation{note}"),
                Vec::new(),
                GREY,
                Style::Dashed,
            )
            .width(1),
        );
    }
    p.x_range = Some((0.0, t_view));
    figs.push(Figure {
        name: "weights".into(),
        panels: vec![p],
    });

    // Fig. 2 / 7: states, self-triggered solid, periodic dashed.
    let mut p = Panel::new(
        format!("States x(t) — {plant}{window}"),
        "time t (s)",
        "state xᵢ (plant units)",
    );
    for (r, is_base) in &runs {
        for (i, x) in r.trace_x.iter().enumerate() {
            let style = if *is_base { Style::Dashed } else { Style::Line };
            let pts = clip_x(zip(&r.trace_t, x), t_view);
            p.series.push(Series::new("", pts, color(i), style));
        }
    }
    // Legend: a colour per state, a line style per run.
    for i in 0..run.trace_x.len() {
        p.series
            .push(Series::new(format!("x{}", i + 1), Vec::new(), color(i), Style::Line));
    }
    for (r, is_base) in &runs {
        let style = if *is_base { Style::Dashed } else { Style::Line };
        p.series.push(Series::new(
            format!("{}: {}", if *is_base { "dashed" } else { "solid" }, r.label()),
            Vec::new(),
            GREY,
            style,
        ));
    }
    p.x_range = Some((0.0, t_view));
    figs.push(Figure {
        name: "states".into(),
        panels: vec![p],
    });

    // Fig. 3 / 8: control, held between samples.
    let m = run.u.len();
    let mut p = Panel::new(
        format!("Control input u(t), held between samples — {plant}{window}"),
        "time t (s)",
        "control uⱼ (plant units)",
    );
    for (ri, (r, is_base)) in runs.iter().enumerate() {
        for (j, u) in r.u.iter().enumerate() {
            let pts = clip_x(step(&r.t, u, r.t_end()), t_view);
            let label = if m == 1 {
                r.label()
            } else {
                format!("u{} {}", j + 1, r.label())
            };
            // One input: a colour per run; several: a colour per input, the baseline dashed.
            let (c, style) = if m == 1 {
                (color(ri), Style::Line)
            } else {
                (color(j), if *is_base { Style::Dashed } else { Style::Line })
            };
            p.series
                .push(Series::new(label, pts, c, style).width(if *is_base { 1 } else { 2 }));
        }
    }
    p.x_range = Some((0.0, t_view));
    figs.push(Figure {
        name: "control".into(),
        panels: vec![p],
    });

    // Fig. 4 / 9: cumulative samples.
    let mut p = Panel::new(format!("Samples taken — {plant}"), "time t (s)", "cumulative samples k");
    for (ri, (r, _)) in runs.iter().enumerate() {
        let label = format!("{} — {} samples", r.label(), r.t.len());
        p.series
            .push(Series::new(label, cumulative(&r.t, r.t_end()), color(ri), Style::Line));
    }
    p.x_range = Some((0.0, t_end));
    p.y_zero = true;
    p.legend = Corner::UpperLeft;
    figs.push(Figure {
        name: "samples".into(),
        panels: vec![p],
    });

    // Fig. 5 / 10: inter-execution times Δ_k.
    let mut p = Panel::new(
        format!("Inter-execution times Δₖ = tₖ₊₁ − tₖ — {plant}"),
        "sampling instant tₖ (s)",
        "interval Δₖ (s)",
    );
    for (ri, (r, is_base)) in runs.iter().enumerate() {
        let style = if *is_base { Style::Line } else { Style::LineMarkers };
        p.series
            .push(Series::new(r.label(), zip(&r.t, &r.interval), color(ri), style));
    }
    if run.report["trigger"] == "paper" {
        if let (Some(lo), Some(hi)) = (run.report["band_min_s"].as_f64(), run.report["band_max_s"].as_f64()) {
            p.series.push(
                Series::new(
                    format!("eq. 35 band [{}, {}] s", tick(lo), tick(hi)),
                    vec![(0.0, lo), (t_end, lo)],
                    GREY,
                    Style::Dashed,
                )
                .width(1),
            );
            p.series
                .push(Series::new("", vec![(0.0, hi), (t_end, hi)], GREY, Style::Dashed).width(1));
        }
    }
    p.x_range = Some((0.0, t_end));
    p.y_zero = true;
    figs.push(Figure {
        name: "intervals".into(),
        panels: vec![p],
    });
    figs
}

/// The paper's Table I (pendulum): δ and samples.
fn paper_samples() -> Vec<(f64, f64)> {
    crate::TABLE_I.iter().map(|r| (r.0, r.1 as f64)).collect()
}

/// Figures of a `sweep --out` directory: runs sorted by δ.
fn sweep_figures(rows: &[(f64, Run)]) -> Vec<Figure> {
    let first = &rows[0].1.report;
    let plant = first["plant"].as_str().unwrap_or("plant").to_string();
    let mut figs = Vec::new();

    let samples: Vec<(f64, f64)> = rows
        .iter()
        .map(|(d, r)| (*d, r.report["samples"].as_f64().unwrap_or(r.t.len() as f64)))
        .collect();
    let cost: Vec<(f64, f64)> = rows
        .iter()
        .filter_map(|(d, r)| Some((*d, r.report["cost"].as_f64()?)))
        .collect();
    let mut left = Panel::new(
        format!("Samples against δ — {plant}"),
        "δ of eq. 35 (dimensionless)",
        "samples in the run",
    );
    left.series
        .push(Series::new("kairos", samples, color(0), Style::LineMarkers).width(2));
    if plant == "pendulum" {
        left.series
            .push(Series::new("paper, Table I", paper_samples(), color(3), Style::Markers));
    }
    let t_end = rows[0].1.t_end();
    if let Some(h) = first["trigger_params"]["period_s"].as_f64() {
        let n = (t_end / h).round();
        left.series.push(
            Series::new(
                format!("periodic h = {} s ({n})", tick(h)),
                vec![(0.0, n), (1.0, n)],
                GREY,
                Style::Dashed,
            )
            .width(1),
        );
        // Periodic is 10× the self-triggered counts: a log y axis would help, but keep it linear
        // and let the dashed line sit above the curves.
    }
    left.x_range = Some((0.0, 1.05));
    left.y_zero = true;
    let mut right = Panel::new(
        "Cost against δ",
        "δ of eq. 35 (dimensionless)",
        "cost J = ∫ (xᵀQx + uᵀRu) dt",
    );
    right
        .series
        .push(Series::new("kairos", cost, color(1), Style::LineMarkers).width(2));
    right.x_range = Some((0.0, 1.05));
    right.legend = Corner::UpperLeft;
    figs.push(Figure {
        name: "sweep_tradeoff".into(),
        panels: vec![left, right],
    });

    let mut p = Panel::new(
        format!("Samples taken, per δ — {plant}"),
        "time t (s)",
        "cumulative samples k",
    );
    for (i, (d, r)) in rows.iter().enumerate() {
        p.series.push(Series::new(
            format!("δ = {d} — {} samples", r.t.len()),
            cumulative(&r.t, r.t_end()),
            color(i),
            Style::Line,
        ));
    }
    p.x_range = Some((0.0, t_end));
    p.y_zero = true;
    p.legend = Corner::UpperLeft;
    figs.push(Figure {
        name: "sweep_samples".into(),
        panels: vec![p],
    });

    let mut p = Panel::new(
        format!("Inter-execution times Δₖ, per δ — {plant}"),
        "sampling instant tₖ (s)",
        "interval Δₖ (s)",
    );
    for (i, (d, r)) in rows.iter().enumerate() {
        p.series.push(Series::new(
            format!("δ = {d}"),
            zip(&r.t, &r.interval),
            color(i),
            Style::LineMarkers,
        ));
    }
    p.x_range = Some((0.0, t_end));
    p.y_zero = true;
    figs.push(Figure {
        name: "sweep_intervals".into(),
        panels: vec![p],
    });
    figs
}

/// Log-spaced histogram (10 bins per decade) of `latency_ns,count` buckets, as stairs in µs
/// and percent of the run's samples.
fn log_hist(buckets: &[(f64, f64)], lo_decade: f64, hi_decade: f64) -> Vec<(f64, f64)> {
    const PER_DECADE: f64 = 10.0;
    let total: f64 = buckets.iter().map(|b| b.1).sum();
    if total <= 0.0 {
        return Vec::new();
    }
    let nbins = ((hi_decade - lo_decade) * PER_DECADE).round().max(1.0) as usize;
    let mut counts = vec![0.0; nbins];
    for &(ns, c) in buckets {
        let us = ns / 1000.0;
        if us > 0.0 {
            let k = ((us.log10() - lo_decade) * PER_DECADE).floor();
            counts[(k.max(0.0) as usize).min(nbins - 1)] += c;
        }
    }
    let edge = |k: usize| 10f64.powf(lo_decade + k as f64 / PER_DECADE);
    let mut pts = vec![(edge(0), 0.0)];
    for (k, c) in counts.iter().enumerate() {
        let pct = 100.0 * c / total;
        pts.push((edge(k), pct));
        pts.push((edge(k + 1), pct));
    }
    pts.push((edge(nbins), 0.0));
    pts
}

/// The latency histograms of a `demo --out` directory.
fn demo_figures(dir: &Path, demo: &Value) -> Result<Vec<Figure>> {
    let mut runs = Vec::new();
    for (file, key) in [("latency_st.csv", "run"), ("latency_pe.csv", "baseline")] {
        let path = dir.join(file);
        if !path.is_file() {
            continue;
        }
        let t = Table::read(&path)?;
        let b: Vec<(f64, f64)> = zip(&t.need("latency_ns", &path)?, &t.need("count", &path)?);
        runs.push((b, &demo[key]));
    }
    let us = runs
        .iter()
        .flat_map(|(b, _)| b.iter().filter(|q| q.1 > 0.0 && q.0 > 0.0).map(|q| q.0 / 1000.0));
    let Some((lo, hi)) = extent(us) else {
        return Ok(Vec::new());
    };
    let (lo_d, hi_d) = (
        lo.log10().floor(),
        (hi.log10() + 1e-9).ceil().max(lo.log10().floor() + 1.0),
    );
    let plant = demo["run"]["plant"].as_str().unwrap_or("plant");
    let mut p = Panel::new(
        format!("Loop latency, sensor publish → actuator apply — {plant}"),
        "latency (µs, log scale)",
        "share of samples per bin (%)",
    );
    for (i, (b, v)) in runs.iter().enumerate() {
        let l = &v["latency_us"];
        let q = |k: &str| l[k].as_f64().map_or("-".to_string(), |x| format!("{x:.0}"));
        let label = format!(
            "{} — n = {}, p50 {} µs, p99 {} µs",
            trigger_label(v),
            l["count"].as_u64().map_or("?".into(), |n| n.to_string()),
            q("p50"),
            q("p99")
        );
        p.series
            .push(Series::new(label, log_hist(b, lo_d, hi_d), color(i), Style::Line));
    }
    p.log_x = true;
    p.x_range = Some((lo / 1.5, hi * 1.5));
    p.y_zero = true;
    Ok(vec![Figure {
        name: "latency".into(),
        panels: vec![p],
    }])
}

// ---------------------------------------------------------------------------------------------
// The command

/// `delta_<δ>_report.json` files in `dir`, as (δ, tag), sorted by δ.
fn sweep_tags(dir: &Path) -> Result<Vec<(f64, String)>> {
    let mut tags = Vec::new();
    for e in fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))? {
        let name = e?.file_name().to_string_lossy().to_string();
        if let Some(d) = name.strip_prefix("delta_").and_then(|s| s.strip_suffix("_report.json")) {
            if let Ok(v) = d.parse::<f64>() {
                tags.push((v, format!("delta_{d}")));
            }
        }
    }
    tags.sort_by(|a, b| a.0.total_cmp(&b.0));
    Ok(tags)
}

/// `kairos plot DIR [--to OUT] [--t-max S]`.
pub fn cmd_plot(dir: &Path, to: Option<&Path>, t_max: Option<f64>, json: bool) -> Result<ExitCode> {
    if !dir.is_dir() {
        return Err(user_msg(format!("plot: no such directory: {}", dir.display())));
    }
    if let Some(t) = t_max {
        if !(t.is_finite() && t > 0.0) {
            return Err(user_msg(format!(
                "plot: --t-max must be a positive number of seconds, got {t}"
            )));
        }
    }
    let mut figs = Vec::new();
    if let Some(run) = Run::load(dir, "")? {
        let base = Run::load(dir, "periodic")?;
        figs.extend(sim_figures(&run, base.as_ref(), t_max));
    }
    let mut rows = Vec::new();
    for (d, tag) in sweep_tags(dir)? {
        if let Some(r) = Run::load(dir, &tag)? {
            rows.push((d, r));
        }
    }
    if !rows.is_empty() {
        figs.extend(sweep_figures(&rows));
    }
    let demo_path = dir.join("demo.json");
    if demo_path.is_file() {
        let text = fs::read_to_string(&demo_path)?;
        let demo: Value = serde_json::from_str(&text)
            .map_err(|e| user_msg(format!("plot: {}: not JSON: {e}", demo_path.display())))?;
        figs.extend(demo_figures(dir, &demo)?);
    }
    if figs.is_empty() {
        return Err(user_msg(format!(
            "plot: nothing to plot in {}: expected the files of `sim --out` (samples.csv), `sweep --out` (delta_*_report.json) or `demo --out` (demo.json)",
            dir.display()
        )));
    }
    let out = to.unwrap_or(dir);
    fs::create_dir_all(out).with_context(|| format!("--to: cannot create {}", out.display()))?;
    register_fonts()?;
    let mut written = Vec::new();
    for f in &figs {
        written.extend(save(f, out)?);
    }
    if json {
        let files: Vec<String> = written.iter().map(|p| p.display().to_string()).collect();
        let names: Vec<&str> = figs.iter().map(|f| f.name.as_str()).collect();
        println!(
            "{}",
            serde_json::json!({"dir": out.display().to_string(), "figures": names, "files": files})
        );
    } else {
        let names: Vec<&str> = figs.iter().map(|f| f.name.as_str()).collect();
        println!(
            "kairos plot: {} figures (PNG + SVG) in {}: {}",
            figs.len(),
            out.display(),
            names.join(", ")
        );
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_labels_have_no_float_noise() {
        assert_eq!(tick(0.1 + 0.2), "0.3");
        assert_eq!(tick(-0.0), "0");
        assert_eq!(tick(50.0), "50");
        assert_eq!(tick(2.5e-5), "2.5e-5");
    }

    #[test]
    fn step_holds_each_value_until_the_next_sample() {
        let s = step(&[0.0, 0.4, 0.9], &[1.0, 2.0, 3.0], 1.0);
        assert_eq!(
            s,
            vec![(0.0, 1.0), (0.4, 1.0), (0.4, 2.0), (0.9, 2.0), (0.9, 3.0), (1.0, 3.0)]
        );
        assert_eq!(clip_x(s, 0.6), vec![(0.0, 1.0), (0.4, 1.0), (0.4, 2.0), (0.6, 2.0)]);
    }

    #[test]
    fn log_histogram_sums_to_100_percent() {
        let h = log_hist(&[(50_000.0, 3.0), (120_000.0, 1.0)], 1.0, 3.0);
        let bins: f64 = h.windows(2).filter(|w| w[0].1 == w[1].1).map(|w| w[0].1).sum();
        assert!((bins - 100.0).abs() < 1e-9, "{bins}");
    }

    #[test]
    fn nice_ceil_picks_1_2_5() {
        assert_eq!(nice_ceil(6.3), 10.0);
        assert_eq!(nice_ceil(14.0), 20.0);
        assert_eq!(nice_ceil(0.3), 0.5);
    }
}
