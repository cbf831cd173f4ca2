//! The real-time frame loop, generic over the [`Clock`] and arms-agnostic.
//!
//! Frame timeline of tick k (one executor thread, T = period):
//!
//! ```text
//! t_k = t_0 + k·T                                           t_k + deadline_i     t_{k+1}
//!   |-- sleep_until(t_k) --|-- body: task a (begin … inputs_ready … end), task b … --|
//!   ^ planned start        ^ woke_at (wake-up latency = woke_at − t_k)
//! ```
//!
//! The body runs the frame's tasks in dataflow order and stamps each with
//! [`FrameCtx::begin`], [`FrameCtx::inputs_ready`] and [`FrameCtx::end`]. After
//! the body the executor records a [`TickTiming`] per stamped task in its
//! [`TaskMonitor`] (all of a thread's tasks share its wake-up; a task's input
//! wait includes the tasks before it in the same thread) and classifies
//! misses. A frame that overruns into the next does not skip ticks: the next
//! tick starts at once (counted as a late frame) so every tick is computed.
//! Nothing here allocates after [`Executor::add_task`].

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, AtomicI64, Ordering};
use std::time::Duration;

use crate::clock::STALL_THRESHOLD;
use crate::clock::{Clock, Nanos, involuntary_context_switches, thread_cpu_time};
use crate::deadline::{TaskMonitor, TickTiming};
use crate::ledger::{CoreLedger, LedgerSeat};

/// Start of frame k: `t_0 + k·T`, ns.
pub fn frame_start(epoch: Nanos, period: Nanos, k: u64) -> Nanos {
    epoch.saturating_add(period.saturating_mul(k))
}

/// An offset of an executor's schedule set from another thread, e.g. by a
/// supervisor that keeps this host's ticks on another host's: frame k
/// starts at `t_0 + k·T + applied`. The executor moves `applied` toward
/// `target` by at most `slew_ns` a frame, so no period shrinks or grows by
/// more than that.
#[derive(Debug)]
pub struct Steering {
    /// Where the supervisor wants the offset, ns.
    pub target_ns: AtomicI64,
    /// The offset of the frame the executor last started, ns.
    pub applied_ns: AtomicI64,
    /// Most the offset moves in one frame, ns (> 0).
    pub slew_ns: i64,
}

impl Steering {
    /// An offset of 0 that moves by at most `slew_ns` a frame.
    pub fn new(slew_ns: i64) -> Self {
        Self {
            target_ns: AtomicI64::new(0),
            applied_ns: AtomicI64::new(0),
            slew_ns: slew_ns.max(1),
        }
    }

    /// The offset of the next frame: one slew step toward the target.
    fn step(&self) -> i64 {
        let applied = self.applied_ns.load(Ordering::Relaxed);
        let target = self.target_ns.load(Ordering::Relaxed);
        let next = applied + (target - applied).clamp(-self.slew_ns, self.slew_ns);
        self.applied_ns.store(next, Ordering::Relaxed);
        next
    }
}

/// Index of a task registered with [`Executor::add_task`].
pub type TaskId = usize;

/// When [`Executor::run`] stops.
#[derive(Debug, Clone, Copy)]
pub enum RunLimit<'a> {
    /// After this many ticks.
    Ticks(u64),
    /// When the flag becomes true (checked once per frame).
    Until(&'a AtomicBool),
    /// Whichever comes first.
    TicksOrUntil(u64, &'a AtomicBool),
}

impl RunLimit<'_> {
    fn done(&self, ran: u64) -> bool {
        match self {
            Self::Ticks(n) => ran >= *n,
            Self::Until(f) => f.load(Ordering::Relaxed),
            Self::TicksOrUntil(n, f) => ran >= *n || f.load(Ordering::Relaxed),
        }
    }
}

/// Totals of one [`Executor::run`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RunSummary {
    /// Frames run.
    pub ticks: u64,
    /// Task-ticks that missed their deadline.
    pub missed: u64,
    /// Of which `preempted`.
    pub preempted: u64,
    /// Of which `overrun`.
    pub overruns: u64,
    /// Frames that started late because the previous frame ran past their start.
    pub late_frames: u64,
}

