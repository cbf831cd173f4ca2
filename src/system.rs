//! A scenario built into typed, fixed-size tasks for a const dof `N`:
//! one [`PlantTask`] per arm (index 0 = the leader's arm), the
//! [`LeaderTask`] and one [`AgentTask`] per follower. The same task code
//! runs in lockstep `sim` and in the real-time runtime, so both produce the
//! same bits from the same messages.

use armada_agents::estimator::EstimatorParams;
use armada_agents::{
    AgentController, AgentGains, AgentInputs, AgentOutput, ExchangePolicy, JointReference, Leader,
    LeaderGains, NeighbourSample, Reference, SineTerm, SlidingGains,
};
use armada_plant::math::{MAX_DOF, Vector};
use armada_plant::{ArmModel, ArmState, Geometry, JointTrig, SimulatedArm};

use crate::messages::{
    Command, Joints, LeaderState, Measurement, NeighbourState, Slot, pack, pack_into, unpack,
};
use crate::safety::{Guarded, PlantGuard};
use crate::scenario::{AgentSpec, Scenario, ScenarioError};

fn vector<const N: usize>(v: &[f64]) -> Vector<N> {
    Vector::<N>::from_column_slice(v)
}

fn array<const N: usize>(v: &[f64]) -> [f64; N] {
    let mut a = [0.0; N];
    a.copy_from_slice(v);
    a
}

/// Calls `visit::<N>` with the scenario's dof as a const generic.
pub trait DofVisitor {
    type Output;
    fn visit<const N: usize>(self, scenario: &Scenario) -> Self::Output;
}

/// Dispatches on `scenario.dof` (validated to be in 1..=MAX_DOF).
pub fn with_dof<V: DofVisitor>(scenario: &Scenario, v: V) -> V::Output {
    const _: () = assert!(MAX_DOF == 7);
    match scenario.dof {
        1 => v.visit::<1>(scenario),
        2 => v.visit::<2>(scenario),
        3 => v.visit::<3>(scenario),
        4 => v.visit::<4>(scenario),
        5 => v.visit::<5>(scenario),
        6 => v.visit::<6>(scenario),
        _ => v.visit::<7>(scenario),
    }
}

/// A simulated arm's state stopped being finite.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error(
    "plant {arm} diverged in tick {tick}: its state is not finite \
     (|τ| up to {tau_max:e} N·m was applied; set safety.torque_limit to bound it)"
)]
pub struct Diverged {
    /// Arm index (0 = leader).
    pub arm: u32,
    pub tick: u64,
    /// Largest |τ| component applied in that tick, N·m.
    pub tau_max: f64,
}

/// Why a plant stops the run.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum PlantError {
    #[error(transparent)]
    Diverged(#[from] Diverged),
    /// Its safe stop lasted longer than `safety.max_safe_stop_ms`.
    #[error(
        "plant {arm} has been in safe stop for {ticks} ticks by tick {tick}, longer than \
         safety.max_safe_stop_ms allows ({max} ticks): {why}"
    )]
    SafeStop {
        arm: u32,
        tick: u64,
        ticks: u64,
        max: u64,
        why: SafeStopCause,
    },
}

/// Why a plant's commands stopped counting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SafeStopCause {
    /// No command of the tick arrived in time.
    Missing,
    /// Commands came with a non-finite torque (the last in this tick).
    NotFinite(u64),
}

impl std::fmt::Display for SafeStopCause {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Missing => write!(
                f,
                "its commands stopped coming (late, gone, or withheld on lost inputs)"
            ),
            Self::NotFinite(k) => write!(
                f,
                "its commands are not finite (the last refused in tick {k}): \
                 its controller diverged"
            ),
        }
    }
}

/// A simulated arm behind the plant's ports, with its safety layer.
#[derive(Debug, Clone)]
pub struct PlantTask<const N: usize> {
    /// Arm index: 0 = leader, i = agent i.
    pub id: u32,
    arm: SimulatedArm<N>,
    guard: PlantGuard<N>,
    applied: Vector<N>,
    period: f64,
}

