//! Reading a recording back: its steps, keyframes and scene positions, its scenario and
//! report, and whether the file was whole.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use scenario::{Scenario, Setup};
use thiserror::Error;

use crate::record::channels;
use crate::record::messages::{ReplayKeyframe, ReplayStep};

/// Why a file cannot be replayed at all (exit code 2).
#[derive(Debug, Error)]
pub enum ReadError {
    #[error("cannot read {}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: not a recording: {why}", path.display())]
    NotRecording { path: PathBuf, why: String },
}

/// A scene's agent positions at one tick (the spheres of its `agents` entity, in label order).
#[derive(Debug, Clone, PartialEq)]
pub struct ScenePositions {
    pub tick: u64,
    pub positions: Vec<[f64; 2]>,
}

/// One `/plant/timing` message's figures that a trajectory log keeps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    pub tick: u64,
    pub cycle_us: f64,
    pub period_us: f64,
}

/// What a recording holds, as read.
#[derive(Debug, Clone)]
pub struct Recording {
    pub path: PathBuf,
    pub setup: Setup,
    /// The scenario as attached.
    pub scenario_text: String,
    /// `formation.run` metadata.
    pub run: BTreeMap<String, String>,
    /// `formation.build` metadata.
    pub build: BTreeMap<String, String>,
    /// The final report, if the run made one.
    pub report: Option<serde_json::Value>,
    /// Every step in file order (a repeated tick appears once per epoch that ran it).
    pub steps: Vec<ReplayStep>,
    pub keyframes: Vec<ReplayKeyframe>,
    pub scenes: Vec<ScenePositions>,
    pub timing: Vec<Timing>,
    /// The fault lines of `/supervisor/events`, in file order.
    pub events: Vec<crate::record::EventLine>,
    /// `None` when the file was read to its end; else why reading stopped (a truncated or
    /// damaged file: what came before is kept).
    pub damage: Option<String>,
}

