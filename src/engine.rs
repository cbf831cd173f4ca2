//! The frame engine: the per-tick code of one executor, the same in every
//! mode. An executor's tasks (plants, leader, agents) write their outputs
//! into slots of the executor's own frames and read their inputs from
//! those slots (tasks of the same executor, no IPC) or from the held table
//! filled from upstream executors' frames (iceoryx2 shared memory, one
//! sample per executor, port and tick; see [`crate::topology`]).
//!
//! Frame k runs three phases: (1) the plants sample at t_k and the samples
//! frame is sent; (2) the leader and agents, in order, wait (bounded by
//! their deadline) for the upstream frames of the tick they need, compute
//! and write their slot, and the control frame is sent; (3) each plant
//! takes its command — the moment the frame carrying it was sent ends the
//! plant task — or, when none came in time, holds the last one (miss
//! policy: hold last command), and advances over [t_k, t_{k+1}).
//!
//! `armada run` drives these phases from the real-time [`Executor`] on the
//! monotonic clock ([`crate::realtime`]); `armada sim` drives them on the
//! simulated clock for a single executor holding every task
//! ([`crate::sim`]). Nothing here allocates after [`build`].
//!
//! [`Executor`]: armada_runtime::Executor

mod hardware;

use std::time::Duration;

use armada_agents::NeighbourSample;
use armada_plant::JointTrig;
use armada_plant::math::MAX_DOF;
use armada_runtime::bus::ipc::{FramePublisher, FrameSubscriber, IpcBus, IpcQos};
use armada_runtime::bus::{
    BusError, Expect, Validate, Violation, ViolationCounts, WAIT_NAP_NS, WAIT_SPIN_NS,
};
use armada_runtime::clock::{STALL_THRESHOLD, monotonic_now_abs};
use armada_runtime::telemetry::TelemetrySender;
use armada_runtime::{Clock, GapClock, Stamps, TaskId};

use crate::messages::{
    Command, EstimatorSnapshot, Joints, LeaderState, Measurement, NeighbourState, Slot, pack,
};
use crate::realtime::placement::TaskRef;
use crate::record::{AGE_MAX, AGE_NEVER, FLOW_AGES};
use crate::record::{Record, TaskName};
use crate::replay::Feed;
use crate::safety::Guarded;
use crate::system::{AgentTask, PlantError, PlantTask, System};
use crate::topology::{ExecutorId, FrameId, Port, Topology};

pub use hardware::{CommandStats, Hardware, HardwareReport, Live, PlantEvent};
use hardware::{Fate, Faults, Taken};

/// A deliberate miss, a test hook: in tick `tick` (and every `every` ticks
/// after it, if set) `task` either computes for `busy` extra on the CPU (an
/// overrun: [`InjectionKind::Compute`]) or its thread sleeps for `busy`
/// before the task looks at its inputs (the thread not running, as when the
/// host stalls it: [`InjectionKind::Stall`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Injection {
    pub task: TaskRef,
    pub tick: u64,
    pub every: Option<u64>,
    pub busy: Duration,
    pub kind: InjectionKind,
}

/// What an [`Injection`] does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InjectionKind {
    /// Busy-wait on the CPU after the task's step: an overrun.
    Compute,
    /// Sleep before the task reads its inputs: a stall of its thread.
    Stall,
}

/// Prefix of [`Injection::spec`] for a stall.
const STALL_PREFIX: &str = "stall:";

impl Injection {
    /// Parses `[stall:]<task>@<tick>[+<every>]:<µs>`, e.g. `agent/1@2000:900`,
    /// `agent/1@500+500:900`, `stall:leader/0@1500:10000` or
    /// `stall:plant/1@1500:10000` (a plant's executor stops after its
    /// samples are out, before it looks for its commands).
    pub fn parse(s: &str, agents: u32) -> Option<Self> {
        let (kind, s) = match s.strip_prefix(STALL_PREFIX) {
            Some(rest) => (InjectionKind::Stall, rest),
            None => (InjectionKind::Compute, s),
        };
        let (task, rest) = s.split_once('@')?;
        let (when, us) = rest.split_once(':')?;
        let (tick, every) = match when.split_once('+') {
            Some((t, e)) => (
                t.parse().ok()?,
                Some(e.parse().ok().filter(|&e: &u64| e > 0)?),
            ),
            None => (when.parse().ok()?, None),
        };
        let task = TaskRef::parse(task, agents)?;
        // A plant's thread can be stopped; its step is the model's, not
        // work to lengthen.
        if matches!(task, TaskRef::Plant(_)) && kind == InjectionKind::Compute {
            return None;
        }
        Some(Self {
            task,
            tick,
            every,
            busy: Duration::from_micros(us.parse().ok()?),
            kind,
        })
    }

    /// The text [`Injection::parse`] reads.
    pub fn spec(&self) -> String {
        let every = self.every.map_or(String::new(), |e| format!("+{e}"));
        let kind = match self.kind {
            InjectionKind::Compute => "",
            InjectionKind::Stall => STALL_PREFIX,
        };
        format!(
            "{kind}{}@{}{every}:{}",
            self.task.name(),
            self.tick,
            self.busy.as_micros()
        )
    }

    fn hits(&self, task: TaskRef, k: u64, kind: InjectionKind) -> bool {
        self.task == task
            && self.kind == kind
            && (k == self.tick
                || self
                    .every
                    .is_some_and(|e| k > self.tick && (k - self.tick).is_multiple_of(e)))
    }

    /// Computes for `busy` of running time if this is the tick and task of
    /// a compute injection (only on a clock that advances).
    ///
    /// Like real work, it is lengthened by the time its thread does not run:
    /// a gap between two clock reads longer than [`STALL_THRESHOLD`] (which
    /// the frame's [`GapClock`] records as a stall) is not counted as work.
    /// A busy wait until a wall-clock instant would absorb such a stall, and
    /// the stall would then be taken for the cause of the overrun.
    fn apply<C: Clock>(&self, task: TaskRef, k: u64, clock: &C) {
        if !clock.advances_while_polling() || !self.hits(task, k, InjectionKind::Compute) {
            return;
        }
        let busy = self.busy.as_nanos() as u64;
        let (mut ran, mut last, mut x) = (0, clock.now(), 1u64);
        while ran < busy {
            // Work, not a pause: no PAUSE instruction for the hypervisor to
            // trap.
            for _ in 0..16 {
                x = std::hint::black_box(x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1));
            }
            let now = clock.now();
            let d = now.saturating_sub(last);
            if d <= STALL_THRESHOLD {
                ran += d;
            }
            last = now;
        }
    }

    /// Sleeps, without reading any clock, if this is the tick and task of a
    /// stall injection (only on a clock that advances: never in lockstep).
    fn stall<C: Clock>(&self, task: TaskRef, k: u64, clock: &C) {
        if clock.advances_while_polling() && self.hits(task, k, InjectionKind::Stall) {
            std::thread::sleep(self.busy);
        }
    }
}

/// Plants sampled or advanced between two reads of a frame's clock: far
/// less than [`STALL_THRESHOLD`] of work, so a longer gap is a stall.
const GAP_READ_EVERY: usize = 8;

/// Budget of a plant's sample: published this long after the frame start at
/// the latest. A later sample makes its consumers late (it is their
/// upstream in the run's miss attribution).
pub const SAMPLE_BUDGET: Duration = Duration::from_micros(300);

/// Frames buffered per subscriber (the newest are kept when it overflows).
const FRAME_BUFFER: usize = 4;

/// Frames a deployment's gateway buffers per frame it forwards: a gateway
/// thread at normal priority that loses the CPU for up to this many ticks
/// forwards the backlog in order instead of losing it.
pub const GATEWAY_BUFFER: usize = 64;

/// How long a message sat unseen while this thread was looking for it
/// (since `looked_from`, CLOCK_MONOTONIC ns), when that is longer than a
/// stall: the receiver, not the sender, was late. ns.
#[inline]
fn seen_late(sent_ns: u64, looked_from: u64) -> u64 {
    if sent_ns == 0 {
        return 0;
    }
    let lag = monotonic_now_abs().saturating_sub(sent_ns.max(looked_from));
    if lag > STALL_THRESHOLD { lag } else { 0 }
}

/// CLOCK_MONOTONIC ns on a real clock, 0 on the simulated one (lockstep
/// runs stamp nothing with wall time).
fn wall(gc: &GapClock<'_, impl Clock>) -> u64 {
    if gc.advances_while_polling() {
        monotonic_now_abs()
    } else {
        0
    }
}

/// The iceoryx2 QoS of a frame service, from the topology.
pub fn frame_qos(topo: &Topology, f: FrameId) -> IpcQos {
    let q = topo.qos(f);
    IpcQos {
        max_publishers: 1,
        max_subscribers: q.subscribers,
        buffer: FRAME_BUFFER,
        max_buffer: if topo.bridged() {
            GATEWAY_BUFFER
        } else {
            FRAME_BUFFER
        },
        history: 1,
        max_nodes: q.nodes,
    }
}

