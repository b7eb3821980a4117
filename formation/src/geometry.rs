//! The reference polygon of C_nv and the planar isometries that act on it.
//!
//! Vertex `i` (0-based here, 1-based in scenarios and reports) sits at angle
//! `phi0 + o * 2*pi*i/n` with `o = +1` for counter-clockwise numbering and `-1` for clockwise
//! numbering (the paper's figures number clockwise).

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Direction in which agents are numbered around the reference polygon.
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Orientation {
    /// Counter-clockwise numbering (`o = +1`).
    #[default]
    Ccw,
    /// Clockwise numbering (`o = -1`), as in the paper's figures.
    Cw,
}

impl Orientation {
    /// The sign `o` of the numbering direction.
    pub fn sign(self) -> f64 {
        match self {
            Orientation::Ccw => 1.0,
            Orientation::Cw => -1.0,
        }
    }
}

/// Rotation by `angle` radians (counter-clockwise positive).
pub fn rotation(angle: f64) -> Matrix2<f64> {
    let (s, c) = angle.sin_cos();
    Matrix2::new(c, -s, s, c)
}

/// Reflection across the line through the origin at angle `angle`.
///
/// This is the Householder matrix `I - 2 n n^T` of the line's unit normal `n`.
pub fn reflection_across(angle: f64) -> Matrix2<f64> {
    let (s, c) = (2.0 * angle).sin_cos();
    Matrix2::new(c, s, s, -c)
}

/// The 90-degree rotation generator `J = [[0, -1], [1, 0]]`.
pub fn j_matrix() -> Matrix2<f64> {
    Matrix2::new(0.0, -1.0, 1.0, 0.0)
}

/// The regular reference polygon whose vertex directions define C_nv.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Polygon {
    /// Number of vertices (agents).
    pub n: usize,
    /// Angle of vertex 1, radians.
    pub phi0: f64,
    /// Numbering direction.
    pub orientation: Orientation,
}

impl Polygon {
    /// Angle of vertex `i` (0-based).
    pub fn vertex_angle(&self, i: usize) -> f64 {
        self.phi0 + self.orientation.sign() * 2.0 * PI * (i as f64) / (self.n as f64)
    }

    /// Unit vector `x_i` of vertex `i` (0-based).
    pub fn vertex(&self, i: usize) -> Vector2<f64> {
        let (s, c) = self.vertex_angle(i).sin_cos();
        Vector2::new(c, s)
    }

    /// The self-reflection `tau_i` of vertex `i`: the mirror through the origin and `x_i`.
    pub fn self_reflection(&self, i: usize) -> Matrix2<f64> {
        reflection_across(self.vertex_angle(i))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reflection_is_an_involution_with_determinant_minus_one() {
        for k in 0..12 {
            let h = reflection_across(0.37 * k as f64);
            assert!((h * h - Matrix2::identity()).norm() < 1e-14);
            assert!((h.determinant() + 1.0).abs() < 1e-14);
        }
    }

    #[test]
    fn reflection_fixes_its_line() {
        let a = 0.7_f64;
        let on_line = Vector2::new(a.cos(), a.sin());
        assert!((reflection_across(a) * on_line - on_line).norm() < 1e-15);
    }
}
