//! Per-tick records from the real-time thread to a writer thread, over a
//! bounded channel that never blocks the sender.
//!
//! The writer ([`TelemetryReceiver::recv`]) never blocks on the channel:
//! it drains it, then sleeps for [`WRITER_NAP`]. A real-time sender
//! therefore never finds a parked receiver to wake, and a send is a few
//! atomic operations with no system call and no context switch on the
//! sender's core. [`TelemetryReceiver::recv_blocking`] trades that for
//! records that leave the queue at once.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam::channel::{self, Receiver, Sender, TryRecvError, TrySendError};

/// How long the writer sleeps once it has drained the queue. A queue must
/// hold this long's records (with room for a writer that is itself late).
pub const WRITER_NAP: Duration = Duration::from_millis(2);

/// Creates a telemetry channel holding up to `capacity` records (allocated now).
pub fn telemetry<R: Send>(capacity: usize) -> (TelemetrySender<R>, TelemetryReceiver<R>) {
    let (tx, rx) = channel::bounded(capacity);
    let dropped = Arc::new(AtomicU64::new(0));
    (
        TelemetrySender {
            tx,
            dropped: Arc::clone(&dropped),
        },
        TelemetryReceiver { rx, dropped },
    )
}

/// Real-time side. [`TelemetrySender::try_send`] never blocks or allocates.
#[derive(Debug, Clone)]
pub struct TelemetrySender<R> {
    tx: Sender<R>,
    dropped: Arc<AtomicU64>,
}

impl<R> TelemetrySender<R> {
    /// Queues `record`; if the queue is full (or the writer is gone) the
    /// record is dropped and counted. Returns whether it was queued.
    pub fn try_send(&self, record: R) -> bool {
        match self.tx.try_send(record) {
            Ok(()) => true,
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }

    /// Records dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// Writer side.
#[derive(Debug)]
pub struct TelemetryReceiver<R> {
    rx: Receiver<R>,
    dropped: Arc<AtomicU64>,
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
        loop {
            match self.rx.try_recv() {
                Ok(r) => return Some(r),
                Err(TryRecvError::Empty) => std::thread::sleep(WRITER_NAP),
                Err(TryRecvError::Disconnected) => return None,
            }
        }
    }

    /// Records dropped by the senders so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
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
        let handle = std::thread::Builder::new()
            .name("armada-telemetry".to_owned())
            .spawn(move || {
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
        let (tx, rx) = telemetry::<u64>(2);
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
}
