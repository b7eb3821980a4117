//! The agent's command line. (Also makes `cargo test` build the `agent` binary before the
//! end-to-end tests run.)

use std::io::Write as _;
use std::process::{Command, Stdio};

fn agent() -> Command {
    Command::new(env!("CARGO_BIN_EXE_agent"))
}

#[test]
fn help_explains_the_flags() {
    let out = agent().arg("--help").output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for flag in [
        "--id",
        "--namespace",
        "--scenario",
        "--poll-us",
        "FORMATION_TOKEN",
        "FORMATION_INCARNATION",
    ] {
        assert!(text.contains(flag), "--help lacks {flag}:\n{text}");
    }
}

#[test]
fn bad_flags_exit_2() {
    let out = agent().arg("--no-such-flag").output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let out = agent().args(["--namespace", "x"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2), "--id is required");
}

/// Runs `agent --namespace agentcli --id ID --scenario -` with `n = 6` on stdin and the
/// environment `env`; returns the exit code and stderr.
fn run_agent(id: &str, env: &[(&str, &str)]) -> (Option<i32>, String) {
    let mut child = agent()
        .args(["--namespace", "agentcli", "--id", id, "--scenario", "-"])
        .envs(env.iter().copied())
        .stdin(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(b"n = 6\n").unwrap();
    let out = child.wait_with_output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn a_token_or_incarnation_that_is_not_a_number_exits_2() {
    for var in ["FORMATION_TOKEN", "FORMATION_INCARNATION"] {
        let (code, err) = run_agent("1", &[(var, "secret")]);
        assert_eq!(code, Some(2));
        assert!(err.contains(var), "{err}");
        assert_eq!(err.lines().count(), 1, "{err}");
    }
}

#[test]
fn an_id_outside_the_swarm_exits_2() {
    let (code, err) = run_agent("7", &[]);
    assert_eq!(code, Some(2));
    assert!(err.contains("1..=6"), "{err}");
}
