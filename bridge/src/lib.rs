//! Agents on other hosts: the bridge between a run's plant and the agents that a second host
//! runs, over Zenoh.
//!
//! Within a host everything stays on iceoryx2 shared memory; between hosts each tick is one
//! Zenoh message per remote host each way:
//!
//! - on the plant's host, [`PlantBridge`] waits on the state doorbell like an agent, reads the
//!   state entries the host's agents read (their own positions and their neighbours', with the
//!   tick and epoch stamps) and sends them in one [`message::State`]; the host's answer, one
//!   [`message::Commands`] with its agents' commands, is written to those agents' command
//!   boards (the bridge is their one writer) and the plant's command doorbell is rung with
//!   their bits. The plant does not know where its agents run.
//! - on the remote host, [`HostBridge`] (in `supervisor join`) writes what it receives to the
//!   host's own state board and rings the host's state doorbell, then collects its agents'
//!   commands from their boards and sends them back in one message.
//!
//! Liveliness: the `join` of each host holds a token, and one per agent incarnation
//! ([`wire::names::host_agent_key`]); the link lease is [`LEASE`], so a cut link is found
//! within about that long. Every key expression is [`wire::names`]'s.

pub mod config;
mod host_side;
pub mod message;
mod plant_side;
pub mod stats;
pub mod tls;

use thiserror::Error;

pub use config::LEASE;
pub use host_side::{AgentTable, HEARTBEAT, HostBridge, RUN_GONE_GRACE, RelaySetup};
pub use plant_side::{HostEvent, PlantBridge, RemoteHost, RemotePartition};
pub use stats::{HostStats, Refusal, RttSummary};

/// Which side of the link a session is (the session's config and the TLS checks both ask;
/// also `config::Side`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// The plant's host: listens.
    Listen,
    /// A remote host: connects.
    Connect,
}

/// A bridge could not be set up or used.
#[derive(Debug, Error)]
pub enum BridgeError {
    #[error("cannot open the Zenoh session on {endpoint}: {reason}")]
    Session { endpoint: String, reason: String },
    #[error("cannot declare {what} on {key}: {reason}")]
    Declare {
        what: &'static str,
        key: String,
        reason: String,
    },
    #[error("cannot send on {key}: {reason}")]
    Send { key: String, reason: String },
    #[error("shared memory of the bridge: {0}")]
    Ports(String),
    #[error(transparent)]
    Tls(#[from] tls::TlsError),
    #[error("cannot start the bridge's thread: {0}")]
    Thread(#[from] std::io::Error),
}

impl BridgeError {
    fn declare(what: &'static str, key: &str, reason: impl std::fmt::Display) -> Self {
        Self::Declare {
            what,
            key: key.to_string(),
            reason: reason.to_string(),
        }
    }

    fn send(key: &str, reason: impl std::fmt::Display) -> Self {
        Self::Send {
            key: key.to_string(),
            reason: reason.to_string(),
        }
    }

    fn ports(e: impl std::fmt::Display) -> Self {
        Self::Ports(e.to_string())
    }
}
