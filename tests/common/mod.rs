//! Helpers for end-to-end tests: unique run ids and roots, a hard timeout that kills the
//! whole process group, and checks that nothing is left behind.
#![allow(dead_code)]

use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// A unique run id for a test (prefix kairos_<id>_ in /dev/shm).
pub fn run_id(tag: &str) -> String {
    format!("t{}{}", std::process::id(), tag)
}

/// A private root path for the test's iceoryx2 files.
pub fn root(id: &str) -> PathBuf {
    std::env::temp_dir().join(format!("kt-{id}"))
}

/// Run `kairos ARGS` in its own process group; kill the whole group after `timeout`; nothing
/// of the group may outlive it.
pub fn kairos(args: &[&str], timeout: Duration) -> Output {
    Group::spawn(args).wait(timeout)
}

/// Parse the JSON object on stdout.
pub fn json(out: &Output) -> serde_json::Value {
    let s = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(s.trim()).unwrap_or_else(|e| {
        panic!(
            "stdout is not one JSON object ({e}): {s}\nstderr: {}",
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

/// Files named with the run's prefix in /dev/shm, plus anything under its root.
pub fn leftovers(id: &str, root: &std::path::Path) -> Vec<PathBuf> {
    let mut v = Vec::new();
    // A demo's runs are <id>-st and <id>-pe; a run's own prefix ends in '.'.
    let prefixes = [format!("kairos_{id}-"), format!("kairos_{id}.")];
    if let Ok(rd) = std::fs::read_dir("/dev/shm") {
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            if prefixes.iter().any(|p| name.starts_with(p)) {
                v.push(e.path());
            }
        }
    }
    fn walk(p: &std::path::Path, v: &mut Vec<PathBuf>) {
        if let Ok(rd) = std::fs::read_dir(p) {
            for e in rd.flatten() {
                let path = e.path();
                if path.is_dir() {
                    walk(&path, v);
                } else {
                    v.push(path);
                }
            }
        }
    }
    walk(root, &mut v);
    v
}

/// Run `kairos demo --json` with `extra` flags under a fresh run id and root (killed after
/// `timeout`); assert it succeeded and left no file behind; return its report.
pub fn demo(tag: &str, extra: &[&str], timeout: Duration) -> serde_json::Value {
    run_json("demo", tag, extra, timeout)
}

/// `kairos SUB --json --run-id ID --root ROOT EXTRA…` under a fresh id and root (killed after
/// `timeout`): it succeeded and left no file behind; its report.
pub fn run_json(sub: &str, tag: &str, extra: &[&str], timeout: Duration) -> serde_json::Value {
    let id = run_id(tag);
    let root = root(&id);
    let root_s = root.to_str().unwrap().to_string();
    let mut args = vec![sub, "--json", "--run-id", &id, "--root", &root_s];
    args.extend_from_slice(extra);
    let out = kairos(&args, timeout);
    assert!(
        out.status.success(),
        "{sub} failed: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
    let v = json(&out);
    let left = leftovers(&id, &root);
    assert!(left.is_empty(), "files left behind: {left:?}");
    let _ = std::fs::remove_dir_all(&root);
    v
}

/// A kairos child in its own process group, killed (group and all) if it outlives `timeout`
/// or the test.
pub struct Group {
    child: Option<Child>,
    pgid: i32,
    what: String,
}

impl Group {
    pub fn spawn(args: &[&str]) -> Group {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_kairos"));
        cmd.args(args);
        Group::spawn_command(cmd, format!("kairos {args:?}"))
    }

    /// Start `cmd` (a wrapper of kairos: setpriv, prlimit…) in a process group of its own.
    pub fn spawn_command(mut cmd: Command, what: String) -> Group {
        let child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .process_group(0)
            .spawn()
            .expect("spawn kairos");
        Group {
            pgid: child.id() as i32,
            child: Some(child),
            what,
        }
    }

    /// Send `sig` to the leader only.
    pub fn signal(&self, sig: i32) {
        // SAFETY: signalling our own child.
        unsafe { libc::kill(self.pgid, sig) };
    }

    /// The leader's pid.
    pub fn pid(&self) -> i32 {
        self.pgid
    }

    /// Wait for it (at most `timeout`, then kill it and fail) and collect its output.
    pub fn wait(mut self, timeout: Duration) -> Output {
        let mut child = self.child.take().expect("waited once");
        let t0 = Instant::now();
        while child.try_wait().expect("try_wait").is_none() {
            if t0.elapsed() > timeout {
                // SAFETY: our own child's process group.
                unsafe { libc::kill(-self.pgid, libc::SIGKILL) };
                let _ = child.wait();
                panic!("{} exceeded its {timeout:?} timeout and was killed", self.what);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let out = child.wait_with_output().expect("output");
        // SAFETY: probing the group with signal 0.
        let alive = unsafe { libc::kill(-self.pgid, 0) } == 0;
        assert!(!alive, "processes of {} outlived it", self.what);
        out
    }
}

impl Drop for Group {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            // SAFETY: our own child's process group (a test that failed before waiting).
            unsafe { libc::kill(-self.pgid, libc::SIGKILL) };
            let _ = c.wait();
        }
    }
}

/// A per-test directory under the system temp dir (`tag` unique within a test file), removed on
/// drop.
pub struct TempDir(PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> TempDir {
        let dir = std::env::temp_dir().join(format!("kairos-tmp-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }
    pub fn path(&self) -> &std::path::Path {
        &self.0
    }
    pub fn join(&self, name: &str) -> String {
        self.0.join(name).display().to_string()
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// `kairos ARGS` is refused: exit 2, one stderr line containing each of `want`, nothing on
/// stdout (30 s timeout).
pub fn refused(args: &[&str], want: &[&str]) {
    let out = kairos(args, Duration::from_secs(30));
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {e}");
    assert_eq!(e.lines().count(), 1, "{args:?}: {e}");
    for w in want {
        assert!(e.contains(w), "{args:?}: want '{w}' in {e}");
    }
    assert!(
        out.stdout.is_empty(),
        "{args:?} printed {}",
        String::from_utf8_lossy(&out.stdout)
    );
}
