//! `armada run`: the scenario in real time on the monotonic clock, its
//! executors as threads of this process (or as processes, [`processes`]),
//! every task exchanging its tick-stamped messages over iceoryx2.

pub(crate) mod group;
pub mod link;
pub mod placement;
pub mod processes;
pub mod report;

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, AtomicUsize, Ordering};
use std::time::Duration;

use armada_runtime::baseline::HostBaseline;
use armada_runtime::bus::ipc::{FramePublisher, IpcBus, IpcQos, cleanup_dead_nodes_until};
use armada_runtime::clock::monotonic_now_abs;
use armada_runtime::ledger::CoreLedger;
use armada_runtime::rt::{RtMode, RtRequest, apply_to_current_thread, lock_memory};
use armada_runtime::telemetry::telemetry;

pub use group::{GroupOutcome, Injection, InjectionKind, RecordsLost, Timing, run_group};
pub use placement::{ExecutorSpec, Placement, PlacementError, TaskRef};

use crate::output::{self, OutputError, WriterStall};
use crate::record::{Record, Recorder};
use crate::scenario::{Scenario, ScenarioError};
use crate::summary::Summary;
use crate::system::{DofVisitor, System, with_dof};
use crate::topology::{ExecutorId, Topology};

/// FIFO priority of the most upstream executor of a core (the host
/// baseline runs one above).
pub const EXECUTOR_PRIORITY: u8 = placement::TOP_PRIORITY;
/// FIFO priority of the host-baseline thread.
pub const BASELINE_PRIORITY: u8 = 81;

/// Settings of a real-time run.
#[derive(Debug, Clone)]
pub struct RunConfig {
    pub scenario: Scenario,
    /// Frames to run; `None` runs until SIGINT/SIGTERM.
    pub ticks: Option<u64>,
    pub out: PathBuf,
    pub rt: RtMode,
    pub placement: Placement,
    /// Commands must reach their plant this long after the frame start.
    pub deadline: Duration,
    pub spin_margin: Duration,
    /// Print a status line once per second (non-real-time side).
    pub status: bool,
    /// The scenario's TOML text (written into the run directory for task processes).
    pub scenario_toml: String,
    /// The `armada` binary that runs task processes (default: this executable).
    pub task_exe: Option<PathBuf>,
    /// Test hook: a deliberate overrun (`--inject-overrun`).
    pub inject: Option<Injection>,
    /// Test hook (threads): the writer thread stops for this long at the
    /// first record of this tick, as a writer starved of the CPU does
    /// (`--inject-writer-stall`); the tasks' queue then fills.
    pub writer_stall: Option<(u64, Duration)>,
    /// Test hook (threads): a service of another payload type holds this
    /// executor's control-frame name from before the executors start
    /// (`--inject-port-conflict`), so its port cannot be opened.
    pub port_conflict: Option<usize>,
}

impl RunConfig {
    /// Defaults for `scenario`: 70 % of the period as deadline, 150 µs spin.
    pub fn new(scenario: Scenario, scenario_toml: String, out: PathBuf) -> Self {
        let period = Duration::from_secs_f64(scenario.period);
        Self {
            placement: Placement::default_for(&scenario),
            ticks: Some(scenario.ticks()),
            scenario,
            out,
            rt: RtMode::Auto,
            deadline: period.mul_f64(0.7),
            spin_margin: Duration::from_micros(150),
            status: false,
            scenario_toml,
            task_exe: None,
            inject: None,
            writer_stall: None,
            port_conflict: None,
        }
    }

    pub fn period(&self) -> Duration {
        Duration::from_secs_f64(self.scenario.period)
    }
}

/// Why a real-time run failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Placement(#[from] PlacementError),
    #[error(transparent)]
    Output(#[from] OutputError),
    #[error("real-time setup: {0}")]
    Rt(String),
    #[error("executor {executor}: {reason}")]
    Executor { executor: String, reason: String },
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("task process: {0}")]
    Process(String),
    #[error(transparent)]
    Topology(#[from] crate::topology::TopologyError),
    #[error("stopped by a signal during start-up")]
    Stopped,
    /// A child process of the run ended on its own before the run did.
    #[error("{kind} {name:?} died ({how}) at about tick {tick}")]
    Died {
        /// `task process` or `hil process`.
        kind: &'static str,
        name: String,
        /// `signal 9`, `exit code 101`.
        how: String,
        /// The run's tick when the supervisor noticed.
        tick: u64,
    },
}