/// Where a task reads one input from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Src {
    /// Slot of this executor's samples frame (always this tick's).
    Sample(usize),
    /// Slot of this executor's control frame (this tick's or, under
    /// previous-tick exchange, the previous tick's).
    Control(usize),
    /// Entry `held` of the held table, from upstream frame `up`.
    Remote { up: usize, held: usize },
}

/// The last good value of one slot this executor reads from another executor.
#[derive(Debug, Clone, Copy)]
struct Held {
    /// Writer of the slot (its code).
    code: u32,
    slot: Slot,
    good: bool,
    /// The newest slot refused for a non-finite value (a plant's safety
    /// layer is told of a refused command of its tick).
    refused: Option<Slot>,
}

/// The held table: every slot this executor reads from other executors,
/// and the counts of what it rejected, per consumer edge.
#[derive(Debug)]
pub(crate) struct Table {
    held: Vec<Held>,
    /// Per held entry: the consumer edges (indices into `edges`) it feeds.
    feeds: Vec<Vec<usize>>,
    /// Per consumer edge (`<consumer> <- <producer>`): rejected or missing.
    pub(crate) edges: Vec<(String, ViolationCounts)>,
    dof: u32,
    /// The fault plan on the receiving side (`armada hil`).
    faults: Option<Box<Faults>>,
}

impl Table {
    /// Validates the wanted slots of one received frame: a good slot
    /// becomes the held value; a bad one is counted on every edge it feeds
    /// and the last good value stays.
    fn apply(&mut self, wanted: &[(usize, usize)], frame_tick: u64, slots: &[Slot]) {
        for &(at, entry) in wanted {
            let Some(s) = slots.get(at) else {
                continue;
            };
            if s.frame != frame_tick || s.tick > frame_tick {
                self.reject(
                    entry,
                    s,
                    Violation::Other("slot does not belong to its frame"),
                );
                continue;
            }
            if s.tick < frame_tick {
                // The writer computed nothing in this frame: nothing new.
                continue;
            }
            if let Some(f) = self.faults.as_mut()
                && f.arrive(entry, s) != Fate::Deliver
            {
                continue;
            }
            self.accept(entry, s);
        }
    }

    /// Applies the slots of `entry` that a planned delay held back and
    /// that are due by the receiver's tick `now`, oldest first.
    fn release(&mut self, entry: usize, now: u64) {
        while let Some(s) = self.faults.as_mut().and_then(|f| f.due(entry, now)) {
            self.accept(entry, &s);
        }
    }

    /// Validates one new slot of `entry`: a good slot becomes the held
    /// value; a bad one is counted on every edge the entry feeds and the
    /// last good value stays.
    fn accept(&mut self, entry: usize, s: &Slot) {
        let h = &self.held[entry];
        let verdict = if h.good && s.tick == h.slot.tick {
            Err(Violation::RepeatedTick(s.tick))
        } else if h.good && s.tick < h.slot.tick {
            Err(Violation::StaleTick {
                expected_at_least: h.slot.tick + 1,
                got: s.tick,
            })
        } else {
            s.check(h.code, self.dof)
        };
        match verdict {
            Ok(()) => {
                self.held[entry].slot = *s;
                self.held[entry].good = true;
            }
            Err(v) => self.reject(entry, s, v),
        }
    }

    fn reject(&mut self, entry: usize, s: &Slot, v: Violation) {
        if matches!(v, Violation::NonFinite { .. }) {
            self.held[entry].refused = Some(*s);
        }
        for &e in &self.feeds[entry] {
            self.edges[e].1.count(&v);
        }
    }

    /// Messages the fault plan dropped on consumer edge `edge`.
    pub(crate) fn dropped(&self, edge: usize) -> u64 {
        let Some(f) = &self.faults else { return 0 };
        (0..self.held.len())
            .filter(|&h| self.feeds[h].contains(&edge))
            .map(|h| f.dropped[h])
            .sum()
    }
}

/// One upstream frame this executor subscribes to.
struct Upstream {
    sub: FrameSubscriber<Slot>,
    /// Newest frame tick applied to the held table.
    tick: Option<u64>,
    /// When that frame was sent, CLOCK_MONOTONIC ns.
    sent_ns: u64,
    /// (slot in the frame, entry in the held table) of every slot read.
    wanted: Vec<(usize, usize)>,
    /// A frame read ahead of the tick asked for, kept for its own tick.
    pending: Vec<Slot>,
    pending_tick: Option<u64>,
    pending_sent: u64,
    /// The command-phase pass that last read the subscriber.
    polled_in: u64,
    /// Whether a task waits, within its deadline, for this frame's tick:
    /// not for a frame another host sends through a gateway
    /// ([`Topology::bridged`]), which takes what has come by then.
    waits: bool,
}

impl Upstream {
    /// [`Upstream::poll`] at most once per command-phase `pass`: the plants
    /// of an executor mostly share one upstream frame, so a pass over N
    /// waiting plants reads the subscriber once, not N times.
    fn poll_in_pass(&mut self, table: &mut Table, t: u64, pass: u64) -> Result<bool, BusError> {
        if self.tick.is_some_and(|x| x >= t) {
            return Ok(true);
        }
        if self.polled_in == pass {
            return Ok(false);
        }
        self.polled_in = pass;
        self.poll(table, t)
    }

    /// Reads frames, oldest first, until one of tick ≥ `t` has been applied
    /// to `table` (a frame newer than `t` is kept for its own tick).
    /// Returns whether frame `t` or a newer one is in.
    fn poll(&mut self, table: &mut Table, t: u64) -> Result<bool, BusError> {
        if self.tick.is_some_and(|x| x >= t) {
            return Ok(true);
        }
        if let Some(pt) = self.pending_tick {
            if pt > t {
                return Ok(false);
            }
            table.apply(&self.wanted, pt, &self.pending);
            self.tick = Some(pt.max(self.tick.unwrap_or(0)));
            self.sent_ns = self.pending_sent;
            self.pending_tick = None;
        }
        loop {
            let Upstream {
                sub,
                tick,
                sent_ns,
                wanted,
                pending,
                pending_tick,
                pending_sent,
                ..
            } = self;
            let got = sub.receive_with(|slots| {
                let frame = slots.first().map_or(0, |s| s.frame);
                let sent = slots.first().map_or(0, |s| s.sent_ns);
                if frame > t {
                    pending.clear();
                    pending.extend_from_slice(slots);
                    *pending_tick = Some(frame);
                    *pending_sent = sent;
                    return true;
                }
                table.apply(wanted, frame, slots);
                if tick.is_none_or(|x| frame >= x) {
                    *tick = Some(frame);
                    *sent_ns = sent;
                }
                frame >= t
            })?;
            match got {
                None => return Ok(false),
                Some(true) => return Ok(self.tick.is_some_and(|x| x >= t)),
                Some(false) => {}
            }
        }
    }
}

/// A plant of this executor.
pub(crate) struct PlantJob<const N: usize> {
    task: PlantTask<N>,
    monitor: TaskId,
    /// The sample's own monitor (`sample/<i>`): wake-up → samples frame sent.
    sample_monitor: TaskId,
    slot: usize,
    command: Src,
    /// The consumer edge of its command (`plant/<i> <- <controller>`).
    edge: usize,
    /// Sender id of its commands (0: the leader, i: agent i).
    sender: u32,
    held: Command,
    /// Whether this tick's command has been taken.
    done: bool,
    /// The safety layer's decision of this tick ([`PlantJob::take`]).
    guarded: Guarded<N>,
}

impl<const N: usize> PlantJob<N> {
    /// Its safety layer started afresh in safe stop and no command held:
    /// its host died (from the next tick on, [`Restart`]).
    fn stop_afresh(&mut self) {
        self.task.stop_afresh();
        self.held = Command {
            tick: 0,
            sender: self.sender,
            dof: N as u32,
            ..Default::default()
        };
    }

    /// Holds `self.held` over the tick through the safety layer and
    /// records the row's plant part, then advances the arm and checks it:
    /// [`PlantJob::take`], [`PlantTask::advance`], [`PlantJob::check`].
    fn apply_and_record(
        &mut self,
        k: u64,
        taken: Option<u64>,
        records: &impl Sink,
    ) -> Result<Guarded<N>, PlantError> {
        self.take(k, taken, records);
        self.task.advance();
        self.check(k)
    }

    /// The safety layer's decision of tick `k` for `self.held`, kept until
    /// the arm has moved ([`Frames::advance_plants`]), and the row's plant
    /// part recorded. `taken`: the tick of the command taken in this tick,
    /// `None` when none came (the last one is held).
    #[inline(always)]
    fn take(&mut self, k: u64, taken: Option<u64>, records: &impl Sink) {
        let mut applied = self.task.guard(k, taken.is_some(), &self.held);
        if let Some(c) = taken {
            applied.flags = applied.flags.with_command_lag(k.saturating_sub(c));
        }
        if records.enabled() {
            let m = self.task.measure(k);
            records.record(Record::Plant {
                tick: k,
                arm: self.task.id,
                q: m.q,
                dq: m.dq,
                tau: pack(&applied.tau),
                flags: applied.flags,
            });
        }
        self.guarded = applied;
    }

