//! What a formation is, as a scenario file spells it: the swarm, the law, the interaction tree,
//! the time step and the initial positions ([`FormationSpec`]), and its validation into a
//! [`FormationSetup`] ready to run or analyze.
//!
//! Every field is optional; the defaults are the paper's C6v example (augmented law, leader 1,
//! tree 1-2-...-6, `dt = 0.05`, 3000 steps) with reproducible random initial positions. How a
//! formation is run (mode, timing, supervision, faults) is not the formation's business: the
//! runtime's `scenario` crate adds it beside this spec, in the same file.
//!
//! With the `cli` feature every field is also a command-line flag (`--n 8`, `--dt 0.01`, ...),
//! defined here with the field, so that the file and the flags cannot drift apart.

use std::sync::OnceLock;

use nalgebra::Vector2;
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::analysis::{Spectrum, spectrum};
use crate::geometry::{Orientation, Polygon};
use crate::law::{Formation, Law, ManeuverAnchor, ManeuverFeedforward};
use crate::neighbours::Neighbours;
use crate::reference::Reference;
use crate::tree::InteractionTree;

/// Smallest and largest supported swarm.
pub const N_RANGE: std::ops::RangeInclusive<usize> = 3..=1024;

/// A formation as a scenario file writes it. Use [`FormationSpec::build`] to validate it.
///
/// As flags (feature `cli`) no field is required: a flag that is not given leaves the field as
/// the file (or the default) has it, see `clap::FromArgMatches::update_from_arg_matches`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::Args))]
#[serde(deny_unknown_fields, default)]
pub struct FormationSpec {
    /// Number of agents (3..=1024).
    #[cfg_attr(
        feature = "cli",
        arg(long, required = false, help_heading = "Formation")
    )]
    pub n: usize,
    /// Control law.
    #[cfg_attr(
        feature = "cli",
        arg(long, required = false, value_enum, help_heading = "Formation")
    )]
    pub law: Law,
    /// Leader agent, 1-based (augmented and maneuver laws), or `auto`: the agent whose
    /// anchor gives the largest lambda_min (the fastest convergence; ties: the smallest id).
    #[cfg_attr(
        feature = "cli",
        arg(long, required = false, value_name = "ID|auto", value_parser = parse_leader, help_heading = "Formation")
    )]
    pub leader: Leader,
    /// Cycle edge left out of the interaction tree, as `A,B` (1-based; default `n,1`).
    #[cfg_attr(
        feature = "cli",
        arg(long, value_name = "A,B", value_parser = parse_edge, help_heading = "Formation")
    )]
    pub removed_edge: Option<[usize; 2]>,
    /// Whose positions each agent reads: `tree` (C_n minus `removed_edge`, the paper's),
    /// `cycle` (both cycle neighbours) or `all` (every agent). The built-in laws read the tree
    /// only; a controller of your own may read more.
    #[cfg_attr(
        feature = "cli",
        arg(long, required = false, value_enum, help_heading = "Formation")
    )]
    #[serde(skip_serializing_if = "Neighbours::is_tree")]
    pub neighbours: Neighbours,
    /// Angle of vertex 1 of the reference polygon, radians.
    #[cfg_attr(
        feature = "cli",
        arg(
            long,
            required = false,
            allow_negative_numbers = true,
            help_heading = "Formation"
        )
    )]
    pub phi0: f64,
    /// Numbering direction of the agents around the polygon.
    #[cfg_attr(
        feature = "cli",
        arg(long, required = false, value_enum, help_heading = "Formation")
    )]
    pub orientation: Orientation,
    /// Time step, seconds.
    #[cfg_attr(
        feature = "cli",
        arg(long, required = false, help_heading = "Formation")
    )]
    pub dt: f64,
    /// Number of ticks.
    #[cfg_attr(
        feature = "cli",
        arg(long, required = false, help_heading = "Formation")
    )]
    pub steps: u64,
    /// Accept a dt at or above the forward-Euler stability limit (it diverges there).
    #[cfg_attr(
        feature = "cli",
        arg(
            long,
            required = false,
            action = clap::ArgAction::Set,
            num_args = 0,
            default_missing_value = "true",
            help_heading = "Formation"
        )
    )]
    pub allow_unstable: bool,
    /// Initial positions, one `[x, y]` per agent; without it they are drawn from `seed` and
    /// `spread`.
    #[cfg_attr(feature = "cli", arg(skip))]
    pub initial: Option<Vec<[f64; 2]>>,
    /// Seed of the random initial positions (used when the scenario gives no `initial`).
    #[cfg_attr(
        feature = "cli",
        arg(long, required = false, help_heading = "Formation")
    )]
    pub seed: u64,
    /// Random initial positions are uniform in [-spread, spread]^2.
    #[cfg_attr(
        feature = "cli",
        arg(long, required = false, help_heading = "Formation")
    )]
    pub spread: f64,
    /// Maneuver law: how the leader's anchor turns with the formation.
    #[cfg_attr(
        feature = "cli",
        arg(long, required = false, value_enum, help_heading = "Formation")
    )]
    pub maneuver_anchor: ManeuverAnchor,
    /// Maneuver law: how the reference's motion enters a step, `tangent` (the paper's law,
    /// its velocity at the step's start) or `secant` (the step lands where the reference is
    /// at its end: the moving formation converges as the static one does, at any stable dt).
    #[cfg_attr(
        feature = "cli",
        arg(long, required = false, value_enum, help_heading = "Formation")
    )]
    #[serde(skip_serializing_if = "ManeuverFeedforward::is_tangent")]
    pub maneuver_feedforward: ManeuverFeedforward,
    /// Maneuver law: the reference trajectory.
    #[cfg_attr(feature = "cli", arg(skip))]
    pub reference: Reference,
}

