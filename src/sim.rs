//! Lockstep simulation on the simulated clock: the frame engine
//! ([`crate::engine`]) with every task in one executor, as fast as the CPU
//! allows, bit-identical run to run and to a real-time run that missed no
//! deadline (the same per-tick code runs in both).
//!
//! Frame k: plants sample at t_k; the leader publishes q_0, q̇_0 and commands
//! its arm; agents run in topological order (the pinned root first), each
//! with its in-neighbours' slots of the tick its exchange policy names;
//! plants hold the commands over [t_k, t_{k+1}).

use std::cell::RefCell;
use std::io;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

use armada_runtime::{GapClock, NoStamps, SimClock};

use crate::dataflow::DataFlow;
use crate::engine::{self, FrameError, Frames, Hardware, Sink, Tick};
use crate::realtime::placement::Placement;
use crate::record::{Record, Recorder, RowBatch, RowWriter};
use crate::replay::Feed;
use crate::system::{PlantError, System};
use crate::topology::{ExecutorId, Topology, TopologyError};

/// Why a simulation stopped early.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Io(#[from] io::Error),
    #[error(transparent)]
    Plant(#[from] PlantError),
    #[error(transparent)]
    Topology(#[from] TopologyError),
    #[error(transparent)]
    Scenario(#[from] crate::scenario::ScenarioError),
    #[error("frame engine: {0}")]
    Engine(String),
    /// A replay met a recording it cannot follow.
    #[error("replay: {0}")]
    Replay(String),
}

impl From<FrameError> for SimError {
    fn from(e: FrameError) -> Self {
        match e {
            FrameError::Plant(d) => SimError::Plant(d),
            other => SimError::Engine(other.to_string()),
        }
    }
}

/// Progress callback: (ticks done, ticks total).
pub type Progress<'a> = &'a mut dyn FnMut(u64, u64);

/// Every arm's and estimator's state after a lockstep run.
#[derive(Debug, Clone, PartialEq)]
pub struct FinalState {
    /// Per arm (0 = the leader's): q, then q̇.
    pub arms: Vec<(Vec<f64>, Vec<f64>)>,
    /// Per agent: Θ̂, then the estimator's W (column-major).
    pub estimators: Vec<(Vec<f64>, Vec<f64>)>,
}

/// Runs `scenario` for `ticks` frames in lockstep, whatever its dof; records
/// go to `recorder` when given. The one entry that is not generic over the
/// dof: `sim`, `sweep` and the tests call it, so the engine is compiled
/// for every dof once, in this crate.
pub fn simulate_scenario(
    scenario: &crate::scenario::Scenario,
    ticks: u64,
    recorder: Option<&mut Recorder>,
    progress: Option<Progress<'_>>,
) -> Result<FinalState, SimError> {
    struct Simulate<'r, 'p> {
        ticks: u64,
        recorder: Option<&'r mut Recorder>,
        progress: Option<Progress<'p>>,
    }
    impl crate::system::DofVisitor for Simulate<'_, '_> {
        type Output = Result<FinalState, SimError>;

        fn visit<const N: usize>(
            self,
            s: &crate::scenario::Scenario,
        ) -> Result<FinalState, SimError> {
            let mut system = System::<N>::new(s)?;
            system.simulate(self.ticks, self.recorder, self.progress)?;
            let arms = system
                .plants
                .iter()
                .map(|p| {
                    let st = p.arm().state();
                    (st.q.as_slice().to_vec(), st.dq.as_slice().to_vec())
                })
                .collect();
            let estimators = system
                .agents
                .iter()
                .map(|a| {
                    let est = a.controller().estimator();
                    (
                        est.theta().as_slice().to_vec(),
                        est.state().w.as_slice().to_vec(),
                    )
                })
                .collect();
            Ok(FinalState { arms, estimators })
        }
    }
    crate::system::with_dof(
        scenario,
        Simulate {
            ticks,
            recorder,
            progress,
        },
    )
}

/// Where a lockstep run's records go: straight into the recorder (or
/// nowhere). With a [`Pipe`] the recorder joins rows here and a writer
/// thread formats them. The first write error is kept; the run then stops.
struct LockstepSink<'a> {
    enabled: bool,
    /// Whether the recorder keeps the data flow (else no Flow records).
    flows: bool,
    recorder: RefCell<Option<&'a mut Recorder>>,
    error: RefCell<Option<io::Error>>,
    pipe: Option<Pipe<'a>>,
}

impl Sink for LockstepSink<'_> {
    fn enabled(&self) -> bool {
        self.enabled
    }

    fn flows(&self) -> bool {
        self.flows
    }

    fn record(&self, r: Record) {
        if let Some(rec) = self.recorder.borrow_mut().as_deref_mut()
            && let Err(e) = rec.push(r)
        {
            self.error.borrow_mut().get_or_insert(e);
        }
    }
}

