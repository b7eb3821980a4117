//! The one protocol every transport runs, and the plant-side driver shared by the in-bench ones.
//!
//! Lockstep, per tick `k` (time `t = k dt`): the plant makes the positions of all `n` agents
//! visible to every agent and wakes them; agent `i` reads its own and its tree neighbours'
//! positions, evaluates its local law ([`formation::AgentLaw::command`]) and answers with its
//! command stamped `k`; once all `n` commands are in, the plant integrates `p_i += dt u_i` and
//! starts tick `k + 1`. The cycle time of a tick is the time from "state sent" to "last command
//! in"; every tick after the warm-up is recorded.
//!
//! A [`Transport`] runs the whole protocol (the runtime's real binaries implement it that way);
//! the transports built into the bench implement the smaller [`Link`] (one exchange) and share
//! [`drive`], so that their measurement is the same code.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use formation::spec::random_positions;
use formation::{Formation, FormationSpec, Law, Orientation, Polygon, Vector2};
use hdrhistogram::Histogram;
use thiserror::Error;
use wire::{Schedule, Wait};

/// Seed of the initial positions of every run (the scenario default).
pub const SEED: u64 = 1;
/// Time step of every run (the scenario default).
pub const DT: f64 = 0.05;

/// What one run does; the same for every transport.
#[derive(Debug, Clone)]
pub struct Spec {
    /// Number of agents.
    pub n: usize,
    /// Ticks recorded after the warm-up.
    pub ticks: u64,
    /// Ticks run before recording starts.
    pub warmup: u64,
    /// Poll phase of poll-then-block waiting (the `floor` transport), microseconds.
    pub poll_us: u64,
    /// Poll phase passed to the runtime's processes (`--poll-us`); `None` keeps their default.
    pub runtime_poll_us: Option<u64>,
    /// Executable with the bench's hidden agent subcommands (normally the bench itself).
    pub agent_exe: PathBuf,
    /// The runtime measured (transport `iceoryx2`): normally the one inside the bench.
    pub runtime: crate::runtime::Runtime,
    /// Another build of the runtime (transport `iceoryx2-before`), if any.
    pub before: Option<crate::runtime::Runtime>,
    /// `--pin`: the CPUs over which every process of a run is pinned (see [`crate::pin`]);
    /// `None`: the scheduler places them.
    pub pin: Option<Vec<usize>>,
    /// A tick that takes longer than this fails the run (a dead or stuck agent).
    pub tick_timeout: Duration,
    /// Lockstep, or ticks on a fixed schedule.
    pub mode: Mode,
}

impl Spec {
    /// Warm-up plus recorded ticks.
    pub fn total_ticks(&self) -> u64 {
        self.warmup + self.ticks
    }
}

/// How ticks are paced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mode {
    /// Tick `k + 1` starts when all commands of tick `k` are in.
    Lockstep,
    /// Ticks start on a fixed schedule; each agent's latest command is used.
    Realtime { rate_hz: f64 },
}

/// Percentiles of a distribution, nanoseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

/// A link's own round trip, nanoseconds (the Zenoh bridge's, measured in the run).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RoundTrip {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

impl RoundTrip {
    /// Adds another round: the worst of each figure.
    pub fn merge(&mut self, other: &RoundTrip) {
        self.p50 = self.p50.max(other.p50);
        self.p99 = self.p99.max(other.p99);
        self.max = self.max.max(other.max);
    }
}

/// A distribution: samples recorded here, or percentiles reported by the program measured.
#[derive(Debug, Clone)]
pub enum Figures {
    Samples(Histogram<u64>),
    Reported(Percentiles),
}

impl Figures {
    pub fn empty() -> Self {
        Self::Samples(ns_histogram())
    }

