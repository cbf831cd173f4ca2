//! Raw scenario → validated [`Scenario`]: every length checked against
//! `dof`, every number checked for range, every error naming its field.

use armada_agents::estimator::Discretisation;
use armada_agents::{ExchangePolicy, Graph, SignMode};
use armada_plant::math::MAX_DOF;

use super::generate::{SplitMix64, topology};
use super::raw::{PerJoint, RawEstimator, RawGains, RawHil, RawSafety, RawScenario};
use super::{
    AgentSpec, ArmSpec, EstimatorSpec, GainSpec, LeaderSpec, Scenario, ScenarioError, SineSpec,
};
use crate::hil::hardware::HilSpec;
use crate::safety::{EdgeBounds, ResumePolicy, SafetySpec};

type Result<T> = std::result::Result<T, ScenarioError>;

fn err<T>(field: impl Into<String>, reason: impl Into<String>) -> Result<T> {
    Err(ScenarioError::field(field, reason))
}

fn finite(field: &str, v: f64) -> Result<f64> {
    if v.is_finite() {
        Ok(v)
    } else {
        err(field, format!("must be finite, got {v}"))
    }
}

fn positive(field: &str, v: f64) -> Result<f64> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        err(field, format!("must be finite and > 0, got {v}"))
    }
}

fn non_negative(field: &str, v: f64) -> Result<f64> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        err(field, format!("must be finite and >= 0, got {v}"))
    }
}

/// A vector of exactly `dof` entries, each checked by `check`.
fn joints(
    field: &str,
    v: &[f64],
    dof: usize,
    check: fn(&str, f64) -> Result<f64>,
) -> Result<Vec<f64>> {
    if v.len() != dof {
        return err(
            field,
            format!("has {} entries, expected dof = {dof}", v.len()),
        );
    }
    v.iter()
        .enumerate()
        .map(|(j, &x)| check(&format!("{field}[{j}]"), x))
        .collect()
}

fn per_joint(
    field: &str,
    v: &PerJoint,
    dof: usize,
    check: fn(&str, f64) -> Result<f64>,
) -> Result<Vec<f64>> {
    match v {
        PerJoint::All(x) => Ok(vec![check(field, *x)?; dof]),
        PerJoint::Each(v) => joints(field, v, dof, check),
    }
}

fn required<'a, T>(field: &str, v: &'a Option<T>) -> Result<&'a T> {
    v.as_ref()
        .ok_or_else(|| ScenarioError::field(field, "is required (no default)"))
}