fn f64_of(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

fn scene_positions(value: &serde_json::Value, n: usize, tick: u64) -> Option<ScenePositions> {
    let entities = value.get("entities")?.as_array()?;
    let agents = entities.iter().find(|e| e["id"] == "agents")?;
    let spheres = agents.get("spheres")?.as_array()?;
    let positions = spheres
        .iter()
        .take(n)
        .map(|s| {
            let p = &s["pose"]["position"];
            [f64_of(&p["x"]), f64_of(&p["y"])]
        })
        .collect();
    Some(ScenePositions { tick, positions })
}

impl Recording {
    /// Reads `path`. A file that is not an MCAP recording of this project is an error; a
    /// damaged or truncated one is read as far as it goes, and [`Recording::damage`] says why
    /// it stopped.
    pub fn read(path: &Path) -> Result<Self, ReadError> {
        let buf = std::fs::read(path).map_err(|source| ReadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let not = |why: String| ReadError::NotRecording {
            path: path.to_path_buf(),
            why,
        };
        let mut run = BTreeMap::new();
        let mut build = BTreeMap::new();
        let mut scenario_text = None;
        let mut report = None;
        let mut damage = None;
        let records = mcap::read::LinearReader::new_with_options(
            &buf,
            mcap::read::Options::IgnoreEndMagic.into(),
        )
        .map_err(|e| not(format!("not an MCAP file ({e})")))?;
        for record in records {
            match record {
                Ok(mcap::records::Record::Metadata(m)) if m.name == channels::RUN_METADATA => {
                    run = m.metadata;
                }
                Ok(mcap::records::Record::Metadata(m)) if m.name == channels::BUILD_METADATA => {
                    build = m.metadata;
                }
                Ok(mcap::records::Record::Attachment { header, data, .. }) => {
                    if header.name == channels::SCENARIO_ATTACHMENT {
                        scenario_text = Some(String::from_utf8_lossy(&data).into_owned());
                    } else if header.name == channels::REPORT_ATTACHMENT {
                        report = serde_json::from_slice(&data).ok();
                    }
                }
                Ok(_) => {}
                Err(e) => {
                    damage = Some(e.to_string());
                    break;
                }
            }
        }
        let scenario_text = scenario_text.ok_or_else(|| match &damage {
            Some(why) if run.is_empty() => not(format!("not an MCAP file of a run ({why})")),
            _ => not(format!("no {} attachment", channels::SCENARIO_ATTACHMENT)),
        })?;
        let setup = Scenario::from_toml(&scenario_text)
            .and_then(|s| s.build())
            .map_err(|e| not(format!("its {}: {e}", channels::SCENARIO_ATTACHMENT)))?;
        let n = setup.formation.n();
        let mut recording = Self {
            path: path.to_path_buf(),
            setup,
            scenario_text,
            run,
            build,
            report,
            steps: Vec::new(),
            keyframes: Vec::new(),
            scenes: Vec::new(),
            timing: Vec::new(),
            events: Vec::new(),
            damage,
        };
        let stream = mcap::MessageStream::new_with_options(
            &buf,
            mcap::read::Options::IgnoreEndMagic | mcap::read::Options::ValidateChunkCrcs,
        )
        .map_err(|e| not(format!("not an MCAP file ({e})")))?;
        for message in stream {
            let message = match message {
                Ok(m) => m,
                Err(e) => {
                    recording.damage.get_or_insert(e.to_string());
                    break;
                }
            };
            let bad = |e: serde_json::Error| {
                format!(
                    "a {} message (sequence {}) is not valid: {e}",
                    message.channel.topic, message.sequence
                )
            };
            match message.channel.topic.as_str() {
                t if t == channels::STEP.topic => {
                    let step: ReplayStep =
                        serde_json::from_slice(&message.data).map_err(|e| not(bad(e)))?;
                    if step.agents.len() != n {
                        return Err(not(format!(
                            "the step of tick {} has {} agents, the scenario {n}",
                            step.tick,
                            step.agents.len()
                        )));
                    }
                    recording.steps.push(step);
                }
                t if t == channels::KEYFRAME.topic => {
                    let k: ReplayKeyframe =
                        serde_json::from_slice(&message.data).map_err(|e| not(bad(e)))?;
                    if k.positions.len() != n {
                        return Err(not(format!(
                            "the keyframe of tick {} has {} positions, the scenario {n}",
                            k.tick,
                            k.positions.len()
                        )));
                    }
                    recording.keyframes.push(k);
                }
                t if t == channels::SCENE.topic => {
                    let value: serde_json::Value =
                        serde_json::from_slice(&message.data).map_err(|e| not(bad(e)))?;
                    if let Some(s) = scene_positions(&value, n, u64::from(message.sequence)) {
                        recording.scenes.push(s);
                    }
                }
                t if t == channels::TIMING.topic => {
                    let value: serde_json::Value =
                        serde_json::from_slice(&message.data).map_err(|e| not(bad(e)))?;
                    recording.timing.push(Timing {
                        tick: value["tick"]
                            .as_u64()
                            .unwrap_or(u64::from(message.sequence)),
                        cycle_us: f64_of(&value["cycle_us"]),
                        period_us: f64_of(&value["period_us"]),
                    });
                }
                t if t == channels::EVENTS.topic => {
                    let value: serde_json::Value =
                        serde_json::from_slice(&message.data).map_err(|e| not(bad(e)))?;
                    if value["name"] == "supervisor"
                        && let Some(e) = value["message"]
                            .as_str()
                            .and_then(crate::record::parse_event)
                    {
                        recording.events.push(e);
                    }
                }
                _ => {}
            }
        }
        if recording.steps.is_empty()
            && recording.keyframes.is_empty()
            && let Some(why) = &recording.damage
        {
            return Err(not(format!("no step or keyframe could be read ({why})")));
        }
        Ok(recording)
    }
}
