//! The child processes of a run: spawned from the supervisor's own executable, each in its own
//! process group (a terminal's Ctrl-C reaches only the supervisor, which stops them in order)
//! and with `PR_SET_PDEATHSIG` = SIGKILL so that none outlives a supervisor that dies, not even
//! one that is stopped (SIGSTOP) or stuck (what they leave in shared memory is removed by the
//! next run, see `sweep`). Every child is reaped; a restarted agent is a new child with the
//! same role, and the newest one of a role is its current process.

use std::ffi::OsString;
use std::io::Write as _;
use std::os::fd::AsFd as _;
use std::os::unix::fs::PermissionsExt as _;
use std::os::unix::process::CommandExt as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result};
use platform::Signal;

/// How to start one kind of child: an executable and the arguments that come before the
/// child's own.
#[derive(Debug, Clone)]
pub struct Program {
    exe: PathBuf,
    /// What the child's `argv[0]` says (`ps` shows it).
    name: OsString,
    leading_args: Vec<String>,
}

/// The plant and agent processes of a run: this very executable, as `<exe> plant ...` and
/// `<exe> agent ...` (see [`crate::main`]).
///
/// The children are started from `/proc/self/exe`, the image that is running, so that a
/// rebuild of the executable during a run never mixes two builds in one run; their `argv[0]`
/// is the executable's path.
#[derive(Debug, Clone)]
pub struct Binaries {
    pub plant: Program,
    pub agent: Program,
}

impl Program {
    /// The executable `exe` itself, with no leading arguments; refused unless it is an
    /// executable file.
    pub fn at(exe: &Path) -> Result<Self> {
        let meta = std::fs::metadata(exe)
            .with_context(|| format!("cannot use {} as an executable", exe.display()))?;
        if !meta.is_file() || meta.permissions().mode() & 0o111 == 0 {
            anyhow::bail!("{} is not an executable file", exe.display());
        }
        Ok(Self {
            exe: exe.to_path_buf(),
            name: exe.as_os_str().to_os_string(),
            leading_args: Vec::new(),
        })
    }
}

impl Binaries {
    pub fn own() -> Result<Self> {
        let name = std::env::current_exe()
            .context("cannot locate the supervisor's executable")?
            .into_os_string();
        let exe = PathBuf::from("/proc/self/exe");
        let program = |role: &str| Program {
            exe: exe.clone(),
            name: name.clone(),
            leading_args: vec![role.to_string()],
        };
        Ok(Self {
            plant: program("plant"),
            agent: program("agent"),
        })
    }
}

/// What a child is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Plant,
    /// 0-based agent label.
    Agent(usize),
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Role::Plant => f.write_str("plant"),
            Role::Agent(i) => write!(f, "agent {}", i + 1),
        }
    }
}

#[derive(Debug)]
pub struct Running {
    pub role: Role,
    pub pid: u32,
    child: Child,
    pub exit: Option<ExitStatus>,
}

/// Every child of the run.
#[derive(Debug, Default)]
pub struct Children {
    pub list: Vec<Running>,
}

/// Starts `program` with `args` and `env`, writes `stdin_text` to its stdin and closes it.
fn spawn(
    program: &Program,
    args: &[String],
    env: &[(&str, String)],
    stdin_text: &str,
) -> Result<Child> {
    let stdout_to_stderr = std::io::stderr()
        .as_fd()
        .try_clone_to_owned()
        .context("cannot duplicate stderr for a child")?;
    let mut command = Command::new(&program.exe);
    command
        .arg0(&program.name)
        .args(&program.leading_args)
        .args(args)
        .envs(env.iter().map(|(k, v)| (k, v)))
        .stdin(Stdio::piped())
        .stdout(Stdio::from(stdout_to_stderr))
        .stderr(Stdio::inherit())
        .process_group(0);
    // SIGKILL when the supervisor's main thread (which spawns every child) ends; a child whose
    // supervisor is gone before that took effect does not start.
    platform::process::die_with_parent(&mut command, Signal::Kill, None)?;
    let mut child = command
        .spawn()
        .with_context(|| format!("cannot start {}", program.name.to_string_lossy()))?;
    if let Some(mut stdin) = child.stdin.take() {
        // A child that exits at once (bad flag) closes its end: that shows in its exit status.
        stdin.write_all(stdin_text.as_bytes()).ok();
    }
    Ok(child)
}

