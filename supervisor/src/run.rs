//! `supervisor run`: the one command a user runs.
//!
//! Validates the scenario (a bad one exits 2 before any process starts), removes what crashed
//! runs left in shared memory ([`crate::sweep`]), picks the run's namespace, creates every
//! service with the run's limits, starts the plant and one agent process per agent (the
//! scenario goes to each on stdin), supervises them until the plant publishes its final state
//! ([`crate::supervise`]: restarts, fault injection, a plant that dies is resumed), stops and
//! reaps every child, removes the namespace from shared memory and reports. Ctrl-C (or
//! SIGTERM) stops the run early: the plant publishes its final state and the report still
//! comes.

use std::io::IsTerminal as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context as _, Result};
use clap::Args;
use scenario::{Setup, StatusLine};
use wire::{Namespace, signals};

use crate::faults::{ChaosSettings, Faults};
use crate::run_children::{Binaries, Program};
use crate::supervise::{
    ChildOptions, Recording, RestartRules, RunConfig, Timeouts, supervise, tls_files,
};
use recording::is_mcap;
use recording::record::{Encode, LiveServer, RecorderThread, start_live};
use recording::run_log::Recorder;
use scenario::ScenarioArgs;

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
    /// Microseconds the plant and agents poll (yielding the core) before blocking [default:
    /// 200, or 10 per agent when that is more].
    #[arg(long, value_name = "US", help_heading = "Run")]
    pub poll_us: Option<u64>,
    /// Have the plant write every tick's cycle time to FILE (ns, one line per tick, `-` for a
    /// tick whose commands were not all in). If the plant is restarted, FILE holds the first
    /// plant's ticks.
    #[arg(long, value_name = "FILE", help_heading = "Run")]
    pub cycle_log: Option<PathBuf>,
    /// Have the plant write every tick's period to FILE (ns from the previous tick's stamp to
    /// this one's, one line per tick, `-` for the first; a realtime tick is stamped when the
    /// plant's wait for it ended): the samples of `timing.period_jitter_us`. If the plant is
    /// restarted, FILE holds the first plant's ticks.
    #[arg(long, value_name = "FILE", help_heading = "Run")]
    pub period_log: Option<PathBuf>,
    /// Write a trajectory log to FILE, in the format its extension names: `.mcap` writes the
    /// recording `--record` writes, anything else JSON lines (`supervisor plot --out OUT.svg
    /// FILE` draws either).
    #[arg(long, value_name = "FILE", help_heading = "Run")]
    pub log: Option<PathBuf>,
    /// Record the whole run to FILE.mcap: every tick's step, the keyframes, the scene, the
    /// symmetry, the timing and the events, for Foxglove and for `supervisor replay FILE.mcap`.
    #[arg(long, value_name = "FILE.mcap", help_heading = "Run")]
    pub record: Option<PathBuf>,
    /// When the recording is encoded: `end` keeps the plant's records (the steps in the plant's
    /// step log in shared memory, about 40 bytes per agent and tick) and writes the file after
    /// the last tick, so that a lockstep run,
    /// which leaves no idle CPU, does not pay for it; `live` writes as the run goes; `auto` is
    /// `end` for lockstep and `live` for realtime.
    #[arg(long, value_enum, value_name = "WHEN", default_value_t = Encode::Auto, help_heading = "Run")]
    pub record_encode: Encode,
    /// Log every K-th tick (and the final state); in a recording, the scene, the symmetry and
    /// the timing every K-th tick (the steps are recorded every tick).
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
    /// The status line on stderr (how far the run is, its symmetry error, its cycle time):
    /// `auto` shows it when stderr is a terminal. `--live auto|always|never` says the same.
    #[arg(long, value_enum, value_name = "WHEN", default_value_t = StatusLine::Auto, help_heading = "Run")]
    pub status_line: StatusLine,
    /// Start every agent as EXE instead of this executable's own agent, with the agent's flags
    /// (`--id I --namespace NS --scenario -`, the scenario on stdin, FORMATION_TOKEN and
    /// FORMATION_INCARNATION in the environment; spares as `--namespace NS --scenario - --spare`,
    /// see `supervisor agent --help`): a wrapper (perf, valgrind, a fault of your own) that runs
    /// `supervisor agent "$@"`, or an agent of your own that keeps the contract.
    #[arg(long, value_name = "EXE", help_heading = "Run")]
    pub agent_exe: Option<PathBuf>,
}

/// Input the user can fix that is not a scenario field (exit code 2). It shows as the error it
/// wraps, with that error's causes (the OS's reason, say).
#[derive(Debug, thiserror::Error)]
#[error(transparent)]
pub struct BadInput(pub Box<dyn std::error::Error + Send + Sync>);