impl Default for FormationSpec {
    fn default() -> Self {
        Self {
            n: 6,
            law: Law::Augmented,
            leader: Leader::Agent(1),
            removed_edge: None,
            neighbours: Neighbours::Tree,
            phi0: 0.0,
            orientation: Orientation::Ccw,
            dt: 0.05,
            steps: 3000,
            allow_unstable: false,
            initial: None,
            seed: 1,
            spread: 5.0,
            maneuver_anchor: ManeuverAnchor::Rotated,
            maneuver_feedforward: ManeuverFeedforward::Tangent,
            reference: Reference::default(),
        }
    }
}

/// Why a formation spec is not a formation: the field and the reason.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{field}: {reason}")]
pub struct SpecError {
    pub field: &'static str,
    pub reason: String,
}

impl SpecError {
    /// A refusal of `field`, for the checks of other layers too.
    pub fn invalid(field: &'static str, reason: impl Into<String>) -> Self {
        SpecError {
            field,
            reason: reason.into(),
        }
    }
}

/// Which agent carries the anchor, as a scenario writes it: `leader = 3` or `leader = "auto"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Leader {
    /// This agent, 1-based.
    Agent(usize),
    /// The agent whose anchor gives the largest `lambda_min` (ties: the smallest id).
    Auto,
}

impl Default for Leader {
    fn default() -> Self {
        Leader::Agent(1)
    }
}

impl From<usize> for Leader {
    fn from(id: usize) -> Self {
        Leader::Agent(id)
    }
}

impl std::fmt::Display for Leader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Leader::Agent(id) => write!(f, "{id}"),
            Leader::Auto => f.write_str("auto"),
        }
    }
}

impl std::str::FromStr for Leader {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        let text = text.trim();
        if text == "auto" {
            return Ok(Leader::Auto);
        }
        text.parse::<usize>()
            .map(Leader::Agent)
            .map_err(|_| format!("`{text}` is neither an agent number nor `auto`"))
    }
}

/// Parses `ID` or `auto`, the flag form of `leader`.
pub fn parse_leader(text: &str) -> Result<Leader, String> {
    text.parse()
}

impl Serialize for Leader {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        match self {
            Leader::Agent(id) => serializer.serialize_u64(*id as u64),
            Leader::Auto => serializer.serialize_str("auto"),
        }
    }
}

