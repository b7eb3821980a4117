//! A wrong scenario exits 2 with one line naming the problem, before any process starts.

use e2e::{Namespace, TempDir, leftovers, supervisor};

fn assert_refused(args: &[&str], needle: &str) {
    let ns = Namespace::unique();
    let out = supervisor()
        .args(["run", "--json", "--namespace", ns.name()])
        .args(args)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
    assert_eq!(
        stderr.lines().count(),
        1,
        "{args:?}: one line, got:\n{stderr}"
    );
    assert!(stderr.contains(needle), "{args:?}: {stderr}");
    assert!(out.stdout.is_empty(), "nothing on stdout");
    assert_eq!(leftovers(&ns), Vec::<std::path::PathBuf>::new());
}

#[test]
fn invalid_fields_exit_2() {
    assert_refused(&["--n", "2"], "n:");
    assert_refused(&["--leader", "9"], "leader:");
    assert_refused(&["--dt", "0.6"], "dt:");
    assert_refused(&["--mode", "realtime", "--rate-hz", "0"], "rate_hz:");
}

#[test]
fn a_bad_scenario_file_exits_2() {
    let dir = TempDir::new("bad");
    let file = dir.path().join("typo.toml");
    std::fs::write(&file, "n = 6\nstepz = 10\n").unwrap();
    assert_refused(&["--scenario", file.to_str().unwrap()], "stepz");
    assert_refused(&["--scenario", "/no/such/file.toml"], "/no/such/file.toml");
    let compression = dir.path().join("compression.toml");
    std::fs::write(&compression, "record_compression = \"lz5\"\n").unwrap();
    assert_refused(
        &["--scenario", compression.to_str().unwrap()],
        "unknown variant `lz5`, expected one of `zstd`, `lz4`, `none`",
    );
}

/// An output file the run cannot create is refused before any process starts, with the OS's
/// reason: `error: <what>: <why>`.
#[test]
fn output_files_that_cannot_be_created_exit_2_with_the_reason() {
    let dir = TempDir::new("outputs");
    let path = dir.path().join("no-such-dir").join("out.txt");
    for flag in ["--log", "--cycle-log", "--period-log"] {
        assert_refused(
            &[flag, path.to_str().unwrap()],
            "out.txt: No such file or directory",
        );
    }
}

#[test]
fn a_bad_namespace_exits_2() {
    let out = supervisor()
        .args(["run", "--namespace", "Not_Valid"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}

/// The paper's laws read the tree's neighbours only: another neighbourhood needs a controller
/// of one's own, and says so.
#[test]
fn a_builtin_law_refuses_neighbourhoods_other_than_the_tree() {
    assert_refused(&["--neighbours", "all"], "neighbours:");
    assert_refused(&["--neighbours", "cycle"], "--controller");
}

/// A controller that is missing, or not an executable, is refused before any process starts.
#[test]
fn a_controller_that_cannot_run_exits_2() {
    assert_refused(
        &["--controller", "/no/such/controller"],
        "/no/such/controller",
    );
    let dir = TempDir::new("controller");
    let file = dir.path().join("not-executable");
    std::fs::write(&file, "data").unwrap();
    assert_refused(
        &["--controller", file.to_str().unwrap()],
        "is not an executable file",
    );
    assert_refused(
        &[
            "--controller",
            "/no/such/controller",
            "--agent-exe",
            "/bin/true",
        ],
        "/no/such/controller",
    );
}

/// `leader` is an agent or `auto`, `maneuver_feedforward` one of two names: anything else is
/// refused, in the file as on the command line.
#[test]
fn a_bad_leader_or_feedforward_exits_2() {
    let dir = TempDir::new("leader");
    for (text, needle) in [
        ("leader = \"middle\"\n", "middle"),
        ("leader = -1\n", "leader"),
        (
            "law = \"maneuver\"\nmaneuver_feedforward = \"chord\"\n",
            "chord",
        ),
    ] {
        let file = dir.path().join("bad.toml");
        std::fs::write(&file, text).unwrap();
        assert_refused(&["--scenario", file.to_str().unwrap()], needle);
    }
    assert_refused(&["--n", "5", "--leader", "6"], "leader:");
    for args in [["--leader", "middle"], ["--maneuver-feedforward", "chord"]] {
        let out = supervisor().arg("run").args(args).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(
            stderr.contains(args[1]) && !stderr.contains("panicked"),
            "{args:?}: {stderr}"
        );
    }
}
