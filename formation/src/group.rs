//! The dihedral group C_nv acting on the agents' labels and, through `tau`, on the plane.

use crate::geometry::{Polygon, reflection_across, rotation};
use nalgebra::Matrix2;
use std::f64::consts::PI;

/// An element of C_nv, indexed the way the scenario conventions define it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DihedralElement {
    /// `r_k`: maps label `i -> i + k (mod n)`.
    Rotation(usize),
    /// `s_k`: maps label `i -> k - i (mod n)`.
    Reflection(usize),
}

impl DihedralElement {
    /// All `2n` elements of C_nv.
    pub fn all(n: usize) -> impl Iterator<Item = DihedralElement> {
        (0..n)
            .map(DihedralElement::Rotation)
            .chain((0..n).map(DihedralElement::Reflection))
    }

    /// The image of label `i` (0-based) under this element.
    pub fn act(self, i: usize, n: usize) -> usize {
        match self {
            DihedralElement::Rotation(k) => (i + k) % n,
            DihedralElement::Reflection(k) => (k % n + n - i % n) % n,
        }
    }

    /// The orthogonal representation `tau(g)` on the plane, with `tau(g) x_i = x_{g(i)}`.
    pub fn tau(self, polygon: &Polygon) -> Matrix2<f64> {
        let o = polygon.orientation.sign();
        let n = polygon.n as f64;
        match self {
            DihedralElement::Rotation(k) => rotation(o * 2.0 * PI * k as f64 / n),
            DihedralElement::Reflection(k) => {
                reflection_across(polygon.phi0 + o * PI * k as f64 / n)
            }
        }
    }

    /// The rotation mapping label `from` to label `to`.
    pub fn rotation_between(from: usize, to: usize, n: usize) -> DihedralElement {
        DihedralElement::Rotation((to + n - from % n) % n)
    }

    /// The reflection swapping labels `a` and `b`.
    pub fn reflection_swapping(a: usize, b: usize, n: usize) -> DihedralElement {
        DihedralElement::Reflection((a + b) % n)
    }

    /// Composition `self ∘ other` (apply `other` first).
    pub fn compose(self, other: DihedralElement, n: usize) -> DihedralElement {
        use DihedralElement::{Reflection, Rotation};
        match (self, other) {
            (Rotation(a), Rotation(b)) => Rotation((a + b) % n),
            // r_a(s_b(i)) = b - i + a
            (Rotation(a), Reflection(b)) => Reflection((a + b) % n),
            // s_a(r_b(i)) = a - i - b
            (Reflection(a), Rotation(b)) => Reflection((a + n - b % n) % n),
            // s_a(s_b(i)) = a - b + i
            (Reflection(a), Reflection(b)) => Rotation((a + n - b % n) % n),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Orientation;

    fn polygons() -> Vec<Polygon> {
        let mut out = Vec::new();
        for n in [3, 4, 5, 6, 7, 12] {
            for orientation in [Orientation::Ccw, Orientation::Cw] {
                out.push(Polygon {
                    n,
                    phi0: 0.3,
                    orientation,
                });
            }
        }
        out
    }

    #[test]
    fn tau_maps_vertices_to_their_images() {
        for p in polygons() {
            for g in DihedralElement::all(p.n) {
                for i in 0..p.n {
                    let err = (g.tau(&p) * p.vertex(i) - p.vertex(g.act(i, p.n))).norm();
                    assert!(err < 1e-12, "{g:?} n={} i={i}: {err}", p.n);
                }
            }
        }
    }

    #[test]
    fn tau_is_a_homomorphism() {
        for p in polygons() {
            for g in DihedralElement::all(p.n) {
                for h in DihedralElement::all(p.n) {
                    let gh = g.compose(h, p.n);
                    for i in 0..p.n {
                        assert_eq!(gh.act(i, p.n), g.act(h.act(i, p.n), p.n));
                    }
                    assert!((gh.tau(&p) - g.tau(&p) * h.tau(&p)).norm() < 1e-12);
                }
            }
        }
    }
}
