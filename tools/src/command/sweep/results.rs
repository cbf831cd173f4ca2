//! What a sweep writes: `sweep.csv` (one row per case), `sweep.json` and
//! the stdout table (claims met, settle-time statistics, wall time), and
//! `settle.png` (the tracking settle-time histogram).

use std::fmt::Write as _;
use std::path::Path;
use std::time::Duration;

use anyhow::{Context, Result};
use armada::scenario::Scenario;
use armada::summary::AgentSummary;
use serde::Serialize;

use super::vary::{self, Vary};
use super::{Case, MASS_CLAIM_S, TRACKING_CLAIM_S};

/// A finished sweep.
#[derive(Debug)]
pub struct Sweep<'a> {
    pub scenario: &'a Scenario,
    pub varies: &'a [Vary],
    pub seed: u64,
    pub jobs: usize,
    pub wall: Duration,
    /// In case order.
    pub cases: &'a [Case],
}

/// A CSV cell: as is, or quoted when it holds a comma, quote or line break.
fn cell(text: &str) -> String {
    if text.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text.to_owned()
    }
}

/// A float cell, shortest round trip; empty for `None`.
fn num(v: Option<f64>) -> String {
    v.map(|x| format!("{x}")).unwrap_or_default()
}

/// min, median, p95, max (nearest rank) of the settle times of the cases
/// that settled, and how many did not.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stats {
    pub settled: usize,
    /// Cases that never settled (outside the band at the last tick) or
    /// failed.
    pub never: usize,
    pub min: Option<f64>,
    pub median: Option<f64>,
    pub p95: Option<f64>,
    pub max: Option<f64>,
}

impl Stats {
    fn of(values: &[Option<f64>]) -> Self {
        let mut v: Vec<f64> = values.iter().flatten().copied().collect();
        v.sort_by(f64::total_cmp);
        let rank = |p: f64| {
            let n = v.len();
            (n > 0).then(|| v[((p * n as f64).ceil() as usize).clamp(1, n) - 1])
        };
        Self {
            settled: v.len(),
            never: values.len() - v.len(),
            min: v.first().copied(),
            median: rank(0.5),
            p95: rank(0.95),
            max: v.last().copied(),
        }
    }
}

/// The settle times of one quantity: per agent and the slowest agent.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SettleStats {
    /// Per case, the slowest agent's settle time (`never` if any agent never settled).
    pub all_agents: Stats,
    /// `agents[i]` is agent i+1.
    pub agents: Vec<Stats>,
}

/// How many cases met the claims.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Claims {
    /// Every agent within 1e-2 rad before 1 s.
    pub tracking: usize,
    /// Every agent's masses within 2 % before 1.5 s.
    pub mass: usize,
    pub both: usize,
}

/// A case that could not be run or stopped early.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Failure {
    pub case: u64,
    pub error: String,
}

/// `sweep.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SweepStats {
    pub scenario: String,
    pub seed: u64,
    pub cases: usize,
    pub jobs: usize,
    pub duration_s: f64,
    pub vary: Vec<String>,
    pub wall_s: f64,
    pub claims: Claims,
    /// Cases that could not be run or stopped early (their `error` in sweep.csv).
    pub failed: usize,
    /// The first failed case and its error.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub first_failure: Option<Failure>,
    /// Tracking settle time to 1e-2 rad, s.
    pub track_settle_s_1e2: SettleStats,
    /// Mass-estimate settle time to 2 %, s.
    pub mass_settle_s_2pct: SettleStats,
}

/// Per case, each agent's value of `settle` (`None` for a failed case).
fn settle_times(
    cases: &[Case],
    agents: usize,
    settle: fn(&AgentSummary) -> Option<f64>,
) -> Vec<Vec<Option<f64>>> {
    cases
        .iter()
        .map(|c| match (&c.agents, &c.error) {
            (Some(a), None) => a.iter().map(settle).collect(),
            _ => vec![None; agents],
        })
        .collect()
}

/// Per case, the slowest agent's settle time; `None` if any never settled.
fn slowest(times: &[Vec<Option<f64>>]) -> Vec<Option<f64>> {
    times
        .iter()
        .map(|t| {
            t.iter()
                .try_fold(0.0_f64, |acc, x| x.map(|x| acc.max(x)))
                .filter(|_| !t.is_empty())
        })
        .collect()
}

