//! How a formation is run: the plant's mode and timing, the supervision of the agents and the
//! faults to inject. The formation itself is [`formation::FormationSpec`].

use formation::SpecError;
use formation::spec::positive;
use serde::{Deserialize, Serialize};

use crate::controller::ControllerSpec;
use crate::hosts::{self, HostPlan, HostSpec, TlsSpec};

/// How the plant advances time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Tick `k + 1` starts when every live agent has answered tick `k` (or on timeout).
    #[default]
    Lockstep,
    /// Fixed-rate ticks; each agent's latest fresh command is used.
    Realtime,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Lockstep => "lockstep",
            Mode::Realtime => "realtime",
        }
    }
}

/// When the supervisor restarts an agent that died.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Restart whatever the exit.
    Always,
    /// Restart unless the agent exited with status 0.
    #[default]
    OnFailure,
    /// Never restart.
    Never,
}

/// How a recording's chunks are compressed (`supervisor run --record`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum RecordCompression {
    /// zstd, as Foxglove's and the mcap CLI's own writers compress by default.
    #[default]
    Zstd,
    /// lz4: faster to write and to read, larger than zstd.
    Lz4,
    /// Uncompressed chunks.
    None,
}

impl RecordCompression {
    pub fn name(self) -> &'static str {
        match self {
            RecordCompression::Zstd => "zstd",
            RecordCompression::Lz4 => "lz4",
            RecordCompression::None => "none",
        }
    }
}

