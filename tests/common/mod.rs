//! Helpers shared by the root `core_*` integration tests: scenario texts,
//! in-process runs, a shareable in-memory CSV sink, temp dirs and the
//! `armada` binary (built once per test binary).
#![allow(dead_code)] // each test binary uses a subset

use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

use armada::record::Recorder;
use armada::scenario::Scenario;
use armada::sim::simulate_scenario;
use armada::summary::Summary;

/// The workspace root (the root package's manifest directory).
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The text of `scenarios/<name>.toml`.
pub fn scenario_text(name: &str) -> String {
    let path = root().join("scenarios").join(format!("{name}.toml"));
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// `text` with `from` replaced by `to`; panics when `from` is absent, so a
/// test cannot silently run the unmodified scenario.
pub fn replace_once(text: &str, from: &str, to: &str) -> String {
    assert_eq!(
        text.matches(from).count(),
        1,
        "expected exactly one {from:?} in the scenario text"
    );
    text.replacen(from, to, 1)
}

pub fn parse(text: &str) -> Scenario {
    Scenario::from_toml(text).unwrap_or_else(|e| panic!("scenario rejected: {e}"))
}

/// A `Write + Send` in-memory sink whose bytes stay readable after the
/// recorder that owns the boxed writer is gone.
#[derive(Debug, Clone, Default)]
pub struct SharedBuf(pub Arc<Mutex<Vec<u8>>>);

impl SharedBuf {
    pub fn bytes(&self) -> Vec<u8> {
        self.0.lock().map(|b| b.clone()).unwrap_or_default()
    }
}

impl Write for SharedBuf {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.0
            .lock()
            .map_err(|_| io::Error::other("poisoned"))?
            .extend_from_slice(buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

/// What an in-process run leaves behind.
#[derive(Debug)]
pub struct Run {
    pub summary: Summary,
    /// `trajectory.csv` bytes (empty when not recorded).
    pub csv: Vec<u8>,
    /// Bit patterns of every arm's final (q, q̇) and every agent's final Θ̂.
    pub final_bits: Vec<u64>,
}

/// Runs `scenario` for its whole duration in process, recording metrics
/// and, when `csv` is true, the trajectory.
pub fn run(scenario: &Scenario, csv: bool) -> Run {
    let buf = csv.then(SharedBuf::default);
    let writer = buf.clone().map(|b| Box::new(b) as Box<dyn Write + Send>);
    let mut recorder = Recorder::new(scenario, writer).unwrap_or_else(|e| panic!("recorder: {e}"));
    let end = simulate_scenario(scenario, scenario.ticks(), Some(&mut recorder), None)
        .unwrap_or_else(|e| panic!("simulate: {e}"));
    let summary = recorder
        .finish(scenario)
        .unwrap_or_else(|e| panic!("finish: {e}"));
    let mut final_bits = Vec::new();
    for (q, dq) in &end.arms {
        final_bits.extend(q.iter().chain(dq).map(|x| x.to_bits()));
    }
    for (theta, w) in &end.estimators {
        final_bits.extend(theta.iter().chain(w).map(|x| x.to_bits()));
    }
    Run {
        summary,
        csv: buf.map(|b| b.bytes()).unwrap_or_default(),
        final_bits,
    }
}

/// Prints one line per agent of a summary (visible with `--nocapture`).
pub fn print_summary(label: &str, s: &Summary) {
    println!("{label}: {} ticks", s.ticks);
    for a in &s.agents {
        println!(
            "  agent {}: settle 1e-2 {:?} s, 1e-3 {:?} s, mass 2% {:?} s, final err {:.3e} rad, \
             mass err {:?} %, peak {:?} N·m, ripple {:?} N·m",
            a.id,
            a.track_settle_1e2,
            a.track_settle_1e3,
            a.mass_settle_s_2pct,
            a.final_tracking_error_rad,
            a.final_mass_error_pct,
            a.peak_torque_nm,
            a.ripple_rms_nm
        );
    }
}

/// A fresh, empty directory under the system temp dir, removed with
/// everything in it when the guard is dropped, unless the test is failing:
/// then it is kept for a look and its path is printed.
#[derive(Debug)]
pub struct TempDir(PathBuf);

impl std::ops::Deref for TempDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for TempDir {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<std::ffi::OsStr> for TempDir {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.0.as_os_str()
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("run directory kept: {}", self.0.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// A fresh, empty directory under the system temp dir (see [`TempDir`]).
pub fn temp_dir(label: &str) -> TempDir {
    static COUNTER: AtomicUsize = AtomicUsize::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!("armada-{label}-{}-{n}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    TempDir(dir)
}

/// The `armada` binary of this test binary's profile, built once.
///
/// It is built as `cargo test --workspace` builds it (`--workspace --tests`),
/// so that the dev-dependencies' features are the same and the build after
/// the README's test command is a no-op, not a second build of the tree.
pub fn armada_bin() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        let exe = std::env::current_exe().unwrap_or_else(|e| panic!("current_exe: {e}"));
        // target/<profile>/deps/<test> -> target/<profile>
        let profile_dir = exe
            .parent()
            .and_then(Path::parent)
            .unwrap_or_else(|| panic!("unexpected test binary location {}", exe.display()))
            .to_path_buf();
        let target_dir = profile_dir
            .parent()
            .unwrap_or_else(|| panic!("no target dir above {}", profile_dir.display()));
        let mut cmd = Command::new(env!("CARGO"));
        cmd.current_dir(root())
            .args(["build", "--workspace", "--tests"])
            .arg("--target-dir")
            .arg(target_dir);
        if !cfg!(debug_assertions) {
            cmd.arg("--release");
        }
        let status = cmd
            .status()
            .unwrap_or_else(|e| panic!("spawning cargo build: {e}"));
        assert!(status.success(), "cargo build of armada failed: {status}");
        let bin = profile_dir.join(format!("armada{}", std::env::consts::EXE_SUFFIX));
        assert!(bin.is_file(), "{} missing after build", bin.display());
        bin
    })
}

/// Runs `armada args…` in `cwd` and returns its output.
pub fn armada(cwd: &Path, args: &[&std::ffi::OsStr]) -> Output {
    Command::new(armada_bin())
        .current_dir(cwd)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("spawning armada: {e}"))
}

/// Runs `armada args… --out dir`, asserting success and no panic.
pub fn armada_ok(args: &[&str], dir: &Path) {
    let out = Command::new(armada_bin())
        .args(args)
        .arg("--out")
        .arg(dir)
        .output()
        .unwrap_or_else(|e| panic!("spawning armada: {e}"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "armada {args:?} failed: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

/// `armada replay dir` reproduces the run's whole `trajectory.csv`: every
/// tick, misses, held inputs and safe stops included. Returns its report.
pub fn assert_replays(label: &str, dir: &Path) -> String {
    let out = Command::new(armada_bin())
        .arg("replay")
        .arg(dir)
        .arg("--out")
        .arg(dir.join("replay"))
        .output()
        .expect("spawn armada replay");
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    println!("[{label}] {}", stdout.trim_end());
    assert!(
        out.status.success() && stdout.contains("identical: trajectory.csv matches"),
        "[{label}] replay differs from the run: {stdout}{stderr}"
    );
    stdout.into_owned()
}

/// A run directory's `summary.json`.
pub fn summary_json(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json"))
        .unwrap_or_else(|e| panic!("{}: {e}", dir.join("summary.json").display()));
    serde_json::from_str(&text).expect("summary.json parses")
}

/// A `trajectory.csv` cell as a number; an empty cell (an agent's output
/// before its first computed tick) reads as NaN.
pub fn cell(v: &str) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.parse()
        .unwrap_or_else(|e| panic!("trajectory.csv cell {v:?}: {e}"))
}