    /// After the arm moved over tick `k`: an error if it diverged or its
    /// safe stop lasted too long, else what its safety layer decided.
    #[inline]
    fn check(&self, k: u64) -> Result<Guarded<N>, PlantError> {
        self.task.check_finite(k)?;
        self.task.check_safe_stop(k)?;
        Ok(self.guarded)
    }
}

enum Role<const N: usize> {
    Leader,
    Agent(Box<AgentTask<N>>),
}

/// A controller (leader or agent) of this executor.
struct ControlJob<const N: usize> {
    role: Role<N>,
    name: TaskName,
    monitor: TaskId,
    slot: usize,
    /// Its plant's sample.
    meas: (Src, usize),
    /// The leader's state (pinned agents), with its edge.
    leader: Option<(Src, usize)>,
    /// In-neighbours' states, with their edges, in the controller's order.
    neighbours: Vec<(Src, usize)>,
    inputs: Vec<NeighbourState>,
    /// The leader's state as used (pinned agents), valid in a tick whose
    /// [`AgentInputs::leader`] is true.
    leader_in: LeaderState,
    /// The last outputs, recorded again on a tick the agent could not compute.
    last: Record,
    /// Its estimator snapshot's slots in [`Frames::snapshots`], when the
    /// run asks for snapshots.
    snapshot: Option<std::ops::Range<usize>>,
}

impl<const N: usize> ControlJob<N> {
    fn task_ref(&self) -> TaskRef {
        match &self.role {
            Role::Leader => TaskRef::Leader,
            Role::Agent(a) => TaskRef::Agent(a.id),
        }
    }
}

/// Why an executor stopped before its last tick.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Plant(#[from] PlantError),
    #[error("set-up: {0}")]
    Setup(String),
    #[error("another executor failed to start")]
    Aborted,
}

/// Everything one executor runs, built before the start barrier: its
/// tasks, its own frames, its upstream frames and the held table.
pub struct Frames<const N: usize> {
    pub(crate) plants: Vec<PlantJob<N>>,
    controls: Vec<ControlJob<N>>,
    samples: Vec<Slot>,
    /// Per sample slot: the sines and cosines of its `q` when that is its
    /// plant's state as the plant keeps them (no sensor model between), so
    /// its controller need not compute them again.
    sample_trig: Vec<Option<JointTrig<N>>>,
    control: Vec<Slot>,
    /// The control frame of the previous tick (previous-tick exchange).
    control_prev: Vec<Slot>,
    /// The control frame's estimator snapshots, after `control` (see
    /// [`Topology::with_estimator_snapshots`]).
    snapshots: Vec<Slot>,
    /// Controllers that computed in this frame, with the stall total when
    /// they had their inputs (their output takes effect when the control
    /// frame is sent).
    computed: Vec<(TaskId, u64)>,
    /// The plants in the order they took this tick's command (their arms
    /// move after the last one took it, [`Frames::advance_plants`]).
    taken: Vec<usize>,
    exchange: armada_agents::ExchangePolicy,
    samples_out: Option<FramePublisher<Slot>>,
    control_out: Option<FramePublisher<Slot>>,
    upstream: Vec<Upstream>,
    pub(crate) table: Table,
    /// Monitor names, typed, by monitor id.
    pub(crate) names: Vec<TaskName>,
    /// The recorded data flow this executor follows (a replay), if any.
    replay: Option<Feed>,
    /// The plant host's hardware emulation (`armada hil`), if any.
    hardware: Option<Box<Hardware<N>>>,
    /// Passes of the command phase so far (see [`Upstream::poll_in_pass`]).
    pass: u64,
}

impl<const N: usize> std::fmt::Debug for Frames<N> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Frames")
            .field("plants", &self.plants.len())
            .field("controls", &self.controls.len())
            .field("upstream", &self.upstream.len())
            .field("held", &self.table.held.len())
            .finish_non_exhaustive()
    }
}

impl<const N: usize> Frames<N> {
    /// Follows the recorded data flow `feed` instead of the arrivals (a
    /// replay, on one executor that holds every task).
    pub fn follow(&mut self, feed: Feed) {
        self.replay = Some(feed);
    }

    /// The replay's feed, if following one.
    pub fn feed_mut(&mut self) -> Option<&mut Feed> {
        self.replay.as_mut()
    }

    /// The number of control slots (tasks computing a control output).
    pub fn control_slots(&self) -> usize {
        self.controls.len()
    }

    /// Runs this executor's plants as emulated hardware (the `armada hil`
    /// plant host): sensors on the samples, and commands taken at the
    /// start of each tick without waiting.
    pub fn emulate_hardware(&mut self, hardware: Hardware<N>) {
        self.hardware = Some(Box::new(hardware));
    }

    /// The hardware's report, with each plant's rejected commands.
    pub fn hardware_report(&mut self) -> Option<HardwareReport> {
        let h = self.hardware.take()?;
        let rejected: Vec<u64> = self
            .plants
            .iter()
            .map(|p| self.table.edges[p.edge].1.rejected())
            .collect();
        Some(h.report(&rejected))
    }

    /// Applies `plan`'s drops, delays and leader loss to what this
    /// executor receives (`armada hil`; its controller is agent `to`, 0
    /// for the leader).
    pub fn receive_through(&mut self, plan: crate::hil::fault::FaultPlan, to: u32) {
        let from = self
            .table
            .held
            .iter()
            .map(|h| match h.code >> 24 {
                2 => Some(0),
                3 => Some(h.code & 0x00ff_ffff),
                _ => None,
            })
            .collect();
        self.table.faults = Some(Box::new(Faults::new(plan, to, from)));
    }

    /// Per consumer edge: its name, what it rejected or missed, and what
    /// the fault plan dropped on it.
    pub fn edge_counts(&self) -> impl Iterator<Item = (&str, &ViolationCounts, u64)> + '_ {
        self.table
            .edges
            .iter()
            .enumerate()
            .map(|(i, (name, c))| (name.as_str(), c, self.table.dropped(i)))
    }

    /// The agents of this executor.
    pub fn agents(&self) -> impl Iterator<Item = &AgentTask<N>> + '_ {
        self.controls.iter().filter_map(|c| match &c.role {
            Role::Agent(a) => Some(a.as_ref()),
            Role::Leader => None,
        })
    }

    /// The agents of this executor, to change (e.g. resume one from a snapshot).
    pub fn agents_mut(&mut self) -> impl Iterator<Item = &mut AgentTask<N>> + '_ {
        self.controls.iter_mut().filter_map(|c| match &mut c.role {
            Role::Agent(a) => Some(a.as_mut()),
            Role::Leader => None,
        })
    }

    /// The tick controller `c`'s slot was last computed in, if ever.
    pub fn computed_tick(&self, c: usize) -> Option<u64> {
        self.control.get(c).filter(|s| s.dof != 0).map(|s| s.tick)
    }

    /// Waits (bounded by `until`, executor clock ns) until the sample of
    /// controller 0's plant of a tick ≥ `want` has come, then takes every
    /// frame that has come with it. Returns the tick of the newest valid
    /// sample if it is ≥ `want`: the tick to compute. A controller that
    /// follows its plant's samples (`armada hil`) starts its frames so.
    pub fn await_sample(
        &mut self,
        want: u64,
        until: u64,
        gc: &GapClock<'_, impl Clock>,
    ) -> Result<Option<u64>, BusError> {
        let Some(&ControlJob { meas: (src, _), .. }) = self.controls.first() else {
            return Ok(None);
        };
        let Src::Remote { up, held } = src else {
            return Ok(None);
        };
        let start = gc.now();
        loop {
            if self.upstream[up].poll(&mut self.table, want)? {
                break;
            }
            let now = gc.now();
            if now >= until {
                break;
            }
            if now - start < WAIT_SPIN_NS {
                std::hint::spin_loop();
            } else {
                gc.pause((until - now).min(WAIT_NAP_NS));
            }
        }
        // After a stall several samples may wait: the newest counts.
        self.upstream[up].poll(&mut self.table, u64::MAX)?;
        let h = &self.table.held[held];
        Ok((h.good && h.slot.tick >= want).then_some(h.slot.tick))
    }

    /// Connects every port of this executor to the peers that exist now.
    /// Call once every executor of the run has created its ports and before
    /// tick 0: iceoryx2 otherwise connects inside the first send and
    /// receive, creating and mapping shared memory in a tick.
    pub fn connect(&self) -> Result<(), BusError> {
        for out in [&self.samples_out, &self.control_out].into_iter().flatten() {
            out.connect()?;
        }
        for u in &self.upstream {
            u.sub.connect()?;
        }
        Ok(())
    }

    /// Puts the tasks' state back into `system` (after a lockstep run).
    pub fn restore_into(self, system: &mut System<N>) {
        for p in self.plants {
            let i = p.task.id as usize;
            system.plants[i] = p.task;
        }
        for c in self.controls {
            if let Role::Agent(a) = c.role {
                let i = a.id as usize - 1;
                system.agents[i] = *a;
            }
        }
    }
}

