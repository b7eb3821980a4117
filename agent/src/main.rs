//! `agent`, standalone: the same process `supervisor run` starts as `supervisor agent`.

use std::process::ExitCode;

use clap::Parser;

/// One agent process of a formation run.
#[derive(Debug, Parser)]
#[command(name = "agent", version, about, long_about = None)]
struct Cli {
    #[command(flatten)]
    args: agent::Args,
}

fn main() -> ExitCode {
    agent::main(Cli::parse().args)
}
