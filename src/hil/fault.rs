//! The fault plan of `armada hil`: seeded, recorded in the run directory and
//! replayable.
//!
//! Each `--fault` spec reads `kind:key=value,key=value` (kinds: `drop`,
//! `delay`, `stall`, `kill`, `leader-loss`, `nan`, `drift`). Times (`at`,
//! `from`, `until`) are seconds, converted to ticks with the scenario's period
//! (rounded to nearest); `ms` is milliseconds, `ticks` and `by` are ticks.
//! Every key is checked: unknown, duplicate or missing keys, ids that are not
//! in the scenario and non-finite numbers are errors quoting the whole spec.
//!
//! The queries are pure functions of the seed and their arguments (random
//! drops hash `(seed, from, to, tick)` through [`SplitMix64`]), so every
//! process of a run, and every replay, sees the same faults.

use std::ops::Range;
use std::path::Path;
use std::time::Duration;

use crate::scenario::{Scenario, SplitMix64};

/// The file [`FaultPlan::write`] records and [`FaultPlan::load`] replays.
pub const FAULTS_FILE: &str = "faults.toml";

/// One injected fault (ticks are controller ticks of the run).
#[derive(Debug, Clone, PartialEq)]
pub enum Fault {
    /// Messages from `from` to `to` (agent ids; 0 = leader) are lost, with probability `p` each tick, or every tick of `window` (ticks, half-open), or both (p within window).
    Drop {
        from: u32,
        to: u32,
        p: f64,
        window: Option<Range<u64>>,
    },
    /// Messages on the edge are used `by` ticks late (within `window` if set).
    Delay {
        from: u32,
        to: u32,
        by: u64,
        window: Option<Range<u64>>,
    },
    /// Agent `agent` does not run for `ms` milliseconds starting at tick `at`.
    Stall { agent: u32, at: u64, ms: u64 },
    /// The agent's process is killed with SIGKILL at tick `at`.
    Kill { agent: u32, at: u64 },
    /// The leader publishes nothing in ticks [at, at + ticks).
    LeaderLoss { at: u64, ticks: u64 },
    /// Plant `plant` (0 = leader's arm, i = agent i's arm) publishes NaN measurements in ticks [at, at + ticks).
    NanBurst { plant: u32, at: u64, ticks: u64 },
    /// The plant host's clock runs fast by `ppm` parts per million (negative = slow).
    Drift { ppm: f64 },
}

/// A fault-plan error: a `--fault` spec naming its offending key, or an unreadable `faults.toml`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FaultError {
    /// A `--fault` spec is invalid; `key` is the offending key (`kind` for the kind itself).
    #[error("--fault {spec:?}: {reason}")]
    Spec {
        spec: String,
        key: String,
        reason: String,
    },
    /// `faults.toml` could not be read.
    #[error("{path}: {reason}")]
    Io { path: String, reason: String },
    /// `faults.toml` is not a valid fault record.
    #[error("{path} is not a valid fault record: {reason}")]
    Parse { path: String, reason: String },
}

impl FaultError {
    /// The offending key of a spec error (`None` for file errors).
    pub fn key(&self) -> Option<&str> {
        match self {
            Self::Spec { key, .. } => Some(key),
            Self::Io { .. } | Self::Parse { .. } => None,
        }
    }
}

/// The seeded fault plan of one run: the seed, the original specs, the parsed faults.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultPlan {
    seed: u64,
    specs: Vec<String>,
    faults: Vec<Fault>,
}

/// Largest total clock drift accepted (a clock at -1e6 ppm would stop).
const MAX_DRIFT_PPM: f64 = 100_000.0;

impl FaultPlan {
    /// Parses and validates `--fault` specs against the scenario (ids, edges, period).
    pub fn parse(specs: &[String], seed: u64, scenario: &Scenario) -> Result<Self, FaultError> {
        let mut faults = Vec::with_capacity(specs.len());
        let mut drift = 0.0;
        for spec in specs {
            let fault = SpecParser::new(spec, scenario)?.fault()?;
            if let Fault::Drift { ppm } = fault {
                drift += ppm;
                if drift.abs() > MAX_DRIFT_PPM {
                    return Err(spec_error(
                        spec,
                        "ppm",
                        format!("total drift must be within ±{MAX_DRIFT_PPM} ppm, got {drift} ppm"),
                    ));
                }
            }
            faults.push(fault);
        }
        Ok(Self {
            seed,
            specs: specs.to_vec(),
            faults,
        })
    }

