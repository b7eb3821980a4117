//! The spare agent processes as the supervision loop handles them: started and refilled in
//! the background, told when they are ready (a thread per spare reads its stdout), handed a
//! dead agent's id, released at the end. Which spare and when is [`super::spares`]'.

use std::io::BufRead as _;
use std::process::{ChildStdout, ExitStatus};
use std::time::{Duration, Instant};

use wire::spare::{Assignment, READY};

use super::Supervisor;
use super::spares::Handoff;
use crate::run_children::Role;

impl Supervisor<'_> {
    /// Starts spares until the pool has its target (one per call: each start holds the loop
    /// for a fork and an exec, and a death in between is handled first).
    pub(super) fn refill_spares(&mut self) {
        if self.spares.to_start() == 0 {
            return;
        }
        let args = self.command_lines().spare();
        // Off the plant's CPU (a bad placement was refused at the start of the run).
        let cpu = wire::affinity::off_plant_cpu(self.namespace).ok().flatten();
        match self
            .children
            .start_spare(&self.binaries.agent, &args, &self.scenario_text, cpu)
        {
            Ok((pid, stdout)) => {
                self.spares.started(pid, super::now_ns());
                if let Some(stdout) = stdout {
                    self.listen_for_ready(pid, stdout);
                }
            }
            Err(e) => {
                eprintln!("warning: cannot start a spare agent: {e:#}");
                // Counted like a spare that died before joining: a few in a row stop the refills.
                self.spares.started(0, 0);
                self.spares.exited(0);
            }
        }
    }

    /// A thread reads the spare's stdout: its `ready` is sent to the loop, anything else is
    /// passed on to stderr (where an agent's stdout goes).
    fn listen_for_ready(&self, pid: u32, stdout: ChildStdout) {
        let ready = self.spare_ready_tx.clone();
        let spawned = std::thread::Builder::new()
            .name(format!("spare-{pid}"))
            .spawn(move || {
                for line in std::io::BufReader::new(stdout).lines() {
                    let Ok(line) = line else { break };
                    if line == READY {
                        ready.send(pid).ok();
                    } else {
                        eprintln!("{line}");
                    }
                }
            });
        if let Err(e) = spawned {
            eprintln!("warning: cannot watch the spare {pid}: {e}");
        }
    }

    /// Takes the spares' ready messages, and kills the spares not ready `startup_timeout_ms`
    /// after their start.
    pub(super) fn take_ready_spares(&mut self) {
        while let Ok(pid) = self.spare_ready.try_recv() {
            self.spares.ready(pid);
        }
        let timeout = self.config.timeouts.startup_ns;
        for pid in self.spares.overdue(super::now_ns(), timeout) {
            eprintln!("warning: a spare agent (pid {pid}) was not ready in time; killing it");
            self.children.signal_pid(pid, platform::Signal::Kill);
        }
    }

    /// An idle spare exited (an assigned one is an agent and handled as one).
    pub(super) fn spare_exited(&mut self, pid: u32, status: ExitStatus) {
        if self.spares.exited(pid) {
            self.dead_nodes.died();
            if !self.ending {
                eprintln!("warning: a spare agent (pid {pid}) exited while it waited: {status}");
                if self.spares.gave_up() {
                    eprintln!(
                        "warning: no more spare agents are started: {} in a row exited before \
                         they were ready",
                        super::spares::FAILED_STARTS_LIMIT
                    );
                }
            }
        }
    }

    /// The end of the run: the idle spares are told there is nothing to take over.
    pub(super) fn release_spares(&mut self) {
        self.spares.release_all();
        self.children.release_spares();
    }

    /// Agent `i` (its new incarnation and token in its slot, the roster published) is handed
    /// to a spare if the pool has one; returns the pid of the spare that took it, or `None`:
    /// start a new process.
    pub(super) fn hand_to_spare(&mut self, i: usize) -> Option<u32> {
        let Handoff::Spare { pid, .. } = self.spares.handoff() else {
            return None;
        };
        let slot = &self.agents[i];
        let assignment = Assignment {
            agent: i,
            incarnation: slot.incarnation,
            token: slot.token,
        };
        match self
            .children
            .assign(pid, Role::Agent(i), &assignment.line())
        {
            Ok(()) => {
                self.handed_over = Some(Instant::now());
                Some(pid)
            }
            Err(e) => {
                // It died in between: its exit is handled as a spare's.
                eprintln!("warning: {e:#}; starting agent {} afresh", i + 1);
                self.spares.handoff_failed();
                None
            }
        }
    }
}

/// How long after a handover the supervisor's heavy work may wait for the agent's first
/// answer at most (a spare answers within a few ticks; one that does not is handled by its
/// liveness like any agent).
pub(super) const HANDOVER_QUIET: Duration = Duration::from_millis(20);

/// Whether the supervisor holds back its heavy work at `now`: a spare was handed an agent at
/// `handed_over`, less than [`HANDOVER_QUIET`] ago, and an agent has yet to recover.
pub(super) fn handing_over(handed_over: Option<Instant>, now: Instant, recovering: bool) -> bool {
    recovering && handed_over.is_some_and(|at| now.saturating_duration_since(at) < HANDOVER_QUIET)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heavy_work_waits_for_a_handover_until_the_agent_answers_or_the_quiet_ends() {
        let t0 = Instant::now();
        let ms = |ms| t0 + Duration::from_millis(ms);
        assert!(!handing_over(None, ms(0), true), "no handover yet");
        assert!(handing_over(Some(t0), ms(1), true));
        assert!(!handing_over(Some(t0), ms(1), false), "recovered");
        assert!(!handing_over(Some(t0), ms(20), true), "quiet over");
    }
}
