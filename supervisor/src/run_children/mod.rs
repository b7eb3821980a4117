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
use std::process::{Child, ChildStdin, ChildStdout, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result};
use platform::Signal;
use platform::exits::ExitWatch;

pub mod controller;
mod spawner;
use spawner::Spawner;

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
    /// `exe` (found on the `PATH` when it names no directory) with `leading_args` before the
    /// agent's own.
    pub fn with_args(exe: &Path, leading_args: Vec<String>) -> Self {
        Self {
            exe: exe.to_path_buf(),
            name: exe.as_os_str().to_os_string(),
            leading_args,
        }
    }

    /// A command that runs this program, its leading arguments given, the rest to add.
    pub fn command(&self) -> Command {
        let mut command = Command::new(&self.exe);
        command.arg0(&self.name).args(&self.leading_args);
        command
    }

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
    /// A spare agent process, not yet assigned.
    Spare,
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Role::Plant => f.write_str("plant"),
            Role::Agent(i) => write!(f, "agent {}", i + 1),
            Role::Spare => f.write_str("a spare agent"),
        }
    }
}

#[derive(Debug)]
pub struct Running {
    pub role: Role,
    pub pid: u32,
    child: Child,
    pub exit: Option<ExitStatus>,
    /// A spare's stdin, held open for its assignment.
    stdin: Option<ChildStdin>,
}

/// Every child of the run.
#[derive(Debug)]
pub struct Children {
    pub list: Vec<Running>,
    /// Every unreaped child's pidfd, to learn of its exit at once; `None` where pidfds are not
    /// available (then exits are found by polling every child).
    exits: Option<ExitWatch>,
    /// Children the watch reported exited, not yet reaped.
    exited: Vec<u32>,
    /// Starts the plant and the agents; dropped after every child is reaped (the fields drop
    /// after [`Children`]'s `drop`).
    spawner: Spawner,
    /// Environment every child started from now on gets.
    common_env: Vec<(&'static str, String)>,
}

impl Default for Children {
    fn default() -> Self {
        let exits = ExitWatch::new()
            .map_err(|e| eprintln!("warning: {e}; children are polled for their exits instead"))
            .ok();
        Self {
            list: Vec::new(),
            exits,
            exited: Vec::new(),
            spawner: Spawner::start(),
            common_env: Vec::new(),
        }
    }
}

/// How a child's stdin and stdout are wired.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Wiring {
    /// The text on stdin, then its end; stdout to the supervisor's stderr.
    Plain,
    /// A spare: stdin stays open after the text, stdout is a pipe to the supervisor.
    Spare,
}

/// The CPUs the children spread over ([`wire::affinity::CPU_SET_VAR`]), once the supervisor
/// runs pinned ([`spread_children_over`]).
static CHILD_CPUS: std::sync::OnceLock<String> = std::sync::OnceLock::new();

/// The children spread over `cpus` (the supervisor's own set before it pinned itself), not
/// over the one CPU they start on.
pub fn spread_children_over(cpus: &[usize]) {
    CHILD_CPUS.set(wire::affinity::cpu_set_value(cpus)).ok();
}

/// Open files a run of `n` agents takes in its busiest process (the plant, which holds every
/// agent's command board: 6 per agent at n = 1024, 3 more with spares, whose next boards it
/// opens ahead), with room for the rest.
fn open_files_needed(n: usize, spares: usize) -> u64 {
    let per_agent = if spares > 0 { 9 } else { 6 };
    (n as u64) * per_agent + 256
}

/// Raises the open-files limit that the supervisor and its children share to the hard limit:
/// a common soft limit of 1024 is too low for a run of a few hundred agents, whose ports then
/// fail to open. Says so when even the hard limit may be too low for `n` agents.
pub fn raise_open_files(n: usize, spares: usize) {
    let needed = open_files_needed(n, spares);
    match platform::process::raise_open_files_limit() {
        Ok(limit) if limit.soft < needed => eprintln!(
            "warning: {n} agents need about {needed} open files, and a process of this run may \
             hold {} (the hard limit, `ulimit -Hn`): ports may fail to open",
            limit.soft
        ),
        Ok(_) => {}
        Err(e) => eprintln!("warning: {e}"),
    }
}

/// The placement every child is told (`FORMATION_CPU_PIN`), once the run has chosen it.
static CHILD_PLACEMENT: std::sync::OnceLock<wire::affinity::Placement> = std::sync::OnceLock::new();

/// Every child started from now on places itself as `placement` says.
pub fn place_children(placement: wire::affinity::Placement) {
    CHILD_PLACEMENT.set(placement).ok();
}

