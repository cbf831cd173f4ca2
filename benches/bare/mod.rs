//! The paper scenario's closed loop with nothing but its arithmetic: the
//! leader's law, the agents' control steps with their estimators, and the
//! arms' RK4 steps, called directly in the order a lockstep tick runs
//! them, without the frame engine (no slots, freshness checks, safety
//! layer, stall accounting or records). It is the floor under a lockstep
//! tick's cost: what a tick would cost if the engine cost nothing.
//!
//! Shared by `benches/sim_speed.rs` and `examples/bare_ticks.rs`.

use armada::system::System;
use armada_agents::{AgentController, AgentInputs, ExchangePolicy, Leader, NeighbourSample};
use armada_plant::SimulatedArm;
use armada_plant::math::Vector;

/// The paper's tasks, taken out of its [`System`].
#[derive(Clone, Debug)]
pub struct Bare {
    period: f64,
    leader: Leader<2>,
    arms: Vec<SimulatedArm<2>>,
    /// `(agent number, in-neighbours' agent numbers, controller)`, in the
    /// order a tick runs them.
    agents: Vec<(usize, Vec<usize>, AgentController<2>)>,
}

impl Bare {
    /// The tasks of `system` (same-tick exchange only), its arms without
    /// their safety layers.
    pub fn of(system: &System<2>) -> Result<Self, String> {
        if system.exchange != ExchangePolicy::SameTick {
            return Err("this program runs same-tick exchange".into());
        }
        // Same-tick exchange: an agent runs after its in-neighbours.
        let mut pending: Vec<_> = system.agents.iter().collect();
        let mut agents = Vec::new();
        while !pending.is_empty() {
            let i = pending
                .iter()
                .position(|a| {
                    a.neighbours()
                        .iter()
                        .all(|&n| agents.iter().any(|(id, _, _)| *id == n as usize))
                })
                .ok_or("the graph has a cycle")?;
            let a = pending.remove(i);
            let neighbours = a.neighbours().iter().map(|&n| n as usize).collect();
            agents.push((a.id as usize, neighbours, a.controller().clone()));
        }
        Ok(Self {
            period: system.period,
            leader: system.leader.leader().clone(),
            arms: system.plants.iter().map(|p| p.arm().clone()).collect(),
            agents,
        })
    }
}

/// `ticks` ticks of the closed loop.
#[inline(never)]
pub fn bare_loop(b: &mut Bare, ticks: u64) {
    let n = b.arms.len();
    let mut applied = vec![Vector::<2>::zeros(); n];
    let mut tau = vec![Vector::<2>::zeros(); n];
    let mut tau_c = vec![Vector::<2>::zeros(); n];
    let mut inputs: Vec<NeighbourSample<2>> = Vec::with_capacity(n);
    for k in 0..ticks {
        let s0 = *b.arms[0].state();
        tau[0] = b
            .leader
            .command_at(k as f64 * b.period, &s0.q, &s0.dq, b.arms[0].joint_trig());
        for (id, neighbours, ctl) in &mut b.agents {
            inputs.clear();
            inputs.extend(neighbours.iter().map(|&j| NeighbourSample {
                q: b.arms[j].state().q,
                dq: b.arms[j].state().dq,
                tau_c: tau_c[j],
            }));
            let s = *b.arms[*id].state();
            let out = ctl.step_at(
                &AgentInputs {
                    q: &s.q,
                    dq: &s.dq,
                    tau_applied_prev: (k > 0).then_some(&applied[*id]),
                    gap: 1,
                    adapt: true,
                    leader: Some((&s0.q, &s0.dq)),
                    neighbours: &inputs,
                },
                b.arms[*id].joint_trig(),
            );
            tau[*id] = out.tau;
            tau_c[*id] = out.tau_c;
        }
        for (i, arm) in b.arms.iter_mut().enumerate() {
            applied[i] = arm.step(&tau[i], b.period);
        }
    }
}

impl Bare {
    /// The arms' joint angles and velocities, arm by arm.
    pub fn states(&self) -> impl Iterator<Item = (&Vector<2>, &Vector<2>)> + '_ {
        self.arms.iter().map(|a| (&a.state().q, &a.state().dq))
    }
}
