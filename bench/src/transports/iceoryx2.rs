//! `iceoryx2`: the runtime's real plant and agent processes (those the bench carries, see
//! [`crate::runtime`], or another build's), each a separate process.
//!
//! Lockstep: the bench writes the scenario (the same formation as every other transport:
//! scenario defaults for `n`, `steps` = warm-up + recorded ticks), starts one plant with
//! `--cycle-log` and `n` agents in a fresh namespace, waits for the plant to finish, reaps
//! everything and removes what the namespace left in shared memory. The cycle times are the
//! plant's own (state published -> last command in), one line per tick.
//!
//! The cycle log has no timestamps, so ticks per second and CPU use are taken over the window
//! between the first and the last time the log grew (the plant writes it through a buffer);
//! runs too short for two writes have neither.
//!
//! Realtime: `supervisor run --json --cycle-log FILE --period-log FILE` (in a namespace of the
//! bench): the cycle times and deadline misses come from the plant's cycle log, the period
//! jitter from its period log (every tick's period, pooled over the rounds as every other
//! transport's; from the supervisor's report, percentiles, for a build without the log), the
//! command latency from the supervisor's report (percentiles; it computes them from the
//! plant's telemetry), CPU from the rusage of the supervisor and everything it reaped, over
//! the whole run. The runtime does not report command ages.

use std::fs::File;
use std::io::Read as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use formation::FormationSpec;
use hdrhistogram::Histogram;
use platform::Signal;
use scenario::{Mode as RunMode, RunSpec, Scenario, Sched};
use serde::Deserialize as _;
use wire::affinity::Role;

use crate::children::Children;
use crate::pin;
use crate::protocol::{
    self, Figures, Mode, Percentiles, RealtimeStats, Run, RunError, Spec, Transport,
};
use crate::runtime::{Process, Runtime};

/// The `iceoryx2` transport: the runtime of [`Spec::runtime`], or (`before`) that of
/// [`Spec::before`], to compare two builds of the runtime in one invocation; with `fifo`, some
/// of its processes under SCHED_FIFO.
#[derive(Debug, Clone, Copy, Default)]
pub struct Iceoryx2 {
    pub before: bool,
    pub fifo: Fifo,
}

/// Which of the runtime's processes run under SCHED_FIFO (at [`Sched::DEFAULT_FIFO_PRIORITY`],
/// memory locked).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Fifo {
    /// None (`iceoryx2`).
    #[default]
    Off,
    /// The plant (`iceoryx2-fifo-plant`: `sched = "fifo"`).
    Plant,
    /// The plant and the agents (`iceoryx2-fifo`: `sched = "fifo"` and `sched_agents`).
    PlantAndAgents,
}

impl Iceoryx2 {
    /// The build this transport runs.
    fn runtime<'a>(&self, spec: &'a Spec) -> Option<&'a Runtime> {
        if self.before {
            spec.before.as_ref()
        } else {
            Some(&spec.runtime)
        }
    }

    /// The executable and leading arguments of `process` (an empty path without a build).
    fn command(&self, spec: &Spec, process: Process) -> (PathBuf, Vec<String>) {
        self.runtime(spec)
            .map(|r| r.command(process))
            .unwrap_or_default()
    }
}

/// A temporary file, removed on drop.
pub(crate) struct TempFile(pub(crate) PathBuf);

impl TempFile {
    pub(crate) fn new(tag: &str) -> Self {
        static SEQ: AtomicU64 = AtomicU64::new(0);
        let seq = SEQ.fetch_add(1, Ordering::Relaxed);
        Self(std::env::temp_dir().join(format!(
            "{}{}_{seq}_{tag}",
            crate::shm::PREFIX,
            std::process::id()
        )))
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        std::fs::remove_file(&self.0).ok();
    }
}

/// Namespace names of the bench: `bench{pid:x}n{seq}`.
const NAMESPACE_PREFIX: &str = "bench";

pub(crate) fn namespace() -> Result<wire::Namespace, wire::NamespaceError> {
    static SEQ: AtomicU64 = AtomicU64::new(0);
    let seq = SEQ.fetch_add(1, Ordering::Relaxed);
    wire::Namespace::new(&format!("{NAMESPACE_PREFIX}{:x}n{seq}", std::process::id()))
}

