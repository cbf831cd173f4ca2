//! `armada hil`: starts the plant host and one process per controller,
//! applies the fault plan's kills (and restarts the killed agent from its
//! last published estimator snapshot), then merges every process's records
//! into `trajectory.csv`, `summary.json` (with a `hil` section) and
//! `timeline.jsonl`.
//!
//! A child that ends unsuccessfully without the plan killing it (the plant
//! host or a controller, `kill -9` included) ends the rehearsal within a few
//! ticks: the others are stopped, the files merged with `failed` in
//! `summary.json`, shared memory released, and the error names the child
//! ([`RunError::Died`], or its own `<stem>.error`). SIGINT/SIGTERM stop the
//! rehearsal at any time, start-up included, within half a second and the
//! merge.

use std::collections::{BTreeMap, HashMap};
use std::fs::{self, File};
use std::io::{BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use armada_runtime::bus::ipc::{IpcBus, cleanup_dead_nodes, cleanup_dead_nodes_until};
use armada_runtime::clock::monotonic_now_abs;
use armada_runtime::rt::RtMode;
use serde_json::{Value, json};

use super::child::{EDGE_BYTES, EdgeAge, Link, MISSING_AGE, Writer, hil_dir};
use super::fault::{Fault, FaultPlan};
use crate::engine::frame_qos;
use crate::messages::{EstimatorSnapshot, Slot};
use crate::output;
use crate::realtime::link::{ORPHANED_EXIT, complain, tell};
use crate::realtime::placement::{Placement, TaskRef};
use crate::realtime::{RunError, current_tick, new_run_id};
use crate::record::{RECORD_BYTES, Record, Recorder};
use crate::scenario::Scenario;
use crate::summary::Summary;
use crate::system::{DofVisitor, with_dof};
use crate::topology::{FrameId, Port};

/// An edge counts as alive for graph health while the message its receiver
/// used is at most this many ticks older than the one it needed.
pub const FRESH_AGE: u32 = 10;

/// A HIL run's settings.
#[derive(Debug, Clone)]
pub struct HilConfig {
    pub scenario: Scenario,
    pub scenario_toml: String,
    pub out: PathBuf,
    pub ticks: u64,
    pub faults: Vec<String>,
    pub seed: u64,
    pub rt: RtMode,
    pub status: bool,
    /// The `armada` binary for the child processes (default: this executable).
    pub exe: Option<PathBuf>,
    /// Test hook: the first process of this role stops its record writer
    /// once, at this tick, for this long (`--inject-writer-stall`).
    pub writer_stall: Option<(String, u64, Duration)>,
}

/// The arguments of one child (`armada hil-child`).
#[derive(Debug, Clone)]
pub struct ChildArgs {
    pub dir: PathBuf,
    pub run_id: String,
    /// `plant-host`, `leader` or `agent/<i>`.
    pub role: String,
    pub generation: u32,
    pub ticks: u64,
    pub cpu: Option<usize>,
    pub rt: RtMode,
    /// An estimator snapshot to resume from (agents).
    pub restore: Option<PathBuf>,
    /// Test hook: stop the record writer once, at this tick, for this long.
    pub writer_stall: Option<(u64, Duration)>,
}

fn stem(role: &str, generation: u32) -> String {
    format!("{}.{generation}", role.replace('/', "-"))
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> RunError + '_ {
    move |e| RunError::Process(format!("{}: {e}", path.display()))
}

/// The body of `armada hil-child`.
pub fn child_main(a: &ChildArgs) -> Result<(), RunError> {
    armada_runtime::signal::ignore_interrupt();
    let path = a.dir.join("scenario.toml");
    let text = fs::read_to_string(&path).map_err(io_err(&path))?;
    let scenario = Scenario::from_toml(&text)?;
    let plan = FaultPlan::load(&a.dir, &scenario).map_err(|e| RunError::Process(e.to_string()))?;
    with_dof(&scenario, Child_ { a, plan: &plan })
}

struct Child_<'a> {
    a: &'a ChildArgs,
    plan: &'a FaultPlan,
}

