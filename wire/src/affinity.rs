//! CPU placement of the runtime's processes (`FORMATION_CPU_PIN`).
//!
//! All `n + 1` processes of a lockstep run poll (yielding the core) while they wait, so each
//! CPU round-robins the processes that the scheduler put on it, and a cycle lasts about one
//! round of the plant's CPU. Left to itself, Linux puts these processes on the CPUs unevenly
//! and keeps them there: agents woken by the plant's first state are pulled onto the plant's
//! CPU, and always-runnable processes are not moved back. On 2 CPUs, 9 processes ran split
//! 6 / 3 and 7 / 2 (measured with `perf sched`), and the cycle varied from run to run by a third.
//!
//! So by default (`FORMATION_CPU_PIN` unset or `spread`) every process pins itself to one CPU of
//! the set it may run on (`sched_getaffinity`, so `taskset` still chooses the set), spread
//! evenly: with `m` CPUs and an offset `h` taken from the namespace's name (so that concurrent
//! runs start on different CPUs), the plant takes CPU `h mod m`, and the cycle of `n` agents is
//! cut into `m` arcs of consecutive agents, agent `i` (0-based) in arc `b = floor(i m / n)` on
//! CPU `(h + b + 1) mod m` of the set. The plant then shares its CPU with the last arc, which
//! is never longer than another. Neighbours share a CPU but at the arcs' ends: an agent reads
//! its neighbours' positions off the state board, and their lines stay in that CPU's cache.
//! With agent `i` on CPU `(h + i + 1) mod m`, as before, every neighbour ran on the other CPU
//! of two; at n = 64 the cycle's median was 1-6 us lower with arcs in six pairs of runs out of
//! six (at n = 32 and 128 within the noise; BENCHMARKS.md).
//! `FORMATION_CPU_PIN=off` leaves placement to the scheduler (pinned
//! processes cannot move away from a CPU that something else keeps busy). If the system refuses
//! the affinity, the process runs unpinned.
//!
//! A realtime run is different: its processes block between ticks, and waking a process on
//! the other CPU of these virtual machines costs more than sharing one. With the plant and its
//! agents spread over two CPUs, the agents on the plant's CPU missed 1 % of their deadlines at
//! 1 kHz (n = 8: 43-51 misses in 4000 ticks) and the others none; with every one of them on
//! the plant's CPU, the run missed 0-6, and its cycle halved (25 against 47 us). So `pack`
//! puts the plant and every agent on one CPU and the supervisor and waiting spares on another,
//! and a realtime run packs by default when its agents fit one CPU ([`Placement::realtime`]).
//! Fewer agents under SCHED_FIFO fit: they wake before their state and look for it.

use thiserror::Error;

use crate::namespace::Namespace;

/// The environment variable that selects the placement.
pub const ENV: &str = crate::env::CPU_PIN_VAR;
/// The environment variable that names the CPUs to spread over.
pub use crate::env::CPU_SET_VAR;

/// Which process of the run is being placed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Plant,
    /// Agent `id` (0-based) of a run of `n` agents.
    Agent {
        id: usize,
        n: usize,
    },
}

impl Role {
    /// Agent `id` (0-based) of a run of `n` agents.
    pub fn agent(id: usize, n: usize) -> Self {
        Self::Agent { id, n }
    }

    /// The first agent, whose CPU ([`spread_cpu`]) is never the plant's when there are two.
    const FIRST_AGENT: Self = Self::Agent { id: 0, n: 1 };
}

/// What `FORMATION_CPU_PIN` asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Placement {
    /// Leave placement to the scheduler (`off`).
    Off,
    /// One CPU per process, agents spread evenly (`spread`; the default in lockstep).
    Spread,
    /// The plant and every agent on one CPU, the plant's (`pack`; the default of a realtime
    /// run whose agents fit one CPU, see [`Placement::realtime`]).
    Pack,
}

/// `FORMATION_CPU_PIN` has a value that is not `spread`, `pack` or `off`.
#[derive(Debug, Error, PartialEq, Eq)]
#[error("{ENV} must be `spread`, `pack` or `off` (unset: the run's default), got `{0}`")]
pub struct BadPlacement(pub String);

