//! Lockstep with an agent that never comes: the plant starts after the startup deadline, each
//! tick waits `agent_timeout_ms` for the missing agent, holds it still (u = 0) and counts the
//! tick as degraded; the others move on.
//!
//! Whether a healthy agent's answer beats the short timeout depends on the machine's load, so
//! the test asserts no count that timing decides: it reads the plant's telemetry record of
//! every tick (who was used, who held) and checks that the counters agree with those records
//! and that the final state is forward Euler with exactly the held ticks, bit for bit.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use e2e::{
    CleanOnDrop, HANG_GUARD, Namespace, Proc, Reaper, TempDir, bin_dir, leftovers, processes_in,
};
use formation::Vector2;
use scenario::Scenario;
use wire::payload::RejectCause;
use wire::{AgentTelemetry, Bus, Limits, StateHeader, TelemetryHeader};

fn spawn(program: &str, args: &[&str]) -> Child {
    Command::new(bin_dir().join(program))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

/// One telemetry record: its header and the per-agent entries.
type Record = (TelemetryHeader, Vec<AgentTelemetry>);

#[test]
fn a_missing_agent_degrades_every_tick_and_stays_put() {
    let dir = TempDir::new("degraded");
    let file = dir.path().join("scenario.toml");
    let steps = 60;
    // Agent 3 is never started. The plant waits the startup timeout for it (time for agents 1
    // and 2 to connect), then `agent_timeout_ms` in each tick.
    let toml = format!(
        "n = 3\nsteps = {steps}\nagent_timeout_ms = 25\nstartup_timeout_ms = 1500\n\
         initial = [[1.0, 2.0], [3.0, -1.0], [-2.0, 0.5]]\n"
    );
    std::fs::write(&file, &toml).unwrap();
    let setup = Scenario::from_toml(&toml).unwrap().build().unwrap();
    let scenario = file.to_str().unwrap();
    let ns = Namespace::unique();
    let _clean = CleanOnDrop(ns.clone());
    let (records, final_state) = {
        let bus = Bus::open(&ns, "observer", Limits::for_n(3)).unwrap();
        let services = bus.create_all().unwrap();
        let telemetry = bus.telemetry_subscriber(&services.telemetry).unwrap();
        let state = bus.state_subscriber(&services.state).unwrap();

        let mut children = Reaper::default();
        children.0.push(spawn(
            "plant",
            &["--namespace", ns.name(), "--scenario", scenario],
        ));
        for i in 1..=2 {
            children.0.push(spawn(
                "agent",
                &[
                    "--namespace",
                    ns.name(),
                    "--id",
                    &i.to_string(),
                    "--scenario",
                    scenario,
                ],
            ));
        }
        let deadline = Instant::now() + HANG_GUARD;
        let mut records: Vec<Record> = Vec::new();
        let mut final_state = None;
        let mut drain = || {
            while let Some(s) = telemetry.receive().unwrap() {
                if !s.user_header().is_startup() {
                    records.push((*s.user_header(), s.payload().to_vec()));
                }
            }
            while let Some(s) = state.receive().unwrap() {
                final_state = Some((*s.user_header(), s.payload().to_vec()));
            }
        };
        let status = loop {
            drain();
            if let Some(s) = children.0[0].try_wait().unwrap() {
                break s;
            }
            assert!(Instant::now() < deadline, "the plant never finished");
            std::thread::sleep(Duration::from_millis(1));
        };
        // What the plant sent just before it exited is still there.
        drain();
        assert!(status.success(), "{status}");
        for agent in &mut children.0[1..] {
            assert!(
                agent.wait().unwrap().success(),
                "agents exit on the final state"
            );
        }
        let final_state: (StateHeader, Vec<f64>) = final_state.expect("the final state came");
        (records, final_state)
    };
    ns.cleanup().unwrap();
    assert_eq!(leftovers(&ns), Vec::<std::path::PathBuf>::new());
    assert_eq!(processes_in(&ns), Vec::<Proc>::new());

    // One record per tick, in order, then the final one.
    let (last, ticks) = records.split_last().expect("telemetry came");
    let numbers: Vec<u64> = ticks.iter().map(|(h, _)| h.tick).collect();
    assert_eq!(numbers, (0..steps).collect::<Vec<u64>>());
    assert!(last.0.is_final());
    assert_eq!(last.0.tick, steps);

    // Every tick: agent 3 missing, so the tick is degraded; the counters are the running sums
    // of what the records say was used.
    let mut used = [0u64; 3];
    for (k, (h, agents)) in ticks.iter().enumerate() {
        let k = k as u64;
        assert_eq!(agents.len(), 3);
        assert!(h.is_degraded(), "tick {k}");
        assert_eq!(h.degraded_ticks_total, k + 1, "tick {k}");
        assert_eq!(agents[2].status, AgentTelemetry::HELD_MISSING, "tick {k}");
        assert_eq!(agents[2].incarnation, AgentTelemetry::NONE, "tick {k}");
        for (i, a) in agents.iter().enumerate() {
            assert!(
                a.status == AgentTelemetry::USED || a.status == AgentTelemetry::HELD_MISSING,
                "tick {k} agent {}: {a:?}",
                i + 1
            );
            used[i] += u64::from(!a.held());
            assert_eq!(
                u64::from(a.commands_total),
                used[i],
                "tick {k} agent {}",
                i + 1
            );
        }
        assert_eq!(u64::from(h.answered), used_in(agents), "tick {k}");
        assert!(u64::from(h.connected) <= 2, "tick {k}");
    }
    let (h, agents) = last;
    assert_eq!(h.degraded_ticks_total, steps);
    for (i, a) in agents.iter().enumerate() {
        assert_eq!(u64::from(a.commands_total), used[i], "agent {}", i + 1);
    }
    // The healthy agents did take part: connected, and each used at least once.
    assert_eq!(h.connected, 2);
    assert!(used[0] > 0 && used[1] > 0, "used per agent: {used:?}");
    assert_eq!(used[2], 0);
    // The only refused messages are answers that came after their tick's timeout, at most one
    // per held tick of agents 1 and 2.
    let late = h.rejected_by_cause[RejectCause::WrongTick as usize];
    assert_eq!(h.rejected_total, late, "{:?}", h.rejected_by_cause);
    assert!(late <= 2 * steps - used[0] - used[1], "{late} late answers");

    // The final state: forward Euler with u = 0 exactly where the records say, bit for bit;
    // agent 3 never moved.
    let (header, p) = final_state;
    assert!(header.is_final());
    assert_eq!(header.tick, steps);
    let held = |k: u64, i: usize| ticks[k as usize].1[i].held();
    let expected =
        setup
            .formation
            .euler_with(&setup.initial, setup.scenario.formation.dt, steps, held);
    let got: Vec<[f64; 2]> = p.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
    e2e::assert_bitwise_equal(&got, &expected);
    assert_eq!(expected[2], Vector2::new(-2.0, 0.5));
}

/// Agents whose command was used in a tick.
fn used_in(agents: &[AgentTelemetry]) -> u64 {
    agents.iter().filter(|a| !a.held()).count() as u64
}
