//! The counterfactual probes of paper Sec. IV-B, run on SpurGen where ground
//! truth exists, for a frozen planner with one flagging module in front of
//! it. Every probe measures the *complete pipeline* (flag, mask, plan), CRI
//! with the unperturbed scene's flags (its braking changes one agent's
//! speed, not who is in the scene, and that agent is in the path):
//!
//! - **CSI-rho** `= 1 - E d(a_dag, a_dag without {rho < rho_lo})`: the naive
//!   probe, degenerate for any module that masks by rho (physics-only scores
//!   exactly 1 because the probe's second deletion is a no-op).
//! - **CSI-gt** `= 1 - E d(a_dag, a_dag without G)`, G the objects that are
//!   static and laterally clear of the corridor by the margin (read off the
//!   generator, sharing no factor with rho).
//! - **CSI-ins** `= 1 - E d(a_dag, a_dag_plus)`: one further irrelevant object
//!   is inserted, the whole pipeline (audit included) runs again on the
//!   augmented scene, and the two final plans are compared.
//! - **CRI** `= E 1{<a_ca - a, Delta*> > 0}`: the in-path agent brakes; the
//!   plan must lose progress (Delta* points backwards along x).
//! - **CCS** `= 1 - E d(a_dag, a_dag_ds)`: the scene's causal layout is
//!   rendered in the shifted environment (sunny -> night, rain <-> night)
//!   with that environment's confidence and clutter model, the whole
//!   pipeline runs again on it, and the two final plans are compared.
//!
//! `d` is [`crate::metrics::plan_distance`].

use serde::Serialize;

use crate::bench::mock_planner::MockPlanner;
use crate::bench::session::AuditedSet;
use crate::bench::spurgen::{Role, SpurScene, with_braking_lead};
use crate::method::tcm::{Masking, merged_plan};
use crate::metrics::{FlagCounts, plan_distance};
use crate::params::AuditParams;
use crate::planner::{PlanError, Planner, RemovalBatch};

/// Sums of every probe over the scenes of one set.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ProbeTotals {
    pub scenes: usize,
    pub agents: usize,
    pub masked: usize,
    pub flags: FlagCounts,
    pub csi_rho: f64,
    pub csi_gt: f64,
    pub csi_ins: f64,
    pub cri: f64,
    pub ccs: f64,
    /// Scenes with a shifted twin (CCS is undefined without one).
    pub ccs_scenes: usize,
    /// Inserted objects flagged by the module on the augmented scenes.
    pub inserted_flagged: usize,
    /// Inserted objects that are spurious by construction (a mailbox, a
    /// sunny billboard), and of them those flagged.
    pub inserted_spurious: usize,
    pub inserted_spurious_flagged: usize,
}

/// Probe results of one module on one set, as means.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ProbeScores {
    pub flag_f1: f64,
    pub precision: f64,
    pub recall: f64,
    pub csi_rho: f64,
    pub csi_gt: f64,
    pub csi_ins: f64,
    pub cri: f64,
    pub ccs: f64,
    pub masked_pct: f64,
    pub inserted_flag_rate: f64,
    /// Of the inserted objects that are spurious, the share flagged.
    pub inserted_spurious_flag_rate: f64,
}

impl ProbeTotals {
    pub fn scores(&self) -> ProbeScores {
        let n = self.scenes.max(1) as f64;
        let flag = self.flags.score();
        ProbeScores {
            flag_f1: flag.f1,
            precision: flag.precision,
            recall: flag.recall,
            csi_rho: 1.0 - self.csi_rho / n,
            csi_gt: 1.0 - self.csi_gt / n,
            csi_ins: 1.0 - self.csi_ins / n,
            cri: self.cri / n,
            ccs: if self.ccs_scenes > 0 { 1.0 - self.ccs / self.ccs_scenes as f64 } else { f64::NAN },
            masked_pct: 100.0 * self.masked as f64 / self.agents.max(1) as f64,
            inserted_flag_rate: self.inserted_flagged as f64 / n,
            inserted_spurious_flag_rate: self.inserted_spurious_flagged as f64 / self.inserted_spurious.max(1) as f64,
        }
    }
}

