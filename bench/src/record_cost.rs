//! `bench record-cost`: what recording every tick (`supervisor run --record FILE.mcap`) costs
//! the lockstep cycle. The same run with and without `--record`, in interleaved rounds (the
//! order alternates each round); the cycle times are the plant's own (`--cycle-log`, one per
//! tick), and the recording's size is divided by its ticks.

use std::path::PathBuf;
use std::process::{Command, Stdio};

use anyhow::{Context as _, Result, bail};
use hdrhistogram::Histogram;
use serde::Serialize;

use crate::runtime::{Process, Runtime};

/// One variant's figures at one n.
#[derive(Debug, Clone, Serialize)]
pub struct Variant {
    /// `plain`, `record` or `plain again`.
    pub variant: &'static str,
    pub ticks: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub mean_us: f64,
    /// `record`: the recordings' bytes over their ticks.
    pub bytes_per_tick: Option<f64>,
    /// `record`: the last round's file size.
    pub file_bytes: Option<u64>,
    /// The whole `supervisor run`, start to exit, averaged over the rounds: what encoding the
    /// recording after the last tick (`--record-encode end`) adds shows here, not in the cycle.
    pub wall_s: f64,
}

/// Both variants at one n.
#[derive(Debug, Clone, Serialize)]
pub struct Point {
    pub n: usize,
    pub plain: Variant,
    pub record: Variant,
    /// The control: the plain run once more in the same rounds.
    pub plain_again: Variant,
    /// p50 with recording over p50 without (1.05 = 5 % slower).
    pub p50_ratio: f64,
    pub p99_ratio: f64,
    pub mean_ratio: f64,
    pub wall_ratio: f64,
    /// plain again / plain: the same build against itself, the noise of these rounds.
    pub control_p50_ratio: f64,
    pub control_p99_ratio: f64,
    pub control_mean_ratio: f64,
}

fn scratch(tag: &str) -> PathBuf {
    std::env::temp_dir().join(format!("bench-record-{}-{tag}", std::process::id()))
}

