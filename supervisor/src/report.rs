//! The report of `supervisor run`: one JSON object (`--json`) or a readable summary. Its keys
//! are a contract for users' scripts; programs that read a run's report (the benchmark) use
//! these types.

use std::collections::BTreeMap;

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

pub use recording::FaultEvent;

/// Percentiles of one measured duration, microseconds (`null` when nothing was measured).
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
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
    /// The first ticks left out of `cycle_us`, `period_jitter_us` and `command_latency_us`
    /// (`warmup_ticks`; 0: none).
    pub warmup_ticks: u64,
    /// The start of the first process (the plant) -> the first tick's state published, ms:
    /// spawning every agent, their connecting and the plant's admission of each.
    pub startup_ms: Option<f64>,
    /// The start of the plant -> the start of the last of the run's first agents, ms.
    pub spawn_ms: Option<f64>,
}

/// The memory of the run's processes at its first tick: proportional set sizes (`Pss` of
/// `/proc/PID/smaps_rollup`: private pages plus a share of every page mapped with others), KiB;
/// and the files they hold open.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct MemoryReport {
    /// The median of the agents sampled (`null` if none could be read).
    pub agent_pss_kib: Option<u64>,
    /// The largest of them.
    pub agent_pss_kib_max: Option<u64>,
    /// Agents whose memory was read (at most 16, spread over the swarm).
    pub agents_sampled: usize,
    pub plant_pss_kib: Option<u64>,
    pub supervisor_pss_kib: Option<u64>,
    /// Files one agent holds open: the median of the agents sampled, and the most. Its own
    /// ports take a few dozen, whatever the run's size.
    pub agent_open_files: Option<usize>,
    pub agent_open_files_max: Option<usize>,
    /// The plant holds about six per agent (nine with spares), the supervisor about five.
    pub plant_open_files: Option<usize>,
    pub supervisor_open_files: Option<usize>,
}

#[derive(Debug, Clone, Serialize)]
pub struct AgentReport {
    /// 1-based label.
    pub id: usize,
    /// The host that runs it: a remote host's name, or [`AgentReport::LOCAL`].
    pub host: String,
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
    /// The time spent inside the controller's `step` per tick, as the agent measured it
    /// around the call (the commands the plant used; after the warm-up).
    pub controller_us: Percentiles,
}

impl AgentReport {
    /// The `host` of an agent on the plant's own host.
    pub const LOCAL: &'static str = "local";
}

/// The round trip of a remote host's tick (its state out, its commands in), microseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct HostRtt {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

/// Messages from a host that the bridge refused, by cause.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct HostRefused {
    /// An agent not of this host, or not a message.
    pub unknown_agent: u64,
    /// Not the incarnation and token the roster gives the agent (a stale incarnation).
    pub wrong_token: u64,
    /// A message of the incarnation already carried.
    pub duplicate: u64,
}

impl From<bridge::stats::Refused> for HostRefused {
    fn from(r: bridge::stats::Refused) -> Self {
        Self {
            unknown_agent: r.unknown_agent,
            wrong_token: r.wrong_token,
            duplicate: r.duplicate,
        }
    }
}

/// One remote host of the run.
#[derive(Debug, Clone, Serialize)]
pub struct HostReport {
    pub name: String,
    /// Its agents, 1-based.
    pub agents: Vec<usize>,
    pub rtt_us: HostRtt,
    /// Tick messages that never arrived, either way (a partition's, too).
    pub messages_lost: u64,
    /// Times it was lost and came back with the same `join`.
    pub partitions: u32,
    /// Ticks in which some agent of the host was held.
    pub degraded_ticks: u64,
    /// Times it was lost (partitions and ends of its `join`).
    pub losses: u32,
    /// `join`s of it adopted (more than 1: it was replaced).
    pub joins: u32,
    pub states_sent: u64,
    pub commands_carried: u64,
    pub refused: HostRefused,
}

/// A `join` refused over TLS: the host it asked to be is not the one its certificate names.
/// It got nothing (no setup, no agents, not the standby role).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct RefusedHost {
    /// The host name it asked for (`join --host`).
    pub host: String,
    /// The name on its certificate (the common name its TLS link proved).
    pub certificate: String,
    pub reason: String,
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
    /// Spare agent processes kept ready (`spares`).
    pub spares: usize,
    /// Agents replaced by a spare (the other restarts started a new process).
    pub spares_used: u64,
    /// Spare processes started over the run (the first `spares` and every refill).
    pub spares_started: u64,
    /// Recovery times of the agents a spare replaced, and of the others.
    pub recovery_ms_spare: RecoveryStats,
    pub recovery_ms_fresh: RecoveryStats,
    pub events: Vec<FaultEvent>,
}

