//! `agent --id I`: one agent of the swarm, as its own OS process.
//!
//! It waits for the plant's state (polling the state doorbell cooperatively, then blocking on
//! it), reads only its own and its neighbours' positions from the plant's state board, calls
//! its [`Controller`] (the built-in law of the scenario, or a user's, see [`serve`]) and writes
//! its velocity command, stamped with the tick it answers, to its command board. Until the
//! first state arrives it says hello, so the plant knows it is connected before tick 0. It exits
//! on the plant's final state, or on SIGINT/SIGTERM.
//!
//! Normally started by `supervisor run`, which picks the namespace, passes the scenario on
//! stdin and gives the agent the token of its incarnation in the environment variable
//! `FORMATION_TOKEN`. The agent stamps every message with it; a plant run by the supervisor
//! refuses messages without the current token, so an agent started by hand cannot steer.
//! When the plant restarts (a new epoch) the agent answers the new plant's states by itself.

pub mod offline;
mod step;

use std::io::{BufRead, Write as _};
use std::process::ExitCode;
use std::time::Duration;

use controller::{Builtin, RunInfo};
use scenario::{Mode, Scenario, Setup};
use wire::affinity::Role;
use wire::env::{INCARNATION_VAR, TOKEN_VAR};
use wire::{Namespace, WaitPolicy, spare};

pub use controller::{
    Controller, ControllerError, Neighbours, Observation, Params, RunInfo as Run, toml,
};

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
    #[arg(long, required_unless_present = "spare")]
    pub id: Option<usize>,
    /// Start as a spare: join the run (reading the scenario from stdin up to a NUL byte), say
    /// `ready` on stdout, then wait on stdin for the line `<id> <incarnation> <token>` of the
    /// agent to become (as `supervisor run --spares` starts them). A spare writes no command
    /// board before that line; the end of stdin before it ends the process.
    #[arg(long, conflicts_with = "id")]
    pub spare: bool,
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

/// The nice value of a spare until its first answer.
const SPARE_NICE: i32 = -10;

/// Exit code for input the user can fix (bad scenario, bad flag).
const EXIT_BAD_INPUT: u8 = 2;

/// Exit code of a failed agent (the runtime's error).
const FAILURE: u8 = 1;

/// Exit code of an agent whose controller failed ([`wire::EXIT_CONTROLLER_FAILED`]).
const CONTROLLER_FAILED: u8 = wire::EXIT_CONTROLLER_FAILED as u8;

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

/// Runs the agent process with `args` and the scenario's built-in law; the exit code says how
/// it ended (2: bad input).
pub fn main(args: Args) -> ExitCode {
    ExitCode::from(start(args, |setup, agent| {
        Ok(Builtin::new(setup.formation.agent_law(agent)))
    }))
}

/// The command line of a controller's own executable: the agent's flags.
#[derive(Debug, clap::Parser)]
#[command(
    about = "One agent of a formation run, with its own controller (started by `supervisor run \
             --controller`)"
)]
struct ServeCli {
    #[command(flatten)]
    args: Args,
}

/// Runs this process as one agent of a run, with `controller` as its law: the whole agent
/// (its connection, hellos, spares, torn reads, the stop signal) and the command line that
/// `supervisor run --controller PATH` gives it. The executable of a controller of your own:
///
/// ```no_run
/// use agent::{Controller, ControllerError, Observation};
///
/// #[derive(Default)]
/// struct Still;
///
/// impl Controller for Still {
///     fn step(&mut self, _: &Observation<'_>) -> Result<[f64; 2], ControllerError> {
///         Ok([0.0, 0.0])
///     }
/// }
///
/// fn main() -> std::process::ExitCode {
///     agent::serve(Still)
/// }
/// ```
pub fn serve<C: Controller>(controller: C) -> ExitCode {
    ExitCode::from(serve_with_args(std::env::args_os(), controller))
}

