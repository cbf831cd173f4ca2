//! Per-tick records from the real-time thread to a writer thread, over a
//! bounded channel that never blocks the sender.
//!
//! The writer ([`TelemetryReceiver::recv`]) never blocks on the channel:
//! it drains it, then sleeps for [`WRITER_NAP`]. A real-time sender
//! therefore never finds a parked receiver to wake, and a send is a few
//! atomic operations with no system call and no context switch on the
//! sender's core. [`TelemetryReceiver::recv_blocking`] trades that for
//! records that leave the queue at once.
//!
//! The channel is crossbeam's bounded (array) channel, which is lock-free
//! but not wait-free: the receiver first claims a slot, then copies the
//! record out and frees it. A sender that finds the queue full at exactly
//! that slot spins until the receiver frees it. Under SCHED_FIFO the
//! receiver, a normal thread, may be preempted between the two steps by
//! the very sender that then spins, and with every core held by real-time
//! threads it runs again only when the kernel's fair server lends it the
//! CPU: after about 950 ms (`runtime/examples/queue_inversion.rs` measures
//! it). [`TelemetrySender::try_send`] therefore keeps one slot per sender
//! free: a record that would fill the queue beyond that is dropped, so no
//! sender ever reaches the slot the receiver holds.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam::channel::{self, Receiver, Sender, TryRecvError, TrySendError};

/// How long the writer sleeps once it has drained the queue. A queue must
/// hold this long's records (with room for a writer that is itself late).
pub const WRITER_NAP: Duration = Duration::from_millis(2);

/// Creates a telemetry channel holding up to `capacity` records (allocated now).
///
/// The queue holds `capacity` records less one per sender (see the module
/// documentation); `capacity` must exceed the number of senders.
pub fn telemetry<R: Send>(capacity: usize) -> (TelemetrySender<R>, TelemetryReceiver<R>) {
    let (tx, rx) = channel::bounded(capacity);
    let lost = Arc::new(Lost {
        count: AtomicU64::new(0),
        first_key: AtomicU64::new(u64::MAX),
    });
    (
        TelemetrySender {
            tx,
            capacity,
            lost: Arc::clone(&lost),
        },
        TelemetryReceiver { rx, lost },
    )
}

/// What the senders dropped, shared by every sender and the receiver.
#[derive(Debug)]
struct Lost {
    count: AtomicU64,
    /// The least key of a dropped record ([`TelemetrySender::try_send_keyed`]),
    /// `u64::MAX` if none.
    first_key: AtomicU64,
}

impl Lost {
    fn first_key(&self) -> Option<u64> {
        Some(self.first_key.load(Ordering::Relaxed)).filter(|&k| k != u64::MAX)
    }
}

/// Real-time side. [`TelemetrySender::try_send`] never blocks, waits or allocates.
#[derive(Debug, Clone)]
pub struct TelemetrySender<R> {
    tx: Sender<R>,
    capacity: usize,
    /// Shared by every sender and the receiver: its strong count is theirs.
    lost: Arc<Lost>,
}

impl<R> TelemetrySender<R> {
    /// Queues `record`; if the queue is full (or the writer is gone) the
    /// record is dropped and counted. Returns whether it was queued.
    ///
    /// Full means `capacity − senders` records: a send is accepted only
    /// while `len ≤ capacity − 1 − senders`, so even if every other sender
    /// pushes between this check and the push, the queue's tail stays at
    /// least one slot short of the slot a receiver may be copying out of.
    pub fn try_send(&self, record: R) -> bool {
        self.try_send_keyed(record, u64::MAX)
    }

    /// [`TelemetrySender::try_send`], and if `record` is dropped, `key`
    /// (its tick, say) counts for [`TelemetrySender::first_dropped`]: the
    /// least key of every record dropped, whichever sender dropped it.
    pub fn try_send_keyed(&self, record: R, key: u64) -> bool {
        // The receiver holds one count of `lost` (while it lives).
        let holders = Arc::strong_count(&self.lost);
        let queued = self.tx.len() + holders <= self.capacity
            && match self.tx.try_send(record) {
                Ok(()) => true,
                Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => false,
            };
        if !queued {
            self.lost.count.fetch_add(1, Ordering::Relaxed);
            self.lost.first_key.fetch_min(key, Ordering::Relaxed);
        }
        queued
    }

    /// Records dropped so far.
    pub fn dropped(&self) -> u64 {
        self.lost.count.load(Ordering::Relaxed)
    }

    /// The least key of a record dropped so far by
    /// [`TelemetrySender::try_send_keyed`]; `None` if none was.
    pub fn first_dropped(&self) -> Option<u64> {
        self.lost.first_key()
    }
}

