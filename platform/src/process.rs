//! Processes: children that die with their parent, whether a process exists, reaping by pid,
//! the CPU time of reaped children, and the calling thread's timer slack.

use std::io;
use std::os::unix::process::CommandExt as _;
use std::process::Command;
use std::time::Duration;

use thiserror::Error;

use crate::affinity::{AffinityError, CpuSet};
use crate::signal::Signal;

/// True if process `pid` exists, also when it is not this process's to signal; false for 0
/// and pids past `i32::MAX`, which name no single process.
pub fn exists(pid: u32) -> bool {
    let Ok(target) = libc::pid_t::try_from(pid) else {
        return false;
    };
    if target == 0 {
        return false;
    }
    // SAFETY: kill with signal 0 sends nothing; it only checks that the process exists and
    // may be signalled, and touches no memory of this process.
    let r = unsafe { libc::kill(target, 0) };
    r == 0 || io::Error::last_os_error().raw_os_error() != Some(libc::ESRCH)
}

/// Makes the child that `command` spawns receive `signal` when the thread that spawns it
/// exits (`PR_SET_PDEATHSIG`: the spawning *thread*, so spawn from one that lives as long as
/// the children should), and refuse to start (the spawn fails with `ESRCH`) if this process is
/// gone by the time the request takes effect. With `cpu`, the child also runs on that CPU only
/// from its first instruction. Both survive `exec`.
///
/// Between fork and exec the child makes these system calls and nothing else: it allocates
/// nothing (what it needs is built here, before the fork).
pub fn die_with_parent(
    command: &mut Command,
    signal: Signal,
    cpu: Option<usize>,
) -> Result<&mut Command, AffinityError> {
    let parent = std::process::id();
    let set = cpu.map(CpuSet::single).transpose()?;
    let number = libc::c_ulong::try_from(signal.number()).unwrap_or(libc::SIGKILL as _);
    // SAFETY: the closure runs in the forked child before exec. It calls only prctl, getppid
    // and sched_setaffinity, which are async-signal-safe system calls, reads only values moved
    // into it before the fork, and builds its errors from an errno (no allocation).
    unsafe {
        command.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, number, 0, 0, 0) != 0 {
                return Err(io::Error::last_os_error());
            }
            // The parent died before the request took effect: the child was reparented and
            // would never get the signal, so it must not start at all.
            if u32::try_from(libc::getppid()) != Ok(parent) {
                return Err(io::Error::from_raw_os_error(libc::ESRCH));
            }
            if let Some(set) = &set
                && !set.apply_raw()
            {
                return Err(io::Error::last_os_error());
            }
            Ok(())
        });
    }
    Ok(command)
}

/// The calling process could not be tied to its parent.
#[derive(Debug, Error)]
pub enum DeathSignalError {
    #[error("cannot ask for a signal when the parent exits: {0}")]
    Request(#[source] io::Error),
    #[error("the parent process {expected} is gone (the parent is now {actual})")]
    ParentGone { expected: u32, actual: u32 },
}

/// Asks the kernel to send `signal` to the calling process when its parent (the thread that
/// spawned it) exits; an error if the parent is no longer `expected_parent` (it is gone
/// already, and the signal would never come).
pub fn set_death_signal(expected_parent: u32, signal: Signal) -> Result<(), DeathSignalError> {
    let number = libc::c_ulong::try_from(signal.number()).unwrap_or(libc::SIGKILL as _);
    // SAFETY: PR_SET_PDEATHSIG takes a signal number and changes only this process's
    // attribute; no memory is passed.
    if unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, number, 0, 0, 0) } != 0 {
        return Err(DeathSignalError::Request(io::Error::last_os_error()));
    }
    let actual = std::os::unix::process::parent_id();
    if actual == expected_parent {
        Ok(())
    } else {
        Err(DeathSignalError::ParentGone {
            expected: expected_parent,
            actual,
        })
    }
}

/// A child could not be waited for.
#[derive(Debug, Error)]
#[error("cannot wait for process {pid}: {source}")]
pub struct WaitError {
    pub pid: u32,
    pub source: io::Error,
}

/// Waits for child `pid` to exit and reaps it, for a child known only by its pid (one that
/// has a [`std::process::Child`] is reaped through it).
pub fn wait_for(pid: u32) -> Result<(), WaitError> {
    let err = |source| WaitError { pid, source };
    let target = match libc::pid_t::try_from(pid) {
        Ok(p) if p > 0 => p,
        _ => return Err(err(io::Error::from_raw_os_error(libc::ECHILD))),
    };
    loop {
        // SAFETY: waitpid with a null status pointer writes nothing; it only reaps `target`.
        let r = unsafe { libc::waitpid(target, std::ptr::null_mut(), 0) };
        if r == target {
            return Ok(());
        }
        let e = io::Error::last_os_error();
        if e.kind() != io::ErrorKind::Interrupted {
            return Err(err(e));
        }
    }
}

