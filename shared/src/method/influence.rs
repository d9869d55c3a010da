//! Model influence by ablation (paper Eqs. 3-5) and the audit of one frame
//! that it starts.
//!
//! [`ablation_pass`] plans the frame once under the ablation batch (full
//! scene in row 0, one row per removed agent, and whatever rows the caller
//! adds), giving each agent's raw influence `r_i = ||f(Q, e) - f_without_i(Q, e)||`
//! (metres) and its per-frame normalised influence `I_i = r_i / max_j r_j`;
//! the prior rho of every agent completes the [`FrameAudit`]. Sigma, PCR and
//! the flags need the whole set and are filled in later
//! ([`crate::method::stability`], [`crate::method::pcr`]).

use serde::Serialize;

use crate::method::physics::{PhysicsParams, PhysicsTerms, prior};
use crate::metrics::plan_change_m;
use crate::planner::{PlanBatch, PlanError, Planner, RemovalBatch, plan_rows};
use crate::scene::AuditScene;

/// Every number the audit computes for one agent.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[allow(clippy::struct_excessive_bools, reason = "independent decisions about one agent, each a key of its audit.jsonl record")]
pub struct AgentAudit {
    pub physics: PhysicsTerms,
    /// Plan change under ablation, metres (its JSON key, fixed by DESIGN.md
    /// section 2, is `influence_raw`).
    #[serde(rename = "influence_raw")]
    pub influence_raw_m: f64,
    /// `influence_raw_m / max_j influence_raw_m` in this frame, in [0, 1].
    pub influence: f64,
    pub sigma: f64,
    pub pcr: f64,
    pub protected: bool,
    pub flagged: bool,
    /// Grouping key (class) for sigma and the invariance test.
    pub group: usize,
    /// Ablated and scored: detection score at least the audit's minimum
    /// ([`crate::params::MinScore`]). An agent that is not is kept in the
    /// scene but has no influence, PCR or flag, and no part in sigma.
    pub audited: bool,
    /// Audited, but its raw influence is below the run's minimum
    /// ([`AuditParams::scores`](crate::params::AuditParams::scores)): PCR 0,
    /// flagged by no influence-based rule.
    pub below_min_influence: bool,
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

/// The ablation pass of one frame, in one batched planner call: the full
/// scene in row 0, one row per audited agent (`audited`, one entry per
/// agent), then the rows `extra` adds (it gets the batch and every agent's
/// prior, and returns what it needs to find its rows again). Returns the
/// frame's audit, every plan of the batch, and `extra`'s answer.
pub fn ablation_pass<P, R>(
    planner: &P,
    scene: &P::Scene,
    physics: &PhysicsParams,
    audited: &[bool],
    extra: impl FnOnce(&mut RemovalBatch, &[PhysicsTerms]) -> R,
) -> Result<(FrameAudit, PlanBatch, R), PlanError>
where
    P: Planner,
    P::Scene: AuditScene,
{
    let ego = scene.ego();
    let priors: Vec<PhysicsTerms> = scene.agents().iter().map(|a| prior(physics, &ego, a)).collect();
    let mut batch = RemovalBatch::ablation_of(audited);
    let extra = extra(&mut batch, &priors);
    let plans = plan_rows(planner, scene, &batch)?;
    let base = plans.plan(0);
    let mut row = 0;
    let raw: Vec<f64> = audited
        .iter()
        .map(|&a| {
            if !a {
                return 0.0;
            }
            row += 1;
            plan_change_m(base, plans.plan(row))
        })
        .collect();
    let audit = assemble(scene, &priors, base.to_vec(), &raw, audited);
    Ok((audit, plans, extra))
}

/// Stage 1 of one frame: the ablation pass alone.
pub fn audit_frame<P>(planner: &P, scene: &P::Scene, physics: &PhysicsParams) -> Result<FrameAudit, PlanError>
where
    P: Planner,
    P::Scene: AuditScene,
{
    let every_agent = vec![true; scene.agents().len()];
    ablation_pass(planner, scene, physics, &every_agent, |_, _| ()).map(|(audit, _, ())| audit)
}

/// Builds the frame audit from raw influences and the agents' priors
/// (sigma, PCR and the flags left for the set's scoring). Influence is
/// normalised over the audited agents; the others get none.
pub fn assemble<S: AuditScene>(scene: &S, priors: &[PhysicsTerms], base_plan: Vec<[f64; 2]>, raw: &[f64], audited: &[bool]) -> FrameAudit {
    let max_raw = raw.iter().zip(audited).filter(|(_, a)| **a).map(|(r, _)| *r).fold(0.0_f64, f64::max);
    let agents = priors
        .iter()
        .zip(raw.iter().zip(audited))
        .enumerate()
        .map(|(i, (&physics, (&r, &audited)))| AgentAudit {
            physics,
            influence_raw_m: if audited { r } else { 0.0 },
            influence: if audited && max_raw > 0.0 { (r / max_raw).clamp(0.0, 1.0) } else { 0.0 },
            sigma: 0.0,
            pcr: 0.0,
            protected: false,
            flagged: false,
            group: scene.agent_group(i),
            audited,
            below_min_influence: false,
        })
        .collect();
    FrameAudit { environment: scene.environment(), base_plan, agents }
}

/// Relative plan change `min(1, r / max(|a|, 1 m))`: the paper's per-agent
/// influence on real frames, equal to [`crate::metrics::plan_distance`] of
/// the base and the ablated plan.
pub fn relative_influence(frame: &FrameAudit, raw_m: f64) -> f64 {
    crate::metrics::relative_change(raw_m, &frame.base_plan)
}

#[cfg(test)]
pub(crate) mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    use crate::planner::PlanBatch;
    use crate::scene::{AgentState, EgoState};
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    /// A linear test planner: agent i pulls the last waypoint back by
    /// `pull[i]` metres; the plan is `[[10, 0], [20 - sum of kept pulls, 0]]`.
    pub(crate) struct Pulls {
        pub(crate) pull: Vec<f64>,
    }

