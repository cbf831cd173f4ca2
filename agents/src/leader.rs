//! The leader: a command generator that tracks a per-joint sum of
//! sinusoids with its own exact model (feedback linearisation),
//! τ_0 = M_0(q̈_d + K_d(q̇_d − q̇_0) + K_p(q_d − q_0)) + C_0 q̇_0 + G_0.

use armada_plant::math::{sin_cos, sin_cos2};
use armada_plant::{ArmModel, JointTrig};

use crate::math::{Real, Vector};

/// One term a·sin(ω t + φ) of a joint reference.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SineTerm {
    /// Amplitude a, rad.
    pub amplitude: Real,
    /// Angular frequency ω, rad/s.
    pub omega: Real,
    /// Phase φ, rad.
    pub phase: Real,
}

/// Reference of one joint: offset + Σ terms.
#[derive(Debug, Clone, PartialEq)]
pub struct JointReference {
    /// Offset, rad.
    pub offset: Real,
    pub terms: Vec<SineTerm>,
}

/// The leader's reference q_d(t) for every joint.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference<const N: usize> {
    joints: [JointReference; N],
}

/// Why a leader could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LeaderError {
    #[error("leader.reference joint {joint}: {field} must be finite, got {value}")]
    NonFinite {
        joint: usize,
        field: &'static str,
        value: Real,
    },
    #[error("leader.{field} must be finite and > 0, got {value}")]
    NotPositive { field: &'static str, value: Real },
}

impl<const N: usize> Reference<N> {
    pub fn new(joints: [JointReference; N]) -> Result<Self, LeaderError> {
        for (j, r) in joints.iter().enumerate() {
            let joint = j + 1;
            let check = |field, value: Real| {
                if value.is_finite() {
                    Ok(())
                } else {
                    Err(LeaderError::NonFinite {
                        joint,
                        field,
                        value,
                    })
                }
            };
            check("offset", r.offset)?;
            for t in &r.terms {
                check("amplitude", t.amplitude)?;
                check("omega", t.omega)?;
                check("phase", t.phase)?;
            }
        }
        Ok(Self { joints })
    }

    /// (q_d, q̇_d, q̈_d) at time t (s).
    pub fn sample(&self, t: Real) -> (Vector<N>, Vector<N>, Vector<N>) {
        let mut q = Vector::<N>::zeros();
        let mut dq = Vector::<N>::zeros();
        let mut ddq = Vector::<N>::zeros();
        for (j, r) in self.joints.iter().enumerate() {
            q[j] = r.offset;
        }
        let mut add = |j: usize, s: &SineTerm, (sin, cos): (Real, Real)| {
            q[j] += s.amplitude * sin;
            dq[j] += s.amplitude * s.omega * cos;
            ddq[j] -= s.amplitude * s.omega * s.omega * sin;
        };
        // The terms' sines two at a time ([`sin_cos2`]: the bits of one at
        // a time); each joint still sums its own terms in their order.
        let mut pending: Option<(usize, &SineTerm, Real)> = None;
        for (j, r) in self.joints.iter().enumerate() {
            for s in &r.terms {
                let x = s.omega * t + s.phase;
                match pending.take() {
                    None => pending = Some((j, s, x)),
                    Some((i, p, y)) => {
                        let [a, b] = sin_cos2([y, x]);
                        add(i, p, a);
                        add(j, s, b);
                    }
                }
            }
        }
        if let Some((i, p, y)) = pending {
            add(i, p, sin_cos(y));
        }
        (q, dq, ddq)
    }

    /// Bound on ‖q̈_d‖ over all time (Σ a ω² per joint, Euclidean over joints).
    pub fn acceleration_bound(&self) -> Real {
        self.joints
            .iter()
            .map(|r| {
                r.terms
                    .iter()
                    .map(|s| (s.amplitude * s.omega * s.omega).abs())
                    .sum::<Real>()
            })
            .map(|a| a * a)
            .sum::<Real>()
            .sqrt()
    }
}

/// Leader gains (diagonal PD of the feedback-linearising loop).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeaderGains {
    pub kp: Real,
    pub kd: Real,
}

/// The leader's controller.
#[derive(Debug, Clone)]
pub struct Leader<const N: usize> {
    model: ArmModel<N>,
    reference: Reference<N>,
    gains: LeaderGains,
}