/// How a formation is run, as a scenario file writes it (beside the formation's own fields).
///
/// As flags no field is required: a flag that is not given leaves the field as the file (or the
/// default) has it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(deny_unknown_fields, default)]
pub struct RunSpec {
    /// lockstep (wait for every agent each tick) or realtime (fixed rate).
    #[arg(long, required = false, value_enum, help_heading = "Runtime")]
    pub mode: Mode,
    /// Realtime tick rate, Hz.
    #[arg(long, required = false, help_heading = "Runtime")]
    pub rate_hz: f64,
    /// Lockstep: how long the plant waits for an agent's command before holding it still. Also
    /// the supervisor's limit for an agent that is alive but silent.
    #[arg(long, required = false, help_heading = "Runtime")]
    pub agent_timeout_ms: u64,
    /// Realtime: commands older than this count as zero.
    #[arg(long, required = false, help_heading = "Runtime")]
    pub max_command_age_ms: f64,
    /// Largest accepted speed |u_i|; faster commands are rejected.
    #[arg(long, required = false, help_heading = "Runtime")]
    pub max_speed: f64,
    /// Scheduling of the plant: `other` (Linux's default) or `fifo[:PRIO]`, SCHED_FIFO at
    /// priority PRIO (1..=99, default 49) with its memory locked (mlockall). Needs CAP_SYS_NICE
    /// and CAP_IPC_LOCK (root) or the rlimits `ulimit -r` / `ulimit -l`; refused (exit 2)
    /// where not permitted. The kernel's realtime throttling stays as it is.
    #[arg(
        long,
        required = false,
        value_name = "POLICY",
        help_heading = "Runtime"
    )]
    #[serde(skip_serializing_if = "Sched::is_other")]
    pub sched: Sched,
    /// With `sched = fifo`, the agents run under SCHED_FIFO at the same priority too.
    #[arg(
        long,
        required = false,
        action = clap::ArgAction::Set,
        num_args = 0,
        default_missing_value = "true",
        help_heading = "Runtime"
    )]
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub sched_agents: bool,
    /// While the run lasts, ask that no CPU take longer than US microseconds to wake from
    /// idle (a PM QoS request through /dev/cpu_dma_latency, as cyclictest makes one). 0 keeps
    /// idle CPUs polling instead of halting: on a virtual machine a halted CPU wakes hundreds
    /// of microseconds late, and so do the ticks and agents due on it. Polling CPUs draw power
    /// (or their host's time) while idle. Needs root; refused (exit 2) where not permitted. The
    /// request ends with the run, also if the supervisor is killed.
    #[arg(long, value_name = "US", help_heading = "Runtime")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cpu_latency_us: Option<u32>,
    /// The first TICKS ticks are left out of the report's timing figures (cycle time, period
    /// jitter, command latency), as a benchmark leaves out its warm-up: in them every process
    /// touches its memory and its peers' for the first time. They are run, held and counted
    /// like any other tick. Below `steps`.
    #[arg(long, required = false, value_name = "TICKS", help_heading = "Runtime")]
    #[serde(skip_serializing_if = "is_zero")]
    pub warmup_ticks: u64,
    /// How the chunks of a recording (`--record FILE.mcap`) are compressed: `zstd`, `lz4` or
    /// `none`. `supervisor replay`, `supervisor plot` and any MCAP reader read each.
    #[arg(
        long,
        required = false,
        value_enum,
        value_name = "HOW",
        help_heading = "Run"
    )]
    #[serde(skip_serializing_if = "is_zero")]
    pub record_compression: RecordCompression,
    /// Serve the run live over the Foxglove WebSocket protocol at ADDR:PORT [default
    /// 127.0.0.1:8765]: the recording's channels, as they happen, for the Foxglove app (open
    /// a connection to ws://ADDR:PORT). With or without `--record`; a client that cannot keep
    /// up loses messages, never the run's time. An address other than loopback lets anyone who
    /// can reach it watch. `auto`, `always` or `never` instead set the status line on stderr
    /// (`--status-line`).
    #[arg(
        long,
        value_name = "ADDR:PORT",
        num_args = 0..=1,
        default_missing_value = crate::live::DEFAULT_LIVE_ADDRESS,
        // Given twice (`--live never --live ADDR:PORT`), the last one counts.
        overrides_with = "live",
        help_heading = "Run"
    )]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub live: Option<crate::live::Live>,

    /// Which dead agents are restarted.
    #[arg(long, required = false, value_enum, help_heading = "Supervision")]
    pub restart: RestartPolicy,
    /// Restarts allowed per agent.
    #[arg(long, required = false, help_heading = "Supervision")]
    pub max_restarts: u32,
    /// First restart delay (doubles per restart of the same agent).
    #[arg(long, required = false, help_heading = "Supervision")]
    pub restart_backoff_ms: u64,
    /// Cap of the restart delay.
    #[arg(long, required = false, help_heading = "Supervision")]
    pub restart_backoff_max_ms: u64,
    /// An agent not connected this long after its start is replaced. The plant waits for the
    /// first tick until every agent has connected, or until none more has for this long.
    #[arg(long, required = false, help_heading = "Supervision")]
    pub startup_timeout_ms: u64,
    /// Agent processes kept started, connected and idle; an agent that dies is handed to one
    /// (with a new incarnation and token) instead of a process started then, and the pool is
    /// refilled in the background. At most n.
    #[arg(long, required = false, value_name = "K", help_heading = "Supervision")]
    #[serde(skip_serializing_if = "is_zero")]
    pub spares: usize,

    /// SIGKILL agent AGENT (1-based) at tick TICK; repeatable (flags add to the file's list).
    /// Lockstep: the agent is held for `outage_ticks` ticks (`+N`: for N), then the plant waits
    /// for its replacement.
    #[arg(long, value_name = "AGENT@TICK[+N]", help_heading = "Fault injection")]
    pub kill: Vec<String>,
    /// SIGSTOP agent AGENT at tick TICK; repeatable (flags add to the file's list). Lockstep:
    /// the agent is held for `outage_ticks` ticks (`+N`: for N), then replaced.
    #[arg(long, value_name = "AGENT@TICK[+N]", help_heading = "Fault injection")]
    pub hang: Vec<String>,
    /// Lockstep: how many ticks an injected kill or hang holds its agent before the plant
    /// waits for the replacement [default: `restart_backoff_ms` of simulated time,
    /// ceil(restart_backoff_ms / 1000 / dt), at least 1].
    #[arg(long, value_name = "TICKS", help_heading = "Fault injection")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub outage_ticks: Option<u64>,
    /// SIGKILL a random agent every MS milliseconds (lockstep: of simulated time, every
    /// round(MS / 1000 / dt) ticks).
    #[arg(
        long = "chaos-kill-every",
        value_name = "MS",
        help_heading = "Fault injection"
    )]
    pub chaos_kill_every_ms: Option<u64>,
    /// Seed of the chaos victim choice.
    #[arg(
        long,
        required = false,
        value_name = "S",
        help_heading = "Fault injection"
    )]
    pub chaos_seed: u64,
    /// SIGKILL the plant at tick TICK.
    #[arg(long, value_name = "TICK", help_heading = "Fault injection")]
    pub kill_plant: Option<u64>,
    /// Cut host NAME's traffic, both ways, for ticks FROM..TO (inclusive), as a cut cable
    /// would; repeatable (flags add to the file's list).
    #[arg(long, value_name = "NAME@FROM..TO", help_heading = "Fault injection")]
    pub partition: Vec<String>,
    /// SIGKILL host NAME's `supervisor join` and its agents at tick TICK (a `join` started
    /// again brings them back); repeatable (flags add to the file's list).
    #[arg(long, value_name = "NAME@TICK", help_heading = "Fault injection")]
    pub kill_host: Vec<String>,

    /// Run agents AGENTS (1-based: `4-6`, `2,5,7`) on the remote host NAME, which joins with
    /// `supervisor join --connect ADDR --host NAME`; repeatable (flags add to the file's
    /// `[[hosts]]` tables, each with `name` and `agents`).
    #[arg(long = "remote", value_name = "NAME:AGENTS", help_heading = "Hosts")]
    pub hosts: Vec<HostSpec>,
    /// Before its agents start, wait for one more `join` of host NAME as a standby, which
    /// takes over when the first is gone (a `--kill-host` then finds its successor waiting);
    /// repeatable (flags add to the file's list).
    #[arg(long, value_name = "NAME", help_heading = "Hosts")]
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub standby: Vec<String>,
    /// A remote host that has not joined `startup_timeout_ms` after the start does not end
    /// the run: its agents are held (`u = 0`) until it joins, and the run goes on without
    /// waiting for them.
    #[arg(
        long,
        required = false,
        action = clap::ArgAction::Set,
        num_args = 0,
        default_missing_value = "true",
        help_heading = "Hosts"
    )]
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub allow_missing_hosts: bool,
    /// Where the plant's host waits for the remote hosts: `tcp/ADDR:PORT`, or `tls/ADDR:PORT`
    /// with `[tls]` (mutual TLS: every host proves its name with a certificate of the CA)
    /// [default with remote hosts: tcp/127.0.0.1:7447, loopback only].
    #[arg(long, value_name = "tcp/ADDR:PORT", help_heading = "Hosts")]
    pub listen: Option<String>,
    /// The plant's host's certificates for a `tls/` listen address (`[tls]`: `ca`, `cert`,
    /// `key`).
    #[command(flatten)]
    #[serde(skip_serializing_if = "TlsSpec::is_default")]
    pub tls: TlsSpec,

    /// The agents' controller (`[controller]`: `path`, `python`, `params`); absent: the
    /// built-in law of `law`.
    #[command(flatten)]
    #[serde(skip_serializing_if = "ControllerSpec::is_default")]
    pub controller: ControllerSpec,
}

