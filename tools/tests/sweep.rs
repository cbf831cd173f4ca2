//! `armada sweep` end to end on the embedded paper scenario: the same seed
//! gives the same `sweep.csv` with any number of jobs, the varied values
//! stay inside their bounds, bad specs are refused naming the spec, and a
//! case that cannot run is a row with its error.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};

/// A fresh, empty directory under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(label: &str) -> Self {
        static COUNTER: AtomicUsize = AtomicUsize::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let dir =
            std::env::temp_dir().join(format!("armada-sweep-{label}-{}-{n}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).expect("create temp dir");
        Self(dir)
    }

    fn join(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.0);
    }
}

/// Runs `armada sweep args… --out out`.
fn sweep(args: &[&str], out: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_armada"))
        .arg("sweep")
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .expect("spawning armada")
}

/// Runs a sweep that must succeed and returns its `sweep.csv`.
fn sweep_ok(args: &[&str], out: &Path) -> String {
    let o = sweep(args, out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "armada sweep {args:?} failed: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    for name in ["sweep.json", "settle.png"] {
        assert!(out.join(name).is_file(), "{name} missing");
    }
    fs::read_to_string(out.join("sweep.csv")).expect("sweep.csv")
}

/// The CSV as (header, rows of cells); the error cell may be quoted.
fn parse(csv: &str) -> (Vec<String>, Vec<Vec<String>>) {
    let mut lines = csv.lines();
    let header: Vec<String> = lines
        .next()
        .expect("header")
        .split(',')
        .map(String::from)
        .collect();
    let rows = lines
        .map(|line| {
            let (fields, error) = match line.find(",\"") {
                Some(at) => (
                    &line[..at],
                    Some(line[at + 2..line.len() - 1].replace("\"\"", "\"")),
                ),
                None => (line, None),
            };
            let mut cells: Vec<String> = fields.split(',').map(String::from).collect();
            cells.extend(error);
            assert_eq!(cells.len(), header.len(), "row {line}");
            cells
        })
        .collect();
    (header, rows)
}

fn column<'a>(header: &[String], rows: &'a [Vec<String>], name: &str) -> Vec<&'a str> {
    let c = header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name} in {header:?}"));
    rows.iter().map(|r| r[c].as_str()).collect()
}

const VARY: [&str; 6] = [
    "--vary",
    "q0=±0.5",
    "--vary",
    "theta0=0.2..3.0",
    "--vary",
    "k=30..90",
];

fn args<'a>(seed: &'a str, jobs: &'a str) -> Vec<&'a str> {
    let mut a = vec![
        "--cases",
        "6",
        "--seed",
        seed,
        "--duration",
        "0.5",
        "--jobs",
        jobs,
    ];
    a.extend(VARY);
    a
}

#[test]
fn one_and_two_jobs_write_the_same_bytes_and_seeds_differ() {
    let dir = TempDir::new("jobs");
    let one = sweep_ok(&args("7", "1"), &dir.join("one"));
    let two = sweep_ok(&args("7", "2"), &dir.join("two"));
    assert_eq!(one, two, "sweep.csv differs between --jobs 1 and --jobs 2");
    let other = sweep_ok(&args("8", "2"), &dir.join("other"));
    let (header, rows) = parse(&one);
    let (_, other_rows) = parse(&other);
    assert_eq!(rows.len(), 6);
    for (a, b) in rows.iter().zip(&other_rows) {
        assert_eq!(a[0], b[0]);
        assert_ne!(a[1..], b[1..], "seeds 7 and 8 gave the same case {}", a[0]);
    }
    assert_eq!(
        column(&header, &rows, "case"),
        ["0", "1", "2", "3", "4", "5"]
    );
    // Every case ran: no error, figures present.
    assert!(column(&header, &rows, "error").iter().all(|e| e.is_empty()));
    assert!(
        column(&header, &rows, "peak_torque_1_1")
            .iter()
            .all(|p| p.parse::<f64>().is_ok_and(|p| p > 0.0))
    );
    let json: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(dir.join("two/sweep.json")).expect("sweep.json"))
            .expect("sweep.json parses");
    assert_eq!(json["cases"], 6);
    assert_eq!(json["jobs"], 2);
    assert_eq!(json["failed"], 0);
}

