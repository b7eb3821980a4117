//! The one type the supervisor hands the recording of its own: a process lost, and what the
//! supervisor did about it. The report lists them (`faults.events[]`, its JSON keys), the
//! trajectory log writes one `fault` line each, and the recording logs them on
//! `/supervisor/events`.

use serde::Serialize;

/// One process lost, and what the supervisor did about it.
#[derive(Debug, Clone, Serialize)]
pub struct FaultEvent {
    /// Seconds since the supervisor started the run.
    pub time_s: f64,
    /// The newest tick the supervisor had seen.
    pub tick: u64,
    /// 1-based agent, `null` for the plant.
    pub agent: Option<usize>,
    /// `killed` (--kill), `chaos` (--chaos-kill-every), `hung` (alive but silent for
    /// agent_timeout_ms; SIGKILLed), `never-connected` (no hello within startup_timeout_ms;
    /// SIGKILLed), `exited` (died on its own), `plant-killed` (--kill-plant), `plant-died`.
    pub cause: &'static str,
    /// The fault was injected (--kill, --hang, --chaos-kill-every, --kill-plant).
    pub injected: bool,
    pub pid: u32,
    /// How the process ended, e.g. `signal: 9 (SIGKILL)`.
    pub exit: String,
    /// A new process was started for it (or a spare took its place).
    pub restarted: bool,
    pub new_pid: Option<u32>,
    /// The new process was a spare (`--spares`): started and connected before, given the
    /// agent's id, a new incarnation and token when the agent died.
    pub spare: bool,
    /// The tick of the new agent's first accepted command, or the new plant's first tick (the
    /// tick it resumed at).
    pub recovered_tick: Option<u64>,
    /// Fault (the kill, or the exit seen) -> the new agent's first accepted command, or the
    /// new plant's first state published; milliseconds. `null` when it never recovered.
    pub recovery_ms: Option<f64>,
    #[serde(skip)]
    pub fault_ns: u64,
}
