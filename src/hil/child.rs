//! What every HIL child process shares: the supervisor protocol
//! ([`Link`]) and the record files it streams through a crossbeam queue
//! written by a non-real-time thread, with a crash journal
//! ([`armada_runtime::journal`]) that keeps what a killed process had not
//! written yet.

use std::fs::{File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use armada_runtime::journal::{Journal, JournalTail, MARKS};
use armada_runtime::telemetry::{TelemetryReceiver, TelemetrySender, telemetry};

use crate::dataflow::FlowWriter;
use crate::engine::Sink;
use crate::output::WriterStall;
pub use crate::realtime::link::Link;
use crate::record::{AGE_NEVER, RECORD_BYTES, Record};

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
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ChildRecord {
    /// A trajectory row's part (its data-flow part goes to the flow file).
    Row(Record),
    Edge(EdgeAge),
    /// A controller's data flow of one tick ([`Record::Flow`]).
    Flow(Record),
}

/// Bytes of an encoded [`ChildRecord`]: its kind, then its record.
const CHILD_RECORD_BYTES: usize = 1 + RECORD_BYTES;

impl ChildRecord {
    /// The tick the record belongs to.
    pub fn tick(&self) -> u64 {
        match self {
            Self::Row(r) | Self::Flow(r) => r.tick(),
            Self::Edge(e) => e.tick,
        }
    }

    fn encode(&self) -> [u8; CHILD_RECORD_BYTES] {
        let mut b = [0u8; CHILD_RECORD_BYTES];
        match self {
            Self::Row(r) => b[1..].copy_from_slice(&r.encode()),
            Self::Edge(e) => {
                b[0] = 1;
                b[1..1 + EDGE_BYTES].copy_from_slice(&e.encode());
            }
            Self::Flow(r) => {
                b[0] = 2;
                b[1..].copy_from_slice(&r.encode());
            }
        }
        b
    }

    fn decode(b: &[u8]) -> Option<Self> {
        let b: &[u8; CHILD_RECORD_BYTES] = b.try_into().ok()?;
        let record = || Record::decode(b[1..].try_into().ok()?);
        match b[0] {
            0 => record().map(Self::Row),
            1 => Some(Self::Edge(EdgeAge::decode(
                b[1..1 + EDGE_BYTES].try_into().ok()?,
            ))),
            2 => record().map(Self::Flow),
            _ => None,
        }
    }
}

/// Where a child's frame engine hands its records: rows to the writer,
/// the ages of the inputs its agent used as [`EdgeAge`]s.
#[derive(Debug)]
pub struct ChildSink<'a> {
    writer: &'a Writer,
    /// The receiving agent (0: none).
    to: u32,
    /// The sender of each input, in the engine's input order.
    from: Vec<u32>,
}

