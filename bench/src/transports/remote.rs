//! `remote`: the runtime with all `n` agents on a second host, through the Zenoh bridge. On
//! loopback, each "host" in its own iceoryx2 namespace: `supervisor run --remote h2:1-N
//! --listen tcp/127.0.0.1:<free port> --json --cycle-log FILE` and `supervisor join --connect
//! ... --host h2`. The cycle times are the plant's own (state published -> last command in),
//! read from its cycle log as for the `iceoryx2` transport; a tick is then a whole bridge
//! round: the plant's host sends one message with the state, the remote host's bridge wakes
//! its agents and sends their commands back in one message.
//!
//! Zenoh's own round trip in the same run is the bridge's (`hosts[].rtt_us` of the report):
//! state message sent -> the host's answer in, on the plant's clock.
//!
//! Lockstep only. CPU is not measured (the agents are the join's children, out of the
//! bench's sight).
//!
//! `remote-tls`: the same over mutual TLS (`--listen tls/...`, `join --connect tls/...`, with
//! a CA and the two hosts' certificates that `supervisor certs` writes for the run): what a
//! secured swarm pays per tick for encryption and the access control on the plant's side.

use std::fs::File;
use std::time::Duration;

use platform::Signal;

use super::iceoryx2::{self, Iceoryx2, TempFile};
use crate::children::Children;
use crate::protocol::{Mode, RoundTrip, Run, RunError, Spec, Transport};
use crate::runtime::Process;

/// The second host's name.
const HOST: &str = "h2";

/// The `remote` transport, or `remote-tls` (`tls`).
#[derive(Debug, Clone, Copy)]
pub struct Remote {
    pub tls: bool,
}

impl Remote {
    fn name(&self) -> &'static str {
        if self.tls { "remote-tls" } else { "remote" }
    }
}

/// A folder of the bench's, removed with what is in it on drop.
struct TempDir(std::path::PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.0).ok();
    }
}

impl Transport for Remote {
    fn name(&self) -> &'static str {
        Remote::name(self)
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
            return Some("lockstep only".into());
        }
        let (exe, _) = spec.runtime.command(Process::Supervisor);
        (!exe.is_file()).then(|| format!("{} not found", exe.display()))
    }

    fn run(&self, spec: &Spec) -> Result<Run, RunError> {
        if let Some(reason) = self.unavailable(spec) {
            return Err(RunError::Unavailable {
                transport: self.name(),
                reason,
            });
        }
        run(spec, self.tls)
    }
}

/// `--tls-ca`, `--tls-cert`, `--tls-key` of host `host` with the files in `dir`.
fn tls_flags(dir: &std::path::Path, host: &str) -> Vec<String> {
    let file = |name: String| dir.join(name).display().to_string();
    vec![
        "--tls-ca".into(),
        file("ca.pem".into()),
        "--tls-cert".into(),
        file(format!("{host}.pem")),
        "--tls-key".into(),
        file(format!("{host}.key")),
    ]
}

