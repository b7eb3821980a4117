//! One conformance suite, instantiated for every transport: each must run the same lockstep
//! protocol, collect exactly one answer per agent and tick, equal forward Euler of the law
//! (if it carries the law), run in realtime mode, and leave no process or mapping file behind.

use std::path::PathBuf;
use std::time::Duration;

use bench::protocol::{self, Figures, Mode, Spec, Transport};
use bench::runtime::Runtime;
use bench::transports;

fn spec(n: usize, ticks: u64, warmup: u64, mode: Mode) -> Spec {
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_bench"));
    Spec {
        n,
        ticks,
        warmup,
        poll_us: 20,
        runtime_poll_us: None,
        runtime: Runtime::embedded_in(exe.clone()),
        agent_exe: exe,
        before: None,
        pin: None,
        tick_timeout: Duration::from_secs(20),
        mode,
    }
}

/// Our own files (this process's prefixes: floor mappings, temporary files, iceoryx2
/// namespaces) in /dev/shm and the temporary directory.
fn own_files() -> Vec<String> {
    let pid = std::process::id();
    let mine = [
        format!("{}{pid}_", bench::shm::PREFIX),
        format!("fm_bench{pid:x}n"),
    ];
    [PathBuf::from(bench::shm::SHM_DIR), std::env::temp_dir()]
        .iter()
        .flat_map(|dir| std::fs::read_dir(dir).into_iter().flatten().flatten())
        .filter_map(|e| e.file_name().to_str().map(str::to_string))
        .filter(|name| mine.iter().any(|m| name.starts_with(m)))
        .collect()
}

/// Children of this process not yet reaped (zombies too).
fn children() -> Vec<u32> {
    platform::proc::children_of(std::process::id())
        .expect("/proc lists the processes")
        .into_iter()
        .map(|child| child.pid)
        .collect()
}

/// Every run this suite asks for is one the transport can do: a transport that cannot run
/// (the runtime's `plant`, `agent` or `supervisor` binary missing, e.g. after `cargo test -p
/// bench` alone) fails the suite instead of passing it untested.
#[track_caller]
fn assert_available(t: &dyn Transport, s: &Spec) {
    if let Some(reason) = t.unavailable(s) {
        panic!(
            "the {} transport cannot run n = {} ({:?}): {reason} (the runtime is inside the \
             bench executable: it can always run)",
            t.name(),
            s.n,
            s.mode
        );
    }
}

fn lockstep_matches_euler(t: &dyn Transport, n: usize) {
    let s = spec(n, 60, 15, Mode::Lockstep);
    assert_available(t, &s);
    let run = t.run(&s).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(run.ticks, 60);
    assert_eq!(run.cycle.len(), 60, "one cycle time per recorded tick");
    assert_eq!(
        run.answers,
        (n as u64) * s.total_ticks(),
        "one answer per agent and tick"
    );
    assert!(run.cycle.min() > 0);
    // The run between hosts reports its link's own round trip, measured in the same run.
    match run.link_rtt {
        Some(rtt) => {
            assert_eq!(t.name(), "remote");
            assert!(rtt.p50 > 0.0 && rtt.p99 >= rtt.p50 && rtt.max >= rtt.p99);
        }
        None => assert_ne!(t.name(), "remote", "remote reports the bridge's round trip"),
    }
    match run.final_positions {
        Some(p) => {
            assert!(t.carries_law());
            let (formation, initial) = protocol::workload(n).unwrap();
            let expected = formation.euler(&initial, protocol::DT, s.total_ticks());
            assert_eq!(p.len(), n);
            for (got, want) in p.iter().zip(&expected) {
                let err = (got - want).norm();
                assert!(
                    err <= 1e-9 * want.norm().max(1.0),
                    "{}: {got:?} != {want:?}",
                    t.name()
                );
            }
            // The run did move the agents (the law was really applied).
            let moved = initial
                .iter()
                .zip(&p)
                .map(|(a, b)| (a - b).norm())
                .fold(0.0, f64::max);
            assert!(moved > 1e-3);
        }
        None => assert!(!t.reports_positions()),
    }
}