impl RunError {
    /// The error for child `name` that ended with `status` while the run
    /// was at `tick`.
    pub(crate) fn died(
        kind: &'static str,
        name: &str,
        status: std::process::ExitStatus,
        tick: u64,
    ) -> Self {
        use std::os::unix::process::ExitStatusExt as _;
        let how = match (status.signal(), status.code()) {
            (Some(sig), _) => format!("signal {sig}"),
            (None, Some(code)) => format!("exit code {code}"),
            (None, None) => status.to_string(),
        };
        Self::Died {
            kind,
            name: name.to_owned(),
            how,
            tick,
        }
    }
}

/// The run's core ledger (see [`armada_runtime::ledger`]): a small shared
/// file in the run directory while the run lasts.
pub(crate) fn core_ledger_path(out: &std::path::Path) -> PathBuf {
    out.join(".core-ledger")
}

/// A unique run id: `<pid>-<ns>`.
pub fn new_run_id() -> String {
    format!(
        "{}-{}",
        std::process::id(),
        monotonic_now_abs() % 1_000_000_000
    )
}

/// Counters the executors update as they run (atomics: no lock, no
/// allocation) and the non-real-time side prints once per second.
#[derive(Debug, Default)]
pub struct LiveStats {
    /// The tick the executor is on: stored as each of its frames begins, so
    /// every frame of an earlier tick is published by then.
    pub tick: AtomicU64,
    /// Task-ticks that missed, as each executor classified them (the final
    /// summary also attributes misses across executors and to host stalls).
    pub missed: AtomicU64,
    pub preempted: AtomicU64,
    pub overruns: AtomicU64,
    /// Worst frame latency so far, ns.
    pub worst_frame_ns: AtomicU64,
    /// Worst wake-up latency of a frame so far, ns.
    pub worst_wakeup_ns: AtomicU64,
}

impl LiveStats {
    /// Adds one executor's classified miss.
    pub fn count_miss(&self, class: armada_runtime::deadline::MissClass) {
        self.missed.fetch_add(1, Ordering::Relaxed);
        match class {
            armada_runtime::deadline::MissClass::Preempted => &self.preempted,
            armada_runtime::deadline::MissClass::Overrun => &self.overruns,
        }
        .fetch_add(1, Ordering::Relaxed);
    }

    /// `STATUS <missed> <preempted> <overruns> <worst ns>`: what a task
    /// process tells its supervisor.
    pub fn status_line(&self) -> String {
        format!(
            "STATUS {} {} {} {}",
            self.missed.load(Ordering::Relaxed),
            self.preempted.load(Ordering::Relaxed),
            self.overruns.load(Ordering::Relaxed),
            self.worst_frame_ns.load(Ordering::Relaxed)
        )
    }

    /// Takes one task process's `STATUS` line (its counters replace the old ones).
    pub fn parse_status(line: &str) -> Option<[u64; 4]> {
        let mut it = line.strip_prefix("STATUS ")?.split_whitespace();
        let mut v = [0u64; 4];
        for x in v.iter_mut() {
            *x = it.next()?.parse().ok()?;
        }
        Some(v)
    }

    /// The human status text after the tick.
    pub fn describe(missed: u64, preempted: u64, overruns: u64, worst_ns: u64) -> String {
        format!(
            "task misses {missed} (preempted {preempted}, overrun {overruns} before attribution), worst frame {:.1} µs",
            worst_ns as f64 / 1e3
        )
    }
}

/// Records the real-time side may queue for the writer: 256 ticks of the
/// worst case (every task's row and a miss of every monitored task), so a
/// writer that falls behind for a while loses nothing.
pub fn record_queue_capacity(agents: usize) -> usize {
    ((5 * agents + 4) * 256).max(1 << 16)
}

