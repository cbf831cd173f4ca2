//! Placement: which executor (one real-time thread, or one OS process in
//! `--processes` mode) runs which tasks, pinned to which core.
//!
//! Within an executor, a frame runs its plants' samples first, then its
//! leader and agents in the listed order (which must respect the graph's
//! topological order), then waits for its plants' commands and applies them.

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
}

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
    #[error("placement executor {executor:?}: cpu {cpu} does not exist (this host has {cpus})")]
    Cpu {
        executor: String,
        cpu: usize,
        cpus: usize,
    },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPlacement {
    executor: Vec<RawExecutor>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawExecutor {
    name: String,
    cpu: Option<usize>,
    tasks: Vec<String>,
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
                    ExecutorSpec {
                        name: "plants".into(),
                        cpu: Some(0),
                        tasks: plants,
                    },
                    ExecutorSpec {
                        name: "control".into(),
                        cpu: Some(1),
                        tasks: control,
                    },
                ],
            }
        } else {
            let mut tasks = plants;
            tasks.extend(control);
            Self {
                executors: vec![ExecutorSpec {
                    name: "all".into(),
                    cpu: Some(0),
                    tasks,
                }],
            }
        }
    }

    /// Reads a placement file:
    /// `[[executor]] name = "control", cpu = 1, tasks = ["leader", "agent/2", "agent/1"]`.
    pub fn from_toml(text: &str, s: &Scenario) -> Result<Self, PlacementError> {
        let raw: RawPlacement =
            toml::from_str(text).map_err(|e| PlacementError::Parse(e.to_string()))?;
        let n = s.agent_count() as u32;
        let mut executors = Vec::new();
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
            executors.push(ExecutorSpec {
                name: e.name,
                cpu: e.cpu,
                tasks,
            });
        }
        let p = Self { executors };
        p.validate(s)?;
        Ok(p)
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
