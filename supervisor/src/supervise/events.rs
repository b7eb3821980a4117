//! The fault log of a run: every process lost, what was done about it and how long the
//! recovery took, and the counters of the report's `faults`.

use crate::report::FaultEvent;

/// Why the supervisor lost a process, kept from the moment it happened until the process is
/// reaped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fault {
    /// The report's cause (`killed`, `chaos`, `hung`, `exited`, ...).
    pub cause: &'static str,
    /// The scenario injected it.
    pub injected: bool,
    /// When it happened ([`wire::clock`] ns): recovery times count from here.
    pub at_ns: u64,
    /// The newest tick seen then.
    pub at_tick: u64,
}

/// One entry of the log, to be completed as the recovery goes on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EventId(usize);

/// Every fault of a run and its counters.
#[derive(Debug, Clone, Default)]
pub struct FaultLog {
    events: Vec<FaultEvent>,
    /// Processes the supervisor SIGKILLed.
    pub killed: u64,
    /// Processes started again.
    pub restarted: u64,
    /// Agents SIGSTOPped by `hang`.
    pub hung_injected: u64,
    /// Chaos draws that found their agent down.
    pub chaos_skipped: u64,
}

impl FaultLog {
    pub fn events(&self) -> &[FaultEvent] {
        &self.events
    }

    /// Logs a process lost: agent `agent` (0-based; `None` for the plant), reaped with `exit`,
    /// `time_s` seconds into the run; `restarted` if a new process is to replace it.
    pub fn lost(
        &mut self,
        time_s: f64,
        agent: Option<usize>,
        fault: Fault,
        pid: u32,
        exit: String,
        restarted: bool,
    ) -> EventId {
        self.events.push(FaultEvent {
            time_s,
            tick: fault.at_tick,
            agent: agent.map(|i| i + 1),
            cause: fault.cause,
            injected: fault.injected,
            pid,
            exit,
            restarted,
            new_pid: None,
            spare: false,
            recovered_tick: None,
            recovery_ms: None,
            fault_ns: fault.at_ns,
        });
        EventId(self.events.len() - 1)
    }

    /// The replacement of the event's process was started as `pid`.
    pub fn replaced(&mut self, id: EventId, pid: u32) {
        if let Some(e) = self.events.get_mut(id.0) {
            e.new_pid = Some(pid);
        }
    }

    /// The event's process was reaped: it ended with `exit` (for a process logged when it was
    /// killed, before it was reaped).
    pub fn exited(&mut self, id: EventId, exit: String) {
        if let Some(e) = self.events.get_mut(id.0) {
            e.exit = exit;
        }
    }

    /// The event's agent was handed to the spare `pid`.
    pub fn replaced_by_spare(&mut self, id: EventId, pid: u32) {
        if let Some(e) = self.events.get_mut(id.0) {
            e.new_pid = Some(pid);
            e.spare = true;
        }
    }

    /// The replacement did its first work at tick `tick`, at `at_ns` ([`wire::clock`]).
    pub fn recovered(&mut self, id: EventId, tick: u64, at_ns: u64) {
        if let Some(e) = self.events.get_mut(id.0) {
            e.recovered_tick = Some(tick);
            e.recovery_ms = Some(at_ns.saturating_sub(e.fault_ns) as f64 / 1e6);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn an_event_is_completed_by_its_replacement_and_recovery() {
        let mut log = FaultLog::default();
        let fault = Fault {
            cause: "killed",
            injected: true,
            at_ns: 1_000 * MS,
            at_tick: 40,
        };
        let e = log.lost(0.5, Some(2), fault, 100, "signal: 9 (SIGKILL)".into(), true);
        let plant = log.lost(
            0.7,
            None,
            Fault {
                cause: "plant-died",
                injected: false,
                ..fault
            },
            99,
            "exit status: 1".into(),
            false,
        );
        log.replaced(e, 123);
        assert!(!log.events()[0].spare);
        log.exited(e, "signal: 9 (SIGKILL) (reaped)".into());
        assert_eq!(log.events()[0].exit, "signal: 9 (SIGKILL) (reaped)");
        log.recovered(e, 52, 1_012 * MS + MS / 2);
        let [agent, plant_event] = log.events() else {
            panic!("two events: {:?}", log.events());
        };
        assert_eq!(agent.agent, Some(3), "1-based in the report");
        assert_eq!(
            (agent.tick, agent.cause, agent.injected),
            (40, "killed", true)
        );
        assert_eq!((agent.pid, agent.new_pid), (100, Some(123)));
        assert_eq!(agent.recovered_tick, Some(52));
        assert_eq!(agent.recovery_ms, Some(12.5));
        assert_eq!(plant_event.agent, None);
        assert_eq!(plant_event.recovery_ms, None);
        assert!(!plant_event.restarted);
        assert_eq!(plant, EventId(1));
        log.replaced_by_spare(plant, 77);
        assert!(log.events()[1].spare && log.events()[1].new_pid == Some(77));
        // A clock that went back (another process's stamp) gives 0, not a wrapped number.
        log.recovered(plant, 60, 0);
        assert_eq!(log.events()[1].recovery_ms, Some(0.0));
    }
}