    pub(crate) struct Frame {
        pub(crate) agents: Vec<AgentState>,
    }

    impl AuditScene for Frame {
        fn ego(&self) -> EgoState {
            EgoState { vx_mps: 10.0, vy_mps: 0.0 }
        }
        fn agents(&self) -> &[AgentState] {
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
        fn plan_batch(&self, _: &Frame, batch: &RemovalBatch) -> Result<PlanBatch, PlanError> {
            let mut points = Vec::new();
            for row in 0..batch.rows() {
                let kept: f64 = self.pull.iter().zip(batch.removed(row)).filter(|(_, gone)| !**gone).map(|(p, _)| p).sum();
                points.extend([[10.0, 0.0], [20.0 - kept, 0.0]]);
            }
            PlanBatch::new(2, points)
        }
    }

    pub(crate) fn static_agent(y_m: f64) -> AgentState {
        AgentState {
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
        let raw: Vec<f64> = audit.agents.iter().map(|a| a.influence_raw_m).collect();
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
    fn extra_rows_ride_in_the_same_call_after_the_ablation_rows() {
        let planner = Pulls { pull: vec![4.0, 1.0] };
        let frame = Frame { agents: vec![static_agent(8.0), static_agent(8.0)] };
        let (audit, plans, row) = ablation_pass(&planner, &frame, &PhysicsParams::default(), &[true, true], |batch, _| {
            batch.push_with(crate::planner::Fill::Drop, |_| true);
            batch.rows() - 1
        })
        .unwrap();
        assert_eq!((plans.rows(), row), (4, 3));
        assert_eq!(plans.plan(row), &[[10.0, 0.0], [20.0, 0.0]]);
        assert_eq!(audit.agents.len(), 2);
        // Relative influence: 4 m against a base plan of norm sqrt(10^2 + 15^2).
        let expected = 4.0 / libm::sqrt(325.0);
        assert!((relative_influence(&audit, 4.0) - expected).abs() < 1e-12);
    }

    #[test]
    fn agents_that_are_not_audited_get_no_row_and_no_influence_but_stay_in_the_scene() {
        // Agent 1 (pull 8 m) is not audited: no ablation row, influence 0,
        // and it does not set the normalisation; it still pulls every plan.
        let planner = Pulls { pull: vec![4.0, 8.0, 2.0] };
        let frame = Frame { agents: vec![static_agent(8.0), static_agent(8.0), static_agent(8.0)] };
        let (audit, plans, ()) = ablation_pass(&planner, &frame, &PhysicsParams::default(), &[true, false, true], |_, _| ()).unwrap();
        assert_eq!(plans.rows(), 3, "the full scene and two ablation rows");
        assert_eq!(audit.base_plan, vec![[10.0, 0.0], [6.0, 0.0]], "the skipped agent is in the scene");
        let raw: Vec<f64> = audit.agents.iter().map(|a| a.influence_raw_m).collect();
        let norm: Vec<f64> = audit.agents.iter().map(|a| a.influence).collect();
        let audited: Vec<bool> = audit.agents.iter().map(|a| a.audited).collect();
        assert_eq!((raw, norm, audited), (vec![4.0, 0.0, 2.0], vec![1.0, 0.0, 0.5], vec![true, false, true]));
    }

    #[test]
    fn a_planner_that_drops_rows_is_an_error() {
        struct Short;
        impl Planner for Short {
            type Scene = Frame;
            fn horizon(&self) -> usize {
                1
            }
            fn query_dim(&self) -> usize {
                0
            }
            fn queries(&self, _: &Frame, _: &mut Vec<f64>) {}
            fn plan_batch(&self, _: &Frame, _: &RemovalBatch) -> Result<PlanBatch, PlanError> {
                PlanBatch::new(1, vec![[1.0, 0.0]])
            }
        }
        let frame = Frame { agents: vec![static_agent(0.0)] };
        let err = audit_frame(&Short, &frame, &PhysicsParams::default()).unwrap_err();
        assert_eq!(err, PlanError::RowCount { expected: 2, got: 1 });
        assert_eq!(err.to_string(), "the batch has 2 rows but the planner returned plans for 1");
    }
}
