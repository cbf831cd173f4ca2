//! Transport of `Copy` plain-old-data messages between tasks.
//!
//! Two backends with one shape: [`ipc`] (iceoryx2 shared memory, across
//! threads and processes) and [`inproc`] (single-threaded, for lockstep
//! simulation and tests). Tasks are written once against [`Publish`] and
//! [`Subscribe`]. Ports are created at start, in the thread that uses them.

pub mod inproc;
pub mod ipc;
mod validate;

pub use validate::{Checked, Expect, Received, Validate, Violation, ViolationCounts};

use std::fmt::Debug;

use crate::clock::{Clock, Nanos};

/// A message: plain `Copy` data. IPC additionally needs iceoryx2's
/// `ZeroCopySend` (`#[repr(C)]`, `#[derive(ZeroCopySend)]`, `#[type_name("...")]`).
pub trait Message: Copy + Debug + 'static {}
impl<T: Copy + Debug + 'static> Message for T {}

/// Polling spins this long before [`Subscribe::wait_for`] starts napping, ns.
pub const WAIT_SPIN_NS: Nanos = 50_000;
/// Longest nap inside [`Subscribe::wait_for`] once the spin phase is over, ns.
pub const WAIT_NAP_NS: Nanos = 20_000;

/// A bus operation failed.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The iceoryx2 node could not be created.
    #[error("cannot create iceoryx2 node {name:?}: {reason}")]
    Node {
        /// Node name.
        name: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// A service name was rejected.
    #[error("invalid service name {name:?}: {reason}")]
    InvalidName {
        /// The full service name.
        name: String,
        /// Why.
        reason: String,
    },
    /// A service could not be opened or created (e.g. QoS or type mismatch).
    #[error("cannot open or create service {service:?}: {reason}")]
    Service {
        /// The full service name.
        service: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// A publisher or subscriber port could not be created.
    #[error("cannot create {port} on {service:?}: {reason}")]
    Port {
        /// "publisher" or "subscriber".
        port: &'static str,
        /// The full service name.
        service: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// An in-process service exists with a different message type.
    #[error("in-process service {service:?} carries another message type")]
    TypeMismatch {
        /// The full service name.
        service: String,
    },
    /// The connections of a port to its peers could not be established.
    #[error("cannot connect {port} on {service:?} to its peers: {reason}")]
    Connect {
        /// "publisher" or "subscriber".
        port: &'static str,
        /// The full service name.
        service: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// Loaning a sample failed (hot path).
    #[error("loan failed: {0:?}")]
    Loan(iceoryx2::port::LoanError),
    /// Sending a sample failed (hot path).
    #[error("send failed: {0:?}")]
    Send(iceoryx2::port::SendError),
    /// Receiving failed (hot path).
    #[error("receive failed: {0:?}")]
    Receive(iceoryx2::port::ReceiveError),
    /// Listing or cleaning up nodes failed.
    #[error("dead-node cleanup failed: {0}")]
    Cleanup(String),
}

/// The sending side of a stream.
pub trait Publish<T: Message> {
    /// Sends a copy of `value`.
    fn publish(&mut self, value: &T) -> Result<(), BusError>;

    /// Sends a message built in place: the slot starts as `T::default()` and
    /// `fill` writes the fields.
    fn publish_with<F: FnOnce(&mut T)>(&mut self, fill: F) -> Result<(), BusError>
    where
        T: Default;
}

/// The receiving side of a stream. Messages arrive oldest first.
pub trait Subscribe<T: Message> {
    /// Takes the oldest buffered message, if any.
    fn try_recv(&mut self) -> Result<Option<T>, BusError>;

    /// Drains the buffer and returns the newest message, if any.
    fn take_newest(&mut self) -> Result<Option<T>, BusError> {
        let mut newest = None;
        while let Some(m) = self.try_recv()? {
            newest = Some(m);
        }
        Ok(newest)
    }

    /// Polls until a message satisfying `pred` arrives (returned; messages
    /// before it are dropped, later ones stay buffered) or `clock.now()`
    /// reaches `until` (returns `None`; never waits past it). Spins for
    /// [`WAIT_SPIN_NS`], then naps at most [`WAIT_NAP_NS`] between polls so a
    /// producer on the same core can run. With a clock that does not advance
    /// while polling ([`crate::clock::SimClock`]) it polls once.
    fn wait_for<P, C>(&mut self, pred: P, until: Nanos, clock: &C) -> Result<Option<T>, BusError>
    where
        P: Fn(&T) -> bool,
        C: Clock,
    {
        let start = clock.now();
        loop {
            while let Some(m) = self.try_recv()? {
                if pred(&m) {
                    return Ok(Some(m));
                }
            }
            let now = clock.now();
            if now >= until || !clock.advances_while_polling() {
                return Ok(None);
            }
            if now - start < WAIT_SPIN_NS {
                std::hint::spin_loop();
            } else {
                clock.pause((until - now).min(WAIT_NAP_NS));
            }
        }
    }
}