impl<const N: usize> Leader<N> {
    pub fn new(
        model: ArmModel<N>,
        reference: Reference<N>,
        gains: LeaderGains,
    ) -> Result<Self, LeaderError> {
        for (field, value) in [("kp", gains.kp), ("kd", gains.kd)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(LeaderError::NotPositive { field, value });
            }
        }
        Ok(Self {
            model,
            reference,
            gains,
        })
    }

    pub fn reference(&self) -> &Reference<N> {
        &self.reference
    }

    pub fn model(&self) -> &ArmModel<N> {
        &self.model
    }

    /// The leader's starting state: on the reference at t = 0.
    pub fn initial_state(&self) -> (Vector<N>, Vector<N>) {
        let (q, dq, _) = self.reference.sample(0.0);
        (q, dq)
    }

    /// τ_0 at time t (s) for the leader's measured state.
    pub fn command(&self, t: Real, q: &Vector<N>, dq: &Vector<N>) -> Vector<N> {
        self.command_at(t, q, dq, None)
    }

    /// [`Leader::command`] with the sines and cosines of `q` given
    /// (`trig` = [`JointTrig::of`] `q`, e.g. its plant's): the same bits.
    pub fn command_at(
        &self,
        t: Real,
        q: &Vector<N>,
        dq: &Vector<N>,
        trig: Option<&JointTrig<N>>,
    ) -> Vector<N> {
        let (qd, dqd, ddqd) = self.reference.sample(t);
        let v = ddqd + (dqd - dq) * self.gains.kd + (qd - q) * self.gains.kp;
        self.model.inverse_dynamics_at(q, dq, &v, trig)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reference one term at a time, each joint's terms in order.
    fn one_at_a_time<const N: usize>(
        r: &Reference<N>,
        t: Real,
    ) -> (Vector<N>, Vector<N>, Vector<N>) {
        let (mut q, mut dq, mut ddq) = (Vector::<N>::zeros(), Vector::zeros(), Vector::zeros());
        for (j, joint) in r.joints.iter().enumerate() {
            q[j] = joint.offset;
            for s in &joint.terms {
                let (sin, cos) = sin_cos(s.omega * t + s.phase);
                q[j] += s.amplitude * sin;
                dq[j] += s.amplitude * s.omega * cos;
                ddq[j] -= s.amplitude * s.omega * s.omega * sin;
            }
        }
        (q, dq, ddq)
    }

    fn joint(offset: Real, terms: &[(Real, Real, Real)]) -> JointReference {
        JointReference {
            offset,
            terms: terms
                .iter()
                .map(|&(amplitude, omega, phase)| SineTerm {
                    amplitude,
                    omega,
                    phase,
                })
                .collect(),
        }
    }

    fn bits<const N: usize>(v: &Vector<N>) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// Terms taken two at a time (across joints, an odd one left alone)
    /// give the bits of one at a time.
    #[test]
    fn sampled_in_pairs_is_the_bits_of_one_term_at_a_time() {
        let three = Reference::<3>::new([
            joint(0.1, &[(0.5, 2.0, 0.0), (0.2, 7.0, 0.3), (0.05, 13.0, -1.0)]),
            joint(-0.4, &[]),
            joint(1.5, &[(0.5, 3.0, 0.0), (0.1, 0.5, 2.0)]),
        ])
        .expect("reference");
        let two = Reference::<2>::new([
            joint(0.0, &[(0.5, 2.0, 0.0)]),
            joint(std::f64::consts::FRAC_PI_2, &[(0.5, 3.0, 0.0)]),
        ])
        .expect("reference");
        let odd = Reference::<2>::new([
            joint(0.0, &[(0.5, 2.0, 0.0), (1e-9, 1e5, 0.0)]),
            joint(1.0, &[(3.0, 1e7, 0.5)]),
        ])
        .expect("reference");
        for k in 0..20_000u32 {
            let t = f64::from(k) * 1e-3 + f64::from(k % 7) * 0.37;
            let (a, b) = (three.sample(t), one_at_a_time(&three, t));
            assert_eq!(
                (bits(&a.0), bits(&a.1), bits(&a.2)),
                (bits(&b.0), bits(&b.1), bits(&b.2)),
                "t = {t}"
            );
            let (a, b) = (two.sample(t), one_at_a_time(&two, t));
            assert_eq!(
                (bits(&a.0), bits(&a.1), bits(&a.2)),
                (bits(&b.0), bits(&b.1), bits(&b.2)),
                "t = {t}"
            );
            let (a, b) = (odd.sample(t), one_at_a_time(&odd, t));
            assert_eq!(
                (bits(&a.0), bits(&a.1), bits(&a.2)),
                (bits(&b.0), bits(&b.1), bits(&b.2)),
                "t = {t}"
            );
        }
    }
}
