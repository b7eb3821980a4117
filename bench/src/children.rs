//! Agent processes of one run: spawned from an executable, always reaped.
//!
//! Dropping a [`Children`] kills (by pid, SIGKILL) and reaps every child still running, so an
//! error anywhere in a run leaves no process behind.

use std::ffi::OsString;
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use platform::Signal;
use platform::affinity::AffinityError;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ChildError {
    #[error("cannot start {exe}: {source}")]
    Spawn { exe: String, source: std::io::Error },
    #[error("cannot start {exe} pinned: {source}")]
    Pin { exe: String, source: AffinityError },
    #[error("agent process {pid} did not exit within {timeout:?}; killed")]
    Stuck { pid: u32, timeout: Duration },
    #[error("agent process {pid} failed: {status}")]
    Failed { pid: u32, status: ExitStatus },
    #[error("waiting for process {pid}: {source}")]
    Wait { pid: u32, source: std::io::Error },
}

/// The processes of one run.
#[derive(Debug)]
pub struct Children {
    kids: Vec<Child>,
    death_signal: Signal,
    env: Vec<(OsString, OsString)>,
}

impl Default for Children {
    fn default() -> Self {
        Self::new()
    }
}

impl Children {
    /// Children that get SIGKILL if the bench dies.
    pub fn new() -> Self {
        Self::with_death_signal(Signal::Kill)
    }

    /// Children that get `signal` if the bench dies (SIGTERM for processes that clean up
    /// after themselves).
    pub fn with_death_signal(signal: Signal) -> Self {
        Self {
            kids: Vec::new(),
            death_signal: signal,
            env: Vec::new(),
        }
    }

    /// Sets an environment variable for the children started from now on.
    pub fn set_env(&mut self, key: impl Into<OsString>, value: impl Into<OsString>) {
        self.env.push((key.into(), value.into()));
    }

    /// Starts `exe args...` with stdin and stdout closed and stderr inherited.
    pub fn spawn<I, S>(&mut self, exe: &Path, args: I) -> Result<u32, ChildError>
    where
        I: IntoIterator<Item = S>,
        S: Into<OsString>,
    {
        self.spawn_to(exe, args, Stdio::null())
    }

    /// [`Children::spawn`], the child pinned to `cpu` (if any) from its first instruction.
    pub fn spawn_on<I, S>(
        &mut self,
        exe: &Path,
        args: I,
        cpu: Option<usize>,
    ) -> Result<u32, ChildError>
    where
        I: IntoIterator<Item = S>,
        S: Into<OsString>,
    {
        self.spawn_impl(exe, args, Stdio::null(), cpu)
    }

    /// Starts `exe args...` with stdin closed, stdout to `stdout` and stderr inherited.
    pub fn spawn_to<I, S>(
        &mut self,
        exe: &Path,
        args: I,
        stdout: impl Into<Stdio>,
    ) -> Result<u32, ChildError>
    where
        I: IntoIterator<Item = S>,
        S: Into<OsString>,
    {
        self.spawn_impl(exe, args, stdout, None)
    }

    fn spawn_impl<I, S>(
        &mut self,
        exe: &Path,
        args: I,
        stdout: impl Into<Stdio>,
        cpu: Option<usize>,
    ) -> Result<u32, ChildError>
    where
        I: IntoIterator<Item = S>,
        S: Into<OsString>,
    {
        let args: Vec<OsString> = args.into_iter().map(Into::into).collect();
        let mut command = Command::new(exe);
        // The death signal fires when the spawning thread (the bench's main thread) exits.
        platform::process::die_with_parent(&mut command, self.death_signal, cpu).map_err(
            |source| ChildError::Pin {
                exe: exe.display().to_string(),
                source,
            },
        )?;
        let child = command
            .envs(self.env.iter().map(|(k, v)| (k, v)))
            .args(&args)
            .stdin(Stdio::null())
            .stdout(stdout)
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|source| ChildError::Spawn {
                exe: exe.display().to_string(),
                source,
            })?;
        let pid = child.id();
        self.kids.push(child);
        Ok(pid)
    }

    /// Number of children started.
    pub fn len(&self) -> usize {
        self.kids.len()
    }

    pub fn is_empty(&self) -> bool {
        self.kids.is_empty()
    }

    /// Pids of the children.
    pub fn pids(&self) -> Vec<u32> {
        self.kids.iter().map(Child::id).collect()
    }

    /// The exit status of child `index` (in spawn order) if it has exited; it is reaped then.
    pub fn exited(&mut self, index: usize) -> Option<ExitStatus> {
        self.kids
            .get_mut(index)
            .and_then(|c| c.try_wait().ok().flatten())
    }

    /// Asks every child still running to stop (SIGTERM, by pid).
    pub fn terminate(&mut self) {
        for child in &mut self.kids {
            if matches!(child.try_wait(), Ok(None)) {
                // Our own unreaped child: the pid cannot have been reused. One that has just
                // exited cannot be signalled, and needs not be.
                platform::signal::send(child.id(), Signal::Term).ok();
            }
        }
    }

    /// True if any child has exited already (it is reaped then; see [`Children::wait_all`]).
    pub fn any_exited(&mut self) -> bool {
        self.kids
            .iter_mut()
            .any(|c| matches!(c.try_wait(), Ok(Some(_))))
    }

    /// Waits for every child to exit (they have been told to); a child still running after
    /// `timeout` is killed. Every child is reaped; the first problem is returned.
    pub fn wait_all(mut self, timeout: Duration) -> Result<(), ChildError> {
        let deadline = Instant::now() + timeout;
        let mut first: Option<ChildError> = None;
        for mut child in std::mem::take(&mut self.kids) {
            let pid = child.id();
            let outcome = loop {
                match child.try_wait() {
                    Ok(Some(status)) if status.success() => break Ok(()),
                    Ok(Some(status)) => break Err(ChildError::Failed { pid, status }),
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(1));
                    }
                    Ok(None) => {
                        child.kill().ok();
                        child.wait().ok();
                        break Err(ChildError::Stuck { pid, timeout });
                    }
                    Err(source) => {
                        child.kill().ok();
                        child.wait().ok();
                        break Err(ChildError::Wait { pid, source });
                    }
                }
            };
            if let Err(e) = outcome {
                first.get_or_insert(e);
            }
        }
        first.map_or(Ok(()), Err)
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for child in &mut self.kids {
            if matches!(child.try_wait(), Ok(None)) {
                child.kill().ok();
            }
            child.wait().ok();
        }
    }
}
