//! Every environment variable the runtime reads, by name.
//!
//! | variable | read by | set by | meaning |
//! |---|---|---|---|
//! | [`TOKEN_VAR`] | agent | supervisor | the secret of the agent's incarnation (a `u64`) |
//! | [`INCARNATION_VAR`] | agent | supervisor | the agent's incarnation (a `u32`): the command board it writes |
//! | [`CPU_PIN_VAR`] | plant, agent, bench | user, bench | CPU placement, see [`crate::affinity`] |
//! | [`CPU_SET_VAR`] | plant, agent | supervisor | the CPUs a run's processes spread over |
//! | [`PARENT_VAR`] | plant, agent | supervisor | the supervisor's pid: the child dies with it, see [`crate::parent`] |
//! | [`LOG_LEVEL_VAR`] | iceoryx2, in every process | user | iceoryx2's log level, see [`crate::init_logging`] |
//! | [`GLIBC_TUNABLES_VAR`] | glibc, in the plant and the agents | supervisor (the user's own kept) | without rseq, see [`tunables_without_rseq`] |
//! | [`FAILURE_DIR_VAR`] | agent | supervisor | where an agent whose controller failed leaves its error, see [`failure_note`] |

/// The secret of an agent's incarnation (a `u64`, 0 when unset), given to it by the supervisor:
/// the agent stamps every message with it, and a plant run by the supervisor refuses messages
/// without the current one.
pub const TOKEN_VAR: &str = "FORMATION_TOKEN";

/// An agent's incarnation (a `u32`, 0 when unset): which command board it writes (see
/// [`crate::names::command_board_name`]).
pub const INCARNATION_VAR: &str = "FORMATION_INCARNATION";

/// `spread` (the default) or `off`: whether each process pins itself to one CPU.
pub const CPU_PIN_VAR: &str = "FORMATION_CPU_PIN";

/// The CPUs a run's processes spread over (`0,1`), which the supervisor gives its children: it
/// runs pinned to one CPU itself, and a child starts with only that one.
pub const CPU_SET_VAR: &str = "FORMATION_CPU_SET";

/// The pid of the supervisor that started the process: the process asks for SIGKILL when that
/// supervisor's spawning thread ends, and does not run if the supervisor is gone already.
pub const PARENT_VAR: &str = "FORMATION_PARENT_PID";

/// iceoryx2's own log level variable (iceoryx2 reads it; the runtime only sets the default).
pub const LOG_LEVEL_VAR: &str = "IOX2_LOG_LEVEL";

/// glibc's tunables, which it reads once, when a process starts.
pub const GLIBC_TUNABLES_VAR: &str = "GLIBC_TUNABLES";

/// A directory of the run's in which an agent whose controller failed leaves its error (a
/// traceback, for Python) as [`failure_note`] names it, so that the supervisor can say it again
/// in the run's summary once it gives the agent up. Unset: the error goes to stderr only.
pub const FAILURE_DIR_VAR: &str = "FORMATION_FAILURE_DIR";

/// The file in `dir` ([`FAILURE_DIR_VAR`]) that holds the last error of agent `id` (1-based).
pub fn failure_note(dir: &std::path::Path, id: usize) -> std::path::PathBuf {
    dir.join(format!("agent-{id}.txt"))
}

/// The tunable for glibc's registration of a restartable-sequence area (rseq) per thread.
pub const RSEQ_TUNABLE: &str = "glibc.pthread.rseq";

/// The [`GLIBC_TUNABLES_VAR`] value that the supervisor gives the plant and the agents: the one
/// it has itself (`inherited`), with rseq off unless that one says otherwise (the user's choice
/// stands).
///
/// A thread with an rseq area registered gets it updated by the kernel on its way back to user
/// space after every context switch. The runtime's processes switch at every poll and every
/// wake-up, and none of them uses rseq. Without it, the lockstep cycle of 64 agents was shorter
/// in every round of a `bench latency` run (p50 113 against 116 us); at n = 8 no difference
/// showed.
pub fn tunables_without_rseq(inherited: Option<&str>) -> String {
    let inherited = inherited.unwrap_or_default();
    let sets_rseq = inherited.split(':').any(|tunable| {
        tunable
            .split_once('=')
            .is_some_and(|(name, _)| name == RSEQ_TUNABLE)
    });
    match (sets_rseq, inherited.is_empty()) {
        (true, _) => inherited.to_string(),
        (false, true) => format!("{RSEQ_TUNABLE}=0"),
        (false, false) => format!("{inherited}:{RSEQ_TUNABLE}=0"),
    }
}

/// [`tunables_without_rseq`] of this process's own [`GLIBC_TUNABLES_VAR`]; `None` when that
/// is not Unicode (it is then passed on as it is).
pub fn child_tunables() -> Option<String> {
    match std::env::var(GLIBC_TUNABLES_VAR) {
        Ok(inherited) => Some(tunables_without_rseq(Some(&inherited))),
        Err(std::env::VarError::NotPresent) => Some(tunables_without_rseq(None)),
        Err(std::env::VarError::NotUnicode(_)) => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rseq_is_turned_off_beside_the_user_s_tunables_unless_the_user_set_it() {
        assert_eq!(tunables_without_rseq(None), "glibc.pthread.rseq=0");
        assert_eq!(tunables_without_rseq(Some("")), "glibc.pthread.rseq=0");
        assert_eq!(
            tunables_without_rseq(Some("glibc.malloc.arena_max=2")),
            "glibc.malloc.arena_max=2:glibc.pthread.rseq=0"
        );
        for own in [
            "glibc.pthread.rseq=1",
            "glibc.malloc.arena_max=2:glibc.pthread.rseq=1:glibc.malloc.check=3",
        ] {
            assert_eq!(tunables_without_rseq(Some(own)), own);
        }
        // A name that only begins like it is another tunable.
        assert_eq!(
            tunables_without_rseq(Some("glibc.pthread.rseq_x=1")),
            "glibc.pthread.rseq_x=1:glibc.pthread.rseq=0"
        );
    }
}
