//! `bench`: lockstep cycle latency of the runtime beside the designs one would use instead and
//! beside the machine's floor, all in one invocation.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context as _;
use bench::protocol::{Mode, Spec, Transport};
use bench::report::{self, Machine, Summary};
use bench::runtime::Runtime;
use bench::suite::{self, Measurement, Status};
use bench::transports::{self, NAMES};
use bench::{plot, shm};
use clap::{Args, Parser, Subcommand};
use serde_json::json;

#[derive(Debug, Parser)]
#[command(
    name = "bench",
    version,
    about = "Lockstep cycle latency of the formation runtime beside UDP, threads and the futex floor",
    long_about = "Every transport runs the same lockstep protocol: the plant sends the state of all n \
agents, each agent reads its own and its neighbours' positions, computes its command with the \
formation law and answers; when all n commands are in the plant integrates p += dt*u and starts \
the next tick. The cycle time (state sent -> last command in) of every tick after a warm-up goes \
into an HdrHistogram. Transports run in interleaved rounds so that machine drift hits all alike.\n\n\
Transports: iceoryx2 (the runtime's plant and agent binaries; iceoryx2-before: those of \
--before-dir, another build to compare with; iceoryx2-fifo: the runtime under SCHED_FIFO; \
iceoryx2-fifo-plant: its plant alone under SCHED_FIFO), udp \
(blocking loopback sockets, one datagram each way, agents are processes), zenoh (agents are \
processes talking Zenoh directly to the plant, one key per agent, the bridge's session: TCP on \
loopback), remote (the runtime with all agents on a second host through its Zenoh bridge: \
`supervisor run --remote` and `supervisor join` on loopback; also reports the bridge's own \
round trip), threads (agents are threads, crossbeam channels), floor (no control law: n processes poll then block on one shared \
futex word, one wake for all, atomic answers; the best of its variants floor-poll (--poll-us), \
floor-poll-per-agent (10 us per agent), floor-poll-runtime (the runtime's own policy), \
floor-packed (that policy, every process on the plant's CPU) and floor-keep-core (that policy, \
the plant spinning once the agents of its CPU have answered)), \
floor-block (the same without polling) and, in realtime mode, timer (the runtime's tick schedule \
with no agents: the machine alone; timer-fifo: the same under SCHED_FIFO)."
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Cycle latency of each transport for one n.
    Latency(LatencyArgs),
    /// Cycle latency over n = 2, 4, 8, ..., 128; plots p50 and p99 against n.
    Scale(ScaleArgs),
    /// Realtime mode (fixed tick rate): period jitter, command age, deadline misses.
    Realtime(RealtimeArgs),
    /// What each step of the runtime's tick costs by itself (one process, warm caches).
    Costs(CostsArgs),
    /// What recording every tick (`supervisor run --record`) costs the lockstep cycle: the
    /// same runs with and without it, in interleaved rounds; and the recording's bytes per tick.
    RecordCost(RecordCostArgs),
    /// A floor agent process (started by the bench itself).
    #[command(hide = true)]
    AgentFloor {
        #[arg(long)]
        shm: PathBuf,
        #[arg(long)]
        id: usize,
        #[arg(long)]
        n: usize,
        #[arg(long)]
        poll_us: u64,
        #[arg(long)]
        parent: u32,
    },
    /// A Zenoh agent process (started by the bench itself).
    #[command(hide = true)]
    AgentZenoh {
        #[arg(long)]
        connect: String,
        #[arg(long)]
        prefix: String,
        #[arg(long)]
        id: usize,
        #[arg(long)]
        n: usize,
        #[arg(long)]
        parent: u32,
    },
    /// A UDP agent process (started by the bench itself).
    #[command(hide = true)]
    AgentUdp {
        #[arg(long)]
        port: u16,
        #[arg(long)]
        id: usize,
        #[arg(long)]
        n: usize,
        #[arg(long)]
        parent: u32,
    },
}