/// The CPU time of reaped children could not be read.
#[derive(Debug, Error)]
#[error("cannot read the CPU time of reaped children: {0}")]
pub struct UsageError(#[source] pub io::Error);

/// CPU time (user + system) of the children this process reaped, and of those they reaped.
pub fn children_cpu_time() -> Result<Duration, UsageError> {
    // SAFETY: rusage is plain integers; all-zero is a valid value.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: RUSAGE_CHILDREN is a valid `who`; the call writes only `ru`.
    if unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut ru) } != 0 {
        return Err(UsageError(io::Error::last_os_error()));
    }
    let time = |t: libc::timeval| {
        Duration::from_secs(u64::try_from(t.tv_sec).unwrap_or(0))
            + Duration::from_micros(u64::try_from(t.tv_usec).unwrap_or(0))
    };
    Ok(time(ru.ru_utime) + time(ru.ru_stime))
}

/// The timer slack could not be set.
#[derive(Debug, Error)]
#[error("cannot set the timer slack: {0}")]
pub struct TimerSlackError(#[source] pub io::Error);

/// Sets the calling thread's timer slack to 1 ns (the least), so that its timed waits end
/// when asked rather than up to 50 us (the default slack) later.
pub fn precise_timers() -> Result<(), TimerSlackError> {
    // SAFETY: PR_SET_TIMERSLACK takes a value and changes only the calling thread's slack.
    if unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) } == 0 {
        Ok(())
    } else {
        Err(TimerSlackError(io::Error::last_os_error()))
    }
}

/// The thread's priority could not be lowered.
#[derive(Debug, Error)]
#[error("cannot lower the thread's priority: {0}")]
pub struct PriorityError(#[source] pub io::Error);

/// Gives the calling thread (only) the least CPU share (`SCHED_IDLE`, and nice 19 should it
/// leave that policy): it runs on what the other processes leave, for work that may lag
/// (writing a recording) beside a run's busy processes.
pub fn background_thread() -> Result<(), PriorityError> {
    // SAFETY: gettid takes nothing and returns the calling thread's id.
    let raw_tid = unsafe { libc::gettid() };
    let tid =
        libc::id_t::try_from(raw_tid).map_err(|_| PriorityError(io::Error::other("bad tid")))?;
    // SAFETY: on Linux PRIO_PROCESS with a thread id changes that one thread's nice value; it
    // reads and writes no memory of ours.
    if unsafe { libc::setpriority(libc::PRIO_PROCESS, tid, 19) } != 0 {
        return Err(PriorityError(io::Error::last_os_error()));
    }
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: `param` is a valid sched_param that outlives the call, which only reads it;
    // SCHED_IDLE with priority 0 is always permitted and changes only thread `tid`.
    if unsafe { libc::sched_setscheduler(raw_tid, libc::SCHED_IDLE, &param) } == 0 {
        Ok(())
    } else {
        Err(PriorityError(io::Error::last_os_error()))
    }
}

/// Gives the calling thread (only) nice 19 under the normal policy: a small but steady share
/// of the CPU beside busy processes, for work that may lag but should not stop (a live view
/// of a lockstep run, whose processes leave no idle CPU for a `SCHED_IDLE` thread).
pub fn low_priority_thread() -> Result<(), PriorityError> {
    // SAFETY: gettid takes nothing and returns the calling thread's id.
    let raw_tid = unsafe { libc::gettid() };
    let tid =
        libc::id_t::try_from(raw_tid).map_err(|_| PriorityError(io::Error::other("bad tid")))?;
    // SAFETY: on Linux PRIO_PROCESS with a thread id changes that one thread's nice value; it
    // reads and writes no memory of ours.
    if unsafe { libc::setpriority(libc::PRIO_PROCESS, tid, 19) } == 0 {
        Ok(())
    } else {
        Err(PriorityError(io::Error::last_os_error()))
    }
}

/// The nice value could not be set.
#[derive(Debug, Error)]
#[error("cannot set the nice value to {nice}: {source}")]
pub struct NiceError {
    pub nice: i32,
    #[source]
    pub source: io::Error,
}

/// Sets the calling process's nice value (-20, the most favoured, to 19). Lowering it below
/// the current one needs `CAP_SYS_NICE` (root); raising it is always allowed.
pub fn set_nice(nice: i32) -> Result<(), NiceError> {
    // SAFETY: setpriority takes plain values (who = 0: this process) and touches no memory.
    if unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, nice) } == 0 {
        Ok(())
    } else {
        Err(NiceError {
            nice,
            source: io::Error::last_os_error(),
        })
    }
}

