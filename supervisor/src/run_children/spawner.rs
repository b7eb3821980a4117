//! The thread that starts the run's agents and plant, from a table of open files of its own.
//!
//! Starting a child copies the table of open files of the thread that starts it, and the
//! child's `exec` then closes every close-on-exec file of the copy, one by one; the others
//! (iceoryx2 leaves its service files open without close-on-exec) stay open in the child for
//! its whole life. The supervisor holds about five files per agent once the run's services
//! exist (each agent's command board is three, its pidfd one, its service file one), so in a
//! run of 1024 agents every start copied and closed about 5000 files, and every agent held
//! about 1000 of the supervisor's: starting an agent cost more the more agents the run had.
//!
//! So the children are started by one thread that took its own copy of the table
//! ([`platform::process::unshare_open_files`]) before the run opened anything: what the
//! supervisor opens later is not in it, and a child starts with the few files the supervisor
//! had then. The thread lives as long as the [`super::Children`] that own it, past the last
//! child's reaping: a child asks to be killed when the thread that started it ends
//! (`PR_SET_PDEATHSIG`, see `wire::parent`).
//!
//! Only children whose pipes the supervisor drops at once go through this thread: a pipe it
//! makes is a file of its own table, which the other threads cannot use. Spares, whose stdin
//! and stdout the supervision loop keeps, start in the calling thread.

use std::ffi::{OsStr, OsString};
use std::process::{Child, Command};
use std::sync::mpsc;
use std::thread::JoinHandle;

use anyhow::{Context as _, Result, anyhow};

use super::{Wiring, start_here};

/// A child to start: its command, its name in errors, what goes to its stdin, the CPU it
/// starts on.
struct Request {
    command: Command,
    name: OsString,
    stdin_text: Vec<u8>,
    cpu: Option<usize>,
    started: mpsc::SyncSender<Result<Child>>,
}

/// The thread that starts children, and the way to it.
#[derive(Debug)]
pub struct Spawner {
    /// `None` once the thread is told to end, or if it could not be started (then children
    /// start in the calling thread).
    requests: Option<mpsc::Sender<Request>>,
    thread: Option<JoinHandle<()>>,
}

impl Spawner {
    /// Starts the thread; it takes its copy of the table of open files before this returns.
    /// If it cannot be started, children are started by the caller's thread instead (and say
    /// so once).
    pub fn start() -> Self {
        let (requests, incoming) = mpsc::channel::<Request>();
        let (ready_tx, ready) = mpsc::sync_channel(1);
        let thread = std::thread::Builder::new()
            .name("spawner".into())
            .spawn(move || {
                let own_files = platform::process::unshare_open_files();
                ready_tx.send(own_files).ok();
                for request in incoming {
                    let child = start_here(
                        request.command,
                        &request.name,
                        Wiring::Plain,
                        &request.stdin_text,
                        request.cpu,
                    );
                    request.started.send(child).ok();
                }
            });
        let thread = match thread {
            Ok(thread) => thread,
            Err(e) => {
                eprintln!(
                    "warning: cannot start the thread that starts the children ({e}); they \
                     start from the supervision loop, each copying all of its open files"
                );
                return Self {
                    requests: None,
                    thread: None,
                };
            }
        };
        match ready.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => eprintln!(
                "warning: {e}; every child starts with a copy of all of the supervisor's open files"
            ),
            Err(_) => eprintln!("warning: the thread that starts the children ended at its start"),
        }
        Self {
            requests: Some(requests),
            thread: Some(thread),
        }
    }

    /// Starts `command` (`name` in errors) with its stdin and stdout wired as
    /// [`Wiring::Plain`] says, writing `stdin_text` to its stdin; on `cpu` only from its first
    /// instruction if given (else on the CPUs of the supervisor's main thread).
    pub fn start_child(
        &self,
        command: Command,
        name: &OsStr,
        stdin_text: &[u8],
        cpu: Option<usize>,
    ) -> Result<Child> {
        let Some(requests) = &self.requests else {
            return start_here(command, name, Wiring::Plain, stdin_text, cpu);
        };
        let (started, child) = mpsc::sync_channel(1);
        requests
            .send(Request {
                command,
                name: name.to_os_string(),
                stdin_text: stdin_text.to_vec(),
                cpu,
                started,
            })
            .map_err(|_| anyhow!("the thread that starts the children has ended"))?;
        child
            .recv()
            .context("the thread that starts the children ended while starting one")?
    }
}

impl Drop for Spawner {
    /// Ends the thread: its children must be reaped by now (see the module's documentation).
    fn drop(&mut self) {
        self.requests = None;
        if let Some(thread) = self.thread.take() {
            thread.join().ok();
        }
    }
}
