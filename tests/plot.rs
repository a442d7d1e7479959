//! `kairos plot`: the real binary on the traces of `sim --out`, `sweep --out` and `demo --out`
//! (the demo's files written by hand, so this test starts no loop), and its bad inputs.

use std::collections::HashSet;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn kairos(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_kairos"))
        .args(args)
        .output()
        .expect("run kairos")
}

/// A fresh directory of this test's own, removed when dropped.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> TempDir {
        let p = std::env::temp_dir().join(format!("kairos-plot-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&p);
        fs::create_dir_all(&p).expect("create temp dir");
        TempDir(p)
    }
    fn path(&self) -> &Path {
        &self.0
    }
    fn s(&self) -> &str {
        self.0.to_str().expect("utf-8 path")
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.0);
    }
}

fn ok(o: &Output) {
    assert!(
        o.status.success(),
        "exit {:?}\nstdout: {}\nstderr: {}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Decode a PNG; return (width, height, distinct RGB(A) pixel values).
fn png_colours(path: &Path) -> (u32, u32, usize) {
    let file = fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut dec = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap_or_else(|e| panic!("{}: not a PNG: {e}", path.display()));
    let mut buf = vec![0; dec.output_buffer_size()];
    let info = dec.next_frame(&mut buf).expect("PNG frame");
    let bpp = info.color_type.samples() * (info.bit_depth as usize / 8).max(1);
    let distinct: HashSet<&[u8]> = buf[..info.buffer_size()].chunks(bpp).collect();
    (info.width, info.height, distinct.len())
}

/// NAME.png and NAME.svg exist and look like figures: a decodable PNG of many colours (lines,
/// antialiased text) and an SVG with drawn lines and every `texts` string.
fn assert_figure(dir: &Path, name: &str, texts: &[&str]) {
    let png = dir.join(format!("{name}.png"));
    let size = fs::metadata(&png)
        .unwrap_or_else(|e| panic!("{}: {e}", png.display()))
        .len();
    assert!(size > 10_000, "{}: only {size} bytes", png.display());
    let (w, h, colours) = png_colours(&png);
    assert!(w >= 800 && h >= 500, "{}: {w}×{h}", png.display());
    assert!(colours > 50, "{}: only {colours} distinct pixel values", png.display());

    let svg_path = dir.join(format!("{name}.svg"));
    let svg = fs::read_to_string(&svg_path).unwrap_or_else(|e| panic!("{}: {e}", svg_path.display()));
    assert!(
        svg.starts_with("<svg") || svg.contains("<svg"),
        "{}: not SVG",
        svg_path.display()
    );
    assert!(
        svg.contains("<polyline") || svg.contains("<path"),
        "{}: no <polyline> or <path>",
        svg_path.display()
    );
    assert!(svg.contains("<text"), "{}: no text", svg_path.display());
    for t in texts {
        assert!(svg.contains(t), "{}: no text {t:?}", svg_path.display());
    }
}

#[test]
fn sim_out_then_plot_draws_the_papers_five_figures_against_the_periodic_baseline() {
    let tmp = TempDir::new("sim");
    ok(&kairos(&["sim", "--out", tmp.s()]));
    for f in [
        "trace.csv",
        "samples.csv",
        "report.json",
        "periodic_trace.csv",
        "periodic_samples.csv",
    ] {
        assert!(tmp.path().join(f).is_file(), "sim --out wrote no {f}");
    }
    // The baseline is periodic at h = 0.05 s over 50 s: 1000 samples.
    let base = fs::read_to_string(tmp.path().join("periodic_samples.csv")).expect("periodic_samples.csv");
    assert_eq!(base.lines().count(), 1 + 1000);

    let o = kairos(&["plot", tmp.s()]);
    ok(&o);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("5 figures"), "{stdout}");
    assert_figure(
        tmp.path(),
        "weights",
        &["time t (s)", "weight", "CARE of the linearisation"],
    );
    assert_figure(
        tmp.path(),
        "states",
        &[
            "time t (s)",
            "x1 (rad), x2 (rad/s)",
            "self-triggered, δ = 0.7",
            "periodic, h = 0.05 s",
        ],
    );
    assert_figure(
        tmp.path(),
        "control",
        &["time t (s)", "control u", "periodic, h = 0.05 s"],
    );
    assert_figure(
        tmp.path(),
        "samples",
        &["time t (s)", "cumulative samples", "1000 samples"],
    );
    assert_figure(tmp.path(), "intervals", &["interval Δₖ (s)", "eq. 35 band"]);
}

#[test]
fn plot_to_writes_elsewhere_and_json_lists_the_files() {
    let tmp = TempDir::new("to");
    let figs = tmp.path().join("figs");
    ok(&kairos(&["sim", "--plant", "crane", "--out", tmp.s()]));
    let o = kairos(&["plot", tmp.s(), "--to", figs.to_str().unwrap(), "--json"]);
    ok(&o);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("plot --json prints JSON");
    let files = v["files"].as_array().expect("files");
    assert_eq!(files.len(), 10, "{v}");
    for f in files {
        assert!(Path::new(f.as_str().unwrap()).starts_with(&figs), "{f}");
    }
    assert!(
        !tmp.path().join("states.png").exists(),
        "--to: nothing is written beside the traces"
    );
    // Crane: 4 states, 10 basis terms (more than the legend holds inside), the CARE weights known.
    assert_figure(&figs, "states", &["x4", "solid: self-triggered", "dashed: periodic"]);
    assert_figure(&figs, "weights", &["Ŵ10 (x4²)", "CARE of the linearisation"]);
}

#[test]
fn states_and_inputs_are_plotted_in_the_plants_units() {
    let tmp = TempDir::new("names");
    // A plant file names its states, inputs and units; report.json carries them to the plot.
    let plant = tmp.path().join("spring.toml");
    fs::write(
        &plant,
        "name = \"spring\"\nx0 = [1.0, -1.0]\n[linear]\na = [[0.0, 1.0], [-1.0, -0.5]]\nb = [[0.0], [1.0]]\n\
         [names]\nstates = [\"position\", \"velocity\"]\nstate_units = [\"m\", \"m/s\"]\n\
         inputs = [\"force\"]\ninput_units = [\"N\"]\n",
    )
    .unwrap();
    let run = tmp.path().join("run");
    ok(&kairos(&[
        "sim",
        "--plant",
        plant.to_str().unwrap(),
        "--t-end",
        "10",
        "--out",
        run.to_str().unwrap(),
    ]));
    let report: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(run.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["names"]["state_units"], serde_json::json!(["m", "m/s"]));
    assert_eq!(report["names"]["inputs"], serde_json::json!(["force"]));
    ok(&kairos(&["plot", run.to_str().unwrap()]));
    assert_figure(
        &run,
        "states",
        &["x1 position (m)", "x2 velocity (m/s)", "x1 (m), x2 (m/s)"],
    );
    assert_figure(&run, "control", &["control u1 force (N)"]);
    // The presets know theirs.
    let pend = tmp.path().join("pend");
    ok(&kairos(&["sim", "--t-end", "10", "--out", pend.to_str().unwrap()]));
    ok(&kairos(&["plot", pend.to_str().unwrap()]));
    assert_figure(&pend, "states", &["x1 angle θ (rad)", "x2 angular rate ω (rad/s)"]);
    assert_figure(&pend, "control", &["control u1 torque (N·m)"]);
}

#[test]
fn the_cranes_states_of_different_scales_get_panels_of_their_own() {
    let tmp = TempDir::new("cranepanels");
    ok(&kairos(&["sim", "--plant", "crane", "--out", tmp.s()]));
    ok(&kairos(&["plot", tmp.s()]));
    // x4 (swing rate, ≈ 5 rad/s) in a panel below x1–x3 (≈ 1): two y axes, a taller figure.
    let (w, h, _) = png_colours(&tmp.path().join("states.png"));
    assert_eq!((w, h), (1000, 800));
    assert_figure(
        tmp.path(),
        "states",
        &["x1 (m), x2 (m/s), x3 (rad)", "x4 (rad/s)", "x4 swing rate (rad/s)"],
    );
    // Every CARE weight is on an axis: the final weights beside them, one column per term.
    assert_figure(
        tmp.path(),
        "weights",
        &["final Ŵᵢ of the run", "CARE of the linearisation", "x3²"],
    );
    let svg = fs::read_to_string(tmp.path().join("weights.svg")).unwrap();
    assert!(!svg.contains("off the axis"), "no CARE weight is left off an axis");
}

#[test]
fn sweep_out_then_plot_draws_the_tradeoff() {
    let tmp = TempDir::new("sweep");
    ok(&kairos(&["sweep", "--deltas", "0.3,0.7,1", "--out", tmp.s()]));
    assert!(tmp.path().join("delta_0.7_report.json").is_file());
    let o = kairos(&["plot", tmp.s()]);
    ok(&o);
    assert_figure(
        tmp.path(),
        "sweep_tradeoff",
        &["δ of eq. 35", "samples in the run", "cost J", "paper, Table I"],
    );
    assert_figure(tmp.path(), "sweep_samples", &["δ = 0.3", "δ = 1"]);
    assert_figure(tmp.path(), "sweep_intervals", &["interval Δₖ (s)", "δ = 0.7"]);
    // No sim files in a sweep directory: only the sweep's figures.
    assert!(!tmp.path().join("states.png").exists());
    // The periodic baseline's cost is the cost panel's reference, as its count is the samples
    // panel's (sweep --out writes the baseline beside the rows).
    let base: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(tmp.path().join("periodic_report.json")).unwrap()).unwrap();
    assert_eq!(base["samples"], 1000);
    let cost = format!("(cost {:.4})", base["cost"].as_f64().unwrap());
    assert_figure(tmp.path(), "sweep_tradeoff", &["periodic h = 0.05 s (1000)", &cost]);
}

