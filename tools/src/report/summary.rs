//! `summary.json`: the run's scalar results. Every part but the file itself
//! is optional; what is absent is left out of the report.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;

use super::ReportError;

/// The whole file.
#[derive(Debug, Default, Deserialize)]
#[serde(default)]
pub(crate) struct Summary {
    pub scenario: Option<String>,
    pub ticks: Option<u64>,
    /// Control period [s].
    pub period_s: Option<f64>,
    /// True link masses [kg], `true_masses[i - 1][j - 1]` for agent i, link j.
    pub true_masses: Option<Vec<Vec<Option<f64>>>>,
    pub agents: Vec<AgentSummary>,
    pub deadline: Option<Deadline>,
    pub misses: Vec<Miss>,
}

/// One follower's results.
#[derive(Debug, Default, Deserialize)]
#[serde(default)]
pub(crate) struct AgentSummary {
    pub id: Option<u64>,
    /// Time after which ‖q_i − q_0‖ stays below 1e-2 rad [s]; `None`: never.
    #[serde(rename = "track_settle_s_1e-2")]
    pub track_settle_1e2: Option<f64>,
    /// Same for 1e-3 rad [s].
    #[serde(rename = "track_settle_s_1e-3")]
    pub track_settle_1e3: Option<f64>,
    /// Time after which every mass estimate stays within 2 % [s].
    #[serde(rename = "mass_settle_s_2pct")]
    pub mass_settle_2pct: Option<f64>,
    /// Per link [%].
    pub final_mass_error_pct: Vec<Option<f64>>,
    /// Per joint [N·m].
    pub peak_torque_nm: Vec<Option<f64>>,
    /// Per joint [N·m].
    pub ripple_rms_nm: Vec<Option<f64>>,
}

/// Deadline statistics of the real-time run.
#[derive(Debug, Default, Deserialize)]
#[serde(default)]
pub(crate) struct Deadline {
    pub ticks: Option<u64>,
    pub missed: Option<u64>,
    pub preempted: Option<u64>,
    pub overruns: Option<u64>,
    /// task → metric → percentiles (non-histogram fields of a task, such
    /// as its miss counters, are skipped).
    #[serde(deserialize_with = "percentile_tasks")]
    pub tasks: BTreeMap<String, BTreeMap<String, Percentiles>>,
    /// Every classified miss of a real-time run.
    pub misses: Vec<Miss>,
    pub host_baseline: Option<Percentiles>,
    /// A deployment's: each run of each host with its own counts.
    pub runs: Vec<HostRun>,
}

/// One run of one host of a deployment, with the counts of its own
/// `deadline` section (`None`: it wrote none; only the counts are there).
#[derive(Debug, Default, Deserialize)]
#[serde(default)]
pub(crate) struct HostRun {
    pub host: Option<String>,
    pub generation: Option<u64>,
    pub counts: Option<Deadline>,
}

fn percentile_tasks<'de, D>(
    d: D,
) -> Result<BTreeMap<String, BTreeMap<String, Percentiles>>, D::Error>
where
    D: serde::Deserializer<'de>,
{
    let raw: BTreeMap<String, BTreeMap<String, serde_json::Value>> = BTreeMap::deserialize(d)?;
    Ok(raw
        .into_iter()
        .map(|(task, metrics)| {
            let metrics = metrics
                .into_iter()
                .filter(|(_, v)| v.get("p50_us").is_some())
                .filter_map(|(m, v)| serde_json::from_value(v).ok().map(|p| (m, p)))
                .collect();
            (task, metrics)
        })
        .collect())
}

/// Latency percentiles [µs].
#[derive(Debug, Default, Deserialize)]
#[serde(default)]
pub(crate) struct Percentiles {
    pub p50_us: Option<f64>,
    pub p99_us: Option<f64>,
    pub p999_us: Option<f64>,
    pub max_us: Option<f64>,
}

/// One missed deadline.
#[derive(Debug, Default, Deserialize)]
#[serde(default)]
pub(crate) struct Miss {
    pub tick: Option<u64>,
    pub task: Option<String>,
    pub class: Option<String>,
    /// [µs].
    pub lateness_us: Option<f64>,
}

impl Summary {
    /// Reads `path`; `Ok(None)` if there is no such file.
    pub(crate) fn read(path: &Path) -> Result<Option<Self>, ReportError> {
        let text = match std::fs::read_to_string(path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(error) => {
                return Err(ReportError::Io {
                    path: path.to_path_buf(),
                    error,
                });
            }
        };
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|error| ReportError::Json {
                path: path.to_path_buf(),
                error,
            })
    }

    /// True mass of agent `i`'s link `j` [kg], both 1-based.
    pub(crate) fn true_mass(&self, i: usize, j: usize) -> Option<f64> {
        let row = self.true_masses.as_ref()?.get(i.checked_sub(1)?)?;
        (*row.get(j.checked_sub(1)?)?).filter(|m| m.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimal_summary_parses_and_missing_parts_are_none() {
        let s: Summary = serde_json::from_str(
            r#"{"scenario":"x","agents":[{"id":1,
            "track_settle_s_1e-2": 1.5, "track_settle_s_1e-3": null}]}"#,
        )
        .expect("valid");
        assert_eq!(s.agents[0].track_settle_1e2, Some(1.5));
        assert_eq!(s.agents[0].track_settle_1e3, None);
        assert!(s.deadline.is_none());
        assert_eq!(s.true_mass(1, 1), None);
    }
}
