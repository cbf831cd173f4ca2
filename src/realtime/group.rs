//! One executor of a real-time run: creates its ports (in its own thread),
//! then runs the frames of its tasks on the monotonic clock.
//!
//! Frame k of an executor: (1) its plants publish the sample at t_k;
//! (2) its leader and agents, in order, wait (bounded by their deadline) for
//! their tick's inputs, compute and publish; (3) it waits, bounded by the
//! plant deadline, for each plant's command — the moment the command reaches
//! the plant ends the plant task — and applies it over [t_k, t_{k+1}). A
//! command that does not arrive in time is replaced by the last one (miss
//! policy: hold last command), which the monitor records as a miss.

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use armada_agents::NeighbourSample;
use armada_plant::math::MAX_DOF;
use armada_runtime::Clock as _;
use armada_runtime::bus::ipc::{IpcBus, IpcPublisher, IpcSubscriber};
use armada_runtime::bus::{
    BusError, Checked, Expect, Publish, ViolationCounts, WAIT_NAP_NS, WAIT_SPIN_NS,
};
use armada_runtime::clock::STALL_THRESHOLD;
use armada_runtime::codec::{MonitorCodecError, Reader, put_bytes, put_u64};
use armada_runtime::histogram::{
    HistogramCodecError, deserialize_histogram, new_histogram, serialize_histogram,
};
use armada_runtime::ledger::{CoreLedger, LedgerSeat};
use armada_runtime::telemetry::TelemetrySender;
use armada_runtime::{
    Executor, GapClock, MonotonicClock, RunLimit, RunSummary, TaskId, TaskMonitor,
};
use hdrhistogram::Histogram;

use super::placement::{ExecutorSpec, TaskRef};
use crate::messages::{Command, LeaderState, Measurement, NeighbourState, pack};
use crate::record::{Record, TaskName};
use crate::system::{AgentTask, Diverged, PlantTask, System};

/// Timing settings shared by every executor of a run.
#[derive(Debug, Clone, Copy)]
pub struct Timing {
    /// CLOCK_MONOTONIC ns of tick 0's start.
    pub t0_abs: u64,
    /// Tick period.
    pub period: Duration,
    /// Commands must reach their plant this long after the frame start.
    pub deadline: Duration,
    /// Sleep to this long before each frame start, then spin.
    pub spin_margin: Duration,
    /// Test hook: make one task busy for a while in one tick (a real overrun).
    pub inject: Option<Injection>,
}

/// A deliberate overrun: `task` computes for `busy` extra in tick `tick`
/// (and every `every` ticks after it, if set).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Injection {
    pub task: TaskRef,
    pub tick: u64,
    pub every: Option<u64>,
    pub busy: Duration,
}

impl Injection {
    /// Parses `<task>@<tick>[+<every>]:<µs>`, e.g. `agent/1@2000:900` or
    /// `agent/1@500+500:900`.
    pub fn parse(s: &str, agents: u32) -> Option<Self> {
        let (task, rest) = s.split_once('@')?;
        let (when, us) = rest.split_once(':')?;
        let (tick, every) = match when.split_once('+') {
            Some((t, e)) => (
                t.parse().ok()?,
                Some(e.parse().ok().filter(|&e: &u64| e > 0)?),
            ),
            None => (when.parse().ok()?, None),
        };
        Some(Self {
            task: TaskRef::parse(task, agents)?,
            tick,
            every,
            busy: Duration::from_micros(us.parse().ok()?),
        })
    }

    /// The text [`Injection::parse`] reads.
    pub fn spec(&self) -> String {
        let every = self.every.map_or(String::new(), |e| format!("+{e}"));
        format!(
            "{}@{}{every}:{}",
            self.task.name(),
            self.tick,
            self.busy.as_micros()
        )
    }

    fn hits(&self, k: u64) -> bool {
        k == self.tick
            || self
                .every
                .is_some_and(|e| k > self.tick && (k - self.tick).is_multiple_of(e))
    }

