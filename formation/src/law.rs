//! The control laws as per-agent local rules, and the whole-swarm velocity field built from them.
//!
//! Every law is a matrix-weighted Laplacian flow on the interaction tree. An agent needs only
//! its own position, its tree neighbours' positions, the `tau` of each of its links and, if it
//! leads, its anchor. [`AgentLaw::command`] is what an agent process evaluates every tick.

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use crate::geometry::{Polygon, j_matrix};
use crate::group::DihedralElement;
use crate::reference::Reference;
use crate::tree::InteractionTree;

/// Which symmetry-forcing law the agents run.
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Law {
    /// `u_i = sum_j (R_ji p_j - p_i)`: converges to C_n symmetry (2-D null space).
    Rotational,
    /// Householder reflections swapping the ends of each link: leaves a 2-D flex.
    #[serde(alias = "free_reflection")]
    FreeReflection,
    /// Free reflections plus the leader anchored on its mirror: converges to C_nv.
    #[default]
    Augmented,
    /// The augmented law in a frame that follows a reference trajectory.
    Maneuver,
}

impl Law {
    /// The name used in scenarios and reports.
    pub fn name(self) -> &'static str {
        match self {
            Law::Rotational => "rotational",
            Law::FreeReflection => "free-reflection",
            Law::Augmented => "augmented",
            Law::Maneuver => "maneuver",
        }
    }

    /// True for laws whose links carry reflections.
    pub fn uses_reflections(self) -> bool {
        !matches!(self, Law::Rotational)
    }

    /// True for laws with a leader anchored on its mirror line.
    pub fn is_anchored(self) -> bool {
        matches!(self, Law::Augmented | Law::Maneuver)
    }
}

impl std::fmt::Display for Law {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How the leader's anchor enters the maneuvering law (see docs/laws.md, "Where the paper is
/// ambiguous or wrong").
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ManeuverAnchor {
    /// `R(theta)(I - tau_l)R(theta)^T`: turns with the formation; converges to C_nv.
    #[default]
    Rotated,
    /// `I - tau_l`, unrotated: right only while `theta = 0 (mod pi)`.
    Fixed,
    /// No anchor, the paper's block formula as printed: does not reach C_nv.
    None,
}

/// How the maneuver law carries the formation along the reference over one step.
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ManeuverFeedforward {
    /// The paper's law: the reference's velocity at the start of the step,
    /// `v + (omega J + alpha) c`. Forward Euler then misses the reference's curve by
    /// `O(dt^2)` a step, which leaves a symmetry error of first order in `dt`.
    #[default]
    Tangent,
    /// The velocity that lands the agent where the reference carries the static law's step
    /// at `t + dt`: `u = (r' + s' R(theta') (zeta - dt (Q zeta)_i) - p) / dt`, primes at
    /// `t + dt`. The moving-frame coordinates then follow `(I - dt Q)` exactly.
    Secant,
}

impl ManeuverFeedforward {
    /// True for the paper's law, the default (left out of a written scenario, which builds of
    /// the runtime before the choice existed then read too).
    pub fn is_tangent(&self) -> bool {
        *self == ManeuverFeedforward::Tangent
    }

    /// The name used in scenarios and reports.
    pub fn name(self) -> &'static str {
        match self {
            ManeuverFeedforward::Tangent => "tangent",
            ManeuverFeedforward::Secant => "secant",
        }
    }
}

