//! Core ledger: when each executor of a run last gave its core back.
//!
//! Executors that share a core run in priority order (the placement gives
//! them dataflow priorities). A lower-priority executor whose wake-up was
//! late because higher-priority executors of the *same run* still held the
//! core was not preempted by the host: the run itself did not fit in the
//! core's frame. To tell the two apart, every executor writes into the
//! ledger, just before it goes to sleep, the tick it ran, the CPU time it
//! used in that frame and the CLOCK_MONOTONIC time it released the core. At
//! each wake-up an executor reads the entries of the higher-priority
//! executors on its core that ran the same tick: the CPU time they used,
//! bounded by the latest release, is the run's own part of its wake-up
//! latency ([`crate::TickTiming::core_busy_ns`]); the miss classifier
//! counts that part against the run (`CoreBusy`, an overrun), and the rest
//! (including host stalls that hit the executors ahead, which are not CPU
//! time) against the host.
//!
//! The ledger is a small shared file mapping of one `AtomicU64` per
//! executor (each on its own cache line), so the executors of a run can be
//! threads of one process or processes of their own. Writes and reads are
//! single atomic operations: nothing allocates or locks in the frame loop.

use std::fs::OpenOptions;
use std::io;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::clock::Nanos;

/// One slot per cache line.
const SLOT_BYTES: usize = 64;

/// A run's core ledger (see the module docs).
#[derive(Debug)]
pub struct CoreLedger {
    base: *mut u8,
    slots: usize,
}

// SAFETY: the mapping is only accessed through `AtomicU64`s, which are Sync;
// the pointer stays valid until `Drop` unmaps it.
unsafe impl Send for CoreLedger {}
// SAFETY: as above.
unsafe impl Sync for CoreLedger {}

impl CoreLedger {
    /// Creates (or truncates) the ledger file at `path` with `slots` zeroed
    /// slots and maps it.
    pub fn create(path: &Path, slots: usize) -> io::Result<Self> {
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(path)?;
        file.set_len((slots.max(1) * SLOT_BYTES) as u64)?;
        Self::map(&file, slots)
    }

    /// Maps an existing ledger file that has at least `slots` slots.
    pub fn open(path: &Path, slots: usize) -> io::Result<Self> {
        let file = OpenOptions::new().read(true).write(true).open(path)?;
        let len = file.metadata()?.len() as usize;
        if len < slots.max(1) * SLOT_BYTES {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!(
                    "core ledger {}: {len} bytes, {slots} slots need {}",
                    path.display(),
                    slots * SLOT_BYTES
                ),
            ));
        }
        Self::map(&file, slots)
    }

    fn map(file: &std::fs::File, slots: usize) -> io::Result<Self> {
        use std::os::fd::AsRawFd;
        let len = slots.max(1) * SLOT_BYTES;
        // SAFETY: a fresh shared mapping of `len` bytes of an open file that
        // is at least that long; the result is checked below.
        let base = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                len,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                file.as_raw_fd(),
                0,
            )
        };
        if base == libc::MAP_FAILED {
            return Err(io::Error::last_os_error());
        }
        Ok(Self {
            base: base.cast(),
            slots: slots.max(1),
        })
    }

    /// Slot `i`: [released at, tick + 1 (0: none yet), CPU ns of that frame].
    fn slot(&self, i: usize) -> Option<&[AtomicU64; 3]> {
        if i >= self.slots {
            return None;
        }
        // SAFETY: `i < slots`, so the 24 bytes lie inside the mapping; they
        // are 64-byte aligned (page-aligned base) and only used atomically.
        Some(unsafe { &*self.base.add(i * SLOT_BYTES).cast::<[AtomicU64; 3]>() })
    }

    /// Executor `i` ran `tick`, used `cpu_ns` of CPU time in it, and gives
    /// its core back at `at` (CLOCK_MONOTONIC ns).
    pub fn release(&self, i: usize, tick: u64, cpu_ns: Nanos, at: Nanos) {
        if let Some([released, t, cpu]) = self.slot(i) {
            cpu.store(cpu_ns, Ordering::Relaxed);
            t.store(tick + 1, Ordering::Relaxed);
            released.store(at, Ordering::Release);
        }
    }

    /// Of `executors`, those that already ran `tick`: their latest release
    /// (CLOCK_MONOTONIC ns, 0 if none) and the CPU time they used in it.
    pub fn ran(&self, executors: &[usize], tick: u64) -> (Nanos, Nanos) {
        let mut latest = 0;
        let mut cpu_sum: Nanos = 0;
        for [released, t, cpu] in executors.iter().filter_map(|&i| self.slot(i)) {
            let at = released.load(Ordering::Acquire);
            if t.load(Ordering::Relaxed) == tick + 1 {
                latest = latest.max(at);
                cpu_sum = cpu_sum.saturating_add(cpu.load(Ordering::Relaxed));
            }
        }
        (latest, cpu_sum)
    }
}

impl Drop for CoreLedger {
    fn drop(&mut self) {
        // SAFETY: `base` and the length are those of the mapping made in `map`.
        unsafe {
            libc::munmap(self.base.cast(), self.slots * SLOT_BYTES);
        }
    }
}

/// Where an executor stands in a [`CoreLedger`]: its own slot and the slots
/// of the higher-priority executors of its core.
#[derive(Debug, Clone, Default)]
pub struct LedgerSeat {
    /// This executor's slot.
    pub slot: usize,
    /// Slots of the executors that run before it on its core.
    pub ahead: Vec<usize>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn releases_are_shared_between_mappings() -> io::Result<()> {
        let dir = std::env::temp_dir().join(format!("armada-ledger-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        let path = dir.join("cores");
        let a = CoreLedger::create(&path, 3)?;
        let b = CoreLedger::open(&path, 3)?;
        assert_eq!(b.ran(&[0, 1, 2], 0), (0, 0));
        a.release(0, 4, 30, 500);
        a.release(2, 4, 50, 900);
        a.release(1, 3, 70, 950);
        assert_eq!(b.ran(&[0], 4), (500, 30));
        // Slot 1 ran tick 3, not 4: it does not count.
        assert_eq!(b.ran(&[0, 1, 2], 4), (900, 80));
        assert_eq!(b.ran(&[], 4), (0, 0));
        // Out-of-range slots are ignored, never read.
        a.release(7, 4, 1, 1);
        assert_eq!(b.ran(&[7], 4), (0, 0));
        assert!(CoreLedger::open(&path, 100).is_err());
        std::fs::remove_dir_all(&dir)
    }
}
