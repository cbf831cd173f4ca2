//! One executor of a real-time run: builds its frames (in its own thread:
//! iceoryx2 ports are not `Send`), reports its set-up, then runs the frame
//! engine ([`crate::engine`]) on the monotonic clock under the deadline
//! monitor of an [`Executor`].

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use armada_runtime::bus::ViolationCounts;
use armada_runtime::bus::ipc::IpcBus;
use armada_runtime::codec::{MonitorCodecError, Reader, put_bytes, put_u64};
use armada_runtime::histogram::{
    HistogramCodecError, deserialize_histogram, new_histogram, serialize_histogram,
};
use armada_runtime::ledger::{CoreLedger, LedgerSeat};
use armada_runtime::{Executor, GapClock, MonotonicClock, RunLimit, RunSummary, TaskMonitor};
use hdrhistogram::Histogram;

pub use crate::engine::{FrameError as GroupError, Injection, InjectionKind};
use crate::engine::{Hardware, HardwareReport, SAMPLE_BUDGET, Sink, Tick, build};
use crate::record::Record;
use crate::system::System;
use crate::topology::{ExecutorId, Topology};

/// Timing settings shared by every executor of a run.
#[derive(Debug, Clone, Copy)]
pub struct Timing<'a> {
    /// Tick period.
    pub period: Duration,
    /// Commands must reach their plant this long after the frame start.
    pub deadline: Duration,
    /// Sleep to this long before each frame start, then spin.
    pub spin_margin: Duration,
    /// Test hook: make one task busy for a while in one tick (a real overrun).
    pub inject: Option<Injection>,
    /// An offset of the schedule another thread sets (a deployment's host
    /// that follows the leader's host's ticks).
    pub steering: Option<&'a armada_runtime::Steering>,
}

/// What an executor measured.
#[derive(Debug)]
pub struct GroupOutcome {
    pub name: String,
    pub monitors: Vec<TaskMonitor>,
    /// Frame latency: frame start → the last of this executor's plants got its command, ns.
    pub frame: Histogram<u64>,
    pub summary: RunSummary,
    /// Rejected or missing messages per input stream.
    pub violations: Vec<(String, ViolationCounts)>,
    /// Ticks on which an input was not fresh (held value used).
    pub held_inputs: u64,
    /// What emulated hardware saw (the `armada hil` plant host).
    pub hardware: Option<HardwareReport>,
    /// Records this executor's process dropped (its writer's queue was
    /// full); set by the process that owns the queue.
    pub records_lost: RecordsLost,
}

/// Records the tasks could not queue for the writer.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RecordsLost {
    pub count: u64,
    /// The earliest tick of a dropped record: every record of the ticks
    /// before it reached the writer.
    pub first_tick: Option<u64>,
}

impl RecordsLost {
    /// What the senders of `tx`'s queue dropped so far.
    pub fn of<R>(tx: &armada_runtime::telemetry::TelemetrySender<R>) -> Self {
        Self {
            count: tx.dropped(),
            first_tick: tx.first_dropped(),
        }
    }

    /// Both processes' losses, as one run's.
    pub fn and(self, other: Self) -> Self {
        Self {
            count: self.count + other.count,
            first_tick: self.first_tick.into_iter().chain(other.first_tick).min(),
        }
    }
}

impl GroupOutcome {
    /// Binary encoding (what a task process hands its supervisor).
    pub fn encode(&self) -> Result<Vec<u8>, HistogramCodecError> {
        let mut out = Vec::new();
        put_bytes(&mut out, self.name.as_bytes());
        let s = &self.summary;
        for v in [
            s.ticks,
            s.missed,
            s.preempted,
            s.overruns,
            s.late_frames,
            self.held_inputs,
        ] {
            put_u64(&mut out, v);
        }
        let frame = serialize_histogram(&self.frame)?;
        put_bytes(&mut out, &frame);
        put_u64(&mut out, self.monitors.len() as u64);
        for m in &self.monitors {
            m.encode(&mut out)?;
        }
        put_u64(&mut out, self.violations.len() as u64);
        for (name, c) in &self.violations {
            put_bytes(&mut out, name.as_bytes());
            for v in [
                c.wrong_sender,
                c.stale_tick,
                c.repeated_tick,
                c.non_finite,
                c.wrong_dof,
                c.other,
                c.missing,
            ] {
                put_u64(&mut out, v);
            }
        }
        put_u64(&mut out, self.records_lost.count);
        put_u64(&mut out, self.records_lost.first_tick.unwrap_or(u64::MAX));
        Ok(out)
    }