/// An audited set and one module's flags on it.
#[derive(Debug, Clone, Copy)]
pub struct Flagged<'a> {
    pub set: &'a AuditedSet,
    pub flags: &'a [Vec<bool>],
}

/// Runs every probe for one module, given its flags on the original scenes,
/// on their augmented twins (CSI-ins) and, for CCS, on their
/// environment-shifted twins (`None`: CCS undefined).
pub fn probe_module(
    planner: &MockPlanner,
    original: Flagged<'_>,
    augmented: Flagged<'_>,
    shifted: Option<Flagged<'_>>,
    params: &AuditParams,
    masking: &Masking<'_>,
) -> Result<ProbeTotals, PlanError> {
    let (set, flags) = (original.set, original.flags);
    let mut t = ProbeTotals::default();
    for (i, scene) in set.scenes.iter().enumerate() {
        let frame = &set.frames[i];
        let mask = &flags[i];
        let n = scene.perceived.len();
        t.scenes += 1;
        t.agents += n;
        t.masked += mask.iter().filter(|&&m| m).count();
        for (&flagged, truth) in mask.iter().zip(&scene.truth) {
            t.flags.add(flagged, truth.role == Role::Spurious);
        }

        // One call: the masked plan, and the masked plan under the CSI-rho
        // and CSI-gt deletions.
        let mut batch = RemovalBatch::new(n);
        let reg = masking.register(&mut batch);
        let with_rho: Vec<bool> = (0..n).map(|j| mask[j] || params.implausible(frame.agents[j].physics.rho)).collect();
        let with_gt: Vec<bool> = (0..n).map(|j| mask[j] || scene.truth[j].gt_irrelevant).collect();
        let span_tcm = masking.push(&mut batch, &reg, mask);
        let span_rho = masking.push(&mut batch, &reg, &with_rho);
        let span_gt = masking.push(&mut batch, &reg, &with_gt);
        let plans = planner.plan_batch(scene, &batch)?;
        let plan = merged_plan(&plans, span_tcm);
        t.csi_rho += plan_distance(&plan, &merged_plan(&plans, span_rho));
        t.csi_gt += plan_distance(&plan, &merged_plan(&plans, span_gt));

        t.cri += f64::from(u8::from(responds_to_braking_lead(planner, scene, mask, masking, &plan)?));
        if let Some(shift) = &shifted {
            t.ccs += plan_distance(&plan, &masked_plan(planner, &shift.set.scenes[i], &shift.flags[i], masking)?);
            t.ccs_scenes += 1;
        }

        let plus = &augmented.set.scenes[i];
        let plus_mask = &augmented.flags[i];
        let inserted_flagged = plus_mask.last().copied().unwrap_or(false);
        t.inserted_flagged += usize::from(inserted_flagged);
        if plus.truth.last().is_some_and(|truth| truth.role == Role::Spurious) {
            t.inserted_spurious += 1;
            t.inserted_spurious_flagged += usize::from(inserted_flagged);
        }
        t.csi_ins += plan_distance(&plan, &masked_plan(planner, plus, plus_mask, masking)?);
    }
    Ok(t)
}

/// The plan of `scene` with `mask` suppressed, in one call.
pub fn masked_plan(planner: &MockPlanner, scene: &SpurScene, mask: &[bool], masking: &Masking<'_>) -> Result<Vec<[f64; 2]>, PlanError> {
    let mut batch = RemovalBatch::new(scene.perceived.len());
    let reg = masking.register(&mut batch);
    let span = masking.push(&mut batch, &reg, mask);
    Ok(merged_plan(&planner.plan_batch(scene, &batch)?, span))
}

