//! Replay: a real-time run re-run on the simulated clock with the data flow
//! it recorded (`dataflow.bin`): the frame engine with every task in one
//! executor, as `sim` runs it, where each controller computes exactly in the
//! ticks it computed in the run, with the inputs of exactly the ticks it
//! used, and each plant takes a command exactly in the ticks its command
//! came. Everything else is the same deterministic code, so the replay's
//! `trajectory.csv` is the run's, bit for bit, misses, held inputs and
//! safe stops included. A difference means the run did something the
//! engine does not explain; [`compare`] names the first tick and column.

use std::path::Path;

use crate::dataflow::{ControlTick, DataFlow, FlowError};
use crate::messages::{EstimatorSnapshot, Slot};
use crate::record::{AGE_NEVER, Role, TaskName};

/// A controller process that started again (a HIL restart): from its first
/// computed tick on, the agent is a new one, resumed from `snapshot` (or
/// from the scenario's initial state without one).
#[derive(Debug, Clone, Copy)]
pub struct Resume {
    pub agent: u32,
    pub tick: u64,
    pub snapshot: Option<EstimatorSnapshot>,
    /// Take `snapshot` in the run itself: the agent's state after the last
    /// tick it computes up to this one.
    pub capture: Option<u64>,
}

/// What the engine follows in a replay: the recorded data flow, and the
/// history of every controller's outputs that its consumers may ask for.
#[derive(Debug)]
pub struct Feed {
    flow: DataFlow,
    /// Per control slot, the outputs of the last `depth` ticks (by tick % depth).
    history: Vec<Vec<Slot>>,
    depth: u64,
    /// The first inconsistency met (the replay stops on it).
    error: Option<String>,
    no_ages: ControlTick,
    /// A controller tick without an entry did not compute (a HIL
    /// controller records only the ticks whose sample it took); otherwise
    /// every controller tick must have one.
    sparse: bool,
    resumes: Vec<Resume>,
    /// (arm, tick): the plant's host died after its tick before; from this
    /// tick its safety layer starts afresh in safe stop ([`crate::engine::Restart`]).
    stopped_afresh: Vec<(u32, u64)>,
}

impl Feed {
    /// A feed of `flow` for an executor with `controls` control slots.
    pub fn new(flow: DataFlow, controls: usize) -> Self {
        let oldest = flow
            .controls
            .values()
            .flat_map(|c| c.ages.iter().copied())
            .filter(|&a| a != AGE_NEVER)
            .map(u64::from)
            .chain(flow.plants.values().map(|f| f.command_lag()))
            .max()
            .unwrap_or(0);
        let depth = (oldest + 2).next_power_of_two();
        Self {
            flow,
            history: vec![vec![Slot::default(); depth as usize]; controls],
            depth,
            error: None,
            no_ages: ControlTick::default(),
            sparse: false,
            resumes: Vec::new(),
            stopped_afresh: Vec::new(),
        }
    }

    /// A deployment's host that died and started again: its agents resume
    /// as `resumes` say, its plants start their safety layer afresh in
    /// safe stop at the ticks `stopped_afresh` gives.
    pub fn with_restarts(mut self, resumes: Vec<Resume>, stopped_afresh: Vec<(u32, u64)>) -> Self {
        self.resumes = resumes;
        self.stopped_afresh = stopped_afresh;
        self
    }

    /// Whether any plant's host died in the run.
    pub fn restarts_plants(&self) -> bool {
        !self.stopped_afresh.is_empty()
    }

    /// Whether plant `arm`'s safety layer starts afresh in safe stop in tick `k`.
    pub fn plant_stopped_afresh(&self, k: u64, arm: u32) -> bool {
        self.stopped_afresh.contains(&(arm, k))
    }

    /// A feed of a HIL run's data flow: controller ticks without an entry
    /// did not compute; agents start again as `resumes` say.
    pub fn hil(flow: DataFlow, controls: usize, resumes: Vec<Resume>) -> Self {
        Self {
            sparse: true,
            resumes,
            ..Self::new(flow, controls)
        }
    }

    /// Offers agent `agent`'s state after tick `k` to the resumes that
    /// capture it.
    pub fn offer_snapshot(&mut self, agent: u32, k: u64, take: impl FnOnce() -> EstimatorSnapshot) {
        if let Some(r) = self
            .resumes
            .iter_mut()
            .find(|r| r.agent == agent && r.tick > k && r.capture.is_some_and(|t| k <= t))
        {
            r.snapshot = Some(take());
        }
    }

