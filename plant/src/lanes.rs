//! Two `f64` lanes, one per joint of a two-link arm ([`crate::planar2`]).
//!
//! Every operation is the IEEE-754 double operation of each lane on its own
//! (`+ − × ÷`, correctly rounded, no fused multiply-add), so a computation
//! written with [`F2`] gives the bits its scalar form gives, on every
//! machine. Where SSE2 is enabled at compile time (every x86-64 target:
//! it is part of the baseline) the lanes are one SSE2 register; elsewhere
//! they are a plain pair.

use core::ops::{Add, Div, Mul, Sub};

use crate::math::Real;

// SAFETY (every `unsafe` block of this module): the intrinsics called are
// SSE2 register operations without memory access, and this module is
// compiled only when SSE2 is enabled for the whole build
// (`cfg(target_feature = "sse2")`), so their one requirement holds.
#[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
#[allow(unsafe_code)]
mod imp {
    use core::arch::x86_64::{
        __m128d, _mm_add_pd, _mm_andnot_pd, _mm_cmple_pd, _mm_cvtsd_f64, _mm_div_pd,
        _mm_movemask_pd, _mm_mul_pd, _mm_set_pd, _mm_set1_pd, _mm_shuffle_pd, _mm_sub_pd,
        _mm_unpackhi_pd,
    };

    use crate::math::Real;

    /// Lane 0 and lane 1 of one SSE2 register.
    #[derive(Clone, Copy, Debug)]
    pub(crate) struct F2(__m128d);

    impl F2 {
        #[inline(always)]
        pub fn new(lo: Real, hi: Real) -> Self {
            unsafe { Self(_mm_set_pd(hi, lo)) }
        }
        #[inline(always)]
        pub fn splat(x: Real) -> Self {
            unsafe { Self(_mm_set1_pd(x)) }
        }
        #[inline(always)]
        pub fn lo(self) -> Real {
            unsafe { _mm_cvtsd_f64(self.0) }
        }
        #[inline(always)]
        pub fn hi(self) -> Real {
            unsafe { _mm_cvtsd_f64(_mm_unpackhi_pd(self.0, self.0)) }
        }
        /// `[hi, lo]`.
        #[inline(always)]
        pub fn swap(self) -> Self {
            unsafe { Self(_mm_shuffle_pd::<1>(self.0, self.0)) }
        }
        /// Whether `|lane| ≤ t` in both lanes (false for a NaN lane).
        #[inline(always)]
        pub fn abs_le(self, t: Real) -> bool {
            let abs = unsafe { _mm_andnot_pd(_mm_set1_pd(-0.0), self.0) };
            unsafe { _mm_movemask_pd(_mm_cmple_pd(abs, _mm_set1_pd(t))) == 0b11 }
        }
        #[inline(always)]
        pub(super) fn add(self, o: Self) -> Self {
            unsafe { Self(_mm_add_pd(self.0, o.0)) }
        }
        #[inline(always)]
        pub(super) fn sub(self, o: Self) -> Self {
            unsafe { Self(_mm_sub_pd(self.0, o.0)) }
        }
        #[inline(always)]
        pub(super) fn mul(self, o: Self) -> Self {
            unsafe { Self(_mm_mul_pd(self.0, o.0)) }
        }
        #[inline(always)]
        pub(super) fn div(self, o: Self) -> Self {
            unsafe { Self(_mm_div_pd(self.0, o.0)) }
        }
    }
}

#[cfg(not(all(target_arch = "x86_64", target_feature = "sse2")))]
mod imp {
    use crate::math::Real;

    /// Lane 0 and lane 1.
    #[derive(Clone, Copy, Debug)]
    pub(crate) struct F2([Real; 2]);

    impl F2 {
        #[inline(always)]
        pub fn new(lo: Real, hi: Real) -> Self {
            Self([lo, hi])
        }
        #[inline(always)]
        pub fn splat(x: Real) -> Self {
            Self([x, x])
        }
        #[inline(always)]
        pub fn lo(self) -> Real {
            self.0[0]
        }
        #[inline(always)]
        pub fn hi(self) -> Real {
            self.0[1]
        }
        /// `[hi, lo]`.
        #[inline(always)]
        pub fn swap(self) -> Self {
            Self([self.0[1], self.0[0]])
        }
        /// Whether `|lane| ≤ t` in both lanes (false for a NaN lane).
        #[inline(always)]
        pub fn abs_le(self, t: Real) -> bool {
            self.0[0].abs() <= t && self.0[1].abs() <= t
        }
        #[inline(always)]
        pub(super) fn add(self, o: Self) -> Self {
            Self([self.0[0] + o.0[0], self.0[1] + o.0[1]])
        }
        #[inline(always)]
        pub(super) fn sub(self, o: Self) -> Self {
            Self([self.0[0] - o.0[0], self.0[1] - o.0[1]])
        }
        #[inline(always)]
        pub(super) fn mul(self, o: Self) -> Self {
            Self([self.0[0] * o.0[0], self.0[1] * o.0[1]])
        }
        #[inline(always)]
        pub(super) fn div(self, o: Self) -> Self {
            Self([self.0[0] / o.0[0], self.0[1] / o.0[1]])
        }
    }
}

