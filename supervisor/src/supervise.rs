//! The supervision loop of `supervisor run`: start the plant and the agents, watch them, inject
//! the scenario's faults, replace what dies, and collect what the report needs.
//!
//! Every few milliseconds the supervisor drains the plant's telemetry, the state and the
//! trajectory records, reaps children that exited (`try_wait`) and decides:
//!
//! - **An agent died** (killed, crashed, or exited before the end): the roster marks it down at
//!   once, so the plant holds it still without waiting for it; its dead node's resources are
//!   removed; it is restarted per `restart` / `max_restarts` after `restart_backoff_ms`,
//!   doubling with every restart in a row that fails again (at most `restart_backoff_max_ms`;
//!   an agent that ran well for `restart_backoff_max_ms` starts over from the first delay),
//!   with a new incarnation and a new token.
//! - **An agent is hung**: connected, but the plant's records show no command of it used for
//!   `agent_timeout_ms` (measured on the plant's clock, so a slow supervisor never mistakes a
//!   live agent for a hung one). **An agent never connected**: no hello `startup_timeout_ms`
//!   after its start. Both are SIGKILLed and then handled as dead.
//! - **The plant died**: what it sent is drained, the last state it published (tick and
//!   positions) is kept, and a new plant is started with a higher epoch that resumes at that
//!   tick; the agents answer it by themselves. The record of the resumed tick is taken from the
//!   new plant only, so the telemetry and the trajectory log have every tick once.
//! - About once a second the namespace's dead nodes (processes it did not start, too) are
//!   cleaned.
//!
//! Every event is recorded with its time, tick, cause and recovery time (until the new agent's
//! first accepted command, or the new plant's first state).

use std::io::{IsTerminal as _, Write as _};
use std::process::ExitStatus;
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, bail};
use formation::{Mode, RestartPolicy, Setup, Vector2, analysis};
use supervisor::trajlog::LogMeter;
use wire::boards::{EpochWriter, INCARNATION_VAR};
use wire::payload::PlantEpoch;
use wire::payload::{RejectCause, RosterEntry, RosterHeader};
use wire::services::{
    ROSTER, RecordSubscriber, RosterPublisher, STATE, Services, StateSubscriber, TELEMETRY,
    TelemetrySubscriber,
};
use wire::{
    AgentTelemetry, Bus, Doorbell, Limits, Namespace, ReceiveError, SendError, TelemetryHeader,
    clock, signals,
};

use crate::faults::{self, Chaos, FaultKind, Plan};
use crate::run::{Live, RunArgs};
use crate::run_children::{Binaries, Children, Role};
use crate::run_log::Recorder;
use crate::run_report::{
    AgentReport, FaultEvent, FaultReport, Percentiles, RecoveryStats, Report, SymmetryReport,
    TheoryReport, TimingReport, TimingStats,
};

/// How long a stopped plant may take to publish its final state before it is killed.
const PLANT_STOP_GRACE: Duration = Duration::from_secs(5);
/// How long children may take to exit on their own at the end, and again after SIGTERM.
const EXIT_GRACE: Duration = Duration::from_secs(2);
/// The supervisor's loop period (telemetry and state are drained this often).
const LOOP_PERIOD: Duration = Duration::from_millis(2);
/// The live line is redrawn this often.
const LIVE_PERIOD: Duration = Duration::from_millis(200);
/// Dead nodes of the namespace are looked for at least this often...
const CLEAN_PERIOD: Duration = Duration::from_secs(1);
/// ...and at most this share of the time goes into it (listing nodes costs ~10 ms at n = 64).
const CLEAN_DUTY: u32 = 50;
/// The environment variable that gives an agent its token.
const TOKEN_VAR: &str = "FORMATION_TOKEN";

/// What the supervisor saw of the state.
struct Watch {
    /// The newest positions, `x_1, y_1, ...`.
    p: Vec<f64>,
    tick: u64,
    t: f64,
    /// Epoch of the newest state.
    epoch: Option<u32>,
    seen: bool,
    final_seen: bool,
    stopped: bool,
}

impl Watch {
    fn points(&self) -> Vec<Vector2<f64>> {
        self.p
            .chunks_exact(2)
            .map(|xy| Vector2::new(xy[0], xy[1]))
            .collect()
    }
}

/// Why the supervisor killed a process, kept until it is reaped.
#[derive(Debug, Clone, Copy)]
struct KillCause {
    cause: &'static str,
    injected: bool,
    at_ns: u64,
    /// The newest tick seen when it was killed.
    at_tick: u64,
}

