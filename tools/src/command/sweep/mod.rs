//! `armada sweep`: many lockstep runs of seeded perturbations of one
//! scenario on a pool of worker threads, each case's figures taken from its
//! summary, written in case order.

mod results;
mod vary;

use std::io::{IsTerminal, Write};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use armada::output;
use armada::record::Recorder;
use armada::scenario::Scenario;
use armada::sim::SimError;
use armada::summary::AgentSummary;

use super::{load_scenario, with_duration};
use crate::cli::SweepArgs;
pub use vary::{Quantity, Vary, VaryError};

/// Tracking is claimed within 1e-2 rad before this time, s.
pub const TRACKING_CLAIM_S: f64 = 1.0;
/// Mass estimates are claimed within 2 % before this time, s.
pub const MASS_CLAIM_S: f64 = 1.5;

/// Stack of a worker thread (the main thread's size, which `sim` runs on).
const WORKER_STACK: usize = 8 << 20;

/// What one case gave.
#[derive(Debug, Clone)]
pub struct Case {
    pub case: u64,
    /// The varied values, in [`vary::columns`] order.
    pub values: Vec<f64>,
    /// Per-agent figures; `None` when the case could not start. A run that
    /// failed part-way has the figures of the ticks before the failure.
    pub agents: Option<Vec<AgentSummary>>,
    /// Why the case could not be run or stopped early.
    pub error: Option<String>,
}

impl Case {
    /// Every agent tracked within 1e-2 rad before [`TRACKING_CLAIM_S`].
    pub fn tracking_claim(&self) -> bool {
        self.holds(|a| a.track_settle_1e2, TRACKING_CLAIM_S)
    }

    /// Every agent's masses were within 2 % before [`MASS_CLAIM_S`].
    pub fn mass_claim(&self) -> bool {
        self.holds(|a| a.mass_settle_s_2pct, MASS_CLAIM_S)
    }

    fn holds(&self, settle: fn(&AgentSummary) -> Option<f64>, by: f64) -> bool {
        self.error.is_none()
            && self
                .agents
                .as_ref()
                .is_some_and(|a| a.iter().all(|a| settle(a).is_some_and(|t| t < by)))
    }
}

pub fn run(args: &SweepArgs) -> Result<()> {
    let varies = Vary::parse_all(&args.vary)?;
    if args.cases == 0 {
        bail!("--cases must be >= 1");
    }
    let jobs = match args.jobs {
        Some(0) => bail!("--jobs must be >= 1"),
        Some(j) => j,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let scenario = with_duration(
        load_scenario(args.scenario.scenario.as_deref())?,
        args.duration,
    )?;
    let dir = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("out/{}-sweep", scenario.name)));
    output::create_dir(&dir)?;
    tracing::debug!(scenario = %scenario.name, cases = args.cases, jobs, dir = %dir.display(), "sweep");

    let started = Instant::now();
    let cases = sweep(&scenario, &varies, args.seed, args.cases, jobs)?;
    let wall = started.elapsed();

    let sweep = results::Sweep {
        scenario: &scenario,
        varies: &varies,
        seed: args.seed,
        jobs: jobs.min(args.cases.try_into().unwrap_or(usize::MAX)),
        wall,
        cases: &cases,
    };
    sweep.write_csv(&dir.join("sweep.csv"))?;
    let stats = sweep.stats();
    results::write_json(&dir.join("sweep.json"), &stats)?;
    sweep.draw(&dir.join("settle.png"))?;
    print!("{}", results::table(&stats, &dir.display().to_string()));
    Ok(())
}

