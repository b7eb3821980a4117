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

use std::path::PathBuf;

use anyhow::{Context as _, Result};
use clap::{Args, ValueEnum};
use wire::{Namespace, signals};

use crate::cli::ScenarioArgs;
use crate::run_children::Binaries;
use crate::run_log::Recorder;
use crate::supervise::supervise;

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

pub fn run(args: &RunArgs) -> Result<()> {
    let setup = args.scenario.setup()?;
    if let Some(out) = &args.plot {
        crate::plot::ImageFormat::from_path(out).map_err(|e| BadInput(e.to_string()))?;
    }
    // `--plot` without `--log` logs to a temporary file.
    let temporary_log = (args.plot.is_some() && args.log.is_none())
        .then(|| std::env::temp_dir().join(format!("formation-run-{}.jsonl", std::process::id())));
    let log_path = args.log.as_ref().or(temporary_log.as_ref());
    let recorder = match log_path {
        Some(path) => Some(
            Recorder::create(path, &setup, args.log_every).map_err(|e| BadInput(e.to_string()))?,
        ),
        None => None,
    };
    let binaries = Binaries::own()?;
    let namespace = args.namespace.clone().unwrap_or_else(Namespace::unique);
    wire::init_logging();
    let swept = crate::sweep::sweep(&namespace);
    if swept.namespaces > 0 {
        eprintln!(
            "supervisor: cleaned what {} crashed run(s) left in shared memory ({} dead nodes, {} \
             files)",
            swept.namespaces, swept.dead_nodes, swept.files
        );
    }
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
            crate::plot::plot_log(log, out)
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
