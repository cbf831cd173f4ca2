//! The plant host (`armada hil-child --role plant-host`): every arm of the
//! scenario, emulated as hardware on the host's own 1 kHz clock (offset and
//! drift from `[hil]` and the fault plan). It never waits for a controller:
//! at the start of its tick j it reads the newest command of each arm,
//! publishes the (quantised, noisy) sample at s_j, and holds the command over
//! [s_j, s_{j+1}) through the plant's safety layer ([`crate::safety`]: the
//! actuator's slew and torque limits, and the watchdog that puts an arm into
//! a damped, gravity-compensated hold after `watchdog_ms` without a fresh
//! command), the same as every plant of `sim` and `run`. A command
//! answering sample j−1 is on time; an older one is late and counted by age;
//! none is missing.

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use armada_plant::math::MAX_DOF;
use armada_runtime::bus::ipc::{IpcBus, IpcPublisher, IpcSubscriber};
use armada_runtime::bus::{Checked, Expect, Publish};
use armada_runtime::{Executor, MonotonicClock, RunLimit};
use serde::Serialize;

use super::child::{ChildRecord, Link, Writer};
use super::fault::FaultPlan;
use super::hardware::Sensor;
use crate::messages::{Command, Measurement, pack};
use crate::record::Record;
use crate::safety::WatchdogEvent;
use crate::scenario::Scenario;
use crate::system::{PlantTask, System};

/// Commands of one arm, by how they arrived.
#[derive(Debug, Default, Clone, Serialize)]
pub struct CommandStats {
    /// Answering the previous sample (on time).
    pub on_time: u64,
    /// Answering an older sample: really late.
    pub late: u64,
    /// No new command this tick.
    pub missing: u64,
    /// Late commands by age in ticks past on time (64: that or older).
    pub late_by_age: BTreeMap<u64, u64>,
    /// Commands rejected by validation (NaN, wrong dof, sender, stale tick).
    pub rejected: u64,
    /// Ticks spent in the watchdog's safe stop.
    pub safe_stop_ticks: u64,
}

/// A plant host event for the run's timeline.
#[derive(Debug, Clone, Serialize)]
pub struct PlantEvent {
    pub tick: u64,
    pub plant: u32,
    pub event: String,
}

/// What the plant host hands its supervisor (`hil/plant-host.json`).
#[derive(Debug, Default, Clone, Serialize)]
pub struct PlantHostOutcome {
    pub ticks: u64,
    /// Per arm (index 0 = the leader's).
    pub commands: Vec<CommandStats>,
    pub events: Vec<PlantEvent>,
    /// Plant host frames that started late by more than one period.
    pub late_frames: u64,
    /// Measurements published as NaN by a fault.
    pub nan_published: u64,
    /// Wake-up latency of the plant host's frames, µs.
    pub wakeup_p50_us: f64,
    pub wakeup_p99_us: f64,
    pub wakeup_max_us: f64,
}

struct Arm<const N: usize> {
    task: PlantTask<N>,
    sensor: Sensor<N>,
    out: IpcPublisher<Measurement>,
    cmd: Checked<Command, IpcSubscriber<Command>>,
    held: Command,
    last_cmd_tick: Option<u64>,
    stats: CommandStats,
    /// Late commands by age 1..=LATE_AGES (the last bucket: that or older);
    /// a fixed array, so the tick allocates nothing.
    late_ages: [u64; LATE_AGES],
}

/// Ages of late commands told apart, in ticks.
const LATE_AGES: usize = 64;

/// Timeline events kept (allocated before the first tick).
const MAX_EVENTS: usize = 4096;

