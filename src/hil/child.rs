//! What every HIL child process shares: the supervisor protocol
//! ([`Link`]) and the record files it streams through a crossbeam queue
//! written by a non-real-time thread.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use armada_runtime::telemetry::{TelemetrySender, telemetry};

use crate::dataflow::FlowWriter;
use crate::engine::Sink;
pub use crate::realtime::link::Link;
use crate::record::{AGE_NEVER, Record};

/// The run directory's HIL subfolder: per-process records and outcomes.
pub fn hil_dir(dir: &Path) -> PathBuf {
    dir.join("hil")
}

/// How old the neighbour (or leader) message an agent used at `tick` was,
/// in ticks past the one its exchange policy needs. Also carries
/// `age = MISSING_AGE` when nothing good was ever received.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EdgeAge {
    pub tick: u64,
    pub from: u32,
    pub to: u32,
    pub age: u32,
}

/// Extension of a child's data-flow file.
pub const FLOW_EXT: &str = "flow";

/// Age recorded when an edge never delivered a valid message.
pub const MISSING_AGE: u32 = u32::MAX;

/// Size of an encoded [`EdgeAge`].
pub const EDGE_BYTES: usize = 20;

impl EdgeAge {
    pub fn encode(&self) -> [u8; EDGE_BYTES] {
        let mut b = [0u8; EDGE_BYTES];
        b[..8].copy_from_slice(&self.tick.to_le_bytes());
        b[8..12].copy_from_slice(&self.from.to_le_bytes());
        b[12..16].copy_from_slice(&self.to.to_le_bytes());
        b[16..].copy_from_slice(&self.age.to_le_bytes());
        b
    }

    pub fn decode(b: &[u8; EDGE_BYTES]) -> Self {
        let u32_at = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        let mut t = [0u8; 8];
        t.copy_from_slice(&b[..8]);
        Self {
            tick: u64::from_le_bytes(t),
            from: u32_at(8),
            to: u32_at(12),
            age: u32_at(16),
        }
    }
}

/// One item for a child's writer thread.
#[derive(Debug, Clone, Copy)]
pub enum ChildRecord {
    /// A trajectory row's part (its data-flow part goes to the flow file).
    Row(Record),
    Edge(EdgeAge),
    /// A controller's data flow of one tick ([`Record::Flow`]).
    Flow(Record),
}

/// Where a child's frame engine hands its records: rows to the writer,
/// the ages of the inputs its agent used as [`EdgeAge`]s.
#[derive(Debug)]
pub struct ChildSink<'a> {
    tx: &'a TelemetrySender<ChildRecord>,
    /// The receiving agent (0: none).
    to: u32,
    /// The sender of each input, in the engine's input order.
    from: Vec<u32>,
}

impl<'a> ChildSink<'a> {
    pub fn new(tx: &'a TelemetrySender<ChildRecord>, to: u32, from: Vec<u32>) -> Self {
        Self { tx, to, from }
    }
}

impl Sink for ChildSink<'_> {
    fn record(&self, r: Record) {
        match r {
            Record::Flow {
                tick,
                computed,
                offset,
                n,
                ages,
                ..
            } => {
                self.tx.try_send(ChildRecord::Flow(r));
                if !computed {
                    return;
                }
                for (i, &age) in ages.iter().take(usize::from(n)).enumerate() {
                    let Some(&from) = self.from.get(usize::from(offset) + i) else {
                        continue;
                    };
                    self.tx.try_send(ChildRecord::Edge(EdgeAge {
                        tick,
                        from,
                        to: self.to,
                        age: if age == AGE_NEVER {
                            MISSING_AGE
                        } else {
                            u32::from(age)
                        },
                    }));
                }
            }
            Record::Miss { .. } => {}
            r => {
                self.tx.try_send(ChildRecord::Row(r));
            }
        }
    }
}

/// The writer thread of a child: rows to `<stem>.records`, edge ages to
/// `<stem>.edges` and the data flow (what [`crate::replay`] follows) to
/// `<stem>.flow`, all in the HIL folder.
#[derive(Debug)]
pub struct Writer {
    pub tx: TelemetrySender<ChildRecord>,
    handle: std::thread::JoinHandle<std::io::Result<()>>,
}

impl Writer {
    pub fn spawn(dir: &Path, stem: &str) -> std::io::Result<Self> {
        let hdir = hil_dir(dir);
        let mut rows = BufWriter::new(File::create(hdir.join(format!("{stem}.records")))?);
        let mut edges = BufWriter::new(File::create(hdir.join(format!("{stem}.edges")))?);
        let mut flow = FlowWriter::new(Box::new(File::create(
            hdir.join(format!("{stem}.{FLOW_EXT}")),
        )?))?;
        let (tx, rx) = telemetry::<ChildRecord>(1 << 16);
        let handle = std::thread::Builder::new()
            .name("armada-writer".into())
            .spawn(move || {
                // A HIL process is killed by design (`kill:`): its records
                // must reach the file within microseconds of the tick, so
                // this writer is woken per record rather than napping.
                while let Some(r) = rx.recv_blocking() {
                    match r {
                        ChildRecord::Row(r) => {
                            rows.write_all(&r.encode())?;
                            flow.push(&r)?;
                        }
                        ChildRecord::Edge(e) => edges.write_all(&e.encode())?,
                        ChildRecord::Flow(r) => flow.push(&r)?,
                    }
                    // Records of a process that may be killed reach the file
                    // promptly: flush whenever the queue runs dry.
                    if rx.is_empty() {
                        rows.flush()?;
                        edges.flush()?;
                        flow.flush()?;
                    }
                }
                rows.flush()?;
                edges.flush()?;
                flow.flush()
            })?;
        Ok(Self { tx, handle })
    }

    /// Drops the sender and waits for the files to be written.
    pub fn finish(self) -> std::io::Result<()> {
        drop(self.tx);
        self.handle
            .join()
            .map_err(|_| std::io::Error::other("writer thread panicked"))?
    }
}
