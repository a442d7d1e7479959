//! `kairos plot A B …`: the runs of two or more `sim --out` / `demo --out` directories in one
//! set of figures — `overlay_weights` (when the runs share a basis), `overlay_states`,
//! `overlay_control`, `overlay_samples`, `overlay_intervals` — a colour per run, named in the legend by its directory's name or its
//! `--label`. Only each directory's own run is drawn (not its periodic baseline). Runs must
//! have the same numbers of states and inputs (their axes are shared); their plants may
//! differ otherwise (a model against a mismatched world, say).

use std::path::{Path, PathBuf};

use anyhow::Result;

use super::axes::{extent, nice_ceil, tick};
use super::chart::{Corner, Figure, Panel, Series, Style};
use super::input::Run;
use super::series::{clip_x, cumulative, step, zip};
use super::theme::color;
use crate::error::user_msg;

/// One run of the overlay and its legend name.
pub(super) struct Named {
    pub(super) label: String,
    pub(super) run: Run,
}

/// Load the run of each directory, named by `labels` (one per directory) or by the
/// directory's name (its path as given, where two names are the same). A directory without
/// a run, a wrong number of labels and runs of different dimensions are the user's errors.
pub(super) fn load(dirs: &[PathBuf], labels: &[String]) -> Result<Vec<Named>> {
    if !labels.is_empty() && labels.len() != dirs.len() {
        return Err(user_msg(format!(
            "plot: --label given {} times for {} directories: give one per directory, or none",
            labels.len(),
            dirs.len()
        )));
    }
    let short = |d: &Path| {
        d.file_name()
            .map_or(d.display().to_string(), |f| f.to_string_lossy().into())
    };
    let names: Vec<String> = dirs.iter().map(|d| short(d)).collect();
    let mut runs = Vec::new();
    for (i, d) in dirs.iter().enumerate() {
        let run = Run::load(d, "")?.ok_or_else(|| {
            user_msg(format!(
                "plot: {} has no run to overlay (no samples.csv: the files of `sim --out` or `demo --out`)",
                d.display()
            ))
        })?;
        let label = match labels.get(i) {
            Some(l) => l.clone(),
            None if names.iter().filter(|n| **n == names[i]).count() > 1 => d.display().to_string(),
            None => names[i].clone(),
        };
        runs.push(Named { label, run });
    }
    let dims = |r: &Run| (r.trace_x.len(), r.u.len());
    if let Some(j) = runs.iter().position(|r| dims(&r.run) != dims(&runs[0].run)) {
        let count = |(n, m): (usize, usize)| {
            let s = |k: usize| if k == 1 { "" } else { "s" };
            format!("{n} state{}, {m} input{}", s(n), s(m))
        };
        return Err(user_msg(format!(
            "plot: {} ({}) and {} ({}) are runs of different plants: they cannot share axes",
            dirs[0].display(),
            count(dims(&runs[0].run)),
            dirs[j].display(),
            count(dims(&runs[j].run))
        )));
    }
    Ok(runs)
}

/// What the four figures share.
struct View<'a> {
    runs: &'a [Named],
    /// "pendulum: demo against sim".
    what: String,
    t_end: f64,
    t_view: f64,
    window: String,
}

