//! The run's topology, built once from a scenario and a placement: which
//! executor runs which task, where every task's output lives (its slot in
//! one of its executor's two frames), whom each task listens to, which
//! executors each executor must hear from, and what every shared-memory
//! service must offer (subscribers, nodes). Identities are typed
//! ([`TaskRef`], [`ExecutorId`], [`Port`]); nothing here is parsed from a
//! name, and no fan-out is limited by a constant.
//!
//! Each executor publishes at most two frames per tick: its plants'
//! samples ([`Port::Samples`], sent at the frame start) and its
//! controllers' outputs ([`Port::Control`], state, τ_c and command of its
//! leader and agents, sent when the last of them is done). Tasks of the
//! same executor read each other's slots directly.

use std::collections::HashMap;
use std::fmt;

use armada_agents::ExchangePolicy;

use crate::realtime::placement::{Placement, TaskRef};
use crate::record::{Role, TaskName};
use crate::scenario::Scenario;

/// Index of an executor in the placement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ExecutorId(pub usize);

/// One of an executor's two output frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Port {
    /// Plant samples, sent at the frame start.
    Samples,
    /// Leader and agent outputs (state, τ_c, command).
    Control,
}

impl Port {
    pub fn name(self) -> &'static str {
        match self {
            Port::Samples => "samples",
            Port::Control => "control",
        }
    }
}

/// Where a task's output of a tick lives: slot `slot` of executor
/// `executor`'s frame `port`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Location {
    pub executor: ExecutorId,
    pub port: Port,
    pub slot: usize,
}

/// A service: one executor's frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct FrameId {
    pub executor: ExecutorId,
    pub port: Port,
}

impl FrameId {
    /// The service name under the run id: `frame/<executor>/<port>`.
    pub fn service(&self) -> String {
        format!("frame/{}/{}", self.executor.0, self.port.name())
    }
}

/// What the shared-memory service of one frame must offer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameQos {
    /// Slots in the frame.
    pub slots: usize,
    /// Executors that subscribe to it, plus room for two inspection tools
    /// (`iox2 service hz`, a logger).
    pub subscribers: usize,
    /// Nodes that may open it: every executor of the run and the tools.
    pub nodes: usize,
}

/// Why a placement cannot run as frames.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TopologyError {
    #[error(
        "placement: executors {cycle} wait for each other's frames within a tick \
         (same-tick exchange needs the executors in dataflow order; regroup the agents \
         or use exchange = \"previous-tick\")"
    )]
    Cycle { cycle: String },
}

/// Topology of a run.
#[derive(Debug, Clone)]
pub struct Topology {
    exchange: ExchangePolicy,
    names: Vec<String>,
    /// Per executor: its plants and its controllers, in frame order.
    plants: Vec<Vec<u32>>,
    controls: Vec<Vec<TaskRef>>,
    location: HashMap<TaskRef, Location>,
    /// Per task: the tasks whose output it reads, with the tick offset
    /// (0: same tick, 1: previous tick).
    inputs: HashMap<TaskRef, Vec<(TaskRef, u64)>>,
    /// Per executor: the frames of other executors it reads.
    upstream: Vec<Vec<FrameId>>,
    /// Per frame: the executors that read it.
    consumers: HashMap<FrameId, Vec<ExecutorId>>,
    /// Per executor: the executors ahead of it on its core.
    ahead: Vec<Vec<ExecutorId>>,
    /// Frames are also read by a deployment's gateway (see
    /// [`Topology::bridged_by_gateways`]).
    bridged: bool,
    /// Slots of one agent's estimator snapshot in its control frame; 0
    /// when the run asks for none (see
    /// [`Topology::with_estimator_snapshots`]).
    snapshot_slots: usize,
}

impl Topology {
    /// Builds the topology of `placement` (already validated against `s`).
    pub fn new(s: &Scenario, placement: &Placement) -> Result<Self, TopologyError> {
        let n = s.agent_count();
        let pinned: Vec<bool> = (0..n).map(|i| s.graph.pinning(i) > 0.0).collect();
        let neighbours: Vec<Vec<u32>> = (0..n)
            .map(|i| {
                s.graph
                    .in_neighbours(i)
                    .iter()
                    .map(|&(j, _)| j as u32 + 1)
                    .collect()
            })
            .collect();
        Self::from_graph(s.exchange, &pinned, &neighbours, placement)
    }

