//! What a run measured: the plant's telemetry accumulated into histograms and counters (the
//! report's figures, see [`crate::report`]).

use hdrhistogram::{CreationError, Histogram};
use wire::payload::RejectCause;
use wire::{AgentTelemetry, TelemetryHeader};

/// The longest duration a histogram holds (longer ones count as this long), ns: one hour.
const HIGHEST_NS: u64 = 3_600_000_000_000;

/// A histogram of nanoseconds, 1 ns .. 1 hour, 3 significant digits.
fn histogram() -> Result<Histogram<u64>, CreationError> {
    Histogram::new_with_bounds(1, HIGHEST_NS, 3)
}

/// The longest controller time an agent's histogram tells apart (1 s; longer saturates).
const CONTROLLER_HIGHEST_NS: u64 = 1_000_000_000;

/// One agent's controller times: two significant digits, so that a thousand of them stay
/// small.
fn controller_histogram() -> Result<Histogram<u64>, CreationError> {
    Histogram::new_with_bounds(1, CONTROLLER_HIGHEST_NS, 2)
}

/// `|period - reference|` in ns as the jitter histogram takes it (at least 1).
fn deviation_ns(period_ns: u64, reference_ns: f64) -> u64 {
    ((period_ns as f64 - reference_ns).abs().round() as u64).max(1)
}

/// The tick periods, kept as their jitter needs them, in memory that does not grow with the run.
#[derive(Debug)]
enum Periods {
    /// Realtime: the nominal period is known, each period's jitter is recorded as it comes.
    Nominal {
        nominal_ns: f64,
        jitter: Histogram<u64>,
    },
    /// Lockstep: the jitter is against the mean period, known only at the end. The periods are
    /// kept in a histogram one digit finer than the jitter's (a period is then known within
    /// 1/20000 of itself, so its deviation from the mean within that too), and their exact sum.
    Mean {
        periods: Histogram<u64>,
        sum_ns: f64,
    },
}

impl Periods {
    fn new(nominal_ns: Option<f64>) -> Result<Self, CreationError> {
        Ok(match nominal_ns {
            Some(nominal_ns) => Self::Nominal {
                nominal_ns,
                jitter: histogram()?,
            },
            None => Self::Mean {
                periods: Histogram::new_with_bounds(1, HIGHEST_NS, 4)?,
                sum_ns: 0.0,
            },
        })
    }

    fn record(&mut self, period_ns: u64) {
        match self {
            Self::Nominal { nominal_ns, jitter } => {
                jitter.saturating_record(deviation_ns(period_ns, *nominal_ns));
            }
            Self::Mean { periods, sum_ns } => {
                periods.saturating_record(period_ns);
                *sum_ns += period_ns as f64;
            }
        }
    }

