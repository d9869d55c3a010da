//! The scene list, sortable by plan correction under TCM, flag count and
//! errors against ground truth; a row opens the scene.

use leptos::prelude::*;

use crate::app::AppState;
use crate::settings::Selection;
use crate::workspace::{SortKey, sorted_rows};

/// Rows shown at once (the rest are one sort away).
const SHOWN: usize = 60;

#[component]
pub fn SceneList(state: AppState) -> impl IntoView {
    let rows = move || {
        let key = state.sort.get();
        let env = state.settings.get().env;
        state
            .with_ws(|w| {
                let all = sorted_rows(w.visible(env), key);
                let total = all.len();
                (all.into_iter().take(SHOWN).cloned().collect::<Vec<_>>(), total)
            })
            .unwrap_or_default()
    };
    let sort_button = move |key: SortKey| {
        view! {
            <button
                type="button"
                class="sort"
                class:active=move || state.sort.get() == key
                aria-pressed=move || (state.sort.get() == key).to_string()
                data-sort=key.name()
                on:click=move |_| state.sort.set(key)
            >
                {key.label()}
            </button>
        }
    };
    view! {
        <section class="panel scenes" aria-labelledby="scenes-title">
            <header>
                <h2 id="scenes-title">"Scenes"</h2>
                <div class="sorts" role="group" aria-label="Sort scenes by">
                    <span class="sub">"sort by"</span>
                    {SortKey::ALL.into_iter().map(sort_button).collect_view()}
                </div>
            </header>
            <div class="scroll">
                <table id="scene-table">
                    <thead>
                        <tr><th>"seed"</th><th>"scene"</th><th>"env"</th><th class="n">"agents"</th><th class="n">"flags"</th>
                            <th class="n">"missed"</th><th class="n">"false"</th><th class="n">"TCM Δx (m)"</th></tr>
                    </thead>
                    <tbody>
                        // Keyed by everything a row shows: after a slider step only
                        // the rows whose numbers changed are rebuilt.
                        <For
                            each=move || {
                                let sel = state.settings.get().selection.scene;
                                rows().0.into_iter().map(move |r| (r.flat == sel, r)).collect::<Vec<_>>()
                            }
                            key=|(selected, r)| {
                                (r.flat, *selected, r.flags, r.missed, r.false_flags, r.reaches_agent, r.correction_m.to_bits())
                            }
                            children=move |(selected, r)| {
                                let flat = r.flat;
                                view! {
                                    <tr class:selected=selected data-flat=flat.to_string()>
                                        <td>{r.seed.to_string()}</td>
                                        <td>
                                            <button type="button" class="link"
                                                on:click=move |_| state.change(|s| s.selection = Selection { scene: flat, agent: None })>
                                                {format!("#{}", r.id)}
                                            </button>
                                        </td>
                                        <td>{r.environment.name()}</td>
                                        <td class="n">{r.agents.to_string()}</td>
                                        <td class="n">{r.flags.to_string()}</td>
                                        <td class="n" class:bad={r.missed > 0}>{r.missed.to_string()}</td>
                                        <td class="n" class:bad={r.false_flags > 0}>{r.false_flags.to_string()}</td>
                                        <td class="n" class:bad=r.reaches_agent
                                            title=r.reaches_agent.then_some("the TCM plan comes within 0.5 m of an in-corridor agent")>
                                            {format!("{}{:+.2}", if r.reaches_agent { "⚠ " } else { "" }, r.correction_m)}
                                        </td>
                                    </tr>
                                }
                            }
                        />
                    </tbody>
                </table>
            </div>
            <p class="sub">{move || { let (shown, total) = rows(); format!("{} of {total} scenes shown", shown.len()) }}</p>
        </section>
    }
}
