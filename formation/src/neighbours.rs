//! Whose positions an agent reads: its neighbours on the interaction tree (the paper's),
//! on the whole cycle, or every other agent.

use serde::{Deserialize, Serialize};

use crate::law::Formation;

/// The neighbourhood an agent reads off the state board, besides its own position.
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Neighbours {
    /// The tree's: C_n minus `removed_edge` (one or two neighbours), as the paper's laws need.
    #[default]
    Tree,
    /// Both neighbours on the cycle C_n.
    Cycle,
    /// Every other agent.
    All,
}

impl Neighbours {
    /// The name used in scenarios and reports.
    pub fn name(self) -> &'static str {
        match self {
            Neighbours::Tree => "tree",
            Neighbours::Cycle => "cycle",
            Neighbours::All => "all",
        }
    }

    /// True for the paper's neighbourhood, the default.
    pub fn is_tree(&self) -> bool {
        *self == Neighbours::Tree
    }

    /// The 0-based labels agent `i` (0-based) of `formation` reads, in the order its
    /// controller sees them: the tree's in the order of [`crate::AgentLaw::neighbors`]; the
    /// cycle's as `i - 1`, `i + 1` (mod n); all others in increasing order.
    pub fn of(self, formation: &Formation, i: usize) -> Vec<usize> {
        let n = formation.n();
        match self {
            Neighbours::Tree => formation.agent_law(i).neighbors().to_vec(),
            Neighbours::Cycle => {
                let (before, after) = ((i + n - 1) % n, (i + 1) % n);
                if before == after {
                    vec![before]
                } else {
                    vec![before, after]
                }
            }
            Neighbours::All => (0..n).filter(|&j| j != i).collect(),
        }
    }
}

impl std::fmt::Display for Neighbours {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::FormationSpec;

    fn formation(n: usize, removed: [usize; 2]) -> Formation {
        FormationSpec {
            n,
            removed_edge: Some(removed),
            ..FormationSpec::default()
        }
        .build()
        .expect("a valid spec")
        .formation
    }

    #[test]
    fn the_tree_leaves_out_the_removed_edge() {
        let f = formation(5, [5, 1]);
        assert_eq!(Neighbours::Tree.of(&f, 0), vec![1]);
        assert_eq!(Neighbours::Tree.of(&f, 4), vec![3]);
        let mut middle = Neighbours::Tree.of(&f, 2);
        middle.sort_unstable();
        assert_eq!(middle, vec![1, 3]);
        let f = formation(5, [2, 3]);
        let mut first = Neighbours::Tree.of(&f, 0);
        first.sort_unstable();
        assert_eq!(first, vec![1, 4]);
        assert_eq!(Neighbours::Tree.of(&f, 1), vec![0]);
    }

    #[test]
    fn the_cycle_and_all() {
        let f = formation(5, [5, 1]);
        assert_eq!(Neighbours::Cycle.of(&f, 0), vec![4, 1]);
        assert_eq!(Neighbours::Cycle.of(&f, 4), vec![3, 0]);
        assert_eq!(Neighbours::All.of(&f, 2), vec![0, 1, 3, 4]);
    }
}
