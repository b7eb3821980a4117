//! Helpers of the end-to-end tests: find the real binaries, run the supervisor (to its end, or
//! in the background: [`running`]), wait for what must happen, look at the run's processes in
//! `/proc` ([`procs`]) and its files in shared memory, and recompute what the run must have
//! computed ([`recompute`]).
//!
//! The binaries are the ones cargo built for this test run: the test executable lives in
//! `target/<profile>/deps/`, the binaries in `target/<profile>/`. `cargo test --workspace`
//! builds them (the `plant`, `agent` and `supervisor` packages each have an integration test,
//! which makes cargo build their binaries before any test runs).
//!
//! Every run gets its own namespace ([`wire::Namespace::unique`]), so tests run in parallel.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use platform::Signal;
pub mod netns;
pub mod procs;
pub mod python_controller;
pub mod recompute;
pub mod recording;
pub mod running;

pub use procs::{
    Proc, RunProcesses, assert_reaped, children_of, cmdline, processes_in, wait_for_children,
    wait_until_dead,
};
pub use recompute::{
    assert_bitwise_equal, assert_euler, assert_euler_with_held, assert_stopped_undisturbed, case,
    case_scenario, euler_with_held, fault_events, held, points, setup_of_flags,
};
pub use running::Running;
pub use wire::Namespace;

/// Holds the workspace's `target/e2e-install.lock` while it lives: what one test process
/// installs (a package, the venv), the others wait for.
pub fn install_lock() -> Result<std::fs::File, String> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/e2e-install.lock");
    std::fs::File::options()
        .create(true)
        .append(true)
        .open(&path)
        .and_then(|file| file.lock().map(|()| file))
        .map_err(|e| format!("cannot take the lock {}: {e}", path.display()))
}

/// How long a test waits for something that must happen (a process to appear or die, a tick
/// to come): only a hang reaches it, however slow or loaded the machine.
pub const HANG_GUARD: Duration = Duration::from_secs(120);

/// A loopback port nothing listens on right now.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free loopback port")
        .port()
}

/// The flags of a realtime run of `n` agents at `rate_hz` for `steps` ticks (a test adds its
/// own after them).
pub const fn realtime<'a>(n: &'a str, rate_hz: &'a str, steps: &'a str) -> [&'a str; 8] {
    [
        "--n",
        n,
        "--mode",
        "realtime",
        "--rate-hz",
        rate_hz,
        "--steps",
        steps,
    ]
}

/// A realtime run of 4 agents at 100 Hz that lasts longer than any test waits for it: it ends
/// when the test stops or kills it.
pub const REALTIME_N4_UNTIL_STOPPED: [&str; 8] = realtime("4", "100", "100000");

/// Polls `probe` every few milliseconds until it yields a value; panics naming `what` if it
/// has not after [`HANG_GUARD`].
pub fn wait_for<T>(what: &str, mut probe: impl FnMut() -> Option<T>) -> T {
    let deadline = Instant::now() + HANG_GUARD;
    loop {
        if let Some(v) = probe() {
            return v;
        }
        assert!(
            Instant::now() < deadline,
            "waited {HANG_GUARD:?} in vain: {what}"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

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

/// Timeouts no loaded machine reaches: no healthy agent is ever held or replaced.
pub const PATIENT: [&str; 4] = [
    "--agent-timeout-ms",
    "60000",
    "--startup-timeout-ms",
    "60000",
];

/// `EXE run --json --live never [--namespace NS]` with exactly `args`: for runs that set their
/// own timeouts, let the supervisor pick its namespace, or run another copy of the supervisor.
pub fn run_command_at(exe: &Path, namespace: Option<&Namespace>, args: &[&str]) -> Command {
    let mut c = Command::new(exe);
    c.args(["run", "--json", "--live", "never"]);
    if let Some(ns) = namespace {
        c.args(["--namespace", ns.name()]);
    }
    c.args(args);
    c
}

/// `supervisor run --json --namespace NS` with [`PATIENT`] timeouts (a slow machine never
/// degrades a lockstep tick) plus `args`.
pub fn run_command(namespace: &Namespace, args: &[&str]) -> Command {
    run_command_at(
        &bin_dir().join("supervisor"),
        Some(namespace),
        &[&PATIENT[..], args].concat(),
    )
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

/// Asserts that nothing of the run in `namespace` is left: no process in its namespace (every
/// incarnation, also those a report names only by pid) and no file in shared memory.
pub fn assert_nothing_left(namespace: &Namespace) {
    assert_eq!(
        processes_in(namespace),
        Vec::<Proc>::new(),
        "processes of the run"
    );
    assert_eq!(
        leftovers(namespace),
        Vec::<PathBuf>::new(),
        "files of the run"
    );
}

/// An `--agent-exe` in `dir`: a shell script that runs `instead` for the agents whose command
/// line matches `pattern` (a shell `case` pattern over the arguments, each between spaces, such
/// as `*" --spare "*`) and the real agent (`supervisor agent`) for every other.
pub fn agent_wrapper(dir: &Path, pattern: &str, instead: &str) -> PathBuf {
    use std::os::unix::fs::PermissionsExt as _;
    let path = dir.join("agent");
    std::fs::write(
        &path,
        format!(
            "#!/bin/sh\ncase \" $* \" in {pattern}) {instead};; esac\nexec {} agent \"$@\"\n",
            bin_dir().join("supervisor").display()
        ),
    )
    .expect("the wrapper is written");
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755))
        .expect("the wrapper is made executable");
    path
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

/// Waits until the run of `n` agents in `namespace` publishes a state past tick 0. Its plant
/// ticks only once every agent it waits for has connected, so from then on each of them holds
/// its command board.
pub fn wait_until_ticking(namespace: &Namespace, n: usize) {
    use wire::{Bus, Limits};
    let bus = Bus::open(namespace, "watcher", Limits::for_n(n)).expect("join the run");
    let service = bus.state_service().expect("the run's state service");
    let state = bus.state_subscriber(&service).expect("a state subscriber");
    wait_for("the run's plant to tick", || {
        let mut ticking = false;
        while let Some(s) = state.receive().expect("the run's state") {
            ticking |= s.user_header().tick >= 1;
        }
        ticking.then_some(())
    });
}