#[derive(Debug, Clone, Args)]
struct Common {
    /// Transports to run, comma-separated: iceoryx2, iceoryx2-before, iceoryx2-fifo (the
    /// runtime with --sched fifo --sched-agents), iceoryx2-fifo-plant (the runtime with --sched
    /// fifo: its plant alone under SCHED_FIFO), udp, zenoh (agent processes talking Zenoh
    /// directly, one key per agent), remote (the runtime with every agent on a second host
    /// through the Zenoh bridge, on loopback; lockstep only), remote-tls (the same over mutual
    /// TLS, with certificates `supervisor certs` makes for it), threads, floor (its variants floor-poll,
    /// floor-poll-per-agent, floor-poll-runtime, floor-packed and floor-keep-core, the best of
    /// which is reported as the floor), floor-block, timer and timer-fifo (realtime only: the runtime's tick schedule
    /// alone) [default: iceoryx2,udp,threads,floor,floor-block; realtime adds timer].
    #[arg(long, value_delimiter = ',')]
    transports: Option<Vec<String>>,
    /// Rounds: each transport runs this many times, interleaved with the others; the ticks are
    /// split over the rounds.
    #[arg(long)]
    rounds: Option<u32>,
    /// Ticks run and not recorded at the start of each round.
    #[arg(long)]
    warmup: Option<u64>,
    /// Poll phase of the `floor-poll` variant of the floor, microseconds.
    #[arg(long, default_value_t = 50)]
    poll_us: u64,
    /// Poll phase passed to the runtime's plant and agents (--poll-us) [default: theirs].
    #[arg(long)]
    runtime_poll_us: Option<u64>,
    /// A tick slower than this fails the run (a dead or stuck agent), milliseconds.
    #[arg(long, default_value_t = 5000)]
    tick_timeout_ms: u64,
    /// Print one JSON object on stdout instead of the markdown report.
    #[arg(long)]
    json: bool,
    /// Directory for the SVG plots and the JSON reports.
    #[arg(long, default_value = "target/bench")]
    out: PathBuf,
    /// Directory of a build of the runtime to measure (its `plant` and `agent` executables, or a
    /// `supervisor` alone) [default: the runtime inside the bench].
    #[arg(long, value_name = "DIR")]
    runtime_dir: Option<PathBuf>,
    /// Directory of another build of the runtime (e.g. before a change): adds the transport
    /// `iceoryx2-before`, run with that build (its `plant` and `agent`, or a `supervisor` alone) in
    /// the same interleaved rounds.
    #[arg(long, value_name = "DIR")]
    before_dir: Option<PathBuf>,
    /// Let the scheduler place every process of every transport (the runtime's with
    /// FORMATION_CPU_PIN=off). Default: each is pinned to one CPU, spread as the runtime
    /// spreads its own (the plant on the first CPU the bench may use; the cycle of agents cut
    /// into one arc of consecutive agents per CPU, the last arc beside the plant).
    #[arg(long)]
    no_pin: bool,
    /// While the bench runs, ask that no CPU take longer than US microseconds to wake from idle
    /// (PM QoS, /dev/cpu_dma_latency; root), so that every transport is measured under it;
    /// 0 keeps idle CPUs polling instead of halting. The report's machine line says what was in
    /// force.
    #[arg(long, value_name = "US")]
    cpu_latency_us: Option<u32>,
}

#[derive(Debug, Clone, Args)]
struct LatencyArgs {
    /// Numbers of agents, comma-separated (each 2..=1024; the runtime needs 3 or more): one
    /// report per n, one after the other (with --json, one object per n, one a line).
    #[arg(long, value_delimiter = ',', default_value = "8")]
    agents: Vec<usize>,
    /// Recorded ticks per transport (all rounds together).
    #[arg(long, default_value_t = 20_000)]
    ticks: u64,
    #[command(flatten)]
    common: Common,
}

#[derive(Debug, Clone, Args)]
struct ScaleArgs {
    /// Numbers of agents, comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "2,4,8,16,32,64,128,256,512,1024"
    )]
    agents: Vec<usize>,
    /// Recorded ticks per transport and n (all rounds together); past n = 128, `ticks * 128 /
    /// n` (every tick then takes milliseconds).
    #[arg(long, default_value_t = 5_000)]
    ticks: u64,
    /// Ticks of the `supervisor run --n N` that measures startup and memory at each n (of the
    /// runtime and of `--before-dir`); 0: no such run.
    #[arg(long, default_value_t = 200)]
    startup_steps: u64,
    #[command(flatten)]
    common: Common,
}

