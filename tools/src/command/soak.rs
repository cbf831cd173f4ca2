//! `armada soak`: a long real-time run, optionally under a bounded CPU
//! load it starts and stops itself.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};

use super::load_scenario_text;
use crate::cli::SoakArgs;

/// Bytes each load thread streams through (larger than the last-level
/// cache, so the load also evicts the run's working set).
const LOAD_BUFFER: usize = 32 << 20;

/// Extra time the load may outlive the run's planned length before it
/// stops by itself.
const LOAD_GRACE: Duration = Duration::from_secs(60);

/// SCHED_OTHER threads, one per CPU, that write through a buffer each
/// until stopped or until their time bound.
struct Load {
    stop: Arc<AtomicBool>,
    passes: Arc<AtomicU64>,
    threads: Vec<JoinHandle<()>>,
    started: Instant,
}

impl Load {
    fn start(bound: Duration) -> Self {
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        let stop = Arc::new(AtomicBool::new(false));
        let passes = Arc::new(AtomicU64::new(0));
        let end = Instant::now() + bound;
        let threads = (0..cpus)
            .map(|_| {
                let (stop, passes) = (Arc::clone(&stop), Arc::clone(&passes));
                std::thread::spawn(move || {
                    let mut buf = vec![0u8; LOAD_BUFFER];
                    let mut x = 1u8;
                    while !stop.load(Ordering::Relaxed) && Instant::now() < end {
                        for b in buf.iter_mut().step_by(64) {
                            *b = b.wrapping_add(x);
                        }
                        x = x.wrapping_add(1);
                        std::hint::black_box(&buf);
                        passes.fetch_add(1, Ordering::Relaxed);
                    }
                })
            })
            .collect();
        Self {
            stop,
            passes,
            threads,
            started: Instant::now(),
        }
    }

    /// Stops the threads; (threads, seconds they ran, buffer passes).
    fn stop(self) -> (usize, f64, u64) {
        self.stop.store(true, Ordering::Relaxed);
        let n = self.threads.len();
        for t in self.threads {
            let _ = t.join();
        }
        (
            n,
            self.started.elapsed().as_secs_f64(),
            self.passes.load(Ordering::Relaxed),
        )
    }
}

pub fn run(args: &SoakArgs) -> Result<()> {
    if args.ticks == 0 {
        bail!("--ticks must be >= 1, got 0");
    }
    if args.run.duration.is_some() {
        bail!("--duration: a soak runs --ticks N ticks; give --ticks only");
    }
    let (scenario, _) = load_scenario_text(args.run.scenario.scenario.as_deref())?;
    let mut run = args.run.clone();
    let seconds = args.ticks as f64 * scenario.period;
    run.duration = Some(seconds);
    if run.output.out.is_none() {
        run.output.out = Some(format!("out/{}-soak", scenario.name).into());
    }
    let load = args
        .load
        .then(|| Load::start(Duration::from_secs_f64(seconds) + LOAD_GRACE));
    let started = Instant::now();
    let result = super::run::run(&run);
    let wall = started.elapsed().as_secs_f64();
    let load = load.map(Load::stop);
    match load {
        Some((threads, s, passes)) => println!(
            "soak: {} ticks in {wall:.1} s of wall time; load: {threads} SCHED_OTHER threads \
             (one per CPU) writing {} MiB each, {passes} passes over {s:.1} s",
            args.ticks,
            LOAD_BUFFER >> 20
        ),
        None => println!(
            "soak: {} ticks in {wall:.1} s of wall time; no load",
            args.ticks
        ),
    }
    result
}
