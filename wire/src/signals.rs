//! SIGINT and SIGTERM as a stop flag.
//!
//! The processes of the runtime create their iceoryx2 nodes with signal handling disabled and
//! install this handler instead: a signal only sets a flag, and interrupts a blocking wait
//! (the handler is installed without `SA_RESTART`). Every [`crate::Waiter`] checks the flag, so
//! a stop request ends any wait within one poll step.

use std::sync::atomic::{AtomicBool, Ordering};

use thiserror::Error;

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_stop_signal(_signal: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

/// The stop handler could not be installed.
#[derive(Debug, Error)]
#[error("cannot install the handler of signal {signal}: {source}")]
pub struct SignalError {
    pub signal: i32,
    pub source: std::io::Error,
}

/// Installs the handler of SIGINT and SIGTERM that sets the stop flag.
pub fn install_stop_handler() -> Result<(), SignalError> {
    for signal in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: a zeroed sigaction is valid; the handler only stores to an atomic, which is
        // async-signal-safe.
        let rc = unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_stop_signal as extern "C" fn(libc::c_int) as usize;
            action.sa_flags = 0;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(signal, &action, std::ptr::null_mut())
        };
        if rc != 0 {
            return Err(SignalError {
                signal,
                source: std::io::Error::last_os_error(),
            });
        }
    }
    Ok(())
}

/// True once SIGINT or SIGTERM arrived (or [`request_stop`] was called).
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// Sets the stop flag from inside the process.
pub fn request_stop() {
    STOP.store(true, Ordering::SeqCst);
}