fn run(spec: &Spec, tls: bool) -> Result<Run, RunError> {
    let name = Remote { tls }.name();
    let fail = |e: anyhow::Error| RunError::failed(name, e);
    let local = iceoryx2::namespace().map_err(|e| fail(e.into()))?;
    let far = iceoryx2::namespace().map_err(|e| fail(e.into()))?;
    let toml = toml::to_string(&iceoryx2::scenario(&Iceoryx2::default(), spec))
        .map_err(|e| fail(e.into()))?;
    let scenario_file = TempFile::new("scenario.toml");
    std::fs::write(&scenario_file.0, toml)
        .map_err(|e| RunError::io(name, "write the scenario", e))?;
    let log = TempFile::new("cycle.log");
    let report = TempFile::new("report.json");
    let stdout = File::create(&report.0).map_err(|e| RunError::io(name, "create the report", e))?;
    let port = super::zenoh::free_port().map_err(|e| RunError::io(name, "find a free port", e))?;
    let endpoint = format!("{}/127.0.0.1:{port}", if tls { "tls" } else { "tcp" });

    let (exe, lead) = spec.runtime.command(Process::Supervisor);
    // The run's CA and certificates, made for it by the runtime itself.
    let certs = TempDir(TempFile::new("certs").0.clone());
    let (plant_tls, join_tls) = if tls {
        let made = std::process::Command::new(&exe)
            .args(&lead)
            .args(["certs", "--out"])
            .arg(&certs.0)
            .args(["--hosts", &format!("plant,{HOST}")])
            .output()
            .map_err(|e| RunError::io(name, "run supervisor certs", e))?;
        if !made.status.success() {
            return Err(fail(anyhow::anyhow!(
                "supervisor certs failed: {}",
                String::from_utf8_lossy(&made.stderr).trim()
            )));
        }
        (tls_flags(&certs.0, "plant"), tls_flags(&certs.0, HOST))
    } else {
        (Vec::new(), Vec::new())
    };
    let mut run_args = lead.clone();
    run_args.extend([
        "run".to_string(),
        "--scenario".into(),
        scenario_file.0.display().to_string(),
        "--namespace".into(),
        local.name().to_string(),
        "--cycle-log".into(),
        log.0.display().to_string(),
        "--live".into(),
        "never".into(),
        "--json".into(),
        "--remote".into(),
        format!("{HOST}:1-{}", spec.n),
        "--listen".into(),
        endpoint.clone(),
    ]);
    run_args.extend(plant_tls);
    if let Some(p) = spec.runtime_poll_us {
        run_args.extend(["--poll-us".to_string(), p.to_string()]);
    }
    let mut join_args = lead;
    join_args.extend([
        "join".to_string(),
        "--connect".into(),
        endpoint,
        "--host".into(),
        HOST.into(),
        "--namespace".into(),
        far.name().to_string(),
    ]);
    join_args.extend(join_tls);
    let mut kids = Children::with_death_signal(Signal::Term);
    // Pinned, the runtime places its processes itself, as by default.
    kids.set_env(
        wire::affinity::ENV,
        if spec.pin.is_some() { "spread" } else { "off" },
    );
    let outcome = kids
        .spawn_to(&exe, run_args, stdout)
        .and_then(|_| kids.spawn(&exe, join_args))
        .map_err(|e| fail(e.into()))
        .and_then(|_| iceoryx2::watch(name, spec, &mut kids, &log.0));
    if outcome.is_err() {
        kids.terminate();
    }
    // The join ends when the run does.
    let reaped = kids.wait_all(Duration::from_secs(15));
    // The supervisor and the join clean their namespaces; this only catches what a crash left.
    local.cleanup().ok();
    far.cleanup().ok();
    let ((first, last), status) = outcome?;
    if !status.success() {
        return Err(fail(anyhow::anyhow!("supervisor run failed: {status}")));
    }
    reaped.map_err(|e| fail(e.into()))?;

    let text =
        std::fs::read_to_string(&log.0).map_err(|e| RunError::io(name, "read the cycle log", e))?;
    let (cycle, degraded, lines) = iceoryx2::parse_log(&text, spec.warmup);
    if lines != spec.total_ticks() {
        return Err(fail(anyhow::anyhow!(
            "the cycle log has {lines} ticks, expected {}",
            spec.total_ticks()
        )));
    }
    if let Some(tick) = degraded.first() {
        return Err(RunError::TickTimeout {
            transport: name,
            tick: *tick,
            got: 0,
            n: spec.n,
            timeout: spec.tick_timeout,
        });
    }
    let out = std::fs::read(&report.0).map_err(|e| RunError::io(name, "read the report", e))?;
    let v: serde_json::Value = serde_json::from_slice(&out).map_err(|e| fail(e.into()))?;
    let rtt = bridge_rtt(&v).ok_or_else(|| {
        fail(anyhow::anyhow!(
            "the report has no round trip of host {HOST}"
        ))
    })?;
    Ok(Run {
        cycle,
        ticks: spec.ticks,
        // Over the window in which the plant's log grew, scaled to the recorded ticks.
        wall: match (first, last) {
            (Some(a), Some(b)) if b.lines > a.lines => {
                (b.at - a.at).mul_f64(spec.ticks as f64 / (b.lines - a.lines) as f64)
            }
            _ => Duration::ZERO,
        },
        answers: spec.n as u64 * spec.total_ticks(),
        final_positions: None,
        cpu: None,
        realtime: None,
        link_rtt: Some(rtt),
    })
}

/// The bridge's round trip to [`HOST`] (`hosts[].rtt_us` of the report, microseconds), in ns.
fn bridge_rtt(report: &serde_json::Value) -> Option<RoundTrip> {
    let host = report["hosts"]
        .as_array()?
        .iter()
        .find(|h| h["name"] == HOST)?;
    let ns = |key: &str| host["rtt_us"][key].as_f64().map(|us| us * 1e3);
    Some(RoundTrip {
        p50: ns("p50")?,
        p99: ns("p99")?,
        max: ns("max")?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_round_trip_is_that_of_the_second_host_in_ns() {
        let report = serde_json::json!({"hosts": [
            {"name": "other", "rtt_us": {"p50": 1.0, "p99": 2.0, "max": 3.0}},
            {"name": HOST, "rtt_us": {"p50": 120.5, "p99": 300.0, "max": 900.0}},
        ]});
        let rtt = bridge_rtt(&report).expect("host h2 is there");
        assert_eq!(
            (rtt.p50, rtt.p99, rtt.max),
            (120_500.0, 300_000.0, 900_000.0)
        );
        // Nothing measured (`null`) or no such host: no figure, not zero.
        let null = serde_json::json!({"hosts": [{"name": HOST, "rtt_us": {"p50": null}}]});
        assert!(bridge_rtt(&null).is_none());
        assert!(bridge_rtt(&serde_json::json!({"hosts": []})).is_none());
    }
}
