//! The recording's annotation channels: `/formation/symmetry`, `/plant/timing` and the event
//! log `/supervisor/events` (faults and recoveries, refused commands, notes).

use serde::Serialize;
use wire::{RecordHeader, StepEntry, StepHeader, TelemetryHeader};

use super::scene::{Time, stamp};
use super::{McapRecorder, RecordError, Stamp};
use crate::events::FaultEvent;

/// A `foxglove.Log` message.
#[derive(Serialize)]
struct Log<'a> {
    timestamp: Time,
    level: u32,
    message: &'a str,
    name: &'a str,
    file: &'static str,
    line: u32,
}

/// A `/formation/symmetry` message (`formation.Symmetry`).
#[derive(Serialize)]
struct SymmetryMessage {
    tick: u64,
    t: f64,
    edge_max: f64,
    self_max: f64,
    cnv_full: f64,
    predicted_cnv_full: f64,
    lambda_min: f64,
}

/// A `/plant/timing` message (`formation.PlantTiming`), microseconds.
#[derive(Serialize)]
struct TimingMessage {
    tick: u64,
    epoch: u32,
    cycle_us: Option<f64>,
    period_us: Option<f64>,
    period_jitter_us: Option<f64>,
    late_us: Option<f64>,
    latency_max_us: Option<f64>,
    latency_mean_us: Option<f64>,
}

/// Foxglove's log levels.
pub(super) const INFO: u32 = 2;
pub(super) const WARNING: u32 = 3;
pub(super) const ERROR: u32 = 4;

fn who(agent: Option<usize>) -> String {
    agent.map_or("plant".to_string(), |a| format!("agent {a}"))
}

/// The event log's line for a process lost; [`parse_event`] reads it back.
fn lost_message(e: &FaultEvent) -> String {
    format!(
        "{} (pid {}) lost at tick {}: {}{} ({}); {}",
        who(e.agent),
        e.pid,
        e.tick,
        e.cause,
        if e.injected { ", injected" } else { "" },
        e.exit,
        if e.restarted {
            "restarting it"
        } else {
            "not restarted"
        }
    )
}

/// The event log's line for a replacement's first work at `tick`.
fn recovered_message(e: &FaultEvent, tick: u64) -> String {
    format!(
        "{} recovered at tick {tick} (new pid {}), {:.3} ms after the fault",
        who(e.agent),
        e.new_pid.unwrap_or(0),
        e.recovery_ms.unwrap_or(f64::NAN)
    )
}

/// A fault line of `/supervisor/events`, read back (`supervisor plot` of a recording marks
/// them; the report attachment is missing when the run failed, the event log is not).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum EventLine {
    /// A process lost: 1-based agent (`None`: the plant), tick, cause, injected, restarted.
    Lost {
        agent: Option<usize>,
        tick: u64,
        cause: String,
        injected: bool,
        restarted: bool,
    },
    /// The replacement of `agent` (`None`: the plant) first worked at `tick`.
    Recovered { agent: Option<usize>, tick: u64 },
}

/// Reads a line `lost_message` or `recovered_message` wrote; `None` for any other line
/// (notes, refused commands).
pub fn parse_event(message: &str) -> Option<EventLine> {
    let (agent, rest) = match message.strip_prefix("agent ") {
        Some(rest) => {
            let (a, rest) = rest.split_once(' ')?;
            (Some(a.parse().ok()?), rest)
        }
        None => (None, message.strip_prefix("plant ")?),
    };
    if let Some(rest) = rest.strip_prefix("recovered at tick ") {
        let (tick, _) = rest.split_once(' ')?;
        return Some(EventLine::Recovered {
            agent,
            tick: tick.parse().ok()?,
        });
    }
    let rest = rest.strip_prefix("(pid ")?;
    let (_, rest) = rest.split_once(") lost at tick ")?;
    let (tick, rest) = rest.split_once(": ")?;
    // A cause is one word (`killed`, `plant-died`, ...); the exit status follows in brackets.
    let (cause, rest) = rest.split_once(' ')?;
    let (cause, injected) = match cause.strip_suffix(',') {
        Some(cause) => (cause, rest.starts_with("injected ")),
        None => (cause, false),
    };
    Some(EventLine::Lost {
        agent,
        tick: tick.parse().ok()?,
        cause: cause.to_string(),
        injected,
        restarted: rest.ends_with("; restarting it"),
    })
}

impl McapRecorder {
    pub(super) fn log(
        &mut self,
        tick: u64,
        publish_ns: u64,
        level: u32,
        name: &str,
        message: &str,
    ) -> Result<(), RecordError> {
        let t = tick as f64 * self.dt;
        let log = Log {
            timestamp: stamp(t),
            level,
            message,
            name,
            file: "",
            line: 0,
        };
        self.write(self.ids.events, Stamp { tick, publish_ns }, &log)
    }

    pub(super) fn symmetry(
        &mut self,
        h: &RecordHeader,
        positions: &[f64],
    ) -> Result<(), RecordError> {
        let t = h.tick as f64 * self.dt;
        self.points.clear();
        self.points.extend(
            positions
                .chunks_exact(2)
                .map(|xy| formation::Vector2::new(xy[0], xy[1])),
        );
        let (sym, _) = self.meter.measure(t, &self.points);
        let (t0, e0) = *self.cnv_at_0.get_or_insert((t, sym.cnv_full));
        let message = SymmetryMessage {
            tick: h.tick,
            t,
            edge_max: sym.edge_max,
            self_max: sym.self_max,
            cnv_full: sym.cnv_full,
            predicted_cnv_full: e0 * (-self.lambda_min * (t - t0)).exp(),
            lambda_min: self.lambda_min,
        };
        self.write(
            self.ids.symmetry,
            Stamp {
                tick: h.tick,
                publish_ns: h.published_ns,
            },
            &message,
        )
    }

