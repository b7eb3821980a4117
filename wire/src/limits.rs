//! Service limits sized from the number of agents.

use crate::payload::{AgentTelemetry, RecordHeader, StepEntry, StepHeader, TelemetryHeader};

/// Service limits of a run of `n` agents.
///
/// iceoryx2's defaults (2 publishers, 8 subscribers, 20 nodes) do not fit a swarm, a port of a
/// killed process keeps its slot until its resources are cleaned, and opening a service with a
/// larger requirement than its creator set fails. Hence everything is sized from `n` with
/// headroom for restarted agents, a restarted plant and a few observers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    pub n: usize,
    /// Agent processes that may hold ports at once (live plus dead-but-not-cleaned).
    pub agent_slots: usize,
    /// Plant processes that may hold ports at once.
    pub plant_slots: usize,
    /// Other readers (supervisor, benchmark, tools).
    pub observer_slots: usize,
    /// Nodes that may open one service.
    pub max_nodes: usize,
    /// Samples a state reader may hold queued (it reads the latest only).
    pub state_buffer: usize,
    /// Telemetry records queued at a reader (it drains every few milliseconds). The supervisor
    /// derives which ticks each agent was held still from every record, so this is sized for
    /// tens of milliseconds of a fast lockstep run: about 2 MiB per reader, 512..=8192 records.
    pub telemetry_buffer: usize,
    /// Trajectory records queued at a reader (it drains every few milliseconds): about 2 MiB
    /// per reader, 256..=8192 records, so that a log of every tick of a fast lockstep run has
    /// no gaps when the supervisor is held up for tens of milliseconds.
    pub record_buffer: usize,
    /// Step records queued at a reader: about 4 MiB per reader, 256..=8192 records (a record
    /// of every tick: the recording has no gap unless the supervisor is held up for longer
    /// than the queue lasts, and then the gap is marked).
    pub step_buffer: usize,
}

impl Limits {
    /// Limits for `n` agents and no spares.
    pub fn for_n(n: usize) -> Self {
        Self::for_swarm(n, 0)
    }

    /// Limits for `n` agents and `spares` spare agent processes (each holds ports while it
    /// waits, and once it is an agent, its predecessor's may not be cleaned yet). Every process
    /// of a run must use the same limits: the scenario's `n` and `spares`.
    pub fn for_swarm(n: usize, spares: usize) -> Self {
        let agent_slots = n + n / 4 + 4 + 2 * spares;
        let plant_slots = 3;
        let observer_slots = 4;
        Self {
            n,
            agent_slots,
            plant_slots,
            observer_slots,
            max_nodes: agent_slots + plant_slots + observer_slots,
            state_buffer: 2,
            telemetry_buffer: Self::telemetry_buffer_for(n),
            record_buffer: Self::record_buffer_for(n),
            step_buffer: Self::step_buffer_for(n),
        }
    }
}

impl Limits {
    /// Bytes one reader's telemetry queue may take.
    const TELEMETRY_BYTES: usize = 2 << 20;

    fn telemetry_buffer_for(n: usize) -> usize {
        let record = size_of::<TelemetryHeader>() + 64 + n * size_of::<AgentTelemetry>();
        (Self::TELEMETRY_BYTES / record).clamp(512, 8192)
    }

    fn record_buffer_for(n: usize) -> usize {
        let record = size_of::<RecordHeader>() + 64 + 4 * n * size_of::<f64>();
        (Self::TELEMETRY_BYTES / record).clamp(256, 8192)
    }

    fn step_buffer_for(n: usize) -> usize {
        let record = size_of::<StepHeader>() + 64 + n * size_of::<StepEntry>();
        (2 * Self::TELEMETRY_BYTES / record).clamp(256, 8192)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_leave_headroom() {
        for n in [3, 6, 64, 256, 1024] {
            let l = Limits::for_n(n);
            assert!(l.agent_slots >= n + 4);
            assert!(l.max_nodes > l.agent_slots + l.plant_slots);
            assert!((512..=8192).contains(&l.telemetry_buffer));
        }
        assert!(Limits::for_n(6).telemetry_buffer > 4096);
        assert!(Limits::for_n(6).record_buffer > 4096);
        assert_eq!(Limits::for_n(1024).record_buffer, 256);
        assert_eq!(Limits::for_n(1024).telemetry_buffer, 512);
        assert_eq!(Limits::for_n(8).step_buffer, 8192);
        assert!(Limits::for_n(64).step_buffer > 1500);
        let with_spares = Limits::for_swarm(16, 2);
        assert_eq!(with_spares.agent_slots, Limits::for_n(16).agent_slots + 4);
        assert_eq!(with_spares.n, 16);
    }
}
