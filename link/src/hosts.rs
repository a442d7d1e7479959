//! What two hosts' links share without zenoh: the services that cross, the endpoints, the
//! options and the report of `kairos link` (its zenoh side is the `kairos-tunnel` crate,
//! tunnel/src/lib.rs, built with the `hosts` feature; docs/hosts.md).

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::names;

/// The services that cross between hosts (sensor and actuator share one host, so the plant
/// state and the virtual clock's ticks never leave it). Their event services do not cross:
/// the tunnel would carry a sample and its wake-up on two zenoh keys, which zenoh does not
/// order against each other, and a reader woken before its data came would sleep through it
/// (seen: a run stalled once in a few hundred samples). The link raises the wake-up itself,
/// on this host, once it has published what came (docs/hosts.md, "Wake-ups").
pub const CROSSING: [&str; 3] = [names::SAMPLE, names::COMMAND, names::SCHEDULE];

/// Where this link listens and whom it connects to: zenoh endpoints `tcp/ADDR:PORT`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Endpoints {
    /// `--listen`: addresses this host accepts the other on.
    pub listen: Vec<String>,
    /// `--connect`: the other host's listening address.
    pub connect: Vec<String>,
}

impl Endpoints {
    /// Each endpoint is `tcp/ADDR:PORT` with a literal address (no name to resolve, nothing
    /// scouted), and there is at least one. The error names the flag.
    pub fn validate(&self) -> Result<(), String> {
        if self.listen.is_empty() && self.connect.is_empty() {
            return Err("--listen / --connect: a link needs at least one endpoint (tcp/ADDR:PORT)".into());
        }
        for (flag, list) in [("--listen", &self.listen), ("--connect", &self.connect)] {
            for e in list {
                let addr = e.strip_prefix("tcp/").ok_or_else(|| {
                    format!("{flag}: '{e}' must be tcp/ADDR:PORT (the only transport kairos carries a run on)")
                })?;
                let a: SocketAddr = addr
                    .parse()
                    .map_err(|_| format!("{flag}: '{e}' must be tcp/ADDR:PORT with a literal IP address and a port"))?;
                if flag == "--connect" && (a.port() == 0 || a.ip().is_unspecified()) {
                    return Err(format!("{flag}: '{e}' must name a host and a port (not 0)"));
                }
            }
        }
        Ok(())
    }
}

/// How a link runs.
#[derive(Debug, Clone)]
pub struct LinkOptions {
    /// Where it listens and connects.
    pub endpoints: Endpoints,
    /// This host's name in reports (`--host`).
    pub host: String,
    /// Leave when no role of the run is left on this host, once one has been (the run ended).
    pub leave_with_run: bool,
    /// How long the other host's roster may be silent before its roles are taken as gone.
    pub peer_timeout: Duration,
}

/// What a link reports when it leaves (one JSON line on stdout).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct LinkReport {
    /// "link".
    pub role: String,
    /// This host's name.
    pub host: String,
    /// The run.
    pub run_id: String,
    /// The other hosts seen (their names), and the roles each ran.
    pub peers: BTreeMap<String, Vec<String>>,
    /// The roles of this host seen.
    pub local_roles: Vec<String>,
    /// Frames and bytes per service, each way.
    pub services: BTreeMap<String, Flow>,
    /// When samples and commands crossed this host's edge, by seq.
    pub stamps: Stamps,
    /// Wall time, s.
    pub wall_s: f64,
    /// CPU time of the link process, s.
    pub cpu_s: f64,
    /// Discovery or propagation errors (counted: the link goes on), and why it stopped.
    pub errors: Vec<String>,
    /// "ok" | "interrupted" | "failed".
    pub status: String,
}

/// Frames and bytes of one service, each way.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq, Eq)]
pub struct Flow {
    /// Frames sent to the other host.
    pub tx_frames: u64,
    /// Their bytes (header and payload as the carrier sends them).
    pub tx_bytes: u64,
    /// Frames received from the other host.
    pub rx_frames: u64,
    /// Their bytes.
    pub rx_bytes: u64,
}

/// When each sample and command crossed this host's edge: `seq` → ns, per direction.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Stamps {
    /// A sample left this host.
    pub sample_out: BTreeMap<u64, u64>,
    /// A sample came in.
    pub sample_in: BTreeMap<u64, u64>,
    /// A command left.
    pub command_out: BTreeMap<u64, u64>,
    /// A command came in.
    pub command_in: BTreeMap<u64, u64>,
    /// Each sample sent: its sensor's publish to this link sending it, ns (one host's clock).
    pub sensor_hop_ns: Vec<u64>,
}

/// How a trace line begins.
pub const TRACE: &str = "trace: ";
