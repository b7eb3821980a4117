//! `run --log FILE --log-every K`: the plant's positions and commands reach the log, and the
//! logged steps are exactly forward Euler.

use e2e::{Namespace, TempDir, leftovers, points, run};

fn lines(path: &std::path::Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn every_tick_logged_is_one_euler_step_from_the_last() {
    let dir = TempDir::new("log");
    let log = dir.path().join("run.jsonl");
    let ns = Namespace::unique();
    let done = run(
        &ns,
        &[
            "--steps",
            "20",
            "--log",
            log.to_str().unwrap(),
            "--log-every",
            "1",
        ],
    );
    let lines = lines(&log);
    assert_eq!(lines[0]["kind"], "header");
    assert_eq!(lines[0]["log_every"].as_u64(), Some(1));
    let ticks: Vec<&serde_json::Value> = lines[1..].iter().collect();
    assert_eq!(ticks.len(), 21, "ticks 0..=20");
    let dt = lines[0]["dt"].as_f64().unwrap();
    for (k, pair) in ticks.windows(2).enumerate() {
        assert_eq!(pair[0]["tick"].as_u64(), Some(k as u64));
        let p = points(&pair[0]["positions"]);
        let u = points(&pair[0]["commands"]);
        let next = points(&pair[1]["positions"]);
        for i in 0..p.len() {
            for c in 0..2 {
                // Bit for bit: the plant computes p += dt * u.
                assert_eq!(
                    next[i][c],
                    p[i][c] + dt * u[i][c],
                    "tick {k} agent {}",
                    i + 1
                );
            }
        }
        assert!(pair[0]["timing"]["cycle_us"].as_f64().is_some());
    }
    let last = ticks.last().unwrap();
    assert_eq!(last["tick"].as_u64(), Some(20));
    assert!(last["commands"].is_null());
    assert_eq!(
        points(&last["positions"]),
        points(&done.report["final_positions"])
    );
    assert_eq!(leftovers(&ns), Vec::<std::path::PathBuf>::new());
}

#[test]
fn every_kth_tick_and_the_final_state_are_logged() {
    let dir = TempDir::new("logk");
    let log = dir.path().join("run.jsonl");
    let ns = Namespace::unique();
    run(
        &ns,
        &[
            "--steps",
            "50",
            "--log",
            log.to_str().unwrap(),
            "--log-every",
            "7",
        ],
    );
    let ticks: Vec<u64> = lines(&log)[1..]
        .iter()
        .map(|l| l["tick"].as_u64().unwrap())
        .collect();
    assert_eq!(ticks, vec![0, 7, 14, 21, 28, 35, 42, 49, 50]);
}

#[test]
fn an_unwritable_log_exits_2_before_any_process_starts() {
    let ns = Namespace::unique();
    let out = e2e::supervisor()
        .args([
            "run",
            "--namespace",
            ns.name(),
            "--log",
            "/no/such/dir/run.jsonl",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert_eq!(leftovers(&ns), Vec::<std::path::PathBuf>::new());
}
