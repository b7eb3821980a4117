//! `iceoryx2`: the runtime's real `plant` and `agent` binaries, as separate processes.
//!
//! Lockstep: the bench writes the scenario (the same formation as every other transport:
//! scenario defaults for `n`, `steps` = warm-up + recorded ticks), starts one plant with
//! `--cycle-log` and `n` agents in a fresh namespace, waits for the plant to finish, reaps
//! everything and removes what the namespace left in shared memory. The cycle times are the
//! plant's own (state published -> last command in), one line per tick.
//!
//! The cycle log has no timestamps, so ticks per second and CPU use are taken over the window
//! between the first and the last time the log grew (the plant writes it through a buffer);
//! runs too short for two writes have neither.
//!
//! Realtime mode is not measured through this transport yet: the cycle log has no period
//! jitter or command age.

use std::fs::File;
use std::io::Read as _;
use std::path::{Path, PathBuf};
use std::process::Command as Process;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use formation::{Mode as RunMode, Scenario};
use hdrhistogram::Histogram;

use crate::children::Children;
use crate::protocol::{self, Mode, Run, RunError, Spec, Transport};

const NAME: &str = "iceoryx2";

/// The `iceoryx2` transport.
#[derive(Debug, Clone, Copy)]
pub struct Iceoryx2;

/// A temporary file, removed on drop.
struct TempFile(PathBuf);

impl TempFile {
    fn new(tag: &str) -> Self {
        static SEQ: AtomicU64 = AtomicU64::new(0);
        let seq = SEQ.fetch_add(1, Ordering::Relaxed);
        Self(std::env::temp_dir().join(format!(
            "{}{}_{seq}_{tag}",
            crate::shm::PREFIX,
            std::process::id()
        )))
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        std::fs::remove_file(&self.0).ok();
    }
}

/// Namespace names of the bench: `bench{pid:x}n{seq}`.
const NAMESPACE_PREFIX: &str = "bench";

fn namespace() -> Result<wire::Namespace, wire::NamespaceError> {
    static SEQ: AtomicU64 = AtomicU64::new(0);
    let seq = SEQ.fetch_add(1, Ordering::Relaxed);
    wire::Namespace::new(&format!("{NAMESPACE_PREFIX}{:x}n{seq}", std::process::id()))
}

/// Cleans the namespaces of bench runs whose process is gone; returns how many.
pub fn clean_stale_namespaces() -> usize {
    let Ok(entries) = std::fs::read_dir(crate::shm::SHM_DIR) else {
        return 0;
    };
    let mut names: Vec<String> = entries
        .flatten()
        .filter_map(|e| {
            let file = e.file_name().to_str()?.to_string();
            // iceoryx2 files of a namespace start with `fm_<name>_`.
            let name = file.strip_prefix("fm_")?.split('_').next()?.to_string();
            let pid_hex = name.strip_prefix(NAMESPACE_PREFIX)?.split('n').next()?;
            let pid = i32::from_str_radix(pid_hex, 16).ok()?;
            (!crate::shm::process_exists(pid)).then_some(name)
        })
        .collect();
    names.sort();
    names.dedup();
    names
        .iter()
        .filter_map(|name| wire::Namespace::new(name).ok())
        .filter(|ns| ns.cleanup().is_ok())
        .count()
}

fn binary(spec: &Spec, name: &str) -> PathBuf {
    spec.runtime_dir.join(name)
}

/// True if `exe --help` mentions `flag`.
fn accepts(exe: &Path, flag: &str) -> bool {
    Process::new(exe)
        .arg("--help")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).contains(flag))
        .unwrap_or(false)
}

