//! Per-tick records, assembled into `trajectory.csv` rows and run metrics.
//!
//! Tasks emit [`Record`]s (fixed-size, `Copy`); in real-time runs they cross
//! a crossbeam queue to the writer thread, in `sim` they are pushed directly.
//! The [`Recorder`] joins the records of one tick into a row, feeds the
//! [`Metrics`] and hands the row, as cells, to a [`RowWriter`] that formats
//! and writes it (on the recorder's thread, or on a second thread in
//! `sim`). Rows are written in tick order whatever order the records
//! arrive in.

use std::collections::BTreeMap;
use std::collections::btree_map::Entry;
use std::fmt::Write as _;
use std::io::{self, Write};

use armada_plant::math::MAX_DOF;
use armada_runtime::Miss;
use armada_runtime::codec::{cause_code, cause_from_code as cause_from};

use crate::decimal::Decimal;
use crate::messages::Joints;
use crate::safety::{PlantFlags, SafetyTally};
use crate::scenario::Scenario;
use crate::summary::{Metrics, Summary};

/// One task's contribution to a trajectory row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Record {
    /// Arm `arm` (0 = leader): state sampled at t_k, torque held over
    /// [t_k, t_k+T), and what the safety layer did to it.
    Plant {
        tick: u64,
        arm: u32,
        q: Joints,
        dq: Joints,
        tau: Joints,
        flags: PlantFlags,
    },
    /// Agent `agent` (1-based): τ_c, Θ̂ after the tick's update, e_A,
    /// whether adaptation was frozen (an input older than its bound),
    /// whether its command was withheld (an input older than
    /// `safety.input_loss_ms`: the agent computed nothing), and
    /// how many ticks before `tick` these outputs were computed: 0 when the
    /// agent computed in `tick`, more when it held its last outputs,
    /// [`NOT_COMPUTED`] before its first computed tick (the values are then
    /// placeholders, never written as numbers).
    Agent {
        tick: u64,
        agent: u32,
        tau_c: Joints,
        theta: Joints,
        e_a: Joints,
        frozen: bool,
        withheld: bool,
        held: u32,
    },
    /// A missed deadline of task `task`.
    Miss { task: TaskName, miss: Miss },
    /// What controller `task` used in tick `tick`: whether it computed
    /// (its sample came), and the age in ticks of inputs `offset..offset+n`
    /// (leader first, then in-neighbours in the controller's order) relative
    /// to the tick its exchange policy asks for; [`AGE_NEVER`]: none ever
    /// received. The data flow a replay runs ([`crate::replay`]).
    Flow {
        tick: u64,
        task: TaskName,
        computed: bool,
        offset: u16,
        n: u16,
        ages: [u16; FLOW_AGES],
    },
    /// Part `part` of `parts` of agent `agent`'s estimator snapshot after
    /// tick `tick`: its reals in [`crate::messages::snapshot_values`]'
    /// order, [`SNAPSHOT_PART_REALS`] a part (the last one padded with 0).
    /// A deployment's host keeps them so that it can start again from its
    /// agents' last estimates ([`crate::deploy`]).
    Snapshot {
        tick: u64,
        agent: u32,
        dof: u8,
        part: u8,
        parts: u8,
        reals: [Joints; 3],
    },
    /// The executor sent its control frame of tick `tick`: the records
    /// before this one are all of that frame's. A deployment's host writes
    /// its records up to here before the frame may leave the host
    /// ([`crate::deploy::gateway::Written`]); never written to a file.
    Sent { tick: u64 },
}

/// Reals one [`Record::Snapshot`] part carries.
pub const SNAPSHOT_PART_REALS: usize = 3 * MAX_DOF;

/// Parts of a `dof`-joint estimator snapshot.
pub const fn snapshot_parts(dof: usize) -> usize {
    crate::messages::snapshot_len(dof).div_ceil(SNAPSHOT_PART_REALS)
}

/// [`Record::Agent::held`] of an agent that has not computed yet.
pub const NOT_COMPUTED: u32 = (1 << 30) - 1;

/// Bit of an agent record's flags: its command was withheld.
const WITHHELD: u32 = 1 << 31;

/// Input ages one [`Record::Flow`] carries; a controller with more inputs
/// sends several.
pub const FLOW_AGES: usize = 80;

/// The age of an input never received.
pub const AGE_NEVER: u16 = u16::MAX;

/// The largest age told (older ones are told as this).
pub const AGE_MAX: u16 = u16::MAX - 1;

/// How long an input of age `age` (relative to the needed tick `nt`) has
/// been held, ticks; one that never came counts from tick 0.
pub fn held_for(age: u16, nt: u64) -> u64 {
    if age == AGE_NEVER {
        nt.saturating_add(1)
    } else {
        u64::from(age)
    }
}

/// A task's name as plain data: `plant/<i>`, `sample/<i>`, `leader/0`, `agent/<i>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct TaskName {
    pub role: Role,
    pub id: u32,
}

/// The role part of a [`TaskName`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Role {
    Plant,
    Sample,
    Leader,
    Agent,
}

