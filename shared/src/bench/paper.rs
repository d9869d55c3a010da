//! Paper vs ours: every number the paper reports for its synthetic tables
//! and sweep figures, beside ours (mean ± sd over seeds) and the difference.
//!
//! The paper's values live in one data file, `shared/data/paper-values.json`,
//! each with the table (or text passage) and row it comes from and the path
//! of our value in the bench JSON. A path is `/`-separated; a segment
//! `key[field=value]` picks the element of the array `key` whose `field` has
//! that value (numbers compare as numbers). Our sd is the sibling `<key>_sd`,
//! or, for an entry of a map keyed by data (`noise_f1/1.0`), the same entry
//! of the sibling map (`noise_f1_sd/1.0`).
//!
//! A difference is *marked* when it exceeds `2 sd + 0.05` in score units;
//! for a percentage the 0.05 is 5 points, for a count or a distance it is 5 %
//! of the paper's value. A bound (`at_least`, e.g. "CCS >= 0.99 throughout")
//! is marked only when ours falls below it by more than that.

use serde::{Deserialize, Serialize};
use serde_json::Value;

/// The paper's values, compiled in so the browser has them too.
pub const PAPER_VALUES_JSON: &str = include_str!("../../data/paper-values.json");

/// How a paper value is read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Unit {
    /// A number in [0, 1] (the data file's default).
    #[default]
    Score,
    Percent,
    Count,
    #[serde(rename = "m")]
    Metres,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Relation {
    /// The paper reports this value (the data file's default).
    #[default]
    About,
    /// The paper reports a lower bound.
    AtLeast,
}

/// One number of the paper.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PaperValue {
    pub table: String,
    pub row: String,
    pub column: String,
    pub value: f64,
    #[serde(default)]
    pub unit: Unit,
    #[serde(default)]
    pub relation: Relation,
    /// Path of our value in the bench JSON.
    pub ours: String,
}

#[derive(Debug, Deserialize)]
struct PaperFile {
    values: Vec<PaperValue>,
}

/// One line of the comparison.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PaperRow {
    pub table: String,
    pub row: String,
    pub column: String,
    pub unit: Unit,
    pub relation: Relation,
    pub paper: f64,
    /// `None` when our report has no such number (or it is undefined).
    pub ours: Option<f64>,
    pub ours_sd: Option<f64>,
    /// Ours minus the paper's.
    pub difference: Option<f64>,
    /// `2 sd + 0.05` in the value's unit.
    pub tolerance: Option<f64>,
    pub marked: bool,
}

/// The `paper` block of the bench JSON.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PaperComparison {
    pub source: &'static str,
    pub rule: &'static str,
    pub rows: Vec<PaperRow>,
    /// Rows whose difference is marked.
    pub marked: usize,
    /// Rows with no number of ours to compare.
    pub missing: usize,
    /// The settings of this run that are not the paper's protocol
    /// (`ReportConfig::departures_from_paper`), each as `name value (paper:
    /// value)`: empty when the comparison is like for like.
    pub departures: Vec<String>,
}

/// The paper's values from the compiled-in data file.
pub fn paper_values() -> Result<Vec<PaperValue>, serde_json::Error> {
    Ok(serde_json::from_str::<PaperFile>(PAPER_VALUES_JSON)?.values)
}

/// The value at `path` in `root` (see the module docs), and its sd.
pub fn lookup(root: &Value, path: &str) -> Option<(f64, Option<f64>)> {
    let mut node = root;
    let mut parent = root;
    let mut grandparent = root;
    let mut parent_key = "";
    let mut last = "";
    for segment in path.split('/') {
        grandparent = parent;
        parent = node;
        parent_key = last;
        last = segment;
        node = match segment.split_once('[') {
            None => node.get(segment)?,
            Some((key, selector)) => {
                let (field, wanted) = selector.strip_suffix(']')?.split_once('=')?;
                node.get(key)?.as_array()?.iter().find(|item| item.get(field).is_some_and(|v| matches(v, wanted)))?
            }
        };
    }
    let value = node.as_f64()?;
    // A number's sd is beside it (`k_sd`); an entry of a map whose keys are
    // data (noise levels) has it in the sibling map (`map_sd/k`).
    let sd = parent
        .get(format!("{last}_sd"))
        .or_else(|| grandparent.get(format!("{parent_key}_sd")).and_then(|sds| sds.get(last)))
        .and_then(Value::as_f64);
    Some((value, sd))
}

fn matches(value: &Value, wanted: &str) -> bool {
    match (value, wanted.parse::<f64>()) {
        (Value::Number(n), Ok(w)) => n.as_f64().is_some_and(|v| (v - w).abs() < 1e-9),
        (Value::String(s), _) => s == wanted,
        _ => false,
    }
}

/// The comparison of `values` against a bench report serialised to JSON.
pub fn compare(values: &[PaperValue], report: &Value) -> PaperComparison {
    let rows: Vec<PaperRow> = values.iter().map(|v| row(v, report)).collect();
    PaperComparison {
        source: "shared/data/paper-values.json",
        rule: "marked when |ours - paper| > 2 sd + 0.05 (percent: 5 points; counts and metres: 5 % of the paper's value); a bound only when ours is below it; with one seed (no sd) the slack alone",
        marked: rows.iter().filter(|r| r.marked).count(),
        missing: rows.iter().filter(|r| r.ours.is_none()).count(),
        rows,
        departures: Vec::new(),
    }
}

