//! Supervision and fault injection with real processes and real signals: killed agents are
//! restarted and the run still equals forward Euler once their held ticks are accounted for; a
//! killed plant resumes at the same tick with the same state; a hung agent and one that never
//! connects are replaced; a second process for an agent cannot write its board, and a rogue
//! with its token cannot steer; a SIGKILLed supervisor leaves no process, and the next run
//! removes its files. Fixed seeds, no wall-clock assertions: timeouts are generous and every
//! deadline only bounds how long a test waits for something that must happen.

use std::path::PathBuf;
use std::process::{Command, Stdio};

use e2e::{
    Namespace, PATIENT, Proc, Running, TempDir, agent_wrapper, assert_euler,
    assert_euler_with_held, assert_nothing_left, assert_stopped_undisturbed, bin_dir, cmdline,
    fault_events, held, leftovers, parse_report, points, processes_in, run, run_command_at,
    setup_of_flags as setup_of, wait_for, wait_until_dead,
};
use serde_json::Value;
use wire::boards::BoardWriterError;
use wire::payload::RosterEntry;
use wire::{Bus, Limits};

#[test]
fn killed_agents_are_restarted_and_the_run_is_euler_with_their_held_ticks() {
    let ns = Namespace::unique();
    // The fault-free run reaches cnv_reduction 1e-6 after ~4000 ticks; a killed agent is held
    // for as many ticks as its restart takes, so leave plenty after the faults.
    let args = ["--steps", "100000", "--kill", "2@1000", "--kill", "5@2000"];
    let done = run(&ns, &args);
    let r = &done.report;
    assert_nothing_left(&ns);
    assert_eq!(r["ticks"].as_u64(), Some(100_000));
    assert_eq!(r["timing"]["telemetry_lost"].as_u64(), Some(0), "{r}");

    let evs = fault_events(r);
    assert_eq!(evs.len(), 2, "{r}");
    for (ev, (agent, tick)) in evs.iter().zip([(2, 1000), (5, 2000)]) {
        assert_eq!(ev["agent"].as_u64(), Some(agent), "{ev}");
        assert_eq!(ev["cause"], "killed");
        assert_eq!(ev["injected"], true);
        assert_eq!(
            ev["tick"].as_u64(),
            Some(tick),
            "lockstep faults happen at their tick"
        );
        assert_eq!(ev["restarted"], true);
        let old = ev["pid"].as_u64().unwrap();
        let new = ev["new_pid"].as_u64().unwrap();
        assert_ne!(old, new);
        assert!(
            ev["recovery_ms"].as_f64().is_some_and(|ms| ms > 0.0),
            "{ev}"
        );
        let a = &r["agents"][agent as usize - 1];
        assert_eq!(a["restarts"].as_u64(), Some(1), "{a}");
        assert_eq!(a["pid"].as_u64(), Some(new));
        // Held from the fault's tick until the new process's first accepted command.
        let recovered = ev["recovered_tick"].as_u64().unwrap();
        assert_eq!(held(r)[agent as usize - 1], vec![[tick, recovered - 1]]);
    }
    assert_eq!(r["faults"]["killed"].as_u64(), Some(2));
    assert_eq!(r["faults"]["restarted"].as_u64(), Some(2));
    for (i, h) in held(r).iter().enumerate() {
        if i != 1 && i != 4 {
            assert!(h.is_empty(), "agent {} was held: {h:?}", i + 1);
            assert_eq!(r["agents"][i]["restarts"].as_u64(), Some(0));
        }
    }
    assert!(
        r["symmetry"]["cnv_reduction"].as_f64().unwrap() < 1e-6,
        "the run still converges: {}",
        r["symmetry"]
    );

    assert_euler_with_held(r, &args, 100_000);
}

