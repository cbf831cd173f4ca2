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

use armada_runtime::{GapClock, NoStamps, SimClock};

use crate::dataflow::DataFlow;
use crate::engine::{self, FrameError, Hardware, Sink, Tick};
use crate::realtime::placement::Placement;
use crate::record::{Record, Recorder};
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

/// Records straight into the recorder; the first write error is kept.
struct RecorderSink<'r> {
    recorder: RefCell<Option<&'r mut Recorder>>,
    error: RefCell<Option<io::Error>>,
    enabled: bool,
}

impl Sink for RecorderSink<'_> {
    fn enabled(&self) -> bool {
        self.enabled
    }

    fn record(&self, r: Record) {
        if let Some(rec) = self.recorder.borrow_mut().as_deref_mut()
            && let Err(e) = rec.push(r)
        {
            self.error.borrow_mut().get_or_insert(e);
        }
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
        let ticks = flow.ticks;
        let feed = Feed::new(flow, self.agents.len() + 1);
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
        let sink = RecorderSink {
            enabled: recorder.is_some(),
            recorder: RefCell::new(recorder),
            error: RefCell::new(None),
        };
        let clock = SimClock::new(0);
        let gc = GapClock::since(&clock, 0);
        let mut held_inputs = 0;
        let mut stamps = NoStamps;
        let mut progress = progress;
        let mut result = Ok(());
        for k in 0..ticks {
            let mut t = Tick {
                k,
                gc: &gc,
                inject: None,
                records: &sink,
                held_inputs: &mut held_inputs,
                inputs_until: None,
            };
            let step = frames
                .sample_phase(&mut stamps, &t)
                .map_err(FrameError::from)
                .and_then(|()| {
                    frames
                        .control_phase(&mut stamps, &mut t, self)
                        .map_err(FrameError::from)
                })
                .and_then(|()| frames.command_phase(&mut stamps, &mut t));
            if let Err(e) = step {
                result = Err(e.into());
                break;
            }
            if let Some(e) = sink.error.borrow_mut().take() {
                result = Err(e.into());
                break;
            }
            if let Some(why) = frames.feed_mut().and_then(Feed::take_error) {
                result = Err(SimError::Replay(why));
                break;
            }
            if let Some(p) = progress.as_mut()
                && (k % 1000 == 999 || k + 1 == ticks)
            {
                p(k + 1, ticks);
            }
        }
        frames.restore_into(self);
        result
    }
}