/// Runs `count` cases on `jobs` worker threads; the result is in case order.
pub fn sweep(
    base: &Scenario,
    varies: &[Vary],
    seed: u64,
    count: u64,
    jobs: usize,
) -> Result<Vec<Case>> {
    let slots = usize::try_from(count).context("--cases is too large")?;
    let jobs = jobs.clamp(1, slots);
    let next = AtomicU64::new(0);
    let mut cases: Vec<Option<Case>> = vec![None; slots];
    let mut bar = std::io::stderr()
        .is_terminal()
        .then(|| Bar::new(count, jobs));
    std::thread::scope(|scope| -> Result<()> {
        let (tx, rx) = mpsc::channel::<Case>();
        for w in 0..jobs {
            let tx = tx.clone();
            let next = &next;
            std::thread::Builder::new()
                .name(format!("sweep-{w}"))
                .stack_size(WORKER_STACK)
                .spawn_scoped(scope, move || {
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= count || tx.send(run_case(base, varies, seed, i)).is_err() {
                            break;
                        }
                    }
                })
                .context("cannot start a sweep worker thread")?;
        }
        drop(tx);
        for (done, case) in rx.iter().enumerate() {
            let slot = usize::try_from(case.case).context("case index")?;
            cases[slot] = Some(case);
            if let Some(bar) = bar.as_mut() {
                bar.show(done as u64 + 1);
            }
        }
        Ok(())
    })?;
    cases
        .into_iter()
        .enumerate()
        .map(|(i, c)| c.with_context(|| format!("case {i} returned no result")))
        .collect()
}

/// Perturbs, validates and runs case `case`; never panics.
pub fn run_case(base: &Scenario, varies: &[Vary], seed: u64, case: u64) -> Case {
    let (scenario, values) = vary::perturb(base, varies, seed, case);
    let (agents, error) = match scenario.check_agents() {
        Err(e) => (None, Some(e.to_string())),
        Ok(()) => match catch_unwind(AssertUnwindSafe(|| lockstep(&scenario))) {
            Ok(outcome) => outcome,
            Err(panic) => {
                let why = panic
                    .downcast_ref::<&str>()
                    .map(|s| (*s).to_owned())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "unknown panic".into());
                (None, Some(format!("the run panicked: {why}")))
            }
        },
    };
    Case {
        case,
        values,
        agents,
        error,
    }
}

/// One lockstep run without CSV: the per-agent summary, and the error.
fn lockstep(s: &Scenario) -> (Option<Vec<AgentSummary>>, Option<String>) {
    let mut recorder = match Recorder::new(s, None) {
        Ok(r) => r,
        Err(e) => return (None, Some(format!("recorder: {e}"))),
    };
    let run = armada::sim::simulate_scenario(s, s.ticks(), Some(&mut recorder), None);
    if let Err(SimError::Scenario(e)) = &run {
        return (None, Some(e.to_string()));
    }
    match (recorder.finish(s), run) {
        (Ok(summary), Ok(_)) => (Some(summary.agents), None),
        (Ok(summary), Err(e)) => (Some(summary.agents), Some(e.to_string())),
        (Err(e), _) => (None, Some(format!("summary: {e}"))),
    }
}

/// A progress bar on stderr.
struct Bar {
    total: u64,
    jobs: usize,
    started: Instant,
    shown: Option<Instant>,
}

impl Bar {
    fn new(total: u64, jobs: usize) -> Self {
        Self {
            total,
            jobs,
            started: Instant::now(),
            shown: None,
        }
    }

    /// Redraws at most 20 times a second, and at the end.
    fn show(&mut self, done: u64) {
        let now = Instant::now();
        let last = done == self.total;
        if !last
            && self
                .shown
                .is_some_and(|t| now - t < Duration::from_millis(50))
        {
            return;
        }
        self.shown = Some(now);
        let width = 40;
        let filled = (done * width / self.total.max(1)) as usize;
        let mut line = format!(
            "\r[{}{}] {done}/{} cases, {} jobs, {:.1} s",
            "#".repeat(filled),
            " ".repeat(width as usize - filled),
            self.total,
            self.jobs,
            self.started.elapsed().as_secs_f64()
        );
        if last {
            line.push('\n');
        }
        let mut err = std::io::stderr().lock();
        let _ = err.write_all(line.as_bytes());
        let _ = err.flush();
    }
}
