//! The figures of a `sweep --out` directory, one run per value of the swept parameter (δ of
//! the paper rule, or σ of the event/predictive threshold): the samples–cost trade-off against
//! the periodic baseline (and, for δ on the pendulum, the paper's Table I), and every run's
//! samples and intervals.

use super::axes::tick;
use super::chart::{Corner, Figure, Panel, Series, Style};
use super::input::Run;
use super::series::{cumulative, zip};
use super::theme::{color, GREY};

/// The paper's Table I (pendulum): δ and samples.
fn paper_samples() -> Vec<(f64, f64)> {
    crate::paper::TABLE_I.iter().map(|r| (r.0, r.1 as f64)).collect()
}

/// What the three figures share: the parameter's symbol and axis text, the plant, the run
/// length and the x range of the trade-off panels.
struct Swept {
    /// δ or σ.
    sym: &'static str,
    /// The trade-off panels' x axis.
    x_desc: &'static str,
    plant: String,
    t_end: f64,
    x_max: f64,
}

/// Figures of a `sweep --out` directory: `param` ("delta" or "sigma"), its runs sorted by value,
/// and the periodic baseline when the directory has it.
pub(super) fn sweep_figures(param: &str, rows: &[(f64, Run)], base: Option<&Run>) -> Vec<Figure> {
    let (sym, x_desc) = match param {
        "sigma" => ("σ", "σ of the threshold ‖x − xₖ‖ > σ‖x‖ + ε (dimensionless)"),
        _ => ("δ", "δ of eq. 35 (dimensionless)"),
    };
    let largest = rows.iter().map(|r| r.0).fold(0.0, f64::max);
    let s = Swept {
        sym,
        x_desc,
        plant: rows[0].1.report["plant"].as_str().unwrap_or("plant").to_string(),
        t_end: rows[0].1.t_end(),
        // δ lies in (0, 1]: its whole range; σ up to the largest swept.
        x_max: if sym == "δ" { 1.05 } else { 1.05 * largest.max(1e-3) },
    };
    vec![tradeoff(&s, rows, base), samples(&s, rows), intervals(&s, rows)]
}

/// A dashed horizontal reference line across the trade-off panel.
fn reference(label: String, y: f64, x_max: f64) -> Series {
    Series::new(label, vec![(0.0, y), (x_max, y)], GREY, Style::Dashed).width(1)
}

/// Samples and cost against the parameter, side by side, each with the periodic baseline's
/// value dashed; the samples beside the paper's (δ, pendulum).
fn tradeoff(s: &Swept, rows: &[(f64, Run)], base: Option<&Run>) -> Figure {
    let first = &rows[0].1.report;
    let samples: Vec<(f64, f64)> = rows
        .iter()
        .map(|(v, r)| (*v, r.report["samples"].as_f64().unwrap_or(r.t.len() as f64)))
        .collect();
    let cost: Vec<(f64, f64)> = rows
        .iter()
        .filter_map(|(v, r)| Some((*v, r.report["cost"].as_f64()?)))
        .collect();
    let sym = s.sym;
    let mut left = Panel::new(
        format!("Samples against {sym} — {}", s.plant),
        s.x_desc,
        "samples in the run",
    );
    left.series
        .push(Series::new("kairos", samples, color(0), Style::LineMarkers).width(2));
    if s.plant == "pendulum" && sym == "δ" && first["trigger"] == "paper" {
        left.series
            .push(Series::new("paper, Table I", paper_samples(), color(3), Style::Markers));
    }
    // The periodic baseline: its own report where sweep --out wrote one, else t_end / h.
    let period = base.map_or(&first["trigger_params"]["period_s"], |b| {
        &b.report["trigger_params"]["period_s"]
    });
    let base_samples = base
        .and_then(|b| b.report["samples"].as_f64())
        .or_else(|| period.as_f64().map(|h| (s.t_end / h).round()));
    let label = |what: String| match period.as_f64() {
        Some(h) => format!("periodic h = {} s ({what})", tick(h)),
        None => format!("periodic ({what})"),
    };
    if let Some(n) = base_samples {
        // Periodic is 10× the self-triggered counts: a log y axis would help, but keep it linear
        // and let the dashed line sit above the curves.
        left.series.push(reference(label(format!("{n}")), n, s.x_max));
    }
    left.x_range = Some((0.0, s.x_max));
    left.y_zero = true;
    let mut right = Panel::new(format!("Cost against {sym}"), s.x_desc, "cost J = ∫ (xᵀQx + uᵀRu) dt");
    right
        .series
        .push(Series::new("kairos", cost, color(1), Style::LineMarkers).width(2));
    if let Some(c) = base.and_then(|b| b.report["cost"].as_f64()) {
        right.series.push(reference(label(format!("cost {c:.4}")), c, s.x_max));
    }
    right.x_range = Some((0.0, s.x_max));
    right.legend = Corner::UpperLeft;
    Figure::row("sweep_tradeoff", vec![left, right])
}

/// The cumulative samples of every run.
fn samples(s: &Swept, rows: &[(f64, Run)]) -> Figure {
    let mut p = Panel::new(
        format!("Samples taken, per {} — {}", s.sym, s.plant),
        "time t (s)",
        "cumulative samples k",
    );
    for (i, (v, r)) in rows.iter().enumerate() {
        p.series.push(Series::new(
            format!("{} = {v} — {} samples", s.sym, r.t.len()),
            cumulative(&r.t, r.t_end()),
            color(i),
            Style::Line,
        ));
    }
    p.x_range = Some((0.0, s.t_end));
    p.y_zero = true;
    p.legend = Corner::UpperLeft;
    Figure::single("sweep_samples", p)
}

/// The inter-execution times of every run.
fn intervals(s: &Swept, rows: &[(f64, Run)]) -> Figure {
    let mut p = Panel::new(
        format!("Inter-execution times Δₖ, per {} — {}", s.sym, s.plant),
        "sampling instant tₖ (s)",
        "interval Δₖ (s)",
    );
    for (i, (v, r)) in rows.iter().enumerate() {
        p.series.push(Series::new(
            format!("{} = {v}", s.sym),
            zip(&r.t, &r.interval),
            color(i),
            Style::LineMarkers,
        ));
    }
    p.x_range = Some((0.0, s.t_end));
    p.y_zero = true;
    Figure::single("sweep_intervals", p)
}
