//! The live tables: `experiments::run_seed` for every seed of the current
//! settings and `experiments::aggregate` over them — the very JSON that
//! `cadet bench --format json` prints (less its `timing` key) — and the
//! paper's tables read off that JSON, with CSV and JSON export.
//!
//! The page computes the report in a Web Worker (`src/bin/bench_worker.rs`),
//! because one seed of 400 scenes is every experiment of the paper (four
//! planners, the noise sweep, every probe): far more than the interactive
//! audit. The tables are only ever read off the report, so they carry the
//! core's numbers unchanged.

use cadet_core::bench::experiments::{BenchConfig, BenchError};
use serde_json::Value;

/// `aggregate` over `run_seed` of every seed of `config`.
pub fn bench_report(config: &BenchConfig) -> Result<Value, BenchError> {
    // A typed report always serialises; the tables below read the JSON.
    Ok(serde_json::to_value(cadet_core::bench::experiments::bench_report(config)?).unwrap_or(Value::Null))
}

/// One table cell: the text shown, and the number behind it (for tests and CSV).
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    pub text: String,
    pub value: Option<f64>,
    pub sd: Option<f64>,
}

impl Cell {
    pub(crate) fn label(s: impl Into<String>) -> Self {
        Self { text: s.into(), value: None, sd: None }
    }
    /// A number shown with `decimals` decimals.
    pub(crate) fn num(v: f64, decimals: usize) -> Self {
        Self { text: format!("{v:.decimals$}"), value: Some(v), sd: None }
    }
    /// A number, or "—" when there is none.
    pub(crate) fn opt(v: Option<f64>, decimals: usize) -> Self {
        v.map_or_else(|| Self::label("—"), |v| Self::num(v, decimals))
    }
    pub(crate) fn count(n: usize) -> Self {
        Self { text: n.to_string(), value: Some(n as f64), sd: None }
    }
}

/// A table read off the report.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    /// Stable id: `controlled`, `probe`, `matrix` (element ids, CSV file names);
    /// the audit page's summary tables use theirs the same way.
    pub id: &'static str,
    pub title: String,
    pub caption: String,
    pub columns: Vec<String>,
    pub rows: Vec<Vec<Cell>>,
}

/// A number and its `_sd` sibling as a cell; the sd is shown when seeds > 1.
fn num(obj: &Value, key: &str, decimals: usize, show_sd: bool) -> Cell {
    let value = obj.get(key).and_then(Value::as_f64);
    let sd = obj.get(format!("{key}_sd")).and_then(Value::as_f64);
    let text = match (value, sd) {
        (Some(v), Some(s)) if show_sd => format!("{v:.decimals$} ± {s:.decimals$}"),
        (Some(v), _) => format!("{v:.decimals$}"),
        (None, _) => String::from("—"),
    };
    Cell { text, value, sd }
}

fn seeds(report: &Value) -> u64 {
    report.pointer("/config/seeds").and_then(Value::as_u64).unwrap_or(1)
}

fn array<'a>(report: &'a Value, pointer: &str) -> &'a [Value] {
    report.pointer(pointer).and_then(Value::as_array).map_or(&[], Vec::as_slice)
}

fn name(v: &Value) -> String {
    v.get("name").and_then(Value::as_str).unwrap_or("?").to_string()
}

/// Table: the controlled comparison (flag precision / recall / F1 on clean
/// scenes, F1 under perception noise), default planner.
pub fn controlled(report: &Value) -> Table {
    let sd = seeds(report) > 1;
    let noise: Vec<String> = array(report, "/config/noise_levels").iter().filter_map(Value::as_f64).map(|n| format!("{n:.1}")).collect();
    let mut columns = vec!["method".to_string(), "precision".into(), "recall".into(), "F1".into()];
    columns.extend(noise.iter().map(|n| format!("F1 @ σ={n} m")));
    let rows = array(report, "/controlled/methods")
        .iter()
        .map(|m| {
            let clean = m.get("clean").unwrap_or(&Value::Null);
            let nf = m.get("noise_f1").unwrap_or(&Value::Null);
            let mut row = vec![Cell::label(name(m)), num(clean, "precision", 3, sd), num(clean, "recall", 3, sd), num(clean, "f1", 3, sd)];
            row.extend(noise.iter().map(|n| num(nf, n, 3, sd)));
            row
        })
        .collect();
    Table {
        id: "controlled",
        title: "Controlled comparison".into(),
        caption: "Flags against construction ground truth (spurious = positive), default planner, clean and noisy SpurGen.".into(),
        columns,
        rows,
    }
}

