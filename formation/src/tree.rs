//! The interaction tree: the cycle graph C_n with one edge removed, a path of `n - 1` links.

use thiserror::Error;

/// One link of the interaction tree between labels `i` and `j = i + 1 (mod n)`, 0-based.
///
/// The link enforces `p_i = tau(g_ji) p_j`, where `g_ji` maps `j -> i`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Edge {
    pub i: usize,
    pub j: usize,
}

/// Why a removed edge does not define an interaction tree.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum TreeError {
    #[error(
        "[{0}, {1}] is not an edge of C_{2}: its ends must be neighbours on the cycle, in 1..={2}"
    )]
    NotACycleEdge(usize, usize, usize),
}

/// C_n minus one edge: a path through all `n` agents.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InteractionTree {
    n: usize,
    /// Links in path order, from one end of the path to the other.
    edges: Vec<Edge>,
    /// Path order of the labels: `path[0]` and `path[n-1]` are the two ends.
    path: Vec<usize>,
}

impl InteractionTree {
    /// The tree left after removing the cycle edge between the 1-based labels `a` and `b`.
    pub fn without_edge(n: usize, a: usize, b: usize) -> Result<Self, TreeError> {
        let not_edge = TreeError::NotACycleEdge(a, b, n);
        if a == 0 || b == 0 || a > n || b > n || a == b {
            return Err(not_edge);
        }
        let (a0, b0) = (a - 1, b - 1);
        // Orient the removed edge as (lo, lo + 1 mod n).
        let lo = if (a0 + 1) % n == b0 {
            a0
        } else if (b0 + 1) % n == a0 {
            b0
        } else {
            return Err(not_edge);
        };
        let start = (lo + 1) % n;
        let path: Vec<usize> = (0..n).map(|k| (start + k) % n).collect();
        let edges = path.windows(2).map(|w| Edge { i: w[0], j: w[1] }).collect();
        Ok(Self { n, edges, path })
    }

    /// Number of agents.
    pub fn n(&self) -> usize {
        self.n
    }

    /// The `n - 1` links, in path order.
    pub fn edges(&self) -> &[Edge] {
        &self.edges
    }

    /// The labels in path order.
    pub fn path(&self) -> &[usize] {
        &self.path
    }

    /// Position of label `i` along the path (0 and `n - 1` are the ends).
    pub fn path_index(&self, i: usize) -> usize {
        (i + self.n - self.path[0]) % self.n
    }

    /// Degree of label `i` in the tree (1 at the path's ends, 2 inside).
    pub fn degree(&self, i: usize) -> usize {
        let k = self.path_index(i);
        if k == 0 || k == self.n - 1 { 1 } else { 2 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_tree_is_the_path_one_to_n() {
        let t = InteractionTree::without_edge(6, 6, 1).unwrap();
        assert_eq!(t.path(), &[0, 1, 2, 3, 4, 5]);
        assert_eq!(t.edges().len(), 5);
        assert_eq!(t.edges()[0], Edge { i: 0, j: 1 });
    }

    #[test]
    fn removed_edge_order_does_not_matter() {
        let a = InteractionTree::without_edge(5, 2, 3).unwrap();
        let b = InteractionTree::without_edge(5, 3, 2).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.path(), &[2, 3, 4, 0, 1]);
    }

    #[test]
    fn non_edges_are_rejected() {
        assert!(InteractionTree::without_edge(6, 1, 3).is_err());
        assert!(InteractionTree::without_edge(6, 0, 1).is_err());
        assert!(InteractionTree::without_edge(6, 6, 7).is_err());
        assert!(InteractionTree::without_edge(6, 2, 2).is_err());
    }
}