/// Sends `signal` to `pid`, which must be an unreaped child (so that it cannot have been
/// reused); a child that has just exited cannot be signalled, and that is no error.
fn signal(pid: u32, signal: Signal) {
    platform::signal::send(pid, signal).ok();
}

impl Children {
    pub fn start(
        &mut self,
        role: Role,
        program: &Program,
        args: &[String],
        env: &[(&str, String)],
        stdin_text: &str,
    ) -> Result<u32> {
        let child =
            spawn(program, args, env, stdin_text).with_context(|| format!("starting {role}"))?;
        let pid = child.id();
        self.list.push(Running {
            role,
            pid,
            child,
            exit: None,
        });
        Ok(pid)
    }

    /// Reaps the children that exited since the last call; returns them with their pids.
    pub fn poll(&mut self) -> Vec<(Role, u32, ExitStatus)> {
        let mut exited = Vec::new();
        for c in self.list.iter_mut().filter(|c| c.exit.is_none()) {
            if let Ok(Some(status)) = c.child.try_wait() {
                c.exit = Some(status);
                exited.push((c.role, c.pid, status));
            }
        }
        exited
    }

    /// Sends `sig` to `pid` if it is one of the children and not yet reaped (so the pid cannot
    /// have been reused); false otherwise.
    pub fn signal_pid(&self, pid: u32, sig: Signal) -> bool {
        let ours = self.is_running(pid);
        if ours {
            signal(pid, sig);
        }
        ours
    }

    /// True while the child `pid` has not been reaped.
    pub fn is_running(&self, pid: u32) -> bool {
        self.list.iter().any(|c| c.pid == pid && c.exit.is_none())
    }

    pub fn get(&self, role: Role) -> Option<&Running> {
        self.list.iter().rev().find(|c| c.role == role)
    }

    pub fn agents_alive(&self) -> usize {
        self.list
            .iter()
            .filter(|c| matches!(c.role, Role::Agent(_)) && c.exit.is_none())
            .count()
    }

    pub fn signal(&self, role: Role, sig: Signal) {
        if let Some(c) = self.get(role).filter(|c| c.exit.is_none()) {
            signal(c.pid, sig);
        }
    }

    fn all_exited(&self) -> bool {
        self.list.iter().all(|c| c.exit.is_some())
    }

    /// Waits up to `grace` for every child to exit on its own, then sends SIGTERM and waits
    /// up to `grace` again, then SIGKILLs and reaps what is left.
    pub fn shutdown(&mut self, grace: Duration) {
        for sig in [None, Some(Signal::Term), Some(Signal::Kill)] {
            if let Some(sig) = sig {
                for c in self.list.iter().filter(|c| c.exit.is_none()) {
                    signal(c.pid, sig);
                    // A stopped (hung) child handles SIGTERM only once it runs again.
                    signal(c.pid, Signal::Cont);
                }
            }
            let deadline = Instant::now() + grace;
            loop {
                self.poll();
                if self.all_exited() || Instant::now() >= deadline {
                    break;
                }
                std::thread::sleep(Duration::from_millis(2));
            }
            if self.all_exited() {
                return;
            }
        }
        for c in self.list.iter_mut().filter(|c| c.exit.is_none()) {
            if let Ok(status) = c.child.wait() {
                c.exit = Some(status);
            }
        }
    }
}

impl Drop for Children {
    /// No child outlives the supervisor's run, whatever path it leaves by.
    fn drop(&mut self) {
        if !self.all_exited() {
            self.shutdown(Duration::from_millis(500));
        }
    }
}
