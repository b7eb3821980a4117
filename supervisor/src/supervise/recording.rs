//! What a run writes besides its report: the trajectory log (`--log FILE.jsonl`) and the
//! recording (`--record FILE.mcap`, or `--log FILE.mcap`), fed from the plant's trajectory and
//! step records as the supervision loop drains them.

use std::sync::Arc;

use anyhow::Result;
use wire::services::{RECORD, RecordSubscriber, STEP, StepSubscriber};
use wire::step_log::StepLogReader;
use wire::{Namespace, ReceiveError, TelemetryHeader};

use crate::report::{FaultEvent, Report};
use recording::record::{LiveReport, LiveServer, RecorderThread};
use recording::run_log::Recorder;

/// The run's log and recording, either or both.
#[derive(Default)]
pub struct Recording {
    pub log: Option<Recorder>,
    pub mcap: Option<RecorderThread>,
    /// The live view (`--live`), fed by `mcap`'s writer.
    pub live: Option<LiveServer>,
    /// Every how many ticks the plant sends a trajectory record.
    pub every: Option<u64>,
    /// Notes of the supervisor's own, written at the next drain: `(tick, at_ns, message)`.
    notes: Vec<(u64, u64, String)>,
    step_logs: StepLogs,
}

/// The plants' step logs the recording reads its steps from: found as each plant makes its
/// own, and at every drain only the count of what was committed since is passed on (the
/// writer reads the steps when it encodes them).
#[derive(Default)]
struct StepLogs {
    /// Where and of how many agents; `None` until the run's namespace is known.
    of: Option<(Namespace, usize)>,
    /// The logs found, with the slots passed on so far.
    open: Vec<(Arc<StepLogReader>, u64)>,
    /// The next plant epoch whose log is looked for.
    next_epoch: u32,
}

impl StepLogs {
    /// Looks for the logs of the plants up to epoch `epoch` (the current one): an older
    /// plant's that is not there now never will be (it died before making it, or it sent its
    /// steps as samples).
    fn find(&mut self, epoch: u32) {
        let Some((namespace, n)) = &self.of else {
            return;
        };
        while self.next_epoch <= epoch {
            match StepLogReader::open(namespace, self.next_epoch, *n) {
                Ok(Some(log)) => self.open.push((Arc::new(log), 0)),
                Ok(None) if self.next_epoch == epoch => return,
                Ok(None) => {}
                Err(e) => eprintln!("warning: the recording: {e}"),
            }
            self.next_epoch += 1;
        }
    }

    /// Removes the logs' files (once the writer has read them).
    fn remove(&mut self) {
        for (log, _) in self.open.drain(..) {
            std::fs::remove_file(log.path()).ok();
        }
    }
}

impl Recording {
    /// The log and the recording of a run whose plant sends a record every `every` ticks.
    pub fn new(
        log: Option<Recorder>,
        mcap: Option<RecorderThread>,
        live: Option<LiveServer>,
        every: u64,
    ) -> Self {
        let every = (log.is_some() || mcap.is_some()).then_some(every);
        Self {
            log,
            mcap,
            live,
            every,
            notes: Vec::new(),
            step_logs: StepLogs::default(),
        }
    }

    /// The run's namespace and size: where the plants' step logs are.
    pub fn read_step_logs_of(&mut self, namespace: &Namespace, n: usize) {
        if self.mcap.is_some() {
            self.step_logs.of = Some((namespace.clone(), n));
        }
    }

    /// Whether the plant sends trajectory records.
    pub fn records(&self) -> bool {
        self.log.is_some() || self.mcap.is_some()
    }

    /// Whether the plant sends every tick's step (a recording).
    pub fn steps(&self) -> bool {
        self.mcap.is_some()
    }

    /// A telemetry record of the current plant.
    pub fn telemetry(&mut self, header: &TelemetryHeader) -> Result<()> {
        if let Some(m) = &mut self.mcap {
            m.telemetry(header);
        }
        Ok(())
    }

