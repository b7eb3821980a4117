//! What the plant writes: the state (board and doorbell for the agents, a sample for
//! observers), the telemetry and trajectory records, and the cycle log.

use std::fs::File;
use std::io::{BufWriter, Write as _};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result};
use wire::boards::StateBoardWriter;
use wire::services::{
    RECORD, RecordPublisher, STATE, STEP, StatePublisher, StepPublisher, TELEMETRY,
    TelemetryPublisher,
};
use wire::step_log::StepLogWriter;
use wire::{
    AgentTelemetry, Doorbell, RecordHeader, SendError, StateHeader, StepEntry, StepHeader,
    TelemetryHeader, clock,
};

use super::slot::Slot;
use super::swarm::Swarm;

/// The timing of one tick, as telemetry and trajectory records give it.
#[derive(Debug, Clone, Copy)]
pub(super) struct TickTimes {
    /// When the tick's state was published.
    pub published: Instant,
    /// As in [`TelemetryHeader::cycle_ns`].
    pub cycle_ns: u64,
    /// As in [`TelemetryHeader::period_ns`].
    pub period_ns: u64,
    /// As in [`TelemetryHeader::late_ns`].
    pub late_ns: u64,
}

impl TickTimes {
    /// A record that is not of a tick that ran: nothing measured.
    pub fn unmeasured(published: Instant) -> Self {
        Self {
            published,
            cycle_ns: TelemetryHeader::NONE,
            period_ns: TelemetryHeader::NONE,
            late_ns: 0,
        }
    }
}

pub(super) struct Outbox {
    pub state: StatePublisher,
    /// The state board of this plant's epoch: what the agents read.
    pub state_board: StateBoardWriter,
    pub state_bell: Doorbell,
    pub telemetry: TelemetryPublisher,
    /// `None` without `--record-every`.
    pub record: Option<RecordPublisher>,
    /// Publish a trajectory record every this many ticks (and of the final state).
    pub record_every: Option<u64>,
    /// With `--record-steps`: every tick's step, and the keyframe a plant starts from.
    pub step: Option<StepPublisher>,
    /// With `--record-steps`: the step log the steps go to first (as samples once it is full,
    /// or when it could not be made).
    pub step_log: Option<StepLogWriter>,
    pub cycle_log: Option<BufWriter<File>>,
    pub period_log: Option<BufWriter<File>>,
}

/// The header of the state of tick `k`, stamped as published `age` ago.
fn state_header(swarm: &Swarm, k: u64, flags: u32, age: Duration) -> StateHeader {
    StateHeader {
        tick: k,
        t: k as f64 * swarm.dt,
        published_ns: clock::monotonic_ns().saturating_sub(age.as_nanos() as u64),
        epoch: swarm.rules.epoch,
        flags,
        n: swarm.n() as u32,
        reserved: 0,
    }
}

impl Outbox {
    /// Publishes the state of tick `k` to the agents, stamped as published at `published`, and
    /// rings the doorbell.
    pub fn state(&self, swarm: &Swarm, k: u64, flags: u32, published: Instant) -> Result<()> {
        let header = state_header(swarm, k, flags, published.elapsed());
        self.state_board.write(header, &swarm.p);
        self.state_bell.ring()?;
        Ok(())
    }

    /// Publishes the state of tick `k` (the positions now) as a sample for observers (the
    /// supervisor). The agents read the board, so this goes out between ticks, before the
    /// board is written, outside the agents' way: once the sample of tick `k` is out, the plant
    /// has done tick `k - 1` and not yet begun tick `k`, which is where a restarted plant
    /// resumes.
    pub fn observe(&self, swarm: &Swarm, k: u64, flags: u32) -> Result<()> {
        let mut sample = self
            .state
            .loan_slice_uninit(2 * swarm.n())
            .map_err(|e| SendError::new(STATE, e))?;
        *sample.user_header_mut() = state_header(swarm, k, flags, Duration::ZERO);
        let sample = sample.write_from_slice(&swarm.p);
        sample.send().map_err(|e| SendError::new(STATE, e))?;
        Ok(())
    }

    /// The telemetry record of tick `k` (or of the wait before it, or of the end, as `flags`
    /// say).
    pub fn telemetry(&self, swarm: &Swarm, k: u64, times: TickTimes, flags: u32) -> Result<()> {
        let mut sample = self
            .telemetry
            .loan_slice_uninit(swarm.n())
            .map_err(|e| SendError::new(TELEMETRY, e))?;
        let age_ns = times.published.elapsed().as_nanos() as u64;
        let now_ns = clock::monotonic_ns();
        let totals = &swarm.totals;
        *sample.user_header_mut() = TelemetryHeader {
            tick: k,
            published_ns: now_ns.saturating_sub(age_ns),
            sent_ns: now_ns,
            cycle_ns: times.cycle_ns,
            period_ns: times.period_ns,
            late_ns: times.late_ns,
            degraded_ticks_total: totals.degraded_ticks,
            deadline_misses_total: totals.deadline_misses,
            rejected_total: totals.rejected.iter().sum(),
            rejected_by_cause: totals.rejected,
            stale_total: totals.stale,
            epoch: swarm.rules.epoch,
            flags: flags
                | if swarm.degraded && flags == 0 {
                    TelemetryHeader::DEGRADED
                } else {
                    0
                },
            answered: swarm.slots.iter().filter(|s| s.tick.u.is_some()).count() as u32,
            connected: swarm.slots.connected() as u32,
        };
        let slots = swarm.slots.as_slice();
        let sample = sample.write_from_fn(|i| slots.get(i).map_or_else(unknown_agent, agent));
        sample.send().map_err(|e| SendError::new(TELEMETRY, e))?;
        Ok(())
    }