    /// Busy-waits (on the CPU, reading `clock`) if this is the tick and task.
    fn apply<C: armada_runtime::Clock>(&self, task: TaskRef, k: u64, clock: &C) {
        if self.task == task && self.hits(k) {
            let until = clock.now() + self.busy.as_nanos() as u64;
            while clock.now() < until {
                std::hint::spin_loop();
            }
        }
    }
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
        Ok(Self {
            name,
            monitors,
            frame,
            summary,
            violations,
            held_inputs,
        })
    }
}

/// Budget of a plant's sample: published this long after the frame start at
/// the latest. A later sample makes its consumers late (it is their
/// upstream in the run's miss attribution).
pub const SAMPLE_BUDGET: Duration = Duration::from_micros(300);

/// How long a message sat unseen while this thread was looking for it
/// (since `looked_from`, CLOCK_MONOTONIC ns), when that is longer than a
/// stall: the receiver, not the sender, was late. ns.
fn seen_late(sent_ns: u64, looked_from: u64) -> u64 {
    let lag = armada_runtime::clock::monotonic_now_abs().saturating_sub(sent_ns.max(looked_from));
    if sent_ns != 0 && lag > STALL_THRESHOLD {
        lag
    } else {
        0
    }
}

fn stream(role: &str, id: u32, s: &str) -> String {
    format!("{role}/{id}/{s}")
}

struct PlantPorts<const N: usize> {
    task: PlantTask<N>,
    id: TaskId,
    /// The sample's own monitor (`sample/<i>`): wake-up → measurement published.
    sample_id: TaskId,
    out: IpcPublisher<Measurement>,
    cmd: Checked<Command, IpcSubscriber<Command>>,
    sender: u32,
    held: Command,
    /// Whether this tick's command has been taken.
    done: bool,
}

impl<const N: usize> PlantPorts<N> {
    /// Holds `self.held` over the tick and records the row's plant part.
    fn apply_and_record(
        &mut self,
        k: u64,
        records: &TelemetrySender<Record>,
    ) -> Result<(), Diverged> {
        let m = self.task.measure(k);
        let applied = self.task.apply(k, &self.held)?;
        records.try_send(Record::Plant {
            tick: k,
            arm: self.task.id,
            q: m.q,
            dq: m.dq,
            tau: pack(&applied),
        });
        Ok(())
    }
}

/// Why an executor stopped before its last tick.
#[derive(Debug, thiserror::Error)]
pub enum GroupError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Diverged(#[from] Diverged),
}

struct LeaderPorts {
    id: TaskId,
    meas: Checked<Measurement, IpcSubscriber<Measurement>>,
    state: IpcPublisher<LeaderState>,
    cmd: IpcPublisher<Command>,
}

struct AgentPorts<const N: usize> {
    task: AgentTask<N>,
    id: TaskId,
    meas: Checked<Measurement, IpcSubscriber<Measurement>>,
    leader: Option<Checked<LeaderState, IpcSubscriber<LeaderState>>>,
    neighbours: Vec<(u32, Checked<NeighbourState, IpcSubscriber<NeighbourState>>)>,
    inputs: Vec<NeighbourState>,
    state: IpcPublisher<NeighbourState>,
    cmd: IpcPublisher<Command>,
    /// The last outputs, recorded again on a tick the agent could not compute.
    last: Record,
}

enum Control<const N: usize> {
    Leader(Box<LeaderPorts>),
    Agent(Box<AgentPorts<N>>),
}

