//! The scenario options every subcommand shares: a file, then one flag per field on top of it.

use std::path::PathBuf;

use clap::Args;
use formation::{
    Law, ManeuverAnchor, Mode, Orientation, RestartPolicy, Scenario, ScenarioError, Setup,
};

/// `--scenario FILE` and one `--FIELD VALUE` flag per scenario field; flags override the file.
#[derive(Debug, Clone, Default, Args)]
pub struct ScenarioArgs {
    /// Scenario TOML file (every field optional; defaults: the paper's C6v example).
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Number of agents (3..=1024).
    #[arg(long, help_heading = "Formation")]
    pub n: Option<usize>,
    /// Control law.
    #[arg(long, value_enum, help_heading = "Formation")]
    pub law: Option<LawArg>,
    /// Leader agent, 1-based (augmented and maneuver laws).
    #[arg(long, help_heading = "Formation")]
    pub leader: Option<usize>,
    /// Cycle edge left out of the interaction tree, as `A,B` (1-based; default `n,1`).
    #[arg(long, value_name = "A,B", value_parser = parse_edge, help_heading = "Formation")]
    pub removed_edge: Option<[usize; 2]>,
    /// Angle of vertex 1 of the reference polygon, radians.
    #[arg(long, allow_negative_numbers = true, help_heading = "Formation")]
    pub phi0: Option<f64>,
    /// Numbering direction of the agents around the polygon.
    #[arg(long, value_enum, help_heading = "Formation")]
    pub orientation: Option<OrientationArg>,
    /// Time step, seconds.
    #[arg(long, help_heading = "Formation")]
    pub dt: Option<f64>,
    /// Number of ticks.
    #[arg(long, help_heading = "Formation")]
    pub steps: Option<u64>,
    /// Accept a dt at or above the forward-Euler stability limit.
    #[arg(long, help_heading = "Formation")]
    pub allow_unstable: bool,
    /// Seed of the random initial positions (used when the scenario gives no `initial`).
    #[arg(long, help_heading = "Formation")]
    pub seed: Option<u64>,
    /// Random initial positions are uniform in [-spread, spread]^2.
    #[arg(long, help_heading = "Formation")]
    pub spread: Option<f64>,
    /// Maneuver law: how the leader's anchor turns with the formation.
    #[arg(long, value_enum, help_heading = "Formation")]
    pub maneuver_anchor: Option<ManeuverAnchorArg>,

    /// lockstep (wait for every agent each tick) or realtime (fixed rate).
    #[arg(long, value_enum, help_heading = "Runtime")]
    pub mode: Option<ModeArg>,
    /// Realtime tick rate, Hz.
    #[arg(long, help_heading = "Runtime")]
    pub rate_hz: Option<f64>,
    /// Lockstep: how long the plant waits for an agent's command before holding it still.
    #[arg(long, help_heading = "Runtime")]
    pub agent_timeout_ms: Option<u64>,
    /// Realtime: commands older than this count as zero.
    #[arg(long, help_heading = "Runtime")]
    pub max_command_age_ms: Option<f64>,
    /// Commands faster than this are rejected.
    #[arg(long, help_heading = "Runtime")]
    pub max_speed: Option<f64>,

    /// Which dead agents are restarted.
    #[arg(long, value_enum, help_heading = "Supervision")]
    pub restart: Option<RestartArg>,
    /// Restarts allowed per agent.
    #[arg(long, help_heading = "Supervision")]
    pub max_restarts: Option<u32>,
    /// First restart delay (doubles per restart of the same agent).
    #[arg(long, help_heading = "Supervision")]
    pub restart_backoff_ms: Option<u64>,
    /// Cap of the restart delay.
    #[arg(long, help_heading = "Supervision")]
    pub restart_backoff_max_ms: Option<u64>,
    /// An agent not connected this long after its start is replaced.
    #[arg(long, help_heading = "Supervision")]
    pub startup_timeout_ms: Option<u64>,

    /// SIGKILL agent AGENT (1-based) at tick TICK; repeatable.
    #[arg(long, value_name = "AGENT@TICK", help_heading = "Fault injection")]
    pub kill: Vec<String>,
    /// SIGSTOP agent AGENT at tick TICK; repeatable.
    #[arg(long, value_name = "AGENT@TICK", help_heading = "Fault injection")]
    pub hang: Vec<String>,
    /// SIGKILL a random agent every MS milliseconds.
    #[arg(long, value_name = "MS", help_heading = "Fault injection")]
    pub chaos_kill_every: Option<u64>,
    /// Seed of the chaos victim choice.
    #[arg(long, value_name = "S", help_heading = "Fault injection")]
    pub chaos_seed: Option<u64>,
    /// SIGKILL the plant at tick TICK.
    #[arg(long, value_name = "TICK", help_heading = "Fault injection")]
    pub kill_plant: Option<u64>,
}

/// Parses `A,B` (two 1-based agents) for `--removed-edge`.
fn parse_edge(text: &str) -> Result<[usize; 2], String> {
    let parse = |v: &str| {
        v.trim()
            .parse::<usize>()
            .map_err(|_| format!("`{v}` is not an agent number"))
    };
    match text.split_once(',') {
        Some((a, b)) => Ok([parse(a)?, parse(b)?]),
        None => Err(format!("`{text}` is not A,B (two agents, e.g. 6,1)")),
    }
}

macro_rules! value_enum_of {
    ($arg:ident => $target:ty { $($variant:ident),+ $(,)? }) => {
        #[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
        pub enum $arg { $($variant),+ }
        impl From<$arg> for $target {
            fn from(a: $arg) -> Self {
                match a { $($arg::$variant => <$target>::$variant),+ }
            }
        }
    };
}

value_enum_of!(LawArg => Law { Rotational, FreeReflection, Augmented, Maneuver });
value_enum_of!(OrientationArg => Orientation { Ccw, Cw });
value_enum_of!(ModeArg => Mode { Lockstep, Realtime });
value_enum_of!(RestartArg => RestartPolicy { Always, OnFailure, Never });
value_enum_of!(ManeuverAnchorArg => ManeuverAnchor { Rotated, Fixed, None });

impl ScenarioArgs {
    /// The scenario file (or the defaults) with every given flag applied on top.
    pub fn scenario(&self) -> Result<Scenario, ScenarioError> {
        let mut s = match &self.scenario {
            Some(path) => Scenario::from_file(path)?,
            None => Scenario::default(),
        };
        macro_rules! set {
            ($($field:ident),+) => { $( if let Some(v) = self.$field.clone() { s.$field = v.into(); } )+ };
        }
        set!(
            n,
            leader,
            phi0,
            dt,
            steps,
            seed,
            spread,
            rate_hz,
            agent_timeout_ms
        );
        set!(
            max_command_age_ms,
            max_speed,
            max_restarts,
            restart_backoff_ms
        );
        set!(restart_backoff_max_ms, startup_timeout_ms, chaos_seed);
        set!(law, orientation, mode, restart, maneuver_anchor);
        if self.removed_edge.is_some() {
            s.removed_edge = self.removed_edge;
        }
        if self.allow_unstable {
            s.allow_unstable = true;
        }
        if self.chaos_kill_every.is_some() {
            s.chaos_kill_every_ms = self.chaos_kill_every;
        }
        if self.kill_plant.is_some() {
            s.kill_plant = self.kill_plant;
        }
        s.kill.extend(self.kill.iter().cloned());
        s.hang.extend(self.hang.iter().cloned());
        Ok(s)
    }

    /// Loads, overrides and validates.
    pub fn setup(&self) -> Result<Setup, ScenarioError> {
        self.scenario()?.build()
    }
}
