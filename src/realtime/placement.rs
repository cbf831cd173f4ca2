//! Placement: which executor (one real-time thread, or one OS process in
//! `--processes` mode) runs which tasks, pinned to which core.
//!
//! Within an executor, a frame runs its plants' samples first, then its
//! leader and agents in the listed order (which must respect the graph's
//! topological order), then waits for its plants' commands and applies them.
//!
//! Executors that share a core get SCHED_FIFO priorities in dataflow order
//! (plants, leader, agents in topological order: upstream first). An
//! executor that is waiting for a neighbour's message of this tick then
//! never keeps the neighbour from running on their shared core: the
//! neighbour wakes, preempts it, computes and publishes. With one priority
//! for all, a waiting executor spins on the core its producer needs until
//! its spin phase ends.

use std::collections::HashMap;

use armada_runtime::ledger::LedgerSeat;
use serde::Deserialize;

use crate::scenario::Scenario;

/// A task of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TaskRef {
    /// Arm i's plant (0 = the leader's arm).
    Plant(u32),
    Leader,
    /// Agent i (1-based).
    Agent(u32),
}

impl TaskRef {
    /// The task's name: `plant/<i>`, `leader/0`, `agent/<i>`.
    pub fn name(&self) -> String {
        match self {
            TaskRef::Plant(i) => format!("plant/{i}"),
            TaskRef::Leader => "leader/0".into(),
            TaskRef::Agent(i) => format!("agent/{i}"),
        }
    }

    /// The task as one number (a frame slot's writer): role in the top
    /// byte (1 plant, 2 leader, 3 agent), index below.
    pub fn code(&self) -> u32 {
        match *self {
            TaskRef::Plant(i) => (1 << 24) | i,
            TaskRef::Leader => 2 << 24,
            TaskRef::Agent(i) => (3 << 24) | i,
        }
    }

    /// Parses `plant/<i>`, `leader` (or `leader/0`), `agent/<i>`.
    pub fn parse(s: &str, agents: u32) -> Option<Self> {
        let (role, id) = s.split_once('/').unwrap_or((s, "0"));
        let id: u32 = id.parse().ok()?;
        match role {
            "plant" if id <= agents => Some(TaskRef::Plant(id)),
            "leader" if id == 0 => Some(TaskRef::Leader),
            "agent" if (1..=agents).contains(&id) => Some(TaskRef::Agent(id)),
            _ => None,
        }
    }
}

/// One executor.
#[derive(Debug, Clone, PartialEq)]
pub struct ExecutorSpec {
    pub name: String,
    pub cpu: Option<usize>,
    pub tasks: Vec<TaskRef>,
    /// SCHED_FIFO priority (when the host grants FIFO); see the module docs.
    pub priority: u8,
}

/// Highest executor priority; the host baseline runs one above.
pub const TOP_PRIORITY: u8 = 80;
/// Lowest priority an executor is given.
pub const BOTTOM_PRIORITY: u8 = 2;

/// Every executor of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Placement {
    pub executors: Vec<ExecutorSpec>,
}

/// Why a placement was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlacementError {
    #[error("placement is not valid TOML: {0}")]
    Parse(String),
    #[error(
        "placement executor {executor:?}: unknown task {task:?} (use plant/<i>, leader, agent/<i>)"
    )]
    UnknownTask { executor: String, task: String },
    #[error("placement: task {0} is placed twice")]
    Duplicate(String),
    #[error("placement: task {0} is not placed")]
    Missing(String),
    #[error(
        "placement executor {executor:?}: agent {agent} is listed before agent {neighbour}, which it listens to (same-tick exchange needs topological order)"
    )]
    Order {
        executor: String,
        agent: u32,
        neighbour: u32,
    },
    #[error(
        "placement executor {executor:?}: priority {priority} is outside {BOTTOM_PRIORITY}..={TOP_PRIORITY}"
    )]
    Priority { executor: String, priority: u8 },
    #[error("placement executor {executor:?}: cpu {cpu} does not exist (this host has {cpus})")]
    Cpu {
        executor: String,
        cpu: usize,
        cpus: usize,
    },
}

#[derive(Debug, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
struct RawPlacement {
    executor: Vec<RawExecutor>,
}

#[derive(Debug, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
struct RawExecutor {
    name: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    cpu: Option<usize>,
    tasks: Vec<String>,
    priority: Option<u8>,
}

impl ExecutorSpec {
    /// An executor at [`TOP_PRIORITY`] (placements assign the real one).
    pub fn new(name: &str, cpu: Option<usize>, tasks: Vec<TaskRef>) -> Self {
        Self {
            name: name.into(),
            cpu,
            tasks,
            priority: TOP_PRIORITY,
        }
    }
}

