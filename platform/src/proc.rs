//! What `/proc` says of a process: its state and parent, its children, the CPU time its threads
//! were given, and whether one of them blocks in a futex wait.

use std::path::{Path, PathBuf};
use std::time::Duration;

use thiserror::Error;

/// `/proc` could not be read or did not parse.
#[derive(Debug, Error)]
pub enum ProcError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot parse {path}")]
    Parse { path: PathBuf },
}

/// The first fields of `/proc/PID/stat`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Stat {
    pub pid: u32,
    pub ppid: u32,
    /// The command name (at most 15 bytes).
    pub comm: String,
    /// `R` running, `S` sleeping, `D` waiting on I/O, `T` stopped, `Z` zombie (exited, not
    /// reaped), ...
    pub state: char,
    /// When the process started (clock ticks since boot): with the pid, it names one process
    /// even after the pid is reused.
    pub start: u64,
}

impl Stat {
    /// Exited, not yet reaped by its parent.
    pub fn is_zombie(&self) -> bool {
        self.state == 'Z'
    }

    /// True once this process is gone from the process table: it exited and was reaped (a
    /// zombie is still there). A later process with the same pid is another one.
    pub fn is_gone(&self) -> bool {
        self.now().is_none()
    }

    /// True once this process has exited, reaped or not.
    pub fn is_dead(&self) -> bool {
        self.now().is_none_or(|now| now.is_zombie())
    }

    /// This very process as it is now, if it is still in the process table.
    fn now(&self) -> Option<Stat> {
        stat(self.pid).ok().filter(|now| now.start == self.start)
    }
}

fn read(path: &Path) -> Result<String, ProcError> {
    std::fs::read_to_string(path).map_err(|source| ProcError::Read {
        path: path.to_path_buf(),
        source,
    })
}

/// Parses a `stat` line: `pid (comm) state ppid ...`; the command name may hold spaces and
/// parentheses, so it ends at the last `)`.
fn parse_stat(text: &str) -> Option<Stat> {
    let open = text.find('(')?;
    let close = text.rfind(')')?;
    let pid = text.get(..open)?.trim().parse().ok()?;
    let comm = text.get(open + 1..close)?.to_string();
    let fields: Vec<&str> = text.get(close + 1..)?.split_whitespace().collect();
    // After the name: state (field 3 of proc(5)), ppid (4), ..., starttime (22).
    let state = fields.first()?.chars().next()?;
    let ppid = fields.get(1)?.parse().ok()?;
    let start = fields.get(19)?.parse().ok()?;
    Some(Stat {
        pid,
        ppid,
        comm,
        state,
        start,
    })
}

/// `/proc/PID/stat` of process `pid`.
pub fn stat(pid: u32) -> Result<Stat, ProcError> {
    let path = PathBuf::from(format!("/proc/{pid}/stat"));
    parse_stat(&read(&path)?).ok_or(ProcError::Parse { path })
}

/// Every process in `/proc`, zombies included. Processes that exit while `/proc` is read are
/// left out.
pub fn processes() -> Result<Vec<Stat>, ProcError> {
    let entries = std::fs::read_dir("/proc").map_err(|source| ProcError::Read {
        path: PathBuf::from("/proc"),
        source,
    })?;
    Ok(entries
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter_map(|p| stat(p).ok())
        .collect())
}

/// The children of `pid`, zombies (exited, not yet reaped) included.
pub fn children_of(pid: u32) -> Result<Vec<Stat>, ProcError> {
    Ok(processes()?.into_iter().filter(|s| s.ppid == pid).collect())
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

/// CPU time the scheduler has given the threads of `pid` (the first field of
/// `/proc/PID/task/TID/schedstat`, ns); zero for a process that is gone.
pub fn cpu_time(pid: u32) -> Duration {
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return Duration::ZERO;
    };
    let ns: u64 = tasks
        .flatten()
        .filter_map(|task| {
            let text = std::fs::read_to_string(task.path().join("schedstat")).ok()?;
            text.split_whitespace().next()?.parse::<u64>().ok()
        })
        .sum();
    Duration::from_nanos(ns)
}