impl<const N: usize> PlantTask<N> {
    /// The sample at t_k and the torque applied over the previous tick.
    pub fn measure(&self, tick: u64) -> Measurement {
        let s = self.arm.state();
        Measurement {
            tick,
            sender: self.id,
            dof: N as u32,
            sent_ns: 0,
            q: pack(&s.q),
            dq: pack(&s.dq),
            tau_applied: pack(&self.applied),
        }
    }

    /// Writes [`Slot::sample`] of [`PlantTask::measure`]`(tick)` by writer
    /// `task` into `out`, in place.
    #[inline]
    pub fn write_sample(&self, tick: u64, task: u32, out: &mut Slot) {
        let s = self.arm.state();
        out.tick = tick;
        out.task = task;
        out.dof = N as u32;
        out.sent_ns = 0;
        out.frame = tick;
        pack_into(&mut out.q, &s.q);
        pack_into(&mut out.dq, &s.dq);
        pack_into(&mut out.x, &self.applied);
        out.tau = [0.0; MAX_DOF];
    }

    /// Holds the command's torque over [t_k, t_{k+1}) through the safety
    /// layer ([`PlantGuard::apply`]; `fresh`: the command is this tick's),
    /// advancing the arm; returns what was applied. Then an arm whose state
    /// is no longer finite is an error ([`PlantTask::check_finite`]): a
    /// simulated plant that diverged cannot stand in for hardware, so the
    /// run stops and says so. So is a safe stop longer than allowed
    /// ([`PlantTask::check_safe_stop`]). Either way the tick is recorded.
    ///
    /// [`PlantTask::guard`], then [`PlantTask::advance`].
    pub fn apply(&mut self, tick: u64, fresh: bool, command: &Command) -> Guarded<N> {
        let g = self.guard(tick, fresh, command);
        self.advance();
        g
    }

    /// The first half of [`PlantTask::apply`]: the safety layer's decision
    /// of tick `tick`, with the torque to hold over the tick within the
    /// arm's torque limit. The arm has not moved yet:
    /// [`PlantTask::advance`] moves it.
    pub fn guard(&mut self, tick: u64, fresh: bool, command: &Command) -> Guarded<N> {
        let s = self.arm.state();
        let mut g = self.guard.apply(
            tick,
            fresh,
            &unpack(&command.tau),
            self.arm.model(),
            (&s.q, &s.dq),
            self.period,
        );
        g.tau = self.arm.limit(&g.tau);
        self.applied = g.tau;
        g
    }

    /// The second half of [`PlantTask::apply`]: the arm advanced over its
    /// tick under the torque its last [`PlantTask::guard`] decided.
    #[inline]
    pub fn advance(&mut self) {
        self.arm.hold(&self.applied, self.period);
    }

    /// A plant whose host died and started again: the arm as the host's
    /// last record of it has it (state `q`, `dq` sampled at its tick and
    /// torque `tau` held over that tick), advanced over that tick, with its
    /// safety layer started afresh in safe stop ([`PlantTask::stop_afresh`]).
    pub fn restart_from(&mut self, q: &Joints, dq: &Joints, tau: &Joints) {
        self.arm.set_state(ArmState {
            q: unpack(q),
            dq: unpack(dq),
        });
        self.applied = self.arm.step(&unpack(tau), self.period);
        self.stop_afresh();
    }

    /// Starts the safety layer afresh in safe stop, from the next tick:
    /// the host is gone and the arm's drive holds it
    /// ([`crate::safety::PlantGuard::restarted`]).
    pub fn stop_afresh(&mut self) {
        self.guard = self.guard.restarted();
    }