/// Cores this process may run on.
pub fn available_cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

impl Placement {
    /// The default: with two or more cores, plants on CPU 0 and the leader
    /// and agents (topological order) on CPU 1; with one core, one executor.
    pub fn default_for(s: &Scenario) -> Self {
        let n = s.agent_count() as u32;
        let plants: Vec<TaskRef> = (0..=n).map(TaskRef::Plant).collect();
        let mut control = vec![TaskRef::Leader];
        control.extend(
            s.graph
                .topological_order()
                .map(|i| TaskRef::Agent(i as u32 + 1)),
        );
        if available_cpus() >= 2 {
            Self {
                executors: vec![
                    ExecutorSpec::new("plants", Some(0), plants),
                    ExecutorSpec::new("control", Some(1), control),
                ],
            }
            .with_dataflow_priorities(s)
        } else {
            let mut tasks = plants;
            tasks.extend(control);
            Self {
                executors: vec![ExecutorSpec::new("all", Some(0), tasks)],
            }
            .with_dataflow_priorities(s)
        }
    }

    /// Every task in one executor, unpinned (lockstep simulation): the
    /// plants, the leader and the agents `order` lists (a topological order).
    pub fn single(agents: u32, order: impl IntoIterator<Item = u32>) -> Self {
        let mut tasks: Vec<TaskRef> = (0..=agents).map(TaskRef::Plant).collect();
        tasks.push(TaskRef::Leader);
        tasks.extend(order.into_iter().map(TaskRef::Agent));
        Self {
            executors: vec![ExecutorSpec::new("sim", None, tasks)],
        }
    }

    /// One executor per controller: with two or more cores, the plants on
    /// CPU 0 and the leader and every agent an executor of its own (one OS
    /// process each in `--processes` mode), spread round-robin over the
    /// other cores; with one core, everything on CPU 0. Priorities follow
    /// the dataflow (see the module docs).
    pub fn per_agent(s: &Scenario) -> Self {
        let cpus = available_cpus();
        Self::per_agent_on(s, |i| if cpus >= 2 { 1 + i % (cpus - 1) } else { 0 })
    }

    /// [`Placement::per_agent`] with the leader (`0`) and the agents (`1…`,
    /// in topological order) on the cores `control_cpu` names; the plants
    /// stay on CPU 0.
    pub fn per_agent_on(s: &Scenario, control_cpu: impl Fn(usize) -> usize) -> Self {
        let n = s.agent_count() as u32;
        let mut executors = vec![
            ExecutorSpec::new("plants", Some(0), (0..=n).map(TaskRef::Plant).collect()),
            ExecutorSpec::new("leader", Some(control_cpu(0)), vec![TaskRef::Leader]),
        ];
        for (pos, i) in s.graph.topological_order().enumerate() {
            let id = i as u32 + 1;
            executors.push(ExecutorSpec::new(
                &format!("agent{id}"),
                Some(control_cpu(pos + 1)),
                vec![TaskRef::Agent(id)],
            ));
        }
        Self { executors }.with_dataflow_priorities(s)
    }

    /// The priority of the executor that runs `task`.
    pub fn priority_of(&self, task: TaskRef) -> Option<u8> {
        self.executors
            .iter()
            .find(|e| e.tasks.contains(&task))
            .map(|e| e.priority)
    }

    /// Gives every executor without an explicit priority one in dataflow
    /// order among the executors of its core: an executor ranks by its
    /// most upstream task (plants, leader, then agents in topological
    /// order), the first gets [`TOP_PRIORITY`], the next one less, and so on.
    fn with_dataflow_priorities(mut self, s: &Scenario) -> Self {
        self.assign_priorities(s, &vec![None; self.executors.len()]);
        self
    }

    fn assign_priorities(&mut self, s: &Scenario, explicit: &[Option<u8>]) {
        let n = s.agent_count() as u32;
        let mut topo = vec![0usize; n as usize];
        for (pos, i) in s.graph.topological_order().enumerate() {
            topo[i] = pos;
        }
        let rank = |t: &TaskRef| match t {
            TaskRef::Plant(_) => 0,
            TaskRef::Leader => 1,
            TaskRef::Agent(i) => 2 + topo[*i as usize - 1],
        };
        let ranks: Vec<usize> = self
            .executors
            .iter()
            .map(|e| e.tasks.iter().map(rank).min().unwrap_or(usize::MAX))
            .collect();
        for i in 0..self.executors.len() {
            let cpu = self.executors[i].cpu;
            let ahead = (0..self.executors.len())
                .filter(|&j| self.executors[j].cpu == cpu && (ranks[j], j) < (ranks[i], i))
                .count();
            let auto = (TOP_PRIORITY as usize)
                .saturating_sub(ahead)
                .max(BOTTOM_PRIORITY as usize) as u8;
            self.executors[i].priority = explicit[i].unwrap_or(auto);
        }
    }

