//! `armada deploy FILE`: every host's part of a deployment on this
//! machine, supervised, and their run directories merged into one report.
//!
//! Each host runs as `armada run --deployment FILE --host NAME --out
//! OUT/hosts/NAME`, inside `ip netns exec <netns>` when the file names a
//! namespace for it. The supervisor looks at them every 10 ms. A host that
//! ends unsuccessfully while others still run is reported by name; the
//! others get SIGTERM (they stop within five ticks and write their files)
//! and SIGKILL 3 s later if they have not ended. The whole deployment is
//! bounded: the run's length plus the start time-out plus 30 s. A host
//! with `restart_ms` that dies is started again that long after, from its
//! run directory (`--resume`, [`super::restart`]), into
//! `OUT/hosts/NAME.<run>`. Once every host has ended, the files of every
//! host's iceoryx2 domain that are still there (those of a killed host)
//! are removed.
//!
//! The report directory then holds, besides `hosts/<name>/` (each host's
//! own files plus its columns of the trajectory, `trajectory.csv`):
//! - `trajectory.csv`, `dataflow.bin` and `scenario.toml` of the whole
//!   team, from every host's records: what `armada replay` reads;
//! - `summary.json`: the team's settle times and masses, `safety`, a
//!   `deadline` section (each host's runs' own deadline counts and their
//!   sums, see [`deployment_deadline`]) and a
//!   `deployment` section: each host's summary, the cross-host edges, the
//!   staleness of every edge (age in ticks of the input used, as `armada
//!   hil` records it) and graph health (ticks in which every agent is
//!   reachable from the leader over edges no older than the staleness
//!   budget, and each loss and recovery);
//! - `staleness.csv`: `edge,age_ticks,count`;
//! - `restarts.json` and `restart-agent-<i>.<run>.bin`: each restart of a
//!   host, which `armada replay` follows.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

use super::host::{HostError, RECORDS_FILE, START_TIMEOUT, host_dir};
use super::{DeployError, Deployment};
use crate::output;
use crate::record::{AGE_NEVER, Record, Recorder, Role};
use crate::summary::Summary;

/// Settings of `armada deploy`.
#[derive(Debug, Clone)]
pub struct DeployConfig {
    pub deployment: Deployment,
    pub file: PathBuf,
    pub out: PathBuf,
    /// Run length in seconds (default: the scenario's).
    pub duration: Option<f64>,
    /// `--rt` of every host.
    pub rt: String,
    /// The `armada` binary (default: this executable).
    pub exe: Option<PathBuf>,
}