/// Table: the probes of the default planner with no module, physics-only and PCR.
pub fn probe(report: &Value) -> Table {
    let sd = seeds(report) > 1;
    let rows = array(report, "/probe/modules")
        .iter()
        .map(|m| {
            vec![
                Cell::label(name(m)),
                num(m, "csi_rho", 3, sd),
                num(m, "csi_gt", 3, sd),
                num(m, "csi_ins", 3, sd),
                num(m, "masked_pct", 1, sd),
            ]
        })
        .collect();
    Table {
        id: "probe",
        title: "Probes".into(),
        caption: "CSI-ρ is degenerate for physics-only (its deletion is a no-op); CSI-gt and CSI-ins are not.".into(),
        columns: vec!["module".into(), "CSI-ρ".into(), "CSI-gt".into(), "CSI-ins".into(), "masked %".into()],
        rows,
    }
}

/// Table: planner × module.
pub fn matrix(report: &Value) -> Table {
    let sd = seeds(report) > 1;
    let mut rows = Vec::new();
    for p in array(report, "/matrix/planners") {
        for m in p.get("modules").and_then(Value::as_array).map_or(&[][..], Vec::as_slice) {
            rows.push(vec![
                Cell::label(name(p)),
                Cell::label(name(m)),
                num(m, "flag_f1", 3, sd),
                num(m, "csi_ins", 3, sd),
                num(m, "csi_rho", 3, sd),
                num(m, "cri", 3, sd),
                num(m, "ccs", 3, sd),
                num(m, "masked_pct", 1, sd),
            ]);
        }
    }
    Table {
        id: "matrix",
        title: "Planner × module".into(),
        caption: "Every flagging module in front of every mock planner; flag F1 is undefined (—) for no module.".into(),
        columns: ["planner", "module", "flag F1", "CSI-ins", "CSI-ρ", "CRI", "CCS", "masked %"].map(String::from).to_vec(),
        rows,
    }
}

/// The three live tables.
pub fn tables(report: &Value) -> Vec<Table> {
    vec![controlled(report), probe(report), matrix(report)]
}

/// The file name (without extension) of an export of `report`: the
/// settings it was computed for, so exports of different settings do not
/// overwrite each other and a file says what it holds.
pub fn export_stem(report: &Value) -> String {
    let c = report.get("config").unwrap_or(&Value::Null);
    let n = |k: &str| c.get(k).and_then(Value::as_f64).map_or_else(|| String::from("na"), |v| v.to_string());
    let removal = c.get("removal").and_then(Value::as_str).unwrap_or("na");
    format!(
        "cadet-bench_seed{}_seeds{}_scenes{}_theta{}_rho{}-{}_lambda{}_{removal}",
        n("seed_base"),
        n("seeds"),
        n("scenes"),
        n("theta"),
        n("rho_lo"),
        n("rho_hi"),
        n("lambda")
    )
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) { format!("\"{}\"", s.replace('"', "\"\"")) } else { s.to_string() }
}

/// The tables as one CSV: a `table` column, then each table's columns, with
/// every number at full precision and its sd in a `_sd` column.
pub fn to_csv(tables: &[Table]) -> String {
    let mut out = String::new();
    for t in tables {
        let mut header = vec![String::from("table")];
        for (k, c) in t.columns.iter().enumerate() {
            header.push(c.clone());
            if t.rows.iter().any(|r| r.get(k).is_some_and(|cell| cell.sd.is_some())) {
                header.push(format!("{c} sd"));
            }
        }
        out.push_str(&header.iter().map(|h| csv_field(h)).collect::<Vec<_>>().join(","));
        out.push('\n');
        for row in &t.rows {
            let mut fields = vec![t.id.to_string()];
            for (k, cell) in row.iter().enumerate() {
                fields.push(cell.value.map_or_else(|| if cell.text == "—" { String::new() } else { cell.text.clone() }, |v| v.to_string()));
                if t.rows.iter().any(|r| r.get(k).is_some_and(|c| c.sd.is_some())) {
                    fields.push(cell.sd.map(|s| s.to_string()).unwrap_or_default());
                }
            }
            out.push_str(&fields.iter().map(|f| csv_field(f)).collect::<Vec<_>>().join(","));
            out.push('\n');
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use cadet_core::AuditParams;
    use cadet_core::method::tcm::RemovalOperator;

    #[test]
    fn tables_carry_the_report_numbers() {
        let config = BenchConfig::new(1, 0, 30, AuditParams::default(), RemovalOperator::Null).unwrap();
        let report = bench_report(&config).unwrap();
        let t = controlled(&report);
        assert_eq!(t.rows.len(), 6);
        let pcr = t.rows.iter().find(|r| r[0].text == "pcr").unwrap();
        let f1 = report.pointer("/controlled/methods/5/clean/f1").and_then(Value::as_f64).unwrap();
        assert_eq!(pcr[3].value, Some(f1));
        assert_eq!(matrix(&report).rows.len(), 4 * 7);
        let csv = to_csv(&tables(&report));
        assert!(csv.starts_with("table,method,precision,precision sd"));
        assert!(csv.contains(&f1.to_string()));
        assert_eq!(export_stem(&report), "cadet-bench_seed0_seeds1_scenes30_theta0.5_rho0.2-0.6_lambda1_null");
    }
}
