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
//!    rows: PCR-TCM, influence-TCM and their CSI-rho deletions.
//! 4. [`internal_effect`] (optional diagnostic): one call with every unmasked
//!    agent ablated on top of the PCR mask, for frames where PCR flagged.
//!
//! [`SummaryAccumulator`] folds the frame records into summary.json.

use crate::method::influence::{FrameAudit, ablation_pass, relative_influence};
use crate::method::physics::{PhysicsParams, prior};
use crate::method::tcm::{Masking, RowSpan, merged_plan};
use crate::metrics::plan_distance;
use crate::openloop::{OpenLoopAccumulator, OpenLoopTruth, step_errors};
use crate::params::AuditParams;
use crate::planner::{PlanError, Planner, RemovalBatch, plan_rows};
use crate::record::{AgentRecord, CsiRho, FlagsPerFrame, FrameRecord, Internal, OpenLoopVariants, Summary};
use crate::scene::AuditScene;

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
/// ablated agent, and the base CSI-rho deletion.
pub fn stage_one<P>(
    planner: &P,
    scene: &P::Scene,
    physics: &PhysicsParams,
    params: &AuditParams,
    masking: Option<&Masking<'_>>,
) -> Result<StageOne, PlanError>
where
    P: Planner,
    P::Scene: AuditScene,
{
    let ego = scene.ego();
    let implausible: Vec<bool> = scene.agents().iter().map(|a| params.implausible(prior(physics, &ego, a).rho)).collect();
    let (audit, plans, span_rho) = ablation_pass(planner, scene, physics, |batch| {
        masking.map(|m| {
            let reg = m.register(batch);
            m.push(batch, &reg, &implausible)
        })
    })?;
    let csi_rho_base = span_rho.map(|span| plan_distance(plans.plan(0), &merged_plan(&plans, span)));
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
    let influence_only: Vec<bool> = audit.agents.iter().map(|a| a.influence > params.theta()).collect();
    let implausible: Vec<bool> = audit.agents.iter().map(|a| params.implausible(a.physics.rho)).collect();
    let union = |a: &[bool], b: &[bool]| -> Vec<bool> { a.iter().zip(b).map(|(x, y)| *x || *y).collect() };

    let mut batch = RemovalBatch::new(n);
    let reg = masking.register(&mut batch);
    let span_pcr = masking.push(&mut batch, &reg, &pcr);
    let span_infl = masking.push(&mut batch, &reg, &influence_only);
    let span_pcr_rho = masking.push(&mut batch, &reg, &union(&pcr, &implausible));
    let span_infl_rho = masking.push(&mut batch, &reg, &union(&influence_only, &implausible));
    let span_base_rho = first.csi_rho_base.is_none().then(|| masking.push(&mut batch, &reg, &implausible));
    let plans = plan_rows(planner, scene, &batch)?;
    let plan_tcm = merged_plan(&plans, span_pcr);
    let plan_infl = merged_plan(&plans, span_infl);
    let base = &audit.base_plan;
    let csi = CsiRho {
        base: match (first.csi_rho_base, span_base_rho) {
            (Some(d), _) => d,
            (None, Some(span)) => plan_distance(base, &merged_plan(&plans, span)),
            (None, None) => 0.0,
        },
        influence_tcm: plan_distance(&plan_infl, &merged_plan(&plans, span_infl_rho)),
        pcr_tcm: plan_distance(&plan_tcm, &merged_plan(&plans, span_pcr_rho)),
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
                influence_raw: a.influence_raw,
                influence: a.influence,
                influence_rel: relative_influence(audit, a.influence_raw),
                influence_rel_tcm: None,
                sigma: a.sigma,
                pcr: a.pcr,
                flagged: a.flagged,
                protected: a.protected,
                flagged_influence_only: influence_only[i],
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
            r.influence_rel_tcm = Some(relative_influence(audit, a.influence_raw));
        }
        return Ok(false);
    }
    let n = pcr.len();
    let mut batch = RemovalBatch::new(n);
    let reg = masking.register(&mut batch);
    let span_tcm = masking.push(&mut batch, &reg, &pcr);
    let spans: Vec<Option<RowSpan>> = (0..n)
        .map(|j| {
            (!pcr[j]).then(|| {
                let mut mask = pcr.clone();
                mask[j] = true;
                masking.push(&mut batch, &reg, &mask)
            })
        })
        .collect();
    let plans = plan_rows(planner, scene, &batch)?;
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
    frames: usize,
    agents: usize,
    causal: (f64, usize),
    spurious: (f64, usize),
    max_spurious: (f64, usize),
    flags_pcr: usize,
    flags_infl: usize,
    csi: CsiRho,
    open_loop: [OpenLoopAccumulator; 3],
    open_loop_frames: usize,
    flagged_before: (f64, usize),
    causal_before: (f64, usize),
    causal_after: (f64, usize),
    region_before: (f64, usize),
    region_after: (f64, usize),
}

