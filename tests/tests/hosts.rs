//! Agents on a second host: two supervisors (`supervisor run --remote` and `supervisor join`),
//! each with its own iceoryx2 namespace, Zenoh peers with multicast scouting off, on loopback
//! (a free port) or across two network namespaces joined by a veth pair (as root; with 5 %
//! loss by nftables, too). Every run ends at forward Euler with its held ticks, bit for bit.

use std::os::unix::process::ExitStatusExt as _;
use std::process::{Child, Command, Stdio};

use e2e::free_port;
use e2e::netns::{NetPair, skipped_without_root};
use e2e::{CleanOnDrop, Namespace, Reaper, bin_dir, euler_with_held, held, leftovers, points};
use e2e::{parse_report, run_command, setup_of_flags};
use serde_json::Value;

/// `cmd`, inside network namespace `netns` if one is given.
fn within(netns: Option<&str>, cmd: Command) -> Command {
    match netns {
        Some(ns) => NetPair::inside(ns, &cmd),
        None => cmd,
    }
}

/// `supervisor join` as host `host`, in namespace `ns` (and network namespace `netns`).
fn join(endpoint: &str, host: &str, ns: &Namespace, netns: Option<&str>) -> Child {
    let mut cmd = Command::new(bin_dir().join("supervisor"));
    cmd.args(["join", "--connect", endpoint, "--host", host])
        .args(["--namespace", ns.name()]);
    within(netns, cmd)
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("supervisor join starts")
}

/// A run of n = 6 with agents 4-6 on host `far`, and `extra` flags; the joins it needs are
/// started first (`joins` of them for `far`, then the `strangers`).
struct TwoHosts {
    report: Value,
    args: Vec<String>,
}

fn two_hosts(steps: u64, extra: &[&str], joins: usize, strangers: &[&str]) -> TwoHosts {
    two_hosts_on(None, steps, extra, joins, strangers)
}

