//! Auditing a SpurGen scene set with a mock planner, scene by scene.
//!
//! [`SetAudit`] is the one implementation of a set's audit: the ablation
//! pass of every scene ([`crate::method::influence::audit_frame`]) - and,
//! for sigma `rerender`, one more per other environment on the scene's
//! re-renders ([`crate::bench::spurgen::render_in`]) - then sigma over the
//! set in the chosen [`StabilityMode`] and the PCR scores. The bench runs it to the end in
//! one go ([`audit_set`]); the browser steps it a chunk at a time, so the
//! page can show progress and stay responsive, and gets the very same set.

use crate::bench::mock_planner::MockPlanner;
use crate::bench::spurgen::{Environment, N_ENVIRONMENTS, N_GROUPS, SpurScene, render_in};
use crate::method::influence::{FrameAudit, audit_frame};
use crate::method::pcr::score;
use crate::method::physics::PhysicsParams;
use crate::method::stability::{Stability, StabilityMode, dispersion};
use crate::method::tcm::{PROTOTYPES, Substitutes};
use crate::params::AuditParams;
use crate::planner::{PlanError, Planner};

/// An audited scene set: the scenes, their audits (scored), and the sigma
/// estimated over them.
#[derive(Debug, Clone)]
pub struct AuditedSet {
    pub scenes: Vec<SpurScene>,
    pub frames: Vec<FrameAudit>,
    /// The sigma the scores use, and its mode.
    pub mode: StabilityMode,
    pub stability: Stability,
    /// Per-agent sigma over the re-renders, when they were audited.
    pub rerender_sigma: Option<Vec<Vec<f64>>>,
    /// Agents ablated in all, re-renders included (the bench's timing).
    pub agents_ablated: usize,
}

impl AuditedSet {
    /// Sigma in another mode and the scores under it; `false` (nothing
    /// changed) for `rerender` when the re-renders were not audited.
    pub fn restabilize(&mut self, mode: StabilityMode, params: &AuditParams) -> bool {
        let Some(stability) = stability_of(mode, &self.frames, self.rerender_sigma.as_ref()) else { return false };
        self.mode = mode;
        self.stability = stability;
        self.rescore(params);
        true
    }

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
    mode: StabilityMode,
    /// The seed the re-renders are drawn with.
    seed: u64,
    scenes: Vec<SpurScene>,
    frames: Vec<FrameAudit>,
    rerender_sigma: Vec<Vec<f64>>,
    agents_ablated: usize,
}

impl SetAudit {
    /// A set of seed `seed`'s scenes to audit with sigma in `mode`.
    pub fn new(planner: MockPlanner, scenes: Vec<SpurScene>, physics: PhysicsParams, mode: StabilityMode, seed: u64) -> Self {
        let frames = Vec::with_capacity(scenes.len());
        Self { planner, physics, mode, seed, scenes, frames, rerender_sigma: Vec::new(), agents_ablated: 0 }
    }