    /// Whether tick `k` has a trajectory record.
    pub fn record_due(&self, k: u64) -> bool {
        self.record_every
            .is_some_and(|every| k.is_multiple_of(every))
    }

    /// Positions `p(t_k)` and the commands of the step from them, for the trajectory log.
    pub fn record(
        &self,
        swarm: &Swarm,
        k: u64,
        cycle_ns: u64,
        period_ns: u64,
        flags: u32,
    ) -> Result<()> {
        let Some(publisher) = &self.record else {
            return Ok(());
        };
        let n = swarm.n();
        let mut sample = publisher
            .loan_slice_uninit(4 * n)
            .map_err(|e| SendError::new(RECORD, e))?;
        let final_state = flags & (RecordHeader::FINAL | RecordHeader::KEYFRAME) != 0;
        let now_ns = clock::monotonic_ns();
        *sample.user_header_mut() = RecordHeader {
            tick: k,
            t: k as f64 * swarm.dt,
            published_ns: if final_state {
                now_ns
            } else {
                now_ns.saturating_sub(swarm.published_at.elapsed().as_nanos() as u64)
            },
            cycle_ns,
            period_ns,
            flags,
            n: n as u32,
            epoch: swarm.rules.epoch,
            reserved: 0,
        };
        let two_n = 2 * n;
        let slots = swarm.slots.as_slice();
        let sample = sample.write_from_fn(|j| {
            if j < two_n {
                swarm.p[j]
            } else if final_state {
                f64::NAN
            } else {
                let i = j - two_n;
                slots[i / 2].step.u[i % 2]
            }
        });
        sample.send().map_err(|e| SendError::new(RECORD, e))?;
        Ok(())
    }

    /// With `--record-steps`: the positions this plant starts from at tick `k`, before its
    /// first tick (a trajectory record flagged [`RecordHeader::KEYFRAME`]).
    pub fn keyframe(&self, swarm: &Swarm, k: u64) -> Result<()> {
        if self.step.is_none() {
            return Ok(());
        }
        let none = TelemetryHeader::NONE;
        self.record(swarm, k, none, none, RecordHeader::KEYFRAME)
    }

    /// With `--record-steps`: the step of tick `k` (each agent's `u`, the tick it answered,
    /// why), sent before the step is taken.
    pub fn step(&mut self, swarm: &Swarm, k: u64, times: &TickTimes) -> Result<()> {
        let Some(publisher) = &self.step else {
            return Ok(());
        };
        let age_ns = times.published.elapsed().as_nanos() as u64;
        let header = StepHeader {
            tick: k,
            published_ns: clock::monotonic_ns().saturating_sub(age_ns),
            cycle_ns: times.cycle_ns,
            period_ns: times.period_ns,
            late_ns: times.late_ns,
            epoch: swarm.rules.epoch,
            n: swarm.n() as u32,
        };
        let slots = swarm.slots.as_slice();
        let entry = |i: usize| {
            slots
                .get(i)
                .map_or_else(StepEntry::default, |slot| StepEntry {
                    u: slot.step.u,
                    answered_tick: slot.step.answered_tick(k).unwrap_or(StepEntry::NO_TICK),
                    latency_ns: slot.tick.latency,
                    status: slot.step.status,
                    incarnation: slot.incarnation(),
                    reserved: 0,
                })
        };
        if let Some(log) = &mut self.step_log
            && log.push(&header, entry)
        {
            return Ok(());
        }
        let mut sample = publisher
            .loan_slice_uninit(swarm.n())
            .map_err(|e| SendError::new(STEP, e))?;
        *sample.user_header_mut() = header;
        let sample = sample.write_from_fn(entry);
        sample.send().map_err(|e| SendError::new(STEP, e))?;
        Ok(())
    }

    /// The cycle log's line of a tick: its cycle time in ns, `-` if some command was not in.
    pub fn log_cycle(&mut self, cycle_ns: u64) -> Result<()> {
        log_line(&mut self.cycle_log, cycle_ns).context("cannot write the cycle log")
    }

    /// The period log's line of a tick: its period in ns, `-` for the first.
    pub fn log_period(&mut self, period_ns: u64) -> Result<()> {
        log_line(&mut self.period_log, period_ns).context("cannot write the period log")
    }

    pub fn flush(&mut self) -> Result<()> {
        if let Some(log) = &mut self.cycle_log {
            log.flush().context("cannot write the cycle log")?;
        }
        if let Some(log) = &mut self.period_log {
            log.flush().context("cannot write the period log")?;
        }
        Ok(())
    }
}

/// One line of a per-tick log: `ns`, or `-` for [`TelemetryHeader::NONE`] (nothing measured).
fn log_line(log: &mut Option<BufWriter<File>>, ns: u64) -> std::io::Result<()> {
    match log {
        None => Ok(()),
        Some(log) if ns == TelemetryHeader::NONE => writeln!(log, "-"),
        Some(log) => writeln!(log, "{ns}"),
    }
}

/// An agent's part of a telemetry record.
fn agent(slot: &Slot) -> AgentTelemetry {
    AgentTelemetry {
        latency_ns: slot.tick.latency,
        commands_total: slot.commands_total,
        status: slot.step.status,
        incarnation: slot.incarnation(),
        controller_ns: if slot.step.status == AgentTelemetry::USED {
            slot.controller_ns
        } else {
            AgentTelemetry::NONE
        },
    }
}

/// The part of an entry past the swarm (there is none: the sample has one per agent).
fn unknown_agent() -> AgentTelemetry {
    AgentTelemetry {
        latency_ns: AgentTelemetry::NONE,
        commands_total: 0,
        status: AgentTelemetry::HELD_MISSING,
        incarnation: AgentTelemetry::NONE,
        controller_ns: AgentTelemetry::NONE,
    }
}
