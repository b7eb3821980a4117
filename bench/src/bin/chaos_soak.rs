//! `chaos-soak`: a long run of the runtime with a random agent SIGKILLed every few hundred
//! milliseconds, and what the supervision made of it.
//!
//! It runs `supervisor run --json` (the runtime this executable carries, see
//! [`bench::runtime`]) with `--chaos-kill-every`,
//! and prints the restarts, the recovery times (fault -> the new process's first accepted
//! command) as p50 / p99, the degraded ticks and the final symmetry error, readable on stderr
//! and as one JSON object on stdout.
//!
//! Realtime by default: the chaos period is wall-clock time, and a fixed-rate plant turns each
//! agent's downtime into a proportional number of held ticks (`rate_hz * downtime`) while the
//! run lasts exactly `seconds`. In lockstep the plant does not wait for a dead agent, so the
//! ticks race on while it restarts: the held ticks per kill depend on the machine's speed, and
//! the run's length in ticks is unknown in advance (`--mode lockstep` runs a fixed number of
//! ticks instead, `--steps`).

use std::path::PathBuf;
use std::process::{Command, ExitCode, Stdio};

use bench::runtime::{Process, Runtime};

use anyhow::{Context as _, Result, bail};
use clap::{Parser, ValueEnum};
use serde_json::{Value, json};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Mode {
    Realtime,
    Lockstep,
}

/// Kill a random agent every few hundred milliseconds for a minute; report restarts, recovery
/// time p50/p99, degraded ticks and the final symmetry error.
#[derive(Debug, Parser)]
#[command(
    version,
    about = "Chaos soak: a long run of the runtime with a random agent SIGKILLed every few hundred ms; \
             reports restarts, recovery time p50/p99, degraded ticks and the final symmetry error",
    long_about = None
)]
struct Args {
    /// Number of agents.
    #[arg(long, default_value_t = 16)]
    agents: usize,
    /// A random agent is SIGKILLed this often, milliseconds.
    #[arg(long, default_value_t = 500)]
    every_ms: u64,
    /// Length of the run, seconds (realtime).
    #[arg(long, default_value_t = 60.0)]
    seconds: f64,
    #[arg(long, value_enum, default_value_t = Mode::Realtime)]
    mode: Mode,
    /// Realtime tick rate, Hz.
    #[arg(long, default_value_t = 1000.0)]
    rate_hz: f64,
    /// Lockstep: number of ticks.
    #[arg(long, default_value_t = 2_000_000)]
    steps: u64,
    /// Seed of the victims.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Spare agent processes the supervisor keeps ready (`supervisor run --spares`); 0: every
    /// dead agent is restarted as a new process. Not passed when 0, so that a supervisor from
    /// before spares (`--supervisor`) runs too.
    #[arg(long, default_value_t = 0)]
    spares: usize,
    /// A supervisor executable to run [default: the runtime inside this executable].
    #[arg(long, value_name = "PATH")]
    supervisor: Option<PathBuf>,
    /// Also write the JSON summary to FILE.
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
}

/// The supervisor to run: `--supervisor PATH`, or the one inside this executable.
fn supervisor_command(args: &Args) -> (PathBuf, Vec<String>) {
    match &args.supervisor {
        Some(path) => (path.clone(), Vec::new()),
        None => Runtime::this_bench().command(Process::Supervisor),
    }
}

/// Nearest-rank percentile of sorted values.
fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let i = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted.get(i).copied()
}

fn summarize(args: &Args, report: &Value, wall_s: f64) -> Value {
    let f = &report["faults"];
    let events = f["events"].as_array().cloned().unwrap_or_default();
    let mut recovery: Vec<f64> = events
        .iter()
        .filter(|e| !e["agent"].is_null())
        .filter_map(|e| e["recovery_ms"].as_f64())
        .collect();
    recovery.sort_by(f64::total_cmp);
    let unrecovered = events
        .iter()
        .filter(|e| !e["agent"].is_null() && e["recovery_ms"].is_null())
        .count();
    let held: Vec<u64> = report["agents"]
        .as_array()
        .map(|a| a.iter().filter_map(|a| a["held_ticks"].as_u64()).collect())
        .unwrap_or_default();
    let causes = events.iter().fold(serde_json::Map::new(), |mut m, e| {
        let c = e["cause"].as_str().unwrap_or("?").to_string();
        let v = m.get(&c).and_then(Value::as_u64).unwrap_or(0) + 1;
        m.insert(c, json!(v));
        m
    });
    json!({
        "agents": args.agents,
        "mode": report["mode"],
        "rate_hz": if args.mode == Mode::Realtime { json!(args.rate_hz) } else { Value::Null },
        "every_ms": args.every_ms,
        "seed": args.seed,
        "spares": args.spares,
        "spares_used": f["spares_used"],
        "recovered_by_spare": events.iter().filter(|e| e["spare"].as_bool() == Some(true) && !e["recovery_ms"].is_null()).count(),
        "recovered_fresh": events.iter().filter(|e| !e["agent"].is_null() && e["spare"].as_bool() != Some(true) && !e["recovery_ms"].is_null()).count(),
        "wall_s": wall_s,
        "ticks": report["ticks"],
        "killed": f["killed"],
        "restarted": f["restarted"],
        "chaos_skipped": f["chaos_skipped"],
        "events_by_cause": causes,
        "recovery_ms": {
            "count": recovery.len(),
            "p50": percentile(&recovery, 0.5),
            "p99": percentile(&recovery, 0.99),
            "max": recovery.last(),
            "not_recovered": unrecovered,
        },
        "degraded_ticks": report["timing"]["degraded_ticks"],
        "held_ticks_total": held.iter().sum::<u64>(),
        "held_ticks_max_agent": held.iter().max(),
        "deadline_misses": report["timing"]["deadline_misses"],
        "stale_commands": report["timing"]["stale_commands"],
        "rejected_commands": f["rejected_commands"],
        "telemetry_lost": report["timing"]["telemetry_lost"],
        "symmetry": report["symmetry"],
        "cycle_us": report["timing"]["cycle_us"],
    })
}

