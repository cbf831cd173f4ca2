//! Core ledger: when each executor of a run gave its core back, tick by tick.
//!
//! Executors that share a core run in priority order (the placement gives
//! them dataflow priorities). A lower-priority executor whose wake-up was
//! late because higher-priority executors of the *same run* still held the
//! core was not preempted by the host: the run itself did not fit in the
//! core's frame. To tell the two apart, every executor writes into the
//! ledger, just before it goes to sleep, the tick it ran, the CPU time it
//! used in that frame, the longest stall it observed in it and the
//! CLOCK_MONOTONIC time it released the core. At each wake-up an executor
//! reads the entries of the higher-priority executors on its core that ran
//! the same tick: the time to their latest release less the stall they
//! saw, bounded by the CPU time they used, is the run's own part of its
//! wake-up latency ([`crate::TickTiming::core_busy_ns`]); the miss
//! classifier counts that part against the run (`CoreBusy`, an overrun),
//! and the rest against the host.
//!
//! The stall an executor ahead observed in its frame (its polling loops
//! saw the clock jump) is not its use of the core: the guest charges a
//! stalled virtual CPU, and interrupt work, to whatever thread it
//! interrupted, so CPU time alone would count the host against the run.
//!
//! The ledger is a small shared file mapping, per executor, of one entry
//! of four `AtomicU64`s for each of its last [`TICKS_KEPT`] ticks (an
//! executor's entries on cache lines of their own), so the executors of a
//! run can be threads of one process or processes of their own, and one
//! that wakes ticks late still finds its tick. Writes and reads are single
//! atomic operations: nothing allocates or locks in the frame loop.

use std::fs::OpenOptions;
use std::io;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::clock::Nanos;

/// Entries an executor keeps, one per tick (tick mod `TICKS_KEPT`): an
/// executor that wakes up to this many ticks late still finds what the
/// executors ahead did in its tick, though they have run later ticks since.
pub const TICKS_KEPT: usize = 8;
/// Bytes of one entry: [released at, tick + 1, CPU ns, stalled ns].
const ENTRY_BYTES: usize = 32;
/// One executor's entries, on cache lines of their own.
const SLOT_BYTES: usize = TICKS_KEPT * ENTRY_BYTES;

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

    /// Executor `i`'s entry for `tick`: [released at, tick + 1 (0: none
    /// yet), CPU ns of that frame, stalled ns observed in it]. It holds
    /// `tick` only if its second word says so: later ticks reuse it.
    fn entry(&self, i: usize, tick: u64) -> Option<&[AtomicU64; 4]> {
        if i >= self.slots {
            return None;
        }
        let at = i * SLOT_BYTES + (tick % TICKS_KEPT as u64) as usize * ENTRY_BYTES;
        // SAFETY: `i < slots`, so the 32 bytes lie inside the mapping; they
        // are 32-byte aligned (page-aligned base) and only used atomically.
        Some(unsafe { &*self.base.add(at).cast::<[AtomicU64; 4]>() })
    }

    /// Executor `i` ran `tick`, used `cpu_ns` of CPU time in it, observed
    /// itself not running for `stalled_ns` of it (see
    /// [`crate::TickTiming::stalled_ns`]), and gives its core back at `at`
    /// (CLOCK_MONOTONIC ns).
    pub fn release(&self, i: usize, tick: u64, cpu_ns: Nanos, stalled_ns: Nanos, at: Nanos) {
        if let Some([released, t, cpu, stalled]) = self.entry(i, tick) {
            cpu.store(cpu_ns, Ordering::Relaxed);
            stalled.store(stalled_ns, Ordering::Relaxed);
            t.store(tick + 1, Ordering::Relaxed);
            released.store(at, Ordering::Release);
        }
    }

    /// Of `executors`, those that already ran `tick`: what they used of the
    /// core in it.
    pub fn ran(&self, executors: &[usize], tick: u64) -> CoreUse {
        let mut u = CoreUse::default();
        for [released, t, cpu, stalled] in executors.iter().filter_map(|&i| self.entry(i, tick)) {
            let at = released.load(Ordering::Acquire);
            if t.load(Ordering::Relaxed) == tick + 1 {
                u.released = u.released.max(at);
                u.cpu = u.cpu.saturating_add(cpu.load(Ordering::Relaxed));
                u.stalled = u.stalled.max(stalled.load(Ordering::Relaxed));
            }
        }
        u
    }
}