/// One agent as the supervisor tracks it.
#[derive(Debug)]
struct AgentSlot {
    incarnation: u32,
    token: u64,
    /// [`RosterEntry::DOWN`], `STARTING`, `UP`.
    status: u32,
    /// The running process, until it is reaped.
    pid: Option<u32>,
    /// The newest process ever started.
    last_pid: u32,
    restarts: u32,
    /// Restarts in a row that did not stay up: the exponent of the backoff.
    failures: u32,
    /// When the current incarnation's first command was accepted.
    recovered_at: Option<Instant>,
    spawned_ns: u64,
    /// The plant has registered this incarnation.
    connected: bool,
    /// Plant clock: when its command was last used (or it connected, or the plant started).
    progress_ns: u64,
    restart_at: Option<Instant>,
    /// The event waiting for this agent's recovery.
    open_event: Option<usize>,
    /// SIGSTOPped by `--hang`.
    stopped: bool,
    kill: Option<KillCause>,
}

#[derive(Debug, Default)]
struct PlantSlot {
    epoch: u32,
    pid: Option<u32>,
    restarts: u32,
    restart_at: Option<Instant>,
    open_event: Option<usize>,
    kill: Option<KillCause>,
    exit: Option<ExitStatus>,
}

/// The supervisor's ports. The node drops last.
struct Ports {
    state: StateSubscriber,
    telemetry: TelemetrySubscriber,
    record: Option<RecordSubscriber>,
    roster: RosterPublisher,
    command_bell: Doorbell,
    /// Names the current plant epoch: which state board the agents read.
    epoch: EpochWriter,
    _services: Services,
    _bus: Bus,
}

struct Supervisor<'a> {
    args: &'a RunArgs,
    setup: &'a Setup,
    binaries: &'a Binaries,
    namespace: &'a Namespace,
    scenario_text: &'a str,
    n: usize,
    lockstep: bool,
    start: Instant,
    ports: Ports,
    children: Children,
    agents: Vec<AgentSlot>,
    plant: PlantSlot,
    plan: Plan,
    chaos: Option<Chaos>,
    events: Vec<FaultEvent>,
    killed: u64,
    restarted: u64,
    hung_injected: u64,
    chaos_skipped: u64,
    watch: Watch,
    stats: TimingStats,
    recorder: Option<Recorder>,
    roster_version: u64,
    roster_dirty: bool,
    clean_due: bool,
    last_clean: Instant,
    clean_period: Duration,
    /// The final state was seen or a stop was requested: no more faults or restarts.
    ending: bool,
    stop_sent: Option<Instant>,
    /// The run is over (the plant is gone for good).
    done: bool,
    /// Why the run failed, if it did.
    fatal: Option<String>,
    telemetry_scratch: Vec<AgentTelemetry>,
}

/// Runs the children and builds the report. Every child is reaped before this returns.
pub fn supervise(
    args: &RunArgs,
    setup: &Setup,
    binaries: &Binaries,
    namespace: &Namespace,
    scenario_text: &str,
    recorder: Option<Recorder>,
) -> Result<Report> {
    let n = setup.formation.n();
    let bus = Bus::open(namespace, "supervisor", Limits::for_n(n))?;
    let services = bus.create_all()?;
    let ports = Ports {
        state: bus.state_subscriber(&services.state)?,
        telemetry: bus.telemetry_subscriber(&services.telemetry)?,
        record: match &recorder {
            Some(_) => Some(bus.record_subscriber(&bus.record_service()?)?),
            None => None,
        },
        roster: bus.roster_publisher(&services.roster)?,
        command_bell: bus.doorbell(&services.command_ready)?,
        epoch: bus.epoch_writer(&services.epoch)?,
        _services: services,
        _bus: bus,
    };
    let start = Instant::now();
    let agents = (0..n)
        .map(|_| AgentSlot {
            incarnation: 0,
            token: faults::token(),
            status: RosterEntry::UP,
            pid: None,
            last_pid: 0,
            restarts: 0,
            failures: 0,
            recovered_at: None,
            spawned_ns: 0,
            connected: false,
            progress_ns: 0,
            restart_at: None,
            open_event: None,
            stopped: false,
            kill: None,
        })
        .collect();
    let mut sup = Supervisor {
        args,
        setup,
        binaries,
        namespace,
        scenario_text,
        n,
        lockstep: setup.scenario.mode == Mode::Lockstep,
        start,
        ports,
        children: Children::default(),
        agents,
        plant: PlantSlot::default(),
        plan: Plan::of(setup),
        chaos: Chaos::of(setup, start),
        events: Vec::new(),
        killed: 0,
        restarted: 0,
        hung_injected: 0,
        chaos_skipped: 0,
        watch: Watch {
            p: setup.initial.iter().flat_map(|p| [p.x, p.y]).collect(),
            tick: 0,
            t: 0.0,
            epoch: None,
            seen: false,
            final_seen: false,
            stopped: false,
        },
        stats: TimingStats::new(n)?,
        recorder,
        roster_version: 0,
        roster_dirty: false,
        clean_due: false,
        last_clean: start,
        clean_period: CLEAN_PERIOD,
        ending: false,
        stop_sent: None,
        done: false,
        fatal: None,
        telemetry_scratch: Vec::with_capacity(n),
    };
    let outcome = sup.run();
    // Whatever happened, no child outlives the run.
    sup.children.shutdown(EXIT_GRACE);
    outcome?;
    sup.finish()
}