impl DofVisitor for Child_<'_> {
    type Output = Result<(), RunError>;

    fn visit<const N: usize>(self, s: &Scenario) -> Result<(), RunError> {
        let a = self.a;
        let restore = match &a.restore {
            Some(p) => {
                let bytes = fs::read(p).map_err(io_err(p))?;
                Some(EstimatorSnapshot::from_bytes(&bytes).ok_or_else(|| {
                    RunError::Process(format!("{}: not an estimator snapshot", p.display()))
                })?)
            }
            None => None,
        };
        let link = Link::open()?;
        // Controllers share their core: dataflow priorities, as `run
        // --placement per-agent` gives them (leader first, then agents in
        // topological order), so a waiting agent never keeps its producer
        // off the core.
        let task = match a.role.as_str() {
            "plant-host" => Some(TaskRef::Plant(0)),
            r => TaskRef::parse(r, s.agent_count() as u32),
        };
        let priority = task
            .and_then(|t| Placement::per_agent_on(s, |_| a.cpu.unwrap_or(1)).priority_of(t))
            .unwrap_or(crate::realtime::EXECUTOR_PRIORITY);
        crate::realtime::link::setup_rt(a.rt, a.cpu, priority)?;
        let bus = IpcBus::new(&a.run_id).map_err(|e| RunError::Process(e.to_string()))?;
        let name = stem(&a.role, a.generation);
        let writer = Writer::spawn(&a.dir, &a.run_id, &name, a.writer_stall)?;
        let result = if a.role == "plant-host" {
            super::plant_host::run::<N>(
                s,
                self.plan,
                &bus,
                &link,
                &writer,
                a.ticks,
                Duration::from_micros(150),
            )
            .and_then(|o| serde_json::to_value(o).map_err(|e| e.to_string()))
        } else {
            super::controller::run::<N>(
                s,
                self.plan,
                &a.role,
                a.generation,
                restore.as_ref(),
                &bus,
                &link,
                &writer,
                a.ticks,
            )
            .and_then(|o| serde_json::to_value(o).map_err(|e| e.to_string()))
        };
        // The records up to here reach their files however this ends.
        let written = writer.finish();
        drop(bus);
        // Every way out below ends the process: the link thread blocks on stdin.
        if link.orphaned() {
            complain(format_args!(
                "armada hil-child {}: the supervisor is gone (its end of the control pipe closed); stopped, records kept",
                a.role
            ));
            std::process::exit(ORPHANED_EXIT);
        }
        written?;
        let hdir = hil_dir(&a.dir);
        match result {
            Ok(v) => {
                let path = hdir.join(format!("{name}.json"));
                fs::write(&path, v.to_string()).map_err(io_err(&path))?;
                tell(format_args!("DONE"));
                std::process::exit(0);
            }
            Err(e) => {
                let path = hdir.join(format!("{name}.error"));
                let _ = fs::write(&path, &e);
                complain(format_args!("armada hil-child {}: {e}", a.role));
                std::process::exit(1);
            }
        }
    }
}

struct Proc {
    role: String,
    generation: u32,
    child: Child,
    stdin: ChildStdin,
}

/// A timeline entry.
fn event(tick: u64, period: f64, what: &str, detail: Value) -> Value {
    json!({ "tick": tick, "t_s": tick as f64 * period, "event": what, "detail": detail })
}

/// How often the supervisor looks at its children.
const POLL: Duration = Duration::from_millis(2);

/// How long children told to stop have to write their files.
const STOP_GRACE: Duration = Duration::from_millis(500);

/// The children of a rehearsal: how to start one, and what they say.
struct Children<'a> {
    cfg: &'a HilConfig,
    exe: PathBuf,
    run_id: String,
    hdir: PathBuf,
    line_tx: mpsc::Sender<(String, String)>,
    lines: mpsc::Receiver<(String, String)>,
    procs: Vec<Proc>,
    /// The thread that keeps the agents' estimator snapshots, and its stop.
    keeper: Option<std::thread::JoinHandle<Result<Refused, String>>>,
    keeper_stop: Arc<AtomicBool>,
}

