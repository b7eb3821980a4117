//! Is an agent alive? One agent's liveness as a state machine, fed with what the plant's
//! telemetry says of it; it reads no clock and signals nothing. Times are nanoseconds of
//! [`wire::clock`], the monotonic clock every process of the run shares; the silence of an
//! agent is measured on the plant's clock (the time the plant sent its record), so that a
//! supervisor that is slow to read the records never mistakes a live agent for a hung one.
//!
//! ```text
//!            started                   registered by the plant
//!   Dead ───────────► Starting ──────────────────────────────► Connected
//!    ▲                   │ no registration startup_timeout        │ no command used
//!    │ killed / exited   │ after its start                        │ agent_timeout
//!    └──────────────── Silent(NeverConnected)  Silent(Hung) ◄─────┘
//! ```
//!
//! The supervisor kills an agent found silent, and tells the machine when the process is
//! killed or has exited ([`Liveness::ended`]); a new process starts it over.

use wire::{AgentTelemetry, TelemetryHeader};

/// The scenario's `startup_timeout_ms` and `agent_timeout_ms`, in ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timeouts {
    /// How long after its start an agent may take to be registered by the plant.
    pub startup_ns: u64,
    /// How long a connected agent may go without the plant using a command of it.
    pub hang_ns: u64,
}

impl Timeouts {
    pub fn from_ms(startup_ms: u64, hang_ms: u64) -> Self {
        Self {
            startup_ns: startup_ms.saturating_mul(1_000_000),
            hang_ns: hang_ms.saturating_mul(1_000_000),
        }
    }
}

/// What one telemetry record of the current plant says of one agent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sighting {
    /// When the plant sent the record, on its clock.
    pub sent_ns: u64,
    /// The plant has registered the agent's current incarnation.
    pub registered: bool,
    /// The plant used the agent's command in this tick.
    pub used: bool,
    /// The record is a tick's, not the one a plant sends before its first tick.
    pub tick: bool,
}

impl Sighting {
    /// What the record `header` with the agent's entry `agent` says of the agent's
    /// incarnation `incarnation`.
    pub fn of(header: &TelemetryHeader, agent: &AgentTelemetry, incarnation: u32) -> Self {
        let registered = agent.incarnation == incarnation;
        let tick = !header.is_startup();
        Self {
            sent_ns: header.sent_ns,
            registered,
            used: tick && registered && agent.status == AgentTelemetry::USED,
            tick,
        }
    }
}

/// Why an agent is given up on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Silence {
    /// Not registered by the plant `startup_timeout` after its start.
    NeverConnected,
    /// Connected, but no command of it used for `agent_timeout`.
    Hung,
}

impl Silence {
    /// The fault's cause as the report names it.
    pub fn cause(self) -> &'static str {
        match self {
            Silence::NeverConnected => "never-connected",
            Silence::Hung => "hung",
        }
    }
}

/// Where an agent's process is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// No process to watch: none started yet, or it was killed or has exited.
    Dead,
    /// Started at `started_ns`, not yet registered by the plant.
    Starting { started_ns: u64, progress_ns: u64 },
    /// Registered. `progress_ns`: when the plant last used its command, or it was
    /// registered, or a plant started (silence while no plant ran is not the agent's fault).
    Connected { progress_ns: u64 },
    /// Given up on; waits for its end.
    Silent(Silence),
}

/// What a sighting tells the supervisor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Nothing to do.
    Nothing,
    /// The plant used the agent's command: it works.
    Working,
    /// Give the agent up: kill it.
    Silent(Silence),
}

/// One agent's liveness.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Liveness {
    state: State,
}

impl Default for Liveness {
    fn default() -> Self {
        Self::new()
    }
}

impl Liveness {
    pub fn new() -> Self {
        Self { state: State::Dead }
    }

    #[cfg(test)]
    pub fn state(&self) -> State {
        self.state
    }

    /// A process of the agent was started at `now_ns`.
    pub fn started(&mut self, now_ns: u64) {
        self.state = State::Starting {
            started_ns: now_ns,
            progress_ns: now_ns,
        };
    }

    /// A plant was started at `now_ns`: the agent's silence counts from then at the earliest.
    pub fn plant_started(&mut self, now_ns: u64) {
        match &mut self.state {
            State::Starting { progress_ns, .. } | State::Connected { progress_ns } => {
                *progress_ns = (*progress_ns).max(now_ns);
            }
            State::Dead | State::Silent(_) => {}
        }
    }

