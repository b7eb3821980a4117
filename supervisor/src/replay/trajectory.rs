//! A recording as a trajectory log (`supervisor plot FILE.mcap`): its scene ticks, with the
//! plant's positions, the commands of those ticks' steps and their timing.

use std::collections::BTreeMap;

use crate::trajlog::{LogHeader, LogMeter, TickRecord, TimingRecord, Trajectory};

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
    Trajectory { header, ticks }
}
