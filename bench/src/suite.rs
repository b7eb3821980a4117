//! Runs transports in interleaved rounds, so that machine drift hits all of them alike, and
//! merges each transport's rounds into one [`Measurement`].

use std::time::Duration;

use hdrhistogram::Histogram;

use crate::protocol::{self, RealtimeStats, RoundTrip, RunError, Spec, Transport};

/// How a transport fared.
#[derive(Debug, Clone, PartialEq)]
pub enum Status {
    Ok,
    /// It cannot run here (reason).
    Unavailable(String),
    /// A round failed (the error); the rounds before it are kept.
    Failed(String),
}

/// One transport's merged rounds.
#[derive(Debug, Clone)]
pub struct Measurement {
    pub transport: &'static str,
    pub carries_law: bool,
    pub n: usize,
    pub status: Status,
    /// Cycle time of every recorded tick, ns.
    pub cycle: Histogram<u64>,
    pub ticks: u64,
    pub wall: Duration,
    /// CPU time of the recorded ticks, summed over rounds; `None` if some round did not know it.
    pub cpu: Option<Duration>,
    pub rounds: u32,
    /// p50 and p99 of each round, us (how much the machine drifted between rounds).
    pub round_quantiles: Vec<(f64, f64)>,
    /// Realtime: the period jitter p99 of each round, us.
    pub round_jitter_p99: Vec<f64>,
    pub realtime: Option<RealtimeStats>,
    /// The link's own round trip between hosts (`remote`), the worst round's figures.
    pub link_rtt: Option<RoundTrip>,
}

impl Measurement {
    fn new(t: &dyn Transport, n: usize) -> Self {
        Self {
            transport: t.name(),
            carries_law: t.carries_law(),
            n,
            status: Status::Ok,
            cycle: protocol::ns_histogram(),
            ticks: 0,
            wall: Duration::ZERO,
            cpu: Some(Duration::ZERO),
            rounds: 0,
            round_quantiles: Vec::new(),
            round_jitter_p99: Vec::new(),
            realtime: None,
            link_rtt: None,
        }
    }

    /// True if at least one round ran.
    pub fn has_data(&self) -> bool {
        self.ticks > 0
    }
}

/// Ticks of round `r` of `rounds` when `total` ticks are split as evenly as possible.
pub fn round_ticks(total: u64, rounds: u32, r: u32) -> u64 {
    let rounds = u64::from(rounds.max(1));
    total / rounds + u64::from(u64::from(r) < total % rounds)
}

/// Runs every transport `rounds` times with `spec` (its `ticks` split over the rounds, each
/// round with its own warm-up), rotating the order each round. `progress` gets one line per
/// finished round of a transport.
pub fn run_rounds(
    transports: &[Box<dyn Transport>],
    spec: &Spec,
    rounds: u32,
    progress: &mut dyn FnMut(&str),
) -> Vec<Measurement> {
    let mut out: Vec<Measurement> = transports
        .iter()
        .map(|t| {
            let mut m = Measurement::new(t.as_ref(), spec.n);
            if let Some(reason) = t.unavailable(spec) {
                m.status = Status::Unavailable(reason);
            } else if matches!(spec.mode, protocol::Mode::Realtime { .. }) && !t.supports_realtime()
            {
                m.status = Status::Unavailable("no realtime mode".into());
            } else if spec.mode == protocol::Mode::Lockstep && !t.supports_lockstep() {
                m.status = Status::Unavailable("realtime only".into());
            }
            m
        })
        .collect();
    let count = transports.len();
    let rounds = rounds.max(1);
    for r in 0..rounds {
        let ticks = round_ticks(spec.ticks, rounds, r);
        if ticks == 0 {
            continue;
        }
        let round_spec = Spec {
            ticks,
            ..spec.clone()
        };
        for j in 0..count {
            let idx = (j + r as usize) % count;
            let (Some(t), Some(m)) = (transports.get(idx), out.get_mut(idx)) else {
                continue;
            };
            if m.status != Status::Ok {
                continue;
            }
            match t.run(&round_spec) {
                Ok(run) => {
                    m.cycle.add(&run.cycle).ok();
                    m.ticks += run.ticks;
                    m.wall += run.wall;
                    m.cpu = m.cpu.zip(run.cpu).map(|(a, b)| a + b);
                    m.rounds += 1;
                    if !run.cycle.is_empty() {
                        m.round_quantiles.push((
                            us(run.cycle.value_at_quantile(0.5)),
                            us(run.cycle.value_at_quantile(0.99)),
                        ));
                    }
                    let mut jitter = String::new();
                    if let Some(rt) = run.realtime {
                        if let Some(p) = rt.period_jitter.percentiles() {
                            m.round_jitter_p99.push(p.p99 / 1e3);
                            jitter = format!("  period jitter p99 {:.1} us", p.p99 / 1e3);
                        }
                        merge_realtime(&mut m.realtime, rt);
                    }
                    let rtt = run.link_rtt.map_or(String::new(), |rtt| {
                        format!(
                            "  link round trip p50 {:.1} us  p99 {:.1} us",
                            rtt.p50 / 1e3,
                            rtt.p99 / 1e3
                        )
                    });
                    if let Some(rtt) = run.link_rtt {
                        m.link_rtt.get_or_insert(rtt).merge(&rtt);
                    }
                    progress(&format!(
                        "round {}/{rounds} {:<11} n={:<4} {ticks} ticks  p50 {:.1} us  p99 {:.1} us{jitter}{rtt}",
                        r + 1,
                        m.transport,
                        spec.n,
                        us(run.cycle.value_at_quantile(0.5)),
                        us(run.cycle.value_at_quantile(0.99)),
                    ));
                }
                Err(RunError::Unavailable { reason, .. }) => {
                    m.status = Status::Unavailable(reason);
                }
                Err(e) => {
                    progress(&format!("round {}/{rounds} {}: {e:#}", r + 1, m.transport));
                    m.status = Status::Failed(format!("{e:#}"));
                }
            }
        }
    }
    out
}

fn merge_realtime(into: &mut Option<RealtimeStats>, rt: RealtimeStats) {
    match into {
        None => *into = Some(rt),
        Some(acc) => {
            acc.period_jitter.merge(&rt.period_jitter);
            acc.command_latency.merge(&rt.command_latency);
            match (&mut acc.command_age, &rt.command_age) {
                (Some(a), Some(b)) => a.merge(b),
                (None, Some(b)) => acc.command_age = Some(b.clone()),
                _ => {}
            }
            acc.deadline_misses += rt.deadline_misses;
        }
    }
}

/// Nanoseconds as microseconds.
pub fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounds_split_all_ticks() {
        for (total, rounds) in [(20_000, 5), (7, 3), (2, 5), (0, 1)] {
            let sum: u64 = (0..rounds).map(|r| round_ticks(total, rounds, r)).sum();
            assert_eq!(sum, total);
        }
        assert_eq!(round_ticks(7, 3, 0), 3);
        assert_eq!(round_ticks(7, 3, 2), 2);
    }
}
