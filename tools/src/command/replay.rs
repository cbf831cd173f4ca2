//! `armada replay`: a run re-run offline from its recorded data flow.

use anyhow::{Context, Result, bail};
use armada::replay::replay_dir;

use crate::cli::ReplayArgs;

pub fn run(args: &ReplayArgs) -> Result<()> {
    let out = args.out.clone().unwrap_or_else(|| args.dir.join("replay"));
    let o =
        replay_dir(&args.dir, &out).with_context(|| format!("replaying {}", args.dir.display()))?;
    let r = &o.reproduced;
    println!(
        "replayed {} ticks of {} -> {} ({:.0} bytes of data flow per tick): \
         {} controller ticks without a sample, {} with held inputs, {} plant ticks \
         holding a command, {} in safe stop",
        r.ticks,
        args.dir.display(),
        out.display(),
        o.flow_bytes_per_tick,
        r.not_computed,
        r.held_inputs,
        r.held_commands,
        r.safe_stop_ticks
    );
    if let Some((n, k)) = o.cut_at_drop {
        println!(
            "the run dropped {n} records, the earliest of tick {k}: the replay stops before it"
        );
    }
    if let Some(e) = &o.ended_with {
        println!("the replay ends as the run did: {e}");
    }
    match (&o.difference, o.cut_at_drop) {
        (None, None) => {
            println!("identical: trajectory.csv matches the run's bit for bit");
            Ok(())
        }
        (None, Some((_, k))) => {
            println!(
                "identical up to the drop: trajectory.csv's first {k} rows match the run's bit for bit"
            );
            Ok(())
        }
        (Some(d), _) => bail!("not identical: {d}"),
    }
}
