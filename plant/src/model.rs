//! The plant: an arm's geometry together with its true link masses.

use crate::dynamics::Dynamics;
use crate::geometry::Geometry;
use crate::kinematics::Kinematics;
use crate::math::{JointTrig, Real, Vector};
use crate::planar2;

/// Why an [`ArmModel`] or a [`crate::SimulatedArm`] could not be built.
/// Every variant names the field and, where it applies, the joint/link index.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum ModelError {
    /// A link mass is not finite or not strictly positive.
    #[error("masses[{index}] must be finite and > 0, got {value}")]
    Mass {
        /// Link index (0-based).
        index: usize,
        /// The offending value (kg).
        value: Real,
    },
    /// The number of RK4 sub-steps per tick is zero.
    #[error("substeps must be >= 1, got {value}")]
    Substeps {
        /// The offending value.
        value: u32,
    },
    /// A torque limit is not finite or not strictly positive.
    #[error("torque_limit[{index}] must be finite and > 0, got {value}")]
    TorqueLimit {
        /// Joint index (0-based).
        index: usize,
        /// The offending value (N·m).
        value: Real,
    },
    /// A viscous damping coefficient is not finite or negative.
    #[error("damping[{index}] must be finite and >= 0, got {value}")]
    Damping {
        /// Joint index (0-based).
        index: usize,
        /// The offending value (N·m·s/rad).
        value: Real,
    },
}

/// An arm with its true masses (the plant): `M q̈ + C q̇ + G = τ` (eq. 2).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmModel<const N: usize> {
    /// The arm's geometry.
    pub geometry: Geometry<N>,
    masses: Vector<N>,
}

impl<const N: usize> ArmModel<N> {
    /// Validated constructor: every link mass (kg) finite and > 0.
    pub fn new(geometry: Geometry<N>, masses: Vector<N>) -> Result<Self, ModelError> {
        for (index, &value) in masses.iter().enumerate() {
            if !(value.is_finite() && value > 0.0) {
                return Err(ModelError::Mass { index, value });
            }
        }
        Ok(Self { geometry, masses })
    }

    /// The link masses Θ = [m_1 … m_N] (kg).
    pub fn masses(&self) -> &Vector<N> {
        &self.masses
    }

    /// `M`, `Ṁ`, `C q̇`, `G` at `q` (rad), `dq` (rad/s).
    pub fn dynamics(&self, q: &Vector<N>, dq: &Vector<N>) -> Dynamics<N> {
        self.geometry.dynamics(&self.masses, q, dq)
    }

    /// Inverse dynamics `τ = M q̈ + C q̇ + G` (N·m, eq. 2) at `q` (rad),
    /// `dq` (rad/s), `ddq` (rad/s²); computed as `φ(q, q̇, q̈) Θ`, or for
    /// `N == 2` from the closed form of M, C q̇ and G.
    pub fn inverse_dynamics(&self, q: &Vector<N>, dq: &Vector<N>, ddq: &Vector<N>) -> Vector<N> {
        self.inverse_dynamics_at(q, dq, ddq, None)
    }

    /// [`ArmModel::inverse_dynamics`] with `q`'s sines and cosines given
    /// (`trig` = [`JointTrig::of`] `q`; used by the two-link closed form):
    /// the same bits.
    pub fn inverse_dynamics_at(
        &self,
        q: &Vector<N>,
        dq: &Vector<N>,
        ddq: &Vector<N>,
        trig: Option<&JointTrig<N>>,
    ) -> Vector<N> {
        if N == 2 {
            let model = planar2::Model::new(&self.geometry, &self.masses);
            let t = planar2::Trig::at(q, trig);
            let (dq, ddq) = (planar2::pair(dq), planar2::pair(ddq));
            return planar2::vector(model.inverse_at(&t, dq, ddq));
        }
        self.geometry.regressor_full_n_link(q, dq, ddq) * self.masses
    }

    /// Forward dynamics `q̈ = M⁻¹(τ − C q̇ − G − d ⊙ q̇)` (rad/s²) for torque
    /// `tau` (N·m) and viscous `damping` d (N·m·s/rad) at `q` (rad), `dq` (rad/s).
    ///
    /// For `N == 2`: the closed form of M, C q̇ and G and the explicit 2×2
    /// inverse while M is positive definite. Otherwise (and for a degenerate
    /// two-link geometry whose M is singular) M, C q̇ and G by the n-link
    /// sums, solved by Cholesky on the fixed-size matrix (no allocation),
    /// falling back to a pivoted LU inverse; if both fail (impossible for a
    /// valid model at a finite state) every component is NaN. Never panics.
    pub fn forward_dynamics(
        &self,
        q: &Vector<N>,
        dq: &Vector<N>,
        tau: &Vector<N>,
        damping: &Vector<N>,
    ) -> Vector<N> {
        if N == 2 {
            let model = planar2::Model::new(&self.geometry, &self.masses);
            let ddq = model.forward(
                planar2::pair(q),
                planar2::pair(dq),
                planar2::pair(tau),
                planar2::pair(damping),
            );
            if let Some(ddq) = ddq {
                return planar2::vector(ddq);
            }
        }
        self.forward_dynamics_n_link(q, dq, tau, damping)
    }