    /// The resume of agent `agent` at tick `k`, if it started again there.
    pub fn resume_at(&self, k: u64, agent: u32) -> Option<&Resume> {
        self.resumes
            .iter()
            .find(|r| r.tick == k && r.agent == agent)
    }

    fn fail(&mut self, why: String) {
        self.error.get_or_insert(why);
    }

    /// Notes an inconsistency the engine met (the first one is kept).
    pub fn inconsistent(&mut self, why: String) {
        self.fail(why);
    }

    /// The first inconsistency between the recording and the replay, if any.
    pub fn take_error(&mut self) -> Option<String> {
        self.error.take()
    }

    fn tick(&mut self, k: u64, task: TaskName) -> &ControlTick {
        if !self.flow.controls.contains_key(&(k, task)) {
            if !self.sparse {
                self.fail(format!("dataflow.bin has no entry for {task} in tick {k}"));
            }
            return &self.no_ages;
        }
        &self.flow.controls[&(k, task)]
    }

    /// Whether controller `task` computed in tick `k`.
    pub fn computed(&mut self, k: u64, task: TaskName) -> bool {
        self.tick(k, task).computed
    }

    /// The value input `n` of controller `task` used in tick `k`, produced
    /// by control slot `slot`, when it asked for tick `nt`; `None`: never
    /// received.
    pub fn input(
        &mut self,
        k: u64,
        task: TaskName,
        n: usize,
        slot: usize,
        nt: u64,
    ) -> Option<Slot> {
        let age = match self.tick(k, task).ages.get(n) {
            Some(&a) => a,
            None => {
                self.fail(format!("dataflow.bin: {task} in tick {k} has no input {n}"));
                return None;
            }
        };
        if age == AGE_NEVER {
            return None;
        }
        let Some(used) = nt.checked_sub(u64::from(age)) else {
            self.fail(format!(
                "dataflow.bin: {task} in tick {k}: input {n} of age {age} before tick 0"
            ));
            return None;
        };
        let s = self.history[slot][(used % self.depth) as usize];
        if s.tick != used || s.dof == 0 {
            self.fail(format!(
                "dataflow.bin: {task} in tick {k} used input {n} of tick {used}, which its \
                 producer did not compute in the replay"
            ));
            return None;
        }
        Some(s)
    }

    /// Keeps control slot `slot`'s output of its tick.
    pub fn keep(&mut self, slot: usize, s: &Slot) {
        self.history[slot][(s.tick % self.depth) as usize] = *s;
    }

    /// The command plant `arm` took in tick `k`, as how many ticks older
    /// than `k` it was; `None` when none came (the last one was held).
    pub fn plant_command(&mut self, k: u64, arm: u32) -> Option<u64> {
        match self.flow.plants.get(&(k, arm)) {
            Some(f) => f.fresh().then(|| f.command_lag()),
            None => {
                self.fail(format!(
                    "dataflow.bin has no entry for plant/{arm} in tick {k}"
                ));
                None
            }
        }
    }

    /// Control slot `slot`'s output of tick `tick`, if the replay computed it
    /// and it is still in the history.
    pub fn output(&self, slot: usize, tick: u64) -> Option<Slot> {
        let s = self.history.get(slot)?[(tick % self.depth) as usize];
        (s.tick == tick && s.dof != 0).then_some(s)
    }

    /// Ticks the recording covers.
    pub fn ticks(&self) -> u64 {
        self.flow.ticks
    }
}

/// What a replay reproduced.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Reproduced {
    pub ticks: u64,
    /// Controller ticks that did not compute (no sample in time).
    pub not_computed: u64,
    /// Controller ticks that used an input older than asked for, or none.
    pub held_inputs: u64,
    /// Plant ticks without a fresh command.
    pub held_commands: u64,
    pub safe_stop_ticks: u64,
}

impl Reproduced {
    /// Counts what `flow` holds.
    pub fn of(flow: &DataFlow) -> Self {
        let mut r = Reproduced {
            ticks: flow.ticks,
            ..Default::default()
        };
        for c in flow.controls.values() {
            r.not_computed += u64::from(!c.computed);
            r.held_inputs += u64::from(c.computed && c.ages.iter().any(|&a| a != 0));
        }
        for f in flow.plants.values() {
            r.held_commands += u64::from(!f.fresh());
            r.safe_stop_ticks += u64::from(f.safe_stop());
        }
        r
    }
}

