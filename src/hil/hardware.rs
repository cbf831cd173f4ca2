//! Plant-side hardware models of a hardware-in-the-loop rehearsal: the plant
//! host's clock ([`HilSpec::tick_start_s`]), encoder quantisation and sensor
//! noise ([`Sensor`]), actuator slew-rate limits ([`Actuator`]), the command
//! watchdog ([`Watchdog`]) and the damped, gravity-compensated safe stop
//! ([`safe_stop_torque`]).
//!
//! Everything here is pure and allocation-free per tick. Sensor noise holds no
//! RNG state: every draw is a SplitMix64 hash of (seed, plant, tick, joint),
//! so any process reproduces it bit for bit.

use std::f64::consts::TAU;

use armada_plant::ArmModel;
use armada_plant::math::Vector;

use crate::scenario::{ScenarioError, SplitMix64};

/// What the watchdog does after a trip.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResumePolicy {
    /// Stay in safe stop until the run ends (`resume = "latch"`).
    Latch,
    /// Resume after this many consecutive fresh commands (`resume = "fresh"`).
    Fresh(u32),
}

/// The validated `[hil]` scenario section (every field defaulted).
#[derive(Debug, Clone, PartialEq)]
pub struct HilSpec {
    /// Plant host's tick 0 starts this long after t0, ms (>= 0).
    pub clock_offset_ms: f64,
    /// Plant clock rate error, parts per million (|·| < 1e6).
    pub drift_ppm: f64,
    /// No fresh command for this long (ms, > 0) trips the safe stop.
    pub watchdog_ms: f64,
    /// Whether and when a tripped watchdog resumes.
    pub resume: ResumePolicy,
    /// Safe-stop viscous damping per joint, N·m·s/rad (> 0).
    pub safe_stop_damping: Vec<f64>,
    /// Encoder counts per revolution (>= 1); `None` = no quantisation.
    pub encoder_counts: Option<u64>,
    /// Position noise standard deviation, rad (>= 0).
    pub position_noise: f64,
    /// Velocity noise standard deviation, rad/s (>= 0).
    pub velocity_noise: f64,
    /// Seed of the sensor noise.
    pub noise_seed: u64,
    /// Torque slew-rate limit per joint, N·m/s (> 0); `None` = unlimited.
    pub slew_rate: Option<Vec<f64>>,
}

impl HilSpec {
    /// Default `clock_offset_ms`.
    pub const DEFAULT_CLOCK_OFFSET_MS: f64 = 0.3;
    /// Default `drift_ppm`.
    pub const DEFAULT_DRIFT_PPM: f64 = 0.0;
    /// Default `watchdog_ms`.
    pub const DEFAULT_WATCHDOG_MS: f64 = 20.0;
    /// Default `resume_after` (with the default `resume = "fresh"`).
    pub const DEFAULT_RESUME_AFTER: u32 = 10;
    /// Default `safe_stop_damping`, N·m·s/rad on every joint.
    pub const DEFAULT_SAFE_STOP_DAMPING: f64 = 5.0;
    /// Default `noise_seed`.
    pub const DEFAULT_NOISE_SEED: u64 = 1;

    /// The section as if absent, for an arm with `dof` joints.
    pub fn defaults(dof: usize) -> Self {
        Self {
            clock_offset_ms: Self::DEFAULT_CLOCK_OFFSET_MS,
            drift_ppm: Self::DEFAULT_DRIFT_PPM,
            watchdog_ms: Self::DEFAULT_WATCHDOG_MS,
            resume: ResumePolicy::Fresh(Self::DEFAULT_RESUME_AFTER),
            safe_stop_damping: vec![Self::DEFAULT_SAFE_STOP_DAMPING; dof],
            encoder_counts: None,
            position_noise: 0.0,
            velocity_noise: 0.0,
            noise_seed: Self::DEFAULT_NOISE_SEED,
            slew_rate: None,
        }
    }

    /// Watchdog length in ticks: ⌈watchdog_ms / T⌉ (at least 1) for period `period_s`.
    pub fn watchdog_ticks(&self, period_s: f64) -> u64 {
        let ratio = self.watchdog_ms / (period_s * 1e3);
        let nearest = ratio.round();
        // A ratio that is an integer up to rounding error (0.3 / 0.1) is that integer.
        let ticks = if (ratio - nearest).abs() <= 1e-9 * nearest.max(1.0) {
            nearest
        } else {
            ratio.ceil()
        };
        (ticks as u64).max(1)
    }

