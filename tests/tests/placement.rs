//! Where a realtime run's processes run. Spread (`FORMATION_CPU_PIN=spread`): the plant and
//! each agent pinned to one CPU, spread over the CPUs the run may use. Packed (the default of
//! a realtime run whose agents fit one CPU): the plant and every agent on the plant's CPU. In
//! both, the supervisor and a spare that waits run on a CPU that is not the plant's, and a
//! spare that took an agent over runs on that agent's CPU once it has settled, not on the one
//! it waited on. Needs two CPUs or more (the CI machine has two): with one there is nothing to
//! place, and the test fails.

use std::collections::BTreeSet;

use e2e::procs::role;
use e2e::{Namespace, Running, assert_nothing_left, cmdline, processes_in, run_command, wait_for};
use wire::affinity::{Placement, Role, offset_of, placed_cpu, spread_cpu};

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

/// Where a realtime run of 4 agents placed `placement` (`None`: FORMATION_CPU_PIN unset) put
/// its processes once its spare has taken agent 3 over and a new spare waits. Agent 3 is in the
/// arc of the plant's CPU when spread (agents 1-2 and 3-4 share a CPU each), so that the CPU
/// it moves to is not the one it waited on.
struct Placed {
    plant: usize,
    /// Agents 1, 2 and 4, the first processes.
    agents: Vec<usize>,
    supervisor: Option<usize>,
    /// The CPUs the run's placement gives: off the plant's (agent 1's when spread), agent 3.
    off_plant: usize,
    agent_3: usize,
}

fn place(placement: Option<Placement>, expected: Placement) -> Placed {
    let allowed = wire::affinity::allowed_cpus().expect("this process's CPUs");
    assert!(
        allowed.len() >= 2,
        "placement needs two CPUs or more to be checked; this machine gives {allowed:?}"
    );
    let ns = Namespace::unique();
    let mut command = run_command(
        &ns,
        &[
            &e2e::realtime("4", "500", "1000000000")[..],
            &["--spares", "1", "--kill", "3@300"][..],
        ]
        .concat(),
    );
    command.env_remove(wire::affinity::ENV);
    if let Some(p) = placement {
        command.env(wire::affinity::ENV, p.name());
    }
    command
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    let running = Running::spawn(command, &ns);
    let supervisor = running.pid();
    let offset = offset_of(&ns);
    let cpu = |role| placed_cpu(expected, role, &allowed, offset).expect("a CPU");
    let plant_cpu = cpu(Role::Plant);
    // The supervisor and waiting spares take agent 1's CPU when spread, never the plant's.
    let off_plant = spread_cpu(Role::agent(0, 4), &allowed, offset).expect("a CPU");
    let agent_3 = cpu(Role::agent(2, 4));
    // Agent 3's incarnation 1 is the spare's process, settled on agent 3's CPU; a new spare
    // waits; the plant and the three other agents are the first ones.
    let agent_cpus = wait_for("the run placed, agent 3 taken over by its spare", || {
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
        // One spare waits off the plant's CPU; the other, agent 3 now, has moved to its own.
        (spare_cpus == BTreeSet::from([off_plant, agent_3])).then_some(())?;
        agents
            .iter()
            .map(|a| pinned_cpu(a.pid))
            .collect::<Option<Vec<usize>>>()
    });
    let placed = Placed {
        plant: plant_cpu,
        agents: agent_cpus,
        supervisor: pinned_cpu(supervisor),
        off_plant,
        agent_3,
    };
    let done = running.stop();
    assert_eq!(done.report["faults"]["spares_used"].as_u64(), Some(1));
    assert_nothing_left(&ns);
    placed
}

#[test]
fn spread_the_plant_and_agents_share_the_cpus_and_the_supervisor_and_waiting_spares_keep_off_the_plant_s()
 {
    let p = place(Some(Placement::Spread), Placement::Spread);
    assert_ne!(p.off_plant, p.plant);
    assert_ne!(p.off_plant, p.agent_3);
    assert_eq!(
        p.supervisor,
        Some(p.off_plant),
        "the supervisor keeps off the plant's CPU"
    );
    let used: BTreeSet<usize> = p.agents.iter().copied().chain([p.plant]).collect();
    assert!(
        used.len() >= 2,
        "the plant and agents 1, 2, 4 spread over the CPUs: {:?}, plant {}",
        p.agents,
        p.plant
    );
}

#[test]
fn a_realtime_run_packs_its_plant_and_agents_on_one_cpu_and_keeps_the_supervisor_off_it() {
    let p = place(None, Placement::Pack);
    assert_eq!(
        p.plant, p.agent_3,
        "packed, agent 3 runs on the plant's CPU"
    );
    assert_eq!(
        p.agents,
        vec![p.plant; 3],
        "agents 1, 2, 4 on the plant's CPU {}",
        p.plant
    );
    assert_ne!(p.off_plant, p.plant);
    assert_eq!(
        p.supervisor,
        Some(p.off_plant),
        "the supervisor keeps off the plant's CPU"
    );
}

/// Agents under SCHED_FIFO (`--sched-agents`) wake before their state and look for it, and an
/// answer costs their CPU about three times as much: 40 of them at 1 kHz do not fit the plant's
/// CPU, and the run spreads them. 40 ordinary agents are packed, beside an ordinary plant or
/// one under SCHED_FIFO (whose sleep their answers before the last do not end). Needs the right
/// to use SCHED_FIFO (root, as in CI): without it the run exits 2 and the test fails.
#[test]
fn realtime_agents_under_sched_fifo_are_fewer_on_the_plant_s_cpu() {
    let allowed = wire::affinity::allowed_cpus().expect("this process's CPUs");
    assert!(
        allowed.len() >= 2,
        "needs two CPUs; this machine gives {allowed:?}"
    );
    let cpus_of_run = |sched: &[&str]| {
        let ns = Namespace::unique();
        let mut args = e2e::realtime("40", "1000", "1000000000").to_vec();
        args.extend_from_slice(sched);
        let mut command = run_command(&ns, &args);
        command.env_remove(wire::affinity::ENV);
        command
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped());
        let running = Running::spawn(command, &ns);
        let used = wait_for("the plant and its 40 agents pinned", || {
            let procs = processes_in(&ns);
            let placed: Vec<usize> = procs
                .iter()
                .filter(|p| matches!(role(p), Some("plant" | "agent")))
                .map(|p| pinned_cpu(p.pid))
                .collect::<Option<_>>()?;
            (placed.len() == 41).then(|| placed.into_iter().collect::<BTreeSet<usize>>())
        });
        // A run stopped before its first tick fails (exit 1): stop it once it ticks.
        e2e::wait_until_ticking(&ns, 40);
        running.stop();
        assert_nothing_left(&ns);
        used
    };
    for sched in [&[][..], &["--sched", "fifo"]] {
        let packed = cpus_of_run(sched);
        assert_eq!(packed.len(), 1, "{sched:?}: the run packs: {packed:?}");
    }
    let spread = cpus_of_run(&["--sched", "fifo", "--sched-agents"]);
    assert!(
        spread.len() >= 2,
        "agents under SCHED_FIFO spread: {spread:?}"
    );
}
