//! Hardware-in-the-loop rehearsal (`armada hil`): the plants run in their own
//! process on their own clock and never wait for the controllers; faults are
//! injected from a seeded, recorded plan.

pub mod child;
pub mod controller;
pub mod fault;
pub mod hardware;
pub mod plant_host;
pub mod supervisor;