impl std::fmt::Display for ManeuverFeedforward {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The formation-level description of a law: polygon, tree, link `tau`s and anchor.
#[derive(Debug, Clone)]
pub struct Formation {
    polygon: Polygon,
    law: Law,
    /// 0-based leader label.
    leader: usize,
    tree: InteractionTree,
    /// `tau(g_ji)` of each tree link `(i, j)`, in the tree's edge order.
    edge_taus: Vec<Matrix2<f64>>,
    /// `I - tau_l` for anchored laws.
    anchor: Option<Matrix2<f64>>,
    maneuver_anchor: ManeuverAnchor,
    reference: Reference,
    maneuver_feedforward: ManeuverFeedforward,
    /// The step the secant feed-forward lands over (its commands are for this `dt` only).
    dt: f64,
}

impl Formation {
    /// Builds the law on `tree` for `polygon`. `leader` is 0-based.
    pub fn new(polygon: Polygon, law: Law, leader: usize, tree: InteractionTree) -> Self {
        let n = polygon.n;
        let edge_taus = tree
            .edges()
            .iter()
            .map(|e| {
                let g = if law.uses_reflections() {
                    DihedralElement::reflection_swapping(e.i, e.j, n)
                } else {
                    DihedralElement::rotation_between(e.j, e.i, n)
                };
                g.tau(&polygon)
            })
            .collect();
        let anchor = law
            .is_anchored()
            .then(|| Matrix2::identity() - polygon.self_reflection(leader));
        Self {
            polygon,
            law,
            leader,
            tree,
            edge_taus,
            anchor,
            maneuver_anchor: ManeuverAnchor::default(),
            reference: Reference::default(),
            maneuver_feedforward: ManeuverFeedforward::default(),
            dt: 0.0,
        }
    }

    /// Sets the maneuver reference and anchor treatment (used only by [`Law::Maneuver`]).
    pub fn with_maneuver(mut self, reference: Reference, anchor: ManeuverAnchor) -> Self {
        self.reference = reference;
        self.maneuver_anchor = anchor;
        self
    }

    /// Sets the maneuver feed-forward and the time step it is run at (used only by
    /// [`Law::Maneuver`]; the secant's command depends on `dt`).
    pub fn with_feedforward(mut self, feedforward: ManeuverFeedforward, dt: f64) -> Self {
        self.maneuver_feedforward = feedforward;
        self.dt = dt;
        self
    }

    pub fn n(&self) -> usize {
        self.polygon.n
    }
    pub fn law(&self) -> Law {
        self.law
    }
    pub fn polygon(&self) -> &Polygon {
        &self.polygon
    }
    pub fn tree(&self) -> &InteractionTree {
        &self.tree
    }
    /// 0-based leader label.
    pub fn leader(&self) -> usize {
        self.leader
    }
    /// `tau(g_ji)` per tree link, in the tree's edge order.
    pub fn edge_taus(&self) -> &[Matrix2<f64>] {
        &self.edge_taus
    }
    /// `I - tau_l` for anchored laws.
    pub fn anchor(&self) -> Option<Matrix2<f64>> {
        self.anchor
    }
    pub fn reference(&self) -> &Reference {
        &self.reference
    }
    pub fn maneuver_anchor(&self) -> ManeuverAnchor {
        self.maneuver_anchor
    }
    pub fn maneuver_feedforward(&self) -> ManeuverFeedforward {
        self.maneuver_feedforward
    }

    /// The local law of agent `i` (0-based), for the formation's time step.
    pub fn agent_law(&self, i: usize) -> AgentLaw {
        self.agent_law_at(i, self.dt)
    }

    /// The local law of agent `i` (0-based) for steps of `dt`.
    fn agent_law_at(&self, i: usize, dt: f64) -> AgentLaw {
        let mut links = Vec::with_capacity(2);
        for (e, tau) in self.tree.edges().iter().zip(&self.edge_taus) {
            if e.i == i {
                links.push(Link {
                    neighbor: e.j,
                    tau_from_neighbor: *tau,
                });
            } else if e.j == i {
                // g_ij is the inverse of g_ji; tau is orthogonal.
                links.push(Link {
                    neighbor: e.i,
                    tau_from_neighbor: tau.transpose(),
                });
            }
        }
        let neighbors = links.iter().map(|l| l.neighbor).collect();
        let anchor = if i == self.leader { self.anchor } else { None };
        AgentLaw {
            id: i,
            law: self.law,
            links,
            neighbors,
            anchor,
            maneuver: (self.law == Law::Maneuver).then(|| Maneuver {
                reference: self.reference.clone(),
                anchor: self.maneuver_anchor,
                feedforward: self.maneuver_feedforward,
                dt,
            }),
        }
    }

