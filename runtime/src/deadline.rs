//! Per-task deadline monitor: timing histograms, miss detection and
//! classification (`preempted` vs `overrun`).
//!
//! Timeline of one task in one tick (all in clock ns):
//!
//! ```text
//! frame_start  planned_start   woke_at      inputs_ready_at    finished_at   deadline
//!      |------------|-------------|-----------------|-----------------|-----------|
//!                   |<- wakeup  ->|<- input wait  ->|<- execution   ->|
//!      |<------------------------ completion ---------------------->|
//! ```
//!
//! A tick is *missed* when `finished_at > deadline`; `lateness = finished_at − deadline`.

use hdrhistogram::Histogram;

use crate::clock::Nanos;
use crate::histogram::new_histogram;

/// How many misses a monitor keeps in detail for the report.
pub const RECORDED_MISSES: usize = 1024;

/// What a task does with a tick it missed. Recorded, never silent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MissPolicy {
    /// The plant keeps applying the last command (zero-order hold).
    #[default]
    HoldLastCommand,
    /// The late result is discarded and the tick is skipped.
    SkipTick,
}

/// Timestamps of one task in one tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TickTiming {
    /// Tick number k.
    pub tick: u64,
    /// Start of the frame, t_k.
    pub frame_start: Nanos,
    /// When the task should have started (usually `frame_start`).
    pub planned_start: Nanos,
    /// When its thread actually resumed.
    pub woke_at: Nanos,
    /// When all inputs of tick k were available.
    pub inputs_ready_at: Nanos,
    /// When its output was published.
    pub finished_at: Nanos,
    /// Latest acceptable `finished_at`.
    pub deadline: Nanos,
    /// Thread CPU time spent between `woke_at` and `finished_at`.
    pub cpu_time: Nanos,
    /// Involuntary context switches between `woke_at` and `finished_at`.
    pub involuntary_switches: u64,
    /// Time between `woke_at` and `finished_at` in which the thread observed
    /// itself not running (gaps between consecutive clock reads of a polling
    /// loop beyond its naps), ns. In a virtual machine a stalled vCPU shows
    /// up only this way.
    pub stalled_ns: Nanos,
    /// Of the wake-up latency, the part during which higher-priority
    /// executors of the same run still held this task's core (see
    /// [`crate::ledger`]), ns. 0 for an executor alone on its core.
    pub core_busy_ns: Nanos,
    /// CPU time those executors used on the core after this task woke and
    /// before it finished (they preempted it), ns.
    pub core_busy_after_wake_ns: Nanos,
    /// The task's output took effect when its input arrived (a command
    /// published into the plant's shared memory) or when it gave up waiting
    /// for an input that never came: its own wake-up, CPU and stalls did
    /// not set `finished_at`, its input did.
    pub finish_set_by_inputs: bool,
}

/// Broad class of a missed deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissClass {
    /// The OS (or hypervisor) did not run the task: the host's fault.
    Preempted,
    /// The task ran but was too slow (or its inputs came too late).
    Overrun,
}

/// The evidence that decided a [`MissClass`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissCause {
    /// Wake-up latency alone is at least the lateness. ⇒ `Preempted`.
    LateWakeup,
    /// Involuntary switches during the tick and less than half the wall time
    /// on the CPU. ⇒ `Preempted`.
    Descheduled,
    /// Wake-up latency plus the longest observed stall of the running thread
    /// is at least the lateness. ⇒ `Preempted`.
    Stalled,
    /// Late inputs whose producer missed the same tick as `preempted`
    /// (assigned when a run's misses are joined). ⇒ `Preempted`.
    UpstreamPreempted,
    /// The host baseline, a bare sleep loop running beside the tasks, was
    /// itself stalled within the tick's window (assigned when a run's misses
    /// are joined). ⇒ `Preempted`.
    HostStall,
    /// The wake-up was late because higher-priority executors of the same
    /// run held the core, and without that the task would have made it:
    /// the run does not fit its core's frame. ⇒ `Overrun` (reclassified
    /// `UpstreamPreempted` when a run's misses are joined if one of those
    /// executors was itself preempted in the tick).
    CoreBusy,
    /// Waiting for inputs alone is at least the lateness. ⇒ `Overrun`.
    LateInputs,
    /// Anything else: execution was too long. ⇒ `Overrun`.
    SlowExecution,
}

