//! `supervisor run`: the one command a user runs.
//!
//! Validates the scenario (a bad one exits 2 before any process starts), picks the run's
//! namespace, creates every service with the run's limits, starts the plant and one agent
//! process per agent (the scenario goes to each on stdin), watches the state and the plant's
//! telemetry until the plant publishes its final state, stops and reaps every child, removes
//! the namespace from shared memory and reports. Ctrl-C (or SIGTERM) stops the run early: the
//! plant publishes its final state and the report still comes.

use std::io::{IsTerminal as _, Write as _};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, bail};
use clap::{Args, ValueEnum};
use formation::{Mode, Setup, Vector2, analysis};
use supervisor::trajlog::LogMeter;
use wire::services::{StateSubscriber, TelemetrySubscriber};
use wire::{Bus, Limits, Namespace, ReceiveError, signals};

use crate::cli::ScenarioArgs;
use crate::run_children::{Binaries, Children, Role};
use crate::run_log::Recorder;
use crate::run_report::{
    AgentReport, FaultReport, Percentiles, Report, SymmetryReport, TheoryReport, TimingReport,
    TimingStats,
};

#[derive(Debug, Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Print exactly one JSON report on stdout instead of the summary (logs go to stderr).
    #[arg(long)]
    pub json: bool,
    /// Namespace of the run (`[a-z0-9]`, at most 40); default: a fresh one.
    #[arg(long, value_name = "NAME", help_heading = "Run")]
    pub namespace: Option<Namespace>,
    /// Microseconds the plant and agents poll (yielding the core) before blocking on an event.
    #[arg(long, value_name = "US", default_value_t = 200, help_heading = "Run")]
    pub poll_us: u64,
    /// Have the plant write every tick's cycle time to FILE (ns, one line per tick, `-` for a
    /// tick whose commands were not all in).
    #[arg(long, value_name = "FILE", help_heading = "Run")]
    pub cycle_log: Option<PathBuf>,
    /// Write a trajectory log to FILE (JSON lines; `supervisor plot --out OUT.svg FILE` draws it).
    #[arg(long, value_name = "FILE", help_heading = "Run")]
    pub log: Option<PathBuf>,
    /// Log every K-th tick (and the final state).
    #[arg(
        long,
        value_name = "K",
        default_value_t = 10,
        value_parser = clap::value_parser!(u64).range(1..),
        help_heading = "Run"
    )]
    pub log_every: u64,
    /// After the run, draw the trajectory to FILE (.svg or .png; like `supervisor plot`). Without
    /// `--log`, the trajectory is logged to a temporary file that is removed afterwards.
    #[arg(long, value_name = "FILE", help_heading = "Run")]
    pub plot: Option<PathBuf>,
    /// The live status line on stderr: `auto` shows it when stderr is a terminal.
    #[arg(long, value_enum, default_value_t = Live::Auto, help_heading = "Run")]
    pub live: Live,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Live {
    Auto,
    Always,
    Never,
}

/// Input the user can fix that is not a scenario field (exit code 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BadInput(pub String);

/// How long a stopped plant may take to publish its final state before it is killed.
const PLANT_STOP_GRACE: Duration = Duration::from_secs(5);
/// How long children may take to exit on their own at the end, and again after SIGTERM.
const EXIT_GRACE: Duration = Duration::from_secs(2);
/// The supervisor's loop period (telemetry and state are drained this often).
const LOOP_PERIOD: Duration = Duration::from_millis(2);
/// Children are polled for their exit this often.
const CHILD_POLL: Duration = Duration::from_millis(20);
/// The live line is redrawn this often.
const LIVE_PERIOD: Duration = Duration::from_millis(200);

/// What the supervisor saw of the state.
struct Watch {
    /// The newest positions, `x_1, y_1, ...`.
    p: Vec<f64>,
    tick: u64,
    t: f64,
    seen: bool,
    final_seen: bool,
    stopped: bool,
}

impl Watch {
    fn drain(&mut self, sub: &StateSubscriber) -> Result<(), ReceiveError> {
        while let Some(sample) = sub
            .receive()
            .map_err(|e| ReceiveError::new(wire::services::STATE, e))?
        {
            let h = sample.user_header();
            let payload = sample.payload();
            if payload.len() != self.p.len() {
                continue;
            }
            self.p.copy_from_slice(payload);
            self.tick = h.tick;
            self.t = h.t;
            self.seen = true;
            if h.is_final() {
                self.final_seen = true;
                self.stopped = h.is_stopped();
            }
        }
        Ok(())
    }

