//! A whole frame of the engine allocates nothing after set-up but
//! iceoryx2's own loan: two executors (plants; leader and agents)
//! exchanging their frames over shared memory, driven tick by tick on one
//! thread, with and without the agents' estimator snapshots in the
//! control frame.

use std::cell::Cell;

use armada::engine::{self, Frames, Sink, Tick};
use armada::messages::{EstimatorSnapshot, Slot};
use armada::realtime::placement::{ExecutorSpec, Placement, TaskRef};
use armada::record::Record;
use armada::scenario::{PAPER_TOML, Scenario};
use armada::system::System;
use armada::topology::{ExecutorId, FrameId, Port, Topology};
use armada_runtime::alloc_count::{CountingAlloc, allocations_in};
use armada_runtime::bus::ipc::IpcBus;
use armada_runtime::{GapClock, NoStamps, SimClock};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

/// Counts the records instead of queueing them.
struct CountingSink(Cell<u64>);

impl Sink for CountingSink {
    fn record(&self, _: Record) {
        self.0.set(self.0.get() + 1);
    }
}

/// 250 frames of the paper scenario on two executors over shared memory:
/// the allocations of the last 200, the records, the held inputs, and
/// the control executor.
fn run_frames(topo: &Topology, bus: &IpcBus) -> (u64, u64, u64, Frames<2>) {
    let s = Scenario::from_toml(PAPER_TOML).expect("paper");
    let system = System::<2>::new(&s).expect("system");
    let mut plants = engine::build(&system, topo, ExecutorId(0), Some(bus)).expect("plants");
    let mut control = engine::build(&system, topo, ExecutorId(1), Some(bus)).expect("control");
    let clock = SimClock::new(0);
    let gc = GapClock::since(&clock, 0);
    let sink = CountingSink(Cell::new(0));
    let mut held = 0u64;
    let mut frame = |k: u64| {
        let mut t = Tick {
            k,
            gc: &gc,
            inject: None,
            records: &sink,
            held_inputs: &mut held,
            inputs_until: None,
        };
        let mut stamps = NoStamps;
        plants.sample_phase(&mut stamps, &t).expect("samples");
        control
            .control_phase(&mut stamps, &mut t, &system)
            .expect("control");
        plants.command_phase(&mut stamps, &mut t).expect("commands");
    };
    for k in 0..50 {
        frame(k);
    }
    let allocations = allocations_in(|| {
        for k in 50..250 {
            frame(k);
        }
    });
    println!(
        "200 frames: {allocations} allocations, {} records, {held} held inputs",
        sink.0.get()
    );
    (allocations, sink.0.get(), held, control)
}

fn paper_topology() -> Topology {
    let s = Scenario::from_toml(PAPER_TOML).expect("paper");
    let placement = Placement {
        executors: vec![
            ExecutorSpec::new("plants", None, (0..=2).map(TaskRef::Plant).collect()),
            ExecutorSpec::new(
                "control",
                None,
                vec![TaskRef::Leader, TaskRef::Agent(2), TaskRef::Agent(1)],
            ),
        ],
    };
    Topology::new(&s, &placement).expect("topology")
}

#[test]
fn a_frame_over_shared_memory_allocates_nothing_after_set_up() {
    let bus = IpcBus::new(&format!("noalloc-{}", std::process::id())).expect("bus");
    let (allocations, records, held, _) = run_frames(&paper_topology(), &bus);
    // Every tick's commands came over shared memory: no input was held.
    assert_eq!(held, 0);
    // 3 plant rows, 2 agent rows and 3 controllers' data flow a tick.
    assert_eq!(records, 250 * 8);
    // iceoryx2 0.10's loan heap-allocates its sample's shared state (a
    // 48-byte Arc) once per loaned sample: one per frame sent, two a tick
    // (before the engine, nine a tick: two per controller and one per
    // plant). Everything else in the frame (validation, the held table,
    // the tasks, the records) allocates nothing.
    assert_eq!(
        allocations,
        2 * 200,
        "allocations beyond one per loaned frame"
    );
}

#[test]
fn estimator_snapshots_ride_in_the_control_frame_at_no_allocation() {
    let topo = paper_topology().with_estimator_snapshots(2);
    let bus = IpcBus::new(&format!("noalloc-snap-{}", std::process::id())).expect("bus");
    let f = FrameId {
        executor: ExecutorId(1),
        port: Port::Control,
    };
    // A supervisor's view of the control frame, opened before the first.
    let mut sub = bus
        .frame_subscriber::<Slot>(&f.service(), &engine::frame_qos(&topo, f))
        .expect("subscriber");
    let (allocations, records, held, control) = run_frames(&topo, &bus);
    assert_eq!(held, 0);
    assert_eq!(records, 250 * 8);
    assert_eq!(allocations, 2 * 200, "the snapshots cost an allocation");
    // The newest frame holds tick 249's state of both agents, bit for bit.
    let mut newest = None;
    while let Some(slots) = sub.receive_with(<[Slot]>::to_vec).expect("receive") {
        newest = Some(slots);
    }
    let slots = newest.expect("frames came");
    assert_eq!(slots.len(), 3 + 2 * EstimatorSnapshot::frame_slots(2));
    for a in control.agents() {
        let at = topo.snapshot_at(a.id).expect("asked for");
        let got = EstimatorSnapshot::from_slots(a.id, 2, &slots[at]).expect("valid");
        let want = EstimatorSnapshot::capture(249, a.id, a.controller().estimator().state());
        assert_eq!((got.tick, got.state::<2>()), (249, want.state::<2>()));
        assert_ne!(got.vectors[0][..2], [0.0, 0.0], "Θ̂ is there");
    }
}