impl MissCause {
    /// The class this cause belongs to.
    pub fn class(self) -> MissClass {
        match self {
            Self::LateWakeup
            | Self::Descheduled
            | Self::Stalled
            | Self::UpstreamPreempted
            | Self::HostStall => MissClass::Preempted,
            Self::CoreBusy | Self::LateInputs | Self::SlowExecution => MissClass::Overrun,
        }
    }
}

/// One missed deadline with its evidence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Miss {
    /// Tick number.
    pub tick: u64,
    /// Preempted or overrun.
    pub class: MissClass,
    /// Why it was classified so.
    pub cause: MissCause,
    /// `finished_at − deadline`, ns.
    pub lateness_ns: u64,
    /// `woke_at − planned_start`, ns.
    pub wakeup_ns: u64,
    /// `inputs_ready_at − woke_at`, ns.
    pub input_wait_ns: u64,
    /// `finished_at − woke_at`, ns.
    pub wall_ns: u64,
    /// Thread CPU time in the tick, ns.
    pub cpu_ns: u64,
    /// Involuntary context switches in the tick.
    pub involuntary_switches: u64,
    /// Observed stalled time of the running thread in the tick, ns.
    pub stalled_ns: u64,
    /// Time spent behind the run's own higher-priority executors on the
    /// same core (before the wake-up and while the task ran), ns.
    pub core_busy_ns: u64,
}

/// Classifies one tick. `None` when it finished by its deadline.
///
/// `preempted` when the host's part of the wake-up latency (the latency
/// minus the time the run's own higher-priority executors held the core) is
/// at least the lateness (had the OS woken the task on time it would have
/// made it), when the thread was switched out involuntarily and ran less
/// than half of the wall time, or when the host's wake-up latency plus
/// observed stalls cover the lateness; otherwise `overrun`: the core busy
/// with the run if the full wake-up latency plus stalls cover it, late
/// inputs if those plus the input wait cover it (the run's report then asks
/// whether the producer was preempted), else slow execution. A task whose
/// finish its input set ([`TickTiming::finish_set_by_inputs`]) missed
/// because of late inputs, whatever its own thread did meanwhile.
pub fn classify(t: &TickTiming) -> Option<Miss> {
    if t.finished_at <= t.deadline {
        return None;
    }
    let lateness = t.finished_at - t.deadline;
    let wakeup = t.woke_at.saturating_sub(t.planned_start);
    let input_wait = t.inputs_ready_at.saturating_sub(t.woke_at);
    let wall = t.finished_at.saturating_sub(t.woke_at);
    // The run's own executors ahead on this core: before the wake-up, and
    // while this task ran (they preempted it; that shows as switches and
    // as stalls, but it is not the host's).
    let host_wakeup = wakeup.saturating_sub(t.core_busy_ns);
    let own_after = t.core_busy_after_wake_ns.min(wall);
    let host_stalled = t.stalled_ns.saturating_sub(own_after);
    let cause = if t.finish_set_by_inputs {
        MissCause::LateInputs
    } else if host_wakeup >= lateness {
        MissCause::LateWakeup
    } else if t.involuntary_switches > 0 && t.cpu_time.saturating_add(own_after) < wall / 2 {
        MissCause::Descheduled
    } else if host_wakeup.saturating_add(host_stalled) >= lateness {
        MissCause::Stalled
    } else if wakeup.saturating_add(t.stalled_ns.max(own_after)) >= lateness {
        MissCause::CoreBusy
    } else if wakeup
        .saturating_add(t.stalled_ns)
        .saturating_add(input_wait)
        >= lateness
    {
        MissCause::LateInputs
    } else {
        MissCause::SlowExecution
    };
    Some(Miss {
        tick: t.tick,
        class: cause.class(),
        cause,
        lateness_ns: lateness,
        wakeup_ns: wakeup,
        input_wait_ns: input_wait,
        wall_ns: wall,
        cpu_ns: t.cpu_time,
        involuntary_switches: t.involuntary_switches,
        stalled_ns: t.stalled_ns,
        core_busy_ns: t.core_busy_ns.min(wakeup) + own_after,
    })
}

