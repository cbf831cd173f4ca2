//! A simulated arm: the plant integrated tick by tick.

use crate::integrate::{ArmState, rk4_step_with};
use crate::math::{JointTrig, Real, Vector};
use crate::model::{ArmModel, ModelError};
use crate::planar2;

/// A simulated arm: `substeps` RK4 steps per tick with the torque held
/// constant over the tick (zero-order hold), optional symmetric torque limits
/// and viscous joint damping (default 0).
#[derive(Clone, Debug)]
pub struct SimulatedArm<const N: usize> {
    model: ArmModel<N>,
    /// `model`'s two-link coefficients (`N == 2`), computed once: the model
    /// never changes.
    two: Option<planar2::Model>,
    state: ArmState<N>,
    /// The sines and cosines of `state.q`, kept with `two` (`N == 2`): the
    /// next step starts from them, and [`SimulatedArm::joint_trig`] lends
    /// them to whoever needs them of the same angles.
    trig: Option<JointTrig<N>>,
    substeps: u32,
    torque_limit: Option<Vector<N>>,
    damping: Vector<N>,
}

impl<const N: usize> SimulatedArm<N> {
    /// One sub-step per tick, no torque limit, no damping.
    pub fn new(model: ArmModel<N>, initial: ArmState<N>) -> Self {
        Self {
            model,
            two: (N == 2).then(|| planar2::Model::new(&model.geometry, model.masses())),
            state: initial,
            trig: (N == 2).then(|| JointTrig::of(&initial.q)),
            substeps: 1,
            torque_limit: None,
            damping: Vector::zeros(),
        }
    }

    /// RK4 steps per tick; must be >= 1.
    pub fn with_substeps(mut self, substeps: u32) -> Result<Self, ModelError> {
        if substeps == 0 {
            return Err(ModelError::Substeps { value: substeps });
        }
        self.substeps = substeps;
        Ok(self)
    }

    /// Symmetric torque limits `|τ_i| <= limit_i` (N·m); each finite and > 0.
    pub fn with_torque_limit(mut self, limit: Vector<N>) -> Result<Self, ModelError> {
        for (index, &value) in limit.iter().enumerate() {
            if !(value.is_finite() && value > 0.0) {
                return Err(ModelError::TorqueLimit { index, value });
            }
        }
        self.torque_limit = Some(limit);
        Ok(self)
    }

