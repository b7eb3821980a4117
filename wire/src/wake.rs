//! The wake-up path: how a process waits for the next message, and how it wakes the waiters.
//!
//! Measured in `BENCHMARKS.md`: a blocked process takes tens of microseconds to wake on these
//! machines, and iceoryx2's event notification costs a syscall per listener. So a doorbell
//! (named in [`crate::names`]) is one futex word in a `MAP_SHARED` file of the run's namespace
//! (`/dev/shm/fm_<namespace>_<doorbell>.doorbell`, swept by [`crate::Namespace::cleanup`]),
//! not an iceoryx2 event service; the data itself stays on iceoryx2 (zero-copy samples).
//!
//! - [`Doorbell::ring`] (after every send) bumps the word `seq`, and issues one `FUTEX_WAKE`
//!   for all sleepers only if some waiter announced that it sleeps (a ring with no sleeper is
//!   one atomic increment and one load).
//! - [`Waiter::wait`] checks the data once, then polls the word cooperatively (a load, then
//!   `sched_yield`) for [`WaitPolicy::poll`] and checks the data again only when the word moved;
//!   then it blocks in `FUTEX_WAIT` in slices of at most [`WaitPolicy::block`], checking the data
//!   after each slice.
//!
//! No wake-up is lost: a waiter reads `seq` before each check of the data, so a ring after
//! the check changes the word it compares with. Before it blocks it announces itself in
//! `sleepers`, re-reads `seq` (both sequentially consistent; the ringer bumps `seq` before it
//! reads `sleepers`) and blocks only while `seq` still holds the value read before its last
//! check: either the ringer sees the sleeper and wakes it, or the sleeper sees the new `seq`.
//!
//! A waiter that is killed (SIGKILL) or stopped (SIGSTOP) while it blocks never takes itself off
//! `sleepers`, and every later ring would make a `FUTEX_WAKE` for no one. So the count has an
//! epoch: a ring whose wake-up woke no one while the count said some sleep starts a new epoch
//! with nobody in it, and a waiter takes itself off only the count of the epoch it joined.
//! Forgetting a live waiter that is about to block (counted, not yet queued in the kernel) does
//! not lose its wake-up: the ringer that starts an epoch then bumps `seq` again and wakes all,
//! so such a waiter is either queued by then (woken) or finds `seq` moved (it does not block);
//! it counts itself in the new epoch on its next round. The next rings find nobody: no syscall.
//!
//! A timed-out slice is known from the futex call's own result, and the data is checked after
//! it anyway; [`Wait::TimedOut`] is returned only after a last check past the deadline.
//! SIGINT/SIGTERM interrupt a blocked wait (`EINTR`, see [`crate::signals`]) and end it.
//!
//! [`Waiter::wait_new`] is the same wait for a check that drains everything: it skips the first
//! check when nothing rang since its last one. With a [`WaitPolicy::paced`] policy (an agent in
//! realtime mode under SCHED_FIFO, whose states come one tick period apart) it also sleeps on the word until
//! [`WaitPolicy::lead`] before the next message is due and polls from there, instead of
//! polling right after its answer and then sleeping through the next state's arrival.
//!
//! [`Doorbell::ring_as`] also sets the ringer's bit in the page, so that a waiter with many
//! ringers (the plant, of the agents) reads only what the ones that rang wrote
//! ([`Waiter::take_ringers`]) instead of looking at every one of them after each ring.
//!
//! [`Waiter::wait_for_rings`] is a wait that needs a known number of rings before its check
//! can succeed (a realtime plant under SCHED_FIFO, of the agents still to answer a tick): it blocks at once,
//! and it opens the `gate` at the value of `seq` that the last of those rings makes. A ring
//! of [`Doorbell::ring_as`] (but that of [`ROSTER_RINGER`]) before the gate wakes nobody: on
//! the plant's CPU, n agents then answer one after another, instead of each answer waking the
//! plant for a look. Every other ring counts toward the gate too, so a gate is only ever
//! reached early (a look too many, never a wake-up lost): the waiter sets it from `seq` as
//! read before its last check, plus the rings it still needs, before it counts itself a
//! sleeper; a ringer that sees it counted sees that gate.
//!
//! Under SCHED_FIFO (`--sched fifo`) a yield gives the core only to realtime threads, so a
//! realtime waiter polls briefly or not at all before it blocks ([`WaitPolicy::under_fifo`]).
//!
//! [`Waiter::wait_new_keeping_core`] polls without yielding while its check says so (a lockstep
//! plant, once every agent still to answer runs on another CPU).
//!
//! The plant and agents use only [`Waiter::wait`] / [`Waiter::wait_new`] /
//! [`Waiter::wait_new_keeping_core`] / [`Waiter::wait_for_rings`], [`Waiter::take_ringers`],
//! [`Doorbell::ring`] and [`Doorbell::ring_as`].

