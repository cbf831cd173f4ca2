//! `armada sim`: lockstep on the simulated clock.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;

use anyhow::Result;
use armada::output;
use armada::record::Recorder;
use armada::summary::Summary;

use super::{load_scenario, print_table, with_duration};
use crate::cli::SimArgs;

pub fn run(args: &SimArgs) -> Result<()> {
    let scenario = with_duration(
        load_scenario(args.scenario.scenario.as_deref())?,
        args.duration,
    )?;
    let dir = args
        .output
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("out/{}-sim", scenario.name)));
    output::create_dir(&dir)?;
    tracing::debug!(scenario = %scenario.name, ticks = scenario.ticks(), dir = %dir.display(), "lockstep simulation");
    let csv = output::trajectory_writer(&dir)?;
    let mut recorder = Recorder::new(&scenario, Some(csv))?;
    let show = std::io::stdout().is_terminal() && scenario.duration > 1.0 && !args.output.json;
    let mut bar = |done: u64, total: u64| {
        let width = 40;
        let filled = (done * width / total.max(1)) as usize;
        print!(
            "\r[{}{}] {done}/{total} ticks",
            "#".repeat(filled),
            " ".repeat(width as usize - filled)
        );
        if done == total {
            println!();
        }
        let _ = std::io::stdout().flush();
    };
    let progress: Option<armada::sim::Progress<'_>> = if show { Some(&mut bar) } else { None };
    armada::sim::simulate_scenario(&scenario, scenario.ticks(), Some(&mut recorder), progress)?;
    let summary = recorder.finish(&scenario)?;
    output::write_summary(&dir, &summary)?;
    if args.output.report {
        crate::report::write_report(&dir)?;
    }
    print_summary(&summary, args.output.json, &dir.display().to_string())
}

/// Prints the table (or JSON) and where the files went.
pub fn print_summary(summary: &Summary, json: bool, dir: &str) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(summary)?);
    } else {
        println!("{} ticks of {:?} -> {dir}", summary.ticks, summary.scenario);
        print_table(summary);
    }
    Ok(())
}