/// The frame a run that started at `t0_abs` is in now.
pub fn current_tick(t0_abs: u64, period: Duration) -> u64 {
    monotonic_now_abs().saturating_sub(t0_abs) / period.as_nanos().max(1) as u64
}

/// Runs `cfg` with every executor a thread of this process; `stop` ends the
/// run at the next common tick. Writes the run directory and returns the summary.
pub fn run_threads(cfg: &RunConfig, stop: &AtomicBool) -> Result<Summary, RunError> {
    with_dof(&cfg.scenario, Threads { cfg, stop })
}

struct Threads<'a> {
    cfg: &'a RunConfig,
    stop: &'a AtomicBool,
}

/// The test hook of [`RunConfig::port_conflict`]: a publisher of `u64`
/// slices on executor `e`'s control-frame service, which the executor
/// opens for `Slot`s; iceoryx2 then refuses it the service.
fn port_conflict(run_id: &str, e: ExecutorId) -> Result<(IpcBus, FramePublisher<u64>), RunError> {
    let f = crate::topology::FrameId {
        executor: e,
        port: crate::topology::Port::Control,
    };
    let bus = IpcBus::new(run_id).map_err(|e| RunError::Process(e.to_string()))?;
    let p = bus
        .frame_publisher::<u64>(&f.service(), &IpcQos::default(), 1)
        .map_err(|e| RunError::Process(e.to_string()))?;
    Ok((bus, p))
}

