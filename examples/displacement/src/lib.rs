//! Displacement-based consensus: every agent steers so that the offsets `p_i - d_i` agree,
//! where `d_i` is vertex `i` of a regular polygon of radius `radius` about the origin:
//!
//! `u_i = gain * sum_j ((p_j - d_j) - (p_i - d_i))` over the neighbours `j` it reads.
//!
//! On any connected neighbourhood (`tree`, `cycle`, `all`) the swarm converges to the polygon,
//! translated to the mean of the offsets it started with. Not the paper's law: no symmetry
//! group, no leader, and it reads as many neighbours as the run gives it.

use agent::{Controller, ControllerError, Observation, Params, Run, toml};

/// The law, with its gains from the scenario's `[controller] params` (`gain`, `radius`).
#[derive(Debug, Clone, PartialEq)]
pub struct Displacement {
    pub gain: f64,
    pub radius: f64,
    /// `d_j` of every agent, indexed 0-based (made at `init`).
    targets: Vec<[f64; 2]>,
}

impl Default for Displacement {
    fn default() -> Self {
        Self {
            gain: 1.0,
            radius: 5.0,
            targets: Vec::new(),
        }
    }
}

/// A number in `params`, or `default` when it is not there.
fn number(params: &Params, key: &str, default: f64) -> Result<f64, ControllerError> {
    match params.get(key) {
        None => Ok(default),
        Some(toml::Value::Float(x)) => Ok(*x),
        Some(toml::Value::Integer(x)) => Ok(*x as f64),
        Some(other) => Err(ControllerError::BadParams(format!(
            "`{key}` must be a number, got {other}"
        ))),
    }
}

impl Controller for Displacement {
    fn init(&mut self, run: &Run<'_>) -> Result<(), ControllerError> {
        self.gain = number(run.params, "gain", self.gain)?;
        self.radius = number(run.params, "radius", self.radius)?;
        let n = run.n;
        self.targets = (0..n)
            .map(|i| {
                let angle = std::f64::consts::TAU * i as f64 / n as f64;
                [self.radius * angle.cos(), self.radius * angle.sin()]
            })
            .collect();
        Ok(())
    }

    fn step(&mut self, obs: &Observation<'_>) -> Result<[f64; 2], ControllerError> {
        let d_i = self.targets[obs.id - 1];
        let mut u = [0.0; 2];
        for (&j, p_j) in obs.neighbour_ids.iter().zip(obs.neighbours) {
            let d_j = self.targets[j - 1];
            for axis in 0..2 {
                u[axis] += (p_j[axis] - d_j[axis]) - (obs.position[axis] - d_i[axis]);
            }
        }
        Ok([self.gain * u[0], self.gain * u[1]])
    }
}
