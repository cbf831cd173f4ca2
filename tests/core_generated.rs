//! Closed-loop runs of the generated 8-agent networks (chain and random
//! tree, sat_r δ = 0.03) under both exchange policies: every agent settles
//! into ‖q_i − q_0‖ < 1e-2 rad within one second.

mod common;

fn settles_within_1s(name: &str, exchange: &str) {
    let text = common::scenario_text(name);
    let text = if exchange == "same-tick" {
        assert!(text.contains("exchange = \"same-tick\""));
        text
    } else {
        common::replace_once(
            &text,
            "exchange = \"same-tick\"",
            &format!("exchange = \"{exchange}\""),
        )
    };
    let scenario = common::parse(&text);
    assert_eq!(scenario.agent_count(), 8, "{name}");
    let run = common::run(&scenario, false);
    let label = format!("{name}/{exchange}");
    common::print_summary(&label, &run.summary);
    assert_eq!(run.summary.exchange, exchange, "{label}");
    assert_eq!(run.summary.ticks, scenario.ticks(), "{label}");
    assert_eq!(run.summary.agents.len(), 8, "{label}");
    for a in &run.summary.agents {
        let settle = a.track_settle_1e2;
        assert!(
            settle.is_some_and(|t| t < 1.0),
            "{label}: agent {} track_settle_1e2 = {settle:?}, want Some(t < 1.0 s)",
            a.id
        );
    }
}

#[test]
fn chain8_same_tick_settles_within_1s() {
    settles_within_1s("chain8", "same-tick");
}

#[test]
fn chain8_previous_tick_settles_within_1s() {
    settles_within_1s("chain8", "previous-tick");
}

#[test]
fn tree8_same_tick_settles_within_1s() {
    settles_within_1s("tree8", "same-tick");
}

#[test]
fn tree8_previous_tick_settles_within_1s() {
    settles_within_1s("tree8", "previous-tick");
}