use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use platform::shm::{CacheLine, SharedMap};
use thiserror::Error;

use crate::clock;
use crate::error::ReceiveError;
use crate::futex::{self, MapError, Woke};
use crate::names::{SHM_DIR, doorbell_file_name};
use crate::namespace::Namespace;
use crate::signals;

/// Ringer words on `seq`'s cache line (after `seq` and `gate`).
const RINGERS_HEAD: usize = 14;
/// Ringer words after the line of `sleepers`, to the end of the page.
const RINGERS_TAIL: usize = (futex::PAGE - 128) / 4;
/// The "who rang" bits of [`Doorbell::ring_as`]: ringer `i` sets bit `i % 32` of ringer word
/// `i / 32`.
const RINGER_WORDS: usize = RINGERS_HEAD + RINGERS_TAIL;

platform::shared_struct! {
    /// The words of one doorbell: one page of its file.
    struct BellWords {
        /// Bumped once per ring: the futex word waiters block on.
        seq: AtomicU32,
        /// While a [`Waiter::wait_for_rings`] sleeps: the value of `seq` from which on the rings
        /// of [`Doorbell::ring_as`] wake it; [`GATE_OPEN`] (every ring wakes) otherwise. On
        /// `seq`'s line: a ringer reads it with the line it has just written.
        gate: AtomicU32,
        /// The first ringer words, on `seq`'s cache line (a ringer's two atomic operations
        /// then take one line transfer).
        ringers_head: [AtomicU32; RINGERS_HEAD],
        /// The waiters blocked (or about to block) on `seq`, with the count's epoch (see
        /// `sleeper_word`), on a line of its own.
        sleepers: CacheLine<AtomicU64>,
        /// The other ringer words.
        ringers_tail: [AtomicU32; RINGERS_TAIL],
    }
}

const _: () = assert!(size_of::<BellWords>() == futex::PAGE);

/// The `gate` of a doorbell whose every ring wakes its sleepers.
const GATE_OPEN: u32 = 0;

/// The `gate` that lets a ring that makes `seq` equal `at`, and every later one, wake the
/// sleepers. `at` may wrap to [`GATE_OPEN`]; the gate is then one ring early, which wakes the
/// waiter for one more look, never later than it needs.
fn gate_at(at: u32) -> u32 {
    if at == GATE_OPEN {
        at.wrapping_sub(1)
    } else {
        at
    }
}

/// Whether a ring that made `seq` equal `seq` passes `gate` (wraps like `seq`).
fn passes(seq: u32, gate: u32) -> bool {
    gate == GATE_OPEN || seq.wrapping_sub(gate) as i32 >= 0
}

/// The `sleepers` word: how many waiters are counted as blocked on `seq` (low 32 bits) and the
/// epoch of that count (high 32 bits); see the module's documentation.
mod sleeper_word {
    /// Waiters counted in the word's epoch.
    pub fn count(word: u64) -> u32 {
        word as u32
    }

    fn epoch(word: u64) -> u32 {
        (word >> 32) as u32
    }

    /// A new epoch, with nobody counted in it.
    pub fn next_epoch(word: u64) -> u64 {
        u64::from(epoch(word).wrapping_add(1)) << 32
    }

    /// The word once a waiter that joined it when it was `joined` (the value its increment
    /// returned) leaves; `None` if a new epoch has forgotten that waiter already.
    pub fn leave(now: u64, joined: u64) -> Option<u64> {
        (epoch(now) == epoch(joined) && count(now) > 0).then(|| now - 1)
    }
}

/// Most ringers [`Doorbell::ring_as`] tells apart; others ring as [`Doorbell::ring`] does.
pub const MAX_RINGERS: usize = RINGER_WORDS * 32;

/// The ringer the supervisor rings as when it publishes a roster. No agent has its number (a
/// run has at most 1024), so a waiter tells a roster's ring from the agents' with one load
/// ([`Waiter::take_rang`]) instead of asking the roster's subscriber at every ring.
pub const ROSTER_RINGER: usize = MAX_RINGERS - 1;

/// How long to poll before blocking, and the longest single block.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WaitPolicy {
    /// Cooperative polling (check, `yield_now`) before blocking.
    pub poll: Duration,
    /// Longest single blocking wait; the stop flag and the deadline are checked between them.
    pub block: Duration,
    /// For messages that come on a schedule (realtime ticks, see [`WaitPolicy::paced`]),
    /// [`Waiter::wait_new`] sleeps first when the next one is due more than twice this later,
    /// and wakes this long before it is due, then polls. Zero (the default): never sleeps
    /// first.
    pub lead: Duration,
}

