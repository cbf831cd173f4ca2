//! `armada run --deployment FILE --host NAME`: one host's part of a
//! deployment.
//!
//! The host runs one executor, a thread of this process, holding its
//! plants, then its leader and agents ([`super::Deployment::placement`]),
//! and its gateway thread ([`super::gateway`]). Its iceoryx2 nodes live in
//! an iceoryx2 domain of their own (prefix `iox2_<deployment>_<host>_`,
//! root `/tmp/iceoryx2/armada-<deployment>-<host>/`), so that hosts
//! rehearsed on one machine share no shared memory.
//!
//! **Ticks.** Every host runs its own 1 kHz clock (CLOCK_MONOTONIC); no
//! synchronised clocks are assumed. The leader's host gives the start:
//! each other host, once its executor and gateway are set up, says `ready`
//! on `armada/<deployment>/ctl/ready/<host>` every 50 ms; when all are
//! ready the leader's host puts `start <remaining ns>` on
//! `armada/<deployment>/ctl/start` three times, 20 ms apart, where
//! `<remaining ns>` is how long from the moment of sending until its tick
//! 0 (`start_delay_ms` after everyone was ready). A host that receives a
//! copy estimates its tick 0 as that long after receiving it; each
//! estimate is late by that copy's latency, so it collects the copies
//! (for up to 60 ms) and takes the earliest estimate. Tick k of every host
//! then begins at the same moment up to the one-way latency of the
//! fastest copy (tens to hundreds of µs) plus the clocks' drift since
//! (ppm: 1 ms takes 1000 s at 1 ppm), which the previous-tick exchange of
//! cross-host edges absorbs: an input of tick k−1 is needed at tick k.
//!
//! The host writes its records (`records.bin`, the engine's records as a
//! task process of `run --processes` writes them), `scenario.toml`,
//! `deployment.toml` and `summary.json` (its executor's deadline counts,
//! frame latency, rejected inputs, what the gateway carried, the start).
//! `armada deploy` merges the hosts' directories into one report.

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use armada_runtime::Steering;
use armada_runtime::baseline::HostBaseline;
use armada_runtime::bus::ipc::{IpcBus, cleanup_dead_nodes_until, remove_domain, set_domain};
use armada_runtime::clock::monotonic_now_abs;
use armada_runtime::rt::{RtMode, RtRequest, apply_to_current_thread, lock_memory};
use armada_runtime::telemetry::telemetry;
use serde_json::{Value, json};
use zenoh::Wait;

use super::clock::{self, TickClock};
use super::gateway::{FrameStats, Gateway, Plan, tight_timer_slack};
use super::{Deployment, zconf};
use crate::engine::{Injection, InjectionKind};
use crate::realtime::{GroupOutcome, LiveStats, TaskRef, Timing, run_group};
use crate::record::{Record, TaskName};
use crate::scenario::Scenario;
use crate::system::{DofVisitor, System, with_dof};
use crate::topology::{ExecutorId, Topology};
use armada_runtime::Miss;

/// Settings of one host's run.
#[derive(Debug, Clone)]
pub struct HostConfig {
    pub deployment: Deployment,
    /// The deployment file, copied into the run directory.
    pub deployment_toml: String,
    pub host: String,
    pub out: PathBuf,
    /// Frames to run; `None`: the scenario's duration.
    pub ticks: Option<u64>,
    pub rt: RtMode,
    pub status: bool,
    /// The run directory of this host's run before, which died: start
    /// again from it ([`super::restart`]), joining the others' ticks.
    pub resume: Option<PathBuf>,
}

