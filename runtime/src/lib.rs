//! Real-time runtime of Armada: clock, frame executor, message bus
//! (iceoryx2 and in-process), deadline monitor and real-time setup.
//!
//! The runtime knows nothing about arms: it schedules work and moves
//! plain-old-data messages. All of the workspace's `unsafe` lives here, each
//! block with a `// SAFETY:` comment.
#![deny(unsafe_op_in_unsafe_fn)]
#![warn(
    missing_docs,
    clippy::undocumented_unsafe_blocks,
    clippy::missing_safety_doc
)]

pub mod alloc_count;
pub mod baseline;
pub mod bus;
pub mod clock;
pub mod codec;
pub mod deadline;
pub mod executor;
pub mod histogram;
pub mod journal;
pub mod ledger;
mod mapping;
pub mod rt;
pub mod signal;
pub mod telemetry;

pub use clock::{Clock, GapClock, MonotonicClock, Nanos, SimClock, Wake};
pub use deadline::{Miss, MissCause, MissClass, MissPolicy, TaskMonitor, TickTiming};
pub use executor::{
    Executor, FrameCtx, NoStamps, RunLimit, RunSummary, Stamps, Steering, TaskId, frame_start,
};
pub use histogram::{Percentiles, percentiles};
pub use rt::{RtError, RtGranted, RtMode, RtRequest};
