//! The plant's command line. (Also makes `cargo test` build the `plant` binary before the
//! end-to-end tests run.)

use std::process::Command;

fn plant() -> Command {
    Command::new(env!("CARGO_BIN_EXE_plant"))
}

#[test]
fn help_explains_the_flags() {
    let out = plant().arg("--help").output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for flag in [
        "--namespace",
        "--scenario",
        "--cycle-log",
        "--poll-us",
        "--epoch",
    ] {
        assert!(text.contains(flag), "--help lacks {flag}:\n{text}");
    }
}

#[test]
fn bad_flags_exit_2() {
    let out = plant().arg("--no-such-flag").output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let out = plant().args(["--namespace", "Bad_Name"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn a_bad_scenario_exits_2_with_one_line() {
    let dir = std::env::temp_dir().join(format!("plant-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("bad.toml");
    std::fs::write(&file, "n = 2\n").unwrap();
    let out = plant()
        .args(["--namespace", "plantclitest"])
        .arg("--scenario")
        .arg(&file)
        .output()
        .unwrap();
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("n:"), "{err}");
}
