//! The scenario file of a formation run, and the same fields as flags.
//!
//! A scenario is one TOML table with the formation's fields ([`formation::FormationSpec`]:
//! swarm, law, tree, time step, initial positions, maneuver reference) and the run's fields
//! ([`RunSpec`]: mode, timing, supervision, faults) side by side. Every field is optional and
//! unknown keys are refused. Each field is defined once, with its flag ([`ScenarioArgs`]).
//!
//! The supervisor validates the scenario ([`Scenario::build`]) and hands it to the processes it
//! starts as TOML on their stdin ([`Scenario::load`] with `-`).

pub mod controller;
mod flags;
pub mod hosts;
pub mod live;
mod run;

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::OnceLock;

use formation::{Formation, FormationSpec, SpecError, Spectrum, Vector2};
use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use controller::ControllerSpec;
pub use flags::ScenarioArgs;
pub use live::{DEFAULT_LIVE_ADDRESS, Live, StatusLine};
pub use run::{Mode, RecordCompression, RestartPolicy, RunSpec, Sched, TickFault, TickFaults};

/// A scenario as written in TOML. Use [`Scenario::build`] to validate it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, clap::Args)]
pub struct Scenario {
    #[serde(flatten)]
    #[command(flatten)]
    pub formation: FormationSpec,
    #[serde(flatten)]
    #[command(flatten)]
    pub run: RunSpec,
    /// Keys that are neither the formation's nor the run's: refused by [`Scenario::from_toml`].
    #[serde(flatten, skip_serializing)]
    #[arg(skip)]
    unknown: BTreeMap<String, toml::Value>,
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
    #[error(transparent)]
    Invalid(#[from] SpecError),
}

impl ScenarioError {
    /// The offending field, for validation errors.
    pub fn field(&self) -> Option<&'static str> {
        match self {
            ScenarioError::Invalid(e) => Some(e.field),
            _ => None,
        }
    }

    fn at(self, path: &str) -> Self {
        match self {
            ScenarioError::Parse { message, .. } => ScenarioError::Parse {
                path: path.to_string(),
                message,
            },
            other => other,
        }
    }
}

/// A validated scenario, ready to run or analyze.
#[derive(Debug, Clone)]
pub struct Setup {
    /// The scenario as written, except that `leader = "auto"` is replaced by the agent
    /// chosen: what the processes of the run are handed.
    pub scenario: Scenario,
    /// Why the leader is the one it is, when the scenario said `leader = "auto"`.
    pub leader_choice: Option<formation::LeaderChoice>,
    pub formation: Formation,
    pub initial: Vec<Vector2<f64>>,
    /// Computed by [`Scenario::build`]; by [`Scenario::build_trusted`] only when asked for.
    spectrum: OnceLock<Spectrum>,
    pub kills: Vec<TickFault>,
    pub hangs: Vec<TickFault>,
    /// The remote hosts and their network faults (none: every agent runs on the plant's host).
    pub hosts: hosts::HostPlan,
}

impl Setup {
    /// The spectrum of the law's `Q` (O(n) per eigenvalue, the first time it is asked for).
    pub fn spectrum(&self) -> &Spectrum {
        self.spectrum
            .get_or_init(|| formation::analysis::spectrum(&self.formation))
    }
}

impl Scenario {
    /// A scenario of `formation`, run as `run` says.
    pub fn new(formation: FormationSpec, run: RunSpec) -> Self {
        Self {
            formation,
            run,
            unknown: BTreeMap::new(),
        }
    }

    /// Reads and parses a TOML scenario file (unknown keys are refused).
    pub fn from_file(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml(&text).map_err(|e| e.at(&path.display().to_string()))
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
            Self::from_toml(&text).map_err(|e| e.at("<stdin>"))
        } else {
            Self::from_file(Path::new(source))
        }
    }

    /// Parses TOML text (unknown keys are refused).
    pub fn from_toml(text: &str) -> Result<Self, ScenarioError> {
        let parse = |message: String| ScenarioError::Parse {
            path: "<text>".into(),
            message,
        };
        let scenario: Scenario =
            toml::from_str(text).map_err(|e| parse(e.message().to_string()))?;
        if let Some(key) = scenario.unknown.keys().next() {
            return Err(parse(format!("unknown field `{key}`")));
        }
        Ok(scenario)
    }

    /// The scenario as TOML, exactly as [`Scenario::from_toml`] reads it back.
    pub fn to_toml(&self) -> Result<String, toml::ser::Error> {
        toml::to_string(self)
    }

    /// Validates every field and builds the formation, initial positions, spectrum and faults.
    pub fn build(&self) -> Result<Setup, ScenarioError> {
        self.setup(self.formation.build()?)
    }

    /// [`Scenario::build`] without the check that `dt` keeps forward Euler stable, which needs
    /// the spectrum (O(n) per eigenvalue): what the plant and the agents do with the scenario
    /// their supervisor built and checked (see [`FormationSpec::build_trusted`]).
    pub fn build_trusted(&self) -> Result<Setup, ScenarioError> {
        self.setup(self.formation.build_trusted()?)
    }

    fn setup(&self, formation: formation::spec::FormationSetup) -> Result<Setup, ScenarioError> {
        let faults = self.run.validate(self.formation.n)?;
        if self.run.warmup_ticks > 0 && self.run.warmup_ticks >= self.formation.steps {
            return Err(SpecError::invalid(
                "warmup_ticks",
                format!(
                    "must be below steps ({}): the timing figures would have no tick",
                    self.formation.steps
                ),
            )
            .into());
        }
        let neighbours = self.formation.neighbours;
        if self.run.controller.path.is_none() && !neighbours.is_tree() {
            return Err(SpecError::invalid(
                "neighbours",
                format!(
                    "the built-in {} law reads the tree's neighbours only, not `{neighbours}`: \
                     give a controller of your own (`[controller] path`, `--controller PATH`) \
                     or leave `neighbours = \"tree\"`",
                    self.formation.law
                ),
            )
            .into());
        }
        let leader_choice = formation.leader_choice;
        let mut scenario = self.clone();
        scenario.formation.leader = formation.spec.leader;
        let (_, formation, initial, spectrum) = formation.into_parts();
        Ok(Setup {
            scenario,
            leader_choice,
            formation,
            initial,
            spectrum,
            kills: faults.kills,
            hangs: faults.hangs,
            hosts: faults.hosts,
        })
    }
}
