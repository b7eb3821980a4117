//! The errors of opening, sending and receiving on the run's ports.

use thiserror::Error;

/// A node or service of the run could not be created or opened.
#[derive(Debug, Error)]
#[error("cannot open {what}: {detail}")]
pub struct OpenError {
    pub what: String,
    pub detail: String,
}

impl OpenError {
    pub(crate) fn new(what: impl Into<String>, detail: impl std::fmt::Debug) -> Self {
        Self {
            what: what.into(),
            detail: format!("{detail:?}"),
        }
    }
}

/// A sample could not be loaned or sent.
#[derive(Debug, Error)]
#[error("cannot send on {service}: {detail}")]
pub struct SendError {
    pub service: &'static str,
    pub detail: String,
}

impl SendError {
    pub fn new(service: &'static str, detail: impl std::fmt::Debug) -> Self {
        Self {
            service,
            detail: format!("{detail:?}"),
        }
    }
}

/// A sample could not be received.
#[derive(Debug, Error)]
#[error("cannot receive on {service}: {detail}")]
pub struct ReceiveError {
    pub service: &'static str,
    pub detail: String,
}

impl ReceiveError {
    pub fn new(service: &'static str, detail: impl std::fmt::Debug) -> Self {
        Self {
            service,
            detail: format!("{detail:?}"),
        }
    }
}