    /// Builds the topology from the graph itself: `pinned[i]` and
    /// `neighbours[i]` (agent numbers) of agent i+1.
    pub fn from_graph(
        exchange: ExchangePolicy,
        pinned: &[bool],
        neighbours: &[Vec<u32>],
        placement: &Placement,
    ) -> Result<Self, TopologyError> {
        let mut location = HashMap::new();
        let mut plants = Vec::new();
        let mut controls = Vec::new();
        for (e, spec) in placement.executors.iter().enumerate() {
            let mut p = Vec::new();
            let mut c = Vec::new();
            for &t in &spec.tasks {
                let (port, slot) = match t {
                    TaskRef::Plant(i) => {
                        p.push(i);
                        (Port::Samples, p.len() - 1)
                    }
                    _ => {
                        c.push(t);
                        (Port::Control, c.len() - 1)
                    }
                };
                location.insert(
                    t,
                    Location {
                        executor: ExecutorId(e),
                        port,
                        slot,
                    },
                );
            }
            plants.push(p);
            controls.push(c);
        }
        let lag = match exchange {
            ExchangePolicy::SameTick => 0,
            ExchangePolicy::PreviousTick => 1,
        };
        let n = pinned.len() as u32;
        let mut inputs = HashMap::new();
        for i in 0..=n {
            let controller = if i == 0 {
                TaskRef::Leader
            } else {
                TaskRef::Agent(i)
            };
            inputs.insert(TaskRef::Plant(i), vec![(controller, 0)]);
        }
        inputs.insert(TaskRef::Leader, vec![(TaskRef::Plant(0), 0)]);
        for i in 1..=n {
            let mut v = vec![(TaskRef::Plant(i), 0)];
            if pinned[i as usize - 1] {
                v.push((TaskRef::Leader, lag));
            }
            for &j in &neighbours[i as usize - 1] {
                v.push((TaskRef::Agent(j), lag));
            }
            inputs.insert(TaskRef::Agent(i), v);
        }
        let execs = placement.executors.len();
        let mut upstream: Vec<Vec<FrameId>> = vec![Vec::new(); execs];
        let mut consumers: HashMap<FrameId, Vec<ExecutorId>> = HashMap::new();
        for (task, ins) in &inputs {
            let me = location[task].executor;
            for (src, _) in ins {
                let at = location[src];
                if at.executor == me {
                    continue;
                }
                let f = FrameId {
                    executor: at.executor,
                    port: at.port,
                };
                if !upstream[me.0].contains(&f) {
                    upstream[me.0].push(f);
                }
                let c = consumers.entry(f).or_default();
                if !c.contains(&me) {
                    c.push(me);
                }
            }
        }
        for u in &mut upstream {
            u.sort();
        }
        for c in consumers.values_mut() {
            c.sort();
        }
        let ahead = placement
            .ledger_seats()
            .into_iter()
            .map(|seat| seat.ahead.into_iter().map(ExecutorId).collect())
            .collect();
        let t = Self {
            exchange,
            names: placement.executors.iter().map(|e| e.name.clone()).collect(),
            plants,
            controls,
            location,
            inputs,
            upstream,
            consumers,
            ahead,
            bridged: false,
            snapshot_slots: 0,
        };
        t.check_same_tick_order()?;
        Ok(t)
    }

    /// The same topology, for one host of a deployment: its frame services
    /// let a gateway buffer more frames than an executor does, so that a
    /// starved gateway forwards its backlog instead of losing it, and a
    /// task does not wait within its tick for a frame of another executor
    /// (another host's, carried by the gateway): it takes the newest that
    /// has come, and its age is the input's staleness.
    pub fn bridged_by_gateways(mut self) -> Self {
        self.bridged = true;
        self
    }

    /// The same topology, with every agent's estimator state after each
    /// tick in its executor's control frame (after the controllers' slots,
    /// [`EstimatorSnapshot::frame_slots`] slots an agent, in the
    /// controllers' order), for a supervisor that restarts a killed agent
    /// from it (`armada hil`). Each such frame counts one subscriber more:
    /// the supervisor's.
    ///
    /// [`EstimatorSnapshot::frame_slots`]: crate::messages::EstimatorSnapshot::frame_slots
    pub fn with_estimator_snapshots(mut self, dof: usize) -> Self {
        self.snapshot_slots = crate::messages::EstimatorSnapshot::frame_slots(dof);
        self
    }

    /// Where agent `agent`'s estimator snapshot lives in its executor's
    /// control frame, if the run asks for snapshots.
    pub fn snapshot_at(&self, agent: u32) -> Option<std::ops::Range<usize>> {
        if self.snapshot_slots == 0 {
            return None;
        }
        let at = self.location.get(&TaskRef::Agent(agent))?;
        let controls = &self.controls[at.executor.0];
        let before = controls[..at.slot]
            .iter()
            .filter(|t| matches!(t, TaskRef::Agent(_)))
            .count();
        let first = controls.len() + before * self.snapshot_slots;
        Some(first..first + self.snapshot_slots)
    }

