//! The wire contract shared by `plant`, `agent` and `supervisor`.
//!
//! Everything two processes must agree on lives here and nowhere else. The modules are layered:
//! each uses only modules listed before it.
//!
//! - [`names`]: every service, board, entry key, doorbell and file name of a run;
//! - [`env`](mod@env): every environment variable the runtime reads;
//! - [`payload`]: the `#[repr(C)]` payload types, each with a stable `#[type_name]`;
//! - [`spare`]: the supervisor's word to a spare agent process (its assignment);
//! - [`error`]: the errors of opening a port, sending and receiving;
//! - [`clock`]: the system-wide monotonic clock used for timestamps across processes;
//! - [`signals`]: SIGINT/SIGTERM as a stop flag that every wait checks;
//! - [`futex`]: cross-process futex words in a shared-memory file;
//! - [`limits`]: service limits sized from `n`;
//! - [`namespace`]: the per-run iceoryx2 namespace (a config prefix), so parallel runs never see
//!   each other, and the cleanup that removes every shared-memory file a run left;
//! - [`affinity`]: optional CPU pinning of the run's processes ([`env::CPU_PIN_VAR`]);
//! - [`boards`]: the blackboards the tick's state and commands travel on;
//! - [`wake`]: how a process waits for the next message and how it wakes the waiters
//!   (poll a shared futex word cooperatively, then block on it) behind one small abstraction;
//! - [`schedule`]: the realtime tick schedule (sleep, wake early, spin) of the plant;
//! - [`services`]: the bus on top, one process's node in the run and a typed constructor of
//!   every port of the contract (publish-subscribe services, boards, doorbells).
//!
//! The data flow of one tick: the plant writes the state (`2n` positions as
//! [`payload::StatePoint`]s and a [`payload::StateHeader`]) to its state board, rings the state
//! doorbell and publishes the state as a sample for observers; each agent copies its own and its
//! neighbours' positions off the board, writes one [`payload::Command`] to its command board (a blackboard of
//! its own) and rings the command doorbell; once it rang for every agent the plant waits for,
//! the plant reads their boards, integrates and publishes one telemetry record ([`payload::TelemetryHeader`] with one
//! [`payload::AgentTelemetry`] per agent) for the supervisor. When the supervisor writes a
//! trajectory log, the plant also publishes every K-th tick's positions and commands
//! ([`payload::RecordHeader`]).

pub mod affinity;
pub mod boards;
pub mod clock;
pub mod env;
pub mod error;
pub mod futex;
pub mod limits;
pub mod logging;
pub mod names;
pub mod namespace;
pub mod parent;
pub mod payload;
pub mod schedule;
pub mod services;
pub mod signals;
pub mod spare;
pub mod step_log;
pub mod wake;

pub use boards::StateRead;
pub use error::{OpenError, ReceiveError, SendError};
pub use limits::Limits;
pub use names::DoorbellName;
pub use namespace::{CleanupError, CleanupReport, Namespace, NamespaceError};
pub use payload::{
    AgentTelemetry, Command, CommandKind, RecordHeader, StateHeader, StepEntry, StepHeader,
    TelemetryHeader,
};
pub use schedule::Schedule;
pub use services::Bus;
pub use wake::{Doorbell, DoorbellError, RingError, Wait, WaitError, WaitPolicy, Waiter};

/// The exit code of an agent whose controller failed (raised, or returned no command): the
/// supervisor restarts it as its policy says, and ends the run once it will not restart it.
pub const EXIT_CONTROLLER_FAILED: i32 = 3;

/// iceoryx2's log in the runtime's own words, at `Warn` unless `IOX2_LOG_LEVEL` says
/// otherwise ([`logging::init`]). Call it first thing, before iceoryx2 logs anything.
pub fn init_logging() {
    logging::init();
}
