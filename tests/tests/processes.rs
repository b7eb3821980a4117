//! The runtime as processes: one OS process per agent while the run goes, every child reaped
//! after it, no process and nothing of the run's namespace left in shared memory; the report's
//! counts agree with n, the ticks and each other, and its figures with the formation's own;
//! n = 64 runs in lockstep; Ctrl-C still yields a report.

use std::collections::BTreeSet;
use std::process::Stdio;

use e2e::{
    Namespace, Proc, REALTIME_N4_UNTIL_STOPPED, Running, assert_euler, assert_nothing_left,
    assert_reaped, held, leftovers, points, processes_in, run, run_command, setup_of_flags,
    wait_for, wait_until_dead,
};
use formation::{SymmetryMeter, Vector2};
use serde_json::Value;
use wire::{Bus, Limits};

fn u(v: &Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("not a count: {v}"))
}

/// A filled percentile block: `count` values, ordered percentiles.
fn percentiles(p: &Value, what: &str) -> u64 {
    let at = |key: &str| {
        p[key]
            .as_f64()
            .unwrap_or_else(|| panic!("{what}.{key} is not filled: {p}"))
    };
    let (p50, p99, p999, max) = (at("p50"), at("p99"), at("p999"), at("max"));
    assert!(
        0.0 <= p50 && p50 <= p99 && p99 <= p999 && p999 <= max,
        "{what}: {p}"
    );
    u(&p["count"])
}

/// The agents' entries: labels 1..=n in order, at most one command per tick (and one for the
/// tick a stop interrupted), each `held` list ordered, disjoint, inside `0..ticks` and adding
/// up to `held_ticks`. Returns the ticks in which someone was held.
fn check_agents(r: &Value, n: usize) -> BTreeSet<u64> {
    let ticks = u(&r["ticks"]);
    let interrupted = u64::from(r["stopped"] == true);
    let agents = r["agents"].as_array().unwrap();
    assert_eq!(agents.len(), n);
    let mut someone_held = BTreeSet::new();
    for (i, (a, ranges)) in agents.iter().zip(held(r)).enumerate() {
        assert_eq!(u(&a["id"]), i as u64 + 1, "{a}");
        assert!(u(&a["commands"]) <= ticks + interrupted, "{a}");
        let mut next = 0;
        for [first, last] in &ranges {
            assert!(next <= *first && first <= last && *last < ticks, "{a}");
            next = last + 2; // adjacent ranges would have been one
            someone_held.extend(*first..=*last);
        }
        let held_ticks: u64 = ranges.iter().map(|[f, l]| l - f + 1).sum();
        assert_eq!(u(&a["held_ticks"]), held_ticks, "{a}");
    }
    someone_held
}

/// No fault happened: nobody killed, restarted or refused.
fn check_no_faults(r: &Value) {
    let f = &r["faults"];
    for key in [
        "killed",
        "restarted",
        "rejected_commands",
        "plant_restarts",
        "hung_injected",
    ] {
        assert_eq!(u(&f[key]), 0, "{key}: {f}");
    }
    assert_eq!(f["events"].as_array().map(Vec::len), Some(0), "{f}");
    for a in r["agents"].as_array().unwrap() {
        assert_eq!(u(&a["restarts"]), 0, "{a}");
    }
}

/// The theory and symmetry sections are the formation's figures for the run's scenario and
/// its final positions, to the bit.
fn check_figures(r: &Value, args: &[&str]) {
    let setup = setup_of_flags(args);
    let s = setup.spectrum();
    let theory = &r["theory"];
    assert_eq!(u(&theory["null_dim"]), s.null_dim as u64, "{theory}");
    assert_eq!(
        theory["lambda_min"].as_f64(),
        Some(s.lambda_min),
        "{theory}"
    );
    assert_eq!(
        theory["lambda_max"].as_f64(),
        Some(s.lambda_max),
        "{theory}"
    );
    assert_eq!(theory["dt_max"].as_f64(), Some(s.dt_max()), "{theory}");

    let last: Vec<Vector2<f64>> = points(&r["final_positions"])
        .iter()
        .map(|p| Vector2::new(p[0], p[1]))
        .collect();
    assert_eq!(last.len(), setup.formation.n());
    let meter = SymmetryMeter::new(&setup.formation);
    let end = meter.measure(&last);
    let start = meter.measure(&setup.initial);
    let sym = &r["symmetry"];
    assert_eq!(sym["edge_max"].as_f64(), Some(end.edge_max), "{sym}");
    assert_eq!(sym["self_max"].as_f64(), Some(end.self_max), "{sym}");
    assert_eq!(sym["cnv_full"].as_f64(), Some(end.cnv_full), "{sym}");
    assert_eq!(
        sym["cnv_reduction"].as_f64(),
        Some(end.cnv_full / start.cnv_full),
        "{sym}"
    );
}