    /// The percentiles, nanoseconds; `None` without samples.
    pub fn percentiles(&self) -> Option<Percentiles> {
        match self {
            Self::Samples(h) if h.is_empty() => None,
            Self::Samples(h) => Some(Percentiles {
                p50: h.value_at_quantile(0.5) as f64,
                p99: h.value_at_quantile(0.99) as f64,
                p999: h.value_at_quantile(0.999) as f64,
                max: h.max() as f64,
            }),
            Self::Reported(p) => Some(*p),
        }
    }

    /// Adds another round: samples are merged; reported percentiles keep the worst round.
    pub fn merge(&mut self, other: &Figures) {
        match (&mut *self, other) {
            (Self::Samples(a), Self::Samples(b)) => {
                a.add(b).ok();
            }
            (Self::Reported(a), Self::Reported(b)) => {
                a.p50 = a.p50.max(b.p50);
                a.p99 = a.p99.max(b.p99);
                a.p999 = a.p999.max(b.p999);
                a.max = a.max.max(b.max);
            }
            (Self::Samples(h), Self::Reported(_)) if h.is_empty() => *self = other.clone(),
            _ => {}
        }
    }
}

/// Realtime figures of one run.
#[derive(Debug, Clone)]
pub struct RealtimeStats {
    /// `|tick period - nominal period|` between consecutive tick starts, ns.
    pub period_jitter: Figures,
    /// State published -> one agent's command in, over all agents and ticks, ns.
    pub command_latency: Figures,
    /// Age of each applied command: time of use minus the publication of the state it answers,
    /// ns; `None` if not measured.
    pub command_age: Option<Figures>,
    /// Ticks whose commands were not all in before the next tick was due.
    pub deadline_misses: u64,
}

/// What one run measured.
#[derive(Debug, Clone)]
pub struct Run {
    /// Cycle time of each recorded tick, ns (lockstep; in realtime the ticks whose commands all
    /// came in before the next tick).
    pub cycle: Histogram<u64>,
    /// Recorded ticks.
    pub ticks: u64,
    /// Wall time of the recorded ticks.
    pub wall: Duration,
    /// Commands the plant received over the whole run (warm-up included).
    pub answers: u64,
    /// Positions after the last tick, if the transport carries the control law.
    pub final_positions: Option<Vec<Vector2<f64>>>,
    /// CPU time of all processes of the run during the recorded ticks, when known.
    pub cpu: Option<Duration>,
    /// Realtime figures (realtime mode only).
    pub realtime: Option<RealtimeStats>,
    /// The round trip of the link between hosts, if the run has one (`remote`).
    pub link_rtt: Option<RoundTrip>,
}

/// Why a run failed.
#[derive(Debug, Error)]
pub enum RunError {
    #[error("{transport}: {what}: {source}")]
    Io {
        transport: &'static str,
        what: String,
        source: std::io::Error,
    },
    #[error("{transport}: tick {tick}: only {got} of {n} commands within {timeout:?}")]
    TickTimeout {
        transport: &'static str,
        tick: u64,
        got: usize,
        n: usize,
        timeout: Duration,
    },
    #[error("{transport}: {cause}")]
    Failed {
        transport: &'static str,
        cause: anyhow::Error,
    },
    #[error("{transport} is not available: {reason}")]
    Unavailable {
        transport: &'static str,
        reason: String,
    },
}

impl RunError {
    pub fn io(transport: &'static str, what: impl Into<String>, source: std::io::Error) -> Self {
        Self::Io {
            transport,
            what: what.into(),
            source,
        }
    }
    pub fn failed(transport: &'static str, source: impl Into<anyhow::Error>) -> Self {
        Self::Failed {
            transport,
            cause: source.into(),
        }
    }
}

