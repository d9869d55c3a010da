//! Cross-environment stability sigma (paper Sec. IV-A (c)): the dispersion
//! of normalised influence across environments, which marks locally
//! spurious reliance that the physics prior alone misses.
//!
//! A single-frame audit never sees the same physical object in several
//! environments, so a query's dispersion is estimated from its *group*
//! (its class): for each environment with at least one agent of the group,
//! take the group's mean normalised influence `m_e`; then
//! `sigma = (max_e m_e - min_e m_e) / max_e m_e`, in [0, 1]. A group seen in
//! fewer than two environments, or never influential, gets sigma = 0.
//! Every agent of a group shares its group's sigma.

use serde::Serialize;

use crate::method::influence::FrameAudit;

/// Per-group stability sigma estimated over a set of frames.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stability {
    pub sigma_by_group: Vec<f64>,
}

impl Stability {
    pub fn estimate(frames: &[FrameAudit], n_groups: usize, n_environments: usize) -> Self {
        let mut sum = vec![0.0; n_groups * n_environments];
        let mut count = vec![0usize; n_groups * n_environments];
        for frame in frames {
            for a in frame.agents.iter().filter(|a| a.audited) {
                if a.group < n_groups && frame.environment < n_environments {
                    sum[a.group * n_environments + frame.environment] += a.influence;
                    count[a.group * n_environments + frame.environment] += 1;
                }
            }
        }
        let sigma_by_group = (0..n_groups)
            .map(|g| {
                let means: Vec<f64> = (0..n_environments)
                    .filter(|&e| count[g * n_environments + e] > 0)
                    .map(|e| sum[g * n_environments + e] / count[g * n_environments + e] as f64)
                    .collect();
                dispersion(&means)
            })
            .collect();
        Self { sigma_by_group }
    }

    /// No cross-environment signal: sigma = 0 everywhere.
    pub fn none(n_groups: usize) -> Self {
        Self { sigma_by_group: vec![0.0; n_groups] }
    }

    pub fn sigma(&self, group: usize) -> f64 {
        self.sigma_by_group.get(group).copied().unwrap_or(0.0)
    }
}

/// `(max - min) / max` of per-environment means; 0 for fewer than two.
pub fn dispersion(means: &[f64]) -> f64 {
    if means.len() < 2 {
        return 0.0;
    }
    let max = means.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let min = means.iter().copied().fold(f64::INFINITY, f64::min);
    if max > 0.0 { ((max - min) / max).clamp(0.0, 1.0) } else { 0.0 }
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    use crate::method::influence::AgentAudit;
    use crate::method::influence::tests::static_agent;
    use crate::method::physics::{PhysicsParams, prior};
    use crate::scene::EgoState;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn stability_is_the_spread_of_group_means_across_environments() {
        let agent = |group: usize, influence: f64| AgentAudit {
            physics: prior(&PhysicsParams::default(), &EgoState { vx_mps: 0.0, vy_mps: 0.0 }, &static_agent(8.0)),
            influence_raw: influence,
            influence,
            sigma: 0.0,
            pcr: 0.0,
            protected: false,
            flagged: false,
            group,
            audited: true,
        };
        let frame = |environment: usize, agents: Vec<AgentAudit>| FrameAudit { environment, base_plan: vec![], agents };
        let skipped = AgentAudit { audited: false, ..agent(1, 1.0) };
        let frames = vec![
            // The agent that is not audited takes no part: group 1 stays equal.
            frame(0, vec![agent(0, 0.8), agent(1, 0.5), skipped]),
            frame(1, vec![agent(0, 0.2), agent(1, 0.5)]),
            frame(2, vec![agent(0, 0.4), agent(0, 0.4)]),
        ];
        let s = Stability::estimate(&frames, 3, 3);
        // Group 0: means 0.8, 0.2, 0.4 -> (0.8 - 0.2) / 0.8. Group 1: equal means. Group 2: unseen.
        assert!((s.sigma(0) - 0.75).abs() < 1e-12);
        assert_eq!(s.sigma(1), 0.0);
        assert_eq!(s.sigma(2), 0.0);
        assert_eq!(s.sigma(99), 0.0);
    }

    #[test]
    fn dispersion_hand_cases() {
        assert!((dispersion(&[0.8, 0.2, 0.4]) - 0.75).abs() < 1e-12);
        assert_eq!(dispersion(&[0.5]), 0.0);
        assert_eq!(dispersion(&[0.0, 0.0]), 0.0);
    }
}
