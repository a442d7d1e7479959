//! `kairos plot DIR`: figures from the traces that `sim`, `sweep` and `demo` write with `--out`.
//!
//! Every figure is written twice, as `NAME.png` (plotters' bitmap backend) and `NAME.svg` (its
//! SVG backend). Text is drawn with DejaVu Sans embedded in the binary (the `dejavu` crate,
//! through plotters' `ab_glyph` feature): no system fonts or fontconfig are needed.
//!
//! What is plotted depends on what DIR holds (docs/traces.md lists the files):
//! - `samples.csv`, `trace.csv`, `report.json` (`sim --out`), with `periodic_*` beside them:
//!   `weights`, `states`, `control`, `samples`, `intervals` (the paper's Figs. 1–5 / 6–10;
//!   [`sim`]);
//! - `delta_<δ>_*` or `sigma_<σ>_*`, with `periodic_*` (`sweep --out`): `sweep_tradeoff`,
//!   `sweep_samples`, `sweep_intervals` ([`sweep`]);
//! - `demo.json`, `latency_st.csv`, `latency_pe.csv` (`demo --out`): `latency` ([`latency`]);
//! - `robust.json` (`robust --out`): `robust_<parameter>` ([`robust`]).
//! - `find_max.json` (`fleet --find-max --out`): `fleet_max` ([`fleet`]).
//!
//! Given two or more directories, `kairos plot` overlays their runs instead ([`overlay`]).
//!
//! [`input`] reads the files; the figures are built as a small chart model ([`chart`]) and
//! drawn on both backends by [`draw`], with [`legend`] placement, [`axes`] numbers and the
//! [`theme`] (size, colours, layout, font) every figure shares.

mod axes;
mod chart;
mod draw;
mod fleet;
mod input;
mod latency;
mod legend;
mod overlay;
mod robust;
mod series;
mod sim;
mod sweep;
mod theme;

use std::fs;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use serde_json::Value;

use crate::error::user_msg;
use chart::Figure;
use input::{sweep_tags, Run};

