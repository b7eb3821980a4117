//! `supervisor analyze` from the outside: the JSON contract and exit codes.

use std::process::Command;

fn analyze(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_supervisor"))
        .arg("analyze")
        .args(args)
        .output()
        .expect("supervisor runs")
}

#[test]
fn json_is_one_object_with_the_documented_keys() {
    let out = analyze(&["--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.trim().lines().count(), 1, "one line of JSON: {text}");
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    for key in [
        "links",
        "null_dim",
        "lambda_min",
        "lambda_max",
        "dt_max",
        "steady_state",
        "alpha",
        "time_to_1e6",
    ] {
        assert!(v.get(key).is_some(), "missing key {key}: {text}");
    }
    assert_eq!(v["links"], 5);
    assert_eq!(v["null_dim"], 1);
    let lambda_min = v["lambda_min"].as_f64().unwrap();
    let expected = 2.0 - 2.0 * (std::f64::consts::PI / 12.0).cos();
    assert!((lambda_min - expected).abs() < 1e-12);
    assert!((v["time_to_1e6"].as_f64().unwrap() - 1e6f64.ln() / lambda_min).abs() < 1e-9);
    assert_eq!(v["steady_state"].as_array().unwrap().len(), 6);
    assert!(v["alpha"].is_f64());
}

#[test]
fn rotational_law_has_no_alpha_and_flags_override_the_file() {
    let dir = std::env::temp_dir().join(format!("analyze-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("s.toml");
    std::fs::write(&file, "n = 5\nlaw = \"augmented\"\n").unwrap();
    let out = analyze(&[
        "--scenario",
        file.to_str().unwrap(),
        "--law",
        "rotational",
        "--n",
        "7",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["links"], 6);
    assert_eq!(v["null_dim"], 2);
    assert!(v["alpha"].is_null());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_input_exits_2_with_one_line_naming_the_field() {
    for (args, field) in [
        (vec!["--n", "2"], "n"),
        (vec!["--leader", "9"], "leader"),
        (vec!["--removed-edge", "1,3"], "removed_edge"),
        (vec!["--dt", "0.9"], "dt"),
        (vec!["--scenario", "/nonexistent/scenario.toml"], "scenario"),
    ] {
        let out = analyze(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(field), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(out.stdout.is_empty());
    }
    let out = analyze(&["--n", "six"]);
    assert_eq!(out.status.code(), Some(2));
}