    /// An error if the arm's state, after tick `tick` was applied, is no
    /// longer finite.
    pub fn check_finite(&self, tick: u64) -> Result<(), Diverged> {
        let s = self.arm.state();
        if s.q.iter().chain(s.dq.iter()).all(|x| x.is_finite()) {
            Ok(())
        } else {
            Err(Diverged {
                arm: self.id,
                tick,
                tau_max: self.applied.amax(),
            })
        }
    }

    /// An error if this plant's safe stop, up to tick `tick`, has lasted
    /// longer than allowed.
    pub fn check_safe_stop(&self, tick: u64) -> Result<(), PlantError> {
        match self.guard.safe_stop_exceeded() {
            None => Ok(()),
            Some(ticks) => Err(PlantError::SafeStop {
                arm: self.id,
                tick,
                ticks,
                max: self.guard.max_safe_stop_ticks(),
                why: match self.guard.last_refused() {
                    // Refused during this safe stop: that is why.
                    Some(k) if k + ticks + self.guard.watchdog().watchdog_ticks() > tick => {
                        SafeStopCause::NotFinite(k)
                    }
                    _ => SafeStopCause::Missing,
                },
            }),
        }
    }

    pub fn arm(&self) -> &SimulatedArm<N> {
        &self.arm
    }
}

/// The leader's controller behind its ports.
#[derive(Debug, Clone)]
pub struct LeaderTask<const N: usize> {
    leader: Leader<N>,
    period: f64,
}

impl<const N: usize> LeaderTask<N> {
    /// The leader's published state and the command for its own arm;
    /// `trig`: the sines and cosines of `m.q` if known
    /// ([`JointTrig::of`], e.g. its plant's), the same bits as without.
    pub fn step(&self, m: &Measurement, trig: Option<&JointTrig<N>>) -> (LeaderState, Command) {
        let tau = self.torque(m, trig);
        let state = LeaderState {
            tick: m.tick,
            sender: 0,
            dof: N as u32,
            sent_ns: 0,
            q: m.q,
            dq: m.dq,
        };
        (
            state,
            Command {
                tick: m.tick,
                sender: 0,
                dof: N as u32,
                sent_ns: 0,
                tau,
            },
        )
    }

    /// The command's torque of [`LeaderTask::step`] alone.
    #[inline]
    pub fn torque(&self, m: &Measurement, trig: Option<&JointTrig<N>>) -> Joints {
        let (q, dq) = (unpack::<N>(&m.q), unpack::<N>(&m.dq));
        pack(
            &self
                .leader
                .command_at(m.tick as f64 * self.period, &q, &dq, trig),
        )
    }

    pub fn leader(&self) -> &Leader<N> {
        &self.leader
    }
}

/// One agent's controller behind its ports.
#[derive(Debug, Clone)]
pub struct AgentTask<const N: usize> {
    /// Agent number i (1-based).
    pub id: u32,
    controller: AgentController<N>,
    /// In-neighbours' agent numbers, in the controller's order.
    neighbours: Vec<u32>,
    samples: Vec<NeighbourSample<N>>,
    before_start: Vec<NeighbourSample<N>>,
    leader_before_start: NeighbourSample<N>,
    exchange: ExchangePolicy,
    period: f64,
    /// Tick of the last update of Θ̂ (to tell the estimator about lost
    /// samples and frozen ticks).
    last_tick: Option<u64>,
}

impl<const N: usize> AgentTask<N> {
    /// In-neighbours' agent numbers.
    pub fn neighbours(&self) -> &[u32] {
        &self.neighbours
    }

    pub fn pinned(&self) -> bool {
        self.controller.pinned()
    }

    pub fn controller(&self) -> &AgentController<N> {
        &self.controller
    }

    pub fn controller_mut(&mut self) -> &mut AgentController<N> {
        &mut self.controller
    }

    pub fn exchange(&self) -> ExchangePolicy {
        self.exchange
    }

