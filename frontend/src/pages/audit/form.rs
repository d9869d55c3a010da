//! The new-audit form: the planning head, the frame files, the PCR and TCM
//! parameters, and the start button.

use cadet_api::{ModelInfo, PlanFormat};
use cadet_core::method::physics::Reach;
use cadet_core::method::stability::StabilityMode;
use cadet_core::method::tcm::RemovalOperator;
use leptos::prelude::*;

use super::files::{from_input, on_drop};
use super::state::{AuditState, Load};
use crate::state::audit::{AuditForm, human_bytes, shape_text, upload_words};

/// File names listed before "and N more".
const LISTED_FILES: usize = 10;

/// A number field of the parameters; a value that does not parse is named.
#[component]
fn ParamField(
    state: AuditState,
    id: &'static str,
    /// The parameter's name in the core's refusals (`theta`, `rho_lo`, ...).
    param: &'static str,
    label: &'static str,
    hint: &'static str,
    min: f64,
    max: Option<f64>,
    step: f64,
    get: fn(&AuditForm) -> f64,
    set: fn(&mut AuditForm, f64),
) -> impl IntoView {
    let value = Memo::new(move |_| get(&state.form.get()));
    // A refusal about this field marks it and is read with it.
    let invalid = Memo::new(move |_| state.form.with(|f| f.invalid_fields().contains(&param)));
    view! {
        <div class="field">
            <label for=id>{label}</label>
            <input id=id type="number" min=min max=max step=step
                aria-invalid=move || invalid.get().to_string()
                aria-describedby=move || if invalid.get() { format!("{id}-hint {PARAMS_ERROR_ID}") } else { format!("{id}-hint") }
                prop:value=move || value.get().to_string()
                on:change=move |ev| {
                    let raw = event_target_value(&ev);
                    match raw.trim().parse::<f64>() {
                        Ok(v) if v.is_finite() => state.form.update(|f| set(f, v)),
                        _ => {
                            // A number field that holds text reads as empty.
                            let what = if raw.trim().is_empty() { String::from("empty or not a number") } else { format!("{raw:?} is not a number") };
                            state.error.set(Some(format!("{label}: {what}; kept {}", value.get_untracked())));
                            event_target::<web_sys::HtmlInputElement>(&ev).set_value(&value.get_untracked().to_string());
                        }
                    }
                } />
            <small class="hint" id=format!("{id}-hint")>{hint}</small>
        </div>
    }
}

/// The element that says why the parameters are refused.
const PARAMS_ERROR_ID: &str = "audit-params-error";

/// The selected model in words: plan format and inputs.
fn model_text(m: &ModelInfo) -> String {
    let inputs: Vec<String> = m.inputs.iter().map(|p| format!("{} {}", p.name, shape_text(&p.shape))).collect();
    let plan = match m.plan_format {
        PlanFormat::Modes => "plan modes + scores (best mode of the frame's command)",
        PlanFormat::Plan => "one plan",
    };
    let agents = m.agents.map_or_else(|| String::from("any number of agents"), |n| format!("{n} agents"));
    format!(
        "{plan}{} · {agents} · {} · inputs: {}",
        if m.plan_is_delta { ", per-step deltas" } else { ", cumulative waypoints" },
        human_bytes(m.bytes as f64),
        inputs.join(", ")
    )
}