/// One run of `n` agents for `steps` ticks; returns its cycle times (ns) and, when
/// `record`, the recording's size.
fn one_run(
    runtime: &Runtime,
    n: usize,
    steps: u64,
    record: Option<&str>,
) -> Result<(Vec<u64>, Option<u64>, f64)> {
    let cycles = scratch(&format!("{n}-{}.cycles", record.is_some()));
    let mcap = scratch(&format!("{n}.mcap"));
    let (exe, mut args) = runtime.command(Process::Supervisor);
    let n_text = n.to_string();
    let steps_text = steps.to_string();
    args.extend(
        [
            "run",
            "--json",
            "--live",
            "never",
            "--n",
            &n_text,
            "--steps",
            &steps_text,
            "--agent-timeout-ms",
            "60000",
            "--startup-timeout-ms",
            "60000",
            "--cycle-log",
        ]
        .map(String::from),
    );
    args.push(cycles.display().to_string());
    if let Some(encode) = record {
        args.push("--record".into());
        args.push(mcap.display().to_string());
        args.push("--record-encode".into());
        args.push(encode.into());
    }
    let started = std::time::Instant::now();
    let out = Command::new(&exe)
        .args(&args)
        .stdin(Stdio::null())
        .output()
        .with_context(|| format!("cannot start {}", exe.display()))?;
    if !out.status.success() {
        bail!(
            "supervisor run failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let wall_s = started.elapsed().as_secs_f64();
    let text = std::fs::read_to_string(&cycles).context("the cycle log")?;
    std::fs::remove_file(&cycles).ok();
    let ns = text.lines().filter_map(|l| l.trim().parse().ok()).collect();
    let size = record.map(|_| std::fs::metadata(&mcap).map(|m| m.len()).unwrap_or(0));
    std::fs::remove_file(&mcap).ok();
    Ok((ns, size, wall_s))
}

fn variant(
    name: &'static str,
    h: &Histogram<u64>,
    bytes: Option<(u64, u64, u64)>,
    wall_s: f64,
) -> Variant {
    let us = |q: f64| h.value_at_quantile(q) as f64 / 1000.0;
    Variant {
        variant: name,
        ticks: h.len(),
        p50_us: us(0.5),
        p99_us: us(0.99),
        p999_us: us(0.999),
        mean_us: h.mean() / 1000.0,
        bytes_per_tick: bytes.map(|(total, ticks, _)| total as f64 / ticks.max(1) as f64),
        file_bytes: bytes.map(|(_, _, last)| last),
        wall_s,
    }
}

/// The runs of one round, in the order of round 0; each round rotates it by one, so that
/// every variant runs first, second and third equally often.
const VARIANTS: [(&str, bool); 3] = [("plain", false), ("record", true), ("plain again", false)];

/// Measures every n in `agents`: `rounds` rounds of two plain runs and one recorded run (its
/// `--record-encode` `encode`) each of `steps` ticks, the first `warmup` ticks of each run
/// left out. The second plain run is the control: plain again / plain is what the noise alone
/// makes of the same build, beside record / plain.
pub fn measure(
    agents: &[usize],
    rounds: usize,
    steps: u64,
    warmup: u64,
    encode: &str,
) -> Result<Vec<Point>> {
    let runtime = Runtime::this_bench();
    let mut points = Vec::new();
    for &n in agents {
        let mut hists = Vec::new();
        for _ in VARIANTS {
            hists.push(Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?);
        }
        let (mut bytes, mut ticks, mut last) = (0, 0, 0);
        let mut wall = [0.0f64; VARIANTS.len()];
        for round in 0..rounds {
            for k in 0..VARIANTS.len() {
                let v = (k + round) % VARIANTS.len();
                let (name, record) = VARIANTS[v];
                let (cycles, size, wall_s) = one_run(&runtime, n, steps, record.then_some(encode))?;
                wall[v] += wall_s / rounds as f64;
                for &c in cycles.iter().skip(warmup as usize) {
                    hists[v].saturating_record(c.max(1));
                }
                if let Some(size) = size {
                    bytes += size;
                    ticks += steps;
                    last = size;
                }
                eprintln!("n = {n}, round {}/{rounds}, {name}: done", round + 1);
            }
        }
        let plain = variant("plain", &hists[0], None, wall[0]);
        let record = variant("record", &hists[1], Some((bytes, ticks, last)), wall[1]);
        let plain_again = variant("plain again", &hists[2], None, wall[2]);
        points.push(Point {
            n,
            p50_ratio: record.p50_us / plain.p50_us,
            p99_ratio: record.p99_us / plain.p99_us,
            mean_ratio: record.mean_us / plain.mean_us,
            wall_ratio: record.wall_s / plain.wall_s,
            control_p50_ratio: plain_again.p50_us / plain.p50_us,
            control_p99_ratio: plain_again.p99_us / plain.p99_us,
            control_mean_ratio: plain_again.mean_us / plain.mean_us,
            plain,
            record,
            plain_again,
        });
    }
    Ok(points)
}

/// The markdown table of `points`.
pub fn table(points: &[Point]) -> String {
    let mut s = String::from(
        "| n | variant | ticks | p50 us | p99 us | p99.9 us | mean us | bytes/tick | run s |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    for p in points {
        for v in [&p.plain, &p.record, &p.plain_again] {
            s.push_str(&format!(
                "| {} | {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {} | {:.2} |\n",
                p.n,
                v.variant,
                v.ticks,
                v.p50_us,
                v.p99_us,
                v.p999_us,
                v.mean_us,
                v.bytes_per_tick.map_or("-".into(), |b| format!("{b:.0}")),
                v.wall_s
            ));
        }
        s.push_str(&format!(
            "| {} | record / plain | | {:.3} | {:.3} | | {:.3} | | {:.3} |\n",
            p.n, p.p50_ratio, p.p99_ratio, p.mean_ratio, p.wall_ratio
        ));
        s.push_str(&format!(
            "| {} | plain again / plain (control) | | {:.3} | {:.3} | | {:.3} | | |\n",
            p.n, p.control_p50_ratio, p.control_p99_ratio, p.control_mean_ratio
        ));
    }
    s
}
