//! The arm's geometry: everything about the arm except its link masses.

use crate::math::{MAX_DOF, Real, STANDARD_GRAVITY};
use crate::planar2;

/// Why a [`Geometry`] could not be built. Every variant names the field and,
/// where it applies, the link index (0-based).
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum GeometryError {
    /// The number of joints is outside `1 ..= MAX_DOF`.
    #[error("number of joints must be in 1..={max}, got {dof}", max = MAX_DOF)]
    Dof {
        /// The requested number of joints.
        dof: usize,
    },
    /// A link length is not finite or not strictly positive.
    #[error("length[{index}] must be finite and > 0, got {value}")]
    Length {
        /// Link index (0-based).
        index: usize,
        /// The offending value (m).
        value: Real,
    },
    /// A centre-of-mass fraction is not finite or outside `[0, 1]`.
    #[error("com[{index}] must be finite and in [0, 1], got {value}")]
    Com {
        /// Link index (0-based).
        index: usize,
        /// The offending value (fraction of the link length).
        value: Real,
    },
    /// An inertia factor is not finite or negative.
    #[error("inertia[{index}] must be finite and >= 0, got {value}")]
    Inertia {
        /// Link index (0-based).
        index: usize,
        /// The offending value (fraction of m·l²).
        value: Real,
    },
    /// Gravity is not finite or negative.
    #[error("gravity must be finite and >= 0, got {value}")]
    Gravity {
        /// The offending value (m/s²).
        value: Real,
    },
}

/// Geometry of a planar `N`-joint arm: what the controller knows.
///
/// Link j has length `l_j` (m), its centre of mass at `α_j·l_j` from its
/// proximal joint and a moment of inertia `β_j·m_j·l_j²` (kg·m²) about its
/// centre of mass. Gravity `g` (m/s²) acts along −y. With the geometry fixed,
/// M, C and G are linear in the link masses Θ = [m_1 … m_N] (Property 1).
#[derive(Clone, Copy)]
pub struct Geometry<const N: usize> {
    length: [Real; N],
    com: [Real; N],
    inertia: [Real; N],
    gravity: Real,
    /// The two-link closed form's mass-free constants, computed once here
    /// rather than per evaluation (zero unless `N == 2`); a function of the
    /// fields above, so left out of `PartialEq` and `Debug`.
    shape: planar2::Shape,
}

impl<const N: usize> PartialEq for Geometry<N> {
    fn eq(&self, other: &Self) -> bool {
        self.length == other.length
            && self.com == other.com
            && self.inertia == other.inertia
            && self.gravity == other.gravity
    }
}

impl<const N: usize> std::fmt::Debug for Geometry<N> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Geometry")
            .field("length", &self.length)
            .field("com", &self.com)
            .field("inertia", &self.inertia)
            .field("gravity", &self.gravity)
            .finish()
    }
}

impl<const N: usize> Geometry<N> {
    /// Validated constructor: lengths `l` (m) finite and > 0, centre-of-mass
    /// fractions `α` finite in [0, 1], inertia factors `β` finite and >= 0,
    /// gravity (m/s²) finite and >= 0, and `1 <= N <= MAX_DOF`.
    pub fn new(
        length: [Real; N],
        com: [Real; N],
        inertia: [Real; N],
        gravity: Real,
    ) -> Result<Self, GeometryError> {
        if N == 0 || N > MAX_DOF {
            return Err(GeometryError::Dof { dof: N });
        }
        for (index, &value) in length.iter().enumerate() {
            if !(value.is_finite() && value > 0.0) {
                return Err(GeometryError::Length { index, value });
            }
        }
        for (index, &value) in com.iter().enumerate() {
            if !(value.is_finite() && (0.0..=1.0).contains(&value)) {
                return Err(GeometryError::Com { index, value });
            }
        }
        for (index, &value) in inertia.iter().enumerate() {
            if !(value.is_finite() && value >= 0.0) {
                return Err(GeometryError::Inertia { index, value });
            }
        }
        if !(gravity.is_finite() && gravity >= 0.0) {
            return Err(GeometryError::Gravity { value: gravity });
        }
        let shape = if N == 2 {
            planar2::Shape::new(&length, &com, &inertia, gravity)
        } else {
            planar2::Shape::ZERO
        };
        Ok(Self {
            length,
            com,
            inertia,
            gravity,
            shape,
        })
    }

    /// Point masses at the distal end of each link (α = 1, β = 0), g = 9.81 m/s²
    /// — the paper's example arm.
    pub fn point_masses(length: [Real; N]) -> Result<Self, GeometryError> {
        Self::new(length, [1.0; N], [0.0; N], STANDARD_GRAVITY)
    }

    /// Uniform rods (α = ½, β = 1/12), g = 9.81 m/s².
    pub fn uniform_rods(length: [Real; N]) -> Result<Self, GeometryError> {
        Self::new(length, [0.5; N], [1.0 / 12.0; N], STANDARD_GRAVITY)
    }

    /// Link lengths `l_j` (m).
    pub fn length(&self) -> &[Real; N] {
        &self.length
    }

    /// Centre-of-mass fractions `α_j` (COM at `α_j·l_j` from joint j).
    pub fn com(&self) -> &[Real; N] {
        &self.com
    }

    /// Inertia factors `β_j` (inertia `β_j·m_j·l_j²` about the COM).
    pub fn inertia(&self) -> &[Real; N] {
        &self.inertia
    }

    /// Gravitational acceleration (m/s², along −y).
    pub fn gravity(&self) -> Real {
        self.gravity
    }

    /// The two-link closed form's constants; only meaningful for `N == 2`.
    #[inline(always)]
    pub(crate) fn shape(&self) -> &planar2::Shape {
        &self.shape
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn errors_name_field_and_index() {
        let e = Geometry::<2>::point_masses([1.0, Real::NAN]).unwrap_err();
        assert_eq!(e.to_string(), "length[1] must be finite and > 0, got NaN");
        let e = Geometry::<2>::new([1.0, 1.0], [0.5, 1.5], [0.0; 2], 9.81).unwrap_err();
        assert_eq!(
            e,
            GeometryError::Com {
                index: 1,
                value: 1.5
            }
        );
        let e = Geometry::<2>::new([1.0, 1.0], [0.5; 2], [-0.1, 0.0], 9.81).unwrap_err();
        assert_eq!(
            e.to_string(),
            "inertia[0] must be finite and >= 0, got -0.1"
        );
        let e = Geometry::<2>::new([1.0, 1.0], [0.5; 2], [0.0; 2], -1.0).unwrap_err();
        assert_eq!(e, GeometryError::Gravity { value: -1.0 });
        let e = Geometry::<1>::point_masses([0.0]).unwrap_err();
        assert_eq!(
            e,
            GeometryError::Length {
                index: 0,
                value: 0.0
            }
        );
    }

    #[test]
    fn dof_range_is_checked() {
        assert_eq!(
            Geometry::<0>::point_masses([]).unwrap_err(),
            GeometryError::Dof { dof: 0 }
        );
        assert_eq!(
            Geometry::<8>::point_masses([1.0; 8]).unwrap_err(),
            GeometryError::Dof { dof: 8 }
        );
        assert!(Geometry::<7>::uniform_rods([1.0; 7]).is_ok());
        assert!(Geometry::<1>::uniform_rods([1.0]).is_ok());
    }

    #[test]
    fn com_bounds_are_inclusive() {
        assert!(Geometry::<2>::new([1.0; 2], [0.0, 1.0], [0.0; 2], 0.0).is_ok());
    }
}
