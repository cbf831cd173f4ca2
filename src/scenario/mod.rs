//! Scenarios: arms, graph, gains, leader reference, initial states,
//! estimator parameters, period, duration, exchange policy and sign mode.
//!
//! A scenario is read from TOML ([`Scenario::from_toml`], unknown keys
//! rejected), validated into plain data with every length checked against
//! `dof` and every error naming its field, and then built into typed,
//! fixed-size tasks for a const dof ([`crate::system::System`]).

mod generate;
mod raw;
mod validate;

use armada_agents::estimator::Discretisation;
use armada_agents::{ExchangePolicy, Graph, SignMode};

pub use crate::hil::hardware::HilSpec;
pub use crate::safety::SafetySpec;
pub use generate::SplitMix64;
pub use raw::RawScenario;

/// The paper's Section VII example, embedded as the default scenario.
pub const PAPER_TOML: &str = include_str!("../../scenarios/paper.toml");

/// A scenario error naming the offending field (TOML path) or agent.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    #[error("scenario is not valid TOML for Armada: {0}")]
    Parse(String),
    #[error("scenario field `{field}`: {reason}")]
    Field { field: String, reason: String },
}

impl ScenarioError {
    /// The field an error names (`""` for a TOML parse error).
    pub fn field_name(&self) -> &str {
        match self {
            Self::Field { field, .. } => field,
            Self::Parse(_) => "",
        }
    }

    pub(crate) fn field(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Field {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

/// Arm geometry shared by every arm of a scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmSpec {
    pub length: Vec<f64>,
    pub com: Vec<f64>,
    pub inertia: Vec<f64>,
    pub gravity: f64,
    /// Viscous joint damping (N·m·s/rad).
    pub damping: Vec<f64>,
}

/// One sinusoid of a joint reference.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SineSpec {
    pub amplitude: f64,
    pub omega: f64,
    pub phase: f64,
}

/// The leader.
#[derive(Debug, Clone, PartialEq)]
pub struct LeaderSpec {
    pub masses: Vec<f64>,
    pub kp: f64,
    pub kd: f64,
    /// Per joint: offset and terms.
    pub reference: Vec<(f64, Vec<SineSpec>)>,
}

/// Control gains of one agent.
#[derive(Debug, Clone, PartialEq)]
pub struct GainSpec {
    pub rho: f64,
    pub lambda: Vec<f64>,
    pub k: Vec<f64>,
    pub eta: f64,
    pub torque_limit: Option<Vec<f64>>,
}

/// Estimator parameters of one agent.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimatorSpec {
    pub kappa: f64,
    pub kff: f64,
    pub w: f64,
    pub gamma: Vec<f64>,
    pub omega1: f64,
    pub omega2: f64,
    pub theta0: Vec<f64>,
    pub discretisation: Discretisation,
}

/// One follower agent: its arm's true masses, start, gains, estimator.
#[derive(Debug, Clone, PartialEq)]
pub struct AgentSpec {
    pub masses: Vec<f64>,
    pub q0: Vec<f64>,
    pub dq0: Vec<f64>,
    pub gains: GainSpec,
    pub estimator: EstimatorSpec,
}

/// A validated scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub name: String,
    pub dof: usize,
    /// Tick period T, s.
    pub period: f64,
    /// Run length, s.
    pub duration: f64,
    pub exchange: ExchangePolicy,
    pub sign_mode: SignMode,
    /// RK4 sub-steps per tick.
    pub substeps: u32,
    pub arm: ArmSpec,
    pub leader: LeaderSpec,
    pub graph: Graph,
    pub agents: Vec<AgentSpec>,
    /// Hardware-in-the-loop rehearsal settings (`[hil]`, all defaulted).
    pub hil: HilSpec,
    /// The plant's safety layer (`[safety]`, all defaulted).
    pub safety: SafetySpec,
}

impl Scenario {
    /// Parses and validates a TOML scenario.
    pub fn from_toml(text: &str) -> Result<Self, ScenarioError> {
        let raw: RawScenario =
            toml::from_str(text).map_err(|e| ScenarioError::Parse(e.to_string()))?;
        validate::validate(raw)
    }

    /// Checks the agents again with the rules of [`Scenario::from_toml`]
    /// (lengths, ranges, gains, estimator), for a scenario whose agents were
    /// changed after validation, as `armada sweep` perturbs initial states,
    /// estimates and gains. The error names the field, as parsing would.
    pub fn check_agents(&self) -> Result<(), ScenarioError> {
        validate::check_agents(self)
    }

    /// The embedded paper scenario.
    pub fn paper() -> Self {
        // The embedded file is validated by a test; a failure here is a build defect.
        Self::from_toml(PAPER_TOML).unwrap_or_else(|e| panic!("embedded paper.toml: {e}"))
    }

    /// Number of ticks in the run.
    pub fn ticks(&self) -> u64 {
        (self.duration / self.period).round() as u64
    }

    /// Number of follower agents N.
    pub fn agent_count(&self) -> usize {
        self.agents.len()
    }
}