impl LockstepSink<'_> {
    /// After frame `k`: hands the rows of the last [`BATCH_TICKS`] ticks to
    /// the writer thread.
    #[inline]
    fn end_of_tick(&self, k: u64) {
        if k % BATCH_TICKS == BATCH_TICKS - 1 {
            self.flush();
        }
    }

    /// Hands the rows kept so far to the writer thread, if there is one.
    fn flush(&self) {
        if let Some(p) = &self.pipe
            && let Some(rec) = self.recorder.borrow_mut().as_deref_mut()
        {
            p.send(rec);
        }
    }

    /// The first write error so far, taken.
    #[inline]
    fn take_error(&self) -> Option<io::Error> {
        self.error
            .borrow_mut()
            .take()
            .or_else(|| self.pipe.as_ref().and_then(Pipe::error))
    }
}

/// Ticks of rows handed to the writer thread at a time.
const BATCH_TICKS: u64 = 64;
/// Batches in flight between the two threads.
const BATCHES: usize = 8;

/// Rows for a writer thread that formats and writes them on another core
/// while the frames go on. The recorder joins the records into rows and
/// keeps the metrics on the frames' thread, as on the direct path, so the
/// files are the same byte for byte. Batches are recycled: after the first
/// [`BATCHES`] nothing is allocated.
struct Pipe<'a> {
    full: crossbeam::channel::Sender<RowBatch>,
    empty: crossbeam::channel::Receiver<RowBatch>,
    failed: &'a AtomicBool,
    error: &'a Mutex<Option<io::Error>>,
}

impl Pipe<'_> {
    /// Hands the rows `rec` kept to the writer.
    fn send(&self, rec: &mut Recorder) {
        if rec.rows_kept() == 0 {
            return;
        }
        let full = rec.swap_rows(self.empty.try_recv().unwrap_or_default());
        // The writer ends only when this side hangs up or a write failed
        // (then `failed` is set and the run stops).
        let _ = self.full.send(full);
    }

    /// The writer's error, once it failed.
    fn error(&self) -> Option<io::Error> {
        if !self.failed.load(Ordering::Relaxed) {
            return None;
        }
        let e = self.error.lock().map(|mut e| e.take()).unwrap_or(None);
        Some(e.unwrap_or_else(|| io::Error::other("the recorder's thread failed")))
    }
}

/// The writer thread of a [`Pipe`]: writes every batch in order and sends
/// it back empty; on the first write error it keeps the error, raises
/// `failed` and stops.
fn write_batches(
    rows: &mut RowWriter,
    full: crossbeam::channel::Receiver<RowBatch>,
    empty: crossbeam::channel::Sender<RowBatch>,
    failed: &AtomicBool,
    error: &Mutex<Option<io::Error>>,
) {
    for mut batch in full {
        if let Err(e) = rows.write(&batch) {
            if let Ok(mut slot) = error.lock() {
                slot.get_or_insert(e);
            }
            failed.store(true, Ordering::Relaxed);
            return;
        }
        batch.clear();
        let _ = empty.try_send(batch);
    }
}

impl<const N: usize> System<N> {
    /// Runs `ticks` frames in lockstep; records go to `recorder` when given.
    pub fn simulate(
        &mut self,
        ticks: u64,
        recorder: Option<&mut Recorder>,
        progress: Option<Progress<'_>>,
    ) -> Result<(), SimError> {
        self.lockstep(ticks, recorder, progress, None)
    }

    /// Runs the frames a recorded data flow covers in lockstep, following it
    /// ([`crate::replay`]); records go to `recorder`.
    pub fn replay(&mut self, flow: DataFlow, recorder: &mut Recorder) -> Result<(), SimError> {
        let feed = Feed::new(flow, self.agents.len() + 1);
        self.replay_feed(feed, recorder)
    }

    /// [`System::replay`] of `feed` (e.g. with a deployment's restarts,
    /// [`Feed::with_restarts`]).
    pub fn replay_feed(&mut self, feed: Feed, recorder: &mut Recorder) -> Result<(), SimError> {
        let ticks = feed.ticks();
        self.lockstep(ticks, Some(recorder), None, Some((feed, None)))
    }

