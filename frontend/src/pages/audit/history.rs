//! Past runs (`GET /api/audits`, newest first): open one (its stream
//! again from the start), delete it, resume an interrupted one.

use cadet_api::{RunInfo, RunStatus};
use leptos::prelude::*;

use super::state::{AuditState, Load};

/// `created_ms` as local `YYYY-MM-DD HH:MM`.
// Milliseconds since 1970 stay below 2^53: the cast is exact.
fn when(ms: i64) -> String {
    let d = js_sys::Date::new(&(ms as f64).into());
    format!("{:04}-{:02}-{:02} {:02}:{:02}", d.get_full_year(), d.get_month() + 1, d.get_date(), d.get_hours(), d.get_minutes())
}

fn entry(state: &AuditState, run: RunInfo) -> impl IntoView {
    let state = *state;
    let id = run.id.clone();
    let current = {
        let id = id.clone();
        move || state.run.with(|r| r.as_ref().is_some_and(|r| r.id == id))
    };
    let (open_id, delete_id, resume_id) = (id.clone(), id.clone(), id.clone());
    let p = run.params.params();
    let params =
        format!("θ {:.2} · ρ {:.2}–{:.2} · λ {:.2} · {}", p.theta(), p.rho_lo(), p.rho_hi(), p.lambda(), run.params.removal().audit_name());
    let interrupted = run.status == RunStatus::Interrupted;
    view! {
        <li class="run-entry" class:current=current data-id=id.clone() data-status=run.status.name()>
            <button type="button" class="run-open" aria-label=format!("Open run {id} ({}, {} frames, {})", run.model, run.frames, run.status.name())
                on:click=move |_| state.open(open_id.clone())>
                <span class="run-model">{run.model.clone()}</span>
                <span class="run-meta">{format!("{} frame(s) · {} · {}", run.frames, when(run.created_ms), id.get(..8).unwrap_or(&id))}</span>
                <span class="run-meta">{params}</span>
            </button>
            <span class="badge" data-status=run.status.name()>{run.status.name()}</span>
            <div class="run-actions">
                {interrupted.then(|| view! {
                    <button type="button" class="small" on:click=move |_| state.resume(resume_id.clone())
                        aria-label=format!("Resume run {id}")>"resume"</button>
                })}
                <button type="button" class="small" on:click=move |_| state.delete(delete_id.clone())
                    aria-label=format!("Delete run {}", run.id)>"delete"</button>
            </div>
            {run.error.map(|e| view! { <p class="note run-error">{e}</p> })}
        </li>
    }
}

#[component]
pub fn History(state: AuditState) -> impl IntoView {
    view! {
        <section class="panel history" aria-labelledby="history-title">
            <header>
                <h2 id="history-title" tabindex="-1">"Past runs"</h2>
                <button type="button" class="small" id="history-refresh" on:click=move |_| state.load_history()>"refresh"</button>
            </header>
            <p class="error" role="alert">{move || state.history_note.get()}</p>
            <p class="visually-hidden" role="status" id="history-done">{move || state.history_done.get()}</p>
            {move || match state.history.get() {
                Load::Loading => view! { <p class="sub">"loading…"</p> }.into_any(),
                Load::Failed(e) => view! { <p class="error" role="alert">{format!("Could not list the runs: {e}")}</p> }.into_any(),
                Load::Ready(runs) if runs.is_empty() => view! { <p class="sub" id="history-empty">"No runs on this server yet."</p> }.into_any(),
                Load::Ready(runs) => view! {
                    <ul class="runs" id="history">{runs.into_iter().map(|r| entry(&state, r)).collect_view()}</ul>
                }
                .into_any(),
            }}
        </section>
    }
}
