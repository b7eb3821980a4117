//! `run --record FILE.mcap`: the whole run as an MCAP file that Foxglove opens and
//! `supervisor replay` recomputes bit for bit.
//!
//! The plant publishes what it knows anyway (`--record-steps`): every tick's step (each
//! agent's `u` as integrated, the tick it answered, its status), sent before the step is
//! taken; the positions it starts from (a keyframe, at tick 0 and at each restarted plant's
//! first tick); every K-th tick's positions and its final state. The supervisor writes them
//! here, off the tick's path. See [`channels`] for the topics and schemas.
//!
//! - `log_time` is simulated time, `tick * dt` in ns, so that the same run gives the same
//!   timeline; `publish_time` is the plant's clock when the tick's state went out; `sequence`
//!   is the tick.
//! - When a restarted plant repeats a tick, both steps are in the file; the later epoch's is
//!   the one that counts.
//! - A step that never reached the supervisor (a gap) is not invented: the gap is logged on
//!   `/supervisor/events` and `supervisor replay` names the first missing tick.
//! - The file is finished (summary, indexes, the report attached) however the run ends: Ctrl-C,
//!   a plant that died, an agent that failed for good, a run that failed.

mod annotations;
pub mod channels;
pub mod live;
pub mod messages;
pub mod scene;
mod thread;

pub use annotations::{EventLine, parse_event};
pub use live::{LiveFeed, LiveReport, LiveServer, start_live};
pub use thread::{Encode, HELD_BYTES_BUDGET, RecorderThread, Written};

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use formation::{Law, Reference};
use scenario::{Mode, RecordCompression, Setup};
use serde::Serialize;
use thiserror::Error;
use wire::{RecordHeader, StepEntry, StepHeader, TelemetryHeader};

use crate::trajlog::{LogHeader, LogMeter};
use annotations::ERROR;
use channels::ChannelIds;
use messages::{ReplayKeyframeOut, ReplayStepOut, StepStatus};
use scene::{SceneSpec, frame_transforms, time_ns};

/// Why a recording could not be written. Every variant names the file.
#[derive(Debug, Error)]
pub enum RecordError {
    #[error("cannot create the recording {}", path.display())]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write the recording {}", path.display())]
    Write {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("the recording {} was not finished", path.display())]
    Unfinished { path: PathBuf },
    #[error("cannot encode a message of the recording {}", path.display())]
    Encode {
        path: PathBuf,
        source: serde_json::Error,
    },
}

/// Messages are written in chunks of about this size: a process killed mid-run loses at most
/// the chunk being filled, and a reader seeks in steps this small.
const CHUNK_BYTES: u64 = 64 << 10;

/// The mcap crate's name of `how`.
pub fn compression(how: RecordCompression) -> Option<mcap::Compression> {
    match how {
        RecordCompression::Zstd => Some(mcap::Compression::Zstd),
        RecordCompression::Lz4 => Some(mcap::Compression::Lz4),
        RecordCompression::None => None,
    }
}

/// The recording being written: to its file, to the live view, or both.
pub struct McapRecorder {
    /// `None` when only the live view is fed.
    writer: Option<mcap::Writer<BufWriter<File>>>,
    live: Option<LiveFeed>,
    path: PathBuf,
    ids: ChannelIds,
    /// A message's JSON, reused.
    buf: Vec<u8>,
    n: usize,
    dt: f64,
    every: u64,
    nominal_period_ns: Option<f64>,
    lambda_min: f64,
    meter: LogMeter,
    reference: Option<Reference>,
    scene: SceneSpec,
    points: Vec<formation::Vector2<f64>>,
    /// The first `cnv_full` measured: the predicted decay starts from it.
    cnv_at_0: Option<(f64, f64)>,
    /// The newest step's status per agent (the scene's colours).
    status: Vec<Option<StepStatus>>,
    /// A scene record waiting for its tick's step (its statuses), which comes after it.
    pending_scene: Option<(RecordHeader, Vec<f64>)>,
    /// The newest step's (epoch, tick), to find gaps.
    last_step: Option<(u32, u64)>,
    /// Lockstep: the periods so far, for the jitter against their mean.
    period_sum_ns: f64,
    periods: u64,
    /// The rejected total of the current plant seen last.
    rejected: Option<(u32, u64)>,
    /// Fault events logged so far, and how many of them were logged recovered.
    events_logged: usize,
    recoveries_logged: Vec<bool>,
    /// Steps written, and ticks missing between steps of one plant.
    pub steps: u64,
    pub missing: u64,
}

