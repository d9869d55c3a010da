//! The SpurGen workbench page (`/`): the controls, the scene view, the
//! inspector, the influence–physics plane, the scene list and the tables.

mod controls;
mod inspector;
mod plane;
mod scene_view;
mod scenes;
mod status;
mod tables;

use leptos::prelude::*;

use crate::components::nav::{Page, PageNav};
use crate::state::settings::{self, Settings};
use crate::state::workbench::{AppState, BenchMode};
use controls::Controls;
use inspector::Inspector;
use plane::Plane;
use scene_view::{SceneView, export_png};
use scenes::SceneList;
use status::{Footer, Notices, Progress};
use tables::Tables;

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
        let client = crate::worker::client::BenchClient::new(state, &mode);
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
            <a class="skip" href="#main">"Skip to the scene and tables"</a>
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
                <main class="main" id="main" tabindex="-1">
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