    /// Reads a placement file:
    /// `[[executor]] name = "control", cpu = 1, tasks = ["leader", "agent/2", "agent/1"]`
    /// and optionally `priority = 70` (default: dataflow order on the core).
    pub fn from_toml(text: &str, s: &Scenario) -> Result<Self, PlacementError> {
        let raw: RawPlacement =
            toml::from_str(text).map_err(|e| PlacementError::Parse(e.to_string()))?;
        let n = s.agent_count() as u32;
        let mut executors = Vec::new();
        let mut explicit = Vec::new();
        for e in raw.executor {
            let tasks = e
                .tasks
                .iter()
                .map(|t| {
                    TaskRef::parse(t, n).ok_or_else(|| PlacementError::UnknownTask {
                        executor: e.name.clone(),
                        task: t.clone(),
                    })
                })
                .collect::<Result<Vec<_>, _>>()?;
            if let Some(priority) = e.priority
                && !(BOTTOM_PRIORITY..=TOP_PRIORITY).contains(&priority)
            {
                return Err(PlacementError::Priority {
                    executor: e.name,
                    priority,
                });
            }
            explicit.push(e.priority);
            executors.push(ExecutorSpec::new(&e.name, e.cpu, tasks));
        }
        let mut p = Self { executors };
        p.assign_priorities(s, &explicit);
        p.validate(s)?;
        Ok(p)
    }

    /// The placement as a file [`Placement::from_toml`] reads back to the
    /// same placement (priorities written out).
    pub fn to_toml(&self) -> String {
        let raw = RawPlacement {
            executor: self
                .executors
                .iter()
                .map(|e| RawExecutor {
                    name: e.name.clone(),
                    cpu: e.cpu,
                    tasks: e.tasks.iter().map(TaskRef::name).collect(),
                    priority: Some(e.priority),
                })
                .collect(),
        };
        toml::to_string(&raw).unwrap_or_default()
    }

    /// Each executor's seat in the run's core ledger: its own slot (its
    /// index) and the executors that run before it on its core (pinned to
    /// the same CPU at a higher priority).
    pub fn ledger_seats(&self) -> Vec<LedgerSeat> {
        self.executors
            .iter()
            .enumerate()
            .map(|(i, e)| LedgerSeat {
                slot: i,
                ahead: match e.cpu {
                    None => Vec::new(),
                    Some(cpu) => self
                        .executors
                        .iter()
                        .enumerate()
                        .filter(|(_, o)| o.cpu == Some(cpu) && o.priority > e.priority)
                        .map(|(j, _)| j)
                        .collect(),
                },
            })
            .collect()
    }

    /// For each task, the tasks of the executors ahead of its executor on
    /// its core (see [`Placement::ledger_seats`]), by the names their
    /// deadline monitors carry (a plant also has its `sample/<i>` task).
    pub fn core_ahead_tasks(&self) -> HashMap<String, Vec<String>> {
        let monitored = |t: &TaskRef| {
            let mut names = vec![t.name()];
            if let TaskRef::Plant(i) = t {
                names.push(format!("sample/{i}"));
            }
            names
        };
        let seats = self.ledger_seats();
        let mut out = HashMap::new();
        for (e, seat) in self.executors.iter().zip(&seats) {
            let ahead: Vec<String> = seat
                .ahead
                .iter()
                .flat_map(|&j| self.executors[j].tasks.iter().flat_map(monitored))
                .collect();
            for name in e.tasks.iter().flat_map(monitored) {
                out.insert(name, ahead.clone());
            }
        }
        out
    }

