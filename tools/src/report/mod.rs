//! Plots and tables from a run directory.
//!
//! [`write_report`] reads what a run left in its directory —
//! `trajectory.csv` (needed), `summary.json`, `deadline/*.hgrm` and
//! `staleness.csv` (each optional) — and writes 1200×800 PNG figures and a
//! `report.md` that tabulates the summary and links the figures:
//!
//! | file | shows | written when |
//! |---|---|---|
//! | `tracking.png` | q_{i,j}(t) of every agent over the leader's q_{0,j}, per joint (paper Fig. 1) | always |
//! | `estimates.png` | link-mass estimates θ̂_{i,j}(t) and the true masses, per link (paper Fig. 2) | `theta` columns exist |
//! | `errors.png` | ‖q_i − q_0‖ and ‖e_A,i‖ per agent, log axis, 1e-2/1e-3 bands | always |
//! | `torques.png` | τ_i and τ_c,i per agent, one line per joint | `tau` or `tauc` columns exist |
//! | `jitter.png` | per task, wake-up/execution/completion latency percentiles with the host baseline | `deadline/*.hgrm` exist |
//! | `staleness.png` | samples by age per edge | `staleness.csv` exists |
//!
//! Long runs are thinned to at most 4000 points per line, keeping each
//! bucket's minimum and maximum so chattering torques keep their band.

mod chart;
mod csv;
mod decimate;
mod error;
mod hgrm;
mod histogram;
mod jitter;
mod markdown;
mod motion;
mod staleness;
mod summary;
mod trajectory;

use std::path::{Path, PathBuf};

pub use error::ReportError;
pub(crate) use histogram::settle_histogram;

use hgrm::Distributions;
use staleness::Staleness;
use summary::Summary;
use trajectory::{Quantity, Trajectory};

/// The files [`write_report`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReportFiles {
    /// `report.md`.
    pub markdown: PathBuf,
    /// The PNG figures, in the order `report.md` shows them.
    pub figures: Vec<PathBuf>,
}

impl ReportFiles {
    /// Every path written: the figures, then `report.md`.
    pub fn paths(&self) -> impl Iterator<Item = &Path> {
        self.figures
            .iter()
            .map(PathBuf::as_path)
            .chain(std::iter::once(self.markdown.as_path()))
    }
}

/// Reads the run in `dir` and writes the figures and `report.md` into it.
///
/// All inputs are read and checked before anything is written, so a bad input
/// leaves the directory as it was.
pub fn write_report(dir: &Path) -> Result<ReportFiles, ReportError> {
    let traj = Trajectory::read(&dir.join("trajectory.csv"))?;
    let summary = Summary::read(&dir.join("summary.json"))?;
    let dists = Distributions::read(&dir.join("deadline"))?;
    let staleness = Staleness::read(&dir.join("staleness.csv"))?;

    type Job<'a> = Box<dyn FnOnce(&Path) -> Result<(), ReportError> + Send + 'a>;
    let (traj, summary) = (&traj, summary.as_ref());
    let mut jobs: Vec<(&str, Job<'_>)> = Vec::new();
    jobs.push(("tracking.png", Box::new(|p| motion::tracking(p, traj))));
    if traj.has_all(Quantity::Theta) {
        jobs.push((
            "estimates.png",
            Box::new(|p| motion::estimates(p, traj, summary)),
        ));
    }
    jobs.push(("errors.png", Box::new(|p| motion::errors(p, traj))));
    if traj.has_all(Quantity::Tau) || traj.has_all(Quantity::TauC) {
        jobs.push(("torques.png", Box::new(|p| motion::torques(p, traj))));
    }
    if !dists.is_empty() {
        jobs.push(("jitter.png", Box::new(|p| jitter::jitter(p, &dists))));
    }
    if let Some(s) = &staleness {
        jobs.push(("staleness.png", Box::new(|p| staleness::draw(p, s))));
    }

    // Figures are independent: draw them on as many threads.
    let figures: Vec<PathBuf> = jobs.iter().map(|(name, _)| dir.join(name)).collect();
    std::thread::scope(|scope| {
        let handles: Vec<_> = jobs
            .into_iter()
            .zip(&figures)
            .map(|((_, job), path)| scope.spawn(move || job(path)))
            .collect();
        handles.into_iter().zip(&figures).try_for_each(|(h, path)| {
            h.join().unwrap_or_else(|_| {
                Err(ReportError::Plot {
                    path: path.clone(),
                    reason: "the drawing thread panicked".into(),
                })
            })
        })
    })?;

    let markdown = dir.join("report.md");
    let text = markdown::render(traj, summary, &figures);
    std::fs::write(&markdown, text).map_err(|error| ReportError::Io {
        path: markdown.clone(),
        error,
    })?;
    Ok(ReportFiles { markdown, figures })
}