    /// The plant host's tick period, s: T·(1 + drift).
    pub fn plant_period_s(&self, period_s: f64) -> f64 {
        period_s * (1.0 + self.drift_ppm * 1e-6)
    }

    /// Start of the plant host's tick `tick` after t0, s: offset + j·T·(1 + drift).
    pub fn tick_start_s(&self, tick: u64, period_s: f64) -> f64 {
        self.clock_offset_ms * 1e-3 + tick as f64 * self.plant_period_s(period_s)
    }

    /// `safe_stop_damping` as a joint vector; fails unless it has `N` entries.
    pub fn damping_vector<const N: usize>(&self) -> Result<Vector<N>, ScenarioError> {
        joint_vector("hil.safe_stop_damping", &self.safe_stop_damping)
    }

    /// `slew_rate` as a joint vector; fails unless it has `N` entries.
    pub fn slew_vector<const N: usize>(&self) -> Result<Option<Vector<N>>, ScenarioError> {
        self.slew_rate
            .as_deref()
            .map(|v| joint_vector("hil.slew_rate", v))
            .transpose()
    }
}

fn joint_vector<const N: usize>(field: &str, v: &[f64]) -> Result<Vector<N>, ScenarioError> {
    if v.len() != N {
        return Err(ScenarioError::field(
            field,
            format!("has {} entries, built for dof = {N}", v.len()),
        ));
    }
    Ok(Vector::<N>::from_column_slice(v))
}

/// One SplitMix64 output for state `x`: a bijective 64-bit mixer.
fn hash(x: u64) -> u64 {
    SplitMix64::new(x).next_u64()
}

/// Encoders and sensor noise of one arm: a pure function of (seed, plant, tick, joint).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensor<const N: usize> {
    /// Quantisation step 2π / counts, rad.
    step: Option<f64>,
    position_noise: f64,
    velocity_noise: f64,
    /// hash(hash(seed) ⊕ plant).
    key: u64,
}

impl<const N: usize> Sensor<N> {
    /// The sensor of plant `plant_id` (0 = leader's arm) under `spec`.
    pub fn new(spec: &HilSpec, plant_id: u32) -> Self {
        Self {
            step: spec.encoder_counts.map(|c| TAU / c as f64),
            position_noise: spec.position_noise,
            velocity_noise: spec.velocity_noise,
            key: hash(hash(spec.noise_seed) ^ u64::from(plant_id)),
        }
    }

    /// Encoder quantisation step, rad, if any.
    pub fn step(&self) -> Option<f64> {
        self.step
    }

    /// Two independent standard normals (position, velocity) for `tick`, `joint` (Box–Muller).
    pub fn standard_normals(&self, tick: u64, joint: usize) -> (f64, f64) {
        let mut rng = SplitMix64::new(hash(hash(self.key ^ tick) ^ joint as u64));
        // 1 − u ∈ (0, 1], so the logarithm is finite.
        let radius = (-2.0 * (1.0 - rng.uniform(0.0, 1.0)).ln()).sqrt();
        let (sin, cos) = (TAU * rng.uniform(0.0, 1.0)).sin_cos();
        (radius * cos, radius * sin)
    }

    /// The measured (q, q̇) at `tick`: q rounded to the nearest count, then noise on both.
    pub fn read(&self, tick: u64, q: &Vector<N>, dq: &Vector<N>) -> (Vector<N>, Vector<N>) {
        let mut q = match self.step {
            Some(step) => q.map(|x| (x / step).round() * step),
            None => *q,
        };
        let mut dq = *dq;
        if self.position_noise > 0.0 || self.velocity_noise > 0.0 {
            for j in 0..N {
                let (zq, zv) = self.standard_normals(tick, j);
                q[j] += self.position_noise * zq;
                dq[j] += self.velocity_noise * zv;
            }
        }
        (q, dq)
    }
}

/// An actuator with a torque slew-rate limit |τ_k − τ_{k−1}| ≤ slew·T per joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actuator<const N: usize> {
    slew_rate: Option<Vector<N>>,
    previous: Option<Vector<N>>,
}