pub fn validate(raw: RawScenario) -> Result<Scenario> {
    let dof = raw.dof;
    if !(1..=MAX_DOF).contains(&dof) {
        return err("dof", format!("must be in 1..={MAX_DOF}, got {dof}"));
    }
    let period = positive("period_s", raw.period_s)?;
    let duration = positive("duration_s", raw.duration_s)?;
    if duration < period {
        return err(
            "duration_s",
            format!("{duration} s is shorter than one period ({period} s)"),
        );
    }
    let exchange = match raw.exchange.as_str() {
        "same-tick" => ExchangePolicy::SameTick,
        "previous-tick" => ExchangePolicy::PreviousTick,
        other => {
            return err(
                "exchange",
                format!("must be \"same-tick\" or \"previous-tick\", got {other:?}"),
            );
        }
    };
    let sign_mode = match (raw.sign_mode.as_str(), raw.delta) {
        ("sign", None) => SignMode::Sign,
        ("sign", Some(_)) => return err("delta", "is only meaningful with sign_mode = \"sat_r\""),
        ("sat_r", Some(d)) => SignMode::SatR {
            delta: positive("delta", d)?,
        },
        ("sat_r", None) => return err("delta", "is required with sign_mode = \"sat_r\""),
        (other, _) => {
            return err(
                "sign_mode",
                format!("must be \"sign\" or \"sat_r\", got {other:?}"),
            );
        }
    };
    if raw.substeps == 0 {
        return err("substeps", "must be >= 1");
    }

    let a = &raw.arm;
    let com = joints("arm.com", &a.com, dof, non_negative)?;
    if let Some(j) = com.iter().position(|&c| c > 1.0) {
        return err(
            format!("arm.com[{j}]"),
            format!("must be in [0, 1], got {}", com[j]),
        );
    }
    let arm = ArmSpec {
        length: joints("arm.length", &a.length, dof, positive)?,
        com,
        inertia: joints("arm.inertia", &a.inertia, dof, non_negative)?,
        gravity: non_negative("arm.gravity", a.gravity)?,
        damping: match &a.damping {
            Some(d) => per_joint("arm.damping", d, dof, non_negative)?,
            None => vec![0.0; dof],
        },
    };

    let l = &raw.leader;
    if l.reference.len() != dof {
        return err(
            "leader.reference",
            format!("has {} joints, expected dof = {dof}", l.reference.len()),
        );
    }
    let mut reference = Vec::with_capacity(dof);
    for (j, r) in l.reference.iter().enumerate() {
        let f = format!("leader.reference[{j}]");
        let terms = r
            .terms
            .iter()
            .enumerate()
            .map(|(t, s)| {
                let f = format!("{f}.terms[{t}]");
                Ok(SineSpec {
                    amplitude: finite(&format!("{f}.amplitude"), s.amplitude)?,
                    omega: finite(&format!("{f}.omega"), s.omega)?,
                    phase: finite(&format!("{f}.phase"), s.phase)?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        reference.push((finite(&format!("{f}.offset"), r.offset)?, terms));
    }
    let leader = LeaderSpec {
        masses: joints("leader.masses", &l.masses, dof, positive)?,
        kp: positive("leader.kp", l.kp)?,
        kd: positive("leader.kd", l.kd)?,
        reference,
    };

    let (graph, agents) = match (&raw.graph, &raw.network) {
        (Some(_), Some(_)) => return err("network", "give either [graph] or [network], not both"),
        (None, None) => return err("graph", "is required (or a generated [network])"),
        (Some(g), None) => {
            let graph = Graph::new(&g.adjacency, &g.pinning)
                .map_err(|e| ScenarioError::field("graph", e.to_string()))?;
            if raw.agents.len() != graph.agents() {
                return err(
                    "agents",
                    format!(
                        "has {} entries but the graph has {} agents",
                        raw.agents.len(),
                        graph.agents()
                    ),
                );
            }
            let mut agents = Vec::with_capacity(raw.agents.len());
            for (i, a) in raw.agents.iter().enumerate() {
                let f = format!("agents[{i}]");
                let dq0 = match &a.dq0 {
                    Some(v) => joints(&format!("{f}.dq0"), v, dof, finite)?,
                    None => vec![0.0; dof],
                };
                agents.push(AgentSpec {
                    masses: joints(&format!("{f}.masses"), &a.masses, dof, positive)?,
                    q0: joints(&format!("{f}.q0"), &a.q0, dof, finite)?,
                    dq0,
                    gains: gains(&f, &a.gains.over(&raw.gains), dof)?,
                    estimator: estimator(&f, &a.estimator.over(&raw.estimator), dof)?,
                });
            }
            (graph, agents)
        }
        (None, Some(n)) => {
            if !raw.agents.is_empty() {
                return err("agents", "must be empty when the network is generated");
            }
            let lo = positive("network.mass_range[0]", n.mass_range[0])?;
            let hi = positive("network.mass_range[1]", n.mass_range[1])?;
            if lo > hi {
                return err("network.mass_range", format!("[{lo}, {hi}] is empty"));
            }
            let spread = non_negative("network.q0_spread", n.q0_spread)?;
            let mut rng = SplitMix64::new(n.seed);
            let (adjacency, pinning) = topology(&n.kind, n.agents, &mut rng)?;
            let graph = Graph::new(&adjacency, &pinning)
                .map_err(|e| ScenarioError::field("network", e.to_string()))?;
            let g = gains("gains", &raw.gains, dof)?;
            let e = estimator("estimator", &raw.estimator, dof)?;
            let q_leader: Vec<f64> = leader
                .reference
                .iter()
                .map(|(offset, terms)| {
                    offset
                        + terms
                            .iter()
                            .map(|s| s.amplitude * s.phase.sin())
                            .sum::<f64>()
                })
                .collect();
            let agents = (0..n.agents)
                .map(|_| AgentSpec {
                    masses: (0..dof).map(|_| rng.uniform(lo, hi)).collect(),
                    q0: q_leader
                        .iter()
                        .map(|q| q + rng.uniform(-spread, spread))
                        .collect(),
                    dq0: vec![0.0; dof],
                    gains: g.clone(),
                    estimator: e.clone(),
                })
                .collect();
            (graph, agents)
        }
    };

    let hil = hil(&raw.hil)?;
    let safety = safety(&raw.safety, dof, period, &graph)?;

    Ok(Scenario {
        name: raw.name.unwrap_or_else(|| "unnamed".into()),
        dof,
        period,
        duration,
        exchange,
        sign_mode,
        substeps: raw.substeps,
        arm,
        leader,
        graph,
        agents,
        hil,
        safety,
    })
}

/// Keys of the `[hil]` table.
const HIL_KEYS: [&str; 6] = [
    "clock_offset_ms",
    "drift_ppm",
    "encoder_counts",
    "position_noise",
    "velocity_noise",
    "noise_seed",
];

/// Keys of the `[safety]` table that a `[hil]` table may still carry.
const SAFETY_IN_HIL: [&str; 5] = [
    "watchdog_ms",
    "resume",
    "resume_after",
    "safe_stop_damping",
    "slew_rate",
];

/// The `[hil]` table; an absent field takes its [`HilSpec`] default.
fn hil(h: &RawHil) -> Result<HilSpec> {
    if let Some(key) = h.other.keys().next() {
        if SAFETY_IN_HIL.contains(&key.as_str()) {
            return err(
                format!("hil.{key}"),
                format!(
                    "belongs to the [safety] table (`safety.{key}`): the safety layer \
                     applies to the plants of every mode"
                ),
            );
        }
        let expected: Vec<String> = HIL_KEYS.iter().map(|k| format!("`{k}`")).collect();
        return Err(ScenarioError::Parse(format!(
            "unknown field `{key}` in [hil], expected one of {}",
            expected.join(", ")
        )));
    }
    let d = HilSpec::defaults();
    let clock_offset_ms = match h.clock_offset_ms {
        Some(v) => non_negative("hil.clock_offset_ms", v)?,
        None => d.clock_offset_ms,
    };
    let drift_ppm = match h.drift_ppm {
        Some(v) if v.is_finite() && v.abs() < 1e6 => v,
        Some(v) => {
            return err(
                "hil.drift_ppm",
                format!("must be finite and in (-1e6, 1e6), got {v}"),
            );
        }
        None => d.drift_ppm,
    };
    let encoder_counts = match h.encoder_counts {
        Some(0) => {
            return err(
                "hil.encoder_counts",
                "must be >= 1 count per revolution, got 0",
            );
        }
        other => other,
    };
    let noise = |field: &str, v: Option<f64>, default: f64| match v {
        Some(v) => non_negative(field, v),
        None => Ok(default),
    };
    Ok(HilSpec {
        clock_offset_ms,
        drift_ppm,
        encoder_counts,
        position_noise: noise("hil.position_noise", h.position_noise, d.position_noise)?,
        velocity_noise: noise("hil.velocity_noise", h.velocity_noise, d.velocity_noise)?,
        noise_seed: h.noise_seed.unwrap_or(d.noise_seed),
    })
}

/// The `[safety]` table; an absent field takes its [`SafetySpec`] default.
fn safety(r: &RawSafety, dof: usize, period_s: f64, graph: &Graph) -> Result<SafetySpec> {
    let d = SafetySpec::defaults(dof);
    let watchdog_ms = match r.watchdog_ms {
        Some(v) => positive("safety.watchdog_ms", v)?,
        None => d.watchdog_ms,
    };
    let resume = match (r.resume.as_deref(), r.resume_after) {
        (Some("latch"), None) => ResumePolicy::Latch,
        (Some("latch"), Some(_)) => {
            return err(
                "safety.resume_after",
                "is only meaningful with safety.resume = \"fresh\"",
            );
        }
        (None | Some("fresh"), Some(0)) => {
            return err("safety.resume_after", "must be >= 1, got 0");
        }
        (None | Some("fresh"), Some(n)) => ResumePolicy::Fresh(n),
        (None | Some("fresh"), None) => d.resume,
        (Some(other), _) => {
            return err(
                "safety.resume",
                format!("must be \"latch\" or \"fresh\", got {other:?}"),
            );
        }
    };
    let joints = |field: &str, v: &Option<PerJoint>| {
        v.as_ref()
            .map(|v| per_joint(field, v, dof, positive))
            .transpose()
    };
    let safe_stop_damping = match &r.safe_stop_damping {
        Some(v) => per_joint("safety.safe_stop_damping", v, dof, positive)?,
        None => d.safe_stop_damping,
    };
    let max_safe_stop_ms = match r.max_safe_stop_ms {
        Some(v) => positive("safety.max_safe_stop_ms", v)?,
        None => d.max_safe_stop_ms,
    };
    let stale_input_ticks = match r.stale_input_ticks {
        Some(0) => return err("safety.stale_input_ticks", "must be >= 1 tick, got 0"),
        Some(n) => n,
        None => d.stale_input_ticks,
    };
    let input_loss_ms = r
        .input_loss_ms
        .map(|v| positive("safety.input_loss_ms", v))
        .transpose()?;
    if let Some(ms) = input_loss_ms {
        loss_bound(
            "safety.input_loss_ms",
            ms,
            stale_input_ticks,
            period_s,
            "safety.stale_input_ticks",
        )?;
    }
    let mut edges: Vec<EdgeBounds> = Vec::new();
    for (i, e) in r.edges.iter().enumerate() {
        let at = |f: &str| format!("safety.edges[{i}].{f}");
        let to =
            e.to.ok_or_else(|| ScenarioError::field(at("to"), "missing (an agent, 1-based)"))?;
        let from = e.from.ok_or_else(|| {
            ScenarioError::field(at("from"), "missing (0: the leader, else an agent)")
        })?;
        crate::safety::check_edge(graph, from, to).or_else(|(f, reason)| err(at(f), reason))?;
        if edges.iter().any(|x| x.from == from && x.to == to) {
            return err(at("from"), format!("edge {from} -> {to} is bounded twice"));
        }
        if e.stale_input_ticks.is_none() && e.input_loss_ms.is_none() {
            return err(
                at("stale_input_ticks"),
                "neither stale_input_ticks nor input_loss_ms is set: the entry bounds nothing",
            );
        }
        let stale = match e.stale_input_ticks {
            Some(0) => return err(at("stale_input_ticks"), "must be >= 1 tick, got 0"),
            Some(t) => t,
            None => stale_input_ticks,
        };
        let loss = e
            .input_loss_ms
            .map(|v| positive(&at("input_loss_ms"), v))
            .transpose()?;
        if let Some(ms) = loss.or(input_loss_ms) {
            let key = if loss.is_some() {
                at("input_loss_ms")
            } else {
                "safety.input_loss_ms".into()
            };
            let stale_key = if e.stale_input_ticks.is_some() {
                at("stale_input_ticks")
            } else {
                "safety.stale_input_ticks".into()
            };
            loss_bound(&key, ms, stale, period_s, &stale_key)?;
        }
        edges.push(EdgeBounds {
            from,
            to,
            stale_input_ticks: stale,
            input_loss_ms: loss,
        });
    }
    Ok(SafetySpec {
        watchdog_ms,
        resume,
        safe_stop_damping,
        torque_limit: joints("safety.torque_limit", &r.torque_limit)?,
        slew_rate: joints("safety.slew_rate", &r.slew_rate)?,
        max_safe_stop_ms,
        stale_input_ticks,
        input_loss_ms,
        edges,
    })
}

/// [`crate::safety::check_loss_bound`], as an error naming `key`.
fn loss_bound(key: &str, ms: f64, stale: u64, period_s: f64, stale_key: &str) -> Result<()> {
    crate::safety::check_loss_bound(ms, stale, period_s, stale_key)
        .or_else(|reason| err(key, reason))
}

/// The agents of a validated scenario, checked again field by field with
/// the rules `validate` applies to the TOML agents.
pub fn check_agents(s: &Scenario) -> Result<()> {
    let dof = s.dof;
    if s.agents.len() != s.graph.agents() {
        return err(
            "agents",
            format!(
                "has {} entries but the graph has {} agents",
                s.agents.len(),
                s.graph.agents()
            ),
        );
    }
    for (i, a) in s.agents.iter().enumerate() {
        let f = format!("agents[{i}]");
        joints(&format!("{f}.masses"), &a.masses, dof, positive)?;
        joints(&format!("{f}.q0"), &a.q0, dof, finite)?;
        joints(&format!("{f}.dq0"), &a.dq0, dof, finite)?;
        let g = &a.gains;
        let raw = RawGains {
            rho: Some(g.rho),
            lambda: Some(PerJoint::Each(g.lambda.clone())),
            k: Some(PerJoint::Each(g.k.clone())),
            eta: Some(g.eta),
            torque_limit: g.torque_limit.clone().map(PerJoint::Each),
        };
        gains(&f, &raw, dof)?;
        let e = &a.estimator;
        let raw = RawEstimator {
            kappa: Some(e.kappa),
            kff: Some(e.kff),
            w: Some(e.w),
            gamma: Some(PerJoint::Each(e.gamma.clone())),
            omega1: Some(e.omega1),
            omega2: Some(e.omega2),
            theta0: Some(PerJoint::Each(e.theta0.clone())),
            discretisation: Some(
                match e.discretisation {
                    Discretisation::Explicit => "explicit",
                    Discretisation::SemiImplicit => "semi-implicit",
                }
                .into(),
            ),
        };
        estimator(&f, &raw, dof)?;
    }
    Ok(())
}

fn gains(agent: &str, g: &RawGains, dof: usize) -> Result<GainSpec> {
    let f = |name: &str| format!("{agent}.gains.{name}");
    let rho = *required(&f("rho"), &g.rho)?;
    if !(rho > 1.0 && rho < 2.0) {
        return err(f("rho"), format!("must satisfy 1 < rho < 2, got {rho}"));
    }
    Ok(GainSpec {
        rho,
        lambda: per_joint(
            &f("lambda"),
            required(&f("lambda"), &g.lambda)?,
            dof,
            positive,
        )?,
        k: per_joint(&f("k"), required(&f("k"), &g.k)?, dof, positive)?,
        eta: positive(&f("eta"), *required(&f("eta"), &g.eta)?)?,
        torque_limit: g
            .torque_limit
            .as_ref()
            .map(|t| per_joint(&f("torque_limit"), t, dof, positive))
            .transpose()?,
    })
}

fn estimator(agent: &str, e: &RawEstimator, dof: usize) -> Result<EstimatorSpec> {
    let f = |name: &str| format!("{agent}.estimator.{name}");
    let discretisation = match e.discretisation.as_deref() {
        // Semi-implicit by default: the explicit form diverges once
        // T·Γ·ω2·λ_max(W) > 2, which a fast-moving arm reaches (see
        // agents/tests/estimator_stability.rs).
        None | Some("semi-implicit") => Discretisation::SemiImplicit,
        Some("explicit") => Discretisation::Explicit,
        Some(other) => {
            return err(
                f("discretisation"),
                format!("must be \"explicit\" or \"semi-implicit\", got {other:?}"),
            );
        }
    };
    Ok(EstimatorSpec {
        kappa: positive(&f("kappa"), *required(&f("kappa"), &e.kappa)?)?,
        kff: positive(&f("kff"), *required(&f("kff"), &e.kff)?)?,
        w: positive(&f("w"), *required(&f("w"), &e.w)?)?,
        gamma: per_joint(&f("gamma"), required(&f("gamma"), &e.gamma)?, dof, positive)?,
        omega1: positive(&f("omega1"), *required(&f("omega1"), &e.omega1)?)?,
        omega2: positive(&f("omega2"), *required(&f("omega2"), &e.omega2)?)?,
        theta0: per_joint(
            &f("theta0"),
            required(&f("theta0"), &e.theta0)?,
            dof,
            positive,
        )?,
        discretisation,
    })
}
