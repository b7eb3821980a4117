//! `bench costs`: what each step of the runtime's tick costs by itself, in one process with
//! warm caches. A lower bound: in a run every process finds its caches and TLB cold after each
//! context switch. The ports are the runtime's own ([`wire::Bus`]), with `n` agent-side ports.

use std::time::Instant;

use anyhow::{Result, anyhow};
use serde::Serialize;
use wire::services::StateSubscriber;
use wire::{Bus, Command, Limits, Namespace, StateHeader};

/// One measured step.
#[derive(Debug, Clone, Serialize)]
pub struct Cost {
    pub step: &'static str,
    /// Median over the repetitions, ns.
    pub p50_ns: f64,
    /// 90th percentile, ns.
    pub p90_ns: f64,
}

/// Runs `f` `reps` times after 100 warm-up runs; `f` returns the nanoseconds of the part it
/// measures. Returns the median and the 90th percentile.
fn time(reps: usize, mut f: impl FnMut() -> Result<u64>) -> Result<(f64, f64)> {
    for _ in 0..100 {
        f()?;
    }
    let mut v = Vec::with_capacity(reps);
    for _ in 0..reps {
        v.push(f()? as f64);
    }
    v.sort_by(f64::total_cmp);
    Ok((v[v.len() / 2], v[v.len() * 9 / 10]))
}

fn since(t: Instant) -> u64 {
    u64::try_from(t.elapsed().as_nanos()).unwrap_or(u64::MAX)
}

/// Removes the namespace's files also when a step fails half-way.
struct Clean(Namespace);

impl Drop for Clean {
    fn drop(&mut self) {
        self.0.cleanup().ok();
    }
}

fn drain(subs: &[StateSubscriber]) -> Result<()> {
    for s in subs {
        while s
            .receive()
            .map_err(|e| anyhow!("receive: {e:?}"))?
            .is_some()
        {}
    }
    Ok(())
}