/// Why a host's run failed.
#[derive(Debug, thiserror::Error)]
pub enum HostError {
    #[error(transparent)]
    Deploy(#[from] super::DeployError),
    #[error("host {host}: {reason}")]
    Host { host: String, reason: String },
}

/// The records file of a host's run directory.
pub const RECORDS_FILE: &str = "records.bin";

/// How long a host waits for the others and the start.
pub const START_TIMEOUT: Duration = Duration::from_secs(60);

/// The iceoryx2 domain (prefix, root) of `host` of `deployment`.
pub fn ipc_domain(deployment: &str, host: &str) -> (String, String) {
    (
        format!("iox2_{deployment}_{host}_"),
        format!("/tmp/iceoryx2/armada-{deployment}-{host}/"),
    )
}

/// Runs host `cfg.host` of its deployment; `stop` ends it early.
/// Returns the host's `summary.json`.
pub fn run_host(cfg: &HostConfig, stop: &AtomicBool) -> Result<Value, HostError> {
    let d = &cfg.deployment;
    d.host(&cfg.host)?;
    let (s, _) = d.effective_scenario()?;
    with_dof(&s, HostRun { cfg, stop })
}

struct HostRun<'a> {
    cfg: &'a HostConfig,
    stop: &'a AtomicBool,
}

impl DofVisitor for HostRun<'_> {
    type Output = Result<Value, HostError>;

    fn visit<const N: usize>(self, s: &Scenario) -> Result<Value, HostError> {
        run::<N>(self.cfg, s, self.stop)
    }
}