#[derive(Debug, Clone, Copy, Default)]
struct Stamp {
    begun: bool,
    ended: bool,
    inputs_ready_at: Nanos,
    finished_at: Nanos,
    cpu_at_end: Nanos,
    switches_at_end: u64,
    stalled: Nanos,
    set_by_inputs: bool,
    missed_previous: bool,
}

/// What a task's code stamps into its frame: the start of its work, its
/// inputs' arrival, the moment its output took effect, stall evidence.
/// [`FrameCtx`] records them for the deadline monitor; lockstep runs that
/// monitor nothing use [`NoStamps`]. The same task code serves both.
pub trait Stamps {
    /// Absolute deadline of `task` in this frame, ns.
    fn deadline(&self, task: TaskId) -> Nanos;
    /// Current time, ns.
    fn now(&self) -> Nanos;
    /// `task` starts its work in this frame.
    fn begin(&mut self, task: TaskId);
    /// All inputs of `task` for this tick are available.
    fn inputs_ready(&mut self, task: TaskId);
    /// Evidence that this thread did not run for `ns` during `task`'s work.
    fn note_stall(&mut self, task: TaskId, ns: Nanos);
    /// `task` has published its output.
    fn end(&mut self, task: TaskId);
    /// `task`'s output took effect at `at`.
    fn end_at(&mut self, task: TaskId, at: Nanos);
    /// `task`'s end is set by its input: it ends when the input arrived, or
    /// when it gave up on one that did not come (see
    /// [`TickTiming::finish_set_by_inputs`]). Call before its end.
    fn finish_set_by_inputs(&mut self, task: TaskId);
}

/// [`Stamps`] that record nothing (lockstep simulation): no deadline.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoStamps;

impl Stamps for NoStamps {
    fn deadline(&self, _: TaskId) -> Nanos {
        Nanos::MAX
    }
    fn now(&self) -> Nanos {
        0
    }
    fn begin(&mut self, _: TaskId) {}
    fn inputs_ready(&mut self, _: TaskId) {}
    fn note_stall(&mut self, _: TaskId, _: Nanos) {}
    fn end(&mut self, _: TaskId) {}
    fn end_at(&mut self, _: TaskId, _: Nanos) {}
    fn finish_set_by_inputs(&mut self, _: TaskId) {}
}

impl<C: Clock> Stamps for FrameCtx<'_, C> {
    fn deadline(&self, task: TaskId) -> Nanos {
        FrameCtx::deadline(self, task)
    }
    fn now(&self) -> Nanos {
        FrameCtx::now(self)
    }
    fn begin(&mut self, task: TaskId) {
        FrameCtx::begin(self, task)
    }
    fn inputs_ready(&mut self, task: TaskId) {
        FrameCtx::inputs_ready(self, task)
    }
    fn note_stall(&mut self, task: TaskId, ns: Nanos) {
        FrameCtx::note_stall(self, task, ns)
    }
    fn end(&mut self, task: TaskId) {
        FrameCtx::end(self, task)
    }
    fn end_at(&mut self, task: TaskId, at: Nanos) {
        FrameCtx::end_at(self, task, at)
    }
    fn finish_set_by_inputs(&mut self, task: TaskId) {
        FrameCtx::finish_set_by_inputs(self, task)
    }
}

/// What the body sees of the current frame.
#[derive(Debug)]
pub struct FrameCtx<'a, C> {
    tick: u64,
    frame_start: Nanos,
    woke_at: Nanos,
    clock: &'a C,
    deadlines: &'a [Nanos],
    stamps: &'a mut [Stamp],
    evidence: bool,
    /// The last evidence read in this frame: (clock ns, thread CPU time,
    /// involuntary switches).
    last_evidence: Option<(Nanos, Nanos, u64)>,
    /// See [`FrameCtx::note_frame_stall`].
    frame_stalled: Nanos,
}

/// Late tasks that end within this long of the frame's last evidence read
/// share it (see [`FrameCtx::end_at`]), ns.
pub const EVIDENCE_REUSE: Nanos = 20_000;

