//! Where CCS and CRI come from on the default planner (the issue-12 note's
//! breakdown): CCS per scene kind and whether PCR's flags flipped under the
//! environment shift; the base planner's CRI per in-path category and
//! distance. 5 seeds x 400 scenes, sigma `none`, null removal.
//!
//!     cargo run --release -p cadet-core --example probe_breakdown

use std::collections::BTreeMap;

use cadet_core::AuditParams;
use cadet_core::bench::mock_planner::{MockPlanner, PlannerVariant};
use cadet_core::bench::probe::masked_plan;
use cadet_core::bench::session::audit_set;
use cadet_core::bench::spurgen::{
    Category, N_ENVIRONMENTS, Placement, SpurGenConfig, generate, render_in, shifted_environment, with_braking_lead,
};
use cadet_core::method::criteria::{Criterion, flags};
use cadet_core::method::physics::PhysicsParams;
use cadet_core::method::stability::StabilityMode;
use cadet_core::method::tcm::{Masking, RemovalOperator, Substitutes};
use cadet_core::metrics::plan_distance;
use cadet_core::planner::PlanError;

fn main() -> Result<(), PlanError> {
    let params = AuditParams::default();
    let physics = PhysicsParams::default();
    let planner = MockPlanner::new(PlannerVariant::Default);
    let no_substitutes = Substitutes { dim: 0, mean: Vec::new(), prototypes: Vec::new() };
    let masking = Masking { operator: RemovalOperator::Null, substitutes: &no_substitutes };
    let mut ccs: BTreeMap<String, (f64, usize)> = BTreeMap::new();
    let mut cri: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    for seed in 0..5_u64 {
        let clean = generate(&SpurGenConfig::clean(400, seed));
        // The shift with its index map: which agent of the render is which.
        let renders: Vec<_> = clean.iter().map(|s| render_in(s, shifted_environment(s.environment), seed)).collect();
        let shifted_scenes = renders.iter().map(|(r, _)| r.clone()).collect();
        let set = audit_set(&planner, clean, &physics, &params, StabilityMode::None, seed)?;
        let shifted = audit_set(&planner, shifted_scenes, &physics, &params, StabilityMode::None, seed)?;
        for criterion in [Criterion::None, Criterion::Pcr] {
            let f = flags(criterion, &set.frames, &params, N_ENVIRONMENTS, 0);
            let f_shift = flags(criterion, &shifted.frames, &params, N_ENVIRONMENTS, 0);
            for (i, scene) in set.scenes.iter().enumerate() {
                let d = plan_distance(
                    &masked_plan(&planner, scene, &f[i], &masking)?,
                    &masked_plan(&planner, &shifted.scenes[i], &f_shift[i], &masking)?,
                );
                let has = |c: Category| scene.truth.iter().any(|t| t.category == c);
                let cut_in = scene.truth.iter().any(|t| t.placement == Placement::CutIn);
                // The categories whose flag differs between the scene and its shifted render.
                let mut flipped: Vec<&str> = renders[i]
                    .1
                    .iter()
                    .enumerate()
                    .filter_map(|(j, at)| at.map(|k| (j, k)))
                    .filter(|&(j, k)| f[i][j] != f_shift[i][k])
                    .map(|(j, _)| scene.truth[j].category.name())
                    .collect();
                flipped.sort_unstable();
                flipped.dedup();
                let kind = format!(
                    "{:<5} {:<6} pedestrian={:<5} cut-in={:<5} billboard={:<5} flags flipped on [{}]",
                    criterion.name(),
                    scene.environment.name(),
                    has(Category::Pedestrian),
                    cut_in,
                    has(Category::Billboard),
                    flipped.join(", ")
                );
                let cell = ccs.entry(kind).or_default();
                cell.0 += d;
                cell.1 += 1;
            }
        }
        let base = flags(Criterion::None, &set.frames, &params, N_ENVIRONMENTS, 0);
        for (i, scene) in set.scenes.iter().enumerate() {
            let Some(lead) = scene.in_path_agent() else { continue };
            let plan = masked_plan(&planner, scene, &base[i], &masking)?;
            let braked = masked_plan(&planner, &with_braking_lead(scene, lead), &base[i], &masking)?;
            let lost: f64 = plan.iter().zip(&braked).map(|(a, b)| a[0] - b[0]).sum();
            let t = &scene.truth[lead];
            let band = (t.state.x_m / 10.0).floor() * 10.0;
            let cell = cri.entry(format!("{:<10} {band:>2.0}-{:.0} m", t.category.name(), band + 10.0)).or_default();
            cell.0 += usize::from(lost > 1e-9);
            cell.1 += 1;
        }
    }
    println!("CCS = 1 - mean d(a, a_shift), default planner, by scene kind:");
    for (kind, (d, n)) in &ccs {
        println!("  {kind}: {:.3} over {n} scenes", 1.0 - d / *n as f64);
    }
    println!("CRI of the base planner by in-path agent and distance:");
    for (kind, (responded, n)) in &cri {
        println!("  {kind}: {:.2} over {n} scenes", *responded as f64 / *n as f64);
    }
    Ok(())
}
