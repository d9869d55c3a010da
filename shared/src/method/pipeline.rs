//! The audit of real frames in two stages, as `cadet audit` and the server
//! run it over a stream of frames:
//!
//! 1. [`stage_one`]: one batched call per frame (full scene, one row per
//!    ablated agent, and the base CSI-rho deletion) gives raw, normalised and
//!    relative influence and rho.
//! 2. Over the whole set, [`crate::method::stability::Stability::estimate`] gives sigma and
//!    [`crate::method::pcr::score`] the PCR flags (sigma needs every frame, so the
//!    flags exist only after stage 1 has seen the set).
//! 3. [`stage_two`]: one more batched call per frame plans the TCM and probe
//!    rows: PCR-TCM, influence-TCM and their CSI-rho deletions. A set that
//!    removes nothing gets no row (its plan is stage 1's base plan), and a
//!    frame where every set is empty makes no call.
//! 4. [`internal_effect`] (optional diagnostic): one call with every unmasked
//!    agent ablated on top of the PCR mask, for frames where PCR flagged.
//!
//! [`SummaryAccumulator`] folds the frame records into summary.json.

use std::collections::BTreeMap;

use crate::method::criteria::relied_upon;
use crate::method::influence::{FrameAudit, ablation_pass, relative_influence};
use crate::method::physics::{PhysicsParams, Reach};
use crate::method::stability::StabilityMode;
use crate::method::tcm::{Masking, RemovalOperator, RowSpan, merged_plan};
use crate::metrics::plan_distance;
use crate::openloop::{CompleteFrame, OpenLoopAccumulator, OpenLoopTruth, step_errors};
use crate::params::{AuditParams, MinScore};
use crate::planner::{PlanError, Planner, RemovalBatch, plan_rows, same_horizon};
use crate::record::{AgentRecord, CsiRho, FlagsPerFrame, FrameRecord, Internal, OpenLoopVariants, Summary};
use crate::scene::AuditScene;
use crate::stats::ExactSum;

/// What a real frame tells the pipeline beyond [`AuditScene`].
pub trait FrameInfo: AuditScene {
    fn frame_id(&self) -> &str;
    fn environment_name(&self) -> &str;
    fn class_name(&self, index: usize) -> &str;
    /// The logged trajectory and future boxes, when the frame has them.
    fn open_loop_truth(&self) -> Option<&OpenLoopTruth>;
}

/// What stage 1 learns of a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct StageOne {
    pub audit: FrameAudit,
    /// `d(a, a without {rho < rho_lo})` for the base planner. The deletion
    /// needs only rho, known before any call, so it rides in the first batch
    /// when the removal operator is known then (`None`: stage 2 plans it).
    pub csi_rho_base: Option<f64>,
}

/// Stage 1 of one frame: one batched call with the full scene, one row per
/// audited agent (detection score at least `min_score`), and the base
/// CSI-rho deletion (of the audited agents with rho < rho_lo).
pub fn stage_one<P>(
    planner: &P,
    scene: &P::Scene,
    physics: &PhysicsParams,
    params: &AuditParams,
    min_score: MinScore,
    masking: Option<&Masking<'_>>,
) -> Result<StageOne, PlanError>
where
    P: Planner,
    P::Scene: AuditScene,
{
    let audited: Vec<bool> = scene.agents().iter().map(|a| min_score.audits(a.confidence)).collect();
    let (audit, plans, span_rho) = ablation_pass(planner, scene, physics, &audited, |batch, priors| {
        masking.map(|m| {
            let implausible: Vec<bool> = priors.iter().zip(&audited).map(|(t, &audited)| audited && params.implausible(t.rho)).collect();
            let reg = m.register(batch);
            m.push_removal(batch, &reg, &implausible)
        })
    })?;
    // A deletion of nothing is the full scene: distance 0, with no row.
    let csi_rho_base = span_rho.map(|span| span.map_or(0.0, |span| plan_distance(plans.plan(0), &merged_plan(&plans, span))));
    Ok(StageOne { audit, csi_rho_base })
}

