//! Helpers of the end-to-end tests: find the real binaries, run the supervisor, look at
//! processes in `/proc` and at the run's files in shared memory.
//!
//! The binaries are the ones cargo built for this test run: the test executable lives in
//! `target/<profile>/deps/`, the binaries in `target/<profile>/`. `cargo test --workspace`
//! builds them (the `plant`, `agent` and `supervisor` packages each have an integration test,
//! which makes cargo build their binaries before any test runs).
//!
//! Every run gets its own namespace ([`wire::Namespace::unique`]), so tests run in parallel.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use platform::Signal;
pub use wire::Namespace;

/// The directory holding the workspace's binaries for this test build.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("the test knows its own executable");
    let deps = exe.parent().expect("the test executable has a directory");
    let dir = deps.parent().expect("deps/ has a parent").to_path_buf();
    for name in ["supervisor", "plant", "agent"] {
        assert!(
            dir.join(name).is_file(),
            "{} is missing: run the tests with `cargo test --workspace`",
            dir.join(name).display()
        );
    }
    dir
}

/// A `supervisor` command.
pub fn supervisor() -> Command {
    Command::new(bin_dir().join("supervisor"))
}

/// `supervisor run --json --namespace NS` plus `args`: generous timeouts so that a slow machine
/// never degrades a lockstep tick.
pub fn run_command(namespace: &Namespace, args: &[&str]) -> Command {
    let mut c = supervisor();
    c.args([
        "run",
        "--json",
        "--live",
        "never",
        "--namespace",
        namespace.name(),
    ])
    .args([
        "--agent-timeout-ms",
        "60000",
        "--startup-timeout-ms",
        "60000",
    ])
    .args(args);
    c
}

/// The report of a finished run.
#[derive(Debug)]
pub struct Finished {
    pub output: Output,
    pub report: serde_json::Value,
}

impl Finished {
    pub fn stderr(&self) -> String {
        String::from_utf8_lossy(&self.output.stderr).into_owned()
    }
}

/// Parses the single JSON object a `--json` run prints on stdout.
pub fn parse_report(output: Output) -> Finished {
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "the run failed ({}):\nstdout: {stdout}\nstderr: {stderr}",
        output.status
    );
    assert_eq!(
        stdout.lines().count(),
        1,
        "--json must print exactly one line:\n{stdout}"
    );
    let report: serde_json::Value = serde_json::from_str(&stdout)
        .unwrap_or_else(|e| panic!("stdout is not JSON ({e}):\n{stdout}"));
    assert!(report.is_object(), "{report}");
    Finished { output, report }
}

/// Runs to the end and returns the report.
pub fn run(namespace: &Namespace, args: &[&str]) -> Finished {
    let output = run_command(namespace, args)
        .output()
        .expect("the supervisor starts");
    parse_report(output)
}

/// Files of `namespace` still in shared memory or in iceoryx2's directories.
pub fn leftovers(namespace: &Namespace) -> Vec<PathBuf> {
    namespace.leftovers()
}

/// Cleans a namespace the test itself attached to, also when the test fails half-way
/// (create it before the test's own ports so that it drops after them).
#[derive(Debug)]
pub struct CleanOnDrop(pub Namespace);

impl Drop for CleanOnDrop {
    fn drop(&mut self) {
        self.0.cleanup().ok();
    }
}

/// Child processes a test started itself: killed (if still running) and reaped on drop, also
/// when the test fails half-way.
#[derive(Debug, Default)]
pub struct Reaper(pub Vec<std::process::Child>);

impl Drop for Reaper {
    fn drop(&mut self) {
        for child in &mut self.0 {
            if matches!(child.try_wait(), Ok(None)) {
                child.kill().ok();
            }
            child.wait().ok();
        }
    }
}

/// A supervisor a test started with `spawn()`: if the test fails before it ends, the guard
/// kills it (its children die with it), reaps it and cleans its namespace. Call
/// [`KillOnPanic::disarm`] once the supervisor has been waited for.
#[derive(Debug)]
pub struct KillOnPanic {
    pub pid: u32,
    pub namespace: Namespace,
    armed: bool,
}

impl KillOnPanic {
    pub fn new(pid: u32, namespace: &Namespace) -> Self {
        Self {
            pid,
            namespace: namespace.clone(),
            armed: true,
        }
    }

    pub fn disarm(&mut self) {
        self.armed = false;
    }
}

