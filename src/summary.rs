//! Run metrics and `summary.json`.
//!
//! A settle time is the time after which the quantity stays inside its band
//! until the end of the run (‖q_i − q_0‖ < band; every |m̂ − m|/m < 2 %);
//! `null` when it is outside at the last tick. Ripple is the RMS of τ minus
//! its centred 21-tick moving average over the last 40 % of the run: the
//! chattering part of the torque.

use serde::Serialize;

use crate::messages::Joints;
use crate::scenario::Scenario;

const RIPPLE_HALF_WINDOW: usize = 10;

/// One agent's results.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct AgentSummary {
    pub id: usize,
    #[serde(rename = "track_settle_s_1e-2")]
    pub track_settle_1e2: Option<f64>,
    #[serde(rename = "track_settle_s_1e-3")]
    pub track_settle_1e3: Option<f64>,
    pub mass_settle_s_2pct: Option<f64>,
    pub final_tracking_error_rad: f64,
    pub final_mass_error_pct: Vec<f64>,
    pub peak_torque_nm: Vec<f64>,
    pub ripple_rms_nm: Vec<f64>,
}

/// `summary.json`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Summary {
    pub scenario: String,
    pub ticks: u64,
    pub period_s: f64,
    pub exchange: String,
    pub sign_mode: String,
    pub true_masses: Vec<Vec<f64>>,
    pub agents: Vec<AgentSummary>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub deadline: Option<serde_json::Value>,
    /// `armada hil`: commands, staleness, graph health, faults and restarts.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hil: Option<serde_json::Value>,
    /// `armada deploy`: the hosts, what crossed between them, per-edge
    /// staleness and graph health.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub deployment: Option<serde_json::Value>,
    /// The safety layer: limits, safe stops, saturation, frozen adaptation.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub safety: Option<crate::safety::SafetySummary>,
    /// Why the run failed, when it did: the summary then covers the ticks
    /// recorded up to the failure.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub failed: Option<String>,
    /// Records the real-time tasks dropped because the writer's queue was
    /// full (`armada run`): so many rows, data-flow entries or misses are
    /// missing from the outputs. Never blocking the tasks has this price.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub records_dropped: Option<u64>,
    /// The earliest tick of a dropped record: the ticks before it are
    /// whole in `trajectory.csv` and `dataflow.bin`, and replay goes that far.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub first_dropped_tick: Option<u64>,
    /// Rows of `trajectory.csv` written with the cells of dropped records
    /// empty; the metrics above leave them out.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub incomplete_rows: Option<u64>,
}

#[derive(Debug, Clone)]
struct AgentMetrics {
    outside_1e2: Option<u64>,
    outside_1e3: Option<u64>,
    outside_mass: Option<u64>,
    tracking: f64,
    mass_error: Vec<f64>,
    peak: Vec<f64>,
    /// τ per tick, joint-major: torques[j][k].
    torques: Vec<Vec<f64>>,
}

/// Online metrics over trajectory rows.
#[derive(Debug, Clone)]
pub struct Metrics {
    dof: usize,
    masses: Vec<Vec<f64>>,
    agents: Vec<AgentMetrics>,
}

impl Metrics {
    pub fn new(s: &Scenario) -> Self {
        let capacity = s.ticks() as usize;
        Self {
            dof: s.dof,
            masses: s.agents.iter().map(|a| a.masses.clone()).collect(),
            agents: (0..s.agent_count())
                .map(|_| AgentMetrics {
                    outside_1e2: None,
                    outside_1e3: None,
                    outside_mass: None,
                    tracking: f64::NAN,
                    mass_error: vec![f64::NAN; s.dof],
                    peak: vec![0.0; s.dof],
                    torques: vec![Vec::with_capacity(capacity); s.dof],
                })
                .collect(),
        }
    }

