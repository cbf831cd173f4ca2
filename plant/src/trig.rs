//! `sin` and `cos` of one angle in plain IEEE-754 double arithmetic.
//!
//! [`sin_cos`] uses only `+ − × ÷` on `f64` (Rust never contracts them into
//! fused multiply-adds), integer operations and comparisons: no `mul_add`, no
//! target-feature dependent code, no call into the platform's libm. The same
//! input therefore gives the same bits on every IEEE-754 machine, so a
//! recorded run replays bit for bit on a host whose libm differs (glibc's
//! `sincos` picks an FMA or non-FMA variant at load time, musl, macOS and
//! Windows have their own).
//!
//! Accuracy: within 1 ulp of the exact value (the kernels' bound), checked
//! against `f64::sin`/`f64::cos` in the tests below (|x| ≤ 1e3, near every
//! multiple of π/2 there, and huge arguments up to `f64::MAX`).
//!
//! Algorithm and coefficients are fdlibm's (`__kernel_sin`, `__kernel_cos`,
//! the medium branch of `__ieee754_rem_pio2`, as simplified in musl):
//! reduction `x = n·π/2 + r`, |r| ≤ π/4, with π/2 in three 33-bit pieces
//! (exact products for |n| < 2^20, a second and third round when the first
//! cancels), then minimax polynomials on [−π/4, π/4]. Arguments
//! |x| ≥ 2^20·π/2 are reduced with 192 bits of 2/π taken from a table at the
//! argument's exponent (Payne–Hanek), in integer arithmetic.
//!
//! The fdlibm code carries this notice:
//!
//! > Copyright (C) 1993 by Sun Microsystems, Inc. All rights reserved.
//! >
//! > Developed at SunPro, a Sun Microsystems, Inc. business.
//! > Permission to use, copy, modify, and distribute this
//! > software is freely granted, provided that this notice
//! > is preserved.

use crate::lanes::{F2, Lanes};
use crate::math::Real;

// sin kernel, |x| ≤ π/4: sin x ≈ x + S1 x³ + … + S6 x¹³ (error < 2^-58).
const S1: Real = f64::from_bits(0xBFC5_5555_5555_5549);
const S2: Real = f64::from_bits(0x3F81_1111_1110_F8A6);
const S3: Real = f64::from_bits(0xBF2A_01A0_19C1_61D5);
const S4: Real = f64::from_bits(0x3EC7_1DE3_57B1_FE7D);
const S5: Real = f64::from_bits(0xBE5A_E5E6_8A2B_9CEB);
const S6: Real = f64::from_bits(0x3DE5_D93A_5ACF_D57C);

// cos kernel, |x| ≤ π/4: cos x ≈ 1 − x²/2 + C1 x⁴ + … + C6 x¹⁴ (error < 2^-58).
const C1: Real = f64::from_bits(0x3FA5_5555_5555_554C);
const C2: Real = f64::from_bits(0xBF56_C16C_16C1_5177);
const C3: Real = f64::from_bits(0x3EFA_01A0_19CB_1590);
const C4: Real = f64::from_bits(0xBE92_7E4F_809C_52AD);
const C5: Real = f64::from_bits(0x3E21_EE9E_BDB4_B1C4);
const C6: Real = f64::from_bits(0xBDA8_FAE9_BE88_38D4);

/// 2/π, rounded.
const INV_PIO2: Real = f64::from_bits(0x3FE4_5F30_6DC9_C883);
/// π/4, rounded.
const PIO4: Real = f64::from_bits(0x3FE9_21FB_5444_2D18);
/// π/2 = PIO2_1 + PIO2_2 + PIO2_3 + PIO2_3T; the first three have 33
/// significant bits, so `n·PIO2_k` is exact for |n| < 2^20.
const PIO2_1: Real = f64::from_bits(0x3FF9_21FB_5440_0000);
const PIO2_1T: Real = f64::from_bits(0x3DD0_B461_1A62_6331);
const PIO2_2: Real = f64::from_bits(0x3DD0_B461_1A60_0000);
const PIO2_2T: Real = f64::from_bits(0x3BA3_198A_2E03_7073);
const PIO2_3: Real = f64::from_bits(0x3BA3_198A_2E00_0000);
const PIO2_3T: Real = f64::from_bits(0x397B_839A_2520_49C1);
/// 1.5·2^52: `x + TO_INT − TO_INT` rounds x to the nearest integer.
const TO_INT: Real = 1.5 / f64::EPSILON;

/// π/2 as a double-double (for the large-argument reduction).
const PIO2_HI: Real = f64::from_bits(0x3FF9_21FB_5444_2D18);
const PIO2_LO: Real = f64::from_bits(0x3C91_A626_3314_5C07);

