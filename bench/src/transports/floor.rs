//! `floor` and `floor-block`: the least that waking `n` processes and collecting `n` answers
//! costs on this machine. No data and no control law.
//!
//! All parties map one small file with `MAP_SHARED`. Each tick the plant bumps the tick word
//! `seq` and, if any agent sleeps on it, issues one `FUTEX_WAKE` for all of them. Each agent
//! answers with one atomic increment of `done`, a counter that only grows: the plant's target
//! for the tick with `seq = s` is `n * s`, so a late increment can never be mistaken for the
//! next tick's. The agent whose increment reaches the target wakes the plant if it sleeps.
//!
//! Waiting (agents and plant) first polls the word, yielding the core between polls, then
//! announces itself as a sleeper, re-checks the word and blocks in `FUTEX_WAIT` with a timeout
//! as a safety net (a timeout is known only from the call's own result); the plant's wait for
//! the answers ends at the tick's deadline, in the polling phase too. How long it polls
//! is the variant ([`PollRule`]): `floor-poll` for `--poll-us` (50 us by default),
//! `floor-poll-per-agent` for 10 us per agent, `floor-poll-runtime` for the runtime's own
//! policy ([`wire::WaitPolicy::for_agents`]: `max(200 us, 10 us x n)`), `floor-packed` for that
//! policy with every process on the plant's CPU, `floor-keep-core` for that policy with a plant
//! that spins instead of yielding once every agent of its CPU has answered (as the runtime's
//! plant does, [`wire::Waiter::wait_new_keeping_core`]). `floor` on the command line runs all
//! of them ([`VARIANTS`]) and reports the best as the floor (see [`crate::report::summarize`]).
//! `floor-block` is the same with no polling phase.
use std::path::Path;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use crate::children::Children;
use crate::pin;
use crate::protocol::{self, Command, Link, Run, RunError, Spec, Transport};
use crate::shm::{self, CacheLine, SharedMap, Wake, futex_wait, futex_wake};
use anyhow::Context as _;
use formation::Vector2;
use platform::Signal;
use wire::WaitPolicy;
use wire::affinity::Role;

/// Most agents one mapping has answer slots for.
pub const MAX_AGENTS: usize = 1024;
/// Longest single `FUTEX_WAIT`; after it the waiter re-checks the word and its peers.
const SAFETY_WAIT: Duration = Duration::from_millis(100);

/// One atomic word on its own cache line.
pub type Padded = CacheLine<AtomicU32>;

platform::shared_struct! {
    /// The shared mapping. All-zero is the initial state.
    pub struct FloorShm {
        /// Tick word: the plant bumps it once per tick; agents wait on it.
        seq: Padded,
        /// Agents that announced they are about to block on `seq`.
        agent_sleepers: Padded,
        /// Answers, all ticks together; only grows.
        done: Padded,
        /// 1 while the plant blocks (or is about to) on `done`.
        plant_sleeping: Padded,
        /// Set to make agents exit.
        quit: Padded,
        /// Agents that have mapped the file and are waiting for ticks.
        attached: Padded,
        /// 1 in realtime mode: every answer wakes a sleeping plant.
        realtime: Padded,
        /// `answered[i]`: the `seq` agent `i` last answered.
        answered: [Padded; MAX_AGENTS],
    }
}

/// How long a floor waiter polls before it blocks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PollRule {
    /// `--poll-us` (the bench's `Spec::poll_us`).
    Fixed,
    /// 10 us per agent ([`wire::WaitPolicy::POLL_PER_AGENT`]).
    PerAgent,
    /// The runtime's own policy, [`wire::WaitPolicy::for_agents`].
    Runtime,
}

impl PollRule {
    /// The poll phase of a run of `spec`.
    pub fn poll(self, spec: &Spec) -> Duration {
        let n = u32::try_from(spec.n).unwrap_or(u32::MAX);
        match self {
            PollRule::Fixed => Duration::from_micros(spec.poll_us),
            PollRule::PerAgent => WaitPolicy::POLL_PER_AGENT.saturating_mul(n),
            PollRule::Runtime => WaitPolicy::for_agents(spec.n).poll,
        }
    }
}