fn run<const N: usize>(
    cfg: &HostConfig,
    s: &Scenario,
    stop: &AtomicBool,
) -> Result<Value, HostError> {
    let d = &cfg.deployment;
    let host = d.host(&cfg.host)?.clone();
    let fail = |reason: String| HostError::Host {
        host: host.name.clone(),
        reason,
    };
    let (prefix, root) = ipc_domain(&d.name, &host.name);
    set_domain(&prefix, &root).map_err(|e| fail(e.to_string()))?;
    let _ = cleanup_dead_nodes_until(stop);
    fs::create_dir_all(&cfg.out).map_err(|e| fail(format!("{}: {e}", cfg.out.display())))?;
    let (_, scenario_text) = d.effective_scenario()?;
    let write = |name: &str, text: &str| {
        let p = cfg.out.join(name);
        fs::write(&p, text).map_err(|e| fail(format!("{}: {e}", p.display())))
    };
    write("scenario.toml", &scenario_text)?;
    write("deployment.toml", &cfg.deployment_toml)?;
    let placement = d.placement();
    placement.validate(s).map_err(|e| fail(e.to_string()))?;
    let topo = Topology::new(s, &placement)
        .map_err(|e| fail(e.to_string()))?
        .bridged_by_gateways();
    let me = ExecutorId(d.host_index(&host.name)?);
    let system = System::<N>::new(s).map_err(|e| fail(e.to_string()))?;
    let run_id = format!("{}-{}", d.name, host.name);
    let ticks = cfg.ticks.unwrap_or_else(|| s.ticks());
    let period = Duration::from_secs_f64(s.period);
    let resumed = match &cfg.resume {
        Some(dir) => Some(super::restart::from_dir(dir, &host).map_err(fail)?),
        None => None,
    };
    let restart = std::sync::OnceLock::new();

    // Zenoh: peer mode, no scouting, no gossip, the file's endpoints only.
    let zc = zconf::build(&zconf::Endpoints {
        listen: host.listen.clone(),
        connect: host.connect.clone(),
    })
    .map_err(|e| fail(e.to_string()))?;
    let session = zenoh::open(zc)
        .wait()
        .map_err(|e| fail(format!("zenoh session: {e}")))?;
    let mut plan = Plan::for_executor(&topo, me, &d.name, &run_id);
    plan.faults = d.link_faults;
    let written = super::gateway::Written::default();
    plan.written = Some(written.clone());
    let gateway = Gateway::start(session.clone(), topo.clone(), plan.clone()).map_err(fail)?;
    let mut gateway = GatewayKeeper {
        crashes: d
            .gateway_crashes
            .iter()
            .filter(|c| c.host == host.name)
            .map(|c| c.tick)
            .collect(),
        restart: (host.gateway_restart.as_nanos() as u64).div_ceil(period.as_nanos() as u64),
        running: Some(gateway),
        restart_at: None,
        stats: Vec::new(),
        events: Vec::new(),
        session: session.clone(),
        topo: topo.clone(),
        plan,
    };

    let locked = lock_memory(cfg.rt).map_err(|e| fail(format!("real-time setup: {e}")))?;
    let rec_path = cfg.out.join(RECORDS_FILE);
    let file = File::create(&rec_path).map_err(|e| fail(format!("{}: {e}", rec_path.display())))?;
    // The agents' snapshots come on top of the other records.
    let capacity = crate::realtime::record_queue_capacity(s.agent_count())
        + crate::record::snapshot_parts(N) * s.agent_count() * 256;
    let (tx, rx) = telemetry::<Record>(capacity);
    let writer = std::thread::Builder::new()
        .name("armada-writer".into())
        .spawn(move || -> std::io::Result<Vec<(TaskName, Miss)>> {
            tight_timer_slack();
            let mut w = BufWriter::with_capacity(1 << 20, file);
            // For the host's deadline report, as `run`'s recorder keeps them.
            let mut misses = Vec::new();
            while let Some(r) = rx.recv_napping(WRITER_NAP) {
                match r {
                    // Output commit: the frame of that tick may leave the
                    // host once everything before it is written.
                    Record::Sent { tick } => {
                        w.flush()?;
                        written.through(tick);
                    }
                    r => {
                        if let Record::Miss { task, miss } = &r {
                            misses.push((*task, *miss));
                        }
                        w.write_all(&r.encode())?;
                    }
                }
            }
            w.flush()?;
            Ok(misses)
        })
        .map_err(|e| fail(format!("writer thread: {e}")))?;

    let stop_at = AtomicU64::new(u64::MAX);
    let live = LiveStats::default();
    // The fault plan's skew makes this host's ticks that much longer or
    // shorter; the steering keeps them on the leader's host's (clock.rs).
    let base_ns = period.as_nanos() as i128;
    let period_ns = (base_ns + base_ns * i128::from(host.clock_skew_ppm) / 1_000_000) as u64;
    let steering = Steering::new(clock::SLEW_NS);
    let mut tick_clock = if host.leader {
        TickClock::leads(
            &session,
            &d.name,
            &host.name,
            &steering,
            host.clock_skew_ppm,
        )
    } else {
        TickClock::follows(
            &session,
            &d.name,
            (&host.name, &d.leader_host().name),
            &steering,
            d.steer_clock,
            host.clock_skew_ppm,
        )
    }
    .map_err(fail)?;
    let spec = placement.executors[me.0].clone();
    // The fault plan's stall of this host: its executor's thread sleeps as
    // the first of its controllers begins its step.
    let stall = d.host_stalls.iter().find(|st| st.host == host.name);
    let inject = stall.and_then(|st| {
        let task = spec
            .tasks
            .iter()
            .copied()
            .find(|t| !matches!(t, TaskRef::Plant(_)))?;
        Some(Injection {
            task,
            tick: st.tick,
            every: None,
            busy: st.length,
            kind: InjectionKind::Stall,
        })
    });
    let frame_deadline = period.mul_f64(0.7);
    let timing = Timing {
        period: Duration::from_nanos(period_ns),
        deadline: frame_deadline,
        spin_margin: Duration::from_micros(150),
        inject,
        steering: Some(&steering),
    };
    let (setup_tx, setup_rx) = mpsc::channel::<Result<String, String>>();
    let (t0_tx, t0_rx) = mpsc::channel::<Option<u64>>();
    let done = AtomicBool::new(false);
    let mut start_note = json!(null);
    let (outcome, t0_abs, baseline) = std::thread::scope(|scope| {
        let (system, topo, tx, run_id, live, stop_at, done, restart) = (
            &system, &topo, &tx, &run_id, &live, &stop_at, &done, &restart,
        );
        let rt = cfg.rt;
        let exec = std::thread::Builder::new()
            .name(format!("armada-{}", spec.name))
            .spawn_scoped(scope, move || {
                let bus = match IpcBus::new(run_id) {
                    Ok(b) => b,
                    Err(e) => {
                        let _ = setup_tx.send(Err(e.to_string()));
                        done.store(true, Ordering::SeqCst);
                        return Err(e.to_string());
                    }
                };
                let mut ready = |r: Result<(), String>| -> Option<u64> {
                    let r = r.and_then(|()| {
                        apply_to_current_thread(
                            rt,
                            &RtRequest {
                                priority: spec.priority,
                                cpu: spec.cpu,
                            },
                        )
                        .map(|g| g.to_string())
                        .map_err(|e| format!("real-time setup: {e}"))
                    });
                    let ok = r.is_ok();
                    let _ = setup_tx.send(r);
                    if !ok {
                        return None;
                    }
                    t0_rx.recv().ok().flatten()
                };
                let sink = crate::engine::HostRecords(tx);
                let r = run_group(
                    system,
                    topo,
                    me,
                    &bus,
                    timing,
                    None,
                    ticks,
                    stop_at,
                    &sink,
                    &mut ready,
                    live,
                    None,
                    Some(restart),
                )
                .map_err(|e| e.to_string());
                done.store(true, Ordering::SeqCst);
                r
            });
        let exec = match exec {
            Ok(h) => h,
            Err(e) => return (Err(format!("executor thread: {e}")), 0, None),
        };
        let granted = match setup_rx.recv_timeout(START_TIMEOUT) {
            Ok(Ok(g)) => g,
            Ok(Err(e)) => {
                let _ = t0_tx.send(None);
                return (exec.join().unwrap_or(Err(e.clone())).and(Err(e)), 0, None);
            }
            Err(_) => {
                let _ = t0_tx.send(None);
                let _ = exec.join();
                return (
                    Err("executor did not finish its set-up within 60 s".into()),
                    0,
                    None,
                );
            }
        };
        let t0 = match &resumed {
            Some((from, note)) => {
                join_running(&session, d, &host.name, period_ns, stop).map(|(t0, mut joined)| {
                    // The first tick that starts after the plants have
                    // caught up with it (they take well under a ms).
                    let soon = monotonic_now_abs() + JOIN_LEAD.as_nanos() as u64;
                    let first = soon.saturating_sub(t0).div_ceil(period_ns);
                    let _ = restart.set(crate::engine::Restart {
                        first_tick: first,
                        ..from.clone()
                    });
                    joined["first_tick"] = json!(first);
                    joined["resumed"] = note.clone();
                    (t0, joined)
                })
            }
            None if host.leader => lead_start(&session, d, &host.name, stop),
            None => follow_start(&session, d, &host.name, stop),
        };
        let t0 = match t0 {
            Ok((t0, note)) => {
                start_note = note;
                start_note["rt"] = json!(granted);
                let _ = t0_tx.send(Some(t0));
                t0
            }
            Err(e) => {
                let _ = t0_tx.send(None);
                let _ = exec.join();
                return (Err(e), 0, None);
            }
        };
        tick_clock.started(t0, period_ns);
        // The host baseline beside the executor, as `run`'s: a bare sleep
        // loop half a period off the frames, on the executor's CPU (CPU 0
        // if it is not pinned), from the next tick on (a host that starts
        // again joins ticks long begun).
        let next = monotonic_now_abs()
            .checked_sub(t0)
            .map_or(0, |since| since / period_ns + 1);
        let baseline = crate::realtime::baseline_beside(
            Duration::from_nanos(period_ns),
            t0,
            next,
            cfg.rt,
            spec.cpu.unwrap_or(0),
        );
        let crash = if cfg.resume.is_none() {
            d.host_crashes
                .iter()
                .find(|c| c.host == host.name)
                .map(|c| c.tick)
        } else {
            None
        };
        supervise(
            cfg,
            s,
            (t0, crash),
            ticks,
            (stop, stop_at, done),
            live,
            &mut gateway,
            &mut tick_clock,
        );
        let r = exec
            .join()
            .unwrap_or_else(|_| Err("executor thread panicked".into()));
        let baseline = baseline
            .and_then(HostBaseline::stop)
            .map_err(|e| e.to_string());
        (r, t0, Some(baseline))
    });
    drop(tx);
    let (carried, gateway_events) = gateway.finish();
    let written = writer.join();
    drop(session);
    // Every node of this host's domain is gone (the executor's with its
    // thread, the gateway's with its): nothing of it stays in shared memory.
    let _ = cleanup_dead_nodes_until(&AtomicBool::new(false));
    remove_domain(&prefix, &root);
    let outcome: Result<GroupOutcome, String> = outcome;
    let mut summary = json!({
        "deployment": d.name,
        "host": host.name,
        "tasks": placement.executors[me.0].tasks.iter().map(|t| t.name()).collect::<Vec<_>>(),
        "t0_abs_ns": t0_abs,
        "start": start_note,
        "memory_locked": locked.to_string(),
        "iceoryx2_domain": { "prefix": prefix, "root": root },
        "host_stall": stall.map(|st| json!({
            "tick": st.tick, "ms": st.length.as_secs_f64() * 1e3,
        })),
        "link_faults": d.link_faults.map(|f| json!({
            "seed": f.seed, "delay_ms": f.delay_ns as f64 / 1e6, "loss": f.loss,
            "stall": f.stall.map(|st| json!({ "first_tick": st.first, "ticks": st.ticks })),
        })),
        "zenoh": {
            "mode": "peer", "multicast_scouting": false, "gossip": false,
            "listen": host.listen, "connect": host.connect,
        },
    });
    summary["gateway"] = Value::Array(carried.iter().map(|s| s.to_json()).collect());
    summary["gateway_events"] = Value::Array(gateway_events);
    summary["clock"] = tick_clock.to_json();
    let failed = match (&outcome, &written) {
        (Err(e), _) => Some(e.clone()),
        (_, Ok(Err(e))) => Some(format!("records: {e}")),
        (_, Err(_)) => Some("writer thread panicked".into()),
        _ => None,
    };
    if let Ok(o) = &outcome {
        summary["executor"] = outcome_json(o);
        // Each miss as the executor classified it, then joined across the
        // host's tasks (a plant late behind its stalled controller is the
        // host's too) and against the host baseline, as `run` does.
        if let Ok(Ok(misses)) = &written {
            let report = baseline.as_ref().and_then(|b| b.as_ref().ok());
            let evidence = crate::realtime::report::HostEvidence {
                baseline: report,
                t0_abs,
                period_ns,
                deadline_ns: frame_deadline.as_nanos() as u64,
            };
            summary["deadline"] = crate::realtime::report::deadline_json(
                &topo,
                std::slice::from_ref(o),
                misses,
                &evidence,
                &report
                    .map(|b| format!("host baseline: {}", b.granted))
                    .into_iter()
                    .collect::<Vec<_>>(),
            );
            if let Some(Err(e)) = &baseline {
                summary["deadline"]["host_baseline_error"] = json!(e);
            }
        }
    }
    if let Some(f) = &failed {
        summary["failed"] = json!(f);
    }
    let text = serde_json::to_string_pretty(&summary).unwrap_or_default();
    write("summary.json", &text)?;
    match failed {
        Some(f) => Err(fail(f)),
        None => Ok(summary),
    }
}

