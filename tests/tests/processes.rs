//! The runtime as processes: one OS process per agent while the run goes, none left after it,
//! nothing of the run's namespace left in shared memory; realtime runs fill the timing section;
//! n = 64 runs in lockstep; Ctrl-C still yields a report.

use std::collections::BTreeSet;
use std::process::Stdio;
use std::time::{Duration, Instant};

use e2e::{
    KillOnPanic, Namespace, alive, catches_stop_signals, children_of, leftovers, parse_report, run,
    run_command,
};

/// Watches the supervisor's children until the plant and `n` agents are all there.
fn wait_for_children(supervisor: u32, n: usize) -> (BTreeSet<u32>, Option<u32>) {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let kids = children_of(supervisor);
        let agents: BTreeSet<u32> = kids
            .iter()
            .filter(|p| p.comm == "agent")
            .map(|p| p.pid)
            .collect();
        let plant = kids.iter().find(|p| p.comm == "plant").map(|p| p.pid);
        if agents.len() == n && plant.is_some() {
            return (agents, plant);
        }
        assert!(
            Instant::now() < deadline,
            "never saw the plant and {n} agents as children of the supervisor: {kids:?}"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn assert_filled(p: &serde_json::Value, what: &str) {
    for key in ["p50", "p99", "p999", "max"] {
        assert!(
            p[key].as_f64().is_some_and(|v| v >= 0.0),
            "timing {what}.{key} is not filled: {p}"
        );
    }
    assert!(p["count"].as_u64().is_some_and(|c| c > 0), "{what}: {p}");
}

#[test]
fn realtime_n8_runs_as_separate_processes_and_leaves_nothing() {
    let ns = Namespace::unique();
    let n = 8;
    let child = run_command(
        &ns,
        &[
            "--n",
            "8",
            "--mode",
            "realtime",
            "--rate-hz",
            "100",
            "--steps",
            "150",
        ],
    )
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    let supervisor_pid = child.id();
    let mut guard = KillOnPanic::new(supervisor_pid, &ns);
    let (agents, plant) = wait_for_children(supervisor_pid, n);
    let output = child.wait_with_output().unwrap();
    guard.disarm();
    let done = parse_report(output);
    let r = &done.report;

    // The processes the report names are the ones that ran as children.
    let reported: BTreeSet<u32> = r["agents"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["pid"].as_u64().unwrap() as u32)
        .collect();
    assert_eq!(reported, agents);
    assert!(!agents.contains(&supervisor_pid));
    // Every child is gone (reaped, not a zombie), nothing of the namespace remains.
    for pid in agents.iter().chain(plant.iter()) {
        assert!(!alive(*pid), "child {pid} outlived the run");
    }
    assert_eq!(leftovers(&ns), Vec::<std::path::PathBuf>::new());

    assert_eq!(r["mode"], "realtime");
    assert_eq!(r["ticks"].as_u64(), Some(150));
    let t = &r["timing"];
    assert_filled(&t["cycle_us"], "cycle_us");
    assert_filled(&t["period_jitter_us"], "period_jitter_us");
    assert_filled(&t["command_latency_us"], "command_latency_us");
    for key in ["degraded_ticks", "deadline_misses"] {
        assert!(t[key].as_u64().is_some(), "{key}: {t}");
    }
    for key in ["killed", "restarted", "rejected_commands"] {
        assert!(r["faults"][key].as_u64().is_some(), "{key}: {r}");
    }
    for key in ["null_dim", "lambda_min", "lambda_max", "dt_max"] {
        assert!(r["theory"][key].is_number(), "{key}: {r}");
    }
    for key in ["edge_max", "self_max", "cnv_full", "cnv_reduction"] {
        assert!(r["symmetry"][key].is_number(), "{key}: {r}");
    }
}

#[test]
fn lockstep_n64_completes() {
    let ns = Namespace::unique();
    let steps = 40;
    let done = run(&ns, &["--n", "64", "--steps", "40"]);
    let r = &done.report;
    assert_eq!(r["n"].as_u64(), Some(64));
    assert_eq!(r["ticks"].as_u64(), Some(steps));
    assert_eq!(r["timing"]["degraded_ticks"].as_u64(), Some(0), "{r}");
    let agents = r["agents"].as_array().unwrap();
    assert_eq!(agents.len(), 64);
    let pids: BTreeSet<u64> = agents.iter().map(|a| a["pid"].as_u64().unwrap()).collect();
    assert_eq!(pids.len(), 64, "one process per agent");
    for a in agents {
        assert_eq!(a["commands"].as_u64(), Some(steps), "{a}");
        assert!(!alive(a["pid"].as_u64().unwrap() as u32));
    }
    assert_eq!(r["final_positions"].as_array().unwrap().len(), 64);
    assert_eq!(leftovers(&ns), Vec::<std::path::PathBuf>::new());
}

#[test]
fn ctrl_c_stops_the_run_and_still_reports() {
    let ns = Namespace::unique();
    let child = run_command(
        &ns,
        &[
            "--n",
            "4",
            "--mode",
            "realtime",
            "--rate-hz",
            "100",
            "--steps",
            "100000",
        ],
    )
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    let supervisor_pid = child.id();
    let mut guard = KillOnPanic::new(supervisor_pid, &ns);
    let (agents, plant) = wait_for_children(supervisor_pid, 4);
    // Stop once every child handles a stop request (and the run has ticked a little).
    let deadline = Instant::now() + Duration::from_secs(60);
    for pid in agents.iter().chain(plant.iter()) {
        while !catches_stop_signals(*pid) {
            assert!(
                Instant::now() < deadline,
                "child {pid} never installed its handler"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    std::thread::sleep(Duration::from_millis(100));
    // The pid is our unreaped child: it cannot have been reused.
    platform::signal::send(supervisor_pid, platform::Signal::Int).unwrap();
    let output = child.wait_with_output().unwrap();
    guard.disarm();
    let done = parse_report(output);
    let r = &done.report;
    assert_eq!(r["stopped"], true, "{r}");
    let ticks = r["ticks"].as_u64().unwrap();
    assert!(ticks < 3000, "{ticks}");
    assert!(
        (r["t"].as_f64().unwrap() - ticks as f64 * 0.05).abs() < 1e-9,
        "{r}"
    );
    for pid in agents.iter().chain(plant.iter()) {
        assert!(!alive(*pid), "child {pid} outlived the run");
    }
    assert_eq!(leftovers(&ns), Vec::<std::path::PathBuf>::new());
}

/// Children die with a supervisor that is killed, and the namespace cleanup removes what the
/// crashed run left in shared memory.
#[test]
fn children_die_with_a_killed_supervisor_and_cleanup_removes_the_rest() {
    let ns = Namespace::unique();
    let mut child = run_command(
        &ns,
        &[
            "--n",
            "4",
            "--mode",
            "realtime",
            "--rate-hz",
            "100",
            "--steps",
            "100000",
        ],
    )
    .stdout(Stdio::null())
    .stderr(Stdio::null())
    .spawn()
    .unwrap();
    let mut guard = KillOnPanic::new(child.id(), &ns);
    let (agents, plant) = wait_for_children(child.id(), 4);
    child.kill().unwrap();
    child.wait().unwrap();
    guard.disarm();
    let deadline = Instant::now() + Duration::from_secs(20);
    for pid in agents.iter().chain(plant.iter()) {
        while alive(*pid) {
            assert!(
                Instant::now() < deadline,
                "child {pid} outlived its supervisor"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    assert!(
        !leftovers(&ns).is_empty(),
        "a killed supervisor leaves its node"
    );
    ns.cleanup().unwrap();
    assert_eq!(leftovers(&ns), Vec::<std::path::PathBuf>::new());
}
