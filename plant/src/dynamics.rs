//! The joint-space dynamics `M(q) q̈ + C(q, q̇) q̇ + G(q) = τ` (eq. 2) for
//! given link masses, with `Ṁ` for the estimator's eq. (22).

use crate::geometry::Geometry;
use crate::kinematics::{Bias, Kinematics};
use crate::math::{Matrix, Vec2, Vector, cross};
use crate::planar2;

/// The model's terms at one state for one set of masses.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dynamics<const N: usize> {
    /// Mass matrix `M(q)` (kg·m²), symmetric positive definite.
    pub mass_matrix: Matrix<N>,
    /// Its time derivative `Ṁ(q, q̇)` (kg·m²/s); `Ṁ − 2C` is skew-symmetric.
    pub mass_matrix_dot: Matrix<N>,
    /// Coriolis and centrifugal torques `C(q, q̇) q̇` (N·m).
    pub coriolis: Vector<N>,
    /// Gravity torques `G(q)` (N·m).
    pub gravity: Vector<N>,
}

impl<const N: usize> Geometry<N> {
    /// `M`, `Ṁ`, `C q̇` and `G` at `q` (rad), `dq` (rad/s) for link `masses`
    /// (kg; any values, e.g. a unit vector `e_j` gives link j's term alone).
    ///
    /// The model is `Σ_j m_j · (link j's unit-mass term)`, where with the
    /// linear Jacobian `J_vj` of link j's COM and its angular Jacobian `J_ωj`:
    /// `M_j = J_vjᵀJ_vj + β_j l_j² J_ωjᵀJ_ωj`, `C_j q̇ = J_vjᵀ J̇_vj q̇`
    /// (exact in the plane: `ω × Iω = 0`, `J̇_ω = 0`), `G_j = J_vjᵀ (0, g)`,
    /// `Ṁ_j = J̇_vjᵀJ_vj + J_vjᵀJ̇_vj`. Since `J_vj`'s column i is
    /// `perp(p_j − o_i)`, `M_ab = Σ_{j ≥ b} m_j ((p_j − o_a)·(p_j − o_b) + β_j l_j²)`
    /// for a ≤ b; summing the links about joint b first makes this O(N²).
    ///
    /// For `N == 2` this is the closed form of `docs/model.md` (one
    /// `sin_cos` per joint), otherwise the n-link sums above.
    pub fn dynamics(&self, masses: &Vector<N>, q: &Vector<N>, dq: &Vector<N>) -> Dynamics<N> {
        if N == 2 {
            let shape = self.shape();
            let t = shape.dynamics(planar2::pair(masses), planar2::pair(q), planar2::pair(dq));
            return Dynamics {
                mass_matrix: planar2::matrix(t.mass),
                mass_matrix_dot: planar2::matrix(t.mass_dot),
                coriolis: planar2::vector(t.coriolis),
                gravity: planar2::vector(t.gravity),
            };
        }
        self.dynamics_n_link(masses, q, dq)
    }

    /// [`Geometry::dynamics`] by the n-link sums, for every `N`.
    pub(crate) fn dynamics_n_link(
        &self,
        masses: &Vector<N>,
        q: &Vector<N>,
        dq: &Vector<N>,
    ) -> Dynamics<N> {
        let k = Kinematics::new(self, q, dq, &Vector::zeros());
        let mut out = Dynamics {
            mass_matrix: Matrix::zeros(),
            mass_matrix_dot: Matrix::zeros(),
            coriolis: Vector::zeros(),
            gravity: Vector::zeros(),
        };
        for b in 0..N {
            let (o_b, v_b) = (k.origin[b], k.origin_vel[b]);
            // Moments of the links beyond joint b, about joint b.
            let (mut first, mut first_vel) = (Vec2::zeros(), Vec2::zeros());
            let (mut second, mut second_dot_half, mut coriolis) = (0.0, 0.0, 0.0);
            for j in b..N {
                let m = masses[j];
                let r = k.com[j] - o_b;
                let u = k.com_vel[j] - v_b;
                first += r * m;
                first_vel += u * m;
                second += m * (r.norm_squared() + self.rotational(j));
                second_dot_half += m * u.dot(&r);
                coriolis += m * cross(&r, &k.com_acc[j]);
            }
            out.coriolis[b] = coriolis;
            out.gravity[b] = self.gravity() * first.x;
            for a in 0..=b {
                // p_j − o_a = r + d,  ṗ_j − ȯ_a = u + ḋ.
                let d = o_b - k.origin[a];
                let d_dot = v_b - k.origin_vel[a];
                let m_ab = second + d.dot(&first);
                let m_dot_ab = 2.0 * second_dot_half + d_dot.dot(&first) + d.dot(&first_vel);
                out.mass_matrix[(a, b)] = m_ab;
                out.mass_matrix[(b, a)] = m_ab;
                out.mass_matrix_dot[(a, b)] = m_dot_ab;
                out.mass_matrix_dot[(b, a)] = m_dot_ab;
            }
        }
        out
    }

    /// `(M, C q̇, G)` by the n-link sums of [`Geometry::dynamics`] without
    /// `Ṁ` and the velocities it needs: what the forward dynamics uses.
    #[inline]
    pub(crate) fn mass_coriolis_gravity_n_link(
        &self,
        masses: &Vector<N>,
        q: &Vector<N>,
        dq: &Vector<N>,
    ) -> (Matrix<N>, Vector<N>, Vector<N>) {
        let k = Bias::new(self, q, dq);
        let mut mass = Matrix::<N>::zeros();
        let mut coriolis = Vector::<N>::zeros();
        let mut gravity = Vector::<N>::zeros();
        for b in 0..N {
            let o_b = k.origin[b];
            let (mut first, mut second, mut c) = (Vec2::zeros(), 0.0, 0.0);
            for j in b..N {
                let m = masses[j];
                let r = k.com[j] - o_b;
                first += r * m;
                second += m * (r.norm_squared() + self.rotational(j));
                c += m * cross(&r, &k.com_acc[j]);
            }
            coriolis[b] = c;
            gravity[b] = self.gravity() * first.x;
            for a in 0..=b {
                let m_ab = second + (o_b - k.origin[a]).dot(&first);
                mass[(a, b)] = m_ab;
                mass[(b, a)] = m_ab;
            }
        }
        (mass, coriolis, gravity)
    }
}

#[cfg(test)]
mod tests;
