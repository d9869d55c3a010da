//! The run's summary tables (`audit::summary_tables`, the numbers of the
//! `summary` event) and the server's report figures.

use leptos::prelude::*;

use cadet_report::audit_tables::{summary_document, summary_tables};
use cadet_report::table::Block;

use super::state::AuditState;
use crate::components::table::table_figure;
use crate::state::audit::run_params;

#[component]
pub fn SummaryTables(state: AuditState) -> impl IntoView {
    let summary = Memo::new(move |_| state.run.with(|r| r.as_ref().and_then(|r| r.summary.clone().map(|s| (s, r.params)))));
    move || {
        summary.get().map(|(s, params)| {
            let open_loop = s.open_loop.is_some();
            // summary.md's words beside its tables: the parameters the run
            // used and the caveats (CSI-rho's deletion is an upper bound).
            let notes: Vec<String> = summary_document(&s, &run_params(params.as_ref()))
                .blocks
                .into_iter()
                .filter_map(|b| if let Block::Paragraph(text) = b { Some(text) } else { None })
                .collect();
            view! {
                <section class="panel summary" id="summary" aria-labelledby="summary-title">
                    <header>
                        <h2 id="summary-title">"Summary"</h2>
                        <p class="sub">{format!("{} frames, {} agents", s.frames, s.agents)}
                            {(!open_loop).then_some(" · no open-loop metrics (the note below says why)")}</p>
                    </header>
                    <div class="summary-notes">{notes.into_iter().map(|text| view! { <p class="note">{text}</p> }).collect_view()}</div>
                    <div class="bench-tables summary-tables">
                        {summary_tables(&s, &run_params(params.as_ref())).into_iter().map(|t| { let id = format!("summary-{}", t.name); table_figure(t, id) }).collect_view()}
                    </div>
                </section>
            }
        })
    }
}

#[component]
pub fn Figures(state: AuditState) -> impl IntoView {
    view! {
        <Show when=move || state.figures.with(|f| !f.is_empty())>
            <section class="panel figures" id="figures" aria-labelledby="figures-title">
                <header>
                    <h2 id="figures-title">"Report figures"</h2>
                    <p class="sub">"drawn by the server (cadet serve), the same SVGs as cadet audit --report"</p>
                </header>
                <div class="figure-grid">
                    <For each=move || state.figures.get() key=|f| f.name.clone() let:f>
                        {
                            let caption = f.name.clone();
                            view! {
                                <figure class="report-figure" data-name=f.name>
                                    <img src=f.data_url alt=f.title />
                                    <figcaption>{caption}</figcaption>
                                </figure>
                            }
                        }
                    </For>
                </div>
            </section>
        </Show>
    }
}