/// Stage 2 of one frame whose audit has been scored: one batched call with
/// PCR-TCM, influence-TCM and their CSI-rho deletions (the TCM pass of the
/// paper's Algorithm 1). `influence_rel_tcm` is left empty; [`internal_effect`]
/// fills it.
pub fn stage_two<P>(
    planner: &P,
    scene: &P::Scene,
    first: &StageOne,
    params: &AuditParams,
    masking: &Masking<'_>,
) -> Result<FrameRecord, PlanError>
where
    P: Planner,
    P::Scene: FrameInfo,
{
    let audit = &first.audit;
    let n = audit.agents.len();
    let pcr: Vec<bool> = audit.flags();
    let influence_only: Vec<bool> = audit.agents.iter().map(|a| a.audited && relied_upon(a, params)).collect();
    let implausible: Vec<bool> = audit.agents.iter().map(|a| a.audited && params.implausible(a.physics.rho)).collect();
    let union = |a: &[bool], b: &[bool]| -> Vec<bool> { a.iter().zip(b).map(|(x, y)| *x || *y).collect() };
    let pcr_rho = union(&pcr, &implausible);
    let influence_rho = union(&influence_only, &implausible);

    // A set that removes nothing is the full scene: it gets no row, and its
    // plan is stage 1's base plan, not a row planned here, which a head can
    // give within float noise of it in a batch of another size (so with
    // nothing flagged the TCM plan is the base plan, a CSI-rho that deletes
    // nothing is 0, and a frame where every set is empty makes no call).
    let mut batch = RemovalBatch::new(n);
    let reg = masking.register(&mut batch);
    let span_pcr = masking.push_removal(&mut batch, &reg, &pcr);
    let span_infl = masking.push_removal(&mut batch, &reg, &influence_only);
    let span_pcr_rho = masking.push_removal(&mut batch, &reg, &pcr_rho);
    let span_infl_rho = masking.push_removal(&mut batch, &reg, &influence_rho);
    let span_base_rho = first.csi_rho_base.is_none().then(|| masking.push_removal(&mut batch, &reg, &implausible)).flatten();
    let base = &audit.base_plan;
    let plans = if batch.rows() == 0 {
        None
    } else {
        let plans = plan_rows(planner, scene, &batch)?;
        same_horizon(&plans, base)?;
        Some(plans)
    };
    let plan_of = |span: Option<RowSpan>| match (span, &plans) {
        (Some(span), Some(plans)) => merged_plan(plans, span),
        _ => base.clone(),
    };
    let plan_tcm = plan_of(span_pcr);
    let plan_infl = plan_of(span_infl);
    let csi = CsiRho {
        base: first.csi_rho_base.unwrap_or_else(|| plan_distance(base, &plan_of(span_base_rho))),
        influence_tcm: plan_distance(&plan_infl, &plan_of(span_infl_rho)),
        pcr_tcm: plan_distance(&plan_tcm, &plan_of(span_pcr_rho)),
    };
    let agents = audit
        .agents
        .iter()
        .enumerate()
        .map(|(i, a)| {
            let state = &scene.agents()[i];
            AgentRecord {
                index: i,
                class: scene.class_name(i).to_string(),
                score: a.physics.confidence,
                path_relevance: a.physics.path_relevance,
                ttc_s: a.physics.ttc_s,
                urgency: a.physics.urgency,
                class_weight: a.physics.class_weight,
                rho: a.physics.rho,
                influence_raw_m: a.influence_raw_m,
                influence: a.influence,
                // An agent that is not audited has no raw influence, so none here.
                influence_rel: relative_influence(audit, a.influence_raw_m),
                influence_rel_tcm: None,
                sigma: a.sigma,
                pcr: a.pcr,
                flagged: a.flagged,
                protected: a.protected,
                flagged_influence_only: influence_only[i],
                audited: a.audited,
                below_min_influence: a.below_min_influence,
                x_m: state.x_m,
                y_m: state.y_m,
                length_m: state.length_m,
                width_m: state.width_m,
                yaw_rad: state.yaw_rad,
            }
        })
        .collect();
    Ok(FrameRecord {
        frame_id: scene.frame_id().to_string(),
        environment: scene.environment_name().to_string(),
        n_agents: n,
        n_skipped: audit.agents.iter().filter(|a| !a.audited).count(),
        plan_base: base.clone(),
        plan_tcm,
        plan_influence_tcm: plan_infl,
        agents,
        csi_rho_distance: csi,
        gt_plan: scene.open_loop_truth().map(|t| t.gt_plan.clone()),
    })
}

