//! What a run measured: the plant's telemetry accumulated into histograms and counters (the
//! report's figures, see [`supervisor::report`]).

use hdrhistogram::{CreationError, Histogram};
use wire::payload::RejectCause;
use wire::{AgentTelemetry, TelemetryHeader};

/// A histogram of nanoseconds, 1 ns .. 1 hour, 3 significant digits.
fn histogram() -> Result<Histogram<u64>, CreationError> {
    Histogram::new_with_bounds(1, 3_600_000_000_000, 3)
}

/// The plant's telemetry, accumulated record by record.
///
/// A record is *committed* only once the record of a later tick (or the final one) arrives:
/// when the plant dies, the record of the tick its successor resumes at may already be in, and
/// that tick is done again by the new plant. [`TimingStats::rewind`] drops it, so that every
/// tick is counted once, as the plant that went on did it. Counters the plant keeps since its
/// start (`*_total`) are added up over the plants of the run.
#[derive(Debug)]
pub struct TimingStats {
    n: usize,
    pub cycle: Histogram<u64>,
    pub latency: Histogram<u64>,
    /// Every tick period, ns (jitter needs their mean, known only at the end).
    pub periods: Vec<u64>,
    /// The newest committed header.
    pub last: Option<TelemetryHeader>,
    /// Per agent: velocity commands the plants accepted (committed ticks; summed by
    /// [`TimingStats::flush`], like the other totals).
    pub commands: Vec<u64>,
    /// Per agent: the ticks it was held still (u = 0), as inclusive ranges `[first, last]`.
    pub held: Vec<Vec<[u64; 2]>>,
    /// Committed ticks in which some agent was held still.
    pub degraded_ticks: u64,
    /// Refused messages per cause (indexed by `RejectCause as usize`), over all plants.
    pub rejected: [u64; RejectCause::COUNT],
    pub deadline_misses: u64,
    pub stale: u64,
    /// The totals of the plants that died, and of the current plant.
    base: Totals,
    epoch: Totals,
    /// Records that never reached the supervisor (its buffer overflowed).
    pub lost: u64,
    next_tick: Option<u64>,
    /// Ticks whose telemetry was seen.
    pub records: u64,
    /// When the plant published its first state ([`wire::clock::monotonic_ns`]).
    pub first_published_ns: Option<u64>,
    /// The newest record, not yet committed.
    pending: Option<(TelemetryHeader, Vec<AgentTelemetry>)>,
    spare: Vec<AgentTelemetry>,
}

/// Counters a plant keeps since its start.
#[derive(Debug, Clone, Default)]
struct Totals {
    commands: Vec<u64>,
    rejected: [u64; RejectCause::COUNT],
    deadline_misses: u64,
    stale: u64,
}

impl Totals {
    fn new(n: usize) -> Self {
        Self {
            commands: vec![0; n],
            ..Self::default()
        }
    }

    fn take(&mut self, header: &TelemetryHeader, agents: &[AgentTelemetry]) {
        for (total, a) in self.commands.iter_mut().zip(agents) {
            *total = u64::from(a.commands_total);
        }
        self.rejected = header.rejected_by_cause;
        self.deadline_misses = header.deadline_misses_total;
        self.stale = header.stale_total;
    }

    fn add(&mut self, other: &Totals) {
        for (a, b) in self.commands.iter_mut().zip(&other.commands) {
            *a += b;
        }
        for (a, b) in self.rejected.iter_mut().zip(&other.rejected) {
            *a += b;
        }
        self.deadline_misses += other.deadline_misses;
        self.stale += other.stale;
    }
}

impl TimingStats {
    pub fn new(n: usize) -> Result<Self, CreationError> {
        Ok(Self {
            n,
            cycle: histogram()?,
            latency: histogram()?,
            periods: Vec::new(),
            last: None,
            commands: vec![0; n],
            held: vec![Vec::new(); n],
            degraded_ticks: 0,
            rejected: [0; RejectCause::COUNT],
            deadline_misses: 0,
            stale: 0,
            base: Totals::new(n),
            epoch: Totals::new(n),
            lost: 0,
            next_tick: None,
            records: 0,
            first_published_ns: None,
            pending: None,
            spare: Vec::new(),
        })
    }

