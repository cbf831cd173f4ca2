//! Runs the paper scenario's closed loop with nothing but its arithmetic
//! (`benches/bare/mod.rs`: the leader's law, the agents' steps and the
//! arms' RK4, without the frame engine), for exact instruction counts and
//! wall time, and checks that its arms end, bit for bit, where
//! `System::simulate` puts them (the paper's safety limits never bind, so
//! the safety layer changes no torque); it exits non-zero otherwise.
//!
//! ```text
//! cargo build --release --example bare_ticks
//! valgrind --tool=callgrind --toggle-collect='*bare_loop*' target/release/examples/bare_ticks
//! target/release/examples/bare_ticks 40   # the fastest and median of 40 runs
//! ```

#[path = "../benches/bare/mod.rs"]
mod bare;
mod common;

use armada::scenario::{PAPER_TOML, Scenario};
use armada::system::System;
use bare::{Bare, bare_loop};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let runs = common::runs(std::env::args().nth(1))?;
    let s = Scenario::from_toml(PAPER_TOML)?;
    let system = System::<2>::new(&s)?;
    let start = Bare::of(&system)?;
    let mut walls = Vec::with_capacity(runs);
    let mut last = start.clone();
    for _ in 0..runs {
        last = start.clone();
        let t = std::time::Instant::now();
        bare_loop(&mut last, s.ticks());
        walls.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let mut simulated = system.clone();
    simulated.simulate(s.ticks(), None, None)?;
    for (i, ((q, dq), p)) in last.states().zip(&simulated.plants).enumerate() {
        let s = p.arm().state();
        if *q != s.q || *dq != s.dq {
            return Err(format!(
                "arm {i} ends at q = {:?}, dq = {:?}; System::simulate puts it at q = {:?}, dq = {:?}",
                q.as_slice(),
                dq.as_slice(),
                s.q.as_slice(),
                s.dq.as_slice()
            )
            .into());
        }
    }
    println!(
        "{} ticks, every arm's end state that of System::simulate",
        s.ticks()
    );
    common::report(&mut walls);
    Ok(())
}