/// [`two_hosts`] on loopback, or across the network namespaces of `net`.
fn two_hosts_on(
    net: Option<&NetPair>,
    steps: u64,
    extra: &[&str],
    joins: usize,
    strangers: &[&str],
) -> TwoHosts {
    let endpoint = match net {
        Some(_) => format!("tcp/{}:7447", NetPair::RUN_ADDR),
        None => format!("tcp/127.0.0.1:{}", free_port()),
    };
    let (run_net, join_net) = match net {
        Some(n) => (Some(n.run_ns.as_str()), Some(n.join_ns.as_str())),
        None => (None, None),
    };
    let ns = Namespace::unique();
    let _clean = CleanOnDrop(ns.clone());
    let far: Vec<Namespace> = (0..joins + strangers.len())
        .map(|_| Namespace::unique())
        .collect();
    let _clean_far: Vec<CleanOnDrop> = far.iter().cloned().map(CleanOnDrop).collect();
    let mut children = Reaper::default();
    for (k, ns) in far.iter().enumerate() {
        let host = if k < joins {
            "far"
        } else {
            strangers[k - joins]
        };
        children.0.push(join(&endpoint, host, ns, join_net));
    }
    let steps = steps.to_string();
    let mut args: Vec<String> = [
        "--n", "6", "--steps", &steps, "--remote", "far:4-6", "--listen", &endpoint,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    args.extend(extra.iter().map(|s| s.to_string()));
    let arg_refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let output = within(run_net, run_command(&ns, &arg_refs))
        .stdin(Stdio::null())
        .output()
        .expect("the supervisor starts");
    let finished = parse_report(output);
    // The joins of `far` end with the run; a stranger got nothing and still waits.
    let mut killed = 0;
    for (k, child) in children.0.iter_mut().enumerate() {
        if k >= joins {
            child.kill().ok();
            child.wait().expect("a join is reaped");
            continue;
        }
        let status = child.wait().expect("a join is reaped");
        if status.signal() == Some(9) {
            // Killed by `--kill-host`, it cleaned nothing: its files are removed as the next
            // `join` on that host removes a crashed one's.
            killed += 1;
            far[k]
                .cleanup()
                .expect("the killed join's files are removed");
        } else {
            assert!(status.success(), "join {k} ended with {status}");
        }
    }
    let kills = extra.iter().filter(|a| **a == "--kill-host").count();
    assert_eq!(killed, kills, "joins killed");
    for ns in std::iter::once(&ns).chain(&far) {
        assert_eq!(leftovers(ns), Vec::<std::path::PathBuf>::new(), "{ns}");
    }
    TwoHosts {
        report: finished.report,
        args,
    }
}

/// The run's final positions are forward Euler with its held ticks, bit for bit.
fn assert_euler(run: &TwoHosts) {
    let arg_refs: Vec<&str> = run.args.iter().map(String::as_str).collect();
    let setup = setup_of_flags(&arg_refs);
    let r = &run.report;
    let steps = r["ticks"].as_u64().expect("ticks");
    assert_eq!(steps, setup.scenario.formation.steps);
    let expected = euler_with_held(&setup, &held(r), steps);
    e2e::assert_bitwise_equal(&points(&r["final_positions"]), &expected);
}

fn far(report: &Value) -> &Value {
    let hosts = report["hosts"]
        .as_array()
        .expect("the report lists the hosts");
    assert_eq!(hosts.len(), 1, "{hosts:?}");
    &hosts[0]
}

fn agent(report: &Value, id: usize) -> &Value {
    &report["agents"][id - 1]
}

fn held_ticks(report: &Value, id: usize) -> u64 {
    agent(report, id)["held_ticks"]
        .as_u64()
        .expect("held_ticks")
}

#[test]
fn two_hosts_on_loopback_are_forward_euler_bit_for_bit() {
    let run = two_hosts(3000, &[], 1, &["stranger"]);
    let r = &run.report;
    assert_euler(&run);
    for id in 1..=6 {
        let host = if id >= 4 { "far" } else { "local" };
        assert_eq!(agent(r, id)["host"], host, "agent {id}");
        assert_eq!(held_ticks(r, id), 0, "agent {id} was held");
        assert_eq!(agent(r, id)["commands"], 3000, "agent {id}");
    }
    let far = far(r);
    assert_eq!(far["name"], "far");
    assert_eq!(far["agents"], serde_json::json!([4, 5, 6]));
    assert_eq!(far["messages_lost"], 0);
    assert_eq!(far["partitions"], 0);
    assert_eq!(far["degraded_ticks"], 0);
    assert!(far["rtt_us"]["p50"].as_f64().unwrap() > 0.0, "{far}");
    assert!(
        far["rtt_us"]["max"].as_f64().unwrap() >= far["rtt_us"]["p99"].as_f64().unwrap(),
        "{far}"
    );
    assert_eq!(r["unknown_hosts"], serde_json::json!(["stranger"]));
    assert_eq!(r["faults"]["rejected_commands"], 0);
}

#[test]
fn a_killed_remote_agent_is_restarted_through_its_host() {
    let run = two_hosts(3000, &["--kill", "5@1000"], 1, &[]);
    let r = &run.report;
    assert_euler(&run);
    assert_eq!(agent(r, 5)["restarts"], 1, "{}", agent(r, 5));
    assert!(held_ticks(r, 5) >= 1, "agent 5 was never held");
    let events = r["faults"]["events"].as_array().unwrap();
    let kill = events
        .iter()
        .find(|e| e["agent"] == 5)
        .expect("the kill of agent 5 is in the fault log");
    assert_eq!(kill["restarted"], true);
    assert!(kill["recovered_tick"].as_u64().is_some(), "{kill}");
    // The new incarnation's commands were carried; the old one's never were.
    assert_eq!(far(r)["refused"]["duplicate"], 0);
}

#[test]
fn a_partitioned_host_is_held_for_the_partition_and_resumes() {
    let run = two_hosts(3000, &["--partition", "far@1000..1499"], 1, &[]);
    let r = &run.report;
    assert_euler(&run);
    let far = far(r);
    assert_eq!(far["partitions"], 1, "{far}");
    // The states of the cut that the bridge saw were dropped (those the plant published while
    // the host's agents were down and nobody waited for the bridge may never have been read).
    assert!(far["messages_lost"].as_u64().unwrap() >= 1, "{far}");
    for id in 4..=6 {
        let h = held(r)[id - 1].clone();
        // Held over the partition (and the tick of its heal), nowhere else.
        assert!(
            h.iter().any(|r| r[0] <= 1000 && r[1] >= 1499),
            "agent {id}: {h:?}"
        );
        assert!(held_ticks(r, id) < 1000, "agent {id}: {h:?}");
        assert_eq!(agent(r, id)["restarts"], 0, "agent {id}");
    }
    assert!(far["degraded_ticks"].as_u64().unwrap() >= 500, "{far}");
    for id in 1..=3 {
        assert_eq!(held_ticks(r, id), 0, "agent {id}");
    }
}

#[test]
fn a_killed_join_is_replaced_by_the_next_and_its_agents_come_back() {
    // A second join of `far` waits as a standby (`--standby far`: the agents start only once
    // it is there, whichever join connected first); the first is killed at tick 1000. Lockstep
    // waits there until the standby has taken over and the agents' new incarnations have
    // connected through it, and the standby is sent the state of tick 1000 again: the new
    // incarnations answer it, so the agents are held at most there and at the next tick.
    let run = two_hosts(
        3000,
        &["--kill-host", "far@1000", "--standby", "far"],
        2,
        &[],
    );
    assert_taken_over_at_the_kill(&run);
}

#[test]
fn a_standby_set_up_before_the_restarts_are_due_starts_only_the_new_incarnations() {
    // The restarts wait 300 ms (`--restart-backoff-ms`), so the standby is adopted and set up
    // long before they are due. It must not be told to start the killed join's incarnations
    // again: those would write with tokens the roster no longer lists, the plant would take
    // the fault as done, and the agents would be held until the real restarts connected.
    let run = two_hosts(
        3000,
        &[
            "--kill-host",
            "far@1000",
            "--standby",
            "far",
            "--restart-backoff-ms",
            "300",
        ],
        2,
        &[],
    );
    assert_taken_over_at_the_kill(&run);
    assert_eq!(
        run.report["faults"]["restarted"], 3,
        "{}",
        run.report["faults"]
    );
}

/// `far`'s `join` killed at tick 1000 and replaced by its standby: its agents restarted once
/// through it, held at most at ticks 1000 and 1001, the others never.
fn assert_taken_over_at_the_kill(run: &TwoHosts) {
    let r = &run.report;
    assert_euler(run);
    let far = far(r);
    assert_eq!(far["joins"], 2, "{far}");
    assert_eq!(far["losses"], 1, "{far}");
    for id in 4..=6 {
        assert_eq!(agent(r, id)["restarts"], 1, "agent {id}");
        let h = held(r)[id - 1].clone();
        assert!(
            h.iter().all(|r| 1000 <= r[0] && r[1] <= 1001),
            "agent {id}: {h:?}"
        );
        let lost = r["faults"]["events"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["agent"] == id)
            .unwrap_or_else(|| panic!("agent {id}'s loss is in the fault log"))
            .clone();
        assert_eq!(lost["cause"], "host-lost", "{lost}");
        assert!(lost["recovered_tick"].as_u64().unwrap() <= 1001, "{lost}");
    }
    for id in 1..=3 {
        assert_eq!(held_ticks(r, id), 0, "agent {id}");
    }
}

/// Bad input exits 2 with a clear error before any process starts.
#[test]
fn bad_hosts_are_refused_before_anything_starts() {
    let cases: [(&[&str], &str); 5] = [
        (&["--remote", "far:4-7"], "outside 1..=6"),
        (&["--remote", "a:1-3", "--remote", "b:3-4"], "agent 3"),
        (
            &["--remote", "far:4-6", "--partition", "near@1..2"],
            "unknown host `near`",
        ),
        (
            &["--remote", "far:4-6", "--listen", "127.0.0.1:7447"],
            "tcp/ADDR:PORT",
        ),
        (
            &["--remote", "far:4-6", "--listen", "tcp/localhost:1"],
            "IP address",
        ),
    ];
    for (args, why) in cases {
        let ns = Namespace::unique();
        let output = run_command(&ns, &[&["--n", "6"][..], args].concat())
            .stdin(Stdio::null())
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(
            stderr.contains("error:") && stderr.contains(why),
            "{args:?}: {stderr}"
        );
        assert_eq!(leftovers(&ns), Vec::<std::path::PathBuf>::new());
    }
    let output = Command::new(bin_dir().join("supervisor"))
        .args(["join", "--connect", "tcp/nowhere", "--host", "far"])
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(2));
}

