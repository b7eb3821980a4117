//! The wake-up path: how a process waits for the next message, and how it wakes the waiters.
//!
//! Version 1, measured in `notes/wakeup-floor.md`: a blocked process takes tens of microseconds
//! to wake on these machines, so a waiter first polls its data cooperatively (checking, then
//! yielding the core) for [`WaitPolicy::poll`], and only then blocks on an iceoryx2 event
//! listener, in slices of at most [`WaitPolicy::block`]. The writer rings a [`Doorbell`]
//! (`notify()`) after every send.
//!
//! No wake-up is lost: an iceoryx2 listener latches notifications. Before blocking, the waiter
//! drains stale notifications, checks the data once more and only then blocks; a notification
//! that arrives after that check is still pending when the wait starts, so the wait returns at
//! once. Timeouts are never inferred from elapsed time alone: when a deadline has passed the
//! data is checked one last time before [`Wait::TimedOut`] is returned.
//!
//! The plant and agents use only [`Waiter::wait`] and [`Doorbell::ring`], so a faster mechanism
//! can replace this one behind the same two calls.

use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::ipc;
use thiserror::Error;

use crate::services::ReceiveError;
use crate::signals;

/// How long to poll before blocking, and the longest single block.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WaitPolicy {
    /// Cooperative polling (check, `yield_now`) before blocking.
    pub poll: Duration,
    /// Longest single blocking wait; the stop flag and the deadline are checked between them.
    pub block: Duration,
}

impl Default for WaitPolicy {
    fn default() -> Self {
        Self {
            poll: Duration::from_micros(200),
            block: Duration::from_millis(10),
        }
    }
}

impl WaitPolicy {
    /// The default policy with `poll_us` microseconds of polling.
    pub fn with_poll_us(poll_us: u64) -> Self {
        Self {
            poll: Duration::from_micros(poll_us),
            ..Self::default()
        }
    }
}

/// How a wait ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wait<T> {
    /// The check produced a value.
    Ready(T),
    /// The deadline passed and a last check found nothing.
    TimedOut,
    /// SIGINT or SIGTERM arrived (see [`crate::signals`]).
    Stopped,
}

/// A wait failed.
#[derive(Debug, Error)]
pub enum WaitError {
    #[error(transparent)]
    Receive(#[from] ReceiveError),
    #[error("waiting on the event listener failed: {0}")]
    Listener(String),
}

/// A doorbell could not be rung.
#[derive(Debug, Error)]
#[error("cannot notify the waiters: {0}")]
pub struct RingError(pub String);

/// The waiting side: an event listener plus the poll-then-block policy.
#[derive(Debug)]
pub struct Waiter {
    listener: Listener<ipc::Service>,
    policy: WaitPolicy,
}

impl Waiter {
    pub fn new(listener: Listener<ipc::Service>, policy: WaitPolicy) -> Self {
        Self { listener, policy }
    }

    pub fn policy(&self) -> WaitPolicy {
        self.policy
    }

    /// Calls `check` until it returns `Some`, `deadline` passes (`None`: no deadline) or a stop
    /// is requested. `check` must be cheap and non-blocking (e.g. drain a subscriber).
    pub fn wait<T>(
        &self,
        deadline: Option<Instant>,
        mut check: impl FnMut() -> Result<Option<T>, ReceiveError>,
    ) -> Result<Wait<T>, WaitError> {
        let start = Instant::now();
        loop {
            if let Some(v) = check()? {
                return Ok(Wait::Ready(v));
            }
            if signals::stop_requested() {
                return Ok(Wait::Stopped);
            }
            let now = Instant::now();
            if deadline.is_some_and(|d| now >= d) {
                return Ok(Wait::TimedOut);
            }
            if now.duration_since(start) < self.policy.poll {
                std::thread::yield_now();
                continue;
            }
            // Block: drain stale notifications, check once more, then wait for a new one.
            self.listener
                .try_wait(|_| {})
                .map_err(|e| WaitError::Listener(format!("{e:?}")))?;
            if let Some(v) = check()? {
                return Ok(Wait::Ready(v));
            }
            let mut slice = self.policy.block;
            if let Some(d) = deadline {
                slice = slice.min(d.saturating_duration_since(Instant::now()));
            }
            if slice.is_zero() {
                continue;
            }
            match self.listener.timed_wait(|_| {}, slice) {
                Ok(_) => {}
                // A signal interrupted the wait: the loop checks the stop flag.
                Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => {}
                Err(e) => return Err(WaitError::Listener(format!("{e:?}"))),
            }
        }
    }

    /// Blocks until `deadline` or a stop request, ignoring notifications (a schedule's sleep).
    /// Sleeps until `spin` before the deadline, then yields the core until it is reached.
    pub fn sleep_until(deadline: Instant, spin: Duration) -> Wait<()> {
        loop {
            if signals::stop_requested() {
                return Wait::Stopped;
            }
            let now = Instant::now();
            if now >= deadline {
                return Wait::Ready(());
            }
            let left = deadline - now;
            if left > spin {
                std::thread::sleep((left - spin).min(Duration::from_millis(10)));
            } else {
                std::thread::yield_now();
            }
        }
    }
}

/// The ringing side: wakes every waiter of an event service.
#[derive(Debug)]
pub struct Doorbell {
    notifier: Notifier<ipc::Service>,
}

impl Doorbell {
    pub fn new(notifier: Notifier<ipc::Service>) -> Self {
        Self { notifier }
    }

    /// Wakes the waiters (call it after every send). Returns how many listeners were notified.
    pub fn ring(&self) -> Result<usize, RingError> {
        self.notifier
            .notify()
            .map_err(|e| RingError(format!("{e:?}")))
    }
}