impl Default for RunSpec {
    fn default() -> Self {
        Self {
            mode: Mode::Lockstep,
            rate_hz: 1000.0,
            agent_timeout_ms: 1000,
            max_command_age_ms: 50.0,
            max_speed: 1e6,
            sched: Sched::Other,
            sched_agents: false,
            cpu_latency_us: None,
            warmup_ticks: 0,
            record_compression: RecordCompression::Zstd,
            live: None,
            restart: RestartPolicy::OnFailure,
            max_restarts: 10,
            restart_backoff_ms: 20,
            restart_backoff_max_ms: 2000,
            startup_timeout_ms: 5000,
            spares: 0,
            kill: Vec::new(),
            hang: Vec::new(),
            outage_ticks: None,
            chaos_kill_every_ms: None,
            chaos_seed: 1,
            kill_plant: None,
            partition: Vec::new(),
            kill_host: Vec::new(),
            hosts: Vec::new(),
            standby: Vec::new(),
            allow_missing_hosts: false,
            listen: None,
            tls: TlsSpec::default(),
            controller: ControllerSpec::default(),
        }
    }
}

/// Left out of a written scenario when 0, so that a scenario without spares reads as it did
/// before the key existed (a build from then refuses keys it does not know).
fn is_zero<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}

/// A fault scheduled for a given tick: `AGENT@TICK` with a 1-based agent, or `AGENT@TICK+N`
/// with its own outage of `N` ticks (lockstep).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct TickFault {
    /// 0-based agent.
    pub agent: usize,
    pub tick: u64,
    /// The `+N` of the fault: ticks its agent is held in lockstep (`None`: `outage_ticks`).
    pub outage: Option<u64>,
}

