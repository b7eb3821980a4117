//! The processes of a run as `/proc` shows them: who is whose child, what each runs as, which
//! run each belongs to, whether it handles a stop request yet, and whether it is gone.

use std::collections::BTreeSet;
use std::path::Path;
use std::time::{Duration, Instant};

use crate::{HANG_GUARD, Namespace, catches_stop_signals, wait_for};

/// One entry of `/proc/PID/stat`, with the start time that tells a process from a later one
/// with the same pid.
pub use platform::proc::{Stat as Proc, cmdline};

/// What process `p` is in a run: `plant` or `agent`, from its command line (its executable's
/// name, or its first argument when a multi-call executable runs the role).
pub fn role(p: &Proc) -> Option<&'static str> {
    let args = cmdline(p.pid);
    let program = args
        .first()
        .and_then(|a| Path::new(a).file_name())
        .and_then(|f| f.to_str());
    [program, args.get(1).map(String::as_str)]
        .into_iter()
        .flatten()
        .find_map(|a| ["plant", "agent"].into_iter().find(|role| *role == a))
}

/// Every process in `/proc`.
fn processes() -> Vec<Proc> {
    platform::proc::processes().unwrap_or_default()
}

/// The live (non-zombie) children of `pid`.
pub fn children_of(pid: u32) -> Vec<Proc> {
    processes()
        .into_iter()
        .filter(|p| p.ppid == pid && p.state != 'Z')
        .collect()
}

/// The live processes of a run: those whose command line names `namespace`
/// (`--namespace NAME`), whoever started them and whatever their pid.
pub fn processes_in(namespace: &Namespace) -> Vec<Proc> {
    processes()
        .into_iter()
        .filter(|p| p.state != 'Z')
        .filter(|p| {
            cmdline(p.pid)
                .windows(2)
                .any(|w| w[0] == "--namespace" && w[1] == namespace.name())
        })
        .collect()
}

/// The processes of a run, seen as children of its supervisor.
#[derive(Debug, Clone)]
pub struct RunProcesses {
    pub plant: Proc,
    pub agents: Vec<Proc>,
}

impl RunProcesses {
    /// The agents' pids.
    pub fn agent_pids(&self) -> BTreeSet<u32> {
        self.agents.iter().map(|p| p.pid).collect()
    }

    /// The plant and every agent.
    pub fn all(&self) -> impl Iterator<Item = &Proc> {
        std::iter::once(&self.plant).chain(&self.agents)
    }

    /// Waits until the plant and every agent catch SIGINT and SIGTERM (their stop handlers are
    /// installed): from then on a stop reaches each as a request, not as the default action.
    pub fn wait_for_stop_handlers(&self) {
        for p in self.all() {
            wait_for(&format!("child {} to install its handler", p.pid), || {
                catches_stop_signals(p.pid).then_some(())
            });
        }
    }
}

/// Waits until `supervisor` has the plant and `n` agents as live children.
pub fn wait_for_children(supervisor: u32, n: usize) -> RunProcesses {
    wait_for(
        &format!("the plant and {n} agents as children of supervisor {supervisor}"),
        || {
            let mut plants = Vec::new();
            let mut agents = Vec::new();
            for p in children_of(supervisor) {
                match role(&p) {
                    Some("plant") => plants.push(p),
                    Some("agent") => agents.push(p),
                    _ => {}
                }
            }
            (plants.len() == 1 && agents.len() == n).then(|| RunProcesses {
                plant: plants.remove(0),
                agents,
            })
        },
    )
}

/// Asserts that every one of `procs` has exited and been reaped: what a supervisor that ended
/// must have done with its children.
pub fn assert_reaped<'a>(procs: impl IntoIterator<Item = &'a Proc>) {
    let left: Vec<&Proc> = procs.into_iter().filter(|p| !p.is_gone()).collect();
    assert_eq!(
        left,
        Vec::<&Proc>::new(),
        "children outlived their run or were not reaped"
    );
}

/// Waits until every one of `procs` has exited (the processes of a supervisor that was killed:
/// who reaps them is up to the system); panics naming those left after [`HANG_GUARD`].
pub fn wait_until_dead<'a>(procs: impl IntoIterator<Item = &'a Proc>) {
    let procs: Vec<&Proc> = procs.into_iter().collect();
    let left = || -> Vec<&Proc> { procs.iter().copied().filter(|p| !p.is_dead()).collect() };
    let deadline = Instant::now() + HANG_GUARD;
    while !left().is_empty() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(
        left(),
        Vec::<&Proc>::new(),
        "processes outlived their supervisor"
    );
}