    /// All agents' local laws, indexed by label.
    pub fn agent_laws(&self) -> Vec<AgentLaw> {
        (0..self.n()).map(|i| self.agent_law(i)).collect()
    }

    /// Forward Euler `p += dt * u(t_k, p)` for `steps` steps from `p0`, with `t_k = k dt`.
    pub fn euler(&self, p0: &[Vector2<f64>], dt: f64, steps: u64) -> Vec<Vector2<f64>> {
        self.euler_with(p0, dt, steps, |_, _| false)
    }

    /// [`Formation::euler`] with agents held still: agent `i` (0-based) has `u_i = 0` in step
    /// `k` whenever `held(k, i)`. This is what a runtime computes when an agent's command is
    /// missing; the held agent's step still adds `dt * 0`, as such a runtime's step does.
    pub fn euler_with(
        &self,
        p0: &[Vector2<f64>],
        dt: f64,
        steps: u64,
        mut held: impl FnMut(u64, usize) -> bool,
    ) -> Vec<Vector2<f64>> {
        // The laws for the step integrated here, whatever step the formation was built for:
        // the secant's landing point depends on it.
        let laws: Vec<AgentLaw> = (0..self.n()).map(|i| self.agent_law_at(i, dt)).collect();
        let mut p = p0.to_vec();
        let mut u = vec![Vector2::zeros(); p.len()];
        let mut nbr = [Vector2::zeros(); 2];
        for k in 0..steps {
            let t = k as f64 * dt;
            for (law, u_i) in laws.iter().zip(u.iter_mut()) {
                if held(k, law.id()) {
                    *u_i = Vector2::zeros();
                    continue;
                }
                for (slot, &j) in nbr.iter_mut().zip(law.neighbors()) {
                    *slot = p[j];
                }
                *u_i = law.command(t, p[law.id()], &nbr[..law.neighbors().len()]);
            }
            for (p_i, u_i) in p.iter_mut().zip(&u) {
                *p_i += dt * u_i;
            }
        }
        p
    }
}

/// One tree link seen from an agent: the neighbour and `tau(g_{neighbor -> self})`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Link {
    neighbor: usize,
    tau_from_neighbor: Matrix2<f64>,
}

/// What the maneuver law of an agent knows beyond the static law: the reference and how it
/// is followed.
#[derive(Debug, Clone)]
struct Maneuver {
    reference: Reference,
    anchor: ManeuverAnchor,
    feedforward: ManeuverFeedforward,
    /// The step a secant command lands over.
    dt: f64,
}

/// What agent `i` needs to compute its command, and nothing more.
///
/// Built once at start-up; [`AgentLaw::command`] allocates nothing and reads only the agent's
/// own and its neighbours' positions.
#[derive(Debug, Clone)]
pub struct AgentLaw {
    id: usize,
    law: Law,
    links: Vec<Link>,
    neighbors: Vec<usize>,
    /// `I - tau_l` if this agent leads an anchored law.
    anchor: Option<Matrix2<f64>>,
    maneuver: Option<Maneuver>,
}

impl AgentLaw {
    /// This agent's 0-based label.
    pub fn id(&self) -> usize {
        self.id
    }

    pub fn law(&self) -> Law {
        self.law
    }

    /// The 0-based labels of this agent's tree neighbours (one or two), in the order
    /// [`AgentLaw::command`] expects their positions.
    pub fn neighbors(&self) -> &[usize] {
        &self.neighbors
    }

    /// True if this agent carries the anchor term.
    pub fn leads(&self) -> bool {
        self.anchor.is_some()
    }