/// Timing histograms and miss counters of one task. Created at start;
/// [`TaskMonitor::record`] does not allocate.
#[derive(Debug)]
pub struct TaskMonitor {
    name: String,
    /// `woke_at − planned_start`, ns.
    pub wakeup: Histogram<u64>,
    /// `inputs_ready_at − woke_at`, ns.
    pub input_wait: Histogram<u64>,
    /// `finished_at − inputs_ready_at`, ns.
    pub execution: Histogram<u64>,
    /// `finished_at − frame_start`, ns.
    pub completion: Histogram<u64>,
    ticks: u64,
    missed: u64,
    preempted: u64,
    overruns: u64,
    last_wakeup: u64,
    misses: Vec<Miss>,
}

impl TaskMonitor {
    /// A monitor for the task `name` (allocates its histograms now).
    pub fn new(name: &str) -> Self {
        Self {
            name: name.to_owned(),
            wakeup: new_histogram(),
            input_wait: new_histogram(),
            execution: new_histogram(),
            completion: new_histogram(),
            ticks: 0,
            missed: 0,
            preempted: 0,
            overruns: 0,
            last_wakeup: 0,
            misses: Vec::with_capacity(RECORDED_MISSES),
        }
    }

    /// Task name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Records one tick; returns the miss if it was one.
    pub fn record(&mut self, t: &TickTiming) -> Option<Miss> {
        let wakeup = t.woke_at.saturating_sub(t.planned_start);
        self.last_wakeup = wakeup;
        self.wakeup.saturating_record(wakeup);
        self.input_wait
            .saturating_record(t.inputs_ready_at.saturating_sub(t.woke_at));
        self.execution
            .saturating_record(t.finished_at.saturating_sub(t.inputs_ready_at));
        self.completion
            .saturating_record(t.finished_at.saturating_sub(t.frame_start));
        self.ticks += 1;
        let miss = classify(t)?;
        self.missed += 1;
        match miss.class {
            MissClass::Preempted => self.preempted += 1,
            MissClass::Overrun => self.overruns += 1,
        }
        if self.misses.len() < self.misses.capacity() {
            self.misses.push(miss);
        }
        Some(miss)
    }

    /// Ticks recorded.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }
    /// Ticks that missed their deadline.
    pub fn missed(&self) -> u64 {
        self.missed
    }
    /// Misses classified `preempted`.
    pub fn preempted(&self) -> u64 {
        self.preempted
    }
    /// Misses classified `overrun`.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }
    /// Wake-up latency of the last recorded tick, ns.
    pub fn last_wakeup(&self) -> u64 {
        self.last_wakeup
    }
    /// The first [`RECORDED_MISSES`] misses, in order.
    pub fn first_misses(&self) -> &[Miss] {
        &self.misses
    }

    /// Sets the counters and recorded misses (decoding a shipped monitor).
    pub(crate) fn restore_counters(
        &mut self,
        ticks: u64,
        missed: u64,
        preempted: u64,
        overruns: u64,
        misses: &[Miss],
    ) {
        self.ticks = ticks;
        self.missed = missed;
        self.preempted = preempted;
        self.overruns = overruns;
        self.misses.clear();
        self.misses
            .extend(misses.iter().take(self.misses.capacity()).copied());
    }

    /// Adds another monitor's data (e.g. deserialised from a child process)
    /// into this one. Counters add; detailed misses are kept up to capacity.
    pub fn merge(&mut self, other: &TaskMonitor) -> Result<(), hdrhistogram::AdditionError> {
        self.wakeup.add(&other.wakeup)?;
        self.input_wait.add(&other.input_wait)?;
        self.execution.add(&other.execution)?;
        self.completion.add(&other.completion)?;
        self.ticks += other.ticks;
        self.missed += other.missed;
        self.preempted += other.preempted;
        self.overruns += other.overruns;
        for m in &other.misses {
            if self.misses.len() < self.misses.capacity() {
                self.misses.push(*m);
            }
        }
        Ok(())
    }