/// The first 1280 bits of 2/π, most significant first: bit i of the
/// fraction (weight 2^-i, i ≥ 1) is bit 64 − ((i − 1) mod 64) − 1 of word
/// (i − 1) / 64.
const TWO_OVER_PI: [u64; 20] = [
    0xA2F9_836E_4E44_1529,
    0xFC27_57D1_F534_DDC0,
    0xDB62_9599_3C43_9041,
    0xFE51_63AB_DEBB_C561,
    0xB724_6E3A_424D_D2E0,
    0x0649_2EEA_09D1_921C,
    0xFE1D_EB1C_B129_A73E,
    0xE882_35F5_2EBB_4484,
    0xE99C_7026_B45F_7E41,
    0x3991_D639_8353_39F4,
    0x9C84_5F8B_BDF9_283B,
    0x1FF8_97FF_DE05_980F,
    0xEF2F_118B_5A0A_6D1F,
    0x6D36_7ECF_27CB_09B7,
    0x4F46_3F66_9E5F_EA2D,
    0x7527_BAC7_EBE5_F17B,
    0x3D07_39F7_8A52_92EA,
    0x6BFB_5FB1_1F8D_5D08,
    0x5603_3046_FC7B_6BAB,
    0xF0CF_BC20_9AF4_361D,
];

/// `(sin x, cos x)` for `x` in radians, deterministic to the bit on every
/// IEEE-754 machine (see the module docs); NaN for a NaN or infinite `x`.
///
/// Within 1 ulp of the exact values: the tests bound the distance to
/// `f64::sin`/`f64::cos` (glibc, itself < 1 ulp) by 1 ulp over |x| ≤ 1e3,
/// around every multiple of π/2 there and for huge |x|.
#[inline]
pub fn sin_cos(x: Real) -> (Real, Real) {
    let ix = high_word(x) & 0x7fff_ffff;
    if ix <= 0x3fe9_21fb {
        // |x| ≲ π/4.
        if ix < 0x3e46_a09e {
            // |x| < 2^-27·√2: sin x = x and cos x = 1 to within half an ulp.
            return (x, 1.0);
        }
        return (sin_kernel_exact(x), cos_kernel(x, 0.0));
    }
    if ix >= 0x7ff0_0000 {
        return (Real::NAN, Real::NAN);
    }
    let (n, y0, y1) = if ix < 0x4139_21fb {
        rem_pio2_medium(x, ix)
    } else {
        rem_pio2_large(x)
    };
    in_quadrant(n, sin_kernel(y0, y1), cos_kernel(y0, y1))
}

/// [`sin_cos`] of two angles at once: `[(sin x₀, cos x₀), (sin x₁, cos x₁)]`,
/// the same bits as two calls.
///
/// Where both angles are in the ranges a control loop lives in
/// (2^-27·√2 ≤ |x| < 2^20·π/2, one reduction round enough) the two run in
/// the lanes of one SSE2 register (`F2`): the reduction and both kernels
/// are the scalar path's IEEE operations, lane by lane, and the quadrant is
/// chosen per angle. An angle at most π/4 is reduced by nothing (`n = 0`,
/// `y = x` exactly) and takes the exact-argument sine kernel, as in
/// [`sin_cos`]; every other case (a tiny, huge or non-finite angle, a
/// reduction that cancels) is [`sin_cos`] for both.
#[inline]
pub fn sin_cos2(x: [Real; 2]) -> [(Real, Real); 2] {
    let ix = [high_word(x[0]) & 0x7fff_ffff, high_word(x[1]) & 0x7fff_ffff];
    let laned = |i: u32| (0x3e46_a09e..0x4139_21fb).contains(&i);
    if !(laned(ix[0]) && laned(ix[1])) {
        return [sin_cos(x[0]), sin_cos(x[1])];
    }
    let small = [ix[0] <= 0x3fe9_21fb, ix[1] <= 0x3fe9_21fb];
    let xs = F2::from_array(x);
    // A small lane takes n = 0, so r = x, w = 0 and y = (x, 0) exactly.
    let f = nearest_quadrant(xs);
    let f = F2::new(
        if small[0] { 0.0 } else { f.lo() },
        if small[1] { 0.0 } else { f.hi() },
    );
    let (r, w) = first_round(xs, f);
    let y0 = r - w;
    let exponent = |v: Real| ((high_word(v) >> 20) & 0x7ff) as i32;
    let y0s = y0.to_array();
    for j in 0..2 {
        // A medium lane the scalar path would round again (directed
        // rounding only) or reduce further (cancellation): scalar.
        if !small[j]
            && (y0s[j] < -PIO4 || y0s[j] > PIO4 || (ix[j] >> 20) as i32 - exponent(y0s[j]) > 16)
        {
            return [sin_cos(x[0]), sin_cos(x[1])];
        }
    }
    let y1 = (r - y0) - w;
    let exact = sin_kernel_exact(y0).to_array();
    let tail = sin_kernel(y0, y1).to_array();
    let c = cos_kernel(y0, y1).to_array();
    let n = f.to_array();
    // |n| < 2^20 + 1: the conversion is exact.
    let pick = |j: usize| {
        if small[j] {
            (exact[j], c[j])
        } else {
            in_quadrant(n[j] as i32, tail[j], c[j])
        }
    };
    [pick(0), pick(1)]
}

