//! The agents of a run as the supervision loop handles them: started, watched through the
//! plant's telemetry, killed or hung by the scenario, replaced when they die.

use std::process::ExitStatus;

use anyhow::Result;
use bridge::message::AgentSignal;
use wire::payload::RosterEntry;
use wire::{AgentTelemetry, TelemetryHeader};

use super::command_line;
use super::events::{EventId, Fault};
use super::liveness::{Liveness, Sighting, Silence, Verdict};
use super::restart::Restarts;
use super::{Supervisor, ending, now_ns};
use crate::faults;
use crate::run_children::Role;

/// One agent as the supervisor tracks it.
#[derive(Debug)]
pub(super) struct AgentSlot {
    pub incarnation: u32,
    pub token: u64,
    /// [`RosterEntry::DOWN`], `STARTING`, `UP`.
    pub status: u32,
    /// The running process, until it is reaped.
    pub pid: Option<u32>,
    /// The newest process ever started.
    pub last_pid: u32,
    /// Started, connected, silent or dead, from the plant's telemetry.
    pub liveness: Liveness,
    /// Restarts, and when the current incarnation's first command was accepted.
    pub restarts: Restarts,
    /// The event waiting for this agent's recovery.
    pub open_event: Option<EventId>,
    /// SIGSTOPped by `--hang`.
    pub stopped: bool,
    /// Why the supervisor killed its process, until it is reaped.
    pub kill: Option<Fault>,
    /// The remote host that runs it (index into the run's hosts); `None`: this host.
    pub host: Option<usize>,
    /// Down because its host is lost (not because it died): up again when the host is back.
    pub held_by_host: bool,
    /// Remote: a start waits for its host.
    pub start_pending: bool,
    /// Remote: the `join` its last start was sent to.
    pub start_sent_to: u64,
}

impl AgentSlot {
    pub fn new() -> Self {
        Self {
            incarnation: 0,
            token: faults::token(),
            status: RosterEntry::UP,
            pid: None,
            last_pid: 0,
            liveness: Liveness::new(),
            restarts: Restarts::new(),
            open_event: None,
            stopped: false,
            kill: None,
            host: None,
            held_by_host: false,
            start_pending: false,
            start_sent_to: 0,
        }
    }

    /// What the roster says of the agent.
    pub fn roster_entry(&self) -> RosterEntry {
        RosterEntry {
            token: self.token,
            pid: self.pid.unwrap_or(0),
            incarnation: self.incarnation,
            status: self.status,
            reserved: 0,
        }
    }
}

