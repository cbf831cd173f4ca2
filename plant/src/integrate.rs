//! One RK4 step of the arm under a torque held constant over the step.

use crate::math::{JointTrig, Real, Vector};
use crate::model::ArmModel;
use crate::planar2;

/// The arm's state: joint angles `q` (rad) and velocities `dq` (rad/s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmState<const N: usize> {
    /// Joint angles (rad); `q_1` from +x, `q_j` relative to link j−1.
    pub q: Vector<N>,
    /// Joint velocities (rad/s).
    pub dq: Vector<N>,
}

impl<const N: usize> ArmState<N> {
    /// At rest at `q` (rad).
    pub fn at_rest(q: Vector<N>) -> Self {
        Self {
            q,
            dq: Vector::zeros(),
        }
    }
}

/// Advances `state` by `dt` (s) with classical RK4, the torque `tau` (N·m)
/// held constant (zero-order hold) and viscous `damping` (N·m·s/rad).
///
/// The four accelerations are [`ArmModel::forward_dynamics`]'s. For `N == 2`
/// the step runs on scalars with the closed form's coefficients computed
/// once and the later stages' sines and cosines from the first stage's by
/// the angle-sum identity (equal to rounding); where M is not positive
/// definite at a stage (a degenerate geometry, or a NaN state) the whole
/// step is the n-link one.
pub fn rk4_step<const N: usize>(
    model: &ArmModel<N>,
    state: &ArmState<N>,
    tau: &Vector<N>,
    damping: &Vector<N>,
    dt: Real,
) -> ArmState<N> {
    let two = (N == 2).then(|| planar2::Model::new(&model.geometry, model.masses()));
    rk4_step_with(model, two.as_ref(), None, state, tau, damping, dt)
}

/// [`rk4_step`] with `model`'s two-link coefficients given (`Some` exactly
/// when `N == 2`), for a caller that steps the same model again and again,
/// and optionally the sines and cosines of `state.q` (`trig` =
/// [`JointTrig::of`] `state.q`, the same bits as without).
#[inline(always)]
pub(crate) fn rk4_step_with<const N: usize>(
    model: &ArmModel<N>,
    two: Option<&planar2::Model>,
    trig: Option<&JointTrig<N>>,
    state: &ArmState<N>,
    tau: &Vector<N>,
    damping: &Vector<N>,
    dt: Real,
) -> ArmState<N> {
    if let Some(two) = two {
        let (q, dq) = (planar2::pair(&state.q), planar2::pair(&state.dq));
        let (tau2, d2) = (planar2::pair(tau), planar2::pair(damping));
        let next = match trig {
            Some(t) => two.rk4_at(t, q, dq, tau2, d2, dt),
            None => two.rk4(q, dq, tau2, d2, dt),
        };
        if let Some((q, dq)) = next {
            return ArmState {
                q: planar2::vector(q),
                dq: planar2::vector(dq),
            };
        }
    }
    rk4_step_n_link(model, state, tau, damping, dt)
}

/// [`rk4_step`] with the n-link forward dynamics, for every `N`.
pub(crate) fn rk4_step_n_link<const N: usize>(
    model: &ArmModel<N>,
    state: &ArmState<N>,
    tau: &Vector<N>,
    damping: &Vector<N>,
    dt: Real,
) -> ArmState<N> {
    let accel = |q: &Vector<N>, dq: &Vector<N>| model.forward_dynamics_n_link(q, dq, tau, damping);
    let (q, dq) = (&state.q, &state.dq);
    let h = 0.5 * dt;

    let k1_q = *dq;
    let k1_v = accel(q, dq);
    let k2_q = dq + k1_v * h;
    let k2_v = accel(&(q + k1_q * h), &k2_q);
    let k3_q = dq + k2_v * h;
    let k3_v = accel(&(q + k2_q * h), &k3_q);
    let k4_q = dq + k3_v * dt;
    let k4_v = accel(&(q + k3_q * dt), &k4_q);

    let sixth = dt / 6.0;
    ArmState {
        q: q + (k1_q + (k2_q + k3_q) * 2.0 + k4_q) * sixth,
        dq: dq + (k1_v + (k2_v + k3_v) * 2.0 + k4_v) * sixth,
    }
}
