//! The report of a run, made of what the supervision loop collected: the last state seen, the
//! telemetry statistics, the fault log and what became of each agent.

use crate::report::{
    AgentReport, FaultReport, HostReport, MemoryReport, Percentiles, RecoveryStats, Report,
    SymmetryReport, TheoryReport, TimingReport,
};
use formation::{Vector2, analysis};
use hdrhistogram::CreationError;
use recording::trajlog::LogMeter;
use scenario::{Mode, Setup};
use wire::payload::RejectCause;

use super::events::FaultLog;
use crate::run_report::TimingStats;

/// What became of one agent.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AgentFacts {
    /// Its newest process (0 if none was started).
    pub pid: u32,
    pub restarts: u32,
    /// The remote host that runs it; `None`: the plant's host.
    pub host: Option<String>,
}

/// Everything the report is made of.
#[derive(Debug)]
pub struct Facts<'a> {
    pub setup: &'a Setup,
    pub mode: Mode,
    pub namespace: &'a str,
    /// The tick and time of the last state seen.
    pub tick: u64,
    pub t: f64,
    /// Its positions.
    pub positions: Vec<Vector2<f64>>,
    /// The run was stopped (Ctrl-C, SIGTERM) before its last tick.
    pub stopped: bool,
    pub stats: &'a TimingStats,
    pub agents: Vec<AgentFacts>,
    pub faults: &'a FaultLog,
    pub plant_restarts: u32,
    /// The start of the plant, and of the last of the first agents ([`wire::clock`] ns).
    pub first_spawn_ns: Option<u64>,
    pub agents_spawned_ns: Option<u64>,
    pub memory: MemoryReport,
    /// `spares`, and the spares started and used.
    pub spares: usize,
    pub spares_started: u64,
    pub spares_used: u64,
    pub hosts: Vec<HostReport>,
    pub unknown_hosts: Vec<String>,
    pub refused_hosts: Vec<crate::report::RefusedHost>,
}