/// [`serve`] with the command line `argv` (its first item is the program's name); returns the
/// process's exit code (0: the run ended; 1: it failed, the controller's error printed; 2: bad
/// input), for a binding that ends its process itself.
pub fn serve_with_args<C, I, T>(argv: I, controller: C) -> u8
where
    C: Controller,
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let argv: Vec<std::ffi::OsString> = argv.into_iter().map(Into::into).collect();
    if argv.iter().any(|a| a == "--offline") {
        return match <offline::OfflineCli as clap::Parser>::try_parse_from(&argv) {
            Ok(cli) => offline::run(&cli, controller),
            Err(e) => {
                let code = if e.use_stderr() { EXIT_BAD_INPUT } else { 0 };
                e.print().ok();
                code
            }
        };
    }
    let cli = match <ServeCli as clap::Parser>::try_parse_from(argv) {
        Ok(cli) => cli,
        Err(e) => {
            let code = if e.use_stderr() { EXIT_BAD_INPUT } else { 0 };
            e.print().ok();
            return code;
        }
    };
    start(cli.args, move |_, _| Ok(controller))
}

/// Runs the agent process with `args`, its controller made by `make` once the process knows
/// which agent it is (0-based).
fn start<C: Controller>(args: Args, make: impl FnOnce(&Setup, usize) -> Result<C, String>) -> u8 {
    // First: a process whose supervisor is gone must not run, and it dies with it.
    if let Err(e) = wire::parent::tie_to_supervisor() {
        eprintln!("error: agent: {e}");
        return FAILURE;
    }
    // Next, so that a stop request that comes early is a clean stop, not a kill.
    if let Err(e) = wire::signals::install_stop_handler() {
        eprintln!("error: agent: {e}");
        return FAILURE;
    }
    wire::init_logging();
    let who = match args.id {
        Some(id) => format!("agent {id}"),
        None => "spare agent".to_string(),
    };
    match run(&args, make) {
        Ok(()) => 0,
        Err(Failure::BadInput(e)) => {
            eprintln!("error: {who}: {e}");
            EXIT_BAD_INPUT
        }
        Err(Failure::Controller { agent, what }) => {
            controller_failed(agent, &said(&what));
            CONTROLLER_FAILED
        }
        Err(Failure::Runtime(e)) => match e.downcast_ref::<step::ControllerFailed>() {
            Some(failed) => {
                let what = format!(
                    "controller {} at tick {}: {}",
                    failed.error.verb(),
                    failed.tick,
                    failed.error
                );
                controller_failed(failed.agent, &said(&what));
                CONTROLLER_FAILED
            }
            None => {
                eprintln!("error: {who}: {e:#}");
                FAILURE
            }
        },
    }
}

/// Says that the controller of agent `agent` (0-based) failed with `what`: on stderr, and in
/// the note the supervisor reads back when it gives the agent up ([`wire::env::FAILURE_DIR_VAR`]).
fn controller_failed(agent: usize, what: &str) {
    say(&format!("error: agent {}: {what}", agent + 1));
    if let Some(dir) = std::env::var_os(wire::env::FAILURE_DIR_VAR) {
        let note = wire::env::failure_note(std::path::Path::new(&dir), agent + 1);
        if let Err(e) = std::fs::write(&note, what) {
            say(&format!(
                "warning: agent {}: cannot leave its error in {}: {e}",
                agent + 1,
                note.display()
            ));
        }
    }
}

/// Writes `text` and a newline to stderr in one write, so that the errors of agents that fail
/// at once do not interleave.
fn say(text: &str) {
    let line = format!("{text}\n");
    std::io::stderr().lock().write_all(line.as_bytes()).ok();
}

/// `what` as one line, or its first line and the rest below it (a traceback).
fn said(what: &str) -> String {
    match what.split_once(": ") {
        Some((head, rest)) if rest.contains('\n') => format!("{head}:\n{}", rest.trim_end()),
        _ => what.to_string(),
    }
}

/// How an agent process failed.
enum Failure {
    /// Input the user can fix (exit code 2).
    BadInput(String),
    /// The controller of agent `agent` (0-based) could not be made or initialised.
    Controller {
        agent: usize,
        what: String,
    },
    Runtime(anyhow::Error),
}

impl From<anyhow::Error> for Failure {
    fn from(e: anyhow::Error) -> Self {
        Failure::Runtime(e)
    }
}