impl Default for WaitPolicy {
    fn default() -> Self {
        Self {
            poll: Duration::from_micros(200),
            block: Duration::from_millis(10),
            lead: Duration::ZERO,
        }
    }
}

impl WaitPolicy {
    /// Polling time of [`WaitPolicy::for_agents`]: at least this long...
    pub const MIN_POLL: Duration = Duration::from_micros(200);
    /// ...and this long per agent.
    pub const POLL_PER_AGENT: Duration = Duration::from_micros(10);

    /// The default policy of a run of `n` agents: poll `max(200 us, n * 10 us)`.
    ///
    /// In lockstep a process waits about one cycle between its messages, and the cycle grows
    /// with `n` (100-300 us at n = 64 on 2 cores); a waiter that stops polling before the next
    /// message blocks, and a blocked process takes tens of microseconds to wake (and waking
    /// many costs the ringer as much). Measured: at n = 128, 200 us of polling gave a cycle p50
    /// of 540-600 us, 640 us gave 340-360 us; below n = 32 the two did not differ.
    pub fn for_agents(n: usize) -> Self {
        let per_agent = Self::POLL_PER_AGENT.saturating_mul(u32::try_from(n).unwrap_or(u32::MAX));
        Self {
            poll: per_agent.max(Self::MIN_POLL),
            ..Self::default()
        }
    }

    /// How long before a scheduled message a [`WaitPolicy::paced`] waiter wakes.
    pub const PACED_LEAD: Duration = Duration::from_micros(150);

    /// This policy for messages that come on a schedule, one period after the last (an agent
    /// in realtime mode under SCHED_FIFO; an ordinary one blocks instead, since n of them
    /// waking before the state took the CPUs from the plant when its tick was due): between them the waiter sleeps, and it wakes
    /// [`WaitPolicy::PACED_LEAD`] before the next is due (the shortest of the last 8 periods
    /// after the last message), instead of polling right after its answer and then sleeping
    /// through the next message's arrival (a blocked process takes 50-100 us to wake here).
    /// The lead covers the lateness of a timed wake-up here (42 us p50, 69-90 us p90 with 1 ns
    /// timer slack); the publisher must wake before it (the plant: 300 us before its tick).
    pub fn paced(self) -> Self {
        Self {
            lead: Self::PACED_LEAD,
            ..self
        }
    }

    /// Longest poll of a [`WaitPolicy::under_fifo`] waiter whose peers run under SCHED_FIFO too.
    pub const FIFO_POLL: Duration = Duration::from_micros(50);
    /// How long before a scheduled message a paced waiter under SCHED_FIFO wakes: a realtime
    /// thread's timed wake-up is not queued behind ordinary processes, so it needs less lead
    /// (it must stay below [`crate::Schedule::SPIN_FIFO`], when the publisher wakes).
    pub const FIFO_PACED_LEAD: Duration = Duration::from_micros(50);

    /// This policy for a waiter that runs under SCHED_FIFO (`peers_fifo`: so do the processes
    /// whose messages it waits for and that share its CPUs).
    ///
    /// Under SCHED_FIFO `sched_yield` gives the core only to realtime threads of the same
    /// priority: polling starves every ordinary process on that CPU, the peers too when they
    /// are ordinary ones. So such a waiter polls at most [`WaitPolicy::FIFO_POLL`] when its
    /// peers are realtime as well (they take turns as they would under SCHED_OTHER), not at
    /// all when they are not (it blocks at once, and a realtime thread's wake-up is not queued
    /// behind them), and a paced one wakes [`WaitPolicy::FIFO_PACED_LEAD`] before its message.
    /// A wait whose message does not come soon thus ends in a block (realtime mode: between
    /// ticks the CPUs are free for ordinary processes); in lockstep the next message always
    /// comes within the poll, so a realtime run keeps its CPUs and ordinary processes get what
    /// the kernel's realtime throttling leaves them (`sched_rt_runtime_us`, 5 % by default).
    /// An explicit poll (`--poll-us`) is capped alike.
    pub fn under_fifo(self, peers_fifo: bool) -> Self {
        let poll = if peers_fifo {
            self.poll.min(Self::FIFO_POLL)
        } else {
            Duration::ZERO
        };
        let lead = if self.lead.is_zero() {
            Duration::ZERO
        } else {
            Self::FIFO_PACED_LEAD
        };
        Self { poll, lead, ..self }
    }

    /// Blocking slices of a waiter for messages `period` apart last at least this many periods.
    pub const SLICE_PERIODS: u32 = 10;