impl TaskName {
    /// The monitor name of a placed task (a plant's is its command's arrival).
    pub fn of(t: crate::realtime::placement::TaskRef) -> Self {
        use crate::realtime::placement::TaskRef;
        match t {
            TaskRef::Plant(id) => Self {
                role: Role::Plant,
                id,
            },
            TaskRef::Leader => Self {
                role: Role::Leader,
                id: 0,
            },
            TaskRef::Agent(id) => Self {
                role: Role::Agent,
                id,
            },
        }
    }

    /// The sample monitor of plant `id`.
    pub fn sample(id: u32) -> Self {
        Self {
            role: Role::Sample,
            id,
        }
    }

    /// Parses `plant/<i>`, `sample/<i>`, `leader/<i>`, `agent/<i>`.
    pub fn parse(s: &str) -> Option<Self> {
        let (role, id) = s.split_once('/')?;
        let role = match role {
            "plant" => Role::Plant,
            "sample" => Role::Sample,
            "leader" => Role::Leader,
            "agent" => Role::Agent,
            _ => return None,
        };
        Some(Self {
            role,
            id: id.parse().ok()?,
        })
    }
}

impl std::fmt::Display for TaskName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let role = match self.role {
            Role::Plant => "plant",
            Role::Sample => "sample",
            Role::Leader => "leader",
            Role::Agent => "agent",
        };
        write!(f, "{role}/{}", self.id)
    }
}

impl Record {
    pub fn tick(&self) -> u64 {
        match self {
            Record::Plant { tick, .. }
            | Record::Agent { tick, .. }
            | Record::Flow { tick, .. }
            | Record::Snapshot { tick, .. }
            | Record::Sent { tick } => *tick,
            Record::Miss { miss, .. } => miss.tick,
        }
    }

    /// The same record stamped with another tick. An agent's outputs
    /// carried to a later tick count as held for the ticks in between.
    pub fn at_tick(mut self, k: u64) -> Self {
        match &mut self {
            Record::Agent { tick, held, .. } => {
                if *held != NOT_COMPUTED {
                    let age = u64::from(*held) + k.saturating_sub(*tick);
                    *held = age.min(u64::from(NOT_COMPUTED - 1)) as u32;
                }
                *tick = k;
            }
            Record::Plant { tick, .. }
            | Record::Flow { tick, .. }
            | Record::Snapshot { tick, .. }
            | Record::Sent { tick } => *tick = k,
            Record::Miss { miss, .. } => miss.tick = k,
        }
        self
    }

    /// Agent `agent`'s record before its first computed tick: τ_c is zero
    /// (what its neighbours assume), Θ̂ and e_A are not known.
    pub fn agent_not_computed(agent: u32) -> Self {
        Record::Agent {
            tick: 0,
            agent,
            tau_c: [0.0; MAX_DOF],
            theta: [f64::NAN; MAX_DOF],
            e_a: [f64::NAN; MAX_DOF],
            frozen: false,
            withheld: false,
            held: NOT_COMPUTED,
        }
    }
}

fn role_from(b: u8) -> Option<Role> {
    Some(match b {
        0 => Role::Plant,
        1 => Role::Sample,
        2 => Role::Leader,
        3 => Role::Agent,
        _ => return None,
    })
}

/// Size of one encoded [`Record`], bytes: kind, tick, id, three joint
/// arrays, flags.
pub const RECORD_BYTES: usize = 1 + 8 + 4 + 3 * 8 * MAX_DOF + 4;

/// Where a record's flags are encoded.
const FLAGS_AT: usize = RECORD_BYTES - 4;

const _: () = assert!(19 + 2 * FLOW_AGES <= FLAGS_AT, "a flow record fits");

impl Record {
    /// Fixed-size little-endian encoding (for records shipped from a task process).
    pub fn encode(&self) -> [u8; RECORD_BYTES] {
        let mut b = [0u8; RECORD_BYTES];
        if let Record::Miss { task, miss } = self {
            b[0] = 2;
            b[1..9].copy_from_slice(&miss.tick.to_le_bytes());
            b[9..13].copy_from_slice(&task.id.to_le_bytes());
            b[13] = task.role as u8;
            let fields = [
                cause_code(miss.cause),
                miss.lateness_ns,
                miss.wakeup_ns,
                miss.input_wait_ns,
                miss.wall_ns,
                miss.cpu_ns,
                miss.involuntary_switches,
                miss.stalled_ns,
                miss.core_busy_ns,
            ];
            for (i, v) in fields.iter().enumerate() {
                b[14 + 8 * i..22 + 8 * i].copy_from_slice(&v.to_le_bytes());
            }
            return b;
        }
        if let Record::Flow {
            tick,
            task,
            computed,
            offset,
            n,
            ages,
        } = self
        {
            b[0] = 3;
            b[1..9].copy_from_slice(&tick.to_le_bytes());
            b[9..13].copy_from_slice(&task.id.to_le_bytes());
            b[13] = task.role as u8;
            b[14] = u8::from(*computed);
            b[15..17].copy_from_slice(&offset.to_le_bytes());
            b[17..19].copy_from_slice(&n.to_le_bytes());
            for (i, a) in ages.iter().enumerate() {
                b[19 + 2 * i..21 + 2 * i].copy_from_slice(&a.to_le_bytes());
            }
            return b;
        }
        let (kind, tick, id, v, flags) = match self {
            Record::Plant {
                tick,
                arm,
                q,
                dq,
                tau,
                flags,
            } => (0u8, *tick, *arm, [q, dq, tau], flags.0),
            Record::Agent {
                tick,
                agent,
                tau_c,
                theta,
                e_a,
                frozen,
                withheld,
                held,
            } => (
                1u8,
                *tick,
                *agent,
                [tau_c, theta, e_a],
                u32::from(*frozen)
                    | (held.min(&NOT_COMPUTED) << 1)
                    | if *withheld { WITHHELD } else { 0 },
            ),
            Record::Snapshot {
                tick,
                agent,
                dof,
                part,
                parts,
                reals,
            } => (
                4u8,
                *tick,
                *agent,
                [&reals[0], &reals[1], &reals[2]],
                u32::from(*part) | u32::from(*parts) << 8 | u32::from(*dof) << 16,
            ),
            Record::Sent { tick } => (5u8, *tick, 0, [&[0.0; MAX_DOF]; 3], 0),
            Record::Miss { .. } | Record::Flow { .. } => return b, // encoded above
        };
        b[0] = kind;
        b[FLAGS_AT..].copy_from_slice(&flags.to_le_bytes());
        b[1..9].copy_from_slice(&tick.to_le_bytes());
        b[9..13].copy_from_slice(&id.to_le_bytes());
        let mut at = 13;
        for j in v {
            for x in j {
                b[at..at + 8].copy_from_slice(&x.to_bits().to_le_bytes());
                at += 8;
            }
        }
        b
    }