#[component]
pub(super) fn NewAudit(state: AuditState) -> impl IntoView {
    let dragging = RwSignal::new(false);
    // A refusal is of the parameters it was given: once they change it is
    // stale (a fixed rho pair's error stayed beside a new lambda's). Not on
    // the first run, which would clear what opening the page said.
    Effect::new(move |seen: Option<()>| {
        state.form.track();
        if seen.is_some() {
            state.error.set(None);
        }
    });
    // `webkitdirectory` (pick a folder) is not an attribute the view macro knows.
    let folder = NodeRef::<leptos::html::Input>::new();
    Effect::new(move |_| {
        if let Some(input) = folder.get() {
            let _ = input.set_attribute("webkitdirectory", "");
        }
    });
    let on_input = move |ev: web_sys::Event| {
        let input = event_target::<web_sys::HtmlInputElement>(&ev);
        let (frames, skipped) = from_input(&input);
        state.add_files(frames, &skipped);
        // Cleared, so picking the same file again is a change.
        input.set_value("");
    };
    let model_select = move || {
        match state.models.get() {
        Load::Loading => view! { <p class="sub" id="models-status">"loading the server's models…"</p> }.into_any(),
        Load::Failed(e) => view! {
            <p class="error" id="models-status" role="alert">{format!("Could not list the models: {e}")}</p>
            <button type="button" on:click=move |_| state.load_models()>"Try again"</button>
        }
        .into_any(),
        Load::Ready(models) if models.is_empty() => view! {
            <p class="error" id="models-status" role="alert">"This server offers no models: start it with cadet serve --models DIR (a folder of .onnx planning heads)."</p>
        }
        .into_any(),
        Load::Ready(models) => {
            let detail = models.clone();
            view! {
                <div class="field">
                    <label for="audit-model">"planning head"</label>
                    <select id="audit-model" aria-describedby="audit-model-detail" prop:value=move || state.model.get()
                        on:change=move |ev| state.model.set(event_target_value(&ev))>
                        {models.into_iter().map(|m| {
                            let name = m.name.clone();
                            view! { <option value=name.clone() selected=move || state.model.get() == name>{m.name}</option> }
                        }).collect_view()}
                    </select>
                    <small class="hint" id="audit-model-detail">
                        {move || detail.iter().find(|m| m.name == state.model.get()).map(model_text)}
                    </small>
                </div>
            }
            .into_any()
        }
    }
    };
    let file_summary = move || {
        state.files.with(|f| {
            if f.is_empty() {
                String::from("no frame files yet")
            } else {
                format!("{} frame file(s), {}", f.len(), human_bytes(f.iter().map(|p| p.bytes).sum()))
            }
        })
    };
    let listed = move || {
        state.files.with(|f| {
            let mut names: Vec<String> = f.iter().take(LISTED_FILES).map(|p| format!("{} ({})", p.name, human_bytes(p.bytes))).collect();
            if f.len() > LISTED_FILES {
                names.push(format!("… and {} more", f.len() - LISTED_FILES));
            }
            names
        })
    };
    view! {
        <form class="controls new-audit" aria-labelledby="new-audit-title" on:submit=move |ev| { ev.prevent_default(); state.start(); }>
            <h2 id="new-audit-title">"New audit"</h2>
            <fieldset>
                <legend>"Model"</legend>
                {model_select}
            </fieldset>
            <fieldset>
                <legend>"Frames"</legend>
                <div class="dropzone" id="dropzone" class:over=move || dragging.get()
                    on:dragover=move |ev: web_sys::DragEvent| {
                        ev.prevent_default();
                        if let Some(t) = ev.data_transfer() { t.set_drop_effect("copy"); }
                        dragging.set(true);
                    }
                    on:dragleave=move |_| dragging.set(false)
                    on:drop=move |ev: web_sys::DragEvent| {
                        ev.prevent_default();
                        dragging.set(false);
                        on_drop(&state, &ev);
                    }>
                    <p class="drop-hint">"Drop .safetensors frame files or a folder here, or choose them:"</p>
                    <div class="field">
                        <label for="frame-files">"frame files"</label>
                        <input id="frame-files" type="file" multiple accept=".safetensors" on:change=on_input />
                    </div>
                    <div class="field">
                        <label for="frame-folder">"a folder of frames"</label>
                        <input id="frame-folder" type="file" multiple node_ref=folder on:change=on_input />
                    </div>
                </div>
                <div class="files" aria-live="polite">
                    <p class="file-summary" id="file-summary">
                        <span>{file_summary}</span>
                        <Show when=move || state.files.with(|f| !f.is_empty())>
                            <button type="button" class="small" id="clear-files"
                                on:click=move |_| {
                                    state.files.set(Vec::new());
                                    state.file_note.set(None);
                                    // This button goes with the files: the keyboard goes back to adding some.
                                    crate::web::after_updates(|| crate::web::focus("#frame-files"));
                                }>"clear"</button>
                        </Show>
                    </p>
                    <ul class="file-list" id="file-list">{move || listed().into_iter().map(|n| view! { <li>{n}</li> }).collect_view()}</ul>
                    <p class="note" id="file-note">{move || state.file_note.get()}</p>
                </div>
            </fieldset>
            <fieldset>
                <legend>"PCR and TCM"</legend>
                <div class="param-grid">
                    <ParamField state id="audit-theta" param="theta" label="θ flag threshold" hint="flag when PCR > θ" min=0.0 max=Some(1.0) step=0.01
                        get=|f| f.theta set=|f, v| f.theta = v />
                    <ParamField state id="audit-lambda" param="lambda" label="λ stability weight" hint="PCR = I (1 − ρ)(1 + λσ)" min=0.0 max=None step=0.05
                        get=|f| f.lambda set=|f, v| f.lambda = v />
                    <ParamField state id="audit-rho-lo" param="rho_lo" label="ρ_lo implausible" hint="ρ < ρ_lo: CSI-ρ deletes them" min=0.0 max=Some(1.0) step=0.01
                        get=|f| f.rho_lo set=|f, v| f.rho_lo = v />
                    <ParamField state id="audit-rho-hi" param="rho_hi" label="ρ_hi protected" hint="ρ ≥ ρ_hi: never flagged" min=0.0 max=Some(1.0) step=0.01
                        get=|f| f.rho_hi set=|f, v| f.rho_hi = v />
                    <ParamField state id="audit-min-score" param="min_score" label="minimum score" hint="weaker detections stay in the scene, not audited" min=0.0 max=Some(1.0) step=0.05
                        get=|f| f.min_score set=|f, v| f.min_score = v />
                    <ParamField state id="audit-min-influence" param="min_influence_m" label="minimum influence (m)" hint="smaller plan changes are not scored" min=0.0 max=None step=0.05
                        get=|f| f.min_influence_m set=|f, v| f.min_influence_m = v />
                </div>
                <div class="field">
                    <label for="audit-removal">"removal operator"</label>
                    <select id="audit-removal" prop:value=move || state.form.get().removal.audit_name()
                        on:change=move |ev| {
                            if let Some(r) = RemovalOperator::from_any_name(&event_target_value(&ev)) {
                                state.form.update(|f| f.removal = r);
                            }
                        }>
                        {RemovalOperator::ALL.into_iter().map(|r| view! {
                            <option value=r.audit_name() title=r.description() selected=move || state.form.get().removal == r>{r.audit_name()}</option>
                        }).collect_view()}
                    </select>
                    <small class="hint" id="audit-removal-hint">{move || state.form.get().removal.description()}</small>
                </div>
                <div class="field">
                    <label for="audit-stability">"σ stability estimate"</label>
                    <select id="audit-stability" prop:value=move || state.form.get().stability.name()
                        on:change=move |ev| {
                            if let Some(m) = StabilityMode::from_name(&event_target_value(&ev)) {
                                state.form.update(|f| f.stability = m);
                            }
                        }>
                        {StabilityMode::REAL_FRAMES.into_iter().map(|m| view! {
                            <option value=m.name() title=m.description() selected=move || state.form.get().stability == m>{m.name()}</option>
                        }).collect_view()}
                    </select>
                    <small class="hint" id="audit-stability-hint">{move || state.form.get().stability.description()}</small>
                </div>
                <div class="field">
                    <label for="audit-reach">"physics prior's reach"</label>
                    <select id="audit-reach" prop:value=move || state.form.get().reach.name()
                        on:change=move |ev| {
                            if let Some(r) = Reach::from_name(&event_target_value(&ev)) {
                                state.form.update(|f| f.reach = r);
                            }
                        }>
                        {Reach::ALL.into_iter().map(|r| view! {
                            <option value=r.name() title=r.describe() selected=move || state.form.get().reach == r>{r.name()}</option>
                        }).collect_view()}
                    </select>
                    <small class="hint" id="audit-reach-hint">{move || state.form.get().reach.describe()}</small>
                </div>
                <div class="check">
                    <input id="audit-internal" type="checkbox" prop:checked=move || state.form.get().internal
                        on:change=move |ev| state.form.update(|f| f.internal = event_target_checked(&ev)) />
                    <label for="audit-internal">"internal-effect diagnostic (one more call where PCR flags)"</label>
                </div>
                <p class="note invalid" id=PARAMS_ERROR_ID aria-live="polite">{move || state.form.get().params_json().err().map(|e| format!("Not valid: {e}"))}</p>
            </fieldset>
            <button type="submit" class="primary" id="start-audit" disabled=move || state.uploading.get()>
                {move || if state.uploading.get() { upload_words(state.upload_sent.get()) } else { String::from("Start audit") }}
            </button>
            <p class="error" id="audit-error" role="alert">{move || state.error.get()}</p>
        </form>
    }
}
