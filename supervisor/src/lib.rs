//! `supervisor`: the one command a user runs, and the plant and agent processes it starts.
//!
//! One executable holds the whole runtime: `supervisor run` starts the plant as `supervisor
//! plant ...` and every agent as `supervisor agent ...`, through its own executable, so that an
//! installed `supervisor` needs nothing beside it. Each of them is still its own OS process.
//! The `plant` and `agent` crates keep thin binaries of their own for standalone use.
//!
//! The supervisor starts, watches and reports on a run (`run`, and `join` on another host);
//! what a run leaves besides its report (the recording, its replay and live view, the
//! trajectory log and its plots) is the `recording` crate's, which `replay` and `plot` call.
//!
//! The parts other crates and tests read too: the report of a run and its JSON keys
//! ([`report`]), and [`main`] with its [`Cli`], which the bench embeds.

mod analyze;
mod certs;
mod faults;
mod join;
pub mod report;
mod run;
mod run_children;
mod run_report;
mod supervise;
mod sweep;

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use scenario::ScenarioError;

/// Symmetry-based formation control of a robot swarm, run as real OS processes over shared memory.
#[derive(Debug, Parser)]
#[command(name = "supervisor", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run a scenario: start the plant and one process per agent over shared memory, watch the
    /// symmetry error and the timing, and report (flags override the scenario file's fields).
    Run(Box<run::RunArgs>),
    /// Print what the theory says of a scenario: spectrum, Euler limit, closed-form steady state.
    Analyze(Box<analyze::AnalyzeArgs>),
    /// Draw a trajectory log: the agents' paths, the final formation with its mirror lines, and
    /// the symmetry error against time beside the predicted rate.
    Plot(recording::plot::PlotArgs),
    /// Recompute a recording (`run --record FILE.mcap`) bit for bit from its keyframes and
    /// steps, and check every recorded position; `--resim` recomputes the commands from the
    /// law too, `--agent I` replays one agent. Exit 0: match; 1: mismatch; 2: not a recording
    /// or incomplete.
    Replay(recording::replay::ReplayArgs),
    /// Write a CA and a certificate and key per host (`--hosts plant,far,near`) into DIR, for
    /// `--listen tls/ADDR:PORT` and `join --connect tls/ADDR:PORT` with `--tls-ca`,
    /// `--tls-cert`, `--tls-key`: every host then proves its name to the others.
    Certs(certs::CertsArgs),
    /// Be a second host of a run: connect to it, run the agents it gives this host (in a
    /// namespace of this host's) and relay their ticks over Zenoh, until the run ends.
    Join(join::JoinArgs),
    /// The plant process of a run (started by `supervisor run`).
    #[command(hide = true)]
    Plant(plant::Args),
    /// One agent process of a run (started by `supervisor run`).
    #[command(hide = true)]
    Agent(agent::Args),
}

/// Exit code for input the user can fix (bad scenario, bad flag).
const EXIT_BAD_INPUT: u8 = 2;

/// Names the process after its role (what `ps` and `top` show), as the standalone binaries are.
fn name_process(name: &str) {
    // Cosmetic: a kernel without /proc/self/comm leaves the executable's name.
    std::fs::write("/proc/self/comm", name).ok();
}

/// How `replay --resim` starts a controller of one's own: as a run's agents would run it,
/// checked the same way.
fn controller_programs(
    spec: &scenario::ControllerSpec,
) -> Result<Option<recording::replay::ControllerCommand>, String> {
    match run_children::controller::program(spec) {
        Ok(None) => Ok(None),
        Ok(Some(program)) => Ok(Some(Box::new(move || program.command()))),
        Err(e) => Err(e.to_string()),
    }
}

/// Runs the command `cli` names; the exit code says how it ended (2: bad input).
pub fn main(cli: Cli) -> ExitCode {
    // Before anything of iceoryx2 runs: its log in the runtime's words.
    wire::init_logging();
    let result = match cli.command {
        Command::Run(args) => run::run(&args),
        Command::Analyze(args) => analyze::run(&args),
        Command::Plot(args) => recording::plot::run(&args).map_err(Into::into),
        Command::Replay(args) => return recording::replay::main(&args, &controller_programs),
        Command::Certs(args) => certs::run(&args),
        Command::Join(args) => {
            name_process("join");
            join::join(&args)
        }
        Command::Plant(args) => {
            name_process("plant");
            return plant::main(args);
        }
        Command::Agent(args) => {
            name_process("agent");
            return agent::main(args);
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            if e.downcast_ref::<ScenarioError>().is_some()
                || e.downcast_ref::<run::BadInput>().is_some()
                || e.downcast_ref::<recording::plot::PlotError>()
                    .is_some_and(recording::plot::PlotError::is_bad_input)
            {
                ExitCode::from(EXIT_BAD_INPUT)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
