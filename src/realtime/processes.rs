//! `--processes` mode: every executor is an OS process (`armada task …`)
//! started, synchronised and supervised by `armada run`.
//!
//! Start-up: the supervisor writes the scenario into the run directory and
//! starts one task process per executor with piped stdin/stdout. Each task
//! creates its iceoryx2 ports and prints `READY`; when all are ready the
//! supervisor sends `START <t0>` (CLOCK_MONOTONIC ns of tick 0, common to
//! all). To stop it sends `STOP <tick>`. Each task writes its per-tick
//! records (flushed at least every 50 ms) and its monitors into
//! `groups/` of the run directory, which the supervisor merges into
//! `trajectory.csv` and `summary.json`.
//!
//! A lost process never goes unnoticed. A task process that dies (even by
//! `kill -9`) is seen within 10 ms: the others are stopped five ticks
//! later, the records so far are merged, `summary.json` says why the run
//! failed, the shared memory of every task process is released, and the run
//! ends with [`RunError::Died`] naming the process and the tick. A task
//! process whose supervisor died sees its stdin close without a `STOP` and
//! stops at once (see [`super::link`]).

use std::fs::{self, File};
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use armada_runtime::baseline::HostBaseline;
use armada_runtime::bus::ipc::{IpcBus, cleanup_dead_nodes, cleanup_dead_nodes_until};
use armada_runtime::clock::monotonic_now_abs;
use armada_runtime::ledger::{CoreLedger, LedgerSeat};
use armada_runtime::rt::{RtMode, lock_memory};
use armada_runtime::telemetry::telemetry;

use super::group::{GroupError, GroupOutcome, RecordsLost, Timing, run_group};
use super::link::{Link, ORPHANED_EXIT, complain, setup_rt, spawn_child, tell};
use super::placement::{Placement, TaskRef};
use super::{RunConfig, RunError, current_tick, finish, new_run_id};
use crate::output::{self, OutputError};
use crate::record::{RECORD_BYTES, Record, Recorder};
use crate::scenario::Scenario;
use crate::summary::Summary;
use crate::system::{DofVisitor, System, with_dof};
use crate::topology::{ExecutorId, Topology};

/// The run's placement, written for the task processes.
const PLACEMENT_FILE: &str = "placement.toml";

/// Arguments of one task process (`armada task`).
#[derive(Debug, Clone)]
pub struct TaskArgs {
    pub dir: PathBuf,
    pub run_id: String,
    pub executor: String,
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority of the executor thread.
    pub priority: u8,
    /// Slots in the run's core ledger, and this executor's seat in it.
    pub ledger_slots: usize,
    pub seat: LedgerSeat,
    pub tasks: Vec<String>,
    pub ticks: u64,
    pub rt: RtMode,
    pub deadline: Duration,
    pub spin_margin: Duration,
    /// `<task>@<tick>:<µs>` (see [`super::Injection::parse`]).
    pub inject: Option<String>,
}

fn groups_dir(dir: &Path) -> PathBuf {
    dir.join("groups")
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> RunError + '_ {
    move |e| {
        RunError::Output(OutputError {
            path: path.to_path_buf(),
            source: e,
        })
    }
}