    /// Takes one record (startup records are not ticks and are skipped).
    pub fn record(&mut self, header: &TelemetryHeader, agents: &[AgentTelemetry]) {
        if header.is_startup() {
            return;
        }
        if let Some((h, a)) = self.pending.take() {
            if header.is_final() || header.tick > h.tick {
                self.commit(&h, &a);
            }
            self.spare = a;
        }
        if header.is_final() {
            self.epoch.take(header, agents);
            self.sum_totals();
            self.last = Some(*header);
            return;
        }
        let mut copy = std::mem::take(&mut self.spare);
        copy.clear();
        copy.extend_from_slice(agents);
        self.pending = Some((*header, copy));
    }

    /// Commits what is pending and sums the totals (the end of the run).
    pub fn flush(&mut self) {
        if let Some((h, a)) = self.pending.take() {
            self.commit(&h, &a);
        }
        self.sum_totals();
    }

    /// A new plant resumes at tick `k`: the pending record of tick `k` or later is dropped (the
    /// new plant does that tick again), and the dead plant's totals are kept.
    pub fn rewind(&mut self, k: u64) {
        if let Some((h, a)) = self.pending.take()
            && h.tick < k
        {
            self.commit(&h, &a);
        }
        let epoch = std::mem::replace(&mut self.epoch, Totals::new(self.n));
        self.base.add(&epoch);
        self.sum_totals();
        self.next_tick = Some(k);
    }

    fn sum_totals(&mut self) {
        let mut t = self.base.clone();
        t.add(&self.epoch);
        self.commands = t.commands;
        self.rejected = t.rejected;
        self.deadline_misses = t.deadline_misses;
        self.stale = t.stale;
    }

    fn commit(&mut self, header: &TelemetryHeader, agents: &[AgentTelemetry]) {
        if self.first_published_ns.is_none() {
            self.first_published_ns = Some(header.published_ns);
        }
        let k = header.tick;
        if let Some(expected) = self.next_tick
            && k > expected
        {
            self.lost += k - expected;
        }
        self.next_tick = Some(k + 1);
        self.records += 1;
        if header.cycle_ns != TelemetryHeader::NONE {
            self.cycle.saturating_record(header.cycle_ns.max(1));
        }
        if header.period_ns != TelemetryHeader::NONE {
            self.periods.push(header.period_ns);
        }
        if header.is_degraded() {
            self.degraded_ticks += 1;
        }
        for (ranges, a) in self.held.iter_mut().zip(agents) {
            if a.latency_ns != AgentTelemetry::NONE {
                self.latency
                    .saturating_record(u64::from(a.latency_ns).max(1));
            }
            if a.held() {
                match ranges.last_mut() {
                    Some(r) if r[1] + 1 == k => r[1] = k,
                    _ => ranges.push([k, k]),
                }
            }
        }
        self.epoch.take(header, agents);
        self.last = Some(*header);
    }

    /// |period - nominal|: the nominal period in realtime, the mean period in lockstep.
    pub fn jitter(&self, nominal_ns: Option<f64>) -> Result<Histogram<u64>, CreationError> {
        let mut h = histogram()?;
        if self.periods.is_empty() {
            return Ok(h);
        }
        let mean = self.periods.iter().map(|&p| p as f64).sum::<f64>() / self.periods.len() as f64;
        let reference = nominal_ns.unwrap_or(mean);
        for &p in &self.periods {
            h.saturating_record(((p as f64 - reference).abs().round() as u64).max(1));
        }
        Ok(h)
    }