/// What the supervision loop needs of the scenario and the flags, in plain values: the one
/// place that reads the scenario's runtime fields.
fn config(args: &RunArgs, setup: &Setup) -> RunConfig {
    let s = &setup.scenario;
    RunConfig {
        mode: s.run.mode,
        rate_hz: s.run.rate_hz,
        steps: s.formation.steps,
        timeouts: Timeouts::from_ms(s.run.startup_timeout_ms, s.run.agent_timeout_ms),
        restart: RestartRules {
            policy: s.run.restart,
            max_restarts: s.run.max_restarts,
            backoff_ms: s.run.restart_backoff_ms,
            backoff_max_ms: s.run.restart_backoff_max_ms,
        },
        faults: Faults {
            kills: setup.kills.clone(),
            hangs: setup.hangs.clone(),
            kill_plant: s.run.kill_plant,
            chaos: s.run.chaos_kill_every_ms.map(|ms| ChaosSettings {
                every: Duration::from_millis(ms),
                seed: s.run.chaos_seed,
            }),
        },
        children: ChildOptions {
            scenario: s.clone(),
            poll_us: args.poll_us,
            cycle_log: args.cycle_log.clone(),
            period_log: args.period_log.clone(),
        },
        live: match s.run.live.as_ref().and_then(|l| l.status_line()) {
            Some(StatusLine::Always) => true,
            Some(StatusLine::Never) => false,
            Some(StatusLine::Auto) | None => match args.status_line {
                StatusLine::Always => true,
                StatusLine::Never => false,
                StatusLine::Auto => std::io::stderr().is_terminal(),
            },
        },
    }
}

/// The log and the recording the flags ask for, their files created (before any process
/// starts, so that a bad path costs nothing).
fn recording(args: &RunArgs, setup: &Setup, log: Option<&Path>) -> Result<Recording> {
    let bad = |e: anyhow::Error| BadInput(e.into());
    let mcap_path = match (&args.record, log.filter(|p| is_mcap(p))) {
        (Some(a), Some(b)) => {
            return Err(bad(anyhow::anyhow!(
                "--record {} and --log {}: give one recording, not two",
                a.display(),
                b.display()
            ))
            .into());
        }
        (Some(path), None) => {
            if !is_mcap(path) {
                return Err(bad(anyhow::anyhow!(
                    "--record {}: a recording is an MCAP file; name it FILE.mcap",
                    path.display()
                ))
                .into());
            }
            Some(path.as_path())
        }
        (None, path) => path,
    };
    let log = match log.filter(|p| !is_mcap(p)) {
        Some(path) => {
            Some(Recorder::create(path, setup, args.log_every).map_err(|e| bad(e.into()))?)
        }
        None => None,
    };
    let live = match setup.scenario.run.live.as_ref().and_then(|l| l.address()) {
        Some((host, port)) => Some(start_live(host, port).map_err(|e| bad(e.into()))?),
        None => None,
    };
    let mcap = match (mcap_path, &live) {
        (None, None) => None,
        (path, live) => Some(
            RecorderThread::create(
                path,
                setup,
                args.log_every,
                args.record_encode,
                live.as_ref().map(LiveServer::feed),
            )
            .map_err(|e| bad(e.into()))?,
        ),
    };
    Ok(Recording::new(log, mcap, live, args.log_every))
}

/// The hosts' link, checked before anything starts: over TLS the certificates (a bad file is
/// named, exit 2); in plain TCP on an address other than loopback, a warning of what that
/// exposes and how to close it.
fn check_link(setup: &Setup) -> Result<()> {
    let plan = &setup.hosts;
    let Some(listen) = plan.listen else {
        return Ok(());
    };
    if let Some(files) = &plan.tls {
        bridge::tls::check(&tls_files(files), bridge::config::Side::Listen)
            .map_err(|e| BadInput(format!("tls: {e}").into()))?;
    } else if !listen.is_loopback() {
        let host = plan.hosts.first().map_or("far", |h| h.name.as_str());
        let names: Vec<&str> = std::iter::once("plant")
            .chain(plan.hosts.iter().map(|h| h.name.as_str()))
            .collect();
        eprintln!(
            "warning: listening on {listen} without TLS: anyone who can reach it can join as \
             one of this run's hosts (`supervisor join --connect {listen} --host {host}`), be \
             given its agents or wait as the standby that takes over when the host goes, and \
             read the incarnation tokens that guard the agents' command boards; the ticks \
             cross in clear text. To have every host prove its name: `supervisor certs --out \
             certs --hosts {}`, then `--listen tls/{} --tls-ca certs/ca.pem --tls-cert \
             certs/plant.pem --tls-key certs/plant.key` here and `--connect tls/{} --tls-ca \
             certs/ca.pem --tls-cert certs/{host}.pem --tls-key certs/{host}.key` on each \
             join (with its own host's files)",
            names.join(","),
            listen.addr,
            listen.addr
        );
    }
    Ok(())
}

