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
use super::restart::Ending;
use super::restart::Restarts;
use super::{Supervisor, ending, now_ns};
use crate::faults;
use crate::run_children;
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
    /// Processes of earlier incarnations that the supervisor SIGKILLed and that are not yet
    /// reaped, with the fault log's event of each (its exit is written when it is reaped).
    pub dying: Vec<(u32, EventId)>,
    /// Why the supervisor took its remote process for lost (its host's end), until the exit
    /// is handled.
    pub kill: Option<Fault>,
    /// The remote host that runs it (index into the run's hosts); `None`: this host.
    pub host: Option<usize>,
    /// Down because its host is lost (not because it died): up again when the host is back.
    pub held_by_host: bool,
    /// Remote: a start waits for its host.
    pub start_pending: bool,
    /// Remote: the `join` its current incarnation's start was sent to, until that `join`
    /// says the process started (0: no start is outstanding).
    pub start_sent_to: u64,
    /// Lockstep: the tick an injected fault's outage ends at; no restart before the plant
    /// stops there.
    pub outage_until: Option<u64>,
    /// Lockstep: the current incarnation replaces one an injected fault took, and the plant
    /// waits for its answer before it has said hello ([`RosterEntry::AWAITED`]).
    pub awaited: bool,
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
            dying: Vec::new(),
            kill: None,
            host: None,
            held_by_host: false,
            start_pending: false,
            start_sent_to: 0,
            outage_until: None,
            awaited: false,
        }
    }

    /// What the roster says of the agent.
    pub fn roster_entry(&self) -> RosterEntry {
        RosterEntry {
            token: self.token,
            pid: self.pid.unwrap_or(0),
            incarnation: self.incarnation,
            status: self.status,
            flags: match self.awaited && self.status == RosterEntry::STARTING {
                true => RosterEntry::AWAITED,
                false => 0,
            },
        }
    }
}