fn push(cell: &mut (f64, usize), v: f64) {
    cell.0 += v;
    cell.1 += 1;
}

fn mean(cell: (f64, usize)) -> f64 {
    if cell.1 == 0 { 0.0 } else { cell.0 / cell.1 as f64 }
}

impl SummaryAccumulator {
    pub fn new(params: AuditParams) -> Self {
        Self {
            params,
            frames: 0,
            agents: 0,
            causal: (0.0, 0),
            spurious: (0.0, 0),
            max_spurious: (0.0, 0),
            flags_pcr: 0,
            flags_infl: 0,
            csi: CsiRho::default(),
            open_loop: Default::default(),
            open_loop_frames: 0,
            flagged_before: (0.0, 0),
            causal_before: (0.0, 0),
            causal_after: (0.0, 0),
            region_before: (0.0, 0),
            region_after: (0.0, 0),
        }
    }

    pub fn add(&mut self, record: &FrameRecord, truth: Option<&OpenLoopTruth>) {
        self.frames += 1;
        self.agents += record.agents.len();
        let mut max_spurious: Option<f64> = None;
        for a in &record.agents {
            if a.flagged {
                self.flags_pcr += 1;
                push(&mut self.flagged_before, a.influence_rel);
            }
            if a.flagged_influence_only {
                self.flags_infl += 1;
            }
            if self.params.protects(a.rho) {
                push(&mut self.causal, a.influence_rel);
                push(&mut self.causal_before, a.influence_rel);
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
        self.csi.base += record.csi_rho_distance.base;
        self.csi.influence_tcm += record.csi_rho_distance.influence_tcm;
        self.csi.pcr_tcm += record.csi_rho_distance.pcr_tcm;
        if let Some(t) = truth {
            self.open_loop_frames += 1;
            for (acc, plan) in self.open_loop.iter_mut().zip([&record.plan_base, &record.plan_influence_tcm, &record.plan_tcm]) {
                acc.add(&step_errors(plan, t), t.timestep_s);
            }
        }
    }

    pub fn finish(&self) -> Summary {
        let n = self.frames.max(1) as f64;
        let (causal, spurious) = (mean(self.causal), mean(self.spurious));
        Summary {
            frames: self.frames,
            agents: self.agents,
            influence_causal: causal,
            influence_spurious: spurious,
            influence_ratio: (self.spurious.1 > 0 && spurious > 0.0 && self.causal.1 > 0).then(|| causal / spurious),
            max_spurious_influence_per_frame: mean(self.max_spurious),
            flags_per_frame: FlagsPerFrame { pcr: self.flags_pcr as f64 / n, influence_only: self.flags_infl as f64 / n },
            csi_rho: CsiRho {
                base: 1.0 - self.csi.base / n,
                influence_tcm: 1.0 - self.csi.influence_tcm / n,
                pcr_tcm: 1.0 - self.csi.pcr_tcm / n,
            },
            open_loop: (self.open_loop_frames > 0).then(|| OpenLoopVariants {
                base: self.open_loop[0].metrics(),
                influence_tcm: self.open_loop[1].metrics(),
                pcr_tcm: self.open_loop[2].metrics(),
            }),
            internal: Internal {
                flagged_before: mean(self.flagged_before),
                causal_before: mean(self.causal_before),
                causal_after: (self.causal_after.1 > 0).then(|| mean(self.causal_after)),
                spurious_region_before: mean(self.region_before),
                spurious_region_after: (self.region_after.1 > 0).then(|| mean(self.region_after)),
                n_flagged: self.flagged_before.1,
                n_causal: self.causal_before.1,
                n_spurious_region: self.region_before.1,
            },
            audit_ms_per_frame: None,
            plan_ms_single: None,
            internal_ms_per_frame: None,
            n_causal: self.causal.1,
            n_spurious: self.spurious.1,
        }
    }
}