    /// A cyclictest-style line of the wake-up latency, µs:
    /// `T: 0 ( 1234) P:80 I:1000 C:  10000 Min:      2 Act:      5 Avg:      4 Max:     33`.
    pub fn cyclictest_line(
        &self,
        index: usize,
        tid: i64,
        priority: u8,
        interval_us: u64,
    ) -> String {
        let h = &self.wakeup;
        let us = |ns: u64| ns / 1000;
        let (min, avg, max) = if h.is_empty() {
            (0, 0, 0)
        } else {
            (us(h.min()), (h.mean() / 1000.0).round() as u64, us(h.max()))
        };
        format!(
            "T:{index:2} ({tid:5}) P:{priority:2} I:{interval_us} C:{:7} Min:{min:7} Act:{:7} Avg:{avg:7} Max:{max:7}",
            h.len(),
            us(self.last_wakeup),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    /// Tick 3 of a 1 ms frame, deadline at the frame end.
    fn timing(woke: u64, inputs: u64, finished: u64) -> TickTiming {
        let start = 3 * MS;
        TickTiming {
            tick: 3,
            frame_start: start,
            planned_start: start,
            woke_at: start + woke,
            inputs_ready_at: start + inputs,
            finished_at: start + finished,
            deadline: start + MS,
            cpu_time: finished - woke,
            involuntary_switches: 0,
            stalled_ns: 0,
            core_busy_ns: 0,
            core_busy_after_wake_ns: 0,
            finish_set_by_inputs: false,
        }
    }

    #[test]
    fn a_finish_set_by_late_inputs_is_late_inputs_whatever_the_thread_did() {
        // A plant woke 21 µs late and was switched out while it waited; its
        // command never came and it gave up at the deadline, 8 µs late.
        let mut t = timing(21_000, MS + 8_000, MS + 8_000);
        t.cpu_time = 40_000;
        t.involuntary_switches = 3;
        t.stalled_ns = 30_000;
        let own = classify(&t).expect("a miss");
        assert_eq!(
            own.class,
            MissClass::Preempted,
            "by its own timing: {own:?}"
        );
        t.finish_set_by_inputs = true;
        let m = classify(&t).expect("a miss");
        assert_eq!(
            (m.class, m.cause),
            (MissClass::Overrun, MissCause::LateInputs)
        );
        assert_eq!(m.lateness_ns, 8_000);
    }

    #[test]
    fn an_observed_stall_that_explains_the_lateness_is_preempted() {
        // 200 µs late; the thread saw itself not running for 250 µs mid-tick.
        let mut t = timing(10_000, 20_000, MS + 200_000);
        t.stalled_ns = 250_000;
        let m = classify(&t).unwrap();
        assert_eq!(
            (m.class, m.cause),
            (MissClass::Preempted, MissCause::Stalled)
        );
        // A stall shorter than the lateness does not excuse it.
        t.stalled_ns = 150_000;
        assert_eq!(classify(&t).unwrap().class, MissClass::Overrun);
    }

    #[test]
    fn a_late_wakeup_behind_the_runs_own_executors_is_an_overrun() {
        // Woke 1.2 ms late, 200 µs late at the end; of the wake-up, 1.1 ms
        // were higher-priority executors of the run on the same core.
        let mut t = timing(1_200_000, 1_205_000, MS + 200_000);
        t.core_busy_ns = 1_100_000;
        let m = classify(&t).expect("a miss");
        assert_eq!(
            (m.class, m.cause),
            (MissClass::Overrun, MissCause::CoreBusy)
        );
        assert_eq!(m.core_busy_ns, 1_100_000);
        // Only 500 µs of it the run's: the host's 700 µs cover the lateness.
        t.core_busy_ns = 500_000;
        let m = classify(&t).expect("a miss");
        assert_eq!(
            (m.class, m.cause),
            (MissClass::Preempted, MissCause::LateWakeup)
        );
    }

    #[test]
    fn preemption_by_the_runs_own_executors_mid_tick_is_not_the_hosts() {
        // On time at wake-up, 200 µs late; switched out and stalled 300 µs,
        // all of it CPU time of a higher-priority executor of the run.
        let mut t = timing(10_000, 20_000, MS + 200_000);
        t.involuntary_switches = 1;
        t.cpu_time = 890_000;
        t.stalled_ns = 300_000;
        let host = classify(&t).expect("a miss");
        assert_eq!(
            host.class,
            MissClass::Preempted,
            "without the ledger: {host:?}"
        );
        t.core_busy_after_wake_ns = 300_000;
        let m = classify(&t).expect("a miss");
        assert_eq!(
            (m.class, m.cause),
            (MissClass::Overrun, MissCause::CoreBusy)
        );
    }

    #[test]
    fn on_time_tick_is_no_miss() {
        assert_eq!(classify(&timing(10_000, 20_000, 900_000)), None);
        assert_eq!(
            classify(&timing(10_000, 20_000, MS)),
            None,
            "deadline itself is on time"
        );
    }

    #[test]
    fn late_wakeup_is_preempted() {
        // Woke 2 ms late, ran 50 µs: late by 1.05 ms, wake-up 2 ms ≥ lateness.
        let m = classify(&timing(2 * MS, 2 * MS, 2 * MS + 50_000));
        let m = m.expect("a miss");
        assert_eq!(
            (m.class, m.cause),
            (MissClass::Preempted, MissCause::LateWakeup)
        );
        assert_eq!(m.lateness_ns, MS + 50_000);
        assert_eq!(m.wakeup_ns, 2 * MS);
    }

    #[test]
    fn descheduled_with_switches_is_preempted() {
        let mut t = timing(10_000, 20_000, 1_500_000);
        t.cpu_time = 100_000; // 0.1 ms on CPU of 1.49 ms wall
        t.involuntary_switches = 2;
        let m = classify(&t).expect("a miss");
        assert_eq!(
            (m.class, m.cause),
            (MissClass::Preempted, MissCause::Descheduled)
        );
        assert_eq!(m.involuntary_switches, 2);
    }

    #[test]
    fn switches_but_busy_cpu_is_overrun() {
        let mut t = timing(10_000, 20_000, 1_500_000);
        t.involuntary_switches = 1; // cpu_time == wall
        let m = classify(&t).expect("a miss");
        assert_eq!(
            (m.class, m.cause),
            (MissClass::Overrun, MissCause::SlowExecution)
        );
    }

    #[test]
    fn slow_execution_and_late_inputs_are_overruns() {
        let m = classify(&timing(5_000, 10_000, 1_200_000)).expect("a miss");
        assert_eq!(
            (m.class, m.cause),
            (MissClass::Overrun, MissCause::SlowExecution)
        );
        let m = classify(&timing(5_000, 1_100_000, 1_150_000)).expect("a miss");
        assert_eq!(
            (m.class, m.cause),
            (MissClass::Overrun, MissCause::LateInputs)
        );
    }

    #[test]
    fn monitor_counts_and_keeps_first_misses() {
        let mut mon = TaskMonitor::new("agent/1");
        for k in 0..100u64 {
            let mut t = timing(5_000, 10_000, if k % 10 == 0 { 1_200_000 } else { 500_000 });
            t.tick = k;
            mon.record(&t);
        }
        assert_eq!(mon.ticks(), 100);
        assert_eq!(mon.missed(), 10);
        assert_eq!(mon.overruns(), 10);
        assert_eq!(mon.preempted(), 0);
        assert_eq!(mon.first_misses().len(), 10);
        assert_eq!(mon.first_misses()[1].tick, 10);
        assert_eq!(mon.wakeup.len(), 100);
        assert_eq!(mon.completion.max() / 1000, 1_200);
        let line = mon.cyclictest_line(0, 42, 80, 1000);
        assert!(
            line.starts_with("T: 0 (   42) P:80 I:1000 C:    100 Min:"),
            "{line}"
        );
    }

    #[test]
    fn miss_array_is_bounded() {
        let mut mon = TaskMonitor::new("t");
        for k in 0..(RECORDED_MISSES as u64 + 10) {
            let mut t = timing(5_000, 10_000, 2 * MS);
            t.tick = k;
            mon.record(&t);
        }
        assert_eq!(mon.first_misses().len(), RECORDED_MISSES);
        assert_eq!(mon.missed(), RECORDED_MISSES as u64 + 10);
    }
}