    /// Agents of executor `e` (their snapshots are in its control frame).
    fn agents_on(&self, e: ExecutorId) -> usize {
        self.controls[e.0]
            .iter()
            .filter(|t| matches!(t, TaskRef::Agent(_)))
            .count()
    }

    /// Whether frame `f` carries estimator snapshots.
    pub fn carries_snapshots(&self, f: FrameId) -> bool {
        f.port == Port::Control && self.snapshot_slots > 0 && self.agents_on(f.executor) > 0
    }

    /// Whether frame `f` is published: it has slots and someone reads it
    /// (another executor, or the supervisor its snapshots).
    pub fn published(&self, f: FrameId) -> bool {
        self.slots(f) > 0 && (!self.consumers(f).is_empty() || self.carries_snapshots(f))
    }

    /// Whether a deployment's gateways read these frames too.
    pub fn bridged(&self) -> bool {
        self.bridged
    }

    /// Same-tick control frames must not wait on each other in a cycle: an
    /// executor's control frame is sent when its last controller is done.
    fn check_same_tick_order(&self) -> Result<(), TopologyError> {
        let n = self.names.len();
        // e → f when a controller of e needs a same-tick control output of f.
        let mut edges = vec![Vec::new(); n];
        for (task, ins) in &self.inputs {
            if matches!(task, TaskRef::Plant(_)) {
                continue;
            }
            let me = self.location[task].executor.0;
            for (src, lag) in ins {
                let at = self.location[src];
                if *lag == 0 && at.port == Port::Control && at.executor.0 != me {
                    edges[me].push(at.executor.0);
                }
            }
        }
        // Depth-first search for a cycle.
        let mut state = vec![0u8; n];
        fn visit(v: usize, e: &[Vec<usize>], st: &mut [u8], path: &mut Vec<usize>) -> bool {
            st[v] = 1;
            path.push(v);
            for &w in &e[v] {
                if st[w] == 1 {
                    path.push(w);
                    return true;
                }
                if st[w] == 0 && visit(w, e, st, path) {
                    return true;
                }
            }
            path.pop();
            st[v] = 2;
            false
        }
        for v in 0..n {
            let mut path = Vec::new();
            if state[v] == 0 && visit(v, &edges, &mut state, &mut path) {
                let start = path
                    .iter()
                    .position(|&x| Some(&x) == path.last())
                    .unwrap_or(0);
                let cycle = path[start..]
                    .iter()
                    .map(|&x| format!("{:?}", self.names[x]))
                    .collect::<Vec<_>>()
                    .join(" -> ");
                return Err(TopologyError::Cycle { cycle });
            }
        }
        Ok(())
    }

    pub fn exchange(&self) -> ExchangePolicy {
        self.exchange
    }

    /// Number of executors.
    pub fn executors(&self) -> usize {
        self.names.len()
    }

    pub fn name(&self, e: ExecutorId) -> &str {
        &self.names[e.0]
    }

    /// Executor `e`'s plants (arm indices), in frame order.
    pub fn plants(&self, e: ExecutorId) -> &[u32] {
        &self.plants[e.0]
    }

    /// Executor `e`'s leader and agents, in frame order.
    pub fn controls(&self, e: ExecutorId) -> &[TaskRef] {
        &self.controls[e.0]
    }

    /// Where `task`'s output lives.
    pub fn location(&self, task: TaskRef) -> Location {
        self.location[&task]
    }

    /// The executor that runs `task`.
    pub fn executor_of(&self, task: TaskRef) -> ExecutorId {
        self.location[&task].executor
    }

    /// The tasks `task` reads, each with its tick offset (0 = same tick).
    pub fn inputs(&self, task: TaskRef) -> &[(TaskRef, u64)] {
        self.inputs.get(&task).map_or(&[], Vec::as_slice)
    }