/// `log_time`, `publish_time` and `sequence` of a message of tick `tick`.
struct Stamp {
    tick: u64,
    publish_ns: u64,
}

impl McapRecorder {
    /// Creates the file and writes what is known before the run: schemas and channels, the
    /// run's and the build's metadata, the scenario. `every`: the scene's and the timing's
    /// sampling, in ticks.
    pub fn create(path: &Path, setup: &Setup, every: u64) -> Result<Self, RecordError> {
        Self::new(Some(path), setup, every, None)
    }

    /// A recording to the file at `path` (if any) and to the live view `live` (if any): the
    /// same messages, encoded once.
    pub fn new(
        path: Option<&Path>,
        setup: &Setup,
        every: u64,
        live: Option<LiveFeed>,
    ) -> Result<Self, RecordError> {
        let (writer, ids, path) = match path {
            Some(path) => {
                let (writer, ids) = Self::create_file(path, setup)?;
                (Some(writer), ids, path.to_path_buf())
            }
            None => (
                None,
                ChannelIds::positions(),
                PathBuf::from("(the live view)"),
            ),
        };
        let s = &setup.scenario;
        let f = &setup.formation;
        let mut recorder = Self {
            writer,
            live,
            path,
            ids,
            buf: Vec::with_capacity(4096),
            n: f.n(),
            dt: s.formation.dt,
            every,
            nominal_period_ns: (s.run.mode == Mode::Realtime).then(|| 1e9 / s.run.rate_hz),
            lambda_min: setup.spectrum().lambda_min,
            meter: LogMeter::new(f),
            reference: (f.law() == Law::Maneuver).then(|| f.reference().clone()),
            scene: SceneSpec::new(setup),
            points: Vec::with_capacity(f.n()),
            cnv_at_0: None,
            status: vec![None; f.n()],
            pending_scene: None,
            last_step: None,
            period_sum_ns: 0.0,
            periods: 0,
            rejected: None,
            events_logged: 0,
            recoveries_logged: Vec::new(),
            steps: 0,
            missing: 0,
        };
        recorder.write_prologue(setup)?;
        Ok(recorder)
    }

