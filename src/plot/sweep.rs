//! The figures of a `sweep --out` directory, one run per δ: the samples–cost trade-off
//! against the paper's Table I, and every run's samples and intervals.

use super::axes::tick;
use super::chart::{Corner, Figure, Panel, Series, Style};
use super::input::Run;
use super::series::{cumulative, zip};
use super::theme::{color, GREY};

/// The paper's Table I (pendulum): δ and samples.
fn paper_samples() -> Vec<(f64, f64)> {
    crate::paper::TABLE_I.iter().map(|r| (r.0, r.1 as f64)).collect()
}

/// Figures of a `sweep --out` directory: runs sorted by δ.
pub(super) fn sweep_figures(rows: &[(f64, Run)]) -> Vec<Figure> {
    let plant = rows[0].1.report["plant"].as_str().unwrap_or("plant").to_string();
    let t_end = rows[0].1.t_end();
    vec![
        tradeoff(rows, &plant, t_end),
        samples(rows, &plant, t_end),
        intervals(rows, &plant, t_end),
    ]
}

/// Samples and cost against δ, side by side; the samples beside the paper's and the periodic
/// count.
fn tradeoff(rows: &[(f64, Run)], plant: &str, t_end: f64) -> Figure {
    let first = &rows[0].1.report;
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
    Figure {
        name: "sweep_tradeoff".into(),
        panels: vec![left, right],
    }
}

/// The cumulative samples of every run.
fn samples(rows: &[(f64, Run)], plant: &str, t_end: f64) -> Figure {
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
    Figure::single("sweep_samples", p)
}

/// The inter-execution times of every run.
fn intervals(rows: &[(f64, Run)], plant: &str, t_end: f64) -> Figure {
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
    Figure::single("sweep_intervals", p)
}