impl Children<'_> {
    /// Starts `role` (its `generation`, resuming from `restore`).
    fn spawn(&self, role: &str, generation: u32, restore: Option<&Path>) -> Result<Proc, RunError> {
        let cfg = self.cfg;
        let mut cmd = Command::new(&self.exe);
        cmd.arg("hil-child")
            .arg("--dir")
            .arg(&cfg.out)
            .arg("--run-id")
            .arg(&self.run_id)
            .arg("--role")
            .arg(role)
            .arg("--generation")
            .arg(generation.to_string())
            .arg("--ticks")
            .arg(cfg.ticks.to_string())
            .arg("--rt")
            .arg(cfg.rt.to_string())
            .arg("--cpu")
            .arg(if role == "plant-host" { "0" } else { "1" });
        if let Some(r) = restore {
            cmd.arg("--restore").arg(r);
        }
        if let Some((_, tick, pause)) = cfg
            .writer_stall
            .as_ref()
            .filter(|(r, ..)| r == role && generation == 0)
        {
            cmd.arg("--writer-stall")
                .arg(format!("{tick}:{}", pause.as_micros()));
        }
        let (child, stdin) = crate::realtime::link::spawn_child(
            &mut cmd,
            role,
            stem(role, generation),
            &self.line_tx,
        )?;
        Ok(Proc {
            role: role.to_owned(),
            generation,
            child,
            stdin,
        })
    }

    /// Why child `p` failed, ended with `status` at `tick`: its own word
    /// (`<stem>.error`), or how it died.
    fn failure(&self, p: &Proc, status: std::process::ExitStatus, tick: u64) -> RunError {
        let path = self
            .hdir
            .join(format!("{}.error", stem(&p.role, p.generation)));
        match fs::read_to_string(&path) {
            Ok(reason) => RunError::Executor {
                executor: p.role.clone(),
                reason,
            },
            Err(_) => RunError::died("hil process", &p.role, status, tick),
        }
    }

    /// The first child that ended unsuccessfully, as an error.
    fn first_failure(&mut self, tick: u64) -> Result<Option<RunError>, RunError> {
        for i in 0..self.procs.len() {
            if let Some(st) = self.procs[i].child.try_wait()?
                && !st.success()
            {
                return Ok(Some(self.failure(&self.procs[i], st, tick)));
            }
        }
        Ok(None)
    }

    /// Waits until the children `names` said `READY`; their `RT` notes.
    /// Ends early on `stop` or when a child fails.
    fn wait_ready(&mut self, names: &[String], stop: &AtomicBool) -> Result<Vec<String>, RunError> {
        let mut notes = Vec::new();
        let mut left: Vec<&String> = names.iter().collect();
        let until = Instant::now() + Duration::from_secs(30);
        while !left.is_empty() {
            if stop.load(Ordering::Relaxed) {
                return Err(RunError::Stopped);
            }
            if let Some(e) = self.first_failure(0)? {
                return Err(e);
            }
            if Instant::now() >= until {
                return Err(RunError::Process(format!("{left:?} did not become ready")));
            }
            while let Ok((name, line)) = self.lines.recv_timeout(Duration::from_millis(10)) {
                if line.trim() == "READY" {
                    left.retain(|n| **n != name);
                } else if let Some(n) = line.strip_prefix("RT ") {
                    notes.push(format!("{name}: {n}"));
                }
            }
        }
        Ok(notes)
    }

    /// Tells every child to stop before tick `at`.
    fn stop_all(&mut self, at: u64) {
        for p in self.procs.iter_mut() {
            let _ = writeln!(p.stdin, "STOP {at}").and_then(|_| p.stdin.flush());
        }
    }

    /// Stops the snapshot keeper; a note for each agent whose snapshots
    /// it refused, or one if it failed.
    fn stop_keeper(&mut self) -> Vec<String> {
        self.keeper_stop.store(true, Ordering::Relaxed);
        let Some(keeper) = self.keeper.take() else {
            return Vec::new();
        };
        match keeper.join() {
            Ok(Ok(refused)) => refused
                .iter()
                .map(|(i, (n, first))| {
                    format!(
                        "agent {i}: {n} estimator snapshots in its control frame failed their \
                         checks and were not kept (the first: {first})"
                    )
                })
                .collect(),
            Ok(Err(e)) => vec![format!(
                "no estimator snapshots were kept (a killed agent restarts from Θ̂(0)): {e}"
            )],
            Err(_) => vec!["the estimator snapshot keeper panicked".into()],
        }
    }

    /// Waits for every child until `until`, then kills those still there.
    fn reap(&mut self, until: Instant) {
        for p in self.procs.iter_mut() {
            while matches!(p.child.try_wait(), Ok(None)) && Instant::now() < until {
                std::thread::sleep(Duration::from_millis(2));
            }
            let _ = p.child.kill();
            let _ = p.child.wait();
        }
    }
}

/// What the rehearsal's loop hands the merge.
struct Played {
    timeline: Vec<Value>,
    restarts: Vec<Value>,
    failure: Option<RunError>,
}

