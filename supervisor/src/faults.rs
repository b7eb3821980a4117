//! Fault injection: the faults a scenario schedules at given ticks, the chaos monkey that kills
//! a random agent every few milliseconds, and the secret tokens of agent incarnations.
//!
//! In lockstep the supervisor makes the plant stop after it has published the state of a
//! fault's tick (the roster's `pause_at`), carries out the fault, and lets the plant go on: a
//! fault at tick `k` happens exactly there, whatever the machine's speed. In realtime the plant
//! never waits, so a fault happens as soon as the supervisor sees the state of its tick.

use std::time::{Duration, Instant};

use rand::{RngExt as _, SeedableRng as _, TryRng as _};
use rand_chacha::ChaCha8Rng;
use scenario::TickFault;

/// What a scheduled fault does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    /// SIGKILL agent `i` (0-based).
    Kill(usize),
    /// SIGSTOP agent `i` (0-based): it hangs until the supervisor finds it silent and replaces it.
    Hang(usize),
    /// SIGKILL the plant.
    KillPlant,
}

/// The faults a scenario injects: `kill`, `hang` and `kill_plant` at given ticks, and the chaos
/// monkey.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Faults {
    pub kills: Vec<TickFault>,
    pub hangs: Vec<TickFault>,
    /// The tick the plant is SIGKILLed at.
    pub kill_plant: Option<u64>,
    pub chaos: Option<ChaosSettings>,
}

/// `chaos_kill_every_ms` and `chaos_seed`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChaosSettings {
    pub every: Duration,
    pub seed: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Scheduled {
    tick: u64,
    kind: FaultKind,
    done: bool,
}

/// The faults of a scenario that happen at given ticks (`kill`, `hang`, `kill_plant`).
#[derive(Debug, Clone, Default)]
pub struct Plan {
    faults: Vec<Scheduled>,
}

impl Plan {
    pub fn of(faults: &Faults) -> Self {
        let mut faults: Vec<Scheduled> = faults
            .kills
            .iter()
            .map(|f| (f.tick, FaultKind::Kill(f.agent)))
            .chain(
                faults
                    .hangs
                    .iter()
                    .map(|f| (f.tick, FaultKind::Hang(f.agent))),
            )
            .chain(faults.kill_plant.map(|t| (t, FaultKind::KillPlant)))
            .map(|(tick, kind)| Scheduled {
                tick,
                kind,
                done: false,
            })
            .collect();
        faults.sort_by_key(|f| f.tick);
        Self { faults }
    }

    /// The tick of the next fault not yet carried out.
    pub fn next_tick(&self) -> Option<u64> {
        self.faults.iter().find(|f| !f.done).map(|f| f.tick)
    }

    /// Takes every fault due at or before `tick`, in schedule order.
    pub fn take_due(&mut self, tick: u64) -> Vec<FaultKind> {
        self.faults
            .iter_mut()
            .filter(|f| !f.done && f.tick <= tick)
            .map(|f| {
                f.done = true;
                f.kind
            })
            .collect()
    }
}

/// `--chaos-kill-every MS --chaos-seed S`: every `MS` milliseconds an agent drawn from a
/// generator seeded with `S` is killed. The draws are the same in every run with the same seed
/// (if the drawn agent is down at that moment, nobody is killed that time).
#[derive(Debug)]
pub struct Chaos {
    every: Duration,
    next: Instant,
    rng: ChaCha8Rng,
    n: usize,
}

impl Chaos {
    /// The chaos monkey of a run of `n` agents that started at `start`.
    pub fn new(settings: ChaosSettings, n: usize, start: Instant) -> Self {
        Self {
            every: settings.every,
            next: start + settings.every,
            rng: ChaCha8Rng::seed_from_u64(settings.seed),
            n,
        }
    }

    /// The next victim (0-based) once its time has come.
    pub fn due(&mut self, now: Instant) -> Option<usize> {
        if now < self.next {
            return None;
        }
        // Catch up without a burst if the supervisor was held up.
        while self.next <= now {
            self.next += self.every;
        }
        Some(self.rng.random_range(0..self.n))
    }
}

/// A fresh random token for an agent incarnation (never 0, which an agent started without one
/// sends).
pub fn token() -> u64 {
    let mut t = rand::rngs::SysRng.try_next_u64().unwrap_or_else(|_| {
        // The OS's generator cannot fail on Linux >= 3.17; fall back to the clock.
        wire::clock::monotonic_ns().wrapping_mul(0x9e37_79b9_7f4a_7c15)
            ^ u64::from(std::process::id())
    });
    if t == 0 {
        t = 1;
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plan_takes_faults_in_tick_order() {
        let at = |agent, tick| TickFault { agent, tick };
        let mut plan = Plan::of(&Faults {
            kills: vec![at(1, 30), at(0, 10)],
            hangs: vec![at(2, 10)],
            kill_plant: Some(20),
            chaos: None,
        });
        assert_eq!(plan.next_tick(), Some(10));
        assert_eq!(plan.take_due(9), vec![]);
        assert_eq!(
            plan.take_due(10),
            vec![FaultKind::Kill(0), FaultKind::Hang(2)]
        );
        assert_eq!(plan.next_tick(), Some(20));
        assert_eq!(
            plan.take_due(35),
            vec![FaultKind::KillPlant, FaultKind::Kill(1)]
        );
        assert_eq!(plan.next_tick(), None);
    }

    #[test]
    fn chaos_victims_repeat_with_the_seed() {
        let settings = ChaosSettings {
            every: Duration::from_millis(10),
            seed: 42,
        };
        let t0 = Instant::now();
        let draw = || {
            let mut c = Chaos::new(settings, 6, t0);
            assert_eq!(c.due(t0), None);
            (1..=20)
                .map(|k| c.due(t0 + Duration::from_millis(10 * k)).unwrap())
                .collect::<Vec<_>>()
        };
        let a = draw();
        assert_eq!(a, draw());
        assert!(a.iter().all(|&i| i < 6));
        assert!(a.iter().any(|&i| i != a[0]), "{a:?}");
    }

    #[test]
    fn tokens_differ_and_are_not_zero() {
        let a = token();
        let b = token();
        assert_ne!(a, 0);
        assert_ne!(a, b);
    }
}
