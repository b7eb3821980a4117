//! The recording written on a thread of its own, at the least CPU share (`SCHED_IDLE`): the
//! supervision loop only copies the plant's records off the bus into a [`Batch`], and hands
//! batches over, so that encoding and writing the file take the CPU the plant and the agents
//! leave.
//!
//! A lockstep run leaves no CPU: its agents and its plant wait by yielding, so whatever else is
//! runnable, at any priority, gets whole time slices between two ticks and delays them. There
//! the loop keeps its batch until the run has ended ([`Encode::End`]), in memory it touched
//! before the first tick (a tick's step is copied into place, nothing is allocated, no page is
//! faulted in), and the writer wakes only to encode the file; a realtime run sleeps between its
//! ticks, and the batch goes over at every drain ([`Encode::Live`]). Past [`HELD_BYTES_BUDGET`]
//! the batch goes over at once: the file stays whole, and only then does the run pay for it.
//!
//! No record is dropped on the way.

use std::io::IsTerminal as _;
use std::ops::Range;
use std::path::Path;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, Sender, channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use scenario::{Mode, Setup};
use wire::step_log::StepLogReader;
use wire::{RecordHeader, StepEntry, StepHeader, TelemetryHeader};

use super::{LiveFeed, McapRecorder, RecordError};
use crate::events::FaultEvent;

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

/// The records an [`Encode::End`] run holds before they are encoded: about 40 bytes per agent
/// and tick, so 1 GiB holds 400 000 ticks of 64 agents.
pub const HELD_BYTES_BUDGET: usize = 1 << 30;

/// One record, in the order it came; its numbers are in its [`Batch`]'s flat buffers.
enum Message {
    /// A tick's step: its entries are `Batch::entries[range]`.
    Step(StepHeader, Range<usize>),
    /// A trajectory record: its values are `Batch::values[range]`.
    Record(RecordHeader, Range<usize>),
    /// Steps the plant committed to its step log: slots `range` of it.
    StepLog(Arc<StepLogReader>, Range<u64>),
    Telemetry(TelemetryHeader),
    Events(Vec<FaultEvent>),
    Note(u64, u64, String),
    /// Answered once everything before it is encoded.
    Sync(Sender<()>),
    Finish {
        tick: u64,
        report_json: Option<Vec<u8>>,
        failure: Option<String>,
    },
}

/// Records gathered by the supervision loop: the messages in order, and the steps' entries
/// and the records' values in two flat buffers that the messages index.
#[derive(Default)]
struct Batch {
    messages: Vec<Message>,
    entries: Vec<StepEntry>,
    values: Vec<f64>,
    /// What the events and the notes hold besides.
    extra_bytes: usize,
}

impl Batch {
    /// A batch with room for the records of `ticks` ticks of `n` agents: a trajectory record
    /// every `every` ticks and at most a message a tick (the step logs' counts), within
    /// `budget` bytes, every page of it written once now, so that filling it allocates nothing
    /// and faults in no page. The steps themselves stay in the plants' step logs; only a plant
    /// without one sends them, into `entries`.
    fn touched(ticks: usize, n: usize, every: usize, budget: usize) -> Self {
        use std::mem::size_of;
        let records = ticks / every.max(1) + 2;
        let values = records.saturating_mul(4 * n).min(budget / size_of::<f64>());
        let messages = (ticks + records + 64).min(budget / size_of::<Message>());
        let mut batch = Self {
            messages: Vec::with_capacity(messages),
            values: Vec::with_capacity(values),
            ..Self::default()
        };
        batch.values.resize(values, 0.0);
        batch
            .messages
            .resize_with(messages, || Message::Telemetry(TelemetryHeader::default()));
        std::hint::black_box(&mut batch);
        batch.values.clear();
        batch.messages.clear();
        batch
    }

    fn is_empty(&self) -> bool {
        self.messages.is_empty()
    }

