//! `live`: where a run is served live over the Foxglove WebSocket protocol (`--live
//! [ADDR:PORT]`).
//!
//! The flag also still takes the status line's `auto`, `always` and `never`, which it named
//! before the live view existed: scripts that say `--live never` keep their meaning.

use serde::{Deserialize, Serialize};

/// Where the live view listens when `--live` is given without an address: loopback only.
pub const DEFAULT_LIVE_ADDRESS: &str = "127.0.0.1:8765";

/// What `live` (`--live`) asks for.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Live {
    /// Serve the run at `host:port`.
    Serve { host: String, port: u16 },
    /// The status line on stderr, as `--status-line` says it.
    StatusLine(StatusLine),
}

/// When the status line is drawn on stderr.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum StatusLine {
    /// When stderr is a terminal.
    #[default]
    Auto,
    Always,
    Never,
}

impl StatusLine {
    pub fn name(self) -> &'static str {
        match self {
            StatusLine::Auto => "auto",
            StatusLine::Always => "always",
            StatusLine::Never => "never",
        }
    }
}

impl Live {
    /// The address to serve at, if this asks for the live view.
    pub fn address(&self) -> Option<(&str, u16)> {
        match self {
            Live::Serve { host, port } => Some((host, *port)),
            Live::StatusLine(_) => None,
        }
    }

    /// The status line's setting, if this gives one.
    pub fn status_line(&self) -> Option<StatusLine> {
        match self {
            Live::StatusLine(s) => Some(*s),
            Live::Serve { .. } => None,
        }
    }
}

/// Whether `host` is a loopback address (or `localhost`): only this machine can reach it.
pub fn is_loopback(host: &str) -> bool {
    let bare = host.trim_start_matches('[').trim_end_matches(']');
    bare.eq_ignore_ascii_case("localhost")
        || bare
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

impl std::fmt::Display for Live {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Live::Serve { host, port } => write!(f, "{host}:{port}"),
            Live::StatusLine(s) => f.write_str(s.name()),
        }
    }
}

impl std::str::FromStr for Live {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        for s in [StatusLine::Auto, StatusLine::Always, StatusLine::Never] {
            if text == s.name() {
                return Ok(Live::StatusLine(s));
            }
        }
        let bad = || {
            format!(
                "{text:?}: the live view's address is ADDR:PORT (e.g. {DEFAULT_LIVE_ADDRESS}), \
                 with ADDR an IP address or a host name and PORT in 0..=65535 (0: any free \
                 port); `auto`, `always` and `never` set the status line"
            )
        };
        let (host, port) = text.rsplit_once(':').ok_or_else(bad)?;
        let port: u16 = port.parse().map_err(|_| bad())?;
        let bare = host.trim_start_matches('[').trim_end_matches(']');
        let ip = bare.parse::<std::net::IpAddr>().is_ok();
        let name = !bare.is_empty()
            && bare
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '.');
        if !(ip || name) || (host.contains(':') && !(host.starts_with('[') && ip)) {
            return Err(bad());
        }
        Ok(Live::Serve {
            host: bare.to_string(),
            port,
        })
    }
}

impl TryFrom<String> for Live {
    type Error = String;

    fn try_from(text: String) -> Result<Self, Self::Error> {
        text.parse()
    }
}

impl From<Live> for String {
    fn from(live: Live) -> Self {
        live.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_address_a_name_or_a_status_line_word() {
        let serve = |h: &str, p| Live::Serve {
            host: h.into(),
            port: p,
        };
        assert_eq!("127.0.0.1:8765".parse(), Ok(serve("127.0.0.1", 8765)));
        assert_eq!("0.0.0.0:0".parse(), Ok(serve("0.0.0.0", 0)));
        assert_eq!("localhost:9000".parse(), Ok(serve("localhost", 9000)));
        assert_eq!("[::1]:8765".parse(), Ok(serve("::1", 8765)));
        assert_eq!("never".parse(), Ok(Live::StatusLine(StatusLine::Never)));
        assert_eq!("always".parse(), Ok(Live::StatusLine(StatusLine::Always)));
        for bad in [
            "",
            "8765",
            "127.0.0.1",
            "127.0.0.1:70000",
            ":8765",
            "a b:1",
            "::1:8765",
        ] {
            assert!(bad.parse::<Live>().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn loopback_is_this_machine_only() {
        assert!(is_loopback("127.0.0.1") && is_loopback("::1") && is_loopback("localhost"));
        assert!(!is_loopback("0.0.0.0") && !is_loopback("10.0.0.1") && !is_loopback("far"));
    }
}
