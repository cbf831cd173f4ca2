//! Host baseline measured as cyclictest does: a bare absolute-time
//! `clock_nanosleep` loop (no spin) whose wake-up latency is recorded, so a
//! run's latencies can be told apart from the host's.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use hdrhistogram::Histogram;

use crate::clock::{monotonic_now_abs, sleep_until_abs};
use crate::histogram::new_histogram;
use crate::rt::{RtError, RtGranted, RtMode, RtRequest, apply_to_current_thread};

/// Result of a baseline run.
#[derive(Debug)]
pub struct BaselineReport {
    /// Wake-up latency (actual − planned), ns.
    pub wakeup: Histogram<u64>,
    /// Loop iterations.
    pub ticks: u64,
    /// What the baseline thread was granted.
    pub granted: RtGranted,
    /// Host stalls: windows `[planned, woke)` (CLOCK_MONOTONIC ns) in which
    /// the bare loop woke more than [`STALL_LATENCY`] late; the first
    /// [`MAX_STALLS`] of them.
    pub stalls: Vec<(u64, u64)>,
}

/// A baseline wake-up later than this is recorded as a host stall window, ns.
pub const STALL_LATENCY: u64 = 200_000;
/// Stall windows kept (preallocated).
pub const MAX_STALLS: usize = 1 << 16;

impl BaselineReport {
    /// Whether the host stalled the baseline for at least `min_len` ns in a
    /// window overlapping `[from, to]`.
    pub fn stalled_within(&self, from: u64, to: u64, min_len: u64) -> bool {
        self.stalls
            .iter()
            .any(|&(a, b)| a <= to && b >= from && b - a >= min_len)
    }
}

fn baseline_loop(
    period: Duration,
    first_wake_abs: Option<u64>,
    mut done: impl FnMut(u64) -> bool,
) -> (Histogram<u64>, u64, Vec<(u64, u64)>) {
    let mut h = new_histogram();
    let mut stalls = Vec::with_capacity(MAX_STALLS);
    let period = period.as_nanos() as u64;
    let mut next = first_wake_abs.unwrap_or_else(|| monotonic_now_abs() + period);
    let mut ticks = 0;
    while !done(ticks) {
        sleep_until_abs(next);
        let now = monotonic_now_abs();
        let late = now.saturating_sub(next);
        h.saturating_record(late);
        if late > STALL_LATENCY && stalls.len() < MAX_STALLS {
            stalls.push((next, now));
        }
        ticks += 1;
        next += period;
        // After a stall, resume the grid instead of replaying missed wake-ups.
        while next + period < now {
            next += period;
        }
    }
    (h, ticks, stalls)
}

/// Runs `ticks` iterations on the calling thread after applying `request`.
pub fn run_host_baseline(
    period: Duration,
    ticks: u64,
    mode: RtMode,
    request: &RtRequest,
) -> Result<BaselineReport, RtError> {
    let granted = apply_to_current_thread(mode, request)?;
    let (wakeup, ticks, stalls) = baseline_loop(period, None, |k| k >= ticks);
    Ok(BaselineReport {
        wakeup,
        ticks,
        granted,
        stalls,
    })
}

/// A baseline loop on its own thread until [`HostBaseline::stop`].
#[derive(Debug)]
pub struct HostBaseline {
    stop: Arc<AtomicBool>,
    handle: JoinHandle<Result<BaselineReport, RtError>>,
}

/// The baseline thread could not be started or did not finish.
#[derive(Debug, thiserror::Error)]
pub enum BaselineError {
    /// Spawning the thread failed.
    #[error("cannot spawn the baseline thread: {0}")]
    Spawn(#[from] std::io::Error),
    /// Real-time setup was refused (in [`RtMode::On`]).
    #[error(transparent)]
    Rt(#[from] RtError),
    /// The thread panicked.
    #[error("the baseline thread panicked")]
    Panicked,
}

impl HostBaseline {
    /// Starts the loop with period `period` on a new thread set up with
    /// `request`, first waking at `first_wake_abs` (CLOCK_MONOTONIC ns; e.g.
    /// half a period off the frames, so the baseline and the executors do
    /// not wake at the same instant) or one period from now.
    pub fn spawn(
        period: Duration,
        first_wake_abs: Option<u64>,
        mode: RtMode,
        request: RtRequest,
    ) -> Result<Self, BaselineError> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let handle = std::thread::Builder::new()
            .name("armada-baseline".to_owned())
            .spawn(move || {
                let granted = apply_to_current_thread(mode, &request)?;
                let (wakeup, ticks, stalls) =
                    baseline_loop(period, first_wake_abs, |_| flag.load(Ordering::Relaxed));
                Ok(BaselineReport {
                    wakeup,
                    ticks,
                    granted,
                    stalls,
                })
            })?;
        Ok(Self { stop, handle })
    }

    /// Stops the loop (within one period) and returns its report.
    pub fn stop(self) -> Result<BaselineReport, BaselineError> {
        self.stop.store(true, Ordering::Relaxed);
        let report = self.handle.join().map_err(|_| BaselineError::Panicked)??;
        Ok(report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn baseline_records_every_tick() -> Result<(), BaselineError> {
        let req = RtRequest {
            priority: 10,
            cpu: None,
        };
        let r = run_host_baseline(Duration::from_micros(500), 50, RtMode::Off, &req)?;
        assert_eq!(r.ticks, 50);
        assert_eq!(r.wakeup.len(), 50);
        let b = HostBaseline::spawn(Duration::from_micros(500), None, RtMode::Off, req)?;
        std::thread::sleep(Duration::from_millis(20));
        let r = b.stop()?;
        assert!(r.ticks > 0 && r.wakeup.len() == r.ticks);
        Ok(())
    }
}