/// The voluntary context switches of process `pid` so far (`/proc/PID/status`).
fn voluntary_switches(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    status
        .lines()
        .find_map(|l| l.strip_prefix("voluntary_ctxt_switches:"))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("no voluntary switches in {status}"))
}

#[test]
fn a_realtime_plant_sleeps_until_its_last_answer_not_at_every_one() {
    // Under SCHED_FIFO the plant does not poll, and a ring that wakes it takes the CPU from the
    // agent that rang: a plant woken by every answer would switch in and out n times a tick;
    // one that waits for the last answer, about twice (that wait, and the one for the next
    // tick).
    let ns = Namespace::unique();
    let n = 16;
    let args = [
        &e2e::realtime("16", "100", "100000")[..],
        &["--sched", "fifo"][..],
    ]
    .concat();
    let (running, processes) = Running::start_ready(&ns, &args, n);
    let bus = Bus::open(&ns, "watcher", Limits::for_n(n)).unwrap();
    let service = bus.state_service().unwrap();
    let state = bus.state_subscriber(&service).unwrap();
    let newest_tick = || {
        wait_for("a state", || {
            let mut newest = None;
            while let Some(s) = state.receive().unwrap() {
                newest = Some(s.user_header().tick);
            }
            newest
        })
    };
    // Past the start, where agents still connect.
    let from = wait_for("tick 50", || Some(newest_tick()).filter(|&k| k >= 50));
    let switched = voluntary_switches(processes.plant.pid);
    let to = wait_for("50 ticks more", || {
        Some(newest_tick()).filter(|&k| k >= from + 50)
    });
    let per_tick = (voluntary_switches(processes.plant.pid) - switched) as f64 / (to - from) as f64;
    // The watcher's node leaves the run before the run ends.
    drop((state, service, bus));
    let done = running.stop();
    assert_reaped(processes.all());
    assert_nothing_left(&ns);
    assert_eq!(done.report["stopped"], true);
    assert!(
        per_tick < n as f64 / 4.0,
        "the plant switched {per_tick:.1} times a tick with {n} agents"
    );
}

#[test]
fn realtime_n8_runs_as_separate_processes_and_leaves_nothing() {
    let ns = Namespace::unique();
    let (n, steps) = (8, 150);
    let args = e2e::realtime("8", "100", "150");
    let (running, processes) = Running::start_with_children(&ns, &args, n);
    let supervisor_pid = running.pid();
    let done = running.wait();
    let r = &done.report;

    // One OS process per agent: n processes at once, none of them the plant or the supervisor,
    // and they are the ones the report names.
    let agents = processes.agent_pids();
    assert_eq!(agents.len(), n);
    assert!(!agents.contains(&processes.plant.pid));
    assert!(!agents.contains(&supervisor_pid));
    let reported: Vec<u32> = r["agents"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| u(&a["pid"]) as u32)
        .collect();
    assert_eq!(reported.iter().copied().collect::<BTreeSet<u32>>(), agents);
    assert_eq!(reported.len(), n);
    // The supervisor reaped every child before it exited; nothing of the run is left.
    assert_reaped(processes.all());
    assert_nothing_left(&ns);

    assert_eq!(r["mode"], "realtime");
    assert_eq!(u(&r["n"]), n as u64);
    assert_eq!(u(&r["ticks"]), steps);
    assert_eq!(r["stopped"], false);
    assert_eq!(r["t"].as_f64(), Some(steps as f64 * 0.05));
    check_no_faults(r);
    let someone_held = check_agents(r, n);

    // The timing counts, whatever the machine's speed: every tick's commands were either all
    // in before the next tick (it has a cycle time) or not (a deadline miss); every tick but
    // the first has a period; a tick without a miss has a latency from every agent, and only
    // commands that came in their own tick have one.
    let t = &r["timing"];
    assert_eq!(u(&t["telemetry_lost"]), 0, "{t}");
    let misses = u(&t["deadline_misses"]);
    assert_eq!(
        percentiles(&t["cycle_us"], "cycle_us") + misses,
        steps,
        "{t}"
    );
    assert_eq!(
        percentiles(&t["period_jitter_us"], "period_jitter_us"),
        steps - 1
    );
    let latencies = percentiles(&t["command_latency_us"], "command_latency_us");
    let per_agent: Vec<u64> = r["agents"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| u(&a["commands"]))
        .collect();
    // Each agent answered (in 150 ticks, however late).
    assert!(per_agent.iter().all(|&c| c > 0), "{per_agent:?}");
    let commands: u64 = per_agent.iter().sum();
    assert!(
        n as u64 * (steps - misses) <= latencies && latencies <= commands,
        "latencies {latencies}, commands {commands}, misses {misses}: {t}"
    );
    // A tick is degraded when some agent was held (had no fresh command); each held agent in a
    // tick is one stale command.
    assert_eq!(u(&t["degraded_ticks"]), someone_held.len() as u64, "{t}");
    let held_ticks: u64 = r["agents"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| u(&a["held_ticks"]))
        .sum();
    assert_eq!(u(&t["stale_commands"]), held_ticks, "{t}");
    assert!(t["wall_s"].as_f64().is_some_and(|s| s > 0.0), "{t}");

    check_figures(r, &args);
}

