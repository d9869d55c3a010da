//! The same bench report natively and in the browser: the report the core
//! computes for a small configuration equals, number for number, the
//! committed output of `cadet bench --format json --seeds 1 --scenes 60`
//! (less `timing`) in `tests/data/` — natively under `cargo test`, and in
//! Chromium under `wasm-pack test --headless --chrome shared`. The
//! workbench's own browser suite checks the page's build against the same
//! file.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test that cannot set up should fail loudly

#[cfg(target_arch = "wasm32")]
use wasm_bindgen_test::wasm_bindgen_test as test;
#[cfg(target_arch = "wasm32")]
wasm_bindgen_test::wasm_bindgen_test_configure!(run_in_browser);

use cadet_core::AuditParams;
use cadet_core::bench::experiments::{BenchConfig, bench_report};
use cadet_core::method::tcm::RemovalOperator;

const CLI_REPORT: &str = include_str!("data/bench-seeds1-scenes60.json");

#[test]
fn the_bench_report_equals_the_clis_on_every_target() {
    let config = BenchConfig::new(1, 0, 60, AuditParams::default(), RemovalOperator::Null).unwrap();
    let report = serde_json::to_value(bench_report(&config).unwrap()).unwrap();
    let cli: serde_json::Value = serde_json::from_str(CLI_REPORT).unwrap();
    if let (Some(ours), Some(theirs)) = (report.as_object(), cli.as_object()) {
        // Name the first table that differs, not only "not equal".
        for (key, value) in theirs {
            assert_eq!(ours.get(key), Some(value), "`{key}` differs from `cadet bench --format json --seeds 1 --scenes 60`");
        }
    }
    assert_eq!(report, cli, "regenerate with: cadet bench --format json --seeds 1 --scenes 60 (drop `timing`)");
}
