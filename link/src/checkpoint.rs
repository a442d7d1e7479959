//! Checkpoints: what a restarted role reloads. One JSON file per role under the run's root,
//! named with the run's prefix (so the run's cleanup removes it), written atomically
//! (write, then rename) and owner-only.

use std::path::PathBuf;

use crate::scope::RunScope;

impl RunScope {
    /// Path of a role's checkpoint file (under the root, named with the run's prefix, so
    /// the run's cleanup removes it).
    pub fn checkpoint_path(&self, role: &str) -> PathBuf {
        self.root.join(format!("{}{role}.ckpt", self.prefix))
    }

    /// Write a role's checkpoint atomically (write, then rename), owner-only.
    pub fn write_checkpoint<T: serde::Serialize>(&self, role: &str, value: &T) -> std::io::Result<()> {
        use std::io::Write;
        use std::os::unix::fs::OpenOptionsExt;
        let path = self.checkpoint_path(role);
        let tmp = path.with_extension("ckpt.tmp");
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .mode(0o600)
            .open(&tmp)?;
        f.write_all(&serde_json::to_vec(value).map_err(std::io::Error::other)?)?;
        drop(f);
        std::fs::rename(tmp, path)
    }

    /// Read a role's checkpoint, if one was written.
    pub fn read_checkpoint<T: serde::de::DeserializeOwned>(&self, role: &str) -> Option<T> {
        let bytes = std::fs::read(self.checkpoint_path(role)).ok()?;
        serde_json::from_slice(&bytes).ok()
    }
}

/// A role's checkpoint writer: writes only when checkpoints are on (building the value only
/// then — the sensor's walks its jitter histogram) and keeps the first failure for the report.
#[derive(Debug)]
pub struct Checkpointer<'a> {
    scope: &'a RunScope,
    role: &'static str,
    on: bool,
    /// The first checkpoint that could not be written.
    pub error: Option<String>,
}

impl<'a> Checkpointer<'a> {
    /// Checkpoints of `role` in `scope`, written when `on`.
    pub fn new(scope: &'a RunScope, role: &'static str, on: bool) -> Self {
        Checkpointer {
            scope,
            role,
            on,
            error: None,
        }
    }

    /// Whether checkpoints are written.
    pub fn on(&self) -> bool {
        self.on
    }

    /// Write the checkpoint `c()` builds (when checkpoints are on).
    pub fn save<T: serde::Serialize>(&mut self, c: impl FnOnce() -> T) {
        if self.on {
            if let Err(e) = self.scope.write_checkpoint(self.role, &c()) {
                self.error.get_or_insert_with(|| e.to_string());
            }
        }
    }
}

impl RunScope {
    /// Path of one of the run's trace files ([`crate::scope::TRACE_FILES`]: `trace.csv` and `cycles.csv` of
    /// the actuator, `samples.csv` of the controller, with `LoopOptions::trace`): in the run's directory, named with its prefix,
    /// so the run's cleanup removes it if nobody collected it.
    pub fn trace_path(&self, file: &str) -> PathBuf {
        self.root.join(format!("{}{file}", self.prefix))
    }

    /// Append `lines` to the trace file `file`, writing `header` first when the file is new
    /// or empty (a restarted role goes on where its predecessor's last flush ended). Owner-only.
    pub fn append_trace(&self, file: &str, header: &str, lines: &str) -> std::io::Result<()> {
        use std::io::Write;
        use std::os::unix::fs::OpenOptionsExt;
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .create(true)
            .mode(0o600)
            .open(self.trace_path(file))?;
        let mut text = String::new();
        if f.metadata()?.len() == 0 {
            text.push_str(header);
        }
        text.push_str(lines);
        f.write_all(text.as_bytes())
    }

    /// Publish the run's plant epoch (CLOCK_MONOTONIC ns of plant time 0), so a supervisor
    /// can time faults and stalls on the plant clock (a checkpoint file like the roles').
    pub fn write_epoch(&self, epoch_ns: u64) -> std::io::Result<()> {
        self.write_checkpoint("epoch", &epoch_ns)
    }

    /// The run's plant epoch, once the actuator has published it.
    pub fn read_epoch(&self) -> Option<u64> {
        self.read_checkpoint::<u64>("epoch").filter(|&e| e != 0)
    }
}

/// A role's trace file (with `LoopOptions::trace`): the rows it recorded, appended in CSV as
/// the run goes (at each checkpoint and at the end), so that a restarted role continues the
/// file its predecessor wrote. Keeps the first failure for the report.
#[derive(Debug)]
pub struct TraceFile {
    file: &'static str,
    header: String,
    on: bool,
    written: usize,
    /// The first write that failed.
    pub error: Option<String>,
}

impl TraceFile {
    /// The trace file `file` (see [`RunScope::trace_path`]) with CSV header `header`, written
    /// when `on`.
    pub fn new(file: &'static str, header: String, on: bool) -> TraceFile {
        TraceFile {
            file,
            header,
            on,
            written: 0,
            error: None,
        }
    }

    /// Append the rows not written yet (`rows` holds every row this process recorded), each
    /// as `line` formats it.
    pub fn flush<T>(&mut self, scope: &RunScope, rows: &[T], line: impl Fn(&T) -> String) {
        if !self.on || self.written >= rows.len() {
            return;
        }
        let text: String = rows[self.written..].iter().map(line).collect();
        match scope.append_trace(self.file, &self.header, &text) {
            Ok(()) => self.written = rows.len(),
            Err(e) => {
                self.error.get_or_insert_with(|| format!("{}: {e}", self.file));
            }
        }
    }
}
