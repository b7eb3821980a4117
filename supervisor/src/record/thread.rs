//! The recording written on a thread of its own, at the least CPU share (`SCHED_IDLE`): the
//! supervision loop only copies the plant's records off the bus and hands them over, once per
//! drain, so that encoding and writing the file take the CPU the plant and the agents leave.
//!
//! A lockstep run leaves no CPU: its agents and its plant wait by yielding, so whatever else is
//! runnable, at any priority, gets whole time slices between two ticks and delays them. There
//! the writer only holds the plant's records as they came and encodes them when the run has
//! ended ([`Encode::End`]); a realtime run sleeps between its ticks, and the writer encodes as
//! the records come ([`Encode::Live`]). Past [`Encode::End`]'s memory budget the writer encodes
//! the oldest records at once: the file stays whole, and only then does the run pay for it.
//!
//! No record is dropped on the way.

use std::collections::VecDeque;
use std::io::IsTerminal as _;
use std::path::Path;
use std::sync::mpsc::{Receiver, Sender, channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use scenario::{Mode, Setup};
use wire::{RecordHeader, StepEntry, StepHeader, TelemetryHeader};

use super::{McapRecorder, RecordError};
use crate::report::FaultEvent;

/// When the writer encodes what it is handed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Encode {
    /// `end` for a lockstep run, `live` for a realtime one.
    Auto,
    /// As the records come.
    Live,
    /// After the last tick (or once the records held pass the memory budget).
    End,
}

impl Encode {
    /// `Auto` resolved for a run in `mode`.
    pub fn resolve(self, mode: Mode) -> Self {
        match (self, mode) {
            (Self::Auto, Mode::Lockstep) => Self::End,
            (Self::Auto, Mode::Realtime) => Self::Live,
            (other, _) => other,
        }
    }
}

/// The records an [`Encode::End`] writer holds before it starts encoding: about 40 bytes per
/// agent and tick, so 1 GiB holds 400 000 ticks of 64 agents.
pub const HELD_BYTES_BUDGET: usize = 1 << 30;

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

impl Message {
    /// About what the message holds, in bytes.
    fn bytes(&self) -> usize {
        let payload = match self {
            Self::Step(_, entries) => std::mem::size_of_val(entries.as_slice()),
            Self::Record(_, values) => std::mem::size_of_val(values.as_slice()),
            Self::Events(events) => events.len() * std::mem::size_of::<FaultEvent>(),
            Self::Note(_, _, text) => text.len(),
            Self::Telemetry(_) | Self::Finish { .. } => 0,
        };
        std::mem::size_of::<Self>() + payload
    }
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
    tx: Sender<Vec<Message>>,
    /// Messages gathered since the last hand-over: one hand-over (one wake-up of the writer)
    /// per drain of the supervision loop, not one per tick.
    pending: Vec<Message>,
    writer: JoinHandle<Result<Written, RecordError>>,
    /// The events handed over so far: how many, how many of them recovered.
    events_sent: (usize, usize),
}

/// The writer's side: the file, and what it holds unencoded.
struct Writer {
    recorder: McapRecorder,
    held: VecDeque<Message>,
    held_bytes: usize,
    budget: usize,
    /// A write that failed: what comes after is dropped, the error is told at the end.
    failed: Option<RecordError>,
}

impl Writer {
    fn encode(&mut self, message: Message) {
        if self.failed.is_some() {
            return;
        }
        let outcome = match message {
            Message::Step(h, entries) => self.recorder.step(&h, &entries),
            Message::Record(h, values) => self.recorder.record(&h, &values),
            Message::Telemetry(h) => self.recorder.telemetry(&h),
            Message::Events(events) => self.recorder.events(&events),
            Message::Note(tick, at_ns, text) => self.recorder.note(tick, at_ns, &text),
            Message::Finish { .. } => Ok(()),
        };
        if let Err(e) = outcome {
            self.failed = Some(e);
        }
    }

