//! The figures of a `robust --out` directory (robust.json): for each parameter of the world,
//! samples and cost (over periodic on the same world) against the parameter's factor, one
//! line per trigger; the matched world sits at factor 1.

use serde_json::Value;

use super::chart::{Corner, Figure, Panel, Series, Style};
use super::theme::{color, GREY};

/// One figure per parameter the grid changed.
pub(super) fn robust_figures(report: &Value) -> Vec<Figure> {
    let rows = report["rows"].as_array().cloned().unwrap_or_default();
    let plant = report["plant"].as_str().unwrap_or("plant").to_string();
    let mut params: Vec<String> = Vec::new();
    for r in &rows {
        if let Some(p) = r["param"].as_str() {
            if !params.iter().any(|q| q == p) {
                params.push(p.to_string());
            }
        }
    }
    let mut triggers: Vec<String> = Vec::new();
    for r in &rows {
        if let Some(t) = r["trigger"].as_str() {
            if !triggers.iter().any(|q| q == t) {
                triggers.push(t.to_string());
            }
        }
    }
    params.iter().map(|p| figure(&rows, &plant, p, &triggers)).collect()
}

/// (factor, value) of trigger `t` along parameter `p`, the matched row at factor 1.
fn line(rows: &[Value], p: &str, t: &str, key: &str) -> Vec<(f64, f64)> {
    let mut pts: Vec<(f64, f64)> = rows
        .iter()
        .filter(|r| r["trigger"] == t)
        .filter_map(|r| {
            let f = match (r["kind"].as_str(), r["param"].as_str()) {
                (Some("matched"), _) => 1.0,
                (Some("mismatch"), Some(q)) if q == p => r["factor"].as_f64()?,
                _ => return None,
            };
            Some((f, r[key].as_f64()?))
        })
        .collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    pts
}

fn figure(rows: &[Value], plant: &str, p: &str, triggers: &[String]) -> Figure {
    let x_label = format!("{p} of the world / {p} of the model");
    let mut left = Panel::new(
        format!("Samples against {p} — world {plant}"),
        &x_label,
        "samples in the run",
    );
    let mut right = Panel::new(
        format!("Cost against {p}"),
        &x_label,
        "cost / periodic cost on the same world",
    );
    for (i, t) in triggers.iter().enumerate() {
        left.series
            .push(Series::new(t.clone(), line(rows, p, t, "samples"), color(i), Style::LineMarkers).width(2));
        right
            .series
            .push(Series::new(t.clone(), line(rows, p, t, "cost_ratio"), color(i), Style::LineMarkers).width(2));
    }
    let xs: Vec<f64> = rows.iter().filter_map(|r| r["factor"].as_f64()).collect();
    let (lo, hi) = xs.iter().fold((1.0f64, 1.0f64), |(a, b), &x| (a.min(x), b.max(x)));
    right
        .series
        .push(Series::new("target 1.05", vec![(lo, 1.05), (hi, 1.05)], GREY, Style::Dashed).width(1));
    left.y_zero = true;
    left.legend = Corner::UpperLeft;
    right.legend = Corner::UpperLeft;
    Figure {
        name: format!("robust_{p}"),
        panels: vec![left, right],
        stack: false,
    }
}