/// Reads the scenario a spare is given: stdin up to [`spare::SCENARIO_END`].
fn read_spare_scenario(stdin: &mut impl BufRead) -> Result<Scenario, Failure> {
    let mut bytes = Vec::new();
    stdin
        .read_until(spare::SCENARIO_END, &mut bytes)
        .map_err(|e| Failure::BadInput(format!("cannot read the scenario from stdin: {e}")))?;
    if bytes.last() == Some(&spare::SCENARIO_END) {
        bytes.pop();
    }
    let text = String::from_utf8(bytes)
        .map_err(|_| Failure::BadInput("the scenario on stdin is not UTF-8".into()))?;
    Scenario::from_toml(&text).map_err(|e| Failure::BadInput(e.to_string()))
}

/// Who agent `agent` (0-based) of `setup` is and whom it reads.
fn identity(setup: &Setup, agent: usize) -> step::Identity {
    step::Identity {
        agent,
        n: setup.formation.n(),
        dt: setup.scenario.formation.dt,
        neighbours: setup
            .scenario
            .formation
            .neighbours
            .of(&setup.formation, agent),
    }
}

/// Agent `agent`'s controller, made by `make` and initialised.
fn controller_of<C: Controller>(
    setup: &Setup,
    agent: usize,
    make: impl FnOnce(&Setup, usize) -> Result<C, String>,
    me: &step::Identity,
) -> Result<C, Failure> {
    let failed = |what: String| Failure::Controller { agent, what };
    let mut controller =
        make(setup, agent).map_err(|e| failed(format!("cannot make the controller: {e}")))?;
    let neighbour_ids: Vec<usize> = me.neighbours.iter().map(|j| j + 1).collect();
    controller
        .init(&RunInfo {
            id: agent + 1,
            n: me.n,
            dt: me.dt,
            neighbourhood: setup.scenario.formation.neighbours,
            neighbour_ids: &neighbour_ids,
            params: &setup.scenario.run.controller.params,
        })
        .map_err(|e| failed(format!("controller {} at init: {e}", e.verb())))?;
    Ok(controller)
}

