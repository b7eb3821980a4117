//! `run --log FILE --log-every K`: the plant's trajectory records written to a trajectory log
//! (see `supervisor::trajlog` for the format).

use std::path::Path;

use anyhow::Result;
use formation::Setup;
use supervisor::trajlog::{LogError, LogHeader, LogMeter, TickRecord, TimingRecord, TrajectoryLog};
use wire::services::{RECORD, RecordSubscriber};
use wire::{ReceiveError, RecordHeader, TelemetryHeader};

/// Writes the records the plant publishes every K ticks.
pub struct Recorder {
    log: TrajectoryLog,
    meter: LogMeter,
    record: TickRecord,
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
            n: setup.formation.n(),
            every,
            next: 0,
            lost: 0,
            written: 0,
        })
    }

    pub fn every(&self) -> u64 {
        self.every
    }

    /// Writes every record queued at `sub`.
    pub fn drain(&mut self, sub: &RecordSubscriber) -> Result<()> {
        while let Some(sample) = sub.receive().map_err(|e| ReceiveError::new(RECORD, e))? {
            let h: RecordHeader = *sample.user_header();
            let values = sample.payload();
            if values.len() != 4 * self.n {
                continue;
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
            self.log.write_tick(r)?;
            self.written += 1;
        }
        Ok(())
    }

    /// Flushes and syncs the file.
    pub fn finish(self) -> Result<(), LogError> {
        self.log.finish()
    }
}
