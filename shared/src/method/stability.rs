//! Cross-environment stability sigma (paper Sec. IV-A (c)): the dispersion
//! of normalised influence across environments, which marks locally
//! spurious reliance that the physics prior alone misses.
//!
//! The paper's sigma needs "repeated cross-environment estimates of the
//! same query, which the single-frame audit does not provide" (Sec. VI-H):
//! under its protocol sigma is 0 on SpurGen and acts only in the
//! signal-fusion ablation. Which estimate an audit uses is a named choice,
//! [`StabilityMode`], and every report says which:
//!
//! - `none`: the paper's single-frame protocol, sigma = 0.
//! - `class`: the query's *group* (its class) stands in for the query: for
//!   each environment with at least one audited agent of the group, take the
//!   group's mean normalised influence `m_e`; then
//!   `sigma = (max_e m_e - min_e m_e) / max_e m_e`, in [0, 1]. A group seen
//!   in fewer than two environments, or never influential, gets 0.
//! - `rerender` (beyond the paper, SpurGen only): the same dispersion of one
//!   query's own normalised influence when the scene's layout is re-rendered
//!   under each environment's confidence and clutter model (one ablation
//!   pass per environment, [`crate::bench::spurgen::render_in`]).

use serde::{Deserialize, Serialize};

use crate::method::influence::FrameAudit;
use crate::params::UnknownName;
use crate::stats::ExactSum;

/// Which estimate of sigma an audit uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StabilityMode {
    /// The paper's single-frame protocol: sigma = 0.
    #[default]
    None,
    /// The class-level estimate over the audited set.
    Class,
    /// Per query, over re-renders of its scene in every environment (SpurGen).
    Rerender,
}

impl StabilityMode {
    pub const ALL: [StabilityMode; 3] = [Self::None, Self::Class, Self::Rerender];
    /// The modes a set of real frames offers: nothing re-renders a recorded frame.
    pub const REAL_FRAMES: [StabilityMode; 2] = [Self::None, Self::Class];

    /// The name of the flag value, the JSON and the reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Class => "class",
            Self::Rerender => "rerender",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.name() == name)
    }

    /// By name, or why not, listing the names of `offered` (every mode
    /// reads: [`Self::check_real_frames`] says why `rerender` is refused).
    pub fn parse(name: &str, offered: &[Self]) -> Result<Self, UnknownName> {
        Self::from_name(name).ok_or_else(|| UnknownName::new("stability", name, offered.iter().map(|m| m.name())))
    }

    /// Whether a set of recorded frames can estimate sigma this way.
    pub fn check_real_frames(self) -> Result<Self, NotRealFrames> {
        if Self::REAL_FRAMES.contains(&self) { Ok(self) } else { Err(NotRealFrames) }
    }

    /// What the mode does, in a line (the CLI's help, the page's choices).
    pub fn description(self) -> &'static str {
        match self {
            Self::None => "sigma = 0: the paper's single-frame protocol (its tables, the paper-vs-ours comparison)",
            Self::Class => "per class: the spread of the class's mean influence across environments",
            Self::Rerender => {
                "per query: the spread of its influence when SpurGen re-renders the scene in every environment (beyond the paper)"
            }
        }
    }
}

/// Sigma `rerender` asked of recorded frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "stability `rerender` re-renders a SpurGen scene in every environment, which a recorded frame cannot be; real frames offer none and class"
)]
pub struct NotRealFrames;

/// Sigma of every agent of an audited set.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "mode", rename_all = "lowercase")]
pub enum Stability {
    /// One sigma per group (class); `none` is all zeros.
    ByGroup { sigma_by_group: Vec<f64> },
    /// One sigma per agent of every frame (`[frame][agent]`).
    PerAgent { sigma: Vec<Vec<f64>> },
}

