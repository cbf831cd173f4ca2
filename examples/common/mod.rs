//! What the timing examples share: the run count argument and the line
//! that reports the fastest and the median run.

/// The number of runs `arg` asks for (1 without it).
pub fn runs(arg: Option<String>) -> Result<usize, String> {
    match arg {
        None => Ok(1),
        Some(n) => n
            .parse()
            .ok()
            .filter(|&n| n > 0)
            .ok_or(format!("runs: `{n}`, expected a positive integer")),
    }
}

/// Prints the fastest and the median of `walls` (ms), for more than one run.
pub fn report(walls: &mut [f64]) {
    let runs = walls.len();
    if runs > 1 {
        walls.sort_by(f64::total_cmp);
        println!(
            "{runs} runs: fastest {:.3} ms, median {:.3} ms",
            walls[0],
            walls[runs / 2]
        );
    }
}