impl<C: Clock> FrameCtx<'_, C> {
    /// Tick number k.
    pub fn tick(&self) -> u64 {
        self.tick
    }
    /// Frame start t_k, ns.
    pub fn frame_start(&self) -> Nanos {
        self.frame_start
    }
    /// When the executor thread woke for this frame, ns.
    pub fn woke_at(&self) -> Nanos {
        self.woke_at
    }
    /// Absolute deadline of `task` in this frame, ns: output after it is a miss.
    pub fn deadline(&self, task: TaskId) -> Nanos {
        self.frame_start.saturating_add(self.deadlines[task])
    }
    /// The executor's clock.
    pub fn clock(&self) -> &C {
        self.clock
    }
    /// Current time, ns.
    pub fn now(&self) -> Nanos {
        self.clock.now()
    }
    /// Whether `task` missed its deadline in the previous tick (for the miss policy).
    pub fn missed_previous(&self, task: TaskId) -> bool {
        self.stamps[task].missed_previous
    }

    /// `task` starts its work in this frame.
    pub fn begin(&mut self, task: TaskId) {
        let now = self.clock.now();
        let s = &mut self.stamps[task];
        s.begun = true;
        s.ended = false;
        s.inputs_ready_at = now;
    }

    /// All inputs of `task` for this tick are available.
    pub fn inputs_ready(&mut self, task: TaskId) {
        self.stamps[task].inputs_ready_at = self.clock.now();
    }

    /// `task`'s end is set by its input (see
    /// [`TickTiming::finish_set_by_inputs`]); call before [`FrameCtx::end`].
    pub fn finish_set_by_inputs(&mut self, task: TaskId) {
        self.stamps[task].set_by_inputs = true;
    }

    /// Evidence that this thread did not run for `ns` during `task`'s work
    /// this tick (see [`TickTiming::stalled_ns`]); the longest is kept.
    pub fn note_stall(&mut self, task: TaskId, ns: Nanos) {
        let s = &mut self.stamps[task];
        s.stalled = s.stalled.max(ns);
    }

    /// Evidence that this thread did not run for `ns` in this frame so
    /// far, whatever task it was working for (e.g. the total of a
    /// [`crate::GapClock`] that the frame's code read between all its steps);
    /// the longest is kept. With [`FrameCtx::note_stall`]'s, it is what the
    /// core ledger says the executor did not use of its core.
    pub fn note_frame_stall(&mut self, ns: Nanos) {
        self.frame_stalled = self.frame_stalled.max(ns);
    }

    /// `task` has published its output.
    pub fn end(&mut self, task: TaskId) {
        let now = self.clock.now();
        self.end_at(task, now);
    }

    /// `task`'s output took effect at `at` (clock ns, not after now): e.g.
    /// a command reached its plant when it was published into shared memory,
    /// even if the plant's thread looked a little later.
    pub fn end_at(&mut self, task: TaskId, at: Nanos) {
        let read_at = self.clock.now();
        let now = at.min(read_at);
        // Evidence (two system calls) is read only for a task that is
        // missing its deadline: only a miss is classified. When many miss
        // in one frame (a frame catching up after a stall), tasks that end
        // within EVIDENCE_REUSE of the last read share it, so the evidence
        // costs a few reads a frame, not two system calls a task, which
        // would keep a large team from ever catching up. The shared CPU
        // time is raised by the time since the read (an upper bound) and
        // the switches are those read (a lower bound): both only make
        // `Descheduled` less likely, so sharing never hides an overrun.
        let late = now > self.frame_start.saturating_add(self.deadlines[task]);
        let (cpu, switches) = if !(self.evidence && late) {
            (0, 0)
        } else {
            match self.last_evidence {
                Some((t, cpu, sw)) if read_at.saturating_sub(t) < EVIDENCE_REUSE => {
                    (cpu + (read_at - t), sw)
                }
                _ => {
                    let e = (thread_cpu_time(), involuntary_context_switches());
                    self.last_evidence = Some((read_at, e.0, e.1));
                    e
                }
            }
        };
        let s = &mut self.stamps[task];
        if !s.begun {
            s.begun = true;
            s.inputs_ready_at = now;
        }
        s.ended = true;
        s.finished_at = now;
        s.cpu_at_end = cpu;
        s.switches_at_end = switches;
    }
}