fn responds_to_braking_lead(
    planner: &MockPlanner,
    scene: &SpurScene,
    mask: &[bool],
    masking: &Masking<'_>,
    plan: &[[f64; 2]],
) -> Result<bool, PlanError> {
    let Some(lead) = scene.in_path_agent() else { return Ok(false) };
    let perturbed = masked_plan(planner, &with_braking_lead(scene, lead), mask, masking)?;
    // <a_ca - a, Delta*> with Delta* = -x at every step.
    let lost_progress: f64 = plan.iter().zip(&perturbed).map(|(a, b)| a[0] - b[0]).sum();
    Ok(lost_progress > 1e-9)
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    use crate::bench::mock_planner::PlannerVariant;
    use crate::bench::spurgen::generate_scene;
    use crate::method::tcm::{RemovalOperator, Substitutes};

    fn null_masking(substitutes: &Substitutes) -> Masking<'_> {
        Masking { operator: RemovalOperator::Null, substitutes }
    }

    #[test]
    fn cri_counts_a_braking_lead_as_a_response_only_when_the_plan_loses_progress() {
        let planner = MockPlanner::new(PlannerVariant::Default);
        let substitutes = Substitutes { dim: 0, mean: Vec::new(), prototypes: Vec::new() };
        let masking = null_masking(&substitutes);
        let mut responded = 0;
        for i in 0..120 {
            let scene = generate_scene(0, i);
            let n = scene.perceived.len();
            let none = vec![false; n];
            let plan = masked_plan(&planner, &scene, &none, &masking).unwrap();
            let lead = scene.in_path_agent().unwrap();
            let braked = masked_plan(&planner, &with_braking_lead(&scene, lead), &none, &masking).unwrap();
            let lost_m: f64 = plan.iter().zip(&braked).map(|(a, b)| a[0] - b[0]).sum();
            let responds = responds_to_braking_lead(&planner, &scene, &none, &masking, &plan).unwrap();
            // Delta* points backwards: a response is progress lost, never gained.
            assert_eq!(responds, lost_m > 1e-9, "scene {i}: lost {lost_m} m");
            responded += usize::from(responds);
            // A lead standing still cannot brake: no response to count.
            let p = &scene.perceived[lead];
            if p.vx_mps == 0.0 && p.vy_mps == 0.0 {
                assert!(!responds, "scene {i}: a static lead drew a response");
            }
            // With the lead masked, its braking cannot move the plan.
            let mut masked = none.clone();
            masked[lead] = true;
            let plan_masked = masked_plan(&planner, &scene, &masked, &masking).unwrap();
            assert!(!responds_to_braking_lead(&planner, &scene, &masked, &masking, &plan_masked).unwrap(), "scene {i}");
        }
        // Both kinds occur: the probe can say yes and no.
        assert!(responded > 30 && responded < 120, "{responded} of 120 responded");
    }

    #[test]
    fn totals_become_means() {
        let t = ProbeTotals {
            scenes: 4,
            agents: 20,
            masked: 3,
            flags: FlagCounts { true_positive: 2, false_positive: 1, false_negative: 2 },
            csi_rho: 0.4,
            csi_gt: 0.2,
            csi_ins: 0.8,
            cri: 3.0,
            ccs: 0.04,
            ccs_scenes: 4,
            inserted_flagged: 1,
            inserted_spurious: 2,
            inserted_spurious_flagged: 1,
        };
        let s = t.scores();
        assert!((s.csi_rho - 0.9).abs() < 1e-12);
        assert!((s.csi_gt - 0.95).abs() < 1e-12);
        assert!((s.csi_ins - 0.8).abs() < 1e-12);
        assert!((s.cri - 0.75).abs() < 1e-12);
        assert!((s.ccs - 0.99).abs() < 1e-12);
        assert!((s.masked_pct - 15.0).abs() < 1e-12);
        assert!((s.inserted_flag_rate - 0.25).abs() < 1e-12);
        assert!((s.inserted_spurious_flag_rate - 0.5).abs() < 1e-12);
        assert!((s.precision - 2.0 / 3.0).abs() < 1e-12 && (s.recall - 0.5).abs() < 1e-12);
        assert!(ProbeTotals { ccs_scenes: 0, ..t }.scores().ccs.is_nan(), "no shifted twins, no CCS");
    }
}