    /// Viscous joint damping `τ_d = −d ⊙ q̇` (N·m·s/rad); each finite and >= 0.
    pub fn with_damping(mut self, damping: Vector<N>) -> Result<Self, ModelError> {
        for (index, &value) in damping.iter().enumerate() {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ModelError::Damping { index, value });
            }
        }
        self.damping = damping;
        Ok(self)
    }

    /// The current state.
    pub fn state(&self) -> &ArmState<N> {
        &self.state
    }

    /// Puts the arm in state `s` (its joint angles' sines and cosines
    /// follow), as a restarted host finds the arm it left.
    pub fn set_state(&mut self, s: ArmState<N>) {
        self.state = s;
        if self.trig.is_some() {
            self.trig = Some(JointTrig::of(&s.q));
        }
    }

    /// The sines and cosines of the current joint angles
    /// ([`JointTrig::of`] `state().q`), kept when `N == 2`.
    pub fn joint_trig(&self) -> Option<&JointTrig<N>> {
        self.trig.as_ref()
    }

    /// The plant model.
    pub fn model(&self) -> &ArmModel<N> {
        &self.model
    }

    /// RK4 steps per tick.
    pub fn substeps(&self) -> u32 {
        self.substeps
    }

    /// The torque limits (N·m), if any.
    pub fn torque_limit(&self) -> Option<&Vector<N>> {
        self.torque_limit.as_ref()
    }

    /// The viscous damping (N·m·s/rad).
    pub fn damping(&self) -> &Vector<N> {
        &self.damping
    }

    /// `tau` clamped to the torque limit: the torque [`SimulatedArm::step`]
    /// holds. A NaN component stays NaN.
    #[inline]
    pub fn limit(&self, tau: &Vector<N>) -> Vector<N> {
        match &self.torque_limit {
            Some(limit) => tau.zip_map(limit, |t, l| t.clamp(-l, l)),
            None => *tau,
        }
    }

    /// Holds `tau` (N·m, within the torque limit: [`SimulatedArm::limit`]
    /// of something) for `dt` seconds.
    #[inline(always)]
    pub fn hold(&mut self, tau: &Vector<N>, dt: Real) {
        let h = dt / Real::from(self.substeps);
        for _ in 0..self.substeps {
            self.state = rk4_step_with(
                &self.model,
                self.two.as_ref(),
                self.trig.as_ref(),
                &self.state,
                tau,
                &self.damping,
                h,
            );
            if self.trig.is_some() {
                self.trig = Some(JointTrig::of(&self.state.q));
            }
        }
    }

    /// Holds `tau` (N·m), clamped to the torque limit, for `dt` seconds and
    /// returns the torque actually applied. A NaN component stays NaN.
    pub fn step(&mut self, tau: &Vector<N>, dt: Real) -> Vector<N> {
        let applied = self.limit(tau);
        self.hold(&applied, dt);
        applied
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::geometry::Geometry;
    use crate::integrate::rk4_step;

    fn arm() -> SimulatedArm<2> {
        let geo = Geometry::point_masses([1.0, 1.0]).unwrap();
        let model = ArmModel::new(geo, Vector::<2>::new(1.0, 1.35)).unwrap();
        SimulatedArm::new(model, ArmState::at_rest(Vector::<2>::new(-0.5, 1.0)))
    }

    #[test]
    fn torque_limit_clamps_symmetrically() {
        let mut sim = arm().with_torque_limit(Vector::<2>::new(5.0, 2.0)).unwrap();
        let applied = sim.step(&Vector::<2>::new(12.0, -7.0), 1e-3);
        assert_eq!(applied, Vector::<2>::new(5.0, -2.0));
        let applied = sim.step(&Vector::<2>::new(-4.0, 1.5), 1e-3);
        assert_eq!(applied, Vector::<2>::new(-4.0, 1.5));
        // The clamped torque is what drives the plant.
        let mut a = arm().with_torque_limit(Vector::<2>::new(5.0, 2.0)).unwrap();
        let mut b = arm();
        a.step(&Vector::<2>::new(12.0, -7.0), 1e-3);
        b.step(&Vector::<2>::new(5.0, -2.0), 1e-3);
        assert_eq!(a.state(), b.state());
    }

    #[test]
    fn builders_validate() {
        assert_eq!(
            arm().with_substeps(0).unwrap_err(),
            ModelError::Substeps { value: 0 }
        );
        assert_eq!(arm().with_substeps(4).unwrap().substeps(), 4);
        assert_eq!(
            arm()
                .with_torque_limit(Vector::<2>::new(1.0, 0.0))
                .unwrap_err(),
            ModelError::TorqueLimit {
                index: 1,
                value: 0.0
            }
        );
        assert!(
            arm()
                .with_torque_limit(Vector::<2>::new(Real::NAN, 1.0))
                .is_err()
        );
        assert_eq!(
            arm()
                .with_damping(Vector::<2>::new(-1.0, 0.0))
                .unwrap_err()
                .to_string(),
            "damping[0] must be finite and >= 0, got -1"
        );
        assert!(arm().with_damping(Vector::<2>::new(0.0, 0.5)).is_ok());
    }

    #[test]
    fn substeps_split_the_tick_under_zero_order_hold() {
        // k sub-steps of dt/k with the same held torque == k manual RK4 steps.
        let tau = Vector::<2>::new(3.0, -1.0);
        let mut sim = arm().with_substeps(4).unwrap();
        sim.step(&tau, 4e-3);
        let model = *arm().model();
        let mut s = *arm().state();
        for _ in 0..4 {
            s = rk4_step(&model, &s, &tau, &Vector::zeros(), 1e-3);
        }
        assert_eq!(sim.state(), &s);
    }

    #[test]
    fn zero_order_hold_holds_the_torque_for_the_whole_tick() {
        // Torque held over one tick: every RK4 stage sees the same τ, so the
        // result equals integrating q̈(τ) with τ constant; a finer reference
        // with the same constant τ agrees to integrator accuracy, while a
        // tick whose torque changed halfway would not.
        let tau = Vector::<2>::new(8.0, 4.0);
        let dt = 0.05;
        let mut coarse = arm();
        coarse.step(&tau, dt);
        let mut fine = arm().with_substeps(200).unwrap();
        fine.step(&tau, dt);
        let err = (coarse.state().q - fine.state().q).norm();
        assert!(err < 1e-7, "{err}");
        let mut switched = arm().with_substeps(100).unwrap();
        switched.step(&tau, dt / 2.0);
        switched.step(&Vector::zeros(), dt / 2.0);
        assert!((switched.state().q - fine.state().q).norm() > 1e3 * err);
    }

    #[test]
    fn damping_dissipates_energy() {
        let mut sim = arm().with_damping(Vector::<2>::new(0.5, 0.5)).unwrap();
        let m = *sim.model();
        let energy = |s: &ArmState<2>| m.kinetic_energy(&s.q, &s.dq) + m.potential_energy(&s.q);
        let mut e = energy(sim.state());
        for _ in 0..500 {
            sim.step(&Vector::zeros(), 1e-3);
            let now = energy(sim.state());
            assert!(now <= e + 1e-12);
            e = now;
        }
    }

    #[test]
    fn the_kept_sines_and_cosines_are_those_of_the_state() {
        for substeps in [1, 3] {
            let mut sim = arm().with_substeps(substeps).unwrap();
            let mut plain = *arm().state();
            let model = *arm().model();
            assert_eq!(sim.joint_trig(), Some(&JointTrig::of(&sim.state().q)));
            for k in 0..200 {
                let tau = Vector::<2>::new(20.0 - 0.2 * Real::from(k), -4.0);
                sim.step(&tau, 1e-3);
                for _ in 0..substeps {
                    let h = 1e-3 / Real::from(substeps);
                    plain = rk4_step(&model, &plain, &tau, &Vector::zeros(), h);
                }
                assert_eq!(sim.state(), &plain);
                assert_eq!(sim.joint_trig(), Some(&JointTrig::of(&sim.state().q)));
            }
        }
    }

    #[test]
    fn reruns_are_bit_identical() {
        let run = || {
            let mut sim = arm().with_torque_limit(Vector::<2>::new(6.0, 3.0)).unwrap();
            for k in 0..1000 {
                let t = Real::from(k) * 1e-3;
                sim.step(&Vector::<2>::new(10.0 * t.sin(), -4.0 * t.cos()), 1e-3);
            }
            *sim.state()
        };
        let (a, b) = (run(), run());
        let bits = |s: &ArmState<2>| {
            s.q.iter()
                .chain(s.dq.iter())
                .map(|x| x.to_bits())
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&a), bits(&b));
    }
}
