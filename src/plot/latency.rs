//! The figure of a `demo --out` directory: the loop-latency histograms of the run and its
//! baseline (`latency_st.csv`, `latency_pe.csv`, labelled from `demo.json`).

use std::path::Path;

use anyhow::Result;
use serde_json::Value;

use super::axes::extent;
use super::chart::{Figure, Panel, Series, Style};
use super::input::{trigger_label, Table};
use super::series::zip;
use super::theme::color;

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
pub(super) fn demo_figures(dir: &Path, demo: &Value) -> Result<Vec<Figure>> {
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
    Ok(vec![Figure::single("latency", p)])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_histogram_sums_to_100_percent() {
        let h = log_hist(&[(50_000.0, 3.0), (120_000.0, 1.0)], 1.0, 3.0);
        let bins: f64 = h.windows(2).filter(|w| w[0].1 == w[1].1).map(|w| w[0].1).sum();
        assert!((bins - 100.0).abs() < 1e-9, "{bins}");
    }
}
