//! The control law of one agent (Theorem 1, eq. 41–42).
//!
//! Per tick: estimator update, errors e_A, e_B (eq. 11–12, "neighbour or
//! leader minus me"), sliding variable (eq. 31–37), the agent's row of
//! (L+B)τ_c = K·SIGN(r̃) (eq. 42) and the torque
//! τ_i = φ_vg Θ̂_i + η_i τ_ci + η_i r̃_i (eq. 41). With errors defined
//! leader-minus-agent both terms are *added* (docs/model.md).

use armada_plant::{Geometry, JointTrig};

use crate::EstimatorError;
use crate::estimator::{Estimator, EstimatorParams};
use crate::exchange::NeighbourSample;
use crate::graph::Graph;
use crate::math::{Real, Vector};
use crate::sliding::{SignMode, SlidingGains};

/// Gains of one agent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentGains<const N: usize> {
    pub sliding: SlidingGains<N>,
    /// Switching gain k_i per joint, N·m (K_i = diag(k)).
    pub k: Vector<N>,
    /// η_i.
    pub eta: Real,
    pub sign_mode: SignMode,
    /// Optional symmetric torque saturation per joint, N·m.
    pub torque_limit: Option<Vector<N>>,
}

/// Why an agent could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    #[error("agent {agent}: {source}")]
    Estimator {
        agent: usize,
        source: EstimatorError,
    },
    #[error("agent {agent}: {field} must be finite and > 0, got {value}")]
    NotPositive {
        agent: usize,
        field: &'static str,
        value: Real,
    },
    #[error("agent {agent}: rho must satisfy 1 < rho < 2, got {value}")]
    Rho { agent: usize, value: Real },
    #[error("agent {agent} does not exist in a graph of {agents} agents")]
    NoSuchAgent { agent: usize, agents: usize },
}

/// What an agent sees at tick k.
#[derive(Debug, Clone, Copy)]
pub struct AgentInputs<'a, const N: usize> {
    /// Own sample q_i[k], q̇_i[k].
    pub q: &'a Vector<N>,
    pub dq: &'a Vector<N>,
    /// Torque applied over [t_{k−1}, t_k) (from the measurement), `None` at k = 0.
    pub tau_applied_prev: Option<&'a Vector<N>>,
    /// Ticks since this agent's previous update of Θ̂ (1 unless samples
    /// were lost or adaptation was frozen).
    pub gap: u64,
    /// Whether Θ̂ and its filters update this tick. `false` freezes them
    /// (inputs too old to trust); the next update after a freeze sees the
    /// gap and restarts the filters. The control law runs either way.
    pub adapt: bool,
    /// Leader state as used (pinned agents; ignored when b_i = 0).
    pub leader: Option<(&'a Vector<N>, &'a Vector<N>)>,
    /// In-neighbours' samples as used, in the order of [`Graph::in_neighbours`].
    pub neighbours: &'a [NeighbourSample<N>],
}

/// What an agent computed at tick k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentOutput<const N: usize> {
    /// Commanded torque τ_i, N·m (after saturation).
    pub tau: Vector<N>,
    /// Switched term τ_ci, N·m.
    pub tau_c: Vector<N>,
    /// e_A (rad) and e_B (rad/s).
    pub e_a: Vector<N>,
    pub e_b: Vector<N>,
    /// r̃ = Ě r.
    pub r_tilde: Vector<N>,
    /// Θ̂ after this tick's update, kg.
    pub theta: Vector<N>,
}

/// One agent's controller.
#[derive(Debug, Clone)]
pub struct AgentController<const N: usize> {
    index: usize,
    geometry: Geometry<N>,
    gains: AgentGains<N>,
    estimator: Estimator<N>,
    weights: Vec<Real>,
    pinning: Real,
    degree: Real,
}

