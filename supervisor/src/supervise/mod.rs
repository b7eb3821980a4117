//! The supervision loop of `supervisor run`: start the plant and the agents, watch them, inject
//! the scenario's faults, replace what dies, and collect what the report needs.
//!
//! Every few milliseconds, and at once when a child exits (a pidfd per child, see
//! [`platform::exits`]), the supervisor drains the plant's telemetry, the state and the
//! trajectory records, reaps children that exited and decides:
//!
//! - **An agent died** (killed, crashed, or exited before the end): the roster marks it down at
//!   once, so the plant holds it still without waiting for it; its dead node's resources are
//!   removed; it is restarted as [`restart`] decides, with a new incarnation and a new token.
//! - **An agent is hung** (connected, but no command of it used for `agent_timeout_ms`) or
//!   **never connected** (not registered `startup_timeout_ms` after its start), as
//!   [`liveness`] judges from the plant's records: it is SIGKILLed and then handled as dead.
//! - **The plant died**: what it sent is drained, the last state it published (tick and
//!   positions) is kept, and a new plant is started with a higher epoch that resumes at that
//!   tick; the agents answer it by themselves. The record of the resumed tick is taken from the
//!   new plant only, so the telemetry and the trajectory log have every tick once.
//! - Right after a death, and about once a second, the namespace's dead nodes (processes it did
//!   not start, too) are cleaned ([`cleanup`]).
//!
//! Every event goes into the fault log ([`events`]) with its time, tick, cause and recovery time
//! (until the new agent's first accepted command, or the new plant's first state). At the end
//! the report is made of what was collected ([`facts`]).
//!
//! The loop is told what to run by a [`RunConfig`] of plain values; agents and plant are
//! handled in [`agents`] and [`plant`], their command lines are [`command_line`]'s.

mod agents;
mod cleanup;
pub(crate) mod command_line;
mod config;
mod events;
mod facts;
mod failure_notes;
mod hosts;
mod live;
mod liveness;
mod next_boards;
mod plant;
mod ports;
mod recording;
mod restart;
mod spares;
mod standby;
mod watch;

use std::process::ExitStatus;
use std::time::{Duration, Instant};

use crate::report::Report;
use anyhow::{Context as _, Result, bail};
use scenario::Setup;
use wire::payload::{RosterEntry, RosterHeader};
use wire::services::{STATE, TELEMETRY};
use wire::{AgentTelemetry, Namespace, ReceiveError, clock, signals};

pub use config::{ChildOptions, RunConfig};
pub use hosts::tls_files;
pub use liveness::Timeouts;
pub use recording::Recording;
pub use restart::Rules as RestartRules;

use crate::faults::{Chaos, FaultKind, Plan, SimulatedTime};
use crate::run_children::{Binaries, Children, Role};
use crate::run_report::TimingStats;
use agents::AgentSlot;
use cleanup::DeadNodes;
use command_line::CommandLines;
use events::{EventId, Fault, FaultLog};
use facts::{AgentFacts, Facts};
use failure_notes::FailureNotes;
use live::LiveLine;
use plant::PlantSlot;
use ports::Ports;
use restart::Ending;
use spares::SparePool;
use watch::Watch;

/// How long a stopped plant may take to publish its final state before it is killed.
const PLANT_STOP_GRACE: Duration = Duration::from_secs(5);
/// Agents whose memory the report gives (spread over the swarm).
const MEMORY_SAMPLES: usize = 16;
/// How long children may take to exit on their own at the end, and again after SIGTERM.
const EXIT_GRACE: Duration = Duration::from_secs(2);
/// The supervisor's loop period (telemetry and state are drained this often), at most; see
/// [`round_period`].
const LOOP_PERIOD: Duration = Duration::from_millis(2);