#[test]
fn two_hosts_across_network_namespaces_are_forward_euler_bit_for_bit() {
    if skipped_without_root("two_hosts_across_network_namespaces") {
        return;
    }
    let net = NetPair::create();
    let run = two_hosts_on(Some(&net), 3000, &[], 1, &[]);
    let r = &run.report;
    assert_euler(&run);
    for id in 1..=6 {
        assert_eq!(held_ticks(r, id), 0, "agent {id} was held");
    }
    let far = far(r);
    assert_eq!(far["messages_lost"], 0, "{far}");
    assert!(
        far["commands_carried"].as_u64().unwrap() >= 3 * 3000,
        "{far}"
    );
}

#[test]
fn five_percent_loss_completes_with_nothing_applied_twice_or_lost_uncounted() {
    if skipped_without_root("five_percent_loss") {
        return;
    }
    let net = NetPair::create();
    NetPair::lose_tcp(&net.join_ns, 5);
    let run = two_hosts_on(Some(&net), 2000, &[], 1, &[]);
    let r = &run.report;
    let dropped = NetPair::dropped(&net.join_ns);
    assert!(dropped > 0, "nftables dropped nothing");
    // Every tick a remote command missed is in `held`: the positions are Euler with them.
    assert_euler(&run);
    let far = far(r);
    assert_eq!(far["refused"]["duplicate"], 0, "{far}");
    assert_eq!(
        r["faults"]["rejected_by_cause"]["duplicate"]
            .as_u64()
            .unwrap_or(0),
        0
    );
    // The loss shows: retransmissions in the round trips, or ticks the host's agents missed.
    let rtt = &far["rtt_us"];
    let stalled = rtt["max"].as_f64().unwrap() > 2.0 * rtt["p50"].as_f64().unwrap();
    assert!(
        stalled || far["degraded_ticks"].as_u64().unwrap() > 0,
        "{dropped} packets dropped and nothing shows: {far}"
    );
    println!("5 % loss: {dropped} packets dropped; far: {far}");
}