impl<const N: usize> Actuator<N> {
    /// An actuator with slew-rate limits (N·m/s) per joint, or none (unlimited).
    pub fn new(slew_rate: Option<Vector<N>>) -> Self {
        Self {
            slew_rate,
            previous: None,
        }
    }

    /// The actuator `spec.slew_rate` describes; fails unless it has `N` entries.
    pub fn from_spec(spec: &HilSpec) -> Result<Self, ScenarioError> {
        Ok(Self::new(spec.slew_vector()?))
    }

    /// The last torque output (finite components only are remembered), if any.
    pub fn previous(&self) -> Option<&Vector<N>> {
        self.previous.as_ref()
    }

    /// Forgets the previous torque: the next call passes through.
    pub fn reset(&mut self) {
        self.previous = None;
    }

    /// Slew-limits `tau` (N·m) for a tick of `period_s`; the first call and NaN
    /// components pass through unchanged, and a joint keeps its last finite torque.
    pub fn limit(&mut self, tau: &Vector<N>, period_s: f64) -> Vector<N> {
        let out = match (&self.slew_rate, &self.previous) {
            (Some(slew), Some(prev)) => Vector::<N>::from_fn(|j, _| {
                let (t, p) = (tau[j], prev[j]);
                if t.is_nan() || !p.is_finite() {
                    t
                } else {
                    // max/min rather than clamp: never panics, a NaN bound is ignored.
                    let d = slew[j] * period_s;
                    t.max(p - d).min(p + d)
                }
            }),
            _ => *tau,
        };
        let next = match &self.previous {
            Some(prev) => out.zip_map(prev, |o, p| if o.is_finite() { o } else { p }),
            None => out,
        };
        self.previous = Some(next);
        out
    }
}

/// A watchdog state change, with the tick it happened in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WatchdogEvent {
    /// `watchdog_ticks` consecutive ticks passed without a fresh command.
    Tripped {
        /// The tick that completed the silence.
        tick: u64,
    },
    /// Enough consecutive fresh commands arrived under [`ResumePolicy::Fresh`].
    Resumed {
        /// The tick of the last fresh command needed.
        tick: u64,
    },
}

/// The command watchdog: trips into safe stop after a silence, resumes per policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Watchdog {
    watchdog_ticks: u64,
    policy: ResumePolicy,
    silent: u64,
    fresh_run: u32,
    tripped: bool,
}

impl Watchdog {
    /// Trips after `watchdog_ticks` (0 acts as 1) ticks without a fresh command.
    pub fn new(watchdog_ticks: u64, policy: ResumePolicy) -> Self {
        Self {
            watchdog_ticks: watchdog_ticks.max(1),
            policy,
            silent: 0,
            fresh_run: 0,
            tripped: false,
        }
    }

    /// The silence, in ticks, that trips it.
    pub fn watchdog_ticks(&self) -> u64 {
        self.watchdog_ticks
    }

    /// The resume policy.
    pub fn policy(&self) -> ResumePolicy {
        self.policy
    }

    /// True while tripped: the plant applies [`safe_stop_torque`] in this tick.
    pub fn safe_stop(&self) -> bool {
        self.tripped
    }

    /// Records whether `tick` had a fresh command; returns a state change, if any.
    pub fn observe(&mut self, tick: u64, fresh: bool) -> Option<WatchdogEvent> {
        if !self.tripped {
            if fresh {
                self.silent = 0;
                return None;
            }
            self.silent = self.silent.saturating_add(1);
            if self.silent < self.watchdog_ticks {
                return None;
            }
            self.tripped = true;
            self.fresh_run = 0;
            return Some(WatchdogEvent::Tripped { tick });
        }
        let ResumePolicy::Fresh(needed) = self.policy else {
            return None;
        };
        if !fresh {
            self.fresh_run = 0;
            return None;
        }
        self.fresh_run = self.fresh_run.saturating_add(1);
        if self.fresh_run < needed {
            return None;
        }
        self.tripped = false;
        self.silent = 0;
        self.fresh_run = 0;
        Some(WatchdogEvent::Resumed { tick })
    }
}

/// Damped hold with gravity compensation: τ = G(q) − damping ⊙ q̇ (N·m).
pub fn safe_stop_torque<const N: usize>(
    model: &ArmModel<N>,
    q: &Vector<N>,
    dq: &Vector<N>,
    damping: &Vector<N>,
) -> Vector<N> {
    model.dynamics(q, dq).gravity - damping.component_mul(dq)
}

