//! The two-link arm in closed form (`docs/model.md`, "The arm (plant)").
//!
//! With `c_1 = cos q_1`, `s_2 = sin q_2`, `c_2 = cos q_2`,
//! `c_12 = cos(q_1 + q_2) = c_1 c_2 − s_1 s_2` (angle-sum identity, so one
//! [`sin_cos`] per joint), `k_1 = (α_1² + β_1) l_1²`, `k_2 = (α_2² + β_2) l_2²`
//! and `k_3 = α_2 l_1 l_2`:
//!
//! ```text
//! M  = m_1 [k_1 0; 0 0] + m_2 [l_1² + k_2 + 2 k_3 c_2,  k_2 + k_3 c_2;  k_2 + k_3 c_2,  k_2]
//! Cq̇ = m_2 k_3 s_2 [−(2 q̇_1 q̇_2 + q̇_2²);  q̇_1²]
//! G  = m_1 [α_1 l_1 g c_1; 0] + m_2 [g (l_1 c_1 + α_2 l_2 c_12);  g α_2 l_2 c_12]
//! Ṁ  = m_2 k_3 s_2 q̇_2 [−2, −1; −1, 0]
//! ```
//!
//! The generic code (dynamics, forward and inverse dynamics, regressors,
//! RK4) calls into this module when its const generic `N` is 2; the branch
//! is resolved at compile time. The n-link code stays the reference the
//! tests compare this module against.

use crate::geometry::Geometry;
use crate::lanes::{F2, Lanes};
use crate::math::{JointTrig, Matrix, Real, Vector, sin_cos};

/// `[v_1, v_2]` of a joint-space vector; only called with `N == 2`.
#[inline(always)]
pub(crate) fn pair<const N: usize>(v: &Vector<N>) -> [Real; 2] {
    [v[0], v[1]]
}

/// The joint-space vector `[a_1, a_2]`; only called with `N == 2`.
#[inline(always)]
pub(crate) fn vector<const N: usize>(a: [Real; 2]) -> Vector<N> {
    let mut v = Vector::<N>::zeros();
    v[0] = a[0];
    v[1] = a[1];
    v
}

/// The joint-space matrix `[a_11 a_12; a_21 a_22]`; only called with `N == 2`.
#[inline(always)]
pub(crate) fn matrix<const N: usize>(a: [[Real; 2]; 2]) -> Matrix<N> {
    let mut m = Matrix::<N>::zeros();
    m[(0, 0)] = a[0][0];
    m[(0, 1)] = a[0][1];
    m[(1, 0)] = a[1][0];
    m[(1, 1)] = a[1][1];
    m
}

/// The trigonometric terms of one configuration.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Trig {
    pub c1: Real,
    pub s2: Real,
    pub c2: Real,
    pub c12: Real,
}

impl Trig {
    #[inline(always)]
    pub fn new(q: [Real; 2]) -> Self {
        Angles::new(q).trig()
    }

    /// The terms of `trig` (of some `q`): those [`Trig::new`] gives for
    /// that `q`. Only called with `N == 2`.
    #[inline(always)]
    pub fn of<const N: usize>(trig: &JointTrig<N>) -> Self {
        Angles {
            s: [trig.sin[0], trig.sin[1]],
            c: [trig.cos[0], trig.cos[1]],
        }
        .trig()
    }

    /// [`Trig::of`] `trig` when given, else [`Trig::new`] of `q`.
    #[inline(always)]
    pub fn at<const N: usize>(q: &Vector<N>, trig: Option<&JointTrig<N>>) -> Self {
        match trig {
            Some(t) => Self::of(t),
            None => Self::new(pair(q)),
        }
    }
}

/// Sines and cosines of both joint angles.
#[derive(Clone, Copy, Debug)]
struct Angles {
    s: [Real; 2],
    c: [Real; 2],
}

/// Largest stage offset taken by the angle-sum identity (rad).
const SHIFT_MAX: Real = 0.0625;

