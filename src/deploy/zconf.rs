//! The Zenoh configuration of a host's gateway, built in code.
//!
//! Zenoh's default configuration scouts for peers by UDP multicast on every
//! interface and gossips the peers it learns about. A deployment must never
//! send traffic anywhere it did not name, so the configuration is built
//! from the defaults with every discovery mechanism switched off:
//!
//! - `mode = "peer"`: hosts link to each other directly, no router;
//! - `scouting/multicast/enabled = false`: no multicast scouting;
//! - `scouting/gossip/enabled = false`: no gossip of learnt peers;
//! - `listen/endpoints` and `connect/endpoints`: exactly the deployment
//!   file's endpoints of the host, nothing else (an empty `listen` listens
//!   nowhere, instead of Zenoh's default of every interface);
//! - `adminspace/enabled = false`: no admin space queries answered;
//! - `connect/retry`: a host that lost its peer (which died and starts
//!   again) tries to connect every 100 ms at first, at most every 500 ms
//!   (Zenoh's defaults: 1 s, then up to 4 s), so that a restarted host
//!   that listens is reached soon.
//!
//! No environment variable or file is consulted (`ZENOH_CONFIG` is
//! ignored): [`build`] starts from `zenoh::Config::default()`.

use zenoh::Config;

/// What one host's gateway listens on and connects to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoints {
    /// `tcp/<ip>:<port>` endpoints to listen on.
    pub listen: Vec<String>,
    /// `tcp/<ip>:<port>` endpoints of other hosts to connect to.
    pub connect: Vec<String>,
}

/// Why a Zenoh configuration could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("zenoh configuration: {key}: {reason}")]
pub struct ConfigError {
    pub key: &'static str,
    pub reason: String,
}

fn json_list(v: &[String]) -> String {
    let items: Vec<String> = v
        .iter()
        .map(|s| serde_json::Value::String(s.clone()).to_string())
        .collect();
    format!("[{}]", items.join(","))
}

/// The settings [`build`] makes, as (key, JSON5 value).
fn settings(e: &Endpoints) -> Vec<(&'static str, String)> {
    vec![
        ("mode", "\"peer\"".into()),
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
        ("adminspace/enabled", "false".into()),
        ("listen/endpoints", json_list(&e.listen)),
        ("connect/endpoints", json_list(&e.connect)),
        (
            "connect/retry",
            "{ period_init_ms: 100, period_max_ms: 500, period_increase_factor: 2 }".into(),
        ),
    ]
}

/// The gateway's configuration: peer mode, multicast scouting and gossip
/// off, the given endpoints only.
pub fn build(e: &Endpoints) -> Result<Config, ConfigError> {
    let mut c = Config::default();
    for (key, value) in settings(e) {
        c.insert_json5(key, &value).map_err(|err| ConfigError {
            key,
            reason: err.to_string(),
        })?;
    }
    Ok(c)
}

/// Reads `key` back from a built configuration, as JSON.
pub fn read_back(c: &Config, key: &str) -> Option<serde_json::Value> {
    let text = c.get_json(key).ok()?;
    serde_json::from_str(&text).ok()
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::*;

    #[test]
    fn the_built_config_sends_no_multicast_and_names_only_its_endpoints() {
        let e = Endpoints {
            listen: vec!["tcp/10.77.0.1:7447".into()],
            connect: vec!["tcp/10.77.0.2:7447".into()],
        };
        let c = build(&e).expect("config");
        assert_eq!(read_back(&c, "mode"), Some(json!("peer")));
        assert_eq!(
            read_back(&c, "scouting/multicast/enabled"),
            Some(json!(false))
        );
        assert_eq!(read_back(&c, "scouting/gossip/enabled"), Some(json!(false)));
        assert_eq!(read_back(&c, "adminspace/enabled"), Some(json!(false)));
        assert_eq!(
            read_back(&c, "listen/endpoints"),
            Some(json!(["tcp/10.77.0.1:7447"]))
        );
        assert_eq!(
            read_back(&c, "connect/endpoints"),
            Some(json!(["tcp/10.77.0.2:7447"]))
        );
        let retry = read_back(&c, "connect/retry").expect("retry");
        assert_eq!(retry["period_init_ms"], json!(100), "{retry}");
        assert_eq!(retry["period_max_ms"], json!(500), "{retry}");
    }

    #[test]
    fn an_empty_listen_list_listens_nowhere() {
        let e = Endpoints {
            listen: Vec::new(),
            connect: vec!["tcp/127.0.0.1:7447".into()],
        };
        let c = build(&e).expect("config");
        assert_eq!(read_back(&c, "listen/endpoints"), Some(json!([])));
        assert_eq!(
            read_back(&c, "scouting/multicast/enabled"),
            Some(json!(false))
        );
    }

    #[test]
    fn a_bad_endpoint_is_refused_naming_the_key() {
        let e = Endpoints {
            listen: vec!["not an endpoint".into()],
            connect: Vec::new(),
        };
        let err = build(&e).expect_err("refused");
        assert_eq!(err.key, "listen/endpoints");
    }
}