    /// This policy for messages that come every `period` (realtime ticks): its blocking slices
    /// last at least [`WaitPolicy::SLICE_PERIODS`] periods. A slice of about a period ends about
    /// when the next message is due: at 100 Hz, where the default slice is the period, every
    /// agent that had answered sooner than the next state came late woke at once at its
    /// slice's end, and the plant, due on the same CPU, waited for all of them (a tick 1.4-2.4
    /// ms late at n = 64, a few times in 300 ticks).
    pub fn for_period(self, period: Duration) -> Self {
        Self {
            block: self.block.max(period.saturating_mul(Self::SLICE_PERIODS)),
            ..self
        }
    }

    /// The default policy with `poll_us` microseconds of polling.
    pub fn with_poll_us(poll_us: u64) -> Self {
        Self {
            poll: Duration::from_micros(poll_us),
            ..Self::default()
        }
    }
}

/// How a wait ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wait<T> {
    /// The check produced a value.
    Ready(T),
    /// The deadline passed and a last check found nothing.
    TimedOut,
    /// SIGINT or SIGTERM arrived (see [`crate::signals`]).
    Stopped,
}

/// A wait failed.
#[derive(Debug, Error)]
pub enum WaitError {
    #[error(transparent)]
    Receive(#[from] ReceiveError),
}

/// A doorbell could not be rung.
#[derive(Debug, Error)]
#[error("cannot notify the waiters: {0}")]
pub struct RingError(pub String);

/// A doorbell could not be opened.
#[derive(Debug, Error)]
#[error("cannot open the doorbell of {service}: {source}")]
pub struct DoorbellError {
    pub service: String,
    pub source: MapError,
}

/// The file of doorbell `service` in `namespace`.
pub fn doorbell_path(namespace: &Namespace, service: &str) -> PathBuf {
    Path::new(SHM_DIR).join(doorbell_file_name(&namespace.prefix(), service))
}

/// The shared words of one doorbell.
#[derive(Debug)]
struct Bell {
    page: SharedMap<BellWords>,
}

impl Bell {
    fn open(namespace: &Namespace, service: &str) -> Result<Self, DoorbellError> {
        let page =
            SharedMap::open_or_create(&doorbell_path(namespace, service)).map_err(|source| {
                DoorbellError {
                    service: service.to_string(),
                    source,
                }
            })?;
        Ok(Self { page })
    }

    /// Bumped once per ring.
    fn seq(&self) -> &AtomicU32 {
        &self.page.seq
    }

    /// From which `seq` on a counted ring wakes the sleepers.
    fn gate(&self) -> &AtomicU32 {
        &self.page.gate
    }

    /// Waiters that are blocked (or about to block) on `seq`, and the count's epoch.
    fn sleepers(&self) -> &AtomicU64 {
        &self.page.sleepers
    }

    /// Word `w` (`< RINGER_WORDS`) of the ringer bits.
    fn ringers(&self, w: usize) -> &AtomicU32 {
        match w.checked_sub(RINGERS_HEAD) {
            None => &self.page.ringers_head[w],
            Some(t) => &self.page.ringers_tail[t],
        }
    }
}

/// The waiting side: a doorbell plus the poll-then-block policy.
#[derive(Debug)]
pub struct Waiter {
    bell: Bell,
    policy: WaitPolicy,
    /// Blocking slices that ended by their timeout (not by a ring or a signal).
    timed_out: AtomicU64,
    /// `seq` as read before the last check of a [`Waiter::wait_new`]; [`NEVER`] before the first.
    drained: AtomicU64,
    /// When `wait_new` last found data ([`clock::monotonic_ns`]; [`NEVER`]: not yet).
    last_ready_ns: AtomicU64,
    /// The last [`RECENT`] intervals between data found by `wait_new`, ns ([`NEVER`]: not yet).
    intervals: [AtomicU64; RECENT],
    next_interval: AtomicUsize,
}

/// Intervals remembered to anticipate the next message ([`WaitPolicy::lead`]).
const RECENT: usize = 8;

/// No value of `seq` (a u32) equals it.
const NEVER: u64 = u64::MAX;

impl Waiter {
    /// Opens doorbell `service` in `namespace`.
    ///
    /// With a non-zero [`WaitPolicy::lead`] this also sets the calling thread's timer slack to
    /// 1 ns: with Linux's default of 50 us a timed sleep here ends 100 us late at the median
    /// (measured: 97 us p50, 151 us p90 for a 1 ms futex wait; 42 us and 69-90 us with 1 ns).
    pub fn open(
        namespace: &Namespace,
        service: &str,
        policy: WaitPolicy,
    ) -> Result<Self, DoorbellError> {
        if !policy.lead.is_zero() {
            futex::precise_timers();
        }
        Ok(Self {
            bell: Bell::open(namespace, service)?,
            policy,
            timed_out: AtomicU64::new(0),
            drained: AtomicU64::new(NEVER),
            last_ready_ns: AtomicU64::new(NEVER),
            intervals: std::array::from_fn(|_| AtomicU64::new(NEVER)),
            next_interval: AtomicUsize::new(0),
        })
    }