    /// [`ArmModel::forward_dynamics`] by the n-link sums, for every `N`.
    pub(crate) fn forward_dynamics_n_link(
        &self,
        q: &Vector<N>,
        dq: &Vector<N>,
        tau: &Vector<N>,
        damping: &Vector<N>,
    ) -> Vector<N> {
        let (mass, coriolis, gravity) =
            self.geometry
                .mass_coriolis_gravity_n_link(&self.masses, q, dq);
        let rhs = tau - coriolis - gravity - damping.component_mul(dq);
        if let Some(chol) = mass.cholesky() {
            return chol.solve(&rhs);
        }
        // nalgebra's `LU::solve` needs typenum bounds a generic `N` lacks;
        // `try_inverse` is the same partially pivoted LU, allocation-free.
        mass.try_inverse()
            .map_or_else(|| Vector::from_element(Real::NAN), |inv| inv * rhs)
    }

    /// Kinetic energy `½ q̇ᵀ M q̇` (J), summed link by link as
    /// `Σ m_j (½|ṗ_j|² + ½ β_j l_j² θ̇_j²)`.
    pub fn kinetic_energy(&self, q: &Vector<N>, dq: &Vector<N>) -> Real {
        let k = Kinematics::new(&self.geometry, q, dq, &Vector::zeros());
        (0..N)
            .map(|j| {
                let w = k.omega[j];
                0.5 * self.masses[j]
                    * (k.com_vel[j].norm_squared() + self.geometry.rotational(j) * w * w)
            })
            .sum()
    }

    /// Potential energy `Σ m_j g y_j` (J), zero at the base's height.
    pub fn potential_energy(&self, q: &Vector<N>) -> Real {
        let zero = Vector::zeros();
        let k = Kinematics::new(&self.geometry, q, &zero, &zero);
        let g = self.geometry.gravity();
        (0..N).map(|j| self.masses[j] * g * k.com[j].y).sum()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn model() -> ArmModel<3> {
        let geo = Geometry::new([1.0, 0.8, 0.5], [0.5, 0.4, 1.0], [0.08, 0.1, 0.0], 9.81).unwrap();
        ArmModel::new(geo, Vector::<3>::new(2.0, 1.5, 0.7)).unwrap()
    }

    #[test]
    fn masses_are_validated() {
        let geo = Geometry::point_masses([1.0, 1.0]).unwrap();
        let e = ArmModel::new(geo, Vector::<2>::new(1.0, 0.0)).unwrap_err();
        assert_eq!(e.to_string(), "masses[1] must be finite and > 0, got 0");
        let e = ArmModel::new(geo, Vector::<2>::new(Real::INFINITY, 1.0)).unwrap_err();
        assert_eq!(
            e,
            ModelError::Mass {
                index: 0,
                value: Real::INFINITY
            }
        );
    }

    #[test]
    fn forward_inverts_inverse_dynamics() {
        let m = model();
        let (q, dq) = (
            Vector::<3>::new(0.3, -1.2, 2.0),
            Vector::<3>::new(1.0, -0.5, 2.5),
        );
        let ddq = Vector::<3>::new(-3.0, 4.0, 0.5);
        let damping = Vector::<3>::new(0.1, 0.2, 0.3);
        let tau = m.inverse_dynamics(&q, &dq, &ddq) + damping.component_mul(&dq);
        let back = m.forward_dynamics(&q, &dq, &tau, &damping);
        assert!((back - ddq).norm() < 1e-10, "{back:?} vs {ddq:?}");
    }

    #[test]
    fn kinetic_energy_is_half_qdot_m_qdot() {
        let m = model();
        let (q, dq) = (
            Vector::<3>::new(-0.4, 0.9, -2.2),
            Vector::<3>::new(-1.3, 0.4, 2.0),
        );
        let d = m.dynamics(&q, &dq);
        let want = 0.5 * dq.dot(&(d.mass_matrix * dq));
        assert!((m.kinetic_energy(&q, &dq) - want).abs() < 1e-12 * want);
    }

    #[test]
    fn gravity_is_the_gradient_of_potential_energy() {
        let m = model();
        let q = Vector::<3>::new(0.7, -0.3, 1.1);
        let g = m.dynamics(&q, &Vector::zeros()).gravity;
        let h = 1e-6;
        for i in 0..3 {
            let mut e = Vector::<3>::zeros();
            e[i] = h;
            let fd = (m.potential_energy(&(q + e)) - m.potential_energy(&(q - e))) / (2.0 * h);
            assert!(
                (fd - g[i]).abs() < 1e-7 * (1.0 + g[i].abs()),
                "{i}: {fd} vs {}",
                g[i]
            );
        }
    }

    #[test]
    fn forward_dynamics_never_panics_on_nan_state() {
        let m = model();
        let nan = Vector::<3>::from_element(Real::NAN);
        let _ = m.forward_dynamics(&nan, &nan, &nan, &Vector::zeros());
    }
}