/// The internal effect of TCM (paper Sec. VI-F), a diagnostic beyond the
/// audit: every unmasked agent ablated on top of the PCR mask, in one
/// batched call, filling each record agent's `influence_rel_tcm`. With
/// nothing flagged those rows would repeat stage 1's, so stage 1's
/// influences are copied instead and no call is made. Returns whether the
/// planner was called.
pub fn internal_effect<P>(
    planner: &P,
    scene: &P::Scene,
    first: &StageOne,
    record: &mut FrameRecord,
    masking: &Masking<'_>,
) -> Result<bool, PlanError>
where
    P: Planner,
    P::Scene: FrameInfo,
{
    let audit = &first.audit;
    let pcr = audit.flags();
    if !pcr.iter().any(|&f| f) {
        for (r, a) in record.agents.iter_mut().zip(&audit.agents) {
            r.influence_rel_tcm = a.audited.then(|| relative_influence(audit, a.influence_raw_m));
        }
        return Ok(false);
    }
    let n = pcr.len();
    let mut batch = RemovalBatch::new(n);
    let reg = masking.register(&mut batch);
    let span_tcm = masking.push(&mut batch, &reg, &pcr);
    let spans: Vec<Option<RowSpan>> = (0..n)
        .map(|j| {
            (!pcr[j] && audit.agents[j].audited).then(|| {
                let mut mask = pcr.clone();
                mask[j] = true;
                masking.push(&mut batch, &reg, &mask)
            })
        })
        .collect();
    let plans = plan_rows(planner, scene, &batch)?;
    same_horizon(&plans, &record.plan_base)?;
    let tcm = merged_plan(&plans, span_tcm);
    for (r, span) in record.agents.iter_mut().zip(spans) {
        r.influence_rel_tcm = span.map(|s| plan_distance(&tcm, &merged_plan(&plans, s)));
    }
    Ok(true)
}

/// Folds frame records into the summary.
#[derive(Debug, Clone)]
pub struct SummaryAccumulator {
    params: AuditParams,
    min_score: MinScore,
    stability: StabilityMode,
    reach: Reach,
    removal: RemovalOperator,
    sigma_by_class: BTreeMap<String, f64>,
    frames: usize,
    agents: usize,
    agents_skipped: usize,
    causal: Tally,
    spurious: Tally,
    max_spurious: Tally,
    flags_pcr: usize,
    flags_infl: usize,
    /// CSI-rho distances summed: base, influence-TCM, PCR-TCM.
    csi: [ExactSum; 3],
    open_loop: [OpenLoopAccumulator; 3],
    /// Frames with a logged trajectory too short or invalid before 3 s.
    open_loop_incomplete: usize,
    flagged_before: Tally,
    causal_after: Tally,
    region_before: Tally,
    region_after: Tally,
}

/// A summed statistic and its count. The sum is exact, so the same records
/// give the same summary in any order.
#[derive(Debug, Clone, Default)]
struct Tally {
    sum: ExactSum,
    count: usize,
}

fn push(cell: &mut Tally, v: f64) {
    cell.sum.add(v);
    cell.count += 1;
}

fn mean(cell: &Tally) -> f64 {
    if cell.count == 0 { 0.0 } else { cell.sum.value() / cell.count as f64 }
}

impl SummaryAccumulator {
    pub fn new(params: AuditParams, min_score: MinScore, stability: StabilityMode) -> Self {
        Self {
            params,
            min_score,
            stability,
            reach: Reach::default(),
            removal: RemovalOperator::Null,
            sigma_by_class: BTreeMap::new(),
            frames: 0,
            agents: 0,
            agents_skipped: 0,
            causal: Tally::default(),
            spurious: Tally::default(),
            max_spurious: Tally::default(),
            flags_pcr: 0,
            flags_infl: 0,
            csi: Default::default(),
            open_loop: Default::default(),
            open_loop_incomplete: 0,
            flagged_before: Tally::default(),
            causal_after: Tally::default(),
            region_before: Tally::default(),
            region_after: Tally::default(),
        }
    }