impl TickFault {
    /// Parses `AGENT@TICK` or `AGENT@TICK+N` (1-based agent, `N >= 1`) for a swarm of `n`.
    pub fn parse(text: &str, n: usize) -> Result<Self, String> {
        let (a, t) = text
            .split_once('@')
            .ok_or_else(|| format!("`{text}` is not AGENT@TICK or AGENT@TICK+N"))?;
        let (t, outage) = match t.split_once('+') {
            Some((t, o)) => {
                let ticks: u64 =
                    o.trim().parse().ok().filter(|&v| v >= 1).ok_or_else(|| {
                        format!("`{o}` in `{text}` is not an outage of >= 1 ticks")
                    })?;
                (t, Some(ticks))
            }
            None => (t, None),
        };
        let agent: usize = a
            .trim()
            .parse()
            .map_err(|_| format!("`{a}` in `{text}` is not an agent number"))?;
        let tick: u64 = t
            .trim()
            .parse()
            .map_err(|_| format!("`{t}` in `{text}` is not a tick"))?;
        if agent == 0 || agent > n {
            return Err(format!("agent {agent} in `{text}` is outside 1..={n}"));
        }
        Ok(Self {
            agent: agent - 1,
            tick,
            outage,
        })
    }
}

/// The faults of a validated run, per kind.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TickFaults {
    pub kills: Vec<TickFault>,
    pub hangs: Vec<TickFault>,
    /// The remote hosts, and the faults of their network.
    pub hosts: HostPlan,
}

/// `ms` milliseconds of simulated time in ticks of `dt` seconds, rounded up, at least 1. The
/// tolerance keeps a quotient that is whole on paper (20 ms at dt = 0.02) from becoming one
/// tick more through the rounding of `dt`.
fn ticks_ceil(ms: u64, dt: f64) -> u64 {
    let ticks = ms as f64 / 1000.0 / dt;
    ((ticks - 1e-9).ceil() as u64).max(1)
}

impl RunSpec {
    /// Lockstep: the ticks an injected kill or hang holds its agent when the fault gives no
    /// `+N`: `outage_ticks`, or `restart_backoff_ms` of simulated time.
    pub fn outage_ticks_or_default(&self, dt: f64) -> u64 {
        self.outage_ticks
            .unwrap_or_else(|| ticks_ceil(self.restart_backoff_ms, dt))
    }

    /// Lockstep: the chaos monkey's interval in ticks, `chaos_kill_every_ms` of simulated
    /// time rounded to the nearest tick, at least 1.
    pub fn chaos_every_ticks(&self, dt: f64) -> Option<u64> {
        self.chaos_kill_every_ms
            .map(|ms| ((ms as f64 / 1000.0 / dt).round() as u64).max(1))
    }

    /// Validates every field for a swarm of `n` agents; returns the parsed fault lists.
    pub fn validate(&self, n: usize) -> Result<TickFaults, SpecError> {
        positive("rate_hz", self.rate_hz)?;
        positive("max_command_age_ms", self.max_command_age_ms)?;
        positive("max_speed", self.max_speed)?;
        let at_least_one = |field: &'static str, v: u64| {
            if v == 0 {
                Err(SpecError::invalid(field, "must be at least 1"))
            } else {
                Ok(())
            }
        };
        at_least_one("agent_timeout_ms", self.agent_timeout_ms)?;
        at_least_one("startup_timeout_ms", self.startup_timeout_ms)?;
        if self.restart_backoff_max_ms < self.restart_backoff_ms {
            return Err(SpecError::invalid(
                "restart_backoff_max_ms",
                format!(
                    "must be >= restart_backoff_ms ({})",
                    self.restart_backoff_ms
                ),
            ));
        }
        if self.sched_agents && self.sched.is_other() {
            return Err(SpecError::invalid(
                "sched_agents",
                "needs `sched = \"fifo\"` (the agents take the plant's priority)",
            ));
        }
        if self.spares > n {
            return Err(SpecError::invalid(
                "spares",
                format!("must be at most n ({n}), got {}", self.spares),
            ));
        }
        if let Some(every) = self.chaos_kill_every_ms {
            at_least_one("chaos_kill_every_ms", every)?;
        }
        if let Some(ticks) = self.outage_ticks {
            at_least_one("outage_ticks", ticks)?;
        }
        let parse = |field: &'static str, list: &[String]| {
            list.iter()
                .map(|s| TickFault::parse(s, n).map_err(|e| SpecError::invalid(field, e)))
                .collect::<Result<Vec<_>, _>>()
        };
        let hosts = hosts::plan(
            n,
            &self.hosts,
            self.listen.as_deref(),
            &self.tls,
            &self.partition,
            &self.kill_host,
            &self.standby,
        )
        .map_err(|(field, why)| SpecError::invalid(field, why))?;
        Ok(TickFaults {
            kills: parse("kill", &self.kill)?,
            hangs: parse("hang", &self.hang)?,
            hosts,
        })
    }
}