/// Runs frames at a fixed period on one thread and monitors its tasks.
#[derive(Debug)]
pub struct Executor<'l, C> {
    clock: C,
    t0: Nanos,
    period: Nanos,
    next_tick: u64,
    monitors: Vec<TaskMonitor>,
    deadlines: Vec<Nanos>,
    stamps: Vec<Stamp>,
    evidence: bool,
    ledger: Option<(&'l CoreLedger, LedgerSeat)>,
    steering: Option<&'l Steering>,
}

impl<'l, C: Clock> Executor<'l, C> {
    /// An executor whose tick 0 starts at `t0` (clock ns) with `period`.
    /// CPU-time evidence for miss classification is on (two syscalls per task-tick).
    pub fn new(clock: C, t0: Nanos, period: Duration) -> Self {
        Self {
            clock,
            t0,
            period: period.as_nanos() as Nanos,
            next_tick: 0,
            monitors: Vec::new(),
            deadlines: Vec::new(),
            stamps: Vec::new(),
            evidence: true,
            ledger: None,
            steering: None,
        }
    }

    /// Replaces the clock (e.g. once the start time of a run is known,
    /// after the tasks and their monitors were set up).
    pub fn with_clock(mut self, clock: C) -> Self {
        self.clock = clock;
        self
    }

    /// Shares a core with other executors of the run: releases the core in
    /// `ledger` before each sleep, and counts the part of each wake-up spent
    /// behind the executors `seat.ahead` as [`TickTiming::core_busy_ns`].
    pub fn with_core_ledger(mut self, ledger: &'l CoreLedger, seat: LedgerSeat) -> Self {
        self.ledger = Some((ledger, seat));
        self
    }

    /// Offsets the schedule by what `steering` says (see [`Steering`]).
    pub fn with_steering(mut self, steering: &'l Steering) -> Self {
        self.steering = Some(steering);
        self
    }

    /// Turns CPU-time / context-switch evidence on or off (off for simulated clocks).
    pub fn with_cpu_evidence(mut self, on: bool) -> Self {
        self.evidence = on;
        self
    }

    /// Starts at tick `k` instead of 0 (frame start `t0 + k·T`).
    pub fn with_first_tick(mut self, k: u64) -> Self {
        self.next_tick = k;
        self
    }

    /// Registers a task whose output is due `deadline` after each frame start.
    pub fn add_task(&mut self, name: &str, deadline: Duration) -> TaskId {
        self.monitors.push(TaskMonitor::new(name));
        self.deadlines.push(deadline.as_nanos() as Nanos);
        self.stamps.push(Stamp::default());
        self.monitors.len() - 1
    }

    /// Period T, ns.
    pub fn period(&self) -> Nanos {
        self.period
    }
    /// The next tick to run.
    pub fn next_tick(&self) -> u64 {
        self.next_tick
    }
    /// The clock.
    pub fn clock(&self) -> &C {
        &self.clock
    }
    /// Per-task monitors, indexed by [`TaskId`].
    pub fn monitors(&self) -> &[TaskMonitor] {
        &self.monitors
    }
    /// Takes the monitors out.
    pub fn into_monitors(self) -> Vec<TaskMonitor> {
        self.monitors
    }