    fn points(&self) -> Vec<Vector2<f64>> {
        self.p
            .chunks_exact(2)
            .map(|xy| Vector2::new(xy[0], xy[1]))
            .collect()
    }
}

fn drain_telemetry(sub: &TelemetrySubscriber, stats: &mut TimingStats) -> Result<(), ReceiveError> {
    while let Some(sample) = sub
        .receive()
        .map_err(|e| ReceiveError::new(wire::services::TELEMETRY, e))?
    {
        stats.record(sample.user_header(), sample.payload());
    }
    Ok(())
}

pub fn run(args: &RunArgs) -> Result<()> {
    let setup = args.scenario.setup()?;
    if let Some(out) = &args.plot {
        supervisor::plot::ImageFormat::from_path(out).map_err(|e| BadInput(e.to_string()))?;
    }
    // `--plot` without `--log` logs to a temporary file.
    let temporary_log = (args.plot.is_some() && args.log.is_none()).then(|| {
        std::env::temp_dir().join(format!("formation-run-{}.jsonl", std::process::id()))
    });
    let log_path = args.log.as_ref().or(temporary_log.as_ref());
    let recorder = match log_path {
        Some(path) => Some(
            Recorder::create(path, &setup, args.log_every).map_err(|e| BadInput(e.to_string()))?,
        ),
        None => None,
    };
    let binaries = Binaries::locate()?;
    let sc = &setup.scenario;
    if !setup.kills.is_empty()
        || !setup.hangs.is_empty()
        || sc.chaos_kill_every_ms.is_some()
        || sc.kill_plant.is_some()
    {
        eprintln!(
            "supervisor: warning: fault injection (kill, hang, chaos_kill_every_ms, kill_plant) \
             is not carried out by this runtime yet; running without it"
        );
    }
    let namespace = args.namespace.clone().unwrap_or_else(Namespace::unique);
    wire::init_logging();
    signals::install_stop_handler()?;
    let scenario_text = toml::to_string(&setup.scenario)
        .context("cannot serialize the scenario for the children")?;

    let outcome = supervise(
        args,
        &setup,
        &binaries,
        &namespace,
        &scenario_text,
        recorder,
    );
    // Every port of the supervisor is gone by now; remove what the run left in shared memory.
    if let Err(e) = namespace.cleanup() {
        eprintln!("supervisor: warning: {e}");
    }
    let report = outcome;
    let plotted = match (&report, &args.plot, log_path) {
        (Ok(_), Some(out), Some(log)) => Some(
            supervisor::plot::plot_log(log, out)
                .with_context(|| format!("cannot draw the plot {}", out.display())),
        ),
        _ => None,
    };
    if let Some(path) = &temporary_log {
        std::fs::remove_file(path).ok();
    }
    let report = report?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        report.print_summary();
    }
    if let Some(plotted) = plotted {
        plotted?;
        if let Some(out) = &args.plot {
            eprintln!("supervisor: plot written to {}", out.display());
        }
    }
    Ok(())
}

