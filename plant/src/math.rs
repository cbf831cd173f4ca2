//! Scalar and fixed-size linear-algebra aliases shared by the crate, and
//! the crate's deterministic [`sin_cos`] (and [`sin_cos2`], two at once)
//! with the per-joint [`JointTrig`].

pub use crate::trig::{sin_cos, sin_cos2};

/// The scalar type of every physical quantity.
pub type Real = f64;

/// Largest supported number of joints.
pub const MAX_DOF: usize = 7;

/// Standard gravity in m/s², used by [`crate::Geometry::point_masses`] and
/// [`crate::Geometry::uniform_rods`].
pub const STANDARD_GRAVITY: Real = 9.81;

/// A joint-space vector (rad, rad/s, rad/s², N·m or kg depending on use).
pub type Vector<const N: usize> = nalgebra::SVector<Real, N>;

/// A joint-space square matrix (mass matrix in kg·m², regressors, …).
pub type Matrix<const N: usize> = nalgebra::SMatrix<Real, N, N>;

/// `sin q_j` and `cos q_j` of every joint angle of one configuration, by
/// [`sin_cos`]: computed once and handed to the functions that take it
/// (`…_at`), which then give the bits they give from `q` alone.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointTrig<const N: usize> {
    pub sin: [Real; N],
    pub cos: [Real; N],
}

impl<const N: usize> JointTrig<N> {
    /// The sines and cosines of `q` (rad).
    #[inline]
    pub fn of(q: &Vector<N>) -> Self {
        let mut out = Self {
            sin: [0.0; N],
            cos: [0.0; N],
        };
        // Joints in pairs ([`sin_cos2`]), the last one of an odd count alone.
        let mut j = 0;
        while j + 1 < N {
            let [a, b] = sin_cos2([q[j], q[j + 1]]);
            (out.sin[j], out.cos[j]) = a;
            (out.sin[j + 1], out.cos[j + 1]) = b;
            j += 2;
        }
        if j < N {
            (out.sin[j], out.cos[j]) = sin_cos(q[j]);
        }
        out
    }
}

/// A vector in the arm's plane (m, m/s or m/s²; base frame, x right, y up).
pub(crate) type Vec2 = nalgebra::Vector2<Real>;

/// Planar cross product `a × b` (the z component), e.g. moment arm × force.
#[inline]
pub(crate) fn cross(a: &Vec2, b: &Vec2) -> Real {
    a.x * b.y - a.y * b.x
}
