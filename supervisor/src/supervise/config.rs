//! What the supervision loop is told of a run, in plain values: the scenario's runtime fields
//! and the `run` command's options, read once where the run is set up (`run.rs`).

use std::path::PathBuf;

use scenario::{Mode, Scenario};

use super::liveness::Timeouts;
use super::restart::Rules;
use crate::faults::Faults;

/// A run as the supervision loop needs it.
#[derive(Debug, Clone)]
pub struct RunConfig {
    /// Lockstep (the plant pauses at each fault's tick, so that faults happen exactly there) or
    /// realtime.
    pub mode: Mode,
    /// Realtime tick rate, Hz.
    pub rate_hz: f64,
    /// Ticks of the run (the live line shows how far it is).
    pub steps: u64,
    pub timeouts: Timeouts,
    pub restart: Rules,
    pub faults: Faults,
    pub children: ChildOptions,
    /// Draw the live status line on stderr.
    pub live: bool,
}

/// What the plant and the agents are started with.
#[derive(Debug, Clone)]
pub struct ChildOptions {
    /// The scenario every child runs (on its stdin, as TOML).
    pub scenario: Scenario,
    /// `--poll-us` of every child.
    pub poll_us: Option<u64>,
    /// The first plant writes every tick's cycle time to this file.
    pub cycle_log: Option<PathBuf>,
    /// The first plant writes every tick's period to this file.
    pub period_log: Option<PathBuf>,
}

impl RunConfig {
    pub fn lockstep(&self) -> bool {
        self.mode == Mode::Lockstep
    }

    /// Realtime: the nominal tick period, ns (the period jitter is measured against it).
    pub fn nominal_period_ns(&self) -> Option<f64> {
        (self.mode == Mode::Realtime).then(|| 1e9 / self.rate_hz)
    }
}