    /// Resumes a restarted agent from the estimator state it published
    /// after tick `tick` (the next step sees the gap since then).
    pub fn resume_from(&mut self, tick: u64, state: armada_agents::estimator::EstimatorState<N>) {
        self.controller.estimator_mut().restore(state);
        self.last_tick = Some(tick);
    }

    /// One tick. `neighbours[n]` is the message of `self.neighbours()[n]` of
    /// the tick the exchange policy needs ([`NeighbourSample::needed_tick`]);
    /// `leader` likewise. Under previous-tick at k = 0 both are ignored and
    /// the scenario's initial states stand in for tick −1.
    ///
    /// `adapt` false freezes Θ̂ this tick (an input older than its bound);
    /// the next adapting tick restarts the estimator's filters, as after
    /// lost samples. `trig`: the sines and cosines of `m.q` if known
    /// ([`JointTrig::of`], e.g. its plant's), the same bits as without.
    pub fn step(
        &mut self,
        m: &Measurement,
        trig: Option<&JointTrig<N>>,
        leader: Option<&LeaderState>,
        neighbours: &[NeighbourState],
        adapt: bool,
    ) -> (Command, NeighbourState, AgentOutput<N>) {
        let first = m.tick == 0;
        let before = self.exchange == ExchangePolicy::PreviousTick && first;
        let leader_sample = if before {
            self.leader_before_start
        } else {
            leader.map_or(self.leader_before_start, |l| NeighbourSample {
                q: unpack(&l.q),
                dq: unpack(&l.dq),
                tau_c: Vector::<N>::zeros(),
            })
        };
        let leader_used = leader_sample.as_used(self.exchange, self.period);
        for (n, slot) in self.samples.iter_mut().enumerate() {
            let sample = match neighbours.get(n) {
                Some(msg) if !before => NeighbourSample {
                    q: unpack(&msg.q),
                    dq: unpack(&msg.dq),
                    tau_c: unpack(&msg.tau_c),
                },
                _ => self.before_start[n],
            };
            *slot = sample.as_used(self.exchange, self.period);
        }
        let (q, dq) = (unpack::<N>(&m.q), unpack::<N>(&m.dq));
        let tau_prev = unpack::<N>(&m.tau_applied);
        let inputs = AgentInputs {
            q: &q,
            dq: &dq,
            tau_applied_prev: if first { None } else { Some(&tau_prev) },
            gap: self
                .last_tick
                .map_or(1, |t| m.tick.saturating_sub(t).max(1)),
            adapt,
            leader: Some((&leader_used.q, &leader_used.dq)),
            neighbours: &self.samples,
        };
        let out = self.controller.step_at(&inputs, trig);
        if adapt {
            self.last_tick = Some(m.tick);
        }
        let dof = N as u32;
        let command = Command {
            tick: m.tick,
            sender: self.id,
            dof,
            sent_ns: 0,
            tau: pack(&out.tau),
        };
        let state = NeighbourState {
            tick: m.tick,
            sender: self.id,
            dof,
            sent_ns: 0,
            q: m.q,
            dq: m.dq,
            tau_c: pack(&out.tau_c),
        };
        (command, state, out)
    }
}

/// Every task of a scenario.
#[derive(Debug, Clone)]
pub struct System<const N: usize> {
    pub period: f64,
    pub exchange: ExchangePolicy,
    pub leader: LeaderTask<N>,
    /// `agents[i]` is agent i+1.
    pub agents: Vec<AgentTask<N>>,
    /// `plants[0]` is the leader's arm, `plants[i]` agent i's.
    pub plants: Vec<PlantTask<N>>,
    /// `input_bounds[i][j]`: agent i+1's input j, in the recorded order
    /// (the leader if pinned, then the in-neighbours), is stale when older
    /// than `.0` ticks (adaptation freezes) and lost when older than `.1`
    /// (the command is withheld; `u64::MAX`: never; docs/safety.md).
    pub input_bounds: Vec<Vec<(u64, u64)>>,
}