    pub fn policy(&self) -> WaitPolicy {
        self.policy
    }

    /// Takes the "who rang" bits of ringers `0..n` (see [`Doorbell::ring_as`]) and calls
    /// `rang(i)` for each ringer `i` that rang since they were last taken; returns how many.
    /// A hint, not a count: a ringer that rang twice is reported once, and a ring of
    /// [`Doorbell::ring`] sets no bit.
    pub fn take_ringers(&self, n: usize, mut rang: impl FnMut(usize)) -> usize {
        let mut found = 0;
        for w in 0..n.min(MAX_RINGERS).div_ceil(32) {
            let word = self.bell.ringers(w);
            if word.load(Ordering::Relaxed) == 0 {
                continue;
            }
            let mut bits = word.swap(0, Ordering::AcqRel);
            while bits != 0 {
                let i = 32 * w + bits.trailing_zeros() as usize;
                bits &= bits - 1;
                // Bits past `n` (a ringer that is no agent) are cleared, not reported.
                if i < n {
                    rang(i);
                    found += 1;
                }
            }
        }
        found
    }

    /// Takes ringer `i`'s bit alone (see [`Doorbell::ring_as`]): true if `i` rang since it was
    /// last taken. [`Waiter::take_ringers`] of `n` ringers never takes the bit of a ringer
    /// numbered `n` or more in a word past those of the first `n`, as [`ROSTER_RINGER`]'s is.
    pub fn take_rang(&self, i: usize) -> bool {
        if i >= MAX_RINGERS {
            return false;
        }
        let word = self.bell.ringers(i / 32);
        let bit = 1 << (i % 32);
        word.load(Ordering::Relaxed) & bit != 0 && word.fetch_and(!bit, Ordering::AcqRel) & bit != 0
    }

    /// How many blocking slices of this waiter ended by their timeout so far (the safety net:
    /// a wait that a ring ended does not count).
    pub fn timed_out_slices(&self) -> u64 {
        self.timed_out.load(Ordering::Relaxed)
    }

    /// Calls `check` until it returns `Some`, `deadline` passes (`None`: no deadline) or a stop
    /// is requested. `check` must be cheap and non-blocking (e.g. drain a subscriber). It runs
    /// at the start, whenever the doorbell was rung since its last run, and after every blocking
    /// slice.
    pub fn wait<T>(
        &self,
        deadline: Option<Instant>,
        mut check: impl FnMut() -> Result<Option<T>, ReceiveError>,
    ) -> Result<Wait<T>, WaitError> {
        self.wait_impl(deadline, false, self.policy.poll, None, |_| check())
    }

    /// [`Waiter::wait`] for a `check` that takes everything available each time it runs (drains
    /// its subscribers): the first check is skipped when the doorbell has not been rung since
    /// the last check of a `wait_new` of this waiter, because then nothing new can be there.
    ///
    /// This saves one empty receive per wait where a process waits for the answer to what it
    /// has just sent (an agent after its command, the plant after the state). Checks of
    /// [`Waiter::wait`] do not count, so the two can be mixed on one waiter.
    pub fn wait_new<T>(
        &self,
        deadline: Option<Instant>,
        mut check: impl FnMut() -> Result<Option<T>, ReceiveError>,
    ) -> Result<Wait<T>, WaitError> {
        self.wait_impl(deadline, true, self.policy.poll, None, |_| check())
    }

    /// [`Waiter::wait_new`] that, while it polls, keeps the core between its looks (spins)
    /// instead of yielding it whenever `keep_core` is true; `check` sets it.
    ///
    /// A lockstep plant polls among the agents of its CPU, so a yield gives the core to each of
    /// them in turn: about a whole cycle before its next look. Once every agent still to answer
    /// runs on another CPU, those of its own CPU have nothing to do, and a plant that yields
    /// then sees the last answer a round late (at n = 64, one tick in six or seven took two
    /// rounds, about 200 us against 105).
    pub fn wait_new_keeping_core<T>(
        &self,
        deadline: Option<Instant>,
        keep_core: &Cell<bool>,
        mut check: impl FnMut() -> Result<Option<T>, ReceiveError>,
    ) -> Result<Wait<T>, WaitError> {
        self.wait_impl(deadline, true, self.policy.poll, Some(keep_core), |_| {
            check()
        })
    }