/// Cleans the namespaces of bench runs whose process is gone; returns how many.
pub fn clean_stale_namespaces() -> usize {
    let Ok(entries) = std::fs::read_dir(crate::shm::SHM_DIR) else {
        return 0;
    };
    let mut names: Vec<String> = entries
        .flatten()
        .filter_map(|e| {
            let file = e.file_name().to_str()?.to_string();
            // iceoryx2 files of a namespace start with `fm_<name>_`.
            let name = file.strip_prefix("fm_")?.split('_').next()?.to_string();
            let pid_hex = name.strip_prefix(NAMESPACE_PREFIX)?.split('n').next()?;
            let pid = u32::from_str_radix(pid_hex, 16).ok()?;
            (!platform::process::exists(pid)).then_some(name)
        })
        .collect();
    names.sort();
    names.dedup();
    names
        .iter()
        .filter_map(|name| wire::Namespace::new(name).ok())
        .filter(|ns| ns.cleanup().is_ok())
        .count()
}

/// What `exe lead... --help` prints (empty if it cannot be run).
fn help_text(exe: &Path, lead: &[String]) -> String {
    std::process::Command::new(exe)
        .args(lead)
        .arg("--help")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
        .unwrap_or_default()
}

/// True if `exe lead... --help` mentions `flag`.
fn accepts(exe: &Path, lead: &[String], flag: &str) -> bool {
    help_text(exe, lead).contains(flag)
}

impl Transport for Iceoryx2 {
    fn name(&self) -> &'static str {
        match (self.before, self.fifo) {
            (true, _) => "iceoryx2-before",
            (false, Fifo::PlantAndAgents) => "iceoryx2-fifo",
            (false, Fifo::Plant) => "iceoryx2-fifo-plant",
            (false, Fifo::Off) => "iceoryx2",
        }
    }

    fn carries_law(&self) -> bool {
        true
    }

    fn reports_positions(&self) -> bool {
        false
    }

    fn unavailable(&self, spec: &Spec) -> Option<String> {
        if spec.n < 3 {
            return Some("the runtime needs n >= 3".into());
        }
        let needed: &[(Process, &str)] = match spec.mode {
            Mode::Lockstep => &[
                (Process::Plant, "--cycle-log"),
                (Process::Agent, "--namespace"),
            ],
            Mode::Realtime { .. } => &[
                (Process::Plant, "--cycle-log"),
                (Process::Supervisor, "run"),
            ],
        };
        let Some(runtime) = self.runtime(spec) else {
            return Some("no --before-dir given".into());
        };
        for &(process, flag) in needed {
            let (exe, lead) = runtime.command(process);
            if !exe.is_file() {
                return Some(format!("{} not found", exe.display()));
            }
            if !accepts(&exe, &lead, flag) {
                return Some(format!(
                    "{} {} has no {flag}",
                    exe.display(),
                    lead.join(" ")
                ));
            }
        }
        None
    }

    fn run(&self, spec: &Spec) -> Result<Run, RunError> {
        if let Some(reason) = self.unavailable(spec) {
            return Err(RunError::Unavailable {
                transport: self.name(),
                reason,
            });
        }
        match spec.mode {
            Mode::Lockstep => lockstep(self, spec),
            Mode::Realtime { .. } => realtime(self, spec),
        }
    }
}

pub(crate) fn scenario(t: &Iceoryx2, spec: &Spec) -> Scenario {
    let defaults = Scenario::default();
    let (mode, rate_hz) = match spec.mode {
        Mode::Lockstep => (RunMode::Lockstep, defaults.run.rate_hz),
        Mode::Realtime { rate_hz } => (RunMode::Realtime, rate_hz),
    };
    Scenario::new(
        FormationSpec {
            n: spec.n,
            steps: spec.total_ticks(),
            ..defaults.formation
        },
        RunSpec {
            mode,
            rate_hz,
            agent_timeout_ms: u64::try_from(spec.tick_timeout.as_millis()).unwrap_or(u64::MAX),
            startup_timeout_ms: 20_000,
            sched: if t.fifo == Fifo::Off {
                Sched::Other
            } else {
                Sched::Fifo(Sched::DEFAULT_FIFO_PRIORITY)
            },
            sched_agents: t.fifo == Fifo::PlantAndAgents,
            ..defaults.run
        },
    )
}

/// One sample of the log's growth: when, how many complete lines, CPU so far.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Growth {
    pub(crate) at: Instant,
    pub(crate) lines: u64,
    cpu: Duration,
}

fn lockstep(t: &Iceoryx2, spec: &Spec) -> Result<Run, RunError> {
    lockstep_with(
        t.name(),
        spec,
        &scenario(t, spec),
        t.command(spec, Process::Plant),
        t.command(spec, Process::Agent),
    )
}

