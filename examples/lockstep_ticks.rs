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
//! `io::sink()`. Without a file, the embedded paper scenario.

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
    let text = match args.next() {
        Some(path) => std::fs::read_to_string(path)?,
        None => PAPER_TOML.to_owned(),
    };
    let s = Scenario::from_toml(&text)?;
    if s.dof != 2 {
        return Err(format!("dof = {}: this program runs 2-joint scenarios", s.dof).into());
    }
    let mut system = System::<2>::new(&s)?;
    let mut rec = record
        .then(|| Recorder::new(&s, Some(Box::new(std::io::sink()))))
        .transpose()?;
    system.simulate(s.ticks(), rec.as_mut(), None)?;
    println!("{} ticks", s.ticks());
    Ok(())
}