impl<'a> ChildSink<'a> {
    pub fn new(writer: &'a Writer, to: u32, from: Vec<u32>) -> Self {
        Self { writer, to, from }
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
                self.writer.send(ChildRecord::Flow(r));
                if !computed {
                    return;
                }
                for (i, &age) in ages.iter().take(usize::from(n)).enumerate() {
                    let Some(&from) = self.from.get(usize::from(offset) + i) else {
                        continue;
                    };
                    self.writer.send(ChildRecord::Edge(EdgeAge {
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
            r => self.writer.send(ChildRecord::Row(r)),
        }
    }
}

/// What agent 1's controller hands its writer in a tick `k` of a chain
/// (its data flow with three input ages, three edge ages, its row): the
/// records of the journal's test and of `benches/record_send.rs`.
#[doc(hidden)]
pub fn agent_tick_records(k: u64) -> [ChildRecord; 5] {
    let mut ages = [0u16; crate::record::FLOW_AGES];
    ages[..3].copy_from_slice(&[0, 1, (k % 3) as u16]);
    let edge = |from, age| {
        ChildRecord::Edge(EdgeAge {
            tick: k,
            from,
            to: 1,
            age,
        })
    };
    [
        ChildRecord::Flow(Record::Flow {
            tick: k,
            task: crate::record::TaskName {
                role: crate::record::Role::Agent,
                id: 1,
            },
            computed: true,
            offset: 0,
            n: 3,
            ages,
        }),
        edge(0, 0),
        edge(2, 1),
        edge(3, (k % 3) as u32),
        ChildRecord::Row(Record::agent_not_computed(1).at_tick(k)),
    ]
}

/// Records a child's queue holds.
const QUEUE_RECORDS: usize = 1 << 14;
/// The writer commits to the journal at least every this many records
/// (and whenever its queue runs dry).
const COMMIT_EVERY: usize = 1 << 12;
/// Entries of a child's journal: more than its queue holds plus what its
/// writer takes between two commits, so every record not yet written is
/// still there.
const JOURNAL_ENTRIES: usize = 1 << 15;

const _: () = assert!(JOURNAL_ENTRIES > QUEUE_RECORDS + COMMIT_EVERY);

/// Where crash journals are: memory (tmpfs).
const JOURNAL_DIR: &str = "/dev/shm";

/// The crash journal of child `stem` of run `run_id`: in memory (tmpfs),
/// as it only has to outlive its process, not the machine.
pub fn journal_path(run_id: &str, stem: &str) -> PathBuf {
    PathBuf::from(JOURNAL_DIR).join(format!("armada-{run_id}-{stem}.journal"))
}

/// The crash journals in `/dev/shm`: each one's name without `armada-`
/// and `.journal` (`<run id>-<stem>`).
fn journals() -> io::Result<impl Iterator<Item = String>> {
    Ok(std::fs::read_dir(JOURNAL_DIR)?.flatten().filter_map(|e| {
        let name = e.file_name().into_string().ok()?;
        Some(
            name.strip_prefix("armada-")?
                .strip_suffix(".journal")?
                .to_owned(),
        )
    }))
}

/// Removes the journals of runs whose supervisor is gone (killed before
/// it could recover them; a run id starts with its supervisor's pid).
/// Their records cannot be put back: where their run directory was is not
/// in them.
pub fn remove_stale_journals() {
    let Ok(all) = journals() else { return };
    for name in all {
        let dead = name
            .split('-')
            .next()
            .and_then(|pid| pid.parse::<u32>().ok())
            .is_some_and(|pid| !Path::new(&format!("/proc/{pid}")).exists());
        if dead {
            let _ =
                std::fs::remove_file(Path::new(JOURNAL_DIR).join(format!("armada-{name}.journal")));
        }
    }
}

/// The children of run `run_id` whose journals are still there.
pub fn journaled(run_id: &str) -> io::Result<Vec<String>> {
    let prefix = format!("{run_id}-");
    let mut stems: Vec<String> = journals()?
        .filter_map(|n| n.strip_prefix(&prefix).map(str::to_owned))
        .collect();
    stems.sort();
    Ok(stems)
}

/// A child's record files: rows to `<stem>.records`, edge ages to
/// `<stem>.edges` and the data flow (what [`crate::replay`] follows) to
/// `<stem>.flow`, all in the HIL folder.
struct Files {
    rows: BufWriter<File>,
    edges: BufWriter<File>,
    flow: FlowWriter,
    /// Bytes of the rows and edges files.
    lens: [u64; 2],
}

impl Files {
    fn paths(hdir: &Path, stem: &str) -> [PathBuf; 3] {
        ["records", "edges", FLOW_EXT].map(|ext| hdir.join(format!("{stem}.{ext}")))
    }

    fn create(hdir: &Path, stem: &str) -> io::Result<Self> {
        let [rows, edges, flow] = Self::paths(hdir, stem);
        Ok(Self {
            rows: BufWriter::new(File::create(rows)?),
            edges: BufWriter::new(File::create(edges)?),
            flow: FlowWriter::new(Box::new(File::create(flow)?))?,
            lens: [0; 2],
        })
    }

    /// The files as a journal commit left them (`marks`: their lengths),
    /// cut back to those lengths, to go on writing.
    fn reopen(hdir: &Path, stem: &str, marks: [u64; MARKS]) -> io::Result<Self> {
        let [rows, edges, flow] = Self::paths(hdir, stem);
        Ok(Self {
            rows: BufWriter::new(cut(&rows, marks[0])?),
            edges: BufWriter::new(cut(&edges, marks[1])?),
            flow: FlowWriter::appending(Box::new(cut(&flow, marks[2])?), marks[2]),
            lens: [marks[0], marks[1]],
        })
    }

    fn write(&mut self, r: &ChildRecord) -> io::Result<()> {
        match r {
            ChildRecord::Row(r) => {
                self.rows.write_all(&r.encode())?;
                self.lens[0] += RECORD_BYTES as u64;
                self.flow.push(r)
            }
            ChildRecord::Edge(e) => {
                self.lens[1] += EDGE_BYTES as u64;
                self.edges.write_all(&e.encode())
            }
            ChildRecord::Flow(r) => self.flow.push(r),
        }
    }

    fn flush(&mut self) -> io::Result<()> {
        self.rows.flush()?;
        self.edges.flush()?;
        self.flow.flush()
    }

    /// The files' lengths, for a journal commit.
    fn marks(&self) -> [u64; MARKS] {
        [self.lens[0], self.lens[1], self.flow.bytes(), 0]
    }
}

/// `path` cut back to `len` bytes, open to append.
fn cut(path: &Path, len: u64) -> io::Result<File> {
    let f = OpenOptions::new().append(true).open(path)?;
    let have = f.metadata()?.len();
    if have < len {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!(
                "{}: {have} bytes, shorter than the {len} its journal committed",
                path.display()
            ),
        ));
    }
    f.set_len(len)?;
    Ok(f)
}

/// The writer of a child: a non-real-time thread that writes what the
/// child's tasks send into its [`Files`], and the crash journal that keeps
/// every record from its send until it is in a file.
#[derive(Debug)]
pub struct Writer {
    tx: TelemetrySender<(u64, ChildRecord)>,
    journal: Arc<Journal>,
    handle: std::thread::JoinHandle<io::Result<()>>,
}

impl Writer {
    /// Creates child `stem`'s files and journal and starts its writer
    /// thread (`stall`: a test hook that stops the thread once).
    pub fn spawn(
        dir: &Path,
        run_id: &str,
        stem: &str,
        stall: Option<(u64, Duration)>,
    ) -> io::Result<Self> {
        let mut files = Files::create(&hil_dir(dir), stem)?;
        files.flush()?;
        let path = journal_path(run_id, stem);
        let journal = Arc::new(
            Journal::create(&path, JOURNAL_ENTRIES, CHILD_RECORD_BYTES)
                .map_err(|e| io::Error::new(e.kind(), format!("{}: {e}", path.display())))?,
        );
        journal.commit(0, files.marks());
        let (tx, rx) = telemetry::<(u64, ChildRecord)>(QUEUE_RECORDS);
        let j = Arc::clone(&journal);
        let handle = armada_runtime::rt::spawn_off_real_time("armada-writer", move || {
            write_all(&rx, &mut files, &j, WriterStall::new(stall))
        })?;
        Ok(Self {
            tx,
            journal,
            handle,
        })
    }