/// Every agent's input bounds in the recorded input order.
pub fn input_bounds(s: &Scenario) -> Vec<Vec<(u64, u64)>> {
    (0..s.agent_count())
        .map(|i| {
            let to = i as u32 + 1;
            let leader = (s.graph.pinning(i) > 0.0).then_some(0u32);
            let neighbours = s.graph.in_neighbours(i).iter().map(|&(j, _)| j as u32 + 1);
            leader
                .into_iter()
                .chain(neighbours)
                .map(|from| s.safety.edge_ticks(from, to, s.period))
                .collect()
        })
        .collect()
}

fn geometry<const N: usize>(s: &Scenario) -> Result<Geometry<N>, ScenarioError> {
    Geometry::new(
        array(&s.arm.length),
        array(&s.arm.com),
        array(&s.arm.inertia),
        s.arm.gravity,
    )
    .map_err(|e| ScenarioError::field("arm", e.to_string()))
}

fn plant<const N: usize>(
    s: &Scenario,
    id: u32,
    masses: &[f64],
    q0: Vector<N>,
    dq0: Vector<N>,
    field: &str,
) -> Result<PlantTask<N>, ScenarioError> {
    let model = ArmModel::new(geometry::<N>(s)?, vector(masses))
        .map_err(|e| ScenarioError::field(field, e.to_string()))?;
    let bad = |e: armada_plant::ModelError| ScenarioError::field("arm", e.to_string());
    let arm = SimulatedArm::new(model, ArmState { q: q0, dq: dq0 })
        .with_substeps(s.substeps)
        .map_err(bad)?
        .with_damping(vector(&s.arm.damping))
        .map_err(bad)?;
    Ok(PlantTask {
        id,
        arm,
        guard: PlantGuard::new(&s.safety, s.period)?,
        applied: Vector::<N>::zeros(),
        period: s.period,
    })
}

fn agent_task<const N: usize>(
    s: &Scenario,
    index: usize,
    spec: &AgentSpec,
    leader_start: NeighbourSample<N>,
) -> Result<AgentTask<N>, ScenarioError> {
    let field = format!("agents[{index}]");
    let g = &spec.gains;
    let gains = AgentGains {
        sliding: SlidingGains {
            rho: g.rho,
            lambda: vector(&g.lambda),
        },
        k: vector(&g.k),
        eta: g.eta,
        sign_mode: s.sign_mode,
        torque_limit: g.torque_limit.as_ref().map(|t| vector(t)),
    };
    let e = &spec.estimator;
    let params = EstimatorParams {
        kappa: e.kappa,
        kff: e.kff,
        w0: e.w,
        gamma: vector(&e.gamma),
        omega1: e.omega1,
        omega2: e.omega2,
        theta0: vector(&e.theta0),
        discretisation: e.discretisation,
    };
    let controller = AgentController::new(index, &s.graph, geometry(s)?, gains, params, s.period)
        .map_err(|err| ScenarioError::field(field, err.to_string()))?;
    let in_n = s.graph.in_neighbours(index);
    let before_start = in_n
        .iter()
        .map(|&(j, _)| {
            let a = &s.agents[j];
            NeighbourSample::before_start(&vector(&a.q0), &vector(&a.dq0), s.period)
        })
        .collect::<Vec<_>>();
    Ok(AgentTask {
        id: index as u32 + 1,
        controller,
        neighbours: in_n.iter().map(|&(j, _)| j as u32 + 1).collect(),
        samples: before_start.clone(),
        before_start,
        leader_before_start: leader_start,
        exchange: s.exchange,
        period: s.period,
        last_tick: None,
    })
}

