//! Flagging criteria: PCR and the training-free baselines it is compared
//! with. Each criterion maps a set of frame audits to one flag vector per
//! frame; TCM then masks the flagged agents through the same operator, so
//! criteria differ only in what they flag.

use rand::RngCore;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::method::influence::{AgentAudit, FrameAudit};
use crate::params::AuditParams;
use crate::stats::one_way_anova;

/// A flagging rule. Names are the fixed names of the JSON contract.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub enum Criterion {
    /// No module: nothing is flagged.
    #[serde(rename = "none")]
    None,
    /// k random agents per frame, k = PCR's flag count in that frame. Each
    /// agent's random rank is its own (drawn by frame and agent identity,
    /// [`random_k`]), so a probe's variant of a frame masks the same
    /// original agents wherever the count allows: CSI-ins and CCS compare
    /// plans "under the same intervention" (paper Sec. IV-B) and do not
    /// measure a fresh draw.
    #[serde(rename = "random-k")]
    RandomK,
    /// The k lowest-confidence agents per frame, k as for random-k.
    #[serde(rename = "confidence-k")]
    ConfidenceK,
    /// Occlusion attribution: normalised influence > theta.
    #[serde(rename = "influence-only")]
    InfluenceOnly,
    /// Every agent with rho < rho_lo, whatever the planner does.
    #[serde(rename = "physics-only")]
    PhysicsOnly,
    /// ICP/IRM-style: per-class one-way ANOVA of raw influence across
    /// environments; agents of rejected classes (p < 0.05) with normalised
    /// influence > theta.
    #[serde(rename = "invariance-only")]
    InvarianceOnly,
    /// The fused score under the hard gate (the audit's own flags).
    #[serde(rename = "pcr")]
    Pcr,
}

impl Criterion {
    pub const ALL: [Criterion; 7] = [
        Criterion::None,
        Criterion::RandomK,
        Criterion::ConfidenceK,
        Criterion::InfluenceOnly,
        Criterion::PhysicsOnly,
        Criterion::InvarianceOnly,
        Criterion::Pcr,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Criterion::None => "none",
            Criterion::RandomK => "random-k",
            Criterion::ConfidenceK => "confidence-k",
            Criterion::InfluenceOnly => "influence-only",
            Criterion::PhysicsOnly => "physics-only",
            Criterion::InvarianceOnly => "invariance-only",
            Criterion::Pcr => "pcr",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.name() == name)
    }
}

/// The influence-only rule (occlusion): normalised influence above theta,
/// from a raw plan change at least the minimum raw influence.
pub fn relied_upon(agent: &AgentAudit, params: &AuditParams) -> bool {
    agent.influence > params.theta() && params.scores(agent.influence_raw_m)
}

/// Significance level of the invariance test.
pub const INVARIANCE_ALPHA: f64 = 0.05;

/// Flags per frame for `criterion`. `frames` must already be scored
/// (PCR flags set) for the count-matched controls; `seed` drives random-k.
pub fn flags(criterion: Criterion, frames: &[FrameAudit], params: &AuditParams, n_environments: usize, seed: u64) -> Vec<Vec<bool>> {
    match criterion {
        Criterion::None => frames.iter().map(|f| vec![false; f.agents.len()]).collect(),
        Criterion::Pcr => frames.iter().map(FrameAudit::flags).collect(),
        Criterion::InfluenceOnly => map_agents(frames, |a| relied_upon(a, params)),
        Criterion::PhysicsOnly => map_agents(frames, |a| params.implausible(a.physics.rho)),
        Criterion::InvarianceOnly => {
            let rejected = invariance_rejected(frames, n_environments);
            map_agents(frames, |a| rejected.get(a.group).copied().unwrap_or(false) && relied_upon(a, params))
        }
        Criterion::RandomK => {
            let identities: Vec<Vec<u64>> = frames.iter().map(|f| (0..f.agents.len() as u64).collect()).collect();
            random_k(frames, seed, &identities)
        }
        Criterion::ConfidenceK => frames
            .iter()
            .map(|f| {
                let k = f.agents.iter().filter(|a| a.flagged).count();
                let mut order: Vec<usize> = (0..f.agents.len()).collect();
                order.sort_by(|&i, &j| f.agents[i].physics.confidence.total_cmp(&f.agents[j].physics.confidence).then(i.cmp(&j)));
                let mut out = vec![false; f.agents.len()];
                for &i in order.iter().take(k) {
                    out[i] = true;
                }
                out
            })
            .collect(),
    }
}

