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
    let w = kairos_core::train::care_weights(&plant, &basis)?;
    (w.len() == l).then_some(w)
}

/// Fig. 1 / 6: critic weights. Where the CARE weights of the linearisation are known, a panel
/// below sets the final weights beside them term by term (all of them on its axis), and the
/// weights panel draws them dashed when every one fits its axis.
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
        // With the CARE panel the values are there; without it the legend gives the final one.
        let last = match (&riccati, w.last()) {
            (None, Some(x)) => format!(": {x:.3}"),
            _ => String::new(),
        };
        let pts = clip_x(step(&run.t, w, v.t_end), v.t_view);
        p.series.push(Series::new(
            format!("Ŵ{}{term}{last}", j + 1),
            pts,
            color(j),
            Style::Line,
        ));
    }
    p.x_range = Some((0.0, v.t_view));
    let Some(wr) = riccati else {
        return Figure::single("weights", p);
    };
    // A world apart from the model has a CARE of its own: what `irl` learns (docs/learning.md).
    let world: Option<Vec<f64>> = serde_json::from_value(run.report["learning"]["world_riccati_weights"].clone())
        .ok()
        .filter(|w: &Vec<f64>| w.len() == wr.len() && w != &wr);
    care_lines(&mut p, &wr, v.t_view, (1, "dashed: CARE of the model's linearisation"));
    if let Some(ww) = &world {
        care_lines(
            &mut p,
            ww,
            v.t_view,
            (3, "thick dashed: CARE of the world's linearisation"),
        );
    }
    let finals: Vec<f64> = run.w.iter().map(|w| w.last().copied().unwrap_or(f64::NAN)).collect();
    let terms: Vec<String> = (0..wr.len())
        .map(|j| names.get(j).map_or(format!("{}", j + 1), |s| pretty_term(s)))
        .collect();
    let mut panel = care_panel(&finals, &wr, terms);
    if let Some(ww) = world {
        let at: Vec<(f64, f64)> = ww.iter().enumerate().map(|(j, &w)| ((j + 1) as f64, w)).collect();
        panel.series.push(Series::new(
            "CARE of the world's linearisation",
            at,
            color(2),
            Style::Markers,
        ));
    }
    Figure::column("weights", vec![p, panel])
}

/// The CARE weights `wr` as dashed lines to `t_view`, when every one lies near the learned
/// weights (else none: a line off the axis says nothing, and the CARE panel has them all).
fn care_lines(p: &mut Panel, wr: &[f64], t_view: f64, (width, label): (u32, &str)) {
    let learned = extent(p.series.iter().flat_map(|s| s.pts.iter().map(|q| q.1))).unwrap_or((-1.0, 1.0));
    let span = (learned.1 - learned.0).max(0.1);
    let near = |v: f64| v >= learned.0 - 1.5 * span && v <= learned.1 + 1.5 * span;
    if !wr.iter().all(|&v| near(v)) {
        return;
    }
    for (j, &v) in wr.iter().enumerate() {
        p.series
            .push(Series::new("", vec![(0.0, v), (t_view, v)], color(j), Style::Dashed).width(width));
    }
    p.series
        .push(Series::new(label, Vec::new(), GREY, Style::Dashed).width(width));
}

/// The final weights beside the CARE weights, one position per basis term (named `terms`).
fn care_panel(finals: &[f64], wr: &[f64], terms: Vec<String>) -> Panel {
    let mut p = Panel::new(
        "",
        "basis term of Ŵᵢ (i = 1, 2, … left to right)",
        "final Ŵᵢ and CARE weight",
    );
    let at = |v: &[f64]| -> Vec<(f64, f64)> { v.iter().enumerate().map(|(j, &w)| ((j + 1) as f64, w)).collect() };
    p.series
        .push(Series::new("final Ŵᵢ of the run", at(finals), color(0), Style::Markers));
    p.series.push(Series::new(
        "CARE of the linearisation (optimal near 0)",
        at(wr),
        color(3),
        Style::Markers,
    ));
    p.x_range = Some((0.5, wr.len() as f64 + 0.5));
    p.x_names = terms;
    p.y_zero = true;
    p
}

/// States whose peaks differ by more than this factor are drawn in panels of their own (the
/// crane's swing rate, ≈ 5 rad/s, flattened its position, velocity and angle, ≈ 1).
const SCALE_RATIO: f64 = 3.0;
/// Most state panels (the smallest scales share the last).
const MAX_STATE_PANELS: usize = 4;

/// The states grouped by scale (`peaks`: the largest |x_i| shown): each group's peaks within
/// [`SCALE_RATIO`] of its largest; groups in order of their first state, states in order.
fn scale_groups(peaks: &[f64]) -> Vec<Vec<usize>> {
    let top = peaks.iter().copied().fold(0.0, f64::max);
    let mut order: Vec<usize> = (0..peaks.len()).collect();
    order.sort_by(|&a, &b| peaks[b].total_cmp(&peaks[a]));
    let mut groups: Vec<(f64, Vec<usize>)> = Vec::new();
    for i in order {
        let (p, full) = (peaks[i], groups.len() >= MAX_STATE_PANELS);
        match groups.last_mut() {
            // Sorted by peak: only the last group can take it. A state that stays at 0 joins it.
            Some((max, g)) if full || p * SCALE_RATIO >= *max || p <= 1e-9 * top => g.push(i),
            _ => groups.push((p, vec![i])),
        }
    }
    let mut groups: Vec<Vec<usize>> = groups
        .into_iter()
        .map(|(_, mut g)| {
            g.sort_unstable();
            g
        })
        .collect();
    groups.sort_by_key(|g| g[0]);
    groups
}