    pub fn add(&mut self, record: &FrameRecord, truth: Option<&OpenLoopTruth>) {
        self.frames += 1;
        self.agents += record.agents.len();
        let mut max_spurious: Option<f64> = None;
        self.agents_skipped += record.agents.iter().filter(|a| !a.audited).count();
        // Agents below the minimum score are in no statistic.
        for a in record.agents.iter().filter(|a| a.audited) {
            self.sigma_by_class.entry(a.class.clone()).or_insert(a.sigma);
            if a.flagged {
                self.flags_pcr += 1;
                push(&mut self.flagged_before, a.influence_rel);
            }
            if a.flagged_influence_only {
                self.flags_infl += 1;
            }
            if self.params.protects(a.rho) {
                push(&mut self.causal, a.influence_rel);
                if let Some(after) = a.influence_rel_tcm {
                    push(&mut self.causal_after, after);
                }
            }
            if self.params.implausible(a.rho) {
                push(&mut self.spurious, a.influence_rel);
                max_spurious = Some(max_spurious.map_or(a.influence_rel, |m: f64| m.max(a.influence_rel)));
                if !a.flagged {
                    push(&mut self.region_before, a.influence_rel);
                    if let Some(after) = a.influence_rel_tcm {
                        push(&mut self.region_after, after);
                    }
                }
            }
        }
        if let Some(m) = max_spurious {
            push(&mut self.max_spurious, m);
        }
        let d = &record.csi_rho_distance;
        for (sum, distance) in self.csi.iter_mut().zip([d.base, d.influence_tcm, d.pcr_tcm]) {
            sum.add(distance);
        }
        if let Some(t) = truth {
            // A frame enters all three variants or none, so they are over one set of frames.
            let errors = [&record.plan_base, &record.plan_influence_tcm, &record.plan_tcm].map(|plan| step_errors(plan, t));
            match errors.iter().map(|e| CompleteFrame::new(e, t.timestep_s)).collect::<Option<Vec<_>>>() {
                Some(frames) => {
                    for (acc, frame) in self.open_loop.iter_mut().zip(&frames) {
                        acc.add(frame);
                    }
                }
                None => self.open_loop_incomplete += 1,
            }
        }
    }

    /// The reach the run's prior used, for the summary (default: closing).
    #[must_use]
    pub fn with_reach(self, reach: Reach) -> Self {
        Self { reach, ..self }
    }

    /// The removal operator of the run's TCM, for the summary (default: mask).
    #[must_use]
    pub fn with_removal(self, removal: RemovalOperator) -> Self {
        Self { removal, ..self }
    }

    pub fn finish(&self) -> Summary {
        let n = self.frames.max(1) as f64;
        // A mean over no agent is undefined: null, never 0.
        let (causal, spurious) =
            ((self.causal.count > 0).then(|| mean(&self.causal)), (self.spurious.count > 0).then(|| mean(&self.spurious)));
        Summary {
            frames: self.frames,
            frames_not_audited: Vec::new(),
            agents: self.agents,
            min_score: self.min_score.value(),
            agents_skipped: self.agents_skipped,
            stability: self.stability,
            min_influence_m: self.params.min_influence_m(),
            reach: self.reach,
            removal: self.removal,
            dictionary: None,
            sigma_by_class: self.sigma_by_class.clone(),
            influence_causal: causal,
            influence_spurious: spurious,
            influence_ratio: match (causal, spurious) {
                (Some(causal), Some(spurious)) if spurious > 0.0 => Some(causal / spurious),
                _ => None,
            },
            max_spurious_influence_per_frame: mean(&self.max_spurious),
            flags_per_frame: FlagsPerFrame { pcr: self.flags_pcr as f64 / n, influence_only: self.flags_infl as f64 / n },
            csi_rho: CsiRho {
                base: 1.0 - self.csi[0].value() / n,
                influence_tcm: 1.0 - self.csi[1].value() / n,
                pcr_tcm: 1.0 - self.csi[2].value() / n,
            },
            open_loop: match self.open_loop.each_ref().map(OpenLoopAccumulator::metrics) {
                [Some(base), Some(influence_tcm), Some(pcr_tcm)] => Some(OpenLoopVariants { base, influence_tcm, pcr_tcm }),
                _ => None,
            },
            open_loop_frames: self.open_loop[0].frames().0,
            open_loop_collision_frames: self.open_loop[0].frames().1,
            open_loop_frames_incomplete: self.open_loop_incomplete,
            internal: Internal {
                flagged_before: (self.flagged_before.count > 0).then(|| mean(&self.flagged_before)),
                // The internal effect's "before" of the causal agents is
                // `influence_causal` itself: one statistic, two keys of DESIGN §2.
                causal_before: causal,
                causal_after: (self.causal_after.count > 0).then(|| mean(&self.causal_after)),
                spurious_region_before: (self.region_before.count > 0).then(|| mean(&self.region_before)),
                spurious_region_after: (self.region_after.count > 0).then(|| mean(&self.region_after)),
                n_flagged: self.flagged_before.count,
                n_causal: self.causal.count,
                n_spurious_region: self.region_before.count,
            },
            audit_ms_per_frame: None,
            plan_ms_single: None,
            internal_ms_per_frame: None,
            n_causal: self.causal.count,
            n_spurious: self.spurious.count,
        }
    }
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use std::cell::Cell;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    use super::*;
    use crate::method::influence::tests::{Frame, Pulls, static_agent};
    use crate::method::pcr::score;
    use crate::method::stability::Stability;
    use crate::method::tcm::{RemovalOperator, Substitutes};
    use crate::planner::PlanBatch;