#[inline(always)]
fn high_word(x: Real) -> u32 {
    (x.to_bits() >> 32) as u32
}

// The kernels and the first reduction round are written once over
// [`Lanes`]: on a scalar for `sin_cos`, in both lanes for `sin_cos2`.

/// sin x for |x| ≤ π/4 given exactly.
#[inline(always)]
fn sin_kernel_exact<T: Lanes>(x: T) -> T {
    let k = T::splat;
    let z = x * x;
    let w = z * z;
    let r = k(S2) + z * (k(S3) + z * k(S4)) + z * w * (k(S5) + z * k(S6));
    let v = z * x;
    x + v * (k(S1) + z * r)
}

/// sin(x + y) for |x| ≤ π/4 and the tail |y| ≤ ulp(x)/2.
#[inline(always)]
fn sin_kernel<T: Lanes>(x: T, y: T) -> T {
    let k = T::splat;
    let z = x * x;
    let w = z * z;
    let r = k(S2) + z * (k(S3) + z * k(S4)) + z * w * (k(S5) + z * k(S6));
    let v = z * x;
    x - ((z * (k(0.5) * y - v * r) - y) - v * k(S1))
}

/// cos(x + y) for |x| ≤ π/4 and the tail |y| ≤ ulp(x)/2.
#[inline(always)]
fn cos_kernel<T: Lanes>(x: T, y: T) -> T {
    let k = T::splat;
    let z = x * x;
    let w = z * z;
    let r = z * (k(C1) + z * (k(C2) + z * k(C3))) + w * w * (k(C4) + z * (k(C5) + z * k(C6)));
    let hz = k(0.5) * z;
    let w = k(1.0) - hz;
    w + (((k(1.0) - w) - hz) + (z * r - x * y))
}

/// `n`, the multiple of π/2 nearest `x`, as a float.
#[inline(always)]
fn nearest_quadrant<T: Lanes>(x: T) -> T {
    x * T::splat(INV_PIO2) + T::splat(TO_INT) - T::splat(TO_INT)
}

/// The first reduction round's `(r, w)`: `x − n·π/2 ≈ r − w`.
#[inline(always)]
fn first_round<T: Lanes>(x: T, n: T) -> (T, T) {
    (x - n * T::splat(PIO2_1), n * T::splat(PIO2_1T))
}