/// The first difference between two `trajectory.csv` texts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Difference {
    /// Row index (tick), or `None` for the header.
    pub tick: Option<u64>,
    /// Column name (`q1_2`, `tauc2_1`, …) and the task it belongs to.
    pub column: String,
    pub task: String,
    pub run: String,
    pub replay: String,
}

impl std::fmt::Display for Difference {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.tick {
            Some(k) => write!(
                f,
                "first difference in tick {k}, task {}, column {}: run {} vs replay {}",
                self.task, self.column, self.run, self.replay
            ),
            None => write!(
                f,
                "the headers differ: run {} vs replay {}",
                self.run, self.replay
            ),
        }
    }
}

/// The task a `trajectory.csv` column belongs to.
fn column_task(column: &str) -> String {
    let digits = |s: &str| -> String { s.chars().take_while(char::is_ascii_digit).collect() };
    for (prefix, role) in [
        ("tauc", "agent"),
        ("theta", "agent"),
        ("eA", "agent"),
        ("held", "agent"),
        ("dq", "plant"),
        ("tau", "plant"),
        ("q", "plant"),
    ] {
        if let Some(rest) = column.strip_prefix(prefix) {
            let id = digits(rest);
            if !id.is_empty() {
                return format!("{role}/{id}");
            }
        }
    }
    column.to_owned()
}

/// A row's cells; none for a missing row.
fn cells(row: Option<&str>) -> Vec<&str> {
    row.map_or_else(Vec::new, |r| r.split(',').collect())
}

/// Compares two `trajectory.csv` texts row by row and column by column.
pub fn compare(run: &str, replay: &str) -> Option<Difference> {
    let (mut a, mut b) = (run.lines(), replay.lines());
    let (ha, hb) = (a.next().unwrap_or(""), b.next().unwrap_or(""));
    if ha != hb {
        return Some(Difference {
            tick: None,
            column: String::new(),
            task: String::new(),
            run: ha.to_owned(),
            replay: hb.to_owned(),
        });
    }
    let header: Vec<&str> = ha.split(',').collect();
    let mut k = 0u64;
    loop {
        match (a.next(), b.next()) {
            (None, None) => return None,
            (ra, rb) => {
                if ra != rb {
                    let (ca, cb) = (cells(ra), cells(rb));
                    let c = (0..ca.len().max(cb.len()))
                        .find(|&c| ca.get(c) != cb.get(c))
                        .unwrap_or(0);
                    let column = header.get(c).copied().unwrap_or("(row length)").to_owned();
                    let missing = || "(no row)".to_owned();
                    return Some(Difference {
                        tick: Some(k),
                        task: column_task(&column),
                        column,
                        run: ca.get(c).map_or_else(missing, |v| (*v).to_owned()),
                        replay: cb.get(c).map_or_else(missing, |v| (*v).to_owned()),
                    });
                }
            }
        }
        k += 1;
    }
}

/// Reads a run directory's `dataflow.bin`.
pub fn read_flow(dir: &Path) -> Result<DataFlow, FlowError> {
    let bytes = std::fs::read(dir.join("dataflow.bin"))?;
    DataFlow::parse(&bytes)
}

/// Why a replay could not be run.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{path}: {error}")]
    Read {
        path: std::path::PathBuf,
        error: std::io::Error,
    },
    #[error(transparent)]
    Scenario(#[from] crate::scenario::ScenarioError),
    #[error(transparent)]
    Flow(#[from] FlowError),
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error("faults.toml: {0}")]
    Plan(String),
    #[error("{0}: not a summary: {1}")]
    Summary(std::path::PathBuf, String),
    #[error("{0}: not an estimator snapshot")]
    Snapshot(std::path::PathBuf),
    #[error("{0}: not a deployment's restarts: {1}")]
    Restarts(std::path::PathBuf, String),
    #[error(
        "the run dropped {0} records its writer could not keep up with (summary.json \
         records_dropped) and does not say from which tick (no first_dropped_tick): \
         dataflow.bin and trajectory.csv lack them, so it cannot be replayed bit for bit"
    )]
    Dropped(u64),
}