impl<'a> View<'a> {
    fn new(runs: &'a [Named], t_max: Option<f64>) -> View<'a> {
        let t_end = runs.iter().map(|r| r.run.t_end()).fold(0.0, f64::max);
        let t_view = t_max.unwrap_or_else(|| {
            let settle = runs.iter().map(|r| r.run.settling()).collect::<Option<Vec<f64>>>();
            match settle.and_then(|s| extent(s.into_iter())) {
                Some((_, hi)) if hi > 0.0 => nice_ceil(1.5 * hi).min(t_end),
                _ => t_end,
            }
        });
        let window = match t_view < t_end {
            true => format!(", first {} s of {} s", tick(t_view), tick(t_end)),
            false => String::new(),
        };
        let mut plants: Vec<&str> = runs
            .iter()
            .map(|r| r.run.report["plant"].as_str().unwrap_or("plant"))
            .collect();
        plants.dedup();
        let labels: Vec<&str> = runs.iter().map(|r| r.label.as_str()).collect();
        // The runs by name while that fits the title; the legend names them anyway.
        let who = match labels.join(" against ") {
            s if labels.len() == 2 && s.chars().count() <= 36 => s,
            _ => format!("{} runs", labels.len()),
        };
        View {
            runs,
            what: format!("{}: {who}", plants.join(" / ")),
            t_end,
            t_view,
            window,
        }
    }

    fn first(&self) -> &Run {
        &self.runs[0].run
    }
}

/// The overlay figures of `runs` (at least two); `overlay_weights` only when they share a
/// critic basis (the same terms in the same order).
pub(super) fn figures(runs: &[Named], t_max: Option<f64>) -> Vec<Figure> {
    let v = View::new(runs, t_max);
    let mut figs = vec![states(&v), control(&v), samples(&v), intervals(&v)];
    let basis = |r: &Named| r.run.report["basis"].clone();
    if runs
        .iter()
        .all(|r| basis(r) == basis(&runs[0]) && r.run.w.len() == runs[0].run.w.len())
    {
        figs.insert(0, weights(&v));
    }
    figs
}

/// A panel per critic weight Ŵᵢ, held between updates, a line per run.
fn weights(v: &View) -> Figure {
    let names: Vec<String> = serde_json::from_value(v.first().report["basis"].clone()).unwrap_or_default();
    let panels = (0..v.first().w.len())
        .map(|j| {
            let title = match j {
                0 => format!("Critic weights Ŵ(t) — {}{}", v.what, v.window),
                _ => String::new(),
            };
            let term = names.get(j).map_or(String::new(), |s| {
                format!(" ({})", s.replace("^2", "²").replace('*', "·"))
            });
            let mut p = Panel::new(title, "time t (s)", &format!("Ŵ{}{term}", j + 1));
            for (k, r) in v.runs.iter().enumerate() {
                let pts = clip_x(step(&r.run.t, &r.run.w[j], r.run.t_end()), v.t_view);
                p.series
                    .push(Series::new(r.label.clone(), pts, color(k), Style::Line).width(width(k)));
            }
            p.x_range = Some((0.0, v.t_view));
            p
        })
        .collect();
    Figure::column("overlay_weights", panels)
}

/// Line width of run `k`: the first a little wider, so that a run drawn over an identical
/// one (a virtual demo over its sim) still shows beneath it.
fn width(k: usize) -> u32 {
    if k == 0 {
        4
    } else {
        2
    }
}

/// A panel per state, a line per run.
fn states(v: &View) -> Figure {
    let n = v.first().trace_x.len();
    let panels = (0..n)
        .map(|i| {
            let title = match i {
                0 => format!("States x(t) — {}{}", v.what, v.window),
                _ => String::new(),
            };
            let mut p = Panel::new(title, "time t (s)", &v.first().state_label(i));
            for (k, r) in v.runs.iter().enumerate() {
                let pts = clip_x(zip(&r.run.trace_t, &r.run.trace_x[i]), v.t_view);
                p.series
                    .push(Series::new(r.label.clone(), pts, color(k), Style::Line).width(width(k)));
            }
            p.x_range = Some((0.0, v.t_view));
            p
        })
        .collect();
    Figure::column("overlay_states", panels)
}

/// A panel per input, held between samples, a line per run.
fn control(v: &View) -> Figure {
    let m = v.first().u.len();
    let panels = (0..m)
        .map(|j| {
            let title = match j {
                0 => format!("Control input u(t) — {}{}", v.what, v.window),
                _ => String::new(),
            };
            let mut p = Panel::new(title, "time t (s)", &format!("control {}", v.first().input_label(j)));
            for (k, r) in v.runs.iter().enumerate() {
                let pts = clip_x(step(&r.run.t, &r.run.u[j], r.run.t_end()), v.t_view);
                p.series
                    .push(Series::new(r.label.clone(), pts, color(k), Style::Line).width(width(k)));
            }
            p.x_range = Some((0.0, v.t_view));
            p
        })
        .collect();
    Figure::column("overlay_control", panels)
}

/// Cumulative samples of each run, totals in the legend.
fn samples(v: &View) -> Figure {
    let mut p = Panel::new(
        format!("Samples taken — {}", v.what),
        "time t (s)",
        "cumulative samples k",
    );
    for (k, r) in v.runs.iter().enumerate() {
        let label = format!("{} — {} samples", r.label, r.run.t.len());
        let pts = cumulative(&r.run.t, r.run.t_end());
        p.series
            .push(Series::new(label, pts, color(k), Style::Line).width(width(k)));
    }
    p.x_range = Some((0.0, v.t_end));
    p.y_zero = true;
    p.legend = Corner::UpperLeft;
    Figure::single("overlay_samples", p)
}

/// Δ_k against t_k of each run.
fn intervals(v: &View) -> Figure {
    let mut p = Panel::new(
        format!("Inter-execution times Δₖ — {}", v.what),
        "sampling instant tₖ (s)",
        "interval Δₖ (s)",
    );
    for (k, r) in v.runs.iter().enumerate() {
        let label = format!("{}: {}", r.label, r.run.label());
        let pts = zip(&r.run.t, &r.run.interval);
        p.series.push(Series::new(label, pts, color(k), Style::LineMarkers));
    }
    p.x_range = Some((0.0, v.t_end));
    p.y_zero = true;
    Figure::single("overlay_intervals", p)
}
