//! Determinism and the output formats: reruns of `armada sim` write
//! byte-identical `trajectory.csv`, whose header and number formatting
//! follow the spec, next to a `summary.json` with the documented keys; two
//! in-process runs agree bit for bit on every recorded value and state.

mod common;

use std::ffi::OsStr;
use std::path::Path;

use armada::scenario::PAPER_TOML;

/// The header the spec prescribes, built independently of the library.
fn expected_header(agents: usize, dof: usize) -> Vec<String> {
    let mut h = vec!["t".to_string()];
    for i in 0..=agents {
        for j in 1..=dof {
            h.extend([
                format!("q{i}_{j}"),
                format!("dq{i}_{j}"),
                format!("tau{i}_{j}"),
            ]);
        }
    }
    for i in 1..=agents {
        for j in 1..=dof {
            h.extend([
                format!("tauc{i}_{j}"),
                format!("theta{i}_{j}"),
                format!("eA{i}_{j}"),
            ]);
        }
    }
    for i in 1..=agents {
        h.push(format!("held{i}"));
    }
    h
}

fn sim(out: &Path) -> std::process::Output {
    let o = common::armada(
        out.parent().unwrap_or(out),
        &[
            OsStr::new("sim"),
            OsStr::new("--duration"),
            OsStr::new("2"),
            OsStr::new("--out"),
            out.as_os_str(),
            OsStr::new("--json"),
        ],
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.success(),
        "armada sim failed: {}\n{stderr}",
        o.status
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    o
}

/// Every value parses to a finite f64 whose shortest round-trip form is
/// the text itself; returns the parsed rows.
fn parse_rows(csv: &str, columns: usize) -> Vec<Vec<f64>> {
    csv.lines()
        .skip(1)
        .enumerate()
        .map(|(r, line)| {
            let fields: Vec<&str> = line.split(',').collect();
            assert_eq!(fields.len(), columns, "row {r}: {line}");
            fields
                .iter()
                .enumerate()
                .map(|(c, f)| {
                    let v: f64 = f
                        .parse()
                        .unwrap_or_else(|e| panic!("row {r} column {c}: {f:?}: {e}"));
                    assert!(v.is_finite(), "row {r} column {c}: {f}");
                    assert_eq!(
                        format!("{v}"),
                        *f,
                        "row {r} column {c}: not the shortest round-trip form"
                    );
                    v
                })
                .collect()
        })
        .collect()
}

#[test]
fn sim_reruns_write_byte_identical_trajectories_in_the_spec_format() {
    let base = common::temp_dir("determinism");
    let (a, b) = (base.join("a"), base.join("b"));
    let out_a = sim(&a);
    let out_b = sim(&b);
    let csv_a = std::fs::read(a.join("trajectory.csv")).expect("trajectory a");
    let csv_b = std::fs::read(b.join("trajectory.csv")).expect("trajectory b");
    println!("trajectory.csv: {} bytes", csv_a.len());
    assert!(csv_a == csv_b, "trajectory.csv differs between reruns");
    let sum_a = std::fs::read(a.join("summary.json")).expect("summary a");
    let sum_b = std::fs::read(b.join("summary.json")).expect("summary b");
    assert!(sum_a == sum_b, "summary.json differs between reruns");
    assert_eq!(out_a.stdout, out_b.stdout, "--json stdout differs");

    let text = String::from_utf8(csv_a).expect("utf-8 csv");
    let header: Vec<&str> = text.lines().next().expect("header").split(',').collect();
    let want = expected_header(2, 2);
    assert_eq!(header, want, "trajectory.csv header");
    let rows = parse_rows(&text, want.len());
    assert_eq!(rows.len(), 2000, "2 s at 1 kHz");
    for (k, row) in rows.iter().enumerate() {
        assert_eq!(
            row[0].to_bits(),
            (k as f64 * 0.001).to_bits(),
            "t of row {k}"
        );
    }
    // Tick 0 holds the initial states of scenarios/paper.toml: q1 = (-0.5, 1.0), q2 = (0.5, 2.0).
    let col = |name: &str| want.iter().position(|h| h == name).expect("column");
    assert_eq!(rows[0][col("q1_1")], -0.5);
    assert_eq!(rows[0][col("q1_2")], 1.0);
    assert_eq!(rows[0][col("q2_2")], 2.0);
    assert_eq!(rows[0][col("theta1_1")], 1.5, "Θ̂(0)");

    let summary: serde_json::Value = serde_json::from_slice(&sum_a).expect("summary.json");
    println!("{summary:#}");
    assert_eq!(summary["scenario"], "paper");
    assert_eq!(summary["ticks"], 2000);
    assert_eq!(summary["period_s"], 0.001);
    let agents = summary["agents"].as_array().expect("agents array");
    assert_eq!(agents.len(), 2);
    for (i, a) in agents.iter().enumerate() {
        assert_eq!(a["id"], i + 1);
        for key in [
            "track_settle_s_1e-2",
            "track_settle_s_1e-3",
            "mass_settle_s_2pct",
        ] {
            assert!(
                a.get(key).is_some_and(|v| v.is_number() || v.is_null()),
                "agents[{i}].{key} missing or not a number/null: {a}"
            );
        }
        for key in ["final_mass_error_pct", "peak_torque_nm", "ripple_rms_nm"] {
            let v = a.get(key).and_then(|v| v.as_array());
            assert!(
                v.is_some_and(|v| v.len() == 2 && v.iter().all(|x| x.is_number())),
                "agents[{i}].{key} must be 2 numbers: {a}"
            );
        }
    }
    // The --json stdout is the same summary.
    let stdout: serde_json::Value = serde_json::from_slice(&out_a.stdout).expect("--json stdout");
    assert_eq!(stdout, summary);
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn in_process_reruns_agree_bit_for_bit() {
    let scenario = common::parse(PAPER_TOML);
    let (a, b) = (common::run(&scenario, true), common::run(&scenario, true));
    let columns = expected_header(2, 2).len();
    let bits = |csv: &[u8]| -> Vec<u64> {
        let text = std::str::from_utf8(csv).expect("utf-8");
        parse_rows(text, columns)
            .iter()
            .flatten()
            .map(|v| v.to_bits())
            .collect()
    };
    let (va, vb) = (bits(&a.csv), bits(&b.csv));
    println!(
        "{} recorded values, {} state words",
        va.len(),
        a.final_bits.len()
    );
    assert_eq!(va.len(), 5000 * columns);
    if let Some(i) = va.iter().zip(&vb).position(|(x, y)| x != y) {
        panic!(
            "recorded value {i} (row {}, column {}) differs: {} vs {}",
            i / columns,
            i % columns,
            f64::from_bits(va[i]),
            f64::from_bits(vb[i])
        );
    }
    assert_eq!(a.final_bits, b.final_bits, "final states differ");
    assert_eq!(a.summary, b.summary);
}

#[test]
fn recording_does_not_perturb_the_run() {
    let scenario = common::parse(PAPER_TOML);
    let (with, without) = (common::run(&scenario, true), common::run(&scenario, false));
    assert!(!with.csv.is_empty() && without.csv.is_empty());
    assert_eq!(with.final_bits, without.final_bits);
    assert_eq!(with.summary, without.summary);
}
