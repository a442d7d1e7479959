//! Inputs that used to hang, panic or abort the `kairos` binary. Each must now exit 2 with one
//! stderr line naming the field (and the bound where there is one), within a hard timeout,
//! and print nothing on stdout.

use std::io::Read;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const KAIROS: &str = env!("CARGO_BIN_EXE_kairos");
const TIMEOUT: Duration = Duration::from_secs(20);

/// A per-test directory under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> TempDir {
        let dir = std::env::temp_dir().join(format!("kairos-inputs-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }
    fn write(&self, name: &str, text: &str) -> String {
        let p = self.0.join(name);
        std::fs::write(&p, text).unwrap();
        p.display().to_string()
    }
    fn path(&self, name: &str) -> String {
        self.0.join(name).display().to_string()
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

struct Run {
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

/// Run kairos with `args`; kill it and fail the test after [`TIMEOUT`].
fn kairos(args: &[&str]) -> Run {
    let mut child = Command::new(KAIROS)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run kairos");
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if start.elapsed() > TIMEOUT {
            let _ = child.kill();
            let _ = child.wait();
            panic!("kairos {args:?} did not return within {TIMEOUT:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let (mut stdout, mut stderr) = (String::new(), String::new());
    child.stdout.take().unwrap().read_to_string(&mut stdout).unwrap();
    child.stderr.take().unwrap().read_to_string(&mut stderr).unwrap();
    Run {
        code: status.code(),
        stdout,
        stderr,
    }
}

/// Exit 2, nothing on stdout, exactly one stderr line containing every one of `want`.
fn refused(args: &[&str], want: &[&str]) {
    let r = kairos(args);
    let lines = r.stderr.lines().count();
    assert!(
        r.code == Some(2) && lines == 1 && r.stdout.is_empty() && want.iter().all(|w| r.stderr.contains(w)),
        "kairos {args:?}: code {:?}, {lines} stderr lines, want {want:?} in: {}stdout: {}",
        r.code,
        r.stderr,
        r.stdout
    );
}

fn plant(x0: &str, f1: &str, extra: &str) -> String {
    format!("name = \"t\"\nx0 = {x0}\n[dynamics]\nf = [\"x2\", \"{f1}\"]\ng = [[\"0\"], [\"1\"]]\n{extra}")
}

#[test]
fn huge_x0_is_refused_by_sim_train_and_demo_naming_x0_and_the_bound() {
    let dir = TempDir::new("x0");
    for x0 in ["[1e200, -1.0]", "[2e154, 0.0]", "[1e7, 0.0]"] {
        let p = dir.write("big.toml", &plant(x0, "-x1 - x2", ""));
        for cmd in ["sim", "train", "demo"] {
            refused(&[cmd, "--plant", &p], &["x0", "1e6"]);
        }
    }
}

#[test]
fn huge_region_is_refused_by_sim_train_and_demo_naming_the_bound() {
    for cmd in ["sim", "train", "demo"] {
        refused(&[cmd, "--region", "1e200"], &["--region", "1e6", "got 1e200"]);
        refused(&[cmd, "--region", "1e200", "--critic", "pi"], &["--region", "1e6"]);
    }
}

#[test]
fn a_plant_singular_at_the_origin_is_refused_not_run() {
    let dir = TempDir::new("singular");
    for f1 in ["1/x1", "-x1/x1", "ln(abs(x1))"] {
        let p = dir.write("s.toml", &plant("[1.0, -1.0]", f1, ""));
        for cmd in ["sim", "train"] {
            refused(&[cmd, "--plant", &p], &["dynamics.f[1]", "not finite"]);
        }
    }
    let g = dir.write(
        "g.toml",
        "name = \"t\"\nx0 = [1.0, -1.0]\n[dynamics]\nf = [\"x2\", \"-x1\"]\ng = [[\"0\"], [\"1/x2\"]]\n",
    );
    refused(&["train", "--plant", &g], &["dynamics.g[1][0]"]);
}

#[test]
fn a_plant_singular_inside_the_region_is_refused() {
    let dir = TempDir::new("omega");
    // Finite at the origin and at x0, infinite at x1 = 0.5, which the estimate's grid visits.
    let p = dir.write("s.toml", &plant("[1.0, -1.0]", "-x1 + 1/(x1 - 0.5)", ""));
    refused(&["sim", "--plant", &p], &["dynamics.f[1]", "not finite"]);
}

#[test]
fn states_beyond_the_bound_are_refused_before_allocating() {
    for cmd in ["sim", "train"] {
        refused(
            &[cmd, "--critic", "pi", "--states", "4000000000"],
            &["--states", "1000000"],
        );
    }
    refused(&["train", "--states", "1000001"], &["--states", "1000000"]);
}

#[test]
fn intervals_beyond_the_step_bound_are_refused() {
    // Δ_max as a count of 1 ms steps saturated u64: the event and predictive runs never ended.
    for trigger in ["event", "predictive", "periodic"] {
        refused(
            &["sim", "--trigger", trigger, "--max-interval", "1e300"],
            &["--max-interval", "1e9"],
        );
    }
    refused(
        &["sim", "--trigger", "periodic", "--period", "1e300"],
        &["--period", "1e9"],
    );
    refused(&["sim", "--t-end", "1", "--dt", "1e-12"], &["--t-end", "1e9"]);
}

#[test]
fn scientific_notation_is_accepted_in_expressions() {
    let dir = TempDir::new("sci");
    let p = dir.write(
        "sci.toml",
        "name = \"sci\"\nx0 = [1.0, -1.0]\n[dynamics]\nf = [\"x2\", \"-1e1*x1 - 2.5E-0*x2\"]\ng = [[\"0\"], [\"1e0\"]]\n",
    );
    let r = kairos(&["sim", "--plant", &p, "--t-end", "2", "--json"]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
}

#[test]
fn a_directory_or_a_fifo_as_plant_is_named_as_such() {
    let dir = TempDir::new("kinds");
    refused(&["sim", "--plant", &dir.path("")], &["--plant", "is a directory"]);
    let fifo = dir.path("plant.toml");
    let made = Command::new("mkfifo").arg(&fifo).status().is_ok_and(|s| s.success());
    assert!(made, "mkfifo failed");
    // Nobody writes the FIFO: opening it for reading would block forever.
    refused(&["sim", "--plant", &fifo], &["--plant", "is not a regular file"]);
    refused(
        &["sim", "--plant", &dir.path("missing.toml")],
        &["--plant", "no such file"],
    );
}

#[test]
fn bad_weights_and_gains_are_reported_against_their_field() {
    let dir = TempDir::new("weights");
    let cases = [
        ("[cost]\nq = [1e300, 1.0]\n", "cost.q"),
        ("[cost]\nq = [nan, 1.0]\n", "cost.q"),
        ("[cost]\nr = [inf]\n", "cost.r"),
        ("[cost]\nr = [1e300]\n", "cost.r"),
        ("[cost]\nr = [1e-300]\n", "cost.r"),
    ];
    for (extra, field) in cases {
        let p = dir.write("w.toml", &plant("[1.0, -1.0]", "-x1 - x2", extra));
        for cmd in ["sim", "train"] {
            refused(&[cmd, "--plant", &p], &[field]);
        }
    }
    for g in ["1e300", "1e400", "1/0"] {
        let text =
            format!("name = \"t\"\nx0 = [1.0, -1.0]\n[dynamics]\nf = [\"x2\", \"-x1\"]\ng = [[\"0\"], [\"{g}\"]]\n");
        let p = dir.write("g.toml", &text);
        refused(&["train", "--plant", &p], &["dynamics.g[1][0]"]);
    }
}

#[test]
fn the_readme_spelling_of_w0_is_accepted_by_init() {
    for spelling in ["w0", "W0"] {
        let r = kairos(&["train", "--init", spelling, "--region", "0.05", "--json"]);
        assert_eq!(r.code, Some(0), "--init {spelling}: {}", r.stderr);
        assert!(r.stdout.contains("\"init\":\"w0\""), "--init {spelling}: {}", r.stdout);
    }
    refused(&["train", "--init", "best"], &["--init", "auto, lqr, zero, w0"]);
}
