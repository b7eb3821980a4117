//! The maneuver reference `chi(t) = (r, theta, s)` known to all agents, in closed form.
//!
//! Either harmonic, `v(t) = v0 + v1 cos(nu t)` (likewise `omega`, `alpha`), integrated exactly:
//! `r = r0 + v0 t + v1 sin(nu t)/nu`, `theta = theta0 + omega0 t + omega1 sin(nu t)/nu`,
//! `s = s0 exp(alpha0 t + alpha1 sin(nu t)/nu)`; or a scripted list of segments with constant
//! `v`, `omega`, `alpha`, also integrated exactly. After the last segment the reference stops.

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use crate::geometry::rotation;

/// One piece of a scripted reference path: constant rates for `duration` seconds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Segment {
    /// Length of the segment in seconds (> 0).
    pub duration: f64,
    /// Translational velocity in the world frame.
    #[serde(default)]
    pub v: [f64; 2],
    /// Angular velocity, rad/s.
    #[serde(default)]
    pub omega: f64,
    /// Scaling rate, 1/s (`s' = alpha s`).
    #[serde(default)]
    pub alpha: f64,
}

/// The `[reference]` table of a scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Reference {
    pub r0: [f64; 2],
    pub v0: [f64; 2],
    pub v1: [f64; 2],
    pub theta0: f64,
    pub omega0: f64,
    pub omega1: f64,
    pub s0: f64,
    pub alpha0: f64,
    pub alpha1: f64,
    pub nu: f64,
    /// Scripted piecewise-constant path; when present it replaces the harmonic rates.
    pub segments: Vec<Segment>,
}

impl Default for Reference {
    fn default() -> Self {
        Self {
            r0: [0.0; 2],
            v0: [0.0; 2],
            v1: [0.0; 2],
            theta0: 0.0,
            omega0: 0.0,
            omega1: 0.0,
            s0: 1.0,
            alpha0: 0.0,
            alpha1: 0.0,
            nu: 1.0,
            segments: Vec::new(),
        }
    }
}

/// The reference and its rates at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceState {
    /// Translation `r(t)`: the formation's centre in the world frame.
    pub r: Vector2<f64>,
    /// Rotation angle `theta(t)`.
    pub theta: f64,
    /// Scale `s(t) > 0`.
    pub s: f64,
    /// `v(t) = r'(t)`.
    pub v: Vector2<f64>,
    /// `omega(t) = theta'(t)`.
    pub omega: f64,
    /// `alpha(t) = s'(t) / s(t)`.
    pub alpha: f64,
}

impl ReferenceState {
    /// `R(theta)`: rotates formation-frame directions into the world frame.
    pub fn world_from_formation_rotation(&self) -> Matrix2<f64> {
        rotation(self.theta)
    }

    /// The moving-frame coordinates `zeta = R(theta)^T (p - r) / s` of a world position.
    pub fn formation_from_world(&self, p_in_world: Vector2<f64>) -> Vector2<f64> {
        self.world_from_formation_rotation().transpose() * (p_in_world - self.r) / self.s
    }
}

/// `sin(nu t) / nu` and `cos(nu t)`, continuous at `nu = 0`.
fn harmonic(nu: f64, t: f64) -> (f64, f64) {
    if nu.abs() < 1e-300 {
        (t, 1.0)
    } else {
        ((nu * t).sin() / nu, (nu * t).cos())
    }
}

impl Reference {
    /// True if the harmonic rates are all zero (required when segments are scripted).
    pub fn harmonic_rates_are_zero(&self) -> bool {
        self.v0 == [0.0; 2]
            && self.v1 == [0.0; 2]
            && self.omega0 == 0.0
            && self.omega1 == 0.0
            && self.alpha0 == 0.0
            && self.alpha1 == 0.0
    }

