//! The plant's tick loop, lockstep and realtime, and its checks of the agents' messages.
//!
//! Started by the supervisor (`--roster`), the plant obeys the supervisor's roster: it waits
//! only for agents that are up, holds the others still (u = 0) without waiting for them, and
//! accepts an agent's messages only with its current incarnation's token, read from that
//! incarnation's command board. Started by hand (no roster), every agent is expected, every
//! board is its agent's first incarnation's, and every message is believed.
//!
//! - [`slot`]: what the plant knows of one agent; [`swarm`]: the positions and the slots.
//! - [`admission`]: whether a message is taken, and from whom (a pure function).
//! - [`inbox`] reads the roster and the command boards; [`publish`] writes the state, the
//!   records and the cycle log.
//! - [`startup`]: before the first tick (the roster, the hellos, a restarted plant);
//!   [`tick`]: the parts of a tick; [`lockstep`] and [`realtime`]: the two tick loops.

mod admission;
mod inbox;
mod lockstep;
mod publish;
mod realtime;
mod slot;
mod startup;
mod swarm;
mod tick;

use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result};
use scenario::{Mode, Setup};
use wire::step_log::StepLogWriter;
use wire::{Bus, Limits, Namespace, WaitPolicy, Waiter};

use inbox::Inbox;
use publish::Outbox;
use swarm::Swarm;

/// How the plant runs, beyond the scenario.
#[derive(Debug, Clone)]
pub struct Options {
    pub epoch: u32,
    pub wait: WaitPolicy,
    /// How long before a realtime tick the plant stops sleeping and spins
    /// ([`wire::Schedule::spin`]).
    pub schedule_spin: Duration,
    pub cycle_log: Option<PathBuf>,
    pub period_log: Option<PathBuf>,
    /// Publish a trajectory record every this many ticks (and of the final state).
    pub record_every: Option<u64>,
    /// Publish every tick's step and the keyframe this plant starts from (a recording).
    pub record_steps: bool,
    /// Obey the supervisor's roster (wait for it at the start).
    pub roster: bool,
    /// The first tick: a restarted plant resumes here, from the setup's initial positions.
    pub start_tick: u64,
}

struct Plant {
    swarm: Swarm,
    inbox: Inbox,
    outbox: Outbox,
    /// The command doorbell: the agents ring it after each command.
    waiter: Waiter,
    /// The command doorbell before the first tick, blocking at once: the hellos of agents
    /// that start one by one come milliseconds apart, and a plant polling between them would
    /// take a core from the agents still starting.
    startup_waiter: Waiter,
    steps: u64,
    start_tick: u64,
    agent_timeout: Duration,
    startup_timeout: Duration,
    period: Duration,
    schedule_spin: Duration,
    /// Realtime, under SCHED_FIFO: wait for the agents' commands asleep until the last one
    /// (`Waiter::wait_for_rings`) instead of polling, then blocking on every ring.
    wait_for_last_answer: bool,
    max_command_age: Duration,
    /// When the state of the last tick was published.
    last_published: Option<Instant>,
    // Last: the node outlives its ports.
    bus: Bus,
}

pub fn run(namespace: &Namespace, setup: &Setup, options: &Options) -> Result<()> {
    let n = setup.formation.n();
    let spares = setup.scenario.run.spares;
    let bus = Bus::open(
        namespace,
        wire::names::PLANT_NODE,
        Limits::for_swarm(n, spares),
    )?;
    let state_service = bus.state_service()?;
    let telemetry_service = bus.telemetry_service()?;
    let state = bus.state_publisher(&state_service)?;
    let state_board = bus.state_board_writer(&bus.state_board(options.epoch)?)?;
    let state_bell = bus.doorbell(&bus.state_ready_service()?)?;
    let mut inbox = Inbox::open(&bus, n, options.epoch)?;
    let waiter = bus.waiter(&bus.command_ready_service()?, options.wait)?;
    let startup_waiter = bus.waiter(
        &bus.command_ready_service()?,
        WaitPolicy {
            poll: Duration::ZERO,
            ..options.wait
        },
    )?;
    let telemetry = bus.telemetry_publisher(&telemetry_service)?;
    let record = match options.record_every.is_some() || options.record_steps {
        true => Some(bus.record_publisher(&bus.record_service()?)?),
        false => None,
    };
    let step = match options.record_steps {
        true => Some(bus.step_publisher(&bus.step_service()?)?),
        false => None,
    };
    let start_tick = options.start_tick.min(setup.scenario.formation.steps);
    let step_log = match options.record_steps {
        true => {
            let ticks = setup.scenario.formation.steps - start_tick;
            let capacity = wire::step_log::capacity(n, ticks);
            match StepLogWriter::create(namespace, options.epoch, n, start_tick, capacity) {
                Ok(log) => Some(log),
                Err(e) => {
                    // The steps still reach the recording, as samples.
                    eprintln!("warning: plant: no step log ({e}); the steps go as samples");
                    None
                }
            }
        }
        false => None,
    };
    if options.roster {
        inbox.obey(bus.roster_subscriber(&bus.roster_service()?)?);
    }
    if spares > 0 {
        inbox.open_ahead();
    }
    let create = |path: &Option<PathBuf>, what: &str| -> Result<Option<BufWriter<File>>> {
        let Some(path) = path else {
            return Ok(None);
        };
        let file = File::create(path)
            .with_context(|| format!("cannot create the {what} {}", path.display()))?;
        Ok(Some(BufWriter::new(file)))
    };
    let cycle_log = create(&options.cycle_log, "cycle log")?;
    let period_log = create(&options.period_log, "period log")?;
    let s = &setup.scenario;
    let mut plant = Plant {
        swarm: Swarm::new(setup, options.epoch, options.roster),
        inbox,
        outbox: Outbox {
            state,
            state_board,
            state_bell,
            telemetry,
            record,
            record_every: options.record_every.filter(|&k| k > 0),
            step,
            step_log,
            cycle_log,
            period_log,
        },
        waiter,
        startup_waiter,
        steps: s.formation.steps,
        start_tick,
        agent_timeout: Duration::from_millis(s.run.agent_timeout_ms),
        startup_timeout: Duration::from_millis(s.run.startup_timeout_ms),
        period: Duration::from_secs_f64(1.0 / s.run.rate_hz),
        schedule_spin: options.schedule_spin,
        wait_for_last_answer: s.run.sched.fifo_priority().is_some(),
        max_command_age: Duration::from_secs_f64(s.run.max_command_age_ms / 1000.0),
        last_published: None,
        bus,
    };
    let resumed = options.start_tick > 0 || options.epoch > 0;
    let last = if plant.start(resumed)? {
        match plant.swarm.rules.mode {
            Mode::Lockstep => plant.run_lockstep()?,
            Mode::Realtime => plant.run_realtime()?,
        }
    } else {
        plant.start_tick
    };
    let stopped = last < plant.steps;
    plant.publish_final(last, stopped)?;
    plant.outbox.flush()
}
