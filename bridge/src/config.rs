//! The Zenoh session of either side: peer to peer over TCP or TLS, multicast scouting off (a
//! run's hosts meet only on the address the plant's host listens on), a link lease of
//! [`LEASE`]. Over TLS both sides present their certificate and verify the other's against
//! the CA, and the plant's host holds each host to its certificate's name
//! ([`crate::tls::access_control`]).

use std::time::Duration;

use zenoh::{Config, Wait as _};

use crate::BridgeError;
pub use crate::Side;
use crate::tls::{self, TlsFiles};

/// The link lease: a host whose link is cut is lost after about this long (Zenoh's default is
/// 10 s).
pub const LEASE: Duration = Duration::from_millis(1000);

/// How a session's link is secured: the side's TLS files, and on the plant's host the names
/// of the run's hosts, each of which a link may only be by its certificate.
#[derive(Debug, Clone, Copy, Default)]
pub struct Security<'a> {
    pub tls: Option<&'a TlsFiles>,
    pub hosts: &'a [String],
}

/// A path as a JSON5 string.
fn json_path(path: &std::path::Path) -> String {
    serde_json::Value::String(path.display().to_string()).to_string()
}

/// The session config: `endpoint` (`tcp/ADDR:PORT`, or `tls/ADDR:PORT` with `security.tls`)
/// to listen on or connect to.
pub fn session_config(
    side: Side,
    endpoint: &str,
    security: Security<'_>,
) -> Result<Config, BridgeError> {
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
    if let Some(files) = security.tls {
        let (ca, cert, key) = (
            json_path(&files.ca),
            json_path(&files.cert),
            json_path(&files.key),
        );
        let tls_settings: [(&str, &str); 7] = [
            ("transport/link/tls/root_ca_certificate", &ca),
            ("transport/link/tls/listen_certificate", &cert),
            ("transport/link/tls/listen_private_key", &key),
            ("transport/link/tls/connect_certificate", &cert),
            ("transport/link/tls/connect_private_key", &key),
            // Both ways: the listener asks for the connecting host's certificate too.
            ("transport/link/tls/enable_mtls", "true"),
            // The plant's host is reached at an address, not a name: the CA vouches for it,
            // and its certificate names a host, not the address.
            ("transport/link/tls/verify_name_on_connect", "false"),
        ];
        for (key, value) in tls_settings {
            config.insert_json5(key, value).map_err(fail)?;
        }
        if side == Side::Listen {
            config
                .insert_json5("access_control", &tls::access_control(security.hosts))
                .map_err(fail)?;
        }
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
pub fn open(
    side: Side,
    endpoint: &str,
    security: Security<'_>,
) -> Result<zenoh::Session, BridgeError> {
    let config = session_config(side, endpoint, security)?;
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
        let config =
            session_config(Side::Connect, "tcp/127.0.0.1:7447", Security::default()).unwrap();
        let retry: serde_json::Value =
            serde_json::from_str(&config.get_json("connect/retry").unwrap()).unwrap();
        assert_eq!(retry["period_init_ms"], 100, "{retry}");
        assert_eq!(retry["period_max_ms"], 1000, "{retry}");
        assert_eq!(
            config.get_json("connect/timeout_ms").unwrap(),
            "-1",
            "it waits for its run as long as it takes"
        );
        let listen =
            session_config(Side::Listen, "tcp/127.0.0.1:7447", Security::default()).unwrap();
        assert_eq!(listen.get_json("listen/exit_on_failure").unwrap(), "true");
        assert_eq!(
            listen.get_json("access_control/enabled").unwrap(),
            "false",
            "plain TCP has no names to check"
        );
    }

    #[test]
    fn over_tls_both_sides_verify_and_the_listener_holds_hosts_to_their_names() {
        let files = TlsFiles {
            ca: "/c/ca.pem".into(),
            cert: "/c/plant.pem".into(),
            key: "/c/plant.key".into(),
        };
        let hosts = ["far".to_string(), "near".to_string()];
        let security = Security {
            tls: Some(&files),
            hosts: &hosts,
        };
        let config = session_config(Side::Listen, "tls/10.0.0.1:7447", security).unwrap();
        let get = |key: &str| config.get_json(key).unwrap();
        assert_eq!(get("transport/link/tls/enable_mtls"), "true");
        assert_eq!(
            get("transport/link/tls/root_ca_certificate"),
            "\"/c/ca.pem\""
        );
        assert_eq!(
            get("transport/link/tls/listen_private_key"),
            "\"/c/plant.key\""
        );
        assert_eq!(get("access_control/enabled"), "true");
        assert_eq!(get("access_control/default_permission"), "\"deny\"");
        let subjects: serde_json::Value =
            serde_json::from_str(&get("access_control/subjects")).unwrap();
        assert_eq!(
            subjects[1]["cert_common_names"],
            serde_json::json!(["near"])
        );
        let rules: serde_json::Value = serde_json::from_str(&get("access_control/rules")).unwrap();
        assert_eq!(
            rules[2]["key_exprs"],
            serde_json::json!(["formation/hosts/near/**"])
        );
        let join = session_config(Side::Connect, "tls/10.0.0.1:7447", security).unwrap();
        assert_eq!(
            join.get_json("transport/link/tls/connect_certificate")
                .unwrap(),
            "\"/c/plant.pem\""
        );
        assert_eq!(join.get_json("access_control/enabled").unwrap(), "false");
    }
}