#[derive(Debug, Clone, Args)]
struct RealtimeArgs {
    /// Tick rates, Hz, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "100,1000")]
    rates: Vec<f64>,
    /// Numbers of agents, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "8,64")]
    agents: Vec<usize>,
    /// Recorded seconds per transport, rate and n.
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
    #[command(flatten)]
    common: Common,
}

#[derive(Debug, Clone, Args)]
struct CostsArgs {
    /// Numbers of agents, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "8,64")]
    agents: Vec<usize>,
    /// Repetitions of each step.
    #[arg(long, default_value_t = 20_000)]
    reps: usize,
    /// Print one JSON object on stdout instead of the markdown tables.
    #[arg(long)]
    json: bool,
    /// Agents of the runs that measure a Python controller's binding (`supervisor run
    /// --controller examples/python/empty.py`, under the Python of `BENCH_PYTHON`, default the
    /// workspace's `target/ci-venv/bin/python`), against the built-in law.
    #[arg(long, default_value_t = 3)]
    binding_n: usize,
    /// Ticks of each of those runs.
    #[arg(long, default_value_t = 3_000)]
    binding_steps: u64,
    /// Ticks at the start of each of those runs left out.
    #[arg(long, default_value_t = 300)]
    binding_warmup: u64,
    /// Rounds of those runs (each: one with `empty.py`, one with the built-in law, the order
    /// alternating); 0 leaves the binding out.
    #[arg(long, default_value_t = 3)]
    binding_rounds: usize,
}

#[derive(Debug, Clone, Args)]
struct RecordCostArgs {
    /// Numbers of agents, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "8,64")]
    agents: Vec<usize>,
    /// Rounds (each: a run without --record, one with it and the first once more as the
    /// control, the order rotating).
    #[arg(long, default_value_t = 6)]
    rounds: usize,
    /// Ticks of each run.
    #[arg(long, default_value_t = 5_000)]
    steps: u64,
    /// Ticks at the start of each run left out.
    #[arg(long, default_value_t = 200)]
    warmup: u64,
    /// The recorded runs' `--record-encode`: `auto` (the runtime's default: `end` in lockstep),
    /// `live` or `end`.
    #[arg(long, default_value = "auto", value_parser = ["auto", "live", "end"])]
    encode: String,
    /// Print one JSON object on stdout instead of the markdown table.
    #[arg(long)]
    json: bool,
}

/// Bad user input: exit code 2 with one line.
#[derive(Debug)]
struct Usage(String);

impl std::fmt::Display for Usage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Usage {}