    /// The velocity command `u_i` at time `t` from the agent's own position and its neighbours'
    /// positions (in the order of [`AgentLaw::neighbors`]).
    ///
    /// Static laws: `u_i = sum_j (tau(g_ji) p_j - p_i) - (I - tau_l) p_i [leader]`.
    /// Maneuver, tangent: the same on `c = p - r(t)` with every `tau` turned by `R(theta(t))`,
    /// plus the feed-forward `v(t) + (omega(t) J + alpha(t)) c_i`. Maneuver, secant: the static
    /// law's step on the moving-frame coordinates `zeta`, carried to where the reference is one
    /// step later (`t` is a tick's time `k dt`).
    pub fn command(
        &self,
        t: f64,
        p_self: Vector2<f64>,
        p_neighbors: &[Vector2<f64>],
    ) -> Vector2<f64> {
        match &self.maneuver {
            None => {
                let mut u = Vector2::zeros();
                for (link, p_j) in self.links.iter().zip(p_neighbors) {
                    u += link.tau_from_neighbor * p_j - p_self;
                }
                if let Some(a) = self.anchor {
                    u -= a * p_self;
                }
                u
            }
            Some(m) => match m.feedforward {
                ManeuverFeedforward::Tangent => self.tangent(m, t, p_self, p_neighbors),
                ManeuverFeedforward::Secant => self.secant(m, t, p_self, p_neighbors),
            },
        }
    }

    fn tangent(
        &self,
        m: &Maneuver,
        t: f64,
        p_self: Vector2<f64>,
        p_neighbors: &[Vector2<f64>],
    ) -> Vector2<f64> {
        let chi = m.reference.at(t);
        let world_from_formation = chi.world_from_formation_rotation();
        let c_self = p_self - chi.r;
        let mut u = Vector2::zeros();
        for (link, p_j) in self.links.iter().zip(p_neighbors) {
            let tau_in_world =
                world_from_formation * link.tau_from_neighbor * world_from_formation.transpose();
            u += tau_in_world * (p_j - chi.r) - c_self;
        }
        if let Some(a) = self.anchor {
            let a_in_world = match m.anchor {
                ManeuverAnchor::Rotated => {
                    world_from_formation * a * world_from_formation.transpose()
                }
                ManeuverAnchor::Fixed => a,
                ManeuverAnchor::None => Matrix2::zeros(),
            };
            u -= a_in_world * c_self;
        }
        u + chi.v + (chi.omega * j_matrix() + chi.alpha * Matrix2::identity()) * c_self
    }

    fn secant(
        &self,
        m: &Maneuver,
        t: f64,
        p_self: Vector2<f64>,
        p_neighbors: &[Vector2<f64>],
    ) -> Vector2<f64> {
        let dt = m.dt;
        let now = m.reference.at(t);
        // The next tick's time as the runtime computes it, `(k + 1) dt`, not `t + dt`: the
        // landing point is then on the reference at exactly the time it is measured against.
        let next = m.reference.at(((t / dt).round() + 1.0) * dt);
        let zeta_self = now.formation_from_world(p_self);
        let mut step = Vector2::zeros();
        for (link, p_j) in self.links.iter().zip(p_neighbors) {
            step += link.tau_from_neighbor * now.formation_from_world(*p_j) - zeta_self;
        }
        if let Some(a) = self.anchor {
            // In the moving frame the rotated anchor is the static one; a fixed world anchor
            // turns against the formation.
            let a_in_formation = match m.anchor {
                ManeuverAnchor::Rotated => a,
                ManeuverAnchor::Fixed => {
                    let world_from_formation = now.world_from_formation_rotation();
                    world_from_formation.transpose() * a * world_from_formation
                }
                ManeuverAnchor::None => Matrix2::zeros(),
            };
            step -= a_in_formation * zeta_self;
        }
        let zeta_next = zeta_self + dt * step;
        let landing = next.r + next.s * (next.world_from_formation_rotation() * zeta_next);
        (landing - p_self) / dt
    }
}
