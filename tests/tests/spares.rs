//! Spare agent processes (`--spares K`): killed agents are taken over by spares (or, with
//! more kills than spares, by a new process), the run is still forward Euler with the held
//! ticks, the new agent is the spare's process, nothing is left; and a spare writes for no
//! agent it was not given. No wall-clock assertions: in lockstep the plant waits at a fault's
//! tick until the spares are ready, so which kill a spare serves is fixed by the scenario.

use std::io::{BufRead as _, BufReader, Write as _};
use std::process::{Command, Stdio};

use e2e::{
    Namespace, Reaper, Running, agent_wrapper, assert_euler_with_held, assert_nothing_left,
    assert_stopped_undisturbed, bin_dir, cmdline, fault_events, held, parse_report, processes_in,
    run, wait_for,
};
use wire::spare::{Assignment, READY, SCENARIO_END};

#[test]
fn spares_take_over_killed_agents_and_the_run_is_euler_with_their_held_ticks() {
    let ns = Namespace::unique();
    // One kill, two at once, three at once (more than the spares), then agent 2 again.
    let kills = [
        (2, 1000),
        (3, 2000),
        (5, 2000),
        (1, 3000),
        (4, 3000),
        (6, 3000),
        (2, 4000),
    ];
    let mut args: Vec<String> = ["--steps", "60000", "--spares", "2"]
        .map(String::from)
        .to_vec();
    for (agent, tick) in kills {
        args.extend(["--kill".to_string(), format!("{agent}@{tick}")]);
    }
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let done = run(&ns, &args);
    let r = &done.report;
    assert_nothing_left(&ns);
    assert_eq!(r["ticks"].as_u64(), Some(60_000));
    let f = &r["faults"];
    assert_eq!(f["spares"].as_u64(), Some(2), "{f}");

    let evs = fault_events(r);
    assert_eq!(evs.len(), kills.len(), "{f}");
    let mut by_spare = 0;
    for (ev, (agent, tick)) in evs.iter().zip(kills) {
        assert_eq!(ev["agent"].as_u64(), Some(agent), "{ev}");
        assert_eq!(ev["tick"].as_u64(), Some(tick), "{ev}");
        assert_eq!(ev["restarted"], true, "{ev}");
        assert!(
            ev["exit"].as_str().unwrap().contains('9'),
            "SIGKILLed: {ev}"
        );
        assert_ne!(ev["pid"], ev["new_pid"], "{ev}");
        assert!(ev["recovery_ms"].as_f64().is_some(), "recovered: {ev}");
        // Every kill while both spares are ready, or one of them, is served by a spare; the
        // third of three at once goes to whatever is there after its backoff.
        if agent != 6 {
            assert_eq!(ev["spare"], true, "{ev}");
        }
        by_spare += usize::from(ev["spare"] == true);
    }
    assert_eq!(f["spares_used"].as_u64(), Some(by_spare as u64), "{f}");
    assert!(
        f["spares_started"].as_u64().unwrap() >= 2 + by_spare as u64 - 2,
        "the pool is refilled: {f}"
    );
    assert_eq!(
        f["recovery_ms_spare"]["count"].as_u64(),
        Some(by_spare as u64)
    );
    // Each agent's process at the end is the one its last replacement named: a spare's pid
    // for a spare.
    for agent in 1..=6u64 {
        let last = evs
            .iter()
            .rev()
            .find(|e| e["agent"].as_u64() == Some(agent))
            .unwrap();
        let a = &r["agents"][agent as usize - 1];
        assert_eq!(a["pid"], last["new_pid"], "agent {agent}: {a}");
        let restarts = kills.iter().filter(|(k, _)| *k == agent).count();
        assert_eq!(a["restarts"].as_u64(), Some(restarts as u64), "{a}");
    }
    // Held from each kill until the new incarnation's first accepted command; a spare may
    // answer the very tick its agent was killed at (the plant waits there for the kill), and
    // then the agent is not held at all.
    for (i, ranges) in held(r).iter().enumerate() {
        let expected: Vec<[u64; 2]> = evs
            .iter()
            .filter(|e| e["agent"].as_u64() == Some(i as u64 + 1))
            .map(|e| {
                (
                    e["tick"].as_u64().unwrap(),
                    e["recovered_tick"].as_u64().unwrap(),
                )
            })
            .filter(|(tick, recovered)| recovered > tick)
            .map(|(tick, recovered)| [tick, recovered - 1])
            .collect();
        assert_eq!(ranges, &expected, "agent {}", i + 1);
    }
    assert!(
        r["symmetry"]["cnv_reduction"].as_f64().unwrap() < 1e-6,
        "{}",
        r["symmetry"]
    );
    assert_euler_with_held(r, &args, 60_000);
}

