//! The live bench tables: the core's bench report for the page's settings
//! (`bench::experiments::bench_report`, the very report `cadet bench
//! --format json` prints, less its `timing`) and the report crate's tables
//! of it, the same cells as tables.md, with CSV and JSON export.
//!
//! The page computes the report in a Web Worker (`src/bin/bench_worker.rs`),
//! because one seed of 400 scenes is every experiment of the paper (four
//! planners, the noise sweep, every probe): far more than the interactive
//! audit. The worker hands over a [`BenchView`]: the tables and the JSON.

use cadet_core::bench::experiments::{BenchConfig, BenchError, bench_report};
use cadet_core::bench::report::{BenchReport, ReportConfig};
use cadet_report::bench_tables::bench_tables;
use cadet_report::table::Table;
use serde::{Deserialize, Serialize};

/// What the page shows of a bench report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BenchView {
    /// The paper's tables, as `cadet bench` prints them.
    pub tables: Vec<Table>,
    /// The report as `cadet bench --format json` prints it (less `timing`).
    pub json: String,
    /// The file name of an export (without extension).
    pub stem: String,
}

impl BenchView {
    pub fn of(report: &BenchReport) -> Self {
        let json = serde_json::to_string_pretty(report).unwrap_or_default();
        Self { tables: bench_tables(report), json, stem: export_stem(&report.config) }
    }
}

/// The report of `config` and its view.
pub fn bench_view(config: &BenchConfig) -> Result<BenchView, BenchError> {
    Ok(BenchView::of(&bench_report(config)?))
}

/// The file name (without extension) of an export of a report: the
/// settings it was computed for, so exports of different settings do not
/// overwrite each other and a file says what it holds.
pub fn export_stem(c: &ReportConfig) -> String {
    format!(
        "cadet-bench_seed{}_seeds{}_scenes{}_theta{}_rho{}-{}_lambda{}_{}_sigma-{}_reach-{}_min{}m",
        c.seed_base, c.seeds, c.scenes, c.theta, c.rho_lo, c.rho_hi, c.lambda, c.removal, c.stability, c.reach, c.min_influence_m
    )
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    use cadet_core::AuditParams;
    use cadet_core::method::tcm::RemovalOperator;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn the_view_holds_the_cli_tables_and_json() {
        let config = BenchConfig::new(1, 0, 30, AuditParams::default(), RemovalOperator::Null).unwrap();
        let view = bench_view(&config).unwrap();
        let report = bench_report(&config).unwrap();
        assert_eq!(view.tables, bench_tables(&report));
        assert_eq!(view.json, serde_json::to_string_pretty(&report).unwrap());
        assert_eq!(view.stem, "cadet-bench_seed0_seeds1_scenes30_theta0.5_rho0.2-0.6_lambda1_null_sigma-none_reach-closing_min1m");
    }
}
