//! `plant`: owns the positions of the swarm and advances time.
//!
//! Every tick it writes the state (the `2n` positions, each stamped with the tick, and a header
//! with the tick, `t = k dt` and its epoch) to its state board in shared memory, rings the state
//! doorbell and publishes the same state as a zero-copy sample for observers; it reads the
//! agents' velocity commands from their command boards and integrates `p_i += dt * u_i` (forward Euler, the same f64 operations as
//! `Formation::euler`). After each tick it publishes one telemetry record for the supervisor.
//!
//! Normally started by `supervisor run`, which picks the namespace, passes the scenario on stdin
//! and gives `--roster`: the plant then obeys the supervisor's roster (who is up, with which
//! token) and refuses every message that does not carry its agent's current token, or that
//! is found on another agent's command board. A plant the supervisor
//! restarts gets `--epoch E --start-tick K` and the scenario with `initial` set to the last
//! published positions, and resumes at tick K. SIGINT/SIGTERM end the run early: the plant
//! still publishes a final state.

mod plant;

use std::path::PathBuf;
use std::process::ExitCode;

use scenario::Scenario;
use wire::{Namespace, Schedule, WaitPolicy};

/// The plant process of a formation run: owns the state, publishes it every tick and integrates
/// the agents' commands (lockstep or realtime, as the scenario says).
/// The plant's flags: the same for the standalone `plant` binary and for `supervisor plant`.
#[derive(Debug, Clone, clap::Args)]
#[command(
    after_help = "Environment:\n  FORMATION_CPU_PIN  `spread` (default): pin this process to one CPU, the \
                  agents to the others in turn; `off`: let the scheduler place it."
)]
pub struct Args {
    /// Namespace of the run (`[a-z0-9]`), as picked by the supervisor.
    #[arg(long)]
    pub namespace: Namespace,
    /// Scenario TOML file, or `-` to read it from stdin.
    #[arg(long, value_name = "FILE", default_value = "-")]
    pub scenario: String,
    /// Incarnation of this plant; a restarted plant gets a higher one.
    #[arg(long, default_value_t = 0)]
    pub epoch: u32,
    /// Microseconds of cooperative polling (check, yield) before blocking [default: 200, or
    /// 10 per agent when that is more].
    #[arg(long)]
    pub poll_us: Option<u64>,
    /// Write every tick's cycle time (state published -> last command in) to FILE: one line per
    /// tick in tick order, the time in integer nanoseconds, or `-` for a tick whose commands
    /// were not all in (lockstep timeout, realtime deadline).
    #[arg(long, value_name = "FILE")]
    pub cycle_log: Option<PathBuf>,
    /// Write every tick's period (its state's stamp since the previous tick's) to FILE: one
    /// line per tick in tick order, the time in integer nanoseconds, `-` for the first tick.
    /// In realtime mode a tick is stamped when the wait for it ended.
    #[arg(long, value_name = "FILE")]
    pub period_log: Option<PathBuf>,
    /// Publish every K-th tick's positions and commands, and the final state, on the trajectory
    /// record service (the supervisor writes them to its `--log`).
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    pub record_every: Option<u64>,
    /// Publish every tick's step (each agent's `u` as integrated, the tick it answered, why)
    /// and the positions this plant starts from, on the step and trajectory record services
    /// (the supervisor writes them to its `--record` file).
    #[arg(long)]
    pub record_steps: bool,
    /// Obey the supervisor's roster: wait for it at the start, wait only for agents it says are
    /// up, accept an agent's messages only with its incarnation's token.
    #[arg(long)]
    pub roster: bool,
    /// Resume at tick K: the scenario's `initial` positions are those of tick K.
    #[arg(long, value_name = "K", default_value_t = 0)]
    pub start_tick: u64,
}

/// Exit code for input the user can fix (bad scenario, bad flag).
const EXIT_BAD_INPUT: u8 = 2;

/// Runs the plant process with `args`; the exit code says how it ended (2: bad input).
pub fn main(args: Args) -> ExitCode {
    // First: a process whose supervisor is gone must not run, and it dies with it.
    if let Err(e) = wire::parent::tie_to_supervisor() {
        eprintln!("error: plant: {e}");
        return ExitCode::FAILURE;
    }
    // Next, so that a stop request that comes early is a clean stop, not a kill.
    if let Err(e) = wire::signals::install_stop_handler() {
        eprintln!("error: plant: {e}");
        return ExitCode::FAILURE;
    }
    wire::init_logging();
    let setup = match Scenario::load(&args.scenario).and_then(|s| s.build_trusted()) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: plant: {e}");
            return ExitCode::from(EXIT_BAD_INPUT);
        }
    };
    if let Err(e) = wire::affinity::apply_from_env(wire::affinity::Role::Plant, &args.namespace) {
        eprintln!("error: plant: {e}");
        return ExitCode::from(EXIT_BAD_INPUT);
    }
    let wait = args.poll_us.map_or_else(
        || WaitPolicy::for_agents(setup.formation.n()),
        WaitPolicy::with_poll_us,
    );
    let run = &setup.scenario.run;
    let (wait, schedule_spin) = match run.sched.fifo_priority() {
        None => (wait, Schedule::SPIN),
        Some(priority) => {
            if let Err(e) = platform::sched::enter_realtime(priority) {
                eprintln!("error: plant: sched {}: {e}", run.sched);
                return ExitCode::from(EXIT_BAD_INPUT);
            }
            (wait.under_fifo(run.sched_agents), Schedule::SPIN_FIFO)
        }
    };
    let options = plant::Options {
        epoch: args.epoch,
        wait,
        schedule_spin,
        cycle_log: args.cycle_log,
        period_log: args.period_log,
        record_every: args.record_every,
        record_steps: args.record_steps,
        roster: args.roster,
        start_tick: args.start_tick,
    };
    match plant::run(&args.namespace, &setup, &options) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: plant: {e:#}");
            ExitCode::FAILURE
        }
    }
}