    /// Decodes [`Record::encode`]'s bytes; `None` if the kind byte is unknown.
    pub fn decode(b: &[u8; RECORD_BYTES]) -> Option<Self> {
        let u64_at = |i: usize| {
            let mut a = [0u8; 8];
            a.copy_from_slice(&b[i..i + 8]);
            u64::from_le_bytes(a)
        };
        let mut id = [0u8; 4];
        id.copy_from_slice(&b[9..13]);
        let (tick, id) = (u64_at(1), u32::from_le_bytes(id));
        let mut flags = [0u8; 4];
        flags.copy_from_slice(&b[FLAGS_AT..]);
        let flags = u32::from_le_bytes(flags);
        let joints = |n: usize| -> Joints {
            std::array::from_fn(|j| f64::from_bits(u64_at(13 + 8 * (n * MAX_DOF + j))))
        };
        match b[0] {
            0 => Some(Record::Plant {
                tick,
                arm: id,
                q: joints(0),
                dq: joints(1),
                tau: joints(2),
                flags: PlantFlags(flags),
            }),
            1 => Some(Record::Agent {
                tick,
                agent: id,
                tau_c: joints(0),
                theta: joints(1),
                e_a: joints(2),
                frozen: flags & 1 != 0,
                withheld: flags & WITHHELD != 0,
                held: (flags >> 1) & NOT_COMPUTED,
            }),
            5 => Some(Record::Sent { tick }),
            4 => Some(Record::Snapshot {
                tick,
                agent: id,
                part: flags as u8,
                parts: (flags >> 8) as u8,
                dof: (flags >> 16) as u8,
                reals: [joints(0), joints(1), joints(2)],
            }),
            3 => {
                let role = role_from(b[13])?;
                let u16_at = |i: usize| u16::from_le_bytes([b[i], b[i + 1]]);
                Some(Record::Flow {
                    tick,
                    task: TaskName { role, id },
                    computed: b[14] != 0,
                    offset: u16_at(15),
                    n: u16_at(17),
                    ages: std::array::from_fn(|i| u16_at(19 + 2 * i)),
                })
            }
            2 => {
                let role = role_from(b[13])?;
                let f = |i: usize| u64_at(14 + 8 * i);
                let cause = cause_from(f(0))?;
                Some(Record::Miss {
                    task: TaskName { role, id },
                    miss: Miss {
                        tick,
                        class: cause.class(),
                        cause,
                        lateness_ns: f(1),
                        wakeup_ns: f(2),
                        input_wait_ns: f(3),
                        wall_ns: f(4),
                        cpu_ns: f(5),
                        involuntary_switches: f(6),
                        stalled_ns: f(7),
                        core_busy_ns: f(8),
                    },
                })
            }
            _ => None,
        }
    }
}

#[derive(Debug, Clone)]
struct Row {
    plants: Vec<Option<[Joints; 3]>>,
    agents: Vec<Option<[Joints; 3]>>,
    plant_flags: Vec<PlantFlags>,
    frozen: Vec<bool>,
    withheld: Vec<bool>,
    held: Vec<u32>,
    /// Slots still to come.
    missing: usize,
    /// Slots whose record was dropped on the way: plants, then agents.
    lost: Vec<bool>,
    /// How many of them.
    lost_count: usize,
}

impl Row {
    fn new(agents: usize) -> Self {
        Self {
            plants: vec![None; agents + 1],
            agents: vec![None; agents],
            plant_flags: vec![PlantFlags::default(); agents + 1],
            frozen: vec![false; agents],
            withheld: vec![false; agents],
            held: vec![NOT_COMPUTED; agents],
            missing: 2 * agents + 1,
            lost: vec![false; 2 * agents + 1],
            lost_count: 0,
        }
    }

