//! Regressors: the model's terms as matrices whose column j multiplies m_j.
//!
//! Column j is link j's contribution with unit mass: for i ≤ j, with
//! `r = p_j − o_i` (link j's COM relative to joint i) and `J_vjᵀ f = r × f`,
//! * `φ_m1[i, j] = r × ṗ_j + β_j l_j² θ̇_j`                      (`M_j q̇`)
//! * `φ_m2[i, j] = ȯ_i × ṗ_j − r × (J̇_vj q̇)`                    (`−Ṁ_j q̇`)
//! * `φ_vg[i, j] = r × (J̇_vj q̇) + g r_x`                        (`C_j q̇ + G_j`)
//! * `φ[i, j]    = r × p̈_j + β_j l_j² θ̈_j + g r_x`              (`M_j q̈ + C_j q̇ + G_j`)
//!
//! and 0 for i > j. Each costs O(N²) with the trig of one kinematics pass.

use crate::geometry::Geometry;
use crate::kinematics::Kinematics;
use crate::math::{JointTrig, Matrix, Vector, cross};
use crate::planar2;

/// The three regressors of the estimator at one state (n×n, column j
/// multiplies m_j in kg). Rows are in N·m·s (`m1`) or N·m (`m2`, `vg`) per kg.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Regressors<const N: usize> {
    /// `φ_m1 Θ = M(q) q̇` — eq. (21).
    pub m1: Matrix<N>,
    /// `φ_m2 Θ = −Ṁ(q, q̇) q̇` — eq. (22).
    pub m2: Matrix<N>,
    /// `φ_vg Θ = C(q, q̇) q̇ + G(q)` — eq. (3), (23).
    pub vg: Matrix<N>,
}

impl<const N: usize> Regressors<N> {
    /// `φ_h = φ_m2 + φ_vg`, so that `τ = d/dt(φ_m1 Θ) + φ_h Θ` (eq. 17–20).
    pub fn h(&self) -> Matrix<N> {
        self.m2 + self.vg
    }
}

impl<const N: usize> Geometry<N> {
    /// `φ_m1`, `φ_m2` and `φ_vg` (eq. 21–23) at `q` (rad), `dq` (rad/s), in
    /// one kinematics pass (for `N == 2` the closed form). Column j
    /// multiplies m_j.
    pub fn regressors(&self, q: &Vector<N>, dq: &Vector<N>) -> Regressors<N> {
        self.regressors_at(q, dq, None)
    }

    /// [`Geometry::regressors`] with `q`'s sines and cosines given
    /// (`trig` = [`JointTrig::of`] `q`; the two-link closed form uses
    /// them, the n-link sums compute their own): the same bits.
    #[inline]
    pub fn regressors_at(
        &self,
        q: &Vector<N>,
        dq: &Vector<N>,
        trig: Option<&JointTrig<N>>,
    ) -> Regressors<N> {
        if N == 2 {
            let shape = self.shape();
            let t = planar2::Trig::at(q, trig);
            let [m1, m2, vg] = shape.regressors_at(&t, planar2::pair(dq));
            return Regressors {
                m1: planar2::matrix(m1),
                m2: planar2::matrix(m2),
                vg: planar2::matrix(vg),
            };
        }
        self.regressors_n_link(q, dq)
    }

    /// [`Geometry::regressors`] by the n-link sums, for every `N`.
    pub(crate) fn regressors_n_link(&self, q: &Vector<N>, dq: &Vector<N>) -> Regressors<N> {
        let k = Kinematics::new(self, q, dq, &Vector::zeros());
        let g = self.gravity();
        let mut out = Regressors {
            m1: Matrix::zeros(),
            m2: Matrix::zeros(),
            vg: Matrix::zeros(),
        };
        for j in 0..N {
            let rot = self.rotational(j) * k.omega[j];
            let (p, v, a) = (k.com[j], k.com_vel[j], k.com_acc[j]);
            for i in 0..=j {
                let r = p - k.origin[i];
                let r_x_a = cross(&r, &a);
                out.m1[(i, j)] = cross(&r, &v) + rot;
                out.m2[(i, j)] = cross(&k.origin_vel[i], &v) - r_x_a;
                out.vg[(i, j)] = r_x_a + g * r.x;
            }
        }
        out
    }

    /// `φ_vg` alone (`φ_vg Θ = C q̇ + G`, eq. 3, 23) at `q` (rad), `dq` (rad/s).
    pub fn regressor_vg(&self, q: &Vector<N>, dq: &Vector<N>) -> Matrix<N> {
        self.regressor_full(q, dq, &Vector::zeros())
    }

    /// `φ(q, q̇, q̈)` with `φ Θ = M q̈ + C q̇ + G` (eq. 2), at `q` (rad),
    /// `dq` (rad/s), `ddq` (rad/s²). `φ Θ` is the inverse dynamics in N·m.
    /// For `N == 2` the closed form.
    pub fn regressor_full(&self, q: &Vector<N>, dq: &Vector<N>, ddq: &Vector<N>) -> Matrix<N> {
        if N == 2 {
            let shape = self.shape();
            let (q, dq, ddq) = (planar2::pair(q), planar2::pair(dq), planar2::pair(ddq));
            return planar2::matrix(shape.regressor_full(q, dq, ddq));
        }
        self.regressor_full_n_link(q, dq, ddq)
    }

    /// [`Geometry::regressor_full`] by the n-link sums, for every `N`.
    pub(crate) fn regressor_full_n_link(
        &self,
        q: &Vector<N>,
        dq: &Vector<N>,
        ddq: &Vector<N>,
    ) -> Matrix<N> {
        let k = Kinematics::new(self, q, dq, ddq);
        let g = self.gravity();
        let mut out = Matrix::zeros();
        for j in 0..N {
            let rot = self.rotational(j) * k.alpha[j];
            let (p, a) = (k.com[j], k.com_acc[j]);
            for i in 0..=j {
                let r = p - k.origin[i];
                out[(i, j)] = cross(&r, &a) + rot + g * r.x;
            }
        }
        out
    }

    /// Link j's rotational inertia per unit mass about its COM, `β_j l_j²` (m²).
    #[inline]
    pub(crate) fn rotational(&self, j: usize) -> crate::math::Real {
        let l = self.length()[j];
        self.inertia()[j] * l * l
    }
}
