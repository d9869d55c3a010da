//! Native side of the native == wasm equality: the bench report the page
//! computes (`bench::experiments::bench_report`, `aggregate` over `run_seed`) equals,
//! number for number, the committed output of
//! `cadet bench --format json --seeds 1 --scenes 60` (less `timing`).
//! `tests/web.rs` checks the wasm build against the same file.
#![cfg(not(target_arch = "wasm32"))]

use cadet_core::AuditParams;
use cadet_core::bench::experiments::BenchConfig;
use cadet_core::bench::experiments::bench_report;
use cadet_core::method::tcm::RemovalOperator;

const FIXTURE: &str = include_str!("fixtures/bench-seeds1-scenes60.json");

#[test]
fn bench_report_equals_the_cli_fixture() {
    let config = BenchConfig::new(1, 0, 60, AuditParams::default(), RemovalOperator::Null).unwrap();
    let report = serde_json::to_value(bench_report(&config).unwrap()).unwrap();
    let fixture: serde_json::Value = serde_json::from_str(FIXTURE).unwrap();
    assert_eq!(report, fixture, "regenerate with: cadet bench --format json --seeds 1 --scenes 60 (drop `timing`)");
}
