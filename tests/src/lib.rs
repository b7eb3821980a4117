//! Helpers of the end-to-end tests: find the real binaries, run the supervisor, look at
//! processes in `/proc` and at the run's files in shared memory.
//!
//! The binaries are the ones cargo built for this test run: the test executable lives in
//! `target/<profile>/deps/`, the binaries in `target/<profile>/`. `cargo test --workspace`
//! builds them (the `plant`, `agent` and `supervisor` packages each have an integration test,
//! which makes cargo build their binaries before any test runs).
//!
//! Every run gets its own namespace ([`wire::Namespace::unique`]), so tests run in parallel.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use formation::{Scenario, Setup, Vector2};
pub use wire::Namespace;

/// How long a test waits for something that must happen (a process to appear or die, a tick
/// to come): only a hang reaches it, however slow or loaded the machine.
pub const HANG_GUARD: Duration = Duration::from_secs(120);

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
        let pid = self.pid as libc::pid_t;
        // SAFETY: kill and waitpid have no memory effects; the pid is this test's unreaped child.
        unsafe {
            libc::kill(pid, libc::SIGKILL);
            libc::waitpid(pid, std::ptr::null_mut(), 0);
        }
        // Its children get SIGKILL from the kernel; give them a moment, then clean.
        for _ in 0..200 {
            if self.namespace.cleanup().is_ok() {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
    }
}

/// One entry of `/proc/PID/stat`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Proc {
    pub pid: u32,
    pub ppid: u32,
    pub comm: String,
    pub state: char,
    /// When the process started (clock ticks since boot): with the pid, it names one process
    /// even after the pid is reused.
    pub start: u64,
}

impl Proc {
    /// True once this process is gone from the process table: it exited and was reaped (a
    /// zombie is still there). A later process with the same pid is another one.
    pub fn is_gone(&self) -> bool {
        self.now().is_none()
    }

    /// True once this process has exited, reaped or not (a zombie).
    pub fn is_dead(&self) -> bool {
        self.now().is_none_or(|now| now.state == 'Z')
    }

    /// This process as it is now, if it is still in the process table.
    fn now(&self) -> Option<Proc> {
        read_stat(&PathBuf::from(format!("/proc/{}/stat", self.pid)))
            .filter(|now| now.start == self.start)
    }

    /// What the process is in a run: `plant` or `agent`, from its command line (its
    /// executable's name, or its first argument when a multi-call executable runs the role).
    pub fn role(&self) -> Option<&'static str> {
        let args = cmdline(self.pid);
        let program = args
            .first()
            .and_then(|a| Path::new(a).file_name())
            .and_then(|f| f.to_str());
        [program, args.get(1).map(String::as_str)]
            .into_iter()
            .flatten()
            .find_map(|a| ["plant", "agent"].into_iter().find(|role| *role == a))
    }
}

fn read_stat(path: &Path) -> Option<Proc> {
    let text = std::fs::read_to_string(path).ok()?;
    // pid (comm) state ppid ...; comm may contain spaces and parentheses.
    let open = text.find('(')?;
    let close = text.rfind(')')?;
    let pid = text[..open].trim().parse().ok()?;
    let comm = text[open + 1..close].to_string();
    let fields: Vec<&str> = text[close + 1..].split_whitespace().collect();
    // After the comm: state (field 3 of proc(5)), ppid (4), ..., starttime (22).
    let state = fields.first()?.chars().next()?;
    let ppid = fields.get(1)?.parse().ok()?;
    let start = fields.get(19)?.parse().ok()?;
    Some(Proc {
        pid,
        ppid,
        comm,
        state,
        start,
    })
}

/// The arguments of process `pid` (empty for a zombie or a process that is gone).
pub fn cmdline(pid: u32) -> Vec<String> {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .map(|raw| {
            raw.split(|&b| b == 0)
                .filter(|a| !a.is_empty())
                .map(|a| String::from_utf8_lossy(a).into_owned())
                .collect()
        })
        .unwrap_or_default()
}

/// Every process in `/proc`.
fn processes() -> Vec<Proc> {
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    entries
        .flatten()
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .bytes()
                .all(|b| b.is_ascii_digit())
        })
        .filter_map(|e| read_stat(&e.path().join("stat")))
        .collect()
}

/// The live (non-zombie) children of `pid`.
pub fn children_of(pid: u32) -> Vec<Proc> {
    processes()
        .into_iter()
        .filter(|p| p.ppid == pid && p.state != 'Z')
        .collect()
}

/// The live processes of a run: those whose command line names `namespace`
/// (`--namespace NAME`), whoever started them and whatever their pid.
pub fn processes_in(namespace: &Namespace) -> Vec<Proc> {
    processes()
        .into_iter()
        .filter(|p| p.state != 'Z')
        .filter(|p| {
            cmdline(p.pid)
                .windows(2)
                .any(|w| w[0] == "--namespace" && w[1] == namespace.name())
        })
        .collect()
}

