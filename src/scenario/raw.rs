//! The scenario file as written (TOML, unknown keys rejected). Validation
//! into a [`super::Scenario`] happens in `validate.rs`.

use serde::Deserialize;

/// A scalar applied to every joint, or one value per joint.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(untagged)]
pub enum PerJoint {
    All(f64),
    Each(Vec<f64>),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawScenario {
    pub name: Option<String>,
    pub dof: usize,
    pub period_s: f64,
    pub duration_s: f64,
    #[serde(default = "default_exchange")]
    pub exchange: String,
    #[serde(default = "default_sign_mode")]
    pub sign_mode: String,
    pub delta: Option<f64>,
    #[serde(default = "default_substeps")]
    pub substeps: u32,
    pub arm: RawArm,
    pub leader: RawLeader,
    pub graph: Option<RawGraph>,
    pub network: Option<RawNetwork>,
    pub gains: RawGains,
    pub estimator: RawEstimator,
    #[serde(default)]
    pub agents: Vec<RawAgent>,
    /// Hardware-in-the-loop rehearsal settings; every field optional.
    #[serde(default)]
    pub hil: RawHil,
    /// The plant's safety layer; every field optional.
    #[serde(default)]
    pub safety: RawSafety,
}

fn default_exchange() -> String {
    "same-tick".into()
}
fn default_sign_mode() -> String {
    "sign".into()
}
fn default_substeps() -> u32 {
    1
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawArm {
    pub length: Vec<f64>,
    pub com: Vec<f64>,
    pub inertia: Vec<f64>,
    pub gravity: f64,
    pub damping: Option<PerJoint>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawLeader {
    pub masses: Vec<f64>,
    pub kp: f64,
    pub kd: f64,
    pub reference: Vec<RawJointReference>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawJointReference {
    #[serde(default)]
    pub offset: f64,
    pub terms: Vec<RawSine>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawSine {
    pub amplitude: f64,
    pub omega: f64,
    #[serde(default)]
    pub phase: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawGraph {
    pub adjacency: Vec<Vec<f64>>,
    pub pinning: Vec<f64>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawNetwork {
    pub kind: String,
    pub agents: usize,
    pub seed: u64,
    pub mass_range: [f64; 2],
    /// Initial joint offsets from the leader's start, uniform in ±spread, rad.
    #[serde(default = "default_spread")]
    pub q0_spread: f64,
}

fn default_spread() -> f64 {
    0.5
}

#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct RawGains {
    pub rho: Option<f64>,
    pub lambda: Option<PerJoint>,
    pub k: Option<PerJoint>,
    pub eta: Option<f64>,
    pub torque_limit: Option<PerJoint>,
}

#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct RawEstimator {
    pub kappa: Option<f64>,
    pub kff: Option<f64>,
    pub w: Option<f64>,
    pub gamma: Option<PerJoint>,
    pub omega1: Option<f64>,
    pub omega2: Option<f64>,
    pub theta0: Option<PerJoint>,
    pub discretisation: Option<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawAgent {
    pub masses: Vec<f64>,
    pub q0: Vec<f64>,
    pub dq0: Option<Vec<f64>>,
    #[serde(default)]
    pub gains: RawGains,
    #[serde(default)]
    pub estimator: RawEstimator,
}

/// The optional `[hil]` table (defaults in [`crate::hil::hardware::HilSpec`]).
/// Other keys are collected in `other` and refused by validation.
#[derive(Debug, Clone, Deserialize, Default)]
pub struct RawHil {
    pub clock_offset_ms: Option<f64>,
    pub drift_ppm: Option<f64>,
    pub encoder_counts: Option<u64>,
    pub position_noise: Option<f64>,
    pub velocity_noise: Option<f64>,
    pub noise_seed: Option<u64>,
    /// Any other key (a `[safety]` key written here, a typo): refused.
    #[serde(flatten)]
    pub other: std::collections::BTreeMap<String, toml::Value>,
}

/// The optional `[safety]` table (defaults in [`crate::safety::SafetySpec`]).
#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct RawSafety {
    pub watchdog_ms: Option<f64>,
    pub resume: Option<String>,
    pub resume_after: Option<u32>,
    pub safe_stop_damping: Option<PerJoint>,
    pub torque_limit: Option<PerJoint>,
    pub slew_rate: Option<PerJoint>,
    pub max_safe_stop_ms: Option<f64>,
    pub stale_input_ticks: Option<u64>,
    pub input_loss_ms: Option<f64>,
    /// `[[safety.edges]]`: bounds of one input edge.
    #[serde(default)]
    pub edges: Vec<RawEdgeBounds>,
}

/// One `[[safety.edges]]` entry.
#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct RawEdgeBounds {
    pub from: Option<u32>,
    pub to: Option<u32>,
    pub stale_input_ticks: Option<u64>,
    pub input_loss_ms: Option<f64>,
}

impl RawGains {
    /// Fields set here override `defaults`.
    pub fn over(&self, defaults: &RawGains) -> RawGains {
        RawGains {
            rho: self.rho.or(defaults.rho),
            lambda: self.lambda.clone().or_else(|| defaults.lambda.clone()),
            k: self.k.clone().or_else(|| defaults.k.clone()),
            eta: self.eta.or(defaults.eta),
            torque_limit: self
                .torque_limit
                .clone()
                .or_else(|| defaults.torque_limit.clone()),
        }
    }
}

impl RawEstimator {
    /// Fields set here override `defaults`.
    pub fn over(&self, defaults: &RawEstimator) -> RawEstimator {
        RawEstimator {
            kappa: self.kappa.or(defaults.kappa),
            kff: self.kff.or(defaults.kff),
            w: self.w.or(defaults.w),
            gamma: self.gamma.clone().or_else(|| defaults.gamma.clone()),
            omega1: self.omega1.or(defaults.omega1),
            omega2: self.omega2.or(defaults.omega2),
            theta0: self.theta0.clone().or_else(|| defaults.theta0.clone()),
            discretisation: self
                .discretisation
                .clone()
                .or_else(|| defaults.discretisation.clone()),
        }
    }
}