/// Runs the children and builds the report. Every child is reaped before this returns.
fn supervise(
    args: &RunArgs,
    setup: &Setup,
    binaries: &Binaries,
    namespace: &Namespace,
    scenario_text: &str,
    mut recorder: Option<Recorder>,
) -> Result<Report> {
    let n = setup.formation.n();
    let s = &setup.scenario;
    let bus = Bus::open(namespace, "supervisor", Limits::for_n(n))?;
    let services = bus.create_all()?;
    let state_sub = bus.state_subscriber(&services.state)?;
    let telemetry_sub = bus.telemetry_subscriber(&services.telemetry)?;
    let record_sub = match &recorder {
        Some(_) => Some(bus.record_subscriber(&bus.record_service()?)?),
        None => None,
    };
    let mut stats = TimingStats::new(n)?;
    let mut watch = Watch {
        p: setup.initial.iter().flat_map(|p| [p.x, p.y]).collect(),
        tick: 0,
        t: 0.0,
        seen: false,
        final_seen: false,
        stopped: false,
    };

    let mut children = Children::default();
    let common = |extra: &[String]| -> Vec<String> {
        let mut v = vec![
            "--namespace".to_string(),
            namespace.name().to_string(),
            "--scenario".to_string(),
            "-".to_string(),
            "--poll-us".to_string(),
            args.poll_us.to_string(),
        ];
        v.extend_from_slice(extra);
        v
    };
    let mut plant_args = Vec::new();
    if let Some(path) = &args.cycle_log {
        plant_args.push("--cycle-log".to_string());
        plant_args.push(path.display().to_string());
    }
    if let Some(r) = &recorder {
        plant_args.push("--record-every".to_string());
        plant_args.push(r.every().to_string());
    }
    children.start(
        Role::Plant,
        &binaries.plant,
        &common(&plant_args),
        scenario_text,
    )?;
    for i in 0..n {
        children.start(
            Role::Agent(i),
            &binaries.agent,
            &common(&["--id".to_string(), (i + 1).to_string()]),
            scenario_text,
        )?;
    }

    let live = match args.live {
        Live::Always => true,
        Live::Never => false,
        Live::Auto => std::io::stderr().is_terminal(),
    };
    let mut meter = LogMeter::new(&setup.formation);
    let mut last_child_poll = Instant::now();
    let mut last_live: Option<Instant> = None;
    let mut stop_sent: Option<Instant> = None;
    let mut plant_exit = None;
    let mut early_exits = 0usize;
    while plant_exit.is_none() {
        drain_telemetry(&telemetry_sub, &mut stats)?;
        watch.drain(&state_sub)?;
        if let (Some(r), Some(sub)) = (&mut recorder, &record_sub) {
            r.drain(sub)?;
        }
        if last_child_poll.elapsed() >= CHILD_POLL {
            last_child_poll = Instant::now();
            for (role, status) in children.poll() {
                match role {
                    Role::Plant => plant_exit = Some(status),
                    Role::Agent(_) if !watch.final_seen && stop_sent.is_none() => {
                        early_exits += 1;
                        eprintln!("supervisor: {role} exited before the end ({status})");
                    }
                    Role::Agent(_) => {}
                }
            }
        }
        if signals::stop_requested() && stop_sent.is_none() {
            children.signal(Role::Plant, libc::SIGTERM);
            stop_sent = Some(Instant::now());
        }
        if stop_sent.is_some_and(|t| t.elapsed() > PLANT_STOP_GRACE) {
            children.signal(Role::Plant, libc::SIGKILL);
        }
        if live && last_live.is_none_or(|t| t.elapsed() >= LIVE_PERIOD) {
            last_live = Some(Instant::now());
            let cnv = meter.measure(watch.t, &watch.points()).0.cnv_full;
            let cycle = stats
                .cycle_p99_us()
                .map_or("-".to_string(), |us| format!("{us:.0} us"));
            eprint!(
                "\r\x1b[Ktick {}/{}  t {:.2}  cnv_full {:.2e}  cycle p99 {}  agents {}/{}",
                watch.tick,
                s.steps,
                watch.t,
                cnv,
                cycle,
                children.agents_alive(),
                n
            );
            std::io::stderr().flush().ok();
        }
        if plant_exit.is_none() {
            std::thread::sleep(LOOP_PERIOD);
        }
    }
    if live {
        eprint!("\r\x1b[K");
    }
    // The plant is gone: take what it left in the buffers, then let the agents finish.
    drain_telemetry(&telemetry_sub, &mut stats)?;
    watch.drain(&state_sub)?;
    if let (Some(r), Some(sub)) = (&mut recorder, &record_sub) {
        r.drain(sub)?;
    }
    children.shutdown(EXIT_GRACE);
    let plant_status = plant_exit.context("the plant's exit status is unknown")?;
    if !watch.final_seen && stop_sent.is_some() && !watch.seen {
        bail!("stopped before the first tick");
    }
    if !plant_status.success() || !watch.final_seen {
        bail!(
            "the plant ended without its final state ({plant_status}); last tick seen: {}",
            watch.tick
        );
    }
    if early_exits > 0 {
        eprintln!("supervisor: {early_exits} agent(s) exited before the end of the run");
    }
    if let Some(r) = recorder {
        if r.lost > 0 {
            eprintln!(
                "supervisor: warning: {} trajectory records were lost (the log has gaps)",
                r.lost
            );
        }
        r.finish()?;
    }

    let report = build_report(setup, namespace, &watch, &stats, &children, &mut meter)?;
    drop(children);
    drop((state_sub, telemetry_sub, record_sub, services, bus));
    Ok(report)
}