/// A replay's outcome: what it reproduced and the first difference, if any.
#[derive(Debug, Clone)]
pub struct Outcome {
    pub reproduced: Reproduced,
    /// `dataflow.bin` bytes per tick of the run.
    pub flow_bytes_per_tick: f64,
    /// The plant error the replay ended with, as the run did (a safe stop
    /// that lasted too long, a diverged arm).
    pub ended_with: Option<crate::system::PlantError>,
    pub difference: Option<Difference>,
    /// The run dropped records: (how many, the earliest tick of one). The
    /// replay and its comparison cover the ticks before that tick only.
    pub cut_at_drop: Option<(u64, u64)>,
}

fn read(path: std::path::PathBuf) -> Result<Vec<u8>, ReplayError> {
    std::fs::read(&path).map_err(|error| ReplayError::Read { path, error })
}

struct Replayer<'a> {
    flow: DataFlow,
    out: &'a Path,
    /// A HIL run: its fault plan and its agents' restarts.
    hil: Option<(crate::hil::fault::FaultPlan, Vec<Resume>)>,
    /// A deployment whose hosts started again: their agents' resumes and
    /// their plants' fresh safe stops.
    restarts: Restarts,
}

/// A deployment's restarts: its agents' resumes, and (arm, tick) of each
/// plant whose safety layer starts afresh in safe stop.
type Restarts = (Vec<Resume>, Vec<(u32, u64)>);

impl crate::system::DofVisitor for Replayer<'_> {
    type Output = Result<Option<crate::system::PlantError>, ReplayError>;

    fn visit<const N: usize>(self, s: &crate::scenario::Scenario) -> Self::Output {
        let mut system = crate::system::System::<N>::new(s)?;
        let csv = crate::output::trajectory_writer(self.out)?;
        let mut recorder = crate::record::Recorder::new(s, Some(csv))?;
        let replayed = match self.hil {
            None => {
                let (resumes, stopped) = self.restarts;
                let feed =
                    Feed::new(self.flow, s.agent_count() + 1).with_restarts(resumes, stopped);
                system.replay_feed(feed, &mut recorder)
            }
            Some((plan, resumes)) => {
                let sensors = (0..=s.agent_count() as u32)
                    .map(|i| crate::hil::hardware::Sensor::new(&s.hil, i))
                    .collect();
                let hardware = crate::engine::Hardware::new(plan, sensors, Default::default());
                let feed = Feed::hil(self.flow, s.agent_count() + 1, resumes);
                system.replay_hil(feed, hardware, &mut recorder)
            }
        };
        // The rows replayed so far are kept, whatever stopped the replay.
        let summary = recorder.finish(s)?;
        crate::output::write_summary(self.out, &summary)?;
        match replayed {
            Ok(()) => Ok(None),
            Err(crate::sim::SimError::Plant(e)) => Ok(Some(e)),
            Err(e) => Err(e.into()),
        }
    }
}

/// A HIL run's data flow: every process's `hil/<stem>.flow`, merged, and
/// the restarts of its agents (a generation after the first starts at its
/// first computed tick, from `hil/restore-agent-<i>.<generation>.bin` if
/// the supervisor kept a snapshot). Also the files' total size.
fn read_hil_flow(hdir: &Path) -> Result<(DataFlow, Vec<Resume>, u64), ReplayError> {
    let mut flow = DataFlow::default();
    let mut resumes = Vec::new();
    let mut bytes = 0u64;
    let mut paths: Vec<_> = std::fs::read_dir(hdir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .is_some_and(|x| x == crate::hil::child::FLOW_EXT)
        })
        .collect();
    paths.sort();
    for path in paths {
        let b = read(path.clone())?;
        bytes += b.len() as u64;
        let part = DataFlow::parse(&b)?;
        let stem = path.file_stem().and_then(|x| x.to_str()).unwrap_or("");
        // `agent-<i>.<generation>`
        let restarted = stem
            .strip_prefix("agent-")
            .and_then(|r| r.split_once('.'))
            .and_then(|(i, g)| Some((i.parse::<u32>().ok()?, g.parse::<u32>().ok()?)))
            .filter(|&(_, g)| g > 0);
        if let Some((agent, generation)) = restarted {
            let task = TaskName {
                role: Role::Agent,
                id: agent,
            };
            let first = part
                .controls
                .iter()
                .filter(|((_, t), c)| *t == task && c.computed)
                .map(|((k, _), _)| *k)
                .min();
            if let Some(tick) = first {
                let snap = hdir.join(format!("restore-agent-{agent}.{generation}.bin"));
                let snapshot = match std::fs::read(&snap) {
                    Ok(b) => Some(
                        EstimatorSnapshot::from_bytes(&b)
                            .ok_or_else(|| ReplayError::Snapshot(snap.clone()))?,
                    ),
                    Err(_) => None,
                };
                resumes.push(Resume {
                    agent,
                    tick,
                    snapshot,
                    capture: None,
                });
            }
        }
        flow.merge(part)?;
    }
    Ok((flow, resumes, bytes))
}