    /// Slot `i` (plants, then agents) will never come (its record was
    /// dropped): the row is written without it.
    fn lose(&mut self, i: usize) {
        let n = self.plants.len();
        let empty = if i < n {
            self.plants[i].is_none()
        } else {
            self.agents.get(i - n).is_some_and(Option::is_none)
        };
        if empty && self.lost.get(i) == Some(&false) {
            self.lost[i] = true;
            self.lost_count += 1;
            self.missing -= 1;
        }
    }

    /// Empties a written row for the next tick (its buffers are kept).
    fn clear(&mut self) {
        self.plants.fill(None);
        self.agents.fill(None);
        self.plant_flags.fill(PlantFlags::default());
        self.frozen.fill(false);
        self.withheld.fill(false);
        self.held.fill(NOT_COMPUTED);
        self.missing = self.plants.len() + self.agents.len();
        self.lost.fill(false);
        self.lost_count = 0;
    }
}

/// The `trajectory.csv` header for N agents of `dof` joints. `held{i}` is
/// how many ticks before the row agent i computed the outputs the row
/// shows (0: in this tick); before its first computed tick it and the
/// agent's `tauc`, `theta` and `eA` cells are empty.
pub fn csv_header(agents: usize, dof: usize) -> String {
    let mut h = String::from("t");
    for i in 0..=agents {
        for j in 1..=dof {
            h.push_str(&format!(",q{i}_{j},dq{i}_{j},tau{i}_{j}"));
        }
    }
    for i in 1..=agents {
        for j in 1..=dof {
            h.push_str(&format!(",tauc{i}_{j},theta{i}_{j},eA{i}_{j}"));
        }
    }
    for i in 1..=agents {
        h.push_str(&format!(",held{i}"));
    }
    h
}

/// Where a [`Recorder`]'s rows go.
enum RowOut {
    /// Nowhere: only the metrics are kept.
    Off,
    /// Formatted and written as they complete.
    Here(RowWriter),
    /// Kept as cells for a writer on another thread.
    Elsewhere,
}

/// Rows of `trajectory.csv` as cells, not yet formatted. Each row has
/// its tick (the `t` column), 3·dof cells per arm and per agent (`None`:
/// an empty cell) and one `held` cell per agent.
#[derive(Debug, Default)]
pub struct RowBatch {
    ticks: Vec<u64>,
    cells: Vec<Option<f64>>,
    held: Vec<Option<u32>>,
}

impl RowBatch {
    /// Empties the batch, keeping its buffers.
    pub fn clear(&mut self) {
        self.ticks.clear();
        self.cells.clear();
        self.held.clear();
    }
}

/// Formats rows as `trajectory.csv` lines (floats exactly as Rust's `{}`
/// prints them, [`Decimal`]) and writes them.
pub struct RowWriter {
    out: Box<dyn Write + Send>,
    period: f64,
    /// Cells a row has, and `held` cells.
    cells: usize,
    held: usize,
    line: String,
    decimal: Decimal,
}

impl std::fmt::Debug for RowWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RowWriter").finish_non_exhaustive()
    }
}

impl RowWriter {
    /// A writer for N agents of `dof` joints; writes the header at once.
    fn new(
        mut out: Box<dyn Write + Send>,
        agents: usize,
        dof: usize,
        period: f64,
    ) -> io::Result<Self> {
        writeln!(out, "{}", csv_header(agents, dof))?;
        Ok(Self {
            out,
            period,
            cells: 3 * dof * (2 * agents + 1),
            held: agents,
            line: String::with_capacity(64 * (agents + 1) * dof),
            decimal: Decimal::new(),
        })
    }

    /// Writes every row of `batch`, in order.
    pub fn write(&mut self, batch: &RowBatch) -> io::Result<()> {
        let (n, m) = (self.cells, self.held);
        for (r, &tick) in batch.ticks.iter().enumerate() {
            let cells = batch.cells.get(r * n..(r + 1) * n).unwrap_or_default();
            let held = batch.held.get(r * m..(r + 1) * m).unwrap_or_default();
            let (line, d) = (&mut self.line, &mut self.decimal);
            line.clear();
            d.push(line, tick as f64 * self.period);
            for c in cells {
                line.push(',');
                if let Some(v) = *c {
                    d.push(line, v);
                }
            }
            for h in held {
                line.push(',');
                match *h {
                    None => {}
                    Some(h @ 0..=9) => line.push(char::from(b'0' + h as u8)),
                    Some(h) => {
                        let _ = write!(line, "{h}");
                    }
                }
            }
            line.push('\n');
            self.out.write_all(line.as_bytes())?;
        }
        Ok(())
    }

    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }
}