#[test]
fn a_killed_plant_resumes_at_the_same_tick_with_the_same_state() {
    let ns = Namespace::unique();
    let dir = TempDir::new("plantkill");
    let log = dir.path().join("run.jsonl");
    let log_arg = log.to_str().unwrap();
    let args = [
        "--steps",
        "3000",
        "--kill-plant",
        "1500",
        "--log",
        log_arg,
        "--log-every",
        "1",
    ];
    let done = run(&ns, &args);
    let r = &done.report;
    assert_nothing_left(&ns);

    let evs = fault_events(r);
    assert_eq!(evs.len(), 1, "{r}");
    let ev = &evs[0];
    assert!(ev["agent"].is_null());
    assert_eq!(ev["cause"], "plant-killed");
    assert_eq!(ev["tick"].as_u64(), Some(1500));
    assert_eq!(
        ev["recovered_tick"].as_u64(),
        Some(1500),
        "resumed where it died"
    );
    assert_ne!(ev["pid"], ev["new_pid"]);
    assert_eq!(r["faults"]["plant_restarts"].as_u64(), Some(1));
    assert_eq!(r["timing"]["degraded_ticks"].as_u64(), Some(0), "{r}");
    assert_eq!(r["timing"]["telemetry_lost"].as_u64(), Some(0), "{r}");
    for a in r["agents"].as_array().unwrap() {
        assert_eq!(
            a["restarts"].as_u64(),
            Some(0),
            "agents reconnect by themselves"
        );
        assert_eq!(a["held_ticks"].as_u64(), Some(0));
    }

    // The final state is the fault-free Euler result, bit for bit.
    assert_euler(r, &args, 3000);

    // The log has every tick once, and every step is one Euler step of the logged commands.
    let lines: Vec<Value> = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // After the ticks the log has the run's fault lines: a reader takes the kind it wants.
    let ticks: Vec<&Value> = lines[1..].iter().filter(|l| l["kind"] == "tick").collect();
    let numbers: Vec<u64> = ticks.iter().map(|t| t["tick"].as_u64().unwrap()).collect();
    assert_eq!(numbers, (0..=3000).collect::<Vec<u64>>());
    let dt = setup_of(&args).scenario.formation.dt;
    for pair in ticks.windows(2) {
        let p = points(&pair[0]["positions"]);
        let u = points(&pair[0]["commands"]);
        let next = points(&pair[1]["positions"]);
        for i in 0..p.len() {
            for c in 0..2 {
                assert_eq!(next[i][c], p[i][c] + dt * u[i][c], "{}", pair[0]["tick"]);
            }
        }
    }
}

#[test]
fn a_hung_agent_is_found_and_replaced() {
    let ns = Namespace::unique();
    // Lockstep: the injected hang is detected at its tick, the agent held for outage_ticks
    // ticks and then replaced.
    let args = [
        "--steps",
        "20000",
        "--hang",
        "3@300",
        "--agent-timeout-ms",
        "2000",
        "--startup-timeout-ms",
        "60000",
    ];
    let supervisor = bin_dir().join("supervisor");
    let done = parse_report(
        run_command_at(&supervisor, Some(&ns), &args)
            .output()
            .unwrap(),
    );
    let r = &done.report;
    assert_nothing_left(&ns);
    assert_eq!(r["faults"]["hung_injected"].as_u64(), Some(1));
    let evs = fault_events(r);
    let hung: Vec<&Value> = evs
        .iter()
        .filter(|e| e["agent"].as_u64() == Some(3) && e["cause"] == "hung")
        .collect();
    assert_eq!(hung.len(), 1, "{r}");
    let ev = hung[0];
    assert_eq!(ev["injected"], true);
    assert_eq!(ev["restarted"], true);
    assert!(
        ev["exit"].as_str().unwrap().contains("9"),
        "SIGKILLed: {ev}"
    );
    let old = ev["pid"].as_u64().unwrap() as u32;
    let a = &r["agents"][2];
    assert!(a["restarts"].as_u64().unwrap() >= 1, "{a}");
    assert_ne!(a["pid"].as_u64(), Some(u64::from(old)));
    assert!(a["held_ticks"].as_u64().unwrap() > 0);
    assert_eq!(r["ticks"].as_u64(), Some(20_000));

    assert_euler_with_held(r, &args, 20_000);
}