/// How long a round of the supervision loop waits for a child's exit: [`LOOP_PERIOD`], or half
/// a tick in a realtime run whose ticks are further apart: what the loop drains comes once a
/// tick, and a round more often than twice a tick finds nothing new. An exit ends the wait at
/// once whatever its length.
fn round_period(nominal_period_ns: Option<f64>) -> Duration {
    let half_tick = nominal_period_ns
        .filter(|ns| ns.is_finite() && *ns > 0.0)
        .map_or(Duration::ZERO, |ns| Duration::from_secs_f64(ns / 2e9));
    LOOP_PERIOD.max(half_tick.min(Duration::from_millis(50)))
}
/// Telemetry records a drain takes between two yields of its CPU. In lockstep every process of
/// the run polls, so no CPU is idle: a round that took its records at once (about 40 at n = 32,
/// 2 ms apart) held its CPU for about 45 us, and the tick beside it was that much late. Yielding
/// after every 4, the delay is spread over several ticks by a few microseconds each: with the
/// clock fix beside it, `supervisor run --n 32` went from a cycle p99 of 164-180 us to 94-135
/// (BENCHMARKS.md, "Lockstep: neighbours on one CPU"). A yield with nothing else to run returns
/// at once.
const RECORDS_PER_TURN: u32 = 4;
/// A drain yields only while it has taken less than this: each yield lets a tick's records in,
/// and the drain must end however fast they come.
const DRAIN_YIELDING: Duration = LOOP_PERIOD;
/// With the children's exits watched, every child is still asked this often whether it has
/// exited (a safety net; the watch reports each exit at once).
const FULL_CHILD_POLL: Duration = Duration::from_secs(1);

/// Now on the clock every process of the run shares.
fn now_ns() -> u64 {
    clock::monotonic_ns()
}

/// How a process that the supervisor reaped ended, for the restart policy.
fn ending(status: ExitStatus, killed: bool) -> Ending {
    if killed {
        Ending::Killed
    } else if status.success() {
        Ending::Success
    } else {
        Ending::Failure
    }
}

/// Lockstep: the faults' outages and the chaos monkey's interval in ticks of simulated time.
fn lockstep_time(config: &RunConfig, setup: &Setup) -> Option<SimulatedTime> {
    let run = &setup.scenario.run;
    let dt = setup.scenario.formation.dt;
    config.lockstep().then(|| SimulatedTime {
        outage_ticks: run.outage_ticks_or_default(dt),
        chaos_every_ticks: run.chaos_every_ticks(dt),
        steps: config.steps,
        n: setup.formation.n(),
    })
}

struct Supervisor<'a> {
    config: &'a RunConfig,
    setup: &'a Setup,
    binaries: &'a Binaries,
    namespace: &'a Namespace,
    /// The scenario as every child reads it on stdin.
    scenario_text: String,
    n: usize,
    start: Instant,
    ports: Ports,
    children: Children,
    agents: Vec<AgentSlot>,
    plant: PlantSlot,
    plan: Plan,
    chaos: Option<Chaos>,
    faults: FaultLog,
    watch: Watch,
    stats: TimingStats,
    recording: Recording,
    live: Option<LiveLine>,
    roster_dirty: bool,
    dead_nodes: DeadNodes,
    spares: SparePool,
    /// When a spare was last handed an agent.
    handed_over: Option<Instant>,
    /// Pids of spares that said they are ready (a thread per spare reads its stdout).
    spare_ready: std::sync::mpsc::Receiver<u32>,
    spare_ready_tx: std::sync::mpsc::Sender<u32>,
    /// When the first process (the plant) was started, and the last of the first agents.
    first_spawn_ns: Option<u64>,
    agents_spawned_ns: Option<u64>,
    memory: crate::report::MemoryReport,
    memory_sampled: bool,
    /// The final state was seen or a stop was requested: no more faults or restarts.
    ending: bool,
    stop_sent: Option<Instant>,
    /// The run is over (the plant is gone for good).
    done: bool,
    /// Why the run failed, if it did.
    fatal: Option<String>,
    /// Where agents whose controller failed leave their error.
    failure_notes: FailureNotes,
    telemetry_scratch: Vec<AgentTelemetry>,
    /// The remote hosts and their bridge; `None` when every agent runs here (no Zenoh then).
    remote: Option<hosts::Remote>,
}

