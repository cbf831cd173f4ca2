//! Bad scenarios are refused by both `armada check` and `armada sim` with a
//! non-zero exit, no panic, and an error that names the field or agent at
//! fault; `sim` writes no trajectory for them.

mod common;

use std::ffi::OsStr;

use armada::scenario::PAPER_TOML;

const PAPER_GRAPH: &str = "adjacency = [[0.0, 1.0], [0.0, 0.0]]\npinning = [0.0, 1.0]";

/// Writes `text` to a temp file, runs `armada check` and `armada sim` on it
/// and checks both fail cleanly with every `needles` entry in stderr.
fn refused(label: &str, text: &str, needles: &[&str]) {
    // The modified text must still differ from the paper scenario.
    assert_ne!(text, PAPER_TOML, "{label}: the edit did not apply");
    let dir = common::temp_dir(label);
    let file = dir.join(format!("{label}.toml"));
    std::fs::write(&file, text).expect("write scenario");
    let out = dir.join("out");
    let runs: [(&str, Vec<&OsStr>); 2] = [
        ("check", vec![OsStr::new("check"), file.as_os_str()]),
        (
            "sim",
            vec![
                OsStr::new("sim"),
                file.as_os_str(),
                OsStr::new("--duration"),
                OsStr::new("0.01"),
                OsStr::new("--out"),
                out.as_os_str(),
            ],
        ),
    ];
    for (verb, args) in runs {
        let o = common::armada(&dir, &args);
        let stderr = String::from_utf8_lossy(&o.stderr);
        println!("{label} / armada {verb}: {}\n{stderr}", o.status);
        assert!(
            !o.status.success(),
            "{label}: armada {verb} accepted the scenario"
        );
        assert!(o.status.code().is_some(), "{label}: killed by a signal");
        assert!(
            !stderr.contains("panicked"),
            "{label}: armada {verb} panicked:\n{stderr}"
        );
        assert!(
            stderr.contains("armada: error:"),
            "{label}: armada {verb}: no error line:\n{stderr}"
        );
        for n in needles {
            assert!(
                stderr.contains(n),
                "{label}: armada {verb}: stderr does not name {n:?}:\n{stderr}"
            );
        }
    }
    assert!(
        !out.join("trajectory.csv").exists(),
        "{label}: sim wrote a trajectory for a refused scenario"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn paper_with(from: &str, to: &str) -> String {
    common::replace_once(PAPER_TOML, from, to)
}

#[test]
fn cycle_is_refused_naming_its_agents() {
    let text = paper_with(
        PAPER_GRAPH,
        "adjacency = [[0.0, 1.0], [1.0, 0.0]]\npinning = [0.0, 1.0]",
    );
    refused("cycle", &text, &["`graph`", "cycle through agents [1, 2]"]);
}

#[test]
fn agent_unreachable_from_the_leader_is_refused_naming_it() {
    // Nobody listens to anybody; only agent 2 is pinned.
    let text = paper_with(
        PAPER_GRAPH,
        "adjacency = [[0.0, 0.0], [0.0, 0.0]]\npinning = [0.0, 1.0]",
    );
    refused(
        "unreachable",
        &text,
        &["`graph`", "agent 1 cannot be reached from the leader"],
    );
}

#[test]
fn numbering_with_non_triangular_l_plus_b_is_refused_naming_the_edge() {
    // Agent 2 listens to agent 1, agent 1 pinned: a valid tree, wrong numbering.
    let text = paper_with(
        PAPER_GRAPH,
        "adjacency = [[0.0, 0.0], [1.0, 0.0]]\npinning = [1.0, 0.0]",
    );
    refused(
        "non-triangular",
        &text,
        &["agent 2 listens to agent 1", "upper triangular"],
    );
}

#[test]
fn nan_mass_is_refused_naming_the_entry() {
    let text = paper_with("masses = [1.0, 1.35]", "masses = [nan, 1.35]");
    refused("nan-mass", &text, &["agents[0].masses[0]", "NaN"]);
}

#[test]
fn negative_mass_is_refused_naming_the_entry() {
    let text = paper_with("masses = [0.5, 1.0]", "masses = [0.5, -1.0]");
    refused("negative-mass", &text, &["agents[1].masses[1]", "-1"]);
}

#[test]
fn gain_vector_of_wrong_length_is_refused_naming_the_gain() {
    let text = paper_with("lambda = 10.0", "lambda = [10.0]");
    refused(
        "lambda-length",
        &text,
        &["gains.lambda", "has 1 entries, expected dof = 2"],
    );
}

#[test]
fn unknown_top_level_key_is_refused_naming_it() {
    let text = paper_with("name = \"paper\"", "name = \"paper\"\ncolour = \"red\"");
    refused(
        "unknown-top",
        &text,
        &["unknown field `colour`", "`period_s`"],
    );
}

#[test]
fn unknown_key_in_arm_is_refused_naming_it() {
    let text = paper_with("gravity = 9.81", "gravity = 9.81\ncolour = \"red\"");
    // The expected-fields list shows the key was rejected inside [arm].
    refused(
        "unknown-arm",
        &text,
        &["unknown field `colour`", "`length`, `com`, `inertia`"],
    );
}

#[test]
fn zero_period_is_refused_naming_period_s() {
    let text = paper_with("period_s = 0.001", "period_s = 0.0");
    refused("zero-period", &text, &["`period_s`", "got 0"]);
}

#[test]
fn negative_period_is_refused_naming_period_s() {
    let text = paper_with("period_s = 0.001", "period_s = -0.001");
    refused("negative-period", &text, &["`period_s`", "-0.001"]);
}

#[test]
fn check_accepts_the_paper_scenario_and_prints_its_topological_order() {
    let dir = common::temp_dir("check-paper");
    let file = dir.join("paper.toml");
    std::fs::write(&file, PAPER_TOML).expect("write scenario");
    for args in [
        vec![OsStr::new("check")],
        vec![OsStr::new("check"), file.as_os_str()],
    ] {
        let o = common::armada(&dir, &args);
        let stdout = String::from_utf8_lossy(&o.stdout);
        let stderr = String::from_utf8_lossy(&o.stderr);
        println!("armada {args:?}: {}\n{stdout}{stderr}", o.status);
        assert!(o.status.success(), "{stderr}");
        // Agent 2 is pinned and agent 1 listens to it.
        assert!(stdout.contains("topological order: 2 -> 1"), "{stdout}");
        assert!(stdout.contains("positive definite"), "{stdout}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_placement_estimated_past_its_deadline_is_refused_unless_forced() {
    let dir = common::temp_dir("admission");
    // 64 agents around one pinned hub, one process each: 66 processes on
    // one core cannot deliver their commands within 700 µs.
    let text = common::scenario_text("chain8")
        .replace("kind = \"chain\"", "kind = \"star\"")
        .replace("agents = 8", "agents = 64");
    let file = dir.join("star64.toml");
    std::fs::write(&file, text).expect("write scenario");
    let out = dir.join("out");
    let per_agent = [
        OsStr::new("--placement"),
        OsStr::new("per-agent"),
        OsStr::new("--processes"),
    ];
    let mut check: Vec<&OsStr> = vec![OsStr::new("check"), file.as_os_str()];
    check.extend(per_agent);
    let o = common::armada(&dir, &check);
    let stdout = String::from_utf8_lossy(&o.stdout);
    println!("{stdout}");
    assert!(o.status.success(), "check only warns");
    assert!(stdout.contains("admission"), "{stdout}");
    assert!(
        stdout.contains("warning: placement estimated to deliver its commands"),
        "{stdout}"
    );
    let mut run: Vec<&OsStr> = vec![OsStr::new("run"), file.as_os_str()];
    run.extend(per_agent);
    run.extend([
        OsStr::new("--duration"),
        OsStr::new("1"),
        OsStr::new("--out"),
        out.as_os_str(),
    ]);
    let o = common::armada(&dir, &run);
    let stderr = String::from_utf8_lossy(&o.stderr);
    println!("{stderr}");
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("armada: error: placement estimated"),
        "{stderr}"
    );
    assert!(
        stderr.contains("700 µs deadline") && stderr.contains("--force"),
        "{stderr}"
    );
    assert!(
        !out.join("trajectory.csv").exists(),
        "a refused run started"
    );
    // The default placement of the same team fits.
    let o = common::armada(&dir, &[OsStr::new("check"), file.as_os_str()]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("commands at"), "{stdout}");
    assert!(!stdout.contains("warning: placement estimated"), "{stdout}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn input_loss_not_longer_than_the_staleness_bound_is_refused_naming_both() {
    let text = paper_with(
        "stale_input_ticks = 10",
        "stale_input_ticks = 10\ninput_loss_ms = 8.0",
    );
    refused(
        "input-loss-short",
        &text,
        &[
            "safety.input_loss_ms",
            "8 ticks",
            "safety.stale_input_ticks (10)",
        ],
    );
}

#[test]
fn negative_input_loss_is_refused_naming_it() {
    let text = paper_with(
        "stale_input_ticks = 10",
        "stale_input_ticks = 10\ninput_loss_ms = -5.0",
    );
    refused(
        "input-loss-negative",
        &text,
        &["safety.input_loss_ms", "-5"],
    );
}
