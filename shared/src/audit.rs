//! PCR: influence by ablation, the physics prior, cross-environment
//! stability, and the fused score with its hard gate (paper Eqs. 6-8).
//!
//! The audit runs in two stages because sigma is a property of a *set* of
//! frames:
//! 1. [`audit_frame`] plans the frame once under the ablation batch (full
//!    scene + one row per agent), giving raw influence `r_i` (metres), the
//!    per-frame normalised influence `I_i = r_i / max_j r_j`, and rho.
//! 2. [`Stability::estimate`] computes sigma over the set, and [`score`] fuses
//!    `PCR_i = I_i (1 - rho_i)(1 + lambda sigma_i)` under the gate and flags
//!    `PCR_i > theta`.
//!
//! ## The gate
//! `rho >= rho_hi` forces PCR to 0 and marks the agent *protected*: it can
//! never be flagged. Below `rho_hi` the paper's two remaining cases (rho <=
//! rho_lo and the soft band) both use Eq. 7, so rho_lo does not change PCR;
//! it defines the physics-only baseline and the CSI-rho probe set.
//! PCR is clipped to [0, 1]; since theta <= 1 the clip never changes a flag.
//!
//! ## How sigma is estimated
//! A single-frame audit never sees the same physical object in several
//! environments, so a query's dispersion is estimated from its *group*
//! (its class): for each environment with at least one agent of the group,
//! take the group's mean normalised influence `m_e`; then
//! `sigma = (max_e m_e - min_e m_e) / max_e m_e`, in [0, 1]. A group seen in
//! fewer than two environments, or never influential, gets sigma = 0.
//! Every agent of a group shares its group's sigma.

use serde::Serialize;
use thiserror::Error;

use crate::metrics::plan_change_m;
use crate::physics::{PhysicsParams, PhysicsTerms, prior};
use crate::planner::{PlanError, Planner, RemovalBatch};
use crate::scene::AuditScene;

/// A parameter that failed validation, naming the rule it broke.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum ParamError {
    #[error("{name} must be a finite number in [0, 1], got {value}")]
    NotUnit { name: &'static str, value: f64 },
    #[error("{name} must be a finite number > 0, got {value}")]
    NotPositive { name: &'static str, value: f64 },
    #[error("{name} must be a finite number >= 0, got {value}")]
    Negative { name: &'static str, value: f64 },
    #[error("rho_lo ({rho_lo}) must not exceed rho_hi ({rho_hi})")]
    GateOrder { rho_lo: f64, rho_hi: f64 },
    #[error("{name} must be at least {min}, got {value}")]
    TooSmall { name: &'static str, value: usize, min: usize },
}

/// Validated PCR parameters: theta, rho_lo, rho_hi in [0, 1] with
/// rho_lo <= rho_hi, lambda finite and >= 0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AuditParams {
    theta: f64,
    rho_lo: f64,
    rho_hi: f64,
    lambda: f64,
}

impl Default for AuditParams {
    /// The paper's defaults: theta 0.5, rho_lo 0.2, rho_hi 0.6, lambda 1.0.
    fn default() -> Self {
        Self { theta: 0.5, rho_lo: 0.2, rho_hi: 0.6, lambda: 1.0 }
    }
}

impl AuditParams {
    pub fn new(theta: f64, rho_lo: f64, rho_hi: f64, lambda: f64) -> Result<Self, ParamError> {
        for (name, value) in [("theta", theta), ("rho_lo", rho_lo), ("rho_hi", rho_hi)] {
            if !(value.is_finite() && (0.0..=1.0).contains(&value)) {
                return Err(ParamError::NotUnit { name, value });
            }
        }
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(ParamError::Negative { name: "lambda", value: lambda });
        }
        if rho_lo > rho_hi {
            return Err(ParamError::GateOrder { rho_lo, rho_hi });
        }
        Ok(Self { theta, rho_lo, rho_hi, lambda })
    }

    pub fn theta(&self) -> f64 {
        self.theta
    }
    pub fn rho_lo(&self) -> f64 {
        self.rho_lo
    }
    pub fn rho_hi(&self) -> f64 {
        self.rho_hi
    }
    pub fn lambda(&self) -> f64 {
        self.lambda
    }

    /// The same parameters with one value replaced (re-validated).
    pub fn with_theta(self, theta: f64) -> Result<Self, ParamError> {
        Self::new(theta, self.rho_lo, self.rho_hi, self.lambda)
    }
    /// With a new rho_hi; rho_lo is lowered to rho_hi if it would exceed it.
    pub fn with_rho_hi(self, rho_hi: f64) -> Result<Self, ParamError> {
        Self::new(self.theta, self.rho_lo.min(rho_hi), rho_hi, self.lambda)
    }
    pub fn with_lambda(self, lambda: f64) -> Result<Self, ParamError> {
        Self::new(self.theta, self.rho_lo, self.rho_hi, lambda)
    }
}

/// The fused score of one agent under the hard gate: `(pcr, protected)`.
pub fn pcr_score(params: &AuditParams, influence: f64, rho: f64, sigma: f64) -> (f64, bool) {
    if rho >= params.rho_hi {
        return (0.0, true);
    }
    let raw = influence * (1.0 - rho) * (1.0 + params.lambda * sigma);
    (if raw.is_nan() { 0.0 } else { raw.clamp(0.0, 1.0) }, false)
}

/// Every number the audit computes for one agent.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AgentAudit {
    pub physics: PhysicsTerms,
    /// Plan change under ablation, metres.
    pub influence_raw: f64,
    /// `influence_raw / max_j influence_raw` in this frame, in [0, 1].
    pub influence: f64,
    pub sigma: f64,
    pub pcr: f64,
    pub protected: bool,
    pub flagged: bool,
    /// Grouping key (class) for sigma and the invariance test.
    pub group: usize,
}

