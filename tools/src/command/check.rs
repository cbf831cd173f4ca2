//! `armada check`: validate and analyse a scenario.

use anyhow::Result;

use super::load_scenario;
use crate::cli::ScenarioArg;

pub fn run(args: &ScenarioArg) -> Result<()> {
    let scenario = load_scenario(args.scenario.as_deref())?;
    print!("{}", armada::check::check(&scenario));
    Ok(())
}