#[cfg(test)]
mod tests {
    use armada_plant::{ArmState, Geometry, SimulatedArm};

    use super::*;
    use crate::scenario::{PAPER_TOML, Scenario};

    fn with_hil(table: &str) -> Result<Scenario, ScenarioError> {
        Scenario::from_toml(&format!("{PAPER_TOML}\n[hil]\n{table}\n"))
    }

    fn spec(table: &str) -> HilSpec {
        with_hil(table).unwrap().hil
    }

    fn field_of(e: &ScenarioError) -> &str {
        match e {
            ScenarioError::Field { field, .. } => field,
            ScenarioError::Parse(_) => "",
        }
    }

    #[test]
    fn absent_section_takes_every_default() {
        let paper = Scenario::paper();
        assert_eq!(paper.hil, HilSpec::defaults(2));
        assert_eq!(spec(""), HilSpec::defaults(2));
        let d = &paper.hil;
        assert_eq!(d.clock_offset_ms, 0.3);
        assert_eq!(d.drift_ppm, 0.0);
        assert_eq!(d.watchdog_ms, 20.0);
        assert_eq!(d.resume, ResumePolicy::Fresh(10));
        assert_eq!(d.safe_stop_damping, vec![5.0, 5.0]);
        assert_eq!(d.encoder_counts, None);
        assert_eq!((d.position_noise, d.velocity_noise), (0.0, 0.0));
        assert_eq!(d.noise_seed, 1);
        assert_eq!(d.slew_rate, None);
        assert_eq!(d.watchdog_ticks(paper.period), 20);
    }

    #[test]
    fn every_field_parses() {
        let h = spec(
            "clock_offset_ms = 0.5\ndrift_ppm = -40.0\nwatchdog_ms = 2.5\nresume = \"fresh\"\n\
             resume_after = 3\nsafe_stop_damping = [4.0, 2.0]\nencoder_counts = 4096\n\
             position_noise = 1e-4\nvelocity_noise = 1e-3\nnoise_seed = 7\nslew_rate = 500.0",
        );
        assert_eq!(h.clock_offset_ms, 0.5);
        assert_eq!(h.drift_ppm, -40.0);
        assert_eq!(h.watchdog_ticks(1e-3), 3);
        assert_eq!(h.resume, ResumePolicy::Fresh(3));
        assert_eq!(h.damping_vector::<2>().unwrap(), Vector::<2>::new(4.0, 2.0));
        assert_eq!(h.encoder_counts, Some(4096));
        assert_eq!((h.position_noise, h.velocity_noise), (1e-4, 1e-3));
        assert_eq!(h.noise_seed, 7);
        assert_eq!(
            h.slew_vector::<2>().unwrap(),
            Some(Vector::<2>::from_element(500.0))
        );
        assert!(h.slew_vector::<3>().is_err());
        assert_eq!(spec("resume = \"latch\"").resume, ResumePolicy::Latch);
        // Tick j starts at t0 + offset + j·T·(1 + drift).
        let t = h.tick_start_s(1_000_000, 1e-3);
        assert!((t - (0.5e-3 + 1000.0 * (1.0 - 40e-6))).abs() < 1e-12, "{t}");
    }

    #[test]
    fn bad_values_are_refused_naming_the_field() {
        let cases = [
            ("watchdog_ms = -1", "hil.watchdog_ms"),
            ("watchdog_ms = 0.0", "hil.watchdog_ms"),
            ("clock_offset_ms = nan", "hil.clock_offset_ms"),
            ("drift_ppm = 2e6", "hil.drift_ppm"),
            ("resume = \"sometimes\"", "hil.resume"),
            ("resume_after = 0", "hil.resume_after"),
            ("resume = \"latch\"\nresume_after = 3", "hil.resume_after"),
            ("safe_stop_damping = [1.0]", "hil.safe_stop_damping"),
            (
                "safe_stop_damping = [1.0, -1.0]",
                "hil.safe_stop_damping[1]",
            ),
            ("encoder_counts = 0", "hil.encoder_counts"),
            ("position_noise = -0.1", "hil.position_noise"),
            ("velocity_noise = inf", "hil.velocity_noise"),
            ("slew_rate = 0.0", "hil.slew_rate"),
        ];
        for (table, field) in cases {
            let e = with_hil(table).unwrap_err();
            assert_eq!(field_of(&e), field, "{table}: {e}");
            assert!(e.to_string().contains(&format!("`{field}`")), "{e}");
        }
    }