    pub(super) fn timing(
        &mut self,
        h: &StepHeader,
        entries: &[StepEntry],
    ) -> Result<(), RecordError> {
        let us = |ns: u64| (ns != TelemetryHeader::NONE).then(|| ns as f64 / 1000.0);
        let nominal = self
            .nominal_period_ns
            .or((self.periods > 0).then(|| self.period_sum_ns / self.periods as f64));
        let jitter = us(h.period_ns)
            .zip(nominal)
            .map(|(p, nominal)| (p - nominal / 1000.0).abs());
        let latencies = entries
            .iter()
            .filter(|e| e.latency_ns != wire::AgentTelemetry::NONE)
            .map(|e| f64::from(e.latency_ns) / 1000.0);
        let (count, sum, max) = latencies.fold((0u32, 0.0, f64::NAN), |(c, s, m), l| {
            (c + 1, s + l, if m.is_nan() { l } else { m.max(l) })
        });
        let message = TimingMessage {
            tick: h.tick,
            epoch: h.epoch,
            cycle_us: us(h.cycle_ns),
            period_us: us(h.period_ns),
            period_jitter_us: jitter,
            late_us: us(h.late_ns),
            latency_max_us: (count > 0).then_some(max),
            latency_mean_us: (count > 0).then(|| sum / f64::from(count)),
        };
        self.write(
            self.ids.timing,
            Stamp {
                tick: h.tick,
                publish_ns: h.published_ns,
            },
            &message,
        )
    }

    /// A telemetry record: commands the plant refused since the last one are logged.
    pub fn telemetry(&mut self, h: &TelemetryHeader) -> Result<(), RecordError> {
        if h.is_startup() {
            return Ok(());
        }
        let before = match self.rejected {
            Some((epoch, total)) if epoch == h.epoch => total,
            _ => 0,
        };
        self.rejected = Some((h.epoch, h.rejected_total));
        if h.rejected_total > before {
            let causes: Vec<String> = wire::payload::RejectCause::ALL
                .iter()
                .filter(|c| h.rejected_by_cause[**c as usize] > 0)
                .map(|c| format!("{} {}", c.name(), h.rejected_by_cause[*c as usize]))
                .collect();
            let message = format!(
                "plant (epoch {}) rejected {} command(s) by tick {} (totals: {})",
                h.epoch,
                h.rejected_total - before,
                h.tick,
                causes.join(", ")
            );
            self.log(h.tick, h.published_ns, WARNING, "plant", &message)?;
        }
        Ok(())
    }

    /// The fault log's new events and recoveries (called as the run goes).
    pub fn events(&mut self, events: &[FaultEvent]) -> Result<(), RecordError> {
        for e in events.get(self.events_logged..).unwrap_or_default() {
            let message = lost_message(e);
            let level = if e.injected || e.restarted {
                WARNING
            } else {
                ERROR
            };
            self.log(e.tick, e.fault_ns, level, "supervisor", &message)?;
        }
        self.events_logged = events.len();
        self.recoveries_logged.resize(events.len(), false);
        for (i, e) in events.iter().enumerate() {
            if let (Some(tick), false) = (e.recovered_tick, self.recoveries_logged[i]) {
                self.recoveries_logged[i] = true;
                let message = recovered_message(e, tick);
                self.log(tick, e.fault_ns, INFO, "supervisor", &message)?;
            }
        }
        Ok(())
    }

    /// Logs a supervisor event of its own (a hang injected, a stop asked).
    pub fn note(&mut self, tick: u64, at_ns: u64, message: &str) -> Result<(), RecordError> {
        self.log(tick, at_ns, INFO, "supervisor", message)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn event(agent: Option<usize>, cause: &'static str, injected: bool) -> FaultEvent {
        FaultEvent {
            time_s: 1.5,
            tick: 300,
            agent,
            cause,
            injected,
            pid: 4321,
            exit: "signal: 9 (SIGKILL) (reaped)".into(),
            restarted: agent.is_some(),
            new_pid: Some(77),
            spare: false,
            recovered_tick: Some(350),
            recovery_ms: Some(2.5),
            fault_ns: 0,
        }
    }

    #[test]
    fn the_event_log_s_fault_lines_read_back() {
        for e in [
            event(Some(2), "killed", true),
            event(Some(12), "hung", true),
            event(Some(3), "exited", false),
            event(None, "plant-killed", true),
        ] {
            assert_eq!(
                parse_event(&lost_message(&e)),
                Some(EventLine::Lost {
                    agent: e.agent,
                    tick: 300,
                    cause: e.cause.to_string(),
                    injected: e.injected,
                    restarted: e.restarted,
                }),
                "{}",
                lost_message(&e)
            );
            assert_eq!(
                parse_event(&recovered_message(&e, 350)),
                Some(EventLine::Recovered {
                    agent: e.agent,
                    tick: 350
                })
            );
        }
        assert_eq!(
            parse_event("agent 3 (pid 9) hung (SIGSTOP, injected)"),
            None
        );
        assert_eq!(
            parse_event("plant (epoch 1) rejected 2 command(s) by tick 5"),
            None
        );
    }
}
