//! The tables: flag quality of every criterion on the current set (updates
//! with every slider move), and the bench tables — `cadet bench --format
//! json` for the same settings — computed in the worker, with CSV / JSON export.

use leptos::prelude::*;

use cadet_core::method::criteria::Criterion;

use crate::pages::workbench::controls::criterion_label;
use crate::state::bench::BenchView;
use crate::state::workbench::{AppState, BenchState};
use crate::state::workspace::CriterionQuality;
use crate::web;
use cadet_report::table::{Table, tables_csv};

use crate::components::table::table_figure;

#[component]
fn TableView(table: Table) -> impl IntoView {
    let id = format!("table-{}", table.name);
    table_figure(table, id)
}

/// Flag quality of every criterion on the audited set, re-thresholded live.
/// A precision, recall or F1: "—" where undefined (nothing flagged, or
/// nothing to find), as the bench tables write it.
fn score_text(value: f64) -> String {
    if value.is_nan() { String::from("—") } else { format!("{value:.3}") }
}

/// The rows are built once per audit; a slider step only rewrites the
/// numbers that changed.
#[component]
fn QualityTable(state: AppState) -> impl IntoView {
    let quality = Memo::new(move |_| state.with_ws(|w| w.quality.clone()).unwrap_or_default());
    let criteria = Memo::new(move |_| quality.with(|q| q.iter().map(|q| q.criterion).collect::<Vec<_>>()));
    let current = Memo::new(move |_| state.settings.get().criterion);
    let key = Memo::new(move |_| state.settings.get().gen_key());
    let cell = move |c: Criterion, f: fn(&CriterionQuality) -> String| {
        move || quality.with(|q| q.iter().find(|q| q.criterion == c).map(f).unwrap_or_default())
    };
    view! {
        <figure class="table" id="table-quality">
            <figcaption>
                <strong>"Flag quality on this set"</strong>
                {move || {
                    let k = key.get();
                    format!(" — {} planner, noise σ = {:.1} m, {} seed(s) × {} scenes; re-thresholded without re-ablation on every slider move.",
                        k.planner.name(), k.noise, k.seeds, k.scenes)
                }}
            </figcaption>
            <table>
                <thead><tr><th>"criterion"</th><th class="n">"flagged"</th><th class="n">"precision"</th><th class="n">"recall"</th><th class="n">"F1"</th></tr></thead>
                <tbody>
                    <For each=move || criteria.get() key=|c| *c let:c>
                        <tr class:selected=move || current.get() == c data-criterion=c.name()>
                            <th scope="row">{criterion_label(c)}</th>
                            <td class="n" data-col="flagged">{cell(c, |q| q.flagged.to_string())}</td>
                            <td class="n" data-col="precision">{cell(c, |q| score_text(q.score.precision))}</td>
                            <td class="n" data-col="recall">{cell(c, |q| score_text(q.score.recall))}</td>
                            <td class="n" data-col="f1">{cell(c, |q| score_text(q.score.f1))}</td>
                        </tr>
                    </For>
                </tbody>
            </table>
        </figure>
    }
}

#[component]
pub fn Tables(state: AppState, on_png: Callback<()>) -> impl IntoView {
    // The last report stays on the page (dimmed) while the next one computes,
    // so the tables are rebuilt once per report, not on every slider step.
    let last = Memo::new(move |prev: Option<&Option<std::sync::Arc<BenchView>>>| match state.bench.get() {
        BenchState::Done { view, .. } => Some(view),
        _ => prev.cloned().flatten(),
    });
    let report = move || last.get();
    let status = move || match state.bench.get() {
        BenchState::Waiting => String::from("waiting for the first audit"),
        BenchState::Running { command } => format!("computing in the background: {command}"),
        BenchState::Done { ms, command, in_worker, .. } => {
            format!("{command} — {ms:.0} ms {}", if in_worker { "in the worker" } else { "on the main thread" })
        }
        BenchState::Failed(e) => format!("failed: {e}"),
    };
    let busy = move || matches!(state.bench.get(), BenchState::Running { .. });
    // What a screen reader hears: that the tables changed, once, not the
    // command line twice on every slider step.
    let announced = Memo::new(move |prev: Option<&String>| match state.bench.get() {
        BenchState::Done { .. } => String::from("Tables updated."),
        BenchState::Failed(e) => format!("The tables failed: {e}"),
        _ => prev.cloned().unwrap_or_default(),
    });
    // Both files hold the report on the page (named after its settings),
    // which may be the previous one while the next computes.
    let export_csv = move |_| {
        if let Some(r) = report() {
            web::download_text(&format!("{}.csv", r.stem), "text/csv", &tables_csv(&r.tables));
        }
    };
    let export_json = move |_| {
        if let Some(r) = report() {
            web::download_text(&format!("{}.json", r.stem), "application/json", &r.json);
        }
    };
    view! {
        <section class="panel tables" aria-labelledby="tables-title">
            <header>
                <h2 id="tables-title">"Tables"</h2>
                <div class="exports" role="group" aria-label="Export">
                    <button type="button" id="export-csv" on:click=export_csv disabled=move || report().is_none()
                        aria-label="Download the bench tables as CSV">"CSV"</button>
                    <button type="button" id="export-json" on:click=export_json disabled=move || report().is_none()
                        aria-label="Download the bench report as JSON">"JSON"</button>
                    <button type="button" id="export-png" on:click=move |_| on_png.run(())
                        aria-label="Download the scene PNG (the scene view as drawn)">"scene PNG"</button>
                </div>
            </header>
            <QualityTable state />
            <p class="bench-status" id="bench-status" class:busy=busy>{status}</p>
            <p class="visually-hidden" role="status" id="bench-announce">{move || announced.get()}</p>
            <div class="bench-tables" class:stale=busy>
                {move || report().map(|r| r.tables.iter().cloned().map(|t| view! { <TableView table=t /> }).collect_view())}
            </div>
        </section>
    }
}