/// Starts `agent --spare` by hand in the run's namespace, waits for its `ready` and gives it
/// `assignment`; returns the process (its stdout read to the end).
fn hand_spare(ns: &Namespace, scenario: &str, assignment: Assignment) -> std::process::Child {
    let mut child = Command::new(bin_dir().join("agent"))
        .args(["--namespace", ns.name(), "--spare"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    stdin.write_all(scenario.as_bytes()).unwrap();
    stdin.write_all(&[SCENARIO_END]).unwrap();
    stdin.flush().unwrap();
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    stdout.read_line(&mut line).unwrap();
    assert_eq!(line.trim(), READY, "the spare joined the run");
    stdin.write_all(assignment.line().as_bytes()).unwrap();
    drop(stdin);
    child
}

fn stderr_of(child: &mut std::process::Child) -> String {
    let mut text = String::new();
    if let Some(mut err) = child.stderr.take() {
        std::io::Read::read_to_string(&mut err, &mut text).unwrap();
    }
    text
}

#[test]
fn a_spare_writes_for_no_agent_it_was_not_given() {
    let ns = Namespace::unique();
    let running = Running::start(&ns, &["--n", "6", "--steps", "1000000000", "--spares", "1"]);
    // The run's own spare is up (started once the run's services exist and its agents are
    // started), and once the run ticks, no board of any agent's next incarnation has a writer:
    // the spare claimed none while it waits.
    wait_for("the run's spare", || {
        processes_in(&ns)
            .into_iter()
            .find(|p| cmdline(p.pid).iter().any(|a| a == "--spare"))
    });
    e2e::wait_until_ticking(&ns, 6);
    {
        let bus = wire::Bus::open(&ns, "inspector", wire::Limits::for_n(6)).unwrap();
        for i in 0..6 {
            let board = bus.command_board(i, 1).unwrap();
            assert!(
                bus.command_writer(&board).is_ok(),
                "nobody writes agent {}'s next board",
                i + 1
            );
        }
    }
    let scenario = "n = 6\n";
    {
        let mut hand = Reaper::default();
        // Given agent 3's current incarnation: its board has its writer, agent 3.
        hand.0.push(hand_spare(
            &ns,
            scenario,
            Assignment {
                agent: 2,
                incarnation: 0,
                token: 1,
            },
        ));
        let status = wait_for("the spare given agent 3's board to give up", || {
            hand.0[0].try_wait().unwrap()
        });
        assert!(!status.success());
        let stderr = stderr_of(&mut hand.0[0]);
        assert!(stderr.contains("has a writer already"), "{stderr}");
        // Given agent 3 with an incarnation and a token the supervisor never gave: it writes
        // a board the plant does not read, with a token the plant does not know.
        hand.0.push(hand_spare(
            &ns,
            scenario,
            Assignment {
                agent: 2,
                incarnation: 9,
                token: 12345,
            },
        ));
        let bus = wire::Bus::open(&ns, "observer", wire::Limits::for_n(6)).unwrap();
        let board = bus.command_board(2, 9).unwrap();
        let reader = bus.command_reader(&board).unwrap();
        wait_for("the rogue spare's commands", || {
            (reader.read().kind == wire::Command::VELOCITY).then_some(())
        });
    }
    let r = &running.stop().report;
    assert_nothing_left(&ns);
    assert_stopped_undisturbed(r, &["--n", "6"]);
}

/// Spares that never get ready (here a wrapper makes every spare only sleep) are killed
/// `startup_timeout_ms` after their start and, after a few, no more are started: the lockstep
/// run does not wait for them for ever, and its kill is served by a new process.
#[test]
fn spares_that_never_get_ready_are_given_up_and_a_kill_is_served_afresh() {
    let ns = Namespace::unique();
    let dir = e2e::TempDir::new("sparesleep");
    let agent = agent_wrapper(dir.path(), r#"*" --spare "*"#, "exec sleep 600");
    let args = [
        "--n",
        "6",
        "--steps",
        "20000",
        "--spares",
        "1",
        "--kill",
        "2@500",
        "--startup-timeout-ms",
        "3000",
        "--agent-exe",
        agent.to_str().unwrap(),
    ];
    let output = e2e::run_command_at(&bin_dir().join("supervisor"), Some(&ns), &args)
        .output()
        .unwrap();
    let done = parse_report(output);
    let r = &done.report;
    assert_nothing_left(&ns);
    assert!(
        done.stderr().contains("not ready in time"),
        "{}",
        done.stderr()
    );
    assert_eq!(r["ticks"].as_u64(), Some(20_000), "{r}");
    let f = &r["faults"];
    assert_eq!(f["spares_used"].as_u64(), Some(0), "{f}");
    assert!(f["spares_started"].as_u64().unwrap() >= 3, "{f}");
    let evs = fault_events(r);
    assert_eq!(evs.len(), 1, "{f}");
    let ev = &evs[0];
    assert_eq!(ev["agent"].as_u64(), Some(2));
    assert_eq!(ev["spare"], false, "{ev}");
    assert_eq!(r["agents"][1]["pid"], ev["new_pid"]);
    let recovered = ev["recovered_tick"].as_u64().unwrap();
    assert_eq!(held(r)[1], vec![[500, recovered - 1]]);
    assert_euler_with_held(r, &args, 20_000);
}