/// A way of running the lockstep protocol between one plant and `n` agents.
pub trait Transport {
    /// The name used on the command line and in reports.
    fn name(&self) -> &'static str;
    /// True if the agents evaluate the control law (then [`Run::final_positions`] is set).
    fn carries_law(&self) -> bool;
    /// True if a run reports the final positions (the runtime checks its own in its end-to-end
    /// tests and does not report them here).
    fn reports_positions(&self) -> bool {
        self.carries_law()
    }
    /// True if the transport implements [`Mode::Realtime`].
    fn supports_realtime(&self) -> bool {
        true
    }
    /// True if the transport implements [`Mode::Lockstep`].
    fn supports_lockstep(&self) -> bool {
        true
    }
    /// Why this transport cannot run `spec` here, if it cannot.
    fn unavailable(&self, _spec: &Spec) -> Option<String> {
        None
    }
    /// Starts the agents, runs `spec.total_ticks()` ticks, stops and reaps every process.
    fn run(&self, spec: &Spec) -> Result<Run, RunError>;
}

/// The plant's side of one exchange, for transports built on [`drive`].
pub trait Link {
    /// Makes the state of tick `k` (time `t`, positions `p`) visible to every agent and wakes
    /// them.
    fn publish(&mut self, k: u64, t: f64, p: &[Vector2<f64>]) -> Result<(), RunError>;

    /// Takes in commands until every agent has answered tick `k` or `deadline` passes.
    ///
    /// Commands land in `commands[agent]` with the tick they answer (answers to older ticks are
    /// kept if nothing newer is there: realtime mode uses each agent's latest command). Returns
    /// how many agents have answered tick `k`.
    fn collect(
        &mut self,
        k: u64,
        commands: &mut [Command],
        deadline: Instant,
    ) -> Result<usize, RunError>;

    /// Commands received so far over the whole run.
    fn answers(&self) -> u64;

    /// Pids of the agent processes (none for agents that are threads of this process).
    fn pids(&self) -> Vec<u32>;

    /// Tells every agent to stop and reaps them.
    fn finish(self: Box<Self>) -> Result<(), RunError>;

    /// How long before a realtime tick the plant spins ([`Schedule::spin`]): the runtime's
    /// plant's.
    fn schedule_spin(&self) -> Duration {
        Schedule::SPIN
    }
}

/// One agent's latest command as the plant holds it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// The tick it answers; `None` before the agent's first answer.
    pub tick: Option<u64>,
    pub u: Vector2<f64>,
    /// When it came in (realtime mode only; lockstep does not read the clock per command).
    pub arrived: Option<Instant>,
}

impl Default for Command {
    fn default() -> Self {
        Self {
            tick: None,
            u: Vector2::zeros(),
            arrived: None,
        }
    }
}

impl Command {
    /// Stores `u` answering tick `k` unless a newer answer is already there; `stamp` records
    /// the arrival time. True when it is the first answer to `current`, the tick collected.
    pub fn offer(&mut self, k: u64, u: Vector2<f64>, stamp: bool, current: u64) -> bool {
        let first = self.tick != Some(current) && k == current;
        if self.tick.is_none_or(|held| held <= k) {
            self.tick = Some(k);
            self.u = u;
            self.arrived = stamp.then(Instant::now);
        }
        first
    }
}

/// The formation every run drives: the scenario defaults (augmented law, leader 1, tree
/// without edge `[n, 1]`, seed-1 random positions) for `n` agents, and its initial positions.
///
/// Built the same way in the plant and in every agent process. `n = 2` (below the scenario's
/// range) is built directly from the same parts.
pub fn workload(n: usize) -> Result<(Formation, Vec<Vector2<f64>>), anyhow::Error> {
    if n >= 3 {
        let setup = FormationSpec {
            n,
            ..FormationSpec::default()
        }
        .build()?;
        Ok((setup.formation, setup.initial))
    } else if n == 2 {
        let sc = FormationSpec::default();
        let tree = formation::tree::InteractionTree::without_edge(2, 2, 1)?;
        let polygon = Polygon {
            n,
            phi0: sc.phi0,
            orientation: Orientation::Ccw,
        };
        let formation = Formation::new(polygon, Law::Augmented, 0, tree);
        Ok((formation, random_positions(n, sc.seed, sc.spread)))
    } else {
        anyhow::bail!("a formation needs at least 2 agents, got {n}")
    }
}