/// Runs one executor's tasks until `stop_at` (a tick; `u64::MAX` = never)
/// or `ticks` frames. Ports are created here, in the calling thread.
/// `core`: the run's core ledger and this executor's seat in it.
#[allow(clippy::too_many_arguments)]
pub fn run_group<const N: usize>(
    system: &System<N>,
    spec: &ExecutorSpec,
    bus: &IpcBus,
    timing: Timing,
    core: Option<(&CoreLedger, LedgerSeat)>,
    ticks: u64,
    stop_at: &AtomicU64,
    records: &TelemetrySender<Record>,
    ready: &mut dyn FnMut() -> u64,
    live: &super::LiveStats,
) -> Result<GroupOutcome, GroupError> {
    let clock = MonotonicClock::with_epoch(timing.t0_abs, timing.spin_margin);
    let dof = N as u32;
    let mut plants = Vec::new();
    let mut control = Vec::new();
    let mut names = Vec::new();
    for t in &spec.tasks {
        names.push(t.name());
        let id = names.len() - 1;
        match *t {
            TaskRef::Plant(i) => {
                let sender = if i == 0 { 0 } else { i };
                let cmd_stream = if i == 0 {
                    stream("leader", 0, "command")
                } else {
                    stream("agent", i, "command")
                };
                names.push(format!("sample/{i}"));
                plants.push(PlantPorts {
                    task: system.plants[i as usize].clone(),
                    id,
                    sample_id: names.len() - 1,
                    out: bus.publisher(&stream("plant", i, "measurement"))?,
                    cmd: Checked::new(bus.subscriber(&cmd_stream)?),
                    sender,
                    held: Command {
                        tick: 0,
                        sender,
                        dof,
                        ..Default::default()
                    },
                    done: false,
                });
            }
            TaskRef::Leader => control.push(Control::Leader(Box::new(LeaderPorts {
                id,
                meas: Checked::new(bus.subscriber(&stream("plant", 0, "measurement"))?),
                state: bus.publisher(&stream("leader", 0, "state"))?,
                cmd: bus.publisher(&stream("leader", 0, "command"))?,
            }))),
            TaskRef::Agent(i) => {
                let task = system.agents[i as usize - 1].clone();
                let leader = if task.pinned() {
                    Some(Checked::new(bus.subscriber(&stream("leader", 0, "state"))?))
                } else {
                    None
                };
                let mut neighbours = Vec::new();
                for &j in task.neighbours() {
                    neighbours.push((
                        j,
                        Checked::new(bus.subscriber(&stream("agent", j, "state"))?),
                    ));
                }
                let inputs = vec![NeighbourState::default(); neighbours.len()];
                control.push(Control::Agent(Box::new(AgentPorts {
                    task,
                    id,
                    meas: Checked::new(bus.subscriber(&stream("plant", i, "measurement"))?),
                    leader,
                    neighbours,
                    inputs,
                    state: bus.publisher(&stream("agent", i, "state"))?,
                    cmd: bus.publisher(&stream("agent", i, "command"))?,
                    last: Record::Agent {
                        tick: 0,
                        agent: i,
                        tau_c: [0.0; MAX_DOF],
                        theta: [f64::NAN; MAX_DOF],
                        e_a: [f64::NAN; MAX_DOF],
                    },
                })));
            }
        }
    }
    // Every port exists: tell the supervisor, learn the start tick's time.
    let t0_abs = ready();
    let clock = if t0_abs != 0 {
        MonotonicClock::with_epoch(t0_abs, timing.spin_margin)
    } else {
        clock
    };
    let mut ex = Executor::new(clock, 0, timing.period);
    if let Some((ledger, seat)) = core {
        ex = ex.with_core_ledger(ledger, seat);
    }
    for n in &names {
        let budget = if n.starts_with("sample/") {
            SAMPLE_BUDGET
        } else {
            timing.deadline
        };
        ex.add_task(n, budget);
    }
    let mut frame = new_histogram();
    let mut held_inputs = 0u64;
    let mut failure: Option<GroupError> = None;

    let task_names: Vec<TaskName> = names.iter().filter_map(|n| TaskName::parse(n)).collect();
    let summary = ex.run_with_misses(
        RunLimit::Ticks(ticks),
        |ctx| {
            let k = ctx.tick();
            if k >= stop_at.load(Ordering::Relaxed) {
                return ControlFlow::Break(());
            }
            // Waits poll through `gc`, which notices if this thread stops running.
            let clock = *ctx.clock();
            let gc = GapClock::since(&clock, ctx.woke_at());
            let result: Result<(), GroupError> = (|| {
                for p in plants.iter_mut() {
                    ctx.begin(p.id);
                    ctx.begin(p.sample_id);
                    p.out.publish(&p.task.measure(k).sent_now())?;
                    ctx.note_stall(p.sample_id, gc.stalled());
                    ctx.end(p.sample_id);
                }
                for c in control.iter_mut() {
                    match c {
                        Control::Leader(l) => {
                            ctx.begin(l.id);
                            let looked_from = armada_runtime::clock::monotonic_now_abs();
                            let until = ctx.deadline(l.id);
                            let m =
                                l.meas
                                    .wait_exact(&Expect::new(0, k).with_dof(dof), until, &gc)?;
                            let Some(m) = m else {
                                // The input never came: its producer decides the class.
                                held_inputs += 1;
                                ctx.inputs_ready(l.id);
                                ctx.end(l.id);
                                continue;
                            };
                            ctx.inputs_ready(l.id);
                            let lag = seen_late(m.sent_ns, looked_from);
                            let (state, command) = system.leader.step(&m);
                            l.state.publish(&state.sent_now())?;
                            l.cmd.publish(&command.sent_now())?;
                            ctx.note_stall(l.id, gc.stalled() + lag);
                            ctx.end(l.id);
                        }
                        Control::Agent(a) => {
                            ctx.begin(a.id);
                            let looked_from = armada_runtime::clock::monotonic_now_abs();
                            let until = ctx.deadline(a.id);
                            let me = a.task.id;
                            let m =
                                a.meas
                                    .wait_exact(&Expect::new(me, k).with_dof(dof), until, &gc)?;
                            let Some(m) = m else {
                                // No sample: no command this tick (the plant holds the last one).
                                held_inputs += 1;
                                ctx.inputs_ready(a.id);
                                ctx.end(a.id);
                                records.try_send(a.last.at_tick(k));
                                continue;
                            };
                            let need = NeighbourSample::<N>::needed_tick(a.task.exchange(), k);
                            let mut lag = seen_late(m.sent_ns, looked_from);
                            let mut fresh = true;
                            let mut leader = None;
                            if let (Some(sub), Some(t)) = (a.leader.as_mut(), need) {
                                let r =
                                    sub.wait_exact(&Expect::new(0, t).with_dof(dof), until, &gc)?;
                                fresh &= r.is_some();
                                if t == k {
                                    lag =
                                        lag.max(r.map_or(0, |r| seen_late(r.sent_ns, looked_from)));
                                }
                                leader = r.or(sub.last_good().copied());
                            }
                            if let Some(t) = need {
                                for ((j, sub), slot) in
                                    a.neighbours.iter_mut().zip(a.inputs.iter_mut())
                                {
                                    let r = sub.wait_exact(
                                        &Expect::new(*j, t).with_dof(dof),
                                        until,
                                        &gc,
                                    )?;
                                    fresh &= r.is_some();
                                    if t == k {
                                        lag = lag.max(
                                            r.map_or(0, |r| seen_late(r.sent_ns, looked_from)),
                                        );
                                    }
                                    if let Some(r) = r.or(sub.last_good().copied()) {
                                        *slot = r;
                                    }
                                }
                            }
                            if !fresh {
                                held_inputs += 1;
                            }
                            ctx.inputs_ready(a.id);
                            let stalled_waiting = gc.stalled();
                            let (command, state, out) = a.task.step(&m, leader.as_ref(), &a.inputs);
                            if let Some(inj) = &timing.inject {
                                inj.apply(TaskRef::Agent(me), k, &gc);
                            }
                            a.cmd.publish(&command.sent_now())?;
                            a.state.publish(&state.sent_now())?;
                            // Stalls while waiting count only if the inputs came
                            // (else the producer decides); stalls computing always count.
                            let stalled = gc.stalled();
                            let own = if fresh {
                                stalled + lag
                            } else {
                                stalled - stalled_waiting
                            };
                            ctx.note_stall(a.id, own);
                            ctx.end(a.id);
                            a.last = Record::Agent {
                                tick: k,
                                agent: me,
                                tau_c: pack(&out.tau_c),
                                theta: pack(&out.theta),
                                e_a: pack(&out.e_a),
                            };
                            records.try_send(a.last);
                        }
                    }
                }
                // Commands are taken in arrival order, not plant order, so a
                // late command does not make the others look late.
                let mut last = 0;
                let phase_start = gc.now();
                let mut left = plants.len();
                for p in plants.iter_mut() {
                    p.done = false;
                }
                loop {
                    for p in plants.iter_mut().filter(|p| !p.done) {
                        let expect = Expect::new(p.sender, k).with_dof(dof);
                        let Some(c) = p.cmd.try_exact(&expect)? else {
                            continue;
                        };
                        p.held = c;
                        p.done = true;
                        left -= 1;
                        // The command reached the plant when it was published.
                        let arrived = c.sent_ns.saturating_sub(gc.epoch_abs(0)).max(phase_start);
                        ctx.inputs_ready(p.id);
                        ctx.end_at(p.id, arrived);
                        last = last.max(arrived);
                        p.apply_and_record(k, records)?;
                    }
                    let now = gc.now();
                    // All plants share the frame deadline.
                    let until = plants.first().map_or(now, |p| ctx.deadline(p.id));
                    if left == 0 || now >= until {
                        break;
                    }
                    if now - phase_start < WAIT_SPIN_NS {
                        std::hint::spin_loop();
                    } else {
                        gc.pause((until - now).min(WAIT_NAP_NS));
                    }
                }
                for p in plants.iter_mut().filter(|p| !p.done) {
                    let expect = Expect::new(p.sender, k).with_dof(dof);
                    if let Some(c) = p.cmd.try_exact(&expect)? {
                        // Published around the deadline: late if after it.
                        p.held = c;
                        let arrived = c.sent_ns.saturating_sub(gc.epoch_abs(0)).max(phase_start);
                        ctx.inputs_ready(p.id);
                        ctx.end_at(p.id, arrived);
                        last = last.max(arrived);
                    } else {
                        // No command in time: hold the last one (the miss policy).
                        held_inputs += 1;
                        p.cmd.count_missing();
                        ctx.inputs_ready(p.id);
                        ctx.end(p.id);
                        last = ctx.now();
                    }
                    p.apply_and_record(k, records)?;
                }
                if !plants.is_empty() {
                    let latency = last.saturating_sub(ctx.frame_start());
                    frame.saturating_record(latency);
                    live.worst_frame_ns.fetch_max(latency, Ordering::Relaxed);
                }
                Ok(())
            })();
            match result {
                Ok(()) => ControlFlow::Continue(()),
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
            if let Some(&task) = task_names.get(i) {
                records.try_send(Record::Miss { task, miss: *miss });
            }
            live.count_miss(miss.class);
        },
    );
    if let Some(e) = failure {
        return Err(e);
    }
    let mut violations = Vec::new();
    for p in &plants {
        violations.push((format!("{} <- command", p.task.id), *p.cmd.counts()));
    }
    for c in &control {
        match c {
            Control::Leader(l) => violations.push(("leader/0 <- plant/0".into(), *l.meas.counts())),
            Control::Agent(a) => {
                let me = a.task.id;
                violations.push((format!("agent/{me} <- plant/{me}"), *a.meas.counts()));
                if let Some(l) = &a.leader {
                    violations.push((format!("agent/{me} <- leader/0"), *l.counts()));
                }
                for (j, sub) in &a.neighbours {
                    violations.push((format!("agent/{me} <- agent/{j}"), *sub.counts()));
                }
            }
        }
    }
    Ok(GroupOutcome {
        name: spec.name.clone(),
        monitors: ex.into_monitors(),
        frame,
        summary,
        violations,
        held_inputs,
    })
}