impl Transport for Iceoryx2 {
    fn name(&self) -> &'static str {
        NAME
    }

    fn carries_law(&self) -> bool {
        true
    }

    fn reports_positions(&self) -> bool {
        false
    }

    fn supports_realtime(&self) -> bool {
        false
    }

    fn unavailable(&self, spec: &Spec) -> Option<String> {
        if spec.n < 3 {
            return Some("the runtime needs n >= 3".into());
        }
        if spec.mode != Mode::Lockstep {
            return Some("pending: realtime figures of the runtime".into());
        }
        for (bin, flag) in [("plant", "--cycle-log"), ("agent", "--namespace")] {
            let exe = binary(spec, bin);
            if !exe.is_file() {
                return Some(format!(
                    "{} not found (cargo build --release -p {bin})",
                    exe.display()
                ));
            }
            if !accepts(&exe, flag) {
                return Some(format!("{} has no {flag}", exe.display()));
            }
        }
        None
    }

    fn run(&self, spec: &Spec) -> Result<Run, RunError> {
        if let Some(reason) = self.unavailable(spec) {
            return Err(RunError::Unavailable {
                transport: NAME,
                reason,
            });
        }
        lockstep(spec)
    }
}

fn scenario(spec: &Spec) -> Scenario {
    let defaults = Scenario::default();
    Scenario {
        n: spec.n,
        steps: spec.total_ticks(),
        mode: RunMode::Lockstep,
        agent_timeout_ms: u64::try_from(spec.tick_timeout.as_millis()).unwrap_or(u64::MAX),
        startup_timeout_ms: 20_000,
        ..defaults
    }
}

/// One sample of the log's growth: when, how many complete lines, CPU so far.
#[derive(Debug, Clone, Copy)]
struct Growth {
    at: Instant,
    lines: u64,
    cpu: Duration,
}

fn lockstep(spec: &Spec) -> Result<Run, RunError> {
    let fail = |e: anyhow::Error| RunError::failed(NAME, e);
    let ns = namespace().map_err(|e| fail(e.into()))?;
    let toml = toml::to_string(&scenario(spec)).map_err(|e| fail(e.into()))?;
    let scenario_file = TempFile::new("scenario.toml");
    std::fs::write(&scenario_file.0, toml)
        .map_err(|e| RunError::io(NAME, "write the scenario", e))?;
    let log = TempFile::new("cycle.log");
    let poll: Vec<String> = spec
        .runtime_poll_us
        .map(|p| vec!["--poll-us".to_string(), p.to_string()])
        .unwrap_or_default();
    let scenario_arg = scenario_file.0.display().to_string();

    let mut kids = Children::with_death_signal(libc::SIGTERM);
    let started = (|| -> Result<(), RunError> {
        let mut plant_args = vec![
            "--namespace".to_string(),
            ns.name().to_string(),
            "--scenario".into(),
            scenario_arg.clone(),
            "--cycle-log".into(),
            log.0.display().to_string(),
        ];
        plant_args.extend(poll.iter().cloned());
        kids.spawn(&binary(spec, "plant"), plant_args)
            .map_err(|e| fail(e.into()))?;
        for i in 0..spec.n {
            let mut args = vec![
                "--id".to_string(),
                (i + 1).to_string(),
                "--namespace".into(),
                ns.name().to_string(),
                "--scenario".into(),
                scenario_arg.clone(),
            ];
            args.extend(poll.iter().cloned());
            kids.spawn(&binary(spec, "agent"), args)
                .map_err(|e| fail(e.into()))?;
        }
        Ok(())
    })();
    let outcome = started.and_then(|()| watch(spec, &mut kids, &log.0));
    // Every process is reaped (agents exit on the plant's final state) before the namespace
    // is cleaned, whatever happened.
    if outcome.is_err() {
        kids.terminate();
    }
    let reaped = kids.wait_all(Duration::from_secs(10));
    let cleaned = ns.cleanup();
    let (growth, status) = outcome?;
    reaped.map_err(|e| fail(e.into()))?;
    cleaned.map_err(|e| fail(e.into()))?;
    if !status.success() {
        return Err(fail(anyhow::anyhow!("the plant failed: {status}")));
    }

    let text =
        std::fs::read_to_string(&log.0).map_err(|e| RunError::io(NAME, "read the cycle log", e))?;
    let (cycle, degraded, lines) = parse_log(&text, spec.warmup);
    if lines != spec.total_ticks() {
        return Err(fail(anyhow::anyhow!(
            "the cycle log has {lines} ticks, expected {}",
            spec.total_ticks()
        )));
    }
    if let Some(tick) = degraded.first() {
        return Err(RunError::TickTimeout {
            transport: NAME,
            tick: *tick,
            got: 0,
            n: spec.n,
            timeout: spec.tick_timeout,
        });
    }
    let (wall, cpu) = match growth {
        (Some(a), Some(b)) if b.lines > a.lines => {
            // Scale the window's figures to the recorded ticks.
            let per_tick = (b.at - a.at).as_secs_f64() / (b.lines - a.lines) as f64;
            let cpu_per_tick =
                (b.cpu.saturating_sub(a.cpu)).as_secs_f64() / (b.lines - a.lines) as f64;
            (
                Some(Duration::from_secs_f64(per_tick * spec.ticks as f64)),
                Some(Duration::from_secs_f64(cpu_per_tick * spec.ticks as f64)),
            )
        }
        _ => (None, None),
    };
    Ok(Run {
        cycle,
        ticks: spec.ticks,
        wall: wall.unwrap_or(Duration::ZERO),
        answers: spec.n as u64 * spec.total_ticks(),
        final_positions: None,
        cpu,
        realtime: None,
    })
}

