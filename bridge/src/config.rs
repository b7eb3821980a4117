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
        // Retry every 100 ms at first, backing off to 1 s (Zenoh's default starts at 1 s and
        // backs off to 4 s): a host started before its run joins within a tenth of a second of
        // the run's listening, as does a second `join` of it, waiting as its standby, and a
        // host comes back within a second of a healed partition.
        config
            .insert_json5(
                "connect/retry",
                "{ period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2 }",
            )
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_connecting_host_retries_within_a_tenth_of_a_second_and_backs_off_to_one() {
        let config = session_config(Side::Connect, "tcp/127.0.0.1:7447").unwrap();
        let retry: serde_json::Value =
            serde_json::from_str(&config.get_json("connect/retry").unwrap()).unwrap();
        assert_eq!(retry["period_init_ms"], 100, "{retry}");
        assert_eq!(retry["period_max_ms"], 1000, "{retry}");
        assert_eq!(
            config.get_json("connect/timeout_ms").unwrap(),
            "-1",
            "it waits for its run as long as it takes"
        );
        let listen = session_config(Side::Listen, "tcp/127.0.0.1:7447").unwrap();
        assert_eq!(listen.get_json("listen/exit_on_failure").unwrap(), "true");
    }
}
