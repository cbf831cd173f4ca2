//! Crash journal: the records a process handed its writer thread, kept
//! where they outlive the process.
//!
//! A real-time task hands its records to a non-real-time writer thread
//! through a queue ([`crate::telemetry`]); the writer formats them into
//! files. A process killed between the two (`SIGKILL`, a crash) loses what
//! was queued but not yet written, although the task's outputs of those
//! ticks were already published and used by other processes.
//!
//! The journal closes that gap. It is a ring of fixed-size entries in a
//! shared file mapping (on tmpfs, it is memory): the task copies each
//! record into the ring ([`Journal::append`]) before it queues it and
//! before it publishes the outputs the record describes. The copy is a
//! `memcpy` into memory mapped and faulted in at set-up: no system call,
//! no allocation, no lock. The writer thread, after each flush of its
//! files, commits the sequence number up to which it wrote and the files'
//! lengths ([`Journal::commit`]). Whoever finds the process dead reads the
//! journal ([`JournalTail::read`]), cuts the files back to the committed
//! lengths and writes the entries after the committed sequence number
//! again, in order: the files end as if the writer had written everything
//! the task produced.
//!
//! Crash consistency comes from store order alone, as the process is dead
//! when the journal is read: an entry is first marked empty, then filled,
//! then stamped with its sequence number; a commit fills the inactive one
//! of two copies, then flips the version that names it.

use std::io;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering, compiler_fence};

use crate::mapping::SharedMapping;

/// The file's first bytes.
const MAGIC: &[u8; 8] = b"ARMJRNL1";
/// Values a commit carries besides its sequence number (file lengths).
pub const MARKS: usize = 4;
/// Header: magic, entries, slot bytes, commit version, two commit copies.
const HEADER_BYTES: usize = 128;
/// Where the commit version and its two copies lie.
const VERSION_AT: usize = 24;
const COPY_AT: usize = 32;
const COPY_BYTES: usize = 8 * (1 + MARKS);
/// A slot's own header: stamp (sequence number + 1; 0: empty), length.
const SLOT_HEADER: usize = 16;

const _: () = assert!(COPY_AT + 2 * COPY_BYTES <= HEADER_BYTES);

/// A process's crash journal (see the module docs).
#[derive(Debug)]
pub struct Journal {
    map: SharedMapping,
    entries: u64,
    slot_bytes: usize,
    next: AtomicU64,
}

impl Journal {
    /// Creates (or truncates) the journal at `path`: `entries` slots of up
    /// to `payload_bytes` bytes each, faulted in now.
    pub fn create(path: &Path, entries: usize, payload_bytes: usize) -> io::Result<Self> {
        let entries = entries.max(1);
        let slot_bytes = (SLOT_HEADER + payload_bytes).next_multiple_of(8);
        let len = HEADER_BYTES + entries * slot_bytes;
        let map = SharedMapping::create(path, len, true)?;
        let j = Self {
            map,
            entries: entries as u64,
            slot_bytes,
            next: AtomicU64::new(0),
        };
        // SAFETY: the header's first 24 bytes lie inside the fresh mapping,
        // which nothing else writes yet.
        unsafe {
            let b = j.map.base();
            std::ptr::copy_nonoverlapping(MAGIC.as_ptr(), b, 8);
            std::ptr::copy_nonoverlapping((entries as u64).to_ne_bytes().as_ptr(), b.add(8), 8);
            std::ptr::copy_nonoverlapping((slot_bytes as u64).to_ne_bytes().as_ptr(), b.add(16), 8);
        }
        Ok(j)
    }

    /// The largest payload an entry holds, bytes.
    pub fn payload_bytes(&self) -> usize {
        self.slot_bytes - SLOT_HEADER
    }

    /// The 8-byte word at `at`, which lies inside the mapping, 8-aligned.
    fn word(&self, at: usize) -> &AtomicU64 {
        debug_assert!(at.is_multiple_of(8) && at + 8 <= self.map.len());
        // SAFETY: callers pass offsets of header words or slot stamps,
        // inside the mapping and 8-aligned (page-aligned base, 8-byte
        // multiples everywhere); those words are only used atomically.
        unsafe { &*self.map.base().add(at).cast::<AtomicU64>() }
    }

    /// Copies `payload` into the next entry; its sequence number, or `None`
    /// if it is longer than [`Journal::payload_bytes`] (nothing written).
    /// Never blocks: the ring overwrites its oldest entry.
    pub fn append(&self, payload: &[u8]) -> Option<u64> {
        if payload.len() > self.payload_bytes() {
            return None;
        }
        let seq = self.next.fetch_add(1, Ordering::Relaxed);
        let at = HEADER_BYTES + (seq % self.entries) as usize * self.slot_bytes;
        let stamp = self.word(at);
        stamp.store(0, Ordering::Relaxed);
        compiler_fence(Ordering::SeqCst);
        // SAFETY: the slot's length word and payload lie inside the mapping
        // (`at + slot_bytes <= len`, payload checked above); the slot is
        // this call's alone (its sequence number is unique), and no thread
        // of this process reads slots.
        unsafe {
            let len = (payload.len() as u64).to_ne_bytes();
            std::ptr::copy_nonoverlapping(len.as_ptr(), self.map.base().add(at + 8), 8);
            std::ptr::copy_nonoverlapping(
                payload.as_ptr(),
                self.map.base().add(at + SLOT_HEADER),
                payload.len(),
            );
        }
        stamp.store(seq + 1, Ordering::Release);
        Some(seq)
    }