    /// Creates the file with its schemas and channels.
    fn create_file(
        path: &Path,
        setup: &Setup,
    ) -> Result<(mcap::Writer<BufWriter<File>>, ChannelIds), RecordError> {
        let file = File::create(path).map_err(|source| RecordError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        let write_error = |source| RecordError::Write {
            path: path.to_path_buf(),
            source,
        };
        let mut writer = mcap::WriteOptions::new()
            .compression(compression(setup.scenario.run.record_compression))
            // Chunks are compressed on the writer's own thread: zstd's workers (one per core by
            // default) would take every core from the plant and the agents at once, for chunks
            // too small to gain from them.
            .compression_threads(0)
            .chunk_size(Some(CHUNK_BYTES))
            .profile("")
            .create(BufWriter::with_capacity(1 << 16, file))
            .map_err(write_error)?;
        let ids = ChannelIds::add(&mut writer).map_err(write_error)?;
        Ok((writer, ids))
    }

    fn write_error(&self, source: mcap::McapError) -> RecordError {
        RecordError::Write {
            path: self.path.clone(),
            source,
        }
    }

    fn write_prologue(&mut self, setup: &Setup) -> Result<(), RecordError> {
        let scenario = setup.scenario.to_toml().map_err(|e| RecordError::Encode {
            path: self.path.clone(),
            source: serde::ser::Error::custom(e),
        })?;
        let mut run = std::collections::BTreeMap::new();
        if let Ok(serde_json::Value::Object(fields)) = serde_json::to_value(&setup.scenario) {
            for (k, v) in fields {
                let text = match v {
                    serde_json::Value::String(s) => s,
                    other => other.to_string(),
                };
                run.insert(k, text);
            }
        }
        let header = LogHeader::new(setup, self.every);
        let header = serde_json::to_string(&header).map_err(|source| RecordError::Encode {
            path: self.path.clone(),
            source,
        })?;
        run.insert("log_every".to_string(), self.every.to_string());
        run.insert("log_header".to_string(), header);
        let metadata = [
            (channels::RUN_METADATA, run),
            (channels::BUILD_METADATA, channels::build_metadata()),
        ];
        for (name, metadata) in metadata {
            let record = mcap::records::Metadata {
                name: name.to_string(),
                metadata,
            };
            if let Some(writer) = &mut self.writer {
                writer
                    .write_metadata(&record)
                    .map_err(|e| RecordError::Write {
                        path: self.path.clone(),
                        source: e,
                    })?;
            }
        }
        self.attach(
            channels::SCENARIO_ATTACHMENT,
            "application/toml",
            scenario.as_bytes(),
        )
    }

    fn attach(&mut self, name: &str, media_type: &str, data: &[u8]) -> Result<(), RecordError> {
        let attachment = mcap::Attachment {
            log_time: 0,
            create_time: 0,
            name: name.to_string(),
            media_type: media_type.to_string(),
            data: std::borrow::Cow::Borrowed(data),
        };
        match &mut self.writer {
            Some(writer) => writer.attach(&attachment).map_err(|e| RecordError::Write {
                path: self.path.clone(),
                source: e,
            }),
            None => Ok(()),
        }
    }

    /// `message`'s JSON into `buf`.
    fn encode(buf: &mut Vec<u8>, path: &Path, message: &impl Serialize) -> Result<(), RecordError> {
        buf.clear();
        serde_json::to_writer(buf, message).map_err(|source| RecordError::Encode {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Writes `message` on `channel` at tick `at.tick`.
    fn write(
        &mut self,
        channel: u16,
        at: Stamp,
        message: &impl Serialize,
    ) -> Result<(), RecordError> {
        Self::encode(&mut self.buf, &self.path, message)?;
        self.write_buf(channel, at)
    }

    /// Writes the message in `buf` on `channel` at tick `at.tick`.
    fn write_buf(&mut self, channel: u16, at: Stamp) -> Result<(), RecordError> {
        let log_time = time_ns(at.tick as f64 * self.dt);
        if let Some(live) = &self.live {
            live.send(self.ids.place_of(channel), log_time, &self.buf);
        }
        let Some(writer) = &mut self.writer else {
            return Ok(());
        };
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: u32::try_from(at.tick).unwrap_or(u32::MAX),
            log_time,
            publish_time: at.publish_ns,
        };
        writer
            .write_to_known_channel(&header, &self.buf)
            .map_err(|e| RecordError::Write {
                path: self.path.clone(),
                source: e,
            })
    }

    /// A trajectory record of the plant: a keyframe, a logged tick or the final state.
    pub fn record(&mut self, h: &RecordHeader, values: &[f64]) -> Result<(), RecordError> {
        let Some(positions) = values.get(..2 * self.n) else {
            return Ok(());
        };
        if h.is_keyframe() || h.is_final() {
            let keyframe = ReplayKeyframeOut {
                tick: h.tick,
                epoch: h.epoch,
                positions,
            };
            let at = Stamp {
                tick: h.tick,
                publish_ns: h.published_ns,
            };
            self.write(self.ids.keyframe, at, &keyframe)?;
        }
        if h.is_keyframe() {
            return Ok(());
        }
        if h.tick.is_multiple_of(self.every) || h.is_final() {
            self.flush_scene()?;
            self.symmetry(h, positions)?;
            if h.is_final() {
                self.scene(h, positions)?;
            } else {
                self.pending_scene = Some((*h, positions.to_vec()));
            }
        }
        Ok(())
    }

    fn flush_scene(&mut self) -> Result<(), RecordError> {
        if let Some((h, p)) = self.pending_scene.take() {
            self.scene(&h, &p)?;
        }
        Ok(())
    }

    fn scene(&mut self, h: &RecordHeader, positions: &[f64]) -> Result<(), RecordError> {
        let t = h.tick as f64 * self.dt;
        let chi = self.reference.as_ref().map(|r| r.at(t));
        let s = chi.map_or(1.0, |c| c.s);
        let at = || Stamp {
            tick: h.tick,
            publish_ns: h.published_ns,
        };
        let update = self.scene.update(t, positions, &self.status, s);
        Self::encode(&mut self.buf, &self.path, &update)?;
        self.write_buf(self.ids.scene, at())?;
        self.write(self.ids.tf, at(), &frame_transforms(t, chi.as_ref()))
    }

    /// A step record of the plant: `/replay/step`, and every K-th tick `/plant/timing`.
    pub fn step(&mut self, h: &StepHeader, entries: &[StepEntry]) -> Result<(), RecordError> {
        if entries.len() != self.n {
            return Ok(());
        }
        let publish_ns = h.published_ns;
        if let Some((epoch, tick)) = self.last_step
            && epoch == h.epoch
            && h.tick > tick + 1
        {
            let lost = h.tick - tick - 1;
            self.missing += lost;
            let message = format!(
                "{lost} steps (ticks {}..={}) never reached the supervisor: the recording \
                 cannot be replayed across them",
                tick + 1,
                h.tick - 1
            );
            self.log(tick + 1, publish_ns, ERROR, "supervisor", &message)?;
        }
        self.last_step = Some((h.epoch, h.tick));
        let step = ReplayStepOut {
            tick: h.tick,
            epoch: h.epoch,
            agents: entries,
        };
        self.write(
            self.ids.step,
            Stamp {
                tick: h.tick,
                publish_ns,
            },
            &step,
        )?;
        self.steps += 1;
        for (s, e) in self.status.iter_mut().zip(entries) {
            *s = Some(StepStatus::of_wire(e.status));
        }
        if let Some((r, p)) = &self.pending_scene
            && r.tick <= h.tick
        {
            let (r, p) = (*r, p.clone());
            self.pending_scene = None;
            self.scene(&r, &p)?;
        }
        if h.period_ns != TelemetryHeader::NONE {
            self.period_sum_ns += h.period_ns as f64;
            self.periods += 1;
        }
        if h.tick.is_multiple_of(self.every) {
            self.timing(h, entries)?;
        }
        Ok(())
    }

    /// Finishes the file: what is pending, the report (when the run made one) or why it
    /// failed, the summary and indexes; then syncs it to disk.
    pub fn finish(
        mut self,
        tick: u64,
        report_json: Option<&[u8]>,
        failure: Option<&str>,
    ) -> Result<(), RecordError> {
        self.flush_scene()?;
        if let Some(why) = failure {
            self.log(
                tick,
                wire::clock::monotonic_ns(),
                ERROR,
                "supervisor",
                &format!("the run failed: {why}"),
            )?;
        }
        if let Some(text) = report_json {
            self.attach(channels::REPORT_ATTACHMENT, "application/json", text)?;
        }
        let Some(mut writer) = self.writer.take() else {
            return Ok(());
        };
        writer.finish().map_err(|e| self.write_error(e))?;
        let path = self.path.clone();
        let out = writer.into_inner();
        let file = out.into_inner().map_err(|e| RecordError::Create {
            path: path.clone(),
            source: e.into_error(),
        })?;
        file.sync_all()
            .map_err(|source| RecordError::Create { path, source })
    }
}