/// What the executor of a deployment host that died starts again from:
/// each plant's last record and each agent's last estimator snapshot, as
/// the host's run before kept them, and the tick it starts at.
#[derive(Debug, Clone, Default)]
pub struct Restart {
    /// The first tick the executor runs.
    pub first_tick: u64,
    pub plants: Vec<PlantLast>,
    pub snapshots: Vec<EstimatorSnapshot>,
}

/// A plant's last record: its state sampled at tick `tick` and the torque
/// held over that tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantLast {
    pub arm: u32,
    pub tick: u64,
    pub q: Joints,
    pub dq: Joints,
    pub tau: Joints,
}

impl<const N: usize> Frames<N> {
    /// Starts this executor's tasks again as `r` says, before its first
    /// tick: each plant's arm where its last record left it, advanced
    /// over that tick, and then in safe stop (its drive held it) tick by
    /// tick up to `r.first_tick`, each tick recorded; each agent from its
    /// snapshot (from the scenario's initial estimate without one), having
    /// received nothing yet. A replay does the same from the same records
    /// ([`crate::replay::Feed::with_restarts`]).
    pub fn restart(&mut self, r: &Restart, records: &impl Sink) -> Result<(), String> {
        for p in &mut self.plants {
            let arm = p.task.id;
            let last = r
                .plants
                .iter()
                .find(|l| l.arm == arm)
                .ok_or_else(|| format!("plant {arm}: the run before has no record of it"))?;
            if last.tick >= r.first_tick {
                return Err(format!(
                    "plant {arm}: its last record (tick {}) is not before tick {}",
                    last.tick, r.first_tick
                ));
            }
            p.task.restart_from(&last.q, &last.dq, &last.tau);
            p.stop_afresh();
            for k in last.tick + 1..r.first_tick {
                p.apply_and_record(k, None, records)
                    .map_err(|e| e.to_string())?;
            }
        }
        for a in self.agents_mut() {
            let me = a.id;
            if let Some(snap) = r.snapshots.iter().find(|s| s.sender == me) {
                snap.validate(&Expect::new(me, 0).with_dof(N as u32))
                    .map_err(|v| format!("agent {me}'s estimator snapshot: {v}"))?;
                a.resume_from(snap.tick, snap.state::<N>());
            }
        }
        Ok(())
    }
}

/// Set-up bookkeeping: the held table and the upstream frames as they are
/// discovered from the tasks' inputs.
struct Wiring<'t> {
    topo: &'t Topology,
    me: ExecutorId,
    frames: Vec<FrameId>,
    wanted: Vec<Vec<(usize, usize)>>,
    table: Table,
}

impl Wiring<'_> {
    /// Where `consumer` reads `producer`'s output, and the new edge's index.
    fn source(&mut self, consumer: TaskName, producer: TaskRef) -> (Src, usize) {
        let edge = self.table.edges.len();
        self.table.edges.push((
            format!("{consumer} <- {}", TaskName::of(producer)),
            ViolationCounts::default(),
        ));
        let loc = self.topo.location(producer);
        if loc.executor == self.me {
            let src = match loc.port {
                Port::Samples => Src::Sample(loc.slot),
                Port::Control => Src::Control(loc.slot),
            };
            return (src, edge);
        }
        let f = FrameId {
            executor: loc.executor,
            port: loc.port,
        };
        let up = match self.frames.iter().position(|x| *x == f) {
            Some(u) => u,
            None => {
                self.frames.push(f);
                self.wanted.push(Vec::new());
                self.frames.len() - 1
            }
        };
        let held = match self.wanted[up].iter().find(|(s, _)| *s == loc.slot) {
            Some(&(_, h)) => h,
            None => {
                self.table.held.push(Held {
                    code: producer.code(),
                    slot: Slot::default(),
                    good: false,
                    refused: None,
                });
                self.table.feeds.push(Vec::new());
                let h = self.table.held.len() - 1;
                self.wanted[up].push((loc.slot, h));
                h
            }
        };
        self.table.feeds[held].push(edge);
        (Src::Remote { up, held }, edge)
    }
}

/// Builds executor `me` of `topo`: its tasks from `system` and, on `bus`,
/// a publisher for each of its frames that another executor reads and a
/// subscriber for each frame it reads. Without a bus (a lockstep run of
/// one executor) there must be no such frame.
pub fn build<const N: usize>(
    system: &System<N>,
    topo: &Topology,
    me: ExecutorId,
    bus: Option<&IpcBus>,
) -> Result<Frames<N>, FrameError> {
    let dof = N as u32;
    let mut w = Wiring {
        topo,
        me,
        frames: Vec::new(),
        wanted: Vec::new(),
        table: Table {
            held: Vec::new(),
            feeds: Vec::new(),
            edges: Vec::new(),
            dof,
            faults: None,
        },
    };
    let mut names = Vec::new();
    let mut plants = Vec::new();
    for (slot, &i) in topo.plants(me).iter().enumerate() {
        let controller = if i == 0 {
            TaskRef::Leader
        } else {
            TaskRef::Agent(i)
        };
        let me_name = TaskName::of(TaskRef::Plant(i));
        let (command, edge) = w.source(me_name, controller);
        names.push(me_name);
        names.push(TaskName::sample(i));
        plants.push(PlantJob {
            task: system.plants[i as usize].clone(),
            monitor: names.len() - 2,
            sample_monitor: names.len() - 1,
            slot,
            command,
            edge,
            sender: i,
            held: Command {
                tick: 0,
                sender: i,
                dof,
                ..Default::default()
            },
            done: false,
            guarded: Guarded {
                tau: armada_plant::math::Vector::zeros(),
                flags: Default::default(),
                event: None,
            },
        });
    }
    let mut controls = Vec::new();
    for (slot, &t) in topo.controls(me).iter().enumerate() {
        let name = TaskName::of(t);
        names.push(name);
        let monitor = names.len() - 1;
        let (role, arm) = match t {
            TaskRef::Agent(i) => (
                Role::Agent(Box::new(system.agents[i as usize - 1].clone())),
                i,
            ),
            _ => (Role::Leader, 0),
        };
        let meas = w.source(name, TaskRef::Plant(arm));
        let (leader, neighbours) = match &role {
            Role::Agent(a) => (
                a.pinned().then(|| w.source(name, TaskRef::Leader)),
                a.neighbours()
                    .iter()
                    .map(|&j| w.source(name, TaskRef::Agent(j)))
                    .collect::<Vec<_>>(),
            ),
            Role::Leader => (None, Vec::new()),
        };
        controls.push(ControlJob {
            inputs: vec![NeighbourState::default(); neighbours.len()],
            leader_in: LeaderState::default(),
            role,
            name,
            monitor,
            slot,
            meas,
            leader,
            neighbours,
            last: Record::agent_not_computed(arm),
            snapshot: match t {
                TaskRef::Agent(i) => topo
                    .snapshot_at(i)
                    .map(|r| r.start - topo.controls(me).len()..r.end - topo.controls(me).len()),
                _ => None,
            },
        });
    }
    let no_bus = || FrameError::Setup("a frame crosses executors but there is no bus".into());
    let publisher = |port: Port| -> Result<Option<FramePublisher<Slot>>, FrameError> {
        let f = FrameId { executor: me, port };
        if !topo.published(f) {
            return Ok(None);
        }
        let bus = bus.ok_or_else(no_bus)?;
        Ok(Some(bus.frame_publisher(
            &f.service(),
            &frame_qos(topo, f),
            topo.slots(f),
        )?))
    };
    let samples_out = publisher(Port::Samples)?;
    let control_out = publisher(Port::Control)?;
    let snapshot_slots = topo.slots(FrameId {
        executor: me,
        port: Port::Control,
    }) - controls.len();
    let mut upstream = Vec::new();
    for (f, wanted) in w.frames.iter().zip(w.wanted) {
        let sub = bus
            .ok_or_else(no_bus)?
            .frame_subscriber(&f.service(), &frame_qos(topo, *f))?;
        upstream.push(Upstream {
            sub,
            tick: None,
            sent_ns: 0,
            wanted,
            pending: Vec::with_capacity(topo.slots(*f)),
            pending_tick: None,
            pending_sent: 0,
            polled_in: 0,
            waits: !topo.bridged(),
        });
    }
    let empty = Slot::default();
    Ok(Frames {
        samples: vec![empty; plants.len()],
        sample_trig: vec![None; plants.len()],
        control: vec![empty; controls.len()],
        control_prev: vec![empty; controls.len()],
        snapshots: vec![empty; snapshot_slots],
        computed: Vec::with_capacity(controls.len()),
        taken: Vec::with_capacity(plants.len()),
        exchange: topo.exchange(),
        plants,
        controls,
        samples_out,
        control_out,
        upstream,
        table: w.table,
        names,
        replay: None,
        hardware: None,
        pass: 0,
    })
}

/// A plant's command of a tick, as far as it is known.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Arrival {
    /// Its frame has not come yet.
    Pending,
    /// The command came, and is now the plant's `held` one: its tick and
    /// when it reached the plant (executor clock, ns).
    In(u64, u64),
    /// Its frame came without it (the controller computed nothing).
    Absent,
}