    #[test]
    fn unknown_key_is_refused_naming_it() {
        let e = with_hil("watchdog_ms = 10.0\nwatchdog_s = 0.01").unwrap_err();
        let text = e.to_string();
        assert!(matches!(e, ScenarioError::Parse(_)), "{text}");
        assert!(text.contains("unknown field `watchdog_s`"), "{text}");
        assert!(text.contains("`watchdog_ms`"), "{text}");
    }

    #[test]
    fn watchdog_ticks_round_up_but_not_on_rounding_error() {
        let mut h = HilSpec::defaults(1);
        for (ms, period, want) in [
            (20.0, 1e-3, 20),
            (0.3, 1e-4, 3),
            (2.5, 1e-3, 3),
            (0.01, 1e-3, 1),
        ] {
            h.watchdog_ms = ms;
            assert_eq!(h.watchdog_ticks(period), want, "{ms} ms / {period} s");
        }
    }

    fn sensor(table: &str, plant: u32) -> Sensor<2> {
        Sensor::new(&spec(table), plant)
    }

    #[test]
    fn quantisation_rounds_to_the_nearest_count() {
        let s = sensor("encoder_counts = 4096", 1);
        let step = TAU / 4096.0;
        assert_eq!(s.step(), Some(step));
        let dq = Vector::<2>::new(0.25, -3.0);
        for k in -3000_i32..3000 {
            let x = f64::from(k) * 1.37e-3;
            let q = Vector::<2>::new(x, -x);
            let (m, v) = s.read(u64::from(k.unsigned_abs()), &q, &dq);
            assert_eq!(v, dq, "velocity is not quantised");
            for j in 0..2 {
                // A whole number of counts times the step, bit for bit.
                let counts = (m[j] / step).round();
                assert_eq!(m[j], counts * step, "{x}: not a whole count");
                assert!(
                    (m[j] - q[j]).abs() <= 0.5 * step + 1e-15,
                    "{x}: not the nearest"
                );
            }
        }
        // Exactly on a count stays there; just past half a count rounds up.
        let (m, _) = s.read(0, &Vector::<2>::new(5.0 * step, 5.6 * step), &dq);
        assert_eq!(m, Vector::<2>::new(5.0 * step, 6.0 * step));
        // No encoder and no noise: the state is read exactly.
        let q = Vector::<2>::new(0.123_456_789, -2.0);
        assert_eq!(sensor("", 1).read(9, &q, &dq), (q, dq));
    }

    #[test]
    fn noise_is_a_pure_function_of_seed_plant_tick_joint() {
        let table = "position_noise = 0.01\nvelocity_noise = 0.2\nnoise_seed = 42";
        let (a, b) = (sensor(table, 1), sensor(table, 1));
        let (q, dq) = (Vector::<2>::new(0.5, -0.5), Vector::<2>::new(1.0, 2.0));
        let bits = |r: (Vector<2>, Vector<2>)| {
            r.0.iter()
                .chain(r.1.iter())
                .map(|x| x.to_bits())
                .collect::<Vec<_>>()
        };
        // Same (seed, plant, tick): the same bits, in any order and from any instance.
        let first = bits(a.read(17, &q, &dq));
        let _ = a.read(3, &q, &dq);
        assert_eq!(bits(b.read(17, &q, &dq)), first);
        assert_eq!(bits(a.read(17, &q, &dq)), first);
        // Another tick, plant, or seed: different draws.
        assert_ne!(bits(a.read(18, &q, &dq)), first);
        assert_ne!(bits(sensor(table, 2).read(17, &q, &dq)), first);
        let reseeded = "position_noise = 0.01\nvelocity_noise = 0.2\nnoise_seed = 43";
        assert_ne!(bits(sensor(reseeded, 1).read(17, &q, &dq)), first);
        // Joints differ from each other.
        let (m, _) = a.read(17, &Vector::zeros(), &Vector::zeros());
        assert_ne!(m[0], m[1]);
    }

