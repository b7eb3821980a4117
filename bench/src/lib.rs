//! Lockstep cycle latency of the runtime, measured in the same invocation as the designs one
//! would use instead and as the machine's floor.
//!
//! Layers: [`shm`] and [`children`] are the bench's side of the platform (its shared-memory
//! files, agent processes that are always reaped; the system calls are [`platform`]'s); [`protocol`] is the concept (one protocol, the
//! [`protocol::Transport`] trait, the shared plant loop); [`transports`] are its
//! implementations; [`suite`] runs them in interleaved rounds; [`report`] and [`plot`] turn the
//! results into tables, JSON and SVG; [`startup`] measures a run's startup and memory against
//! `n`. [`runtime`] is the runtime the bench carries in its own
//! executable (its plant, agents and supervisor), or another build to compare with.

pub mod children;
pub mod costs;
pub mod pin;
pub mod plot;
pub mod protocol;
pub mod record_cost;
pub mod report;
pub mod runtime;
pub mod shm;
pub mod startup;
pub mod suite;
pub mod transports;
