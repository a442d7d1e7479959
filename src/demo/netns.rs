//! Two hosts on one machine: two network namespaces joined by a veth pair, with addresses
//! that exist only inside them (10.77.0.1/24 on host a, 10.77.0.2/24 on host b), made with
//! iproute2 and removed when the demo ends (docs/hosts.md). A demo killed with SIGKILL cannot
//! remove its pair; the next `--hosts 2` removes the pairs whose demo is gone (the demo's pid
//! is in their names).

use std::ffi::CString;
use std::fs::File;
use std::os::fd::AsRawFd;
use std::os::unix::ffi::OsStrExt;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Command, Stdio};

use anyhow::{bail, Result};

use crate::error::user_msg;

/// Host a's address (sensor and actuator).
pub const ADDR_A: &str = "10.77.0.1";
/// Host b's address (controller).
pub const ADDR_B: &str = "10.77.0.2";
const PREFIX: &str = "kairos-";

/// The two namespaces and their link.
pub struct Netns {
    /// Namespace names, host a then b.
    pub names: [String; 2],
    /// The veth ends, in a then in b.
    pub veths: [String; 2],
}

fn ip(args: &[&str]) -> Result<String> {
    let out = Command::new("ip").args(args).stdin(Stdio::null()).output();
    let out = match out {
        Ok(o) => o,
        Err(e) => bail!("ip {}: {e}", args.join(" ")),
    };
    if !out.status.success() {
        bail!("ip {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim());
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// Whether this process may create network namespaces; the error is the user's (exit 2).
pub fn check_rights() -> Result<()> {
    // SAFETY: geteuid has no failure mode.
    if unsafe { libc::geteuid() } != 0 {
        return Err(user_msg(
            "--hosts 2: needs root (network namespaces and a veth pair are created for the two hosts)",
        ));
    }
    if Command::new("ip")
        .arg("-V")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_err()
    {
        return Err(user_msg("--hosts 2: needs iproute2's `ip` on PATH"));
    }
    Ok(())
}

/// Remove the namespaces of demos that are gone (SIGKILLed before they cleaned up).
fn remove_stale() {
    let Ok(list) = ip(&["netns", "list"]) else { return };
    for name in list.lines().filter_map(|l| l.split_whitespace().next()) {
        let Some(rest) = name.strip_prefix(PREFIX) else {
            continue;
        };
        let Some(pid) = rest.split('-').next().and_then(|p| p.parse::<i32>().ok()) else {
            continue;
        };
        // SAFETY: signal 0 only asks whether the process exists.
        let alive = unsafe { libc::kill(pid, 0) } == 0;
        if !alive {
            let _ = ip(&["netns", "del", name]);
        }
    }
}

impl Netns {
    /// Create the pair for this demo (`tag` tells its runs apart).
    pub fn create(tag: &str) -> Result<Netns> {
        remove_stale();
        let pid = std::process::id();
        let names = [format!("{PREFIX}{pid}-{tag}-a"), format!("{PREFIX}{pid}-{tag}-b")];
        // veth names are at most 15 bytes: kx<pid in hex><tag><a|b>.
        let short = format!("kx{pid:x}{}", &tag[..tag.len().min(2)]);
        let veths = [format!("{short}a"), format!("{short}b")];
        let ns = Netns { names, veths };
        ns.build().inspect_err(|_| ns.remove())?;
        Ok(ns)
    }

    fn build(&self) -> Result<()> {
        let [na, nb] = [&self.names[0], &self.names[1]];
        let [va, vb] = [&self.veths[0], &self.veths[1]];
        ip(&["netns", "add", na])?;
        ip(&["netns", "add", nb])?;
        // Made inside the namespaces at once: nothing of it is ever in this one's.
        ip(&[
            "link", "add", va, "netns", na, "type", "veth", "peer", "name", vb, "netns", nb,
        ])?;
        for (n, v, a) in [(na, va, ADDR_A), (nb, vb, ADDR_B)] {
            ip(&["-n", n, "addr", "add", &format!("{a}/24"), "dev", v])?;
            ip(&["-n", n, "link", "set", v, "up"])?;
            ip(&["-n", n, "link", "set", "lo", "up"])?;
        }
        Ok(())
    }

    /// Bytes host `h`'s end sent and received so far (frames on the wire, headers included).
    pub fn wire_bytes(&self, h: usize) -> Option<(u64, u64)> {
        let out = ip(&["-n", &self.names[h], "-s", "-j", "link", "show", "dev", &self.veths[h]]).ok()?;
        let v: serde_json::Value = serde_json::from_str(&out).ok()?;
        let s = &v[0]["stats64"];
        Some((s["tx"]["bytes"].as_u64()?, s["rx"]["bytes"].as_u64()?))
    }

    fn remove(&self) {
        for n in &self.names {
            let _ = ip(&["netns", "del", n]);
        }
    }
}

/// Set veth `veth` of namespace `ns` down (`up` false) or up.
pub fn set_link(ns: &str, veth: &str, up: bool) -> Result<()> {
    ip(&["-n", ns, "link", "set", veth, if up { "up" } else { "down" }]).map(|_| ())
}

/// Make `cmd` start in network namespace `ns`, seeing directory `shm` as its /dev/shm (a
/// mount namespace of its own with `shm` bound there): the processes of one host share their
/// host's shared memory and nothing of the other's, as on two machines.
pub fn enter(cmd: &mut Command, ns: &str, shm: &Path) -> Result<()> {
    let f = File::open(format!("/run/netns/{ns}"))?;
    let src = CString::new(shm.as_os_str().as_bytes())?;
    // SAFETY: only async-signal-safe system calls between fork and exec, on values made before
    // the fork (the file stays open in the closure until exec).
    unsafe {
        cmd.pre_exec(move || {
            let fail = || Err(std::io::Error::last_os_error());
            if libc::setns(f.as_raw_fd(), libc::CLONE_NEWNET) != 0 || libc::unshare(libc::CLONE_NEWNS) != 0 {
                return fail();
            }
            let none = std::ptr::null();
            // Mounts made here stay here; then the host's directory over /dev/shm.
            if libc::mount(
                none,
                c"/".as_ptr(),
                none,
                libc::MS_REC | libc::MS_SLAVE,
                std::ptr::null(),
            ) != 0
                || libc::mount(
                    src.as_ptr(),
                    c"/dev/shm".as_ptr(),
                    none,
                    libc::MS_BIND,
                    std::ptr::null(),
                ) != 0
            {
                return fail();
            }
            Ok(())
        });
    }
    Ok(())
}

/// Mount a tmpfs of its own at `dir` (a host's /dev/shm), replacing one a killed demo left.
pub fn mount_shm(dir: &Path) -> Result<()> {
    let c = CString::new(dir.as_os_str().as_bytes())?;
    // SAFETY: plain system calls on a valid path.
    unsafe { libc::umount2(c.as_ptr(), libc::MNT_DETACH) };
    std::fs::create_dir_all(dir)?;
    // SAFETY: mounting a tmpfs on a directory of ours.
    let r = unsafe {
        libc::mount(
            c"tmpfs".as_ptr(),
            c.as_ptr(),
            c"tmpfs".as_ptr(),
            libc::MS_NOSUID | libc::MS_NODEV,
            c"mode=1777,size=512m".as_ptr() as *const libc::c_void,
        )
    };
    if r != 0 {
        bail!(
            "cannot mount a tmpfs on {}: {}",
            dir.display(),
            std::io::Error::last_os_error()
        );
    }
    Ok(())
}

/// Unmount a host's /dev/shm (whatever is left in it goes with it) and remove the directory.
pub fn unmount_shm(dir: &Path) {
    if let Ok(c) = CString::new(dir.as_os_str().as_bytes()) {
        // SAFETY: a plain system call on a valid path.
        unsafe { libc::umount2(c.as_ptr(), libc::MNT_DETACH) };
    }
    let _ = std::fs::remove_dir(dir);
}

impl Drop for Netns {
    fn drop(&mut self) {
        self.remove();
    }
}