impl Drop for KillOnPanic {
    fn drop(&mut self) {
        if !self.armed {
            return;
        }
        // The pid is this test's unreaped child: it cannot have been reused.
        platform::signal::send(self.pid, Signal::Kill).ok();
        platform::process::wait_for(self.pid).ok();
        // Its children get SIGTERM from the kernel; give them a moment, then clean.
        for _ in 0..200 {
            if self.namespace.cleanup().is_ok() {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
    }
}

/// One entry of `/proc/PID/stat`.
pub use platform::proc::Stat as Proc;

/// The live (non-zombie) children of `pid`.
pub fn children_of(pid: u32) -> Vec<Proc> {
    platform::proc::children_of(pid)
        .unwrap_or_default()
        .into_iter()
        .filter(|p| !p.is_zombie())
        .collect()
}

/// True once process `pid` catches SIGINT and SIGTERM (its stop handler is installed), from the
/// `SigCgt` mask in `/proc/PID/status`.
pub fn catches_stop_signals(pid: u32) -> bool {
    let Ok(status) = std::fs::read_to_string(format!("/proc/{pid}/status")) else {
        return false;
    };
    let mask = status
        .lines()
        .find_map(|l| l.strip_prefix("SigCgt:"))
        .and_then(|hex| u64::from_str_radix(hex.trim(), 16).ok())
        .unwrap_or(0);
    let bit = |sig: Signal| 1u64 << (sig.number() - 1);
    mask & bit(Signal::Int) != 0 && mask & bit(Signal::Term) != 0
}

/// True while process `pid` exists and is not a zombie.
pub fn alive(pid: u32) -> bool {
    platform::proc::stat(pid).is_ok_and(|p| !p.is_zombie())
}

/// A scratch directory removed on drop.
#[derive(Debug)]
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> Self {
        let dir = std::env::temp_dir().join(format!(
            "e2e-{tag}-{}-{}",
            std::process::id(),
            Namespace::unique().name()
        ));
        std::fs::create_dir_all(&dir).expect("a scratch directory");
        Self(dir)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.0).ok();
    }
}

/// A paper test vector from `tests/data/`.
pub fn case(file: &str) -> serde_json::Value {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("data")
        .join(file);
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{} is not JSON: {e}", path.display()))
}

/// The scenario TOML of a test vector (its conventions mapped to the scenario's fields).
pub fn case_scenario(case: &serde_json::Value) -> String {
    let num = |key: &str| {
        case[key]
            .as_f64()
            .unwrap_or_else(|| panic!("case lacks {key}"))
    };
    let law = case["law"]
        .as_str()
        .expect("case has a law")
        .replace('_', "-");
    let orientation = match case["convention"]["orientation"].as_i64() {
        Some(-1) => "cw",
        _ => "ccw",
    };
    let mut toml = format!(
        "n = {}\nlaw = \"{law}\"\nphi0 = {:?}\norientation = \"{orientation}\"\ndt = {:?}\nsteps = {}\n",
        case["n"].as_u64().expect("case has n"),
        case["convention"]["phi0"].as_f64().expect("case has phi0"),
        num("dt"),
        case["steps"].as_u64().expect("case has steps"),
    );
    if let Some(l) = case["leader"].as_u64() {
        toml.push_str(&format!("leader = {l}\n"));
    }
    if let Some(e) = case["removed_edge"].as_array() {
        let e: Vec<u64> = e.iter().filter_map(|v| v.as_u64()).collect();
        toml.push_str(&format!("removed_edge = [{}, {}]\n", e[0], e[1]));
    }
    let points: Vec<String> = case["p0"]
        .as_array()
        .expect("case has p0")
        .iter()
        .map(|p| {
            format!(
                "[{:?}, {:?}]",
                p[0].as_f64().unwrap(),
                p[1].as_f64().unwrap()
            )
        })
        .collect();
    toml.push_str(&format!("initial = [{}]\n", points.join(", ")));
    if let Some(anchor) = case["anchor"].as_str() {
        toml.push_str(&format!("maneuver_anchor = \"{anchor}\"\n[reference]\n"));
        for (key, value) in case["trajectory"]
            .as_object()
            .expect("a maneuver case has a trajectory")
        {
            toml.push_str(&format!("{key} = {value}\n"));
        }
    }
    toml
}

/// `[[x, y], ...]` from JSON.
pub fn points(v: &serde_json::Value) -> Vec<[f64; 2]> {
    v.as_array()
        .expect("an array of points")
        .iter()
        .map(|p| {
            [
                p[0].as_f64().expect("x is a number"),
                p[1].as_f64().expect("y is a number"),
            ]
        })
        .collect()
}

/// A run's positions equal recomputed ones bit for bit (the plant and a forward Euler loop do
/// the same f64 operations; far inside the 1e-9 relative the contract asks).
pub fn assert_bitwise_equal(got: &[[f64; 2]], expected: &[formation::Vector2<f64>]) {
    assert_eq!(got.len(), expected.len());
    for (i, (g, e)) in got.iter().zip(expected).enumerate() {
        assert_eq!(
            (g[0].to_bits(), g[1].to_bits()),
            (e.x.to_bits(), e.y.to_bits()),
            "agent {}: run {g:?} vs Euler [{}, {}]",
            i + 1,
            e.x,
            e.y
        );
    }
}