/// A lockstep run of the plant `plant` (executable, leading arguments) and `n` agents, each
/// `agent` followed by `--id I --namespace NS --scenario FILE`, in a fresh namespace.
pub(crate) fn lockstep_with(
    name: &'static str,
    spec: &Spec,
    scenario: &Scenario,
    plant: (PathBuf, Vec<String>),
    agent: (PathBuf, Vec<String>),
) -> Result<Run, RunError> {
    let fail = |e: anyhow::Error| RunError::failed(name, e);
    let ns = namespace().map_err(|e| fail(e.into()))?;
    let toml = toml::to_string(scenario).map_err(|e| fail(e.into()))?;
    let scenario_file = TempFile::new("scenario.toml");
    std::fs::write(&scenario_file.0, toml)
        .map_err(|e| RunError::io(name, "write the scenario", e))?;
    let log = TempFile::new("cycle.log");
    let poll: Vec<String> = spec
        .runtime_poll_us
        .map(|p| vec!["--poll-us".to_string(), p.to_string()])
        .unwrap_or_default();
    let scenario_arg = scenario_file.0.display().to_string();

    // The services exist before any process opens them (as `supervisor run` does): n agents
    // creating them at once can fail (iceoryx2's `SystemInFlux`).
    let bus = wire::Bus::open(&ns, "bench", wire::Limits::for_n(spec.n))
        .and_then(|bus| Ok((bus.create_all()?, bus)))
        .map_err(|e| fail(e.into()))?;
    let mut kids = Children::with_death_signal(Signal::Term);
    // The bench places the processes itself (pinned at spawn, or not at all).
    kids.set_env(wire::affinity::ENV, "off");
    let started = (|| -> Result<(), RunError> {
        let (plant, mut plant_args) = plant;
        plant_args.extend([
            "--namespace".to_string(),
            ns.name().to_string(),
            "--scenario".into(),
            scenario_arg.clone(),
            "--cycle-log".into(),
            log.0.display().to_string(),
        ]);
        plant_args.extend(poll.iter().cloned());
        kids.spawn_on(&plant, plant_args, pin::cpu(spec, Role::Plant))
            .map_err(|e| fail(e.into()))?;
        for i in 0..spec.n {
            let (agent, mut args) = agent.clone();
            args.extend([
                "--id".to_string(),
                (i + 1).to_string(),
                "--namespace".into(),
                ns.name().to_string(),
                "--scenario".into(),
                scenario_arg.clone(),
            ]);
            args.extend(poll.iter().cloned());
            kids.spawn_on(&agent, args, pin::cpu(spec, Role::agent(i, spec.n)))
                .map_err(|e| fail(e.into()))?;
        }
        Ok(())
    })();
    let outcome = started.and_then(|()| watch(name, spec, &mut kids, &log.0));
    // Every process is reaped (agents exit on the plant's final state) before the namespace
    // is cleaned, whatever happened.
    if outcome.is_err() {
        kids.terminate();
    }
    let reaped = kids.wait_all(Duration::from_secs(10));
    drop(bus);
    let cleaned = ns.cleanup();
    let (growth, status) = outcome?;
    reaped.map_err(|e| fail(e.into()))?;
    cleaned.map_err(|e| fail(e.into()))?;
    if !status.success() {
        return Err(fail(anyhow::anyhow!("the plant failed: {status}")));
    }

    let text =
        std::fs::read_to_string(&log.0).map_err(|e| RunError::io(name, "read the cycle log", e))?;
    let (cycle, degraded, lines) = parse_log(&text, spec.warmup);
    if lines != spec.total_ticks() {
        return Err(fail(anyhow::anyhow!(
            "the cycle log has {lines} ticks, expected {}",
            spec.total_ticks()
        )));
    }
    if let Some(tick) = degraded.first() {
        return Err(RunError::TickTimeout {
            transport: name,
            tick: *tick,
            got: 0,
            n: spec.n,
            timeout: spec.tick_timeout,
        });
    }
    let (wall, cpu) = match growth {
        (Some(a), Some(b)) if b.lines > a.lines => {
            // Scale the window's figures to the recorded ticks.
            let per_tick = (b.at - a.at).as_secs_f64() / (b.lines - a.lines) as f64;
            let cpu_per_tick =
                (b.cpu.saturating_sub(a.cpu)).as_secs_f64() / (b.lines - a.lines) as f64;
            (
                Some(Duration::from_secs_f64(per_tick * spec.ticks as f64)),
                Some(Duration::from_secs_f64(cpu_per_tick * spec.ticks as f64)),
            )
        }
        _ => (None, None),
    };
    Ok(Run {
        cycle,
        ticks: spec.ticks,
        wall: wall.unwrap_or(Duration::ZERO),
        answers: spec.n as u64 * spec.total_ticks(),
        final_positions: None,
        cpu,
        realtime: None,
        link_rtt: None,
    })
}