fn print_readable(s: &Value) {
    let num = |v: &Value| v.as_f64().map_or("-".to_string(), |x| format!("{x:.1}"));
    eprintln!(
        "chaos soak: n = {}, {} mode, a random agent killed every {} ms, {:.1} s, {} ticks",
        s["agents"],
        s["mode"],
        s["every_ms"],
        s["wall_s"].as_f64().unwrap_or(0.0),
        s["ticks"]
    );
    eprintln!(
        "  kills {}  restarts {}  draws on a down agent {}  events {}",
        s["killed"], s["restarted"], s["chaos_skipped"], s["events_by_cause"]
    );
    eprintln!(
        "  spares {}: {} recoveries by a spare, {} by a new process",
        s["spares"], s["recovered_by_spare"], s["recovered_fresh"]
    );
    let r = &s["recovery_ms"];
    eprintln!(
        "  recovery (kill -> first accepted command of the new process): p50 {} ms  p99 {} ms  \
         max {} ms  ({} recovered, {} not)",
        num(&r["p50"]),
        num(&r["p99"]),
        num(&r["max"]),
        r["count"],
        r["not_recovered"]
    );
    eprintln!(
        "  degraded ticks {}  held agent-ticks {} (most for one agent {})  deadline misses {}  \
         rejected {}",
        s["degraded_ticks"],
        s["held_ticks_total"],
        s["held_ticks_max_agent"],
        s["deadline_misses"],
        s["rejected_commands"]
    );
    let sym = &s["symmetry"];
    eprintln!(
        "  final symmetry: cnv_full {:.3e} ({:.3e} of the initial)  edge_max {:.3e}",
        sym["cnv_full"].as_f64().unwrap_or(f64::NAN),
        sym["cnv_reduction"].as_f64().unwrap_or(f64::NAN),
        sym["edge_max"].as_f64().unwrap_or(f64::NAN)
    );
}

fn main() -> Result<ExitCode> {
    // `chaos-soak plant|agent|supervisor ...`: the runtime's own processes, carried here.
    if let Some(code) = bench::runtime::run_embedded() {
        return Ok(code);
    }
    let args = Args::parse();
    let positive = |v: f64| v.is_finite() && v > 0.0;
    if args.agents < 3 || args.every_ms == 0 || !positive(args.seconds) || !positive(args.rate_hz) {
        eprintln!("error: need --agents >= 3, --every-ms >= 1, --seconds > 0, --rate-hz > 0");
        std::process::exit(2);
    }
    let (supervisor, lead) = supervisor_command(&args);
    let mut cmd = Command::new(&supervisor);
    cmd.args(lead)
        .args(["run", "--json", "--live", "never"])
        .args(["--n", &args.agents.to_string()])
        .args(["--chaos-kill-every", &args.every_ms.to_string()])
        .args(["--chaos-seed", &args.seed.to_string()])
        // Every agent is killed many times: never give up on one.
        .args(["--max-restarts", "1000000"]);
    if args.spares > 0 {
        cmd.args(["--spares", &args.spares.to_string()]);
    }
    match args.mode {
        Mode::Realtime => {
            let steps = (args.seconds * args.rate_hz).round().max(1.0) as u64;
            cmd.args(["--mode", "realtime", "--rate-hz", &args.rate_hz.to_string()])
                .args(["--steps", &steps.to_string()]);
        }
        Mode::Lockstep => {
            cmd.args(["--mode", "lockstep", "--steps", &args.steps.to_string()]);
        }
    }
    eprintln!("chaos-soak: {cmd:?}");
    let started = std::time::Instant::now();
    let output = cmd
        .stdin(Stdio::null())
        .stderr(Stdio::piped())
        .output()
        .with_context(|| format!("cannot run {}", supervisor.display()))?;
    let wall_s = started.elapsed().as_secs_f64();
    let stderr = String::from_utf8_lossy(&output.stderr);
    if !output.status.success() {
        bail!("the run failed ({}):\n{stderr}", output.status);
    }
    let report: Value =
        serde_json::from_slice(&output.stdout).context("the supervisor's report is not JSON")?;
    let summary = summarize(&args, &report, wall_s);
    print_readable(&summary);
    let text = serde_json::to_string_pretty(&summary)?;
    println!("{text}");
    if let Some(path) = &args.out {
        std::fs::write(path, format!("{text}\n"))
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(ExitCode::SUCCESS)
}
