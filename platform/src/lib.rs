//! The runtime's one door to the operating system (Linux).
//!
//! Every `libc` call and every `unsafe` block of the workspace is here, behind safe functions;
//! the other crates deny `unsafe_code` (a workspace lint) and do not depend on `libc`. Each
//! module is one capability:
//!
//! - [`shm`]: a file mapped `MAP_SHARED`, typed as a value made of atomics ([`shm::Shared`]);
//! - [`futex`]: `FUTEX_WAIT` / `FUTEX_WAKE` on a word other processes map too;
//! - [`affinity`]: the CPUs a thread may run on, and pinning it to one;
//! - [`clock`]: the system-wide monotonic clock, comparable between processes;
//! - [`signal`]: signals as a stop flag, and sending a signal to a process;
//! - [`exits`]: the exits of children as they happen (a pidfd each, in one epoll set);
//! - [`process`]: children that die with their parent, whether a process exists, reaping,
//!   timer slack, the CPU time of reaped children;
//! - [`sched`]: `SCHED_FIFO`, locked memory, and children that may not use them;
//! - [`power`]: how deep idle CPUs may sleep (a wake-up latency request);
//! - [`proc`]: what `/proc` says of a process (its state, parent, children, CPU time, whether
//!   it blocks in a futex);
//! - [`net`]: the socket option `std` does not offer.
//!
//! Fallible operations return a small error enum each, with the OS error as its source.

#![allow(unsafe_code)]

pub mod affinity;
pub mod clock;
pub mod exits;
pub mod futex;
pub mod net;
pub mod power;
pub mod proc;
pub mod process;
pub mod sched;
pub mod shm;
pub mod signal;

pub use signal::Signal;