    /// Audits up to `budget` more scenes (at least one); true once every
    /// scene is audited.
    pub fn step(&mut self, budget: usize) -> Result<bool, PlanError> {
        for _ in 0..budget.max(1) {
            let Some(scene) = self.scenes.get(self.frames.len()) else { break };
            let frame = audit_frame(&self.planner, scene, &self.physics)?;
            self.agents_ablated += frame.agents.len();
            if self.mode == StabilityMode::Rerender {
                let (sigma, ablated) = rerender_sigma(&self.planner, scene, &frame, &self.physics, self.seed)?;
                self.rerender_sigma.push(sigma);
                self.agents_ablated += ablated;
            }
            self.frames.push(frame);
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
        let rerender = (self.mode == StabilityMode::Rerender).then_some(self.rerender_sigma);
        let stability = stability_of(self.mode, &self.frames, rerender.as_ref())?;
        let mut set = AuditedSet {
            scenes: self.scenes,
            frames: self.frames,
            mode: self.mode,
            stability,
            rerender_sigma: rerender,
            agents_ablated: self.agents_ablated,
        };
        set.rescore(params);
        Some(set)
    }
}

/// Sigma of a set in `mode`; `None` for `rerender` without re-render sigma.
fn stability_of(mode: StabilityMode, frames: &[FrameAudit], rerender: Option<&Vec<Vec<f64>>>) -> Option<Stability> {
    Some(match mode {
        StabilityMode::None => Stability::none(N_GROUPS),
        StabilityMode::Class => Stability::estimate(frames, N_GROUPS, N_ENVIRONMENTS),
        StabilityMode::Rerender => Stability::PerAgent { sigma: rerender?.clone() },
    })
}

/// Each agent's sigma over the scene's renders in every environment: the
/// dispersion of its normalised influence (the scene's own audit for its
/// own environment, one ablation pass per other). An agent absent from a
/// render (a dropped tree) has one estimate fewer. Also returns the agents
/// the re-renders ablated.
fn rerender_sigma(
    planner: &MockPlanner,
    scene: &SpurScene,
    frame: &FrameAudit,
    physics: &PhysicsParams,
    seed: u64,
) -> Result<(Vec<f64>, usize), PlanError> {
    let mut ablated = 0;
    let mut influence: Vec<Vec<f64>> = frame.agents.iter().map(|a| vec![a.influence]).collect();
    for env in Environment::ALL.into_iter().filter(|&e| e != scene.environment) {
        let (render, index) = render_in(scene, env, seed);
        let audit = audit_frame(planner, &render, physics)?;
        ablated += audit.agents.len();
        for (values, at) in influence.iter_mut().zip(&index) {
            if let Some(a) = at.and_then(|k| audit.agents.get(k)) {
                values.push(a.influence);
            }
        }
    }
    Ok((influence.iter().map(|v| dispersion(v)).collect(), ablated))
}

/// Audits a scene set with one planner and scores it (sigma over the set).
pub fn audit_set(
    planner: &MockPlanner,
    scenes: Vec<SpurScene>,
    physics: &PhysicsParams,
    params: &AuditParams,
    mode: StabilityMode,
    seed: u64,
) -> Result<AuditedSet, PlanError> {
    let mut session = SetAudit::new(*planner, scenes, *physics, mode, seed);
    session.step(usize::MAX)?;
    session.finish(params).ok_or_else(|| PlanError::Backend("the set audit stopped before its last scene".into()))
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    use crate::bench::mock_planner::PlannerVariant;
    use crate::bench::spurgen::{Category, SpurGenConfig, generate};
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn stepping_in_chunks_gives_the_set_of_one_go() {
        let planner = MockPlanner::new(PlannerVariant::Default);
        let scenes = generate(&SpurGenConfig::clean(30, 4));
        let params = AuditParams::default();
        let whole = audit_set(&planner, scenes.clone(), &PhysicsParams::default(), &params, StabilityMode::Rerender, 4).unwrap();
        let mut session = SetAudit::new(planner, scenes, PhysicsParams::default(), StabilityMode::Rerender, 4);
        let mut steps = 0;
        while !session.step(7).unwrap() {
            steps += 1;
            assert!(session.clone().finish(&params).is_none(), "an unfinished set has no scores");
        }
        assert_eq!((steps, session.progress()), (4, (30, 30)));
        let stepped = session.finish(&params).unwrap();
        assert_eq!(stepped.frames, whole.frames);
        assert_eq!(stepped.stability, whole.stability);
        assert_eq!(stepped.rerender_sigma, whole.rerender_sigma);
        assert_eq!(whole.agent_count(), whole.scenes.iter().map(|s| s.perceived.len()).sum::<usize>());
    }

    #[test]
    fn rescoring_equals_a_fresh_audit() {
        let planner = MockPlanner::new(PlannerVariant::Strong);
        let scenes = generate(&SpurGenConfig::clean(24, 1));
        let low = AuditParams::new(0.3, 0.1, 0.7, 0.5).unwrap();
        for mode in StabilityMode::ALL {
            let mut set = audit_set(&planner, scenes.clone(), &PhysicsParams::default(), &AuditParams::default(), mode, 1).unwrap();
            set.rescore(&low);
            let fresh = audit_set(&planner, scenes.clone(), &PhysicsParams::default(), &low, mode, 1).unwrap();
            assert_eq!(set.frames, fresh.frames);
        }
    }

    #[test]
    fn a_mode_switch_equals_an_audit_in_that_mode() {
        let planner = MockPlanner::new(PlannerVariant::Default);
        let scenes = generate(&SpurGenConfig::clean(24, 2));
        let params = AuditParams::default();
        let physics = PhysicsParams::default();
        let rerendered = audit_set(&planner, scenes.clone(), &physics, &params, StabilityMode::Rerender, 2).unwrap();
        for mode in [StabilityMode::None, StabilityMode::Class] {
            let mut switched = rerendered.clone();
            assert!(switched.restabilize(mode, &params));
            let direct = audit_set(&planner, scenes.clone(), &physics, &params, mode, 2).unwrap();
            assert_eq!((switched.frames, switched.stability), (direct.frames.clone(), direct.stability.clone()));
            // Without the re-renders there is no way back to `rerender`.
            let mut plain = direct;
            assert!(!plain.restabilize(StabilityMode::Rerender, &params));
            assert_eq!(plain.mode, mode);
        }
        // Under `none` sigma is 0 everywhere; under `rerender` the sunny
        // billboard, whose shortcut is off in the other two renders, has sigma 1.
        let none = audit_set(&planner, scenes.clone(), &physics, &params, StabilityMode::None, 2).unwrap();
        assert!(none.frames.iter().flat_map(|f| &f.agents).all(|a| a.sigma == 0.0));
        let mut sunny_billboards = 0;
        for (scene, frame) in rerendered.scenes.iter().zip(&rerendered.frames) {
            for (t, a) in scene.truth.iter().zip(&frame.agents) {
                if t.category == Category::Billboard && scene.environment == Environment::Sunny && a.influence > 0.0 {
                    sunny_billboards += 1;
                    assert!((a.sigma - 1.0).abs() < 1e-12, "a sunny billboard's influence vanishes in rain and at night");
                }
            }
        }
        assert!(sunny_billboards > 0);
    }
}