    /// Decodes [`GroupOutcome::encode`]'s bytes.
    pub fn decode(bytes: &[u8]) -> Result<Self, MonitorCodecError> {
        let mut r = Reader::new(bytes);
        let text = |b: &[u8]| {
            std::str::from_utf8(b)
                .map(str::to_owned)
                .map_err(|_| MonitorCodecError::Invalid("name"))
        };
        let name = text(r.bytes()?)?;
        let summary = RunSummary {
            ticks: r.u64()?,
            missed: r.u64()?,
            preempted: r.u64()?,
            overruns: r.u64()?,
            late_frames: r.u64()?,
        };
        let held_inputs = r.u64()?;
        let frame = deserialize_histogram(r.bytes()?)?;
        let n = r.u64()? as usize;
        let mut monitors = Vec::with_capacity(n.min(1024));
        for _ in 0..n {
            monitors.push(TaskMonitor::decode(&mut r)?);
        }
        let n = r.u64()? as usize;
        let mut violations = Vec::with_capacity(n.min(1024));
        for _ in 0..n {
            let stream = text(r.bytes()?)?;
            let c = ViolationCounts {
                wrong_sender: r.u64()?,
                stale_tick: r.u64()?,
                repeated_tick: r.u64()?,
                non_finite: r.u64()?,
                wrong_dof: r.u64()?,
                other: r.u64()?,
                missing: r.u64()?,
            };
            violations.push((stream, c));
        }
        let records_lost = RecordsLost {
            count: r.u64()?,
            first_tick: Some(r.u64()?).filter(|&k| k != u64::MAX),
        };
        Ok(Self {
            name,
            monitors,
            frame,
            summary,
            violations,
            held_inputs,
            hardware: None,
            records_lost,
        })
    }
}

