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
