//! `armada check`: validate and analyse a scenario, and estimate a placement.

use anyhow::Result;
use armada::admission::Admission;
use armada::realtime::RunConfig;

use super::{load_placement, load_scenario_text};
use crate::cli::CheckArgs;

pub fn run(args: &CheckArgs) -> Result<()> {
    let (scenario, text) = load_scenario_text(args.scenario.scenario.as_deref())?;
    print!("{}", armada::check::check(&scenario));
    let placement = load_placement(args.placement.as_deref(), &scenario)?;
    let cfg = RunConfig::new(scenario, text, std::path::PathBuf::new());
    let a = Admission::estimate(&placement, args.processes, cfg.deadline, cfg.period());
    print!("{a}");
    if let Some(why) = a.refusal() {
        println!("warning: {why}; `armada run` refuses it without --force");
    }
    Ok(())
}
