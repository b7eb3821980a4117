//! `supervisor`: the one command a user runs.

mod analyze;
mod cli;
mod faults;
mod run;
mod run_children;
mod run_log;
mod run_report;
mod supervise;
mod sweep;

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use formation::ScenarioError;
use supervisor::plot;

/// Symmetry-based formation control of a robot swarm, run as real OS processes over shared memory.
#[derive(Debug, Parser)]
#[command(version, about, long_about = None)]
struct Cli {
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
    Plot(plot::PlotArgs),
}

/// Exit code for input the user can fix (bad scenario, bad flag).
const EXIT_BAD_INPUT: u8 = 2;

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Run(args) => run::run(args),
        Command::Analyze(args) => analyze::run(args),
        Command::Plot(args) => plot::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            if e.downcast_ref::<ScenarioError>().is_some()
                || e.downcast_ref::<run::BadInput>().is_some()
                || e.downcast_ref::<plot::PlotError>()
                    .is_some_and(plot::PlotError::is_bad_input)
            {
                ExitCode::from(EXIT_BAD_INPUT)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
