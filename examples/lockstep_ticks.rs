//! Runs a scenario's ticks in lockstep once, for exact instruction counts:
//!
//! ```text
//! cargo build --release --example lockstep_ticks
//! valgrind --tool=callgrind --separate-threads=yes --toggle-collect='*lockstep_as*' \
//!     --toggle-collect='*write_batches*' \
//!     target/release/examples/lockstep_ticks [off|csv] [SCENARIO.toml]
//! ```
//!
//! (`System::simulate` is inlined: the ticks run in `lockstep_as`, the
//! CSV writer thread in `write_batches`.)
//!
//! `off` (the default) records nothing; `csv` writes `trajectory.csv` to
//! `io::sink()`. Without a file (or with `paper`), the embedded paper
//! scenario.
//!
//! A third argument runs the ticks that many times, each from the same
//! start, and prints the fastest and the median run's wall time: on a host
//! whose speed changes from second to second, the fastest of many short
//! runs is the figure that least depends on what else the host ran.

mod common;

use armada::record::Recorder;
use armada::scenario::{PAPER_TOML, Scenario};
use armada::system::System;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let record = match args.next().as_deref() {
        None | Some("off") => false,
        Some("csv") => true,
        Some(other) => return Err(format!("recording: `{other}`, expected `off` or `csv`").into()),
    };
    let text = match args.next().as_deref() {
        None | Some("paper") => PAPER_TOML.to_owned(),
        Some(path) => std::fs::read_to_string(path)?,
    };
    let runs = common::runs(args.next())?;
    let s = Scenario::from_toml(&text)?;
    if s.dof != 2 {
        return Err(format!("dof = {}: this program runs 2-joint scenarios", s.dof).into());
    }
    let start = System::<2>::new(&s)?;
    let mut walls = Vec::with_capacity(runs);
    for _ in 0..runs {
        let mut system = start.clone();
        let mut rec = record
            .then(|| Recorder::new(&s, Some(Box::new(std::io::sink()))))
            .transpose()?;
        let t = std::time::Instant::now();
        system.simulate(s.ticks(), rec.as_mut(), None)?;
        walls.push(t.elapsed().as_secs_f64() * 1e3);
    }
    println!("{} ticks", s.ticks());
    common::report(&mut walls);
    Ok(())
}
