//! Armada: distributed adaptive leader-following control of robot-arm teams
//! (IEEE CDC 2013, read as `docs/model.md` describes)
//! as a deterministic 1 kHz runtime.
//!
//! This crate wires the algorithms ([`armada_agents`]) and the arm models
//! ([`armada_plant`]) to the runtime's ports ([`armada_runtime`]): scenarios,
//! wire messages, the leader, agent and plant tasks, lockstep simulation,
//! recording and summaries.

pub mod admission;
pub mod check;
pub mod dataflow;
pub mod decimal;
pub mod deploy;
pub mod engine;
pub mod hil;
pub mod messages;
pub mod output;
pub mod realtime;
pub mod record;
pub mod replay;
pub mod safety;
pub mod scenario;
pub mod sim;
pub mod summary;
pub mod system;
pub mod topology;
