//! The scenario file: what to run, parsed from TOML and validated with errors that name the field.
//!
//! Every field is optional; the defaults are the paper's C6v example (augmented law, leader 1,
//! tree 1-2-...-6, `dt = 0.05`, 3000 steps) with reproducible random initial positions.
//! The runtime's fields (mode, timing, supervision, faults) live here too, so that one file
//! describes one run and unknown keys are refused in one place.

use std::path::Path;

use nalgebra::Vector2;
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::analysis::{Spectrum, spectrum};
use crate::geometry::{Orientation, Polygon};
use crate::law::{Formation, Law, ManeuverAnchor};
use crate::reference::Reference;
use crate::tree::InteractionTree;

/// Smallest and largest supported swarm.
pub const N_RANGE: std::ops::RangeInclusive<usize> = 3..=1024;

/// How the plant advances time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Tick `k + 1` starts when every live agent has answered tick `k` (or on timeout).
    #[default]
    Lockstep,
    /// Fixed-rate ticks; each agent's latest fresh command is used.
    Realtime,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Lockstep => "lockstep",
            Mode::Realtime => "realtime",
        }
    }
}

/// When the supervisor restarts an agent that died.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Restart whatever the exit.
    Always,
    /// Restart unless the agent exited with status 0.
    #[default]
    OnFailure,
    /// Never restart.
    Never,
}

/// A scenario as written in TOML. Use [`Scenario::build`] to validate it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scenario {
    /// Number of agents, 3..=1024.
    pub n: usize,
    pub law: Law,
    /// 1-based leader (anchored laws).
    pub leader: usize,
    /// The cycle edge left out of the interaction tree, 1-based; default `[n, 1]`.
    pub removed_edge: Option<[usize; 2]>,
    /// Angle of vertex 1 of the reference polygon, radians.
    pub phi0: f64,
    pub orientation: Orientation,
    /// Time step, seconds.
    pub dt: f64,
    /// Number of ticks.
    pub steps: u64,
    /// Accept `dt >= dt_max` (forward Euler diverges there).
    pub allow_unstable: bool,
    /// Initial positions, one `[x, y]` per agent; without it they are drawn from `seed` and `spread`.
    pub initial: Option<Vec<[f64; 2]>>,
    /// Seed of the reproducible random initial positions.
    pub seed: u64,
    /// Initial positions are uniform in `[-spread, spread]^2`.
    pub spread: f64,

    /// Maneuver law: how the leader's anchor turns with the formation.
    pub maneuver_anchor: ManeuverAnchor,
    /// Maneuver law: the reference trajectory.
    pub reference: Reference,

    /// `lockstep` or `realtime`.
    pub mode: Mode,
    /// Realtime tick rate, Hz.
    pub rate_hz: f64,
    /// Lockstep: how long the plant waits for an agent's command before it holds the agent still.
    /// Also the supervisor's limit for an agent that is alive but silent.
    pub agent_timeout_ms: u64,
    /// Realtime: a command older than this counts as zero.
    pub max_command_age_ms: f64,
    /// Largest accepted speed `|u_i|`; faster commands are rejected.
    pub max_speed: f64,

    /// Supervision: which dead agents are restarted.
    pub restart: RestartPolicy,
    /// Supervision: restarts allowed per agent.
    pub max_restarts: u32,
    /// Supervision: first restart delay; doubles on each restart of the same agent.
    pub restart_backoff_ms: u64,
    /// Supervision: cap of the restart delay.
    pub restart_backoff_max_ms: u64,
    /// Supervision: an agent that has not connected this long after its start is replaced.
    pub startup_timeout_ms: u64,

    /// Fault injection: `"AGENT@TICK"` entries, SIGKILL agent AGENT (1-based) at tick TICK.
    pub kill: Vec<String>,
    /// Fault injection: `"AGENT@TICK"` entries, SIGSTOP agent AGENT at tick TICK.
    pub hang: Vec<String>,
    /// Fault injection: SIGKILL a random agent every this many milliseconds.
    pub chaos_kill_every_ms: Option<u64>,
    /// Fault injection: seed of the chaos victim choice.
    pub chaos_seed: u64,
    /// Fault injection: SIGKILL the plant at this tick.
    pub kill_plant: Option<u64>,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            n: 6,
            law: Law::Augmented,
            leader: 1,
            removed_edge: None,
            phi0: 0.0,
            orientation: Orientation::Ccw,
            dt: 0.05,
            steps: 3000,
            allow_unstable: false,
            initial: None,
            seed: 1,
            spread: 5.0,
            maneuver_anchor: ManeuverAnchor::Rotated,
            reference: Reference::default(),
            mode: Mode::Lockstep,
            rate_hz: 1000.0,
            agent_timeout_ms: 1000,
            max_command_age_ms: 50.0,
            max_speed: 1e6,
            restart: RestartPolicy::OnFailure,
            max_restarts: 10,
            restart_backoff_ms: 20,
            restart_backoff_max_ms: 2000,
            startup_timeout_ms: 5000,
            kill: Vec::new(),
            hang: Vec::new(),
            chaos_kill_every_ms: None,
            chaos_seed: 1,
            kill_plant: None,
        }
    }
}

