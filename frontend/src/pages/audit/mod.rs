//! The "Audit a planner" page (`?page=audit`): a frozen planning head on
//! the server (`cadet serve --models DIR`) audited on the user's frame
//! files. Choose a model, add frames (files, a folder, or drag and drop),
//! set the parameters, start; the run streams in (both phases' progress,
//! a row per frame, the selected frame's bird's-eye view), then the
//! summary tables and the server's figures. Past runs reopen from the
//! history (streamed again from the start).
//!
//! Everything is computed on the server; this page only shows its
//! records (`cadet_core::record`). Fetch code lives in [`crate::api`], the
//! run's pure state in [`crate::state::audit`], the page's controller in
//! [`state`].
#![allow(
    clippy::large_types_passed_by_value,
    reason = "the components take `AuditState`, a `Copy` bundle of signal handles, by value as Leptos props are"
)]

mod bev;
mod files;
mod form;
mod history;
mod run;
pub mod state;
mod summary;

use leptos::prelude::*;

use crate::api;
use crate::components::nav::{Page, PageNav};
use crate::state::audit::unknown_query_keys;
use crate::web;
use bev::{AgentTable, Bev};
use form::NewAudit;
use history::History;
use run::{FrameTable, RunPanel};
use state::AuditState;
use summary::{Figures, SummaryTables};

/// The page: header with the page switch, the new-audit form and the
/// history on the left, the open run on the right.
#[component]
pub fn AuditPage() -> impl IntoView {
    let state = AuditState::new();
    state.load_models();
    state.load_history();
    let query = web::query();
    if let Some(id) = run_in_query(&query) {
        state.open(id);
    }
    state.history_note.set(unknown_query_keys(&query));
    on_cleanup(move || state.stop_stream());
    web::set_title("Audit a planner — CADET");
    view! {
        <div class="app audit-page">
            <a class="skip" href="#main">"Skip to the run"</a>
            <header class="top">
                <div>
                    <h1>"CADET workbench"</h1>
                    <p class="sub">"Audit a frozen planning head on your own frames: influence by ablation, the physics prior, PCR flags and test-time masking, computed by the server."</p>
                </div>
                <PageNav current=Page::Audit />
            </header>
            <TokenBar state />
            <div class="layout audit-layout">
                <aside class="side">
                    <NewAudit state />
                    <History state />
                </aside>
                <main class="main" id="main" tabindex="-1">
                    <RunPanel state />
                    <Show when=move || state.run.with(Option::is_some)>
                        <div class="row">
                            <FrameTable state />
                            <Bev state />
                        </div>
                        <AgentTable state />
                        <SummaryTables state />
                        <Figures state />
                    </Show>
                </main>
            </div>
        </div>
    }
}

/// `run=<id>` of the page's query; given twice, the last, as the
/// workbench reads a setting given twice.
fn run_in_query(query: &str) -> Option<String> {
    let params = web_sys::UrlSearchParams::new_with_str(query).ok()?;
    params.get_all("run").pop().as_string().filter(|id| !id.is_empty())
}

/// The bearer-token field: shown once the API has answered 401 (or a
/// token is kept for this tab).
#[component]
fn TokenBar(state: AuditState) -> impl IntoView {
    let draft = RwSignal::new(String::new());
    let has_token = RwSignal::new(api::token().is_some());
    let apply = move |token: Option<String>| {
        api::set_token(token.as_deref());
        has_token.set(api::token().is_some());
        draft.set(String::new());
        state.needs_token.set(has_token.get_untracked());
        state.load_models();
        state.load_history();
        if let Some(id) = state.run.with_untracked(|r| r.as_ref().map(|r| r.id.clone())) {
            state.open(id);
        }
    };
    view! {
        <Show when=move || state.needs_token.get()>
            <form class="token-bar" id="token-bar" aria-label="Server token"
                on:submit=move |ev| {
                    ev.prevent_default();
                    apply(Some(draft.get_untracked()));
                }>
                <label for="api-token">
                    {move || if has_token.get() { "The server's token (kept for this tab; enter another to replace it)" } else { "This server needs a token (cadet serve --token)" }}
                </label>
                <input id="api-token" type="password" autocomplete="off" prop:value=move || draft.get()
                    on:input=move |ev| draft.set(event_target_value(&ev)) />
                <button type="submit" id="api-token-use">"Use token"</button>
                <Show when=move || has_token.get()>
                    <button type="button" on:click=move |_| apply(None)>"Forget token"</button>
                </Show>
            </form>
        </Show>
    }
}