    /// The agent's process was killed or has exited.
    pub fn ended(&mut self) {
        self.state = State::Dead;
    }

    /// Takes what a record of the current plant says of the agent.
    pub fn observe(&mut self, timeouts: &Timeouts, seen: &Sighting) -> Verdict {
        if let State::Starting {
            started_ns,
            progress_ns,
        } = self.state
        {
            if seen.registered {
                self.state = State::Connected {
                    progress_ns: progress_ns.max(seen.sent_ns),
                };
            } else if seen.sent_ns > started_ns.saturating_add(timeouts.startup_ns) {
                return self.give_up(Silence::NeverConnected);
            } else {
                return Verdict::Nothing;
            }
        }
        let State::Connected { progress_ns } = &mut self.state else {
            return Verdict::Nothing;
        };
        if seen.used {
            *progress_ns = seen.sent_ns;
            Verdict::Working
        } else if seen.tick && seen.sent_ns > progress_ns.saturating_add(timeouts.hang_ns) {
            self.give_up(Silence::Hung)
        } else {
            Verdict::Nothing
        }
    }

    fn give_up(&mut self, why: Silence) -> Verdict {
        self.state = State::Silent(why);
        Verdict::Silent(why)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const TIMEOUTS: Timeouts = Timeouts {
        startup_ns: 100 * MS,
        hang_ns: 20 * MS,
    };

    /// A tick record sent at `ms` milliseconds.
    fn tick(ms: u64, registered: bool, used: bool) -> Sighting {
        Sighting {
            sent_ns: ms * MS,
            registered,
            used,
            tick: true,
        }
    }

    fn started_at(ms: u64) -> Liveness {
        let mut l = Liveness::new();
        l.started(ms * MS);
        l
    }

    #[test]
    fn a_dead_agent_is_not_watched() {
        let mut l = Liveness::new();
        assert_eq!(l.state(), State::Dead);
        for seen in [tick(0, true, true), tick(10_000, false, false)] {
            assert_eq!(l.observe(&TIMEOUTS, &seen), Verdict::Nothing);
        }
        l.plant_started(5 * MS);
        assert_eq!(l.state(), State::Dead);
    }

    #[test]
    fn an_agent_connects_when_the_plant_registers_it() {
        let mut l = started_at(1_000);
        assert_eq!(
            l.observe(&TIMEOUTS, &tick(1_050, false, false)),
            Verdict::Nothing
        );
        assert!(matches!(l.state(), State::Starting { .. }));
        assert_eq!(
            l.observe(&TIMEOUTS, &tick(1_060, true, false)),
            Verdict::Nothing
        );
        assert_eq!(
            l.state(),
            State::Connected {
                progress_ns: 1_060 * MS
            }
        );
        assert_eq!(
            l.observe(&TIMEOUTS, &tick(1_070, true, true)),
            Verdict::Working
        );
    }

    #[test]
    fn an_agent_not_registered_within_the_startup_timeout_never_connected() {
        let mut l = started_at(1_000);
        assert_eq!(
            l.observe(&TIMEOUTS, &tick(1_100, false, false)),
            Verdict::Nothing
        );
        let v = l.observe(&TIMEOUTS, &tick(1_101, false, false));
        assert_eq!(v, Verdict::Silent(Silence::NeverConnected));
        assert_eq!(Silence::NeverConnected.cause(), "never-connected");
        // Given up on: nothing more until it ends and a new process starts.
        assert_eq!(
            l.observe(&TIMEOUTS, &tick(5_000, true, true)),
            Verdict::Nothing
        );
        l.ended();
        assert_eq!(l.state(), State::Dead);
        l.started(6_000 * MS);
        assert_eq!(
            l.observe(&TIMEOUTS, &tick(6_001, true, true)),
            Verdict::Working
        );
    }

    /// A plant that starts late does not extend the startup timeout: the agent's start does.
    #[test]
    fn the_startup_timeout_counts_from_the_agent_s_start() {
        let mut l = started_at(1_000);
        l.plant_started(1_090 * MS);
        let v = l.observe(&TIMEOUTS, &tick(1_101, false, false));
        assert_eq!(v, Verdict::Silent(Silence::NeverConnected));
    }

    #[test]
    fn a_connected_agent_whose_commands_stop_is_hung_after_the_agent_timeout() {
        let mut l = started_at(0);
        assert_eq!(l.observe(&TIMEOUTS, &tick(5, true, true)), Verdict::Working);
        // Its commands stop coming in (held, or registered by nobody: a new plant).
        assert_eq!(
            l.observe(&TIMEOUTS, &tick(25, true, false)),
            Verdict::Nothing
        );
        assert_eq!(
            l.observe(&TIMEOUTS, &tick(25, false, false)),
            Verdict::Nothing
        );
        let v = l.observe(&TIMEOUTS, &tick(26, false, false));
        assert_eq!(v, Verdict::Silent(Silence::Hung));
        assert_eq!(Silence::Hung.cause(), "hung");
        assert_eq!(l.state(), State::Silent(Silence::Hung));
        assert_eq!(
            l.observe(&TIMEOUTS, &tick(100, true, false)),
            Verdict::Nothing
        );
    }

    #[test]
    fn every_used_command_restarts_the_hang_timeout() {
        let mut l = started_at(0);
        for ms in (1..200).step_by(15) {
            assert_eq!(
                l.observe(&TIMEOUTS, &tick(ms, true, true)),
                Verdict::Working
            );
        }
    }

    /// Silence is measured on the plant's clock: records read late, all at once, with sent
    /// times close together are not silence.
    #[test]
    fn silence_is_measured_by_the_plant_s_send_times() {
        let mut l = started_at(0);
        l.observe(&TIMEOUTS, &tick(1, true, true));
        for ms in [2, 10, 21] {
            assert_eq!(
                l.observe(&TIMEOUTS, &tick(ms, true, false)),
                Verdict::Nothing
            );
        }
    }

    /// The plant's startup record registers an agent but is no tick: it never makes one hung.
    #[test]
    fn a_startup_record_connects_but_never_hangs() {
        let mut l = started_at(0);
        let startup = |ms| Sighting {
            sent_ns: ms * MS,
            registered: true,
            used: false,
            tick: false,
        };
        assert_eq!(l.observe(&TIMEOUTS, &startup(1)), Verdict::Nothing);
        assert!(matches!(l.state(), State::Connected { .. }));
        assert_eq!(l.observe(&TIMEOUTS, &startup(10_000)), Verdict::Nothing);
        assert_eq!(
            l.observe(&TIMEOUTS, &tick(10_000, true, false)),
            Verdict::Silent(Silence::Hung)
        );
    }

    /// A new plant (after a crash) must not find the agents hung for the time no plant ran.
    #[test]
    fn a_plant_start_restarts_the_hang_timeout() {
        let mut l = started_at(0);
        l.observe(&TIMEOUTS, &tick(1, true, true));
        l.plant_started(500 * MS);
        assert_eq!(
            l.observe(&TIMEOUTS, &tick(510, false, false)),
            Verdict::Nothing
        );
        assert_eq!(
            l.observe(&TIMEOUTS, &tick(515, true, true)),
            Verdict::Working
        );
        // Registering never moves progress back: a record sent before the plant start.
        let mut l = started_at(0);
        l.plant_started(500 * MS);
        l.observe(&TIMEOUTS, &tick(400, true, false));
        assert_eq!(
            l.state(),
            State::Connected {
                progress_ns: 500 * MS
            }
        );
    }

    #[test]
    fn sightings_read_the_plant_s_record() {
        let mut header = TelemetryHeader {
            sent_ns: 7,
            ..TelemetryHeader::default()
        };
        let agent = |incarnation, status| AgentTelemetry {
            incarnation,
            status,
            ..AgentTelemetry::default()
        };
        let used = Sighting::of(&header, &agent(2, AgentTelemetry::USED), 2);
        assert_eq!(
            used,
            Sighting {
                sent_ns: 7,
                registered: true,
                used: true,
                tick: true
            }
        );
        // The command of an older incarnation is not this one's.
        let old = Sighting::of(&header, &agent(1, AgentTelemetry::USED), 2);
        assert!(!old.registered && !old.used);
        let unknown = Sighting::of(&header, &agent(AgentTelemetry::NONE, 0), 0);
        assert!(!unknown.registered);
        let held = Sighting::of(&header, &agent(2, AgentTelemetry::HELD_MISSING), 2);
        assert!(held.registered && !held.used);
        header.flags = TelemetryHeader::STARTUP;
        let startup = Sighting::of(&header, &agent(2, AgentTelemetry::USED), 2);
        assert!(startup.registered && !startup.used && !startup.tick);
    }
}