/// Why a scenario cannot be run.
#[derive(Debug, Error)]
pub enum ScenarioError {
    #[error("cannot read scenario file {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("scenario file {path} is not a valid scenario: {message}")]
    Parse { path: String, message: String },
    #[error("{field}: {reason}")]
    Invalid { field: &'static str, reason: String },
}

impl ScenarioError {
    /// The offending field, for validation errors.
    pub fn field(&self) -> Option<&'static str> {
        match self {
            ScenarioError::Invalid { field, .. } => Some(field),
            _ => None,
        }
    }

    fn invalid(field: &'static str, reason: impl Into<String>) -> Self {
        ScenarioError::Invalid {
            field,
            reason: reason.into(),
        }
    }
}

/// A fault scheduled for a given tick: `AGENT@TICK` with a 1-based agent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct TickFault {
    /// 0-based agent.
    pub agent: usize,
    pub tick: u64,
}

impl TickFault {
    /// Parses `AGENT@TICK` (1-based agent) for a swarm of `n`.
    pub fn parse(text: &str, n: usize) -> Result<Self, String> {
        let (a, t) = text
            .split_once('@')
            .ok_or_else(|| format!("`{text}` is not AGENT@TICK"))?;
        let agent: usize = a
            .trim()
            .parse()
            .map_err(|_| format!("`{a}` in `{text}` is not an agent number"))?;
        let tick: u64 = t
            .trim()
            .parse()
            .map_err(|_| format!("`{t}` in `{text}` is not a tick"))?;
        if agent == 0 || agent > n {
            return Err(format!("agent {agent} in `{text}` is outside 1..={n}"));
        }
        Ok(Self {
            agent: agent - 1,
            tick,
        })
    }
}

/// A validated scenario, ready to run or analyze.
#[derive(Debug, Clone)]
pub struct Setup {
    pub scenario: Scenario,
    pub formation: Formation,
    pub initial: Vec<Vector2<f64>>,
    pub spectrum: Spectrum,
    pub kills: Vec<TickFault>,
    pub hangs: Vec<TickFault>,
}

fn finite(field: &'static str, v: f64) -> Result<(), ScenarioError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(ScenarioError::invalid(
            field,
            format!("must be a finite number, got {v}"),
        ))
    }
}

fn positive(field: &'static str, v: f64) -> Result<(), ScenarioError> {
    finite(field, v)?;
    if v > 0.0 {
        Ok(())
    } else {
        Err(ScenarioError::invalid(
            field,
            format!("must be > 0, got {v}"),
        ))
    }
}

impl Scenario {
    /// Reads and parses a TOML scenario file (unknown keys are refused).
    pub fn from_file(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml(&text).map_err(|e| match e {
            ScenarioError::Parse { message, .. } => ScenarioError::Parse {
                path: path.display().to_string(),
                message,
            },
            other => other,
        })
    }

    /// Reads a scenario from a file, or from standard input when `source` is `-` (how the
    /// supervisor hands its validated scenario to the processes it starts).
    pub fn load(source: &str) -> Result<Self, ScenarioError> {
        if source == "-" {
            let mut text = String::new();
            std::io::Read::read_to_string(&mut std::io::stdin(), &mut text).map_err(|source| {
                ScenarioError::Read {
                    path: "<stdin>".into(),
                    source,
                }
            })?;
            Self::from_toml(&text).map_err(|e| match e {
                ScenarioError::Parse { message, .. } => ScenarioError::Parse {
                    path: "<stdin>".into(),
                    message,
                },
                other => other,
            })
        } else {
            Self::from_file(Path::new(source))
        }
    }

    /// Parses TOML text (unknown keys are refused).
    pub fn from_toml(text: &str) -> Result<Self, ScenarioError> {
        toml::from_str(text).map_err(|e| ScenarioError::Parse {
            path: "<text>".into(),
            message: e.message().to_string(),
        })
    }

    /// The removed cycle edge, 1-based, with the default `[n, 1]`.
    pub fn removed_edge(&self) -> [usize; 2] {
        self.removed_edge.unwrap_or([self.n, 1])
    }