/// Joins records into rows, writes them and keeps the metrics.
pub struct Recorder {
    agents: usize,
    dof: usize,
    /// Rows still waiting for records (boxed: a row moves in and out of the map).
    pending: BTreeMap<u64, Box<Row>>,
    /// Written rows, kept for reuse (boxed as they go back into `pending`).
    #[allow(clippy::vec_box)]
    spare: Vec<Box<Row>>,
    next: u64,
    /// Where written rows go.
    rows: RowOut,
    /// Rows not yet formatted: one at a time when they are formatted here,
    /// a batch when another thread formats them ([`Recorder::take_row_writer`]).
    batch: RowBatch,
    metrics: Metrics,
    safety: SafetyTally,
    misses: Vec<(TaskName, Miss)>,
    /// `dataflow.bin`, when recorded.
    flow: Option<crate::dataflow::FlowWriter>,
    /// Rows written with dropped records' cells empty.
    incomplete: u64,
    /// The tick of each task's latest record: plants, then agents.
    seen: Vec<Option<u64>>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("next", &self.next)
            .finish_non_exhaustive()
    }
}

impl Recorder {
    /// A recorder for `scenario`; `csv` receives `trajectory.csv` when given.
    pub fn new(scenario: &Scenario, csv: Option<Box<dyn Write + Send>>) -> io::Result<Self> {
        let (agents, dof) = (scenario.agent_count(), scenario.dof);
        let rows = match csv {
            Some(w) => RowOut::Here(RowWriter::new(w, agents, dof, scenario.period)?),
            None => RowOut::Off,
        };
        Ok(Self {
            agents,
            dof,
            pending: BTreeMap::new(),
            spare: Vec::new(),
            next: 0,
            rows,
            batch: RowBatch::default(),
            metrics: Metrics::new(scenario),
            safety: SafetyTally::new(scenario),
            misses: Vec::new(),
            flow: None,
            incomplete: 0,
            seen: vec![None; 2 * agents + 1],
        })
    }

    /// Also writes the data flow (`dataflow.bin`) to `w`.
    pub fn with_dataflow(mut self, w: Box<dyn Write + Send>) -> io::Result<Self> {
        self.flow = Some(crate::dataflow::FlowWriter::new(w)?);
        Ok(self)
    }

    /// Whether the data flow is recorded (`dataflow.bin`).
    pub fn keeps_flow(&self) -> bool {
        self.flow.is_some()
    }

    /// Whether rows are written (`trajectory.csv`), not only counted.
    pub fn writes_rows(&self) -> bool {
        !matches!(self.rows, RowOut::Off)
    }

    /// Hands the row writer to another thread: rows written from now on
    /// are kept, as cells, for [`Recorder::swap_rows`] until
    /// [`Recorder::restore_row_writer`]. `None` if no rows are written.
    pub(crate) fn take_row_writer(&mut self) -> Option<RowWriter> {
        match std::mem::replace(&mut self.rows, RowOut::Elsewhere) {
            RowOut::Here(w) => Some(w),
            other => {
                self.rows = other;
                None
            }
        }
    }

    /// The rows kept since the last call (for the thread that formats
    /// them), replaced by `empty`.
    pub(crate) fn swap_rows(&mut self, empty: RowBatch) -> RowBatch {
        std::mem::replace(&mut self.batch, empty)
    }

    /// How many rows are kept for [`Recorder::swap_rows`].
    pub(crate) fn rows_kept(&self) -> usize {
        self.batch.ticks.len()
    }

    /// Rows are formatted here again, by `w` (from [`Recorder::take_row_writer`]).
    pub(crate) fn restore_row_writer(&mut self, w: RowWriter) {
        self.rows = RowOut::Here(w);
    }

    /// Adds one record; completed rows are written in tick order.
    pub fn push(&mut self, r: Record) -> io::Result<()> {
        if let Some(f) = self.flow.as_mut() {
            f.push(&r)?;
        }
        match r {
            Record::Miss { task, miss } => {
                self.misses.push((task, miss));
                return Ok(());
            }
            Record::Flow { .. } | Record::Snapshot { .. } | Record::Sent { .. } => return Ok(()),
            _ => {}
        }
        let tick = r.tick();
        if tick < self.next {
            return Ok(()); // a row already written; cannot happen with one record per task and tick
        }
        // The record's slot in a row: plants, then agents.
        let of = match r {
            Record::Plant { arm, .. } => Some(arm as usize),
            Record::Agent { agent, .. } => Some(self.agents + 1 + (agent as usize).wrapping_sub(1)),
            Record::Miss { .. }
            | Record::Flow { .. }
            | Record::Snapshot { .. }
            | Record::Sent { .. } => None,
        };
        // A task's records come in tick order: where one of a tick since
        // its previous record is missing, it was dropped (a full queue) and
        // never comes. Those rows are written without it.
        if let Some(i) = of
            && let Some(seen) = self.seen.get_mut(i)
        {
            let from = seen.map_or(self.next, |s| s + 1).max(self.next);
            if from < tick {
                for (_, earlier) in self.pending.range_mut(from..tick) {
                    earlier.lose(i);
                }
            }
            *seen = Some(tick);
        }
        let (agents, spare, seen) = (self.agents, &mut self.spare, &self.seen);
        let row = match self.pending.entry(tick) {
            Entry::Occupied(e) => e.into_mut(),
            Entry::Vacant(e) => {
                let row = e.insert(spare.pop().unwrap_or_else(|| Box::new(Row::new(agents))));
                // Tasks already past this tick will send nothing for it.
                for (i, seen) in seen.iter().enumerate() {
                    if seen.is_some_and(|s| s > tick) {
                        row.lose(i);
                    }
                }
                row
            }
        };
        let slot = match r {
            Record::Plant {
                arm,
                q,
                dq,
                tau,
                flags,
                ..
            } => {
                if let Some(f) = row.plant_flags.get_mut(arm as usize) {
                    *f = flags;
                }
                row.plants.get_mut(arm as usize).map(|s| (s, [q, dq, tau]))
            }
            Record::Agent {
                agent,
                tau_c,
                theta,
                e_a,
                frozen,
                withheld,
                held,
                ..
            } => {
                let i = (agent as usize).wrapping_sub(1);
                if let Some(f) = row.frozen.get_mut(i) {
                    *f = frozen;
                }
                if let Some(w) = row.withheld.get_mut(i) {
                    *w = withheld;
                }
                if let Some(h) = row.held.get_mut(i) {
                    *h = held;
                }
                row.agents.get_mut(i).map(|s| (s, [tau_c, theta, e_a]))
            }
            Record::Miss { .. }
            | Record::Flow { .. }
            | Record::Snapshot { .. }
            | Record::Sent { .. } => None,
        };
        let filled = slot.map(|(slot, v)| {
            let empty = slot.is_none();
            *slot = Some(v);
            empty
        });
        if filled == Some(true) {
            // One taken for lost (its task sent a later tick first) that
            // comes after all is no longer missing: it was counted then.
            match of.and_then(|i| row.lost.get_mut(i)) {
                Some(l) if *l => {
                    *l = false;
                    row.lost_count -= 1;
                }
                _ => row.missing -= 1,
            }
        }
        loop {
            let ready = match self.pending.first_key_value() {
                Some((&k, r)) if k == self.next => r.missing == 0,
                // No record of this tick came, and every task has sent a
                // later one: none will.
                _ => self.seen.iter().all(|s| s.is_some_and(|s| s > self.next)),
            };
            if !ready {
                break;
            }
            self.write_next()?;
        }
        Ok(())
    }