    /// A plan without faults.
    pub fn none(seed: u64) -> Self {
        Self {
            seed,
            specs: Vec::new(),
            faults: Vec::new(),
        }
    }

    /// The seed random drops are drawn from.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The parsed faults, in spec order.
    pub fn faults(&self) -> &[Fault] {
        &self.faults
    }

    /// The original `--fault` specs, in order.
    pub fn specs(&self) -> &[String] {
        &self.specs
    }

    /// Whether the message from `from` to `to` of tick `tick` is lost (overlapping drops on one edge: the largest p).
    pub fn drops(&self, from: u32, to: u32, tick: u64) -> bool {
        let mut p_max = 0.0_f64;
        for fault in &self.faults {
            if let Fault::Drop {
                from: f,
                to: t,
                p,
                window,
            } = fault
                && (*f, *t) == (from, to)
                && in_window(window, tick)
            {
                p_max = p_max.max(*p);
            }
        }
        if p_max >= 1.0 {
            true
        } else if p_max <= 0.0 {
            false
        } else {
            unit_hash(self.seed, from, to, tick) < p_max
        }
    }

    /// How many ticks late the message from `from` to `to` of tick `tick` is used (0 when none; overlapping delays: the largest).
    pub fn delay(&self, from: u32, to: u32, tick: u64) -> u64 {
        self.faults
            .iter()
            .filter_map(|fault| match fault {
                Fault::Delay {
                    from: f,
                    to: t,
                    by,
                    window,
                } if (*f, *t) == (from, to) && in_window(window, tick) => Some(*by),
                _ => None,
            })
            .max()
            .unwrap_or(0)
    }

    /// The stall agent `agent` starts at tick `tick`, if any (several: the longest).
    pub fn stall_starting(&self, agent: u32, tick: u64) -> Option<Duration> {
        self.faults
            .iter()
            .filter_map(|fault| match fault {
                Fault::Stall { agent: a, at, ms } if *a == agent && *at == tick => Some(*ms),
                _ => None,
            })
            .max()
            .map(Duration::from_millis)
    }

    /// The planned kills as (agent, tick), in spec order.
    pub fn kills(&self) -> impl Iterator<Item = (u32, u64)> + '_ {
        self.faults.iter().filter_map(|fault| match fault {
            Fault::Kill { agent, at } => Some((*agent, *at)),
            _ => None,
        })
    }

    /// Whether the leader publishes nothing in tick `tick`.
    pub fn leader_lost(&self, tick: u64) -> bool {
        self.faults.iter().any(|fault| match fault {
            Fault::LeaderLoss { at, ticks } => in_span(*at, *ticks, tick),
            _ => false,
        })
    }

    /// Whether plant `plant` publishes NaN measurements in tick `tick`.
    pub fn nan(&self, plant: u32, tick: u64) -> bool {
        self.faults.iter().any(|fault| match fault {
            Fault::NanBurst {
                plant: p,
                at,
                ticks,
            } => *p == plant && in_span(*at, *ticks, tick),
            _ => false,
        })
    }

    /// The plant host's clock drift in ppm: the sum of the drift faults, 0 if none.
    pub fn drift_ppm(&self) -> f64 {
        self.faults
            .iter()
            .map(|fault| match fault {
                Fault::Drift { ppm } => *ppm,
                _ => 0.0,
            })
            .sum()
    }

    /// Records the plan as `faults.toml` (`seed = …`, `specs = [ … ]`) in the run directory.
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        let record = Record {
            seed: RecordSeed::from(self.seed),
            specs: self.specs.clone(),
        };
        let body = toml::to_string(&record).map_err(std::io::Error::other)?;
        let mut text = String::from(
            "# Fault plan of this `armada hil` run: the seed and the --fault specs, in order.\n",
        );
        text.push_str(&body);
        std::fs::write(dir.join(FAULTS_FILE), text)
    }

    /// Re-reads `faults.toml` from a run directory and re-parses its specs (replay).
    pub fn load(dir: &Path, scenario: &Scenario) -> Result<Self, FaultError> {
        let path = dir.join(FAULTS_FILE);
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(&path).map_err(|e| FaultError::Io {
            path: shown.clone(),
            reason: e.to_string(),
        })?;
        let record: Record = toml::from_str(&text).map_err(|e| FaultError::Parse {
            path: shown.clone(),
            reason: e.to_string(),
        })?;
        let seed = record.seed.value().ok_or_else(|| FaultError::Parse {
            path: shown,
            reason: "`seed` must be an unsigned 64-bit integer".into(),
        })?;
        Self::parse(&record.specs, seed, scenario)
    }
}