    /// The monitored tasks whose same-tick output `task` needs,
    /// transitively: a plant's command comes with its controller's control
    /// frame (every controller of that executor), a
    /// controller needs its sample (`sample/<i>`), and an agent under
    /// same-tick exchange also its leader and in-neighbours.
    pub fn upstream_monitors(&self, task: TaskName) -> Vec<TaskName> {
        let direct = |t: TaskName| -> Vec<TaskName> {
            let as_ref = match t.role {
                // A command reaches its plant with its whole control frame:
                // every controller of that frame is upstream.
                Role::Plant => {
                    let controller = if t.id == 0 {
                        TaskRef::Leader
                    } else {
                        TaskRef::Agent(t.id)
                    };
                    let e = self.executor_of(controller);
                    return self.controls(e).iter().map(|&c| TaskName::of(c)).collect();
                }
                Role::Sample => return Vec::new(),
                Role::Leader => TaskRef::Leader,
                Role::Agent => TaskRef::Agent(t.id),
            };
            self.inputs(as_ref)
                .iter()
                .filter(|(_, lag)| *lag == 0)
                .map(|&(src, _)| match src {
                    TaskRef::Plant(i) => TaskName {
                        role: Role::Sample,
                        id: i,
                    },
                    other => TaskName::of(other),
                })
                .collect()
        };
        let mut seen = Vec::new();
        let mut stack = direct(task);
        while let Some(t) = stack.pop() {
            if t != task && !seen.contains(&t) {
                seen.push(t);
                stack.extend(direct(t));
            }
        }
        seen
    }

    /// Frames of other executors that `e` reads.
    pub fn upstream(&self, e: ExecutorId) -> &[FrameId] {
        &self.upstream[e.0]
    }

    /// Executors that read frame `f`.
    pub fn consumers(&self, f: FrameId) -> &[ExecutorId] {
        self.consumers.get(&f).map_or(&[], Vec::as_slice)
    }

    /// The frames `e` publishes (those with at least one slot).
    pub fn frames_of(&self, e: ExecutorId) -> impl Iterator<Item = FrameId> + '_ {
        [Port::Samples, Port::Control]
            .into_iter()
            .filter(move |p| {
                self.slots(FrameId {
                    executor: e,
                    port: *p,
                }) > 0
            })
            .map(move |port| FrameId { executor: e, port })
    }

    /// Slots of frame `f`.
    pub fn slots(&self, f: FrameId) -> usize {
        match f.port {
            Port::Samples => self.plants[f.executor.0].len(),
            Port::Control => {
                self.controls[f.executor.0].len() + self.agents_on(f.executor) * self.snapshot_slots
            }
        }
    }

    /// What frame `f`'s service must offer. Every process of a run computes
    /// the same values, so opening never conflicts with creating.
    pub fn qos(&self, f: FrameId) -> FrameQos {
        FrameQos {
            slots: self.slots(f),
            subscribers: self.consumers(f).len() + 2 + usize::from(self.carries_snapshots(f)),
            nodes: self.executors() + 4,
        }
    }

    /// The executors ahead of `e` on its core (higher priority, same CPU).
    pub fn ahead(&self, e: ExecutorId) -> &[ExecutorId] {
        &self.ahead[e.0]
    }
}