/// The proportional set size of `pid` in KiB (`Pss:` of `/proc/PID/smaps_rollup`): its
/// private memory plus its share of every page it maps with others (the executable's, the
/// shared memory of a run); what `n` such processes add up to. `None` for a process that is
/// gone or not readable.
pub fn pss_kib(pid: u32) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/smaps_rollup")).ok()?;
    parse_pss_kib(&text)
}

/// How many files `pid` holds open (the entries of `/proc/PID/fd`); `None` for a process
/// that is gone or not readable, or that holds none (as one that has exited and is not yet
/// reaped).
pub fn open_files(pid: u32) -> Option<usize> {
    let count = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count();
    (count > 0).then_some(count)
}

fn parse_pss_kib(smaps_rollup: &str) -> Option<u64> {
    smaps_rollup
        .lines()
        .find_map(|line| line.strip_prefix("Pss:"))
        .and_then(|rest| rest.trim().strip_suffix("kB"))
        .and_then(|kib| kib.trim().parse().ok())
}

/// True if a thread of `pid` blocks in a shared `FUTEX_WAIT` ([`crate::futex::wait`]; `std`'s
/// locks and parking use private futexes, so in a Rust process this is a wait on a word shared
/// with other processes), from `/proc/PID/task/TID/syscall`: the system call a blocked thread
/// is in and its arguments. Reading it needs the right to trace `pid` (one's own children).
pub fn blocked_in_shared_futex_wait(pid: u32) -> Result<bool, ProcError> {
    let dir = PathBuf::from(format!("/proc/{pid}/task"));
    let tasks = std::fs::read_dir(&dir).map_err(|source| ProcError::Read {
        path: dir.clone(),
        source,
    })?;
    for task in tasks.flatten() {
        let path = task.path().join("syscall");
        let text = match std::fs::read_to_string(&path) {
            Ok(text) => text,
            // A thread that ended since the directory was listed blocks in nothing (a read of
            // an ended thread's file fails with ESRCH, of a reaped one's with ENOENT).
            Err(e) if matches!(e.raw_os_error(), Some(libc::ENOENT | libc::ESRCH)) => continue,
            Err(source) => return Err(ProcError::Read { path, source }),
        };
        if is_shared_futex_wait(&text) {
            return Ok(true);
        }
    }
    Ok(false)
}

