#![deny(unsafe_code)]
//! Planar serial manipulator models: geometry, per-link dynamics with the
//! masses factored out (the paper's Property 1), the regressors of eq. (2),
//! (3) and (21)–(23), and an RK4 simulator with zero-order-hold torque.
//!
//! The arm moves in a vertical plane; `q_1` is link 1's angle from the +x
//! axis, `q_j` (j > 1) is relative to link j−1, every joint axis is +z and
//! gravity acts along −y. See `docs/model.md`, section "The arm (plant)".
//!
//! Nothing on the per-tick path allocates: every quantity is a fixed-size
//! nalgebra type parametrised by the number of joints `N` (1 ..= [`math::MAX_DOF`]).

pub mod math;

mod dynamics;
mod geometry;
mod integrate;
mod kinematics;
mod lanes;
mod model;
mod planar2;
mod regressor;
mod sim_arm;
mod trig;

pub use dynamics::Dynamics;
pub use geometry::{Geometry, GeometryError};
pub use integrate::{ArmState, rk4_step};
pub use math::JointTrig;
pub use model::{ArmModel, ModelError};
pub use regressor::Regressors;
pub use sim_arm::SimulatedArm;
