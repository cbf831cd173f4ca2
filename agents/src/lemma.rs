//! Lemma 1 of the paper, corrected.
//!
//! With x = (L+B)⁻¹1 and y = (L+B)⁻ᵀ1, the standard choice (Lewis et al.,
//! *Cooperative Control of Multi-Agent Systems*, ch. 4) is P = diag(y_i/x_i),
//! which makes P(L+B) + (L+B)ᵀP positive definite. The paper's
//! P = diag(x_i/y_i) is not guaranteed to; both are reported so a reader can
//! see the difference on their graph.

use nalgebra::{DMatrix, DVector, SymmetricEigen};

use crate::graph::Graph;
use crate::math::Real;

/// Lemma 1 quantities of a graph.
#[derive(Debug, Clone, PartialEq)]
pub struct Lemma1 {
    /// x = (L+B)⁻¹1.
    pub x: Vec<Real>,
    /// y = (L+B)⁻ᵀ1.
    pub y: Vec<Real>,
    /// Diagonal of P = diag(y_i/x_i).
    pub p: Vec<Real>,
    /// Eigenvalues of P(L+B) + (L+B)ᵀP, ascending.
    pub eigenvalues: Vec<Real>,
    /// Eigenvalues with the paper's P = diag(x_i/y_i), ascending.
    pub paper_eigenvalues: Vec<Real>,
}

impl Lemma1 {
    /// Whether P(L+B) + (L+B)ᵀP > 0 with the corrected P.
    pub fn positive_definite(&self) -> bool {
        self.eigenvalues.first().is_some_and(|&e| e > 0.0)
    }
}

/// Computes Lemma 1's quantities; `None` if L+B is singular (cannot happen for
/// a validated [`Graph`], whose L+B is upper triangular with d_i + b_i > 0).
pub fn lemma1(graph: &Graph) -> Option<Lemma1> {
    let n = graph.agents();
    let rows = graph.laplacian_plus_pinning();
    let lb = DMatrix::from_fn(n, n, |i, j| rows[i][j]);
    let ones = DVector::from_element(n, 1.0);
    let lu = lb.clone().lu();
    let x = lu.solve(&ones)?;
    let y = lb.transpose().lu().solve(&ones)?;
    let eig = |p: &DVector<Real>| {
        let pd = DMatrix::from_diagonal(p);
        let q = &pd * &lb + lb.transpose() * &pd;
        let mut e: Vec<Real> = SymmetricEigen::new(q).eigenvalues.iter().copied().collect();
        e.sort_by(Real::total_cmp);
        e
    };
    let p = y.component_div(&x);
    let paper_p = x.component_div(&y);
    Some(Lemma1 {
        x: x.iter().copied().collect(),
        y: y.iter().copied().collect(),
        p: p.iter().copied().collect(),
        eigenvalues: eig(&p),
        paper_eigenvalues: eig(&paper_p),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_graph_lemma1() {
        let g = Graph::new(&[vec![0.0, 1.0], vec![0.0, 0.0]], &[0.0, 1.0]).expect("graph");
        let l = lemma1(&g).expect("nonsingular");
        // L+B = [[1,-1],[0,1]]: x = (2, 1), y = (1, 2), P = diag(1/2, 2).
        assert_eq!(l.x, vec![2.0, 1.0]);
        assert_eq!(l.y, vec![1.0, 2.0]);
        assert_eq!(l.p, vec![0.5, 2.0]);
        assert!(l.positive_definite(), "{l:?}");
    }

    #[test]
    fn corrected_p_is_positive_definite_on_a_chain_where_the_papers_is_not() {
        // Chain of 4: agent i listens to i+1, agent 4 pinned.
        let n = 4;
        let adjacency: Vec<Vec<Real>> = (0..n)
            .map(|i| (0..n).map(|j| if j == i + 1 { 1.0 } else { 0.0 }).collect())
            .collect();
        let mut pinning = vec![0.0; n];
        pinning[n - 1] = 1.0;
        let g = Graph::new(&adjacency, &pinning).expect("chain");
        let l = lemma1(&g).expect("nonsingular");
        assert!(l.positive_definite(), "{:?}", l.eigenvalues);
        assert!(l.paper_eigenvalues[0] <= 0.0, "{:?}", l.paper_eigenvalues);
    }
}
