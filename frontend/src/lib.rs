//! The CADET workbench: a Leptos (client-side rendered) app in which
//! `cadet-core` generates SpurGen scenes, audits them with a mock planner,
//! re-thresholds PCR as the sliders move, and computes the paper's tables —
//! all in the browser, with no server round trip. `cadet serve` only serves
//! the files Trunk builds into `static/dist`.
//!
//! Layout: [`settings`] (the controls and their URL form), [`workspace`]
//! (the audited set, chunked generation, re-thresholding, the scene list and
//! the inspector's words), [`bench`] (the live tables, the report crate's
//! tables of the core's bench report), and
//! the views under `views/` (wasm32 only), with the wgpu scene renderer in
//! `views/gpu.rs`.
//!
//! A second page, "Audit a planner" (`?page=audit`), audits a real
//! planning head on the server: [`api`] (the server's API, the only fetch
//! code), [`audit`] (the page's pure state) and `views/audit_*.rs`.

pub mod api;
pub mod audit;
pub mod bench;
pub mod settings;
pub mod workspace;

pub mod app;
#[cfg(target_arch = "wasm32")]
mod bench_client;
pub mod views;
pub mod web;
pub mod worker;

use leptos::prelude::*;

pub use app::{AppState, BenchMode};
use settings::Settings;
use views::audit_page::AuditPage;
use views::controls::Controls;
use views::inspector::Inspector;
use views::nav::{Page, PageNav};
use views::plane::Plane;
use views::scene_view::{SceneView, export_png};
use views::scenes::SceneList;
use views::status::{Footer, Notices, Progress};
use views::tables::Tables;

/// The worker script Trunk writes for the `bench-worker` binary.
pub const WORKER_URL: &str = "./bench-worker_loader.js";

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

/// The page for given settings (the tests mount this directly).
#[allow(clippy::needless_pass_by_value)] // Leptos props are owned
#[component]
pub fn Workbench(
    settings: Settings,
    notices: Vec<settings::Notice>,
    mode: BenchMode,
    #[prop(optional)] auto_select: bool,
) -> impl IntoView {
    let state = AppState::new(settings, notices);
    state.auto_select.set_value(auto_select);
    #[cfg(target_arch = "wasm32")]
    {
        let client = bench_client::BenchClient::new(state, &mode);
        Effect::new(move |_| {
            let s = state.settings.get();
            state.apply(&s);
            if let Ok(config) = s.bench_config() {
                client.request(config, s.bench_command());
            }
        });
    }
    #[cfg(not(target_arch = "wasm32"))]
    let _ = mode;
    let on_png = Callback::new(move |()| export_png(&state));
    view! {
        <div class="app">
            <header class="top">
                <div>
                    <h1>"CADET workbench"</h1>
                    <p class="sub">"Physics-grounded causal auditing of a frozen planner on SpurGen scenes — generated, audited and re-thresholded in your browser."</p>
                </div>
                <PageNav current=Page::Workbench />
                <Progress state />
            </header>
            <Notices state />
            <div class="layout">
                <aside class="side"><Controls state /></aside>
                <main class="main">
                    <div class="row">
                        <SceneView state />
                        <Inspector state />
                    </div>
                    <div class="row">
                        <Plane state />
                        <SceneList state />
                    </div>
                    <Tables state on_png />
                </main>
            </div>
            <Footer state />
        </div>
    }
}