#[test]
fn an_agent_that_never_connects_is_replaced() {
    let ns = Namespace::unique();
    // Every agent goes through a wrapper (`--agent-exe`): agent 3's first incarnation only
    // sleeps (it never says hello), every other process is the real agent. The startup timeout
    // is long enough for any healthy agent to connect on a loaded machine.
    let dir = TempDir::new("neverconnects");
    let agent = agent_wrapper(
        dir.path(),
        r#"*" --id 3 "*"#,
        r#"[ "$FORMATION_INCARNATION" = 0 ] && exec sleep 600"#,
    );
    let agent_arg = agent.to_str().unwrap();
    let args = [
        "--n",
        "6",
        "--steps",
        "20000",
        "--startup-timeout-ms",
        "5000",
        "--agent-timeout-ms",
        "60000",
        "--agent-exe",
        agent_arg,
    ];
    let output = run_command_at(&bin_dir().join("supervisor"), Some(&ns), &args)
        .output()
        .unwrap();
    let done = parse_report(output);
    let r = &done.report;
    assert_nothing_left(&ns);
    assert_eq!(r["ticks"].as_u64(), Some(20_000), "{r}");
    let evs = fault_events(r);
    assert_eq!(evs.len(), 1, "{r}");
    let ev = &evs[0];
    assert_eq!(ev["agent"].as_u64(), Some(3), "{ev}");
    assert_eq!(ev["cause"], "never-connected");
    assert_eq!(ev["injected"], false);
    assert_eq!(ev["restarted"], true);
    let sleeper = ev["pid"].as_u64().unwrap() as u32;
    assert_ne!(cmdline(sleeper), ["sleep", "600"], "the sleeper was killed");
    assert_eq!(r["agents"][2]["restarts"].as_u64(), Some(1));
    // Agent 3 was held from the first tick until its second incarnation answered; nobody else.
    let held = held(r);
    let recovered = ev["recovered_tick"].as_u64().unwrap();
    assert_eq!(held[2], vec![[0, recovered - 1]]);
    for (i, h) in held.iter().enumerate() {
        if i != 2 {
            assert!(h.is_empty(), "agent {} was held: {h:?}", i + 1);
        }
    }
    assert_euler_with_held(r, &args, 20_000);
}

/// A run of 6 agents that lasts until it is stopped, with all its processes up and ticking (so
/// every agent holds its command board before a test meddles with one).
fn start_long_run(ns: &Namespace) -> Running {
    let (run, _) = Running::start_with_children(ns, &["--n", "6", "--steps", "1000000000"], 6);
    e2e::wait_until_ticking(ns, 6);
    run
}

/// Stops the run and checks that nothing disturbed it: no message refused, nobody held or
/// restarted, and the positions are forward Euler of the law, bit for bit.
fn stop_and_check_untouched(run: Running, ns: &Namespace) {
    let done = run.stop();
    let r = &done.report;
    assert_nothing_left(ns);
    assert_eq!(r["faults"]["rejected_commands"].as_u64(), Some(0));
    assert_stopped_undisturbed(r, &["--n", "6"]);
}

#[test]
fn a_second_agent_3_cannot_write_agent_3s_board() {
    let ns = Namespace::unique();
    let dir = TempDir::new("second");
    let scenario = dir.path().join("scenario.toml");
    std::fs::write(&scenario, "n = 6\n").unwrap();
    let running = start_long_run(&ns);
    {
        // A second `agent --id 3`, started by hand in the run's namespace: it gives up. (Killed
        // and reaped by the guard if it does not: a hang here is a failure, not a stuck test.)
        let mut second = e2e::Reaper::default();
        second.0.push(
            Command::new(bin_dir().join("agent"))
                .args(["--namespace", ns.name(), "--id", "3", "--scenario"])
                .arg(&scenario)
                .env_remove("FORMATION_TOKEN")
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap(),
        );
        let status = wait_for("the second agent 3 to give up", || {
            second.0[0].try_wait().unwrap()
        });
        assert!(!status.success());
        let mut stderr = String::new();
        if let Some(mut err) = second.0[0].stderr.take() {
            std::io::Read::read_to_string(&mut err, &mut stderr).unwrap();
        }
        assert!(stderr.contains("has a writer already"), "{stderr}");
        // Nor can any other process write it while agent 3 lives.
        let bus = Bus::open(&ns, "intruder", Limits::for_n(6)).unwrap();
        let board = bus.command_board(2, 0).unwrap();
        assert!(matches!(
            bus.command_writer(&board),
            Err(BoardWriterError::Taken(_))
        ));
    }
    stop_and_check_untouched(running, &ns);
}