    /// Writes the row of tick `next`, every record that has not come taken
    /// for lost (all of them if none came), and moves on to the next tick.
    fn write_next(&mut self) -> io::Result<()> {
        let k = self.next;
        let mut row = match self.pending.remove(&k) {
            Some(row) => row,
            None => self
                .spare
                .pop()
                .unwrap_or_else(|| Box::new(Row::new(self.agents))),
        };
        for i in 0..row.lost.len() {
            row.lose(i);
        }
        self.write_row(k, &row)?;
        self.next += 1;
        row.clear();
        self.spare.push(row);
        Ok(())
    }

    /// Writes a row. One some of whose records were dropped has their
    /// cells empty (as an agent's before its first computed tick) and
    /// counts in [`Recorder::incomplete_rows`], not in the metrics.
    fn write_row(&mut self, tick: u64, row: &Row) -> io::Result<()> {
        if row.lost_count > 0 {
            self.incomplete += 1;
        } else {
            self.metrics.add(tick, &row.plants, &row.agents);
            self.safety
                .add(tick, &row.plant_flags, &row.frozen, &row.withheld);
        }
        if matches!(self.rows, RowOut::Off) {
            return Ok(());
        }
        let (b, dof) = (&mut self.batch, self.dof);
        b.ticks.push(tick);
        // The row's cells, written in place: arms, then agents, each joint
        // by joint.
        let start = b.cells.len();
        b.cells.resize(
            start + 3 * dof * (row.plants.len() + row.agents.len()),
            None,
        );
        let mut out = b.cells[start..].chunks_exact_mut(3 * dof);
        let computed = row
            .agents
            .iter()
            .zip(&row.held)
            .map(|(a, &h)| a.as_ref().filter(|_| h != NOT_COMPUTED));
        for (v, out) in row
            .plants
            .iter()
            .map(Option::as_ref)
            .chain(computed)
            .zip(&mut out)
        {
            if let Some(v) = v {
                for (j, out) in out.chunks_exact_mut(3).enumerate() {
                    out[0] = Some(v[0][j]);
                    out[1] = Some(v[1][j]);
                    out[2] = Some(v[2][j]);
                }
            }
        }
        for (a, &h) in row.agents.iter().zip(&row.held) {
            b.held.push((a.is_some() && h != NOT_COMPUTED).then_some(h));
        }
        if let RowOut::Here(w) = &mut self.rows {
            w.write(b)?;
            b.clear();
        }
        Ok(())
    }

    /// Every task has stopped, each after at least `ticks` ticks: the rows
    /// of those ticks still waiting for a record (one dropped in the last
    /// ticks, which no later record of its task can show lost) are written
    /// with that record's cells empty. Rows of later ticks, which not every
    /// task ran, stay unwritten.
    pub fn close(&mut self, ticks: u64) -> io::Result<()> {
        while self.next < ticks {
            self.write_next()?;
        }
        Ok(())
    }

    /// Rows written with cells missing because their records were dropped.
    pub fn incomplete_rows(&self) -> u64 {
        self.incomplete
    }

    /// Ticks whose rows are still incomplete (a task that stopped early).
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// Rows written so far.
    pub fn rows(&self) -> u64 {
        self.next
    }

    /// Every miss pushed so far, in arrival order.
    pub fn misses(&self) -> &[(TaskName, Miss)] {
        &self.misses
    }

