//! How CSI-gt depends on the probe's clearance margin (issue 12): for each
//! margin, the objects the probe deletes (static, laterally clear of the
//! lane by the margin), how many of them the physics-only mask leaves in
//! place (rho >= rho_lo), and CSI-gt of the base planner, physics-only and
//! PCR on every planner variant. 5 seeds x 400 scenes, sigma `none`, null
//! removal. The paper does not give its margin; ours is
//! `GT_CLEARANCE_MARGIN_M`.
//!
//!     cargo run --release -p cadet-core --example gt_margin

use cadet_core::AuditParams;
use cadet_core::bench::mock_planner::{MockPlanner, PlannerVariant};
use cadet_core::bench::probe::masked_plan;
use cadet_core::bench::session::audit_set;
use cadet_core::bench::spurgen::{GT_CLEARANCE_MARGIN_M, N_ENVIRONMENTS, SpurGenConfig, generate, gt_irrelevant_with_margin};
use cadet_core::method::criteria::{Criterion, flags};
use cadet_core::method::physics::PhysicsParams;
use cadet_core::method::stability::StabilityMode;
use cadet_core::method::tcm::{Masking, RemovalOperator, Substitutes};
use cadet_core::metrics::plan_distance;
use cadet_core::planner::PlanError;

const MARGINS_M: [f64; 6] = [0.0, 0.25, 0.5, 0.75, 1.0, 1.5];
const SEEDS: u64 = 5;
const MODULES: [Criterion; 3] = [Criterion::None, Criterion::PhysicsOnly, Criterion::Pcr];

fn main() -> Result<(), PlanError> {
    let params = AuditParams::default();
    let physics = PhysicsParams::default();
    let no_substitutes = Substitutes { dim: 0, mean: Vec::new(), prototypes: Vec::new() };
    let masking = Masking { operator: RemovalOperator::Null, substitutes: &no_substitutes };
    println!("CSI-gt by clearance margin (ours: {GT_CLEARANCE_MARGIN_M} m); 'kept' = deleted objects with rho >= rho_lo");
    println!("{:<13} {:>8} {:>8} {:>7} {:>8} {:>8} {:>8}", "planner", "margin", "deleted", "kept", "none", "physics", "pcr");
    for variant in PlannerVariant::ALL {
        let planner = MockPlanner::new(variant);
        // [margin][module] sums of plan distance; [margin] counts.
        let mut distance = [[0.0_f64; MODULES.len()]; MARGINS_M.len()];
        let mut deleted = [0_usize; MARGINS_M.len()];
        let mut kept = [0_usize; MARGINS_M.len()];
        let mut scenes = 0_usize;
        for seed in 0..SEEDS {
            let clean = generate(&SpurGenConfig::clean(400, seed));
            let set = audit_set(&planner, clean, &physics, &params, StabilityMode::None, seed)?;
            let masks: Vec<_> = MODULES.iter().map(|&c| flags(c, &set.frames, &params, N_ENVIRONMENTS, 0)).collect();
            for (i, scene) in set.scenes.iter().enumerate() {
                scenes += 1;
                let plans: Vec<_> = masks.iter().map(|m| masked_plan(&planner, scene, &m[i], &masking)).collect::<Result<_, _>>()?;
                for (k, &margin_m) in MARGINS_M.iter().enumerate() {
                    let probe: Vec<bool> = scene.truth.iter().map(|t| gt_irrelevant_with_margin(&t.state, margin_m)).collect();
                    deleted[k] += probe.iter().filter(|&&d| d).count();
                    kept[k] += probe.iter().zip(&set.frames[i].agents).filter(|&(&d, a)| d && !params.implausible(a.physics.rho)).count();
                    for (m, mask) in masks.iter().enumerate() {
                        let with_probe: Vec<bool> = mask[i].iter().zip(&probe).map(|(&f, &d)| f || d).collect();
                        distance[k][m] += plan_distance(&plans[m], &masked_plan(&planner, scene, &with_probe, &masking)?);
                    }
                }
            }
        }
        for (k, margin_m) in MARGINS_M.iter().enumerate() {
            let csi = |m: usize| 1.0 - distance[k][m] / scenes as f64;
            println!(
                "{:<13} {:>6.2} m {:>8} {:>7} {:>8.4} {:>8.4} {:>8.4}",
                variant.name(),
                margin_m,
                deleted[k],
                kept[k],
                csi(0),
                csi(1),
                csi(2)
            );
        }
    }
    Ok(())
}
