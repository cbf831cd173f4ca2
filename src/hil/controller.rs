//! A HIL controller process (`armada hil-child --role leader|agent/<i>`):
//! one executor of the frame engine ([`crate::engine`]) whose frames start
//! when the plant host's samples come, not on a clock of its own. It sleeps
//! until just before the next sample is due, takes the newest valid one,
//! runs the engine's control phase for that tick (waiting, bounded, for its
//! neighbours' frames), and publishes its control frame, which carries an
//! agent's estimator snapshot too. Faults of the plan act here: edge drops, delays and
//! leader loss on the receiving side, agent stalls.

use std::ops::ControlFlow;
use std::time::Duration;

use armada_runtime::bus::ipc::IpcBus;
use armada_runtime::bus::{Expect, Validate};
use armada_runtime::{Clock, Executor, GapClock, MonotonicClock};
use serde::Serialize;

use super::child::{ChildSink, Link, Writer};
use super::fault::FaultPlan;
use crate::engine::{Frames, Tick, build};
use crate::messages::EstimatorSnapshot;
use crate::realtime::placement::TaskRef;
use crate::scenario::Scenario;
use crate::system::System;

/// How long after its sample a controller waits for its neighbours' messages.
pub const INPUT_BUDGET: Duration = Duration::from_micros(600);

/// A controller's deadline after its sample: its command must reach the
/// plant host before the host's next tick.
pub const COMMAND_BUDGET: Duration = Duration::from_micros(900);

/// Per-stream rejections and drops, for the supervisor.
#[derive(Debug, Default, Clone, Serialize)]
pub struct StreamStats {
    pub stream: String,
    pub non_finite: u64,
    pub wrong_dof: u64,
    pub wrong_sender: u64,
    pub stale_tick: u64,
    pub repeated_tick: u64,
    pub missing: u64,
    /// Dropped by the fault plan.
    pub dropped: u64,
}

/// What a controller process hands its supervisor (`hil/<role>.<gen>.json`).
#[derive(Debug, Default, Clone, Serialize)]
pub struct ControllerOutcome {
    pub role: String,
    pub generation: u32,
    /// Ticks computed.
    pub computed: u64,
    /// Samples that never came, or came after the next one.
    pub samples_skipped: u64,
    /// Ticks not computed because the plan stalled this agent.
    pub stalled_ticks: u64,
    /// Ticks whose leader state was withheld by the plan (leader only).
    pub leader_withheld: u64,
    /// Resumed from an estimator snapshot of this tick.
    pub restored_from: Option<u64>,
    pub streams: Vec<StreamStats>,
    /// Deadline misses of the controller (command later than
    /// [`COMMAND_BUDGET`] after its sample), by class.
    pub missed: u64,
    pub preempted: u64,
    pub overruns: u64,
}

/// The state a following controller's frames work on.
struct Follow<'a, const N: usize> {
    f: Frames<N>,
    link: &'a Link,
    plan: &'a FaultPlan,
    /// This controller's agent (0: the leader).
    me: u32,
    ticks: u64,
    period: u64,
    offset: u64,
    /// The last sample tick taken, and when it came (executor clock ns).
    last: Option<u64>,
    last_arrival: Option<u64>,
    /// The last sample tick seen (stalls due at skipped samples start at
    /// the next one taken).
    seen: Option<u64>,
    out: ControllerOutcome,
    held_inputs: u64,
    failure: Option<String>,
}

impl<const N: usize> Follow<'_, N> {
    /// Waits for the next valid sample; its tick and arrival, or `None`
    /// when the run is over.
    fn next(&mut self, c: &mut MonotonicClock) -> Option<(u64, u64)> {
        loop {
            let want = self.last.map_or(0, |t| t + 1);
            if want >= self.ticks || self.link.stopped(want) {
                return None;
            }
            let due = self
                .last_arrival
                .map_or(self.offset + want * self.period, |a| a + self.period);
            c.sleep_until(due.saturating_sub(100_000));
            let gc = GapClock::since(&*c, c.now());
            let got = match self.f.await_sample(want, due + self.period, &gc) {
                Ok(g) => g,
                Err(e) => {
                    self.failure = Some(e.to_string());
                    return None;
                }
            };
            let Some(k) = got else {
                // Nothing valid in a period: look again, from the plant's
                // schedule rather than a stale arrival. Without samples
                // (the plant host may be gone) the run's clock says when a
                // STOP applies.
                self.last_arrival = None;
                let now_tick = c.now().saturating_sub(self.offset) / self.period.max(1);
                if self.link.stopped(now_tick) {
                    return None;
                }
                continue;
            };
            let now = c.now();
            // A process's first sample is the newest there is (a restarted
            // agent joins a running rehearsal): nothing before it was skipped.
            if k > want && self.last.is_some() {
                self.out.samples_skipped += k - want;
            }
            self.last = Some(k);
            self.last_arrival = Some(now);
            let from = self.seen.map_or(k, |t| t + 1);
            self.seen = Some(k);
            if let Some(d) = (from..=k).find_map(|t| self.plan.stall_starting(self.me, t)) {
                // The agent really does not run: its samples pile up and pass.
                self.out.stalled_ticks += d.as_millis() as u64;
                std::thread::sleep(d);
                continue;
            }
            return Some((k, now));
        }
    }
}

