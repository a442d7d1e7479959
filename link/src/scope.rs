//! A run's iceoryx2 scope: its own file prefix and root path, so runs never collide; nodes of
//! the run; dead-node cleanup; and removal of everything the run left in /dev/shm and the root.

use std::path::{Path, PathBuf};

use iceoryx2::prelude::{
    CallbackProgression, Config, FileName, Node, NodeBuilder, NodeName, NodeState, SemanticString, SignalHandlingMode,
};
use iceoryx2::service::Service;

use crate::error::LinkError;
use crate::Ipc;

fn ipc_err(what: impl Into<String>, e: impl std::fmt::Debug) -> LinkError {
    LinkError::ipc(what, e)
}

/// Longest run id (the prefix and root path must fit Unix socket paths).
pub const MAX_RUN_ID: usize = 24;

/// A run's iceoryx2 scope: its own file prefix and root path.
#[derive(Debug, Clone)]
pub struct RunScope {
    run_id: String,
    pub(crate) prefix: String,
    pub(crate) root: PathBuf,
    config: Config,
}

/// The run's trace files: the actuator's state rows and cycles, the controller's samples
/// (`RunScope::trace_path`).
pub const TRACE_FILES: [&str; 3] = ["trace.csv", "cycles.csv", "samples.csv"];

impl RunScope {
    /// Files of the run are named `kairos_<run_id>.…` in /dev/shm and live in the run's own
    /// directory `<root>/<run_id>/` (see [`crate::root`]).
    pub fn new(run_id: &str, root: &Path) -> Result<RunScope, LinkError> {
        check_run_id(run_id)?;
        check_root_path(root)?;
        check_socket_room(root, run_id)?;
        let dir = crate::root::prepare(root, run_id)?;
        RunScope::at(run_id, dir)
    }

    /// The scope of a run that is already there, for an observer (`kairos watch`): the same
    /// checks as [`RunScope::new`], but nothing is created — `None` while the run's directory
    /// does not exist.
    pub fn existing(run_id: &str, root: &Path) -> Result<Option<RunScope>, LinkError> {
        check_run_id(run_id)?;
        check_root_path(root)?;
        check_socket_room(root, run_id)?;
        let dir = root.join(crate::root::dir_name(run_id));
        match std::fs::symlink_metadata(&dir) {
            Ok(md) if md.is_dir() => RunScope::at(run_id, dir).map(Some),
            _ => Ok(None),
        }
    }

    /// The scope of run `run_id` whose directory is `dir`.
    fn at(run_id: &str, dir: PathBuf) -> Result<RunScope, LinkError> {
        // Ends in '.', which run ids cannot contain: `kairos_lab.` is not a prefix of the files
        // of run `lab_2` (`kairos_lab_2.`), so one run's cleanup never touches another's.
        let prefix = format!("kairos_{run_id}.");
        let mut config = Config::default();
        config.global.prefix = FileName::new(prefix.as_bytes()).map_err(|e| ipc_err("prefix", e))?;
        let dir_s = format!("{}/", dir.to_str().unwrap_or_default());
        let path = iceoryx2::prelude::Path::new(dir_s.as_bytes()).map_err(|e| LinkError::BadRoot(format!("{e:?}")))?;
        config.global.set_root_path(&path);
        Ok(RunScope {
            run_id: run_id.into(),
            prefix,
            root: dir,
            config,
        })
    }

    /// The run id.
    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// The file prefix in /dev/shm.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The run's own directory (`<root>/<run_id>/`), where its files live.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The iceoryx2 config of the run.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// A node of this run. iceoryx2's own log is set to errors only: kairos reports what
    /// matters in its JSON.
    pub fn node(&self, name: &str) -> Result<Node<Ipc>, LinkError> {
        self.node_of::<Ipc>(name)
    }

    /// A node of this run over any iceoryx2 service type (`ipc` between processes, `local`
    /// between the threads of one process, as the roles' in-process tests use).
    pub fn node_of<S: Service>(&self, name: &str) -> Result<Node<S>, LinkError> {
        iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
        let node = self.build_node::<S>(name, SignalHandlingMode::HandleTerminationRequests)?;
        self.tighten_permissions();
        Ok(node)
    }

