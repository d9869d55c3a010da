//! Native timing of what the page times as "generate + audit": SpurGen
//! scenes, the ablation audit, scoring, every criterion's flags and the
//! scene list's TCM plans (`Workspace::build`), median of 21 runs.
//! `cargo run --release -p cadet-workbench --example audit_speed [-- SCENES]`
#![allow(clippy::print_stdout, clippy::disallowed_methods)] // a timing tool: it prints, and times with Instant

use cadet_core::AuditParams;
use cadet_core::criteria::Criterion;
use cadet_core::spurgen::PlannerVariant;
use cadet_core::tcm::RemovalOperator;
use cadet_workbench::settings::GenKey;
use cadet_workbench::workspace::Workspace;

fn main() {
    let scenes = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(400);
    let key = GenKey { seed: 0, seeds: 1, scenes, planner: PlannerVariant::Default, noise: 0.0 };
    let mut ms: Vec<f64> = (0..21)
        .map(|_| {
            let t0 = std::time::Instant::now();
            let ws = Workspace::build(key, AuditParams::default(), Criterion::Pcr, RemovalOperator::Null);
            let dt = t0.elapsed().as_secs_f64() * 1e3;
            assert!(ws.is_ok());
            dt
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    let mut ws = Workspace::build(key, AuditParams::default(), Criterion::Pcr, RemovalOperator::Null).ok();
    let mut re: Vec<f64> = (0..21)
        .map(|k| {
            let p = AuditParams::new(0.3 + 0.01 * f64::from(k), 0.2, 0.6, 1.0).unwrap_or_default();
            let t0 = std::time::Instant::now();
            if let Some(w) = ws.as_mut() {
                w.rescore(p, Criterion::Pcr, RemovalOperator::Null);
            }
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    re.sort_by(f64::total_cmp);
    println!("native generate+audit {scenes} scenes: median {:.2} ms; re-threshold: median {:.3} ms", ms[10], re[10]);
}