impl Supervisor<'_> {
    /// Starts agent `i` with its current token (a restart takes a new incarnation first).
    pub(super) fn spawn_agent(&mut self, i: usize) -> Result<u32> {
        if let Some(h) = self.agents[i].host {
            self.spawn_remote(i, h);
            return Ok(0);
        }
        let args = self.command_lines().agent(i);
        let env = command_line::agent_env(self.agents[i].token, self.agents[i].incarnation);
        let pid = self.children.start(
            Role::Agent(i),
            &self.binaries.agent,
            &args,
            &env,
            &self.scenario_text,
        )?;
        // A plant waiting for its roster gets it while the agents start.
        self.ports.offer_roster()?;
        let now = now_ns();
        let a = &mut self.agents[i];
        a.pid = Some(pid);
        a.last_pid = pid;
        a.liveness.started(now);
        a.restarts.started();
        self.roster_dirty = true;
        Ok(pid)
    }

    /// What one telemetry record of the current plant says of the agents: connected, their
    /// command used (a recovery, an agent now up), hung, never connected.
    pub(super) fn observe(&mut self, h: &TelemetryHeader, agents: &[AgentTelemetry]) {
        if h.is_final() {
            return;
        }
        let timeouts = self.config.timeouts;
        let mut to_kill = Vec::new();
        for (i, a) in agents.iter().enumerate() {
            let Some(slot) = self.agents.get_mut(i) else {
                break;
            };
            let seen = Sighting::of(h, a, slot.incarnation);
            match slot.liveness.observe(&timeouts, &seen) {
                Verdict::Nothing => {}
                Verdict::Working => {
                    slot.restarts.working(now_ns());
                    if slot.status == RosterEntry::STARTING {
                        slot.status = RosterEntry::UP;
                        self.roster_dirty = true;
                    }
                    if let Some(e) = slot.open_event.take() {
                        let latency = if a.latency_ns == AgentTelemetry::NONE {
                            0
                        } else {
                            u64::from(a.latency_ns)
                        };
                        // Its first command was accepted `latency` after the state came out.
                        let accepted_ns = h.published_ns.saturating_add(latency);
                        self.faults.recovered(e, h.tick, accepted_ns);
                    }
                }
                Verdict::Silent(why) => {
                    // A hang the scenario injected is found like any other.
                    let injected = why == Silence::Hung && slot.stopped;
                    to_kill.push((i, why.cause(), injected));
                }
            }
        }
        for (i, cause, injected) in to_kill {
            self.kill_agent(i, cause, injected);
        }
    }

    /// SIGKILLs agent `i`'s process and marks it down at once (the exit is handled when it is
    /// reaped). False if it has none.
    pub(super) fn kill_agent(&mut self, i: usize, cause: &'static str, injected: bool) -> bool {
        let Some(slot) = self.agents.get(i) else {
            return false;
        };
        let Some(pid) = slot.pid else {
            return false;
        };
        let signalled = match slot.host {
            Some(h) => slot.kill.is_none() && self.signal_remote(i, h, AgentSignal::Kill),
            None => slot.kill.is_none() && self.children.signal_pid(pid, platform::Signal::Kill),
        };
        if !signalled {
            return false;
        }
        let slot = &mut self.agents[i];
        slot.kill = Some(Fault {
            cause,
            injected,
            at_ns: now_ns(),
            at_tick: self.watch.tick,
        });
        slot.status = RosterEntry::DOWN;
        slot.liveness.ended();
        self.faults.killed += 1;
        self.roster_dirty = true;
        true
    }

    /// SIGSTOPs agent `i`: it hangs until it is found silent and replaced.
    pub(super) fn hang_agent(&mut self, i: usize) {
        let Some(slot) = self.agents.get(i) else {
            return;
        };
        let stopped = match (slot.pid, slot.host) {
            (Some(_), Some(h)) if slot.kill.is_none() => {
                self.signal_remote(i, h, AgentSignal::Stop)
            }
            (Some(pid), None) if slot.kill.is_none() => {
                self.children.signal_pid(pid, platform::Signal::Stop)
            }
            _ => false,
        };
        if stopped {
            self.agents[i].stopped = true;
            self.faults.hung_injected += 1;
        }
    }

    /// Agent `i`'s process `pid` was reaped.
    pub(super) fn agent_exited(&mut self, i: usize, pid: u32, status: ExitStatus) -> Result<()> {
        let Some(slot) = self.agents.get_mut(i) else {
            return Ok(());
        };
        if slot.pid != Some(pid) {
            return Ok(());
        }
        let kill = slot.kill.take();
        slot.pid = None;
        slot.status = RosterEntry::DOWN;
        slot.liveness.ended();
        slot.stopped = false;
        self.roster_dirty = true;
        self.dead_nodes.died();
        if status.success() && kill.is_none() {
            // Agents exit 0 on the final state, which may not be drained yet.
            self.drain_state()?;
        }
        if self.ending {
            return Ok(());
        }
        let killed = kill.is_some();
        let fault = kill.unwrap_or_else(|| self.fault_now("exited"));
        let restart = self.agents[i]
            .restarts
            .ended(&self.config.restart, ending(status, killed), now_ns())
            .restarts();
        if !killed {
            eprintln!(
                "warning: agent {} (pid {pid}) exited before the end: {status}{}",
                i + 1,
                if restart { "; restarting it" } else { "" }
            );
        }
        let e = self.lost(Some(i), fault, pid, status, restart);
        self.agents[i].open_event = restart.then_some(e);
        Ok(())
    }

    /// Starts the agents whose restart is due at `now_ns`, each with a new incarnation and
    /// token.
    pub(super) fn restart_agents(&mut self, now_ns: u64) -> Result<()> {
        for i in 0..self.n {
            if !self.agents[i].restarts.take_due(now_ns) {
                continue;
            }
            if self.dead_nodes.due() {
                self.dead_nodes.clean(self.namespace);
            }
            let slot = &mut self.agents[i];
            slot.incarnation += 1;
            slot.token = faults::token();
            slot.status = RosterEntry::STARTING;
            self.faults.restarted += 1;
            // The plant knows the new token before the new process can send it.
            self.publish_roster()?;
            match self.spawn_agent(i) {
                // A remote agent's process is known when its host has started it.
                Ok(0) => {}
                Ok(pid) => {
                    if let Some(e) = self.agents[i].open_event {
                        self.faults.replaced(e, pid);
                    }
                }
                Err(e) => {
                    eprintln!("warning: cannot restart agent {}: {e:#}", i + 1);
                    self.agents[i].status = RosterEntry::DOWN;
                    self.agents[i].open_event = None;
                    self.roster_dirty = true;
                }
            }
        }
        Ok(())
    }
}
