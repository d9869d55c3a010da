//! Auditing a SpurGen scene set with a mock planner, scene by scene.
//!
//! [`SetAudit`] is the one implementation of a set's audit: the ablation
//! pass of every scene ([`crate::method::influence::audit_frame`]), then
//! sigma over the set and the PCR scores. The bench runs it to the end in
//! one go ([`audit_set`]); the browser steps it a chunk at a time, so the
//! page can show progress and stay responsive, and gets the very same set.

use crate::bench::mock_planner::MockPlanner;
use crate::bench::spurgen::{N_ENVIRONMENTS, N_GROUPS, SpurScene};
use crate::method::influence::{FrameAudit, audit_frame};
use crate::method::pcr::score;
use crate::method::physics::PhysicsParams;
use crate::method::stability::Stability;
use crate::method::tcm::Substitutes;
use crate::params::AuditParams;
use crate::planner::{PlanError, Planner};

/// Size of the prototype dictionary of the backdoor-style TCM.
pub const PROTOTYPES: usize = 4;

/// An audited scene set: the scenes, their audits (scored), and the sigma
/// estimated over them.
#[derive(Debug, Clone)]
pub struct AuditedSet {
    pub scenes: Vec<SpurScene>,
    pub frames: Vec<FrameAudit>,
    pub stability: Stability,
}

impl AuditedSet {
    /// Re-threshold without re-ablation: PCR scores and flags under `params`.
    pub fn rescore(&mut self, params: &AuditParams) {
        score(&mut self.frames, params, &self.stability);
    }

    /// Number of audited agents.
    pub fn agent_count(&self) -> usize {
        self.frames.iter().map(|f| f.agents.len()).sum()
    }

    /// The mean query and the `PROTOTYPES`-prototype dictionary of the set's
    /// queries, for the non-null removal operators (k-means seeded by `seed`).
    pub fn substitutes(&self, planner: &MockPlanner, seed: u64) -> Substitutes {
        let mut queries = Vec::new();
        for s in &self.scenes {
            planner.queries(s, &mut queries);
        }
        Substitutes::fit(&queries, planner.query_dim(), PROTOTYPES, seed)
    }
}

/// A scene set being audited.
#[derive(Debug, Clone)]
pub struct SetAudit {
    planner: MockPlanner,
    physics: PhysicsParams,
    scenes: Vec<SpurScene>,
    frames: Vec<FrameAudit>,
}

impl SetAudit {
    pub fn new(planner: MockPlanner, scenes: Vec<SpurScene>, physics: PhysicsParams) -> Self {
        let frames = Vec::with_capacity(scenes.len());
        Self { planner, physics, scenes, frames }
    }

    /// Audits up to `budget` more scenes (at least one); true once every
    /// scene is audited.
    pub fn step(&mut self, budget: usize) -> Result<bool, PlanError> {
        for _ in 0..budget.max(1) {
            let Some(scene) = self.scenes.get(self.frames.len()) else { break };
            self.frames.push(audit_frame(&self.planner, scene, &self.physics)?);
        }
        Ok(self.is_done())
    }

    pub fn is_done(&self) -> bool {
        self.frames.len() == self.scenes.len()
    }

    /// Scenes audited so far, and in all.
    pub fn progress(&self) -> (usize, usize) {
        (self.frames.len(), self.scenes.len())
    }

    /// Sigma over the set and PCR under `params`; `None` until every scene
    /// is audited.
    pub fn finish(self, params: &AuditParams) -> Option<AuditedSet> {
        if !self.is_done() {
            return None;
        }
        let stability = Stability::estimate(&self.frames, N_GROUPS, N_ENVIRONMENTS);
        let mut set = AuditedSet { scenes: self.scenes, frames: self.frames, stability };
        set.rescore(params);
        Some(set)
    }
}

/// Audits a scene set with one planner and scores it (sigma over the set).
pub fn audit_set(
    planner: &MockPlanner,
    scenes: Vec<SpurScene>,
    physics: &PhysicsParams,
    params: &AuditParams,
) -> Result<AuditedSet, PlanError> {
    let mut session = SetAudit::new(*planner, scenes, *physics);
    session.step(usize::MAX)?;
    session.finish(params).ok_or_else(|| PlanError::Backend("the set audit stopped before its last scene".into()))
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    use crate::bench::mock_planner::PlannerVariant;
    use crate::bench::spurgen::{SpurGenConfig, generate};
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn stepping_in_chunks_gives_the_set_of_one_go() {
        let planner = MockPlanner::new(PlannerVariant::Default);
        let scenes = generate(&SpurGenConfig { scenes: 30, seed: 4, noise: 0.0 });
        let params = AuditParams::default();
        let whole = audit_set(&planner, scenes.clone(), &PhysicsParams::default(), &params).unwrap();
        let mut session = SetAudit::new(planner, scenes, PhysicsParams::default());
        let mut steps = 0;
        while !session.step(7).unwrap() {
            steps += 1;
            assert!(session.clone().finish(&params).is_none(), "an unfinished set has no scores");
        }
        assert_eq!((steps, session.progress()), (4, (30, 30)));
        let stepped = session.finish(&params).unwrap();
        assert_eq!(stepped.frames, whole.frames);
        assert_eq!(stepped.stability, whole.stability);
        assert_eq!(whole.agent_count(), whole.scenes.iter().map(|s| s.perceived.len()).sum::<usize>());
    }

    #[test]
    fn rescoring_equals_a_fresh_audit() {
        let planner = MockPlanner::new(PlannerVariant::Strong);
        let scenes = generate(&SpurGenConfig { scenes: 24, seed: 1, noise: 0.0 });
        let low = AuditParams::new(0.3, 0.1, 0.7, 0.5).unwrap();
        let mut set = audit_set(&planner, scenes.clone(), &PhysicsParams::default(), &AuditParams::default()).unwrap();
        set.rescore(&low);
        let fresh = audit_set(&planner, scenes, &PhysicsParams::default(), &low).unwrap();
        assert_eq!(set.frames, fresh.frames);
    }
}
