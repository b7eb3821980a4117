//! Where a build of the runtime is, and how to start its processes.
//!
//! The bench carries the runtime in its own executable: `bench plant ...`, `bench agent ...` and
//! `bench supervisor run ...` are the runtime's plant, agent and supervisor (see
//! [`run_embedded`]), so that `cargo run -p bench` needs no earlier build of the workspace.
//! Another build to compare with is a directory: its `plant` and `agent` executables, or an
//! installed `supervisor` alone, which runs them as its own subcommands.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// One process of the runtime.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Process {
    Plant,
    Agent,
    Supervisor,
}

impl Process {
    pub fn name(self) -> &'static str {
        match self {
            Process::Plant => "plant",
            Process::Agent => "agent",
            Process::Supervisor => "supervisor",
        }
    }
}

/// A build of the runtime.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Runtime {
    /// One executable that runs the plant and the agents as its subcommands `plant` and
    /// `agent`, and the supervisor as `EXE <supervisor...> run ...`.
    MultiCall {
        exe: PathBuf,
        /// What comes before `run`: `["supervisor"]` for the bench, nothing for a supervisor.
        supervisor: Vec<String>,
    },
    /// A directory of separate `plant`, `agent` and `supervisor` executables.
    Directory(PathBuf),
}

impl Runtime {
    /// The runtime inside the bench executable `exe`.
    pub fn embedded_in(exe: PathBuf) -> Self {
        Runtime::MultiCall {
            exe,
            supervisor: vec![Process::Supervisor.name().to_string()],
        }
    }

    /// The runtime this bench carries: the running image (`/proc/self/exe`, even if a rebuild
    /// has replaced the file meanwhile).
    pub fn this_bench() -> Self {
        Self::embedded_in(PathBuf::from("/proc/self/exe"))
    }

    /// The build in `dir`: separate `plant` and `agent` executables if it has them, else its
    /// `supervisor` alone.
    pub fn in_dir(dir: &Path) -> Self {
        if dir.join("plant").is_file() && dir.join("agent").is_file() {
            Runtime::Directory(dir.to_path_buf())
        } else {
            Runtime::MultiCall {
                exe: dir.join("supervisor"),
                supervisor: Vec::new(),
            }
        }
    }

    /// The executable and the leading arguments that start `process`.
    pub fn command(&self, process: Process) -> (PathBuf, Vec<String>) {
        match self {
            Runtime::Directory(dir) => (dir.join(process.name()), Vec::new()),
            Runtime::MultiCall { exe, supervisor } => {
                let lead = match process {
                    Process::Supervisor => supervisor.clone(),
                    Process::Plant | Process::Agent => vec![process.name().to_string()],
                };
                (exe.clone(), lead)
            }
        }
    }
}

/// Runs the runtime process this executable was started as, if it was: `plant ...`,
/// `agent ...` or `supervisor ...` as the first argument. `None` for anything else (the
/// bench's own commands).
pub fn run_embedded() -> Option<ExitCode> {
    let mut args = std::env::args_os().skip(1);
    let first = args.next()?;
    let process = [Process::Plant, Process::Agent, Process::Supervisor]
        .into_iter()
        .find(|p| first == p.name())?;
    let mut argv: Vec<OsString> = vec![Process::Supervisor.name().into()];
    if process != Process::Supervisor {
        argv.push(first);
    }
    argv.extend(args);
    use clap::Parser as _;
    Some(supervisor::main(supervisor::Cli::parse_from(argv)))
}
