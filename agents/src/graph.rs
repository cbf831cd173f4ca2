//! The communication graph: adjacency A (agent i listens to agent j when
//! a_ij > 0) and pinning b (agent i listens to the leader when b_i > 0).
//!
//! The paper's "directed tree, strongly connected, irreducible,
//! upper-triangular" is self-contradictory; Armada accepts any DAG rooted at
//! the leader in which every agent is reachable from the leader and the
//! agents are numbered so that L+B is upper triangular (agent i listens only
//! to agents j > i). Agents are numbered 1..=N in messages and errors.

use crate::math::Real;

/// Why a graph was rejected. Agent numbers are 1-based.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GraphError {
    #[error("graph has no agents")]
    Empty,
    #[error("adjacency row of agent {agent} has {got} entries, expected {expected}")]
    RowLength {
        agent: usize,
        got: usize,
        expected: usize,
    },
    #[error("pinning has {got} entries, expected one per agent ({expected})")]
    PinningLength { got: usize, expected: usize },
    #[error("adjacency weight a[{agent}][{neighbour}] must be finite and >= 0, got {value}")]
    InvalidWeight {
        agent: usize,
        neighbour: usize,
        value: Real,
    },
    #[error("pinning b[{agent}] must be finite and >= 0, got {value}")]
    InvalidPinning { agent: usize, value: Real },
    #[error("agent {agent} listens to itself (a[{agent}][{agent}] != 0)")]
    SelfLoop { agent: usize },
    #[error("the graph has a cycle through agents {cycle:?}")]
    Cycle { cycle: Vec<usize> },
    #[error("agent {agent} cannot be reached from the leader")]
    Unreachable { agent: usize },
    #[error(
        "agent {agent} listens to agent {neighbour}: with this numbering L+B is not upper \
         triangular (every agent must listen only to higher-numbered agents; renumber)"
    )]
    NotUpperTriangular { agent: usize, neighbour: usize },
}

/// A validated communication graph.
#[derive(Debug, Clone, PartialEq)]
pub struct Graph {
    /// `in_neighbours[i]`: (neighbour index, a_ij), 0-based, sorted by index.
    in_neighbours: Vec<Vec<(usize, Real)>>,
    pinning: Vec<Real>,
}

impl Graph {
    /// Validates the adjacency (row i: whom agent i+1 listens to) and pinning.
    pub fn new(adjacency: &[Vec<Real>], pinning: &[Real]) -> Result<Self, GraphError> {
        let n = adjacency.len();
        if n == 0 {
            return Err(GraphError::Empty);
        }
        if pinning.len() != n {
            return Err(GraphError::PinningLength {
                got: pinning.len(),
                expected: n,
            });
        }
        let mut in_neighbours = vec![Vec::new(); n];
        for (i, row) in adjacency.iter().enumerate() {
            if row.len() != n {
                return Err(GraphError::RowLength {
                    agent: i + 1,
                    got: row.len(),
                    expected: n,
                });
            }
            for (j, &a) in row.iter().enumerate() {
                if !a.is_finite() || a < 0.0 {
                    return Err(GraphError::InvalidWeight {
                        agent: i + 1,
                        neighbour: j + 1,
                        value: a,
                    });
                }
                if a > 0.0 {
                    if i == j {
                        return Err(GraphError::SelfLoop { agent: i + 1 });
                    }
                    in_neighbours[i].push((j, a));
                }
            }
        }
        for (i, &b) in pinning.iter().enumerate() {
            if !b.is_finite() || b < 0.0 {
                return Err(GraphError::InvalidPinning {
                    agent: i + 1,
                    value: b,
                });
            }
        }
        if let Some(cycle) = find_cycle(&in_neighbours) {
            return Err(GraphError::Cycle {
                cycle: cycle.iter().map(|i| i + 1).collect(),
            });
        }
        // Reachability from the leader: information flows j -> i when i listens to j.
        let mut reached: Vec<bool> = pinning.iter().map(|&b| b > 0.0).collect();
        let mut changed = true;
        while changed {
            changed = false;
            for i in 0..n {
                if !reached[i] && in_neighbours[i].iter().any(|&(j, _)| reached[j]) {
                    reached[i] = true;
                    changed = true;
                }
            }
        }
        if let Some(i) = reached.iter().position(|r| !r) {
            return Err(GraphError::Unreachable { agent: i + 1 });
        }
        for (i, row) in in_neighbours.iter().enumerate() {
            if let Some(&(j, _)) = row.iter().find(|&&(j, _)| j < i) {
                return Err(GraphError::NotUpperTriangular {
                    agent: i + 1,
                    neighbour: j + 1,
                });
            }
        }
        Ok(Self {
            in_neighbours,
            pinning: pinning.to_vec(),
        })
    }

    /// Number of agents N.
    pub fn agents(&self) -> usize {
        self.pinning.len()
    }

