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
//! reads the entries of the higher-priority executors on its core that gave
//! the core back since its frame started, whatever tick they ran (one far
//! behind waited through many of their frames): each entry's CPU time,
//! bounded by the time from the frame's start to its release, less the
//! stall it saw, summed, is the run's own part of the wake-up latency
//! ([`crate::TickTiming::core_busy_ns`]); the miss classifier counts that
//! part against the run (`CoreBusy`, an overrun), and the rest against the
//! host.
//!
//! The stall an executor ahead observed in its frame (its polling loops
//! saw the clock jump) is not its use of the core: the guest charges a
//! stalled virtual CPU, and interrupt work, to whatever thread it
//! interrupted, so CPU time alone would count the host against the run.
//!
//! The ledger is a small shared file mapping, per executor, of its latest
//! tick and one entry of four `AtomicU64`s for each of its last
//! [`TICKS_KEPT`] ticks, so the executors of a run can be threads of one
//! process or processes of their own. Writes and reads are single atomic
//! operations: nothing allocates or locks in the frame loop, and a reader
//! reads an executor's entries newest first, only back to the first one
//! released before the time it asks about.

use std::fs::OpenOptions;
use std::io;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::clock::Nanos;
use crate::mapping::SharedMapping;

/// Entries an executor keeps, one per tick (tick mod `TICKS_KEPT`): an
/// executor that wakes up to this many ticks late still finds everything
/// the executors ahead did meanwhile (a second at 1 kHz: longer than any
/// run survives without commands, `safety.max_safe_stop_ms`).
pub const TICKS_KEPT: usize = 1024;
/// Bytes of one entry: [released at, tick + 1, CPU ns, stalled ns].
const ENTRY_BYTES: usize = 32;
/// Bytes of an executor's header: [latest tick + 1], on a cache line.
const HEADER_BYTES: usize = 64;
/// One executor's header and entries, on cache lines of their own.
const SLOT_BYTES: usize = HEADER_BYTES + TICKS_KEPT * ENTRY_BYTES;

/// A run's core ledger (see the module docs).
#[derive(Debug)]
pub struct CoreLedger {
    map: SharedMapping,
    slots: usize,
}

