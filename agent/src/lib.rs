//! `agent --id I`: one agent of the swarm, as its own OS process.
//!
//! It waits for the plant's state (polling the state doorbell cooperatively, then blocking on
//! it), reads only its own and its tree neighbours' positions from the plant's state board,
//! evaluates its local law from the formation core and writes its velocity command, stamped with
//! the tick it answers, to its command board. Until the
//! first state arrives it says hello, so the plant knows it is connected before tick 0. It exits
//! on the plant's final state, or on SIGINT/SIGTERM.
//!
//! Normally started by `supervisor run`, which picks the namespace, passes the scenario on
//! stdin and gives the agent the token of its incarnation in the environment variable
//! `FORMATION_TOKEN`. The agent stamps every message with it; a plant run by the supervisor
//! refuses messages without the current token, so an agent started by hand cannot steer.
//! When the plant restarts (a new epoch) the agent answers the new plant's states by itself.

mod step;

use std::process::ExitCode;

use scenario::{Mode, Scenario};
use wire::env::{INCARNATION_VAR, TOKEN_VAR};
use wire::{Namespace, WaitPolicy};

/// One agent process of a formation run.
/// The agent's flags: the same for the standalone `agent` binary and for `supervisor agent`.
#[derive(Debug, Clone, clap::Args)]
#[command(
    after_help = "Environment:\n  FORMATION_TOKEN  The secret of this agent's incarnation (a u64), given by the \
                  supervisor.\n                   A plant run by the supervisor refuses every message \
                  without the current token.\n  FORMATION_INCARNATION  This agent's incarnation (a u32, default 0): which command board it writes.\n  FORMATION_CPU_PIN  `spread` (default): pin this process to one CPU, the run's \
                  processes spread evenly; `off`: let the scheduler place it."
)]
pub struct Args {
    /// This agent's label, 1-based (1..=n).
    #[arg(long)]
    pub id: usize,
    /// Namespace of the run (`[a-z0-9]`), as picked by the supervisor.
    #[arg(long)]
    pub namespace: Namespace,
    /// Scenario TOML file, or `-` to read it from stdin.
    #[arg(long, value_name = "FILE", default_value = "-")]
    pub scenario: String,
    /// Microseconds of cooperative polling (check, yield) before blocking [default: 200, or
    /// 10 per agent when that is more].
    #[arg(long)]
    pub poll_us: Option<u64>,
}

/// Exit code for input the user can fix (bad scenario, bad flag).
const EXIT_BAD_INPUT: u8 = 2;

/// The number in environment variable `var`: 0 when unset, an error when it is not one.
fn from_env<T: std::str::FromStr + Default>(var: &str, what: &str) -> Result<T, String> {
    match std::env::var(var) {
        Err(std::env::VarError::NotPresent) => Ok(T::default()),
        Err(std::env::VarError::NotUnicode(_)) => Err(format!("{var} is not a number")),
        Ok(text) => text
            .trim()
            .parse()
            .map_err(|_| format!("{var} must be {what}, got `{text}`")),
    }
}

/// Runs the agent process with `args`; the exit code says how it ended (2: bad input).
pub fn main(args: Args) -> ExitCode {
    // First, so that a stop request that comes early is a clean stop, not a kill.
    if let Err(e) = wire::signals::install_stop_handler() {
        eprintln!("error: agent: {e}");
        return ExitCode::FAILURE;
    }
    wire::init_logging();
    let setup = match Scenario::load(&args.scenario).and_then(|s| s.build()) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: agent {}: {e}", args.id);
            return ExitCode::from(EXIT_BAD_INPUT);
        }
    };
    let n = setup.formation.n();
    if args.id == 0 || args.id > n {
        eprintln!("error: agent: --id must be in 1..={n}, got {}", args.id);
        return ExitCode::from(EXIT_BAD_INPUT);
    }
    let ids = from_env::<u64>(TOKEN_VAR, "an unsigned 64-bit number").and_then(|token| {
        from_env::<u32>(INCARNATION_VAR, "an unsigned 32-bit number").map(|inc| (token, inc))
    });
    let (token, incarnation) = match ids {
        Ok(ids) => ids,
        Err(e) => {
            eprintln!("error: agent {}: {e}", args.id);
            return ExitCode::from(EXIT_BAD_INPUT);
        }
    };
    let law = setup.formation.agent_law(args.id - 1);
    let wait = args
        .poll_us
        .map_or_else(|| WaitPolicy::for_agents(n), WaitPolicy::with_poll_us);
    // Realtime states come on the plant's schedule: sleep between them, wake before the next.
    let wait = match setup.scenario.run.mode {
        Mode::Realtime => wait.paced(),
        Mode::Lockstep => wait,
    };
    let role = wire::affinity::Role::Agent(args.id - 1);
    if let Err(e) = wire::affinity::apply_from_env(role, &args.namespace) {
        eprintln!("error: agent {}: {e}", args.id);
        return ExitCode::from(EXIT_BAD_INPUT);
    }
    // With `sched_agents` the agents take the plant's realtime priority (after `paced`: the
    // policy's lead is the realtime one).
    let run = &setup.scenario.run;
    let wait = match run.sched.fifo_priority().filter(|_| run.sched_agents) {
        None => wait,
        Some(priority) => {
            if let Err(e) = platform::sched::enter_realtime(priority) {
                eprintln!("error: agent {}: sched {}: {e}", args.id, run.sched);
                return ExitCode::from(EXIT_BAD_INPUT);
            }
            wait.under_fifo(true)
        }
    };
    match step::run(&args.namespace, n, law, wait, token, incarnation) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: agent {}: {e:#}", args.id);
            ExitCode::FAILURE
        }
    }
}