impl<'de> Deserialize<'de> for Leader {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = Leader;

            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("an agent number (1-based) or \"auto\"")
            }

            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Leader, E> {
                usize::try_from(v)
                    .map(Leader::Agent)
                    .map_err(|_| E::custom(format!("leader {v} is not an agent number")))
            }

            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Leader, E> {
                u64::try_from(v)
                    .map_err(|_| E::custom(format!("leader {v} is not an agent number")))
                    .and_then(|v| self.visit_u64(v))
            }

            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Leader, E> {
                if v == "auto" {
                    Ok(Leader::Auto)
                } else {
                    Err(E::custom(format!(
                        "leader \"{v}\" is neither an agent number nor \"auto\""
                    )))
                }
            }
        }
        deserializer.deserialize_any(Visitor)
    }
}

/// Why `leader = "auto"` chose its agent: the `lambda_min` of the chosen leader and of the
/// worst one (labels 1-based).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LeaderChoice {
    pub leader: usize,
    pub lambda_min: f64,
    pub worst: usize,
    pub worst_lambda_min: f64,
}

/// Relative difference below which two leaders' `lambda_min` count as a tie: the spectrum of
/// mirror-image positions on the path is the same, but bisection may differ in the last bits.
const LEADER_TIE: f64 = 1e-9;

/// The leader with the largest `lambda_min` for `law` on `tree` (ties: the smallest id), and
/// the worst one. `None` for laws without an anchor, whose spectrum no leader changes.
pub fn choose_leader(polygon: &Polygon, law: Law, tree: &InteractionTree) -> Option<LeaderChoice> {
    if !law.is_anchored() {
        return None;
    }
    let mut best: Option<(usize, f64)> = None;
    let mut worst: Option<(usize, f64)> = None;
    for i in 0..polygon.n {
        let lambda = spectrum(&Formation::new(*polygon, law, i, tree.clone())).lambda_min;
        if best.is_none_or(|(_, b)| lambda > b * (1.0 + LEADER_TIE)) {
            best = Some((i, lambda));
        }
        if worst.is_none_or(|(_, w)| lambda < w * (1.0 - LEADER_TIE)) {
            worst = Some((i, lambda));
        }
    }
    let ((leader, lambda_min), (worst, worst_lambda_min)) = (best?, worst?);
    Some(LeaderChoice {
        leader: leader + 1,
        lambda_min,
        worst: worst + 1,
        worst_lambda_min,
    })
}

/// A validated formation, ready to run or analyze.
#[derive(Debug, Clone)]
pub struct FormationSetup {
    /// The spec as written, except that `leader = "auto"` is replaced by the agent chosen.
    pub spec: FormationSpec,
    /// Why the leader is the one it is, when the spec said `leader = "auto"` (anchored laws).
    pub leader_choice: Option<LeaderChoice>,
    pub formation: Formation,
    pub initial: Vec<Vector2<f64>>,
    /// Computed by [`FormationSpec::build`]; by [`FormationSpec::build_trusted`] only when
    /// asked for.
    spectrum: OnceLock<Spectrum>,
}

impl FormationSetup {
    /// The spectrum of the law's `Q` (O(n) per eigenvalue, the first time it is asked for).
    pub fn spectrum(&self) -> &Spectrum {
        self.spectrum.get_or_init(|| spectrum(&self.formation))
    }

    /// The setup's spectrum cell, moved out (computed or not).
    pub fn into_parts(
        self,
    ) -> (
        FormationSpec,
        Formation,
        Vec<Vector2<f64>>,
        OnceLock<Spectrum>,
    ) {
        (self.spec, self.formation, self.initial, self.spectrum)
    }
}

/// Parses `A,B` (two 1-based agents), the flag form of `removed_edge`.
pub fn parse_edge(text: &str) -> Result<[usize; 2], String> {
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

/// `v` is finite, or `field` is refused.
pub fn finite(field: &'static str, v: f64) -> Result<(), SpecError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(SpecError::invalid(
            field,
            format!("must be a finite number, got {v}"),
        ))
    }
}

/// `v` is finite and positive, or `field` is refused.
pub fn positive(field: &'static str, v: f64) -> Result<(), SpecError> {
    finite(field, v)?;
    if v > 0.0 {
        Ok(())
    } else {
        Err(SpecError::invalid(field, format!("must be > 0, got {v}")))
    }
}