impl Placement {
    /// Most time per tick that the agents of a packed run may take together, as a share of the
    /// period: a packed run's agents answer one after another.
    pub const PACKED_SHARE: f64 = 0.5;
    /// What one agent's answer costs its CPU per tick, at most, on the machines measured: a
    /// packed cycle of 25 us at n = 8 and 190 us at n = 64, about 3 us per agent.
    pub const PACKED_COST_PER_AGENT_US: f64 = 5.0;
    /// The same for agents under SCHED_FIFO (`--sched-agents`), which wake before their state
    /// and look for it: packed at 1 kHz, n = 64, a cycle took 694-758 us at the median (1.1-1.2
    /// ms at p99), against 509-550 us spread, and the period jitter's median was 5-8 us
    /// against 2. Ordinary agents beside a plant under SCHED_FIFO cost what they cost beside
    /// an ordinary one, now that their answers before the last do not wake it
    /// (`Waiter::wait_for_rings`): packed at n = 64 they missed 5-35 deadlines in 4000 ticks,
    /// spread 8-45.
    pub const PACKED_COST_PER_AGENT_FIFO_US: f64 = 16.0;

    /// The placement the environment asks for (unset or empty: `spread`, the default of a
    /// process started without the supervisor's word).
    pub fn from_env() -> Result<Self, BadPlacement> {
        Ok(Self::asked()?.unwrap_or(Self::Spread))
    }

    /// The placement the environment names, `None` if it names none (unset or empty).
    pub fn asked() -> Result<Option<Self>, BadPlacement> {
        match std::env::var(ENV) {
            Err(std::env::VarError::NotPresent) => Ok(None),
            Err(std::env::VarError::NotUnicode(v)) => {
                Err(BadPlacement(v.to_string_lossy().into_owned()))
            }
            Ok(v) if v.trim().is_empty() => Ok(None),
            Ok(v) => Self::parse(&v).map(Some),
        }
    }

    pub fn parse(value: &str) -> Result<Self, BadPlacement> {
        match value.trim() {
            "off" => Ok(Self::Off),
            "" | "spread" => Ok(Self::Spread),
            "pack" => Ok(Self::Pack),
            other => Err(BadPlacement(other.to_string())),
        }
    }

    /// The value of [`ENV`] that asks for this placement.
    pub fn name(self) -> &'static str {
        match self {
            Self::Off => "off",
            Self::Spread => "spread",
            Self::Pack => "pack",
        }
    }

    /// The placement of a run of `n` agents: the one `FORMATION_CPU_PIN` names, else
    /// [`Placement::realtime`] for a realtime run ticking every `realtime_period` (its agents
    /// under SCHED_FIFO if `agents_fifo`), else `spread` (lockstep).
    pub fn of_run(
        n: usize,
        realtime_period: Option<std::time::Duration>,
        agents_fifo: bool,
    ) -> Result<Self, BadPlacement> {
        Ok(match (Self::asked()?, realtime_period) {
            (Some(asked), _) => asked,
            (None, Some(period)) => Self::realtime(n, period, agents_fifo),
            (None, None) => Self::Spread,
        })
    }

    /// The default placement of a realtime run of `n` agents ticking every `period`: `pack`
    /// when the agents' answers fit [`Self::PACKED_SHARE`] of the period on one CPU at
    /// [`Self::PACKED_COST_PER_AGENT_US`] each (at 1 kHz up to 100 agents), or
    /// [`Self::PACKED_COST_PER_AGENT_FIFO_US`] for agents under SCHED_FIFO (up to 31), else
    /// `spread`.
    pub fn realtime(n: usize, period: std::time::Duration, agents_fifo: bool) -> Self {
        let per_agent_us = if agents_fifo {
            Self::PACKED_COST_PER_AGENT_FIFO_US
        } else {
            Self::PACKED_COST_PER_AGENT_US
        };
        let packed_us = n as f64 * per_agent_us;
        if packed_us <= period.as_secs_f64() * 1e6 * Self::PACKED_SHARE {
            Self::Pack
        } else {
            Self::Spread
        }
    }
}

