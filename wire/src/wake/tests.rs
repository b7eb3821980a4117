//! The doorbell and the waiter: rings, sleepers (dead ones too), polls and deadlines.

use super::*;
use crate::names::DOORBELL_SUFFIX as SUFFIX;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

struct Clean(Namespace);

impl Drop for Clean {
    fn drop(&mut self) {
        for path in self.0.leftovers() {
            std::fs::remove_file(path).ok();
        }
    }
}

#[test]
fn polling_grows_with_the_swarm() {
    assert_eq!(WaitPolicy::for_agents(3).poll, Duration::from_micros(200));
    assert_eq!(WaitPolicy::for_agents(20).poll, Duration::from_micros(200));
    assert_eq!(WaitPolicy::for_agents(64).poll, Duration::from_micros(640));
    assert_eq!(
        WaitPolicy::for_agents(64).block,
        WaitPolicy::default().block
    );
}

#[test]
fn a_waiter_for_ticks_blocks_in_slices_well_past_the_next_tick() {
    let at_100_hz = WaitPolicy::with_poll_us(0).for_period(Duration::from_millis(10));
    assert_eq!(at_100_hz.block, Duration::from_millis(100));
    assert_eq!(at_100_hz.poll, Duration::ZERO);
    // Never shorter than the default slice; kept under SCHED_FIFO.
    let at_1_khz = WaitPolicy::default().for_period(Duration::from_millis(1));
    assert_eq!(at_1_khz.block, WaitPolicy::default().block);
    assert_eq!(at_100_hz.paced().under_fifo(true).block, at_100_hz.block);
}

#[test]
fn a_realtime_waiter_polls_briefly_among_realtime_peers_and_not_at_all_among_others() {
    let lockstep = WaitPolicy::for_agents(64);
    assert_eq!(lockstep.under_fifo(true).poll, WaitPolicy::FIFO_POLL);
    assert_eq!(lockstep.under_fifo(true).lead, Duration::ZERO);
    assert_eq!(lockstep.under_fifo(false).poll, Duration::ZERO);
    assert_eq!(lockstep.under_fifo(true).block, lockstep.block);
    // A shorter poll stays as it is; a paced waiter wakes closer to its message.
    assert_eq!(
        WaitPolicy::with_poll_us(20).under_fifo(true).poll,
        Duration::from_micros(20)
    );
    let paced = lockstep.paced().under_fifo(true);
    assert_eq!(paced.lead, WaitPolicy::FIFO_PACED_LEAD);
    assert!(WaitPolicy::FIFO_PACED_LEAD < crate::Schedule::SPIN_FIFO);
    assert!(WaitPolicy::PACED_LEAD < crate::Schedule::SPIN);
}

#[test]
fn the_doorbell_is_a_file_of_the_namespace() {
    let ns = Namespace::unique();
    let _clean = Clean(ns.clone());
    let path = doorbell_path(&ns, "formation/state-ready");
    assert!(
        path.file_name()
            .and_then(|f| f.to_str())
            .is_some_and(|f| f.starts_with(&ns.prefix()) && f.ends_with(SUFFIX))
    );
    let _bell = Doorbell::open(&ns, "formation/state-ready").unwrap();
    assert_eq!(ns.leftovers(), vec![path]);
}

#[test]
fn the_waiter_learns_who_rang_once() {
    let ns = Namespace::unique();
    let _clean = Clean(ns.clone());
    let bell = Doorbell::open(&ns, "svc").unwrap();
    let waiter = Waiter::open(&ns, "svc", WaitPolicy::default()).unwrap();
    let n = 1000;
    // Both sides of a word boundary, the last word in seq's cache line and the first one
    // after sleepers' line, twice one of them, and a ringer past n.
    for i in [0, 31, 32, 447, 448, 999, 31, 1001] {
        bell.ring_as(i).unwrap();
    }
    bell.ring().unwrap();
    let mut rang = Vec::new();
    assert_eq!(waiter.take_ringers(n, |i| rang.push(i)), 6);
    assert_eq!(rang, vec![0, 31, 32, 447, 448, 999]);
    assert_eq!(waiter.take_ringers(n, |_| panic!("taken already")), 0);
    assert_eq!(waiter.bell.seq().load(Ordering::SeqCst), 9);
}