impl DofVisitor for Threads<'_> {
    type Output = Result<Summary, RunError>;

    fn visit<const N: usize>(self, s: &Scenario) -> Result<Summary, RunError> {
        let cfg = self.cfg;
        cfg.placement.validate(s)?;
        let topo = Topology::new(s, &cfg.placement)?;
        let topo = &topo;
        let system = System::<N>::new(s)?;
        let _ = cleanup_dead_nodes_until(self.stop);
        let mut rt_notes = Vec::new();
        let locked = lock_memory(cfg.rt).map_err(|e| RunError::Rt(e.to_string()))?;
        rt_notes.push(format!("memory locked: {locked}"));
        output::create_dir(&cfg.out)?;
        output::write_scenario(&cfg.out, &cfg.scenario_toml)?;
        let run_id = new_run_id();
        // Held until the run has ended (its ports are not `Send`: created here).
        let _conflict = match cfg.port_conflict {
            Some(e) => Some(port_conflict(&run_id, ExecutorId(e))?),
            None => None,
        };
        let ticks = cfg.ticks.unwrap_or(u64::MAX);
        let (tx, rx) = telemetry::<Record>(record_queue_capacity(s.agent_count()));
        let csv = output::trajectory_writer(&cfg.out)?;
        let recorder =
            Recorder::new(s, Some(csv))?.with_dataflow(output::dataflow_writer(&cfg.out)?)?;
        let writer = spawn_recorder(rx, recorder, cfg.writer_stall)?;
        let n = cfg.placement.executors.len();
        let ledger_path = core_ledger_path(&cfg.out);
        let ledger = CoreLedger::create(&ledger_path, n).map_err(OutputError::at(&ledger_path))?;
        let ledger = &ledger;
        let seats = cfg.placement.ledger_seats();
        let gate = StartGate::new(n);
        let gate = &gate;
        let stop_at = Arc::new(AtomicU64::new(u64::MAX));
        let live = LiveStats::default();
        let live = &live;
        let timing = Timing {
            period: cfg.period(),
            deadline: cfg.deadline,
            spin_margin: cfg.spin_margin,
            inject: cfg.inject,
            steering: None,
        };
        let outcomes = std::thread::scope(|scope| {
            let mut handles = Vec::new();
            for (i, (spec, seat)) in cfg.placement.executors.iter().zip(seats).enumerate() {
                let (system, stop_at, tx, run_id) = (&system, stop_at.clone(), tx.clone(), &run_id);
                let rt = cfg.rt;
                let h = std::thread::Builder::new()
                    .name(format!("armada-{}", spec.name))
                    .spawn_scoped(scope, move || {
                        let failed = |reason: String| RunError::Executor {
                            executor: spec.name.clone(),
                            reason,
                        };
                        let bus = match IpcBus::new(run_id) {
                            Ok(b) => b,
                            Err(e) => {
                                gate.arrive(Err(e.to_string()));
                                return Err(failed(e.to_string()));
                            }
                        };
                        // Real-time scheduling starts once the set-up is
                        // done: ports, tasks and monitors are built at normal
                        // priority, so that executors sharing a core at
                        // higher priorities cannot starve one that is
                        // creating a service the others wait to open.
                        let mut rt_result: Option<Result<String, String>> = None;
                        let mut ready = |r: Result<(), String>| {
                            let r = r.and_then(|()| {
                                let granted = apply_to_current_thread(
                                    rt,
                                    &RtRequest {
                                        priority: spec.priority,
                                        cpu: spec.cpu,
                                    },
                                )
                                .map(|g| g.to_string())
                                .map_err(|e| format!("real-time setup: {e}"));
                                rt_result = Some(granted.clone());
                                granted.map(|_| ())
                            });
                            gate.arrive(r)
                        };
                        let outcome = run_group(
                            system,
                            topo,
                            ExecutorId(i),
                            &bus,
                            timing,
                            Some((ledger, seat)),
                            ticks,
                            &stop_at,
                            &tx,
                            &mut ready,
                            live,
                            None,
                            None,
                        );
                        match (rt_result, outcome) {
                            (Some(Err(e)), _) => Err(failed(e)),
                            (Some(Ok(granted)), Ok(o)) => Ok((o, granted)),
                            (_, Err(e)) => Err(failed(e.to_string())),
                            (None, Ok(_)) => Err(failed("ran without its real-time set-up".into())),
                        }
                    });
                handles.push(h);
            }
            let start = gate.open(self.stop);
            let baseline = start.map(|t0| {
                let b = spawn_baseline(cfg, t0);
                supervise(cfg, t0, ticks, self.stop, &stop_at, None, live);
                b
            });
            let outcomes: Vec<_> = handles
                .into_iter()
                .map(|h| match h {
                    Ok(h) => h.join().unwrap_or_else(|_| {
                        Err(RunError::Process("executor thread panicked".into()))
                    }),
                    Err(e) => Err(RunError::Io(e)),
                })
                .collect();
            (outcomes, baseline)
        });
        let (outcomes, baseline) = outcomes;
        let _ = std::fs::remove_file(&ledger_path);
        let lost = RecordsLost::of(&tx);
        drop(tx);
        let baseline = match baseline {
            Ok(b) => b,
            Err(why) => {
                let _ = writer.join();
                // The first executor's own failure, not the others' aborts.
                let own = outcomes
                    .into_iter()
                    .filter_map(Result::err)
                    .find(|e| !matches!(e, RunError::Executor { reason, .. } if reason == ABORTED));
                return Err(own.unwrap_or(why));
            }
        };
        let baseline = baseline?.stop().map_err(|e| RunError::Rt(e.to_string()))?;
        rt_notes.push(format!("host baseline: {}", baseline.granted));
        let mut groups = Vec::new();
        // An executor that failed (a plant's error) ends the run; the others
        // then stopped. The records up to then are kept and summary.json
        // says why it failed.
        let mut failure = None;
        for o in outcomes {
            match o {
                Ok((g, granted)) => {
                    rt_notes.push(format!("{}: {granted}", g.name));
                    groups.push(g);
                }
                Err(e) => {
                    failure.get_or_insert(e);
                }
            }
        }
        let recorder = writer
            .join()
            .map_err(|_| RunError::Process("writer thread panicked".into()))??;
        let why = failure.as_ref().map(ToString::to_string);
        let summary = finish(
            cfg,
            topo,
            recorder,
            &groups,
            &baseline,
            gate.t0(),
            &rt_notes,
            why,
            lost,
        )?;
        match failure {
            Some(e) => Err(e),
            None => Ok(summary),
        }
    }
}

