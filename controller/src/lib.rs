//! The interface between an agent's control law and the runtime: the one thing an agent
//! process calls per tick.
//!
//! A law implements [`Controller`]: [`Controller::init`] once, with the run's parameters
//! ([`RunInfo`]: who the agent is, whom it reads, the scenario's `[controller] params`), then
//! [`Controller::step`] once per tick with an [`Observation`] (the tick, the time, the agent's
//! own position and its neighbours', borrowed from the agent's buffers: nothing is allocated
//! per tick), returning the agent's velocity command `u`. The paper's four laws implement it
//! too ([`Builtin`]); the agent loop, its waits, timing and faults are the same for all.
//!
//! Labels are 1-based here, as in scenarios and reports.
//!
//! ```
//! use controller::{Controller, ControllerError, Observation};
//!
//! /// Moves towards the mean of its neighbours.
//! struct Consensus;
//!
//! impl Controller for Consensus {
//!     fn step(&mut self, obs: &Observation<'_>) -> Result<[f64; 2], ControllerError> {
//!         let mut u = [0.0; 2];
//!         for q in obs.neighbours {
//!             u[0] += q[0] - obs.position[0];
//!             u[1] += q[1] - obs.position[1];
//!         }
//!         Ok(u)
//!     }
//! }
//! ```

mod builtin;
pub mod euler;

pub use builtin::Builtin;
pub use formation::Neighbours;
/// Re-exported: the values of [`Params`] are `toml::Value`s.
pub use toml;

/// The scenario's `[controller] params` table, handed to [`Controller::init`] as written.
pub type Params = toml::Table;

/// What an agent sees at one tick. It borrows the agent's buffers: made once, refilled
/// each tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation<'a> {
    /// The tick this observation is of (0 for the initial state).
    pub tick: u64,
    /// Simulated time of the tick, seconds (`tick * dt`).
    pub t: f64,
    /// The time step, seconds.
    pub dt: f64,
    /// This agent, 1-based.
    pub id: usize,
    /// The number of agents.
    pub n: usize,
    /// This agent's position.
    pub position: [f64; 2],
    /// The neighbours this agent reads (1-based), in the order of [`Observation::neighbours`].
    pub neighbour_ids: &'a [usize],
    /// The neighbours' positions, one per id of [`Observation::neighbour_ids`].
    pub neighbours: &'a [[f64; 2]],
}

/// What a controller is told once, before its first tick.
#[derive(Debug, Clone, Copy)]
pub struct RunInfo<'a> {
    /// This agent, 1-based.
    pub id: usize,
    /// The number of agents.
    pub n: usize,
    /// The time step, seconds.
    pub dt: f64,
    /// The neighbourhood of the run (`neighbours` in the scenario).
    pub neighbourhood: Neighbours,
    /// The neighbours this agent reads (1-based), in the order its observations give them.
    pub neighbour_ids: &'a [usize],
    /// The scenario's `[controller] params` (empty when it has none).
    pub params: &'a Params,
}

/// Why a controller gave no command.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ControllerError {
    /// The law itself failed (a Rust controller's own error).
    #[error("{0}")]
    Failed(String),
    /// A Python controller raised: its traceback.
    #[error("{0}")]
    Raised(String),
    /// A parameter the law needs is missing or of the wrong kind.
    #[error("bad parameter: {0}")]
    BadParams(String),
    /// The controller's return is not two finite numbers: what came back.
    #[error("returned {0}, not 2 finite floats")]
    BadCommand(String),
}

impl ControllerError {
    /// How the agent says it: "raised" for a Python exception, "failed" otherwise.
    pub fn verb(&self) -> &'static str {
        match self {
            ControllerError::Raised(_) => "raised",
            _ => "failed",
        }
    }
}

/// A control law run by one agent process.
pub trait Controller {
    /// Called once before the first tick (for a spare, once it knows which agent it is).
    fn init(&mut self, run: &RunInfo<'_>) -> Result<(), ControllerError> {
        let _ = run;
        Ok(())
    }

    /// The velocity command `u` of this agent for `obs`.
    fn step(&mut self, obs: &Observation<'_>) -> Result<[f64; 2], ControllerError>;
}

impl<C: Controller + ?Sized> Controller for Box<C> {
    fn init(&mut self, run: &RunInfo<'_>) -> Result<(), ControllerError> {
        (**self).init(run)
    }

    fn step(&mut self, obs: &Observation<'_>) -> Result<[f64; 2], ControllerError> {
        (**self).step(obs)
    }
}

/// `u` as the runtime takes it: two finite numbers, or [`ControllerError::BadCommand`].
pub fn checked(u: [f64; 2]) -> Result<[f64; 2], ControllerError> {
    if u.iter().all(|x| x.is_finite()) {
        Ok(u)
    } else {
        Err(ControllerError::BadCommand(format!("[{}, {}]", u[0], u[1])))
    }
}

/// What a report names the controller by: `builtin:LAW`, `python:FILE`, `exe:PATH`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ControllerKind {
    Builtin(formation::Law),
    Python(std::path::PathBuf),
    Exe(std::path::PathBuf),
}

impl ControllerKind {
    /// The kind of the controller at `path` (`None`: the built-in law `law`): a `.py` file
    /// is Python, anything else an executable.
    pub fn of(path: Option<&std::path::Path>, law: formation::Law) -> Self {
        match path {
            None => ControllerKind::Builtin(law),
            Some(p) if p.extension().is_some_and(|e| e == "py") => {
                ControllerKind::Python(p.to_path_buf())
            }
            Some(p) => ControllerKind::Exe(p.to_path_buf()),
        }
    }
}

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ControllerKind::Builtin(law) => write!(f, "builtin:{law}"),
            ControllerKind::Python(p) => write!(
                f,
                "python:{}",
                p.file_name().map_or_else(
                    || p.display().to_string(),
                    |name| name.to_string_lossy().into_owned()
                )
            ),
            ControllerKind::Exe(p) => write!(f, "exe:{}", p.display()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_command_must_be_finite() {
        assert_eq!(checked([1.0, -2.0]), Ok([1.0, -2.0]));
        assert!(matches!(
            checked([f64::NAN, 0.0]),
            Err(ControllerError::BadCommand(_))
        ));
        assert!(checked([0.0, f64::INFINITY]).is_err());
    }

    #[test]
    fn the_kind_is_named_as_the_report_names_it() {
        use std::path::Path;
        let law = formation::Law::Augmented;
        assert_eq!(
            ControllerKind::of(None, law).to_string(),
            "builtin:augmented"
        );
        assert_eq!(
            ControllerKind::of(Some(Path::new("dir/ctl.py")), law).to_string(),
            "python:ctl.py"
        );
        assert_eq!(
            ControllerKind::of(Some(Path::new("target/release/mine")), law).to_string(),
            "exe:target/release/mine"
        );
    }
}