fn settle_stats(times: &[Vec<Option<f64>>], agents: usize) -> SettleStats {
    SettleStats {
        all_agents: Stats::of(&slowest(times)),
        agents: (0..agents)
            .map(|i| Stats::of(&times.iter().map(|t| t[i]).collect::<Vec<_>>()))
            .collect(),
    }
}

impl Sweep<'_> {
    fn agents(&self) -> usize {
        self.scenario.agent_count()
    }

    /// The header of `sweep.csv`.
    fn header(&self) -> Vec<String> {
        let (n, dof) = (self.agents(), self.scenario.dof);
        let mut h = vec!["case".to_string()];
        h.extend(vary::columns(self.varies, n, dof));
        h.extend((1..=n).map(|i| format!("track_settle_{i}")));
        h.extend((1..=n).map(|i| format!("mass_settle_{i}")));
        for name in ["peak_torque", "ripple"] {
            for i in 1..=n {
                h.extend((1..=dof).map(|j| format!("{name}_{i}_{j}")));
            }
        }
        h.extend(["tracking_claim", "mass_claim", "claims", "error"].map(String::from));
        h
    }

    /// One row of `sweep.csv`.
    fn row(&self, c: &Case) -> Vec<String> {
        let (n, dof) = (self.agents(), self.scenario.dof);
        let mut r = vec![c.case.to_string()];
        r.extend(c.values.iter().map(|v| format!("{v}")));
        let agents = c.agents.as_deref();
        let agent = |i: usize| agents.and_then(|a| a.get(i));
        r.extend((0..n).map(|i| num(agent(i).and_then(|a| a.track_settle_1e2))));
        r.extend((0..n).map(|i| num(agent(i).and_then(|a| a.mass_settle_s_2pct))));
        let per_joint = |r: &mut Vec<String>, f: fn(&AgentSummary) -> &Vec<f64>| {
            for i in 0..n {
                r.extend((0..dof).map(|j| num(agent(i).and_then(|a| f(a).get(j).copied()))));
            }
        };
        per_joint(&mut r, |a| &a.peak_torque_nm);
        per_joint(&mut r, |a| &a.ripple_rms_nm);
        let (track, mass) = (c.tracking_claim(), c.mass_claim());
        r.extend([track, mass, track && mass].map(|b| b.to_string()));
        r.push(cell(c.error.as_deref().unwrap_or("")));
        r
    }

    /// Writes `sweep.csv`: the same bytes for the same scenario, specs and
    /// seed, whatever the number of jobs.
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        let mut text = self.header().join(",");
        text.push('\n');
        for c in self.cases {
            text.push_str(&self.row(c).join(","));
            text.push('\n');
        }
        std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
    }

    pub fn stats(&self) -> SweepStats {
        let n = self.agents();
        let track = settle_times(self.cases, n, |a| a.track_settle_1e2);
        let mass = settle_times(self.cases, n, |a| a.mass_settle_s_2pct);
        let count = |f: fn(&Case) -> bool| self.cases.iter().filter(|c| f(c)).count();
        let failed: Vec<&Case> = self.cases.iter().filter(|c| c.error.is_some()).collect();
        SweepStats {
            scenario: self.scenario.name.clone(),
            seed: self.seed,
            cases: self.cases.len(),
            jobs: self.jobs,
            duration_s: self.scenario.duration,
            vary: self.varies.iter().map(|v| v.spec.clone()).collect(),
            wall_s: self.wall.as_secs_f64(),
            claims: Claims {
                tracking: count(Case::tracking_claim),
                mass: count(Case::mass_claim),
                both: count(|c| c.tracking_claim() && c.mass_claim()),
            },
            failed: failed.len(),
            first_failure: failed.first().map(|c| Failure {
                case: c.case,
                error: c.error.clone().unwrap_or_default(),
            }),
            track_settle_s_1e2: settle_stats(&track, n),
            mass_settle_s_2pct: settle_stats(&mass, n),
        }
    }

    /// Draws `settle.png`: the tracking settle times of the slowest agent
    /// and (up to four agents) of each agent.
    pub fn draw(&self, path: &Path) -> Result<()> {
        let n = self.agents();
        let track = settle_times(self.cases, n, |a| a.track_settle_1e2);
        let flat = |v: Vec<Option<f64>>| v.into_iter().flatten().collect::<Vec<f64>>();
        let mut sets = vec![("slowest agent".to_string(), flat(slowest(&track)))];
        if n > 1 && n <= 4 {
            for i in 0..n {
                sets.push((
                    format!("agent {}", i + 1),
                    flat(track.iter().map(|t| t[i]).collect()),
                ));
            }
        }
        let never = slowest(&track).iter().filter(|t| t.is_none()).count();
        let title = format!(
            "Tracking settle time to 1e-2 rad: {} cases of {:?}, {never} never settled",
            self.cases.len(),
            self.scenario.name
        );
        crate::report::settle_histogram(path, &title, &sets, TRACKING_CLAIM_S)?;
        Ok(())
    }
}