/// What an executor that was called off at start-up reports.
const ABORTED: &str = "another executor failed to start";

/// Transactional start of a threads run: every executor reports its
/// set-up; the run starts only if all succeeded and no stop was asked for.
#[derive(Debug)]
struct StartGate {
    executors: usize,
    arrived: AtomicUsize,
    failure: std::sync::Mutex<Option<String>>,
    /// 0 waiting, 1 go, 2 called off.
    state: AtomicU8,
    t0: AtomicU64,
}

impl StartGate {
    fn new(executors: usize) -> Self {
        Self {
            executors,
            arrived: AtomicUsize::new(0),
            failure: std::sync::Mutex::new(None),
            state: AtomicU8::new(0),
            t0: AtomicU64::new(0),
        }
    }

    /// An executor's set-up result; waits for the verdict: the start time,
    /// or `None` when the run is called off.
    fn arrive(&self, r: Result<(), String>) -> Option<u64> {
        if let Err(e) = r
            && let Ok(mut f) = self.failure.lock()
        {
            f.get_or_insert(e);
        }
        self.arrived.fetch_add(1, Ordering::SeqCst);
        loop {
            match self.state.load(Ordering::SeqCst) {
                0 => std::thread::sleep(Duration::from_millis(1)),
                1 => return Some(self.t0.load(Ordering::SeqCst)),
                _ => return None,
            }
        }
    }