impl Supervisor<'_> {
    fn now_ns() -> u64 {
        clock::monotonic_ns()
    }

    fn common_args(&self) -> Vec<String> {
        let mut args = vec![
            "--namespace".to_string(),
            self.namespace.name().to_string(),
            "--scenario".to_string(),
            "-".to_string(),
        ];
        if let Some(us) = self.args.poll_us {
            args.extend(["--poll-us".to_string(), us.to_string()]);
        }
        args
    }

    fn run(&mut self) -> Result<()> {
        // The plant learns every token before any agent can send one.
        self.publish_roster()?;
        self.spawn_plant()?;
        for i in 0..self.n {
            self.spawn_agent(i)?;
        }
        self.publish_roster()?;

        let live = match self.args.live {
            Live::Always => true,
            Live::Never => false,
            Live::Auto => std::io::stderr().is_terminal(),
        };
        let mut meter = LogMeter::new(&self.setup.formation);
        let child_poll = LOOP_PERIOD.max(Duration::from_micros(20) * self.n as u32);
        let mut last_child_poll = Instant::now();
        let mut last_live: Option<Instant> = None;
        while !self.done {
            self.drain()?;
            if last_child_poll.elapsed() >= child_poll {
                last_child_poll = Instant::now();
                self.poll_children()?;
            }
            if self.done {
                break;
            }
            if !self.ending {
                self.inject();
                self.restart_due()?;
            }
            self.handle_stop();
            if self.roster_dirty {
                self.publish_roster()?;
            }
            // A (re)started plant gets the current roster as soon as it subscribes.
            wire::services::offer_roster(&self.ports.roster)?;
            self.clean_dead_nodes();
            if live && last_live.is_none_or(|t| t.elapsed() >= LIVE_PERIOD) {
                last_live = Some(Instant::now());
                self.live_line(&mut meter);
            }
            if !self.done {
                std::thread::sleep(LOOP_PERIOD);
            }
        }
        if live {
            eprint!("\r\x1b[K");
        }
        // Take what the last plant left in the buffers.
        self.drain()?;
        Ok(())
    }

    fn live_line(&mut self, meter: &mut LogMeter) {
        let cnv = meter.measure(self.watch.t, &self.watch.points()).0.cnv_full;
        let cycle = self
            .stats
            .cycle_p99_us()
            .map_or("-".to_string(), |us| format!("{us:.0} us"));
        let faults = if self.events.is_empty() {
            String::new()
        } else {
            format!(
                "  faults {}  restarts {}",
                self.events.len(),
                self.restarted
            )
        };
        eprint!(
            "\r\x1b[Ktick {}/{}  t {:.2}  cnv_full {:.2e}  cycle p99 {}  agents {}/{}{}",
            self.watch.tick,
            self.setup.scenario.steps,
            self.watch.t,
            cnv,
            cycle,
            self.children.agents_alive(),
            self.n,
            faults
        );
        std::io::stderr().flush().ok();
    }

    /// Lockstep: the tick the plant stops at next (the next scheduled fault).
    fn pause_at(&self) -> u64 {
        if self.lockstep && !self.ending {
            self.plan.next_tick().unwrap_or(RosterHeader::NO_PAUSE)
        } else {
            RosterHeader::NO_PAUSE
        }
    }

    /// Publishes the roster and rings the plant's doorbell.
    fn publish_roster(&mut self) -> Result<()> {
        self.roster_version += 1;
        let header = RosterHeader {
            version: self.roster_version,
            pause_at: self.pause_at(),
            n: self.n as u32,
            reserved: 0,
        };
        let mut sample = self
            .ports
            .roster
            .loan_slice_uninit(self.n)
            .map_err(|e| SendError::new(ROSTER, e))?;
        *sample.user_header_mut() = header;
        let agents = &self.agents;
        let sample = sample.write_from_fn(|i| {
            agents
                .get(i)
                .map_or(RosterEntry::default(), |a| RosterEntry {
                    token: a.token,
                    pid: a.pid.unwrap_or(0),
                    incarnation: a.incarnation,
                    status: a.status,
                    reserved: 0,
                })
        });
        sample.send().map_err(|e| SendError::new(ROSTER, e))?;
        self.ports.command_bell.ring()?;
        self.roster_dirty = false;
        Ok(())
    }

    fn spawn_plant(&mut self) -> Result<()> {
        let mut args = self.common_args();
        args.extend(["--roster".to_string(), "--epoch".to_string()]);
        args.push(self.plant.epoch.to_string());
        // The agents follow the new plant to its state board.
        self.ports.epoch.write(PlantEpoch {
            epoch: self.plant.epoch,
            reserved: 0,
        });
        let resumed = self.plant.epoch > 0;
        if let Some(path) = &self.args.cycle_log
            && !resumed
        {
            args.push("--cycle-log".to_string());
            args.push(path.display().to_string());
        }
        if let Some(r) = &self.recorder {
            args.push("--record-every".to_string());
            args.push(r.every().to_string());
        }
        let text = if resumed {
            // Resume from the last state the supervisor saw.
            args.push("--start-tick".to_string());
            args.push(self.watch.tick.to_string());
            let mut scenario = self.setup.scenario.clone();
            scenario.initial = Some(
                self.watch
                    .p
                    .chunks_exact(2)
                    .map(|xy| [xy[0], xy[1]])
                    .collect(),
            );
            toml::to_string(&scenario).context("cannot serialize the resumed scenario")?
        } else {
            self.scenario_text.to_string()
        };
        let pid = self
            .children
            .start(Role::Plant, &self.binaries.plant, &args, &[], &text)?;
        self.plant.pid = Some(pid);
        // Silence while no plant ran is not an agent's fault.
        let now = Self::now_ns();
        for a in &mut self.agents {
            a.progress_ns = a.progress_ns.max(now);
        }
        Ok(())
    }

    /// Starts agent `i` with its current token (a restart takes a new incarnation first).
    fn spawn_agent(&mut self, i: usize) -> Result<u32> {
        let mut args = self.common_args();
        args.extend(["--id".to_string(), (i + 1).to_string()]);
        let env = [
            (TOKEN_VAR, self.agents[i].token.to_string()),
            (INCARNATION_VAR, self.agents[i].incarnation.to_string()),
        ];
        let pid = self.children.start(
            Role::Agent(i),
            &self.binaries.agent,
            &args,
            &env,
            self.scenario_text,
        )?;
        // A plant waiting for its roster gets it while the agents start.
        wire::services::offer_roster(&self.ports.roster)?;
        let now = Self::now_ns();
        let a = &mut self.agents[i];
        a.pid = Some(pid);
        a.last_pid = pid;
        a.spawned_ns = now;
        a.progress_ns = now;
        a.connected = false;
        a.recovered_at = None;
        self.roster_dirty = true;
        Ok(pid)
    }

    /// Drains the telemetry (liveness and statistics), the state and the trajectory records.
    fn drain(&mut self) -> Result<()> {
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
                    && let Some(ev) = self.events.get_mut(e)
                {
                    // The new plant's first tick: its state was published at published_ns.
                    ev.recovered_tick = Some(header.tick);
                    ev.recovery_ms =
                        Some(header.published_ns.saturating_sub(ev.fault_ns) as f64 / 1e6);
                }
                self.observe(&header, &agents);
                self.stats.record(&header, &agents);
            }
            self.telemetry_scratch = agents;
        }
        self.drain_state()?;
        if let (Some(r), Some(sub)) = (&mut self.recorder, &self.ports.record) {
            r.drain(sub)?;
        }
        Ok(())
    }

    fn drain_state(&mut self) -> Result<()> {
        while let Some(sample) = self
            .ports
            .state
            .receive()
            .map_err(|e| ReceiveError::new(STATE, e))?
        {
            let h = *sample.user_header();
            let payload = sample.payload();
            // A dead plant's samples are not the current plant's.
            if payload.len() != self.watch.p.len() || h.epoch != self.plant.epoch {
                continue;
            }
            let w = &mut self.watch;
            w.p.copy_from_slice(payload);
            w.tick = h.tick;
            w.t = h.t;
            w.epoch = Some(h.epoch);
            w.seen = true;
            if h.is_final() {
                w.final_seen = true;
                w.stopped = h.is_stopped();
                self.ending = true;
            }
        }
        Ok(())
    }

    /// What one telemetry record of the current plant says of the agents: connected, their
    /// command used (a recovery, an agent now up), hung, never connected.
    fn observe(&mut self, h: &TelemetryHeader, agents: &[AgentTelemetry]) {
        if h.is_final() {
            return;
        }
        let s = &self.setup.scenario;
        let agent_timeout_ns = s.agent_timeout_ms.saturating_mul(1_000_000);
        let startup_timeout_ns = s.startup_timeout_ms.saturating_mul(1_000_000);
        let mut to_kill = Vec::new();
        for (i, a) in agents.iter().enumerate() {
            let Some(slot) = self.agents.get_mut(i) else {
                break;
            };
            if slot.pid.is_none() || slot.kill.is_some() {
                continue;
            }
            let registered = a.incarnation == slot.incarnation;
            if registered && !slot.connected {
                slot.connected = true;
                slot.progress_ns = slot.progress_ns.max(h.sent_ns);
            }
            let used = !h.is_startup() && registered && a.status == AgentTelemetry::USED;
            if used {
                slot.progress_ns = h.sent_ns;
                if slot.recovered_at.is_none() {
                    slot.recovered_at = Some(Instant::now());
                }
                if slot.status == RosterEntry::STARTING {
                    slot.status = RosterEntry::UP;
                    self.roster_dirty = true;
                }
                if let Some(e) = slot.open_event.take()
                    && let Some(ev) = self.events.get_mut(e)
                {
                    let latency = if a.latency_ns == AgentTelemetry::NONE {
                        0
                    } else {
                        u64::from(a.latency_ns)
                    };
                    let accepted_ns = h.published_ns.saturating_add(latency);
                    ev.recovered_tick = Some(h.tick);
                    ev.recovery_ms = Some(accepted_ns.saturating_sub(ev.fault_ns) as f64 / 1e6);
                }
            } else if !slot.connected {
                if h.sent_ns > slot.spawned_ns.saturating_add(startup_timeout_ns) {
                    to_kill.push((i, "never-connected", false));
                }
            } else if !h.is_startup()
                && h.sent_ns > slot.progress_ns.saturating_add(agent_timeout_ns)
            {
                to_kill.push((i, "hung", slot.stopped));
            }
        }
        for (i, cause, injected) in to_kill {
            self.kill_agent(i, cause, injected);
        }
    }

    /// SIGKILLs agent `i`'s process and marks it down at once (the exit is handled when it is
    /// reaped). False if it has none.
    fn kill_agent(&mut self, i: usize, cause: &'static str, injected: bool) -> bool {
        let Some(slot) = self.agents.get_mut(i) else {
            return false;
        };
        let Some(pid) = slot.pid else {
            return false;
        };
        if slot.kill.is_some() || !self.children.signal_pid(pid, platform::Signal::Kill) {
            return false;
        }
        slot.kill = Some(KillCause {
            cause,
            injected,
            at_ns: Self::now_ns(),
            at_tick: self.watch.tick,
        });
        slot.status = RosterEntry::DOWN;
        self.killed += 1;
        self.roster_dirty = true;
        true
    }

    /// The scenario's faults whose tick has come, and the chaos monkey.
    fn inject(&mut self) {
        if let Some(t) = self.plan.next_tick() {
            // Lockstep: the plant stops after publishing the state of tick t (pause_at).
            let plant_there =
                self.plant.pid.is_some() && self.watch.epoch == Some(self.plant.epoch);
            if plant_there && self.watch.tick >= t {
                for fault in self.plan.take_due(self.watch.tick) {
                    match fault {
                        FaultKind::Kill(i) => {
                            self.kill_agent(i, "killed", true);
                        }
                        FaultKind::Hang(i) => self.hang_agent(i),
                        FaultKind::KillPlant => self.kill_plant(),
                    }
                }
                // Let the plant go on (to the next fault's tick).
                self.roster_dirty = true;
            }
        }
        if let Some(victim) = self.chaos.as_mut().and_then(|c| c.due(Instant::now()))
            && !self.kill_agent(victim, "chaos", true)
        {
            self.chaos_skipped += 1;
        }
    }

    fn hang_agent(&mut self, i: usize) {
        if let Some(slot) = self.agents.get_mut(i)
            && let Some(pid) = slot.pid
            && slot.kill.is_none()
            && self.children.signal_pid(pid, platform::Signal::Stop)
        {
            slot.stopped = true;
            self.hung_injected += 1;
        }
    }

    fn kill_plant(&mut self) {
        if let Some(pid) = self.plant.pid
            && self.plant.kill.is_none()
            && self.children.signal_pid(pid, platform::Signal::Kill)
        {
            self.plant.kill = Some(KillCause {
                cause: "plant-killed",
                injected: true,
                at_ns: Self::now_ns(),
                at_tick: self.watch.tick,
            });
            self.killed += 1;
        }
    }

    fn poll_children(&mut self) -> Result<()> {
        for (role, pid, status) in self.children.poll() {
            match role {
                Role::Plant => self.plant_exited(pid, status)?,
                Role::Agent(i) => self.agent_exited(i, pid, status)?,
            }
        }
        Ok(())
    }

    fn restart_wanted(&self, status: ExitStatus, killed: bool) -> bool {
        match self.setup.scenario.restart {
            RestartPolicy::Always => true,
            RestartPolicy::OnFailure => killed || !status.success(),
            RestartPolicy::Never => false,
        }
    }

    fn event(
        &mut self,
        agent: Option<usize>,
        fault: KillCause,
        pid: u32,
        status: ExitStatus,
        restarted: bool,
    ) -> usize {
        let KillCause {
            cause,
            injected,
            at_ns: fault_ns,
            at_tick: tick,
        } = fault;
        self.events.push(FaultEvent {
            time_s: self.start.elapsed().as_secs_f64(),
            tick,
            agent: agent.map(|i| i + 1),
            cause,
            injected,
            pid,
            exit: status.to_string(),
            restarted,
            new_pid: None,
            recovered_tick: None,
            recovery_ms: None,
            fault_ns,
        });
        self.events.len() - 1
    }

    fn agent_exited(&mut self, i: usize, pid: u32, status: ExitStatus) -> Result<()> {
        let Some(slot) = self.agents.get_mut(i) else {
            return Ok(());
        };
        if slot.pid != Some(pid) {
            return Ok(());
        }
        let kill = slot.kill.take();
        slot.pid = None;
        slot.status = RosterEntry::DOWN;
        slot.connected = false;
        slot.stopped = false;
        self.roster_dirty = true;
        self.clean_due = true;
        if status.success() && kill.is_none() {
            // Agents exit 0 on the final state, which may not be drained yet.
            self.drain_state()?;
        }
        if self.ending {
            return Ok(());
        }
        let killed = kill.is_some();
        let fault = kill.unwrap_or(KillCause {
            cause: "exited",
            injected: false,
            at_ns: Self::now_ns(),
            at_tick: self.watch.tick,
        });
        let restarts = self.agents[i].restarts;
        let restart =
            self.restart_wanted(status, killed) && restarts < self.setup.scenario.max_restarts;
        if !killed {
            eprintln!(
                "supervisor: agent {} (pid {pid}) exited before the end ({status}){}",
                i + 1,
                if restart { "; restarting it" } else { "" }
            );
        }
        let e = self.event(Some(i), fault, pid, status, restart);
        let stable = Duration::from_millis(self.setup.scenario.restart_backoff_max_ms);
        let slot = &mut self.agents[i];
        // The backoff grows while restarts fail in a row; an agent that ran well for the
        // longest backoff starts over from the first delay.
        if slot.recovered_at.is_some_and(|t| t.elapsed() >= stable) {
            slot.failures = 0;
        }
        if restart {
            slot.restart_at = Some(Instant::now() + faults::backoff(self.setup, slot.failures));
            slot.failures = slot.failures.saturating_add(1);
            slot.open_event = Some(e);
        } else {
            slot.open_event = None;
        }
        Ok(())
    }

    fn plant_exited(&mut self, pid: u32, status: ExitStatus) -> Result<()> {
        if self.plant.pid != Some(pid) {
            return Ok(());
        }
        self.plant.pid = None;
        // What the plant sent before it died is still there.
        self.drain()?;
        let kill = self.plant.kill.take();
        if self.watch.final_seen {
            self.plant.exit = Some(status);
            self.done = true;
            return Ok(());
        }
        if self.ending {
            // Stopped before it published a final state (or killed after the grace).
            self.plant.exit = Some(status);
            self.done = true;
            return Ok(());
        }
        let killed = kill.is_some();
        let fault = kill.unwrap_or(KillCause {
            cause: "plant-died",
            injected: false,
            at_ns: Self::now_ns(),
            at_tick: self.watch.tick,
        });
        // The new plant does the tick of the last state again: drop what was seen of it.
        let resume = self.watch.tick;
        self.stats.rewind(resume);
        if let Some(r) = &mut self.recorder {
            r.rewind(resume)?;
        }
        self.clean_due = true;
        let restart = self.restart_wanted(status, killed)
            && self.plant.restarts < self.setup.scenario.max_restarts;
        if !killed {
            eprintln!(
                "supervisor: the plant (pid {pid}) died at tick {resume} ({status}){}",
                if restart { "; restarting it" } else { "" }
            );
        }
        let e = self.event(None, fault, pid, status, restart);
        if restart {
            self.plant.restart_at =
                Some(Instant::now() + faults::backoff(self.setup, self.plant.restarts));
            self.plant.open_event = Some(e);
        } else {
            self.plant.exit = Some(status);
            let policy = match self.setup.scenario.restart {
                RestartPolicy::Always => "always",
                RestartPolicy::OnFailure => "on-failure",
                RestartPolicy::Never => "never",
            };
            self.fatal = Some(format!(
                "the plant died at tick {resume} ({status}) and is not restarted (restart = \
                 {policy}, {} of max_restarts = {} done)",
                self.plant.restarts, self.setup.scenario.max_restarts
            ));
            self.done = true;
        }
        Ok(())
    }

    /// Starts what is due for a restart.
    fn restart_due(&mut self) -> Result<()> {
        let now = Instant::now();
        if self.plant.restart_at.is_some_and(|t| now >= t) {
            self.plant.restart_at = None;
            // The dead plant's ports are removed before its successor opens its own.
            self.clean_due = true;
            self.clean_dead_nodes();
            self.plant.epoch += 1;
            self.plant.restarts += 1;
            self.restarted += 1;
            if self.roster_dirty {
                self.publish_roster()?;
            }
            self.spawn_plant()?;
            if let (Some(e), Some(pid)) = (self.plant.open_event, self.plant.pid)
                && let Some(ev) = self.events.get_mut(e)
            {
                ev.new_pid = Some(pid);
            }
        }
        for i in 0..self.n {
            if self.agents[i].restart_at.is_none_or(|t| now < t) {
                continue;
            }
            if self.clean_due {
                self.clean_dead_nodes();
            }
            let slot = &mut self.agents[i];
            slot.restart_at = None;
            slot.incarnation += 1;
            slot.restarts += 1;
            slot.token = faults::token();
            slot.status = RosterEntry::STARTING;
            self.restarted += 1;
            // The plant knows the new token before the new process can send it.
            self.publish_roster()?;
            match self.spawn_agent(i) {
                Ok(pid) => {
                    if let Some(e) = self.agents[i].open_event
                        && let Some(ev) = self.events.get_mut(e)
                    {
                        ev.new_pid = Some(pid);
                    }
                }
                Err(e) => {
                    eprintln!("supervisor: cannot restart agent {}: {e:#}", i + 1);
                    self.agents[i].status = RosterEntry::DOWN;
                    self.agents[i].open_event = None;
                    self.roster_dirty = true;
                }
            }
        }
        Ok(())
    }

    /// Ctrl-C or SIGTERM: the plant is asked to publish its final state; nothing is restarted.
    fn handle_stop(&mut self) {
        if signals::stop_requested() && self.stop_sent.is_none() {
            self.stop_sent = Some(Instant::now());
            self.ending = true;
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

    /// Removes the resources of the namespace's dead nodes, right after a death and about
    /// once a second (for processes the supervisor did not start).
    fn clean_dead_nodes(&mut self) {
        if !self.clean_due && self.last_clean.elapsed() < self.clean_period {
            return;
        }
        let t = Instant::now();
        if let Err(e) = self.namespace.clean_dead_nodes() {
            eprintln!("supervisor: warning: {e}");
        }
        self.clean_period = CLEAN_PERIOD.max(t.elapsed() * CLEAN_DUTY);
        self.last_clean = Instant::now();
        self.clean_due = false;
    }

    fn finish(mut self) -> Result<Report> {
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
        if let Some(r) = self.recorder.take() {
            if r.lost > 0 {
                eprintln!(
                    "supervisor: warning: {} trajectory records were lost (the log has gaps)",
                    r.lost
                );
            }
            r.finish()?;
        }
        self.stats.flush();
        if self.stats.lost > 0 {
            eprintln!(
                "supervisor: warning: {} telemetry records were missed: the held ticks and \
                 timing in the report are incomplete",
                self.stats.lost
            );
        }
        self.report(stopped_without_final)
    }

    fn report(&self, stopped_without_final: bool) -> Result<Report> {
        let setup = self.setup;
        let f = &setup.formation;
        let s = &setup.scenario;
        let n = f.n();
        let watch = &self.watch;
        let stats = &self.stats;
        let mut meter = LogMeter::new(f);
        let final_points = watch.points();
        let (sym_final, reference) = meter.measure(watch.t, &final_points);
        let (sym_initial, _) = meter.measure(0.0, &setup.initial);
        let cnv_reduction = if sym_initial.cnv_full > 0.0 {
            sym_final.cnv_full / sym_initial.cnv_full
        } else {
            0.0
        };
        let steady_state = analysis::steady_state(f, &setup.initial)
            .map(|(p, _)| p.iter().map(|v| [v.x, v.y]).collect());
        let last = stats.last.unwrap_or_default();
        let nominal_ns = (s.mode == Mode::Realtime).then(|| 1e9 / s.rate_hz);
        let jitter = stats.jitter(nominal_ns)?;
        let ticks = watch.tick;
        let wall_s = match stats.first_published_ns {
            Some(first) if last.published_ns > first => (last.published_ns - first) as f64 / 1e9,
            _ => 0.0,
        };
        let agents = self
            .agents
            .iter()
            .enumerate()
            .map(|(i, a)| {
                let held = stats.held.get(i).cloned().unwrap_or_default();
                AgentReport {
                    id: i + 1,
                    pid: a.last_pid,
                    restarts: a.restarts,
                    commands: stats.commands.get(i).copied().unwrap_or(0),
                    held_ticks: held.iter().map(|r| r[1] - r[0] + 1).sum(),
                    held,
                }
            })
            .collect();
        let rejected_by_cause = RejectCause::ALL
            .iter()
            .map(|&c| (c.name(), stats.rejected[c as usize]))
            .collect();
        let recovery = RecoveryStats::of(
            self.events
                .iter()
                .filter(|e| e.agent.is_some())
                .filter_map(|e| e.recovery_ms)
                .collect(),
        );
        Ok(Report {
            n,
            law: f.law().name().to_string(),
            mode: s.mode.name().to_string(),
            ticks,
            t: watch.t,
            stopped: watch.stopped || stopped_without_final,
            namespace: self.namespace.name().to_string(),
            final_positions: final_points.iter().map(|v| [v.x, v.y]).collect(),
            steady_state,
            reference,
            symmetry: SymmetryReport {
                edge_max: sym_final.edge_max,
                self_max: sym_final.self_max,
                cnv_full: sym_final.cnv_full,
                cnv_reduction,
            },
            theory: TheoryReport {
                null_dim: setup.spectrum.null_dim,
                lambda_min: setup.spectrum.lambda_min,
                lambda_max: setup.spectrum.lambda_max,
                dt_max: setup.spectrum.dt_max(),
            },
            timing: TimingReport {
                cycle_us: Percentiles::of(&stats.cycle),
                period_jitter_us: Percentiles::of(&jitter),
                command_latency_us: Percentiles::of(&stats.latency),
                degraded_ticks: stats.degraded_ticks,
                deadline_misses: stats.deadline_misses,
                stale_commands: stats.stale,
                wall_s,
                ticks_per_s: if wall_s > 0.0 {
                    stats.records as f64 / wall_s
                } else {
                    0.0
                },
                telemetry_lost: stats.lost,
            },
            agents,
            faults: FaultReport {
                killed: self.killed,
                restarted: self.restarted,
                rejected_commands: stats.rejected.iter().sum(),
                rejected_by_cause,
                plant_restarts: u64::from(self.plant.restarts),
                hung_injected: self.hung_injected,
                chaos_skipped: self.chaos_skipped,
                recovery_ms: recovery,
                events: self.events.clone(),
            },
        })
    }
}