/// Writes `sweep.json`.
pub fn write_json(path: &Path, stats: &SweepStats) -> Result<()> {
    let text = serde_json::to_string_pretty(stats)?;
    std::fs::write(path, text + "\n").with_context(|| format!("cannot write {}", path.display()))
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |x| format!("{x:.3}"))
}

/// The stdout table.
pub fn table(s: &SweepStats, dir: &str) -> String {
    let mut t = String::new();
    let vary = if s.vary.is_empty() {
        "nothing varied".to_string()
    } else {
        s.vary
            .iter()
            .map(|v| format!("--vary {v}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let _ = writeln!(
        t,
        "{} cases of {:?} ({} s each, seed {}, {vary}) on {} jobs in {:.2} s -> {dir}",
        s.cases, s.scenario, s.duration_s, s.seed, s.jobs, s.wall_s
    );
    let _ = writeln!(
        t,
        "claims held: tracking within 1e-2 rad before {TRACKING_CLAIM_S} s {}/{n}, \
         masses within 2 % before {MASS_CLAIM_S} s {}/{n}, both {}/{n}; failed {}",
        s.claims.tracking,
        s.claims.mass,
        s.claims.both,
        s.failed,
        n = s.cases
    );
    if let Some(f) = &s.first_failure {
        let _ = writeln!(t, "first failure: case {}: {}", f.case, f.error);
    }
    let _ = writeln!(
        t,
        "{:<24} {:>7} {:>6} {:>8} {:>8} {:>8} {:>8}",
        "settle time (s)", "settled", "never", "min", "median", "p95", "max"
    );
    for (name, st) in [
        ("tracking 1e-2", &s.track_settle_s_1e2),
        ("mass 2 %", &s.mass_settle_s_2pct),
    ] {
        let rows = st
            .agents
            .iter()
            .enumerate()
            .map(|(i, a)| (format!("{name}, agent {}", i + 1), a))
            .chain(std::iter::once((
                format!("{name}, slowest"),
                &st.all_agents,
            )));
        for (label, a) in rows {
            let _ = writeln!(
                t,
                "{label:<24} {:>7} {:>6} {:>8} {:>8} {:>8} {:>8}",
                a.settled,
                a.never,
                opt(a.min),
                opt(a.median),
                opt(a.p95),
                opt(a.max)
            );
        }
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_statistics_skip_the_unsettled() {
        let v: Vec<Option<f64>> = (1..=20).map(|k| Some(f64::from(k))).chain([None]).collect();
        let s = Stats::of(&v);
        assert_eq!((s.settled, s.never), (20, 1));
        assert_eq!(
            (s.min, s.median, s.p95, s.max),
            (Some(1.0), Some(10.0), Some(19.0), Some(20.0))
        );
        let empty = Stats::of(&[None, None]);
        assert_eq!((empty.settled, empty.never, empty.median), (0, 2, None));
    }

    #[test]
    fn the_slowest_agent_settles_last_or_never() {
        let t = vec![vec![Some(0.5), Some(0.8)], vec![Some(0.5), None]];
        assert_eq!(slowest(&t), vec![Some(0.8), None]);
    }

    #[test]
    fn cells_with_commas_or_quotes_are_quoted() {
        assert_eq!(cell("plain"), "plain");
        assert_eq!(cell("a, b"), "\"a, b\"");
        assert_eq!(cell("say \"x\""), "\"say \"\"x\"\"\"");
    }
}