    /// About what the batch holds, in bytes.
    fn bytes(&self) -> usize {
        use std::mem::size_of;
        self.messages.len() * size_of::<Message>()
            + self.entries.len() * size_of::<StepEntry>()
            + self.values.len() * size_of::<f64>()
            + self.extra_bytes
    }

    fn step(&mut self, h: &StepHeader, entries: &[StepEntry]) {
        let at = self.entries.len();
        self.entries.extend_from_slice(entries);
        self.messages
            .push(Message::Step(*h, at..self.entries.len()));
    }

    fn record(&mut self, h: &RecordHeader, values: &[f64]) {
        let at = self.values.len();
        self.values.extend_from_slice(values);
        self.messages
            .push(Message::Record(*h, at..self.values.len()));
    }

    fn step_log(&mut self, log: &Arc<StepLogReader>, slots: Range<u64>) {
        self.messages.push(Message::StepLog(Arc::clone(log), slots));
    }

    fn push(&mut self, message: Message) {
        self.extra_bytes += match &message {
            Message::Events(events) => events.len() * std::mem::size_of::<FaultEvent>(),
            Message::Note(_, _, text) => text.len(),
            _ => 0,
        };
        self.messages.push(message);
    }
}

/// What the writer counted, once the file is finished.
#[derive(Debug, Clone, Copy, Default)]
pub struct Written {
    pub steps: u64,
    /// Ticks missing between the steps of one plant (marked in the file).
    pub missing: u64,
}

/// The supervision loop's side: the batch being gathered, and when it goes over.
struct Gatherer {
    batch: Batch,
    encode: Encode,
    budget: usize,
}

impl Gatherer {
    /// The batch to hand over now, if any: every drain when live; when the run ends, only past
    /// the budget.
    fn take_due(&mut self) -> Option<Batch> {
        let due = match self.encode {
            Encode::End => self.batch.bytes() > self.budget,
            _ => !self.batch.is_empty(),
        };
        due.then(|| std::mem::take(&mut self.batch))
    }
}

/// A recording being written on its own thread.
pub struct RecorderThread {
    /// `None` once finished.
    tx: Option<Sender<Batch>>,
    gatherer: Gatherer,
    writer: Option<JoinHandle<Result<Written, RecordError>>>,
    /// The events handed over so far: how many, how many of them recovered.
    events_sent: (usize, usize),
}

/// The writer's side: the file.
struct Writer {
    recorder: McapRecorder,
    /// A step read from a step log.
    entries: Vec<StepEntry>,
    /// A write that failed: what comes after is dropped, the error is told at the end.
    failed: Option<RecordError>,
}

/// What a batch asks of the writer once it is encoded.
struct Finish {
    tick: u64,
    report_json: Option<Vec<u8>>,
    failure: Option<String>,
}

impl Writer {
    fn encode(&mut self, batch: &Batch, message: Message) -> Option<Finish> {
        if self.failed.is_some() {
            return None;
        }
        let outcome = match message {
            Message::Step(h, range) => self.recorder.step(&h, &batch.entries[range]),
            Message::Record(h, range) => self.recorder.record(&h, &batch.values[range]),
            Message::StepLog(log, slots) => slots.into_iter().try_for_each(|slot| {
                let h = log.read(slot, &mut self.entries);
                self.recorder.step(&h, &self.entries)
            }),
            Message::Telemetry(h) => self.recorder.telemetry(&h),
            Message::Events(events) => self.recorder.events(&events),
            Message::Note(tick, at_ns, text) => self.recorder.note(tick, at_ns, &text),
            Message::Sync(done) => {
                done.send(()).ok();
                Ok(())
            }
            Message::Finish {
                tick,
                report_json,
                failure,
            } => {
                return Some(Finish {
                    tick,
                    report_json,
                    failure,
                });
            }
        };
        if let Err(e) = outcome {
            self.failed = Some(e);
        }
        None
    }