impl Angles {
    #[inline(always)]
    fn new(q: [Real; 2]) -> Self {
        let (s1, c1) = sin_cos(q[0]);
        let (s2, c2) = sin_cos(q[1]);
        Self {
            s: [s1, s2],
            c: [c1, c2],
        }
    }

    #[inline(always)]
    fn trig(&self) -> Trig {
        Trig {
            c1: self.c[0],
            s2: self.s[1],
            c2: self.c[1],
            c12: self.c[0] * self.c[1] - self.s[0] * self.s[1],
        }
    }

    /// The angles `q + delta` (this being `q`'s), see [`Model::rk4`].
    #[inline(always)]
    fn advanced(&self, q: [Real; 2], delta: [Real; 2]) -> Self {
        let mut out = *self;
        for j in 0..2 {
            let d = delta[j];
            if d.abs() <= SHIFT_MAX {
                (out.s[j], out.c[j]) = shifted(self.s[j], self.c[j], d);
            } else {
                let (s, c) = sin_cos(q[j] + d);
                out.s[j] = s;
                out.c[j] = c;
            }
        }
        out
    }
}

/// `(sin(q + δ), cos(q + δ))` from `sin q`, `cos q` and |δ| ≤ [`SHIFT_MAX`],
/// in every lane.
#[inline(always)]
fn shifted<T: Lanes>(s: T, c: T, d: T) -> (T, T) {
    let k = T::splat;
    let d2 = d * d;
    // sin δ − δ and cos δ − 1, truncated after δ⁹ and δ⁸: the first terms
    // dropped are < 1.5e-21 and < 2.6e-19 at 1/16.
    let sin_m = d * d2 * (k(-SIN3) + d2 * (k(SIN5) + d2 * (k(-SIN7) + d2 * k(SIN9))));
    let cos_m = d2 * (k(-0.5) + d2 * (k(COS4) + d2 * (k(-COS6) + d2 * k(COS8))));
    let sd = d + sin_m;
    (s + (s * cos_m + c * sd), c + (c * cos_m - s * sd))
}

const SIN3: Real = 1.0 / 6.0;
const SIN5: Real = 1.0 / 120.0;
const SIN7: Real = 1.0 / 5040.0;
const SIN9: Real = 1.0 / 362_880.0;
const COS4: Real = 1.0 / 24.0;
const COS6: Real = 1.0 / 720.0;
const COS8: Real = 1.0 / 40_320.0;

/// Sines and cosines of both joint angles, joint j in lane j.
#[derive(Clone, Copy, Debug)]
struct LaneAngles {
    s: F2,
    c: F2,
}

impl LaneAngles {
    #[inline(always)]
    fn new(q: [Real; 2]) -> Self {
        let (s1, c1) = sin_cos(q[0]);
        let (s2, c2) = sin_cos(q[1]);
        Self {
            s: F2::new(s1, s2),
            c: F2::new(c1, c2),
        }
    }

    /// The lanes of `trig`; only called with `N == 2`.
    #[inline(always)]
    fn of<const N: usize>(trig: &JointTrig<N>) -> Self {
        Self {
            s: F2::new(trig.sin[0], trig.sin[1]),
            c: F2::new(trig.cos[0], trig.cos[1]),
        }
    }

    #[inline(always)]
    fn trig(&self) -> Trig {
        let (s, c) = (self.s, self.c);
        Trig {
            c1: c.lo(),
            s2: s.hi(),
            c2: c.hi(),
            c12: c.lo() * c.hi() - s.lo() * s.hi(),
        }
    }

    /// [`Angles::advanced`] in lanes: the series when both offsets are
    /// within [`SHIFT_MAX`], else joint by joint.
    #[inline(always)]
    fn advanced(&self, q: F2, d: F2) -> Self {
        if !d.abs_le(SHIFT_MAX) {
            let a = Angles {
                s: self.s.to_array(),
                c: self.c.to_array(),
            }
            .advanced(q.to_array(), d.to_array());
            return Self {
                s: F2::from_array(a.s),
                c: F2::from_array(a.c),
            };
        }
        let (s, c) = shifted(self.s, self.c, d);
        Self { s, c }
    }
}