    /// Every task exactly once; agents after the in-neighbours they share an
    /// executor with; CPUs that exist.
    pub fn validate(&self, s: &Scenario) -> Result<(), PlacementError> {
        let n = s.agent_count() as u32;
        let mut all: Vec<TaskRef> = (0..=n).map(TaskRef::Plant).collect();
        all.push(TaskRef::Leader);
        all.extend((1..=n).map(TaskRef::Agent));
        let mut seen = std::collections::HashSet::new();
        let cpus = available_cpus();
        for e in &self.executors {
            if let Some(cpu) = e.cpu
                && cpu >= cpus
            {
                return Err(PlacementError::Cpu {
                    executor: e.name.clone(),
                    cpu,
                    cpus,
                });
            }
            for (pos, t) in e.tasks.iter().enumerate() {
                if !seen.insert(*t) {
                    return Err(PlacementError::Duplicate(t.name()));
                }
                if let TaskRef::Agent(i) = t {
                    for &(j, _) in s.graph.in_neighbours(*i as usize - 1) {
                        let nb = TaskRef::Agent(j as u32 + 1);
                        if e.tasks[pos..].contains(&nb) {
                            return Err(PlacementError::Order {
                                executor: e.name.clone(),
                                agent: *i,
                                neighbour: j as u32 + 1,
                            });
                        }
                    }
                }
            }
        }
        if let Some(t) = all.iter().find(|t| !seen.contains(t)) {
            return Err(PlacementError::Missing(t.name()));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chain8() -> Scenario {
        let text = include_str!("../../scenarios/chain8.toml");
        Scenario::from_toml(text).expect("chain8.toml")
    }

    fn priority_of(p: &Placement, name: &str) -> u8 {
        p.executors
            .iter()
            .find(|e| e.name == name)
            .map(|e| e.priority)
            .unwrap_or_else(|| panic!("no executor {name}"))
    }

    #[test]
    fn per_agent_gives_every_controller_its_own_executor_in_dataflow_priority() {
        let s = chain8();
        let p = Placement::per_agent(&s);
        p.validate(&s).expect("valid");
        assert_eq!(p.executors.len(), 8 + 2, "plants, leader, 8 agents");
        for e in &p.executors[1..] {
            assert_eq!(e.tasks.len(), 1, "{e:?}");
        }
        if available_cpus() == 2 {
            assert!(p.executors[1..].iter().all(|e| e.cpu == Some(1)));
            // Topological order of chain8: 8 -> 7 -> ... -> 1, after the leader.
            let mut last = priority_of(&p, "leader");
            assert_eq!(last, TOP_PRIORITY);
            for id in (1..=8).rev() {
                let pr = priority_of(&p, &format!("agent{id}"));
                assert_eq!(pr, last - 1, "agent {id} one below its upstream");
                last = pr;
            }
        }
        // Plants are the only executor of CPU 0 (two or more cores) or the first of CPU 0.
        assert_eq!(priority_of(&p, "plants"), TOP_PRIORITY);
    }

    #[test]
    fn the_ledger_knows_who_runs_ahead_on_a_core() {
        let s = chain8();
        let p = Placement::per_agent(&s);
        let seats = p.ledger_seats();
        let ahead = p.core_ahead_tasks();
        if available_cpus() == 2 {
            // Index 0 plants, 1 leader, then agents 8, 7, …, 1 on CPU 1.
            assert!(seats[0].ahead.is_empty(), "plants are alone on CPU 0");
            assert_eq!(seats[2].ahead, [1], "agent 8 runs after the leader");
            assert_eq!(seats[9].ahead, (1..9).collect::<Vec<_>>());
            assert_eq!(ahead["agent/7"], ["leader/0", "agent/8"]);
            assert!(ahead["sample/3"].is_empty());
        }
        // One executor per core: nobody is ahead of anybody.
        let d = Placement::default_for(&s);
        assert!(d.ledger_seats().iter().all(|seat| seat.ahead.is_empty()));
    }

    #[test]
    fn default_placement_puts_both_executors_at_the_top() {
        let s = chain8();
        let p = Placement::default_for(&s);
        let first = p.executors[0].priority;
        assert_eq!(first, TOP_PRIORITY);
        if available_cpus() >= 2 {
            assert!(p.executors.iter().all(|e| e.priority == TOP_PRIORITY));
        }
    }

    #[test]
    fn a_file_orders_priorities_by_dataflow_on_a_shared_core_unless_given() {
        let s = chain8();
        let text = r#"
            [[executor]]
            name = "tail"
            cpu = 0
            tasks = ["agent/2", "agent/1"]
            [[executor]]
            name = "head"
            cpu = 0
            tasks = ["plant/0", "plant/1", "plant/2", "plant/3", "plant/4", "plant/5", "plant/6", "plant/7", "plant/8", "leader", "agent/8", "agent/7", "agent/6", "agent/5", "agent/4", "agent/3"]
        "#;
        let p = Placement::from_toml(text, &s).expect("valid");
        assert_eq!(priority_of(&p, "head"), TOP_PRIORITY);
        assert_eq!(priority_of(&p, "tail"), TOP_PRIORITY - 1);
        let pinned = text.replace("name = \"tail\"", "name = \"tail\"\npriority = 50");
        let p = Placement::from_toml(&pinned, &s).expect("valid");
        assert_eq!(priority_of(&p, "tail"), 50);
        let bad = text.replace("name = \"tail\"", "name = \"tail\"\npriority = 90");
        let err = Placement::from_toml(&bad, &s).expect_err("priority 90");
        assert_eq!(
            err.to_string(),
            "placement executor \"tail\": priority 90 is outside 2..=80"
        );
    }
}
