//! The system-wide monotonic clock, comparable between processes on one machine.

/// Nanoseconds of `CLOCK_MONOTONIC`: a timestamp written by one process can be subtracted from
/// one read by another.
pub use platform::clock::monotonic_ns;