/// Measures the steps for `n` agents (`n >= 1`), `reps` repetitions each.
pub fn measure(n: usize, reps: usize) -> Result<Vec<Cost>> {
    anyhow::ensure!(n >= 1 && reps >= 10, "n >= 1 and reps >= 10");
    let ns = Namespace::unique();
    let clean = Clean(ns.clone());
    let mut out = Vec::new();
    {
        let bus = Bus::open(&ns, "costs", Limits::for_n(n))?;
        let services = bus.create_all()?;
        let state_pub = bus.state_publisher(&services.state)?;
        let subs = (0..n)
            .map(|_| bus.state_subscriber(&services.state))
            .collect::<Result<Vec<_>, _>>()?;
        let boards = (0..n)
            .map(|i| bus.command_board(i, 0))
            .collect::<Result<Vec<_>, _>>()?;
        let writers = boards
            .iter()
            .map(|b| bus.command_writer(b))
            .collect::<Result<Vec<_>, _>>()?;
        let readers = boards
            .iter()
            .map(|b| bus.command_reader(b))
            .collect::<Result<Vec<_>, _>>()?;
        let bell = bus.doorbell(&services.state_ready)?;
        let p: Vec<f64> = (0..2 * n).map(|i| i as f64).collect();
        let cmd = Command::default();
        let mut push = |step: &'static str, (p50_ns, p90_ns): (f64, f64)| {
            out.push(Cost {
                step,
                p50_ns,
                p90_ns,
            })
        };
        let publish = || -> Result<u64> {
            let t = Instant::now();
            let mut s = state_pub
                .loan_slice_uninit(2 * n)
                .map_err(|e| anyhow!("loan: {e:?}"))?;
            *s.user_header_mut() = StateHeader::default();
            s.write_from_slice(&p)
                .send()
                .map_err(|e| anyhow!("send: {e:?}"))?;
            Ok(since(t))
        };

        push(
            "plant: loan, write and send a state sample (n subscribers)",
            time(reps, || {
                let ns = publish()?;
                drain(&subs)?;
                Ok(ns)
            })?,
        );
        let board = bus.state_board(0)?;
        let board_writer = bus.state_board_writer(&board)?;
        let watched: Vec<usize> = (0..n.min(3)).collect();
        let board_reader = bus.state_board_reader(&board, &watched)?;
        let mut tick = 0;
        let header = |tick| StateHeader {
            tick,
            n: n as u32,
            ..StateHeader::default()
        };
        push(
            "plant: write the state board (n positions and the header)",
            time(reps, || {
                tick += 1;
                let t = Instant::now();
                board_writer.write(header(tick), &p);
                Ok(since(t))
            })?,
        );
        let mut out = [[0.0; 2]; 3];
        push(
            "agent: read the state board (header, own and 2 neighbours)",
            time(reps, || {
                let t = Instant::now();
                let got = board_reader.read(&mut out[..watched.len()]).state();
                let ns = since(t);
                anyhow::ensure!(got.is_some(), "no state");
                Ok(ns)
            })?,
        );
        push(
            "agent: write a command to its board",
            time(reps, || {
                let t = Instant::now();
                writers[0].write(cmd);
                Ok(since(t))
            })?,
        );
        push(
            "agent: ring the doorbell with its bit (nobody sleeps)",
            time(reps, || {
                let t = Instant::now();
                bell.ring_as(0).map_err(|e| anyhow!("ring: {e}"))?;
                Ok(since(t))
            })?,
        );
        let waiter = bus.waiter(&services.state_ready, wire::WaitPolicy::default())?;
        push(
            "plant: take the bits of n ringers (all rang)",
            time(reps, || {
                for i in 0..n {
                    bell.ring_as(i).map_err(|e| anyhow!("ring: {e}"))?;
                }
                let t = Instant::now();
                let rang = waiter.take_ringers(n, |_| {});
                let ns = since(t);
                anyhow::ensure!(rang == n, "{rang} of {n} ringers");
                Ok(ns)
            })?,
        );
        let mut seq = 0;
        push(
            "plant: read one command (each of n boards, all written)",
            time(reps / n.min(reps / 10).max(1), || {
                seq += 1;
                for w in &writers {
                    w.write(Command { seq, ..cmd });
                }
                let t = Instant::now();
                let got = readers.iter().filter(|r| r.read().seq == seq).count();
                anyhow::ensure!(got == n, "{got} of {n} commands");
                Ok(since(t) / got as u64)
            })?,
        );
        // With a recording: the plant's one extra send per tick, the step record (n entries),
        // to the supervisor's subscriber.
        let step_service = bus.step_service()?;
        let step_pub = bus.step_publisher(&step_service)?;
        let step_sub = bus.step_subscriber(&step_service)?;
        let entry = wire::StepEntry {
            u: [0.25, -0.5],
            answered_tick: 7,
            ..wire::StepEntry::default()
        };
        push(
            "plant, recording: loan, write and send the step record (n entries)",
            time(reps, || {
                let t = Instant::now();
                let mut s = step_pub
                    .loan_slice_uninit(n)
                    .map_err(|e| anyhow!("loan: {e:?}"))?;
                *s.user_header_mut() = wire::StepHeader::default();
                s.write_from_fn(|_| entry)
                    .send()
                    .map_err(|e| anyhow!("send: {e:?}"))?;
                let ns = since(t);
                while step_sub
                    .receive()
                    .map_err(|e| anyhow!("receive: {e:?}"))?
                    .is_some()
                {}
                Ok(ns)
            })?,
        );
        // The supervisor's writer: one tick's step, and every 10th tick the scene, the
        // transforms and the symmetry, encoded and written (the file in the temp directory).
        let setup = scenario::Scenario::from_toml(&format!("n = {n}\n"))?.build()?;
        let file = std::env::temp_dir().join(format!("bench-costs-{}.mcap", std::process::id()));
        let mut recorder = recording::record::McapRecorder::create(&file, &setup, 10)?;
        let entries = vec![entry; n];
        let values: Vec<f64> = (0..4 * n).map(|i| i as f64 * 0.123_456_789_123).collect();
        let mut k = 0u64;
        push(
            "supervisor, recording: encode and write a tick (its step; every 10th also scene, tf, symmetry, timing)",
            time(reps, || {
                let t = Instant::now();
                if k.is_multiple_of(10) {
                    let h = wire::RecordHeader {
                        tick: k,
                        n: n as u32,
                        ..wire::RecordHeader::default()
                    };
                    recorder.record(&h, &values)?;
                }
                let h = wire::StepHeader {
                    tick: k,
                    n: n as u32,
                    ..wire::StepHeader::default()
                };
                recorder.step(&h, &entries)?;
                k += 1;
                Ok(since(t))
            })?,
        );
        recorder.finish(k, None, None)?;
        std::fs::remove_file(&file).ok();
        push(
            "sched_yield (nothing else runnable here)",
            time(reps, || {
                let t = Instant::now();
                std::thread::yield_now();
                Ok(since(t))
            })?,
        );
        push(
            "clock read (Instant::now)",
            time(reps, || {
                let t = Instant::now();
                std::hint::black_box(Instant::now());
                Ok(since(t))
            })?,
        );
    }
    drop(clean);
    anyhow::ensure!(
        ns.leftovers().is_empty(),
        "files of namespace {ns} were left"
    );
    Ok(out)
}

