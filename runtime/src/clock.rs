//! Time sources: an injected [`Clock`] with a monotonic and a simulated implementation.
//!
//! All times are [`Nanos`]: nanoseconds since the clock's epoch. For
//! [`MonotonicClock`] the epoch is an absolute `CLOCK_MONOTONIC` instant, which
//! several clocks (also in separate processes) can share so that they agree on
//! the frame start t_0.

use std::time::Duration;

/// Nanoseconds since a clock's epoch.
pub type Nanos = u64;

/// Longest busy-wait [`MonotonicClock`] accepts before a deadline. A larger
/// margin is clamped: a SCHED_FIFO thread that spins for long is frozen by RT
/// throttling, so the spin must stay short.
pub const MAX_SPIN_MARGIN: Duration = Duration::from_micros(500);

/// What [`Clock::sleep_until`] observed when it returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wake {
    /// Clock time at which the sleeper resumed (≥ the requested deadline).
    pub woke_at: Nanos,
}

/// A source of time that tasks and executors are written against.
pub trait Clock {
    /// Current time in ns since the clock's epoch.
    fn now(&self) -> Nanos;

    /// Blocks until `deadline` (ns since the epoch) and reports the wake-up
    /// time. Returns immediately if the deadline has already passed. Never
    /// returns before the deadline.
    fn sleep_until(&mut self, deadline: Nanos) -> Wake;

    /// Whether time passes while a thread polls. `false` for [`SimClock`]: in a
    /// lockstep simulation nothing arrives while a task waits, so bounded
    /// waits give up after one poll instead of spinning forever. A clock
    /// that answers `false` keeps its time while it is only borrowed (it
    /// moves by `sleep_until` alone), so [`GapClock`] sees no gaps on it
    /// after its first read.
    fn advances_while_polling(&self) -> bool {
        true
    }

    /// CLOCK_MONOTONIC ns of this clock's zero (0 for clocks not tied to it).
    fn epoch_offset(&self) -> u64 {
        0
    }

    /// Gives the CPU away for at most `max` ns (a bounded nap inside a polling
    /// loop, so that a producer on the same core can run). The default only
    /// hints the CPU.
    fn pause(&self, max: Nanos) {
        let _ = max;
        std::hint::spin_loop();
    }
}

/// Simulated clock for lockstep runs and tests: [`Clock::sleep_until`] jumps
/// straight to the deadline.
#[derive(Debug, Clone, Default)]
pub struct SimClock {
    now: Nanos,
}

impl SimClock {
    /// A simulated clock at time `start`.
    pub fn new(start: Nanos) -> Self {
        Self { now: start }
    }

    /// Moves time forward by `by` ns.
    pub fn advance(&mut self, by: Nanos) {
        self.now = self.now.saturating_add(by);
    }

    /// Sets the time; it never moves backwards.
    pub fn set(&mut self, to: Nanos) {
        self.now = self.now.max(to);
    }
}

impl Clock for SimClock {
    fn now(&self) -> Nanos {
        self.now
    }

    fn sleep_until(&mut self, deadline: Nanos) -> Wake {
        self.set(deadline);
        Wake { woke_at: self.now }
    }

    fn advances_while_polling(&self) -> bool {
        false
    }

    fn pause(&self, _max: Nanos) {}
}

/// `CLOCK_MONOTONIC` clock: absolute-time sleep to `deadline − spin_margin`,
/// then a busy-wait bounded by the margin.
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    epoch_abs: u64,
    margin: u64,
}

impl MonotonicClock {
    /// A clock whose epoch is now. `spin_margin` is clamped to [`MAX_SPIN_MARGIN`];
    /// zero means a bare absolute sleep (as cyclictest does).
    pub fn new(spin_margin: Duration) -> Self {
        Self::with_epoch(monotonic_now_abs(), spin_margin)
    }

    /// A clock whose epoch is the absolute `CLOCK_MONOTONIC` time `epoch_abs_ns`
    /// (from [`monotonic_now_abs`], possibly in another process on this host).
    pub fn with_epoch(epoch_abs_ns: u64, spin_margin: Duration) -> Self {
        let margin = spin_margin.min(MAX_SPIN_MARGIN).as_nanos() as u64;
        Self {
            epoch_abs: epoch_abs_ns,
            margin,
        }
    }

    /// The epoch as an absolute `CLOCK_MONOTONIC` time in ns.
    pub fn epoch_abs(&self) -> u64 {
        self.epoch_abs
    }

    /// The spin margin in ns (after clamping).
    pub fn spin_margin(&self) -> Nanos {
        self.margin
    }
}

impl Clock for MonotonicClock {
    fn now(&self) -> Nanos {
        monotonic_now_abs().saturating_sub(self.epoch_abs)
    }

    fn epoch_offset(&self) -> u64 {
        self.epoch_abs
    }

