//! SIGINT and SIGTERM as a stop flag.
//!
//! The processes of the runtime create their iceoryx2 nodes with signal handling disabled and
//! install this handler instead: a signal only sets a flag, and interrupts a blocking wait
//! (the handler is installed without `SA_RESTART`). Every [`crate::Waiter`] checks the flag, so
//! a stop request ends any wait within one poll step.

use platform::Signal;

/// The stop handler could not be installed.
pub use platform::signal::HandlerError as SignalError;
/// Sets the stop flag from inside the process.
pub use platform::signal::request_stop;
/// True once SIGINT or SIGTERM arrived (or [`request_stop`] was called).
pub use platform::signal::stop_requested;

/// Installs the handler of SIGINT and SIGTERM that sets the stop flag.
pub fn install_stop_handler() -> Result<(), SignalError> {
    platform::signal::install_stop_handler(&[Signal::Int, Signal::Term])
}