    /// [`Waiter::wait`] for a `check` that says how many more rings it needs when it finds
    /// nothing yet (`Err(rings)`: a realtime plant under SCHED_FIFO, the agents that still owe it
    /// an answer).
    /// It blocks at once, without polling, and only a ring that can complete the check wakes
    /// it (see the module's documentation), a ring of [`Doorbell::ring`] or of
    /// [`ROSTER_RINGER`], the deadline or a stop. A waiter that takes the CPU from whoever rang
    /// (under SCHED_FIFO) otherwise takes it once per answer.
    ///
    /// Its first check always runs, as [`Waiter::wait`]'s does: skipped, it would set no gate,
    /// and the first ring would wake the waiter only to set one.
    pub fn wait_for_rings<T>(
        &self,
        deadline: Option<Instant>,
        mut check: impl FnMut() -> Result<Result<T, u32>, ReceiveError>,
    ) -> Result<Wait<T>, WaitError> {
        let gate = self.bell.gate();
        let outcome = self.wait_impl(deadline, false, Duration::ZERO, None, |seen| {
            Ok(match check()? {
                Ok(v) => Some(v),
                Err(rings) => {
                    gate.store(gate_at(seen.wrapping_add(rings)), Ordering::SeqCst);
                    None
                }
            })
        });
        gate.store(GATE_OPEN, Ordering::SeqCst);
        outcome
    }