/// An executor's outcome as JSON.
fn outcome_json(o: &GroupOutcome) -> Value {
    let h = &o.frame;
    let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
    let rejected: serde_json::Map<String, Value> = o
        .violations
        .iter()
        .map(|(stream, c)| {
            (
                stream.clone(),
                json!({
                    "wrong_sender": c.wrong_sender, "stale_tick": c.stale_tick,
                    "repeated_tick": c.repeated_tick, "non_finite": c.non_finite,
                    "wrong_dof": c.wrong_dof, "other": c.other, "missing": c.missing,
                }),
            )
        })
        .collect();
    json!({
        "name": o.name,
        "ticks": o.summary.ticks,
        "missed": o.summary.missed,
        "preempted": o.summary.preempted,
        "overruns": o.summary.overruns,
        "late_frames": o.summary.late_frames,
        "held_inputs": o.held_inputs,
        "frame_latency_us": if h.is_empty() { Value::Null } else { json!({
            "p50": us(0.5), "p99": us(0.99), "p999": us(0.999), "max": h.max() as f64 / 1e3,
        })},
        "rejected_inputs": rejected,
    })
}

/// The host's gateway, started again `restart` ticks after it ends:
/// crashed by the fault plan, failed, or panicked. Off the real-time
/// threads: the host's main thread tends it while the executor runs.
///
/// Its events are in the executor's ticks, not the wall clock's: after a
/// host stall the executor catches up on ticks behind the wall clock, and
/// which frames a gateway carried is a matter of the ticks the executor
/// had reached. A crash is recorded once the gateway has stopped, so no
/// frame of a later tick went through it; a start is recorded as it
/// begins, so of the frames of earlier ticks only the newest, which its
/// frame service keeps for a subscriber that joins late, goes through the
/// new one.
struct GatewayKeeper {
    session: zenoh::Session,
    topo: Topology,
    plan: Plan,
    /// Ticks from a gateway's end to its start again.
    restart: u64,
    /// Ticks of this host's gateway crashes still to come, ascending.
    crashes: Vec<u64>,
    running: Option<Gateway>,
    /// The executor's tick from which the gateway is started again.
    restart_at: Option<u64>,
    /// What the gateway's runs carried, per frame, summed.
    stats: Vec<FrameStats>,
    /// `{tick, event}` for `summary.json`.
    events: Vec<Value>,
}