/// The report of `supervisor run`; its keys are a contract for users' scripts.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub n: usize,
    pub law: String,
    /// Which controller the agents ran: `builtin:LAW`, `python:FILE` or `exe:PATH`.
    pub controller: String,
    /// Whose positions each agent read: `tree`, `cycle` or `all`.
    pub neighbours: String,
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
    pub reference: Option<recording::trajlog::ReferenceRecord>,
    /// Maneuver law: how the reference's motion entered each step, `tangent` or `secant`.
    pub maneuver_feedforward: Option<String>,
    /// The leader (anchored laws).
    pub leader: Option<usize>,
    /// With `leader = "auto"`: why that leader, the `lambda_min` it gives and the worst's.
    pub leader_choice: Option<formation::LeaderChoice>,
    pub symmetry: SymmetryReport,
    pub theory: TheoryReport,
    pub timing: TimingReport,
    pub memory: MemoryReport,
    pub agents: Vec<AgentReport>,
    /// The remote hosts (empty when every agent ran on the plant's host).
    pub hosts: Vec<HostReport>,
    /// Hosts that connected with names the run does not know (they got nothing).
    pub unknown_hosts: Vec<String>,
    /// Over TLS: `join`s whose certificate names another host than the one they asked for
    /// (they got nothing).
    pub refused_hosts: Vec<RefusedHost>,
    pub faults: FaultReport,
    /// The live view (`--live`): where it listened, its clients, what it sent and dropped.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub live: Option<recording::record::LiveReport>,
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
            "wall        {:.3} s, {:.0} ticks/s; startup {} (the last agent started after {})",
            t.wall_s,
            t.ticks_per_s,
            fmt_ms(t.startup_ms),
            fmt_ms(t.spawn_ms)
        );
        let kib =
            |v: Option<u64>| v.map_or("-".into(), |k| format!("{:.2} MiB", k as f64 / 1024.0));
        println!(
            "memory      PSS agent {} (median of {}, max {}), plant {}, supervisor {}",
            kib(r.memory.agent_pss_kib),
            r.memory.agents_sampled,
            kib(r.memory.agent_pss_kib_max),
            kib(r.memory.plant_pss_kib),
            kib(r.memory.supervisor_pss_kib)
        );
        let files = |v: Option<usize>| v.map_or("-".into(), |f| f.to_string());
        println!(
            "open files  agent {} (max {}), plant {}, supervisor {}",
            files(r.memory.agent_open_files),
            files(r.memory.agent_open_files_max),
            files(r.memory.plant_open_files),
            files(r.memory.supervisor_open_files)
        );
        println!(
            "symmetry    cnv_full {:.3e} ({:.3e} of the initial)  edge_max {:.3e}  self_max {:.3e}",
            r.symmetry.cnv_full, r.symmetry.cnv_reduction, r.symmetry.edge_max, r.symmetry.self_max
        );
        if let Some(reference) = &r.reference {
            println!(
                "reference   r = [{:.6}, {:.6}]  theta {:.6}  s {:.6}   (symmetry in its moving frame; {} feed-forward)",
                reference.r[0],
                reference.r[1],
                reference.theta,
                reference.s,
                r.maneuver_feedforward.as_deref().unwrap_or("tangent")
            );
        }
        if let Some(c) = &r.leader_choice {
            println!(
                "leader      {} (auto: the largest lambda_min, {:.6}; the worst leader, {}, gives {:.6})",
                c.leader, c.lambda_min, c.worst, c.worst_lambda_min
            );
        }
        println!(
            "theory      null_dim {}  lambda_min {:.6}  lambda_max {:.6}  dt_max {:.6}",
            r.theory.null_dim, r.theory.lambda_min, r.theory.lambda_max, r.theory.dt_max
        );
        if t.warmup_ticks > 0 {
            println!(
                "timing      from tick {} (the ticks before are warm-up: --warmup-ticks)",
                t.warmup_ticks
            );
        }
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
    fn percentiles_are_microseconds_and_come_back_from_json() {
        let mut h = Histogram::<u64>::new_with_bounds(1, 3_600_000_000_000, 3).unwrap();
        assert_eq!(Percentiles::of(&h), Percentiles::default());
        for ns in [1_000, 2_000, 3_000, 1_000_000] {
            h.record(ns).unwrap();
        }
        let p = Percentiles::of(&h);
        assert_eq!(p.count, 4);
        assert!((p.p50.unwrap() - 2.0).abs() < 0.01, "{p:?}");
        assert!((p.max.unwrap() - 1000.0).abs() < 1.0, "{p:?}");
        let json = serde_json::to_string(&p).unwrap();
        assert_eq!(serde_json::from_str::<Percentiles>(&json).unwrap(), p);
        let empty: Percentiles =
            serde_json::from_str(r#"{"p50":null,"p99":null,"p999":null,"max":null,"count":0}"#)
                .unwrap();
        assert_eq!(empty, Percentiles::default());
    }

    #[test]
    fn recovery_percentiles_are_nearest_rank_and_skip_non_finite_values() {
        let r = RecoveryStats::of(vec![30.0, f64::NAN, 10.0, 20.0]);
        assert_eq!(r.count, 3);
        assert_eq!(r.p50, Some(20.0));
        assert_eq!(r.p99, Some(30.0));
        assert_eq!(r.max, Some(30.0));
        let none = RecoveryStats::of(Vec::new());
        assert_eq!((none.count, none.p50, none.max), (0, None, None));
    }
}
