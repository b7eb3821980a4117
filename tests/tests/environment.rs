//! What the supervisor passes on to the plant and the agents in their environment: glibc's
//! tunables with rseq off (`wire::env::tunables_without_rseq`), beside the user's own ones,
//! and the user's own choice of rseq where there is one.

use std::collections::BTreeSet;

use e2e::procs::role;
use e2e::{
    Namespace, REALTIME_N4_UNTIL_STOPPED, Running, assert_nothing_left, processes_in, run_command,
    wait_for,
};

/// The tunables that process `pid` started with. glibc ends each of them with a NUL in place
/// (its own copy of the environment is what it reads later), so the pieces after the variable's
/// first one show up in `/proc/PID/environ` as entries of their own.
fn tunables_of(pid: u32) -> Option<BTreeSet<String>> {
    let environ = std::fs::read(format!("/proc/{pid}/environ")).ok()?;
    let entries: Vec<String> = environ
        .split(|&b| b == 0)
        .map(|e| String::from_utf8_lossy(e).into_owned())
        .collect();
    let prefix = format!("{}=", wire::env::GLIBC_TUNABLES_VAR);
    let at = entries.iter().position(|e| e.starts_with(&prefix))?;
    let first = entries[at][prefix.len()..].to_string();
    let rest = entries[at + 1..]
        .iter()
        .take_while(|e| e.starts_with("glibc."))
        .cloned();
    Some(
        std::iter::once(first)
            .chain(rest)
            .flat_map(|e| e.split(':').map(str::to_string).collect::<Vec<_>>())
            .filter(|t| !t.is_empty())
            .collect(),
    )
}

/// The tunables of the plant and the 4 agents of a realtime run started with
/// `GLIBC_TUNABLES=inherited`, one set per process.
fn children_tunables(inherited: &str) -> Vec<Option<BTreeSet<String>>> {
    let ns = Namespace::unique();
    let mut command = run_command(&ns, &REALTIME_N4_UNTIL_STOPPED);
    command
        .env(wire::env::GLIBC_TUNABLES_VAR, inherited)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    let running = Running::spawn(command, &ns);
    let seen = wait_for("the plant and its 4 agents", || {
        let children: Vec<u32> = processes_in(&ns)
            .iter()
            .filter(|p| matches!(role(p), Some("plant" | "agent")))
            .map(|p| p.pid)
            .collect();
        (children.len() == 5).then(|| children.iter().map(|&pid| tunables_of(pid)).collect())
    });
    e2e::wait_until_ticking(&ns, 4);
    running.stop();
    assert_nothing_left(&ns);
    seen
}

#[test]
fn the_plant_and_the_agents_start_without_rseq_and_with_the_user_s_tunables() {
    let user = "glibc.malloc.arena_max=2";
    let expected: BTreeSet<String> = [user, "glibc.pthread.rseq=0"]
        .into_iter()
        .map(String::from)
        .collect();
    for tunables in children_tunables(user) {
        assert_eq!(tunables.as_ref(), Some(&expected));
    }
}

#[test]
fn a_user_s_own_rseq_tunable_stands() {
    let user = "glibc.pthread.rseq=1";
    let expected: BTreeSet<String> = [user.to_string()].into_iter().collect();
    for tunables in children_tunables(user) {
        assert_eq!(tunables.as_ref(), Some(&expected));
    }
}
