//! Symmetry-based formation control on the cycle graph C_n with dihedral point groups.
//!
//! The mathematics of the runtime, with no IPC: the reference polygon and C_nv
//! ([`geometry`], [`group`]), the interaction tree ([`tree`]), the control laws as per-agent
//! local rules ([`law`]), the theory of each law ([`analysis`]), symmetry residuals
//! ([`metrics`]), the maneuver reference ([`reference`](mod@reference)) and the formation's spec as a scenario
//! file writes it ([`spec`]). How a formation is run (processes, timing, supervision, faults) is
//! the runtime's, not this crate's.
//!
//! Labels are 0-based in code and 1-based in scenarios and reports.

pub mod analysis;
pub mod geometry;
pub mod group;
pub mod law;
pub mod metrics;
pub mod neighbours;
pub mod reference;
pub mod spec;
pub mod tree;

pub use analysis::{Spectrum, spectrum, steady_state};
pub use geometry::{Orientation, Polygon};
pub use law::{AgentLaw, Formation, Law, ManeuverAnchor, ManeuverFeedforward};
pub use metrics::{Symmetry, SymmetryMeter};
pub use neighbours::Neighbours;
pub use reference::{Reference, ReferenceState};
pub use spec::{FormationSetup, FormationSpec, Leader, LeaderChoice, SpecError};

/// Re-exported so that users of the API need not depend on nalgebra's version themselves.
pub use nalgebra::Vector2;
