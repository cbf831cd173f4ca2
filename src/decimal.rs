//! Fast decimal output of `f64`, byte for byte what Rust's `{}` prints.
//!
//! `trajectory.csv` is written with `{}`: the shortest decimal that reads
//! back to the same bits, in positional notation. `core::fmt` computes it
//! with Grisu and a Dragon fallback, about 90 ns a value here; writing a
//! row cost more than computing the tick. [`Decimal::push`] takes the
//! digits from `zmij` (Schubfach, the same shortest and closest digits)
//! and keeps Rust's layout:
//!
//! - `zmij` writes positional notation for 1e-5 ≤ |v| < 1e16 and adds
//!   `.0` to integers; Rust never does. Values in [1e-5, 1e15) take the
//!   fast path with that suffix removed.
//! - Below 1e-5 `zmij` writes `d.ddde-N`; Rust writes the same digits
//!   positionally, `0.` and N − 1 zeros before them. Normal values below
//!   1e-5 take that layout from `zmij`'s digits; zeros are written as `0`
//!   and `-0`. Every other value (subnormal, ≥ 1e15, not finite) goes to
//!   `{}`.
//! - When two shortest decimals lie exactly as close to the value (its
//!   exact expansion has one digit more than the shortest, ending in 5),
//!   Rust rounds the tie up and `zmij` to even. Such a tie needs an exact
//!   expansion of at most 18 significant digits, i.e. m·5^f < 10^18 for
//!   v = m·2^−f with m odd. Those values (1 + 2^−17, 10^15 + 0.25, …) go to
//!   `{}` as well.
//!
//! The unit tests compare both over random bit patterns, tie-prone values
//! and the boundaries.

use std::fmt::Write as _;

/// A reusable formatter (its scratch buffer lives here, nothing allocates).
#[derive(Default)]
pub struct Decimal {
    buf: zmij::Buffer,
}

impl std::fmt::Debug for Decimal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Decimal")
    }
}

impl Decimal {
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends `v` to `out` exactly as `write!(out, "{v}")` would.
    #[inline(always)]
    pub fn push(&mut self, out: &mut String, v: f64) {
        if fast_path(v) {
            let s = self.buf.format_finite(v);
            out.push_str(s.strip_suffix(".0").unwrap_or(s));
        } else {
            self.push_other(out, v);
        }
    }

    /// [`Decimal::push`] of a value off the fast path: zeros, normal values
    /// below 1e-5 without a tie (`zmij`'s `[-]d[.ddd]e-N` laid out as
    /// `[-]0.`, N − 1 zeros, `dddd`), and everything else by `{}`.
    #[cold]
    fn push_other(&mut self, out: &mut String, v: f64) {
        if v == 0.0 {
            out.push_str(if v.is_sign_negative() { "-0" } else { "0" });
            return;
        }
        let a = v.abs();
        let small = (f64::MIN_POSITIVE..1e-5).contains(&a) && !tie_prone(a);
        let s = self.buf.format_finite(v);
        let parsed = s.split_once('e').and_then(|(mantissa, exp)| {
            let exp: i32 = exp.parse().ok()?;
            (exp < 0).then_some((mantissa, exp))
        });
        let Some((mantissa, exp)) = parsed.filter(|_| small) else {
            let _ = write!(out, "{v}");
            return;
        };
        let digits = match mantissa.strip_prefix('-') {
            Some(d) => {
                out.push('-');
                d
            }
            None => mantissa,
        };
        // d.ddd × 10^exp = 0.(−exp − 1 zeros)dddd.
        const ZEROS: &str = "0000000000000000000000000000000000000000000000000000000000000000";
        out.push_str("0.");
        let mut zeros = (-1 - exp) as usize;
        while zeros > 0 {
            let n = zeros.min(ZEROS.len());
            out.push_str(&ZEROS[..n]);
            zeros -= n;
        }
        let (first, rest) = digits.split_once('.').unwrap_or((digits, ""));
        out.push_str(first);
        out.push_str(rest);
    }
}

/// Whether `zmij`'s digits, minus a `.0`, are Rust's for `v`.
#[inline]
fn fast_path(v: f64) -> bool {
    let a = v.abs();
    (1e-5..1e15).contains(&a) && !tie_prone(a)
}

/// Whether the normal `a` > 0, below 1e15, may lie exactly halfway between
/// two shortest decimals (where `zmij` rounds to even and Rust up).
#[inline(always)]
fn tie_prone(a: f64) -> bool {
    // a is normal here: a = m·2^e with the implicit bit set.
    let bits = a.to_bits();
    let m = (bits & ((1 << 52) - 1)) | (1 << 52);
    let e = ((bits >> 52) as i32) - 1075;
    let tz = m.trailing_zeros() as i32;
    let (m, e) = (m >> tz, e + tz);
    if e >= 0 {
        return false; // an integer below 2^53: printed exactly by both
    }
    let f = -e as u32;
    // 5^26 > 10^18: beyond it the exact expansion is longer than 18 digits.
    f <= 25 && u128::from(m) * 5u128.pow(f) < 1_000_000_000_000_000_000
}

#[cfg(test)]
mod tests {
    use super::*;

    fn same(d: &mut Decimal, v: f64) {
        let mut a = String::new();
        let mut b = String::new();
        write!(a, "{v}").expect("fmt");
        d.push(&mut b, v);
        assert_eq!(a, b, "{v:e} (bits {:#x})", v.to_bits());
    }

    #[test]
    fn matches_display_on_random_bit_patterns_and_moderate_values() {
        let mut d = Decimal::new();
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        for _ in 0..400_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            same(&mut d, f64::from_bits(x));
            same(
                &mut d,
                (x >> 11) as f64 / (1u64 << 53) as f64 * 200.0 - 100.0,
            );
            same(&mut d, (x >> 20) as f64 * 1e-3);
            same(&mut d, 1.0 / ((x >> 40) as f64 + 1.0));
        }
    }

    #[test]
    fn matches_display_on_ties_and_boundaries() {
        let mut d = Decimal::new();
        for k in 0..50_000u64 {
            let odd = (2 * k + 1) as f64;
            same(&mut d, 1.0 + odd * 2f64.powi(-17));
            same(&mut d, -(3.0 + odd * 2f64.powi(-16)));
            same(&mut d, 1e15 - 1.0 + (k as f64) * 0.125);
            same(&mut d, 1e14 + (k as f64) * 0.015625);
            same(&mut d, k as f64);
            same(&mut d, k as f64 * 1e-5);
            // Below 1e-5: the positional layout of `zmij`'s digits.
            same(&mut d, k as f64 * 1e-9);
            same(&mut d, -(odd * 1.7e-12));
            same(&mut d, odd * 2f64.powi(-20));
            same(&mut d, -(odd * 2f64.powi(-60)));
        }
        for v in [
            0.0,
            -0.0,
            1.0,
            1e-5,
            1e-5 - 1e-21,
            9.999999999999999e-6,
            -9.999999999999999e-6,
            1e-6,
            1.5e-7,
            -3e-300,
            1e-307,
            f64::MIN_POSITIVE * 3.0,
            1e15,
            1e15 - 0.125,
            999999999999999.9,
            1e16,
            1e21,
            5e-324,
            f64::MIN_POSITIVE,
            f64::MAX,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            std::f64::consts::FRAC_PI_2,
        ] {
            same(&mut d, v);
        }
    }
}