/// The variants `floor` stands for on the command line, in report order.
pub const VARIANTS: [&str; 5] = [
    "floor-poll",
    "floor-poll-per-agent",
    "floor-poll-runtime",
    "floor-packed",
    "floor-keep-core",
];

/// The `floor` variants (poll as [`PollRule`] says, then block) or `floor-block` (`None`:
/// block at once). `packed`: the plant and every agent on the plant's CPU (`floor-packed`,
/// with the runtime's poll rule), as the runtime packs a realtime run: waking a process on
/// the other CPU of these virtual machines costs more than sharing one. `keep_core`: the plant
/// polls without yielding once every agent on its CPU has answered (`floor-keep-core`).
#[derive(Debug, Clone, Copy)]
pub struct Floor {
    pub poll: Option<PollRule>,
    pub packed: bool,
    pub keep_core: bool,
}

impl Transport for Floor {
    fn name(&self) -> &'static str {
        match (self.poll, self.packed) {
            _ if self.keep_core => VARIANTS[4],
            (_, true) => VARIANTS[3],
            (None, false) => "floor-block",
            (Some(PollRule::Fixed), false) => VARIANTS[0],
            (Some(PollRule::PerAgent), false) => VARIANTS[1],
            (Some(PollRule::Runtime), false) => VARIANTS[2],
        }
    }

    fn carries_law(&self) -> bool {
        false
    }

    fn unavailable(&self, spec: &Spec) -> Option<String> {
        (spec.n > MAX_AGENTS).then(|| format!("at most {MAX_AGENTS} agents"))
    }

    fn run(&self, spec: &Spec) -> Result<Run, RunError> {
        let name = self.name();
        let poll = self.poll.map_or(Duration::ZERO, |rule| rule.poll(spec));
        let _pin = pin::ThreadPin::new(pin::cpu(spec, Role::Plant))
            .map_err(|e| RunError::failed(name, e))?;
        let map = SharedMap::<FloorShm>::create(shm::unique_path("floor"))
            .map_err(|e| RunError::failed(name, e))?;
        let realtime = matches!(spec.mode, protocol::Mode::Realtime { .. });
        map.realtime.store(u32::from(realtime), Ordering::SeqCst);
        let mut kids = Children::new();
        // Started as the runtime starts its agents: without glibc's rseq area, which the kernel
        // updates after every switch (`wire::env::tunables_without_rseq`).
        if let Some(tunables) = wire::env::child_tunables() {
            kids.set_env(wire::env::GLIBC_TUNABLES_VAR, tunables);
        }
        let parent = std::process::id().to_string();
        let poll_us = u64::try_from(poll.as_micros()).unwrap_or(u64::MAX);
        for i in 0..spec.n {
            kids.spawn_on(
                &spec.agent_exe,
                [
                    "agent-floor".to_string(),
                    "--shm".into(),
                    map.path().display().to_string(),
                    "--id".into(),
                    i.to_string(),
                    "--n".into(),
                    spec.n.to_string(),
                    "--poll-us".into(),
                    poll_us.to_string(),
                    "--parent".into(),
                    parent.clone(),
                ],
                pin::cpu(
                    spec,
                    if self.packed {
                        Role::Plant
                    } else {
                        Role::agent(i, spec.n)
                    },
                ),
            )
            .map_err(|e| RunError::failed(name, e))?;
        }
        let deadline = Instant::now() + Duration::from_secs(10) + spec.tick_timeout;
        while map.attached.load(Ordering::SeqCst) < spec.n as u32 {
            if kids.any_exited() {
                return Err(RunError::failed(
                    name,
                    anyhow::anyhow!("an agent process exited during start-up"),
                ));
            }
            if Instant::now() > deadline {
                return Err(RunError::failed(
                    name,
                    anyhow::anyhow!("agents did not attach within {:?}", deadline.elapsed()),
                ));
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        // The agents that share the plant's CPU (all when the plant is not pinned).
        let plant_cpu = pin::cpu(spec, Role::Plant);
        let beside = (self.keep_core && plant_cpu.is_some()).then(|| {
            (0..spec.n)
                .filter(|&i| {
                    self.packed
                        || pin::cpu(spec, Role::agent(i, spec.n))
                            .is_none_or(|c| Some(c) == plant_cpu)
                })
                .collect()
        });
        let link = FloorLink {
            map,
            beside,
            kids: Some(kids),
            n: spec.n as u32,
            poll,
            realtime,
            s: 0,
            answers: 0,
            name,
        };
        protocol::drive(name, Box::new(link), spec, false)
    }
}

struct FloorLink {
    map: SharedMap<FloorShm>,
    /// `floor-keep-core`: the agents on the plant's CPU.
    beside: Option<Vec<usize>>,
    kids: Option<Children>,
    n: u32,
    poll: Duration,
    realtime: bool,
    /// `seq` of the current tick.
    s: u32,
    answers: u64,
    name: &'static str,
}

impl FloorLink {
    /// Answers to the current tick so far.
    fn answered(&self) -> u32 {
        if self.realtime {
            let n = self.n as usize;
            self.map.answered[..n]
                .iter()
                .filter(|a| a.load(Ordering::Acquire) == self.s)
                .count() as u32
        } else {
            let base = self.n.wrapping_mul(self.s.wrapping_sub(1));
            self.map
                .done
                .load(Ordering::Acquire)
                .wrapping_sub(base)
                .min(self.n)
        }
    }

    /// Whether the plant keeps its CPU between looks: `floor-keep-core`, once every agent on
    /// its CPU has answered the current tick.
    fn keeps_core(&self) -> bool {
        self.beside.as_ref().is_some_and(|beside| {
            beside
                .iter()
                .all(|&i| self.map.answered[i].load(Ordering::Acquire) == self.s)
        })
    }
}

impl Link for FloorLink {
    fn publish(&mut self, _k: u64, _t: f64, _p: &[Vector2<f64>]) -> Result<(), RunError> {
        self.s = self.map.seq.fetch_add(1, Ordering::SeqCst).wrapping_add(1);
        if self.map.agent_sleepers.load(Ordering::SeqCst) > 0 {
            futex_wake(&self.map.seq, i32::MAX);
        }
        Ok(())
    }

    fn collect(
        &mut self,
        _k: u64,
        _commands: &mut [Command],
        deadline: Instant,
    ) -> Result<usize, RunError> {
        let m = &*self.map;
        let target = self.n.wrapping_mul(self.s);
        let complete = |link: &Self| {
            if link.realtime {
                link.answered() == link.n
            } else {
                m.done.load(Ordering::Acquire) == target
            }
        };
        // The poll ends at the deadline too: an answer that comes after it is late, as it is
        // for the runtime's plant (after a stalled tick the next one is due at once).
        let poll_until = (Instant::now() + self.poll).min(deadline);
        let mut complete_now = complete(self);
        while !complete_now && Instant::now() < poll_until {
            if self.keeps_core() {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
            complete_now = complete(self);
        }
        while !complete_now {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            m.plant_sleeping.store(1, Ordering::SeqCst);
            let d = m.done.load(Ordering::SeqCst);
            complete_now = complete(self);
            if !complete_now {
                futex_wait(&m.done, d, (deadline - now).min(SAFETY_WAIT));
                complete_now = complete(self);
            }
            m.plant_sleeping.store(0, Ordering::SeqCst);
        }
        let got = self.answered();
        self.answers += u64::from(got);
        Ok(got as usize)
    }

    fn pids(&self) -> Vec<u32> {
        self.kids.as_ref().map(Children::pids).unwrap_or_default()
    }

    fn answers(&self) -> u64 {
        self.answers
    }

    fn finish(mut self: Box<Self>) -> Result<(), RunError> {
        self.map.quit.store(1, Ordering::SeqCst);
        self.map.seq.fetch_add(1, Ordering::SeqCst);
        futex_wake(&self.map.seq, i32::MAX);
        match self.kids.take() {
            Some(kids) => kids
                .wait_all(Duration::from_secs(5))
                .map_err(|e| RunError::failed(self.name, e)),
            None => Ok(()),
        }
    }
}

/// Options of one floor agent process (the hidden `agent-floor` subcommand).
#[derive(Debug, Clone)]
pub struct AgentArgs<'a> {
    pub shm: &'a Path,
    pub id: usize,
    pub n: usize,
    pub poll_us: u64,
    pub parent: u32,
}

/// The agent's loop: wait for the tick word to move, answer, until told to quit.
pub fn agent(args: &AgentArgs<'_>) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.id < args.n && args.n <= MAX_AGENTS,
        "agent id {} out of range for n = {}",
        args.id,
        args.n
    );
    platform::process::set_death_signal(args.parent, Signal::Kill).context("the plant is gone")?;
    let m = SharedMap::<FloorShm>::open(args.shm)?;
    let n = args.n as u32;
    let poll = Duration::from_micros(args.poll_us);
    let mut seen = m.seq.load(Ordering::SeqCst);
    m.attached.fetch_add(1, Ordering::SeqCst);
    let slot = &m.answered[args.id];
    loop {
        let v = wait_for_change(&m.seq, seen, poll, &m.agent_sleepers, args.parent)?;
        if m.quit.load(Ordering::SeqCst) != 0 {
            return Ok(());
        }
        seen = v;
        slot.store(v, Ordering::Release);
        let prev = m.done.fetch_add(1, Ordering::SeqCst);
        let last = prev.wrapping_add(1) == n.wrapping_mul(v);
        if (last || m.realtime.load(Ordering::Relaxed) != 0)
            && m.plant_sleeping.load(Ordering::SeqCst) != 0
        {
            futex_wake(&m.done, 1);
        }
    }
}

