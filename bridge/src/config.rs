//! The Zenoh session of either side: peer to peer over TCP, multicast scouting off (a run's
//! hosts meet only on the address the plant's host listens on), a link lease of [`LEASE`].

use std::time::Duration;

use zenoh::{Config, Wait as _};

use crate::BridgeError;

/// The link lease: a host whose link is cut is lost after about this long (Zenoh's default is
/// 10 s).
pub const LEASE: Duration = Duration::from_millis(1000);

/// Which side of the link a session is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// The plant's host: listens.
    Listen,
    /// A remote host: connects.
    Connect,
}

/// The session config: `endpoint` (`tcp/ADDR:PORT`) to listen on or connect to.
pub fn session_config(side: Side, endpoint: &str) -> Result<Config, BridgeError> {
    let fail = |reason: zenoh::Error| BridgeError::Session {
        endpoint: endpoint.to_string(),
        reason: reason.to_string(),
    };
    let mut config = Config::default();
    let endpoints = format!("[\"{endpoint}\"]");
    let settings: [(&str, String); 7] = [
        ("mode", "\"peer\"".into()),
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
        ("transport/link/tx/lease", LEASE.as_millis().to_string()),
        ("transport/link/tx/keep_alive", "4".into()),
        (
            match side {
                Side::Listen => "listen/endpoints",
                Side::Connect => "connect/endpoints",
            },
            endpoints,
        ),
        (
            match side {
                Side::Listen => "connect/endpoints",
                Side::Connect => "listen/endpoints",
            },
            "[]".into(),
        ),
    ];
    for (key, value) in settings {
        config.insert_json5(key, &value).map_err(fail)?;
    }
    if side == Side::Connect {
        // Wait for the run's host as long as it takes, and reconnect after a cut.
        config
            .insert_json5("connect/exit_on_failure", "false")
            .map_err(fail)?;
        config
            .insert_json5("connect/timeout_ms", "-1")
            .map_err(fail)?;
    } else {
        config
            .insert_json5("listen/exit_on_failure", "true")
            .map_err(fail)?;
    }
    Ok(config)
}

/// Opens a session as `side` on `endpoint`.
pub fn open(side: Side, endpoint: &str) -> Result<zenoh::Session, BridgeError> {
    let config = session_config(side, endpoint)?;
    zenoh::open(config)
        .wait()
        .map_err(|e| BridgeError::Session {
            endpoint: endpoint.to_string(),
            reason: e.to_string(),
        })
}
