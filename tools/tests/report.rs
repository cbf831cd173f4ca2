//! `armada_tools::report::write_report` on synthetic run directories.

use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use armada_tools::report::{ReportError, write_report};

/// A fresh empty directory under the system temp dir.
fn fresh_dir(name: &str) -> PathBuf {
    let nanos = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    let dir = std::env::temp_dir().join(format!(
        "armada-report-{name}-{}-{nanos}",
        std::process::id()
    ));
    fs::create_dir_all(&dir).expect("create temp dir");
    dir
}

/// Removes the directory when the test ends, pass or fail.
struct Cleanup(PathBuf);

impl Drop for Cleanup {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.0);
    }
}

const TRUE_MASSES: [[f64; 2]; 2] = [[2.0, 1.2], [2.0, 1.5]];

/// `trajectory.csv` text: `agents` followers converging on a sinusoidal
/// leader, `joints` joints, `rows` ticks of 1 ms.
fn trajectory(rows: usize, agents: usize, joints: usize) -> String {
    let mut header = vec!["t".to_string()];
    for i in 0..=agents {
        for j in 1..=joints {
            header.extend([
                format!("q{i}_{j}"),
                format!("dq{i}_{j}"),
                format!("tau{i}_{j}"),
            ]);
        }
    }
    for i in 1..=agents {
        for j in 1..=joints {
            header.extend([
                format!("tauc{i}_{j}"),
                format!("theta{i}_{j}"),
                format!("eA{i}_{j}"),
            ]);
        }
    }
    let mut text = header.join(",");
    text.push('\n');
    for k in 0..rows {
        let t = k as f64 * 1e-3;
        let mut row = vec![format!("{t:.3}")];
        for i in 0..=agents {
            for j in 1..=joints {
                let (jf, ifl) = (j as f64, i as f64);
                let leader = 0.6 * (std::f64::consts::PI * t + jf).sin();
                let gap = if i == 0 {
                    0.0
                } else {
                    0.4 * ifl * (-(1.5 + 0.3 * ifl) * t).exp()
                };
                let q = leader + gap * (3.0 * t + ifl).cos();
                let dq = 0.6 * std::f64::consts::PI * (std::f64::consts::PI * t + jf).cos();
                let chatter = if (k / 3 + i) % 2 == 0 { 0.3 } else { -0.3 };
                let tau = 5.0 * jf * (std::f64::consts::PI * t).cos() + gap * 20.0 + chatter;
                row.extend([format!("{q:.9}"), format!("{dq:.9}"), format!("{tau:.6}")]);
            }
        }
        for i in 1..=agents {
            for j in 1..=joints {
                let (jf, ifl) = (j as f64, i as f64);
                let decay = (-(1.5 + 0.3 * ifl) * t).exp();
                let truth = TRUE_MASSES
                    .get(i - 1)
                    .and_then(|m| m.get(j - 1))
                    .copied()
                    .unwrap_or(1.0);
                let theta = truth * (1.0 - 0.5 * (-(1.0 + 0.2 * jf) * t).exp());
                let chatter = if (k / 2 + j) % 2 == 0 { 0.5 } else { -0.5 };
                let tauc = 3.0 * jf * (std::f64::consts::PI * t).sin() + chatter * decay;
                let ea = 0.3 * ifl * decay * (2.0 * t + jf).cos();
                row.extend([
                    format!("{tauc:.6}"),
                    format!("{theta:.6}"),
                    format!("{ea:.3e}"),
                ]);
            }
        }
        text.push_str(&row.join(","));
        text.push('\n');
    }
    text
}

/// An HdrHistogram percentile-distribution file of a latency around `base_us`.
fn hgrm(base_us: f64) -> String {
    let mut text = String::from("       Value     Percentile TotalCount 1/(1-Percentile)\n\n");
    let total = 60_000.0;
    let mut p: f64 = 0.0;
    while p < 0.999_99 {
        let inverse = 1.0 / (1.0 - p);
        let value = base_us * (1.0 + 0.3 * inverse.log10().powi(2));
        let _ = writeln!(
            text,
            "{value:12.3} {p:.12} {:10} {inverse:14.2}",
            (p * total) as u64
        );
        p = if p < 0.5 {
            p + 0.1
        } else {
            1.0 - (1.0 - p) * 0.5
        };
    }
    let _ = writeln!(
        text,
        "{:12.3} {:.12} {:10}",
        base_us * 12.0,
        1.0,
        total as u64
    );
    let _ = writeln!(
        text,
        "#[Mean    = {base_us:12.3}, StdDeviation   = {:12.3}]",
        base_us * 0.2
    );
    let _ = writeln!(
        text,
        "#[Max     = {:12.3}, Total count    = {total:12}]",
        base_us * 12.0
    );
    text
}