    fn sleep_until(&mut self, deadline: Nanos) -> Wake {
        let target = self.epoch_abs.saturating_add(deadline);
        let sleep_to = target.saturating_sub(self.margin);
        if monotonic_now_abs() < sleep_to {
            sleep_until_abs(sleep_to);
        }
        // Bounded spin: after the sleep at most `margin` ns remain (an absolute
        // clock_nanosleep never returns early), so this loop ends by `target`.
        let mut now = monotonic_now_abs();
        while now < target {
            std::hint::spin_loop();
            now = monotonic_now_abs();
        }
        Wake {
            woke_at: now - self.epoch_abs.min(now),
        }
    }

    fn pause(&self, max: Nanos) {
        if max > 0 {
            sleep_until_abs(monotonic_now_abs().saturating_add(max));
        }
    }
}

/// A clock wrapper that adds up the gaps longer than [`STALL_THRESHOLD`]
/// between consecutive [`Clock::now`] reads that do not straddle a nap:
/// evidence that the thread did not run (preemption, or a stalled vCPU the
/// guest cannot see). Between two reads of a running polling loop there are
/// a few µs of work at most, so a longer gap is time the thread lost.
#[derive(Debug)]
pub struct GapClock<'a, C> {
    inner: &'a C,
    last: std::cell::Cell<Nanos>,
    napped: std::cell::Cell<Nanos>,
    stalled: std::cell::Cell<Nanos>,
}

/// A gap between two clock reads longer than this (after naps) counts as a stall, ns.
pub const STALL_THRESHOLD: Nanos = 30_000;

impl<'a, C: Clock> GapClock<'a, C> {
    /// Starts observing now.
    pub fn new(inner: &'a C) -> Self {
        Self::since(inner, inner.now())
    }

    /// Starts observing from `start` (e.g. the frame's wake-up), so a stall
    /// between then and the first read counts too.
    pub fn since(inner: &'a C, start: Nanos) -> Self {
        let gc = Self {
            inner,
            last: std::cell::Cell::new(start),
            napped: std::cell::Cell::new(0),
            stalled: std::cell::Cell::new(0),
        };
        if !inner.advances_while_polling() {
            // Its one gap is the one before the first read: every read
            // after it returns the same time (see `Clock::now` below).
            gc.observe();
        }
        gc
    }

    /// The absolute CLOCK_MONOTONIC time of this clock's reading `t`, if
    /// the wrapped clock is a [`MonotonicClock`]-like clock whose epoch is
    /// known; otherwise `t`.
    pub fn epoch_abs(&self, t: Nanos) -> u64 {
        t.saturating_add(self.inner.epoch_offset())
    }

    /// Total stalled time since [`GapClock::new`], ns.
    pub fn stalled(&self) -> Nanos {
        self.read().1
    }

    /// Total stalled time up to the last read, without reading the clock, ns.
    pub fn stalled_so_far(&self) -> Nanos {
        self.stalled.get()
    }

    /// Reads the clock once: the time and the total stalled time up to
    /// that same instant. A task that ends at this time has every stall
    /// before its end in the second figure, however late the read.
    pub fn read(&self) -> (Nanos, Nanos) {
        let now = self.now();
        (now, self.stalled.get())
    }
}

impl<C: Clock> GapClock<'_, C> {
    /// Reads the wrapped clock and adds the gap since the last read.
    fn observe(&self) -> Nanos {
        let now = self.inner.now();
        let gap = now
            .saturating_sub(self.last.get())
            .saturating_sub(self.napped.replace(0));
        if gap > STALL_THRESHOLD {
            self.stalled.set(self.stalled.get() + gap);
        }
        self.last.set(now);
        now
    }
}

impl<C: Clock> Clock for GapClock<'_, C> {
    fn now(&self) -> Nanos {
        if !self.inner.advances_while_polling() {
            // Time does not pass while this view borrows the clock: no
            // read after the first (taken in `GapClock::since`) sees a gap.
            return self.inner.now();
        }
        self.observe()
    }

    fn sleep_until(&mut self, _deadline: Nanos) -> Wake {
        // Frames are scheduled by the executor's own clock, never through this view.
        Wake {
            woke_at: self.now(),
        }
    }

    fn advances_while_polling(&self) -> bool {
        self.inner.advances_while_polling()
    }

    fn pause(&self, max: Nanos) {
        self.now();
        self.inner.pause(max);
        self.napped.set(max.max(1));
    }
}