/// The contents of `faults.toml`.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Record {
    seed: RecordSeed,
    specs: Vec<String>,
}

/// A seed in TOML: an integer, or a decimal string above `i64::MAX` (TOML integers are i64).
#[derive(Debug, serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
enum RecordSeed {
    Int(i64),
    Text(String),
}

impl From<u64> for RecordSeed {
    fn from(seed: u64) -> Self {
        i64::try_from(seed).map_or_else(|_| Self::Text(seed.to_string()), Self::Int)
    }
}

impl RecordSeed {
    fn value(&self) -> Option<u64> {
        match self {
            Self::Int(i) => u64::try_from(*i).ok(),
            Self::Text(s) => s.parse().ok(),
        }
    }
}

/// Uniform in [0, 1), a pure function of (seed, from, to, tick).
fn unit_hash(seed: u64, from: u32, to: u32, tick: u64) -> f64 {
    let edge = (u64::from(from) << 32) | u64::from(to);
    let mixed = SplitMix64::new(seed ^ edge).next_u64();
    SplitMix64::new(mixed ^ tick).uniform(0.0, 1.0)
}

fn in_window(window: &Option<Range<u64>>, tick: u64) -> bool {
    window.as_ref().is_none_or(|w| w.contains(&tick))
}

fn in_span(at: u64, ticks: u64, tick: u64) -> bool {
    tick >= at && tick < at.saturating_add(ticks)
}

fn spec_error(spec: &str, key: &str, reason: impl Into<String>) -> FaultError {
    FaultError::Spec {
        spec: spec.to_string(),
        key: key.to_string(),
        reason: reason.into(),
    }
}

const KINDS: &str = "drop, delay, stall, kill, leader-loss, nan or drift";

/// One spec split into its kind and key=value pairs, checked key by key.
struct SpecParser<'a> {
    spec: &'a str,
    kind: &'a str,
    pairs: Vec<(&'a str, &'a str)>,
    scenario: &'a Scenario,
}

impl<'a> SpecParser<'a> {
    fn new(spec: &'a str, scenario: &'a Scenario) -> Result<Self, FaultError> {
        let Some((kind, body)) = spec.split_once(':') else {
            return Err(spec_error(
                spec,
                "kind",
                format!("expected kind:key=value,... (kinds: {KINDS})"),
            ));
        };
        let kind = kind.trim();
        let allowed: &[&str] = match kind {
            "drop" => &["edge", "p", "from", "until"],
            "delay" => &["edge", "by", "from", "until"],
            "stall" => &["agent", "at", "ms"],
            "kill" => &["agent", "at"],
            "leader-loss" => &["at", "ms", "ticks"],
            "nan" => &["plant", "at", "ticks", "ms"],
            "drift" => &["ppm"],
            other => {
                return Err(spec_error(
                    spec,
                    "kind",
                    format!("unknown kind {other:?} (expected {KINDS})"),
                ));
            }
        };
        let mut pairs: Vec<(&str, &str)> = Vec::new();
        let items = Some(body).filter(|b| !b.trim().is_empty());
        for item in items.into_iter().flat_map(|b| b.split(',')) {
            let Some((key, value)) = item.split_once('=') else {
                let item = item.trim();
                return Err(spec_error(
                    spec,
                    item,
                    format!("expected key=value, got {item:?}"),
                ));
            };
            let (key, value) = (key.trim(), value.trim());
            if !allowed.contains(&key) {
                return Err(spec_error(
                    spec,
                    key,
                    format!(
                        "unknown key {key:?} for {kind} (expected {})",
                        allowed.join(", ")
                    ),
                ));
            }
            if pairs.iter().any(|&(k, _)| k == key) {
                return Err(spec_error(spec, key, format!("duplicate key {key}")));
            }
            pairs.push((key, value));
        }
        Ok(Self {
            spec,
            kind,
            pairs,
            scenario,
        })
    }

