//! `supervisor replay FILE.mcap`: recompute a recorded run and check it bit for bit.
//!
//! From the first keyframe, every tick's recorded step is integrated again (`p += dt u`, the
//! plant's own f64 operations), and every keyframe and every scene position of the file is
//! compared with the replayed positions, bit for bit, whatever the faults were. `--resim`
//! recomputes every command from the law as well (zero where held); `--agent I` prints one
//! agent's inputs and commands tick by tick.
//!
//! Exit code: 0 when everything matches, 1 on a mismatch (the first is named: tick, agent,
//! by how many ULPs), 2 for a file that is not a recording or is incomplete (the first missing
//! tick is named; nothing is interpolated), or for bad flags.

mod agent;
mod check;
pub mod commander;
mod live;
pub mod read;
mod trajectory;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Args;
use serde::Serialize;

pub use check::{Mismatch, Replay, Verdict, replay};
pub use read::{ReadError, Recording};
pub use trajectory::trajectory;

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// A recording written by `supervisor run --record FILE.mcap`.
    #[arg(value_name = "FILE.mcap")]
    pub file: PathBuf,
    /// Also recompute every command from the law on the replayed positions of the tick it
    /// answered (zero where held) and check it against the recorded one, bit for bit.
    #[arg(long)]
    pub resim: bool,
    /// With --resim: recompute the commands with this controller instead of the recording's
    /// (a `.py` file or an executable built with `agent::serve`), run offline on the recorded
    /// observations, one process per agent; the first tick and agent whose command differs
    /// are named. How to find where a change to a law changed a run. Without it, a recording
    /// of a controller of one's own is resimulated with that controller, if its file is there.
    #[arg(long, value_name = "PATH", requires = "resim")]
    pub controller: Option<PathBuf>,
    /// The Python that runs a `.py` controller [default: the recording's, or python3].
    #[arg(long, value_name = "PATH", requires = "resim")]
    pub python: Option<String>,
    /// Replay agent I's law (1-based) on its recorded inputs: its own and its neighbours'
    /// positions at the tick its command answered, the command the plant integrated, the
    /// law's command, and the ULPs between them; printed as CSV, or written with --dump.
    #[arg(long, value_name = "I", value_parser = clap::value_parser!(u64).range(1..))]
    pub agent: Option<u64>,
    /// With --agent: the first tick shown.
    #[arg(long, value_name = "T", requires = "agent")]
    pub from: Option<u64>,
    /// With --agent: the last tick shown.
    #[arg(long, value_name = "T", requires = "agent")]
    pub to: Option<u64>,
    /// With --agent: write the rows to FILE, as CSV (`.csv`) or JSON (`.json`).
    #[arg(long, value_name = "FILE", requires = "agent")]
    pub dump: Option<PathBuf>,
    /// Serve the recording over the Foxglove WebSocket protocol at ADDR:PORT [default
    /// 127.0.0.1:8765] instead of checking it, as `run --live` serves a run: from the first
    /// client's subscription, every message when its time comes (see --speed), then exit.
    #[arg(
        long,
        value_name = "ADDR:PORT",
        num_args = 0..=1,
        default_missing_value = scenario::DEFAULT_LIVE_ADDRESS,
        conflicts_with_all = ["resim", "agent"]
    )]
    pub live: Option<scenario::Live>,
    /// With --live: how many times faster than it was recorded (its simulated time).
    #[arg(long, value_name = "X", default_value_t = 1.0, requires = "live", value_parser = positive_speed)]
    pub speed: f64,
    /// Print exactly one JSON report on stdout instead of the summary.
    #[arg(long)]
    pub json: bool,
}

fn positive_speed(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
        _ => Err(format!(
            "{text:?}: the speed is a number above 0 (1: as recorded)"
        )),
    }
}

/// `replay --live`.
fn serve_live(args: &ReplayArgs, live: &scenario::Live) -> ExitCode {
    let Some((host, port)) = live.address() else {
        eprintln!("error: --live {live}: give the address to serve at, ADDR:PORT");
        return ExitCode::from(EXIT_INCOMPLETE);
    };
    match live::serve(&args.file, host, port, args.speed) {
        Ok(served) => {
            if args.json {
                match serde_json::to_string(&served) {
                    Ok(text) => println!("{text}"),
                    Err(e) => eprintln!("error: cannot encode the report: {e}"),
                }
            } else {
                eprintln!(
                    "{}: served {} messages to {} client(s), {} dropped",
                    served.file, served.messages, served.live.clients, served.live.dropped
                );
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(EXIT_INCOMPLETE)
        }
    }
}

const EXIT_MISMATCH: u8 = 1;
const EXIT_INCOMPLETE: u8 = 2;

/// The `--json` report.
#[derive(Serialize)]
struct JsonReport<'a> {
    file: String,
    #[serde(flatten)]
    replay: Option<&'a Replay>,
    /// A file that could not be read as a recording.
    error: Option<String>,
    resim: bool,
    /// With `--agent`: the rows written or printed.
    agent_rows: Option<usize>,
    build: Option<&'a std::collections::BTreeMap<String, String>>,
}

fn exit_code(verdict: &Verdict) -> ExitCode {
    match verdict {
        Verdict::Match => ExitCode::SUCCESS,
        Verdict::Mismatch(_) => ExitCode::from(EXIT_MISMATCH),
        Verdict::Incomplete { .. } => ExitCode::from(EXIT_INCOMPLETE),
    }
}

