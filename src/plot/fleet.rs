//! The figure of a `fleet --find-max --out` directory (find_max.json): the pooled p99 and the
//! deadline misses against the number of loops, one line per trigger, with the p99 bound.

use serde_json::Value;

use super::chart::{Corner, Figure, Panel, Series, Style};
use super::theme::{color, GREY};

/// (loops, value) of every probe of `trigger`, by loops.
fn line(probes: &[Value], trigger: &str, key: &str, scale: f64) -> Vec<(f64, f64)> {
    let mut pts: Vec<(f64, f64)> = probes
        .iter()
        .filter(|p| p["trigger"] == trigger)
        .filter_map(|p| Some((p["loops"].as_f64()?, p[key].as_f64()? * scale)))
        .collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    pts
}

/// `fleet_max`: p99 and misses against N.
pub(super) fn fleet_figures(report: &Value) -> Vec<Figure> {
    let probes = report["probes"].as_array().cloned().unwrap_or_default();
    let period = report["max_loops"]["period_s"].as_f64().unwrap_or(f64::NAN);
    let bound = report["max_p99_ms"].as_f64().unwrap_or(2.0);
    let triggers = [report["trigger"].as_str().unwrap_or("self-triggered"), "periodic"];
    let mut left = Panel::new(
        format!("Pooled p99, period {} ms", period * 1e3),
        "loops",
        "sensor → actuator p99, ms",
    );
    let mut right = Panel::new("Deadline misses", "loops", "commands past t_{k+1} + margin");
    let (mut hi, mut most) = (1.0f64, 1.0f64);
    for (i, t) in triggers.iter().enumerate() {
        let p99 = line(&probes, t, "p99_us", 1e-3);
        hi = p99.iter().fold(hi, |h, p| h.max(p.0));
        left.series
            .push(Series::new(t.to_string(), p99, color(i), Style::LineMarkers).width(2));
        let misses = line(&probes, t, "deadline_misses", 1.0);
        most = misses.iter().fold(most, |m, p| m.max(p.1));
        right
            .series
            .push(Series::new(t.to_string(), misses, color(i), Style::LineMarkers).width(2));
    }
    left.series.push(
        Series::new(
            format!("bound {bound} ms"),
            vec![(1.0, bound), (hi, bound)],
            GREY,
            Style::Dashed,
        )
        .width(1),
    );
    left.log_x = true;
    right.log_x = true;
    left.y_zero = true;
    right.y_range = Some((0.0, most * 1.1));
    left.legend = Corner::UpperLeft;
    right.legend = Corner::UpperLeft;
    vec![Figure {
        name: "fleet_max".into(),
        panels: vec![left, right],
        stack: false,
    }]
}