impl<const N: usize> AgentController<N> {
    /// Agent `index` (0-based) of `graph`, knowing its arm's `geometry`.
    pub fn new(
        index: usize,
        graph: &Graph,
        geometry: Geometry<N>,
        gains: AgentGains<N>,
        estimator: EstimatorParams<N>,
        period: Real,
    ) -> Result<Self, ControlError> {
        let agent = index + 1;
        if index >= graph.agents() {
            return Err(ControlError::NoSuchAgent {
                agent,
                agents: graph.agents(),
            });
        }
        let positive = |field, value: Real| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(ControlError::NotPositive {
                    agent,
                    field,
                    value,
                })
            }
        };
        if !(gains.sliding.rho > 1.0 && gains.sliding.rho < 2.0) {
            return Err(ControlError::Rho {
                agent,
                value: gains.sliding.rho,
            });
        }
        for &l in gains.sliding.lambda.iter() {
            positive("lambda", l)?;
        }
        for &k in gains.k.iter() {
            positive("k", k)?;
        }
        positive("eta", gains.eta)?;
        if let SignMode::SatR { delta } = gains.sign_mode {
            positive("delta", delta)?;
        }
        if let Some(limit) = gains.torque_limit {
            for &l in limit.iter() {
                positive("torque_limit", l)?;
            }
        }
        let estimator = Estimator::new(estimator, period)
            .map_err(|source| ControlError::Estimator { agent, source })?;
        Ok(Self {
            index,
            geometry,
            gains,
            estimator,
            weights: graph.in_neighbours(index).iter().map(|&(_, a)| a).collect(),
            pinning: graph.pinning(index),
            degree: graph.in_degree(index),
        })
    }

    /// 0-based agent index.
    pub fn index(&self) -> usize {
        self.index
    }

    /// Number of in-neighbours whose samples [`AgentController::step`] expects.
    pub fn neighbour_count(&self) -> usize {
        self.weights.len()
    }

    /// Whether this agent listens to the leader.
    pub fn pinned(&self) -> bool {
        self.pinning > 0.0
    }

    pub fn estimator(&self) -> &Estimator<N> {
        &self.estimator
    }

    pub fn estimator_mut(&mut self) -> &mut Estimator<N> {
        &mut self.estimator
    }

    pub fn gains(&self) -> &AgentGains<N> {
        &self.gains
    }

    /// One tick of the agent. `inputs.neighbours` must hold
    /// [`AgentController::neighbour_count`] samples; missing ones count as
    /// absent (a caller bug, never a panic).
    pub fn step(&mut self, inputs: &AgentInputs<'_, N>) -> AgentOutput<N> {
        self.step_at(inputs, None)
    }

    /// [`AgentController::step`] with the sines and cosines of `inputs.q`
    /// given (`trig` = [`JointTrig::of`] `inputs.q`, e.g. its plant's):
    /// the same bits.
    pub fn step_at(
        &mut self,
        inputs: &AgentInputs<'_, N>,
        trig: Option<&JointTrig<N>>,
    ) -> AgentOutput<N> {
        let (q, dq) = (inputs.q, inputs.dq);
        let regs = self.geometry.regressors_at(q, dq, trig);
        if inputs.adapt {
            self.estimator
                .update_after(&regs, inputs.tau_applied_prev, inputs.gap);
        }

        // eq. 11–12 and the coupling sum of eq. 42.
        let mut e_a = Vector::<N>::zeros();
        let mut e_b = Vector::<N>::zeros();
        let mut coupling = Vector::<N>::zeros();
        for (&a, n) in self.weights.iter().zip(inputs.neighbours) {
            e_a += (n.q - q) * a;
            e_b += (n.dq - dq) * a;
            coupling += n.tau_c * a;
        }
        if self.pinning > 0.0
            && let Some((q0, dq0)) = inputs.leader
        {
            e_a += (q0 - q) * self.pinning;
            e_b += (dq0 - dq) * self.pinning;
        }

        let s = self
            .gains
            .sliding
            .evaluate(&e_a, &e_b, self.gains.sign_mode);
        // eq. 42: this agent's row of (L+B)τ_c = K·SIGN(r̃).
        let tau_c = (coupling + self.gains.k.component_mul(&s.sign)) / (self.degree + self.pinning);
        let theta = *self.estimator.theta();
        // eq. 41.
        let mut tau = regs.vg * theta + (tau_c + s.r_tilde) * self.gains.eta;
        if let Some(limit) = self.gains.torque_limit {
            for m in 0..N {
                tau[m] = tau[m].clamp(-limit[m], limit[m]);
            }
        }
        AgentOutput {
            tau,
            tau_c,
            e_a,
            e_b,
            r_tilde: s.r_tilde,
            theta,
        }
    }
}