/// A histogram of nanoseconds from 1 ns to 1 minute, 3 significant digits.
pub fn ns_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3)
        .expect("constant bounds: low >= 1, high >= 2 low, 3 significant digits")
}

/// Records `d` into `h`, saturating at the histogram's highest trackable value.
pub fn record(h: &mut Histogram<u64>, d: Duration) {
    let ns = u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
    h.saturating_record(ns.max(1));
}

/// CPU time the scheduler has given this process and the processes `pids` (all their threads,
/// see [`platform::proc::cpu_time`]); processes that are gone count 0.
pub fn cpu_time(pids: &[u32]) -> Duration {
    std::iter::once(std::process::id())
        .chain(pids.iter().copied())
        .map(platform::proc::cpu_time)
        .sum()
}

/// Runs `spec` over `link`: the plant loop of every in-bench transport.
///
/// `carries_law` says whether the agents send real commands (then positions are integrated and
/// returned); `name` labels errors.
pub fn drive(
    name: &'static str,
    mut link: Box<dyn Link>,
    spec: &Spec,
    carries_law: bool,
) -> Result<Run, RunError> {
    let (_, mut p) = workload(spec.n).map_err(|e| RunError::failed(name, e))?;
    let mut commands = vec![Command::default(); spec.n];
    let outcome = match spec.mode {
        Mode::Lockstep => lockstep(
            name,
            link.as_mut(),
            spec,
            &mut p,
            &mut commands,
            carries_law,
        ),
        Mode::Realtime { rate_hz } => realtime(
            name,
            link.as_mut(),
            spec,
            rate_hz,
            &mut p,
            &mut commands,
            carries_law,
        ),
    };
    let answers = link.answers();
    let finished = link.finish();
    let measured = outcome?;
    finished?;
    Ok(Run {
        cycle: measured.cycle,
        ticks: spec.ticks,
        wall: measured.wall,
        answers,
        final_positions: carries_law.then_some(p),
        cpu: Some(measured.cpu),
        realtime: measured.realtime,
        link_rtt: None,
    })
}

struct Measured {
    cycle: Histogram<u64>,
    wall: Duration,
    cpu: Duration,
    realtime: Option<RealtimeStats>,
}

/// Wall and CPU time of the recorded ticks.
struct Stopwatch {
    pids: Vec<u32>,
    wall: Instant,
    cpu: Duration,
}

impl Stopwatch {
    fn start(link: &dyn Link) -> Self {
        let pids = link.pids();
        let cpu = cpu_time(&pids);
        Self {
            pids,
            wall: Instant::now(),
            cpu,
        }
    }
    fn stop(&self) -> (Duration, Duration) {
        let wall = self.wall.elapsed();
        (wall, cpu_time(&self.pids).saturating_sub(self.cpu))
    }
}

fn lockstep(
    name: &'static str,
    link: &mut dyn Link,
    spec: &Spec,
    p: &mut [Vector2<f64>],
    commands: &mut [Command],
    carries_law: bool,
) -> Result<Measured, RunError> {
    let mut cycle = ns_histogram();
    let mut watch = Stopwatch::start(link);
    for k in 0..spec.total_ticks() {
        if k == spec.warmup {
            watch = Stopwatch::start(link);
        }
        let t = k as f64 * DT;
        let t0 = Instant::now();
        link.publish(k, t, p)?;
        let got = link.collect(k, commands, t0 + spec.tick_timeout)?;
        let elapsed = t0.elapsed();
        if got < spec.n {
            return Err(RunError::TickTimeout {
                transport: name,
                tick: k,
                got,
                n: spec.n,
                timeout: spec.tick_timeout,
            });
        }
        if k >= spec.warmup {
            record(&mut cycle, elapsed);
        }
        if carries_law {
            for (p_i, c) in p.iter_mut().zip(commands.iter()) {
                *p_i += DT * c.u;
            }
        }
    }
    let (wall, cpu) = watch.stop();
    Ok(Measured {
        cycle,
        wall,
        cpu,
        realtime: None,
    })
}