const SUMMARY: &str = r#"{
  "scenario": "two-arm-test",
  "ticks": 3000,
  "period_s": 0.001,
  "true_masses": [[2.0, 1.2], [2.0, 1.5]],
  "agents": [
    { "id": 1, "track_settle_s_1e-2": 1.234, "track_settle_s_1e-3": 2.5,
      "mass_settle_s_2pct": 2.75, "final_mass_error_pct": [0.5, 1.25],
      "peak_torque_nm": [12.5, 20.25], "ripple_rms_nm": [0.31, 0.29] },
    { "id": 2, "track_settle_s_1e-2": 1.75, "track_settle_s_1e-3": null,
      "mass_settle_s_2pct": null, "final_mass_error_pct": [0.7, 2.5],
      "peak_torque_nm": [13.0, 21.0], "ripple_rms_nm": [0.33, 0.30] }
  ],
  "deadline": {
    "ticks": 3000, "missed": 1, "preempted": 0, "overruns": 2,
    "tasks": {
      "agent1": {
        "wakeup": {"p50_us": 12.0, "p99_us": 30.5, "p999_us": 80.0, "max_us": 144.0},
        "execution": {"p50_us": 4.0, "p99_us": 9.0, "p999_us": 20.0, "max_us": 48.0},
        "completion": {"p50_us": 18.0, "p99_us": 42.0, "p999_us": 95.0, "max_us": 210.0}
      },
      "agent2": {
        "wakeup": {"p50_us": 13.0, "p99_us": 31.0, "p999_us": 82.0, "max_us": 150.0}
      }
    },
    "host_baseline": {"p50_us": 8.0, "p99_us": 20.0, "p999_us": 60.0, "max_us": 96.0}
  },
  "misses": [ {"tick": 1234, "task": "agent2", "class": "wakeup", "lateness_us": 412.5} ]
}"#;

/// A complete run: trajectory, summary, deadline histograms, staleness.
fn full_run(dir: &Path, rows: usize) {
    fs::write(dir.join("trajectory.csv"), trajectory(rows, 2, 2)).expect("write csv");
    fs::write(dir.join("summary.json"), SUMMARY).expect("write summary");
    let deadline = dir.join("deadline");
    fs::create_dir_all(&deadline).expect("deadline dir");
    for (task, base) in [("agent1", 10.0), ("agent2", 11.0)] {
        for (metric, scale) in [
            ("wakeup", 1.0),
            ("input_wait", 0.5),
            ("execution", 0.4),
            ("completion", 1.6),
        ] {
            fs::write(
                deadline.join(format!("{task}-{metric}.hgrm")),
                hgrm(base * scale),
            )
            .expect("write hgrm");
        }
    }
    fs::write(deadline.join("host_baseline-wakeup.hgrm"), hgrm(7.0)).expect("write baseline");
    let mut staleness = String::from("edge,age_ticks,count\n");
    for (edge, counts) in [("2->1", [2900, 80, 15, 5]), ("1->2", [2950, 40, 10, 0])] {
        for (age, count) in counts.iter().enumerate() {
            let _ = writeln!(staleness, "{edge},{age},{count}");
        }
    }
    fs::write(dir.join("staleness.csv"), staleness).expect("write staleness");
}

fn png_size(path: &Path) -> (u32, u32) {
    let file = fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut reader = png::Decoder::new(file)
        .read_info()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut buf = vec![0; reader.output_buffer_size()];
    let frame = reader
        .next_frame(&mut buf)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    (frame.width, frame.height)
}

#[test]
fn full_run_writes_every_figure_as_a_1200_by_800_png() {
    let dir = fresh_dir("full");
    let _cleanup = Cleanup(dir.clone());
    full_run(&dir, 3000);
    let files = write_report(&dir).expect("report");
    let names: Vec<_> = files
        .figures
        .iter()
        .filter_map(|p| p.file_name()?.to_str())
        .collect();
    assert_eq!(
        names,
        [
            "tracking.png",
            "estimates.png",
            "errors.png",
            "torques.png",
            "jitter.png",
            "staleness.png"
        ]
    );
    for path in &files.figures {
        assert_eq!(png_size(path), (1200, 800), "{}", path.display());
    }
    assert!(files.markdown.is_file());
    assert_eq!(files.paths().count(), 7);
}