/// The CPU of `allowed` that `placement` gives `role` with offset `offset` (`None` with `off`
/// or no CPUs).
pub fn placed_cpu(
    placement: Placement,
    role: Role,
    allowed: &[usize],
    offset: usize,
) -> Option<usize> {
    match placement {
        Placement::Off => None,
        Placement::Spread => spread_cpu(role, allowed, offset),
        Placement::Pack => spread_cpu(Role::Plant, allowed, offset),
    }
}

/// The CPU that `placement` gives `role` of a run in `namespace` over the run's CPUs `cpus`,
/// as the process of that role computes it for itself ([`apply_from_env`]): `None` with `off`
/// or fewer than two CPUs.
pub fn placed_cpu_of_run(
    placement: Placement,
    role: Role,
    cpus: &[usize],
    namespace: &Namespace,
) -> Option<usize> {
    if placement == Placement::Off || cpus.len() < 2 {
        return None;
    }
    placed_cpu(placement, role, cpus, offset_of(namespace))
}

/// The CPU of `allowed` that [`Placement::Spread`] gives `role` with offset `offset`.
pub fn spread_cpu(role: Role, allowed: &[usize], offset: usize) -> Option<usize> {
    let m = allowed.len();
    if m == 0 {
        return None;
    }
    let index = match role {
        Role::Plant => offset % m,
        Role::Agent { id, n } => (offset % m + arc_of(id, n, m) + 1) % m,
    };
    allowed.get(index).copied()
}

/// The arc of agent `id` (0-based) when the cycle of `n` agents is cut into `m` arcs of
/// consecutive agents: `floor(id m / n)`, in `0..m` (an `id` past `n` counts as the last).
fn arc_of(id: usize, n: usize, m: usize) -> usize {
    let n = n.max(id + 1);
    let arc = id as u128 * m as u128 / n as u128;
    usize::try_from(arc).unwrap_or(0)
}

/// The CPU of the run's processes that must not disturb the plant: the supervisor, and a
/// spare agent process from its start until it is given an agent and has answered (then it
/// takes that agent's, [`Role::Agent`]). It is agent 1's, never the plant's. This kernel
/// preempts no process in the kernel ("Dynamic Preempt: none"): a spare starting (fork, exec,
/// mapping the run's memory) held the plant's CPU for up to 4.4 ms, and the supervisor's look
/// for dead nodes for 2-5 ms, while the plant's tick was due (`perf sched`). `None`: not pinned
/// (as [`apply_from_env`]).
pub fn off_plant_cpu(namespace: &Namespace) -> Result<Option<usize>, BadPlacement> {
    // Agent 1's CPU when spread; the same CPU, not the plant's, when packed; none when off.
    let placement = match Placement::from_env()? {
        Placement::Off => Placement::Off,
        Placement::Spread | Placement::Pack => Placement::Spread,
    };
    cpu_with(placement, Role::FIRST_AGENT, namespace)
}

/// Pins the calling thread (and the threads and processes it starts later) to
/// [`off_plant_cpu`]; returns the CPU (`None`: not pinned, or the system refused).
pub fn place_off_plant(namespace: &Namespace) -> Result<Option<usize>, BadPlacement> {
    Ok(off_plant_cpu(namespace)?.filter(|&cpu| pin_to(cpu).is_ok()))
}

/// The offset of a namespace's runs: a hash of its name (FNV-1a).
pub fn offset_of(namespace: &Namespace) -> usize {
    let hash = namespace
        .name()
        .bytes()
        .fold(0xcbf2_9ce4_8422_2325_u64, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
        });
    (hash % 4096) as usize
}

/// The CPUs the calling thread may run on, and pinning it (and the threads it starts later) to
/// one of them.
pub use platform::affinity::{AffinityError, allowed_cpus, current_cpu, pin_to};

/// Places the calling process, as `role` of a run in `namespace`, as `FORMATION_CPU_PIN` asks;
/// returns the CPU it was pinned to (`None`: not pinned: `off`, a single CPU, or the system
/// refused). Call it first thing, before threads start. Only a bad value is an error.
pub fn apply_from_env(role: Role, namespace: &Namespace) -> Result<Option<usize>, BadPlacement> {
    Ok(cpu_of(role, namespace)?.filter(|&cpu| pin_to(cpu).is_ok()))
}

