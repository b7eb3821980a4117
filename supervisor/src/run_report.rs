//! What a run measured, and the report: one JSON object (`--json`) or a readable summary.

use std::collections::BTreeMap;

use hdrhistogram::{CreationError, Histogram};
use serde::Serialize;
use wire::payload::RejectCause;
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
    /// The current (last) process of the agent; 0 if none was started.
    pub pid: u32,
    pub restarts: u32,
    /// Velocity commands the plant took from this agent.
    pub commands: u64,
    /// The ticks in which the plant held this agent still (u = 0), as inclusive ranges
    /// `[first, last]`: down, missing, stale or rejected. A trajectory recomputed with `u = 0`
    /// on exactly these ticks is the run's.
    pub held: Vec<[u64; 2]>,
    /// Ticks in `held`.
    pub held_ticks: u64,
}

/// One process lost, and what the supervisor did about it.
#[derive(Debug, Clone, Serialize)]
pub struct FaultEvent {
    /// Seconds since the supervisor started the run.
    pub time_s: f64,
    /// The newest tick the supervisor had seen.
    pub tick: u64,
    /// 1-based agent, `null` for the plant.
    pub agent: Option<usize>,
    /// `killed` (--kill), `chaos` (--chaos-kill-every), `hung` (alive but silent for
    /// agent_timeout_ms; SIGKILLed), `never-connected` (no hello within startup_timeout_ms;
    /// SIGKILLed), `exited` (died on its own), `plant-killed` (--kill-plant), `plant-died`.
    pub cause: &'static str,
    /// The fault was injected (--kill, --hang, --chaos-kill-every, --kill-plant).
    pub injected: bool,
    pub pid: u32,
    /// How the process ended, e.g. `signal: 9 (SIGKILL)`.
    pub exit: String,
    /// A new process was started for it.
    pub restarted: bool,
    pub new_pid: Option<u32>,
    /// The tick of the new agent's first accepted command, or the new plant's first tick (the
    /// tick it resumed at).
    pub recovered_tick: Option<u64>,
    /// Fault (the kill, or the exit seen) -> the new agent's first accepted command, or the
    /// new plant's first state published; milliseconds. `null` when it never recovered.
    pub recovery_ms: Option<f64>,
    #[serde(skip)]
    pub fault_ns: u64,
}

/// Percentiles of recovery times, milliseconds.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct RecoveryStats {
    pub count: usize,
    pub p50: Option<f64>,
    pub p99: Option<f64>,
    pub max: Option<f64>,
}

impl RecoveryStats {
    /// Nearest-rank percentiles of the values.
    pub fn of(mut values: Vec<f64>) -> Self {
        values.retain(|v| v.is_finite());
        values.sort_by(f64::total_cmp);
        let rank = |q: f64| -> Option<f64> {
            let len = values.len();
            if len == 0 {
                return None;
            }
            let i = ((q * len as f64).ceil() as usize).clamp(1, len) - 1;
            values.get(i).copied()
        };
        Self {
            count: values.len(),
            p50: rank(0.5),
            p99: rank(0.99),
            max: values.last().copied(),
        }
    }
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct FaultReport {
    /// Processes the supervisor SIGKILLed (injected faults, hung or never-connected agents).
    pub killed: u64,
    /// Processes started again (agents and plant).
    pub restarted: u64,
    /// Messages the plant refused, all causes.
    pub rejected_commands: u64,
    /// The same per cause: unknown_agent, wrong_token, wrong_publisher, wrong_epoch,
    /// wrong_tick, duplicate, non_finite, too_fast.
    pub rejected_by_cause: BTreeMap<&'static str, u64>,
    pub plant_restarts: u64,
    /// Agents SIGSTOPped by --hang.
    pub hung_injected: u64,
    /// Chaos draws that found their agent already down (nobody was killed).
    pub chaos_skipped: u64,
    /// Agent recovery times (fault -> first accepted command of the new process).
    pub recovery_ms: RecoveryStats,
    pub events: Vec<FaultEvent>,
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
    /// Maneuver law: the reference's final `r`, `theta` and `s` (the symmetry figures are then
    /// taken in its moving frame `zeta = R(theta)^T (p - r) / s`).
    pub reference: Option<crate::trajlog::ReferenceRecord>,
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

fn fmt_ms(v: Option<f64>) -> String {
    v.map_or("-".into(), |ms| format!("{ms:.1} ms"))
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
        if let Some(reference) = &r.reference {
            println!(
                "reference   r = [{:.6}, {:.6}]  theta {:.6}  s {:.6}   (symmetry in its moving frame)",
                reference.r[0], reference.r[1], reference.theta, reference.s
            );
        }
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
        let f = &r.faults;
        if !f.events.is_empty() || f.rejected_commands > 0 {
            let rejected: Vec<String> = f
                .rejected_by_cause
                .iter()
                .filter(|(_, v)| **v > 0)
                .map(|(k, v)| format!("{k} {v}"))
                .collect();
            println!(
                "faults      {} events, {} killed, {} restarted ({} plant), recovery p50 {} p99 {}{}",
                f.events.len(),
                f.killed,
                f.restarted,
                f.plant_restarts,
                fmt_ms(f.recovery_ms.p50),
                fmt_ms(f.recovery_ms.p99),
                if rejected.is_empty() {
                    String::new()
                } else {
                    format!("; rejected: {}", rejected.join(", "))
                }
            );
            for e in f.events.iter().take(20) {
                let who = e
                    .agent
                    .map_or("plant".to_string(), |a| format!("agent {a}"));
                println!(
                    "  {:>9.3} s  tick {:>8}  {:<9} {:<16} pid {:>7} -> {:<7}  recovered {}",
                    e.time_s,
                    e.tick,
                    who,
                    e.cause,
                    e.pid,
                    e.new_pid.map_or("-".to_string(), |p| p.to_string()),
                    match (e.recovered_tick, e.recovery_ms) {
                        (Some(k), Some(ms)) => format!("at tick {k} after {ms:.1} ms"),
                        _ => "no".to_string(),
                    }
                );
            }
            if f.events.len() > 20 {
                println!("  ... {} more in --json", f.events.len() - 20);
            }
        }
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