    /// In-neighbours of agent `i` (0-based) with their weights a_ij.
    pub fn in_neighbours(&self, i: usize) -> &[(usize, Real)] {
        &self.in_neighbours[i]
    }

    /// Out-neighbours of agent `j` (0-based): the agents that listen to it.
    pub fn out_neighbours(&self, j: usize) -> impl Iterator<Item = usize> + '_ {
        (0..self.agents()).filter(move |&i| self.in_neighbours[i].iter().any(|&(k, _)| k == j))
    }

    /// Pinning gain b_i of agent `i` (0-based).
    pub fn pinning(&self, i: usize) -> Real {
        self.pinning[i]
    }

    /// In-degree d_i = Σ_j a_ij.
    pub fn in_degree(&self, i: usize) -> Real {
        self.in_neighbours[i].iter().map(|&(_, a)| a).sum()
    }

    /// Computation order (0-based): every agent after all its in-neighbours.
    /// With L+B upper triangular that is N-1 down to 0 (the back-substitution
    /// of eq. 42).
    pub fn topological_order(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.agents()).rev()
    }

    /// L+B as a dense row-major N×N matrix.
    pub fn laplacian_plus_pinning(&self) -> Vec<Vec<Real>> {
        let n = self.agents();
        let mut m = vec![vec![0.0; n]; n];
        for (i, row) in m.iter_mut().enumerate() {
            row[i] = self.in_degree(i) + self.pinning[i];
            for &(j, a) in &self.in_neighbours[i] {
                row[j] -= a;
            }
        }
        m
    }
}

/// A cycle (0-based agent indices, in listening order) if there is one.
fn find_cycle(in_neighbours: &[Vec<(usize, Real)>]) -> Option<Vec<usize>> {
    #[derive(Clone, Copy, PartialEq)]
    enum Mark {
        New,
        Open,
        Done,
    }
    fn visit(
        i: usize,
        g: &[Vec<(usize, Real)>],
        mark: &mut [Mark],
        path: &mut Vec<usize>,
    ) -> Option<Vec<usize>> {
        mark[i] = Mark::Open;
        path.push(i);
        for &(j, _) in &g[i] {
            match mark[j] {
                Mark::Open => {
                    let start = path.iter().position(|&p| p == j).unwrap_or(0);
                    return Some(path[start..].to_vec());
                }
                Mark::New => {
                    if let Some(c) = visit(j, g, mark, path) {
                        return Some(c);
                    }
                }
                Mark::Done => {}
            }
        }
        path.pop();
        mark[i] = Mark::Done;
        None
    }
    let mut mark = vec![Mark::New; in_neighbours.len()];
    let mut path = Vec::new();
    (0..in_neighbours.len()).find_map(|i| {
        if mark[i] == Mark::New {
            visit(i, in_neighbours, &mut mark, &mut path)
        } else {
            None
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> Graph {
        Graph::new(&[vec![0.0, 1.0], vec![0.0, 0.0]], &[0.0, 1.0]).expect("paper graph")
    }

    #[test]
    fn paper_graph_is_accepted_and_matches_l_plus_b() {
        let g = paper();
        assert_eq!(
            g.laplacian_plus_pinning(),
            vec![vec![1.0, -1.0], vec![0.0, 1.0]]
        );
        assert_eq!(g.topological_order().collect::<Vec<_>>(), vec![1, 0]);
        assert_eq!(g.out_neighbours(1).collect::<Vec<_>>(), vec![0]);
    }

    #[test]
    fn cycle_is_rejected_naming_agents() {
        let e = Graph::new(&[vec![0.0, 1.0], vec![1.0, 0.0]], &[0.0, 1.0]).unwrap_err();
        assert!(matches!(e, GraphError::Cycle { .. }), "{e}");
        assert!(e.to_string().contains('1') && e.to_string().contains('2'));
    }

    #[test]
    fn unreachable_agent_is_named() {
        let e = Graph::new(&[vec![0.0, 0.0], vec![0.0, 0.0]], &[0.0, 1.0]).unwrap_err();
        assert_eq!(e, GraphError::Unreachable { agent: 1 });
    }

    #[test]
    fn lower_triangular_numbering_is_rejected() {
        let e = Graph::new(&[vec![0.0, 0.0], vec![1.0, 0.0]], &[1.0, 0.0]).unwrap_err();
        assert_eq!(
            e,
            GraphError::NotUpperTriangular {
                agent: 2,
                neighbour: 1
            }
        );
    }

    #[test]
    fn bad_weights_are_named() {
        let e = Graph::new(&[vec![0.0, f64::NAN], vec![0.0, 0.0]], &[0.0, 1.0]).unwrap_err();
        assert!(matches!(
            e,
            GraphError::InvalidWeight {
                agent: 1,
                neighbour: 2,
                ..
            }
        ));
        let e = Graph::new(&[vec![0.0, 1.0], vec![0.0, 0.0]], &[0.0, -1.0]).unwrap_err();
        assert!(matches!(e, GraphError::InvalidPinning { agent: 2, .. }));
    }
}
