//! The recording written on a thread of its own, at the least CPU share (nice 19): the
//! supervision loop only copies the plant's records off the bus and hands them over, so that
//! encoding and writing the file take the CPU the plant and the agents leave, not theirs.
//!
//! The hand-over queue is unbounded: when the machine is busy the writer lags and catches up
//! later (at the latest when the run ends); no record is dropped on the way.

use std::path::Path;
use std::sync::mpsc::{Receiver, Sender, channel};
use std::thread::JoinHandle;

use scenario::Setup;
use wire::{RecordHeader, StepEntry, StepHeader, TelemetryHeader};

use super::{McapRecorder, RecordError};
use crate::report::FaultEvent;

enum Message {
    Step(StepHeader, Vec<StepEntry>),
    Record(RecordHeader, Vec<f64>),
    Telemetry(TelemetryHeader),
    Events(Vec<FaultEvent>),
    Note(u64, u64, String),
    Finish {
        tick: u64,
        report_json: Option<Vec<u8>>,
        failure: Option<String>,
    },
}

/// What the writer counted, once the file is finished.
#[derive(Debug, Clone, Copy, Default)]
pub struct Written {
    pub steps: u64,
    /// Ticks missing between the steps of one plant (marked in the file).
    pub missing: u64,
}

/// A recording being written on its own thread.
pub struct RecorderThread {
    tx: Sender<Message>,
    writer: JoinHandle<Result<Written, RecordError>>,
    /// The events handed over so far: how many, how many of them recovered.
    events_sent: (usize, usize),
}

fn write(mut recorder: McapRecorder, rx: &Receiver<Message>) -> Result<Written, RecordError> {
    // Without a lower priority the recording still works; it only competes for the CPU.
    if let Err(e) = platform::process::background_thread() {
        eprintln!("warning: the recording is written at normal priority: {e}");
    }
    let mut failed = None;
    for message in rx {
        let outcome = match message {
            _ if failed.is_some() => {
                // A write failed: what comes after is dropped, the error is told at the end.
                continue;
            }
            Message::Step(h, entries) => recorder.step(&h, &entries),
            Message::Record(h, values) => recorder.record(&h, &values),
            Message::Telemetry(h) => recorder.telemetry(&h),
            Message::Events(events) => recorder.events(&events),
            Message::Note(tick, at_ns, text) => recorder.note(tick, at_ns, &text),
            Message::Finish {
                tick,
                report_json,
                failure,
            } => {
                let written = Written {
                    steps: recorder.steps,
                    missing: recorder.missing,
                };
                recorder.finish(tick, report_json.as_deref(), failure.as_deref())?;
                return Ok(written);
            }
        };
        if let Err(e) = outcome {
            failed = Some(e);
        }
    }
    // The supervisor went without finishing: the file is left as far as it was written.
    Err(failed.unwrap_or(RecordError::Unfinished {
        path: recorder.path.clone(),
    }))
}

impl RecorderThread {
    /// Creates the file (in the caller, so that a bad path is told at once) and starts its
    /// writer.
    pub fn create(path: &Path, setup: &Setup, every: u64) -> Result<Self, RecordError> {
        let recorder = McapRecorder::create(path, setup, every)?;
        let (tx, rx) = channel();
        let writer = std::thread::Builder::new()
            .name("recording".into())
            .spawn(move || write(recorder, &rx))
            .map_err(|source| RecordError::Create {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(Self {
            tx,
            writer,
            events_sent: (0, 0),
        })
    }

    fn send(&self, message: Message) {
        // A writer that stopped has its error waiting for `finish`.
        self.tx.send(message).ok();
    }

    pub fn step(&self, h: &StepHeader, entries: &[StepEntry]) {
        self.send(Message::Step(*h, entries.to_vec()));
    }

    pub fn record(&self, h: &RecordHeader, values: &[f64]) {
        self.send(Message::Record(*h, values.to_vec()));
    }

    pub fn telemetry(&self, h: &TelemetryHeader) {
        if h.rejected_total > 0 {
            self.send(Message::Telemetry(*h));
        }
    }

    /// The fault log, handed over when it has changed.
    pub fn events(&mut self, events: &[FaultEvent]) {
        let now = (
            events.len(),
            events.iter().filter(|e| e.recovered_tick.is_some()).count(),
        );
        if now != self.events_sent {
            self.events_sent = now;
            self.send(Message::Events(events.to_vec()));
        }
    }

    pub fn note(&self, tick: u64, at_ns: u64, text: String) {
        self.send(Message::Note(tick, at_ns, text));
    }

    /// Finishes the file (see [`McapRecorder::finish`]) and waits for the writer.
    pub fn finish(
        self,
        tick: u64,
        report_json: Option<Vec<u8>>,
        failure: Option<String>,
    ) -> Result<Written, RecordError> {
        self.send(Message::Finish {
            tick,
            report_json,
            failure,
        });
        drop(self.tx);
        self.writer.join().unwrap_or_else(|_| {
            Err(RecordError::Unfinished {
                path: std::path::PathBuf::from("(the recording's writer panicked)"),
            })
        })
    }
}
