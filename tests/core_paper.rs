//! Closed-loop runs of the paper's Section VII example (in process): the
//! team tracks the leader within a second and the estimator identifies the
//! link masses, with the paper's SIGN and with the boundary layer sat_r.

mod common;

use armada::scenario::{PAPER_TOML, Scenario};
use armada::summary::Summary;

fn assert_tracks_and_identifies(label: &str, s: &Summary) {
    common::print_summary(label, s);
    assert_eq!(s.ticks, 5000, "{label}: 5 s at 1 kHz");
    assert_eq!(s.agents.len(), 2, "{label}");
    for a in &s.agents {
        let settle = a.track_settle_1e2;
        assert!(
            settle.is_some_and(|t| t < 1.0),
            "{label}: agent {} track_settle_1e2 = {settle:?}, want < 1.0 s",
            a.id
        );
        let mass = a.mass_settle_s_2pct;
        assert!(
            mass.is_some_and(|t| t < 1.5),
            "{label}: agent {} mass_settle_s_2pct = {mass:?}, want < 1.5 s",
            a.id
        );
        assert_eq!(a.final_mass_error_pct.len(), 2, "{label}");
        for (j, e) in a.final_mass_error_pct.iter().enumerate() {
            assert!(
                *e < 1.0,
                "{label}: agent {} final mass error of link {} = {e} %, want < 1 %",
                a.id,
                j + 1
            );
        }
        assert!(
            a.final_tracking_error_rad < 1e-2,
            "{label}: agent {} final tracking error {}",
            a.id,
            a.final_tracking_error_rad
        );
    }
}

#[test]
fn paper_sign_tracks_within_1s_and_identifies_masses_within_1_5s() {
    let scenario = common::parse(PAPER_TOML);
    assert_eq!(scenario.sign_mode, armada_agents::SignMode::Sign);
    let run = common::run(&scenario, false);
    assert_eq!(run.summary.sign_mode, "sign");
    assert_tracks_and_identifies("paper/sign", &run.summary);
}

#[test]
fn paper_sat_r_tracks_identifies_and_keeps_ripple_below_2nm() {
    let text = common::replace_once(
        PAPER_TOML,
        "sign_mode = \"sign\"",
        "sign_mode = \"sat_r\"\ndelta = 0.01",
    );
    let scenario = common::parse(&text);
    assert_eq!(
        scenario.sign_mode,
        armada_agents::SignMode::SatR { delta: 0.01 }
    );
    let run = common::run(&scenario, false);
    assert_tracks_and_identifies("paper/sat_r(0.01)", &run.summary);
    for a in &run.summary.agents {
        for (j, r) in a.ripple_rms_nm.iter().enumerate() {
            assert!(
                r.is_finite() && *r < 2.0,
                "paper/sat_r: agent {} joint {} ripple {r} N·m, want < 2",
                a.id,
                j + 1
            );
        }
    }
}

#[test]
fn the_embedded_safety_limits_never_bind_in_the_paper_example() {
    // The limits sit above the nominal run's torques and torque steps: the
    // run with them is the run without them, bit for bit, and the safety
    // layer counts no saturated, slew-limited or safe-stop tick.
    let paper = Scenario::paper();
    let mut free = paper.clone();
    free.safety.torque_limit = None;
    free.safety.slew_rate = None;
    let (limited, unlimited) = (common::run(&paper, true), common::run(&free, true));
    assert!(!limited.csv.is_empty());
    assert_eq!(
        limited.csv, unlimited.csv,
        "the limits changed the trajectory"
    );
    assert_eq!(limited.final_bits, unlimited.final_bits);
    let safety = limited.summary.safety.as_ref().expect("safety section");
    for p in &safety.plants {
        let cut: u64 = p.saturated_ticks.iter().chain(&p.slew_limited_ticks).sum();
        assert_eq!(
            (cut, p.safe_stop_ticks, p.refused_commands),
            (0, 0, 0),
            "plant {}",
            p.arm
        );
    }
    assert!(safety.agents.iter().all(|a| a.frozen_ticks == 0));
    assert!(safety.events.is_empty(), "{:?}", safety.events);
}

#[test]
fn the_paper_example_uses_one_switching_gain_per_agent_and_per_joint_gains_still_work() {
    // Eq. (42) and (46): K = diag(k_1, k_2), k_1 = 60 and k_2 = 30 N·m.
    let paper = common::parse(PAPER_TOML);
    let k: Vec<&[f64]> = paper.agents.iter().map(|a| &a.gains.k[..]).collect();
    assert_eq!(k, [&[60.0, 60.0][..], &[30.0, 30.0][..]]);

    // Armada's generalisation: a gain per joint, as a default for every
    // agent or per agent.
    let per_joint = common::replace_once(
        &common::replace_once(PAPER_TOML, "gains = { k = 60.0 }\n", ""),
        "gains = { k = 30.0 }\n",
        "gains = { k = [45.0, 35.0] }\n",
    );
    let per_joint = common::replace_once(&per_joint, "eta = 1.0", "eta = 1.0\nk = [60.0, 30.0]");
    let scenario = common::parse(&per_joint);
    let k: Vec<&[f64]> = scenario.agents.iter().map(|a| &a.gains.k[..]).collect();
    assert_eq!(k, [&[60.0, 30.0][..], &[45.0, 35.0][..]]);
    let run = common::run(&scenario, false);
    assert_tracks_and_identifies("paper/per-joint k", &run.summary);

    // Without any k the scenario is refused, naming the field.
    let none = common::replace_once(
        &common::replace_once(PAPER_TOML, "gains = { k = 60.0 }\n", ""),
        "gains = { k = 30.0 }\n",
        "",
    );
    let err = Scenario::from_toml(&none).expect_err("no k");
    assert_eq!(err.field_name(), "agents[0].gains.k", "{err}");
}
