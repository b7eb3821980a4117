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