impl fmt::Display for Topology {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (e, name) in self.names.iter().enumerate() {
            let up: Vec<String> = self.upstream[e]
                .iter()
                .map(|u| format!("{}/{}", self.names[u.executor.0], u.port.name()))
                .collect();
            writeln!(
                f,
                "executor {name}: {} plants, {} controllers, reads {}",
                self.plants[e].len(),
                self.controls[e].len(),
                if up.is_empty() {
                    "nothing".into()
                } else {
                    up.join(", ")
                }
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(name: &str) -> Scenario {
        let text = std::fs::read_to_string(format!(
            "{}/scenarios/{name}.toml",
            env!("CARGO_MANIFEST_DIR")
        ))
        .expect("scenario");
        Scenario::from_toml(&text).expect("valid")
    }

    #[test]
    fn default_placement_has_one_frame_each_way() {
        let s = scenario("chain8");
        assert_eq!(s.agent_count(), 8);
        let p = Placement::default_for(&s);
        let t = Topology::new(&s, &p).expect("topology");
        if t.executors() == 2 {
            let plants = ExecutorId(0);
            let control = ExecutorId(1);
            assert_eq!(t.plants(plants).len(), 9);
            assert_eq!(t.controls(control).len(), 9);
            assert_eq!(
                t.upstream(control),
                &[FrameId {
                    executor: plants,
                    port: Port::Samples
                }]
            );
            assert_eq!(
                t.upstream(plants),
                &[FrameId {
                    executor: control,
                    port: Port::Control
                }]
            );
            let q = t.qos(FrameId {
                executor: control,
                port: Port::Control,
            });
            assert_eq!((q.slots, q.subscribers, q.nodes), (9, 3, 6));
        }
    }

    #[test]
    fn per_agent_fan_out_follows_the_graph_with_no_fixed_limit() {
        // A star of 40: every other agent listens to the pinned hub.
        let n = 40;
        let text = std::fs::read_to_string(format!(
            "{}/scenarios/chain8.toml",
            env!("CARGO_MANIFEST_DIR")
        ))
        .expect("chain8");
        let text = text
            .replace("kind = \"chain\"", "kind = \"star\"")
            .replace("agents = 8", &format!("agents = {n}"));
        let s = Scenario::from_toml(&text).expect("star scenario");
        let hub = (0..n)
            .find(|&i| s.graph.pinning(i) > 0.0)
            .expect("a pinned hub") as u32
            + 1;
        let p = Placement::per_agent(&s);
        let t = Topology::new(&s, &p).expect("topology");
        let f = FrameId {
            executor: t.executor_of(TaskRef::Agent(hub)),
            port: Port::Control,
        };
        // The hub's frame is read by the plants and by every other agent.
        assert_eq!(t.consumers(f).len(), n);
        assert_eq!(t.qos(f).subscribers, n + 2);
        assert_eq!(
            t.qos(f).nodes,
            n + 2 + 4,
            "plants, leader, agents and tools"
        );
    }

    #[test]
    fn estimator_snapshots_follow_the_controllers_in_their_agents_control_frames() {
        let s = scenario("chain8");
        let control = |e: ExecutorId| FrameId {
            executor: e,
            port: Port::Control,
        };
        // No snapshots unless asked for.
        let plain = Topology::new(&s, &Placement::default_for(&s)).expect("topology");
        assert_eq!(plain.snapshot_at(1), None);
        // All agents on one executor: eight snapshots after the nine
        // controllers' slots, in the controllers' order.
        let order = s.graph.topological_order().map(|i| i as u32 + 1);
        let one = Topology::new(&s, &Placement::single(8, order))
            .expect("topology")
            .with_estimator_snapshots(s.dof);
        let per = crate::messages::EstimatorSnapshot::frame_slots(s.dof);
        let f = control(ExecutorId(0));
        assert_eq!(one.controls(ExecutorId(0)).len(), 9);
        assert_eq!(one.slots(f), 9 + 8 * per);
        let order: Vec<u32> = one
            .controls(ExecutorId(0))
            .iter()
            .filter_map(|t| match t {
                TaskRef::Agent(i) => Some(*i),
                _ => None,
            })
            .collect();
        for (j, &i) in order.iter().enumerate() {
            assert_eq!(one.snapshot_at(i), Some(9 + j * per..9 + (j + 1) * per));
        }
        assert!(one.carries_snapshots(f) && one.published(f));
        // One executor an agent (as `armada hil` runs them): the leader's
        // frame carries none; an agent's is published for the supervisor
        // even when no executor reads it, and counts its subscriber.
        let hil = Topology::new(&s, &Placement::per_agent_on(&s, |_| 1))
            .expect("topology")
            .with_estimator_snapshots(s.dof);
        let leader = control(hil.executor_of(TaskRef::Leader));
        assert!(!hil.carries_snapshots(leader));
        assert_eq!(hil.slots(leader), 1);
        let last = (1..=8)
            .map(|i| control(hil.executor_of(TaskRef::Agent(i))))
            .find(|f| hil.consumers(*f).len() == 1)
            .expect("an agent only its plant listens to");
        assert_eq!(hil.slots(last), 1 + per);
        assert_eq!(hil.qos(last).subscribers, 1 + 2 + 1);
        let i = match hil.controls(last.executor) {
            [TaskRef::Agent(i)] => *i,
            other => panic!("one agent expected, got {other:?}"),
        };
        assert_eq!(hil.snapshot_at(i), Some(1..1 + per));
    }

    #[test]
    fn upstream_of_a_plant_is_its_controller_and_their_inputs() {
        let s = scenario("paper");
        let p = Placement::default_for(&s);
        let t = Topology::new(&s, &p).expect("topology");
        let name = |role, id| TaskName { role, id };
        let up = t.upstream_monitors(name(Role::Plant, 1));
        assert!(up.contains(&name(Role::Agent, 1)));
        assert!(
            up.contains(&name(Role::Agent, 2)),
            "agent 1 listens to agent 2"
        );
        assert!(
            up.contains(&name(Role::Sample, 1)),
            "the sample feeds agent 1"
        );
        assert!(up.contains(&name(Role::Leader, 0)), "agent 2 is pinned");
        assert!(
            !up.contains(&name(Role::Plant, 2)),
            "another plant's command is not upstream"
        );
    }
}