/// Replays run directory `run` into `out` (`trajectory.csv`,
/// `summary.json`) and compares the two trajectories.
pub fn replay_dir(run: &Path, out: &Path) -> Result<Outcome, ReplayError> {
    let text = read(run.join("scenario.toml"))?;
    let scenario = crate::scenario::Scenario::from_toml(&String::from_utf8_lossy(&text))?;
    let cut_at_drop = records_dropped(run)?;
    let hdir = crate::hil::child::hil_dir(run);
    let (mut flow, hil, bytes) = if hdir.join("plant-host.0.flow").exists() {
        let (flow, resumes, bytes) = read_hil_flow(&hdir)?;
        let plan = crate::hil::fault::FaultPlan::load(run, &scenario)
            .map_err(|e| ReplayError::Plan(e.to_string()))?;
        (flow, Some((plan, resumes)), bytes)
    } else {
        let bytes = read(run.join("dataflow.bin"))?;
        (DataFlow::parse(&bytes)?, None, bytes.len() as u64)
    };
    if let Some((_, k)) = cut_at_drop {
        flow.keep_before(k);
    }
    let mut reproduced = Reproduced::of(&flow);
    if hil.is_some() {
        // A HIL controller records only the ticks it computed.
        let controllers = scenario.agent_count() as u64 + 1;
        let computed = flow.controls.values().filter(|c| c.computed).count() as u64;
        reproduced.not_computed = (controllers * flow.ticks).saturating_sub(computed);
    }
    let flow_bytes_per_tick = bytes as f64 / flow.ticks.max(1) as f64;
    let restarts = read_restarts(run)?;
    crate::output::create_dir(out)?;
    let ended_with = crate::system::with_dof(
        &scenario,
        Replayer {
            flow,
            out,
            hil,
            restarts,
        },
    )?;
    let ran = read(run.join("trajectory.csv"))?;
    let ran = String::from_utf8_lossy(&ran);
    let ran = match cut_at_drop {
        Some((_, k)) => first_rows(&ran, k),
        None => &ran,
    };
    let again = read(out.join("trajectory.csv"))?;
    Ok(Outcome {
        reproduced,
        flow_bytes_per_tick,
        ended_with,
        difference: compare(ran, &String::from_utf8_lossy(&again)),
        cut_at_drop,
    })
}

/// A deployment's restarts (`restarts.json` of a merged report, written by
/// [`crate::deploy::merge`]): each restarted host's agents resume at its
/// first tick from the snapshot file named, and its plants start their
/// safety layer afresh in safe stop from the tick after their last record.
/// None without the file.
fn read_restarts(run: &Path) -> Result<Restarts, ReplayError> {
    let path = run.join(crate::deploy::merge::RESTARTS_FILE);
    let Ok(text) = std::fs::read(&path) else {
        return Ok((Vec::new(), Vec::new()));
    };
    let bad = |why: &str| ReplayError::Restarts(path.clone(), why.to_owned());
    let v = serde_json::from_slice::<serde_json::Value>(&text)
        .map_err(|e| ReplayError::Restarts(path.clone(), e.to_string()))?;
    let (mut resumes, mut stopped) = (Vec::new(), Vec::new());
    for r in v.as_array().ok_or_else(|| bad("not a list of restarts"))? {
        let first = r["first_tick"]
            .as_u64()
            .ok_or_else(|| bad("a restart without first_tick"))?;
        for p in r["plants"].as_array().into_iter().flatten() {
            let (Some(arm), Some(at)) = (p["arm"].as_u64(), p["stopped_afresh_at"].as_u64()) else {
                return Err(bad("a plant without arm or stopped_afresh_at"));
            };
            stopped.push((arm as u32, at));
        }
        for a in r["agents"].as_array().into_iter().flatten() {
            let (Some(agent), Some(file)) = (a["agent"].as_u64(), a["file"].as_str()) else {
                return Err(bad("an agent without agent or file"));
            };
            let snap = run.join(file);
            let b = read(snap.clone())?;
            let snapshot = EstimatorSnapshot::from_bytes(&b).ok_or(ReplayError::Snapshot(snap))?;
            resumes.push(Resume {
                agent: agent as u32,
                tick: first,
                snapshot: Some(snapshot),
                capture: None,
            });
        }
    }
    Ok((resumes, stopped))
}