    /// Flushes the CSV and computes the summary over the rows written.
    pub fn finish(mut self, scenario: &Scenario) -> io::Result<Summary> {
        if let RowOut::Here(w) = &mut self.rows {
            w.flush()?;
        }
        if let Some(f) = self.flow.as_mut() {
            f.flush()?;
        }
        let mut summary = self.metrics.summary(scenario, self.next);
        summary.safety = Some(self.safety.summary(scenario));
        summary.incomplete_rows = (self.incomplete > 0).then_some(self.incomplete);
        Ok(summary)
    }
}

#[cfg(test)]
mod tests {
    use armada_runtime::MissCause;

    use super::*;

    #[test]
    fn record_encoding_roundtrips_bit_for_bit() {
        let mut q = [0.0; MAX_DOF];
        q[0] = -0.1;
        q[6] = f64::from_bits(0x7ff8_0000_0000_0001);
        let r = Record::Plant {
            tick: 42,
            arm: 3,
            q,
            dq: [1.5; MAX_DOF],
            tau: [-2.0; MAX_DOF],
            flags: PlantFlags(0x8000_0105),
        };
        let d = Record::decode(&r.encode()).unwrap();
        assert_eq!(d.encode(), r.encode());
        let Record::Plant {
            tick,
            arm,
            q: dq_,
            flags,
            ..
        } = d
        else {
            panic!("kind")
        };
        assert_eq!((tick, arm, flags), (42, 3, PlantFlags(0x8000_0105)));
        assert_eq!(dq_.map(f64::to_bits), q.map(f64::to_bits));
        let a = Record::Agent {
            tick: 1,
            agent: 2,
            tau_c: [3.0; MAX_DOF],
            theta: q,
            e_a: q,
            frozen: true,
            withheld: true,
            held: 5,
        };
        let d = Record::decode(&a.encode());
        assert!(
            matches!(
                d,
                Some(Record::Agent {
                    tick: 1,
                    frozen: true,
                    withheld: true,
                    held: 5,
                    ..
                })
            ),
            "{d:?}"
        );
        let mut bad = a.encode();
        bad[0] = 9;
        assert!(Record::decode(&bad).is_none());
        // A snapshot part keeps its place and every bit; a frame mark its tick.
        let p = Record::Snapshot {
            tick: 7,
            agent: 2,
            dof: 2,
            part: 1,
            parts: 2,
            reals: [q, [0.25; MAX_DOF], [-1e300; MAX_DOF]],
        };
        let d = Record::decode(&p.encode()).unwrap();
        assert_eq!(d.encode(), p.encode());
        assert!(matches!(
            d,
            Record::Snapshot {
                tick: 7,
                agent: 2,
                dof: 2,
                part: 1,
                parts: 2,
                ..
            }
        ));
        assert_eq!(
            Record::decode(&Record::Sent { tick: 9 }.encode()),
            Some(Record::Sent { tick: 9 })
        );
    }

    /// A shared buffer standing in for `trajectory.csv`.
    #[derive(Clone, Default)]
    struct Shared(std::sync::Arc<std::sync::Mutex<Vec<u8>>>);