/// One input as made available for a tick.
#[derive(Debug, Clone, Copy)]
struct Got {
    /// Whether the value is the one of the tick asked for.
    fresh: bool,
    /// When it was sent (0 for a local slot).
    sent_ns: u64,
}

/// What an agent's inputs of one tick came to ([`Frames::agent_inputs`]).
struct AgentInputs {
    fresh: bool,
    stale: bool,
    /// An input is older than `safety.input_loss_ms` (or none came for
    /// that long since tick 0): the agent withholds its command.
    lost: bool,
    lag: u64,
    /// Whether the leader's state of this tick is in the job's `leader_in`.
    leader: bool,
}

/// A controller's [`Record::Flow`]s of one tick, filled input by input
/// (several records when it has more than [`FLOW_AGES`] inputs).
struct FlowOut {
    tick: u64,
    task: TaskName,
    computed: bool,
    offset: u16,
    n: u16,
    ages: [u16; FLOW_AGES],
}

impl FlowOut {
    fn new(tick: u64, task: TaskName, computed: bool) -> Self {
        Self {
            tick,
            task,
            computed,
            offset: 0,
            n: 0,
            ages: [0; FLOW_AGES],
        }
    }

    fn push(&mut self, age: u16, records: &impl Sink) {
        if usize::from(self.n) == FLOW_AGES {
            self.send(records);
        }
        self.ages[usize::from(self.n)] = age;
        self.n += 1;
    }

    fn send(&mut self, records: &impl Sink) {
        if records.flows() {
            records.record(Record::Flow {
                tick: self.tick,
                task: self.task,
                computed: self.computed,
                offset: self.offset,
                n: self.n,
                ages: self.ages,
            });
        }
        self.offset += self.n;
        self.n = 0;
    }

    fn finish(mut self, records: &impl Sink) {
        self.send(records);
    }
}

/// Where an executor's records go: the telemetry queue to the writer
/// thread in real time, the recorder itself in lockstep.
pub trait Sink {
    /// Hands over one record; never blocks.
    fn record(&self, r: Record);

    /// Whether records are kept at all (a lockstep run without a recorder
    /// builds none). The same for the whole run: tasks skip state that
    /// only feeds records when it is false.
    fn enabled(&self) -> bool {
        true
    }

    /// Whether [`Record::Flow`]s are kept (`dataflow.bin`); never without
    /// [`Sink::enabled`].
    fn flows(&self) -> bool {
        self.enabled()
    }

    /// Whether agents' estimator snapshots are kept ([`Record::Snapshot`],
    /// after every tick an agent computed): a deployment's host keeps them
    /// to start again from them.
    fn snapshots(&self) -> bool {
        false
    }

    /// The executor sent its control frame of tick `k` (after the records
    /// of its controllers of that tick).
    fn sent(&self, _k: u64) {}
}

/// A record that does not fit is dropped and its tick kept, if it is the
/// least so far: every record of an earlier tick reached the writer, which
/// is how far a replay can go ([`crate::replay`]).
impl Sink for TelemetrySender<Record> {
    fn record(&self, r: Record) {
        self.try_send_keyed(r, r.tick());
    }
}

/// A deployment host's records: a [`TelemetrySender`] that also keeps the
/// agents' estimator snapshots ([`Sink::snapshots`]) and marks each control
/// frame sent ([`Record::Sent`]), so that the host can start again from
/// them and its frames leave it only once recorded
/// ([`crate::deploy::gateway::Written`]).
#[derive(Debug)]
pub struct HostRecords<'a>(pub &'a TelemetrySender<Record>);

impl Sink for HostRecords<'_> {
    fn record(&self, r: Record) {
        self.0.record(r);
    }

    fn snapshots(&self) -> bool {
        true
    }

    fn sent(&self, k: u64) {
        self.0.record(Record::Sent { tick: k });
    }
}

/// Agent `agent`'s estimator state after tick `k` as its
/// [`Record::Snapshot`] parts, into `records`; nothing allocated.
fn record_snapshot<const N: usize>(
    k: u64,
    agent: u32,
    st: &armada_agents::estimator::EstimatorState<N>,
    records: &impl Sink,
) {
    let parts = crate::record::snapshot_parts(N);
    let mut values = crate::messages::snapshot_values(st);
    for part in 0..parts {
        let mut reals = [[0.0; MAX_DOF]; 3];
        for x in reals.iter_mut().flatten() {
            *x = values.next().unwrap_or(0.0);
        }
        records.record(Record::Snapshot {
            tick: k,
            agent,
            dof: N as u8,
            part: part as u8,
            parts: parts as u8,
            reals,
        });
    }
}

/// A frame's per-tick context shared by the phases.
#[allow(missing_debug_implementations)]
pub struct Tick<'a, 'c, C, S> {
    pub k: u64,
    /// The executor's clock, noticing if this thread stops running.
    pub gc: &'a GapClock<'c, C>,
    /// Test hook: a deliberate overrun.
    pub inject: Option<Injection>,
    pub records: &'a S,
    /// Ticks on which an input was not fresh (held value used).
    pub held_inputs: &'a mut u64,
    /// Inputs are waited for until this (executor clock ns) at the latest;
    /// `None`: until the task's deadline.
    pub inputs_until: Option<u64>,
}

impl<const N: usize> Frames<N> {
    /// The value input `src` holds for tick `t` of frame `k`: the slot
    /// written in this frame (or, under a lag, the previous one), or the
    /// last good slot of a remote producer; `None` if there never was one.
    #[inline]
    fn value(&self, src: Src, k: u64, t: u64) -> Option<&Slot> {
        match src {
            Src::Sample(i) => Some(&self.samples[i]),
            Src::Control(i) => {
                let s = if t < k {
                    &self.control_prev[i]
                } else {
                    &self.control[i]
                };
                (s.dof != 0).then_some(s)
            }
            Src::Remote { held, .. } => {
                let h = &self.table.held[held];
                h.good.then_some(&h.slot)
            }
        }
    }

    /// The value input `n` of controller `c` uses in frame `k` when it asks
    /// for tick `nt`: [`Frames::value`], or in a replay the output of the
    /// tick the recording names (kept in `replayed`). Read in place, not
    /// copied.
    fn input<'s>(
        &'s mut self,
        replayed: &'s mut Option<Slot>,
        c: usize,
        n: usize,
        src: Src,
        k: u64,
        nt: u64,
    ) -> Option<&'s Slot> {
        match (self.replay.as_mut(), src) {
            (Some(f), Src::Control(i)) => {
                *replayed = f.input(k, self.controls[c].name, n, i, nt);
                replayed.as_ref()
            }
            _ => self.value(src, k, nt),
        }
    }

    /// Makes input `src` of tick `t` available, waiting (bounded by
    /// `until`) for a remote one; counts it missing on `edge` if it is not
    /// fresh. Read it with [`Frames::value`].
    ///
    /// Inlined: the frame's own slots (every input in lockstep) need only
    /// the freshness check; the remote wait is [`Frames::wait_remote`].
    #[inline(always)]
    fn fetch(
        &mut self,
        src: Src,
        edge: usize,
        k: u64,
        t: u64,
        until: u64,
        gc: &GapClock<'_, impl Clock>,
    ) -> Result<Got, BusError> {
        let sent_ns = match src {
            Src::Remote { up, held } => self.wait_remote(up, held, k, t, until, gc)?,
            Src::Sample(_) | Src::Control(_) => 0,
        };
        let fresh = self.value(src, k, t).is_some_and(|s| s.tick == t);
        if !fresh {
            self.table.edges[edge].1.missing += 1;
        }
        Ok(Got { fresh, sent_ns })
    }

    /// [`Frames::fetch`] of upstream `up`'s frame (held entry `held`) for
    /// tick `t`: polls until it came or `until`; returns when it was sent.
    #[inline(never)]
    fn wait_remote(
        &mut self,
        up: usize,
        held: usize,
        k: u64,
        t: u64,
        until: u64,
        gc: &GapClock<'_, impl Clock>,
    ) -> Result<u64, BusError> {
        if self.table.faults.is_some() {
            self.table.release(held, k);
        }
        let start = gc.now();
        loop {
            if self.upstream[up].poll(&mut self.table, t)? || !self.upstream[up].waits {
                break;
            }
            let now = gc.now();
            if now >= until || !gc.advances_while_polling() {
                break;
            }
            if now - start < WAIT_SPIN_NS {
                std::hint::spin_loop();
            } else {
                gc.pause((until - now).min(WAIT_NAP_NS));
            }
        }
        Ok(self.upstream[up].sent_ns)
    }

    /// Phase 1: every plant samples at t_k; the samples frame goes out.
    pub fn sample_phase<C: Clock, S: Sink>(
        &mut self,
        ctx: &mut impl Stamps,
        t: &Tick<'_, '_, C, S>,
    ) -> Result<(), BusError> {
        for (i, p) in self.plants.iter_mut().enumerate() {
            ctx.begin(p.monitor);
            ctx.begin(p.sample_monitor);
            let code = TaskRef::Plant(p.task.id).code();
            match self.hardware.as_mut() {
                None => {
                    p.task.write_sample(t.k, code, &mut self.samples[p.slot]);
                    self.sample_trig[p.slot] = p.task.arm().joint_trig().copied();
                }
                Some(h) => {
                    let m = h.read(i, p.task.id, t.k, &p.task.measure(t.k));
                    self.samples[p.slot] = Slot::sample(code, &m);
                    self.sample_trig[p.slot] = None;
                }
            }
            // A read every few steps: a stall of this thread shows as a
            // gap (the steps between two reads are far shorter than one).
            if i % GAP_READ_EVERY == GAP_READ_EVERY - 1 {
                t.gc.now();
            }
        }
        if let Some(out) = self.samples_out.as_mut() {
            let now = wall(t.gc);
            let samples = &self.samples;
            out.send_from_fn(|i| Slot {
                sent_ns: now,
                frame: t.k,
                ..samples[i]
            })?;
        }
        let (sent_at, stalled) = t.gc.read();
        for p in &self.plants {
            ctx.note_stall(p.sample_monitor, stalled);
            ctx.end_at(p.sample_monitor, sent_at);
        }
        Ok(())
    }
}