    /// The running p99 of the cycle time, microseconds.
    pub fn cycle_p99_us(&self) -> Option<f64> {
        (!self.cycle.is_empty()).then(|| self.cycle.value_at_quantile(0.99) as f64 / 1000.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use supervisor::report::Percentiles;

    #[test]
    fn records_count_lost_ticks_and_keep_totals() {
        let mut s = TimingStats::new(2).unwrap();
        let agents = [
            AgentTelemetry {
                latency_ns: 5_000,
                commands_total: 1,
                ..AgentTelemetry::default()
            },
            AgentTelemetry {
                latency_ns: AgentTelemetry::NONE,
                commands_total: 0,
                status: AgentTelemetry::HELD_MISSING,
                ..AgentTelemetry::default()
            },
        ];
        let mut h = TelemetryHeader {
            tick: 0,
            cycle_ns: 10_000,
            period_ns: TelemetryHeader::NONE,
            ..TelemetryHeader::default()
        };
        s.record(&h, &agents);
        assert_eq!(s.records, 0, "a record is committed once a later one comes");
        h.tick = 3;
        h.period_ns = 20_000;
        s.record(&h, &agents);
        s.flush();
        assert_eq!(s.lost, 2);
        assert_eq!(s.records, 2);
        assert_eq!(s.cycle.len(), 2);
        assert_eq!(s.latency.len(), 2);
        assert_eq!(s.commands, vec![1, 0]);
        assert_eq!(s.periods, vec![20_000]);
        assert_eq!(s.held, vec![vec![], vec![[0, 0], [3, 3]]]);
        let p = Percentiles::of(&s.cycle);
        assert!((p.p50.unwrap() - 10.0).abs() < 0.1);
    }

    fn agent(commands_total: u32, status: u32) -> AgentTelemetry {
        AgentTelemetry {
            latency_ns: 1,
            commands_total,
            status,
            incarnation: 0,
        }
    }

    #[test]
    fn a_resumed_tick_counts_once_and_totals_add_up_over_plants() {
        let mut s = TimingStats::new(1).unwrap();
        let used = AgentTelemetry::USED;
        let held = AgentTelemetry::HELD_DOWN;
        let mut h = TelemetryHeader::default();
        // Plant 1: ticks 0..=4, tick 3 and 4 held; it dies after sending tick 4's record.
        for k in 0..5u64 {
            h.tick = k;
            h.flags = if k >= 3 { TelemetryHeader::DEGRADED } else { 0 };
            h.rejected_by_cause[RejectCause::WrongToken as usize] = k;
            let status = if k >= 3 { held } else { used };
            s.record(&h, &[agent(k.min(2) as u32 + 1, status)]);
        }
        // Its last published state was tick 4: the new plant does tick 4 again.
        s.rewind(4);
        h.rejected_by_cause = [0; RejectCause::COUNT];
        for k in 4..6u64 {
            h.tick = k;
            h.flags = 0;
            s.record(&h, &[agent((k - 3) as u32, used)]);
        }
        h.tick = 6;
        h.flags = TelemetryHeader::FINAL;
        s.record(&h, &[agent(2, used)]);
        s.flush();
        assert_eq!(s.records, 6, "ticks 0..=5, tick 4 once");
        assert_eq!(s.lost, 0);
        assert_eq!(s.held, vec![vec![[3, 3]]]);
        assert_eq!(s.degraded_ticks, 1);
        // Plant 1 accepted 3 commands by tick 3 (its record of tick 4 was dropped), plant 2 two.
        assert_eq!(s.commands, vec![5]);
        assert_eq!(s.rejected[RejectCause::WrongToken as usize], 3);
    }

    #[test]
    fn jitter_is_measured_against_the_nominal_or_the_mean() {
        let mut s = TimingStats::new(0).unwrap();
        s.periods = vec![900, 1100];
        assert_eq!(s.jitter(None).unwrap().max(), 100);
        assert!(s.jitter(Some(1000.0)).unwrap().max() >= 100);
        let h = s.jitter(Some(800.0)).unwrap();
        assert!(h.value_at_quantile(1.0) >= 300);
    }
}
