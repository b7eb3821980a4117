//! Optional CPU placement of the runtime's processes (`FORMATION_CPU_PIN`).
//!
//! All `n + 1` processes of a lockstep run poll (yielding the core) while they wait, so each
//! CPU round-robins the processes that the scheduler put on it, and the cycle lasts about one
//! round of the plant's CPU. Linux places these always-runnable processes unevenly and keeps
//! them there (on 2 CPUs, 9 processes were split 6 / 3 as often as 5 / 4), so the cycle differs
//! from run to run by up to a third. `FORMATION_CPU_PIN=spread` pins every process to one CPU
//! of the set it may run on (`sched_getaffinity`, so `taskset` still chooses the set): the
//! plant to the first, agent `i` (0-based) to the `(i + 1) mod m`-th of the `m` CPUs. Agents
//! are then split evenly and the plant shares its CPU with at most as many agents as any other
//! CPU has.
//!
//! Pinning is off by default: pinned processes cannot move away from a CPU that something else
//! keeps busy, and two pinned runs on one machine would share the same CPUs.

use std::io;

use thiserror::Error;

/// The environment variable that selects the placement.
pub const ENV: &str = "FORMATION_CPU_PIN";

/// Which process of the run is being placed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Plant,
    /// Agent `i`, 0-based.
    Agent(usize),
}

/// What `FORMATION_CPU_PIN` asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Placement {
    /// Leave placement to the scheduler (unset, empty or `off`).
    Off,
    /// One CPU per process, agents spread evenly (`spread`).
    Spread,
}

/// The placement could not be applied.
#[derive(Debug, Error)]
pub enum AffinityError {
    #[error("{ENV} must be `off` or `spread`, got `{0}`")]
    BadValue(String),
    #[error("cannot read or set the CPU affinity: {0}")]
    Os(#[from] io::Error),
}

impl Placement {
    /// The placement the environment asks for.
    pub fn from_env() -> Result<Self, AffinityError> {
        match std::env::var(ENV) {
            Err(std::env::VarError::NotPresent) => Ok(Self::Off),
            Err(std::env::VarError::NotUnicode(v)) => {
                Err(AffinityError::BadValue(v.to_string_lossy().into_owned()))
            }
            Ok(v) => Self::parse(&v),
        }
    }

    pub fn parse(value: &str) -> Result<Self, AffinityError> {
        match value.trim() {
            "" | "off" => Ok(Self::Off),
            "spread" => Ok(Self::Spread),
            other => Err(AffinityError::BadValue(other.to_string())),
        }
    }
}

/// The CPU of `allowed` (non-empty) that [`Placement::Spread`] gives `role`.
pub fn spread_cpu(role: Role, allowed: &[usize]) -> Option<usize> {
    let m = allowed.len();
    let index = match role {
        Role::Plant => 0,
        Role::Agent(i) => (i % m.max(1) + 1) % m.max(1),
    };
    allowed.get(index).copied()
}

/// The CPUs this process may run on, in increasing order.
pub fn allowed_cpus() -> io::Result<Vec<usize>> {
    // SAFETY: a zeroed cpu_set_t is an empty set; sched_getaffinity writes at most its size.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: pid 0 is the calling thread; the pointer and size describe `set`.
    let rc = unsafe { libc::sched_getaffinity(0, size_of::<libc::cpu_set_t>(), &mut set) };
    if rc != 0 {
        return Err(io::Error::last_os_error());
    }
    let max = 8 * size_of::<libc::cpu_set_t>();
    // SAFETY: CPU_ISSET only reads `set`, for indices below its capacity.
    Ok((0..max)
        .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
        .collect())
}

/// Pins the calling process (its current thread and the threads it starts later) to `cpu`.
pub fn pin_to(cpu: usize) -> io::Result<()> {
    // SAFETY: a zeroed cpu_set_t is an empty set; CPU_SET adds one CPU below its capacity.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    if cpu >= 8 * size_of::<libc::cpu_set_t>() {
        return Err(io::Error::from(io::ErrorKind::InvalidInput));
    }
    // SAFETY: as above.
    unsafe { libc::CPU_SET(cpu, &mut set) };
    // SAFETY: pid 0 is the calling thread; the pointer and size describe `set`.
    let rc = unsafe { libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), &set) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Applies what `FORMATION_CPU_PIN` asks for to the calling process, as `role`; returns the
/// CPU it was pinned to (`None`: not pinned). Call it first thing, before threads start.
pub fn apply_from_env(role: Role) -> Result<Option<usize>, AffinityError> {
    match Placement::from_env()? {
        Placement::Off => Ok(None),
        Placement::Spread => {
            let allowed = allowed_cpus()?;
            match spread_cpu(role, &allowed) {
                Some(cpu) if allowed.len() > 1 => {
                    pin_to(cpu)?;
                    Ok(Some(cpu))
                }
                _ => Ok(None),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_are_parsed() {
        assert_eq!(Placement::parse("").unwrap(), Placement::Off);
        assert_eq!(Placement::parse("off").unwrap(), Placement::Off);
        assert_eq!(Placement::parse(" spread ").unwrap(), Placement::Spread);
        assert!(matches!(
            Placement::parse("all"),
            Err(AffinityError::BadValue(v)) if v == "all"
        ));
    }

    #[test]
    fn agents_are_spread_evenly_and_the_plant_has_no_more_than_others() {
        let cpus = [0, 1];
        let agents = |cpu: usize, n: usize| {
            (0..n)
                .filter(|&i| spread_cpu(Role::Agent(i), &cpus) == Some(cpu))
                .count()
        };
        assert_eq!(spread_cpu(Role::Plant, &cpus), Some(0));
        assert_eq!((agents(0, 8), agents(1, 8)), (4, 4));
        assert_eq!((agents(0, 7), agents(1, 7)), (3, 4));
        // Enough CPUs: one each.
        let many: Vec<usize> = (4..12).collect();
        let mut used: Vec<usize> = (0..7)
            .filter_map(|i| spread_cpu(Role::Agent(i), &many))
            .chain(spread_cpu(Role::Plant, &many))
            .collect();
        used.sort();
        used.dedup();
        assert_eq!(used.len(), 8);
        assert_eq!(spread_cpu(Role::Agent(0), &[]), None);
    }

    #[test]
    fn this_process_may_run_somewhere() {
        assert!(!allowed_cpus().unwrap().is_empty());
    }
}
