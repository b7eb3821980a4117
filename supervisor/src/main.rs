//! `supervisor`: the one command a user runs (see the library for what it holds).

use std::process::ExitCode;

use clap::Parser as _;

fn main() -> ExitCode {
    supervisor::main(supervisor::Cli::parse())
}