#[test]
fn the_roster_s_ring_is_told_apart_and_taken_alone() {
    let ns = Namespace::unique();
    let _clean = Clean(ns.clone());
    let bell = Doorbell::open(&ns, "svc").unwrap();
    let waiter = Waiter::open(&ns, "svc", WaitPolicy::default()).unwrap();
    assert!(!waiter.take_rang(ROSTER_RINGER));
    bell.ring_as(ROSTER_RINGER).unwrap();
    bell.ring_as(3).unwrap();
    // The agents' bits do not take the roster's, nor the roster's theirs.
    assert_eq!(waiter.take_ringers(1024, |i| assert_eq!(i, 3)), 1);
    assert!(waiter.take_rang(ROSTER_RINGER));
    assert!(!waiter.take_rang(ROSTER_RINGER), "taken already");
    bell.ring_as(5).unwrap();
    assert!(!waiter.take_rang(ROSTER_RINGER));
    assert!(!waiter.take_rang(MAX_RINGERS));
    assert_eq!(waiter.take_ringers(1024, |i| assert_eq!(i, 5)), 1);
}

/// No polling and one long slice: a waiter blocks at once, and a lost wake-up would let its
/// slice run out.
fn block_at_once() -> WaitPolicy {
    WaitPolicy {
        poll: Duration::ZERO,
        block: Duration::from_secs(30),
        lead: Duration::ZERO,
    }
}

#[test]
fn a_ring_from_another_thread_ends_a_blocked_wait() {
    let ns = Namespace::unique();
    let _clean = Clean(ns.clone());
    let policy = block_at_once();
    let waiter = Waiter::open(&ns, "svc", policy).unwrap();
    let flag = Arc::new(AtomicBool::new(false));
    let ringer = {
        let (ns, flag) = (ns.clone(), flag.clone());
        std::thread::spawn(move || {
            let bell = Doorbell::open(&ns, "svc").unwrap();
            // Once the waiter announced that it sleeps: the data, then the ring.
            while sleeper_word::count(bell.bell.sleepers().load(Ordering::SeqCst)) == 0 {
                std::thread::sleep(Duration::from_millis(1));
            }
            flag.store(true, Ordering::SeqCst);
            bell.ring().unwrap();
        })
    };
    let got = waiter
        .wait(None, || Ok(flag.load(Ordering::SeqCst).then_some(())))
        .unwrap();
    ringer.join().unwrap();
    assert_eq!(got, Wait::Ready(()));
    assert_eq!(waiter.timed_out_slices(), 0, "the ring ended the wait");
}

#[test]
fn a_paced_waiter_sleeps_between_messages_and_still_wakes_at_every_ring() {
    let ns = Namespace::unique();
    let _clean = Clean(ns.clone());
    let policy = WaitPolicy {
        poll: Duration::ZERO,
        block: Duration::from_secs(30),
        lead: Duration::from_millis(1),
    };
    assert_eq!(WaitPolicy::default().paced().lead, WaitPolicy::PACED_LEAD);
    let waiter = Waiter::open(&ns, "svc", policy).unwrap();
    let count = Arc::new(AtomicU32::new(0));
    let ringer = {
        let (ns, count) = (ns.clone(), count.clone());
        std::thread::spawn(move || {
            let bell = Doorbell::open(&ns, "svc").unwrap();
            for i in 1..=24 {
                // Every 6 ms, but two messages come early (while the waiter sleeps).
                let gap = if i == 14 || i == 20 { 1 } else { 6 };
                std::thread::sleep(Duration::from_millis(gap));
                count.store(i, Ordering::SeqCst);
                bell.ring().unwrap();
            }
        })
    };
    let mut seen = 0;
    while seen < 24 {
        let got = waiter
            .wait_new(None, || {
                let c = count.load(Ordering::SeqCst);
                Ok((c > seen).then_some(c))
            })
            .unwrap();
        let Wait::Ready(c) = got else {
            panic!("{got:?}")
        };
        seen = c;
    }
    ringer.join().unwrap();
    assert_eq!(waiter.timed_out_slices(), 0, "every ring ended a sleep");
}

#[test]
fn a_deadline_ends_the_wait_after_a_last_check() {
    let ns = Namespace::unique();
    let _clean = Clean(ns.clone());
    let waiter = Waiter::open(&ns, "svc", WaitPolicy::with_poll_us(100)).unwrap();
    let mut checks = 0;
    let got = waiter
        .wait(Some(Instant::now() + Duration::from_millis(30)), || {
            checks += 1;
            Ok(None::<()>)
        })
        .unwrap();
    assert_eq!(got, Wait::TimedOut);
    // The first check, one after each blocking slice (at least one) and the last one.
    assert!(checks >= 3, "{checks}");
}