    /// Writes what is queued: the steps first, so that a logged tick's scene finds its step.
    /// `epoch`: the current plant's.
    pub fn drain(
        &mut self,
        steps: Option<&StepSubscriber>,
        records: Option<&RecordSubscriber>,
        events: &[FaultEvent],
        epoch: u32,
    ) -> Result<()> {
        if let Some(m) = &mut self.mcap {
            self.step_logs.find(epoch);
            for (log, passed) in &mut self.step_logs.open {
                let committed = log.committed();
                if committed > *passed {
                    m.step_log(log, *passed..committed);
                    *passed = committed;
                }
            }
        }
        if let (Some(m), Some(sub)) = (&mut self.mcap, steps) {
            while let Some(sample) = sub.receive().map_err(|e| ReceiveError::new(STEP, e))? {
                m.step(sample.user_header(), sample.payload());
            }
        }
        if let Some(sub) = records {
            while let Some(sample) = sub.receive().map_err(|e| ReceiveError::new(RECORD, e))? {
                let (h, values) = (sample.user_header(), sample.payload());
                if let Some(log) = &mut self.log {
                    log.take(h, values)?;
                }
                if let Some(m) = &mut self.mcap {
                    m.record(h, values);
                }
            }
        }
        if let Some(m) = &mut self.mcap {
            m.events(events);
            for (tick, at_ns, message) in self.notes.drain(..) {
                m.note(tick, at_ns, message);
            }
            m.flush();
        }
        Ok(())
    }

    /// A new plant resumes at tick `k`.
    pub fn rewind(&mut self, k: u64) -> Result<()> {
        if let Some(log) = &mut self.log {
            log.rewind(k)?;
        }
        Ok(())
    }

    /// A note for the recording's event log (a hang injected, a stop asked), written at the
    /// next drain.
    pub fn note(&mut self, tick: u64, at_ns: u64, message: impl FnOnce() -> String) {
        if self.mcap.is_some() {
            self.notes.push((tick, at_ns, message()));
        }
    }

    /// The live view's counts, once everything gathered so far has gone to its server.
    pub fn live_report(&mut self) -> Option<LiveReport> {
        let live = self.live.as_ref()?;
        if let Some(m) = &mut self.mcap {
            m.sync();
        }
        live.drain(std::time::Duration::from_secs(2));
        Some(live.report())
    }

    /// Finishes the log and the recording, whether the run made a report or failed.
    /// `events`: the run's fault log, whole (recoveries seen since the last drain included).
    pub fn finish(
        mut self,
        tick: u64,
        report: Option<&Report>,
        events: &[FaultEvent],
        failure: Option<&str>,
    ) -> Result<()> {
        // No plant starts any more: the logs still looked for are those up to the next epoch.
        let epoch = self.step_logs.next_epoch;
        let mut first_error = self.drain(None, None, events, epoch).err();
        if let Some(log) = self.log {
            if log.lost > 0 {
                eprintln!(
                    "warning: the trajectory log has gaps: {} records never reached the \
                     supervisor",
                    log.lost
                );
            }
            let agents = report.map_or(&[][..], |r| &r.agents);
            if let Err(e) = log.finish(events, agents.iter().map(|a| &a.held[..])) {
                first_error.get_or_insert(e.into());
            }
        }
        if let Some(m) = self.mcap {
            let report_json = report.and_then(|r| serde_json::to_vec(r).ok());
            let finished = m.finish(tick, report_json, failure.map(str::to_string));
            self.step_logs.remove();
            match finished {
                Ok(written) if written.missing > 0 => eprintln!(
                    "warning: the recording has gaps: {} steps never reached the supervisor \
                     (they are marked on /supervisor/events; replay stops at the first)",
                    written.missing
                ),
                Ok(_) => {}
                Err(e) => {
                    first_error.get_or_insert(e.into());
                }
            }
        }
        if let Some(live) = self.live.take()
            && live.subscribed()
        {
            // The clients' queues get a moment to go out before the server closes them.
            live.drain(std::time::Duration::from_secs(1));
            std::thread::sleep(std::time::Duration::from_millis(300));
        }
        first_error.map_or(Ok(()), Err)
    }
}
