//! Where a realtime run's processes run (`FORMATION_CPU_PIN` unset: spread): the plant and
//! each agent pinned to one CPU, spread over the CPUs the run may use; the supervisor and a
//! spare that waits on a CPU that is not the plant's; and a spare that took an agent over on
//! that agent's CPU once it has settled, not on the one it waited on. Needs two CPUs or more
//! (the CI machine has two): with one there is nothing to spread, and the test fails.

use std::collections::BTreeSet;

use e2e::procs::role;
use e2e::{Namespace, Running, assert_nothing_left, cmdline, processes_in, wait_for};
use wire::affinity::{Role, offset_of, spread_cpu};

/// The CPUs process `pid` may run on (`Cpus_allowed_list` of `/proc/PID/status`).
fn cpus_of(pid: u32) -> Option<BTreeSet<usize>> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let list = status
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))?
        .trim();
    let mut cpus = BTreeSet::new();
    for part in list.split(',') {
        match part.split_once('-') {
            Some((a, b)) => cpus.extend(a.parse::<usize>().ok()?..=b.parse::<usize>().ok()?),
            None => {
                cpus.insert(part.parse().ok()?);
            }
        }
    }
    Some(cpus)
}

/// The one CPU of process `pid`, if it is pinned to one.
fn pinned_cpu(pid: u32) -> Option<usize> {
    let cpus = cpus_of(pid)?;
    cpus.first().copied().filter(|_| cpus.len() == 1)
}

#[test]
fn the_plant_and_agents_spread_and_the_supervisor_and_waiting_spares_keep_off_the_plant_s_cpu() {
    let allowed = wire::affinity::allowed_cpus().expect("this process's CPUs");
    assert!(
        allowed.len() >= 2,
        "placement needs two CPUs or more to be checked; this machine gives {allowed:?}"
    );
    let ns = Namespace::unique();
    let running = Running::start(
        &ns,
        &[
            "--n",
            "4",
            "--mode",
            "realtime",
            "--rate-hz",
            "500",
            "--steps",
            "1000000000",
            "--spares",
            "1",
            "--kill",
            "2@300",
        ],
    );
    let supervisor = running.pid();
    let offset = offset_of(&ns);
    let expected = |role| spread_cpu(role, &allowed, offset).expect("a CPU");
    let plant_cpu = expected(Role::Plant);
    // The supervisor and waiting spares take agent 1's CPU, never the plant's.
    let off_plant = expected(Role::Agent(0));
    let agent_2 = expected(Role::Agent(1));
    // Agent 2's incarnation 1 is the spare's process, settled on agent 2's CPU; a new spare
    // waits; the plant and the three other agents are the first ones.
    let agent_cpus = wait_for("the run placed, agent 2 taken over by its spare", || {
        let procs = processes_in(&ns);
        let plant = procs.iter().find(|p| role(p) == Some("plant"))?;
        let is_spare = |pid: u32| cmdline(pid).iter().any(|a| a == "--spare");
        let spares: Vec<_> = procs.iter().filter(|p| is_spare(p.pid)).collect();
        let agents: Vec<_> = procs
            .iter()
            .filter(|p| role(p) == Some("agent") && !is_spare(p.pid))
            .collect();
        if agents.len() != 3 || spares.len() != 2 || pinned_cpu(plant.pid)? != plant_cpu {
            return None;
        }
        let spare_cpus: BTreeSet<usize> = spares
            .iter()
            .map(|s| pinned_cpu(s.pid))
            .collect::<Option<_>>()?;
        // One spare waits off the plant's CPU; the other, agent 2 now, has moved to its own.
        (spare_cpus == BTreeSet::from([off_plant, agent_2])).then_some(())?;
        agents
            .iter()
            .map(|a| pinned_cpu(a.pid))
            .collect::<Option<Vec<usize>>>()
    });
    assert_ne!(off_plant, plant_cpu);
    assert_ne!(off_plant, agent_2);
    assert_eq!(
        pinned_cpu(supervisor),
        Some(off_plant),
        "the supervisor keeps off the plant's CPU"
    );
    let used: BTreeSet<usize> = agent_cpus.iter().copied().chain([plant_cpu]).collect();
    assert!(
        used.len() >= 2,
        "the plant and agents 1, 3, 4 spread over the CPUs: {agent_cpus:?}, plant {plant_cpu}"
    );
    let done = running.stop();
    assert_eq!(done.report["faults"]["spares_used"].as_u64(), Some(1));
    assert_nothing_left(&ns);
}
