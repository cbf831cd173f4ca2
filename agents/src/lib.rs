#![forbid(unsafe_code)]
//! The distributed adaptive leader-following controller of the paper
//! (IEEE CDC 2013), read as `docs/model.md` describes.
//!
//! Every piece is a plain state machine with fixed-size state, created at
//! start; nothing allocates per tick.
//!
//! - [`graph`]: adjacency and pinning, validated (a DAG rooted at the leader,
//!   numbered so L+B is upper triangular).
//! - [`lemma`]: Lemma 1 quantities (x, y, P, the eigenvalues of P(L+B)+(L+B)ᵀP).
//! - [`sliding`]: sync errors (eq. 11–12), sliding variable and Ě (eq. 31–37), SIGN.
//! - [`estimator`]: the finite-time parameter estimator (eq. 24–30).
//! - [`control`]: the control law (eq. 41–42).
//! - [`exchange`]: what a neighbour's message means under each exchange policy.
//! - [`leader`]: the leader's feedback-linearising command generator.

pub mod control;
pub mod estimator;
pub mod exchange;
pub mod graph;
pub mod leader;
pub mod lemma;
pub mod math;
pub mod sliding;

pub use control::{AgentController, AgentGains, AgentInputs, AgentOutput, ControlError};
pub use estimator::{Discretisation, Estimator, EstimatorError, EstimatorParams};
pub use exchange::{ExchangePolicy, NeighbourSample};
pub use graph::{Graph, GraphError};
pub use leader::{JointReference, Leader, LeaderError, LeaderGains, Reference, SineTerm};
pub use lemma::{Lemma1, lemma1};
pub use sliding::{SignMode, SlidingGains};