#[test]
fn report_md_has_the_summary_table_deadlines_miss_and_links() {
    let dir = fresh_dir("markdown");
    let _cleanup = Cleanup(dir.clone());
    full_run(&dir, 500);
    let files = write_report(&dir).expect("report");
    let md = fs::read_to_string(&files.markdown).expect("read report.md");
    assert!(md.starts_with("# Run report: two-arm-test"), "{md}");
    assert!(md.contains(
        "| agent | settle 1e-2 [s] | settle 1e-3 [s] | mass settle 2% [s] \
         | final mass error [%] | peak torque [N·m] | ripple rms [N·m] |"
    ));
    assert!(
        md.contains("| 1 | 1.234 | 2.500 | 2.750 | 0.50, 1.25 | 12.50, 20.25 | 0.310, 0.290 |"),
        "{md}"
    );
    assert!(md.contains("| 2 | 1.750 | — | — |"), "{md}");
    assert!(md.contains("| 3000 | 1 | 0 | 2 |"), "{md}");
    assert!(
        md.contains("| agent1 | wakeup | 12.0 | 30.5 | 80.0 | 144.0 |"),
        "{md}"
    );
    assert!(
        md.contains("| host baseline | wakeup | 8.0 | 20.0 | 60.0 | 96.0 |"),
        "{md}"
    );
    assert!(
        md.contains("- tick 1234: `agent2` (wakeup), 412.5 µs late"),
        "{md}"
    );
    for name in [
        "tracking",
        "estimates",
        "errors",
        "torques",
        "jitter",
        "staleness",
    ] {
        assert!(
            md.contains(&format!("![{name}]({name}.png)")),
            "{name}: {md}"
        );
    }
}

#[test]
fn optional_inputs_absent_leave_their_parts_out() {
    let dir = fresh_dir("minimal");
    let _cleanup = Cleanup(dir.clone());
    fs::write(
        dir.join("trajectory.csv"),
        "t,q0_1,q1_1\n0,0,1\n0.001,0.1,0.5\n",
    )
    .expect("write");
    fs::write(
        dir.join("summary.json"),
        r#"{"scenario": "bare", "agents": []}"#,
    )
    .expect("write");
    let files = write_report(&dir).expect("report");
    let names: Vec<_> = files
        .figures
        .iter()
        .filter_map(|p| p.file_name()?.to_str())
        .collect();
    assert_eq!(names, ["tracking.png", "errors.png"]);
    for path in &files.figures {
        assert_eq!(png_size(path), (1200, 800));
    }
    let md = fs::read_to_string(&files.markdown).expect("read");
    assert!(!md.contains("Deadlines") && !md.contains("Missed"), "{md}");
    assert!(!dir.join("jitter.png").exists());
}

#[test]
fn a_deployments_deadlines_are_a_row_per_host_run() {
    let dir = fresh_dir("deployment");
    let _cleanup = Cleanup(dir.clone());
    fs::write(dir.join("trajectory.csv"), trajectory(50, 2, 2)).expect("write csv");
    fs::write(
        dir.join("summary.json"),
        r#"{"scenario": "split", "agents": [], "deadline": {
             "runs": [
               {"host": "a", "generation": 0,
                "counts": {"ticks": 5000, "missed": 3, "preempted": 3, "overruns": 0, "task_misses": 9}},
               {"host": "b", "generation": 0, "counts": null},
               {"host": "b", "generation": 1,
                "counts": {"ticks": 3300, "missed": 41, "preempted": 40, "overruns": 1, "task_misses": 90}}
             ],
             "runs_counted": 2, "host_ticks": 8300, "host_ticks_missed": 44,
             "host_ticks_preempted": 43, "host_ticks_overrun": 1, "task_misses": 99}}"#,
    )
    .expect("write summary");
    let files = write_report(&dir).expect("report");
    let md = fs::read_to_string(&files.markdown).expect("read report.md");
    assert!(md.contains("## Deadlines, host by host"), "{md}");
    for row in [
        "| a | 0 | 5000 | 3 | 3 | 0 |",
        "| b | 0 | no counts | — | — | — |",
        "| b | 1 | 3300 | 41 | 40 | 1 |",
    ] {
        assert!(md.contains(row), "{row}: {md}");
    }
    // No team-wide row: hosts' misses are not joined with one another.
    assert!(!md.contains("## Deadlines\n"), "{md}");
}

