//! Startup of a larger swarm: every agent connects before the first tick and none is held,
//! and the report says how long startup took and how much memory the processes use.

use e2e::{Namespace, held, run};

#[test]
fn every_agent_of_a_larger_swarm_connects_and_the_report_gives_startup_and_memory() {
    let ns = Namespace::unique();
    let done = run(&ns, &["--n", "48", "--steps", "100"]);
    let r = &done.report;
    assert_eq!(r["ticks"].as_u64(), Some(100));
    for (i, h) in held(r).iter().enumerate() {
        assert!(h.is_empty(), "agent {} was held: {h:?}", i + 1);
    }
    assert_eq!(r["timing"]["degraded_ticks"].as_u64(), Some(0));
    let t = &r["timing"];
    let spawn = t["spawn_ms"].as_f64().expect("spawn_ms");
    let startup = t["startup_ms"].as_f64().expect("startup_ms");
    assert!(0.0 < spawn && spawn < startup, "{t}");
    let m = &r["memory"];
    assert_eq!(m["agents_sampled"].as_u64(), Some(16), "{m}");
    for key in [
        "agent_pss_kib",
        "agent_pss_kib_max",
        "plant_pss_kib",
        "supervisor_pss_kib",
    ] {
        assert!(m[key].as_u64().is_some_and(|kib| kib > 0), "{key}: {m}");
    }
    assert!(m["agent_pss_kib"].as_u64() <= m["agent_pss_kib_max"].as_u64());
}

/// The supervisor holds about five files per agent once the run's services exist, and
/// iceoryx2 opens some of them without close-on-exec; an agent started with a copy of them
/// kept about one per agent of the run for its whole life. Started from the thread that took
/// its copy of the supervisor's files before the services existed, an agent holds only its
/// own, a few dozen, whatever the run's size.
#[test]
fn an_agent_holds_only_its_own_files_however_many_the_supervisor_holds() {
    let ns = Namespace::unique();
    let n = 160;
    let done = run(&ns, &["--n", &n.to_string(), "--steps", "1000"]);
    let m = &done.report["memory"];
    let supervisor = m["supervisor_open_files"]
        .as_u64()
        .expect("supervisor_open_files");
    assert!(
        supervisor > 4 * n,
        "the supervisor holds {supervisor} files: {m}"
    );
    let agent = m["agent_open_files_max"]
        .as_u64()
        .expect("agent_open_files_max");
    assert!(
        agent < 64,
        "an agent holds {agent} files in a run of {n}: {m}"
    );
    assert_eq!(m["agents_sampled"].as_u64(), Some(16), "{m}");
}

/// A run of 128 agents needs more than 256 open files in its plant and its supervisor: it runs
/// all the same under a soft limit of 256 (the supervisor raises it to the hard limit, which
/// its children inherit), and every agent connects.
#[test]
fn a_run_whose_soft_open_files_limit_is_too_low_raises_it() {
    let ns = Namespace::unique();
    let supervisor = e2e::bin_dir().join("supervisor");
    let out = std::process::Command::new("sh")
        .arg("-c")
        .arg("ulimit -Sn 256 && exec \"$0\" \"$@\"")
        .arg(&supervisor)
        .args(["run", "--json", "--live", "never", "--namespace", ns.name()])
        .args(e2e::PATIENT)
        .args(["--n", "128", "--steps", "20"])
        .output()
        .expect("sh starts the supervisor");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the run failed: {stderr}");
    let report: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("the report is JSON");
    assert_eq!(report["ticks"].as_u64(), Some(20), "{stderr}");
    for (i, h) in held(&report).iter().enumerate() {
        assert!(h.is_empty(), "agent {} was held: {h:?}", i + 1);
    }
    e2e::assert_nothing_left(&ns);
}