fn build_report(
    setup: &Setup,
    namespace: &Namespace,
    watch: &Watch,
    stats: &TimingStats,
    children: &Children,
    meter: &mut LogMeter,
) -> Result<Report> {
    let f = &setup.formation;
    let s = &setup.scenario;
    let n = f.n();
    let final_points = watch.points();
    let (sym_final, _) = meter.measure(watch.t, &final_points);
    let (sym_initial, _) = meter.measure(0.0, &setup.initial);
    let cnv_reduction = if sym_initial.cnv_full > 0.0 {
        sym_final.cnv_full / sym_initial.cnv_full
    } else {
        0.0
    };
    let steady_state = analysis::steady_state(f, &setup.initial)
        .map(|(p, _)| p.iter().map(|v| [v.x, v.y]).collect());
    let last = stats.last.unwrap_or_default();
    let nominal_ns = (s.mode == Mode::Realtime).then(|| 1e9 / s.rate_hz);
    let jitter = stats.jitter(nominal_ns)?;
    let ticks = watch.tick;
    let wall_s = {
        let first = stats.first_published_ns;
        match first {
            Some(first) if last.published_ns > first => (last.published_ns - first) as f64 / 1e9,
            _ => 0.0,
        }
    };
    let agents = (0..n)
        .map(|i| AgentReport {
            id: i + 1,
            pid: children.get(Role::Agent(i)).map_or(0, |c| c.pid),
            restarts: 0,
            commands: stats.commands.get(i).copied().unwrap_or(0),
        })
        .collect();
    Ok(Report {
        n,
        law: f.law().name().to_string(),
        mode: s.mode.name().to_string(),
        ticks,
        t: watch.t,
        stopped: watch.stopped,
        namespace: namespace.name().to_string(),
        final_positions: final_points.iter().map(|v| [v.x, v.y]).collect(),
        steady_state,
        symmetry: SymmetryReport {
            edge_max: sym_final.edge_max,
            self_max: sym_final.self_max,
            cnv_full: sym_final.cnv_full,
            cnv_reduction,
        },
        theory: TheoryReport {
            null_dim: setup.spectrum.null_dim,
            lambda_min: setup.spectrum.lambda_min,
            lambda_max: setup.spectrum.lambda_max,
            dt_max: setup.spectrum.dt_max(),
        },
        timing: TimingReport {
            cycle_us: Percentiles::of(&stats.cycle),
            period_jitter_us: Percentiles::of(&jitter),
            command_latency_us: Percentiles::of(&stats.latency),
            degraded_ticks: last.degraded_ticks_total,
            deadline_misses: last.deadline_misses_total,
            stale_commands: last.stale_total,
            wall_s,
            ticks_per_s: if wall_s > 0.0 {
                ticks as f64 / wall_s
            } else {
                0.0
            },
            telemetry_lost: stats.lost,
        },
        agents,
        faults: FaultReport {
            killed: 0,
            restarted: 0,
            rejected_commands: last.rejected_total,
        },
    })
}

#[cfg(test)]
mod tests {
    use formation::Scenario;

    /// The children get the scenario as TOML: it must come back exactly.
    #[test]
    fn scenarios_survive_the_trip_to_the_children() {
        let mut s = Scenario {
            n: 5,
            dt: 0.1 / 3.0,
            phi0: std::f64::consts::PI * 0.75,
            initial: Some(vec![
                [0.1, -1.0 / 3.0],
                [1e-17, 2.5],
                [-3.0, 4.0],
                [5.0, 6.0],
                [7.123456789012345, -8.0],
            ]),
            ..Scenario::default()
        };
        s.kill.push("2@10".into());
        let text = toml::to_string(&s).unwrap();
        let back = Scenario::from_toml(&text).unwrap();
        assert_eq!(back, s);
        let default = Scenario::default();
        let back = Scenario::from_toml(&toml::to_string(&default).unwrap()).unwrap();
        assert_eq!(back, default);
    }
}