/// Runs a HIL rehearsal; `stop` (SIGINT/SIGTERM) ends it early.
pub fn run_hil(cfg: &HilConfig, stop: &AtomicBool) -> Result<Summary, RunError> {
    let s = &cfg.scenario;
    let plan =
        FaultPlan::parse(&cfg.faults, cfg.seed, s).map_err(|e| RunError::Process(e.to_string()))?;
    let _ = cleanup_dead_nodes_until(stop);
    super::child::remove_stale_journals();
    output::create_dir(&cfg.out)?;
    let hdir = hil_dir(&cfg.out);
    if hdir.exists() {
        fs::remove_dir_all(&hdir).map_err(io_err(&hdir))?;
    }
    output::create_dir(&hdir)?;
    let scenario_path = cfg.out.join("scenario.toml");
    fs::write(&scenario_path, &cfg.scenario_toml).map_err(io_err(&scenario_path))?;
    plan.write(&cfg.out).map_err(io_err(&cfg.out))?;
    let exe = match &cfg.exe {
        Some(p) => p.clone(),
        None => std::env::current_exe()?,
    };
    let (line_tx, lines) = mpsc::channel::<(String, String)>();
    let mut kids = Children {
        cfg,
        exe,
        run_id: new_run_id(),
        hdir: hdir.clone(),
        line_tx,
        lines,
        procs: Vec::new(),
        keeper: None,
        keeper_stop: Arc::new(AtomicBool::new(false)),
    };
    let mut rt_notes = Vec::new();
    let played = rehearse(cfg, &plan, &mut kids, stop, &mut rt_notes);
    if played.is_err() {
        // Called off before or while running: stop every child now.
        kids.stop_all(0);
    }
    // Every child was told to stop (or is done): one grace period to write
    // its files, then whatever is left is killed and its shared memory
    // released.
    kids.reap(Instant::now() + STOP_GRACE);
    rt_notes.extend(kids.stop_keeper());
    // Every child is gone: what one had not written is in its journal. A
    // journal that cannot be read loses its records, not the run's merge.
    rt_notes.extend(recover_journals(&cfg.out, &kids.run_id));
    // What a child that died held in shared memory is released now, not
    // only at the next start.
    let lost = match &played {
        Ok(p) => p.failure.is_some(),
        Err(e) => !matches!(e, RunError::Stopped),
    };
    if lost {
        let _ = cleanup_dead_nodes();
    }
    let played = played?;
    let failed = played.failure.as_ref().map(ToString::to_string);
    let merged = merge(
        cfg,
        &plan,
        &hdir,
        played.timeline,
        played.restarts,
        rt_notes,
        failed,
    );
    match played.failure {
        Some(e) => Err(e),
        None => merged,
    }
}

/// Writes what every ended child of run `run_id` left in its journal into
/// its files; a note for each child that had something there, or whose
/// journal could not be read.
fn recover_journals(out: &Path, run_id: &str) -> Vec<String> {
    let names = match super::child::journaled(run_id) {
        Ok(n) => n,
        Err(e) => {
            return vec![format!(
                "crash journals in /dev/shm could not be listed: {e}"
            )];
        }
    };
    let mut notes = Vec::new();
    for name in names {
        match super::child::recover(out, run_id, &name) {
            Ok(Some(r)) if r.records > 0 || r.overwritten => notes.push(format!(
                "{name}: {} records written from its journal after it ended{}",
                r.records,
                if r.overwritten {
                    ", older unwritten ones overwritten"
                } else {
                    ""
                }
            )),
            Ok(_) => {}
            Err(e) => notes.push(format!("{name}: its journal could not be recovered: {e}")),
        }
    }
    notes
}

/// Per agent: snapshots refused, and the first one's fault.
type Refused = BTreeMap<u32, (u64, armada_runtime::bus::Violation)>;

/// The latest estimator snapshot of every agent (index = agent id).
type Snapshots = Arc<Mutex<Vec<Option<EstimatorSnapshot>>>>;

