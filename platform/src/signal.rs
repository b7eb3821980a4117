//! Signals: the few the runtime sends, a stop flag that signals set, and sending a signal to a
//! process.
//!
//! [`install_stop_handler`] makes the given signals set a process-wide flag and nothing else,
//! and interrupt a blocking system call (the handler is installed without `SA_RESTART`), so a
//! loop that checks [`stop_requested`] around its waits ends soon after the signal.

use std::io;
use std::sync::atomic::{AtomicBool, Ordering};

use thiserror::Error;

/// A signal the runtime sends or handles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Signal {
    /// `SIGINT`: a terminal's Ctrl-C.
    Int,
    /// `SIGTERM`: a request to stop.
    Term,
    /// `SIGKILL`: ends the process at once.
    Kill,
    /// `SIGSTOP`: stops the process until `SIGCONT`.
    Stop,
    /// `SIGCONT`: resumes a stopped process.
    Cont,
}

impl Signal {
    /// The signal's number.
    pub fn number(self) -> i32 {
        match self {
            Signal::Int => libc::SIGINT,
            Signal::Term => libc::SIGTERM,
            Signal::Kill => libc::SIGKILL,
            Signal::Stop => libc::SIGSTOP,
            Signal::Cont => libc::SIGCONT,
        }
    }

    /// The signal's name (`SIGKILL`).
    pub fn name(self) -> &'static str {
        match self {
            Signal::Int => "SIGINT",
            Signal::Term => "SIGTERM",
            Signal::Kill => "SIGKILL",
            Signal::Stop => "SIGSTOP",
            Signal::Cont => "SIGCONT",
        }
    }
}

impl std::fmt::Display for Signal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_stop_signal(_signal: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

/// The stop handler could not be installed.
#[derive(Debug, Error)]
#[error("cannot install the handler of {signal}: {source}")]
pub struct HandlerError {
    pub signal: Signal,
    pub source: io::Error,
}

/// Makes each of `signals` set the stop flag ([`stop_requested`]) and interrupt a blocking
/// system call. `SIGKILL` and `SIGSTOP` cannot be handled: asking for them is an error.
pub fn install_stop_handler(signals: &[Signal]) -> Result<(), HandlerError> {
    for &signal in signals {
        // SAFETY: an all-zero sigaction is valid (no flags, empty mask, which sigemptyset
        // makes sure of); the handler only stores to an atomic, which is async-signal-safe;
        // sigaction reads `action` and writes nothing (no old action asked for).
        let rc = unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_stop_signal as extern "C" fn(libc::c_int) as usize;
            action.sa_flags = 0;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(signal.number(), &action, std::ptr::null_mut())
        };
        if rc != 0 {
            return Err(HandlerError {
                signal,
                source: io::Error::last_os_error(),
            });
        }
    }
    Ok(())
}

/// True once a signal of [`install_stop_handler`] arrived (or [`request_stop`] was called).
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// Sets the stop flag from inside the process.
pub fn request_stop() {
    STOP.store(true, Ordering::SeqCst);
}

/// A signal could not be sent.
#[derive(Debug, Error)]
#[error("cannot send {signal} to process {pid}: {source}")]
pub struct SendError {
    pub pid: u32,
    pub signal: Signal,
    pub source: io::Error,
}

/// Sends `signal` to process `pid`.
///
/// A pid names a process only until it is reaped: send only to a child not yet reaped (or a
/// process known to be alive), or the pid may have been reused by another process.
pub fn send(pid: u32, signal: Signal) -> Result<(), SendError> {
    let err = |source| SendError {
        pid,
        signal,
        source,
    };
    // 0 and negative pids name process groups, not one process.
    let target = match libc::pid_t::try_from(pid) {
        Ok(p) if p > 0 => p,
        _ => return Err(err(io::Error::from_raw_os_error(libc::ESRCH))),
    };
    // SAFETY: kill takes plain integers and touches no memory of this process.
    if unsafe { libc::kill(target, signal.number()) } == 0 {
        Ok(())
    } else {
        Err(err(io::Error::last_os_error()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn signals_that_cannot_be_handled_are_refused_by_name() {
        let err = install_stop_handler(&[Signal::Kill]).unwrap_err();
        assert_eq!(err.signal, Signal::Kill);
        assert!(err.to_string().contains("SIGKILL"), "{err}");
    }

    #[test]
    fn a_pid_that_names_a_group_is_refused() {
        let err = send(0, Signal::Cont).unwrap_err();
        assert_eq!(err.source.raw_os_error(), Some(libc::ESRCH));
        assert!(send(u32::MAX, Signal::Cont).is_err());
    }

    #[test]
    fn a_child_gets_the_signal() {
        use std::os::unix::process::ExitStatusExt as _;
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .unwrap();
        let sent = send(child.id(), Signal::Kill);
        if sent.is_err() {
            child.kill().ok();
        }
        let status = child.wait().unwrap();
        sent.unwrap();
        assert_eq!(status.signal(), Some(libc::SIGKILL));
    }

    #[test]
    fn a_handled_signal_sets_the_stop_flag() {
        install_stop_handler(&[Signal::Term]).unwrap();
        send(std::process::id(), Signal::Term).unwrap();
        for _ in 0..10_000 {
            if stop_requested() {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        panic!("SIGTERM did not set the stop flag");
    }
}