    /// Hands `r` over: into the journal, then to the writer's queue. Never
    /// blocks or allocates; a full queue drops it from the files, not from
    /// the journal.
    pub fn send(&self, r: ChildRecord) {
        if let Some(seq) = self.journal.append(&r.encode()) {
            self.tx.try_send((seq, r));
        }
    }

    /// Drops the sender and waits for the files to be written.
    pub fn finish(self) -> io::Result<()> {
        drop(self.tx);
        self.handle
            .join()
            .map_err(|_| io::Error::other("writer thread panicked"))?
    }
}

/// The writer thread. It naps when its queue is empty, so a task never
/// has to wake it (no system call in a tick): a record not yet written
/// when the process is killed (`kill:`) is in the journal. Every flush is
/// committed to the journal.
fn write_all(
    rx: &TelemetryReceiver<(u64, ChildRecord)>,
    files: &mut Files,
    journal: &Journal,
    mut stall: WriterStall,
) -> io::Result<()> {
    let (mut upto, mut since) = (0, 0);
    while let Some((seq, r)) = rx.recv() {
        stall.before(r.tick());
        files.write(&r)?;
        upto = seq + 1;
        since += 1;
        if rx.is_empty() || since >= COMMIT_EVERY {
            files.flush()?;
            journal.commit(upto, files.marks());
            since = 0;
        }
    }
    files.flush()?;
    journal.commit(upto, files.marks());
    Ok(())
}

/// What [`recover`] put back into a dead child's files.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Recovered {
    /// Records written from the journal.
    pub records: u64,
    /// The journal had overwritten records its writer never wrote: the
    /// files lack records from the earliest tick the journal still held.
    pub overwritten: bool,
}

/// Once child `stem` of run `run_id` is gone: writes the records its
/// journal holds past the writer's last commit into its files (cut back to
/// that commit first), and removes the journal. `None`: it had none.
pub fn recover(dir: &Path, run_id: &str, stem: &str) -> io::Result<Option<Recovered>> {
    let path = journal_path(run_id, stem);
    if !path.exists() {
        return Ok(None);
    }
    let tail = JournalTail::read(&path)?;
    let mut files = Files::reopen(&hil_dir(dir), stem, tail.marks)?;
    let mut out = Recovered {
        records: 0,
        overwritten: tail.overwritten,
    };
    for e in &tail.entries {
        let r = ChildRecord::decode(e).ok_or_else(|| {
            io::Error::new(
                io::ErrorKind::InvalidData,
                format!(
                    "{}: entry {} is not a record",
                    path.display(),
                    tail.upto + out.records
                ),
            )
        })?;
        files.write(&r)?;
        out.records += 1;
    }
    files.flush()?;
    std::fs::remove_file(&path)?;
    Ok(Some(out))
}