/// The calling process's nice value.
pub fn nice() -> i32 {
    // SAFETY: getpriority takes plain values and touches no memory; -1 is a valid result, and
    // the call cannot fail for this process.
    unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) }
}

/// The calling thread's table of open files could not be made its own.
#[derive(Debug, Error)]
#[error("cannot give the thread a table of open files of its own: {0}")]
pub struct UnshareFilesError(#[source] pub io::Error);

/// Gives the calling thread (only) a table of open files of its own: a copy of the process's
/// table as it is now. Files the other threads open or close from then on are not in it, and
/// files it opens are not in theirs. A child it starts copies this table, not the process's:
/// a thread that starts children early keeps their start cheap however many files the
/// process opens later.
pub fn unshare_open_files() -> Result<(), UnshareFilesError> {
    // SAFETY: unshare(CLONE_FILES) takes a flag and touches no memory; it replaces only the
    // calling thread's file table, with a copy in which every descriptor stays valid.
    if unsafe { libc::unshare(libc::CLONE_FILES) } == 0 {
        Ok(())
    } else {
        Err(UnshareFilesError(io::Error::last_os_error()))
    }
}

/// How many files the calling process may hold open: the soft and the hard limit
/// (`RLIMIT_NOFILE`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OpenFilesLimit {
    pub soft: u64,
    pub hard: u64,
}

/// The open-files limit could not be read or raised.
#[derive(Debug, Error)]
#[error("cannot {what} the open-files limit: {source}")]
pub struct OpenFilesLimitError {
    pub what: &'static str,
    #[source]
    pub source: io::Error,
}

/// The calling process's open-files limit.
pub fn open_files_limit() -> Result<OpenFilesLimit, OpenFilesLimitError> {
    let mut limit = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes one `rlimit` into the valid, exclusively borrowed `limit`.
    if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut limit) } != 0 {
        return Err(OpenFilesLimitError {
            what: "read",
            source: io::Error::last_os_error(),
        });
    }
    Ok(OpenFilesLimit {
        soft: limit.rlim_cur,
        hard: limit.rlim_max,
    })
}

