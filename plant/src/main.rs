//! `plant`, standalone: the same process `supervisor run` starts as `supervisor plant`.

use std::process::ExitCode;

use clap::Parser;

/// The plant process of a formation run: owns the state, publishes it every tick and integrates
/// the agents' commands (lockstep or realtime, as the scenario says).
#[derive(Debug, Parser)]
#[command(name = "plant", version, about, long_about = None)]
struct Cli {
    #[command(flatten)]
    args: plant::Args,
}

fn main() -> ExitCode {
    plant::main(Cli::parse().args)
}