#[test]
fn wait_new_skips_the_first_check_only_when_nothing_rang() {
    let ns = Namespace::unique();
    let _clean = Clean(ns.clone());
    let waiter = Waiter::open(&ns, "svc", WaitPolicy::with_poll_us(0)).unwrap();
    let bell = Doorbell::open(&ns, "svc").unwrap();
    let checks = std::cell::Cell::new(0);
    let check = || {
        checks.set(checks.get() + 1);
        Ok(None::<()>)
    };
    // A deadline that has passed: the first check (if any), then the last one.
    let past = || Some(Instant::now());
    assert_eq!(waiter.wait_new(past(), check).unwrap(), Wait::TimedOut);
    assert_eq!(
        checks.replace(0),
        2,
        "no earlier wait_new: the first check runs"
    );
    assert_eq!(waiter.wait_new(past(), check).unwrap(), Wait::TimedOut);
    assert_eq!(checks.replace(0), 1, "nothing rang: only the last check");
    assert_eq!(waiter.wait(past(), check).unwrap(), Wait::TimedOut);
    assert_eq!(checks.replace(0), 2, "wait always checks first");
    bell.ring().unwrap();
    assert_eq!(waiter.wait_new(past(), check).unwrap(), Wait::TimedOut);
    assert_eq!(checks.replace(0), 2, "a ring since: the first check runs");
}

#[test]
fn rings_without_sleepers_make_no_syscall_and_move_the_word() {
    let ns = Namespace::unique();
    let _clean = Clean(ns.clone());
    let bell = Doorbell::open(&ns, "svc").unwrap();
    let before = bell.bell.seq().load(Ordering::SeqCst);
    assert_eq!(bell.ring().unwrap(), 0);
    assert_eq!(
        bell.bell.seq().load(Ordering::SeqCst),
        before.wrapping_add(1)
    );
}

#[test]
fn a_waiter_leaves_only_the_count_of_the_epoch_it_joined() {
    // Three counted before it joined, in epoch 0.
    let joined = 3;
    assert_eq!(sleeper_word::leave(joined + 1, joined), Some(joined));
    let next = sleeper_word::next_epoch(joined + 1);
    assert_eq!(sleeper_word::count(next), 0);
    assert_eq!(sleeper_word::leave(next, joined), None, "forgotten already");
    assert_eq!(
        sleeper_word::leave(next + 1, joined),
        None,
        "nor does it leave a count it is not in"
    );
    assert_eq!(sleeper_word::leave(next + 1, next), Some(next));
    assert_eq!(
        sleeper_word::leave(0, 0),
        None,
        "a count never goes below zero"
    );
    assert_eq!(sleeper_word::next_epoch(u64::MAX), 0, "epochs wrap");
}

#[test]
fn a_waiter_forgotten_on_its_way_to_sleep_does_not_stay_asleep() {
    // The interleaving that could lose a wake-up: a ring bumps `seq`; the waiter reads it,
    // finds nothing and counts itself as a sleeper; only then does the ring read the
    // count, wake no one (the waiter is not queued yet) and forget it. The waiter then
    // blocks on the value it read, and a next ring, seeing nobody counted, would not wake
    // it: so the forgetting ring must have moved `seq` again.
    let ns = Namespace::unique();
    let _clean = Clean(ns.clone());
    let bell = Doorbell::open(&ns, "svc").unwrap();
    let waiter = Waiter::open(&ns, "svc", WaitPolicy::default()).unwrap();
    let (seq, sleepers) = (waiter.bell.seq(), waiter.bell.sleepers());
    bell.bell.seq().fetch_add(1, Ordering::SeqCst);
    let seen = seq.load(Ordering::SeqCst);
    let joined = sleepers.fetch_add(1, Ordering::SeqCst);
    assert_eq!(bell.wake_sleepers(), 0);
    assert_eq!(
        sleeper_word::count(sleepers.load(Ordering::SeqCst)),
        0,
        "forgotten"
    );
    assert_eq!(
        futex::wait(seq, seen, Duration::from_secs(30)),
        Woke::Recheck,
        "the waiter does not block on a value no ring will move"
    );
    assert_eq!(
        sleeper_word::leave(sleepers.load(Ordering::SeqCst), joined),
        None,
        "and it leaves no count"
    );
}