    /// Runs frames until `limit`, or until the body returns `Break`.
    pub fn run<F>(&mut self, limit: RunLimit<'_>, body: F) -> RunSummary
    where
        F: FnMut(&mut FrameCtx<'_, C>) -> ControlFlow<()>,
    {
        self.run_with_misses(limit, body, |_, _| {})
    }

    /// [`Executor::run`], handing every miss to `on_miss` as it is
    /// classified (e.g. into a telemetry queue: monitors keep only the first
    /// [`crate::deadline::RECORDED_MISSES`] in detail).
    pub fn run_with_misses<F, M>(
        &mut self,
        limit: RunLimit<'_>,
        mut body: F,
        mut on_miss: M,
    ) -> RunSummary
    where
        F: FnMut(&mut FrameCtx<'_, C>) -> ControlFlow<()>,
        M: FnMut(TaskId, &crate::deadline::Miss),
    {
        let mut summary = RunSummary::default();
        let mut last = FrameEnd::default();
        while !limit.done(summary.ticks) {
            let tick = self.next_tick;
            let mut start = frame_start(self.t0, self.period, tick);
            if let Some(s) = self.steering {
                start = start.saturating_add_signed(s.step());
            }
            if self.clock.now() > start && self.clock.advances_while_polling() {
                summary.late_frames += 1;
            }
            if let Some((ledger, seat)) = &self.ledger
                && summary.ticks > 0
            {
                let cpu = thread_cpu_time().saturating_sub(last.cpu0);
                let now = self.clock.now();
                last.after.read(now);
                let stalled = last.stalled + last.after.stalled;
                ledger.release(
                    seat.slot,
                    tick - 1,
                    cpu,
                    stalled,
                    now + self.clock.epoch_offset(),
                );
            }
            let woke_at = self.clock.sleep_until(start).woke_at;
            // The part of a late wake-up spent behind this core's
            // higher-priority executors of the run: what they held of the
            // core from this frame's start to the wake-up, in every frame
            // of theirs (one far behind waits through many), less the
            // stalls they saw, and at most their CPU time.
            let core_busy = match &self.ledger {
                Some((ledger, seat)) if !seat.ahead.is_empty() => {
                    let off = self.clock.epoch_offset();
                    ledger.held_in(&seat.ahead, start + off, woke_at + off)
                }
                _ => 0,
            };
            let frame = Frame {
                tick,
                start,
                woke_at,
                core_busy,
            };
            last = self.frame(&frame, &mut body, &mut on_miss, &mut summary);
            if last.flow.is_break() {
                break;
            }
        }
        summary
    }

    /// Runs frames that start when `next` says, not on the clock's
    /// schedule: an executor that follows an upstream producer (e.g. the
    /// samples of hardware with a clock of its own). `next` waits for the
    /// next frame (moving the clock on) and returns its tick and its start
    /// (clock ns: when its trigger came); `None` ends the run. Deadlines count from that
    /// start; the wake-up is the moment `next` returned. `state` is what
    /// both closures work on.
    pub fn run_triggered<S, W, F, M>(
        &mut self,
        state: &mut S,
        mut next: W,
        mut body: F,
        mut on_miss: M,
    ) -> RunSummary
    where
        W: FnMut(&mut S, &mut C) -> Option<(u64, Nanos)>,
        F: FnMut(&mut S, &mut FrameCtx<'_, C>) -> ControlFlow<()>,
        M: FnMut(TaskId, &crate::deadline::Miss),
    {
        let mut summary = RunSummary::default();
        while let Some((tick, start)) = next(state, &mut self.clock) {
            let woke_at = self.clock.now().max(start);
            self.next_tick = tick;
            let frame = Frame {
                tick,
                start,
                woke_at,
                core_busy: 0,
            };
            let mut b = |ctx: &mut FrameCtx<'_, C>| body(state, ctx);
            if self
                .frame(&frame, &mut b, &mut on_miss, &mut summary)
                .flow
                .is_break()
            {
                break;
            }
        }
        summary
    }

    /// One frame: the body, then every task that ended is timed against
    /// its deadline and its monitor records it.
    fn frame<F, M>(
        &mut self,
        f: &Frame,
        body: &mut F,
        on_miss: &mut M,
        summary: &mut RunSummary,
    ) -> FrameEnd
    where
        F: FnMut(&mut FrameCtx<'_, C>) -> ControlFlow<()>,
        M: FnMut(TaskId, &crate::deadline::Miss),
    {
        let Frame {
            tick,
            start,
            woke_at,
            core_busy,
        } = *f;
        let cpu0 = if self.evidence || self.ledger.is_some() {
            thread_cpu_time()
        } else {
            0
        };
        let sw0 = if self.evidence {
            involuntary_context_switches()
        } else {
            0
        };
        for s in &mut self.stamps {
            s.begun = false;
            s.ended = false;
            s.stalled = 0;
            s.set_by_inputs = false;
        }
        let (flow, frame_stalled) = {
            let mut ctx = FrameCtx {
                tick,
                frame_start: start,
                woke_at,
                clock: &self.clock,
                deadlines: &self.deadlines,
                stamps: &mut self.stamps,
                evidence: self.evidence,
                last_evidence: None,
                frame_stalled: 0,
            };
            let flow = body(&mut ctx);
            (flow, ctx.frame_stalled)
        };
        // The epilogue does not poll: reading the clock between its steps
        // (each far shorter than a stall) shows a stall of the thread there.
        let mut after = Gaps::from(self.clock.now());

        // Executors ahead that ran while this one ran (they preempted it).
        let ahead_cpu_after_wake = match &self.ledger {
            Some((ledger, seat)) if !seat.ahead.is_empty() => {
                let off = self.clock.epoch_offset();
                ledger.held_in(&seat.ahead, woke_at + off, after.last + off)
            }
            _ => 0,
        };
        for (i, s) in self.stamps.iter_mut().enumerate() {
            if !s.ended {
                continue;
            }
            let wall = s.finished_at.saturating_sub(woke_at);
            let timing = TickTiming {
                tick,
                frame_start: start,
                planned_start: start,
                woke_at,
                inputs_ready_at: s.inputs_ready_at.max(woke_at),
                finished_at: s.finished_at,
                deadline: start.saturating_add(self.deadlines[i]),
                cpu_time: if self.evidence {
                    s.cpu_at_end.saturating_sub(cpu0)
                } else {
                    wall
                },
                involuntary_switches: s.switches_at_end.saturating_sub(sw0),
                stalled_ns: s.stalled,
                core_busy_ns: core_busy,
                core_busy_after_wake_ns: ahead_cpu_after_wake,
                finish_set_by_inputs: s.set_by_inputs,
            };
            let miss = self.monitors[i].record(&timing);
            s.missed_previous = miss.is_some();
            if let Some(m) = miss {
                on_miss(i, &m);
                summary.missed += 1;
                match m.class {
                    crate::deadline::MissClass::Preempted => summary.preempted += 1,
                    crate::deadline::MissClass::Overrun => summary.overruns += 1,
                }
            }
            if i % GAP_READ_EVERY == GAP_READ_EVERY - 1 {
                after.read(self.clock.now());
            }
        }
        after.read(self.clock.now());
        summary.ticks += 1;
        self.next_tick = tick + 1;
        FrameEnd {
            flow,
            cpu0,
            stalled: self
                .stamps
                .iter()
                .map(|s| s.stalled)
                .fold(frame_stalled, Nanos::max),
            after,
        }
    }
}

/// Tasks recorded between two clock reads of a frame's epilogue: far
/// less than [`STALL_THRESHOLD`] of work, so a longer gap is a stall.
const GAP_READ_EVERY: usize = 16;

/// Stalls seen between consecutive clock reads of code that runs far
/// shorter than [`STALL_THRESHOLD`] between them: a longer gap is time the
/// thread did not run (as [`crate::GapClock`] counts them in polling loops).
#[derive(Debug, Clone, Copy, Default)]
struct Gaps {
    last: Nanos,
    /// The gaps longer than [`STALL_THRESHOLD`], summed, ns.
    stalled: Nanos,
}

impl Gaps {
    fn from(now: Nanos) -> Self {
        Self {
            last: now,
            stalled: 0,
        }
    }

    fn read(&mut self, now: Nanos) {
        let gap = now.saturating_sub(self.last);
        if gap > STALL_THRESHOLD {
            self.stalled += gap;
        }
        self.last = self.last.max(now);
    }
}

/// How one frame ended.
#[derive(Debug, Clone, Copy)]
struct FrameEnd {
    /// The body's verdict.
    flow: ControlFlow<()>,
    /// Thread CPU time at the wake-up, ns.
    cpu0: Nanos,
    /// The longest stall the frame or one of its tasks observed, ns.
    stalled: Nanos,
    /// Stalls after the tasks, until the core is given back.
    after: Gaps,
}

impl Default for FrameEnd {
    fn default() -> Self {
        Self {
            flow: ControlFlow::Continue(()),
            cpu0: 0,
            stalled: 0,
            after: Gaps::default(),
        }
    }
}

/// When one frame started and how its thread got there.
#[derive(Debug, Clone, Copy)]
struct Frame {
    tick: u64,
    start: Nanos,
    woke_at: Nanos,
    /// Wake-up latency spent behind executors ahead on the core, ns.
    core_busy: Nanos,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::{SimClock, Wake};

    /// A clock the test moves, shared by executors run one after the other.
    #[derive(Debug, Clone, Default)]
    struct SharedClock(std::rc::Rc<std::cell::Cell<Nanos>>);

    impl SharedClock {
        fn advance(&self, by: Nanos) {
            self.0.set(self.0.get() + by);
        }
    }

    impl Clock for SharedClock {
        fn now(&self) -> Nanos {
            self.0.get()
        }
        fn sleep_until(&mut self, deadline: Nanos) -> Wake {
            self.0.set(self.0.get().max(deadline));
            Wake {
                woke_at: self.0.get(),
            }
        }
    }

    #[test]
    fn a_stall_after_the_tasks_of_an_executor_ahead_is_not_its_use_of_the_core() {
        let dir = std::env::temp_dir().join(format!("armada-ex-ledger-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let ledger = CoreLedger::create(&dir.join("cores"), 2).expect("ledger");
        let clock = SharedClock::default();
        let period = Duration::from_millis(1);
        // Ahead: its task takes 100 µs and misses a 50 µs deadline; right
        // after it (while the miss is handled) the thread stops for 500 µs.
        // It burns real CPU meanwhile, so its CPU time does not bound it.
        let mut ahead = Executor::new(clock.clone(), 0, period).with_core_ledger(
            &ledger,
            LedgerSeat {
                slot: 0,
                ahead: vec![],
            },
        );
        let a = ahead.add_task("leader/0", Duration::from_micros(50));
        let _ = ahead.run_with_misses(
            RunLimit::Ticks(2),
            |ctx| {
                if ctx.tick() == 0 {
                    ctx.begin(a);
                    let spun = thread_cpu_time();
                    while thread_cpu_time() - spun < 2_000_000 {
                        std::hint::spin_loop();
                    }
                    clock.advance(100_000);
                    ctx.end(a);
                }
                ControlFlow::Continue(())
            },
            |_, _| clock.advance(500_000),
        );
        // Released at 600 µs, with the 500 µs stall it saw: 100 µs its own.
        assert_eq!(ledger.held_in(&[0], 0, 1_000_000), 100_000);
        // Behind: wakes for tick 0 after all that (the clock is at tick 1).
        let mut behind = Executor::new(clock.clone(), 0, period).with_core_ledger(
            &ledger,
            LedgerSeat {
                slot: 1,
                ahead: vec![0],
            },
        );
        let b = behind.add_task("agent/1", Duration::from_micros(150));
        let mut misses = Vec::new();
        let _ = behind.run_with_misses(
            RunLimit::Ticks(1),
            |ctx| {
                ctx.begin(b);
                ctx.end(b);
                ControlFlow::Continue(())
            },
            |_, m| misses.push(*m),
        );
        std::fs::remove_dir_all(&dir).expect("cleanup");
        // Of the 600 µs to the release, 100 µs were the run's: without the
        // other 500 µs of the 1 ms wake-up, it would have made its 150 µs.
        assert_eq!(misses.len(), 1, "{misses:?}");
        assert_eq!(misses[0].core_busy_ns, 100_000, "{misses:?}");
        assert_eq!(misses[0].cause, crate::deadline::MissCause::LateWakeup);
    }

    #[test]
    fn frame_start_is_t0_plus_k_periods() {
        assert_eq!(frame_start(500, 1_000_000, 0), 500);
        assert_eq!(frame_start(500, 1_000_000, 3), 3_000_500);
    }

    #[test]
    fn a_steered_schedule_moves_toward_its_target_by_at_most_the_slew_a_frame() {
        let steer = Steering::new(1_000);
        steer.target_ns.store(-2_500, Ordering::Relaxed);
        let mut ex = Executor::new(SimClock::new(0), 10_000, Duration::from_millis(1))
            .with_cpu_evidence(false)
            .with_steering(&steer);
        let mut starts = Vec::new();
        ex.run(RunLimit::Ticks(5), |ctx| {
            starts.push(ctx.frame_start());
            ControlFlow::Continue(())
        });
        // −1 µs, −2 µs, then the target's −2.5 µs, and no further.
        assert_eq!(
            starts,
            [9_000, 1_008_000, 2_007_500, 3_007_500, 4_007_500],
            "{starts:?}"
        );
        assert_eq!(steer.applied_ns.load(Ordering::Relaxed), -2_500);
    }

    #[test]
    fn sim_executor_steps_frames_exactly() {
        let mut ex = Executor::new(SimClock::new(0), 1_000, Duration::from_millis(1))
            .with_cpu_evidence(false);
        let a = ex.add_task("plant/0", Duration::from_micros(900));
        let b = ex.add_task("agent/0", Duration::from_micros(900));
        let mut starts = Vec::with_capacity(10);
        let s = ex.run(RunLimit::Ticks(10), |ctx| {
            starts.push((ctx.tick(), ctx.frame_start(), ctx.woke_at()));
            ctx.begin(a);
            ctx.end(a);
            if ctx.tick() % 2 == 0 {
                ctx.begin(b);
                ctx.inputs_ready(b);
                ctx.end(b);
            }
            ControlFlow::Continue(())
        });
        assert_eq!(s.ticks, 10);
        assert_eq!((s.missed, s.late_frames), (0, 0));
        assert_eq!(starts[3], (3, 3_001_000, 3_001_000));
        assert_eq!(ex.monitors()[a].ticks(), 10);
        assert_eq!(ex.monitors()[b].ticks(), 5);
        assert_eq!(ex.next_tick(), 10);
    }

    #[test]
    fn triggered_frames_start_at_their_trigger_and_keep_its_tick() {
        // Frames of ticks 0, 1 and 4 (2 and 3 never came), each starting at
        // its trigger. The thread takes tick 4's trigger 200 µs after it
        // came, against a 100 µs deadline counted from the trigger.
        let clock = SimClock::new(0);
        let mut ex = Executor::new(clock, 0, Duration::from_millis(1)).with_cpu_evidence(false);
        let t = ex.add_task("follower", Duration::from_micros(100));
        let mut triggers = vec![
            (4u64, 5_300_000u64, 200_000),
            (1, 1_250_000, 10_000),
            (0, 400_000, 10_000),
        ];
        let mut seen = Vec::new();
        let s = ex.run_triggered(
            &mut seen,
            |_, c| {
                let (k, start, lag) = triggers.pop()?;
                c.sleep_until(start + lag);
                Some((k, start))
            },
            |seen: &mut Vec<(u64, u64, u64)>, ctx| {
                seen.push((ctx.tick(), ctx.frame_start(), ctx.woke_at()));
                ctx.begin(t);
                ctx.end(t);
                ControlFlow::Continue(())
            },
            |_, _| {},
        );
        assert_eq!(
            seen,
            vec![
                (0, 400_000, 410_000),
                (1, 1_250_000, 1_260_000),
                (4, 5_300_000, 5_500_000)
            ]
        );
        assert_eq!(s.ticks, 3);
        assert_eq!(s.missed, 1);
        assert_eq!(ex.next_tick(), 5);
        assert_eq!(ex.monitors()[t].first_misses()[0].tick, 4);
    }

    #[test]
    fn late_finish_is_a_miss_and_break_stops() {
        // Spinning 300 µs against a 100 µs budget misses every tick, whatever the host does.
        let clock = crate::clock::MonotonicClock::new(Duration::from_micros(20));
        let t0 = clock.now() + 1_000_000;
        let mut ex = Executor::new(clock, t0, Duration::from_millis(2));
        let t = ex.add_task("slow", Duration::from_micros(100));
        let s = ex.run(RunLimit::Ticks(100), |ctx| {
            ctx.begin(t);
            let until = ctx.frame_start() + 300_000;
            while ctx.now() < until {
                std::hint::spin_loop();
            }
            ctx.end(t);
            if ctx.tick() == 2 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        });
        assert_eq!(s.ticks, 3);
        assert_eq!(s.missed, 3);
        assert_eq!(s.missed, s.preempted + s.overruns);
        assert_eq!(ex.monitors()[t].missed(), 3);
    }
}
