//! The supervisor on its own, as `cargo install --path supervisor` leaves it: one executable in a
//! directory with nothing beside it and no `plant` or `agent` on PATH runs every subcommand, and
//! its plant and agents are still separate OS processes (started through its own executable).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use e2e::{Namespace, TempDir, bin_dir, children_of, leftovers, points, run_command_at};
use scenario::Scenario;

/// A copy of the supervisor alone in a directory of its own (under the build's target
/// directory), made once: a copy written while another test thread forks could leave that
/// child holding it open for writing, and executing it would fail with ETXTBSY.
fn installed() -> &'static Path {
    static COPY: OnceLock<PathBuf> = OnceLock::new();
    COPY.get_or_init(|| {
        let dir = bin_dir().join("installed-alone");
        std::fs::create_dir_all(&dir).expect("a directory for the copy");
        let alone = dir.join("supervisor");
        std::fs::copy(bin_dir().join("supervisor"), &alone).expect("copy the supervisor");
        alone
    })
}

/// `command` with a PATH that holds only the executable `exe`'s own directory.
fn alone(exe: &Path, mut command: Command) -> Command {
    command.env("PATH", exe.parent().expect("the copy has a directory"));
    command
}

/// Runs `exe args` with a PATH that holds only the executable's own directory.
fn run_alone(exe: &Path, args: &[&str]) -> Output {
    let mut command = Command::new(exe);
    command.args(args);
    alone(exe, command).output().expect("the supervisor starts")
}

/// `exe run --json --live never --namespace NS args`, alone as [`run_alone`] runs it.
fn run_command_alone(exe: &Path, ns: &Namespace, args: &[&str]) -> Command {
    alone(exe, run_command_at(exe, Some(ns), args))
}

fn assert_succeeded(out: &Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn a_lone_supervisor_runs_the_scenario_with_its_own_processes() {
    let exe = installed();
    let ns = Namespace::unique();
    let out = run_command_alone(exe, &ns, &["--n", "5", "--steps", "300", "--seed", "4"])
        .output()
        .expect("the supervisor starts");
    let done = e2e::parse_report(out);
    let r = &done.report;
    assert_eq!(r["ticks"].as_u64(), Some(300), "{r}");
    let agents = r["agents"].as_array().expect("agents[]");
    assert_eq!(agents.len(), 5);
    let mut pids: Vec<u64> = agents.iter().filter_map(|a| a["pid"].as_u64()).collect();
    pids.sort_unstable();
    pids.dedup();
    assert_eq!(pids.len(), 5, "one process per agent: {r}");

    let scenario = Scenario::from_toml("n = 5\nsteps = 300\nseed = 4\n").unwrap();
    let setup = scenario.build().unwrap();
    let expected = setup.formation.euler(
        &setup.initial,
        scenario.formation.dt,
        scenario.formation.steps,
    );
    e2e::assert_bitwise_equal(&points(&r["final_positions"]), &expected);
    assert_eq!(leftovers(&ns), Vec::<PathBuf>::new());
}

#[test]
fn its_children_are_named_plant_and_agent() {
    let exe = installed();
    let ns = Namespace::unique();
    let mut child = run_command_alone(exe, &ns, &e2e::realtime("4", "1000", "4000"))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("the supervisor starts");
    let mut guard = e2e::KillOnPanic::new(child.id(), &ns);
    // Wait until the plant and the 4 agents are up and have named themselves; the run's 4 s of
    // ticks start only once every agent has connected, so they stay up long enough to be seen.
    let expected = ["agent", "agent", "agent", "agent", "plant"];
    loop {
        let mut names: Vec<String> = children_of(child.id())
            .into_iter()
            .map(|p| p.comm)
            .collect();
        names.sort_unstable();
        if names == expected {
            break;
        }
        assert!(
            child.try_wait().expect("wait").is_none(),
            "the supervisor ended before its children were seen as {expected:?}; last seen: {names:?}"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let status = child.wait().expect("the supervisor exits");
    assert!(status.success(), "{status}");
    guard.disarm();
    assert_eq!(leftovers(&ns), Vec::<PathBuf>::new());
}

#[test]
fn analyze_and_plot_need_nothing_beside_it() {
    let dir = TempDir::new("installed-tools");
    let exe = installed();
    let out = run_alone(exe, &["analyze", "--n", "7", "--json"]);
    assert_succeeded(&out);
    let analysis: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert!(
        analysis["lambda_min"].as_f64().is_some_and(|l| l > 0.0),
        "{analysis}"
    );

    let log = dir.path().join("run.jsonl");
    let svg = dir.path().join("run.svg");
    let ns = Namespace::unique();
    let out = run_alone(
        exe,
        &[
            "run",
            "--live",
            "never",
            "--namespace",
            ns.name(),
            "--steps",
            "200",
            "--log",
            log.to_str().unwrap(),
        ],
    );
    assert_succeeded(&out);
    let out = run_alone(
        exe,
        &[
            "plot",
            log.to_str().unwrap(),
            "--out",
            svg.to_str().unwrap(),
        ],
    );
    assert_succeeded(&out);
    let picture = std::fs::read_to_string(&svg).expect("the plot exists");
    assert!(picture.starts_with("<svg"), "an SVG picture");
}

#[test]
fn validation_still_comes_before_any_process() {
    let exe = installed();
    let out = run_alone(exe, &["run", "--n", "2"]);
    assert_eq!(out.status.code(), Some(2));
}