/// Waits until `word != seen` and returns the new value: polls for `poll` (yielding), then
/// blocks, counted in `sleepers` so that the waker can skip the syscall when nobody sleeps.
fn wait_for_change(
    word: &AtomicU32,
    seen: u32,
    poll: Duration,
    sleepers: &AtomicU32,
    parent: u32,
) -> anyhow::Result<u32> {
    let v = word.load(Ordering::Acquire);
    if v != seen {
        return Ok(v);
    }
    if !poll.is_zero() {
        let until = Instant::now() + poll;
        loop {
            std::thread::yield_now();
            let v = word.load(Ordering::Acquire);
            if v != seen {
                return Ok(v);
            }
            if Instant::now() >= until {
                break;
            }
        }
    }
    loop {
        sleepers.fetch_add(1, Ordering::SeqCst);
        let v = word.load(Ordering::SeqCst);
        if v != seen {
            sleepers.fetch_sub(1, Ordering::SeqCst);
            return Ok(v);
        }
        let woke = futex_wait(word, seen, SAFETY_WAIT);
        sleepers.fetch_sub(1, Ordering::SeqCst);
        let v = word.load(Ordering::Acquire);
        if v != seen {
            return Ok(v);
        }
        if woke == Wake::TimedOut && std::os::unix::process::parent_id() != parent {
            anyhow::bail!("the plant is gone");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A link of `n` agents that never answer (none is started), polling `poll`.
    fn silent_link(n: u32, poll: Duration) -> FloorLink {
        let map = SharedMap::<FloorShm>::create(shm::unique_path("floor-test"))
            .expect("a floor mapping in /dev/shm");
        map.realtime.store(1, Ordering::SeqCst);
        FloorLink {
            map,
            beside: None,
            kids: None,
            n,
            poll,
            realtime: true,
            s: 0,
            answers: 0,
            name: "floor-test",
        }
    }

    #[test]
    fn collecting_ends_at_the_deadline_even_while_polling() {
        // Polling would last a minute; the tick's deadline has passed already (a tick published
        // late, after a stall): the collection ends at once, and what is missing is missing.
        let mut link = silent_link(3, Duration::from_secs(60));
        link.publish(0, 0.0, &[]).expect("publish");
        let started = Instant::now();
        let got = link.collect(0, &mut [], started).expect("collect");
        assert_eq!(got, 0);
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "collect polled past its deadline for {:?}",
            started.elapsed()
        );
    }

    #[test]
    fn answers_in_before_the_deadline_are_counted() {
        let mut link = silent_link(2, Duration::from_secs(60));
        link.publish(0, 0.0, &[]).expect("publish");
        for slot in &link.map.answered[..2] {
            slot.store(link.s, Ordering::Release);
        }
        let got = link
            .collect(0, &mut [], Instant::now() + Duration::from_secs(60))
            .expect("collect");
        assert_eq!(got, 2);
    }
}