type Watched = ((Option<Growth>, Option<Growth>), std::process::ExitStatus);

/// Waits for the plant (child 0) to exit, sampling the growth of its cycle log.
fn watch(spec: &Spec, kids: &mut Children, log: &Path) -> Result<Watched, RunError> {
    let hard_deadline = Instant::now()
        + Duration::from_secs(60)
        + spec.tick_timeout
        + Duration::from_millis(20) * u32::try_from(spec.total_ticks()).unwrap_or(u32::MAX);
    let pids = kids.pids();
    let mut file: Option<File> = None;
    let mut buf = vec![0u8; 1 << 16];
    let mut lines = 0u64;
    let mut first: Option<Growth> = None;
    let mut last: Option<Growth> = None;
    loop {
        if let Some(status) = kids.exited(0) {
            return Ok(((first, last), status));
        }
        if Instant::now() > hard_deadline {
            return Err(RunError::failed(
                NAME,
                anyhow::anyhow!("the plant did not finish in time"),
            ));
        }
        if file.is_none() {
            file = File::open(log).ok();
        }
        if let Some(f) = &mut file {
            let before = lines;
            while let Ok(len) = f.read(&mut buf) {
                if len == 0 {
                    break;
                }
                lines += buf[..len].iter().filter(|&&b| b == b'\n').count() as u64;
            }
            if lines > before {
                let g = Growth {
                    at: Instant::now(),
                    lines,
                    cpu: protocol::cpu_time(&pids),
                };
                first.get_or_insert(g);
                last = Some(g);
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The cycle times after `warmup` lines, the ticks (all lines) without a cycle time, and the
/// number of lines.
fn parse_log(text: &str, warmup: u64) -> (Histogram<u64>, Vec<u64>, u64) {
    let mut h = protocol::ns_histogram();
    let mut degraded = Vec::new();
    let mut count = 0;
    for (k, line) in text.lines().enumerate() {
        let k = k as u64;
        count += 1;
        match line.trim().parse::<u64>() {
            Ok(ns) if k >= warmup => {
                h.saturating_record(ns.max(1));
            }
            Ok(_) => {}
            Err(_) => degraded.push(k),
        }
    }
    (h, degraded, count)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_lines_after_warmup_are_recorded_and_gaps_reported() {
        let (h, degraded, lines) = parse_log("100\n200\n-\n300\n400\n", 2);
        assert_eq!(lines, 5);
        assert_eq!(degraded, vec![2]);
        assert_eq!(h.len(), 2);
        assert_eq!(h.min(), 300);
    }
}