/// How often the bench looks at a lockstep run's cycle log.
const WATCH_PERIOD: Duration = Duration::from_millis(20);

pub(crate) type Watched = ((Option<Growth>, Option<Growth>), std::process::ExitStatus);

/// Waits for the plant (child 0) to exit, sampling the growth of its cycle log.
pub(crate) fn watch(
    name: &'static str,
    spec: &Spec,
    kids: &mut Children,
    log: &Path,
) -> Result<Watched, RunError> {
    let hard_deadline = Instant::now()
        + Duration::from_secs(60)
        + spec.tick_timeout
        + Duration::from_millis(20) * u32::try_from(spec.total_ticks()).unwrap_or(u32::MAX);
    let pids = kids.pids();
    let mut file: Option<File> = None;
    let mut buf = vec![0u8; 1 << 16];
    let mut lines = 0u64;
    let mut first: Option<Growth> = None;
    let mut last: Option<Growth> = None;
    loop {
        if let Some(status) = kids.exited(0) {
            return Ok(((first, last), status));
        }
        if Instant::now() > hard_deadline {
            return Err(RunError::failed(
                name,
                anyhow::anyhow!("the plant did not finish in time"),
            ));
        }
        if file.is_none() {
            file = File::open(log).ok();
        }
        if let Some(f) = &mut file {
            let before = lines;
            while let Ok(len) = f.read(&mut buf) {
                if len == 0 {
                    break;
                }
                lines += buf[..len].iter().filter(|&&b| b == b'\n').count() as u64;
            }
            if lines > before {
                let g = Growth {
                    at: Instant::now(),
                    lines,
                    cpu: protocol::cpu_time(&pids),
                };
                first.get_or_insert(g);
                last = Some(g);
            }
        }
        // Seldom: every wake-up of the bench takes a core from the run it measures (at 5 ms,
        // reading the log and the CPU times of n + 1 processes showed in the p99 at n = 8).
        std::thread::sleep(WATCH_PERIOD);
    }
}

/// The cycle times after `warmup` lines, the ticks (all lines) without a cycle time, and the
/// number of lines.
pub(crate) fn parse_log(text: &str, warmup: u64) -> (Histogram<u64>, Vec<u64>, u64) {
    let mut h = protocol::ns_histogram();
    let mut degraded = Vec::new();
    let mut count = 0;
    for (k, line) in text.lines().enumerate() {
        let k = k as u64;
        count += 1;
        match line.trim().parse::<u64>() {
            Ok(ns) if k >= warmup => {
                h.saturating_record(ns.max(1));
            }
            Ok(_) => {}
            Err(_) => degraded.push(k),
        }
    }
    (h, degraded, count)
}

/// The period jitter `|period - nominal|` of the period log's ticks from `warmup` on (the period
/// that ends at tick `warmup` too, as the bench counts every transport's), and the number of
/// lines.
pub(crate) fn parse_period_log(
    text: &str,
    warmup: u64,
    nominal: Duration,
) -> (Histogram<u64>, u64) {
    let mut h = protocol::ns_histogram();
    let mut count = 0;
    for (k, line) in text.lines().enumerate() {
        count += 1;
        if let (true, Ok(ns)) = (k as u64 >= warmup, line.trim().parse::<u64>()) {
            protocol::record(&mut h, Duration::from_nanos(ns).abs_diff(nominal));
        }
    }
    (h, count)
}

