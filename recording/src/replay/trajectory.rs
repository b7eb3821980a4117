//! A recording as a trajectory log (`supervisor plot FILE.mcap`): its scene ticks, with the
//! plant's positions, the commands of those ticks' steps and their timing; the held ticks of
//! every step and the faults of the event log.

use std::collections::BTreeMap;

use crate::record::EventLine;
use crate::record::messages::ReplayStep;
use crate::trajlog::{FaultRecord, LogHeader, LogMeter, TickRecord, TimingRecord, Trajectory};

use super::check::counting_steps;
use super::read::Recording;

/// The trajectory a recording's scenes draw (every K-th tick and the final state).
pub fn trajectory(recording: &Recording) -> Trajectory {
    let every = recording
        .run
        .get("log_every")
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    let header = LogHeader::new(&recording.setup, every);
    let (steps, _) = counting_steps(recording);
    let timing: BTreeMap<u64, _> = recording.timing.iter().map(|t| (t.tick, t)).collect();
    // One scene per tick: a repeated tick's positions are the same.
    let scenes: BTreeMap<u64, _> = recording.scenes.iter().map(|s| (s.tick, s)).collect();
    let mut meter = LogMeter::new(&recording.setup.formation);
    let dt = recording.setup.scenario.formation.dt;
    let ticks = scenes
        .values()
        .map(|scene| {
            let mut record = TickRecord {
                tick: scene.tick,
                t: scene.tick as f64 * dt,
                positions: scene.positions.clone(),
                commands: steps
                    .get(&scene.tick)
                    .map(|s| s.agents.iter().map(|a| a.u).collect()),
                timing: timing.get(&scene.tick).map(|t| TimingRecord {
                    cycle_us: t.cycle_us,
                    period_us: t.period_us,
                }),
                ..TickRecord::default()
            };
            meter.fill(&mut record);
            record
        })
        .collect();
    let n = recording.setup.formation.n();
    Trajectory {
        header,
        ticks,
        faults: faults(&recording.events),
        // As a log: held ticks known only when some agent was held.
        held: Some(held(&steps, n)).filter(|h| h.iter().any(|r| !r.is_empty())),
    }
}

/// Per agent, the ticks its step says it was held, as inclusive ranges (the last epoch's
/// step of a repeated tick, as the report counts it).
fn held(steps: &BTreeMap<u64, &ReplayStep>, n: usize) -> Vec<Vec<[u64; 2]>> {
    let mut held: Vec<Vec<[u64; 2]>> = vec![Vec::new(); n];
    for (&tick, step) in steps {
        for (ranges, a) in held.iter_mut().zip(&step.agents) {
            if !a.status.held() {
                continue;
            }
            match ranges.last_mut() {
                Some(r) if r[1] + 1 == tick => r[1] = tick,
                _ => ranges.push([tick, tick]),
            }
        }
    }
    held
}

/// The faults of the event log, each with the tick its replacement first worked, if any.
fn faults(events: &[EventLine]) -> Vec<FaultRecord> {
    let mut out: Vec<FaultRecord> = Vec::new();
    for e in events {
        match e {
            EventLine::Lost {
                agent,
                tick,
                cause,
                injected,
                restarted,
            } => out.push(FaultRecord {
                tick: *tick,
                agent: *agent,
                cause: cause.clone(),
                injected: *injected,
                restarted: *restarted,
                recovered_tick: None,
            }),
            // A recovery answers the oldest fault of its process not yet recovered.
            EventLine::Recovered { agent, tick } => {
                if let Some(f) = out
                    .iter_mut()
                    .find(|f| f.agent == *agent && f.recovered_tick.is_none() && f.tick <= *tick)
                {
                    f.recovered_tick = Some(*tick);
                }
            }
        }
    }
    out
}