/// The CPU that `FORMATION_CPU_PIN` gives `role` of a run in `namespace`: `None` with `off`,
/// with a single CPU, or when the CPUs cannot be read.
fn cpu_of(role: Role, namespace: &Namespace) -> Result<Option<usize>, BadPlacement> {
    cpu_with(Placement::from_env()?, role, namespace)
}

/// The CPU that `placement` gives `role` of a run in `namespace`: `None` with `off`, with a
/// single CPU, or when the CPUs cannot be read.
fn cpu_with(
    placement: Placement,
    role: Role,
    namespace: &Namespace,
) -> Result<Option<usize>, BadPlacement> {
    if placement == Placement::Off {
        return Ok(None);
    }
    let Some(allowed) = run_cpus() else {
        return Ok(None);
    };
    Ok(placed_cpu_of_run(placement, role, &allowed, namespace))
}

/// The CPUs the run spreads over: those of [`CPU_SET_VAR`] (a child of the supervisor), or
/// those the calling thread may run on; `None` if neither can be read.
fn run_cpus() -> Option<Vec<usize>> {
    let given = std::env::var(CPU_SET_VAR).ok().and_then(|v| parse_cpus(&v));
    given.or_else(|| allowed_cpus().ok())
}

/// The value of [`CPU_SET_VAR`] for `cpus`.
pub fn cpu_set_value(cpus: &[usize]) -> String {
    cpus.iter()
        .map(usize::to_string)
        .collect::<Vec<_>>()
        .join(",")
}