/// What some executors of a core used of it in one tick ([`CoreLedger::ran`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CoreUse {
    /// Their latest release, CLOCK_MONOTONIC ns (0: none ran the tick).
    pub released: Nanos,
    /// The CPU time they used in it, summed, ns.
    pub cpu: Nanos,
    /// The longest stall one of them observed in it, ns: the core was not
    /// theirs for at least that long, whatever their CPU time says (a
    /// virtual CPU the hypervisor held, or interrupt work the guest charges
    /// to the thread it interrupted). The longest, not the sum: several of
    /// them see the same stall of the core.
    pub stalled: Nanos,
}

impl CoreUse {
    /// Of the time from `start` until `until`, how long these executors held
    /// the core themselves, ns: at most the time to their last release (or
    /// `until`, if earlier) less the stall they saw, and at most their CPU
    /// time.
    pub fn held_between(&self, start: Nanos, until: Nanos) -> Nanos {
        let held = self.released.min(until).saturating_sub(start);
        held.saturating_sub(self.stalled).min(self.cpu)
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
        let none = CoreUse::default();
        assert_eq!(b.ran(&[0, 1, 2], 0), none);
        a.release(0, 4, 30, 5, 500);
        a.release(2, 4, 50, 8, 900);
        a.release(1, 3, 70, 100, 950);
        let used = |released, cpu, stalled| CoreUse {
            released,
            cpu,
            stalled,
        };
        assert_eq!(b.ran(&[0], 4), used(500, 30, 5));
        // Slot 1 ran tick 3, not 4: it does not count.
        assert_eq!(b.ran(&[0, 1, 2], 4), used(900, 80, 8));
        assert_eq!(b.ran(&[], 4), none);
        // Out-of-range slots are ignored, never read.
        a.release(7, 4, 1, 1, 1);
        assert_eq!(b.ran(&[7], 4), none);
        assert!(CoreLedger::open(&path, 100).is_err());
        std::fs::remove_dir_all(&dir)
    }

    #[test]
    fn an_executor_late_by_several_ticks_still_finds_its_tick() -> io::Result<()> {
        let dir = std::env::temp_dir().join(format!("armada-ledger-late-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        let ledger = CoreLedger::create(&dir.join("cores"), 2)?;
        // Executor 0 ran ticks 10 to 16 while executor 1 slept through them.
        for k in 10..17 {
            ledger.release(0, k, 100 + k, 0, 1_000 * k);
        }
        let at = |k| ledger.ran(&[0], k);
        assert_eq!(at(10).cpu, 110);
        assert_eq!(at(16).released, 16_000);
        // A tick not run yet, or one so old that a later tick took its entry.
        assert_eq!(at(17), CoreUse::default());
        ledger.release(0, 18, 118, 0, 18_000);
        assert_eq!(at(10), CoreUse::default());
        assert_eq!(at(18).cpu, 118);
        std::fs::remove_dir_all(&dir)
    }

    #[test]
    fn a_stall_the_executors_ahead_saw_is_not_their_use_of_the_core() {
        // Released 700 after the start with 700 of CPU time: all theirs,
        // unless they saw themselves stalled for 650 of it.
        let busy = CoreUse {
            released: 1_700,
            cpu: 700,
            stalled: 0,
        };
        assert_eq!(busy.held_between(1_000, 2_000), 700);
        let stalled = CoreUse {
            stalled: 650,
            ..busy
        };
        assert_eq!(stalled.held_between(1_000, 2_000), 50);
        // Bounded by the CPU time and by the moment asked about.
        let light = CoreUse { cpu: 30, ..busy };
        assert_eq!(light.held_between(1_000, 2_000), 30);
        assert_eq!(busy.held_between(1_000, 1_200), 200);
        assert_eq!(CoreUse::default().held_between(1_000, 2_000), 0);
    }
}
