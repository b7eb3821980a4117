//! Fault injection: the faults a scenario schedules at given ticks, the chaos monkey that kills
//! a random agent every few milliseconds, and the secret tokens of agent incarnations.
//!
//! In lockstep the supervisor makes the plant stop after it has published the state of a
//! fault's tick (the roster's `pause_at`), carries out the fault, and lets the plant go on: a
//! fault at tick `k` happens exactly there, whatever the machine's speed. Its outage is counted
//! in ticks too: the agent is held for `outage_ticks` ticks, and the plant stops again where
//! the outage ends until the replacement is handed the agent, then waits for its answer; the
//! chaos monkey's kills are drawn per tick of simulated time. In realtime the plant never
//! waits, so a fault happens as soon as the supervisor sees the state of its tick, an outage
//! lasts as long as the restart takes, and the chaos monkey runs on the wall clock.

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
    /// Lockstep: the chaos monkey SIGKILLs agent `i` (0-based), drawn from the seed.
    Chaos(usize),
    /// Lockstep: the outage of agent `i` (0-based) ends; its replacement answers this tick.
    Resume(usize),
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

/// Lockstep: the faults' time in ticks of simulated time, so that a run's faults are a
/// function of its scenario alone.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SimulatedTime {
    /// Ticks an injected kill or hang without a `+N` holds its agent.
    pub outage_ticks: u64,
    /// The chaos monkey's interval in ticks.
    pub chaos_every_ticks: Option<u64>,
    /// Ticks of the run: the last chaos kill comes before.
    pub steps: u64,
    /// Agents to draw the chaos victims from.
    pub n: usize,
}

/// One fault due at a tick, and in lockstep the ticks its agent is held.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Due {
    pub kind: FaultKind,
    pub outage: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Scheduled {
    tick: u64,
    kind: FaultKind,
    outage: u64,
    done: bool,
}

/// The faults of a scenario that happen at given ticks (`kill`, `hang`, `kill_plant`; in
/// lockstep the chaos kills and the ends of the outages too).
#[derive(Debug, Clone, Default)]
pub struct Plan {
    faults: Vec<Scheduled>,
}

impl Plan {
    /// The plan of `faults`; `lockstep` gives their time in ticks (realtime: `None`, the chaos
    /// monkey is [`Chaos`], on the wall clock).
    pub fn of(faults: &Faults, lockstep: Option<SimulatedTime>) -> Self {
        let default_outage = lockstep.map_or(1, |l| l.outage_ticks);
        let outage = |f: &TickFault| f.outage.unwrap_or(default_outage);
        let mut faults: Vec<Scheduled> = faults
            .kills
            .iter()
            .map(|f| (f.tick, FaultKind::Kill(f.agent), outage(f)))
            .chain(
                faults
                    .hangs
                    .iter()
                    .map(|f| (f.tick, FaultKind::Hang(f.agent), outage(f))),
            )
            .chain(faults.kill_plant.map(|t| (t, FaultKind::KillPlant, 0)))
            .chain(Self::chaos_kills(faults.chaos, lockstep))
            .map(|(tick, kind, outage)| Scheduled {
                tick,
                kind,
                outage,
                done: false,
            })
            .collect();
        // Stable: faults of one tick keep the order of the scenario's lists.
        faults.sort_by_key(|f| f.tick);
        Self { faults }
    }

    /// Lockstep: a chaos kill every `chaos_every_ticks` ticks from tick `chaos_every_ticks` on,
    /// before the last tick, its victim drawn as [`Chaos`] draws it.
    fn chaos_kills(
        chaos: Option<ChaosSettings>,
        lockstep: Option<SimulatedTime>,
    ) -> Vec<(u64, FaultKind, u64)> {
        let (Some(chaos), Some(l)) = (chaos, lockstep) else {
            return Vec::new();
        };
        let Some(every) = l.chaos_every_ticks.filter(|&e| e > 0) else {
            return Vec::new();
        };
        if l.n == 0 {
            return Vec::new();
        }
        let mut rng = ChaCha8Rng::seed_from_u64(chaos.seed);
        (1..)
            .map(|k| k * every)
            .take_while(|&tick| tick < l.steps)
            .map(|tick| {
                let victim = rng.random_range(0..l.n);
                (tick, FaultKind::Chaos(victim), l.outage_ticks)
            })
            .collect()
    }

    /// Lockstep: agent `i`'s outage ends at `tick` (the plant stops there until its
    /// replacement is handed the agent).
    pub fn resume_at(&mut self, i: usize, tick: u64) {
        self.faults.push(Scheduled {
            tick,
            kind: FaultKind::Resume(i),
            outage: 0,
            done: false,
        });
        self.faults.sort_by_key(|f| f.tick);
    }

