//! Plant-side hardware models of a hardware-in-the-loop rehearsal: the plant
//! host's clock ([`HilSpec::tick_start_s`]) and its encoder quantisation
//! and sensor noise ([`Sensor`]). Its watchdog, safe stop and actuator
//! limits are the plant's safety layer of every mode ([`crate::safety`]).
//!
//! Everything here is pure and allocation-free per tick. Sensor noise holds no
//! RNG state: every draw is a SplitMix64 hash of (seed, plant, tick, joint),
//! so any process reproduces it bit for bit.

use std::f64::consts::TAU;

use armada_plant::math::Vector;

use crate::scenario::SplitMix64;

/// The validated `[hil]` scenario section (every field defaulted).
#[derive(Debug, Clone, PartialEq)]
pub struct HilSpec {
    /// Plant host's tick 0 starts this long after t0, ms (>= 0).
    pub clock_offset_ms: f64,
    /// Plant clock rate error, parts per million (|·| < 1e6).
    pub drift_ppm: f64,
    /// Encoder counts per revolution (>= 1); `None` = no quantisation.
    pub encoder_counts: Option<u64>,
    /// Position noise standard deviation, rad (>= 0).
    pub position_noise: f64,
    /// Velocity noise standard deviation, rad/s (>= 0).
    pub velocity_noise: f64,
    /// Seed of the sensor noise.
    pub noise_seed: u64,
}

impl HilSpec {
    /// Default `clock_offset_ms`.
    pub const DEFAULT_CLOCK_OFFSET_MS: f64 = 0.3;
    /// Default `drift_ppm`.
    pub const DEFAULT_DRIFT_PPM: f64 = 0.0;
    /// Default `noise_seed`.
    pub const DEFAULT_NOISE_SEED: u64 = 1;

    /// The section as if absent, for an arm with `dof` joints.
    pub fn defaults() -> Self {
        Self {
            clock_offset_ms: Self::DEFAULT_CLOCK_OFFSET_MS,
            drift_ppm: Self::DEFAULT_DRIFT_PPM,
            encoder_counts: None,
            position_noise: 0.0,
            velocity_noise: 0.0,
            noise_seed: Self::DEFAULT_NOISE_SEED,
        }
    }

    /// The plant host's tick period, s: T·(1 + drift).
    pub fn plant_period_s(&self, period_s: f64) -> f64 {
        period_s * (1.0 + self.drift_ppm * 1e-6)
    }

    /// Start of the plant host's tick `tick` after t0, s: offset + j·T·(1 + drift).
    pub fn tick_start_s(&self, tick: u64, period_s: f64) -> f64 {
        self.clock_offset_ms * 1e-3 + tick as f64 * self.plant_period_s(period_s)
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{PAPER_TOML, Scenario, ScenarioError};

    fn with_hil(table: &str) -> Result<Scenario, ScenarioError> {
        Scenario::from_toml(&format!("{PAPER_TOML}\n[hil]\n{table}\n"))
    }

    fn spec(table: &str) -> HilSpec {
        with_hil(table).unwrap().hil
    }

    #[test]
    fn absent_section_takes_every_default() {
        let paper = Scenario::paper();
        assert_eq!(paper.hil, HilSpec::defaults());
        assert_eq!(spec(""), HilSpec::defaults());
        let d = &paper.hil;
        assert_eq!(d.clock_offset_ms, 0.3);
        assert_eq!(d.drift_ppm, 0.0);
        assert_eq!(d.encoder_counts, None);
        assert_eq!((d.position_noise, d.velocity_noise), (0.0, 0.0));
        assert_eq!(d.noise_seed, 1);
    }

    #[test]
    fn every_field_parses() {
        let h = spec(
            "clock_offset_ms = 0.5\ndrift_ppm = -40.0\nencoder_counts = 4096\n\
             position_noise = 1e-4\nvelocity_noise = 1e-3\nnoise_seed = 7",
        );
        assert_eq!(h.clock_offset_ms, 0.5);
        assert_eq!(h.drift_ppm, -40.0);
        assert_eq!(h.encoder_counts, Some(4096));
        assert_eq!((h.position_noise, h.velocity_noise), (1e-4, 1e-3));
        assert_eq!(h.noise_seed, 7);
        // Tick j starts at t0 + offset + j·T·(1 + drift).
        let t = h.tick_start_s(1_000_000, 1e-3);
        assert!((t - (0.5e-3 + 1000.0 * (1.0 - 40e-6))).abs() < 1e-12, "{t}");
    }

    #[test]
    fn bad_values_are_refused_naming_the_field() {
        let cases = [
            ("clock_offset_ms = nan", "hil.clock_offset_ms"),
            ("drift_ppm = 2e6", "hil.drift_ppm"),
            ("encoder_counts = 0", "hil.encoder_counts"),
            ("position_noise = -0.1", "hil.position_noise"),
            ("velocity_noise = inf", "hil.velocity_noise"),
        ];
        for (table, field) in cases {
            let e = with_hil(table).unwrap_err();
            assert_eq!(e.field_name(), field, "{table}: {e}");
            assert!(e.to_string().contains(&format!("`{field}`")), "{e}");
        }
    }

    #[test]
    fn safety_fields_in_the_hil_table_are_refused_naming_their_new_place() {
        for key in [
            "watchdog_ms = 10.0",
            "resume = \"latch\"",
            "resume_after = 3",
            "safe_stop_damping = 2.0",
            "slew_rate = 100.0",
        ] {
            let name = key.split(' ').next().unwrap_or_default();
            let e = with_hil(key).unwrap_err();
            assert_eq!(e.field_name(), format!("hil.{name}"), "{e}");
            assert!(e.to_string().contains(&format!("safety.{name}")), "{e}");
        }
    }

    #[test]
    fn unknown_key_is_refused_naming_it() {
        let e = with_hil("noise_seed = 10\nnoise_sed = 1").unwrap_err();
        let text = e.to_string();
        assert!(matches!(e, ScenarioError::Parse(_)), "{text}");
        assert!(text.contains("unknown field `noise_sed`"), "{text}");
        assert!(text.contains("`noise_seed`"), "{text}");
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
}