/// Runs the plant host until `ticks` or the supervisor's STOP.
pub fn run<const N: usize>(
    s: &Scenario,
    plan: &FaultPlan,
    bus: &IpcBus,
    link: &Link,
    writer: &Writer,
    ticks: u64,
    spin_margin: Duration,
) -> Result<PlantHostOutcome, String> {
    let system = System::<N>::new(s).map_err(|e| e.to_string())?;
    let spec = &s.hil;
    let dof = N as u32;
    let mut arms = Vec::new();
    for task in &system.plants {
        let i = task.id;
        let cmd_stream = if i == 0 {
            "leader/0/command".to_owned()
        } else {
            format!("agent/{i}/command")
        };
        arms.push(Arm {
            task: task.clone(),
            sensor: Sensor::new(spec, i),
            out: bus
                .publisher(&format!("plant/{i}/measurement"))
                .map_err(|e| e.to_string())?,
            cmd: Checked::new(bus.subscriber(&cmd_stream).map_err(|e| e.to_string())?),
            held: Command {
                sender: i,
                dof,
                ..Default::default()
            },
            last_cmd_tick: None,
            stats: CommandStats::default(),
            late_ages: [0; LATE_AGES],
        });
    }
    let t0 = link.ready().ok_or("no START from the supervisor")?;
    let offset = (spec.clock_offset_ms * 1e6).round() as u64;
    let period_s = spec.plant_period_s(s.period) * (1.0 + plan.drift_ppm() * 1e-6);
    let period = Duration::from_secs_f64(period_s);
    let clock = MonotonicClock::with_epoch(t0 + offset, spin_margin);
    let mut ex = Executor::new(clock, 0, period);
    let me = ex.add_task("plant-host", period);
    let mut out = PlantHostOutcome {
        events: Vec::with_capacity(MAX_EVENTS),
        ..Default::default()
    };
    let mut failure = None;
    // Live counters for the supervisor's status line, printed once per
    // second by a non-real-time thread: late, missing, safe-stop ticks,
    // worst wake-up (ns).
    let live: Arc<[AtomicU64; 4]> = Arc::new(Default::default());
    let status_stop = Arc::new(AtomicBool::new(false));
    {
        let (live, stop) = (Arc::clone(&live), Arc::clone(&status_stop));
        std::thread::spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_secs(1));
                let v: Vec<String> = live
                    .iter()
                    .map(|x| x.load(Ordering::Relaxed).to_string())
                    .collect();
                crate::realtime::link::tell(format_args!("HILSTATUS {}", v.join(" ")));
            }
        });
    }
    let summary = ex.run(RunLimit::Ticks(ticks), |ctx| {
        live[3].fetch_max(
            ctx.woke_at().saturating_sub(ctx.frame_start()),
            Ordering::Relaxed,
        );
        let j = ctx.tick();
        if link.stopped(j) {
            return ControlFlow::Break(());
        }
        ctx.begin(me);
        for a in arms.iter_mut() {
            // The sample at s_j first: controllers start as early as possible.
            let mut m = a.task.measure(j);
            let truth = m;
            let state = *a.task.arm().state();
            let (q, dq) = a.sensor.read(j, &state.q, &state.dq);
            m.q = pack(&q);
            m.dq = pack(&dq);
            if plan.nan(a.task.id, j) {
                m.q = [f64::NAN; MAX_DOF];
                out.nan_published += 1;
            }
            if let Err(e) = a.out.publish(&m.sent_now()) {
                failure = Some(e.to_string());
                return ControlFlow::Break(());
            }
            // The newest command: any tick after the last one taken.
            let min = a.last_cmd_tick.map_or(0, |t| t + 1);
            let before = a.cmd.counts().rejected();
            let fresh = match a.cmd.recv(&Expect::new(a.task.id, min).with_dof(dof)) {
                Ok(Some(r)) if r.fresh => Some(r.value),
                Ok(_) => None,
                Err(e) => {
                    failure = Some(e.to_string());
                    return ControlFlow::Break(());
                }
            };
            a.stats.rejected += a.cmd.counts().rejected() - before;
            match fresh {
                Some(c) => {
                    let age = j.saturating_sub(1).saturating_sub(c.tick);
                    if age == 0 || j == 0 {
                        a.stats.on_time += 1;
                    } else {
                        a.stats.late += 1;
                        live[0].fetch_add(1, Ordering::Relaxed);
                        a.late_ages[(age as usize).min(LATE_AGES) - 1] += 1;
                    }
                    a.held = c;
                    a.last_cmd_tick = Some(c.tick);
                }
                None => {
                    a.stats.missing += 1;
                    live[1].fetch_add(1, Ordering::Relaxed);
                }
            }
            let applied = a.task.apply(j, fresh.is_some(), &a.held);
            if let Some(ev) = applied.event
                && out.events.len() < MAX_EVENTS
            {
                let event = match ev {
                    WatchdogEvent::Tripped { .. } => "watchdog tripped: safe stop",
                    WatchdogEvent::Resumed { .. } => "watchdog resumed: commands fresh again",
                };
                out.events.push(PlantEvent {
                    tick: j,
                    plant: a.task.id,
                    event: event.into(),
                });
            }
            if applied.flags.safe_stop() {
                a.stats.safe_stop_ticks += 1;
                live[2].fetch_add(1, Ordering::Relaxed);
            }
            writer.tx.try_send(ChildRecord::Row(Record::Plant {
                tick: j,
                arm: a.task.id,
                q: truth.q,
                dq: truth.dq,
                tau: pack(&applied.tau),
                flags: applied.flags,
            }));
            if let Err(e) = a.task.check_finite(j) {
                failure = Some(e.to_string());
                return ControlFlow::Break(());
            }
            if let Err(e) = a.task.check_safe_stop(j) {
                failure = Some(e.to_string());
                return ControlFlow::Break(());
            }
        }
        ctx.end(me);
        ControlFlow::Continue(())
    });
    if let Some(e) = failure {
        return Err(e);
    }
    out.ticks = summary.ticks;
    status_stop.store(true, Ordering::Relaxed);
    out.late_frames = summary.late_frames;
    out.commands = arms
        .iter()
        .map(|a| {
            let mut c = a.stats.clone();
            for (i, &n) in a.late_ages.iter().enumerate().filter(|(_, n)| **n > 0) {
                c.late_by_age.insert(i as u64 + 1, n);
            }
            c
        })
        .collect();
    let w = &ex.monitors()[me].wakeup;
    let us = |v: u64| v as f64 / 1e3;
    out.wakeup_p50_us = us(w.value_at_quantile(0.5));
    out.wakeup_p99_us = us(w.value_at_quantile(0.99));
    out.wakeup_max_us = us(w.max());
    Ok(out)
}
