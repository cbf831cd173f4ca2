//! `dataflow.bin`: the data flow a real-time run actually had, per tick and
//! task, written by the recorder's (non-real-time) thread and read by
//! [`crate::replay`].
//!
//! The file is `ARMFLOW1` followed by entries, little-endian:
//! - a plant: `0u8, tick u64, arm u32, flags u32` (the [`PlantFlags`] of
//!   its tick, whose `fresh` bit says whether a command came and whose
//!   command lag how many ticks older than the tick it was: 0 in `run`,
//!   normally 1 on the `hil` plant host);
//! - a controller: `1u8, tick u64, role u8, id u32, computed u8, offset u16,
//!   n u16, n × age u16` (ages of its inputs `offset..offset+n`, see
//!   [`Record::Flow`]).
//!
//! Entries are in arrival order, not tick order. A `hil` run writes one
//! such file per process (`hil/<process>.<generation>.flow`), and a HIL
//! controller has entries only for the ticks it computed.

use std::collections::HashMap;
use std::io::{self, BufWriter, Write};

use crate::record::{Record, Role, TaskName};
use crate::safety::PlantFlags;

/// The file's first bytes.
pub const MAGIC: &[u8; 8] = b"ARMFLOW1";

/// Appends entries to `dataflow.bin`.
pub struct FlowWriter {
    out: BufWriter<Box<dyn Write + Send>>,
    bytes: u64,
}

impl std::fmt::Debug for FlowWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FlowWriter")
            .field("bytes", &self.bytes)
            .finish_non_exhaustive()
    }
}

impl FlowWriter {
    pub fn new(w: Box<dyn Write + Send>) -> io::Result<Self> {
        let mut out = BufWriter::with_capacity(1 << 16, w);
        out.write_all(MAGIC)?;
        Ok(Self {
            out,
            bytes: MAGIC.len() as u64,
        })
    }

    /// Goes on with a file that already holds `bytes` bytes (its header
    /// included), `w` at its end.
    pub fn appending(w: Box<dyn Write + Send>, bytes: u64) -> Self {
        Self {
            out: BufWriter::with_capacity(1 << 16, w),
            bytes,
        }
    }

    /// Writes the data-flow part of `r`, if it has one.
    pub fn push(&mut self, r: &Record) -> io::Result<()> {
        match r {
            Record::Plant {
                tick, arm, flags, ..
            } => {
                let mut b = [0u8; 17];
                b[1..9].copy_from_slice(&tick.to_le_bytes());
                b[9..13].copy_from_slice(&arm.to_le_bytes());
                b[13..17].copy_from_slice(&flags.0.to_le_bytes());
                self.write(&b)
            }
            Record::Flow {
                tick,
                task,
                computed,
                offset,
                n,
                ages,
            } => {
                let mut b = [0u8; 19];
                b[0] = 1;
                b[1..9].copy_from_slice(&tick.to_le_bytes());
                b[9] = task.role as u8;
                b[10..14].copy_from_slice(&task.id.to_le_bytes());
                b[14] = u8::from(*computed);
                b[15..17].copy_from_slice(&offset.to_le_bytes());
                b[17..19].copy_from_slice(&n.to_le_bytes());
                self.write(&b)?;
                for a in ages.iter().take(usize::from(*n)) {
                    self.write(&a.to_le_bytes())?;
                }
                Ok(())
            }
            Record::Agent { .. }
            | Record::Miss { .. }
            | Record::Snapshot { .. }
            | Record::Sent { .. } => Ok(()),
        }
    }

    fn write(&mut self, b: &[u8]) -> io::Result<()> {
        self.bytes += b.len() as u64;
        self.out.write_all(b)
    }

    /// Bytes written so far.
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }
}

/// One controller's tick as recorded.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ControlTick {
    pub computed: bool,
    /// Ages of its inputs (leader first, then in-neighbours).
    pub ages: Vec<u16>,
}

/// A whole `dataflow.bin`, indexed.
#[derive(Debug, Clone, Default)]
pub struct DataFlow {
    /// (tick, arm) → flags.
    pub plants: HashMap<(u64, u32), PlantFlags>,
    /// (tick, controller) → its tick.
    pub controls: HashMap<(u64, TaskName), ControlTick>,
    /// One past the last tick any entry names.
    pub ticks: u64,
}