    /// Encodes a batch in order; on a terminal, a large one tells how far it is every second.
    fn encode_batch(&mut self, mut batch: Batch) -> Option<Finish> {
        let messages = std::mem::take(&mut batch.messages);
        let total = messages.len();
        let progress = std::io::stderr().is_terminal();
        let started = Instant::now();
        let mut told = started;
        let mut finish = None;
        for (done, message) in messages.into_iter().enumerate() {
            if let Some(f) = self.encode(&batch, message) {
                finish = Some(f);
            }
            if progress && done % 1024 == 1023 && told.elapsed() >= Duration::from_secs(1) {
                told = Instant::now();
                eprint!(
                    "\rwriting the recording: {}%",
                    (done + 1) * 100 / total.max(1)
                );
            }
        }
        if progress && told != started {
            eprintln!(
                "\rwriting the recording: done in {:.1} s",
                started.elapsed().as_secs_f64()
            );
        }
        finish
    }
}

fn write(recorder: McapRecorder, rx: &Receiver<Batch>, live: bool) -> Result<Written, RecordError> {
    // Without a lower priority the recording still works; it only competes for the CPU. A
    // live view keeps a small share even beside a lockstep run, which leaves no idle CPU.
    let lowered = match live {
        true => platform::process::low_priority_thread(),
        false => platform::process::background_thread(),
    };
    if let Err(e) = lowered {
        eprintln!("warning: the recording is written at normal priority: {e}");
    }
    let mut writer = Writer {
        recorder,
        entries: Vec::new(),
        failed: None,
    };
    for batch in rx.iter() {
        let Some(Finish {
            tick,
            report_json,
            failure,
        }) = writer.encode_batch(batch)
        else {
            continue;
        };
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
    Err(writer.failed.unwrap_or(RecordError::Unfinished {
        path: writer.recorder.path.clone(),
    }))
}

impl RecorderThread {
    /// Creates the file (in the caller, so that a bad path is told at once) and starts its
    /// writer.
    pub fn create(
        path: Option<&Path>,
        setup: &Setup,
        every: u64,
        encode: Encode,
        live: Option<LiveFeed>,
    ) -> Result<Self, RecordError> {
        let is_live = live.is_some();
        let recorder = McapRecorder::new(path, setup, every, live)?;
        // The live view shows the run as it goes.
        let encode = match is_live {
            true => Encode::Live,
            false => encode.resolve(setup.scenario.run.mode),
        };
        let batch = match encode {
            Encode::End => Batch::touched(
                usize::try_from(setup.scenario.formation.steps).unwrap_or(usize::MAX),
                setup.scenario.formation.n,
                usize::try_from(every).unwrap_or(usize::MAX),
                HELD_BYTES_BUDGET,
            ),
            _ => Batch::default(),
        };
        let (tx, rx) = channel();
        let writer = std::thread::Builder::new()
            .name("recording".into())
            .spawn(move || write(recorder, &rx, is_live))
            .map_err(|source| RecordError::Create {
                path: path.map_or_else(|| "(the live view)".into(), Path::to_path_buf),
                source,
            })?;
        Ok(Self {
            tx: Some(tx),
            gatherer: Gatherer {
                batch,
                encode,
                budget: HELD_BYTES_BUDGET,
            },
            writer: Some(writer),
            events_sent: (0, 0),
        })
    }

    /// Hands what was gathered over to the writer when it is due (see [`Encode`]).
    pub fn flush(&mut self) {
        if let (Some(batch), Some(tx)) = (self.gatherer.take_due(), &self.tx) {
            // A writer that stopped has its error waiting for `finish`.
            tx.send(batch).ok();
        }
    }

    pub fn step(&mut self, h: &StepHeader, entries: &[StepEntry]) {
        self.gatherer.batch.step(h, entries);
    }

    pub fn record(&mut self, h: &RecordHeader, values: &[f64]) {
        self.gatherer.batch.record(h, values);
    }

    /// Slots `slots` of a plant's step log, read when the batch is encoded.
    pub fn step_log(&mut self, log: &Arc<StepLogReader>, slots: Range<u64>) {
        self.gatherer.batch.step_log(log, slots);
    }

    pub fn telemetry(&mut self, h: &TelemetryHeader) {
        if h.rejected_total > 0 {
            self.gatherer.batch.push(Message::Telemetry(*h));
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
            self.gatherer.batch.push(Message::Events(events.to_vec()));
        }
    }

    pub fn note(&mut self, tick: u64, at_ns: u64, text: String) {
        self.gatherer.batch.push(Message::Note(tick, at_ns, text));
    }

    /// Hands over what was gathered and waits until the writer has encoded it (or has
    /// stopped): the live view's counts are then final but for the file's last words.
    pub fn sync(&mut self) {
        let (done_tx, done) = channel();
        let mut batch = std::mem::take(&mut self.gatherer.batch);
        batch.push(Message::Sync(done_tx));
        if let Some(tx) = &self.tx
            && tx.send(batch).is_ok()
        {
            done.recv().ok();
        }
    }

    /// Finishes the file (see [`McapRecorder::finish`]) and waits for the writer.
    pub fn finish(
        mut self,
        tick: u64,
        report_json: Option<Vec<u8>>,
        failure: Option<String>,
    ) -> Result<Written, RecordError> {
        let mut batch = std::mem::take(&mut self.gatherer.batch);
        batch.push(Message::Finish {
            tick,
            report_json,
            failure,
        });
        if let Some(tx) = self.tx.take() {
            tx.send(batch).ok();
        }
        let unfinished = || RecordError::Unfinished {
            path: std::path::PathBuf::from("(the recording's writer panicked)"),
        };
        match self.writer.take() {
            Some(writer) => writer.join().unwrap_or_else(|_| Err(unfinished())),
            None => Err(unfinished()),
        }
    }
}

impl Drop for RecorderThread {
    /// A recording dropped unfinished (the supervisor failed on its way) still gets what was
    /// gathered written, without the file's summary.
    fn drop(&mut self) {
        if let Some(tx) = self.tx.take() {
            tx.send(std::mem::take(&mut self.gatherer.batch)).ok();
            drop(tx);
            if let Some(writer) = self.writer.take() {
                writer.join().ok();
            }
        }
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

    fn writer(dir: &Path) -> (Writer, usize) {
        let setup = scenario::Scenario::default().build().unwrap();
        let n = setup.scenario.formation.n;
        let recorder = McapRecorder::create(&dir.join("held.mcap"), &setup, 10).unwrap();
        let writer = Writer {
            recorder,
            entries: Vec::new(),
            failed: None,
        };
        (writer, n)
    }

    fn step(batch: &mut Batch, tick: u64, n: usize) {
        let header = StepHeader {
            tick,
            n: n as u32,
            ..StepHeader::default()
        };
        let entries: Vec<StepEntry> = (0..n)
            .map(|i| StepEntry {
                u: [tick as f64, i as f64],
                ..StepEntry::default()
            })
            .collect();
        batch.step(&header, &entries);
    }

    fn gatherer(encode: Encode, budget: usize) -> Gatherer {
        Gatherer {
            batch: Batch::default(),
            encode,
            budget,
        }
    }

    #[test]
    fn a_batch_keeps_each_steps_entries_in_place_in_order() {
        let mut batch = Batch::touched(3, 4, 1, HELD_BYTES_BUDGET);
        let room = (batch.values.capacity(), batch.messages.capacity());
        assert!(room.0 >= 5 * 4 * 4 && room.1 >= 3 + 5, "{room:?}");
        assert!(batch.is_empty() && batch.entries.is_empty());
        for tick in 0..3 {
            step(&mut batch, tick, 4);
        }
        assert_eq!(batch.messages.capacity(), room.1);
        for (tick, message) in batch.messages.iter().enumerate() {
            let Message::Step(h, range) = message else {
                panic!("a step");
            };
            assert_eq!(h.tick, tick as u64);
            let u: Vec<[f64; 2]> = batch.entries[range.clone()].iter().map(|e| e.u).collect();
            assert_eq!(
                u,
                (0..4).map(|i| [tick as f64, i as f64]).collect::<Vec<_>>()
            );
        }
        assert_eq!(
            batch.bytes(),
            3 * 4 * 40 + 3 * std::mem::size_of::<Message>()
        );
    }

    #[test]
    fn an_end_run_hands_nothing_over_until_its_budget_then_all_it_holds() {
        let one = {
            let mut b = Batch::default();
            step(&mut b, 0, 6);
            b.bytes()
        };
        let mut g = gatherer(Encode::End, 10 * one);
        for tick in 0..10 {
            step(&mut g.batch, tick, 6);
            assert!(
                g.take_due().is_none(),
                "within the budget nothing goes over"
            );
        }
        step(&mut g.batch, 10, 6);
        let batch = g.take_due().expect("past the budget the batch goes over");
        assert_eq!(batch.messages.len(), 11);
        assert!(g.batch.is_empty() && g.take_due().is_none());
    }

    #[test]
    fn a_live_run_hands_over_every_drain_with_something_in_it() {
        let mut g = gatherer(Encode::Live, HELD_BYTES_BUDGET);
        assert!(g.take_due().is_none());
        step(&mut g.batch, 0, 6);
        assert_eq!(g.take_due().map(|b| b.messages.len()), Some(1));
        assert!(g.take_due().is_none());
    }

    #[test]
    fn a_writer_encodes_a_batch_in_order_and_stops_at_its_finish() {
        let dir = Scratch::new("batch");
        let (mut w, n) = writer(dir.path());
        let mut batch = Batch::default();
        for tick in 0..100 {
            step(&mut batch, tick, n);
        }
        batch.push(Message::Finish {
            tick: 100,
            report_json: None,
            failure: None,
        });
        let finish = w.encode_batch(batch).expect("the finish is passed on");
        assert_eq!(finish.tick, 100);
        assert_eq!((w.recorder.steps, w.recorder.missing), (100, 0));
        assert!(w.failed.is_none());
    }

    /// Each compression's chunks say so, and the file reads back whole with its every step.
    #[test]
    fn every_compression_is_written_as_asked_and_read_back_whole() {
        use scenario::RecordCompression;
        let dir = Scratch::new("compression");
        for (how, name) in [
            (RecordCompression::Zstd, "zstd"),
            (RecordCompression::Lz4, "lz4"),
            (RecordCompression::None, ""),
        ] {
            let mut s = scenario::Scenario::default();
            s.run.record_compression = how;
            let setup = s.build().unwrap();
            let n = setup.scenario.formation.n;
            let path = dir.path().join(format!("{}.mcap", how.name()));
            let recorder = McapRecorder::create(&path, &setup, 10).unwrap();
            let mut w = Writer {
                recorder,
                entries: Vec::new(),
                failed: None,
            };
            let mut batch = Batch::default();
            for tick in 0..2000 {
                step(&mut batch, tick, n);
            }
            assert!(w.encode_batch(batch).is_none());
            assert!(w.failed.is_none());
            w.recorder.finish(2000, None, None).unwrap();
            let bytes = std::fs::read(&path).unwrap();
            let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
            assert!(!summary.chunk_indexes.is_empty());
            for chunk in &summary.chunk_indexes {
                assert_eq!(chunk.compression, name, "{how:?}");
            }
            let read = crate::replay::read::Recording::read(&path).unwrap();
            assert_eq!((read.steps.len(), &read.damage), (2000, &None), "{how:?}");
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