#[test]
fn a_warm_up_is_left_out_of_the_timing_figures_only_and_the_period_log_holds_their_samples() {
    let ns = Namespace::unique();
    let dir = e2e::TempDir::new("period-log");
    let log = dir.path().join("periods.txt");
    let (n, steps, warmup) = (4, 300, 100);
    let args = [
        &e2e::realtime("4", "1000", "300")[..],
        &[
            "--warmup-ticks",
            "100",
            "--period-log",
            log.to_str().unwrap(),
        ][..],
    ]
    .concat();
    let done = Running::start(&ns, &args).wait();
    let r = &done.report;
    assert_nothing_left(&ns);
    let t = &r["timing"];
    assert_eq!(u(&t["warmup_ticks"]), warmup, "{t}");
    assert_eq!(u(&r["ticks"]), steps);
    // Every tick from the warm-up's end has a period (tick 100's counted from tick 99).
    let jitter = &t["period_jitter_us"];
    assert_eq!(
        percentiles(jitter, "period_jitter_us"),
        steps - warmup,
        "{t}"
    );
    // The plant's period log: every tick's period, none for the first; the report's figures
    // are those of its ticks from the warm-up on.
    let text = std::fs::read_to_string(&log).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len() as u64, steps, "{text}");
    assert_eq!(lines[0], "-");
    let periods: Vec<f64> = lines[1..]
        .iter()
        .map(|l| {
            l.parse::<u64>()
                .unwrap_or_else(|_| panic!("not a period: {l}")) as f64
        })
        .collect();
    let worst_us = periods[warmup as usize - 1..]
        .iter()
        .map(|p| (p - 1e6).abs() / 1e3)
        .fold(0.0, f64::max);
    let reported_us = jitter["max"].as_f64().unwrap();
    // The report's histogram keeps 3 significant digits, its microseconds 3 decimals.
    assert!(
        (worst_us - reported_us).abs() <= worst_us * 1e-3 + 1e-3,
        "the log's worst {worst_us} us, the report's {reported_us} us"
    );
    let cycles = percentiles(&t["cycle_us"], "cycle_us");
    assert!(0 < cycles && cycles <= steps - warmup, "{t}");
    let latencies = percentiles(&t["command_latency_us"], "command_latency_us");
    assert!(latencies <= n * (steps - warmup), "{t}");
    // The commands are counted over the whole run.
    let commands: u64 = r["agents"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| u(&a["commands"]))
        .sum();
    assert!(
        commands > latencies,
        "commands {commands}, latencies {latencies}"
    );
}