#[cfg(test)]
mod tests {
    use std::io::{BufRead, BufReader};
    use std::process::{Command, Stdio};

    use super::*;

    /// Set in the process the test starts: the run directory to write to.
    const CHILD_DIR: &str = "ARMADA_JOURNAL_TEST_DIR";
    /// and the run id of its journal.
    const CHILD_RUN: &str = "ARMADA_JOURNAL_TEST_RUN";
    /// What it prints once it has handed every record over (libtest
    /// prints the test's name before it on the same line).
    const SENT: &str = "armada journal test: every record sent";
    const STEM: &str = "agent-1.0";
    const TICKS: u64 = 300;
    /// The writer stops at this tick, for longer than the test lasts.
    const STALL_AT: u64 = 200;

    fn run_dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("armada-journal-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(hil_dir(&d)).expect("run dir");
        d
    }

    fn files(dir: &Path) -> Vec<Vec<u8>> {
        Files::paths(&hil_dir(dir), STEM)
            .iter()
            .map(|p| std::fs::read(p).expect("record file"))
            .collect()
    }

    /// The process the test kills: hands every record over, says so, and
    /// waits, its writer stopped since [`STALL_AT`].
    fn killed_child(dir: &Path, run_id: &str) -> ! {
        let stall = Some((STALL_AT, Duration::from_secs(600)));
        let w = Writer::spawn(dir, run_id, STEM, stall).expect("writer");
        // The ticks before the stall reach the files (and a commit), as a
        // rule; those after it only the journal.
        (0..STALL_AT)
            .flat_map(agent_tick_records)
            .for_each(|r| w.send(r));
        std::thread::sleep(Duration::from_millis(50));
        (STALL_AT..TICKS)
            .flat_map(agent_tick_records)
            .for_each(|r| w.send(r));
        println!("{SENT}");
        loop {
            std::thread::sleep(Duration::from_secs(1));
        }
    }

    #[test]
    fn a_killed_process_loses_no_record_it_handed_its_writer() {
        if let (Ok(dir), Ok(run_id)) = (std::env::var(CHILD_DIR), std::env::var(CHILD_RUN)) {
            killed_child(Path::new(&dir), &run_id);
        }
        let run_id = format!("journal-test-{}", std::process::id());
        // What a writer that ends cleanly writes.
        let clean = run_dir("clean");
        let w = Writer::spawn(&clean, &format!("{run_id}-clean"), STEM, None).expect("writer");
        (0..TICKS)
            .flat_map(agent_tick_records)
            .for_each(|r| w.send(r));
        w.finish().expect("clean writer");
        assert_eq!(
            recover(&clean, &format!("{run_id}-clean"), STEM).expect("recover"),
            Some(Recovered::default()),
            "a writer that finished left nothing to recover"
        );

        let killed = run_dir("killed");
        let mut child = Command::new(std::env::current_exe().expect("test binary"))
            .args([
                "--exact",
                "hil::child::tests::a_killed_process_loses_no_record_it_handed_its_writer",
                "--nocapture",
                "--test-threads=1",
            ])
            .env(CHILD_DIR, &killed)
            .env(CHILD_RUN, &run_id)
            .stdout(Stdio::piped())
            .spawn()
            .expect("spawn the test binary");
        let out = child.stdout.take().expect("stdout");
        let said = BufReader::new(out)
            .lines()
            .map_while(Result::ok)
            .any(|l| l.ends_with(SENT));
        child.kill().expect("SIGKILL");
        child.wait().expect("reap");
        assert!(said, "the child never said it had sent its records");
        let before = files(&killed);
        let want = files(&clean);
        assert!(
            before[0].len() < want[0].len() && before[2].len() < want[2].len(),
            "the stalled writer had written everything before the kill: the test shows nothing"
        );
        let r = recover(&killed, &run_id, STEM)
            .expect("recover")
            .expect("a journal");
        println!("recovered {} records", r.records);
        assert!(!r.overwritten);
        assert!(r.records >= 5 * (TICKS - STALL_AT), "{r:?}");
        assert!(
            files(&killed) == want,
            "the recovered files differ from a clean writer's"
        );
        assert!(
            !journal_path(&run_id, STEM).exists(),
            "the journal is removed"
        );
        for d in [clean, killed] {
            let _ = std::fs::remove_dir_all(d);
        }
    }
}