    /// [`System::replay`] of a HIL run: `feed` from its processes' data
    /// flows, the plants' samples read through `hardware`'s sensors.
    pub fn replay_hil(
        &mut self,
        feed: Feed,
        hardware: Hardware<N>,
        recorder: &mut Recorder,
    ) -> Result<(), SimError> {
        let ticks = feed.ticks();
        self.lockstep(ticks, Some(recorder), None, Some((feed, Some(hardware))))
    }

    fn lockstep(
        &mut self,
        ticks: u64,
        recorder: Option<&mut Recorder>,
        progress: Option<Progress<'_>>,
        follow: Option<(Feed, Option<Hardware<N>>)>,
    ) -> Result<(), SimError> {
        let pipe = recorder
            .as_deref()
            .is_some_and(|r| r.writes_rows() && parallel());
        self.lockstep_as(ticks, recorder, progress, follow, pipe)
    }

    /// [`System::lockstep`], with the rows written on a second thread when
    /// `pipe` (the files are the same either way).
    fn lockstep_as(
        &mut self,
        ticks: u64,
        recorder: Option<&mut Recorder>,
        progress: Option<Progress<'_>>,
        follow: Option<(Feed, Option<Hardware<N>>)>,
        pipe: bool,
    ) -> Result<(), SimError> {
        let n = self.agents.len() as u32;
        let pinned: Vec<bool> = self.agents.iter().map(|a| a.pinned()).collect();
        let neighbours: Vec<Vec<u32>> = self
            .agents
            .iter()
            .map(|a| a.neighbours().to_vec())
            .collect();
        // With L+B upper triangular, agent N first.
        let placement = Placement::single(n, (1..=n).rev());
        let topo = Topology::from_graph(self.exchange, &pinned, &neighbours, &placement)?;
        let mut frames = engine::build(self, &topo, ExecutorId(0), None)?;
        if let Some((feed, hardware)) = follow {
            frames.follow(feed);
            if let Some(h) = hardware {
                frames.emulate_hardware(h);
            }
        }
        let flows = recorder.as_deref().is_some_and(Recorder::keeps_flow);
        let mut recorder = recorder;
        let rows = recorder
            .as_deref_mut()
            .filter(|_| pipe)
            .and_then(Recorder::take_row_writer);
        let result = match rows {
            Some(mut rows) => {
                let (failed, error) = (AtomicBool::new(false), Mutex::new(None));
                let (full_tx, full_rx) = crossbeam::channel::bounded(BATCHES);
                let (empty_tx, empty_rx) = crossbeam::channel::bounded(BATCHES);
                let result = std::thread::scope(|scope| {
                    let writer = std::thread::Builder::new()
                        .name("armada-sim-writer".into())
                        .spawn_scoped(scope, || {
                            write_batches(&mut rows, full_rx, empty_tx, &failed, &error)
                        })?;
                    let sink = LockstepSink {
                        enabled: true,
                        flows,
                        recorder: RefCell::new(recorder.as_deref_mut()),
                        error: RefCell::new(None),
                        pipe: Some(Pipe {
                            full: full_tx,
                            empty: empty_rx,
                            failed: &failed,
                            error: &error,
                        }),
                    };
                    let result = run_frames(&mut frames, self, &sink, ticks, progress);
                    sink.flush();
                    let late = sink.take_error();
                    drop(sink);
                    let late = match writer.join() {
                        Ok(()) => late.or_else(|| {
                            failed.load(Ordering::Relaxed).then(|| {
                                let e = error.lock().map(|mut e| e.take()).unwrap_or(None);
                                e.unwrap_or_else(|| {
                                    io::Error::other("the recorder's thread failed")
                                })
                            })
                        }),
                        Err(_) => Some(io::Error::other("the recorder's thread panicked")),
                    };
                    match (result, late) {
                        (Ok(()), Some(e)) => Err(e.into()),
                        (r, _) => r,
                    }
                });
                if let Some(rec) = recorder {
                    rec.restore_row_writer(rows);
                }
                result
            }
            None => {
                let sink = LockstepSink {
                    enabled: recorder.is_some(),
                    flows,
                    recorder: RefCell::new(recorder),
                    error: RefCell::new(None),
                    pipe: None,
                };
                run_frames(&mut frames, self, &sink, ticks, progress)
            }
        };
        frames.restore_into(self);
        result
    }
}