#[test]
fn a_sigma_sweep_plots_against_sigma() {
    let tmp = TempDir::new("sweepsigma");
    ok(&kairos(&[
        "sweep",
        "--trigger",
        "predictive",
        "--critic",
        "pi",
        "--sigmas",
        "0.2,0.8",
        "--t-end",
        "10",
        "--out",
        tmp.s(),
    ]));
    assert!(tmp.path().join("sigma_0.8_report.json").is_file());
    let o = kairos(&["plot", tmp.s()]);
    ok(&o);
    assert!(String::from_utf8_lossy(&o.stdout).contains("3 figures"));
    assert_figure(
        tmp.path(),
        "sweep_tradeoff",
        &["Samples against σ", "σ of the threshold", "Cost against σ", "(cost "],
    );
    assert_figure(tmp.path(), "sweep_samples", &["σ = 0.2", "σ = 0.8"]);
    // No Table I beside a σ sweep.
    let svg = fs::read_to_string(tmp.path().join("sweep_tradeoff.svg")).unwrap();
    assert!(!svg.contains("paper, Table I"));
}

#[test]
fn demo_files_plot_as_latency_histograms() {
    let tmp = TempDir::new("demo");
    let lat =
        |p50: f64| serde_json::json!({"count": 3, "p50": p50, "p90": 90.0, "p99": 120.0, "p999": 120.0, "max": 120.0});
    let demo = serde_json::json!({
        "run": {"plant": "pendulum", "trigger": "paper", "trigger_params": {"delta": 0.7}, "latency_us": lat(60.0)},
        "baseline": {"plant": "pendulum", "trigger": "periodic", "trigger_params": {"period_s": 0.05}, "latency_us": lat(40.0)},
    });
    fs::write(tmp.path().join("demo.json"), demo.to_string()).unwrap();
    fs::write(
        tmp.path().join("latency_st.csv"),
        "latency_ns,count\n45000,1\n60000,1\n120000,1\n",
    )
    .unwrap();
    fs::write(
        tmp.path().join("latency_pe.csv"),
        "latency_ns,count\n30000,5\n40000,10\n2500000,1\n",
    )
    .unwrap();
    let o = kairos(&["plot", tmp.s()]);
    ok(&o);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("1 figure (PNG + SVG)"), "{stdout}");
    assert_figure(
        tmp.path(),
        "latency",
        &["latency (µs, log scale)", "share of samples", "p50 60 µs"],
    );
}

