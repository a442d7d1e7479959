//! The figures of one `sim --out` run against its periodic baseline: the paper's Figs. 1–5
//! (pendulum) and 6–10 (crane) — weights, states, control, samples, intervals.

use kairos_core::basis::Basis;
use serde_json::Value;

use super::axes::{extent, nice_ceil, tick};
use super::chart::{Corner, Figure, Panel, Series, Style};
use super::input::Run;
use super::series::{clip_x, cumulative, step, zip};
use super::theme::{color, GREY};

/// What the five figures of a run share.
struct View<'a> {
    /// The run.
    run: &'a Run,
    /// The run, then its periodic baseline (flagged `true`) if there is one.
    runs: Vec<(&'a Run, bool)>,
    /// The report's plant name.
    plant: String,
    /// End of the run, s.
    t_end: f64,
    /// End of the time axis of the weight, state and control figures, s.
    t_view: f64,
    /// ", first 10 s of 50 s" in their titles when `t_view` cuts the run short.
    window: String,
}

impl<'a> View<'a> {
    fn new(run: &'a Run, base: Option<&'a Run>, t_max: Option<f64>) -> View<'a> {
        let t_end = run.t_end();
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
        View {
            run,
            runs,
            plant,
            t_end,
            t_view,
            window,
        }
    }
}

/// Figures of one `sim --out` run, with its periodic baseline where there is one.
pub(super) fn sim_figures(run: &Run, base: Option<&Run>, t_max: Option<f64>) -> Vec<Figure> {
    let v = View::new(run, base, t_max);
    vec![weights(&v), states(&v), control(&v), samples(&v), intervals(&v)]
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

/// Fig. 1 / 6: critic weights, with the CARE weights dashed.
fn weights(v: &View) -> Figure {
    let run = v.run;
    let mut p = Panel::new(
        format!("Critic weights Ŵ(t) — {}, {}{}", v.plant, run.label(), v.window),
        "time t (s)",
        "weight Ŵᵢ (dimensionless)",
    );
    let names: Vec<String> = serde_json::from_value(run.report["basis"].clone()).unwrap_or_default();
    let riccati = riccati_weights(&run.report, run.w.len());
    for (j, w) in run.w.iter().enumerate() {
        let term = names.get(j).map_or(String::new(), |s| format!(" ({})", pretty_term(s)));
        let last = w.last().map_or(String::new(), |x| format!(": {x:.3}"));
        let care = riccati
            .as_ref()
            .map_or(String::new(), |r| format!(", CARE {:.3}", r[j]));
        let pts = clip_x(step(&run.t, w, v.t_end), v.t_view);
        p.series.push(Series::new(
            format!("Ŵ{}{term}{last}{care}", j + 1),
            pts,
            color(j),
            Style::Line,
        ));
    }
    if let Some(wr) = &riccati {
        care_lines(&mut p, wr, v.t_view);
    }
    p.x_range = Some((0.0, v.t_view));
    Figure::single("weights", p)
}

/// The CARE weights `wr` as dashed lines to `t_view`: those near the learned weights, so the
/// y axis spans the learned weights (the others are only in the legend, which gives every
/// value), with a legend entry saying how many are off the axis.
fn care_lines(p: &mut Panel, wr: &[f64], t_view: f64) {
    let learned = extent(p.series.iter().flat_map(|s| s.pts.iter().map(|q| q.1))).unwrap_or((-1.0, 1.0));
    let span = (learned.1 - learned.0).max(0.1);
    let near = |v: f64| v >= learned.0 - 1.5 * span && v <= learned.1 + 1.5 * span;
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

/// Fig. 2 / 7: states, self-triggered solid, periodic dashed.
fn states(v: &View) -> Figure {
    let mut p = Panel::new(
        format!("States x(t) — {}{}", v.plant, v.window),
        "time t (s)",
        "state xᵢ (plant units)",
    );
    for (r, is_base) in &v.runs {
        for (i, x) in r.trace_x.iter().enumerate() {
            let style = if *is_base { Style::Dashed } else { Style::Line };
            let pts = clip_x(zip(&r.trace_t, x), v.t_view);
            p.series.push(Series::new("", pts, color(i), style));
        }
    }
    // Legend: a colour per state, a line style per run.
    for i in 0..v.run.trace_x.len() {
        p.series
            .push(Series::new(format!("x{}", i + 1), Vec::new(), color(i), Style::Line));
    }
    for (r, is_base) in &v.runs {
        let style = if *is_base { Style::Dashed } else { Style::Line };
        p.series.push(Series::new(
            format!("{}: {}", if *is_base { "dashed" } else { "solid" }, r.label()),
            Vec::new(),
            GREY,
            style,
        ));
    }
    p.x_range = Some((0.0, v.t_view));
    Figure::single("states", p)
}

/// Fig. 3 / 8: control, held between samples.
fn control(v: &View) -> Figure {
    let m = v.run.u.len();
    let mut p = Panel::new(
        format!("Control input u(t), held between samples — {}{}", v.plant, v.window),
        "time t (s)",
        "control uⱼ (plant units)",
    );
    for (ri, (r, is_base)) in v.runs.iter().enumerate() {
        for (j, u) in r.u.iter().enumerate() {
            let pts = clip_x(step(&r.t, u, r.t_end()), v.t_view);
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
    p.x_range = Some((0.0, v.t_view));
    Figure::single("control", p)
}

/// Fig. 4 / 9: cumulative samples.
fn samples(v: &View) -> Figure {
    let mut p = Panel::new(
        format!("Samples taken — {}", v.plant),
        "time t (s)",
        "cumulative samples k",
    );
    for (ri, (r, _)) in v.runs.iter().enumerate() {
        let label = format!("{} — {} samples", r.label(), r.t.len());
        p.series
            .push(Series::new(label, cumulative(&r.t, r.t_end()), color(ri), Style::Line));
    }
    p.x_range = Some((0.0, v.t_end));
    p.y_zero = true;
    p.legend = Corner::UpperLeft;
    Figure::single("samples", p)
}

/// Fig. 5 / 10: inter-execution times Δ_k, with the band eq. 35 can produce.
fn intervals(v: &View) -> Figure {
    let (run, t_end) = (v.run, v.t_end);
    let mut p = Panel::new(
        format!("Inter-execution times Δₖ = tₖ₊₁ − tₖ — {}", v.plant),
        "sampling instant tₖ (s)",
        "interval Δₖ (s)",
    );
    for (ri, (r, is_base)) in v.runs.iter().enumerate() {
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
    Figure::single("intervals", p)
}