/// Writer side.
#[derive(Debug)]
pub struct TelemetryReceiver<R> {
    rx: Receiver<R>,
    lost: Arc<Lost>,
}

impl<R: Send + 'static> TelemetryReceiver<R> {
    /// Blocks for the next record; `None` once all senders are gone and the
    /// queue is empty. A sender then wakes this thread whenever it was
    /// parked (a system call on the sender's side): for a process whose
    /// records must reach a file within microseconds because it may be
    /// killed at any moment.
    pub fn recv_blocking(&self) -> Option<R> {
        self.rx.recv().ok()
    }

    /// Waits for the next record, draining the queue and sleeping
    /// [`WRITER_NAP`] whenever it is empty; `None` once all senders are
    /// gone and the queue is empty.
    pub fn recv(&self) -> Option<R> {
        self.recv_napping(WRITER_NAP)
    }

    /// [`Self::recv`], sleeping `nap` whenever the queue is empty (a
    /// writer that others wait for naps less).
    pub fn recv_napping(&self, nap: Duration) -> Option<R> {
        loop {
            match self.rx.try_recv() {
                Ok(r) => return Some(r),
                Err(TryRecvError::Empty) => std::thread::sleep(nap),
                Err(TryRecvError::Disconnected) => return None,
            }
        }
    }

    /// Records dropped by the senders so far.
    pub fn dropped(&self) -> u64 {
        self.lost.count.load(Ordering::Relaxed)
    }

    /// Whether no record is waiting.
    pub fn is_empty(&self) -> bool {
        self.rx.is_empty()
    }

    /// Spawns a writer thread that hands every record to `sink` until all
    /// senders are dropped. Its result is `(written, dropped)`.
    pub fn spawn_writer<F>(self, mut sink: F) -> std::io::Result<TelemetryWriter>
    where
        F: FnMut(R) + Send + 'static,
    {
        let handle = crate::rt::spawn_off_real_time("armada-telemetry", move || {
            let mut written = 0u64;
            while let Some(r) = self.recv() {
                sink(r);
                written += 1;
            }
            (written, self.dropped())
        })?;
        Ok(TelemetryWriter { handle })
    }
}

/// A running telemetry writer thread.
#[derive(Debug)]
pub struct TelemetryWriter {
    handle: JoinHandle<(u64, u64)>,
}

impl TelemetryWriter {
    /// Waits for the writer to finish (drop all senders first); returns
    /// `(written, dropped)`, or `None` if the sink panicked.
    pub fn join(self) -> Option<(u64, u64)> {
        self.handle.join().ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_queue_drops_and_counts() {
        // One sender: one of the three slots stays free.
        let (tx, rx) = telemetry::<u64>(3);
        assert!(tx.try_send(1));
        assert!(tx.try_send(2));
        assert!(!tx.try_send(3));
        assert_eq!(tx.dropped(), 1);
        let seen = Arc::new(AtomicU64::new(0));
        let s = Arc::clone(&seen);
        let writer = rx
            .spawn_writer(move |r| {
                s.fetch_add(r, Ordering::Relaxed);
            })
            .expect("spawn");
        drop(tx);
        assert_eq!(writer.join(), Some((2, 1)));
        assert_eq!(seen.load(Ordering::Relaxed), 3);
    }

    #[test]
    fn every_sender_keeps_a_slot_free_for_the_receiver() {
        let (a, rx) = telemetry::<u64>(8);
        let b = a.clone();
        let c = b.clone();
        let mut queued = 0;
        for i in 0..8 {
            queued += u64::from([&a, &b, &c][i % 3].try_send(i as u64));
        }
        assert_eq!(queued, 5, "8 slots less one for each of 3 senders");
        assert_eq!(a.dropped(), 3);
        // Taking a record out makes room for one more; dropping a sender
        // frees its slot.
        assert_eq!(rx.recv(), Some(0));
        assert!(c.try_send(8));
        assert!(!c.try_send(9));
        drop(c);
        assert!(a.try_send(10));
        assert!(!b.try_send(11));
        assert_eq!(b.dropped(), 5);
        // Unkeyed drops name no first key.
        assert_eq!(b.first_dropped(), None);
    }

    #[test]
    fn the_least_key_dropped_is_kept_whichever_sender_dropped_it() {
        let (a, rx) = telemetry::<u64>(3);
        let b = a.clone();
        assert!(a.try_send_keyed(0, 10));
        assert_eq!(a.first_dropped(), None);
        assert!(!b.try_send_keyed(1, 12));
        assert!(!a.try_send_keyed(2, 11));
        assert!(!b.try_send_keyed(3, 15));
        assert_eq!((a.first_dropped(), b.first_dropped()), (Some(11), Some(11)));
        assert_eq!(rx.dropped(), 3);
    }
}
