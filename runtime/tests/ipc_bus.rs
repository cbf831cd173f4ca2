//! iceoryx2 bus between threads: ordered delivery and validation.

use std::sync::{Arc, Barrier};
use std::time::Duration;

use armada_runtime::bus::ipc::{IpcBus, cleanup_dead_nodes};
use armada_runtime::bus::{
    BusError, Checked, Expect, Publish, Subscribe, Validate, Violation, ViolationCounts,
};
use armada_runtime::clock::{Clock, MonotonicClock};
use iceoryx2::prelude::ZeroCopySend;

/// A test message: tick, sender and a small state vector.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("armada_runtime::tests::TestState")]
struct TestState {
    tick: u64,
    sender: u32,
    dof: u32,
    q: [f64; 7],
}

impl Validate for TestState {
    fn validate(&self, expect: &Expect) -> Result<(), Violation> {
        if let Some(dof) = expect.dof
            && dof != self.dof
        {
            return Err(Violation::WrongDof {
                expected: dof,
                got: self.dof,
            });
        }
        if self.q.iter().any(|v| !v.is_finite()) {
            return Err(Violation::NonFinite { field: "q" });
        }
        Ok(())
    }
    fn tick(&self) -> u64 {
        self.tick
    }
    fn sender(&self) -> u32 {
        self.sender
    }
}

fn run_id(tag: &str) -> String {
    format!("test-{tag}-{}", std::process::id())
}

/// Lockstep ping-pong: the producer sends tick k and waits for the echo of k
/// before sending k+1, so the test is lossless whatever the scheduler does
/// (a free-running producer overruns a 4-deep buffer when the consumer thread
/// is descheduled, which is the intended overwrite-oldest behaviour).
#[test]
fn thousand_messages_in_order_between_threads() -> Result<(), BusError> {
    let _ = cleanup_dead_nodes()?;
    let run = run_id("order");
    let ready = Arc::new(Barrier::new(2));
    let (run2, ready2) = (run.clone(), Arc::clone(&ready));
    let clock = MonotonicClock::new(Duration::ZERO);
    let timeout = clock.now() + 30_000_000_000; // guard against a hang
    let producer = std::thread::spawn(move || -> Result<u64, BusError> {
        let bus = IpcBus::new(&run2)?;
        let mut publisher = bus.publisher::<TestState>("agent/1/state")?;
        let mut echo = bus.subscriber::<TestState>("agent/2/echo")?;
        ready2.wait(); // both sides' ports exist
        let mut round_trip_max = 0;
        for tick in 0..1000u64 {
            let sent_at = clock.now();
            publisher.publish_with(|m| {
                m.tick = tick;
                m.sender = 1;
                m.dof = 2;
                m.q[0] = tick as f64;
            })?;
            match echo.wait_for(|m| m.tick == tick, timeout, &clock)? {
                Some(m) => assert_eq!(m.sender, 2),
                None => panic!("no echo of tick {tick}"),
            }
            round_trip_max = round_trip_max.max(clock.now() - sent_at);
        }
        Ok(round_trip_max)
    });

    let bus = IpcBus::new(&run)?;
    let mut sub = bus.subscriber::<TestState>("agent/1/state")?;
    let mut echo = bus.publisher::<TestState>("agent/2/echo")?;
    ready.wait();
    for next in 0..1000u64 {
        match sub.wait_for(|m| m.tick >= next, timeout, &clock)? {
            Some(m) => {
                assert_eq!(m.tick, next, "ticks out of order or lost");
                assert_eq!((m.sender, m.q[0]), (1, next as f64));
                echo.publish(&TestState { sender: 2, ..m })?;
            }
            None => panic!("timed out waiting for tick {next}"),
        }
    }
    let max = producer.join().expect("producer panicked")?;
    println!("1000 round trips, max {} µs", max / 1000);
    Ok(())
}