    /// The agents whose outage ends at or before `tick`, not yet taken.
    pub fn resumes_due(&self, tick: u64) -> impl Iterator<Item = usize> + '_ {
        self.faults.iter().filter_map(move |f| match f.kind {
            FaultKind::Resume(i) if !f.done && f.tick <= tick => Some(i),
            _ => None,
        })
    }

    /// The tick of the next fault not yet carried out.
    pub fn next_tick(&self) -> Option<u64> {
        self.faults.iter().find(|f| !f.done).map(|f| f.tick)
    }

    /// Takes every fault due at or before `tick`, in schedule order (the end of an outage
    /// before the faults of its tick, so that a fault there finds the replacement).
    pub fn take_due(&mut self, tick: u64) -> Vec<Due> {
        let mut due: Vec<Due> = self
            .faults
            .iter_mut()
            .filter(|f| !f.done && f.tick <= tick)
            .map(|f| {
                f.done = true;
                Due {
                    kind: f.kind,
                    outage: f.outage,
                }
            })
            .collect();
        due.sort_by_key(|d| !matches!(d.kind, FaultKind::Resume(_)));
        due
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

    fn kinds(due: Vec<Due>) -> Vec<FaultKind> {
        due.into_iter().map(|d| d.kind).collect()
    }

    #[test]
    fn plan_takes_faults_in_tick_order() {
        let at = |agent, tick| TickFault {
            agent,
            tick,
            outage: None,
        };
        let mut plan = Plan::of(
            &Faults {
                kills: vec![at(1, 30), at(0, 10)],
                hangs: vec![at(2, 10)],
                kill_plant: Some(20),
                chaos: None,
            },
            None,
        );
        assert_eq!(plan.next_tick(), Some(10));
        assert_eq!(plan.take_due(9), vec![]);
        assert_eq!(
            kinds(plan.take_due(10)),
            vec![FaultKind::Kill(0), FaultKind::Hang(2)]
        );
        assert_eq!(plan.next_tick(), Some(20));
        assert_eq!(
            kinds(plan.take_due(35)),
            vec![FaultKind::KillPlant, FaultKind::Kill(1)]
        );
        assert_eq!(plan.next_tick(), None);
    }

    #[test]
    fn in_lockstep_outages_end_at_ticks_and_chaos_kills_at_ticks_of_the_seed() {
        let clock = SimulatedTime {
            outage_ticks: 4,
            chaos_every_ticks: Some(1000),
            steps: 20_000,
            n: 8,
        };
        let faults = Faults {
            kills: vec![TickFault {
                agent: 1,
                tick: 300,
                outage: Some(50),
            }],
            hangs: vec![TickFault {
                agent: 2,
                tick: 500,
                outage: None,
            }],
            kill_plant: None,
            chaos: Some(ChaosSettings {
                every: Duration::from_millis(50_000),
                seed: 7,
            }),
        };
        let mut plan = Plan::of(&faults, Some(clock));
        let due = plan.take_due(300);
        assert_eq!(
            due,
            [Due {
                kind: FaultKind::Kill(1),
                outage: 50
            }]
        );
        plan.resume_at(1, 350);
        assert_eq!(plan.next_tick(), Some(350));
        assert_eq!(kinds(plan.take_due(350)), [FaultKind::Resume(1)]);
        assert_eq!(plan.take_due(500)[0].outage, 4);
        let chaos: Vec<(u64, usize)> = plan
            .faults
            .iter()
            .filter_map(|f| match f.kind {
                FaultKind::Chaos(i) => Some((f.tick, i)),
                _ => None,
            })
            .collect();
        // Ticks 1000, 2000, ..., 19000: tick 20000 is not run.
        assert_eq!(chaos.len(), 19);
        assert!(
            chaos
                .iter()
                .enumerate()
                .all(|(j, &(t, i))| t == 1000 * (j as u64 + 1) && i < 8)
        );
        // The victims are those the wall-clock monkey draws with the same seed.
        let t0 = Instant::now();
        let mut monkey = Chaos::new(faults.chaos.unwrap(), 8, t0);
        let drawn: Vec<usize> = (1..=19)
            .map(|k| monkey.due(t0 + Duration::from_secs(50 * k)).unwrap())
            .collect();
        assert_eq!(chaos.iter().map(|c| c.1).collect::<Vec<_>>(), drawn);
        // The end of an outage is taken before the faults of its tick.
        plan.resume_at(0, 3000);
        assert_eq!(
            kinds(plan.take_due(3000)),
            [
                FaultKind::Resume(0),
                FaultKind::Chaos(chaos[0].1),
                FaultKind::Chaos(chaos[1].1),
                FaultKind::Chaos(chaos[2].1)
            ]
        );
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