/// `(sin x, cos x)` from the kernels' `(s, c)` of `x − n·π/2`.
#[inline(always)]
fn in_quadrant(n: i32, s: Real, c: Real) -> (Real, Real) {
    match n & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// `x = n·π/2 + y0 + y1`, |y0 + y1| ≤ π/4, for π/4 < |x| < 2^20·π/2
/// (`ix` is |x|'s high word); y0 + y1 is accurate to ≥ 85 bits beyond the
/// cancellation (fdlibm's three-round reduction).
#[inline(always)]
fn rem_pio2_medium(x: Real, ix: u32) -> (i32, Real, Real) {
    let mut f = nearest_quadrant(x);
    let (mut r, mut w) = first_round(x, f);
    // Only reachable under directed rounding; kept so |y0| ≤ π/4 always.
    if r - w < -PIO4 {
        f -= 1.0;
        (r, w) = first_round(x, f);
    } else if r - w > PIO4 {
        f += 1.0;
        (r, w) = first_round(x, f);
    }
    let mut y0 = r - w;
    let exponent = |v: Real| ((high_word(v) >> 20) & 0x7ff) as i32;
    let ex = (ix >> 20) as i32;
    if ex - exponent(y0) > 16 {
        // The first round cancelled more than 16 bits: 2nd round, 118 bits.
        let t = r;
        w = f * PIO2_2;
        r = t - w;
        w = f * PIO2_2T - ((t - r) - w);
        y0 = r - w;
        if ex - exponent(y0) > 49 {
            // 3rd round, 151 bits: covers every double below 2^20·π/2.
            let t = r;
            w = f * PIO2_3;
            r = t - w;
            w = f * PIO2_3T - ((t - r) - w);
            y0 = r - w;
        }
    }
    let y1 = (r - y0) - w;
    // |f| < 2^20 + 1: the conversion is exact.
    (f as i32, y0, y1)
}

/// `x = n·π/2 + y0 + y1` (n mod 4 only), |y0 + y1| ≤ π/4, for finite
/// |x| ≥ 2^20·π/2: x·(2/π) mod 4 from x's 53-bit integer significand times
/// the 192 bits of 2/π that matter at x's exponent, in integer arithmetic.
/// The 2/π bits dropped below the window cost < 2^-139 of a quadrant, far
/// below the closest approach of a double to a multiple of π/2 (≈ 2^-62).
#[cold]
fn rem_pio2_large(x: Real) -> (i32, Real, Real) {
    let bits = x.to_bits();
    let negative = bits >> 63 != 0;
    let biased = ((bits >> 52) & 0x7ff) as i32;
    // |x| = m·2^e with m < 2^53 (x is normal here: |x| > 1.6e6).
    let m = (bits & ((1 << 52) - 1)) | (1 << 52);
    let e = biased - 1075;
    // Fraction bit i of 2/π (weight 2^-i) adds m·2^(e−i) to x·2/π, a
    // multiple of 4 for i ≤ e − 2: the window starts at i0 = max(e − 1, 1).
    let i0 = (e - 1).max(1);
    let offset = (i0 - 1) as usize;
    let (word, shift) = (offset / 64, (offset % 64) as u32);
    let limb = |k: usize| -> u64 {
        let hi = TWO_OVER_PI[word + k];
        if shift == 0 {
            hi
        } else {
            (hi << shift) | (TWO_OVER_PI[word + k + 1] >> (64 - shift))
        }
    };
    // W = the 192 bits i0 ..= i0 + 191, W·2^-(i0+191) ≈ the 2/π they carry.
    let w = [limb(2), limb(1), limb(0)]; // little-endian limbs
    // P = m·W, 256 bits little-endian.
    let mut p = [0u64; 4];
    let mut carry: u128 = 0;
    for k in 0..3 {
        let t = u128::from(m) * u128::from(w[k]) + carry;
        p[k] = t as u64;
        carry = t >> 64;
    }
    p[3] = carry as u64;
    // x·2/π ≡ P·2^-s (mod 4) with s = i0 + 191 − e ∈ [192, 225].
    let s = (i0 + 191 - e) as u32;
    let get64 = |b: u32| -> u64 {
        let (k, sh) = ((b / 64) as usize, b % 64);
        let lo = p[k] >> sh;
        if sh == 0 || k + 1 >= 4 {
            lo
        } else {
            lo | (p[k + 1] << (64 - sh))
        }
    };
    let mut n = (get64(s) & 3) as i32;
    // The fraction's top 128 bits, F·2^-128 ∈ [0, 1).
    let mut frac = (u128::from(get64(s - 64)) << 64) | u128::from(get64(s - 128));
    let mut below = false;
    if frac >> 127 != 0 {
        // Fraction ≥ ½: round to the next quadrant, remainder −(1 − F).
        frac = frac.wrapping_neg();
        n += 1;
        below = true;
    }
    let (y0, y1) = if frac == 0 {
        (0.0, 0.0)
    } else {
        let lz = frac.leading_zeros() as i32;
        let g = frac << lz;
        let hi = (g >> 75) as u64 as Real; // 53 bits, exact
        let lo = ((g >> 11) as u64) as Real; // the next 64 bits, rounded
        // t = F·2^-128 = hi·2^(-53-lz) + lo·2^(-117-lz).
        let t_hi = hi * pow2(-53 - lz);
        let t_lo = lo * pow2(-117 - lz);
        // (t_hi + t_lo)·(PIO2_HI + PIO2_LO) as a double-double.
        let p = t_hi * PIO2_HI;
        let err = two_product_error(t_hi, PIO2_HI, p) + (t_hi * PIO2_LO + t_lo * PIO2_HI);
        let y0 = p + err;
        (y0, err - (y0 - p))
    };
    let (y0, y1) = if below { (-y0, -y1) } else { (y0, y1) };
    if negative {
        (-n, -y0, -y1)
    } else {
        (n, y0, y1)
    }
}

/// 2^k for a normal-range k.
#[inline(always)]
fn pow2(k: i32) -> Real {
    f64::from_bits(((1023 + k) as u64) << 52)
}

/// The rounding error of `p = a·b` (Dekker's product, no FMA).
#[inline(always)]
fn two_product_error(a: Real, b: Real, p: Real) -> Real {
    let (ah, al) = split(a);
    let (bh, bl) = split(b);
    ((ah * bh - p) + ah * bl + al * bh) + al * bl
}

/// Veltkamp's split of a into 26- and 27-bit halves.
#[inline(always)]
fn split(a: Real) -> (Real, Real) {
    let c = 134_217_729.0 * a; // 2^27 + 1
    let hi = c - (c - a);
    (hi, a - hi)
}

#[cfg(test)]
mod tests;