#[test]
fn missing_trajectory_is_named() {
    let dir = fresh_dir("missing");
    let _cleanup = Cleanup(dir.clone());
    let err = write_report(&dir).expect_err("no trajectory");
    assert!(matches!(&err, ReportError::Missing { path } if path.ends_with("trajectory.csv")));
    assert!(err.to_string().contains("trajectory.csv"), "{err}");
}

fn error_for(csv: &str) -> ReportError {
    let dir = fresh_dir("bad");
    let _cleanup = Cleanup(dir.clone());
    fs::write(dir.join("trajectory.csv"), csv).expect("write");
    let err = write_report(&dir).expect_err("bad input");
    assert!(
        !dir.join("report.md").exists(),
        "nothing written on bad input"
    );
    err
}

#[test]
fn short_row_names_its_line_number() {
    let err = error_for("t,q0_1,q1_1\n0,0,1\n0.001,0.1\n");
    assert!(
        matches!(
            err,
            ReportError::RowLength {
                line: 3,
                expected: 3,
                found: 2,
                ..
            }
        ),
        "{err}"
    );
    assert!(
        err.to_string()
            .contains("trajectory.csv:3: expected 3 fields, found 2"),
        "{err}"
    );
}

#[test]
fn non_numeric_cell_names_its_line_and_column() {
    let err = error_for("t,q0_1,q1_1\n0,0,1\n0.001,0.1,abc\n");
    assert!(
        err.to_string()
            .contains("trajectory.csv:3: column 3 (q1_1): `abc` is not a number"),
        "{err}"
    );
}

#[test]
fn header_without_time_or_with_gaps_is_a_bad_header() {
    let err = error_for("q0_1,q1_1\n0,1\n");
    assert!(
        err.to_string().contains("bad header: no `t` column"),
        "{err}"
    );
    let err = error_for("t,q0_1,q0_2,q1_1\n0,0,0,1\n");
    assert!(err.to_string().contains("no `q1_2` column"), "{err}");
}

#[test]
fn bad_summary_and_hgrm_are_named() {
    let dir = fresh_dir("badjson");
    let _cleanup = Cleanup(dir.clone());
    fs::write(dir.join("trajectory.csv"), "t,q0_1,q1_1\n0,0,1\n").expect("write");
    fs::write(dir.join("summary.json"), r#"{"ticks": "many"}"#).expect("write");
    let err = write_report(&dir).expect_err("bad json");
    assert!(err.to_string().contains("summary.json"), "{err}");

    fs::write(dir.join("summary.json"), "{}").expect("write");
    fs::create_dir_all(dir.join("deadline")).expect("mkdir");
    fs::write(
        dir.join("deadline/a-wakeup.hgrm"),
        "Value Percentile\n1.0 0.5\nzz 0.9\n",
    )
    .expect("write");
    let err = write_report(&dir).expect_err("bad hgrm");
    assert!(
        err.to_string().contains("a-wakeup.hgrm:3: value `zz`"),
        "{err}"
    );
}

/// 60 s at 1 kHz with 2 agents × 3 joints (46 columns); prints the time taken. Run with
/// `cargo test --release -p armada-tools --test report -- --ignored --nocapture`.
/// Set `ARMADA_REPORT_KEEP` to keep the directory for a look at the pictures.
#[test]
#[ignore = "timing of a 60 000-row run; run by hand in release"]
fn large_run_timing() {
    let dir = fresh_dir("large");
    let keep = std::env::var_os("ARMADA_REPORT_KEEP").is_some();
    let _cleanup = (!keep).then(|| Cleanup(dir.clone()));
    full_run(&dir, 10);
    fs::write(dir.join("trajectory.csv"), trajectory(60_000, 2, 3)).expect("write");
    let start = Instant::now();
    let files = write_report(&dir).expect("report");
    println!(
        "report of 60 000 rows in {:?}: {}",
        start.elapsed(),
        dir.display()
    );
    assert_eq!(files.figures.len(), 6);
}