fn map_agents(frames: &[FrameAudit], rule: impl Fn(&AgentAudit) -> bool) -> Vec<Vec<bool>> {
    frames.iter().map(|f| f.agents.iter().map(&rule).collect()).collect()
}

/// Per group: is invariance of raw influence across environments rejected?
pub fn invariance_rejected(frames: &[FrameAudit], n_environments: usize) -> Vec<bool> {
    let n_groups = frames.iter().flat_map(|f| f.agents.iter().map(|a| a.group + 1)).max().unwrap_or(0);
    let mut samples = vec![Vec::new(); n_groups * n_environments];
    for f in frames {
        if f.environment >= n_environments {
            continue;
        }
        for a in &f.agents {
            samples[a.group * n_environments + f.environment].push(a.influence_raw_m);
        }
    }
    (0..n_groups)
        .map(|g| {
            let groups: Vec<&[f64]> = (0..n_environments).map(|e| samples[g * n_environments + e].as_slice()).collect();
            one_way_anova(&groups).is_some_and(|r| r.p_value < INVARIANCE_ALPHA)
        })
        .collect()
}

/// Random-k's flags when `identities[f][i]` names agent i of frame f: an
/// agent keeps its identity across a probe's variants of a frame (its
/// index in the original scene), so it keeps its random rank. With the
/// identity its index, this is [`flags`]' random-k; the bench passes the
/// original indices of a re-rendered scene, whose dropped trees shift the
/// agents after them.
pub fn random_k(frames: &[FrameAudit], seed: u64, identities: &[Vec<u64>]) -> Vec<Vec<bool>> {
    frames
        .iter()
        .zip(identities)
        .enumerate()
        .map(|(frame, (f, ids))| random_subset(seed, frame as u64, ids, f.agents.iter().filter(|a| a.flagged).count()))
        .collect()
}

