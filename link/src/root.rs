//! The run's directory under the user's root. kairos only ever creates and removes its own
//! subdirectory `<root>/kairos-<hash of the run id>/` (owner-only, 0700; a hash, not the id,
//! because iceoryx2's socket paths under it must fit 107 bytes) and the files in it; the root itself is
//! created when missing (0700) but never changed or deleted. A root that others could tamper
//! with, or that kairos cannot use, is refused before anything starts.

use std::os::unix::fs::{DirBuilderExt, MetadataExt};
use std::path::{Path, PathBuf};

use crate::error::LinkError;

fn bad(msg: String) -> LinkError {
    LinkError::BadRoot(msg)
}

/// This process's effective uid.
fn euid() -> u32 {
    // SAFETY: geteuid has no failure mode.
    unsafe { libc::geteuid() }
}

/// Length of the run directory's name.
pub const DIR_NAME_LEN: usize = 13;

/// The run directory's name: `kairos-` and 6 hex digits of the run id's FNV-1a hash.
pub fn dir_name(run_id: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in run_id.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("kairos-{:06x}", h & 0xff_ffff)
}

/// Check `root` (create it, 0700, when missing): a symlink, a non-directory, or a directory
/// owned by another user and writable by others is refused. Nothing in it is touched.
pub fn check_root(root: &Path) -> Result<(), LinkError> {
    let shown = root.display();
    // Without its trailing slashes: `/tmp/L/` names what the link /tmp/L points to, so the
    // link itself would go unseen.
    let bare = root.to_str().map(|s| s.trim_end_matches('/')).filter(|s| !s.is_empty());
    let root = bare.map_or(root, Path::new);
    match std::fs::symlink_metadata(root) {
        Ok(md) => {
            if md.file_type().is_symlink() {
                return Err(bad(format!("'{shown}' is a symbolic link (give the directory itself)")));
            }
            if !md.is_dir() {
                return Err(bad(format!("'{shown}' is not a directory")));
            }
            if md.uid() != euid() && md.mode() & 0o022 != 0 {
                return Err(bad(format!(
                    "'{shown}' is owned by another user (uid {}) and writable by others: pick a directory of your own",
                    md.uid()
                )));
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            std::fs::DirBuilder::new()
                .recursive(true)
                .mode(0o700)
                .create(root)
                .map_err(|e| bad(format!("cannot create '{shown}': {e}")))?;
        }
        Err(e) => return Err(bad(format!("cannot use '{shown}': {e}"))),
    }
    Ok(())
}

/// Check (or create) `root` and create the run's directory in it; returns that directory.
pub fn prepare(root: &Path, run_id: &str) -> Result<PathBuf, LinkError> {
    check_root(root)?;
    let shown = root.display();
    let dir = root.join(dir_name(run_id));
    match std::fs::DirBuilder::new().mode(0o700).create(&dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            let md =
                std::fs::symlink_metadata(&dir).map_err(|e| bad(format!("cannot use '{}': {e}", dir.display())))?;
            if md.file_type().is_symlink() || !md.is_dir() || md.uid() != euid() {
                return Err(bad(format!(
                    "'{}' exists and is not a directory of this user's: kairos will not use it",
                    dir.display()
                )));
            }
        }
        Err(e) => return Err(bad(format!("cannot create a directory in '{shown}': {e}"))),
    }
    // Probe: a root that accepts mkdir but not files (or a pseudo file system) is refused
    // here, not by the roles after they started.
    let probe = dir.join(format!(".kairos-probe-{}", std::process::id()));
    std::fs::write(&probe, b"")
        .and_then(|_| std::fs::remove_file(&probe))
        .map_err(|e| {
            let _ = std::fs::remove_dir(&dir);
            bad(format!("cannot write in '{shown}': {e}"))
        })?;
    Ok(dir)
}