    /// A node for an observer of the run (`kairos watch`): it leaves the process's signals to
    /// the caller, and iceoryx2 is silent (the run may remove the observer's files under it
    /// when it ends, which iceoryx2 would log as errors). Nothing of the run is changed.
    pub fn observer_node(&self, name: &str) -> Result<Node<crate::Ipc>, LinkError> {
        iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Fatal);
        self.build_node(name, SignalHandlingMode::Disabled)
    }

    fn build_node<S: Service>(&self, name: &str, signals: SignalHandlingMode) -> Result<Node<S>, LinkError> {
        let node_name = NodeName::new(name).map_err(|e| ipc_err("node name", e))?;
        NodeBuilder::new()
            .name(&node_name)
            .config(&self.config)
            .signal_handling_mode(signals)
            .create::<S>()
            .map_err(|e| ipc_err(format!("create node {name}"), e))
    }

    /// Make every file of the run in /dev/shm owner-only (0600). iceoryx2 creates its data
    /// segments 0600 but its global management segment world-writable (0666).
    pub fn tighten_permissions(&self) -> usize {
        use std::os::unix::fs::PermissionsExt;
        let mut changed = 0;
        for f in self.leftovers() {
            if let Ok(md) = std::fs::metadata(&f) {
                let mode = md.permissions().mode() & 0o777;
                if mode & 0o077 != 0 {
                    let _ = std::fs::set_permissions(&f, std::fs::Permissions::from_mode(mode & 0o700));
                    changed += 1;
                }
            }
        }
        changed
    }

    /// Find nodes of this run whose process died and remove their stale resources
    /// (iceoryx2 dead-node detection). Returns how many dead nodes were cleaned.
    pub fn remove_dead_nodes(&self) -> usize {
        let mut dead = Vec::new();
        let _ = Node::<Ipc>::list(&self.config, |state| {
            if let NodeState::Dead(view) = state {
                dead.push(view);
            }
            CallbackProgression::Continue
        });
        let n = dead.len();
        for view in dead {
            let _ = view.try_remove_stale_resources();
        }
        n
    }

    /// Files of this run (named with its prefix) in /dev/shm and under the root path.
    pub fn leftovers(&self) -> Vec<PathBuf> {
        let mut out = Vec::new();
        if let Ok(rd) = std::fs::read_dir("/dev/shm") {
            for e in rd.flatten() {
                if e.file_name().to_string_lossy().starts_with(&self.prefix) {
                    out.push(e.path());
                }
            }
        }
        fn walk(p: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
            if let Ok(rd) = std::fs::read_dir(p) {
                for e in rd.flatten() {
                    let path = e.path();
                    if path.is_dir() {
                        walk(&path, prefix, out);
                    } else if e.file_name().to_string_lossy().starts_with(prefix) {
                        out.push(path);
                    }
                }
            }
        }
        walk(&self.root, &self.prefix, &mut out);
        out
    }

    /// Remove everything the run left behind (after every process of it has ended): its files
    /// in /dev/shm and in its directory, then the directory if it is empty. Returns how many
    /// files were removed.
    pub fn cleanup(&self) -> usize {
        self.cleanup_but(false)
    }

    /// [`RunScope::cleanup`], but when `keep_traces` the run's trace files
    /// ([`RunScope::trace_path`]) stay for the supervisor that collects them (and removes the
    /// rest after). Returns how many files were removed.
    pub fn cleanup_but(&self, keep_traces: bool) -> usize {
        let traces = TRACE_FILES.map(|f| self.trace_path(f));
        let mut files = self.leftovers();
        files.retain(|f| !(keep_traces && traces.contains(f)));
        for f in &files {
            let _ = std::fs::remove_file(f);
        }
        // Then the directories left empty, the run's own last (never the root above it).
        fn prune(p: &Path) {
            if let Ok(rd) = std::fs::read_dir(p) {
                for e in rd.flatten() {
                    if e.file_type().is_ok_and(|t| t.is_dir()) {
                        prune(&e.path());
                    }
                }
            }
            let _ = std::fs::remove_dir(p);
        }
        prune(&self.root);
        files.len()
    }
}

/// A root must be an absolute UTF-8 path.
fn check_root_path(root: &Path) -> Result<(), LinkError> {
    let root_s = root.to_str().ok_or_else(|| LinkError::BadRoot("not UTF-8".into()))?;
    if !root.is_absolute() {
        return Err(LinkError::BadRoot(format!(
            "'{}' must be an absolute path",
            root_s.trim_end_matches('/')
        )));
    }
    // iceoryx2's paths take printable ASCII only (it said "ExceedsMaximumLength" of others,
    // after the run's directory was made); refused here, before anything is created.
    // (Nor the characters iceoryx2's paths refuse.)
    let refused = |c: char| !(c.is_ascii_graphic() || c == ' ') || "\"<>|?*\\".contains(c);
    if let Some(c) = root_s.chars().find(|c| refused(*c)) {
        return Err(LinkError::BadRoot(format!(
            "{root_s:?} has the character {c:?}: a root path is printable ASCII without \" < > | ? * \\"
        )));
    }
    Ok(())
}

/// iceoryx2's event sockets live at `<run dir>/<prefix><30 digits>.event`, and a Unix socket
/// path has at most 107 bytes: the root and the run id together must leave room for that.
pub fn check_socket_room(root: &Path, run_id: &str) -> Result<(), LinkError> {
    check_socket_room_with(root, run_id, 0)
}

/// [`check_socket_room`] for the runs `<run_id><suffix>` of a supervisor (the demo's `-st` and
/// `-pe`: `suffix_len` 3). The message names `run_id` as the user gave it, and the room left
/// for it.
pub fn check_socket_room_with(root: &Path, run_id: &str, suffix_len: usize) -> Result<(), LinkError> {
    let root_s = root.to_str().unwrap_or_default().trim_end_matches('/');
    let prefix_len = "kairos_".len() + run_id.len() + suffix_len + 1;
    let dir_len = root_s.len() + 1 + crate::root::DIR_NAME_LEN + 1;
    if dir_len + prefix_len + 37 > 107 {
        return Err(LinkError::BadRoot(format!(
            "'{root_s}' is too long for run id '{run_id}': the two together must stay within {} bytes (Unix socket paths)",
            107 - 37 - 8 - crate::root::DIR_NAME_LEN - 2 - suffix_len
        )));
    }
    Ok(())
}

/// A run id names files and directories: 1–24 of [A-Za-z0-9_-], not starting with '-' (it
/// would read as a flag).
pub fn check_run_id(run_id: &str) -> Result<(), LinkError> {
    let ok = !run_id.is_empty()
        && run_id.len() <= MAX_RUN_ID
        && !run_id.starts_with('-')
        && run_id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if ok {
        Ok(())
    } else {
        Err(LinkError::BadRunId(run_id.into()))
    }
}