#[test]
fn forgetting_sleepers_never_costs_a_live_waiter_its_wake_up() {
    let ns = Namespace::unique();
    let _clean = Clean(ns.clone());
    let policy = block_at_once();
    let waiter = Waiter::open(&ns, "svc", policy).unwrap();
    const ROUNDS: u32 = 2000;
    let sent = Arc::new(AtomicU32::new(0));
    let seen = Arc::new(AtomicU32::new(0));
    let ringer = {
        let (ns, sent, seen) = (ns.clone(), sent.clone(), seen.clone());
        std::thread::spawn(move || {
            let bell = Doorbell::open(&ns, "svc").unwrap();
            let counted = || sleeper_word::count(bell.bell.sleepers().load(Ordering::SeqCst));
            for i in 1..=ROUNDS {
                // Ring as the waiter counts itself (often before it is queued), and every
                // third round with a waiter that died while it slept (counted, never
                // queued): rings that find no one queued forget the count, the live
                // waiter with it.
                while counted() == 0 {
                    std::thread::yield_now();
                }
                if i % 3 == 0 {
                    bell.bell.sleepers().fetch_add(1, Ordering::SeqCst);
                }
                sent.store(i, Ordering::SeqCst);
                bell.ring().unwrap();
                while seen.load(Ordering::SeqCst) < i {
                    std::thread::yield_now();
                }
            }
            bell
        })
    };
    let mut got = 0;
    while got < ROUNDS {
        let end = waiter
            .wait_new(None, || {
                let i = sent.load(Ordering::SeqCst);
                Ok((i > got).then_some(i))
            })
            .unwrap();
        let Wait::Ready(i) = end else {
            panic!("{end:?}")
        };
        got = i;
        seen.store(i, Ordering::SeqCst);
    }
    let bell = ringer.join().unwrap();
    assert_eq!(waiter.timed_out_slices(), 0, "every ring ended a sleep");
    // Whatever is still counted is dead: one ring forgets it.
    bell.ring().unwrap();
    assert_eq!(
        sleeper_word::count(bell.bell.sleepers().load(Ordering::SeqCst)),
        0
    );
}

#[test]
fn a_gate_lets_no_ring_before_it_through_and_is_only_ever_reached_early() {
    assert!(passes(7, GATE_OPEN) && passes(7, 7) && passes(8, 7) && !passes(6, 7));
    // Across the wrap of `seq`.
    assert!(passes(2, u32::MAX - 1) && !passes(u32::MAX - 2, 1));
    // A gate that wraps onto the open value closes one ring early instead.
    assert_eq!(gate_at(0), u32::MAX);
    assert_eq!(gate_at(5), 5);
}

/// Blocks in a `wait_for_rings` on another thread until `answers` reaches `needed`; gives
/// the thread and the doorbell, once the waiter counts itself a sleeper.
fn gated_waiter(
    ns: &Namespace,
    needed: u32,
    answers: &Arc<AtomicU32>,
) -> (std::thread::JoinHandle<(Wait<()>, u64)>, Doorbell) {
    let waiter = Waiter::open(ns, "svc", block_at_once()).unwrap();
    let bell = Doorbell::open(ns, "svc").unwrap();
    let answers = answers.clone();
    let thread = std::thread::spawn(move || {
        let deadline = Instant::now() + Duration::from_secs(20);
        let got = waiter
            .wait_for_rings(Some(deadline), || {
                let have = answers.load(Ordering::SeqCst);
                Ok(if have >= needed {
                    Ok(())
                } else {
                    Err(needed - have)
                })
            })
            .unwrap();
        (got, waiter.timed_out_slices())
    });
    while sleeper_word::count(bell.bell.sleepers().load(Ordering::SeqCst)) == 0 {
        std::thread::sleep(Duration::from_millis(1));
    }
    (thread, bell)
}