impl Stability {
    /// The class-level estimate over `frames` (mode `class`).
    pub fn estimate(frames: &[FrameAudit], n_groups: usize, n_environments: usize) -> Self {
        // Exact sums: the same frames give the same sigma in any order.
        let mut sum = vec![ExactSum::default(); n_groups * n_environments];
        let mut count = vec![0usize; n_groups * n_environments];
        for frame in frames {
            for a in frame.agents.iter().filter(|a| a.audited) {
                if a.group < n_groups && frame.environment < n_environments {
                    sum[a.group * n_environments + frame.environment].add(a.influence);
                    count[a.group * n_environments + frame.environment] += 1;
                }
            }
        }
        let sigma_by_group = (0..n_groups)
            .map(|g| {
                let means: Vec<f64> = (0..n_environments)
                    .filter(|&e| count[g * n_environments + e] > 0)
                    .map(|e| sum[g * n_environments + e].value() / count[g * n_environments + e] as f64)
                    .collect();
                dispersion(&means)
            })
            .collect();
        Self::ByGroup { sigma_by_group }
    }

    /// No cross-environment signal: sigma = 0 everywhere (mode `none`).
    pub fn none(n_groups: usize) -> Self {
        Self::ByGroup { sigma_by_group: vec![0.0; n_groups] }
    }

    /// Sigma of agent `agent` (of group `group`) of frame `frame`; 0 for an
    /// agent the table does not cover.
    pub fn sigma(&self, frame: usize, agent: usize, group: usize) -> f64 {
        match self {
            Self::ByGroup { sigma_by_group } => sigma_by_group.get(group).copied().unwrap_or(0.0),
            Self::PerAgent { sigma } => sigma.get(frame).and_then(|f| f.get(agent)).copied().unwrap_or(0.0),
        }
    }

    /// The largest sigma of the set (the page scales its colours by it).
    pub fn max_sigma(&self) -> f64 {
        match self {
            Self::ByGroup { sigma_by_group } => sigma_by_group.iter().copied().fold(0.0, f64::max),
            Self::PerAgent { sigma } => sigma.iter().flatten().copied().fold(0.0, f64::max),
        }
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
            influence_raw_m: influence,
            influence,
            sigma: 0.0,
            pcr: 0.0,
            protected: false,
            flagged: false,
            group,
            audited: true,
            below_min_influence: false,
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
        assert!((s.sigma(0, 0, 0) - 0.75).abs() < 1e-12);
        assert_eq!(s.sigma(0, 1, 1), 0.0);
        assert_eq!(s.sigma(0, 0, 2), 0.0);
        assert_eq!(s.sigma(0, 0, 99), 0.0);
        assert!((s.max_sigma() - 0.75).abs() < 1e-12);
    }

    #[test]
    fn per_agent_sigma_is_read_by_frame_and_agent() {
        let s = Stability::PerAgent { sigma: vec![vec![0.1, 0.2], vec![0.3]] };
        assert_eq!((s.sigma(0, 1, 7), s.sigma(1, 0, 7), s.sigma(1, 1, 7), s.sigma(5, 0, 7)), (0.2, 0.3, 0.0, 0.0));
        assert_eq!(s.max_sigma(), 0.3);
        assert_eq!(Stability::none(3).max_sigma(), 0.0);
    }

    #[test]
    fn modes_round_trip_by_name() {
        for mode in StabilityMode::ALL {
            assert_eq!(StabilityMode::from_name(mode.name()), Some(mode));
        }
        assert_eq!(StabilityMode::from_name("per-class"), None);
        assert!(!StabilityMode::REAL_FRAMES.contains(&StabilityMode::Rerender));
        let err = StabilityMode::parse("often", &StabilityMode::REAL_FRAMES).unwrap_err();
        assert_eq!(err.to_string(), "stability `often` is not one of none, class");
        assert_eq!(
            StabilityMode::parse("often", &StabilityMode::ALL).unwrap_err().to_string(),
            "stability `often` is not one of none, class, rerender"
        );
        assert_eq!(StabilityMode::parse("rerender", &StabilityMode::REAL_FRAMES), Ok(StabilityMode::Rerender));
    }

    #[test]
    fn dispersion_hand_cases() {
        assert!((dispersion(&[0.8, 0.2, 0.4]) - 0.75).abs() < 1e-12);
        assert_eq!(dispersion(&[0.5]), 0.0);
        assert_eq!(dispersion(&[0.0, 0.0]), 0.0);
    }
}