    fn err(&self, key: &str, reason: impl Into<String>) -> FaultError {
        spec_error(self.spec, key, reason)
    }

    fn get(&self, key: &str) -> Option<&'a str> {
        self.pairs.iter().find(|&&(k, _)| k == key).map(|&(_, v)| v)
    }

    fn required(&self, key: &str) -> Result<&'a str, FaultError> {
        self.get(key)
            .ok_or_else(|| self.err(key, format!("missing key {key}")))
    }

    fn fault(&self) -> Result<Fault, FaultError> {
        Ok(match self.kind {
            "drop" => {
                let (from, to) = self.edge()?;
                let p = self.number("p")?;
                if let Some(p) = p
                    && !(0.0..=1.0).contains(&p)
                {
                    return Err(self.err("p", format!("p must be in [0, 1], got {p}")));
                }
                let window = self.window()?;
                if p.is_none() && window.is_none() {
                    return Err(self.err(
                        "p",
                        "missing key p (or a window from=…,until=…; both: p within the window)",
                    ));
                }
                Fault::Drop {
                    from,
                    to,
                    p: p.unwrap_or(1.0),
                    window,
                }
            }
            "delay" => {
                let (from, to) = self.edge()?;
                let by = self.positive("by", "ticks")?;
                let window = self.window()?;
                Fault::Delay {
                    from,
                    to,
                    by,
                    window,
                }
            }
            "stall" => Fault::Stall {
                agent: self.agent()?,
                at: self.at()?,
                ms: self.positive("ms", "ms")?,
            },
            "kill" => Fault::Kill {
                agent: self.agent()?,
                at: self.at()?,
            },
            "leader-loss" => Fault::LeaderLoss {
                at: self.at()?,
                ticks: self.span()?,
            },
            "nan" => Fault::NanBurst {
                plant: self.plant()?,
                at: self.at()?,
                ticks: self.span()?,
            },
            // The only other kind `new` accepts.
            _ => {
                let ppm = self.number("ppm")?;
                Fault::Drift {
                    ppm: ppm.ok_or_else(|| self.err("ppm", "missing key ppm"))?,
                }
            }
        })
    }

    /// A finite real, if the key is given.
    fn number(&self, key: &str) -> Result<Option<f64>, FaultError> {
        let Some(text) = self.get(key) else {
            return Ok(None);
        };
        let value: f64 = text
            .parse()
            .map_err(|_| self.err(key, format!("{key} must be a number, got {text:?}")))?;
        if !value.is_finite() {
            return Err(self.err(key, format!("{key} must be finite, got {text}")));
        }
        Ok(Some(value))
    }

    /// A non-negative integer, if the key is given.
    fn integer(&self, key: &str) -> Result<Option<u64>, FaultError> {
        let Some(text) = self.get(key) else {
            return Ok(None);
        };
        text.parse().map(Some).map_err(|_| {
            self.err(
                key,
                format!("{key} must be a non-negative integer, got {text:?}"),
            )
        })
    }

    /// A required integer >= 1.
    fn positive(&self, key: &str, unit: &str) -> Result<u64, FaultError> {
        self.required(key)?;
        match self.integer(key)? {
            Some(v) if v >= 1 => Ok(v),
            _ => Err(self.err(key, format!("{key} must be at least 1 {unit}, got 0"))),
        }
    }

    /// A time in seconds (>= 0), as the nearest tick, if the key is given.
    fn time(&self, key: &str) -> Result<Option<u64>, FaultError> {
        let Some(s) = self.number(key)? else {
            return Ok(None);
        };
        if s < 0.0 {
            return Err(self.err(key, format!("{key} must be >= 0 s, got {s}")));
        }
        Ok(Some((s / self.scenario.period).round() as u64))
    }

    fn at(&self) -> Result<u64, FaultError> {
        self.required("at")?;
        self.time("at").map(|t| t.unwrap_or(0))
    }

    /// `from=…,until=…` (both or neither), as a non-empty half-open tick range.
    fn window(&self) -> Result<Option<Range<u64>>, FaultError> {
        match (self.time("from")?, self.time("until")?) {
            (None, None) => Ok(None),
            (Some(_), None) => Err(self.err("until", "missing key until (from needs until)")),
            (None, Some(_)) => Err(self.err("from", "missing key from (until needs from)")),
            (Some(from), Some(until)) if until <= from => Err(self.err(
                "until",
                format!("until must be at least one tick after from (ticks {from} and {until})"),
            )),
            (Some(from), Some(until)) => Ok(Some(from..until)),
        }
    }

    /// A duration given as `ticks=…` or `ms=…` (exactly one), in ticks >= 1.
    fn span(&self) -> Result<u64, FaultError> {
        match (self.get("ticks"), self.get("ms")) {
            (Some(_), Some(_)) => Err(self.err("ms", "give ticks or ms, not both")),
            (None, None) => Err(self.err(
                self.span_key(),
                format!("missing key {} (or {})", self.span_key(), self.span_other()),
            )),
            (Some(_), None) => self.positive("ticks", "tick"),
            (None, Some(_)) => {
                let ms = self.positive("ms", "ms")?;
                let ticks = (ms as f64 * 1e-3 / self.scenario.period).round() as u64;
                if ticks == 0 {
                    return Err(self.err(
                        "ms",
                        format!(
                            "ms={ms} is less than one tick ({} ms)",
                            self.scenario.period * 1e3
                        ),
                    ));
                }
                Ok(ticks)
            }
        }
    }

    /// The duration key documented for this kind.
    fn span_key(&self) -> &'static str {
        if self.kind == "nan" { "ticks" } else { "ms" }
    }

    fn span_other(&self) -> &'static str {
        if self.kind == "nan" { "ms" } else { "ticks" }
    }

    fn agent_count(&self) -> u32 {
        u32::try_from(self.scenario.agent_count()).unwrap_or(u32::MAX)
    }

    /// An id in `lo..=N`.
    fn id(&self, key: &str, lo: u32, what: &str) -> Result<u32, FaultError> {
        self.required(key)?;
        let n = self.agent_count();
        match self.integer(key)? {
            Some(id) if id >= u64::from(lo) && id <= u64::from(n) => Ok(id as u32),
            _ => Err(self.err(
                key,
                format!(
                    "{key} must be one of {what} {lo}..={n}, got {}",
                    self.get(key).unwrap_or_default()
                ),
            )),
        }
    }

    fn agent(&self) -> Result<u32, FaultError> {
        self.id("agent", 1, "the agents")
    }

    fn plant(&self) -> Result<u32, FaultError> {
        self.id("plant", 0, "the plants (0 = leader's arm)")
    }

    /// `edge=from->to`: `to` must listen to `from` (0 = leader: `to` is pinned).
    fn edge(&self) -> Result<(u32, u32), FaultError> {
        let text = self.required("edge")?;
        let parsed = text.split_once("->").and_then(|(f, t)| {
            Some((f.trim().parse::<u32>().ok()?, t.trim().parse::<u32>().ok()?))
        });
        let Some((from, to)) = parsed else {
            return Err(self.err(
                "edge",
                format!("edge must be from->to (agent ids, 0 = leader), got {text:?}"),
            ));
        };
        let n = self.agent_count();
        if to == 0 || to > n {
            let whom = if to == 0 {
                "the leader listens to no one".to_string()
            } else {
                format!("agents are 1..={n}")
            };
            return Err(self.err(
                "edge",
                format!("edge {from}->{to} is not in the graph ({whom})"),
            ));
        }
        let graph = &self.scenario.graph;
        let i = (to - 1) as usize;
        let pinned = graph.pinning(i) > 0.0;
        let listens = if from == 0 {
            pinned
        } else {
            graph
                .in_neighbours(i)
                .iter()
                .any(|&(j, _)| j + 1 == from as usize)
        };
        if !listens {
            let mut sources: Vec<String> = graph
                .in_neighbours(i)
                .iter()
                .map(|&(j, _)| (j + 1).to_string())
                .collect();
            if pinned {
                sources.push("the leader".into());
            }
            let whom = match sources.as_slice() {
                [] => format!("agent {to} listens to no one"),
                [one] => format!("agent {to} listens to {one}"),
                [init @ .., last] => {
                    format!("agent {to} listens to {} and {last}", init.join(", "))
                }
            };
            return Err(self.err(
                "edge",
                format!("edge {from}->{to} is not in the graph ({whom})"),
            ));
        }
        Ok((from, to))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn specs(list: &[&str]) -> Vec<String> {
        list.iter().map(|s| s.to_string()).collect()
    }

    fn plan(list: &[&str], seed: u64) -> FaultPlan {
        FaultPlan::parse(&specs(list), seed, &Scenario::paper()).unwrap()
    }

    fn error(spec: &str) -> FaultError {
        FaultPlan::parse(&specs(&[spec]), 7, &Scenario::paper()).unwrap_err()
    }

    const EXAMPLES: [&str; 8] = [
        "drop:edge=2->1,p=0.05",
        "drop:edge=2->1,from=1.0,until=1.2",
        "delay:edge=2->1,by=3",
        "stall:agent=1,at=2.0,ms=50",
        "kill:agent=1,at=2.0",
        "leader-loss:at=1.0,ms=200",
        "nan:plant=2,at=1.0,ticks=20",
        "drift:ppm=200",
    ];

    #[test]
    fn every_example_parses() {
        let p = plan(&EXAMPLES, 1);
        assert_eq!(p.seed(), 1);
        assert_eq!(p.specs(), specs(&EXAMPLES).as_slice());
        assert_eq!(
            p.faults(),
            &[
                Fault::Drop {
                    from: 2,
                    to: 1,
                    p: 0.05,
                    window: None
                },
                Fault::Drop {
                    from: 2,
                    to: 1,
                    p: 1.0,
                    window: Some(1000..1200)
                },
                Fault::Delay {
                    from: 2,
                    to: 1,
                    by: 3,
                    window: None
                },
                Fault::Stall {
                    agent: 1,
                    at: 2000,
                    ms: 50
                },
                Fault::Kill { agent: 1, at: 2000 },
                Fault::LeaderLoss {
                    at: 1000,
                    ticks: 200
                },
                Fault::NanBurst {
                    plant: 2,
                    at: 1000,
                    ticks: 20
                },
                Fault::Drift { ppm: 200.0 },
            ]
        );
    }

    #[test]
    fn more_forms_parse() {
        let p = plan(
            &[
                "drop:edge=0->2,p=0.5,from=0.5,until=1.0",
                "delay:edge=0->2,by=2,from=1,until=2",
                "leader-loss:at=0,ticks=5",
                "nan:plant=0,at=3,ms=10",
                " drift : ppm = -50 ",
            ],
            3,
        );
        assert_eq!(
            p.faults()[0],
            Fault::Drop {
                from: 0,
                to: 2,
                p: 0.5,
                window: Some(500..1000)
            }
        );
        assert_eq!(
            p.faults()[3],
            Fault::NanBurst {
                plant: 0,
                at: 3000,
                ticks: 10
            }
        );
        assert_eq!(p.drift_ppm(), -50.0);
        assert!(p.leader_lost(4) && !p.leader_lost(5));
        assert_eq!(p.delay(0, 2, 999), 0);
        assert_eq!(p.delay(0, 2, 1000), 2);
        assert_eq!(p.delay(0, 2, 2000), 0);
    }

    #[test]
    fn error_messages_quote_the_spec_and_name_the_key() {
        assert_eq!(
            error("drop:edge=9->1,p=0.05").to_string(),
            "--fault \"drop:edge=9->1,p=0.05\": edge 9->1 is not in the graph \
             (agent 1 listens to 2)"
        );
        assert_eq!(
            error("stall:agent=1,at=2.0").to_string(),
            "--fault \"stall:agent=1,at=2.0\": missing key ms"
        );
        assert_eq!(
            error("drop:edge=2->1,p=1.5").to_string(),
            "--fault \"drop:edge=2->1,p=1.5\": p must be in [0, 1], got 1.5"
        );
        assert_eq!(
            error("drop:edge=0->1,p=0.1").to_string(),
            "--fault \"drop:edge=0->1,p=0.1\": edge 0->1 is not in the graph \
             (agent 1 listens to 2)"
        );
        assert_eq!(
            error("drop:edge=1->2,p=0.1").to_string(),
            "--fault \"drop:edge=1->2,p=0.1\": edge 1->2 is not in the graph \
             (agent 2 listens to the leader)"
        );
    }

    #[test]
    fn each_error_names_its_key() {
        let cases = [
            ("drop:edge=9->1,p=0.05", "edge"),
            ("drop:edge=2->0,p=0.05", "edge"),
            ("drop:edge=2->3,p=0.05", "edge"),
            ("drop:edge=2-1,p=0.05", "edge"),
            ("drop:p=0.05", "edge"),
            ("drop:edge=2->1", "p"),
            ("drop:edge=2->1,p=1.5", "p"),
            ("drop:edge=2->1,p=-0.1", "p"),
            ("drop:edge=2->1,p=NaN", "p"),
            ("drop:edge=2->1,p=inf", "p"),
            ("drop:edge=2->1,p=x", "p"),
            ("drop:edge=2->1,p=0.1,p=0.2", "p"),
            ("drop:edge=2->1,from=1.0", "until"),
            ("drop:edge=2->1,until=1.0", "from"),
            ("drop:edge=2->1,from=1.0,until=1.0", "until"),
            ("drop:edge=2->1,from=-1.0,until=1.0", "from"),
            ("drop:edge=2->1,p=0.1,q=2", "q"),
            ("drop:edge=2->1,p=0.1,", ""),
            ("delay:edge=2->1", "by"),
            ("delay:edge=2->1,by=0", "by"),
            ("delay:edge=2->1,by=1.5", "by"),
            ("stall:agent=1,at=2.0", "ms"),
            ("stall:agent=1,ms=50", "at"),
            ("stall:at=1,ms=50", "agent"),
            ("stall:agent=0,at=1,ms=50", "agent"),
            ("stall:agent=3,at=1,ms=50", "agent"),
            ("stall:agent=1,at=1,ms=0", "ms"),
            ("stall:agent=1,at=1,ms=-5", "ms"),
            ("stall:agent=1,at=inf,ms=5", "at"),
            ("kill:agent=1", "at"),
            ("kill:agent=-1,at=1", "agent"),
            ("kill:agent=1,at=1,ms=3", "ms"),
            ("leader-loss:at=1.0", "ms"),
            ("leader-loss:at=1.0,ms=200,ticks=3", "ms"),
            ("leader-loss:at=1.0,ms=0", "ms"),
            ("nan:plant=3,at=1.0,ticks=20", "plant"),
            ("nan:plant=1,at=1.0", "ticks"),
            ("nan:plant=1,at=1.0,ticks=0", "ticks"),
            ("drift:", "ppm"),
            ("kill:", "agent"),
            ("drift:ppm=nan", "ppm"),
            ("drift:ppm=2000000", "ppm"),
            ("drift:ppb=3", "ppb"),
            ("boom:agent=1", "kind"),
            ("kill", "kind"),
            ("", "kind"),
        ];
        for (spec, key) in cases {
            let e = error(spec);
            assert_eq!(e.key(), Some(key), "{spec}: {e}");
            let text = e.to_string();
            assert!(text.starts_with(&format!("--fault {spec:?}: ")), "{text}");
            assert!(text.contains(key), "{spec}: {text} does not name {key}");
        }
    }

    #[test]
    fn drift_total_is_bounded() {
        let e = FaultPlan::parse(
            &specs(&["drift:ppm=60000", "drift:ppm=60000"]),
            0,
            &Scenario::paper(),
        )
        .unwrap_err();
        assert_eq!(e.key(), Some("ppm"));
        assert_eq!(
            plan(&["drift:ppm=200", "drift:ppm=-50"], 0).drift_ppm(),
            150.0
        );
    }

    #[test]
    fn random_drops_are_seeded_and_near_p() {
        const TICKS: u64 = 100_000;
        let pattern = |seed| {
            let p = plan(&["drop:edge=2->1,p=0.05"], seed);
            (0..TICKS).map(|k| p.drops(2, 1, k)).collect::<Vec<_>>()
        };
        let a = pattern(42);
        let dropped = a.iter().filter(|&&d| d).count() as f64 / TICKS as f64;
        assert!((0.04..=0.06).contains(&dropped), "dropped {dropped}");
        assert_eq!(a, pattern(42));
        assert_ne!(a, pattern(43));
        // Other edges are untouched.
        let p = plan(&["drop:edge=2->1,p=0.05"], 42);
        assert!((0..TICKS).all(|k| !p.drops(0, 2, k) && !p.drops(1, 2, k)));
    }

    #[test]
    fn random_drops_within_a_window() {
        let p = plan(&["drop:edge=0->2,p=0.5,from=1.0,until=2.0"], 9);
        assert!((0..1000).chain(2000..5000).all(|k| !p.drops(0, 2, k)));
        let hit = (1000..2000).filter(|&k| p.drops(0, 2, k)).count();
        assert!((400..=600).contains(&hit), "{hit}");
    }

    #[test]
    fn window_only_drops_hit_exactly_the_window() {
        let p = plan(&["drop:edge=2->1,from=1.0,until=1.2"], 5);
        let hit: Vec<u64> = (0..5000).filter(|&k| p.drops(2, 1, k)).collect();
        assert_eq!(hit, (1000..1200).collect::<Vec<_>>());
    }

    #[test]
    fn spans_and_events() {
        let p = plan(&EXAMPLES, 11);
        assert_eq!(p.stall_starting(1, 2000), Some(Duration::from_millis(50)));
        assert_eq!(p.stall_starting(1, 2001), None);
        assert_eq!(p.kills().collect::<Vec<_>>(), vec![(1, 2000)]);
        assert!(!p.leader_lost(999) && p.leader_lost(1000) && p.leader_lost(1199));
        assert!(!p.leader_lost(1200));
        assert!(!p.nan(2, 999) && p.nan(2, 1000) && p.nan(2, 1019) && !p.nan(2, 1020));
        assert_eq!(p.delay(2, 1, 0), 3);
        assert_eq!(p.drift_ppm(), 200.0);
    }

    #[test]
    fn ids_without_faults_are_untouched() {
        let p = plan(&EXAMPLES, 11);
        for k in [0, 1000, 1100, 2000, u64::MAX] {
            assert!(!p.drops(0, 2, k) && !p.drops(1, 2, k));
            assert_eq!(p.delay(0, 2, k), 0);
            assert_eq!(p.stall_starting(2, k), None);
            assert!(!p.nan(0, k) && !p.nan(1, k));
        }
        let none = FaultPlan::none(4);
        assert_eq!(none.seed(), 4);
        assert!(none.faults().is_empty() && none.specs().is_empty());
        for k in [0, 1000, 2000] {
            assert!(!none.drops(2, 1, k) && !none.leader_lost(k) && !none.nan(2, k));
            assert_eq!(none.delay(2, 1, k), 0);
            assert_eq!(none.stall_starting(1, k), None);
        }
        assert_eq!(none.kills().count(), 0);
        assert_eq!(none.drift_ppm(), 0.0);
    }

    fn temp_dir(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("armada-fault-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn write_then_load_round_trips() {
        let scenario = Scenario::paper();
        for (name, seed) in [("small", 12_345_u64), ("large", u64::MAX)] {
            let dir = temp_dir(name);
            let p = FaultPlan::parse(&specs(&EXAMPLES), seed, &scenario).unwrap();
            p.write(&dir).unwrap();
            let text = std::fs::read_to_string(dir.join(FAULTS_FILE)).unwrap();
            assert!(
                text.contains("seed = ") && text.contains("specs = ["),
                "{text}"
            );
            assert_eq!(FaultPlan::load(&dir, &scenario).unwrap(), p);
            FaultPlan::none(seed).write(&dir).unwrap();
            assert_eq!(
                FaultPlan::load(&dir, &scenario).unwrap(),
                FaultPlan::none(seed)
            );
            std::fs::remove_dir_all(&dir).unwrap();
        }
    }

    #[test]
    fn load_reports_bad_records() {
        let scenario = Scenario::paper();
        let dir = temp_dir("bad");
        assert!(matches!(
            FaultPlan::load(&dir, &scenario),
            Err(FaultError::Io { .. })
        ));
        std::fs::write(dir.join(FAULTS_FILE), "seed = 1\nspecs = []\nextra = 2\n").unwrap();
        assert!(matches!(
            FaultPlan::load(&dir, &scenario),
            Err(FaultError::Parse { .. })
        ));
        std::fs::write(dir.join(FAULTS_FILE), "seed = -1\nspecs = []\n").unwrap();
        assert!(matches!(
            FaultPlan::load(&dir, &scenario),
            Err(FaultError::Parse { .. })
        ));
        std::fs::write(
            dir.join(FAULTS_FILE),
            "seed = 1\nspecs = [\"kill:agent=5,at=1\"]\n",
        )
        .unwrap();
        assert_eq!(
            FaultPlan::load(&dir, &scenario).unwrap_err().key(),
            Some("agent")
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