#[test]
fn a_waiter_for_rings_is_woken_by_the_last_one_it_needs_only() {
    let ns = Namespace::unique();
    let _clean = Clean(ns.clone());
    let answers = Arc::new(AtomicU32::new(0));
    let (waiter, bell) = gated_waiter(&ns, 3, &answers);
    for agent in [4, 9] {
        answers.fetch_add(1, Ordering::SeqCst);
        assert_eq!(bell.ring_as(agent).unwrap(), 0);
    }
    assert_eq!(
        bell.wake_calls(),
        0,
        "the answers before the last woke nobody"
    );
    answers.fetch_add(1, Ordering::SeqCst);
    bell.ring_as(2).unwrap();
    let (got, timed_out) = waiter.join().unwrap();
    assert_eq!(got, Wait::Ready(()));
    assert_eq!(timed_out, 0, "the last ring ended the wait, not its slice");
    assert!(bell.wake_calls() >= 1);
    assert_eq!(
        bell.bell.gate().load(Ordering::SeqCst),
        GATE_OPEN,
        "the gate is open once the wait is over"
    );
}

#[test]
fn the_roster_and_an_unnamed_ring_pass_any_gate() {
    let ns = Namespace::unique();
    let _clean = Clean(ns.clone());
    for roster in [true, false] {
        let answers = Arc::new(AtomicU32::new(0));
        let (waiter, bell) = gated_waiter(&ns, 2, &answers);
        // The waiter looks, finds one answer short, and sleeps again behind its gate.
        answers.fetch_add(1, Ordering::SeqCst);
        if roster {
            bell.ring_as(ROSTER_RINGER).unwrap();
        } else {
            bell.ring().unwrap();
        }
        assert!(
            bell.wake_calls() >= 1,
            "roster {roster}: the ring woke the waiter"
        );
        answers.fetch_add(1, Ordering::SeqCst);
        bell.ring_as(0).unwrap();
        assert_eq!(waiter.join().unwrap(), (Wait::Ready(()), 0));
    }
}

/// The calling thread's involuntary context switches so far (a `sched_yield` that gave the
/// core away counts as one).
fn involuntary_switches() -> u64 {
    let status = std::fs::read_to_string("/proc/thread-self/status").expect("/proc/thread-self");
    status
        .lines()
        .find_map(|l| l.strip_prefix("nonvoluntary_ctxt_switches:"))
        .and_then(|v| v.trim().parse().ok())
        .expect("nonvoluntary_ctxt_switches in /proc/thread-self/status")
}

/// Switches of a waiter polling 30 ms for a ring that never comes, on one CPU with a thread
/// that yields in a loop (as the agents of a plant's CPU do), keeping its core or not.
fn switches_while_polling(keep: bool) -> u64 {
    let ns = Namespace::unique();
    let _clean = Clean(ns.clone());
    let cpu = crate::affinity::allowed_cpus().expect("the allowed CPUs")[0];
    let stop = Arc::new(AtomicBool::new(false));
    let peer = {
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || {
            crate::affinity::pin_to(cpu).expect("pin the peer");
            while !stop.load(Ordering::Relaxed) {
                std::thread::yield_now();
            }
        })
    };
    crate::affinity::pin_to(cpu).expect("pin the waiter");
    let waiter = Waiter::open(&ns, "svc", WaitPolicy::with_poll_us(60_000)).unwrap();
    let keep_core = Cell::new(false);
    let before = involuntary_switches();
    let outcome = waiter
        .wait_new_keeping_core(
            Some(Instant::now() + Duration::from_millis(30)),
            &keep_core,
            || {
                keep_core.set(keep);
                Ok(None::<()>)
            },
        )
        .unwrap();
    let switches = involuntary_switches() - before;
    stop.store(true, Ordering::Relaxed);
    peer.join().unwrap();
    assert_eq!(outcome, Wait::TimedOut);
    switches
}

#[test]
fn a_waiter_that_keeps_its_core_does_not_yield_it_between_looks() {
    // Each in a thread of its own: the test pins it.
    let run = |keep| {
        std::thread::spawn(move || switches_while_polling(keep))
            .join()
            .unwrap()
    };
    // Yielding, the waiter gives the core to its peer at every turn: thousands of switches
    // in 30 ms (7300 here). Keeping it, it loses it only when the scheduler preempts it (8).
    // A process that keeps a CPU busy meanwhile takes the yields' turns for whole slices
    // (21 switches): such a pair says nothing, and is measured again.
    let mut pairs = Vec::new();
    for _ in 0..10 {
        let (yielding, keeping) = (run(false), run(true));
        pairs.push((yielding, keeping));
        if yielding > 200 {
            assert!(
                keeping * 10 < yielding,
                "switches while polling: {yielding} yielding, {keeping} keeping the core"
            );
            return;
        }
    }
    panic!("the CPU was never free enough to tell (yielding, keeping): {pairs:?}");
}
