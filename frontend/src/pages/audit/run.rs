//! The open run: what it is and how far it got (both phases, its errors),
//! and the live per-frame table.

use leptos::prelude::*;

use cadet_api::{ErrorCode, RunStatus};

use super::state::AuditState;
use crate::state::audit::{RunView, list_key_target, progress_words};

/// One phase's bar.
fn phase_bar(id: &'static str, step: &'static str, name: &'static str, progress: Option<(usize, usize)>) -> impl IntoView {
    let (value, max, words) = match progress {
        Some((done, total)) => (done as f64, total.max(1) as f64, format!("{done} / {total} frames")),
        None => (0.0, 1.0, String::from("waiting")),
    };
    view! {
        <div class="phase">
            <label for=id><span class="step" aria-hidden="true">{step}</span>{name}</label>
            <progress id=id max=max value=value></progress>
            <span class="count">{words}</span>
        </div>
    }
}

fn params_text(run: &RunView) -> String {
    let files = run.files.map(|n| format!(" · {n} frame file(s)")).unwrap_or_default();
    let params = run
        .params
        .as_ref()
        .map(|p| {
            format!(
                " · θ {:.2} · ρ_lo {:.2} · ρ_hi {:.2} · λ {:.2} · removal {} · internal effect {}",
                p.params().theta(),
                p.params().rho_lo(),
                p.params().rho_hi(),
                p.params().lambda(),
                p.removal().audit_name(),
                if p.internal() { "on" } else { "off" }
            )
        })
        .unwrap_or_default();
    format!("{}{files}{params}", if run.model.is_empty() { "model not known yet" } else { &run.model })
}

/// The open run: what it is, its state, both phases, its errors.
#[component]
pub(super) fn RunPanel(state: AuditState) -> impl IntoView {
    // What the header shows changes a few times a run; the progress, on
    // every event, is read apart from it so the header's buttons stay the
    // same elements (a focused button is not rebuilt under the keyboard).
    let header = Memo::new(move |_| state.run.with(|r| r.as_ref().map(|r| (r.id.clone(), r.status, params_text(r)))));
    let has_frames = Memo::new(move |_| state.run.with(|r| r.as_ref().is_some_and(|r| !r.frames.is_empty())));
    let ablation = Memo::new(move |_| state.run.with(|r| r.as_ref().and_then(|r| r.ablation)));
    let masking = Memo::new(move |_| state.run.with(|r| r.as_ref().and_then(|r| r.masking)));
    // Prototype removal's pass between the two: a bar only in its runs.
    let dictionary = Memo::new(move |_| state.run.with(|r| r.as_ref().filter(|r| r.has_dictionary()).map(|r| r.dictionary)));
    let announced = Memo::new(move |_| {
        state.run.with(|r| r.as_ref().map(|r| progress_words(r.status, r.ablation, r.dictionary, r.masking)).unwrap_or_default())
    });
    let errors = Memo::new(move |_| state.run.with(|r| r.as_ref().map(|r| (r.errors.clone(), r.unreadable.clone())).unwrap_or_default()));
    let has = move |name: &'static str| state.reports.with(|r| r.iter().any(|n| n == name));
    move || match header.get() {
        None => view! {
            <section class="panel run intro" id="run">
                <h2>"No run open"</h2>
                <p>"Choose a planning head, add frame files and start an audit, or open a past run from the history. "
                   "Each frame is audited with batched forward passes only: every agent ablated once (influence), the physics prior ρ, "
                   "stability σ across environments, PCR flags, then test-time masking of the flagged agents."</p>
            </section>
        }
        .into_any(),
        Some((id, status, params)) => {
            let resume_id = id.clone();
            view! {
                <section class="panel run" id="run" aria-labelledby="run-title">
                    <header>
                        <h2 id="run-title" tabindex="-1">"Run "<code>{id.clone()}</code></h2>
                        <span class="badge" id="run-status" data-status=status.name()>{status.name()}</span>
                        <div class="exports" role="group" aria-label="Run actions">
                            <Show when=move || status == RunStatus::Interrupted>
                                {let id = resume_id.clone(); view! {
                                    <button type="button" id="run-resume" on:click=move |_| state.resume(id.clone())>"Resume"</button>
                                }}
                            </Show>
                            <Show when=move || has("summary.md")>
                                <button type="button" id="download-summary" on:click=move |_| state.download("summary.md")
                                    aria-label="Download the run's summary.md">"summary.md"</button>
                            </Show>
                            <Show when=move || has_frames.get()>
                                <button type="button" id="download-jsonl" on:click=move |_| state.download("audit.jsonl")
                                    aria-label="Download the run's frame records (audit.jsonl)">"audit.jsonl"</button>
                            </Show>
                        </div>
                        <p class="sub">{params}</p>
                    </header>
                    <div class="phases">
                        {move || phase_bar("progress-ablation", "1", "ablation: influence, ρ, σ", ablation.get())}
                        {move || dictionary.get().map(|d| phase_bar("progress-dictionary", "2", "dictionary: k-means of the set's agent queries", d))}
                        {move || {
                            let step = if dictionary.get().is_some() { "3" } else { "2" };
                            phase_bar("progress-masking", step, "masking: TCM plans and probes", masking.get())
                        }}
                    </div>
                    <p class="visually-hidden" id="run-progress-words" role="status">{move || announced.get()}</p>
                    <p class="note" id="stream-note" aria-live="polite">{move || state.stream_note.get()}</p>
                    {move || {
                        let (errors, unreadable) = errors.get();
                        (!errors.is_empty() || !unreadable.is_empty()).then(|| view! {
                            <ul class="run-errors" id="run-errors" role="alert">
                                {errors.into_iter().map(|e| {
                                    let what = match (e.fatal, e.frame) {
                                        (_, Some(k)) => format!("frame file {} was not audited: ", k + 1),
                                        (true, None) if e.code == ErrorCode::Interrupted => String::from("Interrupted: "),
                                        (true, None) => String::from("The run stopped: "),
                                        (false, None) => String::new(),
                                    };
                                    // The server's words name its API (POST .../resume); here it is a button.
                                    let message = if e.code == ErrorCode::Interrupted {
                                        String::from("the server stopped during this run; Resume continues it.")
                                    } else {
                                        e.message
                                    };
                                    view! { <li class:fatal=e.fatal data-code=e.code.as_str()>{what}{message}</li> }
                                }).collect_view()}
                                {unreadable.into_iter().map(|u| view! { <li>{format!("The page skipped {u}.")}</li> }).collect_view()}
                            </ul>
                        })
                    }}
                </section>
            }
            .into_any()
        }
    }
}