    /// Validates every field and builds the formation, initial positions and spectrum.
    pub fn build(&self) -> Result<Setup, ScenarioError> {
        let n = self.n;
        if !N_RANGE.contains(&n) {
            return Err(ScenarioError::invalid(
                "n",
                format!(
                    "must be in {}..={}, got {n}",
                    N_RANGE.start(),
                    N_RANGE.end()
                ),
            ));
        }
        if self.leader == 0 || self.leader > n {
            return Err(ScenarioError::invalid(
                "leader",
                format!("must be an agent in 1..={n}, got {}", self.leader),
            ));
        }
        let [a, b] = self.removed_edge();
        let tree = InteractionTree::without_edge(n, a, b)
            .map_err(|e| ScenarioError::invalid("removed_edge", e.to_string()))?;
        finite("phi0", self.phi0)?;
        positive("dt", self.dt)?;
        if self.steps == 0 {
            return Err(ScenarioError::invalid("steps", "must be at least 1"));
        }
        positive("spread", self.spread)?;
        let initial = match &self.initial {
            Some(points) => {
                if points.len() != n {
                    return Err(ScenarioError::invalid(
                        "initial",
                        format!(
                            "needs one [x, y] per agent: {n} positions, got {}",
                            points.len()
                        ),
                    ));
                }
                if let Some((i, p)) = points
                    .iter()
                    .enumerate()
                    .find(|(_, p)| !p.iter().all(|v| v.is_finite()))
                {
                    return Err(ScenarioError::invalid(
                        "initial",
                        format!("position of agent {} is not finite: {p:?}", i + 1),
                    ));
                }
                points.iter().map(|p| Vector2::new(p[0], p[1])).collect()
            }
            None => random_positions(n, self.seed, self.spread),
        };
        self.validate_reference()?;
        positive("rate_hz", self.rate_hz)?;
        positive("max_command_age_ms", self.max_command_age_ms)?;
        positive("max_speed", self.max_speed)?;
        if self.agent_timeout_ms == 0 {
            return Err(ScenarioError::invalid(
                "agent_timeout_ms",
                "must be at least 1",
            ));
        }
        if self.startup_timeout_ms == 0 {
            return Err(ScenarioError::invalid(
                "startup_timeout_ms",
                "must be at least 1",
            ));
        }
        if self.restart_backoff_max_ms < self.restart_backoff_ms {
            return Err(ScenarioError::invalid(
                "restart_backoff_max_ms",
                format!(
                    "must be >= restart_backoff_ms ({})",
                    self.restart_backoff_ms
                ),
            ));
        }
        if self.chaos_kill_every_ms == Some(0) {
            return Err(ScenarioError::invalid(
                "chaos_kill_every_ms",
                "must be at least 1",
            ));
        }
        let parse_faults = |field: &'static str, list: &[String]| {
            list.iter()
                .map(|s| TickFault::parse(s, n).map_err(|e| ScenarioError::invalid(field, e)))
                .collect::<Result<Vec<_>, _>>()
        };
        let kills = parse_faults("kill", &self.kill)?;
        let hangs = parse_faults("hang", &self.hang)?;

        let polygon = Polygon {
            n,
            phi0: self.phi0,
            orientation: self.orientation,
        };
        let formation = Formation::new(polygon, self.law, self.leader - 1, tree)
            .with_maneuver(self.reference.clone(), self.maneuver_anchor);
        let spectrum = spectrum(&formation);
        if self.dt >= spectrum.dt_max() && !self.allow_unstable {
            return Err(ScenarioError::invalid(
                "dt",
                format!(
                    "{} >= dt_max = 2/lambda_max = {:.6} for the {} law: forward Euler diverges \
                     (set allow_unstable = true to run it anyway)",
                    self.dt,
                    spectrum.dt_max(),
                    self.law
                ),
            ));
        }
        Ok(Setup {
            scenario: self.clone(),
            formation,
            initial,
            spectrum,
            kills,
            hangs,
        })
    }

    fn validate_reference(&self) -> Result<(), ScenarioError> {
        let r = &self.reference;
        let numbers = [
            r.r0[0], r.r0[1], r.v0[0], r.v0[1], r.v1[0], r.v1[1], r.theta0, r.omega0, r.omega1,
            r.alpha0, r.alpha1, r.nu,
        ];
        if numbers.iter().any(|v| !v.is_finite()) {
            return Err(ScenarioError::invalid(
                "reference",
                "every number must be finite",
            ));
        }
        positive("reference.s0", r.s0)?;
        if !r.segments.is_empty() && !r.harmonic_rates_are_zero() {
            return Err(ScenarioError::invalid(
                "reference.segments",
                "scripted segments replace v0, v1, omega0, omega1, alpha0, alpha1: leave those at 0",
            ));
        }
        for (k, s) in r.segments.iter().enumerate() {
            let ok = s.duration.is_finite()
                && s.duration > 0.0
                && s.v.iter().all(|v| v.is_finite())
                && s.omega.is_finite()
                && s.alpha.is_finite();
            if !ok {
                return Err(ScenarioError::invalid(
                    "reference.segments",
                    format!(
                        "segment {}: duration must be > 0 and every rate finite",
                        k + 1
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Reproducible initial positions, uniform in `[-spread, spread]^2`.
pub fn random_positions(n: usize, seed: u64, spread: f64) -> Vec<Vector2<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            Vector2::new(
                rng.random_range(-spread..=spread),
                rng.random_range(-spread..=spread),
            )
        })
        .collect()
}
