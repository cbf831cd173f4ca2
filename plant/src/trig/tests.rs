//! `sin_cos` against the platform's `f64::sin`/`f64::cos`.

use super::sin_cos;
use std::f64::consts::FRAC_PI_2;

/// Distance in units in the last place (0 for equal bits or both NaN).
fn ulps(a: f64, b: f64) -> u64 {
    if a.is_nan() && b.is_nan() {
        return 0;
    }
    if a.is_nan() || b.is_nan() {
        return u64::MAX;
    }
    let ordered = |x: f64| {
        let bits = x.to_bits() as i64;
        i128::from(if bits < 0 { i64::MIN - bits } else { bits })
    };
    (ordered(a) - ordered(b)).unsigned_abs() as u64
}

/// SplitMix64: a reproducible stream of test inputs.
struct Stream(u64);

impl Stream {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [lo, hi).
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        let u = (self.next() >> 11) as f64 / (1u64 << 53) as f64;
        lo + (hi - lo) * u
    }
}

/// Largest ulp distance of sin and cos over `xs`, with the worst argument.
fn worst(xs: impl IntoIterator<Item = f64>) -> (u64, f64) {
    let (mut worst, mut count, mut differ) = ((0, 0.0), 0u64, 0u64);
    for x in xs {
        let (s, c) = sin_cos(x);
        let d = ulps(s, x.sin()).max(ulps(c, x.cos()));
        count += 1;
        differ += u64::from(d > 0);
        if d > worst.0 {
            worst = (d, x);
        }
    }
    if count > 100_000 {
        println!("  {differ} of {count} arguments differ in sin or cos");
    }
    worst
}

/// Every argument within `radius` ulps of `x`.
fn around(x: f64, radius: u64) -> impl Iterator<Item = f64> {
    let bits = x.to_bits();
    (bits.saturating_sub(radius)..=bits.saturating_add(radius)).map(f64::from_bits)
}

const BOUND: u64 = 1;

#[test]
fn within_one_ulp_uniformly_up_to_1e3() {
    let mut rng = Stream(1);
    let (d, x) = worst((0..2_000_000).map(|_| rng.uniform(-1e3, 1e3)));
    println!("|x| <= 1e3, 2e6 samples: max {d} ulp (at x = {x:e})");
    assert!(d <= BOUND, "{d} ulp at x = {x:e}");
    let (d, x) = worst((0..1_000_000).map(|_| rng.uniform(-8.0, 8.0)));
    println!("|x| <= 8, 1e6 samples: max {d} ulp (at x = {x:e})");
    assert!(d <= BOUND, "{d} ulp at x = {x:e}");
}

#[test]
fn within_one_ulp_over_every_magnitude() {
    // Log-uniform |x| from 2^-1074 (subnormal) to 2^1024, both signs.
    let mut rng = Stream(2);
    let xs = (0..1_000_000).map(|_| {
        let bits = rng.next() & !(0x7ffu64 << 52);
        let exponent = rng.next() % 0x7ff; // 0 ..= 2046: finite
        f64::from_bits(bits | (exponent << 52))
    });
    let (d, x) = worst(xs);
    println!("every magnitude, 1e6 samples: max {d} ulp (at x = {x:e})");
    assert!(d <= BOUND, "{d} ulp at x = {x:e}");
}

#[test]
fn within_one_ulp_near_multiples_of_half_pi() {
    // The reduction's cancellation cases: k·π/2 rounded, ±64 ulp, |x| ≤ 1e3
    // and beyond the medium range's end.
    let ks = (-700i32..=700).chain([1 << 20, 1 << 21, 3 << 22, 1 << 30, -(1 << 28)]);
    let mut worst_all = (0, 0.0);
    for k in ks {
        let x = f64::from(k) * FRAC_PI_2;
        let (d, at) = worst(around(x, 64));
        if d > worst_all.0 {
            worst_all = (d, at);
        }
    }
    let (d, x) = worst_all;
    println!("near k·π/2, |k| <= 700 and a few huge k: max {d} ulp (at x = {x:e})");
    assert!(d <= BOUND, "{d} ulp at x = {x:e}");
}

#[test]
fn branch_boundaries_and_special_values() {
    let edges = [
        0.0,
        f64::MIN_POSITIVE,
        f64::from_bits(1),
        2f64.powi(-27) * std::f64::consts::SQRT_2,
        std::f64::consts::FRAC_PI_4,
        f64::from_bits(0x3fe9_21fb_ffff_ffff),
        2f64.powi(20) * FRAC_PI_2,
        f64::from_bits(0x4139_21fb_0000_0000),
        f64::MAX,
        1e300,
        1e22,
        2f64.powi(53),
    ];
    for x in edges {
        for y in [x, -x] {
            let (d, at) = worst(around(y, 256));
            assert!(d <= BOUND, "{d} ulp at x = {at:e}");
        }
    }
    assert_eq!(sin_cos(-0.0).0.to_bits(), (-0.0f64).to_bits());
    assert_eq!(sin_cos(0.0), (0.0, 1.0));
    for x in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let (s, c) = sin_cos(x);
        assert!(s.is_nan() && c.is_nan(), "{x}");
    }
}

#[test]
fn absolute_error_is_below_1e_15() {
    // The stated absolute bound, on the scale the arm sees: |x| ≤ 1e3.
    let mut rng = Stream(3);
    let mut worst: f64 = 0.0;
    for _ in 0..500_000 {
        let x = rng.uniform(-1e3, 1e3);
        let (s, c) = sin_cos(x);
        worst = worst.max((s - x.sin()).abs()).max((c - x.cos()).abs());
    }
    println!("|x| <= 1e3: max absolute difference {worst:e}");
    assert!(worst <= 1e-15, "{worst:e}");
}

/// `sin_cos2` gives, in every pair, the bits `sin_cos` gives one angle at
/// a time: both lanes small, medium or mixed, and every case that leaves
/// the lanes (tiny, huge, non-finite, a cancelling reduction).
#[test]
fn two_at_a_time_are_the_bits_of_one_at_a_time() {
    let same = |a: (f64, f64), b: (f64, f64)| {
        a.0.to_bits() == b.0.to_bits() && a.1.to_bits() == b.1.to_bits()
    };
    let mut rng = Stream(4);
    let mut pool: Vec<f64> = Vec::new();
    for _ in 0..200_000 {
        pool.push(rng.uniform(-1.0, 1.0));
        pool.push(rng.uniform(-1e3, 1e3));
        pool.push(rng.uniform(-4.0, 4.0));
    }
    for k in -700i32..=700 {
        pool.extend(around(f64::from(k) * FRAC_PI_2, 8));
    }
    let edges = [
        0.0,
        -0.0,
        f64::from_bits(1),
        2f64.powi(-27) * std::f64::consts::SQRT_2,
        std::f64::consts::FRAC_PI_4,
        f64::from_bits(0x3fe9_21fb_ffff_ffff),
        2f64.powi(20) * FRAC_PI_2,
        1e22,
        f64::MAX,
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ];
    for x in edges {
        pool.extend(around(x, 4));
        pool.extend(around(-x, 4));
    }
    let mut checked = 0u64;
    for pair in pool.chunks_exact(2).chain(pool[1..].chunks_exact(2)) {
        let [a, b] = super::sin_cos2([pair[0], pair[1]]);
        assert!(same(a, sin_cos(pair[0])), "lane 0 of {pair:?}");
        assert!(same(b, sin_cos(pair[1])), "lane 1 of {pair:?}");
        checked += 1;
    }
    assert!(checked > 600_000, "{checked} pairs");
}