    fn hold(&mut self, message: Message) {
        self.held_bytes += message.bytes();
        self.held.push_back(message);
        if self.held_bytes > self.budget {
            // Down to half the budget, so that the next records are held again for a while.
            while self.held_bytes > self.budget / 2 {
                let Some(oldest) = self.held.pop_front() else {
                    break;
                };
                self.held_bytes -= oldest.bytes();
                self.encode(oldest);
            }
        }
    }

    /// Encodes everything held; on a terminal, tells how far it is every second.
    fn encode_held(&mut self) {
        let total = self.held.len();
        let progress = std::io::stderr().is_terminal();
        let started = Instant::now();
        let mut told = started;
        let mut done = 0usize;
        while let Some(message) = self.held.pop_front() {
            self.encode(message);
            done += 1;
            if progress && done.is_multiple_of(1024) && told.elapsed() >= Duration::from_secs(1) {
                told = Instant::now();
                eprint!("\rwriting the recording: {}%", done * 100 / total.max(1));
            }
        }
        self.held_bytes = 0;
        if progress && told != started {
            eprintln!(
                "\rwriting the recording: done in {:.1} s",
                started.elapsed().as_secs_f64()
            );
        }
    }
}

fn write(
    recorder: McapRecorder,
    encode: Encode,
    rx: &Receiver<Vec<Message>>,
) -> Result<Written, RecordError> {
    // Without a lower priority the recording still works; it only competes for the CPU.
    if let Err(e) = platform::process::background_thread() {
        eprintln!("warning: the recording is written at normal priority: {e}");
    }
    let mut writer = Writer {
        recorder,
        held: VecDeque::new(),
        held_bytes: 0,
        budget: if encode == Encode::Live {
            0
        } else {
            HELD_BYTES_BUDGET
        },
        failed: None,
    };
    for message in rx.iter().flatten() {
        let Message::Finish {
            tick,
            report_json,
            failure,
        } = message
        else {
            writer.hold(message);
            continue;
        };
        writer.encode_held();
        if let Some(e) = writer.failed {
            return Err(e);
        }
        let written = Written {
            steps: writer.recorder.steps,
            missing: writer.recorder.missing,
        };
        writer
            .recorder
            .finish(tick, report_json.as_deref(), failure.as_deref())?;
        return Ok(written);
    }
    // The supervisor went without finishing: what it handed over is written, the file is left
    // without its summary.
    writer.encode_held();
    Err(writer.failed.unwrap_or(RecordError::Unfinished {
        path: writer.recorder.path.clone(),
    }))
}