/// Fig. 2 / 7: states, self-triggered solid, periodic dashed; states of very different scales
/// in panels of their own, one above the other.
fn states(v: &View) -> Figure {
    let run = v.run;
    let n = run.trace_x.len();
    let peaks: Vec<f64> = (0..n)
        .map(|i| {
            let pts = v
                .runs
                .iter()
                .flat_map(|(r, _)| clip_x(zip(&r.trace_t, &r.trace_x[i]), v.t_view));
            extent(pts.map(|q| q.1.abs())).map_or(0.0, |e| e.1)
        })
        .collect();
    let groups = scale_groups(&peaks);
    let mut panels = Vec::new();
    for (gi, group) in groups.iter().enumerate() {
        let title = if gi == 0 {
            format!("States x(t) — {}{}", v.plant, v.window)
        } else {
            String::new()
        };
        let mut p = Panel::new(title, "time t (s)", &state_axis(run, group, groups.len()));
        for (r, is_base) in &v.runs {
            let style = if *is_base { Style::Dashed } else { Style::Line };
            for &i in group {
                let pts = clip_x(zip(&r.trace_t, &r.trace_x[i]), v.t_view);
                p.series.push(Series::new("", pts, color(i), style));
            }
        }
        // Legend: a colour per state, a line style per run (in the first panel).
        for &i in group {
            p.series
                .push(Series::new(run.state_label(i), Vec::new(), color(i), Style::Line));
        }
        if gi == 0 {
            for (r, is_base) in &v.runs {
                let style = if *is_base { Style::Dashed } else { Style::Line };
                p.series.push(Series::new(
                    format!("{}: {}", if *is_base { "dashed" } else { "solid" }, r.label()),
                    Vec::new(),
                    GREY,
                    style,
                ));
            }
        }
        p.x_range = Some((0.0, v.t_view));
        panels.push(p);
    }
    Figure::column("states", panels)
}

/// The y axis of a state panel: its states with their units ("x1 (m), x2 (m/s)"), or
/// "state xᵢ (plant units)" when the run names no unit and all states share the panel.
fn state_axis(run: &Run, group: &[usize], panels: usize) -> String {
    let any_unit = group.iter().any(|&i| run.state_unit(i).is_some());
    if !any_unit && panels == 1 {
        return "state xᵢ (plant units)".into();
    }
    let parts: Vec<String> = group
        .iter()
        .map(|&i| match run.state_unit(i) {
            Some(u) => format!("x{} ({u})", i + 1),
            None => format!("x{}", i + 1),
        })
        .collect();
    parts.join(", ")
}

/// Fig. 3 / 8: control, held between samples.
fn control(v: &View) -> Figure {
    let run = v.run;
    let m = run.u.len();
    let y_desc = if m == 1 {
        format!("control {}", run.input_label(0))
    } else if (0..m).any(|j| run.input_unit(j).is_some()) {
        let parts: Vec<String> = (0..m)
            .map(|j| match run.input_unit(j) {
                Some(u) => format!("u{} ({u})", j + 1),
                None => format!("u{}", j + 1),
            })
            .collect();
        format!("control {}", parts.join(", "))
    } else {
        "control uⱼ (plant units)".into()
    };
    let mut p = Panel::new(
        format!("Control input u(t), held between samples — {}{}", v.plant, v.window),
        "time t (s)",
        &y_desc,
    );
    for (ri, (r, is_base)) in v.runs.iter().enumerate() {
        for (j, u) in r.u.iter().enumerate() {
            let pts = clip_x(step(&r.t, u, r.t_end()), v.t_view);
            let label = if m == 1 {
                r.label()
            } else {
                format!("{} {}", run.input_label(j), r.label())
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

#[cfg(test)]
mod tests {
    use super::scale_groups;

    #[test]
    fn states_of_very_different_scales_get_panels_of_their_own() {
        // The crane over its first 10 s: x4 (swing rate) peaks at 5.2, the others at 0.5–1.1.
        assert_eq!(scale_groups(&[0.5, 1.139, 0.8, 5.223]), vec![vec![0, 1, 2], vec![3]]);
        // The pendulum: one panel.
        assert_eq!(scale_groups(&[1.0, 1.415]), vec![vec![0, 1]]);
        // A state that stays at 0 shares the smallest scale's panel.
        assert_eq!(scale_groups(&[100.0, 0.0, 1.0]), vec![vec![0], vec![1, 2]]);
        // At most four panels.
        let g = scale_groups(&[1e5, 1e4, 1e3, 1e2, 1e1, 1.0]);
        assert_eq!(g, vec![vec![0], vec![1], vec![2], vec![3, 4, 5]]);
    }
}