fn main() -> ExitCode {
    // `bench plant|agent|supervisor ...`: the runtime's own processes, carried by the bench.
    if let Some(code) = bench::runtime::run_embedded() {
        return code;
    }
    let cli = Cli::parse();
    wire::init_logging();
    let result = match cli.command {
        Cmd::AgentFloor {
            shm,
            id,
            n,
            poll_us,
            parent,
        } => transports::floor::agent(&transports::floor::AgentArgs {
            shm: &shm,
            id,
            n,
            poll_us,
            parent,
        }),
        Cmd::AgentUdp {
            port,
            id,
            n,
            parent,
        } => transports::udp::agent(port, id, n, parent),
        Cmd::AgentZenoh {
            connect,
            prefix,
            id,
            n,
            parent,
        } => transports::zenoh::agent(&transports::zenoh::AgentArgs {
            connect: &connect,
            prefix: &prefix,
            id,
            n,
            parent,
        }),
        Cmd::Latency(a) => latency(&a),
        Cmd::Scale(a) => scale(&a),
        Cmd::Realtime(a) => realtime(&a),
        Cmd::Costs(a) => costs(&a),
        Cmd::RecordCost(a) => record_cost(&a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.is::<Usage>() => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn usage(msg: impl Into<String>) -> anyhow::Error {
    Usage(msg.into()).into()
}

fn check_n(n: usize) -> anyhow::Result<()> {
    if (2..=1024).contains(&n) {
        Ok(())
    } else {
        Err(usage(format!("--agents: {n} is out of range 2..=1024")))
    }
}

/// The transports of lockstep runs when none are named.
const LOCKSTEP_TRANSPORTS: &str = "iceoryx2,udp,threads,floor,floor-block";
/// The transports of realtime runs when none are named.
const REALTIME_TRANSPORTS: &str = "iceoryx2,udp,threads,floor,floor-block,timer";

/// The transports named on the command line (or `default`), checked; `floor` stands for its
/// variants.
fn pick(common: &Common, default: &str) -> anyhow::Result<Vec<Box<dyn Transport>>> {
    let mut out: Vec<Box<dyn Transport>> = Vec::new();
    let named: Vec<String> = match &common.transports {
        Some(list) => list.clone(),
        None => default.split(',').map(str::to_string).collect(),
    };
    for name in &named {
        let name = name.trim();
        for name in transports::expand(name) {
            let t = transports::by_name(name).ok_or_else(|| {
                usage(format!(
                    "--transports: unknown transport {name:?} (known: {})",
                    NAMES.join(", ")
                ))
            })?;
            if out.iter().any(|x| x.name() == name) {
                return Err(usage(format!("--transports: {name} named twice")));
            }
            out.push(t);
        }
    }
    if out.is_empty() {
        return Err(usage("--transports: name at least one transport"));
    }
    let named = |n: &str| out.iter().any(|x| x.name() == n);
    match &common.before_dir {
        Some(dir) if !dir.is_dir() => {
            return Err(usage(format!(
                "--before-dir: {} is not a directory",
                dir.display()
            )));
        }
        Some(_) if !named("iceoryx2-before") => {
            // Right after the runtime, so that the two builds are neighbours in every table.
            let at = out
                .iter()
                .position(|x| x.name() == "iceoryx2")
                .map_or(0, |i| i + 1);
            if let Some(t) = transports::by_name("iceoryx2-before") {
                out.insert(at, t);
            }
        }
        None if named("iceoryx2-before") => {
            return Err(usage("--transports: iceoryx2-before needs --before-dir"));
        }
        _ => {}
    }
    Ok(out)
}

fn base_spec(
    common: &Common,
    n: usize,
    ticks: u64,
    warmup: u64,
    mode: Mode,
) -> anyhow::Result<Spec> {
    // Agents are started from /proc/self/exe: the running image, even if a rebuild has
    // replaced the file meanwhile.
    let agent_exe = PathBuf::from("/proc/self/exe");
    let runtime = match &common.runtime_dir {
        Some(dir) => Runtime::in_dir(dir),
        None => Runtime::this_bench(),
    };
    Ok(Spec {
        n,
        ticks,
        warmup,
        poll_us: common.poll_us,
        runtime_poll_us: common.runtime_poll_us,
        agent_exe,
        runtime,
        before: common.before_dir.as_deref().map(Runtime::in_dir),
        pin: pin_cpus(common)?,
        tick_timeout: Duration::from_millis(common.tick_timeout_ms.max(1)),
        mode,
    })
}

/// The CPUs to pin over: those the bench may run on (none with `--no-pin` or a single CPU).
fn pin_cpus(common: &Common) -> anyhow::Result<Option<Vec<usize>>> {
    if common.no_pin {
        return Ok(None);
    }
    let cpus = wire::affinity::allowed_cpus().context("cannot read the CPUs the bench may use")?;
    Ok((cpus.len() > 1).then_some(cpus))
}

/// The wake-up latency request of `--cpu-latency-us`, held until dropped.
fn cpu_latency(common: &Common) -> anyhow::Result<Option<platform::power::CpuLatencyRequest>> {
    common
        .cpu_latency_us
        .map(platform::power::CpuLatencyRequest::new)
        .transpose()
        .map_err(|e| usage(format!("--cpu-latency-us: {e}")))
}

fn check_common(common: &Common) -> anyhow::Result<()> {
    if common.rounds == Some(0) {
        return Err(usage("--rounds must be at least 1"));
    }
    if common.tick_timeout_ms == 0 {
        return Err(usage("--tick-timeout-ms must be at least 1"));
    }
    Ok(())
}

/// Removes what crashed bench runs left (mapping files, temporary files, namespaces).
fn clean_stale() {
    let removed = shm::clean_stale() + transports::iceoryx2::clean_stale_namespaces();
    if removed > 0 {
        eprintln!("removed {removed} leftovers of earlier bench runs");
    }
}

fn progress(line: &str) {
    eprintln!("{line}");
}

fn command_line() -> String {
    let mut args = std::env::args();
    args.next();
    let rest: Vec<String> = args.collect();
    format!("cargo run --release -p bench -- {}", rest.join(" "))
}

/// Failures (not unavailability) of any transport, as one error.
fn failures(ms: &[Measurement]) -> anyhow::Result<()> {
    let failed: Vec<String> = ms
        .iter()
        .filter_map(|m| match &m.status {
            Status::Failed(e) => Some(format!("n={} {}: {e}", m.n, m.transport)),
            _ => None,
        })
        .collect();
    if failed.is_empty() {
        Ok(())
    } else {
        anyhow::bail!("{}", failed.join("; "))
    }
}

/// Writes the report object to `<out>/<name>.json` too.
fn save_json(common: &Common, name: &str, v: &serde_json::Value) -> anyhow::Result<()> {
    let path = common.out.join(format!("{name}.json"));
    std::fs::write(&path, format!("{v:#}\n"))
        .with_context(|| format!("cannot write {}", path.display()))?;
    eprintln!("report: {}", path.display());
    Ok(())
}

fn prepare_out(common: &Common) -> anyhow::Result<()> {
    std::fs::create_dir_all(&common.out)
        .with_context(|| format!("cannot create {}", common.out.display()))
}

fn latency(a: &LatencyArgs) -> anyhow::Result<()> {
    if a.agents.is_empty() {
        return Err(usage("--agents: name at least one n"));
    }
    for &n in &a.agents {
        check_n(n)?;
    }
    check_common(&a.common)?;
    let _cpu_latency = cpu_latency(&a.common)?;
    if a.ticks == 0 {
        return Err(usage("--ticks must be at least 1"));
    }
    let ts = pick(&a.common, LOCKSTEP_TRANSPORTS)?;
    clean_stale();
    prepare_out(&a.common)?;
    // Every n is measured (and reported) before any failure is returned.
    let outcomes: Vec<anyhow::Result<()>> =
        a.agents.iter().map(|&n| latency_for(a, &ts, n)).collect();
    outcomes.into_iter().collect()
}

/// `bench latency` for one n.
fn latency_for(a: &LatencyArgs, ts: &[Box<dyn Transport>], n: usize) -> anyhow::Result<()> {
    let mut machine = Machine::probe();
    let spec = base_spec(
        &a.common,
        n,
        a.ticks,
        a.common.warmup.unwrap_or(500),
        Mode::Lockstep,
    )?;
    let rounds = a.common.rounds.unwrap_or(5);
    let ms = suite::run_rounds(ts, &spec, rounds, &mut progress);
    let rows = report::summarize(&ms);
    let svg = a.common.out.join(format!("latency-n{}.svg", n));
    let title = format!("Lockstep cycle time, n = {}", n);
    plot::latency_distribution(&svg, &title, &ms)?;
    eprintln!("plot: {}", svg.display());
    machine.finish();
    let v = json!({
        "command": command_line(),
        "kind": "latency",
        "machine": machine,
        "n": n,
        "ticks": a.ticks,
        "rounds": rounds,
        "warmup_per_round": spec.warmup,
        "poll_us": spec.poll_us,
        "runtime_poll_us": spec.runtime_poll_us,
        "plot": svg.display().to_string(),
        "transports": rows,
    });
    save_json(&a.common, &format!("latency-n{}", n), &v)?;
    if a.common.json {
        println!("{v}");
    } else {
        println!("## Lockstep cycle time, n = {}\n", n);
        println!("`{}`\n", command_line());
        println!("Machine: {}\n", machine.line());
        println!(
            "{} recorded ticks per transport in {rounds} interleaved rounds, {} warm-up ticks per round; the floor is at each figure the best of its variants, floor-poll polls {} us.\n",
            a.ticks, spec.warmup, spec.poll_us
        );
        print!("{}", report::latency_table(&rows));
        println!("\nPlot: {}", svg.display());
    }
    failures(&ms)
}

fn scale(a: &ScaleArgs) -> anyhow::Result<()> {
    for &n in &a.agents {
        check_n(n)?;
    }
    if a.agents.is_empty() {
        return Err(usage("--agents: name at least one n"));
    }
    check_common(&a.common)?;
    let _cpu_latency = cpu_latency(&a.common)?;
    if a.ticks == 0 {
        return Err(usage("--ticks must be at least 1"));
    }
    let ts = pick(&a.common, LOCKSTEP_TRANSPORTS)?;
    let mut machine = Machine::probe();
    clean_stale();
    prepare_out(&a.common)?;
    let rounds = a.common.rounds.unwrap_or(5);
    let warmup = a.common.warmup.unwrap_or(300);
    let mut points: Vec<(usize, Vec<Summary>)> = Vec::new();
    let mut all = Vec::new();
    let mut builds = Vec::new();
    if a.startup_steps > 0 && ts.iter().any(|t| t.name() == "iceoryx2") {
        let runtime = match &a.common.runtime_dir {
            Some(dir) => Runtime::in_dir(dir),
            None => Runtime::this_bench(),
        };
        builds.push(("iceoryx2", runtime));
        if let Some(dir) = &a.common.before_dir {
            builds.push(("iceoryx2-before", Runtime::in_dir(dir)));
        }
    }
    let mut starts = Vec::new();
    for &n in &a.agents {
        // Startup first, each build once, before the cycle rounds load the machine.
        for (name, runtime) in builds.iter().filter(|_| n >= 3) {
            progress(&format!("startup: {name}, n = {n}"));
            match bench::startup::measure(runtime, name, n, a.startup_steps) {
                Ok(p) => starts.push(p),
                Err(e) => eprintln!("warning: {e:#}"),
            }
        }
        let ticks = if n > 128 {
            (a.ticks * 128 / n as u64).max(1)
        } else {
            a.ticks
        };
        let spec = base_spec(&a.common, n, ticks, warmup, Mode::Lockstep)?;
        let ms = suite::run_rounds(&ts, &spec, rounds, &mut progress);
        let svg = a.common.out.join(format!("scale-n{n}.svg"));
        plot::latency_distribution(&svg, &format!("Lockstep cycle time, n = {n}"), &ms)?;
        points.push((n, report::summarize(&ms)));
        all.extend(ms);
    }
    let svg = a.common.out.join("scale.svg");
    plot::scale(&svg, "Lockstep cycle time against n", &points)?;
    eprintln!("plot: {}", svg.display());
    let startup_svg = a.common.out.join("scale-startup.svg");
    let memory_svg = a.common.out.join("scale-memory.svg");
    if !starts.is_empty() {
        let series = |f: &dyn Fn(&bench::startup::StartupPoint) -> Option<f64>| {
            builds
                .iter()
                .map(|(name, _)| {
                    let pts = starts
                        .iter()
                        .filter(|p| p.transport == *name)
                        .filter_map(|p| Some((p.n, f(p)?)))
                        .collect();
                    (name.to_string(), pts)
                })
                .collect::<Vec<_>>()
        };
        let mut startup = series(&|p| p.startup_ms);
        startup.extend(
            series(&|p| Some(p.run_wall_ms))
                .into_iter()
                .map(|(name, pts)| (format!("{name}: whole run"), pts)),
        );
        plot::per_n(
            &startup_svg,
            "Startup against n (the plant's start -> the first tick)",
            "ms",
            &startup,
        )?;
        let mut memory = series(&|p| p.agent_pss_kib.map(|k| k as f64 / 1024.0))
            .into_iter()
            .map(|(name, pts)| (format!("{name}: one agent"), pts))
            .collect::<Vec<_>>();
        memory.extend(
            series(&|p| p.plant_pss_kib.map(|k| k as f64 / 1024.0))
                .into_iter()
                .map(|(name, pts)| (format!("{name}: plant"), pts)),
        );
        memory.retain(|(_, pts)| !pts.is_empty());
        plot::per_n(&memory_svg, "Memory (PSS) against n", "MiB", &memory)?;
        eprintln!("plots: {}, {}", startup_svg.display(), memory_svg.display());
    }
    machine.finish();
    let v = json!({
        "command": command_line(),
        "kind": "scale",
        "machine": machine,
        "ticks": a.ticks,
        "rounds": rounds,
        "warmup_per_round": warmup,
        "poll_us": a.common.poll_us,
        "runtime_poll_us": a.common.runtime_poll_us,
        "plot": svg.display().to_string(),
        "points": points.iter().map(|(n, rows)| json!({"n": n, "transports": rows})).collect::<Vec<_>>(),
        "startup_steps": a.startup_steps,
        "startup": starts,
    });
    save_json(&a.common, "scale", &v)?;
    if a.common.json {
        println!("{v}");
    } else {
        println!("## Lockstep cycle time against n\n");
        println!("`{}`\n", command_line());
        println!("Machine: {}\n", machine.line());
        println!(
            "{} recorded ticks per transport and n in {rounds} interleaved rounds, {warmup} warm-up ticks per round; the floor is at each figure the best of its variants, floor-poll polls {} us.\n",
            a.ticks, a.common.poll_us
        );
        print!("{}", report::scale_table(&points));
        println!("\nPlot: {}", svg.display());
        if !starts.is_empty() {
            println!(
                "\n## Startup and memory against n\n\nOne `supervisor run --n N --steps {}` per build and n.\n",
                a.startup_steps
            );
            print!("{}", bench::startup::table(&starts));
            println!(
                "\nPlots: {}, {}",
                startup_svg.display(),
                memory_svg.display()
            );
        }
    }
    failures(&all)
}

fn realtime(a: &RealtimeArgs) -> anyhow::Result<()> {
    for &n in &a.agents {
        check_n(n)?;
    }
    for &r in &a.rates {
        if !(r.is_finite() && r > 0.0 && r <= 100_000.0) {
            return Err(usage(format!("--rates: {r} is not in (0, 100000] Hz")));
        }
    }
    if a.agents.is_empty() || a.rates.is_empty() {
        return Err(usage("--agents and --rates need at least one value each"));
    }
    if !(a.seconds.is_finite() && a.seconds > 0.0) {
        return Err(usage("--seconds must be a positive number"));
    }
    check_common(&a.common)?;
    let _cpu_latency = cpu_latency(&a.common)?;
    let ts = pick(&a.common, REALTIME_TRANSPORTS)?;
    let mut machine = Machine::probe();
    clean_stale();
    prepare_out(&a.common)?;
    let rounds = a.common.rounds.unwrap_or(1);
    let mut points: Vec<(f64, usize, Vec<Summary>)> = Vec::new();
    let mut all = Vec::new();
    for &rate in &a.rates {
        for &n in &a.agents {
            let ticks = ((a.seconds * rate).round() as u64).max(1);
            let warmup = a
                .common
                .warmup
                .unwrap_or(((rate / 10.0).round() as u64).max(5));
            let spec = base_spec(
                &a.common,
                n,
                ticks,
                warmup,
                Mode::Realtime { rate_hz: rate },
            )?;
            let ms = suite::run_rounds(&ts, &spec, rounds, &mut progress);
            points.push((rate, n, report::summarize(&ms)));
            all.extend(ms);
        }
    }
    machine.finish();
    let v = json!({
        "command": command_line(),
        "kind": "realtime",
        "machine": machine,
        "seconds": a.seconds,
        "poll_us": a.common.poll_us,
        "runtime_poll_us": a.common.runtime_poll_us,
        "rounds": rounds,
        "points": points.iter().map(|(rate, n, rows)| json!({"rate_hz": rate, "n": n, "transports": rows})).collect::<Vec<_>>(),
    });
    save_json(&a.common, "realtime", &v)?;
    if a.common.json {
        println!("{v}");
    } else {
        println!("## Realtime mode\n");
        println!("`{}`\n", command_line());
        println!("Machine: {}\n", machine.line());
        println!(
            "{} s recorded per transport, rate and n. Every transport's plant keeps the runtime's schedule (sleep, wake 300 us early, or 100 us under SCHED_FIFO, spin; timer: that alone). Period jitter = |tick period - nominal period| over the ticks after each round's warm-up (all rounds' ticks together, for iceoryx2 from the plant's period log; for a build without one, whose report gives percentiles, the worst round's; the median of the rounds' p99s counts every transport alike); command latency = state published -> one agent's command in; command age = time of use - publication of the state the command answers (not reported by the runtime); a deadline miss = a tick whose commands were not all in when the next tick was due; CPU = all processes of the run (for iceoryx2 the supervisor too) over the recorded time, 2 cores = 200 %.\n",
            a.seconds
        );
        print!("{}", report::realtime_table(&points));
    }
    failures(&all)
}

fn record_cost(a: &RecordCostArgs) -> anyhow::Result<()> {
    for &n in &a.agents {
        check_n(n)?;
    }
    if a.agents.is_empty() || a.rounds == 0 || a.steps <= a.warmup {
        return Err(usage(
            "--agents, --rounds: at least one; --steps must exceed --warmup",
        ));
    }
    let mut machine = Machine::probe();
    let points = bench::record_cost::measure(&a.agents, a.rounds, a.steps, a.warmup, &a.encode)?;
    machine.finish();
    if a.json {
        let v = json!({
            "command": command_line(),
            "kind": "record-cost",
            "machine": machine,
            "rounds": a.rounds,
            "steps": a.steps,
            "warmup": a.warmup,
            "encode": a.encode,
            "points": points,
        });
        println!("{v}");
    } else {
        println!("## Recording every tick: the lockstep cycle with and without --record\n");
        println!("`{}`\n", command_line());
        println!("Machine: {}\n", machine.line());
        println!("{}", bench::record_cost::table(&points));
    }
    Ok(())
}

fn costs(a: &CostsArgs) -> anyhow::Result<()> {
    for &n in &a.agents {
        check_n(n)?;
    }
    if a.agents.is_empty() {
        return Err(usage("--agents: name at least one n"));
    }
    if a.reps < 100 {
        return Err(usage("--reps must be at least 100"));
    }
    let mut machine = Machine::probe();
    let mut all = Vec::new();
    for &n in &a.agents {
        all.push((n, bench::costs::measure(n, a.reps)?));
    }
    // The binding of a Python controller, or why it cannot be measured here.
    let python = transports::python::python();
    let binding: Result<Option<bench::costs::Binding>, String> = if a.binding_rounds == 0 {
        Ok(None)
    } else if let Some(reason) = transports::python::python_unavailable(
        &python,
        &transports::python::example("empty.py"),
        "formation_runtime",
    ) {
        Err(reason)
    } else {
        bench::costs::binding(
            &Runtime::this_bench(),
            &python,
            a.binding_n,
            a.binding_steps,
            a.binding_warmup,
            a.binding_rounds,
        )
        .map(Some)
        .map_err(|e| format!("{e:#}"))
    };
    machine.finish();
    if a.json {
        let v = json!({
            "command": command_line(),
            "kind": "costs",
            "machine": machine,
            "reps": a.reps,
            "points": all.iter().map(|(n, c)| json!({"n": n, "steps": c})).collect::<Vec<_>>(),
            "binding": match &binding {
                Ok(b) => json!(b),
                Err(reason) => json!({"unavailable": reason}),
            },
        });
        println!("{v}");
    } else {
        println!("## Cost of each step, one process, warm caches\n");
        println!("`{}`\n", command_line());
        println!("Machine: {}\n", machine.line());
        for (n, c) in &all {
            println!("{}", bench::costs::table(*n, c));
        }
        match &binding {
            Ok(Some(b)) => {
                println!("## A Python controller's binding, per call\n");
                println!("Python: `{}`\n", b.python);
                println!("{}", bench::costs::binding_table(b));
            }
            Ok(None) => {}
            Err(reason) => println!("A Python controller's binding: not measured: {reason}\n"),
        }
    }
    Ok(())
}
