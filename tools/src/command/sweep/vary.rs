//! `--vary` specs and the perturbed scenario of each case.
//!
//! Case i of seed s draws each varied quantity from a stream of its own,
//! seeded by a SplitMix64 hash of (s, i, quantity): its values depend on
//! nothing else (not on the number of jobs, the order cases finish in, the
//! other quantities varied or the order of the `--vary` flags).

use armada::scenario::{Scenario, SplitMix64};

/// A quantity `--vary` can perturb.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Quantity {
    /// Every agent's initial joint angles: nominal + uniform in [lo, hi].
    Q0,
    /// Every component of every agent's initial estimate Θ̂(0), uniform in [lo, hi].
    Theta0,
    /// One switching gain k_i per agent on all its joints, uniform in [lo, hi].
    K,
}

impl Quantity {
    pub fn name(self) -> &'static str {
        match self {
            Self::Q0 => "q0",
            Self::Theta0 => "theta0",
            Self::K => "k",
        }
    }

    /// Tag of the quantity's random stream.
    fn stream(self) -> u64 {
        match self {
            Self::Q0 => 1,
            Self::Theta0 => 2,
            Self::K => 3,
        }
    }

    /// Whether one value covers all joints of an agent.
    fn per_agent(self) -> bool {
        self == Self::K
    }
}

/// One parsed `--vary` spec.
#[derive(Debug, Clone, PartialEq)]
pub struct Vary {
    pub quantity: Quantity,
    /// Bounds of the uniform draw: an offset for `q0`, the value otherwise.
    pub lo: f64,
    pub hi: f64,
    /// The spec as given.
    pub spec: String,
}

/// A `--vary` spec that cannot be used; names the spec.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("--vary {spec:?}: {reason}")]
pub struct VaryError {
    pub spec: String,
    pub reason: String,
}

/// A bound: a finite number >= 0.
fn bound(text: &str, what: &str) -> Result<f64, String> {
    let text = text.trim();
    let v: f64 = text
        .parse()
        .map_err(|_| format!("{what} {text:?} is not a number"))?;
    if !v.is_finite() {
        return Err(format!("{what} {text} is not finite"));
    }
    if v < 0.0 {
        return Err(format!("{what} {v} is negative"));
    }
    // -0 reads as 0.
    Ok(v + 0.0)
}

impl Vary {
    /// Parses `q0=±A`, `q0=+-A`, `theta0=LO..HI` or `k=LO..HI`.
    pub fn parse(spec: &str) -> Result<Self, VaryError> {
        let fail = |reason: String| VaryError {
            spec: spec.to_owned(),
            reason,
        };
        let Some((name, value)) = spec.split_once('=') else {
            return Err(fail(
                "expected NAME=RANGE: q0=±A, theta0=LO..HI or k=LO..HI".into(),
            ));
        };
        let quantity = match name.trim() {
            "q0" => Quantity::Q0,
            "theta0" => Quantity::Theta0,
            "k" => Quantity::K,
            other => {
                return Err(fail(format!(
                    "unknown quantity {other:?}: expected q0, theta0 or k"
                )));
            }
        };
        let value = value.trim();
        let (lo, hi) = match quantity {
            Quantity::Q0 => {
                let amplitude = value
                    .strip_prefix('±')
                    .or_else(|| value.strip_prefix("+-"))
                    .ok_or_else(|| {
                        fail(format!(
                            "q0 takes ±A or +-A (an offset amplitude in rad), got {value:?}"
                        ))
                    })?;
                let a = bound(amplitude, "amplitude").map_err(fail)?;
                (-a, a)
            }
            Quantity::Theta0 | Quantity::K => {
                let (lo, hi) = value.split_once("..").ok_or_else(|| {
                    fail(format!("{} takes LO..HI, got {value:?}", quantity.name()))
                })?;
                let lo = bound(lo, "lower bound").map_err(fail)?;
                let hi = bound(hi, "upper bound").map_err(fail)?;
                if lo > hi {
                    return Err(fail(format!("lower bound {lo} is above upper bound {hi}")));
                }
                (lo, hi)
            }
        };
        Ok(Self {
            quantity,
            lo,
            hi,
            spec: spec.to_owned(),
        })
    }

    /// Parses every spec; a quantity may be varied once. The result is in
    /// [`Quantity`] order (the order of the CSV columns).
    pub fn parse_all(specs: &[String]) -> Result<Vec<Self>, VaryError> {
        let mut varies: Vec<Self> = Vec::with_capacity(specs.len());
        for spec in specs {
            let v = Self::parse(spec)?;
            if let Some(first) = varies.iter().find(|w| w.quantity == v.quantity) {
                return Err(VaryError {
                    spec: spec.clone(),
                    reason: format!(
                        "{} is varied twice (also by --vary {:?})",
                        v.quantity.name(),
                        first.spec
                    ),
                });
            }
            varies.push(v);
        }
        varies.sort_by_key(|v| v.quantity);
        Ok(varies)
    }
}

/// One SplitMix64 output for state `x`: a bijective 64-bit mixer.
fn hash(x: u64) -> u64 {
    SplitMix64::new(x).next_u64()
}

/// The random stream of `quantity` in case `case` of `seed`.
fn stream(seed: u64, case: u64, quantity: Quantity) -> SplitMix64 {
    SplitMix64::new(hash(hash(hash(seed) ^ case) ^ quantity.stream()))
}

/// The CSV column names of the varied values, in the order of [`perturb`]'s values.
pub fn columns(varies: &[Vary], agents: usize, dof: usize) -> Vec<String> {
    let mut names = Vec::new();
    for v in varies {
        let q = v.quantity.name();
        for i in 1..=agents {
            if v.quantity.per_agent() {
                names.push(format!("{q}_{i}"));
            } else {
                names.extend((1..=dof).map(|j| format!("{q}_{i}_{j}")));
            }
        }
    }
    names
}