/// Runs the children and builds the report. Every child is reaped before this returns.
pub fn supervise(
    config: &RunConfig,
    setup: &Setup,
    binaries: &Binaries,
    namespace: &Namespace,
    recording: Recording,
) -> Result<Report> {
    let n = setup.formation.n();
    let scenario_text = command_line::scenario_text(&config.children.scenario)
        .context("cannot serialize the scenario for the children")?;
    let spares = config.children.scenario.run.spares;
    // Before the run's services exist: the thread that starts the children keeps a copy of the
    // files open now, not of the thousands the services add (see `run_children`).
    let mut children = Children::default();
    let failure_notes = FailureNotes::create();
    if let Some(dir) = failure_notes.dir() {
        children.set_env(wire::env::FAILURE_DIR_VAR, dir.display().to_string());
    }
    let ports = Ports::open(namespace, n, spares, recording.records(), recording.steps())?;
    let mut recording = recording;
    recording.read_step_logs_of(namespace, n);
    let start = Instant::now();
    let (spare_ready_tx, spare_ready) = std::sync::mpsc::channel();
    let mut sup = Supervisor {
        config,
        setup,
        binaries,
        namespace,
        scenario_text,
        n,
        start,
        ports,
        children,
        agents: (0..n).map(|_| AgentSlot::new()).collect(),
        plant: PlantSlot::default(),
        plan: Plan::of(&config.faults, lockstep_time(config, setup)),
        // Lockstep: the chaos kills are in the plan, at ticks.
        chaos: match config.lockstep() {
            true => None,
            false => config.faults.chaos.map(|c| Chaos::new(c, n, start)),
        },
        faults: FaultLog::default(),
        watch: Watch::new(&setup.initial),
        stats: TimingStats::new(n, config.nominal_period_ns())?
            .with_warmup(setup.scenario.run.warmup_ticks),
        recording,
        live: config.live.then(|| LiveLine::new(&setup.formation)),
        roster_dirty: false,
        dead_nodes: DeadNodes::new(start),
        spares: SparePool::new(spares),
        handed_over: None,
        spare_ready,
        spare_ready_tx,
        first_spawn_ns: None,
        agents_spawned_ns: None,
        memory: crate::report::MemoryReport::default(),
        memory_sampled: false,
        ending: false,
        stop_sent: None,
        done: false,
        fatal: None,
        failure_notes,
        telemetry_scratch: Vec::with_capacity(n),
        remote: None,
    };
    let outcome = sup.start_remote().and_then(|()| sup.run());
    // Whatever happened, no child outlives the run.
    sup.children.shutdown(EXIT_GRACE);
    sup.end_remote();
    // What the children sent before they went is written too.
    let outcome = outcome.and_then(|()| sup.drain(false));
    let recording = std::mem::take(&mut sup.recording);
    let tick = sup.watch.tick;
    let mut recording = recording;
    let report = outcome.and_then(|()| sup.finish()).map(|mut report| {
        report.live = recording.live_report();
        report
    });
    if let Some(remote) = sup.remote.take()
        && let Err(e) = remote.bridge.shutdown()
    {
        eprintln!("warning: the bridge to the remote hosts: {e}");
    }
    // The recording is finished however the run ended, with the report when there is one.
    let failure = report.as_ref().err().map(|e| format!("{e:#}"));
    let finished = recording.finish(
        tick,
        report.as_ref().ok(),
        sup.faults.events(),
        failure.as_deref(),
    );
    let report = report?;
    finished?;
    Ok(report)
}