#[test]
fn lockstep_n64_completes() {
    let ns = Namespace::unique();
    let (n, steps) = (64, 40);
    let args = ["--n", "64", "--steps", "40"];
    let done = run(&ns, &args);
    let r = &done.report;
    assert_nothing_left(&ns);
    assert_eq!(r["mode"], "lockstep");
    assert_eq!(u(&r["n"]), n as u64);
    assert_eq!(u(&r["ticks"]), steps);
    check_no_faults(r);
    // With timeouts no machine reaches, lockstep waits for every agent in every tick: each
    // tick is complete, each agent answered each tick once, nobody was held.
    let someone_held = check_agents(r, n);
    assert!(someone_held.is_empty(), "{someone_held:?}");
    let agents = r["agents"].as_array().unwrap();
    for a in agents {
        assert_eq!(u(&a["commands"]), steps, "{a}");
    }
    let pids: BTreeSet<u64> = agents.iter().map(|a| u(&a["pid"])).collect();
    assert_eq!(pids.len(), n, "one process per agent");
    let t = &r["timing"];
    assert_eq!(u(&t["telemetry_lost"]), 0, "{t}");
    assert_eq!(u(&t["degraded_ticks"]), 0, "{t}");
    assert_eq!(percentiles(&t["cycle_us"], "cycle_us"), steps);
    assert_eq!(
        percentiles(&t["command_latency_us"], "command_latency_us"),
        n as u64 * steps
    );
    // The positions are forward Euler of the law, bit for bit.
    assert_euler(r, &args, steps);
    check_figures(r, &args);
}

#[test]
fn ctrl_c_stops_the_run_and_still_reports() {
    let ns = Namespace::unique();
    let steps = 100_000;
    // Stop once every child handles a stop request and the run has done some ticks.
    let (running, processes) = Running::start_ready(&ns, &REALTIME_N4_UNTIL_STOPPED, 4);
    let ticked = 10;
    {
        let bus = Bus::open(&ns, "observer", Limits::for_n(4)).unwrap();
        let state = bus.state_subscriber(&bus.state_service().unwrap()).unwrap();
        wait_for(&format!("the run to reach tick {ticked}"), || {
            let mut newest = None;
            while let Some(s) = state.receive().unwrap() {
                newest = Some(s.user_header().tick);
            }
            newest.filter(|&k| k >= ticked)
        });
    }
    let done = running.stop();
    let r = &done.report;
    assert_reaped(processes.all());
    assert_nothing_left(&ns);

    assert_eq!(r["stopped"], true, "{r}");
    let ticks = u(&r["ticks"]);
    assert!(ticked <= ticks && ticks < steps, "{ticks}");
    assert_eq!(r["t"].as_f64(), Some(ticks as f64 * 0.05), "{r}");
    check_no_faults(r);
    check_agents(r, 4);
}

/// Children die with a supervisor that is killed, and the namespace cleanup removes what the
/// crashed run left in shared memory.
#[test]
fn children_die_with_a_killed_supervisor_and_cleanup_removes_the_rest() {
    let ns = Namespace::unique();
    let mut command = run_command(&ns, &REALTIME_N4_UNTIL_STOPPED);
    command.stdout(Stdio::null()).stderr(Stdio::null());
    let (running, processes) = Running::spawn_with_children(command, &ns, 4);
    running.kill();
    wait_until_dead(processes.all());
    assert_eq!(processes_in(&ns), Vec::<Proc>::new());
    assert!(
        !leftovers(&ns).is_empty(),
        "a killed supervisor leaves its node"
    );
    ns.cleanup().unwrap();
    assert_eq!(leftovers(&ns), Vec::<std::path::PathBuf>::new());
}

/// A plant or agent told that its supervisor is a process that is not its parent (the
/// supervisor died before the child asked to die with it) does not run, and says why; a value
/// that is no pid is named.
#[test]
fn a_child_whose_supervisor_is_gone_does_not_run() {
    for (role, value, says) in [
        ("plant", "1", "is gone"),
        ("agent", "1", "is gone"),
        ("plant", "not-a-pid", "FORMATION_PARENT_PID"),
    ] {
        let ns = Namespace::unique();
        let mut args = vec![role, "--namespace", ns.name(), "--scenario", "-"];
        if role == "agent" {
            args.extend(["--id", "1"]);
        }
        let out = std::process::Command::new(e2e::bin_dir().join("supervisor"))
            .args(&args)
            .env(wire::parent::PARENT_VAR, value)
            .stdin(Stdio::null())
            .output()
            .expect("the supervisor binary starts");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{role} ran: {stderr}");
        assert!(stderr.contains(says), "{role} with {value}: {stderr}");
        assert_nothing_left(&ns);
    }
}