pub fn run(args: &RunArgs) -> Result<()> {
    let setup = args.scenario.setup()?;
    check_link(&setup)?;
    crate::run_children::raise_open_files(setup.formation.n(), setup.scenario.run.spares);
    // A realtime run that the machine does not permit is refused before any process starts.
    let sched = setup.scenario.run.sched;
    if let Some(priority) = sched.fifo_priority() {
        platform::sched::check_realtime(priority)
            .map_err(|e| BadInput(format!("sched {sched}: {e}").into()))?;
    }
    // Held until the run's report is out; the kernel drops it however the supervisor ends.
    let _cpu_latency = setup
        .scenario
        .run
        .cpu_latency_us
        .map(platform::power::CpuLatencyRequest::new)
        .transpose()
        .map_err(|e| BadInput(format!("cpu_latency_us: {e}").into()))?;
    if let Some(out) = &args.plot {
        recording::plot::ImageFormat::from_path(out).map_err(|e| BadInput(e.into()))?;
    }
    // The plant writes the per-tick logs; a path it cannot create is refused before it starts.
    for (path, what) in [
        (&args.cycle_log, "cycle log"),
        (&args.period_log, "period log"),
    ] {
        if let Some(path) = path {
            std::fs::File::create(path)
                .with_context(|| format!("cannot create the {what} {}", path.display()))
                .map_err(|e| BadInput(e.into()))?;
        }
    }
    // `--plot` without `--log` logs to a temporary file.
    let temporary_log = (args.plot.is_some() && args.log.is_none())
        .then(|| std::env::temp_dir().join(format!("formation-run-{}.jsonl", std::process::id())));
    let log_path = args.log.as_ref().or(temporary_log.as_ref());
    let namespace = args.namespace.clone().unwrap_or_else(Namespace::unique);
    // The children spread over the CPUs the supervisor has now, in both modes: a spare starts
    // pinned off the plant's CPU, and its agent's CPU is among them.
    if let Ok(cpus) = wire::affinity::allowed_cpus() {
        crate::run_children::spread_children_over(&cpus);
    }
    // Unless FORMATION_CPU_PIN says otherwise, a realtime run whose agents fit one CPU runs
    // them on the plant's (see `wire::affinity`); a bad value is refused before anything starts.
    let realtime = setup.scenario.run.mode == scenario::Mode::Realtime;
    let period = realtime.then(|| {
        std::time::Duration::try_from_secs_f64(1.0 / setup.scenario.run.rate_hz)
            .unwrap_or(std::time::Duration::MAX)
    });
    let run = &setup.scenario.run;
    let agents_fifo = run.sched_agents && !run.sched.is_other();
    let placement = wire::affinity::Placement::of_run(setup.formation.n(), period, agents_fifo)
        .map_err(|e| BadInput(e.into()))?;
    crate::run_children::place_children(placement);
    // Realtime, before any thread starts (they inherit it): the supervisor's work stays off
    // the plant's CPU, whose ticks are due at set times. In lockstep it is left to the
    // scheduler: pinned, it started 1024 agents in 9 s instead of 6.
    if realtime {
        wire::affinity::place_off_plant(&namespace).map_err(|e| BadInput(e.into()))?;
    }
    let recording = recording(args, &setup, log_path.map(PathBuf::as_path))?;
    let mut binaries = Binaries::own()?;
    let controller = crate::run_children::controller::program(&setup.scenario.run.controller)
        .map_err(|e| BadInput(e.into()))?;
    match (&args.agent_exe, controller) {
        (Some(_), Some(_)) => {
            return Err(BadInput(
                "give --controller or --agent-exe, not both (a wrapper given as --agent-exe \
                 can exec the controller itself)"
                    .into(),
            )
            .into());
        }
        (Some(exe), None) => {
            binaries.agent = Program::at(exe).map_err(|e| BadInput(e.into()))?;
        }
        (None, Some(program)) => binaries.agent = program,
        (None, None) => {}
    }
    wire::init_logging();
    let swept = crate::sweep::sweep(&namespace);
    if swept.namespaces > 0 {
        eprintln!(
            "note: cleaned what {} crashed run(s) left in shared memory ({} dead nodes, {} files)",
            swept.namespaces, swept.dead_nodes, swept.files
        );
    }
    signals::install_stop_handler()?;
    let outcome = supervise(
        &config(args, &setup),
        &setup,
        &binaries,
        &namespace,
        recording,
    );
    // Every port of the supervisor is gone by now; remove what the run left in shared memory.
    if let Err(e) = namespace.cleanup() {
        eprintln!("warning: cannot remove the run's files from shared memory: {e}");
    }
    let report = outcome;
    let plotted = match (&report, &args.plot, log_path) {
        (Ok(_), Some(out), Some(log)) => Some(
            recording::plot::plot_log(log, out)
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
            eprintln!("note: plot written to {}", out.display());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;
    use scenario::{Mode, RestartPolicy, TickFault};

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        run: RunArgs,
    }

    fn config_of(flags: &[&str]) -> RunConfig {
        let cli = Cli::try_parse_from(std::iter::once("run").chain(flags.iter().copied())).unwrap();
        config(&cli.run, &cli.run.scenario.setup().unwrap())
    }

    #[test]
    fn every_runtime_field_and_flag_reaches_the_loop() {
        let c = config_of(&[
            "--n",
            "4",
            "--mode",
            "realtime",
            "--rate-hz",
            "250",
            "--steps",
            "77",
            "--agent-timeout-ms",
            "30",
            "--startup-timeout-ms",
            "900",
            "--restart",
            "always",
            "--max-restarts",
            "5",
            "--restart-backoff-ms",
            "7",
            "--restart-backoff-max-ms",
            "70",
            "--kill",
            "2@10",
            "--hang",
            "4@20",
            "--kill-plant",
            "30",
            "--chaos-kill-every",
            "15",
            "--chaos-seed",
            "9",
            "--poll-us",
            "33",
            "--cycle-log",
            "/tmp/c.txt",
            "--status-line",
            "always",
        ]);
        assert_eq!((c.mode, c.rate_hz, c.steps), (Mode::Realtime, 250.0, 77));
        assert_eq!(c.nominal_period_ns(), Some(4e6));
        assert_eq!(
            c.timeouts,
            Timeouts {
                startup_ns: 900_000_000,
                hang_ns: 30_000_000
            }
        );
        assert_eq!(
            c.restart,
            RestartRules {
                policy: RestartPolicy::Always,
                max_restarts: 5,
                backoff_ms: 7,
                backoff_max_ms: 70
            }
        );
        let f = &c.faults;
        assert_eq!(
            f.kills,
            [TickFault {
                agent: 1,
                tick: 10,
                outage: None
            }]
        );
        assert_eq!(
            f.hangs,
            [TickFault {
                agent: 3,
                tick: 20,
                outage: None
            }]
        );
        assert_eq!(f.kill_plant, Some(30));
        assert_eq!(
            f.chaos,
            Some(ChaosSettings {
                every: Duration::from_millis(15),
                seed: 9
            })
        );
        assert_eq!(c.children.poll_us, Some(33));
        assert_eq!(
            c.children.cycle_log.as_deref(),
            Some(std::path::Path::new("/tmp/c.txt"))
        );
        assert_eq!(c.children.scenario.formation.n, 4);
        assert!(c.live);
    }

    #[test]
    fn by_default_the_run_is_lockstep_without_faults() {
        let c = config_of(&["--live", "never"]);
        assert!(c.lockstep());
        assert_eq!(c.nominal_period_ns(), None);
        assert_eq!(c.faults, Faults::default());
        assert_eq!(c.children.cycle_log, None);
        assert!(!c.live);
        assert!(config_of(&["--live", "always"]).live);
        assert!(!config_of(&["--status-line", "always", "--live", "never"]).live);
        assert!(config_of(&["--live", "never", "--live", "always"]).live);
    }

    #[test]
    fn the_log_s_format_follows_its_extension_and_one_recording_is_asked_at_most() {
        let dir = std::env::temp_dir().join(format!("run-rec-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = |name: &str| dir.join(name).display().to_string();
        let recording_of = |flags: &[String]| {
            let cli =
                Cli::try_parse_from(["run".to_string()].into_iter().chain(flags.iter().cloned()))
                    .unwrap();
            let setup = cli.run.scenario.setup().unwrap();
            recording(&cli.run, &setup, cli.run.log.as_deref())
        };
        let both = recording_of(&[
            "--log".into(),
            path("a.jsonl"),
            "--record".into(),
            path("b.mcap"),
        ])
        .unwrap();
        assert!(both.log.is_some() && both.mcap.is_some());
        assert_eq!(both.every, Some(10));
        let by_extension = recording_of(&["--log".into(), path("c.MCAP")]).unwrap();
        assert!(by_extension.log.is_none() && by_extension.mcap.is_some());
        let two = recording_of(&[
            "--log".into(),
            path("d.mcap"),
            "--record".into(),
            path("e.mcap"),
        ]);
        assert!(
            two.err()
                .unwrap()
                .to_string()
                .contains("give one recording")
        );
        let not_mcap = recording_of(&["--record".into(), path("f.jsonl")]);
        assert!(
            not_mcap
                .err()
                .unwrap()
                .to_string()
                .contains("name it FILE.mcap")
        );
        assert!(recording_of(&[]).unwrap().every.is_none());
        std::fs::remove_dir_all(&dir).ok();
    }
}