/// `kairos plot DIR… [--to OUT] [--t-max S] [--label NAME…] [--json]`: the figures of one
/// directory, or the overlay of several (written to OUT, else the first DIR).
pub fn cmd_plot(
    dirs: &[PathBuf],
    labels: &[String],
    to: Option<&Path>,
    t_max: Option<f64>,
    json: bool,
) -> Result<ExitCode> {
    if let Some(d) = dirs.iter().find(|d| !d.is_dir()) {
        return Err(user_msg(format!("plot: no such directory: {}", d.display())));
    }
    if let Some(t) = t_max {
        if !(t.is_finite() && t > 0.0) {
            return Err(user_msg(format!(
                "plot: --t-max must be a positive number of seconds, got {}",
                kairos_core::error::shown(t)
            )));
        }
    }
    let dir = dirs.first().ok_or_else(|| user_msg("plot: give a directory"))?;
    if dirs.len() == 1 && !labels.is_empty() {
        return Err(user_msg(
            "plot: --label names the runs of an overlay: give two or more directories",
        ));
    }
    let figs = match dirs.len() {
        1 => figures(dir, t_max)?,
        _ => overlay::figures(&overlay::load(dirs, labels)?, t_max),
    };
    if figs.is_empty() {
        return Err(user_msg(format!(
            "plot: nothing to plot in {}: expected the files of `sim --out` (samples.csv), `sweep --out` (delta_*_report.json or sigma_*_report.json) `demo --out` (demo.json) `robust --out` (robust.json) or `fleet --find-max --out` (find_max.json)",
            dir.display()
        )));
    }
    let out = to.unwrap_or(dir);
    fs::create_dir_all(out).with_context(|| format!("--to: cannot create {}", out.display()))?;
    theme::register_fonts()?;
    let mut written = Vec::new();
    for f in &figs {
        written.extend(draw::save(f, out)?);
    }
    let names: Vec<&str> = figs.iter().map(|f| f.name.as_str()).collect();
    if json {
        let files: Vec<String> = written.iter().map(|p| p.display().to_string()).collect();
        println!(
            "{}",
            serde_json::json!({"dir": out.display().to_string(), "figures": names, "files": files})
        );
    } else {
        println!(
            "kairos plot: {} figure{} (PNG + SVG) in {}: {}",
            figs.len(),
            if figs.len() == 1 { "" } else { "s" },
            out.display(),
            names.join(", ")
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// The runs in one directory must be of one plant: `sweep --out D` then `sim --plant crane
/// --out D` leaves the crane's baseline beside the pendulum's sweep, and a figure of both would
/// compare the two without a word.
fn one_plant(dir: &Path, runs: &[(&str, &Run)]) -> Result<()> {
    let plant = |r: &Run| r.report["plant"].as_str().map(str::to_string);
    let mut first: Option<(String, &str)> = None;
    for (tag, run) in runs {
        let Some(p) = plant(run) else { continue };
        match &first {
            None => first = Some((p, tag)),
            Some((q, qtag)) if *q != p => {
                let file = |t: &str| {
                    if t.is_empty() {
                        "report.json".to_string()
                    } else {
                        format!("{t}_report.json")
                    }
                };
                return Err(user_msg(format!(
                    "plot: {} holds runs of two plants ({q} in {}, {p} in {}): give each run its own --out directory",
                    dir.display(),
                    file(qtag),
                    file(tag)
                )));
            }
            Some(_) => {}
        }
    }
    Ok(())
}

/// Every figure the files in `dir` make: those of a sim run, of a sweep, of a demo, in that
/// order.
fn figures(dir: &Path, t_max: Option<f64>) -> Result<Vec<Figure>> {
    let mut figs = Vec::new();
    let single = Run::load(dir, "")?;
    // The periodic baseline, written by sim --out and by sweep --out beside the rows.
    let base = Run::load(dir, "periodic")?;
    let mut rows = Vec::new();
    let mut param = "delta";
    if let Some((p, tags)) = sweep_tags(dir)? {
        param = p;
        for (v, tag) in tags {
            if let Some(r) = Run::load(dir, &tag)? {
                rows.push((v, tag, r));
            }
        }
    }
    let mut tagged: Vec<(&str, &Run)> = rows.iter().map(|(_, t, r)| (t.as_str(), r)).collect();
    tagged.extend(single.iter().map(|r| ("", r)));
    tagged.extend(base.iter().map(|r| ("periodic", r)));
    one_plant(dir, &tagged)?;
    if let Some(run) = &single {
        figs.extend(sim::sim_figures(run, base.as_ref(), t_max));
    }
    if !rows.is_empty() {
        let rows: Vec<(f64, Run)> = rows.into_iter().map(|(v, _, r)| (v, r)).collect();
        figs.extend(sweep::sweep_figures(param, &rows, base.as_ref()));
    }
    let demo_path = dir.join("demo.json");
    if fs::symlink_metadata(&demo_path).is_ok() {
        let text = input::read_text(&demo_path)?;
        let demo: Value = serde_json::from_str(&text)
            .map_err(|e| user_msg(format!("plot: {}: not JSON: {e}", demo_path.display())))?;
        figs.extend(latency::demo_figures(dir, &demo)?);
        figs.extend(latency::kinds_figure(dir, &demo)?);
    }
    let robust_path = dir.join("robust.json");
    if fs::symlink_metadata(&robust_path).is_ok() {
        let text = input::read_text(&robust_path)?;
        let report: Value = serde_json::from_str(&text)
            .map_err(|e| user_msg(format!("plot: {}: not JSON: {e}", robust_path.display())))?;
        figs.extend(robust::robust_figures(&report));
    }
    let max_path = dir.join("find_max.json");
    if fs::symlink_metadata(&max_path).is_ok() {
        let text = input::read_text(&max_path)?;
        let report: Value = serde_json::from_str(&text)
            .map_err(|e| user_msg(format!("plot: {}: not JSON: {e}", max_path.display())))?;
        figs.extend(fleet::fleet_figures(&report));
    }
    Ok(figs)
}

#[cfg(test)]
mod fuzz {
    //! plot's readers on damaged run directories: truncated files, NaN and ±1e308, fields
    //! missing or extra, garbage bytes. Every directory must give figures or a user error,
    //! never a panic, within 10 s (drawn).

    use std::time::{Duration, Instant};

    use proptest::prelude::*;

    const SAMPLES: &str = "t_s,x1,x2,u1,interval_s,w1,w2,w3\n0,1,-1,0.5,0.1,1,2,3\n0.1,0.9,-0.9,0.4,0.2,1,2,3\n0.3,0.5,-0.5,0.2,0.3,1,2,3\n";
    const TRACE: &str = "t_s,x1,x2,u1\n0,1,-1,0.5\n0.01,0.99,-0.99,0.5\n0.1,0.9,-0.9,0.4\n0.3,0.5,-0.5,0.2\n";
    const REPORT: &str = r#"{"plant":"pendulum","trigger":"paper","samples":3,"weights":[1,2,3],"riccati_weights":[1,2,3],"names":null}"#;

    /// `text` damaged: cut at `cut` (a fraction of its length), with `word` put in at `at`.
    fn damage(text: &str, cut: f64, at: f64, word: &str) -> String {
        let n = ((text.len() as f64) * cut) as usize;
        let mut t: String = text.chars().take(n).collect();
        let i = ((t.len() as f64) * at) as usize;
        let i = (0..=i.min(t.len())).rev().find(|&k| t.is_char_boundary(k)).unwrap_or(0);
        t.insert_str(i, word);
        t
    }

    fn word() -> impl Strategy<Value = String> {
        prop_oneof![
            Just("NaN".to_string()),
            Just("1e308".to_string()),
            Just("-1e308".to_string()),
            Just("inf".to_string()),
            Just(",".to_string()),
            Just("\n".to_string()),
            Just("\u{0}".to_string()),
            Just("é".to_string()),
            Just(String::new()),
            "[ -~]{0,8}",
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, failure_persistence: None, ..ProptestConfig::default() })]

        #[test]
        fn damaged_run_directories_never_panic_or_hang(
            which in 0usize..3,
            cut in 0.0f64..=1.0,
            at in 0.0f64..=1.0,
            w in word(),
        ) {
            let dir = std::env::temp_dir().join(format!("kairos-plotfuzz-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).unwrap();
            let mut files = [("samples.csv", SAMPLES.to_string()), ("trace.csv", TRACE.to_string()), ("report.json", REPORT.to_string())];
            files[which].1 = damage(&files[which].1, cut, at, &w);
            for (name, text) in &files {
                std::fs::write(dir.join(name), text).unwrap();
            }
            let t0 = Instant::now();
            // The figures, and drawn (the drawing is where a span of ±1e308 looped).
            let r = std::panic::catch_unwind(|| {
                let figs = super::figures(&dir, None)?;
                super::theme::register_fonts()?;
                for f in &figs {
                    super::draw::save(f, &dir.join("figs"))?;
                }
                anyhow::Ok(figs.len())
            });
            let _ = std::fs::remove_dir_all(&dir);
            prop_assert!(r.is_ok(), "panicked on {:?}", files[which]);
            prop_assert!(t0.elapsed() < Duration::from_secs(10), "took {:?}", t0.elapsed());
        }
    }
}
