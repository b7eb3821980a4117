//! `run --log FILE --log-every K`: the plant's trajectory records written to a trajectory log
//! (see [`crate::trajlog`] for the format).
//!
//! The newest record is held back until a later one comes: if the plant dies, the record of the
//! tick its successor resumes at may already be in, and the new plant does that tick again
//! ([`Recorder::rewind`] drops it), so the log has every tick once.

use std::path::Path;

use crate::events::FaultEvent;
use crate::trajlog::{
    FaultRecord, HeldRecord, LogError, LogHeader, LogMeter, TickRecord, TimingRecord, TrajectoryLog,
};
use scenario::Setup;
use wire::{RecordHeader, TelemetryHeader};

/// Writes the records the plant publishes every K ticks.
pub struct Recorder {
    log: TrajectoryLog,
    meter: LogMeter,
    record: TickRecord,
    /// The newest record, not yet written.
    pending: Option<TickRecord>,
    n: usize,
    every: u64,
    /// The next tick a record is expected for.
    next: u64,
    /// Records that never reached the supervisor (its buffer overflowed).
    pub lost: u64,
    pub written: u64,
}

fn us(ns: u64) -> f64 {
    if ns == TelemetryHeader::NONE {
        f64::NAN
    } else {
        ns as f64 / 1000.0
    }
}

impl Recorder {
    /// Creates the log file (before any process starts, so a bad path costs nothing).
    pub fn create(path: &Path, setup: &Setup, every: u64) -> Result<Self, LogError> {
        let header = LogHeader::new(setup, every);
        Ok(Self {
            log: TrajectoryLog::create(path, &header)?,
            meter: LogMeter::new(&setup.formation),
            record: TickRecord::default(),
            pending: None,
            n: setup.formation.n(),
            every,
            next: 0,
            lost: 0,
            written: 0,
        })
    }

    /// Takes one trajectory record of the plant (keyframes are the recording's, not the log's).
    pub fn take(&mut self, h: &RecordHeader, values: &[f64]) -> Result<(), LogError> {
        if values.len() != 4 * self.n || h.is_keyframe() {
            return Ok(());
        }
        if !h.is_final() && h.tick > self.next {
            self.lost += (h.tick - self.next) / self.every;
        }
        self.next = h.tick + self.every;
        let (p, u) = values.split_at(2 * self.n);
        let r = &mut self.record;
        r.tick = h.tick;
        r.t = h.t;
        r.positions.clear();
        r.positions
            .extend(p.chunks_exact(2).map(|xy| [xy[0], xy[1]]));
        if h.is_final() {
            r.commands = None;
            r.timing = None;
        } else {
            let c = r.commands.get_or_insert_with(Vec::new);
            c.clear();
            c.extend(u.chunks_exact(2).map(|xy| [xy[0], xy[1]]));
            r.timing = Some(TimingRecord {
                cycle_us: us(h.cycle_ns),
                period_us: us(h.period_ns),
            });
        }
        self.meter.fill(r);
        let record = std::mem::take(&mut self.record);
        self.hold_back(record)?;
        if h.is_final() {
            self.write_pending()?;
        }
        Ok(())
    }

    /// Writes the pending record if `record` comes after it, and keeps `record` pending.
    fn hold_back(&mut self, record: TickRecord) -> Result<(), LogError> {
        match self.pending.take() {
            Some(prev) if prev.tick < record.tick => {
                self.log.write_tick(&prev)?;
                self.written += 1;
                self.record = prev;
            }
            Some(prev) => self.record = prev,
            None => {}
        }
        self.pending = Some(record);
        Ok(())
    }

    fn write_pending(&mut self) -> Result<(), LogError> {
        if let Some(prev) = self.pending.take() {
            self.log.write_tick(&prev)?;
            self.written += 1;
            self.record = prev;
        }
        Ok(())
    }

    /// A new plant resumes at tick `k`: a pending record of tick `k` or later is dropped.
    pub fn rewind(&mut self, k: u64) -> Result<(), LogError> {
        if self.pending.as_ref().is_some_and(|p| p.tick >= k) {
            self.pending = None;
        }
        self.write_pending()?;
        self.next = k.div_ceil(self.every) * self.every;
        Ok(())
    }

    /// Writes what is pending, then the run's fault events and the held ticks of every agent
    /// that was held (`held`: each agent's held ranges in the order of the report's `agents`,
    /// none without a report; after the last tick: the recoveries and the holds are only known
    /// at the end); flushes and syncs the file.
    pub fn finish<'a>(
        mut self,
        events: &[FaultEvent],
        held: impl IntoIterator<Item = &'a [[u64; 2]]>,
    ) -> Result<(), LogError> {
        self.write_pending()?;
        for e in events {
            self.log.write_fault(&FaultRecord::from(e))?;
        }
        // Only the agents that were held: the log of a run without faults stays as it was.
        for (i, ticks) in held
            .into_iter()
            .enumerate()
            .filter(|(_, ticks)| !ticks.is_empty())
        {
            self.log.write_held(&HeldRecord {
                agent: i + 1,
                ticks: ticks.to_vec(),
            })?;
        }
        self.log.finish()
    }
}