/// Why a deployment failed.
#[derive(Debug, thiserror::Error)]
pub enum DeployRunError {
    #[error(transparent)]
    Deploy(#[from] DeployError),
    #[error(transparent)]
    Host(#[from] HostError),
    /// Hosts that ended with an error or died, in the order they ended.
    /// The others were not stopped: they ran on under their safety layer.
    #[error("{}", ended_badly(.0))]
    HostsFailed(Vec<HostFailure>),
    #[error("{0}")]
    Other(String),
}

/// A host that did not end cleanly.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HostFailure {
    pub host: String,
    /// `died (signal 9)`, `exited with code 1`.
    pub how: String,
}

fn ended_badly(f: &[HostFailure]) -> String {
    let each: Vec<String> = f
        .iter()
        .map(|h| format!("host {:?} {}", h.host, h.how))
        .collect();
    each.join("; ")
}

fn describe(st: std::process::ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt as _;
    match (st.signal(), st.code()) {
        (Some(sig), _) => format!("died (signal {sig})"),
        (None, Some(c)) => format!("exited with code {c}"),
        (None, None) => st.to_string(),
    }
}

fn terminate(children: &mut [(String, Child)]) {
    for (_, c) in children.iter_mut() {
        if matches!(c.try_wait(), Ok(None)) {
            // SAFETY: kill(2) on a child's pid that has not been reaped.
            unsafe {
                libc::kill(c.id() as libc::pid_t, libc::SIGTERM);
            }
        }
    }
    let until = Instant::now() + Duration::from_secs(3);
    for (_, c) in children.iter_mut() {
        while Instant::now() < until && matches!(c.try_wait(), Ok(None)) {
            std::thread::sleep(Duration::from_millis(10));
        }
        if matches!(c.try_wait(), Ok(None)) {
            let _ = c.kill();
        }
        let _ = c.wait();
    }
}

/// Runs every host of `cfg.deployment` on this machine and merges their
/// run directories into `cfg.out`; `stop` stops them all, as does the
/// deployment running 30 s past its length. A host that dies does not stop
/// the others: they run on, and what their plants do without it is their
/// safety layer's decision (an agent that loses its inputs withholds its
/// command, its plant's watchdog stops the arm), as on separate machines.
pub fn deploy(cfg: &DeployConfig, stop: &AtomicBool) -> Result<Summary, DeployRunError> {
    let d = &cfg.deployment;
    output::create_dir(&cfg.out).map_err(|e| DeployRunError::Other(e.to_string()))?;
    let exe = match &cfg.exe {
        Some(p) => p.clone(),
        None => std::env::current_exe().map_err(|e| DeployRunError::Other(e.to_string()))?,
    };
    let file = fs::canonicalize(&cfg.file)
        .map_err(|e| DeployRunError::Other(format!("{}: {e}", cfg.file.display())))?;
    let spawn = |h: &super::Host, generation: u32| -> Result<Child, DeployRunError> {
        let dir = generation_dir(&cfg.out, &h.name, generation);
        let _ = fs::remove_dir_all(&dir);
        let mut cmd = match &h.netns {
            Some(ns) => {
                let mut c = Command::new("ip");
                c.args(["netns", "exec", ns]).arg(&exe);
                c
            }
            None => Command::new(&exe),
        };
        cmd.arg("run")
            .arg("--deployment")
            .arg(&file)
            .arg("--host")
            .arg(&h.name)
            .arg("--out")
            .arg(&dir)
            .arg("--rt")
            .arg(&cfg.rt);
        if let Some(g) = generation.checked_sub(1) {
            cmd.arg("--resume")
                .arg(generation_dir(&cfg.out, &h.name, g));
        }
        if let Some(s) = cfg.duration {
            cmd.arg("--duration").arg(s.to_string());
        }
        cmd.spawn()
            .map_err(|e| DeployRunError::Other(format!("cannot start host {:?}: {e}", h.name)))
    };
    for h in &d.hosts {
        for g in 1.. {
            let dir = generation_dir(&cfg.out, &h.name, g);
            if !dir.exists() {
                break;
            }
            let _ = fs::remove_dir_all(&dir);
        }
    }
    let mut children: Vec<(String, Child)> = Vec::new();
    for h in &d.hosts {
        match spawn(h, 0) {
            Ok(c) => children.push((h.name.clone(), c)),
            Err(e) => {
                terminate(&mut children);
                return Err(e);
            }
        }
    }
    let secs = cfg.duration.unwrap_or(d.scenario.duration);
    let limit =
        Instant::now() + Duration::from_secs_f64(secs) + START_TIMEOUT + Duration::from_secs(30);
    let mut ended = vec![false; children.len()];
    let mut generation = vec![0u32; children.len()];
    // A host that died and starts again then (its `restart_ms`).
    let mut restart_at: Vec<Option<Instant>> = vec![None; children.len()];
    let mut restarts: Vec<Value> = Vec::new();
    let mut failed: Vec<HostFailure> = Vec::new();
    let mut died: Option<DeployRunError> = None;
    loop {
        std::thread::sleep(Duration::from_millis(10));
        for (i, (name, c)) in children.iter_mut().enumerate() {
            if ended[i] {
                continue;
            }
            let how = match c.try_wait() {
                Ok(Some(st)) if st.success() => None,
                Ok(Some(st)) => Some(describe(st)),
                Ok(None) => continue,
                Err(e) => Some(format!("cannot be waited for: {e}")),
            };
            ended[i] = true;
            let Some(how) = how else { continue };
            match d.hosts[i].restart {
                Some(after) if !stop.load(Ordering::SeqCst) => {
                    restarts.push(json!({
                        "host": name, "generation": generation[i], "ended": how,
                        "restart_ms": after.as_secs_f64() * 1e3,
                    }));
                    restart_at[i] = Some(Instant::now() + after);
                }
                _ => failed.push(HostFailure {
                    host: name.clone(),
                    how,
                }),
            }
        }
        // A host starts again while another still runs (it joins their ticks).
        for i in 0..children.len() {
            let Some(at) = restart_at[i] else { continue };
            if !(0..ended.len()).any(|j| j != i && !ended[j]) {
                restart_at[i] = None;
                failed.push(HostFailure {
                    host: d.hosts[i].name.clone(),
                    how: "died, and no other host ran to start again with".into(),
                });
                continue;
            }
            if Instant::now() < at {
                continue;
            }
            restart_at[i] = None;
            generation[i] += 1;
            match spawn(&d.hosts[i], generation[i]) {
                Ok(c) => {
                    children[i].1 = c;
                    ended[i] = false;
                }
                Err(e) => failed.push(HostFailure {
                    host: d.hosts[i].name.clone(),
                    how: e.to_string(),
                }),
            }
        }
        if ended.iter().all(|&d| d) && restart_at.iter().all(Option::is_none) {
            break;
        }
        if stop.load(Ordering::SeqCst) {
            terminate(&mut children);
            break;
        }
        if Instant::now() >= limit {
            terminate(&mut children);
            died = Some(DeployRunError::Other(format!(
                "the deployment did not end within {:.0} s; every host was stopped",
                secs + (START_TIMEOUT + Duration::from_secs(30)).as_secs_f64()
            )));
            break;
        }
    }
    if died.is_none() && !failed.is_empty() {
        died = Some(DeployRunError::HostsFailed(failed));
    }
    // Every host has ended: what a host that was killed left in its
    // iceoryx2 domain goes now (a host that ended cleanly removed its own).
    for h in &d.hosts {
        let (prefix, root) = super::host::ipc_domain(&d.name, &h.name);
        armada_runtime::bus::ipc::remove_domain(&prefix, &root);
    }
    let mut summary = merge(d, &cfg.out, died.as_ref().map(ToString::to_string))?;
    if let Some(dep) = summary.deployment.as_mut() {
        dep["restarts"] = Value::Array(restarts);
        output::write_summary(&cfg.out, &summary)
            .map_err(|e| DeployRunError::Other(e.to_string()))?;
    }
    match died {
        Some(e) => Err(e),
        None => Ok(summary),
    }
}

/// The run directory of host `name`'s run `generation` (0: its first; a
/// host that died and started again runs generation 1, and so on).
pub fn generation_dir(report: &Path, name: &str, generation: u32) -> PathBuf {
    match generation {
        0 => host_dir(report, name),
        g => report.join("hosts").join(format!("{name}.{g}")),
    }
}

/// The sources of agent `to`'s inputs in a flow record's order: the leader
/// (0) if pinned, then its in-neighbours.
fn input_sources(d: &Deployment, to: u32) -> Vec<u32> {
    let i = to as usize - 1;
    let mut v = Vec::new();
    if d.scenario.graph.pinning(i) > 0.0 {
        v.push(0);
    }
    v.extend(
        d.scenario
            .graph
            .in_neighbours(i)
            .iter()
            .map(|&(j, _)| j as u32 + 1),
    );
    v
}

fn read_records(path: &Path) -> Vec<Record> {
    super::restart::read_records(path).unwrap_or_default()
}

/// The safety timeline of host `h`'s own plants and agents over every tick
/// it recorded: the merged `safety` section covers only the ticks every
/// host recorded, so what a host did after another died is told here.
fn host_safety(
    s: &crate::scenario::Scenario,
    h: &super::Host,
    records: &[Record],
) -> crate::safety::SafetySummary {
    use crate::safety::{PlantFlags, SafetyTally};
    let agents = s.agent_count();
    // Per tick: plant flags, agent frozen, agent withheld.
    type Flags = (Vec<PlantFlags>, Vec<bool>, Vec<bool>);
    let mut rows: BTreeMap<u64, Flags> = BTreeMap::new();
    let empty = || {
        (
            vec![PlantFlags::default(); agents + 1],
            vec![false; agents],
            vec![false; agents],
        )
    };
    for r in records {
        match *r {
            Record::Plant {
                tick, arm, flags, ..
            } => {
                if let Some(f) = rows
                    .entry(tick)
                    .or_insert_with(empty)
                    .0
                    .get_mut(arm as usize)
                {
                    *f = flags;
                }
            }
            Record::Agent {
                tick,
                agent,
                frozen,
                withheld,
                ..
            } => {
                let row = rows.entry(tick).or_insert_with(empty);
                let i = (agent as usize).wrapping_sub(1);
                if let (Some(f), Some(w)) = (row.1.get_mut(i), row.2.get_mut(i)) {
                    (*f, *w) = (frozen, withheld);
                }
            }
            _ => {}
        }
    }
    let mut tally = SafetyTally::new(s);
    for (tick, (plants, frozen, withheld)) in &rows {
        tally.add(*tick, plants, frozen, withheld);
    }
    let mut summary = tally.summary(s);
    summary
        .plants
        .retain(|p| h.runs(crate::realtime::placement::TaskRef::Plant(p.arm)));
    summary.agents.retain(|a| h.agents.contains(&a.id));
    summary
}

/// The deployment's deadline figures: each host's run (and each run of a
/// host that started again, `generation` 1, 2, …) as its own `deadline`
/// section counts them, and their sums. A host's counts are of its
/// executor's ticks, its misses joined across its own tasks; hosts run
/// their own ticks on their own CPUs and their misses are not joined with
/// one another, so a tick that two hosts missed counts once for each
/// (`host_ticks_…`). A run whose summary has no counts (a host that died
/// before it wrote one) is listed with `counts: null` and left out of the
/// sums, which say how many runs they cover.
fn deployment_deadline(hosts: &[Value]) -> Value {
    const COUNTS: [&str; 5] = ["ticks", "missed", "preempted", "overruns", "task_misses"];
    let mut runs = Vec::new();
    let mut sums = [0u64; COUNTS.len()];
    let mut counted = 0u64;
    for h in hosts {
        let restarted = h["restarted_runs"].as_array().into_iter().flatten();
        for (generation, run) in std::iter::once(&h["summary"]).chain(restarted).enumerate() {
            let d = &run["deadline"];
            let counts: Option<Vec<u64>> = COUNTS.iter().map(|k| d[*k].as_u64()).collect();
            let entry = match &counts {
                Some(c) => {
                    counted += 1;
                    for (sum, v) in sums.iter_mut().zip(c) {
                        *sum += v;
                    }
                    let fields = COUNTS
                        .iter()
                        .zip(c)
                        .map(|(k, v)| ((*k).to_owned(), json!(v)));
                    Value::Object(fields.collect())
                }
                None => Value::Null,
            };
            runs.push(json!({ "host": h["name"], "generation": generation, "counts": entry }));
        }
    }
    json!({
        "runs": runs,
        "runs_counted": counted,
        "host_ticks": sums[0],
        "host_ticks_missed": sums[1],
        "host_ticks_preempted": sums[2],
        "host_ticks_overrun": sums[3],
        "task_misses": sums[4],
    })
}

/// Merges the hosts' run directories under `out/hosts/` into `out`.
pub fn merge(
    d: &Deployment,
    out: &Path,
    failed: Option<String>,
) -> Result<Summary, DeployRunError> {
    let (s, text) = d.effective_scenario()?;
    let other = |e: &dyn std::fmt::Display| DeployRunError::Other(e.to_string());
    fs::write(out.join("scenario.toml"), &text).map_err(|e| other(&e))?;
    let mut recorder = Recorder::new(
        &s,
        Some(output::trajectory_writer(out).map_err(|e| other(&e))?),
    )
    .and_then(|r| {
        output::dataflow_writer(out)
            .map_err(std::io::Error::other)
            .and_then(|w| r.with_dataflow(w))
    })
    .map_err(|e| other(&e))?;
    let agents = s.agent_count() as u32;
    let sources: Vec<Vec<u32>> = (1..=agents).map(|i| input_sources(d, i)).collect();
    let budget = d.staleness_budget_ticks;
    let mut staleness: BTreeMap<(u32, u32), BTreeMap<String, u64>> = BTreeMap::new();
    let mut over_budget: BTreeMap<(u32, u32), u64> = BTreeMap::new();
    // Per tick, the edges whose input was within its own budget
    // (`[[edges]]`, else the deployment's).
    let mut fresh: BTreeMap<u64, Vec<(u32, u32)>> = BTreeMap::new();
    let mut hosts = Vec::new();
    let mut restarts = Vec::new();
    for h in &d.hosts {
        let mut records = Vec::new();
        let mut summaries = Vec::new();
        let mut before: Option<Vec<Record>> = None;
        for g in 0u32.. {
            let dir = generation_dir(out, &h.name, g);
            if g > 0 && !dir.exists() {
                break;
            }
            let recs = read_records(&dir.join(RECORDS_FILE));
            if let Some(prev) = &before {
                let (gap, restart) = restart_gap(h, g, prev, &recs, out).map_err(|e| other(&e))?;
                records.extend(gap);
                restarts.push(restart);
            }
            summaries.push(
                fs::read_to_string(dir.join("summary.json"))
                    .ok()
                    .and_then(|t| serde_json::from_str::<Value>(&t).ok())
                    .unwrap_or(Value::Null),
            );
            records.extend_from_slice(&recs);
            before = Some(recs);
        }
        let own_safety = host_safety(&s, h, &records);
        let mut entry = json!({
            "name": h.name,
            "records": records.len(),
            "summary": summaries.first().cloned().unwrap_or(Value::Null),
            "safety": own_safety,
        });
        if summaries.len() > 1 {
            entry["restarted_runs"] = Value::Array(summaries.split_off(1));
        }
        hosts.push(entry);
        for r in records {
            if let Record::Flow {
                tick,
                task,
                computed,
                offset,
                n,
                ages,
            } = r
                && task.role == Role::Agent
                && computed
                && let Some(src) = sources.get(task.id as usize - 1)
            {
                for (j, &age) in ages.iter().enumerate().take(n as usize) {
                    let Some(&from) = src.get(offset as usize + j) else {
                        continue;
                    };
                    let key = if age == AGE_NEVER {
                        "never".to_owned()
                    } else {
                        age.to_string()
                    };
                    let edge = (from, task.id);
                    *staleness.entry(edge).or_default().entry(key).or_default() += 1;
                    let edge_budget = s.safety.edge_ticks(from, task.id, s.period).0;
                    if age != AGE_NEVER && u64::from(age) <= edge_budget {
                        fresh.entry(tick).or_default().push(edge);
                    } else {
                        *over_budget.entry(edge).or_default() += 1;
                    }
                }
            }
            recorder.push(r).map_err(|e| other(&e))?;
        }
    }
    let rows = recorder.rows();
    let mut summary = recorder.finish(&s).map_err(|e| other(&e))?;
    for h in &d.hosts {
        write_host_columns(out, &host_dir(out, &h.name), h).map_err(|e| other(&e))?;
    }
    // Graph health per tick, over the rows written.
    let mut healthy = 0u64;
    let mut min_reachable = agents;
    let mut events = Vec::new();
    let mut unhealthy_since: Option<u64> = None;
    for k in 0..rows {
        let f = fresh.get(&k).map(Vec::as_slice).unwrap_or(&[]);
        let mut reached = vec![false; agents as usize + 1];
        reached[0] = true;
        for _ in 0..=agents {
            for &(from, to) in f {
                if reached[from as usize] {
                    reached[to as usize] = true;
                }
            }
        }
        let n = reached.iter().skip(1).filter(|r| **r).count() as u32;
        min_reachable = min_reachable.min(n);
        if n == agents {
            healthy += 1;
            if let Some(since) = unhealthy_since.take() {
                events.push(
                    json!({ "tick": k, "event": "graph recovered", "unhealthy_since_tick": since }),
                );
            }
        } else if unhealthy_since.is_none() {
            unhealthy_since = Some(k);
            events.push(json!({ "tick": k, "event": "graph unhealthy", "reachable": n }));
        }
    }
    let cross: Vec<(u32, u32)> = d.cross_edges.iter().map(|e| (e.from, e.to)).collect();
    let mut csv = String::from("edge,age_ticks,count\n");
    for ((f, t), h) in &staleness {
        let mut ages: Vec<(u64, u64)> = h
            .iter()
            .filter_map(|(a, c)| a.parse::<u64>().ok().map(|a| (a, *c)))
            .collect();
        ages.sort_unstable();
        for (a, c) in ages {
            csv.push_str(&format!("{f}->{t},{a},{c}\n"));
        }
    }
    fs::write(out.join("staleness.csv"), csv).map_err(|e| other(&e))?;
    let edges: BTreeMap<String, Value> = staleness
        .iter()
        .map(|(&(f, t), h)| {
            (
                format!("{f}->{t}"),
                json!({
                    "cross_host": cross.contains(&(f, t)),
                    "budget_ticks": s.safety.edge_ticks(f, t, s.period).0,
                    "ages": h,
                    "over_budget_ticks": over_budget.get(&(f, t)).copied().unwrap_or(0),
                }),
            )
        })
        .collect();
    summary.deadline = Some(deployment_deadline(&hosts));
    summary.deployment = Some(json!({
        "name": d.name,
        "hosts": hosts,
        "cross_host_edges": d.cross_edges.iter().map(|e| json!({
            "edge": format!("{}->{}", e.from, e.to), "from_host": e.from_host, "to_host": e.to_host,
        })).collect::<Vec<_>>(),
        "staleness_budget_ticks": budget,
        "staleness_ticks": edges,
        "graph_health": {
            "ticks": rows,
            "all_reachable_ticks": healthy,
            "min_reachable": min_reachable,
            "events": events,
        },
    }));
    summary.failed = failed;
    output::write_summary(out, &summary).map_err(|e| other(&e))?;
    let text = serde_json::to_string_pretty(&restarts).map_err(|e| other(&e))?;
    fs::write(out.join(RESTARTS_FILE), text).map_err(|e| other(&e))?;
    Ok(summary)
}

/// The restarts of a merged report's hosts (`armada replay` reads them).
pub const RESTARTS_FILE: &str = "restarts.json";

/// What host `h`'s controllers did from their last record of its run
/// before (`prev`, which died) up to the first tick of run `generation`
/// (`next`): nothing. Each has a data flow record of a tick it did not
/// compute, and an agent its last computed outputs held, as the engine
/// records a controller that did not compute. (Its plants' ticks are in
/// `next`: the host recorded them when it started again.) Also the
/// restart as `restarts.json` tells it, with each agent's snapshot written
/// next to it.
fn restart_gap(
    h: &super::Host,
    generation: u32,
    prev: &[Record],
    next: &[Record],
    out: &Path,
) -> std::io::Result<(Vec<Record>, Value)> {
    use crate::record::TaskName;
    let first = next
        .iter()
        .filter_map(|r| match r {
            Record::Flow { tick, .. } => Some(*tick),
            _ => None,
        })
        .min()
        .unwrap_or(0);
    let mut controllers: Vec<TaskName> = h
        .agents
        .iter()
        .map(|&id| TaskName {
            role: Role::Agent,
            id,
        })
        .collect();
    if h.leader {
        controllers.insert(
            0,
            TaskName {
                role: Role::Leader,
                id: 0,
            },
        );
    }
    let mut gap = Vec::new();
    for task in controllers {
        let last_flow = prev
            .iter()
            .filter_map(|r| match r {
                Record::Flow { tick, task: t, .. } if *t == task => Some(*tick),
                _ => None,
            })
            .max();
        let outputs = prev
            .iter()
            .rev()
            .find(|r| matches!(r, Record::Agent { agent, held: 0, .. } if task.role == Role::Agent && *agent == task.id))
            .copied()
            .unwrap_or_else(|| Record::agent_not_computed(task.id));
        let from = last_flow.map_or(0, |k| k + 1);
        for k in from..first {
            gap.push(Record::Flow {
                tick: k,
                task,
                computed: false,
                offset: 0,
                n: 0,
                ages: [0; crate::record::FLOW_AGES],
            });
            if task.role == Role::Agent {
                gap.push(outputs.at_tick(k));
            }
        }
    }
    let mut plants = Vec::new();
    for r in prev {
        if let Record::Plant { tick, arm, .. } = *r {
            match plants.iter_mut().find(|(a, _)| *a == arm) {
                Some(p) => p.1 = tick,
                None => plants.push((arm, tick)),
            }
        }
    }
    let snapshots = super::restart::last_snapshots(prev).map_err(std::io::Error::other)?;
    let mut agents = Vec::new();
    for snap in snapshots.iter().filter(|s| h.agents.contains(&s.sender)) {
        let file = format!("restart-agent-{}.{generation}.bin", snap.sender);
        fs::write(out.join(&file), snap.to_bytes())?;
        agents.push(json!({ "agent": snap.sender, "snapshot_tick": snap.tick, "file": file }));
    }
    let restart = json!({
        "host": h.name,
        "generation": generation,
        "first_tick": first,
        "plants": plants.iter().map(|&(arm, last)| json!({ "arm": arm, "last_tick": last, "stopped_afresh_at": last + 1 })).collect::<Vec<_>>(),
        "agents": agents,
    });
    Ok((gap, restart))
}

/// The arm or agent a `trajectory.csv` column belongs to (`q1_2` → 1,
/// `held2` → 2); `None` for `t`.
fn column_owner(name: &str) -> Option<u32> {
    let rest = name.trim_start_matches(|c: char| c.is_ascii_alphabetic());
    let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
    digits.parse().ok()
}

/// Writes `dir/trajectory.csv`: the columns of the merged trajectory that
/// belong to host `h` (its arms and agents).
fn write_host_columns(out: &Path, dir: &Path, h: &super::Host) -> std::io::Result<()> {
    let text = fs::read_to_string(out.join("trajectory.csv"))?;
    let mut lines = text.lines();
    let Some(header) = lines.next() else {
        return Ok(());
    };
    let keep: Vec<bool> = header
        .split(',')
        .map(|c| match column_owner(c) {
            None => true,
            Some(0) => h.leader,
            Some(i) => h.agents.contains(&i),
        })
        .collect();
    let pick = |line: &str| -> String {
        line.split(',')
            .zip(&keep)
            .filter(|(_, k)| **k)
            .map(|(c, _)| c)
            .collect::<Vec<_>>()
            .join(",")
    };
    let mut o = pick(header);
    o.push('\n');
    for l in lines {
        o.push_str(&pick(l));
        o.push('\n');
    }
    fs::write(dir.join("trajectory.csv"), o)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trajectory_columns_are_told_apart_by_arm_and_agent() {
        assert_eq!(column_owner("t"), None);
        assert_eq!(column_owner("q0_1"), Some(0));
        assert_eq!(column_owner("tau12_3"), Some(12));
        assert_eq!(column_owner("tauc2_1"), Some(2));
        assert_eq!(column_owner("eA1_2"), Some(1));
        assert_eq!(column_owner("held3"), Some(3));
    }

    #[test]
    fn the_deadline_section_lists_every_run_and_sums_those_with_counts() {
        let counts = |ticks: u64, missed: u64, preempted: u64| {
            json!({ "deadline": { "ticks": ticks, "missed": missed, "preempted": preempted,
                                  "overruns": missed - preempted, "task_misses": 3 * missed } })
        };
        let hosts = [
            json!({ "name": "a", "summary": counts(5000, 7, 5) }),
            // Killed before it wrote a summary, then started again twice.
            json!({ "name": "b", "summary": Value::Null,
                    "restarted_runs": [counts(1200, 40, 40), counts(2000, 1, 0)] }),
            // A summary without a deadline section counts as none.
            json!({ "name": "c", "summary": { "host_stall": null } }),
        ];
        let d = deployment_deadline(&hosts);
        let runs = d["runs"].as_array().unwrap();
        let listed: Vec<(&str, u64, bool)> = runs
            .iter()
            .map(|r| {
                let host = r["host"].as_str().unwrap();
                (
                    host,
                    r["generation"].as_u64().unwrap(),
                    r["counts"].is_null(),
                )
            })
            .collect();
        assert_eq!(
            listed,
            [
                ("a", 0, false),
                ("b", 0, true),
                ("b", 1, false),
                ("b", 2, false),
                ("c", 0, true)
            ]
        );
        assert_eq!(runs[2]["counts"]["preempted"], 40);
        assert_eq!(d["runs_counted"], 3);
        assert_eq!(d["host_ticks"], 8200);
        assert_eq!(d["host_ticks_missed"], 48);
        assert_eq!(d["host_ticks_preempted"], 45);
        assert_eq!(d["host_ticks_overrun"], 3);
        assert_eq!(d["task_misses"], 144);
    }
}