impl Facts<'_> {
    pub fn report(&self) -> Result<Report, CreationError> {
        let setup = self.setup;
        let f = &setup.formation;
        let stats = self.stats;
        let mut meter = LogMeter::new(f);
        let (sym_final, reference) = meter.measure(self.t, &self.positions);
        let (sym_initial, _) = meter.measure(0.0, &setup.initial);
        let cnv_reduction = if sym_initial.cnv_full > 0.0 {
            sym_final.cnv_full / sym_initial.cnv_full
        } else {
            0.0
        };
        let steady_state = analysis::steady_state(f, &setup.initial)
            .map(|(p, _)| p.iter().map(|v| [v.x, v.y]).collect());
        let last = stats.last.unwrap_or_default();
        let wall_s = match stats.first_published_ns {
            Some(first) if last.published_ns > first => (last.published_ns - first) as f64 / 1e9,
            _ => 0.0,
        };
        let agents = self
            .agents
            .iter()
            .enumerate()
            .map(|(i, a)| {
                let held = stats.held.get(i).cloned().unwrap_or_default();
                AgentReport {
                    id: i + 1,
                    host: a
                        .host
                        .clone()
                        .unwrap_or_else(|| AgentReport::LOCAL.to_string()),
                    pid: a.pid,
                    restarts: a.restarts,
                    commands: stats.commands.get(i).copied().unwrap_or(0),
                    held_ticks: held.iter().map(|r| r[1] - r[0] + 1).sum(),
                    held,
                    controller_us: stats
                        .controller
                        .get(i)
                        .map(Percentiles::of)
                        .unwrap_or_default(),
                }
            })
            .collect();
        let events = self.faults.events();
        let recovery_of = |spare: Option<bool>| {
            RecoveryStats::of(
                events
                    .iter()
                    .filter(|e| e.agent.is_some() && spare.is_none_or(|s| e.spare == s))
                    .filter_map(|e| e.recovery_ms)
                    .collect(),
            )
        };
        let ms_since_first_spawn = |ns: Option<u64>| match (self.first_spawn_ns, ns) {
            (Some(first), Some(ns)) => Some(ns.saturating_sub(first) as f64 / 1e6),
            _ => None,
        };
        Ok(Report {
            n: f.n(),
            law: f.law().name().to_string(),
            controller: controller::ControllerKind::of(
                setup.scenario.run.controller.path(),
                f.law(),
            )
            .to_string(),
            neighbours: setup.scenario.formation.neighbours.name().to_string(),
            mode: self.mode.name().to_string(),
            ticks: self.tick,
            t: self.t,
            stopped: self.stopped,
            namespace: self.namespace.to_string(),
            final_positions: self.positions.iter().map(|v| [v.x, v.y]).collect(),
            steady_state,
            reference,
            maneuver_feedforward: (f.law() == formation::Law::Maneuver)
                .then(|| f.maneuver_feedforward().name().to_string()),
            leader: f.law().is_anchored().then_some(f.leader() + 1),
            leader_choice: setup.leader_choice,
            symmetry: SymmetryReport {
                edge_max: sym_final.edge_max,
                self_max: sym_final.self_max,
                cnv_full: sym_final.cnv_full,
                cnv_reduction,
            },
            theory: TheoryReport {
                null_dim: setup.spectrum().null_dim,
                lambda_min: setup.spectrum().lambda_min,
                lambda_max: setup.spectrum().lambda_max,
                dt_max: setup.spectrum().dt_max(),
            },
            timing: TimingReport {
                cycle_us: Percentiles::of(&stats.cycle),
                period_jitter_us: Percentiles::of(&stats.jitter()?),
                command_latency_us: Percentiles::of(&stats.latency),
                degraded_ticks: stats.degraded_ticks,
                deadline_misses: stats.deadline_misses,
                stale_commands: stats.stale,
                wall_s,
                ticks_per_s: if wall_s > 0.0 {
                    stats.records as f64 / wall_s
                } else {
                    0.0
                },
                telemetry_lost: stats.lost,
                warmup_ticks: setup.scenario.run.warmup_ticks,
                startup_ms: ms_since_first_spawn(stats.first_published_ns),
                spawn_ms: ms_since_first_spawn(self.agents_spawned_ns),
            },
            memory: self.memory,
            agents,
            hosts: self.hosts.clone(),
            unknown_hosts: self.unknown_hosts.clone(),
            refused_hosts: self.refused_hosts.clone(),
            faults: FaultReport {
                killed: self.faults.killed,
                restarted: self.faults.restarted,
                rejected_commands: stats.rejected.iter().sum(),
                rejected_by_cause: RejectCause::ALL
                    .iter()
                    .map(|&c| (c.name(), stats.rejected[c as usize]))
                    .collect(),
                plant_restarts: u64::from(self.plant_restarts),
                hung_injected: self.faults.hung_injected,
                chaos_skipped: self.faults.chaos_skipped,
                recovery_ms: recovery_of(None),
                spares: self.spares,
                spares_used: self.spares_used,
                spares_started: self.spares_started,
                recovery_ms_spare: recovery_of(Some(true)),
                recovery_ms_fresh: recovery_of(Some(false)),
                events: events.to_vec(),
            },
            live: None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::supervise::events::Fault;
    use scenario::Scenario;
    use wire::{AgentTelemetry, TelemetryHeader};

    /// Three agents, four ticks published 1 ms apart (each 20 us long): agent 2 held in
    /// ticks 1 and 2, one wrong token.
    fn stats() -> TimingStats {
        let mut s = TimingStats::new(3, None).unwrap();
        for k in 0..4u64 {
            let mut h = TelemetryHeader {
                tick: k,
                published_ns: 5_000_000 + k * 1_000_000,
                cycle_ns: 20_000,
                period_ns: 20_000,
                flags: if k == 1 || k == 2 {
                    TelemetryHeader::DEGRADED
                } else {
                    0
                },
                ..TelemetryHeader::default()
            };
            h.rejected_by_cause[RejectCause::WrongToken as usize] = 1;
            let agents: Vec<AgentTelemetry> = (0..3)
                .map(|i| AgentTelemetry {
                    latency_ns: 10_000,
                    commands_total: k as u32 + 1,
                    status: if i == 1 && (k == 1 || k == 2) {
                        AgentTelemetry::HELD_DOWN
                    } else {
                        AgentTelemetry::USED
                    },
                    incarnation: 0,
                    controller_ns: 2_000,
                })
                .collect();
            s.record(&h, &agents);
        }
        s.flush();
        s
    }

    #[test]
    fn the_report_says_what_was_collected() {
        let mut scenario = Scenario::default();
        scenario.formation.n = 3;
        let setup = scenario.build().unwrap();
        let stats = stats();
        let mut faults = FaultLog::default();
        faults.killed = 1;
        faults.restarted = 1;
        let fault = Fault {
            cause: "killed",
            injected: true,
            at_ns: 0,
            at_tick: 1,
        };
        let e = faults.lost(0.1, Some(1), fault, 11, "signal: 9 (SIGKILL)".into(), true);
        faults.replaced_by_spare(e, 31);
        faults.recovered(e, 3, 4_000_000);
        let plant = faults.lost(0.2, None, fault, 10, "signal: 9 (SIGKILL)".into(), true);
        faults.recovered(plant, 3, 9_000_000);
        let facts = Facts {
            setup: &setup,
            mode: Mode::Lockstep,
            namespace: "run7",
            tick: 4,
            t: 4.0 * setup.scenario.formation.dt,
            positions: setup.initial.clone(),
            stopped: false,
            stats: &stats,
            agents: vec![
                AgentFacts {
                    pid: 21,
                    restarts: 0,
                    host: None,
                },
                AgentFacts {
                    pid: 22,
                    restarts: 1,
                    host: None,
                },
                AgentFacts {
                    pid: 23,
                    restarts: 0,
                    host: Some("far".into()),
                },
            ],
            faults: &faults,
            plant_restarts: 0,
            first_spawn_ns: Some(0),
            agents_spawned_ns: Some(500_000),
            memory: MemoryReport {
                agent_pss_kib: Some(600),
                ..MemoryReport::default()
            },
            spares: 2,
            spares_started: 3,
            spares_used: 1,
            hosts: Vec::new(),
            unknown_hosts: Vec::new(),
            refused_hosts: Vec::new(),
        };
        let r = facts.report().unwrap();
        let hosts: Vec<&str> = r.agents.iter().map(|a| a.host.as_str()).collect();
        assert_eq!(hosts, ["local", "local", "far"]);
        assert_eq!((r.n, r.mode.as_str(), r.ticks), (3, "lockstep", 4));
        assert_eq!((r.namespace.as_str(), r.stopped), ("run7", false));
        assert_eq!(r.final_positions.len(), 3);
        assert_eq!(
            r.symmetry.cnv_reduction, 1.0,
            "the final state is the initial one"
        );
        let held: Vec<_> = r
            .agents
            .iter()
            .map(|a| (a.held.clone(), a.held_ticks))
            .collect();
        assert_eq!(held, [(vec![], 0), (vec![[1, 2]], 2), (vec![], 0)]);
        assert_eq!(r.agents[1].pid, 22);
        assert_eq!(r.agents[1].restarts, 1);
        assert_eq!(r.agents[0].commands, 4);
        let t = &r.timing;
        assert_eq!((t.degraded_ticks, t.telemetry_lost), (2, 0));
        assert_eq!(t.cycle_us.count, 4);
        assert_eq!(t.command_latency_us.count, 12);
        assert_eq!(
            t.period_jitter_us.max,
            Some(0.001),
            "every period is the mean"
        );
        assert!((t.wall_s - 0.003).abs() < 1e-12);
        assert!((t.ticks_per_s - 4.0 / 0.003).abs() < 1e-6);
        let f = &r.faults;
        assert_eq!((f.killed, f.restarted, f.rejected_commands), (1, 1, 1));
        assert_eq!(f.rejected_by_cause["wrong_token"], 1);
        assert_eq!(f.rejected_by_cause.len(), RejectCause::COUNT);
        // Recovery times are the agents' only.
        assert_eq!((f.recovery_ms.count, f.recovery_ms.max), (1, Some(4.0)));
        assert_eq!(f.recovery_ms_spare.count, 1);
        assert_eq!(f.recovery_ms_fresh.count, 0);
        assert_eq!((f.spares, f.spares_started, f.spares_used), (2, 3, 1));
        assert!(f.events[0].spare);
        assert_eq!(t.spawn_ms, Some(0.5));
        let first = stats.first_published_ns.unwrap() as f64 / 1e6;
        assert_eq!(t.startup_ms, Some(first));
        assert_eq!(r.memory.agent_pss_kib, Some(600));
        assert_eq!(f.events.len(), 2);
    }
}