    #[test]
    fn noise_has_the_configured_spread() {
        let (sq, sv) = (0.01, 0.2);
        let s = sensor(&format!("position_noise = {sq}\nvelocity_noise = {sv}"), 3);
        let zero = Vector::<2>::zeros();
        let (mut n, mut sum, mut sum2) = (0.0, [0.0; 2], [0.0; 2]);
        // 10 000 ticks × 2 joints = 20 000 draws of each.
        for tick in 0..10_000 {
            let (q, dq) = s.read(tick, &zero, &zero);
            for j in 0..2 {
                sum[0] += q[j];
                sum2[0] += q[j] * q[j];
                sum[1] += dq[j];
                sum2[1] += dq[j] * dq[j];
                n += 1.0;
            }
        }
        let mut cross = 0.0;
        for tick in 0..10_000 {
            let (zq, zv) = s.standard_normals(tick, 0);
            cross += zq * zv;
        }
        for (i, want) in [sq, sv].into_iter().enumerate() {
            let mean = sum[i] / n;
            let std = (sum2[i] / n - mean * mean).sqrt();
            assert!((std - want).abs() < 0.1 * want, "{i}: std {std} vs {want}");
            assert!(mean.abs() < 0.05 * want, "{i}: mean {mean}");
        }
        // Position and velocity draws are uncorrelated.
        assert!((cross / 10_000.0).abs() < 0.05, "{cross}");
    }

    #[test]
    fn slew_rate_limits_each_step() {
        let mut a = Actuator::<2>::new(Some(Vector::<2>::new(100.0, 10.0)));
        let t = 1e-3;
        // First call passes through.
        assert_eq!(
            a.limit(&Vector::<2>::new(5.0, -3.0), t),
            Vector::<2>::new(5.0, -3.0)
        );
        // Then at most 0.1 and 0.01 N·m per tick.
        let out = a.limit(&Vector::<2>::new(50.0, 50.0), t);
        assert!((out - Vector::<2>::new(5.1, -2.99)).amax() < 1e-12, "{out}");
        let out = a.limit(&Vector::<2>::new(-50.0, -2.995), t);
        assert!(
            (out - Vector::<2>::new(5.0, -2.995)).amax() < 1e-12,
            "{out}"
        );
        // Within the limit: unchanged.
        let out = a.limit(&Vector::<2>::new(5.05, -2.99), t);
        assert_eq!(out, Vector::<2>::new(5.05, -2.99));
        // NaN passes through; that joint keeps its last finite torque.
        let out = a.limit(&Vector::<2>::new(f64::NAN, 0.0), t);
        assert!(out[0].is_nan());
        assert!((out[1] - -2.98).abs() < 1e-12);
        let out = a.limit(&Vector::<2>::new(10.0, 0.0), t);
        assert!((out[0] - 5.15).abs() < 1e-12, "{out}");
        // A ramp never steps by more than slew·T.
        a.reset();
        let mut prev = a.limit(&Vector::zeros(), t);
        for k in 0..200 {
            let target = Vector::<2>::from_element(if k % 50 < 25 { 8.0 } else { -8.0 });
            let out = a.limit(&target, t);
            assert!((out[0] - prev[0]).abs() <= 0.1 + 1e-12);
            assert!((out[1] - prev[1]).abs() <= 0.01 + 1e-12);
            prev = out;
        }
        // Unlimited passes everything through.
        let mut free = Actuator::<2>::from_spec(&HilSpec::defaults(2)).unwrap();
        free.limit(&Vector::zeros(), t);
        assert_eq!(
            free.limit(&Vector::<2>::new(1e3, -1e3), t),
            Vector::<2>::new(1e3, -1e3)
        );
    }

    #[test]
    fn watchdog_trips_after_exactly_the_silence() {
        for n in [1_u64, 2, 20] {
            let mut w = Watchdog::new(n, ResumePolicy::Fresh(3));
            assert_eq!(w.observe(0, true), None);
            for tick in 1..n {
                assert_eq!(w.observe(tick, false), None, "n = {n}, tick {tick}");
                assert!(!w.safe_stop());
            }
            assert_eq!(
                w.observe(n, false),
                Some(WatchdogEvent::Tripped { tick: n })
            );
            assert!(w.safe_stop());
        }
        // A fresh command resets the silence.
        let mut w = Watchdog::new(3, ResumePolicy::Latch);
        for (tick, fresh) in [false, false, true, false, false, true]
            .into_iter()
            .enumerate()
        {
            assert_eq!(w.observe(tick as u64, fresh), None);
        }
        assert_eq!(w.observe(6, false), None);
        assert_eq!(w.observe(7, false), None);
        assert_eq!(
            w.observe(8, false),
            Some(WatchdogEvent::Tripped { tick: 8 })
        );
    }