    impl Write for Shared {
        fn write(&mut self, b: &[u8]) -> io::Result<usize> {
            self.0.lock().expect("buffer").extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    /// Plant `arm`'s record of `tick` in the recorder tests.
    fn plant(tick: u64, arm: u32) -> Record {
        Record::Plant {
            tick,
            arm,
            q: [0.5; MAX_DOF],
            dq: [0.0; MAX_DOF],
            tau: [1.0; MAX_DOF],
            flags: PlantFlags::default(),
        }
    }

    /// Agent `agent`'s record of a tick it computed, in the recorder tests.
    fn agent(tick: u64, agent: u32) -> Record {
        Record::Agent {
            tick,
            agent,
            tau_c: [2.0; MAX_DOF],
            theta: [1.25; MAX_DOF],
            e_a: [0.75; MAX_DOF],
            frozen: false,
            withheld: false,
            held: 0,
        }
    }

    #[test]
    fn rows_say_which_agent_outputs_are_held_or_not_computed_yet() {
        let scenario = Scenario::paper();
        let buf = Shared::default();
        let mut r = Recorder::new(&scenario, Some(Box::new(buf.clone()))).expect("recorder");
        let computed = agent;
        // Agent 1 computes in ticks 0 and 1 and holds in 2 and 3; agent 2
        // misses ticks 0 and 1 and computes from tick 2 on.
        let mut a1 = computed(0, 1);
        let mut a2 = Record::agent_not_computed(2);
        for k in 0..4 {
            for arm in 0..3 {
                r.push(plant(k, arm)).expect("push");
            }
            if k < 2 {
                a1 = computed(k, 1);
            }
            if k >= 2 {
                a2 = computed(k, 2);
            }
            r.push(a1.at_tick(k)).expect("push");
            r.push(a2.at_tick(k)).expect("push");
        }
        assert_eq!(r.rows(), 4);
        let text = String::from_utf8(buf.0.lock().expect("buffer").clone()).expect("utf-8");
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().expect("header").split(',').collect();
        assert_eq!(&header[header.len() - 2..], ["held1", "held2"]);
        let col = |name: &str| header.iter().position(|h| *h == name).expect(name);
        let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
        let cells = |name: &str| rows.iter().map(|r| r[col(name)]).collect::<Vec<_>>();
        assert_eq!(cells("held1"), ["0", "0", "1", "2"]);
        assert_eq!(cells("theta1_2"), ["1.25"; 4]);
        assert_eq!(cells("held2"), ["", "", "0", "0"]);
        for name in ["tauc2_1", "theta2_1", "eA2_2"] {
            assert_eq!(cells(name)[..2], ["", ""], "{name}");
        }
        assert_eq!(cells("theta2_1")[2..], ["1.25", "1.25"]);
        assert!(!text.contains("NaN"), "{text}");
        assert!(rows.iter().all(|r| r.len() == header.len()));
    }

    #[test]
    fn a_dropped_record_leaves_its_cells_empty_and_the_rows_after_it_flow() {
        let scenario = Scenario::paper();
        let buf = Shared::default();
        let mut r = Recorder::new(&scenario, Some(Box::new(buf.clone()))).expect("recorder");
        // Plant 1's record of tick 1 and agent 2's of tick 2 never come.
        for k in 0..5 {
            for arm in 0..3 {
                if (k, arm) != (1, 1) {
                    r.push(plant(k, arm)).expect("push");
                }
            }
            r.push(agent(k, 1)).expect("push");
            if k != 2 {
                r.push(agent(k, 2)).expect("push");
            }
        }
        assert_eq!((r.rows(), r.incomplete_rows(), r.pending()), (5, 2, 0));
        let text = String::from_utf8(buf.0.lock().expect("buffer").clone()).expect("utf-8");
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().expect("header").split(',').collect();
        let col = |name: &str| header.iter().position(|h| *h == name).expect(name);
        let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
        assert!(rows.iter().all(|r| r.len() == header.len()));
        let cells = |name: &str| rows.iter().map(|r| r[col(name)]).collect::<Vec<_>>();
        assert_eq!(cells("q1_2"), ["0.5", "", "0.5", "0.5", "0.5"]);
        assert_eq!(cells("tau2_1"), ["1", "1", "1", "1", "1"]);
        assert_eq!(cells("theta2_1"), ["1.25", "1.25", "", "1.25", "1.25"]);
        assert_eq!(cells("held2"), ["0", "0", "", "0", "0"]);
        assert_eq!(cells("theta1_1"), ["1.25"; 5]);
        let summary = r.finish(&scenario).expect("summary");
        assert_eq!(summary.incomplete_rows, Some(2));
    }

    #[test]
    fn rows_whose_last_records_were_dropped_are_written_when_the_run_closes() {
        let scenario = Scenario::paper();
        let buf = Shared::default();
        let mut r = Recorder::new(&scenario, Some(Box::new(buf.clone()))).expect("recorder");
        // Three ticks ran; agent 2's record of tick 1 and every record of
        // tick 2 never come; plant 0 also sent tick 3, which agent 1 never ran.
        for k in 0..2 {
            for arm in 0..3 {
                r.push(plant(k, arm)).expect("push");
            }
            r.push(agent(k, 1)).expect("push");
            if k != 1 {
                r.push(agent(k, 2)).expect("push");
            }
        }
        r.push(plant(3, 0)).expect("push");
        assert_eq!((r.rows(), r.pending()), (1, 2));
        r.close(3).expect("close");
        assert_eq!((r.rows(), r.incomplete_rows(), r.pending()), (3, 2, 1));
        let text = String::from_utf8(buf.0.lock().expect("buffer").clone()).expect("utf-8");
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().expect("header").split(',').collect();
        let col = |name: &str| header.iter().position(|h| *h == name).expect(name);
        let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
        assert_eq!(rows.len(), 3);
        assert!(rows.iter().all(|r| r.len() == header.len()));
        let cells = |name: &str| rows.iter().map(|r| r[col(name)]).collect::<Vec<_>>();
        assert_eq!(cells("t"), ["0", "0.001", "0.002"]);
        assert_eq!(cells("q1_2"), ["0.5", "0.5", ""]);
        assert_eq!(cells("theta2_1"), ["1.25", "", ""]);
        assert_eq!(cells("theta1_1"), ["1.25", "1.25", ""]);
        let summary = r.finish(&scenario).expect("summary");
        assert_eq!(summary.incomplete_rows, Some(2));
    }

    #[test]
    fn a_miss_record_keeps_its_cause_and_evidence() {
        let miss = Miss {
            tick: 77,
            class: MissCause::CoreBusy.class(),
            cause: MissCause::CoreBusy,
            lateness_ns: 1,
            wakeup_ns: 2,
            input_wait_ns: 3,
            wall_ns: 4,
            cpu_ns: 5,
            involuntary_switches: 6,
            stalled_ns: 7,
            core_busy_ns: 8,
        };
        let task = TaskName::parse("agent/3").expect("task name");
        let r = Record::Miss { task, miss };
        let Some(Record::Miss { task: t, miss: m }) = Record::decode(&r.encode()) else {
            panic!("not a miss record");
        };
        assert_eq!(t.to_string(), "agent/3");
        assert_eq!(m, miss);
    }
}