#[test]
fn checked_rejects_and_holds_last_good() -> Result<(), BusError> {
    let run = run_id("checked");
    let bus = IpcBus::new(&run)?;
    let mut publisher = bus.publisher::<TestState>("agent/2/state")?;
    let mut checked = Checked::new(bus.subscriber::<TestState>("agent/2/state")?);
    let good = |tick| TestState {
        tick,
        sender: 2,
        dof: 2,
        q: [0.5; 7],
    };
    let expect = |k| Expect::new(2, k).with_dof(2);

    assert_eq!(checked.recv(&expect(0))?, None, "nothing received yet");

    publisher.publish(&good(5))?;
    let r = checked.recv(&expect(5))?.expect("a value");
    assert!(r.fresh && r.value.tick == 5);

    let mut nan = good(6);
    nan.q[3] = f64::NAN;
    let mut wrong_sender = good(6);
    wrong_sender.sender = 9;
    let mut wrong_dof = good(6);
    wrong_dof.dof = 3;
    let cases = [
        (nan, Violation::NonFinite { field: "q" }),
        (
            wrong_sender,
            Violation::WrongSender {
                expected: 2,
                got: 9,
            },
        ),
        (
            good(3),
            Violation::StaleTick {
                expected_at_least: 6,
                got: 3,
            },
        ),
        (good(5), Violation::RepeatedTick(5)),
        (
            wrong_dof,
            Violation::WrongDof {
                expected: 2,
                got: 3,
            },
        ),
    ];
    for (msg, violation) in cases {
        publisher.publish(&msg)?;
        let r = checked.recv(&expect(6))?.expect("held value");
        assert!(!r.fresh, "{violation} accepted");
        assert_eq!(r.value, good(5), "last good value not held");
        assert_eq!(checked.last_violation(), Some(violation));
    }
    assert_eq!(
        *checked.counts(),
        ViolationCounts {
            wrong_sender: 1,
            stale_tick: 1,
            repeated_tick: 1,
            non_finite: 1,
            wrong_dof: 1,
            other: 0,
            missing: 0,
        }
    );
    assert_eq!(
        Violation::WrongSender {
            expected: 2,
            got: 9
        }
        .to_string(),
        "message from sender 9, expected peer 2"
    );

    // A bounded wait that times out holds the last good value and counts it missing.
    let clock = MonotonicClock::new(Duration::ZERO);
    let until = clock.now() + 200_000;
    let r = checked.wait(&expect(7), until, &clock)?.expect("held");
    assert!(!r.fresh && clock.now() >= until);
    assert_eq!(checked.counts().missing, 1);

    publisher.publish(&good(7))?;
    let r = checked.wait(&expect(7), clock.now() + 1_000_000_000, &clock)?;
    assert_eq!(
        r,
        Some(armada_runtime::bus::Received {
            value: good(7),
            fresh: true
        })
    );
    Ok(())
}

/// A message too old for the tick a receiver waits for is not used for that
/// tick, but if valid it becomes the held value (the freshest news of its
/// sender); an invalid old one is counted.
#[test]
fn wait_exact_holds_a_late_message_without_using_it_for_the_tick() -> Result<(), BusError> {
    let run = run_id("exact");
    let bus = IpcBus::new(&run)?;
    let mut publisher = bus.publisher::<TestState>("agent/2/state")?;
    let mut checked = Checked::new(bus.subscriber::<TestState>("agent/2/state")?);
    let clock = MonotonicClock::new(Duration::from_micros(20));
    let msg = |tick, q| TestState {
        tick,
        sender: 2,
        dof: 2,
        q: [q; 7],
    };
    publisher.publish(&msg(7, 0.7))?;
    let mut bad = msg(8, 0.8);
    bad.q[0] = f64::NAN;
    publisher.publish(&bad)?;
    // Waiting for tick 10: 7 and 8 are too old; nothing of tick 10 comes.
    let until = clock.now() + 200_000;
    let got = checked.wait_exact(&Expect::new(2, 10).with_dof(2), until, &clock)?;
    assert_eq!(got, None);
    assert_eq!(
        checked.last_good().map(|m| m.tick),
        Some(7),
        "the valid late message is held"
    );
    assert_eq!(
        checked.counts().non_finite,
        1,
        "the invalid late message is counted"
    );
    assert_eq!(checked.counts().missing, 1);
    // Held values never go back in time.
    publisher.publish(&msg(6, 0.6))?;
    publisher.publish(&msg(11, 1.1))?;
    let until = clock.now() + 200_000;
    let got = checked.wait_exact(&Expect::new(2, 11).with_dof(2), until, &clock)?;
    assert_eq!(got.map(|m| m.tick), Some(11));
    assert_eq!(checked.last_good().map(|m| m.tick), Some(11));
    Ok(())
}

#[test]
fn take_newest_drains_the_buffer() -> Result<(), BusError> {
    let bus = IpcBus::new(&run_id("newest"))?;
    let mut publisher = bus.publisher::<TestState>("plant/0/measurement")?;
    let mut sub = bus.subscriber::<TestState>("plant/0/measurement")?;
    for tick in 0..10 {
        publisher.publish(&TestState {
            tick,
            ..TestState::default()
        })?;
    }
    assert_eq!(sub.take_newest()?.map(|m| m.tick), Some(9));
    assert_eq!(sub.try_recv()?, None);
    Ok(())
}

#[test]
fn shm_files_are_not_world_writable() -> Result<(), BusError> {
    let run = run_id("perm");
    let bus = IpcBus::new(&run)?;
    let _p = bus.publisher::<TestState>("leader/0/state")?;
    let _s = bus.subscriber::<TestState>("leader/0/state")?;
    let mut seen = 0;
    for entry in std::fs::read_dir("/dev/shm")
        .into_iter()
        .flatten()
        .flatten()
    {
        let name = entry.file_name().to_string_lossy().into_owned();
        if !name.starts_with("iox2") {
            continue;
        }
        if let Ok(meta) = entry.metadata() {
            use std::os::unix::fs::PermissionsExt;
            let mode = meta.permissions().mode() & 0o777;
            println!("{mode:o} /dev/shm/{name}");
            // iceoryx2 creates its global management segment (a 16-byte
            // unique-id counter shared by all users) world-read-writable on
            // purpose (`enable_global_access(true)`, hard-coded); the service
            // segments must be owner-only.
            if !name.ends_with(".global_mgmt") {
                assert_eq!(mode & 0o077, 0, "/dev/shm/{name} is group/world-accessible");
            }
            seen += 1;
        }
    }
    println!("{seen} iceoryx2 files in /dev/shm");
    Ok(())
}
