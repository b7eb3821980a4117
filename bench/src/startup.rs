//! Startup and memory against `n`: one `supervisor run --n N` of each build of the runtime,
//! and what its report and the clock say: how long until the first tick, whether every agent
//! connected (none held), the memory of one agent and of the plant.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Instant;

use anyhow::{Context as _, Result, bail};
use serde::Serialize;
use serde_json::Value;

use crate::runtime::{Process, Runtime};

/// One startup of one build at one `n`.
#[derive(Debug, Clone, Serialize)]
pub struct StartupPoint {
    pub n: usize,
    /// `iceoryx2` (this build) or `iceoryx2-before`.
    pub transport: String,
    /// The whole `supervisor run`, start to exit, ms (what a build without `startup_ms` shows).
    pub run_wall_ms: f64,
    /// The report's `timing.startup_ms`: the plant's start -> the first tick (`None` for a
    /// build whose report lacks it).
    pub startup_ms: Option<f64>,
    /// The report's `timing.spawn_ms`: the plant's start -> the last agent's start.
    pub spawn_ms: Option<f64>,
    /// Agents held in some tick (0: every agent connected before the first tick).
    pub agents_held: usize,
    pub degraded_ticks: u64,
    pub cycle_p50_us: Option<f64>,
    /// The report's `memory`, KiB.
    pub agent_pss_kib: Option<u64>,
    pub plant_pss_kib: Option<u64>,
}

/// Runs `runtime`'s `supervisor run --n n --steps steps --json` once.
pub fn measure(runtime: &Runtime, transport: &str, n: usize, steps: u64) -> Result<StartupPoint> {
    let (exe, lead) = runtime.command(Process::Supervisor);
    let started = Instant::now();
    let output = Command::new(&exe)
        .args(lead)
        .args(["run", "--json", "--live", "never"])
        .args(["--n", &n.to_string(), "--steps", &steps.to_string()])
        .stdin(Stdio::null())
        .stderr(Stdio::piped())
        .output()
        .with_context(|| format!("cannot run {}", PathBuf::from(&exe).display()))?;
    let run_wall_ms = started.elapsed().as_secs_f64() * 1e3;
    if !output.status.success() {
        bail!(
            "{transport} at n = {n} failed ({}):\n{}",
            output.status,
            String::from_utf8_lossy(&output.stderr)
        );
    }
    let r: Value = serde_json::from_slice(&output.stdout)
        .with_context(|| format!("the report of {transport} at n = {n} is not JSON"))?;
    let agents_held = r["agents"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter(|a| a["held_ticks"].as_u64().unwrap_or(0) > 0)
                .count()
        })
        .unwrap_or(0);
    Ok(StartupPoint {
        n,
        transport: transport.to_string(),
        run_wall_ms,
        startup_ms: r["timing"]["startup_ms"].as_f64(),
        spawn_ms: r["timing"]["spawn_ms"].as_f64(),
        agents_held,
        degraded_ticks: r["timing"]["degraded_ticks"].as_u64().unwrap_or(0),
        cycle_p50_us: r["timing"]["cycle_us"]["p50"].as_f64(),
        agent_pss_kib: r["memory"]["agent_pss_kib"].as_u64(),
        plant_pss_kib: r["memory"]["plant_pss_kib"].as_u64(),
    })
}

fn ms(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.0}"))
}

fn mib(v: Option<u64>) -> String {
    v.map_or("-".into(), |k| format!("{:.2}", k as f64 / 1024.0))
}

/// The markdown table of the points.
pub fn table(points: &[StartupPoint]) -> String {
    let mut s = String::from(
        "| n | build | startup ms | last agent started ms | startup / n ms | run wall ms | agents held | degraded ticks | cycle p50 us | agent PSS MiB | plant PSS MiB |\n\
         |---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for p in points {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {:.0} | {} | {} | {} | {} | {} |\n",
            p.n,
            p.transport,
            ms(p.startup_ms),
            ms(p.spawn_ms),
            p.startup_ms
                .map_or("-".into(), |v| format!("{:.2}", v / p.n as f64)),
            p.run_wall_ms,
            p.agents_held,
            p.degraded_ticks,
            p.cycle_p50_us.map_or("-".into(), |v| format!("{v:.1}")),
            mib(p.agent_pss_kib),
            mib(p.plant_pss_kib),
        ));
    }
    s
}
