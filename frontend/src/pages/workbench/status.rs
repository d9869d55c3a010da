//! The notices (settings from the URL that were not used), the progress bar
//! of a generate-and-audit, and the timing footer.

use leptos::prelude::*;

use crate::state::workbench::AppState;
use crate::web;

#[component]
pub fn Notices(state: AppState) -> impl IntoView {
    // The live region is always in the page and only its content changes: a
    // region inserted already filled is often not announced.
    view! {
        <div role="status" id="notices-region">
            <Show when=move || !state.notices.get().is_empty()>
                <div class="notices" id="notices">
                    <ul>{move || state.notices.get().into_iter().map(|n| view! { <li>{n.0}</li> }).collect_view()}</ul>
                    <button type="button" on:click=move |_| {
                        state.notices.set(Vec::new());
                        // The button goes with the notices: the keyboard goes on to the page.
                        crate::web::after_updates(|| crate::web::focus("#main"));
                    }>"dismiss"</button>
                </div>
            </Show>
        </div>
    }
}

#[component]
pub fn Progress(state: AppState) -> impl IntoView {
    view! {
        // Not a live region: it changes on every chunk of work. What is said
        // is that the work started and ended.
        <p class="visually-hidden" role="status" id="progress-words">
            {move || if state.progress.get().is_some() { "Generating and auditing the scenes." } else { "Ready." }}
        </p>
        <div class="progress" id="progress" class:idle=move || state.progress.get().is_none()>
            {move || match state.progress.get() {
                Some(f) => view! {
                    <label for="progress-bar">"generating and auditing "</label>
                    <progress id="progress-bar" max="1" value=f></progress>
                    <span>{format!(" {:.0} %", 100.0 * f)}</span>
                }.into_any(),
                None => view! { <span class="ready" id="ready">"ready"</span> }.into_any(),
            }}
        </div>
    }
}

fn ms(v: Option<f64>) -> String {
    v.map_or_else(|| String::from("—"), |v| format!("{v:.1} ms"))
}

/// The wasm files and their decoded sizes, for the footer.
fn sizes_line(files: &[(String, f64)]) -> String {
    if files.is_empty() {
        return String::new();
    }
    let total: f64 = files.iter().map(|f| f.1).sum();
    let each: Vec<String> = files.iter().map(|(f, b)| format!("{f} {:.2} MB", b / 1e6)).collect();
    format!("wasm: {} ({:.2} MB in all)", each.join(" + "), total / 1e6)
}

#[component]
pub fn Footer(state: AppState) -> impl IntoView {
    let page_wasm = RwSignal::new(Vec::<(String, f64)>::new());
    // Read once the first audit is done (the wasm has loaded by then); the
    // effect stops tracking once it has the sizes.
    Effect::new(move |_| {
        if !page_wasm.with_untracked(Vec::is_empty) {
            return;
        }
        state.revision.track();
        let s = web::wasm_bytes();
        if !s.is_empty() {
            page_wasm.set(s);
        }
    });
    let files = Memo::new(move |_| {
        let mut f = page_wasm.get();
        f.extend(state.worker_wasm.get());
        f
    });
    let bytes = move || {
        files.with(|f| serde_json::Value::Object(f.iter().map(|(n, b)| (n.clone(), serde_json::Value::from(*b))).collect()).to_string())
    };
    let t = state.timings;
    let data = |v: Option<f64>| v.map(|v| v.to_string()).unwrap_or_default();
    view! {
        <footer class="timing" id="timing">
            <span id="t-rethreshold" data-ms=move || data(t.get().rethreshold_ms) data-core-ms=move || data(t.get().rescore_ms)>
                "re-threshold → updated page: "{move || ms(t.get().rethreshold_ms)}
                {move || t.get().rescore_ms.map(|c| format!(" ({c:.1} ms of it in the core's rescore)"))}
            </span>
            <span id="t-generate" data-ms=move || data(t.get().generate_ms) data-compute-ms=move || data(t.get().audit_ms)
                data-scenes=move || t.get().generate_scenes.to_string()>{move || {
                let t = t.get();
                format!("generate + audit {} scenes ({} agents): {} ({} of compute)", t.generate_scenes, t.agents, ms(t.generate_ms), ms(t.audit_ms))
            }}</span>
            <span id="t-render">"scene render: "{move || ms(t.get().render_ms)}" · "{move || state.backend.get()}</span>
            <span id="t-wasm" data-bytes=bytes>{move || files.with(|f| sizes_line(f))}</span>
            <span>"all computed in this browser by cadet-core (wasm)"</span>
        </footer>
    }
}
