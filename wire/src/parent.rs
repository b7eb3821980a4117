//! A process the supervisor starts dies with it.
//!
//! The supervisor names itself in [`PARENT_VAR`] when it starts a child, and the child asks the
//! kernel, first thing, for SIGKILL when the thread that started it ends (`PR_SET_PDEATHSIG`).
//! Asking in the child rather than between fork and exec lets the supervisor start its children
//! with `posix_spawn`, which copies nothing of its address space: a supervisor of 1024 agents
//! maps thousands of regions and holds thousands of files, and `fork` copied every region for
//! each child it started.
//!
//! A child whose supervisor is gone by the time it asks (it was adopted by another process) does
//! not run: the signal would never come.

use platform::Signal;
use platform::process::DeathSignalError;
use thiserror::Error;

pub use crate::env::PARENT_VAR;

/// Why a child of the supervisor does not run.
#[derive(Debug, Error)]
pub enum TieError {
    /// [`PARENT_VAR`] is not a process id.
    #[error("{PARENT_VAR} must be a process id, got `{0}`")]
    BadValue(String),
    /// The request failed, or the supervisor is gone.
    #[error(transparent)]
    Request(#[from] DeathSignalError),
}

/// The value of [`PARENT_VAR`] for a child of the calling process.
pub fn var_value() -> String {
    std::process::id().to_string()
}

/// Ties the calling process to the supervisor that [`PARENT_VAR`] names: SIGKILL when that
/// supervisor's spawning thread ends. Without the variable (a process started by hand or by the
/// bench) it does nothing.
pub fn tie_to_supervisor() -> Result<(), TieError> {
    let Ok(value) = std::env::var(PARENT_VAR) else {
        return Ok(());
    };
    let parent = value
        .trim()
        .parse::<u32>()
        .map_err(|_| TieError::BadValue(value.clone()))?;
    Ok(platform::process::set_death_signal(parent, Signal::Kill)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bad_value_is_named() {
        let e = TieError::BadValue("x1".into());
        assert_eq!(
            e.to_string(),
            "FORMATION_PARENT_PID must be a process id, got `x1`"
        );
    }
}
