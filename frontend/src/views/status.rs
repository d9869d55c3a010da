//! The notices (settings from the URL that were not used), the progress bar
//! of a generate-and-audit, and the timing footer.

use leptos::prelude::*;

use crate::app::AppState;
use crate::web;

#[component]
pub fn Notices(state: AppState) -> impl IntoView {
    view! {
        <Show when=move || !state.notices.get().is_empty()>
            <div class="notices" role="status" id="notices">
                <ul>{move || state.notices.get().into_iter().map(|n| view! { <li>{n.0}</li> }).collect_view()}</ul>
                <button type="button" on:click=move |_| state.notices.set(Vec::new())>"dismiss"</button>
            </div>
        </Show>
    }
}

#[component]
pub fn Progress(state: AppState) -> impl IntoView {
    view! {
        <div class="progress" id="progress" aria-live="polite" class:idle=move || state.progress.get().is_none()>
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

#[component]
pub fn Footer(state: AppState) -> impl IntoView {
    let sizes = RwSignal::new(String::new());
    // Read once the first audit is done (the wasm has loaded by then); the
    // effect stops tracking once it has the sizes.
    Effect::new(move |_| {
        if !sizes.get_untracked().is_empty() {
            return;
        }
        state.revision.track();
        let s: Vec<String> = web::wasm_bytes().into_iter().map(|(f, b)| format!("{f} {:.2} MB", b / 1e6)).collect();
        if !s.is_empty() {
            sizes.set(s.join(", "));
        }
    });
    view! {
        <footer class="timing" id="timing">
            <span id="t-rethreshold">"re-threshold → updated page: "{move || ms(state.timings.get().rethreshold_ms)}</span>
            <span id="t-generate">{move || {
                let t = state.timings.get();
                format!("generate + audit {} scenes ({} agents): {} ({} of compute)", t.generate_scenes, t.agents, ms(t.generate_ms), ms(t.audit_ms))
            }}</span>
            <span id="t-render">"scene render: "{move || ms(state.timings.get().render_ms)}" · "{move || state.backend.get()}</span>
            <span id="t-wasm">{move || sizes.get()}</span>
            <span>"all computed in this browser by cadet-core (wasm)"</span>
        </footer>
    }
}