impl FormationSpec {
    /// The removed cycle edge, 1-based, with the default `[n, 1]`.
    pub fn removed_edge(&self) -> [usize; 2] {
        self.removed_edge.unwrap_or([self.n, 1])
    }

    /// Validates every field and builds the formation, its initial positions and spectrum.
    pub fn build(&self) -> Result<FormationSetup, SpecError> {
        let setup = self.build_trusted()?;
        let spectrum = setup.spectrum();
        if self.dt >= spectrum.dt_max() && !self.allow_unstable {
            return Err(SpecError::invalid(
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
        Ok(setup)
    }

    /// [`FormationSpec::build`] without its one check that needs the spectrum (that forward
    /// Euler is stable at `dt`), whose Sturm bisection costs O(n) per eigenvalue: for the
    /// processes of a run, whose supervisor has built the same spec with [`Self::build`]
    /// before starting them (at n = 1024, a thousand agents computing it took a tenth of the
    /// startup). The spectrum is computed when asked for.
    pub fn build_trusted(&self) -> Result<FormationSetup, SpecError> {
        let n = self.n;
        if !N_RANGE.contains(&n) {
            return Err(SpecError::invalid(
                "n",
                format!(
                    "must be in {}..={}, got {n}",
                    N_RANGE.start(),
                    N_RANGE.end()
                ),
            ));
        }
        if let Leader::Agent(leader) = self.leader
            && (leader == 0 || leader > n)
        {
            return Err(SpecError::invalid(
                "leader",
                format!("must be an agent in 1..={n} or \"auto\", got {leader}"),
            ));
        }
        let [a, b] = self.removed_edge();
        let tree = InteractionTree::without_edge(n, a, b)
            .map_err(|e| SpecError::invalid("removed_edge", e.to_string()))?;
        finite("phi0", self.phi0)?;
        positive("dt", self.dt)?;
        if self.steps == 0 {
            return Err(SpecError::invalid("steps", "must be at least 1"));
        }
        positive("spread", self.spread)?;
        let initial = match &self.initial {
            Some(points) => {
                if points.len() != n {
                    return Err(SpecError::invalid(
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
                    return Err(SpecError::invalid(
                        "initial",
                        format!("position of agent {} is not finite: {p:?}", i + 1),
                    ));
                }
                points.iter().map(|p| Vector2::new(p[0], p[1])).collect()
            }
            None => random_positions(n, self.seed, self.spread),
        };
        self.validate_reference()?;

        let polygon = Polygon {
            n,
            phi0: self.phi0,
            orientation: self.orientation,
        };
        let (leader, leader_choice) = match self.leader {
            Leader::Agent(leader) => (leader, None),
            Leader::Auto => {
                let choice = choose_leader(&polygon, self.law, &tree);
                (choice.map_or(1, |c| c.leader), choice)
            }
        };
        let mut spec = self.clone();
        spec.leader = Leader::Agent(leader);
        let formation = Formation::new(polygon, self.law, leader - 1, tree)
            .with_maneuver(self.reference.clone(), self.maneuver_anchor)
            .with_feedforward(self.maneuver_feedforward, self.dt);
        Ok(FormationSetup {
            spec,
            leader_choice,
            formation,
            initial,
            spectrum: OnceLock::new(),
        })
    }

    fn validate_reference(&self) -> Result<(), SpecError> {
        let r = &self.reference;
        let numbers = [
            r.r0[0], r.r0[1], r.v0[0], r.v0[1], r.v1[0], r.v1[1], r.theta0, r.omega0, r.omega1,
            r.alpha0, r.alpha1, r.nu,
        ];
        if numbers.iter().any(|v| !v.is_finite()) {
            return Err(SpecError::invalid(
                "reference",
                "every number must be finite",
            ));
        }
        positive("reference.s0", r.s0)?;
        if !r.segments.is_empty() && !r.harmonic_rates_are_zero() {
            return Err(SpecError::invalid(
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
                return Err(SpecError::invalid(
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