impl<const N: usize> Frames<N> {
    /// Phase 2: the leader and agents in order; the control frame goes out.
    pub fn control_phase<C: Clock, S: Sink>(
        &mut self,
        ctx: &mut impl Stamps,
        t: &mut Tick<'_, '_, C, S>,
        system: &System<N>,
    ) -> Result<(), BusError> {
        let k = t.k;
        if self.exchange == armada_agents::ExchangePolicy::PreviousTick {
            self.control_prev.copy_from_slice(&self.control);
        }
        for c in 0..self.controls.len() {
            self.control_one(c, ctx, t, system)?;
        }
        if let Some(out) = self.control_out.as_mut() {
            let now = wall(t.gc);
            let (control, snapshots) = (&self.control, &self.snapshots);
            out.send_from_fn(|i| Slot {
                sent_ns: now,
                frame: k,
                ..control
                    .get(i)
                    .copied()
                    .unwrap_or_else(|| snapshots[i - control.len()])
            })?;
        }
        // Also without a publisher (nothing reads this frame): the mark is
        // what lets a deployment host's writer know its records are whole.
        t.records.sent(k);
        // A controller's output takes effect when its frame is sent: every
        // stall from the moment it had its inputs to the send delayed it
        // (its own computing, the controllers after it, the send).
        let (sent_at, stalled) = t.gc.read();
        for &(m, from) in &self.computed {
            ctx.note_stall(m, stalled - from);
            ctx.end_at(m, sent_at);
        }
        self.computed.clear();
        Ok(())
    }

    /// Controller `c`'s part of the control phase: its sample, its inputs,
    /// its step, its slot.
    fn control_one<C: Clock, S: Sink>(
        &mut self,
        c: usize,
        ctx: &mut impl Stamps,
        t: &mut Tick<'_, '_, C, S>,
        system: &System<N>,
    ) -> Result<(), BusError> {
        let (k, dof) = (t.k, N as u32);
        let (monitor, meas, slot, name) = {
            let j = &self.controls[c];
            (j.monitor, j.meas, j.slot, j.name)
        };
        if let Some(inj) = &t.inject {
            inj.stall(self.controls[c].task_ref(), k, t.gc);
        }
        ctx.begin(monitor);
        let looked_from = wall(t.gc);
        let until = t
            .inputs_until
            .map_or(ctx.deadline(monitor), |u| u.min(ctx.deadline(monitor)));
        // Every stall of this thread since the frame woke, up to now: it
        // delayed this task whatever its inputs do (a stall of a few ms
        // before the wait also lets newer frames overwrite the one it needs).
        let stalled_before = t.gc.stalled();
        let m = self.fetch(meas.0, meas.1, k, k, until, t.gc)?;
        let arm = match self.controls[c].role {
            Role::Leader => 0,
            Role::Agent(ref a) => a.id,
        };
        let computed = match self.replay.as_mut() {
            Some(f) => f.computed(k, name),
            None => m.fresh,
        };
        if computed {
            self.resume(c, k, system);
        }
        let sample = self.value(meas.0, k, k).map(|s| s.measurement(arm));
        let trig = match meas.0 {
            Src::Sample(i) => self.sample_trig[i],
            Src::Control(_) | Src::Remote { .. } => None,
        };
        let Some(sample) = sample.filter(|_| computed) else {
            self.without_sample(c, ctx, t);
            return Ok(());
        };
        let lag = seen_late(m.sent_ns, looked_from);
        if matches!(self.controls[c].role, Role::Leader) {
            self.leader_step(c, &sample, trig.as_ref(), lag, ctx, t, system);
            return Ok(());
        }
        // Agent i's bounds, input by input in the recorded order.
        let i = (self.controls[c].name.id as usize).wrapping_sub(1);
        let bounds = system.input_bounds.get(i).map_or(&[][..], Vec::as_slice);
        let mut flow = FlowOut::new(k, name, true);
        let ins = self.agent_inputs(c, until, looked_from, lag, t, bounds, &mut flow)?;
        if !ins.fresh {
            *t.held_inputs += 1;
        }
        ctx.inputs_ready(monitor);
        if ins.lost {
            self.withhold(c, flow, ctx, t);
            return Ok(());
        }
        let stalled_waiting = t.gc.stalled();
        let job = &mut self.controls[c];
        let Role::Agent(task) = &mut job.role else {
            return Ok(());
        };
        let me = task.id;
        let (command, state, out) = task.step(
            &sample,
            trig.as_ref(),
            ins.leader.then_some(&job.leader_in),
            &job.inputs,
            !ins.stale,
        );
        if let Some(inj) = &t.inject {
            inj.apply(TaskRef::Agent(me), k, t.gc);
        }
        flow.finish(t.records);
        self.control[slot].set_control(
            TaskRef::Agent(me).code(),
            k,
            dof,
            &state.q,
            &state.dq,
            &state.tau_c,
            &command.tau,
        );
        if let Some(f) = self.replay.as_mut() {
            f.keep(slot, &self.control[slot]);
        }
        // Stalls while waiting count only if the inputs came (else the
        // producer decides); stalls before the wait and while computing
        // always count.
        let stalled = t.gc.stalled();
        let own = if ins.fresh {
            stalled + ins.lag
        } else {
            stalled_before + (stalled - stalled_waiting)
        };
        ctx.note_stall(monitor, own);
        self.computed.push((monitor, stalled_waiting));
        // `last` only feeds records: a sink that keeps none (for the
        // whole run) needs neither.
        if t.records.enabled() {
            job.last = Record::Agent {
                tick: k,
                agent: me,
                tau_c: pack(&out.tau_c),
                theta: pack(&out.theta),
                e_a: pack(&out.e_a),
                frozen: ins.stale,
                withheld: false,
                held: 0,
            };
            t.records.record(job.last);
            if t.records.snapshots() {
                record_snapshot(k, me, task.controller().estimator().state(), t.records);
            }
        }
        if let Some(r) = &job.snapshot {
            let st = task.controller().estimator().state();
            EstimatorSnapshot::write_slots(k, me, st, &mut self.snapshots[r.clone()]);
        }
        if let Some(f) = self.replay.as_mut() {
            f.offer_snapshot(me, k, || {
                EstimatorSnapshot::capture(k, me, task.controller().estimator().state())
            });
        }
        Ok(())
    }

    /// Controller `c` has no sample of tick `t.k` (or, in a replay, its
    /// process did not compute that tick): no output this tick, and the
    /// plant holds the last command. Its producer explains that, unless
    /// this thread itself lost the CPU since the frame woke (before or
    /// while it waited): that stall is the evidence, weighed against the
    /// lateness.
    fn without_sample<C: Clock, S: Sink>(
        &mut self,
        c: usize,
        ctx: &mut impl Stamps,
        t: &mut Tick<'_, '_, C, S>,
    ) {
        let (monitor, name) = (self.controls[c].monitor, self.controls[c].name);
        FlowOut::new(t.k, name, false).finish(t.records);
        *t.held_inputs += 1;
        ctx.inputs_ready(monitor);
        let (at, stalled) = t.gc.read();
        ctx.note_stall(monitor, stalled);
        ctx.end_at(monitor, at);
        if matches!(self.controls[c].role, Role::Agent(_)) && t.records.enabled() {
            t.records.record(self.controls[c].last.at_tick(t.k));
        }
    }