    fn jitter(&self) -> Result<Histogram<u64>, CreationError> {
        match self {
            Self::Nominal { jitter, .. } => Ok(jitter.clone()),
            Self::Mean { periods, sum_ns } => {
                let mut h = histogram()?;
                if periods.is_empty() {
                    return Ok(h);
                }
                let mean = sum_ns / periods.len() as f64;
                for v in periods.iter_recorded() {
                    let period = periods.median_equivalent(v.value_iterated_to());
                    h.saturating_record_n(deviation_ns(period, mean), v.count_at_value());
                }
                Ok(h)
            }
        }
    }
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
    /// Per agent: the time its controller took for each command the plant used.
    pub controller: Vec<Histogram<u64>>,
    /// The tick periods, for their jitter.
    periods: Periods,
    /// Ticks below this one are left out of `cycle`, `latency` and the periods
    /// (`warmup_ticks`).
    warmup: u64,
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
    /// Statistics of `n` agents; the period jitter is against `nominal_period_ns` (realtime)
    /// or, without one, against the mean period (lockstep).
    pub fn new(n: usize, nominal_period_ns: Option<f64>) -> Result<Self, CreationError> {
        Ok(Self {
            n,
            cycle: histogram()?,
            latency: histogram()?,
            controller: (0..n)
                .map(|_| controller_histogram())
                .collect::<Result<_, _>>()?,
            periods: Periods::new(nominal_period_ns)?,
            warmup: 0,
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

    /// The same statistics, with the timing figures of the ticks before `warmup` left out.
    pub fn with_warmup(self, warmup: u64) -> Self {
        Self { warmup, ..self }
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
        let timed = k >= self.warmup;
        if timed && header.cycle_ns != TelemetryHeader::NONE {
            self.cycle.saturating_record(header.cycle_ns.max(1));
        }
        if timed && header.period_ns != TelemetryHeader::NONE {
            self.periods.record(header.period_ns);
        }
        if header.is_degraded() {
            self.degraded_ticks += 1;
        }
        for ((ranges, controller), a) in self
            .held
            .iter_mut()
            .zip(self.controller.iter_mut())
            .zip(agents)
        {
            if timed && a.latency_ns != AgentTelemetry::NONE {
                self.latency
                    .saturating_record(u64::from(a.latency_ns).max(1));
            }
            if timed && a.controller_ns != AgentTelemetry::NONE && !a.held() {
                controller.saturating_record(u64::from(a.controller_ns).max(1));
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
    pub fn jitter(&self) -> Result<Histogram<u64>, CreationError> {
        self.periods.jitter()
    }

    /// The running p99 of the cycle time, microseconds.
    pub fn cycle_p99_us(&self) -> Option<f64> {
        (!self.cycle.is_empty()).then(|| self.cycle.value_at_quantile(0.99) as f64 / 1000.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::Percentiles;

    #[test]
    fn records_count_lost_ticks_and_keep_totals() {
        let mut s = TimingStats::new(2, None).unwrap();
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
        let jitter = s.jitter().unwrap();
        assert_eq!(
            (jitter.len(), jitter.max()),
            (1, 1),
            "one period, the mean itself"
        );
        assert_eq!(s.held, vec![vec![], vec![[0, 0], [3, 3]]]);
        let p = Percentiles::of(&s.cycle);
        assert!((p.p50.unwrap() - 10.0).abs() < 0.1);
    }

    #[test]
    fn the_warm_up_is_left_out_of_the_timing_figures_and_nothing_else() {
        let mut s = TimingStats::new(1, Some(1e6)).unwrap().with_warmup(3);
        let mut h = TelemetryHeader::default();
        for k in 0..8u64 {
            h.tick = k;
            // The warm-up's ticks are slow and late; the others on time.
            let slow = k < 3;
            h.cycle_ns = if slow { 900_000 } else { 100_000 };
            h.period_ns = if slow { 3_000_000 } else { 1_000_000 };
            let status = if k == 1 || k == 5 {
                AgentTelemetry::HELD_MISSING
            } else {
                AgentTelemetry::USED
            };
            let a = AgentTelemetry {
                latency_ns: if slow { 800_000 } else { 50_000 },
                ..agent(k as u32 + 1, status)
            };
            s.record(&h, &[a]);
        }
        s.flush();
        assert_eq!((s.cycle.len(), s.latency.len()), (5, 5), "ticks 3..=7");
        assert!(s.cycle.max() < 200_000, "only the fast ones");
        let jitter = s.jitter().unwrap();
        assert_eq!(
            (jitter.len(), jitter.max()),
            (5, 1),
            "on time: 1 ns at least"
        );
        assert!(s.latency.max() < 60_000);
        // Ticks, holds and commands are counted over the whole run.
        assert_eq!(s.records, 8);
        assert_eq!(s.held, vec![vec![[1, 1], [5, 5]]]);
        assert_eq!(s.commands, vec![8]);
    }

    fn agent(commands_total: u32, status: u32) -> AgentTelemetry {
        AgentTelemetry {
            latency_ns: 1,
            commands_total,
            status,
            incarnation: 0,
            controller_ns: 1_500,
        }
    }

    #[test]
    fn a_resumed_tick_counts_once_and_totals_add_up_over_plants() {
        let mut s = TimingStats::new(1, None).unwrap();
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

    /// A stats object that saw ticks with these periods.
    fn with_periods(nominal_ns: Option<f64>, periods: &[u64]) -> TimingStats {
        let mut s = TimingStats::new(0, nominal_ns).unwrap();
        let mut h = TelemetryHeader::default();
        for (k, &p) in periods.iter().enumerate() {
            h.tick = k as u64;
            h.period_ns = p;
            s.record(&h, &[]);
        }
        s.flush();
        s
    }

    /// The jitter as it was computed from every period kept.
    fn exact_jitter(nominal_ns: Option<f64>, periods: &[u64]) -> Histogram<u64> {
        let mean = periods.iter().map(|&p| p as f64).sum::<f64>() / periods.len() as f64;
        let reference = nominal_ns.unwrap_or(mean);
        let mut h = histogram().unwrap();
        for &p in periods {
            h.saturating_record(deviation_ns(p, reference));
        }
        h
    }

    #[test]
    fn jitter_is_measured_against_the_nominal_or_the_mean() {
        assert_eq!(
            with_periods(None, &[900, 1100]).jitter().unwrap().max(),
            100
        );
        let h = with_periods(Some(1000.0), &[900, 1100, 1000])
            .jitter()
            .unwrap();
        assert_eq!((h.len(), h.max(), h.min()), (3, 100, 1));
        let h = with_periods(Some(800.0), &[900, 1100]).jitter().unwrap();
        assert_eq!((h.min(), h.max()), (100, 300));
        assert!(with_periods(None, &[]).jitter().unwrap().is_empty());
    }

    /// Lockstep periods of a slow machine: about 60 us with a few ms-long outliers. The jitter
    /// from the histogram of periods is the one from every period kept, within the precision of
    /// the histograms: a period is known within 1/32768 of itself, a jitter value within 1/1024.
    #[test]
    fn jitter_about_the_mean_matches_the_one_of_every_period() {
        let mut x = 0x2545_f491_4f6c_dd1du64;
        let periods: Vec<u64> = (0..100_000)
            .map(|k| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                let base = 55_000 + x % 10_000;
                if k % 997 == 0 { base * 80 } else { base }
            })
            .collect();
        let got = with_periods(None, &periods).jitter().unwrap();
        let want = exact_jitter(None, &periods);
        assert_eq!(got.len(), want.len());
        let mean = periods.iter().sum::<u64>() as f64 / periods.len() as f64;
        for q in [0.0, 0.5, 0.9, 0.99, 0.999, 1.0] {
            let (g, w) = (
                got.value_at_quantile(q) as f64,
                want.value_at_quantile(q) as f64,
            );
            // A jitter of w is a period of at most mean + w, rounded to 1 ns.
            let period_error = (mean + w) / 32768.0 + 1.0;
            assert!(
                (g - w).abs() <= w / 1024.0 + period_error,
                "quantile {q}: {g} against {w}"
            );
        }
        // Realtime jitter is recorded as it comes: exactly the same.
        let got = with_periods(Some(60_000.0), &periods).jitter().unwrap();
        let want = exact_jitter(Some(60_000.0), &periods);
        assert_eq!(got, want);
    }
}