    #[test]
    fn fresh_policy_resumes_after_n_consecutive_fresh_ticks() {
        let mut w = Watchdog::new(2, ResumePolicy::Fresh(3));
        w.observe(0, false);
        assert_eq!(
            w.observe(1, false),
            Some(WatchdogEvent::Tripped { tick: 1 })
        );
        // Two fresh, a gap, then three fresh.
        assert_eq!(w.observe(2, true), None);
        assert_eq!(w.observe(3, true), None);
        assert_eq!(w.observe(4, false), None);
        assert!(w.safe_stop());
        assert_eq!(w.observe(5, true), None);
        assert_eq!(w.observe(6, true), None);
        assert!(w.safe_stop());
        assert_eq!(w.observe(7, true), Some(WatchdogEvent::Resumed { tick: 7 }));
        assert!(!w.safe_stop());
        // And can trip again.
        w.observe(8, false);
        assert_eq!(
            w.observe(9, false),
            Some(WatchdogEvent::Tripped { tick: 9 })
        );
    }

    #[test]
    fn latch_policy_never_resumes() {
        let mut w = Watchdog::new(1, ResumePolicy::Latch);
        assert_eq!(
            w.observe(0, false),
            Some(WatchdogEvent::Tripped { tick: 0 })
        );
        for tick in 1..10_000 {
            assert_eq!(w.observe(tick, true), None);
            assert!(w.safe_stop());
        }
    }

    fn paper_arm(dq: Vector<2>) -> SimulatedArm<2> {
        let geo = Geometry::new([1.0, 1.0], [1.0, 1.0], [0.0, 0.0], 9.81).unwrap();
        let model = ArmModel::new(geo, Vector::<2>::new(1.0, 1.35)).unwrap();
        SimulatedArm::new(
            model,
            ArmState {
                q: Vector::<2>::new(-0.5, 1.0),
                dq,
            },
        )
    }

    fn run_safe_stop(arm: &mut SimulatedArm<2>, damping: &Vector<2>, ticks: u32) {
        let model = *arm.model();
        for _ in 0..ticks {
            let s = *arm.state();
            let tau = safe_stop_torque(&model, &s.q, &s.dq, damping);
            arm.step(&tau, 1e-3);
        }
    }

    #[test]
    fn safe_stop_holds_an_arm_at_rest() {
        let mut arm = paper_arm(Vector::zeros());
        let damping = HilSpec::defaults(2).damping_vector::<2>().unwrap();
        let q0 = arm.state().q;
        run_safe_stop(&mut arm, &damping, 1000);
        let moved = (arm.state().q - q0).amax();
        assert!(moved < 1e-6, "drifted {moved} rad");
        // Without gravity compensation the arm would fall.
        let mut falling = paper_arm(Vector::zeros());
        for _ in 0..1000 {
            falling.step(&Vector::zeros(), 1e-3);
        }
        assert!((falling.state().q - q0).amax() > 0.1);
    }

    #[test]
    fn safe_stop_damps_a_moving_arm() {
        // With gravity compensated, d(½q̇ᵀMq̇)/dt = −q̇ᵀ D q̇: kinetic energy only falls.
        // The slowest mode decays at d / λ_max(M) (λ_max ≈ 6 kg·m² here), so
        // 20 N·m·s/rad stops it within 1 s and the default 5 within 3 s.
        for (d, seconds) in [(20.0, 1), (HilSpec::DEFAULT_SAFE_STOP_DAMPING, 3)] {
            let damping = Vector::<2>::from_element(d);
            let mut arm = paper_arm(Vector::<2>::new(2.0, -2.0));
            let model = *arm.model();
            let mut energy = model.kinetic_energy(&arm.state().q, &arm.state().dq);
            for _ in 0..1000 * seconds {
                run_safe_stop(&mut arm, &damping, 1);
                let now = model.kinetic_energy(&arm.state().q, &arm.state().dq);
                assert!(now <= energy + 1e-12, "d = {d}: kinetic energy rose");
                energy = now;
            }
            let speed = arm.state().dq.norm();
            assert!(
                speed < 0.1,
                "d = {d}: |dq| = {speed} rad/s after {seconds} s"
            );
        }
    }
}