fn timespec_to_ns(ts: &libc::timespec) -> u64 {
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

fn read_clock(id: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; clock_gettime only writes it.
    let rc = unsafe { libc::clock_gettime(id, &mut ts) };
    debug_assert_eq!(rc, 0, "clock_gettime({id}) failed");
    timespec_to_ns(&ts)
}

/// Absolute `CLOCK_MONOTONIC` time in ns (comparable across processes on one host).
pub fn monotonic_now_abs() -> u64 {
    read_clock(libc::CLOCK_MONOTONIC)
}

/// Sleeps until the absolute `CLOCK_MONOTONIC` time `abs_ns`
/// (`clock_nanosleep(TIMER_ABSTIME)`, retried on `EINTR`; no spin).
pub fn sleep_until_abs(abs_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (abs_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (abs_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; with TIMER_ABSTIME the remainder
        // pointer is unused and may be null.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            break;
        }
    }
}

/// CPU time consumed by the calling thread (`CLOCK_THREAD_CPUTIME_ID`), ns.
pub fn thread_cpu_time() -> Nanos {
    read_clock(libc::CLOCK_THREAD_CPUTIME_ID)
}

/// Involuntary context switches of the calling thread so far
/// (`getrusage(RUSAGE_THREAD).ru_nivcsw`).
pub fn involuntary_context_switches() -> u64 {
    // SAFETY: an all-zero `rusage` is a valid value of this plain C struct.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: `usage` is valid and writable; getrusage only writes it.
    let rc = unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut usage) };
    if rc != 0 {
        return 0;
    }
    usage.ru_nivcsw as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_clock_steps_exactly() {
        let mut c = SimClock::new(5);
        assert_eq!(c.now(), 5);
        assert_eq!(c.sleep_until(1_000_000).woke_at, 1_000_000);
        assert_eq!(c.now(), 1_000_000);
        c.advance(7);
        assert_eq!(c.now(), 1_000_007);
        // A past deadline does not move time backwards.
        assert_eq!(c.sleep_until(10).woke_at, 1_000_007);
        assert!(!c.advances_while_polling());
    }

    #[test]
    fn monotonic_sleep_never_wakes_early() {
        let mut c = MonotonicClock::new(Duration::from_micros(50));
        let t0 = c.now() + 1_000_000;
        for k in 0..200u64 {
            let deadline = t0 + k * 1_000_000;
            let wake = c.sleep_until(deadline);
            assert!(wake.woke_at >= deadline, "tick {k} woke early");
            assert!(c.now() >= deadline);
        }
    }

    #[test]
    fn clocks_with_a_shared_epoch_agree() {
        let a = MonotonicClock::new(Duration::ZERO);
        let b = MonotonicClock::with_epoch(a.epoch_abs(), Duration::from_secs(1));
        assert_eq!(b.spin_margin(), MAX_SPIN_MARGIN.as_nanos() as u64);
        let (ta, tb) = (a.now(), b.now());
        assert!(tb >= ta);
    }

    /// A clock whose successive readings are given.
    struct Scripted(std::cell::Cell<usize>, &'static [Nanos]);

    impl Clock for Scripted {
        fn now(&self) -> Nanos {
            let i = self.0.get();
            self.0.set(i + 1);
            self.1[i.min(self.1.len() - 1)]
        }
        fn sleep_until(&mut self, deadline: Nanos) -> Wake {
            Wake { woke_at: deadline }
        }
    }

    #[test]
    fn a_read_counts_every_stall_up_to_the_time_it_returns() {
        // 2 µs of work, then the thread loses 400 µs, then 1 µs more.
        let c = Scripted(std::cell::Cell::new(0), &[0, 2_000, 402_000, 403_000]);
        let gc = GapClock::since(&c, 0);
        assert_eq!(gc.read(), (0, 0));
        assert_eq!(gc.read(), (2_000, 0));
        // The stall ends at this reading, and the reading's own total holds it.
        assert_eq!(gc.read(), (402_000, 400_000));
        // Short gaps are work, not stalls.
        assert_eq!(gc.read(), (403_000, 400_000));
        assert_eq!(gc.stalled(), 400_000);
    }

    #[test]
    fn on_a_simulated_clock_only_the_gap_before_the_first_read_counts() {
        let mut c = SimClock::new(0);
        c.advance(500_000);
        // Observed from 0: the 500 µs before the view was made are its gap.
        let gc = GapClock::since(&c, 0);
        assert_eq!(gc.stalled_so_far(), 500_000);
        assert_eq!(gc.read(), (500_000, 500_000));
        gc.pause(100_000);
        assert_eq!(gc.read(), (500_000, 500_000));
        // A view from the clock's own time has none.
        let gc = GapClock::since(&c, c.now());
        assert_eq!(gc.read(), (500_000, 0));
        assert_eq!(gc.stalled(), 0);
        // A start after the clock's time is no gap either (as on a real clock).
        assert_eq!(GapClock::since(&c, 900_000).stalled(), 0);
    }

    #[test]
    fn thread_counters_read() {
        let t = thread_cpu_time();
        let mut x = 0u64;
        for i in 0..100_000u64 {
            x = x.wrapping_add(std::hint::black_box(i));
        }
        std::hint::black_box(x);
        assert!(thread_cpu_time() >= t);
        let _ = involuntary_context_switches();
    }
}