pub(crate) use imp::F2;

impl F2 {
    #[inline(always)]
    pub fn from_array(a: [Real; 2]) -> Self {
        Self::new(a[0], a[1])
    }
    #[inline(always)]
    pub fn to_array(self) -> [Real; 2] {
        [self.lo(), self.hi()]
    }
}

/// What the kernels written once for a scalar and for two lanes need: the
/// IEEE operations and constants. A function generic over it performs the
/// same operations in the same order on [`Real`] and on each lane of [`F2`].
pub(crate) trait Lanes:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self>
{
    /// `x` in every lane.
    fn splat(x: Real) -> Self;
}

impl Lanes for Real {
    #[inline(always)]
    fn splat(x: Real) -> Self {
        x
    }
}

impl Lanes for F2 {
    #[inline(always)]
    fn splat(x: Real) -> Self {
        F2::splat(x)
    }
}

impl Add for F2 {
    type Output = F2;
    #[inline(always)]
    fn add(self, o: F2) -> F2 {
        F2::add(self, o)
    }
}

impl Sub for F2 {
    type Output = F2;
    #[inline(always)]
    fn sub(self, o: F2) -> F2 {
        F2::sub(self, o)
    }
}

impl Mul for F2 {
    type Output = F2;
    #[inline(always)]
    fn mul(self, o: F2) -> F2 {
        F2::mul(self, o)
    }
}

impl Div for F2 {
    type Output = F2;
    #[inline(always)]
    fn div(self, o: F2) -> F2 {
        F2::div(self, o)
    }
}

impl Mul<Real> for F2 {
    type Output = F2;
    #[inline(always)]
    fn mul(self, s: Real) -> F2 {
        F2::mul(self, F2::splat(s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Awkward operands: subnormals, signed zeros, huge and tiny values,
    /// infinities, NaN and ordinary ones.
    const VALUES: [Real; 12] = [
        0.0,
        -0.0,
        1.0,
        -3.5,
        1e-310,
        -2.2e-308,
        1.7e308,
        0.1,
        core::f64::consts::PI,
        Real::INFINITY,
        Real::NEG_INFINITY,
        Real::NAN,
    ];

    fn same(a: Real, b: Real) -> bool {
        a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
    }

    #[test]
    fn every_lane_operation_is_the_scalar_operation() {
        for &a in &VALUES {
            for &b in &VALUES {
                for &c in &VALUES {
                    let x = F2::new(a, b);
                    let y = F2::new(c, a);
                    let cases = [
                        ((x + y).to_array(), [a + c, b + a]),
                        ((x - y).to_array(), [a - c, b - a]),
                        ((x * y).to_array(), [a * c, b * a]),
                        ((x / y).to_array(), [a / c, b / a]),
                        ((x * c).to_array(), [a * c, b * c]),
                        (x.swap().to_array(), [b, a]),
                        (F2::splat(c).to_array(), [c, c]),
                    ];
                    for (got, want) in cases {
                        assert!(
                            same(got[0], want[0]) && same(got[1], want[1]),
                            "{a:e} {b:e} {c:e}: {got:?} != {want:?}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn abs_le_holds_only_when_both_lanes_are_within() {
        assert!(F2::new(-0.5, 0.5).abs_le(0.5));
        assert!(F2::new(0.0, -0.0).abs_le(0.0));
        assert!(!F2::new(0.25, -0.75).abs_le(0.5));
        assert!(!F2::new(-0.75, 0.25).abs_le(0.5));
        assert!(!F2::new(Real::NAN, 0.0).abs_le(1.0));
        assert!(!F2::new(0.0, Real::NAN).abs_le(1.0));
        assert!(!F2::new(Real::INFINITY, 0.0).abs_le(1e308));
    }
}