/// `M`, `Ṁ`, `C q̇` and `G` of a two-link arm.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Terms {
    pub mass: [[Real; 2]; 2],
    pub mass_dot: [[Real; 2]; 2],
    pub coriolis: [Real; 2],
    pub gravity: [Real; 2],
}

/// The mass-free constants of a two-link geometry (kept by
/// [`Geometry`], see [`Geometry::shape`]).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Shape {
    /// `k_1 = (α_1² + β_1) l_1²` (m²).
    pub k1: Real,
    /// `k_2 = (α_2² + β_2) l_2²` (m²).
    pub k2: Real,
    /// `k_3 = α_2 l_1 l_2` (m²).
    pub k3: Real,
    /// `l_1²` (m²).
    pub l1_sq: Real,
    /// `g α_1 l_1` (m²/s²).
    pub g_a1_l1: Real,
    /// `g l_1` (m²/s²).
    pub g_l1: Real,
    /// `g α_2 l_2` (m²/s²).
    pub g_a2_l2: Real,
}

impl Shape {
    /// All zero: the constants of a geometry with `N != 2`, never used.
    pub const ZERO: Self = Self {
        k1: 0.0,
        k2: 0.0,
        k3: 0.0,
        l1_sq: 0.0,
        g_a1_l1: 0.0,
        g_l1: 0.0,
        g_a2_l2: 0.0,
    };

    /// The constants of lengths `l`, centre-of-mass fractions `a`, inertia
    /// factors `b` and gravity `g`; only called with `N == 2`.
    #[inline(always)]
    pub fn new<const N: usize>(l: &[Real; N], a: &[Real; N], b: &[Real; N], g: Real) -> Self {
        let (l1, l2) = (l[0], l[1]);
        Self {
            k1: (a[0] * a[0] + b[0]) * (l1 * l1),
            k2: (a[1] * a[1] + b[1]) * (l2 * l2),
            k3: a[1] * l1 * l2,
            l1_sq: l1 * l1,
            g_a1_l1: g * a[0] * l1,
            g_l1: g * l1,
            g_a2_l2: g * a[1] * l2,
        }
    }

    /// `[M_11, M_12, M_22]` per unit `m_2` at `c_2`.
    #[inline(always)]
    fn link2_mass(&self, c2: Real) -> [Real; 3] {
        let m12 = self.k2 + self.k3 * c2;
        [self.l1_sq + self.k2 + 2.0 * self.k3 * c2, m12, self.k2]
    }

    /// `C q̇` per unit `m_2`.
    #[inline(always)]
    fn link2_coriolis(&self, t: &Trig, dq: [Real; 2]) -> [Real; 2] {
        let h = self.k3 * t.s2;
        [
            -(h * (2.0 * dq[0] * dq[1] + dq[1] * dq[1])),
            h * (dq[0] * dq[0]),
        ]
    }

    /// `G` per unit `m_2`.
    #[inline(always)]
    fn link2_gravity(&self, t: &Trig) -> [Real; 2] {
        let g12 = self.g_a2_l2 * t.c12;
        [self.g_l1 * t.c1 + g12, g12]
    }

    /// `M`, `Ṁ`, `C q̇` and `G` for `masses` (any values).
    #[inline]
    pub fn dynamics(&self, masses: [Real; 2], q: [Real; 2], dq: [Real; 2]) -> Terms {
        let t = Trig::new(q);
        let [m1, m2] = masses;
        let [a11, a12, a22] = self.link2_mass(t.c2);
        let m11 = m1 * self.k1 + m2 * a11;
        let m12 = m2 * a12;
        let m22 = m2 * a22;
        let d = m2 * (self.k3 * t.s2 * dq[1]);
        let c = self.link2_coriolis(&t, dq);
        let g = self.link2_gravity(&t);
        Terms {
            mass: [[m11, m12], [m12, m22]],
            mass_dot: [[-2.0 * d, -d], [-d, 0.0]],
            coriolis: [m2 * c[0], m2 * c[1]],
            gravity: [m1 * (self.g_a1_l1 * t.c1) + m2 * g[0], m2 * g[1]],
        }
    }