/// The live per-frame table; a row selects its frame.
#[component]
pub(super) fn FrameTable(state: AuditState) -> impl IntoView {
    // Keyed by run and position: reopening another run rebuilds the rows.
    let rows = Memo::new(move |_| {
        state.run.with(|r| r.as_ref().map(|r| r.rows.iter().map(|row| (r.id.clone(), row.clone())).collect::<Vec<_>>()).unwrap_or_default())
    });
    let expected = Memo::new(move |_| state.run.with(|r| r.as_ref().and_then(|r| r.files)));
    let select = move |k: usize| {
        state.selected.set(Some(k));
        state.selected_agent.set(None);
    };
    // The table is one tab stop (a run holds up to 10,000 frames): the
    // selected frame's button, or the first; the arrow keys, Page Up/Down,
    // Home and End move the selection and the focus along the rows.
    let current = move || state.selected.get().unwrap_or(0);
    let on_key = move |ev: web_sys::KeyboardEvent, k: usize| {
        let Some(to) = list_key_target(&ev.key(), k, rows.with_untracked(Vec::len)) else { return };
        ev.prevent_default();
        select(to);
        crate::web::after_updates(move || crate::web::focus(&format!("#frame-table tr[data-index=\"{to}\"] button")));
    };
    view! {
        <section class="panel frames" aria-labelledby="frames-title">
            <header>
                <h2 id="frames-title">"Frames"</h2>
                <p class="sub">{move || {
                    let n = rows.with(Vec::len);
                    match expected.get() {
                        Some(total) => format!("{n} of {total} audited · ↑ ↓ move between frames · plan correction: distance between the final waypoints of the base and the PCR-TCM plan"),
                        None => format!("{n} audited · ↑ ↓ move between frames"),
                    }
                }}</p>
            </header>
            <div class="scroll">
                <table id="frame-table" aria-labelledby="frames-title">
                    <thead>
                        <tr>
                            <th class="n">"#"</th><th>"frame"</th><th>"environment"</th><th class="n">"agents"</th>
                            <th class="n" title="flagged by PCR (masked by PCR-TCM)">"PCR flags"</th>
                            <th class="n" title="flagged by influence alone (occlusion baseline)">"influence-only"</th>
                            <th class="n" title="ρ ≥ ρ_hi: never flagged">"protected"</th>
                            <th class="n" title="distance between the final waypoints of the base and the PCR-TCM plan">"correction (m)"</th>
                        </tr>
                    </thead>
                    <tbody>
                        <For each=move || rows.get() key=|(id, r)| (id.clone(), r.index) let:pair>
                            {
                                let r = pair.1;
                                let k = r.index;
                                view! {
                                    <tr class:selected=move || state.selected.get() == Some(k) data-index=k.to_string()
                                        on:click=move |_| select(k)>
                                        <td class="n">{k + 1}</td>
                                        <td>
                                            <button type="button" class="link" aria-pressed=move || (state.selected.get() == Some(k)).to_string()
                                                tabindex=move || if current() == k { "0" } else { "-1" }
                                                on:keydown=move |ev| on_key(ev, k)
                                                on:click=move |ev| { ev.stop_propagation(); select(k); }>
                                                {r.frame_id.clone()}
                                            </button>
                                        </td>
                                        <td>{r.environment.clone()}</td>
                                        <td class="n">{r.agents}</td>
                                        <td class="n" class:flag={r.pcr_flags > 0}>{r.pcr_flags}</td>
                                        <td class="n">{r.influence_flags}</td>
                                        <td class="n" class:protect={r.protected > 0}>{r.protected}</td>
                                        <td class="n" data-value=r.correction_m.to_string()>{format!("{:.2}", r.correction_m)}</td>
                                    </tr>
                                }
                            }
                        </For>
                    </tbody>
                </table>
            </div>
        </section>
    }
}