impl GatewayKeeper {
    /// When the next crash of the plan is due by the wall clock
    /// (CLOCK_MONOTONIC ns); it happens once the executor is there too.
    fn next_crash_ns(&self, t0: u64, period_ns: u64) -> Option<u64> {
        self.crashes.first().map(|&k| t0 + k * period_ns)
    }

    /// Crashes the gateway once the executor has reached the plan's tick,
    /// notices one that ended, and starts it again when due. `tick` gives
    /// the tick the executor is on.
    fn tend(&mut self, tick: &dyn Fn() -> u64) {
        if self.crashes.first().is_some_and(|&k| tick() >= k) {
            self.crashes.remove(0);
            if let Some(g) = self.running.take() {
                let r = g.stop();
                self.ended(tick(), "gateway crashed (fault plan)", r);
            }
        }
        if self.running.as_ref().is_some_and(Gateway::is_finished)
            && let Some(g) = self.running.take()
        {
            let r = g.stop();
            self.ended(tick(), "gateway ended", r);
        }
        let now = tick();
        if self.running.is_none() && self.restart_at.is_some_and(|t| now >= t) {
            match Gateway::start(self.session.clone(), self.topo.clone(), self.plan.clone()) {
                Ok(g) => {
                    self.running = Some(g);
                    self.restart_at = None;
                    self.events
                        .push(json!({ "tick": now, "event": "gateway started again" }));
                }
                Err(e) => {
                    self.restart_at = Some(tick() + self.restart);
                    self.events.push(
                        json!({ "tick": now, "event": "gateway did not start again", "error": e }),
                    );
                }
            }
        }
    }