fn assert_user_error(args: &[&str], needle: &str) {
    let o = kairos(args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: not one line: {err}");
    assert!(err.contains(needle), "{args:?}: {err}");
}

#[test]
fn plot_of_a_missing_or_empty_or_broken_directory_exits_2_with_one_line() {
    let tmp = TempDir::new("bad");
    let missing = tmp.path().join("nope");
    assert_user_error(&["plot", missing.to_str().unwrap()], "no such directory");
    assert_user_error(&["plot", tmp.s()], "nothing to plot");
    fs::write(
        tmp.path().join("samples.csv"),
        "t_s,x1,u1,interval_s,w1\n0,1,oops,0.1,0.5\n",
    )
    .unwrap();
    assert_user_error(&["plot", tmp.s()], "samples.csv: line 2: not a number");
    fs::write(tmp.path().join("samples.csv"), "").unwrap();
    assert_user_error(&["plot", tmp.s()], "empty file");
    assert_user_error(&["plot", tmp.s(), "--t-max=-1"], "--t-max");
}

/// The stroke colours of the SVG's polylines, each with how many polylines use it.
fn polyline_strokes(svg: &str) -> std::collections::BTreeMap<String, usize> {
    let mut m = std::collections::BTreeMap::new();
    for part in svg.split("<polyline").skip(1) {
        let tag = &part[..part.find('>').unwrap_or(part.len())];
        if let Some(i) = tag.find("stroke=\"") {
            let c = &tag[i + 8..];
            *m.entry(c[..c.find('"').unwrap_or(0)].to_string()).or_insert(0) += 1;
        }
    }
    m
}

#[test]
fn two_run_directories_overlay_in_one_set_of_figures_named_by_dir_or_label() {
    let tmp = TempDir::new("overlay");
    let (a, b) = (tmp.path().join("paper"), tmp.path().join("predictive"));
    ok(&kairos(&["sim", "--t-end", "5", "--out", a.to_str().unwrap()]));
    ok(&kairos(&[
        "sim",
        "--t-end",
        "5",
        "--critic",
        "pi",
        "--trigger",
        "predictive",
        "--out",
        b.to_str().unwrap(),
    ]));
    let count = |d: &Path| fs::read_to_string(d.join("samples.csv")).unwrap().lines().count() - 1;
    let (na, nb) = (count(&a), count(&b));
    assert_ne!(na, nb, "two different runs");
    let out = tmp.path().join("figs");
    let o = kairos(&[
        "plot",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "--to",
        out.to_str().unwrap(),
    ]);
    ok(&o);
    assert!(String::from_utf8_lossy(&o.stdout).contains("5 figures"));
    assert_figure(
        &out,
        "overlay_weights",
        &["Ŵ1 (x1²)", "Ŵ3 (x2²)", "paper", "predictive"],
    );
    // Each run by its directory's name, a colour each: a polyline per run (and its legend
    // sample) in the first two colours of the palette.
    let samples = fs::read_to_string(out.join("overlay_samples.svg")).unwrap();
    assert!(samples.contains(&format!("paper — {na} samples")), "run A named");
    assert!(samples.contains(&format!("predictive — {nb} samples")), "run B named");
    let strokes = polyline_strokes(&samples);
    assert_eq!(strokes.get("#1F77B4"), Some(&2), "{strokes:?}");
    assert_eq!(strokes.get("#FF7F0E"), Some(&2), "{strokes:?}");
    assert_eq!(strokes.get("#2CA02C"), None, "no third run: {strokes:?}");
    assert_figure(
        &out,
        "overlay_states",
        &["x1 angle θ (rad)", "x2 angular rate ω (rad/s)", "paper", "predictive"],
    );
    let states = fs::read_to_string(out.join("overlay_states.svg")).unwrap();
    // Two panels (x1, x2), a line per run in each, plus the legend samples.
    assert_eq!(polyline_strokes(&states).get("#FF7F0E"), Some(&4));
    assert_figure(&out, "overlay_control", &["torque", "paper", "predictive"]);
    assert_figure(
        &out,
        "overlay_intervals",
        &["interval Δₖ (s)", "paper: self-triggered, δ = 0.7"],
    );
    // --label names them instead, one per directory.
    let o = kairos(&[
        "plot",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "--to",
        out.to_str().unwrap(),
        "--label",
        "eq. 35",
        "--label",
        "PI + prediction",
    ]);
    ok(&o);
    let samples = fs::read_to_string(out.join("overlay_samples.svg")).unwrap();
    assert!(samples.contains(&format!("PI + prediction — {nb} samples")));
    assert!(!samples.contains(&format!("paper — {na} samples")));
}

#[test]
fn an_overlay_of_a_missing_dir_or_of_different_plants_or_the_wrong_labels_exits_2_with_one_line() {
    let tmp = TempDir::new("overlay-bad");
    let (a, c) = (tmp.path().join("pend"), tmp.path().join("crane"));
    ok(&kairos(&["sim", "--t-end", "2", "--out", a.to_str().unwrap()]));
    ok(&kairos(&[
        "sim",
        "--plant",
        "crane",
        "--t-end",
        "2",
        "--out",
        c.to_str().unwrap(),
    ]));
    let (a, c) = (a.to_str().unwrap(), c.to_str().unwrap());
    let missing = tmp.path().join("nope");
    assert_user_error(&["plot", a, missing.to_str().unwrap()], "no such directory");
    let msg = format!("{a} (2 states, 1 input) and {c} (4 states, 1 input) are runs of different plants");
    assert_user_error(&["plot", a, c], &msg);
    assert_user_error(
        &["plot", a, a, "--label", "one"],
        "--label given 1 times for 2 directories",
    );
    assert_user_error(&["plot", a, "--label", "one"], "two or more directories");
    let empty = tmp.path().join("empty");
    fs::create_dir_all(&empty).unwrap();
    assert_user_error(&["plot", a, empty.to_str().unwrap()], "has no run to overlay");
    assert!(!Path::new(a).join("overlay_states.png").exists(), "nothing drawn");
    // Runs of one plant with different critic bases overlay without the weights figure.
    let p = tmp.path().join("paperbasis");
    ok(&kairos(&[
        "sim",
        "--plant",
        "crane",
        "--basis",
        "paper",
        "--t-end",
        "2",
        "--out",
        p.to_str().unwrap(),
    ]));
    let o = kairos(&["plot", c, p.to_str().unwrap(), "--json"]);
    ok(&o);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let want = [
        "overlay_states",
        "overlay_control",
        "overlay_samples",
        "overlay_intervals",
    ];
    assert_eq!(v["figures"], serde_json::json!(want));
}