fn run<C: Controller>(
    args: &Args,
    make: impl FnOnce(&Setup, usize) -> Result<C, String>,
) -> Result<(), Failure> {
    // A spare reads its stdin twice (the scenario, then the assignment) through one buffer.
    let mut stdin = std::io::BufReader::new(std::io::stdin());
    let scenario = if args.spare {
        read_spare_scenario(&mut stdin)?
    } else {
        Scenario::load(&args.scenario).map_err(|e| Failure::BadInput(e.to_string()))?
    };
    let setup = scenario
        .build_trusted()
        .map_err(|e| Failure::BadInput(e.to_string()))?;
    let n = setup.formation.n();
    if let Some(id) = args.id
        && (id == 0 || id > n)
    {
        return Err(Failure::BadInput(format!(
            "--id must be in 1..={n}, got {id}"
        )));
    }
    let run_spec = &setup.scenario.run;
    let fifo_agents = run_spec.sched.fifo_priority().is_some() && run_spec.sched_agents;
    let wait = match (run_spec.mode, args.poll_us) {
        // A realtime agent under SCHED_FIFO wakes just before its state and looks (its early
        // wake-up is not queued behind ordinary processes).
        (Mode::Realtime, poll) if fifo_agents => poll
            .map_or_else(|| WaitPolicy::for_agents(n), WaitPolicy::with_poll_us)
            .paced(),
        // An ordinary one blocks until its state comes, a period after the last: n agents
        // waking before it (to look, or only to block again) took the CPUs from the plant
        // just when its tick was due, and its period jitter p50 was 50 us instead of 1-5 us.
        (Mode::Realtime, None) => WaitPolicy::with_poll_us(0),
        (_, Some(poll_us)) => WaitPolicy::with_poll_us(poll_us),
        (Mode::Lockstep, None) => WaitPolicy::for_agents(n),
    };
    let wait = match run_spec.mode {
        Mode::Realtime => wait.for_period(Duration::from_secs_f64(1.0 / run_spec.rate_hz)),
        Mode::Lockstep => wait,
    };
    // With `sched_agents` the agents take the plant's realtime priority (after `paced`: the
    // policy's lead is the realtime one). A spare takes it at once: it blocks until assigned.
    let wait = match run_spec
        .sched
        .fifo_priority()
        .filter(|_| run_spec.sched_agents)
    {
        None => wait,
        Some(priority) => {
            platform::sched::enter_realtime(priority)
                .map_err(|e| Failure::BadInput(format!("sched {}: {e}", run_spec.sched)))?;
            wait.under_fifo(true)
        }
    };
    let spares = setup.scenario.run.spares;
    let namespace = &args.namespace;
    let place = |agent: usize| wire::affinity::apply_from_env(Role::agent(agent, n), namespace);
    let Some(id) = args.id else {
        // A spare: the placement is checked now, and applied once it has answered; until then
        // it stays where the supervisor started it, off the plant's CPU.
        wire::affinity::Placement::from_env().map_err(|e| Failure::BadInput(e.to_string()))?;
        // Favoured by the scheduler while it waits (where allowed: root), so that it runs the
        // moment it is assigned, beside a dying agent's teardown and busy agents; back to the
        // others' priority once it has answered. Only once it has joined the run: favoured
        // while it joined, it held a CPU for milliseconds at each refill of the pool.
        let mut connection =
            step::Connection::open(namespace, wire::names::SPARE_NODE, n, spares, wait)?;
        connection.prepare()?;
        let nice = platform::process::nice();
        let favoured = platform::process::set_nice(SPARE_NICE).is_ok();
        let Some(me) = await_assignment(&mut stdin, n)? else {
            // Given up on (or the run ended) before it was needed.
            return Ok(());
        };
        drop(stdin);
        let identity = identity(&setup, me.agent);
        let controller = controller_of(&setup, me.agent, make, &identity)?;
        step::run(
            connection,
            identity,
            controller,
            me.token,
            me.incarnation,
            || {
                if favoured {
                    platform::process::set_nice(nice).ok();
                }
                // Placement was checked above: only the system can refuse it, and that is no error.
                place(me.agent).ok();
            },
        )?;
        return Ok(());
    };
    let (token, incarnation) = identity_from_env().map_err(Failure::BadInput)?;
    place(id - 1).map_err(|e| Failure::BadInput(e.to_string()))?;
    let node = wire::names::agent_node_name(id - 1);
    let identity = identity(&setup, id - 1);
    let controller = controller_of(&setup, id - 1, make, &identity)?;
    let connection = step::Connection::open(namespace, &node, n, spares, wait)?;
    step::run(connection, identity, controller, token, incarnation, || {})?;
    Ok(())
}

/// The token and incarnation the supervisor gave this agent in its environment.
fn identity_from_env() -> Result<(u64, u32), String> {
    let token = from_env::<u64>(TOKEN_VAR, "an unsigned 64-bit number")?;
    let incarnation = from_env::<u32>(INCARNATION_VAR, "an unsigned 32-bit number")?;
    Ok((token, incarnation))
}

/// A spare says it is ready and waits for its assignment; `None` at the end of stdin.
fn await_assignment(
    stdin: &mut impl BufRead,
    n: usize,
) -> Result<Option<spare::Assignment>, Failure> {
    let mut stdout = std::io::stdout().lock();
    // A supervisor that no longer listens is no reason to stop: the assignment decides.
    writeln!(stdout, "{}", spare::READY)
        .and_then(|()| stdout.flush())
        .ok();
    drop(stdout);
    let mut line = String::new();
    let read = stdin
        .read_line(&mut line)
        .map_err(|e| Failure::Runtime(anyhow::anyhow!("cannot read the assignment: {e}")))?;
    if read == 0 || wire::signals::stop_requested() {
        return Ok(None);
    }
    let assignment =
        spare::Assignment::parse(&line).map_err(|e| Failure::BadInput(e.to_string()))?;
    if assignment.agent >= n {
        return Err(Failure::BadInput(format!(
            "assigned agent {} is outside 1..={n}",
            assignment.agent + 1
        )));
    }
    Ok(Some(assignment))
}
