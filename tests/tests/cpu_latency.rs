//! `run --cpu-latency-us`: the CPUs' wake-up latency limit (PM QoS, `/dev/cpu_dma_latency`) is
//! in force while the run lasts and gone once it has ended. The tests run as root, who alone may
//! make the request; no other test of this binary makes one.

use e2e::procs::role;
use e2e::{Namespace, Running, assert_nothing_left, processes_in, wait_for};
use platform::power::cpu_latency_in_force;

#[test]
fn the_wake_up_latency_asked_for_holds_while_the_run_lasts_and_ends_with_it() {
    let before = cpu_latency_in_force().expect("the PM QoS device is readable");
    assert!(
        before > 7,
        "a request of 7 us or less is in force already: {before} us"
    );
    let ns = Namespace::unique();
    let running = Running::start(
        &ns,
        &[
            &e2e::realtime("4", "200", "1000000000")[..],
            &["--cpu-latency-us", "7"][..],
        ]
        .concat(),
    );
    wait_for("the run's request in force and its agents started", || {
        let agents = processes_in(&ns)
            .iter()
            .filter(|p| role(p) == Some("agent"))
            .count();
        (agents == 4).then_some(())?;
        cpu_latency_in_force().filter(|&us| us == 7)
    });
    // A run stopped before its first tick fails (exit 1): stop it once it ticks.
    e2e::wait_until_ticking(&ns, 4);
    let done = running.stop();
    assert!(done.report["ticks"].as_u64().is_some(), "the run reported");
    assert_eq!(
        cpu_latency_in_force(),
        Some(before),
        "the request ended with the run"
    );
    assert_nothing_left(&ns);
}

#[test]
fn a_wake_up_latency_too_large_for_the_device_is_refused_before_anything_starts() {
    let ns = Namespace::unique();
    let out = e2e::run_command(
        &ns,
        &[
            "--n",
            "4",
            "--steps",
            "10",
            "--cpu-latency-us",
            "4000000000",
        ],
    )
    .output()
    .expect("the supervisor runs");
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("cpu_latency_us"), "{stderr}");
    assert_nothing_left(&ns);
}
