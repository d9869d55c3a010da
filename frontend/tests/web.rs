//! Browser tests (wasm-bindgen-test in headless Chromium): the wasm build's
//! bench report equals the native one, and the mounted workbench shows the
//! flags and table cells the core computes, before and after a slider move.
#![cfg(target_arch = "wasm32")]
// wasm_bindgen_test functions and their helpers are tests: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used)]

use cadet_core::AuditParams;
use cadet_core::bench::experiments::BenchConfig;
use cadet_core::bench::experiments::bench_report;
use cadet_core::method::criteria::Criterion;
use cadet_core::method::tcm::RemovalOperator;
use cadet_workbench::BenchMode;
use cadet_workbench::pages::workbench::Workbench;
use cadet_workbench::state::bench::bench_view;
use cadet_workbench::state::settings::Settings;
use cadet_workbench::state::workspace::{SortKey, Workspace, sorted_rows};
use cadet_workbench::web::next_macrotask;
use leptos::prelude::*;
use wasm_bindgen::JsCast;
use wasm_bindgen_test::*;

wasm_bindgen_test_configure!(run_in_browser);

const FIXTURE: &str = include_str!("../../shared/tests/data/bench-seeds1-scenes60.json");

#[wasm_bindgen_test]
fn bench_report_in_wasm_equals_the_native_fixture() {
    let config = BenchConfig::new(1, 0, 60, AuditParams::default(), RemovalOperator::Null).unwrap();
    let report = serde_json::to_value(bench_report(&config).unwrap()).unwrap();
    let fixture: serde_json::Value = serde_json::from_str(FIXTURE).unwrap();
    let mut diffs = Vec::new();
    differences("", &report, &fixture, &mut diffs);
    assert!(diffs.is_empty(), "{} numbers differ, native vs wasm:\n{}", diffs.len(), diffs.join("\n"));
    assert_eq!(report, fixture);
}

/// Paths where two JSON values differ, with both values.
fn differences(path: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for (k, v) in x {
                differences(&format!("{path}/{k}"), v, y.get(k).unwrap_or(&Value::Null), out);
            }
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
            for (k, (v, w)) in x.iter().zip(y).enumerate() {
                differences(&format!("{path}/{k}"), v, w, out);
            }
        }
        _ if a != b => out.push(format!("{path}: wasm {a} native {b}")),
        _ => {}
    }
}

fn doc() -> web_sys::Document {
    web_sys::window().unwrap().document().unwrap()
}

fn text(selector: &str) -> Option<String> {
    doc().query_selector(selector).ok().flatten().and_then(|e| e.text_content())
}

async fn until(what: &str, ok: impl Fn() -> bool) {
    for _ in 0..2000 {
        if ok() {
            return;
        }
        next_macrotask().await;
    }
    panic!("timed out waiting for {what}");
}

fn pcr_flagged(settings: &Settings) -> usize {
    let ws = Workspace::build(settings.gen_key(), settings.params, Criterion::Pcr, settings.removal).unwrap();
    ws.quality.iter().find(|q| q.criterion == Criterion::Pcr).unwrap().flagged
}

const FLAGGED: &str = "#table-quality tr[data-criterion=pcr] td[data-col=flagged]";
const PCR_F1: &str = "#table-controlled tbody tr:last-child td:nth-child(4)";

/// PCR's clean F1 as the controlled table shows it (its last row, fourth column).
fn pcr_f1(view: &cadet_workbench::state::bench::BenchView) -> String {
    let table = view.tables.iter().find(|t| t.name == "controlled").unwrap();
    table.rows.last().unwrap()[3].shown()
}

#[wasm_bindgen_test]
async fn moving_theta_changes_flags_and_tables_as_the_core_says() {
    let host = doc().create_element("div").unwrap();
    doc().body().unwrap().append_child(&host).unwrap();
    let mut settings = Settings { scenes: 60, ..Settings::default() };
    let s = settings;
    let _mounted = leptos::mount::mount_to(host.unchecked_into(), move || {
        view! { <Workbench settings=s notices=Vec::new() mode=BenchMode::MainThread /> }
    });

    until("the audit", || doc().get_element_by_id("ready").is_some() && text(FLAGGED).is_some()).await;
    let before = pcr_flagged(&settings);
    assert_eq!(text(FLAGGED).unwrap(), before.to_string());
    until("the bench tables", || text(PCR_F1).is_some()).await;
    let view = bench_view(&settings.bench_config().unwrap()).unwrap();
    assert_eq!(text(PCR_F1).unwrap(), pcr_f1(&view));

    // Move the theta slider as a user would (value + input event).
    let theta: web_sys::HtmlInputElement = doc().get_element_by_id("theta").unwrap().unchecked_into();
    theta.set_value("0.3");
    theta.dispatch_event(&web_sys::Event::new("input").unwrap()).unwrap();
    settings.params = AuditParams::new(0.3, 0.2, 0.6, 1.0).unwrap();
    let after = pcr_flagged(&settings);
    assert!(after > before, "a lower theta flags more ({after} vs {before})");
    until("the re-threshold", || text(FLAGGED) == Some(after.to_string())).await;
    assert_eq!(text("#theta-value").unwrap(), "0.30");

    // The scene list shows the core's rows for theta = 0.3, in order (its
    // cells are rewritten in place on every step).
    let ws = Workspace::build(settings.gen_key(), settings.params, Criterion::Pcr, settings.removal).unwrap();
    let want: Vec<String> =
        sorted_rows(ws.rows.iter(), SortKey::Correction).iter().take(10).map(|r| format!("#{} {:+.2}", r.id, r.correction_m)).collect();
    let shown = || -> Vec<String> {
        (1..=10)
            .map(|k| {
                let cell = |c: usize| text(&format!("#scene-table tbody tr:nth-child({k}) td:nth-child({c})")).unwrap_or_default();
                format!("{} {}", cell(2), cell(8).trim_start_matches("⚠ "))
            })
            .collect()
    };
    until("the scene list", || shown() == want).await;

    // The bench tables follow, with the core's numbers for theta = 0.3.
    let view = bench_view(&settings.bench_config().unwrap()).unwrap();
    let want = pcr_f1(&view);
    until("the new bench tables", || text(PCR_F1) == Some(want.clone())).await;

    // Selecting a scene fills the inspector with its terms.
    let first = doc().query_selector("#scene-table tbody button.link").unwrap().unwrap();
    first.unchecked_ref::<web_sys::HtmlElement>().click();
    let agent = doc().query_selector(".agents button.agent").unwrap();
    agent.unwrap().unchecked_ref::<web_sys::HtmlElement>().click();
    until("the inspector", || text("#verdict").is_some()).await;
    assert!(text("#agent-detail dd[data-term=PCR]").is_some());
}
