//! `--sched fifo[:PRIO]` (and `--sched-agents`): the plant and agents really run under
//! SCHED_FIFO, the run is still forward Euler bit for bit, the machine stays usable meanwhile,
//! and where realtime scheduling is not permitted the run is refused with exit 2 before any
//! process starts.

use std::process::Command;

use e2e::{
    Namespace, Running, TempDir, assert_euler, assert_reaped, leftovers, supervisor,
    wait_until_ticking,
};

/// `SCHED_FIFO` in `/proc/PID/stat`.
const SCHED_FIFO: u32 = 1;

/// The scheduling policy and realtime priority of process `pid` (fields 41 and 40 of
/// `/proc/PID/stat`).
fn policy(pid: u32) -> (u32, u32) {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    // The fields after the command name, which is in parentheses: field 3 is index 0.
    let rest = &text[text.rfind(')').unwrap() + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let field = |n: usize| fields[n - 3].parse::<u32>().unwrap();
    (field(41), field(40))
}

#[test]
fn a_fifo_run_is_euler_bit_for_bit_and_ordinary_processes_run_beside_it() {
    let ns = Namespace::unique();
    let n = 8;
    // More ticks than any test waits for: the run is stopped once the ordinary process is done.
    let args = [
        "--n",
        "8",
        "--steps",
        "1000000000",
        "--sched",
        "fifo:20",
        "--sched-agents",
    ];
    let (running, processes) = Running::start_ready(&ns, &args, n);
    let supervisor_pid = running.pid();
    wait_until_ticking(&ns, n);
    for p in processes.all() {
        assert_eq!(policy(p.pid), (SCHED_FIFO, 20), "process {}", p.pid);
    }
    assert_ne!(
        policy(supervisor_pid).0,
        SCHED_FIFO,
        "the supervisor stays ordinary"
    );

    // An ordinary process started now (a shell counting to 20000) runs to its end while the
    // run's realtime processes tick on both CPUs.
    let counted = Command::new("sh")
        .args([
            "-c",
            "i=0; while [ $i -lt 20000 ]; do i=$((i + 1)); done; echo $i",
        ])
        .output()
        .unwrap();
    assert!(counted.status.success(), "{counted:?}");
    assert_eq!(String::from_utf8_lossy(&counted.stdout).trim(), "20000");
    assert!(
        !processes.plant.is_dead(),
        "the run must still be going while the ordinary process ran"
    );

    let done = running.stop();
    let r = &done.report;
    assert_reaped(processes.all());
    assert_eq!(leftovers(&ns), Vec::<std::path::PathBuf>::new());
    assert_eq!(r["stopped"], true, "{r}");
    assert_eq!(r["timing"]["degraded_ticks"].as_u64(), Some(0), "{r}");
    let ticks = r["ticks"].as_u64().unwrap();
    assert!(ticks >= 1, "{r}");
    // Forward Euler of the law for the ticks done, bit for bit.
    assert_euler(r, &args, ticks);
}

#[test]
fn a_realtime_fifo_run_completes_with_every_agent() {
    let ns = Namespace::unique();
    let args = [
        &e2e::realtime("4", "1000", "300")[..],
        &["--sched", "fifo", "--sched-agents"][..],
    ]
    .concat();
    let done = e2e::run(&ns, &args);
    let r = &done.report;
    assert_eq!(r["ticks"].as_u64(), Some(300), "{r}");
    let agents = r["agents"].as_array().unwrap();
    assert_eq!(agents.len(), 4);
    for a in agents {
        assert!(a["commands"].as_u64().unwrap() > 0, "{a}");
    }
    assert_eq!(leftovers(&ns), Vec::<std::path::PathBuf>::new());
}

/// A supervisor (or plant) that may not use realtime priorities: RLIMIT_RTPRIO 0 and no
/// CAP_SYS_NICE, even as root.
fn forbidden(mut command: Command) -> std::process::Output {
    platform::sched::forbid_realtime(&mut command)
        .output()
        .unwrap()
}

#[test]
fn fifo_where_it_is_not_permitted_exits_2_before_any_process_starts() {
    let ns = Namespace::unique();
    let mut command = supervisor();
    command.args(["run", "--json", "--namespace", ns.name()]);
    command.args(["--n", "3", "--steps", "10", "--sched", "fifo:10"]);
    let out = forbidden(command);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "one line: {stderr}");
    assert!(
        stderr.starts_with("error: sched fifo:10: SCHED_FIFO priority 10 is not permitted here"),
        "{stderr}"
    );
    assert!(stderr.contains("CAP_SYS_NICE"), "{stderr}");
    assert!(out.stdout.is_empty());
    assert_eq!(leftovers(&ns), Vec::<std::path::PathBuf>::new());

    // Without realtime scheduling the same supervisor runs.
    let mut command = supervisor();
    command.args(["run", "--json", "--namespace", ns.name()]);
    command.args(["--n", "3", "--steps", "10"]);
    let out = forbidden(command);
    assert!(out.status.success(), "{out:?}");
    assert_eq!(leftovers(&ns), Vec::<std::path::PathBuf>::new());
}

#[test]
fn a_plant_that_may_not_use_fifo_exits_2() {
    let dir = TempDir::new("sched");
    let file = dir.path().join("fifo.toml");
    std::fs::write(&file, "n = 3\nsteps = 5\nsched = \"fifo:5\"\n").unwrap();
    let ns = Namespace::unique();
    let mut command = supervisor();
    command.args(["plant", "--namespace", ns.name(), "--scenario"]);
    command.arg(&file);
    let out = forbidden(command);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("error: plant: sched fifo:5: SCHED_FIFO priority 5"),
        "{stderr}"
    );
    assert_eq!(leftovers(&ns), Vec::<std::path::PathBuf>::new());
}

#[test]
fn bad_sched_values_exit_2() {
    for bad in ["fifo:0", "fifo:100", "rr", "fifo:x"] {
        let out = supervisor()
            .args(["run", "--n", "3", "--sched", bad])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{bad}: {stderr}");
        assert!(stderr.contains("fifo:PRIO"), "{bad}: {stderr}");
    }
    let out = supervisor()
        .args(["run", "--n", "3", "--sched-agents"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("sched_agents"), "{stderr}");
}