/// Raises the calling process's soft open-files limit to its hard limit (which any process may
/// do) and returns the limit now in force; the processes it starts later inherit it.
pub fn raise_open_files_limit() -> Result<OpenFilesLimit, OpenFilesLimitError> {
    let limit = open_files_limit()?;
    if limit.soft >= limit.hard {
        return Ok(limit);
    }
    let raised = libc::rlimit {
        rlim_cur: limit.hard,
        rlim_max: limit.hard,
    };
    // SAFETY: setrlimit reads one valid `rlimit`; a soft limit up to the hard one is allowed
    // to every process.
    if unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &raised) } != 0 {
        return Err(OpenFilesLimitError {
            what: "raise",
            source: io::Error::last_os_error(),
        });
    }
    open_files_limit()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_open_files_limit_is_raised_to_the_hard_one() {
        let before = open_files_limit().unwrap();
        assert!(before.hard > 64, "a hard limit of {} files", before.hard);
        // One below the hard limit: the process-wide change leaves the other tests' files
        // alone.
        let lowered = libc::rlimit {
            rlim_cur: before.hard - 1,
            rlim_max: before.hard,
        };
        // SAFETY: setrlimit reads one valid `rlimit`, whose soft limit is below the hard one.
        assert_eq!(unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &lowered) }, 0);
        assert_eq!(open_files_limit().unwrap().soft, before.hard - 1);
        let raised = raise_open_files_limit().unwrap();
        assert_eq!(
            raised,
            OpenFilesLimit {
                soft: before.hard,
                hard: before.hard
            }
        );
    }

    #[test]
    fn a_background_thread_is_sched_idle_at_nice_19_and_the_others_keep_theirs() {
        // (nice, policy): fields 19 and 41 of /proc/PID/task/TID/stat.
        let nice_and_policy = |tid: libc::pid_t| {
            let stat = std::fs::read_to_string(format!("/proc/self/task/{tid}/stat")).unwrap();
            let after: Vec<&str> = stat[stat.rfind(')').unwrap() + 2..].split(' ').collect();
            (
                after[16].parse::<i64>().unwrap(),
                after[38].parse::<i32>().unwrap(),
            )
        };
        // SAFETY: gettid takes nothing.
        let main = unsafe { libc::gettid() };
        let before = nice_and_policy(main);
        let worker = std::thread::spawn(move || {
            background_thread().unwrap();
            // SAFETY: gettid takes nothing.
            nice_and_policy(unsafe { libc::gettid() })
        });
        assert_eq!(worker.join().unwrap(), (19, libc::SCHED_IDLE));
        assert_eq!(nice_and_policy(main), before);
    }
    #[test]
    fn a_process_may_always_lower_its_priority() {
        let child = std::thread::spawn(|| {
            // On Linux the nice value is the calling thread's: this thread's only. Undone
            // only where allowed (root).
            let before = nice();
            set_nice(before + 1).unwrap();
            let after = nice();
            set_nice(before).ok();
            (before, after)
        });
        let (before, after) = child.join().unwrap();
        assert_eq!(after, before + 1);
    }

    #[test]
    fn a_thread_with_its_own_file_table_does_not_see_files_opened_later() {
        use std::os::fd::AsRawFd as _;
        use std::os::unix::fs::MetadataExt as _;
        /// The inode that descriptor `fd` of the calling thread's table names, if any.
        fn inode_of(fd: i32) -> Option<u64> {
            // SAFETY: an all-zero stat is a valid value of the plain C struct.
            let mut st: libc::stat = unsafe { std::mem::zeroed() };
            // SAFETY: fstat writes only into `st`, which lives across the call.
            (unsafe { libc::fstat(fd, &mut st) } == 0).then_some(st.st_ino)
        }
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (fd_tx, fd_rx) = std::sync::mpsc::channel::<i32>();
        let own = std::thread::spawn(move || {
            unshare_open_files().unwrap();
            ready_tx.send(()).unwrap();
            inode_of(fd_rx.recv().unwrap())
        });
        ready_rx.recv().unwrap();
        let path = std::env::temp_dir().join(format!("platform_unshare_{}", std::process::id()));
        let file = std::fs::File::create(&path).unwrap();
        let inode = file.metadata().unwrap().ino();
        assert_eq!(inode_of(file.as_raw_fd()), Some(inode));
        fd_tx.send(file.as_raw_fd()).unwrap();
        let seen = own.join().unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_ne!(
            seen,
            Some(inode),
            "the file opened later is not in the thread's table"
        );
    }

    #[test]
    fn this_process_exists_and_no_pid_past_the_limit_does() {
        assert!(exists(std::process::id()));
        assert!(!exists(0));
        assert!(!exists(u32::MAX));
        // Above the largest pid_max (2^22).
        assert!(!exists((1 << 22) + 1));
    }

    #[test]
    fn a_child_tied_to_its_parent_starts_pinned_and_is_reaped_by_pid() {
        let cpu = *crate::affinity::allowed_cpus().unwrap().last().unwrap();
        let mut command = Command::new("sh");
        command.args(["-c", "grep Cpus_allowed_list /proc/self/status"]);
        let output = die_with_parent(&mut command, Signal::Kill, Some(cpu))
            .unwrap()
            .output()
            .unwrap();
        assert!(output.status.success(), "{output:?}");
        let text = String::from_utf8_lossy(&output.stdout);
        assert_eq!(text.split_whitespace().last(), Some(&*cpu.to_string()));

        let child = die_with_parent(Command::new("sleep").arg("30"), Signal::Kill, None)
            .unwrap()
            .spawn()
            .unwrap();
        let pid = child.id();
        // The child stays unreaped (its `Child` is not waited for): the pid is still ours.
        crate::signal::send(pid, Signal::Kill).unwrap();
        wait_for(pid).unwrap();
        let again = wait_for(pid).unwrap_err();
        assert_eq!(
            again.source.raw_os_error(),
            Some(libc::ECHILD),
            "reaped already"
        );
        drop(child);
    }

    #[test]
    fn a_child_that_cannot_be_pinned_does_not_start() {
        let mut command = Command::new("true");
        let err = die_with_parent(&mut command, Signal::Kill, Some(CpuSet::MAX));
        assert!(matches!(err, Err(AffinityError::OutOfRange { .. })));
    }

    #[test]
    fn reaped_children_have_used_cpu_time_and_timers_can_be_precise() {
        let before = children_cpu_time().unwrap();
        let status = Command::new("sh")
            .args(["-c", "i=0; while [ $i -lt 20000 ]; do i=$((i+1)); done"])
            .status()
            .unwrap();
        assert!(status.success());
        assert!(children_cpu_time().unwrap() > before);
        precise_timers().unwrap();
    }
}