impl RecorderThread {
    /// Creates the file (in the caller, so that a bad path is told at once) and starts its
    /// writer.
    pub fn create(
        path: &Path,
        setup: &Setup,
        every: u64,
        encode: Encode,
    ) -> Result<Self, RecordError> {
        let recorder = McapRecorder::create(path, setup, every)?;
        let encode = encode.resolve(setup.scenario.run.mode);
        let (tx, rx) = channel();
        let writer = std::thread::Builder::new()
            .name("recording".into())
            .spawn(move || write(recorder, encode, &rx))
            .map_err(|source| RecordError::Create {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(Self {
            tx,
            pending: Vec::new(),
            writer,
            events_sent: (0, 0),
        })
    }

    fn send(&mut self, message: Message) {
        self.pending.push(message);
    }

    /// Hands what was gathered over to the writer.
    pub fn flush(&mut self) {
        if !self.pending.is_empty() {
            // A writer that stopped has its error waiting for `finish`.
            self.tx.send(std::mem::take(&mut self.pending)).ok();
        }
    }

    pub fn step(&mut self, h: &StepHeader, entries: &[StepEntry]) {
        self.send(Message::Step(*h, entries.to_vec()));
    }

    pub fn record(&mut self, h: &RecordHeader, values: &[f64]) {
        self.send(Message::Record(*h, values.to_vec()));
    }

    pub fn telemetry(&mut self, h: &TelemetryHeader) {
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

    pub fn note(&mut self, tick: u64, at_ns: u64, text: String) {
        self.send(Message::Note(tick, at_ns, text));
    }

    /// Finishes the file (see [`McapRecorder::finish`]) and waits for the writer.
    pub fn finish(
        mut self,
        tick: u64,
        report_json: Option<Vec<u8>>,
        failure: Option<String>,
    ) -> Result<Written, RecordError> {
        self.send(Message::Finish {
            tick,
            report_json,
            failure,
        });
        self.flush();
        drop(self.tx);
        self.writer.join().unwrap_or_else(|_| {
            Err(RecordError::Unfinished {
                path: std::path::PathBuf::from("(the recording's writer panicked)"),
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A directory of the test's own, removed when dropped.
    struct Scratch(std::path::PathBuf);

    impl Scratch {
        fn new(name: &str) -> Self {
            let dir = std::env::temp_dir()
                .join(format!("supervisor-record-{name}-{}", std::process::id()));
            std::fs::create_dir_all(&dir).unwrap();
            Self(dir)
        }

        fn path(&self) -> &Path {
            &self.0
        }
    }

    impl Drop for Scratch {
        fn drop(&mut self) {
            std::fs::remove_dir_all(&self.0).ok();
        }
    }

    fn writer(dir: &Path, budget: usize) -> (Writer, usize) {
        let setup = scenario::Scenario::default().build().unwrap();
        let n = setup.scenario.formation.n;
        let recorder = McapRecorder::create(&dir.join("held.mcap"), &setup, 10).unwrap();
        let writer = Writer {
            recorder,
            held: VecDeque::new(),
            held_bytes: 0,
            budget,
            failed: None,
        };
        (writer, n)
    }

    fn step(tick: u64, n: usize) -> Message {
        let header = StepHeader {
            tick,
            n: n as u32,
            ..StepHeader::default()
        };
        Message::Step(header, vec![StepEntry::default(); n])
    }

    #[test]
    fn an_end_writer_encodes_nothing_until_the_end_then_everything_in_order() {
        let dir = Scratch::new("end");
        let (mut w, n) = writer(dir.path(), HELD_BYTES_BUDGET);
        for tick in 0..100 {
            w.hold(step(tick, n));
        }
        assert_eq!(w.recorder.steps, 0);
        assert_eq!(w.held.len(), 100);
        w.encode_held();
        assert_eq!((w.recorder.steps, w.recorder.missing), (100, 0));
        assert_eq!(w.held_bytes, 0);
        assert!(w.failed.is_none());
    }

    #[test]
    fn past_its_budget_a_writer_encodes_its_oldest_records_down_to_half_the_budget() {
        let dir = Scratch::new("budget");
        let (probe, n) = writer(dir.path(), 0);
        drop(probe);
        let one = step(0, n).bytes();
        let (mut w, _) = writer(dir.path(), 10 * one);
        for tick in 0..10 {
            w.hold(step(tick, n));
        }
        assert_eq!(w.recorder.steps, 0, "within the budget nothing is encoded");
        w.hold(step(10, n));
        // 11 held is past 10: down to 5, the oldest 6 encoded.
        assert_eq!((w.recorder.steps, w.held.len()), (6, 5));
        let Some(Message::Step(oldest_held, _)) = w.held.front() else {
            panic!("a step is held");
        };
        assert_eq!(oldest_held.tick, 6);
        w.encode_held();
        assert_eq!((w.recorder.steps, w.recorder.missing), (11, 0));
    }

    #[test]
    fn a_live_writer_holds_nothing() {
        let dir = Scratch::new("live");
        let (mut w, n) = writer(dir.path(), 0);
        for tick in 0..3 {
            w.hold(step(tick, n));
            assert_eq!((w.recorder.steps, w.held.len()), (tick + 1, 0));
        }
    }

    #[test]
    fn auto_is_end_in_lockstep_and_live_in_realtime() {
        assert_eq!(Encode::Auto.resolve(Mode::Lockstep), Encode::End);
        assert_eq!(Encode::Auto.resolve(Mode::Realtime), Encode::Live);
        assert_eq!(Encode::Live.resolve(Mode::Lockstep), Encode::Live);
        assert_eq!(Encode::End.resolve(Mode::Realtime), Encode::End);
    }
}