/// Runs executor `me` of `topo` until `stop_at` (a tick; `u64::MAX` =
/// never) or `ticks` frames. Ports are created here, in the calling
/// thread; `ready` gets the set-up's result and answers the start time
/// (CLOCK_MONOTONIC ns of tick 0), or `None` when the run is called off.
/// `core`: the run's core ledger and this executor's seat in it.
/// `hardware`: run the executor's plants as emulated hardware.
/// `restart`: set by the time `ready` answers when the executor starts
/// again from a run before ([`crate::engine::Restart`]): its tasks do,
/// and it runs from that first tick up to tick `ticks`.
#[allow(clippy::too_many_arguments)]
pub fn run_group<const N: usize, S: Sink>(
    system: &System<N>,
    topo: &Topology,
    me: ExecutorId,
    bus: &IpcBus,
    timing: Timing<'_>,
    core: Option<(&CoreLedger, LedgerSeat)>,
    ticks: u64,
    stop_at: &AtomicU64,
    records: &S,
    ready: &mut dyn FnMut(Result<(), String>) -> Option<u64>,
    live: &super::LiveStats,
    hardware: Option<Hardware<N>>,
    restart: Option<&std::sync::OnceLock<crate::engine::Restart>>,
) -> Result<GroupOutcome, GroupError> {
    // Everything is set up before the verdict: ports, tasks, monitors.
    let built = build(system, topo, me, Some(bus)).map(|mut f| {
        if let Some(h) = hardware {
            f.emulate_hardware(h);
        }
        let mut ex = Executor::new(MonotonicClock::new(timing.spin_margin), 0, timing.period);
        for n in &f.names {
            let budget = if n.role == crate::record::Role::Sample {
                SAMPLE_BUDGET
            } else {
                timing.deadline
            };
            ex.add_task(&n.to_string(), budget);
        }
        (f, ex)
    });
    let report = built.as_ref().map(|_| ()).map_err(|e| e.to_string());
    let t0 = ready(report);
    // A set-up error was reported through `ready`.
    let (mut f, ex) = built.map_err(|e| GroupError::Setup(e.to_string()))?;
    let t0_abs = t0.ok_or(GroupError::Aborted)?;
    // Every executor's ports exist now: connect them before tick 0. One
    // that cannot stops the others at their first frame, as a frame error does.
    if let Err(e) = f.connect() {
        stop_at.fetch_min(0, Ordering::SeqCst);
        return Err(GroupError::Setup(e.to_string()));
    }
    let mut ex = ex.with_clock(MonotonicClock::with_epoch(t0_abs, timing.spin_margin));
    let mut ticks = ticks;
    if let Some(r) = restart.and_then(std::sync::OnceLock::get) {
        if let Err(e) = f.restart(r, records) {
            stop_at.fetch_min(0, Ordering::SeqCst);
            return Err(GroupError::Setup(e));
        }
        ex = ex.with_first_tick(r.first_tick);
        ticks = ticks.saturating_sub(r.first_tick);
    }
    if let Some((ledger, seat)) = core {
        ex = ex.with_core_ledger(ledger, seat);
    }
    if let Some(steering) = timing.steering {
        ex = ex.with_steering(steering);
    }
    let mut frame = new_histogram();
    let mut held_inputs = 0u64;
    let mut failure: Option<GroupError> = None;
    let names = f.names.clone();
    let summary = ex.run_with_misses(
        RunLimit::Ticks(ticks),
        |ctx| {
            let k = ctx.tick();
            if super::stop_due(stop_at, k) {
                return ControlFlow::Break(());
            }
            live.tick.store(k, Ordering::Release);
            // Waits poll through `gc`, which notices if this thread stops running.
            let clock = *ctx.clock();
            let gc = GapClock::since(&clock, ctx.woke_at());
            let mut t = Tick {
                k,
                gc: &gc,
                inject: timing.inject,
                records,
                held_inputs: &mut held_inputs,
                inputs_until: None,
            };
            let result = f
                .sample_phase(ctx, &t)
                .map_err(GroupError::from)
                .and_then(|()| {
                    f.control_phase(ctx, &mut t, system)
                        .map_err(GroupError::from)
                })
                .and_then(|()| f.command_phase(ctx, &mut t));
            // What the ledger tells the executors behind this one on its
            // core: every stall of this thread in the frame, in any phase.
            ctx.note_frame_stall(gc.stalled());
            match result {
                Ok(last) => {
                    live.worst_wakeup_ns.fetch_max(
                        ctx.woke_at().saturating_sub(ctx.frame_start()),
                        Ordering::Relaxed,
                    );
                    if !f.plants.is_empty() {
                        let latency = last.saturating_sub(ctx.frame_start());
                        frame.saturating_record(latency);
                        live.worst_frame_ns.fetch_max(latency, Ordering::Relaxed);
                    }
                    ControlFlow::Continue(())
                }
                Err(e) => {
                    // The other executors of this run stop at the next frame.
                    stop_at.fetch_min(k + 1, Ordering::SeqCst);
                    failure = Some(e);
                    ControlFlow::Break(())
                }
            }
        },
        |i, miss| {
            // Every miss goes to the writer (the monitors keep only the first ones).
            if let Some(&task) = names.get(i) {
                records.record(Record::Miss { task, miss: *miss });
            }
            live.count_miss(miss.class);
        },
    );
    // What follows the last frame is not real-time work: executors that
    // share this core at lower priorities may still be running it.
    // (A thread may always lower its own priority: this fails only if the
    // kernel refuses the call itself.)
    let left = armada_runtime::rt::leave_real_time();
    if let Some(e) = failure {
        return Err(e);
    }
    left.map_err(|e| {
        GroupError::Setup(format!(
            "cannot return to normal scheduling after the last frame: {e}"
        ))
    })?;
    Ok(GroupOutcome {
        name: topo.name(me).to_owned(),
        monitors: ex.into_monitors(),
        frame,
        summary,
        hardware: f.hardware_report(),
        violations: std::mem::take(&mut f.table.edges),
        held_inputs,
        records_lost: RecordsLost::default(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_lost_cross_the_process_boundary_and_add_up() {
        let outcome = |lost| GroupOutcome {
            name: "agent-1".into(),
            monitors: Vec::new(),
            frame: new_histogram(),
            summary: RunSummary::default(),
            violations: Vec::new(),
            held_inputs: 0,
            hardware: None,
            records_lost: lost,
        };
        for lost in [
            RecordsLost::default(),
            RecordsLost {
                count: 5,
                first_tick: Some(7),
            },
        ] {
            let bytes = outcome(lost).encode().expect("encode");
            let back = GroupOutcome::decode(&bytes).expect("decode");
            assert_eq!(back.records_lost, lost);
        }
        let a = RecordsLost {
            count: 5,
            first_tick: Some(7),
        };
        let b = RecordsLost {
            count: 2,
            first_tick: Some(3),
        };
        let none = RecordsLost::default();
        assert_eq!(
            a.and(b),
            RecordsLost {
                count: 7,
                first_tick: Some(3)
            }
        );
        assert_eq!(none.and(a), a);
        assert_eq!(a.and(none), a);
    }
}