/// `supervisor run --remote far:4-6` with `args`, and no `join` anywhere.
fn run_without_join(ns: &Namespace, args: &[&str]) -> (std::process::Output, std::time::Duration) {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let base = [
        "--n",
        "6",
        "--remote",
        "far:4-6",
        "--listen",
        &endpoint,
        "--agent-timeout-ms",
        "60000",
        "--startup-timeout-ms",
        "2000",
    ];
    let started = std::time::Instant::now();
    let output = e2e::run_command_at(
        &bin_dir().join("supervisor"),
        Some(ns),
        &[&base[..], args].concat(),
    )
    .stdin(Stdio::null())
    .output()
    .expect("the supervisor starts");
    (output, started.elapsed())
}

/// A host that never joins ends the run at the startup timeout, with the command that joins it.
#[test]
fn a_host_that_never_joins_ends_the_run_at_the_startup_timeout() {
    let ns = Namespace::unique();
    let _clean = CleanOnDrop(ns.clone());
    let (output, took) = run_without_join(&ns, &["--steps", "200"]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("error:")
            && stderr.contains("host far did not join")
            && stderr.contains("supervisor join --connect tcp/127.0.0.1:")
            && stderr.contains("--host far")
            && stderr.contains("--allow-missing-hosts"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(
        took < std::time::Duration::from_millis(3000),
        "ended {took:?} after its start, startup_timeout_ms is 2000: {stderr}"
    );
    e2e::assert_nothing_left(&ns);
}

/// With `--allow-missing-hosts` the missing host's agents are held for every tick, the others
/// run, and the run ends at forward Euler with those holds.
#[test]
fn a_missing_host_allowed_holds_its_agents_for_every_tick() {
    let ns = Namespace::unique();
    let _clean = CleanOnDrop(ns.clone());
    let args = ["--steps", "2000", "--allow-missing-hosts"];
    let (output, _) = run_without_join(&ns, &args);
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    let finished = parse_report(output);
    let r = &finished.report;
    assert!(stderr.contains("host far did not join"), "{stderr}");
    assert_eq!(r["ticks"].as_u64(), Some(2000), "{stderr}");
    for id in 1..=3 {
        assert_eq!(held_ticks(r, id), 0, "agent {id}: {stderr}");
    }
    for id in 4..=6 {
        assert_eq!(held_ticks(r, id), 2000, "agent {id}: {stderr}");
        assert_eq!(
            agent(r, id)["held"],
            serde_json::json!([[0, 1999]]),
            "agent {id}"
        );
    }
    assert_eq!(far(r)["joins"].as_u64(), Some(0));
    let flags = ["--n", "6", "--remote", "far:4-6", "--steps", "2000"];
    e2e::assert_euler_with_held(r, &flags, 2000);
    e2e::assert_nothing_left(&ns);
}