/// What one call of a Python controller's `step` costs through the binding: the report's
/// `agents[].controller_us` of a lockstep `supervisor run` whose agents run
/// `examples/python/empty.py` (a `step` that returns `(0, 0)`), against the same figure of the
/// built-in law in runs of the same shape, in the same rounds (the order alternating).
#[derive(Debug, Clone, Serialize)]
pub struct Binding {
    pub n: usize,
    pub steps: u64,
    pub warmup: u64,
    pub rounds: usize,
    pub python: String,
    /// `empty.py`: the median over rounds of the median over agents of each agent's p50 and
    /// p99, microseconds.
    pub empty_p50_us: f64,
    pub empty_p99_us: f64,
    /// The built-in law, the same figures.
    pub builtin_p50_us: f64,
    pub builtin_p99_us: f64,
    /// Every run's per-agent (p50, p99), microseconds: `empty.py`'s, then the built-in law's.
    pub empty_runs: Vec<Vec<(f64, f64)>>,
    pub builtin_runs: Vec<Vec<(f64, f64)>>,
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        (v[m - 1] + v[m]) / 2.0
    }
}

/// One `supervisor run --json` of `n` agents in lockstep (with `--controller empty.py
/// --python PYTHON` when `python` is given); each agent's `controller_us` (p50, p99).
fn binding_run(
    runtime: &crate::runtime::Runtime,
    n: usize,
    steps: u64,
    warmup: u64,
    python: Option<&std::path::Path>,
) -> Result<Vec<(f64, f64)>> {
    use crate::runtime::Process;
    let (exe, mut args) = runtime.command(Process::Supervisor);
    args.extend([
        "run".to_string(),
        "--json".into(),
        "--live".into(),
        "never".into(),
        "--mode".into(),
        "lockstep".into(),
        "--n".into(),
        n.to_string(),
        "--steps".into(),
        steps.to_string(),
        "--warmup-ticks".into(),
        warmup.to_string(),
        "--agent-timeout-ms".into(),
        "60000".into(),
        "--startup-timeout-ms".into(),
        "60000".into(),
    ]);
    if let Some(py) = python {
        args.extend([
            "--controller".to_string(),
            crate::transports::python::example("empty.py")
                .display()
                .to_string(),
            "--python".into(),
            py.display().to_string(),
        ]);
    }
    let out = std::process::Command::new(&exe)
        .args(&args)
        .stdin(std::process::Stdio::null())
        .output()
        .map_err(|e| anyhow!("cannot start {}: {e}", exe.display()))?;
    anyhow::ensure!(
        out.status.success(),
        "supervisor run failed ({}): {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)?;
    let agents = v["agents"]
        .as_array()
        .ok_or_else(|| anyhow!("the report has no agents"))?;
    let per_agent = agents
        .iter()
        .map(|a| {
            let c = &a["controller_us"];
            match (c["p50"].as_f64(), c["p99"].as_f64()) {
                (Some(p50), Some(p99)) => Ok((p50, p99)),
                _ => Err(anyhow!("an agent without controller_us: {c}")),
            }
        })
        .collect::<Result<Vec<_>>>()?;
    anyhow::ensure!(
        per_agent.len() == n,
        "{} agents of {n} reported",
        per_agent.len()
    );
    Ok(per_agent)
}

/// Measures [`Binding`] under `python` (see [`crate::transports::python::python`]).
pub fn binding(
    runtime: &crate::runtime::Runtime,
    python: &std::path::Path,
    n: usize,
    steps: u64,
    warmup: u64,
    rounds: usize,
) -> Result<Binding> {
    anyhow::ensure!(
        n >= 3 && rounds >= 1 && steps > warmup,
        "n >= 3, rounds >= 1, steps > warmup"
    );
    let mut empty_runs = Vec::new();
    let mut builtin_runs = Vec::new();
    for round in 0..rounds {
        for python_first in [round % 2 == 0, round % 2 == 1] {
            if python_first {
                empty_runs.push(binding_run(runtime, n, steps, warmup, Some(python))?);
            } else {
                builtin_runs.push(binding_run(runtime, n, steps, warmup, None)?);
            }
        }
    }
    let summary = |runs: &[Vec<(f64, f64)>], pick: fn(&(f64, f64)) -> f64| {
        median(
            runs.iter()
                .map(|r| median(r.iter().map(pick).collect()))
                .collect(),
        )
    };
    Ok(Binding {
        n,
        steps,
        warmup,
        rounds,
        python: python.display().to_string(),
        empty_p50_us: summary(&empty_runs, |a| a.0),
        empty_p99_us: summary(&empty_runs, |a| a.1),
        builtin_p50_us: summary(&builtin_runs, |a| a.0),
        builtin_p99_us: summary(&builtin_runs, |a| a.1),
        empty_runs,
        builtin_runs,
    })
}

/// [`Binding`] as a markdown table.
pub fn binding_table(b: &Binding) -> String {
    format!(
        "| controller, `controller_us` per call, n = {}, lockstep, {} ticks ({} warm-up), {} \
         rounds | p50 us | p99 us |\n|---|---:|---:|\n\
         | Python `examples/python/empty.py` (the binding alone) | {:.2} | {:.2} |\n\
         | built-in law (Rust), the same runs' shape | {:.2} | {:.2} |\n",
        b.n,
        b.steps,
        b.warmup,
        b.rounds,
        b.empty_p50_us,
        b.empty_p99_us,
        b.builtin_p50_us,
        b.builtin_p99_us,
    )
}

/// The costs as a markdown table.
pub fn table(n: usize, costs: &[Cost]) -> String {
    let mut s = format!("| step, n = {n} | p50 ns | p90 ns |\n|---|---:|---:|\n");
    for c in costs {
        s.push_str(&format!(
            "| {} | {:.0} | {:.0} |\n",
            c.step, c.p50_ns, c.p90_ns
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_step_is_measured_and_nothing_is_left() {
        let costs = measure(3, 200).unwrap();
        assert_eq!(costs.len(), 11);
        assert!(costs.iter().all(|c| c.p90_ns >= c.p50_ns));
        assert!(table(3, &costs).lines().count() == 13);
    }
}
