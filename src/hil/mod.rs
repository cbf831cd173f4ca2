//! Hardware-in-the-loop rehearsal (`armada hil`): the plants run in their own
//! process on their own clock and never wait for the controllers; faults are
//! injected from a seeded, recorded plan.

pub mod child;
pub mod controller;
pub mod fault;
pub mod hardware;
pub mod lockstep;
pub mod plant_host;
pub mod supervisor;

use crate::realtime::placement::Placement;
use crate::scenario::Scenario;
use crate::topology::Topology;

/// The frame topology of a rehearsal: the plant host runs every plant,
/// the leader and each agent are executors (processes) of their own, and
/// each agent's control frame carries its estimator snapshot for the
/// supervisor.
pub fn topology(s: &Scenario) -> Result<Topology, String> {
    Topology::new(s, &Placement::per_agent_on(s, |_| 1))
        .map(|t| t.with_estimator_snapshots(s.dof))
        .map_err(|e| format!("hil: {e}"))
}