/// Keeps the latest estimator snapshot of every agent in `snapshots`, off
/// the real-time path, until `stop`: it reads each agent's control frame,
/// where the agent writes its estimator state with its command, so the
/// snapshot kept is that of a tick whose command the plant may have taken.
/// A snapshot whose slots fail their checks is not kept; what comes back
/// is, per agent that sent such, how many and the first one's fault.
fn spawn_keeper(
    run_id: String,
    scenario: Scenario,
    snapshots: Snapshots,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<Result<Refused, String>> {
    std::thread::spawn(move || -> Result<Refused, String> {
        let topo = super::topology(&scenario)?;
        let dof = scenario.dof as u32;
        let bus = IpcBus::new(&run_id).map_err(|e| e.to_string())?;
        let mut subs = Vec::new();
        for i in 1..=scenario.agent_count() as u32 {
            let f = FrameId {
                executor: topo.executor_of(TaskRef::Agent(i)),
                port: Port::Control,
            };
            let at = topo
                .snapshot_at(i)
                .ok_or_else(|| format!("agent {i}: its frame carries no snapshot"))?;
            let sub = bus
                .frame_subscriber::<Slot>(&f.service(), &frame_qos(&topo, f))
                .map_err(|e| e.to_string())?;
            subs.push((i, at, sub));
        }
        let mut refused = Refused::new();
        while !stop.load(Ordering::Relaxed) {
            for (i, at, sub) in subs.iter_mut() {
                // Every frame since the last look, oldest first.
                while let Some(got) = sub
                    .receive_with(|slots| {
                        let part = slots.get(at.clone()).unwrap_or(&[]);
                        // Slots no task wrote yet: the agent has not
                        // computed a tick since it started.
                        if part.first().is_some_and(|s| s.task == 0) {
                            return None;
                        }
                        Some(EstimatorSnapshot::from_slots(*i, dof, part))
                    })
                    .map_err(|e| e.to_string())?
                {
                    let snap = match got {
                        None => continue,
                        Some(Ok(snap)) => snap,
                        Some(Err(v)) => {
                            refused.entry(*i).or_insert((0, v)).0 += 1;
                            continue;
                        }
                    };
                    if let Ok(mut v) = snapshots.lock() {
                        let kept = &mut v[*i as usize];
                        if kept.is_none_or(|k| snap.tick > k.tick) {
                            *kept = Some(snap);
                        }
                    }
                }
            }
            std::thread::sleep(Duration::from_micros(500));
        }
        Ok(refused)
    })
}

/// Starts the children, runs the rehearsal with the plan's kills and
/// restarts, and stops the children when it is over, `stop` is set or a
/// child fails (the failure is in the result).
fn rehearse(
    cfg: &HilConfig,
    plan: &FaultPlan,
    kids: &mut Children<'_>,
    stop: &AtomicBool,
    rt_notes: &mut Vec<String>,
) -> Result<Played, RunError> {
    let s = &cfg.scenario;
    let period = Duration::from_secs_f64(s.period);
    let agents = s.agent_count() as u32;
    let mut roles = vec!["plant-host".to_owned(), "leader".to_owned()];
    roles.extend((1..=agents).map(|i| format!("agent/{i}")));
    for r in &roles {
        let p = kids.spawn(r, 0, None)?;
        kids.procs.push(p);
    }
    let names: Vec<String> = roles.iter().map(|r| stem(r, 0)).collect();
    rt_notes.extend(kids.wait_ready(&names, stop)?);
    let t0 = monotonic_now_abs() + 100_000_000;
    for p in kids.procs.iter_mut() {
        writeln!(p.stdin, "START {t0}").and_then(|_| p.stdin.flush())?;
    }
    let snapshots: Snapshots = Arc::new(Mutex::new(vec![None; agents as usize + 1]));
    kids.keeper = Some(spawn_keeper(
        kids.run_id.clone(),
        s.clone(),
        Arc::clone(&snapshots),
        Arc::clone(&kids.keeper_stop),
    ));

    let mut played = Played {
        timeline: Vec::new(),
        restarts: Vec::new(),
        failure: None,
    };
    let mut kills: Vec<(u32, u64)> = plan.kills().collect();
    kills.sort_by_key(|k| k.1);
    let mut last_status = Instant::now();
    let mut plant_status = String::new();
    loop {
        std::thread::sleep(POLL);
        while let Ok((name, l)) = kids.lines.try_recv() {
            if let Some(n) = l.strip_prefix("RT ") {
                rt_notes.push(format!("{name}: {n}"));
            } else if let Some(v) = l.strip_prefix("HILSTATUS ") {
                plant_status = v.to_owned();
            }
        }
        let now_tick = current_tick(t0, period);
        if let Some(&(agent, at)) = kills.first()
            && now_tick >= at
        {
            kills.remove(0);
            match restart(kids, &snapshots, agent, t0, stop, rt_notes, &mut played) {
                // Asked to stop while the agent was coming back: stop below.
                Ok(()) | Err(RunError::Stopped) => {}
                Err(e) => played.failure = Some(e),
            }
        }
        if played.failure.is_none() {
            played.failure = kids.first_failure(now_tick)?;
        }
        let mut all_done = true;
        for p in kids.procs.iter_mut() {
            if p.child.try_wait()?.is_none() {
                all_done = false;
            }
        }
        if played.failure.is_some()
            || stop.load(Ordering::Relaxed)
            || all_done
            || now_tick > cfg.ticks + 200
        {
            kids.stop_all(now_tick + 5);
            return Ok(played);
        }
        if cfg.status && last_status.elapsed() >= Duration::from_secs(1) {
            last_status = Instant::now();
            status_line(now_tick, s.period, &plant_status, played.restarts.len());
        }
    }
}

/// The supervisor's status line (once per second; never panics).
fn status_line(now_tick: u64, period: f64, plant_status: &str, restarted: usize) {
    let v: Vec<u64> = plant_status
        .split_whitespace()
        .filter_map(|x| x.parse().ok())
        .collect();
    match v[..] {
        [late, missing, safe, worst] => tell(format_args!(
            "[armada hil] tick {now_tick} ({:.1} s): commands late {late}, missing {missing}; \
             safe-stop ticks {safe}; plant host worst wake-up {:.1} µs; restarts {restarted}",
            now_tick as f64 * period,
            worst as f64 / 1e3
        )),
        _ => tell(format_args!(
            "[armada hil] tick {now_tick} ({:.1} s)",
            now_tick as f64 * period
        )),
    };
}

/// The plan's `kill -9` of `agent`, and its restart from the latest
/// estimator snapshot the supervisor kept.
fn restart(
    kids: &mut Children<'_>,
    snapshots: &Snapshots,
    agent: u32,
    t0: u64,
    stop: &AtomicBool,
    rt_notes: &mut Vec<String>,
    played: &mut Played,
) -> Result<(), RunError> {
    let s = &kids.cfg.scenario;
    let period = Duration::from_secs_f64(s.period);
    let role = format!("agent/{agent}");
    let Some(idx) = kids.procs.iter().position(|p| p.role == role) else {
        return Ok(());
    };
    let mut old = kids.procs.remove(idx);
    let _ = old.child.kill();
    // The kill's tick, not that of the clean-up after it (tens of ms).
    let killed_at = current_tick(t0, period);
    let _ = old.child.wait();
    // What it had handed its writer but not written is in its journal.
    let recovered =
        super::child::recover(&kids.cfg.out, &kids.run_id, &stem(&role, old.generation));
    // The killed process's ports hold places in its frame services (one
    // publisher each) until its node is cleaned up.
    let _ = cleanup_dead_nodes();
    played.timeline.push(event(
        killed_at,
        s.period,
        "killed",
        match recovered {
            Ok(r) => {
                let r = r.unwrap_or_default();
                json!({
                    "agent": agent,
                    "signal": "SIGKILL",
                    "records_recovered": r.records,
                    "records_overwritten": r.overwritten,
                })
            }
            // A recording problem, not a control one: the restart goes on.
            Err(e) => json!({
                "agent": agent,
                "signal": "SIGKILL",
                "records_recovery_error": e.to_string(),
            }),
        },
    ));
    let snap = snapshots.lock().ok().and_then(|v| v[agent as usize]);
    let restore = match snap {
        Some(sn) => {
            let path = kids
                .hdir
                .join(format!("restore-agent-{agent}.{}.bin", old.generation + 1));
            fs::write(&path, sn.to_bytes()).map_err(io_err(&path))?;
            Some((path, sn.tick))
        }
        None => None,
    };
    let generation = old.generation + 1;
    let p = kids.spawn(&role, generation, restore.as_ref().map(|r| r.0.as_path()))?;
    kids.procs.push(p);
    rt_notes.extend(kids.wait_ready(&[stem(&role, generation)], stop)?);
    if let Some(p) = kids.procs.last_mut() {
        writeln!(p.stdin, "START {t0}").and_then(|_| p.stdin.flush())?;
    }
    let restarted_at = current_tick(t0, period);
    let from = restore.as_ref().map(|r| r.1);
    played.timeline.push(event(
        restarted_at,
        s.period,
        "restarted",
        json!({ "agent": agent, "generation": generation, "resumed_from_snapshot_of_tick": from }),
    ));
    played.restarts.push(json!({ "agent": agent, "killed_at_tick": killed_at, "restarted_at_tick": restarted_at, "snapshot_tick": from }));
    Ok(())
}

fn read_fixed<const B: usize>(path: &Path) -> Vec<[u8; B]> {
    let mut out = Vec::new();
    let Ok(f) = File::open(path) else { return out };
    let mut r = BufReader::new(f);
    let mut buf = [0u8; B];
    while r.read_exact(&mut buf).is_ok() {
        out.push(buf);
    }
    out
}

fn files_with(hdir: &Path, ext: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = fs::read_dir(hdir)
        .map(|d| d.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    v.retain(|p| p.extension().is_some_and(|e| e == ext));
    v.sort();
    v
}

/// Merges the children's files into the run directory's outputs.
fn merge(
    cfg: &HilConfig,
    plan: &FaultPlan,
    hdir: &Path,
    mut timeline: Vec<Value>,
    restarts: Vec<Value>,
    rt_notes: Vec<String>,
    failed: Option<String>,
) -> Result<Summary, RunError> {
    let s = &cfg.scenario;
    let agents = s.agent_count() as u32;
    let mut plant_rows = Vec::new();
    let mut agent_rows: HashMap<(u32, u64), Record> = HashMap::new();
    for path in files_with(hdir, "records") {
        for b in read_fixed::<RECORD_BYTES>(&path) {
            match Record::decode(&b) {
                Some(r @ Record::Plant { .. }) => plant_rows.push(r),
                Some(r @ Record::Agent { tick, agent, .. }) => {
                    agent_rows.insert((agent, tick), r);
                }
                _ => {}
            }
        }
    }
    let ticks = plant_rows
        .iter()
        .filter_map(|r| match r {
            Record::Plant { tick, arm: 0, .. } => Some(*tick + 1),
            _ => None,
        })
        .max()
        .unwrap_or(0);
    let mut recorder = Recorder::new(s, Some(output::trajectory_writer(&cfg.out)?))?;
    for r in plant_rows {
        recorder.push(r)?;
    }
    // A tick an agent did not compute (stalled, killed, no sample) holds
    // its last outputs, as in `armada run`.
    let mut computed = vec![0u64; agents as usize + 1];
    for a in 1..=agents {
        let mut last = Record::agent_not_computed(a);
        for k in 0..ticks {
            if let Some(r) = agent_rows.get(&(a, k)) {
                last = *r;
                computed[a as usize] += 1;
            }
            recorder.push(last.at_tick(k))?;
        }
    }
    let mut summary = recorder.finish(s)?;

    // Staleness per edge and graph health per tick.
    let mut staleness: BTreeMap<(u32, u32), BTreeMap<String, u64>> = BTreeMap::new();
    let mut fresh: HashMap<u64, Vec<(u32, u32)>> = HashMap::new();
    for path in files_with(hdir, "edges") {
        for b in read_fixed::<EDGE_BYTES>(&path) {
            let e = EdgeAge::decode(&b);
            let key = if e.age == MISSING_AGE {
                "never".to_owned()
            } else {
                e.age.to_string()
            };
            *staleness
                .entry((e.from, e.to))
                .or_default()
                .entry(key)
                .or_default() += 1;
            if e.age <= FRESH_AGE {
                fresh.entry(e.tick).or_default().push((e.from, e.to));
            }
        }
    }
    let mut healthy_ticks = 0u64;
    let mut min_reachable = agents;
    let mut unhealthy_since: Option<u64> = None;
    for k in 0..ticks {
        let f = fresh.get(&k).map(Vec::as_slice).unwrap_or(&[]);
        let mut reached = vec![false; agents as usize + 1];
        reached[0] = true;
        // L+B upper triangular: agents listen to higher numbers; sweep from N down.
        for _ in 0..2 {
            for i in (1..=agents).rev() {
                if f.iter()
                    .any(|&(from, to)| to == i && reached[from as usize])
                {
                    reached[i as usize] = true;
                }
            }
        }
        let n = reached.iter().skip(1).filter(|r| **r).count() as u32;
        min_reachable = min_reachable.min(n);
        if n == agents {
            healthy_ticks += 1;
            if let Some(since) = unhealthy_since.take() {
                timeline.push(event(
                    k,
                    s.period,
                    "graph recovered",
                    json!({ "unhealthy_since_tick": since }),
                ));
            }
        } else if unhealthy_since.is_none() {
            unhealthy_since = Some(k);
            timeline.push(event(
                k,
                s.period,
                "graph unhealthy",
                json!({ "reachable": n }),
            ));
        }
    }
    for f in plan.faults() {
        let (tick, what) = match f {
            Fault::Kill { agent, at } => (*at, json!({ "fault": "kill", "agent": agent })),
            Fault::Stall { agent, at, ms } => {
                (*at, json!({ "fault": "stall", "agent": agent, "ms": ms }))
            }
            Fault::LeaderLoss { at, ticks } => {
                (*at, json!({ "fault": "leader-loss", "ticks": ticks }))
            }
            Fault::NanBurst { plant, at, ticks } => (
                *at,
                json!({ "fault": "nan", "plant": plant, "ticks": ticks }),
            ),
            Fault::Drop {
                from,
                to,
                p,
                window,
            } => (
                window.as_ref().map_or(0, |w| w.start),
                json!({ "fault": "drop", "edge": format!("{from}->{to}"), "p": p }),
            ),
            Fault::Delay {
                from,
                to,
                by,
                window,
            } => (
                window.as_ref().map_or(0, |w| w.start),
                json!({ "fault": "delay", "edge": format!("{from}->{to}"), "by_ticks": by }),
            ),
            Fault::Drift { ppm } => (0, json!({ "fault": "drift", "ppm": ppm })),
        };
        timeline.push(event(tick, s.period, "fault", what));
    }
    let read_json = |path: PathBuf| -> Option<Value> {
        fs::read_to_string(path)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
    };
    let plant_host = read_json(hdir.join("plant-host.0.json")).unwrap_or(Value::Null);
    if let Some(evs) = plant_host.get("events").and_then(Value::as_array) {
        for e in evs {
            let tick = e["tick"].as_u64().unwrap_or(0);
            timeline.push(event(
                tick,
                s.period,
                e["event"].as_str().unwrap_or(""),
                json!({ "plant": e["plant"] }),
            ));
        }
    }
    let controllers: Vec<Value> = files_with(hdir, "json")
        .into_iter()
        .filter(|p| {
            !p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("plant-host"))
        })
        .filter_map(read_json)
        .collect();
    timeline.sort_by_key(|e| e["tick"].as_u64().unwrap_or(0));
    let tl_path = cfg.out.join("timeline.jsonl");
    let mut tl = String::new();
    for e in &timeline {
        tl.push_str(&e.to_string());
        tl.push('\n');
    }
    fs::write(&tl_path, tl).map_err(io_err(&tl_path))?;
    // staleness.csv (what `armada report` draws as staleness.png): numeric
    // ages only; edges that never delivered are in summary.json.
    let csv_path = cfg.out.join("staleness.csv");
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
    fs::write(&csv_path, csv).map_err(io_err(&csv_path))?;
    let staleness: BTreeMap<String, &BTreeMap<String, u64>> = staleness
        .iter()
        .map(|((f, t), h)| (format!("{f}->{t}"), h))
        .collect();
    summary.hil = Some(json!({
        "seed": plan.seed(),
        "faults": plan.specs(),
        "plant_host": plant_host,
        "controllers": controllers,
        "computed_ticks": computed.iter().skip(1).collect::<Vec<_>>(),
        "staleness_ticks": staleness,
        "graph_health": {
            "ticks": ticks,
            "all_reachable_ticks": healthy_ticks,
            "min_reachable": min_reachable,
            "fresh_age_ticks": FRESH_AGE,
        },
        "restarts": restarts,
        "rt": rt_notes,
    }));
    summary.failed = failed;
    output::write_summary(&cfg.out, &summary)?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::PAPER_TOML;
    use armada_agents::estimator::EstimatorState;
    use armada_runtime::bus::Violation;

    /// Agent 1's control frame with its snapshot of `tick`, `poison`ed.
    fn frame(topo: &crate::topology::Topology, tick: u64, poison: bool) -> Vec<Slot> {
        let f = FrameId {
            executor: topo.executor_of(TaskRef::Agent(1)),
            port: Port::Control,
        };
        let mut slots = vec![Slot::default(); topo.slots(f)];
        use armada_plant::math::{Matrix, Vector};
        let st = EstimatorState::<2> {
            theta: Vector::<2>::new(1.5, tick as f64),
            phi_m1f: Matrix::<2>::identity(),
            phi_hf: Matrix::<2>::zeros(),
            tau_f: Vector::<2>::zeros(),
            w: Matrix::<2>::identity() * 2.0,
            n: Vector::<2>::zeros(),
            prev_phi_m1: Matrix::<2>::zeros(),
            prev_phi_h: Matrix::<2>::zeros(),
            prev_ww: Matrix::<2>::zeros(),
            prev_wn: Vector::<2>::zeros(),
            started: true,
        };
        let at = topo.snapshot_at(1).expect("asked for");
        EstimatorSnapshot::write_slots(tick, 1, &st, &mut slots[at.clone()]);
        if poison {
            slots[at.start].dq[0] = f64::NAN;
        }
        slots
    }

    #[test]
    fn the_keeper_keeps_the_newest_good_snapshot_and_names_the_agent_of_a_refused_one() {
        let s = Scenario::from_toml(PAPER_TOML).expect("paper");
        let topo = super::super::topology(&s).expect("topology");
        let run_id = format!("keeper-{}", std::process::id());
        let bus = IpcBus::new(&run_id).expect("bus");
        let control_of = |i: u32| {
            let f = FrameId {
                executor: topo.executor_of(TaskRef::Agent(i)),
                port: Port::Control,
            };
            let p = bus
                .frame_publisher::<Slot>(&f.service(), &frame_qos(&topo, f), topo.slots(f))
                .expect("publisher");
            (p, topo.slots(f))
        };
        let (mut publisher, _) = control_of(1);
        // Agent 2's frame exists too, with nothing written yet.
        let (mut quiet, quiet_slots) = control_of(2);
        let snapshots: Snapshots = Arc::new(Mutex::new(vec![None; 3]));
        let stop = Arc::new(AtomicBool::new(false));
        let keeper = spawn_keeper(run_id, s.clone(), Arc::clone(&snapshots), Arc::clone(&stop));
        let sent = |p: &mut armada_runtime::bus::ipc::FramePublisher<Slot>, v: &[Slot]| {
            p.send_from_fn(|i| v[i]).expect("send");
            std::thread::sleep(Duration::from_millis(20));
        };
        // Wait until the keeper is subscribed: a first good frame is kept.
        let limit = Instant::now() + Duration::from_secs(10);
        while snapshots.lock().expect("lock")[1].is_none() {
            assert!(Instant::now() < limit, "the keeper never kept a snapshot");
            sent(&mut publisher, &frame(&topo, 5, false));
        }
        let blank = vec![Slot::default(); quiet_slots];
        sent(&mut quiet, &blank);
        sent(&mut publisher, &frame(&topo, 7, false));
        sent(&mut publisher, &frame(&topo, 8, true));
        sent(&mut publisher, &frame(&topo, 6, false));
        stop.store(true, Ordering::Relaxed);
        let refused = keeper.join().expect("joined").expect("kept");
        let kept = snapshots.lock().expect("lock");
        // Tick 8 was refused, tick 6 is older than 7: 7 is kept.
        assert_eq!(kept[1].map(|k| (k.tick, k.vectors[0][1])), Some((7, 7.0)));
        // A frame no agent wrote into is no snapshot, not a refused one.
        assert!(kept[2].is_none());
        assert_eq!(
            refused.into_iter().collect::<Vec<_>>(),
            vec![(1, (1, Violation::NonFinite { field: "vectors" }))]
        );
    }
}