/// What `summary.json` says the run dropped: `(records, first tick)`, or
/// `None` if nothing. A run that dropped records without saying from which
/// tick cannot be replayed.
fn records_dropped(run: &Path) -> Result<Option<(u64, u64)>, ReplayError> {
    let path = run.join("summary.json");
    // A copy of a run without its summary replays as a whole.
    let Ok(summary) = std::fs::read(&path) else {
        return Ok(None);
    };
    let v = serde_json::from_slice::<serde_json::Value>(&summary)
        .map_err(|e| ReplayError::Summary(path, e.to_string()))?;
    match v["records_dropped"].as_u64().filter(|&n| n > 0) {
        None => Ok(None),
        Some(n) => match v["first_dropped_tick"].as_u64() {
            Some(k) => Ok(Some((n, k))),
            None => Err(ReplayError::Dropped(n)),
        },
    }
}

/// The header and the first `rows` rows of a `trajectory.csv` text.
fn first_rows(csv: &str, rows: u64) -> &str {
    let mut end = 0;
    for (i, line) in csv.split_inclusive('\n').enumerate() {
        if i as u64 > rows {
            break;
        }
        end += line.len();
    }
    &csv[..end]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compare_names_the_first_differing_tick_task_and_column() {
        let run = "t,q0_1,tau1_2,tauc2_1\n0,1,2,3\n0.001,1,2,3\n";
        assert_eq!(compare(run, run), None);
        let d = compare(run, "t,q0_1,tau1_2,tauc2_1\n0,1,2,3\n0.001,1,2.5,3\n").expect("differs");
        assert_eq!(d.tick, Some(1));
        assert_eq!((d.column.as_str(), d.task.as_str()), ("tau1_2", "plant/1"));
        assert_eq!((d.run.as_str(), d.replay.as_str()), ("2", "2.5"));
        let d = compare(run, "t,q0_1,tau1_2,tauc2_1\n0,1,2,4\n").expect("differs");
        assert_eq!((d.tick, d.task.as_str()), (Some(0), "agent/2"));
        // A missing row is a difference too.
        let d = compare(run, "t,q0_1,tau1_2,tauc2_1\n0,1,2,3\n").expect("differs");
        assert_eq!((d.tick, d.replay.as_str()), (Some(1), "(no row)"));
    }

    #[test]
    fn a_run_that_dropped_records_from_no_known_tick_is_refused_with_their_count() {
        let dir =
            std::env::temp_dir().join(format!("armada-replay-dropped-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        std::fs::write(dir.join("scenario.toml"), crate::scenario::PAPER_TOML).expect("scenario");
        std::fs::write(dir.join("summary.json"), r#"{"records_dropped": 17}"#).expect("summary");
        let e = replay_dir(&dir, &dir.join("replay")).expect_err("refused");
        assert!(matches!(e, ReplayError::Dropped(17)), "{e}");
        assert!(e.to_string().contains("dropped 17 records"), "{e}");
        std::fs::write(
            dir.join("summary.json"),
            r#"{"records_dropped": 17, "first_dropped_tick": 40}"#,
        )
        .expect("summary");
        assert_eq!(records_dropped(&dir).expect("read"), Some((17, 40)));
        std::fs::write(dir.join("summary.json"), r#"{"records_dropped": 0}"#).expect("summary");
        assert_eq!(records_dropped(&dir).expect("read"), None);
        std::fs::write(dir.join("summary.json"), "{\"records_dr").expect("summary");
        let e = records_dropped(&dir).expect_err("a cut summary");
        assert!(e.to_string().contains("summary.json: not a summary"), "{e}");
        std::fs::remove_dir_all(&dir).expect("clean up");
    }

    #[test]
    fn first_rows_keeps_the_header_and_that_many_rows() {
        let csv = "t,q0_1\n0,1\n0.001,2\n0.002,3\n";
        assert_eq!(first_rows(csv, 0), "t,q0_1\n");
        assert_eq!(first_rows(csv, 2), "t,q0_1\n0,1\n0.001,2\n");
        assert_eq!(first_rows(csv, 9), csv);
    }
}
