//! `timer` and `timer-fifo`: the machine alone keeping the runtime's realtime schedule.
//!
//! The plant's schedule exactly as the runtime's plant keeps it ([`wire::Schedule`], the same
//! code: sleep until the spin before a tick with 1 ns timer slack, then spin until it is due),
//! with no agents, no control law and no boards: what a realtime table's period jitter, deadline
//! misses and CPU are when nothing but the timer runs. A tick counts as missed only when the
//! schedule woke after the next tick was already due. `timer-fifo` keeps it under SCHED_FIFO
//! with memory locked, as `--sched fifo` runs the runtime's plant (its spin
//! [`wire::Schedule::SPIN_FIFO`]), on a thread of its own that ends with its policy.
//!
//! Lockstep has no schedule: the transport is realtime only.

use std::time::{Duration, Instant};

use formation::Vector2;
use scenario::Sched;
use wire::Schedule;
use wire::affinity::Role;

use crate::pin;
use crate::protocol::{self, Command, Link, Run, RunError, Spec, Transport};

/// The `timer` transport; `fifo`: under SCHED_FIFO at [`Sched::DEFAULT_FIFO_PRIORITY`].
#[derive(Debug, Clone, Copy)]
pub struct Timer {
    pub fifo: bool,
}

impl Transport for Timer {
    fn name(&self) -> &'static str {
        if self.fifo { "timer-fifo" } else { "timer" }
    }

    fn carries_law(&self) -> bool {
        false
    }

    fn supports_lockstep(&self) -> bool {
        false
    }

    fn unavailable(&self, spec: &Spec) -> Option<String> {
        match spec.mode {
            protocol::Mode::Lockstep => Some("realtime only (lockstep has no schedule)".into()),
            protocol::Mode::Realtime { .. } => None,
        }
    }

    fn run(&self, spec: &Spec) -> Result<Run, RunError> {
        let name = self.name();
        if let Some(reason) = self.unavailable(spec) {
            return Err(RunError::Unavailable {
                transport: name,
                reason,
            });
        }
        let keep = || -> Result<Run, RunError> {
            let _pin = pin::ThreadPin::new(pin::cpu(spec, Role::Plant))
                .map_err(|e| RunError::failed(name, e))?;
            let spin = if self.fifo {
                Schedule::SPIN_FIFO
            } else {
                Schedule::SPIN
            };
            protocol::drive(name, Box::new(TimerLink { n: spec.n, spin }), spec, false)
        };
        if !self.fifo {
            // On the bench's own thread, as every in-bench transport's plant.
            return keep();
        }
        // A thread of its own, whose policy ends with it.
        std::thread::scope(|s| {
            s.spawn(|| {
                platform::sched::enter_realtime(Sched::DEFAULT_FIFO_PRIORITY).map_err(|e| {
                    RunError::Unavailable {
                        transport: name,
                        reason: e.to_string(),
                    }
                })?;
                let run = keep();
                platform::sched::unlock_memory();
                run
            })
            .join()
            .unwrap_or_else(|_| {
                Err(RunError::failed(
                    name,
                    anyhow::anyhow!("the timer's thread panicked"),
                ))
            })
        })
    }
}

/// A tick with nobody to wait for: it is complete once published, unless the schedule woke
/// so late that the next tick was already due.
struct TimerLink {
    n: usize,
    spin: Duration,
}

impl Link for TimerLink {
    fn publish(&mut self, _k: u64, _t: f64, _p: &[Vector2<f64>]) -> Result<(), RunError> {
        Ok(())
    }

    fn collect(
        &mut self,
        _k: u64,
        _commands: &mut [Command],
        deadline: Instant,
    ) -> Result<usize, RunError> {
        Ok(if Instant::now() < deadline { self.n } else { 0 })
    }

    fn answers(&self) -> u64 {
        0
    }

    fn pids(&self) -> Vec<u32> {
        Vec::new()
    }

    fn finish(self: Box<Self>) -> Result<(), RunError> {
        Ok(())
    }

    fn schedule_spin(&self) -> Duration {
        self.spin
    }
}
