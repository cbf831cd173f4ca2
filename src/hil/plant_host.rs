//! The plant host (`armada hil-child --role plant-host`): every arm of the
//! scenario, emulated as hardware on the host's own 1 kHz clock (offset and
//! drift from `[hil]` and the fault plan). It is an executor of the frame
//! engine ([`crate::engine`]) whose plants never wait for a controller: at
//! the start of its tick j each arm publishes its (quantised, noisy) sample
//! at s_j, takes the newest command that has come, and holds it over
//! [s_j, s_{j+1}) through the plant's safety layer ([`crate::safety`]), the
//! same as every plant of `sim` and `run`. A command answering sample j−1
//! is on time; an older one is late and counted by age; none is missing.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use armada_runtime::bus::ipc::IpcBus;
use serde::Serialize;

use super::child::{ChildSink, Link, Writer};
use super::fault::FaultPlan;
use super::hardware::Sensor;
pub use crate::engine::{CommandStats, PlantEvent};
use crate::engine::{Hardware, Live};
use crate::realtime::LiveStats;
use crate::realtime::group::{Timing, run_group};
use crate::realtime::placement::TaskRef;
use crate::scenario::Scenario;
use crate::system::System;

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
    let topo = super::topology(s)?;
    let me = topo.executor_of(TaskRef::Plant(0));
    let spec = &s.hil;
    let sensors = topo
        .plants(me)
        .iter()
        .map(|&i| Sensor::new(spec, i))
        .collect();
    let counters: Live = Arc::new(Default::default());
    let hardware = Hardware::new(plan.clone(), sensors, Arc::clone(&counters));
    let stats = Arc::new(LiveStats::default());
    // The supervisor's status line, once per second from a non-real-time
    // thread: late, missing, safe-stop ticks, worst wake-up (ns).
    let status_stop = Arc::new(AtomicBool::new(false));
    {
        let (counters, stats, stop) = (
            Arc::clone(&counters),
            Arc::clone(&stats),
            Arc::clone(&status_stop),
        );
        armada_runtime::rt::spawn_off_real_time("armada-status", move || {
            while !stop.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_secs(1));
                let v: Vec<String> = counters[..3]
                    .iter()
                    .map(|x| x.load(Ordering::Relaxed).to_string())
                    .chain([stats.worst_wakeup_ns.load(Ordering::Relaxed).to_string()])
                    .collect();
                crate::realtime::link::tell(format_args!("HILSTATUS {}", v.join(" ")));
            }
        })
        .map_err(|e| e.to_string())?;
    }
    let offset = (spec.clock_offset_ms * 1e6).round() as u64;
    let period_s = spec.plant_period_s(s.period) * (1.0 + plan.drift_ppm() * 1e-6);
    let period = Duration::from_secs_f64(period_s);
    let timing = Timing {
        period,
        deadline: period,
        spin_margin,
        inject: None,
        steering: None,
    };
    let sink = ChildSink::new(writer, 0, Vec::new());
    let mut ready = |r: Result<(), String>| link.report(r).map(|t0| t0 + offset);
    let ran = run_group(
        &system,
        &topo,
        me,
        bus,
        timing,
        None,
        ticks,
        &link.stop_at,
        &sink,
        &mut ready,
        &stats,
        Some(hardware),
        None,
    );
    status_stop.store(true, Ordering::Relaxed);
    let o = ran.map_err(|e| e.to_string())?;
    let report = o.hardware.unwrap_or_default();
    let w = &o.monitors[0].wakeup;
    let us = |v: u64| v as f64 / 1e3;
    Ok(PlantHostOutcome {
        ticks: o.summary.ticks,
        commands: report.commands,
        events: report.events,
        late_frames: o.summary.late_frames,
        nan_published: report.nan_published,
        wakeup_p50_us: us(w.value_at_quantile(0.5)),
        wakeup_p99_us: us(w.value_at_quantile(0.99)),
        wakeup_max_us: us(w.max()),
    })
}