    /// `φ_m1`, `φ_m2`, `φ_vg` (eq. 21–23) at the configuration of `t`
    /// and `dq`; column j multiplies m_j.
    #[inline]
    pub fn regressors_at(&self, t: &Trig, dq: [Real; 2]) -> [[[Real; 2]; 2]; 3] {
        let [a11, a12, a22] = self.link2_mass(t.c2);
        let c = self.link2_coriolis(t, dq);
        let g = self.link2_gravity(t);
        let d = self.k3 * t.s2 * dq[1];
        let m1 = [
            [self.k1 * dq[0], a11 * dq[0] + a12 * dq[1]],
            [0.0, a12 * dq[0] + a22 * dq[1]],
        ];
        let m2 = [[0.0, d * (2.0 * dq[0] + dq[1])], [0.0, d * dq[0]]];
        let vg = [[self.g_a1_l1 * t.c1, c[0] + g[0]], [0.0, c[1] + g[1]]];
        [m1, m2, vg]
    }

    /// `φ(q, q̇, q̈)` with `φ Θ = M q̈ + C q̇ + G` (eq. 2).
    #[inline]
    pub fn regressor_full(&self, q: [Real; 2], dq: [Real; 2], ddq: [Real; 2]) -> [[Real; 2]; 2] {
        let t = Trig::new(q);
        let [a11, a12, a22] = self.link2_mass(t.c2);
        let c = self.link2_coriolis(&t, dq);
        let g = self.link2_gravity(&t);
        [
            [
                self.k1 * ddq[0] + self.g_a1_l1 * t.c1,
                a11 * ddq[0] + a12 * ddq[1] + c[0] + g[0],
            ],
            [0.0, a12 * ddq[0] + a22 * ddq[1] + c[1] + g[1]],
        ]
    }
}

/// The model's coefficients for one geometry and set of masses: what the
/// per-evaluation code needs besides the trigonometry.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Model {
    /// `M_11 = m11_0 + m11_c2 c_2`.
    m11_0: Real,
    m11_c2: Real,
    /// `M_12 = m12_0 + m12_c2 c_2`.
    m12_0: Real,
    m12_c2: Real,
    /// `M_22`, constant.
    m22: Real,
    /// `m_2 k_3`: `C q̇ = m_2 k_3 s_2 [−(2 q̇_1 q̇_2 + q̇_2²); q̇_1²]`.
    h: Real,
    /// `G_1 = g1 c_1 + g12 c_12`, `G_2 = g12 c_12`.
    g1: Real,
    g12: Real,
}

impl Model {
    /// Only called with `N == 2`.
    #[inline(always)]
    pub fn new<const N: usize>(geometry: &Geometry<N>, masses: &Vector<N>) -> Self {
        let s = geometry.shape();
        let [m1, m2] = pair(masses);
        Self {
            m11_0: m1 * s.k1 + m2 * (s.l1_sq + s.k2),
            m11_c2: m2 * (2.0 * s.k3),
            m12_0: m2 * s.k2,
            m12_c2: m2 * s.k3,
            m22: m2 * s.k2,
            h: m2 * s.k3,
            g1: m1 * s.g_a1_l1 + m2 * s.g_l1,
            g12: m2 * s.g_a2_l2,
        }
    }

