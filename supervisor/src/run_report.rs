//! What a run measured, and the report: one JSON object (`--json`) or a readable summary.

use hdrhistogram::{CreationError, Histogram};
use serde::Serialize;
use wire::{AgentTelemetry, TelemetryHeader};

/// Percentiles of one measured duration, microseconds (`null` when nothing was measured).
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct Percentiles {
    pub p50: Option<f64>,
    pub p99: Option<f64>,
    pub p999: Option<f64>,
    pub max: Option<f64>,
    /// Number of values measured.
    pub count: u64,
}

impl Percentiles {
    pub fn of(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self::default();
        }
        let us = |ns: u64| Some(ns as f64 / 1000.0);
        Self {
            p50: us(h.value_at_quantile(0.5)),
            p99: us(h.value_at_quantile(0.99)),
            p999: us(h.value_at_quantile(0.999)),
            max: us(h.max()),
            count: h.len(),
        }
    }
}

/// A histogram of nanoseconds, 1 ns .. 1 hour, 3 significant digits.
fn histogram() -> Result<Histogram<u64>, CreationError> {
    Histogram::new_with_bounds(1, 3_600_000_000_000, 3)
}

/// The plant's telemetry, accumulated record by record.
#[derive(Debug)]
pub struct TimingStats {
    pub cycle: Histogram<u64>,
    pub latency: Histogram<u64>,
    /// Every tick period, ns (jitter needs their mean, known only at the end).
    pub periods: Vec<u64>,
    /// The newest record's header.
    pub last: Option<TelemetryHeader>,
    /// Per agent: velocity commands the plant took so far.
    pub commands: Vec<u64>,
    /// Records that never reached the supervisor (its buffer overflowed).
    pub lost: u64,
    next_tick: Option<u64>,
    /// Ticks whose telemetry was seen.
    pub records: u64,
    /// When the plant published its first state ([`wire::clock::monotonic_ns`]).
    pub first_published_ns: Option<u64>,
}

impl TimingStats {
    pub fn new(n: usize) -> Result<Self, CreationError> {
        Ok(Self {
            cycle: histogram()?,
            latency: histogram()?,
            periods: Vec::new(),
            last: None,
            commands: vec![0; n],
            lost: 0,
            next_tick: None,
            records: 0,
            first_published_ns: None,
        })
    }

