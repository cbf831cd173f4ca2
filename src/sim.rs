//! Lockstep simulation on the simulated clock: every frame in dataflow
//! order, as fast as the CPU allows, bit-identical run to run.
//!
//! Frame k: plants sample at t_k; the leader publishes q_0, q̇_0 and commands
//! its arm; agents run in topological order (the pinned root first), each
//! with its in-neighbours' messages of the tick its exchange policy names;
//! plants hold the commands over [t_k, t_{k+1}).

use std::io;

use armada_agents::ExchangePolicy;

use crate::messages::{Command, LeaderState, Measurement, NeighbourState, pack};
use crate::record::{Record, Recorder};
use crate::system::{Diverged, System};

/// Why a simulation stopped early.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Io(#[from] io::Error),
    #[error(transparent)]
    Diverged(#[from] Diverged),
}

/// Progress callback: (ticks done, ticks total).
pub type Progress<'a> = &'a mut dyn FnMut(u64, u64);

/// Per-frame scratch state: the last messages of every task.
#[derive(Debug, Clone)]
struct Mailboxes {
    leader: LeaderState,
    leader_prev: LeaderState,
    /// `states[i]`: agent i+1's last NeighbourState.
    states: Vec<NeighbourState>,
    states_prev: Vec<NeighbourState>,
    commands: Vec<Command>,
    measurements: Vec<Measurement>,
    inputs: Vec<NeighbourState>,
}

impl<const N: usize> System<N> {
    /// Runs `ticks` frames in lockstep; records go to `recorder` when given.
    pub fn simulate(
        &mut self,
        ticks: u64,
        mut recorder: Option<&mut Recorder>,
        progress: Option<Progress<'_>>,
    ) -> Result<(), SimError> {
        let agents = self.agents.len();
        let dof = N as u32;
        let zero_state = NeighbourState {
            dof,
            ..Default::default()
        };
        let zero_leader = LeaderState {
            dof,
            ..Default::default()
        };
        let zero_command = Command {
            dof,
            ..Default::default()
        };
        let max_in = self
            .agents
            .iter()
            .map(|a| a.neighbours().len())
            .max()
            .unwrap_or(0);
        let mut mb = Mailboxes {
            leader: zero_leader,
            leader_prev: zero_leader,
            states: vec![zero_state; agents],
            states_prev: vec![zero_state; agents],
            commands: vec![zero_command; agents + 1],
            measurements: self.plants.iter().map(|p| p.measure(0)).collect(),
            inputs: vec![zero_state; max_in],
        };
        let mut progress = progress;
        for k in 0..ticks {
            self.frame(k, &mut mb, recorder.as_deref_mut())?;
            if let Some(p) = progress.as_mut()
                && (k % 1000 == 999 || k + 1 == ticks)
            {
                p(k + 1, ticks);
            }
        }
        Ok(())
    }

    fn frame(
        &mut self,
        k: u64,
        mb: &mut Mailboxes,
        mut rec: Option<&mut Recorder>,
    ) -> Result<(), SimError> {
        for (m, p) in mb.measurements.iter_mut().zip(&self.plants) {
            *m = p.measure(k);
        }
        let (leader, command) = self.leader.step(&mb.measurements[0]);
        mb.leader_prev = mb.leader;
        mb.leader = leader;
        mb.commands[0] = command;
        if self.exchange == ExchangePolicy::PreviousTick {
            mb.states_prev.copy_from_slice(&mb.states);
        }
        // Topological order: with L+B upper triangular, agent N first.
        for i in (0..self.agents.len()).rev() {
            let task = &mut self.agents[i];
            let (source, leader) = match self.exchange {
                ExchangePolicy::SameTick => (&mb.states, &mb.leader),
                ExchangePolicy::PreviousTick => (&mb.states_prev, &mb.leader_prev),
            };
            let n = task.neighbours().len();
            for (slot, &j) in mb.inputs.iter_mut().zip(task.neighbours()) {
                *slot = source[j as usize - 1];
            }
            let pinned = task.pinned().then_some(leader);
            let (command, state, out) = task.step(&mb.measurements[i + 1], pinned, &mb.inputs[..n]);
            mb.commands[i + 1] = command;
            mb.states[i] = state;
            if let Some(r) = rec.as_deref_mut() {
                r.push(Record::Agent {
                    tick: k,
                    agent: i as u32 + 1,
                    tau_c: pack(&out.tau_c),
                    theta: pack(&out.theta),
                    e_a: pack(&out.e_a),
                })?;
            }
        }
        for (i, plant) in self.plants.iter_mut().enumerate() {
            let applied = plant.apply(k, &mb.commands[i])?;
            if let Some(r) = rec.as_deref_mut() {
                let m = &mb.measurements[i];
                r.push(Record::Plant {
                    tick: k,
                    arm: i as u32,
                    q: m.q,
                    dq: m.dq,
                    tau: pack(&applied),
                })?;
            }
        }
        Ok(())
    }
}