/// The processes of a run, seen as children of its supervisor.
#[derive(Debug, Clone)]
pub struct RunProcesses {
    pub plant: Proc,
    pub agents: Vec<Proc>,
}

impl RunProcesses {
    /// The agents' pids.
    pub fn agent_pids(&self) -> BTreeSet<u32> {
        self.agents.iter().map(|p| p.pid).collect()
    }

    /// The plant and every agent.
    pub fn all(&self) -> impl Iterator<Item = &Proc> {
        std::iter::once(&self.plant).chain(&self.agents)
    }
}

/// Waits until `supervisor` has the plant and `n` agents as live children.
pub fn wait_for_children(supervisor: u32, n: usize) -> RunProcesses {
    wait_for(
        &format!("the plant and {n} agents as children of supervisor {supervisor}"),
        || {
            let mut plants = Vec::new();
            let mut agents = Vec::new();
            for p in children_of(supervisor) {
                match p.role() {
                    Some("plant") => plants.push(p),
                    Some("agent") => agents.push(p),
                    _ => {}
                }
            }
            (plants.len() == 1 && agents.len() == n).then(|| RunProcesses {
                plant: plants.remove(0),
                agents,
            })
        },
    )
}

/// Asserts that every one of `procs` has exited and been reaped: what a supervisor that ended
/// must have done with its children.
pub fn assert_reaped<'a>(procs: impl IntoIterator<Item = &'a Proc>) {
    let left: Vec<&Proc> = procs.into_iter().filter(|p| !p.is_gone()).collect();
    assert_eq!(
        left,
        Vec::<&Proc>::new(),
        "children outlived their run or were not reaped"
    );
}

/// Waits until every one of `procs` has exited (the processes of a supervisor that was killed:
/// who reaps them is up to the system); panics naming those left after [`HANG_GUARD`].
pub fn wait_until_dead<'a>(procs: impl IntoIterator<Item = &'a Proc>) {
    let procs: Vec<&Proc> = procs.into_iter().collect();
    let left = || -> Vec<&Proc> { procs.iter().copied().filter(|p| !p.is_dead()).collect() };
    let deadline = Instant::now() + HANG_GUARD;
    while !left().is_empty() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(
        left(),
        Vec::<&Proc>::new(),
        "processes outlived their supervisor"
    );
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
    let bit = |sig: i32| 1u64 << (sig - 1);
    mask & bit(libc::SIGINT) != 0 && mask & bit(libc::SIGTERM) != 0
}

/// True while process `pid` exists and is not a zombie.
pub fn alive(pid: u32) -> bool {
    read_stat(&PathBuf::from(format!("/proc/{pid}/stat"))).is_some_and(|p| p.state != 'Z')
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

/// The setup of a scenario that is the defaults plus the `--n`, `--steps` and `--seed` flags
/// among `args` (the other flags do not change what the plant computes).
pub fn setup_of_flags(args: &[&str]) -> Setup {
    let mut s = Scenario::default();
    for pair in args.windows(2) {
        let [flag, value] = pair else { continue };
        let number = || -> u64 {
            value
                .parse()
                .unwrap_or_else(|e| panic!("{flag} {value}: {e}"))
        };
        match *flag {
            "--steps" => s.steps = number(),
            "--n" => s.n = number() as usize,
            "--seed" => s.seed = number(),
            _ => {}
        }
    }
    s.build().expect("the test's scenario is valid")
}

/// Per agent, the ticks a run's report says it was held still (inclusive ranges).
pub fn held(report: &serde_json::Value) -> Vec<Vec<[u64; 2]>> {
    report["agents"]
        .as_array()
        .expect("the report lists its agents")
        .iter()
        .map(|a| {
            a["held"]
                .as_array()
                .expect("every agent lists its held ticks")
                .iter()
                .map(|r| {
                    let tick = |i: usize| r[i].as_u64().expect("a held range is two ticks");
                    [tick(0), tick(1)]
                })
                .collect()
        })
        .collect()
}

/// Forward Euler of `setup` for `steps` ticks with agent `i` held still (u = 0) on the ticks of
/// `held[i]`: the positions a run with these holds ends at, bit for bit.
pub fn euler_with_held(setup: &Setup, held: &[Vec<[u64; 2]>], steps: u64) -> Vec<Vector2<f64>> {
    setup
        .formation
        .euler_with(&setup.initial, setup.scenario.dt, steps, |k, i| {
            held[i].iter().any(|r| r[0] <= k && k <= r[1])
        })
}
