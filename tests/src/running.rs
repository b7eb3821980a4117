//! A run a test starts in the background, to look at its processes or meddle with it while it
//! goes, and then waits for, stops or kills; guarded so that a test that fails half-way leaves
//! no process and nothing in shared memory.

use std::process::{Child, Command, Stdio};

use platform::Signal;

use crate::{
    Finished, KillOnPanic, Namespace, RunProcesses, parse_report, run_command, wait_for_children,
};

/// A supervisor a test started with `spawn()`. Until it is waited for ([`Running::wait`],
/// [`Running::stop`], [`Running::kill`]) a [`KillOnPanic`] guards it: a failing test kills it
/// (its children die with it), reaps it and cleans its namespace.
#[derive(Debug)]
pub struct Running {
    // Dropped before the child: on a failure the supervisor is killed while its pipes are open.
    guard: KillOnPanic,
    child: Child,
}

impl Running {
    /// Starts `supervisor run --json` in `namespace` with [`PATIENT`](crate::PATIENT) timeouts
    /// plus `args` (as [`run_command`]), its stdout and stderr piped for the report at its end.
    pub fn start(namespace: &Namespace, args: &[&str]) -> Self {
        let mut command = run_command(namespace, args);
        command.stdout(Stdio::piped()).stderr(Stdio::piped());
        Self::spawn(command, namespace)
    }

    /// Starts `command`, a supervisor's run whose files are those of `namespace` (what the
    /// guard cleans if the test fails).
    pub fn spawn(mut command: Command, namespace: &Namespace) -> Self {
        let child = command.spawn().expect("the supervisor starts");
        Self {
            guard: KillOnPanic::new(child.id(), namespace),
            child,
        }
    }

    /// Starts the run as [`Running::start`] and waits until the plant and `n` agents are the
    /// supervisor's children ([`wait_for_children`]).
    pub fn start_with_children(
        namespace: &Namespace,
        args: &[&str],
        n: usize,
    ) -> (Self, RunProcesses) {
        Self::with_children(Self::start(namespace, args), n)
    }

    /// Starts the run with its children as [`Running::start_with_children`], then waits until
    /// each of them handles a stop request ([`RunProcesses::wait_for_stop_handlers`]): from
    /// then on a SIGINT or SIGTERM reaches the plant and every agent as a request.
    pub fn start_ready(namespace: &Namespace, args: &[&str], n: usize) -> (Self, RunProcesses) {
        let (running, processes) = Self::start_with_children(namespace, args, n);
        processes.wait_for_stop_handlers();
        (running, processes)
    }

    /// Starts `command` as [`Running::spawn`] and waits until the plant and `n` agents are the
    /// supervisor's children.
    pub fn spawn_with_children(
        command: Command,
        namespace: &Namespace,
        n: usize,
    ) -> (Self, RunProcesses) {
        Self::with_children(Self::spawn(command, namespace), n)
    }

    fn with_children(running: Self, n: usize) -> (Self, RunProcesses) {
        let processes = wait_for_children(running.pid(), n);
        (running, processes)
    }

    /// The supervisor's pid.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Waits for the run to end by itself and returns its report.
    pub fn wait(self) -> Finished {
        let Self { mut guard, child } = self;
        let output = child
            .wait_with_output()
            .expect("the supervisor is waited for");
        guard.disarm();
        parse_report(output)
    }

    /// Stops the run as Ctrl-C does (SIGINT to the supervisor) and returns its report.
    pub fn stop(self) -> Finished {
        // The pid is this test's unreaped child: it cannot have been reused.
        platform::signal::send(self.pid(), Signal::Int).expect("SIGINT reaches the supervisor");
        self.wait()
    }

    /// Kills the supervisor (SIGKILL: it has no chance to clean up) and reaps it.
    pub fn kill(self) {
        let Self {
            mut guard,
            mut child,
        } = self;
        child.kill().expect("the supervisor is killed");
        child.wait().expect("the supervisor is reaped");
        guard.disarm();
    }
}