fn realtime_runs(t: &dyn Transport, n: usize) {
    let s = spec(n, 40, 5, Mode::Realtime { rate_hz: 500.0 });
    assert_available(t, &s);
    let run = t.run(&s).unwrap_or_else(|e| panic!("{e}"));
    let rt = run.realtime.expect("realtime figures");
    if matches!(
        t.name(),
        "iceoryx2" | "iceoryx2-fifo" | "iceoryx2-fifo-plant"
    ) {
        assert!(
            matches!(rt.period_jitter, Figures::Samples(_)),
            "this build's plant logs every tick's period"
        );
    }
    match &rt.period_jitter {
        Figures::Samples(jitter) => {
            assert_eq!(jitter.len(), 40, "one jitter sample per recorded tick")
        }
        // A build of the runtime without `--period-log` reports percentiles of its own.
        Figures::Reported(p) => assert!(p.max >= p.p50),
    }
    assert_eq!(
        run.cycle.len() + rt.deadline_misses,
        40,
        "each recorded tick is either complete or a miss"
    );
    if t.carries_law() {
        assert!(rt.command_latency.percentiles().is_some());
        // Every in-bench plant ages the commands it uses; the runtime does not report ages.
        let runtime = t.name().starts_with("iceoryx2");
        assert_eq!(
            rt.command_age.and_then(|a| a.percentiles()).is_some(),
            !runtime,
            "command ages"
        );
    }
    assert_eq!(run.final_positions.is_some(), t.reports_positions());
}

fn leaves_nothing_behind() {
    assert_eq!(own_files(), Vec::<String>::new(), "files left");
    assert_eq!(children(), Vec::<u32>::new(), "child processes left");
}

/// Runs serially: the checks for leftover children and files look at the whole process.
fn conformance(t: &dyn Transport) {
    for n in [2, 5] {
        if n < 3 && (t.name().starts_with("iceoryx2") || t.name() == "remote") {
            assert!(t.unavailable(&spec(n, 1, 0, Mode::Lockstep)).is_some());
            continue; // the runtime starts at n = 3
        }
        if !t.supports_lockstep() {
            assert!(t.unavailable(&spec(n, 1, 0, Mode::Lockstep)).is_some());
            continue;
        }
        lockstep_matches_euler(t, n);
        leaves_nothing_behind();
    }
    if t.supports_realtime() {
        realtime_runs(t, 4);
        leaves_nothing_behind();
    } else {
        let realtime = spec(4, 1, 0, Mode::Realtime { rate_hz: 500.0 });
        assert!(t.unavailable(&realtime).is_some());
    }
}

static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

macro_rules! conformance_for {
    ($test:ident, $name:literal) => {
        #[test]
        fn $test() {
            let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
            let t = transports::by_name($name).expect("known transport");
            assert_eq!(t.name(), $name);
            conformance(t.as_ref());
        }
    };
}

conformance_for!(floor_poll, "floor-poll");
conformance_for!(floor_poll_per_agent, "floor-poll-per-agent");
conformance_for!(floor_poll_runtime, "floor-poll-runtime");
conformance_for!(floor_packed, "floor-packed");
conformance_for!(iceoryx2, "iceoryx2");
conformance_for!(iceoryx2_fifo, "iceoryx2-fifo");
conformance_for!(iceoryx2_fifo_plant, "iceoryx2-fifo-plant");
conformance_for!(floor_block, "floor-block");
conformance_for!(udp, "udp");
conformance_for!(zenoh, "zenoh");
conformance_for!(remote, "remote");
conformance_for!(threads, "threads");
conformance_for!(timer, "timer");
conformance_for!(timer_fifo, "timer-fifo");

/// Every transport name of the command line, each `floor` expanded.
fn every_transport() -> Vec<&'static str> {
    transports::NAMES
        .into_iter()
        .flat_map(transports::expand)
        .collect()
}

#[test]
fn every_name_is_a_transport() {
    assert_eq!(transports::expand("floor"), transports::floor::VARIANTS);
    assert!(transports::by_name("floor").is_none());
    for name in every_transport() {
        assert_eq!(transports::by_name(name).map(|t| t.name()), Some(name));
    }
    assert!(transports::by_name("tcp").is_none());
}

#[test]
fn pinned_runs_and_a_second_build_of_the_runtime() {
    let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let cpus = wire::affinity::allowed_cpus().unwrap();
    for name in every_transport() {
        let t = transports::by_name(name).expect("known transport");
        if !t.supports_lockstep() {
            continue;
        }
        let mut s = spec(5, 30, 5, Mode::Lockstep);
        // `--pin` (with one CPU there is nothing to spread) and `--before-dir` (the same build).
        s.pin = (cpus.len() > 1).then(|| cpus.clone());
        s.before = Some(s.runtime.clone());
        if name == "python" {
            // Its default Python is this venv with `formation_runtime`, made when missing.
            e2e::python_controller::python_with_runtime();
        }
        assert_available(t.as_ref(), &s);
        let run = t.run(&s).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(run.ticks, 30, "{name}");
        assert_eq!(run.answers, 5 * s.total_ticks(), "{name}");
        leaves_nothing_behind();
    }
    assert_eq!(
        wire::affinity::allowed_cpus().unwrap(),
        cpus,
        "the plants' CPU sets are restored"
    );
}
