//! The paper's laws as controllers.

use formation::{AgentLaw, Vector2};

use crate::{Controller, ControllerError, Observation};

/// One of the paper's four laws ([`formation::AgentLaw`]) as a [`Controller`]. It reads the
/// tree's neighbours, in the order [`AgentLaw::neighbors`] gives them.
#[derive(Debug, Clone)]
pub struct Builtin {
    law: AgentLaw,
}

impl Builtin {
    pub fn new(law: AgentLaw) -> Self {
        Self { law }
    }

    pub fn law(&self) -> &AgentLaw {
        &self.law
    }
}

impl Controller for Builtin {
    fn step(&mut self, obs: &Observation<'_>) -> Result<[f64; 2], ControllerError> {
        let count = self.law.neighbors().len().min(2).min(obs.neighbours.len());
        let mut neighbours = [Vector2::zeros(); 2];
        for (slot, p) in neighbours.iter_mut().zip(obs.neighbours) {
            *slot = Vector2::from(*p);
        }
        let u = self
            .law
            .command(obs.t, Vector2::from(obs.position), &neighbours[..count]);
        Ok([u.x, u.y])
    }
}