impl<const N: usize> System<N> {
    /// Builds every task; fails with the field at fault.
    pub fn new(s: &Scenario) -> Result<Self, ScenarioError> {
        if s.dof != N {
            return Err(ScenarioError::field(
                "dof",
                format!("is {}, built for {N}", s.dof),
            ));
        }
        let joints: Vec<JointReference> = s
            .leader
            .reference
            .iter()
            .map(|(offset, terms)| JointReference {
                offset: *offset,
                terms: terms
                    .iter()
                    .map(|t| SineTerm {
                        amplitude: t.amplitude,
                        omega: t.omega,
                        phase: t.phase,
                    })
                    .collect(),
            })
            .collect();
        let joints: [JointReference; N] = joints
            .try_into()
            .map_err(|_| ScenarioError::field("leader.reference", "wrong number of joints"))?;
        let reference = Reference::new(joints)
            .map_err(|e| ScenarioError::field("leader.reference", e.to_string()))?;
        let leader_model = ArmModel::new(geometry::<N>(s)?, vector(&s.leader.masses))
            .map_err(|e| ScenarioError::field("leader.masses", e.to_string()))?;
        let leader = Leader::new(
            leader_model,
            reference,
            LeaderGains {
                kp: s.leader.kp,
                kd: s.leader.kd,
            },
        )
        .map_err(|e| ScenarioError::field("leader", e.to_string()))?;
        let (lq, ldq) = leader.initial_state();
        let mut plants = vec![plant(s, 0, &s.leader.masses, lq, ldq, "leader.masses")?];
        let leader_start = NeighbourSample::before_start(&lq, &ldq, s.period);
        let mut agents = Vec::with_capacity(s.agents.len());
        for (i, a) in s.agents.iter().enumerate() {
            let field = format!("agents[{i}].masses");
            plants.push(plant(
                s,
                i as u32 + 1,
                &a.masses,
                vector(&a.q0),
                vector(&a.dq0),
                &field,
            )?);
            agents.push(agent_task(s, i, a, leader_start)?);
        }
        Ok(Self {
            period: s.period,
            exchange: s.exchange,
            leader: LeaderTask {
                leader,
                period: s.period,
            },
            agents,
            plants,
            input_bounds: input_bounds(s),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bits(j: &Joints) -> Vec<u64> {
        j.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn a_plant_writes_its_sample_slot_as_from_its_measurement() {
        let s = Scenario::paper();
        let mut system = System::<2>::new(&s).expect("system");
        for k in 0..50u64 {
            for p in &mut system.plants {
                let code = 0x0100_0000 | p.id;
                let via = Slot::sample(code, &p.measure(k));
                let mut direct = Slot {
                    q: [f64::NAN; MAX_DOF],
                    tau: [1.0; MAX_DOF],
                    ..Slot::default()
                };
                p.write_sample(k, code, &mut direct);
                assert_eq!(direct, via, "tick {k}");
                assert_eq!(
                    [bits(&direct.q), bits(&direct.dq), bits(&direct.x)],
                    [bits(&via.q), bits(&via.dq), bits(&via.x)]
                );
                let tau = [10.0 - k as f64, -3.0, 0.0, 0.0, 0.0, 0.0, 0.0];
                let command = Command {
                    tick: k,
                    sender: p.id,
                    dof: 2,
                    sent_ns: 0,
                    tau,
                };
                p.apply(k, true, &command);
            }
        }
    }

    #[test]
    fn the_leader_torque_is_that_of_its_step_with_or_without_the_sines() {
        let s = Scenario::paper();
        let mut system = System::<2>::new(&s).expect("system");
        for k in 0..50u64 {
            let plant = &mut system.plants[0];
            let m = plant.measure(k);
            let trig = plant.arm().joint_trig().copied();
            assert!(trig.is_some());
            let (_, command) = system.leader.step(&m, None);
            assert_eq!(bits(&system.leader.torque(&m, None)), bits(&command.tau));
            assert_eq!(
                bits(&system.leader.torque(&m, trig.as_ref())),
                bits(&command.tau)
            );
            plant.apply(k, true, &command);
        }
    }
}
