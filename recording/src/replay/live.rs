//! `supervisor replay FILE.mcap --live [ADDR:PORT]`: a recording served over the Foxglove
//! WebSocket protocol, as `run --live` serves a run, in the recording's own time.
//!
//! It waits for the first client to subscribe, then sends every message of the file in the
//! file's order, each when its log time comes (`--speed` times faster), and ends a moment
//! after the last.

use std::path::Path;
use std::time::{Duration, Instant};

use serde::Serialize;
use thiserror::Error;

use crate::record::live::LiveError;
use crate::record::{LiveReport, LiveServer};

/// Why a recording could not be served.
#[derive(Debug, Error)]
pub enum ServeError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path} is not an MCAP recording: {reason}")]
    NotRecording { path: String, reason: String },
    #[error(transparent)]
    Live(#[from] LiveError),
}

/// What `--json` prints once the recording has been served.
#[derive(Debug, Serialize)]
pub struct Served {
    pub file: String,
    /// Messages of the file on the recording's channels.
    pub messages: u64,
    pub live: LiveReport,
}

/// How long after the first subscription the others are waited for: a client subscribes to
/// its channels one by one.
const SUBSCRIBE_GRACE: Duration = Duration::from_millis(300);

/// Serves `file` at `host:port`, `speed` times as fast as it was recorded.
pub fn serve(file: &Path, host: &str, port: u16, speed: f64) -> Result<Served, ServeError> {
    let path = file.display().to_string();
    let bytes = std::fs::read(file).map_err(|source| ServeError::Read {
        path: path.clone(),
        source,
    })?;
    let not = |reason: String| ServeError::NotRecording {
        path: path.clone(),
        reason,
    };
    // Every message is read (and its chunk's CRC checked) before anything is served.
    let messages = mcap::MessageStream::new(&bytes)
        .map_err(|e| not(e.to_string()))?
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| not(e.to_string()))?;
    let live = crate::record::start_live(host, port)?;
    eprintln!("note: waiting for a client to subscribe (Ctrl-C ends)");
    while !live.subscribed() {
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(SUBSCRIBE_GRACE);
    let feed = live.feed();
    let t0 = messages.first().map_or(0, |m| m.log_time);
    let started = Instant::now();
    let mut served = 0;
    for m in &messages {
        let Some(place) = LiveServer::channel_of(&m.channel.topic) else {
            continue;
        };
        let due = Duration::from_secs_f64(m.log_time.saturating_sub(t0) as f64 / 1e9 / speed);
        if let Some(wait) = due.checked_sub(started.elapsed()) {
            std::thread::sleep(wait);
        }
        feed.send(place, m.log_time, &m.data);
        served += 1;
    }
    live.drain(Duration::from_secs(5));
    // The clients' queues get a moment to go out before the server closes them.
    std::thread::sleep(Duration::from_millis(500));
    Ok(Served {
        file: path,
        messages: served,
        live: live.report(),
    })
}
