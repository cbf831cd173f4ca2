//! `--report` on real run directories: the paper's `armada sim --report`
//! and a real-time run with forced misses.

mod common;

use std::path::Path;

fn png_size(path: &Path) -> (u32, u32) {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap_or_else(|e| panic!("{} does not decode as PNG: {e}", path.display()));
    let info = reader.info();
    (info.width, info.height)
}

#[test]
fn sim_report_writes_every_figure_at_1200_by_800() {
    let dir = common::temp_dir("report-sim");
    common::armada_ok(&["sim", "--report"], &dir);
    for name in ["tracking", "estimates", "errors", "torques"] {
        let path = dir.join(format!("{name}.png"));
        assert_eq!(png_size(&path), (1200, 800), "{name}.png");
    }
    // No real-time data, no jitter figure.
    assert!(!dir.join("jitter.png").exists());
    let md = std::fs::read_to_string(dir.join("report.md")).expect("report.md");
    assert!(md.contains("![tracking](tracking.png)"), "{md}");
    assert!(md.contains("| 1 |") && md.contains("| 2 |"), "{md}");
}

/// Only run with the real-time tests' discipline: this spawns a 1 kHz run.
#[test]
fn a_forced_miss_shows_in_jitter_png_and_report_md() {
    let dir = common::temp_dir("report-miss");
    // Agent 1 computes 900 µs longer every 500 ticks: real overruns.
    common::armada_ok(
        &[
            "run",
            "--duration",
            "3",
            "--inject-overrun",
            "agent/1@500+500:900",
            "--report",
        ],
        &dir,
    );
    assert_eq!(png_size(&dir.join("jitter.png")), (1200, 800));
    assert!(dir.join("deadline/agent1-execution.hgrm").is_file());
    let hgrm = std::fs::read_to_string(dir.join("deadline/agent1-execution.hgrm")).expect("hgrm");
    // The injected 900 µs shows in agent 1's execution distribution (µs).
    let max = hgrm
        .lines()
        .filter_map(|l| l.split_whitespace().next()?.parse::<f64>().ok())
        .fold(0.0, f64::max);
    assert!(max >= 900.0, "agent1 execution max {max} µs");
    let md = std::fs::read_to_string(dir.join("report.md")).expect("report.md");
    assert!(md.contains("## Missed deadlines"), "{md}");
    assert!(md.contains("agent/1") && md.contains("overrun"), "{md}");
    assert!(md.contains("![jitter](jitter.png)"), "{md}");
}