#[test]
fn varied_values_lie_inside_their_bounds() {
    let dir = TempDir::new("bounds");
    let mut a = args("3", "2");
    a[1] = "20";
    a[5] = "0.05";
    let csv = sweep_ok(&a, &dir.join("out"));
    let (header, rows) = parse(&csv);
    assert_eq!(rows.len(), 20);
    let values = |name: &str| -> Vec<f64> {
        column(&header, &rows, name)
            .iter()
            .map(|v| v.parse().unwrap_or_else(|_| panic!("{name}: {v:?}")))
            .collect()
    };
    // The paper's initial joint angles.
    let q0 = [[-0.5, 1.0], [0.5, 2.0]];
    for (i, agent) in q0.iter().enumerate() {
        for (j, nominal) in agent.iter().enumerate() {
            let v = values(&format!("q0_{}_{}", i + 1, j + 1));
            assert!(
                v.iter().all(|q| (q - nominal).abs() <= 0.5),
                "q0_{}_{}: {v:?}",
                i + 1,
                j + 1
            );
            // They do vary.
            assert!(v.iter().any(|q| (q - v[0]).abs() > 1e-3));
            let t = values(&format!("theta0_{}_{}", i + 1, j + 1));
            assert!(t.iter().all(|t| (0.2..=3.0).contains(t)), "{t:?}");
        }
        let k = values(&format!("k_{}", i + 1));
        assert!(k.iter().all(|k| (30.0..=90.0).contains(k)), "{k:?}");
    }
}

#[test]
fn each_bad_spec_is_refused_naming_it_before_any_run() {
    let dir = TempDir::new("bad");
    let cases: [(&[&str], &str); 10] = [
        (
            &["k=90..30"],
            "--vary \"k=90..30\": lower bound 90 is above upper bound 30",
        ),
        (
            &["mass=1..2"],
            "--vary \"mass=1..2\": unknown quantity \"mass\"",
        ),
        (
            &["theta0=0.2..3x"],
            "--vary \"theta0=0.2..3x\": upper bound \"3x\" is not a number",
        ),
        (
            &["k=-1..3"],
            "--vary \"k=-1..3\": lower bound -1 is negative",
        ),
        (
            &["q0=+--0.5"],
            "--vary \"q0=+--0.5\": amplitude -0.5 is negative",
        ),
        (
            &["theta0=0.2..inf"],
            "--vary \"theta0=0.2..inf\": upper bound inf is not finite",
        ),
        (&["q0=NaN"], "--vary \"q0=NaN\": q0 takes ±A"),
        (&["k=30"], "--vary \"k=30\": k takes LO..HI"),
        (&["theta0"], "--vary \"theta0\": expected NAME=RANGE"),
        (
            &["q0=±1", "q0=+-2"],
            "--vary \"q0=+-2\": q0 is varied twice",
        ),
    ];
    for (k, (specs, needle)) in cases.iter().enumerate() {
        let out = dir.join(&format!("out{k}"));
        let mut a = vec!["--cases", "2", "--seed", "1", "--duration", "0.01"];
        for s in *specs {
            a.extend(["--vary", s]);
        }
        let o = sweep(&a, &out);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{specs:?}: {stderr}");
        assert!(
            stderr.contains(needle),
            "{specs:?}: want {needle:?} in {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(
            !out.exists(),
            "{specs:?}: a refused sweep wrote {}",
            out.display()
        );
    }
}

#[test]
fn a_case_that_cannot_run_is_a_row_with_its_error() {
    let dir = TempDir::new("impossible");
    // Θ̂(0) = 0 is refused by validation (estimates must be > 0).
    let a = [
        "--cases",
        "3",
        "--seed",
        "1",
        "--duration",
        "0.05",
        "--vary",
        "theta0=0..0",
    ];
    let csv = sweep_ok(&a, &dir.join("out"));
    let (header, rows) = parse(&csv);
    assert_eq!(column(&header, &rows, "case"), ["0", "1", "2"]);
    for e in column(&header, &rows, "error") {
        assert!(
            e.contains("agents[0].estimator.theta0[0]") && e.contains("> 0"),
            "{e}"
        );
    }
    assert!(
        column(&header, &rows, "claims")
            .iter()
            .all(|c| *c == "false")
    );
    assert!(
        column(&header, &rows, "track_settle_1")
            .iter()
            .all(|c| c.is_empty())
    );
    let o = sweep(&a, &dir.join("again"));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("failed 3"), "{stdout}");
    assert!(stdout.contains("first failure: case 0"), "{stdout}");
}

#[test]
fn a_case_that_diverges_is_a_row_with_its_error() {
    let dir = TempDir::new("diverges");
    // The paper without its safety layer: nothing bounds the torque of a
    // huge Θ̂(0) and k, and the plants diverge in the first ticks.
    let paper = armada::scenario::PAPER_TOML;
    let at = paper
        .find("[safety]")
        .expect("paper.toml has a [safety] table");
    let file = dir.join("unsafe.toml");
    fs::write(&file, &paper[..at]).expect("write scenario");
    let file = file.to_str().expect("utf-8 temp path");
    let a = [
        file,
        "--cases",
        "2",
        "--seed",
        "1",
        "--duration",
        "0.1",
        "--jobs",
        "2",
        "--vary",
        "theta0=1e12..1e12",
        "--vary",
        "k=1e9..1e9",
    ];
    let (header, rows) = parse(&sweep_ok(&a, &dir.join("out")));
    assert_eq!(rows.len(), 2);
    for e in column(&header, &rows, "error") {
        assert!(e.contains("diverged in tick"), "{e}");
    }
    assert!(
        column(&header, &rows, "claims")
            .iter()
            .all(|c| *c == "false")
    );
}