/// The CPU a child of `role` places itself on in a run in `namespace` (as the child computes
/// it from `FORMATION_CPU_PIN` and the CPUs it is given), so that it can be started there:
/// a child started on the supervisor's CPU ran there until it had read its scenario and
/// placed itself, beside the processes of that CPU. `None`: not placed, or not yet chosen.
pub fn placed_cpu(role: wire::affinity::Role, namespace: &wire::Namespace) -> Option<usize> {
    let placement = *CHILD_PLACEMENT.get()?;
    let cpus: Vec<usize> = CHILD_CPUS
        .get()?
        .split(',')
        .map(|c| c.parse().ok())
        .collect::<Option<_>>()?;
    wire::affinity::placed_cpu_of_run(placement, role, &cpus, namespace)
}

/// The command that starts `program` with `args` and the environment of `envs`, its stdio not
/// yet wired.
fn command(program: &Program, args: &[String], envs: &[&[(&str, String)]]) -> Command {
    let mut command = Command::new(&program.exe);
    if let Some(cpus) = CHILD_CPUS.get() {
        command.env(wire::affinity::CPU_SET_VAR, cpus);
    }
    if let Some(placement) = CHILD_PLACEMENT.get() {
        command.env(wire::affinity::ENV, placement.name());
    }
    if let Some(tunables) = wire::env::child_tunables() {
        command.env(wire::env::GLIBC_TUNABLES_VAR, tunables);
    }
    command
        .arg0(&program.name)
        .args(&program.leading_args)
        .args(args)
        .envs(envs.iter().flat_map(|env| env.iter().map(|(k, v)| (k, v))))
        .process_group(0)
        // The child asks for SIGKILL when the thread that starts it ends, and does not run if
        // the supervisor is gone by then (`wire::parent`).
        .env(wire::parent::PARENT_VAR, wire::parent::var_value());
    command
}

/// Starts `command` from the calling thread, its stdin and stdout wired as `wiring` says,
/// writes `stdin_text` to its stdin (and closes it, unless it is a spare's).
fn start_here(
    mut command: Command,
    name: &std::ffi::OsStr,
    wiring: Wiring,
    stdin_text: &[u8],
    cpu: Option<usize>,
) -> Result<Child> {
    let stdout = match wiring {
        Wiring::Plain => Stdio::from(
            std::io::stderr()
                .as_fd()
                .try_clone_to_owned()
                .context("cannot duplicate stderr for a child")?,
        ),
        Wiring::Spare => Stdio::piped(),
    };
    command
        .stdin(Stdio::piped())
        .stdout(stdout)
        .stderr(Stdio::inherit());
    // Nothing runs between fork and exec, so that the child is started with `posix_spawn`: a
    // `fork` copied the supervisor's thousands of mappings for every child. The child starts
    // on `cpu` from its first instruction: it takes the CPU set of the thread that starts it.
    let pin = platform::affinity::ThreadPin::new(cpu)
        .context("cannot pin the supervisor's thread for a child's start")?;
    let child = command.spawn();
    drop(pin);
    let mut child = child.with_context(|| format!("cannot start {}", name.to_string_lossy()))?;
    if let Some(stdin) = child.stdin.as_mut() {
        // A child that exits at once (bad flag) closes its end: that shows in its exit status.
        stdin.write_all(stdin_text).ok();
    }
    if wiring == Wiring::Plain {
        child.stdin = None;
    }
    Ok(child)
}

/// Sends `signal` to `pid`, which must be an unreaped child (so that it cannot have been
/// reused); a child that has just exited cannot be signalled, and that is no error.
fn signal(pid: u32, signal: Signal) {
    platform::signal::send(pid, signal).ok();
}

impl Children {
    /// Every child started from now on gets `var` set to `value`.
    pub fn set_env(&mut self, var: &'static str, value: String) {
        self.common_env.retain(|(v, _)| *v != var);
        self.common_env.push((var, value));
    }

    /// Starts `role` as `program` with `args` and `env`, `stdin_text` on its stdin; on `cpu`
    /// only from its first instruction if given ([`placed_cpu`]).
    pub fn start(
        &mut self,
        role: Role,
        program: &Program,
        args: &[String],
        env: &[(&str, String)],
        stdin_text: &str,
        cpu: Option<usize>,
    ) -> Result<u32> {
        let child = self
            .spawner
            .start_child(
                command(program, args, &[&self.common_env[..], env]),
                &program.name,
                stdin_text.as_bytes(),
                cpu,
            )
            .with_context(|| format!("starting {role}"))?;
        Ok(self.add(role, child))
    }