    /// The reference at time `t >= 0`.
    pub fn at(&self, t: f64) -> ReferenceState {
        let r0 = Vector2::from(self.r0);
        if !self.segments.is_empty() {
            return self.scripted_at(t);
        }
        let (sn, cs) = harmonic(self.nu, t);
        let v0 = Vector2::from(self.v0);
        let v1 = Vector2::from(self.v1);
        ReferenceState {
            r: r0 + v0 * t + v1 * sn,
            theta: self.theta0 + self.omega0 * t + self.omega1 * sn,
            s: self.s0 * (self.alpha0 * t + self.alpha1 * sn).exp(),
            v: v0 + v1 * cs,
            omega: self.omega0 + self.omega1 * cs,
            alpha: self.alpha0 + self.alpha1 * cs,
        }
    }

    /// The rates' derivatives at `t`: `r''`, `omega'` and `alpha'` (zero inside a scripted
    /// segment; the steps between segments are not counted).
    pub fn rate_derivatives_at(&self, t: f64) -> (Vector2<f64>, f64, f64) {
        if !self.segments.is_empty() {
            return (Vector2::zeros(), 0.0, 0.0);
        }
        // d/dt cos(nu t) = -nu sin(nu t), continuous at nu = 0.
        let d = -self.nu * (self.nu * t).sin();
        (Vector2::from(self.v1) * d, self.omega1 * d, self.alpha1 * d)
    }

    fn scripted_at(&self, t: f64) -> ReferenceState {
        let mut r = Vector2::from(self.r0);
        let mut theta = self.theta0;
        let mut log_s = 0.0;
        let mut start = 0.0;
        for seg in &self.segments {
            let v = Vector2::from(seg.v);
            let end = start + seg.duration;
            if t < end {
                let tau = (t - start).max(0.0);
                return ReferenceState {
                    r: r + v * tau,
                    theta: theta + seg.omega * tau,
                    s: self.s0 * (log_s + seg.alpha * tau).exp(),
                    v,
                    omega: seg.omega,
                    alpha: seg.alpha,
                };
            }
            r += v * seg.duration;
            theta += seg.omega * seg.duration;
            log_s += seg.alpha * seg.duration;
            start = end;
        }
        ReferenceState {
            r,
            theta,
            s: self.s0 * log_s.exp(),
            v: Vector2::zeros(),
            omega: 0.0,
            alpha: 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn harmonic_reference_rates_are_the_derivatives() {
        let r = Reference {
            r0: [1.0, -0.5],
            v0: [0.5, 0.2],
            v1: [0.0, 0.3],
            theta0: 0.3,
            omega0: 0.1,
            omega1: 0.05,
            s0: 1.0,
            alpha0: 0.01,
            alpha1: 0.005,
            nu: 0.5,
            segments: vec![],
        };
        let h = 1e-5;
        for t in [0.0, 1.0, 7.3, 40.0] {
            let (a, b, m) = (r.at(t + h), r.at(t - h), r.at(t));
            assert!(((a.r - b.r) / (2.0 * h) - m.v).norm() < 1e-8);
            assert!(((a.theta - b.theta) / (2.0 * h) - m.omega).abs() < 1e-8);
            assert!(((a.s.ln() - b.s.ln()) / (2.0 * h) - m.alpha).abs() < 1e-8);
            let (acc, omega_dot, alpha_dot) = r.rate_derivatives_at(t);
            assert!(((a.v - b.v) / (2.0 * h) - acc).norm() < 1e-8);
            assert!(((a.omega - b.omega) / (2.0 * h) - omega_dot).abs() < 1e-8);
            assert!(((a.alpha - b.alpha) / (2.0 * h) - alpha_dot).abs() < 1e-8);
        }
    }

    #[test]
    fn zero_frequency_is_the_linear_limit() {
        let r = Reference {
            v1: [1.0, 0.0],
            nu: 0.0,
            ..Reference::default()
        };
        assert!((r.at(2.0).r - Vector2::new(2.0, 0.0)).norm() < 1e-15);
    }
}