impl Supervisor<'_> {
    /// Starts agent `i` with its current token (a restart takes a new incarnation first).
    ///
    /// At the run's start (`first`) an agent starts on the CPU it places itself on, so that
    /// no process of the run is ever seen on another before the first tick. A restart starts
    /// on the supervision loop's CPUs, off the plant's in a realtime run, whose ticks a new
    /// process's start (exec, mapping the run's memory) would delay on the plant's CPU.
    pub(super) fn spawn_agent(&mut self, i: usize, first: bool) -> Result<u32> {
        if let Some(h) = self.agents[i].host {
            self.spawn_remote(i, h);
            return Ok(0);
        }
        let args = self.command_lines().agent(i);
        let env = command_line::agent_env(self.agents[i].token, self.agents[i].incarnation);
        let cpu = first
            .then(|| {
                run_children::placed_cpu(wire::affinity::Role::agent(i, self.n), self.namespace)
            })
            .flatten();
        let pid = self.children.start(
            Role::Agent(i),
            &self.binaries.agent,
            &args,
            &env,
            &self.scenario_text,
            cpu,
        )?;
        // A plant waiting for its roster gets it while the agents start.
        self.ports.offer_roster()?;
        self.runs_as(i, pid);
        Ok(pid)
    }

    /// Agent `i`'s current incarnation runs as process `pid` from now on.
    fn runs_as(&mut self, i: usize, pid: u32) {
        let now = now_ns();
        let a = &mut self.agents[i];
        a.pid = Some(pid);
        a.last_pid = pid;
        a.liveness.started(now);
        a.restarts.started();
        self.roster_dirty = true;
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
                    // The clock only at the first: `working` keeps the first time, and a read
                    // for every agent at every tick took half of the supervisor's time.
                    if !slot.restarts.worked() {
                        slot.restarts.working(now_ns());
                    }
                    if slot.status == RosterEntry::STARTING {
                        slot.status = RosterEntry::UP;
                        slot.awaited = false;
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

    /// SIGKILLs agent `i`'s process and handles it as lost at once: it is marked down, and
    /// its restart is decided now (a spare takes over in this round of the loop), without
    /// waiting for the kernel to tear the process down; its exit is logged when it is reaped.
    /// The process can no longer steer: its token is the old incarnation's, and its board is
    /// not the new one's. False if it has none.
    pub(super) fn kill_agent(&mut self, i: usize, cause: &'static str, injected: bool) -> bool {
        let Some(slot) = self.agents.get(i) else {
            return false;
        };
        let Some(pid) = slot.pid else {
            return false;
        };
        let signalled = match slot.host {
            Some(h) => self.signal_remote(i, h, AgentSignal::Kill),
            None => self.children.signal_pid(pid, platform::Signal::Kill),
        };
        if !signalled {
            return false;
        }
        let fault = Fault {
            cause,
            injected,
            at_ns: now_ns(),
            at_tick: self.watch.tick,
        };
        self.faults.killed += 1;
        self.agent_gone(i);
        if self.ending {
            return true;
        }
        let e = self.decide_restart(i, pid, fault, Ending::Killed, String::new());
        self.agents[i].dying.push((pid, e));
        true
    }

    /// Agent `i` has no process any more: it is down, and the plant holds it still.
    fn agent_gone(&mut self, i: usize) {
        let slot = &mut self.agents[i];
        slot.pid = None;
        slot.status = RosterEntry::DOWN;
        slot.liveness.ended();
        slot.stopped = false;
        slot.awaited = false;
        self.roster_dirty = true;
    }

    /// Decides and logs the restart of agent `i`, whose process `pid` ended so: returns the
    /// fault log's event. With a spare ready, a process that had worked is replaced at once.
    fn decide_restart(
        &mut self,
        i: usize,
        pid: u32,
        fault: Fault,
        how: Ending,
        exit: String,
    ) -> EventId {
        let now = now_ns();
        // Spares are processes of this host: a remote agent is restarted by its own host.
        let local = self.agents[i].host.is_none();
        let restarts = &mut self.agents[i].restarts;
        let worked = restarts.worked();
        let restart = restarts.ended(&self.config.restart, how, now).restarts();
        if restart && local && self.spares.reserve(worked) {
            // A spare is ready: it takes over now, in this round of the loop.
            restarts.hasten(now);
        }
        if how != Ending::Killed {
            eprintln!(
                "warning: agent {} (pid {pid}) exited before the end: {exit}{}",
                i + 1,
                if restart { "; restarting it" } else { "" }
            );
        }
        let time_s = self.start.elapsed().as_secs_f64();
        let e = self.faults.lost(time_s, Some(i), fault, pid, exit, restart);
        self.agents[i].open_event = restart.then_some(e);
        e
    }

    /// An injected kill of agent `i` (`cause`: `killed`, `chaos`). In lockstep its outage is
    /// `outage` ticks: the plant holds it from this tick on, and stops again at the tick the
    /// outage ends, where the replacement is handed the agent ([`Supervisor::end_outage`]).
    /// False if it has no process.
    pub(super) fn kill_injected(&mut self, i: usize, cause: &'static str, outage: u64) -> bool {
        if !self.kill_agent(i, cause, true) {
            return false;
        }
        if self.config.lockstep() && self.agents[i].open_event.is_some() {
            let until = self.watch.tick.saturating_add(outage.max(1));
            self.agents[i].outage_until = Some(until);
            self.plan.resume_at(i, until);
        }
        true
    }

    /// An injected hang of agent `i`. In lockstep the hang is detected at its tick (the
    /// supervisor made it) and the agent replaced as a kill is, `outage` ticks later: waiting
    /// `agent_timeout_ms` for it would make the outage as long as the machine is slow.
    pub(super) fn hang_injected(&mut self, i: usize, outage: u64) {
        if !self.config.lockstep() {
            self.hang_agent(i);
            return;
        }
        if self.hang_agent(i) {
            self.kill_injected(i, "hung", outage);
        }
    }

    /// Lockstep, the plant stopped at the end of agent `i`'s outage: its replacement is
    /// handed the agent now, and the plant waits for its answer to this tick.
    pub(super) fn end_outage(&mut self, i: usize) {
        let Some(slot) = self.agents.get_mut(i) else {
            return;
        };
        if slot.outage_until.take().is_none() {
            return;
        }
        let now = now_ns();
        slot.restarts.hasten(now);
        slot.awaited = true;
        if let Err(e) = self.restart_agents(now) {
            eprintln!("warning: cannot restart agent {}: {e:#}", i + 1);
        }
    }

    /// SIGSTOPs agent `i`: it hangs until it is found silent and replaced.
    /// False if it has no process.
    pub(super) fn hang_agent(&mut self, i: usize) -> bool {
        let Some(slot) = self.agents.get(i) else {
            return false;
        };
        let stopped = match (slot.pid, slot.host) {
            (Some(_), Some(h)) => self.signal_remote(i, h, AgentSignal::Stop),
            (Some(pid), None) => self.children.signal_pid(pid, platform::Signal::Stop),
            _ => false,
        };
        if stopped {
            let pid = slot.pid.unwrap_or(0);
            self.agents[i].stopped = true;
            self.faults.hung_injected += 1;
            self.recording.note(self.watch.tick, now_ns(), || {
                format!("agent {} (pid {pid}) hung (SIGSTOP, injected)", i + 1)
            });
        }
        stopped
    }

    /// Agent `i`'s process `pid` was reaped.
    pub(super) fn agent_exited(&mut self, i: usize, pid: u32, status: ExitStatus) -> Result<()> {
        let Some(slot) = self.agents.get_mut(i) else {
            return Ok(());
        };
        if let Some(at) = slot.dying.iter().position(|(p, _)| *p == pid) {
            // Killed, and handled then: only its exit is left to log.
            let (_, e) = slot.dying.remove(at);
            self.faults.exited(e, status.to_string());
            self.dead_nodes.died();
            return Ok(());
        }
        if slot.pid != Some(pid) {
            return Ok(());
        }
        // A remote process its host's end took is lost, not exited.
        let kill = slot.kill.take();
        self.agent_gone(i);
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
        self.decide_restart(i, pid, fault, ending(status, killed), status.to_string());
        let restarted = self.agents[i].open_event.is_some();
        if !killed && !restarted && status.code() == Some(wire::EXIT_CONTROLLER_FAILED) {
            // A controller that fails every time would only be held for the rest of the run.
            self.give_up_on_controller(i);
        }
        Ok(())
    }

    /// Agent `i`'s controller failed and it is not restarted again: the run ends (exit 1),
    /// the plant publishing its final state, with the reason.
    fn give_up_on_controller(&mut self, i: usize) {
        let rules = &self.config.restart;
        let error = match self.failure_notes.of(i + 1) {
            Some(note) => format!(":\n{note}"),
            None => " (its error is above)".to_string(),
        };
        self.fatal = Some(format!(
            "agent {}: its controller failed and it is not restarted again (restart = {}, {} \
             of max_restarts = {} done){error}",
            i + 1,
            rules.policy_name(),
            self.agents[i].restarts.done(),
            rules.max_restarts
        ));
        self.ending = true;
        self.stop_sent.get_or_insert_with(std::time::Instant::now);
        self.roster_dirty = true;
        match self.plant.pid {
            Some(_) => self
                .children
                .signal(run_children::Role::Plant, platform::Signal::Term),
            None => self.done = true,
        }
    }

    /// Starts the agents whose restart is due at `now_ns`, each with a new incarnation and
    /// token.
    pub(super) fn restart_agents(&mut self, now_ns: u64) -> Result<()> {
        for i in 0..self.n {
            // Lockstep: an injected fault's replacement comes where its outage ends.
            if self.agents[i].outage_until.is_some() || !self.agents[i].restarts.take_due(now_ns) {
                continue;
            }
            let slot = &mut self.agents[i];
            slot.incarnation += 1;
            slot.token = faults::token();
            slot.status = RosterEntry::STARTING;
            self.faults.restarted += 1;
            // The plant knows the new token before the new process can send it.
            self.publish_roster()?;
            if let Some(pid) = self.agents[i]
                .host
                .is_none()
                .then(|| self.hand_to_spare(i))
                .flatten()
            {
                self.runs_as(i, pid);
                if let Some(e) = self.agents[i].open_event {
                    self.faults.replaced_by_spare(e, pid);
                }
                continue;
            }
            // A new process's ports take the slots of the dead one's: clean them first (a spare
            // holds its ports already, and the cleaning, milliseconds of listing the nodes,
            // follows its handoff).
            if self.dead_nodes.due() {
                self.dead_nodes.clean(self.namespace);
            }
            match self.spawn_agent(i, false) {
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
