//! The CADET workbench: a Leptos (client-side rendered) app with two pages.
//! On the first, `cadet-core` generates SpurGen scenes, audits them with a
//! mock planner, re-thresholds PCR as the sliders move, and computes the
//! paper's tables — all in the browser, with no server round trip; on the
//! second ("Audit a planner", `?page=audit`) the server audits a real
//! planning head on the user's frames and the page follows the run.
//!
//! | module | one idea |
//! |---|---|
//! | [`state`] | the pure state: settings and their URL form, the audited set, the bench view, a run as its stream builds it; the workbench page's signals |
//! | [`pages`] | one folder per page: its components (and, for the audit page, its controller) |
//! | [`components`] | what both pages show: the table view, the page switch |
//! | [`gfx`] | the scene view's geometry and its wgpu renderer (WebGPU, else WebGL2) |
//! | [`worker`] | the bench in a Web Worker: the message protocol and the page's client |
//! | [`api`] | the only fetch code: the server's API, its event stream, the bearer token |
//! | [`web`] | small browser helpers (URL, clock, downloads, yields) |
//!
//! Tables, figures and colours come from `cadet-report`, the server's wire
//! types from `cadet-api`: the same definitions the CLI and the server use.

pub mod api;
pub mod components;
pub mod gfx;
pub mod pages;
pub mod state;
pub mod web;
pub mod worker;

// `wasm-pack test --headless --chrome frontend`: the unit tests run in the browser.
#[cfg(all(test, target_arch = "wasm32"))]
wasm_bindgen_test::wasm_bindgen_test_configure!(run_in_browser);

use leptos::prelude::*;

use components::nav::Page;
use pages::audit::AuditPage;
use pages::workbench::Workbench;
use state::settings::Settings;
pub use state::workbench::{AppState, BenchMode};

/// The worker script that starts the `bench-worker` binary (`static/bench-worker-loader.js`).
pub const WORKER_URL: &str = "./bench-worker-loader.js";

/// The page, with settings from the URL and the tables in the worker.
#[component]
pub fn App() -> impl IntoView {
    let query = web::query();
    if Page::from_query(&query) == Page::Audit {
        return view! { <AuditPage /> }.into_any();
    }
    let (settings, notices) = Settings::from_query(&query);
    let auto_select = !query.contains("scene=");
    view! { <Workbench settings notices mode=BenchMode::Worker(WORKER_URL.into()) auto_select /> }.into_any()
}