#[test]
fn a_rogue_with_agent_3s_token_on_a_board_of_its_own_cannot_move_anyone() {
    let ns = Namespace::unique();
    let running = start_long_run(&ns);
    {
        // A rogue reads agent 3's token from the roster and writes huge commands as agent 3 on
        // the boards of agent 3's next incarnations and of agent 2's, for the current tick.
        let bus = Bus::open(&ns, "rogue", Limits::for_n(6)).unwrap();
        let writers: Vec<_> = [(2, 1), (2, 7), (1, 1)]
            .into_iter()
            .map(|(i, inc)| {
                bus.command_writer(&bus.command_board(i, inc).unwrap())
                    .unwrap()
            })
            .collect();
        let roster = bus
            .roster_subscriber(&bus.roster_service().unwrap())
            .unwrap();
        let state = bus.state_subscriber(&bus.state_service().unwrap()).unwrap();
        let bell = bus.doorbell(&bus.command_ready_service().unwrap()).unwrap();
        let mut token = None;
        let mut ticks = Vec::new();
        wait_for("200 ticks of the run, each answered by the rogue", || {
            while let Some(s) = roster.receive().unwrap() {
                let e: &[RosterEntry] = s.payload();
                token = Some(e[2].token);
            }
            while let Some(s) = state.receive().unwrap() {
                let h = *s.user_header();
                if let Some(token) = token {
                    for w in &writers {
                        w.write(wire::Command {
                            tick: h.tick,
                            u: [1e6, -1e6],
                            agent: 2,
                            kind: wire::Command::VELOCITY,
                            epoch: h.epoch,
                            token,
                            seq: h.tick + 1,
                            ..wire::Command::default()
                        });
                    }
                    bell.ring().unwrap();
                    ticks.push(h.tick);
                }
            }
            (ticks.len() >= 200).then_some(())
        });
    }
    stop_and_check_untouched(running, &ns);
}

/// The namespace a supervisor picked for itself (`p<pid>n0t...`), found in shared memory.
fn namespace_of(supervisor: u32) -> Option<Namespace> {
    let prefix = format!("fm_p{supervisor:x}n0t");
    std::fs::read_dir("/dev/shm")
        .ok()?
        .flatten()
        .filter_map(|e| e.file_name().to_str().map(str::to_string))
        .find(|f| f.starts_with(&prefix))
        .and_then(|f| f.strip_prefix("fm_")?.split('_').next().map(str::to_string))
        .and_then(|name| Namespace::new(&name).ok())
}

#[test]
fn a_killed_supervisor_leaves_no_process_and_the_next_run_cleans_its_files() {
    // The supervisor picks its own namespace: named after its pid, so that a later run can
    // tell that its owner is gone.
    let args = [&["--steps", "1000000000", "--n", "4"][..], &PATIENT[..]].concat();
    let mut command = run_command_at(&bin_dir().join("supervisor"), None, &args);
    command.stdout(Stdio::null()).stderr(Stdio::null());
    let placeholder = Namespace::unique();
    let (running, processes) = Running::spawn_with_children(command, &placeholder, 4);
    let pid = running.pid();
    let crashed = wait_for("the run's namespace in shared memory", || namespace_of(pid));
    running.kill();

    // The kernel kills every child with the supervisor (PR_SET_PDEATHSIG), even one that would
    // not handle a signal: each dies, and nothing else runs in the run's namespace.
    wait_until_dead(processes.all());
    assert_eq!(processes_in(&crashed), Vec::<Proc>::new());
    assert!(
        !leftovers(&crashed).is_empty(),
        "a killed run leaves its files"
    );

    // The next run starts cleanly and removes what the crashed one left.
    let ns = Namespace::unique();
    let done = run(&ns, &["--steps", "50"]);
    assert_eq!(done.report["ticks"].as_u64(), Some(50));
    assert_eq!(leftovers(&crashed), Vec::<PathBuf>::new());
    assert_nothing_left(&ns);
}
