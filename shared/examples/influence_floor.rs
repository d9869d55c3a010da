//! Evidence for the minimum raw influence (issue 14): on SpurGen, the raw
//! plan change (m) of every agent each influence-based rule flags without a
//! floor, by role, for every planner variant; and how many flags each floor
//! removes. 5 seeds x 400 scenes, sigma `none`, the default reach.
//!
//!     cargo run --release -p cadet-core --example influence_floor

use cadet_core::AuditParams;
use cadet_core::bench::mock_planner::{MockPlanner, PlannerVariant};
use cadet_core::bench::session::audit_set;
use cadet_core::bench::spurgen::{N_ENVIRONMENTS, Role, SpurGenConfig, generate};
use cadet_core::method::criteria::{Criterion, flags};
use cadet_core::method::physics::PhysicsParams;
use cadet_core::method::stability::StabilityMode;

const FLOORS_M: [f64; 6] = [0.05, 0.1, 0.25, 0.5, 1.0, 2.0];

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let params = AuditParams::default().with_min_influence_m(0.0)?;
    let physics = PhysicsParams::default();
    println!(
        "| planner | rule | role | flags | raw min | raw p05 | raw median | {} |",
        FLOORS_M.map(|f| format!("lost at {f} m")).join(" | ")
    );
    println!("|---|---|---|---|---|---|---|{}", "---|".repeat(FLOORS_M.len()));
    for variant in PlannerVariant::ALL {
        let planner = MockPlanner::new(variant);
        let mut raw: Vec<(Criterion, Role, f64)> = Vec::new();
        for seed in 0..5_u64 {
            let scenes = generate(&SpurGenConfig::clean(400, seed));
            let set = audit_set(&planner, scenes, &physics, &params, StabilityMode::None, seed)?;
            for criterion in [Criterion::Pcr, Criterion::InfluenceOnly] {
                let f = flags(criterion, &set.frames, &params, N_ENVIRONMENTS, 0);
                for ((frame, scene), flagged) in set.frames.iter().zip(&set.scenes).zip(&f) {
                    for ((a, t), &on) in frame.agents.iter().zip(&scene.truth).zip(flagged) {
                        if on {
                            raw.push((criterion, t.role, a.influence_raw_m));
                        }
                    }
                }
            }
        }
        for criterion in [Criterion::Pcr, Criterion::InfluenceOnly] {
            for role in [Role::Spurious, Role::Causal, Role::Benign] {
                let mut r: Vec<f64> = raw.iter().filter(|(c, ro, _)| *c == criterion && *ro == role).map(|x| x.2).collect();
                r.sort_by(f64::total_cmp);
                let lost: Vec<String> = FLOORS_M.iter().map(|&f| r.iter().filter(|&&x| x < f).count().to_string()).collect();
                println!(
                    "| {} | {} | {role:?} | {} | {:.3} | {:.3} | {:.3} | {} |",
                    variant.name(),
                    criterion.name(),
                    r.len(),
                    quantile(&r, 0.0),
                    quantile(&r, 0.05),
                    quantile(&r, 0.5),
                    lost.join(" | ")
                );
            }
        }
    }
    Ok(())
}