    /// `M q̈ + C q̇ + G` (N·m) at the configuration of `t`.
    #[inline]
    pub fn inverse_at(&self, t: &Trig, dq: [Real; 2], ddq: [Real; 2]) -> [Real; 2] {
        let m11 = self.m11_0 + self.m11_c2 * t.c2;
        let m12 = self.m12_0 + self.m12_c2 * t.c2;
        let (c, g) = self.bias(t, dq);
        [
            m11 * ddq[0] + m12 * ddq[1] + c[0] + g[0],
            m12 * ddq[0] + self.m22 * ddq[1] + c[1] + g[1],
        ]
    }

    /// `q̈ = M⁻¹(τ − C q̇ − G − d ⊙ q̇)` by the explicit 2×2 inverse, or
    /// `None` when M is not positive definite (a degenerate geometry: both
    /// `det M` and `M_11` must be > 0).
    #[inline(always)]
    pub fn forward(
        &self,
        q: [Real; 2],
        dq: [Real; 2],
        tau: [Real; 2],
        damping: [Real; 2],
    ) -> Option<[Real; 2]> {
        self.forward_at(&Trig::new(q), dq, tau, damping)
    }

    /// [`Model::forward`] with the configuration's trigonometry given.
    #[inline(always)]
    fn forward_at(
        &self,
        t: &Trig,
        dq: [Real; 2],
        tau: [Real; 2],
        damping: [Real; 2],
    ) -> Option<[Real; 2]> {
        let m11 = self.m11_0 + self.m11_c2 * t.c2;
        let m12 = self.m12_0 + self.m12_c2 * t.c2;
        let m22 = self.m22;
        let (c, g) = self.bias(t, dq);
        let r1 = tau[0] - c[0] - g[0] - damping[0] * dq[0];
        let r2 = tau[1] - c[1] - g[1] - damping[1] * dq[1];
        let det = m11 * m22 - m12 * m12;
        if !(det > 0.0 && m11 > 0.0) {
            return None;
        }
        let inv = 1.0 / det;
        Some([(m22 * r1 - m12 * r2) * inv, (m11 * r2 - m12 * r1) * inv])
    }

    /// One classical RK4 step of `dt` (s) under the held torque `tau` (N·m)
    /// and viscous `damping`; `None` when M is not positive definite at
    /// some stage.
    ///
    /// The stages' sines and cosines come from the first stage's by the
    /// angle-sum identity, `sin(q + δ) = sin q + (sin q (cos δ − 1) + cos q sin δ)`
    /// with short Taylor series of `sin δ` and `cos δ − 1` for the stage
    /// offsets |δ| ≤ 1/16 (truncation < 3e-19), and [`sin_cos`] of `q + δ` for
    /// larger offsets. The stage angles are thus the exact `q + δ` rather
    /// than its rounding; the result agrees with the generic RK4 over
    /// [`Model::forward`] to rounding (the tests bound the difference).
    ///
    /// The two joints run in the two lanes of [`F2`]: the same IEEE
    /// operations, in the same order, as joint-by-joint code (the tests
    /// compare the two bit for bit).
    #[inline]
    pub fn rk4(
        &self,
        q: [Real; 2],
        dq: [Real; 2],
        tau: [Real; 2],
        damping: [Real; 2],
        dt: Real,
    ) -> Option<([Real; 2], [Real; 2])> {
        self.rk4_from(LaneAngles::new(q), q, dq, tau, damping, dt)
    }

    /// [`Model::rk4`] with `q`'s sines and cosines given (`trig` of `q`).
    #[inline]
    pub fn rk4_at<const N: usize>(
        &self,
        trig: &JointTrig<N>,
        q: [Real; 2],
        dq: [Real; 2],
        tau: [Real; 2],
        damping: [Real; 2],
        dt: Real,
    ) -> Option<([Real; 2], [Real; 2])> {
        self.rk4_from(LaneAngles::of(trig), q, dq, tau, damping, dt)
    }

