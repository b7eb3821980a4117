//! The processes of a run as `/proc` shows them: who is whose child, what each runs as, which
//! run each belongs to, and whether it is gone.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::{HANG_GUARD, Namespace, wait_for};

/// One entry of `/proc/PID/stat`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Proc {
    pub pid: u32,
    pub ppid: u32,
    pub comm: String,
    pub state: char,
    /// When the process started (clock ticks since boot): with the pid, it names one process
    /// even after the pid is reused.
    pub start: u64,
}

impl Proc {
    /// True once this process is gone from the process table: it exited and was reaped (a
    /// zombie is still there). A later process with the same pid is another one.
    pub fn is_gone(&self) -> bool {
        self.now().is_none()
    }

    /// True once this process has exited, reaped or not (a zombie).
    pub fn is_dead(&self) -> bool {
        self.now().is_none_or(|now| now.state == 'Z')
    }

    /// This process as it is now, if it is still in the process table.
    fn now(&self) -> Option<Proc> {
        read_stat(&PathBuf::from(format!("/proc/{}/stat", self.pid)))
            .filter(|now| now.start == self.start)
    }

    /// What the process is in a run: `plant` or `agent`, from its command line (its
    /// executable's name, or its first argument when a multi-call executable runs the role).
    pub fn role(&self) -> Option<&'static str> {
        let args = cmdline(self.pid);
        let program = args
            .first()
            .and_then(|a| Path::new(a).file_name())
            .and_then(|f| f.to_str());
        [program, args.get(1).map(String::as_str)]
            .into_iter()
            .flatten()
            .find_map(|a| ["plant", "agent"].into_iter().find(|role| *role == a))
    }
}

fn read_stat(path: &Path) -> Option<Proc> {
    let text = std::fs::read_to_string(path).ok()?;
    // pid (comm) state ppid ...; comm may contain spaces and parentheses.
    let open = text.find('(')?;
    let close = text.rfind(')')?;
    let pid = text[..open].trim().parse().ok()?;
    let comm = text[open + 1..close].to_string();
    let fields: Vec<&str> = text[close + 1..].split_whitespace().collect();
    // After the comm: state (field 3 of proc(5)), ppid (4), ..., starttime (22).
    let state = fields.first()?.chars().next()?;
    let ppid = fields.get(1)?.parse().ok()?;
    let start = fields.get(19)?.parse().ok()?;
    Some(Proc {
        pid,
        ppid,
        comm,
        state,
        start,
    })
}

/// The arguments of process `pid` (empty for a zombie or a process that is gone).
pub fn cmdline(pid: u32) -> Vec<String> {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .map(|raw| {
            raw.split(|&b| b == 0)
                .filter(|a| !a.is_empty())
                .map(|a| String::from_utf8_lossy(a).into_owned())
                .collect()
        })
        .unwrap_or_default()
}

/// Every process in `/proc`.
fn processes() -> Vec<Proc> {
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    entries
        .flatten()
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .bytes()
                .all(|b| b.is_ascii_digit())
        })
        .filter_map(|e| read_stat(&e.path().join("stat")))
        .collect()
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
}

/// Waits until `supervisor` has the plant and `n` agents as live children.
pub fn wait_for_children(supervisor: u32, n: usize) -> RunProcesses {
    wait_for(
        &format!("the plant and {n} agents as children of supervisor {supervisor}"),
        || {
            let mut plants = Vec::new();
            let mut agents = Vec::new();
            for p in children_of(supervisor) {
                match p.role() {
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
