//! The plant of a run as the supervision loop handles it: started (resuming where a dead one
//! stopped), killed by the scenario, replaced when it dies.

use std::process::ExitStatus;

use anyhow::{Context as _, Result};

use super::command_line;
use super::events::{EventId, Fault};
use super::restart::Restarts;
use super::{Supervisor, ending, now_ns};
use crate::run_children::{self, Role};

/// The plant as the supervisor tracks it.
#[derive(Debug, Default)]
pub(super) struct PlantSlot {
    /// The current plant's epoch; every restart takes the next.
    pub epoch: u32,
    /// The running process, until it is reaped.
    pub pid: Option<u32>,
    pub restarts: Restarts,
    /// The event waiting for the new plant's first state.
    pub open_event: Option<EventId>,
    /// Why the supervisor killed it, until it is reaped.
    pub kill: Option<Fault>,
    /// How the last plant ended.
    pub exit: Option<ExitStatus>,
}

impl Supervisor<'_> {
    /// Starts the plant of the current epoch; after the first, it resumes from the last state
    /// seen.
    pub(super) fn spawn_plant(&mut self) -> Result<()> {
        let epoch = self.plant.epoch;
        let resume_tick = (epoch > 0).then_some(self.watch.tick);
        let args = self.command_lines().plant(epoch, resume_tick);
        // The agents follow the new plant to its state board.
        self.ports.name_epoch(epoch);
        let resumed;
        let text = if resume_tick.is_some() {
            resumed =
                command_line::resumed_scenario_text(&self.config.children.scenario, &self.watch.p)
                    .context("cannot serialize the resumed scenario")?;
            &resumed
        } else {
            &self.scenario_text
        };
        // The plant starts on its own CPU: it places itself there anyway.
        let cpu = run_children::placed_cpu(wire::affinity::Role::Plant, self.namespace);
        let pid = self
            .children
            .start(Role::Plant, &self.binaries.plant, &args, &[], text, cpu)?;
        self.plant.pid = Some(pid);
        // Silence while no plant ran is not an agent's fault.
        let now = now_ns();
        for a in &mut self.agents {
            a.liveness.plant_started(now);
        }
        Ok(())
    }

    /// SIGKILLs the plant (`kill_plant`).
    pub(super) fn kill_plant(&mut self) {
        if let Some(pid) = self.plant.pid
            && self.plant.kill.is_none()
            && self.children.signal_pid(pid, platform::Signal::Kill)
        {
            self.plant.kill = Some(Fault {
                cause: "plant-killed",
                injected: true,
                at_ns: now_ns(),
                at_tick: self.watch.tick,
            });
            self.faults.killed += 1;
        }
    }

    /// The plant's process `pid` was reaped.
    pub(super) fn plant_exited(&mut self, pid: u32, status: ExitStatus) -> Result<()> {
        if self.plant.pid != Some(pid) {
            return Ok(());
        }
        self.plant.pid = None;
        // What the plant sent before it died is still there.
        self.drain(false)?;
        let kill = self.plant.kill.take();
        if self.watch.final_seen || self.ending {
            // Done, or stopped before it published a final state (or killed after the grace).
            self.plant.exit = Some(status);
            self.done = true;
            return Ok(());
        }
        let killed = kill.is_some();
        let fault = kill.unwrap_or_else(|| self.fault_now("plant-died"));
        // The new plant does the tick of the last state again: drop what was seen of it.
        let resume = self.watch.tick;
        self.stats.rewind(resume);
        self.recording.rewind(resume)?;
        self.dead_nodes.died();
        let rules = self.config.restart;
        let restart = self
            .plant
            .restarts
            .ended(&rules, ending(status, killed), now_ns())
            .restarts();
        if !killed {
            eprintln!(
                "warning: the plant (pid {pid}) died at tick {resume}: {status}{}",
                if restart { "; restarting it" } else { "" }
            );
        }
        let e = self.lost(None, fault, pid, status, restart);
        if restart {
            self.plant.open_event = Some(e);
        } else {
            self.plant.exit = Some(status);
            self.fatal = Some(format!(
                "the plant died at tick {resume} ({status}) and is not restarted (restart = \
                 {}, {} of max_restarts = {} done)",
                rules.policy_name(),
                self.plant.restarts.done(),
                rules.max_restarts
            ));
            self.done = true;
        }
        Ok(())
    }

    /// Starts a new plant if its restart is due at `now_ns`.
    pub(super) fn restart_plant(&mut self, now_ns: u64) -> Result<()> {
        if !self.plant.restarts.take_due(now_ns) {
            return Ok(());
        }
        // The dead plant's ports are removed before its successor opens its own.
        self.dead_nodes.died();
        self.dead_nodes.clean(self.namespace);
        self.plant.epoch += 1;
        self.faults.restarted += 1;
        if self.roster_dirty {
            self.publish_roster()?;
        }
        self.spawn_plant()?;
        if let (Some(e), Some(pid)) = (self.plant.open_event, self.plant.pid) {
            self.faults.replaced(e, pid);
        }
        Ok(())
    }
}