    /// Waits until every executor arrived (or a failure, or `stop`), then
    /// gives the verdict. `Ok(t0)`: the run starts at t0.
    fn open(&self, stop: &AtomicBool) -> Result<u64, RunError> {
        let call_off = |e: RunError| {
            self.state.store(2, Ordering::SeqCst);
            Err(e)
        };
        let limit = std::time::Instant::now() + Duration::from_secs(60);
        loop {
            if let Some(f) = self.failure.lock().ok().and_then(|f| f.clone()) {
                return call_off(RunError::Executor {
                    executor: "?".into(),
                    reason: f,
                });
            }
            if stop.load(Ordering::Relaxed) {
                return call_off(RunError::Stopped);
            }
            if self.arrived.load(Ordering::SeqCst) == self.executors {
                break;
            }
            if std::time::Instant::now() >= limit {
                return call_off(RunError::Process(
                    "executors did not finish their set-up within 60 s".into(),
                ));
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        let t0 = monotonic_now_abs() + 100_000_000;
        self.t0.store(t0, Ordering::SeqCst);
        self.state.store(1, Ordering::SeqCst);
        Ok(t0)
    }

    fn t0(&self) -> u64 {
        self.t0.load(Ordering::SeqCst)
    }
}

/// The host baseline, waking half a period off the frames of a run that
/// starts at `t0_abs`.
pub(crate) fn spawn_baseline(cfg: &RunConfig, t0_abs: u64) -> Result<HostBaseline, RunError> {
    baseline_beside(cfg.period(), t0_abs, 0, cfg.rt, 0).map_err(|e| RunError::Rt(e.to_string()))
}

/// The host baseline of frames of `period` from `t0_abs` on: a bare sleep
/// loop at [`BASELINE_PRIORITY`] on `cpu`, waking half a period off the
/// frames from tick `first_tick` on.
pub(crate) fn baseline_beside(
    period: Duration,
    t0_abs: u64,
    first_tick: u64,
    rt: RtMode,
    cpu: usize,
) -> Result<HostBaseline, armada_runtime::baseline::BaselineError> {
    let period_ns = period.as_nanos() as u64;
    HostBaseline::spawn(
        period,
        Some(t0_abs + first_tick * period_ns + period_ns / 2),
        rt,
        RtRequest {
            priority: BASELINE_PRIORITY,
            cpu: Some(cpu),
        },
    )
}

/// Ticks from a stop request to the tick every executor stops at.
pub(crate) const STOP_LEAD: u64 = 5;

/// Asks every executor to stop at `now_tick + STOP_LEAD`; a stop tick
/// already set (an executor that failed) stays if it is earlier. Returns
/// the stop tick in force. Executors stop at the first tick `k ≥` it, so
/// one that is already past it stops at its next tick.
pub(crate) fn request_stop(stop_at: &AtomicU64, now_tick: u64) -> u64 {
    let at = now_tick.saturating_add(STOP_LEAD);
    stop_at.fetch_min(at, Ordering::SeqCst).min(at)
}

/// Whether an executor stops before running tick `k`.
pub(crate) fn stop_due(stop_at: &AtomicU64, k: u64) -> bool {
    k >= stop_at.load(Ordering::Relaxed)
}

/// Status lines for stdout, written by a thread of their own: a stdout
/// that blocks (a full pipe nobody reads) holds up that thread, never the
/// supervisor. A line that comes while the previous one is still being
/// written is dropped.
pub(crate) struct StatusOut {
    tx: Option<std::sync::mpsc::SyncSender<String>>,
}

impl StatusOut {
    /// A writer thread when `on`; otherwise lines are dropped.
    pub(crate) fn new(on: bool) -> Self {
        let tx = on.then(|| {
            let (tx, rx) = std::sync::mpsc::sync_channel::<String>(1);
            std::thread::Builder::new()
                .name("armada-status".into())
                .spawn(move || {
                    for line in rx {
                        if !link::tell(format_args!("{line}")) {
                            break;
                        }
                    }
                })
                .ok()
                .map(|_| tx)
        });
        Self { tx: tx.flatten() }
    }

    /// Queues `line` unless the writer is busy.
    pub(crate) fn line(&self, line: String) {
        if let Some(tx) = &self.tx {
            let _ = tx.try_send(line);
        }
    }
}

/// Waits for the run to end; on `stop` sets `stop_at` to a tick all
/// executors can still reach ([`request_stop`]). Prints a status line once
/// per second if asked ([`StatusOut`]: printing never delays the stop).
pub(crate) fn supervise(
    cfg: &RunConfig,
    t0_abs: u64,
    ticks: u64,
    stop: &AtomicBool,
    stop_at: &AtomicU64,
    mut on_stop: Option<&mut dyn FnMut(u64)>,
    live: &LiveStats,
) {
    let period = cfg.period();
    let status = StatusOut::new(cfg.status);
    let mut last_status = monotonic_now_abs();
    loop {
        std::thread::sleep(Duration::from_millis(20));
        let now_tick = current_tick(t0_abs, period);
        // Done, or an executor failed and told the others to stop.
        if now_tick >= ticks.saturating_add(2) || now_tick > stop_at.load(Ordering::SeqCst) {
            return;
        }
        if stop.load(Ordering::SeqCst) {
            let at = request_stop(stop_at, now_tick);
            if let Some(f) = on_stop.as_mut() {
                f(at);
            }
            return;
        }
        if cfg.status && monotonic_now_abs() - last_status >= 1_000_000_000 {
            last_status = monotonic_now_abs();
            status.line(format!(
                "[armada] tick {now_tick} ({:.1} s): {}",
                now_tick as f64 * cfg.scenario.period,
                LiveStats::describe(
                    live.missed.load(Ordering::Relaxed),
                    live.preempted.load(Ordering::Relaxed),
                    live.overruns.load(Ordering::Relaxed),
                    live.worst_frame_ns.load(Ordering::Relaxed),
                )
            ));
        }
    }
}

fn spawn_recorder(
    rx: armada_runtime::telemetry::TelemetryReceiver<Record>,
    mut recorder: Recorder,
    stall: Option<(u64, Duration)>,
) -> std::io::Result<std::thread::JoinHandle<std::io::Result<Recorder>>> {
    let mut stall = WriterStall::new(stall);
    std::thread::Builder::new()
        .name("armada-writer".into())
        .spawn(move || {
            while let Some(r) = rx.recv() {
                stall.before(r.tick());
                recorder.push(r)?;
            }
            Ok(recorder)
        })
}

/// Summary with the deadline section, `summary.json` and `deadline/` files.
/// `failed`: why the run failed, for `summary.json`; `lost`: records the
/// tasks could not queue for the writer.
#[allow(clippy::too_many_arguments)]
pub(crate) fn finish(
    cfg: &RunConfig,
    topo: &Topology,
    recorder: Recorder,
    groups: &[GroupOutcome],
    baseline: &armada_runtime::baseline::BaselineReport,
    t0_abs: u64,
    rt: &[String],
    failed: Option<String>,
    lost: RecordsLost,
) -> Result<Summary, RunError> {
    let (s, dir) = (&cfg.scenario, cfg.out.as_path());
    let mut recorder = recorder;
    // Every executor has stopped: a record dropped in the ticks all of
    // them ran leaves its cells empty instead of holding back its row. (A
    // failed run's last rows stay as its tasks left them.)
    if lost.count > 0
        && failed.is_none()
        && let Some(ran) = groups.iter().map(|g| g.summary.ticks).min()
    {
        recorder.close(ran)?;
    }
    let misses = recorder.misses().to_vec();
    let mut summary = recorder.finish(s)?;
    let host = report::HostEvidence {
        baseline: Some(baseline),
        t0_abs,
        period_ns: cfg.period().as_nanos() as u64,
        deadline_ns: cfg.deadline.as_nanos() as u64,
    };
    summary.deadline = Some(report::deadline_json(topo, groups, &misses, &host, rt));
    summary.failed = failed;
    summary.records_dropped = Some(lost.count);
    summary.first_dropped_tick = lost.first_tick;
    report::write_deadline_files(
        dir,
        groups,
        &baseline.wakeup,
        (s.period * 1e6).round() as u64,
    )?;
    output::write_summary(dir, &summary)?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use std::ops::ControlFlow;

    use armada_runtime::clock::SimClock;
    use armada_runtime::{Executor, RunLimit};

    use super::*;

    #[test]
    fn a_stop_request_sets_the_tick_ahead() {
        let stop_at = AtomicU64::new(u64::MAX);
        assert_eq!(request_stop(&stop_at, 100), 100 + STOP_LEAD);
        assert_eq!(stop_at.load(Ordering::SeqCst), 100 + STOP_LEAD);
    }

    #[test]
    fn a_stop_request_keeps_an_earlier_failure_stop() {
        // An executor failed in tick 40 (stop at 41) after the supervisor read tick 40.
        let stop_at = AtomicU64::new(41);
        assert_eq!(request_stop(&stop_at, 40), 41);
        assert_eq!(stop_at.load(Ordering::SeqCst), 41);
    }

    /// Ticks an executor on a simulated clock runs before it stops; the
    /// supervisor's request lands while it runs tick `lands_in`, computed
    /// from the tick `read` it read before it lost the CPU.
    fn ticks_run(first: u64, read: u64, lands_in: u64, stop_at: &AtomicU64) -> (u64, u64) {
        let mut ex = Executor::new(SimClock::new(0), 0, Duration::from_millis(1))
            .with_cpu_evidence(false)
            .with_first_tick(first);
        let mut last = first;
        let s = ex.run(RunLimit::Ticks(10_000), |ctx| {
            let k = ctx.tick();
            last = k;
            if stop_due(stop_at, k) {
                return ControlFlow::Break(());
            }
            if k == lands_in {
                request_stop(stop_at, read);
            }
            ControlFlow::Continue(())
        });
        (s.ticks, last)
    }

    #[test]
    fn a_stop_tick_already_passed_stops_the_executor_at_its_next_tick() {
        // The supervisor read tick 10, then stalled while this executor
        // reached tick 30: the stop tick (15) is behind it.
        let stop_at = AtomicU64::new(u64::MAX);
        let (ran, last) = ticks_run(0, 10, 30, &stop_at);
        assert_eq!(stop_at.load(Ordering::SeqCst), 10 + STOP_LEAD);
        assert_eq!(last, 31);
        assert_eq!(ran, 32);
        // An executor that lags (catching up from tick 3) stops at the stop tick itself.
        let (_, last) = ticks_run(3, 10, u64::MAX, &stop_at);
        assert_eq!(last, 10 + STOP_LEAD);
    }
}
