//! The network side of kairos, when it is built in: `kairos link`, `demo --hosts 2` and
//! `bench --hosts 2` carry a run over zenoh (the kairos-tunnel crate, tunnel/src/lib.rs), which
//! only a build with the `hosts` feature has. Without it they are refused before anything
//! starts, saying how to build them.

use anyhow::Result;

/// How to get a build that runs across hosts.
pub const HOW: &str = "built without the `hosts` feature (zenoh): build with `cargo build --release --features hosts` (or `cargo run --release --features hosts -- …`)";

/// Refuse `what` (a flag or command) when this build cannot carry a run across hosts.
pub fn require(what: &str) -> Result<()> {
    if cfg!(feature = "hosts") {
        Ok(())
    } else {
        Err(crate::error::user_msg(format!("{what}: this kairos was {HOW}")))
    }
}

#[cfg(feature = "hosts")]
mod imp {
    pub use kairos_tunnel::ping::{ping, pong};
    pub use kairos_tunnel::run as run_link;
}

#[cfg(not(feature = "hosts"))]
mod imp {
    use std::time::Duration;

    use kairos_link::hosts::{Endpoints, LinkOptions, LinkReport};
    use kairos_link::{LinkError, RunScope};

    use super::HOW;

    fn absent() -> LinkError {
        LinkError::Net(format!("this kairos was {HOW}"))
    }

    pub fn run_link(_: &RunScope, _: &LinkOptions) -> Result<LinkReport, LinkError> {
        Err(absent())
    }

    pub fn pong(_: &Endpoints, _: Duration) -> Result<u64, LinkError> {
        Err(absent())
    }

    pub fn ping(_: &Endpoints, _: u64, _: u64, _: Duration) -> Result<(Vec<u64>, u64), LinkError> {
        Err(absent())
    }
}

pub use imp::{ping, pong, run_link};