/// `nr arg0 arg1 ...` (hex arguments) of a thread in a system call; `running` or `-1 ...`
/// otherwise.
fn is_shared_futex_wait(syscall: &str) -> bool {
    let mut fields = syscall.split_whitespace();
    let nr = fields.next().and_then(|n| n.parse::<i64>().ok());
    // The first argument is the word's address, the second the operation.
    let op = fields
        .nth(1)
        .and_then(|s| s.strip_prefix("0x"))
        .and_then(|h| u64::from_str_radix(h, 16).ok());
    nr == Some(libc::SYS_futex) && op == Some(libc::FUTEX_WAIT as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stat_line_parses_with_any_command_name() {
        let line = "42 (a (b) c) S 7 42 42 0 -1 4194560 100 0 0 0 1 2 0 0 20 0 1 0 123456 9 9";
        let s = parse_stat(line).unwrap();
        assert_eq!(
            s,
            Stat {
                pid: 42,
                ppid: 7,
                comm: "a (b) c".into(),
                state: 'S',
                start: 123456,
            }
        );
        // A line cut before the start time is no stat line.
        assert_eq!(parse_stat("42 (a (b) c) S 7 42 42 0 -1"), None);
        assert_eq!(parse_stat("42 (x"), None);
        assert_eq!(parse_stat(""), None);
    }

    #[test]
    fn pss_is_read_from_its_line() {
        let text = "55d0-7ffd ---p 00000000 00:00 0 [rollup]\nRss:  1234 kB\nPss:   567 kB\nPss_Anon: 12 kB\n";
        assert_eq!(parse_pss_kib(text), Some(567));
        assert_eq!(parse_pss_kib("Rss: 1 kB\n"), None);
    }

    #[test]
    fn the_files_a_process_holds_are_counted() {
        let files: Vec<_> = (0..64)
            .map(|_| std::fs::File::open("/proc/self/status").unwrap())
            .collect();
        let held = open_files(std::process::id()).unwrap();
        drop(files);
        assert!(held >= 64, "{held}");
        assert_eq!(open_files(u32::MAX), None);
    }

    #[test]
    fn this_process_is_a_child_of_its_parent_and_has_used_the_cpu() {
        let mine = stat(std::process::id()).unwrap();
        assert!(!mine.is_gone() && !mine.is_dead());
        assert!(!cmdline(mine.pid).is_empty());
        let me = std::process::id();
        let parent = std::os::unix::process::parent_id();
        let mine = stat(me).unwrap();
        assert_eq!((mine.pid, mine.ppid), (me, parent));
        assert!(!mine.is_zombie());
        assert!(children_of(parent).unwrap().iter().any(|s| s.pid == me));
        assert!(cpu_time(me) > Duration::ZERO);
        assert!(pss_kib(me).is_some_and(|kib| kib > 0));
        assert_eq!(pss_kib(u32::MAX), None);
        assert_eq!(cpu_time(u32::MAX), Duration::ZERO);
        assert!(matches!(stat(u32::MAX), Err(ProcError::Read { .. })));
    }

    #[test]
    fn only_a_shared_wait_counts() {
        let nr = libc::SYS_futex;
        let line = |op: i32| format!("{nr} 0x7f00 0x{op:x} 0x5 0x0 0x0 0x0 0x7ffc 0x7f12");
        assert!(is_shared_futex_wait(&line(libc::FUTEX_WAIT)));
        assert!(!is_shared_futex_wait(&line(libc::FUTEX_WAKE)));
        assert!(!is_shared_futex_wait(&line(
            libc::FUTEX_WAIT_BITSET | libc::FUTEX_PRIVATE_FLAG
        )));
        assert!(!is_shared_futex_wait(&format!("{} 0x7f00 0x0", nr + 1)));
        assert!(!is_shared_futex_wait("running"));
        assert!(!is_shared_futex_wait("-1 0x7ffc 0x7f12"));
    }

    #[test]
    fn threads_that_end_while_the_tasks_are_read_are_passed_over() {
        use std::sync::Arc;
        use std::sync::atomic::{AtomicBool, Ordering};
        let stop = Arc::new(AtomicBool::new(false));
        let churn = {
            let stop = stop.clone();
            std::thread::spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    std::thread::spawn(|| {}).join().unwrap();
                }
            })
        };
        let me = std::process::id();
        for _ in 0..2000 {
            assert!(blocked_in_shared_futex_wait(me).is_ok());
        }
        stop.store(true, Ordering::Relaxed);
        churn.join().unwrap();
    }

    #[test]
    fn a_thread_blocked_on_a_word_is_seen() {
        use std::sync::Arc;
        use std::sync::atomic::{AtomicU32, Ordering};
        let word = Arc::new(AtomicU32::new(0));
        let me = std::process::id();
        let sleeper = {
            let word = word.clone();
            std::thread::spawn(move || {
                while word.load(Ordering::SeqCst) == 0 {
                    crate::futex::wait(&word, 0, Duration::from_secs(30));
                }
            })
        };
        while !blocked_in_shared_futex_wait(me).unwrap() {
            std::thread::sleep(Duration::from_millis(1));
        }
        word.store(1, Ordering::SeqCst);
        crate::futex::wake(&word, i32::MAX);
        sleeper.join().unwrap();
    }
}
