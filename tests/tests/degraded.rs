//! Lockstep with an agent that never comes: the plant starts after the startup deadline, each
//! tick waits `agent_timeout_ms` for the missing agent, holds it still (u = 0) and counts the
//! tick as degraded; the others move on.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use e2e::{CleanOnDrop, Namespace, Reaper, TempDir, bin_dir, leftovers};
use wire::{Bus, Limits, TelemetryHeader};

fn spawn(program: &str, args: &[&str]) -> Child {
    Command::new(bin_dir().join(program))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

#[test]
fn a_missing_agent_degrades_every_tick_and_stays_put() {
    let dir = TempDir::new("degraded");
    let file = dir.path().join("scenario.toml");
    let steps = 20;
    std::fs::write(
        &file,
        format!(
            "n = 3\nsteps = {steps}\nagent_timeout_ms = 5\nstartup_timeout_ms = 300\n\
             initial = [[1.0, 2.0], [3.0, -1.0], [-2.0, 0.5]]\n"
        ),
    )
    .unwrap();
    let scenario = file.to_str().unwrap();
    let ns = Namespace::unique();
    let _clean = CleanOnDrop(ns.clone());
    let (last, agents, final_p) = {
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
        let deadline = Instant::now() + Duration::from_secs(60);
        let mut last = None;
        let mut final_p = None;
        let mut drain = || {
            while let Some(s) = telemetry.receive().unwrap() {
                last = Some((*s.user_header(), s.payload().to_vec()));
            }
            while let Some(s) = state.receive().unwrap() {
                final_p = Some((*s.user_header(), s.payload().to_vec()));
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
        let (h, agents) = last.expect("telemetry came");
        (h, agents, final_p.expect("the final state came"))
    };
    ns.cleanup().unwrap();
    assert_eq!(leftovers(&ns), Vec::<std::path::PathBuf>::new());

    let h: TelemetryHeader = last;
    assert!(h.is_final());
    assert_eq!(h.degraded_ticks_total, steps);
    assert_eq!(h.connected, 2);
    assert_eq!(agents[0].commands_total as u64, steps);
    assert_eq!(agents[1].commands_total as u64, steps);
    assert_eq!(agents[2].commands_total, 0);
    let (header, p) = final_p;
    assert!(header.is_final());
    assert_eq!(header.tick, steps);
    // The missing agent 3 was held still; the others moved.
    assert_eq!(&p[4..6], &[-2.0, 0.5]);
    assert_ne!(&p[0..2], &[1.0, 2.0]);
}
