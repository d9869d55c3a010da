//! Flag F1 of every criterion on every planner of the matrix, clean and at
//! each perception-noise level (issue 12: "PCR keeps the best F1 ... at
//! every noise level, on every planner"). `cadet bench` sweeps noise on the
//! default planner only; this runs the same sweep (the bench's noise levels,
//! seeds, scenes, parameters and random-k seed) on all four. Mean over 5
//! seeds x 400 scenes, sigma `none`; the best F1 of each column is starred.
//!
//!     cargo run --release -p cadet-core --example noise_by_planner

use cadet_core::AuditParams;
use cadet_core::bench::experiments::{BenchError, COMPARED_CRITERIA, NOISE_LEVELS, flag_counts, random_k_seed};
use cadet_core::bench::mock_planner::{MockPlanner, PlannerVariant};
use cadet_core::bench::session::audit_set;
use cadet_core::bench::spurgen::{N_ENVIRONMENTS, SpurGenConfig, generate};
use cadet_core::method::criteria::{Criterion, flags};
use cadet_core::method::physics::PhysicsParams;
use cadet_core::method::stability::StabilityMode;

const SEEDS: u64 = 5;
const CRITERIA: [Criterion; 6] = COMPARED_CRITERIA;

fn main() -> Result<(), BenchError> {
    let params = AuditParams::default();
    let physics = PhysicsParams::default();
    let levels: Vec<f64> = std::iter::once(0.0).chain(NOISE_LEVELS).collect();
    print!("{:<13} {:<16}", "planner", "criterion");
    for noise in &levels {
        print!(" {:>9}", format!("F1 s={noise:.1}"));
    }
    println!();
    for variant in PlannerVariant::ALL {
        let planner = MockPlanner::new(variant);
        // [criterion][level] F1 summed over seeds.
        let mut f1 = vec![vec![0.0_f64; levels.len()]; CRITERIA.len()];
        for seed in 0..SEEDS {
            for (l, &noise) in levels.iter().enumerate() {
                let scenes = generate(&SpurGenConfig::new(400, seed, noise)?);
                let set = audit_set(&planner, scenes, &physics, &params, StabilityMode::None, seed)?;
                for (c, &criterion) in CRITERIA.iter().enumerate() {
                    let f = flags(criterion, &set.frames, &params, N_ENVIRONMENTS, random_k_seed(seed));
                    f1[c][l] += flag_counts(&set, &f).score().f1 / SEEDS as f64;
                }
            }
        }
        for (c, criterion) in CRITERIA.iter().enumerate() {
            print!("{:<13} {:<16}", variant.name(), criterion.name());
            for (l, &value) in f1[c].iter().enumerate() {
                let best = f1.iter().all(|other| other[l] <= value);
                print!(" {value:>8.3}{}", if best { "*" } else { " " });
            }
            println!();
        }
    }
    Ok(())
}
