//! Injected faults in lockstep are a function of the scenario alone: an outage lasts
//! `outage_ticks` ticks of simulated time, the chaos monkey kills at ticks drawn from its seed,
//! and a run with faults gives the same held ticks, fault events and final positions on an
//! idle machine and on one whose CPUs are all busy.

use std::process::{Command, Stdio};

use e2e::{
    Namespace, Reaper, assert_euler_with_held, assert_nothing_left, fault_events, held, points, run,
};
use serde_json::Value;

/// Two kills (one with its own outage), a hang, a plant kill and chaos: n = 8, 20000 ticks,
/// seed 7, a chaos kill every 1000 ticks (50 s of simulated time at dt = 0.05).
const MIXED: [&str; 22] = [
    "--n",
    "8",
    "--steps",
    "20000",
    "--seed",
    "7",
    "--dt",
    "0.05",
    "--kill",
    "2@300+50",
    "--kill",
    "5@900",
    "--hang",
    "3@1500+20",
    "--kill-plant",
    "4500",
    "--chaos-kill-every",
    "50000",
    "--chaos-seed",
    "7",
    "--outage-ticks",
    "3",
];

/// One fault event as it must be in every run: tick, agent, cause, injected, recovered tick.
type Event = (u64, Option<u64>, String, bool, Option<u64>);

/// What must not change from one run to the next: the events' ticks, agents, causes and
/// recoveries.
fn events(r: &Value) -> Vec<Event> {
    fault_events(r)
        .iter()
        .map(|e| {
            (
                e["tick"].as_u64().unwrap(),
                e["agent"].as_u64(),
                e["cause"].as_str().unwrap().to_string(),
                e["injected"].as_bool().unwrap(),
                e["recovered_tick"].as_u64(),
            )
        })
        .collect()
}

/// One busy process per CPU, killed and reaped when the guard drops.
fn load_every_cpu() -> Reaper {
    let cpus = std::thread::available_parallelism().map_or(2, |n| n.get());
    Reaper(
        (0..cpus)
            .map(|_| {
                Command::new("sh")
                    .args(["-c", "while :; do :; done"])
                    .stdin(Stdio::null())
                    .spawn()
                    .unwrap()
            })
            .collect(),
    )
}

#[test]
fn a_lockstep_run_with_faults_is_the_same_idle_and_under_load() {
    let idle = {
        let ns = Namespace::unique();
        let done = run(&ns, &MIXED);
        assert_nothing_left(&ns);
        done.report
    };
    let loaded = {
        let load = load_every_cpu();
        let ns = Namespace::unique();
        let done = run(&ns, &MIXED);
        drop(load);
        assert_nothing_left(&ns);
        done.report
    };
    for r in [&idle, &loaded] {
        assert_eq!(r["ticks"].as_u64(), Some(20_000), "{r}");
        let evs = events(r);
        // The scheduled faults at their ticks, each recovered where its outage ends.
        let at = |tick: u64, agent: u64| {
            evs.iter()
                .find(|e| e.0 == tick && e.1 == Some(agent))
                .unwrap_or_else(|| panic!("no event of agent {agent} at {tick}: {evs:?}"))
                .clone()
        };
        assert_eq!(at(300, 2).4, Some(350));
        assert_eq!(at(900, 5).4, Some(903));
        let hang = at(1500, 3);
        assert_eq!(
            (hang.2.as_str(), hang.3, hang.4),
            ("hung", true, Some(1520))
        );
        assert!(evs.iter().any(|e| e.0 == 4500 && e.2 == "plant-killed"));
        let chaos = evs.iter().filter(|e| e.2 == "chaos").count() as u64;
        let skipped = r["faults"]["chaos_skipped"].as_u64().unwrap();
        assert_eq!(chaos + skipped, 19, "a draw every 1000 ticks: {evs:?}");
        // Only injected faults: nothing the machine's speed could add.
        assert!(evs.iter().all(|e| e.3), "{evs:?}");
        assert_euler_with_held(r, &MIXED, 20_000);
    }
    assert_eq!(held(&idle), held(&loaded));
    assert_eq!(events(&idle), events(&loaded));
    let (a, b) = (
        points(&idle["final_positions"]),
        points(&loaded["final_positions"]),
    );
    let bits = |p: &[[f64; 2]]| {
        p.iter()
            .map(|q| [q[0].to_bits(), q[1].to_bits()])
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&a), bits(&b), "final positions, bit for bit");
}

#[test]
fn lockstep_chaos_kills_once_per_interval_of_simulated_time() {
    let ns = Namespace::unique();
    let args = [
        "--steps",
        "20000",
        "--dt",
        "0.05",
        "--chaos-kill-every",
        "50000",
    ];
    let done = run(&ns, &args);
    let r = &done.report;
    assert_nothing_left(&ns);
    let chaos: Vec<&Value> = fault_events(r)
        .iter()
        .filter(|e| e["cause"] == "chaos")
        .collect();
    // Ticks 1000, 2000, ..., 19000: the run has no tick 20000.
    assert_eq!(chaos.len(), 19, "{}", r["faults"]);
    for (j, ev) in chaos.iter().enumerate() {
        assert_eq!(ev["tick"].as_u64(), Some(1000 * (j as u64 + 1)), "{ev}");
        assert_eq!(ev["restarted"], true, "{ev}");
        // restart_backoff_ms = 20 is less than a tick of 50 ms: a one-tick outage.
        assert_eq!(
            ev["recovered_tick"].as_u64(),
            Some(1000 * (j as u64 + 1) + 1)
        );
    }
    assert_eq!(r["faults"]["restarted"].as_u64(), Some(19));
    assert_euler_with_held(r, &args, 20_000);
}

#[test]
fn the_default_scenario_with_two_kills_converges_in_6000_ticks() {
    let ns = Namespace::unique();
    let args = ["--steps", "6000", "--kill", "2@300", "--kill", "5@900"];
    let done = run(&ns, &args);
    let r = &done.report;
    assert_nothing_left(&ns);
    let h = held(r);
    // The default outage: restart_backoff_ms = 20 of simulated time, less than one tick.
    assert_eq!(h[1], vec![[300, 300]]);
    assert_eq!(h[4], vec![[900, 900]]);
    assert!(
        r["symmetry"]["cnv_reduction"].as_f64().unwrap() < 1e-6,
        "{}",
        r["symmetry"]
    );
    assert_euler_with_held(r, &args, 6000);
}

#[test]
fn a_bad_outage_is_refused_with_exit_2() {
    for args in [
        ["--kill", "2@300+0"],
        ["--kill", "2@300+x"],
        ["--outage-ticks", "0"],
        ["--hang", "9@3+1"],
    ] {
        let out = e2e::supervisor()
            .arg("run")
            .args(args)
            .stdin(Stdio::null())
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains("error"), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
}
