//! `armada report DIR`.

use anyhow::Result;

use crate::cli::ReportArgs;

pub fn run(args: &ReportArgs) -> Result<()> {
    let files = crate::report::write_report(&args.dir)?;
    for p in files.paths() {
        println!("{}", p.display());
    }
    Ok(())
}