/// k of the agents named by `identities`, uniformly: the k of lowest
/// random rank. Agent `id`'s rank in frame `frame` is the `id`-th draw of
/// ChaCha stream `frame`, so it depends on nothing else.
fn random_subset(seed: u64, frame: u64, identities: &[u64], k: usize) -> Vec<bool> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(frame);
    let by_identity: Vec<u64> = (0..=identities.iter().max().map_or(0, |&m| m as usize)).map(|_| rng.next_u64()).collect();
    let ranks: Vec<u64> = identities.iter().map(|&id| by_identity[id as usize]).collect();
    // Agent i is among the k lowest when fewer than k rank below it. A
    // frame has tens of agents, and a sort would add kilobytes to the wasm.
    let below = |i: usize| (0..ranks.len()).filter(|&j| (ranks[j], j) < (ranks[i], i)).count();
    (0..ranks.len()).map(|i| below(i) < k).collect()
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn names_round_trip() {
        for c in Criterion::ALL {
            assert_eq!(Criterion::from_name(c.name()), Some(c));
        }
        assert_eq!(Criterion::from_name("occlusion"), None);
    }

    use crate::method::physics::PhysicsTerms;

    fn agent(group: usize, raw: f64, influence: f64, rho: f64, confidence: f64, flagged: bool) -> AgentAudit {
        AgentAudit {
            physics: PhysicsTerms { path_relevance: 0.0, ttc_s: None, urgency: 0.0, class_weight: 1.0, confidence, rho },
            influence_raw_m: raw,
            influence,
            sigma: 0.0,
            pcr: 0.0,
            protected: false,
            flagged,
            group,
            audited: true,
            below_min_influence: false,
        }
    }

    fn frame(environment: usize, agents: Vec<AgentAudit>) -> FrameAudit {
        FrameAudit { environment, base_plan: vec![], agents }
    }

    #[test]
    fn single_signal_rules() {
        let p = AuditParams::default().with_min_influence_m(0.0).unwrap();
        let frames = vec![frame(
            0,
            vec![agent(0, 1.0, 0.9, 0.1, 0.9, true), agent(0, 0.1, 0.1, 0.7, 0.3, false), agent(0, 0.6, 0.6, 0.8, 0.5, false)],
        )];
        assert_eq!(flags(Criterion::InfluenceOnly, &frames, &p, 3, 0)[0], vec![true, false, true]);
        // With the default 1 m floor the third agent's 0.6 m is not scored.
        assert_eq!(flags(Criterion::InfluenceOnly, &frames, &AuditParams::default(), 3, 0)[0], vec![true, false, false]);
        assert_eq!(flags(Criterion::PhysicsOnly, &frames, &p, 3, 0)[0], vec![true, false, false]);
        assert_eq!(flags(Criterion::Pcr, &frames, &p, 3, 0)[0], vec![true, false, false]);
        assert_eq!(flags(Criterion::None, &frames, &p, 3, 0)[0], vec![false, false, false]);
        // Count-matched controls: PCR flagged one agent here.
        assert_eq!(flags(Criterion::ConfidenceK, &frames, &p, 3, 0)[0], vec![false, true, false]);
        assert_eq!(flags(Criterion::RandomK, &frames, &p, 3, 5)[0].iter().filter(|&&f| f).count(), 1);
    }

    #[test]
    fn invariance_rejects_only_environment_dependent_groups() {
        // Group 0: raw influence 1 in env 0, 0 elsewhere (with noise). Group 1: the same everywhere.
        let mut frames = Vec::new();
        for k in 0..30 {
            let wiggle = f64::from(k % 5) * 0.01;
            for env in 0..3 {
                let g0 = if env == 0 { 1.0 } else { 0.0 } + wiggle;
                frames.push(frame(env, vec![agent(0, g0, g0.min(1.0), 0.0, 0.5, false), agent(1, 0.5 + wiggle, 0.6, 0.0, 0.5, false)]));
            }
        }
        assert_eq!(invariance_rejected(&frames, 3), vec![true, false]);
        let f = flags(Criterion::InvarianceOnly, &frames, &AuditParams::default(), 3, 0);
        // Only the environment-dependent group's high-influence agents are flagged.
        assert!(f.iter().all(|row| !row[1]));
        assert_eq!(f.iter().filter(|row| row[0]).count(), 30);
    }

    #[test]
    fn random_subset_has_k_elements_and_is_seeded() {
        let ids: Vec<u64> = (0..10).collect();
        let x = random_subset(7, 0, &ids, 4);
        assert_eq!(x.iter().filter(|&&f| f).count(), 4);
        assert_eq!(x, random_subset(7, 0, &ids, 4));
        assert_ne!((0..20).map(|frame| random_subset(7, frame, &ids, 4)).collect::<std::collections::BTreeSet<_>>().len(), 1);
        assert_eq!(random_subset(7, 1, &ids[..3], 9).iter().filter(|&&f| f).count(), 3);
        // An agent's rank follows its identity, not its place: reversed
        // identities give the reversed flags.
        let reversed: Vec<u64> = ids.iter().rev().copied().collect();
        let mut back = random_subset(7, 0, &reversed, 4);
        back.reverse();
        assert_eq!(back, x);
    }

    #[test]
    fn random_k_masks_the_same_original_agents_after_an_agent_is_appended() {
        // The insertion probe appends one agent: with the same k, the draw
        // either keeps every original agent's flag or swaps exactly one for
        // the appended agent, which is drawn as often as any other.
        let (n, k) = (8, 3);
        let ids: Vec<u64> = (0..=n as u64).collect();
        let mut appended_drawn = 0;
        for frame in 0..400 {
            let original = random_subset(11, frame, &ids[..n], k);
            let plus = random_subset(11, frame, &ids, k);
            if plus[n] {
                appended_drawn += 1;
                assert_eq!(original.iter().zip(&plus).filter(|(a, b)| a != b).count(), 1, "frame {frame}");
            } else {
                assert_eq!(original[..], plus[..n], "frame {frame}");
            }
        }
        // k / (n + 1) = 1/3 of 400 frames: 133 expected, sd 9.4.
        assert!((100..=166).contains(&appended_drawn), "{appended_drawn}");
    }
}
