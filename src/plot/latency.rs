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
use plotters::style::RGBColor;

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

/// The kinds of cycle, bottom to top of the stack: (column of latency_kinds.csv, label,
/// colour: green, orange, red, grey).
const KINDS: [(&str, &str, RGBColor); 4] = [
    ("caught", "caught by the spin", RGBColor(44, 160, 44)),
    ("late", "woke late", RGBColor(255, 127, 14)),
    ("fell_back", "fell back to the event", RGBColor(214, 39, 40)),
    ("event", "not pre-woken (first)", RGBColor(127, 127, 127)),
];

/// The stack's layers over the decades `lo_d..hi_d`: layer i is kinds 0..=i together (of the
/// bucket values `ns`, counts `cols[kind][row]`), in % of all cycles.
fn stacked(ns: &[f64], cols: &[Vec<f64>], (lo_d, hi_d): (f64, f64)) -> Vec<Vec<(f64, f64)>> {
    let total: f64 = cols.iter().flatten().sum();
    (0..cols.len())
        .map(|i| {
            let b: Vec<(f64, f64)> = ns
                .iter()
                .enumerate()
                .map(|(r, &v)| (v, (0..=i).map(|k| cols[k][r]).sum()))
                .collect();
            // (log_hist gives % of its own input.)
            let scale = b.iter().map(|q| q.1).sum::<f64>() / total.max(f64::MIN_POSITIVE);
            log_hist(&b, lo_d, hi_d)
                .into_iter()
                .map(|(x, y)| (x, y * scale))
                .collect()
        })
        .collect()
}

/// `latency_kinds`: the run's latency histogram with its cycles stacked by kind (a demo
/// with `--prewake` and `--out`; actuator/src/tail.rs). The lower panel is the same with the
/// y axis cut to the tail's height, where the few late and fallen-back cycles show.
pub(super) fn kinds_figure(dir: &Path, demo: &Value) -> Result<Vec<Figure>> {
    let path = dir.join("latency_kinds.csv");
    let tail = &demo["run"]["tail"];
    let prewoken: u64 = ["caught", "late", "fell_back"]
        .iter()
        .filter_map(|k| tail[k]["count"].as_u64())
        .sum();
    // Without --prewake every cycle is of one kind: the latency figure says it all.
    if !path.is_file() || prewoken == 0 {
        return Ok(Vec::new());
    }
    let t = Table::read(&path)?;
    let ns = t.need("latency_ns", &path)?;
    let cols: Vec<Vec<f64>> = KINDS.iter().map(|k| t.need(k.0, &path)).collect::<Result<_>>()?;
    let total: f64 = cols.iter().flatten().sum();
    let Some((lo, hi)) = extent(ns.iter().filter(|v| **v > 0.0).map(|v| v / 1000.0)) else {
        return Ok(Vec::new());
    };
    if total <= 0.0 {
        return Ok(Vec::new());
    }
    let (lo_d, hi_d) = (
        lo.log10().floor(),
        (hi.log10() + 1e-9).ceil().max(lo.log10().floor() + 1.0),
    );
    let layers = stacked(&ns, &cols, (lo_d, hi_d));
    let tail_top = layers[KINDS.len() - 1]
        .iter()
        .zip(&layers[0])
        .map(|(a, b)| a.1 - b.1)
        .fold(0.0, f64::max);
    let plant = demo["run"]["plant"].as_str().unwrap_or("plant");
    let panel = |title: String, y_max: Option<f64>| {
        let mut p = Panel::new(title, "latency (µs, log scale)", "share of cycles per bin (%)");
        for (i, (key, what, c)) in KINDS.iter().enumerate().rev() {
            let k = &tail[key];
            let n = k["count"].as_u64().unwrap_or(0);
            if n == 0 {
                continue;
            }
            let q = |f: &str| {
                k["latency_us"][f]
                    .as_f64()
                    .map_or("-".to_string(), |x| format!("{x:.0}"))
            };
            let label = format!(
                "{what} — {n} ({:.2} %), p99 {} µs, max {} µs",
                100.0 * k["share"].as_f64().unwrap_or(0.0),
                q("p99"),
                q("max")
            );
            p.series.push(Series::new(label, layers[i].clone(), *c, Style::Area));
        }
        p.log_x = true;
        p.x_range = Some((lo / 1.5, hi * 1.5));
        p.y_zero = true;
        p.y_range = y_max.map(|m| (0.0, m));
        p
    };
    let cycles = tail["cycles"].as_u64().unwrap_or(0);
    let mut fig = Figure::single(
        "latency_kinds",
        panel(
            format!("Loop latency by kind of cycle — {plant}, {cycles} cycles"),
            None,
        ),
    );
    if tail_top > 0.0 {
        fig.panels.push(panel(
            "The same, y cut to the tail".into(),
            Some((tail_top * 1.25).max(1e-3)),
        ));
        fig.stack = true;
    }
    Ok(vec![fig])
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
