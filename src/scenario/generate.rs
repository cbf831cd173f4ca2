//! Generated networks: `kind = "chain" | "tree" | "star"`, numbered so that
//! L+B is upper triangular with the last agent pinned.

use super::ScenarioError;

/// SplitMix64: a small, portable, seeded generator (bit-identical everywhere).
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        let unit = (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        lo + (hi - lo) * unit
    }
}

/// Adjacency (row i: whom agent i+1 listens to) and pinning of a generated network.
pub fn topology(
    kind: &str,
    agents: usize,
    rng: &mut SplitMix64,
) -> Result<(Vec<Vec<f64>>, Vec<f64>), ScenarioError> {
    if agents == 0 {
        return Err(ScenarioError::field("network.agents", "must be >= 1"));
    }
    let mut adjacency = vec![vec![0.0; agents]; agents];
    let last = agents - 1;
    for (i, row) in adjacency.iter_mut().enumerate().take(last) {
        let parent = match kind {
            "chain" => i + 1,
            "star" => last,
            // A random parent among the higher-numbered agents.
            "tree" => i + 1 + (rng.next_u64() % (agents - i - 1) as u64) as usize,
            other => {
                return Err(ScenarioError::field(
                    "network.kind",
                    format!("must be \"chain\", \"tree\" or \"star\", got {other:?}"),
                ));
            }
        };
        row[parent] = 1.0;
    }
    if !matches!(kind, "chain" | "tree" | "star") {
        return Err(ScenarioError::field(
            "network.kind",
            format!("must be \"chain\", \"tree\" or \"star\", got {kind:?}"),
        ));
    }
    let mut pinning = vec![0.0; agents];
    pinning[last] = 1.0;
    Ok((adjacency, pinning))
}