    /// Takes one record.
    pub fn record(&mut self, header: &TelemetryHeader, agents: &[AgentTelemetry]) {
        if self.first_published_ns.is_none() {
            self.first_published_ns = Some(header.published_ns);
        }
        if !header.is_final() {
            if let Some(expected) = self.next_tick
                && header.tick > expected
            {
                self.lost += header.tick - expected;
            }
            self.next_tick = Some(header.tick + 1);
            self.records += 1;
            if header.cycle_ns != TelemetryHeader::NONE {
                self.cycle.saturating_record(header.cycle_ns.max(1));
            }
            if header.period_ns != TelemetryHeader::NONE {
                self.periods.push(header.period_ns);
            }
            for a in agents {
                if a.latency_ns != AgentTelemetry::NONE {
                    self.latency
                        .saturating_record(u64::from(a.latency_ns).max(1));
                }
            }
        }
        for (total, a) in self.commands.iter_mut().zip(agents) {
            *total = u64::from(a.commands_total);
        }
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

#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct SymmetryReport {
    pub edge_max: f64,
    pub self_max: f64,
    pub cnv_full: f64,
    /// Final `cnv_full` over the initial one.
    pub cnv_reduction: f64,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct TheoryReport {
    pub null_dim: usize,
    pub lambda_min: f64,
    pub lambda_max: f64,
    pub dt_max: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct TimingReport {
    /// State published -> last command in.
    pub cycle_us: Percentiles,
    /// |tick period - nominal period| (realtime: 1/rate_hz; lockstep: the mean period).
    pub period_jitter_us: Percentiles,
    /// State published -> one agent's command in, over all agents and ticks.
    pub command_latency_us: Percentiles,
    /// Ticks in which some agent's command was missing, stale or rejected (its u = 0).
    pub degraded_ticks: u64,
    /// Realtime: ticks whose commands were not all in before the next tick.
    pub deadline_misses: u64,
    /// Realtime: per-agent uses of a command older than max_command_age_ms (or of none).
    pub stale_commands: u64,
    /// Wall time from the first tick's telemetry to the end, seconds.
    pub wall_s: f64,
    pub ticks_per_s: f64,
    /// Telemetry records the supervisor missed (the figures above are then a sample).
    pub telemetry_lost: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct AgentReport {
    /// 1-based label.
    pub id: usize,
    pub pid: u32,
    pub restarts: u32,
    /// Velocity commands the plant took from this agent.
    pub commands: u64,
}

#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct FaultReport {
    pub killed: u64,
    pub restarted: u64,
    pub rejected_commands: u64,
}

/// The report of `supervisor run`; its keys are a contract for users' scripts.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub n: usize,
    pub law: String,
    pub mode: String,
    /// Ticks done (the final state is `p(ticks * dt)`).
    pub ticks: u64,
    pub t: f64,
    /// True when the run was stopped (Ctrl-C, SIGTERM) before its last tick.
    pub stopped: bool,
    pub namespace: String,
    pub final_positions: Vec<[f64; 2]>,
    pub steady_state: Option<Vec<[f64; 2]>>,
    pub symmetry: SymmetryReport,
    pub theory: TheoryReport,
    pub timing: TimingReport,
    pub agents: Vec<AgentReport>,
    pub faults: FaultReport,
}

fn fmt_us(v: Option<f64>) -> String {
    match v {
        Some(us) if us >= 1000.0 => format!("{:.2} ms", us / 1000.0),
        Some(us) => format!("{us:.1} us"),
        None => "-".into(),
    }
}

fn line(p: &Percentiles) -> String {
    format!(
        "p50 {}  p99 {}  p99.9 {}  max {}",
        fmt_us(p.p50),
        fmt_us(p.p99),
        fmt_us(p.p999),
        fmt_us(p.max)
    )
}

impl Report {
    /// The readable summary, for a terminal.
    pub fn print_summary(&self) {
        let r = self;
        let t = &r.timing;
        println!(
            "C_{}v, {} law, {} agents, {}: {} ticks to t = {:.3} s{}",
            r.n,
            r.law,
            r.n,
            r.mode,
            r.ticks,
            r.t,
            if r.stopped { " (stopped early)" } else { "" }
        );
        println!(
            "wall        {:.3} s, {:.0} ticks/s",
            t.wall_s, t.ticks_per_s
        );
        println!(
            "symmetry    cnv_full {:.3e} ({:.3e} of the initial)  edge_max {:.3e}  self_max {:.3e}",
            r.symmetry.cnv_full, r.symmetry.cnv_reduction, r.symmetry.edge_max, r.symmetry.self_max
        );
        println!(
            "theory      null_dim {}  lambda_min {:.6}  lambda_max {:.6}  dt_max {:.6}",
            r.theory.null_dim, r.theory.lambda_min, r.theory.lambda_max, r.theory.dt_max
        );
        println!("cycle       {}", line(&t.cycle_us));
        println!("jitter      {}", line(&t.period_jitter_us));
        println!("latency     {}", line(&t.command_latency_us));
        println!(
            "degraded    {} ticks, {} deadline misses, {} stale commands, {} rejected",
            t.degraded_ticks, t.deadline_misses, t.stale_commands, r.faults.rejected_commands
        );
        let (lo, hi) = r.agents.iter().fold((u64::MAX, 0), |(lo, hi), a| {
            (lo.min(a.commands), hi.max(a.commands))
        });
        println!(
            "agents      {} processes, {}..{} commands each",
            r.agents.len(),
            if r.agents.is_empty() { 0 } else { lo },
            hi
        );
        if t.telemetry_lost > 0 {
            println!(
                "note        {} telemetry records were missed; timing is a sample",
                t.telemetry_lost
            );
        }
        if r.n <= 16 {
            println!(
                "final positions{}",
                if r.steady_state.is_some() {
                    "              steady state"
                } else {
                    ""
                }
            );
            for (i, p) in r.final_positions.iter().enumerate() {
                match r.steady_state.as_ref().and_then(|s| s.get(i)) {
                    Some(q) => println!(
                        "  {:>4}  {:>12.6} {:>12.6}   {:>12.6} {:>12.6}",
                        i + 1,
                        p[0],
                        p[1],
                        q[0],
                        q[1]
                    ),
                    None => println!("  {:>4}  {:>12.6} {:>12.6}", i + 1, p[0], p[1]),
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_count_lost_ticks_and_keep_totals() {
        let mut s = TimingStats::new(2).unwrap();
        let agents = [
            AgentTelemetry {
                latency_ns: 5_000,
                commands_total: 1,
            },
            AgentTelemetry {
                latency_ns: AgentTelemetry::NONE,
                commands_total: 0,
            },
        ];
        let mut h = TelemetryHeader {
            tick: 0,
            cycle_ns: 10_000,
            period_ns: TelemetryHeader::NONE,
            ..TelemetryHeader::default()
        };
        s.record(&h, &agents);
        h.tick = 3;
        h.period_ns = 20_000;
        s.record(&h, &agents);
        assert_eq!(s.lost, 2);
        assert_eq!(s.records, 2);
        assert_eq!(s.cycle.len(), 2);
        assert_eq!(s.latency.len(), 2);
        assert_eq!(s.commands, vec![1, 0]);
        assert_eq!(s.periods, vec![20_000]);
        let p = Percentiles::of(&s.cycle);
        assert!((p.p50.unwrap() - 10.0).abs() < 0.1);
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