impl Supervisor<'_> {
    fn command_lines(&self) -> CommandLines<'_> {
        CommandLines {
            namespace: self.namespace.name(),
            poll_us: self.config.children.poll_us,
            cycle_log: self.config.children.cycle_log.as_deref(),
            period_log: self.config.children.period_log.as_deref(),
            record_every: self.recording.every,
            record_steps: self.recording.steps(),
        }
    }

    fn run(&mut self) -> Result<()> {
        // The plant learns every token before any agent can send one.
        self.publish_roster()?;
        self.first_spawn_ns = Some(now_ns());
        self.spawn_plant()?;
        for i in 0..self.n {
            self.spawn_agent(i, true)?;
        }
        self.agents_spawned_ns = Some(now_ns());
        self.publish_roster()?;

        // With the exits watched, a child's exit wakes the loop and only that child is reaped;
        // every child is asked now and then anyway. Without, every child is asked this often.
        let child_poll = if self.children.exits_watched() {
            FULL_CHILD_POLL
        } else {
            LOOP_PERIOD.max(Duration::from_micros(20) * self.n as u32)
        };
        let mut last_child_poll = Instant::now();
        let mut exit_seen = false;
        let round = round_period(self.config.nominal_period_ns());
        while !self.done {
            // A child's exit is handled first, without yields.
            self.drain(!exit_seen)?;
            if exit_seen {
                self.reap_exited()?;
            }
            self.poll_hosts()?;
            if last_child_poll.elapsed() >= child_poll {
                last_child_poll = Instant::now();
                self.poll_children()?;
            }
            if self.done {
                break;
            }
            self.take_ready_spares();
            if !self.ending {
                self.inject();
                self.inject_host_faults();
                let now = now_ns();
                self.restart_plant(now)?;
                self.restart_agents(now)?;
                if !self.handing_over(Instant::now()) {
                    self.refill_spares();
                    // While the agents run, so that a restart only opens its board.
                    let incarnations = self.agents.iter().map(|a| a.incarnation);
                    self.ports.make_next_board(incarnations);
                }
            } else if !self.spares.is_empty() {
                // Nothing more to take over: the idle spares exit.
                self.release_spares();
            }
            self.handle_stop();
            if self.roster_dirty {
                self.publish_roster()?;
            }
            self.ports.offer_roster()?;
            if !self.handing_over(Instant::now()) {
                self.dead_nodes.clean(self.namespace);
            }
            self.draw_live_line();
            if !self.done {
                // Sleeps until the next round, or until a child exits.
                exit_seen = self.children.wait_for_exit(round);
            }
        }
        if let Some(live) = &self.live {
            live.clear();
        }
        // Take what the last plant left in the buffers.
        self.drain(false)?;
        Ok(())
    }

    /// A spare was just handed an agent that has not answered yet: the supervisor's own heavy
    /// work (starting a spare, making a board, looking for dead nodes: milliseconds in the
    /// kernel, which this one does not preempt) waits, since it runs on the spare's CPU.
    fn handing_over(&self, now: Instant) -> bool {
        let recovering = self.agents.iter().any(|a| a.open_event.is_some());
        standby::handing_over(self.handed_over, now, recovering)
    }

    fn draw_live_line(&mut self) {
        let now = Instant::now();
        let Some(live) = self.live.as_mut().filter(|l| l.due(now)) else {
            return;
        };
        let status = live::Status {
            tick: self.watch.tick,
            steps: self.config.steps,
            t: self.watch.t,
            cnv_full: f64::NAN,
            cycle_p99_us: self.stats.cycle_p99_us(),
            agents_alive: self.children.agents_alive(),
            n: self.n,
            faults: self.faults.events().len(),
            restarts: self.faults.restarted,
        };
        live.draw(now, status, &self.watch.points());
    }

    /// Lockstep: the tick the plant stops at next (the next scheduled fault).
    fn pause_at(&self) -> u64 {
        if self.config.lockstep() && !self.ending {
            let hosts = self.remote.as_ref().and_then(hosts::Remote::next_tick);
            match (self.plan.next_tick(), hosts) {
                (Some(a), Some(b)) => a.min(b),
                (a, b) => a.or(b).unwrap_or(RosterHeader::NO_PAUSE),
            }
        } else {
            RosterHeader::NO_PAUSE
        }
    }

    /// Publishes the roster and rings the plant's doorbell.
    fn publish_roster(&mut self) -> Result<()> {
        let pause_at = self.pause_at();
        self.roster_to_bridge();
        let agents = &self.agents;
        self.ports.publish_roster(self.n, pause_at, |i| {
            agents
                .get(i)
                .map_or(RosterEntry::default(), AgentSlot::roster_entry)
        })?;
        self.roster_dirty = false;
        Ok(())
    }

    /// Drains the telemetry (liveness and statistics), with `yielding` giving up the CPU after
    /// every [`RECORDS_PER_TURN`] records, then the state and the trajectory records.
    fn drain(&mut self, yielding: bool) -> Result<()> {
        let started = Instant::now();
        let mut taken = 0u32;
        while let Some(sample) = self
            .ports
            .telemetry
            .receive()
            .map_err(|e| ReceiveError::new(TELEMETRY, e))?
        {
            let header = *sample.user_header();
            let mut agents = std::mem::take(&mut self.telemetry_scratch);
            agents.clear();
            agents.extend_from_slice(sample.payload());
            drop(sample);
            if header.epoch == self.plant.epoch && agents.len() == self.n {
                if !header.is_startup()
                    && let Some(e) = self.plant.open_event.take()
                {
                    // The new plant's first tick: its state was published at published_ns.
                    self.faults.recovered(e, header.tick, header.published_ns);
                }
                if !header.is_startup() && !self.memory_sampled {
                    self.sample_memory();
                }
                self.observe(&header, &agents);
                self.count_host_degraded(&header, &agents);
                self.stats.record(&header, &agents);
                self.recording.telemetry(&header)?;
            }
            self.telemetry_scratch = agents;
            taken = taken.wrapping_add(1);
            if yielding
                && taken.is_multiple_of(RECORDS_PER_TURN)
                && started.elapsed() < DRAIN_YIELDING
            {
                std::thread::yield_now();
            }
        }
        self.drain_state()?;
        self.recording.drain(
            self.ports.step.as_ref(),
            self.ports.record.as_ref(),
            self.faults.events(),
            self.plant.epoch,
        )
    }

    /// The memory of the plant, the supervisor and up to [`MEMORY_SAMPLES`] agents spread over
    /// the swarm, at the first tick (every agent has started and joined the run).
    fn sample_memory(&mut self) {
        self.memory_sampled = true;
        let step = self.n.div_ceil(MEMORY_SAMPLES).max(1);
        let sampled: Vec<u32> = self
            .agents
            .iter()
            .step_by(step)
            .filter_map(|a| a.pid)
            .collect();
        let mut agents: Vec<u64> = sampled
            .iter()
            .filter_map(|&pid| platform::proc::pss_kib(pid))
            .collect();
        agents.sort_unstable();
        let mut files: Vec<usize> = sampled
            .iter()
            .filter_map(|&pid| platform::proc::open_files(pid))
            .collect();
        files.sort_unstable();
        self.memory = crate::report::MemoryReport {
            agent_pss_kib: agents.get(agents.len() / 2).copied(),
            agent_pss_kib_max: agents.last().copied(),
            agents_sampled: agents.len(),
            plant_pss_kib: self.plant.pid.and_then(platform::proc::pss_kib),
            supervisor_pss_kib: platform::proc::pss_kib(std::process::id()),
            agent_open_files: files.get(files.len() / 2).copied(),
            agent_open_files_max: files.last().copied(),
            plant_open_files: self.plant.pid.and_then(platform::proc::open_files),
            supervisor_open_files: platform::proc::open_files(std::process::id()),
        };
    }

    fn drain_state(&mut self) -> Result<()> {
        while let Some(sample) = self
            .ports
            .state
            .receive()
            .map_err(|e| ReceiveError::new(STATE, e))?
        {
            if self
                .watch
                .take(sample.user_header(), sample.payload(), self.plant.epoch)
            {
                self.ending = true;
            }
        }
        Ok(())
    }

    /// The scenario's faults whose tick has come, and the chaos monkey.
    fn inject(&mut self) {
        if let Some(t) = self.plan.next_tick() {
            // Lockstep: the plant stops after publishing the state of tick t (pause_at).
            let plant_there =
                self.plant.pid.is_some() && self.watch.epoch == Some(self.plant.epoch);
            // The plant waits at the fault's tick until the spares are ready: whether a spare
            // serves a kill does not depend on how fast the machine started them.
            // An outage ends once the process the fault took is reaped: its replacement
            // then finds the ports of the dead one cleaned, as after a restart's backoff.
            let reaped = self
                .plan
                .resumes_due(self.watch.tick)
                .all(|i| self.agents.get(i).is_none_or(|a| a.dying.is_empty()));
            if plant_there && self.watch.tick >= t && self.spares.settled() && reaped {
                for due in self.plan.take_due(self.watch.tick) {
                    match due.kind {
                        FaultKind::Kill(i) => {
                            self.kill_injected(i, "killed", due.outage);
                        }
                        FaultKind::Hang(i) => self.hang_injected(i, due.outage),
                        FaultKind::KillPlant => self.kill_plant(),
                        FaultKind::Chaos(i) => {
                            if !self.kill_injected(i, "chaos", due.outage) {
                                self.faults.chaos_skipped += 1;
                            }
                        }
                        FaultKind::Resume(i) => self.end_outage(i),
                    }
                }
                // Let the plant go on (to the next fault's tick).
                self.roster_dirty = true;
            }
        }
        if let Some(victim) = self.chaos.as_mut().and_then(|c| c.due(Instant::now()))
            && !self.kill_agent(victim, "chaos", true)
        {
            self.faults.chaos_skipped += 1;
        }
    }

    /// Reaps the children whose exit the watch reported, and handles each.
    fn reap_exited(&mut self) -> Result<()> {
        for (role, pid, status) in self.children.poll_exited() {
            match role {
                Role::Plant => self.plant_exited(pid, status)?,
                Role::Agent(i) => self.agent_exited(i, pid, status)?,
                Role::Spare => self.spare_exited(pid, status),
            }
        }
        Ok(())
    }

    fn poll_children(&mut self) -> Result<()> {
        for (role, pid, status) in self.children.poll() {
            match role {
                Role::Plant => self.plant_exited(pid, status)?,
                Role::Agent(i) => self.agent_exited(i, pid, status)?,
                Role::Spare => self.spare_exited(pid, status),
            }
        }
        Ok(())
    }

    /// Logs the loss of agent `agent`'s process (the plant's for `None`).
    fn lost(
        &mut self,
        agent: Option<usize>,
        fault: Fault,
        pid: u32,
        status: ExitStatus,
        restarted: bool,
    ) -> EventId {
        let time_s = self.start.elapsed().as_secs_f64();
        self.faults
            .lost(time_s, agent, fault, pid, status.to_string(), restarted)
    }

    /// A fault that is not the supervisor's doing, seen now.
    fn fault_now(&self, cause: &'static str) -> Fault {
        Fault {
            cause,
            injected: false,
            at_ns: now_ns(),
            at_tick: self.watch.tick,
        }
    }

    /// Ctrl-C or SIGTERM: the plant is asked to publish its final state; nothing is restarted.
    fn handle_stop(&mut self) {
        if signals::stop_requested() && self.stop_sent.is_none() {
            self.stop_sent = Some(Instant::now());
            self.ending = true;
            self.recording.note(self.watch.tick, now_ns(), || {
                "stop requested (SIGINT or SIGTERM): the plant publishes its final state".into()
            });
            self.roster_dirty = true;
            match self.plant.pid {
                Some(_) => self.children.signal(Role::Plant, platform::Signal::Term),
                // No plant to stop (it was between restarts): the run ends here.
                None => self.done = true,
            }
        }
        if self
            .stop_sent
            .is_some_and(|t| t.elapsed() > PLANT_STOP_GRACE)
        {
            self.children.signal(Role::Plant, platform::Signal::Kill);
        }
    }

    fn finish(&mut self) -> Result<Report> {
        let watch = &self.watch;
        if !watch.final_seen && self.stop_sent.is_some() && !watch.seen {
            bail!("stopped before the first tick");
        }
        if let Some(fatal) = self.fatal.take() {
            bail!(fatal);
        }
        let stopped_without_final = !watch.final_seen && self.stop_sent.is_some();
        if !stopped_without_final {
            let status = self
                .plant
                .exit
                .context("the plant's exit status is unknown")?;
            if !status.success() || !watch.final_seen {
                bail!(
                    "the plant ended without its final state ({status}); last tick seen: {}",
                    watch.tick
                );
            }
        }
        self.stats.flush();
        if self.stats.lost > 0 {
            eprintln!(
                "warning: the held ticks and timing in the report are incomplete: {} telemetry \
                 records never reached the supervisor",
                self.stats.lost
            );
        }
        let facts = Facts {
            setup: self.setup,
            mode: self.config.mode,
            namespace: self.namespace.name(),
            tick: self.watch.tick,
            t: self.watch.t,
            positions: self.watch.points(),
            stopped: self.watch.stopped || stopped_without_final,
            stats: &self.stats,
            agents: self
                .agents
                .iter()
                .map(|a| AgentFacts {
                    pid: a.last_pid,
                    restarts: a.restarts.done(),
                    host: a
                        .host
                        .and_then(|h| self.remote.as_ref().map(|r| r.hosts[h].name.clone())),
                })
                .collect(),
            hosts: self.host_reports(),
            unknown_hosts: self
                .remote
                .as_ref()
                .map(|r| r.unknown.clone())
                .unwrap_or_default(),
            refused_hosts: self
                .remote
                .as_ref()
                .map(|r| r.refused.clone())
                .unwrap_or_default(),
            faults: &self.faults,
            plant_restarts: self.plant.restarts.done(),
            first_spawn_ns: self.first_spawn_ns,
            agents_spawned_ns: self.agents_spawned_ns,
            memory: self.memory,
            spares: self
                .spares
                .target()
                .max(self.config.children.scenario.run.spares),
            spares_started: self.spares.started,
            spares_used: self.spares.used,
        };
        Ok(facts.report()?)
    }
}

#[cfg(test)]
mod tests {
    use super::{LOOP_PERIOD, round_period};
    use std::time::Duration;

    #[test]
    fn a_round_lasts_half_a_slow_tick_and_never_less_than_the_loop_period() {
        assert_eq!(round_period(None), LOOP_PERIOD);
        assert_eq!(round_period(Some(1e6)), LOOP_PERIOD);
        assert_eq!(round_period(Some(1e7)), Duration::from_millis(5));
        assert_eq!(round_period(Some(1e12)), Duration::from_millis(50));
        assert_eq!(round_period(Some(f64::NAN)), LOOP_PERIOD);
    }
}
