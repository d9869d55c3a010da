//! The fused score PCR with its hard gate (paper Eqs. 7-8) and the flag
//! set F of TCM (Eq. 13): `PCR_i = I_i (1 - rho_i)(1 + lambda sigma_i)`,
//! flagged when `PCR_i > theta`.
//!
//! ## The gate
//! `rho >= rho_hi` forces PCR to 0 and marks the agent *protected*: it can
//! never be flagged. Below `rho_hi` the paper's two remaining cases (rho <=
//! rho_lo and the soft band) both use Eq. 7, so rho_lo does not change PCR;
//! it defines the physics-only baseline and the CSI-rho probe set.
//! PCR is clipped to [0, 1] (the paper's Eq. 7 is not; scores on one scale
//! for the tables and plots). Below theta = 1 the clip changes no flag; at
//! theta = 1 nothing is flagged, where the unclipped score of an agent with
//! sigma > 0 (`--stability class` or `rerender`) could exceed 1.
//!
//! Everything that shows the rule (the inspector's words, the plane's flag
//! region in the figures and the browser) takes it from here: [`pcr_terms`]
//! for the factors, [`flag_boundary`] for the influence at which an agent
//! starts to be flagged.

use serde::Serialize;

use crate::method::influence::FrameAudit;
use crate::method::stability::Stability;
use crate::params::AuditParams;

/// The factors of Eq. 7 for one agent and what the gate makes of them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PcrTerms {
    /// Normalised influence I.
    pub influence: f64,
    /// `1 - rho`: how implausible physics finds the agent.
    pub implausibility: f64,
    /// `1 + lambda sigma`: the stability term's boost.
    pub stability_boost: f64,
    /// `I (1 - rho)(1 + lambda sigma)`, before the gate and the clip.
    pub product: f64,
    /// The score: 0 when protected, else the product clipped to [0, 1].
    pub pcr: f64,
    /// `rho >= rho_hi`: the gate forces PCR to 0.
    pub protected: bool,
}

/// Eq. 7 under the gate of Eq. 8, factor by factor.
pub fn pcr_terms(params: &AuditParams, influence: f64, rho: f64, sigma: f64) -> PcrTerms {
    let implausibility = 1.0 - rho;
    let stability_boost = 1.0 + params.lambda() * sigma;
    let product = influence * implausibility * stability_boost;
    let protected = params.protects(rho);
    let pcr = if protected || product.is_nan() { 0.0 } else { product.clamp(0.0, 1.0) };
    PcrTerms { influence, implausibility, stability_boost, product, pcr, protected }
}

/// The fused score of one agent under the hard gate: `(pcr, protected)`.
pub fn pcr_score(params: &AuditParams, influence: f64, rho: f64, sigma: f64) -> (f64, bool) {
    let t = pcr_terms(params, influence, rho, sigma);
    (t.pcr, t.protected)
}

/// Eq. 7 solved for the influence: an agent with this rho and sigma is
/// flagged when `I > theta / ((1 - rho)(1 + lambda sigma))` and
/// `rho < rho_hi` ([`AuditParams::protects`] is the gate).
pub fn flag_boundary(params: &AuditParams, rho: f64, sigma: f64) -> f64 {
    params.theta() / ((1.0 - rho) * (1.0 + params.lambda() * sigma))
}

/// Sigma, PCR, protection and flags for every agent of every frame.
pub fn score(frames: &mut [FrameAudit], params: &AuditParams, stability: &Stability) {
    for (index, frame) in frames.iter_mut().enumerate() {
        score_frame(frame, index, params, stability);
    }
}