/// A controller's executor, ready to start.
struct Built<const N: usize> {
    f: Frames<N>,
    restored_from: Option<u64>,
}

/// Builds `task`'s executor (ports, faults on the receiving side, the
/// estimator snapshot it resumes from).
fn set_up<const N: usize>(
    system: &System<N>,
    topo: &crate::topology::Topology,
    task: TaskRef,
    plan: &FaultPlan,
    restore: Option<&EstimatorSnapshot>,
    bus: &IpcBus,
) -> Result<Built<N>, String> {
    let me = match task {
        TaskRef::Agent(i) => i,
        _ => 0,
    };
    let mut f =
        build(system, topo, topo.executor_of(task), Some(bus)).map_err(|e| e.to_string())?;
    f.receive_through(plan.clone(), me);
    let mut restored_from = None;
    if let Some(snap) = restore {
        snap.validate(&Expect::new(me, 0).with_dof(N as u32))
            .map_err(|v| format!("estimator snapshot for agent {me}: {v}"))?;
        if snap.sender != me {
            return Err(format!(
                "estimator snapshot is agent {}'s, not {me}'s",
                snap.sender
            ));
        }
        for a in f.agents_mut() {
            a.resume_from(snap.tick, snap.state::<N>());
        }
        restored_from = Some(snap.tick);
    }
    Ok(Built { f, restored_from })
}

/// Runs the leader or agent `role` until the run ends.
#[allow(clippy::too_many_arguments)]
pub fn run<const N: usize>(
    s: &Scenario,
    plan: &FaultPlan,
    role: &str,
    generation: u32,
    restore: Option<&EstimatorSnapshot>,
    bus: &IpcBus,
    link: &Link,
    writer: &Writer,
    ticks: u64,
) -> Result<ControllerOutcome, String> {
    let system = System::<N>::new(s).map_err(|e| e.to_string())?;
    let topo = super::topology(s)?;
    let task = TaskRef::parse(role, system.agents.len() as u32)
        .filter(|t| !matches!(t, TaskRef::Plant(_)))
        .ok_or_else(|| format!("unknown role {role:?}"))?;
    let me = match task {
        TaskRef::Agent(i) => i,
        _ => 0,
    };
    // Everything is set up before the verdict: ports, tasks, monitors.
    let built = set_up::<N>(&system, &topo, task, plan, restore, bus);
    let t0 = link.report(built.as_ref().map(|_| ()).map_err(Clone::clone));
    let Built { f, restored_from } = built?;
    let t0 = t0.ok_or("no START from the supervisor")?;
    // Every task's ports exist now: connect them before the first frame.
    f.connect().map_err(|e| e.to_string())?;
    let mut ex = Executor::new(
        MonotonicClock::with_epoch(t0, Duration::from_micros(20)),
        0,
        Duration::from_secs_f64(s.period),
    );
    for n in &f.names {
        ex.add_task(&n.to_string(), COMMAND_BUDGET);
    }
    let mut from = Vec::new();
    if let TaskRef::Agent(i) = task {
        let a = &system.agents[i as usize - 1];
        if a.pinned() {
            from.push(0);
        }
        from.extend_from_slice(a.neighbours());
    }
    let sink = ChildSink::new(writer, me, from);
    let mut st = Follow {
        f,
        link,
        plan,
        me,
        ticks,
        period: (s.period * 1e9).round() as u64,
        offset: (s.hil.clock_offset_ms * 1e6).round() as u64,
        last: None,
        last_arrival: None,
        seen: None,
        out: ControllerOutcome {
            role: role.to_owned(),
            generation,
            restored_from,
            ..Default::default()
        },
        held_inputs: 0,
        failure: None,
    };
    let budget = INPUT_BUDGET.as_nanos() as u64;
    let summary = ex.run_triggered(
        &mut st,
        |st, clock| st.next(clock),
        |st, ctx| {
            let k = ctx.tick();
            let clock = *ctx.clock();
            let gc = GapClock::since(&clock, ctx.woke_at());
            let mut t = Tick {
                k,
                gc: &gc,
                inject: None,
                records: &sink,
                held_inputs: &mut st.held_inputs,
                inputs_until: Some(ctx.frame_start() + budget),
            };
            if let Err(e) = st.f.control_phase(ctx, &mut t, &system) {
                st.failure = Some(e.to_string());
                return ControlFlow::Break(());
            }
            if st.f.computed_tick(0) != Some(k) {
                return ControlFlow::Continue(());
            }
            st.out.computed += 1;
            if me == 0 && st.plan.leader_lost(k) {
                st.out.leader_withheld += 1;
            }
            ControlFlow::Continue(())
        },
        |_, _| {},
    );
    if let Some(e) = st.failure {
        return Err(e);
    }
    let mut out = st.out;
    out.missed = summary.missed;
    out.preempted = summary.preempted;
    out.overruns = summary.overruns;
    out.streams =
        st.f.edge_counts()
            .map(|(stream, c, dropped)| StreamStats {
                stream: stream.to_owned(),
                non_finite: c.non_finite,
                wrong_dof: c.wrong_dof,
                wrong_sender: c.wrong_sender,
                stale_tick: c.stale_tick,
                repeated_tick: c.repeated_tick,
                missing: c.missing,
                dropped,
            })
            .collect();
    Ok(out)
}