    /// One row: `plants[i]` = (q, q̇, τ) of arm i, `agents[i]` = (τ_c, Θ̂, e_A) of agent i+1.
    pub fn add(
        &mut self,
        tick: u64,
        plants: &[Option<[Joints; 3]>],
        agents: &[Option<[Joints; 3]>],
    ) {
        let n = self.dof;
        let Some([q0, ..]) = plants.first().and_then(Option::as_ref) else {
            return;
        };
        for (i, m) in self.agents.iter_mut().enumerate() {
            let (Some(Some(p)), Some(Some(a))) = (plants.get(i + 1), agents.get(i)) else {
                continue;
            };
            let err = (0..n)
                .map(|j| (p[0][j] - q0[j]).powi(2))
                .sum::<f64>()
                .sqrt();
            m.tracking = err;
            // A NaN error counts as outside.
            let inside = |band: f64| err.partial_cmp(&band) == Some(std::cmp::Ordering::Less);
            if !inside(1e-2) {
                m.outside_1e2 = Some(tick);
            }
            if !inside(1e-3) {
                m.outside_1e3 = Some(tick);
            }
            let mut inside = true;
            for j in 0..n {
                let truth = self.masses[i][j];
                let e = (a[1][j] - truth).abs() / truth;
                m.mass_error[j] = 100.0 * e;
                inside &= e < 0.02;
                m.peak[j] = m.peak[j].max(p[2][j].abs());
                m.torques[j].push(p[2][j]);
            }
            if !inside {
                m.outside_mass = Some(tick);
            }
        }
    }

    /// The summary after `ticks` rows.
    pub fn summary(&self, s: &Scenario, ticks: u64) -> Summary {
        let settle = |outside: Option<u64>| match outside {
            None => Some(0.0),
            Some(k) if k + 1 >= ticks => None,
            Some(k) => Some((k + 1) as f64 * s.period),
        };
        Summary {
            scenario: s.name.clone(),
            ticks,
            period_s: s.period,
            exchange: match s.exchange {
                armada_agents::ExchangePolicy::SameTick => "same-tick".into(),
                armada_agents::ExchangePolicy::PreviousTick => "previous-tick".into(),
            },
            sign_mode: match s.sign_mode {
                armada_agents::SignMode::Sign => "sign".into(),
                armada_agents::SignMode::SatR { delta } => format!("sat_r(delta={delta})"),
            },
            true_masses: self.masses.clone(),
            agents: self
                .agents
                .iter()
                .enumerate()
                .map(|(i, m)| AgentSummary {
                    id: i + 1,
                    track_settle_1e2: settle(m.outside_1e2),
                    track_settle_1e3: settle(m.outside_1e3),
                    mass_settle_s_2pct: settle(m.outside_mass),
                    final_tracking_error_rad: m.tracking,
                    final_mass_error_pct: m.mass_error.clone(),
                    peak_torque_nm: m.peak.clone(),
                    ripple_rms_nm: m.torques.iter().map(|t| ripple_rms(t)).collect(),
                })
                .collect(),
            deadline: None,
            hil: None,
            deployment: None,
            safety: None,
            failed: None,
            records_dropped: None,
            first_dropped_tick: None,
            incomplete_rows: None,
        }
    }
}

/// RMS of τ minus its centred moving average over the last 40 % of `tau`.
pub fn ripple_rms(tau: &[f64]) -> f64 {
    let w = RIPPLE_HALF_WINDOW;
    let start = (tau.len() * 3 / 5).max(w);
    let end = tau.len().saturating_sub(w);
    if start >= end {
        return f64::NAN;
    }
    let mut sum = 0.0;
    for k in start..end {
        let mean = tau[k - w..=k + w].iter().sum::<f64>() / (2 * w + 1) as f64;
        sum += (tau[k] - mean).powi(2);
    }
    (sum / (end - start) as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ripple_of_bang_bang_is_its_amplitude_and_of_a_ramp_zero() {
        let bang: Vec<f64> = (0..1000)
            .map(|k| if k % 2 == 0 { 3.0 } else { -3.0 })
            .collect();
        let r = ripple_rms(&bang);
        assert!((r - 3.0).abs() < 0.2, "{r}");
        let ramp: Vec<f64> = (0..1000).map(|k| k as f64 * 0.01).collect();
        assert!(ripple_rms(&ramp) < 1e-9);
    }
}