/// `0,1,...` as CPUs; `None` if empty or not such a list.
fn parse_cpus(value: &str) -> Option<Vec<usize>> {
    let cpus = value
        .split(',')
        .map(|c| c.trim().parse().ok())
        .collect::<Option<Vec<usize>>>()?;
    (!cpus.is_empty()).then_some(cpus)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_are_parsed() {
        assert_eq!(Placement::parse("").unwrap(), Placement::Spread);
        assert_eq!(Placement::parse("off").unwrap(), Placement::Off);
        assert_eq!(Placement::parse(" spread ").unwrap(), Placement::Spread);
        assert_eq!(Placement::parse("all"), Err(BadPlacement("all".into())));
    }

    #[test]
    fn agents_are_spread_evenly_and_the_plant_has_no_more_than_others() {
        let cpus = [0, 1];
        for offset in [0, 1, 7] {
            let agents = |cpu: usize, n: usize| {
                (0..n)
                    .filter(|&i| spread_cpu(Role::agent(i, n), &cpus, offset) == Some(cpu))
                    .count()
            };
            let plant = spread_cpu(Role::Plant, &cpus, offset).unwrap();
            let other = 1 - plant;
            assert_eq!((agents(plant, 8), agents(other, 8)), (4, 4));
            assert_eq!((agents(plant, 7), agents(other, 7)), (3, 4));
        }
        // Enough CPUs: one each.
        let many: Vec<usize> = (4..12).collect();
        let mut used: Vec<usize> = (0..7)
            .filter_map(|i| spread_cpu(Role::agent(i, 7), &many, 5))
            .chain(spread_cpu(Role::Plant, &many, 5))
            .collect();
        used.sort();
        used.dedup();
        assert_eq!(used.len(), 8);
        assert_eq!(spread_cpu(Role::agent(0, 4), &[], 0), None);
    }

    #[test]
    fn neighbours_share_a_cpu_but_at_the_ends_of_the_arcs_and_the_plant_s_arc_is_shortest() {
        for (cpus, n) in [
            (&[0, 1][..], 64),
            (&[0, 1], 7),
            (&[2, 3, 5], 10),
            (&[0, 1, 2, 3], 1024),
        ] {
            let m = cpus.len();
            for offset in [0, 1, 7] {
                let cpu = |i: usize| spread_cpu(Role::agent(i, n), cpus, offset).unwrap();
                // Agents i and i + 1 on different CPUs: once per arc, where it ends.
                let cuts = (0..n).filter(|&i| cpu(i) != cpu((i + 1) % n)).count();
                assert_eq!(cuts, m, "{n} agents on {cpus:?}, offset {offset}");
                let on = |c: usize| (0..n).filter(|&i| cpu(i) == c).count();
                let plant = spread_cpu(Role::Plant, cpus, offset).unwrap();
                let fewest = cpus.iter().map(|&c| on(c)).min().unwrap();
                assert_eq!(on(plant), fewest, "{n} agents on {cpus:?}, offset {offset}");
                assert!(cpus.iter().all(|&c| on(c) <= fewest + 1));
            }
        }
        // An id past n counts as the last agent's arc, never past the CPUs.
        assert_eq!(arc_of(9, 4, 2), 1);
        assert_eq!(arc_of(0, 0, 2), 0);
    }

    #[test]
    fn a_cpu_set_is_written_and_read_back() {
        assert_eq!(cpu_set_value(&[0, 1, 5]), "0,1,5");
        assert_eq!(parse_cpus("0,1,5"), Some(vec![0, 1, 5]));
        assert_eq!(parse_cpus(&cpu_set_value(&[3])), Some(vec![3]));
        assert_eq!(parse_cpus(""), None);
        assert_eq!(parse_cpus("0,x"), None);
    }

    #[test]
    fn the_supervisor_and_the_spares_run_off_the_plant_s_cpu() {
        // `off_plant_cpu` takes agent 1's CPU, which is never the plant's when there are two.
        for cpus in [&[0, 1][..], &[2, 3, 5]] {
            for offset in [0, 1, 7] {
                let spare = spread_cpu(Role::FIRST_AGENT, cpus, offset);
                assert!(spare.is_some());
                assert_ne!(spare, spread_cpu(Role::Plant, cpus, offset));
            }
        }
    }

    #[test]
    fn packed_the_plant_and_agents_share_one_cpu_and_the_supervisor_has_another() {
        for cpus in [&[0, 1][..], &[2, 3, 5]] {
            for offset in [0, 1, 7] {
                let plant = placed_cpu(Placement::Pack, Role::Plant, cpus, offset);
                assert!(plant.is_some());
                for i in 0..9 {
                    assert_eq!(
                        placed_cpu(Placement::Pack, Role::agent(i, 9), cpus, offset),
                        plant
                    );
                }
                // `off_plant_cpu` spreads agent 1 whatever the placement.
                assert_ne!(spread_cpu(Role::FIRST_AGENT, cpus, offset), plant);
            }
        }
        assert_eq!(placed_cpu(Placement::Off, Role::Plant, &[0, 1], 0), None);
        assert_eq!(Placement::parse("pack").unwrap(), Placement::Pack);
        for p in [Placement::Off, Placement::Spread, Placement::Pack] {
            assert_eq!(Placement::parse(p.name()).unwrap(), p);
        }
    }

    #[test]
    fn a_realtime_run_packs_while_its_agents_fit_half_a_period_fewer_of_realtime_agents() {
        let ms = std::time::Duration::from_millis(1);
        use Placement::{Pack, Spread};
        // (n, period, agents under SCHED_FIFO, placement): 5 us per agent, 16 for such agents.
        let cases = [
            (8, ms, false, Pack),
            (64, ms, false, Pack),
            (100, ms, false, Pack),
            (101, ms, false, Spread),
            (1000, 10 * ms, false, Pack),
            (1024, 10 * ms, false, Spread),
            (8, ms, true, Pack),
            (31, ms, true, Pack),
            (32, ms, true, Spread),
            (64, ms, true, Spread),
            (64, 10 * ms, true, Pack),
        ];
        for (n, period, fifo, want) in cases {
            assert_eq!(
                Placement::realtime(n, period, fifo),
                want,
                "n = {n}, {period:?}, fifo {fifo}"
            );
        }
    }

    #[test]
    fn offsets_differ_between_namespaces() {
        let offsets: std::collections::BTreeSet<usize> = ["a", "b", "run1", "run2", "p1n0t5"]
            .iter()
            .map(|n| offset_of(&Namespace::new(n).unwrap()) % 2)
            .collect();
        assert_eq!(offsets.len(), 2);
    }

    #[test]
    fn this_process_may_run_somewhere() {
        assert!(!allowed_cpus().unwrap().is_empty());
    }
}