    /// The RK4 step from `q`'s sines and cosines `a1`: one chain of
    /// dependent operations, the two joints in the two lanes.
    #[inline(always)]
    fn rk4_from(
        &self,
        a1: LaneAngles,
        q: [Real; 2],
        dq: [Real; 2],
        tau: [Real; 2],
        damping: [Real; 2],
        dt: Real,
    ) -> Option<([Real; 2], [Real; 2])> {
        let h = 0.5 * dt;
        let (q, dq) = (F2::from_array(q), F2::from_array(dq));
        let (tau, damping) = (F2::from_array(tau), F2::from_array(damping));
        let mut ok = true;
        let mut stage = |a: &LaneAngles, v: F2| {
            let (acc, fine) = self.forward_lanes_or_flag(a, v, tau, damping);
            ok &= fine;
            acc
        };
        let k1_q = dq;
        let k1_v = stage(&a1, dq);
        let k2_q = dq + k1_v * h;
        let a2 = a1.advanced(q, k1_q * h);
        let k2_v = stage(&a2, k2_q);
        let k3_q = dq + k2_v * h;
        let a3 = a1.advanced(q, k2_q * h);
        let k3_v = stage(&a3, k3_q);
        let k4_q = dq + k3_v * dt;
        let a4 = a1.advanced(q, k3_q * dt);
        let k4_v = stage(&a4, k4_q);
        let sixth = dt / 6.0;
        let combine =
            |x: F2, k1: F2, k2: F2, k3: F2, k4: F2| x + (k1 + (k2 + k3) * 2.0 + k4) * sixth;
        ok.then(|| {
            (
                combine(q, k1_q, k2_q, k3_q, k4_q).to_array(),
                combine(dq, k1_v, k2_v, k3_v, k4_v).to_array(),
            )
        })
    }

    /// [`Model::forward`] with the joints in lanes and the configuration's
    /// sines and cosines given; the flag is false (and the value not to be
    /// used) when M is not positive definite.
    #[inline(always)]
    fn forward_lanes_or_flag(&self, a: &LaneAngles, dq: F2, tau: F2, damping: F2) -> (F2, bool) {
        match self.forward_lanes(a, dq, tau, damping) {
            Some(v) => (v, true),
            None => (F2::splat(0.0), false),
        }
    }

    /// [`Model::forward`] with the joints in lanes and the configuration's
    /// sines and cosines given.
    #[inline(always)]
    fn forward_lanes(&self, a: &LaneAngles, dq: F2, tau: F2, damping: F2) -> Option<F2> {
        let t = a.trig();
        let m = F2::new(self.m11_0, self.m12_0) + F2::new(self.m11_c2, self.m12_c2) * t.c2;
        let (m11, m12, m22) = (m.lo(), m.hi(), self.m22);
        let h = self.h * t.s2;
        let (dq1, dq2) = (dq.lo(), dq.hi());
        // −(h x) and (−h) x round alike: rounding to nearest is symmetric.
        let c = F2::new(-h, h) * F2::new(2.0 * dq1 * dq2 + dq2 * dq2, dq1 * dq1);
        let g12 = self.g12 * t.c12;
        let g = F2::new(self.g1 * t.c1 + g12, g12);
        let r = tau - c - g - damping * dq;
        let det = m11 * m22 - m12 * m12;
        if !(det > 0.0 && m11 > 0.0) {
            return None;
        }
        let inv = 1.0 / det;
        Some((F2::new(m22, m11) * r - F2::splat(m12) * r.swap()) * inv)
    }

    /// `(C q̇, G)`.
    #[inline(always)]
    fn bias(&self, t: &Trig, dq: [Real; 2]) -> ([Real; 2], [Real; 2]) {
        let h = self.h * t.s2;
        let c = [
            -(h * (2.0 * dq[0] * dq[1] + dq[1] * dq[1])),
            h * (dq[0] * dq[0]),
        ];
        let g12 = self.g12 * t.c12;
        (c, [self.g1 * t.c1 + g12, g12])
    }
}

#[cfg(test)]
mod tests;