/// Runs every executor of `cfg` as a task process; `stop` ends the run.
pub fn run_processes(cfg: &RunConfig, stop: &AtomicBool) -> Result<Summary, RunError> {
    let s = &cfg.scenario;
    cfg.placement.validate(s)?;
    let _ = cleanup_dead_nodes_until(stop);
    output::create_dir(&cfg.out)?;
    let gdir = groups_dir(&cfg.out);
    output::create_dir(&gdir)?;
    let topo = Topology::new(s, &cfg.placement)?;
    let scenario_path = cfg.out.join("scenario.toml");
    fs::write(&scenario_path, &cfg.scenario_toml).map_err(io_err(&scenario_path))?;
    let placement_path = cfg.out.join(PLACEMENT_FILE);
    fs::write(&placement_path, cfg.placement.to_toml()).map_err(io_err(&placement_path))?;
    let run_id = new_run_id();
    let ticks = cfg.ticks.unwrap_or(u64::MAX);
    let exe = match &cfg.task_exe {
        Some(p) => p.clone(),
        None => std::env::current_exe()?,
    };
    let mut rt_notes = vec![format!(
        "memory locked (supervisor): {}",
        lock_memory(cfg.rt).map_err(|e| RunError::Rt(e.to_string()))?
    )];
    let mut baseline: Option<HostBaseline> = None;
    let mut t0_abs = 0;

    let ledger_path = super::core_ledger_path(&cfg.out);
    let _ledger = CoreLedger::create(&ledger_path, cfg.placement.executors.len())
        .map_err(io_err(&ledger_path))?;
    let seats = cfg.placement.ledger_seats();
    let mut children: Vec<(String, Child, ChildStdin)> = Vec::new();
    let (line_tx, line_rx) = mpsc::channel::<(usize, String)>();
    let result = (|| -> Result<(Vec<GroupOutcome>, Option<RunError>), RunError> {
        for (i, e) in cfg.placement.executors.iter().enumerate() {
            if stop.load(Ordering::Relaxed) {
                // Asked to stop while starting the task processes.
                for (_, _, stdin) in children.iter_mut() {
                    let _ = writeln!(stdin, "STOP 0").and_then(|_| stdin.flush());
                }
                return Err(RunError::Stopped);
            }
            let tasks: Vec<String> = e.tasks.iter().map(TaskRef::name).collect();
            let mut cmd = Command::new(&exe);
            cmd.arg("task")
                .arg("--dir")
                .arg(&cfg.out)
                .arg("--run-id")
                .arg(&run_id)
                .arg("--executor")
                .arg(&e.name)
                .arg("--tasks")
                .arg(tasks.join(","))
                .arg("--ticks")
                .arg(ticks.to_string())
                .arg("--rt")
                .arg(cfg.rt.to_string())
                .arg("--deadline-ns")
                .arg(cfg.deadline.as_nanos().to_string())
                .arg("--spin-ns")
                .arg(cfg.spin_margin.as_nanos().to_string());
            if let Some(c) = e.cpu {
                cmd.arg("--cpu").arg(c.to_string());
            }
            cmd.arg("--priority").arg(e.priority.to_string());
            let ahead: Vec<String> = seats[i].ahead.iter().map(usize::to_string).collect();
            cmd.arg("--ledger-slots")
                .arg(seats.len().to_string())
                .arg("--seat")
                .arg(seats[i].slot.to_string())
                .arg("--seat-ahead")
                .arg(ahead.join(","));
            if let Some(inj) = &cfg.inject {
                cmd.arg("--inject").arg(inj.spec());
            }
            let what = format!("task process {}", e.name);
            let (child, stdin) = spawn_child(&mut cmd, &what, i, &line_tx)?;
            children.push((e.name.clone(), child, stdin));
        }
        // Every task reports its set-up: READY, or FAILED (the run is called off).
        let mut ready = vec![false; children.len()];
        let deadline = Instant::now() + Duration::from_secs(60);
        let call_off = |children: &mut Vec<(String, Child, ChildStdin)>| {
            for (_, _, stdin) in children.iter_mut() {
                let _ = writeln!(stdin, "STOP 0").and_then(|_| stdin.flush());
            }
        };
        while !ready.iter().all(|&r| r) {
            if stop.load(Ordering::Relaxed) {
                call_off(&mut children);
                return Err(RunError::Stopped);
            }
            // Lines first: a task that failed says why before it exits.
            while let Ok((i, l)) = line_rx.recv_timeout(Duration::from_millis(10)) {
                if l.trim() == "READY" {
                    ready[i] = true;
                } else if let Some(why) = l.strip_prefix("FAILED ") {
                    let e = RunError::Executor {
                        executor: children[i].0.clone(),
                        reason: why.to_owned(),
                    };
                    call_off(&mut children);
                    return Err(e);
                } else if let Some(note) = l.strip_prefix("RT ") {
                    rt_notes.push(format!("{}: {note}", children[i].0));
                }
            }
            for (name, child, _) in children.iter_mut() {
                if let Some(st) = child.try_wait()? {
                    let e = RunError::Executor {
                        executor: name.clone(),
                        reason: format!("task process exited during set-up ({st})"),
                    };
                    call_off(&mut children);
                    return Err(e);
                }
            }
            if Instant::now() >= deadline {
                let missing: Vec<&str> = children
                    .iter()
                    .zip(&ready)
                    .filter(|(_, r)| !**r)
                    .map(|(c, _)| c.0.as_str())
                    .collect();
                let e = RunError::Process(format!(
                    "task processes {missing:?} did not become ready within 60 s"
                ));
                call_off(&mut children);
                return Err(e);
            }
        }
        let t0 = monotonic_now_abs() + 100_000_000;
        t0_abs = t0;
        baseline = Some(super::spawn_baseline(cfg, t0)?);
        for (_, _, stdin) in children.iter_mut() {
            writeln!(stdin, "START {t0}").and_then(|_| stdin.flush())?;
        }
        // Supervise: stop on signal or when a task process dies.
        let died = supervise_children(cfg, t0, &mut children, &line_rx, stop, &mut rt_notes)?;
        // Every task process is done or was told to stop: they share one
        // grace period to write their records and outcomes.
        let until = Instant::now() + STOP_GRACE;
        let mut outcomes = Vec::new();
        for (name, child, _) in children.iter_mut() {
            let status = wait_until(child, until)?;
            let path = gdir.join(format!("{name}.outcome"));
            match fs::read(&path) {
                Ok(bytes) => outcomes.push(
                    GroupOutcome::decode(&bytes)
                        .map_err(|e| RunError::Process(format!("{}: {e}", path.display())))?,
                ),
                Err(e) => rt_notes.push(format!(
                    "task process {name} ({status}) left no outcome: {e}"
                )),
            }
        }
        Ok((outcomes, died))
    })();
    // Task processes that were told to stop get a moment to release their
    // shared memory; any still there then are killed.
    let grace = Instant::now() + Duration::from_millis(250);
    for (_, mut child, _) in children {
        while Instant::now() < grace && matches!(child.try_wait(), Ok(None)) {
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = child.kill();
        let _ = child.wait();
    }
    // What a task process that died held in shared memory is released now,
    // not only at the next start. (Task processes killed during a start-up
    // that was called off are left to the next start: cleaning a few dozen
    // nodes takes longer than a stop may.)
    if let Ok((_, Some(_))) = &result {
        let _ = cleanup_dead_nodes();
    }
    let (groups, died) = result?;
    let baseline = baseline
        .ok_or_else(|| RunError::Process("the run never started".into()))?
        .stop()
        .map_err(|e| RunError::Rt(e.to_string()))?;
    rt_notes.push(format!("host baseline: {}", baseline.granted));
    let mut recorder = Recorder::new(s, Some(output::trajectory_writer(&cfg.out)?))?
        .with_dataflow(output::dataflow_writer(&cfg.out)?)?;
    for e in &cfg.placement.executors {
        let path = gdir.join(format!("{}.records", e.name));
        let Ok(f) = File::open(&path) else { continue };
        let mut r = BufReader::new(f);
        let mut buf = [0u8; RECORD_BYTES];
        while r.read_exact(&mut buf).is_ok() {
            if let Some(rec) = Record::decode(&buf) {
                recorder.push(rec)?;
            }
        }
    }
    let _ = fs::remove_file(&ledger_path);
    // An executor that failed (e.g. a diverged plant) says why; else a task
    // process that died fails the run. Either way the records up to the
    // failure are in trajectory.csv and summary.json says why it failed.
    let failure = cfg
        .placement
        .executors
        .iter()
        .find_map(|e| {
            let reason = fs::read_to_string(gdir.join(format!("{}.error", e.name))).ok()?;
            Some(RunError::Executor {
                executor: e.name.clone(),
                reason,
            })
        })
        .or(died);
    let why = failure.as_ref().map(ToString::to_string);
    let lost = groups
        .iter()
        .fold(RecordsLost::default(), |a, g| a.and(g.records_lost));
    let summary = finish(
        cfg, &topo, recorder, &groups, &baseline, t0_abs, &rt_notes, why, lost,
    )?;
    match failure {
        Some(e) => Err(e),
        None => Ok(summary),
    }
}

/// How often the supervisor looks at its task processes.
const POLL: Duration = Duration::from_millis(10);

/// How long task processes told to stop have to write their files.
const STOP_GRACE: Duration = Duration::from_secs(2);

/// Watches the started task processes until all are done, `stop` is set or
/// one of them dies, then tells the others to stop five ticks ahead.
/// Returns the death that ended the run, if one did.
fn supervise_children(
    cfg: &RunConfig,
    t0: u64,
    children: &mut [(String, Child, ChildStdin)],
    lines: &mpsc::Receiver<(usize, String)>,
    stop: &AtomicBool,
    rt_notes: &mut Vec<String>,
) -> Result<Option<RunError>, RunError> {
    let mut status = vec![[0u64; 4]; children.len()];
    let period = cfg.period();
    let mut last_status = Instant::now();
    let status_out = super::StatusOut::new(cfg.status);
    loop {
        std::thread::sleep(POLL);
        while let Ok((i, l)) = lines.try_recv() {
            if let Some(note) = l.strip_prefix("RT ") {
                rt_notes.push(format!("{}: {note}", children[i].0));
            } else if let Some(v) = super::LiveStats::parse_status(&l) {
                status[i] = v;
            }
        }
        let now_tick = current_tick(t0, period);
        let mut died = None;
        let mut all_done = true;
        for (name, child, _) in children.iter_mut() {
            match child.try_wait()? {
                Some(st) if !st.success() => {
                    died.get_or_insert_with(|| RunError::died("task process", name, st, now_tick));
                }
                Some(_) => {}
                None => all_done = false,
            }
        }
        if all_done {
            return Ok(died);
        }
        if stop.load(Ordering::Relaxed) || died.is_some() {
            let at = now_tick + super::STOP_LEAD;
            for (_, _, stdin) in children.iter_mut() {
                let _ = writeln!(stdin, "STOP {at}").and_then(|_| stdin.flush());
            }
            return Ok(died);
        }
        if cfg.status && last_status.elapsed() >= Duration::from_secs(1) {
            last_status = Instant::now();
            let sum = |j: usize| status.iter().map(|v| v[j]).sum::<u64>();
            let worst = status.iter().map(|v| v[3]).max().unwrap_or(0);
            status_out.line(format!(
                "[armada] tick {now_tick} ({:.1} s, {} task processes): {}",
                now_tick as f64 * cfg.scenario.period,
                children.len(),
                super::LiveStats::describe(sum(0), sum(1), sum(2), worst)
            ));
        }
    }
}

/// Waits for `child` until `until`, then kills it; how it ended.
fn wait_until(child: &mut Child, until: Instant) -> Result<String, RunError> {
    loop {
        if let Some(st) = child.try_wait()? {
            return Ok(st.to_string());
        }
        if Instant::now() >= until {
            let _ = child.kill();
            let _ = child.wait();
            return Ok("killed: did not stop in time".into());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The body of `armada task`: one executor in this process.
pub fn task_main(args: &TaskArgs) -> Result<(), RunError> {
    armada_runtime::signal::ignore_interrupt();
    let path = args.dir.join("scenario.toml");
    let text = fs::read_to_string(&path).map_err(io_err(&path))?;
    let scenario = Scenario::from_toml(&text)?;
    with_dof(&scenario, Task { args })
}

struct Task<'a> {
    args: &'a TaskArgs,
}

impl DofVisitor for Task<'_> {
    type Output = Result<(), RunError>;

    fn visit<const N: usize>(self, s: &Scenario) -> Result<(), RunError> {
        let a = self.args;
        let link = Link::open()?;
        let path = a.dir.join(PLACEMENT_FILE);
        let placement = fs::read_to_string(&path)
            .map_err(io_err(&path))
            .and_then(|t| Placement::from_toml(&t, s).map_err(RunError::from))?;
        let topo = Topology::new(s, &placement)?;
        let me = placement
            .executors
            .iter()
            .position(|e| e.name == a.executor)
            .map(ExecutorId)
            .ok_or_else(|| {
                RunError::Process(format!(
                    "no executor {:?} in {}",
                    a.executor,
                    path.display()
                ))
            })?;
        let system = System::<N>::new(s)?;
        if let Err(e) = setup_rt(a.rt, a.cpu, a.priority) {
            // The supervisor says it, naming this executor.
            link.report(Err(e.to_string()));
            std::process::exit(1);
        }
        let gdir = groups_dir(&a.dir);
        let rec_path = gdir.join(format!("{}.records", a.executor));
        let file = File::create(&rec_path).map_err(io_err(&rec_path))?;
        let (tx, rx) = telemetry::<Record>(super::record_queue_capacity(s.agent_count()));
        let writer = armada_runtime::rt::spawn_off_real_time("armada-writer", move || {
            let mut w = BufWriter::with_capacity(1 << 20, file);
            let mut flushed = Instant::now();
            while let Some(r) = rx.recv() {
                w.write_all(&r.encode())?;
                // A task process that is killed loses at most the
                // records of the last RECORD_FLUSH.
                if rx.is_empty() && flushed.elapsed() >= RECORD_FLUSH {
                    w.flush()?;
                    flushed = Instant::now();
                }
            }
            w.flush()
        })?;
        let bus = match IpcBus::new(&a.run_id) {
            Ok(b) => b,
            Err(e) => {
                link.report(Err(e.to_string()));
                std::process::exit(1);
            }
        };
        let inject = match &a.inject {
            Some(t) => Some(
                super::Injection::parse(t, s.agent_count() as u32)
                    .ok_or_else(|| RunError::Process(format!("--inject: cannot parse {t:?}")))?,
            ),
            None => None,
        };
        let timing = Timing {
            period: Duration::from_secs_f64(s.period),
            deadline: a.deadline,
            spin_margin: a.spin_margin,
            inject,
            steering: None,
        };
        let live = std::sync::Arc::new(super::LiveStats::default());
        let status_stop = std::sync::Arc::new(AtomicBool::new(false));
        {
            // Off the real-time thread: the counters, once per second.
            let (live, stop) = (live.clone(), status_stop.clone());
            armada_runtime::rt::spawn_off_real_time("armada-status", move || {
                while !stop.load(Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_secs(1));
                    tell(format_args!("{}", live.status_line()));
                }
            })?;
        }
        let ledger_path = super::core_ledger_path(&a.dir);
        let ledger =
            CoreLedger::open(&ledger_path, a.ledger_slots).map_err(io_err(&ledger_path))?;
        let mut ready = |r: Result<(), String>| link.report(r);
        let outcome = run_group(
            &system,
            &topo,
            me,
            &bus,
            timing,
            Some((&ledger, a.seat.clone())),
            a.ticks,
            &link.stop_at,
            &tx,
            &mut ready,
            &live,
            None,
            None,
        );
        status_stop.store(true, Ordering::Relaxed);
        let lost = RecordsLost::of(&tx);
        drop(tx);
        // The records up to here reach their file however this ends; the
        // ports are gone with `run_group`, the node goes now.
        let written = writer
            .join()
            .map_err(|_| RunError::Process("writer panicked".into()));
        drop(bus);
        // Every way out below ends the process: the link thread blocks on stdin.
        if link.orphaned() {
            complain(format_args!(
                "armada task {}: the supervisor is gone (its end of the control pipe closed); stopped, records kept",
                a.executor
            ));
            std::process::exit(ORPHANED_EXIT);
        }
        let outcome = match outcome {
            Ok(o) => GroupOutcome {
                records_lost: lost,
                ..o
            },
            // Reported at start-up (or called off by the supervisor).
            Err(GroupError::Setup(_) | GroupError::Aborted) => std::process::exit(1),
            Err(e) => {
                // Keep the records up to the failure and tell the supervisor why.
                let path = gdir.join(format!("{}.error", a.executor));
                let _ = fs::write(&path, e.to_string());
                complain(format_args!("armada task {}: {e}", a.executor));
                std::process::exit(1);
            }
        };
        written??;
        let bytes = outcome
            .encode()
            .map_err(|e| RunError::Process(e.to_string()))?;
        let path = gdir.join(format!("{}.outcome", a.executor));
        fs::write(&path, bytes).map_err(io_err(&path))?;
        tell(format_args!("DONE"));
        std::process::exit(0);
    }
}

/// How often a task process's writer flushes its records file at least.
const RECORD_FLUSH: Duration = Duration::from_millis(50);
