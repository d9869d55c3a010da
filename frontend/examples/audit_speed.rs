//! Native timing of what the page times as "generate + audit": SpurGen
//! scenes, the ablation audit, scoring, every criterion's flags and the
//! scene list's TCM plans (`Workspace::build`), and of a re-threshold
//! (`Workspace::rescore` after a theta step), medians of 21 runs each.
//! The wasm side is the page's footer; `scripts/test-web.sh` runs both in
//! one sitting and the e2e suite reports their ratio.
//! `cargo run --release -p cadet-workbench --example audit_speed [-- SCENES] [--json]`
#![allow(clippy::print_stdout, clippy::disallowed_methods)] // a timing tool: it prints, and times with Instant

use cadet_core::AuditParams;
use cadet_core::bench::mock_planner::PlannerVariant;
use cadet_core::method::criteria::Criterion;
use cadet_core::method::tcm::RemovalOperator;
use cadet_workbench::state::settings::GenKey;
use cadet_workbench::state::workspace::Workspace;

const RUNS: usize = 21;

fn median(mut ms: Vec<f64>) -> f64 {
    ms.sort_by(f64::total_cmp);
    ms[ms.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let json = args.iter().any(|a| a == "--json");
    let scenes = args.iter().find_map(|a| a.parse().ok()).unwrap_or(400);
    let key = GenKey {
        seed: 0,
        seeds: 1,
        scenes,
        planner: PlannerVariant::Default,
        noise: 0.0,
        stability: cadet_core::method::stability::StabilityMode::None,
    };
    let build = (0..RUNS)
        .map(|_| {
            let t0 = std::time::Instant::now();
            let ws = Workspace::build(key, AuditParams::default(), Criterion::Pcr, RemovalOperator::Null);
            let dt = t0.elapsed().as_secs_f64() * 1e3;
            assert!(ws.is_ok());
            dt
        })
        .collect();
    let mut ws = Workspace::build(key, AuditParams::default(), Criterion::Pcr, RemovalOperator::Null).ok();
    // The steps the e2e suite moves theta through, so kept TCM plans help here as they do there.
    let rescore = (0..RUNS)
        .map(|k| {
            let p = AuditParams::new(0.3 + 0.01 * (k % 12) as f64, 0.2, 0.6, 1.0).unwrap_or_default();
            let t0 = std::time::Instant::now();
            if let Some(w) = ws.as_mut() {
                w.rescore(p, Criterion::Pcr, RemovalOperator::Null);
            }
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    let (build_ms, rescore_ms) = (median(build), median(rescore));
    if json {
        println!(r#"{{"scenes": {scenes}, "runs": {RUNS}, "generate_audit_ms_median": {build_ms}, "rescore_ms_median": {rescore_ms}}}"#);
    } else {
        println!("native generate+audit {scenes} scenes: median {build_ms:.2} ms; re-threshold: median {rescore_ms:.3} ms");
    }
}