impl CoreLedger {
    /// Creates (or truncates) the ledger file at `path` with `slots` zeroed
    /// slots and maps it.
    pub fn create(path: &Path, slots: usize) -> io::Result<Self> {
        Ok(Self {
            map: SharedMapping::create(path, slots.max(1) * SLOT_BYTES, false)?,
            slots: slots.max(1),
        })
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
        Ok(Self {
            map: SharedMapping::new(file, slots.max(1) * SLOT_BYTES, false)?,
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
        let at = i * SLOT_BYTES + HEADER_BYTES + (tick % TICKS_KEPT as u64) as usize * ENTRY_BYTES;
        // SAFETY: `i < slots`, so the 32 bytes lie inside the mapping; they
        // are 32-byte aligned (page-aligned base, header and slots
        // multiples of 32 bytes) and only used atomically.
        Some(unsafe { &*self.map.base().add(at).cast::<[AtomicU64; 4]>() })
    }

    /// Executor `i`'s latest tick + 1 (0: none yet).
    fn latest(&self, i: usize) -> Option<&AtomicU64> {
        if i >= self.slots {
            return None;
        }
        // SAFETY: `i < slots`: the header's first word lies inside the
        // mapping, 64-byte aligned, and is only used atomically.
        Some(unsafe { &*self.map.base().add(i * SLOT_BYTES).cast::<AtomicU64>() })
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
        if let Some(latest) = self.latest(i) {
            latest.store(tick + 1, Ordering::Release);
        }
    }

    /// How long, from `from` until `until` (CLOCK_MONOTONIC ns), `executors`
    /// held the core themselves, ns. Every frame of theirs that gave the
    /// core back after `from` counts, whatever its tick: its CPU time, at
    /// most the time from `from` to its release (or `until`), less the stall
    /// it saw; in all at most `until − from`.
    pub fn held_in(&self, executors: &[usize], from: Nanos, until: Nanos) -> Nanos {
        let mut held: Nanos = 0;
        for &i in executors {
            let Some(newest) = self.latest(i).map(|l| l.load(Ordering::Acquire)) else {
                continue;
            };
            // Newest first, back to the first frame released by `from`.
            for tick in (newest.saturating_sub(TICKS_KEPT as u64)..newest).rev() {
                let Some([released, t, cpu, stalled]) = self.entry(i, tick) else {
                    break;
                };
                let at = released.load(Ordering::Acquire);
                if t.load(Ordering::Relaxed) != tick + 1 || at <= from {
                    break;
                }
                let span = at.min(until).saturating_sub(from);
                let used = cpu
                    .load(Ordering::Relaxed)
                    .min(span)
                    .saturating_sub(stalled.load(Ordering::Relaxed));
                held = held.saturating_add(used);
            }
        }
        held.min(until.saturating_sub(from))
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

    /// A fresh ledger of `slots` executors in a directory of its own (the
    /// directory is returned for removal).
    fn temp_ledger(tag: &str, slots: usize) -> io::Result<(std::path::PathBuf, CoreLedger)> {
        let dir = std::env::temp_dir().join(format!("armada-ledger-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        let ledger = CoreLedger::create(&dir.join("cores"), slots)?;
        Ok((dir, ledger))
    }

    #[test]
    fn releases_are_shared_between_mappings() -> io::Result<()> {
        let (dir, a) = temp_ledger("shared", 3)?;
        let b = CoreLedger::open(&dir.join("cores"), 3)?;
        assert_eq!(b.held_in(&[0, 1, 2], 0, 1_000), 0);
        a.release(0, 4, 30, 5, 500);
        a.release(2, 4, 50, 8, 900);
        a.release(1, 3, 70, 100, 950);
        assert_eq!(b.held_in(&[0], 0, 1_000), 25);
        // Slot 1 saw a stall longer than its CPU time: none of it counts.
        assert_eq!(b.held_in(&[0, 1, 2], 0, 1_000), 25 + 42);
        assert_eq!(b.held_in(&[], 0, 1_000), 0);
        // Out-of-range slots are ignored, never read.
        a.release(7, 4, 1, 1, 1);
        assert_eq!(b.held_in(&[7], 0, 1_000), 0);
        assert!(CoreLedger::open(&dir.join("cores"), 100).is_err());
        std::fs::remove_dir_all(&dir)
    }

    #[test]
    fn a_stall_the_executors_ahead_saw_is_not_their_use_of_the_core() -> io::Result<()> {
        let (dir, ledger) = temp_ledger("held", 3)?;
        // Released 700 after the start with 700 of CPU time: all theirs,
        // unless they saw themselves stalled for 650 of it.
        ledger.release(0, 5, 700, 0, 1_700);
        assert_eq!(ledger.held_in(&[0], 1_000, 2_000), 700);
        ledger.release(1, 5, 700, 650, 1_700);
        assert_eq!(ledger.held_in(&[1], 1_000, 2_000), 50);
        // Bounded by the time to the release, by the moment asked about
        // and, in all, by the time asked about.
        assert_eq!(ledger.held_in(&[0], 1_500, 2_000), 200);
        assert_eq!(ledger.held_in(&[0], 1_000, 1_200), 200);
        assert_eq!(ledger.held_in(&[0, 1], 1_000, 1_100), 100);
        // A frame released before the time asked about is not counted.
        assert_eq!(ledger.held_in(&[0], 1_700, 2_000), 0);
        assert_eq!(ledger.held_in(&[2], 1_000, 2_000), 0);
        std::fs::remove_dir_all(&dir)
    }

    #[test]
    fn an_executor_far_behind_counts_every_frame_the_ones_ahead_ran_meanwhile() -> io::Result<()> {
        let (dir, ledger) = temp_ledger("behind", 2)?;
        // Executor 0 ran ticks 0 to 299, 600 µs of CPU each, one every
        // 1 ms; executor 1 asks from tick 10's start to tick 300's.
        for k in 0..300u64 {
            ledger.release(0, k, 600_000, 0, k * 1_000_000 + 600_000);
        }
        assert_eq!(ledger.held_in(&[0], 10_000_000, 300_000_000), 290 * 600_000);
        // Beyond the entries kept, only those kept count.
        for k in 300..2_000u64 {
            ledger.release(0, k, 600_000, 0, k * 1_000_000 + 600_000);
        }
        assert_eq!(
            ledger.held_in(&[0], 0, 2_000_000_000),
            TICKS_KEPT as u64 * 600_000
        );
        std::fs::remove_dir_all(&dir)
    }
}