/// How the plant (and with `sched_agents` the agents) are scheduled: `other` (Linux's
/// default, SCHED_OTHER) or `fifo[:PRIO]` (SCHED_FIFO at priority PRIO in 1..=99, default
/// [`Sched::DEFAULT_FIFO_PRIORITY`], with memory locked).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Sched {
    #[default]
    Other,
    Fifo(u8),
}

impl Sched {
    /// The priority of a plain `fifo`: mid-range, below the kernel's own realtime threads
    /// (interrupt threads run at 50 on PREEMPT_RT kernels, watchdogs at 99).
    pub const DEFAULT_FIFO_PRIORITY: u8 = 49;

    pub fn is_other(&self) -> bool {
        *self == Sched::Other
    }

    /// The SCHED_FIFO priority, if any.
    pub fn fifo_priority(&self) -> Option<u8> {
        match *self {
            Sched::Other => None,
            Sched::Fifo(p) => Some(p),
        }
    }
}

impl std::fmt::Display for Sched {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Sched::Other => f.write_str("other"),
            Sched::Fifo(p) => write!(f, "fifo:{p}"),
        }
    }
}

impl std::str::FromStr for Sched {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let bad = || format!("`{text}` is not `other`, `fifo` or `fifo:PRIO` with PRIO in 1..=99");
        match text.trim().split_once(':') {
            None if text.trim() == "other" => Ok(Sched::Other),
            None if text.trim() == "fifo" => Ok(Sched::Fifo(Self::DEFAULT_FIFO_PRIORITY)),
            Some(("fifo", prio)) => match prio.trim().parse::<u8>() {
                Ok(p) if (1..=99).contains(&p) => Ok(Sched::Fifo(p)),
                _ => Err(bad()),
            },
            _ => Err(bad()),
        }
    }
}

impl TryFrom<String> for Sched {
    type Error = String;

    fn try_from(text: String) -> Result<Self, Self::Error> {
        text.parse()
    }
}

impl From<Sched> for String {
    fn from(s: Sched) -> Self {
        s.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tick_fault_may_give_its_own_outage() {
        let f = TickFault::parse("2@300+50", 4).unwrap();
        assert_eq!((f.agent, f.tick, f.outage), (1, 300, Some(50)));
        assert_eq!(TickFault::parse("2@300", 4).unwrap().outage, None);
        for bad in ["2@300+0", "2@300+", "2@300+x", "2@+5", "5@1", "2-300"] {
            assert!(TickFault::parse(bad, 4).is_err(), "{bad}");
        }
    }

    #[test]
    fn outages_and_chaos_are_counted_in_ticks_of_simulated_time() {
        let mut run = RunSpec::default();
        // 20 ms at dt = 0.05 s: less than a tick, so one.
        assert_eq!(run.outage_ticks_or_default(0.05), 1);
        run.restart_backoff_ms = 100;
        assert_eq!(run.outage_ticks_or_default(0.02), 5);
        assert_eq!(run.outage_ticks_or_default(0.03), 4);
        run.outage_ticks = Some(7);
        assert_eq!(run.outage_ticks_or_default(0.02), 7);
        run.chaos_kill_every_ms = Some(50_000);
        assert_eq!(run.chaos_every_ticks(0.05), Some(1000));
        run.chaos_kill_every_ms = Some(1);
        assert_eq!(run.chaos_every_ticks(0.05), Some(1));
    }
}