fn row(v: &PaperValue, report: &Value) -> PaperRow {
    let found = lookup(report, &v.ours);
    let ours = found.map(|(m, _)| m);
    // No sd beside the value (one seed: a sample sd needs two) is null, not
    // 0; the tolerance is then the slack alone.
    let ours_sd = found.and_then(|(_, sd)| sd);
    let slack = match v.unit {
        Unit::Score => 0.05,
        Unit::Percent => 5.0,
        Unit::Count | Unit::Metres => 0.05 * v.value.abs(),
    };
    let tolerance = ours.map(|_| 2.0 * ours_sd.unwrap_or(0.0) + slack);
    let difference = ours.map(|m| m - v.value);
    // Beyond the tolerance by more than the rounding of decimal inputs: 0.95
    // against 1.0 differs by 0.050000000000000044 in binary, which is 0.05,
    // the slack itself, and within it.
    let beyond = |excess: f64, t: f64| excess > t + 1e-9 * t.abs().max(1.0);
    let marked = match (difference, tolerance, v.relation) {
        (Some(d), Some(t), Relation::About) => beyond(d.abs(), t),
        (Some(d), Some(t), Relation::AtLeast) => beyond(-d, t),
        _ => false,
    };
    PaperRow {
        table: v.table.clone(),
        row: v.row.clone(),
        column: v.column.clone(),
        unit: v.unit,
        relation: v.relation,
        paper: v.value,
        ours,
        ours_sd,
        difference,
        tolerance,
        marked,
    }
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn the_data_file_parses_and_names_its_sources() {
        let values = paper_values().unwrap();
        assert!(values.len() > 200);
        assert!(values.iter().all(|v| !v.table.is_empty() && !v.row.is_empty() && !v.ours.is_empty() && v.value.is_finite()));
        // Table II's PCR row, as the paper prints it.
        let pcr_f1 = values.iter().find(|v| v.ours == "controlled/methods[name=pcr]/clean/f1").unwrap();
        assert_eq!((pcr_f1.table.as_str(), pcr_f1.value), ("Table II", 0.92));
    }

    #[test]
    fn every_paper_value_has_a_number_of_ours() {
        use crate::bench::experiments::{BenchConfig, bench_report};
        use crate::method::tcm::RemovalOperator;
        use crate::params::AuditParams;
        let config = BenchConfig::new(1, 0, 60, AuditParams::default(), RemovalOperator::Null).unwrap();
        let paper = bench_report(&config).unwrap().paper.unwrap();
        let missing: Vec<_> =
            paper.rows.iter().filter(|r| r.ours.is_none()).map(|r| format!("{} / {} / {}", r.table, r.row, r.column)).collect();
        assert!(missing.is_empty(), "no number of ours for {missing:?}");
        assert_eq!(paper.missing, 0);
    }

    #[test]
    fn paths_pick_array_elements_by_name_and_by_number() {
        let report = serde_json::json!({
            "controlled": {"methods": [{"name": "a", "f1": 0.1, "f1_sd": 0.01}, {"name": "pcr", "f1": 0.9, "f1_sd": 0.02}]},
            "sensitivity": {"theta": [{"value": 0.3, "f1": 0.7}]},
            "noise_f1": {"1.0": 0.5}, "noise_f1_sd": {"1.0": 0.1}
        });
        assert_eq!(lookup(&report, "controlled/methods[name=pcr]/f1"), Some((0.9, Some(0.02))));
        assert_eq!(lookup(&report, "sensitivity/theta[value=0.30]/f1"), Some((0.7, None)));
        assert_eq!(lookup(&report, "noise_f1/1.0"), Some((0.5, Some(0.1))));
        assert_eq!(lookup(&report, "controlled/methods[name=nope]/f1"), None);
        assert_eq!(lookup(&report, "controlled/methods"), None, "not a number");
    }

    #[test]
    fn differences_beyond_two_sd_plus_slack_are_marked() {
        let value = |ours: &str, paper: f64, unit, relation| PaperValue {
            table: "T".into(),
            row: "r".into(),
            column: "c".into(),
            value: paper,
            unit,
            relation,
            ours: ours.into(),
        };
        let report = serde_json::json!({"x": 0.80, "x_sd": 0.01, "pct": 60.0, "n": 100.0, "p": 0.95});
        let values = [
            value("x", 0.86, Unit::Score, Relation::About),      // |-0.06| <= 0.07: not marked
            value("x", 0.88, Unit::Score, Relation::About),      // |-0.08| > 0.07: marked
            value("x", 0.99, Unit::Score, Relation::AtLeast),    // 0.19 below the bound: marked
            value("x", 0.70, Unit::Score, Relation::AtLeast),    // above the bound: not marked
            value("pct", 67.0, Unit::Percent, Relation::About),  // 7 points > 5: marked
            value("n", 104.0, Unit::Count, Relation::About),     // 4 <= 5.2: not marked
            value("missing", 1.0, Unit::Score, Relation::About), // no number of ours
            value("p", 1.0, Unit::Score, Relation::About),       // 0.05 (0.050000000000000044 in binary) <= 0.05: not marked
            value("p", 1.0001, Unit::Score, Relation::About),    // 0.0501 > 0.05: marked
        ];
        let c = compare(&values, &report);
        let marks: Vec<bool> = c.rows.iter().map(|r| r.marked).collect();
        assert_eq!(marks, [false, true, true, false, true, false, false, false, true]);
        assert_eq!((c.marked, c.missing), (4, 1));
        assert!((c.rows[1].difference.unwrap() + 0.08).abs() < 1e-12);
        // An sd is reported only where the report has one (one seed has none):
        // then the tolerance is the slack alone.
        assert_eq!((c.rows[0].ours_sd, c.rows[4].ours_sd), (Some(0.01), None));
        assert_eq!((c.rows[4].tolerance, c.rows[6].tolerance), (Some(5.0), None));
    }
}