    impl FrameInfo for Frame {
        fn frame_id(&self) -> &'static str {
            "frame-0"
        }
        fn environment_name(&self) -> &'static str {
            "env-1"
        }
        fn class_name(&self, index: usize) -> &str {
            if index == 1 { "pedestrian" } else { "car" }
        }
        fn open_loop_truth(&self) -> Option<&OpenLoopTruth> {
            None
        }
    }

    /// [`Pulls`], counting its batched calls.
    struct Counted {
        inner: Pulls,
        calls: Cell<usize>,
    }

    impl Planner for Counted {
        type Scene = Frame;
        fn horizon(&self) -> usize {
            self.inner.horizon()
        }
        fn query_dim(&self) -> usize {
            self.inner.query_dim()
        }
        fn queries(&self, scene: &Frame, out: &mut Vec<f64>) {
            self.inner.queries(scene, out);
        }
        fn plan_batch(&self, scene: &Frame, batch: &RemovalBatch) -> Result<PlanBatch, PlanError> {
            self.calls.set(self.calls.get() + 1);
            self.inner.plan_batch(scene, batch)
        }
    }

    /// Agent 0 off the path and relied upon (pull 4 m), agent 1 in the path
    /// (pull 2 m), agent 2 off the path and ignored. The base plan's last
    /// waypoint is 20 - 6 = 14 m ahead.
    fn planted(pull: Vec<f64>) -> (Counted, Frame) {
        let frame = Frame { agents: vec![static_agent(8.0), static_agent(0.0), static_agent(8.0)] };
        (Counted { inner: Pulls { pull }, calls: Cell::new(0) }, frame)
    }

    /// Stage 1 under null removal, then the set's scoring (one frame, sigma
    /// 0), as the runner does; `check` gets the planner, frame, stage-1
    /// result and masking.
    fn audited<R>(pull: Vec<f64>, check: impl FnOnce(&Counted, &Frame, &StageOne, &Masking<'_>) -> R) -> R {
        let (planner, frame) = planted(pull);
        let substitutes = Substitutes { dim: 1, mean: vec![0.0], prototypes: Vec::new() };
        let masking = Masking { operator: RemovalOperator::Null, substitutes: &substitutes };
        let first = scored(&planner, &frame, Some(&masking));
        check(&planner, &frame, &first, &masking)
    }

    fn scored(planner: &Counted, frame: &Frame, masking: Option<&Masking<'_>>) -> StageOne {
        let params = AuditParams::default();
        let mut first = stage_one(planner, frame, &PhysicsParams::default(), &params, MinScore::ALL, masking).unwrap();
        let mut audits = vec![first.audit.clone()];
        score(&mut audits, &params, &Stability::none(2));
        first.audit = audits.remove(0);
        first
    }

    const BASE_NORM_M: f64 = 17.204_650_534_085_253; // sqrt(10^2 + 14^2)

    #[test]
    fn stage_one_is_one_call_and_carries_the_base_deletion() {
        audited(vec![4.0, 2.0, 0.0], |planner, _, first, _| {
            assert_eq!(planner.calls.get(), 1, "full scene, three ablations and the deletion in one batch");
            let influence: Vec<f64> = first.audit.agents.iter().map(|a| a.influence).collect();
            assert_eq!(influence, vec![1.0, 0.5, 0.0]);
            // Deleting the two implausible agents (rho 0 off the path) moves the last waypoint 14 -> 18 m.
            assert_eq!(first.csi_rho_base, Some(4.0 / BASE_NORM_M));
            assert_eq!(first.audit.flags(), vec![true, false, false], "PCR = 1 * (1 - 0) * 1 > 0.5 for agent 0 only");
            assert!(first.audit.agents[1].protected && first.audit.agents[1].pcr == 0.0);
        });
    }

    #[test]
    fn stage_two_masks_the_flags_and_records_every_number() {
        let record = audited(vec![4.0, 2.0, 0.0], |planner, frame, first, masking| {
            let record = stage_two(planner, frame, first, &AuditParams::default(), masking).unwrap();
            assert_eq!(planner.calls.get(), 2);
            record
        });
        assert_eq!((record.frame_id.as_str(), record.environment.as_str(), record.n_agents), ("frame-0", "env-1", 3));
        assert_eq!(record.plan_base, vec![[10.0, 0.0], [14.0, 0.0]]);
        assert_eq!(record.plan_tcm, vec![[10.0, 0.0], [18.0, 0.0]], "agent 0 masked");
        // I = 0.5 for agent 1 is not above theta: influence-only flags agent 0 too.
        assert_eq!(record.plan_influence_tcm, record.plan_tcm);
        let flags: Vec<(bool, bool, bool)> = record.agents.iter().map(|a| (a.flagged, a.protected, a.flagged_influence_only)).collect();
        assert_eq!(flags, vec![(true, false, true), (false, true, false), (false, false, false)]);
        assert_eq!(record.agents[1].class, "pedestrian");
        assert_eq!(record.agents[0].influence_rel, 4.0 / BASE_NORM_M);
        assert_eq!(record.agents[1].influence_rel, 2.0 / BASE_NORM_M);
        assert_eq!(record.csi_rho_distance, CsiRho { base: 4.0 / BASE_NORM_M, influence_tcm: 0.0, pcr_tcm: 0.0 });
        assert!(record.agents.iter().all(|a| a.influence_rel_tcm.is_none()));
        assert_eq!(record.gt_plan, None);
    }

    #[test]
    fn without_a_stage_one_deletion_stage_two_plans_it() {
        let (planner, frame) = planted(vec![4.0, 2.0, 0.0]);
        let substitutes = Substitutes { dim: 1, mean: vec![0.0], prototypes: Vec::new() };
        let mean = Masking { operator: RemovalOperator::Mean, substitutes: &substitutes };
        let first = scored(&planner, &frame, None);
        assert_eq!(first.csi_rho_base, None);
        let record = stage_two(&planner, &frame, &first, &AuditParams::default(), &mean).unwrap();
        // The test planner ignores what replaces an agent: the same deletion as stage 1 would give.
        assert_eq!(record.csi_rho_distance.base, 4.0 / BASE_NORM_M);
    }

    /// Stages 1 and 2 and the internal effect; the record and the planner calls made.
    fn with_internal_effect(pull: Vec<f64>) -> (FrameRecord, bool, usize) {
        audited(pull, |planner, frame, first, masking| {
            let mut record = stage_two(planner, frame, first, &AuditParams::default(), masking).unwrap();
            let called = internal_effect(planner, frame, first, &mut record, masking).unwrap();
            (record, called, planner.calls.get())
        })
    }

    #[test]
    fn internal_effect_ablates_the_unmasked_agents_under_the_mask() {
        let (record, called, calls) = with_internal_effect(vec![4.0, 2.0, 0.0]);
        assert!(called && calls == 3);
        let tcm_norm = libm::sqrt(10.0 * 10.0 + 18.0 * 18.0);
        let after: Vec<Option<f64>> = record.agents.iter().map(|a| a.influence_rel_tcm).collect();
        // Under the mask agent 1 still moves the plan 2 m (18 -> 20), agent 2 not at all.
        assert_eq!(after, vec![None, Some(2.0 / tcm_norm), Some(0.0)]);
    }

    /// [`Pulls`] whose plans move by a nanometre per row of the batch: a head
    /// whose output depends, within float noise, on the size of the call.
    /// Counts the rows of its last call.
    struct BatchNoise(Pulls, Cell<usize>);

    impl Planner for BatchNoise {
        type Scene = Frame;
        fn horizon(&self) -> usize {
            self.0.horizon()
        }
        fn query_dim(&self) -> usize {
            self.0.query_dim()
        }
        fn queries(&self, scene: &Frame, out: &mut Vec<f64>) {
            self.0.queries(scene, out);
        }
        fn plan_batch(&self, scene: &Frame, batch: &RemovalBatch) -> Result<PlanBatch, PlanError> {
            let plans = self.0.plan_batch(scene, batch)?;
            self.1.set(plans.rows());
            let shift = plans.rows() as f64 * 1e-9;
            let points = (0..plans.rows()).flat_map(|r| plans.plan(r).iter().map(|p| [p[0] + shift, p[1]]).collect::<Vec<_>>()).collect();
            PlanBatch::new(plans.horizon(), points)
        }
    }

    #[test]
    fn a_set_that_removes_nothing_plans_the_base_plan_whatever_the_batch_noise() {
        // Only the in-path agent pulls: it is protected, nothing is flagged;
        // the off-path agents 0 and 2 are implausible (the CSI-rho deletion).
        let frame = Frame { agents: vec![static_agent(8.0), static_agent(0.0), static_agent(8.0)] };
        let planner = BatchNoise(Pulls { pull: vec![0.0, 2.0, 0.0] }, Cell::new(0));
        let substitutes = Substitutes { dim: 1, mean: vec![0.5], prototypes: vec![vec![0.5]] };
        for operator in [RemovalOperator::Null, RemovalOperator::Mean] {
            let masking = Masking { operator, substitutes: &substitutes };
            let params = AuditParams::default();
            let mut first = stage_one(&planner, &frame, &PhysicsParams::default(), &params, MinScore::ALL, None).unwrap();
            let mut audits = vec![first.audit.clone()];
            score(&mut audits, &params, &Stability::none(2));
            first.audit = audits.remove(0);
            let record = stage_two(&planner, &frame, &first, &params, &masking).unwrap();
            assert!(record.agents.iter().all(|a| !a.flagged), "{operator:?}");
            assert_eq!(record.plan_tcm, record.plan_base, "{operator:?}: nothing flagged, the base plan");
            // Influence-only flags the pulling agent: its plan is planned, noise and all.
            assert!(record.agents[1].flagged_influence_only && record.plan_influence_tcm != record.plan_base, "{operator:?}");
            // One row each for influence-only, the two CSI-rho unions and the
            // base deletion of agents 0 and 2; none for the empty PCR set.
            assert_eq!(planner.1.get(), 4, "{operator:?}");
        }
    }

    #[test]
    fn a_frame_where_every_set_is_empty_makes_no_stage_two_call() {
        // Two agents in the path, neither moving the plan: nothing is
        // flagged by either method and nothing is implausible.
        let frame = Frame { agents: vec![static_agent(0.0), static_agent(0.0)] };
        let planner = Counted { inner: Pulls { pull: vec![0.0, 0.0] }, calls: Cell::new(0) };
        let substitutes = Substitutes { dim: 1, mean: vec![0.0], prototypes: Vec::new() };
        let masking = Masking { operator: RemovalOperator::Null, substitutes: &substitutes };
        let first = scored(&planner, &frame, Some(&masking));
        assert_eq!(first.csi_rho_base, Some(0.0), "nothing to delete");
        let record = stage_two(&planner, &frame, &first, &AuditParams::default(), &masking).unwrap();
        assert_eq!(planner.calls.get(), 1, "stage 1 only");
        assert_eq!((&record.plan_tcm, &record.plan_influence_tcm), (&record.plan_base, &record.plan_base));
        assert_eq!(record.csi_rho_distance, CsiRho { base: 0.0, influence_tcm: 0.0, pcr_tcm: 0.0 });
    }

    #[test]
    fn with_nothing_flagged_the_internal_effect_makes_no_call() {
        // Only the in-path agent pulls: it is protected, nothing is flagged.
        let (record, called, calls) = with_internal_effect(vec![0.0, 2.0, 0.0]);
        assert!(!called && calls == 2, "stages 1 and 2 only");
        assert!(record.agents.iter().all(|a| !a.flagged));
        let copied: Vec<Option<f64>> = record.agents.iter().map(|a| a.influence_rel_tcm).collect();
        assert_eq!(copied, record.agents.iter().map(|a| Some(a.influence_rel)).collect::<Vec<_>>());
        assert_eq!(record.plan_tcm, record.plan_base);
    }

    #[test]
    fn agents_below_the_minimum_score_stay_in_the_scene_but_are_not_audited() {
        // The relied-upon off-path agent 0 is a weak detection (0.2 < 0.25).
        let (planner, mut frame) = planted(vec![4.0, 2.0, 0.0]);
        frame.agents[0].confidence = 0.2;
        let substitutes = Substitutes { dim: 1, mean: vec![0.0], prototypes: Vec::new() };
        let masking = Masking { operator: RemovalOperator::Null, substitutes: &substitutes };
        let params = AuditParams::default();
        let mut first = stage_one(&planner, &frame, &PhysicsParams::default(), &params, MinScore::REAL_FRAMES, Some(&masking)).unwrap();
        let mut audits = vec![first.audit.clone()];
        score(&mut audits, &params, &Stability::none(2));
        first.audit = audits.remove(0);
        // Normalised over the audited agents: agent 1's 2 m is the largest.
        let influence: Vec<f64> = first.audit.agents.iter().map(|a| a.influence).collect();
        assert_eq!(influence, vec![0.0, 1.0, 0.0]);
        assert_eq!(first.csi_rho_base, Some(0.0), "only agent 2 (no pull) is deleted by the probe");
        let mut record = stage_two(&planner, &frame, &first, &params, &masking).unwrap();
        assert!(!internal_effect(&planner, &frame, &first, &mut record, &masking).unwrap(), "nothing flagged");
        assert_eq!((record.n_agents, record.n_skipped), (3, 1));
        assert_eq!(record.plan_base, vec![[10.0, 0.0], [14.0, 0.0]], "agent 0 still pulls the plan");
        let a = &record.agents[0];
        assert_eq!((a.audited, a.influence_raw_m, a.influence_rel, a.flagged, a.flagged_influence_only), (false, 0.0, 0.0, false, false));
        assert_eq!(a.influence_rel_tcm, None);
        let flags: Vec<bool> = record.agents.iter().map(|a| a.flagged_influence_only).collect();
        assert_eq!(flags, vec![false, true, false]);
        let mut acc = SummaryAccumulator::new(params, MinScore::REAL_FRAMES, StabilityMode::Class);
        acc.add(&record, None);
        let s = acc.finish();
        assert_eq!((s.min_score, s.agents, s.agents_skipped, s.n_causal, s.n_spurious), (0.25, 3, 1, 1, 1));
        assert_eq!(s.influence_spurious, Some(0.0), "the skipped agent's pull is in no statistic");
    }

    #[test]
    fn the_summary_folds_the_records() {
        let (record, _, _) = with_internal_effect(vec![4.0, 2.0, 0.0]);
        let mut acc = SummaryAccumulator::new(AuditParams::default(), MinScore::ALL, StabilityMode::None);
        acc.add(&record, None);
        acc.add(&record, None);
        let s = acc.finish();
        assert_eq!((s.frames, s.agents, s.n_causal, s.n_spurious), (2, 6, 2, 4));
        assert_eq!(s.influence_causal, Some(2.0 / BASE_NORM_M));
        assert_eq!(s.influence_spurious, Some(2.0 / BASE_NORM_M), "mean of 4/|a| and 0 over the implausible agents");
        assert_eq!(s.influence_ratio, Some(1.0));
        assert_eq!(s.max_spurious_influence_per_frame, 4.0 / BASE_NORM_M);
        assert_eq!((s.flags_per_frame.pcr, s.flags_per_frame.influence_only), (1.0, 1.0));
        assert_eq!(s.csi_rho, CsiRho { base: 1.0 - 4.0 / BASE_NORM_M, influence_tcm: 1.0, pcr_tcm: 1.0 });
        assert_eq!((s.internal.n_flagged, s.internal.n_causal, s.internal.n_spurious_region), (2, 2, 2));
        assert_eq!(s.internal.causal_before, s.influence_causal, "one statistic under two keys");
        assert_eq!(s.internal.spurious_region_after, Some(0.0), "agent 2, unflagged and implausible, stays without influence");
        assert!(s.internal.flagged_before.is_some() && s.internal.spurious_region_before.is_some());
        assert_eq!(s.open_loop, None, "no frame had a logged trajectory");
        // No frame: a mean over no flagged agent is undefined (null), never 0.
        let empty = SummaryAccumulator::new(AuditParams::default(), MinScore::ALL, StabilityMode::None).finish();
        assert_eq!((empty.internal.flagged_before, empty.internal.spurious_region_before), (None, None));
        assert_eq!((empty.influence_causal, empty.influence_spurious, empty.internal.causal_before), (None, None, None));
        assert_eq!(serde_json::to_value(&empty).unwrap()["internal"]["flagged_before"], serde_json::Value::Null);
        // The removal is written by its audit name, and a summary from before
        // the field existed read as mask.
        let zero = SummaryAccumulator::new(AuditParams::default(), MinScore::ALL, StabilityMode::None).with_removal(RemovalOperator::Zero);
        let mut json = serde_json::to_value(zero.finish()).unwrap();
        assert_eq!(json["removal"], "zero");
        assert_eq!(serde_json::from_value::<Summary>(json.clone()).unwrap().removal, RemovalOperator::Zero);
        json.as_object_mut().unwrap().remove("removal");
        assert_eq!(serde_json::from_value::<Summary>(json).unwrap().removal, RemovalOperator::Null);
    }
}