/// Scores frame number `index` of the set `stability` was estimated on.
pub fn score_frame(frame: &mut FrameAudit, index: usize, params: &AuditParams, stability: &Stability) {
    for (agent, a) in frame.agents.iter_mut().enumerate() {
        if !a.audited {
            // Not audited (below the minimum detection score): no score, never flagged.
            (a.sigma, a.pcr, a.protected, a.flagged, a.below_min_influence) = (0.0, 0.0, false, false, false);
            continue;
        }
        a.sigma = stability.sigma(index, agent, a.group);
        let (pcr, protected) = pcr_score(params, a.influence, a.physics.rho, a.sigma);
        // Below the minimum raw influence the plan barely moved: no score,
        // whatever the normalisation made of it (the gate still reports).
        a.below_min_influence = !params.scores(a.influence_raw_m);
        a.pcr = if a.below_min_influence { 0.0 } else { pcr };
        a.protected = protected;
        a.flagged = a.pcr > params.theta();
    }
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    use crate::method::influence::audit_frame;
    use crate::method::influence::tests::{Frame, Pulls, static_agent};
    use crate::method::physics::PhysicsParams;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn pcr_hand_cases() {
        let p = AuditParams::default();
        // I (1 - rho)(1 + lambda sigma) = 0.8 * 0.9 * 1.25 = 0.9.
        let (s, protected) = pcr_score(&p, 0.8, 0.1, 0.25);
        assert!((s - 0.9).abs() < 1e-12);
        assert!(!protected);
        // Soft band, rho = 0.4: 1.0 * 0.6 * 1 = 0.6.
        assert!((pcr_score(&p, 1.0, 0.4, 0.0).0 - 0.6).abs() < 1e-12);
        // Gate: rho >= rho_hi is protected whatever the influence.
        assert_eq!(pcr_score(&p, 1.0, 0.6, 1.0), (0.0, true));
        // Clip at 1.
        assert_eq!(pcr_score(&p, 1.0, 0.0, 1.0).0, 1.0);
    }

    #[test]
    fn the_clip_flags_nothing_at_theta_one() {
        // 1 * (1 - 0) * (1 + 1 * 0.5) = 1.5, clipped to 1: not above theta = 1.
        let p = AuditParams::new(1.0, 0.2, 0.6, 1.0).unwrap();
        let t = pcr_terms(&p, 1.0, 0.0, 0.5);
        assert_eq!((t.product, t.pcr), (1.5, 1.0));
        assert!(t.pcr <= p.theta(), "at theta = 1 no score is above theta");
        // Below theta = 1 the clipped and the unclipped score flag alike.
        let p = AuditParams::new(0.99, 0.2, 0.6, 1.0).unwrap();
        assert!(pcr_terms(&p, 1.0, 0.0, 0.5).pcr > p.theta());
    }

    #[test]
    fn terms_multiply_to_the_score() {
        let p = AuditParams::new(0.5, 0.2, 0.6, 2.0).unwrap();
        let t = pcr_terms(&p, 0.5, 0.2, 0.25);
        assert_eq!((t.influence, t.implausibility, t.stability_boost), (0.5, 0.8, 1.5));
        assert!((t.product - 0.6).abs() < 1e-12 && (t.pcr - 0.6).abs() < 1e-12 && !t.protected);
        // Above 1 the product stays as computed; the score is clipped.
        let big = pcr_terms(&p, 1.0, 0.0, 1.0);
        assert_eq!((big.product, big.pcr), (3.0, 1.0));
    }

    #[test]
    fn the_boundary_is_where_the_score_crosses_theta() {
        let p = AuditParams::new(0.4, 0.2, 0.7, 1.0).unwrap();
        for (rho, sigma) in [(0.0, 0.0), (0.3, 0.0), (0.5, 0.4), (0.69, 1.0)] {
            let at = flag_boundary(&p, rho, sigma);
            let just_above = (at * (1.0 + 1e-9)).min(1.0);
            assert!(pcr_score(&p, at * (1.0 - 1e-9), rho, sigma).0 <= p.theta(), "rho {rho}");
            if at < 1.0 {
                assert!(pcr_score(&p, just_above, rho, sigma).0 > p.theta(), "rho {rho}");
            }
        }
        assert_eq!(flag_boundary(&p, 0.0, 0.0), 0.4);
    }

    #[test]
    fn an_agent_that_is_not_audited_is_never_scored_or_flagged() {
        let planner = Pulls { pull: vec![4.0, 1.0] };
        let frame = Frame { agents: vec![static_agent(8.0), static_agent(8.0)] };
        let mut frames = vec![audit_frame(&planner, &frame, &PhysicsParams::default()).unwrap()];
        // Even with the influence of the most relied-upon agent, as if it had been ablated.
        frames[0].agents[0].audited = false;
        score(&mut frames, &AuditParams::default(), &Stability::none(2));
        let a = &frames[0].agents[0];
        assert_eq!((a.pcr, a.flagged, a.protected), (0.0, false, false));
    }

    #[test]
    fn an_agent_below_the_influence_floor_is_not_scored() {
        // Raw influences 0.5 m and 0.125 m (exact in binary): normalised, 1.0 and 0.25.
        let planner = Pulls { pull: vec![0.5, 0.125] };
        let frame = Frame { agents: vec![static_agent(8.0), static_agent(8.0)] };
        let audit = audit_frame(&planner, &frame, &PhysicsParams::default()).unwrap();
        let mut paper = vec![audit.clone()];
        score(&mut paper, &AuditParams::default().with_min_influence_m(0.0).unwrap(), &Stability::none(2));
        assert_eq!(paper[0].flags(), vec![true, false], "without a floor the quiet frame's top agent is relied on");
        for floor in [0.5, 0.625] {
            let mut floored = vec![audit.clone()];
            score(&mut floored, &AuditParams::default().with_min_influence_m(floor).unwrap(), &Stability::none(2));
            let a = &floored[0].agents[0];
            // At the floor: scored; above the agent's raw influence: not.
            assert_eq!((a.flagged, a.below_min_influence), (floor <= 0.5, floor > 0.5), "floor {floor}");
            assert_eq!(a.pcr == 0.0, floor > 0.5);
            assert!(floored[0].agents[1].below_min_influence);
        }
    }

    #[test]
    fn at_theta_zero_a_score_of_zero_is_not_above_it() {
        // Eq. 8 flags a score above theta: at theta = 0 an agent the gate
        // protects (score 0) and one the planner ignores (influence 0) stay
        // unflagged, and any positive score is flagged.
        let planner = Pulls { pull: vec![4.0, 0.0, 4.0] };
        let frame = Frame { agents: vec![static_agent(8.0), static_agent(8.0), static_agent(0.0)] };
        let mut frames = vec![audit_frame(&planner, &frame, &PhysicsParams::default()).unwrap()];
        let params = AuditParams::new(0.0, 0.2, 0.6, 1.0).unwrap().with_min_influence_m(0.0).unwrap();
        score(&mut frames, &params, &Stability::none(2));
        let f = &frames[0];
        assert_eq!(f.agents.iter().map(|a| a.pcr).collect::<Vec<_>>(), vec![1.0, 0.0, 0.0]);
        assert_eq!(f.flags(), vec![true, false, false]);
        assert!(f.agents[2].protected);
    }

    #[test]
    fn scoring_flags_relied_upon_implausible_agents_only() {
        let planner = Pulls { pull: vec![4.0, 1.0, 4.0] };
        let frame = Frame { agents: vec![static_agent(8.0), static_agent(8.0), static_agent(0.0)] };
        let mut frames = vec![audit_frame(&planner, &frame, &PhysicsParams::default()).unwrap()];
        score(&mut frames, &AuditParams::default(), &Stability::none(2));
        let f = &frames[0];
        assert_eq!(f.flags(), vec![true, false, false]);
        assert!(f.agents[2].protected, "the in-path agent is protected by the gate");
        assert!((f.agents[1].pcr - 0.25).abs() < 1e-12);
    }
}