/// The audit of one frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameAudit {
    pub environment: usize,
    pub base_plan: Vec<[f64; 2]>,
    pub agents: Vec<AgentAudit>,
}

impl FrameAudit {
    pub fn flags(&self) -> Vec<bool> {
        self.agents.iter().map(|a| a.flagged).collect()
    }
}

/// Stage 1: one batched planner call (full scene + one row per agent).
pub fn audit_frame<P>(planner: &P, scene: &P::Scene, physics: &PhysicsParams) -> Result<FrameAudit, PlanError>
where
    P: Planner,
    P::Scene: AuditScene,
{
    let agents = scene.agents();
    let n = agents.len();
    let batch = RemovalBatch::ablation(n);
    let plans = planner.plan_batch(scene, &batch)?;
    if plans.rows() != batch.rows() {
        return Err(PlanError::RowCount { expected: batch.rows(), got: plans.rows() });
    }
    let base = plans.plan(0);
    let raw: Vec<f64> = (0..n).map(|i| plan_change_m(base, plans.plan(i + 1))).collect();
    Ok(assemble(scene, physics, base.to_vec(), &raw))
}

/// Builds the frame audit from raw influences (shared by the batched and the
/// one-call-per-ablation paths, so they can only differ in the plans).
pub fn assemble<S: AuditScene>(scene: &S, physics: &PhysicsParams, base_plan: Vec<[f64; 2]>, raw: &[f64]) -> FrameAudit {
    let ego = scene.ego();
    let max_raw = raw.iter().copied().fold(0.0_f64, f64::max);
    let agents = scene
        .agents()
        .iter()
        .zip(raw)
        .enumerate()
        .map(|(i, (agent, &r))| AgentAudit {
            physics: prior(physics, &ego, agent),
            influence_raw: r,
            influence: if max_raw > 0.0 { (r / max_raw).clamp(0.0, 1.0) } else { 0.0 },
            sigma: 0.0,
            pcr: 0.0,
            protected: false,
            flagged: false,
            group: scene.agent_group(i),
        })
        .collect();
    FrameAudit { environment: scene.environment(), base_plan, agents }
}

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
            for a in &frame.agents {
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

/// Stage 2: sigma, PCR, protection and flags for every agent of every frame.
pub fn score(frames: &mut [FrameAudit], params: &AuditParams, stability: &Stability) {
    for frame in frames {
        score_frame(frame, params, stability);
    }
}

pub fn score_frame(frame: &mut FrameAudit, params: &AuditParams, stability: &Stability) {
    for a in &mut frame.agents {
        a.sigma = stability.sigma(a.group);
        let (pcr, protected) = pcr_score(params, a.influence, a.physics.rho, a.sigma);
        a.pcr = pcr;
        a.protected = protected;
        a.flagged = pcr > params.theta;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn params_are_validated_with_the_rule_named() {
        assert!(AuditParams::new(0.5, 0.2, 0.6, 1.0).is_ok());
        let e = AuditParams::new(1.5, 0.2, 0.6, 1.0).unwrap_err();
        assert!(e.to_string().contains("theta"));
        assert!(matches!(AuditParams::new(0.5, 0.7, 0.6, 1.0), Err(ParamError::GateOrder { .. })));
        assert!(matches!(AuditParams::new(0.5, 0.2, 0.6, -1.0), Err(ParamError::Negative { .. })));
        assert!(AuditParams::new(f64::NAN, 0.2, 0.6, 1.0).is_err());
        assert!(AuditParams::new(0.5, 0.2, 0.6, f64::INFINITY).is_err());
    }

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

    /// A linear test planner: agent i pulls the last waypoint back by
    /// `pull[i]` metres; the plan is `[[10, 0], [20 - sum of kept pulls, 0]]`.
    struct Pulls {
        pull: Vec<f64>,
    }

    struct Frame {
        agents: Vec<crate::scene::AgentState>,
    }

    impl AuditScene for Frame {
        fn ego(&self) -> crate::scene::EgoState {
            crate::scene::EgoState { vx_mps: 10.0, vy_mps: 0.0 }
        }
        fn agents(&self) -> &[crate::scene::AgentState] {
            &self.agents
        }
        fn environment(&self) -> usize {
            1
        }
        fn agent_group(&self, index: usize) -> usize {
            index % 2
        }
    }

    impl Planner for Pulls {
        type Scene = Frame;
        fn horizon(&self) -> usize {
            2
        }
        fn query_dim(&self) -> usize {
            1
        }
        fn queries(&self, _: &Frame, out: &mut Vec<f64>) {
            out.extend(&self.pull);
        }
        fn plan_batch(&self, _: &Frame, batch: &RemovalBatch) -> Result<crate::planner::PlanBatch, PlanError> {
            let mut points = Vec::new();
            for row in 0..batch.rows() {
                let kept: f64 = self.pull.iter().zip(batch.removed(row)).filter(|(_, gone)| !**gone).map(|(p, _)| p).sum();
                points.extend([[10.0, 0.0], [20.0 - kept, 0.0]]);
            }
            crate::planner::PlanBatch::new(2, points)
        }
    }

    fn static_agent(y_m: f64) -> crate::scene::AgentState {
        crate::scene::AgentState {
            x_m: 20.0,
            y_m,
            length_m: 1.0,
            width_m: 1.0,
            yaw_rad: 0.0,
            vx_mps: 0.0,
            vy_mps: 0.0,
            confidence: 1.0,
            class_weight: 1.0,
        }
    }

    #[test]
    fn influence_is_plan_change_normalised_by_the_frame_maximum() {
        let planner = Pulls { pull: vec![4.0, 1.0, 0.0] };
        let frame = Frame { agents: vec![static_agent(8.0), static_agent(8.0), static_agent(0.0)] };
        let audit = audit_frame(&planner, &frame, &PhysicsParams::default()).unwrap();
        let raw: Vec<f64> = audit.agents.iter().map(|a| a.influence_raw).collect();
        let norm: Vec<f64> = audit.agents.iter().map(|a| a.influence).collect();
        assert_eq!(raw, vec![4.0, 1.0, 0.0]);
        assert_eq!(norm, vec![1.0, 0.25, 0.0]);
        assert_eq!(audit.base_plan, vec![[10.0, 0.0], [15.0, 0.0]]);
        assert_eq!((audit.environment, audit.agents[1].group), (1, 1));
        // Off-path static agents have rho 0; the in-path one (y = 0) is fully relevant.
        assert_eq!(audit.agents[0].physics.rho, 0.0);
        assert!(audit.agents[2].physics.rho > 0.9);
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

    #[test]
    fn stability_is_the_spread_of_group_means_across_environments() {
        let agent = |group: usize, influence: f64| AgentAudit {
            physics: crate::physics::prior(
                &PhysicsParams::default(),
                &crate::scene::EgoState { vx_mps: 0.0, vy_mps: 0.0 },
                &static_agent(8.0),
            ),
            influence_raw: influence,
            influence,
            sigma: 0.0,
            pcr: 0.0,
            protected: false,
            flagged: false,
            group,
        };
        let frame = |environment: usize, agents: Vec<AgentAudit>| FrameAudit { environment, base_plan: vec![], agents };
        let frames = vec![
            frame(0, vec![agent(0, 0.8), agent(1, 0.5)]),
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