fn realtime(
    name: &'static str,
    link: &mut dyn Link,
    spec: &Spec,
    rate_hz: f64,
    p: &mut [Vector2<f64>],
    commands: &mut [Command],
    carries_law: bool,
) -> Result<Measured, RunError> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        return Err(RunError::failed(
            name,
            anyhow::anyhow!("rate must be a positive number of Hz, got {rate_hz}"),
        ));
    }
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let mut cycle = ns_histogram();
    let mut jitter = ns_histogram();
    let mut latency = ns_histogram();
    let mut age = ns_histogram();
    let mut misses = 0;
    // Publication time of each tick, indexed by tick; the run is short enough to keep them all.
    let mut published: Vec<Instant> = Vec::with_capacity(spec.total_ticks() as usize + 1);
    // The runtime's plant's schedule (sleep, wake early, spin), the same code.
    let schedule = Schedule::new(Instant::now() + period, period).with_spin(link.schedule_spin());
    let mut watch = Stopwatch::start(link);
    for k in 0..spec.total_ticks() {
        let due = schedule.due(k);
        // Stamped as the runtime's plant stamps its ticks: when the wait found the tick due.
        let now = match schedule.wait_until(due) {
            Wait::Ready(woke) => woke,
            Wait::TimedOut | Wait::Stopped => Instant::now(),
        };
        if k == spec.warmup {
            watch = Stopwatch::start(link);
        }
        let recording = k >= spec.warmup;
        if let (true, Some(prev)) = (recording, published.last()) {
            let actual = now.saturating_duration_since(*prev);
            record(&mut jitter, actual.abs_diff(period));
        }
        // Apply each agent's latest command (the answers to tick k - 1, or older ones).
        if k > 0 && carries_law {
            for (p_i, c) in p.iter_mut().zip(commands.iter()) {
                if let Some(answered) = c.tick {
                    *p_i += DT * c.u;
                    match published.get(answered as usize) {
                        Some(at) if recording => {
                            record(&mut age, now.saturating_duration_since(*at))
                        }
                        _ => {}
                    }
                }
            }
        }
        let t = k as f64 * DT;
        published.push(now);
        link.publish(k, t, p)?;
        let next_due = schedule.due(k + 1);
        let got = link.collect(k, commands, next_due)?;
        if recording {
            if got < spec.n {
                misses += 1;
            } else {
                record(&mut cycle, now.elapsed());
            }
            for c in commands.iter().filter(|c| c.tick == Some(k)) {
                if let Some(at) = c.arrived {
                    record(&mut latency, at.saturating_duration_since(now));
                }
            }
        }
    }
    let (wall, cpu) = watch.stop();
    Ok(Measured {
        cycle,
        wall,
        cpu,
        realtime: Some(RealtimeStats {
            period_jitter: Figures::Samples(jitter),
            command_latency: Figures::Samples(latency),
            command_age: carries_law.then_some(Figures::Samples(age)),
            deadline_misses: misses,
        }),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_offer_keeps_the_newest_answer_and_counts_a_tick_s_first_answer_once() {
        let mut c = Command::default();
        let u = |x: f64| Vector2::new(x, 0.0);
        // A late answer to an older tick is kept (nothing newer yet) but is not tick 5's.
        assert!(!c.offer(4, u(4.0), false, 5));
        assert_eq!((c.tick, c.u), (Some(4), u(4.0)));
        assert!(c.offer(5, u(5.0), false, 5), "tick 5's first answer");
        assert!(!c.offer(5, u(5.5), false, 5), "counted once");
        assert_eq!(c.u, u(5.5));
        // An older answer never replaces a newer one.
        assert!(!c.offer(3, u(3.0), false, 5));
        assert_eq!((c.tick, c.u), (Some(5), u(5.5)));
        assert!(c.arrived.is_none());
        c.offer(6, u(6.0), true, 6);
        assert!(c.arrived.is_some());
    }
}