/// Why a `dataflow.bin` cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum FlowError {
    #[error("dataflow.bin: {0}")]
    Io(#[from] io::Error),
    #[error("dataflow.bin: not a data-flow file (no {MAGIC:?} header)")]
    Magic,
    #[error("dataflow.bin: entry at byte {at}: {why}")]
    Entry { at: usize, why: &'static str },
    #[error("data flow: {task} in tick {tick} recorded by two processes")]
    Twice { task: String, tick: u64 },
}

impl DataFlow {
    /// Adds the entries of `other` (another process's file of the same
    /// run); a task's tick recorded in both is an error.
    pub fn merge(&mut self, other: DataFlow) -> Result<(), FlowError> {
        for ((tick, arm), f) in other.plants {
            if self.plants.insert((tick, arm), f).is_some() {
                let task = format!("plant/{arm}");
                return Err(FlowError::Twice { task, tick });
            }
        }
        for ((tick, task), c) in other.controls {
            if self.controls.insert((tick, task), c).is_some() {
                let task = task.to_string();
                return Err(FlowError::Twice { task, tick });
            }
        }
        self.ticks = self.ticks.max(other.ticks);
        Ok(())
    }

    /// Keeps the entries of the ticks before `tick` only.
    pub fn keep_before(&mut self, tick: u64) {
        self.plants.retain(|&(k, _), _| k < tick);
        self.controls.retain(|&(k, _), _| k < tick);
        self.ticks = self.ticks.min(tick);
    }

    /// Parses a whole file's bytes.
    pub fn parse(b: &[u8]) -> Result<Self, FlowError> {
        if !b.starts_with(MAGIC) {
            return Err(FlowError::Magic);
        }
        let mut flow = DataFlow::default();
        let mut at = MAGIC.len();
        let bad = |at, why| FlowError::Entry { at, why };
        let take = |at: usize, n: usize| b.get(at..at + n).ok_or(bad(at, "truncated"));
        let u64_at = |at: usize| -> Result<u64, FlowError> {
            let mut a = [0u8; 8];
            a.copy_from_slice(take(at, 8)?);
            Ok(u64::from_le_bytes(a))
        };
        let u32_at = |at: usize| -> Result<u32, FlowError> {
            let mut a = [0u8; 4];
            a.copy_from_slice(take(at, 4)?);
            Ok(u32::from_le_bytes(a))
        };
        let u16_at = |at: usize| -> Result<u16, FlowError> {
            let a = take(at, 2)?;
            Ok(u16::from_le_bytes([a[0], a[1]]))
        };
        while at < b.len() {
            let tick = u64_at(at + 1)?;
            flow.ticks = flow.ticks.max(tick + 1);
            match b[at] {
                0 => {
                    let arm = u32_at(at + 9)?;
                    let flags = PlantFlags(u32_at(at + 13)?);
                    if flow.plants.insert((tick, arm), flags).is_some() {
                        return Err(bad(at, "a plant's tick recorded twice"));
                    }
                    at += 17;
                }
                1 => {
                    let role = match take(at + 9, 1)?[0] {
                        2 => Role::Leader,
                        3 => Role::Agent,
                        _ => return Err(bad(at, "not a controller")),
                    };
                    let task = TaskName {
                        role,
                        id: u32_at(at + 10)?,
                    };
                    let computed = take(at + 14, 1)?[0] != 0;
                    let offset = usize::from(u16_at(at + 15)?);
                    let n = usize::from(u16_at(at + 17)?);
                    let entry = flow.controls.entry((tick, task)).or_default();
                    entry.computed = computed;
                    if entry.ages.len() < offset + n {
                        entry.ages.resize(offset + n, 0);
                    }
                    for i in 0..n {
                        entry.ages[offset + i] = u16_at(at + 19 + 2 * i)?;
                    }
                    at += 19 + 2 * n;
                }
                _ => return Err(bad(at, "unknown kind")),
            }
        }
        Ok(flow)
    }
}
