//! Scalar and fixed-size aliases, shared with the plant crate.
//!
//! Joint-space vectors are in rad (positions), rad/s (velocities) or N·m
//! (torques); parameter vectors Θ are link masses in kg.

pub use armada_plant::math::{MAX_DOF, Matrix, Real, Vector};