    fn ended(&mut self, tick: u64, what: &str, r: Result<Vec<FrameStats>, String>) {
        let mut event = json!({ "tick": tick, "event": what });
        match r {
            Ok(stats) => self.absorb(stats),
            Err(e) => event["error"] = json!(e),
        }
        self.events.push(event);
        self.restart_at = Some(tick + self.restart);
    }

    fn absorb(&mut self, stats: Vec<FrameStats>) {
        for st in stats {
            match self
                .stats
                .iter_mut()
                .find(|s| s.frame == st.frame && s.direction == st.direction)
            {
                Some(s) => s.absorb(&st),
                None => self.stats.push(st),
            }
        }
    }

    /// Stops the gateway; what its runs carried and its events.
    fn finish(mut self) -> (Vec<FrameStats>, Vec<Value>) {
        if let Some(g) = self.running.take() {
            match g.stop() {
                Ok(stats) => self.absorb(stats),
                Err(e) => self
                    .events
                    .push(json!({ "event": "gateway failed at the end", "error": e })),
            }
        }
        (self.stats, self.events)
    }
}

#[allow(clippy::too_many_arguments)]
fn supervise(
    cfg: &HostConfig,
    s: &Scenario,
    (t0, crash): (u64, Option<u64>),
    ticks: u64,
    (stop, stop_at, done): (&AtomicBool, &AtomicU64, &AtomicBool),
    live: &LiveStats,
    gateway: &mut GatewayKeeper,
    tick_clock: &mut TickClock<'_>,
) {
    let period = Duration::from_secs_f64(s.period);
    let period_ns = period.as_nanos() as u64;
    let mut last = Instant::now();
    let mut asked = false;
    while !done.load(Ordering::SeqCst) {
        // Every 10 ms, or when the plan's next crash is due by the wall
        // clock (it happens once the executor is in its tick).
        let mut nap = Duration::from_millis(10);
        let crash_ns = crash.map(|k| t0 + k * period_ns);
        for at in [gateway.next_crash_ns(t0, period_ns), crash_ns]
            .into_iter()
            .flatten()
        {
            nap = nap.min(Duration::from_nanos(at.saturating_sub(monotonic_now_abs())));
        }
        // Due by the wall clock, but the executor, behind after a stall,
        // is not there yet.
        if nap.is_zero() {
            nap = Duration::from_millis(1);
        }
        std::thread::sleep(nap);
        let now_tick = crate::realtime::current_tick(t0, period);
        // In the executor's tick, as the gateway's crashes: after a host
        // stall the wall clock's is ahead of it.
        if crash.is_some_and(|k| live.tick.load(Ordering::Acquire) >= k) {
            // The fault plan's host crash: this process dies at once, as a
            // host that loses power does; nothing is flushed or removed.
            // SAFETY: kill(2) on this process's own pid with a valid signal.
            unsafe {
                libc::kill(libc::getpid(), libc::SIGKILL);
            }
        }
        gateway.tend(&|| live.tick.load(Ordering::Acquire));
        tick_clock.tend();
        if stop.load(Ordering::SeqCst) && !asked {
            asked = true;
            let at = now_tick.saturating_add(crate::realtime::STOP_LEAD);
            stop_at.fetch_min(at, Ordering::SeqCst);
        }
        if cfg.status && last.elapsed() >= Duration::from_secs(1) && now_tick < ticks {
            last = Instant::now();
            crate::realtime::link::tell(format_args!(
                "[armada {}] tick {now_tick} ({:.1} s): {}",
                cfg.host,
                now_tick as f64 * s.period,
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

/// How long the records writer sleeps when it has nothing to write: the
/// host's frames to other hosts wait for it ([`super::gateway::Written`]).
const WRITER_NAP: Duration = Duration::from_micros(100);

/// How long after joining the others a restarted host's first tick starts
/// at the earliest.
const JOIN_LEAD: Duration = Duration::from_millis(50);

/// A host that starts again: its tick 0 from the other hosts' clock
/// messages ([`clock::join`]).
fn join_running(
    session: &zenoh::Session,
    d: &Deployment,
    me: &str,
    period_ns: u64,
    stop: &AtomicBool,
) -> Result<(u64, Value), String> {
    let others: Vec<&str> = d.host_names().into_iter().filter(|h| *h != me).collect();
    clock::join(session, &d.name, &others, period_ns, START_TIMEOUT, stop)
}

fn ctl_key(d: &Deployment, what: &str) -> String {
    format!("armada/{}/ctl/{what}", d.name)
}

/// The leader's host: waits until every other host said `ready`, then
/// gives the start. Returns its t0 and a note for `summary.json`.
fn lead_start(
    session: &zenoh::Session,
    d: &Deployment,
    me: &str,
    stop: &AtomicBool,
) -> Result<(u64, Value), String> {
    let key = ctl_key(d, "ready/*");
    let sub = session
        .declare_subscriber(&key)
        .wait()
        .map_err(|e| format!("zenoh subscriber {key}: {e}"))?;
    let mut waiting: Vec<&str> = d.host_names().into_iter().filter(|h| *h != me).collect();
    let limit = Instant::now() + START_TIMEOUT;
    while !waiting.is_empty() {
        if stop.load(Ordering::SeqCst) {
            return Err("stopped by a signal during start-up".into());
        }
        if Instant::now() >= limit {
            return Err(format!(
                "hosts {waiting:?} did not say ready within {} s (are their gateways linked to this one?)",
                START_TIMEOUT.as_secs()
            ));
        }
        if let Ok(Some(sample)) = sub.recv_timeout(Duration::from_millis(20)) {
            let k = sample.key_expr().as_str().to_owned();
            if let Some(h) = k.rsplit('/').next() {
                waiting.retain(|w| *w != h);
            }
        }
    }
    let t0 = monotonic_now_abs() + d.start_delay_ms * 1_000_000;
    let key = ctl_key(d, "start");
    let publisher = session
        .declare_publisher(&key)
        .express(true)
        .wait()
        .map_err(|e| format!("zenoh publisher {key}: {e}"))?;
    for i in 0..START_COPIES {
        let remaining = t0.saturating_sub(monotonic_now_abs());
        publisher
            .put(format!("start {remaining}"))
            .wait()
            .map_err(|e| format!("zenoh put {key}: {e}"))?;
        if i + 1 < START_COPIES {
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    Ok((
        t0,
        json!({ "role": "gives the start", "start_delay_ms": d.start_delay_ms }),
    ))
}

/// Any other host: says `ready` until the start comes; t0 is the start's
/// remaining time after its arrival, on this host's clock.
fn follow_start(
    session: &zenoh::Session,
    d: &Deployment,
    me: &str,
    stop: &AtomicBool,
) -> Result<(u64, Value), String> {
    let key = ctl_key(d, "start");
    let sub = session
        .declare_subscriber(&key)
        .wait()
        .map_err(|e| format!("zenoh subscriber {key}: {e}"))?;
    let rkey = ctl_key(d, &format!("ready/{me}"));
    let publisher = session
        .declare_publisher(&rkey)
        .wait()
        .map_err(|e| format!("zenoh publisher {rkey}: {e}"))?;
    let limit = Instant::now() + START_TIMEOUT;
    let mut said = Instant::now() - Duration::from_secs(1);
    loop {
        if stop.load(Ordering::SeqCst) {
            return Err("stopped by a signal during start-up".into());
        }
        if Instant::now() >= limit {
            return Err(format!(
                "no start from the leader's host {:?} within {} s (is its gateway linked to this one?)",
                d.leader_host().name,
                START_TIMEOUT.as_secs()
            ));
        }
        if said.elapsed() >= Duration::from_millis(50) {
            said = Instant::now();
            let _ = publisher.put("ready").wait();
        }
        if let Ok(Some(sample)) = sub.recv_timeout(Duration::from_millis(10)) {
            let first = start_estimate(&key, &sample, monotonic_now_abs())?;
            // Every copy's estimate is late by its own latency (and by
            // anything this thread was doing when it came): the earliest
            // of the copies is the best. They come 20 ms apart; collect
            // them without saying `ready` meanwhile, until the last or 60
            // ms, and never past 10 ms before the start.
            let (mut t0, mut copies, mut latest) = (first, 1u32, first);
            let until = monotonic_now_abs()
                .saturating_add(60_000_000)
                .min(first.saturating_sub(10_000_000));
            while copies < START_COPIES && monotonic_now_abs() < until {
                let left = until.saturating_sub(monotonic_now_abs());
                if let Ok(Some(sample)) = sub.recv_timeout(Duration::from_nanos(left)) {
                    let e = start_estimate(&key, &sample, monotonic_now_abs())?;
                    (t0, latest, copies) = (t0.min(e), latest.max(e), copies + 1);
                }
            }
            return Ok((
                t0,
                json!({ "role": "follows the start", "from": d.leader_host().name,
                        "copies_received": copies,
                        "estimates_spread_us": latest.saturating_sub(t0) as f64 / 1e3 }),
            ));
        }
    }
}

/// How many times the leader's host sends the start.
const START_COPIES: u32 = 3;

/// The start time (this host's CLOCK_MONOTONIC ns) that one copy of the
/// start message, received at `now`, gives: `now` plus its remaining time.
fn start_estimate(key: &str, sample: &zenoh::sample::Sample, now: u64) -> Result<u64, String> {
    let text = String::from_utf8_lossy(&sample.payload().to_bytes()).into_owned();
    text.strip_prefix("start ")
        .and_then(|v| v.trim().parse::<u64>().ok())
        .map(|remaining| now + remaining)
        .ok_or_else(|| format!("{key}: cannot read {text:?}"))
}

/// The run directory of host `name` in a merged report directory.
pub fn host_dir(report: &Path, name: &str) -> PathBuf {
    report.join("hosts").join(name)
}
