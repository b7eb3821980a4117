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
use crate::law::{Formation, Law, ManeuverAnchor};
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
    /// Leader agent, 1-based (augmented and maneuver laws).
    #[cfg_attr(
        feature = "cli",
        arg(long, required = false, help_heading = "Formation")
    )]
    pub leader: usize,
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
    /// Maneuver law: the reference trajectory.
    #[cfg_attr(feature = "cli", arg(skip))]
    pub reference: Reference,
}

impl Default for FormationSpec {
    fn default() -> Self {
        Self {
            n: 6,
            law: Law::Augmented,
            leader: 1,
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

/// A validated formation, ready to run or analyze.
#[derive(Debug, Clone)]
pub struct FormationSetup {
    pub spec: FormationSpec,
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
        if self.leader == 0 || self.leader > n {
            return Err(SpecError::invalid(
                "leader",
                format!("must be an agent in 1..={n}, got {}", self.leader),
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
        let formation = Formation::new(polygon, self.law, self.leader - 1, tree)
            .with_maneuver(self.reference.clone(), self.maneuver_anchor);
        Ok(FormationSetup {
            spec: self.clone(),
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