fn describe(verdict: &Verdict) -> String {
    match verdict {
        Verdict::Match => "match".into(),
        Verdict::Mismatch(m) => format!(
            "mismatch: {} of tick {}{}, agent {} {}: recorded {:?}, replayed {:?} ({} ULPs)",
            m.what,
            m.tick,
            m.epoch.map_or(String::new(), |e| format!(" (epoch {e})")),
            m.agent,
            m.axis,
            m.recorded,
            m.replayed,
            m.ulps
        ),
        Verdict::Incomplete {
            first_missing_tick,
            why,
        } => format!("incomplete: the first missing tick is {first_missing_tick} ({why})"),
    }
}

/// How to start a controller of one's own for `--resim`: a command that runs it, its leading
/// arguments given (`--offline --id I --scenario FILE` are added), made once per agent.
pub type ControllerCommand = Box<dyn Fn() -> std::process::Command>;

/// What the controller a scenario names is started with: `None` for the built-in law, or why
/// it cannot run (the supervisor checks it as it does before a run).
pub type ControllerPrograms<'a> =
    &'a dyn Fn(&scenario::ControllerSpec) -> Result<Option<ControllerCommand>, String>;

/// Runs `replay`; the exit code says how it ended. `controllers` starts the recording's
/// controller (or `--controller`) for `--resim`.
pub fn main(args: &ReplayArgs, controllers: ControllerPrograms<'_>) -> ExitCode {
    if let Some(live) = &args.live {
        return serve_live(args, live);
    }
    let recording = match Recording::read(&args.file) {
        Ok(r) => r,
        Err(e) => {
            if args.json {
                let report = JsonReport {
                    file: args.file.display().to_string(),
                    replay: None,
                    error: Some(e.to_string()),
                    resim: args.resim,
                    agent_rows: None,
                    build: None,
                };
                println!("{}", serde_json::to_string(&report).unwrap_or_default());
            }
            eprintln!("error: {e:#}");
            return ExitCode::from(EXIT_INCOMPLETE);
        }
    };
    let n = recording.setup.formation.n();
    if let Some(i) = args.agent
        && i as usize > n
    {
        eprintln!("error: --agent {i}: the recording has agents 1..={n}");
        return ExitCode::from(EXIT_INCOMPLETE);
    }
    let mut commander = match args
        .resim
        .then(|| commander_of(args, &recording, controllers))
    {
        None => None,
        Some(Ok(c)) => Some(c),
        Some(Err(e)) => {
            eprintln!("error: {e}");
            return ExitCode::from(EXIT_INCOMPLETE);
        }
    };
    let outcome = replay(&recording, commander.as_deref_mut());
    drop(commander);
    let mut agent_rows = None;
    if let Some(i) = args.agent {
        let rows = agent::rows(
            &recording,
            i as usize - 1,
            args.from.unwrap_or(0),
            args.to.unwrap_or(u64::MAX),
        );
        agent_rows = Some(rows.len());
        if let Err(e) = write_rows(&rows, args.dump.as_deref(), args.json) {
            eprintln!("error: {e:#}");
            return ExitCode::from(EXIT_INCOMPLETE);
        }
    }
    if args.json {
        let report = JsonReport {
            file: args.file.display().to_string(),
            replay: Some(&outcome),
            error: None,
            resim: args.resim,
            agent_rows,
            build: Some(&recording.build),
        };
        match serde_json::to_string(&report) {
            Ok(text) => println!("{text}"),
            Err(e) => eprintln!("error: cannot encode the report: {e}"),
        }
    } else {
        eprintln!(
            "{}: {} steps from {} plant epoch(s) ({} repeated ticks replaced), ticks {}..{}; \
             checked {} keyframes, {} scenes{}",
            args.file.display(),
            outcome.steps,
            outcome.epochs.len(),
            outcome.steps_replaced,
            outcome.first_tick,
            outcome.end_tick.map_or("?".into(), |t| t.to_string()),
            outcome.keyframes_checked,
            outcome.scenes_checked,
            if args.resim {
                format!(", {} commands", outcome.commands_checked)
            } else {
                String::new()
            }
        );
        if let Some(why) = &recording.damage
            && outcome.verdict == Verdict::Match
        {
            eprintln!("note: the file is damaged after its data ({why})");
        }
        println!("{}", describe(&outcome.verdict));
    }
    exit_code(&outcome.verdict)
}

/// What `--resim` recomputes the commands with: `--controller`, else the recording's own
/// controller, else its built-in law.
fn commander_of(
    args: &ReplayArgs,
    recording: &Recording,
    controllers: ControllerPrograms<'_>,
) -> Result<Box<dyn commander::Commander>, String> {
    let mut spec = recording.setup.scenario.run.controller.clone();
    if let Some(path) = &args.controller {
        spec.path = Some(path.clone());
    }
    if let Some(python) = &args.python {
        spec.python = Some(python.clone());
    }
    match controllers(&spec) {
        Ok(None) => Ok(Box::new(commander::Laws::of(recording))),
        Ok(Some(program)) => {
            commander::Offline::start(&*program, recording).map(|o| Box::new(o) as Box<_>)
        }
        Err(e) => Err(format!(
            "{e}{}",
            if args.controller.is_none() {
                " (the recording's controller; give --controller PATH)"
            } else {
                ""
            }
        )),
    }
}

fn write_rows(rows: &[agent::AgentRow], dump: Option<&Path>, json: bool) -> Result<(), String> {
    let Some(path) = dump else {
        if json {
            // One report on stdout: the rows go to stderr as CSV.
            eprint!("{}", agent::csv(rows));
        } else {
            print!("{}", agent::csv(rows));
        }
        return Ok(());
    };
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let text = match ext.as_deref() {
        Some("csv") => agent::csv(rows),
        Some("json") => serde_json::to_string_pretty(rows).map_err(|e| e.to_string())? + "\n",
        _ => {
            return Err(format!(
                "--dump {}: cannot tell the format from the extension; use .csv or .json",
                path.display()
            ));
        }
    };
    std::fs::write(path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))
}
