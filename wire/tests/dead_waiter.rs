//! A waiter process killed while it blocks on a doorbell costs the rings one wake-up, not one
//! per ring for the rest of the run.
//!
//! The waiter is this test executable itself, run again with [`WAITER_NAMESPACE`] set; the
//! test sees it block in a shared futex wait (the doorbell's: it waits on nothing else) in
//! `/proc` before it kills it.

use std::os::unix::process::ExitStatusExt as _;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use platform::Signal;
use wire::{Doorbell, Namespace, Wait, WaitPolicy, Waiter};

/// Set (to the namespace's name) in the waiter process.
const WAITER_NAMESPACE: &str = "WIRE_TEST_WAITER_NAMESPACE";
const SERVICE: &str = "svc";

/// No polling and one long slice: a waiter blocks at once, and only a ring (or a kill) ends
/// its sleep.
fn blocking() -> WaitPolicy {
    WaitPolicy {
        poll: Duration::ZERO,
        block: Duration::from_secs(600),
        lead: Duration::ZERO,
    }
}

/// Removes the namespace's files, also when the test fails half-way.
struct Clean(Namespace);

impl Drop for Clean {
    fn drop(&mut self) {
        for path in self.0.leftovers() {
            std::fs::remove_file(path).ok();
        }
    }
}

/// Kills (if still running) and reaps the waiter process, also when the test fails half-way.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        self.0.kill().ok();
        self.0.wait().ok();
    }
}

/// The waiter process: blocks on the doorbell until it is killed.
fn be_the_waiter(name: &str) -> ! {
    let ns = Namespace::new(name).expect("the test passes a valid namespace");
    let waiter = Waiter::open(&ns, SERVICE, blocking()).expect("the doorbell opens");
    let end = waiter.wait(None, || Ok(None::<()>));
    panic!("the wait of a waiter that is never rung ended: {end:?}");
}

#[test]
fn a_killed_sleeper_stops_costing_rings_a_syscall() {
    if let Ok(name) = std::env::var(WAITER_NAMESPACE) {
        be_the_waiter(&name);
    }
    let ns = Namespace::unique();
    let _clean = Clean(ns.clone());
    let bell = Doorbell::open(&ns, SERVICE).unwrap();

    let mut command = Command::new(std::env::current_exe().unwrap());
    command
        .args([
            "a_killed_sleeper_stops_costing_rings_a_syscall",
            "--exact",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(WAITER_NAMESPACE, ns.name())
        .stdout(Stdio::null());
    platform::process::die_with_parent(&mut command, Signal::Kill, None).unwrap();
    let mut waiter = Reaped(command.spawn().unwrap());
    let pid = waiter.0.id();
    while !platform::proc::blocked_in_shared_futex_wait(pid).unwrap() {
        assert!(
            waiter.0.try_wait().unwrap().is_none(),
            "the waiter process exited"
        );
        std::thread::sleep(Duration::from_millis(1));
    }

    platform::signal::send(pid, Signal::Kill).unwrap();
    let status = waiter.0.wait().unwrap();
    assert_eq!(status.signal(), Some(Signal::Kill.number()), "{status}");

    // The dead waiter is still counted: the first ring wakes no one, forgets it (and wakes
    // once more, for live waiters it may have forgotten with it).
    assert_eq!(bell.ring().unwrap(), 0);
    assert_eq!(bell.wake_calls(), 2);
    // No one sleeps: the rings make no syscall any more.
    for _ in 0..1000 {
        assert_eq!(bell.ring().unwrap(), 0);
    }
    assert_eq!(bell.wake_calls(), 2);

    // And a live waiter that blocks now is counted and woken by the next ring.
    let waiter = Waiter::open(&ns, SERVICE, blocking()).unwrap();
    let flag = Arc::new(AtomicBool::new(false));
    let ringer = {
        let flag = flag.clone();
        std::thread::spawn(move || {
            let me = std::process::id();
            while !platform::proc::blocked_in_shared_futex_wait(me).unwrap() {
                std::thread::sleep(Duration::from_millis(1));
            }
            flag.store(true, Ordering::SeqCst);
            bell.ring().unwrap()
        })
    };
    let got = waiter
        .wait(None, || Ok(flag.load(Ordering::SeqCst).then_some(())))
        .unwrap();
    assert_eq!(got, Wait::Ready(()));
    assert_eq!(ringer.join().unwrap(), 1, "the ring woke the live waiter");
    assert_eq!(waiter.timed_out_slices(), 0);
}