/// Whether a second thread has a CPU to run on.
fn parallel() -> bool {
    std::thread::available_parallelism().is_ok_and(|n| n.get() > 1)
}

/// Frames `0..ticks` of `frames` on the simulated clock, records into
/// `sink`.
fn run_frames<const N: usize>(
    frames: &mut Frames<N>,
    system: &mut System<N>,
    sink: &LockstepSink<'_>,
    ticks: u64,
    mut progress: Option<Progress<'_>>,
) -> Result<(), SimError> {
    let clock = SimClock::new(0);
    let gc = GapClock::since(&clock, 0);
    let mut held_inputs = 0;
    let mut stamps = NoStamps;
    for k in 0..ticks {
        let mut t = Tick {
            k,
            gc: &gc,
            inject: None,
            records: sink,
            held_inputs: &mut held_inputs,
            inputs_until: None,
        };
        frames
            .sample_phase(&mut stamps, &t)
            .map_err(FrameError::from)
            .and_then(|()| {
                frames
                    .control_phase(&mut stamps, &mut t, system)
                    .map_err(FrameError::from)
            })
            .and_then(|()| frames.command_phase(&mut stamps, &mut t))?;
        sink.end_of_tick(k);
        if let Some(e) = sink.take_error() {
            return Err(e.into());
        }
        if let Some(why) = frames.feed_mut().and_then(Feed::take_error) {
            return Err(SimError::Replay(why));
        }
        if let Some(p) = progress.as_mut()
            && (k % 1000 == 999 || k + 1 == ticks)
        {
            p(k + 1, ticks);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::io::{self, Write};
    use std::sync::{Arc, Mutex};

    use super::*;
    use crate::scenario::Scenario;

    /// `trajectory.csv` in memory; fails every write after `limit` bytes.
    #[derive(Clone)]
    struct Buffer {
        bytes: Arc<Mutex<Vec<u8>>>,
        limit: usize,
    }

    impl Buffer {
        fn new(limit: usize) -> Self {
            Self {
                bytes: Arc::default(),
                limit,
            }
        }
        fn take(&self) -> Vec<u8> {
            std::mem::take(&mut *self.bytes.lock().expect("buffer"))
        }
    }

    impl Write for Buffer {
        fn write(&mut self, b: &[u8]) -> io::Result<usize> {
            let mut bytes = self.bytes.lock().expect("buffer");
            if bytes.len() + b.len() > self.limit {
                return Err(io::Error::other("disk full"));
            }
            bytes.extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    fn simulate(s: &Scenario, out: &Buffer, pipe: bool) -> (Result<(), SimError>, String) {
        let mut system = System::<2>::new(s).expect("system");
        let mut rec = Recorder::new(s, Some(Box::new(out.clone()))).expect("recorder");
        let result = system.lockstep_as(s.ticks(), Some(&mut rec), None, None, pipe);
        let summary = result
            .is_ok()
            .then(|| rec.finish(s).expect("summary"))
            .map(|m| serde_json::to_string(&m).expect("json"))
            .unwrap_or_default();
        (result, summary)
    }

    #[test]
    fn rows_written_on_a_second_thread_are_the_same_bytes() {
        // 1.3 s: several batches and a partial last one.
        let s = Scenario::from_toml(
            &crate::scenario::PAPER_TOML.replace("duration_s = 5.0", "duration_s = 1.3"),
        )
        .expect("scenario");
        assert_eq!(s.ticks(), 1300);
        let (a, b) = (Buffer::new(usize::MAX), Buffer::new(usize::MAX));
        let (ra, sa) = simulate(&s, &a, false);
        let (rb, sb) = simulate(&s, &b, true);
        assert!(ra.is_ok() && rb.is_ok(), "{ra:?} {rb:?}");
        let (a, b) = (a.take(), b.take());
        assert_eq!(a.iter().filter(|&&c| c == b'\n').count(), 1301);
        assert!(a == b, "the trajectories differ");
        assert_eq!(sa, sb);
    }

    #[test]
    fn a_failing_trajectory_writer_stops_the_run_with_its_error() {
        let s = Scenario::paper();
        for pipe in [false, true] {
            let out = Buffer::new(200_000);
            let (r, _) = simulate(&s, &out, pipe);
            match r {
                Err(SimError::Io(e)) => assert_eq!(e.to_string(), "disk full", "pipe {pipe}"),
                other => panic!("pipe {pipe}: {other:?}"),
            }
        }
    }
}
