//! Symmetry residuals of a configuration.

use nalgebra::{Matrix2, Vector2};
use serde::Serialize;

use crate::group::DihedralElement;
use crate::law::Formation;

/// How far a configuration is from the symmetries the law enforces and from full C_nv.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct Symmetry {
    /// Max over tree links of `|p_i - tau(g_ji) p_j|` with the law's `tau`.
    pub edge_max: f64,
    /// Max over agents of `|p_i - tau_i p_i|`, `tau_i` the mirror through `x_i`.
    pub self_max: f64,
    /// Max over the `2n` elements `g` of C_nv and agents `i` of `|tau(g) p_i - p_g(i)|`.
    pub cnv_full: f64,
}

/// Precomputed `tau`s for measuring [`Symmetry`] of many configurations of one formation.
#[derive(Debug, Clone)]
pub struct SymmetryMeter {
    n: usize,
    edges: Vec<(usize, usize, Matrix2<f64>)>,
    self_reflections: Vec<Matrix2<f64>>,
    group: Vec<(DihedralElement, Matrix2<f64>)>,
}

impl SymmetryMeter {
    pub fn new(formation: &Formation) -> Self {
        let polygon = formation.polygon();
        let n = formation.n();
        Self {
            n,
            edges: formation
                .tree()
                .edges()
                .iter()
                .zip(formation.edge_taus())
                .map(|(e, tau)| (e.i, e.j, *tau))
                .collect(),
            self_reflections: (0..n).map(|i| polygon.self_reflection(i)).collect(),
            group: DihedralElement::all(n)
                .map(|g| (g, g.tau(polygon)))
                .collect(),
        }
    }

    /// The residuals of `p` (one position per agent). `cnv_full` costs `O(n^2)`.
    pub fn measure(&self, p: &[Vector2<f64>]) -> Symmetry {
        let edge_max = self
            .edges
            .iter()
            .map(|(i, j, tau)| (p[*i] - tau * p[*j]).norm())
            .fold(0.0, f64::max);
        let self_max = self
            .self_reflections
            .iter()
            .zip(p)
            .map(|(tau, p_i)| (p_i - tau * p_i).norm())
            .fold(0.0, f64::max);
        let mut cnv_full: f64 = 0.0;
        for (g, tau) in &self.group {
            for (i, p_i) in p.iter().enumerate() {
                cnv_full = cnv_full.max((tau * p_i - p[g.act(i, self.n)]).norm());
            }
        }
        Symmetry {
            edge_max,
            self_max,
            cnv_full,
        }
    }
}