    /// The leader (controller `c`): its torque of tick `t.k` from
    /// `sample`, into its slot.
    #[allow(clippy::too_many_arguments)]
    fn leader_step<C: Clock, S: Sink>(
        &mut self,
        c: usize,
        sample: &Measurement,
        trig: Option<&JointTrig<N>>,
        lag: u64,
        ctx: &mut impl Stamps,
        t: &mut Tick<'_, '_, C, S>,
        system: &System<N>,
    ) {
        let (k, dof) = (t.k, N as u32);
        let (monitor, slot, name) = {
            let j = &self.controls[c];
            (j.monitor, j.slot, j.name)
        };
        ctx.inputs_ready(monitor);
        let computing_from = t.gc.stalled();
        let tau = system.leader.torque(sample, trig);
        if let Some(inj) = &t.inject {
            inj.apply(TaskRef::Leader, k, t.gc);
        }
        self.control[slot].set_control(
            TaskRef::Leader.code(),
            k,
            dof,
            &sample.q,
            &sample.dq,
            &[0.0; MAX_DOF],
            &tau,
        );
        ctx.note_stall(monitor, t.gc.stalled() + lag);
        self.computed.push((monitor, computing_from));
        FlowOut::new(k, name, true).finish(t.records);
        if let Some(f) = self.replay.as_mut() {
            f.keep(slot, &self.control[slot]);
        }
    }

    /// Agent `c` lost an input: no step and no slot, as without a sample,
    /// so the plant's watchdog stops the arm. Decided from the recorded
    /// ages alone, so a replay withholds in the same ticks.
    fn withhold<C: Clock, S: Sink>(
        &mut self,
        c: usize,
        flow: FlowOut,
        ctx: &mut impl Stamps,
        t: &mut Tick<'_, '_, C, S>,
    ) {
        let monitor = self.controls[c].monitor;
        flow.finish(t.records);
        let (at, stalled) = t.gc.read();
        ctx.note_stall(monitor, stalled);
        ctx.end_at(monitor, at);
        if t.records.enabled() {
            let mut r = self.controls[c].last.at_tick(t.k);
            if let Record::Agent {
                frozen, withheld, ..
            } = &mut r
            {
                (*frozen, *withheld) = (true, true);
            }
            t.records.record(r);
        }
    }