/// Realtime through `supervisor run --json --cycle-log`.
fn realtime(t: &Iceoryx2, spec: &Spec) -> Result<Run, RunError> {
    let name = t.name();
    let fail = |e: anyhow::Error| RunError::failed(name, e);
    let ns = namespace().map_err(|e| fail(e.into()))?;
    let toml = toml::to_string(&scenario(t, spec)).map_err(|e| fail(e.into()))?;
    let scenario_file = TempFile::new("scenario.toml");
    std::fs::write(&scenario_file.0, toml)
        .map_err(|e| RunError::io(name, "write the scenario", e))?;
    let log = TempFile::new("cycle.log");
    let period_log = TempFile::new("period.log");
    let (supervisor, mut run) = t.command(spec, Process::Supervisor);
    run.push("run".to_string());
    let mut args = run.clone();
    args.extend([
        "--scenario".to_string(),
        scenario_file.0.display().to_string(),
        "--namespace".into(),
        ns.name().to_string(),
        "--cycle-log".into(),
        log.0.display().to_string(),
        "--live".into(),
        "never".into(),
        "--json".into(),
    ]);
    if let Some(p) = spec.runtime_poll_us {
        args.extend(["--poll-us".to_string(), p.to_string()]);
    }
    // The report's timing figures over the ticks the bench records, as every other transport
    // counts them (a build without the flag counts its warm-up too).
    // Flags a build before them does not have (one look at its help for both).
    let help = help_text(&supervisor, &run);
    if spec.warmup > 0 && help.contains("--warmup-ticks") {
        args.extend(["--warmup-ticks".to_string(), spec.warmup.to_string()]);
    }
    let logs_periods = help.contains("--period-log");
    if logs_periods {
        args.extend([
            "--period-log".to_string(),
            period_log.0.display().to_string(),
        ]);
    }
    let report = TempFile::new("report.json");
    let stdout = File::create(&report.0).map_err(|e| RunError::io(name, "create the report", e))?;
    // CPU time of what this process reaped (and they reaped), to subtract.
    let cpu0 = platform::process::children_cpu_time().unwrap_or_default();
    let started = Instant::now();
    let mut kids = Children::with_death_signal(Signal::Term);
    // Pinned, the supervisor places its children as the runtime does by default (packed on
    // the plant's CPU while the agents fit it, see `wire::affinity`), unless the bench's own
    // environment names a placement; a build of the runtime that does not pin runs unpinned.
    if spec.pin.is_none() {
        kids.set_env(wire::affinity::ENV, "off");
    }
    kids.spawn_to(&supervisor, args, stdout)
        .map_err(|e| fail(e.into()))?;
    let limit = Duration::from_secs(60) + spec.tick_timeout * 2 + {
        let run = match spec.mode {
            Mode::Realtime { rate_hz } => spec.total_ticks() as f64 / rate_hz,
            Mode::Lockstep => 0.0,
        };
        Duration::from_secs_f64(2.0 * run)
    };
    let supervisor = kids.pids();
    // The polling below (two reads of /proc per process every 50 ms) runs off the plant's CPU,
    // where the runtime runs its supervisor: a thread that runs is not preempted by the
    // plant's timed wake-up, and at 100 Hz the plant waited for it when its tick was due.
    // Pinned only after the supervisor started, which takes its CPUs from this thread's.
    let off_plant = if spec.pin.is_some() {
        wire::affinity::off_plant_cpu(&ns).ok().flatten()
    } else {
        None
    };
    let _off_plant = crate::pin::ThreadPin::new(off_plant).map_err(|e| fail(e.into()))?;
    let mut family: Vec<u32> = Vec::new();
    // (when, CPU of the supervisor and its children) while every process of the run is alive.
    let mut samples: Vec<(Instant, Duration)> = Vec::new();
    let status = loop {
        if let Some(status) = kids.exited(0) {
            break Some(status);
        }
        if started.elapsed() > limit {
            kids.terminate();
            break None;
        }
        if family.len() < spec.n + 2 {
            family = supervisor.clone();
            family.extend(
                supervisor
                    .iter()
                    .flat_map(|&p| platform::proc::children_of(p).unwrap_or_default())
                    .map(|child| child.pid),
            );
        } else if family
            .iter()
            .all(|&p| platform::proc::stat(p).is_ok_and(|s| !s.is_zombie()))
        {
            samples.push((Instant::now(), protocol::cpu_time(&family)));
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let reaped = kids.wait_all(Duration::from_secs(15));
    let wall = started.elapsed();
    let cpu_whole_run = platform::process::children_cpu_time()
        .unwrap_or_default()
        .saturating_sub(cpu0);
    // The supervisor cleans its namespace; this only catches what a crash left.
    ns.cleanup().ok();
    let Some(status) = status else {
        return Err(fail(anyhow::anyhow!(
            "the supervisor did not finish within {limit:?}"
        )));
    };
    if !status.success() {
        return Err(fail(anyhow::anyhow!("supervisor run failed: {status}")));
    }
    reaped.map_err(|e| fail(e.into()))?;
    let out = std::fs::read(&report.0).map_err(|e| RunError::io(name, "read the report", e))?;
    let v: serde_json::Value = serde_json::from_slice(&out).map_err(|e| fail(e.into()))?;
    let timing = &v["timing"];
    // The supervisor reports microseconds, `null` for nothing measured.
    let reported = |key: &str| -> Figures {
        match supervisor::report::Percentiles::deserialize(&timing[key]) {
            Ok(p) if p.count > 0 => {
                let ns = |us: Option<f64>| us.map_or(0.0, |us| us * 1e3);
                Figures::Reported(Percentiles {
                    p50: ns(p.p50),
                    p99: ns(p.p99),
                    p999: ns(p.p999),
                    max: ns(p.max),
                })
            }
            _ => Figures::empty(),
        }
    };
    let text =
        std::fs::read_to_string(&log.0).map_err(|e| RunError::io(name, "read the cycle log", e))?;
    let (cycle, missed, lines) = parse_log(&text, spec.warmup);
    if lines != spec.total_ticks() {
        return Err(fail(anyhow::anyhow!(
            "the cycle log has {lines} ticks, expected {}",
            spec.total_ticks()
        )));
    }
    let misses = missed.iter().filter(|&&k| k >= spec.warmup).count() as u64;
    let period_jitter = match spec.mode {
        Mode::Realtime { rate_hz } if logs_periods => {
            let text = std::fs::read_to_string(&period_log.0)
                .map_err(|e| RunError::io(name, "read the period log", e))?;
            let period = Duration::from_secs_f64(1.0 / rate_hz);
            let (jitter, lines) = parse_period_log(&text, spec.warmup, period);
            if lines != spec.total_ticks() {
                return Err(fail(anyhow::anyhow!(
                    "the period log has {lines} ticks, expected {}",
                    spec.total_ticks()
                )));
            }
            Figures::Samples(jitter)
        }
        _ => reported("period_jitter_us"),
    };
    // CPU use over the last `ticks / rate` seconds in which every process was alive (the
    // recorded ticks end there); the whole run's, start-up included, if the run was too short.
    let recorded = match spec.mode {
        Mode::Realtime { rate_hz } => Duration::from_secs_f64(spec.ticks as f64 / rate_hz),
        Mode::Lockstep => wall,
    };
    let window = samples.last().and_then(|&(end, cpu_end)| {
        let &(start, cpu_start) = samples.iter().find(|(at, _)| end - *at <= recorded)?;
        let span = end - start;
        (span >= recorded / 2 && span > Duration::ZERO).then(|| {
            let per_s = cpu_end.saturating_sub(cpu_start).as_secs_f64() / span.as_secs_f64();
            Duration::from_secs_f64(per_s * recorded.as_secs_f64())
        })
    });
    let share = spec.ticks as f64 / spec.total_ticks().max(1) as f64;
    let cpu = window.unwrap_or_else(|| cpu_whole_run.mul_f64(share));
    Ok(Run {
        cycle,
        ticks: spec.ticks,
        wall: if window.is_some() {
            recorded
        } else {
            wall.mul_f64(share)
        },
        answers: spec.n as u64 * (spec.total_ticks() - missed.len() as u64),
        final_positions: None,
        cpu: Some(cpu),
        realtime: Some(RealtimeStats {
            period_jitter,
            command_latency: reported("command_latency_us"),
            command_age: None,
            deadline_misses: misses,
        }),
        link_rtt: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn periods_after_warmup_count_by_their_distance_from_the_nominal_one() {
        let ms = Duration::from_millis(1);
        let (h, lines) = parse_period_log("-\n1000500\n999000\n1000000\n1002000\n", 2, ms);
        assert_eq!(lines, 5);
        // Ticks 2..=4: 1000 ns early, on time (counted as 1 ns), 2000 ns late.
        assert_eq!(h.len(), 3);
        assert_eq!(h.min(), 1);
        assert!(h.equivalent(h.max(), 2000));
        assert!(h.equivalent(h.value_at_quantile(0.5), 1000));
        let (all, _) = parse_period_log("-\n1000500\n", 0, ms);
        assert_eq!(all.len(), 1, "the first tick has no period");
    }

    #[test]
    fn log_lines_after_warmup_are_recorded_and_gaps_reported() {
        let (h, degraded, lines) = parse_log("100\n200\n-\n300\n400\n", 2);
        assert_eq!(lines, 5);
        assert_eq!(degraded, vec![2]);
        assert_eq!(h.len(), 2);
        assert_eq!(h.min(), 300);
    }
}