/// Case `case` of `seed`: a copy of `base` with every varied quantity
/// drawn, and the values drawn (the scenario's values after the change) in
/// [`columns`] order. The copy is not validated.
pub fn perturb(base: &Scenario, varies: &[Vary], seed: u64, case: u64) -> (Scenario, Vec<f64>) {
    let mut s = base.clone();
    let mut values = Vec::new();
    for v in varies {
        let mut rng = stream(seed, case, v.quantity);
        for agent in &mut s.agents {
            match v.quantity {
                Quantity::Q0 => {
                    for q in &mut agent.q0 {
                        *q += rng.uniform(v.lo, v.hi);
                        values.push(*q);
                    }
                }
                Quantity::Theta0 => {
                    for t in &mut agent.estimator.theta0 {
                        *t = rng.uniform(v.lo, v.hi);
                        values.push(*t);
                    }
                }
                Quantity::K => {
                    let k = rng.uniform(v.lo, v.hi);
                    agent.gains.k.fill(k);
                    values.push(k);
                }
            }
        }
    }
    (s, values)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reason(spec: &str) -> String {
        match Vary::parse(spec) {
            Ok(v) => panic!("{spec} parsed as {v:?}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn specs_parse_with_both_amplitude_spellings() {
        let v = Vary::parse("q0=±1.0").unwrap();
        assert_eq!((v.quantity, v.lo, v.hi), (Quantity::Q0, -1.0, 1.0));
        assert_eq!(Vary::parse("q0=+-0.5").unwrap().hi, 0.5);
        let v = Vary::parse("theta0=0.2..3.0").unwrap();
        assert_eq!((v.quantity, v.lo, v.hi), (Quantity::Theta0, 0.2, 3.0));
        let v = Vary::parse("k=30..90").unwrap();
        assert_eq!((v.quantity, v.lo, v.hi), (Quantity::K, 30.0, 90.0));
        assert_eq!(Vary::parse("k=5..5").unwrap().lo, 5.0);
    }

    #[test]
    fn bad_specs_name_the_spec() {
        assert_eq!(
            reason("k=90..30"),
            "--vary \"k=90..30\": lower bound 90 is above upper bound 30"
        );
        assert!(reason("mass=1..2").contains("unknown quantity \"mass\""));
        assert!(reason("k=3x..90").contains("lower bound \"3x\" is not a number"));
        assert!(reason("k=-5..90").contains("lower bound -5 is negative"));
        assert!(reason("q0=±-1").contains("amplitude -1 is negative"));
        assert!(reason("theta0=0.2..inf").contains("upper bound inf is not finite"));
        assert!(reason("theta0=NaN..1").contains("not finite"));
        assert!(reason("q0=1.0").contains("q0 takes ±A"));
        assert!(reason("k=30").contains("k takes LO..HI"));
        assert!(reason("k").contains("expected NAME=RANGE"));
        let twice = Vary::parse_all(&["k=1..2".into(), "k=3..4".into()]).unwrap_err();
        assert_eq!(
            twice.to_string(),
            "--vary \"k=3..4\": k is varied twice (also by --vary \"k=1..2\")"
        );
    }

    #[test]
    fn values_depend_on_seed_case_and_quantity_only() {
        let base = Scenario::paper();
        let q0 = Vary::parse_all(&["q0=±1".into()]).unwrap();
        let both = Vary::parse_all(&["theta0=0.2..3".into(), "q0=±1".into()]).unwrap();
        assert_eq!(both[0].quantity, Quantity::Q0);
        let (_, a) = perturb(&base, &q0, 7, 3);
        let (s, b) = perturb(&base, &both, 7, 3);
        // Adding theta0 leaves the q0 draws alone.
        assert_eq!(a[..], b[..4]);
        assert_eq!(b.len(), 8);
        assert_eq!(s.agents[1].estimator.theta0[1], b[7]);
        assert_eq!(perturb(&base, &both, 7, 3).1, b);
        assert_ne!(perturb(&base, &both, 7, 4).1, b);
        assert_ne!(perturb(&base, &both, 8, 3).1, b);
        let cols = columns(&both, 2, 2);
        assert_eq!(cols[0], "q0_1_1");
        assert_eq!(cols[7], "theta0_2_2");
        let k = Vary::parse_all(&["k=30..90".into()]).unwrap();
        let (s, v) = perturb(&base, &k, 1, 0);
        assert_eq!(columns(&k, 2, 2), ["k_1", "k_2"]);
        assert_eq!(s.agents[0].gains.k, vec![v[0]; 2]);
        assert!(v.iter().all(|k| (30.0..=90.0).contains(k)));
    }

    #[test]
    fn perturbed_agents_are_validated_again() {
        let base = Scenario::paper();
        let ok = Vary::parse_all(&["q0=±1".into(), "theta0=0.2..3".into(), "k=30..90".into()]);
        let (s, _) = perturb(&base, &ok.unwrap(), 1, 0);
        assert_eq!(s.check_agents(), Ok(()));
        let zero = Vary::parse_all(&["k=0..0".into()]).unwrap();
        let err = perturb(&base, &zero, 1, 0).0.check_agents().unwrap_err();
        assert!(err.to_string().contains("agents[0].gains.k[0]"), "{err}");
        // A generated network's agents pass as generated.
        let chain = Scenario::from_toml(include_str!("../../../../scenarios/chain8.toml")).unwrap();
        assert_eq!(chain.check_agents(), Ok(()));
    }
}