    /// Agent `c`'s leader and neighbour inputs of tick `t.k`, each waited
    /// for until `until`: whether all were fresh, whether one is older
    /// than its stale bound `bounds[input].0` (or never came), whether one
    /// is older than its loss bound `bounds[input].1` (counting one that
    /// never came from tick 0), the latest a fresh one was seen (from
    /// `lag`) and whether the leader's state came (kept in the job's
    /// `leader_in`); their ages go to `flow`. Inlined into its one caller.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn agent_inputs<C: Clock, S: Sink>(
        &mut self,
        c: usize,
        until: u64,
        looked_from: u64,
        mut lag: u64,
        t: &Tick<'_, '_, C, S>,
        bounds: &[(u64, u64)],
        flow: &mut FlowOut,
    ) -> Result<AgentInputs, BusError> {
        let k = t.k;
        let mut ins = AgentInputs {
            fresh: true,
            stale: false,
            lost: false,
            lag,
            leader: false,
        };
        let Some(nt) = NeighbourSample::<N>::needed_tick(self.exchange, k) else {
            return Ok(ins);
        };
        // Inputs in the recorded order: the leader (pinned agents), then
        // the in-neighbours.
        let leader = self.controls[c].leader;
        let first = usize::from(leader.is_some());
        let count = first + self.controls[c].neighbours.len();
        for input in 0..count {
            let (src, edge) = match leader {
                Some(l) if input == 0 => l,
                _ => self.controls[c].neighbours[input - first],
            };
            let g = self.fetch(src, edge, k, nt, until, t.gc)?;
            ins.fresh &= g.fresh;
            if nt == k && g.fresh {
                lag = lag.max(seen_late(g.sent_ns, looked_from));
            }
            let mut replayed = None;
            let v = self.input(&mut replayed, c, input, src, k, nt);
            let age = v.map_or(AGE_NEVER, |s| {
                nt.saturating_sub(s.tick).min(u64::from(AGE_MAX)) as u16
            });
            if input < first {
                let state = v.map(Slot::leader_state);
                ins.leader = state.is_some();
                if let Some(state) = state {
                    self.controls[c].leader_in = state;
                }
            } else if let Some(state) = v.map(|v| v.neighbour_state(v.task & 0x00ff_ffff)) {
                self.controls[c].inputs[input - first] = state;
            }
            // Built from the same graph, so always there; a missing bound
            // would count its input as lost, never as fresh.
            let (bound, loss) = bounds.get(input).copied().unwrap_or((0, 0));
            ins.stale |= age == AGE_NEVER || u64::from(age) > bound;
            ins.lost |= crate::record::held_for(age, nt) > loss;
            flow.push(age, t.records);
        }
        ins.lag = lag;
        Ok(ins)
    }

    /// In a replay: controller `c` starts again at tick `k` if its
    /// process did (a new agent, resumed from its snapshot, that has
    /// received nothing yet).
    fn resume(&mut self, c: usize, k: u64, system: &System<N>) {
        let job = &mut self.controls[c];
        let Role::Agent(task) = &mut job.role else {
            return;
        };
        let Some(r) = self.replay.as_ref().and_then(|f| f.resume_at(k, task.id)) else {
            return;
        };
        let i = task.id as usize - 1;
        **task = system.agents[i].clone();
        if let Some(snap) = &r.snapshot {
            task.resume_from(snap.tick, snap.state::<N>());
        }
        for input in &mut job.inputs {
            *input = NeighbourState::default();
        }
        job.last = Record::agent_not_computed(job.name.id);
    }

    /// Plant `p`'s command of tick `k`.
    ///
    /// Inlined for the common case, a command in this executor's own
    /// control frame outside a replay (every plant in lockstep `sim`);
    /// otherwise [`Frames::command_other`].
    #[inline(always)]
    fn command(
        &mut self,
        p: usize,
        k: u64,
        phase_start: u64,
        gc: &GapClock<'_, impl Clock>,
    ) -> Result<Arrival, BusError> {
        if self.replay.is_none()
            && let Src::Control(i) = self.plants[p].command
        {
            let s = &self.control[i];
            return Ok(if s.dof != 0 && s.tick == k {
                self.plants[p].held = s.command(self.plants[p].sender);
                Arrival::In(s.tick, gc.now().max(phase_start))
            } else {
                Arrival::Absent
            });
        }
        self.command_other(p, k, phase_start, gc)
    }

    /// [`Frames::command`] in a replay or from another executor.
    #[inline(never)]
    fn command_other(
        &mut self,
        p: usize,
        k: u64,
        phase_start: u64,
        gc: &GapClock<'_, impl Clock>,
    ) -> Result<Arrival, BusError> {
        let sender = self.plants[p].sender;
        if let Some(f) = self.replay.as_mut() {
            let arm = self.plants[p].task.id;
            let Some(lag) = f.plant_command(k, arm) else {
                return Ok(Arrival::Absent);
            };
            let Some(c) = k.checked_sub(lag) else {
                f.inconsistent(format!(
                    "dataflow.bin: plant/{arm} in tick {k} took a command {lag} ticks older"
                ));
                return Ok(Arrival::Absent);
            };
            let out = match self.plants[p].command {
                Src::Control(i) if lag == 0 => {
                    let s = self.control[i];
                    (s.dof != 0 && s.tick == k).then_some(s)
                }
                Src::Control(i) => f.output(i, c),
                _ => None,
            };
            return Ok(match out {
                Some(s) => {
                    self.plants[p].held = s.command(sender);
                    Arrival::In(s.tick, phase_start)
                }
                None => {
                    f.inconsistent(format!(
                        "dataflow.bin: plant/{arm} in tick {k} took the command of tick {c}, \
                         but its controller did not compute it in the replay"
                    ));
                    Arrival::Absent
                }
            });
        }
        match self.plants[p].command {
            Src::Control(i) => {
                let s = &self.control[i];
                Ok(if s.dof != 0 && s.tick == k {
                    self.plants[p].held = s.command(sender);
                    Arrival::In(s.tick, gc.now().max(phase_start))
                } else {
                    Arrival::Absent
                })
            }
            Src::Remote { up, held } => {
                if !self.upstream[up].poll_in_pass(&mut self.table, k, self.pass)? {
                    return Ok(Arrival::Pending);
                }
                let h = self.table.held[held];
                // The command reached the plant when its frame was sent. One
                // refused as not finite reaches it too: its safety layer
                // refuses it again, and says so.
                let arrived = || {
                    self.upstream[up]
                        .sent_ns
                        .saturating_sub(gc.epoch_abs(0))
                        .max(phase_start)
                };
                let taken = if h.good && h.slot.tick == k {
                    Some(h.slot)
                } else {
                    h.refused.filter(|r| r.tick == k)
                };
                Ok(match taken {
                    Some(s) => {
                        let at = arrived();
                        self.plants[p].held = s.command(sender);
                        Arrival::In(s.tick, at)
                    }
                    None => Arrival::Absent,
                })
            }
            Src::Sample(_) => Ok(Arrival::Absent),
        }
    }

    /// Whether plant `p`'s command frame of tick `k` was overtaken: a newer
    /// frame of its controller's executor was read while frame `k` never
    /// was. An executor sends the frames of its ticks in order, so frame `k`
    /// had been sent and was overwritten in this subscriber's buffer: the
    /// plant's executor looked too late (a frame newer than `k` is normally
    /// sent after tick `k`'s deadline), the command did not come too late.
    fn command_overtaken(&self, p: usize, k: u64) -> bool {
        match self.plants[p].command {
            Src::Remote { up, .. } => self.upstream[up].pending_tick.is_some_and(|pt| pt > k),
            _ => false,
        }
    }

    /// Phase 3: each plant takes its command (in arrival order, bounded by
    /// the deadline) or holds the last one, and advances over the tick.
    /// Returns when the last plant got its command (executor clock, ns).
    pub fn command_phase<C: Clock, S: Sink>(
        &mut self,
        ctx: &mut impl Stamps,
        t: &mut Tick<'_, '_, C, S>,
    ) -> Result<u64, FrameError> {
        if self.hardware.is_some() && self.replay.is_none() {
            return self.hardware_command_phase(ctx, t);
        }
        let k = t.k;
        if let Some(inj) = &t.inject {
            for p in &self.plants {
                inj.stall(TaskRef::Plant(p.task.id), k, t.gc);
            }
        }
        if let Some(f) = &self.replay
            && f.restarts_plants()
        {
            for p in &mut self.plants {
                if f.plant_stopped_afresh(k, p.task.id) {
                    p.stop_afresh();
                }
            }
        }
        let mut last = 0;
        let phase_start = t.gc.now();
        let mut left = self.plants.len();
        for p in &mut self.plants {
            p.done = false;
        }
        let until = self
            .plants
            .first()
            .map_or(phase_start, |p| ctx.deadline(p.monitor));
        loop {
            self.pass += 1;
            for p in 0..self.plants.len() {
                if self.plants[p].done {
                    continue;
                }
                let got = self.command(p, k, phase_start, t.gc)?;
                if got == Arrival::Pending {
                    continue;
                }
                let overtaken = self.command_overtaken(p, k);
                let job = &mut self.plants[p];
                job.done = true;
                left -= 1;
                match got {
                    Arrival::In(_, arrived) => {
                        ctx.inputs_ready(job.monitor);
                        // A command already there when the phase began
                        // (`arrived` is then the phase's start) did not set
                        // the end: this thread, late to look, did.
                        if arrived > phase_start {
                            ctx.finish_set_by_inputs(job.monitor);
                        }
                        ctx.end_at(job.monitor, arrived);
                        last = last.max(arrived);
                    }
                    Arrival::Pending | Arrival::Absent => {
                        // No command this tick: hold the last one (the miss policy).
                        *t.held_inputs += 1;
                        self.table.edges[job.edge].1.missing += 1;
                        ctx.inputs_ready(job.monitor);
                        if !overtaken {
                            ctx.finish_set_by_inputs(job.monitor);
                        }
                        ctx.end(job.monitor);
                        last = last.max(ctx.now());
                    }
                }
                // Every stall of this thread since the frame woke delayed
                // the plant (its sample, its wait, its look at the command).
                ctx.note_stall(job.monitor, t.gc.stalled_so_far());
                let taken = match got {
                    Arrival::In(tick, _) => Some(tick),
                    _ => None,
                };
                job.take(k, taken, t.records);
                self.taken.push(p);
                if p % GAP_READ_EVERY == GAP_READ_EVERY - 1 {
                    t.gc.now();
                }
            }
            let now = t.gc.now();
            if left == 0 || now >= until || !t.gc.advances_while_polling() {
                break;
            }
            if now - phase_start < WAIT_SPIN_NS {
                std::hint::spin_loop();
            } else {
                t.gc.pause((until - now).min(WAIT_NAP_NS));
            }
        }
        self.pass += 1;
        for p in 0..self.plants.len() {
            if self.plants[p].done {
                continue;
            }
            // Sent around the deadline: taken, late if after it.
            let got = self.command(p, k, phase_start, t.gc)?;
            let overtaken = self.command_overtaken(p, k);
            let job = &mut self.plants[p];
            let taken = match got {
                Arrival::In(tick, _) => Some(tick),
                _ => None,
            };
            if !overtaken && !matches!(got, Arrival::In(_, arrived) if arrived <= phase_start) {
                ctx.finish_set_by_inputs(job.monitor);
            }
            if let Arrival::In(_, arrived) = got {
                ctx.inputs_ready(job.monitor);
                ctx.end_at(job.monitor, arrived);
                last = last.max(arrived);
            } else {
                // Nothing in time: hold the last command (the miss policy).
                *t.held_inputs += 1;
                self.table.edges[job.edge].1.missing += 1;
                ctx.inputs_ready(job.monitor);
                ctx.end(job.monitor);
                last = ctx.now();
            }
            ctx.note_stall(job.monitor, t.gc.stalled_so_far());
            job.take(k, taken, t.records);
            self.taken.push(p);
            if p % GAP_READ_EVERY == GAP_READ_EVERY - 1 {
                t.gc.now();
            }
        }
        self.advance_plants(t.gc);
        // A plant that stops the run does so after every plant took its
        // tick: the tick is recorded whole, whatever order commands came in.
        let failed = self
            .taken
            .drain(..)
            .find_map(|p| self.plants[p].check(k).err());
        match failed {
            Some(e) => Err(e.into()),
            None => Ok(last),
        }
    }

    /// Every plant's arm advanced over the tick under the torque its
    /// safety layer decided ([`PlantJob::take`], [`PlantTask::advance`]).
    fn advance_plants(&mut self, gc: &GapClock<'_, impl Clock>) {
        for (i, job) in self.plants.iter_mut().enumerate() {
            job.task.advance();
            // A read every few steps: a stall of this thread shows as a gap.
            if i % GAP_READ_EVERY == GAP_READ_EVERY - 1 {
                gc.now();
            }
        }
    }

    /// Phase 3 on emulated hardware: each plant takes the newest command
    /// that has come (any tick after the last one taken), without waiting,
    /// or holds the last one, and advances over the tick.
    fn hardware_command_phase<C: Clock, S: Sink>(
        &mut self,
        ctx: &mut impl Stamps,
        t: &mut Tick<'_, '_, C, S>,
    ) -> Result<u64, FrameError> {
        let k = t.k;
        let mut failed = None;
        for p in 0..self.plants.len() {
            let Src::Remote { up, held } = self.plants[p].command else {
                return Err(FrameError::Setup(
                    "an emulated plant's controller runs in its own executor".into(),
                ));
            };
            self.upstream[up].poll(&mut self.table, u64::MAX)?;
            let Some(h) = self.hardware.as_mut() else {
                break;
            };
            let after = h.wants_after(p);
            let e = &self.table.held[held];
            let fresh = e.good && after.is_none_or(|a| e.slot.tick > a);
            let job = &mut self.plants[p];
            if fresh {
                job.held = e.slot.command(job.sender);
                h.took(p, k, Taken::Fresh(e.slot.tick));
            } else {
                *t.held_inputs += 1;
                self.table.edges[job.edge].1.missing += 1;
                h.took(p, k, Taken::Missing);
            }
            ctx.inputs_ready(job.monitor);
            ctx.end(job.monitor);
            ctx.note_stall(job.monitor, t.gc.stalled_so_far());
            let taken = fresh.then_some(e.slot.tick);
            match job.apply_and_record(k, taken, t.records) {
                Ok(g) => h.applied(p, job.task.id, k, g.flags.safe_stop(), g.event),
                Err(e) => {
                    failed.get_or_insert(e);
                }
            }
            if p % GAP_READ_EVERY == GAP_READ_EVERY - 1 {
                t.gc.now();
            }
        }
        match failed {
            Some(e) => Err(e.into()),
            None => Ok(t.gc.now()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::RefCell;

    /// A sink that keeps its records, or keeps none.
    struct Kept {
        enabled: bool,
        records: RefCell<Vec<Record>>,
    }

    impl Sink for Kept {
        fn record(&self, r: Record) {
            self.records.borrow_mut().push(r);
        }
        fn enabled(&self) -> bool {
            self.enabled
        }
    }

    #[test]
    fn an_agent_with_more_inputs_than_a_flow_record_holds_sends_them_in_parts_or_none() {
        let inputs = 2 * FLOW_AGES + 7;
        for enabled in [true, false] {
            let sink = Kept {
                enabled,
                records: RefCell::new(Vec::new()),
            };
            let mut flow = FlowOut::new(9, TaskName::of(TaskRef::Agent(3)), true);
            for i in 0..inputs {
                flow.push(i as u16, &sink);
            }
            flow.finish(&sink);
            let records = sink.records.into_inner();
            if !enabled {
                assert!(records.is_empty());
                continue;
            }
            let parts: Vec<(u16, u16, u16)> = records
                .iter()
                .map(|r| match r {
                    Record::Flow {
                        offset, n, ages, ..
                    } => (*offset, *n, ages[0]),
                    other => panic!("not a flow record: {other:?}"),
                })
                .collect();
            let full = FLOW_AGES as u16;
            assert_eq!(
                parts,
                [(0, full, 0), (full, full, full), (2 * full, 7, 2 * full)]
            );
        }
    }
}
