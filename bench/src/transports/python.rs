//! `python`: the runtime with a user's controller in Python in every agent. The same lockstep
//! run as [`super::iceoryx2`] (the runtime's real plant with `--cycle-log`, the scenario in a
//! file, a fresh namespace whose services the bench creates first, the same environment), with
//! each agent started as `PYTHON /abs/examples/python/augmented.py --id I --namespace NS
//! --scenario FILE`: the paper's augmented law in numpy, run through `formation_runtime` (the
//! package in `python/`), whose `serve` hands the process to the Rust agent.
//!
//! The Python is the one environment variable [`PYTHON_VAR`] names, by default the venv the
//! end-to-end tests make, `target/ci-venv/bin/python` of the workspace. Lockstep only.

use std::path::{Path, PathBuf};

use crate::protocol::{Mode, Run, RunError, Spec, Transport};
use crate::runtime::Process;

use super::iceoryx2::{self, Iceoryx2};

/// The environment variable that names the Python with `formation_runtime` (and numpy).
pub const PYTHON_VAR: &str = "BENCH_PYTHON";

/// The workspace the bench was built in.
pub fn workspace() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    root.canonicalize().unwrap_or(root)
}

/// The Python the bench runs controllers under: [`PYTHON_VAR`], else the workspace's
/// `target/ci-venv/bin/python`.
pub fn python() -> PathBuf {
    std::env::var_os(PYTHON_VAR)
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace().join("target/ci-venv/bin/python"))
}

/// The example controller `file` of `examples/python/`, as an absolute path.
pub fn example(file: &str) -> PathBuf {
    workspace().join("examples/python").join(file)
}

/// What installs the package into `python`, for the messages that say it is missing.
pub fn install_command(python: &Path) -> String {
    format!(
        "cd {} && CARGO_TARGET_DIR=target/python-build {} -m pip install ./python",
        workspace().display(),
        python.display()
    )
}

/// Why `python` cannot run `controller` (with `modules` importable), if it cannot.
pub fn python_unavailable(python: &Path, controller: &Path, modules: &str) -> Option<String> {
    if !controller.is_file() {
        return Some(format!("{} not found", controller.display()));
    }
    if !python.is_file() {
        return Some(format!(
            "no Python at {} (set {PYTHON_VAR}, or make the venv: `python3 -m venv {}` and \
             `{}`)",
            python.display(),
            python
                .parent()
                .and_then(Path::parent)
                .unwrap_or(python)
                .display(),
            install_command(python)
        ));
    }
    let out = std::process::Command::new(python)
        .args(["-c", &format!("import {modules}")])
        .output();
    match out {
        Err(e) => Some(format!("{} cannot be run: {e}", python.display())),
        Ok(o) if !o.status.success() => Some(format!(
            "{} cannot import {modules} ({}): install the package with `{}`",
            python.display(),
            String::from_utf8_lossy(&o.stderr)
                .lines()
                .last()
                .unwrap_or("")
                .trim(),
            install_command(python)
        )),
        Ok(_) => None,
    }
}

/// The `python` transport.
#[derive(Debug, Clone, Copy, Default)]
pub struct Python;

/// The controller every agent runs.
const CONTROLLER: &str = "augmented.py";

impl Transport for Python {
    fn name(&self) -> &'static str {
        "python"
    }

    fn carries_law(&self) -> bool {
        true
    }

    fn reports_positions(&self) -> bool {
        false
    }

    fn supports_realtime(&self) -> bool {
        false
    }

    fn unavailable(&self, spec: &Spec) -> Option<String> {
        if spec.mode != Mode::Lockstep {
            return Some("lockstep only".into());
        }
        if let Some(reason) = Iceoryx2::default().unavailable(spec) {
            return Some(reason);
        }
        python_unavailable(&python(), &example(CONTROLLER), "formation_runtime, numpy")
    }

    fn run(&self, spec: &Spec) -> Result<Run, RunError> {
        if let Some(reason) = self.unavailable(spec) {
            return Err(RunError::Unavailable {
                transport: self.name(),
                reason,
            });
        }
        let runtime = Iceoryx2::default();
        iceoryx2::lockstep_with(
            self.name(),
            spec,
            &iceoryx2::scenario(&runtime, spec),
            spec.runtime.command(Process::Plant),
            (python(), vec![example(CONTROLLER).display().to_string()]),
        )
    }
}