    /// The wait of them all: polls for `poll` (then blocks), and calls `check` with the value
    /// of `seq` read before it.
    fn wait_impl<T>(
        &self,
        deadline: Option<Instant>,
        exhaustive: bool,
        mut poll: Duration,
        keep_core: Option<&Cell<bool>>,
        mut check: impl FnMut(u32) -> Result<Option<T>, ReceiveError>,
    ) -> Result<Wait<T>, WaitError> {
        let seq = self.bell.seq();
        // `seen` is always read before the check it stands for; with `exhaustive`, the last
        // such value is kept in `drained` across waits.
        let mut seen = seq.load(Ordering::Acquire);
        let mut run_check = |seen: u32| {
            if exhaustive {
                self.drained.store(u64::from(seen), Ordering::Relaxed);
            }
            check(seen)
        };
        let nothing_new = exhaustive && self.drained.load(Ordering::Relaxed) == u64::from(seen);
        if !nothing_new && let Some(v) = run_check(seen)? {
            return Ok(self.record(exhaustive, Wait::Ready(v)));
        }
        // Anticipate: the next message is not due for a while (see `WaitPolicy::lead`).
        if let Some(until) = self.wake_up_at(exhaustive) {
            let until = deadline.map_or(until, |d| until.min(d));
            if let Some(end) = self.sleep(&mut seen, Some(until), true, &mut run_check)? {
                return Ok(self.record(exhaustive, end));
            }
            poll += self.policy.lead;
        }
        // Poll: a ring moves the word; only then is the data checked again. The clock is
        // first read after the first yield: a process that has just answered gives up the
        // core at once (the others on its CPU wait for that turn). With no poll at all it
        // blocks at once: a yield first would only add a switch to each wait.
        let mut poll_until: Option<Instant> = None;
        let mut turns = 0u32;
        while !poll.is_zero() {
            if signals::stop_requested() {
                return Ok(Wait::Stopped);
            }
            let now = seq.load(Ordering::Acquire);
            if now != seen {
                seen = now;
                if let Some(v) = run_check(seen)? {
                    return Ok(self.record(exhaustive, Wait::Ready(v)));
                }
            }
            if turns > 0 {
                let t = Instant::now();
                if deadline.is_some_and(|d| t >= d) {
                    return Self::last_check(seq, &mut run_check);
                }
                if t >= *poll_until.get_or_insert(t + poll) {
                    break;
                }
            }
            turns = turns.saturating_add(1);
            if keep_core.is_some_and(Cell::get) {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
        // Block, in slices; the data is checked after each.
        match self.sleep(&mut seen, deadline, false, &mut run_check)? {
            Some(end) => Ok(self.record(exhaustive, end)),
            None => Self::last_check(seq, &mut run_check),
        }
    }

    /// Sleeps on the doorbell in slices of at most [`WaitPolicy::block`] until `until` (`None`:
    /// no end), checking the data after each slice (`early`, the sleep of a
    /// [`Waiter::wait_new`] before its message is due: only after a ring). `Some` if a check
    /// found it or a stop came, `None` at `until`.
    fn sleep<T>(
        &self,
        seen: &mut u32,
        until: Option<Instant>,
        early: bool,
        run_check: &mut impl FnMut(u32) -> Result<Option<T>, ReceiveError>,
    ) -> Result<Option<Wait<T>>, WaitError> {
        let seq = self.bell.seq();
        let sleepers = self.bell.sleepers();
        loop {
            if signals::stop_requested() {
                return Ok(Some(Wait::Stopped));
            }
            let mut slice = self.policy.block;
            if let Some(until) = until {
                let t = Instant::now();
                if t >= until {
                    return Ok(None);
                }
                slice = slice.min(until - t);
            }
            let joined = sleepers.fetch_add(1, Ordering::SeqCst);
            let now = seq.load(Ordering::SeqCst);
            if now == *seen {
                // Ends at a ring, a signal or the slice's end; the data is checked in every case
                // but that of an early sleep that nothing rang.
                if futex::wait(seq, *seen, slice) == Woke::TimedOut && !early {
                    self.timed_out.fetch_add(1, Ordering::Relaxed);
                }
            }
            // Off the count, unless a ring has forgotten this waiter already.
            sleepers
                .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |word| {
                    sleeper_word::leave(word, joined)
                })
                .ok();
            let now = seq.load(Ordering::Acquire);
            if early && now == *seen {
                continue;
            }
            *seen = now;
            if let Some(v) = run_check(*seen)? {
                return Ok(Some(Wait::Ready(v)));
            }
        }
    }

    /// When a [`Waiter::wait_new`] should stop sleeping and poll: `lead` before the next
    /// message is due, if that is more than `2 * lead` away; else `None` (poll at once). The
    /// next message is due the shortest of the last [`RECENT`] intervals between data found by
    /// `wait_new` after the last one (the tick period, in realtime mode).
    fn wake_up_at(&self, exhaustive: bool) -> Option<Instant> {
        let lead = self.policy.lead;
        if !exhaustive || lead.is_zero() {
            return None;
        }
        let shortest = self
            .intervals
            .iter()
            .map(|r| r.load(Ordering::Relaxed))
            .min()
            .filter(|&ns| ns != NEVER)?;
        let due_ns = self
            .last_ready_ns
            .load(Ordering::Relaxed)
            .checked_add(shortest)?;
        let now_ns = clock::monotonic_ns();
        let ahead = Duration::from_nanos(due_ns.checked_sub(now_ns)?);
        (ahead > 2 * lead).then(|| Instant::now() + (ahead - lead))
    }

    /// Keeps when a [`Waiter::wait_new`] found data, and the interval since the last time.
    fn record<T>(&self, exhaustive: bool, end: Wait<T>) -> Wait<T> {
        if exhaustive && !self.policy.lead.is_zero() && matches!(end, Wait::Ready(_)) {
            let now_ns = clock::monotonic_ns();
            let last = self.last_ready_ns.swap(now_ns, Ordering::Relaxed);
            if last != NEVER && now_ns > last {
                let i = self.next_interval.fetch_add(1, Ordering::Relaxed) % RECENT;
                self.intervals[i].store(now_ns - last, Ordering::Relaxed);
            }
        }
        end
    }

    /// The deadline passed: one last check, then [`Wait::TimedOut`].
    fn last_check<T>(
        seq: &AtomicU32,
        run_check: &mut impl FnMut(u32) -> Result<Option<T>, ReceiveError>,
    ) -> Result<Wait<T>, WaitError> {
        Ok(match run_check(seq.load(Ordering::Acquire))? {
            Some(v) => Wait::Ready(v),
            None => Wait::TimedOut,
        })
    }

    /// Blocks until `deadline` or a stop request, ignoring notifications (a schedule's sleep).
    /// Sleeps until `spin` before the deadline, then spins on the clock (without giving the
    /// core away) until it is reached. The first call on a thread sets its timer slack to 1 ns
    /// (see [`Waiter::open`]).
    ///
    /// Wake up before the processes that wait for what comes at the deadline: Linux (EEVDF)
    /// lets a process that wakes among many polling ones wait until they have had their share
    /// (measured: a plant woken 100 us before its tick, after 64 agents had started polling,
    /// published it 1-3.3 ms late). Spinning without yielding keeps the core once it is had:
    /// on a loaded machine a yield gives it to a busy process for a whole time slice
    /// (measured with the bench's `timer` at 1 kHz beside two compilers: period jitter p99
    /// 3.3-3.4 ms and 135-204 missed ticks in 2000 yielding, 0.1-0.5 ms and 6-12 spinning).
    ///
    /// [`Wait::Ready`] carries the clock reading that found the deadline reached: the instant
    /// the wait ended. A caller that stamps what it does next with it counts from the wait's
    /// end, not from the end of its own way back, which after a sleep runs from cold caches
    /// (here the first few memory accesses after the spin took 0.2-2 us, varying from tick to
    /// tick, against 50 ns for a clock reading).
    pub fn sleep_until(deadline: Instant, spin: Duration) -> Wait<Instant> {
        thread_local! {
            static PRECISE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
        }
        if !PRECISE.replace(true) {
            futex::precise_timers();
        }
        loop {
            if signals::stop_requested() {
                return Wait::Stopped;
            }
            let now = Instant::now();
            if now >= deadline {
                return Wait::Ready(now);
            }
            let left = deadline - now;
            if left > spin {
                std::thread::sleep((left - spin).min(Duration::from_millis(10)));
            } else {
                std::hint::spin_loop();
            }
        }
    }
}

/// The ringing side: wakes every waiter of a doorbell.
#[derive(Debug)]
pub struct Doorbell {
    bell: Bell,
    /// `FUTEX_WAKE` calls made by this doorbell's rings.
    wake_calls: AtomicU64,
}

impl Doorbell {
    /// Opens doorbell `service` in `namespace`.
    pub fn open(namespace: &Namespace, service: &str) -> Result<Self, DoorbellError> {
        Ok(Self {
            bell: Bell::open(namespace, service)?,
            wake_calls: AtomicU64::new(0),
        })
    }