    /// Starts a spare, on `cpu` only from its first instruction if given
    /// ([`wire::affinity::off_plant_cpu`]): `stdin_text` and [`wire::spare::SCENARIO_END`] go to
    /// its stdin, which stays open for [`Children::assign`]; returns its pid and its stdout.
    pub fn start_spare(
        &mut self,
        program: &Program,
        args: &[String],
        stdin_text: &str,
        cpu: Option<usize>,
    ) -> Result<(u32, Option<ChildStdout>)> {
        let mut text = stdin_text.as_bytes().to_vec();
        text.push(wire::spare::SCENARIO_END);
        // From this thread: the pipes it keeps must be files of the loop's table.
        let mut child = start_here(
            command(program, args, &[&self.common_env[..]]),
            &program.name,
            Wiring::Spare,
            &text,
            cpu,
        )
        .with_context(|| format!("starting {}", Role::Spare))?;
        let stdout = child.stdout.take();
        let stdin = child.stdin.take();
        let pid = self.add(Role::Spare, child);
        if let Some(c) = self.list.last_mut() {
            c.stdin = stdin;
        }
        Ok((pid, stdout))
    }

    fn add(&mut self, role: Role, child: Child) -> u32 {
        let pid = child.id();
        if let Some(watch) = &mut self.exits
            && let Err(e) = watch.add(pid)
        {
            eprintln!("warning: {e}; children are polled for their exits instead");
            self.exits = None;
        }
        self.list.push(Running {
            role,
            pid,
            child,
            exit: None,
            stdin: None,
        });
        pid
    }

    /// Tells the running spare `pid` its assignment (`line`, then the end of its stdin) and
    /// makes it `role`.
    pub fn assign(&mut self, pid: u32, role: Role, line: &str) -> Result<()> {
        let c = self
            .list
            .iter_mut()
            .find(|c| c.pid == pid && c.exit.is_none() && c.role == Role::Spare)
            .with_context(|| format!("no spare with pid {pid}"))?;
        let mut stdin = c
            .stdin
            .take()
            .with_context(|| format!("the spare {pid} has no stdin"))?;
        stdin
            .write_all(line.as_bytes())
            .and_then(|()| stdin.flush())
            .with_context(|| format!("cannot assign the spare {pid}"))?;
        c.role = role;
        Ok(())
    }

    /// Ends the stdin of every spare not assigned: each exits on its own.
    pub fn release_spares(&mut self) {
        for c in &mut self.list {
            c.stdin = None;
        }
    }

    /// True if the children's exits are watched (pidfds): [`Children::wait_for_exit`] then
    /// wakes at an exit, and [`Children::poll_exited`] reaps exactly the children that exited.
    pub fn exits_watched(&self) -> bool {
        self.exits.is_some()
    }

    /// Waits up to `timeout` for a child to exit (sleeps without a watch); true if one did.
    pub fn wait_for_exit(&mut self, timeout: Duration) -> bool {
        let Some(watch) = &self.exits else {
            std::thread::sleep(timeout);
            return false;
        };
        match watch.wait(timeout) {
            Ok(pids) => {
                let any = !pids.is_empty();
                self.exited.extend(pids);
                any
            }
            Err(e) => {
                eprintln!("warning: {e}; children are polled for their exits instead");
                self.exits = None;
                false
            }
        }
    }

    /// Reaps the children the watch reported exited (every child without a watch); returns
    /// them with their pids.
    pub fn poll_exited(&mut self) -> Vec<(Role, u32, ExitStatus)> {
        if self.exits.is_none() {
            return self.poll();
        }
        let pids = std::mem::take(&mut self.exited);
        let mut exited = Vec::new();
        for pid in pids {
            if let Some(c) = self
                .list
                .iter_mut()
                .find(|c| c.pid == pid && c.exit.is_none())
                && let Ok(Some(status)) = c.child.try_wait()
            {
                c.exit = Some(status);
                exited.push((c.role, c.pid, status));
            }
        }
        self.unwatch(&exited);
        exited
    }

    /// Reaps every child that exited since the last call; returns them with their pids.
    pub fn poll(&mut self) -> Vec<(Role, u32, ExitStatus)> {
        let mut exited = Vec::new();
        for c in self.list.iter_mut().filter(|c| c.exit.is_none()) {
            if let Ok(Some(status)) = c.child.try_wait() {
                c.exit = Some(status);
                exited.push((c.role, c.pid, status));
            }
        }
        self.unwatch(&exited);
        exited
    }

    /// Reaped children leave the watch (their pids may be reused).
    fn unwatch(&mut self, reaped: &[(Role, u32, ExitStatus)]) {
        if let Some(watch) = &mut self.exits {
            for (_, pid, _) in reaped {
                watch.remove(*pid);
            }
            self.exited
                .retain(|p| !reaped.iter().any(|(_, r, _)| r == p));
        }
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
        self.release_spares();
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
                if let Some(watch) = &mut self.exits {
                    watch.remove(c.pid);
                }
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