    /// The writer has written every entry before `upto` that reached it,
    /// and its files are `marks` long. One committer at a time.
    pub fn commit(&self, upto: u64, marks: [u64; MARKS]) {
        let version = self.word(VERSION_AT);
        let v = version.load(Ordering::Relaxed) + 1;
        let copy = COPY_AT + (v % 2) as usize * COPY_BYTES;
        self.word(copy).store(upto, Ordering::Relaxed);
        for (i, m) in marks.iter().enumerate() {
            self.word(copy + 8 * (1 + i)).store(*m, Ordering::Relaxed);
        }
        version.store(v, Ordering::Release);
    }
}

/// What a journal holds past its last commit (read once its process is
/// gone).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JournalTail {
    /// The committed sequence number: every entry before it that reached
    /// the writer is in its files.
    pub upto: u64,
    /// The files' committed lengths.
    pub marks: [u64; MARKS],
    /// The entries from `upto` on, in order, up to the first one missing
    /// or cut off by the process's end.
    pub entries: Vec<Vec<u8>>,
    /// The ring had overwritten the entry at `upto + entries.len()` with a
    /// newer one: entries from there on are lost.
    pub overwritten: bool,
}

impl JournalTail {
    /// Reads the journal at `path`.
    pub fn read(path: &Path) -> io::Result<Self> {
        let b = std::fs::read(path)?;
        let bad = |what: &str| {
            io::Error::new(
                io::ErrorKind::InvalidData,
                format!("journal {}: {what}", path.display()),
            )
        };
        let word = |at: usize| -> Option<u64> {
            let w = b.get(at..at + 8)?;
            Some(u64::from_ne_bytes(w.try_into().ok()?))
        };
        if b.len() < HEADER_BYTES || &b[..8] != MAGIC {
            return Err(bad("not a journal"));
        }
        let (entries, slot_bytes) = (word(8).unwrap_or(0), word(16).unwrap_or(0) as usize);
        let fits = entries
            .checked_mul(slot_bytes as u64)
            .and_then(|n| n.checked_add(HEADER_BYTES as u64))
            .is_some_and(|n| n <= b.len() as u64);
        if entries == 0 || slot_bytes < SLOT_HEADER || !fits {
            return Err(bad("header does not match its length"));
        }
        let v = word(VERSION_AT).unwrap_or(0);
        let copy = COPY_AT + (v % 2) as usize * COPY_BYTES;
        let upto = word(copy).unwrap_or(0);
        let marks = std::array::from_fn(|i| word(copy + 8 * (1 + i)).unwrap_or(0));
        let mut tail = Self {
            upto,
            marks,
            entries: Vec::new(),
            overwritten: false,
        };
        for seq in upto..upto.saturating_add(entries) {
            let at = HEADER_BYTES + (seq % entries) as usize * slot_bytes;
            let stamp = word(at).unwrap_or(0);
            if stamp != seq + 1 {
                tail.overwritten = stamp > seq + 1;
                break;
            }
            let len = word(at + 8).unwrap_or(u64::MAX) as usize;
            if len > slot_bytes - SLOT_HEADER {
                return Err(bad("an entry longer than its slot"));
            }
            tail.entries
                .push(b[at + SLOT_HEADER..at + SLOT_HEADER + len].to_vec());
        }
        Ok(tail)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn path(name: &str) -> std::path::PathBuf {
        std::env::temp_dir().join(format!("armada-journal-{name}-{}", std::process::id()))
    }

    #[test]
    fn the_tail_is_what_was_appended_after_the_commit() -> io::Result<()> {
        let p = path("tail");
        let j = Journal::create(&p, 8, 16)?;
        for i in 0u8..5 {
            assert_eq!(j.append(&[i; 3]), Some(u64::from(i)));
        }
        j.commit(2, [10, 20, 30, 40]);
        let t = JournalTail::read(&p)?;
        assert_eq!(t.upto, 2);
        assert_eq!(t.marks, [10, 20, 30, 40]);
        assert_eq!(t.entries, vec![vec![2u8; 3], vec![3; 3], vec![4; 3]]);
        assert!(!t.overwritten);
        // A second commit takes the other copy; the first stays readable
        // until the version flips.
        j.commit(5, [1, 2, 3, 4]);
        let t = JournalTail::read(&p)?;
        assert_eq!((t.upto, t.marks, t.entries.len()), (5, [1, 2, 3, 4], 0));
        std::fs::remove_file(&p)
    }

    #[test]
    fn a_ring_that_overran_its_commit_says_so() -> io::Result<()> {
        let p = path("overrun");
        let j = Journal::create(&p, 4, 8)?;
        for i in 0u8..6 {
            j.append(&[i])
                .ok_or_else(|| io::Error::other("append refused"))?;
        }
        // Committed up to 1: entry 1 was overwritten by entry 5.
        j.commit(1, [0; MARKS]);
        let t = JournalTail::read(&p)?;
        assert!(t.overwritten);
        assert!(t.entries.is_empty());
        assert_eq!(j.append(&[0; 9]), None, "a payload longer than a slot");
        std::fs::remove_file(&p)
    }

    #[test]
    fn a_file_that_is_not_a_journal_is_an_error_naming_it() -> io::Result<()> {
        let p = path("bad");
        std::fs::write(&p, [0u8; 200])?;
        let e = JournalTail::read(&p).expect_err("not a journal");
        assert!(e.to_string().contains(&*p.to_string_lossy()), "{e}");
        std::fs::remove_file(&p)
    }
}