    /// How many `FUTEX_WAKE` system calls the rings of this doorbell have made (a ring that
    /// finds no sleeper makes none).
    pub fn wake_calls(&self) -> u64 {
        self.wake_calls.load(Ordering::Relaxed)
    }

    /// [`Doorbell::ring`] that also says who rings: ringer `i` (`< MAX_RINGERS`) sets its bit
    /// first, so a waiter that takes the bits ([`Waiter::take_ringers`]) finds what `i` wrote
    /// before it rang.
    ///
    /// A ring before the `gate` of a [`Waiter::wait_for_rings`] wakes nobody, unless it is
    /// [`ROSTER_RINGER`]'s.
    pub fn ring_as(&self, i: usize) -> Result<usize, RingError> {
        if i < MAX_RINGERS {
            self.bell
                .ringers(i / 32)
                .fetch_or(1 << (i % 32), Ordering::SeqCst);
        }
        let seq = self.bump();
        // Before the gate nobody is woken, whether or not a sleeper is counted: with none
        // counted `wake_sleepers` would wake nobody either, so the count need not be read.
        if i != ROSTER_RINGER && !passes(seq, self.bell.gate().load(Ordering::SeqCst)) {
            return Ok(0);
        }
        Ok(self.wake_sleepers())
    }

    /// Wakes the waiters (call it after every send): one atomic increment, and one
    /// `FUTEX_WAKE` for all of them if some sleep. Returns how many sleepers woke.
    ///
    /// If the wake-up woke no one although some were counted, they are dead or stopped (or
    /// about to block): the count starts a new epoch without them, and one more bump and
    /// `FUTEX_WAKE` make sure none of them still blocks unwoken (see the module's
    /// documentation).
    pub fn ring(&self) -> Result<usize, RingError> {
        self.bump();
        Ok(self.wake_sleepers())
    }

    /// A ring's bump of `seq`; returns the value it made.
    #[inline]
    fn bump(&self) -> u32 {
        self.bell
            .seq()
            .fetch_add(1, Ordering::SeqCst)
            .wrapping_add(1)
    }

    /// A ring after its bump of `seq`: wakes the counted sleepers, and forgets them if none
    /// was queued. Returns how many woke.
    #[inline]
    fn wake_sleepers(&self) -> usize {
        let (seq, sleepers) = (self.bell.seq(), self.bell.sleepers());
        if sleeper_word::count(sleepers.load(Ordering::SeqCst)) == 0 {
            return 0;
        }
        let woke = self.wake_all();
        if woke > 0 {
            return woke;
        }
        let forgot = sleepers.fetch_update(Ordering::SeqCst, Ordering::SeqCst, |word| {
            (sleeper_word::count(word) > 0).then(|| sleeper_word::next_epoch(word))
        });
        if forgot.is_err() {
            // Nobody counted any more (they left, or another ring forgot them).
            return 0;
        }
        seq.fetch_add(1, Ordering::SeqCst);
        self.wake_all()
    }

    /// One `FUTEX_WAKE` of every waiter blocked on `seq`; how many woke.
    fn wake_all(&self) -> usize {
        self.wake_calls.fetch_add(1, Ordering::Relaxed);
        futex::wake(self.bell.seq(), i32::MAX)
    }
}

#[cfg(test)]
mod tests;
